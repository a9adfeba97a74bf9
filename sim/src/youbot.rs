//! One youBot: omnidirectional base, arm and gripper, as Rapier bodies.
//!
//! - Base: a dynamic box (chassis and wheels in one collider, `clearance_m` above the
//!   floor) with z translation, roll and pitch locked, so it moves in the floor plane;
//!   the wheels push it by traction forces ([`base`]). It is never teleported.
//! - Arm: ideal position servos with rate limits; the gripper ("palm") and the two fingers
//!   are kinematic position-based bodies placed every step by forward kinematics from the
//!   base pose predicted for the end of the step. The fingers have box colliders; the arm
//!   links have none (DESIGN.md: 7 kinematic bodies ≈ 8.5 µs a step, multibody arms
//!   ≈ 150 µs, so the kinematic arm keeps the ≥ 1000× real-time goal).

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

/// One robot in the world.
#[derive(Clone, Debug)]
pub(crate) struct Robot {
    pub(crate) system: String,
    pub(crate) base_body: RigidBodyHandle,
    pub(crate) palm_body: RigidBodyHandle,
    pub(crate) finger_bodies: [RigidBodyHandle; 2],
    pub(crate) finger_colliders: [ColliderHandle; 2],
    pub(crate) drive: BaseDrive,
    pub(crate) arm: ArmState,
    pub(crate) gripper: GripperState,
    pub(crate) grasp: Option<ImpulseJointHandle>,
    pub(crate) touching: [bool; 2],
    /// Base pose (in Origin) the arm was placed from in the last step.
    pub(crate) origin_from_base_placed: Pose,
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
        let palm_body = physics.insert_body(
            RigidBodyBuilder::kinematic_position_based().pose(pose_from_na(&origin_from_palm)),
        );
        let g = &model.gripper;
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
            system: r.system.clone(),
            base_body,
            palm_body,
            finger_bodies: [f0, f1],
            finger_colliders: [c0, c1],
            drive: BaseDrive::new(b, &c.youbot.wheels, c.gravity_mps2),
            arm,
            gripper,
            grasp: None,
            touching: [false; 2],
            origin_from_base_placed: origin_from_start,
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
            .update(dt_secs, self.touching, self.grasp.is_some());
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
        let origin_from_palm = predicted * model.arm.base_from_gripper(&self.arm.angles_rad);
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
    }
}
