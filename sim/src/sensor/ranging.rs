//! Radio ranging: distances from a robot frame to fixed senders.

use nalgebra::Vector3;
use rand::rngs::StdRng;
use std::sync::Arc;
use worldmodel::{Measurement, Sample};

use super::channel::{Link, Schedule, gaussian, sensor_rng};
use crate::RangingConfig;

/// Distances (plus Gaussian noise) from the origin of `frame` to each sender.
#[derive(Clone, Debug)]
pub(crate) struct Ranging {
    pub(crate) system: String,
    pub(crate) frame: String,
    senders: Vec<(Arc<str>, Vector3<f64>)>,
    noise_m: f64,
    schedule: Schedule,
    link: Link,
    rng: StdRng,
}

impl Ranging {
    pub(crate) fn new(c: &RangingConfig, seed: u64) -> Self {
        let first = c
            .senders
            .first()
            .map_or(c.frame.as_str(), |s| s.sensor.as_str());
        Self {
            system: c.system.clone(),
            frame: c.frame.clone(),
            senders: c
                .senders
                .iter()
                .map(|s| (s.sensor.as_str().into(), Vector3::from(s.xyz)))
                .collect(),
            noise_m: c.noise_m,
            schedule: Schedule::new(c.timing.rate_hz),
            link: Link::new(&c.timing),
            rng: sensor_rng(seed, first),
        }
    }

    pub(crate) fn update(&mut self, t_secs: f64, p_in_origin: &Vector3<f64>) -> Vec<(f64, Sample)> {
        if !self.schedule.due(t_secs) || self.link.lost(t_secs) {
            return Vec::new();
        }
        let mut out = Vec::with_capacity(self.senders.len());
        for (id, sender) in &self.senders {
            let d = (sender - p_in_origin).norm() + gaussian(&mut self.rng, self.noise_m);
            let delay = self.link.delay_secs(&mut self.rng);
            out.push((
                delay,
                Sample::new(t_secs, id.clone(), Measurement::Distance(d)),
            ));
        }
        out
    }
}
