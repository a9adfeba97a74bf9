//! `scenarios calibrate`: the model's constant parameters estimated from a sensor log
//! ([`worldmodel::calibrate`]), reported, and written back into the scenario file
//! (`--write-model`, every other line of the file kept as it was).

use std::path::PathBuf;

use anyhow::Context as _;
use clap::Args;
use serde::Serialize;
use worldmodel::{
    Calibration, CalibrationOptions, Model, ParameterSpec, Pose, RelationKind, Sample, TruthPose,
};

use super::command::model_and_log;
use super::log::{LogRecord, SensorLog};
use crate::batch::write_json;
use crate::run_options::ScenarioArgs;

/// Options of `scenarios calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// The sensor log (CSV, see the README), found as --scenario is; or `--bag`.
    #[arg(long, value_name = "LOG.csv", required_unless_present = "bag")]
    pub log: Option<PathBuf>,

    /// A parameter to estimate: `A->B` or `A->B:DOFS` (a Static Connection's transform or a
    /// Placement; DOFS e.g. `xyz`, `rpy`, `x,y,yaw`), or `FRAME[:DOFS]` (a frame's fixed
    /// position, e.g. a sender). Repeat for several.
    #[arg(long = "param", value_name = "NAME", required = true)]
    pub params: Vec<String>,

    /// Ignore the log's truth rows (the motion then comes from the robot's own sensors, with
    /// the placements on the way estimated jointly).
    #[arg(long)]
    pub no_truth: bool,

    /// Write the figures (estimates, standard deviations, residual RMS, warnings) as JSON.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,

    /// Write the scenario file with the calibrated values to this path (the rest unchanged).
    #[arg(long, value_name = "PATH.toml")]
    pub write_model: Option<PathBuf>,

    /// `--scenario`: the model file (only its `[model]` table is read); default: the one the
    /// log names (`# scenario: PATH`, written by `--record-log`).
    #[command(flatten)]
    pub scenario: ScenarioArgs,

    /// `--bag` / `--map`: a ROS 2 bag instead of the CSV log.
    #[command(flatten)]
    pub bag: crate::BagReadArgs,
}

/// The figures of `calibrate --json`.
#[derive(Debug, Clone, Serialize)]
pub struct CalibrationReport {
    /// The log file.
    pub log: String,
    /// Rows of the log after its first topology change (not used).
    pub rows_after_topology_change: usize,
    /// The calibration.
    #[serde(flatten)]
    pub calibration: Calibration,
    /// Wall-clock time of the calibration, seconds.
    pub wall_secs: f64,
}

/// The samples and truth poses of a log, up to its first topology change (the calibration
/// works on one topology), and how many rows were left out after it.
pub fn calibration_data(log: &SensorLog, model: &Model) -> (Vec<Sample>, Vec<TruthPose>, usize) {
    let mut samples = Vec::new();
    let mut truth = Vec::new();
    for (k, entry) in log.entries.iter().enumerate() {
        match &entry.record {
            LogRecord::Sample { sample, .. } => samples.push(sample.clone()),
            // Scans give samples only through a view's expectation: not calibrated on
            // (see `unused_scans`).
            LogRecord::Scan { .. } => {}
            LogRecord::Truth { from, to, pose } => {
                if let (Ok(from), Ok(to)) = (model.frame(from), model.frame(to)) {
                    truth.push(TruthPose {
                        t_secs: entry.t_secs,
                        from,
                        to,
                        pose: *pose,
                    });
                }
            }
            LogRecord::Remove { .. } | LogRecord::Add { .. } => {
                return (samples, truth, log.entries.len() - k);
            }
        }
    }
    (samples, truth, 0)
}

/// The warning for a log's raw laser scans, which the calibration does not use: per
/// receiving system and sensor, how many, and its topic in a bag of ours. A pole detection
/// needs a view's expectation of the pole (the replay runs it), which a calibration of the
/// model's constants, before any estimate, does not have; record the detections instead
/// (`--bag-detections`, or the CSV `--record-log` of a run without `--record-bag`).
pub fn unused_scans(log: &SensorLog) -> Vec<String> {
    let mut count: std::collections::BTreeMap<(&str, &str), usize> = Default::default();
    for entry in &log.entries {
        if let LogRecord::Scan { scan, .. } = &entry.record {
            *count.entry((&scan.receiver, &scan.sensor)).or_default() += 1;
        }
    }
    count
        .into_iter()
        .map(|((system, sensor), n)| {
            format!(
                "{n} laser scans of sensor `{sensor}` (system `{system}`, topic `{}`) \
                 not used: a pole detection needs a view's expectation; record the detections \
                 (--bag-detections) to calibrate on them",
                crate::bag::sensor_topic(system, sensor)
            )
        })
        .collect()
}

/// Calibrates `params` of `model` from `log`.
pub fn calibrate_log(
    model: &Model,
    log: &SensorLog,
    params: &[String],
    use_truth: bool,
) -> anyhow::Result<CalibrationReport> {
    let wall = std::time::Instant::now();
    let specs = params
        .iter()
        .map(|p| ParameterSpec::parse(model, p))
        .collect::<Result<Vec<_>, _>>()?;
    let (samples, truth, after) = calibration_data(log, model);
    let options = CalibrationOptions {
        use_truth,
        ..CalibrationOptions::default()
    };
    let unused = unused_scans(log);
    let mut calibration = worldmodel::calibrate(model, &specs, &samples, &truth, &options)
        .map_err(|e| {
            let e = anyhow::Error::from(e);
            if unused.is_empty() {
                e
            } else {
                e.context(unused.join("; "))
            }
        })?;
    calibration.warnings.extend(unused);
    if after > 0 {
        calibration.warnings.push(format!(
            "the log changes the topology: the {after} rows from the first change on are not used"
        ));
    }
    Ok(CalibrationReport {
        log: log.file.clone(),
        rows_after_topology_change: after,
        calibration,
        wall_secs: wall.elapsed().as_secs_f64(),
    })
}

/// `{ translation = [x, y, z], rpy = [r, p, y] }` as a TOML inline table.
fn pose_table(pose: &Pose) -> toml_edit::InlineTable {
    let t = pose.translation.vector;
    let (r, p, y) = pose.rotation.euler_angles();
    let mut table = toml_edit::InlineTable::new();
    table.insert(
        "translation",
        toml_edit::Value::Array(toml_edit::Array::from_iter([t.x, t.y, t.z])),
    );
    table.insert(
        "rpy",
        toml_edit::Value::Array(toml_edit::Array::from_iter([r, p, y])),
    );
    table
}

/// The scenario text `text` with each calibrated relation's `transform` (Static) or `prior`
/// (Placement) replaced in its `[[model.relations]]` entry; comments and other tables kept.
pub fn write_calibrated_model(
    text: &str,
    file: &str,
    model: &Model,
    calibration: &Calibration,
) -> anyhow::Result<String> {
    let mut doc: toml_edit::DocumentMut = text
        .parse()
        .with_context(|| format!("{file} is not valid TOML"))?;
    let relations = doc
        .get_mut("model")
        .and_then(|m| m.get_mut("relations"))
        .and_then(|r| r.as_array_of_tables_mut())
        .with_context(|| format!("{file} has no [[model.relations]]"))?;
    for (id, kind) in &calibration.calibrated {
        let r = model
            .relation(*id)
            .context("a calibrated relation is not in the model")?;
        let (from, to) = (model.frame_name(r.from), model.frame_name(r.to));
        let entry = relations
            .iter_mut()
            .find(|t| {
                t.get("from").and_then(|v| v.as_str()) == Some(from)
                    && t.get("to").and_then(|v| v.as_str()) == Some(to)
            })
            .with_context(|| format!("{file}: no [[model.relations]] entry {from} -> {to}"))?;
        let (key, pose) = match kind {
            RelationKind::Static { transform } => ("transform", transform),
            RelationKind::Placement {
                prior: Some(prior), ..
            } => ("prior", prior),
            _ => continue,
        };
        entry.insert(
            key,
            toml_edit::Item::Value(toml_edit::Value::InlineTable(pose_table(pose))),
        );
    }
    Ok(doc.to_string())
}

fn summary(report: &CalibrationReport) -> String {
    let c = &report.calibration;
    let mut text = format!(
        "calibrated from {} samples of {} ({} outside the trajectory's span) in {:.3} s, {} iterations; motion from {}",
        c.samples_used,
        report.log,
        c.samples_skipped,
        report.wall_secs,
        c.iterations,
        if c.uses_truth {
            "the log's ground truth"
        } else {
            "the robot's own sensors, placements estimated jointly"
        }
    );
    for p in c.parameters.iter().chain(&c.jointly_estimated) {
        text.push_str(&format!(
            "\n  {}: {:.6} (model {:.6}) {}",
            p.name,
            p.estimate,
            p.initial,
            match p.std {
                Some(s) => format!("± {s:.6}"),
                None => "NOT OBSERVABLE".to_string(),
            }
        ));
    }
    text.push_str(&format!(
        "\n  whitened residual RMS {:.4} before, {:.4} after",
        c.rms_before, c.rms_after
    ));
    for s in &c.sensors {
        text.push_str(&format!(
            "\n  {}: {} samples, RMS {:.6} before, {:.6} after",
            s.sensor, s.samples, s.rms_before, s.rms_after
        ));
    }
    for p in &c.paths {
        text.push_str(&format!("\n  path {p}"));
    }
    for w in &c.warnings {
        text.push_str(&format!("\n  warning: {w}"));
    }
    text
}

/// Runs `scenarios calibrate`; `Ok(false)` when a parameter was not observable.
pub fn run_calibrate_command(args: &CalibrateArgs) -> anyhow::Result<bool> {
    let (scenario, text, model, log) =
        model_and_log(&args.scenario, args.log.as_deref(), &args.bag)?;
    let report = {
        // The least squares run inside worldmodel: the bar shows the time it takes.
        let _spinner = crate::progress::Spinner::new("calibrate");
        calibrate_log(&model, &log, &args.params, !args.no_truth)?
    };
    println!("{}", summary(&report));
    for w in &report.calibration.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    if let Some(path) = &args.write_model {
        let written = write_calibrated_model(
            &text,
            &scenario.display().to_string(),
            &model,
            &report.calibration,
        )?;
        // It must load: the same check as any scenario file.
        worldmodel::parse_model(&written, &path.display().to_string())?;
        std::fs::write(path, written)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(report.calibration.parameters.iter().all(|p| p.observable))
}
