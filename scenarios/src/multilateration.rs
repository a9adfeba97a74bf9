//! The multilateration scenario of paper §6.2 (Fig. 10 and 12): a youBot drives a straight
//! line while radio senders at known positions measure their distances to it; a compass
//! gives its yaw and odometry its motion since the start. Where the start position lies in
//! the room is unknown: the view's estimator — chosen by the model file
//! (`[model] estimator = "ukf"`), configured from the model alone — finds it.
//!
//! The application steps at `[application] rate_hz`: it commands the base from the motion
//! table of the file, feeds every sample the simulation delivers to the world model and
//! reads the estimates from its view. Ground truth only feeds the metrics and the recording.

mod command;
mod config;
mod metrics;
mod record;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use nalgebra::{Matrix3, Vector3};
use worldmodel::{Error as ModelError, FrameId, Measurement, ObservationKind, Pose, World, yaw_of};

pub use command::{
    MultiRunMultilaterationMetrics, MultilaterationApp, MultilaterationArgs,
    MultilaterationSummary, run_multilateration_command,
};
pub use config::{MotionSegment, MultilaterationConfig};
pub use metrics::{
    CHECKPOINT_SECS, Checkpoint, MultilaterationMetrics, NEES_CONFIDENCE, NEES_DOF, NEES_SKIP_SECS,
    NeesStats, average_nees_bounds, median,
};
pub use record::{ELLIPSE_95_SIGMA, MultilaterationRecording, covariance_ellipse};

/// The scenario file shipped with the workspace, used when `--scenario` is not given
/// (relative to the workspace; found by [`crate::find_file`]).
pub const DEFAULT_MULTILATERATION_SCENARIO: &str = "assets/multilateration.toml";

/// Fewest distance observations that fix a planar position (two leave a mirror image).
pub const MIN_SENDERS: usize = 3;

/// What one multilateration run needs: the scenario file and overrides of its seed and
/// duration.
#[derive(Debug, Clone, PartialEq)]
pub struct MultilaterationOptions {
    /// The scenario file (TOML).
    pub scenario: PathBuf,
    /// The seed, or `None` for the scenario file's.
    pub seed: Option<u64>,
    /// The simulated duration in seconds, or `None` for the scenario file's.
    pub duration_secs: Option<f64>,
    /// Every view on this estimator, or `None` for the scenario file's choice.
    pub estimator: Option<worldmodel::EstimatorKind>,
}

impl MultilaterationOptions {
    /// The options of the shipped scenario with `seed` and `duration_secs`.
    pub fn shipped(seed: Option<u64>, duration_secs: Option<f64>) -> Self {
        Self {
            scenario: crate::find_file(std::path::Path::new(DEFAULT_MULTILATERATION_SCENARIO)),
            seed,
            duration_secs,
            estimator: None,
        }
    }
}

/// Everything one run needs, loaded from one scenario file.
struct Scenario {
    name: String,
    app: MultilaterationConfig,
    sim_config: sim::SimConfig,
    model: worldmodel::Model,
}

/// Reads the three tables of a scenario file.
fn load(options: &MultilaterationOptions) -> anyhow::Result<Scenario> {
    let file = options.scenario.display().to_string();
    let text = std::fs::read_to_string(&options.scenario)
        .with_context(|| format!("reading scenario {file}"))?;
    let model = worldmodel::parse_model(&text, &file)?;
    let mut sim_config = sim::SimConfig::from_toml_str_checked(&text, &file)?;
    let app = MultilaterationConfig::from_toml_str(&text, &file)?;
    app.check_against(&model, &sim_config, &text, &file)?;
    crate::runner::check_deliveries(&model, &sim_config, &text, &file)?;
    if let Some(seed) = options.seed {
        sim_config.seed = seed;
    }
    Ok(Scenario {
        name: crate::scenario_name(&options.scenario),
        app,
        sim_config,
        model,
    })
}

/// The frames and sensors the application works with, resolved in the model.
struct Frames {
    origin: FrameId,
    start: FrameId,
    base: FrameId,
    /// The logical relation origin → start when it is a planar placement (its state
    /// variables are x, y, yaw: the NEES is taken over them).
    start_relation: Option<worldmodel::RelationId>,
    /// The sensor of the pose observation start → base (odometry).
    odometry: String,
    /// The distance observations of the view: sensor id → sender frame name.
    senders: BTreeMap<String, String>,
}

fn resolve(world: &World, app: &MultilaterationConfig, file: &str) -> anyhow::Result<Frames> {
    let model = world.model();
    let frame = |name: &str, key: &str| {
        model.frame(name).with_context(|| {
            format!("{file}: application.{key} `{name}` is not a frame of [model]")
        })
    };
    let origin = frame(&app.origin, "origin")?;
    let start = frame(&app.start, "start")?;
    let base = frame(&app.base, "base")?;
    world
        .view(&app.system)
        .with_context(|| format!("{file}: application.system"))?;
    let in_view = |o: &worldmodel::Observation| o.systems.iter().any(|s| s == &app.system);
    let odometry = model
        .observations()
        .find(|(_, o)| {
            in_view(o) && o.kind == ObservationKind::Pose && o.from == start && o.to == base
        })
        .map(|(_, o)| o.sensor.clone())
        .with_context(|| {
            format!(
                "{file}: [model] has no pose observation `{}` -> `{}` (odometry) in the view of `{}`",
                app.start, app.base, app.system
            )
        })?;
    let senders = model
        .observations()
        .filter(|(_, o)| in_view(o) && o.kind == ObservationKind::Distance)
        .filter_map(|(_, o)| {
            let sender = if o.to == base {
                o.from
            } else if o.from == base {
                o.to
            } else {
                return None;
            };
            Some((o.sensor.clone(), model.frame_name(sender).to_string()))
        })
        .collect::<BTreeMap<_, _>>();
    if senders.len() < MIN_SENDERS {
        anyhow::bail!(
            "{file}: the view of `{}` has {} distance observation(s) to `{}`; multilateration needs at least {MIN_SENDERS}",
            app.system,
            senders.len(),
            app.base
        );
    }
    let start_relation = model.relation_between(origin, start).filter(|id| {
        model.relation(*id).is_some_and(|r| {
            r.from == origin
                && matches!(
                    r.kind,
                    worldmodel::RelationKind::Placement {
                        dof: worldmodel::PlacementDof::Planar,
                        ..
                    }
                )
        })
    });
    Ok(Frames {
        origin,
        start,
        start_relation,
        base,
        odometry,
        senders,
    })
}

/// Ground truth of the base at recent times, to match a sample with the pose it measured.
#[derive(Default)]
struct TruthHistory {
    poses: std::collections::VecDeque<(f64, Pose)>,
}

impl TruthHistory {
    /// Keeps this much history, seconds.
    const KEEP_SECS: f64 = 2.0;

    fn push(&mut self, t_secs: f64, pose: Pose) {
        self.poses.push_back((t_secs, pose));
        while self
            .poses
            .front()
            .is_some_and(|(t, _)| *t < t_secs - Self::KEEP_SECS)
        {
            self.poses.pop_front();
        }
    }

    /// The pose at the physics step closest to `t_secs` (sensors measure at steps).
    fn at(&self, t_secs: f64) -> Option<Pose> {
        self.poses
            .iter()
            .min_by(|a, b| (a.0 - t_secs).abs().total_cmp(&(b.0 - t_secs).abs()))
            .map(|(_, p)| *p)
    }
}

/// The wrapped difference `a − b` of two angles, in (−π, π].
fn angle_difference(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI {
        d - std::f64::consts::TAU
    } else {
        d
    }
}

/// The mean and covariance of a planar placement's state variables `[x, y, yaw]` (the
/// placement `from_from_to`'s translation in `from` and its yaw; see
/// [`worldmodel::RelationKind::state_variables`]).
#[derive(Clone, Copy, Debug)]
struct PlanarBelief {
    mean: Vector3<f64>,
    covariance: Matrix3<f64>,
}

/// The estimate of the start placement `origin_from_start` and, when the view's estimator
/// keeps one, the belief over its state variables.
fn start_estimate(
    world: &World,
    app: &MultilaterationConfig,
    frames: &Frames,
) -> Option<(Pose, Option<PlanarBelief>)> {
    let view = world.view(&app.system).ok()?;
    let pose = view.pose(world.model(), frames.origin, frames.start).ok()?;
    let belief = frames.start_relation.and_then(|relation| {
        let (mean, covariance) = view.relation_state(world.model(), relation).ok()?;
        (mean.len() == 3 && covariance.shape() == (3, 3)).then(|| PlanarBelief {
            mean: Vector3::new(mean[0], mean[1], mean[2]),
            covariance: covariance.fixed_view::<3, 3>(0, 0).into_owned(),
        })
    });
    Some((pose, belief))
}

/// The NEES of a planar belief against the true pose `origin_from_frame` over (x, y, yaw):
/// `eᵀ P⁻¹ e` with `e = (x̂ − x, ŷ − y, wrap(ψ̂ − ψ))`.
fn nees(belief: &PlanarBelief, truth: &Pose) -> Option<f64> {
    let t = truth.translation.vector;
    let e = Vector3::new(
        belief.mean.x - t.x,
        belief.mean.y - t.y,
        angle_difference(belief.mean.z, yaw_of(truth)),
    );
    let information = belief.covariance.try_inverse()?;
    let value = (e.transpose() * information * e)[0];
    value.is_finite().then_some(value)
}

/// Gives `samples` to `system`'s view at once; if some arrived late and out of order (a
/// sensor's sample older than its latest), one by one, dropping the stale ones. An update
/// the UKF refuses as not positive definite is dropped too: the filter keeps its last state
/// and the run goes on (its figures then show it; found by the scenario fuzzer with a
/// `[sim]` sender 1e12 m from where `[model]` puts it).
fn push_batch(
    world: &mut World,
    system: &str,
    samples: Vec<worldmodel::Sample>,
) -> anyhow::Result<()> {
    match world.push_samples(system, &samples) {
        Ok(()) | Err(ModelError::CovarianceNotPositiveDefinite { .. }) => Ok(()),
        Err(ModelError::StaleSample { .. }) => {
            for sample in samples {
                match world.push_sample(system, sample) {
                    Ok(())
                    | Err(
                        ModelError::StaleSample { .. }
                        | ModelError::CovarianceNotPositiveDefinite { .. },
                    ) => {}
                    Err(e) => return Err(e).context("a simulated sample was refused"),
                }
            }
            Ok(())
        }
        Err(e) => Err(e).context("a simulated sample was refused"),
    }
}

/// Runs one multilateration and returns its metrics. Fails on a malformed scenario (the
/// error names file:line:column) or a sample the world model refuses, not on a missed goal
/// (see [`MultilaterationMetrics::success`]).
pub fn run_multilateration(
    options: &MultilaterationOptions,
    recording: &mut MultilaterationRecording,
) -> anyhow::Result<MultilaterationMetrics> {
    run_multilateration_logged(options, recording, None)
}

/// [`run_multilateration`], writing a sensor log of the run to `log` when given
/// (`--record-log`).
pub fn run_multilateration_logged(
    options: &MultilaterationOptions,
    recording: &mut MultilaterationRecording,
    log: Option<&std::path::Path>,
) -> anyhow::Result<MultilaterationMetrics> {
    let mut log = crate::offline::LogWriter::maybe_create(log)?;
    log.scenario(&options.scenario)?;
    let wall = Instant::now();
    let file = options.scenario.display().to_string();
    let Scenario {
        name,
        app,
        sim_config,
        model,
    } = load(options)?;
    let duration_secs = options.duration_secs.unwrap_or(app.duration_secs);
    let mut sim = sim::World::new(&sim_config)?;
    let mut world = crate::runner::world_with(&model, options.estimator)?;
    let frames = resolve(&world, &app, &file)?;
    let robot = sim.robot_index(&app.system).with_context(|| {
        format!(
            "{file}: application.system `{}` is not a robot of [sim]",
            app.system
        )
    })?;
    let steps_per_tick = (1.0 / (app.rate_hz * sim.dt_secs())).round().max(1.0) as u64;

    // The senders as the view knows them (Fixed Positions), for the recording.
    let senders: Vec<(String, String, [f64; 3])> = frames
        .senders
        .iter()
        .filter_map(|(sensor, sender)| {
            let f = world.model().frame(sender).ok()?;
            let p = world
                .view(&app.system)
                .ok()?
                .pose(world.model(), frames.origin, f)
                .ok()?
                .translation
                .vector;
            Some((sensor.clone(), sender.clone(), [p.x, p.y, p.z]))
        })
        .collect();
    let base_config = &sim_config.youbot.base;
    recording.scene(
        &senders
            .iter()
            .map(|(_, frame, p)| (frame.clone(), *p))
            .collect::<Vec<_>>(),
        &app.base,
        [
            base_config.length_m / 2.0,
            base_config.width_m / 2.0,
            base_config.height_m / 2.0,
        ],
        base_config.clearance_m + base_config.height_m / 2.0,
    );

    let true_start = sim
        .truth_pose(&app.start)
        .with_context(|| format!("{file}: [sim] has no frame `{}`", app.start))?;
    let mut truth_history = TruthHistory::default();
    let mut true_odom: Option<Pose> = None;
    let mut ranges: BTreeMap<String, f64> = BTreeMap::new();
    let mut step_us: Vec<f64> = Vec::new();
    let mut step_secs = 0.0;
    let mut nees_series = Vec::new();
    let mut nees_t_secs = Vec::new();
    let mut checkpoints = Vec::new();
    let mut next_checkpoint = 0usize;
    let mut goal_error = f64::NAN;
    let mut last = Checkpoint {
        t_secs: 0.0,
        start_position_error_m: f64::NAN,
        robot_position_error_m: f64::NAN,
        start_yaw_error_rad: f64::NAN,
    };
    let mut drift = f64::NAN;

    let [vx, vy, wz] = app.twist_at(0.0);
    sim.set_base_twist(robot, vx, vy, wz)?;
    let mut step: u64 = 0;
    while sim.time_secs() < duration_secs - 1e-9 {
        let out = sim.step();
        step += 1;
        let t = sim.time_secs();
        crate::progress::sim_time_at(t);
        if let Some(p) = sim.truth_pose(&app.base) {
            truth_history.push(t, p);
        }
        let mut batches: BTreeMap<String, Vec<worldmodel::Sample>> = BTreeMap::new();
        for delivery in out.samples {
            if *delivery.receiver == *app.system {
                match &delivery.sample.value {
                    Measurement::Pose(start_from_base)
                        if *delivery.sample.sensor == *frames.odometry =>
                    {
                        true_odom = truth_history
                            .at(delivery.sample.stamp_secs)
                            .map(|origin_from_base| origin_from_base * start_from_base.inverse());
                    }
                    Measurement::Distance(d) => {
                        ranges.insert(delivery.sample.sensor.to_string(), *d);
                    }
                    _ => {}
                }
            }
            batches
                .entry(delivery.receiver.to_string())
                .or_default()
                .push(delivery.sample);
        }
        // All samples a system receives in one physics step go to its view together (the
        // UKF updates once per time stamp with all of them).
        for (receiver, samples) in batches {
            for sample in &samples {
                log.sample(t, &receiver, sample, true)?;
            }
            let started = Instant::now();
            let result = push_batch(&mut world, &receiver, samples);
            step_secs += started.elapsed().as_secs_f64();
            result?;
        }
        if !step.is_multiple_of(steps_per_tick) {
            continue;
        }
        // One application step.
        step_us.push(step_secs * 1e6);
        step_secs = 0.0;
        let [vx, vy, wz] = app.twist_at(t);
        sim.set_base_twist(robot, vx, vy, wz)?;

        let truth_base = sim.truth_pose(&app.base);
        if let Some(p) = &truth_base {
            log.truth(t, &app.origin, &app.base, p)?;
        }
        if let Some(p) = &true_odom {
            log.truth(t, &app.origin, &app.start, p)?;
        }
        let estimate_base = world
            .view(&app.system)
            .ok()
            .and_then(|v| v.pose(world.model(), frames.origin, frames.base).ok());
        let estimate_start = start_estimate(&world, &app, &frames);
        let start_error = match (&estimate_start, &true_odom) {
            (Some((e, _)), Some(o)) => Some((
                (e.translation.vector - o.translation.vector).norm(),
                angle_difference(yaw_of(e), yaw_of(o)).abs(),
            )),
            _ => None,
        };
        let robot_error = match (&estimate_base, &truth_base) {
            (Some(e), Some(b)) => Some((e.translation.vector - b.translation.vector).norm()),
            _ => None,
        };
        drift = true_odom.map_or(f64::NAN, |o| {
            (o.translation.vector - true_start.translation.vector).norm()
        });
        let step_nees = match (&estimate_start, &true_odom) {
            (Some((_, Some(belief))), Some(o)) => nees(belief, o),
            _ => None,
        };
        nees_series.push(step_nees.unwrap_or(f64::NAN));
        nees_t_secs.push(t);
        // The start placement's error and spread at every step (RUST_LOG=scenarios=debug).
        if tracing::enabled!(tracing::Level::DEBUG)
            && let (Some((_, Some(b))), Some(o)) = (&estimate_start, &true_odom)
        {
            let p = o.translation.vector;
            tracing::debug!(
                "{t:6.2} s  start error [{:+.4} {:+.4} {:+.4}]  std [{:.4} {:.4} {:.4}]  NEES {:.2}  drift {drift:.4}",
                b.mean.x - p.x,
                b.mean.y - p.y,
                angle_difference(b.mean.z, yaw_of(o)),
                b.covariance[(0, 0)].sqrt(),
                b.covariance[(1, 1)].sqrt(),
                b.covariance[(2, 2)].sqrt(),
                step_nees.unwrap_or(f64::NAN),
            );
        }
        last = Checkpoint {
            t_secs: t,
            start_position_error_m: start_error.map_or(f64::NAN, |e| e.0),
            robot_position_error_m: robot_error.unwrap_or(f64::NAN),
            start_yaw_error_rad: start_error.map_or(f64::NAN, |e| e.1),
        };
        while CHECKPOINT_SECS
            .get(next_checkpoint)
            .is_some_and(|c| *c <= t + 1e-9)
        {
            checkpoints.push(last);
            next_checkpoint += 1;
        }
        if goal_error.is_nan() && app.goal_secs <= t + 1e-9 {
            goal_error = last.start_position_error_m;
        }
        if recording.is_enabled() {
            recording.frame(&record::Frame {
                t_secs: t,
                base: &app.base,
                start: &app.start,
                truth_base,
                estimate_base,
                truth_odom: true_odom,
                estimate_start: estimate_start
                    .map(|(pose, belief)| (pose, belief.map(|b| b.covariance))),
                ranges: senders
                    .iter()
                    .map(|(sensor, _, p)| (*p, ranges.get(sensor).copied()))
                    .collect(),
                start_position_error_m: start_error.map(|e| e.0),
                robot_position_error_m: robot_error,
                start_yaw_error_rad: start_error.map(|e| e.1),
                odometry_drift_m: Some(drift),
                nees: step_nees,
            });
        }
    }
    log.finish()?;
    let sim_secs = sim.time_secs();
    let wall_secs = wall.elapsed().as_secs_f64();
    let tested: Vec<f64> = nees_series
        .iter()
        .zip(&nees_t_secs)
        .filter(|(_, t)| **t >= NEES_SKIP_SECS)
        .map(|(v, _)| *v)
        .collect();
    Ok(MultilaterationMetrics {
        scenario: name,
        seed: sim_config.seed,
        success: goal_error <= app.goal_start_error_m,
        goal_secs: app.goal_secs,
        goal_start_position_error_m: goal_error,
        sim_secs,
        wall_secs,
        real_time_factor: crate::real_time_factor(sim_secs, wall_secs),
        start_position_error_m: last.start_position_error_m,
        odometry_drift_m: drift,
        robot_position_error_m: last.robot_position_error_m,
        start_yaw_error_rad: last.start_yaw_error_rad,
        checkpoints,
        estimator_step_median_us: median(step_us),
        nees_mean: if tested.is_empty() {
            f64::NAN
        } else {
            tested.iter().sum::<f64>() / tested.len() as f64
        },
        nees: nees_series,
        nees_t_secs,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    #[test]
    fn angle_differences_wrap() {
        assert!((angle_difference(3.1, -3.1) - (6.2 - std::f64::consts::TAU)).abs() < 1e-12);
        assert!((angle_difference(0.1, 0.3) + 0.2).abs() < 1e-12);
    }

    #[test]
    fn nees_of_a_hand_computed_error() {
        // e = (0.1, -0.2, 0.05), P = diag(0.01, 0.04, 0.0025): NEES = 1 + 1 + 1 = 3.
        let truth = worldmodel::planar_pose(-2.0, 7.0, 0.3);
        let belief = PlanarBelief {
            mean: Vector3::new(-1.9, 6.8, 0.35),
            covariance: Matrix3::from_diagonal(&Vector3::new(0.01, 0.04, 0.0025)),
        };
        assert!((nees(&belief, &truth).unwrap() - 3.0).abs() < 1e-9);
        // The yaw error wraps: 3.1 against -3.1 is 0.083 rad, not 6.2.
        let truth = worldmodel::planar_pose(0.0, 0.0, -3.1);
        let belief = PlanarBelief {
            mean: Vector3::new(0.0, 0.0, 3.1),
            covariance: Matrix3::identity(),
        };
        let wrapped = std::f64::consts::TAU - 6.2;
        assert!((nees(&belief, &truth).unwrap() - wrapped * wrapped).abs() < 1e-9);
    }

    #[test]
    fn truth_history_matches_the_nearest_step() {
        let mut h = TruthHistory::default();
        for k in 0..10 {
            h.push(k as f64 * 0.005, Pose::translation(k as f64, 0.0, 0.0));
        }
        assert_eq!(h.at(0.0201).unwrap().translation.vector.x, 4.0);
    }
}
