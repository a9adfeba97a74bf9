//! The interface every estimator of a view implements, and what it reports.
//!
//! Every estimator shares the cycle structure of Algorithm 1 (`estimator/structure.rs`) and
//! differs only in how it evaluates it: [`CycleEstimator`] composes the latest sample of
//! each sensor, [`TimeAwareEstimator`] samples of one consistent time (paper §4.2).

mod cycle;
mod history;
mod path;
mod structure;
mod time_aware;
pub(crate) mod ukf;

pub use cycle::CycleEstimator;
pub(crate) use history::validate as validate_sample;
pub(crate) use path::FrameMap;
pub use time_aware::{TimeAwareConfig, TimeAwareEstimator};
pub use ukf::{FilterBlock, UkfEstimator, UkfParameters};

use crate::{Change, Error, FrameId, Model, Pose, Result, Sample, Twist};

/// Which estimator a view runs (model file: `[model] estimator = "..."`, per system in
/// `[model.estimators]`).
///
/// # Example
/// ```
/// use worldmodel::EstimatorKind;
/// let kind: EstimatorKind = "time-aware".parse()?;
/// assert_eq!(kind, EstimatorKind::TimeAware);
/// assert_eq!(kind.name(), "time_aware");
/// # Ok::<(), worldmodel::Error>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum EstimatorKind {
    /// Algorithm 1 on the latest samples (paper §4.1): cheap, assumes precise data that are
    /// always present; for a resource-constrained system.
    #[default]
    Cycle,
    /// Algorithm 1 evaluated on one consistent time snapshot of bounded sample histories,
    /// Dynamic Connections extrapolated with constant velocity (paper §4.2).
    TimeAware,
    /// The UKF estimator (Alg. 2, paper §4.3): noise, partial observations, partitioned
    /// filters.
    Ukf,
}

impl EstimatorKind {
    /// Every kind, in declaration order.
    pub const ALL: [EstimatorKind; 3] = [
        EstimatorKind::Cycle,
        EstimatorKind::TimeAware,
        EstimatorKind::Ukf,
    ];

    /// The name used in model files and on the command line: `cycle`, `time_aware`, `ukf`.
    pub fn name(&self) -> &'static str {
        match self {
            EstimatorKind::Cycle => "cycle",
            EstimatorKind::TimeAware => "time_aware",
            EstimatorKind::Ukf => "ukf",
        }
    }

    /// A fresh estimator of this kind for `system`'s view of `model`, derived.
    pub fn build(&self, model: &Model, system: &str) -> Box<dyn Estimator> {
        match self {
            EstimatorKind::Cycle => Box::new(CycleEstimator::new(model, system)),
            EstimatorKind::TimeAware => Box::new(TimeAwareEstimator::with_config(
                model,
                system,
                model.time_aware_config(),
            )),
            EstimatorKind::Ukf => Box::new(UkfEstimator::new(model, system)),
        }
    }
}

impl std::fmt::Display for EstimatorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for EstimatorKind {
    type Err = Error;

    /// Accepts `cycle`, `time_aware`, `time-aware` and `ukf`.
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "cycle" => Ok(EstimatorKind::Cycle),
            "time_aware" | "time-aware" => Ok(EstimatorKind::TimeAware),
            "ukf" => Ok(EstimatorKind::Ukf),
            _ => Err(Error::UnknownEstimator {
                name: s.to_string(),
            }),
        }
    }
}

/// Index of an Estimated Position in one view; never reused within that view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct EstimateId(pub u32);

/// One step of a geometric sequence (the paper's gseq).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Step {
    /// A Fixed Position (the relation's known transform).
    Fixed(crate::RelationId),
    /// Another Estimated Position of the same view.
    Estimate(EstimateId),
    /// An observation's latest sensor value.
    Observation(crate::ObservationId),
}

/// An Estimated Position as a view reports it: the frames it joins, the logical relations
/// it stands for and the cycle that gives it.
#[derive(Clone, Debug, PartialEq)]
pub struct EstimateInfo {
    /// Its id in the view.
    pub id: EstimateId,
    /// Start frame name.
    pub from: String,
    /// End frame name.
    pub to: String,
    /// The logical relations it estimates, as `from -> to` names, in order.
    pub logical: Vec<String>,
    /// The geometric sequence (fixed positions, estimates, observations) it is computed
    /// from, each as `kind from -> to` (`~` marks a step followed backwards).
    pub geometric: Vec<String>,
    /// The ids of the logical relations it estimates.
    pub relations: Vec<crate::RelationId>,
    /// The ids of the Fixed Positions' relations its gseq uses.
    pub fixed: Vec<crate::RelationId>,
    /// The sensors whose observations its gseq uses directly.
    pub sensors: Vec<String>,
    /// The estimates its gseq uses.
    pub uses: Vec<EstimateId>,
    /// Its value is the Placement's prior (no cycle resolves the relation; `geometric` is
    /// `["prior"]`).
    pub prior: bool,
}

/// Why a logical relation has no estimate, and what would give it one.
#[derive(Clone, Debug, PartialEq)]
pub struct Unresolved {
    /// The relation as `from -> to`.
    pub relation: String,
    /// The explanation, naming the frames between which an observation would close a cycle.
    pub reason: String,
}

/// The explanation of a view: every estimate with its cycle, every relation left unresolved.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Explanation {
    /// The view's system.
    pub system: String,
    /// The estimates.
    pub estimates: Vec<EstimateInfo>,
    /// The logical relations without any geometric relation.
    pub unresolved: Vec<Unresolved>,
    /// What the view can and cannot derive from the model alone ([`crate::World::lint`]
    /// without declared queries); `None` from an estimator, set by the view.
    pub lint: Option<crate::ViewLint>,
}

impl std::fmt::Display for Explanation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "view `{}`:", self.system)?;
        for e in &self.estimates {
            if e.prior {
                writeln!(
                    f,
                    "  estimate {} -> {} for [{}] from its prior (no cycle)",
                    e.from,
                    e.to,
                    e.logical.join(", ")
                )?;
                continue;
            }
            writeln!(
                f,
                "  estimate {} -> {} for [{}] from cycle [{}]",
                e.from,
                e.to,
                e.logical.join(", "),
                e.geometric.join(", ")
            )?;
        }
        for u in &self.unresolved {
            writeln!(f, "  unresolved {}: {}", u.relation, u.reason)?;
        }
        if let Some(lint) = &self.lint {
            for line in lint.lines() {
                writeln!(f, "  {line}")?;
            }
        }
        Ok(())
    }
}

/// An estimator of one world view: it hears every change of the logical model and every
/// sample its system receives, and keeps the view's Estimated Positions current.
pub trait Estimator: std::fmt::Debug + Send {
    /// Reacts to one change of the common model (already applied to `model`).
    fn on_change(&mut self, model: &Model, change: &Change);
    /// [`Estimator::on_change`] of a change its maker stamped at `t_secs` (the samples'
    /// clock), which may reach the view after samples stamped later than it. An estimator
    /// with a time-indexed topology starts the change's epoch at that stamp, within what
    /// it holds (see [`crate::World::remove_relation_at`]); the default ignores the stamp:
    /// the change holds from the view's present on.
    fn on_change_at(&mut self, model: &Model, change: &Change, t_secs: f64) {
        let _ = t_secs;
        self.on_change(model, change);
    }
    /// Takes a sample of an observation in this view (already validated by the view).
    fn on_sample(&mut self, model: &Model, sample: &Sample) -> Result<()>;
    /// [`Estimator::on_sample`] of a sample the view validated as one of observation `id`
    /// (the view found the id: an estimator may take it instead of looking the sensor up
    /// again). The default ignores `id`.
    fn on_sample_of(
        &mut self,
        model: &Model,
        id: crate::ObservationId,
        sample: &Sample,
    ) -> Result<()> {
        let _ = id;
        self.on_sample(model, sample)
    }
    /// [`Estimator::on_sample_of`] of a sample the view hands over: an estimator that keeps
    /// samples may keep its value without a copy. The default lends it to
    /// [`Estimator::on_sample_of`].
    fn on_sample_owned(
        &mut self,
        model: &Model,
        id: crate::ObservationId,
        sample: Sample,
    ) -> Result<()> {
        self.on_sample_of(model, id, &sample)
    }
    /// The pose `from_from_to` and the twist of `to` relative to `from` (in `from`) at the
    /// view's present time: the cycle estimator answers at its latest data, the time-aware
    /// one at the newest time stamp it has seen.
    fn pose_and_twist(&self, model: &Model, from: FrameId, to: FrameId) -> Result<(Pose, Twist)>;
    /// The pose of [`Estimator::pose_and_twist`] alone (an estimator may skip the twist;
    /// the default takes it from `pose_and_twist`).
    fn pose(&self, model: &Model, from: FrameId, to: FrameId) -> Result<Pose> {
        Ok(self.pose_and_twist(model, from, to)?.0)
    }
    /// The pose of [`Estimator::pose_and_twist_at`] alone (an estimator may skip the
    /// twist; the default takes it from `pose_and_twist_at`).
    fn pose_at(&self, model: &Model, from: FrameId, to: FrameId, t_secs: f64) -> Result<Pose> {
        Ok(self.pose_and_twist_at(model, from, to, t_secs)?.0)
    }
    /// The pose and twist at time `t_secs` (seconds, the samples' clock), with the topology
    /// valid then. Estimators without sample histories refuse with
    /// [`Error::TimeQueryUnsupported`] (the default).
    fn pose_and_twist_at(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
        t_secs: f64,
    ) -> Result<(Pose, Twist)> {
        let _ = (model, from, to, t_secs);
        Err(Error::TimeQueryUnsupported {
            system: String::new(),
            estimator: "this".to_string(),
        })
    }
    /// The view's present time: the newest time stamp of any sample it took.
    fn present_secs(&self) -> Option<f64> {
        None
    }
    /// The Estimated Positions, in creation order.
    fn estimates(&self, model: &Model) -> Vec<EstimateInfo>;
    /// Every estimate with its cycle, every unresolved logical relation with the reason.
    fn explain(&self, model: &Model) -> Explanation;

    // ---- UKF additions (defaults for estimators without them) ----

    /// Takes several samples (already validated by the view) at once: all or none. The
    /// default takes them one by one; the UKF updates a filter once with every sample of the
    /// same time stamp.
    fn on_samples(&mut self, model: &Model, samples: &[Sample]) -> Result<()> {
        for sample in samples {
            self.on_sample(model, sample)?;
        }
        Ok(())
    }

    /// The pose `from_from_to` with its 6×6 covariance (convention: see the UKF estimator's
    /// documentation, a right perturbation `[δt; δθ]` in `to`). Estimators without
    /// covariance answer [`crate::Error::NoCovariance`].
    fn pose_with_covariance(
        &self,
        _model: &Model,
        _from: FrameId,
        _to: FrameId,
    ) -> Result<(Pose, nalgebra::Matrix6<f64>)> {
        Err(crate::Error::NoCovariance {
            system: String::new(),
        })
    }

    /// The mean and covariance of a logical relation's state variables
    /// ([`crate::RelationKind::state_variables`]). Estimators without covariance answer
    /// [`crate::Error::NoCovariance`].
    fn relation_state(
        &self,
        _model: &Model,
        _relation: crate::RelationId,
    ) -> Result<(nalgebra::DVector<f64>, nalgebra::DMatrix<f64>)> {
        Err(crate::Error::NoCovariance {
            system: String::new(),
        })
    }

    /// The independent filters of the view (empty for estimators without filters).
    fn filter_blocks(&self, _model: &Model) -> Vec<FilterBlock> {
        Vec::new()
    }
}
