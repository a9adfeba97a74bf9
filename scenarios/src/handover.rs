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
use control::{Phase, Robot};

use crate::{ErrorAccumulator, HandoverOptions, Recorder, RunMetrics};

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
    let mut sim_config = sim::SimConfig::from_toml_str(&text, &file)?;
    let app = HandoverConfig::from_toml_str(&text, &file)?;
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
    let wall = Instant::now();
    let Scenario {
        name,
        app,
        sim_config,
        model,
    } = load(options)?;
    let duration_secs = options.duration_secs.unwrap_or(app.duration_secs);
    let mut sim = sim::World::new(&sim_config)?;
    let mut world = World::from_model(model);
    let mut robots = app
        .robots
        .iter()
        .map(|spec| Robot::new(spec.clone(), world.model(), &sim, &sim_config.youbot.arm))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let giver = robots
        .iter()
        .position(|r| r.spec.system == app.giver)
        .context("giver")?;
    let receiver = robots
        .iter()
        .position(|r| r.spec.system == app.receiver)
        .context("receiver")?;
    let frames = tracked_frames(&app);
    let mut errors = ErrorAccumulator::new();
    let mut phase = Phase::Approach {
        settled_since: None,
    };
    let mut outcome = control::Outcome::default();
    let control_every = (1.0 / (app.control_rate_hz * sim.dt_secs()))
        .round()
        .max(1.0) as u64;
    let record_every = (0.1 / sim.dt_secs()).round().max(1.0) as u64;
    record::static_scene(recorder, &sim_config, &app);
    record::model_graph(recorder, &world, 0.0);
    let mut step: u64 = 0;
    while sim.time_secs() < duration_secs {
        let out = sim.step();
        step += 1;
        let t = sim.time_secs();
        for delivery in out.samples {
            match world.push_sample(&delivery.receiver, delivery.sample) {
                Ok(()) => {}
                // Vicon over WiFi arrives out of order at times: the cycle estimator keeps
                // only the newest sample of a sensor.
                Err(ModelError::StaleSample { .. }) => {}
                Err(e) => return Err(e).context("a simulated sample was refused"),
            }
        }
        for scan in &out.scans {
            let system = scan.receiver.clone();
            let mid = control::handover_point(&world, &app, &robots, &system);
            let Some(r) = robots
                .iter_mut()
                .find(|r| r.spec.system == system && r.spec.laser == scan.sensor)
            else {
                continue;
            };
            let expected = r.expected_baton_in(&world, &app, &r.spec.sensor, mid);
            let detection = expected.and_then(|e| {
                sim::detect_pole(scan, &e, app.baton_diameter_m, &sim_config.pole_detection)
            });
            if let Some(centre) = detection {
                let sample =
                    Sample::new(scan.stamp_secs, &scan.sensor, Measurement::Position(centre));
                match world.push_sample(&scan.receiver, sample) {
                    Ok(()) => r.last_detection_secs = Some(scan.stamp_secs),
                    Err(ModelError::StaleSample { .. }) => {}
                    Err(e) => return Err(e).context("a pole detection was refused"),
                }
            }
            record::scan(recorder, t, &sim, r, scan, detection.as_ref(), &world);
        }
        if step.is_multiple_of(control_every) {
            let before = std::mem::discriminant(&phase);
            let changes = control::tick(
                &app,
                &mut world,
                &mut sim,
                &mut robots,
                (giver, receiver),
                &mut phase,
                &mut outcome,
                t,
            )?;
            for change in &changes {
                record::topology(recorder, &world, t, change);
            }
            if std::mem::discriminant(&phase) != before
                && std::env::var_os("HANDOVER_TRACE").is_some()
            {
                eprintln!("{t:7.3} s  {phase:?}  holder {:?}", sim.holder());
            }
            for view in world.views() {
                for frame in &frames {
                    let (Ok(origin), Ok(f)) =
                        (world.model().frame(&app.origin), world.model().frame(frame))
                    else {
                        continue;
                    };
                    if let (Ok(estimate), Some(truth)) =
                        (view.pose(world.model(), origin, f), sim.truth_pose(frame))
                    {
                        let error = (estimate.translation.vector - truth.translation.vector).norm();
                        errors.add(view.system(), frame, error);
                    }
                }
            }
        }
        if outcome.lifted && sim.baton_on_floor() {
            outcome.floor_after_pickup = true;
        }
        if step.is_multiple_of(record_every) {
            record::tick(recorder, t, &sim, &world, &app, &frames);
        }
    }
    recorder.flush();
    let sim_secs = sim.time_secs();
    let wall_secs = wall.elapsed().as_secs_f64();
    let holder = sim
        .holder()
        .and_then(|i| sim.robot_system(i).map(str::to_string));
    let handover_success =
        outcome.handed_over && outcome.apart && holder.as_deref() == Some(app.receiver.as_str());
    Ok(RunMetrics {
        scenario: name,
        seed: sim_config.seed,
        success: handover_success && outcome.lifted && !outcome.floor_after_pickup,
        handover_success,
        baton_on_floor_at_end: sim.baton_on_floor(),
        sim_secs,
        wall_secs,
        real_time_factor: crate::real_time_factor(sim_secs, wall_secs),
        errors: errors.stats(),
    })
}
