//! End-to-end checks of the multilateration scenario (paper §6.2): the shipped constellation
//! converges (the and the paper's goals: < 5 cm at 2 s, < 1 cm at 10 s; asserted
//! within 2.5x of the measured figures, stated beside each assertion), the view
//! runs the UKF because the model file says so, the estimate is consistent over seeds
//! (Bar-Shalom NEES test), a user's own constellation runs without code changes, the same
//! seed gives the same figures, and a malformed file names its culprit.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use std::path::PathBuf;

use scenarios::{
    MultilaterationMetrics, MultilaterationOptions, MultilaterationRecording,
    MultilaterationSummary, median, run_multilateration,
};

fn asset(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../assets")
        .join(name)
}

fn run_file(
    path: PathBuf,
    seed: Option<u64>,
    duration_secs: Option<f64>,
) -> MultilaterationMetrics {
    let options = MultilaterationOptions {
        scenario: path,
        seed,
        duration_secs,
        estimator: None,
    };
    run_multilateration(&options, &mut MultilaterationRecording::disabled()).unwrap()
}

fn run(seed: u64) -> MultilaterationMetrics {
    run_file(asset("multilateration.toml"), Some(seed), None)
}

/// The checkpoint at `t_secs` (the application step at or after it).
fn at(m: &MultilaterationMetrics, t_secs: f64) -> scenarios::Checkpoint {
    *m.checkpoints
        .iter()
        .find(|c| (c.t_secs - t_secs).abs() < 0.03)
        .unwrap_or_else(|| panic!("no checkpoint at {t_secs} s: {:?}", m.checkpoints))
}

/// `text` with `from` replaced by `to`, which must occur exactly once (a missed edit would
/// silently run the shipped file).
fn edit(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "`{from}` must occur once");
    text.replacen(from, to, 1)
}

/// Writes a variant of the shipped scenario to a temporary file.
fn variant(name: &str, edit: impl FnOnce(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(asset("multilateration.toml")).unwrap();
    let path = std::env::temp_dir().join(format!(
        "multilateration_test_{}_{name}.toml",
        std::process::id()
    ));
    std::fs::write(&path, edit(text)).unwrap();
    path
}

#[test]
fn the_model_file_selects_the_ukf_and_one_filter_holds_the_start_placement() {
    let model = worldmodel::load_model_file(&asset("multilateration.toml")).unwrap();
    let world = worldmodel::World::from_model(model);
    let view = world.view("youbot").unwrap();
    assert_eq!(view.estimator_kind(), worldmodel::EstimatorKind::Ukf);
    let blocks = world.filter_blocks("youbot").unwrap();
    assert_eq!(blocks.len(), 1, "{blocks:?}");
    // Odometry gives Start Position -> youBot: the state is the placement's x, y, yaw only,
    // fed by the four distances and the compass.
    assert_eq!(blocks[0].state_variables.len(), 3, "{blocks:?}");
    let mut sensors = blocks[0].sensors.clone();
    sensors.sort();
    assert_eq!(
        sensors,
        ["compass", "range_1", "range_2", "range_3", "range_4"],
        "{blocks:?}"
    );
}

#[test]
fn shipped_constellation_converges_within_5_cm_at_2_s_and_1_cm_at_10_s() {
    let m = run_file(asset("multilateration.toml"), None, None);
    assert!(m.success, "{m:?}");
    let two = at(&m, 2.0);
    let ten = at(&m, 10.0);
    // The goals are 5 cm at 2 s and 1 cm at 10 s; measured on this seed (20261213):
    // 8.4 mm and 1.4 mm. Held within 2.5x of the measured figures.
    assert!(two.start_position_error_m < 0.021, "{two:?}");
    assert!(ten.start_position_error_m < 0.0035, "{ten:?}");
    // The robot's estimate inherits the start's error (odometry is exact to ~0.1 mm):
    // measured 1.7 mm.
    assert!(ten.robot_position_error_m < 0.0045, "{ten:?}");
    // The compass (0.02 rad at 50 Hz) fixes the start's yaw: measured 0.31 mrad.
    assert!(ten.start_yaw_error_rad < 0.001, "{ten:?}");
    // Exact wheel radii: the odometry frame leaves the true start only by the slip while the
    // base accelerates, about m·v/(4k) = 20 kg · 0.566 m/s / (4 · 1000 N s/m) = 2.8 mm by
    // hand; "well under the 1 cm goal".
    assert!(
        m.odometry_drift_m > 0.001 && m.odometry_drift_m < 0.005,
        "{}",
        m.odometry_drift_m
    );
    // It started far off (the prior is the origin, 7.3 m from (-2, 7)) and is within
    // 2.5x of the measured 10.7 mm at 0.5 s, still converging towards the 10 s figure.
    let half = at(&m, 0.5);
    assert!(half.start_position_error_m < 0.027, "{half:?}");
    assert!(
        half.start_position_error_m > ten.start_position_error_m,
        "{half:?} {ten:?}"
    );
}

#[test]
fn median_over_seeds_converges_within_5_cm_at_2_s_and_1_cm_at_10_s() {
    let runs: Vec<_> = (1..=7).map(run).collect();
    let two = median(runs.iter().map(|m| at(m, 2.0).start_position_error_m));
    let ten = median(runs.iter().map(|m| at(m, 10.0).start_position_error_m));
    // Goals 5 cm and 1 cm; measured medians of seeds 1-7: 4.7 mm and 1.7 mm (within 2.5x).
    assert!(two < 0.012, "median at 2 s: {two}");
    assert!(ten < 0.0043, "median at 10 s: {ten}");
    assert!(runs.iter().all(|m| m.success), "a seed missed the goal");
}

/// The Bar-Shalom NEES test over 50 seeds (paper's constellation, 10 s; about 40 s in a
/// debug build): the average NEES of
/// the start placement (x, y, yaw) lies in [2.36, 3.72] for at least 90 % of the steps after
/// the first second.
#[test]
fn start_placement_is_consistent_over_50_seeds() {
    let seeds: Vec<u64> = (1..=50).collect();
    let runs = scenarios::run_seeds(&seeds, "nees", run);
    let multi = MultilaterationSummary::from_runs(&runs, 0.0).unwrap();
    let nees = &multi.nees;
    assert!(
        (nees.lower - 2.36).abs() < 0.01 && (nees.upper - 3.72).abs() < 0.01,
        "{nees:?}"
    );
    // 10 s at 50 Hz, the first second left out.
    assert!(nees.steps >= 440, "{nees:?}");
    assert!(nees.fraction_in_bounds >= 0.9, "{nees:?}");
}

#[test]
fn a_users_constellation_runs_without_code_changes() {
    // Three senders elsewhere, a start turned by 120°, a curved motion.
    let path = variant("user", |text| {
        let text = edit(
            &text,
            "{ sensor = \"range_4\", frame = \"Sender 4\", xyz = [10.0, 10.0, 0.0] },\n",
            "",
        );
        let text = edit(
            &text,
            "xyz = [-3.0, -3.0, 0.0] }",
            "xyz = [5.0, -6.0, 0.0] }",
        );
        let text = edit(
            &text,
            "start_in_origin = { xyz = [-2.0, 7.0, 0.0] }",
            "start_in_origin = { xyz = [1.0, 2.0, 0.0], rpy = [0.0, 0.0, 2.0944] }",
        );
        let text = edit(
            &text,
            "transform = { translation = [-3.0, -3.0, 0.0] }",
            "transform = { translation = [5.0, -6.0, 0.0] }",
        );
        let sender_4 = "[[model.relations]]\nkind = \"static\"\nfrom = \"Origin\"\nto = \"Sender 4\"\ntransform = { translation = [10.0, 10.0, 0.0] }\n\n";
        let range_4 = "[[model.observations]]\nsensor = \"range_4\"\nkind = \"distance\"\nfrom = \"Sender 4\"\nto = \"youBot\"\nnoise = [0.05]\nsystems = [\"youbot\"]\n\n";
        let text = edit(&text, sender_4, "");
        let text = edit(&text, range_4, "");
        let text = edit(&text, "\"Sender 3\", \"Sender 4\",", "\"Sender 3\",");
        edit(
            &text,
            "twist = [0.4, -0.4, 0.0]\n",
            "twist = [0.3, 0.2, 0.0]\n\n[[application.motion]]\nfrom_secs = 3.0\ntwist = [0.3, 0.0, 0.4]\n",
        )
    });
    let m = run_file(path, Some(5), None);
    assert!(m.success, "{m:?}");
    assert!(at(&m, 10.0).start_position_error_m < 0.02, "{m:?}");
    assert!(at(&m, 10.0).start_yaw_error_rad < 0.02, "{m:?}");
}

#[test]
fn wheel_radius_errors_make_the_odometry_frame_drift_and_the_estimate_follows_it() {
    let m = run_file(asset("multilateration_slip.toml"), Some(3), None);
    // The handover's radius errors over ~5.7 m: the odometry frame leaves the true start.
    assert!(m.odometry_drift_m > 0.01, "{m:?}");
    // The estimate follows the odometry frame (what an estimator can recover), not the
    // original start pose.
    assert!(m.start_position_error_m < m.odometry_drift_m / 2.0, "{m:?}");
}

#[test]
fn same_seed_gives_identical_metrics() {
    let a = run_file(asset("multilateration.toml"), Some(4), Some(3.0)).without_wall_clock();
    let b = run_file(asset("multilateration.toml"), Some(4), Some(3.0)).without_wall_clock();
    let bits = |m: &MultilaterationMetrics| {
        m.checkpoints
            .iter()
            .flat_map(|c| {
                [
                    c.start_position_error_m.to_bits(),
                    c.robot_position_error_m.to_bits(),
                ]
            })
            .chain(m.nees.iter().map(|v| v.to_bits()))
            .collect::<Vec<_>>()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a, b);
    let c = run_file(asset("multilateration.toml"), Some(5), Some(3.0)).without_wall_clock();
    assert_ne!(bits(&a), bits(&c));
}

#[test]
fn malformed_application_names_file_line_and_column() {
    let path = variant("bad", |text| {
        edit(&text, "\nrate_hz = 50.0 ", "\nrate_hz = \"fast\" ")
    });
    let options = MultilaterationOptions {
        scenario: path.clone(),
        seed: None,
        duration_secs: Some(1.0),
        estimator: None,
    };
    let err = run_multilateration(&options, &mut MultilaterationRecording::disabled())
        .unwrap_err()
        .to_string();
    let text = std::fs::read_to_string(&path).unwrap();
    let line = text
        .lines()
        .position(|l| l.starts_with("rate_hz = \"fast\""))
        .unwrap()
        + 1;
    assert!(
        err.starts_with(&format!("{}:{line}:", path.display())),
        "{err}"
    );
}

#[test]
fn fewer_than_three_senders_are_refused_naming_the_view() {
    // Two distances and a compass cannot fix a planar start: the application says so
    // instead of reporting a meaningless error.
    let path = variant("two_senders", |text| {
        let text = edit(
            &text,
            "sensor = \"range_3\"\nkind = \"distance\"",
            "sensor = \"range_3\"\nkind = \"height\"",
        );
        edit(
            &text,
            "sensor = \"range_4\"\nkind = \"distance\"",
            "sensor = \"range_4\"\nkind = \"height\"",
        )
    });
    let options = MultilaterationOptions {
        scenario: path,
        seed: None,
        duration_secs: Some(1.0),
        estimator: None,
    };
    let result = run_multilateration(&options, &mut MultilaterationRecording::disabled());
    let err = result.unwrap_err().to_string();
    assert!(err.contains("at least 3"), "{err}");
}

/// The recording holds the entities of `record.rs`, decoded with the rerun crate itself
/// (`scenarios::read_rrd`), so the test needs nothing beyond the Rust toolchain.
#[cfg(feature = "rerun")]
#[test]
fn multilateration_recording_holds_truth_estimates_ranges_and_ellipses() {
    let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("multilateration_recording_test.rrd");
    let args = scenarios::RecordingArgs {
        save: Some(path.clone()),
        spawn: false,
    };
    let mut recording =
        MultilaterationRecording::from_args(&args, "multilateration", 3, 0, 1).unwrap();
    let options = MultilaterationOptions {
        scenario: asset("multilateration.toml"),
        seed: Some(3),
        duration_secs: Some(2.0),
        estimator: None,
    };
    let m = run_multilateration(&options, &mut recording).unwrap();
    recording.finish().unwrap();
    assert!(m.success, "{m:?}");
    let contents = scenarios::read_rrd(&path).unwrap();
    let entities = &contents.recording.entities;
    for entity in [
        "/world/senders",
        "/world/truth/youBot",
        "/world/estimate/youBot",
        "/world/truth/Start_Position",
        "/world/estimate/Start_Position",
        "/world/estimate/Start_Position_ellipse",
        "/world/ranges/circles",
        "/world/ranges/rays",
        "/errors/start_position_m",
        "/nees/start",
    ] {
        assert!(
            entities.contains_key(entity),
            "no {entity} in the recording: {:?}",
            entities.keys().collect::<Vec<_>>()
        );
    }
}
