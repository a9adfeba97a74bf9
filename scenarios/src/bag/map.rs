//! `map.toml`: what each topic of a foreign bag means for the model.
//!
//! ```toml
//! [[topics]]
//! topic = "/odom"                 # nav_msgs/Odometry -> pose samples of `odometry`
//! system = "youbot"               # the system that received it
//! sensor = "odometry"             # the model's sensor (an observation)
//! frames = { odom = "Start Position", base_link = "youBot" }   # message frame id -> model frame
//!
//! [[topics]]
//! topic = "/joint_states"         # sensor_msgs/JointState -> state samples
//! system = "youbot"
//! joints = { arm_joint_1 = "joint_1" }                         # joint name -> model sensor
//!
//! [[topics]]
//! topic = "/vicon/tf"             # tf2_msgs/TFMessage -> truth rows
//! truth = true
//! frames = { world = "Origin", youbot = "youBot" }
//!
//! [[topics]]
//! topic = "/tf_static"            # checked against the model's Static Connections
//! static = true
//! ```
//!
//! A bag written by `--record-bag` needs no map: its topics are `/<system>/<sensor>`, its
//! truth `/truth/tf` and its topology changes `/model/changes`, with the model's frame names
//! as frame ids. A map's topics come first; other topics fall back to those names.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

/// One topic's meaning.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopicMap {
    /// The topic, e.g. `/odom`.
    pub topic: String,
    /// The system that received it (for samples).
    #[serde(default)]
    pub system: Option<String>,
    /// The model's sensor its messages are samples of.
    #[serde(default)]
    pub sensor: Option<String>,
    /// For `sensor_msgs/JointState`: joint name → the model's sensor of that joint.
    #[serde(default)]
    pub joints: BTreeMap<String, String>,
    /// Message frame id → model frame (unlisted ids are taken as model frame names).
    #[serde(default)]
    pub frames: BTreeMap<String, String>,
    /// Its transforms are ground truth (`truth` rows).
    #[serde(default)]
    pub truth: bool,
    /// Its transforms are static relations to check against the model (`/tf_static`).
    #[serde(default, rename = "static")]
    pub is_static: bool,
    /// Consecutive samples of one log time and system are pushed together (one UKF update).
    #[serde(default)]
    pub batch: bool,
    /// For `sensor_msgs/LaserScan`: the pole detection's parameters and diameter.
    #[serde(default)]
    pub pole: Option<PoleMap>,
}

/// The pole detection on a mapped laser topic.
#[derive(Clone, Debug, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct PoleMap {
    /// The pole's diameter, m.
    pub diameter_m: f64,
    /// Only clusters entirely within this distance of the expected position count, m.
    pub search_radius_m: f64,
    /// Consecutive points farther apart start a new cluster, m.
    pub cluster_gap_m: f64,
    /// Accepted difference between cluster width and diameter, m.
    pub width_tolerance_m: f64,
    /// Fewest points of a cluster.
    pub min_points: usize,
}

impl PoleMap {
    /// The channel metadata key under which a bag of ours carries a laser topic's pole
    /// detection (TOML of this struct); a map's `pole` takes precedence.
    pub const METADATA_KEY: &'static str = "scenarios/pole_detection";

    /// The detection `detection` of a pole of `diameter_m`.
    pub fn new(diameter_m: f64, detection: &worldmodel::PoleDetectionConfig) -> Self {
        Self {
            diameter_m,
            search_radius_m: detection.search_radius_m,
            cluster_gap_m: detection.cluster_gap_m,
            width_tolerance_m: detection.width_tolerance_m,
            min_points: detection.min_points,
        }
    }

    /// It as a channel's metadata.
    ///
    /// # Errors
    /// Only a bug: it cannot be written as TOML.
    pub fn channel_metadata(&self) -> anyhow::Result<BTreeMap<String, String>> {
        Ok(BTreeMap::from([(
            Self::METADATA_KEY.to_string(),
            toml::to_string(self)?,
        )]))
    }

    /// The detection in a channel's metadata, if there is one (`Err`: malformed).
    ///
    /// # Errors
    /// The entry is not a detection.
    pub fn from_channel_metadata(
        metadata: &BTreeMap<String, String>,
    ) -> Result<Option<Self>, String> {
        metadata
            .get(Self::METADATA_KEY)
            .map(|text| toml::from_str(text).map_err(|e| e.message().to_string()))
            .transpose()
    }

    /// The detection's parameters.
    pub fn detection(&self) -> worldmodel::PoleDetectionConfig {
        worldmodel::PoleDetectionConfig {
            search_radius_m: self.search_radius_m,
            cluster_gap_m: self.cluster_gap_m,
            width_tolerance_m: self.width_tolerance_m,
            min_points: self.min_points,
        }
    }
}

impl TopicMap {
    /// The model frame a message's frame id stands for.
    pub fn frame<'a>(&'a self, id: &'a str) -> &'a str {
        self.frames.get(id).map_or(id, String::as_str)
    }
}

/// A parsed `map.toml`.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BagMap {
    /// The mapped topics.
    #[serde(default)]
    pub topics: Vec<TopicMap>,
}

impl BagMap {
    /// Parses a map (errors name the file, line and column).
    ///
    /// # Errors
    /// Not TOML, an unknown key, a topic mapped twice.
    pub fn parse(text: &str, file: &str) -> anyhow::Result<Self> {
        let map: BagMap = toml::from_str(text).map_err(|e| {
            let at = e.span().map_or(String::new(), |s| {
                let (line, column) = worldmodel::line_column(text, s.start);
                format!(":{line}:{column}")
            });
            anyhow::anyhow!("{file}{at}: {}", e.message())
        })?;
        for (i, t) in map.topics.iter().enumerate() {
            if map.topics[..i].iter().any(|u| u.topic == t.topic) {
                anyhow::bail!("{file}: topic `{}` mapped twice", t.topic);
            }
        }
        Ok(map)
    }

    /// Reads a map file.
    ///
    /// # Errors
    /// Unreadable, or see [`Self::parse`].
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read the map {file}: {e}"))?;
        Self::parse(&text, &file)
    }

    /// The mapping of `topic`, if listed.
    pub fn topic(&self, topic: &str) -> Option<&TopicMap> {
        self.topics.iter().find(|t| t.topic == topic)
    }
}
