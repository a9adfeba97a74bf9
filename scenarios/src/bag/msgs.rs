//! The ROS 2 messages a bag carries, as hand-written serde structs in CDR field order, and
//! their `ros2msg` schema texts (embedded in the bags written here).

use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeTuple as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// `builtin_interfaces/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// Seconds as `f64` (`ns / 1e9`, the conversion of an MCAP log time too).
    pub fn secs(self) -> f64 {
        let ns = i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec);
        #[allow(clippy::cast_precision_loss)] // < 2^53 ns = 104 days: exact
        let ns = ns as f64;
        ns / 1e9
    }

    /// The time nearest to `secs`, to the nanosecond (`None` outside int32 seconds).
    pub fn from_secs(secs: f64) -> Option<Self> {
        let ns = nanos(secs)?;
        let sec = i32::try_from(ns.div_euclid(1_000_000_000)).ok()?;
        let nanosec = u32::try_from(ns.rem_euclid(1_000_000_000)).ok()?;
        Some(Self { sec, nanosec })
    }
}

/// `secs` in whole nanoseconds (`None` when not finite or beyond ±2^62 ns).
pub fn nanos(secs: f64) -> Option<i64> {
    let ns = (secs * 1e9).round();
    #[allow(clippy::cast_possible_truncation)] // range checked
    (ns.is_finite() && ns.abs() < 4.6e18).then_some(ns as i64)
}

/// `std_msgs/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The measurement time.
    pub stamp: Time,
    /// The frame the data are in.
    pub frame_id: String,
}

/// `geometry_msgs/Point` and `geometry_msgs/Vector3` (the same layout).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/Pose` and `geometry_msgs/Transform` (the same layout).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseMsg {
    /// Position (translation).
    pub position: Vector3,
    /// Orientation (rotation).
    pub orientation: Quaternion,
}

/// A fixed array `float64[N]` (serde's arrays stop at 32).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct F64Array<const N: usize>(pub [f64; N]);

impl<const N: usize> Default for F64Array<N> {
    fn default() -> Self {
        Self([0.0; N])
    }
}

impl<const N: usize> Serialize for F64Array<N> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(N)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de, const N: usize> Deserialize<'de> for F64Array<N> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V<const N: usize>;
        impl<'de, const N: usize> Visitor<'de> for V<N> {
            type Value = F64Array<N>;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "float64[{N}]")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut out = [0.0; N];
                for (i, v) in out.iter_mut().enumerate() {
                    *v = seq
                        .next_element()?
                        .ok_or_else(|| de::Error::invalid_length(i, &self))?;
                }
                Ok(F64Array(out))
            }
        }
        d.deserialize_tuple(N, V::<N>)
    }
}

/// `geometry_msgs/PoseWithCovariance`: the covariance row-major over x, y, z and the
/// rotations about the fixed X, Y, Z axes (of the header's frame).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: PoseMsg,
    /// Its covariance.
    pub covariance: F64Array<36>,
}

/// `geometry_msgs/TwistWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// Linear velocity.
    pub linear: Vector3,
    /// Angular velocity.
    pub angular: Vector3,
    /// Its covariance.
    pub covariance: F64Array<36>,
}

/// `nav_msgs/Odometry`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame.
    pub header: Header,
    /// The frame whose pose is given (and in which the twist is).
    pub child_frame_id: String,
    /// `frame_id_from_child_frame_id`.
    pub pose: PoseWithCovariance,
    /// The twist (not used).
    pub twist: TwistWithCovariance,
}

/// `geometry_msgs/PoseStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: PoseMsg,
}

/// `geometry_msgs/PoseWithCovarianceStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovarianceStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose and its covariance.
    pub pose: PoseWithCovariance,
}

/// `geometry_msgs/PointStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PointStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The point.
    pub point: Vector3,
}

/// `geometry_msgs/TransformStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// `frame_id_from_child_frame_id` (translation, rotation).
    pub transform: PoseMsg,
}

/// `tf2_msgs/TFMessage`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

/// `sensor_msgs/JointState`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions, rad or m.
    pub position: Vec<f64>,
    /// Velocities (not used).
    pub velocity: Vec<f64>,
    /// Efforts (not used).
    pub effort: Vec<f64>,
}

/// `sensor_msgs/Imu`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Imu {
    /// Stamp and frame.
    pub header: Header,
    /// Orientation.
    pub orientation: Quaternion,
    /// Row-major about the fixed X, Y, Z axes; element 0 = −1: no orientation.
    pub orientation_covariance: F64Array<9>,
    /// Not used.
    pub angular_velocity: Vector3,
    /// Not used.
    pub angular_velocity_covariance: F64Array<9>,
    /// Not used.
    pub linear_acceleration: Vector3,
    /// Not used.
    pub linear_acceleration_covariance: F64Array<9>,
}

/// `sensor_msgs/LaserScan`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LaserScanMsg {
    /// Stamp (of the first ray) and the scanner's frame.
    pub header: Header,
    /// Angle of the first ray, rad.
    pub angle_min: f32,
    /// Angle of the last ray, rad.
    pub angle_max: f32,
    /// Between rays, rad.
    pub angle_increment: f32,
    /// Between measurements, s.
    pub time_increment: f32,
    /// Between scans, s.
    pub scan_time: f32,
    /// Minimum range, m.
    pub range_min: f32,
    /// Maximum range, m.
    pub range_max: f32,
    /// Ranges, m (outside `[range_min, range_max]`: no return).
    pub ranges: Vec<f32>,
    /// Intensities (not used).
    pub intensities: Vec<f32>,
}

/// `std_msgs/String`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

/// The message types read and written, by their ROS 2 name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MsgType {
    /// `nav_msgs/msg/Odometry`.
    Odometry,
    /// `geometry_msgs/msg/PoseStamped`.
    PoseStamped,
    /// `geometry_msgs/msg/PoseWithCovarianceStamped`.
    PoseWithCovarianceStamped,
    /// `geometry_msgs/msg/PointStamped`.
    PointStamped,
    /// `geometry_msgs/msg/TransformStamped`.
    TransformStamped,
    /// `tf2_msgs/msg/TFMessage`.
    TfMessage,
    /// `sensor_msgs/msg/JointState`.
    JointState,
    /// `sensor_msgs/msg/Imu`.
    Imu,
    /// `sensor_msgs/msg/LaserScan`.
    LaserScan,
    /// `std_msgs/msg/String`.
    String,
}

const TIME: &str = "int32 sec\nuint32 nanosec\n";
const HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const XYZ: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUAT: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
const POSE: &str = "Point position\nQuaternion orientation\n";
const POSE_COV: &str = "Pose pose\nfloat64[36] covariance\n";
const TWIST: &str = "Vector3  linear\nVector3  angular\n";
const TWIST_COV: &str = "Twist twist\nfloat64[36] covariance\n";
const TRANSFORM: &str = "Vector3 translation\nQuaternion rotation\n";
const TRANSFORM_STAMPED: &str =
    "std_msgs/Header header\nstring child_frame_id\nTransform transform\n";

impl MsgType {
    /// Every type.
    pub const ALL: [MsgType; 10] = [
        MsgType::Odometry,
        MsgType::PoseStamped,
        MsgType::PoseWithCovarianceStamped,
        MsgType::PointStamped,
        MsgType::TransformStamped,
        MsgType::TfMessage,
        MsgType::JointState,
        MsgType::Imu,
        MsgType::LaserScan,
        MsgType::String,
    ];

    /// The ROS 2 name, `package/msg/Type`.
    pub fn name(self) -> &'static str {
        match self {
            MsgType::Odometry => "nav_msgs/msg/Odometry",
            MsgType::PoseStamped => "geometry_msgs/msg/PoseStamped",
            MsgType::PoseWithCovarianceStamped => "geometry_msgs/msg/PoseWithCovarianceStamped",
            MsgType::PointStamped => "geometry_msgs/msg/PointStamped",
            MsgType::TransformStamped => "geometry_msgs/msg/TransformStamped",
            MsgType::TfMessage => "tf2_msgs/msg/TFMessage",
            MsgType::JointState => "sensor_msgs/msg/JointState",
            MsgType::Imu => "sensor_msgs/msg/Imu",
            MsgType::LaserScan => "sensor_msgs/msg/LaserScan",
            MsgType::String => "std_msgs/msg/String",
        }
    }

    /// The type of a schema name (`pkg/msg/Type` or `pkg/Type`).
    pub fn from_schema_name(name: &str) -> Option<Self> {
        let normal = name.replace("/msg/", "/");
        Self::ALL
            .into_iter()
            .find(|t| t.name().replace("/msg/", "/") == normal)
    }

    /// The `ros2msg` schema text: the definition, then each dependency after a line of `=`
    /// and `MSG: pkg/Type` (the layout `ros2 bag record` writes).
    pub fn schema(self) -> String {
        let (main, deps): (&str, Vec<(&str, &str)>) = match self {
            MsgType::Odometry => (
                "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
                vec![
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                    ("geometry_msgs/PoseWithCovariance", POSE_COV),
                    ("geometry_msgs/Pose", POSE),
                    ("geometry_msgs/Point", XYZ),
                    ("geometry_msgs/Quaternion", QUAT),
                    ("geometry_msgs/TwistWithCovariance", TWIST_COV),
                    ("geometry_msgs/Twist", TWIST),
                    ("geometry_msgs/Vector3", XYZ),
                ],
            ),
            MsgType::PoseStamped => (
                "std_msgs/Header header\nPose pose\n",
                vec![
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                    ("geometry_msgs/Pose", POSE),
                    ("geometry_msgs/Point", XYZ),
                    ("geometry_msgs/Quaternion", QUAT),
                ],
            ),
            MsgType::PoseWithCovarianceStamped => (
                "std_msgs/Header header\nPoseWithCovariance pose\n",
                vec![
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                    ("geometry_msgs/PoseWithCovariance", POSE_COV),
                    ("geometry_msgs/Pose", POSE),
                    ("geometry_msgs/Point", XYZ),
                    ("geometry_msgs/Quaternion", QUAT),
                ],
            ),
            MsgType::PointStamped => (
                "std_msgs/Header header\nPoint point\n",
                vec![
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                    ("geometry_msgs/Point", XYZ),
                ],
            ),
            MsgType::TransformStamped => (
                TRANSFORM_STAMPED,
                vec![
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                    ("geometry_msgs/Transform", TRANSFORM),
                    ("geometry_msgs/Vector3", XYZ),
                    ("geometry_msgs/Quaternion", QUAT),
                ],
            ),
            MsgType::TfMessage => (
                "geometry_msgs/TransformStamped[] transforms\n",
                vec![
                    ("geometry_msgs/TransformStamped", TRANSFORM_STAMPED),
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                    ("geometry_msgs/Transform", TRANSFORM),
                    ("geometry_msgs/Vector3", XYZ),
                    ("geometry_msgs/Quaternion", QUAT),
                ],
            ),
            MsgType::JointState => (
                "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
                vec![
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                ],
            ),
            MsgType::Imu => (
                "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n",
                vec![
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                    ("geometry_msgs/Quaternion", QUAT),
                    ("geometry_msgs/Vector3", XYZ),
                ],
            ),
            MsgType::LaserScan => (
                "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\nfloat32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\nfloat32[] ranges\nfloat32[] intensities\n",
                vec![
                    ("std_msgs/Header", HEADER),
                    ("builtin_interfaces/Time", TIME),
                ],
            ),
            MsgType::String => ("string data\n", vec![]),
        };
        let mut text = main.to_string();
        for (name, body) in deps {
            text.push_str(&"=".repeat(80));
            text.push_str(&format!("\nMSG: {name}\n{body}"));
        }
        text
    }
}

/// A CDR (little-endian, `ros2` profile) encoding of `value`.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, cdr::Error> {
    cdr::serialize::<_, _, cdr::CdrLe>(value, cdr::Infinite)
}

/// Decodes a CDR message (either byte order, as its encapsulation header says).
pub fn decode<T: for<'de> Deserialize<'de>>(data: &[u8]) -> Result<T, cdr::Error> {
    cdr::deserialize_from::<_, T, _>(data, cdr::Bounded(data.len() as u64 + 8))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    #[test]
    fn a_pose_stamped_has_the_ros2_byte_layout() {
        // By hand: encapsulation 00 01 00 00; sec (4) nanosec (4); frame_id: length 4
        // incl. NUL, "map\0"; padding to 8 (offset 16 after the header is already aligned);
        // 7 float64.
        let msg = PoseStamped {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "map".into(),
            },
            pose: PoseMsg {
                position: Vector3 {
                    x: 1.0,
                    y: 0.0,
                    z: 0.0,
                },
                orientation: Quaternion::default(),
            },
        };
        let bytes = encode(&msg).unwrap();
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(&bytes[4..12], &[1, 0, 0, 0, 2, 0, 0, 0]);
        assert_eq!(&bytes[12..20], &[4, 0, 0, 0, b'm', b'a', b'p', 0]);
        assert_eq!(bytes.len(), 4 + 16 + 7 * 8);
        assert_eq!(&bytes[20..28], &1.0f64.to_le_bytes());
        let back: PoseStamped = decode(&bytes).unwrap();
        assert_eq!(back, msg);
    }

    #[test]
    fn time_converts_to_the_nanosecond() {
        let t = Time::from_secs(1.5e-9 + 3.0).unwrap();
        assert_eq!((t.sec, t.nanosec), (3, 2));
        assert_eq!(
            Time {
                sec: 0,
                nanosec: 2_500_000
            }
            .secs(),
            0.0025
        );
        assert!(Time::from_secs(f64::NAN).is_none());
    }

    #[test]
    fn schema_names_are_recognised_in_both_spellings() {
        assert_eq!(
            MsgType::from_schema_name("nav_msgs/Odometry"),
            Some(MsgType::Odometry)
        );
        assert_eq!(
            MsgType::from_schema_name("tf2_msgs/msg/TFMessage"),
            Some(MsgType::TfMessage)
        );
        assert_eq!(MsgType::from_schema_name("std_msgs/msg/Float64"), None);
        assert!(
            MsgType::Odometry
                .schema()
                .contains("MSG: geometry_msgs/Point\n")
        );
    }
}
