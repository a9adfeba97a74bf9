//! What each robot does in each phase of the handover, decided by its own system from its
//! own view and the application's [`Task`]: the giver's and the receiver's control steps.
//! Each returns its commands (in `out`) and a [`Report`] for the application; neither reads
//! the other robot's view, the simulator, or changes the model.

use nalgebra::{Vector2, Vector3};
use worldmodel::{World, yaw_of};

use super::control::{
    Grip, Robot, along, approach_yaw, carry_point, detour, grasp_prior, grip, handover_point, hold,
    insert_back_m, median, mount_gap, plan_lanes, planned_meeting, receiver_ready_point, stand_off,
    wrap,
};
use super::machine::Phase;
use super::protocol::{Event, Report, Task};
use super::{Commands, HandoverConfig};

/// The robots of a control step: every robot of the application (the others for queries of
/// this view only), which one is the giver and which the receiver.
pub struct Cast<'a> {
    /// Every robot, indexed as the application's.
    pub robots: &'a mut [Robot],
    /// The giver's index.
    pub giver: usize,
    /// The receiver's index.
    pub receiver: usize,
}

/// One control step of robot `me` at `t`, in its system's view: its commands into `out`,
/// its report for the application.
///
/// # Errors
/// Only a bug: a command the robot's own controllers cannot form.
pub fn step(
    app: &HandoverConfig,
    world: &World,
    cast: &mut Cast<'_>,
    me: usize,
    task: &Task,
    t: f64,
    out: &mut Commands,
) -> anyhow::Result<Report> {
    let mut report = Report::new(me);
    let robot = &mut cast.robots[me];
    robot.follow(task);
    if task.phase.is_final() {
        hold(out, robot)?;
        return Ok(report);
    }
    let Some(base) = robot.base_in(world, app, &robot.system) else {
        // The view does not know where its robot is: stand still and wait.
        hold(out, robot)?;
        report.missing = Some("a view has no estimate of its own robot's base".into());
        return Ok(report);
    };
    // The arm starts from where its joint encoders say it is.
    if robot.q.is_empty() {
        match robot.chain.joint_values_in_view(world, &robot.system) {
            Some(q) => robot.q = q,
            None => {
                report.missing = Some("no joint encoder reading".into());
                return Ok(report);
            }
        }
    }
    if me == cast.giver {
        giver(app, world, cast, &base, task, t, out, &mut report)?;
    } else if me == cast.receiver {
        receiver(app, world, cast, &base, task, t, out, &mut report)?;
    } else {
        hold(out, &cast.robots[me])?;
    }
    Ok(report)
}

/// The giver's control step.
fn giver(
    app: &HandoverConfig,
    world: &World,
    cast: &mut Cast<'_>,
    base: &worldmodel::Pose,
    task: &Task,
    t: f64,
    out: &mut Commands,
    report: &mut Report,
) -> anyhow::Result<()> {
    let (g, r) = (cast.giver, cast.receiver);
    let since = task.since(t);
    let system = cast.robots[g].system.clone();
    // The view of the baton in the base frame (a Placement, held by the view while the laser
    // does not see it).
    let baton_in_base = world
        .pose(&system, &cast.robots[g].spec.base, &app.baton)
        .ok()
        .map(|p| p.translation.vector);
    let other = cast.robots[r].base_in(world, app, &system);
    let robots = &mut *cast.robots;
    match task.phase {
        Phase::Start => hold(out, &robots[g])?,
        Phase::Approach => {
            out.set_gripper(robots[g].index, app.gripper_open_m);
            // Where the view expects the baton: the estimate, else the prior.
            let Some(seen) = robots[g].expected_baton_in(world, app, &app.origin, None) else {
                hold(out, &robots[g])?;
                report.missing = Some("the giver's view has no idea where the baton is".into());
                return Ok(());
            };
            let baton = robots[g].steady_baton(seen);
            let here = base.translation.vector.xy();
            let other = other.map(|p| p.translation.vector.xy());
            let yaw = match robots[g].approach_yaw {
                Some(yaw) => yaw,
                None => {
                    let yaw = approach_yaw(app, &robots[g], here, baton.xy(), other);
                    robots[g].approach_yaw = Some(yaw);
                    yaw
                }
            };
            let goal = stand_off(app, &robots[g], baton.xy(), yaw);
            let mut obstacles = vec![(baton.xy(), 0.5 * app.clearance_m)];
            obstacles.extend(other.map(|o| (o, app.clearance_m)));
            let target = detour(here, goal, &obstacles);
            let error = robots[g].drive_to(out, app, base, target, yaw, app.approach_speed_mps)?;
            let seen = robots[g].last_detection_secs.is_some_and(|s| t - s < 0.5);
            if error < 0.01 && seen && target == goal {
                let s = *robots[g].settled_since.get_or_insert(t);
                if t - s > 1.0 {
                    report.event = Some(Event::AtPickup);
                }
            } else {
                robots[g].settled_since = None;
            }
        }
        Phase::Reach | Phase::Insert => {
            hold(out, &robots[g])?;
            let inserting = task.phase == Phase::Insert;
            // While reaching to the pre-grasp point the view's sightings of the baton are
            // gathered; the gripper moves in on the grasp point of their median, kept: near
            // the baton the arm and fingers occlude the pole's edges from the laser, and
            // the baton (a Placement) stays where it stands.
            let robot = &mut robots[g];
            let grasp = if inserting {
                robot.grasp_in_base
            } else {
                if let Some(baton) = baton_in_base {
                    robot.sightings.push(baton);
                }
                baton_in_base.map(|b| b + Vector3::new(0.0, 0.0, app.grasp_height_m))
            };
            let Some(grasp) = grasp else {
                report.missing = Some("the giver's view lost the baton".into());
                return Ok(());
            };
            let back = if inserting {
                insert_back_m(app, since)
            } else {
                app.pregrasp_offset_m
            };
            let pregrasp = grasp - robot.approach_dir(&grasp) * back;
            // To the pre-grasp point on a straight line from where the gripper was (a
            // joint-space swing from the folded arm passes over the baton's top).
            let from = match robot.reach_from {
                Some(from) => from,
                None => {
                    let from = robot.gripper_in_base(world).unwrap_or(pregrasp);
                    robot.reach_from = Some(from);
                    from
                }
            };
            let target = if inserting {
                pregrasp
            } else {
                along(&from, &pregrasp, app.reach_speed_mps * since)
            };
            robot.reach(out, &target)?;
            let open = robot
                .finger_gap(world)
                .is_some_and(|gap| gap > app.gripper_open_m - 0.005);
            let tolerance = if inserting { 0.006 } else { 0.01 };
            if since > 0.5
                && (!inserting || back == 0.0)
                && target == pregrasp
                && open
                && robot.gripper_at(world, &target, tolerance)
            {
                if inserting {
                    robot.last_fingers_m = None;
                    out.set_gripper(robot.index, app.gripper_closed_m);
                    report.event = Some(Event::Closing);
                } else {
                    let above = Vector3::new(0.0, 0.0, app.grasp_height_m);
                    let seen = median(&robot.sightings).map_or(grasp, |b| b + above);
                    robot.sightings.clear();
                    robot.reach_from = None;
                    robot.grasp_in_base = Some(seen);
                    report.event = Some(Event::AtPregrasp);
                }
            }
        }
        Phase::Close => {
            hold(out, &robots[g])?;
            match grip(world, &mut robots[g], app) {
                // Open and go round again from the pre-grasp point.
                Grip::Missed => {
                    out.set_gripper(robots[g].index, app.gripper_open_m);
                    report.event = Some(Event::Missed);
                }
                Grip::Holding if since > app.close_wait_secs => {
                    let prior = grasp_prior(world, &robots[g], &app.baton, app.grasp_height_m);
                    report.event = Some(Event::Holding { prior });
                }
                _ => {}
            }
        }
        Phase::Lift => {
            hold(out, &robots[g])?;
            let grasp = robots[g].carry_grasp()?;
            let fraction = since.min(1.0);
            let target = grasp + Vector3::new(0.0, 0.0, app.lift_m * fraction);
            robots[g].reach(out, &target)?;
            report.baton_bottom_m = Some(target.z - app.grasp_height_m);
            if fraction >= 1.0 && robots[g].gripper_at(world, &target, 0.01) {
                report.event = Some(Event::Lifted);
            }
        }
        Phase::Carry => {
            hold(out, &robots[g])?;
            let carrying = robots[g].carry_grasp()? + Vector3::new(0.0, 0.0, app.lift_m);
            let fraction = (since / 2.5).min(1.0);
            let target = carry_point(&robots[g], carrying, app, fraction);
            robots[g].reach(out, &target)?;
            if fraction >= 1.0 && robots[g].gripper_at(world, &target, 0.015) {
                carry_ready(app, world, robots, (g, r), g, report);
            }
        }
        Phase::Align => {
            let carrying = robots[g].carry_grasp()? + Vector3::new(0.0, 0.0, app.lift_m);
            let target = carry_point(&robots[g], carrying, app, 1.0);
            robots[g].reach(out, &target)?;
            align(app, world, robots, (g, r), base, out, report)?;
        }
        Phase::Cruise | Phase::Depart => {
            robots[g].cruise(out, app, base, app.cruise_speed_mps)?;
            if task.phase == Phase::Cruise {
                let carrying = robots[g].carry_grasp()? + Vector3::new(0.0, 0.0, app.lift_m);
                let target = carry_point(&robots[g], carrying, app, 1.0);
                robots[g].reach(out, &target)?;
            }
        }
        Phase::Engage
        | Phase::ReceiverInsert
        | Phase::ReceiverClose
        | Phase::Release
        | Phase::Retract => {
            robots[g].cruise(out, app, base, app.cruise_speed_mps)?;
            let carry_z_in_base = (robots[g].carry_grasp()? + Vector3::new(0.0, 0.0, app.lift_m)).z;
            // The giver keeps the baton at the handover point (its view). The point stands
            // still in Origin while both drive their lanes: when the view cannot tell it
            // this tick (the receiver's pose stale, a Vicon outage), the last one holds,
            // and the giver's own base pose (odometry) brings it into the base frame.
            // The meeting plan: the point is refined while the receiver waits at its
            // pre-grasp point, and kept from when it reaches in (an estimate of the other
            // robot extrapolated through an outage must not move the baton under its
            // fingers).
            let planning = task.phase == Phase::Engage;
            let h_g = handover_point(world, app, robots, &system).filter(|_| planning);
            // The point is still in Origin, but the view's estimate of it jitters with the
            // Vicon latency: smooth it (first order, time constant 0.5 s).
            let alpha = (1.0 / (app.control_rate_hz * 0.5)).min(1.0);
            let smoothed = match (robots[g].hold_point, h_g) {
                (Some(previous), Some(h)) => previous + (h - previous) * alpha,
                (Some(previous), None) => previous,
                (None, Some(h)) => h,
                // The view cannot tell the receiver now: the plan.
                (None, None) => handover_point(world, app, robots, &system).unwrap_or_else(|| {
                    planned_meeting(
                        &robots[g],
                        base,
                        app,
                        task.gap_by_plan(app.cruise_speed_mps, t),
                    )
                }),
            };
            robots[g].hold_point = Some(smoothed);
            // The gripper goes from where it carried the baton to the handover point on a
            // straight line at `reach_speed_mps` (the point is 20 cm and more from the carry
            // point: a jump there swings the arm and the baton with it), then follows it.
            let at = match robots[g].hold_at {
                Some(at) => at,
                None => {
                    let carrying = robots[g].carry_grasp()? + Vector3::new(0.0, 0.0, app.lift_m);
                    let carry = carry_point(&robots[g], carrying, app, 1.0);
                    (base * nalgebra::Point3::from(carry)).coords
                }
            };
            let step = app.reach_speed_mps / app.control_rate_hz;
            let towards = smoothed - at;
            let at = if towards.norm() > step {
                at + towards.normalize() * step
            } else {
                smoothed
            };
            robots[g].hold_at = Some(at);
            let mut target = robots[g].in_base(base, &at);
            target.z = carry_z_in_base;
            if task.phase == Phase::Retract {
                let back = robots[g].approach_dir(&target) * app.retract_m * (since / 0.5).min(1.0);
                target -= back;
            }
            robots[g].reach(out, &target)?;
            if task.phase == Phase::Release {
                // The receiver holds the baton: let go.
                out.set_gripper(robots[g].index, app.gripper_open_m);
                let open = robots[g]
                    .finger_gap(world)
                    .is_some_and(|gap| gap > app.baton_diameter_m + 0.005);
                if since > app.release_wait_secs && open {
                    report.event = Some(Event::Open);
                }
            }
        }
        Phase::Done | Phase::Failed => {}
    }
    report.grasp_in_base = robots[g].grasp_in_base;
    Ok(())
}

/// The receiver's control step.
fn receiver(
    app: &HandoverConfig,
    world: &World,
    cast: &mut Cast<'_>,
    base: &worldmodel::Pose,
    task: &Task,
    t: f64,
    out: &mut Commands,
    report: &mut Report,
) -> anyhow::Result<()> {
    let (g, r) = (cast.giver, cast.receiver);
    let since = task.since(t);
    let system = cast.robots[r].system.clone();
    let robots = &mut *cast.robots;
    // The giver's carrying height in its base frame, as the giver reported its grasp.
    let carry_z = task.giver_grasp_in_base.map(|grasp| grasp.z + app.lift_m);
    match task.phase {
        Phase::Start | Phase::Approach | Phase::Reach | Phase::Insert | Phase::Close => {
            hold(out, &robots[r])?;
        }
        Phase::Lift => {}
        Phase::Carry => {
            hold(out, &robots[r])?;
            let carry_z = carry_z.ok_or_else(|| anyhow::anyhow!("no grasp point"))?;
            let fraction = (since / 2.5).min(1.0);
            let ready = receiver_ready_point(&robots[r], app, carry_z);
            robots[r].reach(out, &ready)?;
            if fraction >= 1.0 && robots[r].gripper_at(world, &ready, 0.02) {
                carry_ready(app, world, robots, (g, r), r, report);
            }
        }
        Phase::Align => {
            let carry_z = carry_z.ok_or_else(|| anyhow::anyhow!("no grasp point"))?;
            let ready = receiver_ready_point(&robots[r], app, carry_z);
            robots[r].reach(out, &ready)?;
            align(app, world, robots, (r, g), base, out, report)?;
        }
        Phase::Cruise | Phase::Depart => {
            robots[r].cruise(out, app, base, app.cruise_speed_mps)?;
            // The gap of the arm mounts as this view has it.
            report.gap = mount_gap(world, &system, robots, app);
            if task.phase == Phase::Cruise {
                let carry_z = carry_z.ok_or_else(|| anyhow::anyhow!("no grasp point"))?;
                let ready = receiver_ready_point(&robots[r], app, carry_z);
                robots[r].reach(out, &ready)?;
            }
        }
        Phase::Engage
        | Phase::ReceiverInsert
        | Phase::ReceiverClose
        | Phase::Release
        | Phase::Retract => {
            robots[r].cruise(out, app, base, app.cruise_speed_mps)?;
            let carry_z_in_base = carry_z.ok_or_else(|| anyhow::anyhow!("no grasp point"))?;
            let planning = task.phase == Phase::Engage;
            // The receiver aims at the baton as its own laser track has it (its laser and its
            // odometry: no Vicon) when that is fresh and near the handover point, else at
            // the handover point of its view (the last one it knew when the view cannot
            // tell it now).
            if let Some(h) = handover_point(world, app, robots, &system)
                .filter(|_| planning || robots[r].meeting_point.is_none())
            {
                robots[r].meeting_point = Some(h);
            }
            let h_r = match robots[r].meeting_point {
                Some(h) => h,
                None => planned_meeting(
                    &robots[r],
                    base,
                    app,
                    task.gap_by_plan(app.cruise_speed_mps, t),
                ),
            };
            let robot = &mut robots[r];
            robot.meeting_point = Some(h_r);
            let Some(start_from_base) = robot.base_in_start(world) else {
                report.missing = Some("the receiver's view lost the giver".into());
                return Ok(());
            };
            let h_in_base = robot.in_base(base, &h_r);
            // The track is where the baton was at the detection's time, in the receiver's
            // Start Position; the baton stands about still there while both grippers hold
            // the handover point: brought into the base frame as the base is now.
            let to_base =
                |p: &Vector3<f64>| (start_from_base.inverse() * nalgebra::Point3::from(*p)).coords;
            let baton_in_base = robot
                .track_in_start(t, 1.0)
                .map(|p| to_base(&p))
                .filter(|p| (p - h_in_base).xy().norm() < app.handover_gate_m);
            // Without a fresh detection, or once closing, keep the last aim (in the Start
            // Position: the baton stays put there).
            let closing = !matches!(task.phase, Phase::Engage | Phase::ReceiverInsert);
            let kept = robot.last_aim.map(|p| to_base(&p));
            let mut aim = match (closing, baton_in_base, kept) {
                (true, _, Some(k)) | (false, None, Some(k)) => k,
                (_, Some(b), _) => b,
                (_, None, None) => h_in_base,
            };
            if !closing && baton_in_base.is_some() {
                robot.last_aim = Some((start_from_base * nalgebra::Point3::from(aim)).coords);
            }
            aim.z = carry_z_in_base - app.grasp_height_m + app.receiver_grasp_height_m;
            let target = match (task.phase, robot.grasp_in_base) {
                (Phase::Engage, _) => aim - robot.approach_dir(&aim) * app.pregrasp_offset_m,
                (Phase::ReceiverInsert, _) => {
                    aim - robot.approach_dir(&aim) * insert_back_m(app, since)
                }
                // Holding it: the gripper stays where it took the baton (base frame).
                (Phase::Release | Phase::Retract, Some(held)) => held,
                _ => aim,
            };
            robot.reach(out, &target)?;
            match task.phase {
                Phase::ReceiverInsert
                    if since > 0.5
                        && insert_back_m(app, since) == 0.0
                        && robot.gripper_at(world, &target, app.insert_tolerance_m) =>
                {
                    robot.last_fingers_m = None;
                    out.set_gripper(robot.index, app.gripper_closed_m);
                    report.event = Some(Event::Closing);
                }
                Phase::ReceiverClose => match grip(world, robot, app) {
                    // Open and reach in again from the pre-grasp point, aiming at the baton
                    // as the laser sees it next.
                    Grip::Missed => {
                        robot.last_aim = None;
                        out.set_gripper(robot.index, app.gripper_open_m);
                        report.event = Some(Event::Missed);
                    }
                    Grip::Holding if since > app.close_wait_secs => {
                        let prior =
                            grasp_prior(world, robot, &app.baton, app.receiver_grasp_height_m);
                        robot.grasp_in_base = Some(target);
                        report.event = Some(Event::Holding { prior });
                    }
                    _ => {}
                },
                _ => {}
            }
        }
        Phase::Done | Phase::Failed => {}
    }
    Ok(())
}

/// The carry phase's arm of robot `me` stands where it should: each view plans the lanes from
/// its estimates of both robots (a view that cannot tell the other robot now, stale in a
/// Vicon outage, waits).
fn carry_ready(
    app: &HandoverConfig,
    world: &World,
    robots: &mut [Robot],
    roles: (usize, usize),
    me: usize,
    report: &mut Report,
) {
    let plan = plan_lanes(world, app, robots, roles, &robots[me].system);
    let planned = plan.is_some();
    robots[me].plan = plan;
    report.event = Some(Event::CarryReady { planned });
}

/// Robot `i` drives to the start of its lane (robot `j` is the other); `Aligned` once it
/// stands there and its view sees `j` at the start of its own.
fn align(
    app: &HandoverConfig,
    world: &World,
    robots: &mut [Robot],
    (i, j): (usize, usize),
    base: &worldmodel::Pose,
    out: &mut Commands,
    report: &mut Report,
) -> anyhow::Result<()> {
    let Some(lanes) = robots[i].plan.clone() else {
        report.event = Some(Event::Failed("a view could not plan the lanes".into()));
        return Ok(());
    };
    let system = robots[i].system.clone();
    let here = base.translation.vector.xy();
    let other = robots[j].base_in(world, app, &system);
    let obstacles: Vec<_> = other
        .map(|o| (o.translation.vector.xy(), app.clearance_m))
        .into_iter()
        .collect();
    let lane = lanes[i];
    let target: Vector2<f64> = detour(here, lane.start, &obstacles);
    let error = robots[i].drive_to(out, app, base, target, lane.heading, app.approach_speed_mps)?;
    let other_there = other.is_some_and(|o| {
        (o.translation.vector.xy() - lanes[j].start).norm() < 0.08
            && wrap(yaw_of(&o) - lanes[j].heading).abs() < 0.1
    });
    if error < 0.02 && target == lane.start && other_there {
        report.event = Some(Event::Aligned);
    }
    Ok(())
}
