//! `scenarios replay` and `scenarios calibrate`: their options and what they run.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Args;
use serde::Serialize;

use super::log::SensorLog;
use super::replay::{ReplayMetrics, ReplaySettings, replay_recorded};
use crate::batch::{BatchReport, RunError, error_chain, write_json};
use crate::run_options::{EstimatorArgs, OutputArgs, ScenarioArgs};

/// Options of `scenarios replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The sensor log (CSV, see the README), found as --scenario is; repeat for several
    /// logs: each one run of the report.
    #[arg(long, value_name = "LOG.csv", required = true)]
    pub log: Vec<PathBuf>,

    /// Replay only this system's view (default: every view).
    #[arg(long, value_name = "NAME")]
    pub system: Option<String>,

    /// Write the estimates (every frame, in the model's first frame, with covariance where
    /// the estimator has one) to this CSV file: at each truth row, else at most at 50 Hz
    /// (with several logs: one file per log, PATH with `-run<i>` before the extension).
    #[arg(long, value_name = "ESTIMATES.csv")]
    pub out: Option<PathBuf>,

    /// `--scenario`: the model file (only its `[model]` table is read); default: the one the
    /// log names (`# scenario: PATH`, written by `--record-log`).
    #[command(flatten)]
    pub scenario: ScenarioArgs,

    /// `--estimator`.
    #[command(flatten)]
    pub estimator: EstimatorArgs,

    /// `--json --save --spawn`: the figures; each view's estimates, the log's truth and the
    /// errors as a recording.
    #[command(flatten)]
    pub output: OutputArgs,
}

/// Reads the `[model]` table of a file.
pub(crate) fn read_model(path: &Path) -> anyhow::Result<(String, worldmodel::Model)> {
    let file = path.display().to_string();
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read the model {file}"))?;
    let model = worldmodel::parse_model(&text, &file)?;
    Ok((text, model))
}

/// Reads and parses a sensor log against `model`.
pub(crate) fn read_log(path: &Path, model: &worldmodel::Model) -> anyhow::Result<SensorLog> {
    Ok(SensorLog::read(path, model)?)
}

/// The model file of `scenario` (`--scenario`), or the one the first log names.
pub(crate) fn model_path(scenario: &ScenarioArgs, log: &Path) -> anyhow::Result<PathBuf> {
    if let Some(path) = &scenario.scenario {
        return Ok(crate::find_file(path));
    }
    let text = std::fs::read_to_string(log)
        .with_context(|| format!("cannot read the log {}", log.display()))?;
    let named = text
        .lines()
        .take_while(|line| line.starts_with('#'))
        .find_map(|line| line.strip_prefix(super::log::SCENARIO_COMMENT))
        .with_context(|| {
            format!(
                "{}: the log names no scenario (`{}PATH`); give --scenario MODEL.toml",
                log.display(),
                super::log::SCENARIO_COMMENT
            )
        })?;
    Ok(crate::find_file(Path::new(named.trim())))
}

/// What `--json` of `replay` adds over its logs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplaySummary {
    /// Rows applied, over every log.
    pub rows: usize,
    /// Samples given to the views, over every log.
    pub samples: usize,
    /// Samples refused as stale, over every log.
    pub stale_samples: usize,
}

/// Runs `scenarios replay`: prints a line per log (and a summary for several), writes
/// `--out` and `--json` (the report every application writes, one run per log). `Ok(true)`
/// when every log replayed and every view answered its truth ([`ReplayMetrics::success`]).
pub fn run_replay_command(args: &ReplayArgs) -> anyhow::Result<bool> {
    let logs: Vec<PathBuf> = args.log.iter().map(|p| crate::find_file(p)).collect();
    // Every log parses, against its model (--scenario, else the one it names), before any
    // replays: a malformed row is refused input.
    let mut parsed = Vec::new();
    for path in &logs {
        let scenario = model_path(&args.scenario, path)?;
        let (_, model) = read_model(&scenario)?;
        let log = read_log(path, &model)?;
        parsed.push((scenario, model, log));
    }
    let scenario = parsed
        .first()
        .map(|(s, ..)| s.clone())
        .context("no --log given")?;
    let settings = ReplaySettings {
        system: args.system.clone(),
        estimator: args.estimator.estimator,
        out_period_secs: 0.02,
    };
    let runs = parsed.len() as u64;
    let mut run_metrics = Vec::new();
    let mut errors = Vec::new();
    for (i, (path, (_, model, log))) in logs.iter().zip(&parsed).enumerate() {
        let i = i as u64;
        let mut recording = args.output.recording.clone();
        recording.spawn &= i == 0;
        let out = args
            .out
            .as_deref()
            .map(|p| crate::save_path_for_run(p, i, runs));
        match replay_one(
            model.clone(),
            log,
            &settings,
            out.as_deref(),
            &recording,
            i,
            runs,
        ) {
            Ok(metrics) => {
                println!("{}", replay_line(&metrics));
                run_metrics.push(metrics);
            }
            Err(err) => {
                let error = error_chain(&err);
                println!("{}: ERROR {error}", path.display());
                errors.push(RunError {
                    seed: None,
                    log: Some(path.display().to_string()),
                    error,
                });
            }
        }
    }
    let report = BatchReport::new(
        crate::scenario_name(&scenario),
        None,
        run_metrics,
        errors,
        |m: &ReplayMetrics| m.success,
        |runs| {
            Some(ReplaySummary {
                rows: runs.iter().map(|m| m.rows).sum(),
                samples: runs.iter().map(|m| m.samples).sum(),
                stale_samples: runs.iter().map(|m| m.stale_samples).sum(),
            })
        },
    );
    if report.runs > 1 {
        println!("{}", report.outcome());
    }
    if let Some(path) = &args.output.json {
        write_json(path, &report)?;
    }
    Ok(report.all_succeeded())
}

/// Replays one log, writing its estimates to `out` and its recording as `recording` says.
fn replay_one(
    model: worldmodel::Model,
    log: &SensorLog,
    settings: &ReplaySettings,
    out: Option<&Path>,
    recording: &crate::RecordingArgs,
    run_index: u64,
    runs: u64,
) -> anyhow::Result<ReplayMetrics> {
    let mut recorder = recording.recorder(&log.file, None, run_index, runs)?;
    let metrics = match out {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?;
            let mut out = std::io::BufWriter::new(file);
            let metrics = replay_recorded(model, log, settings, Some(&mut out), &mut recorder)?;
            std::io::Write::flush(&mut out)
                .with_context(|| format!("cannot write {}", path.display()))?;
            metrics
        }
        None => replay_recorded(model, log, settings, None, &mut recorder)?,
    };
    recorder.finish()?;
    Ok(metrics)
}

fn replay_line(m: &ReplayMetrics) -> String {
    let mut text = format!(
        "{}: {}, replayed {} rows ({} samples, {} stale) from {:.3} s to {:.3} s in {:.3} s ({:.0} samples/s); estimators {:?}",
        m.log,
        if m.success { "success" } else { "FAILED" },
        m.rows,
        m.samples,
        m.stale_samples,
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
