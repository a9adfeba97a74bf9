//! Timing blocks of sensors as they are written in a scenario file.

use serde::Deserialize;

/// When a sensor measures and how its data reaches the receiver.
///
/// A sensor measures at `rate_hz` (at the first physics step at or after each period); a
/// reading taken inside a dropout window `[t0, t1]` (seconds of simulation time) is lost; the
/// others arrive `latency_secs + jitter_secs·u` later, `u` uniform in [0, 1) drawn per
/// reading and receiver, so with jitter they may arrive out of order. Every sample carries
/// the time it was measured.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingConfig {
    /// Measurement rate, Hz (> 0).
    pub rate_hz: f64,
    /// Fixed transport delay, seconds (default 0).
    #[serde(default)]
    pub latency_secs: f64,
    /// Extra random delay, seconds, uniform in [0, jitter_secs) (default 0).
    #[serde(default)]
    pub jitter_secs: f64,
    /// Windows `[t0, t1]` (seconds) in which readings are lost (default none).
    #[serde(default)]
    pub dropouts: Vec<[f64; 2]>,
}
