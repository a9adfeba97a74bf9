//! Criterion bench of reading a ROS 2 bag (issue 21) against the CSV path: the same 30 s
//! handover log (seed 20261213) as CSV text and as the bag `--record-bag` writes, each
//! parsed into the log's rows (messages per second = rows / time per iteration), and each
//! parsed and replayed through the views' estimators (what `replay --log` / `replay --bag`
//! do after reading the file). A second group: the same run recorded with its raw laser
//! scans (`--record-bag`: `scan` rows / `LaserScan` messages), whose replay runs the pole
//! detection on every scan.
//!
//! `cargo bench -p scenarios --no-default-features --bench bag`

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    missing_docs,
    reason = "bench"
)]

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use scenarios::{
    BagMap, HandoverOptions, Recorder, ReplaySettings, SensorLog, parse_bag, replay,
    run_handover_recorded, write_log_bag,
};

fn asset(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../assets")
        .join(name)
}

fn bag_against_csv(c: &mut Criterion) {
    compare(c, false);
    compare(c, true);
}

fn compare(c: &mut Criterion, scans: bool) {
    let name = if scans { "scans_30s" } else { "30s" };
    let csv_path = std::env::temp_dir().join(format!("scenarios_bench_bag_handover_{name}.csv"));
    let bag_path = std::env::temp_dir().join(format!("scenarios_bench_bag_handover_{name}.mcap"));
    let options = HandoverOptions {
        scenario: asset("handover.toml"),
        seed: None,
        duration_secs: Some(30.0),
        estimator: None,
    };
    run_handover_recorded(&options, &mut Recorder::disabled(), Some(&csv_path), scans).unwrap();
    let model = worldmodel::load_model_file(&asset("handover.toml")).unwrap();
    let log = SensorLog::read(&csv_path, &model).unwrap();
    write_log_bag(&log, &model, &bag_path).unwrap();
    let text = std::fs::read_to_string(&csv_path).unwrap();
    let bytes = std::fs::read(&bag_path).unwrap();
    let map = BagMap::default();
    let mut group = c.benchmark_group(if scans {
        "read 30 s handover log with raw scans"
    } else {
        "read 30 s handover log"
    });
    group.sample_size(10);
    group.throughput(Throughput::Elements(log.entries.len() as u64));
    group.bench_function("csv", |b| {
        b.iter(|| SensorLog::parse(&text, "run.csv", &model).unwrap());
    });
    group.bench_function("bag", |b| {
        b.iter(|| parse_bag(&bytes, "run.mcap", &map, &model));
    });
    group.bench_function("csv + replay", |b| {
        b.iter(|| {
            let log = SensorLog::parse(&text, "run.csv", &model).unwrap();
            replay(model.clone(), &log, &ReplaySettings::default(), None).unwrap()
        });
    });
    group.bench_function("bag + replay", |b| {
        b.iter(|| {
            let bag = parse_bag(&bytes, "run.mcap", &map, &model);
            replay(model.clone(), &bag.log, &ReplaySettings::default(), None).unwrap()
        });
    });
    group.finish();
}

criterion_group!(benches, bag_against_csv);
criterion_main!(benches);
