//! Issue 19: the five corners where the estimators answered wrongly or differently, each
//! with a hand-computed case.
//!
//! 1. A loop-closing Placement on the UKF (paper §4.1 Fig. 8(a), §4.3).
//! 2. `max_age_secs` on the UKF.
//! 3. A position observation sets no orientation (cycle and time-aware).
//! 4. A past epoch of the time-aware estimator keeps when its Placement was added.
//! 5. The UKF's planar Placement keeps its prior's roll and pitch.

use super::*;
use nalgebra::UnitQuaternion;
use worldmodel::{MotionModel, Observation};

const KINDS: [EstimatorKind; 3] = [
    EstimatorKind::Cycle,
    EstimatorKind::TimeAware,
    EstimatorKind::Ukf,
];

fn world_with(kind: EstimatorKind, frames: &[&str]) -> World {
    let mut world = World::new();
    world.add_system_with("robot", kind).unwrap();
    for f in frames {
        world.add_frame(f).unwrap();
    }
    world
}

fn fixed(pose: Pose) -> RelationKind {
    RelationKind::Static { transform: pose }
}

fn laser(t: f64, x: f64, y: f64, z: f64) -> Sample {
    Sample::new(t, "laser", Measurement::Position(Vector3::new(x, y, z)))
}

fn position_std(covariance: &nalgebra::Matrix6<f64>) -> f64 {
    covariance[(0, 0)].max(covariance[(1, 1)]).sqrt()
}

/// Case (1): Static Origin→Sensor = identity, Static Origin→Gripper = (1, 0, 0), planar
/// Placement Origin→Baton with a prior, a laser on Sensor→Baton reading (2, 0, 0) twenty
/// times (σ 1 cm). The baton stands at (2, 0, 0) with σ = 1 cm/√20 = 2.236 mm (the 10 m
/// prior std and the 1 mm/√s random walk over 0.19 s change that by < 0.05 mm).
fn grasp_case(gripper_first: bool) -> World {
    let mut world = world_with(
        EstimatorKind::Ukf,
        &["Origin", "Sensor", "Gripper", "Baton"],
    );
    world
        .add_relation("Origin", "Sensor", fixed(Pose::identity()))
        .unwrap();
    world
        .add_relation("Origin", "Gripper", fixed(Pose::translation(1.0, 0.0, 0.0)))
        .unwrap();
    let placed = RelationKind::Placement {
        dof: PlacementDof::Planar,
        prior: Some(planar_pose(1.9, 0.1, 0.0)),
    };
    if gripper_first {
        world.add_relation("Gripper", "Baton", full()).unwrap();
    }
    world.add_relation("Origin", "Baton", placed).unwrap();
    world
        .observe(
            "laser",
            ObservationKind::Position,
            "Sensor",
            "Baton",
            vec![0.01; 3],
            &["robot"],
        )
        .unwrap();
    for k in 0..20 {
        world
            .push_sample("robot", laser(k as f64 * 0.01, 2.0, 0.0, 0.0))
            .unwrap();
    }
    world
}

#[test]
fn ukf_loop_closing_placement_starts_from_the_composed_estimate() {
    let mut world = grasp_case(false);
    let (baton, cov) = world
        .pose_with_covariance("robot", "Origin", "Baton")
        .unwrap();
    assert!((baton.translation.vector - Vector3::new(2.0, 0.0, 0.0)).norm() < 1e-4);
    let sigma = 0.01 / 20f64.sqrt();
    assert!((position_std(&cov) - sigma).abs() < 5e-5, "{cov}");
    // The grasp: Gripper→Baton closes the loop Origin→Gripper→Baton←Origin.
    world.add_relation("Gripper", "Baton", full()).unwrap();
    // Every relation of the loop is in one filter.
    let blocks = world.filter_blocks("robot").unwrap();
    let loop_block: Vec<_> = blocks
        .iter()
        .filter(|b| b.relations.iter().any(|r| r.contains("Baton")))
        .collect();
    assert_eq!(loop_block.len(), 1, "{blocks:?}");
    assert_eq!(loop_block[0].relations.len(), 2, "{blocks:?}");
    // Gripper_from_Baton = Origin_from_Gripper⁻¹ · Origin_from_Baton = (2 − 1, 0, 0), with
    // the baton's covariance (the gripper is fixed, unrotated).
    let check = |world: &World| {
        let (g, cov) = world
            .pose_with_covariance("robot", "Gripper", "Baton")
            .unwrap();
        assert!(
            (g.translation.vector - Vector3::new(1.0, 0.0, 0.0)).norm() < 0.01,
            "{g}"
        );
        assert!(
            (g.translation.vector - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-4,
            "{g}"
        );
        let std = position_std(&cov);
        assert!(std < 0.02, "{cov}");
        assert!((std - sigma).abs() < 1e-4, "{std} vs {sigma}");
    };
    check(&world);
    world.remove_relation("Origin", "Baton").unwrap();
    check(&world);
    // New scans of the held baton refine it from there, not from a 10 m prior.
    world
        .push_sample("robot", laser(0.2, 2.0, 0.0, 0.0))
        .unwrap();
    check(&world);
}

/// Case (1) with a grasp prior of its own: the planar Gripper→Baton has prior x = 1.1 m,
/// σ 1 cm. Composed from the loop, x_c = 1.0 with the baton's variance σ_c²; the two fuse
/// as two independent Gaussians: x = (x_c/σ_c² + 1.1/σ_p²) / (1/σ_c² + 1/σ_p²),
/// σ² = 1 / (1/σ_c² + 1/σ_p²), and the baton on the floor, fully correlated with it
/// through the loop, moves by the same amount.
#[test]
fn ukf_loop_closing_placement_fuses_its_own_prior_with_the_composition() {
    let mut world = grasp_case(false);
    let (o, cov) = world
        .pose_with_covariance("robot", "Origin", "Baton")
        .unwrap();
    let (x_c, var_c) = (o.translation.vector.x - 1.0, cov[(0, 0)]);
    let var_p = 0.01f64 * 0.01;
    let kind = RelationKind::Placement {
        dof: PlacementDof::Planar,
        prior: Some(planar_pose(1.1, 0.0, 0.0)),
    };
    let noise = worldmodel::RelationNoise {
        prior_std: vec![0.01, 0.01, 0.05],
        ..worldmodel::RelationNoise::default_for(&kind)
    };
    world
        .add_relation_with_noise("Gripper", "Baton", kind, noise)
        .unwrap();
    let var = 1.0 / (1.0 / var_c + 1.0 / var_p);
    let x = var * (x_c / var_c + 1.1 / var_p);
    let (g, cov_g) = world
        .pose_with_covariance("robot", "Gripper", "Baton")
        .unwrap();
    assert!(
        (g.translation.vector.x - x).abs() < 1e-6,
        "{} vs {x}",
        g.translation.vector.x
    );
    assert!(
        (cov_g[(0, 0)] - var).abs() < 1e-3 * var,
        "{} vs {var}",
        cov_g[(0, 0)]
    );
    let o = world.pose("robot", "Origin", "Baton").unwrap();
    assert!((o.translation.vector.x - (1.0 + x)).abs() < 1e-6, "{o}");
}

#[test]
fn ukf_loop_relations_share_one_filter_whatever_the_order_they_were_added() {
    for gripper_first in [false, true] {
        let mut world = grasp_case(gripper_first);
        if !gripper_first {
            world.add_relation("Gripper", "Baton", full()).unwrap();
        }
        let blocks = world.filter_blocks("robot").unwrap();
        assert_eq!(blocks.len(), 1, "{gripper_first}: {blocks:?}");
        let mut relations = blocks[0].relations.clone();
        relations.sort();
        assert_eq!(
            relations,
            vec!["placement Gripper -> Baton", "placement Origin -> Baton"],
            "{gripper_first}"
        );
        // Twenty scans of (2, 0, 0) put the baton there and, through the loop, the
        // placement in the gripper at (1, 0, 0) whichever relation the scan's path takes.
        let g = world.pose("robot", "Gripper", "Baton");
        let o = world.pose("robot", "Origin", "Baton").unwrap();
        assert!((o.translation.vector.x - 2.0).abs() < 1e-4, "{o}");
        if let Ok(g) = g {
            // Answered only if the loop carries the scan to it.
            assert!(
                (g.translation.vector.x - 1.0).abs() < 0.01,
                "{gripper_first}: {g}"
            );
        }
    }
}

/// Case (2): a base on odometry at 1 m/s (x = t) that stops reporting at 0.3 s; a second
/// sensor keeps the view's time going. With `max_age_secs` 0.5 the base is answered at
/// 0.35 s by extrapolation (x = 0.35) and refused at 1.2 s (0.9 s old).
#[test]
fn ukf_refuses_a_sensor_given_relation_past_max_age() {
    for kind in KINDS {
        let mut world = world_with(kind, &["Origin", "Base", "Beacon", "Tag"]);
        world
            .add_relation(
                "Origin",
                "Base",
                RelationKind::Dynamic {
                    motion: MotionModel::OmniBase,
                },
            )
            .unwrap();
        world
            .add_relation("Origin", "Beacon", fixed(Pose::translation(0.0, 1.0, 0.0)))
            .unwrap();
        world.add_relation("Origin", "Tag", full()).unwrap();
        let origin = world.model().frame("Origin").unwrap();
        let base = world.model().frame("Base").unwrap();
        world
            .add_observation(Observation {
                sensor: "odometry".to_string(),
                from: origin,
                to: base,
                kind: ObservationKind::Pose,
                noise_std: vec![0.01; 6],
                systems: vec!["robot".to_string()],
                max_age_secs: Some(0.5),
            })
            .unwrap();
        world
            .observe(
                "uwb",
                ObservationKind::Pose,
                "Beacon",
                "Tag",
                vec![0.01; 6],
                &["robot"],
            )
            .unwrap();
        let uwb = |t: f64| {
            Sample::new(
                t,
                "uwb",
                Measurement::Pose(Pose::translation(1.0, 0.0, 0.0)),
            )
        };
        for k in 0..=3 {
            let t = k as f64 * 0.1;
            world
                .push_sample(
                    "robot",
                    Sample::new(t, "odometry", Measurement::Pose(planar_pose(t, 0.0, 0.0))),
                )
                .unwrap();
            world.push_sample("robot", uwb(t)).unwrap();
        }
        world.push_sample("robot", uwb(0.35)).unwrap();
        if kind != EstimatorKind::Cycle {
            // Cycle: the latest sample (0.3), no extrapolation; the others extrapolate.
            let p = world.pose("robot", "Origin", "Base").unwrap();
            assert!(
                (p.translation.vector.x - 0.35).abs() < 1e-9,
                "{kind:?}: {p}"
            );
        }
        for k in 4..=12 {
            world.push_sample("robot", uwb(k as f64 * 0.1)).unwrap();
        }
        let err = world.pose("robot", "Origin", "Base").unwrap_err();
        match (kind, &err) {
            (
                EstimatorKind::Ukf | EstimatorKind::TimeAware,
                Error::StaleSensor {
                    sensor,
                    last_sample_secs,
                    age_secs,
                    max_age_secs,
                    ..
                },
            ) => {
                assert_eq!(sensor, "odometry");
                assert!((last_sample_secs - 0.3).abs() < 1e-12);
                assert!((age_secs - 0.9).abs() < 1e-9, "{age_secs}");
                assert_eq!(*max_age_secs, 0.5);
            }
            (EstimatorKind::Cycle, Error::StaleData { sensor, .. }) => {
                assert_eq!(sensor, "odometry");
            }
            _ => panic!("{kind:?}: {err}"),
        }
        // The tag, on fresh data, is still answered: (0, 1) + (1, 0).
        let tag = world.pose("robot", "Origin", "Tag").unwrap();
        assert!(
            (tag.translation.vector - Vector3::new(1.0, 1.0, 0.0)).norm() < 1e-4,
            "{kind:?}: {tag}"
        );
    }
}

/// Case (3): Sensor at the origin turned by 90° about z; a planar Placement Origin→Baton
/// with prior (0, 1, 0) yaw `prior_yaw`; the laser reads (1, 0.5, 0): the baton is at
/// R_z(90°)·(1, 0.5, 0) = (−0.5, 1, 0), its yaw the prior's (a position gives none).
#[test]
fn a_position_observation_sets_no_orientation_in_any_estimator() {
    for prior_yaw in [0.0, 0.3] {
        for dof in [PlacementDof::Planar, PlacementDof::Full] {
            for kind in KINDS {
                let mut world = world_with(kind, &["Origin", "Sensor", "Baton"]);
                let sensor = Pose::from_parts(
                    nalgebra::Translation3::identity(),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2),
                );
                world
                    .add_relation("Origin", "Sensor", fixed(sensor))
                    .unwrap();
                let prior = Some(planar_pose(0.0, 1.0, prior_yaw));
                world
                    .add_relation("Origin", "Baton", RelationKind::Placement { dof, prior })
                    .unwrap();
                world
                    .observe(
                        "laser",
                        ObservationKind::Position,
                        "Sensor",
                        "Baton",
                        vec![0.01; 3],
                        &["robot"],
                    )
                    .unwrap();
                world
                    .push_sample("robot", laser(0.0, 1.0, 0.5, 0.0))
                    .unwrap();
                let baton = world.pose("robot", "Origin", "Baton").unwrap();
                let what = format!("{kind:?} {dof:?} prior yaw {prior_yaw}: {baton}");
                // UKF: the 10 m prior std pulls the 1 cm reading by < 1e-5 m.
                assert!(
                    (baton.translation.vector - Vector3::new(-0.5, 1.0, 0.0)).norm() < 1e-5,
                    "{what}"
                );
                assert!((yaw_of(&baton) - prior_yaw).abs() < 1e-9, "{what}");
            }
        }
    }
}

/// Case (4): a baton on the floor scanned at 0 and 0.05 s (2, 0, 0); a grasp at 0.1 s
/// (present time, from a second sensor) puts it in the gripper at (1, 0, 0); the next scan
/// (0.2 s) sees it at the gripper. At 0.15 s no scan of the baton in the gripper exists:
/// refused. After the Placement is removed again (at 0.3 s) the same query is still refused
/// (not answered from the floor scan at 0.05 s), and 0.25 s is still the gripper's scan.
#[test]
fn time_aware_past_epoch_keeps_when_its_placement_was_added() {
    let mut world = world_with(
        EstimatorKind::TimeAware,
        &["Origin", "Sensor", "Gripper", "Baton", "Tag"],
    );
    world
        .add_relation("Origin", "Sensor", fixed(Pose::identity()))
        .unwrap();
    world
        .add_relation("Origin", "Gripper", fixed(Pose::translation(1.0, 0.0, 0.0)))
        .unwrap();
    world.add_relation("Origin", "Baton", full()).unwrap();
    world.add_relation("Origin", "Tag", full()).unwrap();
    for (sensor, to) in [("laser", "Baton"), ("uwb", "Tag")] {
        world
            .observe(
                sensor,
                ObservationKind::Position,
                if sensor == "laser" {
                    "Sensor"
                } else {
                    "Origin"
                },
                to,
                vec![0.01; 3],
                &["robot"],
            )
            .unwrap();
    }
    let uwb = |t: f64| Sample::new(t, "uwb", Measurement::Position(Vector3::new(0.0, 3.0, 0.0)));
    for k in 0..=6 {
        let t = k as f64 * 0.05;
        if k <= 1 {
            world.push_sample("robot", laser(t, 2.0, 0.0, 0.0)).unwrap();
        }
        if k == 4 {
            world.push_sample("robot", laser(t, 1.0, 0.0, 0.0)).unwrap();
        }
        world.push_sample("robot", uwb(t)).unwrap();
        if k == 2 {
            world.remove_relation("Origin", "Baton").unwrap();
            world.add_relation("Gripper", "Baton", full()).unwrap();
        }
    }
    let at = |world: &World, t: f64| world.pose_at("robot", "Gripper", "Baton", t);
    assert!(at(&world, 0.15).is_err(), "{:?}", at(&world, 0.15));
    let g = at(&world, 0.25).unwrap();
    assert!(g.translation.vector.norm() < 1e-9, "{g}");
    // The baton is put down again.
    world.remove_relation("Gripper", "Baton").unwrap();
    world.add_relation("Origin", "Baton", full()).unwrap();
    world.push_sample("robot", uwb(0.35)).unwrap();
    let refused = at(&world, 0.15);
    assert!(
        refused.is_err(),
        "answered from the floor scan: {refused:?}"
    );
    let g = at(&world, 0.25).unwrap();
    assert!(g.translation.vector.norm() < 1e-9, "{g}");
}

/// Case (5): a planar Placement with prior z 0.2, roll 0.1, pitch −0.2, yaw 0.3 and a
/// position observation of it: every estimator keeps the prior's z, roll and pitch (and,
/// a position giving no rotation, its yaw); x, y from the reading (1, 2).
#[test]
fn planar_placement_keeps_its_priors_roll_and_pitch_in_every_estimator() {
    let rotation = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3);
    let prior = Pose::from_parts(nalgebra::Translation3::new(0.5, 0.5, 0.2), rotation);
    for kind in KINDS {
        let mut world = world_with(kind, &["Origin", "Plate"]);
        world
            .add_relation(
                "Origin",
                "Plate",
                RelationKind::Placement {
                    dof: PlacementDof::Planar,
                    prior: Some(prior),
                },
            )
            .unwrap();
        world
            .observe(
                "laser",
                ObservationKind::Position,
                "Origin",
                "Plate",
                vec![0.01; 3],
                &["robot"],
            )
            .unwrap();
        world
            .push_sample("robot", laser(0.0, 1.0, 2.0, 0.2))
            .unwrap();
        let plate = world.pose("robot", "Origin", "Plate").unwrap();
        let t = plate.translation.vector;
        assert!(
            (t - Vector3::new(1.0, 2.0, 0.2)).norm() < 1e-5,
            "{kind:?}: {plate}"
        );
        let (roll, pitch, yaw) = plate.rotation.euler_angles();
        assert!((roll - 0.1).abs() < 1e-9, "{kind:?}: roll {roll}");
        assert!((pitch + 0.2).abs() < 1e-9, "{kind:?}: pitch {pitch}");
        assert!((yaw - 0.3).abs() < 1e-9, "{kind:?}: yaw {yaw}");
    }
}

mod cross_estimator {
    use super::*;
    use proptest::prelude::*;

    /// The kind of relation frame `i` hangs from its parent by.
    #[derive(Clone, Copy, Debug)]
    enum Link {
        Static,
        Full,
        Planar,
    }

    fn link() -> impl Strategy<Value = Link> {
        prop_oneof![Just(Link::Static), Just(Link::Full), Just(Link::Planar)]
    }

    /// A random pose; planar (z, roll, pitch zero) for a planar Placement.
    fn pose(planar: bool) -> impl Strategy<Value = Pose> {
        (
            -3.0..3.0f64,
            -3.0..3.0f64,
            -1.0..1.0f64,
            -0.5..0.5f64,
            -0.5..0.5f64,
            -3.0..3.0f64,
        )
            .prop_map(move |(x, y, z, roll, pitch, yaw)| {
                if planar {
                    planar_pose(x, y, yaw)
                } else {
                    Pose::from_parts(
                        nalgebra::Translation3::new(x, y, z),
                        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
                    )
                }
            })
    }

    /// Six frames in a tree: frame `i` hangs from a frame before it by a Static Connection
    /// or a Placement (no prior), its ground-truth transform random (planar for a planar
    /// Placement).
    fn tree() -> impl Strategy<Value = Vec<(usize, Link, Pose)>> {
        (1..6usize)
            .map(|i| {
                (0..i, link(), pose(false), pose(true)).prop_map(|(parent, link, full, planar)| {
                    let truth = if matches!(link, Link::Planar) {
                        planar
                    } else {
                        full
                    };
                    (parent, link, truth)
                })
            })
            .collect::<Vec<_>>()
    }

    fn names(i: usize) -> String {
        format!("F{i}")
    }

    /// The world of `tree` with full-pose observations between the frame pairs `observed`,
    /// each sampled ten times from the ground truth (exact, noise 1 cm / 10 mrad).
    fn build(
        kind: EstimatorKind,
        tree: &[(usize, Link, Pose)],
        observed: &[(usize, usize)],
        world_from: &[Pose],
    ) -> World {
        let frames: Vec<String> = (0..=tree.len()).map(names).collect();
        let refs: Vec<&str> = frames.iter().map(String::as_str).collect();
        let mut world = world_with(kind, &refs);
        for (k, (parent, link, truth)) in tree.iter().enumerate() {
            let kind = match link {
                Link::Static => fixed(*truth),
                Link::Full => full(),
                Link::Planar => RelationKind::Placement {
                    dof: PlacementDof::Planar,
                    prior: None,
                },
            };
            world
                .add_relation(&frames[*parent], &frames[k + 1], kind)
                .unwrap();
        }
        let mut sensors = Vec::new();
        for (n, &(a, b)) in observed.iter().enumerate() {
            let sensor = format!("s{n}");
            if world
                .observe(
                    &sensor,
                    ObservationKind::Pose,
                    &frames[a],
                    &frames[b],
                    vec![0.01; 6],
                    &["robot"],
                )
                .is_ok()
            {
                sensors.push((sensor, world_from[a].inverse() * world_from[b]));
            }
        }
        for step in 0..10 {
            let t = step as f64 * 0.1;
            let batch: Vec<Sample> = sensors
                .iter()
                .map(|(s, v)| Sample::new(t, s.as_str(), Measurement::Pose(*v)))
                .collect();
            world.push_samples("robot", &batch).unwrap();
        }
        world
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

        /// Random trees of Static Connections and Placements, random full-pose observations
        /// from one ground truth, each across one Placement: wherever the cycle estimator
        /// answers (the truth, 1e-9), the time-aware one answers the same (1e-9: the same
        /// cycles on the same samples) and the UKF the same within 3 cm and 10 mrad (the
        /// sensor's 3σ) after ten samples. Not tighter: the UKF's first update across its
        /// 10 m / 1 rad prior leaves a chord bias of up to ≈ 3σ of the sensor (a planar
        /// placement seen backwards, yaw 0.78: 3.4 cm after one sample) that its gate
        /// (`zᵀR⁻¹z ≤ m + 4√(2m)`) does not iterate away; later samples average it out as
        /// ≈ 1/n (1.1 cm, 3.3 mm, 1 mm after 3, 10, 30 samples on that case; 1000 cases
        /// passed at this tolerance, not at 1 cm).
        #[test]
        fn three_estimators_agree_on_full_observations(
            tree in tree(),
            observed in proptest::collection::vec((0..6usize, 0..6usize), 1..4),
        ) {
            let mut world_from = vec![Pose::identity()];
            for (parent, _, truth) in &tree {
                let p = world_from[*parent] * truth;
                world_from.push(p);
            }
            // Where all three can: each observation's path holds one Placement (the cycle
            // estimator cannot split a composition of several either, and the UKF's mean of
            // such a split is only as good as its 10 m / 1 rad priors allow).
            let up = |mut f: usize| {
                let mut links = Vec::new();
                while f > 0 {
                    links.push(f);
                    f = tree[f - 1].0;
                }
                links
            };
            let placements_between = |a: usize, b: usize| {
                let (ua, ub) = (up(a), up(b));
                ua.iter()
                    .filter(|f| !ub.contains(f))
                    .chain(ub.iter().filter(|f| !ua.contains(f)))
                    .filter(|f| !matches!(tree[**f - 1].1, Link::Static))
                    .count()
            };
            let observed: Vec<(usize, usize)> = observed
                .into_iter()
                .filter(|(a, b)| a != b && placements_between(*a, *b) == 1)
                .collect();
            let worlds: Vec<World> = KINDS
                .iter()
                .map(|k| build(*k, &tree, &observed, &world_from))
                .collect();
            for a in 0..6 {
                for b in 0..6 {
                    let (fa, fb) = (names(a), names(b));
                    let Ok(cycle) = worlds[0].pose("robot", &fa, &fb) else {
                        continue;
                    };
                    let truth = world_from[a].inverse() * world_from[b];
                    let err = |p: &Pose| {
                        (
                            (p.translation.vector - cycle.translation.vector).norm(),
                            p.rotation.angle_to(&cycle.rotation),
                        )
                    };
                    let (dt, dr) = err(&truth);
                    prop_assert!(dt < 1e-9 && dr < 1e-9, "cycle {fa}->{fb}: {cycle} vs truth {truth}");
                    let time_aware = worlds[1].pose("robot", &fa, &fb);
                    prop_assert!(time_aware.is_ok(), "time-aware {fa}->{fb}: {time_aware:?}");
                    let (dt, dr) = err(&time_aware.unwrap());
                    prop_assert!(dt < 1e-9 && dr < 1e-9, "time-aware {fa}->{fb}");
                    let ukf = worlds[2].pose("robot", &fa, &fb);
                    prop_assert!(ukf.is_ok(), "ukf {fa}->{fb}: {ukf:?}");
                    let ukf = ukf.unwrap();
                    let (dt, dr) = err(&ukf);
                    prop_assert!(dt < 3e-2 && dr < 1e-2, "ukf {fa}->{fb}: off by {dt} m, {dr} rad");
                }
            }
        }
    }
}

/// Case (2) for a Dynamic Connection the UKF estimates (a base seen by Vicon through its
/// marker, so not sensor-given): its filter would carry it on by its velocity state
/// forever; past the Vicon's `max_age_secs` (0.5 s) it is refused like the others do.
#[test]
fn ukf_refuses_a_dynamic_state_whose_every_sensor_is_stale() {
    let mut world = world_with(
        EstimatorKind::Ukf,
        &["Origin", "Base", "Marker", "Beacon", "Tag"],
    );
    world
        .add_relation(
            "Origin",
            "Base",
            RelationKind::Dynamic {
                motion: MotionModel::OmniBase,
            },
        )
        .unwrap();
    world
        .add_relation("Base", "Marker", fixed(Pose::translation(0.0, 0.0, 0.3)))
        .unwrap();
    world
        .add_relation("Origin", "Beacon", fixed(Pose::identity()))
        .unwrap();
    world.add_relation("Origin", "Tag", full()).unwrap();
    let (origin, marker) = (
        world.model().frame("Origin").unwrap(),
        world.model().frame("Marker").unwrap(),
    );
    world
        .add_observation(Observation {
            sensor: "vicon".to_string(),
            from: origin,
            to: marker,
            kind: ObservationKind::Pose,
            noise_std: vec![0.001; 6],
            systems: vec!["robot".to_string()],
            max_age_secs: Some(0.5),
        })
        .unwrap();
    world
        .observe(
            "uwb",
            ObservationKind::Pose,
            "Beacon",
            "Tag",
            vec![0.01; 6],
            &["robot"],
        )
        .unwrap();
    let uwb = |t: f64| {
        Sample::new(
            t,
            "uwb",
            Measurement::Pose(Pose::translation(1.0, 0.0, 0.0)),
        )
    };
    for k in 0..=3 {
        let t = k as f64 * 0.1;
        let vicon = Sample::new(
            t,
            "vicon",
            Measurement::Pose(Pose::translation(t, 0.0, 0.3)),
        );
        world.push_samples("robot", &[vicon, uwb(t)]).unwrap();
    }
    world.push_sample("robot", uwb(0.7)).unwrap();
    // 0.4 s old: answered (the velocity state carries it on).
    assert!(world.pose("robot", "Origin", "Base").is_ok());
    world.push_sample("robot", uwb(1.2)).unwrap();
    match world.pose("robot", "Origin", "Base") {
        Err(Error::StaleSensor {
            sensor,
            last_sample_secs,
            age_secs,
            max_age_secs,
            ..
        }) => {
            assert_eq!(sensor, "vicon");
            assert!((last_sample_secs - 0.3).abs() < 1e-12);
            assert!((age_secs - 0.9).abs() < 1e-9, "{age_secs}");
            assert_eq!(max_age_secs, 0.5);
        }
        other => panic!("{other:?}"),
    }
    // The Tag, a Placement on fresh data, is answered.
    assert!(world.pose("robot", "Origin", "Tag").is_ok());
}
