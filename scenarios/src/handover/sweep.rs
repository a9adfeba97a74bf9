//! `scenarios handover`: the handover as a batch [`Application`] (the shared run options, the
//! report, `--jsonl`), in one process or, with `--distributed`, every role its own process.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context as _;
use serde::Serialize;
use serde_json::Value;

use crate::batch::{Application, BatchReport, Checked, OneRun, with_zero_keys, without_keys};
use crate::{BagRecordArgs, DistributedArgs, HandoverOptions, RunArgs, RunMetrics};

/// The wall-clock fields of [`RunMetrics`], left out of a `--jsonl` record.
const WALL_CLOCK: [&str; 3] = ["wall_secs", "real_time_factor", "transport"];

/// The handover as a batch of runs; `distributed`: every role its own process
/// (`--distributed`, one seed after the other).
#[derive(Debug, Clone, Default)]
pub struct HandoverApp {
    /// `Some` for `--distributed`: how its roles go.
    pub distributed: Option<DistributedArgs>,
    /// `--record-bag` / `--out-mcap`.
    pub bag: BagRecordArgs,
}

/// What `--json` adds over the runs of the handover.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HandoverSummary {
    /// How many runs ended with each `failure_reason`.
    pub failure_reasons: BTreeMap<String, usize>,
}

/// `--json` of the handover: one run or many.
pub type MultiRunMetrics = BatchReport<RunMetrics, HandoverSummary>;

impl HandoverApp {
    /// The options of one run.
    fn options(run: &OneRun<'_>) -> HandoverOptions {
        HandoverOptions {
            scenario: run.scenario.to_path_buf(),
            seed: Some(run.seed),
            duration_secs: run.duration_secs,
            estimator: run.estimator,
        }
    }
}

impl Application for HandoverApp {
    type Metrics = RunMetrics;
    type Summary = HandoverSummary;
    const NAME: &'static str = "handover";
    const DEFAULT_SCENARIO: &'static str = crate::DEFAULT_HANDOVER_SCENARIO;

    fn check(&self, scenario: &Path, args: &RunArgs) -> anyhow::Result<Checked> {
        #[cfg(not(feature = "zenoh"))]
        anyhow::ensure!(
            self.distributed.is_none(),
            "--distributed needs the `zenoh` feature (a build without it runs in one process)"
        );
        let loaded = super::Scenario::load(&HandoverOptions {
            scenario: scenario.to_path_buf(),
            seed: None,
            duration_secs: args.sweep.duration,
            estimator: args.estimator.estimator,
        })?;
        loaded.world(args.estimator.estimator)?;
        Ok(Checked {
            seed: loaded.sim_config.seed,
            duration_secs: args.sweep.duration.unwrap_or(loaded.app.duration_secs),
        })
    }

    fn run(&self, run: &OneRun<'_>) -> anyhow::Result<RunMetrics> {
        if let Some(distributed) = &self.distributed {
            return run_distributed(distributed, run);
        }
        let mut recorder =
            run.recording
                .recorder(run.name, Some(run.seed), run.run_index, run.runs)?;
        // A bag is written from the run's CSV log.
        self.bag.around_run(run, |log| {
            let metrics = super::run_handover_recorded(
                &Self::options(run),
                &mut recorder,
                log,
                self.bag.records_scans(),
            )?;
            recorder.finish().context("cannot finish the recording")?;
            Ok(metrics)
        })
    }

    fn parallel(&self) -> bool {
        self.distributed.is_none()
    }

    fn success(metrics: &RunMetrics) -> bool {
        metrics.success
    }

    fn line(metrics: &RunMetrics) -> String {
        format!(
            "{} seed {}: {}{} (handover {}, baton on floor at end: {}), {:.1} s simulated in {:.2} s ({:.0}x real time)",
            metrics.scenario,
            metrics.seed,
            if metrics.success { "success" } else { "FAILED" },
            metrics
                .failure_reason
                .as_ref()
                .map_or_else(String::new, |r| format!(" [{r}]")),
            if metrics.handover_success {
                "done"
            } else {
                "not done"
            },
            metrics.baton_on_floor_at_end,
            metrics.sim_secs,
            metrics.wall_secs,
            metrics.real_time_factor,
        )
    }

    fn summary(runs: &[RunMetrics], _wall_secs: f64) -> Option<HandoverSummary> {
        let mut failure_reasons = BTreeMap::new();
        for reason in runs.iter().filter_map(|r| r.failure_reason.as_ref()) {
            *failure_reasons.entry(reason.clone()).or_insert(0) += 1;
        }
        Some(HandoverSummary { failure_reasons })
    }

    fn summary_line(report: &MultiRunMetrics) -> String {
        report.outcome()
    }

    fn record(metrics: &RunMetrics) -> anyhow::Result<Value> {
        let value = serde_json::to_value(metrics).context("cannot serialise the metrics")?;
        Ok(without_keys(value, &WALL_CLOCK))
    }

    fn from_record(record: Value) -> anyhow::Result<RunMetrics> {
        let value = with_zero_keys(record, &WALL_CLOCK[..2]);
        Ok(serde_json::from_value(value)?)
    }
}

/// One distributed handover of `run`'s seed (every role a child process over Zenoh).
#[cfg(feature = "zenoh")]
fn run_distributed(args: &DistributedArgs, run: &OneRun<'_>) -> anyhow::Result<RunMetrics> {
    let settings = args.settings(None);
    // Free-running at speed K takes duration / K of wall time; lock-step as long as it takes.
    let duration = run.duration_secs.unwrap_or(120.0);
    let wall = if settings.lockstep {
        600.0
    } else {
        duration / settings.speed + 60.0
    };
    let kill = args.kill.clone().map(|k| crate::Kill {
        restart_after_secs: args.restart_after,
        ..k
    });
    let distributed = crate::DistributedRun {
        settings,
        program: None,
        wall_timeout: std::time::Duration::from_secs_f64(wall),
        kill,
        save: run
            .recording
            .save
            .as_deref()
            .map(|path| crate::save_path_for_run(path, run.run_index, run.runs)),
    };
    crate::run_distributed(&HandoverApp::options(run), &distributed)
}

/// Without the `zenoh` feature there is no distributed run.
#[cfg(not(feature = "zenoh"))]
fn run_distributed(_args: &DistributedArgs, _run: &OneRun<'_>) -> anyhow::Result<RunMetrics> {
    anyhow::bail!(
        "--distributed needs the `zenoh` feature (a build without it runs in one process)"
    )
}
