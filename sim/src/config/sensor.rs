//! Sensor entries of a scenario file.

use serde::Deserialize;

use super::timing::TimingConfig;

/// Wheel encoders and the odometry integrated from them (`[sim.robots.odometry]`).
///
/// The encoders read the actual motor angles plus white noise `angle_noise_rad` at every
/// physics step; odometry turns the reading deltas into wheel travel with an effective
/// radius `r · (1 + radius_error[i])` and integrates the mecanum forward kinematics into
/// the planar pose of the base in its start position, published at `timing.rate_hz` as
/// [`worldmodel::Measurement::Pose`].
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OdometryConfig {
    /// Sensor id, e.g. `odometry_a`.
    pub sensor: String,
    /// Publication rate and delivery.
    pub timing: TimingConfig,
    /// Std dev of each encoder reading, rad.
    pub angle_noise_rad: f64,
    /// Relative error of the effective wheel radius that odometry assumes, per wheel
    /// (front-left, front-right, rear-left, rear-right); makes odometry drift.
    #[serde(default)]
    pub radius_error: [f64; 4],
}

/// A 2-D laser scanner (Hokuyo URG-04LX class) casting rays in the x-y plane of its frame
/// (`[sim.robots.laser]`). Ray `i` points at angle `-fov_rad/2 + i·step_rad` about z,
/// 0 = straight ahead (x of the sensor frame).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaserConfig {
    /// Sensor id, e.g. `laser_a`.
    pub sensor: String,
    /// Scan rate and delivery.
    pub timing: TimingConfig,
    /// Field of view, rad (URG-04LX: 240° = 4.18879).
    pub fov_rad: f64,
    /// Angle between rays, rad (URG-04LX: 0.36° = 0.00628319).
    pub step_rad: f64,
    /// Shortest range reported, m.
    pub min_range_m: f64,
    /// Longest range reported, m.
    pub max_range_m: f64,
    /// Std dev of the range noise, m.
    pub range_noise_m: f64,
}

/// Encoders of the arm joints (`[sim.robots.arm_encoders]`): one sensor id per joint, each
/// reading [`worldmodel::Measurement::State`]`(vec![angle])`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmEncoderConfig {
    /// One sensor id per joint, joint 1 first.
    pub sensors: Vec<String>,
    /// Rate and delivery.
    pub timing: TimingConfig,
    /// Std dev of each reading, rad.
    pub noise_rad: f64,
    /// Other systems that receive the same readings, with the same delay (a team sharing
    /// its joint states, as ROS broadcasts `/joint_states`); default: none.
    #[serde(default)]
    pub shared_with: Vec<String>,
}

/// The gripper encoder (`[sim.robots.gripper_encoder]`): the position of each finger, its
/// pad's distance from the grasp point along ±y of the gripper frame (finger 1 on +y,
/// finger 2 on −y), each as [`worldmodel::Measurement::State`]`(vec![metres])`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperEncoderConfig {
    /// One sensor id per finger, the +y finger first.
    pub sensors: Vec<String>,
    /// Rate and delivery.
    pub timing: TimingConfig,
    /// Std dev of each reading, m.
    pub noise_m: f64,
}

/// A compass: the yaw of the base relative to Origin ([`worldmodel::Measurement::Yaw`]).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompassConfig {
    /// Sensor id, e.g. `compass_a`.
    pub sensor: String,
    /// Rate and delivery.
    pub timing: TimingConfig,
    /// Std dev, rad.
    pub noise_rad: f64,
}

/// The Vicon motion-capture system (`[sim.vicon]`): the pose of each tracked marker in the
/// Tracking Origin frame, sent to every receiving system over "WiFi".
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViconConfig {
    /// Rate and delivery (latency and jitter drawn per receiver).
    pub timing: TimingConfig,
    /// Std dev of each position component, m.
    pub position_noise_m: f64,
    /// Std dev of each small-angle rotation component, rad.
    pub rotation_noise_rad: f64,
    /// Systems that receive the samples.
    pub receivers: Vec<String>,
    /// The tracked markers.
    pub markers: Vec<ViconMarkerConfig>,
}

/// One marker tracked by Vicon.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViconMarkerConfig {
    /// Sensor id of this marker's observations, e.g. `vicon_a`.
    pub sensor: String,
    /// The marker frame, e.g. `Marker A`.
    pub frame: String,
}

/// Radio ranging (`[[sim.ranging]]`): distances from a frame of one robot to fixed senders.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangingConfig {
    /// System that owns the receiver and gets the data.
    pub system: String,
    /// The frame whose origin is ranged (a frame of that robot, e.g. its base).
    pub frame: String,
    /// Rate and delivery.
    pub timing: TimingConfig,
    /// Std dev of each distance, m.
    pub noise_m: f64,
    /// The senders.
    pub senders: Vec<SenderConfig>,
}

/// A fixed radio sender; its frame gets ground truth too.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SenderConfig {
    /// Sensor id of the distances to this sender ([`worldmodel::Measurement::Distance`]).
    pub sensor: String,
    /// Frame name of the sender, e.g. `Sender 1`.
    pub frame: String,
    /// Position in Origin, m.
    pub xyz: [f64; 3],
}
