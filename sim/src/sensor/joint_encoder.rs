//! Arm joint encoders: one sensor id per joint.

use rand::rngs::StdRng;
use std::sync::Arc;
use worldmodel::{Measurement, Sample};

use super::channel::{Link, Schedule, gaussian, sensor_rng};
use crate::ArmEncoderConfig;
use crate::youbot::arm::ARM_JOINT_COUNT;

/// Joint angles plus Gaussian noise, as [`Measurement::State`]`(vec![angle])`.
#[derive(Clone, Debug)]
pub(crate) struct JointEncoders {
    pub(crate) robot: usize,
    sensors: Vec<Arc<str>>,
    /// Other systems that get the same readings.
    pub(crate) shared_with: Vec<String>,
    noise_rad: f64,
    schedule: Schedule,
    link: Link,
    rng: StdRng,
}

impl JointEncoders {
    pub(crate) fn new(robot: usize, c: &ArmEncoderConfig, seed: u64) -> Self {
        let first = c.sensors.first().map_or("", String::as_str);
        Self {
            robot,
            sensors: c.sensors.iter().map(|s| s.as_str().into()).collect(),
            shared_with: c.shared_with.clone(),
            noise_rad: c.noise_rad,
            schedule: Schedule::new(c.timing.rate_hz),
            link: Link::new(&c.timing),
            rng: sensor_rng(seed, first),
        }
    }

    pub(crate) fn update(
        &mut self,
        t_secs: f64,
        angles_rad: &[f64; ARM_JOINT_COUNT],
    ) -> Vec<(f64, Sample)> {
        if !self.schedule.due(t_secs) || self.link.lost(t_secs) {
            return Vec::new();
        }
        let delay = self.link.delay_secs(&mut self.rng);
        self.sensors
            .iter()
            .zip(angles_rad)
            .map(|(id, q)| {
                let v = q + gaussian(&mut self.rng, self.noise_rad);
                (
                    delay,
                    Sample::new(t_secs, id.clone(), Measurement::State(vec![v])),
                )
            })
            .collect()
    }
}
