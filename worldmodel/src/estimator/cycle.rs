//! The cycle estimator (paper Algorithm 1, §4.1), reacting incrementally (Fig. 8 and 9).
//!
//! The cycles come from the shared structure (`estimator/structure.rs`); this estimator
//! evaluates them on access from the *latest* sample of each sensor, whatever its time
//! (the paper's simple case: precise data, always present, no delay). The twist of an
//! observation is the finite difference of its last two samples, in the observation's
//! `from` frame (a State observation is turned into poses by its motion model first, so
//! parent-frame rates are never mistaken for body velocities and yaw differences wrap).
//!
//! Placements and Static Connections are held constant (they change only to correct
//! measurement errors): an estimate of those alone whose data have gone stale (past an
//! observation's `max_age_secs`) answers the value it had when they were last fresh; a
//! Placement with a prior that no fresh data have corrected yet is at its prior.
//!
//! It keeps no history: [`Estimator::pose_and_twist_at`] is refused with
//! [`Error::TimeQueryUnsupported`]; use the time-aware estimator for queries at a time.

use super::history::Latest;
use super::structure::Structure;
use super::{EstimateId, EstimateInfo, Estimator, Explanation, Step};
use crate::{
    Change, Error, FrameId, Measurement, Model, ObservationId, Pose, RelationKind, Result, Sample,
    Twist,
};
use nalgebra::{UnitQuaternion, Vector3};

/// The cycle estimator of one system's view. See the module documentation.
#[derive(Clone, Debug)]
pub struct CycleEstimator {
    structure: Structure,
    samples: Latest,
    /// Per estimate of Placements and Static Connections alone whose data can go stale: its
    /// value when its data were last fresh (held constant once they are stale: those
    /// relations change only to correct measurement errors).
    held: std::collections::HashMap<EstimateId, (Pose, Twist)>,
}

/// The pose a sample gives for its observation `from → to` (a position completes the pose
/// with the rotation of `from`; a State goes through the Dynamic Connection's motion model).
pub(crate) fn sample_pose(model: &Model, oid: ObservationId, value: &Measurement) -> Result<Pose> {
    let observation = model.observation(oid).ok_or_else(|| Error::UnknownSensor {
        sensor: format!("#{}", oid.0),
    })?;
    Ok(match value {
        Measurement::Pose(p) => *p,
        Measurement::Position(v) => Pose::from_parts((*v).into(), UnitQuaternion::identity()),
        Measurement::State(q) => {
            let relation = model
                .relation_between(observation.from, observation.to)
                .and_then(|r| model.relation(r));
            match relation.map(|r| (&r.kind, r.from)) {
                Some((RelationKind::Dynamic { motion }, parent)) if parent == observation.from => {
                    motion.transform(q)
                }
                _ => {
                    return Err(Error::InvalidMotionModel {
                        what: format!("sensor `{}`", observation.sensor),
                        reason: "its frames are no longer a Dynamic Connection from -> to"
                            .to_string(),
                    });
                }
            }
        }
        _ => {
            return Err(Error::MeasurementMismatch {
                sensor: observation.sensor.clone(),
                expected: "full pose, position or state".to_string(),
            });
        }
    })
}

/// The twist of `to` relative to `from` (in `from`) between two poses `dt_secs` apart: the
/// finite difference of the origin and the rotation vector of `R1 · R0⁻¹` (angles wrap).
pub(crate) fn finite_difference(before: &Pose, after: &Pose, dt_secs: f64) -> Twist {
    let linear = (after.translation.vector - before.translation.vector) / dt_secs;
    let angular: Vector3<f64> =
        (after.rotation * before.rotation.inverse()).scaled_axis() / dt_secs;
    Twist::new(linear, angular)
}

impl CycleEstimator {
    /// A cycle estimator for `system`'s view of `model`, with its estimates derived.
    pub fn new(model: &Model, system: &str) -> Self {
        Self {
            structure: Structure::new(model, system),
            samples: Latest::default(),
            held: std::collections::HashMap::new(),
        }
    }

    fn observation_value(
        &self,
        model: &Model,
        oid: ObservationId,
        with_twist: bool,
    ) -> Result<(Pose, Twist)> {
        let observation = model.observation(oid).ok_or_else(|| Error::UnknownSensor {
            sensor: format!("#{}", oid.0),
        })?;
        let (latest, previous) = self.samples.get(oid);
        let latest = latest.ok_or_else(|| Error::NoData {
            sensor: observation.sensor.clone(),
            system: self.structure.system().to_string(),
        })?;
        if let (Some(max_age_secs), Some(now)) =
            (observation.max_age_secs, self.samples.newest_secs())
        {
            let age_secs = now - latest.stamp_secs;
            if age_secs > max_age_secs {
                return Err(Error::StaleData {
                    sensor: observation.sensor.clone(),
                    system: self.structure.system().to_string(),
                    age_secs,
                    max_age_secs,
                });
            }
        }
        let pose = sample_pose(model, oid, &latest.value)?;
        let twist = match previous {
            Some(prev) if with_twist && latest.stamp_secs > prev.stamp_secs => finite_difference(
                &sample_pose(model, oid, &prev.value)?,
                &pose,
                latest.stamp_secs - prev.stamp_secs,
            ),
            _ => Twist::zero(),
        };
        Ok((pose, twist))
    }

    /// A step's pose and twist (zero twist without `with_twist`: a pose query).
    fn step_value(&self, model: &Model, step: Step, with_twist: bool) -> Result<(Pose, Twist)> {
        match step {
            Step::Fixed(rid) => Structure::fixed_value(model, rid),
            Step::Estimate(eid) => self.estimate_value(model, eid, with_twist),
            Step::Observation(oid) => self.observation_value(model, oid, with_twist),
        }
    }

    fn estimate_value(
        &self,
        model: &Model,
        id: EstimateId,
        with_twist: bool,
    ) -> Result<(Pose, Twist)> {
        let e = self
            .structure
            .estimate(id)
            .ok_or_else(|| Error::UnknownRelation {
                from: format!("estimate #{}", id.0),
                to: String::new(),
            })?;
        let composed = Structure::compose_with(&e.gseq, with_twist, |s| {
            self.step_value(model, s, with_twist)
        });
        match composed {
            Ok(composed) => Structure::finish(model, e, composed),
            // Placements and Static Connections are held constant; one with a prior that
            // no fresh data have corrected yet is at its prior.
            Err(err @ (Error::StaleData { .. } | Error::NoData { .. })) if !e.dynamic => self
                .held
                .get(&id)
                .copied()
                .or_else(|| Structure::prior_of(model, e))
                .ok_or(err),
            Err(err) => Err(err),
        }
    }

    /// Keeps the values of the estimates of Placements and Static Connections alone that
    /// depend on `oid` and whose data can go stale, for when they do.
    fn hold(&mut self, model: &Model, oid: ObservationId) {
        let ages = |e: &super::structure::Estimate| {
            e.inputs.iter().any(|&i| {
                model
                    .observation(i)
                    .is_some_and(|o| o.max_age_secs.is_some())
            })
        };
        let updates: Vec<(EstimateId, (Pose, Twist))> = self
            .structure
            .iter()
            .filter(|(_, e)| !e.prior && !e.dynamic && e.inputs.contains(&oid) && ages(e))
            .filter_map(|(id, _)| Some((id, self.estimate_value(model, id, true).ok()?)))
            .collect();
        self.held.extend(updates);
    }
}

impl Estimator for CycleEstimator {
    fn on_change(&mut self, model: &Model, change: &Change) {
        if let Change::ObservationRemoved(oid, _) = change {
            self.samples.clear(*oid);
        }
        self.structure.on_change(model, change);
        let structure = &self.structure;
        self.held.retain(|id, _| structure.estimate(*id).is_some());
    }

    fn on_sample(&mut self, model: &Model, sample: &Sample) -> Result<()> {
        let oid = model.observation_of(&sample.sensor)?;
        self.samples.push(oid, sample)?;
        self.hold(model, oid);
        Ok(())
    }

    fn pose_and_twist(&self, model: &Model, from: FrameId, to: FrameId) -> Result<(Pose, Twist)> {
        self.structure
            .query(model, from, to, |s| self.step_value(model, s, true))
    }

    fn pose(&self, model: &Model, from: FrameId, to: FrameId) -> Result<Pose> {
        let (pose, _) = self
            .structure
            .query_with(model, from, to, false, |s| self.step_value(model, s, false))?;
        Ok(pose)
    }

    fn pose_and_twist_at(
        &self,
        _model: &Model,
        _from: FrameId,
        _to: FrameId,
        _t_secs: f64,
    ) -> Result<(Pose, Twist)> {
        Err(Error::TimeQueryUnsupported {
            system: self.structure.system().to_string(),
            estimator: "cycle".to_string(),
        })
    }

    fn present_secs(&self) -> Option<f64> {
        self.samples.newest_secs()
    }

    fn estimates(&self, model: &Model) -> Vec<EstimateInfo> {
        self.structure.infos(model)
    }

    fn explain(&self, model: &Model) -> Explanation {
        self.structure.explain(model)
    }
}
