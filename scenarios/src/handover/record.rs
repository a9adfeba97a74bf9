//! What the handover writes to the Rerun recording (a no-op when the recorder is disabled),
//! and what each estimate is measured against (shared with the metrics).
//!
//! Entity paths follow the frame hierarchy, so a robot or a view toggles as one subtree:
//!
//! - `world/truth/<base>` the simulated base (`body` box, four `wheels`), under it the arm
//!   joint frames nested as the kinematic chain goes (`<joint 1>/<joint 2>/…/<gripper>`, each
//!   with its `link` capsule), the gripper's `fingers` at their simulated poses, the Vicon
//!   `<marker>` and the laser `<sensor>`; `world/truth/<start>` the Start Positions (axes);
//!   `world/truth/<baton>`.
//! - `world/<view>/…` the same frames as the view estimates them, as translucent ghosts in
//!   the view's colour (the frames the view cannot estimate are left out); its
//!   `laser/points` and `laser/detection`.
//! - `errors/<view>/<frame>` the position error of the view's estimate against what the
//!   estimate stands for ([`truth_of_estimate`]), `drift/<start>` the odometry drift
//!   ([`odometry_drift_m`]), `model/graph`, `log/topology`.
//!
//! Frame names are written with `_` for spaces.

use std::collections::BTreeSet;

use nalgebra::{Point3, Vector3};
use worldmodel::{Pose, World};

use super::HandoverConfig;
use super::control::Robot;
use crate::{Layout, Recorder};

const BODY: [u8; 4] = [175, 175, 180, 255];
const WHEEL: [u8; 4] = [45, 45, 50, 255];
const ARM: [u8; 4] = [245, 150, 30, 255];
const FINGER: [u8; 4] = [70, 70, 75, 255];
/// The spokes drawn across each wheel (the cylinder alone would not show it turn).
const SPOKE: [u8; 4] = [205, 205, 210, 255];
const BATON: [u8; 4] = [235, 205, 40, 255];
const MARKER: [u8; 4] = [250, 250, 250, 255];
/// Each view's ghost colour (alpha: translucent).
const VIEW_COLOURS: [[u8; 4]; 3] = [[240, 110, 30, 90], [40, 130, 240, 90], [70, 200, 90, 90]];

/// Radius of a drawn arm link, m.
const LINK_RADIUS_M: f64 = 0.03;
/// Radius of a drawn Vicon marker, m.
const MARKER_RADIUS_M: f64 = 0.02;
/// Length of the axes drawn for a Start Position, m.
const AXES_M: f64 = 0.3;

fn entity(name: &str) -> String {
    crate::entity_path(&[name])
}

/// One robot's frames as drawn: the simulator's names (ground truth has them all).
#[derive(Debug)]
struct RobotFrames {
    base: String,
    start: String,
    marker: String,
    sensor: String,
    /// The arm joint frames, base to tip, then the gripper.
    chain: Vec<String>,
    gripper: String,
    sim_index: usize,
}

/// What the recording draws, and which static shapes have been logged so far.
#[derive(Debug)]
pub struct Drawing {
    robots: Vec<RobotFrames>,
    baton: String,
    origin: String,
    views: Vec<String>,
    half_base_m: [f64; 3],
    base_lift_m: f64,
    wheels: Vec<(Pose, f64, f64)>,
    /// Wheel centres in the base frame (front-left, front-right, rear-left, rear-right) and
    /// the wheel radius, m.
    wheel_centres_m: Vec<Vector3<f64>>,
    wheel_radius_m: f64,
    finger_half_m: [f64; 3],
    baton_radius_m: f64,
    baton_length_m: f64,
    /// Paths of the link capsules logged so far (each once, when both its ends are known).
    links_logged: BTreeSet<String>,
    /// The entity paths under `world/truth` (first) and under each view's `world/<view>`,
    /// built once: a recorded frame logs some sixty entities.
    layers: Vec<Layer>,
    /// Per robot: the truth's `…/wheels/spokes` and `drift/<start>`.
    spokes: Vec<String>,
    drift: Vec<String>,
    /// The tracked frames that `errors` was built for; per view, their `errors/<view>/<frame>`.
    errors_for: Vec<String>,
    errors: Vec<Vec<String>>,
}

/// The entity paths of the truth or of one view.
#[derive(Debug)]
struct Layer {
    /// `world/truth` or `world/<view>`.
    prefix: String,
    robots: Vec<RobotPaths>,
    /// `<prefix>/<baton>`.
    baton: String,
}

/// The entity paths of one robot under a layer's prefix.
#[derive(Debug)]
struct RobotPaths {
    base: String,
    /// `<base>/<marker>`, `<base>/<sensor>`.
    fixed: [String; 2],
    /// `<prefix>/<start>`.
    start: String,
    /// The chain's paths for each set of known chain frames met so far (it rarely changes).
    chains: Vec<ChainPaths>,
}

/// The paths of a robot's chain when the frames marked in `known` are known: each frame
/// nested under the last known one.
#[derive(Debug)]
struct ChainPaths {
    known: Vec<bool>,
    /// Per chain frame: its path (empty when unknown).
    frames: Vec<String>,
    /// Per chain frame: the path of the link that ends there (`<frame>/mount` for the first
    /// joint, which stands on the base; else the parent's `link`), and whether it has been
    /// looked up in [`Drawing::links_logged`] yet.
    links: Vec<(String, bool)>,
    /// `<gripper>/fingers`, when the gripper is known.
    fingers: Option<String>,
}

impl ChainPaths {
    fn new(robot: &RobotFrames, base_path: &str, known: &[bool]) -> Self {
        let mut parent = base_path.to_string();
        let mut frames = Vec::with_capacity(known.len());
        let mut links = Vec::with_capacity(known.len());
        let mut fingers = None;
        for (k, (name, known)) in robot.chain.iter().zip(known).enumerate() {
            if !known {
                frames.push(String::new());
                links.push((String::new(), true));
                continue;
            }
            let path = format!("{parent}/{}", entity(name));
            let link = if k == 0 {
                format!("{path}/mount")
            } else {
                format!("{parent}/link")
            };
            links.push((link, false));
            if *name == robot.gripper {
                fingers = Some(format!("{path}/fingers"));
            }
            parent.clone_from(&path);
            frames.push(path);
        }
        Self {
            known: known.to_vec(),
            frames,
            links,
            fingers,
        }
    }
}

impl Layer {
    fn new(prefix: String, robots: &[RobotFrames], baton: &str) -> Self {
        let robots = robots
            .iter()
            .map(|r| {
                let base = format!("{prefix}/{}", entity(&r.base));
                RobotPaths {
                    fixed: [&r.marker, &r.sensor].map(|f| format!("{base}/{}", entity(f))),
                    start: format!("{prefix}/{}", entity(&r.start)),
                    base,
                    chains: Vec::new(),
                }
            })
            .collect();
        Self {
            baton: format!("{prefix}/{}", entity(baton)),
            prefix,
            robots,
        }
    }
}

impl Drawing {
    /// The drawing of a run: frames from the simulation's configuration, views from the
    /// application's robots.
    pub fn new(sim_config: &sim::SimConfig, app: &HandoverConfig, sim: &sim::World) -> Self {
        let robots = sim_config
            .robots
            .iter()
            .filter_map(|r| {
                let f = &r.frames;
                let mut chain = f.arm_links.clone();
                chain.push(f.gripper.clone());
                Some(RobotFrames {
                    base: f.base.clone(),
                    start: f.start.clone(),
                    marker: f.marker.clone(),
                    sensor: f.laser.clone(),
                    chain,
                    gripper: f.gripper.clone(),
                    sim_index: sim.robot_index(r.robot_name())?,
                })
            })
            .collect::<Vec<RobotFrames>>();
        let views: Vec<String> = {
            let mut views: Vec<String> = Vec::new();
            for r in &sim_config.robots {
                if !views.contains(&r.system) {
                    views.push(r.system.clone());
                }
            }
            views
        };
        let layers = std::iter::once("world/truth".to_string())
            .chain(views.iter().map(|v| format!("world/{}", entity(v))))
            .map(|prefix| Layer::new(prefix, &robots, &app.baton))
            .collect();
        let spokes = robots
            .iter()
            .map(|r| format!("world/truth/{}/wheels/spokes", entity(&r.base)))
            .collect();
        let drift = robots
            .iter()
            .map(|r| format!("drift/{}", entity(&r.start)))
            .collect();
        let y = &sim_config.youbot;
        let b = &y.base;
        let w = &y.wheels;
        // Wheels: cylinders with their axis along the base's y axis.
        let axle = nalgebra::UnitQuaternion::from_axis_angle(
            &Vector3::x_axis(),
            std::f64::consts::FRAC_PI_2,
        );
        let wheel_centres_m: Vec<Vector3<f64>> =
            [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)]
                .iter()
                .map(|(sx, sy)| {
                    Vector3::new(
                        sx * w.half_wheelbase_m,
                        sy * (w.half_track_m + 0.5 * w.radius_m),
                        w.radius_m,
                    )
                })
                .collect();
        let wheels = wheel_centres_m
            .iter()
            .map(|c| {
                (
                    Pose::from_parts(nalgebra::Translation3::from(*c), axle),
                    w.radius_m,
                    0.6 * w.radius_m,
                )
            })
            .collect();
        Self {
            robots,
            baton: app.baton.clone(),
            origin: app.origin.clone(),
            views,
            half_base_m: [b.length_m / 2.0, b.width_m / 2.0, b.height_m / 2.0],
            base_lift_m: b.clearance_m + b.height_m / 2.0,
            wheels,
            wheel_centres_m,
            wheel_radius_m: w.radius_m,
            finger_half_m: y.gripper.finger_half_extents_m,
            baton_radius_m: sim_config.baton.diameter_m / 2.0,
            baton_length_m: sim_config.baton.length_m,
            links_logged: BTreeSet::new(),
            layers,
            spokes,
            drift,
            errors_for: Vec::new(),
            errors: Vec::new(),
        }
    }

    /// The `errors/<view>/<frame>` paths of `tracked`, per view (built again only when
    /// `tracked` changes).
    fn errors_of(&mut self, tracked: &[String]) -> &[Vec<String>] {
        if self.errors_for != tracked {
            self.errors_for = tracked.to_vec();
            self.errors = self
                .views
                .iter()
                .map(|view| {
                    tracked
                        .iter()
                        .map(|frame| crate::entity_path(&["errors", view, frame]))
                        .collect()
                })
                .collect();
        }
        &self.errors
    }

    /// The layout: the 3D world, the graph and log, one error plot per view, the drift plot.
    pub fn layout(&self) -> Layout {
        Layout {
            views: self.views.clone(),
            drift_plot: true,
        }
    }
}

/// The layout and the shapes that never change: bodies, wheels, markers, the baton, for the
/// truth and (translucent) for every view.
pub fn static_scene(recorder: &mut Recorder, drawing: &Drawing) {
    if !recorder.is_enabled() {
        return;
    }
    recorder.send_layout(&drawing.layout());
    recorder.set_static(true);
    // The truth's layer first, then one per view.
    let prefixes = drawing
        .layers
        .iter()
        .enumerate()
        .map(|(i, layer)| (&layer.prefix, i.checked_sub(1).map(view_colour)));
    let body_box = (
        Pose::translation(0.0, 0.0, drawing.base_lift_m),
        drawing.half_base_m,
    );
    for (prefix, ghost) in prefixes {
        for r in &drawing.robots {
            let base = format!("{prefix}/{}", entity(&r.base));
            recorder.log_boxes(&format!("{base}/body"), &[body_box], ghost.unwrap_or(BODY));
            recorder.log_cylinders(
                &format!("{base}/wheels"),
                &drawing.wheels,
                ghost.unwrap_or(WHEEL),
            );
            recorder.log_points(
                &format!("{base}/{}", entity(&r.marker)),
                &[[0.0; 3]],
                ghost.unwrap_or(MARKER),
                MARKER_RADIUS_M,
            );
        }
        // The baton frame is at its bottom: the cylinder is centred on the pole.
        recorder.log_cylinders(
            &format!("{prefix}/{}", entity(&drawing.baton)),
            &[(
                Pose::translation(0.0, 0.0, drawing.baton_length_m / 2.0),
                drawing.baton_radius_m,
                drawing.baton_length_m,
            )],
            ghost.unwrap_or(BATON),
        );
    }
    recorder.set_static(false);
}

fn view_colour(view_index: usize) -> [u8; 4] {
    VIEW_COLOURS[view_index % VIEW_COLOURS.len()]
}

/// The logical model as a graph: frames as nodes, relations and observations as edges.
pub fn model_graph(recorder: &mut Recorder, world: &World, t: f64) {
    if !recorder.is_enabled() {
        return;
    }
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
    if !recorder.is_enabled() {
        return;
    }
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
    detection: Option<&Vector3<f64>>,
    world: &World,
) {
    if !recorder.is_enabled() {
        return;
    }
    recorder.set_time_secs(t);
    let system = entity(&robot.spec.name);
    let Some(index) = sim.robot_index(&robot.spec.name) else {
        return;
    };
    let points: Vec<[f64; 3]> = sim
        .laser_points_in_origin(index)
        .iter()
        .map(|p| [p.x, p.y, p.z])
        .collect();
    recorder.log_points(
        &format!("world/{system}/laser/points"),
        &points,
        [250, 70, 70, 255],
        0.008,
    );
    let origin_from_sensor = world.pose(&robot.system, "Origin", &robot.spec.sensor).ok();
    let detected: Vec<[f64; 3]> = match (detection, origin_from_sensor) {
        (Some(d), Some(pose)) => {
            let p = pose * Point3::from(*d);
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

/// What an estimate of `frame` in Origin stands for, from ground truth: for a robot's Start
/// Position, the odometry frame — the true base pose composed with the inverse of the
/// odometry reading (`origin_from_base ∘ base_from_start`); for every other frame its true
/// pose.
pub fn truth_of_estimate(sim: &sim::World, app: &HandoverConfig, frame: &str) -> Option<Pose> {
    match app.robots.iter().find(|r| r.start == frame) {
        Some(r) => {
            let robot = sim.robot_index(&r.name)?;
            Some(sim.truth_pose(&r.base)? * sim.truth_odometry(robot)?.inverse())
        }
        None => sim.truth_pose(frame),
    }
}

/// The odometry drift of the robot whose Start Position is `start`: the distance of its true
/// odometry frame ([`truth_of_estimate`]) from the true start pose, m.
pub fn odometry_drift_m(sim: &sim::World, app: &HandoverConfig, start: &str) -> Option<f64> {
    let odometry_frame = truth_of_estimate(sim, app, start)?;
    let true_start = sim.truth_pose(start)?;
    Some((odometry_frame.translation.vector - true_start.translation.vector).norm())
}

/// Logs the frames of `robot` under layer `layer` (0 the truth, then the views) as `pose_of`
/// (a pose in Origin, or `None`) places them, nested along the chain; capsules for links
/// whose ends are known, fingers when `gripper_from_fingers` gives their poses in the gripper
/// frame. Returns the base pose it placed them from.
fn robot_frames(
    recorder: &mut Recorder,
    drawing: &mut Drawing,
    (layer, robot): (usize, usize),
    pose_of: &dyn Fn(&str) -> Option<Pose>,
    colour: [u8; 4],
    gripper_from_fingers: Option<[Pose; 2]>,
) -> Option<Pose> {
    let Drawing {
        robots,
        layers,
        links_logged,
        base_lift_m,
        half_base_m,
        finger_half_m,
        ..
    } = drawing;
    let r = robots.get(robot)?;
    let paths = layers.get_mut(layer)?.robots.get_mut(robot)?;
    let origin_from_base = pose_of(&r.base)?;
    recorder.log_pose(&paths.base, &origin_from_base);
    for (fixed, path) in [&r.marker, &r.sensor].into_iter().zip(&paths.fixed) {
        if let Some(p) = pose_of(fixed) {
            recorder.log_pose(path, &(origin_from_base.inverse() * p));
        }
    }
    // The chain: each frame relative to the last one the view knows.
    let poses: Vec<Option<Pose>> = r.chain.iter().map(|name| pose_of(name)).collect();
    let index = match paths.chains.iter().position(|c| {
        c.known
            .iter()
            .copied()
            .eq(poses.iter().map(Option::is_some))
    }) {
        Some(index) => index,
        None => {
            let known: Vec<bool> = poses.iter().map(Option::is_some).collect();
            paths.chains.push(ChainPaths::new(r, &paths.base, &known));
            paths.chains.len() - 1
        }
    };
    let chain = &mut paths.chains[index];
    let mut parent_pose = origin_from_base;
    let mut new_links: Vec<(usize, [f64; 3])> = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        let Some(pose) = *pose else {
            continue;
        };
        let parent_from_frame = parent_pose.inverse() * pose;
        recorder.log_pose(&chain.frames[k], &parent_from_frame);
        // The link of the parent joint runs from its origin to this frame's origin; the
        // first joint stands on the base's top.
        let (link, checked) = &mut chain.links[k];
        if !*checked {
            *checked = true;
            if !links_logged.contains(link.as_str()) {
                let v = parent_from_frame.translation.vector;
                let end = if k == 0 {
                    let top = *base_lift_m + half_base_m[2];
                    // In the joint's own frame: down to the base top, joint origin at 0.
                    let down = pose.inverse().rotation
                        * (origin_from_base.rotation * Vector3::new(0.0, 0.0, top - v.z));
                    [down.x, down.y, down.z]
                } else {
                    [v.x, v.y, v.z]
                };
                new_links.push((k, end));
            }
        }
        parent_pose = pose;
    }
    if !new_links.is_empty() {
        recorder.set_static(true);
        for (k, end) in new_links {
            let link = &chain.links[k].0;
            recorder.log_capsules(link, &[([0.0; 3], end)], LINK_RADIUS_M, colour);
            links_logged.insert(link.clone());
        }
        recorder.set_static(false);
    }
    if let (Some(path), Some(fingers)) = (&chain.fingers, gripper_from_fingers) {
        let boxes = fingers.map(|f| (f, *finger_half_m));
        let finger_colour = if colour == ARM { FINGER } else { colour };
        recorder.log_boxes(path, &boxes, finger_colour);
    }
    Some(origin_from_base)
}

/// Two crossed spokes across each wheel of `robot`'s true base, turned by the simulated
/// wheel joint angles about the axle (the base's y axis), so the wheels visibly roll.
fn wheel_spokes(recorder: &mut Recorder, drawing: &Drawing, robot: usize, sim: &sim::World) {
    let (Some(r), Some(path)) = (drawing.robots.get(robot), drawing.spokes.get(robot)) else {
        return;
    };
    let Ok(angles) = sim.wheel_angles_rad(r.sim_index) else {
        return;
    };
    let radius = drawing.wheel_radius_m;
    // Slightly wider than the wheel (0.6 r) so they show on both faces.
    let (long, across, thin) = (0.9 * radius, 0.33 * radius, 0.12 * radius);
    let spokes: Vec<(Pose, [f64; 3])> = drawing
        .wheel_centres_m
        .iter()
        .zip(angles)
        .flat_map(|(centre, angle)| {
            let pose = Pose::from_parts(
                nalgebra::Translation3::from(*centre),
                nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angle),
            );
            [(pose, [long, across, thin]), (pose, [thin, across, long])]
        })
        .collect();
    recorder.log_boxes(path, &spokes, SPOKE);
}

/// One recorded frame at time `t`: ground truth and every view's estimates of the robots,
/// the arms, the baton and the Start Positions; the position errors and the odometry drift.
pub fn frame(
    recorder: &mut Recorder,
    drawing: &mut Drawing,
    t: f64,
    sim: &sim::World,
    world: &World,
    app: &HandoverConfig,
    tracked: &[String],
) {
    if !recorder.is_enabled() {
        return;
    }
    recorder.set_time_secs(t);
    let truth = |name: &str| sim.truth_pose(name);
    // The fingers at their simulated poses in the gripper: the truth draws them so, and each
    // view's ghost carries them at the same opening (no view estimates the opening).
    let gripper_from_fingers: Vec<Option<[Pose; 2]>> = drawing
        .robots
        .iter()
        .map(|r| {
            let gripper_from_origin = sim.truth_pose(&r.gripper)?.inverse();
            let fingers = sim.truth_finger_poses(r.sim_index).ok()?;
            Some(fingers.map(|f| gripper_from_origin * f))
        })
        .collect();
    for robot in 0..drawing.robots.len() {
        let fingers = gripper_from_fingers.get(robot).copied().flatten();
        robot_frames(recorder, drawing, (0, robot), &truth, ARM, fingers);
        wheel_spokes(recorder, drawing, robot, sim);
        let start = &drawing.robots[robot].start;
        if let Some(p) = sim.truth_pose(start) {
            recorder.log_axes(&drawing.layers[0].robots[robot].start, &p, AXES_M);
        }
        if let Some(drift) = odometry_drift_m(sim, app, start) {
            recorder.log_scalar(&drawing.drift[robot], drift);
        }
    }
    if let Some(p) = sim.truth_pose(&drawing.baton) {
        recorder.log_pose(&drawing.layers[0].baton, &p);
    }
    let origin = drawing.origin.clone();
    for i in 0..drawing.views.len() {
        let view = drawing.views[i].clone();
        let estimate = |name: &str| world.pose(&view, &origin, name).ok();
        let layer = i + 1;
        // What this frame estimated already (bases, Start Positions, the baton), for the
        // errors of the tracked frames.
        let mut estimated: Vec<[Option<Pose>; 2]> = Vec::with_capacity(drawing.robots.len());
        for robot in 0..drawing.robots.len() {
            let fingers = gripper_from_fingers.get(robot).copied().flatten();
            let colour = view_colour(i);
            let base = robot_frames(
                recorder,
                drawing,
                (layer, robot),
                &estimate,
                colour,
                fingers,
            );
            let start = estimate(&drawing.robots[robot].start);
            if let Some(p) = &start {
                recorder.log_axes(&drawing.layers[layer].robots[robot].start, p, AXES_M);
            }
            estimated.push([base, start]);
        }
        let baton = estimate(&drawing.baton);
        if let Some(p) = &baton {
            recorder.log_pose(&drawing.layers[layer].baton, p);
        }
        let estimate_of = |frame: &str| -> Option<Pose> {
            if frame == drawing.baton {
                return baton;
            }
            for (r, [base, start]) in drawing.robots.iter().zip(&estimated) {
                if r.base == frame {
                    return *base;
                }
                if r.start == frame {
                    return *start;
                }
            }
            estimate(frame)
        };
        let errors: Vec<Option<f64>> = tracked
            .iter()
            .map(|frame| {
                let e = estimate_of(frame)?;
                let truth = truth_of_estimate(sim, app, frame)?;
                Some((e.translation.vector - truth.translation.vector).norm())
            })
            .collect();
        let paths = &drawing.errors_of(tracked)[i];
        for (path, error) in paths.iter().zip(errors) {
            if let Some(error) = error {
                recorder.log_scalar(path, error);
            }
        }
    }
}
