//! Reading a bag (MCAP, `ros2` profile, CDR messages) into the rows of a [`SensorLog`]: the
//! same path a CSV log takes through `replay` and `calibrate`.

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use mcap::records::Record;
use nalgebra::{DMatrix, Matrix3, Translation3, UnitQuaternion, Vector3};
use worldmodel::{Measurement, Model, ObservationKind, Pose, RelationKind, Sample};

use super::map::{BagMap, TopicMap};
use super::msgs::{self, MsgType, PoseMsg};
use super::{CHANGES_TOPIC, EXACT_TIMES_ATTACHMENT, TRUTH_TOPIC};
use crate::offline::{LogEntry, LogRecord, SensorLog, unit_quaternion, value_dims};

/// What is wrong with a bag or one of its messages.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BagErrorKind {
    /// The file cannot be read or its container is broken (truncated, not MCAP).
    #[error("{0}")]
    Container(String),
    /// The message does not decode as its schema.
    #[error("cannot decode as {schema}: {error}")]
    Decode {
        /// The channel's schema.
        schema: String,
        /// The decoder's complaint.
        error: String,
    },
    /// The channel's encoding is not `cdr` with a `ros2msg` schema.
    #[error("message encoding `{0}` (expected cdr)")]
    Encoding(String),
    /// A message type that cannot give a sample of the mapped sensor's kind.
    #[error("a {schema} cannot be a sample of sensor `{sensor}` ({kind})")]
    KindMismatch {
        /// The channel's schema.
        schema: String,
        /// The mapped sensor.
        sensor: String,
        /// Its observation kind.
        kind: String,
    },
    /// A message frame id (after the map) that is not the observation's.
    #[error("frame `{found}` where sensor `{sensor}` measures `{expected}`")]
    FrameMismatch {
        /// The sensor.
        sensor: String,
        /// The frame the message names.
        found: String,
        /// The observation's frame.
        expected: String,
    },
    /// A map entry naming what the model does not have.
    #[error("{0}")]
    Map(String),
    /// A frame the model does not have.
    #[error("unknown frame `{0}`")]
    UnknownFrame(String),
    /// A quaternion off unit norm.
    #[error("quaternion is not normalized (|q| = {0})")]
    NotNormalized(f64),
    /// A NaN or infinite value.
    #[error("non-finite value in the message")]
    NonFinite,
    /// A covariance that is not symmetric positive definite.
    #[error("the covariance is not symmetric positive definite")]
    CovarianceNotPositiveDefinite,
    /// Wrong number of values (joint positions).
    #[error("{found} values, expected {expected}")]
    ValueCount {
        /// How many.
        found: usize,
        /// How many the sensor needs.
        expected: usize,
    },
    /// A message without the data the sensor needs (an Imu without orientation).
    #[error("{0}")]
    NoData(String),
    /// A topology change that does not parse.
    #[error("topology change: {0}")]
    Change(String),
}

/// A malformed bag or message: the file, and the topic, channel and log time of the message.
#[derive(Clone, Debug, PartialEq)]
pub struct BagError {
    /// The file.
    pub file: String,
    /// The message's topic, channel id and log time (ns); `None` for the file as a whole.
    pub message: Option<(String, u16, u64)>,
    /// What is wrong.
    pub kind: BagErrorKind,
}

impl fmt::Display for BagError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.message {
            Some((topic, channel, log_time)) => write!(
                f,
                "{}: topic `{topic}` (channel {channel}) at log time {log_time} ns: {}",
                self.file, self.kind
            ),
            None => write!(f, "{}: {}", self.file, self.kind),
        }
    }
}

/// Every error of a bag (at least one).
#[derive(Clone, Debug, PartialEq)]
pub struct BagErrors(pub Vec<BagError>);

impl fmt::Display for BagErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const SHOWN: usize = 10;
        for (i, e) in self.0.iter().take(SHOWN).enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        if self.0.len() > SHOWN {
            write!(
                f,
                "\n... and {} more malformed messages",
                self.0.len() - SHOWN
            )?;
        }
        Ok(())
    }
}

impl std::error::Error for BagErrors {}

/// A bag read: its rows, the malformed messages, the topics skipped, the warnings.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BagLog {
    /// The rows, in log-time order (file order among equal times); a row's `line` is the
    /// message's index in the file, 1-based.
    pub log: SensorLog,
    /// Malformed messages (each left out) and a broken container (the messages before it
    /// kept).
    pub errors: Vec<BagError>,
    /// Topics neither mapped nor named after a system and sensor, once each, with their
    /// schema: skipped.
    pub unknown_topics: Vec<(String, String)>,
    /// `/tf_static` relations that differ from the model's, and other notes.
    pub warnings: Vec<String>,
    /// Messages read.
    pub messages: usize,
    /// Whether exact (`f64`) times were taken from the writer's attachment.
    pub exact_times: bool,
}

/// What a channel's messages mean.
#[derive(Clone, Debug)]
enum Role {
    Sensor {
        system: String,
        sensor: String,
        map: TopicMap,
    },
    Joints {
        system: String,
        map: TopicMap,
    },
    Truth(TopicMap),
    Static(TopicMap),
    Changes,
    Unknown,
}

/// A channel as read.
struct ChannelInfo {
    topic: String,
    schema: String,
    message_encoding: String,
    role: Role,
}

/// One row's times: arrival (the log time) and the message's stamp, and the batch flag.
#[derive(Clone, Copy, Debug)]
struct Times {
    arrival_secs: f64,
    stamp_secs: Option<f64>,
    batch: bool,
}

fn resolve(model: &Model, map: &BagMap, topic: &str) -> Result<Role, BagErrorKind> {
    if let Some(t) = map.topic(topic) {
        if t.truth {
            return Ok(Role::Truth(t.clone()));
        }
        if t.is_static {
            return Ok(Role::Static(t.clone()));
        }
        let system = t
            .system
            .clone()
            .ok_or_else(|| BagErrorKind::Map(format!("topic `{topic}` maps no system")))?;
        if !model.systems().contains(&system) {
            return Err(BagErrorKind::Map(format!("unknown system `{system}`")));
        }
        if !t.joints.is_empty() {
            return Ok(Role::Joints {
                system,
                map: t.clone(),
            });
        }
        let sensor = t
            .sensor
            .clone()
            .ok_or_else(|| BagErrorKind::Map(format!("topic `{topic}` maps no sensor")))?;
        check_sensor(model, &system, &sensor)?;
        return Ok(Role::Sensor {
            system,
            sensor,
            map: t.clone(),
        });
    }
    match topic {
        TRUTH_TOPIC => return Ok(Role::Truth(TopicMap::default())),
        CHANGES_TOPIC => return Ok(Role::Changes),
        "/tf_static" => return Ok(Role::Static(TopicMap::default())),
        _ => {}
    }
    let name = topic.strip_prefix('/').unwrap_or(topic);
    if let Some((system, sensor)) = name.split_once('/')
        && model.systems().iter().any(|s| s == system)
        && check_sensor(model, system, sensor).is_ok()
    {
        return Ok(Role::Sensor {
            system: system.to_string(),
            sensor: sensor.to_string(),
            map: TopicMap::default(),
        });
    }
    Ok(Role::Unknown)
}

fn check_sensor(model: &Model, system: &str, sensor: &str) -> Result<(), BagErrorKind> {
    let id = model
        .observation_of(sensor)
        .map_err(|_| BagErrorKind::Map(format!("unknown sensor `{sensor}`")))?;
    let reaches = model
        .observation(id)
        .is_some_and(|o| o.systems.iter().any(|s| s == system));
    if reaches {
        Ok(())
    } else {
        Err(BagErrorKind::Map(format!(
            "sensor `{sensor}` does not reach system `{system}`"
        )))
    }
}

/// Reads a bag leniently: every malformed message reported, every other kept.
///
/// # Errors
/// None: a file that cannot be read is an error in [`BagLog::errors`].
pub fn read_bag_lenient(path: &Path, map: &BagMap, model: &Model) -> BagLog {
    let file = path.display().to_string();
    match std::fs::read(path) {
        Ok(bytes) => parse_bag(&bytes, &file, map, model),
        Err(e) => BagLog {
            log: SensorLog {
                file: file.clone(),
                entries: Vec::new(),
            },
            errors: vec![BagError {
                file,
                message: None,
                kind: BagErrorKind::Container(format!("cannot read the bag: {e}")),
            }],
            ..BagLog::default()
        },
    }
}

/// Reads a bag; any malformed message or a broken container is an error listing them all.
///
/// # Errors
/// [`BagErrors`]: every malformed message, with topic, channel id and log time.
pub fn read_bag(path: &Path, map: &BagMap, model: &Model) -> Result<BagLog, BagErrors> {
    let bag = read_bag_lenient(path, map, model);
    if bag.errors.is_empty() {
        Ok(bag)
    } else {
        Err(BagErrors(bag.errors))
    }
}

/// Parses the bytes of a bag; see [`read_bag_lenient`].
pub fn parse_bag(bytes: &[u8], file: &str, map: &BagMap, model: &Model) -> BagLog {
    let mut out = BagLog {
        log: SensorLog {
            file: file.to_string(),
            entries: Vec::new(),
        },
        ..BagLog::default()
    };
    let container = |e: &dyn fmt::Display| BagError {
        file: file.to_string(),
        message: None,
        kind: BagErrorKind::Container(format!("not a readable MCAP file: {e}")),
    };
    let reader = match mcap::read::ChunkFlattener::new(bytes) {
        Ok(r) => r,
        Err(e) => {
            out.errors.push(container(&e));
            return out;
        }
    };
    let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut channels: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let mut messages: Vec<(mcap::records::MessageHeader, std::borrow::Cow<'_, [u8]>)> = Vec::new();
    let mut exact: Option<Vec<u8>> = None;
    for record in reader {
        match record {
            Ok(Record::Schema { header, .. }) => {
                schemas.insert(header.id, (header.name, header.encoding));
            }
            Ok(Record::Channel(c)) if channels.contains_key(&c.id) => {}
            Ok(Record::Channel(c)) => {
                let schema = schemas
                    .get(&c.schema_id)
                    .map(|(name, _)| name.clone())
                    .unwrap_or_default();
                let role = match resolve(model, map, &c.topic) {
                    Ok(role) => role,
                    Err(kind) => {
                        out.errors.push(BagError {
                            file: file.to_string(),
                            message: Some((c.topic.clone(), c.id, 0)),
                            kind,
                        });
                        Role::Unknown
                    }
                };
                if matches!(role, Role::Unknown)
                    && !out.unknown_topics.iter().any(|(t, _)| *t == c.topic)
                {
                    out.unknown_topics.push((c.topic.clone(), schema.clone()));
                }
                channels.insert(
                    c.id,
                    ChannelInfo {
                        topic: c.topic,
                        schema,
                        message_encoding: c.message_encoding,
                        role,
                    },
                );
            }
            Ok(Record::Message { header, data }) => messages.push((header, data)),
            Ok(Record::Attachment { header, data, .. })
                if header.name == EXACT_TIMES_ATTACHMENT =>
            {
                exact = Some(data.into_owned());
            }
            Ok(_) => {}
            Err(e) => {
                out.errors.push(container(&e));
                break;
            }
        }
    }
    out.messages = messages.len();
    let exact = exact.and_then(|data| exact_times(&data, &messages));
    out.exact_times = exact.is_some();
    let mut entries: Vec<LogEntry> = Vec::new();
    let mut static_seen: Vec<(String, String)> = Vec::new();
    for (k, (header, data)) in messages.iter().enumerate() {
        let Some(channel) = channels.get(&header.channel_id) else {
            out.errors.push(BagError {
                file: file.to_string(),
                message: Some((String::new(), header.channel_id, header.log_time)),
                kind: BagErrorKind::Container(format!(
                    "a message on unknown channel {}",
                    header.channel_id
                )),
            });
            continue;
        };
        if matches!(channel.role, Role::Unknown) {
            continue;
        }
        let error = |kind| BagError {
            file: file.to_string(),
            message: Some((channel.topic.clone(), header.channel_id, header.log_time)),
            kind,
        };
        #[allow(clippy::cast_precision_loss)] // ns < 2^53: 104 days
        let log_secs = header.log_time as f64 / 1e9;
        let times = exact.as_ref().and_then(|e| e.get(k)).copied().map_or(
            Times {
                arrival_secs: log_secs,
                stamp_secs: None,
                batch: false,
            },
            |(a, s, b)| Times {
                arrival_secs: a,
                stamp_secs: Some(s),
                batch: b,
            },
        );
        match convert(
            model,
            channel,
            data,
            times,
            &mut static_seen,
            &mut out.warnings,
        ) {
            Ok(records) => entries.extend(records.into_iter().map(|record| LogEntry {
                t_secs: times.arrival_secs,
                line: k + 1,
                record,
            })),
            Err(kind) => out.errors.push(error(kind)),
        }
    }
    entries.sort_by(|a, b| a.t_secs.total_cmp(&b.t_secs));
    out.log.entries = entries;
    if out.log.entries.is_empty() && out.errors.is_empty() {
        out.errors.push(BagError {
            file: file.to_string(),
            message: None,
            kind: BagErrorKind::Container("the bag has no messages the model can use".into()),
        });
    }
    out
}

/// The writer's exact times (arrival, stamp, batch) per message, when they agree with every
/// message's log time to the nanosecond.
fn exact_times(
    data: &[u8],
    messages: &[(mcap::records::MessageHeader, std::borrow::Cow<'_, [u8]>)],
) -> Option<Vec<(f64, f64, bool)>> {
    const RECORD: usize = 17;
    if data.len() != messages.len() * RECORD {
        return None;
    }
    let f = |b: &[u8]| b.try_into().ok().map(f64::from_le_bytes);
    let times: Vec<(f64, f64, bool)> = data
        .chunks_exact(RECORD)
        .map(|r| Some((f(r.get(0..8)?)?, f(r.get(8..16)?)?, r.get(16) == Some(&1))))
        .collect::<Option<_>>()?;
    let agree = times.iter().zip(messages).all(|((a, _, _), (h, _))| {
        msgs::nanos(*a).is_some_and(|ns| u64::try_from(ns).is_ok_and(|ns| ns == h.log_time))
    });
    agree.then_some(times)
}

fn finite(values: &[f64]) -> Result<(), BagErrorKind> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(BagErrorKind::NonFinite)
    }
}

fn pose_of(p: &PoseMsg) -> Result<Pose, BagErrorKind> {
    let (t, q) = (p.position, p.orientation);
    finite(&[t.x, t.y, t.z, q.x, q.y, q.z, q.w])?;
    let rotation = unit_quaternion(q.x, q.y, q.z, q.w).map_err(BagErrorKind::NotNormalized)?;
    Ok(Pose::from_parts(Translation3::new(t.x, t.y, t.z), rotation))
}

/// A ROS pose covariance (x, y, z, then rotations about the fixed axes of the header's
/// frame) in the model's residual convention for a pose sample: translation in the `from`
/// frame (the header's: unchanged), rotation `Log(R_z⁻¹ R)` in the measured frame (right
/// perturbation). With `R = Exp(δ_fixed) R̂ = R̂ Exp(R̂ᵀ δ_fixed)` the rotation part is
/// `J Σ Jᵀ` with `J = blockdiag(I₃, R̂ᵀ)`. All zeros (ROS: unknown) gives `None`.
pub fn pose_covariance_to_model(
    covariance: &[f64; 36],
    rotation: &UnitQuaternion<f64>,
) -> Result<Option<DMatrix<f64>>, BagErrorKind> {
    if covariance.iter().all(|v| *v == 0.0) {
        return Ok(None);
    }
    finite(covariance)?;
    let sigma = DMatrix::from_row_slice(6, 6, covariance);
    let mut j = DMatrix::<f64>::identity(6, 6);
    let rt: Matrix3<f64> = rotation.to_rotation_matrix().matrix().transpose();
    j.view_mut((3, 3), (3, 3)).copy_from(&rt);
    checked(&j * sigma * j.transpose()).map(Some)
}

/// The inverse of [`pose_covariance_to_model`]: a model pose-sample covariance as ROS writes it.
pub fn pose_covariance_to_ros(
    covariance: &DMatrix<f64>,
    rotation: &UnitQuaternion<f64>,
) -> [f64; 36] {
    let mut j = DMatrix::<f64>::identity(6, 6);
    j.view_mut((3, 3), (3, 3))
        .copy_from(rotation.to_rotation_matrix().matrix());
    let c = &j * covariance * j.transpose();
    let mut out = [0.0; 36];
    for (i, v) in out.iter_mut().enumerate() {
        *v = c[(i / 6, i % 6)];
    }
    out
}

/// A ROS orientation covariance (about the fixed axes) in the model's residual convention
/// (right, in the measured frame): `R̂ᵀ Σ R̂`. All zeros gives `None`.
fn rotation_covariance_to_model(
    covariance: &[f64; 9],
    rotation: &UnitQuaternion<f64>,
) -> Result<Option<DMatrix<f64>>, BagErrorKind> {
    if covariance.iter().all(|v| *v == 0.0) {
        return Ok(None);
    }
    finite(covariance)?;
    let sigma = Matrix3::from_row_slice(covariance);
    let r = rotation.to_rotation_matrix().into_inner();
    let c = r.transpose() * sigma * r;
    checked(DMatrix::from_iterator(3, 3, c.iter().copied())).map(Some)
}

fn checked(c: DMatrix<f64>) -> Result<DMatrix<f64>, BagErrorKind> {
    let symmetric = (&c - c.transpose()).amax() <= 1e-9 * c.amax();
    if symmetric && c.clone().cholesky().is_some() {
        Ok(c)
    } else {
        Err(BagErrorKind::CovarianceNotPositiveDefinite)
    }
}

/// Checks a message's frame id (mapped) against the observation's frame.
fn frame_is(
    map: &TopicMap,
    model: &Model,
    sensor: &str,
    id: &str,
    expected: worldmodel::FrameId,
) -> Result<(), BagErrorKind> {
    if id.is_empty() {
        return Ok(());
    }
    let found = map.frame(id);
    let expected = model.frame_name(expected);
    if found == expected {
        Ok(())
    } else {
        Err(BagErrorKind::FrameMismatch {
            sensor: sensor.to_string(),
            found: found.to_string(),
            expected: expected.to_string(),
        })
    }
}

fn decode<T: for<'de> serde::Deserialize<'de>>(
    channel: &ChannelInfo,
    data: &[u8],
) -> Result<T, BagErrorKind> {
    msgs::decode(data).map_err(|e| BagErrorKind::Decode {
        schema: channel.schema.clone(),
        error: e.to_string(),
    })
}

/// One message's rows.
fn convert(
    model: &Model,
    channel: &ChannelInfo,
    data: &[u8],
    times: Times,
    static_seen: &mut Vec<(String, String)>,
    warnings: &mut Vec<String>,
) -> Result<Vec<LogRecord>, BagErrorKind> {
    if channel.message_encoding != "cdr" {
        return Err(BagErrorKind::Encoding(channel.message_encoding.clone()));
    }
    let msg_type = MsgType::from_schema_name(&channel.schema);
    match &channel.role {
        Role::Unknown => Ok(Vec::new()),
        Role::Changes => {
            let msg: msgs::StringMsg = expect(channel, msg_type, MsgType::String, data)?;
            let line = format!("{},{}", times.arrival_secs, msg.data);
            let (log, errors) = SensorLog::parse_lenient(&line, "change", model);
            if let Some(e) = errors.first() {
                return Err(BagErrorKind::Change(e.kind.to_string()));
            }
            Ok(log.entries.into_iter().map(|e| e.record).collect())
        }
        Role::Truth(map) | Role::Static(map) => {
            let transforms = match msg_type {
                Some(MsgType::TfMessage) => decode::<msgs::TfMessage>(channel, data)?.transforms,
                Some(MsgType::TransformStamped) => vec![decode(channel, data)?],
                _ => {
                    return Err(BagErrorKind::KindMismatch {
                        schema: channel.schema.clone(),
                        sensor: channel.topic.clone(),
                        kind: "transforms".into(),
                    });
                }
            };
            let mut out = Vec::new();
            for t in transforms {
                let from = map.frame(&t.header.frame_id).to_string();
                let to = map.frame(&t.child_frame_id).to_string();
                for f in [&from, &to] {
                    model
                        .frame(f)
                        .map_err(|_| BagErrorKind::UnknownFrame(f.clone()))?;
                }
                let pose = pose_of(&t.transform)?;
                if matches!(channel.role, Role::Static(_)) {
                    check_static(model, &from, &to, &pose, static_seen, warnings);
                } else {
                    out.push(LogRecord::Truth { from, to, pose });
                }
            }
            Ok(out)
        }
        Role::Joints { system, map } => {
            let msg: msgs::JointState = expect(channel, msg_type, MsgType::JointState, data)?;
            let stamp = times.stamp_secs.unwrap_or(msg.header.stamp.secs());
            let mut out = Vec::new();
            for (name, position) in msg.name.iter().zip(&msg.position) {
                let Some(sensor) = map.joints.get(name) else {
                    continue;
                };
                let obs = observation(model, sensor)?;
                if obs.kind != ObservationKind::State {
                    return Err(mismatch(channel, sensor, obs.kind));
                }
                finite(&[*position])?;
                out.push(LogRecord::Sample {
                    system: system.clone(),
                    sample: Sample::new(
                        stamp,
                        sensor.as_str(),
                        Measurement::State(vec![*position]),
                    ),
                    batch: times.batch || map.batch,
                });
            }
            Ok(out)
        }
        Role::Sensor {
            system,
            sensor,
            map,
        } if msg_type == Some(MsgType::TfMessage) => {
            // Motion capture over /tf: the transforms between the observation's frames.
            let obs = observation(model, sensor)?;
            if !matches!(obs.kind, ObservationKind::Pose | ObservationKind::Position) {
                return Err(mismatch(channel, sensor, obs.kind));
            }
            let (from, to) = (model.frame_name(obs.from), model.frame_name(obs.to));
            let msg: msgs::TfMessage = decode(channel, data)?;
            let mut out = Vec::new();
            for t in msg.transforms {
                if map.frame(&t.header.frame_id) != from || map.frame(&t.child_frame_id) != to {
                    continue;
                }
                let pose = pose_of(&t.transform)?;
                let stamp = times.stamp_secs.unwrap_or(t.header.stamp.secs());
                let value = if obs.kind == ObservationKind::Pose {
                    Measurement::Pose(pose)
                } else {
                    Measurement::Position(pose.translation.vector)
                };
                out.push(LogRecord::Sample {
                    system: system.clone(),
                    sample: Sample::new(stamp, sensor.as_str(), value),
                    batch: times.batch || map.batch,
                });
            }
            Ok(out)
        }
        Role::Sensor {
            system,
            sensor,
            map,
        } if msg_type == Some(MsgType::LaserScan) => {
            let obs = observation(model, sensor)?;
            if obs.kind != ObservationKind::Position {
                return Err(mismatch(channel, sensor, obs.kind));
            }
            let Some(pole) = &map.pole else {
                return Err(BagErrorKind::NoData(format!(
                    "a LaserScan on sensor `{sensor}` needs `pole` (the detection) in the map"
                )));
            };
            let m: msgs::LaserScanMsg = decode(channel, data)?;
            frame_is(map, model, sensor, &m.header.frame_id, obs.from)?;
            let valid = |r: f32| r.is_finite() && r >= m.range_min && r <= m.range_max;
            let scan = worldmodel::LaserScan {
                stamp_secs: times.stamp_secs.unwrap_or(m.header.stamp.secs()),
                sensor: sensor.clone(),
                receiver: system.clone(),
                angle_min_rad: f64::from(m.angle_min),
                angle_increment_rad: f64::from(m.angle_increment),
                ranges_m: m
                    .ranges
                    .iter()
                    .map(|r| valid(*r).then_some(f64::from(*r)))
                    .collect(),
            };
            finite(&[scan.angle_min_rad, scan.angle_increment_rad])?;
            Ok(vec![LogRecord::Scan {
                scan,
                diameter_m: pole.diameter_m,
                detection: pole.detection(),
            }])
        }
        Role::Sensor {
            system,
            sensor,
            map,
        } => {
            let obs = observation(model, sensor)?;
            let sample = sensor_sample(model, channel, msg_type, data, sensor, map, &obs, times)?;
            Ok(vec![LogRecord::Sample {
                system: system.clone(),
                sample,
                batch: times.batch || map.batch,
            }])
        }
    }
}

fn observation(model: &Model, sensor: &str) -> Result<worldmodel::Observation, BagErrorKind> {
    model
        .observation_of(sensor)
        .ok()
        .and_then(|id| model.observation(id))
        .cloned()
        .ok_or_else(|| BagErrorKind::Map(format!("unknown sensor `{sensor}`")))
}

fn mismatch(channel: &ChannelInfo, sensor: &str, kind: ObservationKind) -> BagErrorKind {
    BagErrorKind::KindMismatch {
        schema: if channel.schema.is_empty() {
            "message without schema".into()
        } else {
            channel.schema.clone()
        },
        sensor: sensor.to_string(),
        kind: kind.name().to_string(),
    }
}

/// Decodes a message that must be of `want`.
fn expect<T: for<'de> serde::Deserialize<'de>>(
    channel: &ChannelInfo,
    msg_type: Option<MsgType>,
    want: MsgType,
    data: &[u8],
) -> Result<T, BagErrorKind> {
    if msg_type == Some(want) {
        decode(channel, data)
    } else {
        Err(BagErrorKind::KindMismatch {
            schema: channel.schema.clone(),
            sensor: channel.topic.clone(),
            kind: want.name().to_string(),
        })
    }
}

/// A pose-like message: header, child frame (if it has one), pose, covariance.
struct Posed {
    header: msgs::Header,
    child: Option<String>,
    pose: PoseMsg,
    covariance: Option<[f64; 36]>,
}

fn posed(
    channel: &ChannelInfo,
    msg_type: MsgType,
    data: &[u8],
) -> Result<Option<Posed>, BagErrorKind> {
    Ok(Some(match msg_type {
        MsgType::Odometry => {
            let m: msgs::Odometry = decode(channel, data)?;
            Posed {
                header: m.header,
                child: Some(m.child_frame_id),
                pose: m.pose.pose,
                covariance: Some(m.pose.covariance.0),
            }
        }
        MsgType::PoseStamped => {
            let m: msgs::PoseStamped = decode(channel, data)?;
            Posed {
                header: m.header,
                child: None,
                pose: m.pose,
                covariance: None,
            }
        }
        MsgType::PoseWithCovarianceStamped => {
            let m: msgs::PoseWithCovarianceStamped = decode(channel, data)?;
            Posed {
                header: m.header,
                child: None,
                pose: m.pose.pose,
                covariance: Some(m.pose.covariance.0),
            }
        }
        MsgType::TransformStamped => {
            let m: msgs::TransformStamped = decode(channel, data)?;
            Posed {
                header: m.header,
                child: Some(m.child_frame_id),
                pose: m.transform,
                covariance: None,
            }
        }
        _ => return Ok(None),
    }))
}

#[allow(clippy::too_many_arguments)]
fn sensor_sample(
    model: &Model,
    channel: &ChannelInfo,
    msg_type: Option<MsgType>,
    data: &[u8],
    sensor: &str,
    map: &TopicMap,
    obs: &worldmodel::Observation,
    times: Times,
) -> Result<Sample, BagErrorKind> {
    let Some(msg_type) = msg_type else {
        return Err(mismatch(channel, sensor, obs.kind));
    };
    let kind = obs.kind;
    let stamp = |h: &msgs::Header| times.stamp_secs.unwrap_or(h.stamp.secs());
    let frames = |h: &msgs::Header, child: Option<&str>| -> Result<(), BagErrorKind> {
        frame_is(map, model, sensor, &h.frame_id, obs.from)?;
        if let Some(c) = child {
            frame_is(map, model, sensor, c, obs.to)?;
        }
        Ok(())
    };
    match (kind, msg_type) {
        (
            ObservationKind::Pose | ObservationKind::Position,
            MsgType::Odometry
            | MsgType::PoseStamped
            | MsgType::PoseWithCovarianceStamped
            | MsgType::TransformStamped,
        ) => {
            let Some(p) = posed(channel, msg_type, data)? else {
                return Err(mismatch(channel, sensor, kind));
            };
            frames(&p.header, p.child.as_deref())?;
            let pose = pose_of(&p.pose)?;
            let t = stamp(&p.header);
            let covariance = match p.covariance {
                Some(c) => pose_covariance_to_model(&c, &pose.rotation)?,
                None => None,
            };
            let (value, covariance) = if kind == ObservationKind::Pose {
                (Measurement::Pose(pose), covariance)
            } else {
                (
                    Measurement::Position(pose.translation.vector),
                    covariance.map(|c| c.view((0, 0), (3, 3)).into_owned()),
                )
            };
            let sample = Sample::new(t, sensor, value);
            Ok(match covariance {
                Some(c) => sample.with_covariance(c),
                None => sample,
            })
        }
        (ObservationKind::Position, MsgType::PointStamped) => {
            let m: msgs::PointStamped = decode(channel, data)?;
            frames(&m.header, None)?;
            let p = m.point;
            finite(&[p.x, p.y, p.z])?;
            Ok(Sample::new(
                stamp(&m.header),
                sensor,
                Measurement::Position(Vector3::new(p.x, p.y, p.z)),
            ))
        }
        (ObservationKind::Orientation | ObservationKind::Yaw, MsgType::Imu) => {
            let m: msgs::Imu = decode(channel, data)?;
            frames(&m.header, None)?;
            if m.orientation_covariance.0[0] == -1.0 {
                return Err(BagErrorKind::NoData(
                    "the Imu message has no orientation (covariance[0] = -1)".into(),
                ));
            }
            let q = m.orientation;
            finite(&[q.x, q.y, q.z, q.w])?;
            let rotation =
                unit_quaternion(q.x, q.y, q.z, q.w).map_err(BagErrorKind::NotNormalized)?;
            let covariance = rotation_covariance_to_model(&m.orientation_covariance.0, &rotation)?;
            let t = stamp(&m.header);
            let sample = if kind == ObservationKind::Orientation {
                let s = Sample::new(t, sensor, Measurement::Orientation(rotation));
                match covariance {
                    Some(c) => s.with_covariance(c),
                    None => s,
                }
            } else {
                // The yaw about the fixed z: its variance is Σ_zz of the message.
                let yaw = worldmodel::yaw_of(&Pose::from_parts(Translation3::identity(), rotation));
                let s = Sample::new(t, sensor, Measurement::Yaw(yaw));
                match covariance {
                    Some(_) => s.with_covariance(DMatrix::from_element(
                        1,
                        1,
                        m.orientation_covariance.0[8],
                    )),
                    None => s,
                }
            };
            Ok(sample)
        }
        (
            ObservationKind::State
            | ObservationKind::Yaw
            | ObservationKind::Distance
            | ObservationKind::Height,
            MsgType::JointState,
        ) => {
            let m: msgs::JointState = decode(channel, data)?;
            let (n, _) = value_dims(model, kind, obs.from, obs.to);
            if m.position.len() != n {
                return Err(BagErrorKind::ValueCount {
                    found: m.position.len(),
                    expected: n,
                });
            }
            finite(&m.position)?;
            let v = m.position.first().copied().unwrap_or(0.0);
            let value = match kind {
                ObservationKind::State => Measurement::State(m.position.clone()),
                ObservationKind::Yaw => Measurement::Yaw(v),
                ObservationKind::Distance => Measurement::Distance(v),
                _ => Measurement::Height(v),
            };
            Ok(Sample::new(stamp(&m.header), sensor, value))
        }
        _ => Err(mismatch(channel, sensor, kind)),
    }
}

/// Compares a `/tf_static` transform with the model's Static Connection between the two
/// frames; a difference over 1 mm or 1 mrad (or no such relation) is a warning naming both,
/// once per pair.
fn check_static(
    model: &Model,
    from: &str,
    to: &str,
    pose: &Pose,
    seen: &mut Vec<(String, String)>,
    warnings: &mut Vec<String>,
) {
    let key = (from.to_string(), to.to_string());
    if seen.contains(&key) {
        return;
    }
    seen.push(key);
    let relation = model
        .relation_between_names(from, to)
        .ok()
        .and_then(|id| model.relation(id));
    let Some(relation) = relation else {
        warnings.push(format!(
            "/tf_static {from} -> {to}: the model has no relation between them"
        ));
        return;
    };
    let RelationKind::Static { transform } = &relation.kind else {
        warnings.push(format!(
            "/tf_static {from} -> {to}: the model's relation is not a Static Connection"
        ));
        return;
    };
    // The model's relation may be declared the other way round.
    let model_pose = if model.frame_name(relation.from) == from {
        *transform
    } else {
        transform.inverse()
    };
    let dt = (model_pose.translation.vector - pose.translation.vector).norm();
    let dr = model_pose.rotation.angle_to(&pose.rotation);
    if dt > 1e-3 || dr > 1e-3 {
        let t = pose.translation.vector;
        let m = model_pose.translation.vector;
        warnings.push(format!(
            "/tf_static {from} -> {to} differs from the model's Static Connection: bag ({:.4}, {:.4}, {:.4}) m, model ({:.4}, {:.4}, {:.4}) m, rotation {dr:.4} rad apart",
            t.x, t.y, t.z, m.x, m.y, m.z
        ));
    }
}
