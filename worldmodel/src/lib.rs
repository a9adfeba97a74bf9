//! # worldmodel
//!
//! The paper's contribution ("Consistent World Models for Cooperating Robots"): an
//! application states *logical* relations between coordinate frames (Static Connections,
//! Dynamic Connections with motion models, Placements) and the *meaning* of sensor data
//! (Observations); each system's estimator derives the geometry by itself and follows
//! topology changes. No simulator, no viewer: usable on a real robot.
//!
//! Estimators (one per view, chosen per system: [`EstimatorKind`]): all share the cycles of
//! the paper's Algorithm 1 and differ in how they evaluate them. [`CycleEstimator`] composes
//! the latest sample of each sensor (§4.1); [`TimeAwareEstimator`] keeps bounded sample
//! histories, evaluates each estimate at one consistent time, extrapolates Dynamic
//! Connections with constant velocity, holds Placements, and answers queries at a time
//! ([`World::pose_at`]) with the topology valid then (§4.2).
//!
//! Conventions: a pose `a_from_b` maps coordinates in `b` to coordinates in `a`; SI units,
//! radians, right-handed, z up (REP 103). The paper's Origin / Start Position / youBot play
//! the REP 105 roles map / odom / base_link.
#![deny(missing_docs)]

mod calibrate;
mod error;
mod estimator;
mod file;
mod lint;
mod math;
mod model;
mod motion;
mod observation;
mod perception;
mod relation;
mod sample;
mod view;

pub use calibrate::{
    Calibration, CalibrationError, CalibrationOptions, Dof, ParameterEstimate, ParameterSpec,
    SensorResiduals, TruthPose, UNOBSERVABLE_EIGENVALUE, calibrate, lm,
};
pub use error::{Error, Result};
pub use estimator::{
    CycleEstimator, EstimateId, EstimateInfo, Estimator, EstimatorKind, Explanation, FilterBlock,
    Step, TimeAwareConfig, TimeAwareEstimator, UkfEstimator, UkfParameters, Unresolved,
};
pub use file::{key_line_column, line_column, load_model_file, parse_model};
pub use lint::{
    Ambiguity, IdleObservation, Lint, Query, QueryLint, QueryNeed, QueryStatus, RelationDofs,
    ViewLint,
};
pub use math::{
    Pose, QUATERNION_NORM_TOLERANCE, Twist, planar_pose, pose_is_finite, try_rotation_from_xyzw,
    yaw_of,
};
pub use model::{Change, Model};
pub use motion::MotionModel;
pub use observation::{Observation, ObservationId, ObservationKind};
pub use perception::{LaserScan, PoleDetectionConfig, detect_pole, pole_sample};
pub use relation::{
    FrameId, LogicalRelation, PlacementDof, RelationId, RelationKind, RelationNoise,
};
pub use sample::{Measurement, Sample};
pub use view::{World, WorldView};
