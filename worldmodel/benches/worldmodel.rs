//! Benchmarks: a pose query through a 6-hop chain; the re-derivation after a grasp in
//! worlds of 10 and 100 youBots (each its own system), for the grasping robot's view alone
//! and for every view of the world, with the cycle and the time-aware estimator; ingesting
//! one sample; a time-aware pose query at a past time through the 6-hop youBot chain
//! (Start -> youBot -> 4 arm links -> Gripper, every hop an estimate interpolated in time);
//! a full derivation of one view of 10 and 100 robots and of every view of 100 robots.
#![allow(clippy::unwrap_used, clippy::expect_used)] // benchmark set-up

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use worldmodel::{
    CycleEstimator, Estimator, EstimatorKind, Measurement, Model, MotionModel, ObservationKind,
    PlacementDof, Pose, RelationKind, Sample, TimeAwareEstimator, UkfEstimator, World, planar_pose,
};

fn chain_world() -> World {
    let mut world = World::new();
    world.add_system("robot").unwrap();
    for i in 0..=6 {
        world.add_frame(&format!("F{i}")).unwrap();
    }
    for i in 0..6 {
        let transform = Pose::from_parts(
            nalgebra::Translation3::new(0.1 * i as f64, 0.2, 0.05),
            nalgebra::UnitQuaternion::from_euler_angles(0.1, 0.0, 0.3 * i as f64),
        );
        world
            .add_relation(
                &format!("F{i}"),
                &format!("F{}", i + 1),
                RelationKind::Static { transform },
            )
            .unwrap();
    }
    world
}

fn placement(dof: PlacementDof) -> RelationKind {
    RelationKind::Placement { dof, prior: None }
}

/// `robots` youBots built from the paper's youBot world plus a 5-joint arm each; every robot
/// is its own system, owns its odometry, laser and joint encoders, and receives every Vicon.
fn robots_model(robots: usize) -> Model {
    let mut m = Model::new();
    m.add_frame("Origin").unwrap();
    m.add_frame("Tracking Origin").unwrap();
    m.add_relation(
        "Origin",
        "Tracking Origin",
        RelationKind::Static {
            transform: Pose::translation(-1.0, -1.0, 0.0),
        },
    )
    .unwrap();
    let systems: Vec<String> = (0..robots).map(|k| format!("robot_{k}")).collect();
    for s in &systems {
        m.add_system(s).unwrap();
    }
    let all: Vec<&str> = systems.iter().map(String::as_str).collect();
    for (k, system) in systems.iter().enumerate() {
        let f = |name: &str| format!("{name} {k}");
        for name in [
            "Start", "youBot", "Marker", "Sensor", "L1", "L2", "L3", "L4", "Gripper", "Baton",
        ] {
            m.add_frame(&f(name)).unwrap();
        }
        m.add_relation("Origin", &f("Start"), placement(PlacementDof::Planar))
            .unwrap();
        m.add_relation(
            &f("Start"),
            &f("youBot"),
            RelationKind::Dynamic {
                motion: MotionModel::OmniBase,
            },
        )
        .unwrap();
        m.add_relation(
            &f("youBot"),
            &f("Marker"),
            RelationKind::Static {
                transform: Pose::translation(0.0, 0.0, 0.3),
            },
        )
        .unwrap();
        m.add_relation(
            &f("youBot"),
            &f("Sensor"),
            RelationKind::Static {
                transform: Pose::translation(0.3, 0.0, 0.1),
            },
        )
        .unwrap();
        let chain = ["youBot", "L1", "L2", "L3", "L4", "Gripper"];
        for (j, pair) in chain.windows(2).enumerate() {
            let axis = if j == 0 || j == 4 {
                nalgebra::Vector3::z_axis()
            } else {
                nalgebra::Vector3::y_axis()
            };
            let motion = MotionModel::Revolute {
                origin: Pose::translation(0.0, 0.0, 0.1),
                axis,
            };
            m.add_relation(&f(pair[0]), &f(pair[1]), RelationKind::Dynamic { motion })
                .unwrap();
            let owner = [system.as_str()];
            m.observe(
                &format!("arm_{k}_j{j}"),
                ObservationKind::State,
                &f(pair[0]),
                &f(pair[1]),
                vec![0.001],
                &owner,
            )
            .unwrap();
        }
        m.add_relation("Origin", &f("Baton"), placement(PlacementDof::Planar))
            .unwrap();
        let owner = [system.as_str()];
        m.observe(
            &format!("odometry_{k}"),
            ObservationKind::Pose,
            &f("Start"),
            &f("youBot"),
            vec![0.01; 6],
            &owner,
        )
        .unwrap();
        m.observe(
            &format!("vicon_{k}"),
            ObservationKind::Pose,
            "Tracking Origin",
            &f("Marker"),
            vec![0.001; 6],
            &all,
        )
        .unwrap();
        m.observe(
            &format!("laser_{k}"),
            ObservationKind::Position,
            &f("Sensor"),
            &f("Baton"),
            vec![0.01; 3],
            &owner,
        )
        .unwrap();
    }
    m
}

fn bench_pose_query(c: &mut Criterion) {
    let world = chain_world();
    let (a, b) = (
        world.model().frame("F0").unwrap(),
        world.model().frame("F6").unwrap(),
    );
    let view = world.view("robot").unwrap();
    c.bench_function("pose query, 6-hop chain", |bench| {
        bench.iter(|| {
            black_box(
                view.pose(world.model(), black_box(a), black_box(b))
                    .unwrap(),
            )
        })
    });
}

fn bench_grasp(c: &mut Criterion) {
    let mut group = c.benchmark_group("grasp");
    for robots in [10usize, 100] {
        // The grasping robot's view alone: time the grasp (remove Origin->Baton, add
        // Gripper->Baton); the release that restores the world runs outside the timing.
        let mut model = robots_model(robots);
        let mut view = CycleEstimator::new(&model, "robot_0");
        group.bench_function(format!("one view, {robots} robots"), |bench| {
            bench.iter_custom(|iterations| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iterations {
                    let start = std::time::Instant::now();
                    let change = model.remove_relation("Origin", "Baton 0").unwrap();
                    view.on_change(&model, &change);
                    let (_, change) = model
                        .add_relation("Gripper 0", "Baton 0", placement(PlacementDof::Full))
                        .unwrap();
                    view.on_change(&model, &change);
                    total += start.elapsed();
                    let change = model.remove_relation("Gripper 0", "Baton 0").unwrap();
                    view.on_change(&model, &change);
                    let (_, change) = model
                        .add_relation("Origin", "Baton 0", placement(PlacementDof::Planar))
                        .unwrap();
                    view.on_change(&model, &change);
                }
                total
            })
        });
        // The same grasp in a UKF view (issue 19): the partition re-derived, the filters the
        // grasp touches rebuilt, the others kept, samples of robot 0 flowing between grasps.
        // The UKF's layout walks every relation slot the model ever gave (ids are never
        // reused), so the model starts afresh every 50 grasps (outside the timing): the figure
        // is that of a model with a short history, not of one after a million grasps.
        let mut model = robots_model(robots);
        let mut view = UkfEstimator::new(&model, "robot_0");
        let mut t = 0.0;
        let mut grasps = 0u64;
        group.bench_function(format!("one view, {robots} robots, UKF"), |bench| {
            bench.iter_custom(|iterations| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iterations {
                    grasps += 1;
                    if grasps.is_multiple_of(50) {
                        model = robots_model(robots);
                        view = UkfEstimator::new(&model, "robot_0");
                        t = 0.0;
                    }
                    t += 0.01;
                    for s in robot_0_samples(t) {
                        view.on_sample(&model, &s).unwrap();
                    }
                    let start = std::time::Instant::now();
                    let change = model.remove_relation("Origin", "Baton 0").unwrap();
                    view.on_change(&model, &change);
                    let (_, change) = model
                        .add_relation("Gripper 0", "Baton 0", placement(PlacementDof::Full))
                        .unwrap();
                    view.on_change(&model, &change);
                    total += start.elapsed();
                    let change = model.remove_relation("Gripper 0", "Baton 0").unwrap();
                    view.on_change(&model, &change);
                    let (_, change) = model
                        .add_relation("Origin", "Baton 0", placement(PlacementDof::Planar))
                        .unwrap();
                    view.on_change(&model, &change);
                }
                total
            })
        });
        // Every robot's view (the world broadcasts the change to all of them).
        let mut world = World::from_model(robots_model(robots));
        world
            .push_sample(
                "robot_0",
                Sample::new(
                    0.0,
                    "odometry_0",
                    Measurement::Pose(planar_pose(1.0, 0.0, 0.0)),
                ),
            )
            .unwrap();
        group.bench_function(format!("all views, {robots} robots"), |bench| {
            bench.iter_custom(|iterations| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iterations {
                    let start = std::time::Instant::now();
                    world.remove_relation("Origin", "Baton 0").unwrap();
                    world
                        .add_relation("Gripper 0", "Baton 0", placement(PlacementDof::Full))
                        .unwrap();
                    total += start.elapsed();
                    world.remove_relation("Gripper 0", "Baton 0").unwrap();
                    world
                        .add_relation("Origin", "Baton 0", placement(PlacementDof::Planar))
                        .unwrap();
                }
                total
            })
        });
    }
    group.finish();
}

/// Every sensor of robot 0 (odometry, joint encoders, its Vicon, laser) at time `t`.
fn robot_0_samples(t: f64) -> Vec<Sample> {
    let mut out = vec![
        Sample::new(
            t,
            "odometry_0",
            Measurement::Pose(planar_pose(1.0 + 0.3 * t, 0.1 * t, 0.2 * t)),
        ),
        Sample::new(
            t,
            "vicon_0",
            Measurement::Pose(Pose::translation(0.5 + 0.3 * t, 0.2, 0.3)),
        ),
        Sample::new(
            t,
            "laser_0",
            Measurement::Position(nalgebra::Vector3::new(1.0, 0.1 * t, 0.0)),
        ),
    ];
    for j in 0..5 {
        out.push(Sample::new(
            t,
            format!("arm_0_j{j}"),
            Measurement::State(vec![0.1 * j as f64 + 0.5 * t]),
        ));
    }
    out
}

/// One time-aware pose query at a time inside the window (and one at the present time)
/// through the 6-hop youBot chain (first in the list: its set-up is light).
fn bench_time_aware_query(c: &mut Criterion) {
    let mut group = c.benchmark_group("time_aware");
    // One pose query at a time inside the window through the 6-hop youBot chain.
    let mut model = robots_model(1);
    model.set_default_estimator(EstimatorKind::TimeAware);
    let mut world = World::from_model(model);
    for k in 0..=100 {
        for s in robot_0_samples(k as f64 * 0.01) {
            world.push_sample("robot_0", s).unwrap();
        }
    }
    let (a, b) = (
        world.model().frame("Start 0").unwrap(),
        world.model().frame("Gripper 0").unwrap(),
    );
    let view = world.view("robot_0").unwrap();
    view.pose_at(world.model(), a, b, 0.905).unwrap();
    group.bench_function("pose_at, 6-hop youBot chain", |bench| {
        bench.iter(|| {
            black_box(
                view.pose_at(world.model(), black_box(a), black_box(b), black_box(0.905))
                    .unwrap(),
            )
        })
    });
    group.bench_function("pose now, 6-hop youBot chain", |bench| {
        bench.iter(|| {
            black_box(
                view.pose(world.model(), black_box(a), black_box(b))
                    .unwrap(),
            )
        })
    });
    group.finish();
}

fn bench_time_aware(c: &mut Criterion) {
    let mut group = c.benchmark_group("time_aware");
    // Ingesting one sample (odometry at 100 Hz) into a time-aware view of 10 robots with
    // 1 s of history behind it, and the same into a cycle view.
    for kind in EstimatorKind::ALL {
        let mut model = robots_model(10);
        model.set_default_estimator(kind);
        let mut world = World::from_model(model);
        for k in 0..100 {
            for s in robot_0_samples(k as f64 * 0.01) {
                world.push_sample("robot_0", s).unwrap();
            }
        }
        let mut k = 100u32;
        group.bench_function(format!("ingest one sample, {}", kind.name()), |bench| {
            bench.iter(|| {
                k += 1;
                let t = f64::from(k) * 0.01;
                let sample = Sample::new(
                    t,
                    "odometry_0",
                    Measurement::Pose(planar_pose(1.0 + 0.3 * t, 0.1 * t, 0.2 * t)),
                );
                world.push_sample("robot_0", black_box(sample)).unwrap();
            })
        });
    }
    // Ingesting one tick of all of robot 0's sensors (odometry, Vicon, laser, five arm
    // joints, all flowing at 100 Hz) into its time-aware view of 10 robots: every estimate
    // that depends on them has its data (the ingest above keeps odometry only flowing).
    let mut model = robots_model(10);
    model.set_default_estimator(EstimatorKind::TimeAware);
    let mut world = World::from_model(model);
    let mut k = 0u32;
    group.bench_function("ingest one tick of all sensors, time_aware", |bench| {
        bench.iter(|| {
            k += 1;
            for s in robot_0_samples(f64::from(k) * 0.01) {
                world.push_sample("robot_0", black_box(s)).unwrap();
            }
        })
    });
    // A grasp in robot 0's time-aware view of 100 robots, samples flowing between grasps
    // (each grasp freezes the topology of the moment before it; the model snapshot of the
    // new epoch is taken at the next sample, timed separately below).
    let mut model = robots_model(100);
    let mut view = TimeAwareEstimator::new(&model, "robot_0");
    let mut t = 0.0;
    group.bench_function("grasp, one view, 100 robots", |bench| {
        bench.iter_custom(|iterations| {
            let mut total = std::time::Duration::ZERO;
            for _ in 0..iterations {
                t += 0.01;
                for s in robot_0_samples(t) {
                    view.on_sample(&model, &s).unwrap();
                }
                let start = std::time::Instant::now();
                let change = model.remove_relation("Origin", "Baton 0").unwrap();
                view.on_change(&model, &change);
                let (_, change) = model
                    .add_relation("Gripper 0", "Baton 0", placement(PlacementDof::Full))
                    .unwrap();
                view.on_change(&model, &change);
                total += start.elapsed();
                t += 0.01;
                for s in robot_0_samples(t) {
                    view.on_sample(&model, &s).unwrap();
                }
                let change = model.remove_relation("Gripper 0", "Baton 0").unwrap();
                view.on_change(&model, &change);
                let (_, change) = model
                    .add_relation("Origin", "Baton 0", placement(PlacementDof::Planar))
                    .unwrap();
                view.on_change(&model, &change);
            }
            total
        })
    });
    let mut model = robots_model(100);
    let mut view = TimeAwareEstimator::new(&model, "robot_0");
    let mut t = 0.0;
    group.bench_function(
        "first sample after a change, one view, 100 robots",
        |bench| {
            bench.iter_custom(|iterations| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iterations {
                    t += 0.01;
                    let on_floor = model.relation_between_names("Origin", "Baton 0").is_ok();
                    let change = if on_floor {
                        model.remove_relation("Origin", "Baton 0").unwrap()
                    } else {
                        model
                            .add_relation("Origin", "Baton 0", placement(PlacementDof::Planar))
                            .unwrap()
                            .1
                    };
                    view.on_change(&model, &change);
                    let sample = &robot_0_samples(t)[0];
                    let start = std::time::Instant::now();
                    view.on_sample(&model, sample).unwrap();
                    total += start.elapsed();
                }
                total
            })
        },
    );
    group.finish();
}

/// A full derivation (Algorithm 1 from scratch) of one view of 10 and of 100 robots, and
/// of every view of 100 robots (`World::from_model`: 100 views, each its own system).
fn bench_derive(c: &mut Criterion) {
    for robots in [10usize, 100] {
        let model = robots_model(robots);
        c.bench_function(&format!("derive one view, {robots} robots"), |bench| {
            bench.iter(|| black_box(CycleEstimator::new(&model, "robot_0")))
        });
    }
    let model = robots_model(100);
    c.bench_function("derive every view (from_model), 100 robots", |bench| {
        bench.iter(|| black_box(World::from_model(model.clone())))
    });
}

criterion_group!(
    benches,
    bench_time_aware_query,
    bench_pose_query,
    bench_grasp,
    bench_time_aware,
    bench_derive
);
criterion_main!(benches);
