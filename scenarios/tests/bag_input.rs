//! ROS 2 bags from other writers (issue 21): a foreign bag through a map, the covariance
//! conversion on a hand case, recorded laser scans through the pole detection, motion
//! capture over /tf, /tf_static checks, an Imu's yaw; and bad input — a truncated file, a
//! wrong schema, a sensor of another kind, a garbled message, a bad map — each a clear error
//! that loses nothing else. The bags are built here with the crate's writer and this file's
//! own message structs (serde, in ROS field order).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use nalgebra::{DMatrix, UnitQuaternion};
use scenarios::{
    BagErrorKind, BagMap, BagWriter, LogRecord, MsgType, ReplaySettings, parse_bag,
    pose_covariance_to_model, replay,
};
use worldmodel::{Measurement, Model};

// ---------------------------------------------------------------------------------------
// Foreign bags, maps and bad input.

/// The model of the sensor-log and bag tests (shared with `src/offline/log/tests.rs`).
const MODEL: &str = include_str!("data/range_robot.toml");

fn model() -> Model {
    worldmodel::parse_model(MODEL, "m.toml").unwrap()
}

fn header(secs: f64, frame: &str) -> scenarios_msgs::Header {
    scenarios_msgs::header(secs, frame)
}

/// Small helpers building messages through the public writer (the structs are private to
/// the crate; their byte layout is checked in its unit tests and against the Python
/// reference fixture in `bag.rs`).
mod scenarios_msgs {
    #[derive(serde::Serialize, Clone)]
    pub struct Time {
        pub sec: i32,
        pub nanosec: u32,
    }
    #[derive(serde::Serialize, Clone)]
    pub struct Header {
        pub stamp: Time,
        pub frame_id: String,
    }
    pub fn header(secs: f64, frame: &str) -> Header {
        let ns = (secs * 1e9).round() as i64;
        Header {
            stamp: Time {
                sec: (ns / 1_000_000_000) as i32,
                nanosec: (ns % 1_000_000_000) as u32,
            },
            frame_id: frame.into(),
        }
    }
    /// `nav_msgs/Odometry` with the pose's covariance.
    #[derive(serde::Serialize)]
    pub struct Odometry {
        pub header: Header,
        pub child_frame_id: String,
        pub pose: [f64; 7],
        pub pose_covariance: Cov36,
        pub twist: [f64; 6],
        pub twist_covariance: Cov36,
    }
    pub struct Cov36(pub [f64; 36]);
    impl serde::Serialize for Cov36 {
        fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            use serde::ser::SerializeTuple as _;
            let mut t = s.serialize_tuple(36)?;
            for v in &self.0 {
                t.serialize_element(v)?;
            }
            t.end()
        }
    }
    #[derive(serde::Serialize)]
    pub struct PoseStamped {
        pub header: Header,
        pub pose: [f64; 7],
    }
    #[derive(serde::Serialize)]
    pub struct Text {
        pub data: String,
    }
    #[derive(serde::Serialize)]
    pub struct TransformStamped {
        pub header: Header,
        pub child_frame_id: String,
        pub transform: [f64; 7],
    }
    #[derive(serde::Serialize)]
    pub struct Tf {
        pub transforms: Vec<TransformStamped>,
    }
}

fn odometry(t: f64, x: f64, covariance: [f64; 36]) -> scenarios_msgs::Odometry {
    scenarios_msgs::Odometry {
        header: header(t, "odom"),
        child_frame_id: "base_link".into(),
        pose: [x, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        pose_covariance: scenarios_msgs::Cov36(covariance),
        twist: [0.0; 6],
        twist_covariance: scenarios_msgs::Cov36([0.0; 36]),
    }
}

const MAP: &str = r#"
[[topics]]
topic = "/odom"
system = "robot"
sensor = "odometry"
frames = { odom = "Start", base_link = "Robot" }
"#;

/// A foreign bag: Odometry on /odom (mapped), an unknown topic, then whatever `extra` adds.
fn foreign_bag(extra: impl FnOnce(&mut BagWriter<std::io::Cursor<Vec<u8>>>)) -> Vec<u8> {
    // Small chunks (so a cut file keeps whole chunks before the cut), no exact times (as
    // another writer: the reader takes header stamps and log times).
    let mut bag =
        BagWriter::with_options(std::io::Cursor::new(Vec::new()), Some(400), false).unwrap();
    let mut cov = [0.0; 36];
    for i in 0..6 {
        cov[i * 7] = 0.01;
    }
    for k in 0..10 {
        let t = 0.1 * f64::from(k);
        bag.write(
            "/odom",
            MsgType::Odometry,
            &odometry(t, 0.05 * f64::from(k), cov),
            t + 0.01,
            t,
            false,
        )
        .unwrap();
        bag.write(
            "/chatter",
            MsgType::String,
            &scenarios_msgs::Text { data: "hi".into() },
            t + 0.01,
            t,
            false,
        )
        .unwrap();
    }
    extra(&mut bag);
    bag.finish().unwrap().into_inner()
}

#[test]
fn a_foreign_bag_with_a_map_gives_samples_at_header_stamps_arriving_at_log_times() {
    let bytes = foreign_bag(|_| {});
    let map = BagMap::parse(MAP, "map.toml").unwrap();
    let bag = parse_bag(&bytes, "run.mcap", &map, &model());
    assert!(bag.errors.is_empty(), "{:?}", bag.errors);
    assert!(!bag.exact_times);
    assert_eq!(
        bag.unknown_topics,
        vec![("/chatter".to_string(), "std_msgs/msg/String".to_string())]
    );
    assert_eq!(bag.log.samples(), 10);
    let e = &bag.log.entries[3];
    // Arrival 0.31 s (log time), stamp 0.3 s (header), value x = 0.15.
    assert_eq!(e.t_secs, 0.31);
    let LogRecord::Sample { system, sample, .. } = &e.record else {
        panic!()
    };
    assert_eq!(system, "robot");
    assert_eq!(sample.stamp_secs, 0.3);
    let Measurement::Pose(p) = &sample.value else {
        panic!()
    };
    assert_eq!(p.translation.vector.x, 0.05 * 3.0);
    let c = sample.covariance.as_ref().unwrap();
    assert_eq!((c[(0, 0)], c[(5, 5)]), (0.01, 0.01));
    // Without the map the topic is unknown: skipped, listed once.
    let bag = parse_bag(&bytes, "run.mcap", &BagMap::default(), &model());
    assert_eq!(bag.unknown_topics.len(), 2);
}

#[test]
fn the_pose_covariance_is_turned_into_the_models_right_perturbation() {
    // By hand: rotation 90° about z. ROS gives the rotation uncertainty about the parent's
    // fixed axes: variance a about X, b about Y, c about Z. In the measured frame (rotated
    // by 90° about z) its x axis is the parent's Y and its y axis the parent's −X: so
    // variances b, a, c. Translations (in the parent frame in both) unchanged, and a
    // translation–rotation covariance with the parent's X becomes one with the child's −y.
    let (a, b, c) = (0.04, 0.09, 0.01);
    let mut ros = [0.0; 36];
    ros[0] = 1.0;
    ros[7] = 2.0;
    ros[14] = 3.0;
    ros[21] = a;
    ros[28] = b;
    ros[35] = c;
    ros[3] = 0.1; // cov(x, rot X)
    ros[18] = 0.1;
    let r = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
    let m = pose_covariance_to_model(&ros, &r).unwrap().unwrap();
    let expected = DMatrix::from_row_slice(
        6,
        6,
        &[
            1.0, 0.0, 0.0, 0.0, -0.1, 0.0, //
            0.0, 2.0, 0.0, 0.0, 0.0, 0.0, //
            0.0, 0.0, 3.0, 0.0, 0.0, 0.0, //
            0.0, 0.0, 0.0, b, 0.0, 0.0, //
            -0.1, 0.0, 0.0, 0.0, a, 0.0, //
            0.0, 0.0, 0.0, 0.0, 0.0, c,
        ],
    );
    assert!((&m - &expected).amax() < 1e-15, "{m}");
    // All zeros: ROS's "unknown" (the model's noise is used).
    assert!(pose_covariance_to_model(&[0.0; 36], &r).unwrap().is_none());
    // Not positive definite: refused.
    let mut bad = [0.0; 36];
    bad[0] = -1.0;
    assert_eq!(
        pose_covariance_to_model(&bad, &r).unwrap_err(),
        BagErrorKind::CovarianceNotPositiveDefinite
    );
}

#[test]
fn a_truncated_bag_keeps_the_messages_before_the_cut_and_says_so() {
    let bytes = foreign_bag(|_| {});
    let map = BagMap::parse(MAP, "map.toml").unwrap();
    let full = parse_bag(&bytes, "run.mcap", &map, &model());
    assert_eq!(full.log.samples(), 10);
    // Cut in the middle: the whole chunks before the cut are kept, the error says where.
    let cut = parse_bag(&bytes[..bytes.len() / 2], "run.mcap", &map, &model());
    assert_eq!(cut.errors.len(), 1, "{:?}", cut.errors);
    assert!(cut.errors[0].message.is_none());
    assert!(
        cut.errors[0]
            .to_string()
            .starts_with("run.mcap: not a readable MCAP file"),
        "{}",
        cut.errors[0]
    );
    assert!(
        !cut.log.entries.is_empty() && cut.log.entries.len() < full.log.entries.len(),
        "{} of {}",
        cut.log.entries.len(),
        full.log.entries.len()
    );
    for (c, f) in cut.log.entries.iter().zip(&full.log.entries) {
        assert_eq!(c, f);
    }
    // Not MCAP at all.
    let junk = parse_bag(b"t_secs,record\n0.1,sample", "x.mcap", &map, &model());
    assert_eq!(junk.errors.len(), 1);
    assert!(junk.log.entries.is_empty());
}

#[test]
fn a_wrong_schema_and_a_sensor_of_another_kind_are_errors_naming_topic_channel_and_time() {
    // The odometry topic carries a std_msgs/String on a second channel: wrong schema. The
    // range sensor (distance) is fed PoseStamped: a sensor of another kind. A garbled
    // Odometry: a decoding error.
    let bytes = foreign_bag(|bag| {
        bag.write(
            "/robot/odometry",
            MsgType::String,
            &scenarios_msgs::Text { data: "x".into() },
            2.0,
            2.0,
            false,
        )
        .unwrap();
        let pose = scenarios_msgs::PoseStamped {
            header: header(2.1, "Sender"),
            pose: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        };
        bag.write("/robot/range", MsgType::PoseStamped, &pose, 2.1, 2.1, false)
            .unwrap();
        bag.write(
            "/robot/odometry2",
            MsgType::Odometry,
            &scenarios_msgs::Text { data: "x".into() },
            2.2,
            2.2,
            false,
        )
        .unwrap();
    });
    let map_text = format!(
        "{MAP}\n[[topics]]\ntopic = \"/robot/odometry2\"\nsystem = \"robot\"\nsensor = \"odometry\"\n"
    );
    let map = BagMap::parse(&map_text, "map.toml").unwrap();
    let bag = parse_bag(&bytes, "run.mcap", &map, &model());
    assert_eq!(bag.errors.len(), 3, "{:?}", bag.errors);
    let text: Vec<String> = bag.errors.iter().map(ToString::to_string).collect();
    assert!(
        text[0].starts_with("run.mcap: topic `/robot/odometry` (channel "),
        "{}",
        text[0]
    );
    assert!(text[0].ends_with(
        "at log time 2000000000 ns: a std_msgs/msg/String cannot be a sample of sensor `odometry` (pose)"
    ), "{}", text[0]);
    assert!(
        matches!(&bag.errors[1].kind, BagErrorKind::KindMismatch { sensor, kind, .. } if sensor == "range" && kind == "distance")
    );
    assert_eq!(bag.errors[1].message.as_ref().unwrap().2, 2_100_000_000);
    assert!(
        matches!(&bag.errors[2].kind, BagErrorKind::Decode { schema, .. } if schema == "nav_msgs/msg/Odometry")
    );
    // Nothing else lost: the ten odometry samples.
    assert_eq!(bag.log.samples(), 10);
}

#[test]
fn a_map_naming_what_the_model_lacks_is_an_error_and_a_bad_map_names_its_line() {
    let bytes = foreign_bag(|_| {});
    let map = BagMap::parse(
        "[[topics]]\ntopic = \"/odom\"\nsystem = \"robot\"\nsensor = \"lidar\"\n",
        "map.toml",
    )
    .unwrap();
    let bag = parse_bag(&bytes, "run.mcap", &map, &model());
    assert_eq!(bag.errors.len(), 1);
    assert!(
        bag.errors[0]
            .to_string()
            .ends_with("unknown sensor `lidar`"),
        "{}",
        bag.errors[0]
    );
    let e = BagMap::parse(
        "[[topics]]\ntopic = \"/odom\"\nsytem = \"robot\"\n",
        "map.toml",
    )
    .unwrap_err();
    assert!(
        e.to_string()
            .starts_with("map.toml:3:1: unknown field `sytem`"),
        "{e}"
    );
}

// ---------------------------------------------------------------------------------------
// Laser scans: the application's pole detection on recorded scans.

const POLE_MODEL: &str = r#"
[model]
systems = ["robot"]
frames = ["Origin", "Laser", "Pole"]
[[model.relations]]
kind = "static"
from = "Origin"
to = "Laser"
transform = { translation = [0.0, 0.0, 0.2] }
[[model.relations]]
kind = "placement"
from = "Origin"
to = "Pole"
dof = "planar"
prior = { translation = [1.1, 0.05, 0.0] }
[[model.observations]]
sensor = "laser"
kind = "position"
from = "Laser"
to = "Pole"
noise = [0.005, 0.005, 0.05]
systems = ["robot"]
"#;

#[derive(serde::Serialize)]
struct LaserScanMsg {
    header: scenarios_msgs::Header,
    angle_min: f32,
    angle_max: f32,
    angle_increment: f32,
    time_increment: f32,
    scan_time: f32,
    range_min: f32,
    range_max: f32,
    ranges: Vec<f32>,
    intensities: Vec<f32>,
}

/// A noise-free scan (0.36° steps, 240°) of a 3 cm pole whose axis is at (1, 0) in the
/// laser frame; no return elsewhere (+inf).
fn pole_scan(t: f64) -> LaserScanMsg {
    let step = 0.36_f64.to_radians();
    let ranges = (0..667)
        .map(|i| {
            let a = -333.0 * step + f64::from(i) * step;
            let (c, r) = (1.0_f64, 0.015_f64);
            let b = c * a.cos();
            let disc = b * b - (c * c - r * r);
            if disc >= 0.0 {
                (b - disc.sqrt()) as f32
            } else {
                f32::INFINITY
            }
        })
        .collect();
    LaserScanMsg {
        header: header(t, "laser_link"),
        angle_min: (-333.0 * step) as f32,
        angle_max: (333.0 * step) as f32,
        angle_increment: step as f32,
        time_increment: 0.0,
        scan_time: 0.1,
        range_min: 0.02,
        range_max: 5.6,
        ranges,
        intensities: Vec::new(),
    }
}

#[test]
fn recorded_scans_go_through_the_pole_detection_to_position_samples() {
    let model = worldmodel::parse_model(POLE_MODEL, "pole.toml").unwrap();
    let mut bag = BagWriter::with_options(std::io::Cursor::new(Vec::new()), None, false).unwrap();
    for k in 0..5 {
        let t = 0.1 * f64::from(k + 1);
        bag.write("/scan", MsgType::LaserScan, &pole_scan(t), t, t, false)
            .unwrap();
        // The pole's true position (its bottom centre in Origin), for the replay's errors.
        let truth = scenarios_msgs::Tf {
            transforms: vec![scenarios_msgs::TransformStamped {
                header: header(t, "Origin"),
                child_frame_id: "Pole".into(),
                transform: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            }],
        };
        bag.write("/truth/tf", MsgType::TfMessage, &truth, t, t, false)
            .unwrap();
    }
    let bytes = bag.finish().unwrap().into_inner();
    let map = BagMap::parse(
        r#"
[[topics]]
topic = "/scan"
system = "robot"
sensor = "laser"
frames = { laser_link = "Laser" }
pole = { diameter_m = 0.03, search_radius_m = 0.5, cluster_gap_m = 0.05, width_tolerance_m = 0.015, min_points = 2 }
"#,
        "map.toml",
    )
    .unwrap();
    let read = parse_bag(&bytes, "scan.mcap", &map, &model);
    assert!(read.errors.is_empty(), "{:?}", read.errors);
    assert_eq!(read.log.entries.len(), 10);
    let m = replay(model.clone(), &read.log, &ReplaySettings::default(), None).unwrap();
    // Every scan gave a detection (searched around the prior, 11 cm off), and the estimate
    // follows it: the axis behind the arc by π/4 · r, within the float32 ranges' rounding.
    assert_eq!(m.samples, 5);
    let e = &m.errors["robot"]["Pole"];
    assert_eq!(e.samples, 5);
    assert!(e.max_m < 0.003, "{e:?}");
    // Without `pole` in the map the scans are an error, each; with the laser mapped to a
    // sensor of another kind too.
    let map = BagMap::parse(
        "[[topics]]\ntopic = \"/scan\"\nsystem = \"robot\"\nsensor = \"laser\"\n",
        "map.toml",
    )
    .unwrap();
    let read = parse_bag(&bytes, "scan.mcap", &map, &model);
    assert_eq!(read.errors.len(), 5);
    assert!(
        read.errors[0]
            .to_string()
            .ends_with("needs `pole` (the detection) in the map")
    );
    assert_eq!(read.log.entries.len(), 5, "the truth rows are kept");
}

#[test]
fn a_static_transform_that_differs_from_the_model_is_a_warning_naming_both() {
    let mut bag = BagWriter::with_options(std::io::Cursor::new(Vec::new()), None, false).unwrap();
    let tf = |x: f64| scenarios_msgs::Tf {
        transforms: vec![scenarios_msgs::TransformStamped {
            header: header(0.0, "Origin"),
            child_frame_id: "Sender".into(),
            transform: [x, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        }],
    };
    bag.write(
        "/tf_static",
        MsgType::TfMessage,
        &tf(1.0005),
        0.0,
        0.0,
        false,
    )
    .unwrap();
    let same = bag.finish().unwrap().into_inner();
    let mut bag = BagWriter::with_options(std::io::Cursor::new(Vec::new()), None, false).unwrap();
    bag.write("/tf_static", MsgType::TfMessage, &tf(1.2), 0.0, 0.0, false)
        .unwrap();
    bag.write("/tf_static", MsgType::TfMessage, &tf(1.2), 0.1, 0.1, false)
        .unwrap();
    let moved = bag.finish().unwrap().into_inner();
    // Within 1 mm of the model's 1 m: no warning (and no rows: the bag is then empty).
    let read = parse_bag(&same, "s.mcap", &BagMap::default(), &model());
    assert!(read.warnings.is_empty(), "{:?}", read.warnings);
    let read = parse_bag(&moved, "s.mcap", &BagMap::default(), &model());
    assert_eq!(read.warnings.len(), 1, "once per pair: {:?}", read.warnings);
    assert!(
        read.warnings[0].starts_with("/tf_static Origin -> Sender differs from the model's Static Connection: bag (1.2000, 0.0000, 0.0000) m, model (1.0000, 0.0000, 0.0000) m"),
        "{}",
        read.warnings[0]
    );
}

#[test]
fn an_imu_gives_a_yaw_with_its_variance_about_the_vertical() {
    // A model with a yaw sensor; an Imu at yaw 0.3 with orientation variances 1e-4 about
    // X and Y and 4e-4 about Z: the yaw sample is 0.3 with variance 4e-4.
    let text = MODEL.replace("noise = [0.05]\nsystems = [\"robot\"]\n", "noise = [0.05]\nsystems = [\"robot\"]\n[[model.observations]]\nsensor = \"compass\"\nkind = \"yaw\"\nfrom = \"Start\"\nto = \"Robot\"\nnoise = [0.01]\nsystems = [\"robot\"]\n");
    let model = worldmodel::parse_model(&text, "m.toml").unwrap();
    #[derive(serde::Serialize)]
    struct Imu {
        header: scenarios_msgs::Header,
        orientation: [f64; 4],
        orientation_covariance: [f64; 9],
        angular_velocity: [f64; 3],
        angular_velocity_covariance: [f64; 9],
        linear_acceleration: [f64; 3],
        linear_acceleration_covariance: [f64; 9],
    }
    let (s, c) = (0.15_f64.sin(), 0.15_f64.cos());
    let imu = Imu {
        header: header(0.5, "Start"),
        orientation: [0.0, 0.0, s, c],
        orientation_covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 4e-4],
        angular_velocity: [0.0; 3],
        angular_velocity_covariance: [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        linear_acceleration: [0.0; 3],
        linear_acceleration_covariance: [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    };
    let mut bag = BagWriter::with_options(std::io::Cursor::new(Vec::new()), None, false).unwrap();
    bag.write("/robot/compass", MsgType::Imu, &imu, 0.52, 0.5, false)
        .unwrap();
    let bytes = bag.finish().unwrap().into_inner();
    let read = parse_bag(&bytes, "imu.mcap", &BagMap::default(), &model);
    assert!(read.errors.is_empty(), "{:?}", read.errors);
    let LogRecord::Sample { sample, .. } = &read.log.entries[0].record else {
        panic!()
    };
    let Measurement::Yaw(yaw) = sample.value else {
        panic!()
    };
    assert!((yaw - 0.3).abs() < 1e-12, "{yaw}");
    assert_eq!(sample.covariance.as_ref().unwrap()[(0, 0)], 4e-4);
}

#[test]
fn motion_capture_over_tf_gives_pose_samples_of_the_mapped_pair_only() {
    // /tf carries two transforms a message; the map names the odometry sensor, so the one
    // between Start (mocap `world`) and Robot (`robot`) is its sample, the other ignored.
    let mut bag = BagWriter::with_options(std::io::Cursor::new(Vec::new()), None, false).unwrap();
    for k in 0..3 {
        let t = 0.01 * f64::from(k + 1);
        let tf = scenarios_msgs::Tf {
            transforms: vec![
                scenarios_msgs::TransformStamped {
                    header: header(t, "world"),
                    child_frame_id: "other".into(),
                    transform: [9.0, 9.0, 0.0, 0.0, 0.0, 0.0, 1.0],
                },
                scenarios_msgs::TransformStamped {
                    header: header(t, "world"),
                    child_frame_id: "robot".into(),
                    transform: [0.5, 0.25, 0.0, 0.0, 0.0, 0.0, 1.0],
                },
            ],
        };
        bag.write("/tf", MsgType::TfMessage, &tf, t + 0.002, t, false)
            .unwrap();
    }
    let bytes = bag.finish().unwrap().into_inner();
    let map = BagMap::parse(
        "[[topics]]\ntopic = \"/tf\"\nsystem = \"robot\"\nsensor = \"odometry\"\nframes = { world = \"Start\", robot = \"Robot\" }\n",
        "map.toml",
    )
    .unwrap();
    let read = parse_bag(&bytes, "tf.mcap", &map, &model());
    assert!(read.errors.is_empty(), "{:?}", read.errors);
    assert_eq!(read.log.samples(), 3);
    let LogRecord::Sample { sample, .. } = &read.log.entries[2].record else {
        panic!()
    };
    assert_eq!(sample.stamp_secs, 0.03);
    let Measurement::Pose(p) = &sample.value else {
        panic!()
    };
    assert_eq!(
        (p.translation.vector.x, p.translation.vector.y),
        (0.5, 0.25)
    );
}

#[test]
fn a_joint_state_of_several_joints_gives_a_state_sample_per_mapped_joint() {
    let model = worldmodel::parse_model(
        r#"
[model]
systems = ["arm"]
frames = ["Base", "Link 1", "Link 2"]
[[model.relations]]
kind = "dynamic"
from = "Base"
to = "Link 1"
motion = "revolute"
axis = [0.0, 0.0, 1.0]
[[model.relations]]
kind = "dynamic"
from = "Link 1"
to = "Link 2"
motion = "revolute"
origin = { translation = [0.1, 0.0, 0.0] }
axis = [0.0, 1.0, 0.0]
[[model.observations]]
sensor = "j1"
kind = "state"
from = "Base"
to = "Link 1"
noise = [0.001]
systems = ["arm"]
[[model.observations]]
sensor = "j2"
kind = "state"
from = "Link 1"
to = "Link 2"
noise = [0.001]
systems = ["arm"]
"#,
        "arm.toml",
    )
    .unwrap();
    #[derive(serde::Serialize)]
    struct JointState {
        header: scenarios_msgs::Header,
        name: Vec<String>,
        position: Vec<f64>,
        velocity: Vec<f64>,
        effort: Vec<f64>,
    }
    let msg = JointState {
        header: header(1.0, ""),
        name: vec!["gripper".into(), "arm_joint_2".into(), "arm_joint_1".into()],
        position: vec![0.01, -0.5, 0.25],
        velocity: vec![],
        effort: vec![],
    };
    let mut bag = BagWriter::with_options(std::io::Cursor::new(Vec::new()), None, false).unwrap();
    bag.write("/joint_states", MsgType::JointState, &msg, 1.01, 1.0, false)
        .unwrap();
    let bytes = bag.finish().unwrap().into_inner();
    let map = BagMap::parse(
        "[[topics]]\ntopic = \"/joint_states\"\nsystem = \"arm\"\njoints = { arm_joint_1 = \"j1\", arm_joint_2 = \"j2\" }\n",
        "map.toml",
    )
    .unwrap();
    let read = parse_bag(&bytes, "js.mcap", &map, &model);
    assert!(read.errors.is_empty(), "{:?}", read.errors);
    // The unmapped gripper joint is left out; the two others in message order.
    let got: Vec<(String, Vec<f64>)> = read
        .log
        .entries
        .iter()
        .map(|e| match &e.record {
            LogRecord::Sample { sample, .. } => match &sample.value {
                Measurement::State(q) => (sample.sensor.to_string(), q.clone()),
                v => panic!("{v:?}"),
            },
            r => panic!("{r:?}"),
        })
        .collect();
    assert_eq!(
        got,
        vec![
            ("j2".to_string(), vec![-0.5]),
            ("j1".to_string(), vec![0.25])
        ]
    );
}

#[test]
fn the_covariance_written_to_a_bag_reads_back_as_the_models() {
    // to_ros is the inverse of to_model: a full 6x6 SPD matrix at a general rotation.
    let r = UnitQuaternion::from_euler_angles(0.3, -0.7, 2.1);
    let a = DMatrix::from_fn(6, 6, |i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1 - 0.2);
    let model_cov = &a * a.transpose() + DMatrix::identity(6, 6) * 0.01;
    let ros = scenarios::pose_covariance_to_ros(&model_cov, &r);
    let back = pose_covariance_to_model(&ros, &r).unwrap().unwrap();
    assert!((&back - &model_cov).amax() < 1e-14, "{back}");
    // And the translation block is untouched (both in the parent frame).
    assert_eq!(ros[0], model_cov[(0, 0)]);
    assert_eq!(ros[7], model_cov[(1, 1)]);
}
