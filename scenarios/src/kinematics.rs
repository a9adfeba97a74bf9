//! Arm kinematics derived from the logical model: the chain of Dynamic Connections between a
//! robot's base frame and its gripper, forward kinematics from joint states, and a damped
//! least-squares inverse kinematics for a side grasp of an upright pole.

use anyhow::{Context, bail};
use nalgebra::{DMatrix, DVector, SVector, Vector3};
use worldmodel::{FrameId, Model, MotionModel, Pose, RelationKind, World};

/// One link of a chain: a constant transform or a joint, followed from base to tip.
#[derive(Clone, Debug)]
enum Link {
    Fixed(Pose),
    Joint {
        motion: MotionModel,
        forward: bool,
        /// The relation's own `from` and `to` frame names.
        relation: (String, String),
    },
}

/// The kinematic chain `base → tip` of a model, with one variable per Dynamic Connection.
#[derive(Clone, Debug)]
pub struct ArmChain {
    links: Vec<Link>,
    joints: usize,
}

impl ArmChain {
    /// Follows the logical relations from `base` to `tip` (fewest hops) and keeps their
    /// transforms: Static Connections as constants, Dynamic Connections as joints.
    pub fn from_model(model: &Model, base: &str, tip: &str) -> anyhow::Result<Self> {
        let (start, goal) = (model.frame(base)?, model.frame(tip)?);
        let mut previous: Vec<Option<(FrameId, worldmodel::RelationId)>> =
            vec![None; model.frame_count()];
        let mut queue = std::collections::VecDeque::from([start]);
        let mut seen = vec![false; model.frame_count()];
        seen[start.0 as usize] = true;
        while let Some(frame) = queue.pop_front() {
            for &rid in model.relations_at(frame) {
                let Some(r) = model.relation(rid) else {
                    continue;
                };
                let next = r.other(frame);
                if !seen[next.0 as usize] {
                    seen[next.0 as usize] = true;
                    previous[next.0 as usize] = Some((frame, rid));
                    queue.push_back(next);
                }
            }
        }
        let mut links = Vec::new();
        let mut cur = goal;
        while cur != start {
            let (prev, rid) = previous[cur.0 as usize]
                .with_context(|| format!("no logical path from `{base}` to `{tip}`"))?;
            let r = model.relation(rid).context("relation vanished")?;
            let forward = r.from == prev;
            links.push(match &r.kind {
                RelationKind::Static { transform } => Link::Fixed(if forward {
                    *transform
                } else {
                    transform.inverse()
                }),
                RelationKind::Dynamic { motion } => Link::Joint {
                    motion: motion.clone(),
                    forward,
                    relation: (
                        model.frame_name(r.from).to_string(),
                        model.frame_name(r.to).to_string(),
                    ),
                },
                RelationKind::Placement { .. } => {
                    bail!("the chain `{base}` -> `{tip}` crosses a placement")
                }
            });
            cur = prev;
        }
        links.reverse();
        let mut joints = 0;
        for link in &links {
            if let Link::Joint { motion, .. } = link {
                if motion.position_dim() != 1 {
                    bail!(
                        "the chain `{base}` -> `{tip}` has a joint with {} variables",
                        motion.position_dim()
                    );
                }
                joints += 1;
            }
        }
        Ok(Self { links, joints })
    }

    /// The origin of the first joint in the base frame (the arm's mounting point): the
    /// transforms up to and including the first joint at angle zero.
    pub fn mount_point(&self) -> Vector3<f64> {
        let mut pose = Pose::identity();
        for link in &self.links {
            match link {
                Link::Fixed(t) => pose *= t,
                Link::Joint {
                    motion, forward, ..
                } => {
                    let t = motion.transform(&[0.0]);
                    pose *= if *forward { t } else { t.inverse() };
                    break;
                }
            }
        }
        pose.translation.vector
    }

    /// The joint values as `system`'s view estimates them (its joint encoders), base to
    /// tip; `None` while the view has no estimate of some joint.
    pub fn joint_values_in_view(&self, world: &World, system: &str) -> Option<Vec<f64>> {
        self.links
            .iter()
            .filter_map(|link| match link {
                Link::Joint {
                    motion, relation, ..
                } => Some((motion, relation)),
                Link::Fixed(_) => None,
            })
            .map(|(motion, (from, to))| {
                let pose = world.pose(system, from, to).ok()?;
                motion.project(&pose).first().copied()
            })
            .collect()
    }

    /// The number of joint variables.
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// `base_from_tip` for joint values `q` (one per joint, base to tip).
    pub fn forward(&self, q: &[f64]) -> Pose {
        self.forward_from(Pose::identity(), 0, 0, q, None, None)
    }

    /// The chain's product continued from `pose` (the product of the links before link
    /// `first_link`, whose first joint is joint `first_joint`), with joint `first_joint`
    /// at `first_value` instead of its entry in `q` when given. Continuing from a stored
    /// prefix does the same multiplications in the same order as [`ArmChain::forward`], so
    /// the result is the same to the bit. When `prefixes` is given, it receives for each
    /// joint met the product before it and its link index (to continue from there).
    fn forward_from(
        &self,
        mut pose: Pose,
        first_link: usize,
        first_joint: usize,
        q: &[f64],
        first_value: Option<f64>,
        mut prefixes: Option<&mut Vec<(Pose, usize)>>,
    ) -> Pose {
        let mut i = first_joint;
        for (index, link) in self.links.iter().enumerate().skip(first_link) {
            match link {
                Link::Fixed(t) => pose *= t,
                Link::Joint {
                    motion, forward, ..
                } => {
                    if let Some(prefixes) = prefixes.as_deref_mut() {
                        prefixes.push((pose, index));
                    }
                    let value = match first_value {
                        Some(v) if i == first_joint => v,
                        _ => q.get(i).copied().unwrap_or(0.0),
                    };
                    i += 1;
                    let t = motion.transform(&[value]);
                    pose *= if *forward { t } else { t.inverse() };
                }
            }
        }
        pose
    }

    /// Joint values that put the tip at `target_in_base` with its z axis (approach) and y
    /// axis (finger closing direction) both horizontal, so that the fingers close around an
    /// upright pole; starts from `q0` and stays within `limits_rad` (lower, upper per joint;
    /// missing entries are unlimited).
    pub fn solve_side_grasp(
        &self,
        target_in_base: &Vector3<f64>,
        q0: &[f64],
        limits_rad: &[(f64, f64)],
    ) -> Vec<f64> {
        let limit = |j: usize, v: f64| limits_rad.get(j).map_or(v, |(lo, hi)| v.clamp(*lo, *hi));
        let residual = |tip: &Pose| -> SVector<f64, 5> {
            let p = tip.translation.vector - target_in_base;
            let z = tip.rotation * Vector3::z();
            let y = tip.rotation * Vector3::y();
            // Weight orientation less than position (0.1 rad ~ 1 cm).
            SVector::<f64, 5>::new(p.x, p.y, p.z, 0.1 * z.z, 0.1 * y.z)
        };
        let n = self.joints;
        let mut q: Vec<f64> = (0..n)
            .map(|i| limit(i, q0.get(i).copied().unwrap_or(0.0)))
            .collect();
        let mut prefixes = Vec::with_capacity(n);
        for _ in 0..30 {
            prefixes.clear();
            let tip = self.forward_from(Pose::identity(), 0, 0, &q, None, Some(&mut prefixes));
            let r = residual(&tip);
            if r.norm() < 1e-5 {
                break;
            }
            // The numerical Jacobian: each column re-evaluates the chain from the product
            // of the links before its joint.
            let mut jacobian = DMatrix::zeros(r.len(), n);
            for (j, (prefix, link)) in prefixes.iter().enumerate().take(n) {
                let value = q.get(j).copied().unwrap_or(0.0) + 1e-6;
                let tip = self.forward_from(*prefix, *link, j, &q, Some(value), None);
                jacobian.set_column(j, &((residual(&tip) - r) / 1e-6));
            }
            let r = DVector::from_column_slice(r.as_slice());
            let damping = 1e-4;
            let jt = jacobian.transpose();
            let lhs = &jt * &jacobian + DMatrix::identity(n, n) * damping;
            let Some(step) = lhs.cholesky().map(|c| c.solve(&(jt * &r))) else {
                break;
            };
            for j in 0..n {
                q[j] = limit(j, q[j] - step[j].clamp(-0.3, 0.3));
            }
        }
        q
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn arm_model() -> Model {
        let text = r#"
[model]
frames = ["base", "j1", "j2", "j3", "j4", "tip"]
[[model.relations]]
kind = "dynamic"
from = "base"
to = "j1"
motion = "revolute"
origin = { translation = [0.167, 0.0, 0.245] }
axis = [0.0, 0.0, 1.0]
[[model.relations]]
kind = "dynamic"
from = "j1"
to = "j2"
motion = "revolute"
origin = { translation = [0.033, 0.0, 0.075] }
axis = [0.0, 1.0, 0.0]
[[model.relations]]
kind = "dynamic"
from = "j2"
to = "j3"
motion = "revolute"
origin = { translation = [0.0, 0.0, 0.155] }
axis = [0.0, 1.0, 0.0]
[[model.relations]]
kind = "dynamic"
from = "j3"
to = "j4"
motion = "revolute"
origin = { translation = [0.0, 0.0, 0.135] }
axis = [0.0, 1.0, 0.0]
[[model.relations]]
kind = "dynamic"
from = "j4"
to = "tip"
motion = "revolute"
origin = { translation = [0.0, 0.0, 0.211] }
axis = [0.0, 0.0, 1.0]
"#;
        worldmodel::parse_model(text, "arm.toml").unwrap()
    }

    #[test]
    fn forward_kinematics_of_the_upright_arm_is_the_sum_of_offsets() {
        let chain = ArmChain::from_model(&arm_model(), "base", "tip").unwrap();
        assert_eq!(chain.joints(), 5);
        let tip = chain.forward(&[0.0; 5]);
        // Hand sum: x 0.167 + 0.033, z 0.245 + 0.075 + 0.155 + 0.135 + 0.211.
        assert!((tip.translation.vector - Vector3::new(0.2, 0.0, 0.821)).norm() < 1e-12);
        // Shoulder pitched 90°: everything after joint 2 lies along +x at joint-2 height.
        let tip = chain.forward(&[0.0, std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0]);
        assert!((tip.translation.vector - Vector3::new(0.2 + 0.501, 0.0, 0.32)).norm() < 1e-12);
    }

    #[test]
    fn side_grasp_reaches_a_point_to_the_left_with_horizontal_fingers() {
        let chain = ArmChain::from_model(&arm_model(), "base", "tip").unwrap();
        let target = Vector3::new(0.25, 0.35, 0.30);
        let q = chain.solve_side_grasp(&target, &[1.5, 0.8, 0.8, 0.0, 0.0], &[(-2.9, 2.9); 5]);
        let tip = chain.forward(&q);
        assert!(
            (tip.translation.vector - target).norm() < 1e-3,
            "{:?}",
            tip.translation.vector
        );
        assert!((tip.rotation * Vector3::z()).z.abs() < 1e-2);
        assert!((tip.rotation * Vector3::y()).z.abs() < 1e-2);
    }
}
