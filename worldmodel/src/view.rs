//! World views and the world: one common logical model, one view per system.

use crate::estimator::{EstimateInfo, Estimator, Explanation};
use crate::{
    Change, Error, EstimatorKind, FrameId, Model, Observation, Pose, RelationId, RelationKind,
    Result, Sample, Twist,
};

/// One system's knowledge: the common logical model, the observations whose sensor data the
/// system has, and the Estimated Positions its estimator derived.
#[derive(Debug)]
pub struct WorldView {
    system: String,
    kind: EstimatorKind,
    estimator: Box<dyn Estimator>,
}

impl WorldView {
    fn build(model: &Model, system: &str, kind: EstimatorKind) -> Self {
        Self {
            system: system.to_string(),
            kind,
            estimator: kind.build(model, system),
        }
    }

    /// The system whose view this is.
    pub fn system(&self) -> &str {
        &self.system
    }

    /// The estimator this view runs.
    pub fn estimator_kind(&self) -> EstimatorKind {
        self.kind
    }

    /// The view's present time: the newest time stamp of any sample it took (`None` before
    /// the first).
    pub fn present_secs(&self) -> Option<f64> {
        self.estimator.present_secs()
    }

    /// The pose `from_from_to` at the view's present time (the cycle estimator: at its
    /// latest data), following geometric relations in either direction.
    pub fn pose(&self, model: &Model, from: FrameId, to: FrameId) -> Result<Pose> {
        self.estimator.pose(model, from, to)
    }

    /// The pose `from_from_to` at time `t_secs`, with the topology valid then (time-aware
    /// estimator; the cycle estimator refuses with [`Error::TimeQueryUnsupported`]).
    pub fn pose_at(&self, model: &Model, from: FrameId, to: FrameId, t_secs: f64) -> Result<Pose> {
        self.estimator
            .pose_at(model, from, to, t_secs)
            .map_err(|e| self.name_unsupported(e))
    }

    /// [`Error::TimeQueryUnsupported`] with this view's system and estimator.
    fn name_unsupported(&self, e: Error) -> Error {
        match e {
            Error::TimeQueryUnsupported { .. } => Error::TimeQueryUnsupported {
                system: self.system.clone(),
                estimator: self.kind.name().to_string(),
            },
            e => e,
        }
    }

    /// The pose and twist (of `to` relative to `from`, in `from`) at time `t_secs`.
    pub fn pose_and_twist_at(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
        t_secs: f64,
    ) -> Result<(Pose, Twist)> {
        self.estimator
            .pose_and_twist_at(model, from, to, t_secs)
            .map_err(|e| self.name_unsupported(e))
    }

    /// The pose `from_from_to` and the twist of `to` relative to `from` (in `from`).
    pub fn pose_and_twist(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
    ) -> Result<(Pose, Twist)> {
        self.estimator.pose_and_twist(model, from, to)
    }

    /// The Estimated Positions of this view.
    pub fn estimates(&self, model: &Model) -> Vec<EstimateInfo> {
        self.estimator.estimates(model)
    }

    /// Every estimate with its cycle; every unresolved relation with the reason.
    /// With the view's lint (a line per relation whose degrees of freedom no observation
    /// constrains, named as `x, y, roll, pitch of Origin -> Quad`).
    pub fn explain(&self, model: &Model) -> Explanation {
        let mut explanation = self.estimator.explain(model);
        explanation.lint = Some(crate::lint::lint_view(model, &self.system, self.kind, &[]));
        explanation
    }

    // ---- UKF additions ----

    fn name_system(&self, e: Error) -> Error {
        match e {
            Error::NoCovariance { .. } => Error::NoCovariance {
                system: self.system.clone(),
            },
            e => e,
        }
    }

    /// The pose `from_from_to` and its 6×6 covariance at the latest data: a right
    /// perturbation `from_from_to = estimate · Exp([δt; δθ])` in `to` (see
    /// [`crate::UkfEstimator`]). [`Error::NoCovariance`] for an estimator without.
    pub fn pose_with_covariance(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
    ) -> Result<(Pose, nalgebra::Matrix6<f64>)> {
        self.estimator
            .pose_with_covariance(model, from, to)
            .map_err(|e| self.name_system(e))
    }

    /// The mean and covariance of a logical relation's state variables at the latest data
    /// ([`RelationKind::state_variables`] order).
    pub fn relation_state(
        &self,
        model: &Model,
        relation: RelationId,
    ) -> Result<(nalgebra::DVector<f64>, nalgebra::DMatrix<f64>)> {
        self.estimator
            .relation_state(model, relation)
            .map_err(|e| self.name_system(e))
    }

    /// The view's independent filters (UKF; empty otherwise).
    pub fn filter_blocks(&self, model: &Model) -> Vec<crate::FilterBlock> {
        self.estimator.filter_blocks(model)
    }
}

/// The application's world: the common logical model and every system's view of it.
///
/// Every change goes through here: it is checked and applied to the model, then each view's
/// estimator reacts by itself. A failed call changes nothing.
///
/// # Example
/// ```
/// use worldmodel::{World, RelationKind, PlacementDof, ObservationKind, Pose, Sample, Measurement};
/// let mut world = World::new();
/// world.add_system("robot")?;
/// for f in ["Origin", "Sensor", "Baton"] { world.add_frame(f)?; }
/// world.add_relation("Origin", "Sensor", RelationKind::Static { transform: Pose::translation(1.0, 0.0, 0.0) })?;
/// world.add_relation("Origin", "Baton", RelationKind::Placement { dof: PlacementDof::Full, prior: None })?;
/// world.observe("laser", ObservationKind::Position, "Sensor", "Baton", vec![0.01; 3], &["robot"])?;
/// world.push_sample("robot", Sample::new(0.0, "laser", Measurement::Position([0.5, 0.0, 0.0].into())))?;
/// let origin_from_baton = world.pose("robot", "Origin", "Baton")?;
/// assert!((origin_from_baton.translation.vector.x - 1.5).abs() < 1e-12);
/// # Ok::<(), worldmodel::Error>(())
/// ```
#[derive(Debug, Default)]
pub struct World {
    model: Model,
    views: Vec<WorldView>,
}

impl World {
    /// An empty world.
    pub fn new() -> Self {
        Self::default()
    }

    /// A world over a complete model, one view per system, each derived once with the
    /// estimator the model chooses for it ([`Model::estimator_of`]).
    pub fn from_model(model: Model) -> Self {
        let views = model
            .systems()
            .iter()
            .map(|s| WorldView::build(&model, s, model.estimator_of(s)))
            .collect();
        Self { model, views }
    }

    /// The common logical model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The views, one per system.
    pub fn views(&self) -> &[WorldView] {
        &self.views
    }

    /// The view of a system.
    pub fn view(&self, system: &str) -> Result<&WorldView> {
        self.views
            .iter()
            .find(|v| v.system == system)
            .ok_or_else(|| Error::UnknownSystem {
                system: system.to_string(),
            })
    }

    fn view_index(&self, system: &str) -> Result<usize> {
        self.views
            .iter()
            .position(|v| v.system == system)
            .ok_or_else(|| Error::UnknownSystem {
                system: system.to_string(),
            })
    }

    fn broadcast(&mut self, change: &Change) {
        for view in &mut self.views {
            view.estimator.on_change(&self.model, change);
        }
    }

    fn broadcast_at(&mut self, change: &Change, t_secs: f64) {
        for view in &mut self.views {
            view.estimator.on_change_at(&self.model, change, t_secs);
        }
    }

    /// A change's stamp, checked before the model is touched.
    fn check_stamp(what: &str, t_secs: f64) -> Result<()> {
        if t_secs.is_finite() {
            Ok(())
        } else {
            Err(Error::NonFinite {
                what: format!("the time stamp of the change of {what}"),
            })
        }
    }

    /// Adds a system and its view, with the model's default estimator
    /// ([`Model::default_estimator`], the cycle estimator unless set).
    pub fn add_system(&mut self, system: &str) -> Result<()> {
        self.add_system_with(system, self.model.default_estimator())
    }

    /// Adds a system and its view running the estimator `kind` (recorded in the model).
    pub fn add_system_with(&mut self, system: &str, kind: EstimatorKind) -> Result<()> {
        self.model.add_system(system)?;
        self.model.set_system_estimator(system, kind)?;
        self.views.push(WorldView::build(&self.model, system, kind));
        Ok(())
    }

    /// Switches `system`'s view to the estimator `kind`, rebuilt from the model (its sample
    /// history starts empty); the choice is recorded in the model.
    pub fn set_estimator(&mut self, system: &str, kind: EstimatorKind) -> Result<()> {
        let index = self.view_index(system)?;
        self.model.set_system_estimator(system, kind)?;
        self.views[index] = WorldView::build(&self.model, system, kind);
        Ok(())
    }

    /// Adds a frame.
    pub fn add_frame(&mut self, name: &str) -> Result<FrameId> {
        let (id, change) = self.model.add_frame(name)?;
        self.broadcast(&change);
        Ok(id)
    }

    /// Adds a logical relation; every view re-derives what it affects.
    pub fn add_relation(&mut self, from: &str, to: &str, kind: RelationKind) -> Result<RelationId> {
        let (id, change) = self.model.add_relation(from, to, kind)?;
        self.broadcast(&change);
        Ok(id)
    }

    /// Removes the logical relation between two frames; estimates that used it go.
    pub fn remove_relation(&mut self, from: &str, to: &str) -> Result<()> {
        let change = self.model.remove_relation(from, to)?;
        self.broadcast(&change);
        Ok(())
    }

    /// [`World::remove_relation`] as its maker stamped it at `t_secs` (the samples' clock),
    /// for a change that reaches this world later than it was made (another process made
    /// it: the application over a network). A view whose estimator holds a time-indexed
    /// topology (the time-aware one) starts the change's epoch at the stamp when its samples
    /// have already passed it, so those stamped after it are read with the new topology, as
    /// in a view the change had reached at once; a stamp ahead of the view's present takes
    /// effect at the present. The cycle estimator and the UKF have no time-indexed topology:
    /// for them it is [`World::remove_relation`].
    ///
    /// # Errors
    /// A stamp that is not finite ([`Error::NonFinite`]); those of
    /// [`World::remove_relation`]. The model is left as it was.
    pub fn remove_relation_at(&mut self, from: &str, to: &str, t_secs: f64) -> Result<()> {
        Self::check_stamp(&format!("`{from}` -> `{to}`"), t_secs)?;
        let change = self.model.remove_relation(from, to)?;
        self.broadcast_at(&change, t_secs);
        Ok(())
    }

    /// [`World::add_relation_with_noise`] stamped at `t_secs`; see
    /// [`World::remove_relation_at`].
    ///
    /// # Errors
    /// As [`World::remove_relation_at`] and [`World::add_relation_with_noise`].
    pub fn add_relation_with_noise_at(
        &mut self,
        from: &str,
        to: &str,
        kind: RelationKind,
        noise: crate::RelationNoise,
        t_secs: f64,
    ) -> Result<RelationId> {
        Self::check_stamp(&format!("`{from}` -> `{to}`"), t_secs)?;
        let (id, change) = self
            .model
            .add_relation_with_noise(from, to, kind, Some(noise))?;
        self.broadcast_at(&change, t_secs);
        Ok(id)
    }

    /// Adds an observation.
    pub fn add_observation(&mut self, observation: Observation) -> Result<()> {
        let (_, change) = self.model.add_observation(observation)?;
        self.broadcast(&change);
        Ok(())
    }

    /// Adds an observation from frame names; see [`Model::observe`].
    pub fn observe(
        &mut self,
        sensor: &str,
        kind: crate::ObservationKind,
        from: &str,
        to: &str,
        noise_std: Vec<f64>,
        systems: &[&str],
    ) -> Result<()> {
        let (_, change) = self
            .model
            .observe(sensor, kind, from, to, noise_std, systems)?;
        self.broadcast(&change);
        Ok(())
    }

    /// Removes the observation of a sensor.
    pub fn remove_observation(&mut self, sensor: &str) -> Result<()> {
        let change = self.model.remove_observation(sensor)?;
        self.broadcast(&change);
        Ok(())
    }

    /// Delivers a sample to `system`'s view. It must be a sensor of that view, of the
    /// observation's kind, finite; the cycle estimator takes it only if newer than the latest
    /// of its sensor ([`Error::StaleSample`]), the time-aware one if inside its window and
    /// not conflicting with a held sample of the same stamp.
    pub fn push_sample(&mut self, system: &str, sample: Sample) -> Result<()> {
        let index = self.view_index(system)?;
        let id = self.check_sample(system, &sample)?;
        self.views[index]
            .estimator
            .on_sample_owned(&self.model, id, sample)
    }

    /// The pose `from_from_to` in `system`'s view, frames by name.
    pub fn pose(&self, system: &str, from: &str, to: &str) -> Result<Pose> {
        let (a, b) = (self.model.frame(from)?, self.model.frame(to)?);
        self.view(system)?.pose(&self.model, a, b)
    }

    /// The pose and twist in `system`'s view, frames by name.
    pub fn pose_and_twist(&self, system: &str, from: &str, to: &str) -> Result<(Pose, Twist)> {
        let (a, b) = (self.model.frame(from)?, self.model.frame(to)?);
        self.view(system)?.pose_and_twist(&self.model, a, b)
    }

    /// The pose `from_from_to` in `system`'s view at time `t_secs`, frames by name.
    ///
    /// # Example
    /// ```
    /// use worldmodel::{World, EstimatorKind, Error};
    /// let mut world = World::new();
    /// world.add_system_with("fast", EstimatorKind::Cycle)?;
    /// world.add_frame("A")?;
    /// world.add_frame("B")?;
    /// let err = world.pose_at("fast", "A", "B", 0.0).unwrap_err();
    /// assert!(matches!(err, Error::TimeQueryUnsupported { .. }));
    /// # Ok::<(), Error>(())
    /// ```
    pub fn pose_at(&self, system: &str, from: &str, to: &str, t_secs: f64) -> Result<Pose> {
        let (a, b) = (self.model.frame(from)?, self.model.frame(to)?);
        self.view(system)?.pose_at(&self.model, a, b, t_secs)
    }

    /// The pose and twist in `system`'s view at time `t_secs`, frames by name.
    pub fn pose_and_twist_at(
        &self,
        system: &str,
        from: &str,
        to: &str,
        t_secs: f64,
    ) -> Result<(Pose, Twist)> {
        let (a, b) = (self.model.frame(from)?, self.model.frame(to)?);
        self.view(system)?
            .pose_and_twist_at(&self.model, a, b, t_secs)
    }

    /// The explanation of `system`'s view.
    pub fn explain(&self, system: &str) -> Result<Explanation> {
        Ok(self.view(system)?.explain(&self.model))
    }

    // ---- UKF additions: covariance queries, batches (the estimator is chosen above) ----

    /// A world over a complete model whose views all run the estimator `kind`.
    pub fn from_model_with(model: Model, kind: EstimatorKind) -> Self {
        let views = model
            .systems()
            .iter()
            .map(|s| WorldView::build(&model, s, kind))
            .collect();
        Self { model, views }
    }

    /// Adds a logical relation with the prior and process noise of its state variables; see
    /// [`Model::add_relation_with_noise`].
    pub fn add_relation_with_noise(
        &mut self,
        from: &str,
        to: &str,
        kind: RelationKind,
        noise: crate::RelationNoise,
    ) -> Result<RelationId> {
        let (id, change) = self
            .model
            .add_relation_with_noise(from, to, kind, Some(noise))?;
        self.broadcast(&change);
        Ok(id)
    }

    /// Delivers several samples to `system`'s view at once (all checked first; all or none
    /// taken). The UKF updates each filter once per time stamp with all of them.
    pub fn push_samples(&mut self, system: &str, samples: &[Sample]) -> Result<()> {
        let index = self.view_index(system)?;
        for sample in samples {
            self.check_sample(system, sample)?;
        }
        self.views[index].estimator.on_samples(&self.model, samples)
    }

    /// A sample's checks before any view takes it: known sensor, finite values, normalized
    /// rotations, the observation's kind, and a sensor of `system`'s view.
    fn check_sample(&self, system: &str, sample: &Sample) -> Result<crate::ObservationId> {
        let id = crate::estimator::validate_sample(&self.model, sample)?;
        let in_view = self
            .model
            .observation(id)
            .is_some_and(|o| o.systems.iter().any(|s| s == system));
        if in_view {
            Ok(id)
        } else {
            Err(Error::SensorNotInView {
                sensor: sample.sensor.to_string(),
                system: system.to_string(),
            })
        }
    }

    /// The pose `from_from_to` and its 6×6 covariance in `system`'s view, frames by name;
    /// see [`WorldView::pose_with_covariance`].
    pub fn pose_with_covariance(
        &self,
        system: &str,
        from: &str,
        to: &str,
    ) -> Result<(Pose, nalgebra::Matrix6<f64>)> {
        let (a, b) = (self.model.frame(from)?, self.model.frame(to)?);
        self.view(system)?.pose_with_covariance(&self.model, a, b)
    }

    /// The mean and covariance of the state variables of the logical relation between
    /// `from` and `to` in `system`'s view (for a planar placement `[x, y, yaw]`); see
    /// [`WorldView::relation_state`].
    pub fn relation_state(
        &self,
        system: &str,
        from: &str,
        to: &str,
    ) -> Result<(nalgebra::DVector<f64>, nalgebra::DMatrix<f64>)> {
        let id = self.model.relation_between_names(from, to)?;
        self.view(system)?.relation_state(&self.model, id)
    }

    /// The independent filters of `system`'s view (UKF; empty for the cycle estimator).
    pub fn filter_blocks(&self, system: &str) -> Result<Vec<crate::FilterBlock>> {
        Ok(self.view(system)?.filter_blocks(&self.model))
    }
}
