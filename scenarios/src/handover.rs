//! The baton handover of paper §6.1 (owned by the handover application work; stub for now).

use std::path::Path;

/// Runs one handover from the scenario file at `scenario` and returns its metrics as JSON.
///
/// Stub signature: the real one takes the recorder and returns `RunMetrics`.
pub fn run_handover(_scenario: &Path, _seed: Option<u64>, _duration_secs: Option<f64>) -> anyhow::Result<()> {
    anyhow::bail!("handover not implemented yet")
}
