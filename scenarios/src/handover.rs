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

mod command;
mod config;
mod control;
pub mod distributed;
#[cfg(feature = "zenoh")]
pub mod launch;
mod machine;
mod protocol;
mod reality;
mod record;
mod roles;
mod sweep;
mod system;

use std::time::Instant;

use anyhow::Context;
use worldmodel::{Pose, World};

pub use command::{Actuation, Command, Commands};
pub use config::{HandoverConfig, RobotSpec};
pub use machine::{Decision, Machine, Phase, Progress};
pub use protocol::{Event, ModelChange, Report, Task};
pub use reality::Reality;
pub use sweep::{HandoverApp, HandoverSummary, MultiRunMetrics};
pub use system::{ScanResult, SystemNode};

use crate::offline::{LogWriter, snapshot};
use crate::{HandoverOptions, Recorder, RunMetrics};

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
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The file's stem.
    pub name: String,
    /// The `[application]` table.
    pub app: HandoverConfig,
    /// The `[sim]` table, with the seed of the run.
    pub sim_config: sim::SimConfig,
    /// The common logical model, `[model]`.
    pub model: worldmodel::Model,
}

impl Scenario {
    /// Loads the scenario file of `options`, with its seed.
    ///
    /// # Errors
    /// The file cannot be read or is malformed (the error names file:line:column).
    pub fn load(options: &HandoverOptions) -> anyhow::Result<Self> {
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
        Ok(Self {
            name,
            app,
            sim_config,
            model,
        })
    }

    /// A world model of the scenario's model, every view on `estimator` when given.
    ///
    /// # Errors
    /// The model refuses the estimator.
    pub fn world(&self, estimator: Option<worldmodel::EstimatorKind>) -> anyhow::Result<World> {
        crate::runner::world_with(&self.model, estimator)
    }

    /// The scenario's robot index of the giver and of the receiver.
    ///
    /// # Errors
    /// Either is not among the application's robots.
    pub fn roles(&self) -> anyhow::Result<(usize, usize)> {
        let position = |name: &str, role: &str| {
            self.app
                .robots
                .iter()
                .position(|r| r.name == name)
                .with_context(|| format!("the {role} `{name}` is not among the robots"))
        };
        Ok((
            position(&self.app.giver, "giver")?,
            position(&self.app.receiver, "receiver")?,
        ))
    }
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
    run_handover_recorded(options, recorder, log, false)
}

/// [`run_handover_logged`]; with `scans` the log carries each raw laser scan the
/// application processed (a `scan` row, `--record-bag`) in place of its detection, so a
/// replay runs the pole detection on the recorded scans.
pub fn run_handover_recorded(
    options: &HandoverOptions,
    recorder: &mut Recorder,
    log: Option<&std::path::Path>,
    scans: bool,
) -> anyhow::Result<RunMetrics> {
    let wall = Instant::now();
    let mut run = HandoverRun::new(options, recorder)?;
    run.log = LogWriter::maybe_create(log)?.with_scans(scans);
    run.log.scenario(&options.scenario)?;
    while !run.is_done() {
        run.step(recorder)?;
        crate::progress::sim_time_at(run.time_secs());
    }
    recorder.flush();
    run.log.finish()?;
    Ok(run.metrics(wall.elapsed().as_secs_f64()))
}

/// A handover run in one process, advanced one physics step at a time ([`run_handover`]
/// loops over it; the benches time its parts): the reality, every system on its view of one
/// shared world model, and the application, passing their messages by value in the order a
/// lock-step distributed run passes them.
pub struct HandoverRun {
    app: HandoverConfig,
    reality: Reality,
    world: World,
    /// One per system of the model, in the model's order.
    nodes: Vec<SystemNode>,
    roles: (usize, usize),
    machine: Machine,
    record_every: u64,
    drawing: record::Drawing,
    /// The sensor log being written (`--record-log`; disabled by default).
    log: LogWriter,
}

impl std::fmt::Debug for HandoverRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HandoverRun")
            .field("reality", &self.reality)
            .field("phase", &self.machine.phase)
            .finish()
    }
}

impl HandoverRun {
    /// Loads the scenario, builds the simulation and the world model, and logs the static
    /// scene and the first model graph to `recorder`.
    pub fn new(options: &HandoverOptions, recorder: &mut Recorder) -> anyhow::Result<Self> {
        let scenario = Scenario::load(options)?;
        let duration_secs = options.duration_secs.unwrap_or(scenario.app.duration_secs);
        let reality = Reality::new(&scenario, duration_secs)?;
        let world = scenario.world(options.estimator)?;
        let nodes = world
            .model()
            .systems()
            .iter()
            .map(|system| SystemNode::new(system, &scenario.app, world.model()))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let record_every = (0.1 / reality.sim().dt_secs()).round().max(1.0) as u64;
        let drawing = record::Drawing::new(&scenario.sim_config, &scenario.app, reality.sim());
        record::static_scene(recorder, &drawing);
        record::model_graph(recorder, &world, 0.0);
        Ok(Self {
            roles: scenario.roles()?,
            app: scenario.app,
            reality,
            world,
            nodes,
            machine: Machine::default(),
            record_every,
            drawing,
            log: LogWriter::disabled(),
        })
    }

    /// Whether the simulated duration has passed, or the application has finished (its
    /// handover done and settled, or given up).
    pub fn is_done(&self) -> bool {
        self.reality.is_done()
    }

    /// Simulated time, seconds.
    pub fn time_secs(&self) -> f64 {
        self.reality.time_secs()
    }

    /// One physics step: the samples and scans it delivers go to the views (pole detection
    /// on each scan), then the control tick when one is due, then a recorded frame when one
    /// is due.
    pub fn step(&mut self, recorder: &mut Recorder) -> anyhow::Result<()> {
        let control = self.reality.step_physics();
        let mut out = self.reality.take_output();
        let t = self.reality.time_secs();
        for delivery in out.samples.drain(..) {
            self.log
                .sample(t, &delivery.receiver, &delivery.sample, false)?;
            let node = self
                .nodes
                .iter()
                .find(|n| *n.system() == *delivery.receiver)
                .with_context(|| {
                    format!("a sample for the unknown system `{}`", delivery.receiver)
                })?;
            node.ingest(&mut self.world, delivery.sample)?;
        }
        for scan in &out.scans {
            self.scan(recorder, t, scan)?;
        }
        self.reality.give_back(out);
        if control {
            self.control_tick(recorder)?;
        }
        // Ground truth, for the metrics only.
        self.reality.observe_outcome();
        if self.reality.steps().is_multiple_of(self.record_every) {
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
        let Some(node) = self.nodes.iter_mut().find(|n| n.system() == scan.receiver) else {
            return Ok(());
        };
        let Some(result) = node.scan(&mut self.world, &self.app, scan)? else {
            return Ok(());
        };
        if self.log.records_scans() {
            let diameter_m = self.app.baton_diameter_m;
            self.log
                .scan(t, scan, diameter_m, &self.app.pole_detection)?;
        } else if let Some(sample) = &result.sample {
            self.log.sample(t, &scan.receiver, sample, false)?;
        }
        if let Some(robot) = node.robot(result.robot) {
            record::scan(
                recorder,
                t,
                self.reality.sim(),
                robot,
                result.detection.as_ref(),
                &self.world,
            );
        }
        Ok(())
    }

    /// One control tick at the current time: both robots' commands from their views (and the
    /// topology changes they make), then every view's errors against what its estimates
    /// stand for, and the odometry drift.
    pub fn control_tick(&mut self, recorder: &mut Recorder) -> anyhow::Result<()> {
        let t = self.reality.time_secs();
        let relations_before = self.log.is_enabled().then(|| snapshot(self.world.model()));
        // Each system decides for its own robots from its own view and the last task...
        let mut commands = Commands::default();
        let mut reports = Vec::new();
        for node in &mut self.nodes {
            reports.extend(node.tick(&self.world, &self.app, t, &mut commands)?);
        }
        // ... the application on their reports: the phase, and the topology changes of the
        // common model, which every view follows...
        let decision = self.machine.tick(&self.app, self.roles, &reports, t);
        for change in &decision.changes {
            change
                .apply(&mut self.world, t)
                .with_context(|| format!("the topology change {change:?} was refused"))?;
        }
        for note in &decision.notes {
            record::topology(recorder, &self.world, t, note);
        }
        let task = self.machine.task();
        self.reality.set_progress(self.machine.progress());
        for node in &mut self.nodes {
            node.follow(task.clone());
        }
        // ... and the robots act on their commands from the next physics step on.
        self.reality.apply(&mut commands)?;
        if let Some(before) = relations_before {
            self.log
                .changes(t, &before, &snapshot(self.world.model()))?;
        }
        let estimates: Vec<(&str, Vec<Option<Pose>>)> = self
            .nodes
            .iter()
            .map(|n| {
                let frames = self.reality.frames();
                (n.system(), n.estimates(&self.world, &self.app, frames))
            })
            .collect();
        self.reality
            .accumulate_errors(self.world.model(), &estimates, t, &mut self.log)
    }

    /// One recorded frame at the current time (nothing when `recorder` is disabled).
    pub fn record_frame(&mut self, recorder: &mut Recorder) {
        record::frame(
            recorder,
            &mut self.drawing,
            self.reality.time_secs(),
            self.reality.sim(),
            &self.world,
            &self.app,
            self.reality.frames(),
        );
    }

    /// The metrics of the run so far, with `wall_secs` as the wall-clock time it took.
    pub fn metrics(&self, wall_secs: f64) -> RunMetrics {
        self.reality.metrics(wall_secs)
    }
}
