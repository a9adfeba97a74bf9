//! `scenarios replay` and `scenarios calibrate`: their options and what they run.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Args;
use worldmodel::EstimatorKind;

use super::replay::{ReplayMetrics, ReplaySettings, replay_recorded};

/// The workspace root, against which a relative `--scenario` is tried.
const WORKSPACE_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// Options of `scenarios replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The model file (TOML); only its `[model]` table is read.
    #[arg(long, value_name = "MODEL.toml")]
    pub scenario: PathBuf,

    /// The sensor log (CSV, see the README); or `--bag`.
    #[arg(long, value_name = "LOG.csv", required_unless_present = "bag")]
    pub log: Option<PathBuf>,

    /// `--bag` / `--map`: a ROS 2 bag instead of the CSV log.
    #[command(flatten)]
    pub bag: crate::BagReadArgs,

    /// `--out-mcap`: the estimates as TF.
    #[command(flatten)]
    pub bag_out: crate::BagWriteArgs,

    /// Replay only this system's view (default: every view).
    #[arg(long, value_name = "NAME")]
    pub system: Option<String>,

    /// The estimator to run (default: the model file's choice).
    #[arg(long, value_name = "cycle|time-aware|ukf", value_parser = crate::cli::parse_estimator)]
    pub estimator: Option<EstimatorKind>,

    /// Write the estimates (every frame, in the model's first frame, with covariance where
    /// the estimator has one) to this CSV file: at each truth row, else at most at 50 Hz.
    #[arg(long, value_name = "ESTIMATES.csv")]
    pub out: Option<PathBuf>,

    /// Write the figures (errors against the log's truth rows, checkpoints, throughput) as
    /// JSON to this file.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,

    /// `--save PATH.rrd` / `--spawn`: each view's estimates, the log's truth and the errors.
    #[command(flatten)]
    pub recording: crate::RecordingArgs,
}

/// `path` resolved as the scenario files of the other commands.
pub(crate) fn resolve(path: &Path) -> PathBuf {
    crate::cli::resolve_scenario_path(path, Path::new(WORKSPACE_DIR))
}

/// Reads the `[model]` table of a file.
pub(crate) fn read_model(path: &Path) -> anyhow::Result<(String, worldmodel::Model)> {
    let file = path.display().to_string();
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read the model {file}"))?;
    let model = worldmodel::parse_model(&text, &file)?;
    Ok((text, model))
}

/// Runs `scenarios replay`: prints the figures, writes `--out` and `--json`.
pub fn run_replay_command(args: &ReplayArgs) -> anyhow::Result<bool> {
    let scenario = resolve(&args.scenario);
    let (_, model) = read_model(&scenario)?;
    let log = args.bag.log_or_bag(args.log.as_deref(), &model)?;
    if let Some(path) = &args.bag_out.out_mcap {
        crate::BagWriteArgs::write_estimates(path, model.clone(), &log, args.estimator)?;
    }
    let settings = ReplaySettings {
        system: args.system.clone(),
        estimator: args.estimator,
        out_period_secs: 0.02,
    };
    let mut recorder = args.recording.recorder(&log.file, None, 0, 1)?;
    let metrics = match &args.out {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?;
            let mut out = std::io::BufWriter::new(file);
            let metrics = replay_recorded(model, &log, &settings, Some(&mut out), &mut recorder)?;
            std::io::Write::flush(&mut out)
                .with_context(|| format!("cannot write {}", path.display()))?;
            metrics
        }
        None => replay_recorded(model, &log, &settings, None, &mut recorder)?,
    };
    recorder.finish()?;
    println!("{}", replay_summary(&metrics));
    if let Some(path) = &args.json {
        write_json(path, &metrics)?;
    }
    Ok(true)
}

fn replay_summary(m: &ReplayMetrics) -> String {
    let mut text = format!(
        "replayed {} rows ({} samples, {} stale) of {} from {:.3} s to {:.3} s in {:.3} s ({:.0} samples/s); estimators {:?}",
        m.rows,
        m.samples,
        m.stale_samples,
        m.log,
        m.t_first_secs,
        m.t_last_secs,
        m.wall_secs,
        m.samples_per_sec,
        m.estimators
    );
    for (view, frames) in &m.errors {
        for (frame, stats) in frames {
            text.push_str(&format!(
                "\n  {view} {frame}: mean {:.4} m, max {:.4} m over {}",
                stats.mean_m, stats.max_m, stats.samples
            ));
        }
    }
    for c in &m.checkpoints {
        for (view, frames) in &c.errors {
            for (frame, e) in frames {
                text.push_str(&format!(
                    "\n  at {:.2} s: {view} {frame} {e:.4} m",
                    c.t_secs
                ));
            }
        }
    }
    text
}

/// Writes `value` as pretty JSON with a final newline.
pub(crate) fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let mut text = serde_json::to_string_pretty(value).context("cannot serialise the figures")?;
    text.push('\n');
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}
