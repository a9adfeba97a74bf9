//! Logical relations between frames: Static Connections, Dynamic Connections, Placements.

use nalgebra::{Translation3, UnitQuaternion};

use crate::{MotionModel, Pose, yaw_of};

/// Index of a frame in a [`crate::Model`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct FrameId(pub u32);

/// Index of a logical relation in a [`crate::Model`]; never reused after removal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RelationId(pub u32);

/// The degrees of freedom a Placement leaves open.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlacementDof {
    /// x, y and yaw in the parent frame; z, roll and pitch are those of the prior (an object
    /// standing on the floor, a robot's start position).
    Planar,
    /// All six degrees of freedom.
    Full,
}

/// The kind of a logical relation, with what it knows about the geometry.
#[derive(Clone, Debug, PartialEq)]
pub enum RelationKind {
    /// Persistent, constant and known: carries its Fixed Position `from_from_to`.
    Static {
        /// `from_from_to`.
        transform: Pose,
    },
    /// Persistent and time-varying, with a motion model.
    Dynamic {
        /// State variables and their map to transform and twist.
        motion: MotionModel,
    },
    /// Transient, constant until moved, removable.
    Placement {
        /// Which degrees of freedom are free.
        dof: PlacementDof,
        /// The application's expectation of `from_from_to` (e.g. the baton's pick-up area);
        /// fills the degrees of freedom a planar placement does not estimate. Not a
        /// geometric relation.
        prior: Option<Pose>,
    },
}

impl RelationKind {
    /// A short name: `static`, `dynamic` or `placement`.
    pub fn name(&self) -> &'static str {
        match self {
            RelationKind::Static { .. } => "static",
            RelationKind::Dynamic { .. } => "dynamic",
            RelationKind::Placement { .. } => "placement",
        }
    }
}

/// A logical relation `from → to`.
#[derive(Clone, Debug, PartialEq)]
pub struct LogicalRelation {
    /// Parent frame.
    pub from: FrameId,
    /// Child frame.
    pub to: FrameId,
    /// Kind and known geometry.
    pub kind: RelationKind,
    /// Prior and process noise of its state variables for the UKF estimator; `None`: the
    /// defaults of [`RelationNoise::default_for`].
    pub noise: Option<RelationNoise>,
}

impl LogicalRelation {
    /// The Fixed Position (`from_from_to`) this relation carries, if any.
    pub fn fixed_position(&self) -> Option<&Pose> {
        match &self.kind {
            RelationKind::Static { transform } => Some(transform),
            _ => None,
        }
    }

    /// The frame at the other end from `frame`.
    pub fn other(&self, frame: FrameId) -> FrameId {
        if self.from == frame {
            self.to
        } else {
            self.from
        }
    }

    /// Projects an estimated `from_from_to` onto the relation's degrees of freedom: the
    /// motion model's manifold for a Dynamic Connection, x/y/yaw for a planar Placement (its
    /// z, roll and pitch are the prior's, zero without a prior).
    pub fn project(&self, from_from_to: &Pose) -> Pose {
        match &self.kind {
            RelationKind::Static { transform } => *transform,
            RelationKind::Dynamic { motion } => motion.transform(&motion.project(from_from_to)),
            RelationKind::Placement {
                dof: PlacementDof::Full,
                ..
            } => *from_from_to,
            RelationKind::Placement {
                dof: PlacementDof::Planar,
                prior,
            } => {
                let t = from_from_to.translation.vector;
                let z = prior.map_or(0.0, |p| p.translation.vector.z);
                let (roll, pitch) = prior.map_or((0.0, 0.0), |p| {
                    let (r, p, _) = p.rotation.euler_angles();
                    (r, p)
                });
                Pose::from_parts(
                    Translation3::new(t.x, t.y, z),
                    UnitQuaternion::from_euler_angles(roll, pitch, yaw_of(from_from_to)),
                )
            }
        }
    }
}

// ---- UKF: prior and process noise of a relation's state variables (additive block) ----

/// The uncertainty the UKF estimator gives a logical relation's state variables
/// ([`RelationKind::state_variables`]): one standard deviation per variable, SI units.
///
/// - `prior_std`: of the prior (the Placement's `prior` pose, or zero state for a Dynamic
///   Connection), used when the variable enters a filter.
/// - `process_noise`: a random walk on each variable, std dev per square root of a second:
///   over `dt_secs` the covariance grows by `diag(process_noise²) · dt_secs`.
/// - `process_noise_per_m`: a random walk in the distance travelled, std dev per square root
///   of a metre (empty: none, the default). Over a filter step the covariance grows by
///   `G·diag(process_noise_per_m²)·Gᵀ · d_m`, where `d_m` is the distance the sensor-given
///   relations (odometry) on the observation paths through this relation moved over the
///   step: the path length of their translation (`to`'s origin in `from`), summed over the
///   odometry samples between the two stamps. Turning in place moves nothing. For a planar
///   Placement whose child frame is the parent of its one odometry (map → odom, odom →
///   base: REP 105) the noise is a slip `(δx, δy, δyaw)` of the odometry at the robot, in
///   the robot's frame, and `G` carries it to the placement's `x, y, yaw` (a yaw slip
///   swings the odom frame about the robot: wheel slip and radius errors make odometry
///   drift in proportion to the distance driven, not to the time); otherwise `G = I`, the
///   noise is in the relation's own variables.
#[derive(Clone, Debug, PartialEq)]
pub struct RelationNoise {
    /// Std dev of the prior of each state variable.
    pub prior_std: Vec<f64>,
    /// Std dev per √s of the random walk of each state variable.
    pub process_noise: Vec<f64>,
    /// Std dev per √m of travelled distance of the random walk of each state variable;
    /// empty: none.
    pub process_noise_per_m: Vec<f64>,
}

impl RelationNoise {
    /// The defaults: a Placement's prior 10 m / 1 rad with a slow drift of 1 mm / 1 mrad per
    /// √s (constant until moved); a Dynamic Connection's position variables 1 m (or rad) with
    /// 1 mm per √s and velocity variables 1 m/s (or rad/s) with 1 m/s per √s (an
    /// acceleration noise); nothing for a Static Connection. No noise per metre travelled
    /// (`process_noise_per_m` empty).
    pub fn default_for(kind: &RelationKind) -> RelationNoise {
        let names = kind.state_variables();
        let mut prior_std = Vec::with_capacity(names.len());
        let mut process_noise = Vec::with_capacity(names.len());
        match kind {
            RelationKind::Static { .. } => {}
            RelationKind::Placement { .. } => {
                for name in &names {
                    let angle = matches!(*name, "yaw" | "rx" | "ry" | "rz");
                    prior_std.push(if angle { 1.0 } else { 10.0 });
                    process_noise.push(1e-3);
                }
            }
            RelationKind::Dynamic { motion } => {
                let n = motion.position_dim();
                for i in 0..names.len() {
                    prior_std.push(1.0);
                    process_noise.push(if i < n { 1e-3 } else { 1.0 });
                }
            }
        }
        RelationNoise {
            prior_std,
            process_noise,
            process_noise_per_m: Vec::new(),
        }
    }
}

impl RelationKind {
    /// The names of the state variables the UKF estimator gives a relation of this kind:
    /// a Dynamic Connection's position then velocity variables (`x, y, yaw, vx, vy, wz` for
    /// the omnidirectional base, `angle, rate` for a revolute and `offset, rate` for a
    /// prismatic joint), `x, y, yaw` for a planar and `x, y, z, rx, ry, rz` (rotation vector
    /// of a right perturbation) for a full Placement; none for a Static Connection.
    pub fn state_variables(&self) -> Vec<&'static str> {
        match self {
            RelationKind::Static { .. } => Vec::new(),
            RelationKind::Placement {
                dof: PlacementDof::Planar,
                ..
            } => vec!["x", "y", "yaw"],
            RelationKind::Placement {
                dof: PlacementDof::Full,
                ..
            } => vec!["x", "y", "z", "rx", "ry", "rz"],
            RelationKind::Dynamic { motion } => match motion {
                MotionModel::OmniBase => vec!["x", "y", "yaw", "vx", "vy", "wz"],
                MotionModel::Revolute { .. } => vec!["angle", "rate"],
                MotionModel::Prismatic { .. } => vec!["offset", "rate"],
            },
        }
    }

    /// Number of state variables ([`Self::state_variables`]).
    pub fn state_dim(&self) -> usize {
        match self {
            RelationKind::Static { .. } => 0,
            RelationKind::Placement {
                dof: PlacementDof::Planar,
                ..
            } => 3,
            RelationKind::Placement {
                dof: PlacementDof::Full,
                ..
            } => 6,
            RelationKind::Dynamic { motion } => motion.position_dim() + motion.velocity_dim(),
        }
    }
}

impl LogicalRelation {
    /// The noise of its state variables: the declared one or the defaults.
    pub fn noise_or_default(&self) -> RelationNoise {
        self.noise
            .clone()
            .unwrap_or_else(|| RelationNoise::default_for(&self.kind))
    }
}
