//! Benchmarks of the handover world (assets/handover.toml, all sensors on).
//!
//! - `step`: one physics step with every sensor of the file running, both bases driving.
//! - `drive_by_60s`: 60 simulated seconds of the two youBots driving toward and past each
//!   other; the simulated-seconds-per-wall-second figure is 60 s / the reported time.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a bench may panic on a broken asset

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use sim::{SimConfig, World};

const HANDOVER: &str = include_str!("../../assets/handover.toml");

fn world() -> World {
    let config = SimConfig::from_toml_str(HANDOVER, "handover.toml").unwrap();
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
    let start = Instant::now();
    let mut w = world();
    drive_by(&mut w, 60.0);
    let wall = start.elapsed().as_secs_f64();
    println!(
        "drive_by_60s: {:.0}× real time (60 s simulated in {wall:.3} s)",
        60.0 / wall
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
