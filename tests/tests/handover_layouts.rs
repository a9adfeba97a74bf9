//! The handover over many layouts (issue 9): a seeded generator places both robots and the
//! baton in an 8 × 8 m free area — robots 2–6 m apart with any headings, the baton at least
//! 0.6 m from either robot's footprint, the model's prior of the baton up to 0.4 m off, each
//! robot's Start Position prior up to 0.3 m and 0.15 rad off its true start (issue 20: no
//! truth in the set-up) — and moves and turns the whole layout rigidly; each layout also
//! scales the sensors' noise in the simulation, not in the model (issue 20: sensors a little
//! worse than shipped): both lasers' range noise by a factor in [1, 2], the Vicon's
//! position and rotation noise by one in [1, 5]. Each layout is written as a variant of
//! the shipped scenario file and run. Nothing in the application knows the layout.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use std::path::{Path, PathBuf};

use nalgebra::{Rotation2, Vector2};
use scenarios::{HandoverOptions, Recorder, RunMetrics, run_handover};

fn shipped() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/handover.toml")
}

/// SplitMix64: a small seeded generator, enough for layouts.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[lo, hi)`.
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// One layout, in Origin: each robot's start `(x, y, yaw)`, the baton, the model's prior
/// of the baton, and the model's prior of each robot's Start Position `(x, y, yaw)`.
#[derive(Clone, Copy, Debug)]
struct Layout {
    robots: [(Vector2<f64>, f64); 2],
    baton: Vector2<f64>,
    prior: Vector2<f64>,
    start_priors: [(Vector2<f64>, f64); 2],
    /// The factors on the lasers' range noise and on the Vicon's noise (simulation only).
    noise: (f64, f64),
}

/// The ranges of the noise factors: lasers, Vicon.
const NOISE_FACTORS: [(f64, f64); 2] = [(1.0, 2.0), (1.0, 5.0)];

/// How far a Start Position prior lies from the true start at most: m, rad.
const START_PRIOR_OFF: (f64, f64) = (0.3, 0.15);

/// The youBot base's half length and half width (the shipped `[sim.youbot.base]`), m.
const HALF_BASE_M: (f64, f64) = (0.29, 0.19);

/// Distance from `p` to the footprint of a base at `(centre, yaw)`, m.
fn distance_to_footprint(p: Vector2<f64>, (centre, yaw): (Vector2<f64>, f64)) -> f64 {
    let local = Rotation2::new(-yaw) * (p - centre);
    let dx = (local.x.abs() - HALF_BASE_M.0).max(0.0);
    let dy = (local.y.abs() - HALF_BASE_M.1).max(0.0);
    dx.hypot(dy)
}

/// The layout of `seed`: drawn in a local 8 × 8 m square (bases kept 0.4 m inside it), then
/// moved by up to 3 m and turned by any angle about Origin.
fn layout(seed: u64) -> Layout {
    let mut rng = Rng(seed);
    let inside = |p: Vector2<f64>| (0.4..=7.6).contains(&p.x) && (0.4..=7.6).contains(&p.y);
    loop {
        let a = Vector2::new(rng.uniform(0.4, 7.6), rng.uniform(0.4, 7.6));
        let distance = rng.uniform(2.0, 6.0);
        let direction = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
        let b = a + Rotation2::new(direction) * Vector2::new(distance, 0.0);
        let yaws = [
            rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
            rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
        ];
        let baton = Vector2::new(rng.uniform(0.0, 8.0), rng.uniform(0.0, 8.0));
        let off_angle = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
        let off = 0.4 * rng.uniform(0.0, 1.0).sqrt();
        let prior = baton + Rotation2::new(off_angle) * Vector2::new(off, 0.0);
        let robots = [(a, yaws[0]), (b, yaws[1])];
        if !inside(b)
            || robots
                .iter()
                .any(|r| distance_to_footprint(baton, *r) < 0.6)
        {
            continue;
        }
        // The whole layout moved and turned rigidly.
        let turn = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
        let shift = Vector2::new(rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0))
            - Rotation2::new(turn) * Vector2::new(4.0, 4.0);
        let place = |p: Vector2<f64>| Rotation2::new(turn) * p + shift;
        let robots = robots.map(|(p, yaw)| (place(p), yaw + turn));
        // Drawn last, so the layouts themselves are those of issue 9.
        let start_priors = robots.map(|(p, yaw)| {
            let direction = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
            let off = START_PRIOR_OFF.0 * rng.uniform(0.0, 1.0).sqrt();
            let yaw_off = rng.uniform(-START_PRIOR_OFF.1, START_PRIOR_OFF.1);
            (
                p + Rotation2::new(direction) * Vector2::new(off, 0.0),
                yaw + yaw_off,
            )
        });
        // Drawn after the priors, so the layouts and priors stay those of before.
        let noise = (
            rng.uniform(NOISE_FACTORS[0].0, NOISE_FACTORS[0].1),
            rng.uniform(NOISE_FACTORS[1].0, NOISE_FACTORS[1].1),
        );
        return Layout {
            robots,
            baton: place(baton),
            prior: place(prior),
            start_priors,
            noise,
        };
    }
}

/// Replaces the one line of the shipped file that starts with `key = ` and holds `old`.
fn replace_once(text: &str, old: &str, new: &str) -> String {
    assert_eq!(
        text.matches(old).count(),
        1,
        "the shipped file must hold `{old}` once"
    );
    text.replacen(old, new, 1)
}

/// The shipped scenario with `layout` (and a duration long enough for any layout). The
/// lines it edits are the shipped file's own, asserted to be there once each.
fn variant(shipped: &str, layout: &Layout) -> String {
    let [(a, yaw_a), (b, yaw_b)] = layout.robots;
    let [(prior_a, prior_yaw_a), (prior_b, prior_yaw_b)] = layout.start_priors;
    let (baton, prior) = (layout.baton, layout.prior);
    let pi = "3.141592653589793";
    let edits = [
        (
            "pose_in_origin = { xyz = [1.2, 0.0, 0.0] }".to_string(),
            format!(
                "pose_in_origin = {{ xyz = [{:?}, {:?}, 0.0] }}",
                baton.x, baton.y
            ),
        ),
        (
            "prior = { translation = [1.2, 0.0, 0.0] }".to_string(),
            format!(
                "prior = {{ translation = [{:?}, {:?}, 0.0] }}",
                prior.x, prior.y
            ),
        ),
        (
            "start_in_origin = { xyz = [0.0, 0.0, 0.0] }".to_string(),
            format!(
                "start_in_origin = {{ xyz = [{:?}, {:?}, 0.0], rpy = [0.0, 0.0, {yaw_a:?}] }}",
                a.x, a.y
            ),
        ),
        (
            "prior = { translation = [0.0, 0.0, 0.0], rpy = [0.0, 0.0, 0.0] }".to_string(),
            format!(
                "prior = {{ translation = [{:?}, {:?}, 0.0], rpy = [0.0, 0.0, {prior_yaw_a:?}] }}",
                prior_a.x, prior_a.y
            ),
        ),
        (
            format!("start_in_origin = {{ xyz = [4.0, 0.7, 0.0], rpy = [0.0, 0.0, {pi}] }}"),
            format!(
                "start_in_origin = {{ xyz = [{:?}, {:?}, 0.0], rpy = [0.0, 0.0, {yaw_b:?}] }}",
                b.x, b.y
            ),
        ),
        (
            format!("prior = {{ translation = [4.0, 0.7, 0.0], rpy = [0.0, 0.0, {pi}] }}"),
            format!(
                "prior = {{ translation = [{:?}, {:?}, 0.0], rpy = [0.0, 0.0, {prior_yaw_b:?}] }}",
                prior_b.x, prior_b.y
            ),
        ),
        (
            "\nduration_secs = 45.0".to_string(),
            "\nduration_secs = 150.0".to_string(),
        ),
    ];
    let text = edits.iter().fold(shipped.to_string(), |text, (old, new)| {
        replace_once(&text, old, new)
    });
    // Both lasers' line, then the Vicon's two.
    let (laser, vicon) = layout.noise;
    let laser_line = "\nrange_noise_m = 0.01\n";
    assert_eq!(
        text.matches(laser_line).count(),
        2,
        "the shipped lasers' noise"
    );
    let text = text.replace(
        laser_line,
        &format!("\nrange_noise_m = {:?}\n", 0.01 * laser),
    );
    let text = replace_once(
        &text,
        "\nposition_noise_m = 0.0003\n",
        &format!("\nposition_noise_m = {:?}\n", 0.0003 * vicon),
    );
    replace_once(
        &text,
        "\nrotation_noise_rad = 0.001\n",
        &format!("\nrotation_noise_rad = {:?}\n", 0.001 * vicon),
    )
}

fn run_layout(dir: &Path, seed: u64) -> RunMetrics {
    let shipped = std::fs::read_to_string(shipped()).unwrap();
    let path = dir.join(format!("handover_layout_{seed}.toml"));
    std::fs::write(&path, variant(&shipped, &layout(seed))).unwrap();
    let options = HandoverOptions {
        scenario: path,
        seed: Some(seed),
        duration_secs: None,
        estimator: None,
    };
    run_handover(&options, &mut Recorder::disabled()).unwrap()
}

/// Runs the layouts of `seeds` on two threads; returns the successes and a report line per
/// failure.
fn sweep(seeds: std::ops::Range<u64>) -> (usize, Vec<String>) {
    let dir = std::env::temp_dir().join(format!("handover_layouts_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let seeds: Vec<u64> = seeds.collect();
    let results: Vec<RunMetrics> = std::thread::scope(|s| {
        let halves: Vec<_> = seeds
            .chunks(seeds.len().div_ceil(2).max(1))
            .map(|chunk| {
                let dir = &dir;
                s.spawn(move || {
                    chunk
                        .iter()
                        .map(|&seed| run_layout(dir, seed))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        halves.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    let failures = results
        .iter()
        .filter(|m| !m.success)
        .map(|m| {
            format!(
                "seed {} ({:?}): {:?}",
                m.seed,
                layout(m.seed),
                m.failure_reason
            )
        })
        .collect();
    (results.iter().filter(|m| m.success).count(), failures)
}

#[test]
fn layouts_are_in_the_family() {
    for seed in 0..200 {
        let l = layout(seed);
        let d = (l.robots[0].0 - l.robots[1].0).norm();
        assert!((2.0..=6.0).contains(&d), "seed {seed}: robots {d} m apart");
        for r in l.robots {
            assert!(distance_to_footprint(l.baton, r) >= 0.6, "seed {seed}");
        }
        assert!((l.prior - l.baton).norm() <= 0.4, "seed {seed}");
        for ((p, yaw), (prior, prior_yaw)) in l.robots.iter().zip(&l.start_priors) {
            assert!((prior - p).norm() <= START_PRIOR_OFF.0, "seed {seed}");
            assert!((prior_yaw - yaw).abs() <= START_PRIOR_OFF.1, "seed {seed}");
        }
        assert!((1.0..2.0).contains(&l.noise.0) && (1.0..5.0).contains(&l.noise.1));
    }
    // The noise family reaches its ends: some layout has lasers more than 1.9 times and a
    // Vicon more than 4.5 times as noisy as shipped, both.
    assert!((0..200).any(|s| layout(s).noise.0 > 1.9 && layout(s).noise.1 > 4.5));
    // The family reaches its bounds: over 200 layouts some prior is more than 0.25 m and
    // more than 0.12 rad off.
    let off = |seed| {
        let l = layout(seed);
        l.robots
            .iter()
            .zip(&l.start_priors)
            .fold((0.0_f64, 0.0_f64), |(d, a), ((p, y), (q, z))| {
                (d.max((q - p).norm()), a.max((z - y).abs()))
            })
    };
    let (d, a) = (0..200)
        .map(off)
        .fold((0.0_f64, 0.0_f64), |(d, a), (e, b)| (d.max(e), a.max(b)));
    assert!(d > 0.25 && a > 0.12, "{d} m, {a} rad");
    // A footprint by hand: a point 1 m ahead of a base turned 90° lies 0.81 m beyond its
    // front (half length 0.29 along y).
    let d = distance_to_footprint(
        Vector2::new(0.0, 1.1),
        (Vector2::new(0.0, 0.0), std::f64::consts::FRAC_PI_2),
    );
    assert!((d - 0.81).abs() < 1e-12, "{d}");
}

#[test]
fn the_variant_moves_the_baton_its_prior_and_both_robots() {
    let shipped = std::fs::read_to_string(shipped()).unwrap();
    let l = layout(3);
    let text = variant(&shipped, &l);
    let sim = sim::SimConfig::from_toml_str(&text, "variant.toml").unwrap();
    let t = &sim.baton.pose_in_origin;
    assert!((t.xyz[0] - l.baton.x).abs() < 1e-12 && (t.xyz[1] - l.baton.y).abs() < 1e-12);
    let model = worldmodel::parse_model(&text, "variant.toml").unwrap();
    let baton = model.frame("Baton").unwrap();
    let origin = model.frame("Origin").unwrap();
    let id = model.relation_between(origin, baton).unwrap();
    let worldmodel::RelationKind::Placement {
        prior: Some(prior), ..
    } = &model.relation(id).unwrap().kind
    else {
        panic!("no prior")
    };
    assert!((prior.translation.vector.xy() - l.prior).norm() < 1e-12);
    assert_eq!(sim.robots.len(), 2);
    for (robot, (p, yaw)) in sim.robots.iter().zip(l.robots) {
        let start = &robot.start_in_origin;
        assert!((start.xyz[0] - p.x).abs() < 1e-12 && (start.xyz[1] - p.y).abs() < 1e-12);
        assert!((start.rpy[2] - yaw).abs() < 1e-12);
    }
    // Each Start Position's prior is the layout's, not the true start.
    for (name, (p, yaw)) in ["Start Position A", "Start Position B"]
        .iter()
        .zip(l.start_priors)
    {
        let id = model
            .relation_between(origin, model.frame(name).unwrap())
            .unwrap();
        let worldmodel::RelationKind::Placement {
            prior: Some(prior), ..
        } = &model.relation(id).unwrap().kind
        else {
            panic!("no prior of {name}")
        };
        assert!((prior.translation.vector.xy() - p).norm() < 1e-12, "{name}");
        let d = worldmodel::yaw_of(prior) - yaw;
        assert!(d.sin().abs() < 1e-12 && d.cos() > 0.0, "{name}");
    }
    // The simulated sensors' noise is the layout's; the model's is the shipped one.
    for robot in &sim.robots {
        let laser = robot.laser.as_ref().unwrap();
        assert!((laser.range_noise_m - 0.01 * l.noise.0).abs() < 1e-15);
    }
    let vicon = sim.vicon.as_ref().unwrap();
    assert!((vicon.position_noise_m - 0.0003 * l.noise.1).abs() < 1e-15);
    assert!((vicon.rotation_noise_rad - 0.001 * l.noise.1).abs() < 1e-15);
    let truth_a = l.robots[0].0;
    assert!(
        (l.start_priors[0].0 - truth_a).norm() > 1e-6,
        "a prior off the truth"
    );
}

/// The sweep of issue 9: at least 95 % of 120 layouts (a couple of minutes in a debug build
/// on two threads, seconds in release). Twenty layouts cannot tell 95 % from 90 %: one
/// failure more or less is within chance, and which layouts fail moves with any change of
/// the physics (a laser range off by 1e-4 m changes which one). 120 layouts put the
/// binomial standard error near 2 %.
#[test]
fn a_hundred_and_twenty_layouts_succeed_at_least_95_percent() {
    let (successes, failures) = sweep(0..120);
    println!("{successes} of 120 layouts succeeded: {failures:#?}");
    assert!(successes >= 114, "{successes} of 120: {failures:#?}");
}

/// Not a check: writes the layouts `0..HANDOVER_LAYOUTS` (default 40) as scenario files into
/// `HANDOVER_LAYOUT_DIR`, to run them with the release CLI (`scenarios handover --scenario`).
#[test]
#[ignore = "a tool, not a check: writes layout files for the release CLI"]
fn write_layouts() {
    let dir = PathBuf::from(std::env::var("HANDOVER_LAYOUT_DIR").expect("HANDOVER_LAYOUT_DIR"));
    let count: u64 = std::env::var("HANDOVER_LAYOUTS").map_or(40, |n| n.parse().unwrap());
    std::fs::create_dir_all(&dir).unwrap();
    let shipped = std::fs::read_to_string(shipped()).unwrap();
    for seed in 0..count {
        let path = dir.join(format!("handover_layout_{seed}.toml"));
        std::fs::write(&path, variant(&shipped, &layout(seed))).unwrap();
    }
}
