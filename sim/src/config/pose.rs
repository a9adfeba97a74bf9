//! Poses as they are written in a scenario file.

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;
use worldmodel::Pose;

/// A pose written URDF-style: translation `xyz` (m) and fixed-axis roll, pitch, yaw `rpy`
/// (rad, applied about x, then y, then z). Both default to zero.
///
/// Written in TOML as an inline table, e.g. `{ xyz = [0.167, 0.0, 0.245] }` or
/// `{ xyz = [4.0, 0.9, 0.0], rpy = [0.0, 0.0, 3.14159] }`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    /// Translation, metres.
    #[serde(default)]
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw, radians.
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl PoseConfig {
    /// The pose `parent_from_child` this entry describes.
    pub fn to_pose(&self) -> Pose {
        Pose::from_parts(
            Translation3::new(self.xyz[0], self.xyz[1], self.xyz[2]),
            UnitQuaternion::from_euler_angles(self.rpy[0], self.rpy[1], self.rpy[2]),
        )
    }

    /// A pose from a translation only.
    pub fn from_xyz(xyz: [f64; 3]) -> Self {
        Self { xyz, rpy: [0.0; 3] }
    }

    /// Translation as a vector.
    pub fn translation(&self) -> Vector3<f64> {
        Vector3::new(self.xyz[0], self.xyz[1], self.xyz[2])
    }

    pub(crate) fn is_finite(&self) -> bool {
        self.xyz
            .iter()
            .chain(self.rpy.iter())
            .all(|v| v.is_finite())
    }
}
