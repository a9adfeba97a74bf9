//! What a step delivers: samples and laser scans that arrive at their receivers.

use std::sync::Arc;

use worldmodel::{LaserScan, Sample};

/// One sample arriving at one receiving system.
#[derive(Clone, Debug, PartialEq)]
pub struct Delivery {
    /// System id of the receiver, e.g. `youbot_a` (shared by every delivery to it).
    pub receiver: Arc<str>,
    /// The sample, stamped with its measurement time.
    pub sample: Sample,
}

/// Everything that arrives at receivers during one step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepOutput {
    /// Samples, in arrival order.
    pub samples: Vec<Delivery>,
    /// Laser scans, in arrival order.
    pub scans: Vec<LaserScan>,
}
