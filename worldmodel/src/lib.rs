//! # worldmodel
//!
//! The paper's contribution: an application states *logical* relations between coordinate
//! frames and the *meaning* of sensor data (observations); estimators derive the geometry.
//! No simulator, no viewer: this crate is usable on a real robot.
#![deny(missing_docs)]

mod math;
mod sample;

pub use math::{
    QUATERNION_NORM_TOLERANCE, Pose, Twist, planar_pose, pose_is_finite, try_rotation_from_xyzw,
    yaw_of,
};
pub use sample::{Measurement, Sample};
