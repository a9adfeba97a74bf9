//! Benchmark: one predict + update of the multilateration filter (paper §6.2: 3 states, the
//! planar start position; 5 measurements, four ranges and a compass; the odometry sample of
//! the same step taken as the sensor-given Start Position → youBot), through
//! `World::push_samples` as an application calls it. Seeded synthetic data. Two variants:
//! the shipped constellation's placement (process noise in time only) and the slip file's
//! (`process_noise_per_m`: the covariance also grows with the distance the odometry drove).
//! The batch of samples is built and dropped outside the timed routine (the caller's).
#![allow(clippy::unwrap_used, clippy::expect_used)] // benchmark set-up

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;
use std::hint::black_box;
use worldmodel::{
    EstimatorKind, Measurement, MotionModel, ObservationKind, PlacementDof, Pose, RelationKind,
    RelationNoise, Sample, World, planar_pose,
};

const SENDERS: [(f64, f64); 4] = [(-3.0, -3.0), (-3.0, 10.0), (10.0, -3.0), (10.0, 10.0)];

fn world(process_noise_per_m: Vec<f64>) -> World {
    let mut world = World::new();
    world.add_system_with("youbot", EstimatorKind::Ukf).unwrap();
    for f in ["Origin", "Start Position", "youBot"] {
        world.add_frame(f).unwrap();
    }
    for (i, (x, y)) in SENDERS.iter().enumerate() {
        let name = format!("Sender {}", i + 1);
        world.add_frame(&name).unwrap();
        let transform = Pose::translation(*x, *y, 0.0);
        world
            .add_relation("Origin", &name, RelationKind::Static { transform })
            .unwrap();
        world
            .observe(
                &format!("range {}", i + 1),
                ObservationKind::Distance,
                &name,
                "youBot",
                vec![0.05],
                &["youbot"],
            )
            .unwrap();
    }
    let start = RelationKind::Placement {
        dof: PlacementDof::Planar,
        prior: None,
    };
    let noise = RelationNoise {
        prior_std: vec![10.0, 10.0, 1.0],
        process_noise: vec![1e-4; 3],
        process_noise_per_m,
    };
    world
        .add_relation_with_noise("Origin", "Start Position", start, noise)
        .unwrap();
    let base = RelationKind::Dynamic {
        motion: MotionModel::OmniBase,
    };
    world
        .add_relation("Start Position", "youBot", base)
        .unwrap();
    for (sensor, kind, from, noise) in [
        (
            "odometry",
            ObservationKind::Pose,
            "Start Position",
            vec![0.001; 6],
        ),
        ("compass", ObservationKind::Yaw, "Origin", vec![0.02]),
    ] {
        world
            .observe(sensor, kind, from, "youBot", noise, &["youbot"])
            .unwrap();
    }
    world
}

/// A deterministic pseudo-noise in [−0.05, 0.05] (the bench needs plausible data, not
/// statistics).
fn jitter(k: u64) -> f64 {
    let z = k.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11;
    (z as f64 / (1u64 << 53) as f64 - 0.5) * 0.1
}

fn samples(k: u64) -> Vec<Sample> {
    let t = 0.02 * k as f64;
    // Back and forth along +x −y (bounded however long criterion runs), turning a little.
    let (s, yaw) = (1.5 * (0.3 * t).sin(), 0.3 * (0.1 * t).sin());
    let odometry = planar_pose(s, -s, yaw);
    let origin_from_youbot = planar_pose(-2.0, 7.0, 0.0) * odometry;
    let mut out = vec![Sample::new(t, "odometry", Measurement::Pose(odometry))];
    for (i, (x, y)) in SENDERS.iter().enumerate() {
        let d = (origin_from_youbot.translation.vector - Vector3::new(*x, *y, 0.0)).norm();
        out.push(Sample::new(
            t,
            format!("range {}", i + 1),
            Measurement::Distance(d + jitter(5 * k + i as u64)),
        ));
    }
    out.push(Sample::new(
        t,
        "compass",
        Measurement::Yaw(yaw + 0.4 * jitter(5 * k + 4)),
    ));
    out
}

fn bench_multilateration_step(c: &mut Criterion) {
    // Without and with the slip noise of assets/multilateration_slip.toml.
    for (name, per_m) in [
        (
            "ukf multilateration predict+update (3 states, 5 measurements)",
            Vec::new(),
        ),
        (
            "ukf multilateration predict+update, slip noise per metre (3 states, 5 measurements)",
            vec![0.0016, 0.0016, 0.00525],
        ),
    ] {
        let mut world = world(per_m);
        // Converge first (2 s at 50 Hz), as the filter runs in steady state.
        let mut k = 0;
        while k < 100 {
            world.push_samples("youbot", &samples(k)).unwrap();
            k += 1;
        }
        c.bench_function(name, |b| {
            b.iter_batched_ref(
                || {
                    k += 1;
                    samples(k)
                },
                |batch| world.push_samples("youbot", black_box(batch)).unwrap(),
                BatchSize::SmallInput,
            );
        });
        let (mean, _) = world
            .relation_state("youbot", "Origin", "Start Position")
            .unwrap();
        assert!((mean[0] + 2.0).abs() < 0.1 && (mean[1] - 7.0).abs() < 0.1);
    }
}

criterion_group!(benches, bench_multilateration_step);
criterion_main!(benches);
