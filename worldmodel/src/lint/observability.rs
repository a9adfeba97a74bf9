//! The observability analysis behind the model lint: the stacked observation Jacobians of
//! one view with respect to its state, from the model alone.
//!
//! The unknowns are the position variables of every state relation of the UKF layout
//! (`estimator/ukf/layout.rs`: a Placement's 3 or 6 DOF, a Dynamic Connection's position
//! variables; rates are left out: they follow from the positions over time). Each measuring
//! observation's expected value is composed along its path of logical relations with the
//! UKF's own observation functions (`estimator/ukf/measure.rs`): Fixed Positions, sensor-given
//! Dynamic Connections (odometry, encoders) at a generic configuration, state relations from
//! the unknowns. Placements are linearised at their priors (identity without one), Dynamic
//! Connections at generic configurations.
//!
//! Three problems are built ([`Configs`]): one configuration of every Dynamic Connection
//! (one instant); [`MOTION_CONFIGURATIONS`] of them with the bases translating only; as many
//! with the bases translating and turning and the joints moving. The Placements are shared
//! across configurations, each configuration's state Dynamic Connections are unknowns of
//! their own. A direction in the null space of the first but not of the third is constrained
//! only by motion; if the second keeps it, only by turning.

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector, SymmetricEigen};

use crate::calibrate::lm;
use crate::estimator::ukf::layout::{Layout, RelationPath};
use crate::estimator::ukf::measure::{self, StateModel};
use crate::{
    Measurement, Model, MotionModel, ObservationId, ObservationKind, Pose, RelationId,
    RelationKind, UNOBSERVABLE_EIGENVALUE,
};

/// How many configurations of the Dynamic Connections the motion problem stacks.
pub(crate) const MOTION_CONFIGURATIONS: usize = 4;

/// A variable's share of the null space above which it counts as undetermined
/// (`|P_null · e_i|² > 0.01`: a weight of more than 0.1 in the null directions).
const UNDETERMINED_SHARE: f64 = 0.01;

/// A Jacobian column smaller than this times the largest (at least 1) is zero.
const ZERO_COLUMN: f64 = 1e-7;

/// How many starting points the search for a second solution tries.
const SEARCH_STARTS: usize = 12;

/// Which configurations of the Dynamic Connections a problem stacks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Configs {
    /// How many.
    pub count: usize,
    /// Whether the bases turn and the joints move between them (else the bases only
    /// translate, at the yaw of the first, and the joints stay).
    pub turning: bool,
}

impl Configs {
    /// One instant.
    pub(crate) const INSTANT: Configs = Configs {
        count: 1,
        turning: false,
    };
    /// The bases translate only.
    pub(crate) const TRANSLATING: Configs = Configs {
        count: MOTION_CONFIGURATIONS,
        turning: false,
    };
    /// The bases translate and turn, the joints move.
    pub(crate) const MOVING: Configs = Configs {
        count: MOTION_CONFIGURATIONS,
        turning: true,
    };

    /// Configuration `c` of a motion model's position variables: no zeros, no symmetric
    /// values; with `turning`, the base both moved and turned between any two.
    pub(crate) fn at(&self, motion: &MotionModel, c: usize) -> Vec<f64> {
        const BASE: [[f64; 3]; MOTION_CONFIGURATIONS] = [
            [0.7, -0.4, 0.5],
            [1.9, 0.8, -0.6],
            [-0.5, 1.6, 1.4],
            [0.3, -1.2, 2.3],
        ];
        const JOINT: [f64; MOTION_CONFIGURATIONS] = [0.35, -0.6, 0.9, 0.15];
        let c = c % MOTION_CONFIGURATIONS;
        let still = if self.turning { c } else { 0 };
        match motion {
            MotionModel::OmniBase => vec![BASE[c][0], BASE[c][1], BASE[still][2]],
            MotionModel::Revolute { .. } | MotionModel::Prismatic { .. } => vec![JOINT[still]],
        }
    }
}

/// The names of a relation's degrees of freedom in the lint: `x, y, yaw` (planar Placement,
/// omnidirectional base), `x, y, z, roll, pitch, yaw` (full Placement: the translation and the
/// rotation vector of a right perturbation, about the child's axes), `angle`, `offset`.
pub(crate) fn dof_names(kind: &RelationKind) -> Vec<&'static str> {
    let positions = match kind {
        RelationKind::Dynamic { motion } => motion.position_dim(),
        _ => kind.state_dim(),
    };
    kind.state_variables()
        .into_iter()
        .take(positions)
        .map(|name| match name {
            "rx" => "roll",
            "ry" => "pitch",
            "rz" => "yaw",
            name => name,
        })
        .collect()
}

/// Whether a degree of freedom is a rotation.
pub(crate) fn is_rotation(name: &str) -> bool {
    matches!(name, "roll" | "pitch" | "yaw" | "angle")
}

/// One state relation of the view.
#[derive(Clone, Debug)]
pub(crate) struct StateRelation {
    pub rid: RelationId,
    pub model: StateModel,
    /// Its prior mean (position part) for a Placement.
    pub prior: Vec<f64>,
    /// Prior std devs of its position variables (the search's spread).
    pub spread: Vec<f64>,
    pub names: Vec<&'static str>,
    /// A Dynamic Connection: one copy of its variables per configuration.
    pub dynamic: bool,
    /// Whether the Placement has a prior (else it is linearised at identity).
    pub has_prior: bool,
}

/// A measuring observation with its path.
#[derive(Clone, Debug)]
pub(crate) struct Measuring {
    pub oid: ObservationId,
    pub path: RelationPath,
    pub kind: ObservationKind,
    /// For a state observation: the state relation whose position it measures.
    pub state_of: Option<usize>,
}

/// The view's unknowns and measurements, built once; evaluated for 1 or N configurations.
#[derive(Clone, Debug)]
pub(crate) struct ViewProblem {
    pub state: Vec<StateRelation>,
    pub index_of: HashMap<RelationId, usize>,
    pub measuring: Vec<Measuring>,
}

/// What one problem (one instant, or motion) says.
#[derive(Clone, Debug)]
pub(crate) struct Solved {
    /// Per state relation and DOF (configuration 0): undetermined.
    pub undetermined: Vec<Vec<bool>>,
    /// Pairs of state relations whose joint null space is larger than their own ones: only a
    /// combination of them is constrained.
    pub coupled: Vec<(usize, usize)>,
    /// Per measuring observation: whether any unknown moves its expected value.
    pub informative: Vec<bool>,
    /// The null space (columns, in column-normalised coordinates) and the column scales.
    null: DMatrix<f64>,
    scales: Vec<f64>,
    /// Relation DOFs on which a second solution differs (empty: none found).
    pub second_solution: Vec<Vec<bool>>,
}

impl ViewProblem {
    /// The problem of `system`'s view of `model` (the observations of `model` in the view;
    /// the caller removes those its estimator ignores).
    pub(crate) fn derive(model: &Model, system: &str) -> (ViewProblem, Layout) {
        let layout = Layout::derive(model, system);
        let mut state = Vec::new();
        let mut index_of = HashMap::new();
        let mut rids: Vec<RelationId> = layout.block_of.keys().copied().collect();
        rids.sort();
        for rid in rids {
            let Some(r) = model.relation(rid) else {
                continue;
            };
            let Some((state_model, mean)) = StateModel::of(&r.kind) else {
                continue;
            };
            let names = dof_names(&r.kind);
            let n = names.len();
            let noise = r.noise_or_default();
            let (dynamic, has_prior) = match &r.kind {
                RelationKind::Dynamic { .. } => (true, true),
                RelationKind::Placement { prior, .. } => (false, prior.is_some()),
                RelationKind::Static { .. } => (false, true),
            };
            index_of.insert(rid, state.len());
            state.push(StateRelation {
                rid,
                model: state_model,
                prior: mean.into_iter().take(n).collect(),
                spread: noise.prior_std.iter().copied().take(n).collect(),
                names,
                dynamic,
                has_prior,
            });
        }
        let mut measuring = Vec::new();
        for block in &layout.blocks {
            for (oid, path) in &block.observations {
                let Some(o) = model.observation(*oid) else {
                    continue;
                };
                let state_of = if o.kind == ObservationKind::State {
                    path.first().and_then(|(rid, _)| index_of.get(rid).copied())
                } else {
                    None
                };
                measuring.push(Measuring {
                    oid: *oid,
                    path: path.clone(),
                    kind: o.kind,
                    state_of,
                });
            }
        }
        measuring.sort_by_key(|m| m.oid);
        let problem = ViewProblem {
            state,
            index_of,
            measuring,
        };
        (problem, layout)
    }

    /// Number of unknowns for `configs` configurations, and the column of each state
    /// relation's first variable at configuration `c`.
    fn columns(&self, configs: Configs) -> (usize, Vec<Vec<usize>>) {
        let mut n = 0;
        let mut offsets = Vec::with_capacity(self.state.len());
        for s in &self.state {
            let copies = if s.dynamic { configs.count } else { 1 };
            let mut at = Vec::with_capacity(configs.count);
            for c in 0..configs.count {
                at.push(n + s.names.len() * c.min(copies - 1));
            }
            n += s.names.len() * copies;
            offsets.push(at);
        }
        (n, offsets)
    }

    /// The linearisation point: Placements at their priors, Dynamic Connections at generic
    /// configurations.
    fn start(&self, configs: Configs) -> DVector<f64> {
        let (n, offsets) = self.columns(configs);
        let mut u = DVector::zeros(n);
        for (s, at) in self.state.iter().zip(&offsets) {
            for (c, &offset) in at.iter().enumerate() {
                let values = match &s.model {
                    StateModel::Motion(motion) => configs.at(motion, c),
                    _ => s.prior.clone(),
                };
                for (k, v) in values.iter().enumerate().take(s.names.len()) {
                    u[offset + k] = *v;
                }
            }
        }
        u
    }

    fn state_poses(&self, u: &[f64], offsets: &[Vec<usize>], c: usize, out: &mut Vec<Pose>) {
        out.clear();
        for (s, at) in self.state.iter().zip(offsets) {
            let o = at[c];
            out.push(s.model.pose(&u[o..o + s.names.len()]));
        }
    }

    /// `from_from_to` of one relation at configuration `c`.
    fn relation_pose(
        &self,
        model: &Model,
        rid: RelationId,
        configs: Configs,
        c: usize,
        poses: &[Pose],
    ) -> Pose {
        if let Some(&i) = self.index_of.get(&rid) {
            return poses[i];
        }
        match model.relation(rid).map(|r| &r.kind) {
            Some(RelationKind::Static { transform }) => *transform,
            Some(RelationKind::Dynamic { motion }) => motion.transform(&configs.at(motion, c)),
            // A Placement is always state; a removed relation is not on a live path.
            _ => Pose::identity(),
        }
    }

    /// The pose composed along a path at configuration `c`.
    pub(crate) fn compose(
        &self,
        model: &Model,
        path: &RelationPath,
        configs: Configs,
        c: usize,
        poses: &[Pose],
    ) -> Pose {
        let mut pose = Pose::identity();
        for (rid, forward) in path {
            let p = self.relation_pose(model, *rid, configs, c, poses);
            if *forward {
                pose *= p;
            } else {
                pose *= p.inverse();
            }
        }
        pose
    }

    fn state_q<'u>(
        &self,
        m: &Measuring,
        u: &'u [f64],
        offsets: &[Vec<usize>],
        c: usize,
    ) -> &'u [f64] {
        match m.state_of {
            Some(i) => {
                let o = offsets[i][c];
                &u[o..o + self.state[i].names.len()]
            }
            None => &[],
        }
    }

    /// The measurement each observation would give at `u`, per configuration.
    fn references(&self, model: &Model, u: &DVector<f64>, configs: Configs) -> Vec<Measurement> {
        let (_, offsets) = self.columns(configs);
        let mut poses = Vec::new();
        let mut out = Vec::new();
        for c in 0..configs.count {
            self.state_poses(u.as_slice(), &offsets, c, &mut poses);
            for m in &self.measuring {
                let expected = self.compose(model, &m.path, configs, c, &poses);
                let q = self.state_q(m, u.as_slice(), &offsets, c);
                let dim = model.observation(m.oid).map_or(0, |o| o.noise_std.len());
                let like =
                    measure::measurement_like(&measure::placeholder(m.kind, dim), &expected, q);
                out.push(like);
            }
        }
        out
    }

    /// The stacked residuals at `u` against `references`, and each residual's observation.
    fn residuals(
        &self,
        model: &Model,
        u: &DVector<f64>,
        references: &[Measurement],
        configs: Configs,
    ) -> (DVector<f64>, Vec<usize>) {
        let (_, offsets) = self.columns(configs);
        let mut poses = Vec::new();
        let mut values = Vec::new();
        let mut owner = Vec::new();
        let mut buffer = [0.0; 16];
        let mut k = 0;
        for c in 0..configs.count {
            self.state_poses(u.as_slice(), &offsets, c, &mut poses);
            for (mi, m) in self.measuring.iter().enumerate() {
                let value = &references[k];
                k += 1;
                let rows = measure::residual_dim(value).min(buffer.len());
                let expected = self.compose(model, &m.path, configs, c, &poses);
                let q = self.state_q(m, u.as_slice(), &offsets, c);
                let omni = m.state_of.is_some_and(|i| {
                    matches!(
                        self.state[i].model,
                        StateModel::Motion(MotionModel::OmniBase)
                    )
                });
                measure::residual(value, &expected, Some((q, omni)), &mut buffer[..rows]);
                values.extend_from_slice(&buffer[..rows]);
                owner.extend(std::iter::repeat_n(mi, rows));
            }
        }
        (DVector::from_vec(values), owner)
    }

    /// Solves the problem of `configs` configurations: null space, undetermined DOFs,
    /// coupled relations, and a second solution if one fits as well.
    pub(crate) fn solve(&self, model: &Model, configs: Configs) -> Solved {
        let u0 = self.start(configs);
        let references = self.references(model, &u0, configs);
        let f = |u: &DVector<f64>| self.residuals(model, u, &references, configs).0;
        let free = vec![true; u0.len()];
        let j = lm::jacobian(&f, &u0, &free);
        let (_, owner) = self.residuals(model, &u0, &references, configs);
        let mut informative = vec![false; self.measuring.len()];
        for (r, &mi) in owner.iter().enumerate() {
            if j.row(r).amax() > ZERO_COLUMN {
                informative[mi] = true;
            }
        }
        let (null, scales) = null_space(&j);
        let (_, offsets) = self.columns(configs);
        let share = |col: usize| null.row(col).norm_squared();
        let undetermined: Vec<Vec<bool>> = self
            .state
            .iter()
            .zip(&offsets)
            .map(|(s, at)| {
                (0..s.names.len())
                    .map(|k| share(at[0] + k) > UNDETERMINED_SHARE)
                    .collect()
            })
            .collect();
        // Coupling: the null space of two relations' columns together is larger than the sum
        // of theirs alone.
        let offsets_ref = &offsets;
        let columns_of = |i: usize| -> Vec<usize> {
            let s = &self.state[i];
            let copies = if s.dynamic { configs.count } else { 1 };
            (0..copies)
                .flat_map(|c| (0..s.names.len()).map(move |k| offsets_ref[i][c] + k))
                .collect()
        };
        let nullity = |cols: &[usize]| -> usize {
            if cols.is_empty() {
                return 0;
            }
            null_space(&j.select_columns(cols)).0.ncols()
        };
        let alone: Vec<usize> = (0..self.state.len())
            .map(|i| nullity(&columns_of(i)))
            .collect();
        let mut coupled = Vec::new();
        for a in 0..self.state.len() {
            if !undetermined[a].iter().any(|u| *u) {
                continue;
            }
            for b in a + 1..self.state.len() {
                if !undetermined[b].iter().any(|u| *u) {
                    continue;
                }
                let mut cols = columns_of(a);
                cols.extend(columns_of(b));
                if nullity(&cols) > alone[a] + alone[b] {
                    coupled.push((a, b));
                }
            }
        }
        let second_solution = self.second_solution(model, configs, &u0, &references, &j, &null);
        Solved {
            undetermined,
            coupled,
            informative,
            null,
            scales,
            second_solution,
        }
    }

    /// Looks for a second state that explains the measurements of `u0` exactly (a mirror
    /// image), from [`SEARCH_STARTS`] points spread by the priors, the undetermined
    /// directions held at `u0`. Returns per relation the DOFs on which it differs.
    fn second_solution(
        &self,
        model: &Model,
        configs: Configs,
        u0: &DVector<f64>,
        references: &[Measurement],
        j: &DMatrix<f64>,
        null: &DMatrix<f64>,
    ) -> Vec<Vec<bool>> {
        let none: Vec<Vec<bool>> = self
            .state
            .iter()
            .map(|s| vec![false; s.names.len()])
            .collect();
        if self.state.is_empty() || j.nrows() == 0 {
            return none;
        }
        let (_, offsets) = self.columns(configs);
        // Hold every column with a share in the null space: the search is over the
        // determined directions only.
        let free: Vec<bool> = (0..u0.len())
            .map(|col| null.row(col).norm_squared() <= UNDETERMINED_SHARE)
            .collect();
        if !free.iter().any(|f| *f) {
            return none;
        }
        let f = |u: &DVector<f64>| self.residuals(model, u, references, configs).0;
        let scale = 1.0 + references.iter().map(measurement_size).fold(0.0, f64::max);
        for start in 0..SEARCH_STARTS {
            let mut x = u0.clone();
            for (s, at) in self.state.iter().zip(&offsets) {
                let copies = if s.dynamic { configs.count } else { 1 };
                for &first in at.iter().take(copies) {
                    for k in 0..s.names.len() {
                        let col = first + k;
                        if free[col] {
                            let spread = s.spread.get(k).copied().unwrap_or(1.0).min(20.0);
                            x[col] += 1.5 * spread * spread_unit(start, col);
                        }
                    }
                }
            }
            let result = lm::levenberg_marquardt(&f, x, &free, 100);
            if result.cost > 1e-18 * scale * scale * f(u0).len().max(1) as f64 + 1e-20 {
                continue;
            }
            let differs = self.differences(u0, &result.x, &offsets);
            if differs.iter().flatten().any(|d| *d) {
                return differs;
            }
        }
        none
    }

    /// Per relation and DOF (configuration 0), whether `a` and `b` differ by more than
    /// 1e-2 (m or rad; angles wrapped): a second solution, not a weakly determined one.
    fn differences(
        &self,
        a: &DVector<f64>,
        b: &DVector<f64>,
        offsets: &[Vec<usize>],
    ) -> Vec<Vec<bool>> {
        self.state
            .iter()
            .zip(offsets)
            .map(|(s, at)| {
                let o = at[0];
                let n = s.names.len();
                match &s.model {
                    StateModel::Full { .. } => {
                        let (pa, pb) = (
                            s.model.pose(&a.as_slice()[o..o + n]),
                            s.model.pose(&b.as_slice()[o..o + n]),
                        );
                        let dt = pb.translation.vector - pa.translation.vector;
                        let dr = (pa.rotation.inverse() * pb.rotation).scaled_axis();
                        dt.iter().chain(dr.iter()).map(|d| d.abs() > 1e-2).collect()
                    }
                    _ => (0..n)
                        .map(|k| {
                            let d = b[o + k] - a[o + k];
                            let d = if is_rotation(s.names[k]) { wrap(d) } else { d };
                            d.abs() > 1e-2
                        })
                        .collect(),
                }
            })
            .collect()
    }

    /// Which components of the pose along `path` (`x, y, z` of the translation in its start
    /// frame, `roll, pitch, yaw` of a right perturbation) are constant, determined by the
    /// observations of `solved`, or not.
    pub(crate) fn query_components(
        &self,
        model: &Model,
        path: &RelationPath,
        solved: &Solved,
        configs: Configs,
    ) -> [Component; 6] {
        let u0 = self.start(configs);
        let (_, offsets) = self.columns(configs);
        let mut poses = Vec::new();
        self.state_poses(u0.as_slice(), &offsets, 0, &mut poses);
        let reference = self.compose(model, path, configs, 0, &poses);
        let g = |u: &DVector<f64>| {
            let mut poses = Vec::new();
            self.state_poses(u.as_slice(), &offsets, 0, &mut poses);
            let pose = self.compose(model, path, configs, 0, &poses);
            let t = pose.translation.vector - reference.translation.vector;
            let r = (reference.rotation.inverse() * pose.rotation).scaled_axis();
            DVector::from_iterator(6, t.iter().chain(r.iter()).copied())
        };
        let jq = lm::jacobian(&g, &u0, &vec![true; u0.len()]);
        let mut out = [Component::Constant; 6];
        for (r, slot) in out.iter_mut().enumerate() {
            let row: DVector<f64> = DVector::from_iterator(
                u0.len(),
                (0..u0.len()).map(|c| jq[(r, c)] / solved.scales.get(c).copied().unwrap_or(1.0)),
            );
            let size = row.norm();
            if size <= 1e-9 {
                continue;
            }
            let in_null = if solved.null.ncols() == 0 {
                0.0
            } else {
                (solved.null.transpose() * &row).norm()
            };
            *slot = if in_null <= 1e-3 * size {
                Component::Determined
            } else {
                Component::Undetermined
            };
        }
        out
    }
}

/// What the observations say about one component of a query.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Component {
    /// No unknown moves it (Fixed Positions and sensor-given relations only).
    Constant,
    /// The observations fix it.
    Determined,
    /// It moves along a direction no observation constrains.
    Undetermined,
}

fn measurement_size(m: &Measurement) -> f64 {
    match m {
        Measurement::Pose(p) => p.translation.vector.norm(),
        Measurement::Position(t) => t.norm(),
        Measurement::Distance(d) | Measurement::Height(d) => d.abs(),
        Measurement::State(q) => q.iter().fold(0.0, |a, v| a.max(v.abs())),
        Measurement::Yaw(_) | Measurement::Orientation(_) => 1.0,
    }
}

/// An angle wrapped to (−π, π].
fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

/// A deterministic spread in [−1, 1) for start `k` and column `col` (an additive
/// recurrence with irrational steps: the starts cover the box without repeating).
fn spread_unit(k: usize, col: usize) -> f64 {
    let v = 0.5 + (k as f64 + 1.0) * 0.754_877_666_2 + (col as f64 + 1.0) * 0.569_840_290_9;
    2.0 * v.fract() - 1.0
}

/// The null space of `j` in column-normalised coordinates (the eigenvectors of the
/// normalised `JᵀJ` with eigenvalue below [`UNOBSERVABLE_EIGENVALUE`], the calibration's
/// threshold; a zero column is a null direction of its own), and the column scales.
fn null_space(j: &DMatrix<f64>) -> (DMatrix<f64>, Vec<f64>) {
    let n = j.ncols();
    // A column below this is the finite differences' rounding (≈ 1e-16 / 1e-6 of the values),
    // not a dependence: it stays a zero column.
    let largest = (0..n).map(|c| j.column(c).norm()).fold(1.0, f64::max);
    let mut normalised = j.clone();
    let scales: Vec<f64> = (0..n)
        .map(|c| {
            let norm = j.column(c).norm();
            if norm.is_finite() && norm > ZERO_COLUMN * largest {
                norm
            } else {
                normalised.column_mut(c).fill(0.0);
                1.0
            }
        })
        .collect();
    if n == 0 {
        return (DMatrix::zeros(0, 0), scales);
    }
    for (c, s) in scales.iter().enumerate() {
        normalised.column_mut(c).unscale_mut(*s);
    }
    let m = normalised.transpose() * &normalised;
    let eigen = SymmetricEigen::new(m);
    let kept: Vec<usize> = (0..n)
        .filter(|k| eigen.eigenvalues[*k] < UNOBSERVABLE_EIGENVALUE)
        .collect();
    (eigen.eigenvectors.select_columns(&kept), scales)
}
