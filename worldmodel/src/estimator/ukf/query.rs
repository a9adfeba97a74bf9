//! Queries of the UKF view at its newest time: poses and twists composed along the logical
//! path, their covariance, and the state of one relation. A query predicts copies and
//! changes nothing.

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector, Matrix6};

use super::layout::{self, RelationPath};
use super::measure::StateModel;
use super::unscented::Gaussian;
use super::{Block, UkfEstimator};
use crate::{Error, FrameId, Model, Pose, RelationId, Result, Twist};

impl UkfEstimator {
    /// A block's belief at the view's newest time (a predicted copy).
    pub(super) fn belief_now(&self, model: &Model, block: &Block) -> Result<Gaussian> {
        match (block.time_secs, self.newest_secs) {
            (Some(t), Some(now)) if block.dynamic && now > t => self
                .predict_belief(model, block, &block.belief, t, now)
                .map_err(|e| self.block_error(model, block, e)),
            _ => Ok(block.belief.clone()),
        }
    }

    /// The block of a state relation, refusing one that no sample has informed.
    pub(super) fn usable_block(&self, model: &Model, rid: RelationId) -> Result<&Block> {
        let not_estimable = |reason: String| {
            let (from, to) = model.relation(rid).map_or(("?", "?"), |r| {
                (model.frame_name(r.from), model.frame_name(r.to))
            });
            Error::NotEstimable {
                from: from.to_string(),
                to: to.to_string(),
                system: self.system.clone(),
                reason,
            }
        };
        let block = self
            .layout
            .block_of
            .get(&rid)
            .and_then(|b| self.blocks.get(*b))
            .ok_or_else(|| {
                not_estimable("it is a Fixed Position or sensor-given, not a state".to_string())
            })?;
        if block.spec.observations.is_empty() {
            return Err(not_estimable(
                "no observation of this view depends on it (the UKF would only repeat its prior)"
                    .to_string(),
            ));
        }
        // A filter of Placements with priors alone that no sample has updated yet answers
        // their priors (as the other estimators do); any other is not known before data.
        let priors_alone = || {
            block.vars.iter().all(|v| {
                model.relation(v.rid).is_some_and(|r| {
                    matches!(
                        r.kind,
                        crate::RelationKind::Placement { prior: Some(_), .. }
                    )
                })
            })
        };
        if !block.updated && !priors_alone() {
            let sensor = block
                .spec
                .observations
                .first()
                .and_then(|(o, _)| model.observation(*o))
                .map_or_else(String::new, |o| o.sensor.clone());
            return Err(Error::NoData {
                sensor,
                system: self.system.clone(),
            });
        }
        Ok(block)
    }

    /// The path between two frames with each state block's belief at the present time.
    pub(super) fn path_now(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
    ) -> Result<(RelationPath, HashMap<usize, Gaussian>)> {
        let path = layout::logical_path(model, from, to).ok_or_else(|| Error::NotConnected {
            from: model.frame_name(from).to_string(),
            to: model.frame_name(to).to_string(),
            system: self.system.clone(),
        })?;
        let mut beliefs = HashMap::new();
        for &(rid, _) in &path {
            if let Some(&bi) = self.layout.block_of.get(&rid) {
                let block = self.usable_block(model, rid)?;
                self.check_state_fresh(model, block, rid)?;
                if let std::collections::hash_map::Entry::Vacant(e) = beliefs.entry(bi) {
                    e.insert(self.belief_now(model, block)?);
                }
            }
        }
        Ok((path, beliefs))
    }

    /// The value (pose, twist) of one relation on a path, `x` giving state blocks' vectors.
    pub(super) fn relation_value(
        &self,
        model: &Model,
        rid: RelationId,
        states: &HashMap<usize, Gaussian>,
    ) -> Result<(Pose, Twist)> {
        let r = model.relation(rid).ok_or_else(|| Error::UnknownRelation {
            from: format!("#{}", rid.0),
            to: String::new(),
        })?;
        if let Some(p) = r.fixed_position() {
            return Ok((*p, Twist::zero()));
        }
        if let Some(oid) = self.layout.stand_in.get(&rid) {
            let now = self.newest_secs.unwrap_or(0.0);
            self.check_fresh(model, *oid, now)?;
            return self
                .sensor_given(model, rid, now)
                .ok_or_else(|| Error::NoData {
                    sensor: model
                        .observation(*oid)
                        .map_or_else(String::new, |o| o.sensor.clone()),
                    system: self.system.clone(),
                });
        }
        let bi = *self
            .layout
            .block_of
            .get(&rid)
            .ok_or_else(|| Error::NotEstimable {
                from: model.frame_name(r.from).to_string(),
                to: model.frame_name(r.to).to_string(),
                system: self.system.clone(),
                reason: "not in any filter".to_string(),
            })?;
        let block = &self.blocks[bi];
        let g = states.get(&bi).ok_or_else(|| Error::NoData {
            sensor: String::new(),
            system: self.system.clone(),
        })?;
        let v = block
            .vars
            .iter()
            .find(|v| v.rid == rid)
            .ok_or_else(|| Error::NotEstimable {
                from: model.frame_name(r.from).to_string(),
                to: model.frame_name(r.to).to_string(),
                system: self.system.clone(),
                reason: "no state variables".to_string(),
            })?;
        let x = &g.mean.as_slice()[v.offset..v.offset + v.dim];
        Ok((v.model.pose(x), v.model.twist(x)))
    }

    /// [`Error::StaleSensor`] when the newest sample of the sensor `oid` that gives a
    /// sensor-given relation is older than its `max_age_secs` at `t_secs` (the relation is
    /// not extrapolated that far, as the time-aware estimator refuses).
    fn check_fresh(&self, model: &Model, oid: crate::ObservationId, t_secs: f64) -> Result<()> {
        let Some(o) = model.observation(oid) else {
            return Ok(());
        };
        let Some(max_age_secs) = o.max_age_secs else {
            return Ok(());
        };
        let last = self.sensors.newest_stamp(oid);
        match last {
            Some(last_sample_secs) if t_secs - last_sample_secs > max_age_secs => {
                Err(Error::StaleSensor {
                    sensor: o.sensor.clone(),
                    system: self.system.clone(),
                    last_sample_secs,
                    t_secs,
                    age_secs: t_secs - last_sample_secs,
                    max_age_secs,
                })
            }
            _ => Ok(()),
        }
    }

    /// [`Error::StaleSensor`] for a Dynamic Connection of the filter's state when every
    /// observation on whose path it lies has a `max_age_secs` and is older than that at the
    /// view's time (named: the freshest of them): predicted by its velocity state alone it
    /// would be extrapolated further than any of its sensors allows. A Placement is held.
    fn check_state_fresh(&self, model: &Model, block: &Block, rid: RelationId) -> Result<()> {
        let dynamic = model
            .relation(rid)
            .is_some_and(|r| matches!(r.kind, crate::RelationKind::Dynamic { .. }));
        let Some(now) = self.newest_secs else {
            return Ok(());
        };
        if !dynamic {
            return Ok(());
        }
        // The freshest observation through it: (age, its limit, sensor, last stamp).
        let mut freshest: Option<(f64, f64, &str, f64)> = None;
        for (oid, path) in &block.spec.observations {
            if !path.iter().any(|(r, _)| *r == rid) {
                continue;
            }
            let Some(o) = model.observation(*oid) else {
                continue;
            };
            let Some(max_age_secs) = o.max_age_secs else {
                return Ok(());
            };
            let Some(last) = self.latest_stamp.get(oid.0 as usize).copied().flatten() else {
                continue;
            };
            let age = now - last;
            if age <= max_age_secs {
                return Ok(());
            }
            if freshest.is_none_or(|(a, ..)| age < a) {
                freshest = Some((age, max_age_secs, o.sensor.as_str(), last));
            }
        }
        match freshest {
            Some((age_secs, max_age_secs, sensor, last_sample_secs)) => Err(Error::StaleSensor {
                sensor: sensor.to_string(),
                system: self.system.clone(),
                last_sample_secs,
                t_secs: now,
                age_secs,
                max_age_secs,
            }),
            None => Ok(()),
        }
    }

    pub(super) fn compose_path(
        &self,
        model: &Model,
        path: &RelationPath,
        states: &HashMap<usize, Gaussian>,
    ) -> Result<(Pose, Twist)> {
        let mut pose = Pose::identity();
        let mut twist = Twist::zero();
        for &(rid, forward) in path {
            let (mut p, mut t) = self.relation_value(model, rid, states)?;
            if !forward {
                t = t.inverse(&p);
                p = p.inverse();
            }
            twist = twist.compose(&pose, &t, &p);
            pose *= p;
        }
        Ok((pose, twist))
    }

    /// The mean and covariance of the state variables of the relation `rid`
    /// ([`crate::RelationKind::state_variables`] order) at the view's newest time. For a full
    /// Placement the last three entries of the mean are the rotation vector of the whole
    /// rotation and their covariance that of its right perturbation.
    pub fn relation_state(
        &self,
        model: &Model,
        rid: RelationId,
    ) -> Result<(DVector<f64>, DMatrix<f64>)> {
        let block = self.usable_block(model, rid)?;
        let g = self.belief_now(model, block)?;
        let v = block
            .vars
            .iter()
            .find(|v| v.rid == rid)
            .ok_or_else(|| Error::UnknownRelation {
                from: format!("#{}", rid.0),
                to: String::new(),
            })?;
        let mut mean = g.mean.rows(v.offset, v.dim).into_owned();
        if let StateModel::Full { .. } = &v.model {
            let rotation = v.model.pose(mean.as_slice()).rotation.scaled_axis();
            for i in 0..3 {
                mean[3 + i] = rotation[i];
            }
        }
        let covariance = g
            .covariance
            .view((v.offset, v.offset), (v.dim, v.dim))
            .into_owned();
        Ok((mean, covariance))
    }

    pub(super) fn pose_covariance(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
    ) -> Result<(Pose, Matrix6<f64>)> {
        let (path, beliefs) = self.path_now(model, from, to)?;
        let (pose, _) = self.compose_path(model, &path, &beliefs)?;
        let inverse = pose.inverse();
        let mut covariance: Matrix6<f64> = Matrix6::zeros();
        let mut keys: Vec<usize> = beliefs.keys().copied().collect();
        keys.sort_unstable();
        for bi in keys {
            let g = &beliefs[&bi];
            let n = g.mean.len();
            let mut jacobian = DMatrix::zeros(6, n);
            for k in 0..n {
                let h = 1e-6 * g.mean[k].abs().max(1.0);
                let mut plus = beliefs.clone();
                let mut minus = beliefs.clone();
                if let (Some(p), Some(m)) = (plus.get_mut(&bi), minus.get_mut(&bi)) {
                    p.mean[k] += h;
                    m.mean[k] -= h;
                }
                let (pp, _) = self.compose_path(model, &path, &plus)?;
                let (pm, _) = self.compose_path(model, &path, &minus)?;
                let xi = |p: &Pose| {
                    let d = inverse * p;
                    let r = d.rotation.scaled_axis();
                    let t = d.translation.vector;
                    [t.x, t.y, t.z, r.x, r.y, r.z]
                };
                let (a, b) = (xi(&pp), xi(&pm));
                for row in 0..6 {
                    jacobian[(row, k)] = (a[row] - b[row]) / (2.0 * h);
                }
            }
            let part = &jacobian * &g.covariance * jacobian.transpose();
            for r in 0..6 {
                for c in 0..6 {
                    covariance[(r, c)] += 0.5 * (part[(r, c)] + part[(c, r)]);
                }
            }
        }
        if !covariance.iter().all(|v: &f64| v.is_finite()) {
            return Err(Error::NonFinite {
                what: format!(
                    "covariance of `{}` -> `{}` in view `{}`",
                    model.frame_name(from),
                    model.frame_name(to),
                    self.system
                ),
            });
        }
        Ok((pose, covariance))
    }
}
