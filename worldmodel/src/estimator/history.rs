//! Samples of each observation in a view: the latest two (cycle estimator) or a bounded,
//! time-ordered history (the time-aware estimator's inputs, the UKF's sensor-given
//! relations; calibration evaluates its series with the same interpolation).

use crate::{Error, Measurement, Model, ObservationId, Pose, Result, Sample, Twist};

/// The newest two samples per observation (two give a finite-difference velocity).
#[derive(Clone, Debug, Default)]
pub(crate) struct Latest {
    slots: Vec<(Option<Sample>, Option<Sample>)>,
    /// The newest time stamp of any sample taken: the view's clock.
    newest_secs: Option<f64>,
}

impl Latest {
    /// Stores a sample, refusing one not newer than the latest of its sensor.
    pub(crate) fn push(&mut self, id: ObservationId, sample: &Sample) -> Result<()> {
        let index = id.0 as usize;
        if self.slots.len() <= index {
            self.slots.resize(index + 1, (None, None));
        }
        let slot = &mut self.slots[index];
        if let Some(latest) = &slot.0
            && sample.stamp_secs <= latest.stamp_secs
        {
            return Err(Error::StaleSample {
                sensor: sample.sensor.to_string(),
                stamp_secs: sample.stamp_secs,
                latest_secs: latest.stamp_secs,
            });
        }
        slot.1 = slot.0.take();
        slot.0 = Some(sample.clone());
        self.newest_secs = Some(
            self.newest_secs
                .map_or(sample.stamp_secs, |n| n.max(sample.stamp_secs)),
        );
        Ok(())
    }

    /// The newest time stamp of any sample taken.
    pub(crate) fn newest_secs(&self) -> Option<f64> {
        self.newest_secs
    }

    /// The newest sample and the one before it.
    pub(crate) fn get(&self, id: ObservationId) -> (Option<&Sample>, Option<&Sample>) {
        self.slots
            .get(id.0 as usize)
            .map_or((None, None), |(a, b)| (a.as_ref(), b.as_ref()))
    }

    /// Forgets an observation's samples.
    pub(crate) fn clear(&mut self, id: ObservationId) {
        if let Some(slot) = self.slots.get_mut(id.0 as usize) {
            *slot = (None, None);
        }
    }
}

/// Checks a sample against the model before any view takes it: known sensor, finite
/// values, normalized rotations, the observation's kind.
pub(crate) fn validate(model: &Model, sample: &Sample) -> Result<ObservationId> {
    let id = model.observation_of(&sample.sensor)?;
    let observation = model.observation(id).ok_or_else(|| Error::UnknownSensor {
        sensor: sample.sensor.to_string(),
    })?;
    if !sample.stamp_secs.is_finite() {
        return Err(Error::NonFiniteStamp {
            sensor: sample.sensor.to_string(),
        });
    }
    if !sample.value.is_finite() {
        return Err(Error::NonFinite {
            what: format!("sample of sensor `{}`", sample.sensor),
        });
    }
    let rotation = match &sample.value {
        Measurement::Pose(p) => Some(p.rotation),
        Measurement::Orientation(q) => Some(*q),
        _ => None,
    };
    if let Some(q) = rotation {
        let norm = q.coords.norm();
        if (norm - 1.0).abs() > crate::QUATERNION_NORM_TOLERANCE {
            return Err(Error::RotationNotNormalized {
                what: format!("sample of sensor `{}`", sample.sensor),
                norm,
            });
        }
    }
    if !observation.kind.accepts(&sample.value) {
        return Err(Error::MeasurementMismatch {
            sensor: sample.sensor.to_string(),
            expected: observation.kind.name().to_string(),
        });
    }
    if let Measurement::State(q) = &sample.value
        && q.len() != observation.noise_std.len()
    {
        return Err(Error::MeasurementMismatch {
            sensor: sample.sensor.to_string(),
            expected: format!("state of {} variables", observation.noise_std.len()),
        });
    }
    if let Some(c) = &sample.covariance
        && (c.nrows() != c.ncols() || c.clone().cholesky().is_none())
    {
        return Err(Error::CovarianceNotPositiveDefinite {
            what: format!("sample of sensor `{}`", sample.sensor),
        });
    }
    Ok(id)
}

/// One held sample: its stamp, its value as given (for the duplicate check) and the pose it
/// gives for its observation.
#[derive(Clone, Debug)]
pub(crate) struct Stamped {
    pub stamp_secs: f64,
    pub value: Measurement,
    pub pose: Pose,
}

/// What a history says about one sensor at one time.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Coverage {
    /// No sample at or before the time.
    Nothing,
    /// The time lies on a sample or between two samples close enough to interpolate.
    At,
    /// The newest sample before the time (a gap or the end of the data follows it).
    Before(f64),
}

/// What [`History::insert`] did: enough to undo it.
#[derive(Clone, Debug)]
pub(crate) struct Inserted {
    id: ObservationId,
    /// Where the sample is after the drops.
    position: usize,
    /// How many samples were dropped from the front (kept behind the sensor's live samples
    /// until its next insertion, see [`Samples`]).
    dropped: usize,
    newest_before: Option<f64>,
}

/// Bounded, time-ordered sample histories per observation (the time-aware estimator's
/// inputs; the UKF's sensor-given relations, see `ukf/measure.rs::sensor_value_at`).
///
/// Samples older than `newest − window` are dropped when their sensor takes a new sample,
/// except the newest two of each sensor (an outage longer than the window can still be
/// extrapolated from them): a sensor holds at most `window × rate + 2` samples.
#[derive(Clone, Debug, Default)]
pub(crate) struct History {
    per: Vec<Samples>,
    newest_secs: Option<f64>,
    /// While set, an insertion keeps the samples earlier insertions dropped, so that
    /// several insertions can be undone in reverse order (a batch, all or nothing).
    batch: bool,
}

/// One sensor's samples in one contiguous buffer, oldest first: those from `head` on are
/// held; those before it left the window at an insertion and stay until the sensor's next
/// insertion (so that [`History::undo`] puts them back by moving `head`), which drops them
/// once they are as many as the held ones (each sample is moved about once, the buffer
/// is not reallocated, and every search is over one slice).
#[derive(Clone, Debug, Default)]
struct Samples {
    buf: Vec<Stamped>,
    head: usize,
}

impl Samples {
    /// The samples held, oldest first.
    fn held(&self) -> &[Stamped] {
        self.buf.get(self.head..).unwrap_or(&[])
    }
}

impl History {
    /// The newest time stamp of any sample taken: the view's present time.
    pub(crate) fn newest_secs(&self) -> Option<f64> {
        self.newest_secs
    }

    fn samples(&self, id: ObservationId) -> Option<&[Stamped]> {
        self.per
            .get(id.0 as usize)
            .map(Samples::held)
            .filter(|h| !h.is_empty())
    }

    /// The samples held for an observation, oldest first (empty when none).
    pub(crate) fn held(&self, id: ObservationId) -> &[Stamped] {
        self.per.get(id.0 as usize).map_or(&[], Samples::held)
    }

    /// The time stamps held for an observation strictly between `from_secs` and `to_secs`,
    /// oldest first.
    pub(crate) fn stamps_between(
        &self,
        id: ObservationId,
        from_secs: f64,
        to_secs: f64,
    ) -> impl Iterator<Item = f64> + '_ {
        let h = self.held(id);
        let lo = h.partition_point(|s| s.stamp_secs <= from_secs);
        let hi = h.partition_point(|s| s.stamp_secs < to_secs).max(lo);
        h[lo..hi].iter().map(|s| s.stamp_secs)
    }

    /// Number of samples held for an observation.
    pub(crate) fn len(&self, id: ObservationId) -> usize {
        self.per.get(id.0 as usize).map_or(0, |s| s.held().len())
    }

    /// Checks a sample against the window and the held ones; `Ok(true)` when it is new,
    /// `Ok(false)` for an exact duplicate (same stamp, same value).
    pub(crate) fn check(
        &self,
        id: ObservationId,
        sample: &Sample,
        window_secs: f64,
        max_future_secs: f64,
    ) -> Result<bool> {
        let stamp = sample.stamp_secs;
        if let Some(newest) = self.newest_secs {
            if stamp < newest - window_secs {
                return Err(Error::SampleTooOld {
                    sensor: sample.sensor.to_string(),
                    stamp_secs: stamp,
                    oldest_secs: newest - window_secs,
                });
            }
            if stamp > newest + max_future_secs {
                return Err(Error::SampleInFuture {
                    sensor: sample.sensor.to_string(),
                    stamp_secs: stamp,
                    newest_secs: newest,
                    max_future_secs,
                });
            }
        }
        if let Some(h) = self.samples(id) {
            let i = Self::count_where(h, |s| s < stamp);
            if let Some(same) = h.get(i).filter(|s| s.stamp_secs == stamp) {
                if same.value == sample.value {
                    return Ok(false);
                }
                return Err(Error::ConflictingSample {
                    sensor: sample.sensor.to_string(),
                    stamp_secs: stamp,
                });
            }
        }
        Ok(true)
    }

    /// Puts a checked sample where its stamp belongs and drops its sensor's samples that
    /// left the window; what it did, for [`History::undo`].
    pub(crate) fn insert(
        &mut self,
        id: ObservationId,
        stamped: Stamped,
        window_secs: f64,
    ) -> Inserted {
        let index = id.0 as usize;
        if self.per.len() <= index {
            self.per.resize_with(index + 1, Samples::default);
        }
        let newest_before = self.newest_secs;
        let stamp = stamped.stamp_secs;
        let newest = self.newest_secs.map_or(stamp, |n| n.max(stamp));
        self.newest_secs = Some(newest);
        let s = &mut self.per[index];
        // The samples an earlier insertion dropped, once they are as many as those held
        // (no insertion before this one can be undone any more, outside a batch).
        if !self.batch && s.head > 0 && 2 * s.head >= s.buf.len() {
            s.buf.drain(..s.head);
            s.head = 0;
        }
        let i = Self::count_where(s.held(), |t| t < stamp);
        // Nearly every sample is the newest of its sensor: appended, nothing shifted.
        if s.head + i >= s.buf.len() {
            s.buf.push(stamped);
        } else {
            s.buf.insert(s.head + i, stamped);
        }
        let mut dropped = 0;
        while s.buf.len() - s.head > 2
            && s.buf
                .get(s.head)
                .is_some_and(|x| x.stamp_secs < newest - window_secs)
        {
            s.head += 1;
            dropped += 1;
        }
        Inserted {
            id,
            // The sample itself is never dropped: its stamp is within the window of the
            // newest (checked), so the drops stop before it.
            position: i - dropped,
            dropped,
            newest_before,
        }
    }

    /// Starts (`true`) or ends a batch: inside one, every insertion can be undone, the
    /// latest first ([`History::undo`] each in reverse order).
    pub(crate) fn set_batch(&mut self, batch: bool) {
        self.batch = batch;
    }

    /// Reverts the insertion `inserted` (the last change made, or inside a batch the
    /// latest not yet undone): the history is as before it, and the sample is returned.
    pub(crate) fn undo(&mut self, inserted: Inserted) -> Option<Stamped> {
        let s = self.per.get_mut(inserted.id.0 as usize)?;
        let at = s.head + inserted.position;
        if at >= s.buf.len() || inserted.dropped > s.head {
            return None;
        }
        let stamped = s.buf.remove(at);
        s.head -= inserted.dropped;
        self.newest_secs = inserted.newest_before;
        Some(stamped)
    }

    /// Forgets an observation's samples.
    pub(crate) fn clear(&mut self, id: ObservationId) {
        if let Some(s) = self.per.get_mut(id.0 as usize) {
            s.buf.clear();
            s.head = 0;
        }
    }

    #[inline]
    fn last_at_or_before(h: &[Stamped], t: f64) -> Option<usize> {
        Self::count_where(h, |s| s <= t).checked_sub(1)
    }

    /// The number of leading samples whose stamp satisfies `before` (a predicate true up
    /// to some stamp and false after it, as `partition_point` takes): the stamps are
    /// strictly increasing, so it is the same index `partition_point` finds. Almost every
    /// search is for a time at or near the newest sample (a new sample, the present time,
    /// the snapshot before it), so the last few samples are looked at first and the binary
    /// search is left for older times.
    #[inline]
    fn count_where(h: &[Stamped], before: impl Fn(f64) -> bool) -> usize {
        const FROM_THE_BACK: usize = 4;
        let n = h.len();
        let looked = FROM_THE_BACK.min(n);
        for (k, s) in h.iter().rev().take(looked).enumerate() {
            if before(s.stamp_secs) {
                return n - k;
            }
        }
        // The last `looked` samples are not before: the point is among the others.
        h[..n - looked].partition_point(|s| before(s.stamp_secs))
    }

    /// The oldest stamp held.
    pub(crate) fn oldest_stamp(&self, id: ObservationId) -> Option<f64> {
        self.samples(id)?.first().map(|s| s.stamp_secs)
    }

    /// The newest stamp held.
    pub(crate) fn newest_stamp(&self, id: ObservationId) -> Option<f64> {
        self.samples(id)?.last().map(|s| s.stamp_secs)
    }

    /// The newest stamp held and the one before it (if any).
    pub(crate) fn newest_two_stamps(&self, id: ObservationId) -> Option<(f64, Option<f64>)> {
        let h = self.samples(id)?;
        let n = h.len();
        let newest = h.get(n.checked_sub(1)?)?.stamp_secs;
        let before = n
            .checked_sub(2)
            .and_then(|i| h.get(i))
            .map(|s| s.stamp_secs);
        Some((newest, before))
    }

    /// Whether the sensor's data cover `t` (two samples at most `consistency_secs` apart
    /// bracket it, or one lies on it), or else the newest stamp before it.
    pub(crate) fn coverage(&self, id: ObservationId, t: f64, consistency_secs: f64) -> Coverage {
        let Some(h) = self.samples(id) else {
            return Coverage::Nothing;
        };
        let Some(j) = Self::last_at_or_before(h, t) else {
            return Coverage::Nothing;
        };
        let s = h[j].stamp_secs;
        if s == t {
            return Coverage::At;
        }
        match h.get(j + 1) {
            Some(next) if next.stamp_secs - s <= consistency_secs => Coverage::At,
            _ => Coverage::Before(s),
        }
    }

    /// The stamp of the sample after the one at `t`, when a sample lies on `t` and the next
    /// one is more than `consistency_secs` later (the sensor has no data between them).
    pub(crate) fn gap_after(
        &self,
        id: ObservationId,
        t: f64,
        consistency_secs: f64,
    ) -> Option<f64> {
        let h = self.samples(id)?;
        let j = Self::last_at_or_before(h, t)?;
        if h[j].stamp_secs != t {
            return None;
        }
        h.get(j + 1)
            .map(|next| next.stamp_secs)
            .filter(|next| next - t > consistency_secs)
    }

    /// [`History::coverage`] and [`History::segment_secs`] at the same time, with one
    /// search.
    pub(crate) fn coverage_and_segment(
        &self,
        id: ObservationId,
        t: f64,
        consistency_secs: f64,
    ) -> (Coverage, f64) {
        let Some(h) = self.samples(id) else {
            return (Coverage::Nothing, 0.0);
        };
        let Some(j) = Self::last_at_or_before(h, t) else {
            return (Coverage::Nothing, 0.0);
        };
        let a = h[j].stamp_secs;
        let before = j.checked_sub(1).and_then(|i| h.get(i));
        let next = h.get(j + 1);
        let segment = match (a == t, before, next) {
            (true, Some(prev), _) => a - prev.stamp_secs,
            (_, _, Some(next)) => next.stamp_secs - a,
            _ => 0.0,
        };
        let coverage = if a == t {
            Coverage::At
        } else {
            match next {
                Some(next) if next.stamp_secs - a <= consistency_secs => Coverage::At,
                _ => Coverage::Before(a),
            }
        };
        (coverage, segment)
    }

    /// The time span of the segment whose finite difference gives the sensor's twist at
    /// `t` (see [`History::value_at`]); zero when there is none.
    pub(crate) fn segment_secs(&self, id: ObservationId, t: f64) -> f64 {
        let Some(h) = self.samples(id) else {
            return 0.0;
        };
        let Some(j) = Self::last_at_or_before(h, t) else {
            return 0.0;
        };
        let a = h[j].stamp_secs;
        let before = j.checked_sub(1).and_then(|i| h.get(i));
        match (a == t, before, h.get(j + 1)) {
            (true, Some(prev), _) => a - prev.stamp_secs,
            (_, _, Some(next)) => next.stamp_secs - a,
            _ => 0.0,
        }
    }

    /// The pose and twist of the sensor at a covered time `t`: interpolated between the
    /// bracketing samples (linear for the position, slerp for the rotation); the twist is the
    /// finite difference of the segment `t` lies on (at a sample: the segment ending there,
    /// else the one starting there; zero for a single sample).
    /// Without `with_twist` the twist is left zero (a pose query).
    pub(crate) fn value_at(
        &self,
        id: ObservationId,
        t: f64,
        with_twist: bool,
    ) -> Option<(Pose, Twist)> {
        let h = self.samples(id)?;
        let j = Self::last_at_or_before(h, t)?;
        Self::value_of(h, j, t, with_twist)
    }

    /// [`History::coverage`] and, when the data cover `t`, [`History::value_at`], with one
    /// search of the history (an estimate read from one sensor, on every query at a time).
    pub(crate) fn covered_value_at(
        &self,
        id: ObservationId,
        t: f64,
        consistency_secs: f64,
        with_twist: bool,
    ) -> Option<(Pose, Twist)> {
        let h = self.samples(id)?;
        let j = Self::last_at_or_before(h, t)?;
        let s = h[j].stamp_secs;
        if s != t
            && h.get(j + 1)
                .is_none_or(|next| next.stamp_secs - s > consistency_secs)
        {
            return None;
        }
        Self::value_of(h, j, t, with_twist)
    }

    /// The value at `t` of history `h`, `j` being its last sample at or before `t`.
    fn value_of(h: &[Stamped], j: usize, t: f64, with_twist: bool) -> Option<(Pose, Twist)> {
        let a = h.get(j)?;
        let segment = |x: &Stamped, y: &Stamped| {
            if with_twist {
                super::cycle::finite_difference(&x.pose, &y.pose, y.stamp_secs - x.stamp_secs)
            } else {
                Twist::zero()
            }
        };
        if a.stamp_secs == t {
            let twist = match (j.checked_sub(1).and_then(|i| h.get(i)), h.get(j + 1)) {
                (Some(prev), _) => segment(prev, a),
                (None, Some(next)) => segment(a, next),
                (None, None) => Twist::zero(),
            };
            return Some((a.pose, twist));
        }
        let b = h.get(j + 1)?;
        let alpha = (t - a.stamp_secs) / (b.stamp_secs - a.stamp_secs);
        let translation = a
            .pose
            .translation
            .vector
            .lerp(&b.pose.translation.vector, alpha);
        let rotation = slerp(&a.pose.rotation, &b.pose.rotation, alpha);
        Some((
            Pose::from_parts(translation.into(), rotation),
            segment(a, b),
        ))
    }
}

/// Spherical linear interpolation from `a` (`alpha = 0`) to `b` (`alpha = 1`) along the
/// shorter arc, with one `acos` and one `sin_cos` (nalgebra's `try_slerp` takes an `acos`
/// and three `sin`s; this is on the path of every query at a time); normalized linear
/// interpolation where the two are too close for the angle to be resolved.
pub(crate) fn slerp(
    a: &nalgebra::UnitQuaternion<f64>,
    b: &nalgebra::UnitQuaternion<f64>,
    alpha: f64,
) -> nalgebra::UnitQuaternion<f64> {
    let (qa, mut qb) = (a.coords, b.coords);
    let mut cos_half = qa.dot(&qb);
    if cos_half < 0.0 {
        qb = -qb;
        cos_half = -cos_half;
    }
    if cos_half > 1.0 - 1e-12 {
        return nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::from(
            qa.lerp(&qb, alpha),
        ));
    }
    let half = cos_half.acos();
    let sin_half = (1.0 - cos_half * cos_half).sqrt();
    let (sin_t, cos_t) = (alpha * half).sin_cos();
    // sin((1 - α)θ) = sin θ cos αθ − cos θ sin αθ.
    let wa = (sin_half * cos_t - cos_half * sin_t) / sin_half;
    let wb = sin_t / sin_half;
    nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::from(qa * wa + qb * wb))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn slerp_matches_nalgebra_and_takes_the_shorter_arc() {
        let a = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
        let b = UnitQuaternion::from_euler_angles(-0.1, 0.4, 2.5);
        for alpha in [0.0, 0.1, 0.5, 0.77, 1.0] {
            let ours = slerp(&a, &b, alpha);
            let theirs = a.try_slerp(&b, alpha, 1e-12).unwrap_or(a);
            assert!(ours.angle_to(&theirs) < 1e-12, "alpha {alpha}");
        }
        // Hand computation: halfway from 0 to 90° about z is 45° about z, and the same
        // with b given as its negative quaternion (the same rotation).
        let z = |angle: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle);
        let half = slerp(&z(0.0), &z(std::f64::consts::FRAC_PI_2), 0.5);
        assert!(half.angle_to(&z(std::f64::consts::FRAC_PI_4)) < 1e-12);
        let negated = UnitQuaternion::new_unchecked(-z(std::f64::consts::FRAC_PI_2).into_inner());
        let half = slerp(&z(0.0), &negated, 0.5);
        assert!(half.angle_to(&z(std::f64::consts::FRAC_PI_4)) < 1e-12);
        // Nearly equal rotations: no division by a vanishing sine.
        let tiny = slerp(&z(0.0), &z(1e-13), 0.5);
        assert!(tiny.angle_to(&z(5e-14)) < 1e-12);
    }

    #[test]
    fn search_from_the_back_finds_what_partition_point_finds() {
        // Histories of every length up to 12, searched for every stamp, between stamps and
        // outside them.
        for n in 0..=12usize {
            let h: Vec<Stamped> = (0..n).map(|i| stamped(0.1 * i as f64)).collect();
            for k in -2..=(2 * n as i32 + 2) {
                let t = 0.05 * f64::from(k);
                for strict in [false, true] {
                    let ours = if strict {
                        History::count_where(&h, |s| s < t)
                    } else {
                        History::count_where(&h, |s| s <= t)
                    };
                    let theirs = if strict {
                        h.partition_point(|s| s.stamp_secs < t)
                    } else {
                        h.partition_point(|s| s.stamp_secs <= t)
                    };
                    assert_eq!(ours, theirs, "n {n}, t {t}, strict {strict}");
                }
            }
        }
    }

    #[test]
    fn undo_puts_back_what_an_insertion_changed() {
        // A 0.1 s window over 100 Hz samples (every insertion drops one, the dropped ones
        // are compacted away now and then), with late samples put between held ones; every
        // insertion is undone and made again, the history compared with the one before.
        let mut h = History::default();
        let id = ObservationId(2);
        let stamps = |h: &History| -> Vec<u64> {
            h.samples(id).map_or(Vec::new(), |s| {
                s.iter().map(|x| x.stamp_secs.to_bits()).collect()
            })
        };
        let mut late = Vec::new();
        for i in 0..60 {
            let t = 0.01 * f64::from(i);
            if i % 7 == 3 {
                late.push(t);
                continue;
            }
            let mut batch = vec![t];
            if i % 7 == 5 {
                batch.append(&mut late);
            }
            for t in batch {
                let before = (stamps(&h), h.newest_secs().map(f64::to_bits));
                let inserted = h.insert(id, stamped(t), 0.1);
                let after = stamps(&h);
                let back = h.undo(inserted).map(|s| s.stamp_secs.to_bits());
                assert_eq!(back, Some(t.to_bits()), "t {t}");
                assert_eq!(
                    (stamps(&h), h.newest_secs().map(f64::to_bits)),
                    before,
                    "t {t}"
                );
                let _ = h.insert(id, stamped(t), 0.1);
                assert_eq!(stamps(&h), after, "t {t}");
            }
        }
        // Hand check: the newest stamp is 0.58 s (0.59 s is late and never given), the
        // window reaches back 0.1 s: 0.49 s to 0.58 s are held (0.52 s came late), and
        // nothing before 0.48 s.
        let held: Vec<f64> = h
            .samples(id)
            .map_or(Vec::new(), |s| s.iter().map(|x| x.stamp_secs).collect());
        assert_eq!(
            held.last().map(|t| t.to_bits()),
            Some((0.01_f64 * 58.0).to_bits())
        );
        assert!(held.len() >= 10 && held[0] > 0.475, "{held:?}");
        assert!(held.windows(2).all(|w| w[0] < w[1]), "{held:?}");
    }

    #[test]
    fn a_batch_of_insertions_is_undone_in_reverse_order() {
        // 100 Hz samples of two sensors in a 0.05 s window (each insertion drops one once
        // the window is full); batches of six insertions, three per sensor, are undone in
        // reverse order: the history is as before the batch. Outside a batch the same
        // sequence compacts the dropped samples away, so the first of the six could not be
        // undone after the sixth.
        let mut h = History::default();
        let (a, b) = (ObservationId(0), ObservationId(3));
        let state = |h: &History| -> (Vec<u64>, Vec<u64>, Option<u64>) {
            let bits = |id| h.held(id).iter().map(|x| x.stamp_secs.to_bits()).collect();
            (bits(a), bits(b), h.newest_secs().map(f64::to_bits))
        };
        for i in 0..20 {
            let t = 0.01 * f64::from(i);
            let _ = h.insert(a, stamped(t), 0.05);
            let _ = h.insert(b, stamped(t), 0.05);
        }
        let before = state(&h);
        assert_eq!(before.0.len(), 6, "0.14 .. 0.19 s held");
        h.set_batch(true);
        let mut undo = Vec::new();
        for k in 1..=3 {
            let t = 0.19 + 0.01 * f64::from(k);
            undo.push(h.insert(a, stamped(t), 0.05));
            undo.push(h.insert(b, stamped(t), 0.05));
        }
        assert_eq!(h.held(a).len(), 6, "0.17 .. 0.22 s held");
        for inserted in undo.into_iter().rev() {
            assert!(h.undo(inserted).is_some());
        }
        h.set_batch(false);
        assert_eq!(state(&h), before);
        assert_eq!(
            h.stamps_between(a, 0.15, 0.18)
                .map(f64::to_bits)
                .collect::<Vec<_>>(),
            [0.16_f64, 0.17].map(f64::to_bits)
        );
    }

    #[test]
    fn coverage_and_segment_are_coverage_and_segment_secs() {
        // 20 Hz samples with a 0.2 s dropout between 0.3 and 0.5 s; consistency 0.06 s.
        let mut h = History::default();
        let id = ObservationId(0);
        for t in [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.5, 0.55, 0.6] {
            let _ = h.insert(id, stamped(t), 10.0);
        }
        let mut kinds = [0usize; 3];
        for k in -4..=70 {
            let t = 0.01 * f64::from(k);
            let (coverage, segment) = h.coverage_and_segment(id, t, 0.06);
            assert_eq!(segment.to_bits(), h.segment_secs(id, t).to_bits(), "t {t}");
            let (expected, k) = match h.coverage(id, t, 0.06) {
                Coverage::Nothing => (None, 0),
                Coverage::At => (Some(f64::NAN), 1),
                Coverage::Before(s) => (Some(s), 2),
            };
            kinds[k] += 1;
            let ours = match coverage {
                Coverage::Nothing => None,
                Coverage::At => Some(f64::NAN),
                Coverage::Before(s) => Some(s),
            };
            assert_eq!(ours.map(f64::to_bits), expected.map(f64::to_bits), "t {t}");
        }
        // Every kind of answer was compared (before the data, inside, in the dropout).
        assert!(kinds.iter().all(|n| *n > 0), "{kinds:?}");
        // Hand check: at 0.4 s (the dropout) the newest sample before is at 0.3 s, and the
        // segment there is the dropout itself, 0.2 s.
        assert!(matches!(h.coverage_and_segment(id, 0.4, 0.06).0, Coverage::Before(s) if s == 0.3));
        assert!((h.coverage_and_segment(id, 0.4, 0.06).1 - 0.2).abs() < 1e-12);
    }

    fn stamped(stamp_secs: f64) -> Stamped {
        Stamped {
            stamp_secs,
            value: Measurement::Position([0.0; 3].into()),
            pose: Pose::identity(),
        }
    }
}
