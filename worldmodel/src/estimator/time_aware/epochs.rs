//! Topology epochs: a change of the model at the view's present time freezes the model and
//! structure valid before it (queries at a past time use them), and the pruning of epochs,
//! held values and Placement times no query can reach any more.

use super::*;

impl TimeAwareEstimator {
    pub(super) fn prune(&mut self) {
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
    pub(super) fn forget_dead_held(&mut self) {
        let (structure, past) = (&self.structure, &self.past);
        self.held.retain(|id, _| {
            structure.estimate(*id).is_some()
                || past.iter().any(|e| e.structure.estimate(*id).is_some())
        });
    }

    /// The model and structure valid at `t`.
    pub(super) fn epoch_at<'a>(
        &'a self,
        model: &'a Model,
        t: f64,
    ) -> Result<(&'a Model, &'a Structure)> {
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

    /// The time at which a change stamped `stamp` (`None`: unstamped, the present) starts
    /// its epoch: the stamp within [the current epoch's start, the present]; the current
    /// epoch's start when no sample came since it began (its model is not held apart from
    /// the one before). `None` before any sample.
    fn change_time(&self, stamp: Option<f64>) -> Option<f64> {
        let now = self.history.newest_secs()?;
        let Some(stamp) = stamp else {
            return Some(now);
        };
        match self.current_start {
            Some(start) if self.snapshot_stale => Some(start),
            Some(start) => Some(stamp.min(now).max(start)),
            None => Some(stamp.min(now)),
        }
    }

    /// [`Estimator::on_change`] (`stamp`: [`Estimator::on_change_at`]'s), the memo off.
    pub(super) fn change(&mut self, model: &Model, change: &Change, stamp: Option<f64>) {
        // The pending values are those of the model and structure of the samples.
        self.settle_all();
        let at = self.change_time(stamp);
        if let Some(now) = at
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
                if let Some(at) = at {
                    self.placed.push((*rid, at));
                }
            }
            // A removed Placement's time is kept while a past epoch holds it (`prune`): a
            // query inside its epoch still uses no data from before it.
            _ => {}
        }
        if let Change::ObservationRemoved(oid, _) = change {
            match at {
                Some(at) => self.removed.push((*oid, at)),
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
}
