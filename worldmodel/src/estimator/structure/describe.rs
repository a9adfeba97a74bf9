//! Descriptions of the structure: estimate infos, `explain`, why a relation is unresolved.

use super::*;

impl Structure {
    pub(super) fn describe_step(&self, model: &Model, step: Step, forward: bool) -> String {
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
    pub(super) fn component(&self, model: &Model, frame: FrameId, limit: usize) -> Vec<FrameId> {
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
