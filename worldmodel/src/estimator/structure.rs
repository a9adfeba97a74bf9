//! What Algorithm 1 (paper §4.1) finds, shared by every estimator of a view: the logical
//! relations without a geometric relation, the cycles (`lseq`, `gseq`) that give each
//! Estimated Position, the estimate ids, the reverse index of what each estimate uses, and
//! the incremental reactions to model changes (Fig. 8 and 9).
//!
//! How an estimate is *evaluated* is not decided here: [`Structure::compose`] takes the value
//! of each step from the caller, so the cycle estimator composes the latest samples and the
//! time-aware estimator samples of one consistent time.
//!
//! Rules (each one a bullet of issue 7, Part 1):
//! - A cycle is accepted when *some* gseq joining the lseq's ends is not made of estimates
//!   alone (Alg. 1 line 10): the gseq is the shortest such path, not the shortest path.
//! - A position observation constrains position only: the frame it observes must be an end
//!   of any path that uses it (an estimate built that way carries the same mark), so no path
//!   passes through a frame whose rotation nobody measured; an estimate of one relation so
//!   built takes its rotation from the relation's prior, not from the path (issue 19).
//! - A State observation is usable only while its Dynamic Connection `from → to` exists.
//! - A Placement with a prior that no cycle resolves gets the prior as its estimate (marked
//!   as a prior; it is used by queries, never inside another cycle).
//! - Estimate ids are never reused within a view.
//!
//! **Canonical order.** Algorithm 1 takes the shortest lseq first; among equally long ones
//! this structure takes the one whose ends the fewest *base* hops join (Fixed Positions and
//! the view's observations, estimates aside), then the smallest sorted relation ids. Both
//! the rank and the feasibility of a cycle are functions of the model alone: a gseq with a
//! non-estimate step exists exactly when the ends are joined over base hops (each estimate
//! on a path can be replaced by its own gseq), so the result is the greedy choice in that
//! order — the same whatever order the model was built in. An incremental reaction examines
//! only the lseqs through what changed; when one of them outranks an existing estimate
//! (a preemption), or the base graph itself changed (a Fixed Position, an observation, a
//! State observation's Dynamic Connection), the view is derived anew, which is cheap
//! (frames without any base hop are never ends, and each length only walks the relations
//! still uncovered).

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet, VecDeque};

use super::path::{FrameMap, Hop, shortest_path, shortest_path_through};
use super::{EstimateId, EstimateInfo, Explanation, Step, Unresolved};
use crate::{
    Change, Error, FrameId, Model, ObservationId, ObservationKind, Pose, RelationId, RelationKind,
    Result, Twist,
};

mod describe;
mod query;
mod reactions;
mod search;

/// One Estimated Position: the cycle that gives it and what it depends on.
#[derive(Clone, Debug)]
pub(crate) struct Estimate {
    pub from: FrameId,
    pub to: FrameId,
    /// The logical relations it stands for, from `from` to `to`.
    pub lseq: Vec<RelationId>,
    /// The geometric sequence `(step, followed forward)` from `from` to `to`; empty for a prior.
    pub gseq: Vec<(Step, bool)>,
    /// A single logical relation `from → to` whose degrees of freedom the value is projected on.
    pub project_onto: Option<RelationId>,
    /// The value is the relation's prior, not a cycle.
    pub prior: bool,
    /// Every observation its value depends on, directly or through other estimates.
    pub inputs: Vec<ObservationId>,
    /// Its lseq holds a Dynamic Connection (it moves; extrapolated with constant velocity).
    pub dynamic: bool,
    /// End frames whose rotation no sensor gives (reached through a position observation).
    pub position_only: Vec<FrameId>,
    /// The fewest base hops (Fixed Positions and observations) joining its ends: its rank
    /// among equally long lseqs (see the module documentation).
    pub base_hops: usize,
}

/// The rank of a candidate cycle: lseq length, base hops, sorted relation ids (smaller first).
type Rank = (usize, usize, Vec<RelationId>);

/// A candidate cycle: its rank, its ends and its lseq.
type Candidate = (Rank, FrameId, FrameId, Vec<RelationId>);

/// The cycle structure of one system's view. See the module documentation.
#[derive(Clone, Debug)]
pub(crate) struct Structure {
    system: String,
    /// Shared with frozen epochs of the time-aware estimator (cheap to clone).
    estimates: BTreeMap<EstimateId, std::sync::Arc<Estimate>>,
    next_id: u32,
    /// For each relation id: the estimate whose lseq holds it.
    covered_by: Vec<Option<EstimateId>>,
    /// `(frame, estimate)` for both ends of every estimate, sorted (one allocation: the
    /// time-aware estimator clones the structure at every change of the model).
    estimates_at: Vec<(FrameId, EstimateId)>,
    /// For each estimate: the estimates whose gseq uses it.
    users: HashMap<EstimateId, Vec<EstimateId>>,
    /// Query paths found since the last change (see [`PathCache`]).
    paths: PathCache,
    /// Per observation id: whether it is in this view ([`Structure::in_view`]), as of the
    /// last full derivation (every change that can alter it derives anew).
    visible: Vec<bool>,
}

/// The fewest-hop query paths `from → to` found since the structure last changed, and the
/// pairs that no path joins (`None`): a query repeated at every control tick walks its path
/// without searching it again, and a query that has no path is refused without searching
/// the graph again. Cleared by every change of the structure ([`Structure::on_change`],
/// [`Structure::derive_all`]); bounded (cleared when full); a clone starts empty.
#[derive(Default)]
struct PathCache(std::sync::Mutex<PathMap>);

type PathMap =
    HashMap<(FrameId, FrameId), Option<QueryPath>, std::hash::BuildHasherDefault<PairHasher>>;

/// A query path, shared by the queries that walk it.
type QueryPath = std::sync::Arc<[(Step, bool)]>;

/// A multiplicative hash of a frame pair (two `u32`s): the path cache sits on the query
/// path, where SipHash's resistance to chosen keys buys nothing (the keys are frame ids).
#[derive(Default)]
struct PairHasher(u64);

impl std::hash::Hasher for PairHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    fn write_u32(&mut self, i: u32) {
        self.write_u64(u64::from(i));
    }

    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
}

impl PathCache {
    const CAPACITY: usize = 4096;

    /// The path found for `key` (`Some(None)`: none joins the pair), if it was searched.
    fn get(&self, key: (FrameId, FrameId)) -> Option<Option<QueryPath>> {
        self.0.lock().ok()?.get(&key).cloned()
    }

    fn put(&self, key: (FrameId, FrameId), path: Option<QueryPath>) {
        if let Ok(mut map) = self.0.lock() {
            if map.len() >= Self::CAPACITY {
                map.clear();
            }
            map.insert(key, path);
        }
    }

    fn clear(&mut self) {
        if let Ok(map) = self.0.get_mut() {
            map.clear();
        }
    }
}

impl Clone for PathCache {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl std::fmt::Debug for PathCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.0.lock().map_or(0, |m| m.len());
        write!(f, "PathCache({n} paths)")
    }
}

impl Structure {
    /// The structure of `system`'s view of `model`, derived.
    pub(crate) fn new(model: &Model, system: &str) -> Self {
        let mut s = Self {
            system: system.to_string(),
            estimates: BTreeMap::new(),
            next_id: 0,
            covered_by: Vec::new(),
            estimates_at: Vec::new(),
            users: HashMap::new(),
            paths: PathCache::default(),
            visible: Vec::new(),
        };
        s.derive_all(model);
        s
    }

    /// The view's system.
    pub(crate) fn system(&self) -> &str {
        &self.system
    }

    /// An estimate by id.
    pub(crate) fn estimate(&self, id: EstimateId) -> Option<&Estimate> {
        self.estimates.get(&id).map(|e| &**e)
    }

    /// The estimates in creation order, shared (a caller may keep them while the structure
    /// stays as it is).
    pub(crate) fn iter_shared(
        &self,
    ) -> impl Iterator<Item = (EstimateId, &std::sync::Arc<Estimate>)> {
        self.estimates.iter().map(|(id, e)| (*id, e))
    }

    /// The estimates in creation order.
    pub(crate) fn iter(&self) -> impl Iterator<Item = (EstimateId, &Estimate)> {
        self.estimates.iter().map(|(id, e)| (*id, &**e))
    }

    /// Whether an observation is usable by this view's cycles: one of its systems, a kind
    /// that gives a full pose or position, and (for a State) its Dynamic Connection exists in
    /// the observation's direction.
    pub(crate) fn in_view(&self, model: &Model, id: ObservationId) -> bool {
        let Some(o) = model.observation(id) else {
            return false;
        };
        if !(o.kind.gives_full_pose() && o.systems.contains(&self.system)) {
            return false;
        }
        if o.kind == ObservationKind::State {
            return model
                .relation_between(o.from, o.to)
                .and_then(|r| model.relation(r))
                .is_some_and(|r| {
                    matches!(r.kind, RelationKind::Dynamic { .. }) && r.from == o.from
                });
        }
        true
    }

    fn covering(&self, id: RelationId) -> Option<&Estimate> {
        self.covered_by
            .get(id.0 as usize)
            .copied()
            .flatten()
            .and_then(|e| self.estimate(e))
    }

    /// A logical relation without a geometric relation (a prior estimate does not count: a
    /// cycle found later replaces it).
    pub(crate) fn is_uncovered(&self, model: &Model, id: RelationId) -> bool {
        model
            .relation(id)
            .is_some_and(|r| r.fixed_position().is_none())
            && self.covering(id).is_none_or(|e| e.prior)
    }

    /// Whether a relation may be part of a candidate lseq of `length` relations: uncovered,
    /// or covered by an estimate with a longer lseq or an equally long one, which the
    /// candidate may outrank (see [`Structure::search_through`]); an estimate with a shorter
    /// lseq always outranks it.
    fn usable(&self, model: &Model, id: RelationId, length: usize) -> bool {
        model
            .relation(id)
            .is_some_and(|r| r.fixed_position().is_none())
            && self.covering(id).is_none_or(|e| {
                // An equally long lseq preempts only with a shorter gseq than this one's.
                e.prior || e.lseq.len() >= length
            })
    }

    /// Whether `lseq` is exactly the lseq of one existing estimate (nothing to find).
    fn is_an_estimate_already(&self, lseq: &[RelationId]) -> bool {
        let Some(first) = lseq
            .first()
            .and_then(|r| self.covered_by.get(r.0 as usize).copied().flatten())
        else {
            return false;
        };
        self.estimate(first).is_some_and(|e| {
            e.lseq.len() == lseq.len()
                && lseq
                    .iter()
                    .all(|r| self.covered_by.get(r.0 as usize).copied().flatten() == Some(first))
        })
    }

    /// A logical relation with neither a geometric relation nor a prior estimate.
    fn is_unresolved(&self, model: &Model, id: RelationId) -> bool {
        model
            .relation(id)
            .is_some_and(|r| r.fixed_position().is_none())
            && self.covering(id).is_none()
    }

    /// The frames at which `step` carries no rotation (position observations and the
    /// estimates built on them).
    pub(crate) fn position_only<'a>(&'a self, model: &'a Model, step: Step) -> &'a [FrameId] {
        match step {
            Step::Fixed(_) => &[],
            Step::Estimate(e) => self
                .estimates
                .get(&e)
                .map_or(&[], |e| e.position_only.as_slice()),
            Step::Observation(o) => match model.observation(o) {
                Some(o) if o.kind == ObservationKind::Position => std::slice::from_ref(&o.to),
                _ => &[],
            },
        }
    }

    /// Geometric edges at `frame` (Fixed Positions, estimates; the view's observations when
    /// `with_observations`; priors when `with_priors`).
    pub(crate) fn hops(
        &self,
        model: &Model,
        frame: FrameId,
        with_observations: bool,
        with_priors: bool,
        out: &mut Vec<Hop>,
    ) {
        for &rid in model.relations_at(frame) {
            if let Some(r) = model.relation(rid)
                && r.fixed_position().is_some()
            {
                out.push(Hop {
                    step: Step::Fixed(rid),
                    other: r.other(frame),
                    forward: r.from == frame,
                });
            }
        }
        {
            let lo = self.estimates_at.partition_point(|(f, _)| *f < frame);
            let hi = lo + self.estimates_at[lo..].partition_point(|(f, _)| *f <= frame);
            for &(_, eid) in &self.estimates_at[lo..hi] {
                if let Some(e) = self.estimates.get(&eid)
                    && (with_priors || !e.prior)
                {
                    let other = if e.from == frame { e.to } else { e.from };
                    out.push(Hop {
                        step: Step::Estimate(eid),
                        other,
                        forward: e.from == frame,
                    });
                }
            }
        }
        if with_observations {
            for &oid in model.observations_at(frame) {
                if self.visible.get(oid.0 as usize).copied().unwrap_or(false)
                    && let Some(o) = model.observation(oid)
                {
                    let other = if o.from == frame { o.to } else { o.from };
                    out.push(Hop {
                        step: Step::Observation(oid),
                        other,
                        forward: o.from == frame,
                    });
                }
            }
        }
    }

    /// Hops from `frame` usable on a path `a → b`: a position-only frame must be `a` or `b`.
    fn hops_between(
        &self,
        model: &Model,
        frame: FrameId,
        ends: (FrameId, FrameId),
        with_observations: bool,
        out: &mut Vec<Hop>,
    ) {
        let start = out.len();
        self.hops(model, frame, with_observations, !with_observations, out);
        let mut i = start;
        while i < out.len() {
            let ok = self
                .position_only(model, out[i].step)
                .iter()
                .all(|f| *f == ends.0 || *f == ends.1);
            if ok {
                i += 1;
            } else {
                out.swap_remove(i);
            }
        }
    }
}

/// The order among equally good cycles: their relation ids, sorted (so the choice does not
/// depend on the order the model was built in).
fn canonical(lseq: &[RelationId]) -> Vec<RelationId> {
    let mut key = lseq.to_vec();
    key.sort();
    key
}

/// Union-find over frame indices, for the connectivity pre-check of a full derivation.
#[derive(Debug)]
struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n).collect(),
        }
    }

    fn find(&mut self, mut x: usize) -> usize {
        if x >= self.parent.len() {
            return x;
        }
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb && ra < self.parent.len() && rb < self.parent.len() {
            self.parent[ra] = rb;
        }
    }
}
