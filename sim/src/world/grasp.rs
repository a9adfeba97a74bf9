//! Grasps decided by real contacts, held by friction.
//!
//! A grasp is made when *both* fingers of a gripper have a Rapier contact with the baton
//! closer than `contact_distance_m` (read from the narrow phase after the step): then an
//! impulse joint between the palm body and the baton, its frames at the grasp point, keeps
//! their relative pose of that moment (rigid, or with `pad_stiffness_npm` a damped spring
//! along the fingers' axis), the fingers stall where they are and stop touching anything
//! (the joint stands for the pads' contact). The joint holds only while the force
//! it transmits in the plane of the finger pads stays within the pads' friction limit
//! ([`crate::GripperConfig::friction_limit_n`]); beyond it the joint is removed and the
//! baton slips free (no new grasp until the gripper is commanded to open). The joint is
//! also removed as soon as the gripper is commanded to open wider than it is. Two grippers
//! may hold the baton at once (a handover); when nobody holds it, the baton is a free
//! dynamic body again.

use rapier3d::prelude::{
    ColliderHandle, FixedJointBuilder, GenericJoint, GenericJointBuilder, JointAxesMask, JointAxis,
    MotorModel, PhysicsWorld,
};

use nalgebra::Vector3;

use crate::baton::Baton;
use crate::convert::{pose_to_na, vector_to_na};
use crate::world::groups;
use crate::youbot::{Robot, YoubotModel};

/// Gives the fingers of `r` their contacts back (`true`) or takes them (while it holds).
fn finger_contacts(physics: &mut PhysicsWorld, r: &Robot, on: bool) {
    let g = if on {
        groups::finger()
    } else {
        groups::finger_holding()
    };
    for f in r.finger_colliders {
        if let Some(c) = physics.colliders.get_mut(f) {
            c.set_collision_groups(g);
        }
    }
}

/// Removes the grasp joint of every gripper commanded to open.
pub(super) fn release_on_open(physics: &mut PhysicsWorld, robots: &mut [Robot]) {
    for r in robots {
        if r.gripper.opening() {
            r.slipped = false;
            if let Some(j) = r.grasp.take() {
                physics.remove_impulse_joint(j);
                finger_contacts(physics, r, true);
            }
        }
    }
}

fn touches(
    physics: &PhysicsWorld,
    finger: ColliderHandle,
    baton: ColliderHandle,
    max_dist: f32,
) -> bool {
    physics
        .narrow_phase
        .contact_pair(finger, baton)
        .is_some_and(|pair| {
            pair.manifolds()
                .iter()
                .any(|m| m.points.iter().any(|p| p.dist <= max_dist))
        })
}

/// Removes the grasp joints whose force exceeds the friction limit (the baton slips).
///
/// The force the grippers exert on the baton follows from its dynamics over the step:
/// `F = m · Δv / dt − m · g` (Δv of its centre of mass; Rapier only writes back a joint's
/// impulse of the last solver substep, which misses a jerk taken up in the first). With
/// two holders (a handover) each is taken to carry half. The baton's other contacts (the
/// floor, another gripper's finger, an arm link) are not separated out: what they push with
/// is read as grasp load (the floor's support of a baton still standing counts as carried).
/// Without a friction limit
/// (no `grip_force_n`/`grip_friction`) the force is only measured: the grasp never slips.
pub(super) fn slip_beyond_friction(
    physics: &mut PhysicsWorld,
    robots: &mut [Robot],
    baton: &Baton,
    model: &YoubotModel,
    velocity_before: Vector3<f64>,
    dt_secs: f64,
    gravity_mps2: f64,
) {
    let limit_n = model.gripper.friction_limit_n();
    let holders = robots.iter().filter(|r| r.grasp.is_some()).count();
    let Some(b) = physics.bodies.get(baton.body) else {
        return;
    };
    let velocity_after = vector_to_na(b.linvel());
    let mass = f64::from(b.mass());
    #[allow(clippy::cast_precision_loss)] // one or two holders
    let share = 1.0 / holders.max(1) as f64;
    let force_in_origin = (mass * (velocity_after - velocity_before) / dt_secs
        + Vector3::new(0.0, 0.0, mass * gravity_mps2))
        * share;
    for r in robots {
        r.grasp_force_n = 0.0;
        if r.grasp.is_none() {
            continue;
        }
        let Some(palm) = physics.bodies.get(r.palm_body) else {
            continue;
        };
        let in_palm = pose_to_na(palm.position()).rotation.inverse() * force_in_origin;
        r.grasp_force_n = in_palm.x.hypot(in_palm.z);
        if limit_n.is_some_and(|limit| r.grasp_force_n > limit)
            && let Some(j) = r.grasp.take()
        {
            physics.remove_impulse_joint(j);
            r.slipped = true;
            finger_contacts(physics, r, true);
            // The pads lose their hold: they stand off the baton by the contact distance
            // and stay there (Rapier's contact friction of the stalled pads would otherwise
            // hold what the grip cannot).
            for o in &mut r.gripper.offsets_m {
                *o += 2.0 * model.gripper.contact_distance_m;
            }
        }
    }
}

/// Updates which fingers touch the baton and creates the grasp joints.
pub(super) fn update_contacts_and_grasp(
    physics: &mut PhysicsWorld,
    robots: &mut [Robot],
    baton: &Baton,
    model: &YoubotModel,
) {
    #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
    let max_dist = model.gripper.contact_distance_m as f32;
    for r in robots {
        r.touching = r
            .finger_colliders
            .map(|f| touches(physics, f, baton.collider, max_dist));
        if r.grasp.is_some()
            || r.slipped
            || r.gripper.opening()
            || !(r.touching[0] && r.touching[1])
        {
            continue;
        }
        let (Some(palm), Some(b)) = (
            physics.bodies.get(r.palm_body),
            physics.bodies.get(baton.body),
        ) else {
            continue;
        };
        // The joint's frames sit at the grasp point between the pads (the palm body's frame),
        // as the pads hold the baton there: anchored at the baton's own origin (its bottom,
        // 0.25 m away) the lever made the two-iteration solver ring and spin the baton.
        let baton_from_palm = b.position().inv_mul(palm.position());
        // The palm does not push the baton it holds (the joint carries that).
        let joint: GenericJoint = match model.gripper.pad_stiffness_npm {
            // Soft pads: along the fingers' axis a critically damped spring (force-based,
            // N/m), elsewhere rigid.
            Some(k) => {
                let damping = 2.0 * (k * f64::from(b.mass())).sqrt();
                #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
                GenericJointBuilder::new(JointAxesMask::LOCKED_FIXED_AXES ^ JointAxesMask::LIN_Y)
                    .local_frame2(baton_from_palm)
                    .motor_model(JointAxis::LinY, MotorModel::ForceBased)
                    .motor_position(JointAxis::LinY, 0.0, k as f32, damping as f32)
                    .contacts_enabled(false)
                    .build()
            }
            None => FixedJointBuilder::new()
                .local_frame2(baton_from_palm)
                .contacts_enabled(false)
                .build()
                .into(),
        };
        r.grasp = Some(physics.insert_impulse_joint(r.palm_body, baton.body, joint));
        finger_contacts(physics, r, false);
    }
}
