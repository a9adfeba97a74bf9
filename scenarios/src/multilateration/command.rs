//! `scenarios multilateration`: its options and what it runs (one run or `--runs N` seeds).

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Args;

use super::{
    DEFAULT_MULTILATERATION_SCENARIO, MultiRunMultilaterationMetrics, MultilaterationMetrics,
    MultilaterationOptions, MultilaterationRecording, run_multilateration_logged,
};
use crate::RecordingArgs;

/// The workspace root, against which a relative `--scenario` is tried.
const WORKSPACE_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// The largest `--runs`.
const MAX_RUNS: u64 = 1_000_000;

/// Options of `scenarios multilateration` (the handover's conventions).
#[derive(Debug, Args)]
pub struct MultilaterationArgs {
    /// Scenario file (TOML); relative paths are taken from the current directory, else from
    /// the workspace root. Default: the shipped assets/multilateration.toml.
    #[arg(long, value_name = "PATH.toml")]
    pub scenario: Option<PathBuf>,

    /// Random seed; default: the scenario file's seed.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,

    /// Run this many times with seeds seed, seed+1, ..., seed+N-1 (in parallel), and test
    /// the consistency of the estimate over them (NEES).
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

    /// Where the recording goes.
    #[command(flatten)]
    pub recording: RecordingArgs,
}

impl MultilaterationArgs {
    /// The scenario file to run: `--scenario` resolved as documented, or the shipped default.
    pub fn scenario_path(&self) -> PathBuf {
        match &self.scenario {
            Some(path) => crate::cli::resolve_scenario_path(path, Path::new(WORKSPACE_DIR)),
            None => PathBuf::from(DEFAULT_MULTILATERATION_SCENARIO),
        }
    }

    /// The options of one run with `seed` (`None`: the scenario's own).
    pub fn options(&self, seed: Option<u64>) -> MultilaterationOptions {
        MultilaterationOptions {
            scenario: self.scenario_path(),
            seed,
            duration_secs: self.duration,
        }
    }
}

/// Runs `scenarios multilateration`: prints one line per run (and a summary for `--runs`),
/// writes `--json`; `Ok(true)` when every run met its goal (start-position error at
/// `goal_secs` within `goal_start_error_m`).
pub fn run_multilateration_command(args: &MultilaterationArgs) -> anyhow::Result<bool> {
    let scenario = args.scenario_path();
    let name = crate::scenario_name(&scenario);
    crate::print_lint_warnings(&scenario, None);
    // Without --seed the first run takes the scenario's seed and the others follow it.
    let first_seed = match args.seed {
        Some(seed) => seed,
        None => sim::SimConfig::from_file(&scenario)?.seed,
    };
    let seeds: Vec<u64> = (0..args.runs).map(|i| first_seed.wrapping_add(i)).collect();
    let wall = std::time::Instant::now();
    let results = crate::run_seeds(&seeds, "multilateration", |seed| {
        let run_index = seed.wrapping_sub(first_seed);
        let mut recording = MultilaterationRecording::from_args(
            &args.recording,
            &name,
            seed,
            run_index,
            args.runs,
        )?;
        let user_log = args
            .record_log
            .as_deref()
            .map(|p| crate::save_path_for_run(p, run_index, args.runs));
        let keep = user_log.is_some();
        let log = args.bag.log_path(user_log, run_index, args.runs);
        let metrics =
            run_multilateration_logged(&args.options(Some(seed)), &mut recording, log.as_deref())
                .with_context(|| {
                format!(
                    "the multilateration of {} failed to run",
                    scenario.display()
                )
            })?;
        recording.finish().context("cannot finish the recording")?;
        if let Some(log) = &log {
            args.bag
                .finish_run(&scenario, log, keep, None, run_index, args.runs)?;
        }
        Ok::<_, anyhow::Error>(metrics)
    });
    let wall_secs = wall.elapsed().as_secs_f64();
    let runs = results.into_iter().collect::<anyhow::Result<Vec<_>>>()?;
    if runs.len() == 1 {
        for run in &runs {
            println!("{}", summary_line(run));
        }
    }
    let all_succeeded = runs.iter().all(|run| run.success);
    if runs.len() > 1 {
        let multi =
            MultiRunMultilaterationMetrics::from_runs(runs, wall_secs).context("no runs")?;
        println!("{}", multi_summary(&multi));
        if let Some(path) = &args.json {
            write_json(path, &multi)?;
        }
    } else if let (Some(path), Some(metrics)) = (&args.json, runs.first()) {
        write_json(path, metrics)?;
    }
    Ok(all_succeeded)
}

/// One line per run: goal, errors at the checkpoints, drift, timing.
fn summary_line(m: &MultilaterationMetrics) -> String {
    let checkpoints: Vec<String> = m
        .checkpoints
        .iter()
        .map(|c| format!("{:.1} s {:.4} m", c.t_secs, c.start_position_error_m))
        .collect();
    format!(
        "{} seed {}: {} (start-position error {:.4} m at {} s), checkpoints [{}], end: start {:.4} m / {:.4} rad, robot {:.4} m, odometry drift {:.4} m, NEES mean {:.2}, estimator step {:.1} us median, {:.1} s simulated in {:.2} s",
        m.scenario,
        m.seed,
        if m.success { "converged" } else { "FAILED" },
        m.goal_start_position_error_m,
        m.goal_secs,
        checkpoints.join(", "),
        m.start_position_error_m,
        m.start_yaw_error_rad,
        m.robot_position_error_m,
        m.odometry_drift_m,
        m.nees_mean,
        m.estimator_step_median_us,
        m.sim_secs,
        m.wall_secs,
    )
}

/// The summary of `--runs N`: medians at the checkpoints and the NEES test.
fn multi_summary(m: &MultiRunMultilaterationMetrics) -> String {
    let checkpoints: Vec<String> = m
        .checkpoints
        .iter()
        .map(|c| {
            format!(
                "{:.1} s: start {:.4} m, robot {:.4} m, yaw {:.4} rad",
                c.t_secs, c.start_position_error_m, c.robot_position_error_m, c.start_yaw_error_rad
            )
        })
        .collect();
    format!(
        "{} runs of {} from seed {}: {:.0} % converged; medians {}; odometry drift {:.4} m; \
         NEES average in [{:.2}, {:.2}] for {:.1} % of {} steps after {} s ({:.1} % below, {:.1} % above, mean {:.2}); \
         estimator step {:.1} us median; {:.2} s wall",
        m.runs,
        m.scenario,
        m.seed,
        100.0 * m.success_rate,
        checkpoints.join("; "),
        m.odometry_drift_m,
        m.nees.lower,
        m.nees.upper,
        100.0 * m.nees.fraction_in_bounds,
        m.nees.steps,
        super::NEES_SKIP_SECS,
        100.0 * m.nees.fraction_below,
        100.0 * m.nees.fraction_above,
        m.nees.mean,
        m.estimator_step_median_us,
        m.wall_secs,
    )
}

/// Writes `value` as pretty JSON with a final newline.
fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let mut text = serde_json::to_string_pretty(value).context("cannot serialise the metrics")?;
    text.push('\n');
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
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
    use clap::Parser as _;

    use crate::{Cli, Command};

    #[test]
    fn multilateration_options() {
        let cli = Cli::try_parse_from([
            "scenarios",
            "multilateration",
            "--seed",
            "3",
            "--runs",
            "50",
            "--duration",
            "10",
            "--json",
            "m.json",
        ])
        .unwrap();
        let Command::Multilateration(args) = cli.command else {
            panic!("not multilateration")
        };
        assert_eq!(
            (args.seed, args.runs, args.duration),
            (Some(3), 50, Some(10.0))
        );
        assert!(
            args.scenario_path()
                .ends_with("assets/multilateration.toml")
        );
        assert_eq!(args.options(Some(4)).seed, Some(4));
        assert!(Cli::try_parse_from(["scenarios", "multilateration", "--runs", "0"]).is_err());
    }
}
