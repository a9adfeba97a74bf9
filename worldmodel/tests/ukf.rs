//! The UKF estimator (paper §4.3, Alg. 2): against a textbook Kalman filter, partitioning,
//! topology changes, a small multilateration, explanations and queries.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use nalgebra::{DMatrix, DVector, Matrix2, UnitQuaternion, Vector2, Vector3};
use worldmodel::{
    Error, EstimatorKind, Measurement, MotionModel, ObservationKind, PlacementDof, Pose,
    RelationKind, RelationNoise, Sample, World, planar_pose,
};

/// SplitMix64 with Box–Muller: deterministic Gaussian noise for synthetic data.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn gaussian(&mut self, std: f64) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        std * (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

fn bits(mean: &DVector<f64>, covariance: &DMatrix<f64>) -> Vec<u64> {
    mean.iter()
        .chain(covariance.iter())
        .map(|v| v.to_bits())
        .collect()
}

fn planar() -> RelationKind {
    RelationKind::Placement {
        dof: PlacementDof::Planar,
        prior: None,
    }
}

mod linear {
    use super::*;

    #[test]
    fn ukf_equals_a_textbook_kalman_filter_on_a_linear_model_after_each_of_50_steps() {
        // A prismatic joint Rail → Cart (q̇ = v, v̇ = 0: linear) seen by a camera fixed on the
        // rail measuring the cart's position: h(q) = R_cᵀ (o + R_o·a·q − t_c), linear in q.
        let origin = Pose::from_parts(
            Vector3::new(0.5, 0.0, 0.2).into(),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
        );
        let axis = Vector3::x_axis();
        let rail_from_camera = Pose::from_parts(
            Vector3::new(1.0, 2.0, 0.5).into(),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.7),
        );
        let (prior_std, process_noise) = ([0.5, 0.2], [0.01, 0.1]);
        let noise_std = [0.02, 0.03, 0.04];
        let mut world = World::new();
        world.add_system_with("robot", EstimatorKind::Ukf).unwrap();
        for f in ["Rail", "Cart", "Camera"] {
            world.add_frame(f).unwrap();
        }
        world
            .add_relation(
                "Rail",
                "Camera",
                RelationKind::Static {
                    transform: rail_from_camera,
                },
            )
            .unwrap();
        world
            .add_relation_with_noise(
                "Rail",
                "Cart",
                RelationKind::Dynamic {
                    motion: MotionModel::Prismatic { origin, axis },
                },
                RelationNoise {
                    prior_std: prior_std.to_vec(),
                    process_noise: process_noise.to_vec(),
                    process_noise_per_m: Vec::new(),
                },
            )
            .unwrap();
        world
            .observe(
                "camera",
                ObservationKind::Position,
                "Camera",
                "Cart",
                noise_std.to_vec(),
                &["robot"],
            )
            .unwrap();

        // The textbook Kalman filter, written out here.
        let r_c = rail_from_camera.rotation.to_rotation_matrix();
        let h_col = r_c.transpose() * (origin.rotation * axis.into_inner());
        let offset =
            r_c.transpose() * (origin.translation.vector - rail_from_camera.translation.vector);
        let h = nalgebra::Matrix3x2::new(h_col.x, 0.0, h_col.y, 0.0, h_col.z, 0.0);
        let r = nalgebra::Matrix3::from_diagonal(&Vector3::from_iterator(
            noise_std.iter().map(|s| s * s),
        ));
        let mut x = Vector2::zeros();
        let mut p =
            Matrix2::from_diagonal(&Vector2::new(prior_std[0].powi(2), prior_std[1].powi(2)));

        let mut noise = Noise(7);
        let mut last_t: Option<f64> = None;
        for k in 0..50 {
            let t = 0.1 * k as f64 + 0.013 * (k % 3) as f64;
            let q_true = 0.3 + 0.5 * t;
            let z = h_col * q_true
                + offset
                + Vector3::new(
                    noise.gaussian(0.02),
                    noise.gaussian(0.03),
                    noise.gaussian(0.04),
                );
            world
                .push_sample("robot", Sample::new(t, "camera", Measurement::Position(z)))
                .unwrap();
            if let Some(t0) = last_t {
                let dt = t - t0;
                let f = Matrix2::new(1.0, dt, 0.0, 1.0);
                let q = Matrix2::from_diagonal(&Vector2::new(
                    process_noise[0].powi(2) * dt,
                    process_noise[1].powi(2) * dt,
                ));
                x = f * x;
                p = f * p * f.transpose() + q;
            }
            last_t = Some(t);
            let s = h * p * h.transpose() + r;
            let gain = p * h.transpose() * s.try_inverse().unwrap();
            x += gain * (z - (h * x + offset));
            p = (Matrix2::identity() - gain * h) * p;

            let (mean, covariance) = world.relation_state("robot", "Rail", "Cart").unwrap();
            for i in 0..2 {
                assert!(
                    (mean[i] - x[i]).abs() < 1e-9,
                    "step {k}: mean {mean} vs {x}"
                );
                for j in 0..2 {
                    assert!(
                        (covariance[(i, j)] - p[(i, j)]).abs() < 1e-9,
                        "step {k}: covariance {covariance} vs {p}"
                    );
                }
            }
        }
        // The filter did learn the motion (v ≈ 0.5 m/s), so the comparison was not trivial.
        assert!((x[1] - 0.5).abs() < 0.1, "v = {}", x[1]);
    }
}

/// The multilateration world of the paper's §6.2: four senders, the unknown planar start
/// position, odometry on Start Position → youBot, ranges and a compass.
fn multilateration_world(systems: &[&str]) -> World {
    let mut world = World::new();
    for s in systems {
        world.add_system_with(s, EstimatorKind::Ukf).unwrap();
    }
    for f in ["Origin", "Start Position", "youBot"] {
        world.add_frame(f).unwrap();
    }
    for (i, (x, y)) in SENDERS.iter().enumerate() {
        let name = format!("Sender {}", i + 1);
        world.add_frame(&name).unwrap();
        world
            .add_relation(
                "Origin",
                &name,
                RelationKind::Static {
                    transform: Pose::translation(*x, *y, 0.0),
                },
            )
            .unwrap();
    }
    world
        .add_relation_with_noise(
            "Origin",
            "Start Position",
            planar(),
            RelationNoise {
                prior_std: vec![10.0, 10.0, 1.0],
                process_noise: vec![1e-4, 1e-4, 1e-4],
                process_noise_per_m: Vec::new(),
            },
        )
        .unwrap();
    world
        .add_relation(
            "Start Position",
            "youBot",
            RelationKind::Dynamic {
                motion: MotionModel::OmniBase,
            },
        )
        .unwrap();
    world
        .observe(
            "odometry",
            ObservationKind::Pose,
            "Start Position",
            "youBot",
            vec![0.001; 6],
            systems,
        )
        .unwrap();
    for i in 1..=4 {
        world
            .observe(
                &format!("range {i}"),
                ObservationKind::Distance,
                &format!("Sender {i}"),
                "youBot",
                vec![RANGE_STD],
                systems,
            )
            .unwrap();
    }
    world
        .observe(
            "compass",
            ObservationKind::Yaw,
            "Origin",
            "youBot",
            vec![COMPASS_STD],
            systems,
        )
        .unwrap();
    world
}

const SENDERS: [(f64, f64); 4] = [(-3.0, -3.0), (-3.0, 10.0), (10.0, -3.0), (10.0, 10.0)];
const RANGE_STD: f64 = 0.05;
const COMPASS_STD: f64 = 0.02;

/// The samples of one 50 Hz step at `t`: exact odometry, noisy ranges and compass, from the
/// true start pose (−2, 7, 0) and a motion in +x and −y that turns slowly.
fn multilateration_samples(t: f64, noise: &mut Noise) -> Vec<Sample> {
    let start = planar_pose(-2.0, 7.0, 0.0);
    let start_from_youbot = planar_pose(0.4 * t, -0.4 * t, 0.2 * t);
    let origin_from_youbot = start * start_from_youbot;
    let mut samples = vec![Sample::new(
        t,
        "odometry",
        Measurement::Pose(start_from_youbot),
    )];
    for (i, (x, y)) in SENDERS.iter().enumerate() {
        let d = (origin_from_youbot.translation.vector - Vector3::new(*x, *y, 0.0)).norm();
        samples.push(Sample::new(
            t,
            format!("range {}", i + 1),
            Measurement::Distance(d + noise.gaussian(RANGE_STD)),
        ));
    }
    samples.push(Sample::new(
        t,
        "compass",
        Measurement::Yaw(0.2 * t + noise.gaussian(COMPASS_STD)),
    ));
    samples
}

mod multilateration {
    use super::*;

    #[test]
    fn start_position_error_is_under_5_cm_at_2_s_from_a_prior_at_the_origin() {
        let mut world = multilateration_world(&["youbot"]);
        let blocks = world.filter_blocks("youbot").unwrap();
        assert_eq!(blocks.len(), 1);
        assert_eq!(blocks[0].relations, ["placement Origin -> Start Position"]);
        assert_eq!(blocks[0].sensors.len(), 5);
        let mut noise = Noise(42);
        let mut error_at_2 = f64::NAN;
        for k in 0..=100 {
            let t = 0.02 * k as f64;
            world
                .push_samples("youbot", &multilateration_samples(t, &mut noise))
                .unwrap();
            let (mean, covariance) = world
                .relation_state("youbot", "Origin", "Start Position")
                .unwrap();
            assert!(mean.iter().chain(covariance.iter()).all(|v| v.is_finite()));
            error_at_2 = ((mean[0] + 2.0).powi(2) + (mean[1] - 7.0).powi(2)).sqrt();
        }
        eprintln!("start position error at 2 s: {error_at_2:.4} m");
        assert!(
            error_at_2 < 0.05,
            "start position error at 2 s: {error_at_2} m"
        );
        // The covariance agrees with the error's order: 3σ covers it.
        let (_, covariance) = world
            .relation_state("youbot", "Origin", "Start Position")
            .unwrap();
        let sigma = (covariance[(0, 0)] + covariance[(1, 1)]).sqrt();
        assert!(
            sigma < 0.05 && error_at_2 < 3.0 * sigma + 0.01,
            "σ {sigma}, error {error_at_2}"
        );
        // The youBot's pose in Origin composes the estimate with the odometry.
        let (pose, pose_covariance) = world
            .pose_with_covariance("youbot", "Origin", "youBot")
            .unwrap();
        let truth = planar_pose(-2.0, 7.0, 0.0) * planar_pose(0.8, -0.8, 0.4);
        assert!((pose.translation.vector - truth.translation.vector).norm() < 0.05);
        assert!(pose_covariance[(0, 0)] > 0.0 && pose_covariance[(5, 5)] > 0.0);
    }

    #[test]
    fn ranges_delayed_by_100_ms_are_applied_at_their_own_time_stamps() {
        // Odometry arrives at once, ranges and compass five steps (0.1 s) late, as over a
        // network: each is compared with the odometry of its own stamp (0.1 s of driving at
        // 0.57 m/s is 5.7 cm, which would show as a start-position error).
        let mut world = multilateration_world(&["youbot"]);
        let mut noise = Noise(21);
        let mut delayed: std::collections::VecDeque<Vec<Sample>> = Default::default();
        for k in 0..=105 {
            let t = 0.02 * k as f64;
            let mut samples = multilateration_samples(t, &mut noise);
            world.push_sample("youbot", samples.remove(0)).unwrap();
            delayed.push_back(samples);
            if delayed.len() > 5
                && let Some(late) = delayed.pop_front()
            {
                world.push_samples("youbot", &late).unwrap();
            }
        }
        let (mean, _) = world
            .relation_state("youbot", "Origin", "Start Position")
            .unwrap();
        let error = ((mean[0] + 2.0).powi(2) + (mean[1] - 7.0).powi(2)).sqrt();
        assert!(
            error < 0.02,
            "start position error with delayed ranges: {error} m"
        );
    }

    #[test]
    fn same_data_give_the_same_state_bit_for_bit() {
        let run = || {
            let mut world = multilateration_world(&["youbot"]);
            let mut noise = Noise(99);
            for k in 0..=50 {
                let samples = multilateration_samples(0.02 * k as f64, &mut noise);
                world.push_samples("youbot", &samples).unwrap();
            }
            let (mean, covariance) = world
                .relation_state("youbot", "Origin", "Start Position")
                .unwrap();
            bits(&mean, &covariance)
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn one_sample_at_a_time_converges_as_well() {
        let mut world = multilateration_world(&["youbot"]);
        let mut noise = Noise(3);
        for k in 0..=100 {
            let t = 0.02 * k as f64;
            for s in multilateration_samples(t, &mut noise) {
                world.push_sample("youbot", s).unwrap();
            }
        }
        let (mean, _) = world
            .relation_state("youbot", "Origin", "Start Position")
            .unwrap();
        let error = ((mean[0] + 2.0).powi(2) + (mean[1] - 7.0).powi(2)).sqrt();
        assert!(error < 0.05, "start position error at 2 s: {error} m");
        assert!(mean[2].abs() < 0.02, "start yaw {}", mean[2]);
    }
}

/// Two robots with their own start positions and ranges, a camera in the room that sees a
/// baton on the floor, one observer system receiving everything.
fn two_robot_world() -> World {
    let mut world = World::new();
    world
        .add_system_with("observer", EstimatorKind::Ukf)
        .unwrap();
    for f in ["Origin", "Sender", "Camera", "Baton"] {
        world.add_frame(f).unwrap();
    }
    world
        .add_relation(
            "Origin",
            "Sender",
            RelationKind::Static {
                transform: Pose::translation(5.0, 0.0, 0.0),
            },
        )
        .unwrap();
    world
        .add_relation(
            "Origin",
            "Camera",
            RelationKind::Static {
                transform: Pose::translation(0.0, 0.0, 3.0),
            },
        )
        .unwrap();
    world.add_relation("Origin", "Baton", planar()).unwrap();
    world
        .observe(
            "camera",
            ObservationKind::Position,
            "Camera",
            "Baton",
            vec![0.01; 3],
            &["observer"],
        )
        .unwrap();
    for r in ["A", "B"] {
        for f in ["Start", "youBot", "Gripper"] {
            world.add_frame(&format!("{f} {r}")).unwrap();
        }
        world
            .add_relation("Origin", &format!("Start {r}"), planar())
            .unwrap();
        world
            .add_relation(
                &format!("Start {r}"),
                &format!("youBot {r}"),
                RelationKind::Dynamic {
                    motion: MotionModel::OmniBase,
                },
            )
            .unwrap();
        world
            .add_relation(
                &format!("youBot {r}"),
                &format!("Gripper {r}"),
                RelationKind::Static {
                    transform: Pose::translation(0.4, 0.0, 0.3),
                },
            )
            .unwrap();
        world
            .observe(
                &format!("odometry {r}"),
                ObservationKind::Pose,
                &format!("Start {r}"),
                &format!("youBot {r}"),
                vec![0.001; 6],
                &["observer"],
            )
            .unwrap();
        world
            .observe(
                &format!("position {r}"),
                ObservationKind::Position,
                "Sender",
                &format!("youBot {r}"),
                vec![0.05; 3],
                &["observer"],
            )
            .unwrap();
        world
            .observe(
                &format!("compass {r}"),
                ObservationKind::Yaw,
                "Origin",
                &format!("youBot {r}"),
                vec![0.02],
                &["observer"],
            )
            .unwrap();
    }
    world
}

fn feed_two_robots(world: &mut World, t: f64, noise: &mut Noise, baton_on_floor: bool) {
    let starts = [
        ("A", planar_pose(1.0, 2.0, 0.3)),
        ("B", planar_pose(-2.0, 4.0, -0.5)),
    ];
    let mut samples = Vec::new();
    for (r, start) in starts {
        let odometry = planar_pose(0.3 * t, 0.1 * t, 0.0);
        let origin_from_youbot = start * odometry;
        let sender_from_youbot = Pose::translation(-5.0, 0.0, 0.0) * origin_from_youbot;
        samples.push(Sample::new(
            t,
            format!("odometry {r}"),
            Measurement::Pose(odometry),
        ));
        let p = sender_from_youbot.translation.vector
            + Vector3::new(
                noise.gaussian(0.05),
                noise.gaussian(0.05),
                noise.gaussian(0.05),
            );
        samples.push(Sample::new(
            t,
            format!("position {r}"),
            Measurement::Position(p),
        ));
        let yaw = worldmodel::yaw_of(&origin_from_youbot) + noise.gaussian(0.02);
        samples.push(Sample::new(
            t,
            format!("compass {r}"),
            Measurement::Yaw(yaw),
        ));
    }
    if baton_on_floor {
        let p = Vector3::new(3.0, 1.0, -3.0)
            + Vector3::new(
                noise.gaussian(0.01),
                noise.gaussian(0.01),
                noise.gaussian(0.01),
            );
        samples.push(Sample::new(t, "camera", Measurement::Position(p)));
    }
    world.push_samples("observer", &samples).unwrap();
}

mod partitioning {
    use super::*;

    #[test]
    fn two_robots_without_a_shared_cycle_get_independent_filters() {
        let world = two_robot_world();
        let blocks = world.filter_blocks("observer").unwrap();
        let sets: Vec<(Vec<String>, Vec<String>)> = blocks
            .iter()
            .map(|b| (b.relations.clone(), b.sensors.clone()))
            .collect();
        assert_eq!(
            sets,
            [
                (
                    vec!["placement Origin -> Baton".to_string()],
                    vec!["camera".to_string()]
                ),
                (
                    vec!["placement Origin -> Start A".to_string()],
                    vec!["position A".to_string(), "compass A".to_string()]
                ),
                (
                    vec!["placement Origin -> Start B".to_string()],
                    vec!["position B".to_string(), "compass B".to_string()]
                ),
            ]
        );
        assert_eq!(
            blocks[1].state_variables,
            [
                "Origin -> Start A: x",
                "Origin -> Start A: y",
                "Origin -> Start A: yaw"
            ]
        );
    }

    #[test]
    fn a_grasp_rebuilds_only_the_batons_filter_and_leaves_the_other_bit_identical() {
        let mut world = two_robot_world();
        let mut noise = Noise(11);
        for k in 0..20 {
            feed_two_robots(&mut world, 0.05 * k as f64, &mut noise, true);
        }
        let before = world.filter_blocks("observer").unwrap();
        let (mean_b, cov_b) = world
            .relation_state("observer", "Origin", "Start B")
            .unwrap();
        let (mean_a, cov_a) = world
            .relation_state("observer", "Origin", "Start A")
            .unwrap();
        let (baton, _) = world.relation_state("observer", "Origin", "Baton").unwrap();
        assert!(
            (baton[0] - 3.0).abs() < 0.02 && (baton[1] - 1.0).abs() < 0.02,
            "{baton}"
        );

        // Grasp: the baton leaves the floor for A's gripper.
        world.remove_relation("Origin", "Baton").unwrap();
        world.add_relation("Gripper A", "Baton", planar()).unwrap();
        let after = world.filter_blocks("observer").unwrap();

        // B's filter is the same filter, its state bit for bit.
        let b_before = before
            .iter()
            .find(|b| b.relations == ["placement Origin -> Start B"])
            .unwrap();
        let b_after = after
            .iter()
            .find(|b| b.relations == ["placement Origin -> Start B"])
            .unwrap();
        assert_eq!(b_before.id, b_after.id);
        let (mean_b2, cov_b2) = world
            .relation_state("observer", "Origin", "Start B")
            .unwrap();
        assert_eq!(bits(&mean_b, &cov_b), bits(&mean_b2, &cov_b2));

        // The camera now closes a cycle through A: one new filter with A's start and the
        // grasp; A's start keeps its mean and covariance, the grasp starts from its prior.
        assert_eq!(after.len(), 2);
        let merged = after.iter().find(|b| b.relations.len() == 2).unwrap();
        assert_eq!(
            merged.relations,
            [
                "placement Origin -> Start A",
                "placement Gripper A -> Baton"
            ]
        );
        assert!(before.iter().all(|b| b.id != merged.id));
        let (mean_a2, cov_a2) = world
            .relation_state("observer", "Origin", "Start A")
            .unwrap();
        assert_eq!(bits(&mean_a, &cov_a), bits(&mean_a2, &cov_a2));
        // Prior of the new placement (default 10 m) before any sample of the camera.
        let (_, cov_grasp) = world
            .relation_state("observer", "Gripper A", "Baton")
            .unwrap();
        assert_eq!(cov_grasp[(0, 0)], 100.0);

        // More data: B's filter still follows only its own sensors.
        for k in 20..30 {
            feed_two_robots(&mut world, 0.05 * k as f64, &mut noise, false);
        }
        let final_blocks = world.filter_blocks("observer").unwrap();
        assert!(final_blocks.iter().any(|b| b.id == b_before.id));
    }
}

mod explain {
    use super::*;

    #[test]
    fn a_height_on_a_planar_placement_is_said_to_add_nothing_observable() {
        let mut world = World::new();
        world.add_system_with("robot", EstimatorKind::Ukf).unwrap();
        for f in ["Origin", "Camera", "Baton"] {
            world.add_frame(f).unwrap();
        }
        world
            .add_relation(
                "Origin",
                "Camera",
                RelationKind::Static {
                    transform: Pose::translation(0.0, 0.0, 2.0),
                },
            )
            .unwrap();
        world.add_relation("Origin", "Baton", planar()).unwrap();
        world
            .observe(
                "tof",
                ObservationKind::Height,
                "Origin",
                "Baton",
                vec![0.01],
                &["robot"],
            )
            .unwrap();
        world
            .observe(
                "camera",
                ObservationKind::Position,
                "Camera",
                "Baton",
                vec![0.01; 3],
                &["robot"],
            )
            .unwrap();
        let blocks = world.filter_blocks("robot").unwrap();
        assert_eq!(blocks.len(), 1);
        assert_eq!(blocks[0].sensors, ["tof", "camera"]);
        assert_eq!(blocks[0].unobservable.len(), 1);
        assert_eq!(blocks[0].unobservable[0].0, "tof");
        assert!(
            blocks[0].unobservable[0]
                .1
                .contains("adds nothing observable")
        );
        let text = world.explain("robot").unwrap().to_string();
        assert!(
            text.contains("observation tof (height Origin -> Baton)"),
            "{text}"
        );
        assert!(text.contains("adds nothing observable"), "{text}");
        assert!(text.contains("filter #"), "{text}");
        assert!(
            !text.contains("observation camera (position Camera -> Baton): filter"),
            "{text}"
        );
    }

    #[test]
    fn the_cycle_view_of_the_same_model_has_no_covariance_and_names_the_view() {
        let mut world = multilateration_world(&["youbot"]);
        world.set_estimator("youbot", EstimatorKind::Cycle).unwrap();
        let e = world
            .pose_with_covariance("youbot", "Origin", "youBot")
            .unwrap_err();
        assert_eq!(
            e,
            Error::NoCovariance {
                system: "youbot".to_string()
            }
        );
        world.set_estimator("youbot", EstimatorKind::Ukf).unwrap();
        assert_eq!(world.filter_blocks("youbot").unwrap().len(), 1);
        assert_eq!(
            "cycle".parse::<EstimatorKind>().unwrap(),
            EstimatorKind::Cycle
        );
    }
}

mod time {
    use super::*;

    /// The cart at 1 m/s, its encoder read (exactly) every 0.1 s at the steps `steps`.
    fn drive(world: &mut World, steps: std::ops::RangeInclusive<u32>) {
        for k in steps {
            let t = 0.1 * f64::from(k);
            let at = Measurement::Position(Vector3::new(t, 0.0, 0.0));
            world
                .push_sample("robot", Sample::new(t, "encoder", at))
                .unwrap();
        }
    }

    fn cart_world() -> World {
        let mut world = World::new();
        world.add_system_with("robot", EstimatorKind::Ukf).unwrap();
        for f in ["Rail", "Cart", "Other"] {
            world.add_frame(f).unwrap();
        }
        world
            .add_relation(
                "Rail",
                "Cart",
                RelationKind::Dynamic {
                    motion: MotionModel::Prismatic {
                        origin: Pose::identity(),
                        axis: Vector3::x_axis(),
                    },
                },
            )
            .unwrap();
        world.add_relation("Rail", "Other", planar()).unwrap();
        world
            .observe(
                "encoder",
                ObservationKind::Position,
                "Rail",
                "Cart",
                vec![0.001; 3],
                &["robot"],
            )
            .unwrap();
        world
            .observe(
                "tag",
                ObservationKind::Position,
                "Rail",
                "Other",
                vec![0.01; 3],
                &["robot"],
            )
            .unwrap();
        world
    }

    #[test]
    fn queries_predict_a_copy_to_the_newest_stamp_and_change_nothing() {
        let mut world = cart_world();
        // The cart moves at 1 m/s: samples at 0.0 .. 1.0 s.
        for k in 0..=10 {
            let t = 0.1 * k as f64;
            world
                .push_sample(
                    "robot",
                    Sample::new(
                        t,
                        "encoder",
                        Measurement::Position(Vector3::new(t, 0.0, 0.0)),
                    ),
                )
                .unwrap();
        }
        let at_1 = world
            .pose("robot", "Rail", "Cart")
            .unwrap()
            .translation
            .vector
            .x;
        assert!((at_1 - 1.0).abs() < 0.01, "{at_1}");
        // Another sensor moves the view's clock to 2 s: the cart is predicted there.
        world
            .push_sample(
                "robot",
                Sample::new(
                    2.0,
                    "tag",
                    Measurement::Position(Vector3::new(1.0, 1.0, 0.0)),
                ),
            )
            .unwrap();
        let (state, _) = world.relation_state("robot", "Rail", "Cart").unwrap();
        assert!(
            (state[0] - 2.0).abs() < 0.05 && (state[1] - 1.0).abs() < 0.05,
            "{state}"
        );
        let (twice, _) = world.relation_state("robot", "Rail", "Cart").unwrap();
        assert_eq!(state, twice);
        let blocks = world.filter_blocks("robot").unwrap();
        let cart = blocks.iter().find(|b| b.sensors == ["encoder"]).unwrap();
        assert_eq!(cart.time_secs, Some(1.0));
        let (_, twist) = world.pose_and_twist("robot", "Rail", "Cart").unwrap();
        assert!((twist.linear.x - 1.0).abs() < 0.05, "{twist:?}");
    }

    #[test]
    fn a_late_sample_is_compared_with_the_state_at_its_own_stamp() {
        // The cart moves at 1 m/s, seen by an encoder at 0.0 .. 1.0 s. A second sensor's
        // sample stamped 0.95 s arrives after the filter reached 1.0 s and says 0.95 m:
        // exactly where the cart was then, so it must not pull the estimate back (applied
        // as a reading of the present it would: by K·5 cm, about 2.5 cm here).
        let mut world = cart_world();
        world
            .observe(
                "late",
                ObservationKind::Position,
                "Rail",
                "Cart",
                vec![0.001; 3],
                &["robot"],
            )
            .unwrap();
        drive(&mut world, 0..=10);
        let (before, _) = world.relation_state("robot", "Rail", "Cart").unwrap();
        assert!((before[0] - 1.0).abs() < 0.005, "{before}");
        let late = Measurement::Position(Vector3::new(0.95, 0.0, 0.0));
        world
            .push_sample("robot", Sample::new(0.95, "late", late))
            .unwrap();
        let (after, _) = world.relation_state("robot", "Rail", "Cart").unwrap();
        assert!((after[0] - before[0]).abs() < 0.002, "{before} -> {after}");
        // A late sample 3 mm before where the cart was then (3σ of its 1 mm noise: probable)
        // pulls as a linear Kalman update of h(x, v) = x − v·lag does, lag = 1.0 − 0.97 s,
        // on the filter's own covariance (the unscented transform is exact on a linear h).
        let (mean, p) = world.relation_state("robot", "Rail", "Cart").unwrap();
        let lag = 1.0 - 0.97;
        let expected_z = mean[0] - mean[1] * lag;
        let z = 0.97 - 0.003;
        let ph_x = p[(0, 0)] - lag * p[(0, 1)];
        let s = p[(0, 0)] - 2.0 * lag * p[(0, 1)] + lag * lag * p[(1, 1)] + 1e-6;
        let expected = mean[0] + ph_x / s * (z - expected_z);
        let off = Measurement::Position(Vector3::new(z, 0.0, 0.0));
        world
            .push_sample("robot", Sample::new(0.97, "late", off))
            .unwrap();
        let (pulled, _) = world.relation_state("robot", "Rail", "Cart").unwrap();
        assert!(after[0] - pulled[0] > 1e-4, "{after} -> {pulled}");
        assert!(
            (pulled[0] - expected).abs() < 1e-9,
            "{pulled} expected {expected}"
        );
    }

    #[test]
    fn an_improbable_sample_is_refused_as_an_outlier_until_three_in_a_row() {
        // The cart of the test above at 1.0 m, known to about half a millimetre; a tag
        // (1 mm noise) that said three times where the cart was (which arms its gate) says
        // 5 cm off: a normalised innovation of about 0.05² / (1e-6 + P) ≈ 10³, far above
        // the outlier bound 32.8 of three rows. It is refused, the filter left bit for bit;
        // after three refused in a row the gate opens: the next are taken until three are
        // probable again, which arms it again.
        let mut world = cart_world();
        world
            .observe(
                "tag_on_cart",
                ObservationKind::Position,
                "Rail",
                "Cart",
                vec![0.001; 3],
                &["robot"],
            )
            .unwrap();
        drive(&mut world, 0..=10);
        let tag = |t: f64, x: f64| {
            Sample::new(
                t,
                "tag_on_cart",
                Measurement::Position(Vector3::new(x, 0.0, 0.0)),
            )
        };
        let outliers = |w: &World| {
            let blocks = w.filter_blocks("robot").unwrap();
            let cart = blocks
                .iter()
                .find(|b| b.relations.iter().any(|r| r.contains("Cart")));
            cart.unwrap().outliers
        };
        // Where the cart was at 0.97, 0.98, 0.99 s: probable, taken, the third arms the gate.
        for t in [0.97, 0.98, 0.99] {
            world.push_sample("robot", tag(t, t)).unwrap();
        }
        assert_eq!(outliers(&world), 0);
        let before = world.relation_state("robot", "Rail", "Cart").unwrap();
        let (_, p) = &before;
        let nis = 0.05 * 0.05 / (1e-6 + p[(0, 0)]);
        assert!(nis > 500.0, "{nis}");
        world.push_sample("robot", tag(0.991, 0.941)).unwrap();
        assert_eq!(
            world.relation_state("robot", "Rail", "Cart").unwrap(),
            before
        );
        assert_eq!(outliers(&world), 1);
        world.push_sample("robot", tag(0.992, 0.942)).unwrap();
        world.push_sample("robot", tag(0.994, 0.944)).unwrap();
        assert_eq!(
            world.relation_state("robot", "Rail", "Cart").unwrap(),
            before
        );
        assert_eq!(outliers(&world), 3);
        // The fourth: the filter, not the sensor, is taken to be wrong. It is the linear
        // Kalman update of h(x, v) = x − v·lag (lag 1.0 − 0.996 s) on the filter's
        // covariance (an improbable innovation is iterated: on a linear h the same update).
        world.push_sample("robot", tag(0.996, 0.946)).unwrap();
        let (after, _) = world.relation_state("robot", "Rail", "Cart").unwrap();
        assert_eq!(outliers(&world), 3);
        let (mean, p) = &before;
        let lag = 1.0 - 0.996;
        let ph_x = p[(0, 0)] - lag * p[(0, 1)];
        let s = p[(0, 0)] - 2.0 * lag * p[(0, 1)] + lag * lag * p[(1, 1)] + 1e-6;
        let expected = mean[0] + ph_x / s * (0.946 - (mean[0] - mean[1] * lag));
        assert!(mean[0] - after[0] > 1e-3, "{mean} -> {after}");
        assert!(
            (after[0] - expected).abs() < 1e-6,
            "{after} expected {expected}"
        );
        // The gate stays open for the next improbable one (taken, no refusal) ...
        world.push_sample("robot", tag(0.998, 0.948)).unwrap();
        let (taken, _) = world.relation_state("robot", "Rail", "Cart").unwrap();
        assert_eq!(outliers(&world), 3);
        assert!(after[0] - taken[0] > 1e-4, "{after} -> {taken}");
        // The two taken pulled the cart a centimetre or more off the truth: the encoder's
        // next sample (1 mm, armed long ago) is improbable in turn and refused, and so
        // are at most two more in a row; then (its gate open, or the filter's spread grown
        // by process noise) the truth comes back.
        assert!(1.0 - taken[0] > 0.01, "{taken}");
        drive(&mut world, 11..=30);
        let refused = outliers(&world);
        assert!((4..=6).contains(&refused), "{refused}");
        let (back, _) = world.relation_state("robot", "Rail", "Cart").unwrap();
        assert!((back[0] - 3.0).abs() < 0.002, "{back}");
        // Three probable tag samples arm the tag's gate again: the next one off is refused.
        for t in [2.97, 2.98, 2.99] {
            world.push_sample("robot", tag(t, t)).unwrap();
        }
        let armed = world.relation_state("robot", "Rail", "Cart").unwrap();
        world.push_sample("robot", tag(2.995, 2.94)).unwrap();
        assert_eq!(
            world.relation_state("robot", "Rail", "Cart").unwrap(),
            armed
        );
        assert_eq!(outliers(&world), refused + 1);
        // A sensor whose gate was never armed: its first sample, 5 cm off, is taken.
        let mut fresh = cart_world();
        fresh
            .observe(
                "tag_on_cart",
                ObservationKind::Position,
                "Rail",
                "Cart",
                vec![0.001; 3],
                &["robot"],
            )
            .unwrap();
        drive(&mut fresh, 0..=10);
        let (start, _) = fresh.relation_state("robot", "Rail", "Cart").unwrap();
        fresh.push_sample("robot", tag(0.99, 0.94)).unwrap();
        let (pulled, _) = fresh.relation_state("robot", "Rail", "Cart").unwrap();
        assert_eq!(outliers(&fresh), 0);
        assert!(start[0] - pulled[0] > 1e-4, "{start} -> {pulled}");
    }

    #[test]
    fn an_outlier_in_a_joint_update_leaves_the_other_measurements_taken() {
        // Two worlds, the tag's gate armed in both (three probable samples); then at one
        // stamp the encoder says where the cart is and the tag 5 cm off, in one batch: the
        // first world takes that batch, the second the encoder's sample alone. The same
        // state, bit for bit: only the outlier was left out.
        let world = || {
            let mut w = cart_world();
            w.observe(
                "tag_on_cart",
                ObservationKind::Position,
                "Rail",
                "Cart",
                vec![0.001; 3],
                &["robot"],
            )
            .unwrap();
            drive(&mut w, 0..=10);
            for t in [1.01, 1.02, 1.03] {
                let at = Measurement::Position(Vector3::new(t, 0.0, 0.0));
                w.push_sample("robot", Sample::new(t, "tag_on_cart", at))
                    .unwrap();
            }
            w
        };
        let encoder = Sample::new(
            1.05,
            "encoder",
            Measurement::Position(Vector3::new(1.05, 0.0, 0.0)),
        );
        let off = Sample::new(
            1.05,
            "tag_on_cart",
            Measurement::Position(Vector3::new(1.0, 0.0, 0.0)),
        );
        let (mut both, mut alone) = (world(), world());
        both.push_samples("robot", &[encoder.clone(), off]).unwrap();
        alone.push_samples("robot", &[encoder]).unwrap();
        assert_eq!(
            both.relation_state("robot", "Rail", "Cart").unwrap(),
            alone.relation_state("robot", "Rail", "Cart").unwrap()
        );
        let (x, _) = both.relation_state("robot", "Rail", "Cart").unwrap();
        assert!((x[0] - 1.05).abs() < 0.002, "{x}");
        let outliers: Vec<u64> = both
            .filter_blocks("robot")
            .unwrap()
            .iter()
            .map(|b| b.outliers)
            .collect();
        assert_eq!(outliers.iter().sum::<u64>(), 1, "{outliers:?}");
    }

    #[test]
    fn stale_samples_are_refused_and_a_batch_is_all_or_nothing() {
        let mut world = cart_world();
        let s =
            |t: f64, sensor: &str| Sample::new(t, sensor, Measurement::Position(Vector3::zeros()));
        world.push_sample("robot", s(1.0, "encoder")).unwrap();
        assert!(matches!(
            world.push_sample("robot", s(1.0, "encoder")),
            Err(Error::StaleSample { .. })
        ));
        let before = world.relation_state("robot", "Rail", "Cart").unwrap();
        // The second tag sample is stale within the batch: nothing is taken.
        assert!(matches!(
            world.push_samples("robot", &[s(1.5, "encoder"), s(1.2, "tag"), s(1.1, "tag")]),
            Err(Error::StaleSample { .. })
        ));
        assert_eq!(
            world.relation_state("robot", "Rail", "Cart").unwrap(),
            before
        );
        assert!(matches!(
            world.relation_state("robot", "Rail", "Other"),
            Err(Error::NoData { .. })
        ));
        world
            .push_samples("robot", &[s(1.5, "encoder"), s(1.2, "tag")])
            .unwrap();
    }
}

mod model_file {
    use super::*;

    const TEXT: &str = r#"
[model]
systems = ["youbot"]
frames = ["Origin", "Start Position"]

[[model.relations]]
kind = "placement"
from = "Origin"
to = "Start Position"
dof = "planar"
prior_std = [5.0, 5.0, 0.5]
process_noise = [1e-4, 1e-4, 1e-4]
"#;

    #[test]
    fn prior_and_process_noise_are_read_and_wrong_lengths_name_file_line_and_column() {
        let model = worldmodel::parse_model(TEXT, "m.toml").unwrap();
        let id = model
            .relation_between_names("Origin", "Start Position")
            .unwrap();
        let noise = model.relation(id).unwrap().noise_or_default();
        assert_eq!(noise.prior_std, [5.0, 5.0, 0.5]);
        assert_eq!(noise.process_noise, [1e-4, 1e-4, 1e-4]);
        // Only one key given: the other keeps its default.
        let partial = TEXT.replace("process_noise = [1e-4, 1e-4, 1e-4]\n", "");
        let model = worldmodel::parse_model(&partial, "m.toml").unwrap();
        let noise = model.relation(id).unwrap().noise_or_default();
        assert_eq!(noise.process_noise, [1e-3, 1e-3, 1e-3]);
        // Two values for three state variables.
        let wrong = TEXT.replace("[5.0, 5.0, 0.5]", "[5.0, 5.0]");
        let e = worldmodel::parse_model(&wrong, "m.toml").unwrap_err();
        assert_eq!(
            e.to_string(),
            "m.toml:6:1: relation `Origin` -> `Start Position`: covariance of prior_std of relation `Origin` -> `Start Position` (needs 3 positive std devs: x, y, yaw) is not positive definite"
        );
        let negative = TEXT.replace("[5.0, 5.0, 0.5]", "[5.0, -5.0, 0.5]");
        assert!(matches!(
            worldmodel::parse_model(&negative, "m.toml"),
            Err(Error::ModelFile { line: 6, .. })
        ));
    }

    #[test]
    fn noise_per_metre_is_read_absent_is_none_and_a_wrong_length_names_file_and_line() {
        let id = |m: &worldmodel::Model| {
            m.relation_between_names("Origin", "Start Position")
                .unwrap()
        };
        // Absent (the other keys given): no noise per metre.
        let model = worldmodel::parse_model(TEXT, "m.toml").unwrap();
        let noise = model.relation(id(&model)).unwrap().noise_or_default();
        assert!(noise.process_noise_per_m.is_empty());
        // Alone: read, the other keys keep their defaults.
        let alone = TEXT.replace("prior_std = [5.0, 5.0, 0.5]\n", "").replace(
            "process_noise = [1e-4, 1e-4, 1e-4]",
            "process_noise_per_m = [0.002, 0.002, 0.005]",
        );
        let model = worldmodel::parse_model(&alone, "m.toml").unwrap();
        let noise = model.relation(id(&model)).unwrap().noise_or_default();
        assert_eq!(noise.process_noise_per_m, [0.002, 0.002, 0.005]);
        assert_eq!(noise.prior_std, [10.0, 10.0, 1.0]);
        assert_eq!(noise.process_noise, [1e-3, 1e-3, 1e-3]);
        let wrong = alone.replace("[0.002, 0.002, 0.005]", "[0.002, 0.005]");
        let e = worldmodel::parse_model(&wrong, "m.toml").unwrap_err();
        assert!(
            matches!(&e, Error::ModelFile { line: 6, .. })
                && e.to_string().contains("process_noise_per_m"),
            "{e}"
        );
    }
}

mod full_pose {
    use super::*;

    /// A Placement with a prior whose sensor has not reported yet: the UKF answers the prior
    /// (its state's mean, as the other estimators answer it); without a prior, no data.
    #[test]
    fn a_placement_no_sample_has_updated_is_at_its_prior_and_without_one_unknown() {
        let prior = Pose::from_parts(
            Vector3::new(0.4, 0.005, 0.0).into(),
            UnitQuaternion::from_euler_angles(0.0, 1.2, 0.3),
        );
        for with_prior in [true, false] {
            let mut world = World::new();
            world.add_system_with("robot", EstimatorKind::Ukf).unwrap();
            for f in ["Origin", "Camera", "Baton"] {
                world.add_frame(f).unwrap();
            }
            let fixed = RelationKind::Static {
                transform: Pose::translation(1.0, 0.0, 0.5),
            };
            world.add_relation("Origin", "Camera", fixed).unwrap();
            let placement = RelationKind::Placement {
                dof: PlacementDof::Full,
                prior: with_prior.then_some(prior),
            };
            world.add_relation("Origin", "Baton", placement).unwrap();
            world
                .observe(
                    "camera",
                    ObservationKind::Position,
                    "Camera",
                    "Baton",
                    vec![0.01; 3],
                    &["robot"],
                )
                .unwrap();
            let answer = world.pose("robot", "Origin", "Baton");
            if with_prior {
                let p = answer.unwrap();
                assert!((p.translation.vector - prior.translation.vector).norm() < 1e-12);
                assert!(p.rotation.angle_to(&prior.rotation) < 1e-9, "{p}");
            } else {
                assert!(matches!(answer, Err(Error::NoData { .. })), "{answer:?}");
            }
        }
    }

    #[test]
    fn a_full_placement_seen_as_a_noisy_pose_converges_to_the_true_rotation_and_position() {
        let mut world = World::new();
        world.add_system_with("robot", EstimatorKind::Ukf).unwrap();
        for f in ["Origin", "Camera", "Baton"] {
            world.add_frame(f).unwrap();
        }
        let origin_from_camera = Pose::from_parts(
            Vector3::new(1.0, -1.0, 2.0).into(),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0),
        );
        world
            .add_relation(
                "Origin",
                "Camera",
                RelationKind::Static {
                    transform: origin_from_camera,
                },
            )
            .unwrap();
        let prior = Pose::from_parts(
            Vector3::new(0.5, 0.5, 0.0).into(),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
        );
        world
            .add_relation(
                "Origin",
                "Baton",
                RelationKind::Placement {
                    dof: PlacementDof::Full,
                    prior: Some(prior),
                },
            )
            .unwrap();
        let std = [0.01, 0.01, 0.01, 0.02, 0.02, 0.02];
        world
            .observe(
                "camera",
                ObservationKind::Pose,
                "Camera",
                "Baton",
                std.to_vec(),
                &["robot"],
            )
            .unwrap();
        // Truth: 0.8 rad about a tilted axis away from the prior's rotation.
        let truth = Pose::from_parts(
            Vector3::new(0.7, 0.2, 0.25).into(),
            UnitQuaternion::from_euler_angles(0.4, 0.3, -0.6),
        );
        let mut noise = Noise(5);
        for k in 0..200 {
            let exact = origin_from_camera.inverse() * truth;
            let perturbation = Pose::from_parts(
                Vector3::new(
                    noise.gaussian(0.01),
                    noise.gaussian(0.01),
                    noise.gaussian(0.01),
                )
                .into(),
                UnitQuaternion::from_scaled_axis(Vector3::new(
                    noise.gaussian(0.02),
                    noise.gaussian(0.02),
                    noise.gaussian(0.02),
                )),
            );
            world
                .push_sample(
                    "robot",
                    Sample::new(
                        0.01 * k as f64,
                        "camera",
                        Measurement::Pose(exact * perturbation),
                    ),
                )
                .unwrap();
        }
        let (pose, covariance) = world
            .pose_with_covariance("robot", "Origin", "Baton")
            .unwrap();
        let position_error = (pose.translation.vector - truth.translation.vector).norm();
        let angle_error = pose.rotation.angle_to(&truth.rotation);
        // 200 samples of 1 cm / 0.02 rad: σ of the mean ≈ 0.7 mm / 1.4 mrad per axis.
        assert!(position_error < 0.004, "position error {position_error}");
        assert!(angle_error < 0.008, "angle error {angle_error}");
        // The covariance says about that much (in the frame of the baton for the position).
        let sigma_x = covariance[(0, 0)].sqrt();
        assert!(sigma_x > 0.0003 && sigma_x < 0.0015, "σx {sigma_x}");
        let sigma_yaw = covariance[(5, 5)].sqrt();
        assert!(sigma_yaw > 0.0006 && sigma_yaw < 0.003, "σ yaw {sigma_yaw}");
        // The state reports the whole rotation as a rotation vector.
        let (state, _) = world.relation_state("robot", "Origin", "Baton").unwrap();
        let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(state[3], state[4], state[5]));
        assert!(rotation.angle_to(&pose.rotation) < 1e-9);
    }
}

mod dynamic {
    use super::*;

    #[test]
    fn a_base_tracked_by_noisy_poses_learns_its_body_velocity() {
        // Vicon sees a marker on the base; no odometry: Origin → youBot is a state with
        // position and velocity, moved by the omni-base motion model.
        let mut world = World::new();
        world.add_system_with("robot", EstimatorKind::Ukf).unwrap();
        for f in ["Origin", "youBot", "Marker"] {
            world.add_frame(f).unwrap();
        }
        world
            .add_relation(
                "Origin",
                "youBot",
                RelationKind::Dynamic {
                    motion: MotionModel::OmniBase,
                },
            )
            .unwrap();
        let youbot_from_marker = Pose::translation(0.1, 0.0, 0.3);
        world
            .add_relation(
                "youBot",
                "Marker",
                RelationKind::Static {
                    transform: youbot_from_marker,
                },
            )
            .unwrap();
        world
            .observe(
                "vicon",
                ObservationKind::Pose,
                "Origin",
                "Marker",
                vec![0.002, 0.002, 0.002, 0.005, 0.005, 0.005],
                &["robot"],
            )
            .unwrap();
        let blocks = world.filter_blocks("robot").unwrap();
        assert_eq!(blocks[0].state_variables.len(), 6);
        // Truth: body velocity (0.3, 0.1) m/s, turning at 0.4 rad/s (an arc).
        let motion = MotionModel::OmniBase;
        let v = [0.3, 0.1, 0.4];
        let mut noise = Noise(9);
        for k in 0..=300 {
            let t = 0.01 * k as f64;
            let q = motion.integrate(&[1.0, 2.0, 0.5], &v, t);
            let marker = motion.transform(&q) * youbot_from_marker;
            let jitter = Pose::translation(
                noise.gaussian(0.002),
                noise.gaussian(0.002),
                noise.gaussian(0.002),
            );
            world
                .push_sample(
                    "robot",
                    Sample::new(t, "vicon", Measurement::Pose(marker * jitter)),
                )
                .unwrap();
        }
        let (state, _) = world.relation_state("robot", "Origin", "youBot").unwrap();
        let q = motion.integrate(&[1.0, 2.0, 0.5], &v, 3.0);
        assert!(
            (state[0] - q[0]).abs() < 0.005 && (state[1] - q[1]).abs() < 0.005,
            "{state}"
        );
        assert!((state[2] - q[2]).abs() < 0.01, "{state}");
        for i in 0..3 {
            assert!((state[3 + i] - v[i]).abs() < 0.05, "velocity {i}: {state}");
        }
        let (_, twist) = world.pose_and_twist("robot", "Origin", "youBot").unwrap();
        let world_velocity = motion.derivative(&q, &v);
        assert!(
            (twist.linear.x - world_velocity[0]).abs() < 0.05,
            "{twist:?}"
        );
        assert!((twist.angular.z - 0.4).abs() < 0.05, "{twist:?}");
    }
}

#[test]
fn the_shipped_handover_model_on_the_ukf_partitions_each_view_as_derived_by_hand() {
    // youbot_a has its odometry and arm encoders (sensor-given), its Vicon and its laser:
    // the laser's path Sensor A → youBot A → Start Position A → Origin → Baton ties the
    // baton to A's start, the Vicon constrains A's start. B's base is seen by Vicon only:
    // its start and its base share one filter; B's joints are sensor-given (B's arm
    // encoders go to both views), B's fingers are seen by nothing.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/handover.toml");
    let model = worldmodel::load_model_file(&path).unwrap();
    let world = World::from_model_with(model, EstimatorKind::Ukf);
    let blocks = world.filter_blocks("youbot_a").unwrap();
    let relations: Vec<Vec<String>> = blocks.iter().map(|b| b.relations.clone()).collect();
    assert_eq!(
        relations[0],
        [
            "placement Origin -> Baton",
            "placement Origin -> Start Position A"
        ]
    );
    assert_eq!(blocks[0].sensors, ["vicon_a", "laser_a"]);
    assert_eq!(
        relations[1],
        [
            "placement Origin -> Start Position B",
            "dynamic Start Position B -> youBot B"
        ]
    );
    assert_eq!(blocks[1].sensors, ["vicon_b"]);
    assert_eq!(blocks[1].state_variables.len(), 9);
    // B's two fingers (its gripper encoder goes to B's view only), seen by nothing in A's.
    assert_eq!(blocks.len(), 4);
    assert!(
        blocks[2..]
            .iter()
            .all(|b| b.sensors.is_empty() && b.relations.len() == 1)
    );
    let text = world.explain("youbot_a").unwrap().to_string();
    assert!(
        text.contains("estimate Start Position A -> youBot A for [dynamic Start Position A -> youBot A] from cycle [observation odometry_a (pose Start Position A -> youBot A)]"),
        "{text}"
    );
    assert!(
        text.contains("estimate youBot B -> Arm B Joint 1 for [dynamic youBot B -> Arm B Joint 1] from cycle [observation arm_b_j1"),
        "{text}"
    );
    assert!(
        text.contains("unresolved dynamic Gripper B -> Finger B 1: filter #"),
        "{text}"
    );
}

mod covariance {
    use super::*;
    use nalgebra::{Matrix3, Matrix6x3};

    #[test]
    fn pose_covariance_along_a_chain_matches_the_hand_derived_first_order_jacobian() {
        let mut world = multilateration_world(&["youbot"]);
        let mut noise = Noise(17);
        for k in 0..=20 {
            let samples = multilateration_samples(0.02 * k as f64, &mut noise);
            world.push_samples("youbot", &samples).unwrap();
        }
        let (state, p) = world
            .relation_state("youbot", "Origin", "Start Position")
            .unwrap();
        let p = Matrix3::from_iterator(p.iter().copied());
        let psi = state[2];
        let (s, c) = psi.sin_cos();
        // Origin → Start Position alone: ξ = [Rᵀ(ψ)·(δx, δy), 0, 0, 0, δψ] in Start Position.
        let mut j_start = Matrix6x3::zeros();
        j_start[(0, 0)] = c;
        j_start[(0, 1)] = s;
        j_start[(1, 0)] = -s;
        j_start[(1, 1)] = c;
        j_start[(5, 2)] = 1.0;
        let (_, cov_start) = world
            .pose_with_covariance("youbot", "Origin", "Start Position")
            .unwrap();
        let expected = j_start * p * j_start.transpose();
        assert!(
            (cov_start - expected).amax() < 1e-9 * expected.amax().max(1e-12),
            "{cov_start} vs {expected}"
        );
        // Origin → youBot = Start · O: ξ_youBot = [R_Oᵀ(δt_s + δθ × t_O), R_Oᵀ δθ].
        let odometry = planar_pose(0.4 * 0.4, -0.4 * 0.4, 0.2 * 0.4);
        let t_o = odometry.translation.vector;
        let r_o = odometry.rotation.to_rotation_matrix();
        let mut j = Matrix6x3::zeros();
        for col in 0..3 {
            let dt_s = Vector3::new(j_start[(0, col)], j_start[(1, col)], 0.0);
            let dtheta = Vector3::new(0.0, 0.0, j_start[(5, col)]);
            let dt = r_o.transpose() * (dt_s + dtheta.cross(&t_o));
            let dr = r_o.transpose() * dtheta;
            for row in 0..3 {
                j[(row, col)] = dt[row];
                j[(row + 3, col)] = dr[row];
            }
        }
        let (_, cov_youbot) = world
            .pose_with_covariance("youbot", "Origin", "youBot")
            .unwrap();
        let expected = j * p * j.transpose();
        assert!(
            (cov_youbot - expected).amax() < 1e-7 * expected.amax(),
            "{cov_youbot} vs {expected}"
        );
        // z, roll and pitch of a planar chain are exact.
        for i in [2, 3, 4] {
            assert!(cov_youbot[(i, i)].abs() < 1e-15);
        }
    }
}

mod consistency {
    use super::*;

    #[test]
    fn average_nees_of_the_start_placement_over_50_seeds_lies_in_the_95_percent_chi2_interval() {
        // Bar-Shalom: with N = 50 runs the average NEES of n = 3 states lies in
        // [χ²₀.₀₂₅(150), χ²₀.₉₇₅(150)] / 50 = [2.36, 3.72] at 95 % for a consistent filter.
        let (runs, steps) = (50, 250);
        let mut nees = vec![0.0; steps + 1];
        for seed in 0..runs {
            let mut world = multilateration_world(&["youbot"]);
            let mut noise = Noise(1000 + seed);
            for (k, sum) in nees.iter_mut().enumerate() {
                let samples = multilateration_samples(0.02 * k as f64, &mut noise);
                world.push_samples("youbot", &samples).unwrap();
                let (mean, covariance) = world
                    .relation_state("youbot", "Origin", "Start Position")
                    .unwrap();
                let error = DVector::from_vec(vec![
                    mean[0] + 2.0,
                    mean[1] - 7.0,
                    worldmodel::yaw_of(&planar_pose(0.0, 0.0, mean[2])),
                ]);
                let information = covariance.try_inverse().unwrap();
                *sum += (error.transpose() * information * &error)[(0, 0)] / runs as f64;
            }
        }
        // After the first second (k > 50).
        let after: Vec<f64> = nees[51..].to_vec();
        let inside = after.iter().filter(|v| (2.36..=3.72).contains(*v)).count();
        let fraction = inside as f64 / after.len() as f64;
        let mean_nees = after.iter().sum::<f64>() / after.len() as f64;
        eprintln!("NEES after 1 s: fraction in [2.36, 3.72] {fraction:.3}, mean {mean_nees:.3}");
        assert!(
            fraction >= 0.9,
            "fraction in bounds {fraction}, mean NEES {mean_nees}"
        );
    }
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn arbitrary_finite_readings_never_give_a_nan_or_a_panic(
            readings in proptest::collection::vec((0.0f64..50.0, -10.0f64..10.0, 0usize..6), 1..60)
        ) {
            let mut world = multilateration_world(&["youbot"]);
            let mut t = 0.0;
            for (value, yaw, which) in readings {
                t += 0.02;
                let sample = match which {
                    0 => Sample::new(t, "odometry", Measurement::Pose(planar_pose(value / 10.0, -value / 10.0, yaw))),
                    5 => Sample::new(t, "compass", Measurement::Yaw(yaw)),
                    i => Sample::new(t, format!("range {i}"), Measurement::Distance(value)),
                };
                match world.push_sample("youbot", sample) {
                    Ok(()) | Err(Error::CovarianceNotPositiveDefinite { .. }) | Err(Error::NonFinite { .. }) => {}
                    Err(e) => prop_assert!(false, "unexpected error {e}"),
                }
                match world.relation_state("youbot", "Origin", "Start Position") {
                    Ok((mean, covariance)) => {
                        prop_assert!(mean.iter().chain(covariance.iter()).all(|v| v.is_finite()));
                        prop_assert!(covariance.clone().cholesky().is_some());
                    }
                    Err(Error::NoData { .. }) => {}
                    Err(e) => prop_assert!(false, "unexpected error {e}"),
                }
            }
        }
    }
}
