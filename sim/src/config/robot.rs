//! The youBot model (shared by all robots) and the per-robot instance entries.

use serde::Deserialize;

use super::pose::PoseConfig;
use super::sensor::{
    ArmEncoderConfig, CompassConfig, GripperEncoderConfig, LaserConfig, OdometryConfig,
};

/// The KUKA youBot model: base, mecanum wheels, arm, gripper and sensor mounts.
/// `[sim.youbot]`; every robot in `[[sim.robots]]` is built from it.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YoubotConfig {
    /// Chassis. `[sim.youbot.base]`.
    pub base: BaseConfig,
    /// Mecanum wheels and their motors. `[sim.youbot.wheels]`.
    pub wheels: WheelConfig,
    /// The 5-joint arm. `[sim.youbot.arm]`.
    pub arm: ArmConfig,
    /// The two-finger gripper. `[sim.youbot.gripper]`.
    pub gripper: GripperConfig,
    /// Pose of the Vicon marker in the base frame.
    pub marker_in_base: PoseConfig,
    /// Pose of the laser scanner (its "Sensor" frame) in the base frame; the scan plane is
    /// the x-y plane of this frame.
    pub laser_in_base: PoseConfig,
}

/// The chassis: a box from `clearance_m` to `clearance_m + height_m` above the floor.
///
/// Base frame: origin at the centre of the footprint at floor level, x forward, z up. The
/// body's z translation, roll and pitch are locked (it moves in the floor plane); the wheels
/// move it by traction forces (see [`WheelConfig`]).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaseConfig {
    /// Length along x, m (youBot: 0.58).
    pub length_m: f64,
    /// Width along y, m (youBot: 0.38).
    pub width_m: f64,
    /// Height of the chassis collider (wheels included), m.
    pub height_m: f64,
    /// Gap between the floor and the bottom of the collider, m (the base is held in the
    /// floor plane by locked axes, so it needs no floor contact).
    pub clearance_m: f64,
    /// Mass, kg (youBot: about 20).
    pub mass_kg: f64,
    /// Commanded linear speeds are clamped to this, m/s (youBot: about 0.8).
    pub max_speed_mps: f64,
    /// Commanded yaw rate is clamped to this, rad/s.
    pub max_yaw_rate_radps: f64,
}

/// Mecanum wheels in the order front-left, front-right, rear-left, rear-right, at
/// `(±half_wheelbase_m, ±half_track_m)` in the base frame, rollers at 45° (youBot "X"
/// layout).
///
/// Each wheel pushes the base at its floor contact point along its roller-normal direction
/// `n` with `F = clamp(traction_gain_nspm · (ω r / √2 − n·v_contact), ±friction · m g / 4)`,
/// so slip arises physically when the motors accelerate faster than traction allows.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelConfig {
    /// Wheel radius, m (youBot: 0.05).
    pub radius_m: f64,
    /// Distance of the wheel axes from the base centre along x, m (youBot: 0.228).
    pub half_wheelbase_m: f64,
    /// Distance of the wheels from the base centre along y, m (youBot: 0.158).
    pub half_track_m: f64,
    /// Motor speed limit, rad/s.
    pub max_speed_radps: f64,
    /// Motor acceleration limit, rad/s².
    pub max_accel_radps2: f64,
    /// Traction stiffness: force per unit of slip velocity, N/(m/s).
    pub traction_gain_nspm: f64,
    /// Coulomb friction coefficient wheel–floor (caps the traction force).
    pub friction: f64,
}

/// The arm: a serial chain of revolute joints placed URDF-style, driven as ideal position
/// servos with rate limits (kinematic bodies placed by forward kinematics every step).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// Pose of the arm base (the frame joint 1's origin is given in) in the base frame.
    pub base_in_base: PoseConfig,
    /// The joints from the base to the wrist (exactly 5).
    pub joints: Vec<JointConfig>,
    /// Pose of the gripper frame (the grasp point between the fingertips; z = approach
    /// direction, fingers slide along ±y) in the last joint's frame.
    pub gripper_in_last: PoseConfig,
    /// Radius of the capsule collider of each link, m (youBot links are about 0.06–0.07 m
    /// wide: 0.03). Link `i` runs from joint `i`'s origin to joint `i+1`'s; the last one to
    /// the back of the palm. Links touch only the baton (never their own base or arm).
    /// Absent: the links have no colliders.
    #[serde(default)]
    pub link_radius_m: Option<f64>,
}

/// One revolute joint: frame `i` = frame `i−1` · `origin` · rotation(`axis`, angle).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointConfig {
    /// Joint origin in the previous joint's frame (or in the arm base frame for joint 1).
    pub origin: PoseConfig,
    /// Rotation axis in the joint frame (normalised on use; must not be zero).
    pub axis: [f64; 3],
    /// Lower angle limit, rad.
    pub lower_rad: f64,
    /// Upper angle limit, rad.
    pub upper_rad: f64,
    /// Rate limit of the position servo, rad/s.
    pub max_rate_radps: f64,
    /// Acceleration limit of the position servo, rad/s² (absent: the rate jumps to its
    /// new value within one step, an ideal servo).
    #[serde(default)]
    pub max_accel_radps2: Option<f64>,
}

/// Two prismatic fingers, kinematic and position-driven, with box colliders whose inner
/// faces are at `y = ±width/2` in the gripper frame.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperConfig {
    /// Stroke of each finger, m (youBot: up to 0.02); the opening ranges over
    /// `[0, 2·stroke_m]`.
    pub stroke_m: f64,
    /// Finger speed limit, m/s.
    pub max_rate_mps: f64,
    /// Half extents of each finger box (x, y, z in the gripper frame), m.
    pub finger_half_extents_m: [f64; 3],
    /// z of the finger box centres in the gripper frame, m.
    #[serde(default)]
    pub finger_centre_z_m: f64,
    /// Friction coefficient of the finger pads.
    pub friction: f64,
    /// A finger "touches" when a contact point is closer than this, m.
    pub contact_distance_m: f64,
    /// Force with which each finger presses on a grasped object, N (the youBot gripper's
    /// finger force: about 10 N). With `grip_friction` it bounds the grasp: see
    /// [`GripperConfig::friction_limit_n`]. Absent: the grasp is rigid (it never slips).
    #[serde(default)]
    pub grip_force_n: Option<f64>,
    /// Coulomb friction coefficient μ between the finger pads and the grasped object
    /// (rubber-coated pads on a plastic or aluminium pole: 0.5–1.0; silicone Fin Ray pads,
    /// the shipped files: 1.0). Absent: the grasp is
    /// rigid (it never slips).
    #[serde(default)]
    pub grip_friction: Option<f64>,
    /// Normal stiffness of the two finger pads together, N/m: how far a push along the
    /// fingers' axis (gripper ±y) moves a held object against them (the paper's robots
    /// carry bionic soft Fin Ray fingers, a few hundred to a few thousand N/m). The grasp
    /// joint is then a critically damped spring along ±y instead of rigid there. Absent:
    /// rigid along ±y too.
    #[serde(default)]
    pub pad_stiffness_npm: Option<f64>,
    /// Half extents of the palm box (x, y, z in the gripper frame), m; it sits right behind
    /// the fingers (its front face at the back of the finger boxes). Absent: no palm
    /// collider.
    #[serde(default)]
    pub palm_half_extents_m: Option<[f64; 3]>,
}

impl GripperConfig {
    /// Largest force, N, the grasp transmits in the plane of the finger pads (gripper x–z):
    /// two pads, each pressing with `grip_force_n`, each with friction `grip_friction`:
    /// `2 · μ · F`. Beyond it the object slips free. (Along the fingers' normal, ±y, a
    /// pad pushes the object directly; that direction is not friction-limited.) `None`
    /// unless both `grip_force_n` and `grip_friction` are given: a rigid grasp.
    pub fn friction_limit_n(&self) -> Option<f64> {
        Some(2.0 * self.grip_friction? * self.grip_force_n?)
    }
}

/// One robot instance: its name, the system its sensors deliver to, its frame names, where
/// it starts, and its sensors.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// The robot's own name, unique among the robots, e.g. `youbot_a`
    /// ([`crate::World::robot_index`]). Absent: the system id.
    #[serde(default)]
    pub name: Option<String>,
    /// System id that receives this robot's sensor data, e.g. `youbot_a`. Several robots
    /// may deliver to one system (paper §6.1: one system for both youBots).
    pub system: String,
    /// Pose of the start position (and of the base at t = 0) in Origin.
    pub start_in_origin: PoseConfig,
    /// Frame names this robot gives ground truth for.
    pub frames: RobotFrames,
    /// Initial arm angles, rad (default all zero: arm straight up).
    #[serde(default)]
    pub initial_arm_rad: [f64; 5],
    /// Initial gripper opening, m (default: fully open).
    #[serde(default)]
    pub initial_gripper_m: Option<f64>,
    /// Wheel encoders → odometry.
    #[serde(default)]
    pub odometry: Option<OdometryConfig>,
    /// Laser scanner.
    #[serde(default)]
    pub laser: Option<LaserConfig>,
    /// Arm joint encoders.
    #[serde(default)]
    pub arm_encoders: Option<ArmEncoderConfig>,
    /// Compass (yaw of the base relative to Origin).
    #[serde(default)]
    pub compass: Option<CompassConfig>,
    /// Gripper encoder (finger positions).
    #[serde(default)]
    pub gripper_encoder: Option<GripperEncoderConfig>,
}

impl RobotConfig {
    /// The robot's name: `name`, else its system id.
    pub fn robot_name(&self) -> &str {
        self.name.as_deref().unwrap_or(&self.system)
    }
}

/// The world-model frame names of one robot.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotFrames {
    /// The base, e.g. `youBot A`.
    pub base: String,
    /// Its start position (fixed in Origin), e.g. `Start Position A`.
    pub start: String,
    /// The Vicon marker on the base, e.g. `Marker A`.
    pub marker: String,
    /// The laser scanner, e.g. `Sensor A`.
    pub laser: String,
    /// The grasp point of the gripper, e.g. `Gripper A`.
    pub gripper: String,
    /// The joint frames 1..5 of the arm.
    pub arm_links: Vec<String>,
}
