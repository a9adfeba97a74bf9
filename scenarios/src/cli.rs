//! The command line: `scenarios <COMMAND> [OPTIONS]`, one subcommand per application.
//!
//! Later applications (multilateration, replay) add a variant to [`Command`] and reuse
//! [`RecordingArgs`] for `--save` / `--spawn`.

use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand};

use crate::{Recorder, recording_id};
use worldmodel::EstimatorKind;

/// The scenario file shipped with the workspace, used when `--scenario` is not given.
pub const DEFAULT_HANDOVER_SCENARIO: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/handover.toml");

/// The workspace root, against which a relative `--scenario` path is tried when it does not
/// exist relative to the current directory.
const WORKSPACE_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The largest `--runs`.
const MAX_RUNS: u64 = 1_000_000;

/// Applications on the world model, headless by default, with optional Rerun recording.
#[derive(Debug, Parser)]
#[command(name = "scenarios", version, about)]
pub struct Cli {
    /// The application to run.
    #[command(subcommand)]
    pub command: Command,
}

/// One subcommand per application.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// The baton handover between two youBots (paper §6.1).
    Handover(HandoverArgs),
    /// A youBot's start position found from distances to radio senders (paper §6.2).
    Multilateration(crate::MultilaterationArgs),
    /// Runs one view's estimator over a recorded sensor log (paper §7, offline processing).
    Replay(crate::ReplayArgs),
    /// Estimates constant model parameters from a sensor log by nonlinear least squares.
    Calibrate(crate::CalibrateArgs),
    /// Says what each view of a scenario file can and cannot derive, before a run.
    Lint(crate::LintArgs),
    /// Runs one role of a distributed handover (sim, application, system:NAME) over Zenoh.
    #[cfg(feature = "zenoh")]
    Node(NodeArgs),
}

/// How the roles of a distributed run go (`handover --distributed`, `node`).
#[derive(Debug, Clone, Args)]
pub struct DistributedArgs {
    /// Lock-step: the sim advances a control period only after every role answered the last
    /// (deterministic: the metrics equal the single-process run's). Default: free-running,
    /// simulated time paced to the wall clock.
    #[arg(long)]
    pub lockstep: bool,

    /// Free-running: simulated seconds per wall-clock second.
    #[arg(long, value_name = "K", default_value_t = 1.0, value_parser = parse_positive)]
    pub speed: f64,

    /// A role whose peers are silent this long ends with an error, s.
    #[arg(long, value_name = "SECS", default_value_t = 10.0, value_parser = parse_positive)]
    pub peer_timeout: f64,

    /// Probability that a sample on a system's sample topic is lost (seeded).
    #[arg(long, value_name = "P", default_value_t = 0.0, value_parser = parse_probability)]
    pub loss: f64,
}

impl DistributedArgs {
    /// The settings of a node of this run.
    pub fn settings(&self, parent_pid: Option<u32>) -> crate::handover::distributed::NodeSettings {
        crate::handover::distributed::NodeSettings {
            lockstep: self.lockstep,
            speed: self.speed,
            peer_timeout_secs: self.peer_timeout,
            parent_pid,
            loss: self.loss,
        }
    }
}

/// Options of `scenarios node`: one role of a distributed handover.
#[cfg(feature = "zenoh")]
#[derive(Debug, Args)]
pub struct NodeArgs {
    /// Scenario file (TOML), as for `handover`.
    #[arg(long, value_name = "PATH.toml")]
    pub scenario: Option<PathBuf>,

    /// The role: sim, application or system:NAME (a system of the model).
    #[arg(long, value_name = "ROLE", value_parser = parse_role)]
    pub role: crate::handover::distributed::Role,

    /// A Zenoh endpoint to listen on (`tcp/0.0.0.0:7447`, `unixsock-stream//tmp/a.sock`);
    /// repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,

    /// A Zenoh endpoint of a peer to connect to (retried until it listens); repeatable.
    #[arg(long, alias = "endpoint", value_name = "ENDPOINT")]
    pub connect: Vec<String>,

    /// The run's id: every key is under `wm/<run id>/`, so parallel runs never cross.
    #[arg(long, value_name = "ID", default_value = "run")]
    pub run_id: String,

    /// Find peers by UDP multicast scouting (off: only the endpoints given).
    #[arg(long)]
    pub multicast: bool,

    /// Random seed; default: the scenario file's seed.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,

    /// Simulated duration in seconds; default: the scenario file's duration.
    #[arg(long, value_name = "SECS", value_parser = parse_duration_secs)]
    pub duration: Option<f64>,

    /// Run every view on this estimator instead of the scenario file's choice.
    #[arg(long, value_name = "cycle|time-aware|ukf", value_parser = parse_estimator)]
    pub estimator: Option<EstimatorKind>,

    /// The parent process id: the role ends when that process is gone.
    #[arg(long, value_name = "PID")]
    pub parent_pid: Option<u32>,

    /// Write the role's outcome (the sim: the metrics; every role: its transport figures).
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,

    /// Lock-step, speed, timeouts, faults.
    #[command(flatten)]
    pub distributed: DistributedArgs,
}

#[cfg(feature = "zenoh")]
fn parse_role(text: &str) -> Result<crate::handover::distributed::Role, String> {
    text.parse()
}

/// A number > 0 and finite.
fn parse_positive(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        _ => Err(format!("`{text}` is not a positive number")),
    }
}

/// A probability in [0, 1].
fn parse_probability(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(format!("`{text}` is not a probability in [0, 1]")),
    }
}

/// Options of `scenarios handover`.
#[derive(Debug, Args)]
pub struct HandoverArgs {
    /// Scenario file (TOML); relative paths are taken from the current directory, else from
    /// the workspace root. Default: the shipped assets/handover.toml.
    #[arg(long, value_name = "PATH.toml")]
    pub scenario: Option<PathBuf>,

    /// Random seed; default: the scenario file's seed.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,

    /// Run this many times with seeds seed, seed+1, ..., seed+N-1.
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u64).range(1..=MAX_RUNS))]
    pub runs: u64,

    /// Simulated duration in seconds; default: the scenario file's duration.
    #[arg(long, value_name = "SECS", value_parser = parse_duration_secs)]
    pub duration: Option<f64>,

    /// Write the metrics as JSON to this file.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,

    /// Write a sensor log (CSV, see the README) of the run to this file (with --runs N > 1:
    /// one file per run, PATH with `-run<i>` before the extension).
    #[arg(long, value_name = "PATH.csv")]
    pub record_log: Option<PathBuf>,

    /// `--record-bag` / `--out-mcap`: the run as a ROS 2 bag, the estimates as TF.
    #[command(flatten)]
    pub bag: crate::BagRecordArgs,

    /// Run every view on this estimator instead of the scenario file's choice.
    #[arg(long, value_name = "cycle|time-aware|ukf", value_parser = parse_estimator)]
    pub estimator: Option<EstimatorKind>,

    /// Where the recording goes.
    #[command(flatten)]
    pub recording: RecordingArgs,

    /// Run every role (sim, application, each system) as its own process over Zenoh on
    /// unix sockets of a fresh directory (needs the `zenoh` feature).
    #[arg(long, conflicts_with_all = ["save", "spawn", "record_log", "record_bag", "out_mcap"])]
    pub distributed: bool,

    /// How a distributed run goes.
    #[command(flatten)]
    pub distributed_args: DistributedArgs,
}

/// An estimator's name as the model file and `--estimator` spell it.
pub(crate) fn parse_estimator(text: &str) -> Result<EstimatorKind, String> {
    text.parse().map_err(|e: worldmodel::Error| e.to_string())
}

/// `--save` / `--spawn`, shared by every application.
#[derive(Debug, Clone, Default, Args)]
pub struct RecordingArgs {
    /// Write a Rerun recording to this .rrd file (with --runs N > 1: one file per run,
    /// PATH with `-run<i>` before the extension).
    #[arg(long, value_name = "PATH.rrd")]
    pub save: Option<PathBuf>,

    /// Stream the recording to a Rerun viewer, spawning one if none is running.
    #[arg(long, conflicts_with = "save")]
    pub spawn: bool,
}

/// What one handover run needs: the scenario file, and overrides of its seed and duration.
#[derive(Debug, Clone, PartialEq)]
pub struct HandoverOptions {
    /// The scenario file (TOML).
    pub scenario: PathBuf,
    /// The seed, or `None` for the scenario file's.
    pub seed: Option<u64>,
    /// The simulated duration in seconds, or `None` for the scenario file's.
    pub duration_secs: Option<f64>,
    /// Every view on this estimator, or `None` for the scenario file's choice.
    pub estimator: Option<EstimatorKind>,
}

impl HandoverArgs {
    /// The scenario file to run: `--scenario` resolved as documented, or the shipped default.
    pub fn scenario_path(&self) -> PathBuf {
        match &self.scenario {
            Some(path) => resolve_scenario_path(path, Path::new(WORKSPACE_DIR)),
            None => PathBuf::from(DEFAULT_HANDOVER_SCENARIO),
        }
    }

    /// The options of one run with `seed` (`None`: the scenario's own).
    pub fn options(&self, seed: Option<u64>) -> HandoverOptions {
        HandoverOptions {
            scenario: self.scenario_path(),
            seed,
            duration_secs: self.duration,
            estimator: self.estimator,
        }
    }
}

impl RecordingArgs {
    /// The recorder of run `run_index` out of `runs` of `scenario` with `seed`: disabled,
    /// an `.rrd` file, or a spawned viewer.
    pub fn recorder(
        &self,
        scenario: &str,
        seed: Option<u64>,
        run_index: u64,
        runs: u64,
    ) -> anyhow::Result<Recorder> {
        let id = recording_id(scenario, seed);
        if let Some(path) = &self.save {
            Recorder::to_file(save_path_for_run(path, run_index, runs), &id)
        } else if self.spawn {
            Recorder::spawn(&id)
        } else {
            Ok(Recorder::disabled())
        }
    }
}

/// The `.rrd` path of run `run_index` of `runs`: `path` itself for a single run, else
/// `path` with `-run<i>` inserted before the extension.
///
/// ```
/// use std::path::Path;
/// use scenarios::save_path_for_run;
///
/// assert_eq!(save_path_for_run(Path::new("out/h.rrd"), 0, 1), Path::new("out/h.rrd"));
/// assert_eq!(save_path_for_run(Path::new("out/h.rrd"), 2, 5), Path::new("out/h-run2.rrd"));
/// ```
pub fn save_path_for_run(path: &Path, run_index: u64, runs: u64) -> PathBuf {
    if runs <= 1 {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map(|stem| stem.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match path.extension() {
        Some(ext) => format!("{stem}-run{run_index}.{}", ext.to_string_lossy()),
        None => format!("{stem}-run{run_index}"),
    };
    path.with_file_name(name)
}

/// A short name for the scenario at `path` (its file stem), for recording ids.
pub fn scenario_name(path: &Path) -> String {
    path.file_stem()
        .map(|stem| stem.to_string_lossy().into_owned())
        .unwrap_or_else(|| "scenario".to_owned())
}

/// `path` if absolute or existing relative to the current directory, else `path` under
/// `workspace` if that exists, else `path` unchanged (so the error names what was typed).
pub(crate) fn resolve_scenario_path(path: &Path, workspace: &Path) -> PathBuf {
    if path.is_absolute() || path.exists() {
        return path.to_path_buf();
    }
    let in_workspace = workspace.join(path);
    if in_workspace.exists() {
        in_workspace
    } else {
        path.to_path_buf()
    }
}

/// Parses a positive, finite number of seconds.
fn parse_duration_secs(text: &str) -> Result<f64, String> {
    let secs: f64 = text
        .parse()
        .map_err(|err| format!("`{text}` is not a number of seconds: {err}"))?;
    if secs.is_finite() && secs > 0.0 {
        Ok(secs)
    } else {
        Err(format!(
            "the duration must be positive and finite, not {text}"
        ))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("scenarios").chain(args.iter().copied()))
    }

    #[test]
    fn handover_defaults() {
        let Command::Handover(args) = parse(&["handover"]).unwrap().command else {
            panic!("not handover")
        };
        assert_eq!(args.seed, None);
        assert_eq!(args.runs, 1);
        assert_eq!(args.duration, None);
        assert!(args.json.is_none());
        assert!(args.recording.save.is_none());
        assert!(!args.recording.spawn);
        assert!(args.scenario_path().ends_with("assets/handover.toml"));
        assert_eq!(
            args.options(None),
            HandoverOptions {
                scenario: PathBuf::from(DEFAULT_HANDOVER_SCENARIO),
                seed: None,
                duration_secs: None,
                estimator: None,
            }
        );
    }

    #[test]
    fn handover_all_options() {
        let Command::Handover(args) = parse(&[
            "handover",
            "--scenario",
            "my.toml",
            "--seed",
            "7",
            "--runs",
            "3",
            "--duration",
            "12.5",
            "--json",
            "m.json",
            "--save",
            "r.rrd",
            "--estimator",
            "ukf",
        ])
        .unwrap()
        .command
        else {
            panic!("not handover")
        };
        assert_eq!(args.options(None).estimator, Some(EstimatorKind::Ukf));
        assert_eq!(args.scenario.as_deref(), Some(Path::new("my.toml")));
        assert_eq!(args.seed, Some(7));
        assert_eq!(args.runs, 3);
        assert_eq!(args.duration, Some(12.5));
        assert_eq!(args.json.as_deref(), Some(Path::new("m.json")));
        assert_eq!(args.recording.save.as_deref(), Some(Path::new("r.rrd")));
        assert_eq!(args.options(Some(8)).seed, Some(8));
    }

    #[test]
    fn rejects_bad_values() {
        assert!(parse(&["handover", "--runs", "0"]).is_err());
        assert!(parse(&["handover", "--duration", "-1"]).is_err());
        assert!(parse(&["handover", "--duration", "inf"]).is_err());
        assert!(parse(&["handover", "--duration", "abc"]).is_err());
        assert!(parse(&["handover", "--save", "a.rrd", "--spawn"]).is_err());
        assert!(parse(&["handover", "--estimator", "kalman"]).is_err());
        assert!(parse(&[]).is_err());
    }

    #[test]
    fn relative_scenario_falls_back_to_workspace() {
        let workspace = Path::new(WORKSPACE_DIR);
        // Exists under the workspace, not (normally) under the test's current directory,
        // which is the crate directory.
        let resolved = resolve_scenario_path(Path::new("scenarios/Cargo.toml"), workspace);
        assert!(resolved.exists());
        let missing = resolve_scenario_path(Path::new("no/such/file.toml"), workspace);
        assert_eq!(missing, Path::new("no/such/file.toml"));
    }

    #[test]
    fn save_paths_per_run() {
        assert_eq!(
            save_path_for_run(Path::new("h.rrd"), 0, 1),
            Path::new("h.rrd")
        );
        assert_eq!(
            save_path_for_run(Path::new("h.rrd"), 0, 2),
            Path::new("h-run0.rrd")
        );
        assert_eq!(
            save_path_for_run(Path::new("dir/h"), 1, 2),
            Path::new("dir/h-run1")
        );
    }

    #[test]
    fn scenario_names() {
        assert_eq!(scenario_name(Path::new("/a/b/handover.toml")), "handover");
    }
}
