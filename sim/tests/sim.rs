//! Integration tests of the simulator: the "must show" list of issue 3.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may panic

use nalgebra::{Point3, Vector3};
use sim::{Error, SimConfig, World};
use worldmodel::{Measurement, Pose, yaw_of};

const HANDOVER: &str = include_str!("../../assets/handover.toml");

fn config() -> SimConfig {
    SimConfig::from_toml_str(HANDOVER, "handover.toml").unwrap()
}

fn run_for(world: &mut World, secs: f64) {
    let end = world.time_secs() + secs;
    while world.time_secs() < end - 1e-9 {
        world.step();
    }
}

/// Moves the grasp point of `robot` along a straight line (in its base frame) to `to`,
/// horizontal approach, at `speed_mps`, using the arm model's inverse kinematics.
fn move_gripper(
    world: &mut World,
    robot: usize,
    from: Vector3<f64>,
    to: Vector3<f64>,
    speed_mps: f64,
) {
    let steps = ((to - from).norm() / (speed_mps * world.dt_secs()))
        .ceil()
        .max(1.0) as usize;
    for k in 1..=steps {
        let p = from + (to - from) * (k as f64 / steps as f64);
        let q = world
            .arm_model()
            .horizontal_grasp_angles(&p)
            .expect("reachable");
        world.set_arm_targets(robot, q).unwrap();
        world.step();
    }
    // Let the servos settle.
    run_for(world, 0.3);
}

fn baton_point(world: &World, height_m: f64) -> Vector3<f64> {
    let b = world.truth_pose("Baton").unwrap();
    (b * Point3::new(0.0, 0.0, height_m)).coords
}

fn in_base(world: &World, base: &str, p_in_origin: &Vector3<f64>) -> Vector3<f64> {
    let b = world.truth_pose(base).unwrap();
    b.inverse_transform_point(&Point3::from(*p_in_origin))
        .coords
}

/// Swings the arm of `robot` to a horizontal pose 8 cm short of the baton at
/// `grasp_height_m` (from `rise_m` above it, if not zero), approaches along its base x,
/// closes, and waits for the grasp.
fn grasp_baton(world: &mut World, robot: usize, base: &str, grasp_height_m: f64, rise_m: f64) {
    grasp_baton_off_centre(world, robot, base, grasp_height_m, rise_m, 0.0);
}

/// [`grasp_baton`] with the grasp point `lateral_m` beside the baton axis (base y), as an
/// imprecise estimate would put it.
fn grasp_baton_off_centre(
    world: &mut World,
    robot: usize,
    base: &str,
    grasp_height_m: f64,
    rise_m: f64,
    lateral_m: f64,
) {
    world.open_gripper(robot).unwrap();
    let off = Vector3::new(0.0, lateral_m, 0.0);
    let target = in_base(world, base, &baton_point(world, grasp_height_m)) + off;
    let pre = Vector3::new(target.x - 0.08, target.y, target.z);
    let safe = pre + Vector3::new(0.0, 0.0, rise_m);
    let q = world.arm_model().horizontal_grasp_angles(&safe).unwrap();
    world.set_arm_targets(robot, q).unwrap();
    run_for(world, 2.5);
    if rise_m > 0.0 {
        move_gripper(world, robot, safe, pre, 0.1);
    }
    let target = in_base(world, base, &baton_point(world, grasp_height_m)) + off;
    move_gripper(world, robot, pre, target, 0.05);
    world.close_gripper(robot).unwrap();
    let end = world.time_secs() + 5.0;
    while world.time_secs() < end && !world.holders().contains(&robot) {
        world.step();
    }
    assert!(
        world.holders().contains(&robot),
        "robot {robot} did not grasp"
    );
}

fn gripper_from_baton(world: &World, gripper: &str) -> Pose {
    world.truth_pose(gripper).unwrap().inverse() * world.truth_pose("Baton").unwrap()
}

#[test]
fn base_drives_one_metre_forward_then_sideways_within_two_centimetres() {
    let mut c = config();
    c.baton.pose_in_origin.xyz = [3.0, -3.0, 0.0]; // out of the way
    let mut world = World::new(&c).unwrap();
    let a = world.robot_index("youbot_a").unwrap();
    let drive_leg = |world: &mut World, target: [f64; 2]| {
        let end = world.time_secs() + 8.0;
        while world.time_secs() < end {
            let p = world.truth_pose("youBot A").unwrap();
            let e = p.rotation.inverse()
                * Vector3::new(
                    target[0] - p.translation.x,
                    target[1] - p.translation.y,
                    0.0,
                );
            let mut v = e * 1.5;
            if v.norm() > 0.4 {
                v *= 0.4 / v.norm();
            }
            world
                .set_base_twist(a, v.x, v.y, -2.0 * yaw_of(&p))
                .unwrap();
            world.step();
        }
    };
    drive_leg(&mut world, [1.0, 0.0]);
    drive_leg(&mut world, [1.0, 1.0]);
    let truth = world.truth_pose("youBot A").unwrap();
    let error = (truth.translation.vector - Vector3::new(1.0, 1.0, 0.0)).norm();
    println!("drive: end error {error:.5} m");
    assert!(error < 0.02, "ground truth ends {error} m from the target");
}

/// Planar pose `(x, y, yaw)` after moving with a constant body twist whose integral is
/// `(u, v, w)` (metres, metres, radians), from the identity: the closed form of the
/// exponential map of SE(2).
fn constant_twist_pose(u: f64, v: f64, w: f64) -> [f64; 3] {
    if w.abs() < 1e-12 {
        return [u, v, 0.0];
    }
    let (s, c) = w.sin_cos();
    [(u * s - v * (1.0 - c)) / w, (u * (1.0 - c) + v * s) / w, w]
}

/// `a ∘ b` of planar poses.
fn compose(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    let (s, c) = a[2].sin_cos();
    [
        a[0] + c * b[0] - s * b[1],
        a[1] + s * b[0] + c * b[1],
        a[2] + b[2],
    ]
}

#[test]
fn odometry_of_three_open_loop_legs_matches_the_closed_form_of_the_wheel_kinematics() {
    // Independent reference, by hand. youBot mecanum wheels (FL, FR, RL, RR), radius r,
    // l = half wheelbase + half track. Inverse kinematics of a body twist (vx, vy, wz):
    //   ω_FL = (vx − vy − l·wz)/r, ω_FR = (vx + vy + l·wz)/r,
    //   ω_RL = (vx + vy − l·wz)/r, ω_RR = (vx − vy + l·wz)/r;
    // forward kinematics of wheel travels d_i = r·Δθ_i:
    //   Δx = (d_FL + d_FR + d_RL + d_RR)/4, Δy = (−d_FL + d_FR + d_RL − d_RR)/4,
    //   Δψ = (−d_FL + d_FR − d_RL + d_RR)/(4·l).
    // Each leg commands a twist whose four wheel speeds have the same magnitude, 6 rad/s
    // (forward 0.3 m/s, turning 6·r/l rad/s, sideways 0.3 m/s), for N = 360 steps, then
    // zero until the wheels stand. The motors ramp at 20 rad/s² = 1/6 rad/s per step, all
    // four alike: 36 steps up, 36 down, the trapezoid integration of the ramps adding
    // exactly what a jump would: each wheel turns σ_i · 6 rad/s · N·dt = σ_i · 18 rad.
    // Odometry takes each increment × (1 + ε_i) (its radius errors): within a leg the
    // increments keep their ratios, so its body twist is constant and the leg's pose is the
    // closed form of a constant twist; the legs compose. Encoder noise (0.002 rad a reading)
    // telescopes: ≈ r · 0.002 = 0.1 mm.
    let mut c = config();
    c.baton.pose_in_origin.xyz = [3.0, -3.0, 0.0]; // out of the way
    c.robots[1].start_in_origin.xyz = [-4.0, 4.0, 0.0];
    let eps = c.robots[0].odometry.as_ref().unwrap().radius_error;
    let w = &c.youbot.wheels;
    let (r, l) = (w.radius_m, w.half_wheelbase_m + w.half_track_m);
    assert_eq!(w.max_accel_radps2, 20.0, "the ramp assumed above");
    c.dt_secs = 1.0 / 120.0; // the step the ramp above assumes
    let omega = 6.0;
    let legs = [
        [omega * r, 0.0, 0.0],
        [0.0, 0.0, omega * r / l],
        [0.0, omega * r, 0.0],
    ];
    let n_steps = 360;
    let mut world = World::new(&c).unwrap();
    let a = world.robot_index("youbot_a").unwrap();
    let mut expected = [0.0; 3];
    let mut ideal = [0.0; 3];
    for [vx, vy, wz] in legs {
        let speeds = [
            (vx - vy - l * wz) / r,
            (vx + vy + l * wz) / r,
            (vx + vy - l * wz) / r,
            (vx - vy + l * wz) / r,
        ];
        assert!(speeds.iter().all(|s| (s.abs() - omega).abs() < 1e-12));
        let before = world.wheel_angles_rad(a).unwrap();
        world.set_base_twist(a, vx, vy, wz).unwrap();
        for _ in 0..n_steps {
            world.step();
        }
        world.set_base_twist(a, 0.0, 0.0, 0.0).unwrap();
        run_for(&mut world, 0.5);
        let after = world.wheel_angles_rad(a).unwrap();
        let turned: Vec<f64> = speeds
            .iter()
            .map(|s| s * n_steps as f64 * c.dt_secs)
            .collect();
        for i in 0..4 {
            assert!(
                ((after[i] - before[i]) - turned[i]).abs() < 1e-9,
                "wheel {i} turned {} rad, by hand {}",
                after[i] - before[i],
                turned[i]
            );
        }
        let travel = |scale: &dyn Fn(usize) -> f64| -> [f64; 3] {
            let d: Vec<f64> = (0..4).map(|i| r * turned[i] * scale(i)).collect();
            constant_twist_pose(
                (d[0] + d[1] + d[2] + d[3]) / 4.0,
                (-d[0] + d[1] + d[2] - d[3]) / 4.0,
                (-d[0] + d[1] - d[2] + d[3]) / (4.0 * l),
            )
        };
        expected = compose(expected, travel(&|i| 1.0 + eps[i]));
        ideal = compose(ideal, travel(&|_| 1.0));
    }
    let odo = world.truth_odometry(a).unwrap();
    let got = [odo.translation.x, odo.translation.y, yaw_of(&odo)];
    let error = (got[0] - expected[0]).hypot(got[1] - expected[1]);
    let drift = (expected[0] - ideal[0]).hypot(expected[1] - ideal[1]);
    println!(
        "odometry: ({:.5}, {:.5}, {:.5}) vs closed form ({:.5}, {:.5}, {:.5}): {error:.6} m; \
         radius errors drift it {drift:.4} m from the ideal ({:.4}, {:.4}, {:.4})",
        got[0], got[1], got[2], expected[0], expected[1], expected[2], ideal[0], ideal[1], ideal[2]
    );
    assert!(drift > 0.005, "the radius errors must make it drift");
    assert!(
        error < 0.001,
        "odometry {got:?} vs closed form {expected:?}"
    );
    assert!(
        (got[2] - expected[2]).abs() < 0.001,
        "yaw {} vs {}",
        got[2],
        expected[2]
    );
}

/// A world with A at the origin, the baton `baton_x` m ahead of A's laser, B parked at `b`.
fn laser_world(baton_x: f64, b: [f64; 2]) -> World {
    let mut c = config();
    c.baton.pose_in_origin.xyz = [0.30 + baton_x, 0.0, 0.0];
    c.robots[1].start_in_origin.xyz = [b[0], b[1], 0.0];
    c.robots[1].start_in_origin.rpy = [0.0; 3];
    World::new(&c).unwrap()
}

/// Pole detections over 1 s of scans, expecting the pole at `expected_in_origin`.
fn detections(world: &mut World, expected_in_origin: Vector3<f64>) -> Vec<Option<Vector3<f64>>> {
    let c = config();
    let mut out = Vec::new();
    let end = world.time_secs() + 1.0;
    while world.time_secs() < end {
        for scan in world.step().scans {
            if scan.sensor != "laser_a" {
                continue;
            }
            let sensor = world.truth_pose("Sensor A").unwrap();
            let expected = sensor
                .inverse_transform_point(&Point3::from(expected_in_origin))
                .coords;
            out.push(sim::detect_pole(
                &scan,
                &expected,
                c.baton.diameter_m,
                &sim::PoleDetectionConfig {
                    search_radius_m: 0.5,
                    cluster_gap_m: 0.03,
                    width_tolerance_m: 0.015,
                    min_points: 2,
                },
            ));
        }
    }
    assert!(out.len() >= 9, "10 Hz scanner");
    out
}

#[test]
fn pole_is_found_within_a_centimetre_at_one_metre_and_not_when_far_outside_range_or_occluded() {
    // 1 m in front of the scanner, the application expects it 10 cm off.
    let mut world = laser_world(1.0, [4.0, 3.0]);
    let truth_in_sensor = |w: &World| {
        let s = w.truth_pose("Sensor A").unwrap();
        let b = baton_point(w, 0.1);
        let p = s.inverse_transform_point(&Point3::from(b)).coords;
        Vector3::new(p.x, p.y, 0.0)
    };
    let expected = baton_point(&world, 0.0) + Vector3::new(0.08, 0.06, 0.0);
    let found = detections(&mut world, expected);
    let truth = truth_in_sensor(&world);
    let errors: Vec<f64> = found
        .iter()
        .map(|f| (f.expect("pole found") - truth).norm())
        .collect();
    let worst = errors.iter().copied().fold(0.0, f64::max);
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    println!(
        "pole at 1 m: mean error {mean:.4} m, worst {worst:.4} m over {} scans",
        errors.len()
    );
    assert!(worst < 0.01, "errors {errors:?}");

    // 3 m away while the application expects it at 1 m: outside the search radius.
    let mut world = laser_world(3.0, [4.0, 3.0]);
    let expected = Vector3::new(1.3, 0.0, 0.0);
    assert!(detections(&mut world, expected).iter().all(Option::is_none));

    // Out of range (6 m > 5.6 m), expected where it is.
    let mut world = laser_world(6.0, [4.0, 3.0]);
    let expected = baton_point(&world, 0.0);
    assert!(detections(&mut world, expected).iter().all(Option::is_none));

    // Hidden behind B (parked between A and the pole); control: found without B.
    let mut world = laser_world(1.7, [1.3, 0.0]);
    let expected = baton_point(&world, 0.0);
    assert!(detections(&mut world, expected).iter().all(Option::is_none));
    let mut world = laser_world(1.7, [4.0, 3.0]);
    assert!(detections(&mut world, expected).iter().all(Option::is_some));
}

#[test]
fn grasped_baton_is_lifted_carried_without_slipping_then_released_and_falls() {
    let mut c = config();
    c.baton.pose_in_origin.xyz = [0.62, 0.0, 0.0];
    let mut world = World::new(&c).unwrap();
    let a = world.robot_index("youbot_a").unwrap();
    run_for(&mut world, 0.5);
    assert!(world.baton_on_floor() && world.holder().is_none());
    grasp_baton(&mut world, a, "youBot A", 0.3, 0.15);
    assert_eq!(world.holder(), Some(a));

    // Lift 10 cm.
    let g = in_base(
        &world,
        "youBot A",
        &world.truth_pose("Gripper A").unwrap().translation.vector,
    );
    move_gripper(&mut world, a, g, g + Vector3::new(0.0, 0.0, 0.1), 0.05);
    let lifted = world.truth_pose("Baton").unwrap().translation.z;
    assert!((lifted - 0.1).abs() < 0.01, "baton bottom at {lifted} m");
    assert!(!world.baton_on_floor());

    // 10 s at 0.3 m/s, from rest and back to rest. The grasp is the shipped friction grasp:
    // it lets go when the force it transmits exceeds 2·μ·F, so this can fail.
    let limit = c
        .youbot
        .gripper
        .friction_limit_n()
        .expect("the shipped grasp can slip");
    let held = gripper_from_baton(&world, "Gripper A");
    let start_x = world.truth_pose("youBot A").unwrap().translation.x;
    world.set_base_twist(a, 0.3, 0.0, 0.0).unwrap();
    let mut slip: f64 = 0.0;
    let mut peak: f64 = 0.0;
    let end = world.time_secs() + 10.0;
    while world.time_secs() < end {
        if world.time_secs() > end - 1.0 {
            world.set_base_twist(a, 0.0, 0.0, 0.0).unwrap();
        }
        world.step();
        peak = peak.max(world.grasp_force_n(a).unwrap());
        let now = gripper_from_baton(&world, "Gripper A");
        slip = slip.max((now.translation.vector - held.translation.vector).norm());
    }
    let travelled = world.truth_pose("youBot A").unwrap().translation.x - start_x;
    // By hand: the wheels ramp at 20 rad/s² (1 m/s² at the rim), so the baton needs at
    // most m·√(g² + a²) = 0.2 · √(9.81² + 1²) = 1.97 N from the grasp, far below the limit.
    let m = c.baton.mass_kg;
    let by_hand = m * c.gravity_mps2.hypot(1.0);
    println!(
        "carry: travelled {travelled:.3} m, max slip {slip:.5} m, peak grasp force {peak:.3} N \
         (by hand {by_hand:.3} N, limit {limit:.1} N)"
    );
    assert!(travelled > 2.6, "travelled {travelled}");
    assert!(
        peak < by_hand + 0.1 * m * c.gravity_mps2,
        "peak {peak} N against {by_hand} N"
    );
    assert!(!world.slipped(a).unwrap(), "it slipped");
    assert!(slip < 0.005, "slip {slip}");
    assert_eq!(world.holder(), Some(a));

    // Stop, release: it falls to the floor.
    world.set_base_twist(a, 0.0, 0.0, 0.0).unwrap();
    run_for(&mut world, 1.0);
    world.open_gripper(a).unwrap();
    world.step();
    assert!(world.holder().is_none());
    run_for(&mut world, 0.1);
    let vz = world.truth_twist("Baton").unwrap().linear.z;
    assert!(vz < -0.3, "falling at {vz} m/s");
    run_for(&mut world, 1.5);
    assert!(
        world.baton_on_floor(),
        "lowest point on the floor after the fall"
    );
}

/// Sets `robot`'s arm so that its grasp point goes to `p_in_origin` (horizontal approach),
/// from the base pose as it is now.
fn aim_at(world: &mut World, robot: usize, base: &str, p_in_origin: &Vector3<f64>) {
    let p = in_base(world, base, p_in_origin);
    let q = world
        .arm_model()
        .horizontal_grasp_angles(&p)
        .expect("reachable");
    world.set_arm_targets(robot, q).unwrap();
}

#[test]
fn handover_while_the_bases_pass_each_other_leaves_the_baton_with_b() {
    let mut c = config();
    c.baton.pose_in_origin.xyz = [0.62, 0.0, 0.0];
    c.robots[1].start_in_origin.xyz = [1.24, 0.0, 0.0]; // facing A (yaw π in the file)
    let limit = c
        .youbot
        .gripper
        .friction_limit_n()
        .expect("the shipped grasp can slip");
    let mut world = World::new(&c).unwrap();
    let (a, b) = (
        world.robot_index("youbot_a").unwrap(),
        world.robot_index("youbot_b").unwrap(),
    );
    grasp_baton(&mut world, a, "youBot A", 0.3, 0.15);
    let g = in_base(
        &world,
        "youBot A",
        &world.truth_pose("Gripper A").unwrap().translation.vector,
    );
    move_gripper(&mut world, a, g, g + Vector3::new(0.0, 0.0, 0.1), 0.05);
    // The handover points stay put in Origin while the bases pass each other: A keeps its
    // grasp point where it is, B reaches in 8 cm higher on the baton, 1 cm beside its axis
    // (an imprecise estimate), along its approach (Origin −x).
    let h_a = world.truth_pose("Gripper A").unwrap().translation.vector;
    let h_b = baton_point(&world, 0.38) + Vector3::new(0.0, 0.01, 0.0);
    let pre_b = h_b + Vector3::new(0.08, 0.0, 0.0);
    world.open_gripper(b).unwrap();
    aim_at(&mut world, b, "youBot B", &pre_b);
    run_for(&mut world, 2.5);

    // A drives along Origin +y, B (facing −x, so its +y is Origin's −y) along Origin −y:
    // 0.08 m/s relative. Each arm holds its handover point against its own base's motion.
    world.set_base_twist(a, 0.0, 0.04, 0.0).unwrap();
    world.set_base_twist(b, 0.0, 0.04, 0.0).unwrap();
    let gap_y = |w: &World| {
        w.truth_pose("youBot A").unwrap().translation.y
            - w.truth_pose("youBot B").unwrap().translation.y
    };
    let gap_start = gap_y(&world);
    let mut peak: [f64; 2] = [0.0; 2];
    let mut on_floor = false;
    let mut step = |world: &mut World, b_target: &Vector3<f64>| {
        aim_at(world, a, "youBot A", &h_a);
        aim_at(world, b, "youBot B", b_target);
        world.step();
        for (k, r) in [a, b].into_iter().enumerate() {
            peak[k] = peak[k].max(world.grasp_force_n(r).unwrap());
        }
        on_floor |= world.baton_on_floor();
    };
    // B reaches in over 1.6 s (5 cm/s), settles 0.3 s.
    let reach_steps = (0.08 / (0.05 * world.dt_secs())).ceil() as usize;
    for k in 1..=reach_steps {
        let t = k as f64 / reach_steps as f64;
        step(&mut world, &(pre_b + (h_b - pre_b) * t));
    }
    let settle_end = world.time_secs() + 0.3;
    while world.time_secs() < settle_end {
        step(&mut world, &h_b);
    }
    // B closes: its first finger stalls on the baton, the other closes; A's hold is not
    // disturbed.
    let in_a = gripper_from_baton(&world, "Gripper A");
    let gap_close = gap_y(&world);
    world.close_gripper(b).unwrap();
    let end = world.time_secs() + 3.0;
    while world.time_secs() < end && world.holders() != vec![a, b] {
        step(&mut world, &h_b);
    }
    assert_eq!(world.holders(), vec![a, b], "both hold it");
    let pushed = (gripper_from_baton(&world, "Gripper A").translation.vector
        - in_a.translation.vector)
        .norm();
    world.open_gripper(a).unwrap();
    let end = world.time_secs() + 0.5;
    while world.time_secs() < end {
        step(&mut world, &h_b);
    }
    let relative_m = (gap_y(&world) - gap_start).abs();
    let during_handover_m = (gap_y(&world) - gap_close).abs();
    println!(
        "handover: bases moved {relative_m:.3} m relative to each other ({during_handover_m:.3} m \
         while B closed and A let go); B's grasp moved the baton in A's gripper by {pushed:.5} m; \
         peak grasp forces A {:.2} N, B {:.2} N (limit {limit:.1} N)",
        peak[0], peak[1]
    );
    assert!(
        during_handover_m > 0.05,
        "the bases must move relative to each other"
    );
    assert!(relative_m > 0.15, "relative motion {relative_m} m");
    assert!(
        pushed < 0.002,
        "B's grasp moved the baton in A's gripper by {pushed} m"
    );
    assert_eq!(world.holder(), Some(b));
    assert!(!world.slipped(a).unwrap() && !world.slipped(b).unwrap());
    assert!(peak[0] < limit && peak[1] < limit, "peaks {peak:?} N");
    assert!(!on_floor, "never on the floor");

    // Both stop; A's open gripper backs off 10 cm; B drives off at 0.2 m/s: the baton goes
    // with B.
    world.set_base_twist(a, 0.0, 0.0, 0.0).unwrap();
    world.set_base_twist(b, 0.0, 0.0, 0.0).unwrap();
    run_for(&mut world, 0.5);
    let g = in_base(
        &world,
        "youBot A",
        &world.truth_pose("Gripper A").unwrap().translation.vector,
    );
    move_gripper(&mut world, a, g, g - Vector3::new(0.1, 0.0, 0.0), 0.1);
    let held = gripper_from_baton(&world, "Gripper B");
    let before = world.truth_pose("Baton").unwrap().translation.vector;
    world.set_base_twist(b, 0.0, 0.2, 0.0).unwrap();
    run_for(&mut world, 3.0);
    let moved = world.truth_pose("Baton").unwrap().translation.vector - before;
    let slip = (gripper_from_baton(&world, "Gripper B").translation.vector
        - held.translation.vector)
        .norm();
    println!(
        "handover: baton moved {:.3} m with B, slip {slip:.5} m",
        moved.y
    );
    assert!(moved.y < -0.5, "baton moved {moved:?}");
    assert!(slip < 0.005, "slip {slip}");
    assert_eq!(world.holder(), Some(b));
    assert!(!world.baton_on_floor());
}

/// Bits of everything observable in a 10 s run.
fn run_bits(seed: u64) -> Vec<u64> {
    let mut c = config();
    c.seed = seed;
    let mut world = World::new(&c).unwrap();
    world.set_base_twist(0, 0.3, 0.1, 0.2).unwrap();
    world.set_base_twist(1, 0.4, -0.1, 0.0).unwrap();
    world.set_arm_targets(0, [0.5, 0.3, 0.4, 0.2, 0.1]).unwrap();
    let mut bits = Vec::new();
    let names: Vec<String> = world.frame_names().map(String::from).collect();
    while world.time_secs() < 10.0 {
        let out = world.step();
        for name in &names {
            let p = world.truth_pose(name).unwrap();
            bits.extend(p.translation.vector.iter().map(|v| v.to_bits()));
            bits.extend(p.rotation.coords.iter().map(|v| v.to_bits()));
        }
        for d in out.samples {
            bits.push(d.sample.stamp_secs.to_bits());
            match d.sample.value {
                Measurement::Pose(p) => bits.extend(p.to_homogeneous().iter().map(|v| v.to_bits())),
                Measurement::State(s) => bits.extend(s.iter().map(|v| v.to_bits())),
                other => panic!("unexpected {other:?}"),
            }
        }
        for s in out.scans {
            bits.extend(s.ranges_m.iter().map(|r| r.map_or(0, f64::to_bits)));
        }
    }
    bits
}

#[test]
fn same_seed_gives_bit_identical_truth_and_samples() {
    let first = run_bits(7);
    assert_eq!(first, run_bits(7));
    assert_ne!(first, run_bits(8), "the seed must matter");
}

#[test]
fn vicon_samples_arrive_late_with_their_measurement_time_and_not_in_dropouts() {
    let mut c = config();
    let v = c.vicon.as_mut().unwrap();
    v.timing.dropouts = vec![[0.5, 0.7]];
    let (latency, jitter) = (v.timing.latency_secs, v.timing.jitter_secs);
    let mut world = World::new(&c).unwrap();
    let tracking = world.truth_pose("Tracking Origin").unwrap();
    let marker = tracking.inverse() * world.truth_pose("Marker B").unwrap();
    let mut count = [0usize; 2];
    while world.time_secs() < 2.0 {
        let now = world.time_secs() + world.dt_secs();
        for d in world.step().samples {
            if &*d.sample.sensor != "vicon_b" {
                continue;
            }
            let age = now - d.sample.stamp_secs;
            assert!(
                age >= latency - 1e-9 && age <= latency + jitter + world.dt_secs(),
                "age {age}"
            );
            assert!(
                !(0.5..=0.7).contains(&d.sample.stamp_secs),
                "sample in a dropout"
            );
            let Measurement::Pose(p) = d.sample.value else {
                panic!()
            };
            assert!((p.translation.vector - marker.translation.vector).norm() < 0.002);
            count[usize::from(&*d.receiver == "youbot_b")] += 1;
        }
    }
    // 100 Hz for 2 s minus 0.2 s of dropout and the last ≤ 0.15 s still in flight.
    println!("vicon_b samples at youbot_a, youbot_b: {count:?}");
    assert!(count.iter().all(|n| (160..=181).contains(n)), "{count:?}");
}

#[test]
fn compass_ranging_and_joint_encoders_measure_truth_with_noise() {
    let extra = r#"
[sim.robots.compass]
sensor = "compass_b"
timing = { rate_hz = 20.0 }
noise_rad = 0.01

[[sim.ranging]]
system = "youbot_a"
frame = "youBot A"
timing = { rate_hz = 10.0, latency_secs = 0.01 }
noise_m = 0.02
senders = [
    { sensor = "ranging_1", frame = "Sender 1", xyz = [-3.0, -3.0, 0.0] },
    { sensor = "ranging_2", frame = "Sender 2", xyz = [10.0, 10.0, 0.0] },
]
"#;
    // The compass table belongs to the last robot (B) in document order.
    let text = format!("{HANDOVER}\n{extra}");
    let c = SimConfig::from_toml_str(&text, "extra.toml").unwrap();
    let mut world = World::new(&c).unwrap();
    let yaw_b = yaw_of(&world.truth_pose("youBot B").unwrap());
    let base_a = world.truth_pose("youBot A").unwrap().translation.vector;
    let (mut yaws, mut ranges, mut joints) = (Vec::new(), Vec::new(), Vec::new());
    // B's joint readings as A receives them (`shared_with`): (stamp, value) bits.
    let mut shared = Vec::new();
    while world.time_secs() < 2.0 {
        for d in world.step().samples {
            match (&*d.sample.sensor, d.sample.value) {
                ("compass_b", Measurement::Yaw(y)) => {
                    assert_eq!(&*d.receiver, "youbot_b");
                    yaws.push(y);
                }
                ("ranging_1", Measurement::Distance(r)) => ranges.push(r),
                ("arm_b_j3", Measurement::State(s)) if &*d.receiver == "youbot_a" => {
                    shared.push((d.sample.stamp_secs.to_bits(), s[0].to_bits()));
                }
                ("arm_b_j3", Measurement::State(s)) => {
                    assert_eq!(&*d.receiver, "youbot_b");
                    joints.push(s[0]);
                }
                _ => {}
            }
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    // B faces −x: yaw ±π; compare on the circle.
    assert!(yaws.len() >= 39);
    assert!(yaws.iter().all(|y| (y - yaw_b).sin().abs() < 0.05));
    let sender = Vector3::new(-3.0, -3.0, 0.0);
    assert!(ranges.len() >= 19);
    assert!((mean(&ranges) - (base_a - sender).norm()).abs() < 0.02);
    assert!(
        ranges
            .iter()
            .any(|r| (r - (base_a - sender).norm()).abs() > 1e-4),
        "noisy"
    );
    assert!(joints.len() >= 99 && mean(&joints).abs() < 0.001);
    // The shipped file shares B's joint states with A: A gets every reading B gets, the
    // same readings (not drawn again). Both lists are in arrival order, equal delays.
    let own: Vec<u64> = joints.iter().map(|j| j.to_bits()).collect();
    assert_eq!(shared.iter().map(|(_, v)| *v).collect::<Vec<_>>(), own);
    assert!(world.truth_pose("Sender 2").is_some());
}

#[test]
fn bad_parameters_give_typed_errors_naming_the_parameter() {
    let mut c = config();
    c.robots[0].odometry.as_mut().unwrap().timing.rate_hz = -1.0;
    assert!(
        matches!(c.validate(), Err(Error::InvalidParameter { parameter, .. })
        if parameter == "sim.robots[0].odometry.timing.rate_hz")
    );

    let mut c = config();
    c.robots[1].laser.as_mut().unwrap().range_noise_m = -0.01;
    assert!(
        matches!(World::new(&c), Err(Error::InvalidParameter { parameter, .. })
        if parameter == "sim.robots[1].laser.range_noise_m")
    );

    let mut c = config();
    c.vicon.as_mut().unwrap().markers[1].frame = "Marker C".into();
    assert!(
        matches!(c.validate(), Err(Error::UnknownFrame { parameter, frame })
        if parameter == "sim.vicon.markers[1].frame" && frame == "Marker C")
    );

    let mut c = config();
    c.vicon.as_mut().unwrap().receivers.push("youbot_z".into());
    assert!(
        matches!(c.validate(), Err(Error::UnknownSystem { system, .. }) if system == "youbot_z")
    );

    let mut c = config();
    c.robots[0].arm_encoders.as_mut().unwrap().shared_with = vec!["youbot_z".into()];
    assert!(
        matches!(c.validate(), Err(Error::UnknownSystem { parameter, system })
        if parameter == "sim.robots[0].arm_encoders.shared_with[0]" && system == "youbot_z")
    );

    let mut c = config();
    c.baton.diameter_m = c.gripper_opening_m() + 0.01;
    assert!(
        matches!(c.validate(), Err(Error::BatonWiderThanGripper { parameter, .. })
        if parameter == "sim.baton.diameter_m")
    );

    let mut c = config();
    c.robots[1].frames.base = "youBot A".into();
    assert!(
        matches!(c.validate(), Err(Error::DuplicateFrame { frame, .. }) if frame == "youBot A")
    );

    // TOML errors carry file:line:column and the key.
    let text = HANDOVER.replace("gravity_mps2 = 9.81", "gravity_mps2 = 9.81\ngravty = 1.0");
    let line = text.lines().position(|l| l.starts_with("gravty")).unwrap() + 1;
    match SimConfig::from_toml_str(&text, "typo.toml") {
        Err(Error::Toml {
            file,
            line: l,
            column,
            key,
            ..
        }) => {
            assert_eq!(
                (file.as_str(), l, column, key.as_str()),
                ("typo.toml", line, 1, "gravty")
            );
        }
        other => panic!("{other:?}"),
    }
    let text = HANDOVER.replace("rate_hz = 50.0 }\nangle", "rate_hz = \"fast\" }\nangle");
    let err = SimConfig::from_toml_str(&text, "bad.toml").unwrap_err();
    assert!(
        matches!(&err, Error::Toml { key, .. } if key == "rate_hz"),
        "{err}"
    );
    assert!(err.to_string().starts_with("bad.toml:"), "{err}");

    // Other top-level tables belong to other crates.
    let text = format!("[other]\nframes = [\"Origin\"]\n\n{HANDOVER}\n[more]\nanything = 1\n");
    assert!(SimConfig::from_toml_str(&text, "full.toml").is_ok());
}

#[test]
fn truth_twists_match_finite_differences_of_truth_poses() {
    let mut world = World::new(&config()).unwrap();
    world.set_base_twist(0, 0.3, 0.2, 0.5).unwrap();
    world
        .set_arm_targets(0, [1.0, 0.8, 0.9, -0.6, 1.2])
        .unwrap();
    world.open_gripper(0).unwrap();
    // Every joint past its acceleration ramp (60 ms) and moving at its rate limit, none yet
    // braking (the nearest target, joint 4's 0.6 rad, starts braking at ≈ 0.40 s).
    run_for(&mut world, 0.3);
    let dt = world.dt_secs();
    let mut checked = 0;
    for frame in [
        "youBot A",
        "Sensor A",
        "Arm A Joint 2",
        "Arm A Joint 4",
        "Gripper A",
        "Start Position A",
    ] {
        let (p0, w0) = (
            world.truth_pose(frame).unwrap(),
            world.truth_twist(frame).unwrap(),
        );
        world.step();
        let (p1, w1) = (
            world.truth_pose(frame).unwrap(),
            world.truth_twist(frame).unwrap(),
        );
        let v_fd = (p1.translation.vector - p0.translation.vector) / dt;
        let w_fd = (p1.rotation * p0.rotation.inverse()).scaled_axis() / dt;
        let v = (w0.linear + w1.linear) / 2.0;
        let w = (w0.angular + w1.angular) / 2.0;
        assert!(
            (v - v_fd).norm() < 0.02 * v_fd.norm() + 0.005,
            "{frame}: v {v:?} vs {v_fd:?}"
        );
        assert!(
            (w - w_fd).norm() < 0.02 * w_fd.norm() + 0.005,
            "{frame}: w {w:?} vs {w_fd:?}"
        );
        checked += usize::from(v_fd.norm() > 0.1);
    }
    assert!(checked >= 5, "the frames must actually move");
}

/// Grasps the baton with A (standing 0.62 m ahead) at 0.3 m and lifts it 10 cm; returns
/// the world and the grasp point in A's base frame.
fn lifted_by_a(c: &SimConfig) -> (World, Vector3<f64>) {
    let mut c = c.clone();
    c.baton.pose_in_origin.xyz = [0.62, 0.0, 0.0];
    let mut world = World::new(&c).unwrap();
    let a = world.robot_index("youbot_a").unwrap();
    grasp_baton(&mut world, a, "youBot A", 0.3, 0.15);
    let g = in_base(
        &world,
        "youBot A",
        &world.truth_pose("Gripper A").unwrap().translation.vector,
    );
    let up = g + Vector3::new(0.0, 0.0, 0.1);
    move_gripper(&mut world, a, g, up, 0.05);
    assert!(!world.baton_on_floor() && world.holder() == Some(a));
    (world, up)
}

/// Pitches A's shoulder (joint 2) by `delta_rad` from where it is and returns the largest
/// grasp force seen while the baton was held, and whether it reached the floor within 2 s.
fn pitch_shoulder(world: &mut World, delta_rad: f64) -> (f64, bool) {
    let a = world.robot_index("youbot_a").unwrap();
    let mut q = world.arm_angles(a).unwrap();
    q[1] += delta_rad;
    world.set_arm_targets(a, q).unwrap();
    let mut peak: f64 = 0.0;
    let end = world.time_secs() + 2.0;
    let mut floor = false;
    while world.time_secs() < end {
        world.step();
        peak = peak.max(world.grasp_force_n(a).unwrap());
        floor |= world.baton_on_floor();
    }
    (peak, floor)
}

#[test]
fn grasp_holds_by_friction_and_a_jerk_beyond_the_limit_drops_the_baton() {
    // The friction limit at 10 N (youBot finger force 10 N, μ 0.5; the shipped file has
    // μ 1.0) and slow servos (5 rad/s²; the shipped file has 25 rad/s²).
    let mut c = config();
    c.youbot.gripper.grip_force_n = Some(10.0);
    c.youbot.gripper.grip_friction = Some(0.5);
    for j in &mut c.youbot.arm.joints {
        j.max_accel_radps2 = Some(5.0);
    }
    let g = &c.youbot.gripper;
    // Hand computation: 2 pads · μ 0.5 · 10 N.
    let limit = g.friction_limit_n().unwrap();
    assert!((limit - 10.0).abs() < 1e-12);
    let m = c.baton.mass_kg;
    let weight = m * c.gravity_mps2;

    // Held still: the grasp carries the weight, m·g = 1.962 N (pads vertical, so the
    // weight lies in the pad plane).
    let (mut world, _) = lifted_by_a(&c);
    run_for(&mut world, 0.5);
    let a = world.robot_index("youbot_a").unwrap();
    let still = world.grasp_force_n(a).unwrap();
    println!("grasp force held still {still:.3} N (m·g = {weight:.3} N)");
    assert!((still - weight).abs() < 0.05 * weight, "{still} N");

    // A normal-speed move: the shoulder at its configured servo limits (1.5 rad/s,
    // 5 rad/s²). Worst case by hand: the baton's centre ≈ 0.5 m from the shoulder axis,
    // tangential acceleration 5 · 0.5 = 2.5 m/s² on top of gravity: m·(9.81 + 2.5) = 2.5 N.
    let (peak, floor) = pitch_shoulder(&mut world, -0.3);
    println!("normal shoulder move: peak grasp force {peak:.2} N, limit {limit:.1} N");
    assert!(peak < 0.5 * limit && !floor, "peak {peak} N");
    assert_eq!(world.holder(), Some(a));

    // A jerk: the same move with a 2000 rad/s² servo reaches 1.5 rad/s within one step
    // (dt = 1/120 s): 180 rad/s² · 0.5 m = 90 m/s², m · 90 = 18 N > 10 N. It slips free
    // and falls to the floor.
    let mut jerky = c.clone();
    for j in &mut jerky.youbot.arm.joints {
        j.max_accel_radps2 = Some(2000.0);
    }
    let (mut world, _) = lifted_by_a(&jerky);
    run_for(&mut world, 0.5);
    let (peak, floor) = pitch_shoulder(&mut world, -0.3);
    println!("jerked shoulder: peak grasp force {peak:.2} N, slipped, on the floor: {floor}");
    assert!(peak > limit, "peak {peak} N");
    assert!(world.slipped(a).unwrap() && world.holder().is_none());
    assert!(floor, "the baton must fall to the floor");
}

#[test]
fn stepping_into_a_kept_output_delivers_what_step_returns() {
    let build = || {
        let mut world = World::new(&config()).unwrap();
        world.set_base_twist(0, 0.3, 0.1, 0.2).unwrap();
        world.set_arm_targets(0, [0.5, 0.3, 0.4, 0.2, 0.1]).unwrap();
        world
    };
    let (mut fresh, mut kept) = (build(), build());
    let mut out = sim::StepOutput::default();
    let (mut samples, mut scans) = (0, 0);
    while fresh.time_secs() < 3.0 {
        let expected = fresh.step();
        kept.step_into(&mut out);
        assert_eq!(out, expected, "at {} s", fresh.time_secs());
        samples += expected.samples.len();
        scans += expected.scans.len();
    }
    // Not vacuous: 3 s of every sensor (odometry, encoders at 50 Hz; the lasers at 10 Hz).
    assert!(
        samples > 300 && scans >= 50,
        "{samples} samples, {scans} scans"
    );
}

/// `text` with the one occurrence of `from` replaced by `to` (a missed edit fails the test
/// instead of silently testing the shipped file).
fn edited(text: &str, from: &str, to: &str) -> String {
    assert_eq!(text.matches(from).count(), 1, "`{from}` must occur once");
    text.replacen(from, to, 1)
}

/// The refusal of an edited handover file, checked at load: it must name
/// `h.toml:LINE:COLUMN` (the line and column, in characters, of `at` in the edited text)
/// and the parameter.
fn refused_at(text: &str, at: &str, parameter: &str) -> String {
    let offset = text.find(at).unwrap();
    let line = text[..offset].matches('\n').count() + 1;
    let column = text[..offset].rsplit('\n').next().unwrap().chars().count() + 1;
    let err = SimConfig::from_toml_str_checked(text, "h.toml").unwrap_err();
    assert_eq!(err.parameter(), Some(parameter), "{err}");
    let message = err.to_string();
    assert!(
        message.starts_with(&format!("h.toml:{line}:{column}: ")) && message.contains(parameter),
        "expected h.toml:{line}:{column} and `{parameter}`: {message}"
    );
    message
}

#[test]
fn scenario_values_that_would_hang_or_mislead_are_refused_naming_key_and_position() {
    // The shipped file loads.
    assert!(SimConfig::from_toml_str_checked(HANDOVER, "h.toml").is_ok());
    // dt_secs outside [1e-4, 0.02].
    for dt in ["1e-6", "0.05", "nan"] {
        let text = edited(HANDOVER, "dt_secs = 0.01 ", &format!("dt_secs = {dt} "));
        refused_at(&text, dt, "sim.dt_secs");
    }
    // A rate above the physics rate (100 Hz) would have made `Schedule::due` loop.
    let text = edited(
        HANDOVER,
        "rate_hz = 100.0, latency",
        "rate_hz = 1e12, latency",
    );
    let m = refused_at(&text, "1e12, latency", "sim.vicon.timing.rate_hz");
    assert!(m.contains("physics rate"), "{m}");
    let text = edited(
        HANDOVER,
        "solver_iterations = 2",
        "solver_iterations = 1000000000000",
    );
    refused_at(&text, "1000000000000", "sim.solver_iterations");
    // The baton below the floor, tilted, inside robot A's footprint (0.58 x 0.38 m at the
    // origin: x = 0.30 leaves 1 cm to the front edge, less than the 1.5 cm radius).
    let baton = "pose_in_origin = { xyz = [1.2, 0.0, 0.0] }";
    for (to, at, key) in [
        ("{ xyz = [1.2, 0.0, -0.1] }", "[1.2, 0.0, -0.1]", "xyz"),
        (
            "{ xyz = [1.2, 0.0, 0.0], rpy = [0.2, 0.0, 0.0] }",
            "[0.2,",
            "rpy",
        ),
        ("{ xyz = [0.30, 0.0, 0.0] }", "[0.30,", "xyz"),
    ] {
        let text = edited(HANDOVER, baton, &format!("pose_in_origin = {to}"));
        refused_at(&text, at, &format!("sim.baton.pose_in_origin.{key}"));
    }
    // Clear of the footprint: x = 0.31 leaves 2 cm > 1.5 cm.
    let text = edited(
        HANDOVER,
        baton,
        "pose_in_origin = { xyz = [0.31, 0.0, 0.0] }",
    );
    assert!(SimConfig::from_toml_str_checked(&text, "h.toml").is_ok());
    // B's footprint, turned by its yaw π: B at (4.0, 0.7), the baton 0.2 m beside it.
    let text = edited(
        HANDOVER,
        baton,
        "pose_in_origin = { xyz = [4.0, 0.9, 0.0] }",
    );
    let m = refused_at(&text, "[4.0, 0.9,", "sim.baton.pose_in_origin.xyz");
    assert!(m.contains("youbot_b"), "{m}");
    // A robot start off the floor or not level.
    let start_b = "xyz = [4.0, 0.7, 0.0], rpy = [0.0, 0.0, 3.141592653589793] }";
    let text = edited(
        HANDOVER,
        start_b,
        "xyz = [4.0, 0.7, 0.0], rpy = [0.1, 0.0, 3.141592653589793] }",
    );
    refused_at(
        &text,
        "[0.1, 0.0, 3.14",
        "sim.robots[1].start_in_origin.rpy",
    );
    let text = edited(HANDOVER, "xyz = [4.0, 0.7, 0.0]", "xyz = [4.0, 0.7, 0.2]");
    refused_at(
        &text,
        "[4.0, 0.7, 0.2]",
        "sim.robots[1].start_in_origin.xyz",
    );
    // The column counts characters: a `§` (2 bytes) before the value on its line.
    let text = edited(
        HANDOVER,
        r#"{ sensor = "vicon_a", frame = "Marker A" }"#,
        r#"{ sensor = "vicon_§", frame = "Marker Z" }"#,
    );
    refused_at(&text, "\"Marker Z\"", "sim.vicon.markers[0].frame");
}
