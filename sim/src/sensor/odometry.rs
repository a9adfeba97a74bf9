//! Wheel encoders → odometry of Start Position → base.

use rand::rngs::StdRng;
use std::sync::Arc;
use worldmodel::{Measurement, Sample, planar_pose};

use super::channel::{Link, Schedule, gaussian, sensor_rng};
use crate::OdometryConfig;
use crate::youbot::mecanum::Mecanum;

/// Integrates encoder deltas with the mecanum forward kinematics into a planar pose.
#[derive(Clone, Debug)]
pub(crate) struct Odometry {
    pub(crate) robot: usize,
    sensor: Arc<str>,
    mecanum: Mecanum,
    angle_noise_rad: f64,
    radius_scale: [f64; 4],
    last_reading_rad: Option<[f64; 4]>,
    /// x, y (m) and yaw (rad) of the base in its start position.
    x: f64,
    y: f64,
    yaw: f64,
    schedule: Schedule,
    link: Link,
    rng: StdRng,
}

impl Odometry {
    pub(crate) fn new(robot: usize, c: &OdometryConfig, mecanum: Mecanum, seed: u64) -> Self {
        Self {
            robot,
            sensor: c.sensor.as_str().into(),
            mecanum,
            angle_noise_rad: c.angle_noise_rad,
            radius_scale: c.radius_error.map(|e| 1.0 + e),
            // The wheel angles start at zero: the first step's motion counts too.
            last_reading_rad: Some([0.0; 4]),
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
            schedule: Schedule::new(c.timing.rate_hz),
            link: Link::new(&c.timing),
            rng: sensor_rng(seed, &c.sensor),
        }
    }

    /// The pose integrated so far, `start_from_base` (ground truth for metrics).
    pub(crate) fn reading(&self) -> worldmodel::Pose {
        planar_pose(self.x, self.y, self.yaw)
    }

    /// Reads the encoders (every step) and integrates; returns a sample with its delay when
    /// one is due and not lost.
    pub(crate) fn update(
        &mut self,
        t_secs: f64,
        wheel_angles_rad: &[f64; 4],
    ) -> Option<(f64, Sample)> {
        let reading: [f64; 4] = std::array::from_fn(|i| {
            wheel_angles_rad[i] + gaussian(&mut self.rng, self.angle_noise_rad)
        });
        if let Some(last) = self.last_reading_rad {
            // Wheel angle increments scaled by the (wrong) effective radius odometry assumes.
            let delta: [f64; 4] =
                std::array::from_fn(|i| (reading[i] - last[i]) * self.radius_scale[i]);
            let [dx, dy, dyaw] = self.mecanum.body_twist(delta);
            let mid = self.yaw + 0.5 * dyaw;
            self.x += dx * mid.cos() - dy * mid.sin();
            self.y += dx * mid.sin() + dy * mid.cos();
            self.yaw += dyaw;
        }
        self.last_reading_rad = Some(reading);
        if !self.schedule.due(t_secs) || self.link.lost(t_secs) {
            return None;
        }
        let sample = Sample::new(
            t_secs,
            self.sensor.clone(),
            Measurement::Pose(planar_pose(self.x, self.y, self.yaw)),
        );
        Some((self.link.delay_secs(&mut self.rng), sample))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may panic
mod tests {
    use super::*;
    use crate::TimingConfig;

    #[test]
    fn exact_encoders_integrate_a_straight_drive_exactly() {
        let m = Mecanum::new(0.05, 0.228, 0.158);
        let c = OdometryConfig {
            sensor: "odo".into(),
            timing: TimingConfig {
                rate_hz: 10.0,
                latency_secs: 0.0,
                jitter_secs: 0.0,
                dropouts: vec![],
            },
            angle_noise_rad: 0.0,
            radius_error: [0.0; 4],
        };
        let mut odo = Odometry::new(0, &c, m, 1);
        // 1 m forward = 20 rad on every wheel; the last reading is at t = 1.0.
        let mut last = None;
        for k in 0..=100 {
            let a = 0.2 * f64::from(k);
            if let Some(s) = odo.update(f64::from(k) * 0.01, &[a; 4]) {
                last = Some(s.1);
            }
        }
        let Some(Sample {
            value: Measurement::Pose(p),
            ..
        }) = last
        else {
            panic!("no sample")
        };
        assert!((p.translation.x - 1.0).abs() < 1e-12 && p.translation.y.abs() < 1e-12);
    }
}
