//! Perception on raw sensor data, where an application (on a real robot or on the simulation)
//! turns it into samples: a laser scan and the pole detection in it (paper §6.1).
//!
//! The simulation produces [`LaserScan`] values; a recorded `sensor_msgs/LaserScan` decodes
//! into the same value, so one implementation serves both.

mod pole;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

pub use pole::detect_pole;

/// One raw laser scan, as the scanner reports it (like ROS `sensor_msgs/LaserScan`).
///
/// Ray `i` points at `angle_min_rad + i · angle_increment_rad` about z of the sensor frame
/// (0 = sensor x). `ranges_m[i]` is `None` when nothing was hit within the range limits.
/// Serde gives it a wire form (a distributed run's scans).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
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

    /// Whether the bearing of `p` (in the sensor frame, about z) lies between the first and
    /// the last ray: where a point outside, a pole-like cluster is something else.
    pub fn covers_bearing_of(&self, p: &Vector3<f64>) -> bool {
        let bearing = p.y.atan2(p.x);
        let last = self.ranges_m.len().saturating_sub(1);
        (self.angle_min_rad..=self.angle_rad(last)).contains(&bearing)
    }
}

/// Parameters of [`detect_pole`] (`[application.pole_detection]` in a handover scenario file); the pole
/// diameter is given apart.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PoleDetectionConfig {
    /// Only clusters lying entirely within this distance of the expected position count, m
    /// (paper §6.1: 0.5).
    pub search_radius_m: f64,
    /// Consecutive points farther apart than this start a new cluster, m.
    pub cluster_gap_m: f64,
    /// Accepted difference between the cluster width and the pole diameter, m.
    pub width_tolerance_m: f64,
    /// Fewest points a cluster needs.
    pub min_points: usize,
}

/// The application's processing step on a scan of the laser `sensor` (a position
/// observation `laser frame → pole frame`) in `system`'s view, as in the paper (§6.1): the
/// pole searched within `params.search_radius_m` of where the view expects it (its
/// estimate of the observation's `from → to`), when that lies in the scanner's field of
/// view; the detected axis point with the expected height in the laser frame (the pole
/// stands upright where expected) becomes a position sample stamped with the scan.
///
/// `Ok(None)`: the view has no expectation yet, it lies out of view, or nothing matched.
///
/// # Errors
/// `sensor` is not an observation of the model, or not a position observation
/// ([`crate::Error::MeasurementMismatch`]).
pub fn pole_sample(
    world: &crate::World,
    system: &str,
    sensor: &str,
    scan: &LaserScan,
    diameter_m: f64,
    params: &PoleDetectionConfig,
) -> crate::Result<Option<crate::Sample>> {
    let model = world.model();
    let id = model.observation_of(sensor)?;
    let Some(observation) = model.observation(id) else {
        return Ok(None);
    };
    if observation.kind != crate::ObservationKind::Position {
        return Err(crate::Error::MeasurementMismatch {
            sensor: sensor.to_string(),
            expected: observation.kind.name().to_string(),
        });
    }
    let Ok(expected) = world
        .view(system)
        .and_then(|v| v.pose(model, observation.from, observation.to))
    else {
        return Ok(None);
    };
    let expected = expected.translation.vector;
    if !scan.covers_bearing_of(&expected) {
        return Ok(None);
    }
    Ok(detect_pole(scan, &expected, diameter_m, params).map(|c| {
        crate::Sample::new(
            scan.stamp_secs,
            sensor,
            crate::Measurement::Position(Vector3::new(c.x, c.y, expected.z)),
        )
    }))
}
