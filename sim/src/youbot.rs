//! One youBot: omnidirectional base, arm and gripper, as Rapier bodies.
//!
//! - Base: a dynamic box (chassis and wheels in one collider, `clearance_m` above the
//!   floor) with z translation, roll and pitch locked, so it moves in the floor plane;
//!   the wheels push it by traction forces ([`base`]). It is never teleported.
//! - Arm: ideal position servos with rate limits; the gripper ("palm") and the two fingers
//!   are kinematic position-based bodies placed every step by forward kinematics from the
//!   base pose predicted for the end of the step, and so are the five links when
//!   `link_radius_m` is given (capsules). Fingers, palm and links collide with the baton
//!   only (DESIGN.md: kinematic bodies ≈ 8.5 µs a step, multibody arms ≈ 150 µs, so the
//!   kinematic arm keeps the ≥ 1000× real-time goal).

pub(crate) mod arm;
pub(crate) mod base;
pub(crate) mod gripper;
pub(crate) mod mecanum;

use rapier3d::prelude::{
    CoefficientCombineRule, ColliderBuilder, ColliderHandle, ImpulseJointHandle, LockedAxes,
    PhysicsWorld, RigidBodyBuilder, RigidBodyHandle,
};
use worldmodel::Pose;

use self::arm::{ArmModel, ArmState, translation};
use self::base::BaseDrive;
use self::gripper::GripperState;
use crate::convert::{pose_from_na, pose_to_na};
use crate::world::groups;
use crate::{GripperConfig, RobotConfig, SimConfig};

/// What all robots share: the model built from `[sim.youbot]`.
#[derive(Clone, Debug)]
pub(crate) struct YoubotModel {
    pub(crate) arm: ArmModel,
    pub(crate) base_from_marker: Pose,
    pub(crate) base_from_laser: Pose,
    pub(crate) gripper: GripperConfig,
}

impl YoubotModel {
    pub(crate) fn from_config(c: &SimConfig) -> Self {
        Self {
            arm: ArmModel::from_config(&c.youbot.arm),
            base_from_marker: c.youbot.marker_in_base.to_pose(),
            base_from_laser: c.youbot.laser_in_base.to_pose(),
            gripper: c.youbot.gripper.clone(),
        }
    }

    /// `gripper_from_finger` of finger 0 (+y side) or 1 (−y side) whose pad is `offset_m`
    /// from the grasp point.
    pub(crate) fn gripper_from_finger(&self, finger: usize, offset_m: f64) -> Pose {
        let side = if finger == 0 { 1.0 } else { -1.0 };
        let hy = self.gripper.finger_half_extents_m[1];
        translation(0.0, side * (offset_m + hy), self.gripper.finger_centre_z_m)
    }
}

/// Forward kinematics of the arm at `angles_rad`.
#[derive(Clone, Debug)]
struct ArmFk {
    angles_rad: [f64; arm::ARM_JOINT_COUNT],
    base_from_joints: [Pose; arm::ARM_JOINT_COUNT],
    base_from_gripper: Pose,
}

/// One robot in the world.
#[derive(Clone, Debug)]
pub(crate) struct Robot {
    pub(crate) name: String,
    pub(crate) system: String,
    pub(crate) base_body: RigidBodyHandle,
    pub(crate) palm_body: RigidBodyHandle,
    /// Kinematic link bodies (joint frames 1..5), empty without link colliders.
    pub(crate) link_bodies: Vec<RigidBodyHandle>,
    pub(crate) finger_bodies: [RigidBodyHandle; 2],
    pub(crate) finger_colliders: [ColliderHandle; 2],
    pub(crate) drive: BaseDrive,
    pub(crate) arm: ArmState,
    pub(crate) gripper: GripperState,
    pub(crate) grasp: Option<ImpulseJointHandle>,
    /// The baton slipped out of this gripper: no new grasp until it is commanded to open.
    pub(crate) slipped: bool,
    /// Tangential force the grasp transmitted in the last step, N (0 without a grasp).
    pub(crate) grasp_force_n: f64,
    pub(crate) touching: [bool; 2],
    /// Base pose (in Origin) the arm was placed from in the last step.
    pub(crate) origin_from_base_placed: Pose,
    /// The arm's forward kinematics (joint frames, gripper in the base) for the angles it was
    /// last computed at: most steps the arm stands still and it is reused as it is.
    arm_fk: Option<ArmFk>,
}

impl Robot {
    pub(crate) fn spawn(
        physics: &mut PhysicsWorld,
        c: &SimConfig,
        model: &YoubotModel,
        r: &RobotConfig,
    ) -> Robot {
        let b = &c.youbot.base;
        let origin_from_start = r.start_in_origin.to_pose();
        let base = RigidBodyBuilder::dynamic()
            .pose(pose_from_na(&origin_from_start))
            .locked_axes(
                LockedAxes::TRANSLATION_LOCKED_Z
                    | LockedAxes::ROTATION_LOCKED_X
                    | LockedAxes::ROTATION_LOCKED_Y,
            )
            .can_sleep(false);
        #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
        let chassis = ColliderBuilder::cuboid(
            (0.5 * b.length_m) as f32,
            (0.5 * b.width_m) as f32,
            (0.5 * b.height_m) as f32,
        )
        .translation(rapier3d::math::Vector::new(
            0.0,
            0.0,
            (b.clearance_m + 0.5 * b.height_m) as f32,
        ))
        .mass(b.mass_kg as f32)
        .friction(0.0)
        .friction_combine_rule(CoefficientCombineRule::Min)
        .collision_groups(groups::base());
        let (base_body, _) = physics.insert(base, chassis);

        let arm = ArmState::new(r.initial_arm_rad);
        let gripper = GripperState::new(&model.gripper, r.initial_gripper_m);
        let origin_from_palm = origin_from_start * model.arm.base_from_gripper(&arm.angles_rad);
        let palm =
            RigidBodyBuilder::kinematic_position_based().pose(pose_from_na(&origin_from_palm));
        let g = &model.gripper;
        let palm_body = match g.palm_half_extents_m {
            Some(h) => {
                let z = g.finger_centre_z_m - g.finger_half_extents_m[2] - h[2];
                #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
                let collider = ColliderBuilder::cuboid(h[0] as f32, h[1] as f32, h[2] as f32)
                    .translation(rapier3d::math::Vector::new(0.0, 0.0, z as f32))
                    .friction(g.friction as f32)
                    .collision_groups(groups::arm());
                physics.insert(palm, collider).0
            }
            None => physics.insert_body(palm),
        };
        let link_bodies = match c.youbot.arm.link_radius_m {
            Some(radius) => {
                let joints = model.arm.base_from_joints(&arm.angles_rad);
                (0..arm::ARM_JOINT_COUNT)
                    .map(|i| {
                        let mut end = model.arm.link_end(i);
                        if i + 1 == arm::ARM_JOINT_COUNT {
                            // The wrist ends at the back of the palm (or of the fingers).
                            let back = g.finger_centre_z_m
                                - g.finger_half_extents_m[2]
                                - g.palm_half_extents_m.map_or(0.0, |h| 2.0 * h[2]);
                            let len = (end.z + back - radius).max(0.0);
                            end = nalgebra::Vector3::new(0.0, 0.0, len);
                        }
                        #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
                        let collider = ColliderBuilder::capsule_from_endpoints(
                            rapier3d::math::Vector::ZERO,
                            rapier3d::math::Vector::new(end.x as f32, end.y as f32, end.z as f32),
                            radius as f32,
                        )
                        .friction(g.friction as f32)
                        .collision_groups(groups::arm());
                        let pose = origin_from_start * joints[i];
                        physics
                            .insert(
                                RigidBodyBuilder::kinematic_position_based()
                                    .pose(pose_from_na(&pose)),
                                collider,
                            )
                            .0
                    })
                    .collect()
            }
            None => Vec::new(),
        };
        let mut finger = |i: usize| {
            let pose = origin_from_palm * model.gripper_from_finger(i, gripper.offsets_m[i]);
            #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
            let collider = ColliderBuilder::cuboid(
                g.finger_half_extents_m[0] as f32,
                g.finger_half_extents_m[1] as f32,
                g.finger_half_extents_m[2] as f32,
            )
            .friction(g.friction as f32)
            .collision_groups(groups::finger());
            physics.insert(
                RigidBodyBuilder::kinematic_position_based().pose(pose_from_na(&pose)),
                collider,
            )
        };
        let (f0, c0) = finger(0);
        let (f1, c1) = finger(1);
        Robot {
            name: r.robot_name().to_string(),
            system: r.system.clone(),
            base_body,
            palm_body,
            link_bodies,
            finger_bodies: [f0, f1],
            finger_colliders: [c0, c1],
            drive: BaseDrive::new(b, &c.youbot.wheels, c.gravity_mps2),
            arm,
            gripper,
            grasp: None,
            slipped: false,
            grasp_force_n: 0.0,
            touching: [false; 2],
            origin_from_base_placed: origin_from_start,
            arm_fk: None,
        }
    }

    /// Before a physics step: motors, traction, arm servos, fingers (each stalling on the
    /// baton it touches), and the kinematic
    /// targets of palm and fingers from the base pose predicted for the end of the step.
    pub(crate) fn prepare_step(
        &mut self,
        physics: &mut PhysicsWorld,
        model: &YoubotModel,
        dt_secs: f64,
    ) {
        self.drive.update_motors(dt_secs);
        self.arm.servo(&model.arm, dt_secs);
        self.gripper
            .update(dt_secs, self.touching, self.grasp.is_some() || self.slipped);
        #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
        let dt = dt_secs as f32;
        let predicted = match physics.bodies.get_mut(self.base_body) {
            Some(base) => {
                self.drive.apply_traction(base);
                let mut p = pose_to_na(&base.predict_position_using_velocity_and_forces(dt));
                // z is locked: the prediction must not sink under gravity.
                p.translation.z = f64::from(base.translation().z);
                p
            }
            None => self.origin_from_base_placed,
        };
        self.origin_from_base_placed = predicted;
        let angles = self.arm.angles_rad;
        let fk = match self.arm_fk.take() {
            Some(fk) if fk.angles_rad == angles => fk,
            _ => ArmFk {
                angles_rad: angles,
                base_from_joints: model.arm.base_from_joints(&angles),
                base_from_gripper: model.arm.base_from_gripper(&angles),
            },
        };
        let origin_from_palm = predicted * fk.base_from_gripper;
        if !self.link_bodies.is_empty() {
            for (handle, base_from_joint) in self.link_bodies.iter().zip(fk.base_from_joints) {
                if let Some(link) = physics.bodies.get_mut(*handle) {
                    link.set_next_kinematic_position(pose_from_na(&(predicted * base_from_joint)));
                }
            }
        }
        if let Some(palm) = physics.bodies.get_mut(self.palm_body) {
            palm.set_next_kinematic_position(pose_from_na(&origin_from_palm));
        }
        for (i, handle) in self.finger_bodies.iter().enumerate() {
            let offset = self.gripper.offsets_m.get(i).copied().unwrap_or_default();
            let pose = origin_from_palm * model.gripper_from_finger(i, offset);
            if let Some(f) = physics.bodies.get_mut(*handle) {
                f.set_next_kinematic_position(pose_from_na(&pose));
            }
        }
        self.arm_fk = Some(fk);
    }
}
