//! Criterion benches of the handover's parts: one whole control tick (both views' queries
//! and commands, the error metrics), one physics step with its deliveries, and one recorded
//! frame (ground truth, both views' ghosts, errors) into an `.rrd` file.
//!
//! `cargo bench -p scenarios --bench handover`

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    missing_docs,
    reason = "bench"
)]

use criterion::{Criterion, criterion_group, criterion_main};
use scenarios::{HandoverOptions, HandoverRun, Recorder};

fn options() -> HandoverOptions {
    HandoverOptions {
        scenario: scenarios::find_file(std::path::Path::new(scenarios::DEFAULT_HANDOVER_SCENARIO)),
        seed: None,
        duration_secs: None,
        estimator: None,
    }
}

/// The shipped handover advanced to `t_secs` (20 s: both robots driving towards each other,
/// the baton held and tracked by both lasers).
fn run_until(t_secs: f64, recorder: &mut Recorder) -> HandoverRun {
    let mut run = HandoverRun::new(&options(), recorder).unwrap();
    while run.time_secs() < t_secs {
        run.step(recorder).unwrap();
    }
    run
}

fn control_tick(c: &mut Criterion) {
    let mut recorder = Recorder::disabled();
    let mut run = run_until(20.0, &mut recorder);
    c.bench_function("handover control tick (both views)", |b| {
        b.iter(|| run.control_tick(&mut recorder).unwrap());
    });
}

fn physics_step(c: &mut Criterion) {
    let mut recorder = Recorder::disabled();
    let mut run = run_until(20.0, &mut recorder);
    // Steps on from 20 s; each iteration is one step (a control tick every 6th).
    c.bench_function("handover step (sim, deliveries, control when due)", |b| {
        b.iter(|| run.step(&mut recorder).unwrap());
    });
}

fn recorded_frame(c: &mut Criterion) {
    if !cfg!(feature = "rerun") {
        return;
    }
    let path = std::env::temp_dir().join("scenarios_bench_recorded_frame.rrd");
    let mut recorder = Recorder::to_file(&path, "bench").unwrap();
    let mut run = run_until(20.0, &mut recorder);
    // The recorder sends poses, scalars and boxes as columns once per 10 s of simulated time
    // (100 frames at 10 Hz); here the time stands still, so every 100 frames end with a
    // flush, which sends them and waits for the file: the per-frame figure includes that
    // share of the sending and encoding.
    c.bench_function("handover recorded frame (sent and written)", |b| {
        b.iter_custom(|iters| {
            let start = std::time::Instant::now();
            for i in 0..iters {
                run.record_frame(&mut recorder);
                if (i + 1) % 100 == 0 || i + 1 == iters {
                    recorder.flush();
                }
            }
            start.elapsed()
        });
    });
    recorder.finish().unwrap();
}

criterion_group!(benches, control_tick, physics_step, recorded_frame);
criterion_main!(benches);
