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
//!   stands on the floor, after it it is in the gripper). No answer blends two epochs;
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

    fn prune(&mut self) {
        let Some(now) = self.history.newest_secs() else {
            return;
        };
        let horizon = now - self.config.window_secs;
        while !self.past.is_empty() {
            let end = self
                .past
                .get(1)
                .map(|e| e.start_secs)
                .or(self.current_start)
                .unwrap_or(f64::INFINITY);
            if end < horizon {
                self.past.pop_front();
                self.forget_dead_held();
            } else {
                break;
            }
        }
        if self.removed.is_empty() {
            return;
        }
        let (history, consistent) = (&mut self.history, &mut self.consistent);
        self.removed.retain(|(oid, at)| {
            let keep = *at >= horizon;
            if !keep {
                history.clear(*oid);
                consistent.clear();
            }
            keep
        });
    }

    /// Drops the held values of estimates that no held epoch has any more.
    fn forget_dead_held(&mut self) {
        let (structure, past) = (&self.structure, &self.past);
        self.held.retain(|id, _| {
            structure.estimate(*id).is_some()
                || past.iter().any(|e| e.structure.estimate(*id).is_some())
        });
    }

    /// The model and structure valid at `t`.
    fn epoch_at<'a>(&'a self, model: &'a Model, t: f64) -> Result<(&'a Model, &'a Structure)> {
        if self.current_start.is_none_or(|start| t >= start) {
            return Ok((model, &self.structure));
        }
        match self.past.iter().rev().find(|e| e.start_secs <= t) {
            Some(e) => Ok((&e.model, &e.structure)),
            None => Err(Error::QueryTimeOutOfRange {
                system: self.system().to_string(),
                t_secs: t,
                reason: "the topology valid then is no longer held (older than the window)"
                    .to_string(),
            }),
        }
    }

    fn sensor_name(model: &Model, oid: ObservationId) -> String {
        model
            .observation(oid)
            .map_or_else(|| format!("#{}", oid.0), |o| o.sensor.clone())
    }

    /// The newest time `≤ t` at which every input has data.
    fn consistent_time(&self, model: &Model, inputs: &[ObservationId], t: f64) -> Result<f64> {
        self.try_consistent_time(inputs, t).map_err(|oid| {
            let sensor = Self::sensor_name(model, oid);
            match self.history.oldest_stamp(oid) {
                None => Error::NoData {
                    sensor,
                    system: self.system().to_string(),
                },
                Some(oldest) => Error::QueryTimeOutOfRange {
                    system: self.system().to_string(),
                    t_secs: t,
                    reason: format!("the oldest sample held of sensor `{sensor}` is at {oldest} s"),
                },
            }
        })
    }

    /// [`TimeAwareEstimator::consistent_time`], or else the first input with no data then.
    fn try_consistent_time(
        &self,
        inputs: &[ObservationId],
        t: f64,
    ) -> std::result::Result<f64, ObservationId> {
        let mut tau = self.search_start(inputs, t)?;
        loop {
            let mut next = tau;
            for &oid in inputs {
                match self
                    .history
                    .coverage(oid, tau, self.config.consistency_secs)
                {
                    Coverage::At => {}
                    Coverage::Before(s) => next = next.min(s),
                    Coverage::Nothing => return Err(oid),
                }
            }
            if next == tau {
                return Ok(tau);
            }
            tau = next;
        }
    }

    /// Where the search for the consistent time `≤ t` of `inputs` may start: its first pass
    /// at `t` when `t` is not before any input's newest stamp (the present time) is known
    /// without a search, each input's data ending at its newest stamp: the earliest newest
    /// stamp (`t` itself when that is `t`), or else the first input without samples. For
    /// an earlier `t`, `t`.
    fn search_start(
        &self,
        inputs: &[ObservationId],
        t: f64,
    ) -> std::result::Result<f64, ObservationId> {
        let (mut earliest, mut latest) = (t, f64::NEG_INFINITY);
        let mut empty = None;
        for &oid in inputs {
            match self.history.newest_stamp(oid) {
                Some(newest) => {
                    earliest = earliest.min(newest);
                    latest = latest.max(newest);
                }
                None => {
                    empty = empty.or(Some(oid));
                }
            }
        }
        if t >= latest {
            match empty {
                Some(oid) => Err(oid),
                None => Ok(earliest),
            }
        } else {
            Ok(t)
        }
    }

    /// [`TimeAwareEstimator::try_consistent_time`] `t_c`, and in `segments` the segment each
    /// input's twist spans at `t_c` ([`History::segment_secs`], in the inputs' order), found
    /// in the same searches: the last pass of the search is at `t_c`.
    ///
    /// With `t_c`, the input whose sample before a gap the search last stepped back to (the
    /// first one of those at the earliest such sample), if it stepped back at all.
    fn try_consistent_time_and_segments(
        &self,
        inputs: &[ObservationId],
        t: f64,
        segments: &mut Vec<f64>,
    ) -> std::result::Result<(f64, Option<usize>), ObservationId> {
        let mut tau = self.search_start(inputs, t)?;
        let mut limit = None;
        loop {
            let mut next = tau;
            let mut next_limit = limit;
            segments.clear();
            for (k, &oid) in inputs.iter().enumerate() {
                let (coverage, segment_secs) =
                    self.history
                        .coverage_and_segment(oid, tau, self.config.consistency_secs);
                segments.push(segment_secs);
                match coverage {
                    Coverage::At => {}
                    Coverage::Before(s) => {
                        if s < next {
                            next = s;
                            next_limit = Some(k);
                        }
                    }
                    Coverage::Nothing => return Err(oid),
                }
            }
            if next == tau {
                return Ok((tau, limit));
            }
            tau = next;
            limit = next_limit;
        }
    }

    fn check_age(&self, model: &Model, inputs: &[ObservationId], t: f64) -> Result<()> {
        for &oid in inputs {
            let Some(max_age_secs) = model.observation(oid).and_then(|o| o.max_age_secs) else {
                continue;
            };
            if let Coverage::Before(last) =
                self.history.coverage(oid, t, self.config.consistency_secs)
                && t - last > max_age_secs
            {
                return Err(Error::StaleSensor {
                    sensor: Self::sensor_name(model, oid),
                    system: self.system().to_string(),
                    last_sample_secs: last,
                    t_secs: t,
                    age_secs: t - last,
                    max_age_secs,
                });
            }
        }
        Ok(())
    }

    /// [`Error::StaleSensor`] for the first input with a `max_age_secs` shorter than the
    /// age `t - t_c` of the snapshot an estimate's value comes from (`last_sample_secs` is
    /// then the snapshot time `t_c`: the newest time at which that sensor's data were used).
    fn check_snapshot_age(
        &self,
        model: &Model,
        inputs: &[ObservationId],
        t_c: f64,
        t: f64,
    ) -> Result<()> {
        for &oid in inputs {
            let Some(max_age_secs) = model.observation(oid).and_then(|o| o.max_age_secs) else {
                continue;
            };
            if t - t_c > max_age_secs {
                return Err(Error::StaleSensor {
                    sensor: Self::sensor_name(model, oid),
                    system: self.system().to_string(),
                    last_sample_secs: t_c,
                    t_secs: t,
                    age_secs: t - t_c,
                    max_age_secs,
                });
            }
        }
        Ok(())
    }

    fn step_at(
        &self,
        model: &Model,
        structure: &Structure,
        step: Step,
        t: f64,
        rates: Rates,
    ) -> Result<(Pose, Twist)> {
        match step {
            Step::Fixed(rid) => Structure::fixed_value(model, rid),
            Step::Estimate(eid) => self.estimate_at(model, structure, eid, t, rates),
            Step::Observation(oid) => {
                // A query's path may read a sensor directly: never past its max age.
                self.check_age(model, &[oid], t)?;
                self.history
                    .value_at(oid, t, rates != Rates::PoseOnly)
                    .ok_or_else(|| Error::QueryTimeOutOfRange {
                        system: self.system().to_string(),
                        t_secs: t,
                        reason: format!(
                            "sensor `{}` has no data then",
                            Self::sensor_name(model, oid)
                        ),
                    })
            }
        }
    }

    /// An estimate's value at its consistent time `t_c ≤ t` (not yet brought to `t`).
    ///
    /// Its twist, when its gseq has more than one time-varying step, is the finite
    /// difference of two consistent snapshots, at `t_c − span` and `t_c`, `span` being the
    /// longest segment any input's twist spans at `t_c`: composing each sensor's own finite
    /// difference would add a sparse sensor's mean velocity over its last segment (a 10 Hz
    /// laser: the last 0.1 s) to the others' velocities at `t_c`, a relative velocity that
    /// nothing has (an observer braking while it tracks an object at rest gives the object
    /// its braking speed), which the extrapolation to the query time then turns into an
    /// offset. With [`Rates::Composed`] (the steps of the earlier snapshot, which need their
    /// poses only) the twist is composed.
    fn evaluate(
        &self,
        model: &Model,
        structure: &Structure,
        e: &Estimate,
        t: f64,
        rates: Rates,
    ) -> Result<Held> {
        let since = self.since_secs(e);
        // An estimate read from one sensor whose data cover `t` (the arm joints, odometry):
        // its consistent time is `t` and its value the sensor's, found with one search.
        if let ([(Step::Observation(oid), forward)], [input]) =
            (e.gseq.as_slice(), e.inputs.as_slice())
            && oid == input
            && t >= since
            && let Some(value) = self.history.covered_value_at(
                *oid,
                t,
                self.config.consistency_secs,
                rates != Rates::PoseOnly,
            )
        {
            // One step followed forward composes to itself.
            let composed = if *forward {
                value
            } else {
                Structure::compose_with(&e.gseq, rates != Rates::PoseOnly, |_| Ok(value))?
            };
            let (pose, twist) = Structure::finish(model, e, composed)?;
            return Ok(Held {
                t_c_secs: t,
                pose,
                twist,
            });
        }
        let t_c = self.consistent_time(model, &e.inputs, t)?;
        if t_c < since {
            return Err(Error::QueryTimeOutOfRange {
                system: self.system().to_string(),
                t_secs: t,
                reason: format!(
                    "its data have no consistent time since its Placement was added at {since} s"
                ),
            });
        }
        // A pose query wants no twist, unless this estimate is brought forward in time.
        let rates = match rates {
            Rates::PoseOnly if e.dynamic && t > t_c => Rates::Consistent,
            rates => rates,
        };
        let composed = Structure::compose_with(&e.gseq, rates != Rates::PoseOnly, |s| {
            self.step_at(model, structure, s, t_c, rates)
        })?;
        let (pose, mut twist) = Structure::finish(model, e, composed)?;
        let moving_steps = || {
            e.gseq
                .iter()
                .filter(|(s, _)| !matches!(s, Step::Fixed(_)))
                .count()
        };
        if rates == Rates::Consistent && e.dynamic && moving_steps() > 1 {
            let span_secs = e
                .inputs
                .iter()
                .map(|&oid| self.history.segment_secs(oid, t_c))
                .fold(0.0, f64::max);
            if span_secs > 0.0 {
                let t_before = t_c - span_secs;
                // No earlier snapshot (its data left the window): the composed twist.
                if let Ok((before, _)) = Structure::compose(&e.gseq, |s| {
                    self.step_at(model, structure, s, t_before, Rates::Composed)
                })
                .and_then(|c| Structure::finish(model, e, c))
                {
                    twist = super::cycle::finite_difference(&before, &pose, span_secs);
                }
            }
        }
        Ok(Held {
            t_c_secs: t_c,
            pose,
            twist,
        })
    }

    /// [`TimeAwareEstimator::estimate_at_uncached`], remembered between changes of the
    /// estimator's state (see [`Memo`]).
    fn estimate_at(
        &self,
        model: &Model,
        structure: &Structure,
        id: EstimateId,
        t: f64,
        rates: Rates,
    ) -> Result<(Pose, Twist)> {
        if !self.memo_on {
            return self.estimate_at_uncached(model, structure, id, t, rates);
        }
        let key = MemoKey {
            model: std::ptr::from_ref(model) as usize,
            structure: std::ptr::from_ref(structure) as usize,
            id,
            t_bits: t.to_bits(),
            rates,
        };
        if let Some(value) = self.memo.get(&key) {
            return value;
        }
        let value = self.estimate_at_uncached(model, structure, id, t, rates);
        self.memo.put(key, &value);
        value
    }

    fn estimate_at_uncached(
        &self,
        model: &Model,
        structure: &Structure,
        id: EstimateId,
        t: f64,
        rates: Rates,
    ) -> Result<(Pose, Twist)> {
        let e = structure
            .estimate(id)
            .ok_or_else(|| Error::UnknownRelation {
                from: format!("estimate #{}", id.0),
                to: String::new(),
            })?;
        if e.prior {
            return Structure::finish(model, e, (Pose::identity(), Twist::zero()));
        }
        // A Placement or Static Connection is held constant (it changes only to correct
        // measurement errors): its value stays that of its last consistent snapshot however
        // old the data are. Only a Dynamic Connection's extrapolation has a max age.
        let held_constant = !e.dynamic;
        if !held_constant {
            self.check_age(model, &e.inputs, t)?;
        }
        let held = match self.evaluate(model, structure, e, t, rates) {
            Ok(held) => held,
            // The snapshot's data may have left the window (a sensor that stopped while
            // others went on): the value taken when they were last complete.
            Err(err @ Error::QueryTimeOutOfRange { .. }) => match self.held_value(id) {
                Some(h) if h.t_c_secs <= t => h,
                // A Placement that no consistent data have corrected yet: its prior (a
                // baton just grasped that the laser no longer sees: the grasp pose).
                _ => {
                    return Structure::prior_of(model, e)
                        .filter(|_| held_constant)
                        .ok_or(err);
                }
            },
            Err(err @ Error::NoData { .. }) if held_constant => {
                return Structure::prior_of(model, e).ok_or(err);
            }
            Err(err) => return Err(err),
        };
        let Held {
            t_c_secs: t_c,
            pose,
            twist,
        } = held;
        if held_constant || t <= t_c {
            return Ok((pose, twist));
        }
        // The value is that of the snapshot at t_c, however fresh the newest samples are:
        // no observation is extrapolated past its `max_age_secs` from it.
        self.check_snapshot_age(model, &e.inputs, t_c, t)?;
        // Constant velocity from t_c to t.
        let dt = t - t_c;
        let moved = Pose::from_parts(
            (pose.translation.vector + twist.linear * dt).into(),
            nalgebra::UnitQuaternion::from_scaled_axis(twist.angular * dt) * pose.rotation,
        );
        let moved = match e.project_onto.and_then(|r| model.relation(r)) {
            Some(r) => r.project(&moved),
            None => moved,
        };
        Ok((moved, twist))
    }

    /// The earliest time whose data an estimate may use: when the newest Placement of its
    /// lseq was added (else any time).
    fn since_secs(&self, e: &Estimate) -> f64 {
        self.placed
            .iter()
            .filter(|(rid, _)| e.lseq.contains(rid))
            .map(|&(_, at)| at)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The held value of an estimate: a pending one's computed now (its inputs' histories
    /// are those of the sample it waits for), else the one kept.
    fn held_value(&self, id: EstimateId) -> Option<Held> {
        if let Some(&at) = self.pending.get(&id)
            && let Some(model) = self.snapshot.as_deref()
            && let Some(e) = self.structure.estimate(id)
            && let Ok(h) = self.evaluate(model, &self.structure, e, at, Rates::Consistent)
        {
            return Some(h);
        }
        self.held.get(&id).copied()
    }

    /// What [`TimeAwareEstimator::evaluate`] of an estimate at `t` (with consistent rates)
    /// does. It fails when its inputs have no consistent time `t_c ≤ t` (an estimate read
    /// from one covered sensor has one: `t`). It reads no held value, so that its result is
    /// a function of the model and of its inputs' histories alone, when, `span` being the
    /// longest segment of an input at `t_c`, they have one at `t_c − span` too: a held value
    /// is read only when an evaluation finds no consistent time, and every evaluation it
    /// makes (of the estimates it is composed of, at `t_c` and at their earlier snapshots,
    /// none before `t_c − span`) is over a subset of its inputs at a time `≥ t_c − span`,
    /// where the consistent time, monotone in the time and in the set of inputs, exists.
    ///
    /// `t` is the present time just after a sample of input `oid` was taken, and `consistent`
    /// holds what the outlooks after the earlier samples of its inputs found (see the module
    /// documentation: *Outlooks from the last one*); the result is the one found from
    /// scratch.
    fn outlook(
        &self,
        consistent: &mut IdSlots<Consistent>,
        id: EstimateId,
        e: &Estimate,
        oid: ObservationId,
        t: f64,
    ) -> Outlook {
        if let [only] = e.inputs[..] {
            return self.outlook_of_one(e, only);
        }
        let oldest = self.history.oldest_stamp(oid).unwrap_or(f64::INFINITY);
        // A first outlook has no consistent time (NaN): it searches.
        let c = consistent.get_or_insert_with(id, || Consistent {
            t_c_secs: f64::NAN,
            segments: Vec::with_capacity(e.inputs.len()),
            witness_secs: None,
            limit: None,
        });
        if c.witness_secs.is_some_and(|w| w < oldest) {
            c.witness_secs = None;
        }
        // The last consistent time is this one when no sample of `oid` dropped it and no
        // later time is in every input's data: those end at the earliest newest stamp, so
        // none is when it lies on that stamp (the newest sample of an input, `oid`'s own
        // after a late sample) or when an input has a gap from it to past that stamp (the
        // sample before a gap the last search stopped on: a 10 Hz laser's).
        let newest_of_all = e
            .inputs
            .iter()
            .map(|&i| self.history.newest_stamp(i).unwrap_or(f64::NEG_INFINITY))
            .fold(f64::INFINITY, f64::min);
        let nothing_later = c.t_c_secs == newest_of_all
            || (c.t_c_secs <= newest_of_all
                && c.limit.and_then(|k| e.inputs.get(k)).is_some_and(|&i| {
                    self.history
                        .gap_after(i, c.t_c_secs, self.config.consistency_secs)
                        .is_some_and(|next| next > newest_of_all)
                }));
        if c.t_c_secs >= oldest && nothing_later {
            for (segment, &i) in c.segments.iter_mut().zip(&e.inputs) {
                if i == oid {
                    *segment = self.history.segment_secs(i, c.t_c_secs);
                }
            }
        } else if let Ok((t_c, limit)) =
            self.try_consistent_time_and_segments(&e.inputs, t, &mut c.segments)
        {
            c.t_c_secs = t_c;
            c.limit = limit;
        } else {
            // No consistent time: the next outlook searches (the record is kept, not its
            // buffer reallocated).
            c.t_c_secs = f64::NAN;
            c.witness_secs = None;
            c.limit = None;
            return Outlook::Fails;
        }
        let t_c = c.t_c_secs;
        let span_secs = c.segments.iter().fold(0.0, |a: f64, &b| f64::max(a, b));
        if t_c < self.since_secs(e) {
            Outlook::Fails
        } else if span_secs <= 0.0 {
            Outlook::Waits
        } else {
            let before = t_c - span_secs;
            if c.witness_secs.is_some_and(|w| w <= before) {
                Outlook::Waits
            } else if let Ok(w) = self.try_consistent_time(&e.inputs, before) {
                c.witness_secs = Some(w);
                Outlook::Waits
            } else {
                c.witness_secs = None;
                Outlook::ReadsHeld
            }
        }
    }

    /// [`TimeAwareEstimator::outlook`] of an estimate of one input, in closed form: its
    /// consistent time is the input's newest stamp (the search from any later time stops
    /// there), its span the segment ending there, and it has data at a time `≤ t_c − span`
    /// when its oldest sample is not later.
    fn outlook_of_one(&self, e: &Estimate, oid: ObservationId) -> Outlook {
        let Some((t_c, before)) = self.history.newest_two_stamps(oid) else {
            return Outlook::Fails;
        };
        if t_c < self.since_secs(e) {
            return Outlook::Fails;
        }
        let span_secs = before.map_or(0.0, |b| t_c - b);
        let oldest = self.history.oldest_stamp(oid).unwrap_or(f64::INFINITY);
        if span_secs <= 0.0 || oldest <= t_c - span_secs {
            Outlook::Waits
        } else {
            Outlook::ReadsHeld
        }
    }

    /// Computes the pending values of `ids` (the histories are still those of the samples
    /// they wait for) and keeps those that exist.
    fn settle(&mut self, model: &Model, ids: &[EstimateId]) {
        for id in ids {
            let Some(at) = self.pending.remove(id) else {
                continue;
            };
            if let Some(e) = self.structure.estimate(*id)
                && let Ok(h) = self.evaluate(model, &self.structure, e, at, Rates::Consistent)
            {
                self.held.insert(*id, h);
            }
        }
    }

    /// Computes every pending value, on the model of the samples they wait for.
    fn settle_all(&mut self) {
        let Some(model) = self.snapshot.clone() else {
            self.pending.clear();
            return;
        };
        let ids: Vec<EstimateId> = self.pending.ids().collect();
        self.settle(&model, &ids);
    }

    /// The estimates (not priors) that depend on observation `oid`, in id order: listed once
    /// per structure.
    fn dependents_of(&mut self, oid: ObservationId) -> Dependents {
        let index = oid.0 as usize;
        if let Some(Some(deps)) = self.dependents.get(index) {
            return Arc::clone(deps);
        }
        let deps: Dependents = self
            .structure
            .iter_shared()
            .filter(|(_, e)| !e.prior && e.inputs.contains(&oid))
            .map(|(id, e)| (id, Arc::clone(e)))
            .collect();
        if self.dependents.len() <= index {
            self.dependents.resize(index + 1, None);
        }
        self.dependents[index] = Some(Arc::clone(&deps));
        deps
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

    /// [`Estimator::on_change`], the memo off.
    fn change(&mut self, model: &Model, change: &Change) {
        // The pending values are those of the model and structure of the samples.
        self.settle_all();
        if let Some(now) = self.history.newest_secs()
            && self.current_start.is_none_or(|start| now > start)
        {
            if let Some(snapshot) = self.snapshot.clone() {
                self.past.push_back(Epoch {
                    start_secs: self.current_start.unwrap_or(f64::NEG_INFINITY),
                    model: snapshot,
                    structure: Arc::clone(&self.structure),
                });
            }
            self.current_start = Some(now);
        }
        match change {
            Change::RelationAdded(rid)
                if model
                    .relation(*rid)
                    .is_some_and(|r| matches!(r.kind, crate::RelationKind::Placement { .. })) =>
            {
                if let Some(now) = self.history.newest_secs() {
                    self.placed.push((*rid, now));
                }
            }
            // A removed Placement's time is kept while a past epoch holds it (`prune`): a
            // query inside its epoch still uses no data from before it.
            _ => {}
        }
        if let Change::ObservationRemoved(oid, _) = change {
            match self.history.newest_secs() {
                Some(now) => self.removed.push((*oid, now)),
                None => self.history.clear(*oid),
            }
        }
        Arc::make_mut(&mut self.structure).on_change(model, change);
        self.dependents.clear();
        self.consistent.clear();
        self.snapshot_stale = true;
        self.prune();
        let past = &self.past;
        self.placed.retain(|(rid, _)| {
            model.relation(*rid).is_some() || past.iter().any(|e| e.model.relation(*rid).is_some())
        });
        if self.past.is_empty() {
            self.forget_dead_held();
        }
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
        self.change(model, change);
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
mod tests {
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
}
