//! Observations: the meaning of sensor data as a relation between two frames.

use nalgebra::DMatrix;

use crate::{FrameId, Measurement};

/// Index of an observation in a [`crate::Model`]; never reused after removal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ObservationId(pub u32);

/// What an observation `from → to` measures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservationKind {
    /// Full pose `from_from_to`; noise std devs `[x, y, z, roll, pitch, yaw]`.
    Pose,
    /// Origin of `to` in `from`; noise `[x, y, z]`.
    Position,
    /// Distance between the origins; noise `[d]`.
    Distance,
    /// Rotation of `to` about z of `from`; noise `[yaw]`.
    Yaw,
    /// Full rotation; noise `[roll, pitch, yaw]`.
    Orientation,
    /// z of `to` in `from`; noise `[z]`.
    Height,
    /// The position state variables of the Dynamic Connection `from → to` (encoders);
    /// noise one std dev per variable.
    State,
}

impl ObservationKind {
    /// A short name, as in model files.
    pub fn name(&self) -> &'static str {
        match self {
            ObservationKind::Pose => "pose",
            ObservationKind::Position => "position",
            ObservationKind::Distance => "distance",
            ObservationKind::Yaw => "yaw",
            ObservationKind::Orientation => "orientation",
            ObservationKind::Height => "height",
            ObservationKind::State => "state",
        }
    }

    /// The number of noise std devs the kind takes (`None`: that of the observed motion
    /// model, for [`ObservationKind::State`]).
    pub fn noise_dim(&self) -> Option<usize> {
        match self {
            ObservationKind::Pose => Some(6),
            ObservationKind::Position | ObservationKind::Orientation => Some(3),
            ObservationKind::Distance | ObservationKind::Yaw | ObservationKind::Height => Some(1),
            ObservationKind::State => None,
        }
    }

    /// Whether a measurement is of this kind.
    pub fn accepts(&self, value: &Measurement) -> bool {
        matches!(
            (self, value),
            (ObservationKind::Pose, Measurement::Pose(_))
                | (ObservationKind::Position, Measurement::Position(_))
                | (ObservationKind::Distance, Measurement::Distance(_))
                | (ObservationKind::Yaw, Measurement::Yaw(_))
                | (ObservationKind::Orientation, Measurement::Orientation(_))
                | (ObservationKind::Height, Measurement::Height(_))
                | (ObservationKind::State, Measurement::State(_))
        )
    }

    /// Whether the cycle estimator (full, precise data) can use it: a pose, a position
    /// (rotation taken as identity in `from`; a planar placement then keeps only x, y, yaw)
    /// or a Dynamic Connection's state. Distances, yaw, orientation and height alone need the
    /// UKF estimator.
    pub fn gives_full_pose(&self) -> bool {
        matches!(
            self,
            ObservationKind::Pose | ObservationKind::Position | ObservationKind::State
        )
    }
}

/// An observation: sensor `sensor` measures `kind` of `to` relative to `from`, with Gaussian
/// noise; its data reach the listed systems.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// The sensor id; one observation per sensor.
    pub sensor: String,
    /// Reference frame.
    pub from: FrameId,
    /// Observed frame.
    pub to: FrameId,
    /// What is measured.
    pub kind: ObservationKind,
    /// Noise std devs (SI units), see [`ObservationKind`].
    pub noise_std: Vec<f64>,
    /// Systems that receive the sensor's data (the owner first).
    pub systems: Vec<String>,
    /// How old (relative to the newest sample the view has of any sensor) its latest sample
    /// may be for estimates to use it; `None`: any age (the paper's cycle estimator assumes
    /// data are always present). Like tf2 refusing to extrapolate, an estimate of a Dynamic
    /// Connection whose data are older is unavailable ([`crate::Error::StaleData`],
    /// [`crate::Error::StaleSensor`]) rather than wrong; an estimate of Placements and Static
    /// Connections alone keeps its last value from fresh data (they are constant).
    pub max_age_secs: Option<f64>,
}

impl Observation {
    /// The noise covariance `diag(noise_std²)`.
    pub fn covariance(&self) -> DMatrix<f64> {
        DMatrix::from_diagonal(&nalgebra::DVector::from_iterator(
            self.noise_std.len(),
            self.noise_std.iter().map(|s| s * s),
        ))
    }
}
