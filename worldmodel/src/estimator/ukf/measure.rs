//! The geometry the UKF evaluates: a relation's transform and twist from its state
//! variables, the values of sensor-given relations at a time, and the residual of each
//! observation kind in a chart centred at the measured value.

use nalgebra::{UnitQuaternion, Vector3};

use super::unscented::wrap_angle;
use crate::estimator::history::Stamped;
use crate::{
    Measurement, MotionModel, PlacementDof, Pose, RelationKind, Sample, Twist, planar_pose, yaw_of,
};

/// How one state relation's variables give its transform `from_from_to`.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum StateModel {
    /// `q` then `v` of a motion model.
    Motion(MotionModel),
    /// `x, y, yaw` at the prior's height, roll and pitch (as
    /// [`crate::LogicalRelation::project`]: rotation `R_z(yaw)·R_y(pitch)·R_x(roll)`).
    Planar {
        /// z of the prior.
        z: f64,
        /// Roll of the prior (ZYX Euler angles).
        roll: f64,
        /// Pitch of the prior (ZYX Euler angles).
        pitch: f64,
    },
    /// `x, y, z` and a rotation vector `r`: rotation `reference · Exp(r)`.
    Full {
        /// The rotation the perturbation is taken around (folded after each update).
        reference: UnitQuaternion<f64>,
    },
}

impl StateModel {
    /// The model of a relation kind (`None` for a Static Connection), and its prior mean.
    pub(crate) fn of(kind: &RelationKind) -> Option<(StateModel, Vec<f64>)> {
        match kind {
            RelationKind::Static { .. } => None,
            // A joint at its zero, a base at its parent's origin, at rest.
            RelationKind::Dynamic { motion } => Some((
                StateModel::Motion(motion.clone()),
                vec![0.0; motion.position_dim() + motion.velocity_dim()],
            )),
            RelationKind::Placement {
                dof: PlacementDof::Planar,
                prior,
            } => {
                let p = prior.unwrap_or_else(Pose::identity);
                let t = p.translation.vector;
                let (roll, pitch, _) = p.rotation.euler_angles();
                Some((
                    StateModel::Planar {
                        z: t.z,
                        roll,
                        pitch,
                    },
                    vec![t.x, t.y, yaw_of(&p)],
                ))
            }
            RelationKind::Placement {
                dof: PlacementDof::Full,
                prior,
            } => {
                let p = prior.unwrap_or_else(Pose::identity);
                let t = p.translation.vector;
                Some((
                    StateModel::Full {
                        reference: p.rotation,
                    },
                    vec![t.x, t.y, t.z, 0.0, 0.0, 0.0],
                ))
            }
        }
    }

    /// Which variables are angles (their means and residuals wrap).
    pub(crate) fn angles(&self) -> Vec<bool> {
        match self {
            StateModel::Motion(MotionModel::OmniBase) => {
                vec![false, false, true, false, false, false]
            }
            StateModel::Motion(_) => vec![false, false],
            StateModel::Planar { .. } => vec![false, false, true],
            StateModel::Full { .. } => vec![false; 6],
        }
    }

    /// Whether the transition moves the variables (a Dynamic Connection).
    pub(crate) fn is_dynamic(&self) -> bool {
        matches!(self, StateModel::Motion(_))
    }

    /// `from_from_to` for the variables `x`.
    pub(crate) fn pose(&self, x: &[f64]) -> Pose {
        let at = |i: usize| x.get(i).copied().unwrap_or(0.0);
        match self {
            StateModel::Motion(motion) => {
                motion.transform(&x[..motion.position_dim().min(x.len())])
            }
            StateModel::Planar { z, roll, pitch } => {
                if *roll == 0.0 && *pitch == 0.0 {
                    let mut p = planar_pose(at(0), at(1), at(2));
                    p.translation.vector.z = *z;
                    p
                } else {
                    Pose::from_parts(
                        nalgebra::Translation3::new(at(0), at(1), *z),
                        UnitQuaternion::from_euler_angles(*roll, *pitch, at(2)),
                    )
                }
            }
            StateModel::Full { reference } => Pose::from_parts(
                Vector3::new(at(0), at(1), at(2)).into(),
                reference * UnitQuaternion::from_scaled_axis(Vector3::new(at(3), at(4), at(5))),
            ),
        }
    }

    /// The twist of `to` relative to `from` (in `from`) for the variables `x`.
    pub(crate) fn twist(&self, x: &[f64]) -> Twist {
        match self {
            StateModel::Motion(motion) => {
                let n = motion.position_dim().min(x.len());
                motion.twist(&x[..n], &x[n..])
            }
            _ => Twist::zero(),
        }
    }

    /// The transition over `dt_secs` of the variables `x`, in place.
    pub(crate) fn transition(&self, x: &mut [f64], dt_secs: f64) {
        if let StateModel::Motion(motion) = self {
            let n = motion.position_dim().min(x.len());
            let (q, v) = x.split_at_mut(n);
            motion.integrate_in_place(q, v, dt_secs);
        }
    }
}

/// The window of the UKF's sensor-given histories (`super::super::history::History`): a
/// delayed measurement meets the odometry of its own time while it is at most this much
/// older than the newest sensor-given sample (before issue 19's one history: the last 256
/// samples of each sensor, 5.12 s at 50 Hz).
pub(crate) const GIVEN_WINDOW_SECS: f64 = 10.0;

/// A sensor-given relation's sample as the history holds it: its pose (`None` for a state
/// sample without a motion model, which gives no pose).
pub(crate) fn stamped(motion: Option<&MotionModel>, sample: &Sample) -> Option<Stamped> {
    Some(Stamped {
        stamp_secs: sample.stamp_secs,
        pose: sample_pose(motion, &sample.value)?,
        value: sample.value.clone(),
    })
}

/// The yaw (ZYX Euler, as [`crate::yaw_of`]) of a rotation, without the other two angles.
pub(crate) fn fast_yaw(pose: &Pose) -> f64 {
    let q = pose.rotation.quaternion();
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    f64::atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
}

fn sample_pose(motion: Option<&MotionModel>, value: &Measurement) -> Option<Pose> {
    match value {
        Measurement::Pose(p) => Some(*p),
        Measurement::State(q) => motion.map(|m| m.transform(q)),
        _ => None,
    }
}

/// The value `obs.from_from_obs.to` of a sensor-given relation at `t_secs`: interpolated
/// between the two samples around it, extrapolated at the newest two's velocity for at most
/// twice their interval beyond the newest, held before the oldest. With the twist (finite
/// difference of the same two samples).
pub(crate) fn sensor_value_at(
    samples: &[Stamped],
    motion: Option<&MotionModel>,
    t_secs: f64,
) -> Option<(Pose, Twist)> {
    let n = samples.len();
    let newest = samples.last()?;
    if n == 1 {
        return Some((newest.pose, Twist::zero()));
    }
    let after = samples.partition_point(|s| s.stamp_secs <= t_secs);
    let i = after.clamp(1, n - 1);
    let (prev, latest) = (&samples[i - 1], &samples[i]);
    let p1 = latest.pose;
    let dt = latest.stamp_secs - prev.stamp_secs;
    if dt <= 0.0 {
        return Some((p1, Twist::zero()));
    }
    let s = ((t_secs - prev.stamp_secs) / dt).clamp(0.0, 3.0);
    let twist_and_pose = match (&latest.value, &prev.value, motion) {
        (Measurement::State(q1), Measurement::State(q0), Some(m)) => {
            let angles = matches!(m, MotionModel::OmniBase);
            // The change of each state variable over the interval (the base's yaw wrapped).
            let deltas: Vec<f64> = q0
                .iter()
                .zip(q1)
                .enumerate()
                .map(|(i, (a, b))| {
                    if angles && i == 2 {
                        wrap_angle(b - a)
                    } else {
                        b - a
                    }
                })
                .collect();
            let q: Vec<f64> = q0.iter().zip(&deltas).map(|(a, d)| a + d * s).collect();
            let v: Vec<f64> = deltas.iter().map(|d| d / dt).collect();
            // The differences are rates of the position state (for the omni base ẋ, ẏ in
            // the parent); the motion model's velocity state of the base is in its body
            // frame: turn them back by the yaw before mapping them to a twist.
            let v = if let (MotionModel::OmniBase, [vx, vy, wz]) = (m, v.as_slice()) {
                let yaw = q.get(2).copied().unwrap_or(0.0);
                let (sin, cos) = yaw.sin_cos();
                vec![cos * vx + sin * vy, -sin * vx + cos * vy, *wz]
            } else {
                v
            };
            (m.transform(&q), m.twist(&q, &v))
        }
        _ => {
            let p0 = prev.pose;
            let dt_vec = p1.translation.vector - p0.translation.vector;
            let turn = (p1.rotation * p0.rotation.inverse()).scaled_axis();
            let pose = Pose::from_parts(
                (p0.translation.vector + dt_vec * s).into(),
                UnitQuaternion::from_scaled_axis(turn * s) * p0.rotation,
            );
            (pose, Twist::new(dt_vec / dt, turn / dt))
        }
    };
    Some(twist_and_pose)
}

/// Number of residual components of a measurement.
pub(crate) fn residual_dim(value: &Measurement) -> usize {
    match value {
        Measurement::Pose(_) => 6,
        Measurement::Position(_) | Measurement::Orientation(_) => 3,
        Measurement::Distance(_) | Measurement::Yaw(_) | Measurement::Height(_) => 1,
        Measurement::State(q) => q.len(),
    }
}

/// Writes the residual `h ⊖ z` of the expected `from_from_to` (or state `q` for a state
/// observation) against the measured value, in the chart at the measurement: translations
/// and distances subtracted, yaw wrapped, rotations as `Log(R_z⁻¹ · R_h)` (right, in the
/// measured frame).
pub(crate) fn residual(
    value: &Measurement,
    expected: &Pose,
    state: Option<(&[f64], bool)>,
    out: &mut [f64],
) {
    let t = expected.translation.vector;
    match value {
        Measurement::Pose(z) => {
            let d = t - z.translation.vector;
            let r = (z.rotation.inverse() * expected.rotation).scaled_axis();
            out[..3].copy_from_slice(d.as_slice());
            out[3..6].copy_from_slice(r.as_slice());
        }
        Measurement::Position(z) => out[..3].copy_from_slice((t - z).as_slice()),
        Measurement::Distance(d) => out[0] = t.norm() - d,
        Measurement::Yaw(y) => out[0] = wrap_angle(fast_yaw(expected) - y),
        Measurement::Orientation(q) => {
            let r = (q.inverse() * expected.rotation).scaled_axis();
            out[..3].copy_from_slice(r.as_slice());
        }
        Measurement::Height(h) => out[0] = t.z - h,
        Measurement::State(z) => {
            if let Some((q, yaw_at_2)) = state {
                for (i, (o, zi)) in out.iter_mut().zip(z).enumerate() {
                    let d = q.get(i).copied().unwrap_or(0.0) - zi;
                    *o = if yaw_at_2 && i == 2 { wrap_angle(d) } else { d };
                }
            }
        }
    }
}

/// The measurement a pose (or state) would give: for the observability check.
pub(crate) fn measurement_like(value: &Measurement, expected: &Pose, q: &[f64]) -> Measurement {
    let t = expected.translation.vector;
    match value {
        Measurement::Pose(_) => Measurement::Pose(*expected),
        Measurement::Position(_) => Measurement::Position(t),
        Measurement::Distance(_) => Measurement::Distance(t.norm()),
        Measurement::Yaw(_) => Measurement::Yaw(yaw_of(expected)),
        Measurement::Orientation(_) => Measurement::Orientation(expected.rotation),
        Measurement::Height(_) => Measurement::Height(t.z),
        Measurement::State(_) => Measurement::State(q.to_vec()),
    }
}

/// A placeholder measurement of an observation kind (value irrelevant).
pub(crate) fn placeholder(kind: crate::ObservationKind, state_dim: usize) -> Measurement {
    use crate::ObservationKind as K;
    match kind {
        K::Pose => Measurement::Pose(Pose::identity()),
        K::Position => Measurement::Position(Vector3::zeros()),
        K::Distance => Measurement::Distance(0.0),
        K::Yaw => Measurement::Yaw(0.0),
        K::Orientation => Measurement::Orientation(UnitQuaternion::identity()),
        K::Height => Measurement::Height(0.0),
        K::State => Measurement::State(vec![0.0; state_dim]),
    }
}
