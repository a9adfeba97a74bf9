//! The two-finger gripper: each finger position-driven with a rate limit, stalling on the
//! object it closes on.

use crate::GripperConfig;

/// The fingers: each pad's distance from the grasp point along ±y of the gripper frame, m.
///
/// A command sets the opening `width`: each finger heads for `width/2` at half the
/// opening rate. A closing finger that touches the baton stops there (like a
/// current-limited finger motor), so a baton off the centre line is gripped where it is,
/// not pushed; a grasping gripper holds still until it is commanded to open.
#[derive(Clone, Debug)]
pub(crate) struct GripperState {
    pub(crate) offsets_m: [f64; 2],
    target_m: f64,
    max_width_m: f64,
    max_rate_mps: f64,
}

impl GripperState {
    pub(crate) fn new(config: &GripperConfig, initial_m: Option<f64>) -> Self {
        let max_width_m = 2.0 * config.stroke_m;
        let w = initial_m.unwrap_or(max_width_m).clamp(0.0, max_width_m);
        Self {
            offsets_m: [0.5 * w; 2],
            target_m: w,
            max_width_m,
            max_rate_mps: config.max_rate_mps,
        }
    }

    /// Distance between the finger pads, m.
    pub(crate) fn width_m(&self) -> f64 {
        self.offsets_m[0] + self.offsets_m[1]
    }

    pub(crate) fn max_width_m(&self) -> f64 {
        self.max_width_m
    }

    pub(crate) fn set_target(&mut self, width_m: f64) {
        self.target_m = width_m.clamp(0.0, self.max_width_m);
    }

    /// Whether the command asks to open wider than the fingers are now.
    pub(crate) fn opening(&self) -> bool {
        self.target_m > self.width_m() + 1e-9
    }

    /// Moves the fingers toward the target. Closing fingers stall where they `touch` the
    /// baton; all stay put while `holding` it, unless commanded to open.
    pub(crate) fn update(&mut self, dt_secs: f64, touching: [bool; 2], holding: bool) {
        let opening = self.opening();
        if holding && !opening {
            return;
        }
        let max_step = 0.5 * self.max_rate_mps * dt_secs;
        let goal = 0.5 * self.target_m;
        for (offset, touch) in self.offsets_m.iter_mut().zip(touching) {
            let step = (goal - *offset).clamp(-max_step, max_step);
            if step < 0.0 && touch {
                continue;
            }
            *offset += step;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may panic
mod tests {
    use super::*;

    fn gripper() -> GripperState {
        GripperState::new(
            &GripperConfig {
                stroke_m: 0.02,
                max_rate_mps: 0.02,
                finger_half_extents_m: [0.01, 0.005, 0.02],
                finger_centre_z_m: 0.0,
                friction: 1.0,
                contact_distance_m: 0.001,
                grip_force_n: Some(10.0),
                grip_friction: Some(0.5),
                pad_stiffness_npm: None,
                palm_half_extents_m: None,
            },
            None,
        )
    }

    #[test]
    fn a_touching_finger_stalls_while_the_other_closes() {
        let mut g = gripper();
        g.set_target(0.0);
        // 2 cm at 1 cm/s per finger.
        for _ in 0..21 {
            g.update(0.1, [true, false], false);
        }
        assert!((g.offsets_m[0] - 0.02).abs() < 1e-12, "stalled");
        assert!(g.offsets_m[1].abs() < 1e-12, "closed");
        // Opening is never blocked.
        g.set_target(0.04);
        g.update(0.1, [true, true], true);
        assert!(g.width_m() > 0.02);
    }
}
