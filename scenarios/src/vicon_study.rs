//! The time-aware estimator measured on one simulated youBot (issue 7, Part 3):
//!
//! - [`vicon_outage_study`]: the paper's Vicon-failure claim (§6.1). One run, a 2 s Vicon
//!   outage during which the robot stops; the same samples feed the fine-grained model of
//!   Fig. 6 (`assets/youbot_fig6.toml`) and the Vicon-only model of Fig. 7
//!   (`assets/youbot_fig7.toml`), both on the time-aware estimator.
//! - [`vicon_delay_study`]: Vicon delayed 150 ± 50 ms (`assets/vicon_delay.toml`); the same
//!   samples feed the fine-grained model once on the cycle and once on the time-aware
//!   estimator.
//!
//! Errors are the distance between the estimated and the true position of the base
//! (`Origin → youBot`) at the present simulation time. The estimators read samples only.

use anyhow::Context;
use nalgebra::Vector3;
use worldmodel::{Error as ModelError, EstimatorKind, World};

/// Start of the Vicon outage in the outage study's sim file, seconds.
pub const OUTAGE_START_SECS: f64 = 4.0;
/// End of the Vicon outage, seconds.
pub const OUTAGE_END_SECS: f64 = 6.0;
/// When the robot stops (inside the outage), seconds.
pub const STOP_SECS: f64 = 4.5;
/// The forward speed before the stop, m/s.
pub const SPEED_MPS: f64 = 0.3;

/// Mean and maximum of a position error, metres.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PositionError {
    /// Mean, m.
    pub mean_m: f64,
    /// Maximum, m.
    pub max_m: f64,
    /// Number of control steps measured.
    pub count: usize,
}

impl PositionError {
    fn add(&mut self, e: f64) {
        #[allow(clippy::cast_precision_loss)]
        let n = self.count as f64;
        self.mean_m = (self.mean_m * n + e) / (n + 1.0);
        self.max_m = self.max_m.max(e);
        self.count += 1;
    }
}

/// The two figures of one study: the model (or estimator) that should win and the other.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StudyFigures {
    /// Outage: the Fig. 6 model; delay: the time-aware estimator.
    pub better: PositionError,
    /// Outage: the Fig. 7 model; delay: the cycle estimator.
    pub worse: PositionError,
}

fn load(path: &str) -> anyhow::Result<(String, sim::SimConfig)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {path}"))?;
    let config = sim::SimConfig::from_toml_str_checked(&text, path)?;
    Ok((text, config))
}

fn model_world(path: &str) -> anyhow::Result<World> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {path}"))?;
    Ok(World::from_model(worldmodel::parse_model(&text, path)?))
}

/// Delivers a sample to a world if its sensor is part of its model; late samples the cycle
/// estimator refuses are skipped.
fn deliver(world: &mut World, receiver: &str, sample: &worldmodel::Sample) -> anyhow::Result<()> {
    if world.model().observation_of(&sample.sensor).is_err() {
        return Ok(());
    }
    match world.push_sample(receiver, sample.clone()) {
        Ok(()) | Err(ModelError::StaleSample { .. }) => Ok(()),
        Err(e) => Err(e).context("a simulated sample was refused"),
    }
}

fn present_error(world: &World, truth: &Vector3<f64>, t_secs: f64) -> anyhow::Result<f64> {
    let kind = world.model().estimator_of("youbot");
    let pose = if kind == EstimatorKind::Cycle {
        world.pose("youbot", "Origin", "youBot")
    } else {
        world.pose_at("youbot", "Origin", "youBot", t_secs)
    };
    let pose = pose.with_context(|| format!("no estimate of youBot at t = {t_secs:.3} s"))?;
    Ok((pose.translation.vector - truth).norm())
}

/// Runs `sim_path`'s simulation for `duration_secs` with the base twist `drive(t)`, feeds
/// every sample to both worlds and accumulates their present-time errors while
/// `measure(t)`.
fn run(
    sim_path: &str,
    worlds: &mut [World; 2],
    duration_secs: f64,
    drive: impl Fn(f64) -> [f64; 3],
    measure: impl Fn(f64) -> bool,
) -> anyhow::Result<StudyFigures> {
    let (_, config) = load(sim_path)?;
    let mut sim = sim::World::new(&config)?;
    let robot = sim.robot_index("youbot").context("robot `youbot`")?;
    let mut figures = StudyFigures::default();
    let mut last_cmd = [f64::NAN; 3];
    while sim.time_secs() < duration_secs {
        let cmd = drive(sim.time_secs());
        if cmd != last_cmd {
            sim.set_base_twist(robot, cmd[0], cmd[1], cmd[2])?;
            last_cmd = cmd;
        }
        let out = sim.step();
        let t = sim.time_secs();
        for d in &out.samples {
            for w in worlds.iter_mut() {
                deliver(w, &d.receiver, &d.sample)?;
            }
        }
        if !measure(t) {
            continue;
        }
        let truth = sim
            .truth_pose("youBot")
            .context("truth of youBot")?
            .translation
            .vector;
        let [a, b] = &*worlds;
        let ea = present_error(a, &truth, t).context("first world")?;
        let eb = present_error(b, &truth, t).context("second world")?;
        figures.better.add(ea);
        figures.worse.add(eb);
    }
    Ok(figures)
}

/// The Vicon-failure claim: runs `youbot_fig6.toml`'s simulation (the robot drives forward
/// at [`SPEED_MPS`] from 0.5 s and stops at [`STOP_SECS`], inside the outage
/// [[`OUTAGE_START_SECS`], [`OUTAGE_END_SECS`]]) and returns the errors over the outage of
/// the Fig. 6 model (`better`) and the Fig. 7 model (`worse`).
///
/// # Errors
/// Unreadable files, a refused sample, or no estimate during the outage.
pub fn vicon_outage_study(fig6_path: &str, fig7_path: &str) -> anyhow::Result<StudyFigures> {
    let mut worlds = [model_world(fig6_path)?, model_world(fig7_path)?];
    run(
        fig6_path,
        &mut worlds,
        OUTAGE_END_SECS + 0.5,
        |t| {
            if (0.5..STOP_SECS).contains(&t) {
                [SPEED_MPS, 0.0, 0.0]
            } else {
                [0.0; 3]
            }
        },
        |t| t > OUTAGE_START_SECS && t <= OUTAGE_END_SECS,
    )
}

/// Delayed Vicon: runs `vicon_delay.toml` (Vicon 150 ± 50 ms late) for 12 s with the robot
/// driving forward at [`SPEED_MPS`] on alternating turns (±0.3 rad/s, 3 s each) and returns
/// the present-time errors from 2 s on of the time-aware (`better`) and the cycle (`worse`)
/// estimator on the file's model.
///
/// # Errors
/// Unreadable file, a refused sample, or no estimate.
pub fn vicon_delay_study(path: &str) -> anyhow::Result<StudyFigures> {
    let mut time_aware = model_world(path)?;
    time_aware.set_estimator("youbot", EstimatorKind::TimeAware)?;
    let mut cycle = model_world(path)?;
    cycle.set_estimator("youbot", EstimatorKind::Cycle)?;
    let mut worlds = [time_aware, cycle];
    run(
        path,
        &mut worlds,
        12.0,
        |t| {
            if t < 0.5 {
                [0.0; 3]
            } else {
                #[allow(clippy::cast_possible_truncation)]
                let leg = ((t - 0.5) / 3.0).floor() as i64;
                let wz = if leg % 2 == 0 { 0.3 } else { -0.3 };
                [SPEED_MPS, 0.0, wz]
            }
        },
        |t| t >= 2.0,
    )
}
