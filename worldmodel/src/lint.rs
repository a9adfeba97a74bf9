//! Model lint: before a run, what each view can and cannot derive, from the model alone.
//!
//! For every view ([`World::lint`]): the degrees of freedom no observation of the view
//! constrains, those constrained only when the robot moves, the rotations only a prior gives
//! (a position observation's chain), the observations that constrain nothing, and the
//! answerability of the queries the application declares it needs. The analysis is the rank
//! of the stacked observation Jacobians with respect to the view's state (`lint/observability.rs`),
//! linearised at the Placements' priors (identity where a Placement has none) and at generic
//! configurations of the Dynamic Connections; no samples are needed.
//!
//! The estimator decides the observation set: the UKF uses every observation of the view; the
//! cycle and time-aware estimators ignore partial observations (distance, yaw, orientation,
//! height), so for them a relation no full observation closes a cycle over is unconstrained,
//! and a position observation gives no rotation.
//!
//! # Example
//! ```
//! use worldmodel::{World, EstimatorKind, RelationKind, PlacementDof, ObservationKind};
//! let mut world = World::new();
//! world.add_system_with("quad", EstimatorKind::Ukf)?;
//! world.add_frame("Origin")?;
//! world.add_frame("Quad")?;
//! world.add_relation("Origin", "Quad", RelationKind::Placement { dof: PlacementDof::Full, prior: None })?;
//! world.observe("baro", ObservationKind::Height, "Origin", "Quad", vec![0.1], &["quad"])?;
//! world.observe("compass", ObservationKind::Yaw, "Origin", "Quad", vec![0.02], &["quad"])?;
//! let lint = world.lint(&[]);
//! assert_eq!(lint.views[0].unconstrained[0].to_string(), "x, y, roll, pitch of Origin -> Quad");
//! # Ok::<(), worldmodel::Error>(())
//! ```

mod observability;
#[cfg(test)]
mod tests;

use serde::Serialize;

use crate::estimator::ukf::layout::{ObservationRole, logical_path};
use crate::{EstimatorKind, Model, World};
use observability::{Component, Configs, MOTION_CONFIGURATIONS, Solved, ViewProblem, is_rotation};

/// What a declared query needs of the pose `from_from_to`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum QueryNeed {
    /// All six components.
    Pose,
    /// The translation only (where an object is, not how it is turned).
    Position,
}

/// A query the application declares it needs answered in one system's view.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Query {
    /// The system whose view answers it.
    pub system: String,
    /// Start frame.
    pub from: String,
    /// End frame.
    pub to: String,
    /// What it needs.
    pub need: QueryNeed,
}

impl Query {
    /// A query of the full pose `from_from_to` in `system`'s view.
    pub fn pose(system: &str, from: &str, to: &str) -> Self {
        Self::new(system, from, to, QueryNeed::Pose)
    }

    /// A query of the position of `to` in `from` in `system`'s view.
    pub fn position(system: &str, from: &str, to: &str) -> Self {
        Self::new(system, from, to, QueryNeed::Position)
    }

    fn new(system: &str, from: &str, to: &str, need: QueryNeed) -> Self {
        Self {
            system: system.to_string(),
            from: from.to_string(),
            to: to.to_string(),
            need,
        }
    }
}

/// Some degrees of freedom of one logical relation.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Default)]
pub struct RelationDofs {
    /// The relation, `from -> to`.
    pub relation: String,
    /// Its degrees of freedom in question (`x, y, z, roll, pitch, yaw`; `angle`, `offset`).
    pub dofs: Vec<String>,
    /// Relations with which only a combination is constrained (their split is not).
    pub coupled_with: Vec<String>,
}

impl std::fmt::Display for RelationDofs {
    /// `x, y, roll, pitch of Origin -> Quad`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} of {}", self.dofs.join(", "), self.relation)
    }
}

/// An observation of the view that constrains nothing in it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct IdleObservation {
    /// Its sensor.
    pub sensor: String,
    /// Why.
    pub reason: String,
}

/// Whether a declared query can be answered.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum QueryStatus {
    /// Every component it needs is constant or constrained by the view's observations.
    Answered,
    /// Some components come from priors only.
    Partly {
        /// The components no observation constrains (`x, y, z, roll, pitch, yaw` of the
        /// query's pose).
        undetermined: Vec<String>,
    },
    /// Nothing the view observes constrains it (or no relations join its frames).
    Unanswerable {
        /// Why.
        reason: String,
    },
}

/// A declared query and its status in its view.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct QueryLint {
    /// The query.
    pub query: Query,
    /// Its status.
    pub status: QueryStatus,
}

/// A second solution that fits one configuration's observations as well (a mirror image).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Ambiguity {
    /// The degrees of freedom on which the solutions differ.
    pub dofs: Vec<RelationDofs>,
    /// Whether the observations over several configurations (the robot moving and turning)
    /// tell them apart.
    pub resolved_by_motion: bool,
}

/// What one view can and cannot derive.
#[derive(Clone, Debug, PartialEq, Serialize, Default)]
pub struct ViewLint {
    /// The view's system.
    pub system: String,
    /// Its estimator (`cycle`, `time_aware`, `ukf`).
    pub estimator: String,
    /// The linearisation point used.
    pub linearisation: String,
    /// Degrees of freedom no observation of the view constrains, even with motion.
    pub unconstrained: Vec<RelationDofs>,
    /// Degrees of freedom constrained only when the robot moves (observable only if the
    /// Dynamic Connections change; translating is enough).
    pub only_with_motion: Vec<RelationDofs>,
    /// Degrees of freedom constrained only when the robot turns (or its joints move):
    /// translating alone leaves them undetermined, as straight driving cannot tell a marker
    /// offset on the base from the start position.
    pub only_when_turning: Vec<RelationDofs>,
    /// Rotations of a relation whose translation a position observation fixes: only the
    /// prior (or, for the cycle estimator, the sensor frame's rotation) gives them.
    pub rotation_from_prior: Vec<RelationDofs>,
    /// Second solutions of one configuration's observations.
    pub ambiguities: Vec<Ambiguity>,
    /// Observations of the view that constrain nothing in it.
    pub idle_observations: Vec<IdleObservation>,
    /// The declared queries of this view.
    pub queries: Vec<QueryLint>,
}

impl ViewLint {
    /// Whether the view has nothing to warn about.
    pub fn is_clean(&self) -> bool {
        self.unconstrained.is_empty()
            && self.only_with_motion.is_empty()
            && self.only_when_turning.is_empty()
            && self.ambiguities.iter().all(|a| a.resolved_by_motion)
            && self.idle_observations.is_empty()
            && self
                .queries
                .iter()
                .all(|q| q.status == QueryStatus::Answered)
    }

    /// The findings as lines (`unconstrained x, y of Origin -> Quad: ...`), without the view's
    /// header.
    pub fn lines(&self) -> Vec<String> {
        let mut out = Vec::new();
        let coupling = |d: &RelationDofs| {
            if d.coupled_with.is_empty() {
                String::new()
            } else {
                format!(
                    "; only its combination with {} is constrained",
                    d.coupled_with.join(", ")
                )
            }
        };
        for d in &self.unconstrained {
            out.push(if d.coupled_with.is_empty() {
                format!("unconstrained {d}: no observation of this view constrains it")
            } else {
                format!("unconstrained {d}{}", coupling(d).replacen(';', ":", 1))
            });
        }
        for d in &self.only_with_motion {
            out.push(format!(
                "only with motion {d}: constrained only when the robot moves{}",
                coupling(d)
            ));
        }
        for d in &self.only_when_turning {
            out.push(format!(
                "only when turning {d}: translating alone leaves it open; the robot must turn (or its joints move){}",
                coupling(d)
            ));
        }
        for a in &self.ambiguities {
            let dofs: Vec<String> = a.dofs.iter().map(ToString::to_string).collect();
            out.push(if a.resolved_by_motion {
                format!(
                    "only with motion {}: two values fit one instant's observations (a mirror image); motion tells them apart",
                    dofs.join("; ")
                )
            } else {
                format!(
                    "ambiguous {}: two values fit the observations, even with motion",
                    dofs.join("; ")
                )
            });
        }
        for d in &self.rotation_from_prior {
            out.push(format!(
                "rotation from the prior only {d}: a position observation gives no rotation"
            ));
        }
        for o in &self.idle_observations {
            out.push(format!("idle observation {}: {}", o.sensor, o.reason));
        }
        for q in &self.queries {
            let name = format!(
                "query {} -> {} ({})",
                q.query.from,
                q.query.to,
                match q.query.need {
                    QueryNeed::Pose => "pose",
                    QueryNeed::Position => "position",
                }
            );
            out.push(match &q.status {
                QueryStatus::Answered => format!("{name}: answered"),
                QueryStatus::Partly { undetermined } => {
                    format!("{name}: {} from priors only", undetermined.join(", "))
                }
                QueryStatus::Unanswerable { reason } => {
                    format!("{name}: CANNOT be answered: {reason}")
                }
            });
        }
        out
    }
}

impl std::fmt::Display for ViewLint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "view `{}` ({}):", self.system, self.estimator)?;
        writeln!(f, "  linearised at {}", self.linearisation)?;
        let lines = self.lines();
        if self.unconstrained.is_empty()
            && self.only_with_motion.is_empty()
            && self.only_when_turning.is_empty()
            && self.ambiguities.is_empty()
        {
            writeln!(
                f,
                "  every degree of freedom{} is constrained by an observation",
                if self.rotation_from_prior.is_empty() {
                    ""
                } else {
                    " but the rotations below"
                }
            )?;
        }
        for line in lines {
            writeln!(f, "  {line}")?;
        }
        Ok(())
    }
}

/// The lint of a whole world: one [`ViewLint`] per view, and what the declared queries
/// leave unused.
#[derive(Clone, Debug, PartialEq, Serialize, Default)]
pub struct Lint {
    /// One per view, in the model's order of systems.
    pub views: Vec<ViewLint>,
    /// Logical relations no declared query's path uses (empty without declared queries).
    pub unused_relations: Vec<String>,
}

impl Lint {
    /// Whether a declared query cannot be answered at all.
    pub fn has_unanswerable_query(&self) -> bool {
        self.views.iter().any(|v| {
            v.queries
                .iter()
                .any(|q| matches!(q.status, QueryStatus::Unanswerable { .. }))
        })
    }

    /// Every finding as a line `view `S`: ...` (what a run prints as warnings).
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        for v in &self.views {
            for line in v.lines() {
                if line.ends_with(": answered") {
                    continue;
                }
                out.push(format!("view `{}`: {line}", v.system));
            }
        }
        for r in &self.unused_relations {
            out.push(format!(
                "relation {r}: no declared query and no observation uses it"
            ));
        }
        out
    }
}

impl std::fmt::Display for Lint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for v in &self.views {
            write!(f, "{v}")?;
        }
        if !self.unused_relations.is_empty() {
            writeln!(
                f,
                "relations no declared query and no observation uses: {}",
                self.unused_relations.join(", ")
            )?;
        }
        Ok(())
    }
}

const COMPONENTS: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

fn relation_label(model: &Model, rid: crate::RelationId) -> String {
    model.relation(rid).map_or_else(
        || "?".to_string(),
        |r| format!("{} -> {}", model.frame_name(r.from), model.frame_name(r.to)),
    )
}

/// The lint of `system`'s view of `model` running `kind`, with the view's declared queries.
pub(crate) fn lint_view(
    model: &Model,
    system: &str,
    kind: EstimatorKind,
    queries: &[Query],
) -> ViewLint {
    let mut idle = Vec::new();
    // The observation set of the estimator: the cycle and time-aware estimators take full
    // observations only.
    let mut used = model.clone();
    if kind != EstimatorKind::Ukf {
        let partial: Vec<(String, &'static str)> = model
            .observations()
            .filter(|(_, o)| o.systems.iter().any(|s| s == system) && !o.kind.gives_full_pose())
            .map(|(_, o)| (o.sensor.clone(), o.kind.name()))
            .collect();
        for (sensor, what) in partial {
            // The sensor is in the model: removing it cannot fail.
            let _ = used.remove_observation(&sensor);
            idle.push(IdleObservation {
                sensor,
                reason: format!(
                    "the {} estimator ignores {what} observations (partial: they need the UKF)",
                    kind.name()
                ),
            });
        }
    }
    let (problem, layout) = ViewProblem::derive(&used, system);
    for (oid, role) in &layout.roles {
        let reason = match role {
            ObservationRole::NothingToEstimate => {
                "every relation on its path is a Fixed Position or given by another sensor"
            }
            ObservationRole::NotConnected => "no path of logical relations joins its frames",
            ObservationRole::NotAState => {
                "a state observation needs a Dynamic Connection from -> to between its frames"
            }
            _ => continue,
        };
        if let Some(o) = used.observation(*oid) {
            idle.push(IdleObservation {
                sensor: o.sensor.clone(),
                reason: reason.to_string(),
            });
        }
    }
    let instant = problem.solve(&used, Configs::INSTANT);
    let translating = problem.solve(&used, Configs::TRANSLATING);
    let motion = problem.solve(&used, Configs::MOVING);
    for (m, informative) in problem.measuring.iter().zip(&motion.informative) {
        if !informative && let Some(o) = used.observation(m.oid) {
            idle.push(IdleObservation {
                sensor: o.sensor.clone(),
                reason: format!(
                    "its expected {} does not change with any state variable of the view",
                    o.kind.name()
                ),
            });
        }
    }
    idle.sort_by(|a, b| a.sensor.cmp(&b.sensor));
    // Relations on the path of a position observation: their unconstrained rotations come
    // from the prior.
    let position_paths: Vec<crate::RelationId> = problem
        .measuring
        .iter()
        .filter(|m| m.kind == crate::ObservationKind::Position)
        .flat_map(|m| m.path.iter().map(|(r, _)| *r))
        .collect();
    let mut out = ViewLint {
        system: system.to_string(),
        estimator: kind.name().to_string(),
        linearisation: linearisation(&used, &problem),
        idle_observations: idle,
        ..ViewLint::default()
    };
    for (i, s) in problem.state.iter().enumerate() {
        let label = relation_label(&used, s.rid);
        let coupled = |solved: &Solved| -> Vec<String> {
            solved
                .coupled
                .iter()
                .filter_map(|&(a, b)| match (a == i, b == i) {
                    (true, _) => Some(relation_label(&used, problem.state[b].rid)),
                    (_, true) => Some(relation_label(&used, problem.state[a].rid)),
                    _ => None,
                })
                .collect()
        };
        let translation_fixed = s
            .names
            .iter()
            .zip(&motion.undetermined[i])
            .all(|(n, u)| is_rotation(n) || !u);
        let from_prior = translation_fixed && position_paths.contains(&s.rid);
        let (mut never, mut moving, mut turning, mut prior_rot) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (k, name) in s.names.iter().enumerate() {
            let (now, straight, later) = (
                instant.undetermined[i][k],
                translating.undetermined[i][k],
                motion.undetermined[i][k],
            );
            if later && from_prior && is_rotation(name) {
                prior_rot.push(name.to_string());
            } else if later {
                never.push(name.to_string());
            } else if now && straight {
                turning.push(name.to_string());
            } else if now {
                moving.push(name.to_string());
            }
        }
        let dofs = |dofs: Vec<String>, coupled_with: Vec<String>| RelationDofs {
            relation: label.clone(),
            dofs,
            coupled_with,
        };
        if !never.is_empty() {
            out.unconstrained.push(dofs(never, coupled(&motion)));
        }
        if !moving.is_empty() {
            out.only_with_motion.push(dofs(moving, coupled(&instant)));
        }
        if !turning.is_empty() {
            out.only_when_turning
                .push(dofs(turning, coupled(&translating)));
        }
        if !prior_rot.is_empty() {
            out.rotation_from_prior.push(dofs(prior_rot, Vec::new()));
        }
    }
    let named = |differs: &[Vec<bool>]| -> Vec<RelationDofs> {
        problem
            .state
            .iter()
            .zip(differs)
            .filter(|(_, d)| d.iter().any(|x| *x))
            .map(|(s, d)| RelationDofs {
                relation: relation_label(&used, s.rid),
                dofs: s
                    .names
                    .iter()
                    .zip(d)
                    .filter(|(_, x)| **x)
                    .map(|(n, _)| n.to_string())
                    .collect(),
                coupled_with: Vec::new(),
            })
            .collect()
    };
    let second = named(&instant.second_solution);
    if !second.is_empty() {
        out.ambiguities.push(Ambiguity {
            dofs: second,
            resolved_by_motion: named(&motion.second_solution).is_empty(),
        });
    }
    for q in queries.iter().filter(|q| q.system == system) {
        let status = query_status(&used, &problem, &motion, q);
        out.queries.push(QueryLint {
            query: q.clone(),
            status,
        });
    }
    out
}

fn query_status(model: &Model, problem: &ViewProblem, motion: &Solved, q: &Query) -> QueryStatus {
    let (Ok(a), Ok(b)) = (model.frame(&q.from), model.frame(&q.to)) else {
        return QueryStatus::Unanswerable {
            reason: "a frame of it is not in the model".to_string(),
        };
    };
    let Some(path) = logical_path(model, a, b) else {
        return QueryStatus::Unanswerable {
            reason: "no path of logical relations joins its frames".to_string(),
        };
    };
    let components = problem.query_components(model, &path, motion, Configs::MOVING);
    let needed = match q.need {
        QueryNeed::Pose => 6,
        QueryNeed::Position => 3,
    };
    let undetermined: Vec<String> = (0..needed)
        .filter(|k| components[*k] == Component::Undetermined)
        .map(|k| COMPONENTS[k].to_string())
        .collect();
    let varying = (0..needed)
        .filter(|k| components[*k] != Component::Constant)
        .count();
    if undetermined.is_empty() {
        QueryStatus::Answered
    } else if undetermined.len() == varying {
        QueryStatus::Unanswerable {
            reason: format!(
                "no observation of the view constrains its {}: only priors give it",
                undetermined.join(", ")
            ),
        }
    } else {
        QueryStatus::Partly { undetermined }
    }
}

fn linearisation(model: &Model, problem: &ViewProblem) -> String {
    let without: Vec<String> = problem
        .state
        .iter()
        .filter(|s| !s.has_prior)
        .map(|s| relation_label(model, s.rid))
        .collect();
    let mut text = "the Placements' priors".to_string();
    if !without.is_empty() {
        text.push_str(&format!(" (identity without one: {})", without.join(", ")));
    }
    text.push_str(&format!(
        ", the Dynamic Connections at generic configurations (1 instant; {MOTION_CONFIGURATIONS} translating, {MOTION_CONFIGURATIONS} translating and turning); rates left out (they follow from the positions over time)"
    ));
    text
}

impl World {
    /// The lint of every view: what it can and cannot derive from the model alone, and the
    /// status of the `queries` the application declares it needs (see the module
    /// documentation of `lint`). Relations on the path of no declared query and of no
    /// observation are listed when `queries` is not empty.
    pub fn lint(&self, queries: &[Query]) -> Lint {
        let model = self.model();
        let views = self
            .views()
            .iter()
            .map(|v| lint_view(model, v.system(), v.estimator_kind(), queries))
            .collect();
        let mut unused_relations = Vec::new();
        if !queries.is_empty() {
            let mut used = std::collections::HashSet::new();
            let ends = queries
                .iter()
                .filter_map(|q| Some((model.frame(&q.from).ok()?, model.frame(&q.to).ok()?)))
                .chain(model.observations().map(|(_, o)| (o.from, o.to)));
            for (a, b) in ends.collect::<Vec<_>>() {
                if let Some(path) = logical_path(model, a, b) {
                    used.extend(path.into_iter().map(|(r, _)| r));
                }
            }
            unused_relations = model
                .relations()
                .filter(|(rid, _)| !used.contains(rid))
                .map(|(rid, _)| relation_label(model, rid))
                .collect();
        }
        Lint {
            views,
            unused_relations,
        }
    }
}
