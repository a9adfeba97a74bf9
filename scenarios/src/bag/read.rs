//! Reading a bag (MCAP, `ros2` profile, CDR messages) into the rows of a [`SensorLog`]: the
//! same path a CSV log takes through `replay` and `calibrate`.

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use mcap::records::Record;
use worldmodel::Model;

use super::convert::convert;
use super::map::{BagMap, PoleMap, TopicMap};
use super::msgs;
use super::{CHANGES_TOPIC, EXACT_TIMES_ATTACHMENT, TRUTH_TOPIC};
use crate::offline::{LogEntry, SensorLog};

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
        crate::offline::write_first_errors(f, &self.0, "messages")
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
pub(super) enum Role {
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
pub(super) struct ChannelInfo {
    pub(super) topic: String,
    pub(super) schema: String,
    pub(super) message_encoding: String,
    pub(super) role: Role,
}

/// One row's times: arrival (the log time) and the message's stamp, and the batch flag.
#[derive(Clone, Copy, Debug)]
pub(super) struct Times {
    pub(super) arrival_secs: f64,
    pub(super) stamp_secs: Option<f64>,
    pub(super) batch: bool,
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

/// A sensor topic without a `pole` in the map takes the detection its channel carries (a
/// bag of ours, [`PoleMap::METADATA_KEY`]).
fn with_pole(role: Role, channel: &mcap::records::Channel) -> Result<Role, BagErrorKind> {
    match role {
        Role::Sensor {
            system,
            sensor,
            mut map,
        } => {
            if map.pole.is_none() {
                map.pole = PoleMap::from_channel_metadata(&channel.metadata).map_err(|e| {
                    BagErrorKind::Map(format!("channel metadata `{}`: {e}", PoleMap::METADATA_KEY))
                })?;
            }
            Ok(Role::Sensor {
                system,
                sensor,
                map,
            })
        }
        other => Ok(other),
    }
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
                let role = match resolve(model, map, &c.topic).and_then(|r| with_pole(r, &c)) {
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
