//! Issue 18, item 3: a topology change that reaches a view after samples stamped later than
//! it (the application made it in another process) is applied at its stamp, so the view
//! ends as one that the change reached at once.
//!
//! The world: a static sensor at the origin, a static gripper at (1, 0, 0), a baton first
//! placed on the floor and seen by a 8 Hz laser, then grasped (its Placement moves from the
//! origin to the gripper) at `T` = 62/64 s; an unrelated 64 Hz sensor moves the view's
//! present on. The laser reads (2, 0, 0) before the grasp, (1, 0, 0.5) at 1.0 s and
//! (1.02, 0, 0.5) at 1.125 s. Every stamp is a binary fraction, so the hand figures are
//! exact.

use super::*;
use worldmodel::RelationNoise;

/// The grasp's stamp.
const T: f64 = 62.0 / 64.0;

fn world() -> World {
    let mut world = World::new();
    world
        .add_system_with("robot", EstimatorKind::TimeAware)
        .unwrap();
    for f in ["Origin", "Sensor", "Gripper", "Baton", "Marker"] {
        world.add_frame(f).unwrap();
    }
    let gripper = Pose::from_parts(
        nalgebra::Translation3::new(1.0, 0.0, 0.0),
        nalgebra::UnitQuaternion::identity(),
    );
    world
        .add_relation(
            "Origin",
            "Sensor",
            RelationKind::Static {
                transform: Pose::identity(),
            },
        )
        .unwrap();
    world
        .add_relation(
            "Origin",
            "Gripper",
            RelationKind::Static { transform: gripper },
        )
        .unwrap();
    for to in ["Baton", "Marker"] {
        world.add_relation("Origin", to, full()).unwrap();
    }
    let noise = vec![0.01; 3];
    world
        .observe(
            "laser",
            ObservationKind::Position,
            "Sensor",
            "Baton",
            noise.clone(),
            &["robot"],
        )
        .unwrap();
    world
        .observe(
            "clock",
            ObservationKind::Position,
            "Sensor",
            "Marker",
            noise,
            &["robot"],
        )
        .unwrap();
    world
}

/// Every sample, by stamp (the laser's first at a tie).
fn samples() -> Vec<Sample> {
    let mut all = Vec::new();
    for j in 0..=76 {
        let t = f64::from(j) / 64.0;
        if j % 8 == 0 {
            let reading = match j / 8 {
                k if k < 8 => Vector3::new(2.0, 0.0, 0.0),
                8 => Vector3::new(1.0, 0.0, 0.5),
                _ => Vector3::new(1.02, 0.0, 0.5),
            };
            all.push(Sample::new(t, "laser", Measurement::Position(reading)));
        }
        all.push(Sample::new(
            t,
            "clock",
            Measurement::Position(Vector3::new(0.0, 3.0, 0.0)),
        ));
    }
    all
}

/// The grasp, stamped `stamp` (`None`: unstamped, as a change made in the same process).
fn grasp(world: &mut World, stamp: Option<f64>) {
    let kind = full();
    let noise = RelationNoise::default_for(&kind);
    match stamp {
        Some(t) => {
            world.remove_relation_at("Origin", "Baton", t).unwrap();
            world
                .add_relation_with_noise_at("Gripper", "Baton", kind, noise, t)
                .unwrap();
        }
        None => {
            world.remove_relation("Origin", "Baton").unwrap();
            world
                .add_relation_with_noise("Gripper", "Baton", kind, noise)
                .unwrap();
        }
    }
}

/// A world that got the grasp stamped `stamp` after the samples stamped up to `arrival`.
fn run(arrival: f64, stamp: Option<f64>) -> World {
    let mut world = world();
    let mut grasped = false;
    for sample in samples() {
        if !grasped && sample.stamp_secs > arrival {
            grasp(&mut world, stamp);
            grasped = true;
        }
        world.push_sample("robot", sample).unwrap();
    }
    if !grasped {
        grasp(&mut world, stamp);
    }
    world
}

fn xyz(pose: &Pose) -> [f64; 3] {
    let v = pose.translation.vector;
    [v.x, v.y, v.z]
}

#[test]
fn a_grasp_that_arrives_after_later_scans_is_applied_at_its_stamp() {
    let at_once = run(T, Some(T));
    let late = run(f64::INFINITY, Some(T));
    // Hand figures: at the present (76/64 s) the baton's newest scan since the grasp is that
    // of 1.125 s, (1.02, 0, 0.5) from the origin: (0.02, 0, 0.5) from the gripper; at 1.0 s
    // the scan then, (0, 0, 0.5); at 0.875 s (the last scan before the grasp, in the 0.35 s window) the baton stood on the floor at (2, 0, 0).
    for world in [&at_once, &late] {
        let now = world.pose("robot", "Gripper", "Baton").unwrap();
        let expected = [0.02, 0.0, 0.5];
        for (got, want) in xyz(&now).iter().zip(expected) {
            assert!((got - want).abs() < 1e-12, "{:?}", xyz(&now));
        }
        let then = world.pose_at("robot", "Gripper", "Baton", 1.0).unwrap();
        assert_eq!(xyz(&then), [0.0, 0.0, 0.5]);
        let before = world.pose_at("robot", "Origin", "Baton", 0.875).unwrap();
        assert_eq!(xyz(&before), [2.0, 0.0, 0.0]);
    }
    // The late view equals the one the change reached at once, bit for bit.
    for t in [1.0, 1.0625, 1.125, 76.0 / 64.0] {
        let a = at_once.pose_at("robot", "Origin", "Baton", t).unwrap();
        let b = late.pose_at("robot", "Origin", "Baton", t).unwrap();
        assert_eq!(a, b, "at {t} s");
    }
    // Unstamped, the late grasp starts at the view's present, and the two scans taken in
    // the gripper before it arrived are thrown away: the new Placement has no data yet.
    let unstamped = run(f64::INFINITY, None);
    let err = unstamped.pose("robot", "Gripper", "Baton").unwrap_err();
    assert!(
        matches!(&err, Error::QueryTimeOutOfRange { reason, .. } if reason.contains("since its Placement")),
        "{err}"
    );
}

#[test]
fn a_stamp_ahead_of_the_present_takes_effect_at_the_present() {
    // Applied once the samples reached T, stamped 5 s: the same view as stamped T.
    let ahead = run(T, Some(5.0));
    let at_once = run(T, Some(T));
    for t in [1.0, 1.125, 76.0 / 64.0] {
        assert_eq!(
            ahead.pose_at("robot", "Gripper", "Baton", t).unwrap(),
            at_once.pose_at("robot", "Gripper", "Baton", t).unwrap(),
            "at {t} s"
        );
    }
}

#[test]
fn a_change_with_a_non_finite_stamp_is_refused_and_the_model_stays() {
    let mut world = run(T, Some(T));
    let relations = world.model().relations().count();
    let err = world
        .remove_relation_at("Gripper", "Baton", f64::NAN)
        .unwrap_err();
    assert!(
        matches!(&err, Error::NonFinite { what } if what.contains("Gripper")),
        "{err}"
    );
    let kind = full();
    let noise = RelationNoise::default_for(&kind);
    let err = world
        .add_relation_with_noise_at("Marker", "Baton", kind, noise, f64::INFINITY)
        .unwrap_err();
    assert!(matches!(err, Error::NonFinite { .. }), "{err}");
    assert_eq!(world.model().relations().count(), relations);
    assert!(world.pose("robot", "Gripper", "Baton").is_ok());
}
