//! The planning of a robot's drive, per its own view: detours round obstacles, the pick-up
//! heading and pose, the meeting lanes, the carrying and waiting points, the meeting by the
//! plan alone.

use nalgebra::{Rotation2, Vector2, Vector3};
use worldmodel::{Pose, World, yaw_of};

use super::{Lane, Robot, wrap};
use crate::HandoverConfig;
use crate::handover::Commands;

/// The next point to drive to on the way from `from` to `goal`: `goal` when the straight
/// segment keeps clear of every obstacle `(centre, clearance)`, else a point beside the
/// first obstacle in the way.
pub(in crate::handover) fn detour(
    from: Vector2<f64>,
    goal: Vector2<f64>,
    obstacles: &[(Vector2<f64>, f64)],
) -> Vector2<f64> {
    let d = goal - from;
    let length = d.norm();
    if length < 1e-6 {
        return goal;
    }
    let u = d / length;
    let mut first: Option<(f64, Vector2<f64>)> = None;
    for (centre, clearance) in obstacles {
        let along = (centre - from).dot(&u);
        if along <= 0.0 || along >= length {
            continue;
        }
        if (from - centre).norm() < *clearance || (goal - centre).norm() < *clearance {
            // Already inside, or the goal is: going round does not help.
            continue;
        }
        let off = from + u * along - centre;
        if off.norm() >= *clearance {
            continue;
        }
        let side = off
            .try_normalize(1e-6)
            .unwrap_or_else(|| Vector2::new(-u.y, u.x));
        let waypoint = centre + side * (clearance + 0.15);
        if first.is_none_or(|(a, _)| along < a) {
            first = Some((along, waypoint));
        }
    }
    first.map_or(goal, |(_, w)| w)
}

/// The lanes each robot drives to meet, per one view: a common axis from the giver to the
/// receiver through their midpoint; the giver drives along it, the receiver against it,
/// each `carry_lateral_m` to its right of the axis, so the baton (carried on the giver's
/// left, taken on the receiver's left) passes over the axis. Indexed like `robots`.
pub(in crate::handover) fn plan_lanes(
    world: &World,
    app: &HandoverConfig,
    robots: &[Robot],
    (g, r): (usize, usize),
    system: &str,
) -> Option<Vec<Lane>> {
    let p_g = robots[g]
        .base_in(world, app, system)?
        .translation
        .vector
        .xy();
    let p_r = robots[r]
        .base_in(world, app, system)?
        .translation
        .vector
        .xy();
    let u = (p_r - p_g).try_normalize(1e-6)?;
    let n = Vector2::new(-u.y, u.x);
    let mid = (p_g + p_r) / 2.0;
    let (l, d) = (app.lane_half_length_m, app.carry_lateral_m);
    let mut lanes = vec![
        Lane {
            start: mid,
            heading: 0.0
        };
        robots.len()
    ];
    lanes[g] = Lane {
        start: mid - u * l - n * d,
        heading: u.y.atan2(u.x),
    };
    lanes[r] = Lane {
        start: mid + u * l + n * d,
        heading: (-u.y).atan2(-u.x),
    };
    Some(lanes)
}

/// The heading from which the giver takes the baton at `baton`: facing it from where the
/// giver is, turned (in 15° steps, either way) until the pick-up pose keeps clear of the
/// other robot.
pub(in crate::handover) fn approach_yaw(
    app: &HandoverConfig,
    giver: &Robot,
    here: Vector2<f64>,
    baton: Vector2<f64>,
    other: Option<Vector2<f64>>,
) -> f64 {
    let straight = (baton - here).y.atan2((baton - here).x);
    let Some(other) = other else {
        return straight;
    };
    for k in 0..12 {
        for sign in [1.0, -1.0] {
            let yaw = straight + sign * f64::from(k) * 15f64.to_radians();
            let stand = stand_off(app, giver, baton, yaw);
            if (stand - other).norm() > app.clearance_m + 0.1 {
                return yaw;
            }
        }
    }
    straight
}

/// Where the giver's base stands to take the baton at `baton` facing `yaw`.
pub(in crate::handover) fn stand_off(
    app: &HandoverConfig,
    giver: &Robot,
    baton: Vector2<f64>,
    yaw: f64,
) -> Vector2<f64> {
    let mount = giver.chain.mount_point();
    baton - Rotation2::new(yaw) * Vector2::new(mount.x + app.pickup_reach_m, mount.y)
}

/// Keeps a base where it is.
pub(in crate::handover) fn hold(out: &mut Commands, robot: &Robot) -> anyhow::Result<()> {
    out.set_base_twist(robot.index, 0.0, 0.0, 0.0);
    Ok(())
}

/// The carrying point: from the grasp point (front) swung about the arm mount to the
/// robot's left at `carry_lateral_m`, a `fraction` of the way.
pub(in crate::handover) fn carry_point(
    robot: &Robot,
    grasp: Vector3<f64>,
    app: &HandoverConfig,
    fraction: f64,
) -> Vector3<f64> {
    let mount = robot.chain.mount_point();
    let from = (grasp - mount).xy();
    let (r0, a0) = (from.norm(), from.y.atan2(from.x));
    let to = Vector2::new(0.0, app.carry_lateral_m - mount.y);
    let (r1, a1) = (to.norm(), to.y.atan2(to.x));
    let (radius, angle) = (r0 + (r1 - r0) * fraction, a0 + wrap(a1 - a0) * fraction);
    Vector3::new(
        mount.x + radius * angle.cos(),
        mount.y + radius * angle.sin(),
        grasp.z,
    )
}

/// Where the receiver waits: on its left, short of the handover line by the pre-grasp
/// offset, at its grasp height.
pub(in crate::handover) fn receiver_ready_point(
    robot: &Robot,
    app: &HandoverConfig,
    giver_carry_z: f64,
) -> Vector3<f64> {
    let mount = robot.chain.mount_point();
    let z = giver_carry_z - app.grasp_height_m + app.receiver_grasp_height_m;
    Vector3::new(mount.x, app.carry_lateral_m - app.pregrasp_offset_m, z)
}

/// The meeting point by the plan alone, in Origin, for a robot whose view cannot tell the
/// other robot now: the lanes put the other robot's arm mount `gap` ahead (by the plan:
/// [`super::Task::gap_by_plan`]), the baton passes over the lane axis `carry_lateral_m` to its
/// left, and both drive at the same speed: the mounts meet half the gap ahead.
pub(in crate::handover) fn planned_meeting(
    robot: &Robot,
    base: &Pose,
    app: &HandoverConfig,
    gap: Option<f64>,
) -> Vector3<f64> {
    let half_gap = 0.5 * gap.map_or(0.0, f64::abs);
    let mount = robot.chain.mount_point();
    (base * nalgebra::Point3::new(mount.x + half_gap, app.carry_lateral_m, mount.z)).coords
}

/// Distance of the two arm mounts along the heading of the first, per `system`'s view.
pub(in crate::handover) fn mount_gap(
    world: &World,
    system: &str,
    robots: &[Robot],
    app: &HandoverConfig,
) -> Option<f64> {
    let [a, b] = robots else {
        return None;
    };
    let heading = yaw_of(&a.base_in(world, app, system)?);
    let d = b.mount_in_origin(world, app, system)? - a.mount_in_origin(world, app, system)?;
    Some((Rotation2::new(-heading) * d.xy()).x)
}
