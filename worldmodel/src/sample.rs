//! Sensor data: timestamped measurements as a sensor delivers them.

use std::sync::Arc;

use nalgebra::{DMatrix, UnitQuaternion, Vector3};

use crate::Pose;

/// What one sensor reading says, in the frames of the observation that gives it meaning.
///
/// The observation `from → to` says how to read it: a pose is `from_from_to`, a position is
/// the origin of `to` in `from`, and so on (see [`crate::ObservationKind`]). Serde gives it
/// a wire form (a distributed run's samples).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Measurement {
    /// Full pose `from_from_to`.
    Pose(Pose),
    /// Origin of `to` in `from`, metres.
    Position(Vector3<f64>),
    /// Distance between the origins of `from` and `to`, metres.
    Distance(f64),
    /// Rotation of `to` about the z axis of `from`, radians.
    Yaw(f64),
    /// Full rotation `from_from_to`.
    Orientation(UnitQuaternion<f64>),
    /// z of the origin of `to` in `from`, metres.
    Height(f64),
    /// Position state variables of a Dynamic Connection (e.g. a joint angle, or base x, y, yaw).
    State(Vec<f64>),
}

impl Measurement {
    /// Whether every number in it is finite (a non-finite reading is refused).
    pub fn is_finite(&self) -> bool {
        match self {
            Measurement::Pose(p) => crate::math::pose_is_finite(p),
            Measurement::Position(v) => v.iter().all(|x| x.is_finite()),
            Measurement::Distance(d) | Measurement::Yaw(d) | Measurement::Height(d) => {
                d.is_finite()
            }
            Measurement::Orientation(q) => q.coords.iter().all(|x| x.is_finite()),
            Measurement::State(s) => s.iter().all(|x| x.is_finite()),
        }
    }
}

/// One reading of one sensor, stamped with the time it was measured (not received).
///
/// # Example
/// ```
/// use worldmodel::{Measurement, Sample};
/// let s = Sample::new(0.25, "compass", Measurement::Yaw(0.1));
/// assert_eq!(&*s.sensor, "compass");
/// ```
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sample {
    /// Measurement time, seconds of simulation (or robot) time.
    pub stamp_secs: f64,
    /// Id of the sensor that measured it (shared: a sensor hands the same id to each of its
    /// samples without allocating).
    pub sensor: Arc<str>,
    /// The reading.
    pub value: Measurement,
    /// Covariance of this reading if the sensor gives one; otherwise the observation's noise
    /// model applies.
    pub covariance: Option<DMatrix<f64>>,
}

impl Sample {
    /// A sample without its own covariance.
    pub fn new(stamp_secs: f64, sensor: impl Into<Arc<str>>, value: Measurement) -> Self {
        Self {
            stamp_secs,
            sensor: sensor.into(),
            value,
            covariance: None,
        }
    }

    /// Sets a per-sample covariance.
    pub fn with_covariance(mut self, covariance: DMatrix<f64>) -> Self {
        self.covariance = Some(covariance);
        self
    }
}
