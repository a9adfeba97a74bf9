//! The latest samples of each observation in a view.

use crate::{Error, Measurement, Model, ObservationId, Result, Sample};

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
                sensor: sample.sensor.clone(),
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
        sensor: sample.sensor.clone(),
    })?;
    if !sample.stamp_secs.is_finite() || !sample.value.is_finite() {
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
            sensor: sample.sensor.clone(),
            expected: observation.kind.name().to_string(),
        });
    }
    if let Measurement::State(q) = &sample.value
        && q.len() != observation.noise_std.len()
    {
        return Err(Error::MeasurementMismatch {
            sensor: sample.sensor.clone(),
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
