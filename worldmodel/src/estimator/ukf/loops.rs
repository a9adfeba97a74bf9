//! A Placement that closes a logical loop starts from what the loop knows (paper §4.1
//! Fig. 8(a), §4.3): when a filter is built with a new Placement whose ends another path of
//! known relations joins (Fixed Positions, sensor-given relations, state relations of the
//! filter that carry an estimate), its variables start at the composition of that path, with
//! the path's covariance carried through the composition and the cross-covariances that tie
//! the two (the grasp: Gripper → Baton starts where Origin → Baton and Origin → Gripper put
//! it, not at its generic prior). A Placement with a prior of its own then takes that prior as
//! one more piece of information (a Kalman update of the augmented state with the prior as
//! a direct measurement of the new variables). New Placements are taken in relation-id
//! order, each one's path free to use those before it.

use nalgebra::{DMatrix, DVector};

use super::layout::{self, RelationPath};
use super::measure::StateModel;
use super::unscented::wrap_angle;
use super::{UkfEstimator, Var};
use crate::{Model, PlacementDof, Pose, RelationKind};

/// The variance added to the new variables (1e-9: 0.03 mm, 0.03 mrad): their composed
/// covariance is an exact function of the path's, singular together with it.
const JITTER: f64 = 1e-9;

/// The belief a filter is built with, being assembled.
pub(super) struct Building<'a> {
    pub vars: &'a mut [Var],
    /// Whether each variable carries an estimate (kept from an old filter or composed).
    pub known: Vec<bool>,
    pub mean: &'a mut DVector<f64>,
    pub covariance: &'a mut DMatrix<f64>,
    /// The time the sensor-given relations on a path are taken at.
    pub time_secs: Option<f64>,
}

/// The coordinates of `pose` in the chart of a state model (yaw, rotation vector relative to
/// the model's own reference), `None` for a motion model.
fn chart(state: &StateModel, pose: &Pose) -> Option<Vec<f64>> {
    let t = pose.translation.vector;
    match state {
        StateModel::Planar { .. } => Some(vec![t.x, t.y, crate::yaw_of(pose)]),
        StateModel::Full { reference } => {
            let r = (reference.inverse() * pose.rotation).scaled_axis();
            Some(vec![t.x, t.y, t.z, r.x, r.y, r.z])
        }
        StateModel::Motion(_) => None,
    }
}

impl UkfEstimator {
    /// Starts each new Placement of the filter being built that closes a loop from the
    /// composition of the loop's other relations (see the module documentation).
    pub(super) fn close_loops(&self, model: &Model, b: &mut Building<'_>) {
        for i in 0..b.vars.len() {
            if b.known[i] {
                continue;
            }
            let rid = b.vars[i].rid;
            let Some(r) = model.relation(rid) else {
                continue;
            };
            let RelationKind::Placement { dof, prior } = &r.kind else {
                continue;
            };
            let known = |other: crate::RelationId| {
                if other == rid {
                    return false;
                }
                let Some(o) = model.relation(other) else {
                    return false;
                };
                if o.fixed_position().is_some() {
                    return true;
                }
                if self.layout.stand_in.contains_key(&other) {
                    return b
                        .time_secs
                        .or(self.newest_secs)
                        .is_some_and(|t| self.sensor_given(model, other, t).is_some());
                }
                b.vars
                    .iter()
                    .position(|v| v.rid == other)
                    .is_some_and(|j| b.known[j])
            };
            let Some(path) = layout::logical_path_over(model, r.from, r.to, known) else {
                continue;
            };
            if !path.iter().any(|(p, _)| b.vars.iter().any(|v| v.rid == *p)) {
                // Known exactly (Fixed Positions and sensors only): nothing to carry.
                continue;
            }
            let Some(composed) = self.compose_at(model, b, &path, b.mean.as_slice()) else {
                continue;
            };
            // The new variables' chart at the composed value.
            match (&mut b.vars[i].model, dof) {
                (StateModel::Full { reference }, _) => *reference = composed.rotation,
                (StateModel::Planar { z, roll, pitch }, PlacementDof::Planar)
                    if prior.is_none() =>
                {
                    let (r0, p0, _) = composed.rotation.euler_angles();
                    *z = composed.translation.vector.z;
                    (*roll, *pitch) = (r0, p0);
                }
                _ => {}
            }
            let (offset, dim) = (b.vars[i].offset, b.vars[i].dim);
            let state = b.vars[i].model.clone();
            let Some(value) = chart(&state, &composed) else {
                continue;
            };
            let angles = state.angles();
            // d(chart ∘ composition)/dx by central differences over the path's variables.
            let n = b.mean.len();
            let mut jacobian = DMatrix::zeros(dim, n);
            let mut x = b.mean.as_slice().to_vec();
            for (j, v) in b.vars.iter().enumerate() {
                if j == i || !path.iter().any(|(p, _)| *p == v.rid) {
                    continue;
                }
                for k in v.offset..v.offset + v.dim {
                    let h = 1e-6 * x[k].abs().max(1.0);
                    let x0 = x[k];
                    x[k] = x0 + h;
                    let plus = self
                        .compose_at(model, b, &path, &x)
                        .and_then(|p| chart(&state, &p));
                    x[k] = x0 - h;
                    let minus = self
                        .compose_at(model, b, &path, &x)
                        .and_then(|p| chart(&state, &p));
                    x[k] = x0;
                    let (Some(plus), Some(minus)) = (plus, minus) else {
                        continue;
                    };
                    for row in 0..dim {
                        let d = plus[row] - minus[row];
                        let d = if angles[row] { wrap_angle(d) } else { d };
                        jacobian[(row, k)] = d / (2.0 * h);
                    }
                }
            }
            // Augment: x_new = g(x_path), Σ_new = J Σ Jᵀ (+ jitter), Σ_new,· = J Σ.
            for (row, v) in value.iter().enumerate() {
                b.mean[offset + row] = *v;
            }
            let cross = &jacobian * &*b.covariance; // dim × n
            for row in 0..dim {
                for c in 0..n {
                    if c >= offset && c < offset + dim {
                        continue;
                    }
                    b.covariance[(offset + row, c)] = cross[(row, c)];
                    b.covariance[(c, offset + row)] = cross[(row, c)];
                }
            }
            let own = &cross * jacobian.transpose();
            for row in 0..dim {
                for c in 0..dim {
                    b.covariance[(offset + row, offset + c)] =
                        0.5 * (own[(row, c)] + own[(c, row)]);
                }
                b.covariance[(offset + row, offset + row)] += JITTER;
            }
            if let Some(prior) = prior {
                let noise = r.noise_or_default();
                self.fuse_prior(b, i, &state, prior, &noise.prior_std);
            }
            b.known[i] = true;
        }
    }

    /// The composition of `path` for the filter's state `x` (`None`: a relation on it has no
    /// value).
    fn compose_at(
        &self,
        model: &Model,
        b: &Building<'_>,
        path: &RelationPath,
        x: &[f64],
    ) -> Option<Pose> {
        let mut pose = Pose::identity();
        for &(rid, forward) in path {
            let r = model.relation(rid)?;
            let p = if let Some(p) = r.fixed_position() {
                *p
            } else if self.layout.stand_in.contains_key(&rid) {
                self.sensor_given(model, rid, b.time_secs.or(self.newest_secs)?)?
                    .0
            } else {
                let v = b.vars.iter().find(|v| v.rid == rid)?;
                v.model.pose(&x[v.offset..v.offset + v.dim])
            };
            pose *= if forward { p } else { p.inverse() };
        }
        Some(pose)
    }

    /// The Kalman update of the filter being built by the prior of variable block `i`, a
    /// direct measurement of it with covariance `diag(prior_std²)`.
    fn fuse_prior(
        &self,
        b: &mut Building<'_>,
        i: usize,
        state: &StateModel,
        prior: &Pose,
        prior_std: &[f64],
    ) {
        let (offset, dim) = (b.vars[i].offset, b.vars[i].dim);
        let Some(z) = chart(state, prior) else {
            return;
        };
        if prior_std.len() != dim {
            return;
        }
        let angles = state.angles();
        let mut residual = DVector::zeros(dim);
        for row in 0..dim {
            let d = z[row] - b.mean[offset + row];
            residual[row] = if angles[row] { wrap_angle(d) } else { d };
        }
        let mut s = b.covariance.view((offset, offset), (dim, dim)).into_owned();
        for (row, sd) in prior_std.iter().enumerate() {
            s[(row, row)] += sd * sd;
        }
        let Some(s_inv) = s.cholesky().map(|c| c.inverse()) else {
            return;
        };
        let p_h = b.covariance.columns(offset, dim).into_owned(); // n × dim
        let gain = &p_h * &s_inv;
        *b.mean += &gain * residual;
        let update = &gain * p_h.transpose();
        *b.covariance -= &update;
        let symmetric = 0.5 * (&*b.covariance + b.covariance.transpose());
        *b.covariance = symmetric;
        for (row, is_angle) in angles.iter().enumerate() {
            if *is_angle {
                b.mean[offset + row] = wrap_angle(b.mean[offset + row]);
            }
        }
    }
}
