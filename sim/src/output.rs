//! What a step delivers: samples and laser scans that arrive at their receivers.

use std::sync::Arc;

use nalgebra::Vector3;
use worldmodel::Sample;

/// One sample arriving at one receiving system.
#[derive(Clone, Debug, PartialEq)]
pub struct Delivery {
    /// System id of the receiver, e.g. `youbot_a` (shared by every delivery to it).
    pub receiver: Arc<str>,
    /// The sample, stamped with its measurement time.
    pub sample: Sample,
}

/// One raw laser scan, as the scanner reports it (like ROS `sensor_msgs/LaserScan`).
///
/// Ray `i` points at `angle_min_rad + i · angle_increment_rad` about z of the sensor frame
/// (0 = sensor x). `ranges_m[i]` is `None` when nothing was hit within the range limits.
/// Serde gives it a wire form (a distributed run's scans).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LaserScan {
    /// Measurement time, seconds.
    pub stamp_secs: f64,
    /// Sensor id, e.g. `laser_a`.
    pub sensor: String,
    /// System id of the receiver.
    pub receiver: String,
    /// Angle of the first ray, rad.
    pub angle_min_rad: f64,
    /// Angle between rays, rad.
    pub angle_increment_rad: f64,
    /// Measured ranges, m.
    pub ranges_m: Vec<Option<f64>>,
}

impl LaserScan {
    /// Angle of ray `i`, rad.
    pub fn angle_rad(&self, i: usize) -> f64 {
        #[allow(clippy::cast_precision_loss)] // at most 100 000 rays
        let k = i as f64;
        self.angle_min_rad + k * self.angle_increment_rad
    }

    /// The hit points in the sensor frame (z = 0), with their ray index.
    pub fn points_in_sensor(&self) -> impl Iterator<Item = (usize, Vector3<f64>)> + '_ {
        self.ranges_m.iter().enumerate().filter_map(|(i, r)| {
            r.map(|r| {
                let a = self.angle_rad(i);
                (i, Vector3::new(r * a.cos(), r * a.sin(), 0.0))
            })
        })
    }
}

/// Everything that arrives at receivers during one step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepOutput {
    /// Samples, in arrival order.
    pub samples: Vec<Delivery>,
    /// Laser scans, in arrival order.
    pub scans: Vec<LaserScan>,
}
