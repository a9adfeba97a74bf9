//! Integration tests of the world model: the paper's youBot world (Fig. 4-7), the reactions
//! of Fig. 8 and 9, grasp and handover, bad input, and properties.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use std::collections::BTreeSet;
use std::f64::consts::FRAC_PI_2;

use nalgebra::Vector3;
use worldmodel::{
    Error, Measurement, ObservationKind, PlacementDof, Pose, RelationKind, Sample, World,
    load_model_file, parse_model, planar_pose, yaw_of,
};

const TOL: f64 = 1e-9;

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
    let vicon = Sample::new(t, "vicon", Measurement::Pose(Pose::from_parts(
        nalgebra::Translation3::new(3.0, 3.0, 0.3),
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2),
    )));
    let laser = Sample::new(t, "laser", Measurement::Position(Vector3::new(1.2, 0.0, 0.0)));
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
    pairs.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect()
}

fn assert_pose(pose: &Pose, x: f64, y: f64, z: f64, yaw: f64) {
    let t = pose.translation.vector;
    assert!((t - Vector3::new(x, y, z)).norm() < TOL, "translation {t:?} != ({x}, {y}, {z})");
    assert!((yaw_of(pose) - yaw).abs() < TOL, "yaw {} != {yaw}", yaw_of(pose));
    let (roll, pitch, _) = pose.rotation.euler_angles();
    assert!(roll.abs() < TOL && pitch.abs() < TOL, "tilted: roll {roll} pitch {pitch}");
}

mod paper_world {
    use super::*;

    #[test]
    fn youbot_view_derives_the_three_estimates_of_fig_6() {
        let world = youbot_world();
        assert_eq!(
            estimate_set(&world, "youbot"),
            set(&[("Start Position", "youBot"), ("Origin", "Start Position"), ("Origin", "Baton")])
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
        assert_eq!(start.uses.len(), 1, "uses the odometry estimate: {:?}", start.geometric);
    }

    #[test]
    fn observer_view_derives_only_origin_to_youbot_of_fig_7() {
        let world = youbot_world();
        assert_eq!(estimate_set(&world, "observer"), set(&[("Origin", "youBot")]));
        let e = &world.view("observer").unwrap().estimates(world.model())[0];
        assert_eq!(e.relations.len(), 2, "shortcuts Origin->Start Position->youBot");
    }

    #[test]
    fn youbot_view_poses_match_hand_computation() {
        let mut world = youbot_world();
        feed_paper_samples(&mut world, 0.0);
        assert_pose(&world.pose("youbot", "Start Position", "youBot").unwrap(), 1.0, 0.0, 0.0, 0.0);
        assert_pose(&world.pose("youbot", "Origin", "Start Position").unwrap(), 2.0, 1.0, 0.0, FRAC_PI_2);
        // Planar placement: x, y, yaw from the cycle (yaw of the Sensor, as a position
        // observation gives no rotation), z from the floor.
        assert_pose(&world.pose("youbot", "Origin", "Baton").unwrap(), 2.0, 3.5, 0.0, FRAC_PI_2);
        assert_pose(&world.pose("youbot", "Origin", "youBot").unwrap(), 2.0, 2.0, 0.0, FRAC_PI_2);
    }

    #[test]
    fn observer_view_poses_match_hand_computation() {
        let mut world = youbot_world();
        feed_paper_samples(&mut world, 0.0);
        assert_pose(&world.pose("observer", "Origin", "youBot").unwrap(), 2.0, 2.0, 0.0, FRAC_PI_2);
        // The observer has no odometry: Origin -> Start Position cannot be estimated.
        let err = world.pose("observer", "Origin", "Baton").unwrap_err();
        assert!(matches!(err, Error::NotEstimable { .. }), "{err}");
    }

    #[test]
    fn explain_names_cycles_and_what_would_close_the_missing_one() {
        let world = youbot_world();
        let explanation = world.explain("observer").unwrap();
        assert_eq!(explanation.estimates.len(), 1);
        let unresolved: Vec<&str> = explanation.unresolved.iter().map(|u| u.relation.as_str()).collect();
        assert_eq!(unresolved, vec!["placement Origin -> Baton"]);
        let reason = &explanation.unresolved[0].reason;
        assert!(reason.contains("`Baton`") && reason.contains("Tracking Origin"), "{reason}");
        let text = world.explain("youbot").unwrap().to_string();
        assert!(text.contains("observation laser Sensor -> Baton"), "{text}");
    }

    #[test]
    fn twist_of_youbot_follows_from_consecutive_odometry_samples() {
        let mut world = youbot_world();
        feed_paper_samples(&mut world, 0.0);
        // 0.1 s later the youBot moved 0.05 m forward (body x = Start x): 0.5 m/s.
        let odometry = Sample::new(0.1, "odometry", Measurement::Pose(planar_pose(1.05, 0.0, 0.0)));
        world.push_sample("youbot", odometry).unwrap();
        let (_, twist) = world.pose_and_twist("youbot", "Start Position", "youBot").unwrap();
        assert!((twist.linear - Vector3::new(0.5, 0.0, 0.0)).norm() < TOL);
        // In Origin (Start yawed 90°) that is +y at 0.5 m/s.
        let (_, twist) = world.pose_and_twist("youbot", "Origin", "youBot").unwrap();
        assert!((twist.linear - Vector3::new(0.0, 0.5, 0.0)).norm() < TOL, "{:?}", twist.linear);
    }
}

/// The youBot world plus a gripper on the youBot, a second robot "youBot B" with its own
/// marker and gripper, all seen by the "youbot" system (one view with every sensor).
fn two_gripper_world() -> World {
    let mut world = youbot_world();
    for f in ["Gripper A", "Start B", "youBot B", "Marker B", "Gripper B"] {
        world.add_frame(f).unwrap();
    }
    let fixed = |x: f64, y: f64, z: f64| RelationKind::Static { transform: Pose::translation(x, y, z) };
    world.add_relation("youBot", "Gripper A", fixed(0.5, 0.0, 0.2)).unwrap();
    let planar = RelationKind::Placement { dof: PlacementDof::Planar, prior: None };
    world.add_relation("Origin", "Start B", planar).unwrap();
    world
        .add_relation("Start B", "youBot B", RelationKind::Dynamic { motion: worldmodel::MotionModel::OmniBase })
        .unwrap();
    world.add_relation("youBot B", "Marker B", fixed(0.0, 0.0, 0.3)).unwrap();
    world.add_relation("youBot B", "Gripper B", fixed(0.5, 0.0, 0.3)).unwrap();
    world
        .observe("vicon_b", ObservationKind::Pose, "Tracking Origin", "Marker B", vec![1e-3; 6], &["youbot"])
        .unwrap();
    world
}

fn full() -> RelationKind {
    RelationKind::Placement { dof: PlacementDof::Full, prior: None }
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
        assert_pose(&world.pose("youbot", "Gripper A", "Baton").unwrap(), 1.0, 0.0, -0.1, 0.0);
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
        let cut = text.find("[[model.observations]]\nsensor = \"odometry\"").unwrap();
        let end = cut + text[cut..].find("\n\n").unwrap();
        let edited = format!("{}{}", &text[..cut], &text[end + 2..]);
        World::from_model(parse_model(&edited, "no_odometry.toml").unwrap())
    }

    #[test]
    fn fig9a_added_observation_refines_a_shortcut_into_the_logical_structure() {
        let mut world = no_odometry_world();
        assert_eq!(estimate_set(&world, "youbot"), set(&[("Origin", "youBot"), ("Origin", "Baton")]));
        world
            .observe("odometry", ObservationKind::Pose, "Start Position", "youBot", vec![0.01; 6], &["youbot"])
            .unwrap();
        assert_eq!(
            estimate_set(&world, "youbot"),
            set(&[("Start Position", "youBot"), ("Origin", "Start Position"), ("Origin", "Baton")])
        );
    }

    #[test]
    fn fig9b_removed_observation_drops_its_estimates_and_searches_again() {
        let mut world = youbot_world();
        world.remove_observation("odometry").unwrap();
        assert_eq!(estimate_set(&world, "youbot"), set(&[("Origin", "youBot"), ("Origin", "Baton")]));
        // Removing Vicon as well leaves only the laser: nothing reaches Origin any more, but
        // the laser still closes the cycle youBot -> Start -> Origin -> Baton -> Sensor: one
        // shortcut estimate of the baton relative to the robot.
        world.remove_observation("vicon").unwrap();
        assert_eq!(estimate_set(&world, "youbot"), set(&[("youBot", "Baton")]));
        let e = &world.view("youbot").unwrap().estimates(world.model())[0];
        assert_eq!(e.relations.len(), 3);
        assert!(world.explain("youbot").unwrap().unresolved.is_empty());
        assert!(matches!(world.pose("youbot", "Origin", "youBot"), Err(Error::NotConnected { .. })));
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
        assert!(matches!(world.pose("youbot", "Origin", "Baton"), Err(Error::NotConnected { .. })));
    }
}

fn feed_without_vicon(world: &mut World) {
    let odometry = Sample::new(0.0, "odometry", Measurement::Pose(planar_pose(1.0, 0.0, 0.0)));
    let laser = Sample::new(0.0, "laser", Measurement::Position(Vector3::new(1.2, 0.0, 0.0)));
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
        world.push_sample("youbot", Sample::new(0.0, "vicon_b", Measurement::Pose(vicon_b))).unwrap();

        // Stage 1: on the floor.
        assert_pose(&world.pose("youbot", "Origin", "Baton").unwrap(), 2.0, 3.5, 0.0, FRAC_PI_2);

        // Stage 2: A grasps (the application swaps the placement) and lifts the baton so the
        // laser now sees it 1.0 m ahead: Sensor (2, 2.3) yaw 90° -> baton (2, 3.3, 0.1).
        world.remove_relation("Origin", "Baton").unwrap();
        world.add_relation("Gripper A", "Baton", full()).unwrap();
        let laser = Sample::new(0.1, "laser", Measurement::Position(Vector3::new(1.0, 0.0, 0.0)));
        world.push_sample("youbot", laser).unwrap();
        assert_pose(&world.pose("youbot", "Origin", "Baton").unwrap(), 2.0, 3.3, 0.1, FRAC_PI_2);
        assert_pose(&world.pose("youbot", "Gripper A", "Baton").unwrap(), 0.8, 0.0, -0.1, 0.0);

        // Stage 3: B closes, A opens. Gripper B (0.5, 0, 0.3) on youBot B is at (2, 4.0, 0.3)
        // yaw -90°; the baton (2, 3.3, 0.1) is 0.7 m ahead of it and 0.2 m below.
        world.add_relation("Gripper B", "Baton", full()).unwrap();
        world.remove_relation("Gripper A", "Baton").unwrap();
        assert!(estimate_set(&world, "youbot").contains(&("Gripper B".into(), "Baton".into())));
        assert!(!estimate_set(&world, "youbot").iter().any(|(a, _)| a == "Gripper A"));
        assert_pose(&world.pose("youbot", "Gripper B", "Baton").unwrap(), 0.7, 0.0, -0.2, FRAC_PI_2 * 2.0);
        assert_pose(&world.pose("youbot", "Origin", "Baton").unwrap(), 2.0, 3.3, 0.1, FRAC_PI_2);
    }
}
