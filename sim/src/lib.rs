#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod baton;
mod config;
mod convert;
mod error;
mod output;
mod sensor;
mod world;
mod youbot;

pub use config::{
    ArmConfig, ArmEncoderConfig, BaseConfig, BatonConfig, CompassConfig, FramesConfig,
    GripperConfig, GripperEncoderConfig, GroundConfig, JointConfig, LaserConfig, OdometryConfig,
    PoleDetectionConfig, PoseConfig, RangingConfig, RobotConfig, RobotFrames, SenderConfig,
    SimConfig, TimingConfig, ViconConfig, ViconMarkerConfig, WheelConfig, YoubotConfig,
};
pub use error::{Error, Result};
pub use output::{Delivery, StepOutput};
pub use world::World;
/// The scan value and the pole detection live in `worldmodel` (an application's processing
/// step, the same on real scans); re-exported for the simulation's users.
pub use worldmodel::{LaserScan, detect_pole};
pub use youbot::arm::{ARM_JOINT_COUNT, ArmModel};
pub use youbot::mecanum::Mecanum;
