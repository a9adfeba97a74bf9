//! ROS 2 bags (MCAP, `ros2` profile, CDR-encoded messages) in and out (paper §7 on real
//! robot data): a bag read into the rows of a [`crate::SensorLog`], so `replay` and
//! `calibrate` take it the way they take a CSV log (`--bag`, `--map`); a run's sensor log
//! written as a bag (`--record-bag`); each view's estimates as TF (`--out-mcap`).
//!
//! Times: a row's time is the MCAP log time (the arrival), a sample's stamp the message's
//! `header.stamp`, both to the nanosecond. A bag written here also carries the exact `f64`
//! times of every message in an attachment ([`EXACT_TIMES_ATTACHMENT`]: per message in file
//! order arrival, stamp as little-endian `f64` and a batch flag byte), taken only when each
//! agrees with its message's log time to the nanosecond, so a recorded run replays bit for
//! bit; any other reader sees ordinary messages.

mod args;
mod convert;
mod map;
mod msgs;
mod read;
mod write;

pub use args::{BagReadArgs, BagRecordArgs, BagWriteArgs};
pub use convert::{pose_covariance_to_model, pose_covariance_to_ros};
pub use map::{BagMap, PoleMap, TopicMap};
pub use msgs::MsgType;
pub use read::{BagError, BagErrorKind, BagErrors, BagLog, parse_bag, read_bag, read_bag_lenient};
pub use write::{BagWriter, covariance_topic, sensor_topic, write_estimates_bag, write_log_bag};

/// The topic of the ground truth (`tf2_msgs/TFMessage`, `from → to` as parent → child).
pub const TRUTH_TOPIC: &str = "/truth/tf";
/// The topic of the application's topology changes (`std_msgs/String`, a log row's fields
/// after its time: `remove,FROM,TO` or `add,FROM,TO,...`).
pub const CHANGES_TOPIC: &str = "/model/changes";
/// The attachment with the exact times of a bag written here.
pub const EXACT_TIMES_ATTACHMENT: &str = "scenarios/exact_times";
