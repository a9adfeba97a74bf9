//! What the handover writes to the Rerun recording (a no-op when the recorder is disabled).
//!
//! Entity paths: `world/truth/<frame>` (ground truth), `world/<view>/<frame>` (each view's
//! estimate), `world/<view>/laser/points` and `.../detection`, `model/graph`,
//! `errors/<view>/<frame>` (position error, m), `log/topology`. Frame names are written with
//! `_` for spaces.

use worldmodel::{Pose, World};

use super::HandoverConfig;
use super::control::Robot;
use crate::Recorder;

const TRUTH: [u8; 4] = [200, 200, 200, 255];
const VIEW_COLOURS: [[u8; 4]; 3] = [[230, 120, 40, 200], [60, 140, 230, 200], [90, 200, 90, 200]];

fn entity(name: &str) -> String {
    name.replace(' ', "_")
}

fn colour(view_index: usize) -> [u8; 4] {
    VIEW_COLOURS[view_index % VIEW_COLOURS.len()]
}

/// The shapes: a box per base, a cylinder for the baton, for the truth and every view.
pub fn static_scene(recorder: &mut Recorder, sim_config: &sim::SimConfig, app: &HandoverConfig) {
    recorder.set_time_secs(0.0);
    let base = &sim_config.youbot.base;
    let half = [base.length_m / 2.0, base.width_m / 2.0, base.height_m / 2.0];
    let prefixes: Vec<(String, [u8; 4])> = std::iter::once(("world/truth".to_string(), TRUTH))
        .chain(
            app.robots
                .iter()
                .enumerate()
                .map(|(i, r)| (format!("world/{}", r.system), colour(i))),
        )
        .collect();
    for (prefix, c) in &prefixes {
        for r in &app.robots {
            // The base frame is on the floor: lift the box to its height (relative transform).
            let body = format!("{prefix}/{}/body", entity(&r.base));
            recorder.log_pose(
                &body,
                &Pose::translation(0.0, 0.0, base.clearance_m + half[2]),
            );
            recorder.log_box(&body, half, *c);
        }
        // The baton frame is at its bottom: centre the cylinder on the pole.
        let body = format!("{prefix}/{}/body", entity(&app.baton));
        recorder.log_pose(
            &body,
            &Pose::translation(0.0, 0.0, sim_config.baton.length_m / 2.0),
        );
        recorder.log_cylinder(
            &body,
            sim_config.baton.diameter_m / 2.0,
            sim_config.baton.length_m,
            *c,
        );
    }
}

/// The logical model as a graph: frames as nodes, relations and observations as edges.
pub fn model_graph(recorder: &mut Recorder, world: &World, t: f64) {
    recorder.set_time_secs(t);
    let model = world.model();
    let nodes: Vec<String> = (0..model.frame_count())
        .map(|i| model.frame_name(worldmodel::FrameId(i as u32)).to_string())
        .collect();
    let mut edges: Vec<(String, String, String)> = model
        .relations()
        .map(|(_, r)| {
            (
                model.frame_name(r.from).to_string(),
                model.frame_name(r.to).to_string(),
                r.kind.name().to_string(),
            )
        })
        .collect();
    edges.extend(model.observations().map(|(_, o)| {
        (
            model.frame_name(o.from).to_string(),
            model.frame_name(o.to).to_string(),
            format!("observation {}", o.sensor),
        )
    }));
    recorder.log_graph("model/graph", &nodes, &edges);
}

/// A topology change: the text log and the new graph.
pub fn topology(recorder: &mut Recorder, world: &World, t: f64, change: &str) {
    recorder.set_time_secs(t);
    recorder.log_text("log/topology", "INFO", change);
    model_graph(recorder, world, t);
}

/// One laser scan: its points (as the sensor saw them, placed with the truth) and the
/// detection (placed with the view's own estimate of the sensor).
pub fn scan(
    recorder: &mut Recorder,
    t: f64,
    sim: &sim::World,
    robot: &Robot,
    _scan: &sim::LaserScan,
    detection: Option<&nalgebra::Vector3<f64>>,
    world: &World,
) {
    if !recorder.is_enabled() {
        return;
    }
    recorder.set_time_secs(t);
    let system = &robot.spec.system;
    let points: Vec<[f64; 3]> = sim
        .laser_points_in_origin(robot.sim_index)
        .iter()
        .map(|p| [p.x, p.y, p.z])
        .collect();
    recorder.log_points(
        &format!("world/{system}/laser/points"),
        &points,
        [250, 80, 80, 255],
        0.01,
    );
    let origin_from_sensor = world.pose(system, "Origin", &robot.spec.sensor).ok();
    let detected: Vec<[f64; 3]> = match (detection, origin_from_sensor) {
        (Some(d), Some(pose)) => {
            let p = pose * nalgebra::Point3::from(*d);
            vec![[p.x, p.y, p.z]]
        }
        _ => Vec::new(),
    };
    recorder.log_points(
        &format!("world/{system}/laser/detection"),
        &detected,
        [255, 255, 0, 255],
        0.03,
    );
}

/// Ground truth and every view's estimate of the tracked frames, and their errors.
pub fn tick(
    recorder: &mut Recorder,
    t: f64,
    sim: &sim::World,
    world: &World,
    app: &HandoverConfig,
    frames: &[String],
) {
    if !recorder.is_enabled() {
        return;
    }
    recorder.set_time_secs(t);
    for frame in frames {
        if let Some(truth) = sim.truth_pose(frame) {
            recorder.log_pose(&format!("world/truth/{}", entity(frame)), &truth);
        }
        for view in world.views() {
            let estimate: Option<Pose> = world.pose(view.system(), &app.origin, frame).ok();
            if let Some(estimate) = estimate {
                recorder.log_pose(
                    &format!("world/{}/{}", view.system(), entity(frame)),
                    &estimate,
                );
                if let Some(truth) = sim.truth_pose(frame) {
                    let error = (estimate.translation.vector - truth.translation.vector).norm();
                    recorder.log_scalar(
                        &format!("errors/{}/{}", view.system(), entity(frame)),
                        error,
                    );
                }
            }
        }
    }
}
