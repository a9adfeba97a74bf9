//! The youBot model (shared by all robots) and the per-robot instance entries.

use serde::Deserialize;

use super::pose::PoseConfig;
use super::sensor::{ArmEncoderConfig, CompassConfig, LaserConfig, OdometryConfig};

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
}

/// One robot instance: its system id, its frame names, where it starts, and its sensors.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// System id (owner of the sensors, receiver of data), e.g. `youbot_a`.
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
