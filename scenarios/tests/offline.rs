//! Offline processing (issue 11): record then replay is bit-identical to the live run for
//! each estimator; a log from an independent generator replays to the live run's accuracy;
//! calibration recovers perturbed parameters, reports consistent standard deviations and
//! names what a log cannot observe; the calibrated model loads and runs.
//!
//! The generators here are this file's own: their own trajectories (turning or straight),
//! their own Gaussian noise (rand_distr), written as CSV text the way any program would.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

mod support;

use std::fmt::Write as _;
use std::path::PathBuf;

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use scenarios::{
    HandoverOptions, LogRecord, MultilaterationOptions, MultilaterationRecording, Recorder,
    ReplaySettings, SensorLog, calibrate_log, replay, run_handover_logged,
    run_multilateration_logged, write_calibrated_model,
};
use worldmodel::{Model, Pose};

use support::asset;

fn temp(name: &str) -> PathBuf {
    support::temp("offline", name)
}

fn model_of(text: &str) -> Model {
    worldmodel::parse_model(text, "test.toml").unwrap()
}

// ---------------------------------------------------------------------------------------
// Record, then replay: bit for bit.

#[test]
fn record_then_replay_is_bit_identical_for_the_ukf() {
    let log_path = temp("multilateration_live.csv");
    let options = MultilaterationOptions::shipped(Some(7), Some(2.5));
    let live = run_multilateration_logged(
        &options,
        &mut MultilaterationRecording::disabled(),
        Some(&log_path),
    )
    .unwrap();
    let model = worldmodel::load_model_file(&asset("multilateration.toml")).unwrap();
    let log = SensorLog::read(&log_path, &model).unwrap();
    assert!(log.samples() > 500, "{} samples", log.samples());
    let replayed = replay(model, &log, &ReplaySettings::default(), None).unwrap();
    assert_eq!(replayed.estimators["youbot"], "ukf");
    // Checkpoints 0.5, 1 and 2 s lie within 2.5 s.
    assert_eq!(live.checkpoints.len(), 3);
    assert_eq!(replayed.checkpoints.len(), 3);
    for (l, r) in live.checkpoints.iter().zip(&replayed.checkpoints) {
        assert_eq!(l.t_secs.to_bits(), r.t_secs.to_bits());
        let errors = &r.errors["youbot"];
        assert_eq!(
            l.start_position_error_m.to_bits(),
            errors["Start Position"].to_bits(),
            "start at {} s: live {} replay {}",
            l.t_secs,
            l.start_position_error_m,
            errors["Start Position"]
        );
        assert_eq!(
            l.robot_position_error_m.to_bits(),
            errors["youBot"].to_bits()
        );
    }
    // And the live run converged (the figure compared is a real one).
    assert!(live.goal_start_position_error_m < 0.05);
}

/// Runs the handover of `scenario` for `duration_secs` with a log, replays it, and checks
/// every view's error statistics are the live run's bit for bit.
fn handover_record_then_replay(scenario: PathBuf, estimator: &str, duration_secs: f64) {
    let log_path = temp(&format!("handover_{estimator}.csv"));
    let options = HandoverOptions {
        scenario: scenario.clone(),
        seed: Some(3),
        duration_secs: Some(duration_secs),
        estimator: None,
    };
    let live = run_handover_logged(&options, &mut Recorder::disabled(), Some(&log_path)).unwrap();
    let model = worldmodel::load_model_file(&scenario).unwrap();
    let log = SensorLog::read(&log_path, &model).unwrap();
    // The run reached the grasp: the log carries its topology change, and the replay
    // follows it.
    assert!(
        log.entries
            .iter()
            .any(|e| matches!(&e.record, LogRecord::Remove { from, to } if from == "Origin" && to == "Baton")),
        "no grasp within {duration_secs} s"
    );
    let replayed = replay(model, &log, &ReplaySettings::default(), None).unwrap();
    assert!(replayed.estimators.values().all(|e| e == estimator));
    assert!(!live.errors.is_empty());
    assert_eq!(
        live.errors.keys().collect::<Vec<_>>(),
        replayed.errors.keys().collect::<Vec<_>>()
    );
    let compared = support::assert_same_errors(&live.errors, &replayed.errors);
    assert!(compared > 100, "{compared} errors compared");
}

#[test]
fn record_then_replay_is_bit_identical_for_the_cycle_estimator() {
    // The shipped file runs the time-aware estimator: the same file on the cycle estimator.
    let text = std::fs::read_to_string(asset("handover.toml")).unwrap();
    let cycle = text.replace("estimator = \"time_aware\"", "estimator = \"cycle\"");
    assert_ne!(text, cycle, "the shipped file names its estimator");
    let path = temp("handover_cycle.toml");
    std::fs::write(&path, cycle).unwrap();
    handover_record_then_replay(path, "cycle", 12.0);
}

#[test]
fn record_then_replay_is_bit_identical_for_the_time_aware_estimator() {
    // The shipped file runs the time-aware estimator.
    handover_record_then_replay(asset("handover.toml"), "time_aware", 13.0);
}

// ---------------------------------------------------------------------------------------
// This file's multilateration generator.

const SENDERS: [[f64; 3]; 4] = [
    [-3.0, -3.0, 0.0],
    [-3.0, 10.0, 0.0],
    [10.0, -3.0, 0.0],
    [10.0, 10.0, 0.0],
];

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn push_pose(line: &mut String, p: &Pose) {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    for v in [t.x, t.y, t.z, q[0], q[1], q[2], q[3]] {
        write!(line, ",{v}").unwrap();
    }
}

/// A planar pose.
fn planar(x: f64, y: f64, yaw: f64) -> Pose {
    Pose::from_parts(
        Translation3::new(x, y, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
    )
}

/// A multilateration log at 50 Hz: the youBot starts at `start` (x, y, yaw in Origin) and
/// drives a weaving, turning path by its own body twist; odometry (0.5 mm / 0.5 mrad),
/// ranges to `senders` (5 cm), compass (0.02 rad), one batch per tick; with `truth`, the
/// true base and start poses at every tick.
fn multilateration_log(
    seed: u64,
    duration_secs: f64,
    start: [f64; 3],
    senders: &[[f64; 3]; 4],
    truth: bool,
) -> String {
    let mut rng = StdRng::seed_from_u64(seed);
    let odometry = Normal::new(0.0, 0.0005).unwrap();
    let range = Normal::new(0.0, 0.05).unwrap();
    let compass = Normal::new(0.0, 0.02).unwrap();
    let start_pose = planar(start[0], start[1], start[2]);
    let (mut x, mut y, mut yaw) = (0.0f64, 0.0f64, 0.0f64);
    let dt = 0.001;
    let mut text = String::from("# generated in scenarios/tests/offline.rs\n");
    let ticks = (duration_secs / 0.02).round() as usize;
    let mut t = 0.0;
    for k in 1..=ticks {
        // Integrate the body twist up to this tick.
        while t < k as f64 * 0.02 - 1e-12 {
            let vx = 0.45;
            let vy = 0.15 * (0.5 * t).sin();
            let wz = 0.3 * (0.25 * t).sin();
            x += (vx * yaw.cos() - vy * yaw.sin()) * dt;
            y += (vx * yaw.sin() + vy * yaw.cos()) * dt;
            yaw += wz * dt;
            t += dt;
        }
        let stamp = k as f64 * 0.02;
        let odom = planar(x, y, yaw);
        let origin_from_base = start_pose * odom;
        let measured = planar(
            x + odometry.sample(&mut rng),
            y + odometry.sample(&mut rng),
            yaw + odometry.sample(&mut rng),
        );
        let mut line = format!("{stamp},batch,youbot,odometry,{stamp}");
        push_pose(&mut line, &measured);
        writeln!(text, "{line}").unwrap();
        let p = origin_from_base.translation.vector;
        for (i, s) in senders.iter().enumerate() {
            let d = (p - Vector3::new(s[0], s[1], s[2])).norm() + range.sample(&mut rng);
            writeln!(text, "{stamp},batch,youbot,range_{},{stamp},{d}", i + 1).unwrap();
        }
        let heading = wrap(start[2] + yaw + compass.sample(&mut rng));
        writeln!(text, "{stamp},batch,youbot,compass,{stamp},{heading}").unwrap();
        if truth {
            let mut line = format!("{stamp},truth,Origin,youBot");
            push_pose(&mut line, &origin_from_base);
            writeln!(text, "{line}").unwrap();
            let mut line = format!("{stamp},truth,Origin,Start Position");
            push_pose(&mut line, &start_pose);
            writeln!(text, "{line}").unwrap();
        }
    }
    text
}

fn multilateration_text() -> String {
    std::fs::read_to_string(asset("multilateration.toml")).unwrap()
}

#[test]
fn an_independently_generated_log_replays_to_the_live_accuracy() {
    let model = model_of(&multilateration_text());
    let text = multilateration_log(11, 3.0, [-2.5, 6.0, 0.4], &SENDERS, true);
    let log = SensorLog::parse(&text, "generated.csv", &model).unwrap();
    let out_path = temp("estimates.csv");
    let mut out = std::io::BufWriter::new(std::fs::File::create(&out_path).unwrap());
    let m = replay(model, &log, &ReplaySettings::default(), Some(&mut out)).unwrap();
    drop(out);
    let at_2 = m
        .checkpoints
        .iter()
        .find(|c| (c.t_secs - 2.0).abs() < 0.011)
        .expect("a checkpoint at 2 s");
    let error = at_2.errors["youbot"]["Start Position"];
    assert!(error < 0.05, "start-position error {error} m at 2 s");
    // The estimates file has the start position with its covariance (UKF): 10 + 36 fields.
    let estimates = std::fs::read_to_string(&out_path).unwrap();
    let row = estimates
        .lines()
        .find(|l| l.starts_with("2,youbot,Start Position,"))
        .expect("an estimate of the start position at 2 s");
    assert_eq!(row.split(',').count(), 10 + 36);
}

// ---------------------------------------------------------------------------------------
// Calibration: a sender's position.

/// The shipped multilateration model with Sender 1 moved by (dx, dy).
fn perturbed_sender_model(dx: f64, dy: f64) -> String {
    let text = multilateration_text();
    let original = "transform = { translation = [-3.0, -3.0, 0.0] }";
    assert_eq!(text.matches(original).count(), 1);
    text.replace(
        original,
        &format!(
            "transform = {{ translation = [{}, {}, 0.0] }}",
            -3.0 + dx,
            -3.0 + dy
        ),
    )
}

fn estimate<'a>(
    report: &'a scenarios::CalibrationReport,
    name: &str,
) -> &'a worldmodel::ParameterEstimate {
    report
        .calibration
        .parameters
        .iter()
        .find(|p| p.name == name)
        .unwrap_or_else(|| panic!("no {name} in {:?}", report.calibration.parameters))
}

#[test]
fn a_sender_moved_by_20_cm_is_recovered_within_1_cm() {
    let text = perturbed_sender_model(0.12, -0.16);
    let model = model_of(&text);
    let log_text = multilateration_log(5, 30.0, [-2.0, 7.0, -0.8], &SENDERS, false);
    let log = SensorLog::parse(&log_text, "sender.csv", &model).unwrap();
    let report = calibrate_log(&model, &log, &["Sender 1:x,y".to_string()], true).unwrap();
    let c = &report.calibration;
    assert!(!c.uses_truth);
    assert!(c.warnings.is_empty(), "{:?}", c.warnings);
    let (x, y) = (
        estimate(&report, "Origin->Sender 1:x"),
        estimate(&report, "Origin->Sender 1:y"),
    );
    let error = ((x.estimate + 3.0).powi(2) + (y.estimate + 3.0).powi(2)).sqrt();
    assert!(error < 0.01, "sender error {error} m: {x:?} {y:?}");
    // The start position was estimated jointly, and the residuals shrank to the noise.
    let start_x = &c.jointly_estimated[0];
    assert_eq!(start_x.name, "Origin->Start Position:x");
    assert!((start_x.estimate + 2.0).abs() < 0.01, "{start_x:?}");
    let range_1 = c.sensors.iter().find(|s| s.sensor == "range_1").unwrap();
    assert!(range_1.rms_before > 0.1, "{range_1:?}");
    assert!((range_1.rms_after - 0.05).abs() < 0.005, "{range_1:?}");

    // --write-model: the file loads, holds the estimate, and the scenario runs with it.
    let written = write_calibrated_model(&text, "perturbed.toml", &model, c).unwrap();
    let path = temp("calibrated_multilateration.toml");
    std::fs::write(&path, &written).unwrap();
    let calibrated = worldmodel::load_model_file(&path).unwrap();
    let sender = calibrated
        .relation(
            calibrated
                .relation_between_names("Origin", "Sender 1")
                .unwrap(),
        )
        .unwrap()
        .fixed_position()
        .copied()
        .unwrap();
    assert!((sender.translation.vector.x - x.estimate).abs() < 1e-12);
    assert!(written.contains("[application]") && written.contains("[sim]"));
    let metrics = scenarios::run_multilateration(
        &MultilaterationOptions {
            scenario: path,
            seed: Some(1),
            duration_secs: Some(2.5),
            estimator: None,
        },
        &mut MultilaterationRecording::disabled(),
    )
    .unwrap();
    assert!(metrics.success, "{}", metrics.goal_start_position_error_m);
}

#[test]
fn a_senders_height_with_planar_motion_is_reported_unobservable() {
    let model = model_of(&perturbed_sender_model(0.12, -0.16));
    let log_text = multilateration_log(6, 30.0, [-2.0, 7.0, -0.8], &SENDERS, true);
    let log = SensorLog::parse(&log_text, "sender.csv", &model).unwrap();
    let report = calibrate_log(&model, &log, &["Sender 1".to_string()], true).unwrap();
    let c = &report.calibration;
    assert!(c.uses_truth);
    let z = estimate(&report, "Origin->Sender 1:z");
    assert!(!z.observable && z.std.is_none());
    assert_eq!(z.estimate, 0.0, "kept at its model value");
    assert!(
        c.warnings
            .iter()
            .any(|w| w.contains("Origin->Sender 1:z") && w.contains("not observable")),
        "{:?}",
        c.warnings
    );
    // x and y are still recovered, from the ground truth's trajectory.
    let (x, y) = (
        estimate(&report, "Origin->Sender 1:x"),
        estimate(&report, "Origin->Sender 1:y"),
    );
    assert!(x.observable && y.observable);
    assert!(((x.estimate + 3.0).powi(2) + (y.estimate + 3.0).powi(2)).sqrt() < 0.01);
}

#[test]
fn the_reported_standard_deviations_fit_the_errors_over_20_seeds() {
    let model = model_of(&perturbed_sender_model(0.12, -0.16));
    let mut within = 0;
    let mut total = 0;
    let mut normalised = Vec::new();
    for seed in 0..20 {
        let log_text = multilateration_log(100 + seed, 30.0, [-2.0, 7.0, -0.8], &SENDERS, false);
        let log = SensorLog::parse(&log_text, "seed.csv", &model).unwrap();
        let report = calibrate_log(&model, &log, &["Sender 1:x,y".to_string()], true).unwrap();
        for (name, truth) in [("Origin->Sender 1:x", -3.0), ("Origin->Sender 1:y", -3.0)] {
            let p = estimate(&report, name);
            let sigma = p.std.unwrap();
            let e = (p.estimate - truth) / sigma;
            normalised.push(e);
            total += 1;
            if e.abs() <= 3.0 {
                within += 1;
            }
        }
    }
    let fraction = within as f64 / total as f64;
    assert!(
        fraction >= 0.95,
        "{within} of {total} within 3 sigma: {normalised:?}"
    );
    // And the deviations are not inflated either: the normalised errors' RMS is about 1
    // (a chi-square over 40 values: 0.6 ... 1.4 holds with > 99 %).
    let rms = (normalised.iter().map(|e| e * e).sum::<f64>() / total as f64).sqrt();
    assert!(
        (0.6..1.4).contains(&rms),
        "normalised RMS {rms}: {normalised:?}"
    );
}

// ---------------------------------------------------------------------------------------
// Calibration: the Vicon marker on youBot A (the handover model).

/// The shipped handover model with Marker A moved by (dx, dy, dz) on youBot A.
fn perturbed_marker_model(d: [f64; 3]) -> String {
    let text = std::fs::read_to_string(asset("handover.toml")).unwrap();
    let original = "to = \"Marker A\"\ntransform = { translation = [-0.2, 0.0, 0.16] }";
    assert_eq!(text.matches(original).count(), 1);
    text.replace(
        original,
        &format!(
            "to = \"Marker A\"\ntransform = {{ translation = [{}, {}, {}] }}",
            -0.2 + d[0],
            d[1],
            0.16 + d[2]
        ),
    )
}

const MARKER_IN_BASE: [f64; 3] = [-0.2, 0.0, 0.16];

/// youBot A's odometry (50 Hz) and Vicon marker poses (100 Hz, 0.3 mm / 1 mrad) over
/// `duration_secs`, driving at 0.3 m/s and turning at `turn_radps`; with `truth`, the true
/// base pose at 50 Hz.
fn marker_log(seed: u64, duration_secs: f64, turn_radps: f64, truth: bool) -> String {
    let mut rng = StdRng::seed_from_u64(seed);
    let position = Normal::new(0.0, 0.0003).unwrap();
    let angle = Normal::new(0.0, 0.001).unwrap();
    let odometry = Normal::new(0.0, 0.0002).unwrap();
    let start = planar(0.3, -0.4, 0.5);
    let origin_from_tracking = Pose::translation(-1.0, -1.0, 0.0);
    let base_from_marker =
        Pose::translation(MARKER_IN_BASE[0], MARKER_IN_BASE[1], MARKER_IN_BASE[2]);
    let mut text = String::new();
    let steps = (duration_secs / 0.01).round() as usize;
    for k in 1..=steps {
        let t = k as f64 * 0.01;
        // Closed form: a circle arc (or a line) at 0.3 m/s, plus a slow weave in yaw.
        let yaw = turn_radps * t;
        let (x, y) = if turn_radps == 0.0 {
            (0.3 * t, 0.0)
        } else {
            let r = 0.3 / turn_radps;
            (r * yaw.sin(), r * (1.0 - yaw.cos()))
        };
        let odom = planar(x, y, yaw);
        let origin_from_base = start * odom;
        if k % 2 == 0 {
            let measured = planar(
                x + odometry.sample(&mut rng),
                y + odometry.sample(&mut rng),
                yaw + odometry.sample(&mut rng),
            );
            let mut line = format!("{t},sample,youbot_a,odometry_a,{t}");
            push_pose(&mut line, &measured);
            writeln!(text, "{line}").unwrap();
            if truth {
                let mut line = format!("{t},truth,Origin,youBot A");
                push_pose(&mut line, &origin_from_base);
                writeln!(text, "{line}").unwrap();
            }
        }
        let tracking_from_marker =
            origin_from_tracking.inverse() * origin_from_base * base_from_marker;
        let noise = Pose::from_parts(
            Translation3::new(
                position.sample(&mut rng),
                position.sample(&mut rng),
                position.sample(&mut rng),
            ),
            UnitQuaternion::from_scaled_axis(Vector3::new(
                angle.sample(&mut rng),
                angle.sample(&mut rng),
                angle.sample(&mut rng),
            )),
        );
        let measured = Pose::from_parts(
            Translation3::from(tracking_from_marker.translation.vector + noise.translation.vector),
            tracking_from_marker.rotation * noise.rotation,
        );
        let mut line = format!("{t},sample,youbot_a,vicon_a,{t}");
        push_pose(&mut line, &measured);
        writeln!(text, "{line}").unwrap();
    }
    text
}

fn marker_error(report: &scenarios::CalibrationReport) -> f64 {
    let names = ["x", "y", "z"].map(|d| format!("youBot A->Marker A:{d}"));
    names
        .iter()
        .zip(MARKER_IN_BASE)
        .map(|(n, truth)| (estimate(report, n).estimate - truth).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn a_marker_moved_by_5_cm_is_recovered_within_2_mm_when_the_robot_turns() {
    let model = model_of(&perturbed_marker_model([0.03, 0.04, 0.0]));
    let log = SensorLog::parse(&marker_log(1, 30.0, 0.4, false), "marker.csv", &model).unwrap();
    // Named in the direction the issue writes it; the DOFs are the declared relation's.
    let report =
        calibrate_log(&model, &log, &["Marker A->youBot A:xyz".to_string()], true).unwrap();
    let c = &report.calibration;
    assert!(c.warnings.is_empty(), "{:?}", c.warnings);
    assert!(!c.uses_truth);
    let error = marker_error(&report);
    assert!(error < 0.002, "marker error {error} m: {:?}", c.parameters);
    assert!(
        c.jointly_estimated
            .iter()
            .any(|p| p.name == "Origin->Start Position A:yaw"),
        "{:?}",
        c.jointly_estimated
    );
    assert!(
        c.paths.iter().any(|p| p.contains("(sensor odometry_a)")),
        "{:?}",
        c.paths
    );
}

#[test]
fn a_marker_offset_cannot_be_told_from_the_start_when_the_robot_only_translates() {
    let model = model_of(&perturbed_marker_model([0.03, 0.04, 0.0]));
    let params = ["Marker A->youBot A:xyz".to_string()];
    // Without ground truth: the tool says so, and keeps x and y at the model's values.
    let log = SensorLog::parse(&marker_log(2, 30.0, 0.0, false), "straight.csv", &model).unwrap();
    let report = calibrate_log(&model, &log, &params, true).unwrap();
    let c = &report.calibration;
    let warning = c
        .warnings
        .iter()
        .find(|w| w.contains("youBot A->Marker A:x") && w.contains("Origin->Start Position A"))
        .unwrap_or_else(|| panic!("no warning: {:?}", c.warnings));
    assert!(warning.contains("without ground truth"), "{warning}");
    let x = estimate(&report, "youBot A->Marker A:x");
    assert!(!x.observable && x.std.is_none());
    assert_eq!(x.estimate, -0.2 + 0.03);
    // z is not confounded (the planar start has no height): still recovered.
    let z = estimate(&report, "youBot A->Marker A:z");
    assert!(z.observable && (z.estimate - 0.16).abs() < 0.002, "{z:?}");

    // With ground truth in the log the same motion suffices.
    let log = SensorLog::parse(
        &marker_log(2, 30.0, 0.0, true),
        "straight_truth.csv",
        &model,
    )
    .unwrap();
    let report = calibrate_log(&model, &log, &params, true).unwrap();
    let c = &report.calibration;
    assert!(c.uses_truth);
    assert!(c.warnings.is_empty(), "{:?}", c.warnings);
    let error = marker_error(&report);
    assert!(error < 0.002, "marker error {error} m: {:?}", c.parameters);
    assert!(
        c.paths.iter().any(|p| p.contains("youBot A (truth)")),
        "{:?}",
        c.paths
    );
}

// ---------------------------------------------------------------------------------------
// Bad input.

#[test]
fn a_malformed_log_names_file_line_and_column_and_an_empty_one_is_refused() {
    let model = model_of(&multilateration_text());
    let mut text = multilateration_log(1, 0.1, [-2.0, 7.0, -0.8], &SENDERS, false);
    text.push_str("0.2,batch,youbot,range_9,0.2,4.0\n0.05,batch,youbot,range_1,0.05,4.0\n");
    let errors = SensorLog::parse(&text, "bad.csv", &model).unwrap_err();
    let lines = text.lines().count();
    let messages: Vec<String> = errors.0.iter().map(ToString::to_string).collect();
    assert_eq!(
        messages,
        vec![
            format!(
                "bad.csv:{}:18: unknown sensor `range_9`: no observation of the model",
                lines - 1
            ),
            format!("bad.csv:{lines}:1: time goes backwards: 0.05 s after 0.1 s"),
        ]
    );
    let empty = SensorLog::parse("", "empty.csv", &model).unwrap_err();
    assert_eq!(empty.to_string(), "empty.csv: the log has no rows");
}

// ---------------------------------------------------------------------------------------
// Replay with `--save`: the estimates, the truth and the errors in a recording.

#[cfg(feature = "rerun")]
#[test]
fn a_replay_saves_each_views_estimates_the_truth_and_the_errors() {
    let model = model_of(&multilateration_text());
    let text = multilateration_log(11, 3.0, [-2.5, 6.0, 0.4], &SENDERS, true);
    let log = SensorLog::parse(&text, "generated.csv", &model).unwrap();
    let truth_rows = log
        .entries
        .iter()
        .filter(|e| matches!(&e.record, LogRecord::Truth { to, .. } if to == "Start Position"))
        .count();
    assert!(truth_rows > 100, "{truth_rows} truth rows");
    let path = temp("replay.rrd");
    let mut recorder = Recorder::to_file(&path, "replay-test").unwrap();
    scenarios::replay_recorded(model, &log, &ReplaySettings::default(), None, &mut recorder)
        .unwrap();
    recorder.finish().unwrap();
    let contents = scenarios::read_rrd(&path).unwrap().recording;
    let view = scenarios::entity_path(&["views", "youbot", "Start Position"]);
    let truth = scenarios::entity_path(&["truth", "Start Position"]);
    let errors = scenarios::entity_path(&["errors", "youbot", "Start Position"]);
    for entity in [&view, &truth, &errors] {
        assert!(
            contents.entities.contains_key(&format!("/{entity}")),
            "{entity} missing: {:?}",
            contents.entities.keys().collect::<Vec<_>>()
        );
    }
    // One error per truth row at which the view has an estimate: all but the first few.
    let scalars = contents
        .cells
        .iter()
        .filter(|c| c.entity == format!("/{errors}") && c.component.contains("calar"))
        .count();
    assert!(
        scalars <= truth_rows && scalars * 10 >= truth_rows * 9,
        "{scalars} errors for {truth_rows} truth rows"
    );
}
