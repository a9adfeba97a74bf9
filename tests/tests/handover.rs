//! End-to-end checks of the handover scenario: the shipped file succeeds, the same seed
//! gives the same metrics, and a malformed file is refused with file:line:column.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use std::path::PathBuf;

use scenarios::{HandoverOptions, Recorder, run_handover};

fn shipped() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/handover.toml")
}

fn run(seed: u64) -> scenarios::RunMetrics {
    let options = HandoverOptions {
        scenario: shipped(),
        seed: Some(seed),
        duration_secs: None,
        estimator: None,
    };
    run_handover(&options, &mut Recorder::disabled()).unwrap()
}

/// The figures the README claims for the shipped handover (mean over 50 seeds, release:
/// each robot's own base 0.8 mm in its own view, the other robot 6 mm, the Start Positions
/// 1 mm), held within 2.5x on three of those seeds; and issue 7's goal for the baton while
/// the giver holds it: under 1 cm in the giver's view, which knows the arm chain.
#[test]
fn shipped_handover_succeeds_on_three_seeds_with_the_readme_figures() {
    let text = std::fs::read_to_string(shipped()).unwrap();
    let first = sim::SimConfig::from_toml_str(&text, "handover.toml")
        .unwrap()
        .seed;
    for seed in first..first + 3 {
        let m = run(seed);
        assert!(
            m.success && m.handover_success && !m.baton_on_floor_at_end,
            "seed {seed}: {m:?}"
        );
        for (view, own, other, start) in [
            ("youbot_a", "youBot A", "youBot B", "Start Position A"),
            ("youbot_b", "youBot B", "youBot A", "Start Position B"),
        ] {
            // Coverage (the share of control ticks answered; the errors count only those):
            // each view always knows its own base; the other base it misses in Vicon's
            // dropout and while late data are stale: measured 0.987-0.990 over 10 seeds.
            let c = &m.coverage[view];
            assert_eq!(c[own], 1.0, "seed {seed} {view} {own}: {c:?}");
            assert!(c[other] > 0.95, "seed {seed} {view} {other}: {c:?}");
            let e = &m.errors[view];
            assert!(
                e[own].mean_m < 0.002,
                "seed {seed} {view} {own}: {:?}",
                e[own]
            );
            assert!(
                e[other].mean_m < 0.015,
                "seed {seed} {view} {other}: {:?}",
                e[other]
            );
            assert!(
                e[start].mean_m < 0.0025,
                "seed {seed} {view} {start}: {:?}",
                e[start]
            );
        }
        // The baton while the giver holds it, in the giver's view: through the grasp and
        // the joint encoders, over the whole carry (20 Hz, > 10 s).
        let held = &m.baton_held_m["youbot_a"][scenarios::BATON_HELD];
        assert!(held.samples > 200, "seed {seed}: {held:?}");
        assert!(held.mean_m < 0.01, "seed {seed}: {held:?}");
        // In the receiver's view, through the giver's arm encoders (they go to both views),
        // and once it holds it, its grasp Placement (its laser no longer sees the baton);
        // then the giver's view of the baton in the receiver's gripper. The README's
        // means are 8.1, 8.0 and 9.6 mm; here each view is held to 2 cm.
        for (view, key, least) in [
            ("youbot_b", scenarios::BATON_HELD_BY_OTHER, 100),
            ("youbot_b", scenarios::BATON_HELD, 20),
            ("youbot_a", scenarios::BATON_HELD_BY_OTHER, 3),
        ] {
            let e = &m.baton_held_m[view][key];
            assert!(e.samples >= least, "seed {seed} {view} {key}: {e:?}");
            assert!(e.mean_m < 0.02, "seed {seed} {view} {key}: {e:?}");
        }
    }
}

#[test]
fn same_seed_gives_identical_metrics() {
    let a = run(7).without_wall_clock();
    let b = run(7).without_wall_clock();
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap()
    );
    let c = run(8).without_wall_clock();
    assert_ne!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&c).unwrap()
    );
}

#[test]
fn malformed_scenario_names_file_line_and_column() {
    let text = std::fs::read_to_string(shipped()).unwrap();
    let bad = text.replacen("kind = \"placement\"", "kind = \"glue\"", 1);
    let line = bad[..bad.find("\"glue\"").unwrap()].matches('\n').count() + 1;
    let path = std::env::temp_dir().join(format!(
        "handover_malformed_test_{}.toml",
        std::process::id()
    ));
    std::fs::write(&path, bad).unwrap();
    let options = HandoverOptions {
        scenario: path.clone(),
        seed: None,
        duration_secs: None,
        estimator: None,
    };
    let err = run_handover(&options, &mut Recorder::disabled()).unwrap_err();
    let text = format!("{err:#}");
    assert!(
        text.contains(&format!("{}:{line}:", path.display())),
        "{text}"
    );
    assert!(text.contains("glue"), "{text}");
}

/// The handover's recording, decoded with the Rerun crate (no CLI): its layout is in the
/// file; ground truth draws each arm link (lengths from the shipped arm, by hand), the
/// fingers, the wheels and the Start Positions; both views' ghosts, the laser, the model
/// graph, the error and drift plots and the topology log are there.
#[test]
fn handover_recording_holds_its_layout_the_arms_and_both_views() {
    let path = std::env::temp_dir().join(format!(
        "handover_recording_test_{}.rrd",
        std::process::id()
    ));
    let mut recorder = Recorder::to_file(&path, "handover-test").unwrap();
    let options = HandoverOptions {
        scenario: shipped(),
        seed: Some(3),
        duration_secs: None,
        estimator: None,
    };
    let m = run_handover(&options, &mut recorder).unwrap();
    recorder.finish().unwrap();
    assert!(m.success, "{m:?}");
    let contents = scenarios::read_rrd(&path).unwrap();

    let blueprint = contents.blueprint.as_ref().expect("no layout in the file");
    assert!(contents.blueprint_activated);
    let mut views: Vec<String> = blueprint
        .cells_of("/view", "ViewBlueprint:class_identifier")
        .zip(blueprint.cells_of("/view", "ViewBlueprint:space_origin"))
        .map(|(class, origin)| {
            assert_eq!(class.entity, origin.entity);
            format!("{} {}", class.value, origin.value)
        })
        .collect();
    views.sort();
    assert_eq!(
        views,
        [
            "3D /world",
            "Graph /model/graph",
            "TextLog /log/topology",
            "TimeSeries /drift",
            "TimeSeries /errors/youbot_a",
            "TimeSeries /errors/youbot_b",
        ]
    );

    let recording = &contents.recording;
    let has = |entity: &str, component: &str| {
        recording
            .entities
            .get(entity)
            .is_some_and(|c| c.contains(component))
    };
    // The arm of youBot A, nested as the chain goes, one capsule per link.
    let mut chain = String::from("/world/truth/youBot_A");
    let mut links = Vec::new();
    for joint in 1..=5 {
        chain = format!("{chain}/Arm_A_Joint_{joint}");
        assert!(has(&chain, "Transform3D:translation"), "no {chain}");
        links.push(format!("{chain}/link"));
    }
    let gripper = format!("{chain}/Gripper_A");
    assert!(has(&gripper, "Transform3D:translation"), "no {gripper}");
    // Link lengths of the shipped arm (assets/handover.toml): joint 2 -> 3 is 0.155 m along
    // z, 3 -> 4 is 0.135 m, 5 -> gripper is 0.13 m.
    for (link, length_m) in [(1, 0.155), (2, 0.135), (4, 0.13)] {
        let cells: Vec<_> = recording
            .cells_of(&links[link], "Capsules3D:lengths")
            .filter(|c| c.entity == links[link])
            .collect();
        assert_eq!(cells.len(), 1, "{}: {cells:?}", links[link]);
        let logged = numbers(&cells[0].value);
        assert_eq!(logged.len(), 1, "{:?}", cells[0]);
        assert!(
            (logged[0] - length_m).abs() < 1e-3,
            "{}: {logged:?}",
            links[link]
        );
    }
    // Two fingers, logged over time (they open and close).
    let fingers = format!("{gripper}/fingers");
    assert!(recording.cells_of(&fingers, "Boxes3D:half_sizes").count() > 100);
    for entity in [
        "/world/truth/youBot_A/wheels",
        "/world/truth/youBot_B/body",
        "/world/truth/youBot_B/Marker_B",
        "/world/truth/Baton",
    ] {
        assert!(
            recording.entities.contains_key(entity),
            "no {entity} in the recording"
        );
    }
    assert!(has(
        "/world/truth/Start_Position_A",
        "TransformAxes3D:axis_length"
    ));
    // Both views' ghosts of both robots, the baton and the Start Positions.
    // (Each view estimates its own robot's Start Position: its odometry.)
    for (view, start) in [
        ("youbot_a", "Start_Position_A"),
        ("youbot_b", "Start_Position_B"),
    ] {
        for frame in ["youBot_A", "youBot_B", "Baton", start] {
            let entity = format!("/world/{view}/{frame}");
            assert!(has(&entity, "Transform3D:translation"), "no {entity}");
        }
        assert!(has(
            &format!("/world/{view}/laser/points"),
            "Points3D:positions"
        ));
        for frame in ["youBot_A", "youBot_B", "Baton", start] {
            let entity = format!("/errors/{view}/{frame}");
            assert!(has(&entity, "Scalars:scalars"), "no {entity}");
        }
    }
    // A's own arm as its view estimates it (joint encoders): one frame fewer in the model.
    assert!(has(
        "/world/youbot_a/youBot_A/Arm_A_Joint_1/Arm_A_Joint_2/Arm_A_Joint_3/Arm_A_Joint_4/Gripper_A",
        "Transform3D:translation"
    ));
    assert!(has("/drift/Start_Position_A", "Scalars:scalars"));
    assert!(has("/model/graph", "GraphEdges:edges"));
    assert!(
        recording
            .cells_of("/log/topology", "TextLog:text")
            .any(|c| c.value.contains("grasp: removed placement Origin -> Baton")),
        "topology log missing"
    );
}

/// Two recordings of the same seed hold the same content (decoded and compared cell by
/// cell); another seed's differs.
#[test]
fn same_seed_gives_recordings_with_the_same_content() {
    let record = |seed: u64, name: &str| {
        let path = std::env::temp_dir().join(format!(
            "handover_same_content_{}_{name}.rrd",
            std::process::id()
        ));
        let mut recorder = Recorder::to_file(&path, "handover-same").unwrap();
        let options = HandoverOptions {
            scenario: shipped(),
            seed: Some(seed),
            duration_secs: Some(8.0),
            estimator: None,
        };
        run_handover(&options, &mut recorder).unwrap();
        recorder.finish().unwrap();
        scenarios::read_rrd(&path).unwrap().recording
    };
    let first = record(5, "first");
    let second = record(5, "second");
    assert!(first.cells.len() > 5_000, "{}", first.cells.len());
    assert_eq!(first, second);
    assert_ne!(first, record(6, "other"));
}

/// The decimal numbers in the debug text of a decoded Arrow value (`PrimitiveArray<Float32>
/// [0.155,]`: tokens with a decimal point, so not the `32` of the type name).
fn numbers(text: &str) -> Vec<f64> {
    text.split(|c: char| !(c.is_ascii_digit() || matches!(c, '.' | '-' | 'e')))
        .filter(|token| token.contains('.'))
        .filter_map(|token| token.parse().ok())
        .collect()
}

/// A run that must fail: pads with almost no friction (μ = 0.01) hold at most
/// 2·μ·F = 2 · 0.01 · 10 N = 0.2 N in the pad plane, a tenth of the baton's weight
/// (0.2 kg · 9.81 m/s² = 1.96 N): the baton slides out as the giver lifts, so it is never
/// lifted, the receiver never holds it, and the run says why (the giver's grasp phase).
#[test]
fn a_grip_without_friction_fails_the_run_with_its_reason() {
    let text = std::fs::read_to_string(shipped()).unwrap();
    let from = "grip_friction = 1.0 ";
    assert_eq!(
        text.matches(from).count(),
        1,
        "the shipped file sets grip_friction"
    );
    let slippery = text.replacen(from, "grip_friction = 0.01 ", 1);
    let path = std::env::temp_dir().join(format!(
        "handover_slippery_test_{}.toml",
        std::process::id()
    ));
    std::fs::write(&path, slippery).unwrap();
    let options = HandoverOptions {
        scenario: path,
        seed: None,
        duration_secs: None,
        estimator: None,
    };
    let m = run_handover(&options, &mut Recorder::disabled()).unwrap();
    assert!(!m.success && !m.handover_success, "{m:?}");
    // The giver's encoders see the fingers close through where the baton was: measured
    // "close: the giver's fingers missed the baton 3 times" on seeds 20261213-20261217.
    let reason = m.failure_reason.as_deref().unwrap_or("");
    assert!(
        reason.starts_with("close: "),
        "a failed run names its reason: {m:?}"
    );
}

/// The README's success figures for the variants (50 seeds each in release: the Vicon
/// outage 50 of 50, the single system 50 of 50, every view on the UKF 50 of 50, the Start
/// Position priors 0.3 m / 0.15 rad off 50 of 50), held on each file's own seed here (a
/// debug build: one run each keeps `cargo test` short); on the UKF also the two seeds that
/// failed before its outlier gate (issue 19: one false pole detection threw the receiver's
/// view of the giver 0.66 m and 0.28 m off).
#[test]
fn the_readme_variants_succeed_on_their_own_seed() {
    let assets = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets");
    let ukf = Some(worldmodel::EstimatorKind::Ukf);
    for (file, estimator, seed) in [
        ("handover_vicon_outage.toml", None, None),
        ("handover_single.toml", None, None),
        ("handover_priors_off.toml", None, None),
        ("handover.toml", ukf, None),
        ("handover.toml", ukf, Some(20261223)),
        ("handover.toml", ukf, Some(20261235)),
    ] {
        let options = HandoverOptions {
            scenario: assets.join(file),
            seed,
            duration_secs: None,
            estimator,
        };
        let m = run_handover(&options, &mut Recorder::disabled()).unwrap();
        assert!(
            m.success && m.handover_success,
            "{file} {estimator:?} {seed:?}: {m:?}"
        );
    }
}

/// Issue 20: sensors a little worse than shipped, in the simulation only (the model's noise
/// stays the shipped one). Measured over seeds 500-549 (debug CLI): laser range noise ×2
/// 50 of 50 (26 of 50 before the pole detector read the range noise off the scan: the 3 cm
/// cluster gap cut the pole into slivers), Vicon noise ×5 50 of 50 (42 of 50 before the
/// giver's gripper moved to the handover point on a line: its 21 cm jump at the engage
/// swung the baton to the floor), both 50 of 50. Held here on the seeds that failed before
/// (548 with the noisier laser, 510 with the noisier Vicon) and on the first of both.
#[test]
fn a_noisier_laser_and_a_noisier_vicon_still_hand_over() {
    let text = std::fs::read_to_string(shipped()).unwrap();
    let laser = |t: &str| {
        let line = "\nrange_noise_m = 0.01\n";
        assert_eq!(t.matches(line).count(), 2, "the shipped lasers' noise");
        t.replace(line, "\nrange_noise_m = 0.02\n")
    };
    let vicon = |t: &str| {
        let mut t = t.to_string();
        for (from, to) in [
            (
                "\nposition_noise_m = 0.0003\n",
                "\nposition_noise_m = 0.0015\n",
            ),
            (
                "\nrotation_noise_rad = 0.001\n",
                "\nrotation_noise_rad = 0.005\n",
            ),
        ] {
            assert_eq!(t.matches(from).count(), 1, "the shipped Vicon's {from}");
            t = t.replacen(from, to, 1);
        }
        t
    };
    for (name, edited, seed) in [
        ("laser x2", laser(&text), 548),
        ("vicon x5", vicon(&text), 510),
        ("both", vicon(&laser(&text)), 500),
    ] {
        let path = std::env::temp_dir().join(format!(
            "handover_noisier_{}_{}.toml",
            name.replace(' ', "_"),
            std::process::id()
        ));
        std::fs::write(&path, edited).unwrap();
        let options = HandoverOptions {
            scenario: path.clone(),
            seed: Some(seed),
            duration_secs: None,
            estimator: None,
        };
        let m = run_handover(&options, &mut Recorder::disabled()).unwrap();
        let _ = std::fs::remove_file(&path);
        assert!(
            m.success && m.handover_success && !m.baton_on_floor_at_end,
            "{name} seed {seed}: {m:?}"
        );
    }
}
