//! One batch of runs of an application, whatever the application: the seeds of `--runs` (and
//! `--shard`), one line per run on stdout and a summary line for more than one, the `--json`
//! report (the same shape for one run and many), the `--jsonl` record (one line per run), and
//! the exit status (0 every run succeeded, 1 a run failed or could not run, 2 refused input —
//! an error before any run).
//!
//! A run that fails to run (an error) is reported under `run_errors` and does not abort the
//! batch's report.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::Value;
use worldmodel::EstimatorKind;

use crate::run_options::RunArgs;
use crate::{RecordingArgs, scenario_name};

/// The source revision of this build, in every `--jsonl` line (`git rev-parse` at build time,
/// after the package version).
pub const REVISION: &str = env!("SCENARIOS_REVISION");

/// What the batch knows of one run before it runs.
#[derive(Debug, Clone)]
pub struct OneRun<'a> {
    /// The scenario file.
    pub scenario: &'a Path,
    /// Its name (file stem).
    pub name: &'a str,
    /// The run's seed.
    pub seed: u64,
    /// `seed - first seed` of the sweep, for `-run<i>` file names (the same in every shard).
    pub run_index: u64,
    /// Runs of the whole sweep (`--runs`).
    pub runs: u64,
    /// `--duration`.
    pub duration_secs: Option<f64>,
    /// `--estimator`.
    pub estimator: Option<EstimatorKind>,
    /// `--save` / `--spawn` for this run (`--spawn` streams the first run only).
    pub recording: RecordingArgs,
    /// `--record-log` for this run (`-run<i>` inserted for more than one run).
    pub record_log: Option<PathBuf>,
}

/// What loading a scenario before the runs says: its seed and simulated duration.
#[derive(Debug, Clone, Copy)]
pub struct Checked {
    /// The scenario file's seed (the first run's when `--seed` is not given).
    pub seed: u64,
    /// The simulated duration of a run, seconds (the progress bar's length).
    pub duration_secs: f64,
}

/// An application that runs seeds: the handover, the multilateration.
pub trait Application: Sync {
    /// One run's metrics (`run_metrics` entries).
    type Metrics: Serialize + DeserializeOwned + Send;
    /// What the report adds over the runs (flattened into its top level).
    type Summary: Serialize;
    /// The subcommand, and the `application` of a `--jsonl` line.
    const NAME: &'static str;
    /// The shipped scenario, relative to the workspace.
    const DEFAULT_SCENARIO: &'static str;

    /// Loads and checks the scenario with the options' overrides; an error here is refused
    /// input (exit status 2), before any run.
    fn check(&self, scenario: &Path, args: &RunArgs) -> anyhow::Result<Checked>;
    /// Runs one seed.
    fn run(&self, run: &OneRun<'_>) -> anyhow::Result<Self::Metrics>;
    /// Whether the seeds may run in parallel (default: yes).
    fn parallel(&self) -> bool {
        true
    }
    /// Whether a run met the application's goal.
    fn success(metrics: &Self::Metrics) -> bool;
    /// The run's line on stdout.
    fn line(metrics: &Self::Metrics) -> String;
    /// The summary over `runs` (in seed order) that took `wall_secs` together; `None` for
    /// none.
    fn summary(runs: &[Self::Metrics], wall_secs: f64) -> Option<Self::Summary>;
    /// The report's line on stdout after the runs' (more than one run).
    fn summary_line(report: &BatchReport<Self::Metrics, Self::Summary>) -> String;
    /// The run's metrics as a `--jsonl` line holds them: reproducible (no wall-clock
    /// figures), complete enough for [`Application::from_record`] to recompute the summary.
    fn record(metrics: &Self::Metrics) -> anyhow::Result<Value>;
    /// The metrics back from [`Application::record`] (wall-clock figures zero).
    fn from_record(record: Value) -> anyhow::Result<Self::Metrics>;
}

/// A run that could not run: its seed (or log) and the error chain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunError {
    /// The run's seed (`None` for a replayed log).
    pub seed: Option<u64>,
    /// The replayed log, for `replay`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log: Option<String>,
    /// The error and its causes, joined by ": ".
    pub error: String,
}

/// `--json` of every application, one run or many: `scenario`, `seed`, `runs`,
/// `success_rate`, the application's summary, `run_errors`, `run_metrics`.
#[derive(Debug, Clone, Serialize)]
pub struct BatchReport<M, S> {
    /// The scenario's name.
    pub scenario: String,
    /// The seed of the first run of the sweep; run `i` used `seed + i` (`null` for `replay`).
    pub seed: Option<u64>,
    /// How many runs this report covers (those of its shard).
    pub runs: usize,
    /// Runs that met their goal divided by `runs` (an error counts as not met).
    pub success_rate: f64,
    /// The application's summary over the runs.
    #[serde(flatten)]
    pub summary: Option<S>,
    /// The runs that could not run.
    pub run_errors: Vec<RunError>,
    /// Every run's metrics, in seed order.
    pub run_metrics: Vec<M>,
}

impl<M, S> BatchReport<M, S> {
    /// The report of `run_metrics` and `run_errors` (together `runs`), each run's goal by
    /// `success`.
    pub fn new(
        scenario: String,
        seed: Option<u64>,
        run_metrics: Vec<M>,
        errors: Vec<RunError>,
        success: impl Fn(&M) -> bool,
        summary: impl FnOnce(&[M]) -> Option<S>,
    ) -> Self {
        let runs = run_metrics.len() + errors.len();
        let successes = run_metrics.iter().filter(|m| success(m)).count();
        Self {
            scenario,
            seed,
            runs,
            success_rate: successes as f64 / runs as f64,
            summary: summary(&run_metrics),
            run_errors: errors,
            run_metrics,
        }
    }

    /// Whether every run ran and met its goal (true for no runs: an empty shard).
    pub fn all_succeeded(&self) -> bool {
        self.run_errors.is_empty() && (self.runs == 0 || self.success_rate == 1.0)
    }

    /// The summary line's head: `N of M runs succeeded (success rate R)`.
    pub fn outcome(&self) -> String {
        let succeeded = (self.success_rate * self.runs as f64).round();
        format!(
            "{succeeded} of {} runs succeeded (success rate {:.3}){}",
            self.runs,
            self.success_rate,
            if self.run_errors.is_empty() {
                String::new()
            } else {
                format!(", {} could not run", self.run_errors.len())
            }
        )
    }
}

/// One line of `--jsonl`: who ran what, and the run's metrics or error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunLine {
    /// The application (`handover`, `multilateration`).
    pub application: String,
    /// The scenario's name.
    pub scenario: String,
    /// FNV-1a 64 of the scenario file's bytes, hex.
    pub scenario_hash: String,
    /// The program's revision ([`REVISION`]).
    pub revision: String,
    /// `--estimator`, `null` for the file's choice.
    pub estimator: Option<String>,
    /// `--duration`, `null` for the file's.
    pub duration_secs: Option<f64>,
    /// The first seed of the sweep.
    pub first_seed: u64,
    /// The runs of the whole sweep (`--runs`, over every shard).
    pub runs: u64,
    /// This run's seed.
    pub seed: u64,
    /// The run's metrics (the application's [`Application::record`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics: Option<Value>,
    /// Why the run could not run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// FNV-1a, 64 bit: a stable hash of a file's bytes (the same on every machine and build).
///
/// ```
/// assert_eq!(scenarios::fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
/// assert_eq!(scenarios::fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
/// ```
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |hash, &b| {
        (hash ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The error and its causes on one line.
pub(crate) fn error_chain(err: &anyhow::Error) -> String {
    err.chain()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join(": ")
}

/// Runs `app` as `args` say: checks the scenario (an error: refused input), runs the seeds,
/// prints and writes the report. `Ok(true)` when every run ran and met its goal.
pub fn run_batch<A: Application>(app: &A, args: &RunArgs) -> anyhow::Result<bool> {
    let scenario = args.scenario.path(A::DEFAULT_SCENARIO);
    let name = scenario_name(&scenario);
    let bytes = std::fs::read(&scenario).with_context(|| {
        format!(
            "reading scenario {} (looked in the current directory and in the workspace above it \
             or above the executable; give --scenario PATH.toml)",
            scenario.display()
        )
    })?;
    let checked = app.check(&scenario, args)?;
    crate::print_lint_warnings(&scenario, args.estimator.estimator);
    let first = args.sweep.seed.unwrap_or(checked.seed);
    let seeds = args.sweep.seeds(first);
    let run_of = |seed: u64| {
        let run_index = seed.wrapping_sub(first);
        let mut recording = args.output.recording.clone();
        // One viewer stream: --spawn streams the sweep's first run only.
        recording.spawn &= run_index == 0;
        OneRun {
            scenario: &scenario,
            name: &name,
            seed,
            run_index,
            runs: args.sweep.runs,
            duration_secs: args.sweep.duration,
            estimator: args.estimator.estimator,
            recording,
            record_log: args
                .record_log
                .as_deref()
                .map(|p| crate::save_path_for_run(p, run_index, args.sweep.runs)),
        }
    };
    if seeds.is_empty() {
        eprintln!(
            "note: this shard holds none of the sweep's {} seeds",
            args.sweep.runs
        );
    }
    if args.output.recording.spawn && seeds.len() > 1 {
        eprintln!("note: --spawn streams the first run only; --save PATH.rrd records every run");
    }
    let wall = Instant::now();
    let one = |seed: u64| {
        let run = run_of(seed);
        app.run(&run)
            .with_context(|| format!("the {} of {} failed to run", A::NAME, scenario.display()))
    };
    let results: Vec<anyhow::Result<A::Metrics>> = if seeds.len() == 1 {
        // One run: the progress is its simulated time.
        let _bar = crate::progress::sim_time(A::NAME, checked.duration_secs);
        seeds.iter().map(|&seed| one(seed)).collect()
    } else if app.parallel() {
        crate::run_seeds(&seeds, A::NAME, one)
    } else {
        let bar = crate::progress::Progress::new(A::NAME, seeds.len() as u64, "runs");
        seeds
            .iter()
            .map(|&seed| {
                let result = one(seed);
                bar.inc(1);
                result
            })
            .collect()
    };
    let wall_secs = wall.elapsed().as_secs_f64();

    let mut lines = Vec::with_capacity(seeds.len());
    let mut run_metrics = Vec::new();
    let mut errors = Vec::new();
    let identity = RunLine {
        application: A::NAME.to_string(),
        scenario: name.clone(),
        scenario_hash: format!("{:016x}", fnv1a64(&bytes)),
        revision: REVISION.to_string(),
        estimator: args.estimator.estimator.map(|e| e.name().to_string()),
        duration_secs: args.sweep.duration,
        first_seed: first,
        runs: args.sweep.runs,
        seed: first,
        metrics: None,
        error: None,
    };
    for (&seed, result) in seeds.iter().zip(results) {
        let mut line = RunLine {
            seed,
            ..identity.clone()
        };
        match result {
            Ok(metrics) => {
                println!("{}", A::line(&metrics));
                if args.sweep.jsonl.is_some() {
                    line.metrics = Some(A::record(&metrics)?);
                }
                run_metrics.push(metrics);
            }
            Err(err) => {
                let error = error_chain(&err);
                println!("{name} seed {seed}: ERROR {error}");
                line.error = Some(error.clone());
                errors.push(RunError {
                    seed: Some(seed),
                    log: None,
                    error,
                });
            }
        }
        lines.push(line);
    }
    let report = BatchReport::new(name, Some(first), run_metrics, errors, A::success, |runs| {
        A::summary(runs, wall_secs)
    });
    if report.runs > 1 {
        println!("{}", A::summary_line(&report));
    }
    if let Some(path) = &args.output.json {
        write_json(path, &report)?;
    }
    if let Some(path) = &args.sweep.jsonl {
        let text = lines
            .iter()
            .map(serde_json::to_string)
            .collect::<Result<Vec<_>, _>>()
            .context("cannot serialise a --jsonl line")?;
        write_lines(path, &text)?;
    }
    Ok(report.all_succeeded())
}

/// Writes `value` as pretty JSON with a final newline.
pub(crate) fn write_json(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    let mut text = serde_json::to_string_pretty(value).context("cannot serialise the figures")?;
    text.push('\n');
    write_atomically(path, text.as_bytes())
}

/// Writes `lines`, each followed by a newline, atomically.
pub(crate) fn write_lines(path: &Path, lines: &[String]) -> anyhow::Result<()> {
    let mut text = String::new();
    for line in lines {
        text.push_str(line);
        text.push('\n');
    }
    write_atomically(path, text.as_bytes())
}

/// Writes `bytes` to a temporary file next to `path` and renames it over `path`: a reader
/// (or a killed job) never sees half a file.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let file_name = path
        .file_name()
        .with_context(|| format!("cannot write {}: not a file name", path.display()))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(".tmp-{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let write = || -> std::io::Result<()> {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    };
    write().map_err(|err| {
        let _ = std::fs::remove_file(&tmp);
        anyhow::Error::new(err).context(format!("cannot write {}", path.display()))
    })
}

/// `f64` fields that a run may leave `NaN` (JSON writes it `null`): read `null` back as
/// `NaN`. A binary format (the wire encoding a distributed role hands its outcome in) carries
/// the `f64` itself, NaN included, and is read as one.
pub(crate) fn f64_or_nan<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
    if deserializer.is_human_readable() {
        Ok(Option::<f64>::deserialize(deserializer)?.unwrap_or(f64::NAN))
    } else {
        f64::deserialize(deserializer)
    }
}

/// `value` as an object without `keys` (the wall-clock figures of a `--jsonl` record).
pub(crate) fn without_keys(mut value: Value, keys: &[&str]) -> Value {
    if let Value::Object(map) = &mut value {
        for key in keys {
            map.remove(*key);
        }
    }
    value
}

/// `value` with `keys` set to 0 where absent (reading a record back).
pub(crate) fn with_zero_keys(mut value: Value, keys: &[&str]) -> Value {
    if let Value::Object(map) = &mut value {
        for key in keys {
            map.entry(key.to_string())
                .or_insert_with(|| Value::from(0.0));
        }
    }
    value
}
