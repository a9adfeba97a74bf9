//! Benchmarks of the handover world (assets/handover.toml, all sensors on).
//!
//! - `step`: one physics step with every sensor of the file running, both bases driving.
//! - `drive_by_60s`: 60 simulated seconds of the two youBots driving toward and past each
//!   other (the baton stands off their path); the simulated-seconds-per-wall-second figure
//!   is 60 s / the reported time. After criterion, the same run is timed once more on the
//!   thread's CPU clock (`/proc/thread-self/schedstat`), which other processes on a busy
//!   machine do not inflate, and both figures are printed.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench may panic on a broken asset

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use sim::{SimConfig, World};

const HANDOVER: &str = include_str!("../../assets/handover.toml");

fn world() -> World {
    let mut config = SimConfig::from_toml_str(HANDOVER, "handover.toml").unwrap();
    config.baton.pose_in_origin.xyz = [2.0, 2.0, 0.0]; // beside the path, in laser range
    let mut world = World::new(&config).unwrap();
    // A drives +x; B (facing −x) drives its +x too: they meet and pass 0.9 m apart.
    world.set_base_twist(0, 0.3, 0.0, 0.0).unwrap();
    world.set_base_twist(1, 0.3, 0.0, 0.0).unwrap();
    world.set_arm_targets(0, [0.0, 0.6, 1.0, 0.0, 0.0]).unwrap();
    world
}

fn drive_by(world: &mut World, secs: f64) -> usize {
    let mut delivered = 0;
    while world.time_secs() < secs {
        let out = world.step();
        delivered += out.samples.len() + out.scans.len();
    }
    delivered
}

fn bench(c: &mut Criterion) {
    let mut w = world();
    drive_by(&mut w, 1.0); // past the start-up transient
    c.bench_function("step", |b| b.iter(|| black_box(w.step())));

    let mut group = c.benchmark_group("drive_by_60s");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(20));
    group.bench_function("drive_by_60s", |b| {
        b.iter(|| {
            let mut w = world();
            black_box(drive_by(&mut w, 60.0))
        });
    });
    group.finish();

    // The figure the issue asks for, measured once more outside criterion.
    let cpu_start = thread_cpu_secs();
    let start = Instant::now();
    let mut w = world();
    drive_by(&mut w, 60.0);
    let wall = start.elapsed().as_secs_f64();
    println!(
        "drive_by_60s: {:.0}× real time on the wall clock ({wall:.3} s)",
        60.0 / wall
    );
    if let (Some(a), Some(b)) = (cpu_start, thread_cpu_secs()) {
        let cpu = b - a;
        let per_step_us = cpu / (60.0 / w.dt_secs()) * 1e6;
        println!(
            "drive_by_60s: {:.0}× real time on the thread's CPU clock ({cpu:.3} s, {per_step_us:.2} µs a step)",
            60.0 / cpu
        );
    }
}

/// CPU time of this thread, seconds (Linux; `None` elsewhere).
fn thread_cpu_secs() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

criterion_group!(benches, bench);
criterion_main!(benches);
