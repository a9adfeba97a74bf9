//! The bag options of the commands, each a struct flattened into a command's options.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Args;
use worldmodel::{EstimatorKind, Model};

use super::map::BagMap;
use super::read::read_bag;
use super::write::{write_estimates_bag, write_log_bag};
use crate::offline::{ReplaySettings, SensorLog, replay};

/// `--bag` / `--map` of `replay` and `calibrate`.
#[derive(Debug, Clone, Default, Args)]
#[command(next_help_heading = "ROS 2 bags")]
pub struct BagReadArgs {
    /// Read this ROS 2 bag (MCAP, CDR messages) instead of a CSV log.
    #[arg(long, value_name = "RUN.mcap", conflicts_with = "log")]
    pub bag: Option<PathBuf>,

    /// What the bag's topics mean (system, sensor, frame ids; see the README). Without it
    /// topics are taken as `/<system>/<sensor>`, `/truth/tf`, `/model/changes`.
    #[arg(long, value_name = "MAP.toml", requires = "bag")]
    pub map: Option<PathBuf>,
}

impl BagReadArgs {
    /// The bag's rows, when `--bag` is given (unknown topics and warnings on stderr).
    ///
    /// # Errors
    /// The map or the bag cannot be read, or a message is malformed (every one listed).
    pub fn read(&self, model: &Model) -> anyhow::Result<Option<SensorLog>> {
        let Some(path) = &self.bag else {
            return Ok(None);
        };
        let map = match &self.map {
            Some(m) => BagMap::read(m)?,
            None => BagMap::default(),
        };
        let bag = read_bag(path, &map, model)?;
        for (topic, schema) in &bag.unknown_topics {
            eprintln!(
                "note: {}: topic `{topic}` ({schema}) is not mapped: skipped",
                path.display()
            );
        }
        for w in &bag.warnings {
            eprintln!("warning: {}: {w}", path.display());
        }
        Ok(Some(bag.log))
    }

    /// The input: the bag if given, else the CSV log at `log`.
    ///
    /// # Errors
    /// See [`Self::read`]; no input at all.
    pub fn log_or_bag(&self, log: Option<&Path>, model: &Model) -> anyhow::Result<SensorLog> {
        if let Some(bag) = self.read(model)? {
            return Ok(bag);
        }
        let log = log.context("give --log LOG.csv or --bag RUN.mcap")?;
        Ok(SensorLog::read(log, model)?)
    }
}

/// `--out-mcap` of `replay`, `handover` and `multilateration`.
#[derive(Debug, Clone, Default, Args)]
#[command(next_help_heading = "ROS 2 bags")]
pub struct BagWriteArgs {
    /// Write each view's estimates as TF (`/<system>/tf`), with covariances where the
    /// estimator has them, and the truth (`/truth/tf`) to this MCAP file.
    #[arg(long, value_name = "ESTIMATES.mcap")]
    pub out_mcap: Option<PathBuf>,
}

impl BagWriteArgs {
    /// Replays `log` on `model` (every view, `estimator` if given) and writes the estimates
    /// to `path`.
    ///
    /// # Errors
    /// The replay fails or the file cannot be written.
    pub fn write_estimates(
        path: &Path,
        model: Model,
        log: &SensorLog,
        estimator: Option<EstimatorKind>,
    ) -> anyhow::Result<()> {
        let settings = ReplaySettings {
            system: None,
            estimator,
            out_period_secs: 0.02,
        };
        let mut csv = Vec::new();
        replay(model, log, &settings, Some(&mut csv))?;
        let text = String::from_utf8(csv).context("estimates are not text")?;
        write_estimates_bag(&text, log, path)
    }
}

/// `--record-bag` and `--out-mcap` of `handover` and `multilateration`.
#[derive(Debug, Clone, Default, Args)]
#[command(next_help_heading = "ROS 2 bags")]
pub struct BagRecordArgs {
    /// Write the run's samples, raw laser scans (`LaserScan`), truth and topology changes
    /// as a ROS 2 bag (MCAP) to this file (topics `/<system>/<sensor>`; it replays without
    /// a map). With --runs N > 1 one
    /// file per run, as --record-log.
    #[arg(long, value_name = "RUN.mcap")]
    pub record_bag: Option<PathBuf>,

    /// The bag (and the --record-log beside it) carries the pole detections as
    /// `PointStamped` in place of the raw laser scans: its replay then equals the live run
    /// bit for bit (the replay's own detection on the scans searches around the view's
    /// estimate, the live one around the application's track).
    #[arg(long, requires = "record_bag")]
    pub bag_detections: bool,

    /// `--out-mcap`.
    #[command(flatten)]
    pub write: BagWriteArgs,
}

impl BagRecordArgs {
    /// Whether a bag is wanted.
    pub fn is_enabled(&self) -> bool {
        self.record_bag.is_some() || self.write.out_mcap.is_some()
    }

    /// Whether the run's log records the raw laser scans (`--record-bag` without
    /// `--bag-detections`).
    pub fn records_scans(&self) -> bool {
        self.record_bag.is_some() && !self.bag_detections
    }

    /// Where run `run_index` of `runs` records its CSV log: `log` (the run's
    /// `--record-log`) if given, else, when a bag is wanted, a file beside it (removed after).
    fn log_path(&self, log: Option<PathBuf>, run_index: u64, runs: u64) -> Option<PathBuf> {
        log.or_else(|| {
            let bag = self.record_bag.as_ref().or(self.write.out_mcap.as_ref())?;
            let bag = crate::save_path_for_run(bag, run_index, runs);
            Some(bag.with_extension("log-tmp.csv"))
        })
    }

    /// Runs `run` (one run of a batch) with the CSV log it should write — the user's
    /// `--record-log`, else, when a bag is wanted, a temporary file beside the bag — then
    /// writes the bags from that log ([`Self::finish_run`]).
    ///
    /// # Errors
    /// The run's, or the bags'.
    pub fn around_run<M>(
        &self,
        run: &crate::OneRun<'_>,
        body: impl FnOnce(Option<&Path>) -> anyhow::Result<M>,
    ) -> anyhow::Result<M> {
        let keep = run.record_log.is_some();
        let log = self.log_path(run.record_log.clone(), run.run_index, run.runs);
        let metrics = body(log.as_deref())?;
        if let Some(log) = &log {
            self.finish_run(
                run.scenario,
                log,
                keep,
                run.estimator,
                run.run_index,
                run.runs,
            )?;
        }
        Ok(metrics)
    }

    /// After run `run_index`: the bags from its CSV log at `log` (the temporary one removed
    /// unless `keep`), with the estimates replayed on `estimator` (the run's), which gives
    /// the live run's estimates (the replay equals the run bit for bit).
    ///
    /// # Errors
    /// The log cannot be read or a bag written.
    fn finish_run(
        &self,
        scenario: &Path,
        log: &Path,
        keep: bool,
        estimator: Option<EstimatorKind>,
        run_index: u64,
        runs: u64,
    ) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        let (_, model) = crate::offline::read_model(scenario)?;
        let result = (|| {
            let sensor_log = SensorLog::read(log, &model)?;
            if let Some(bag) = &self.record_bag {
                write_log_bag(
                    &sensor_log,
                    &model,
                    &crate::save_path_for_run(bag, run_index, runs),
                )?;
            }
            if let Some(out) = &self.write.out_mcap {
                BagWriteArgs::write_estimates(
                    &crate::save_path_for_run(out, run_index, runs),
                    model.clone(),
                    &sensor_log,
                    estimator,
                )?;
            }
            anyhow::Ok(())
        })();
        if !keep {
            let _ = std::fs::remove_file(log);
        }
        result
    }
}
