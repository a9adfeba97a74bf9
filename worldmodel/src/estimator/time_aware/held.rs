//! Held values: the value each estimate had when its data were last consistent (kept for
//! when the data leave the window), and the outlook of what evaluating it now does.

use super::*;

impl TimeAwareEstimator {
    /// The earliest time whose data an estimate may use: when the newest Placement of its
    /// lseq was added (else any time).
    pub(super) fn since_secs(&self, e: &Estimate) -> f64 {
        self.placed
            .iter()
            .filter(|(rid, _)| e.lseq.contains(rid))
            .map(|&(_, at)| at)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The held value of an estimate: a pending one's computed now (its inputs' histories
    /// are those of the sample it waits for), else the one kept.
    pub(super) fn held_value(&self, id: EstimateId) -> Option<Held> {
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
    pub(super) fn outlook(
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
    pub(super) fn outlook_of_one(&self, e: &Estimate, oid: ObservationId) -> Outlook {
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
    pub(super) fn settle(&mut self, model: &Model, ids: &[EstimateId]) {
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
    pub(super) fn settle_all(&mut self) {
        let Some(model) = self.snapshot.clone() else {
            self.pending.clear();
            return;
        };
        let ids: Vec<EstimateId> = self.pending.ids().collect();
        self.settle(&model, &ids);
    }

    /// The estimates (not priors) that depend on observation `oid`, in id order: listed once
    /// per structure.
    pub(super) fn dependents_of(&mut self, oid: ObservationId) -> Dependents {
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
}
