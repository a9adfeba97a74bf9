//! The handover with every role its own process over Zenoh (issue 18): lock-step runs equal
//! the single-process run of the same seed field by field (wall clock aside), and no role
//! outlives its run or its parent.
#![cfg(feature = "zenoh")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use std::path::PathBuf;
use std::time::Duration;

use scenarios::{DistributedRun, HandoverOptions, Recorder, RunMetrics, run_distributed, run_handover};

fn shipped() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/handover.toml")
}

fn options(seed: u64, duration_secs: Option<f64>) -> HandoverOptions {
    HandoverOptions {
        scenario: shipped(),
        seed: Some(seed),
        duration_secs,
        estimator: None,
    }
}

fn lockstep() -> DistributedRun {
    DistributedRun {
        settings: scenarios::NodeSettings {
            lockstep: true,
            ..scenarios::NodeSettings::default()
        },
        program: Some(PathBuf::from(env!("CARGO_BIN_EXE_scenarios"))),
        wall_timeout: Duration::from_secs(600),
    }
}

/// Compares two runs' metrics field by field, wall clock and transport figures aside.
fn assert_same(seed: u64, one: &RunMetrics, split: &RunMetrics) {
    let (a, b) = (one.without_wall_clock(), split.without_wall_clock());
    assert_eq!(a.success, b.success, "seed {seed}: success");
    assert_eq!(a.failure_reason, b.failure_reason, "seed {seed}: failure reason");
    assert_eq!(a.handover_success, b.handover_success, "seed {seed}");
    assert_eq!(a.sim_secs.to_bits(), b.sim_secs.to_bits(), "seed {seed}: sim_secs");
    // Every error statistic to the bit (serialised as JSON, floats in round-trip form).
    assert_eq!(
        serde_json::to_string(&a.errors).unwrap(),
        serde_json::to_string(&b.errors).unwrap(),
        "seed {seed}: errors"
    );
    assert_eq!(
        serde_json::to_string(&a.baton_held_m).unwrap(),
        serde_json::to_string(&b.baton_held_m).unwrap(),
        "seed {seed}: baton held"
    );
    assert_eq!(a, b, "seed {seed}");
}

/// The split changes nothing: a whole lock-step distributed handover equals the
/// single-process run of the same seed, and carries every role's transport figures.
#[test]
fn a_lockstep_distributed_handover_equals_the_single_process_run() {
    let seed = 20_261_213;
    let one = run_handover(&options(seed, None), &mut Recorder::disabled()).unwrap();
    let split = run_distributed(&options(seed, None), &lockstep()).unwrap();
    assert!(one.success, "{one:?}");
    assert_same(seed, &one, &split);
    let transport = split.transport.as_ref().unwrap();
    // sim, application, youbot_a, youbot_b.
    assert_eq!(transport.len(), 4, "{transport:?}");
    for (role, figures) in transport {
        assert_eq!(figures.malformed, 0, "{role}");
        assert!(figures.received > 0, "{role}: {figures:?}");
    }
}

/// Ten more seeds, each through the grasp (the first topology change, at about 10 s).
#[test]
fn ten_seeds_of_lockstep_runs_equal_their_single_process_runs_through_the_grasp() {
    for seed in 1..=10 {
        let duration = Some(14.0);
        let one = run_handover(&options(seed, duration), &mut Recorder::disabled()).unwrap();
        let split = run_distributed(&options(seed, duration), &lockstep()).unwrap();
        assert_same(seed, &one, &split);
    }
}
