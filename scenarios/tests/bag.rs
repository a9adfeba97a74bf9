//! ROS 2 bags (issue 21): a recorded run written as a bag replays to the live run's figures
//! bit for bit (handover and multilateration); a bag written by the reference implementation
//! (Python `mcap-ros2-support`, `assets/bags/make_fixture.py`) replays to the figures of the
//! CSV log it was made from; the reference reader and the rerun CLI open an `--out-mcap`
//! (ignored tests). Foreign bags and bad input: `bag_input.rs`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

mod support;

use std::path::PathBuf;

use scenarios::{
    BagMap, HandoverOptions, LogRecord, MultilaterationOptions, MultilaterationRecording, Recorder,
    ReplaySettings, SensorLog, parse_bag, replay, run_handover_logged, run_handover_recorded,
    run_multilateration_logged, write_log_bag,
};
use worldmodel::Model;

use support::asset;

fn temp(name: &str) -> PathBuf {
    support::temp("bag", name)
}

/// The log at `csv` written as a bag and read back, with its model.
fn log_through_bag(csv: &std::path::Path, model: &Model, name: &str) -> (SensorLog, SensorLog) {
    let log = SensorLog::read(csv, model).unwrap();
    let bag_path = temp(name);
    write_log_bag(&log, model, &bag_path).unwrap();
    let bytes = std::fs::read(&bag_path).unwrap();
    let bag = parse_bag(&bytes, "run.mcap", &BagMap::default(), model);
    assert!(bag.errors.is_empty(), "{:?}", bag.errors.first());
    assert!(bag.unknown_topics.is_empty(), "{:?}", bag.unknown_topics);
    assert!(bag.exact_times);
    (log, bag.log)
}

/// Every row of the bag is the CSV log's row (the line numbers aside).
fn same_rows(csv: &SensorLog, bag: &SensorLog) {
    assert_eq!(csv.entries.len(), bag.entries.len());
    for (c, b) in csv.entries.iter().zip(&bag.entries) {
        assert_eq!(c.t_secs.to_bits(), b.t_secs.to_bits(), "line {}", c.line);
        assert_eq!(c.record, b.record, "line {}", c.line);
    }
}

#[test]
fn a_recorded_handover_replays_from_its_bag_bit_for_bit() {
    let scenario = asset("handover.toml");
    let csv = temp("handover.csv");
    let options = HandoverOptions {
        scenario: scenario.clone(),
        seed: Some(3),
        duration_secs: Some(13.0),
        estimator: None,
    };
    let live = run_handover_logged(&options, &mut Recorder::disabled(), Some(&csv)).unwrap();
    let model = worldmodel::load_model_file(&scenario).unwrap();
    let (log, bag) = log_through_bag(&csv, &model, "handover.mcap");
    same_rows(&log, &bag);
    // The grasp is in it: a topology change carried by /model/changes.
    assert!(bag.entries.iter().any(
        |e| matches!(&e.record, LogRecord::Remove { from, to } if from == "Origin" && to == "Baton")
    ));
    let replayed = replay(model, &bag, &ReplaySettings::default(), None).unwrap();
    let compared = support::assert_same_errors(&live.errors, &replayed.errors);
    assert!(compared > 100, "{compared} errors compared");
}

#[test]
fn a_handover_recorded_with_its_raw_scans_replays_the_pole_detection_on_them() {
    let scenario = asset("handover.toml");
    let (csv, detections_csv) = (temp("handover_scans.csv"), temp("handover_det.csv"));
    let options = HandoverOptions {
        scenario: scenario.clone(),
        seed: Some(3),
        duration_secs: Some(13.0),
        estimator: None,
    };
    let live =
        run_handover_recorded(&options, &mut Recorder::disabled(), Some(&csv), true).unwrap();
    // Recording the scans in place of the detections does not change the run.
    let with_detections =
        run_handover_logged(&options, &mut Recorder::disabled(), Some(&detections_csv)).unwrap();
    assert_eq!(live.errors, with_detections.errors);
    let model = worldmodel::load_model_file(&scenario).unwrap();
    let (log, bag) = log_through_bag(&csv, &model, "handover_scans.mcap");
    // Every scan row comes back from its LaserScan message bit for bit (float32 ranges in
    // both), with the detection's parameters from the channel's metadata (no map).
    same_rows(&log, &bag);
    let scans = bag
        .entries
        .iter()
        .filter(|e| matches!(e.record, LogRecord::Scan { .. }))
        .count();
    let detections = SensorLog::read(&detections_csv, &model)
        .unwrap()
        .entries
        .iter()
        .filter(|e| {
            matches!(&e.record, LogRecord::Sample { sample, .. } if sample.sensor.starts_with("laser"))
        })
        .count();
    assert!(
        scans >= detections,
        "{scans} scans, {detections} detections"
    );
    let from_csv = replay(model.clone(), &log, &ReplaySettings::default(), None).unwrap();
    let from_bag = replay(model, &bag, &ReplaySettings::default(), None).unwrap();
    assert_eq!(from_csv.errors, from_bag.errors);
    assert_eq!(from_csv.samples, from_bag.samples);
    let other_samples = log
        .entries
        .iter()
        .filter(|e| matches!(e.record, LogRecord::Sample { .. }))
        .count();
    // The replay's detection searches within `search_radius_m` of the view's estimate; the
    // live application's around its own track, gated (state a bag does not carry). So the
    // detections differ a little, and the frame they feed: the baton. Everything else is
    // the live run's bit for bit (the laser observes the baton only).
    for (view, frames) in &live.errors {
        for (frame, l) in frames {
            let r = &from_bag.errors[view][frame];
            assert_eq!(l.samples, r.samples, "{view} {frame}");
            if frame != "Baton" {
                assert_eq!(l.mean_m.to_bits(), r.mean_m.to_bits(), "{view} {frame}");
                assert_eq!(l.max_m.to_bits(), r.max_m.to_bits(), "{view} {frame}");
            }
        }
    }
    // Measured (seed 3, 13 s): 260 scans; 223 detections live, 221 in the replay. The giver's
    // (youbot_a) baton error: mean 3.422 mm live, 3.397 mm replayed, within a tenth of the
    // laser's 1 cm range noise. The receiver's: mean 8.9 -> 12.3 mm, max 35.5 -> 404 mm (the
    // replay accepts a pole-like cluster the live track gate refuses); its mean stays below
    // the baton's 30 mm diameter.
    let replay_detections = from_bag.samples - other_samples;
    assert!(
        replay_detections.abs_diff(detections) * 20 <= detections,
        "{replay_detections} detections replayed, {detections} live"
    );
    let baton = |m: &scenarios::ErrorsByView, v: &str| m[v]["Baton"].mean_m;
    assert!((baton(&live.errors, "youbot_a") - baton(&from_bag.errors, "youbot_a")).abs() < 1e-3);
    assert!(baton(&from_bag.errors, "youbot_b") < 0.03);
    let _ = (
        std::fs::remove_file(&csv),
        std::fs::remove_file(&detections_csv),
    );
}

#[test]
fn a_recorded_multilateration_replays_from_its_bag_bit_for_bit() {
    let csv = temp("multilateration.csv");
    let options = MultilaterationOptions::shipped(Some(7), Some(2.5));
    let live = run_multilateration_logged(
        &options,
        &mut MultilaterationRecording::disabled(),
        Some(&csv),
    )
    .unwrap();
    let model = worldmodel::load_model_file(&asset("multilateration.toml")).unwrap();
    let (log, bag) = log_through_bag(&csv, &model, "multilateration.mcap");
    same_rows(&log, &bag);
    // Batches survive (one UKF update per stamp).
    assert!(
        bag.entries
            .iter()
            .any(|e| matches!(e.record, LogRecord::Sample { batch: true, .. }))
    );
    let replayed = replay(model, &bag, &ReplaySettings::default(), None).unwrap();
    assert_eq!(live.checkpoints.len(), 3);
    assert_eq!(replayed.checkpoints.len(), 3);
    for (l, r) in live.checkpoints.iter().zip(&replayed.checkpoints) {
        assert_eq!(l.t_secs.to_bits(), r.t_secs.to_bits());
        let errors = &r.errors["youbot"];
        assert_eq!(
            l.start_position_error_m.to_bits(),
            errors["Start Position"].to_bits()
        );
        assert_eq!(
            l.robot_position_error_m.to_bits(),
            errors["youBot"].to_bits()
        );
    }
    assert!(live.goal_start_position_error_m < 0.05);
}

// ---------------------------------------------------------------------------------------
// The reference implementation's bag.

#[test]
fn the_python_reference_fixture_replays_to_the_figures_of_its_csv_log() {
    // assets/bags/multilateration_2s5.mcap: written by `make_fixture.py` (Python mcap +
    // mcap-ros2-support) from multilateration_2s5.csv (`scenarios multilateration
    // --duration 2.5 --record-log`).
    let model = worldmodel::load_model_file(&asset("multilateration.toml")).unwrap();
    let csv = SensorLog::read(&asset("bags/multilateration_2s5.csv"), &model).unwrap();
    let bytes = std::fs::read(asset("bags/multilateration_2s5.mcap")).unwrap();
    let bag = parse_bag(&bytes, "fixture.mcap", &BagMap::default(), &model);
    assert!(bag.errors.is_empty(), "{:?}", bag.errors.first());
    assert!(bag.exact_times);
    same_rows(&csv, &bag.log);
    let from_csv = replay(model.clone(), &csv, &ReplaySettings::default(), None).unwrap();
    let from_bag = replay(model, &bag.log, &ReplaySettings::default(), None).unwrap();
    assert_eq!(from_csv.checkpoints.len(), 3);
    assert_eq!(from_csv.checkpoints, from_bag.checkpoints);
    assert_eq!(from_csv.errors, from_bag.errors);
    // The figures are the live run's (printed by the run that wrote the CSV): 10.7, 9.6,
    // 8.4 mm start-position error at 0.5, 1, 2 s.
    let start: Vec<f64> = from_bag
        .checkpoints
        .iter()
        .map(|c| c.errors["youbot"]["Start Position"])
        .collect();
    for (e, printed) in start.iter().zip([0.0107, 0.0096, 0.0084]) {
        assert!((e - printed).abs() < 5e-5, "{start:?}");
    }
}

#[test]
#[ignore = "needs python3 with the reference reader: pip install mcap mcap-ros2-support"]
fn the_reference_reader_decodes_every_message_of_an_out_mcap() {
    // The multilateration fixture replayed on its UKF: TF per view, covariances, truth.
    let model = worldmodel::load_model_file(&asset("multilateration.toml")).unwrap();
    let log = SensorLog::read(&asset("bags/multilateration_2s5.csv"), &model).unwrap();
    let out = temp("estimates.mcap");
    scenarios::BagWriteArgs::write_estimates(&out, model, &log, None).unwrap();
    let script = r#"
import sys
from collections import Counter
from mcap_ros2.reader import read_ros2_messages
c = Counter()
for m in read_ros2_messages(sys.argv[1]):
    c[(m.channel.topic, m.schema.name)] += 1
    if m.schema.name == "geometry_msgs/msg/PoseWithCovarianceStamped":
        assert len(m.ros_msg.pose.covariance) == 36
        # The start placement is uncertain (a static sender is not).
        if m.channel.topic.endswith("Start_Position"):
            assert m.ros_msg.pose.covariance[0] > 0
for (topic, schema), n in sorted(c.items()):
    print(n, topic, schema)
"#;
    let output = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8(output.stdout).unwrap();
    // 125 truth rows of two frames, one TF per truth time, covariances of both frames.
    assert!(
        text.contains("250 /truth/tf tf2_msgs/msg/TFMessage"),
        "{text}"
    );
    assert!(
        text.contains("125 /youbot/tf tf2_msgs/msg/TFMessage"),
        "{text}"
    );
    assert!(
        text.contains(
            "125 /youbot/covariance/Start_Position geometry_msgs/msg/PoseWithCovarianceStamped"
        ),
        "{text}"
    );
}

#[test]
#[ignore = "needs the rerun CLI: pip install 'rerun-sdk==0.36.3'"]
fn rerun_checks_and_converts_an_out_mcap() {
    let model = worldmodel::load_model_file(&asset("multilateration.toml")).unwrap();
    let log = SensorLog::read(&asset("bags/multilateration_2s5.csv"), &model).unwrap();
    let out = temp("estimates_rerun.mcap");
    scenarios::BagWriteArgs::write_estimates(&out, model, &log, None).unwrap();
    let check = std::process::Command::new("rerun")
        .args(["mcap", "check"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let text = String::from_utf8(check.stdout).unwrap();
    for topic in [
        "/truth/tf",
        "/youbot/tf",
        "/youbot/covariance/Start_Position",
    ] {
        assert!(
            text.lines()
                .any(|l| l.starts_with("ok") && l.split_whitespace().nth(3) == Some(topic)),
            "{topic}: {text}"
        );
    }
    let rrd = temp("estimates.rrd");
    let convert = std::process::Command::new("rerun")
        .args(["mcap", "convert"])
        .arg(&out)
        .arg("-o")
        .arg(&rrd)
        .output()
        .unwrap();
    assert!(
        convert.status.success(),
        "{}",
        String::from_utf8_lossy(&convert.stderr)
    );
    assert!(std::fs::metadata(&rrd).unwrap().len() > 10_000);
}
