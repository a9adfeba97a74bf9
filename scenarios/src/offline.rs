//! Offline processing (paper §7): sensor logs written by any application (`--record-log`),
//! replayed through a view's estimator (`replay`), and the model's constant parameters
//! calibrated from them by nonlinear least squares (`calibrate`).

mod calibrate;
mod command;
mod log;
mod replay;

pub use calibrate::{
    CalibrateArgs, CalibrationReport, calibrate_log, calibration_data, run_calibrate_command,
    write_calibrated_model,
};
pub(crate) use command::read_model;
pub use command::{ReplayArgs, ReplaySummary, run_replay_command};
pub use log::{
    LOG_HEADER, LogEntry, LogError, LogErrorKind, LogErrors, LogRecord, LogWriter,
    SCENARIO_COMMENT, SensorLog,
};
pub(crate) use log::{snapshot, unit_quaternion, value_dims, write_first_errors};
pub use replay::{ReplayCheckpoint, ReplayMetrics, ReplaySettings, replay, replay_recorded};
