//! What the UKF view says about itself: its filter blocks, their state variables and the
//! observations feeding each, and the observations that add nothing observable.

use super::layout::ObservationRole;
use super::measure;
use super::{
    Block, FilterBlock, UkfEstimator, compose_segments, observation_name, relation_name, var_poses,
};
use crate::estimator::{EstimateId, EstimateInfo, Explanation, Unresolved};
use crate::{Model, ObservationId};

impl UkfEstimator {
    /// Whether an observation of a block depends on its state at the current mean (central
    /// differences of its residual): `None` when it does, the reason when it does not.
    pub(super) fn unobservable(
        &self,
        model: &Model,
        block: &Block,
        oid: ObservationId,
    ) -> Option<String> {
        let o = model.observation(oid)?;
        let now = self.newest_secs.unwrap_or(0.0);
        let state_dim = o.noise_std.len();
        let mut p = self.prepare(
            model,
            block,
            oid,
            &measure::placeholder(o.kind, state_dim),
            now,
            &mut Vec::new(),
        )?;
        let x0 = block.belief.mean.as_slice().to_vec();
        let mut poses = Vec::new();
        var_poses(&block.vars, &x0, &mut poses);
        let expected = compose_segments(&p.segments, &poses);
        let q = p
            .state_var
            .map(|vi| {
                let v = &block.vars[vi];
                x0[v.offset..v.offset + v.dim].to_vec()
            })
            .unwrap_or_default();
        p.value = measure::measurement_like(&p.value, &expected, &q);
        let mut plus = vec![0.0; p.rows];
        let mut minus = vec![0.0; p.rows];
        for k in 0..x0.len() {
            let mut x = x0.clone();
            x[k] += 1e-5;
            var_poses(&block.vars, &x, &mut poses);
            Self::residual_of(block, &p, &x, &poses, &mut plus);
            x[k] -= 2e-5;
            var_poses(&block.vars, &x, &mut poses);
            Self::residual_of(block, &p, &x, &poses, &mut minus);
            if plus.iter().zip(&minus).any(|(a, b)| (a - b).abs() > 1e-12) {
                return None;
            }
        }
        let names: Vec<String> = block
            .vars
            .iter()
            .filter_map(|v| {
                model.relation(v.rid).map(|r| {
                    format!(
                        "{} of {}",
                        r.kind.state_variables().join(", "),
                        relation_name(model, v.rid)
                    )
                })
            })
            .collect();
        Some(format!(
            "adds nothing observable: its expected {} does not change with the filter's state ({})",
            o.kind.name(),
            names.join("; ")
        ))
    }

    pub(super) fn block_info(&self, model: &Model, block: &Block) -> FilterBlock {
        let mut state_variables = Vec::new();
        for v in &block.vars {
            if let Some(r) = model.relation(v.rid) {
                for name in r.kind.state_variables() {
                    state_variables.push(format!(
                        "{} -> {}: {name}",
                        model.frame_name(r.from),
                        model.frame_name(r.to)
                    ));
                }
            }
        }
        let sensors = block
            .spec
            .observations
            .iter()
            .filter_map(|(o, _)| model.observation(*o).map(|o| o.sensor.clone()))
            .collect();
        let unobservable = block
            .spec
            .observations
            .iter()
            .filter_map(|(oid, _)| {
                let reason = self.unobservable(model, block, *oid)?;
                Some((model.observation(*oid)?.sensor.clone(), reason))
            })
            .collect();
        FilterBlock {
            id: block.id,
            relations: block
                .spec
                .relations
                .iter()
                .map(|r| relation_name(model, *r))
                .collect(),
            state_variables,
            sensors,
            unobservable,
            time_secs: block.time_secs,
            outliers: block.outliers,
        }
    }

    pub(super) fn estimate_infos(&self, model: &Model) -> Vec<EstimateInfo> {
        let mut out = Vec::new();
        for (rid, r) in model.relations() {
            if r.fixed_position().is_some() {
                continue;
            }
            let (geometric, sensors) = if let Some(oid) = self.layout.stand_in.get(&rid) {
                let sensor = model
                    .observation(*oid)
                    .map_or_else(String::new, |o| o.sensor.clone());
                (vec![observation_name(model, *oid)], vec![sensor])
            } else if let Some(block) = self
                .layout
                .block_of
                .get(&rid)
                .and_then(|b| self.blocks.get(*b))
            {
                let mut geometric = vec![format!(
                    "filter #{} ({})",
                    block.id,
                    r.kind.state_variables().join(", ")
                )];
                let mut sensors = Vec::new();
                for (oid, _) in &block.spec.observations {
                    geometric.push(observation_name(model, *oid));
                    if let Some(o) = model.observation(*oid) {
                        sensors.push(o.sensor.clone());
                    }
                }
                (geometric, sensors)
            } else {
                continue;
            };
            out.push(EstimateInfo {
                id: EstimateId(out.len() as u32),
                from: model.frame_name(r.from).to_string(),
                to: model.frame_name(r.to).to_string(),
                logical: vec![relation_name(model, rid)],
                geometric,
                relations: vec![rid],
                fixed: Vec::new(),
                sensors,
                uses: Vec::new(),
                // A filter's estimate, not the Placement's prior.
                prior: false,
            });
        }
        out
    }

    pub(super) fn explanation(&self, model: &Model) -> Explanation {
        let mut unresolved = Vec::new();
        for block in &self.blocks {
            if block.spec.observations.is_empty() {
                for rid in &block.spec.relations {
                    unresolved.push(Unresolved {
                        relation: relation_name(model, *rid),
                        reason: format!(
                            "filter #{}: no observation of this view depends on it; the UKF only predicts it from its prior",
                            block.id
                        ),
                    });
                }
            }
            for (oid, _) in &block.spec.observations {
                if let Some(reason) = self.unobservable(model, block, *oid) {
                    unresolved.push(Unresolved {
                        relation: observation_name(model, *oid),
                        reason: format!("filter #{}: {reason}", block.id),
                    });
                }
            }
        }
        for (oid, role) in &self.layout.roles {
            let reason = match role {
                ObservationRole::NothingToEstimate => {
                    "adds nothing: every relation on its path is a Fixed Position or sensor-given"
                }
                ObservationRole::NotConnected => "no path of logical relations joins its frames",
                ObservationRole::NotAState => {
                    "a state observation needs a Dynamic Connection from -> to between its frames"
                }
                _ => continue,
            };
            unresolved.push(Unresolved {
                relation: observation_name(model, *oid),
                reason: reason.to_string(),
            });
        }
        Explanation {
            system: self.system.clone(),
            estimates: self.estimate_infos(model),
            unresolved,
            ..Explanation::default()
        }
    }
}
