//! `scenarios multilateration`: its options (the shared run options) and the application as
//! a batch [`Application`]: one run or `--runs N` seeds, with the NEES test over them.

use std::path::Path;

use anyhow::Context as _;
use clap::Args;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::{
    Checkpoint, MultilaterationMetrics, MultilaterationOptions, MultilaterationRecording,
    NeesStats, median, run_multilateration_logged,
};
use crate::RunArgs;
use crate::batch::{Application, BatchReport, Checked, OneRun, with_zero_keys, without_keys};

/// Options of `scenarios multilateration`: the shared run options and the bag's.
#[derive(Debug, Args)]
pub struct MultilaterationArgs {
    /// `--scenario --seed --runs --shard --duration --estimator --json --jsonl --save --spawn
    /// --record-log`; with `--runs` the NEES test over the seeds.
    #[command(flatten)]
    pub run: RunArgs,

    /// `--record-bag` / `--out-mcap`: the run as a ROS 2 bag, the estimates as TF.
    #[command(flatten)]
    pub bag: crate::BagRecordArgs,
}

/// Runs `scenarios multilateration`; `Ok(true)` when every run met its goal (start-position
/// error at `goal_secs` within `goal_start_error_m`).
pub fn run_multilateration_command(args: &MultilaterationArgs) -> anyhow::Result<bool> {
    let app = MultilaterationApp {
        bag: args.bag.clone(),
    };
    crate::run_batch(&app, &args.run)
}

/// The multilateration as a batch of runs.
#[derive(Debug, Clone, Default)]
pub struct MultilaterationApp {
    /// `--record-bag` / `--out-mcap` of each run.
    pub bag: crate::BagRecordArgs,
}

/// The wall-clock fields of [`MultilaterationMetrics`], left out of a `--jsonl` record.
const WALL_CLOCK: [&str; 3] = ["wall_secs", "real_time_factor", "estimator_step_median_us"];

/// What `--json` adds over the runs of the multilateration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MultilaterationSummary {
    /// Wall-clock time of all runs together, seconds.
    pub wall_secs: f64,
    /// Per checkpoint time, the median over the runs of each error.
    pub checkpoints: Vec<Checkpoint>,
    /// Median over the runs of the final odometry drift, metres.
    pub odometry_drift_m: f64,
    /// Median over the runs of the per-run median estimator step time, microseconds.
    pub estimator_step_median_us: f64,
    /// The NEES test's share of steps inside the interval (= `nees.fraction_in_bounds`).
    pub nees_fraction_in_bounds: f64,
    /// The NEES test.
    pub nees: NeesStats,
}

/// `--json` of the multilateration: one run or many.
pub type MultiRunMultilaterationMetrics =
    BatchReport<MultilaterationMetrics, MultilaterationSummary>;

impl MultilaterationSummary {
    /// Summarises `runs` (in seed order) that took `wall_secs` together; `None` when empty.
    pub fn from_runs(runs: &[MultilaterationMetrics], wall_secs: f64) -> Option<Self> {
        let first = runs.first()?;
        let nees = NeesStats::from_runs(runs)?;
        let checkpoints = (0..first.checkpoints.len())
            .map(|i| {
                let at = |f: fn(&Checkpoint) -> f64| {
                    median(runs.iter().filter_map(|r| r.checkpoints.get(i)).map(f))
                };
                Checkpoint {
                    t_secs: at(|c| c.t_secs),
                    start_position_error_m: at(|c| c.start_position_error_m),
                    robot_position_error_m: at(|c| c.robot_position_error_m),
                    start_yaw_error_rad: at(|c| c.start_yaw_error_rad),
                }
            })
            .collect();
        Some(Self {
            wall_secs,
            checkpoints,
            odometry_drift_m: median(runs.iter().map(|r| r.odometry_drift_m)),
            estimator_step_median_us: median(runs.iter().map(|r| r.estimator_step_median_us)),
            nees_fraction_in_bounds: nees.fraction_in_bounds,
            nees,
        })
    }
}

/// The NEES series a `--jsonl` record keeps (they are left out of `--json`), `null` for NaN.
#[derive(Serialize, Deserialize)]
struct NeesSeries {
    nees: Vec<Option<f64>>,
    nees_t_secs: Vec<f64>,
}

impl Application for MultilaterationApp {
    type Metrics = MultilaterationMetrics;
    type Summary = MultilaterationSummary;
    const NAME: &'static str = "multilateration";
    const DEFAULT_SCENARIO: &'static str = super::DEFAULT_MULTILATERATION_SCENARIO;

    fn check(&self, scenario: &Path, args: &RunArgs) -> anyhow::Result<Checked> {
        let options = MultilaterationOptions {
            scenario: scenario.to_path_buf(),
            seed: None,
            duration_secs: args.sweep.duration,
            estimator: args.estimator.estimator,
        };
        let loaded = super::load(&options)?;
        crate::runner::world_with(&loaded.model, options.estimator)?;
        Ok(Checked {
            seed: loaded.sim_config.seed,
            duration_secs: args.sweep.duration.unwrap_or(loaded.app.duration_secs),
        })
    }

    fn run(&self, run: &OneRun<'_>) -> anyhow::Result<MultilaterationMetrics> {
        let mut recording = MultilaterationRecording::from_args(
            &run.recording,
            run.name,
            run.seed,
            run.run_index,
            run.runs,
        )?;
        let options = MultilaterationOptions {
            scenario: run.scenario.to_path_buf(),
            seed: Some(run.seed),
            duration_secs: run.duration_secs,
            estimator: run.estimator,
        };
        self.bag.around_run(run, |log| {
            let metrics = run_multilateration_logged(&options, &mut recording, log)?;
            recording.finish().context("cannot finish the recording")?;
            Ok(metrics)
        })
    }

    fn success(metrics: &MultilaterationMetrics) -> bool {
        metrics.success
    }

    fn line(m: &MultilaterationMetrics) -> String {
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

    fn summary(runs: &[MultilaterationMetrics], wall_secs: f64) -> Option<MultilaterationSummary> {
        MultilaterationSummary::from_runs(runs, wall_secs)
    }

    fn summary_line(report: &MultiRunMultilaterationMetrics) -> String {
        let Some(m) = &report.summary else {
            return report.outcome();
        };
        let checkpoints: Vec<String> = m
            .checkpoints
            .iter()
            .map(|c| {
                format!(
                    "{:.1} s: start {:.4} m, robot {:.4} m, yaw {:.4} rad",
                    c.t_secs,
                    c.start_position_error_m,
                    c.robot_position_error_m,
                    c.start_yaw_error_rad
                )
            })
            .collect();
        format!(
            "{}; {} from seed {}: medians {}; odometry drift {:.4} m; \
             NEES average in [{:.2}, {:.2}] for {:.1} % of {} steps after {} s ({:.1} % below, {:.1} % above, mean {:.2}); \
             estimator step {:.1} us median; {:.2} s wall",
            report.outcome(),
            report.scenario,
            report.seed.unwrap_or_default(),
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

    fn record(metrics: &MultilaterationMetrics) -> anyhow::Result<Value> {
        let mut value = without_keys(
            serde_json::to_value(metrics).context("cannot serialise the metrics")?,
            &WALL_CLOCK,
        );
        let series = NeesSeries {
            nees: metrics
                .nees
                .iter()
                .map(|v| v.is_finite().then_some(*v))
                .collect(),
            nees_t_secs: metrics.nees_t_secs.clone(),
        };
        if let (Value::Object(map), Value::Object(extra)) =
            (&mut value, serde_json::to_value(series)?)
        {
            map.extend(extra);
        }
        Ok(value)
    }

    fn from_record(record: Value) -> anyhow::Result<MultilaterationMetrics> {
        let series: NeesSeries = serde_json::from_value(record.clone())?;
        let mut metrics: MultilaterationMetrics =
            serde_json::from_value(with_zero_keys(record, &WALL_CLOCK))?;
        metrics.nees = series
            .nees
            .into_iter()
            .map(|v| v.unwrap_or(f64::NAN))
            .collect();
        metrics.nees_t_secs = series.nees_t_secs;
        Ok(metrics)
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
            "--estimator",
            "time-aware",
        ])
        .unwrap();
        let Command::Multilateration(args) = cli.command else {
            panic!("not multilateration")
        };
        let run = &args.run;
        assert_eq!(
            (run.sweep.seed, run.sweep.runs, run.sweep.duration),
            (Some(3), 50, Some(10.0))
        );
        assert_eq!(
            run.estimator.estimator,
            Some(worldmodel::EstimatorKind::TimeAware)
        );
        assert!(
            run.scenario
                .path(<super::MultilaterationApp as crate::Application>::DEFAULT_SCENARIO)
                .ends_with("assets/multilateration.toml")
        );
        assert!(Cli::try_parse_from(["scenarios", "multilateration", "--runs", "0"]).is_err());
    }
}
