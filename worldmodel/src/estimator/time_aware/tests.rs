//! Unit tests of the time-aware estimator's internals.

use super::*;

#[test]
fn default_config_is_the_papers() {
    let c = TimeAwareConfig::default();
    assert_eq!((c.window_secs, c.consistency_secs), (0.35, 0.05));
    assert!(c.validate().is_ok());
    let bad = TimeAwareConfig {
        consistency_secs: 0.5,
        ..c
    };
    assert!(matches!(
        bad.validate(),
        Err(Error::InvalidParameter { .. })
    ));
}

#[test]
fn finite_difference_wraps_yaw_across_pi() {
    let a = crate::planar_pose(0.0, 0.0, std::f64::consts::PI - 0.01);
    let b = crate::planar_pose(0.0, 0.0, -std::f64::consts::PI + 0.01);
    let twist = crate::estimator::cycle::finite_difference(&a, &b, 0.01);
    assert!((twist.angular.z - 2.0).abs() < 1e-9, "{}", twist.angular.z);
}

/// A planar Placement without a prior.
fn planar_placement() -> crate::RelationKind {
    crate::RelationKind::Placement {
        dof: crate::PlacementDof::Planar,
        prior: None,
    }
}

/// A robot on an omni base in its Start Position (a Placement in Origin), seen by
/// odometry and by Vicon through its marker, its sensor seeing a baton on a Placement:
/// the model of the lazy and outlook tests.
#[allow(clippy::unwrap_used)] // test set-up
fn robot_model() -> Model {
    use crate::{MotionModel, ObservationKind, RelationKind};
    let mut m = Model::new();
    for f in [
        "Origin", "Tracking", "Start", "Base", "Marker", "Sensor", "Baton",
    ] {
        m.add_frame(f).unwrap();
    }
    m.add_system("robot").unwrap();
    let placement = planar_placement;
    let fixed = |x: f64, z: f64| RelationKind::Static {
        transform: Pose::translation(x, 0.0, z),
    };
    m.add_relation("Origin", "Tracking", fixed(-1.0, 0.0))
        .unwrap();
    m.add_relation("Origin", "Start", placement()).unwrap();
    let motion = MotionModel::OmniBase;
    m.add_relation("Start", "Base", RelationKind::Dynamic { motion })
        .unwrap();
    m.add_relation("Base", "Marker", fixed(0.0, 0.3)).unwrap();
    m.add_relation("Base", "Sensor", fixed(0.2, 0.1)).unwrap();
    m.add_relation("Origin", "Baton", placement()).unwrap();
    let owner = ["robot"];
    let pose = ObservationKind::Pose;
    m.observe("odometry", pose, "Start", "Base", vec![0.01; 6], &owner)
        .unwrap();
    m.observe("vicon", pose, "Tracking", "Marker", vec![0.001; 6], &owner)
        .unwrap();
    let position = ObservationKind::Position;
    m.observe("laser", position, "Sensor", "Baton", vec![0.01; 3], &owner)
        .unwrap();
    m
}

/// The outlooks a sample finds for its dependents, from the last ones, are those found
/// from scratch by the search as first written (from the sample's present time, every
/// input's coverage at each step, the span folded over every input, the check at
/// `t_c − span`), through Vicon samples arriving out of order, a dropout, a late laser,
/// sensors that stop, and a Placement added while samples flow.
#[test]
#[allow(clippy::unwrap_used)] // test set-up
fn outlooks_from_the_last_ones_are_those_from_scratch() {
    use crate::planar_pose;
    let mut m = robot_model();
    let placement = planar_placement;
    let mut view = TimeAwareEstimator::new(&m, "robot");
    // Odometry at 50 Hz; Vicon at 100 Hz, delayed 0 to 40 ms (out of order), out from
    // 0.6 to 0.75 s and stopping at 1.6 s; the laser at 10 Hz, 30 ms late, stopping at
    // 1.2 s.
    let mut samples = Vec::new();
    for k in 0..=250 {
        let t = f64::from(k) * 0.01;
        let base = planar_pose(0.3 * t, 0.1 * t * t, 0.2 * t);
        if k % 2 == 0 {
            samples.push((t, Sample::new(t, "odometry", Measurement::Pose(base))));
        }
        if t <= 1.6 && !(0.6..0.75).contains(&t) {
            let marker = planar_pose(1.0 + 0.3 * t, 0.1 * t * t, 0.2 * t);
            let delay = 0.01 * f64::from((k * 7) % 5);
            samples.push((
                t + delay,
                Sample::new(t, "vicon", Measurement::Pose(marker)),
            ));
        }
        if k % 10 == 0 && t <= 1.2 {
            let at = nalgebra::Vector3::new(1.0 - 0.3 * t, 0.5 - 0.05 * t, -0.1);
            samples.push((t + 0.03, Sample::new(t, "laser", Measurement::Position(at))));
        }
    }
    samples.sort_by(|a, b| a.0.total_cmp(&b.0));
    // The search as first written: from `t`, every input's coverage at each step.
    let search = |v: &TimeAwareEstimator, inputs: &[ObservationId], t: f64| {
        let mut tau = t;
        loop {
            let mut next = tau;
            for &oid in inputs {
                match v.history.coverage(oid, tau, v.config.consistency_secs) {
                    Coverage::At => {}
                    Coverage::Before(s) => next = next.min(s),
                    Coverage::Nothing => return None,
                }
            }
            if next == tau {
                return Some(tau);
            }
            tau = next;
        }
    };
    let scratch = |v: &TimeAwareEstimator, e: &Estimate, t: f64| {
        let Some(t_c) = search(v, &e.inputs, t) else {
            return Outlook::Fails;
        };
        if t_c < v.since_secs(e) {
            return Outlook::Fails;
        }
        let span = e
            .inputs
            .iter()
            .map(|&oid| v.history.segment_secs(oid, t_c))
            .fold(0.0, f64::max);
        if span <= 0.0 || search(v, &e.inputs, t_c - span).is_some() {
            Outlook::Waits
        } else {
            Outlook::ReadsHeld
        }
    };
    let mut kinds = [0usize; 3];
    let mut placed = false;
    for (arrival, s) in &samples {
        // At 1.0 s the baton is put on the sensor's frame: a Placement added while
        // samples flow (its estimate uses no data from before it).
        if !placed && *arrival >= 1.0 {
            placed = true;
            let removed = m.remove_relation("Origin", "Baton").unwrap();
            view.on_change(&m, &removed);
            let (_, added) = m.add_relation("Sensor", "Baton", placement()).unwrap();
            view.on_change(&m, &added);
        }
        view.on_sample(&m, s).unwrap();
        let oid = m.observation_of(&s.sensor).unwrap();
        let now = view.present_secs().unwrap();
        let deps = view.dependents_of(oid);
        assert_eq!(deps.len(), view.outlooks.len());
        for ((id, e), found) in deps.iter().zip(&view.outlooks) {
            let reference = scratch(&view, e, now);
            assert_eq!(*found, reference, "estimate #{} after {s:?}", id.0);
            kinds[reference as usize] += 1;
        }
    }
    // Every kind of outlook was compared, many times.
    assert!(kinds.iter().all(|n| *n > 5), "{kinds:?}");
    assert!(kinds.iter().sum::<usize>() > 500, "{kinds:?}");
}

/// The held values (what a query falls back on once an estimate's data left the window)
/// are bit for bit those of evaluating every dependent estimate at every sample (the
/// eager reference, computed here beside the estimator), through out-of-order samples,
/// a dropout, and sensors that stop while others go on.
#[test]
#[allow(clippy::unwrap_used)] // test set-up
fn lazy_held_values_are_the_eager_ones_bit_for_bit() {
    use crate::{RelationKind, planar_pose};
    let mut m = robot_model();
    let placement = planar_placement;
    let fixed = |x: f64, z: f64| RelationKind::Static {
        transform: Pose::translation(x, 0.0, z),
    };
    let mut view = TimeAwareEstimator::new(&m, "robot");
    // 2.5 s: odometry at 100 Hz throughout; Vicon at 20 Hz with a 0.15 s dropout, stopping
    // at 1.5 s; the laser at 10 Hz, each sample arriving 0.03 s late, stopping at 1.0 s.
    let mut samples = Vec::new();
    for k in 0..=250 {
        let t = f64::from(k) * 0.01;
        let base = planar_pose(0.3 * t, 0.1 * t * t, 0.2 * t);
        samples.push((t, Sample::new(t, "odometry", Measurement::Pose(base))));
        let vicon_k = k % 5 == 0 && t <= 1.5 && !(0.6..0.75).contains(&t);
        if vicon_k {
            let marker = planar_pose(1.0 + 0.3 * t, 0.1 * t * t + 0.002 * t, 0.2 * t);
            samples.push((t, Sample::new(t, "vicon", Measurement::Pose(marker))));
        }
        if k % 10 == 0 && t <= 1.0 {
            let at = nalgebra::Vector3::new(1.0 - 0.3 * t, 0.5 - 0.05 * t, -0.1);
            samples.push((t + 0.03, Sample::new(t, "laser", Measurement::Position(at))));
        }
    }
    samples.sort_by(|a, b| a.0.total_cmp(&b.0));
    let bits = |h: &Held| {
        let (p, v) = (&h.pose, &h.twist);
        let mut b = vec![h.t_c_secs.to_bits()];
        b.extend(p.translation.vector.iter().map(|x| x.to_bits()));
        b.extend(p.rotation.coords.iter().map(|x| x.to_bits()));
        b.extend(v.linear.iter().chain(v.angular.iter()).map(|x| x.to_bits()));
        b
    };
    // The reference: the same estimator taking every sample eagerly (as before the
    // held values were lazy), evaluating every dependent estimate at once.
    let mut eager = view.clone();
    let eager_take = |m: &Model, v: &mut TimeAwareEstimator, s: &Sample| {
        let oid = m.observation_of(&s.sensor).unwrap();
        let pose = history_pose(m, oid, &s.value).unwrap();
        let stamped = Stamped {
            stamp_secs: s.stamp_secs,
            value: s.value.clone(),
            pose,
        };
        // The state changes behind the estimator's methods: its memo goes.
        v.memo.clear();
        let _ = v.history.insert(oid, stamped, v.config.window_secs);
        if v.snapshot_stale {
            v.snapshot = Some(Arc::new(m.clone()));
            v.snapshot_stale = false;
        }
        let now = v.history.newest_secs().unwrap();
        let mut updates = Vec::new();
        for (id, e) in v.structure.iter() {
            if e.prior || !e.inputs.contains(&oid) {
                continue;
            }
            if let Ok(h) = v.evaluate(m, &v.structure, e, now, Rates::Consistent) {
                updates.push((id, h));
            }
        }
        v.held.extend(updates);
        v.prune();
    };
    let frames: Vec<FrameId> = ["Origin", "Start", "Base", "Baton", "Marker"]
        .iter()
        .map(|f| m.frame(f).unwrap())
        .collect();
    let (mut max_pending, mut compared, mut fallbacks) = (0, 0, 0);
    let mut grasped = false;
    for (_, s) in &samples {
        // At 0.8 s the baton is grasped: it leaves the floor for the sensor's frame (a
        // change of the model settles the pending values, on the model of the samples).
        if !grasped && s.stamp_secs >= 0.8 {
            grasped = true;
            assert!(!view.pending.is_empty());
            let removed = m.remove_relation("Origin", "Baton").unwrap();
            view.on_change(&m, &removed);
            eager.on_change(&m, &removed);
            let (_, added) = m.add_relation("Sensor", "Baton", placement()).unwrap();
            view.on_change(&m, &added);
            eager.on_change(&m, &added);
            // And the sensor's mounting is corrected: the values that waited are those
            // of the model of their samples, not of this one.
            let removed = m.remove_relation("Base", "Sensor").unwrap();
            view.on_change(&m, &removed);
            eager.on_change(&m, &removed);
            let (_, added) = m.add_relation("Base", "Sensor", fixed(0.25, 0.1)).unwrap();
            view.on_change(&m, &added);
            eager.on_change(&m, &added);
            let (mut same, mut queried) = (0, 0);
            for id in (0..16).map(EstimateId) {
                let reference = eager.held.get(&id).map(bits);
                assert_eq!(view.held_value(id).as_ref().map(bits), reference);
                same += usize::from(reference.is_some());
                for t in [0.7, 0.75, 0.79] {
                    let h = |v: &TimeAwareEstimator| {
                        v.pose_at(&m, frames[0], frames[3], t).ok().map(|p| {
                            p.translation
                                .vector
                                .iter()
                                .map(|x| x.to_bits())
                                .collect::<Vec<_>>()
                        })
                    };
                    let r = h(&eager);
                    assert_eq!(h(&view), r, "{t}");
                    queried += usize::from(r.is_some());
                }
            }
            assert!(same >= 2 && queried > 0, "{same} {queried}");
        }
        view.on_sample(&m, s).unwrap();
        eager_take(&m, &mut eager, s);
        assert!(eager.pending.is_empty());
        max_pending = max_pending.max(view.pending.len());
        for (id, _) in eager.structure.iter() {
            let (lazy, reference) = (view.held_value(id), eager.held.get(&id));
            assert_eq!(
                lazy.as_ref().map(bits),
                reference.map(bits),
                "estimate #{} after {s:?}",
                id.0
            );
            compared += usize::from(reference.is_some());
        }
        let now = eager.present_secs().unwrap();
        for t in [now, now - 0.1, now - 0.3] {
            for (&a, &b) in frames.iter().zip(frames.iter().skip(1)) {
                let lazy = view.pose_and_twist_at(&m, a, b, t);
                let reference = eager.pose_and_twist_at(&m, a, b, t);
                let bits = |r: &Result<(Pose, Twist)>| {
                    r.as_ref().ok().map(|(p, v)| {
                        bits(&Held {
                            t_c_secs: t,
                            pose: *p,
                            twist: *v,
                        })
                    })
                };
                assert_eq!(bits(&lazy), bits(&reference), "{a:?}->{b:?} at {t}");
                fallbacks += usize::from(reference.is_err());
            }
        }
    }
    // Not vacuous: values waited, many were compared, and some evaluations failed (the
    // laser's data left the window), so the kept values are those of the last success.
    assert!(max_pending >= 1, "{max_pending}");
    assert!(compared > 300, "{compared}");
    assert!(fallbacks > 10, "{fallbacks}");
    // After the laser stopped, the baton's estimate keeps its last complete snapshot.
    let baton = view
        .structure
        .iter()
        .find(|(_, e)| e.to == m.frame("Baton").unwrap())
        .map(|(id, _)| id)
        .unwrap();
    let held = view.held_value(baton).unwrap();
    assert!(held.t_c_secs <= 1.0 + 1e-9, "{}", held.t_c_secs);
}
