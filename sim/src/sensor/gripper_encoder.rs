//! The gripper encoder: the position of each finger, one sensor id per finger.

use rand::rngs::StdRng;
use std::sync::Arc;
use worldmodel::{Measurement, Sample};

use super::channel::{Link, Schedule, gaussian, sensor_rng};
use crate::GripperEncoderConfig;

/// Each finger pad's distance from the grasp point (m) plus Gaussian noise, as
/// [`Measurement::State`]`(vec![position])`.
#[derive(Clone, Debug)]
pub(crate) struct GripperEncoder {
    pub(crate) robot: usize,
    sensors: Vec<Arc<str>>,
    noise_m: f64,
    schedule: Schedule,
    link: Link,
    rng: StdRng,
}

impl GripperEncoder {
    pub(crate) fn new(robot: usize, c: &GripperEncoderConfig, seed: u64) -> Self {
        let first = c.sensors.first().map_or("", String::as_str);
        Self {
            robot,
            sensors: c.sensors.iter().map(|s| s.as_str().into()).collect(),
            noise_m: c.noise_m,
            schedule: Schedule::new(c.timing.rate_hz),
            link: Link::new(&c.timing),
            rng: sensor_rng(seed, first),
        }
    }

    pub(crate) fn update(&mut self, t_secs: f64, positions_m: &[f64; 2]) -> Vec<(f64, Sample)> {
        if !self.schedule.due(t_secs) || self.link.lost(t_secs) {
            return Vec::new();
        }
        let delay = self.link.delay_secs(&mut self.rng);
        self.sensors
            .iter()
            .zip(positions_m)
            .map(|(id, x)| {
                let v = x + gaussian(&mut self.rng, self.noise_m);
                (
                    delay,
                    Sample::new(t_secs, id.clone(), Measurement::State(vec![v])),
                )
            })
            .collect()
    }
}
