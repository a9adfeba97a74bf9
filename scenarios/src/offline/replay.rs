//! Replay: one or every view's estimator run over a sensor log recorded elsewhere (a live
//! run's `--record-log`, a real robot, another program). Only the `[model]` table is used.
//!
//! The log's rows are applied in file order, as the application applied them: `sample`
//! rows one by one, runs of `batch` rows of one time and system together, topology changes
//! as they come. At each `truth` row every evaluated view's estimate of `from → to` is
//! compared with it (position error), as a live run compares at its control ticks: the
//! figures of a recorded run replayed with its own estimator are the live run's, bit for bit.

use std::collections::BTreeMap;
use std::io::Write;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};
use worldmodel::{Error as ModelError, EstimatorKind, FrameId, Sample, World};

use super::log::{LogEntry, LogRecord, SensorLog};
use crate::{CHECKPOINT_SECS, ErrorAccumulator, ErrorsByView, Recorder, entity_path};

/// What to replay: whose view and which estimator.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReplaySettings {
    /// Only this system's view (its samples alone are fed); `None`: every view.
    pub system: Option<String>,
    /// Run this estimator instead of the model's choice (for the views replayed).
    pub estimator: Option<EstimatorKind>,
    /// Write estimates at most this often when the log has no truth rows, seconds
    /// (with truth rows: at each of them).
    pub out_period_secs: f64,
}

/// The errors of each view's estimate of each frame at one checkpoint, metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayCheckpoint {
    /// The time of the truth rows it was taken at (the first at or after the checkpoint).
    pub t_secs: f64,
    /// Position error per view, then per frame, metres (the latest at `t_secs`).
    pub errors: BTreeMap<String, BTreeMap<String, f64>>,
}

/// The figures of one replay (`--json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayMetrics {
    /// The log file.
    pub log: String,
    /// The estimator of each replayed view.
    pub estimators: BTreeMap<String, String>,
    /// Rows applied.
    pub rows: usize,
    /// Samples given to the views.
    pub samples: usize,
    /// Samples a view refused as stale (older than its sensor's latest; a live run drops
    /// them the same way).
    pub stale_samples: usize,
    /// Time of the first and last row, seconds.
    pub t_first_secs: f64,
    /// Time of the last row, seconds.
    pub t_last_secs: f64,
    /// Position error of each view's estimate of each frame with truth rows (mean, max,
    /// count), as a live run's `errors`.
    pub errors: ErrorsByView,
    /// The errors at [`CHECKPOINT_SECS`] within the log.
    pub checkpoints: Vec<ReplayCheckpoint>,
    /// Wall-clock time of the replay, seconds.
    pub wall_secs: f64,
    /// `samples / wall_secs`.
    pub samples_per_sec: f64,
    /// Whether every replayed view answered at least one frame of the log's truth rows and
    /// every error is finite (a log without truth rows: true).
    #[serde(default)]
    pub success: bool,
}

/// Gives `samples` to `system`'s view at once; if some arrived late and out of order, one by
/// one, dropping the stale ones (as the multilateration application does). Returns how
/// many were stale.
fn push_batch(world: &mut World, system: &str, samples: Vec<Sample>) -> worldmodel::Result<usize> {
    match world.push_samples(system, &samples) {
        Ok(()) => Ok(0),
        Err(ModelError::StaleSample { .. }) => {
            let mut stale = 0;
            for sample in samples {
                match world.push_sample(system, sample) {
                    Ok(()) => {}
                    Err(ModelError::StaleSample { .. }) => stale += 1,
                    Err(e) => return Err(e),
                }
            }
            Ok(stale)
        }
        Err(e) => Err(e),
    }
}

/// Where the estimates go (`--out`): one row per view, frame and time.
struct EstimateWriter<'a> {
    out: &'a mut dyn Write,
    root: FrameId,
    last_secs: f64,
}

impl EstimateWriter<'_> {
    fn header(&mut self, world: &World) -> anyhow::Result<()> {
        writeln!(
            self.out,
            "# estimates of every frame in `{}`: t_secs,system,frame,x,y,z,qx,qy,qz,qw[,36 covariance values, row-major, right perturbation [dt; dtheta]]",
            world.model().frame_name(self.root)
        )?;
        Ok(())
    }

    fn write(&mut self, world: &World, views: &[String], t_secs: f64) -> anyhow::Result<()> {
        use std::fmt::Write as _;
        self.last_secs = t_secs;
        let model = world.model();
        let mut line = String::new();
        for system in views {
            let view = world.view(system)?;
            for f in 0..model.frame_count() {
                let frame = FrameId(f as u32);
                if frame == self.root {
                    continue;
                }
                let (pose, covariance) = match view.pose_with_covariance(model, self.root, frame) {
                    Ok((p, c)) => (p, Some(c)),
                    Err(_) => match view.pose(model, self.root, frame) {
                        Ok(p) => (p, None),
                        Err(_) => continue,
                    },
                };
                line.clear();
                let t = pose.translation.vector;
                let q = pose.rotation.coords;
                let _ = write!(
                    line,
                    "{t_secs},{system},{},{},{},{},{},{},{},{}",
                    model.frame_name(frame),
                    t.x,
                    t.y,
                    t.z,
                    q[0],
                    q[1],
                    q[2],
                    q[3]
                );
                if let Some(c) = covariance {
                    for i in 0..6 {
                        for j in 0..6 {
                            let _ = write!(line, ",{}", c[(i, j)]);
                        }
                    }
                }
                writeln!(self.out, "{line}")?;
            }
        }
        Ok(())
    }
}

/// Adds a checkpoint at the truth time `tt_secs` (with the latest errors) for each of
/// [`CHECKPOINT_SECS`] reached by then and not yet taken.
fn checkpoints_up_to(
    tt_secs: f64,
    latest: &BTreeMap<String, BTreeMap<String, f64>>,
    checkpoints: &mut Vec<ReplayCheckpoint>,
) {
    while CHECKPOINT_SECS
        .get(checkpoints.len())
        .is_some_and(|c| *c <= tt_secs + 1e-9)
    {
        checkpoints.push(ReplayCheckpoint {
            t_secs: tt_secs,
            errors: latest.clone(),
        });
    }
}

/// Logs every view's estimate of every frame (in the model's first frame) at `t_secs`.
fn record_views(recorder: &mut Recorder, world: &World, views: &[String], t_secs: f64) {
    if !recorder.is_enabled() {
        return;
    }
    recorder.set_time_secs(t_secs);
    let model = world.model();
    let root = FrameId(0);
    for system in views {
        let Ok(view) = world.view(system) else {
            continue;
        };
        for f in 1..model.frame_count() {
            let frame = FrameId(f as u32);
            if let Ok(pose) = view.pose(model, root, frame) {
                let path = entity_path(&["views", system, model.frame_name(frame)]);
                recorder.log_axes(&path, &pose, 0.2);
            }
        }
    }
}

/// Replays `log` over a world built from `model`; writes the estimates to `out` when given.
/// Fails on a row the model refuses (naming the log's file and line), not on stale samples.
pub fn replay(
    model: worldmodel::Model,
    log: &SensorLog,
    settings: &ReplaySettings,
    out: Option<&mut dyn Write>,
) -> anyhow::Result<ReplayMetrics> {
    replay_recorded(model, log, settings, out, &mut Recorder::disabled())
}

/// [`replay`], also logging to `recorder` (`--save`): each view's estimate of every frame
/// as axes under `views/<system>/<frame>` (the pose in the model's first frame), the log's
/// truth under `truth/<frame>` and each view's position error under
/// `errors/<system>/<frame>` — at each truth row, else at most every `out_period_secs`.
pub fn replay_recorded(
    model: worldmodel::Model,
    log: &SensorLog,
    settings: &ReplaySettings,
    out: Option<&mut dyn Write>,
    recorder: &mut Recorder,
) -> anyhow::Result<ReplayMetrics> {
    let wall = std::time::Instant::now();
    let mut world = World::from_model(model);
    let views: Vec<String> = match &settings.system {
        Some(system) => {
            world
                .view(system)
                .with_context(|| format!("--system {system}"))?;
            vec![system.clone()]
        }
        None => world.model().systems().to_vec(),
    };
    if let Some(kind) = settings.estimator {
        for system in &views {
            world.set_estimator(system, kind)?;
        }
    }
    let estimators = views
        .iter()
        .filter_map(|s| {
            Some((
                s.clone(),
                world.view(s).ok()?.estimator_kind().name().to_string(),
            ))
        })
        .collect();
    let mut writer = out.map(|out| EstimateWriter {
        out,
        root: FrameId(0),
        last_secs: f64::NEG_INFINITY,
    });
    if let Some(w) = &mut writer {
        w.header(&world)?;
    }
    let has_truth = log.has_truth();
    let fed = |system: &str| views.iter().any(|v| v == system);
    let at = |entry: &LogEntry| format!("{}:{}", log.file, entry.line);

    let mut errors = ErrorAccumulator::new();
    let mut latest: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    let mut checkpoints = Vec::new();
    // The time of the truth rows last evaluated, not yet checked against the checkpoints.
    let mut truth_secs: Option<f64> = None;
    let (mut samples, mut stale) = (0usize, 0usize);
    let mut last_recorded_secs = f64::NEG_INFINITY;

    let entries = &log.entries;
    let mut truth_frames = std::collections::BTreeSet::new();
    let bar = crate::progress::Progress::new("replay", entries.len() as u64, "rows");
    let mut i = 0;
    while i < entries.len() {
        bar.set_position(i as u64);
        let entry = &entries[i];
        let t = entry.t_secs;
        let is_truth = matches!(entry.record, LogRecord::Truth { .. });
        if let Some(tt) = truth_secs
            && (!is_truth || t != tt)
        {
            checkpoints_up_to(tt, &latest, &mut checkpoints);
            if let Some(w) = &mut writer {
                w.write(&world, &views, tt)?;
            }
            record_views(recorder, &world, &views, tt);
            truth_secs = None;
        }
        match &entry.record {
            LogRecord::Sample {
                system,
                sample,
                batch: false,
            } => {
                i += 1;
                if !fed(system) {
                    continue;
                }
                samples += 1;
                match world.push_sample(system, sample.clone()) {
                    Ok(()) => {}
                    Err(ModelError::StaleSample { .. }) => stale += 1,
                    Err(e) => return Err(e).with_context(|| at(entry)),
                }
            }
            LogRecord::Sample {
                system,
                batch: true,
                ..
            } => {
                // The run of batch rows of this time and system.
                let mut batch = Vec::new();
                while let Some(LogEntry {
                    t_secs,
                    record:
                        LogRecord::Sample {
                            system: s,
                            sample,
                            batch: true,
                        },
                    ..
                }) = entries.get(i)
                {
                    if t_secs.to_bits() != t.to_bits() || s != system {
                        break;
                    }
                    batch.push(sample.clone());
                    i += 1;
                }
                if !fed(system) {
                    continue;
                }
                samples += batch.len();
                stale += push_batch(&mut world, system, batch).with_context(|| at(entry))?;
            }
            LogRecord::Scan {
                scan,
                diameter_m,
                detection,
            } => {
                i += 1;
                let system = scan.receiver.as_str();
                if !fed(system) {
                    continue;
                }
                let sample = worldmodel::pole_sample(
                    &world,
                    system,
                    &scan.sensor,
                    scan,
                    *diameter_m,
                    detection,
                )
                .with_context(|| at(entry))?;
                if let Some(sample) = sample {
                    samples += 1;
                    stale +=
                        push_batch(&mut world, system, vec![sample]).with_context(|| at(entry))?;
                }
            }
            LogRecord::Truth { from, to, pose } => {
                i += 1;
                truth_frames.insert(to.clone());
                let (a, b) = (world.model().frame(from)?, world.model().frame(to)?);
                if recorder.is_enabled() {
                    recorder.set_time_secs(t);
                    recorder.log_axes(&entity_path(&["truth", to]), pose, 0.3);
                }
                for system in &views {
                    let view = world.view(system)?;
                    if let Ok(estimate) = view.pose(world.model(), a, b) {
                        let error = (estimate.translation.vector - pose.translation.vector).norm();
                        if recorder.is_enabled() {
                            recorder.log_scalar(&entity_path(&["errors", system, to]), error);
                        }
                        errors.add(system, to, error);
                        latest
                            .entry(system.clone())
                            .or_default()
                            .insert(to.clone(), error);
                    }
                }
                truth_secs = Some(t);
            }
            LogRecord::Remove { from, to } => {
                i += 1;
                world.remove_relation(from, to).with_context(|| at(entry))?;
            }
            LogRecord::Add { from, to, kind } => {
                i += 1;
                world
                    .add_relation(from, to, kind.clone())
                    .with_context(|| at(entry))?;
            }
        }
        if !has_truth
            && let Some(w) = &mut writer
            && entries.get(i).is_none_or(|next| next.t_secs != t)
            && t >= w.last_secs + settings.out_period_secs
        {
            w.write(&world, &views, t)?;
        }
        if !has_truth
            && recorder.is_enabled()
            && entries.get(i).is_none_or(|next| next.t_secs != t)
            && t >= last_recorded_secs + settings.out_period_secs
        {
            last_recorded_secs = t;
            record_views(recorder, &world, &views, t);
        }
    }
    if let Some(tt) = truth_secs {
        checkpoints_up_to(tt, &latest, &mut checkpoints);
        if let Some(w) = &mut writer {
            w.write(&world, &views, tt)?;
        }
        record_views(recorder, &world, &views, tt);
    }
    recorder.flush();
    let wall_secs = wall.elapsed().as_secs_f64();
    let errors = errors.stats();
    // A view answers a frame of the truth rows when it has an estimate there (a view need not
    // answer every frame: the other robot's start position, say).
    let answered = |view: &String| {
        truth_frames.iter().any(|frame| {
            errors
                .get(view)
                .is_some_and(|frames| frames.contains_key(frame))
        })
    };
    let finite = errors
        .values()
        .flat_map(|frames| frames.values())
        .all(|s| s.mean_m.is_finite() && s.max_m.is_finite());
    let success = finite && (truth_frames.is_empty() || views.iter().all(answered));
    Ok(ReplayMetrics {
        log: log.file.clone(),
        estimators,
        rows: entries.len(),
        samples,
        stale_samples: stale,
        t_first_secs: entries.first().map_or(f64::NAN, |e| e.t_secs),
        t_last_secs: entries.last().map_or(f64::NAN, |e| e.t_secs),
        errors,
        checkpoints,
        wall_secs,
        samples_per_sec: if wall_secs > 0.0 {
            samples as f64 / wall_secs
        } else {
            f64::INFINITY
        },
        success,
    })
}
