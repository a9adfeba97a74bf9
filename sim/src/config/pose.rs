//! Poses and timing blocks as they are written in a scenario file.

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

/// When a sensor measures and how its data reaches the receiver.
///
/// A sensor measures at `rate_hz` (at the first physics step at or after each period); a
/// reading taken inside a dropout window `[t0, t1]` (seconds of simulation time) is lost; the
/// others arrive `latency_secs + jitter_secs·u` later, `u` uniform in [0, 1) drawn per
/// reading and receiver, so with jitter they may arrive out of order. Every sample carries
/// the time it was measured.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingConfig {
    /// Measurement rate, Hz (> 0).
    pub rate_hz: f64,
    /// Fixed transport delay, seconds (default 0).
    #[serde(default)]
    pub latency_secs: f64,
    /// Extra random delay, seconds, uniform in [0, jitter_secs) (default 0).
    #[serde(default)]
    pub jitter_secs: f64,
    /// Windows `[t0, t1]` (seconds) in which readings are lost (default none).
    #[serde(default)]
    pub dropouts: Vec<[f64; 2]>,
}
