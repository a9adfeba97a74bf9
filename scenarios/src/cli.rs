//! The command line: `scenarios <COMMAND> [OPTIONS]`, one subcommand per application.
//!
//! Every application flattens the shared run options of [`crate::run_options`] (`RunArgs`
//! for a live run); an application adds a variant to [`Command`] and its own options.

use std::path::{Path, PathBuf};

use clap::{Args, Parser, Subcommand};

use crate::{Recorder, recording_id};
use worldmodel::EstimatorKind;

/// The scenario file shipped with the workspace, used when `--scenario` is not given
/// (relative to the workspace; found by [`crate::find_file`]).
pub const DEFAULT_HANDOVER_SCENARIO: &str = "assets/handover.toml";

/// Applications on the world model (the handover, the multilateration, replay and
/// calibration of sensor logs), headless by default, with optional Rerun recording.
///
/// Exit status: 0 every run succeeded, 1 a run failed (or could not run), 2 refused input.
/// `RUST_LOG=scenarios=debug` traces the applications' steps on stderr.
#[derive(Debug, Parser)]
#[command(name = "scenarios", version)]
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
    /// Joins the --jsonl files of the shards of a sweep (--shard I/K) and recomputes its report.
    Merge(crate::MergeArgs),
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

    /// Extra delay of every sample on a system's sample topic, simulated s.
    #[arg(long, value_name = "SECS", default_value_t = 0.0, value_parser = parse_non_negative)]
    pub delay: f64,

    /// Jitter on that delay: each sample waits up to this much more (uniform, seeded, in
    /// order), simulated s.
    #[arg(long, value_name = "SECS", default_value_t = 0.0, value_parser = parse_non_negative)]
    pub jitter: f64,

    /// Every application decision (its task and topology changes) reaches the systems this
    /// much later, simulated s: a change then arrives after samples stamped later than it,
    /// and each system applies it at its stamp.
    #[arg(long, value_name = "SECS", default_value_t = 0.0, value_parser = parse_non_negative)]
    pub change_delay: f64,

    /// The sim stops a system's bases when its commands have been missing this long
    /// (a driver's watchdog), simulated s.
    #[arg(long, value_name = "SECS", default_value_t = 0.5, value_parser = parse_positive)]
    pub watchdog: f64,

    /// `handover --distributed` only: kill a system's process when the simulated time
    /// passes SECS (free-running), e.g. `system:youbot_b@12.0`.
    #[cfg(feature = "zenoh")]
    #[arg(long, value_name = "ROLE@SECS")]
    pub kill: Option<crate::handover::launch::Kill>,

    /// With `--kill`: start the killed process again this many wall-clock seconds later.
    #[cfg(feature = "zenoh")]
    #[arg(long, value_name = "SECS", requires = "kill", value_parser = parse_non_negative)]
    pub restart_after: Option<f64>,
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
            delay_secs: self.delay,
            jitter_secs: self.jitter,
            change_delay_secs: self.change_delay,
            watchdog_secs: self.watchdog,
            clock_file: None,
            recorder: false,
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

    /// The role: sim, application, recorder or system:NAME (a system of the model).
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
    #[arg(long, value_name = "SECS", value_parser = crate::run_options::parse_duration_secs)]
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

    /// Write the role's outcome in the wire encoding (lossless; for a parent that gathers
    /// the roles' figures).
    #[arg(long, value_name = "PATH", hide = true)]
    pub outcome: Option<PathBuf>,

    /// The sim writes its simulated time there at each control tick (for a parent that
    /// times a fault).
    #[arg(long, value_name = "PATH", hide = true)]
    pub clock_file: Option<PathBuf>,

    /// The recorder role: write its Rerun recording to this .rrd file.
    #[arg(long, value_name = "PATH.rrd")]
    pub save: Option<PathBuf>,

    /// A recorder role takes part in the run: every role waits for it at the start, and the
    /// sim publishes the ground truth for it.
    #[arg(long)]
    pub with_recorder: bool,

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

/// A finite, non-negative number (seconds).
fn parse_non_negative(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(_) => Err(format!("`{text}`: must be finite and non-negative")),
        Err(e) => Err(format!("`{text}`: {e}")),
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
    /// `--scenario --seed --runs --shard --duration --estimator --json --jsonl --save --spawn
    /// --record-log`.
    #[command(flatten)]
    pub run: crate::RunArgs,

    /// `--record-bag` / `--out-mcap`: the run as a ROS 2 bag, the estimates as TF.
    #[command(flatten)]
    pub bag: crate::BagRecordArgs,

    /// Run every role (sim, application, each system) as its own process over Zenoh on
    /// unix sockets of a fresh directory (needs the `zenoh` feature). With --save, a
    /// recorder role writes the recording of what it hears (estimates, truth, errors,
    /// topology changes).
    #[arg(long, conflicts_with_all = ["spawn", "record_log", "record_bag", "out_mcap"], help_heading = "Distributed run")]
    pub distributed: bool,

    /// How a distributed run goes.
    #[command(flatten, next_help_heading = "Distributed run")]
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
        let run = &args.run;
        assert_eq!(run.sweep.seed, None);
        assert_eq!(run.sweep.runs, 1);
        assert_eq!(run.sweep.duration, None);
        assert_eq!(run.sweep.shard, None);
        assert!(run.output.json.is_none() && run.sweep.jsonl.is_none());
        assert!(run.output.recording.save.is_none());
        assert!(!run.output.recording.spawn);
        assert!(!args.distributed);
        // Found in the workspace the test runs in, not at a path fixed when compiling.
        let path = run.scenario.path(DEFAULT_HANDOVER_SCENARIO);
        assert!(
            path.ends_with("assets/handover.toml") && path.is_file(),
            "{path:?}"
        );
    }

    #[test]
    fn every_application_takes_the_same_run_options() {
        let options = [
            "--scenario",
            "my.toml",
            "--seed",
            "7",
            "--runs",
            "3",
            "--shard",
            "1/2",
            "--duration",
            "12.5",
            "--json",
            "m.json",
            "--jsonl",
            "m.jsonl",
            "--save",
            "r.rrd",
            "--estimator",
            "ukf",
            "--record-log",
            "l.csv",
        ];
        for application in ["handover", "multilateration"] {
            let cli = parse(&[&[application][..], &options[..]].concat()).unwrap();
            let run = match cli.command {
                Command::Handover(args) => args.run,
                Command::Multilateration(args) => args.run,
                _ => panic!("{application}"),
            };
            assert_eq!(run.scenario.scenario.as_deref(), Some(Path::new("my.toml")));
            assert_eq!((run.sweep.seed, run.sweep.runs), (Some(7), 3));
            assert_eq!(
                run.sweep.shard,
                Some(crate::run_options::Shard { index: 1, count: 2 })
            );
            assert_eq!(run.sweep.duration, Some(12.5));
            assert_eq!(run.estimator.estimator, Some(EstimatorKind::Ukf));
            assert_eq!(run.output.json.as_deref(), Some(Path::new("m.json")));
            assert_eq!(run.sweep.jsonl.as_deref(), Some(Path::new("m.jsonl")));
            assert_eq!(
                run.output.recording.save.as_deref(),
                Some(Path::new("r.rrd"))
            );
            assert_eq!(run.record_log.as_deref(), Some(Path::new("l.csv")));
            // Shard 1 of 2 of seeds 7, 8, 9: the seed with k = 1.
            assert_eq!(run.sweep.seeds(7), [8]);
        }
        // replay shares --scenario, --estimator, --json, --save.
        let cli = parse(&[
            "replay",
            "--log",
            "a.csv",
            "--log",
            "b.csv",
            "--scenario",
            "m.toml",
            "--estimator",
            "cycle",
            "--json",
            "r.json",
            "--save",
            "r.rrd",
        ])
        .unwrap();
        let Command::Replay(args) = cli.command else {
            panic!("not replay")
        };
        assert_eq!(args.log.len(), 2);
        assert_eq!(args.estimator.estimator, Some(EstimatorKind::Cycle));
        assert_eq!(args.output.json.as_deref(), Some(Path::new("r.json")));
    }

    #[test]
    fn rejects_bad_values() {
        for application in ["handover", "multilateration"] {
            for bad in [
                &["--runs", "0"][..],
                &["--duration", "-1"],
                &["--duration", "inf"],
                &["--duration", "abc"],
                &["--save", "a.rrd", "--spawn"],
                &["--estimator", "kalman"],
                &["--shard", "2/2"],
            ] {
                assert!(
                    parse(&[&[application][..], bad].concat()).is_err(),
                    "{application} {bad:?}"
                );
            }
        }
        assert!(parse(&["replay"]).is_err(), "replay needs --log");
        assert!(parse(&[]).is_err());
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
