//! The lint on hand-worked models (issue 23's "Must show").
#![allow(clippy::unwrap_used, reason = "tests")]

use crate::{
    EstimatorKind, ObservationKind, PlacementDof, Query, QueryStatus, RelationDofs, RelationKind,
    World, parse_model,
};

use super::Ambiguity;

const YOUBOT_WORLD: &str = include_str!("../../../assets/youbot_world.toml");
const MULTILATERATION: &str = include_str!("../../../assets/multilateration.toml");

fn dofs(relation: &str, names: &[&str]) -> RelationDofs {
    RelationDofs {
        relation: relation.to_string(),
        dofs: names.iter().map(|s| s.to_string()).collect(),
        coupled_with: Vec::new(),
    }
}

/// A full Placement Origin -> Quad seen by a height sensor and a compass only: z is the
/// height, yaw the compass (at the identity the prior gives, yaw depends on the rotation
/// vector's z alone), nothing else depends on x, y or the roll and pitch.
fn quadcopter(kind: EstimatorKind) -> World {
    let mut world = World::new();
    world.add_system_with("quad", kind).unwrap();
    world.add_frame("Origin").unwrap();
    world.add_frame("Quad").unwrap();
    let full = RelationKind::Placement {
        dof: PlacementDof::Full,
        prior: None,
    };
    world.add_relation("Origin", "Quad", full).unwrap();
    world
        .observe(
            "baro",
            ObservationKind::Height,
            "Origin",
            "Quad",
            vec![0.1],
            &["quad"],
        )
        .unwrap();
    world
        .observe(
            "compass",
            ObservationKind::Yaw,
            "Origin",
            "Quad",
            vec![0.02],
            &["quad"],
        )
        .unwrap();
    world
}

#[test]
fn quadcopter_with_height_and_compass_leaves_x_y_roll_pitch_unconstrained() {
    let lint = quadcopter(EstimatorKind::Ukf).lint(&[]);
    let view = &lint.views[0];
    assert_eq!(
        view.unconstrained,
        vec![dofs("Origin -> Quad", &["x", "y", "roll", "pitch"])]
    );
    assert!(view.only_with_motion.is_empty() && view.rotation_from_prior.is_empty());
    assert!(view.idle_observations.is_empty(), "{view:?}");
    assert!(
        view.linearisation
            .contains("identity without one: Origin -> Quad")
    );
    // A camera on the quadcopter that no query and no observation uses.
    let mut world = quadcopter(EstimatorKind::Ukf);
    world.add_frame("Camera").unwrap();
    let mount = RelationKind::Static {
        transform: crate::Pose::translation(0.1, 0.0, 0.0),
    };
    world.add_relation("Quad", "Camera", mount).unwrap();
    let lint = world.lint(&[Query::pose("quad", "Origin", "Quad")]);
    assert_eq!(lint.unused_relations, ["Quad -> Camera"]);
    assert!(matches!(
        &lint.views[0].queries[0].status,
        QueryStatus::Partly { undetermined } if undetermined == &["x", "y", "roll", "pitch"]
    ));
    // The same line in explain's output.
    let text = quadcopter(EstimatorKind::Ukf)
        .explain("quad")
        .unwrap()
        .to_string();
    assert!(
        text.contains("unconstrained x, y, roll, pitch of Origin -> Quad"),
        "{text}"
    );
}

#[test]
fn quadcopter_on_the_cycle_estimator_ignores_both_partial_observations() {
    let view = &quadcopter(EstimatorKind::Cycle).lint(&[]).views[0];
    assert_eq!(
        view.unconstrained,
        vec![dofs(
            "Origin -> Quad",
            &["x", "y", "z", "roll", "pitch", "yaw"]
        )]
    );
    let sensors: Vec<&str> = view
        .idle_observations
        .iter()
        .map(|o| o.sensor.as_str())
        .collect();
    assert_eq!(sensors, ["baro", "compass"]);
}

#[test]
fn youbot_world_youbot_view_has_nothing_unconstrained_and_the_observer_only_the_composition() {
    for kind in EstimatorKind::ALL {
        let model = parse_model(YOUBOT_WORLD, "youbot_world.toml").unwrap();
        let world = World::from_model_with(model, kind);
        let queries = [
            Query::pose("youbot", "Origin", "youBot"),
            Query::position("youbot", "Origin", "Baton"),
            Query::pose("observer", "Origin", "youBot"),
            Query::pose("observer", "Origin", "Start Position"),
        ];
        let lint = world.lint(&queries);
        let youbot = &lint.views[0];
        // Vicon fixes Origin -> Start Position through the odometry, the laser the baton's
        // x, y; a position observation gives no yaw of the baton.
        assert!(youbot.unconstrained.is_empty(), "{kind}: {youbot}");
        assert!(youbot.only_with_motion.is_empty(), "{kind}: {youbot}");
        assert!(youbot.ambiguities.is_empty(), "{kind}: {youbot}");
        assert_eq!(
            youbot.rotation_from_prior,
            vec![dofs("Origin -> Baton", &["yaw"])]
        );
        assert!(youbot.idle_observations.is_empty(), "{kind}: {youbot}");
        assert!(
            youbot
                .queries
                .iter()
                .all(|q| q.status == QueryStatus::Answered),
            "{kind}: {youbot}"
        );
        // The observer (Vicon only, Fig. 7): Vicon fixes the composition Origin -> youBot
        // (3 DOF) of 6 unknowns; the split between the start position and the base is not
        // constrained, nor anything of the baton.
        let observer = &lint.views[1];
        let mut start = dofs("Origin -> Start Position", &["x", "y", "yaw"]);
        start.coupled_with = vec!["Start Position -> youBot".to_string()];
        let mut base = dofs("Start Position -> youBot", &["x", "y", "yaw"]);
        base.coupled_with = vec!["Origin -> Start Position".to_string()];
        assert_eq!(
            observer.unconstrained,
            vec![start, base, dofs("Origin -> Baton", &["x", "y", "yaw"])],
            "{kind}"
        );
        assert_eq!(observer.queries[0].status, QueryStatus::Answered);
        assert!(matches!(
            observer.queries[1].status,
            QueryStatus::Unanswerable { .. }
        ));
        assert!(lint.has_unanswerable_query());
        // The cycle structure's relations without a cycle are among the unconstrained ones.
        if kind != EstimatorKind::Ukf {
            let explanation = world.explain("observer").unwrap();
            assert!(!explanation.unresolved.is_empty());
            for u in &explanation.unresolved {
                assert!(
                    observer
                        .unconstrained
                        .iter()
                        .any(|d| u.relation.ends_with(&d.relation)),
                    "{kind}: {} not in {observer}",
                    u.relation
                );
            }
        }
        // Every relation is on a query's or an observation's path.
        assert!(
            lint.unused_relations.is_empty(),
            "{:?}",
            lint.unused_relations
        );
    }
}

/// The shipped multilateration file with senders 3 and 4 removed (and their observations).
fn two_senders(compass: bool) -> World {
    let mut model = parse_model(MULTILATERATION, "multilateration.toml").unwrap();
    for sensor in ["range_3", "range_4"] {
        model.remove_observation(sensor).unwrap();
    }
    for sender in ["Sender 3", "Sender 4"] {
        model.remove_relation("Origin", sender).unwrap();
    }
    if !compass {
        model.remove_observation("compass").unwrap();
    }
    World::from_model(model)
}

#[test]
fn two_senders_without_compass_fix_the_start_position_only_with_motion() {
    // At one instant two distances fix the youBot's position; the start position can still
    // swing about it (x, y and yaw together). Odometry over several poses fixes it.
    let lint = two_senders(false).lint(&[]);
    let view = &lint.views[0];
    assert!(view.unconstrained.is_empty(), "{view}");
    assert_eq!(
        view.only_with_motion,
        vec![dofs("Origin -> Start Position", &["x", "y", "yaw"])]
    );
}

#[test]
fn two_senders_with_compass_leave_a_mirror_image_that_motion_resolves() {
    // With the compass the start's yaw is fixed; the two circles about senders 1 and 2 meet
    // twice: the youBot mirrored in the senders' line x = -3 fits as well, which moves the
    // start position in x alone. Motion that is not along that line tells them apart.
    let view = &two_senders(true).lint(&[]).views[0];
    assert!(view.unconstrained.is_empty() && view.only_with_motion.is_empty());
    assert_eq!(
        view.ambiguities,
        vec![Ambiguity {
            dofs: vec![dofs("Origin -> Start Position", &["x"])],
            resolved_by_motion: true,
        }],
        "{view}"
    );
    // Four senders: one solution.
    let model = parse_model(MULTILATERATION, "multilateration.toml").unwrap();
    let shipped = World::from_model(model).lint(&[]);
    assert!(shipped.views[0].is_clean(), "{}", shipped.views[0]);
}

#[test]
fn a_senders_height_with_planar_motion_is_unconstrained() {
    // Sender 1's position unknown (a full Placement with its prior at the shipped spot, on
    // the floor like the youBot): the distance's derivative by the sender's z is
    // (z_sender - z_youbot) / d = 0 for every planar pose of the base; its rotation moves no
    // distance.
    let text = MULTILATERATION.replace(
        "kind = \"static\"\nfrom = \"Origin\"\nto = \"Sender 1\"\ntransform = { translation = [-3.0, -3.0, 0.0] }",
        "kind = \"placement\"\nfrom = \"Origin\"\nto = \"Sender 1\"\ndof = \"full\"\nprior = { translation = [-3.0, -3.0, 0.0] }",
    );
    assert_ne!(text, MULTILATERATION);
    let model = parse_model(&text, "multilateration.toml").unwrap();
    let view = &World::from_model(model).lint(&[]).views[0];
    assert_eq!(
        view.unconstrained,
        vec![dofs("Origin -> Sender 1", &["z", "roll", "pitch", "yaw"])],
        "{view}"
    );
}

#[test]
fn a_marker_offset_on_the_base_is_told_from_the_start_position_only_when_turning() {
    // Vicon sees the position of a marker whose offset on the base is unknown. Translating,
    // p_k = s + R(θ)·(t_k + R(ψ)·m): the odometry's t_k fix θ, but s + R(θ)·R(ψ)·m stays one
    // unknown; turning (ψ_k changing) separates s and m. No position gives the marker's yaw.
    let text = r#"
[model]
systems = ["robot"]
estimator = "ukf"
frames = ["Origin", "Start Position", "youBot", "Marker"]
[[model.relations]]
kind = "placement"
from = "Origin"
to = "Start Position"
dof = "planar"
[[model.relations]]
kind = "dynamic"
from = "Start Position"
to = "youBot"
motion = "omni_base"
[[model.relations]]
kind = "placement"
from = "youBot"
to = "Marker"
dof = "planar"
[[model.observations]]
sensor = "odometry"
kind = "pose"
from = "Start Position"
to = "youBot"
noise = [0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
systems = ["robot"]
[[model.observations]]
sensor = "vicon"
kind = "position"
from = "Origin"
to = "Marker"
noise = [0.001, 0.001, 0.001]
systems = ["robot"]
"#;
    let model = parse_model(text, "marker.toml").unwrap();
    let view = &World::from_model(model).lint(&[]).views[0];
    let plain = |list: &[RelationDofs]| -> Vec<(String, Vec<String>)> {
        list.iter()
            .map(|d| (d.relation.clone(), d.dofs.clone()))
            .collect()
    };
    let named = |relation: &str, dofs: &[&str]| {
        (
            relation.to_string(),
            dofs.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
        )
    };
    assert!(view.unconstrained.is_empty(), "{view}");
    assert_eq!(
        plain(&view.only_when_turning),
        [
            named("Origin -> Start Position", &["x", "y"]),
            named("youBot -> Marker", &["x", "y"])
        ],
        "{view}"
    );
    assert_eq!(
        plain(&view.only_with_motion),
        [named("Origin -> Start Position", &["yaw"])]
    );
    assert_eq!(
        plain(&view.rotation_from_prior),
        [named("youBot -> Marker", &["yaw"])]
    );
}
