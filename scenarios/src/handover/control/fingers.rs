//! What a robot's gripper encoder tells it: the fingers' positions, whether a grasp holds,
//! and the grasp placement's prior from the grip.

use nalgebra::Vector3;
use worldmodel::{Model, Pose, RelationKind, World};

use super::Robot;
use crate::HandoverConfig;

/// The prior of the placement `gripper -> baton` a grasp adds, from the grip itself (not the
/// laser): the baton upright between the fingers (its axis offset along the finger axis by
/// half the difference of the finger positions, per the gripper encoder), its bottom
/// `grasp_height_m` below the grasp point, the gripper where the joint encoders put it.
/// Without those readings, the view's estimate of the baton.
pub(in crate::handover) fn grasp_prior(
    world: &World,
    robot: &Robot,
    baton: &str,
    grasp_height_m: f64,
) -> Option<Pose> {
    let system = &robot.system;
    let from_grip = world
        .pose(system, &robot.spec.base, &robot.spec.gripper)
        .ok()
        .zip(finger_positions(world, robot))
        .map(|(base_from_gripper, fingers)| {
            let axis_in_gripper = nalgebra::Point3::new(0.0, 0.5 * (fingers[0] - fingers[1]), 0.0);
            let axis_in_base = base_from_gripper * axis_in_gripper;
            let bottom_in_base = axis_in_base.coords - Vector3::new(0.0, 0.0, grasp_height_m);
            base_from_gripper.inverse()
                * Pose::from_parts(bottom_in_base.into(), Default::default())
        });
    from_grip.or_else(|| world.pose(system, &robot.spec.gripper, baton).ok())
}

/// What a closing gripper's encoder says.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(in crate::handover) enum Grip {
    /// Still moving (or no reading yet).
    Closing,
    /// Both fingers stopped on the baton: the gap is its diameter and neither finger
    /// closed to its end.
    Holding,
    /// Stopped otherwise: a finger missed (closed past the baton, or nothing between).
    Missed,
}

/// A finger that moved less than this between two control steps has stopped, m (the
/// fingers close at 25 mm/s each: 1.25 mm per 20 Hz step; encoder noise 0.05 mm).
pub(super) const FINGER_STOPPED_M: f64 = 3e-4;

/// A finger closer than this to its closed end has closed, not stalled, m (10× the
/// encoder noise).
pub(super) const FINGER_END_MARGIN_M: f64 = 5e-4;

/// The position of each finger (its pad's distance from the grasp point) as `robot`'s view
/// estimates it from the gripper encoder.
pub(super) fn finger_positions(world: &World, robot: &Robot) -> Option<[f64; 2]> {
    let model = world.model();
    let read = |(from, to): &(String, String)| -> Option<f64> {
        let id = model.relation_between_names(from, to).ok()?;
        let RelationKind::Dynamic { motion } = &model.relation(id)?.kind else {
            return None;
        };
        let pose = world.pose(&robot.system, from, to).ok()?;
        motion.project(&pose).first().copied()
    };
    Some([read(&robot.fingers[0])?, read(&robot.fingers[1])?])
}

/// Classifies the fingers' positions (per the view) against the last control step's.
/// A grasp needs *both* fingers stopped on the baton: their positions add up to its
/// diameter, and each finger stands clear of its closed end (a finger that closed to the
/// end, past an off-centre baton, touches nothing).
pub(in crate::handover) fn grip(world: &World, robot: &mut Robot, app: &HandoverConfig) -> Grip {
    let Some(now) = finger_positions(world, robot) else {
        return Grip::Closing;
    };
    let stopped = robot
        .last_fingers_m
        .is_some_and(|last| (0..2).all(|i| (last[i] - now[i]).abs() < FINGER_STOPPED_M));
    robot.last_fingers_m = Some(now);
    tracing::debug!(
        "fingers of {}: {:.4} {:.4} stopped {stopped}",
        robot.spec.name,
        now[0],
        now[1]
    );
    classify_fingers(now, stopped, app.baton_diameter_m, app.gripper_closed_m)
}

/// The grasp rule on two finger positions (m from the grasp point), whether they stopped,
/// the baton's diameter and the commanded closed gap.
pub(super) fn classify_fingers(
    fingers_m: [f64; 2],
    stopped: bool,
    diameter_m: f64,
    closed_m: f64,
) -> Grip {
    let gap_matches = (fingers_m[0] + fingers_m[1] - diameter_m).abs() < 0.004;
    let both_on_it = fingers_m
        .iter()
        .all(|x| *x > 0.5 * closed_m + FINGER_END_MARGIN_M);
    match stopped {
        false => Grip::Closing,
        true if gap_matches && both_on_it => Grip::Holding,
        true => Grip::Missed,
    }
}

/// The fingers of a gripper: the two prismatic Dynamic Connections leaving its frame.
pub(super) fn finger_relations(
    model: &Model,
    gripper: &str,
) -> anyhow::Result<[(String, String); 2]> {
    let frame = model.frame(gripper)?;
    let fingers: Vec<(String, String)> = model
        .relations_at(frame)
        .iter()
        .filter_map(|&id| model.relation(id))
        .filter(|r| {
            r.from == frame
                && matches!(
                    r.kind,
                    RelationKind::Dynamic {
                        motion: worldmodel::MotionModel::Prismatic { .. }
                    }
                )
        })
        .map(|r| (gripper.to_string(), model.frame_name(r.to).to_string()))
        .collect();
    match <[(String, String); 2]>::try_from(fingers) {
        Ok(pair) => Ok(pair),
        Err(found) => anyhow::bail!(
            "gripper `{gripper}`: the model needs two prismatic finger connections from it \
             (the gripper encoder), has {}",
            found.len()
        ),
    }
}
