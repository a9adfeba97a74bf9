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

    /// The shortest gseq `a → b` that is not made of estimates alone (Alg. 1 line 10).
    fn gseq(&self, model: &Model, a: FrameId, b: FrameId) -> Option<Vec<(Step, bool)>> {
        // The shortest path, when it is non-trivial, is the shortest non-trivial one.
        let shortest = shortest_path(a, b, |f, out| {
            self.hops_between(model, f, (a, b), true, out)
        })?;
        if shortest
            .iter()
            .any(|(s, _)| !matches!(s, Step::Estimate(_)))
        {
            return Some(shortest);
        }
        shortest_path_through(
            a,
            b,
            |f, out| self.hops_between(model, f, (a, b), true, out),
            |step| !matches!(step, Step::Estimate(_)),
        )
        .or_else(|| shortest_path(a, b, |f, out| self.base_hops(model, f, (a, b), out)))
    }

    /// Base hops from `frame` on a path `a → b`: Fixed Positions and the view's observations
    /// (no estimates), a position-only frame only at an end.
    fn base_hops(
        &self,
        model: &Model,
        frame: FrameId,
        ends: (FrameId, FrameId),
        out: &mut Vec<Hop>,
    ) {
        let start = out.len();
        self.hops_between(model, frame, ends, true, out);
        let mut i = start;
        while i < out.len() {
            if matches!(out[i].step, Step::Estimate(_)) {
                out.swap_remove(i);
            } else {
                i += 1;
            }
        }
    }

    /// The fewest base hops joining `a` and `b` (memoised per pair), `None` when no base path
    /// joins them: then no gseq with a non-estimate step does either (Alg. 1 line 10).
    fn base_len(
        &self,
        model: &Model,
        a: FrameId,
        b: FrameId,
        memo: &mut FrameMap<(FrameId, FrameId), Option<usize>>,
    ) -> Option<usize> {
        let key = if a <= b { (a, b) } else { (b, a) };
        if let Some(known) = memo.get(&key) {
            return *known;
        }
        let len = shortest_path(a, b, |f, out| self.base_hops(model, f, (a, b), out))
            .map(|p| p.len())
            .filter(|n| *n > 0);
        memo.insert(key, len);
        len
    }

    /// Whether `frame` has any base hop (a lseq can end there only then).
    fn has_base_hop(&self, model: &Model, frame: FrameId, hops: &mut Vec<Hop>) -> bool {
        hops.clear();
        self.hops(model, frame, true, false, hops);
        hops.iter().any(|h| !matches!(h.step, Step::Estimate(_)))
    }

    /// Whether any geometric path (estimates included) joins `a` and `b`.
    fn joined(&self, model: &Model, a: FrameId, b: FrameId) -> bool {
        shortest_path(a, b, |f, out| {
            self.hops_between(model, f, (a, b), true, out)
        })
        .is_some()
    }

    /// The fewest-hop query path `from → to` over Fixed Positions and estimates (priors
    /// included), skipping the steps in `avoid`.
    pub(crate) fn query_path(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
        avoid: &[Step],
    ) -> Option<Vec<(Step, bool)>> {
        shortest_path(from, to, |f, out| {
            let start = out.len();
            self.hops_between(model, f, (from, to), false, out);
            if !avoid.is_empty() {
                let mut i = start;
                while i < out.len() {
                    if avoid.contains(&out[i].step) {
                        out.swap_remove(i);
                    } else {
                        i += 1;
                    }
                }
            }
        })
    }

    /// The error for a query without any path: why, when the two frames are one logical
    /// relation.
    pub(crate) fn no_path_error(&self, model: &Model, from: FrameId, to: FrameId) -> Error {
        if let Some(rid) = model.relation_between(from, to)
            && self.is_uncovered(model, rid)
        {
            return Error::NotEstimable {
                from: model.frame_name(from).to_string(),
                to: model.frame_name(to).to_string(),
                system: self.system.clone(),
                reason: self.reason_unresolved(model, rid),
            };
        }
        Error::NotConnected {
            from: model.frame_name(from).to_string(),
            to: model.frame_name(to).to_string(),
            system: self.system.clone(),
        }
    }

    /// Drops every estimate and derives them all anew (canonical result of Algorithm 1, see
    /// the module documentation). Ids continue from the last one given.
    pub(crate) fn derive_all(&mut self, model: &Model) {
        self.paths.clear();
        self.estimates.clear();
        self.covered_by.clear();
        self.estimates_at.clear();
        self.users.clear();
        let mut components = UnionFind::new(model.frame_count());
        for (_, r) in model
            .relations()
            .filter(|(_, r)| r.fixed_position().is_some())
        {
            components.union(r.from.0 as usize, r.to.0 as usize);
        }
        self.visible.clear();
        for (oid, o) in model.observations() {
            if self.in_view(model, oid) {
                let index = oid.0 as usize;
                if self.visible.len() <= index {
                    self.visible.resize(index + 1, false);
                }
                self.visible[index] = true;
                components.union(o.from.0 as usize, o.to.0 as usize);
            }
        }
        // A lseq ends at frames with a base hop only: every other frame is passed through.
        let mut hops = Vec::new();
        let mut ends: Vec<FrameId> = model
            .relations()
            .filter(|(_, r)| r.fixed_position().is_none())
            .flat_map(|(_, r)| [r.from, r.to])
            .collect();
        ends.sort();
        ends.dedup();
        ends.retain(|f| self.has_base_hop(model, *f, &mut hops));
        let mut is_end = vec![false; model.frame_count()];
        for f in &ends {
            if let Some(slot) = is_end.get_mut(f.0 as usize) {
                *slot = true;
            }
        }
        let mut memo = FrameMap::default();
        // Level by level: a lseq of `length` relations, all still uncovered (a covered one is
        // covered by a shorter lseq, which outranks it), from its lower end to its higher.
        for length in 1.. {
            let mut found = Vec::new();
            let mut any = false;
            let mut frames = Vec::new();
            let mut lseq = Vec::new();
            for &seed in &ends {
                frames.clear();
                frames.push(seed);
                lseq.clear();
                any |= self.paths_of_length(
                    model,
                    length,
                    &mut frames,
                    &mut lseq,
                    &is_end,
                    &mut components,
                    &mut found,
                );
            }
            if !any {
                break;
            }
            let mut ranked: Vec<Candidate> = found
                .into_iter()
                .filter_map(|(a, b, lseq)| {
                    let hops = self.base_len(model, a, b, &mut memo)?;
                    Some(((lseq.len(), hops, canonical(&lseq)), a, b, lseq))
                })
                .collect();
            ranked.sort_by(|x, y| x.0.cmp(&y.0));
            for (rank, a, b, lseq) in ranked {
                if !lseq.iter().all(|r| self.is_uncovered(model, *r)) {
                    continue;
                }
                let Some(g) = self.gseq(model, a, b) else {
                    continue;
                };
                self.add_estimate(model, lseq, a, b, g, rank.1);
            }
        }
        let all: Vec<RelationId> = model.relations().map(|(id, _)| id).collect();
        self.add_priors(model, all);
    }

    /// Every simple path of `length` uncovered relations extending `frames`/`lseq` (which
    /// start at a lseq end), ending at a higher lseq end of the same base component, into
    /// `out`; whether any path of that length exists at all (else no longer one does).
    #[allow(clippy::too_many_arguments)]
    fn paths_of_length(
        &self,
        model: &Model,
        length: usize,
        frames: &mut Vec<FrameId>,
        lseq: &mut Vec<RelationId>,
        is_end: &[bool],
        components: &mut UnionFind,
        out: &mut Vec<(FrameId, FrameId, Vec<RelationId>)>,
    ) -> bool {
        let (Some(&seed), Some(&frame)) = (frames.first(), frames.last()) else {
            return false;
        };
        if lseq.len() == length {
            if seed < frame
                && is_end.get(frame.0 as usize).copied().unwrap_or(false)
                && components.find(seed.0 as usize) == components.find(frame.0 as usize)
            {
                out.push((seed, frame, lseq.clone()));
            }
            return true;
        }
        let mut any = false;
        for &rid in model.relations_at(frame) {
            if !self.is_uncovered(model, rid) {
                continue;
            }
            let Some(r) = model.relation(rid) else {
                continue;
            };
            let next = r.other(frame);
            if frames.contains(&next) {
                continue;
            }
            frames.push(next);
            lseq.push(rid);
            any |= self.paths_of_length(model, length, frames, lseq, is_end, components, out);
            frames.pop();
            lseq.pop();
        }
        any
    }

    /// Gives every Placement with a prior among `candidates` that is still without a
    /// geometric relation its prior as estimate.
    fn add_priors(&mut self, model: &Model, candidates: impl IntoIterator<Item = RelationId>) {
        for rid in candidates {
            let Some(r) = model.relation(rid) else {
                continue;
            };
            if matches!(r.kind, RelationKind::Placement { prior: Some(_), .. })
                && self.is_unresolved(model, rid)
            {
                let (from, to) = (r.from, r.to);
                self.insert(
                    model,
                    Estimate {
                        from,
                        to,
                        lseq: vec![rid],
                        gseq: Vec::new(),
                        project_onto: Some(rid),
                        prior: true,
                        inputs: Vec::new(),
                        dynamic: false,
                        position_only: Vec::new(),
                        base_hops: 0,
                    },
                );
            }
        }
    }

    /// The incremental Algorithm 1 after the relations `through` were added or freed: the
    /// lseqs holding one of them, in rank order, each made an estimate unless an estimate
    /// that outranks it covers one of its relations. `false` when one would preempt an
    /// estimate it outranks (nothing changed then; the caller derives the view anew).
    fn search_through(&mut self, model: &Model, through: &[RelationId]) -> bool {
        let mut known: HashSet<Vec<RelationId>> = HashSet::new();
        let mut ranked: Vec<Candidate> = Vec::new();
        let mut memo = FrameMap::default();
        for &rid in through {
            if !self.is_uncovered(model, rid) {
                continue;
            }
            for level in self.lseq_levels_through(model, rid) {
                for (a, b, lseq) in level {
                    let key = canonical(&lseq);
                    if known.contains(&key) || self.is_an_estimate_already(&lseq) {
                        continue;
                    }
                    known.insert(key.clone());
                    let Some(hops) = self.base_len(model, a, b, &mut memo) else {
                        continue;
                    };
                    ranked.push(((lseq.len(), hops, key), a, b, lseq));
                }
            }
        }
        ranked.sort_by(|x, y| x.0.cmp(&y.0));
        // First the check of every candidate against the estimates it would meet (those
        // accepted here included), then the changes: a preemption found leaves all as it was.
        let mut accepted: Vec<Candidate> = Vec::new();
        let mut taken: HashMap<RelationId, usize> = HashMap::new();
        for candidate in ranked {
            let (rank, _, _, lseq) = &candidate;
            let mut outranked = false;
            let mut preempts = false;
            for r in lseq {
                if taken.contains_key(r) {
                    outranked = true;
                    break;
                }
                if let Some(e) = self.covering(*r).filter(|e| !e.prior) {
                    if (e.lseq.len(), e.base_hops, canonical(&e.lseq)) < *rank {
                        outranked = true;
                        break;
                    }
                    preempts = true;
                }
            }
            if outranked {
                continue;
            }
            if preempts {
                return false;
            }
            for r in lseq {
                taken.insert(*r, accepted.len());
            }
            accepted.push(candidate);
        }
        for (rank, a, b, lseq) in accepted {
            if let Some(g) = self.gseq(model, a, b) {
                self.add_estimate(model, lseq, a, b, g, rank.1);
            }
        }
        true
    }

    /// Whether a lseq may end at `frame`: some geometric relation or observation is there.
    fn joinable(&self, model: &Model, frame: FrameId, hops: &mut Vec<Hop>) -> bool {
        self.has_base_hop(model, frame, hops)
    }

    /// Every path of uncovered relations through `rid` (a relation just added), grouped by
    /// length: a path ending at one end of `rid`, `rid`, and a path from its other end.
    fn lseq_levels_through(
        &self,
        model: &Model,
        rid: RelationId,
    ) -> Vec<Vec<(FrameId, FrameId, Vec<RelationId>)>> {
        let Some(r) = model.relation(rid) else {
            return Vec::new();
        };
        // Every simple path of usable relations from `start` (not through `avoid`).
        let side = |start: FrameId, avoid: FrameId| {
            let mut out = vec![(start, Vec::<RelationId>::new(), vec![start, avoid])];
            let mut i = 0;
            while i < out.len() {
                let (frame, path, frames) = out[i].clone();
                i += 1;
                for &next_rid in model.relations_at(frame) {
                    if next_rid == rid || !self.usable(model, next_rid, path.len() + 2) {
                        continue;
                    }
                    let Some(n) = model.relation(next_rid) else {
                        continue;
                    };
                    let next = n.other(frame);
                    if !frames.contains(&next) {
                        let mut longer = path.clone();
                        longer.push(next_rid);
                        let mut on_path = frames.clone();
                        on_path.push(next);
                        out.push((next, longer, on_path));
                    }
                }
            }
            out.into_iter().map(|(f, p, _)| (f, p)).collect::<Vec<_>>()
        };
        let mut hops = Vec::new();
        let before: Vec<_> = side(r.from, r.to)
            .into_iter()
            .filter(|(f, _)| self.joinable(model, *f, &mut hops))
            .collect();
        let after: Vec<_> = side(r.to, r.from)
            .into_iter()
            .filter(|(f, _)| self.joinable(model, *f, &mut hops))
            .collect();
        let mut levels: Vec<Vec<(FrameId, FrameId, Vec<RelationId>)>> = Vec::new();
        for (u, to_u) in &before {
            for (v, to_v) in &after {
                if u == v
                    || to_u.iter().any(|x| to_v.contains(x))
                    || to_u.len() + to_v.len() + 1 > 1
                        && to_u
                            .iter()
                            .chain(to_v)
                            .any(|x| !self.usable(model, *x, to_u.len() + to_v.len() + 1))
                {
                    continue;
                }
                let mut lseq: Vec<RelationId> = to_u.iter().rev().copied().collect();
                lseq.push(rid);
                lseq.extend_from_slice(to_v);
                let depth = lseq.len();
                if levels.len() < depth {
                    levels.resize(depth, Vec::new());
                }
                levels[depth - 1].push((*u, *v, lseq));
            }
        }
        for level in &mut levels {
            level.sort_by_key(|(u, v, _)| (*u, *v));
        }
        levels
    }

    fn add_estimate(
        &mut self,
        model: &Model,
        mut lseq: Vec<RelationId>,
        mut from: FrameId,
        mut to: FrameId,
        mut gseq: Vec<(Step, bool)>,
        base_hops: usize,
    ) {
        // A prior estimate of a relation now resolved by a cycle goes.
        let priors: Vec<EstimateId> = lseq
            .iter()
            .filter_map(|r| self.covered_by.get(r.0 as usize).copied().flatten())
            .filter(|e| self.estimates.get(e).is_some_and(|e| e.prior))
            .collect();
        self.drop_estimates(model, priors);
        let mut project_onto = None;
        if let [rid] = lseq.as_slice()
            && let Some(r) = model.relation(*rid)
        {
            // Orient a single-relation estimate like its relation.
            if r.from != from {
                std::mem::swap(&mut from, &mut to);
                gseq.reverse();
                for (_, forward) in &mut gseq {
                    *forward = !*forward;
                }
            }
            // A Dynamic Connection read from its own State observation lies on its manifold
            // already: no projection (it is on the hot path of every arm-chain query).
            let own_state = matches!(gseq.as_slice(), [(Step::Observation(o), true)]
                if model.observation(*o).is_some_and(|o| o.kind == ObservationKind::State));
            if !own_state {
                project_onto = Some(*rid);
            }
        } else if to < from {
            // A shortcut runs from the lower frame id to the higher, however it was found.
            std::mem::swap(&mut from, &mut to);
            lseq.reverse();
            gseq.reverse();
            for (_, forward) in &mut gseq {
                *forward = !*forward;
            }
        }
        let mut inputs = BTreeSet::new();
        let mut position_only = Vec::new();
        for (i, (step, _)) in gseq.iter().enumerate() {
            match step {
                Step::Observation(o) => {
                    inputs.insert(*o);
                }
                Step::Estimate(e) => {
                    if let Some(e) = self.estimates.get(e) {
                        inputs.extend(e.inputs.iter().copied());
                    }
                }
                Step::Fixed(_) => {}
            }
            for f in self.position_only(model, *step) {
                let at_end = (i == 0 && *f == from) || (i + 1 == gseq.len() && *f == to);
                if at_end && !position_only.contains(f) {
                    position_only.push(*f);
                }
            }
        }
        let dynamic = lseq.iter().any(|r| {
            model
                .relation(*r)
                .is_some_and(|r| matches!(r.kind, RelationKind::Dynamic { .. }))
        });
        self.insert(
            model,
            Estimate {
                from,
                to,
                lseq,
                gseq,
                project_onto,
                prior: false,
                inputs: inputs.into_iter().collect(),
                dynamic,
                position_only,
                base_hops,
            },
        );
    }

    fn insert(&mut self, model: &Model, estimate: Estimate) {
        let id = EstimateId(self.next_id);
        self.next_id += 1;
        for &rid in &estimate.lseq {
            let index = rid.0 as usize;
            if self.covered_by.len() <= index {
                self.covered_by
                    .resize(model.relation_capacity().max(index + 1), None);
            }
            self.covered_by[index] = Some(id);
        }
        for frame in [estimate.from, estimate.to] {
            let at = self.estimates_at.partition_point(|x| *x < (frame, id));
            self.estimates_at.insert(at, (frame, id));
        }
        for (step, _) in &estimate.gseq {
            if let Step::Estimate(used) = step {
                self.users.entry(*used).or_default().push(id);
            }
        }
        self.estimates.insert(id, std::sync::Arc::new(estimate));
    }

    /// Removes the estimates `ids` and every estimate built on them; returns the frames of
    /// the logical relations they had covered (that still exist) and those relations.
    fn drop_estimates(
        &mut self,
        model: &Model,
        ids: Vec<EstimateId>,
    ) -> (BTreeSet<FrameId>, Vec<RelationId>) {
        let mut stack = ids;
        let mut freed = BTreeSet::new();
        let mut relations = Vec::new();
        while let Some(id) = stack.pop() {
            let Some(e) = self.estimates.remove(&id) else {
                continue;
            };
            for rid in &e.lseq {
                if let Some(slot) = self.covered_by.get_mut(rid.0 as usize)
                    && *slot == Some(id)
                {
                    *slot = None;
                }
                if let Some(r) = model.relation(*rid) {
                    freed.insert(r.from);
                    freed.insert(r.to);
                    relations.push(*rid);
                }
            }
            for frame in [e.from, e.to] {
                if let Ok(at) = self.estimates_at.binary_search(&(frame, id)) {
                    self.estimates_at.remove(at);
                }
            }
            for (step, _) in &e.gseq {
                if let Step::Estimate(used) = step
                    && let Some(list) = self.users.get_mut(used)
                {
                    list.retain(|x| *x != id);
                }
            }
            if let Some(dependents) = self.users.remove(&id) {
                stack.extend(dependents);
            }
        }
        (freed, relations)
    }

    /// Drops `ids` (and what is built on them) and searches again through the freed relations
    /// (every lseq whose rank could change holds one); derives anew on a preemption.
    fn drop_and_search(&mut self, model: &Model, ids: Vec<EstimateId>) {
        if ids.is_empty() {
            return;
        }
        let (_, relations) = self.drop_estimates(model, ids);
        let freed: Vec<RelationId> = relations
            .iter()
            .copied()
            .filter(|r| self.is_uncovered(model, *r))
            .collect();
        if self.search_through(model, &freed) {
            self.add_priors(model, relations);
        } else {
            self.derive_all(model);
        }
    }

    /// Reacts to one change of the common model (already applied to `model`).
    pub(crate) fn on_change(&mut self, model: &Model, change: &Change) {
        self.paths.clear();
        self.react(model, change);
    }

    /// Whether `observation` was one this view's cycles may use (kind and systems).
    fn could_use(&self, observation: &crate::Observation) -> bool {
        observation.kind.gives_full_pose() && observation.systems.contains(&self.system)
    }

    /// Whether a State observation of the Dynamic Connection `from → to` is in this view.
    fn state_observed(&self, model: &Model, from: FrameId, to: FrameId) -> bool {
        model.observations_at(from).iter().any(|o| {
            model.observation(*o).is_some_and(|o| {
                o.kind == ObservationKind::State
                    && o.from == from
                    && o.to == to
                    && self.could_use(o)
            })
        })
    }

    fn react(&mut self, model: &Model, change: &Change) {
        match change {
            Change::FrameAdded(_) => {}
            Change::RelationAdded(rid) => {
                let Some(r) = model.relation(*rid) else {
                    return;
                };
                // A Fixed Position, or a Dynamic Connection that makes a State observation
                // usable, changes the base graph (every rank): derive anew.
                let state_observed = matches!(r.kind, RelationKind::Dynamic { .. })
                    && self.state_observed(model, r.from, r.to);
                if r.fixed_position().is_some() || state_observed {
                    self.derive_all(model);
                } else if self.search_through(model, &[*rid]) {
                    self.add_priors(model, [*rid]);
                } else {
                    self.derive_all(model);
                }
            }
            Change::RelationRemoved(rid, relation) => {
                let state_observed = matches!(relation.kind, RelationKind::Dynamic { .. })
                    && self.state_observed(model, relation.from, relation.to);
                if relation.fixed_position().is_some() || state_observed {
                    self.derive_all(model);
                    return;
                }
                let ids: Vec<EstimateId> = self
                    .covered_by
                    .get(rid.0 as usize)
                    .copied()
                    .flatten()
                    .into_iter()
                    .collect();
                self.drop_and_search(model, ids);
            }
            Change::ObservationAdded(oid) => {
                if self.in_view(model, *oid) {
                    self.derive_all(model);
                }
            }
            Change::ObservationRemoved(_, observation) => {
                if self.could_use(observation) {
                    self.derive_all(model);
                }
            }
        }
    }

    /// Composes a sequence of steps, each valued by `value` (pose `from_from_to` and twist
    /// of `to` relative to `from`, in `from`, as the step is declared); the paper's lines
    /// 13-26 of Algorithm 1.
    pub(crate) fn compose(
        steps: &[(Step, bool)],
        value: impl FnMut(Step) -> Result<(Pose, Twist)>,
    ) -> Result<(Pose, Twist)> {
        Self::compose_with(steps, true, value)
    }

    /// [`Structure::compose`]; without `with_twist` only the poses are composed (the twist
    /// returned is zero and the steps' twists are ignored).
    pub(crate) fn compose_with(
        steps: &[(Step, bool)],
        with_twist: bool,
        mut value: impl FnMut(Step) -> Result<(Pose, Twist)>,
    ) -> Result<(Pose, Twist)> {
        let mut pose = Pose::identity();
        let mut twist = Twist::zero();
        for &(step, forward) in steps {
            let (mut p, mut t) = value(step)?;
            if !forward {
                if with_twist {
                    t = t.inverse(&p);
                }
                p = p.inverse();
            }
            if with_twist {
                twist = twist.compose(&pose, &t, &p);
            }
            pose *= p;
        }
        Ok((pose, twist))
    }

    /// A query `from → to` over the current estimates: the shortest geometric path whose
    /// data are available (a path whose step fails for want of data is retried without that
    /// step: an equally short path first, else the next longer one; when none has data, the
    /// first path's error).
    pub(crate) fn query(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
        value: impl FnMut(Step) -> Result<(Pose, Twist)>,
    ) -> Result<(Pose, Twist)> {
        self.query_with(model, from, to, true, value)
    }

    /// [`Structure::query`]; without `with_twist` only the pose is composed (zero twist).
    pub(crate) fn query_with(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
        with_twist: bool,
        mut value: impl FnMut(Step) -> Result<(Pose, Twist)>,
    ) -> Result<(Pose, Twist)> {
        let cached = self.paths.get((from, to));
        let first: QueryPath = match cached {
            Some(Some(path)) => path,
            Some(None) => return Err(self.no_path_error(model, from, to)),
            None => {
                let Some(path) = self.query_path(model, from, to, &[]) else {
                    self.paths.put((from, to), None);
                    return Err(self.no_path_error(model, from, to));
                };
                let path: QueryPath = path.into();
                self.paths
                    .put((from, to), Some(std::sync::Arc::clone(&path)));
                path
            }
        };
        let mut path: std::borrow::Cow<'_, [(Step, bool)]> = std::borrow::Cow::Borrowed(&first);
        let mut avoid = Vec::new();
        let mut first_error = None;
        loop {
            let mut failed = None;
            let result = Self::compose_with(&path, with_twist, |step| {
                value(step).inspect_err(|_| failed = Some(step))
            });
            match result {
                Ok(v) => return Ok(v),
                Err(e) => {
                    let wants_data = matches!(
                        e,
                        Error::NoData { .. }
                            | Error::StaleData { .. }
                            | Error::StaleSensor { .. }
                            | Error::QueryTimeOutOfRange { .. }
                    );
                    let error = first_error.get_or_insert(e).clone();
                    let Some(step) = failed.filter(|_| wants_data && avoid.len() < 16) else {
                        return Err(error);
                    };
                    avoid.push(step);
                    match self.query_path(model, from, to, &avoid) {
                        Some(p) => path = std::borrow::Cow::Owned(p),
                        None => return Err(error),
                    }
                }
            }
        }
    }

    /// The value of a Fixed Position step.
    pub(crate) fn fixed_value(model: &Model, rid: RelationId) -> Result<(Pose, Twist)> {
        model
            .relation(rid)
            .and_then(|r| r.fixed_position())
            .map(|p| (*p, Twist::zero()))
            .ok_or_else(|| Error::UnknownRelation {
                from: format!("#{}", rid.0),
                to: String::new(),
            })
    }

    /// An estimate's value from its composed gseq: projected on its relation's degrees of
    /// freedom; a Placement has zero twist; a prior estimate is the prior.
    /// The prior of the Placement an estimate stands for, if it has one: the value of an
    /// estimate of that Placement while no consistent data have corrected it yet.
    pub(crate) fn prior_of(model: &Model, e: &Estimate) -> Option<(Pose, Twist)> {
        match e
            .project_onto
            .and_then(|rid| model.relation(rid))
            .map(|r| &r.kind)
        {
            Some(RelationKind::Placement {
                prior: Some(prior), ..
            }) => Some((*prior, Twist::zero())),
            _ => None,
        }
    }

    pub(crate) fn finish(
        model: &Model,
        e: &Estimate,
        composed: (Pose, Twist),
    ) -> Result<(Pose, Twist)> {
        let (pose, twist) = composed;
        let relation = e.project_onto.and_then(|rid| model.relation(rid));
        if e.prior {
            return Self::prior_of(model, e).ok_or_else(|| Error::UnknownRelation {
                from: model.frame_name(e.from).to_string(),
                to: model.frame_name(e.to).to_string(),
            });
        }
        let pose = match relation {
            Some(r) => Self::without_invented_rotation(e, r, pose),
            None => pose,
        };
        match relation {
            // Placements are constant until moved: their estimate has no velocity.
            Some(r) if matches!(r.kind, RelationKind::Placement { .. }) => {
                Ok((r.project(&pose), Twist::zero()))
            }
            Some(r) => Ok((r.project(&pose), twist)),
            None => Ok((pose, twist)),
        }
    }

    /// A composed `from_from_to` with one end reached only through a position observation
    /// (paper §4.3: such an observation "does not give the full transformation"): the
    /// translation is the data's, the rotation the relation's prior's (a Placement), the
    /// identity without one, as the UKF keeps it. With the `from` end position-only the
    /// data give `to_from_from`'s translation, so the rotation is set on that side.
    fn without_invented_rotation(
        e: &Estimate,
        relation: &crate::LogicalRelation,
        pose: Pose,
    ) -> Pose {
        let (to_open, from_open) = (
            e.position_only.contains(&e.to),
            e.position_only.contains(&e.from),
        );
        if to_open == from_open {
            return pose;
        }
        let rotation = match &relation.kind {
            RelationKind::Placement {
                prior: Some(prior), ..
            } => prior.rotation,
            _ => nalgebra::UnitQuaternion::identity(),
        };
        if to_open {
            Pose::from_parts(pose.translation, rotation)
        } else {
            let to_from_from = pose.inverse();
            Pose::from_parts(to_from_from.translation, rotation.inverse()).inverse()
        }
    }

    fn describe_step(&self, model: &Model, step: Step, forward: bool) -> String {
        let (kind, from, to) = match step {
            Step::Fixed(rid) => model.relation(rid).map_or(("fixed", "?", "?"), |r| {
                ("fixed", model.frame_name(r.from), model.frame_name(r.to))
            }),
            Step::Estimate(eid) => self
                .estimates
                .get(&eid)
                .map_or(("estimate", "?", "?"), |e| {
                    ("estimate", model.frame_name(e.from), model.frame_name(e.to))
                }),
            Step::Observation(oid) => {
                model
                    .observation(oid)
                    .map_or(("observation", "?", "?"), |o| {
                        (
                            "observation",
                            model.frame_name(o.from),
                            model.frame_name(o.to),
                        )
                    })
            }
        };
        let label = match step {
            Step::Observation(oid) => {
                format!(
                    "{kind} {}",
                    model.observation(oid).map_or("?", |o| o.sensor.as_str())
                )
            }
            _ => kind.to_string(),
        };
        let mark = if forward { "" } else { "~" };
        format!("{mark}{label} {from} -> {to}")
    }

    pub(crate) fn relation_name(model: &Model, rid: RelationId) -> String {
        model.relation(rid).map_or_else(
            || "?".to_string(),
            |r| {
                format!(
                    "{} {} -> {}",
                    r.kind.name(),
                    model.frame_name(r.from),
                    model.frame_name(r.to)
                )
            },
        )
    }

    /// The frames joined to `frame` by Fixed Positions and the view's observations.
    fn component(&self, model: &Model, frame: FrameId, limit: usize) -> Vec<FrameId> {
        let mut seen = vec![frame];
        let mut visited = HashSet::from([frame]);
        let mut queue = VecDeque::from([frame]);
        let mut hops = Vec::new();
        while let Some(f) = queue.pop_front() {
            hops.clear();
            self.hops(model, f, true, false, &mut hops);
            for hop in &hops {
                if matches!(hop.step, Step::Estimate(_)) {
                    continue;
                }
                if seen.len() < limit && visited.insert(hop.other) {
                    seen.push(hop.other);
                    queue.push_back(hop.other);
                }
            }
        }
        seen
    }

    pub(crate) fn reason_unresolved(&self, model: &Model, rid: RelationId) -> String {
        let Some(r) = model.relation(rid) else {
            return "removed".to_string();
        };
        let name = |fs: &[FrameId]| {
            let names: Vec<&str> = fs.iter().map(|f| model.frame_name(*f)).collect();
            names.join(", ")
        };
        if self.joined(model, r.from, r.to) {
            return format!(
                "`{}` and `{}` are joined only through Estimated Positions (or through a frame whose rotation only a position observation gives): a cycle needs an observation or Fixed Position (Algorithm 1, line 10)",
                model.frame_name(r.from),
                model.frame_name(r.to),
            );
        }
        let a = self.component(model, r.from, 8);
        let b = self.component(model, r.to, 8);
        let partial: Vec<&str> = model
            .observations()
            .filter(|(_, o)| {
                !o.kind.gives_full_pose()
                    && o.systems.contains(&self.system)
                    && [o.from, o.to]
                        .iter()
                        .any(|f| a.contains(f) || b.contains(f))
            })
            .map(|(_, o)| o.sensor.as_str())
            .collect();
        let mut reason = format!(
            "no cycle closes it: no geometric relation or full observation joins `{}` (with [{}]) to `{}` (with [{}]); a pose or position observation between a frame of the first group and one of the second would close a cycle",
            model.frame_name(r.from),
            name(&a),
            model.frame_name(r.to),
            name(&b),
        );
        if !partial.is_empty() {
            reason.push_str(&format!(
                "; the partial observations [{}] here need the UKF estimator",
                partial.join(", ")
            ));
        }
        reason
    }

    /// The Estimated Positions as a view reports them, in creation order.
    pub(crate) fn infos(&self, model: &Model) -> Vec<EstimateInfo> {
        self.estimates
            .iter()
            .map(|(&id, e)| EstimateInfo {
                id,
                from: model.frame_name(e.from).to_string(),
                to: model.frame_name(e.to).to_string(),
                logical: e
                    .lseq
                    .iter()
                    .map(|r| Self::relation_name(model, *r))
                    .collect(),
                geometric: if e.prior {
                    vec!["prior".to_string()]
                } else {
                    e.gseq
                        .iter()
                        .map(|(s, f)| self.describe_step(model, *s, *f))
                        .collect()
                },
                relations: e.lseq.clone(),
                fixed: e
                    .gseq
                    .iter()
                    .filter_map(|(s, _)| match s {
                        Step::Fixed(r) => Some(*r),
                        _ => None,
                    })
                    .collect(),
                sensors: e
                    .gseq
                    .iter()
                    .filter_map(|(s, _)| match s {
                        Step::Observation(o) => model.observation(*o).map(|o| o.sensor.clone()),
                        _ => None,
                    })
                    .collect(),
                uses: e
                    .gseq
                    .iter()
                    .filter_map(|(s, _)| match s {
                        Step::Estimate(x) => Some(*x),
                        _ => None,
                    })
                    .collect(),
                prior: e.prior,
            })
            .collect()
    }

    /// Every estimate with its cycle, every relation left without any geometric relation.
    pub(crate) fn explain(&self, model: &Model) -> Explanation {
        let unresolved = model
            .relations()
            .filter(|(rid, _)| self.is_unresolved(model, *rid))
            .map(|(rid, _)| Unresolved {
                relation: Self::relation_name(model, rid),
                reason: self.reason_unresolved(model, rid),
            })
            .collect();
        Explanation {
            system: self.system.clone(),
            estimates: self.infos(model),
            unresolved,
            ..Explanation::default()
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
