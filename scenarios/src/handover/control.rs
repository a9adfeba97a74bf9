//! The handover's phases and each robot's controllers. Every command a robot gets is
//! computed from its own world view (poses of frames in that view: Vicon, odometry, laser,
//! joint encoders, gripper encoder); the simulator is only commanded, never read.
//!
//! Each phase advances on a condition read from the view (the arm reached its target as the
//! joint encoders say, the baton is where the laser says, the fingers stand on the baton as
//! the gripper encoder says) and has a timeout; a timeout or a view that goes without an
//! estimate it needs for longer than `lost_track_secs` ends the run as a failed run
//! ([`Machine::failure`]), not as an error. Nothing depends on the start layout: the giver
//! plans its approach from where its view expects the baton, and after the pick-up each robot
//! plans the meeting (a common lane axis through the midpoint of the two robots, antiparallel
//! lanes offset so that the baton, carried on each robot's left, meets) from its own view.

use anyhow::Context;
use nalgebra::{Rotation2, Vector2, Vector3};
use worldmodel::{Error as ModelError, Model, PlacementDof, Pose, RelationKind, World, yaw_of};

use super::{HandoverConfig, RobotSpec};
use crate::ArmChain;

/// Where the application is in the handover.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for the views: each robot's base pose and arm angles.
    Start,
    /// The giver drives to the pick-up pose by the baton.
    Approach,
    /// The giver's gripper goes to the pre-grasp point in front of the baton.
    Reach,
    /// The gripper moves in around the baton.
    Insert,
    /// The gripper closes; then the grasp topology change.
    Close,
    /// The baton is lifted.
    Lift,
    /// The baton is carried to the giver's side; the receiver readies its arm.
    Carry,
    /// Both robots drive to the starts of the lanes they planned.
    Align,
    /// Both robots drive along their lanes towards each other.
    Cruise,
    /// The receiver's gripper waits at its pre-grasp point by the handover point.
    Engage,
    /// The receiver moves in.
    ReceiverInsert,
    /// The receiver closes; then its placement is added.
    ReceiverClose,
    /// The giver opens; then its placement is removed.
    Release,
    /// The giver backs off.
    Retract,
    /// Arms still; both drive on until they are apart.
    Depart,
    /// The handover is complete; the bases stand.
    Done,
    /// The application gave up ([`Machine::failure`] says why).
    Failed,
}

impl Phase {
    /// The phase's name in failure reasons.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Start => "start",
            Phase::Approach => "approach",
            Phase::Reach => "reach",
            Phase::Insert => "insert",
            Phase::Close => "close",
            Phase::Lift => "lift",
            Phase::Carry => "carry",
            Phase::Align => "align",
            Phase::Cruise => "cruise",
            Phase::Engage => "engage",
            Phase::ReceiverInsert => "receiver insert",
            Phase::ReceiverClose => "receiver close",
            Phase::Release => "release",
            Phase::Retract => "retract",
            Phase::Depart => "depart",
            Phase::Done => "done",
            Phase::Failed => "failed",
        }
    }

    fn drives(self) -> bool {
        matches!(
            self,
            Phase::Approach | Phase::Align | Phase::Cruise | Phase::Depart
        )
    }
}

/// A grasp that misses this many times fails the run.
const GRASP_TRIES: u32 = 3;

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
struct Lane {
    start: Vector2<f64>,
    heading: f64,
}

/// The state of the application between control ticks.
#[derive(Clone, Debug)]
pub struct Machine {
    /// The current phase.
    pub phase: Phase,
    /// When it was entered, s.
    pub entered_secs: f64,
    /// Why the application gave up (`phase: cause`), once it has.
    pub failure: Option<String>,
    /// When the application reached [`Phase::Done`] or [`Phase::Failed`], s.
    pub finished_secs: Option<f64>,
    /// The application completed the handover (both topology changes).
    pub handed_over: bool,
    approach_yaw: Option<f64>,
    settled_since: Option<f64>,
    missing_since: Option<f64>,
    /// Missed grasps so far, per role (`giver`, `receiver`).
    retries: Vec<(&'static str, u32)>,
    /// Height of the baton's bottom (its frame's origin) above the floor by the plan: 0
    /// standing, the giver's grasp height less `grasp_height_m` once lifted, m. The laser
    /// measures the pole where its plane cuts it; this gives the detection its height.
    pub baton_bottom_m: f64,
    /// The arm mounts' gap along the lanes as the receiver's view last told it, and when.
    last_gap: Option<(f64, f64)>,
    /// Per robot index: the lanes (per robot index) it planned from its own view.
    plans: Vec<Option<Vec<Lane>>>,
}

impl Default for Machine {
    fn default() -> Self {
        Self {
            phase: Phase::Start,
            entered_secs: 0.0,
            failure: None,
            finished_secs: None,
            handed_over: false,
            approach_yaw: None,
            settled_since: None,
            missing_since: None,
            retries: Vec::new(),
            last_gap: None,
            baton_bottom_m: 0.0,
            plans: Vec::new(),
        }
    }
}

impl Machine {
    fn enter(&mut self, phase: Phase, t: f64) {
        if std::env::var_os("HANDOVER_TRACE").is_some() {
            eprintln!("{t:7.3} s  {} -> {}", self.phase.name(), phase.name());
        }
        self.phase = phase;
        self.entered_secs = t;
        self.settled_since = None;
        self.missing_since = None;
        if matches!(phase, Phase::Done | Phase::Failed) {
            self.finished_secs = Some(t);
        }
    }

    fn fail(&mut self, t: f64, cause: &str) {
        let reason = format!("{}: {cause}", self.phase.name());
        if std::env::var_os("HANDOVER_TRACE").is_some() {
            eprintln!("{t:7.3} s  FAILED {reason}");
        }
        self.failure = Some(reason);
        self.enter(Phase::Failed, t);
    }

    /// Something the phase needs is missing from a view this tick: wait, and fail once it
    /// has been missing for `lost_track_secs`.
    fn missing(&mut self, app: &HandoverConfig, t: f64, cause: &str) {
        let since = *self.missing_since.get_or_insert(t);
        if t - since > app.lost_track_secs {
            self.fail(t, cause);
        }
    }

    /// A grasp by `robot` (in `role`) missed: open its gripper and go back to `phase`, or
    /// fail the run after [`GRASP_TRIES`] misses of that role.
    fn retry(
        &mut self,
        sim: &mut sim::World,
        app: &HandoverConfig,
        robot: &Robot,
        role: &'static str,
        phase: Phase,
        t: f64,
    ) -> anyhow::Result<()> {
        let misses = match self.retries.iter_mut().find(|(r, _)| *r == role) {
            Some((_, n)) => {
                *n += 1;
                *n
            }
            None => {
                self.retries.push((role, 1));
                1
            }
        };
        if misses >= GRASP_TRIES {
            self.fail(
                t,
                &format!("the {role}'s fingers missed the baton {misses} times"),
            );
        } else {
            sim.set_gripper(robot.sim_index, app.gripper_open_m)?;
            self.enter(phase, t);
        }
        Ok(())
    }

    /// The arm mounts' gap at `t` by the plan: the last gap the receiver's view told, the
    /// robots closing it at twice the cruise speed since.
    fn gap_by_plan(&self, app: &HandoverConfig, t: f64) -> Option<f64> {
        self.last_gap
            .map(|(gap, at)| gap - 2.0 * app.cruise_speed_mps * (t - at))
    }

    /// Whether the run can end: `settle_secs` after success, at once after a failure.
    pub fn finished(&self, app: &HandoverConfig, t: f64) -> bool {
        match (self.phase, self.finished_secs) {
            (Phase::Failed, Some(_)) => true,
            (_, Some(s)) => t - s >= app.settle_secs,
            _ => false,
        }
    }
}

/// What happened, for the metrics (ground truth, never read by the application).
#[derive(Clone, Debug, Default)]
pub struct Outcome {
    /// The baton was lifted off the floor by a gripper.
    pub lifted: bool,
    /// The baton touched the floor after it was lifted.
    pub floor_after_pickup: bool,
}

/// One robot as the application drives it.
#[derive(Debug)]
pub struct Robot {
    /// Its frames and sensors.
    pub spec: RobotSpec,
    /// The system whose view it acts on (from the model: the receiver of its laser).
    pub system: String,
    /// Its index in the simulator.
    pub sim_index: usize,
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
    lane: Option<(f64, Vector2<f64>)>,
    /// Grasp point in the base frame, kept from the close command.
    grasp_in_base: Option<Vector3<f64>>,
    /// The baton in the base frame as the view saw it at each tick of the current reach.
    sightings: Vec<Vector3<f64>>,
    /// Where the gripper was (base frame) when the current reach began.
    reach_from: Option<Vector3<f64>>,
    /// The smoothed handover point this robot holds the baton at (giver), in Origin.
    hold_point: Option<Vector3<f64>>,
    /// The handover point as this robot's view last knew it, in Origin (kept while the view
    /// cannot tell it, e.g. the other robot's pose stale in a Vicon outage).
    meeting_point: Option<Vector3<f64>>,
    /// The receiver's last aim from its laser, in its Start Position frame (odometry).
    last_aim: Option<Vector3<f64>>,
    /// Finger positions at the last control step (the gripper encoder, per the view), m.
    last_fingers_m: Option<[f64; 2]>,
    /// The fingers' Dynamic Connections `(from, to)` (prismatic, from the gripper frame).
    fingers: [(String, String); 2],
    /// Joint limits (lower, upper), rad, from the robot's specification.
    limits_rad: Vec<(f64, f64)>,
}

impl Robot {
    /// The robot of `spec`, with its arm chain and fingers derived from the model and its
    /// system from the model (the system that receives its laser).
    pub fn new(
        spec: RobotSpec,
        model: &Model,
        sim: &sim::World,
        arm: &sim::ArmConfig,
    ) -> anyhow::Result<Self> {
        let sim_index = sim
            .robot_index(&spec.name)
            .with_context(|| format!("no simulated robot `{}`", spec.name))?;
        let system = model
            .observation_of(&spec.laser)
            .ok()
            .and_then(|id| model.observation(id))
            .and_then(|o| o.systems.first().cloned())
            .with_context(|| {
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
        let limits_rad = arm
            .joints
            .iter()
            .map(|j| (j.lower_rad, j.upper_rad))
            .collect();
        Ok(Self {
            spec,
            system,
            sim_index,
            chain,
            q: Vec::new(),
            last_detection_secs: None,
            track: None,
            track_max_age_secs,
            lane: None,
            grasp_in_base: None,
            sightings: Vec::new(),
            reach_from: None,
            last_fingers_m: None,
            fingers,
            hold_point: None,
            meeting_point: None,
            last_aim: None,
            limits_rad,
        })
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
    fn base_in_start(&self, world: &World) -> Option<Pose> {
        world
            .pose(&self.system, &self.spec.start, &self.spec.base)
            .ok()
    }

    /// The arm mount of this robot in Origin, per `system`'s view.
    fn mount_in_origin(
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
    fn base_in(&self, world: &World, app: &HandoverConfig, system: &str) -> Option<Pose> {
        world.pose(system, &app.origin, &self.spec.base).ok()
    }

    /// Drives the base towards `target` (x, y in Origin) with heading `yaw`, at most `speed`.
    /// Returns the remaining error: the distance, or 0.3 m per radian of heading error.
    fn drive_to(
        &self,
        sim: &mut sim::World,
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
        sim.set_base_twist(self.sim_index, v.x, v.y, w)?;
        Ok(error_in_base.norm().max(yaw_error.abs() * 0.3))
    }

    /// Drives along its lane: forward at `speed`, correcting drift off the lane's line.
    fn cruise(
        &mut self,
        sim: &mut sim::World,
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
        sim.set_base_twist(self.sim_index, v.x, v.y, w)?;
        Ok(())
    }

    /// Puts the gripper at `target_in_base` (side grasp), continuing from the last solution
    /// while it keeps the arm turned towards the target (elbow up), else starting afresh.
    fn reach(&mut self, sim: &mut sim::World, target_in_base: &Vector3<f64>) -> anyhow::Result<()> {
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
        sim.set_arm_targets(self.sim_index, angles)?;
        Ok(())
    }

    /// A point in Origin expressed in this robot's base frame (per its view).
    fn in_base(&self, base: &Pose, p_in_origin: &Vector3<f64>) -> Vector3<f64> {
        (base.inverse() * nalgebra::Point3::from(*p_in_origin)).coords
    }

    /// The horizontal unit vector from the arm mount to a point in the base frame.
    fn approach_dir(&self, p_in_base: &Vector3<f64>) -> Vector3<f64> {
        let d = (p_in_base - self.chain.mount_point()).xy();
        let d = d
            .try_normalize(1e-9)
            .unwrap_or_else(|| Vector2::new(1.0, 0.0));
        Vector3::new(d.x, d.y, 0.0)
    }

    /// The gripper in the base frame, per this view (joint encoders).
    fn gripper_in_base(&self, world: &World) -> Option<Vector3<f64>> {
        world
            .pose(&self.system, &self.spec.base, &self.spec.gripper)
            .ok()
            .map(|p| p.translation.vector)
    }

    /// Whether the gripper is within `tolerance_m` of `target_in_base` (joint encoders).
    fn gripper_at(&self, world: &World, target_in_base: &Vector3<f64>, tolerance_m: f64) -> bool {
        self.gripper_in_base(world)
            .is_some_and(|p| (p - target_in_base).norm() < tolerance_m)
    }

    /// The finger gap as the gripper encoder says (per the view), m.
    fn finger_gap(&self, world: &World) -> Option<f64> {
        finger_positions(world, self).map(|f| f[0] + f[1])
    }
}

/// The point `distance_m` from `from` towards `to` on the straight line between them, or
/// `to` once that is nearer.
fn along(from: &Vector3<f64>, to: &Vector3<f64>, distance_m: f64) -> Vector3<f64> {
    let d = to - from;
    let length = d.norm();
    if distance_m >= length {
        *to
    } else {
        from + d * (distance_m / length)
    }
}

/// The component-wise median of points (`None` for none).
fn median(points: &[Vector3<f64>]) -> Option<Vector3<f64>> {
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
fn insert_back_m(app: &HandoverConfig, since_secs: f64) -> f64 {
    (app.pregrasp_offset_m - app.insert_speed_mps * since_secs).max(0.0)
}

fn wrap(a: f64) -> f64 {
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

/// The placement `gripper -> baton` a grasp adds, its prior from the grip itself (not the
/// laser): the baton upright between the fingers (its axis offset along the finger axis by
/// half the difference of the finger positions, per the gripper encoder), its bottom
/// `grasp_height_m` below the grasp point, the gripper where the joint encoders put it.
/// Without those readings, the view's estimate of the baton.
fn grasp_placement(world: &World, robot: &Robot, baton: &str, grasp_height_m: f64) -> RelationKind {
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
    RelationKind::Placement {
        dof: PlacementDof::Full,
        prior: from_grip.or_else(|| world.pose(system, &robot.spec.gripper, baton).ok()),
    }
}

/// Adds the grasp Placement `kind` of the baton in `robot`'s gripper, its prior as certain as
/// `grasp_prior_std` says (the default, 10 m / 1 rad, is a Placement nothing is known of).
fn add_grasp(
    world: &mut World,
    app: &HandoverConfig,
    robot: &Robot,
    kind: RelationKind,
) -> anyhow::Result<()> {
    let noise = worldmodel::RelationNoise {
        prior_std: app.grasp_prior_std.to_vec(),
        ..worldmodel::RelationNoise::default_for(&kind)
    };
    world.add_relation_with_noise(&robot.spec.gripper, &app.baton, kind, noise)?;
    Ok(())
}

/// The next point to drive to on the way from `from` to `goal`: `goal` when the straight
/// segment keeps clear of every obstacle `(centre, clearance)`, else a point beside the
/// first obstacle in the way.
fn detour(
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
fn plan_lanes(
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
fn approach_yaw(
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
fn stand_off(app: &HandoverConfig, giver: &Robot, baton: Vector2<f64>, yaw: f64) -> Vector2<f64> {
    let mount = giver.chain.mount_point();
    baton - Rotation2::new(yaw) * Vector2::new(mount.x + app.pickup_reach_m, mount.y)
}

/// One step of the application: decides the phase and commands both robots, each from its
/// own view. Returns the topology changes it made, as text for the log. Errors only when
/// the simulator or the model refuses a command (a bug, not a failed handover).
#[allow(clippy::too_many_lines, clippy::too_many_arguments)] // one state machine reads best in one place
pub fn tick(
    app: &HandoverConfig,
    world: &mut World,
    sim: &mut sim::World,
    robots: &mut [Robot],
    (g, r): (usize, usize),
    m: &mut Machine,
    t: f64,
) -> anyhow::Result<Vec<String>> {
    let mut changes = Vec::new();
    if matches!(m.phase, Phase::Done | Phase::Failed) {
        for robot in robots.iter() {
            hold(sim, robot)?;
        }
        return Ok(changes);
    }
    let since = t - m.entered_secs;
    let timeout = if m.phase.drives() {
        app.drive_timeout_secs
    } else {
        app.phase_timeout_secs
    };
    if since > timeout {
        m.fail(t, &format!("timeout after {since:.1} s"));
        return Ok(changes);
    }
    let (Some(base_g), Some(base_r)) = (
        robots[g].base_in(world, app, &robots[g].system),
        robots[r].base_in(world, app, &robots[r].system),
    ) else {
        // A view does not know where its robot is: stand still and wait.
        for robot in robots.iter() {
            hold(sim, robot)?;
        }
        m.missing(app, t, "a view has no estimate of its own robot's base");
        return Ok(changes);
    };
    // The arms start from where their joint encoders say they are.
    for robot in robots.iter_mut() {
        if robot.q.is_empty() {
            match robot.chain.joint_values_in_view(world, &robot.system) {
                Some(q) => robot.q = q,
                None => {
                    m.missing(app, t, "no joint encoder reading");
                    return Ok(changes);
                }
            }
        }
    }
    let giver_system = robots[g].system.clone();
    let receiver_system = robots[r].system.clone();
    // The giver's view of the baton in its base frame (a Placement, held by the view while
    // the laser does not see it).
    let baton_in_giver_base = world
        .pose(&giver_system, &robots[g].spec.base, &app.baton)
        .ok()
        .map(|p| p.translation.vector);
    let mut found = true;
    match m.phase {
        Phase::Start => {
            hold(sim, &robots[g])?;
            hold(sim, &robots[r])?;
            m.enter(Phase::Approach, t);
        }
        Phase::Approach => {
            hold(sim, &robots[r])?;
            sim.set_gripper(robots[g].sim_index, app.gripper_open_m)?;
            // Where the giver's view expects the baton: the estimate, else the prior.
            let Some(baton) = robots[g].expected_baton_in(world, app, &app.origin, None) else {
                hold(sim, &robots[g])?;
                m.missing(app, t, "the giver's view has no idea where the baton is");
                return Ok(changes);
            };
            let here = base_g.translation.vector.xy();
            let other = robots[r]
                .base_in(world, app, &giver_system)
                .map(|p| p.translation.vector.xy());
            let yaw = *m
                .approach_yaw
                .get_or_insert_with(|| approach_yaw(app, &robots[g], here, baton.xy(), other));
            let goal = stand_off(app, &robots[g], baton.xy(), yaw);
            let mut obstacles = vec![(baton.xy(), 0.5 * app.clearance_m)];
            obstacles.extend(other.map(|o| (o, app.clearance_m)));
            let target = detour(here, goal, &obstacles);
            let error =
                robots[g].drive_to(sim, app, &base_g, target, yaw, app.approach_speed_mps)?;
            let seen = robots[g].last_detection_secs.is_some_and(|s| t - s < 0.5);
            if error < 0.01 && seen && target == goal {
                let s = *m.settled_since.get_or_insert(t);
                if t - s > 1.0 {
                    m.enter(Phase::Reach, t);
                }
            } else {
                m.settled_since = None;
            }
        }
        Phase::Reach | Phase::Insert => {
            hold(sim, &robots[g])?;
            hold(sim, &robots[r])?;
            let inserting = m.phase == Phase::Insert;
            // While reaching to the pre-grasp point the view's sightings of the baton are
            // gathered; the gripper moves in on the grasp point of their median, kept: near
            // the baton the arm and fingers occlude the pole's edges from the laser, and
            // the baton (a Placement) stays where it stands.
            let grasp = if inserting {
                robots[g].grasp_in_base
            } else {
                if let Some(baton) = baton_in_giver_base {
                    robots[g].sightings.push(baton);
                }
                baton_in_giver_base.map(|b| b + Vector3::new(0.0, 0.0, app.grasp_height_m))
            };
            if let Some(grasp) = grasp {
                let back = if inserting {
                    insert_back_m(app, since)
                } else {
                    app.pregrasp_offset_m
                };
                let pregrasp = grasp - robots[g].approach_dir(&grasp) * back;
                // To the pre-grasp point on a straight line from where the gripper was (a
                // joint-space swing from the folded arm passes over the baton's top).
                let from = match robots[g].reach_from {
                    Some(from) => from,
                    None => {
                        let from = robots[g].gripper_in_base(world).unwrap_or(pregrasp);
                        robots[g].reach_from = Some(from);
                        from
                    }
                };
                let target = if inserting {
                    pregrasp
                } else {
                    along(&from, &pregrasp, app.reach_speed_mps * since)
                };
                robots[g].reach(sim, &target)?;
                let open = robots[g]
                    .finger_gap(world)
                    .is_some_and(|gap| gap > app.gripper_open_m - 0.005);
                let tolerance = if inserting { 0.006 } else { 0.01 };
                if since > 0.5
                    && (!inserting || back == 0.0)
                    && target == pregrasp
                    && open
                    && robots[g].gripper_at(world, &target, tolerance)
                {
                    if inserting {
                        robots[g].last_fingers_m = None;
                        sim.set_gripper(robots[g].sim_index, app.gripper_closed_m)?;
                        m.enter(Phase::Close, t);
                    } else {
                        let above = Vector3::new(0.0, 0.0, app.grasp_height_m);
                        let seen = median(&robots[g].sightings).map_or(grasp, |b| b + above);
                        robots[g].sightings.clear();
                        robots[g].reach_from = None;
                        robots[g].grasp_in_base = Some(seen);
                        m.enter(Phase::Insert, t);
                    }
                }
            } else {
                found = false;
                m.missing(app, t, "the giver's view lost the baton");
            }
        }
        Phase::Close => {
            hold(sim, &robots[g])?;
            match grip(world, &mut robots[g], app) {
                // Open and go round again from the pre-grasp point.
                Grip::Missed => m.retry(sim, app, &robots[g], "giver", Phase::Reach, t)?,
                Grip::Holding if since > app.close_wait_secs => {
                    let kind = grasp_placement(world, &robots[g], &app.baton, app.grasp_height_m);
                    world.remove_relation(&app.origin, &app.baton)?;
                    add_grasp(world, app, &robots[g], kind)?;
                    changes.push(format!(
                        "grasp: removed placement {} -> {}, added placement {} -> {}",
                        app.origin, app.baton, robots[g].spec.gripper, app.baton
                    ));
                    m.enter(Phase::Lift, t);
                }
                _ => {}
            }
        }
        Phase::Lift => {
            hold(sim, &robots[g])?;
            let grasp = robots[g].grasp_in_base.context("no grasp point")?;
            let fraction = since.min(1.0);
            let target = grasp + Vector3::new(0.0, 0.0, app.lift_m * fraction);
            robots[g].reach(sim, &target)?;
            m.baton_bottom_m = target.z - app.grasp_height_m;
            if fraction >= 1.0 && robots[g].gripper_at(world, &target, 0.01) {
                m.enter(Phase::Carry, t);
            }
        }
        Phase::Carry => {
            hold(sim, &robots[g])?;
            hold(sim, &robots[r])?;
            let carrying = carry_z(&robots[g], app)?;
            let fraction = (since / 2.5).min(1.0);
            let target = carry_point(&robots[g], carrying, app, fraction);
            robots[g].reach(sim, &target)?;
            let ready = receiver_ready_point(&robots[r], app, carrying.z);
            robots[r].reach(sim, &ready)?;
            if fraction >= 1.0
                && robots[g].gripper_at(world, &target, 0.015)
                && robots[r].gripper_at(world, &ready, 0.02)
            {
                // Each view plans from its estimates of both robots; a view that cannot tell
                // the other robot now (stale in a Vicon outage) waits.
                let plans: Vec<_> = robots
                    .iter()
                    .map(|robot| plan_lanes(world, app, robots, (g, r), &robot.system))
                    .collect();
                if plans.iter().all(Option::is_some) {
                    m.plans = plans;
                    m.enter(Phase::Align, t);
                } else {
                    found = false;
                    m.missing(
                        app,
                        t,
                        "a view cannot tell the other robot to plan the lanes",
                    );
                }
            }
        }
        Phase::Align => {
            let carrying = carry_z(&robots[g], app)?;
            let target = carry_point(&robots[g], carrying, app, 1.0);
            robots[g].reach(sim, &target)?;
            let ready = receiver_ready_point(&robots[r], app, carrying.z);
            robots[r].reach(sim, &ready)?;
            let mut all_ready = true;
            for (i, j, base) in [(g, r, &base_g), (r, g, &base_r)] {
                let Some(lanes) = m.plans.get(i).cloned().flatten() else {
                    m.fail(t, "a view could not plan the lanes");
                    return Ok(changes);
                };
                let system = robots[i].system.clone();
                let here = base.translation.vector.xy();
                let other = robots[j].base_in(world, app, &system);
                let obstacles: Vec<_> = other
                    .map(|o| (o.translation.vector.xy(), app.clearance_m))
                    .into_iter()
                    .collect();
                let lane = lanes[i];
                let target = detour(here, lane.start, &obstacles);
                let error = robots[i].drive_to(
                    sim,
                    app,
                    base,
                    target,
                    lane.heading,
                    app.approach_speed_mps,
                )?;
                let other_there = other.is_some_and(|o| {
                    (o.translation.vector.xy() - lanes[j].start).norm() < 0.08
                        && wrap(yaw_of(&o) - lanes[j].heading).abs() < 0.1
                });
                all_ready &= error < 0.02 && target == lane.start && other_there;
            }
            if all_ready {
                for i in [g, r] {
                    if let Some(lane) = m.plans.get(i).cloned().flatten().map(|l| l[i]) {
                        robots[i].lane = Some((lane.heading, lane.start));
                    }
                }
                m.enter(Phase::Cruise, t);
            }
        }
        Phase::Cruise | Phase::Depart => {
            let carrying = carry_z(&robots[g], app)?;
            robots[g].cruise(sim, app, &base_g, app.cruise_speed_mps)?;
            robots[r].cruise(sim, app, &base_r, app.cruise_speed_mps)?;
            // The gap of the arm mounts as the receiver's view has it; while the view cannot
            // tell it (the giver's pose stale), the plan: both drive their lanes towards each
            // other at the cruise speed.
            let gap = match mount_gap(world, &receiver_system, robots, app) {
                Some(gap) => {
                    m.last_gap = Some((gap, t));
                    Some(gap)
                }
                None => m.gap_by_plan(app, t),
            };
            if gap.is_none() {
                found = false;
                m.missing(app, t, "the receiver's view lost the giver");
            }
            if m.phase == Phase::Depart {
                if gap.is_some_and(|along| along.abs() > app.depart_distance_m) {
                    hold(sim, &robots[g])?;
                    hold(sim, &robots[r])?;
                    m.enter(Phase::Done, t);
                }
            } else {
                let target = carry_point(&robots[g], carrying, app, 1.0);
                robots[g].reach(sim, &target)?;
                let ready = receiver_ready_point(&robots[r], app, carrying.z);
                robots[r].reach(sim, &ready)?;
                if gap.is_some_and(|along| along.abs() < app.engage_distance_m) {
                    m.enter(Phase::Engage, t);
                }
            }
        }
        Phase::Engage
        | Phase::ReceiverInsert
        | Phase::ReceiverClose
        | Phase::Release
        | Phase::Retract => {
            robots[g].cruise(sim, app, &base_g, app.cruise_speed_mps)?;
            robots[r].cruise(sim, app, &base_r, app.cruise_speed_mps)?;
            let carry_z_in_base = carry_z(&robots[g], app)?.z;
            // The giver keeps the baton at the handover point (its view). The point stands
            // still in Origin while both drive their lanes: when the view cannot tell it
            // this tick (the receiver's pose stale, a Vicon outage), the last one holds,
            // and the giver's own base pose (odometry) brings it into the base frame.
            // The meeting plan: the point is refined while the receiver waits at its
            // pre-grasp point, and kept from when it reaches in (an estimate of the other
            // robot extrapolated through an outage must not move the baton under its
            // fingers).
            let planning = m.phase == Phase::Engage;
            let h_g = handover_point(world, app, robots, &giver_system).filter(|_| planning);
            // The point is still in Origin, but the view's estimate of it jitters with the
            // Vicon latency: smooth it (first order, time constant 0.5 s).
            let alpha = (1.0 / (app.control_rate_hz * 0.5)).min(1.0);
            let smoothed = match (robots[g].hold_point, h_g) {
                (Some(previous), Some(h)) => previous + (h - previous) * alpha,
                (Some(previous), None) => previous,
                (None, Some(h)) => h,
                // The giver's view cannot tell the receiver now: the plan.
                (None, None) => {
                    handover_point(world, app, robots, &giver_system).unwrap_or_else(|| {
                        planned_meeting(&robots[g], &base_g, app, m.gap_by_plan(app, t))
                    })
                }
            };
            robots[g].hold_point = Some(smoothed);
            let mut target_g = robots[g].in_base(&base_g, &smoothed);
            target_g.z = carry_z_in_base;
            if m.phase == Phase::Retract {
                let back =
                    robots[g].approach_dir(&target_g) * app.retract_m * (since / 0.5).min(1.0);
                target_g -= back;
            }
            robots[g].reach(sim, &target_g)?;
            // The receiver aims at the baton as its own laser track has it (its laser and its
            // odometry: no Vicon) when that is fresh and near the handover point, else at
            // the handover point of its view (the last one it knew when the view cannot
            // tell it now).
            if let Some(h) = handover_point(world, app, robots, &receiver_system)
                .filter(|_| planning || robots[r].meeting_point.is_none())
            {
                robots[r].meeting_point = Some(h);
            }
            let h_r = match robots[r].meeting_point {
                Some(h) => h,
                None => planned_meeting(&robots[r], &base_r, app, m.gap_by_plan(app, t)),
            };
            robots[r].meeting_point = Some(h_r);
            let Some(start_from_base_r) = robots[r].base_in_start(world) else {
                m.missing(app, t, "the receiver's view lost the giver");
                return Ok(changes);
            };
            let h_in_r = robots[r].in_base(&base_r, &h_r);
            // The track is where the baton was at the detection's time, in the receiver's
            // Start Position; the baton stands about still there while both grippers hold
            // the handover point: brought into the base frame as the base is now.
            let to_base = |p: &Vector3<f64>| {
                (start_from_base_r.inverse() * nalgebra::Point3::from(*p)).coords
            };
            let baton_in_r = robots[r]
                .track
                .filter(|tr| t - tr.stamp_secs < 1.0)
                .map(|tr| to_base(&tr.in_start))
                .filter(|p| (p - h_in_r).xy().norm() < app.handover_gate_m);
            // Without a fresh detection, or once closing, keep the last aim (in the Start
            // Position: the baton stays put there).
            let closing = !matches!(m.phase, Phase::Engage | Phase::ReceiverInsert);
            let kept = robots[r].last_aim.map(|p| to_base(&p));
            let mut aim = match (closing, baton_in_r, kept) {
                (true, _, Some(k)) | (false, None, Some(k)) => k,
                (_, Some(b), _) => b,
                (_, None, None) => h_in_r,
            };
            if !closing && baton_in_r.is_some() {
                robots[r].last_aim = Some((start_from_base_r * nalgebra::Point3::from(aim)).coords);
            }
            aim.z = carry_z_in_base - app.grasp_height_m + app.receiver_grasp_height_m;
            let target_r = match (m.phase, robots[r].grasp_in_base) {
                (Phase::Engage, _) => aim - robots[r].approach_dir(&aim) * app.pregrasp_offset_m,
                (Phase::ReceiverInsert, _) => {
                    aim - robots[r].approach_dir(&aim) * insert_back_m(app, since)
                }
                // Holding it: the gripper stays where it took the baton (base frame).
                (Phase::Release | Phase::Retract, Some(held)) => held,
                _ => aim,
            };
            robots[r].reach(sim, &target_r)?;
            match m.phase {
                Phase::Engage if since > 0.6 => m.enter(Phase::ReceiverInsert, t),
                Phase::ReceiverInsert
                    if since > 0.5
                        && insert_back_m(app, since) == 0.0
                        && robots[r].gripper_at(world, &target_r, app.insert_tolerance_m) =>
                {
                    robots[r].last_fingers_m = None;
                    sim.set_gripper(robots[r].sim_index, app.gripper_closed_m)?;
                    m.enter(Phase::ReceiverClose, t);
                }
                Phase::ReceiverClose => match grip(world, &mut robots[r], app) {
                    // Open and reach in again from the pre-grasp point, aiming at the baton
                    // as the laser sees it next.
                    Grip::Missed => {
                        robots[r].last_aim = None;
                        m.retry(sim, app, &robots[r], "receiver", Phase::Engage, t)?;
                    }
                    Grip::Holding if since > app.close_wait_secs => {
                        let kind = grasp_placement(
                            world,
                            &robots[r],
                            &app.baton,
                            app.receiver_grasp_height_m,
                        );
                        add_grasp(world, app, &robots[r], kind)?;
                        changes.push(format!(
                            "handover: added placement {} -> {}",
                            robots[r].spec.gripper, app.baton
                        ));
                        sim.set_gripper(robots[g].sim_index, app.gripper_open_m)?;
                        robots[r].grasp_in_base = Some(target_r);
                        m.enter(Phase::Release, t);
                    }
                    _ => {}
                },
                Phase::Release => {
                    let open = robots[g]
                        .finger_gap(world)
                        .is_some_and(|gap| gap > app.baton_diameter_m + 0.005);
                    if since > app.release_wait_secs && open {
                        world.remove_relation(&robots[g].spec.gripper, &app.baton)?;
                        changes.push(format!(
                            "handover: removed placement {} -> {}",
                            robots[g].spec.gripper, app.baton
                        ));
                        m.handed_over = true;
                        m.enter(Phase::Retract, t);
                    }
                }
                // The giver is clear of the baton: the arms stop where they are.
                Phase::Retract if since > 0.6 => m.enter(Phase::Depart, t),
                _ => {}
            }
        }
        Phase::Done | Phase::Failed => {}
    }
    if found {
        m.missing_since = None;
    }
    Ok(changes)
}

/// The carrying grasp point of the giver in its base frame: the grasp lifted by `lift_m`.
fn carry_z(giver: &Robot, app: &HandoverConfig) -> anyhow::Result<Vector3<f64>> {
    Ok(giver.grasp_in_base.context("no grasp point")? + Vector3::new(0.0, 0.0, app.lift_m))
}

/// What a closing gripper's encoder says.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Grip {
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
const FINGER_STOPPED_M: f64 = 3e-4;

/// A finger closer than this to its closed end has closed, not stalled, m (10× the
/// encoder noise).
const FINGER_END_MARGIN_M: f64 = 5e-4;

/// The position of each finger (its pad's distance from the grasp point) as `robot`'s view
/// estimates it from the gripper encoder.
fn finger_positions(world: &World, robot: &Robot) -> Option<[f64; 2]> {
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
fn grip(world: &World, robot: &mut Robot, app: &HandoverConfig) -> Grip {
    let Some(now) = finger_positions(world, robot) else {
        return Grip::Closing;
    };
    let stopped = robot
        .last_fingers_m
        .is_some_and(|last| (0..2).all(|i| (last[i] - now[i]).abs() < FINGER_STOPPED_M));
    robot.last_fingers_m = Some(now);
    if std::env::var_os("HANDOVER_TRACE").is_some() {
        eprintln!(
            "fingers of {}: {:.4} {:.4} stopped {stopped}",
            robot.spec.name, now[0], now[1]
        );
    }
    classify_fingers(now, stopped, app.baton_diameter_m, app.gripper_closed_m)
}

/// The grasp rule on two finger positions (m from the grasp point), whether they stopped,
/// the baton's diameter and the commanded closed gap.
fn classify_fingers(fingers_m: [f64; 2], stopped: bool, diameter_m: f64, closed_m: f64) -> Grip {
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
fn finger_relations(model: &Model, gripper: &str) -> anyhow::Result<[(String, String); 2]> {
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

/// Keeps a base where it is.
fn hold(sim: &mut sim::World, robot: &Robot) -> anyhow::Result<()> {
    sim.set_base_twist(robot.sim_index, 0.0, 0.0, 0.0)?;
    Ok(())
}

/// The carrying point: from the grasp point (front) swung about the arm mount to the
/// robot's left at `carry_lateral_m`, a `fraction` of the way.
fn carry_point(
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
fn receiver_ready_point(robot: &Robot, app: &HandoverConfig, giver_carry_z: f64) -> Vector3<f64> {
    let mount = robot.chain.mount_point();
    let z = giver_carry_z - app.grasp_height_m + app.receiver_grasp_height_m;
    Vector3::new(mount.x, app.carry_lateral_m - app.pregrasp_offset_m, z)
}

/// The meeting point by the plan alone, in Origin, for a robot whose view cannot tell the
/// other robot now: the lanes put the other robot's arm mount `gap` ahead (by the plan:
/// [`Machine::gap_by_plan`]), the baton passes over the lane axis `carry_lateral_m` to its
/// left, and both drive at the same speed: the mounts meet half the gap ahead.
fn planned_meeting(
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
fn mount_gap(world: &World, system: &str, robots: &[Robot], app: &HandoverConfig) -> Option<f64> {
    let [a, b] = robots else {
        return None;
    };
    let heading = yaw_of(&a.base_in(world, app, system)?);
    let d = b.mount_in_origin(world, app, system)? - a.mount_in_origin(world, app, system)?;
    Some((Rotation2::new(-heading) * d.xy()).x)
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
