//! [`SimConfig::validate`]: typed errors naming the parameter.

use std::collections::BTreeSet;

use super::{PoseConfig, SimConfig, TimingConfig};
use crate::{Error, Result};

/// Number of arm joints of a youBot.
const ARM_JOINTS: usize = 5;
/// Refuse scans with more rays than this (a typo in `step_rad` would stall the simulation).
const MAX_LASER_RAYS: f64 = 100_000.0;
/// The physics step's range, seconds: 0.1 ms (10 kHz; a 45 s handover is 450 000 steps) to
/// 20 ms (50 Hz; the explicit traction forces and the 5 mm finger clearance need finer).
const DT_SECS_RANGE: [f64; 2] = [1e-4, 0.02];
/// Most solver iterations Rapier is asked for (the shipped files use 2-4; more only costs).
const MAX_SOLVER_ITERATIONS: usize = 64;
/// A baton is upright when its axis is within this of the vertical, rad (0.06°).
const UPRIGHT_TOLERANCE_RAD: f64 = 1e-3;
/// A robot start is planar when its z, roll and pitch are within this of zero (m, rad).
const PLANAR_TOLERANCE: f64 = 1e-9;
/// Relative slack when comparing a rate with the physics rate (`1/dt` is rounded).
const RATE_SLACK: f64 = 1e-9;

pub(super) fn validate(c: &SimConfig) -> Result<()> {
    let [dt_lo, dt_hi] = DT_SECS_RANGE;
    in_range("sim.dt_secs", c.dt_secs, dt_lo, dt_hi)?;
    in_range("sim.gravity_mps2", c.gravity_mps2, 0.0, 100.0)?;
    non_negative(
        "sim.contact_recycle_distance_m",
        c.contact_recycle_distance_m,
    )?;
    if !(1..=MAX_SOLVER_ITERATIONS).contains(&c.solver_iterations) {
        return Err(Error::invalid(
            "sim.solver_iterations",
            format!("must be in 1..={MAX_SOLVER_ITERATIONS}"),
        ));
    }

    // Frames and ids must be unique; collect them first, then check references.
    let mut frames = Names::default();
    frames.add("sim.frames.origin", &c.frames.origin)?;
    frames.add("sim.frames.tracking_origin", &c.frames.tracking_origin)?;
    pose(
        "sim.frames.tracking_origin_in_origin",
        &c.frames.tracking_origin_in_origin,
    )?;
    frames.add("sim.baton.frame", &c.baton.frame)?;
    let mut systems = Names::default();
    let mut robot_names = Names::default();
    let mut sensors = Names::default();

    if c.robots.is_empty() {
        return Err(Error::invalid("sim.robots", "needs at least one robot"));
    }
    for (i, r) in c.robots.iter().enumerate() {
        let p = format!("sim.robots[{i}]");
        ids(&mut robot_names, &format!("{p}.name"), r.robot_name())?;
        if r.system.trim().is_empty() {
            return Err(Error::invalid(format!("{p}.system"), "must not be empty"));
        }
        // Several robots may deliver to one system.
        systems.0.insert(r.system.clone());
        pose(&format!("{p}.start_in_origin"), &r.start_in_origin)?;
        planar(&format!("{p}.start_in_origin"), &r.start_in_origin)?;
        let f = &r.frames;
        frames.add(&format!("{p}.frames.base"), &f.base)?;
        frames.add(&format!("{p}.frames.start"), &f.start)?;
        frames.add(&format!("{p}.frames.marker"), &f.marker)?;
        frames.add(&format!("{p}.frames.laser"), &f.laser)?;
        frames.add(&format!("{p}.frames.gripper"), &f.gripper)?;
        if f.arm_links.len() != ARM_JOINTS {
            return Err(Error::invalid(
                format!("{p}.frames.arm_links"),
                format!("needs {ARM_JOINTS} names, has {}", f.arm_links.len()),
            ));
        }
        for (j, name) in f.arm_links.iter().enumerate() {
            frames.add(&format!("{p}.frames.arm_links[{j}]"), name)?;
        }
        for (j, q) in r.initial_arm_rad.iter().enumerate() {
            finite(&format!("{p}.initial_arm_rad[{j}]"), *q)?;
        }
        if let Some(w) = r.initial_gripper_m {
            in_range(
                &format!("{p}.initial_gripper_m"),
                w,
                0.0,
                c.gripper_opening_m(),
            )?;
        }
        if let Some(o) = &r.odometry {
            let q = format!("{p}.odometry");
            ids(&mut sensors, &format!("{q}.sensor"), &o.sensor)?;
            non_negative(&format!("{q}.angle_noise_rad"), o.angle_noise_rad)?;
            for (k, e) in o.radius_error.iter().enumerate() {
                in_range(&format!("{q}.radius_error[{k}]"), *e, -0.5, 0.5)?;
            }
        }
        if let Some(l) = &r.laser {
            let q = format!("{p}.laser");
            ids(&mut sensors, &format!("{q}.sensor"), &l.sensor)?;
            in_range(
                &format!("{q}.fov_rad"),
                l.fov_rad,
                0.0,
                std::f64::consts::TAU,
            )?;
            positive(&format!("{q}.step_rad"), l.step_rad)?;
            if l.fov_rad / l.step_rad > MAX_LASER_RAYS {
                return Err(Error::invalid(
                    format!("{q}.step_rad"),
                    format!("more than {MAX_LASER_RAYS} rays per scan"),
                ));
            }
            non_negative(&format!("{q}.min_range_m"), l.min_range_m)?;
            positive(&format!("{q}.max_range_m"), l.max_range_m)?;
            if l.max_range_m <= l.min_range_m {
                return Err(Error::invalid(
                    format!("{q}.max_range_m"),
                    "must exceed min_range_m",
                ));
            }
            non_negative(&format!("{q}.range_noise_m"), l.range_noise_m)?;
        }
        if let Some(a) = &r.arm_encoders {
            let q = format!("{p}.arm_encoders");
            if a.sensors.len() != ARM_JOINTS {
                return Err(Error::invalid(
                    format!("{q}.sensors"),
                    format!("needs {ARM_JOINTS} ids, has {}", a.sensors.len()),
                ));
            }
            for (j, s) in a.sensors.iter().enumerate() {
                ids(&mut sensors, &format!("{q}.sensors[{j}]"), s)?;
            }
            non_negative(&format!("{q}.noise_rad"), a.noise_rad)?;
        }
        if let Some(e) = &r.gripper_encoder {
            let q = format!("{p}.gripper_encoder");
            if e.sensors.len() != 2 {
                return Err(Error::invalid(
                    format!("{q}.sensors"),
                    format!("needs 2 ids (one per finger), has {}", e.sensors.len()),
                ));
            }
            for (j, s) in e.sensors.iter().enumerate() {
                ids(&mut sensors, &format!("{q}.sensors[{j}]"), s)?;
            }
            non_negative(&format!("{q}.noise_m"), e.noise_m)?;
        }
        if let Some(k) = &r.compass {
            let q = format!("{p}.compass");
            ids(&mut sensors, &format!("{q}.sensor"), &k.sensor)?;
            non_negative(&format!("{q}.noise_rad"), k.noise_rad)?;
        }
    }
    for (i, r) in c.ranging.iter().enumerate() {
        for (k, s) in r.senders.iter().enumerate() {
            frames.add(&format!("sim.ranging[{i}].senders[{k}].frame"), &s.frame)?;
        }
    }

    for (parameter, t) in c.timings() {
        timing(c, &parameter, t)?;
    }
    youbot(c)?;
    baton(c)?;
    ground(c)?;

    for (i, r) in c.robots.iter().enumerate() {
        let shared = r.arm_encoders.iter().flat_map(|a| a.shared_with.iter());
        for (j, s) in shared.enumerate() {
            let q = format!("sim.robots[{i}].arm_encoders.shared_with[{j}]");
            systems.require_system(&q, s)?;
        }
    }
    if let Some(v) = &c.vicon {
        non_negative("sim.vicon.position_noise_m", v.position_noise_m)?;
        non_negative("sim.vicon.rotation_noise_rad", v.rotation_noise_rad)?;
        for (i, s) in v.receivers.iter().enumerate() {
            systems.require_system(&format!("sim.vicon.receivers[{i}]"), s)?;
        }
        for (i, m) in v.markers.iter().enumerate() {
            ids(
                &mut sensors,
                &format!("sim.vicon.markers[{i}].sensor"),
                &m.sensor,
            )?;
            frames.require(&format!("sim.vicon.markers[{i}].frame"), &m.frame)?;
        }
    }
    for (i, r) in c.ranging.iter().enumerate() {
        let p = format!("sim.ranging[{i}]");
        systems.require_system(&format!("{p}.system"), &r.system)?;
        frames.require(&format!("{p}.frame"), &r.frame)?;
        non_negative(&format!("{p}.noise_m"), r.noise_m)?;
        for (k, s) in r.senders.iter().enumerate() {
            ids(&mut sensors, &format!("{p}.senders[{k}].sensor"), &s.sensor)?;
            for (d, v) in s.xyz.iter().enumerate() {
                finite(&format!("{p}.senders[{k}].xyz[{d}]"), *v)?;
            }
        }
    }
    Ok(())
}

fn youbot(c: &SimConfig) -> Result<()> {
    let b = &c.youbot.base;
    positive("sim.youbot.base.length_m", b.length_m)?;
    positive("sim.youbot.base.width_m", b.width_m)?;
    positive("sim.youbot.base.height_m", b.height_m)?;
    non_negative("sim.youbot.base.clearance_m", b.clearance_m)?;
    positive("sim.youbot.base.mass_kg", b.mass_kg)?;
    positive("sim.youbot.base.max_speed_mps", b.max_speed_mps)?;
    positive("sim.youbot.base.max_yaw_rate_radps", b.max_yaw_rate_radps)?;
    let w = &c.youbot.wheels;
    positive("sim.youbot.wheels.radius_m", w.radius_m)?;
    positive("sim.youbot.wheels.half_wheelbase_m", w.half_wheelbase_m)?;
    positive("sim.youbot.wheels.half_track_m", w.half_track_m)?;
    positive("sim.youbot.wheels.max_speed_radps", w.max_speed_radps)?;
    positive("sim.youbot.wheels.max_accel_radps2", w.max_accel_radps2)?;
    positive("sim.youbot.wheels.traction_gain_nspm", w.traction_gain_nspm)?;
    non_negative("sim.youbot.wheels.friction", w.friction)?;
    // Traction forces are explicit: the slip velocity must decay, not oscillate, within a
    // step. Along x all four wheels act with n·n = 1/2 each: 2·k·dt/m < 1.
    let decay = 2.0 * w.traction_gain_nspm * c.dt_secs / b.mass_kg;
    if decay >= 1.0 {
        return Err(Error::invalid(
            "sim.youbot.wheels.traction_gain_nspm",
            format!("2·gain·dt/mass = {decay:.2} must stay below 1 (explicit traction forces)"),
        ));
    }
    pose("sim.youbot.marker_in_base", &c.youbot.marker_in_base)?;
    pose("sim.youbot.laser_in_base", &c.youbot.laser_in_base)?;

    let a = &c.youbot.arm;
    pose("sim.youbot.arm.base_in_base", &a.base_in_base)?;
    pose("sim.youbot.arm.gripper_in_last", &a.gripper_in_last)?;
    if a.joints.len() != ARM_JOINTS {
        return Err(Error::invalid(
            "sim.youbot.arm.joints",
            format!("needs {ARM_JOINTS} joints, has {}", a.joints.len()),
        ));
    }
    for (j, jc) in a.joints.iter().enumerate() {
        let p = format!("sim.youbot.arm.joints[{j}]");
        pose(&format!("{p}.origin"), &jc.origin)?;
        let n = jc.axis.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !n.is_finite() || n < 1e-9 {
            return Err(Error::invalid(
                format!("{p}.axis"),
                "must be a finite non-zero vector",
            ));
        }
        finite(&format!("{p}.lower_rad"), jc.lower_rad)?;
        finite(&format!("{p}.upper_rad"), jc.upper_rad)?;
        if jc.upper_rad < jc.lower_rad {
            return Err(Error::invalid(
                format!("{p}.upper_rad"),
                "is below lower_rad",
            ));
        }
        positive(&format!("{p}.max_rate_radps"), jc.max_rate_radps)?;
        if let Some(a) = jc.max_accel_radps2 {
            positive(&format!("{p}.max_accel_radps2"), a)?;
        }
    }
    if let Some(r) = a.link_radius_m {
        positive("sim.youbot.arm.link_radius_m", r)?;
    }
    for (i, r) in c.robots.iter().enumerate() {
        for (j, (q, jc)) in r.initial_arm_rad.iter().zip(&a.joints).enumerate() {
            in_range(
                &format!("sim.robots[{i}].initial_arm_rad[{j}]"),
                *q,
                jc.lower_rad,
                jc.upper_rad,
            )?;
        }
    }
    let g = &c.youbot.gripper;
    positive("sim.youbot.gripper.stroke_m", g.stroke_m)?;
    positive("sim.youbot.gripper.max_rate_mps", g.max_rate_mps)?;
    for (k, h) in g.finger_half_extents_m.iter().enumerate() {
        positive(
            &format!("sim.youbot.gripper.finger_half_extents_m[{k}]"),
            *h,
        )?;
    }
    finite("sim.youbot.gripper.finger_centre_z_m", g.finger_centre_z_m)?;
    non_negative("sim.youbot.gripper.friction", g.friction)?;
    positive(
        "sim.youbot.gripper.contact_distance_m",
        g.contact_distance_m,
    )?;
    if let Some(f) = g.grip_force_n {
        positive("sim.youbot.gripper.grip_force_n", f)?;
    }
    if let Some(mu) = g.grip_friction {
        non_negative("sim.youbot.gripper.grip_friction", mu)?;
    }
    if let Some(k) = g.pad_stiffness_npm {
        positive("sim.youbot.gripper.pad_stiffness_npm", k)?;
    }
    if let Some(h) = g.palm_half_extents_m {
        for (k, v) in h.iter().enumerate() {
            positive(&format!("sim.youbot.gripper.palm_half_extents_m[{k}]"), *v)?;
        }
    }
    Ok(())
}

fn baton(c: &SimConfig) -> Result<()> {
    let b = &c.baton;
    positive("sim.baton.diameter_m", b.diameter_m)?;
    positive("sim.baton.length_m", b.length_m)?;
    positive("sim.baton.mass_kg", b.mass_kg)?;
    non_negative("sim.baton.friction", b.friction)?;
    in_range("sim.baton.restitution", b.restitution, 0.0, 1.0)?;
    pose("sim.baton.pose_in_origin", &b.pose_in_origin)?;
    positive("sim.baton.floor_tolerance_m", b.floor_tolerance_m)?;
    baton_standing(c)?;
    let opening_m = c.gripper_opening_m();
    if b.diameter_m >= opening_m {
        return Err(Error::BatonWiderThanGripper {
            parameter: "sim.baton.diameter_m".into(),
            diameter_m: b.diameter_m,
            opening_m,
        });
    }
    Ok(())
}

/// The baton stands on the floor (its bottom within `floor_tolerance_m` above it), upright,
/// and clear of every robot's footprint (the base box at its start pose).
fn baton_standing(c: &SimConfig) -> Result<()> {
    let b = &c.baton;
    let key = "sim.baton.pose_in_origin";
    let z = b.pose_in_origin.xyz[2];
    if !(0.0..=b.floor_tolerance_m).contains(&z) {
        return Err(Error::invalid(
            format!("{key}.xyz"),
            format!(
                "z = {z} m: the baton must stand on the floor (0 <= z <= floor_tolerance_m = {})",
                b.floor_tolerance_m
            ),
        ));
    }
    let axis = b.pose_in_origin.to_pose().rotation * nalgebra::Vector3::z();
    let tilt_rad = axis.z.clamp(-1.0, 1.0).acos();
    if tilt_rad > UPRIGHT_TOLERANCE_RAD {
        return Err(Error::invalid(
            format!("{key}.rpy"),
            format!(
                "the baton is tilted {tilt_rad} rad; it must stand upright (within {UPRIGHT_TOLERANCE_RAD} rad)"
            ),
        ));
    }
    let base = &c.youbot.base;
    let radius_m = 0.5 * b.diameter_m;
    for (i, r) in c.robots.iter().enumerate() {
        let start = r.start_in_origin.to_pose();
        let p =
            start.inverse_transform_point(&nalgebra::Point3::from(b.pose_in_origin.translation()));
        let dx = (p.x.abs() - 0.5 * base.length_m).max(0.0);
        let dy = (p.y.abs() - 0.5 * base.width_m).max(0.0);
        if dx.hypot(dy) <= radius_m {
            return Err(Error::invalid(
                format!("{key}.xyz"),
                format!(
                    "the baton stands inside the footprint of robot `{}` (sim.robots[{i}].start_in_origin)",
                    r.robot_name()
                ),
            ));
        }
    }
    Ok(())
}

/// A robot starts on the floor, level: z, roll and pitch zero.
fn planar(parameter: &str, p: &PoseConfig) -> Result<()> {
    let off = [
        ("xyz", p.xyz[2], "z"),
        ("rpy", p.rpy[0], "roll"),
        ("rpy", p.rpy[1], "pitch"),
    ];
    for (key, v, what) in off {
        if v.abs() > PLANAR_TOLERANCE {
            return Err(Error::invalid(
                format!("{parameter}.{key}"),
                format!("{what} = {v}: a robot starts on the floor, level (z, roll, pitch 0)"),
            ));
        }
    }
    Ok(())
}

fn ground(c: &SimConfig) -> Result<()> {
    non_negative("sim.ground.friction", c.ground.friction)
}

/// A set of names, refusing repeats (frames) or unknown references.
#[derive(Default)]
struct Names(BTreeSet<String>);

impl Names {
    fn add(&mut self, parameter: &str, name: &str) -> Result<()> {
        if name.trim().is_empty() {
            return Err(Error::invalid(parameter, "must not be empty"));
        }
        if !self.0.insert(name.to_string()) {
            return Err(Error::DuplicateFrame {
                parameter: parameter.into(),
                frame: name.into(),
            });
        }
        Ok(())
    }

    fn require(&self, parameter: &str, name: &str) -> Result<()> {
        if self.0.contains(name) {
            Ok(())
        } else {
            Err(Error::UnknownFrame {
                parameter: parameter.into(),
                frame: name.into(),
            })
        }
    }
}

/// Adds a system or sensor id (unique, non-empty); `require` on such a set names systems.
fn ids(set: &mut Names, parameter: &str, id: &str) -> Result<()> {
    set.add(parameter, id).map_err(|e| match e {
        Error::DuplicateFrame { parameter, frame } => Error::DuplicateId {
            parameter,
            id: frame,
        },
        other => other,
    })
}

impl Names {
    fn require_system(&self, parameter: &str, system: &str) -> Result<()> {
        self.require(parameter, system)
            .map_err(|_| Error::UnknownSystem {
                parameter: parameter.into(),
                system: system.into(),
            })
    }
}

fn finite(parameter: &str, v: f64) -> Result<()> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(Error::invalid(parameter, format!("{v} is not finite")))
    }
}

fn positive(parameter: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::invalid(parameter, format!("{v} must be positive")))
    }
}

fn non_negative(parameter: &str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(Error::invalid(
            parameter,
            format!("{v} must not be negative"),
        ))
    }
}

fn in_range(parameter: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(Error::invalid(
            parameter,
            format!("{v} is outside [{lo}, {hi}]"),
        ))
    }
}

fn pose(parameter: &str, p: &PoseConfig) -> Result<()> {
    if p.is_finite() {
        Ok(())
    } else {
        Err(Error::invalid(parameter, "has a non-finite component"))
    }
}

/// A sensor's timing: at most one reading per physics step (a sensor reads the simulated
/// state, which changes only at steps; a higher rate would repeat readings).
fn timing(c: &SimConfig, parameter: &str, t: &TimingConfig) -> Result<()> {
    let rate = format!("{parameter}.rate_hz");
    positive(&rate, t.rate_hz)?;
    let physics_hz = 1.0 / c.dt_secs;
    if t.rate_hz > physics_hz * (1.0 + RATE_SLACK) {
        return Err(Error::invalid(
            rate,
            format!(
                "{} Hz is above the physics rate 1/dt_secs = {physics_hz} Hz (one reading per step at most)",
                t.rate_hz
            ),
        ));
    }
    non_negative(&format!("{parameter}.latency_secs"), t.latency_secs)?;
    non_negative(&format!("{parameter}.jitter_secs"), t.jitter_secs)?;
    for (i, [t0, t1]) in t.dropouts.iter().enumerate() {
        let p = format!("{parameter}.dropouts[{i}]");
        finite(&p, *t0)?;
        finite(&p, *t1)?;
        if t1 < t0 {
            return Err(Error::invalid(p, "ends before it starts"));
        }
    }
    Ok(())
}
