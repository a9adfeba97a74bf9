//! The one place where Rapier's glam math meets the world model's nalgebra math.
//!
//! Rapier 0.36 computes in `f32` with glam types (`Vec3`, `Quat`, `Pose3`); the world model
//! and everything public in this crate use `f64` nalgebra ([`worldmodel::Pose`]).

use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose as RapierPose, Rotation, Vector};
use worldmodel::Pose;

/// glam vector (f32) to nalgebra vector (f64).
pub(crate) fn vector_to_na(v: Vector) -> Vector3<f64> {
    Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z))
}

/// nalgebra vector (f64) to glam vector (f32).
#[allow(clippy::cast_possible_truncation)] // Rapier computes in f32 by design.
pub(crate) fn vector_from_na(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

/// glam quaternion (f32) to nalgebra unit quaternion (f64).
pub(crate) fn rotation_to_na(q: Rotation) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(Quaternion::new(
        f64::from(q.w),
        f64::from(q.x),
        f64::from(q.y),
        f64::from(q.z),
    ))
}

/// nalgebra unit quaternion (f64) to glam quaternion (f32).
#[allow(clippy::cast_possible_truncation)] // Rapier computes in f32 by design.
pub(crate) fn rotation_from_na(q: &UnitQuaternion<f64>) -> Rotation {
    let c = q.quaternion().coords; // [x, y, z, w]
    Rotation::from_xyzw(c.x as f32, c.y as f32, c.z as f32, c.w as f32).normalize()
}

/// Rapier pose to world-model pose.
pub(crate) fn pose_to_na(p: &RapierPose) -> Pose {
    Pose::from_parts(
        Translation3::from(vector_to_na(p.translation)),
        rotation_to_na(p.rotation),
    )
}

/// World-model pose to Rapier pose.
pub(crate) fn pose_from_na(p: &Pose) -> RapierPose {
    RapierPose::from_parts(
        vector_from_na(&p.translation.vector),
        rotation_from_na(&p.rotation),
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may panic
mod tests {
    use super::*;

    #[test]
    fn pose_round_trip_keeps_f32_precision() {
        let p = Pose::from_parts(
            Translation3::new(1.5, -2.25, 0.125),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 2.5),
        );
        let back = pose_to_na(&pose_from_na(&p));
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-6);
        // A point maps the same way through both representations.
        let q = Vector3::new(0.3, 0.2, -0.1);
        let via_glam = vector_to_na(pose_from_na(&p).transform_point(vector_from_na(&q)));
        let via_na = p.transform_point(&q.into()).coords;
        assert!((via_glam - via_na).norm() < 1e-6);
    }
}
