//! Compass: yaw of the base relative to Origin.

use rand::rngs::StdRng;
use std::sync::Arc;
use worldmodel::{Measurement, Pose, Sample, yaw_of};

use super::channel::{Link, Schedule, gaussian, sensor_rng};
use crate::CompassConfig;

/// Yaw of a robot base in Origin plus Gaussian noise, wrapped to (−π, π].
#[derive(Clone, Debug)]
pub(crate) struct Compass {
    pub(crate) robot: usize,
    sensor: Arc<str>,
    noise_rad: f64,
    schedule: Schedule,
    link: Link,
    rng: StdRng,
}

impl Compass {
    pub(crate) fn new(robot: usize, c: &CompassConfig, seed: u64) -> Self {
        Self {
            robot,
            sensor: c.sensor.as_str().into(),
            noise_rad: c.noise_rad,
            schedule: Schedule::new(c.timing.rate_hz),
            link: Link::new(&c.timing),
            rng: sensor_rng(seed, &c.sensor),
        }
    }

    pub(crate) fn update(&mut self, t_secs: f64, origin_from_base: &Pose) -> Option<(f64, Sample)> {
        if !self.schedule.due(t_secs) || self.link.lost(t_secs) {
            return None;
        }
        let yaw = yaw_of(origin_from_base) + gaussian(&mut self.rng, self.noise_rad);
        let wrapped = (-yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
        let yaw = std::f64::consts::PI - wrapped;
        let sample = Sample::new(t_secs, self.sensor.clone(), Measurement::Yaw(yaw));
        Some((self.link.delay_secs(&mut self.rng), sample))
    }
}
