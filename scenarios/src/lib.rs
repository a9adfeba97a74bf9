//! Applications on the world model (the baton handover, the multilateration, replay and
//! calibration of sensor logs), their metrics, the command line and the Rerun recording.

mod bag;
mod batch;
mod cli;
mod config_check;
mod handover;
mod kinematics;
mod lint;
mod merge;
mod metrics;
mod multilateration;
mod offline;
mod process;
mod progress;
mod recording;
mod run_options;
mod runner;
pub mod transport;
pub mod vicon_study;

pub use bag::{
    BagError, BagErrorKind, BagErrors, BagLog, BagMap, BagReadArgs, BagRecordArgs, BagWriteArgs,
    BagWriter, CHANGES_TOPIC, EXACT_TIMES_ATTACHMENT, MsgType, PoleMap, TRUTH_TOPIC, TopicMap,
    covariance_topic, parse_bag, pose_covariance_to_model, pose_covariance_to_ros, read_bag,
    read_bag_lenient, sensor_topic, write_estimates_bag, write_log_bag,
};
pub use batch::{
    Application, BatchReport, Checked, OneRun, REVISION, RunError, RunLine, fnv1a64, run_batch,
};
#[cfg(feature = "zenoh")]
pub use cli::NodeArgs;
pub use cli::{
    Cli, Command, DEFAULT_HANDOVER_SCENARIO, DistributedArgs, HandoverArgs, HandoverOptions,
    RecordingArgs, save_path_for_run, scenario_name,
};
pub use handover::distributed::{
    NodeSettings, Role as NodeRole, run_application, run_recorder, run_sim, run_system,
};
#[cfg(feature = "zenoh")]
pub use handover::launch::{DistributedRun, Kill, NodeOutcome, NodeRun, run_distributed, run_node};
pub use handover::{
    Actuation, BATON_HELD, BATON_HELD_BY_OTHER, Command as RobotCommand, Commands, Decision, Event,
    HandoverConfig, HandoverRun, Machine, ModelChange, Phase, Progress, Reality, Report, RobotSpec,
    ScanResult, Scenario as HandoverScenario, SystemNode, Task, run_handover, run_handover_logged,
    run_handover_recorded,
};
pub use handover::{HandoverApp, HandoverSummary, MultiRunMetrics};
pub use kinematics::ArmChain;
pub use lint::{
    LintArgs, ScenarioLint, Undelivered, lint_scenario, print_lint_warnings, run_lint_command,
};
pub use merge::{MergeArgs, run_merge_command};
pub use metrics::{
    CoverageByView, ErrorAccumulator, ErrorStats, ErrorsByView, RunMetrics, StatsByFrame,
    TransportFigures, Verdict, real_time_factor,
};
pub use multilateration::{
    CHECKPOINT_SECS, Checkpoint, DEFAULT_MULTILATERATION_SCENARIO, ELLIPSE_95_SIGMA, MotionSegment,
    MultiRunMultilaterationMetrics, MultilaterationApp, MultilaterationArgs, MultilaterationConfig,
    MultilaterationMetrics, MultilaterationOptions, MultilaterationRecording,
    MultilaterationSummary, NEES_CONFIDENCE, NEES_DOF, NEES_SKIP_SECS, NeesStats,
    average_nees_bounds, covariance_ellipse, median, run_multilateration,
    run_multilateration_command, run_multilateration_logged,
};
pub use offline::{
    CalibrateArgs, CalibrationReport, LOG_HEADER, LogEntry, LogError, LogErrorKind, LogErrors,
    LogRecord, LogWriter, ReplayArgs, ReplayCheckpoint, ReplayMetrics, ReplaySettings,
    ReplaySummary, SCENARIO_COMMENT, SensorLog, calibrate_log, calibration_data, replay,
    replay_recorded, run_calibrate_command, run_replay_command, write_calibrated_model,
};
pub use process::{ChildExit, Children, ParentWatch, ProcessError};
pub use recording::{APPLICATION_ID, Layout, Recorder, SIM_TIMELINE, entity_path, recording_id};
#[cfg(feature = "rerun")]
pub use recording::{Cell, RrdContents, StoreContents, read_rrd};
pub use run_options::{
    EstimatorArgs, OutputArgs, RunArgs, ScenarioArgs, Shard, SweepArgs, find_file, workspace_dir,
};
pub use runner::run_seeds;
