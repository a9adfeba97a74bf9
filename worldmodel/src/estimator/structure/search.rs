//! The search of Algorithm 1: the gseq joining a lseq's ends (not made of estimates alone),
//! the full derivation length by length in the canonical order, and the search of the lseqs
//! through given relations (an incremental reaction's candidates).

use super::*;

impl Structure {
    /// The shortest gseq `a → b` that is not made of estimates alone (Alg. 1 line 10).
    pub(super) fn gseq(&self, model: &Model, a: FrameId, b: FrameId) -> Option<Vec<(Step, bool)>> {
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
    pub(super) fn base_hops(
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
    pub(super) fn base_len(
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
    pub(super) fn has_base_hop(&self, model: &Model, frame: FrameId, hops: &mut Vec<Hop>) -> bool {
        hops.clear();
        self.hops(model, frame, true, false, hops);
        hops.iter().any(|h| !matches!(h.step, Step::Estimate(_)))
    }

    /// Whether any geometric path (estimates included) joins `a` and `b`.
    pub(super) fn joined(&self, model: &Model, a: FrameId, b: FrameId) -> bool {
        shortest_path(a, b, |f, out| {
            self.hops_between(model, f, (a, b), true, out)
        })
        .is_some()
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
    pub(super) fn paths_of_length(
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
    pub(super) fn add_priors(
        &mut self,
        model: &Model,
        candidates: impl IntoIterator<Item = RelationId>,
    ) {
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
    pub(super) fn search_through(&mut self, model: &Model, through: &[RelationId]) -> bool {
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
    pub(super) fn joinable(&self, model: &Model, frame: FrameId, hops: &mut Vec<Hop>) -> bool {
        self.has_base_hop(model, frame, hops)
    }

    /// Every path of uncovered relations through `rid` (a relation just added), grouped by
    /// length: a path ending at one end of `rid`, `rid`, and a path from its other end.
    pub(super) fn lseq_levels_through(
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
}
