//! The two-finger gripper: a position-driven opening with a rate limit that stalls on the
//! object it closes on.

use crate::GripperConfig;

/// Opening of the gripper (distance between the finger pads), m.
#[derive(Clone, Debug)]
pub(crate) struct GripperState {
    pub(crate) width_m: f64,
    pub(crate) target_m: f64,
    max_width_m: f64,
    max_rate_mps: f64,
}

impl GripperState {
    pub(crate) fn new(config: &GripperConfig, initial_m: Option<f64>) -> Self {
        let max_width_m = 2.0 * config.stroke_m;
        let w = initial_m.unwrap_or(max_width_m).clamp(0.0, max_width_m);
        Self {
            width_m: w,
            target_m: w,
            max_width_m,
            max_rate_mps: config.max_rate_mps,
        }
    }

    pub(crate) fn max_width_m(&self) -> f64 {
        self.max_width_m
    }

    pub(crate) fn set_target(&mut self, width_m: f64) {
        self.target_m = width_m.clamp(0.0, self.max_width_m);
    }

    /// Whether the command asks to open wider than the fingers are now.
    pub(crate) fn opening(&self) -> bool {
        self.target_m > self.width_m + 1e-9
    }

    /// Moves the fingers toward the target; a closing gripper stalls (keeps its width) when
    /// `stalled` (both fingers touch the object, or it is holding it).
    pub(crate) fn update(&mut self, dt_secs: f64, stalled: bool) {
        if stalled && !self.opening() {
            return;
        }
        let max_step = self.max_rate_mps * dt_secs;
        self.width_m += (self.target_m - self.width_m).clamp(-max_step, max_step);
    }
}
