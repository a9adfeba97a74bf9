//! Mecanum wheel kinematics of the youBot base.

use crate::WheelConfig;

/// Kinematics of four mecanum wheels with 45° rollers in the youBot "X" layout.
///
/// Wheel order: front-left, front-right, rear-left, rear-right, at
/// `(±half_wheelbase_m, ±half_track_m)` in the base frame. Wheel `i` at `(x_i, y_i)` with
/// roller sign `σ = [−1, +1, +1, −1]` turns at `ω_i = (vx − ωz·y_i + σ_i·(vy + ωz·x_i)) / r`,
/// i.e. `ω_fl = (vx − vy − l·ωz)/r`, `ω_fr = (vx + vy + l·ωz)/r`, `ω_rl = (vx + vy − l·ωz)/r`,
/// `ω_rr = (vx − vy + l·ωz)/r` with `l = half_wheelbase_m + half_track_m`.
///
/// # Example
/// ```
/// let m = sim::Mecanum::new(0.05, 0.228, 0.158);
/// let w = m.wheel_speeds(0.2, -0.1, 0.3);
/// let [vx, vy, wz] = m.body_twist(w);
/// assert!((vx - 0.2).abs() < 1e-12 && (vy + 0.1).abs() < 1e-12 && (wz - 0.3).abs() < 1e-12);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mecanum {
    /// Wheel radius, m.
    pub radius_m: f64,
    /// Wheel axis distance from the centre along x, m.
    pub half_wheelbase_m: f64,
    /// Wheel distance from the centre along y, m.
    pub half_track_m: f64,
}

/// Roller signs σ of front-left, front-right, rear-left, rear-right.
const ROLLER_SIGN: [f64; 4] = [-1.0, 1.0, 1.0, -1.0];

impl Mecanum {
    /// Kinematics from the wheel geometry.
    pub fn new(radius_m: f64, half_wheelbase_m: f64, half_track_m: f64) -> Self {
        Self {
            radius_m,
            half_wheelbase_m,
            half_track_m,
        }
    }

    /// Kinematics of the configured wheels.
    pub fn from_config(w: &WheelConfig) -> Self {
        Self::new(w.radius_m, w.half_wheelbase_m, w.half_track_m)
    }

    /// Wheel positions `(x, y)` in the base frame, m.
    pub fn wheel_positions(&self) -> [[f64; 2]; 4] {
        let (a, b) = (self.half_wheelbase_m, self.half_track_m);
        [[a, b], [a, -b], [-a, b], [-a, -b]]
    }

    /// Unit direction (in the base x-y plane) along which wheel `i` pushes:
    /// `(1, σ_i)/√2`. Motion across it is free (the rollers turn).
    pub fn drive_directions(&self) -> [[f64; 2]; 4] {
        ROLLER_SIGN.map(|s| {
            [
                std::f64::consts::FRAC_1_SQRT_2,
                s * std::f64::consts::FRAC_1_SQRT_2,
            ]
        })
    }

    /// Inverse kinematics: wheel speeds (rad/s) for a body twist `vx, vy` (m/s, base
    /// frame) and `wz` (rad/s).
    pub fn wheel_speeds(&self, vx: f64, vy: f64, wz: f64) -> [f64; 4] {
        let p = self.wheel_positions();
        std::array::from_fn(|i| {
            (vx - wz * p[i][1] + ROLLER_SIGN[i] * (vy + wz * p[i][0])) / self.radius_m
        })
    }

    /// Forward kinematics (least squares over the four wheels): body twist `[vx, vy, wz]`
    /// from wheel speeds (rad/s). Also maps wheel angle increments to a body displacement.
    pub fn body_twist(&self, w: [f64; 4]) -> [f64; 3] {
        let r = self.radius_m;
        let l = self.half_wheelbase_m + self.half_track_m;
        [
            r / 4.0 * (w[0] + w[1] + w[2] + w[3]),
            r / 4.0 * (-w[0] + w[1] + w[2] - w[3]),
            r / (4.0 * l) * (-w[0] + w[1] - w[2] + w[3]),
        ]
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may panic
mod tests {
    use super::*;

    #[test]
    fn inverse_kinematics_matches_the_youbot_closed_form() {
        let m = Mecanum::new(0.05, 0.228, 0.158);
        let (vx, vy, wz) = (0.3, 0.2, -0.5);
        let l = 0.386;
        let expected = [
            (vx - vy - l * wz) / 0.05,
            (vx + vy + l * wz) / 0.05,
            (vx + vy - l * wz) / 0.05,
            (vx - vy + l * wz) / 0.05,
        ];
        let got = m.wheel_speeds(vx, vy, wz);
        for i in 0..4 {
            assert!((got[i] - expected[i]).abs() < 1e-12, "wheel {i}");
        }
    }

    #[test]
    fn drive_direction_times_contact_velocity_is_surface_speed() {
        // No slip: n_i · v_contact_i = ω_i r / √2 for a rigid body twist.
        let m = Mecanum::new(0.05, 0.228, 0.158);
        let (vx, vy, wz) = (-0.1, 0.4, 0.7);
        let w = m.wheel_speeds(vx, vy, wz);
        for (i, (p, n)) in m
            .wheel_positions()
            .iter()
            .zip(m.drive_directions())
            .enumerate()
        {
            let v = [vx - wz * p[1], vy + wz * p[0]];
            let along = n[0] * v[0] + n[1] * v[1];
            assert!((along - w[i] * 0.05 * std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12);
        }
    }
}
