//! How the UKF view takes samples: sensor-given relations first, then one predict and one
//! joint update per filter and time stamp, all or nothing.

use super::gate::{SensorGate, Verdict};
use super::layout::{ObservationRole, RelationPath};
use super::measure::{self, StateModel};
use super::unscented;
use super::{
    Block, Dispatch, Given, Item, Measured, Plan, Prepared, Scratch, Segment, UkfEstimator,
    compose_origin, compose_segments, var_poses,
};
use crate::{
    Error, Measurement, Model, MotionModel, ObservationId, Pose, RelationId, RelationKind, Result,
    Sample, Twist,
};

impl UkfEstimator {
    /// Where the value of sensor-given relation `rid` comes from (`None`: it is not one).
    pub(super) fn given_of(&self, model: &Model, rid: RelationId) -> Option<Given> {
        let oid = self.layout.stand_in.get(&rid)?;
        let r = model.relation(rid)?;
        let o = model.observation(*oid)?;
        let motion = match &r.kind {
            RelationKind::Dynamic { motion } => Some(motion.clone()),
            _ => None,
        };
        Some(Given {
            history: *oid,
            motion,
            invert: o.from != r.from,
        })
    }

    /// The value `from_from_to` (and twist) of a sensor-given relation at `t_secs`, in the
    /// relation's direction.
    pub(super) fn given_value(&self, given: &Given, t_secs: f64) -> Option<(Pose, Twist)> {
        let samples = self.sensors.held(given.history);
        let (pose, twist) = measure::sensor_value_at(samples, given.motion.as_ref(), t_secs)?;
        if given.invert {
            Some((pose.inverse(), twist.inverse(&pose)))
        } else {
            Some((pose, twist))
        }
    }

    /// The value `from_from_to` (and twist) of a sensor-given relation at `t_secs`, in the
    /// relation's direction.
    pub(super) fn sensor_given(
        &self,
        model: &Model,
        rid: RelationId,
        t_secs: f64,
    ) -> Option<(Pose, Twist)> {
        self.given_value(&self.given_of(model, rid)?, t_secs)
    }

    /// How each observation's samples are taken, by observation id (after the blocks are
    /// built): the paths resolved once per topology, not per sample.
    pub(super) fn derive_dispatch(&self, model: &Model) -> Vec<Dispatch> {
        let mut out = Vec::new();
        for (oid, role) in &self.layout.roles {
            let index = oid.0 as usize;
            if out.len() <= index {
                out.resize(index + 1, Dispatch::Ignore);
            }
            out[index] = match role {
                ObservationRole::StandsIn(_) => Dispatch::StandsIn,
                ObservationRole::Measures(b) => self
                    .plan(model, *b, *oid)
                    .map_or(Dispatch::Ignore, Dispatch::Measures),
                _ => Dispatch::Ignore,
            };
        }
        out
    }

    fn plan(&self, model: &Model, bi: usize, oid: ObservationId) -> Option<Plan> {
        let block = self.blocks.get(bi)?;
        let (_, path) = block.spec.observations.iter().find(|(o, _)| *o == oid)?;
        let o = model.observation(oid)?;
        let noise_var: Vec<f64> = o.noise_std.iter().map(|s| s * s).collect();
        if o.kind == crate::ObservationKind::State {
            let rid = path.first()?.0;
            let var = block.vars.iter().position(|v| v.rid == rid)?;
            return Some(Plan {
                block: bi,
                items: Vec::new(),
                state_var: Some(var),
                noise_var,
            });
        }
        let mut items: Vec<Item> = Vec::with_capacity(path.len());
        for &(rid, forward) in path {
            let r = model.relation(rid)?;
            if let Some(p) = r.fixed_position() {
                let p = if forward { *p } else { p.inverse() };
                if let Some(Item::Const(last)) = items.last_mut() {
                    *last *= p;
                } else {
                    items.push(Item::Const(p));
                }
            } else if self.layout.stand_in.contains_key(&rid) {
                items.push(Item::Given {
                    given: self.given_of(model, rid)?,
                    forward,
                });
            } else {
                let var = block.vars.iter().position(|v| v.rid == rid)?;
                items.push(Item::Var { var, forward });
            }
        }
        Some(Plan {
            block: bi,
            items,
            state_var: None,
            noise_var,
        })
    }

    /// Appends the segments of `plan` at `t_secs` to `out` (`false`: a sensor-given
    /// relation on it has no data yet). `cache` holds the sensor-given values at `t_secs`.
    fn plan_segments(
        &self,
        plan: &Plan,
        t_secs: f64,
        out: &mut Vec<Segment>,
        cache: &mut Vec<(usize, f64, Pose)>,
    ) -> bool {
        let push_const = |out: &mut Vec<Segment>, p: Pose, fresh: bool| {
            if !fresh && let Some(Segment::Const(last)) = out.last_mut() {
                *last *= p;
            } else {
                out.push(Segment::Const(p));
            }
        };
        let start = out.len();
        for item in &plan.items {
            let fresh = out.len() == start;
            match item {
                Item::Const(p) => push_const(out, *p, fresh),
                Item::Given { given, forward } => {
                    // One history gives one relation: its value at `t_secs` is cached.
                    let found = cache
                        .iter()
                        .find(|(h, t, _)| *h == given.history.0 as usize && *t == t_secs)
                        .map(|(.., p)| *p);
                    let value = match found {
                        Some(p) => p,
                        None => {
                            let Some((p, _)) = self.given_value(given, t_secs) else {
                                return false;
                            };
                            cache.push((given.history.0 as usize, t_secs, p));
                            p
                        }
                    };
                    push_const(out, if *forward { value } else { value.inverse() }, fresh);
                }
                Item::Var { var, forward } => out.push(Segment::Var {
                    var: *var,
                    forward: *forward,
                }),
            }
        }
        true
    }

    /// The segments of a path for the variables of `block` at `t_secs` (`None`: a
    /// sensor-given relation on it has no data yet, or a relation is of another filter).
    pub(super) fn segments(
        &self,
        model: &Model,
        block: &Block,
        path: &RelationPath,
        t_secs: f64,
        cache: &mut Vec<(RelationId, f64, Pose)>,
    ) -> Option<Vec<Segment>> {
        let mut out: Vec<Segment> = Vec::with_capacity(path.len());
        for &(rid, forward) in path {
            let r = model.relation(rid)?;
            let constant = if let Some(p) = r.fixed_position() {
                Some(*p)
            } else if self.layout.stand_in.contains_key(&rid) {
                match cache.iter().find(|(r, t, _)| *r == rid && *t == t_secs) {
                    Some((_, _, p)) => Some(*p),
                    None => {
                        let p = self.sensor_given(model, rid, t_secs)?.0;
                        cache.push((rid, t_secs, p));
                        Some(p)
                    }
                }
            } else {
                None
            };
            match constant {
                Some(p) => {
                    let p = if forward { p } else { p.inverse() };
                    if let Some(Segment::Const(last)) = out.last_mut() {
                        *last *= p;
                    } else {
                        out.push(Segment::Const(p));
                    }
                }
                None => {
                    let var = block.vars.iter().position(|v| v.rid == rid)?;
                    out.push(Segment::Var { var, forward });
                }
            }
        }
        Some(out)
    }

    pub(super) fn prepare(
        &self,
        model: &Model,
        block: &Block,
        oid: ObservationId,
        value: &Measurement,
        t_secs: f64,
        cache: &mut Vec<(RelationId, f64, Pose)>,
    ) -> Option<Prepared> {
        let (_, path) = block.spec.observations.iter().find(|(o, _)| *o == oid)?;
        let o = model.observation(oid)?;
        let state_var = if o.kind == crate::ObservationKind::State {
            let rid = path.first()?.0;
            Some(block.vars.iter().position(|v| v.rid == rid)?)
        } else {
            None
        };
        let segments = if state_var.is_some() {
            Vec::new()
        } else {
            self.segments(model, block, path, t_secs, cache)?
        };
        Some(Prepared {
            segments,
            state_var,
            value: value.clone(),
            rows: measure::residual_dim(value),
        })
    }

    pub(super) fn residual_of(
        block: &Block,
        p: &Prepared,
        x: &[f64],
        poses: &[Pose],
        out: &mut [f64],
    ) {
        Self::residual_into(block, &p.segments, p.state_var, &p.value, x, poses, out);
    }

    /// The residual of one measurement for the sigma point `x` (its relations' transforms
    /// `poses`): along `segments`, or of the state of variable block `state_var`.
    fn residual_into(
        block: &Block,
        segments: &[Segment],
        state_var: Option<usize>,
        value: &Measurement,
        x: &[f64],
        poses: &[Pose],
        out: &mut [f64],
    ) {
        match state_var {
            Some(vi) => {
                let Some(v) = block.vars.get(vi) else {
                    return;
                };
                let yaw = matches!(v.model, StateModel::Motion(MotionModel::OmniBase));
                measure::residual(
                    value,
                    &Pose::identity(),
                    Some((&x[v.offset..v.offset + v.dim], yaw)),
                    out,
                );
            }
            None => match value {
                // Only the origin of `to` matters: transform one point, right to left.
                Measurement::Distance(d) => out[0] = compose_origin(segments, poses).norm() - d,
                Measurement::Height(h) => out[0] = compose_origin(segments, poses).z - h,
                Measurement::Position(z) => {
                    out[..3].copy_from_slice((compose_origin(segments, poses) - z).as_slice())
                }
                _ => {
                    let pose = compose_segments(segments, poses);
                    measure::residual(value, &pose, None, out);
                }
            },
        }
    }

    /// Takes a batch of samples: checks every one, applies all or none.
    pub(super) fn apply(&mut self, model: &Model, samples: &[Sample]) -> Result<()> {
        let mut scratch = std::mem::take(&mut self.scratch);
        let result = self.apply_with(model, samples, &mut scratch);
        self.scratch = scratch;
        result
    }

    fn apply_with(&mut self, model: &Model, samples: &[Sample], sc: &mut Scratch) -> Result<()> {
        // Stale check over the batch (a sensor twice in it must also grow).
        sc.ids.clear();
        sc.seen.clear();
        for s in samples {
            let oid = model.observation_of(&s.sensor)?;
            let latest = sc
                .seen
                .iter()
                .rev()
                .find(|(o, _)| *o == oid)
                .map(|(_, t)| *t)
                .or_else(|| self.latest_stamp.get(oid.0 as usize).copied().flatten());
            if let Some(latest) = latest
                && s.stamp_secs <= latest
            {
                return Err(Error::StaleSample {
                    sensor: s.sensor.to_string(),
                    stamp_secs: s.stamp_secs,
                    latest_secs: latest,
                });
            }
            if let (Some(c), Some(o)) = (&s.covariance, model.observation(oid)) {
                let rows = measure::residual_dim(&s.value);
                if c.nrows() != rows || c.ncols() != rows {
                    return Err(Error::MeasurementMismatch {
                        sensor: s.sensor.to_string(),
                        expected: format!("{} covariance of {rows}×{rows}", o.kind.name()),
                    });
                }
            }
            sc.seen.push((oid, s.stamp_secs));
            sc.ids.push(oid);
        }
        // Sensor-given relations first, so measurements of the batch see them.
        sc.undo.clear();
        sc.verdicts.clear();
        self.sensors.set_batch(true);
        for (s, oid) in samples.iter().zip(&sc.ids) {
            let index = oid.0 as usize;
            if matches!(self.dispatch.get(index), Some(Dispatch::StandsIn))
                && let Some(ObservationRole::StandsIn(rid)) = self.layout.roles.get(oid)
                && let Some(given) = self.given_of(model, *rid)
                && let Some(stamped) = measure::stamped(given.motion.as_ref(), s)
            {
                let inserted = self
                    .sensors
                    .insert(*oid, stamped, measure::GIVEN_WINDOW_SECS);
                sc.undo.push(inserted);
            }
        }
        let result = self.apply_measurements(model, samples, sc);
        if result.is_err() {
            for inserted in sc.undo.drain(..).rev() {
                self.sensors.undo(inserted);
            }
        }
        self.sensors.set_batch(false);
        match result {
            Ok(()) => {
                for (bi, mut belief, time) in sc.states.drain(..) {
                    if let Some(block) = self.blocks.get_mut(bi) {
                        std::mem::swap(&mut block.belief, &mut belief);
                        block.time_secs = time;
                        block.updated = true;
                        fold_references(block);
                    }
                    sc.spare.push(belief);
                }
                for &(bi, oid, verdict) in &sc.verdicts {
                    if self.gates.len() <= oid {
                        self.gates.resize(oid + 1, SensorGate::default());
                    }
                    self.gates[oid] = self.gates[oid].next(verdict);
                    if verdict == Verdict::Refused
                        && let Some(block) = self.blocks.get_mut(bi)
                    {
                        block.outliers += 1;
                    }
                }
                for &(oid, t) in &sc.seen {
                    let index = oid.0 as usize;
                    if self.latest_stamp.len() <= index {
                        self.latest_stamp.resize(index + 1, None);
                    }
                    self.latest_stamp[index] = Some(t);
                    self.newest_secs = Some(self.newest_secs.map_or(t, |n| n.max(t)));
                }
                Ok(())
            }
            Err(e) => {
                sc.spare.extend(sc.states.drain(..).map(|(_, g, _)| g));
                Err(e)
            }
        }
    }

    /// The predict and joint update of every filter and stamp of the batch, into
    /// `sc.states` (the blocks are left as they are).
    fn apply_measurements(
        &self,
        model: &Model,
        samples: &[Sample],
        sc: &mut Scratch,
    ) -> Result<()> {
        // (block, stamp, sample index) of every measurement, in time order.
        let mut work = std::mem::take(&mut sc.work);
        work.clear();
        for (i, (s, oid)) in samples.iter().zip(&sc.ids).enumerate() {
            if let Some(Dispatch::Measures(plan)) = self.dispatch.get(oid.0 as usize) {
                work.push((plan.block, s.stamp_secs, i));
            }
        }
        // A total order (the sample index last): the unstable sort is deterministic.
        work.sort_unstable_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)).then(a.2.cmp(&b.2)));
        let result = self.run_work(model, samples, &work, sc);
        sc.work = work;
        result
    }

    fn run_work(
        &self,
        model: &Model,
        samples: &[Sample],
        work: &[(usize, f64, usize)],
        sc: &mut Scratch,
    ) -> Result<()> {
        let mut k = 0;
        while k < work.len() {
            let (bi, stamp, _) = work[k];
            let mut end = k + 1;
            while end < work.len() && work[end].0 == bi && work[end].1 == stamp {
                end += 1;
            }
            let Some(block) = self.blocks.get(bi) else {
                k = end;
                continue;
            };
            let slot = match sc.states.iter().position(|(b, ..)| *b == bi) {
                Some(p) => p,
                None => {
                    let mut g = sc.spare.pop().unwrap_or_default();
                    unscented::assign(&mut g, &block.belief);
                    sc.states.push((bi, g, block.time_secs));
                    sc.states.len() - 1
                }
            };
            let time = sc.states[slot].2;
            // Predict to the stamp (a sample older than the filter is applied at its time).
            let new_time = match time {
                Some(t) if stamp > t => {
                    self.predict_in(model, block, &mut sc.states[slot].1, t, stamp, &mut sc.ws)
                        .map_err(|e| self.block_error(model, block, e))?;
                    stamp
                }
                Some(t) => t,
                None => stamp,
            };
            // A sample older than the filter: its expected value is that of the state
            // brought back to its stamp by the motion models (retrodiction of each sigma
            // point; the process noise over the lag is not added).
            let lag_secs = if block.dynamic { new_time - stamp } else { 0.0 };
            sc.states[slot].2 = Some(new_time);
            sc.segments.clear();
            sc.measured.clear();
            sc.given_cache.clear();
            let mut m = 0;
            for &(_, _, i) in &work[k..end] {
                let s = &samples[i];
                let Some(Dispatch::Measures(plan)) = self.dispatch.get(sc.ids[i].0 as usize) else {
                    continue;
                };
                let start = sc.segments.len();
                if plan.state_var.is_none()
                    && !self.plan_segments(
                        plan,
                        s.stamp_secs,
                        &mut sc.segments,
                        &mut sc.given_cache,
                    )
                {
                    sc.segments.truncate(start);
                    continue;
                }
                let rows = measure::residual_dim(&s.value);
                sc.measured.push(Measured {
                    segments: start..sc.segments.len(),
                    state_var: plan.state_var,
                    sample: i,
                    rows,
                });
                m += rows;
            }
            if m > 0 {
                // Gated: the measurements of a filter that has taken data, unless their
                // sensor's last samples were all refused (then the filter is wrong).
                sc.gate_rows.clear();
                for me in &sc.measured {
                    let gated = block.updated && self.gate(sc, sc.ids[me.sample].0 as usize).armed;
                    sc.gate_rows.push((me.rows, gated));
                }
                // The predicted belief becomes the prior; the posterior is written over the
                // filter's working copy.
                std::mem::swap(&mut sc.prior, &mut sc.states[slot].1);
                self.update_measured(block, samples, lag_secs, slot, sc)
                    .map_err(|e| self.block_error(model, block, e))?;
                if !sc.rejected.is_empty() {
                    // Again without the outliers (none gated: the others passed already).
                    let rejected = std::mem::take(&mut sc.rejected);
                    let mut index = 0;
                    sc.measured.retain(|me| {
                        let keep = !rejected.contains(&index);
                        index += 1;
                        if !keep {
                            sc.verdicts
                                .push((bi, sc.ids[me.sample].0 as usize, Verdict::Refused));
                        }
                        keep
                    });
                    sc.rejected = rejected;
                    sc.gate_rows.clear();
                    sc.gate_rows
                        .extend(sc.measured.iter().map(|me| (me.rows, false)));
                    if sc.measured.is_empty() {
                        std::mem::swap(&mut sc.prior, &mut sc.states[slot].1);
                    } else {
                        self.update_measured(block, samples, lag_secs, slot, sc)
                            .map_err(|e| self.block_error(model, block, e))?;
                    }
                }
                // The verdicts on the samples taken (a probable one only when it changes its
                // sensor's gate, so that the common step records nothing).
                for (index, me) in sc.measured.iter().enumerate() {
                    let oid = sc.ids[me.sample].0 as usize;
                    if sc.improbable.contains(&index) {
                        sc.verdicts.push((bi, oid, Verdict::Improbable));
                    } else if !self.gate(sc, oid).steady() {
                        sc.verdicts.push((bi, oid, Verdict::Probable));
                    }
                }
            }
            k = end;
        }
        Ok(())
    }
}

impl UkfEstimator {
    /// Observation `oid`'s outlier gate, with the verdicts of the batch so far
    /// (`sc.verdicts`).
    fn gate(&self, sc: &Scratch, oid: usize) -> SensorGate {
        let stored = self.gates.get(oid).copied().unwrap_or_default();
        sc.verdicts
            .iter()
            .filter(|v| v.1 == oid)
            .fold(stored, |g, v| g.next(v.2))
    }

    /// The joint update of `sc.measured` (rows gated as `sc.gate_rows` says) from
    /// `sc.prior` into the working copy `slot`; the refused measurements' indices go to
    /// `sc.rejected` (and then nothing is updated).
    fn update_measured(
        &self,
        block: &Block,
        samples: &[Sample],
        lag_secs: f64,
        slot: usize,
        sc: &mut Scratch,
    ) -> std::result::Result<(), unscented::StepError> {
        let m: usize = sc.measured.iter().map(|me| me.rows).sum();
        unscented::reshape(&mut sc.r, m, m);
        sc.r.fill(0.0);
        let mut row = 0;
        for me in &sc.measured {
            let s = &samples[me.sample];
            match (
                &s.covariance,
                self.dispatch.get(sc.ids[me.sample].0 as usize),
            ) {
                (Some(c), _) => sc.r.view_mut((row, row), (me.rows, me.rows)).copy_from(c),
                (None, Some(Dispatch::Measures(plan))) => {
                    for (d, v) in plan.noise_var.iter().enumerate().take(me.rows) {
                        sc.r[(row + d, row + d)] = *v;
                    }
                }
                (None, _) => {}
            }
            row += me.rows;
        }
        let Scratch {
            ws,
            prior,
            states,
            segments,
            measured,
            poses,
            r,
            back,
            gate_rows,
            rejected,
            improbable,
            ..
        } = sc;
        unscented::update_into(
            prior,
            &mut states[slot].1,
            &block.weights,
            &block.angles,
            r,
            self.parameters.max_iterations,
            unscented::Gate {
                rows: gate_rows,
                rejected,
                improbable,
            },
            ws,
            |x, out| {
                let x = if lag_secs > 0.0 {
                    back.clear();
                    back.extend_from_slice(x);
                    for v in &block.vars {
                        v.model
                            .transition(&mut back[v.offset..v.offset + v.dim], -lag_secs);
                    }
                    back.as_slice()
                } else {
                    x
                };
                var_poses(&block.vars, x, poses);
                let mut row = 0;
                for me in measured.iter() {
                    Self::residual_into(
                        block,
                        &segments[me.segments.clone()],
                        me.state_var,
                        &samples[me.sample].value,
                        x,
                        poses,
                        &mut out[row..row + me.rows],
                    );
                    row += me.rows;
                }
            },
        )
    }
}

/// Folds the rotation perturbation of full placements into their reference rotation.
pub(super) fn fold_references(block: &mut Block) {
    for v in &mut block.vars {
        if let StateModel::Full { reference } = &mut v.model {
            let r = nalgebra::Vector3::new(
                block.belief.mean[v.offset + 3],
                block.belief.mean[v.offset + 4],
                block.belief.mean[v.offset + 5],
            );
            *reference *= nalgebra::UnitQuaternion::from_scaled_axis(r);
            for i in 3..6 {
                block.belief.mean[v.offset + i] = 0.0;
            }
        }
    }
}
