//! The youBot base drive: motors with acceleration limits and traction forces.

use nalgebra::Vector3;
use rapier3d::prelude::RigidBody;

use super::mecanum::Mecanum;
use crate::convert::{vector_from_na, vector_to_na};
use crate::{BaseConfig, WheelConfig};

/// Commanded twist → wheel motor speeds → traction forces at the wheel contact points.
#[derive(Clone, Debug)]
pub(crate) struct BaseDrive {
    mecanum: Mecanum,
    wheels: WheelConfig,
    max_speed_mps: f64,
    max_yaw_rate_radps: f64,
    /// Commanded body twist `[vx, vy, wz]` (base frame).
    command: [f64; 3],
    /// Actual motor speeds, rad/s.
    pub(crate) motor_radps: [f64; 4],
    /// True wheel angles, rad (integrated motor speeds).
    pub(crate) wheel_angles_rad: [f64; 4],
    /// Largest traction force per wheel, N (friction · weight share).
    max_force_n: f64,
}

impl BaseDrive {
    pub(crate) fn new(base: &BaseConfig, wheels: &WheelConfig, gravity_mps2: f64) -> Self {
        Self {
            mecanum: Mecanum::from_config(wheels),
            wheels: wheels.clone(),
            max_speed_mps: base.max_speed_mps,
            max_yaw_rate_radps: base.max_yaw_rate_radps,
            command: [0.0; 3],
            motor_radps: [0.0; 4],
            wheel_angles_rad: [0.0; 4],
            max_force_n: wheels.friction * base.mass_kg * gravity_mps2 / 4.0,
        }
    }

    /// Sets the commanded twist, clamped to the speed limits.
    pub(crate) fn set_command(&mut self, vx: f64, vy: f64, wz: f64) {
        let speed = vx.hypot(vy);
        let scale = if speed > self.max_speed_mps {
            self.max_speed_mps / speed
        } else {
            1.0
        };
        let wz = wz.clamp(-self.max_yaw_rate_radps, self.max_yaw_rate_radps);
        self.command = [vx * scale, vy * scale, wz];
    }

    /// Ramps the motors toward the speeds the command asks for and integrates the wheel
    /// angles over `dt_secs`.
    pub(crate) fn update_motors(&mut self, dt_secs: f64) {
        let [vx, vy, wz] = self.command;
        let mut target = self.mecanum.wheel_speeds(vx, vy, wz);
        let fastest = target.iter().fold(0.0_f64, |m, w| m.max(w.abs()));
        if fastest > self.wheels.max_speed_radps {
            let s = self.wheels.max_speed_radps / fastest;
            target.iter_mut().for_each(|w| *w *= s);
        }
        let max_step = self.wheels.max_accel_radps2 * dt_secs;
        let motors = self.motor_radps.iter_mut().zip(&mut self.wheel_angles_rad);
        for ((motor, angle), goal) in motors.zip(target) {
            let before = *motor;
            *motor = before + (goal - before).clamp(-max_step, max_step);
            // Trapezoidal integration of the angle over the step.
            *angle += 0.5 * (before + *motor) * dt_secs;
        }
    }

    /// Replaces the user forces on `body` by this step's traction forces.
    pub(crate) fn apply_traction(&self, body: &mut RigidBody) {
        body.reset_forces(true);
        body.reset_torques(true);
        let pose = *body.position();
        let r = self.wheels.radius_m;
        let k = self.wheels.traction_gain_nspm;
        let positions = self.mecanum.wheel_positions();
        let directions = self.mecanum.drive_directions();
        for i in 0..4 {
            let p_in_base = Vector3::new(positions[i][0], positions[i][1], 0.0);
            let n_in_base = Vector3::new(directions[i][0], directions[i][1], 0.0);
            let p_in_world = pose.transform_point(vector_from_na(&p_in_base));
            let n_in_world = vector_to_na(pose.transform_vector(vector_from_na(&n_in_base)));
            let v_contact = vector_to_na(body.velocity_at_point(p_in_world));
            let surface = self.motor_radps[i] * r * std::f64::consts::FRAC_1_SQRT_2;
            let slip = surface - n_in_world.dot(&v_contact);
            let force = (k * slip).clamp(-self.max_force_n, self.max_force_n);
            body.add_force_at_point(vector_from_na(&(n_in_world * force)), p_in_world, true);
        }
    }
}
