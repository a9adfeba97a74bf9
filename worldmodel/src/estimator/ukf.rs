//! The UKF estimator (paper §4.3, Algorithm 2, and the partitioning of p. 8), configured from
//! the view alone: the model and the observations whose data this system receives.
//!
//! - **State**: the variables of every logical relation without a Fixed Position
//!   ([`crate::RelationKind::state_variables`]), except a Dynamic Connection whose full pose or
//!   state a sensor of the view reports directly (odometry on Start Position → youBot): that
//!   one is *sensor-given* and takes its value from the sensor, as the cycle estimator takes
//!   it: interpolated to the stamp a measurement needs between the two samples around it
//!   (the sensor's samples of the last 10 s are kept, in the time-aware estimator's history
//!   type `history::History`, so delayed measurements meet the odometry of their own time), extrapolated at constant velocity at most two sample intervals beyond the newest.
//! - **Transition**: the motion models ([`crate::MotionModel::integrate`], constant velocity
//!   state), zero for placements; process noise a random walk per variable
//!   ([`crate::RelationNoise`]: `Q = diag(process_noise²)·dt`), plus a random walk in the
//!   distance travelled (`G·diag(process_noise_per_m²)·Gᵀ·d`, `d` the path length the
//!   sensor-given relations on the observation paths through the relation moved between the
//!   two stamps, from their sample history; `G` carries a slip at the robot to a map → odom
//!   placement).
//! - **Observation model**: every other observation of the view expects the value composed
//!   along the shortest path of logical relations between its frames (Fixed Positions,
//!   sensor-given relations, the sigma point's state relations); noise from the sample's own
//!   covariance or the observation's `noise`. Residuals are taken in a chart centred at the
//!   measured value (angles wrapped, rotations `Log(R_z⁻¹·R_h)`). All samples of one filter
//!   with the same stamp (one [`crate::World::push_samples`] call) make one joint update; an
//!   improbable innovation (a prior far from the truth), or a posterior mean that does not
//!   explain the measurement (a wide prior carried through angles), is re-linearised about
//!   the posterior mean (iterated update, [`UkfParameters::max_iterations`]).
//! - **Outliers** (`gate.rs`): a measurement whose own normalised innovation squared
//!   exceeds the χ² quantile of probability 1 − 10⁻⁶ for its rows is refused, once its
//!   sensor's last three samples were probable (the filter has shown it predicts that
//!   sensor) and until three in a row are refused (then the filter is taken to be wrong
//!   and the sensor's samples are taken again until three are probable); the other
//!   measurements of its joint update are taken. Counted per filter
//!   ([`FilterBlock::outliers`]).
//! - **Partitioning**: state relations that share an observation's path share a filter, and
//!   so do all state relations of a logical loop (paper §4.3); the others are independent
//!   filters. A topology change re-derives the partition and rebuilds only the filters
//!   whose relations or observations changed: surviving variables keep their mean and
//!   covariance (cross-covariances within their old filter), new ones start from the
//!   relation's prior, except a new Placement that closes a loop with known relations: it
//!   starts at the loop's composition (`loops.rs`).
//! - **Staleness**: a sensor-given relation whose sensor's newest sample is older than its
//!   observation's `max_age_secs` at the view's time is refused
//!   ([`crate::Error::StaleSensor`], as the time-aware estimator refuses to extrapolate);
//!   so is a Dynamic Connection of a filter's state once every observation on whose path it
//!   lies has a `max_age_secs` and is older than that (its velocity state alone would carry
//!   it on without bound); a Placement is held (its filter keeps it, covariance growing).
//! - **Time**: a sample is applied at its own time stamp (its filter predicts to it); one
//!   older than its filter's time (a delayed Vicon pose after a newer laser sample) is
//!   applied at the filter's time with its expected value taken at its own stamp: each sigma
//!   point is carried back along the motion models to the stamp (retrodiction; the process
//!   noise over the lag is not added), the sensor-given relations are taken at the stamp.
//!   Queries are answered at
//!   the newest time stamp the view has seen, predicting a copy (a query changes nothing).
//!
//! **Covariance convention** (queries and [`UkfEstimator::relation_state`]): a pose
//! `a_from_b` with covariance `Σ` (6×6) means `a_from_b = â_from_b · Exp(ξ)` with
//! `ξ = [δx, δy, δz, δθx, δθy, δθz] ~ N(0, Σ)`, `Exp(ξ) = Translation(δx, δy, δz) ·
//! Rotation(δθ)` (rotation vector): a right perturbation, in the frame `b`, translation
//! first. Fixed Positions and sensor-given relations count as exact.

mod explain;
mod gate;
pub(crate) mod layout;
mod loops;
pub(crate) mod measure;
mod query;
mod unscented;
mod update;

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector, Matrix6};

use super::history::History;
use layout::{BlockSpec, Layout};
use measure::StateModel;
pub use unscented::UkfParameters;
use unscented::{Gaussian, StepError, Weights};

use super::{EstimateInfo, Estimator, Explanation};
use crate::{
    Change, Error, FrameId, Measurement, Model, ObservationId, Pose, RelationId, Result, Sample,
    Twist,
};

/// One filter of a UKF view, as [`crate::World::filter_blocks`] reports it.
#[derive(Clone, Debug, PartialEq)]
pub struct FilterBlock {
    /// Its id in the view; a rebuilt filter gets a new id, a kept one keeps its id.
    pub id: u64,
    /// Its state relations, as `kind from -> to`.
    pub relations: Vec<String>,
    /// Its state variables, as `from -> to: name`, in state order.
    pub state_variables: Vec<String>,
    /// The sensors whose observations feed it.
    pub sensors: Vec<String>,
    /// The sensors among them whose expected value does not depend on its state (they add
    /// nothing observable), each with the reason.
    pub unobservable: Vec<(String, String)>,
    /// The time stamp it was last predicted or updated to, seconds.
    pub time_secs: Option<f64>,
    /// The samples it refused as outliers: a measurement whose innovation is improbable
    /// under the filter's own prediction (normalised innovation squared above the χ²
    /// quantile of probability 1 − 10⁻⁶), once the sensor's gate is armed (three of its
    /// samples in a row were probable) and until three in a row are refused (then its
    /// samples are taken until three are probable again).
    pub outliers: u64,
}

#[derive(Clone, Debug)]
struct Var {
    rid: RelationId,
    offset: usize,
    dim: usize,
    model: StateModel,
    /// The sensor-given relations on the observation paths through this relation: their
    /// travelled distance drives `process_noise_per_m`.
    odometry: Vec<RelationId>,
}

#[derive(Clone, Debug)]
struct Block {
    id: u64,
    spec: BlockSpec,
    vars: Vec<Var>,
    angles: Vec<bool>,
    /// `process_noise²` per variable (covariance growth per second).
    process_var: DVector<f64>,
    /// `process_noise_per_m²` per variable (covariance growth per metre travelled).
    distance_var: DVector<f64>,
    /// Whether any `distance_var` is non-zero.
    per_distance: bool,
    weights: Weights,
    belief: Gaussian,
    time_secs: Option<f64>,
    /// Whether any sample has updated it (or the filters its variables came from).
    updated: bool,
    /// The samples it refused as outliers (see `gate.rs`).
    outliers: u64,
    dynamic: bool,
}

/// One step of an observation's path, ready to evaluate on a sigma point.
#[derive(Clone, Debug)]
enum Segment {
    Const(Pose),
    Var { var: usize, forward: bool },
}

/// A measurement ready to evaluate: its path, the measured value, its rows.
#[derive(Clone, Debug)]
struct Prepared {
    segments: Vec<Segment>,
    /// For a state observation: the variable block whose position part it measures.
    state_var: Option<usize>,
    value: Measurement,
    rows: usize,
}

/// Where a sensor-given relation's value comes from.
#[derive(Clone, Debug)]
struct Given {
    /// The observation of the sensor that gives it (its samples in the sensor history).
    history: ObservationId,
    motion: Option<crate::MotionModel>,
    /// Whether the sensor reports the relation backwards (`to → from`).
    invert: bool,
}

/// One step of an observation's path, resolved once per topology.
#[derive(Clone, Debug)]
enum Item {
    /// Fixed Positions (consecutive ones composed).
    Const(Pose),
    /// A sensor-given relation, evaluated at the sample's stamp.
    Given { given: Given, forward: bool },
    /// A state relation of the filter.
    Var { var: usize, forward: bool },
}

/// How a measurement observation's samples enter their filter.
#[derive(Clone, Debug)]
struct Plan {
    block: usize,
    items: Vec<Item>,
    /// For a state observation: the variable block whose position part it measures.
    state_var: Option<usize>,
    /// The observation's `noise²` (used when a sample has no covariance of its own).
    noise_var: Vec<f64>,
}

/// What the view does with an observation's samples, by observation id.
#[derive(Clone, Debug)]
enum Dispatch {
    /// Nothing to estimate from it (or not connected).
    Ignore,
    /// It gives a sensor-given relation.
    StandsIn,
    /// A measurement of a filter.
    Measures(Plan),
}

/// A measurement of one joint update: its segments in [`Scratch::segments`].
#[derive(Clone, Debug)]
struct Measured {
    segments: std::ops::Range<usize>,
    state_var: Option<usize>,
    sample: usize,
    rows: usize,
}

/// Buffers reused from batch to batch, so that a step allocates nothing once they have
/// grown (no state: their contents mean nothing between calls).
#[derive(Clone, Debug, Default)]
struct Scratch {
    ws: unscented::Workspace,
    ids: Vec<ObservationId>,
    seen: Vec<(ObservationId, f64)>,
    undo: Vec<super::history::Inserted>,
    work: Vec<(usize, f64, usize)>,
    /// The working copy of each filter the batch touches, with its time.
    states: Vec<(usize, Gaussian, Option<f64>)>,
    spare: Vec<Gaussian>,
    prior: Gaussian,
    segments: Vec<Segment>,
    measured: Vec<Measured>,
    given_cache: Vec<(usize, f64, Pose)>,
    r: DMatrix<f64>,
    poses: Vec<Pose>,
    /// A sigma point brought back to a late sample's stamp.
    back: Vec<f64>,
    /// Per measurement of one joint update: its rows and whether it is gated.
    gate_rows: Vec<(usize, bool)>,
    /// The measurements of one joint update refused as outliers.
    rejected: Vec<usize>,
    /// The measurements of one joint update above the outlier bound, refused or not.
    improbable: Vec<usize>,
    /// (filter, observation id, verdict) of the measurements of the batch, in order (a
    /// probable one only where it changes its sensor's gate).
    verdicts: Vec<(usize, usize, gate::Verdict)>,
}

/// The UKF estimator of one system's view. See the module documentation.
///
/// # Example
/// ```
/// use worldmodel::{World, EstimatorKind, RelationKind, PlacementDof, ObservationKind, Pose, Sample, Measurement};
/// let mut world = World::new();
/// world.add_system_with("robot", EstimatorKind::Ukf)?;
/// for f in ["Origin", "Beacon", "Tag"] { world.add_frame(f)?; }
/// world.add_relation("Origin", "Beacon", RelationKind::Static { transform: Pose::translation(2.0, 0.0, 0.0) })?;
/// world.add_relation("Origin", "Tag", RelationKind::Placement { dof: PlacementDof::Full, prior: None })?;
/// world.observe("uwb", ObservationKind::Position, "Beacon", "Tag", vec![0.01; 3], &["robot"])?;
/// world.push_sample("robot", Sample::new(0.0, "uwb", Measurement::Position([-1.0, 0.5, 0.0].into())))?;
/// let (origin_from_tag, covariance) = world.pose_with_covariance("robot", "Origin", "Tag")?;
/// assert!((origin_from_tag.translation.vector.x - 1.0).abs() < 1e-3);
/// assert!(covariance[(0, 0)].sqrt() < 0.011); // about the sensor's 1 cm
/// # Ok::<(), worldmodel::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct UkfEstimator {
    system: String,
    parameters: UkfParameters,
    layout: Layout,
    blocks: Vec<Block>,
    next_block_id: u64,
    /// The recent samples of the sensor-given relations' sensors (the last
    /// [`measure::GIVEN_WINDOW_SECS`], at least two per sensor).
    sensors: History,
    /// Per observation id: the newest time stamp taken.
    latest_stamp: Vec<Option<f64>>,
    /// Per observation id, its outlier gate.
    gates: Vec<gate::SensorGate>,
    newest_secs: Option<f64>,
    /// Per observation id: how its samples are taken.
    dispatch: Vec<Dispatch>,
    scratch: Scratch,
}

/// A relation as `kind from -> to`, named as the cycle structure names it.
fn relation_name(model: &Model, rid: RelationId) -> String {
    super::structure::Structure::relation_name(model, rid)
}

fn observation_name(model: &Model, oid: ObservationId) -> String {
    model.observation(oid).map_or_else(
        || "?".to_string(),
        |o| {
            format!(
                "observation {} ({} {} -> {})",
                o.sensor,
                o.kind.name(),
                model.frame_name(o.from),
                model.frame_name(o.to)
            )
        },
    )
}

/// The origin of the path's end frame in its start frame (the translation of
/// [`compose_segments`], one point transformed right to left).
fn compose_origin(segments: &[Segment], poses: &[Pose]) -> nalgebra::Vector3<f64> {
    let mut p = nalgebra::Point3::origin();
    for s in segments.iter().rev() {
        p = match s {
            Segment::Const(c) => c * p,
            Segment::Var { var, forward: true } => poses[*var] * p,
            Segment::Var {
                var,
                forward: false,
            } => poses[*var].inverse_transform_point(&p),
        };
    }
    p.coords
}

/// The transform of every state relation of a block for the state `x`.
fn var_poses(vars: &[Var], x: &[f64], out: &mut Vec<Pose>) {
    out.clear();
    out.extend(
        vars.iter()
            .map(|v| v.model.pose(&x[v.offset..v.offset + v.dim])),
    );
}

fn compose_segments(segments: &[Segment], poses: &[Pose]) -> Pose {
    let mut pose = Pose::identity();
    for s in segments {
        match s {
            Segment::Const(p) => pose *= p,
            Segment::Var { var, forward } => {
                let p = &poses[*var];
                if *forward {
                    pose *= p;
                } else {
                    pose *= p.inverse();
                }
            }
        }
    }
    pose
}

impl UkfEstimator {
    /// A UKF estimator for `system`'s view of `model` with the default sigma-point
    /// parameters.
    pub fn new(model: &Model, system: &str) -> Self {
        Self::with_parameters(model, system, UkfParameters::default())
    }

    /// A UKF estimator with the given sigma-point parameters.
    pub fn with_parameters(model: &Model, system: &str, parameters: UkfParameters) -> Self {
        let mut estimator = Self {
            system: system.to_string(),
            parameters,
            layout: Layout::default(),
            blocks: Vec::new(),
            next_block_id: 0,
            sensors: History::default(),
            latest_stamp: Vec::new(),
            gates: Vec::new(),
            newest_secs: None,
            dispatch: Vec::new(),
            scratch: Scratch::default(),
        };
        estimator.rebuild(model);
        estimator
    }

    /// The newest time stamp of any sample the view took (the time queries answer for).
    pub fn newest_secs(&self) -> Option<f64> {
        self.newest_secs
    }

    fn block_error(&self, model: &Model, block: &Block, e: StepError) -> Error {
        let relations: Vec<String> = block
            .spec
            .relations
            .iter()
            .map(|r| relation_name(model, *r))
            .collect();
        let what = format!(
            "filter #{} [{}] of view `{}`",
            block.id,
            relations.join(", "),
            self.system
        );
        match e {
            StepError::NotPositiveDefinite => Error::CovarianceNotPositiveDefinite { what },
            StepError::NonFinite => Error::NonFinite { what },
        }
    }

    /// Re-derives the partition; keeps the filters whose structure is unchanged, rebuilds
    /// the others carrying the surviving variables over.
    fn rebuild(&mut self, model: &Model) {
        let layout = Layout::derive(model, &self.system);
        let mut old: Vec<Option<Block>> = std::mem::take(&mut self.blocks)
            .into_iter()
            .map(Some)
            .collect();
        // The new layout first: a new block's variables find their odometry in it.
        let specs = layout.blocks.clone();
        self.layout = layout;
        let mut blocks = Vec::with_capacity(specs.len());
        for spec in &specs {
            if let Some(slot) = old
                .iter_mut()
                .find(|b| b.as_ref().is_some_and(|b| b.spec == *spec))
                && let Some(kept) = slot.take()
            {
                blocks.push(kept);
                continue;
            }
            blocks.push(self.build_block(model, spec.clone(), &old));
        }
        self.blocks = blocks;
        self.dispatch = self.derive_dispatch(model);
    }

    fn build_block(&mut self, model: &Model, spec: BlockSpec, old: &[Option<Block>]) -> Block {
        let mut vars = Vec::new();
        let mut angles = Vec::new();
        let mut prior_mean = Vec::new();
        let mut prior_var = Vec::new();
        let mut process_var = Vec::new();
        let mut distance_var = Vec::new();
        let mut offset = 0;
        for &rid in &spec.relations {
            let Some(r) = model.relation(rid) else {
                continue;
            };
            let Some((state_model, mean)) = StateModel::of(&r.kind) else {
                continue;
            };
            let noise = r.noise_or_default();
            let dim = mean.len();
            angles.extend(state_model.angles());
            prior_mean.extend(mean);
            prior_var.extend(noise.prior_std.iter().map(|s| s * s));
            process_var.extend(noise.process_noise.iter().map(|s| s * s));
            let per_m = &noise.process_noise_per_m;
            distance_var.extend((0..dim).map(|i| per_m.get(i).map_or(0.0, |s| s * s)));
            let mut odometry: Vec<RelationId> = Vec::new();
            for (_, path) in &spec.observations {
                if path.iter().any(|(r, _)| *r == rid) {
                    for (r, _) in path {
                        if self.layout.stand_in.contains_key(r) && !odometry.contains(r) {
                            odometry.push(*r);
                        }
                    }
                }
            }
            vars.push(Var {
                rid,
                offset,
                dim,
                model: state_model,
                odometry,
            });
            offset += dim;
        }
        let n = offset;
        prior_var.resize(n, 1.0);
        process_var.resize(n, 0.0);
        distance_var.resize(n, 0.0);
        angles.resize(n, false);
        let mut mean = DVector::from_vec(prior_mean);
        let mut covariance = DMatrix::from_diagonal(&DVector::from_vec(prior_var));
        // Where each surviving variable block comes from: (old block, its var index).
        let sources: Vec<Option<(usize, usize)>> = vars
            .iter()
            .map(|v| {
                old.iter().enumerate().find_map(|(bi, b)| {
                    b.as_ref().and_then(|b| {
                        b.vars
                            .iter()
                            .position(|ov| ov.rid == v.rid && ov.dim == v.dim)
                            .map(|vi| (bi, vi))
                    })
                })
            })
            .collect();
        let time_secs = sources
            .iter()
            .flatten()
            .filter_map(|(bi, _)| old[*bi].as_ref().and_then(|b| b.time_secs))
            .reduce(f64::max);
        let mut updated = false;
        let mut beliefs: HashMap<usize, Gaussian> = HashMap::new();
        for (bi, _) in sources.iter().flatten() {
            if beliefs.contains_key(bi) {
                continue;
            }
            if let Some(b) = old[*bi].as_ref() {
                updated |= b.updated;
                let belief = match (b.time_secs, time_secs) {
                    (Some(from), Some(to)) => self
                        .predict_belief(model, b, &b.belief, from, to)
                        .unwrap_or_else(|_| b.belief.clone()),
                    _ => b.belief.clone(),
                };
                beliefs.insert(*bi, belief);
            }
        }
        let offsets: Vec<usize> = vars.iter().map(|v| v.offset).collect();
        for (i, vi) in vars.iter_mut().enumerate() {
            let Some((bi, ovi)) = sources[i] else {
                continue;
            };
            let (Some(ob), Some(belief)) = (old[bi].as_ref(), beliefs.get(&bi)) else {
                continue;
            };
            let ov = &ob.vars[ovi];
            vi.model = ov.model.clone();
            for r in 0..vi.dim {
                mean[vi.offset + r] = belief.mean[ov.offset + r];
            }
            for (j, source_j) in sources.iter().enumerate() {
                let Some((bj, ovj)) = *source_j else {
                    continue;
                };
                if bj != bi {
                    continue;
                }
                let ovj = &ob.vars[ovj];
                let offset_j = offsets[j];
                for r in 0..vi.dim {
                    for c in 0..ovj.dim {
                        covariance[(vi.offset + r, offset_j + c)] =
                            belief.covariance[(ov.offset + r, ovj.offset + c)];
                    }
                }
            }
        }
        // A new Placement closing a loop starts from the loop's composition.
        self.close_loops(
            model,
            &mut loops::Building {
                vars: &mut vars,
                known: sources.iter().map(Option::is_some).collect(),
                mean: &mut mean,
                covariance: &mut covariance,
                time_secs,
            },
        );
        let id = self.next_block_id;
        self.next_block_id += 1;
        let dynamic = vars.iter().any(|v| v.model.is_dynamic());
        Block {
            id,
            spec,
            vars,
            angles,
            per_distance: distance_var.iter().any(|v| *v > 0.0),
            process_var: DVector::from_vec(process_var),
            distance_var: DVector::from_vec(distance_var),
            weights: self.parameters.weights(n),
            belief: Gaussian { mean, covariance },
            time_secs,
            updated,
            outliers: 0,
            dynamic,
        }
    }

    /// The path length, in metres, of sensor-given relation `rid`'s translation (`to`'s
    /// origin in `from`) between two stamps: its value at `from_secs`, at each of its
    /// samples in between and at `to_secs`, joined by straight segments. Zero without data.
    fn travelled_m(&self, model: &Model, rid: RelationId, from_secs: f64, to_secs: f64) -> f64 {
        let Some(given) = self.given_of(model, rid) else {
            return 0.0;
        };
        let history = &self.sensors;
        let at = |t: f64| {
            self.given_value(&given, t)
                .map(|(p, _)| p.translation.vector)
        };
        let Some(mut last) = at(from_secs) else {
            return 0.0;
        };
        let mut d = 0.0;
        let inner = history.stamps_between(given.history, from_secs, to_secs);
        for t in inner.chain(std::iter::once(to_secs)) {
            if let Some(p) = at(t) {
                d += (p - last).norm();
                last = p;
            }
        }
        d
    }

    /// The covariance growth of `block` from `from_secs` to `to_secs` from the distance its
    /// variables' odometry travelled: `G·diag(process_noise_per_m²)·Gᵀ·d`. For a planar
    /// placement whose child frame is the odometry's parent (map → odom with odom → base)
    /// the noise is a perturbation `(δx, δy, δyaw)` of the odometry at the robot, in the
    /// robot's frame (where wheel slip happens), carried to the placement's `x, y, yaw` by
    /// the odometry's pose `(p, θ)` at `to_secs` and the placement's mean yaw `ψ`:
    /// `G = [[R(ψ+θ), R(ψ)·(p_y, −p_x)ᵀ], [0, 0, 1]]` (a yaw slip at the robot swings the
    /// odom frame about the robot). Otherwise `G = I`: the noise is in the relation's own
    /// variables.
    fn add_distance_growth(
        &self,
        model: &Model,
        block: &Block,
        g: &mut Gaussian,
        from_secs: f64,
        to_secs: f64,
    ) {
        let (mean, q) = (&g.mean, &mut g.covariance);
        for v in &block.vars {
            let d: f64 = v
                .odometry
                .iter()
                .map(|rid| self.travelled_m(model, *rid, from_secs, to_secs))
                .sum();
            if d <= 0.0 {
                continue;
            }
            let o = v.offset;
            let lever = match (&v.model, v.odometry.as_slice(), model.relation(v.rid)) {
                (measure::StateModel::Planar { .. }, [odo], Some(r)) if v.dim == 3 => model
                    .relation(*odo)
                    .filter(|ro| ro.from == r.to)
                    .and_then(|_| self.sensor_given(model, *odo, to_secs))
                    .map(|(pose, _)| pose),
                _ => None,
            };
            match lever {
                Some(odom_from_base) => {
                    let p = odom_from_base.translation.vector;
                    let theta = measure::fast_yaw(&odom_from_base);
                    let psi = mean[o + 2];
                    let (s1, c1) = (psi + theta).sin_cos();
                    let (s0, c0) = psi.sin_cos();
                    let g = nalgebra::Matrix3::new(
                        c1,
                        -s1,
                        c0 * p.y + s0 * p.x,
                        s1,
                        c1,
                        s0 * p.y - c0 * p.x,
                        0.0,
                        0.0,
                        1.0,
                    );
                    let s = nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(
                        block.distance_var[o],
                        block.distance_var[o + 1],
                        block.distance_var[o + 2],
                    ));
                    let block_q = g * s * g.transpose() * d;
                    for r in 0..3 {
                        for c in 0..3 {
                            q[(o + r, o + c)] += block_q[(r, c)];
                        }
                    }
                }
                None => {
                    for i in o..o + v.dim {
                        q[(i, i)] += block.distance_var[i] * d;
                    }
                }
            }
        }
    }

    /// The belief of `block` predicted from `from_secs` to `to_secs` (a copy).
    fn predict_belief(
        &self,
        model: &Model,
        block: &Block,
        belief: &Gaussian,
        from_secs: f64,
        to_secs: f64,
    ) -> std::result::Result<Gaussian, StepError> {
        let mut g = belief.clone();
        let mut ws = unscented::Workspace::default();
        self.predict_in(model, block, &mut g, from_secs, to_secs, &mut ws)?;
        Ok(g)
    }

    /// Predicts `g`, a belief of `block`, from `from_secs` to `to_secs` in place.
    fn predict_in(
        &self,
        model: &Model,
        block: &Block,
        g: &mut Gaussian,
        from_secs: f64,
        to_secs: f64,
        ws: &mut unscented::Workspace,
    ) -> std::result::Result<(), StepError> {
        let dt = to_secs - from_secs;
        if dt <= 0.0 {
            return Ok(());
        }
        if block.dynamic {
            unscented::predict_in_place(
                g,
                &block.weights,
                &block.angles,
                &block.process_var,
                dt,
                ws,
                |x| {
                    for v in &block.vars {
                        v.model.transition(&mut x[v.offset..v.offset + v.dim], dt);
                    }
                },
            )?;
        } else {
            // The transition is the identity: the mean stays, the covariance grows by Q.
            for (i, q) in block.process_var.iter().enumerate() {
                g.covariance[(i, i)] += q * dt;
            }
        }
        if block.per_distance {
            self.add_distance_growth(model, block, g, from_secs, to_secs);
        }
        Ok(())
    }
}

impl Estimator for UkfEstimator {
    fn on_change(&mut self, model: &Model, change: &Change) {
        match change {
            Change::FrameAdded(_) => {}
            Change::ObservationRemoved(oid, _) => {
                self.sensors.clear(*oid);
                if let Some(slot) = self.latest_stamp.get_mut(oid.0 as usize) {
                    *slot = None;
                }
                if let Some(slot) = self.gates.get_mut(oid.0 as usize) {
                    *slot = gate::SensorGate::default();
                }
                self.rebuild(model);
            }
            _ => self.rebuild(model),
        }
    }

    fn on_sample(&mut self, model: &Model, sample: &Sample) -> Result<()> {
        self.apply(model, std::slice::from_ref(sample))
    }

    fn pose_and_twist(&self, model: &Model, from: FrameId, to: FrameId) -> Result<(Pose, Twist)> {
        let (path, beliefs) = self.path_now(model, from, to)?;
        self.compose_path(model, &path, &beliefs)
    }

    fn estimates(&self, model: &Model) -> Vec<EstimateInfo> {
        self.estimate_infos(model)
    }

    fn explain(&self, model: &Model) -> Explanation {
        self.explanation(model)
    }

    fn on_samples(&mut self, model: &Model, samples: &[Sample]) -> Result<()> {
        self.apply(model, samples)
    }

    fn pose_with_covariance(
        &self,
        model: &Model,
        from: FrameId,
        to: FrameId,
    ) -> Result<(Pose, Matrix6<f64>)> {
        self.pose_covariance(model, from, to)
    }

    fn relation_state(
        &self,
        model: &Model,
        relation: RelationId,
    ) -> Result<(DVector<f64>, DMatrix<f64>)> {
        UkfEstimator::relation_state(self, model, relation)
    }

    fn filter_blocks(&self, model: &Model) -> Vec<FilterBlock> {
        self.blocks
            .iter()
            .map(|b| self.block_info(model, b))
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests
mod tests {
    use super::*;
    use crate::{ObservationKind, PlacementDof, RelationKind};

    /// A planar placement observed by a distance and a yaw from a fixed beacon.
    fn beacon_model() -> Model {
        let mut m = Model::new();
        m.add_system("robot").unwrap();
        for f in ["Origin", "Beacon", "Robot"] {
            m.add_frame(f).unwrap();
        }
        m.add_relation(
            "Origin",
            "Beacon",
            RelationKind::Static {
                transform: Pose::translation(1.0, 0.0, 0.0),
            },
        )
        .unwrap();
        m.add_relation(
            "Origin",
            "Robot",
            RelationKind::Placement {
                dof: PlacementDof::Planar,
                prior: None,
            },
        )
        .unwrap();
        m.observe(
            "range",
            ObservationKind::Distance,
            "Beacon",
            "Robot",
            vec![0.05],
            &["robot"],
        )
        .unwrap();
        m.observe(
            "compass",
            ObservationKind::Yaw,
            "Origin",
            "Robot",
            vec![0.02],
            &["robot"],
        )
        .unwrap();
        m
    }

    #[test]
    fn forced_non_positive_definite_covariance_is_a_typed_error_and_keeps_the_state() {
        let model = beacon_model();
        let mut ukf = UkfEstimator::new(&model, "robot");
        ukf.on_sample(&model, &Sample::new(0.0, "compass", Measurement::Yaw(0.1)))
            .unwrap();
        // Force an indefinite covariance (eigenvalues 3 and −1 in x, y).
        let block = &mut ukf.blocks[0];
        block.belief.covariance[(0, 0)] = 1.0;
        block.belief.covariance[(1, 1)] = 1.0;
        block.belief.covariance[(0, 1)] = 2.0;
        block.belief.covariance[(1, 0)] = 2.0;
        let before = ukf.blocks[0].belief.clone();
        let bits = |g: &Gaussian| -> Vec<u64> {
            g.mean
                .iter()
                .chain(g.covariance.iter())
                .map(|v| v.to_bits())
                .collect()
        };
        let result = ukf.on_sample(
            &model,
            &Sample::new(0.02, "range", Measurement::Distance(2.0)),
        );
        assert!(
            matches!(&result, Err(Error::CovarianceNotPositiveDefinite { what }) if what.contains("placement Origin -> Robot")),
            "{result:?}"
        );
        assert_eq!(bits(&ukf.blocks[0].belief), bits(&before));
        // The refused sample left no trace: the same stamp is accepted once the state is good.
        ukf.blocks[0].belief.covariance[(0, 1)] = 0.0;
        ukf.blocks[0].belief.covariance[(1, 0)] = 0.0;
        assert!(
            ukf.on_sample(
                &model,
                &Sample::new(0.02, "range", Measurement::Distance(2.0))
            )
            .is_ok()
        );
        assert!(ukf.blocks[0].belief.mean.iter().all(|v| v.is_finite()));
    }

    /// Origin → Start (planar placement, noise per metre) → youBot (odometry, sensor-given);
    /// a compass on Origin → youBot puts the odometry on the placement's observation path.
    fn odometry_model(per_m: Vec<f64>) -> Model {
        let mut m = Model::new();
        m.add_system("robot").unwrap();
        for f in ["Origin", "Start", "Base"] {
            m.add_frame(f).unwrap();
        }
        m.add_relation_with_noise(
            "Origin",
            "Start",
            RelationKind::Placement {
                dof: PlacementDof::Planar,
                prior: None,
            },
            Some(crate::RelationNoise {
                prior_std: vec![1.0, 1.0, 1.0],
                process_noise: vec![1e-3, 1e-3, 1e-3],
                process_noise_per_m: per_m,
            }),
        )
        .unwrap();
        m.add_relation(
            "Start",
            "Base",
            RelationKind::Dynamic {
                motion: crate::MotionModel::OmniBase,
            },
        )
        .unwrap();
        m.observe(
            "odometry",
            ObservationKind::Pose,
            "Start",
            "Base",
            vec![0.01; 6],
            &["robot"],
        )
        .unwrap();
        m.observe(
            "compass",
            ObservationKind::Yaw,
            "Origin",
            "Base",
            vec![0.02],
            &["robot"],
        )
        .unwrap();
        m
    }

    fn odometry(t: f64, x: f64, y: f64, yaw: f64) -> Sample {
        Sample::new(
            t,
            "odometry",
            Measurement::Pose(crate::planar_pose(x, y, yaw)),
        )
    }

    /// The covariance growth of the placement over `[0, 0.1]` s after the given odometry,
    /// with the placement's mean yaw set to `psi`.
    fn growth_after(per_m: Vec<f64>, psi: f64, odometry_samples: &[Sample]) -> DMatrix<f64> {
        let model = odometry_model(per_m);
        let mut ukf = UkfEstimator::new(&model, "robot");
        ukf.on_samples(
            &model,
            &[
                odometry(0.0, 0.0, 0.0, 0.0),
                Sample::new(0.0, "compass", Measurement::Yaw(0.0)),
            ],
        )
        .unwrap();
        for s in odometry_samples {
            ukf.on_sample(&model, s).unwrap();
        }
        ukf.blocks[0].belief.mean[2] = psi;
        let block = &ukf.blocks[0];
        assert_eq!(block.time_secs, Some(0.0));
        let predicted = ukf
            .predict_belief(&model, block, &block.belief, 0.0, 0.1)
            .unwrap();
        predicted.covariance - &block.belief.covariance
    }

    /// `d·(diag(σx², σy², 0) + σyaw²·c·cᵀ)` plus the time term on the diagonal.
    fn hand(d: f64, s: [f64; 3], c: [f64; 3], time: f64) -> DMatrix<f64> {
        let mut q = DMatrix::zeros(3, 3);
        for r in 0..3 {
            for k in 0..3 {
                q[(r, k)] = d * s[2] * s[2] * c[r] * c[k];
            }
        }
        q[(0, 0)] += d * s[0] * s[0] + time;
        q[(1, 1)] += d * s[1] * s[1] + time;
        q[(2, 2)] += time;
        q
    }

    #[test]
    fn noise_per_metre_grows_the_placement_by_sigma_squared_times_the_distance_driven() {
        use std::f64::consts::FRAC_PI_2;
        let time = 1e-6 * 0.1; // process_noise² · dt
        let close = |g: &DMatrix<f64>, e: &DMatrix<f64>| {
            assert!((g - e).amax() < 1e-15, "got {g} expected {e}");
        };
        // Odometry moved (0.3, 0.4) without turning: 0.5 m. No yaw slip: exactly
        // diag(σ²) · 0.5 (the robot's axes are the placement's).
        let g = growth_after(vec![0.1, 0.2, 0.0], 0.0, &[odometry(0.1, 0.3, 0.4, 0.0)]);
        close(&g, &hand(0.5, [0.1, 0.2, 0.0], [0.0; 3], time));
        // A yaw slip at the robot, at (0.3, 0.4) in odom, swings
        // the odom frame about the robot: δx = 0.4·δyaw, δy = −0.3·δyaw.
        let g = growth_after(vec![0.1, 0.2, 0.03], 0.0, &[odometry(0.1, 0.3, 0.4, 0.0)]);
        close(&g, &hand(0.5, [0.1, 0.2, 0.03], [0.4, -0.3, 1.0], time));
        // Placement turned by +90°, robot by −90° in it: the robot's axes are the placement's
        // again; the lever arm (0.4, −0.3) turns by the placement's 90° to (0.3, 0.4).
        let g = growth_after(
            vec![0.1, 0.2, 0.03],
            FRAC_PI_2,
            &[odometry(0.1, 0.3, 0.4, -FRAC_PI_2)],
        );
        close(&g, &hand(0.5, [0.1, 0.2, 0.03], [0.3, 0.4, 1.0], time));
        // Via (0.3, 0) at 0.05 s: the path is 0.3 + 0.4 = 0.7 m, not the 0.5 m chord.
        let g = growth_after(
            vec![0.1, 0.2, 0.0],
            0.0,
            &[odometry(0.05, 0.3, 0.0, 0.0), odometry(0.1, 0.3, 0.4, 0.0)],
        );
        close(&g, &hand(0.7, [0.1, 0.2, 0.0], [0.0; 3], time));
        // Without the key only the time term remains (0.5 m driven).
        let g = growth_after(Vec::new(), 0.0, &[odometry(0.1, 0.3, 0.4, 0.0)]);
        close(&g, &hand(0.0, [0.0; 3], [0.0; 3], time));
    }

    #[test]
    fn a_negative_or_short_noise_per_metre_is_a_typed_error() {
        let mut m = Model::new();
        m.add_frame("Origin").unwrap();
        m.add_frame("Start").unwrap();
        for per_m in [vec![0.1, -0.1, 0.1], vec![0.1, 0.1], vec![f64::NAN; 3]] {
            let result = m.add_relation_with_noise(
                "Origin",
                "Start",
                RelationKind::Placement {
                    dof: PlacementDof::Planar,
                    prior: None,
                },
                Some(crate::RelationNoise {
                    prior_std: vec![1.0; 3],
                    process_noise: vec![1e-3; 3],
                    process_noise_per_m: per_m,
                }),
            );
            assert!(
                matches!(&result, Err(Error::CovarianceNotPositiveDefinite { what } | Error::NonFinite { what }) if what.contains("process_noise_per_m")),
                "{result:?}"
            );
        }
        assert!(m.relation_between_names("Origin", "Start").is_err());
    }
}
