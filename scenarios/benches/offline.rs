//! Criterion benches of offline processing (issue 11): replay throughput of each estimator
//! over a 60 s handover log (samples per second = the log's samples / the time per
//! iteration), and the calibration time of a sender's position from a 30 s multilateration
//! log (the live scenario's own log, the model's Sender 1 moved by 20 cm).
//!
//! `cargo bench -p scenarios --no-default-features --bench offline`

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    missing_docs,
    reason = "bench"
)]

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use scenarios::{
    HandoverOptions, MultilaterationOptions, MultilaterationRecording, Recorder, ReplaySettings,
    SensorLog, calibrate_log, replay, run_handover_logged, run_multilateration_logged,
};
use worldmodel::EstimatorKind;

fn asset(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../assets")
        .join(name)
}

fn replay_throughput(c: &mut Criterion) {
    let path = std::env::temp_dir().join("scenarios_bench_handover_60s.csv");
    let options = HandoverOptions {
        scenario: asset("handover.toml"),
        seed: None,
        duration_secs: Some(60.0),
        estimator: None,
    };
    run_handover_logged(&options, &mut Recorder::disabled(), Some(&path)).unwrap();
    let model = worldmodel::load_model_file(&asset("handover.toml")).unwrap();
    let log = SensorLog::read(&path, &model).unwrap();
    let mut group = c.benchmark_group("replay 60 s handover log");
    group.sample_size(10);
    group.throughput(Throughput::Elements(log.samples() as u64));
    for kind in [
        EstimatorKind::Cycle,
        EstimatorKind::TimeAware,
        EstimatorKind::Ukf,
    ] {
        let settings = ReplaySettings {
            estimator: Some(kind),
            ..ReplaySettings::default()
        };
        group.bench_function(kind.name(), |b| {
            b.iter(|| replay(model.clone(), &log, &settings, None).unwrap());
        });
    }
    group.finish();
}

fn sender_calibration(c: &mut Criterion) {
    let path = std::env::temp_dir().join("scenarios_bench_multilateration_30s.csv");
    let options = MultilaterationOptions::shipped(None, Some(30.0));
    run_multilateration_logged(
        &options,
        &mut MultilaterationRecording::disabled(),
        Some(&path),
    )
    .unwrap();
    let text = std::fs::read_to_string(asset("multilateration.toml"))
        .unwrap()
        .replace(
            "transform = { translation = [-3.0, -3.0, 0.0] }",
            "transform = { translation = [-2.88, -3.16, 0.0] }",
        );
    let model = worldmodel::parse_model(&text, "perturbed.toml").unwrap();
    let log = SensorLog::read(&path, &model).unwrap();
    let params = ["Sender 1:x,y".to_string()];
    let mut group = c.benchmark_group("calibrate sender from 30 s multilateration log");
    group.sample_size(10);
    for (name, truth) in [("with truth", true), ("start estimated jointly", false)] {
        group.bench_function(name, |b| {
            b.iter(|| calibrate_log(&model, &log, &params, truth).unwrap());
        });
    }
    group.finish();
}

criterion_group!(benches, replay_throughput, sender_calibration);
criterion_main!(benches);
