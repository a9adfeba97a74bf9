//! Calibration (paper §7, offline processing): constant parameters of the model — a Static
//! Connection's transform or some of its degrees of freedom, a frame's fixed position (a
//! radio sender), a Placement — estimated from recorded samples by nonlinear least squares
//! (Levenberg–Marquardt, [`lm`]) over the residuals the model's own observations define.
//!
//! Each observation's expected value is the composition of the relations on the shortest
//! path between its frames, evaluated at the sample's stamp with the UKF's observation
//! functions (`estimator/ukf/measure.rs`: the same interpolation of sensor-given relations
//! and the same residual chart per observation kind). Along a path:
//! - a Static Connection is its transform (a parameter when calibrated);
//! - a Dynamic Connection is taken from the sensor that measures it directly (odometry,
//!   joint encoders), interpolated at the stamp;
//! - a ground-truth series of the log (`truth` rows, when given) is an edge of its own and,
//!   being one hop, is preferred over the relations it spans;
//! - a Placement is constant over the log: a parameter, calibrated, or else estimated
//!   jointly as a nuisance (the robot's start position when no truth is given).
//!
//! The standard deviations come from the final Jacobian of the whitened residuals
//! (`(JᵀJ)⁻¹`, the observations' noise taken as given). A parameter that no residual
//! depends on, or that the log cannot tell apart from others (a near-null direction of the
//! normalised `JᵀJ`), is reported unobservable, kept at its model value and left out.

pub mod lm;

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{DMatrix, DVector, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::estimator::ukf::measure::{residual, residual_dim, sensor_value_at, stamped};
use crate::{
    FrameId, Measurement, Model, MotionModel, ObservationId, ObservationKind, PlacementDof, Pose,
    RelationId, RelationKind, Sample,
};

/// The eigenvalue of the normalised `JᵀJ` (unit diagonal) below which a direction counts as
/// unobservable: the log's information about that combination of parameters is 10⁴ times
/// weaker than about a parameter it separates from the others (its standard deviation would
/// be inflated more than a hundredfold).
pub const UNOBSERVABLE_EIGENVALUE: f64 = 1e-4;

/// What went wrong in a calibration.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// The parameter text does not name a relation or frame of the model.
    #[error("parameter `{text}`: {reason}")]
    BadParameter {
        /// The text as given.
        text: String,
        /// Why.
        reason: String,
    },
    /// The same degree of freedom was named twice.
    #[error("parameter `{0}` is given twice")]
    DuplicateParameter(String),
    /// No sample gives a residual that depends on the parameters.
    #[error("no sample of the log depends on the parameters {0}")]
    NoResiduals(String),
    /// An observation's noise or a sample's covariance is not positive definite.
    #[error("the noise of sensor `{0}` is not positive definite")]
    CovarianceNotPositiveDefinite(String),
    /// Every parameter is unobservable.
    #[error("no parameter is observable from the log: {0}")]
    NothingObservable(String),
}

/// One degree of freedom of a relation's transform: translation along x, y, z of the
/// parent frame, or roll, pitch, yaw (the model file's `rpy`, applied yaw·pitch·roll).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Dof {
    /// Translation x, metres.
    X,
    /// Translation y, metres.
    Y,
    /// Translation z, metres.
    Z,
    /// Roll, radians.
    Roll,
    /// Pitch, radians.
    Pitch,
    /// Yaw, radians.
    Yaw,
}

impl Dof {
    const ALL: [Dof; 6] = [Dof::X, Dof::Y, Dof::Z, Dof::Roll, Dof::Pitch, Dof::Yaw];

    /// Its name in parameter texts.
    pub fn name(self) -> &'static str {
        match self {
            Dof::X => "x",
            Dof::Y => "y",
            Dof::Z => "z",
            Dof::Roll => "roll",
            Dof::Pitch => "pitch",
            Dof::Yaw => "yaw",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// Parses a DOF list: `xyz`, `rpy`, `xyzrpy`, or names separated by commas (`x,y,yaw`).
fn parse_dofs(text: &str) -> Option<Vec<Dof>> {
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim) {
        match part {
            "xyz" => out.extend([Dof::X, Dof::Y, Dof::Z]),
            "rpy" => out.extend([Dof::Roll, Dof::Pitch, Dof::Yaw]),
            "xyzrpy" | "all" => out.extend(Dof::ALL),
            "xy" => out.extend([Dof::X, Dof::Y]),
            other => out.push(*Dof::ALL.iter().find(|d| d.name() == other)?),
        }
    }
    Some(out)
}

/// A parameter to calibrate: some degrees of freedom of one logical relation's transform
/// (`from_from_to` as the relation is declared).
#[derive(Clone, Debug, PartialEq)]
pub struct ParameterSpec {
    /// The relation (static or placement).
    pub relation: RelationId,
    /// Its degrees of freedom to estimate.
    pub dofs: Vec<Dof>,
    /// The name reports use: `From->To`.
    pub name: String,
}

impl ParameterSpec {
    /// Parses a parameter text: `A->B` or `A->B:DOFS` (the relation between frames A and B,
    /// either direction; DOFS as `xyz`, `rpy`, `x,y,yaw`; default: all the relation has), or
    /// `FRAME` / `FRAME:DOFS` (a frame's fixed position: the translation of its only Static
    /// Connection, e.g. a radio sender).
    ///
    /// # Example
    /// ```
    /// let model = worldmodel::parse_model(r#"
    /// [model]
    /// frames = ["Origin", "Sender"]
    /// [[model.relations]]
    /// kind = "static"
    /// from = "Origin"
    /// to = "Sender"
    /// transform = { translation = [1.0, 2.0, 0.0] }
    /// "#, "m.toml")?;
    /// let p = worldmodel::ParameterSpec::parse(&model, "Sender")?;
    /// assert_eq!(p.name, "Origin->Sender");
    /// assert_eq!(p.dofs.len(), 3);
    /// assert!(worldmodel::ParameterSpec::parse(&model, "Sender:w").is_err());
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn parse(model: &Model, text: &str) -> Result<ParameterSpec, CalibrationError> {
        let bad = |reason: String| CalibrationError::BadParameter {
            text: text.to_string(),
            reason,
        };
        let (target, dofs) = match text.rsplit_once(':') {
            Some((t, d)) => (
                t.trim(),
                Some(parse_dofs(d).ok_or_else(|| {
                    bad(format!(
                        "`{d}` is not a list of degrees of freedom (x, y, z, roll, pitch, yaw, xyz, rpy)"
                    ))
                })?),
            ),
            None => (text.trim(), None),
        };
        let frame = |name: &str| {
            model
                .frame(name.trim())
                .map_err(|_| bad(format!("unknown frame `{}`", name.trim())))
        };
        let (relation, fixed_position) = match target.split_once("->") {
            Some((a, b)) => {
                let (a, b) = (frame(a)?, frame(b)?);
                let id = model
                    .relation_between(a, b)
                    .ok_or_else(|| bad("no logical relation between these frames".into()))?;
                (id, false)
            }
            None => {
                let f = frame(target)?;
                let statics: Vec<RelationId> = model
                    .relations_at(f)
                    .iter()
                    .copied()
                    .filter(|id| {
                        model
                            .relation(*id)
                            .is_some_and(|r| matches!(r.kind, RelationKind::Static { .. }))
                    })
                    .collect();
                match statics.as_slice() {
                    [id] => (*id, true),
                    [] => {
                        return Err(bad(
                            "the frame has no fixed position (Static Connection)".into()
                        ));
                    }
                    _ => {
                        return Err(bad(
                            "the frame has several Static Connections: name one as `A->B`".into(),
                        ));
                    }
                }
            }
        };
        let r = model
            .relation(relation)
            .ok_or_else(|| bad("no such relation".into()))?;
        let allowed: Vec<Dof> = match &r.kind {
            RelationKind::Static { .. } => Dof::ALL.to_vec(),
            RelationKind::Placement {
                dof: PlacementDof::Planar,
                ..
            } => vec![Dof::X, Dof::Y, Dof::Yaw],
            RelationKind::Placement {
                dof: PlacementDof::Full,
                ..
            } => Dof::ALL.to_vec(),
            RelationKind::Dynamic { .. } => {
                return Err(bad(
                    "a Dynamic Connection is not constant: it cannot be calibrated".into(),
                ));
            }
        };
        let dofs = dofs.unwrap_or_else(|| {
            if fixed_position {
                vec![Dof::X, Dof::Y, Dof::Z]
            } else {
                allowed.clone()
            }
        });
        if let Some(d) = dofs.iter().find(|d| !allowed.contains(d)) {
            return Err(bad(format!(
                "a {} has no degree of freedom `{}`",
                r.kind.name(),
                d.name()
            )));
        }
        let mut sorted = dofs.clone();
        sorted.sort();
        sorted.dedup();
        if sorted.len() != dofs.len() {
            return Err(bad("a degree of freedom is named twice".into()));
        }
        Ok(ParameterSpec {
            relation,
            dofs: sorted,
            name: format!("{}->{}", model.frame_name(r.from), model.frame_name(r.to)),
        })
    }
}

/// A true pose from the log (`truth` rows): `from_from_to` at `t_secs`.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthPose {
    /// Time, seconds.
    pub t_secs: f64,
    /// Reference frame.
    pub from: FrameId,
    /// Frame whose pose is given.
    pub to: FrameId,
    /// `from_from_to`.
    pub pose: Pose,
}

/// Settings of a calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationOptions {
    /// Use the truth poses as edges (the trajectory taken from ground truth).
    pub use_truth: bool,
    /// Most Levenberg–Marquardt iterations per round.
    pub max_iterations: usize,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            use_truth: true,
            max_iterations: 100,
        }
    }
}

/// One estimated degree of freedom.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParameterEstimate {
    /// `From->To:dof`.
    pub name: String,
    /// Its value in the model (or the placement's prior), SI units.
    pub initial: f64,
    /// The estimate (the initial value when unobservable).
    pub estimate: f64,
    /// Its standard deviation from the final Jacobian; `None` when unobservable.
    pub std: Option<f64>,
    /// Whether the log observes it.
    pub observable: bool,
}

/// The residual RMS of one sensor before and after, in its units (m, rad).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorResiduals {
    /// The sensor.
    pub sensor: String,
    /// Samples used.
    pub samples: usize,
    /// RMS over all residual components before, SI units.
    pub rms_before: f64,
    /// RMS after.
    pub rms_after: f64,
}

/// The result of a calibration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The calibrated parameters, one entry per degree of freedom.
    pub parameters: Vec<ParameterEstimate>,
    /// Parameters estimated jointly (placements on the paths, e.g. a start position).
    pub jointly_estimated: Vec<ParameterEstimate>,
    /// Where the trajectory came from, per observation used: the path, each hop marked
    /// `(truth)`, `(sensor S)`, `(calibrated)`, `(estimated jointly)` or `(fixed)`.
    pub paths: Vec<String>,
    /// Whether any path uses ground truth.
    pub uses_truth: bool,
    /// Not observable parameters and other notes, for the user.
    pub warnings: Vec<String>,
    /// Samples that gave residuals.
    pub samples_used: usize,
    /// Samples outside the time span of a trajectory series (left out).
    pub samples_skipped: usize,
    /// RMS of the whitened residuals (unit-less; about 1 when the noise model fits) before.
    pub rms_before: f64,
    /// And after.
    pub rms_after: f64,
    /// Per sensor, in its units.
    pub sensors: Vec<SensorResiduals>,
    /// Levenberg–Marquardt iterations (over all rounds).
    pub iterations: usize,
    /// The relations with their calibrated transforms: `(relation, from, to, kind)`.
    #[serde(skip)]
    pub calibrated: Vec<(RelationId, RelationKind)>,
}

impl Calibration {
    /// The model with the calibrated relations' transforms (Static) or priors (Placement)
    /// replaced; everything else as it was.
    pub fn apply(&self, model: &Model) -> crate::Result<Model> {
        let mut out = model.clone();
        for (id, kind) in &self.calibrated {
            let Some(r) = model.relation(*id) else {
                continue;
            };
            let (from, to) = (model.frame_name(r.from), model.frame_name(r.to));
            out.remove_relation(from, to)?;
            out.add_relation_with_noise(from, to, kind.clone(), r.noise.clone())?;
        }
        Ok(out)
    }
}

// ---- the problem ----

/// One block of parameters: some DOFs of one relation's transform.
#[derive(Clone, Debug)]
struct Block {
    relation: RelationId,
    name: String,
    /// The transform's six values (x, y, z, roll, pitch, yaw) in the model.
    base: [f64; 6],
    dofs: Vec<Dof>,
    /// Index of its first DOF in the parameter vector.
    offset: usize,
    target: bool,
    /// The relation's kind in the model (its transform replaced when calibrated).
    kind: RelationKind,
}

impl Block {
    fn new(
        model: &Model,
        relation: RelationId,
        name: String,
        dofs: Vec<Dof>,
        target: bool,
    ) -> Self {
        let kind = model.relation(relation).map_or(
            RelationKind::Static {
                transform: Pose::identity(),
            },
            |r| r.kind.clone(),
        );
        let pose = model
            .relation(relation)
            .and_then(|r| match &r.kind {
                RelationKind::Static { transform } => Some(*transform),
                RelationKind::Placement { prior, .. } => Some(prior.unwrap_or_else(Pose::identity)),
                RelationKind::Dynamic { .. } => None,
            })
            .unwrap_or_else(Pose::identity);
        let t = pose.translation.vector;
        let (r, p, y) = pose.rotation.euler_angles();
        Self {
            relation,
            name,
            base: [t.x, t.y, t.z, r, p, y],
            dofs,
            offset: 0,
            target,
            kind,
        }
    }

    fn values(&self, x: &[f64]) -> [f64; 6] {
        let mut v = self.base;
        for (k, d) in self.dofs.iter().enumerate() {
            v[d.index()] = x[self.offset + k];
        }
        v
    }

    fn pose(&self, x: &[f64]) -> Pose {
        pose_of(&self.values(x))
    }
}

fn pose_of(v: &[f64; 6]) -> Pose {
    Pose::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_euler_angles(v[3], v[4], v[5]),
    )
}

/// A time series that gives one edge's pose at a time: a sensor-given Dynamic Connection or
/// a truth series.
struct Series {
    samples: Vec<Sample>,
    motion: Option<MotionModel>,
    label: String,
}

impl Series {
    /// The edge's `from_from_to` at `t_secs`, inside the series' span only.
    fn at(&self, t_secs: f64) -> Option<Pose> {
        let first = self.samples.first()?;
        let last = self.samples.last()?;
        if t_secs < first.stamp_secs || t_secs > last.stamp_secs {
            return None;
        }
        let after = self.samples.partition_point(|s| s.stamp_secs <= t_secs);
        let i = after.clamp(1, self.samples.len().max(2) - 1);
        let motion = self.motion.as_ref();
        let around: Vec<_> = [i.wrapping_sub(1), i]
            .iter()
            .filter_map(|&k| self.samples.get(k))
            .map(|s| stamped(motion, s))
            .collect::<Option<_>>()?;
        sensor_value_at(&around, motion, t_secs).map(|(pose, _)| pose)
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Edge {
    Fixed(RelationId),
    Block(usize),
    /// A placement not yet given a block.
    Placement(RelationId),
    Series(usize),
}

#[derive(Clone, Copy, Debug)]
struct Hop {
    edge: Edge,
    other: FrameId,
    forward: bool,
}

/// One factor of an expected value: a fixed pose or a block's pose (or its inverse).
#[derive(Clone, Debug)]
enum Factor {
    Fixed(Pose),
    Block { index: usize, forward: bool },
}

/// The residual of one sample.
struct Item {
    sensor: usize,
    value: Measurement,
    factors: Vec<Factor>,
    /// Inverse of the lower Cholesky factor of its covariance.
    whitening: DMatrix<f64>,
    dim: usize,
}

struct Problem {
    blocks: Vec<Block>,
    items: Vec<Item>,
    sensors: Vec<String>,
    rows: usize,
}

impl Problem {
    fn block_poses(&self, x: &[f64]) -> Vec<(Pose, Pose)> {
        self.blocks
            .iter()
            .map(|b| {
                let p = b.pose(x);
                (p, p.inverse())
            })
            .collect()
    }

    /// The raw (unwhitened) residual of each item into `raw`, whitened into `out`.
    fn evaluate(&self, x: &[f64], out: &mut [f64], mut raw: Option<&mut [f64]>) {
        let poses = self.block_poses(x);
        let mut row = 0;
        let mut r = [0.0; 16];
        for item in &self.items {
            let mut p = Pose::identity();
            for f in &item.factors {
                p *= match f {
                    Factor::Fixed(q) => *q,
                    Factor::Block { index, forward } => {
                        let (fw, inv) = &poses[*index];
                        if *forward { *fw } else { *inv }
                    }
                };
            }
            let d = item.dim;
            residual(&item.value, &p, None, &mut r[..d]);
            if let Some(raw) = raw.as_deref_mut() {
                raw[row..row + d].copy_from_slice(&r[..d]);
            }
            for (i, o) in out[row..row + d].iter_mut().enumerate() {
                *o = r[..=i]
                    .iter()
                    .enumerate()
                    .map(|(j, v)| item.whitening[(i, j)] * v)
                    .sum();
            }
            row += d;
        }
    }

    fn residuals(&self, x: &DVector<f64>) -> DVector<f64> {
        let mut out = DVector::zeros(self.rows);
        self.evaluate(x.as_slice(), out.as_mut_slice(), None);
        out
    }

    /// RMS of the raw residuals per sensor.
    fn sensor_rms(&self, x: &[f64]) -> Vec<(usize, f64)> {
        let mut out = vec![0.0; self.rows];
        let mut raw = vec![0.0; self.rows];
        self.evaluate(x, &mut out, Some(&mut raw));
        let mut sums = vec![(0usize, 0usize, 0.0f64); self.sensors.len()];
        let mut row = 0;
        for item in &self.items {
            let s = &mut sums[item.sensor];
            s.0 += 1;
            for v in &raw[row..row + item.dim] {
                s.1 += 1;
                s.2 += v * v;
            }
            row += item.dim;
        }
        sums.iter()
            .map(|(n, k, sq)| {
                (
                    *n,
                    if *k > 0 {
                        (sq / *k as f64).sqrt()
                    } else {
                        f64::NAN
                    },
                )
            })
            .collect()
    }
}

/// The whitening of a sample: the inverse of its covariance's lower Cholesky factor.
fn whitening(
    sample: &Sample,
    noise_std: &[f64],
    dim: usize,
) -> Result<DMatrix<f64>, CalibrationError> {
    let err = || CalibrationError::CovarianceNotPositiveDefinite(sample.sensor.to_string());
    let covariance = match &sample.covariance {
        Some(c) if c.shape() == (dim, dim) => c.clone(),
        _ => {
            if noise_std.len() != dim {
                return Err(err());
            }
            DMatrix::from_diagonal(&DVector::from_iterator(
                dim,
                noise_std.iter().map(|s| s * s),
            ))
        }
    };
    let l = covariance.cholesky().ok_or_else(err)?.l();
    l.try_inverse().ok_or_else(err)
}

/// Breadth-first search for the fewest-hop path `a → b`.
fn shortest_path(adjacency: &[Vec<Hop>], a: FrameId, b: FrameId) -> Option<Vec<Hop>> {
    let n = adjacency.len();
    let mut came: Vec<Option<(usize, Hop)>> = vec![None; n];
    let mut seen = vec![false; n];
    let (a, b) = (a.0 as usize, b.0 as usize);
    if a >= n || b >= n {
        return None;
    }
    seen[a] = true;
    let mut queue = VecDeque::from([a]);
    while let Some(f) = queue.pop_front() {
        if f == b {
            break;
        }
        for hop in &adjacency[f] {
            let o = hop.other.0 as usize;
            if !seen[o] {
                seen[o] = true;
                came[o] = Some((f, *hop));
                queue.push_back(o);
            }
        }
    }
    if !seen[b] {
        return None;
    }
    let mut path = Vec::new();
    let mut f = b;
    while f != a {
        let (prev, hop) = came[f]?;
        path.push(hop);
        f = prev;
    }
    path.reverse();
    Some(path)
}

/// Calibrates the parameters `targets` of `model` from `samples` (each sensor's samples in
/// any order; duplicates of one sensor and stamp, e.g. one Vicon sample delivered to two
/// systems, count once) and, with [`CalibrationOptions::use_truth`], the truth poses.
pub fn calibrate(
    model: &Model,
    targets: &[ParameterSpec],
    samples: &[Sample],
    truth: &[TruthPose],
    options: &CalibrationOptions,
) -> Result<Calibration, CalibrationError> {
    // The targets, one block per relation.
    let mut blocks: Vec<Block> = Vec::new();
    for t in targets {
        if blocks.iter().any(|b| b.relation == t.relation) {
            return Err(CalibrationError::DuplicateParameter(t.name.clone()));
        }
        blocks.push(Block::new(
            model,
            t.relation,
            t.name.clone(),
            t.dofs.clone(),
            true,
        ));
    }

    // Each sensor's samples, by stamp, once.
    let mut by_sensor: BTreeMap<ObservationId, Vec<Sample>> = BTreeMap::new();
    for s in samples {
        if let Ok(id) = model.observation_of(&s.sensor) {
            by_sensor.entry(id).or_default().push(s.clone());
        }
    }
    for list in by_sensor.values_mut() {
        list.sort_by(|a, b| a.stamp_secs.total_cmp(&b.stamp_secs));
        list.dedup_by(|a, b| a.stamp_secs.to_bits() == b.stamp_secs.to_bits());
    }

    // The edges: relations, sensor-given Dynamic Connections, truth series.
    let mut adjacency: Vec<Vec<Hop>> = vec![Vec::new(); model.frame_count()];
    let mut series: Vec<Series> = Vec::new();
    let mut trajectory_sensors: Vec<ObservationId> = Vec::new();
    let add_edge = |adjacency: &mut Vec<Vec<Hop>>, from: FrameId, to: FrameId, edge: Edge| {
        adjacency[from.0 as usize].push(Hop {
            edge,
            other: to,
            forward: true,
        });
        adjacency[to.0 as usize].push(Hop {
            edge,
            other: from,
            forward: false,
        });
    };
    if options.use_truth {
        let mut pairs: BTreeMap<(FrameId, FrameId), Vec<Sample>> = BTreeMap::new();
        for t in truth {
            pairs.entry((t.from, t.to)).or_default().push(Sample::new(
                t.t_secs,
                "truth",
                Measurement::Pose(t.pose),
            ));
        }
        for ((from, to), mut list) in pairs {
            list.sort_by(|a, b| a.stamp_secs.total_cmp(&b.stamp_secs));
            list.dedup_by(|a, b| a.stamp_secs.to_bits() == b.stamp_secs.to_bits());
            add_edge(&mut adjacency, from, to, Edge::Series(series.len()));
            series.push(Series {
                samples: list,
                motion: None,
                label: "truth".to_string(),
            });
        }
    }
    for (id, r) in model.relations() {
        let edge = match &r.kind {
            RelationKind::Static { .. } => match blocks.iter().position(|b| b.relation == id) {
                Some(i) => Edge::Block(i),
                None => Edge::Fixed(id),
            },
            RelationKind::Placement { .. } => match blocks.iter().position(|b| b.relation == id) {
                Some(i) => Edge::Block(i),
                None => Edge::Placement(id),
            },
            RelationKind::Dynamic { motion } => {
                // The sensor that measures it directly (pose or state, along its direction).
                let sensor = model.observations().find(|(oid, o)| {
                    o.from == r.from
                        && o.to == r.to
                        && matches!(o.kind, ObservationKind::Pose | ObservationKind::State)
                        && by_sensor.get(oid).is_some_and(|l| l.len() >= 2)
                });
                let Some((oid, o)) = sensor else {
                    continue;
                };
                trajectory_sensors.push(oid);
                let index = series.len();
                series.push(Series {
                    samples: by_sensor.get(&oid).cloned().unwrap_or_default(),
                    motion: Some(motion.clone()),
                    label: format!("sensor {}", o.sensor),
                });
                Edge::Series(index)
            }
        };
        add_edge(&mut adjacency, r.from, r.to, edge);
    }

    // The observations that give residuals, with their paths; placements on the paths of
    // parameter-dependent observations join as jointly estimated blocks until none is added.
    let candidates: Vec<(ObservationId, Vec<Hop>)> = by_sensor
        .keys()
        .filter(|id| !trajectory_sensors.contains(id))
        .filter_map(|id| {
            let o = model.observation(*id)?;
            Some((*id, shortest_path(&adjacency, o.from, o.to)?))
        })
        .collect();
    let mut used: Vec<(ObservationId, Vec<Hop>)> = Vec::new();
    loop {
        let mut changed = false;
        for (id, path) in &candidates {
            if used.iter().any(|(u, _)| u == id) {
                continue;
            }
            let depends = path.iter().any(|h| matches!(h.edge, Edge::Block(_)))
                || path.iter().any(|h| match h.edge {
                    Edge::Placement(r) => blocks.iter().any(|b| b.relation == r),
                    _ => false,
                });
            if !depends {
                continue;
            }
            for hop in path {
                if let Edge::Placement(r) = hop.edge
                    && !blocks.iter().any(|b| b.relation == r)
                    && let Some(rel) = model.relation(r)
                {
                    let dofs = match rel.kind {
                        RelationKind::Placement {
                            dof: PlacementDof::Planar,
                            ..
                        } => vec![Dof::X, Dof::Y, Dof::Yaw],
                        _ => Dof::ALL.to_vec(),
                    };
                    let name = format!(
                        "{}->{}",
                        model.frame_name(rel.from),
                        model.frame_name(rel.to)
                    );
                    blocks.push(Block::new(model, r, name, dofs, false));
                }
            }
            used.push((*id, path.clone()));
            changed = true;
        }
        if !changed {
            break;
        }
    }
    let mut offset = 0;
    for b in &mut blocks {
        b.offset = offset;
        offset += b.dofs.len();
    }
    let n = offset;
    let block_of = |edge: Edge| -> Option<usize> {
        match edge {
            Edge::Block(i) => Some(i),
            Edge::Placement(r) => blocks.iter().position(|b| b.relation == r),
            _ => None,
        }
    };
    if used.is_empty() || n == 0 {
        return Err(CalibrationError::NoResiduals(
            targets
                .iter()
                .map(|t| format!("`{}`", t.name))
                .collect::<Vec<_>>()
                .join(", "),
        ));
    }

    // The items: one per sample of a used observation inside every series' span.
    let mut sensors: Vec<String> = Vec::new();
    let mut items = Vec::new();
    let mut skipped = 0;
    let mut paths = Vec::new();
    let mut uses_truth = false;
    for (id, path) in &used {
        let Some(o) = model.observation(*id) else {
            continue;
        };
        let mut text = model.frame_name(o.from).to_string();
        for hop in path {
            let label = match hop.edge {
                Edge::Fixed(_) => "fixed".to_string(),
                Edge::Series(s) => {
                    uses_truth |= series[s].label == "truth";
                    series[s].label.clone()
                }
                edge => match block_of(edge).map(|b| blocks[b].target) {
                    Some(true) => "calibrated".to_string(),
                    _ => "estimated jointly".to_string(),
                },
            };
            text.push_str(&format!(
                " {} {} ({label})",
                if hop.forward { "->" } else { "<-" },
                model.frame_name(hop.other)
            ));
        }
        paths.push(format!("{}: {text}", o.sensor));
        let sensor_index = sensors.len();
        sensors.push(o.sensor.clone());
        for s in by_sensor.get(id).into_iter().flatten() {
            let mut factors: Vec<Factor> = Vec::new();
            let mut ok = true;
            for hop in path {
                let fixed = match hop.edge {
                    Edge::Fixed(r) => model.relation(r).and_then(|r| r.fixed_position().copied()),
                    Edge::Series(i) => series[i].at(s.stamp_secs),
                    edge => {
                        let Some(index) = block_of(edge) else {
                            ok = false;
                            break;
                        };
                        factors.push(Factor::Block {
                            index,
                            forward: hop.forward,
                        });
                        continue;
                    }
                };
                let Some(p) = fixed else {
                    ok = false;
                    break;
                };
                let p = if hop.forward { p } else { p.inverse() };
                match factors.last_mut() {
                    Some(Factor::Fixed(q)) => *q *= p,
                    _ => factors.push(Factor::Fixed(p)),
                }
            }
            if !ok {
                skipped += 1;
                continue;
            }
            let dim = residual_dim(&s.value);
            items.push(Item {
                sensor: sensor_index,
                value: s.value.clone(),
                factors,
                whitening: whitening(s, &o.noise_std, dim)?,
                dim,
            });
        }
    }
    let rows: usize = items.iter().map(|i| i.dim).sum();
    if rows == 0 {
        return Err(CalibrationError::NoResiduals(
            "(every sample lies outside the span of the trajectory)".to_string(),
        ));
    }
    let problem = Problem {
        blocks,
        items,
        sensors,
        rows,
    };
    solve(problem, paths, uses_truth, skipped, options)
}

/// The name of parameter `i` (`From->To:dof`) and whether it is a target.
fn parameter_names(blocks: &[Block]) -> Vec<(String, bool)> {
    blocks
        .iter()
        .flat_map(|b| {
            b.dofs
                .iter()
                .map(move |d| (format!("{}:{}", b.name, d.name()), b.target))
        })
        .collect()
}

fn solve(
    problem: Problem,
    paths: Vec<String>,
    uses_truth: bool,
    samples_skipped: usize,
    options: &CalibrationOptions,
) -> Result<Calibration, CalibrationError> {
    let names = parameter_names(&problem.blocks);
    let n = names.len();
    let x0 = DVector::from_iterator(
        n,
        problem
            .blocks
            .iter()
            .flat_map(|b| b.dofs.iter().map(|d| b.base[d.index()]).collect::<Vec<_>>()),
    );
    let r0 = problem.residuals(&x0);
    let rms = |r: &DVector<f64>| (r.norm_squared() / r.len().max(1) as f64).sqrt();
    let rms_before = rms(&r0);
    let sensors_before = problem.sensor_rms(x0.as_slice());

    let mut free = vec![true; n];
    let mut x = x0.clone();
    let mut warnings = Vec::new();
    let mut iterations = 0;
    let residual_fn = |v: &DVector<f64>| problem.residuals(v);
    for _round in 0..=n {
        // Observability at the current point; freeze what the log does not see.
        let jacobian = lm::jacobian(&residual_fn, &x, &free);
        let analysis = lm::observability(&jacobian, &free, UNOBSERVABLE_EIGENVALUE);
        let mut frozen_now = Vec::new();
        for i in &analysis.zero_columns {
            warnings.push(format!(
                "{} is not observable from this log: no residual depends on it (kept at its model value {})",
                names[*i].0, x0[*i]
            ));
            frozen_now.push(*i);
        }
        for group in &analysis.null_groups {
            let listed: Vec<&str> = group.iter().map(|i| names[*i].0.as_str()).collect();
            let targets: Vec<usize> = group.iter().copied().filter(|i| names[*i].1).collect();
            let freeze = if targets.is_empty() {
                group.last().copied().into_iter().collect()
            } else {
                targets
            };
            let kept: Vec<&str> = freeze.iter().map(|i| names[*i].0.as_str()).collect();
            warnings.push(format!(
                "{} cannot be told apart by this log (together they change no residual{}); not observable, kept at the model value: {}",
                listed.join(", "),
                if uses_truth {
                    ""
                } else {
                    ": without ground truth in the log the motion must separate them, e.g. by turning"
                },
                kept.join(", ")
            ));
            frozen_now.extend(freeze);
        }
        for i in &frozen_now {
            free[*i] = false;
            x[*i] = x0[*i];
        }
        if !free.iter().any(|f| *f) {
            return Err(CalibrationError::NothingObservable(warnings.join("; ")));
        }
        if !frozen_now.is_empty() {
            continue;
        }
        let result =
            lm::levenberg_marquardt(&residual_fn, x.clone(), &free, options.max_iterations);
        iterations += result.iterations;
        x = result.x;
        let jacobian = lm::jacobian(&residual_fn, &x, &free);
        let after = lm::observability(&jacobian, &free, UNOBSERVABLE_EIGENVALUE);
        if after.zero_columns.is_empty() && after.null_groups.is_empty() {
            break;
        }
    }
    // The standard deviations from the Jacobian at the solution.
    let covariance = lm::covariance(&lm::jacobian(&residual_fn, &x, &free), &free);
    let r1 = problem.residuals(&x);
    let sensors_after = problem.sensor_rms(x.as_slice());
    let std_of = |i: usize| -> Option<f64> {
        if !free[i] {
            return None;
        }
        covariance
            .as_ref()
            .map(|c: &DMatrix<f64>| c[(i, i)].max(0.0).sqrt())
    };
    let mut parameters = Vec::new();
    let mut jointly = Vec::new();
    for (i, (name, target)) in names.iter().enumerate() {
        let e = ParameterEstimate {
            name: name.clone(),
            initial: x0[i],
            estimate: x[i],
            std: std_of(i),
            observable: free[i],
        };
        if *target {
            parameters.push(e);
        } else {
            jointly.push(e);
        }
    }
    let calibrated = problem
        .blocks
        .iter()
        .filter(|b| b.target)
        .filter_map(|b| {
            let pose = b.pose(x.as_slice());
            Some((b.relation, b.relation_kind_with(pose)?))
        })
        .collect::<Vec<_>>();
    let sensors = problem
        .sensors
        .iter()
        .enumerate()
        .map(|(k, s)| SensorResiduals {
            sensor: s.clone(),
            samples: sensors_before[k].0,
            rms_before: sensors_before[k].1,
            rms_after: sensors_after[k].1,
        })
        .collect();
    Ok(Calibration {
        parameters,
        jointly_estimated: jointly,
        paths,
        uses_truth,
        warnings,
        samples_used: problem.items.len(),
        samples_skipped,
        rms_before,
        rms_after: rms(&r1),
        sensors,
        iterations,
        calibrated,
    })
}

impl Block {
    /// The relation's kind with `pose` as its transform (Static) or prior (Placement).
    fn relation_kind_with(&self, pose: Pose) -> Option<RelationKind> {
        match &self.kind {
            RelationKind::Static { .. } => Some(RelationKind::Static { transform: pose }),
            RelationKind::Placement { dof, .. } => Some(RelationKind::Placement {
                dof: *dof,
                prior: Some(pose),
            }),
            RelationKind::Dynamic { .. } => None,
        }
    }
}
