//! Poses, twists and input validation.
//!
//! A [`Pose`] named `a_from_b` maps coordinates in frame `b` to coordinates in frame `a`
//! (`p_in_a = a_from_b * p_in_b`). SI units, radians, right-handed, z up (REP 103).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// A rigid transform `a_from_b`: rotation then translation, metres and radians.
pub type Pose = Isometry3<f64>;

/// Tolerance on `|q| - 1` for a quaternion given by a user or a sensor.
///
/// A rotation whose quaternion norm differs from one by more than this is rejected with
/// [`crate::Error::RotationNotNormalized`] instead of being normalised silently.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-6;

/// The velocity of frame `b` relative to frame `a`, expressed in `a`, reference point at
/// the origin of `b` (metres per second, radians per second).
///
/// # Example
/// ```
/// use worldmodel::{Pose, Twist};
/// use nalgebra::Vector3;
/// let a_from_b = Pose::translation(1.0, 0.0, 0.0);
/// let twist_ab = Twist::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0));
/// let twist_bc = Twist::zero();
/// let b_from_c = Pose::translation(1.0, 0.0, 0.0);
/// // b spins at 1 rad/s about its own z; c sits 1 m out on b: it moves at 1 m/s along y.
/// let twist_ac = twist_ab.compose(&a_from_b, &twist_bc, &b_from_c);
/// assert!((twist_ac.linear.y - 1.0).abs() < 1e-12);
/// ```
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Twist {
    /// Linear velocity of the origin of `b`, in `a`, m/s.
    pub linear: Vector3<f64>,
    /// Angular velocity of `b`, in `a`, rad/s.
    pub angular: Vector3<f64>,
}

impl Default for Twist {
    fn default() -> Self {
        Self::zero()
    }
}

impl Twist {
    /// Builds a twist from its linear and angular parts.
    pub fn new(linear: Vector3<f64>, angular: Vector3<f64>) -> Self {
        Self { linear, angular }
    }

    /// The twist of a frame at rest.
    pub fn zero() -> Self {
        Self::new(Vector3::zeros(), Vector3::zeros())
    }

    /// The twist of `c` relative to `a` from `self` = twist of `b` relative to `a` and
    /// `twist_bc`, given the poses `a_from_b` and `b_from_c` (the paper's CombineTwist).
    pub fn compose(&self, a_from_b: &Pose, twist_bc: &Twist, b_from_c: &Pose) -> Twist {
        let r_ab = a_from_b.rotation;
        let p_bc_in_a = r_ab * b_from_c.translation.vector;
        Twist {
            linear: self.linear + self.angular.cross(&p_bc_in_a) + r_ab * twist_bc.linear,
            angular: self.angular + r_ab * twist_bc.angular,
        }
    }

    /// The twist of `a` relative to `b`, expressed in `b`, given `self` = twist of `b`
    /// relative to `a` and the pose `a_from_b`.
    pub fn inverse(&self, a_from_b: &Pose) -> Twist {
        let r_ba = a_from_b.rotation.inverse();
        let p_ab = a_from_b.translation.vector;
        Twist {
            linear: r_ba * (self.angular.cross(&p_ab) - self.linear),
            angular: -(r_ba * self.angular),
        }
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.linear
            .iter()
            .chain(self.angular.iter())
            .all(|v| v.is_finite())
    }
}

/// A planar pose `x, y, yaw` as a 3-D pose about z.
pub fn planar_pose(x: f64, y: f64, yaw: f64) -> Pose {
    Pose::from_parts(
        Translation3::new(x, y, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// The yaw (rotation about z, radians in (-π, π]) of a pose.
pub fn yaw_of(pose: &Pose) -> f64 {
    pose.rotation.euler_angles().2
}

/// Whether every component of the pose is finite.
pub fn pose_is_finite(pose: &Pose) -> bool {
    pose.translation.vector.iter().all(|v| v.is_finite())
        && pose.rotation.coords.iter().all(|v| v.is_finite())
}

/// Builds a rotation from quaternion components `[x, y, z, w]`, refusing non-finite values
/// and norms off one by more than [`QUATERNION_NORM_TOLERANCE`].
pub fn try_rotation_from_xyzw(xyzw: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    if xyzw.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let q = nalgebra::Quaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]);
    if (q.norm() - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return None;
    }
    Some(UnitQuaternion::new_normalize(q))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn twist_inverse_of_spinning_frame_matches_hand_computation() {
        // b is 1 m along x of a, spinning at 1 rad/s about z: origin of b moves at +1 m/s in y.
        let a_from_b = Pose::translation(1.0, 0.0, 0.0);
        let twist_ab = Twist::new(Vector3::new(0.0, 1.0, 0.0), Vector3::new(0.0, 0.0, 1.0));
        let twist_ba = twist_ab.inverse(&a_from_b);
        // Hand computation: v_ba = R^T (ω × p_ab - v_ab) = (0,0,1)×(1,0,0) - (0,1,0) = (0,1,0) - (0,1,0) = 0.
        assert!(twist_ba.linear.norm() < 1e-12);
        assert!((twist_ba.angular.z + 1.0).abs() < 1e-12);
    }

    #[test]
    fn quaternion_off_unit_norm_is_refused() {
        assert!(try_rotation_from_xyzw([0.0, 0.0, 0.0, 1.0]).is_some());
        assert!(try_rotation_from_xyzw([0.0, 0.0, 0.0, 1.1]).is_none());
        assert!(try_rotation_from_xyzw([f64::NAN, 0.0, 0.0, 1.0]).is_none());
    }
}
