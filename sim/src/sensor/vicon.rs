//! Vicon: marker poses in the Tracking Origin, sent over "WiFi" to each receiver.

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use std::sync::Arc;
use worldmodel::{Measurement, Pose, Sample};

use super::channel::{Link, Schedule, gaussian, sensor_rng};
use crate::ViconConfig;

/// Measures `tracking_from_marker` for each marker, adds noise (per-axis position noise and
/// a small rotation `exp(δ)`, δ per-axis Gaussian) and sends the same reading to every
/// receiver with its own delay.
#[derive(Clone, Debug)]
pub(crate) struct Vicon {
    /// (sensor id, marker frame name).
    pub(crate) markers: Vec<(Arc<str>, String)>,
    pub(crate) receivers: Vec<String>,
    position_noise_m: f64,
    rotation_noise_rad: f64,
    schedule: Schedule,
    link: Link,
    rng: StdRng,
}

impl Vicon {
    pub(crate) fn new(c: &ViconConfig, seed: u64) -> Self {
        Self {
            markers: c
                .markers
                .iter()
                .map(|m| (m.sensor.as_str().into(), m.frame.clone()))
                .collect(),
            receivers: c.receivers.clone(),
            position_noise_m: c.position_noise_m,
            rotation_noise_rad: c.rotation_noise_rad,
            schedule: Schedule::new(c.timing.rate_hz),
            link: Link::new(&c.timing),
            rng: sensor_rng(seed, "vicon"),
        }
    }

    /// Whether readings are due at `t_secs` (and not in a dropout).
    pub(crate) fn due(&mut self, t_secs: f64) -> bool {
        self.schedule.due(t_secs) && !self.link.lost(t_secs)
    }

    /// One noisy reading of `tracking_from_marker`, addressed to every receiver with its delay.
    pub(crate) fn measure(
        &mut self,
        t_secs: f64,
        marker: usize,
        tracking_from_marker: &Pose,
    ) -> Vec<(&str, f64, Sample)> {
        let sensor: Arc<str> = self
            .markers
            .get(marker)
            .map_or_else(|| Arc::from(""), |m| Arc::clone(&m.0));
        let mut noise = |s: f64| {
            Vector3::new(
                gaussian(&mut self.rng, s),
                gaussian(&mut self.rng, s),
                gaussian(&mut self.rng, s),
            )
        };
        let dp = noise(self.position_noise_m);
        let dr = noise(self.rotation_noise_rad);
        let noisy = Pose::from_parts(
            Translation3::from(tracking_from_marker.translation.vector + dp),
            UnitQuaternion::from_scaled_axis(dr) * tracking_from_marker.rotation,
        );
        let sample = Sample::new(t_secs, sensor, Measurement::Pose(noisy));
        self.receivers
            .iter()
            .map(|r| {
                (
                    r.as_str(),
                    self.link.delay_secs(&mut self.rng),
                    sample.clone(),
                )
            })
            .collect::<Vec<_>>()
    }
}
