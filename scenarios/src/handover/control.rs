//! Each robot's controllers and what its view tells it. Every command a robot gets is
//! computed from its own system's view (poses of frames in that view: Vicon, odometry, laser,
//! joint encoders, gripper encoder); the simulator is only commanded, never read.
//!
//! Each phase advances on a condition read from the view (the arm reached its target as the
//! joint encoders say, the baton is where the laser says, the fingers stand on the baton as
//! the gripper encoder says), reported to the application ([`super::roles`]), and has a
//! timeout; a timeout or a view that goes without an estimate it needs for longer than
//! `lost_track_secs` ends the run as a failed run ([`super::Machine::failure`]), not as an
//! error. Nothing depends on the start layout: the giver
//! plans its approach from where its view expects the baton, and after the pick-up each robot
//! plans the meeting (a common lane axis through the midpoint of the two robots, antiparallel
//! lanes offset so that the baton, carried on each robot's left, meets) from its own view.

use anyhow::Context;
use nalgebra::{Rotation2, Vector2, Vector3};
use worldmodel::{Error as ModelError, Model, Pose, World, yaw_of};

use super::{Commands, HandoverConfig, RobotSpec};
use crate::ArmChain;

mod fingers;
mod planning;

#[cfg(test)]
use fingers::classify_fingers;
pub(super) use fingers::{Grip, grasp_prior, grip};
use fingers::{finger_positions, finger_relations};
pub(super) use planning::{
    approach_yaw, carry_point, detour, hold, mount_gap, plan_lanes, planned_meeting,
    receiver_ready_point, stand_off,
};

/// A track younger than this is live when the model gives the laser no `max_age_secs`, s.
const DEFAULT_TRACK_MAX_AGE_SECS: f64 = 0.5;

/// A robot's own laser track of the baton: where its last accepted pole detection put the
/// baton, in the robot's Start Position frame (its odometry frame, independent of Vicon),
/// and the detection's time stamp.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Track {
    in_start: Vector3<f64>,
    stamp_secs: f64,
}

/// One lane: where it starts and the heading along it, in Origin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Lane {
    pub(super) start: Vector2<f64>,
    pub(super) heading: f64,
}

/// The system a robot's view is: the first system that receives its laser in the model.
pub(super) fn system_of_laser(model: &Model, laser: &str) -> Option<String> {
    model
        .observation_of(laser)
        .ok()
        .and_then(|id| model.observation(id))
        .and_then(|o| o.systems.first().cloned())
}

/// One robot as the application drives it.
#[derive(Debug)]
pub struct Robot {
    /// Its frames and sensors.
    pub spec: RobotSpec,
    /// The system whose view it acts on (from the model: the receiver of its laser).
    pub system: String,
    /// Its arm, derived from the model.
    pub chain: ArmChain,
    /// Last commanded joint angles (empty until the joint encoders' first reading).
    pub q: Vec<f64>,
    /// Time stamp of its last pole detection.
    pub last_detection_secs: Option<f64>,
    /// Its own laser track of the baton: where the last accepted pole detection put it.
    track: Option<Track>,
    /// A track older than this is lost (the laser observation's `max_age_secs`), s.
    track_max_age_secs: f64,
    /// Heading and a point of the lane it holds while driving (in Origin).
    pub(super) lane: Option<(f64, Vector2<f64>)>,
    /// Grasp point in the base frame, kept from the close command.
    pub(super) grasp_in_base: Option<Vector3<f64>>,
    /// The baton in the base frame as the view saw it at each tick of the current reach.
    pub(super) sightings: Vec<Vector3<f64>>,
    /// The baton in Origin as the view saw it at the last [`STEADY_TICKS`] ticks of the
    /// approach (it stands still: a Placement).
    steady: std::collections::VecDeque<Vector3<f64>>,
    /// Where the gripper was (base frame) when the current reach began.
    pub(super) reach_from: Option<Vector3<f64>>,
    /// The smoothed handover point this robot holds the baton at (giver), in Origin.
    pub(super) hold_point: Option<Vector3<f64>>,
    /// Where the giver's gripper holds the baton on its way to the handover point, in
    /// Origin (from the carry point, at `reach_speed_mps`).
    pub(super) hold_at: Option<Vector3<f64>>,
    /// The handover point as this robot's view last knew it, in Origin (kept while the view
    /// cannot tell it, e.g. the other robot's pose stale in a Vicon outage).
    pub(super) meeting_point: Option<Vector3<f64>>,
    /// The receiver's last aim from its laser, in its Start Position frame (odometry).
    pub(super) last_aim: Option<Vector3<f64>>,
    /// Finger positions at the last control step (the gripper encoder, per the view), m.
    pub(super) last_fingers_m: Option<[f64; 2]>,
    /// The fingers' Dynamic Connections `(from, to)` (prismatic, from the gripper frame).
    fingers: [(String, String); 2],
    /// Joint limits (lower, upper), rad, from the robot's specification.
    limits_rad: Vec<(f64, f64)>,
    /// The heading it takes the baton from (giver), chosen once.
    pub(super) approach_yaw: Option<f64>,
    /// Since when it stands settled at its goal, s (reset at every phase).
    pub(super) settled_since: Option<f64>,
    /// The lanes (per robot index) its view planned for the meeting.
    pub(super) plan: Option<Vec<Lane>>,
    /// Its index in `[application.robots]`: the robot its commands address.
    pub index: usize,
    /// The phase (and when it was entered) of the last task it followed.
    followed: Option<(super::machine::Phase, f64)>,
}

impl Robot {
    /// The robot of `spec`, with its arm chain and fingers derived from the model and its
    /// system from the model (the system that receives its laser).
    pub fn new(
        spec: RobotSpec,
        index: usize,
        model: &Model,
        app: &HandoverConfig,
    ) -> anyhow::Result<Self> {
        let system = system_of_laser(model, &spec.laser).with_context(|| {
            format!(
                "robot `{}`: no system receives its laser `{}` in the model",
                spec.name, spec.laser
            )
        })?;
        let chain = ArmChain::from_model(model, &spec.base, &spec.gripper)?;
        let track_max_age_secs = model
            .observation_of(&spec.laser)
            .ok()
            .and_then(|id| model.observation(id))
            .and_then(|o| o.max_age_secs)
            .unwrap_or(DEFAULT_TRACK_MAX_AGE_SECS);
        let fingers = finger_relations(model, &spec.gripper)?;
        let limits = &app.arm.joint_limits_rad;
        anyhow::ensure!(
            limits.len() == chain.joints(),
            "application.arm.joint_limits_rad lists {} joints; the arm of `{}` in the model has {}",
            limits.len(),
            spec.name,
            chain.joints()
        );
        let limits_rad = limits.iter().map(|[lo, hi]| (*lo, *hi)).collect();
        Ok(Self {
            spec,
            system,
            chain,
            q: Vec::new(),
            last_detection_secs: None,
            track: None,
            track_max_age_secs,
            lane: None,
            grasp_in_base: None,
            sightings: Vec::new(),
            steady: std::collections::VecDeque::new(),
            reach_from: None,
            last_fingers_m: None,
            fingers,
            hold_point: None,
            hold_at: None,
            meeting_point: None,
            last_aim: None,
            limits_rad,
            approach_yaw: None,
            settled_since: None,
            plan: None,
            index,
            followed: None,
        })
    }

    /// Takes the application's task for this tick: at a new phase, what is kept per phase
    /// starts afresh, and the lane it planned becomes the one it holds when the cruise begins.
    pub(super) fn follow(&mut self, task: &super::Task) {
        let now = (task.phase, task.entered_secs);
        if self.followed == Some(now) {
            return;
        }
        self.followed = Some(now);
        self.settled_since = None;
        self.steady.clear();
        if task.phase == super::machine::Phase::Cruise
            && let Some(lane) = self.plan.as_ref().and_then(|l| l.get(self.index))
        {
            self.lane = Some((lane.heading, lane.start));
        }
    }

    /// Its grasp point in its base frame (kept from the reach).
    ///
    /// # Errors
    /// It has none yet (a bug: only phases after the grasp ask).
    pub(super) fn carry_grasp(&self) -> anyhow::Result<Vector3<f64>> {
        self.grasp_in_base.context("no grasp point")
    }

    /// Where its laser track puts the baton (in its Start Position frame), when the track is
    /// younger than `max_age_secs` at `t`.
    pub(super) fn track_in_start(&self, t: f64, max_age_secs: f64) -> Option<Vector3<f64>> {
        self.track
            .filter(|tr| t - tr.stamp_secs < max_age_secs)
            .map(|tr| tr.in_start)
    }

    /// Where this view expects the baton, in `frame`: its estimate (a Placement's prior
    /// until data correct it: the estimators answer it); else the handover point. The pole
    /// detection searches there (in the Sensor frame).
    pub fn expected_baton_in(
        &self,
        world: &World,
        app: &HandoverConfig,
        frame: &str,
        handover_point: Option<Vector3<f64>>,
    ) -> Option<Vector3<f64>> {
        let system = &self.system;
        if let Ok(p) = world.pose(system, frame, &app.baton) {
            return Some(p.translation.vector);
        }
        let frame_from_origin = world.pose(system, frame, &app.origin).ok()?;
        handover_point.map(|h| (frame_from_origin * nalgebra::Point3::from(h)).coords)
    }

    /// The median of the view's last [`STEADY_TICKS`] estimates of a baton that stands still
    /// (on the floor, a Placement), `seen` the one of this tick: each estimate carries one
    /// scan's noise, and a goal derived from it would move with every scan (a base that
    /// must stand settled at it never would, with a noisier laser).
    pub(super) fn steady_baton(&mut self, seen: Vector3<f64>) -> Vector3<f64> {
        if self.steady.len() == STEADY_TICKS {
            self.steady.pop_front();
        }
        self.steady.push_back(seen);
        median(self.steady.make_contiguous()).unwrap_or(seen)
    }

    /// Where to look for the baton in a scan stamped `stamp_secs`, in the Sensor frame, and
    /// how far around it (m). With a track younger than the laser observation's
    /// `max_age_secs`: the track, gated by `track_gate_m` (a cluster farther off is another
    /// object: the base of the other robot, a finger); else, when `acquire`,
    /// [`Self::expected_baton_in`] within the pole detection's `search_radius_m`. While its
    /// own gripper holds the baton: the grasp through the arm chain, gated.
    pub fn baton_search(
        &self,
        world: &World,
        app: &HandoverConfig,
        handover_point: Option<Vector3<f64>>,
        stamp_secs: f64,
        search_radius_m: f64,
        acquire: bool,
    ) -> Option<(Vector3<f64>, f64)> {
        if let Some(held) = self.held_baton_in(world, app, &self.spec.sensor) {
            return Some((held, app.track_gate_m));
        }
        let tracked = self
            .track
            .filter(|tr| stamp_secs - tr.stamp_secs < self.track_max_age_secs)
            .and_then(|tr| {
                let start_from_sensor = self.own_pose_at(world, &self.spec.sensor, stamp_secs)?;
                let p = start_from_sensor.inverse() * nalgebra::Point3::from(tr.in_start);
                Some((p.coords, app.track_gate_m))
            });
        // Without the view's handover point now, the meeting point this robot keeps.
        let handover_point = handover_point.or(self.meeting_point);
        tracked.or_else(|| {
            self.expected_baton_in(world, app, &self.spec.sensor, handover_point)
                .map(|e| (e, search_radius_m))
                .filter(|_| acquire)
        })
    }

    /// The baton's frame origin (its bottom centre) in the Sensor frame from a pole
    /// detection (the pole's centre where the scan plane cuts it) and the height of the
    /// bottom above the floor by the plan (`bottom_m`; the base stands on the floor, the
    /// baton upright).
    pub fn baton_origin_in_sensor(
        &self,
        world: &World,
        centre_in_sensor: &Vector3<f64>,
        bottom_m: f64,
    ) -> Vector3<f64> {
        let sensor_height_m = world
            .pose(&self.system, &self.spec.base, &self.spec.sensor)
            .map_or(0.0, |p| p.translation.vector.z);
        Vector3::new(
            centre_in_sensor.x,
            centre_in_sensor.y,
            bottom_m - sensor_height_m,
        )
    }

    /// Where the baton is in `frame` while this robot's own gripper holds it, per its view
    /// (the grasp Placement's estimate, or its prior until a scan has corrected it, through
    /// the arm chain). `None` while it does not hold it.
    fn held_baton_in(
        &self,
        world: &World,
        app: &HandoverConfig,
        frame: &str,
    ) -> Option<Vector3<f64>> {
        world
            .model()
            .relation_between_names(&self.spec.gripper, &app.baton)
            .ok()?;
        let p = world.pose(&self.system, frame, &app.baton).ok()?;
        Some(p.translation.vector)
    }

    /// Takes a pole detection (the baton's centre in the Sensor frame, scan stamped
    /// `stamp_secs`) into the track.
    pub fn accept_detection(
        &mut self,
        world: &World,
        stamp_secs: f64,
        centre_in_sensor: &Vector3<f64>,
    ) {
        self.last_detection_secs = Some(stamp_secs);
        if let Some(start_from_sensor) = self.own_pose_at(world, &self.spec.sensor, stamp_secs) {
            self.track = Some(Track {
                in_start: (start_from_sensor * nalgebra::Point3::from(*centre_in_sensor)).coords,
                stamp_secs,
            });
        }
    }

    /// The pose of one of this robot's frames in its Start Position frame (odometry and the
    /// robot's own static and joint relations only: no Vicon) at `t_secs`; the present pose
    /// where the view answers no queries at a time (the cycle estimator: its latest data).
    fn own_pose_at(&self, world: &World, frame: &str, t_secs: f64) -> Option<Pose> {
        match world.pose_at(&self.system, &self.spec.start, frame, t_secs) {
            Ok(p) => Some(p),
            Err(ModelError::TimeQueryUnsupported { .. }) => {
                world.pose(&self.system, &self.spec.start, frame).ok()
            }
            Err(_) => None,
        }
    }

    /// The base in its Start Position frame now, per this view (odometry).
    pub(super) fn base_in_start(&self, world: &World) -> Option<Pose> {
        world
            .pose(&self.system, &self.spec.start, &self.spec.base)
            .ok()
    }

    /// The arm mount of this robot in Origin, per `system`'s view.
    pub(super) fn mount_in_origin(
        &self,
        world: &World,
        app: &HandoverConfig,
        system: &str,
    ) -> Option<Vector3<f64>> {
        let origin_from_base = self.base_in(world, app, system)?;
        Some((origin_from_base * nalgebra::Point3::from(self.chain.mount_point())).coords)
    }

    /// This robot's base in Origin, per `system`'s view. In a Vicon outage the robot's own
    /// view still tells it: its Start Position is a Placement, held at its last value, and
    /// odometry moves the base in it (paper Fig. 6); another robot's view cannot (stale).
    pub(super) fn base_in(
        &self,
        world: &World,
        app: &HandoverConfig,
        system: &str,
    ) -> Option<Pose> {
        world.pose(system, &app.origin, &self.spec.base).ok()
    }

    /// Drives the base towards `target` (x, y in Origin) with heading `yaw`, at most `speed`.
    /// Returns the remaining error: the distance, or 0.3 m per radian of heading error.
    pub(super) fn drive_to(
        &self,
        out: &mut Commands,
        app: &HandoverConfig,
        base: &Pose,
        target: Vector2<f64>,
        yaw: f64,
        speed: f64,
    ) -> anyhow::Result<f64> {
        let here = base.translation.vector.xy();
        let heading = yaw_of(base);
        let error_in_base = Rotation2::new(-heading) * (target - here);
        let mut v = error_in_base * app.position_gain_per_s;
        if v.norm() > speed {
            v *= speed / v.norm();
        }
        let yaw_error = wrap(yaw - heading);
        let w = (yaw_error * app.yaw_gain_per_s).clamp(-1.0, 1.0);
        out.set_base_twist(self.index, v.x, v.y, w);
        Ok(error_in_base.norm().max(yaw_error.abs() * 0.3))
    }

    /// Drives along its lane: forward at `speed`, correcting drift off the lane's line.
    pub(super) fn cruise(
        &mut self,
        out: &mut Commands,
        app: &HandoverConfig,
        base: &Pose,
        speed: f64,
    ) -> anyhow::Result<()> {
        let (yaw, point) = *self
            .lane
            .get_or_insert((yaw_of(base), base.translation.vector.xy()));
        let heading = yaw_of(base);
        let offset = base.translation.vector.xy() - point;
        let lateral = Rotation2::new(-yaw) * offset;
        let vy_world =
            Rotation2::new(yaw) * Vector2::new(0.0, -lateral.y * app.position_gain_per_s);
        let v_world = Rotation2::new(yaw) * Vector2::new(speed, 0.0) + vy_world;
        let v = Rotation2::new(-heading) * v_world;
        let w = (wrap(yaw - heading) * app.yaw_gain_per_s).clamp(-1.0, 1.0);
        out.set_base_twist(self.index, v.x, v.y, w);
        Ok(())
    }

    /// Puts the gripper at `target_in_base` (side grasp), continuing from the last solution
    /// while it keeps the arm turned towards the target (elbow up), else starting afresh.
    pub(super) fn reach(
        &mut self,
        out: &mut Commands,
        target_in_base: &Vector3<f64>,
    ) -> anyhow::Result<()> {
        let mount = self.chain.mount_point();
        let towards = (target_in_base - mount).xy();
        let facing = towards.y.atan2(towards.x);
        let residual =
            |q: &[f64]| (self.chain.forward(q).translation.vector - target_in_base).norm();
        let faces = |q: &[f64]| q.first().is_some_and(|q1| wrap(q1 - facing).abs() < 1.0);
        let mut q = self
            .chain
            .solve_side_grasp(target_in_base, &self.q, &self.limits_rad);
        if residual(&q) > 1e-3 || !faces(&q) {
            let seed = [facing, 0.6, 0.9, 0.07, 0.0];
            let fresh = self
                .chain
                .solve_side_grasp(target_in_base, &seed, &self.limits_rad);
            if !faces(&q) || residual(&fresh) + 1e-3 < residual(&q) {
                q = fresh;
            }
        }
        self.q = q;
        let mut angles = [0.0; sim::ARM_JOINT_COUNT];
        for (a, v) in angles.iter_mut().zip(&self.q) {
            *a = *v;
        }
        out.set_arm_targets(self.index, angles);
        Ok(())
    }

    /// A point in Origin expressed in this robot's base frame (per its view).
    pub(super) fn in_base(&self, base: &Pose, p_in_origin: &Vector3<f64>) -> Vector3<f64> {
        (base.inverse() * nalgebra::Point3::from(*p_in_origin)).coords
    }

    /// The horizontal unit vector from the arm mount to a point in the base frame.
    pub(super) fn approach_dir(&self, p_in_base: &Vector3<f64>) -> Vector3<f64> {
        let d = (p_in_base - self.chain.mount_point()).xy();
        let d = d
            .try_normalize(1e-9)
            .unwrap_or_else(|| Vector2::new(1.0, 0.0));
        Vector3::new(d.x, d.y, 0.0)
    }

    /// The gripper in the base frame, per this view (joint encoders).
    pub(super) fn gripper_in_base(&self, world: &World) -> Option<Vector3<f64>> {
        world
            .pose(&self.system, &self.spec.base, &self.spec.gripper)
            .ok()
            .map(|p| p.translation.vector)
    }

    /// Whether the gripper is within `tolerance_m` of `target_in_base` (joint encoders).
    pub(super) fn gripper_at(
        &self,
        world: &World,
        target_in_base: &Vector3<f64>,
        tolerance_m: f64,
    ) -> bool {
        self.gripper_in_base(world)
            .is_some_and(|p| (p - target_in_base).norm() < tolerance_m)
    }

    /// The finger gap as the gripper encoder says (per the view), m.
    pub(super) fn finger_gap(&self, world: &World) -> Option<f64> {
        finger_positions(world, self).map(|f| f[0] + f[1])
    }
}

/// The point `distance_m` from `from` towards `to` on the straight line between them, or
/// `to` once that is nearer.
pub(super) fn along(from: &Vector3<f64>, to: &Vector3<f64>, distance_m: f64) -> Vector3<f64> {
    let d = to - from;
    let length = d.norm();
    if distance_m >= length {
        *to
    } else {
        from + d * (distance_m / length)
    }
}

/// How many control ticks of estimates [`Robot::steady_baton`] takes the median of (1 s at
/// the shipped 20 Hz: ten scans of a 10 Hz laser).
const STEADY_TICKS: usize = 20;

/// The component-wise median of points (`None` for none).
pub(super) fn median(points: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    if points.is_empty() {
        return None;
    }
    let mut m = Vector3::zeros();
    for axis in 0..3 {
        let mut v: Vec<f64> = points.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        m[axis] = v[v.len() / 2];
    }
    Some(m)
}

/// How far short of the grasp point the gripper's target is `since_secs` into moving in
/// from the pre-grasp point (straight, at `insert_speed_mps`), m.
pub(super) fn insert_back_m(app: &HandoverConfig, since_secs: f64) -> f64 {
    (app.pregrasp_offset_m - app.insert_speed_mps * since_secs).max(0.0)
}

pub(super) fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// The point midway between the arm mounts of all robots, in Origin, per `system`'s view.
pub fn handover_point(
    world: &World,
    app: &HandoverConfig,
    robots: &[Robot],
    system: &str,
) -> Option<Vector3<f64>> {
    let mut sum = Vector3::zeros();
    for robot in robots {
        sum += robot.mount_in_origin(world, app, system)?;
    }
    Some(sum / robots.len().max(1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grasp_needs_both_fingers_stopped_on_the_baton() {
        let (d, closed) = (0.03, 0.0);
        // Both pads 15 mm from the centre, stopped: held.
        assert_eq!(
            classify_fingers([0.015, 0.015], true, d, closed),
            Grip::Holding
        );
        // Off centre by 17 mm (the old failure): one pad stalled at 32 mm, the other closed
        // to its end past the baton; the gap alone (0.032) would pass.
        assert_eq!(
            classify_fingers([0.032, 0.0001], true, d, closed),
            Grip::Missed
        );
        // Still moving.
        assert_eq!(
            classify_fingers([0.015, 0.015], false, d, closed),
            Grip::Closing
        );
        // Closed on nothing.
        assert_eq!(
            classify_fingers([0.0001, 0.0002], true, d, closed),
            Grip::Missed
        );
    }

    #[test]
    fn detour_goes_round_an_obstacle_on_the_path_and_not_round_one_beside_it() {
        let (from, goal) = (Vector2::new(0.0, 0.0), Vector2::new(4.0, 0.0));
        // In the way, slightly left of the line: pass it on the right, clearance + 0.15.
        let w = detour(from, goal, &[(Vector2::new(2.0, 0.1), 0.9)]);
        assert!((w - Vector2::new(2.0, 0.1 - 1.05)).norm() < 1e-12, "{w}");
        // 1 m beside the line: straight on.
        assert_eq!(detour(from, goal, &[(Vector2::new(2.0, 1.0), 0.9)]), goal);
        // Behind the start, or beyond the goal: straight on.
        assert_eq!(detour(from, goal, &[(Vector2::new(-1.0, 0.0), 0.9)]), goal);
        assert_eq!(detour(from, goal, &[(Vector2::new(5.5, 0.0), 0.9)]), goal);
    }

    #[test]
    fn wrap_keeps_angles_in_minus_pi_to_pi() {
        assert!(
            (wrap(3.0 * std::f64::consts::PI - 0.1) - (std::f64::consts::PI - 0.1)).abs() < 1e-12
        );
        assert!((wrap(-0.5) + 0.5).abs() < 1e-12);
    }
}
