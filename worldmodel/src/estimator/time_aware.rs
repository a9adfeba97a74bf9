//! The time-aware estimator (paper §4.2): Algorithm 1's cycles, evaluated on one consistent
//! time snapshot of bounded sample histories.
//!
//! - **Cycles**: the same structure as the cycle estimator (`estimator/structure.rs`).
//! - **History**: every sensor keeps its samples of the last [`TimeAwareConfig::window_secs`]
//!   (and always its newest two), ordered by stamp: late and out-of-order samples that are
//!   correctly stamped go where they belong.
//! - **Consistent time**: an estimate is evaluated at the newest time `t_c ≤ t` at which
//!   every observation it depends on (directly or through other estimates) has data. A
//!   sensor has data at a time that lies on one of its samples or between two samples at
//!   most [`TimeAwareConfig::consistency_secs`] apart (interpolated: linear position, slerp
//!   rotation); a longer gap is a dropout. The twist of a sensor is the finite difference of
//!   the segment the time lies on.
//! - **Bringing to the query time**: an estimate whose lseq holds a Dynamic Connection is
//!   extrapolated from `t_c` to `t` with constant velocity (its linear velocity and its
//!   angular velocity about its origin, both in its `from` frame, held); Placements and
//!   Static Connections are held constant (they change only to correct measurement errors):
//!   an estimate of those alone keeps the value of its last consistent snapshot however old
//!   its data (a Start Position through Vicon in a Vicon outage, a baton in a gripper that
//!   the laser no longer sees). Extrapolation stops at each observation's `max_age_secs`
//!   ([`Error::StaleSensor`] names the sensor and its last sample). A Placement with a
//!   prior that no consistent snapshot has corrected yet (no data yet, or none at one
//!   time since it was added) is at its prior.
//! - **Present time**: the newest stamp of any sample it took; [`Estimator::pose_and_twist`]
//!   answers at that time.
//! - **Topology history**: a change of the model at present time `T` starts a new epoch; a
//!   query at `t < T` uses the model and the cycles valid then (before a grasp the baton
//!   stands on the floor, after it it is in the gripper). A change stamped by its maker
//!   ([`Estimator::on_change_at`]) starts its epoch at its stamp when that lies behind the
//!   present (it reached the view after samples stamped later: over a network): the
//!   samples from its stamp on are read with the new topology, as in a view it reached at
//!   once. Epochs stay in order and a view holds none that starts after its present: the
//!   stamp is taken within [start of the current epoch, present], and a change that
//!   follows another with no sample between them starts with it (the model between the
//!   two was never the model of any sample). No answer blends two epochs;
//!   within an epoch, sensor signals (continuous) may be read from before its start, except
//!   by an estimate of a Placement added at its start: that one uses data from then on (a
//!   scan of the baton on the floor says nothing of where it sits in the gripper). Epochs
//!   older than the window are dropped.
//! - **Held values, evaluated lazily**: the value of each estimate at the present time is
//!   kept after every sample it depends on, for when its data later leave the window. A
//!   sample does not evaluate it when that value reads no held value (its inputs have a
//!   consistent time, and one at the earlier snapshot of its twist): it records the time of
//!   the value wanted (the estimate is *pending*), and the value is computed when it is
//!   needed (a query that falls back on it, a change of the model). It is bit for bit the
//!   value an evaluation at the sample gives: it is a function of the model and of its
//!   inputs' histories, and these stay as they were while it waits — the next sample of one
//!   of its inputs supersedes it by a value that also waits, or else is taken back, the
//!   pending values are computed, and it is taken again. Estimates whose value would read
//!   held values are evaluated at the sample, as before. The model changes only through
//!   [`Estimator::on_change`], which computes every pending value first, on the model of the
//!   samples (the epoch's snapshot).
//! - **Which pending values a sample computes**: only those it would otherwise alter and
//!   that are still wanted. A pending dependent of the sample whose outlook is to wait again
//!   is superseded: the eager scheme overwrites its held value with the value at the new
//!   present time, which is exactly the new pending one, so the old one is never read —
//!   unless an evaluation of this same sample reads held values (an estimate that reads
//!   held values, evaluated at once, reads them as they were before the sample). Hence:
//!   when some dependent reads held values, every pending dependent is computed first (as
//!   the eager scheme has them all); otherwise only the pending dependents whose evaluation
//!   now fails (they keep their old value, which the new sample's history would alter).
//!   Pending values of estimates that do not depend on the sample wait on: their inputs'
//!   histories are untouched.
//! - **Bookkeeping cost**: the dependents of each observation are listed once per structure
//!   (the structure changes only in [`Estimator::on_change`]); held values are keyed by a
//!   multiplicative hash, pending ones have a slot per estimate id; each sensor's history is
//!   one contiguous buffer, searched from its newest samples, where nearly every search
//!   ends, with the same result as a binary search; a sample the view hands over
//!   ([`Estimator::on_sample_owned`]) is kept without a copy of its value.
//! - **Outlooks from the last one**: the outlook of a dependent (can it wait, see
//!   `TimeAwareEstimator::outlook`) needs its consistent time `t_c` at the present time,
//!   the segments its inputs' twists span there, and whether its inputs have a consistent
//!   time at `t_c − span`. Each input's data cover a set of times (its stamps and the gaps
//!   of at most [`TimeAwareConfig::consistency_secs`] between neighbours), none after its
//!   newest stamp; `t_c` is the newest time `≤ t` in all the sets, and the search finds
//!   exactly that (it steps only over times that some set lacks). Only a sample of one of
//!   an estimate's inputs changes those sets, and every such sample finds the estimate's
//!   outlook, so each outlook starts from what the last one found. A sample of input `k`
//!   adds to `k`'s set (a new stamp splits a gap into two no longer ones: float
//!   subtraction is monotone) and takes from it only times before `k`'s oldest sample
//!   kept. So when the last `t_c` is not before that oldest sample it is still in every
//!   set, and no later time is when it equals the earliest newest stamp of the inputs
//!   (every set ends at its input's newest stamp; after a late sample of `k`, that may be
//!   `k`'s own), or when one input has a sample on it and its next one more than
//!   [`TimeAwareConfig::consistency_secs`] later and after that earliest newest stamp (a
//!   gap past the end of another set: the input on whose sample before a gap the last
//!   search stopped, a 10 Hz laser's, is the one looked at): `t_c` stands; the other
//!   inputs' segments at it stand, `k`'s is looked up again. Likewise a time found in
//!   every set at the earlier check (a witness) stays one while it is not before `k`'s
//!   oldest sample, and one not after `t_c − span` answers that check. Otherwise the searches are made anew. An estimate of one input
//!   has it in closed form: `t_c` is the input's newest stamp, its span the segment ending
//!   there, and it has data at `t_c − span` when its oldest sample is not later. A search
//!   from a time not before any input's newest stamp (the present time) starts at the
//!   earliest of those stamps, where its first pass would take it. What the
//!   outlooks found is forgotten whenever a history changes otherwise (a change of the
//!   model, a removed observation's samples leaving the window).
//! - **Queries between samples**: an estimate's value at a time is remembered until the
//!   estimator's state next changes (a sample, a change of the model): the queries of one
//!   control tick share their estimates, computed once, bit for bit as if computed again
//!   (see `Memo`).

use std::collections::VecDeque;
use std::sync::Arc;

use super::cycle::sample_pose;
use super::history::{Coverage, History, Stamped};
use super::structure::Estimate;
use super::structure::Structure;
use super::{EstimateId, EstimateInfo, Estimator, Explanation, FrameMap, Step};
use crate::{
    Change, Error, FrameId, Measurement, Model, ObservationId, Pose, Result, Sample, Twist,
};

mod epochs;
mod evaluate;
mod held;
mod search;

/// Parameters of the time-aware estimator (model file: the `[model.time_aware]` table).
///
/// The defaults are those of the paper's original implementation: a 0.35 s window and a
/// 0.05 s consistency range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeAwareConfig {
    /// How far back (seconds before the newest stamp) samples are kept and queries answered.
    pub window_secs: f64,
    /// The widest gap between two samples of a sensor that is interpolated across; a longer
    /// gap is a dropout (times inside it have no data of that sensor).
    pub consistency_secs: f64,
    /// How far ahead of the newest stamp a sample (or a query) may be; further is refused.
    pub max_future_secs: f64,
}

impl Default for TimeAwareConfig {
    fn default() -> Self {
        Self {
            window_secs: 0.35,
            consistency_secs: 0.05,
            max_future_secs: 1.0,
        }
    }
}

impl TimeAwareConfig {
    /// Checks the parameters: finite and positive, the consistency range within the window.
    pub fn validate(&self) -> Result<()> {
        for (what, v) in [
            ("window_secs", self.window_secs),
            ("consistency_secs", self.consistency_secs),
            ("max_future_secs", self.max_future_secs),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::InvalidParameter {
                    what: format!("time_aware.{what}"),
                    reason: format!("must be a positive number of seconds, not {v}"),
                });
            }
        }
        if self.consistency_secs > self.window_secs {
            return Err(Error::InvalidParameter {
                what: "time_aware.consistency_secs".to_string(),
                reason: "must not exceed window_secs".to_string(),
            });
        }
        Ok(())
    }
}

/// An estimate's value at its consistent time.
#[derive(Clone, Copy, Debug)]
struct Held {
    t_c_secs: f64,
    pose: Pose,
    twist: Twist,
}

/// How an estimate's twist is obtained (see `TimeAwareEstimator::evaluate`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Rates {
    /// From two consistent snapshots (what queries and the extrapolation use).
    Consistent,
    /// Composed from the steps' own twists (the steps of an earlier snapshot, whose poses
    /// alone are wanted, but which may be extrapolated).
    Composed,
    /// None: a pose query (zero twists, except where an estimate is extrapolated: there its
    /// twist is the consistent one).
    PoseOnly,
}

/// What evaluating an estimate at the present time does (see
/// `TimeAwareEstimator::outlook`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Outlook {
    /// It fails (no consistent time).
    Fails,
    /// It succeeds and reads no held value: it may wait.
    Waits,
    /// It reads held values (as they are before the sample): evaluated at once.
    ReadsHeld,
}

/// What the last outlook of an estimate found of its inputs' consistent times (see
/// `TimeAwareEstimator::outlook`): kept from one sample of its inputs to the next.
#[derive(Clone, Debug)]
struct Consistent {
    /// The consistent time `t_c` at the present time then.
    t_c_secs: f64,
    /// Per input (in the estimate's order): the segment its twist spans at `t_c`.
    segments: Vec<f64>,
    /// A time at which every input has data, found by the check at `t_c − span` (none:
    /// not known).
    witness_secs: Option<f64>,
    /// The input (its index in the estimate's order) on whose sample before a gap the last
    /// search stopped (none: it stopped at the earliest newest stamp).
    limit: Option<usize>,
}

/// A topology valid from `start_secs` until the next epoch's start.
#[derive(Clone, Debug)]
struct Epoch {
    start_secs: f64,
    model: Arc<Model>,
    structure: Arc<Structure>,
}

/// The time-aware estimator of one system's view. See the module documentation.
///
/// # Example
/// ```
/// use worldmodel::{World, EstimatorKind, RelationKind, PlacementDof, ObservationKind, Pose, Sample, Measurement};
/// let mut world = World::new();
/// world.add_system_with("robot", EstimatorKind::TimeAware)?;
/// for f in ["Origin", "Sensor", "Baton"] { world.add_frame(f)?; }
/// world.add_relation("Origin", "Sensor", RelationKind::Static { transform: Pose::identity() })?;
/// world.add_relation("Origin", "Baton", RelationKind::Placement { dof: PlacementDof::Full, prior: None })?;
/// world.observe("laser", ObservationKind::Position, "Sensor", "Baton", vec![0.01; 3], &["robot"])?;
/// // Samples arrive out of order; both are kept where their stamps belong.
/// world.push_sample("robot", Sample::new(0.02, "laser", Measurement::Position([2.0, 0.0, 0.0].into())))?;
/// world.push_sample("robot", Sample::new(0.00, "laser", Measurement::Position([1.0, 0.0, 0.0].into())))?;
/// let mid = world.pose_at("robot", "Origin", "Baton", 0.01)?;
/// assert!((mid.translation.vector.x - 1.5).abs() < 1e-12);
/// # Ok::<(), worldmodel::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct TimeAwareEstimator {
    config: TimeAwareConfig,
    structure: Arc<Structure>,
    /// Start of the current epoch (`None`: since the beginning).
    current_start: Option<f64>,
    /// The model of the current epoch, taken at the first sample after a change.
    snapshot: Option<Arc<Model>>,
    snapshot_stale: bool,
    past: VecDeque<Epoch>,
    history: History,
    /// Observations removed from the model, with the present time then (their samples are
    /// kept for past epochs while those are in the window).
    removed: Vec<(ObservationId, f64)>,
    /// Per estimate: its value at the newest consistent time reached so far (for a pending
    /// estimate: the value before it became pending).
    held: FrameMap<EstimateId, Held>,
    /// Estimates whose held value is that at this present time, not computed yet (see the
    /// module documentation: the value reads no held value; it is computed on the current
    /// epoch's structure and model snapshot).
    pending: IdSlots<f64>,
    /// Placements added while the view had samples, with the present time then: an
    /// estimate of one uses no data from before it (the situation it states began then).
    placed: Vec<(crate::RelationId, f64)>,
    /// Per observation id: the estimates (not priors) whose inputs hold it, in id order, as
    /// of the current structure (`None`: not listed yet; cleared at every change, the only
    /// time the structure changes).
    dependents: Vec<Option<Dependents>>,
    /// A buffer for [`TimeAwareEstimator::take`] (the outlooks of a sample's dependents).
    outlooks: Vec<Outlook>,
    /// Per estimate of more than one input: what its last outlook found (see
    /// `TimeAwareEstimator::outlook`); emptied whenever a history changes other than by
    /// [`TimeAwareEstimator::take`] and at every change of the model.
    consistent: IdSlots<Consistent>,
    /// The estimates' values queried since the state last changed.
    memo: Memo,
    /// Whether [`TimeAwareEstimator::estimate_at`] may use the memo: off while a sample or
    /// a change is taken (the histories and held values change between its evaluations).
    memo_on: bool,
}

/// Values per estimate id, one slot per id (ids are small, given in order and never
/// reused): the pending values and the outlooks' records, which every sample of an input
/// looks up for each of its dependents, without hashing the id.
#[derive(Clone, Debug)]
struct IdSlots<T> {
    slots: Vec<Option<T>>,
}

impl<T> Default for IdSlots<T> {
    fn default() -> Self {
        Self { slots: Vec::new() }
    }
}

impl<T> IdSlots<T> {
    fn get(&self, id: &EstimateId) -> Option<&T> {
        self.slots.get(id.0 as usize)?.as_ref()
    }

    fn contains_key(&self, id: &EstimateId) -> bool {
        self.get(id).is_some()
    }

    /// The value of `id`, `make` put in first when it has none.
    fn get_or_insert_with(&mut self, id: EstimateId, make: impl FnOnce() -> T) -> &mut T {
        let index = id.0 as usize;
        if self.slots.len() <= index {
            self.slots.resize_with(index + 1, || None);
        }
        self.slots[index].get_or_insert_with(make)
    }

    fn insert(&mut self, id: EstimateId, value: T) {
        let index = id.0 as usize;
        if self.slots.len() <= index {
            self.slots.resize_with(index + 1, || None);
        }
        self.slots[index] = Some(value);
    }

    fn remove(&mut self, id: &EstimateId) -> Option<T> {
        self.slots.get_mut(id.0 as usize)?.take()
    }

    fn clear(&mut self) {
        self.slots.clear();
    }

    /// The ids with a value, in id order.
    fn ids(&self) -> impl Iterator<Item = EstimateId> + '_ {
        self.slots
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_some())
            .filter_map(|(i, _)| u32::try_from(i).ok().map(EstimateId))
    }

    #[cfg(test)]
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.slots.iter().filter(|v| v.is_some()).count()
    }
}

/// The estimates (not priors) that depend on one observation, with their ids, in id order.
type Dependents = Arc<[(EstimateId, Arc<Estimate>)]>;

/// What an estimate's value at a time is asked with: the model and structure by address
/// (the current ones, or a held epoch's, which stay put while the memo lives), the
/// estimate, the time's bits and the rates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct MemoKey {
    model: usize,
    structure: usize,
    id: EstimateId,
    t_bits: u64,
    rates: Rates,
}

/// The values (or errors) of estimates asked for since the estimator's state last changed:
/// a control tick asks many queries at the same present time whose paths share estimates
/// (a robot's base, the baton), and every metric queries them again. An estimate's value is
/// a function of the model, the structure, the time, the rates and the estimator's state
/// (histories, held and pending values), which changes only in [`Estimator::on_sample`] and
/// [`Estimator::on_change`]; both empty the memo, and every change of the model reaches the
/// estimator through `on_change`. So a remembered value is bit for bit the one computed
/// again. Bounded (emptied when full); a clone starts empty.
#[derive(Default)]
struct Memo(std::sync::Mutex<Vec<(MemoKey, Value)>>);

/// An estimate's value as a query gets it.
type Value = Result<(Pose, Twist)>;

impl Memo {
    const CAPACITY: usize = 64;

    fn get(&self, key: &MemoKey) -> Option<Value> {
        let entries = self.0.lock().ok()?;
        entries
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, value)| value.clone())
    }

    fn put(&self, key: MemoKey, value: &Value) {
        if let Ok(mut entries) = self.0.lock() {
            if entries.len() >= Self::CAPACITY {
                entries.clear();
            }
            entries.push((key, value.clone()));
        }
    }

    fn clear(&mut self) {
        if let Ok(entries) = self.0.get_mut() {
            entries.clear();
        }
    }
}

impl Clone for Memo {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl std::fmt::Debug for Memo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.0.lock().map_or(0, |m| m.len());
        write!(f, "Memo({n} values)")
    }
}

impl TimeAwareEstimator {
    /// A time-aware estimator with the default parameters.
    pub fn new(model: &Model, system: &str) -> Self {
        Self::with_config(model, system, TimeAwareConfig::default())
    }

    /// A time-aware estimator with the given parameters (invalid ones fall back to the
    /// defaults; [`Model::set_time_aware_config`] refuses them before they get here).
    pub fn with_config(model: &Model, system: &str, config: TimeAwareConfig) -> Self {
        let config = if config.validate().is_ok() {
            config
        } else {
            TimeAwareConfig::default()
        };
        Self {
            config,
            structure: Arc::new(Structure::new(model, system)),
            current_start: None,
            snapshot: None,
            snapshot_stale: true,
            past: VecDeque::new(),
            history: History::default(),
            removed: Vec::new(),
            held: FrameMap::default(),
            pending: IdSlots::default(),
            placed: Vec::new(),
            dependents: Vec::new(),
            outlooks: Vec::new(),
            consistent: IdSlots::default(),
            memo: Memo::default(),
            memo_on: true,
        }
    }

    /// Its parameters.
    pub fn config(&self) -> TimeAwareConfig {
        self.config
    }

    /// The number of samples of `sensor` it holds (bounded by the window).
    pub fn samples_held(&self, model: &Model, sensor: &str) -> Result<usize> {
        Ok(self.history.len(model.observation_of(sensor)?))
    }

    fn system(&self) -> &str {
        self.structure.system()
    }

    fn sensor_name(model: &Model, oid: ObservationId) -> String {
        model
            .observation(oid)
            .map_or_else(|| format!("#{}", oid.0), |o| o.sensor.clone())
    }

    /// Takes a sample into the history and keeps the value at the present time of the
    /// estimates that depend on its observation `oid` (for when their data leave the
    /// window): pending for those whose value reads no held value (the result is a function
    /// of histories that stay as they are while it waits), evaluated now for the others
    /// (those read the held values as they were before this sample, as when every estimate
    /// was evaluated at every sample).
    fn take(&mut self, model: &Model, oid: ObservationId, stamped: Stamped) {
        let deps = self.dependents_of(oid);
        let deps = &deps[..];
        let inserted = self.history.insert(oid, stamped, self.config.window_secs);
        let now = self.history.newest_secs().unwrap_or(f64::NEG_INFINITY);
        // One buffer for the outlooks of every sample, not one allocation each.
        let mut outlook = std::mem::take(&mut self.outlooks);
        let mut consistent = std::mem::take(&mut self.consistent);
        outlook.clear();
        outlook.extend(
            deps.iter()
                .map(|(id, e)| self.outlook(&mut consistent, *id, e, oid, now)),
        );
        self.consistent = consistent;
        // A pending value this sample alters, and that is not superseded by one that waits
        // in its place, or that an estimate evaluated now may read, is computed on the
        // histories it waits for: take the sample back, compute, take it again. Only the
        // evaluations of this sample that read held values read any (a pending dependent
        // whose outlook is to wait is superseded, as the eager evaluation overwrites it):
        // when none does, only the pending dependents that do not wait again are computed.
        let reads_held = outlook.contains(&Outlook::ReadsHeld);
        let must_settle = |this: &Self, id: &EstimateId, o: &Outlook| {
            (reads_held || *o != Outlook::Waits) && this.pending.contains_key(id)
        };
        if deps
            .iter()
            .zip(&outlook)
            .any(|((id, _), o)| must_settle(self, id, o))
            && let Some(stamped) = self.history.undo(inserted)
        {
            let settled: Vec<EstimateId> = deps
                .iter()
                .zip(&outlook)
                .filter(|((id, _), o)| must_settle(self, id, o))
                .map(|((id, _), _)| *id)
                .collect();
            self.settle(model, &settled);
            // The histories and the present time are again those the outlooks were found
            // on, and settling changes neither them nor the Placements: the outlooks stand.
            let _ = self.history.insert(oid, stamped, self.config.window_secs);
        }
        if self.snapshot_stale {
            self.snapshot = Some(Arc::new(model.clone()));
            self.snapshot_stale = false;
        }
        let mut updates = Vec::new();
        for ((id, e), o) in deps.iter().zip(&outlook) {
            if *o == Outlook::Waits {
                continue;
            }
            self.pending.remove(id);
            // An evaluation that fails changes nothing.
            if *o == Outlook::ReadsHeld
                && let Ok(h) = self.evaluate(model, &self.structure, e, now, Rates::Consistent)
            {
                updates.push((*id, h));
            }
        }
        if !updates.is_empty() {
            self.held.extend(updates);
        }
        for ((id, _), o) in deps.iter().zip(&outlook) {
            if *o == Outlook::Waits {
                self.pending.insert(*id, now);
            }
        }
        self.outlooks = outlook;
    }

    /// [`Estimator::on_sample`], the memo off.
    fn sample(&mut self, model: &Model, oid: ObservationId, sample: &Sample) -> Result<()> {
        self.sample_with(model, oid, sample, |s| s.value.clone())
    }

    /// [`TimeAwareEstimator::sample`], the value kept being `value(sample)` (a copy, or the
    /// sample's own when it is handed over).
    fn sample_with<S: std::borrow::Borrow<Sample>>(
        &mut self,
        model: &Model,
        oid: ObservationId,
        sample: S,
        value: impl FnOnce(S) -> Measurement,
    ) -> Result<()> {
        let stamp_secs = sample.borrow().stamp_secs;
        let fresh = self.history.check(
            oid,
            sample.borrow(),
            self.config.window_secs,
            self.config.max_future_secs,
        )?;
        if !fresh {
            return Ok(());
        }
        let pose = history_pose(model, oid, &sample.borrow().value)?;
        self.take(
            model,
            oid,
            Stamped {
                stamp_secs,
                value: value(sample),
                pose,
            },
        );
        self.prune();
        Ok(())
    }

    fn check_query_time(&self, t: f64) -> Result<()> {
        let out = |reason: String| Error::QueryTimeOutOfRange {
            system: self.system().to_string(),
            t_secs: t,
            reason,
        };
        if !t.is_finite() {
            return Err(out("not a finite time".to_string()));
        }
        if let Some(now) = self.history.newest_secs() {
            if t < now - self.config.window_secs {
                return Err(out(format!(
                    "before the window ({} s back from the newest stamp {now} s)",
                    self.config.window_secs
                )));
            }
            if t > now + self.config.max_future_secs {
                return Err(out(format!(
                    "more than {} s after the newest stamp {now} s",
                    self.config.max_future_secs
                )));
            }
        }
        Ok(())
    }
}

/// A sample's pose for the history: full-pose kinds as [`sample_pose`] gives them; partial
/// ones (distance, yaw, orientation, height), which no cycle uses, as the identity.
fn history_pose(model: &Model, oid: ObservationId, value: &Measurement) -> Result<Pose> {
    match value {
        Measurement::Pose(_) | Measurement::Position(_) | Measurement::State(_) => {
            sample_pose(model, oid, value)
        }
        _ => Ok(Pose::identity()),
    }
}

impl Estimator for TimeAwareEstimator {
    fn on_change(&mut self, model: &Model, change: &Change) {
        self.memo.clear();
        self.memo_on = false;
        self.change(model, change, None);
        self.memo_on = true;
    }

    fn on_change_at(&mut self, model: &Model, change: &Change, t_secs: f64) {
        self.memo.clear();
        self.memo_on = false;
        self.change(model, change, Some(t_secs));
        self.memo_on = true;
    }

    fn on_sample(&mut self, model: &Model, sample: &Sample) -> Result<()> {
        let oid = model.observation_of(&sample.sensor)?;
        self.on_sample_of(model, oid, sample)
    }

    fn on_sample_of(&mut self, model: &Model, oid: ObservationId, sample: &Sample) -> Result<()> {
        self.memo.clear();
        self.memo_on = false;
        let taken = self.sample(model, oid, sample);
        self.memo_on = true;
        taken
    }

    fn on_sample_owned(&mut self, model: &Model, oid: ObservationId, sample: Sample) -> Result<()> {
        self.memo.clear();
        self.memo_on = false;
        let taken = self.sample_with(model, oid, sample, |s| s.value);
        self.memo_on = true;
        taken
    }

    fn pose_and_twist(&self, model: &Model, from: FrameId, to: FrameId) -> Result<(Pose, Twist)> {
        let t = self.history.newest_secs().unwrap_or(0.0);
        self.structure.query(model, from, to, |s| {
            self.step_at(model, &self.structure, s, t, Rates::Consistent)
        })
    }

    fn pose(&self, model: &Model, from: FrameId, to: FrameId) -> Result<Pose> {
        let t = self.history.newest_secs().unwrap_or(0.0);
        let (pose, _) = self.structure.query_with(model, from, to, false, |s| {
            self.step_at(model, &self.structure, s, t, Rates::PoseOnly)
        })?;
        Ok(pose)
    }

    fn pose_at(&self, model: &Model, from: FrameId, to: FrameId, t_secs: f64) -> Result<Pose> {
        self.check_query_time(t_secs)?;
        let (model, structure) = self.epoch_at(model, t_secs)?;
        let (pose, _) = structure.query_with(model, from, to, false, |s| {
            self.step_at(model, structure, s, t_secs, Rates::PoseOnly)
        })?;
        Ok(pose)
    }

    fn pose_and_twist_at(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
        t_secs: f64,
    ) -> Result<(Pose, Twist)> {
        self.check_query_time(t_secs)?;
        let (model, structure) = self.epoch_at(model, t_secs)?;
        structure.query(model, from, to, |s| {
            self.step_at(model, structure, s, t_secs, Rates::Consistent)
        })
    }

    fn present_secs(&self) -> Option<f64> {
        self.history.newest_secs()
    }

    fn estimates(&self, model: &Model) -> Vec<EstimateInfo> {
        self.structure.infos(model)
    }

    fn explain(&self, model: &Model) -> Explanation {
        self.structure.explain(model)
    }
}

#[cfg(test)]
mod tests;
