//! Ground truth: the pose and twist in Origin of every frame the configuration names.

use std::collections::BTreeMap;

use nalgebra::Vector3;
use rapier3d::prelude::{PhysicsWorld, RigidBodyHandle};
use worldmodel::{Pose, Twist};

use crate::SimConfig;
use crate::baton::Baton;
use crate::convert::{pose_to_na, vector_from_na, vector_to_na};
use crate::youbot::arm::ARM_JOINT_COUNT;
use crate::youbot::{Robot, YoubotModel};

/// What a frame name refers to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum FrameRef {
    /// Fixed in Origin (Origin itself, Tracking Origin, start positions, senders).
    Fixed(Pose),
    /// Base of robot `i`.
    Base(usize),
    /// Vicon marker of robot `i`.
    Marker(usize),
    /// Laser of robot `i`.
    Laser(usize),
    /// Arm joint frame `j` of robot `i`.
    Joint(usize, usize),
    /// Gripper of robot `i`.
    Gripper(usize),
    /// The baton.
    Baton,
}

/// Frame names → what they refer to.
#[derive(Clone, Debug, Default)]
pub(crate) struct FrameTable {
    pub(crate) by_name: BTreeMap<String, FrameRef>,
}

impl FrameTable {
    pub(crate) fn from_config(c: &SimConfig) -> Self {
        let mut t = BTreeMap::new();
        t.insert(c.frames.origin.clone(), FrameRef::Fixed(Pose::identity()));
        t.insert(
            c.frames.tracking_origin.clone(),
            FrameRef::Fixed(c.frames.tracking_origin_in_origin.to_pose()),
        );
        t.insert(c.baton.frame.clone(), FrameRef::Baton);
        for (i, r) in c.robots.iter().enumerate() {
            let f = &r.frames;
            t.insert(
                f.start.clone(),
                FrameRef::Fixed(r.start_in_origin.to_pose()),
            );
            t.insert(f.base.clone(), FrameRef::Base(i));
            t.insert(f.marker.clone(), FrameRef::Marker(i));
            t.insert(f.laser.clone(), FrameRef::Laser(i));
            t.insert(f.gripper.clone(), FrameRef::Gripper(i));
            for (j, name) in f.arm_links.iter().enumerate().take(ARM_JOINT_COUNT) {
                t.insert(name.clone(), FrameRef::Joint(i, j));
            }
        }
        for r in &c.ranging {
            for s in &r.senders {
                let p = Pose::translation(s.xyz[0], s.xyz[1], s.xyz[2]);
                t.insert(s.frame.clone(), FrameRef::Fixed(p));
            }
        }
        Self { by_name: t }
    }

    pub(crate) fn get(&self, name: &str) -> Option<FrameRef> {
        self.by_name.get(name).copied()
    }
}

/// A read-only view of the simulation state for ground truth and sensors.
pub(crate) struct TruthView<'a> {
    pub(crate) physics: &'a PhysicsWorld,
    pub(crate) robots: &'a [Robot],
    pub(crate) model: &'a YoubotModel,
    pub(crate) frames: &'a FrameTable,
    pub(crate) baton: &'a Baton,
}

impl TruthView<'_> {
    fn body_pose(&self, h: RigidBodyHandle) -> Option<Pose> {
        self.physics.bodies.get(h).map(|b| pose_to_na(b.position()))
    }

    /// Twist (in Origin) of a point `p_in_origin` fixed to body `h`.
    fn body_twist_at(&self, h: RigidBodyHandle, p_in_origin: &Vector3<f64>) -> Option<Twist> {
        self.physics.bodies.get(h).map(|b| {
            Twist::new(
                vector_to_na(b.velocity_at_point(vector_from_na(p_in_origin))),
                vector_to_na(b.angvel()),
            )
        })
    }

    pub(crate) fn origin_from_base(&self, robot: usize) -> Option<Pose> {
        self.body_pose(self.robots.get(robot)?.base_body)
    }

    /// Pose in Origin of a frame.
    pub(crate) fn pose_of(&self, f: FrameRef) -> Option<Pose> {
        match f {
            FrameRef::Fixed(p) => Some(p),
            FrameRef::Base(i) => self.origin_from_base(i),
            FrameRef::Marker(i) => Some(self.origin_from_base(i)? * self.model.base_from_marker),
            FrameRef::Laser(i) => Some(self.origin_from_base(i)? * self.model.base_from_laser),
            FrameRef::Joint(i, j) => {
                let r = self.robots.get(i)?;
                let joints = self.model.arm.base_from_joints(&r.arm.angles_rad);
                Some(r.origin_from_base_placed * *joints.get(j)?)
            }
            FrameRef::Gripper(i) => self.body_pose(self.robots.get(i)?.palm_body),
            FrameRef::Baton => self.body_pose(self.baton.body),
        }
    }

    /// Twist (in Origin) of a point `p_in_origin` moved by robot `i`'s base and its arm
    /// joints `0..=last_joint`: the base's rigid-body twist plus each joint's rate about its
    /// axis (axes and origins from the base pose the arm was placed from).
    fn arm_twist(&self, i: usize, last_joint: usize, p_in_origin: &Vector3<f64>) -> Option<Twist> {
        let r = self.robots.get(i)?;
        let base = r.origin_from_base_placed;
        let mut twist = self.body_twist_at(r.base_body, p_in_origin)?;
        let axes = self.model.arm.axes_in_base(&r.arm.angles_rad);
        for (k, (axis, origin)) in axes.iter().enumerate().take(last_joint + 1) {
            let w = base.rotation * axis * r.arm.rates_radps[k];
            let lever = p_in_origin - (base * nalgebra::Point3::from(*origin)).coords;
            twist.angular += w;
            twist.linear += w.cross(&lever);
        }
        Some(twist)
    }

    /// Twist of a frame relative to Origin, expressed in Origin, at the frame's origin.
    pub(crate) fn twist_of(&self, f: FrameRef) -> Option<Twist> {
        let at = |h: RigidBodyHandle| {
            let p = self.pose_of(f)?.translation.vector;
            self.body_twist_at(h, &p)
        };
        match f {
            FrameRef::Fixed(_) => Some(Twist::zero()),
            FrameRef::Base(i) | FrameRef::Marker(i) | FrameRef::Laser(i) => {
                at(self.robots.get(i)?.base_body)
            }
            FrameRef::Baton => at(self.baton.body),
            FrameRef::Joint(i, j) => self.arm_twist(i, j, &self.pose_of(f)?.translation.vector),
            FrameRef::Gripper(i) => {
                let p = self.pose_of(f)?.translation.vector;
                self.arm_twist(i, ARM_JOINT_COUNT - 1, &p)
            }
        }
    }
}
