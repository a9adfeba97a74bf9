//! The interface every estimator of a view implements, and what it reports.

mod cycle;
mod history;
mod path;

pub use cycle::CycleEstimator;
pub(crate) use history::validate as validate_sample;

use crate::{Change, FrameId, Model, Pose, Result, Sample, Twist};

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
}

impl std::fmt::Display for Explanation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "view `{}`:", self.system)?;
        for e in &self.estimates {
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
        Ok(())
    }
}

/// An estimator of one world view: it hears every change of the logical model and every
/// sample its system receives, and keeps the view's Estimated Positions current.
pub trait Estimator: std::fmt::Debug + Send {
    /// Reacts to one change of the common model (already applied to `model`).
    fn on_change(&mut self, model: &Model, change: &Change);
    /// Takes a sample of an observation in this view (already validated by the view).
    fn on_sample(&mut self, model: &Model, sample: &Sample) -> Result<()>;
    /// The pose `from_from_to` and the twist of `to` relative to `from`, at the latest data.
    fn pose_and_twist(&self, model: &Model, from: FrameId, to: FrameId) -> Result<(Pose, Twist)>;
    /// The Estimated Positions, in creation order.
    fn estimates(&self, model: &Model) -> Vec<EstimateInfo>;
    /// Every estimate with its cycle, every unresolved logical relation with the reason.
    fn explain(&self, model: &Model) -> Explanation;
}
