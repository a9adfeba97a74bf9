//! Evaluating an estimate of the time-aware view at a time: each step of its cycle at the
//! consistent time, brought to the query time (constant velocity, or held), memoised.

use super::*;

impl TimeAwareEstimator {
    pub(super) fn step_at(
        &self,
        model: &Model,
        structure: &Structure,
        step: Step,
        t: f64,
        rates: Rates,
    ) -> Result<(Pose, Twist)> {
        match step {
            Step::Fixed(rid) => Structure::fixed_value(model, rid),
            Step::Estimate(eid) => self.estimate_at(model, structure, eid, t, rates),
            Step::Observation(oid) => {
                // A query's path may read a sensor directly: never past its max age.
                self.check_age(model, &[oid], t)?;
                self.history
                    .value_at(oid, t, rates != Rates::PoseOnly)
                    .ok_or_else(|| Error::QueryTimeOutOfRange {
                        system: self.system().to_string(),
                        t_secs: t,
                        reason: format!(
                            "sensor `{}` has no data then",
                            Self::sensor_name(model, oid)
                        ),
                    })
            }
        }
    }

    /// An estimate's value at its consistent time `t_c ≤ t` (not yet brought to `t`).
    ///
    /// Its twist, when its gseq has more than one time-varying step, is the finite
    /// difference of two consistent snapshots, at `t_c − span` and `t_c`, `span` being the
    /// longest segment any input's twist spans at `t_c`: composing each sensor's own finite
    /// difference would add a sparse sensor's mean velocity over its last segment (a 10 Hz
    /// laser: the last 0.1 s) to the others' velocities at `t_c`, a relative velocity that
    /// nothing has (an observer braking while it tracks an object at rest gives the object
    /// its braking speed), which the extrapolation to the query time then turns into an
    /// offset. With [`Rates::Composed`] (the steps of the earlier snapshot, which need their
    /// poses only) the twist is composed.
    pub(super) fn evaluate(
        &self,
        model: &Model,
        structure: &Structure,
        e: &Estimate,
        t: f64,
        rates: Rates,
    ) -> Result<Held> {
        let since = self.since_secs(e);
        // An estimate read from one sensor whose data cover `t` (the arm joints, odometry):
        // its consistent time is `t` and its value the sensor's, found with one search.
        if let ([(Step::Observation(oid), forward)], [input]) =
            (e.gseq.as_slice(), e.inputs.as_slice())
            && oid == input
            && t >= since
            && let Some(value) = self.history.covered_value_at(
                *oid,
                t,
                self.config.consistency_secs,
                rates != Rates::PoseOnly,
            )
        {
            // One step followed forward composes to itself.
            let composed = if *forward {
                value
            } else {
                Structure::compose_with(&e.gseq, rates != Rates::PoseOnly, |_| Ok(value))?
            };
            let (pose, twist) = Structure::finish(model, e, composed)?;
            return Ok(Held {
                t_c_secs: t,
                pose,
                twist,
            });
        }
        let t_c = self.consistent_time(model, &e.inputs, t)?;
        if t_c < since {
            return Err(Error::QueryTimeOutOfRange {
                system: self.system().to_string(),
                t_secs: t,
                reason: format!(
                    "its data have no consistent time since its Placement was added at {since} s"
                ),
            });
        }
        // A pose query wants no twist, unless this estimate is brought forward in time.
        let rates = match rates {
            Rates::PoseOnly if e.dynamic && t > t_c => Rates::Consistent,
            rates => rates,
        };
        let composed = Structure::compose_with(&e.gseq, rates != Rates::PoseOnly, |s| {
            self.step_at(model, structure, s, t_c, rates)
        })?;
        let (pose, mut twist) = Structure::finish(model, e, composed)?;
        let moving_steps = || {
            e.gseq
                .iter()
                .filter(|(s, _)| !matches!(s, Step::Fixed(_)))
                .count()
        };
        if rates == Rates::Consistent && e.dynamic && moving_steps() > 1 {
            let span_secs = e
                .inputs
                .iter()
                .map(|&oid| self.history.segment_secs(oid, t_c))
                .fold(0.0, f64::max);
            if span_secs > 0.0 {
                let t_before = t_c - span_secs;
                // No earlier snapshot (its data left the window): the composed twist.
                if let Ok((before, _)) = Structure::compose(&e.gseq, |s| {
                    self.step_at(model, structure, s, t_before, Rates::Composed)
                })
                .and_then(|c| Structure::finish(model, e, c))
                {
                    twist = crate::estimator::cycle::finite_difference(&before, &pose, span_secs);
                }
            }
        }
        Ok(Held {
            t_c_secs: t_c,
            pose,
            twist,
        })
    }

    /// [`TimeAwareEstimator::estimate_at_uncached`], remembered between changes of the
    /// estimator's state (see [`Memo`]).
    pub(super) fn estimate_at(
        &self,
        model: &Model,
        structure: &Structure,
        id: EstimateId,
        t: f64,
        rates: Rates,
    ) -> Result<(Pose, Twist)> {
        if !self.memo_on {
            return self.estimate_at_uncached(model, structure, id, t, rates);
        }
        let key = MemoKey {
            model: std::ptr::from_ref(model) as usize,
            structure: std::ptr::from_ref(structure) as usize,
            id,
            t_bits: t.to_bits(),
            rates,
        };
        if let Some(value) = self.memo.get(&key) {
            return value;
        }
        let value = self.estimate_at_uncached(model, structure, id, t, rates);
        self.memo.put(key, &value);
        value
    }

    pub(super) fn estimate_at_uncached(
        &self,
        model: &Model,
        structure: &Structure,
        id: EstimateId,
        t: f64,
        rates: Rates,
    ) -> Result<(Pose, Twist)> {
        let e = structure
            .estimate(id)
            .ok_or_else(|| Error::UnknownRelation {
                from: format!("estimate #{}", id.0),
                to: String::new(),
            })?;
        if e.prior {
            return Structure::finish(model, e, (Pose::identity(), Twist::zero()));
        }
        // A Placement or Static Connection is held constant (it changes only to correct
        // measurement errors): its value stays that of its last consistent snapshot however
        // old the data are. Only a Dynamic Connection's extrapolation has a max age.
        let held_constant = !e.dynamic;
        if !held_constant {
            self.check_age(model, &e.inputs, t)?;
        }
        let held = match self.evaluate(model, structure, e, t, rates) {
            Ok(held) => held,
            // The snapshot's data may have left the window (a sensor that stopped while
            // others went on): the value taken when they were last complete.
            Err(err @ Error::QueryTimeOutOfRange { .. }) => match self.held_value(id) {
                Some(h) if h.t_c_secs <= t => h,
                // A Placement that no consistent data have corrected yet: its prior (a
                // baton just grasped that the laser no longer sees: the grasp pose).
                _ => {
                    return Structure::prior_of(model, e)
                        .filter(|_| held_constant)
                        .ok_or(err);
                }
            },
            Err(err @ Error::NoData { .. }) if held_constant => {
                return Structure::prior_of(model, e).ok_or(err);
            }
            Err(err) => return Err(err),
        };
        let Held {
            t_c_secs: t_c,
            pose,
            twist,
        } = held;
        if held_constant || t <= t_c {
            return Ok((pose, twist));
        }
        // The value is that of the snapshot at t_c, however fresh the newest samples are:
        // no observation is extrapolated past its `max_age_secs` from it.
        self.check_snapshot_age(model, &e.inputs, t_c, t)?;
        // Constant velocity from t_c to t.
        let dt = t - t_c;
        let moved = Pose::from_parts(
            (pose.translation.vector + twist.linear * dt).into(),
            nalgebra::UnitQuaternion::from_scaled_axis(twist.angular * dt) * pose.rotation,
        );
        let moved = match e.project_onto.and_then(|r| model.relation(r)) {
            Some(r) => r.project(&moved),
            None => moved,
        };
        Ok((moved, twist))
    }
}
