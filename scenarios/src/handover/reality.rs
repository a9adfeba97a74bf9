//! The handover's reality: the Rapier world with its simulated devices, the only holder of
//! ground truth, and the metrics that compare each view's estimates with it. In one process
//! it sits beside the systems; in a distributed run it is the `sim` role.

use worldmodel::Pose;

use super::machine::Progress;
use super::{BATON_HELD, BATON_HELD_BY_OTHER, Commands, HandoverConfig, record};
use crate::offline::LogWriter;
use crate::{ErrorAccumulator, RunMetrics, Verdict};

/// What happened, for the metrics (ground truth, never read by the application).
#[derive(Clone, Debug, Default)]
struct Outcome {
    /// The baton was lifted off the floor by a gripper.
    lifted: bool,
    /// The baton touched the floor after it was lifted.
    floor_after_pickup: bool,
}

/// The simulation of one run and its metrics.
pub struct Reality {
    name: String,
    app: HandoverConfig,
    duration_secs: f64,
    sim: sim::World,
    /// Per robot of the application: its system and its index in the simulation.
    robot_systems: Vec<(String, usize)>,
    frames: Vec<String>,
    errors: ErrorAccumulator,
    drift: ErrorAccumulator,
    held: ErrorAccumulator,
    /// Per view and frame, 1 for a control tick the view answered, 0 for one it did not.
    answered: ErrorAccumulator,
    outcome: Outcome,
    /// The giver's index in the simulation.
    giver: Option<usize>,
    control_every: u64,
    step: u64,
    seed: u64,
    /// Where the application is, as it last said.
    progress: Progress,
    /// What the last step delivered (its buffers kept from step to step).
    out: sim::StepOutput,
}

impl std::fmt::Debug for Reality {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reality")
            .field("scenario", &self.name)
            .field("seed", &self.seed)
            .field("time_secs", &self.sim.time_secs())
            .field("progress", &self.progress)
            .finish()
    }
}

impl Reality {
    /// The simulation of `scenario` for `duration_secs`, its metrics on `frames`.
    ///
    /// # Errors
    /// `[sim]` cannot be built, or names no robot of the application.
    pub fn new(scenario: &super::Scenario, duration_secs: f64) -> anyhow::Result<Self> {
        let app = scenario.app.clone();
        let sim = sim::World::new(&scenario.sim_config)?;
        let robot_systems = app
            .robots
            .iter()
            .map(|spec| {
                let index = sim
                    .robot_index(&spec.name)
                    .ok_or_else(|| anyhow::anyhow!("no simulated robot `{}`", spec.name))?;
                let system = super::control::system_of_laser(&scenario.model, &spec.laser)
                    .unwrap_or_default();
                Ok((system, index))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let giver = sim.robot_index(&app.giver);
        let control_every = (1.0 / (app.control_rate_hz * sim.dt_secs()))
            .round()
            .max(1.0) as u64;
        Ok(Self {
            name: scenario.name.clone(),
            frames: super::tracked_frames(&app),
            duration_secs,
            sim,
            robot_systems,
            errors: ErrorAccumulator::new(),
            drift: ErrorAccumulator::new(),
            held: ErrorAccumulator::new(),
            answered: ErrorAccumulator::new(),
            outcome: Outcome::default(),
            giver,
            control_every,
            step: 0,
            seed: scenario.sim_config.seed,
            app,
            progress: Progress::default(),
            out: sim::StepOutput::default(),
        })
    }

    /// The simulation.
    pub fn sim(&self) -> &sim::World {
        &self.sim
    }

    /// The frames whose estimates the metrics compare with ground truth.
    pub fn frames(&self) -> &[String] {
        &self.frames
    }

    /// Simulated time, seconds.
    pub fn time_secs(&self) -> f64 {
        self.sim.time_secs()
    }

    /// The number of physics steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Whether the simulated duration has passed, or the application has finished (its
    /// handover done and settled, or given up).
    pub fn is_done(&self) -> bool {
        let t = self.sim.time_secs();
        t >= self.duration_secs || self.progress.finished(&self.app, t)
    }

    /// One physics step; returns whether a control tick is due after it. What it delivered
    /// is in [`Self::take_output`].
    pub fn step_physics(&mut self) -> bool {
        self.sim.step_into(&mut self.out);
        self.step += 1;
        self.step.is_multiple_of(self.control_every)
    }

    /// What the last step delivered (give it back with [`Self::give_back`] to keep its
    /// buffers).
    pub fn take_output(&mut self) -> sim::StepOutput {
        std::mem::take(&mut self.out)
    }

    /// Returns a step's output for its buffers.
    pub fn give_back(&mut self, mut out: sim::StepOutput) {
        out.samples.clear();
        out.scans.clear();
        self.out = out;
    }

    /// Applies the systems' commands.
    ///
    /// # Errors
    /// The simulation refuses one (an unknown robot, a non-finite value).
    pub fn apply(&mut self, commands: &mut Commands) -> anyhow::Result<()> {
        use anyhow::Context as _;
        let robots = &self.robot_systems;
        commands
            .apply_to(&mut self.sim, |i| {
                robots.get(i).map(|(_, sim_index)| *sim_index)
            })
            .context("the simulation refused a command")
    }

    /// Stops the bases of `system`'s robots (the arms and grippers hold their targets): what
    /// a robot's driver does when its controller falls silent.
    ///
    /// # Errors
    /// The simulation refuses the command (it knows the robot: it cannot).
    pub fn stop_robots_of(&mut self, system: &str) -> anyhow::Result<()> {
        use anyhow::Context as _;
        for (owner, index) in &self.robot_systems {
            if owner == system {
                self.sim
                    .set_base_twist(*index, 0.0, 0.0, 0.0)
                    .context("the simulation refused to stop a base")?;
            }
        }
        Ok(())
    }

    /// Takes the application's progress.
    pub fn set_progress(&mut self, progress: Progress) {
        self.progress = progress;
    }

    /// Every view's errors at `t` against what its estimates stand for (`estimates`: per
    /// system in the model's order, its name and one estimate per tracked frame), and the
    /// odometry drift; the truth rows go to `log`.
    ///
    /// # Errors
    /// Writing the log failed.
    pub fn accumulate_errors(
        &mut self,
        model: &worldmodel::Model,
        estimates: &[(&str, Vec<Option<Pose>>)],
        t: f64,
        log: &mut LogWriter,
    ) -> anyhow::Result<()> {
        let (sim, app) = (&self.sim, &self.app);
        if model.frame(&app.origin).is_err() {
            return Ok(());
        }
        // The baton in a gripper (ground truth: the simulator's grasp joint holds it).
        let holder = sim.holder();
        let held = holder.is_some();
        for (index, frame) in self.frames.iter().enumerate() {
            if model.frame(frame).is_err() {
                continue;
            }
            // Against what the estimate stands for: a Start Position is the odometry frame.
            let Some(truth) = record::truth_of_estimate(sim, app, frame) else {
                continue;
            };
            log.truth(t, &app.origin, frame, &truth)?;
            for (system, estimates) in estimates {
                let estimate = estimates.get(index).copied().flatten();
                self.answered
                    .add(system, frame, f64::from(u8::from(estimate.is_some())));
                if let Some(estimate) = estimate {
                    let error = (estimate.translation.vector - truth.translation.vector).norm();
                    self.errors.add(system, frame, error);
                    if held && frame == &app.baton {
                        let own = self
                            .robot_systems
                            .iter()
                            .any(|(s, sim_index)| s == system && Some(*sim_index) == holder);
                        let key = if own { BATON_HELD } else { BATON_HELD_BY_OTHER };
                        self.held.add(system, key, error);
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

    /// After a step: what ground truth says happened to the baton, for the verdict.
    pub fn observe_outcome(&mut self) {
        // Lifted: held by the giver alone, its bottom at least half the lift above the floor.
        if !self.outcome.lifted
            && self.sim.holder().is_some_and(|h| Some(h) == self.giver)
            && self
                .sim
                .truth_pose(&self.app.baton)
                .is_some_and(|p| p.translation.z > 0.5 * self.app.lift_m)
        {
            self.outcome.lifted = true;
        }
        if self.outcome.lifted && !self.outcome.floor_after_pickup && self.sim.baton_on_floor() {
            tracing::debug!(
                "{:7.3} s  the baton touches the floor",
                self.sim.time_secs()
            );
            self.outcome.floor_after_pickup = true;
        }
    }

    /// The metrics of the run so far, with `wall_secs` as the wall-clock time it took.
    pub fn metrics(&self, wall_secs: f64) -> RunMetrics {
        let (sim, app, outcome, progress) = (&self.sim, &self.app, &self.outcome, &self.progress);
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
        tracing::debug!("{verdict:?}");
        let failure_reason = progress.failure.clone().or_else(|| {
            (!progress.finished(app, sim_secs) && progress.failure.is_none()).then(|| {
                format!(
                    "{}: the run ended before the handover was done",
                    progress.phase.name()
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
            handover_success: progress.handed_over && verdict.held_by_receiver_at_end,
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
            transport: None,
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
