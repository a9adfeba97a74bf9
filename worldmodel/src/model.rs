//! The common logical model: frames, logical relations, observations and systems.

use std::sync::Arc;

use crate::{
    Error, EstimatorKind, FrameId, LogicalRelation, MotionModel, Observation, ObservationId,
    ObservationKind, Pose, QUATERNION_NORM_TOLERANCE, RelationId, RelationKind, Result,
    TimeAwareConfig, pose_is_finite,
};

/// One change of the logical model, as estimators hear of it.
#[derive(Clone, Debug, PartialEq)]
pub enum Change {
    /// A frame was added.
    FrameAdded(FrameId),
    /// A logical relation was added.
    RelationAdded(RelationId),
    /// A logical relation was removed (it is given as it was).
    RelationRemoved(RelationId, LogicalRelation),
    /// An observation was added.
    ObservationAdded(ObservationId),
    /// An observation was removed (it is given as it was).
    ObservationRemoved(ObservationId, Observation),
}

/// The application's logical model, shared by every system's view.
///
/// Frames and logical relations form an undirected graph; at most one relation joins two
/// frames. Relations and observations are added and removed at run time; a failed call
/// leaves the model as it was.
#[derive(Clone, Debug, Default)]
pub struct Model {
    // Shared (copy on write) so that a snapshot of the model, which the time-aware
    // estimator keeps per topology epoch, costs little.
    frame_names: Arc<Vec<String>>,
    frame_ids: Arc<crate::estimator::FrameMap<String, FrameId>>,
    relations: Vec<Option<LogicalRelation>>,
    relation_between: crate::estimator::FrameMap<(FrameId, FrameId), RelationId>,
    relations_at: Vec<Vec<RelationId>>,
    observations: Vec<Option<Arc<Observation>>>,
    observation_of_sensor: Arc<crate::estimator::FrameMap<String, ObservationId>>,
    observations_at: Vec<Vec<ObservationId>>,
    systems: Vec<String>,
    /// Settings, not logical content: which estimator each system's view runs.
    default_estimator: EstimatorKind,
    system_estimators: std::collections::BTreeMap<String, EstimatorKind>,
    time_aware: TimeAwareConfig,
}

fn key(a: FrameId, b: FrameId) -> (FrameId, FrameId) {
    if a <= b { (a, b) } else { (b, a) }
}

fn check_pose(pose: &Pose, what: impl Fn() -> String) -> Result<()> {
    if !pose_is_finite(pose) {
        return Err(Error::NonFinite { what: what() });
    }
    let norm = pose.rotation.coords.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(Error::RotationNotNormalized { what: what(), norm });
    }
    Ok(())
}

impl Model {
    /// An empty model.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a frame.
    pub fn add_frame(&mut self, name: &str) -> Result<(FrameId, Change)> {
        if self.frame_ids.contains_key(name) {
            return Err(Error::DuplicateFrame {
                frame: name.to_string(),
            });
        }
        let id = FrameId(self.frame_names.len() as u32);
        Arc::make_mut(&mut self.frame_names).push(name.to_string());
        Arc::make_mut(&mut self.frame_ids).insert(name.to_string(), id);
        self.relations_at.push(Vec::new());
        self.observations_at.push(Vec::new());
        Ok((id, Change::FrameAdded(id)))
    }

    /// Adds a system (a robot or computer with its own sensors and view).
    pub fn add_system(&mut self, system: &str) -> Result<()> {
        if self.systems.iter().any(|s| s == system) {
            return Err(Error::DuplicateSystem {
                system: system.to_string(),
            });
        }
        self.systems.push(system.to_string());
        Ok(())
    }

    /// The systems, in the order they were added.
    pub fn systems(&self) -> &[String] {
        &self.systems
    }

    /// Sets the estimator of every system without its own choice (a setting, not a logical
    /// change: existing views keep theirs; see [`crate::World::set_estimator`]).
    pub fn set_default_estimator(&mut self, kind: EstimatorKind) {
        self.default_estimator = kind;
    }

    /// The estimator of systems without their own choice ([`EstimatorKind::Cycle`] unless set).
    pub fn default_estimator(&self) -> EstimatorKind {
        self.default_estimator
    }

    /// Sets the estimator of one system's view (a setting; the view is rebuilt only by
    /// [`crate::World::set_estimator`] or a new [`crate::World::from_model`]).
    pub fn set_system_estimator(&mut self, system: &str, kind: EstimatorKind) -> Result<()> {
        if !self.systems.iter().any(|s| s == system) {
            return Err(Error::UnknownSystem {
                system: system.to_string(),
            });
        }
        self.system_estimators.insert(system.to_string(), kind);
        Ok(())
    }

    /// The estimator a system's view runs: its own choice, else the default.
    pub fn estimator_of(&self, system: &str) -> EstimatorKind {
        self.system_estimators
            .get(system)
            .copied()
            .unwrap_or(self.default_estimator)
    }

    /// The parameters of time-aware estimators built from this model.
    pub fn time_aware_config(&self) -> TimeAwareConfig {
        self.time_aware
    }

    /// Sets the parameters of time-aware estimators built from now on; refused (model
    /// unchanged) when [`TimeAwareConfig::validate`] fails.
    pub fn set_time_aware_config(&mut self, config: TimeAwareConfig) -> Result<()> {
        config.validate()?;
        self.time_aware = config;
        Ok(())
    }

    /// The id of a frame by name.
    pub fn frame(&self, name: &str) -> Result<FrameId> {
        self.frame_ids
            .get(name)
            .copied()
            .ok_or_else(|| Error::UnknownFrame {
                frame: name.to_string(),
            })
    }

    /// The name of a frame.
    pub fn frame_name(&self, id: FrameId) -> &str {
        self.frame_names
            .get(id.0 as usize)
            .map_or("?", String::as_str)
    }

    /// Number of frames (frame ids are `0..frame_count()`).
    pub fn frame_count(&self) -> usize {
        self.frame_names.len()
    }

    /// Adds a logical relation `from → to`.
    ///
    /// # Example
    /// ```
    /// use worldmodel::{Model, RelationKind, PlacementDof, Error};
    /// let mut model = Model::new();
    /// model.add_frame("Origin")?;
    /// model.add_frame("Baton")?;
    /// let kind = RelationKind::Placement { dof: PlacementDof::Planar, prior: None };
    /// model.add_relation("Origin", "Baton", kind.clone())?;
    /// assert!(matches!(model.add_relation("Baton", "Origin", kind), Err(Error::DuplicateRelation { .. })));
    /// # Ok::<(), Error>(())
    /// ```
    pub fn add_relation(
        &mut self,
        from: &str,
        to: &str,
        kind: RelationKind,
    ) -> Result<(RelationId, Change)> {
        self.add_relation_with_noise(from, to, kind, None)
    }

    /// Adds a logical relation `from → to` with the prior and process noise of its state
    /// variables for the UKF estimator (`None`: [`crate::RelationNoise::default_for`]). Each
    /// list holds one positive finite std dev per state variable.
    pub fn add_relation_with_noise(
        &mut self,
        from: &str,
        to: &str,
        kind: RelationKind,
        noise: Option<crate::RelationNoise>,
    ) -> Result<(RelationId, Change)> {
        let (a, b) = (self.frame(from)?, self.frame(to)?);
        if a == b {
            return Err(Error::SelfRelation {
                frame: from.to_string(),
            });
        }
        if self.relation_between.contains_key(&key(a, b)) {
            return Err(Error::DuplicateRelation {
                from: from.to_string(),
                to: to.to_string(),
            });
        }
        let what = || format!("relation `{from}` -> `{to}`");
        match &kind {
            RelationKind::Static { transform } => check_pose(transform, what)?,
            RelationKind::Placement {
                prior: Some(prior), ..
            } => check_pose(prior, what)?,
            RelationKind::Placement { prior: None, .. } => {}
            RelationKind::Dynamic { motion } => match motion {
                MotionModel::OmniBase => {}
                MotionModel::Revolute { origin, axis }
                | MotionModel::Prismatic { origin, axis } => {
                    check_pose(origin, what)?;
                    if !axis.iter().all(|v| v.is_finite()) {
                        return Err(Error::NonFinite { what: what() });
                    }
                }
            },
        }
        if let Some(noise) = &noise {
            let n = kind.state_dim();
            for (key, list) in [
                ("prior_std", &noise.prior_std),
                ("process_noise", &noise.process_noise),
            ] {
                if list.iter().any(|v| !v.is_finite()) {
                    return Err(Error::NonFinite {
                        what: format!("{key} of {}", what()),
                    });
                }
                if list.len() != n || list.iter().any(|v| *v <= 0.0) {
                    return Err(Error::CovarianceNotPositiveDefinite {
                        what: format!(
                            "{key} of {} (needs {n} positive std devs: {})",
                            what(),
                            kind.state_variables().join(", ")
                        ),
                    });
                }
            }
            let per_m = &noise.process_noise_per_m;
            if per_m.iter().any(|v| !v.is_finite()) {
                return Err(Error::NonFinite {
                    what: format!("process_noise_per_m of {}", what()),
                });
            }
            if !per_m.is_empty() && (per_m.len() != n || per_m.iter().any(|v| *v < 0.0)) {
                return Err(Error::CovarianceNotPositiveDefinite {
                    what: format!(
                        "process_noise_per_m of {} (needs none or {n} non-negative std devs: {})",
                        what(),
                        kind.state_variables().join(", ")
                    ),
                });
            }
        }
        let id = RelationId(self.relations.len() as u32);
        self.relations.push(Some(LogicalRelation {
            from: a,
            to: b,
            kind,
            noise,
        }));
        self.relation_between.insert(key(a, b), id);
        self.relations_at[a.0 as usize].push(id);
        self.relations_at[b.0 as usize].push(id);
        Ok((id, Change::RelationAdded(id)))
    }

    /// Removes the logical relation between two frames (either direction).
    pub fn remove_relation(&mut self, from: &str, to: &str) -> Result<Change> {
        let id = self.relation_between_names(from, to)?;
        let Some(relation) = self.relations.get_mut(id.0 as usize).and_then(Option::take) else {
            return Err(Error::UnknownRelation {
                from: from.to_string(),
                to: to.to_string(),
            });
        };
        self.relation_between
            .remove(&key(relation.from, relation.to));
        for frame in [relation.from, relation.to] {
            self.relations_at[frame.0 as usize].retain(|r| *r != id);
        }
        Ok(Change::RelationRemoved(id, relation))
    }

    /// The id of the relation between two frames given by name.
    pub fn relation_between_names(&self, from: &str, to: &str) -> Result<RelationId> {
        let (a, b) = (self.frame(from)?, self.frame(to)?);
        self.relation_between
            .get(&key(a, b))
            .copied()
            .ok_or_else(|| Error::UnknownRelation {
                from: from.to_string(),
                to: to.to_string(),
            })
    }

    /// The relation between two frames, if any.
    pub fn relation_between(&self, a: FrameId, b: FrameId) -> Option<RelationId> {
        self.relation_between.get(&key(a, b)).copied()
    }

    /// A relation by id (`None` once removed).
    pub fn relation(&self, id: RelationId) -> Option<&LogicalRelation> {
        self.relations.get(id.0 as usize).and_then(Option::as_ref)
    }

    /// The relations at a frame.
    pub fn relations_at(&self, frame: FrameId) -> &[RelationId] {
        self.relations_at
            .get(frame.0 as usize)
            .map_or(&[], Vec::as_slice)
    }

    /// All live relations with their ids.
    pub fn relations(&self) -> impl Iterator<Item = (RelationId, &LogicalRelation)> {
        self.relations
            .iter()
            .enumerate()
            .filter_map(|(i, r)| r.as_ref().map(|r| (RelationId(i as u32), r)))
    }

    /// Upper bound of relation ids ever given.
    pub fn relation_capacity(&self) -> usize {
        self.relations.len()
    }

    /// Adds an observation. Its systems must exist; its noise must be positive and finite.
    pub fn add_observation(&mut self, observation: Observation) -> Result<(ObservationId, Change)> {
        let sensor = observation.sensor.clone();
        if self.observation_of_sensor.contains_key(&sensor) {
            return Err(Error::DuplicateSensor { sensor });
        }
        for frame in [observation.from, observation.to] {
            if frame.0 as usize >= self.frame_names.len() {
                return Err(Error::UnknownFrame {
                    frame: format!("#{}", frame.0),
                });
            }
        }
        if observation.from == observation.to {
            return Err(Error::SelfRelation {
                frame: self.frame_name(observation.from).to_string(),
            });
        }
        for system in &observation.systems {
            if !self.systems.contains(system) {
                return Err(Error::UnknownSystem {
                    system: system.clone(),
                });
            }
        }
        if observation.kind == ObservationKind::State
            && let Some(r) = self
                .relation_between(observation.from, observation.to)
                .and_then(|r| self.relation(r))
            && r.from != observation.from
        {
            return Err(Error::InvalidMotionModel {
                what: format!("sensor `{sensor}`"),
                reason: format!(
                    "a state observation must go the direction of its Dynamic Connection `{}` -> `{}`",
                    self.frame_name(r.from),
                    self.frame_name(r.to)
                ),
            });
        }
        let expected = match observation.kind.noise_dim() {
            Some(n) => n,
            None => self
                .state_dim(observation.from, observation.to)
                .ok_or_else(|| Error::InvalidMotionModel {
                    what: format!("sensor `{sensor}`"),
                    reason: "a state observation needs a Dynamic Connection between its frames"
                        .to_string(),
                })?,
        };
        if observation.noise_std.iter().any(|s| !s.is_finite()) {
            return Err(Error::NonFinite {
                what: format!("noise of sensor `{sensor}`"),
            });
        }
        if observation
            .max_age_secs
            .is_some_and(|a| !(a.is_finite() && a > 0.0))
        {
            return Err(Error::InvalidParameter {
                what: format!("max_age_secs of sensor `{sensor}`"),
                reason: "must be a positive number of seconds".to_string(),
            });
        }
        if observation.noise_std.len() != expected
            || observation.noise_std.iter().any(|s| *s <= 0.0)
        {
            return Err(Error::CovarianceNotPositiveDefinite {
                what: format!("sensor `{sensor}`"),
            });
        }
        let id = ObservationId(self.observations.len() as u32);
        self.observations_at[observation.from.0 as usize].push(id);
        self.observations_at[observation.to.0 as usize].push(id);
        Arc::make_mut(&mut self.observation_of_sensor).insert(sensor, id);
        self.observations.push(Some(Arc::new(observation)));
        Ok((id, Change::ObservationAdded(id)))
    }

    fn state_dim(&self, a: FrameId, b: FrameId) -> Option<usize> {
        let relation = self.relation(self.relation_between(a, b)?)?;
        match &relation.kind {
            RelationKind::Dynamic { motion } => Some(motion.position_dim()),
            _ => None,
        }
    }

    /// Builds an observation from frame names (a convenience over [`Model::add_observation`]).
    pub fn observe(
        &mut self,
        sensor: &str,
        kind: ObservationKind,
        from: &str,
        to: &str,
        noise_std: Vec<f64>,
        systems: &[&str],
    ) -> Result<(ObservationId, Change)> {
        let observation = Observation {
            sensor: sensor.to_string(),
            from: self.frame(from)?,
            to: self.frame(to)?,
            kind,
            noise_std,
            systems: systems.iter().map(|s| s.to_string()).collect(),
            max_age_secs: None,
        };
        self.add_observation(observation)
    }

    /// Removes the observation of a sensor.
    pub fn remove_observation(&mut self, sensor: &str) -> Result<Change> {
        let id = self.observation_of(sensor)?;
        let Some(observation) = self
            .observations
            .get_mut(id.0 as usize)
            .and_then(Option::take)
        else {
            return Err(Error::UnknownSensor {
                sensor: sensor.to_string(),
            });
        };
        Arc::make_mut(&mut self.observation_of_sensor).remove(sensor);
        for frame in [observation.from, observation.to] {
            self.observations_at[frame.0 as usize].retain(|o| *o != id);
        }
        Ok(Change::ObservationRemoved(
            id,
            Arc::try_unwrap(observation).unwrap_or_else(|shared| (*shared).clone()),
        ))
    }

    /// The observation id of a sensor.
    pub fn observation_of(&self, sensor: &str) -> Result<ObservationId> {
        self.observation_of_sensor
            .get(sensor)
            .copied()
            .ok_or_else(|| Error::UnknownSensor {
                sensor: sensor.to_string(),
            })
    }

    /// An observation by id (`None` once removed).
    pub fn observation(&self, id: ObservationId) -> Option<&Observation> {
        self.observations
            .get(id.0 as usize)
            .and_then(Option::as_deref)
    }

    /// The observations at a frame.
    pub fn observations_at(&self, frame: FrameId) -> &[ObservationId] {
        self.observations_at
            .get(frame.0 as usize)
            .map_or(&[], Vec::as_slice)
    }

    /// All live observations with their ids.
    pub fn observations(&self) -> impl Iterator<Item = (ObservationId, &Observation)> {
        self.observations
            .iter()
            .enumerate()
            .filter_map(|(i, o)| o.as_deref().map(|o| (ObservationId(i as u32), o)))
    }

    /// Upper bound of observation ids ever given.
    pub fn observation_capacity(&self) -> usize {
        self.observations.len()
    }
}
