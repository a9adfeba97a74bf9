//! Integration tests of the world model: the paper's youBot world (Fig. 4-7), the reactions
//! of Fig. 8 and 9, grasp and handover, bad input, and properties.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use std::collections::BTreeSet;
use std::f64::consts::FRAC_PI_2;

use nalgebra::Vector3;
use worldmodel::{
    Error, EstimatorKind, Measurement, ObservationKind, PlacementDof, Pose, RelationKind, Sample,
    World, load_model_file, parse_model, planar_pose, yaw_of,
};

const TOL: f64 = 1e-9;

#[path = "worldmodel/corners.rs"]
mod corners;
#[path = "worldmodel/late_change.rs"]
mod late_change;

fn youbot_world() -> World {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/youbot_world.toml");
    World::from_model(load_model_file(&path).unwrap())
}

/// Ground truth used for every hand computation below:
/// Start Position at (2, 1) yaw 90° in Origin; youBot at (1, 0) yaw 0 in Start Position, so
/// at (2, 2) yaw 90° in Origin; Tracking Origin at (-1, -1); Marker 0.3 m above the youBot,
/// so at (3, 3, 0.3) yaw 90° in Tracking Origin; Sensor at (0.3, 0, 0.1) on the youBot, so at
/// (2, 2.3, 0.1) yaw 90° in Origin; baton at (2, 3.5) in Origin, so 1.2 m straight ahead of
/// the Sensor: (1.2, 0, 0) in the scan plane.
fn feed_paper_samples(world: &mut World, t: f64) {
    let odometry = Sample::new(t, "odometry", Measurement::Pose(planar_pose(1.0, 0.0, 0.0)));
    let vicon = Sample::new(
        t,
        "vicon",
        Measurement::Pose(Pose::from_parts(
            nalgebra::Translation3::new(3.0, 3.0, 0.3),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2),
        )),
    );
    let laser = Sample::new(
        t,
        "laser",
        Measurement::Position(Vector3::new(1.2, 0.0, 0.0)),
    );
    world.push_sample("youbot", odometry).unwrap();
    world.push_sample("youbot", vicon.clone()).unwrap();
    world.push_sample("youbot", laser).unwrap();
    world.push_sample("observer", vicon).unwrap();
}

fn estimate_set(world: &World, system: &str) -> BTreeSet<(String, String)> {
    world
        .view(system)
        .unwrap()
        .estimates(world.model())
        .into_iter()
        .map(|e| (e.from, e.to))
        .collect()
}

fn set(pairs: &[(&str, &str)]) -> BTreeSet<(String, String)> {
    pairs
        .iter()
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect()
}

fn assert_pose(pose: &Pose, x: f64, y: f64, z: f64, yaw: f64) {
    let t = pose.translation.vector;
    assert!(
        (t - Vector3::new(x, y, z)).norm() < TOL,
        "translation {t:?} != ({x}, {y}, {z})"
    );
    assert!(
        (yaw_of(pose) - yaw).abs() < TOL,
        "yaw {} != {yaw}",
        yaw_of(pose)
    );
    let (roll, pitch, _) = pose.rotation.euler_angles();
    assert!(
        roll.abs() < TOL && pitch.abs() < TOL,
        "tilted: roll {roll} pitch {pitch}"
    );
}

mod paper_world {
    use super::*;

    #[test]
    fn youbot_view_derives_the_three_estimates_of_fig_6() {
        let world = youbot_world();
        assert_eq!(
            estimate_set(&world, "youbot"),
            set(&[
                ("Start Position", "youBot"),
                ("Origin", "Start Position"),
                ("Origin", "Baton")
            ])
        );
        // Origin -> Start Position goes through Tracking Origin, Vicon, Marker and the
        // estimated odometry relation, as the paper describes.
        let view = world.view("youbot").unwrap();
        let start = view
            .estimates(world.model())
            .into_iter()
            .find(|e| e.to == "Start Position")
            .unwrap();
        assert_eq!(start.sensors, vec!["vicon".to_string()]);
        assert_eq!(
            start.uses.len(),
            1,
            "uses the odometry estimate: {:?}",
            start.geometric
        );
    }

    #[test]
    fn observer_view_derives_only_origin_to_youbot_of_fig_7() {
        let world = youbot_world();
        assert_eq!(
            estimate_set(&world, "observer"),
            set(&[("Origin", "youBot")])
        );
        let e = &world.view("observer").unwrap().estimates(world.model())[0];
        assert_eq!(
            e.relations.len(),
            2,
            "shortcuts Origin->Start Position->youBot"
        );
    }

    #[test]
    fn youbot_view_poses_match_hand_computation() {
        let mut world = youbot_world();
        feed_paper_samples(&mut world, 0.0);
        assert_pose(
            &world.pose("youbot", "Start Position", "youBot").unwrap(),
            1.0,
            0.0,
            0.0,
            0.0,
        );
        assert_pose(
            &world.pose("youbot", "Origin", "Start Position").unwrap(),
            2.0,
            1.0,
            0.0,
            FRAC_PI_2,
        );
        // Planar placement: x, y from the cycle; a position observation gives no rotation,
        // so yaw (and z) from the prior: none, so 0 (issue 19: no invented yaw).
        assert_pose(
            &world.pose("youbot", "Origin", "Baton").unwrap(),
            2.0,
            3.5,
            0.0,
            0.0,
        );
        assert_pose(
            &world.pose("youbot", "Origin", "youBot").unwrap(),
            2.0,
            2.0,
            0.0,
            FRAC_PI_2,
        );
    }

    #[test]
    fn observer_view_poses_match_hand_computation() {
        let mut world = youbot_world();
        feed_paper_samples(&mut world, 0.0);
        assert_pose(
            &world.pose("observer", "Origin", "youBot").unwrap(),
            2.0,
            2.0,
            0.0,
            FRAC_PI_2,
        );
        // The observer has no odometry: Origin -> Start Position cannot be estimated.
        let err = world.pose("observer", "Origin", "Baton").unwrap_err();
        assert!(matches!(err, Error::NotEstimable { .. }), "{err}");
    }

    #[test]
    fn explain_names_cycles_and_what_would_close_the_missing_one() {
        let world = youbot_world();
        let explanation = world.explain("observer").unwrap();
        assert_eq!(explanation.estimates.len(), 1);
        let unresolved: Vec<&str> = explanation
            .unresolved
            .iter()
            .map(|u| u.relation.as_str())
            .collect();
        assert_eq!(unresolved, vec!["placement Origin -> Baton"]);
        let reason = &explanation.unresolved[0].reason;
        assert!(
            reason.contains("`Baton`") && reason.contains("Tracking Origin"),
            "{reason}"
        );
        let text = world.explain("youbot").unwrap().to_string();
        assert!(text.contains("observation laser Sensor -> Baton"), "{text}");
    }

    #[test]
    fn twist_of_youbot_follows_from_consecutive_odometry_samples() {
        let mut world = youbot_world();
        feed_paper_samples(&mut world, 0.0);
        // 0.1 s later the youBot moved 0.05 m forward (body x = Start x): 0.5 m/s.
        let odometry = Sample::new(
            0.1,
            "odometry",
            Measurement::Pose(planar_pose(1.05, 0.0, 0.0)),
        );
        world.push_sample("youbot", odometry).unwrap();
        let (_, twist) = world
            .pose_and_twist("youbot", "Start Position", "youBot")
            .unwrap();
        assert!((twist.linear - Vector3::new(0.5, 0.0, 0.0)).norm() < TOL);
        // In Origin (Start yawed 90°) that is +y at 0.5 m/s.
        let (_, twist) = world.pose_and_twist("youbot", "Origin", "youBot").unwrap();
        assert!(
            (twist.linear - Vector3::new(0.0, 0.5, 0.0)).norm() < TOL,
            "{:?}",
            twist.linear
        );
    }
}

/// The youBot world plus a gripper on the youBot, a second robot "youBot B" with its own
/// marker and gripper, all seen by the "youbot" system (one view with every sensor).
fn two_gripper_world() -> World {
    with_grippers(youbot_world())
}

/// `world` (the paper's youBot world) with Gripper A on the youBot and a second youBot B
/// with its Gripper B and Vicon.
fn with_grippers(mut world: World) -> World {
    for f in ["Gripper A", "Start B", "youBot B", "Marker B", "Gripper B"] {
        world.add_frame(f).unwrap();
    }
    let fixed = |x: f64, y: f64, z: f64| RelationKind::Static {
        transform: Pose::translation(x, y, z),
    };
    world
        .add_relation("youBot", "Gripper A", fixed(0.5, 0.0, 0.2))
        .unwrap();
    let planar = RelationKind::Placement {
        dof: PlacementDof::Planar,
        prior: None,
    };
    world.add_relation("Origin", "Start B", planar).unwrap();
    world
        .add_relation(
            "Start B",
            "youBot B",
            RelationKind::Dynamic {
                motion: worldmodel::MotionModel::OmniBase,
            },
        )
        .unwrap();
    world
        .add_relation("youBot B", "Marker B", fixed(0.0, 0.0, 0.3))
        .unwrap();
    world
        .add_relation("youBot B", "Gripper B", fixed(0.5, 0.0, 0.3))
        .unwrap();
    world
        .observe(
            "vicon_b",
            ObservationKind::Pose,
            "Tracking Origin",
            "Marker B",
            vec![1e-3; 6],
            &["youbot"],
        )
        .unwrap();
    world
}

fn full() -> RelationKind {
    RelationKind::Placement {
        dof: PlacementDof::Full,
        prior: None,
    }
}

mod reactions {
    use super::*;

    #[test]
    fn fig8a_added_relation_covered_by_a_geometric_path_gets_an_estimate() {
        let mut world = two_gripper_world();
        feed_paper_samples(&mut world, 0.0);
        world.add_relation("Gripper A", "Baton", full()).unwrap();
        assert!(estimate_set(&world, "youbot").contains(&("Gripper A".into(), "Baton".into())));
        // Gripper A at (0.5, 0, 0.2) on the youBot, the laser point at (1.5, 0, 0.1):
        // the baton is 1.0 m ahead and 0.1 m below the gripper (full placement, no projection).
        assert_pose(
            &world.pose("youbot", "Gripper A", "Baton").unwrap(),
            1.0,
            0.0,
            -0.1,
            0.0,
        );
    }

    #[test]
    fn fig8b_removed_relation_takes_its_estimates_and_only_those() {
        let mut world = two_gripper_world();
        world.add_relation("Gripper A", "Baton", full()).unwrap();
        let before = estimate_set(&world, "youbot");
        world.remove_relation("Origin", "Baton").unwrap();
        let after = estimate_set(&world, "youbot");
        let gone: Vec<_> = before.difference(&after).cloned().collect();
        assert_eq!(gone, vec![("Origin".to_string(), "Baton".to_string())]);
        assert!(after.contains(&("Gripper A".into(), "Baton".into())));
    }

    fn no_odometry_world() -> World {
        let text = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/youbot_world.toml"),
        )
        .unwrap();
        // The same model without the odometry observation.
        let cut = text
            .find("[[model.observations]]\nsensor = \"odometry\"")
            .unwrap();
        let end = cut + text[cut..].find("\n\n").unwrap();
        let edited = format!("{}{}", &text[..cut], &text[end + 2..]);
        World::from_model(parse_model(&edited, "no_odometry.toml").unwrap())
    }

    #[test]
    fn fig9a_added_observation_refines_a_shortcut_into_the_logical_structure() {
        let mut world = no_odometry_world();
        assert_eq!(
            estimate_set(&world, "youbot"),
            set(&[("Origin", "youBot"), ("Origin", "Baton")])
        );
        world
            .observe(
                "odometry",
                ObservationKind::Pose,
                "Start Position",
                "youBot",
                vec![0.01; 6],
                &["youbot"],
            )
            .unwrap();
        assert_eq!(
            estimate_set(&world, "youbot"),
            set(&[
                ("Start Position", "youBot"),
                ("Origin", "Start Position"),
                ("Origin", "Baton")
            ])
        );
    }

    #[test]
    fn fig9b_removed_observation_drops_its_estimates_and_searches_again() {
        let mut world = youbot_world();
        world.remove_observation("odometry").unwrap();
        assert_eq!(
            estimate_set(&world, "youbot"),
            set(&[("Origin", "youBot"), ("Origin", "Baton")])
        );
        // Removing Vicon as well leaves only the laser: nothing reaches Origin any more, but
        // the laser still closes the cycle youBot -> Start -> Origin -> Baton -> Sensor: one
        // shortcut estimate of the baton relative to the robot.
        world.remove_observation("vicon").unwrap();
        assert_eq!(estimate_set(&world, "youbot"), set(&[("youBot", "Baton")]));
        let e = &world.view("youbot").unwrap().estimates(world.model())[0];
        assert_eq!(e.relations.len(), 3);
        assert!(world.explain("youbot").unwrap().unresolved.is_empty());
        assert!(matches!(
            world.pose("youbot", "Origin", "youBot"),
            Err(Error::NotConnected { .. })
        ));
    }

    #[test]
    fn fig9b_removing_vicon_keeps_odometry_and_drops_what_used_vicon() {
        let mut world = youbot_world();
        world.remove_observation("vicon").unwrap();
        // Odometry stays; the laser now gives the baton relative to the start position,
        // shortcutting Start Position -> Origin -> Baton; Origin is out of reach.
        assert_eq!(
            estimate_set(&world, "youbot"),
            set(&[("Start Position", "youBot"), ("Start Position", "Baton")])
        );
        feed_without_vicon(&mut world);
        // Baton (2, 3.5) yaw-less in Origin, Start (2, 1) yaw 90°: in Start it is at (2.5, 0),
        // rotated like the Sensor (yaw 0 relative to Start, since the youBot has yaw 0 there).
        let start_from_baton = world.pose("youbot", "Start Position", "Baton").unwrap();
        assert!((start_from_baton.translation.vector - Vector3::new(2.5, 0.0, 0.1)).norm() < TOL);
        assert!(matches!(
            world.pose("youbot", "Origin", "Baton"),
            Err(Error::NotConnected { .. })
        ));
    }
}

fn feed_without_vicon(world: &mut World) {
    let odometry = Sample::new(
        0.0,
        "odometry",
        Measurement::Pose(planar_pose(1.0, 0.0, 0.0)),
    );
    let laser = Sample::new(
        0.0,
        "laser",
        Measurement::Position(Vector3::new(1.2, 0.0, 0.0)),
    );
    world.push_sample("youbot", odometry).unwrap();
    world.push_sample("youbot", laser).unwrap();
}

mod grasp_and_handover {
    use super::*;

    #[test]
    fn baton_world_pose_follows_pick_up_and_handover() {
        let mut world = two_gripper_world();
        feed_paper_samples(&mut world, 0.0);
        // youBot B: Start B at (2, 5) yaw -90°, B at (0.5, 0) in Start B -> (2, 4.5) yaw -90°;
        // Marker B at (3, 5.5, 0.3) yaw -90° in Tracking Origin.
        let vicon_b = Pose::from_parts(
            nalgebra::Translation3::new(3.0, 5.5, 0.3),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -FRAC_PI_2),
        );
        world
            .push_sample(
                "youbot",
                Sample::new(0.0, "vicon_b", Measurement::Pose(vicon_b)),
            )
            .unwrap();

        // Stage 1: on the floor (no prior: yaw 0, a position gives none).
        assert_pose(
            &world.pose("youbot", "Origin", "Baton").unwrap(),
            2.0,
            3.5,
            0.0,
            0.0,
        );

        // Stage 2: A grasps (the application swaps the placement) and lifts the baton so the
        // laser now sees it 1.0 m ahead: Sensor (2, 2.3) yaw 90° -> baton (2, 3.3, 0.1).
        world.remove_relation("Origin", "Baton").unwrap();
        world.add_relation("Gripper A", "Baton", full()).unwrap();
        let laser = Sample::new(
            0.1,
            "laser",
            Measurement::Position(Vector3::new(1.0, 0.0, 0.0)),
        );
        world.push_sample("youbot", laser).unwrap();
        assert_pose(
            &world.pose("youbot", "Origin", "Baton").unwrap(),
            2.0,
            3.3,
            0.1,
            FRAC_PI_2,
        );
        assert_pose(
            &world.pose("youbot", "Gripper A", "Baton").unwrap(),
            0.8,
            0.0,
            -0.1,
            0.0,
        );

        // Stage 3: B closes, A opens. Gripper B (0.5, 0, 0.3) on youBot B is at (2, 4.0, 0.3)
        // yaw -90°; the baton (2, 3.3, 0.1) is 0.7 m ahead of it and 0.2 m below, unturned
        // in it (no prior; the laser gives no rotation), so yaw -90° in Origin.
        world.add_relation("Gripper B", "Baton", full()).unwrap();
        world.remove_relation("Gripper A", "Baton").unwrap();
        assert!(estimate_set(&world, "youbot").contains(&("Gripper B".into(), "Baton".into())));
        assert!(
            !estimate_set(&world, "youbot")
                .iter()
                .any(|(a, _)| a == "Gripper A")
        );
        assert_pose(
            &world.pose("youbot", "Gripper B", "Baton").unwrap(),
            0.7,
            0.0,
            -0.2,
            0.0,
        );
        assert_pose(
            &world.pose("youbot", "Origin", "Baton").unwrap(),
            2.0,
            3.3,
            0.1,
            -FRAC_PI_2,
        );
    }
}

mod bad_input {
    use super::*;

    /// Everything observable about the world, to check that a failed call changed nothing.
    fn fingerprint(world: &World) -> String {
        let mut out = String::new();
        for (_, r) in world.model().relations() {
            out.push_str(&format!("{:?}\n", r));
        }
        for (_, o) in world.model().observations() {
            out.push_str(&format!("{:?}\n", o));
        }
        for system in world.model().systems() {
            out.push_str(&world.explain(system).unwrap().to_string());
            for a in ["Origin", "youBot", "Baton"] {
                for b in ["Start Position", "Sensor"] {
                    out.push_str(&format!("{:?}\n", world.pose(system, a, b)));
                }
            }
        }
        out
    }

    fn check(
        world: &mut World,
        call: impl FnOnce(&mut World) -> Result<(), Error>,
        expect: impl Fn(&Error) -> bool,
    ) {
        let before = fingerprint(world);
        let err = call(world).expect_err("must fail");
        assert!(expect(&err), "unexpected error: {err}");
        assert_eq!(
            before,
            fingerprint(world),
            "model changed by a failed call ({err})"
        );
    }

    fn world_with_samples() -> World {
        let mut world = youbot_world();
        feed_paper_samples(&mut world, 0.0);
        world
    }

    #[test]
    fn unknown_frame_is_named() {
        let mut w = world_with_samples();
        check(
            &mut w,
            |w| w.add_relation("Origin", "Nowhere", full()).map(|_| ()),
            |e| matches!(e, Error::UnknownFrame { frame } if frame == "Nowhere"),
        );
    }

    #[test]
    fn relation_to_itself_is_refused() {
        let mut w = world_with_samples();
        check(
            &mut w,
            |w| w.add_relation("Baton", "Baton", full()).map(|_| ()),
            |e| matches!(e, Error::SelfRelation { frame } if frame == "Baton"),
        );
    }

    #[test]
    fn duplicate_relation_in_either_direction_is_refused() {
        let mut w = world_with_samples();
        check(
            &mut w,
            |w| w.add_relation("Baton", "Origin", full()).map(|_| ()),
            |e| matches!(e, Error::DuplicateRelation { .. }),
        );
    }

    #[test]
    fn non_finite_transform_is_refused() {
        let mut w = world_with_samples();
        w.add_frame("Extra").unwrap();
        let nan = RelationKind::Static {
            transform: Pose::translation(f64::NAN, 0.0, 0.0),
        };
        check(
            &mut w,
            |w| w.add_relation("youBot", "Extra", nan).map(|_| ()),
            |e| matches!(e, Error::NonFinite { .. }),
        );
        let sample = Sample::new(
            1.0,
            "laser",
            Measurement::Position(Vector3::new(f64::INFINITY, 0.0, 0.0)),
        );
        check(
            &mut w,
            |w| w.push_sample("youbot", sample),
            |e| matches!(e, Error::NonFinite { what } if what.contains("laser")),
        );
    }

    #[test]
    fn unnormalized_rotation_is_refused_beyond_the_documented_tolerance() {
        let mut w = world_with_samples();
        w.add_frame("Extra").unwrap();
        let q =
            nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(1.1, 0.0, 0.0, 0.0));
        let bad = Pose::from_parts(nalgebra::Translation3::identity(), q);
        check(
            &mut w,
            |w| {
                w.add_relation("youBot", "Extra", RelationKind::Static { transform: bad })
                    .map(|_| ())
            },
            |e| matches!(e, Error::RotationNotNormalized { norm, .. } if (*norm - 1.1).abs() < 1e-12),
        );
        let sample = Sample::new(1.0, "vicon", Measurement::Pose(bad));
        check(
            &mut w,
            |w| w.push_sample("youbot", sample),
            |e| matches!(e, Error::RotationNotNormalized { .. }),
        );
        // Within the tolerance (1e-6) it is accepted.
        let q = nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
            1.0 + 5e-7,
            0.0,
            0.0,
            0.0,
        ));
        let ok = Pose::from_parts(nalgebra::Translation3::identity(), q);
        assert!(
            w.add_relation("youBot", "Extra", RelationKind::Static { transform: ok })
                .is_ok()
        );
    }

    #[test]
    fn removing_what_does_not_exist_is_an_error() {
        let mut w = world_with_samples();
        check(
            &mut w,
            |w| w.remove_relation("Marker", "Baton"),
            |e| matches!(e, Error::UnknownRelation { .. }),
        );
        check(
            &mut w,
            |w| w.remove_observation("sonar"),
            |e| matches!(e, Error::UnknownSensor { sensor } if sensor == "sonar"),
        );
    }

    #[test]
    fn stale_and_foreign_samples_are_refused() {
        let mut w = world_with_samples();
        let old = Sample::new(
            0.0,
            "odometry",
            Measurement::Pose(planar_pose(9.0, 0.0, 0.0)),
        );
        check(
            &mut w,
            |w| w.push_sample("youbot", old),
            |e| matches!(e, Error::StaleSample { sensor, .. } if sensor == "odometry"),
        );
        let foreign = Sample::new(
            1.0,
            "odometry",
            Measurement::Pose(planar_pose(9.0, 0.0, 0.0)),
        );
        check(
            &mut w,
            |w| w.push_sample("observer", foreign),
            |e| matches!(e, Error::SensorNotInView { .. }),
        );
        let wrong = Sample::new(1.0, "odometry", Measurement::Distance(1.0));
        check(
            &mut w,
            |w| w.push_sample("youbot", wrong),
            |e| matches!(e, Error::MeasurementMismatch { .. }),
        );
    }

    #[test]
    fn non_positive_definite_noise_is_refused() {
        let mut w = world_with_samples();
        check(
            &mut w,
            |w| {
                w.observe(
                    "sonar",
                    ObservationKind::Distance,
                    "Sensor",
                    "Baton",
                    vec![0.0],
                    &["youbot"],
                )
            },
            |e| matches!(e, Error::CovarianceNotPositiveDefinite { what } if what.contains("sonar")),
        );
        let bad =
            nalgebra::DMatrix::from_row_slice(3, 3, &[1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let sample = Sample::new(
            1.0,
            "laser",
            Measurement::Position(Vector3::new(1.0, 0.0, 0.0)),
        )
        .with_covariance(bad);
        check(
            &mut w,
            |w| w.push_sample("youbot", sample),
            |e| matches!(e, Error::CovarianceNotPositiveDefinite { .. }),
        );
    }

    #[test]
    fn queries_name_both_frames_and_say_why() {
        let mut w = world_with_samples();
        w.add_frame("Island").unwrap();
        let err = w.pose("youbot", "Origin", "Island").unwrap_err();
        assert_eq!(
            err.to_string(),
            "frames `Origin` and `Island` are not connected by geometric relations in view `youbot`"
        );
        let err = w.pose("observer", "Origin", "Baton").unwrap_err();
        let Error::NotEstimable {
            from, to, reason, ..
        } = err
        else {
            panic!("{err}")
        };
        assert_eq!((from.as_str(), to.as_str()), ("Origin", "Baton"));
        assert!(reason.contains("observation between"), "{reason}");
    }

    #[test]
    fn malformed_model_file_names_file_line_and_column() {
        let err = parse_model("[model]\nframes = [\"A\", \"B\"]\n[[model.relations]]\nkind = \"glue\"\nfrom = \"A\"\nto = \"B\"\n", "bad.toml")
            .unwrap_err();
        let Error::ModelFile {
            file,
            line,
            column,
            message,
        } = err
        else {
            panic!()
        };
        assert_eq!((file.as_str(), line, column), ("bad.toml", 4, 8));
        assert!(message.contains("glue"), "{message}");
        let err = parse_model("[model]\nframes = [\"A\", \"A\"]\n", "dup.toml").unwrap_err();
        assert_eq!(
            err.to_string(),
            "dup.toml:2:16: frames: frame `A` exists already"
        );
        let err = parse_model("[model]\nframes = [\"A\", \"B\"]\n[[model.relations]]\nkind = \"static\"\nfrom = \"A\"\nto = \"B\"\ntransform = { quaternion = [0.0, 0.0, 0.0, 2.0] }\n", "q.toml").unwrap_err();
        assert!(
            err.to_string().starts_with("q.toml:3:1:")
                && err.to_string().contains("not normalized"),
            "{err}"
        );
    }
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    const FRAMES: [&str; 12] = [
        "Origin",
        "Tracking Origin",
        "Start Position",
        "youBot",
        "Marker",
        "Sensor",
        "Baton",
        "Gripper A",
        "Start B",
        "youBot B",
        "Marker B",
        "Gripper B",
    ];

    #[derive(Clone, Debug)]
    enum Op {
        AddPlacement(usize, usize, bool),
        RemoveRelation(usize, usize),
        AddObservation(usize, usize, u8),
        RemoveObservation(u8),
        /// A Static (`true`: its transform from the ground truth) or Dynamic (omni base)
        /// Connection.
        AddConnection(usize, usize, bool),
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            (0..12usize, 0..12usize, any::<bool>()).prop_map(|(a, b, p)| Op::AddPlacement(a, b, p)),
            (0..12usize, 0..12usize).prop_map(|(a, b)| Op::RemoveRelation(a, b)),
            (0..12usize, 0..12usize, 0..4u8).prop_map(|(a, b, k)| Op::AddObservation(a, b, k)),
            (0..4u8).prop_map(Op::RemoveObservation),
            (0..12usize, 0..12usize, any::<bool>())
                .prop_map(|(a, b, s)| Op::AddConnection(a, b, s)),
        ]
    }

    fn sensor(k: u8) -> String {
        ["odometry", "vicon", "laser", "vicon_b"][k as usize % 4].to_string()
            + if k >= 4 { "_x" } else { "" }
    }

    fn apply(world: &mut World, op: &Op, t: f64) {
        match *op {
            Op::AddPlacement(a, b, planar) => {
                let dof = if planar {
                    PlacementDof::Planar
                } else {
                    PlacementDof::Full
                };
                let _ = world.add_relation(
                    FRAMES[a],
                    FRAMES[b],
                    RelationKind::Placement { dof, prior: None },
                );
            }
            Op::RemoveRelation(a, b) => {
                let _ = world.remove_relation(FRAMES[a], FRAMES[b]);
            }
            Op::AddObservation(a, b, k) => {
                let name = format!("extra_{a}_{b}_{k}");
                let kind = if k % 2 == 0 {
                    ObservationKind::Pose
                } else {
                    ObservationKind::Position
                };
                let noise = if kind == ObservationKind::Pose {
                    vec![0.01; 6]
                } else {
                    vec![0.01; 3]
                };
                if world
                    .observe(&name, kind, FRAMES[a], FRAMES[b], noise, &["youbot"])
                    .is_ok()
                {
                    let yaw = (a as f64) * 0.3 - (b as f64) * 0.2 + k as f64;
                    let value = if kind == ObservationKind::Pose {
                        Measurement::Pose(Pose::from_parts(
                            nalgebra::Translation3::new(a as f64 * 0.1, b as f64 * -0.2, 0.05),
                            nalgebra::UnitQuaternion::from_euler_angles(0.1, -0.2, yaw),
                        ))
                    } else {
                        Measurement::Position(Vector3::new(0.3 * a as f64, 0.1, -0.2 * b as f64))
                    };
                    world
                        .push_sample("youbot", Sample::new(t, name.as_str(), value))
                        .unwrap();
                }
            }
            Op::RemoveObservation(k) => {
                let _ = world.remove_observation(&sensor(k));
            }
            Op::AddConnection(a, b, fixed) => {
                let kind = if fixed {
                    RelationKind::Static {
                        transform: Pose::translation(0.1 * a as f64, -0.1 * b as f64, 0.0),
                    }
                } else {
                    RelationKind::Dynamic {
                        motion: worldmodel::MotionModel::OmniBase,
                    }
                };
                let _ = world.add_relation(FRAMES[a], FRAMES[b], kind);
            }
        }
    }

    fn check_estimates_are_live(world: &World) -> Result<(), TestCaseError> {
        let model = world.model();
        for view in world.views() {
            let estimates = view.estimates(model);
            let ids: BTreeSet<_> = estimates.iter().map(|e| e.id).collect();
            for e in &estimates {
                for r in e.relations.iter().chain(&e.fixed) {
                    prop_assert!(
                        model.relation(*r).is_some(),
                        "estimate {}->{} uses removed relation",
                        e.from,
                        e.to
                    );
                }
                for s in &e.sensors {
                    prop_assert!(
                        model.observation_of(s).is_ok(),
                        "estimate uses removed sensor {s}"
                    );
                }
                for u in &e.uses {
                    prop_assert!(ids.contains(u), "estimate uses removed estimate");
                }
            }
        }
        Ok(())
    }

    fn close(a: &Pose, b: &Pose) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 1e-9
            && a.rotation.angle_to(&b.rotation) < 1e-9
    }

    /// World poses of the 12 frames, consistent with the fixed transforms of
    /// `two_gripper_world` and the degrees of freedom of its relations (planar start
    /// positions and bases, the baton upright on the floor, unturned: a position observation
    /// carries no rotation, so its Placement keeps the identity of having no prior).
    fn truth_strategy() -> impl Strategy<Value = Vec<Pose>> {
        let planar = || (-5.0..5.0f64, -5.0..5.0f64, -3.0..3.0f64);
        (
            planar(),
            planar(),
            planar(),
            planar(),
            (-5.0..5.0f64, -5.0..5.0f64),
        )
            .prop_map(|(s, r, sb, rb, (bx, by))| {
                let origin = Pose::identity();
                let tracking = Pose::translation(-1.0, -1.0, 0.0);
                let start = planar_pose(s.0, s.1, s.2);
                let youbot = start * planar_pose(r.0, r.1, r.2);
                let marker = youbot * Pose::translation(0.0, 0.0, 0.3);
                let sensor = youbot * Pose::translation(0.3, 0.0, 0.1);
                let baton = Pose::translation(bx, by, 0.0);
                let gripper_a = youbot * Pose::translation(0.5, 0.0, 0.2);
                let start_b = planar_pose(sb.0, sb.1, sb.2);
                let youbot_b = start_b * planar_pose(rb.0, rb.1, rb.2);
                let marker_b = youbot_b * Pose::translation(0.0, 0.0, 0.3);
                let gripper_b = youbot_b * Pose::translation(0.5, 0.0, 0.3);
                vec![
                    origin, tracking, start, youbot, marker, sensor, baton, gripper_a, start_b,
                    youbot_b, marker_b, gripper_b,
                ]
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        #[test]
        fn random_topology_changes_never_leave_an_estimate_on_removed_parts(ops in proptest::collection::vec(op(), 1..25)) {
            let mut world = two_gripper_world();
            feed_paper_samples(&mut world, 0.0);
            world.push_sample("youbot", Sample::new(0.0, "vicon_b", Measurement::Pose(planar_pose(3.0, 5.5, -1.0)))).unwrap();
            for (i, op) in ops.iter().enumerate() {
                apply(&mut world, op, 0.01 * (i + 1) as f64);
                check_estimates_are_live(&world)?;
            }
        }

        /// Algorithm 1 is greedy and an incremental reaction re-examines only the lseqs
        /// through what changed; the result must not depend on the order the model was built
        /// in. Two counterexamples of earlier code (last lines of
        /// `worldmodel.proptest-regressions`, and `regressions` below): a chain of
        /// preemptions among equally good cycles whose rank depended on which estimates
        /// existed, and a gseq search that gave up when the fewest-hop walk with a
        /// non-estimate step repeated a frame. Passes 3000 cases (run with the case count
        /// raised in this file).
        #[test]
        fn incremental_equals_fresh(
            ops in proptest::collection::vec(op(), 1..20),
            truth in truth_strategy(),
            time_aware in any::<bool>(),
        ) {
            check_incremental_against_fresh(&ops, &truth, time_aware, true)?;
        }

        #[test]
        fn incremental_and_fresh_never_disagree(
            ops in proptest::collection::vec(op(), 1..20),
            truth in truth_strategy(),
            time_aware in any::<bool>(),
        ) {
            check_incremental_against_fresh(&ops, &truth, time_aware, false)?;
        }
    }

    /// Builds the two-gripper world by `ops` (samples from `truth`), then a fresh world on the
    /// final model; every pose both answer must agree, and with `exact` the estimates (frames,
    /// lseqs, priors) and which queries succeed must be the same.
    fn check_incremental_against_fresh(
        ops: &[Op],
        truth: &[Pose],
        time_aware: bool,
        exact: bool,
    ) -> Result<(), TestCaseError> {
        {
            let kind = if time_aware {
                EstimatorKind::TimeAware
            } else {
                EstimatorKind::Cycle
            };
            let mut world = two_gripper_world();
            for system in ["youbot", "observer"] {
                world.set_estimator(system, kind).unwrap();
            }
            let rel = |x: usize, y: usize| truth[x].inverse() * truth[y];
            let index = |w: &World, f: worldmodel::FrameId| {
                FRAMES
                    .iter()
                    .position(|n| *n == w.model().frame_name(f))
                    .unwrap()
            };
            // One sample of every observation, from the ground truth.
            let feed = |w: &mut World, t: f64| {
                let observations: Vec<_> =
                    w.model().observations().map(|(_, o)| o.clone()).collect();
                for o in observations {
                    let r = rel(index(w, o.from), index(w, o.to));
                    let value = match o.kind {
                        ObservationKind::Pose => Measurement::Pose(r),
                        _ => Measurement::Position(r.translation.vector),
                    };
                    for system in &o.systems {
                        w.push_sample(system, Sample::new(t, o.sensor.as_str(), value.clone()))
                            .unwrap();
                    }
                }
            };
            feed(&mut world, 0.0);
            for (i, op) in ops.iter().enumerate() {
                let t = 0.01 * (i + 1) as f64;
                // Planar placements and omni bases only where the ground truth is planar: on
                // a truth off their manifold two valid cycles (or equally short query paths)
                // would project differently, and neither answer is wrong.
                let planar_truth = |x: usize, y: usize| {
                    let r = rel(x, y);
                    let (roll, pitch, _) = r.rotation.euler_angles();
                    r.translation.vector.z.abs() < 1e-12
                        && roll.abs() < 1e-12
                        && pitch.abs() < 1e-12
                };
                match *op {
                    Op::AddPlacement(x, y, planar) => {
                        let dof = if planar && planar_truth(x, y) {
                            PlacementDof::Planar
                        } else {
                            PlacementDof::Full
                        };
                        let _ = world.add_relation(
                            FRAMES[x],
                            FRAMES[y],
                            RelationKind::Placement { dof, prior: None },
                        );
                    }
                    Op::AddConnection(x, y, false) if !planar_truth(x, y) => {}
                    Op::AddObservation(x, y, k) => {
                        // Pose or position (k odd), its data from the ground truth below. A
                        // position only of the Baton: elsewhere it would leave a frame's
                        // rotation to whichever path a query or shortcut takes (ARCHITECTURE.md:
                        // a shortcut carries its path's rotation), and two valid answers differ.
                        let name = format!("extra_{x}_{y}_{k}");
                        let (kind, noise) = if k % 2 == 0 || y != 6 {
                            (ObservationKind::Pose, vec![0.01; 6])
                        } else {
                            (ObservationKind::Position, vec![0.01; 3])
                        };
                        let _ =
                            world.observe(&name, kind, FRAMES[x], FRAMES[y], noise, &["youbot"]);
                    }
                    Op::AddConnection(x, y, true) => {
                        // A Static Connection from the ground truth.
                        let transform = rel(x, y);
                        let _ = world.add_relation(
                            FRAMES[x],
                            FRAMES[y],
                            RelationKind::Static { transform },
                        );
                    }
                    _ => apply(&mut world, op, t),
                }
            }
            let mut fresh = World::from_model(world.model().clone());
            feed(&mut world, 1.0);
            feed(&mut fresh, 1.0);
            for system in ["youbot", "observer"] {
                prop_assert_eq!(fresh.view(system).unwrap().estimator_kind(), kind);
                let cycles = |w: &World| {
                    let mut v: Vec<_> = w
                        .view(system)
                        .unwrap()
                        .estimates(w.model())
                        .into_iter()
                        .map(|e| (e.from, e.to, e.logical, e.prior))
                        .collect();
                    v.sort();
                    v
                };
                if exact {
                    prop_assert_eq!(cycles(&world), cycles(&fresh), "view {}", system);
                }
                for a in FRAMES {
                    for b in FRAMES {
                        // The Baton's rotation no sensor gives: each path to it may carry
                        // another (only its position is data; seen from it, the inverse's).
                        let agree = |p: &Pose, q: &Pose| match (a, b) {
                            ("Baton", _) => {
                                (p.inverse().translation.vector - q.inverse().translation.vector)
                                    .norm()
                                    < 1e-9
                            }
                            (_, "Baton") => {
                                (p.translation.vector - q.translation.vector).norm() < 1e-9
                            }
                            _ => close(p, q),
                        };
                        match (world.pose(system, a, b), fresh.pose(system, a, b)) {
                            (Ok(p), Ok(q)) => prop_assert!(
                                agree(&p, &q),
                                "{} {}->{}: {} vs {}",
                                system,
                                a,
                                b,
                                p,
                                q
                            ),
                            (Err(e), Err(f)) => prop_assert!(
                                !exact || std::mem::discriminant(&e) == std::mem::discriminant(&f),
                                "{}: {} vs {}",
                                system,
                                e,
                                f
                            ),
                            (p, q) => {
                                prop_assert!(!exact, "{} {}->{}: {:?} vs {:?}", system, a, b, p, q)
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        #[test]
        fn composition_is_consistent(
            ops in proptest::collection::vec(op(), 0..10),
            truth in truth_strategy(),
            a in 0..12usize, b in 0..12usize, c in 0..12usize,
        ) {
            // Every sample comes from one ground truth, and added placements are full 6-DOF,
            // so every geometric path between two frames must give the same pose.
            let mut world = two_gripper_world();
            let rel = |x: usize, y: usize| truth[x].inverse() * truth[y];
            let feed = |world: &mut World, t: f64| {
                let s = |sensor: &str, value| Sample::new(t, sensor, value);
                world.push_sample("youbot", s("odometry", Measurement::Pose(rel(2, 3)))).unwrap();
                world.push_sample("youbot", s("vicon", Measurement::Pose(rel(1, 4)))).unwrap();
                world.push_sample("youbot", s("vicon_b", Measurement::Pose(rel(1, 10)))).unwrap();
                world.push_sample("youbot", s("laser", Measurement::Position(rel(5, 6).translation.vector))).unwrap();
            };
            feed(&mut world, 0.0);
            for (i, op) in ops.iter().enumerate() {
                let t = 0.01 * (i + 1) as f64;
                match *op {
                    Op::AddPlacement(x, y, _) => {
                        let _ = world.add_relation(FRAMES[x], FRAMES[y], full());
                    }
                    Op::AddConnection(x, y, true) => {
                        let _ = world.add_relation(FRAMES[x], FRAMES[y], RelationKind::Static { transform: rel(x, y) });
                    }
                    // A Dynamic Connection's estimate is projected on its motion model's
                    // manifold, which the random ground truth does not respect.
                    Op::AddConnection(_, _, false) => {}
                    Op::AddObservation(x, y, k) => {
                        let name = format!("extra_{x}_{y}_{k}");
                        if world.observe(&name, ObservationKind::Pose, FRAMES[x], FRAMES[y], vec![0.01; 6], &["youbot"]).is_ok() {
                            world.push_sample("youbot", Sample::new(t, name.as_str(), Measurement::Pose(rel(x, y)))).unwrap();
                        }
                    }
                    _ => apply(&mut world, op, t),
                }
            }
            let pose = |x: usize, y: usize| world.pose("youbot", FRAMES[x], FRAMES[y]);
            // The test can fail even when (a, b, c) answer nothing: a Static Connection the
            // ops left (youBot -> Gripper A) answers with its Fixed Position, the truth.
            if world.model().relation_between_names(FRAMES[3], FRAMES[7]).is_ok() {
                let fixed = pose(3, 7);
                prop_assert!(fixed.is_ok(), "youBot -> Gripper A is fixed, yet: {:?}", fixed);
                prop_assert!(fixed.is_ok_and(|p| close(&p, &rel(3, 7))));
            }
            if let (Ok(ab), Ok(ba)) = (pose(a, b), pose(b, a)) {
                prop_assert!(close(&(ab * ba), &Pose::identity()));
                // No sensor gives the Baton's rotation (a position observation): each
                // estimate at it takes the rotation from its relation's prior (identity
                // without one), so only the Baton's position is the truth's; seen from the
                // Baton (a == 6) that is the other frame's origin's inverse.
                let truth = rel(a, b);
                if a == 6 || b == 6 {
                    let (p, q) = if a == 6 { (ab.inverse(), truth.inverse()) } else { (ab, truth) };
                    prop_assert!((p.translation.vector - q.translation.vector).norm() < 1e-9);
                } else {
                    prop_assert!(close(&ab, &truth), "pose({a},{b}) differs from the ground truth");
                }
            }
            // Through the Baton, two estimates each with their own rotation need not compose.
            if let (false, Ok(ab), Ok(bc), Ok(ac)) = ([a, b, c].contains(&6), pose(a, b), pose(b, c), pose(a, c)) {
                prop_assert!(close(&(ab * bc), &ac), "pose(a,c) != pose(a,b)·pose(b,c)");
            }
        }
    }
}

mod stale_data {
    use super::*;

    /// Hand computation: Tracking Origin sits at (-1, -1) in Origin; Vicon (3, 3, 0.3) at
    /// yaw 90° puts the youBot at (2, 2) facing +y, its Sensor 0.3 m ahead at (2, 2.3), and
    /// a laser reading 1.2 m ahead the baton at (2, 3.5). Odometry (1, 0) at yaw 0 puts the
    /// Start Position at (2, 1), facing +y.
    #[test]
    fn a_dynamic_estimate_on_stale_data_is_unavailable_and_a_placement_keeps_its_fresh_value() {
        let text = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/youbot_world.toml"),
        )
        .unwrap();
        let edited = text
            .replace(
                "noise = [0.01, 0.01, 0.05]\nsystems = [\"youbot\"]",
                "noise = [0.01, 0.01, 0.05]\nsystems = [\"youbot\"]\nmax_age_secs = 0.5",
            )
            .replace(
                "noise = [0.01, 0.01, 0.001, 0.001, 0.001, 0.01]\nsystems = [\"youbot\"]",
                "noise = [0.01, 0.01, 0.001, 0.001, 0.001, 0.01]\nsystems = [\"youbot\"]\nmax_age_secs = 0.5",
            );
        assert_eq!(edited.matches("max_age_secs = 0.5").count(), 2);
        let vicon = |t: f64, y: f64| {
            Sample::new(
                t,
                "vicon",
                Measurement::Pose(Pose::from_parts(
                    nalgebra::Translation3::new(3.0, y, 0.3),
                    nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2),
                )),
            )
        };
        let laser = |t: f64, x: f64| {
            Sample::new(t, "laser", Measurement::Position(Vector3::new(x, 0.0, 0.0)))
        };
        let odometry = |t: f64, x: f64| {
            Sample::new(t, "odometry", Measurement::Pose(planar_pose(x, 0.0, 0.0)))
        };
        for kind in [EstimatorKind::Cycle, EstimatorKind::TimeAware] {
            let mut world = World::from_model(parse_model(&edited, "aged.toml").unwrap());
            world.set_estimator("youbot", kind).unwrap();
            for s in [odometry(0.0, 1.0), vicon(0.0, 3.0), laser(0.0, 1.2)] {
                world.push_sample("youbot", s).unwrap();
            }
            let baton = |world: &World| world.pose("youbot", "Origin", "Baton").unwrap();
            assert_pose(&baton(&world), 2.0, 3.5, 0.0, 0.0);
            // 0.6 s later the youBot has driven 0.5 m towards the baton (odometry and Vicon
            // say so), the laser said nothing: its reading is 0.6 s old. Composed with the
            // new pose it would put the baton 0.5 m too far, at (2, 4); the baton is a
            // Placement (constant): its value from fresh data stays.
            for s in [odometry(0.6, 1.5), vicon(0.6, 3.5)] {
                world.push_sample("youbot", s).unwrap();
            }
            assert_pose(&baton(&world), 2.0, 3.5, 0.0, 0.0);
            // At 1.2 s odometry is silent (0.6 s old): the youBot in its Start Position (a
            // Dynamic Connection) is unavailable, naming odometry; the Start Position (a
            // Placement through Vicon and odometry) keeps (2, 1).
            for s in [vicon(1.2, 3.5), laser(1.2, 0.7)] {
                world.push_sample("youbot", s).unwrap();
            }
            let err = world
                .pose("youbot", "Start Position", "youBot")
                .unwrap_err();
            let (sensor, age_secs, max_age_secs) = match err {
                Error::StaleData {
                    sensor,
                    age_secs,
                    max_age_secs,
                    ..
                }
                | Error::StaleSensor {
                    sensor,
                    age_secs,
                    max_age_secs,
                    ..
                } => (sensor, age_secs, max_age_secs),
                err => panic!("{kind:?}: {err}"),
            };
            assert_eq!(
                (sensor.as_str(), max_age_secs),
                ("odometry", 0.5),
                "{kind:?}"
            );
            assert!((age_secs - 0.6).abs() < 1e-9, "{kind:?}: {age_secs}");
            let start = world.pose("youbot", "Origin", "Start Position").unwrap();
            assert_pose(&start, 2.0, 1.0, 0.0, FRAC_PI_2);
            // The fresh scan (0.7 m ahead of the youBot at (2, 2.5)): the baton where it stands.
            assert_pose(&baton(&world), 2.0, 3.5, 0.0, 0.0);
        }
        // A non-positive limit is refused when the file is read.
        let bad = edited.replace("max_age_secs = 0.5", "max_age_secs = -1.0");
        assert!(matches!(
            parse_model(&bad, "bad.toml"),
            Err(Error::ModelFile { .. })
        ));
    }
}

fn youbot_world_text() -> String {
    std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/youbot_world.toml"),
    )
    .unwrap()
}

/// The paper's youBot world with every view on the time-aware estimator.
fn time_aware_youbot_world() -> World {
    let text =
        youbot_world_text().replacen("[model]\n", "[model]\nestimator = \"time_aware\"\n", 1);
    World::from_model(parse_model(&text, "time_aware.toml").unwrap())
}

fn vicon_pose(x: f64, y: f64, yaw: f64) -> Pose {
    // Marker 0.3 m above the youBot; Tracking Origin at (-1, -1) in Origin.
    Pose::from_parts(
        nalgebra::Translation3::new(x + 1.0, y + 1.0, 0.3),
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// Part 1 of issue 7: Algorithm 1 made exact. Each test failed on the code before.
mod algorithm1_exact {
    use super::*;

    /// The observer view (Vicon only) with a box that has its own Vicon marker.
    fn observer_with_box() -> World {
        let mut world = youbot_world();
        for f in ["Box", "Box Marker"] {
            world.add_frame(f).unwrap();
        }
        world.add_relation("Origin", "Box", full()).unwrap();
        world
            .add_relation(
                "Box",
                "Box Marker",
                RelationKind::Static {
                    transform: Pose::translation(0.0, 0.0, 0.1),
                },
            )
            .unwrap();
        world
            .observe(
                "vicon_box",
                ObservationKind::Pose,
                "Tracking Origin",
                "Box Marker",
                vec![1e-3; 6],
                &["observer"],
            )
            .unwrap();
        world
    }

    #[test]
    fn fig8a_cycle_through_the_markers_is_accepted_though_the_shortest_gseq_is_estimates_only() {
        let mut world = observer_with_box();
        assert_eq!(
            estimate_set(&world, "observer"),
            set(&[("Origin", "youBot"), ("Origin", "Box")])
        );
        // youBot -> Origin -> Box is two estimates: trivial; the Vicon cycle through both
        // markers is not and must be taken.
        world.add_relation("youBot", "Box", full()).unwrap();
        assert!(estimate_set(&world, "observer").contains(&("youBot".into(), "Box".into())));
        let explanation = world.explain("observer").unwrap();
        assert!(
            !explanation
                .unresolved
                .iter()
                .any(|u| u.relation.contains("youBot -> Box")),
            "{explanation}"
        );
        let e = explanation
            .estimates
            .iter()
            .find(|e| e.to == "Box" && e.from == "youBot")
            .unwrap();
        // Not estimates alone: it holds the youBot's Vicon (and Fixed Positions).
        assert!(
            e.sensors.contains(&"vicon".to_string()),
            "{:?}",
            e.geometric
        );
        // youBot at (2, 2) yaw 90°, Box at (3, 1) yaw 0 in Origin: hand computation gives the
        // box at (-1, -1) yaw -90° in the youBot frame.
        world
            .push_sample(
                "observer",
                Sample::new(
                    0.0,
                    "vicon",
                    Measurement::Pose(vicon_pose(2.0, 2.0, FRAC_PI_2)),
                ),
            )
            .unwrap();
        let box_marker = Pose::translation(4.0, 2.0, 0.1);
        world
            .push_sample(
                "observer",
                Sample::new(0.0, "vicon_box", Measurement::Pose(box_marker)),
            )
            .unwrap();
        assert_pose(
            &world.pose("observer", "youBot", "Box").unwrap(),
            -1.0,
            -1.0,
            0.0,
            -FRAC_PI_2,
        );
    }

    fn omni_with_encoder() -> World {
        let mut world = World::new();
        world.add_system("robot").unwrap();
        world.add_frame("Origin").unwrap();
        world.add_frame("Base").unwrap();
        world
            .add_relation(
                "Origin",
                "Base",
                RelationKind::Dynamic {
                    motion: worldmodel::MotionModel::OmniBase,
                },
            )
            .unwrap();
        world
            .observe(
                "encoders",
                ObservationKind::State,
                "Origin",
                "Base",
                vec![0.01; 3],
                &["robot"],
            )
            .unwrap();
        world
    }

    #[test]
    fn state_observation_twist_is_the_parent_frame_rate() {
        for kind in EstimatorKind::ALL {
            let mut world = omni_with_encoder();
            world.set_estimator("robot", kind).unwrap();
            // Driving along parent +x at 1 m/s while turned 90° (sideways for the base).
            let state = |t: f64, x: f64, yaw: f64| {
                Sample::new(t, "encoders", Measurement::State(vec![x, 0.0, yaw]))
            };
            world
                .push_sample("robot", state(0.0, 0.0, FRAC_PI_2))
                .unwrap();
            world
                .push_sample("robot", state(0.1, 0.1, FRAC_PI_2))
                .unwrap();
            let (_, twist) = world.pose_and_twist("robot", "Origin", "Base").unwrap();
            assert!(
                (twist.linear - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-9,
                "{kind}: {:?}",
                twist.linear
            );
            assert!(twist.angular.norm() < 1e-9);
            // Turning across ±π at 2 rad/s: no spike of 2π/dt.
            let pi = std::f64::consts::PI;
            world
                .push_sample("robot", state(0.2, 0.1, pi - 0.01))
                .unwrap();
            world
                .push_sample("robot", state(0.21, 0.1, -pi + 0.01))
                .unwrap();
            let (_, twist) = world.pose_and_twist("robot", "Origin", "Base").unwrap();
            assert!(
                (twist.angular.z - 2.0).abs() < 1e-6,
                "{kind}: {}",
                twist.angular.z
            );
        }
    }

    #[test]
    fn a_position_observation_ends_a_path_and_is_never_passed_through() {
        let mut world = World::new();
        world.add_system("robot").unwrap();
        for f in ["Origin", "Sensor", "Baton", "Handle"] {
            world.add_frame(f).unwrap();
        }
        world
            .add_relation(
                "Origin",
                "Sensor",
                RelationKind::Static {
                    transform: planar_pose(0.0, 0.0, FRAC_PI_2),
                },
            )
            .unwrap();
        world
            .add_relation(
                "Baton",
                "Handle",
                RelationKind::Static {
                    transform: Pose::translation(0.1, 0.0, 0.0),
                },
            )
            .unwrap();
        world.add_relation("Origin", "Handle", full()).unwrap();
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
            .push_sample(
                "robot",
                Sample::new(
                    0.0,
                    "laser",
                    Measurement::Position(Vector3::new(1.0, 0.0, 0.0)),
                ),
            )
            .unwrap();
        // The Handle's position would need the Baton's rotation, which nobody measures.
        assert!(estimate_set(&world, "robot").is_empty());
        assert!(matches!(
            world.pose("robot", "Origin", "Handle"),
            Err(Error::NotEstimable { .. })
        ));
        // Ending at the Baton is fine.
        world.add_relation("Origin", "Baton", full()).unwrap();
        let origin_from_baton = world.pose("robot", "Origin", "Baton").unwrap();
        assert!((origin_from_baton.translation.vector - Vector3::new(0.0, 1.0, 0.0)).norm() < TOL);
        // ... and no query passes through it either.
        assert!(world.pose("robot", "Origin", "Handle").is_err());
    }

    #[test]
    fn planar_placement_takes_z_roll_and_pitch_from_its_prior() {
        let mut world = World::new();
        world.add_system("robot").unwrap();
        for f in ["Origin", "Sensor", "Baton"] {
            world.add_frame(f).unwrap();
        }
        world
            .add_relation(
                "Origin",
                "Sensor",
                RelationKind::Static {
                    transform: Pose::identity(),
                },
            )
            .unwrap();
        let prior = Pose::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 0.3),
            nalgebra::UnitQuaternion::from_euler_angles(0.1, 0.2, 0.0),
        );
        world
            .add_relation(
                "Origin",
                "Baton",
                RelationKind::Placement {
                    dof: PlacementDof::Planar,
                    prior: Some(prior),
                },
            )
            .unwrap();
        world
            .observe(
                "camera",
                ObservationKind::Pose,
                "Sensor",
                "Baton",
                vec![0.01; 6],
                &["robot"],
            )
            .unwrap();
        let seen = Pose::from_parts(
            nalgebra::Translation3::new(1.0, 2.0, 5.0),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7),
        );
        world
            .push_sample("robot", Sample::new(0.0, "camera", Measurement::Pose(seen)))
            .unwrap();
        let p = world.pose("robot", "Origin", "Baton").unwrap();
        assert!((p.translation.vector - Vector3::new(1.0, 2.0, 0.3)).norm() < TOL);
        let (roll, pitch, yaw) = p.rotation.euler_angles();
        assert!(
            (roll - 0.1).abs() < TOL && (pitch - 0.2).abs() < TOL && (yaw - 0.7).abs() < TOL,
            "rpy {roll} {pitch} {yaw}"
        );
        assert!(!world.view("robot").unwrap().estimates(world.model())[0].prior);
    }

    #[test]
    fn a_placement_reachable_only_through_its_prior_gets_the_prior() {
        let text = youbot_world_text().replace(
            "to = \"Baton\"\ndof = \"planar\"",
            "to = \"Baton\"\ndof = \"planar\"\nprior = { translation = [2.0, 3.4, 0.0], rpy = [0.0, 0.0, 0.5] }",
        );
        let mut world = World::from_model(parse_model(&text, "prior.toml").unwrap());
        feed_paper_samples(&mut world, 0.0);
        // The observer has no laser: the prior, marked as such.
        assert_pose(
            &world.pose("observer", "Origin", "Baton").unwrap(),
            2.0,
            3.4,
            0.0,
            0.5,
        );
        let info = world.view("observer").unwrap().estimates(world.model());
        let baton = info.iter().find(|e| e.to == "Baton").unwrap();
        assert!(baton.prior && baton.geometric == vec!["prior".to_string()]);
        let text = world.explain("observer").unwrap().to_string();
        assert!(
            text.contains("Origin -> Baton") && text.contains("prior"),
            "{text}"
        );
        assert!(world.explain("observer").unwrap().unresolved.is_empty());
        // The youBot's laser closes a cycle: the measurement wins over the prior's position;
        // the yaw stays the prior's (a position gives none).
        let info = world.view("youbot").unwrap().estimates(world.model());
        assert!(!info.iter().find(|e| e.to == "Baton").unwrap().prior);
        assert_pose(
            &world.pose("youbot", "Origin", "Baton").unwrap(),
            2.0,
            3.5,
            0.0,
            0.5,
        );
        // Removing the laser falls back to the prior, adding it back restores the cycle.
        world.remove_observation("laser").unwrap();
        assert!(world.pose("youbot", "Origin", "Baton").is_ok());
        let info = world.view("youbot").unwrap().estimates(world.model());
        assert!(info.iter().find(|e| e.to == "Baton").unwrap().prior);
    }

    #[test]
    fn estimate_ids_are_never_reused() {
        let mut world = youbot_world();
        let ids = |w: &World| -> Vec<u32> {
            w.view("youbot")
                .unwrap()
                .estimates(w.model())
                .iter()
                .map(|e| e.id.0)
                .collect()
        };
        let mut seen: BTreeSet<u32> = ids(&world).into_iter().collect();
        // An added observation re-derives the view; a removed one searches again.
        for step in 0..3 {
            let before: BTreeSet<u32> = ids(&world).into_iter().collect();
            world
                .observe(
                    &format!("extra{step}"),
                    ObservationKind::Pose,
                    "Origin",
                    "Marker",
                    vec![0.01; 6],
                    &["youbot"],
                )
                .unwrap();
            // Each id is one kept from before the change, or one never handed out.
            let after = ids(&world);
            assert!(
                after.iter().any(|id| !before.contains(id)),
                "the re-derivation made no new estimate"
            );
            for id in after {
                assert!(before.contains(&id) || seen.insert(id), "id {id} reused");
            }
            let before: BTreeSet<u32> = ids(&world).into_iter().collect();
            world.remove_observation(&format!("extra{step}")).unwrap();
            for id in ids(&world) {
                assert!(before.contains(&id) || seen.insert(id), "id {id} reused");
            }
        }
        let max_first = 2;
        assert!(ids(&world).iter().all(|id| *id > max_first));
    }

    #[test]
    fn removing_a_dynamic_connection_drops_what_used_its_state_observation() {
        let mut world = World::new();
        world.add_system("robot").unwrap();
        for f in ["Origin", "Base", "Link", "Tool", "Object"] {
            world.add_frame(f).unwrap();
        }
        let fixed = |x: f64| RelationKind::Static {
            transform: Pose::translation(x, 0.0, 0.0),
        };
        world.add_relation("Origin", "Base", fixed(1.0)).unwrap();
        let joint = worldmodel::MotionModel::Revolute {
            origin: Pose::translation(0.0, 0.0, 0.1),
            axis: Vector3::z_axis(),
        };
        world
            .add_relation("Base", "Link", RelationKind::Dynamic { motion: joint })
            .unwrap();
        world.add_relation("Link", "Tool", fixed(0.5)).unwrap();
        world.add_relation("Origin", "Object", full()).unwrap();
        world
            .observe(
                "encoder",
                ObservationKind::State,
                "Base",
                "Link",
                vec![0.001],
                &["robot"],
            )
            .unwrap();
        world
            .observe(
                "camera",
                ObservationKind::Pose,
                "Tool",
                "Object",
                vec![0.01; 6],
                &["robot"],
            )
            .unwrap();
        assert_eq!(
            estimate_set(&world, "robot"),
            set(&[("Base", "Link"), ("Origin", "Object")])
        );
        world.remove_relation("Base", "Link").unwrap();
        for e in world.view("robot").unwrap().estimates(world.model()) {
            assert!(!e.sensors.contains(&"encoder".to_string()), "{e:?}");
        }
        assert!(matches!(
            world.pose("robot", "Origin", "Object"),
            Err(Error::NotEstimable { .. })
        ));
        // A State observation against its relation's direction is refused.
        world
            .add_relation(
                "Base",
                "Link",
                RelationKind::Dynamic {
                    motion: worldmodel::MotionModel::Revolute {
                        origin: Pose::identity(),
                        axis: Vector3::z_axis(),
                    },
                },
            )
            .unwrap();
        let err = world
            .observe(
                "backwards",
                ObservationKind::State,
                "Link",
                "Base",
                vec![0.001],
                &["robot"],
            )
            .unwrap_err();
        assert!(
            matches!(err, Error::InvalidMotionModel { ref what, .. } if what.contains("backwards")),
            "{err}"
        );
        assert!(world.model().observation_of("backwards").is_err());
    }

    #[test]
    fn queries_choose_a_shortest_path_whose_data_are_available() {
        let mut world = World::new();
        world.add_system("robot").unwrap();
        for f in ["O", "M", "N", "Y"] {
            world.add_frame(f).unwrap();
        }
        for (a, b, sensor) in [
            ("O", "M", "s1"),
            ("M", "Y", "s2"),
            ("O", "N", "s3"),
            ("N", "Y", "s4"),
        ] {
            world.add_relation(a, b, full()).unwrap();
            world
                .observe(
                    sensor,
                    ObservationKind::Pose,
                    a,
                    b,
                    vec![0.01; 6],
                    &["robot"],
                )
                .unwrap();
        }
        // Only the path through N has data.
        for sensor in ["s3", "s4"] {
            world
                .push_sample(
                    "robot",
                    Sample::new(
                        0.0,
                        sensor,
                        Measurement::Pose(Pose::translation(1.0, 0.0, 0.0)),
                    ),
                )
                .unwrap();
        }
        let p = world.pose("robot", "O", "Y").unwrap();
        assert!((p.translation.vector - Vector3::new(2.0, 0.0, 0.0)).norm() < TOL);
        // With no path having data, the error names the first missing sensor.
        assert!(matches!(
            world.pose("robot", "M", "Y"),
            Err(Error::NoData { .. })
        ));
    }
}

/// Incremental equals fresh: the two minimal counterexamples the property test found, each
/// with the estimates derived by hand.
mod canonical_derivation {
    use super::*;

    /// The view's estimates as `(from, to, logical relations)`, sorted.
    fn cycles(world: &World, system: &str) -> Vec<(String, String, Vec<String>)> {
        let mut v: Vec<_> = world
            .view(system)
            .unwrap()
            .estimates(world.model())
            .into_iter()
            .map(|e| (e.from, e.to, e.logical))
            .collect();
        v.sort();
        v
    }

    fn names(list: &[(&str, &str, &[&str])]) -> Vec<(String, String, Vec<String>)> {
        let mut v: Vec<_> = list
            .iter()
            .map(|(a, b, l)| {
                (
                    a.to_string(),
                    b.to_string(),
                    l.iter().map(|x| x.to_string()).collect(),
                )
            })
            .collect();
        v.sort();
        v
    }

    /// Three placements among the two grippers and the baton: each pair is joined by base
    /// hops (Gripper B - youBot B - Marker B - vicon_b - Tracking Origin - vicon - Marker -
    /// youBot - Gripper A, and the laser to the baton), so each single placement is its own
    /// cycle, whatever the order. The fresh derivation used to miss `Gripper B -> Baton`: its
    /// fewest-hop walk over the two other estimates and one Fixed Position repeats a frame.
    #[test]
    fn three_placements_among_grippers_and_baton_are_each_estimated() {
        let mut world = two_gripper_world();
        for (a, b) in [
            ("Gripper A", "Baton"),
            ("Gripper B", "Baton"),
            ("Gripper B", "Gripper A"),
        ] {
            world.add_relation(a, b, full()).unwrap();
        }
        let fresh = World::from_model(world.model().clone());
        let expected = names(&[
            ("Gripper A", "Baton", &["placement Gripper A -> Baton"]),
            ("Gripper B", "Baton", &["placement Gripper B -> Baton"]),
            (
                "Gripper B",
                "Gripper A",
                &["placement Gripper B -> Gripper A"],
            ),
            ("Origin", "Baton", &["placement Origin -> Baton"]),
            (
                "Origin",
                "Start Position",
                &["placement Origin -> Start Position"],
            ),
            (
                "Start Position",
                "youBot",
                &["dynamic Start Position -> youBot"],
            ),
            (
                "Origin",
                "youBot B",
                &["placement Origin -> Start B", "dynamic Start B -> youBot B"],
            ),
        ]);
        assert_eq!(cycles(&world, "youbot"), expected);
        assert_eq!(cycles(&fresh, "youbot"), expected);
    }

    /// The observer view (Vicon only) with placements `Sensor -> Baton`, then `Baton ->
    /// Marker`. Three lseqs of two relations reach the baton: Origin..Marker (2 base hops:
    /// Tracking Origin, vicon), Sensor..Marker (2 base hops over the youBot, but its sorted
    /// relation ids are larger) and Origin..Sensor (4 base hops). Origin..Marker ranks first
    /// and takes both of the others' shared relations. Incrementally, Origin..Sensor came
    /// first and looked as short (2 hops over the estimate Origin -> youBot) as the later
    /// Origin..Marker, so it stayed.
    #[test]
    fn equally_long_lseqs_rank_by_base_hops_whatever_the_order() {
        let mut world = two_gripper_world();
        world.add_relation("Sensor", "Baton", full()).unwrap();
        world.add_relation("Baton", "Marker", full()).unwrap();
        let fresh = World::from_model(world.model().clone());
        let expected = names(&[
            (
                "Origin",
                "Marker",
                &["placement Origin -> Baton", "placement Baton -> Marker"],
            ),
            (
                "Origin",
                "youBot",
                &[
                    "placement Origin -> Start Position",
                    "dynamic Start Position -> youBot",
                ],
            ),
        ]);
        assert_eq!(cycles(&world, "observer"), expected);
        assert_eq!(cycles(&fresh, "observer"), expected);
    }
}

/// Part 2 of issue 7: the time-aware estimator (paper §4.2).
mod time_aware {
    use super::*;
    use worldmodel::{Estimator, TimeAwareEstimator};

    /// Truth of the moving youBot: Start Position at (2, 1) yaw 90° in Origin, the youBot at
    /// (1 + v t, 0) yaw 0 in Start, so at (2, 2 + v t) yaw 90° in Origin, v = 1 m/s.
    fn odometry(t: f64) -> Sample {
        Sample::new(
            t,
            "odometry",
            Measurement::Pose(planar_pose(1.0 + t, 0.0, 0.0)),
        )
    }

    fn vicon(t: f64) -> Sample {
        Sample::new(
            t,
            "vicon",
            Measurement::Pose(vicon_pose(2.0, 2.0 + t, FRAC_PI_2)),
        )
    }

    /// The baton stands at (2, 3.5): the Sensor (0.3 ahead of the youBot) sees it 1.2 - t ahead.
    fn laser(t: f64) -> Sample {
        Sample::new(
            t,
            "laser",
            Measurement::Position(Vector3::new(1.2 - t, 0.0, 0.0)),
        )
    }

    /// 100 Hz odometry (on time), 100 Hz Vicon arriving 0.15 s late, 10 Hz laser until
    /// `laser_until`; up to t = 1 s.
    fn drive(world: &mut World, laser_until: f64) {
        for k in 0..=100u32 {
            let t = k as f64 * 0.01;
            world.push_sample("youbot", odometry(t)).unwrap();
            if k >= 15 {
                let stamp = (k - 15) as f64 * 0.01;
                world.push_sample("youbot", vicon(stamp)).unwrap();
                world.push_sample("observer", vicon(stamp)).unwrap();
            }
            if k.is_multiple_of(10) && t <= laser_until + 1e-9 {
                world.push_sample("youbot", laser(t)).unwrap();
            }
        }
    }

    fn distance(p: &Pose, x: f64, y: f64) -> f64 {
        (p.translation.vector.xy() - nalgebra::Vector2::new(x, y)).norm()
    }

    #[test]
    fn late_vicon_no_longer_cancels_the_odometry() {
        let mut cycle = youbot_world();
        let mut time_aware = time_aware_youbot_world();
        drive(&mut cycle, 0.5);
        drive(&mut time_aware, 0.5);
        assert_eq!(
            time_aware.view("youbot").unwrap().estimator_kind(),
            EstimatorKind::TimeAware
        );
        assert_eq!(time_aware.view("youbot").unwrap().present_secs(), Some(1.0));
        // At t = 1 the youBot is at (2, 3). The cycle estimator gives the latest (0.15 s old)
        // Vicon pose; the time-aware one takes Start Position from Vicon and odometry of the
        // same time, then the odometry of now.
        let c = cycle.pose("youbot", "Origin", "youBot").unwrap();
        let t = time_aware.pose("youbot", "Origin", "youBot").unwrap();
        assert!((distance(&c, 2.0, 3.0) - 0.15).abs() < 1e-9, "cycle {c}");
        assert!(distance(&t, 2.0, 3.0) < 1e-9, "time-aware {t}");
        assert_pose(&t, 2.0, 3.0, 0.0, FRAC_PI_2);
        let (_, twist) = time_aware
            .pose_and_twist("youbot", "Origin", "youBot")
            .unwrap();
        assert!((twist.linear - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-9);
        // The laser stopped at 0.5 s: the baton (a Placement) is held where it was seen;
        // the cycle estimator puts the 0.5 s scan on the robot of the latest Vicon pose
        // (0.85 s), 0.35 m further on.
        let b = time_aware.pose("youbot", "Origin", "Baton").unwrap();
        assert!(distance(&b, 2.0, 3.5) < 1e-9, "time-aware baton {b}");
        let b = cycle.pose("youbot", "Origin", "Baton").unwrap();
        assert!(
            (distance(&b, 2.0, 3.5) - 0.35).abs() < 1e-9,
            "cycle baton {b}"
        );
        // The observer (Vicon only, Fig. 7) is at its own present time 0.85 s; at 1 s the
        // Dynamic estimate is extrapolated with constant velocity.
        assert_eq!(
            time_aware.view("observer").unwrap().present_secs(),
            Some(0.85)
        );
        let o = time_aware.pose("observer", "Origin", "youBot").unwrap();
        assert!(distance(&o, 2.0, 2.85) < 1e-9, "{o}");
        let o = time_aware
            .pose_at("observer", "Origin", "youBot", 1.0)
            .unwrap();
        assert!(distance(&o, 2.0, 3.0) < 1e-9, "{o}");
    }

    #[test]
    fn pose_at_interpolates_samples_taken_out_of_order() {
        let mut world = time_aware_youbot_world();
        let turn = |t: f64| {
            Sample::new(
                t,
                "vicon",
                Measurement::Pose(vicon_pose(10.0 * t, 0.0, 10.0 * t)),
            )
        };
        world.push_sample("observer", turn(0.04)).unwrap();
        world.push_sample("observer", turn(0.0)).unwrap();
        let p = world.pose_at("observer", "Origin", "youBot", 0.02).unwrap();
        assert_pose(&p, 0.2, 0.0, 0.0, 0.2);
        let (_, twist) = world
            .pose_and_twist_at("observer", "Origin", "youBot", 0.01)
            .unwrap();
        assert!((twist.angular.z - 10.0).abs() < 1e-9);
        // The cycle estimator refuses the late one.
        let mut cycle = youbot_world();
        cycle.push_sample("observer", turn(0.04)).unwrap();
        assert!(matches!(
            cycle.push_sample("observer", turn(0.0)),
            Err(Error::StaleSample { .. })
        ));
        assert!(matches!(
            cycle.pose_at("observer", "Origin", "youBot", 0.04),
            Err(Error::TimeQueryUnsupported { ref system, ref estimator }) if system == "observer" && estimator == "cycle"
        ));
    }

    #[test]
    fn extrapolation_stops_at_max_age_naming_the_sensor_and_its_last_sample() {
        let text = youbot_world_text()
            .replacen("[model]\n", "[model]\nestimator = \"time_aware\"\n", 1)
            .replace(
                "systems = [\"youbot\", \"observer\"]\n\n",
                "systems = [\"youbot\", \"observer\"]\nmax_age_secs = 0.5\n\n",
            );
        let mut world = World::from_model(parse_model(&text, "aged.toml").unwrap());
        for k in 0..=10 {
            world
                .push_sample("observer", vicon(k as f64 * 0.1))
                .unwrap();
        }
        let p = world.pose_at("observer", "Origin", "youBot", 1.4).unwrap();
        assert!(distance(&p, 2.0, 3.4) < 1e-9, "{p}");
        let err = world
            .pose_at("observer", "Origin", "youBot", 1.6)
            .unwrap_err();
        let Error::StaleSensor {
            sensor,
            last_sample_secs,
            t_secs,
            max_age_secs,
            ..
        } = err
        else {
            panic!("{err}")
        };
        assert_eq!(sensor, "vicon");
        assert!((last_sample_secs - 1.0).abs() < 1e-12);
        assert_eq!((t_secs, max_age_secs), (1.6, 0.5));
        // Outside the window or too far ahead: typed refusals.
        assert!(matches!(
            world.pose_at("observer", "Origin", "youBot", 0.5),
            Err(Error::QueryTimeOutOfRange { .. })
        ));
        assert!(matches!(
            world.pose_at("observer", "Origin", "youBot", f64::NAN),
            Err(Error::QueryTimeOutOfRange { .. })
        ));
        assert!(matches!(
            world.pose_at("observer", "Origin", "youBot", 2.5),
            Err(Error::QueryTimeOutOfRange { .. })
        ));
    }

    #[test]
    fn a_query_at_a_past_time_uses_the_topology_valid_then() {
        let mut world = two_gripper_world();
        world
            .set_estimator("youbot", EstimatorKind::TimeAware)
            .unwrap();
        let feed = |world: &mut World, k: usize, grasped: bool| {
            let t = k as f64 * 0.01;
            world.push_sample("youbot", odometry(t)).unwrap();
            world.push_sample("youbot", vicon(t)).unwrap();
            if k.is_multiple_of(10) {
                // Held in the gripper, the baton keeps its place in the scan (0.2 m ahead).
                let ahead = if grasped { 0.2 } else { 1.2 - t };
                let sample = Sample::new(
                    t,
                    "laser",
                    Measurement::Position(Vector3::new(ahead, 0.0, 0.0)),
                );
                world.push_sample("youbot", sample).unwrap();
            }
        };
        for k in 0..=100 {
            feed(&mut world, k, false);
        }
        // Grasp at t = 1 s, the youBot at (2, 3), the baton 0.5 m ahead of it.
        world.remove_relation("Origin", "Baton").unwrap();
        world.add_relation("Gripper A", "Baton", full()).unwrap();
        for k in 101..=120 {
            feed(&mut world, k, true);
        }
        // Before the grasp the baton stood on the floor at (2, 3.5) ...
        let before = world.pose_at("youbot", "Origin", "Baton", 0.95).unwrap();
        assert!(distance(&before, 2.0, 3.5) < 1e-9, "{before}");
        // ... after it, it rides 0.5 m ahead of the youBot at (2, 2 + t).
        let after = world.pose_at("youbot", "Origin", "Baton", 1.15).unwrap();
        assert!(distance(&after, 2.0, 3.65) < 1e-9, "{after}");
        let now = world.pose("youbot", "Origin", "Baton").unwrap();
        assert!(distance(&now, 2.0, 3.7) < 1e-9, "{now}");
        // Relative to the gripper: 5 cm ahead at 0.95 s (on the floor, the gripper closing
        // in), in the gripper after; no blend of the two.
        let g = world.pose_at("youbot", "Gripper A", "Baton", 0.95).unwrap();
        assert!((g.translation.vector.x - 0.05).abs() < 1e-9, "{g}");
        let g = world.pose_at("youbot", "Gripper A", "Baton", 1.05).unwrap();
        assert!(g.translation.vector.xy().norm() < 1e-9, "{g}");
    }

    /// A baton grasped after the laser lost it (its last scan 0.5 s before the grasp, older
    /// than the 0.35 s window at the grasp): no snapshot of the new Placement has data at
    /// one time. With a prior (the grasp pose the application commanded: 5 cm ahead of the
    /// gripper) the baton is there; without one it is unknown, not made up.
    #[test]
    fn a_grasped_baton_no_scan_has_corrected_is_at_the_grasp_prior() {
        // The laser's data go stale after 0.3 s (as in the handover files).
        let text = youbot_world_text().replace(
            "noise = [0.01, 0.01, 0.05]\nsystems = [\"youbot\"]",
            "noise = [0.01, 0.01, 0.05]\nsystems = [\"youbot\"]\nmax_age_secs = 0.3",
        );
        assert!(text.contains("max_age_secs = 0.3"));
        for prior in [Some(Pose::translation(0.05, 0.0, 0.0)), None] {
            let model = parse_model(&text, "aged.toml").unwrap();
            let mut world = with_grippers(World::from_model(model));
            world
                .set_estimator("youbot", EstimatorKind::TimeAware)
                .unwrap();
            let feed = |world: &mut World, k: u32| {
                let t = f64::from(k) * 0.01;
                world.push_sample("youbot", odometry(t)).unwrap();
                world.push_sample("youbot", vicon(t)).unwrap();
                if k.is_multiple_of(10) && k <= 50 {
                    world.push_sample("youbot", laser(t)).unwrap();
                }
            };
            for k in 0..=100 {
                feed(&mut world, k);
            }
            // The baton on the floor keeps its last value from the scans: (2, 3.5).
            let standing = world.pose("youbot", "Origin", "Baton").unwrap();
            assert!(distance(&standing, 2.0, 3.5) < 1e-9, "{standing}");
            world.remove_relation("Origin", "Baton").unwrap();
            let kind = RelationKind::Placement {
                dof: PlacementDof::Full,
                prior,
            };
            world.add_relation("Gripper A", "Baton", kind).unwrap();
            for k in 101..=120 {
                feed(&mut world, k);
            }
            // At 1.2 s the youBot is at (2, 3.2) facing +y, Gripper A 0.5 m ahead at (2, 3.7).
            let baton = world.pose("youbot", "Origin", "Baton");
            match prior {
                Some(_) => {
                    let b = baton.unwrap();
                    assert!(distance(&b, 2.0, 3.75) < 1e-9, "{b}");
                }
                None => assert!(baton.is_err(), "{baton:?}"),
            }
        }
    }

    fn fingerprint(world: &World) -> String {
        let mut out = world.explain("youbot").unwrap().to_string();
        for t in [0.7, 0.8, 0.9, 1.0] {
            for (a, b) in [
                ("Origin", "youBot"),
                ("Origin", "Baton"),
                ("Start Position", "youBot"),
            ] {
                out.push_str(&format!("{:?}\n", world.pose_at("youbot", a, b, t)));
            }
        }
        out
    }

    #[test]
    fn bad_time_stamps_are_refused_and_nothing_held_is_lost() {
        let mut world = time_aware_youbot_world();
        drive(&mut world, 1.0);
        let before = fingerprint(&world);
        let mut refuse = |sample: Sample, expect: &dyn Fn(&Error) -> bool| {
            let err = world.push_sample("youbot", sample).unwrap_err();
            assert!(expect(&err), "{err}");
            assert_eq!(
                before,
                fingerprint(&world),
                "changed by a refused sample ({err})"
            );
        };
        refuse(
            odometry(f64::NAN),
            &|e| matches!(e, Error::NonFiniteStamp { sensor } if sensor == "odometry"),
        );
        refuse(odometry(f64::INFINITY), &|e| {
            matches!(e, Error::NonFiniteStamp { .. })
        });
        refuse(odometry(0.6), &|e| {
            matches!(e, Error::SampleTooOld { sensor, stamp_secs, oldest_secs }
                if sensor == "odometry" && *stamp_secs == 0.6 && (*oldest_secs - 0.65).abs() < 1e-12)
        });
        refuse(
            odometry(5.0),
            &|e| matches!(e, Error::SampleInFuture { stamp_secs, newest_secs, .. } if *stamp_secs == 5.0 && *newest_secs == 1.0),
        );
        let different = Sample::new(
            0.9,
            "odometry",
            Measurement::Pose(planar_pose(7.0, 0.0, 0.0)),
        );
        refuse(
            different,
            &|e| matches!(e, Error::ConflictingSample { sensor, stamp_secs } if sensor == "odometry" && *stamp_secs == 0.9),
        );
        // The same sample again changes nothing and is no error; a late one inside the
        // window is taken.
        world.push_sample("youbot", odometry(0.9)).unwrap();
        assert_eq!(before, fingerprint(&world));
        world.push_sample("youbot", odometry(0.905)).unwrap();
    }

    /// Regression (handover on the time-aware estimator: B's estimate of Baton→youBot A had
    /// a 2.5–3.5 m/s twist): an observer `B` (odometry at 100 Hz) brakes to a stop at
    /// 0.95 s while its 10 Hz laser tracks a baton rolling at 0.2 m/s along Origin's x. The
    /// estimate's twist used to compose the laser's mean velocity over its last 0.1 s (when
    /// B still moved) with B's velocity at the snapshot time (at rest): a relative velocity
    /// nothing had, −0.5 m/s off, which the extrapolation to the present turned into a
    /// 2.5 cm offset. Hand computation: the baton is at 2 + 0.2 t, its twist 0.2 m/s.
    #[test]
    fn a_braking_observer_gives_a_tracked_object_no_false_twist() {
        let mut world = World::new();
        world
            .add_system_with("b", EstimatorKind::TimeAware)
            .unwrap();
        for f in ["Origin", "B", "Baton"] {
            world.add_frame(f).unwrap();
        }
        let omni = || RelationKind::Dynamic {
            motion: worldmodel::MotionModel::OmniBase,
        };
        world.add_relation("Origin", "B", omni()).unwrap();
        world.add_relation("Origin", "Baton", omni()).unwrap();
        world
            .observe(
                "odo",
                ObservationKind::Pose,
                "Origin",
                "B",
                vec![0.01; 6],
                &["b"],
            )
            .unwrap();
        world
            .observe(
                "laser",
                ObservationKind::Position,
                "B",
                "Baton",
                vec![0.01; 3],
                &["b"],
            )
            .unwrap();
        let b_x = |t: f64| t.min(0.95);
        let baton_x = |t: f64| 2.0 + 0.2 * t;
        for k in 0..=105u32 {
            let t = f64::from(k) * 0.01;
            let odo = Measurement::Pose(planar_pose(b_x(t), 0.0, 0.0));
            world.push_sample("b", Sample::new(t, "odo", odo)).unwrap();
            if k.is_multiple_of(10) {
                let seen = Measurement::Position(Vector3::new(baton_x(t) - b_x(t), 0.0, 0.0));
                world
                    .push_sample("b", Sample::new(t, "laser", seen))
                    .unwrap();
            }
        }
        // Present time 1.05 s; the newest consistent snapshot is the laser's at 1.0 s.
        let (pose, twist) = world.pose_and_twist("b", "Origin", "Baton").unwrap();
        assert!(
            (twist.linear - Vector3::new(0.2, 0.0, 0.0)).norm() < 1e-9,
            "false twist {:?}",
            twist.linear
        );
        assert!(twist.angular.norm() < 1e-9, "{:?}", twist.angular);
        assert!(
            (pose.translation.vector - Vector3::new(baton_x(1.05), 0.0, 0.0)).norm() < 1e-9,
            "{pose}"
        );
        // At the snapshot time itself, the same twist.
        let (_, twist) = world
            .pose_and_twist_at("b", "Origin", "Baton", 1.0)
            .unwrap();
        assert!((twist.linear - Vector3::new(0.2, 0.0, 0.0)).norm() < 1e-9);
    }

    #[test]
    fn ten_minutes_at_100_hz_hold_a_bounded_number_of_samples() {
        let world = youbot_world();
        let model = world.model();
        let mut estimator = TimeAwareEstimator::new(model, "youbot");
        let window = estimator.config().window_secs;
        let bound = (window * 100.0).ceil() as usize + 3;
        let mut most = 0;
        for k in 0..60_000u32 {
            let t = f64::from(k) * 0.01;
            let sample = Sample::new(t, "odometry", Measurement::Pose(planar_pose(t, 0.0, 0.0)));
            estimator.on_sample(model, &sample).unwrap();
            most = most.max(estimator.samples_held(model, "odometry").unwrap());
        }
        assert!(most <= bound, "held {most} samples, bound {bound}");
        assert!(most >= 30, "the window must hold its 0.35 s: {most}");
    }

    #[test]
    fn the_model_file_chooses_the_estimator_per_system() {
        let text = youbot_world_text().replacen(
            "[model]\n",
            "[model]\nestimator = \"time_aware\"\nestimators = { observer = \"cycle\" }\ntime_aware = { window_secs = 0.5 }\n",
            1,
        );
        let model = parse_model(&text, "choice.toml").unwrap();
        assert_eq!(model.estimator_of("youbot"), EstimatorKind::TimeAware);
        assert_eq!(model.estimator_of("observer"), EstimatorKind::Cycle);
        assert_eq!(model.time_aware_config().window_secs, 0.5);
        let mut world = World::from_model(model);
        assert_eq!(
            world.view("youbot").unwrap().estimator_kind(),
            EstimatorKind::TimeAware
        );
        assert_eq!(
            world.view("observer").unwrap().estimator_kind(),
            EstimatorKind::Cycle
        );
        world
            .set_estimator("observer", EstimatorKind::TimeAware)
            .unwrap();
        assert_eq!(
            world.view("observer").unwrap().estimator_kind(),
            EstimatorKind::TimeAware
        );
        assert_eq!(
            world.model().estimator_of("observer"),
            EstimatorKind::TimeAware
        );
        assert!(matches!(
            world.set_estimator("nobody", EstimatorKind::Cycle),
            Err(Error::UnknownSystem { .. })
        ));
        // Unknown kinds and systems name the file, line and column.
        let bad = youbot_world_text().replacen("[model]\n", "[model]\nestimator = \"kalman\"\n", 1);
        let err = parse_model(&bad, "bad.toml").unwrap_err();
        assert!(
            err.to_string().starts_with("bad.toml:8:13:") && err.to_string().contains("kalman"),
            "{err}"
        );
        let bad = youbot_world_text().replacen(
            "[model]\n",
            "[model]\nestimators = { robot9 = \"cycle\" }\n",
            1,
        );
        let err = parse_model(&bad, "bad.toml").unwrap_err();
        assert!(
            err.to_string().starts_with("bad.toml:8:") && err.to_string().contains("robot9"),
            "{err}"
        );
        let bad = youbot_world_text().replacen(
            "[model]\n",
            "[model]\ntime_aware = { window_secs = -1.0 }\n",
            1,
        );
        let err = parse_model(&bad, "bad.toml").unwrap_err();
        assert!(
            err.to_string().starts_with("bad.toml:8:") && err.to_string().contains("window_secs"),
            "{err}"
        );
        assert_eq!(
            "time-aware".parse::<EstimatorKind>().unwrap(),
            EstimatorKind::TimeAware
        );
        assert!(matches!(
            "ukf?".parse::<EstimatorKind>(),
            Err(Error::UnknownEstimator { .. })
        ));
    }
}

/// Found in the handover on the time-aware estimator: the receiver's laser lost the baton,
/// saw it again seconds later, and the estimate through that laser was answered from the
/// snapshot of its last consistent time (the laser's new sample had no Vicon partner yet, the
/// old ones had left the window) and extrapolated at constant velocity over the whole gap:
/// tens of metres. `check_age` looked only at the laser's newest sample, not at the data used.
mod snapshot_age {
    use super::*;

    /// A robot standing at the Origin (Vicon), a baton moving on an unobserved Dynamic
    /// Connection, seen by the robot's laser (max age 0.5 s).
    const MODEL: &str = r#"
[model]
estimator = "time_aware"
systems = ["robot"]
frames = ["Origin", "Tracking Origin", "Robot", "Marker", "Sensor", "Baton"]

[[model.relations]]
kind = "static"
from = "Origin"
to = "Tracking Origin"
transform = { translation = [-1.0, -1.0, 0.0] }

[[model.relations]]
kind = "dynamic"
from = "Origin"
to = "Robot"
motion = "omni_base"

[[model.relations]]
kind = "static"
from = "Robot"
to = "Marker"
transform = { translation = [0.0, 0.0, 0.3] }

[[model.relations]]
kind = "static"
from = "Robot"
to = "Sensor"
transform = { translation = [0.3, 0.0, 0.1] }

[[model.relations]]
kind = "dynamic"
from = "Origin"
to = "Baton"
motion = "omni_base"

[[model.observations]]
sensor = "vicon"
kind = "pose"
from = "Tracking Origin"
to = "Marker"
noise = [0.0005, 0.0005, 0.0005, 0.001, 0.001, 0.001]
systems = ["robot"]

[[model.observations]]
sensor = "laser"
kind = "position"
from = "Sensor"
to = "Baton"
noise = [0.01, 0.01, 0.05]
systems = ["robot"]
max_age_secs = 0.5
"#;

    /// The baton moves along Origin x at 1 m/s from (1, 0) until 0.5 s, then stands at (1.5, 0).
    fn baton_x(t: f64) -> f64 {
        1.0 + t.min(0.5)
    }

    fn laser(t: f64) -> Sample {
        let x = baton_x(t) - 0.3;
        Sample::new(
            t,
            "laser",
            Measurement::Position(Vector3::new(x, 0.0, -0.1)),
        )
    }

    /// Vicon at 100 Hz, 0.15 s late, up to `until`; laser at 10 Hz up to 0.5 s, then one scan
    /// at `until` after a gap.
    fn run(until: f64) -> World {
        let mut world = World::from_model(parse_model(MODEL, "snapshot_age.toml").unwrap());
        let steps = (until * 100.0).round() as u32;
        for k in 0..=steps {
            let t = k as f64 * 0.01;
            if k >= 15 {
                let stamp = (k - 15) as f64 * 0.01;
                let vicon =
                    Sample::new(stamp, "vicon", Measurement::Pose(vicon_pose(0.0, 0.0, 0.0)));
                world.push_sample("robot", vicon).unwrap();
            }
            if (k.is_multiple_of(10) && t <= 0.5 + 1e-9) || (until > 1.0 && k == steps) {
                world.push_sample("robot", laser(t)).unwrap();
            }
        }
        world
    }

    #[test]
    fn baton_seen_again_after_a_gap_is_not_extrapolated_over_the_gap() {
        // Within the max age, constant velocity from the last consistent snapshot: the present
        // time is the newest Vicon stamp 0.75 s, the snapshot the 0.5 s scan with the Vicon of
        // then; the baton stopped at 0.5 s, so the extrapolation at 1 m/s overshoots by
        // 0.75 - 0.5 = 0.25 m to x = 1.75 (hand computation; nothing says it stopped).
        let world = run(0.9);
        let b = world.pose("robot", "Origin", "Baton").unwrap();
        assert!(
            (b.translation.vector - Vector3::new(1.75, 0.0, 0.0)).norm() < 1e-6,
            "{b}"
        );
        // After a 4.5 s gap the laser sees it again at 5 s, but the Vicon of 5 s comes at
        // 5.15 s: the newest snapshot with both is 0.5 s, 4.5 s old. Answering it (the old
        // code: held from 0.5 s and extrapolated 4.5 s to x = 6.0, 4.5 m off) uses laser
        // data 9 times older than its max age: a typed error naming the laser.
        let world = run(5.0);
        match world.pose("robot", "Origin", "Baton") {
            Err(Error::StaleSensor {
                sensor,
                last_sample_secs,
                age_secs,
                max_age_secs,
                ..
            }) => {
                assert_eq!(sensor, "laser");
                assert!((last_sample_secs - 0.5).abs() < 1e-9, "{last_sample_secs}");
                assert!((age_secs - 4.5).abs() < 1e-9, "{age_secs}");
                assert_eq!(max_age_secs, 0.5);
            }
            other => panic!("expected the laser to be stale, got {other:?}"),
        }
        // Once the Vicon of 5 s arrives, the new scan is used: the baton where it stands.
        let mut world = run(5.0);
        for k in 486..=500u32 {
            let stamp = k as f64 * 0.01;
            let vicon = Sample::new(stamp, "vicon", Measurement::Pose(vicon_pose(0.0, 0.0, 0.0)));
            world.push_sample("robot", vicon).unwrap();
        }
        let b = world.pose("robot", "Origin", "Baton").unwrap();
        assert!(
            (b.translation.vector.xy() - nalgebra::Vector2::new(1.5, 0.0)).norm() < 1e-6,
            "{b}"
        );
    }
}
