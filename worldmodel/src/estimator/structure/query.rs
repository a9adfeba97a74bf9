//! Queries and composition: the query path over Fixed Positions and estimates, an estimate's
//! value composed from its steps' values, and the projection on the relation's degrees of
//! freedom (no invented rotation at a position-only end).

use super::*;

impl Structure {
    /// The fewest-hop query path `from → to` over Fixed Positions and estimates (priors
    /// included), skipping the steps in `avoid`.
    pub(crate) fn query_path(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
        avoid: &[Step],
    ) -> Option<Vec<(Step, bool)>> {
        shortest_path(from, to, |f, out| {
            let start = out.len();
            self.hops_between(model, f, (from, to), false, out);
            if !avoid.is_empty() {
                let mut i = start;
                while i < out.len() {
                    if avoid.contains(&out[i].step) {
                        out.swap_remove(i);
                    } else {
                        i += 1;
                    }
                }
            }
        })
    }

    /// The error for a query without any path: why, when the two frames are one logical
    /// relation.
    pub(crate) fn no_path_error(&self, model: &Model, from: FrameId, to: FrameId) -> Error {
        if let Some(rid) = model.relation_between(from, to)
            && self.is_uncovered(model, rid)
        {
            return Error::NotEstimable {
                from: model.frame_name(from).to_string(),
                to: model.frame_name(to).to_string(),
                system: self.system.clone(),
                reason: self.reason_unresolved(model, rid),
            };
        }
        Error::NotConnected {
            from: model.frame_name(from).to_string(),
            to: model.frame_name(to).to_string(),
            system: self.system.clone(),
        }
    }

    /// Composes a sequence of steps, each valued by `value` (pose `from_from_to` and twist
    /// of `to` relative to `from`, in `from`, as the step is declared); the paper's lines
    /// 13-26 of Algorithm 1.
    pub(crate) fn compose(
        steps: &[(Step, bool)],
        value: impl FnMut(Step) -> Result<(Pose, Twist)>,
    ) -> Result<(Pose, Twist)> {
        Self::compose_with(steps, true, value)
    }

    /// [`Structure::compose`]; without `with_twist` only the poses are composed (the twist
    /// returned is zero and the steps' twists are ignored).
    pub(crate) fn compose_with(
        steps: &[(Step, bool)],
        with_twist: bool,
        mut value: impl FnMut(Step) -> Result<(Pose, Twist)>,
    ) -> Result<(Pose, Twist)> {
        let mut pose = Pose::identity();
        let mut twist = Twist::zero();
        for &(step, forward) in steps {
            let (mut p, mut t) = value(step)?;
            if !forward {
                if with_twist {
                    t = t.inverse(&p);
                }
                p = p.inverse();
            }
            if with_twist {
                twist = twist.compose(&pose, &t, &p);
            }
            pose *= p;
        }
        Ok((pose, twist))
    }

    /// A query `from → to` over the current estimates: the shortest geometric path whose
    /// data are available (a path whose step fails for want of data is retried without that
    /// step: an equally short path first, else the next longer one; when none has data, the
    /// first path's error).
    pub(crate) fn query(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
        value: impl FnMut(Step) -> Result<(Pose, Twist)>,
    ) -> Result<(Pose, Twist)> {
        self.query_with(model, from, to, true, value)
    }

    /// [`Structure::query`]; without `with_twist` only the pose is composed (zero twist).
    pub(crate) fn query_with(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
        with_twist: bool,
        mut value: impl FnMut(Step) -> Result<(Pose, Twist)>,
    ) -> Result<(Pose, Twist)> {
        let cached = self.paths.get((from, to));
        let first: QueryPath = match cached {
            Some(Some(path)) => path,
            Some(None) => return Err(self.no_path_error(model, from, to)),
            None => {
                let Some(path) = self.query_path(model, from, to, &[]) else {
                    self.paths.put((from, to), None);
                    return Err(self.no_path_error(model, from, to));
                };
                let path: QueryPath = path.into();
                self.paths
                    .put((from, to), Some(std::sync::Arc::clone(&path)));
                path
            }
        };
        let mut path: std::borrow::Cow<'_, [(Step, bool)]> = std::borrow::Cow::Borrowed(&first);
        let mut avoid = Vec::new();
        let mut first_error = None;
        loop {
            let mut failed = None;
            let result = Self::compose_with(&path, with_twist, |step| {
                value(step).inspect_err(|_| failed = Some(step))
            });
            match result {
                Ok(v) => return Ok(v),
                Err(e) => {
                    let wants_data = matches!(
                        e,
                        Error::NoData { .. }
                            | Error::StaleData { .. }
                            | Error::StaleSensor { .. }
                            | Error::QueryTimeOutOfRange { .. }
                    );
                    let error = first_error.get_or_insert(e).clone();
                    let Some(step) = failed.filter(|_| wants_data && avoid.len() < 16) else {
                        return Err(error);
                    };
                    avoid.push(step);
                    match self.query_path(model, from, to, &avoid) {
                        Some(p) => path = std::borrow::Cow::Owned(p),
                        None => return Err(error),
                    }
                }
            }
        }
    }

    /// The value of a Fixed Position step.
    pub(crate) fn fixed_value(model: &Model, rid: RelationId) -> Result<(Pose, Twist)> {
        model
            .relation(rid)
            .and_then(|r| r.fixed_position())
            .map(|p| (*p, Twist::zero()))
            .ok_or_else(|| Error::UnknownRelation {
                from: format!("#{}", rid.0),
                to: String::new(),
            })
    }

    /// An estimate's value from its composed gseq: projected on its relation's degrees of
    /// freedom; a Placement has zero twist; a prior estimate is the prior.
    /// The prior of the Placement an estimate stands for, if it has one: the value of an
    /// estimate of that Placement while no consistent data have corrected it yet.
    pub(crate) fn prior_of(model: &Model, e: &Estimate) -> Option<(Pose, Twist)> {
        match e
            .project_onto
            .and_then(|rid| model.relation(rid))
            .map(|r| &r.kind)
        {
            Some(RelationKind::Placement {
                prior: Some(prior), ..
            }) => Some((*prior, Twist::zero())),
            _ => None,
        }
    }

    pub(crate) fn finish(
        model: &Model,
        e: &Estimate,
        composed: (Pose, Twist),
    ) -> Result<(Pose, Twist)> {
        let (pose, twist) = composed;
        let relation = e.project_onto.and_then(|rid| model.relation(rid));
        if e.prior {
            return Self::prior_of(model, e).ok_or_else(|| Error::UnknownRelation {
                from: model.frame_name(e.from).to_string(),
                to: model.frame_name(e.to).to_string(),
            });
        }
        let pose = match relation {
            Some(r) => Self::without_invented_rotation(e, r, pose),
            None => pose,
        };
        match relation {
            // Placements are constant until moved: their estimate has no velocity.
            Some(r) if matches!(r.kind, RelationKind::Placement { .. }) => {
                Ok((r.project(&pose), Twist::zero()))
            }
            Some(r) => Ok((r.project(&pose), twist)),
            None => Ok((pose, twist)),
        }
    }

    /// A composed `from_from_to` with one end reached only through a position observation
    /// (paper §4.3: such an observation "does not give the full transformation"): the
    /// translation is the data's, the rotation the relation's prior's (a Placement), the
    /// identity without one, as the UKF keeps it. With the `from` end position-only the
    /// data give `to_from_from`'s translation, so the rotation is set on that side.
    pub(super) fn without_invented_rotation(
        e: &Estimate,
        relation: &crate::LogicalRelation,
        pose: Pose,
    ) -> Pose {
        let (to_open, from_open) = (
            e.position_only.contains(&e.to),
            e.position_only.contains(&e.from),
        );
        if to_open == from_open {
            return pose;
        }
        let rotation = match &relation.kind {
            RelationKind::Placement {
                prior: Some(prior), ..
            } => prior.rotation,
            _ => nalgebra::UnitQuaternion::identity(),
        };
        if to_open {
            Pose::from_parts(pose.translation, rotation)
        } else {
            let to_from_from = pose.inverse();
            Pose::from_parts(to_from_from.translation, rotation.inverse()).inverse()
        }
    }
}
