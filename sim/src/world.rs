//! The simulated world: ground, robots, baton, grasps, sensors and the clock.

mod grasp;
mod truth;

use std::sync::Arc;

use nalgebra::Vector3;
use rapier3d::prelude::{
    ColliderBuilder, IntegrationParameters, PhysicsWorld, RigidBodyBuilder, SharedShape,
};
use worldmodel::{Pose, Twist};

use crate::baton::Baton;
use crate::output::{Delivery, StepOutput};
use crate::sensor::channel::{Outbox, Payload};
use crate::sensor::compass::Compass;
use crate::sensor::gripper_encoder::GripperEncoder;
use crate::sensor::joint_encoder::JointEncoders;
use crate::sensor::laser::Laser;
use crate::sensor::odometry::Odometry;
use crate::sensor::ranging::Ranging;
use crate::sensor::vicon::Vicon;
use crate::youbot::arm::ARM_JOINT_COUNT;
use crate::youbot::mecanum::Mecanum;
use crate::youbot::{Robot, YoubotModel};
use crate::{ArmModel, Error, Result, SimConfig};
use truth::{FrameRef, FrameTable, TruthView};
use worldmodel::LaserScan;

/// Collision groups: bases collide with each other and the baton (they float above the
/// floor, held in its plane by locked axes); fingers, palms and arm links only with the
/// baton (kinematic bodies would otherwise shove their own base); the baton with everything.
pub(crate) mod groups {
    use rapier3d::prelude::{Group, InteractionGroups, InteractionTestMode};

    const GROUND: Group = Group::GROUP_1;
    const BASE: Group = Group::GROUP_2;
    const FINGER: Group = Group::GROUP_3;
    const BATON: Group = Group::GROUP_4;
    const ARM: Group = Group::GROUP_5;

    fn g(member: Group, filter: Group) -> InteractionGroups {
        InteractionGroups::new(member, filter, InteractionTestMode::And)
    }
    pub(crate) fn ground() -> InteractionGroups {
        g(GROUND, BATON)
    }
    pub(crate) fn base() -> InteractionGroups {
        g(BASE, BASE.union(BATON))
    }
    pub(crate) fn finger() -> InteractionGroups {
        g(FINGER, BATON)
    }
    /// The fingers of a gripper that holds the baton: the grasp joint stands for the pads'
    /// contact, so they touch nothing (their own contacts would fight the joint).
    pub(crate) fn finger_holding() -> InteractionGroups {
        g(FINGER, Group::NONE)
    }
    pub(crate) fn arm() -> InteractionGroups {
        g(ARM, BATON)
    }
    pub(crate) fn baton() -> InteractionGroups {
        g(BATON, Group::ALL)
    }
}

/// The simulation. Advance it with [`World::step`]; command it with
/// [`World::set_base_twist`], [`World::set_arm_targets`], [`World::set_gripper`]; read ground
/// truth with [`World::truth_pose`] and [`World::truth_twist`].
///
/// # Example
/// ```
/// # let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/handover.toml"))?;
/// let config = sim::SimConfig::from_toml_str(&text, "handover.toml")?;
/// let mut world = sim::World::new(&config)?;
/// let a = world.robot_index("youbot_a").ok_or("no robot")?;
/// world.set_base_twist(a, 0.2, 0.0, 0.0)?;
/// let mut samples = 0;
/// while world.time_secs() < 1.0 {
///     samples += world.step().samples.len();
/// }
/// let base = world.truth_pose("youBot A").ok_or("no frame")?;
/// assert!(base.translation.x > 0.1 && samples > 0);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub struct World {
    physics: PhysicsWorld,
    model: YoubotModel,
    robots: Vec<Robot>,
    baton: Baton,
    frames: FrameTable,
    dt_secs: f64,
    gravity_mps2: f64,
    steps: u64,
    outbox: Outbox,
    odometry: Vec<Odometry>,
    lasers: Vec<Laser>,
    encoders: Vec<JointEncoders>,
    compasses: Vec<Compass>,
    gripper_encoders: Vec<GripperEncoder>,
    vicon: Option<Vicon>,
    ranging: Vec<Ranging>,
    origin_from_tracking: Pose,
    last_scans: Vec<Option<(Pose, LaserScan)>>,
}

impl World {
    /// Builds the world of a configuration (validated first).
    ///
    /// # Errors
    /// Whatever [`SimConfig::validate`] finds.
    pub fn new(config: &SimConfig) -> Result<World> {
        config.validate()?;
        #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
        let mut physics = PhysicsWorld {
            gravity: rapier3d::math::Vector::new(0.0, 0.0, -config.gravity_mps2 as f32),
            integration_parameters: IntegrationParameters {
                dt: config.dt_secs as f32,
                num_solver_iterations: config.solver_iterations,
                contact_recycling: config.contact_recycle_distance_m > 0.0,
                normalized_contact_recycle_distance: config.contact_recycle_distance_m as f32,
                // No continuous collision detection. Rapier's automatic CCD sweeps fast
                // dynamic bodies against fixed colliders; here the only fixed collider is the
                // floor, a half-space, which no body can tunnel through (any penetration is a
                // contact), and the dynamic bodies move far less than their own thickness in
                // a step (bases ≤ 0.8 m/s: 7 mm against a 3 cm baton; a baton falling from
                // its carry height ≈ 3 m/s: 2.5 cm). The sweeps (AABB of the cylinder from
                // its support map every step) would cost without changing any contact.
                max_ccd_substeps: 0,
                ..IntegrationParameters::default()
            },
            ..PhysicsWorld::default()
        };
        // The floor is a half-space (z ≤ 0): its contact with the baton's cylinder uses
        // parry's cheap plane-vs-polygonal-feature path instead of GJK/EPA against a box.
        #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
        physics.insert(
            RigidBodyBuilder::fixed(),
            ColliderBuilder::new(SharedShape::halfspace(rapier3d::math::Vector::Z))
                .friction(config.ground.friction as f32)
                .collision_groups(groups::ground()),
        );
        let model = YoubotModel::from_config(config);
        let robots: Vec<Robot> = config
            .robots
            .iter()
            .map(|r| Robot::spawn(&mut physics, config, &model, r))
            .collect();
        let baton = Baton::spawn(&mut physics, &config.baton);
        let seed = config.seed;
        let mecanum = Mecanum::from_config(&config.youbot.wheels);
        let mut odometry = Vec::new();
        let mut lasers = Vec::new();
        let mut encoders = Vec::new();
        let mut compasses = Vec::new();
        let mut gripper_encoders = Vec::new();
        for (i, r) in config.robots.iter().enumerate() {
            if let Some(o) = &r.odometry {
                odometry.push(Odometry::new(i, o, mecanum, seed));
            }
            if let Some(l) = &r.laser {
                lasers.push(Laser::new(i, &r.system, l, seed));
            }
            if let Some(a) = &r.arm_encoders {
                encoders.push(JointEncoders::new(i, a, seed));
            }
            if let Some(c) = &r.compass {
                compasses.push(Compass::new(i, c, seed));
            }
            if let Some(g) = &r.gripper_encoder {
                gripper_encoders.push(GripperEncoder::new(i, g, seed));
            }
        }
        Ok(World {
            physics,
            model,
            last_scans: vec![None; robots.len()],
            robots,
            baton,
            frames: FrameTable::from_config(config),
            dt_secs: config.dt_secs,
            gravity_mps2: config.gravity_mps2,
            steps: 0,
            outbox: Outbox::default(),
            odometry,
            lasers,
            encoders,
            compasses,
            gripper_encoders,
            vicon: config.vicon.as_ref().map(|v| Vicon::new(v, seed)),
            ranging: config
                .ranging
                .iter()
                .map(|r| Ranging::new(r, seed))
                .collect(),
            origin_from_tracking: config.frames.tracking_origin_in_origin.to_pose(),
        })
    }

    fn robot_mut(&mut self, robot: usize) -> Result<&mut Robot> {
        let count = self.robots.len();
        self.robots
            .get_mut(robot)
            .ok_or(Error::UnknownRobot { robot, count })
    }

    fn robot(&self, robot: usize) -> Result<&Robot> {
        let count = self.robots.len();
        self.robots
            .get(robot)
            .ok_or(Error::UnknownRobot { robot, count })
    }

    /// Index of the robot named `name` (its `name` in `[[sim.robots]]`, else its system).
    pub fn robot_index(&self, name: &str) -> Option<usize> {
        self.robots.iter().position(|r| r.name == name)
    }

    /// Name of robot `robot`.
    pub fn robot_name(&self, robot: usize) -> Option<&str> {
        self.robots.get(robot).map(|r| r.name.as_str())
    }

    /// Number of robots.
    pub fn robot_count(&self) -> usize {
        self.robots.len()
    }

    /// System id that receives robot `robot`'s sensor data.
    pub fn robot_system(&self, robot: usize) -> Option<&str> {
        self.robots.get(robot).map(|r| r.system.as_str())
    }

    /// Commands the body twist of a base: `vx`, `vy` (m/s, base frame) and `wz` (rad/s).
    /// The speed is clamped to the configured limits; the motors ramp to it with their
    /// acceleration limit.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`], [`Error::NonFiniteCommand`].
    pub fn set_base_twist(&mut self, robot: usize, vx: f64, vy: f64, wz: f64) -> Result<()> {
        if !(vx.is_finite() && vy.is_finite() && wz.is_finite()) {
            return Err(Error::NonFiniteCommand {
                command: "set_base_twist".into(),
            });
        }
        self.robot_mut(robot)?.drive.set_command(vx, vy, wz);
        Ok(())
    }

    /// Sets the arm servo targets (rad), clamped to the joint limits.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`], [`Error::NonFiniteCommand`].
    pub fn set_arm_targets(
        &mut self,
        robot: usize,
        angles_rad: [f64; ARM_JOINT_COUNT],
    ) -> Result<()> {
        if angles_rad.iter().any(|q| !q.is_finite()) {
            return Err(Error::NonFiniteCommand {
                command: "set_arm_targets".into(),
            });
        }
        let clamped = self.model.arm.clamp(angles_rad);
        self.robot_mut(robot)?.arm.targets_rad = clamped;
        Ok(())
    }

    /// Sets the target opening of the gripper (distance between the finger pads, m),
    /// clamped to `[0, 2·stroke]`. Closing stalls on an object; opening wider than the
    /// current width releases a grasp at once.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`], [`Error::NonFiniteCommand`].
    pub fn set_gripper(&mut self, robot: usize, width_m: f64) -> Result<()> {
        if !width_m.is_finite() {
            return Err(Error::NonFiniteCommand {
                command: "set_gripper".into(),
            });
        }
        self.robot_mut(robot)?.gripper.set_target(width_m);
        Ok(())
    }

    /// Opens the gripper fully.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`].
    pub fn open_gripper(&mut self, robot: usize) -> Result<()> {
        let w = self.robot(robot)?.gripper.max_width_m();
        self.set_gripper(robot, w)
    }

    /// Closes the gripper (target opening 0; it stalls on the baton).
    ///
    /// # Errors
    /// [`Error::UnknownRobot`].
    pub fn close_gripper(&mut self, robot: usize) -> Result<()> {
        self.set_gripper(robot, 0.0)
    }

    /// Advances the simulation by one step of `dt_secs` and returns what arrives at the
    /// receivers during it.
    pub fn step(&mut self) -> StepOutput {
        let mut out = StepOutput::default();
        self.step_into(&mut out);
        out
    }

    /// [`World::step`], into `out` (emptied first): a caller that steps in a loop keeps one
    /// output and its buffers instead of growing new ones at every step.
    pub fn step_into(&mut self, out: &mut StepOutput) {
        out.samples.clear();
        out.scans.clear();
        grasp::release_on_open(&mut self.physics, &mut self.robots);
        for r in &mut self.robots {
            r.prepare_step(&mut self.physics, &self.model, self.dt_secs);
        }
        let baton_velocity = self
            .physics
            .bodies
            .get(self.baton.body)
            .map_or_else(nalgebra::Vector3::zeros, |b| {
                crate::convert::vector_to_na(b.linvel())
            });
        self.physics.step();
        self.steps += 1;
        grasp::slip_beyond_friction(
            &mut self.physics,
            &mut self.robots,
            &self.baton,
            &self.model,
            baton_velocity,
            self.dt_secs,
            self.gravity_mps2,
        );
        grasp::update_contacts_and_grasp(
            &mut self.physics,
            &mut self.robots,
            &self.baton,
            &self.model,
        );
        self.measure();
        let t = self.time_secs();
        self.outbox.arrived(t, |receiver, payload| match payload {
            Payload::Sample(sample) => out.samples.push(Delivery {
                receiver: Arc::clone(receiver),
                sample,
            }),
            Payload::Scan(scan) => out.scans.push(scan),
        });
    }

    fn measure(&mut self) {
        let t = self.time_secs();
        let view = TruthView {
            physics: &self.physics,
            robots: &self.robots,
            model: &self.model,
            frames: &self.frames,
            baton: &self.baton,
        };
        let outbox = &mut self.outbox;
        let system = |i: usize| self.robots.get(i).map_or("", |r| r.system.as_str());
        for o in &mut self.odometry {
            if let Some(r) = self.robots.get(o.robot)
                && let Some((delay, s)) = o.update(t, &r.drive.wheel_angles_rad)
            {
                outbox.send(t + delay, &r.system, Payload::Sample(s));
            }
        }
        for e in &mut self.encoders {
            if let Some(r) = self.robots.get(e.robot) {
                for (delay, s) in e.update(t, &r.arm.angles_rad) {
                    for other in &e.shared_with {
                        outbox.send(t + delay, other, Payload::Sample(s.clone()));
                    }
                    outbox.send(t + delay, &r.system, Payload::Sample(s));
                }
            }
        }
        for g in &mut self.gripper_encoders {
            if let Some(r) = self.robots.get(g.robot) {
                for (delay, s) in g.update(t, &r.gripper.offsets_m) {
                    outbox.send(t + delay, &r.system, Payload::Sample(s));
                }
            }
        }
        for c in &mut self.compasses {
            if let Some(p) = view.origin_from_base(c.robot)
                && let Some((delay, s)) = c.update(t, &p)
            {
                outbox.send(t + delay, system(c.robot), Payload::Sample(s));
            }
        }
        for r in &mut self.ranging {
            if let Some(p) = view.frames.get(&r.frame).and_then(|f| view.pose_of(f)) {
                for (delay, s) in r.update(t, &p.translation.vector) {
                    outbox.send(t + delay, &r.system, Payload::Sample(s));
                }
            }
        }
        if let Some(v) = &mut self.vicon
            && v.due(t)
        {
            let tracking_from_origin = self.origin_from_tracking.inverse();
            for m in 0..v.markers.len() {
                let Some((_, frame)) = v.markers.get(m) else {
                    continue;
                };
                if let Some(p) = view.frames.get(frame).and_then(|f| view.pose_of(f)) {
                    for (receiver, delay, s) in v.measure(t, m, &(tracking_from_origin * p)) {
                        outbox.send(t + delay, receiver, Payload::Sample(s));
                    }
                }
            }
        }
        for l in &mut self.lasers {
            if !l.due(t) {
                continue;
            }
            let Some(r) = self.robots.get(l.robot) else {
                continue;
            };
            let Some(origin_from_sensor) = view.pose_of(FrameRef::Laser(l.robot)) else {
                continue;
            };
            let (delay, scan) = l.scan(t, &self.physics, &origin_from_sensor, r.base_body);
            if let Some(slot) = self.last_scans.get_mut(l.robot) {
                *slot = Some((origin_from_sensor, scan.clone()));
            }
            outbox.send(t + delay, &l.receiver, Payload::Scan(scan));
        }
    }

    /// Simulation time, seconds (steps × dt).
    pub fn time_secs(&self) -> f64 {
        #[allow(clippy::cast_precision_loss)] // 2^52 steps are centuries
        let steps = self.steps as f64;
        steps * self.dt_secs
    }

    /// Physics step, seconds.
    pub fn dt_secs(&self) -> f64 {
        self.dt_secs
    }

    /// Names of all frames with ground truth, sorted.
    pub fn frame_names(&self) -> impl Iterator<Item = &str> {
        self.frames.by_name.keys().map(String::as_str)
    }

    fn view(&self) -> TruthView<'_> {
        TruthView {
            physics: &self.physics,
            robots: &self.robots,
            model: &self.model,
            frames: &self.frames,
            baton: &self.baton,
        }
    }

    /// Ground-truth pose `origin_from_frame` of a named frame, or `None` for an unknown
    /// name. Arm joint frames are placed from the base pose predicted for the end of the
    /// step (as the kinematic arm bodies are); the gripper is its kinematic body.
    pub fn truth_pose(&self, frame: &str) -> Option<Pose> {
        let f = self.frames.get(frame)?;
        self.view().pose_of(f)
    }

    /// Ground-truth twist of a named frame relative to Origin, expressed in Origin, at the
    /// frame's origin.
    pub fn truth_twist(&self, frame: &str) -> Option<Twist> {
        let f = self.frames.get(frame)?;
        self.view().twist_of(f)
    }

    /// True arm angles, rad.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`].
    pub fn arm_angles(&self, robot: usize) -> Result<[f64; ARM_JOINT_COUNT]> {
        Ok(self.robot(robot)?.arm.angles_rad)
    }

    /// True wheel joint angles of `robot`'s base (front-left, front-right, rear-left,
    /// rear-right; positive rolls the base forward, about its y axis), rad, integrated from
    /// the motor speeds since the start.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`].
    pub fn wheel_angles_rad(&self, robot: usize) -> Result<[f64; 4]> {
        Ok(self.robot(robot)?.drive.wheel_angles_rad)
    }

    /// True gripper opening, m.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`].
    pub fn gripper_width(&self, robot: usize) -> Result<f64> {
        Ok(self.robot(robot)?.gripper.width_m())
    }

    /// The arm model (forward kinematics, grasp inverse kinematics) of the robots.
    pub fn arm_model(&self) -> &ArmModel {
        &self.model.arm
    }

    /// Robots whose gripper holds the baton (a grasp joint exists), by index.
    pub fn holders(&self) -> Vec<usize> {
        self.robots
            .iter()
            .enumerate()
            .filter(|(_, r)| r.grasp.is_some())
            .map(|(i, _)| i)
            .collect()
    }

    /// The robot holding the baton when exactly one does; `None` when nobody or (during a
    /// handover) both hold it — see [`World::holders`].
    pub fn holder(&self) -> Option<usize> {
        match self.holders().as_slice() {
            [one] => Some(*one),
            _ => None,
        }
    }

    /// Force the grasp of `robot` transmitted in the last step in the plane of the finger
    /// pads, N (0 when it holds nothing). Beyond
    /// [`crate::GripperConfig::friction_limit_n`] the baton slips free.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`].
    pub fn grasp_force_n(&self, robot: usize) -> Result<f64> {
        Ok(self.robot(robot)?.grasp_force_n)
    }

    /// Whether the baton slipped out of `robot`'s gripper since it last opened.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`].
    pub fn slipped(&self, robot: usize) -> Result<bool> {
        Ok(self.robot(robot)?.slipped)
    }

    /// Whether both fingers of `robot` touch the baton (contact closer than
    /// `contact_distance_m`).
    ///
    /// # Errors
    /// [`Error::UnknownRobot`].
    pub fn fingers_touch_baton(&self, robot: usize) -> Result<[bool; 2]> {
        Ok(self.robot(robot)?.touching)
    }

    /// Whether the baton rests on the floor: its lowest point is within
    /// `floor_tolerance_m` of the floor (standing or lying), whoever holds it.
    pub fn baton_on_floor(&self) -> bool {
        self.baton
            .lowest_point_m(&self.physics)
            .is_some_and(|z| z <= self.baton.floor_tolerance_m)
    }

    /// The points of the last scan of `robot`'s laser, in Origin (for visualisation).
    pub fn laser_points_in_origin(&self, robot: usize) -> Vec<Vector3<f64>> {
        match self.last_scans.get(robot) {
            Some(Some((origin_from_sensor, scan))) => scan
                .points_in_sensor()
                .map(|(_, p)| (origin_from_sensor * nalgebra::Point3::from(p)).coords)
                .collect(),
            _ => Vec::new(),
        }
    }
}

// ---- Ground truth for metrics and recordings (added for scenarios' recording, issue 10) ----
impl World {
    /// The odometry reading of `robot` now: the pose `start_from_base` its odometry has
    /// integrated so far (noise and radius errors included), before the sensor's schedule and
    /// latency. `true base pose ∘ inverse(this)` is where the odometry frame really is, the
    /// ground truth for an estimate of the robot's Start Position. `None` for a robot
    /// without odometry or an unknown index.
    pub fn truth_odometry(&self, robot: usize) -> Option<Pose> {
        self.odometry
            .iter()
            .find(|o| o.robot == robot)
            .map(Odometry::reading)
    }

    /// Ground-truth poses `origin_from_finger` of `robot`'s two finger bodies (finger 0 on
    /// the gripper's +y side, finger 1 on −y), each at the centre of its box collider of
    /// half extents `finger_half_extents_m`.
    ///
    /// # Errors
    /// [`Error::UnknownRobot`].
    pub fn truth_finger_poses(&self, robot: usize) -> Result<[Pose; 2]> {
        let r = self.robot(robot)?;
        let view = self.view();
        let pose = |i: usize| {
            r.finger_bodies
                .get(i)
                .and_then(|&h| view.physics.bodies.get(h))
                .map_or_else(Pose::identity, |b| crate::convert::pose_to_na(b.position()))
        };
        Ok([pose(0), pose(1)])
    }
}
