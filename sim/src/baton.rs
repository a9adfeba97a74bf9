//! The baton: a free dynamic cylinder standing on the floor.

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle,
};

use crate::BatonConfig;
use crate::convert::pose_from_na;
use crate::world::groups;

/// Handles of the baton's body and collider.
#[derive(Clone, Debug)]
pub(crate) struct Baton {
    pub(crate) body: RigidBodyHandle,
    pub(crate) collider: ColliderHandle,
    pub(crate) floor_tolerance_m: f64,
}

impl Baton {
    /// The body frame is the baton frame (bottom centre, z along the axis); Rapier's
    /// cylinder (axis y, centred) sits half a length up, turned +90° about x.
    pub(crate) fn spawn(physics: &mut PhysicsWorld, c: &BatonConfig) -> Baton {
        let half = 0.5 * c.length_m;
        let collider_in_baton = worldmodel::Pose::from_parts(
            Translation3::new(0.0, 0.0, half),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
        );
        #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
        let collider = ColliderBuilder::cylinder(half as f32, (0.5 * c.diameter_m) as f32)
            .position(pose_from_na(&collider_in_baton))
            .mass(c.mass_kg as f32)
            .friction(c.friction as f32)
            .restitution(c.restitution as f32)
            .collision_groups(groups::baton());
        // It may sleep while it stands untouched (a kinematic finger or a base touching it
        // wakes it up).
        let body = RigidBodyBuilder::dynamic().pose(pose_from_na(&c.pose_in_origin.to_pose()));
        let (body, collider) = physics.insert(body, collider);
        Baton {
            body,
            collider,
            floor_tolerance_m: c.floor_tolerance_m,
        }
    }

    /// Height of the lowest point of the baton above the floor, m.
    pub(crate) fn lowest_point_m(&self, physics: &PhysicsWorld) -> Option<f64> {
        physics
            .colliders
            .get(self.collider)
            .map(|c| f64::from(c.compute_aabb().mins.z))
    }
}
