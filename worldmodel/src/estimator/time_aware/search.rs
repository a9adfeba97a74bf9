//! The time-aware estimator's search of its sample histories: the newest time at or before
//! a query where every input of an estimate has data (a sample, or two close enough to
//! interpolate), and the age checks against `max_age_secs`.

use super::*;

impl TimeAwareEstimator {
    /// The newest time `≤ t` at which every input has data.
    pub(super) fn consistent_time(
        &self,
        model: &Model,
        inputs: &[ObservationId],
        t: f64,
    ) -> Result<f64> {
        self.try_consistent_time(inputs, t).map_err(|oid| {
            let sensor = Self::sensor_name(model, oid);
            match self.history.oldest_stamp(oid) {
                None => Error::NoData {
                    sensor,
                    system: self.system().to_string(),
                },
                Some(oldest) => Error::QueryTimeOutOfRange {
                    system: self.system().to_string(),
                    t_secs: t,
                    reason: format!("the oldest sample held of sensor `{sensor}` is at {oldest} s"),
                },
            }
        })
    }

    /// [`TimeAwareEstimator::consistent_time`], or else the first input with no data then.
    pub(super) fn try_consistent_time(
        &self,
        inputs: &[ObservationId],
        t: f64,
    ) -> std::result::Result<f64, ObservationId> {
        let mut tau = self.search_start(inputs, t)?;
        loop {
            let mut next = tau;
            for &oid in inputs {
                match self
                    .history
                    .coverage(oid, tau, self.config.consistency_secs)
                {
                    Coverage::At => {}
                    Coverage::Before(s) => next = next.min(s),
                    Coverage::Nothing => return Err(oid),
                }
            }
            if next == tau {
                return Ok(tau);
            }
            tau = next;
        }
    }

    /// Where the search for the consistent time `≤ t` of `inputs` may start: its first pass
    /// at `t` when `t` is not before any input's newest stamp (the present time) is known
    /// without a search, each input's data ending at its newest stamp: the earliest newest
    /// stamp (`t` itself when that is `t`), or else the first input without samples. For
    /// an earlier `t`, `t`.
    pub(super) fn search_start(
        &self,
        inputs: &[ObservationId],
        t: f64,
    ) -> std::result::Result<f64, ObservationId> {
        let (mut earliest, mut latest) = (t, f64::NEG_INFINITY);
        let mut empty = None;
        for &oid in inputs {
            match self.history.newest_stamp(oid) {
                Some(newest) => {
                    earliest = earliest.min(newest);
                    latest = latest.max(newest);
                }
                None => {
                    empty = empty.or(Some(oid));
                }
            }
        }
        if t >= latest {
            match empty {
                Some(oid) => Err(oid),
                None => Ok(earliest),
            }
        } else {
            Ok(t)
        }
    }

    /// [`TimeAwareEstimator::try_consistent_time`] `t_c`, and in `segments` the segment each
    /// input's twist spans at `t_c` ([`History::segment_secs`], in the inputs' order), found
    /// in the same searches: the last pass of the search is at `t_c`.
    ///
    /// With `t_c`, the input whose sample before a gap the search last stepped back to (the
    /// first one of those at the earliest such sample), if it stepped back at all.
    pub(super) fn try_consistent_time_and_segments(
        &self,
        inputs: &[ObservationId],
        t: f64,
        segments: &mut Vec<f64>,
    ) -> std::result::Result<(f64, Option<usize>), ObservationId> {
        let mut tau = self.search_start(inputs, t)?;
        let mut limit = None;
        loop {
            let mut next = tau;
            let mut next_limit = limit;
            segments.clear();
            for (k, &oid) in inputs.iter().enumerate() {
                let (coverage, segment_secs) =
                    self.history
                        .coverage_and_segment(oid, tau, self.config.consistency_secs);
                segments.push(segment_secs);
                match coverage {
                    Coverage::At => {}
                    Coverage::Before(s) => {
                        if s < next {
                            next = s;
                            next_limit = Some(k);
                        }
                    }
                    Coverage::Nothing => return Err(oid),
                }
            }
            if next == tau {
                return Ok((tau, limit));
            }
            tau = next;
            limit = next_limit;
        }
    }

    pub(super) fn check_age(&self, model: &Model, inputs: &[ObservationId], t: f64) -> Result<()> {
        for &oid in inputs {
            let Some(max_age_secs) = model.observation(oid).and_then(|o| o.max_age_secs) else {
                continue;
            };
            if let Coverage::Before(last) =
                self.history.coverage(oid, t, self.config.consistency_secs)
                && t - last > max_age_secs
            {
                return Err(Error::StaleSensor {
                    sensor: Self::sensor_name(model, oid),
                    system: self.system().to_string(),
                    last_sample_secs: last,
                    t_secs: t,
                    age_secs: t - last,
                    max_age_secs,
                });
            }
        }
        Ok(())
    }

    /// [`Error::StaleSensor`] for the first input with a `max_age_secs` shorter than the
    /// age `t - t_c` of the snapshot an estimate's value comes from (`last_sample_secs` is
    /// then the snapshot time `t_c`: the newest time at which that sensor's data were used).
    pub(super) fn check_snapshot_age(
        &self,
        model: &Model,
        inputs: &[ObservationId],
        t_c: f64,
        t: f64,
    ) -> Result<()> {
        for &oid in inputs {
            let Some(max_age_secs) = model.observation(oid).and_then(|o| o.max_age_secs) else {
                continue;
            };
            if t - t_c > max_age_secs {
                return Err(Error::StaleSensor {
                    sensor: Self::sensor_name(model, oid),
                    system: self.system().to_string(),
                    last_sample_secs: t_c,
                    t_secs: t,
                    age_secs: t - t_c,
                    max_age_secs,
                });
            }
        }
        Ok(())
    }
}
