//! End-to-end checks of the handover scenario: the shipped file succeeds, the same seed
//! gives the same metrics, and a malformed file is refused with file:line:column.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use std::path::PathBuf;

use scenarios::{HandoverOptions, Recorder, run_handover};

fn shipped() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/handover.toml")
}

fn run(seed: u64) -> scenarios::RunMetrics {
    let options = HandoverOptions {
        scenario: shipped(),
        seed: Some(seed),
        duration_secs: None,
    };
    run_handover(&options, &mut Recorder::disabled()).unwrap()
}

#[test]
fn shipped_handover_succeeds_and_each_view_tracks_its_robot_within_5_cm() {
    let options = HandoverOptions {
        scenario: shipped(),
        seed: None,
        duration_secs: None,
    };
    let m = run_handover(&options, &mut Recorder::disabled()).unwrap();
    assert!(
        m.success && m.handover_success && !m.baton_on_floor_at_end,
        "{m:?}"
    );
    // Each robot's own base estimate (Vicon through Start Position and odometry) against
    // ground truth: the cycle estimator ignores the Vicon latency (50-150 ms at <= 0.25 m/s).
    for (view, base) in [("youbot_a", "youBot A"), ("youbot_b", "youBot B")] {
        let stats = &m.errors[view][base];
        assert!(stats.mean_m < 0.05, "{view} {base}: {stats:?}");
    }
}

#[test]
fn same_seed_gives_identical_metrics() {
    let a = run(7).without_wall_clock();
    let b = run(7).without_wall_clock();
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap()
    );
    let c = run(8).without_wall_clock();
    assert_ne!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&c).unwrap()
    );
}

#[test]
fn malformed_scenario_names_file_line_and_column() {
    let text = std::fs::read_to_string(shipped()).unwrap();
    let bad = text.replacen("kind = \"placement\"", "kind = \"glue\"", 1);
    let line = bad[..bad.find("\"glue\"").unwrap()].matches('\n').count() + 1;
    let path = std::env::temp_dir().join("handover_malformed_test.toml");
    std::fs::write(&path, bad).unwrap();
    let options = HandoverOptions {
        scenario: path.clone(),
        seed: None,
        duration_secs: None,
    };
    let err = run_handover(&options, &mut Recorder::disabled()).unwrap_err();
    let text = format!("{err:#}");
    assert!(
        text.contains(&format!("{}:{line}:", path.display())),
        "{text}"
    );
    assert!(text.contains("glue"), "{text}");
}

/// The handover's recording decodes (`rerun rrd verify`) and holds ground truth, both views'
/// estimates, the laser, the model graph, the error plots and the topology log. Needs the
/// `rerun` CLI (`pip install 'rerun-sdk==0.36.3'`); `SKIP_RERUN_CLI=1` skips the decoding.
#[test]
fn handover_recording_decodes_and_holds_the_expected_entities() {
    let path = std::env::temp_dir().join("handover_recording_test.rrd");
    let mut recorder = Recorder::to_file(&path, "handover-test").unwrap();
    let options = HandoverOptions {
        scenario: shipped(),
        seed: Some(3),
        duration_secs: Some(30.0),
    };
    let m = run_handover(&options, &mut recorder).unwrap();
    recorder.finish().unwrap();
    assert!(m.success, "{m:?}");
    if std::env::var_os("SKIP_RERUN_CLI").is_some() {
        return;
    }
    let rerun = |args: &[&str]| {
        let out = std::process::Command::new("rerun")
            .args(args)
            .output()
            .expect("the rerun CLI is needed: pip install 'rerun-sdk==0.36.3' (or set SKIP_RERUN_CLI=1)");
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    };
    let file = path.to_string_lossy().into_owned();
    let verify = rerun(&["rrd", "verify", &file]);
    assert!(verify.contains("1 file verified"), "{verify}");
    let print = rerun(&["rrd", "print", "-vvv", &file]);
    for entity in [
        "/world/truth/youBot_A",
        "/world/truth/Baton",
        "/world/youbot_a/youBot_A",
        "/world/youbot_b/youBot_A",
        "/world/youbot_a/laser/points",
        "/world/youbot_b/laser/detection",
        "/model/graph",
        "/errors/youbot_a/youBot_A",
        "/log/topology",
    ] {
        assert!(print.contains(entity), "no {entity} in the recording");
    }
    assert!(
        print.contains("grasp: removed placement Origin -> Baton"),
        "topology log missing"
    );
}
