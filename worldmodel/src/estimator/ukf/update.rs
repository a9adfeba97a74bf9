//! How the UKF view takes samples: sensor-given relations first, then one predict and one
//! joint update per filter and time stamp, all or nothing.

use nalgebra::DMatrix;

use super::layout::{ObservationRole, RelationPath};
use super::measure::{self, History, StateModel};
use super::unscented::{self, Gaussian};
use super::{Block, Prepared, Segment, UkfEstimator, compose_origin, compose_segments, var_poses};
use crate::{
    Error, Measurement, Model, MotionModel, ObservationId, Pose, RelationId, RelationKind, Result,
    Sample, Twist,
};

impl UkfEstimator {
    /// The value `from_from_to` (and twist) of a sensor-given relation at `t_secs`, in the
    /// relation's direction.
    pub(super) fn sensor_given(
        &self,
        model: &Model,
        rid: RelationId,
        t_secs: f64,
    ) -> Option<(Pose, Twist)> {
        let oid = self.layout.stand_in.get(&rid)?;
        let r = model.relation(rid)?;
        let o = model.observation(*oid)?;
        let motion = match &r.kind {
            RelationKind::Dynamic { motion } => Some(motion),
            _ => None,
        };
        let history = self.sensors.get(oid.0 as usize)?.as_ref()?;
        let (pose, twist) = measure::sensor_value_at(history, motion, t_secs)?;
        if o.from == r.from {
            Some((pose, twist))
        } else {
            Some((pose.inverse(), twist.inverse(&pose)))
        }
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
        match p.state_var {
            Some(vi) => {
                let v = &block.vars[vi];
                let yaw = matches!(v.model, StateModel::Motion(MotionModel::OmniBase));
                measure::residual(
                    &p.value,
                    &Pose::identity(),
                    Some((&x[v.offset..v.offset + v.dim], yaw)),
                    out,
                );
            }
            None => match &p.value {
                // Only the origin of `to` matters: transform one point, right to left.
                Measurement::Distance(d) => out[0] = compose_origin(&p.segments, poses).norm() - d,
                Measurement::Height(h) => out[0] = compose_origin(&p.segments, poses).z - h,
                Measurement::Position(z) => {
                    out[..3].copy_from_slice((compose_origin(&p.segments, poses) - z).as_slice())
                }
                _ => {
                    let pose = compose_segments(&p.segments, poses);
                    measure::residual(&p.value, &pose, None, out);
                }
            },
        }
    }

    /// Takes a batch of samples: checks every one, applies all or none.
    pub(super) fn apply(&mut self, model: &Model, samples: &[Sample]) -> Result<()> {
        // Stale check over the batch (a sensor twice in it must also grow).
        let mut ids = Vec::with_capacity(samples.len());
        let mut seen: Vec<(ObservationId, f64)> = Vec::new();
        for s in samples {
            let oid = model.observation_of(&s.sensor)?;
            let latest = seen
                .iter()
                .rev()
                .find(|(o, _)| *o == oid)
                .map(|(_, t)| *t)
                .or_else(|| self.latest_stamp.get(oid.0 as usize).copied().flatten());
            if let Some(latest) = latest
                && s.stamp_secs <= latest
            {
                return Err(Error::StaleSample {
                    sensor: s.sensor.clone(),
                    stamp_secs: s.stamp_secs,
                    latest_secs: latest,
                });
            }
            if let (Some(c), Some(o)) = (&s.covariance, model.observation(oid)) {
                let rows = measure::residual_dim(&s.value);
                if c.nrows() != rows || c.ncols() != rows {
                    return Err(Error::MeasurementMismatch {
                        sensor: s.sensor.clone(),
                        expected: format!("{} covariance of {rows}×{rows}", o.kind.name()),
                    });
                }
            }
            seen.push((oid, s.stamp_secs));
            ids.push(oid);
        }
        // Sensor-given relations first, so measurements of the batch see them.
        let mut undo: Vec<(usize, Option<measure::Stamped>)> = Vec::new();
        for (s, oid) in samples.iter().zip(&ids) {
            if matches!(
                self.layout.roles.get(oid),
                Some(ObservationRole::StandsIn(_))
            ) {
                let index = oid.0 as usize;
                if self.sensors.len() <= index {
                    self.sensors.resize(index + 1, None);
                }
                let dropped = self.sensors[index]
                    .get_or_insert_with(History::default)
                    .push(s);
                undo.push((index, dropped));
            }
        }
        match self.apply_measurements(model, samples, &ids) {
            Ok(results) => {
                for (bi, belief, time) in results {
                    let block = &mut self.blocks[bi];
                    block.belief = belief;
                    block.time_secs = time;
                    block.updated = true;
                    fold_references(block);
                }
                for (oid, t) in seen {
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
                for (index, dropped) in undo.into_iter().rev() {
                    if let Some(Some(h)) = self.sensors.get_mut(index) {
                        h.undo(dropped);
                    }
                }
                Err(e)
            }
        }
    }

    pub(super) fn apply_measurements(
        &self,
        model: &Model,
        samples: &[Sample],
        ids: &[ObservationId],
    ) -> Result<Vec<(usize, Gaussian, Option<f64>)>> {
        // (block, stamp, sample index) of every measurement, in time order.
        let mut work: Vec<(usize, f64, usize)> = samples
            .iter()
            .zip(ids)
            .enumerate()
            .filter_map(|(i, (s, oid))| match self.layout.roles.get(oid) {
                Some(ObservationRole::Measures(b)) => Some((*b, s.stamp_secs, i)),
                _ => None,
            })
            .collect();
        work.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        let mut states: Vec<(usize, Gaussian, Option<f64>)> = Vec::new();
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
            let slot = states.iter().position(|(b, ..)| *b == bi);
            let (belief, time) = match slot {
                Some(p) => (&states[p].1, states[p].2),
                None => (&block.belief, block.time_secs),
            };
            // Predict to the stamp (a sample older than the filter is applied at its time).
            let (predicted, new_time) = match time {
                Some(t) if stamp > t => (
                    self.predict_belief(model, block, belief, t, stamp)
                        .map_err(|e| self.block_error(model, block, e))?,
                    stamp,
                ),
                Some(t) => (belief.clone(), t),
                None => (belief.clone(), stamp),
            };
            let mut prepared = Vec::new();
            let mut cache = Vec::new();
            for &(_, _, i) in &work[k..end] {
                let s = &samples[i];
                if let Some(p) =
                    self.prepare(model, block, ids[i], &s.value, s.stamp_secs, &mut cache)
                {
                    prepared.push((p, i));
                }
            }
            let updated = if prepared.is_empty() {
                predicted
            } else {
                let m: usize = prepared.iter().map(|(p, _)| p.rows).sum();
                let mut r = DMatrix::zeros(m, m);
                let mut row = 0;
                for (p, i) in &prepared {
                    match (&samples[*i].covariance, model.observation(ids[*i])) {
                        (Some(c), _) => r.view_mut((row, row), (p.rows, p.rows)).copy_from(c),
                        (None, Some(o)) => {
                            for (d, s) in o.noise_std.iter().enumerate().take(p.rows) {
                                r[(row + d, row + d)] = s * s;
                            }
                        }
                        (None, None) => {}
                    }
                    row += p.rows;
                }
                let mut poses = Vec::with_capacity(block.vars.len());
                unscented::update(
                    &predicted,
                    &block.weights,
                    &block.angles,
                    &r,
                    self.parameters.max_iterations,
                    |x, out| {
                        var_poses(&block.vars, x, &mut poses);
                        let mut row = 0;
                        for (p, _) in &prepared {
                            Self::residual_of(block, p, x, &poses, &mut out[row..row + p.rows]);
                            row += p.rows;
                        }
                    },
                )
                .map_err(|e| self.block_error(model, block, e))?
            };
            match slot {
                Some(p) => states[p] = (bi, updated, Some(new_time)),
                None => states.push((bi, updated, Some(new_time))),
            }
            k = end;
        }
        Ok(states)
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
