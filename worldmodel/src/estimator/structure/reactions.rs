//! The reactions to model changes (Fig. 8 and 9): estimates added with their reverse index,
//! dropped with everything that used them, the lseqs through freed relations searched again.

use super::*;

impl Structure {
    pub(super) fn add_estimate(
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

    pub(super) fn insert(&mut self, model: &Model, estimate: Estimate) {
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
    pub(super) fn drop_estimates(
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
    pub(super) fn drop_and_search(&mut self, model: &Model, ids: Vec<EstimateId>) {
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
    pub(super) fn could_use(&self, observation: &crate::Observation) -> bool {
        observation.kind.gives_full_pose() && observation.systems.contains(&self.system)
    }

    /// Whether a State observation of the Dynamic Connection `from → to` is in this view.
    pub(super) fn state_observed(&self, model: &Model, from: FrameId, to: FrameId) -> bool {
        model.observations_at(from).iter().any(|o| {
            model.observation(*o).is_some_and(|o| {
                o.kind == ObservationKind::State
                    && o.from == from
                    && o.to == to
                    && self.could_use(o)
            })
        })
    }

    pub(super) fn react(&mut self, model: &Model, change: &Change) {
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
}
