//! The baton handover of paper §6.1, end to end: one application on the common logical
//! model, each youBot its own system with its own view, the Rapier world as reality.
//!
//! The giver drives to where its view expects the baton, finds it with its laser (pole
//! detection searching around the expected position), grasps it (topology change: Origin →
//! Baton replaced by Gripper → Baton), lifts it and carries it at its side. Both robots then
//! drive past each other; each gripper moves to the midpoint between the arm bases (the
//! receiver refines it with its own laser); the receiver closes, then the giver opens
//! (Gripper giver → Baton replaced by Gripper receiver → Baton), the giver backs off, and
//! the arms stop once the robots are apart. Every command of a robot comes from its own
//! view; ground truth is used only for the metrics and the recording.

mod config;
mod control;
mod record;

use std::time::Instant;

use anyhow::Context;
use worldmodel::{Error as ModelError, Measurement, Sample, World};

pub use config::{HandoverConfig, RobotSpec};
use control::{Machine, Robot};

use crate::offline::{LogWriter, snapshot};
use crate::{ErrorAccumulator, HandoverOptions, Recorder, RunMetrics, Verdict};

/// The key, in [`RunMetrics::baton_held_m`] per view, of the baton's error while the view's
/// own robot's gripper holds it (the view knows the arm chain).
pub const BATON_HELD: &str = "Baton (held)";

/// The key, in [`RunMetrics::baton_held_m`] per view, of the baton's error while the other
/// robot's gripper holds it (the view knows that arm through Vicon and the joint states the
/// other robot shares, or through its laser alone when they are not shared).
pub const BATON_HELD_BY_OTHER: &str = "Baton (held by the other)";

/// Frames whose estimates are compared with ground truth, per view.
fn tracked_frames(app: &HandoverConfig) -> Vec<String> {
    let mut frames: Vec<String> = app
        .robots
        .iter()
        .flat_map(|r| [r.base.clone(), r.start.clone()])
        .collect();
    frames.push(app.baton.clone());
    frames
}

/// Everything one run needs, loaded from one scenario file.
struct Scenario {
    name: String,
    app: HandoverConfig,
    sim_config: sim::SimConfig,
    model: worldmodel::Model,
}

fn load(options: &HandoverOptions) -> anyhow::Result<Scenario> {
    let file = options.scenario.display().to_string();
    let text = std::fs::read_to_string(&options.scenario)
        .with_context(|| format!("reading scenario {file}"))?;
    let model = worldmodel::parse_model(&text, &file)?;
    let mut sim_config = sim::SimConfig::from_toml_str_checked(&text, &file)?;
    let app = HandoverConfig::from_toml_str(&text, &file)?;
    app.check_against(&model, &sim_config, &text, &file)?;
    crate::runner::check_deliveries(&model, &sim_config, &text, &file)?;
    if let Some(seed) = options.seed {
        sim_config.seed = seed;
    }
    let name = options
        .scenario
        .file_stem()
        .map_or_else(|| file.clone(), |s| s.to_string_lossy().into_owned());
    Ok(Scenario {
        name,
        app,
        sim_config,
        model,
    })
}

/// Runs one handover and returns its metrics. Fails on a malformed scenario (the error names
/// file:line:column), not on an unsuccessful handover (see [`RunMetrics::success`]).
pub fn run_handover(
    options: &HandoverOptions,
    recorder: &mut Recorder,
) -> anyhow::Result<RunMetrics> {
    run_handover_logged(options, recorder, None)
}

/// [`run_handover`], writing a sensor log of the run to `log` when given (`--record-log`).
pub fn run_handover_logged(
    options: &HandoverOptions,
    recorder: &mut Recorder,
    log: Option<&std::path::Path>,
) -> anyhow::Result<RunMetrics> {
    let wall = Instant::now();
    let mut run = HandoverRun::new(options, recorder)?;
    run.log = LogWriter::maybe_create(log)?;
    while !run.is_done() {
        run.step(recorder)?;
    }
    recorder.flush();
    run.log.finish()?;
    Ok(run.metrics(wall.elapsed().as_secs_f64()))
}

/// A handover run advanced one physics step at a time ([`run_handover`] loops over it; the
/// benches time its parts).
pub struct HandoverRun {
    name: String,
    app: HandoverConfig,
    pole_detection: sim::PoleDetectionConfig,
    duration_secs: f64,
    sim: sim::World,
    world: World,
    robots: Vec<Robot>,
    roles: (usize, usize),
    frames: Vec<String>,
    errors: ErrorAccumulator,
    drift: ErrorAccumulator,
    held: ErrorAccumulator,
    /// Per view and frame, 1 for a control tick the view answered, 0 for one it did not.
    answered: ErrorAccumulator,
    phase: Machine,
    outcome: control::Outcome,
    control_every: u64,
    record_every: u64,
    drawing: record::Drawing,
    step: u64,
    seed: u64,
    /// The sensor log being written (`--record-log`; disabled by default).
    log: LogWriter,
    /// What the last step delivered (its buffers kept from step to step).
    out: sim::StepOutput,
}

impl std::fmt::Debug for HandoverRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HandoverRun")
            .field("scenario", &self.name)
            .field("seed", &self.seed)
            .field("time_secs", &self.sim.time_secs())
            .field("phase", &self.phase)
            .finish()
    }
}

impl HandoverRun {
    /// Loads the scenario, builds the simulation and the world model, and logs the static
    /// scene and the first model graph to `recorder`.
    pub fn new(options: &HandoverOptions, recorder: &mut Recorder) -> anyhow::Result<Self> {
        let Scenario {
            name,
            app,
            sim_config,
            model,
        } = load(options)?;
        let duration_secs = options.duration_secs.unwrap_or(app.duration_secs);
        let sim = sim::World::new(&sim_config)?;
        let mut world = World::from_model(model);
        if let Some(kind) = options.estimator {
            for system in world.model().systems().to_vec() {
                world.set_estimator(&system, kind)?;
            }
        }
        let robots = app
            .robots
            .iter()
            .map(|spec| Robot::new(spec.clone(), world.model(), &sim, &sim_config.youbot.arm))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let giver = robots
            .iter()
            .position(|r| r.spec.name == app.giver)
            .context("giver")?;
        let receiver = robots
            .iter()
            .position(|r| r.spec.name == app.receiver)
            .context("receiver")?;
        let control_every = (1.0 / (app.control_rate_hz * sim.dt_secs()))
            .round()
            .max(1.0) as u64;
        let record_every = (0.1 / sim.dt_secs()).round().max(1.0) as u64;
        let drawing = record::Drawing::new(&sim_config, &app, &sim);
        record::static_scene(recorder, &drawing);
        record::model_graph(recorder, &world, 0.0);
        Ok(Self {
            name,
            frames: tracked_frames(&app),
            pole_detection: sim_config.pole_detection.clone(),
            duration_secs,
            sim,
            world,
            robots,
            roles: (giver, receiver),
            errors: ErrorAccumulator::new(),
            drift: ErrorAccumulator::new(),
            held: ErrorAccumulator::new(),
            answered: ErrorAccumulator::new(),
            phase: Machine::default(),
            outcome: control::Outcome::default(),
            control_every,
            record_every,
            drawing,
            step: 0,
            seed: sim_config.seed,
            app,
            log: LogWriter::disabled(),
            out: sim::StepOutput::default(),
        })
    }

    /// Whether the simulated duration has passed, or the application has finished (its
    /// handover done and settled, or given up).
    pub fn is_done(&self) -> bool {
        let t = self.sim.time_secs();
        t >= self.duration_secs || self.phase.finished(&self.app, t)
    }

    /// Simulated time, seconds.
    pub fn time_secs(&self) -> f64 {
        self.sim.time_secs()
    }

    /// One physics step: the samples and scans it delivers go to the views (pole detection
    /// on each scan), then the control tick when one is due, then a recorded frame when one
    /// is due.
    pub fn step(&mut self, recorder: &mut Recorder) -> anyhow::Result<()> {
        let mut out = std::mem::take(&mut self.out);
        self.sim.step_into(&mut out);
        self.step += 1;
        let t = self.sim.time_secs();
        for delivery in out.samples.drain(..) {
            self.log
                .sample(t, &delivery.receiver, &delivery.sample, false)?;
            match self.world.push_sample(&delivery.receiver, delivery.sample) {
                Ok(()) => {}
                // Vicon over WiFi arrives out of order at times: the cycle estimator keeps
                // only the newest sample of a sensor.
                Err(ModelError::StaleSample { .. }) => {}
                Err(e) => return Err(e).context("a simulated sample was refused"),
            }
        }
        for scan in &out.scans {
            self.scan(recorder, t, scan)?;
        }
        self.out = out;
        if self.step.is_multiple_of(self.control_every) {
            self.control_tick(recorder)?;
        }
        // Ground truth, for the metrics only.
        // Lifted: held by the giver alone, its bottom at least half the lift above the floor.
        let giver = self.robots.get(self.roles.0).map(|r| r.sim_index);
        if !self.outcome.lifted
            && self.sim.holder().is_some_and(|h| Some(h) == giver)
            && self
                .sim
                .truth_pose(&self.app.baton)
                .is_some_and(|p| p.translation.z > 0.5 * self.app.lift_m)
        {
            self.outcome.lifted = true;
        }
        if self.outcome.lifted && !self.outcome.floor_after_pickup && self.sim.baton_on_floor() {
            if std::env::var_os("HANDOVER_TRACE").is_some() {
                eprintln!("{t:7.3} s  the baton touches the floor");
            }
            self.outcome.floor_after_pickup = true;
        }
        if self.step.is_multiple_of(self.record_every) {
            self.record_frame(recorder);
        }
        Ok(())
    }

    fn scan(
        &mut self,
        recorder: &mut Recorder,
        t: f64,
        scan: &sim::LaserScan,
    ) -> anyhow::Result<()> {
        let (app, world) = (&self.app, &mut self.world);
        let system = scan.receiver.clone();
        let mid = control::handover_point(world, app, &self.robots, &system);
        let Some(r) = self
            .robots
            .iter_mut()
            .find(|r| r.system == system && r.spec.laser == scan.sensor)
        else {
            return Ok(());
        };
        let search = r.baton_search(
            world,
            app,
            mid,
            scan.stamp_secs,
            self.pole_detection.search_radius_m,
            // The giver has no use for the baton once it gave it: it only keeps a track.
            !(self.phase.handed_over && r.spec.name == app.giver),
        );
        // Where the baton should be out of the scanner's field of view, a pole-like cluster
        // is something else (an arm link beside it).
        let in_view = |p: &nalgebra::Vector3<f64>| {
            let bearing = p.y.atan2(p.x);
            let last = scan.ranges_m.len().saturating_sub(1);
            (scan.angle_min_rad..=scan.angle_rad(last)).contains(&bearing)
        };
        let search = search.filter(|(expected, _)| in_view(expected));
        let detection = search.and_then(|(expected, radius_m)| {
            let params = sim::PoleDetectionConfig {
                search_radius_m: radius_m,
                ..self.pole_detection.clone()
            };
            sim::detect_pole(scan, &expected, app.baton_diameter_m, &params)
        });
        let detection =
            detection.map(|c| r.baton_origin_in_sensor(world, &c, self.phase.baton_bottom_m));
        if let Some(centre) = detection {
            let sample = Sample::new(
                scan.stamp_secs,
                scan.sensor.as_str(),
                Measurement::Position(centre),
            );
            self.log.sample(t, &scan.receiver, &sample, false)?;
            match world.push_sample(&scan.receiver, sample) {
                Ok(()) => r.accept_detection(world, scan.stamp_secs, &centre),
                Err(ModelError::StaleSample { .. }) => {}
                Err(e) => return Err(e).context("a pole detection was refused"),
            }
        }
        record::scan(recorder, t, &self.sim, r, detection.as_ref(), world);
        Ok(())
    }

    /// One control tick at the current time: both robots' commands from their views (and the
    /// topology changes they make), then every view's errors against what its estimates
    /// stand for, and the odometry drift.
    pub fn control_tick(&mut self, recorder: &mut Recorder) -> anyhow::Result<()> {
        let t = self.sim.time_secs();
        let relations_before = self.log.is_enabled().then(|| snapshot(self.world.model()));
        let changes = control::tick(
            &self.app,
            &mut self.world,
            &mut self.sim,
            &mut self.robots,
            self.roles,
            &mut self.phase,
            t,
        )?;
        for change in &changes {
            record::topology(recorder, &self.world, t, change);
        }
        if let Some(before) = relations_before {
            self.log
                .changes(t, &before, &snapshot(self.world.model()))?;
        }
        let (world, sim, app) = (&self.world, &self.sim, &self.app);
        let Ok(origin) = world.model().frame(&app.origin) else {
            return Ok(());
        };
        // The baton in a gripper (ground truth: the simulator's grasp joint holds it).
        let holder = sim.holder();
        let held = holder.is_some();
        for frame in &self.frames {
            let Ok(f) = world.model().frame(frame) else {
                continue;
            };
            // Against what the estimate stands for: a Start Position is the odometry frame.
            let Some(truth) = record::truth_of_estimate(sim, app, frame) else {
                continue;
            };
            self.log.truth(t, &app.origin, frame, &truth)?;
            for view in world.views() {
                let estimate = view.pose(world.model(), origin, f);
                self.answered
                    .add(view.system(), frame, f64::from(u8::from(estimate.is_ok())));
                if let Ok(estimate) = estimate {
                    let error = (estimate.translation.vector - truth.translation.vector).norm();
                    self.errors.add(view.system(), frame, error);
                    if held && frame == &app.baton {
                        let own = self
                            .robots
                            .iter()
                            .any(|r| r.system == view.system() && Some(r.sim_index) == holder);
                        let key = if own { BATON_HELD } else { BATON_HELD_BY_OTHER };
                        self.held.add(view.system(), key, error);
                    }
                }
            }
        }
        for r in &app.robots {
            if let Some(d) = record::odometry_drift_m(sim, app, &r.start) {
                self.drift.add(crate::metrics::TRUTH, &r.start, d);
            }
        }
        Ok(())
    }

    /// One recorded frame at the current time (nothing when `recorder` is disabled).
    pub fn record_frame(&mut self, recorder: &mut Recorder) {
        record::frame(
            recorder,
            &mut self.drawing,
            self.sim.time_secs(),
            &self.sim,
            &self.world,
            &self.app,
            &self.frames,
        );
    }

    /// The metrics of the run so far, with `wall_secs` as the wall-clock time it took.
    pub fn metrics(&self, wall_secs: f64) -> RunMetrics {
        let (sim, app, outcome) = (&self.sim, &self.app, &self.outcome);
        let sim_secs = sim.time_secs();
        let holders = sim.holders();
        let receiver = sim.robot_index(&app.receiver);
        let verdict = Verdict {
            lifted: outcome.lifted,
            held_by_receiver_at_end: receiver.is_some()
                && holders == receiver.into_iter().collect::<Vec<_>>(),
            floor_after_pickup: outcome.floor_after_pickup,
            on_floor_at_end: sim.baton_on_floor(),
            apart: robots_apart(sim, app),
        };
        if std::env::var_os("HANDOVER_TRACE").is_some() {
            eprintln!("{verdict:?}");
        }
        let failure_reason = self.phase.failure.clone().or_else(|| {
            (!self.phase.finished(app, sim_secs) && self.phase.failure.is_none()).then(|| {
                format!(
                    "{}: the run ended before the handover was done",
                    self.phase.phase.name()
                )
            })
        });
        // The application saw nothing wrong, yet ground truth disagrees: say what.
        let failure_reason = failure_reason.or_else(|| verdict.failure());
        RunMetrics {
            scenario: self.name.clone(),
            seed: self.seed,
            // The verdict's unmet conditions are in `failure_reason` when nothing else is.
            success: failure_reason.is_none(),
            failure_reason,
            handover_success: self.phase.handed_over && verdict.held_by_receiver_at_end,
            baton_on_floor_at_end: verdict.on_floor_at_end,
            sim_secs,
            wall_secs,
            real_time_factor: crate::real_time_factor(sim_secs, wall_secs),
            errors: self.errors.stats(),
            odometry_drift_m: self
                .drift
                .stats()
                .remove(crate::metrics::TRUTH)
                .unwrap_or_default(),
            baton_held_m: self.held.stats(),
            coverage: crate::metrics::coverage(&self.answered),
        }
    }
}

/// Whether every two robots' bases stand farther apart than their footprints' diagonals
/// (ground truth, for the metrics).
fn robots_apart(sim: &sim::World, app: &HandoverConfig) -> bool {
    let positions: Vec<_> = app
        .robots
        .iter()
        .filter_map(|r| sim.truth_pose(&r.base))
        .map(|p| p.translation.vector.xy())
        .collect();
    positions.len() == app.robots.len()
        && positions.iter().enumerate().all(|(i, a)| {
            positions[i + 1..]
                .iter()
                .all(|b| (a - b).norm() > ROBOTS_APART_M)
        })
}

/// Base centres farther apart than this are apart: twice a youBot's half-diagonal
/// (0.35 m) plus a margin, m.
const ROBOTS_APART_M: f64 = 1.0;
