//! Grasps decided by real contacts.
//!
//! A grasp is made when *both* fingers of a gripper have a Rapier contact with the baton
//! closer than `contact_distance_m` (read from the narrow phase after the step): then a
//! fixed impulse joint between the palm body and the baton keeps their relative pose of
//! that moment, and the fingers stall where they are. The joint is removed as soon as the
//! gripper is commanded to open wider than it is. Two grippers may hold the baton at once
//! (a handover); when nobody holds it, the baton is a free dynamic body again.

use rapier3d::prelude::{ColliderHandle, FixedJointBuilder, PhysicsWorld};

use crate::baton::Baton;
use crate::youbot::{Robot, YoubotModel};

/// Removes the grasp joint of every gripper commanded to open.
pub(super) fn release_on_open(physics: &mut PhysicsWorld, robots: &mut [Robot]) {
    for r in robots {
        if r.gripper.opening()
            && let Some(j) = r.grasp.take()
        {
            physics.remove_impulse_joint(j);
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
        if r.grasp.is_some() || r.gripper.opening() || !(r.touching[0] && r.touching[1]) {
            continue;
        }
        let (Some(palm), Some(b)) = (
            physics.bodies.get(r.palm_body),
            physics.bodies.get(baton.body),
        ) else {
            continue;
        };
        let palm_from_baton = palm.position().inv_mul(b.position());
        let joint = FixedJointBuilder::new().local_frame1(palm_from_baton);
        r.grasp = Some(physics.insert_impulse_joint(r.palm_body, baton.body, joint));
    }
}
