//! Writing bags: a sensor log's samples, truth and topology changes as ROS 2 messages
//! (`--record-bag`), and each view's estimates as `tf2_msgs/TFMessage` (`--out-mcap`).

use std::collections::{BTreeMap, HashMap};
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use anyhow::Context as _;
use nalgebra::DMatrix;
use worldmodel::{Measurement, Model, Pose};

use super::convert::pose_covariance_to_ros;
use super::map::PoleMap;
use super::msgs::{self, F64Array, Header, MsgType, PoseMsg, Quaternion, Time, Vector3};
use super::{CHANGES_TOPIC, EXACT_TIMES_ATTACHMENT, TRUTH_TOPIC};
use crate::offline::{LogRecord, LogWriter, SensorLog};

/// An MCAP writer with one channel per topic, the `ros2msg` schemas embedded, and the exact
/// `f64` times of every message kept for the attachment.
pub struct BagWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: HashMap<String, (u16, u32)>,
    metadata: HashMap<String, BTreeMap<String, String>>,
    schemas: HashMap<MsgType, u16>,
    exact: Vec<u8>,
    exact_times: bool,
    last_ns: u64,
}

impl<W: Write + Seek> BagWriter<W> {
    /// A writer on `out` (profile `ros2`, uncompressed chunks).
    ///
    /// # Errors
    /// The header cannot be written.
    pub fn new(out: W) -> anyhow::Result<Self> {
        Self::with_options(out, None, true)
    }

    /// A writer with chunks of about `chunk_bytes` (default 1 MiB) and, unless
    /// `exact_times` is false, the attachment of exact times (without it the bag is what
    /// another writer gives: times to the nanosecond).
    ///
    /// # Errors
    /// The header cannot be written.
    pub fn with_options(
        out: W,
        chunk_bytes: Option<u64>,
        exact_times: bool,
    ) -> anyhow::Result<Self> {
        let mut options = mcap::WriteOptions::new().profile("ros2").compression(None);
        if chunk_bytes.is_some() {
            options = options.chunk_size(chunk_bytes);
        }
        let writer = options.create(out).context("cannot start the MCAP file")?;
        Ok(Self {
            writer,
            channels: HashMap::new(),
            metadata: HashMap::new(),
            schemas: HashMap::new(),
            exact: Vec::new(),
            exact_times,
            last_ns: 0,
        })
    }

    /// Writes `msg` of `msg_type` on `topic` at `arrival_secs` (its log time), stamped
    /// `stamp_secs`; `batch` is kept for the replay.
    ///
    /// # Errors
    /// A time before 0 or not finite, or the file cannot be written.
    pub fn write<T: serde::Serialize>(
        &mut self,
        topic: &str,
        msg_type: MsgType,
        msg: &T,
        arrival_secs: f64,
        stamp_secs: f64,
        batch: bool,
    ) -> anyhow::Result<()> {
        let log_time = msgs::nanos(arrival_secs)
            .and_then(|ns| u64::try_from(ns).ok())
            .with_context(|| format!("log time {arrival_secs} s cannot be written"))?;
        let schema = match self.schemas.get(&msg_type) {
            Some(id) => *id,
            None => {
                let id = self.writer.add_schema(
                    msg_type.name(),
                    "ros2msg",
                    msg_type.schema().as_bytes(),
                )?;
                self.schemas.insert(msg_type, id);
                id
            }
        };
        let (channel, sequence) = match self.channels.get_mut(topic) {
            Some((id, seq)) => {
                *seq += 1;
                (*id, *seq)
            }
            None => {
                let metadata = self.metadata.get(topic).cloned().unwrap_or_default();
                let id = self.writer.add_channel(schema, topic, "cdr", &metadata)?;
                self.channels.insert(topic.to_string(), (id, 0));
                (id, 0)
            }
        };
        let data = msgs::encode(msg).context("cannot encode a message")?;
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence,
                log_time,
                publish_time: log_time,
            },
            &data,
        )?;
        self.exact.extend_from_slice(&arrival_secs.to_le_bytes());
        self.exact.extend_from_slice(&stamp_secs.to_le_bytes());
        self.exact.push(u8::from(batch));
        self.last_ns = self.last_ns.max(log_time);
        Ok(())
    }

    /// The metadata of `topic`'s channel, when it is created (by its first message).
    pub fn set_channel_metadata(&mut self, topic: &str, metadata: BTreeMap<String, String>) {
        self.metadata.insert(topic.to_string(), metadata);
    }

    /// Attaches the exact times and writes the summary.
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn finish(mut self) -> anyhow::Result<W> {
        if self.exact_times {
            self.attach_exact_times()?;
        }
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }

    fn attach_exact_times(&mut self) -> anyhow::Result<()> {
        self.writer.attach(&mcap::Attachment {
            log_time: self.last_ns,
            create_time: 0,
            name: EXACT_TIMES_ATTACHMENT.to_string(),
            media_type: "application/octet-stream".to_string(),
            data: std::borrow::Cow::Borrowed(&self.exact),
        })?;
        Ok(())
    }
}

fn header(stamp_secs: f64, frame_id: &str) -> anyhow::Result<Header> {
    Ok(Header {
        stamp: Time::from_secs(stamp_secs)
            .with_context(|| format!("stamp {stamp_secs} s cannot be written"))?,
        frame_id: frame_id.to_string(),
    })
}

fn pose_msg(p: &Pose) -> PoseMsg {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    PoseMsg {
        position: Vector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        },
        orientation: Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        },
    }
}

/// A truth row on [`TRUTH_TOPIC`]: one transform `from → to` at `t`.
fn write_truth<W: Write + Seek>(
    bag: &mut BagWriter<W>,
    t: f64,
    from: &str,
    to: &str,
    pose: &Pose,
) -> anyhow::Result<()> {
    let msg = msgs::TfMessage {
        transforms: vec![msgs::TransformStamped {
            header: header(t, from)?,
            child_frame_id: to.to_string(),
            transform: pose_msg(pose),
        }],
    };
    bag.write(TRUTH_TOPIC, MsgType::TfMessage, &msg, t, t, false)
}

/// A scan as `sensor_msgs/LaserScan` in `frame` (no return: `+inf`, as REP 117 says).
#[allow(clippy::cast_possible_truncation)] // the message's ranges are float32
fn scan_msg(scan: &worldmodel::LaserScan, frame: &str) -> anyhow::Result<msgs::LaserScanMsg> {
    let last = scan.ranges_m.len().saturating_sub(1);
    Ok(msgs::LaserScanMsg {
        header: header(scan.stamp_secs, frame)?,
        angle_min: scan.angle_min_rad as f32,
        angle_max: scan.angle_rad(last) as f32,
        angle_increment: scan.angle_increment_rad as f32,
        time_increment: 0.0,
        scan_time: 0.0,
        range_min: 0.0,
        range_max: f32::MAX,
        ranges: scan
            .ranges_m
            .iter()
            .map(|r| r.map_or(f32::INFINITY, |r| r as f32))
            .collect(),
        intensities: Vec::new(),
    })
}

/// The topic of a system's sensor, `/<system>/<sensor>`.
pub fn sensor_topic(system: &str, sensor: &str) -> String {
    format!("/{system}/{sensor}")
}

/// Writes a sensor log as a bag to `path`: every sample on `/<system>/<sensor>` (pose:
/// `PoseStamped`, or `PoseWithCovarianceStamped` with a covariance; position:
/// `PointStamped`; orientation: `Imu`; yaw, distance, height and state: `JointState` with
/// the sensor as the joint's name), frame ids the observation's frames; scan rows as
/// `LaserScan` with the pole detection's parameters in the channel's metadata
/// ([`PoleMap::METADATA_KEY`], so the bag replays without a map); truth on
/// `/truth/tf`; topology changes as `std_msgs/String` rows on `/model/changes`.
///
/// # Errors
/// A sample of a sensor the model does not have, or the file cannot be written.
pub fn write_log_bag(log: &SensorLog, model: &Model, path: &Path) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut bag = BagWriter::new(BufWriter::new(file))?;
    for entry in &log.entries {
        let t = entry.t_secs;
        match &entry.record {
            LogRecord::Sample {
                system,
                sample,
                batch,
            } => write_sample(&mut bag, model, system, sample, t, *batch)
                .with_context(|| format!("{}:{}", log.file, entry.line))?,
            LogRecord::Scan {
                scan,
                diameter_m,
                detection,
            } => {
                let frame = model
                    .observation_of(&scan.sensor)
                    .ok()
                    .and_then(|id| model.observation(id))
                    .map_or("", |o| model.frame_name(o.from));
                let topic = sensor_topic(&scan.receiver, &scan.sensor);
                let pole = PoleMap::new(*diameter_m, detection);
                bag.set_channel_metadata(&topic, pole.channel_metadata()?);
                bag.write(
                    &topic,
                    MsgType::LaserScan,
                    &scan_msg(scan, frame)?,
                    t,
                    scan.stamp_secs,
                    false,
                )?;
            }
            LogRecord::Truth { from, to, pose } => write_truth(&mut bag, t, from, to, pose)?,
            record @ (LogRecord::Remove { .. } | LogRecord::Add { .. }) => {
                let data = LogWriter::change_fields(record).with_context(|| {
                    format!("{}:{}: a change a bag cannot carry", log.file, entry.line)
                })?;
                bag.write(
                    CHANGES_TOPIC,
                    MsgType::String,
                    &msgs::StringMsg { data },
                    t,
                    t,
                    false,
                )?;
            }
        }
    }
    let mut out = bag.finish()?;
    out.flush()
        .with_context(|| format!("cannot write {}", path.display()))
}

fn write_sample<W: Write + Seek>(
    bag: &mut BagWriter<W>,
    model: &Model,
    system: &str,
    sample: &worldmodel::Sample,
    t: f64,
    batch: bool,
) -> anyhow::Result<()> {
    let sensor: &str = &sample.sensor;
    let obs = model
        .observation_of(sensor)
        .ok()
        .and_then(|id| model.observation(id))
        .with_context(|| format!("unknown sensor `{sensor}`"))?;
    let topic = sensor_topic(system, sensor);
    let from = model.frame_name(obs.from);
    let stamp = sample.stamp_secs;
    let h = header(stamp, from)?;
    let joint = |position: Vec<f64>| msgs::JointState {
        header: h.clone(),
        name: if position.len() == 1 {
            vec![sensor.to_string()]
        } else {
            (0..position.len())
                .map(|i| format!("{sensor}/{i}"))
                .collect()
        },
        position,
        velocity: Vec::new(),
        effort: Vec::new(),
    };
    match &sample.value {
        Measurement::Pose(p) => match &sample.covariance {
            Some(c) => {
                let msg = msgs::PoseWithCovarianceStamped {
                    header: h.clone(),
                    pose: msgs::PoseWithCovariance {
                        pose: pose_msg(p),
                        covariance: F64Array(pose_covariance_to_ros(c, &p.rotation)),
                    },
                };
                bag.write(
                    &topic,
                    MsgType::PoseWithCovarianceStamped,
                    &msg,
                    t,
                    stamp,
                    batch,
                )
            }
            None => {
                let msg = msgs::PoseStamped {
                    header: h.clone(),
                    pose: pose_msg(p),
                };
                bag.write(&topic, MsgType::PoseStamped, &msg, t, stamp, batch)
            }
        },
        Measurement::Position(v) => {
            let msg = msgs::PointStamped {
                header: h.clone(),
                point: Vector3 {
                    x: v.x,
                    y: v.y,
                    z: v.z,
                },
            };
            bag.write(&topic, MsgType::PointStamped, &msg, t, stamp, batch)
        }
        Measurement::Orientation(q) => {
            let mut unknown = [0.0; 9];
            unknown[0] = -1.0;
            let covariance = sample.covariance.as_ref().map_or([0.0; 9], |c| {
                let r = q.to_rotation_matrix().into_inner();
                let m = nalgebra::Matrix3::from_iterator(c.iter().copied());
                let ros = r * m * r.transpose();
                let mut out = [0.0; 9];
                for (i, v) in out.iter_mut().enumerate() {
                    *v = ros[(i / 3, i % 3)];
                }
                out
            });
            let msg = msgs::Imu {
                header: h.clone(),
                orientation: pose_msg(&Pose::from_parts(nalgebra::Translation3::identity(), *q))
                    .orientation,
                orientation_covariance: F64Array(covariance),
                angular_velocity: Vector3::default(),
                angular_velocity_covariance: F64Array(unknown),
                linear_acceleration: Vector3::default(),
                linear_acceleration_covariance: F64Array(unknown),
            };
            bag.write(&topic, MsgType::Imu, &msg, t, stamp, batch)
        }
        Measurement::Distance(v) | Measurement::Yaw(v) | Measurement::Height(v) => bag.write(
            &topic,
            MsgType::JointState,
            &joint(vec![*v]),
            t,
            stamp,
            batch,
        ),
        Measurement::State(q) => bag.write(
            &topic,
            MsgType::JointState,
            &joint(q.clone()),
            t,
            stamp,
            batch,
        ),
    }
}

/// The topic of a view's covariance of one frame: `/<system>/covariance/<frame>` (spaces as
/// `_`: ROS topic names have none).
pub fn covariance_topic(system: &str, frame: &str) -> String {
    format!("/{system}/covariance/{}", frame.replace(' ', "_"))
}

/// Writes each view's estimates (the rows `replay --out` writes) and the log's truth as a
/// bag: per view and time one `tf2_msgs/TFMessage` on `/<system>/tf` (`root → frame` for
/// every frame it has, frame ids the model's), a `PoseWithCovarianceStamped` per frame on
/// [`covariance_topic`] where the estimator has a covariance (converted from the model's
/// right perturbation in the frame, `[δt; δθ]`, to ROS's parent-frame axes:
/// `blockdiag(R, R) Σ blockdiag(R, R)ᵀ`), and the truth on `/truth/tf`.
///
/// # Errors
/// A malformed estimates row, or the file cannot be written.
pub fn write_estimates_bag(
    estimates_csv: &str,
    log: &SensorLog,
    path: &Path,
) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut bag = BagWriter::new(BufWriter::new(file))?;
    let root = estimates_csv
        .lines()
        .next()
        .and_then(|l| l.split('`').nth(1))
        .unwrap_or("Origin")
        .to_string();
    // Estimates and truth merged by time (truth first at equal times).
    let mut truth = log.entries.iter().filter_map(|e| match &e.record {
        LogRecord::Truth { from, to, pose } => Some((e.t_secs, from, to, pose)),
        _ => None,
    });
    let mut next_truth = truth.next();
    let mut pending: Option<(f64, String, Vec<msgs::TransformStamped>)> = None;
    let flush = |bag: &mut BagWriter<_>, p: Option<(f64, String, Vec<msgs::TransformStamped>)>| {
        if let Some((t, system, transforms)) = p {
            bag.write(
                &format!("/{system}/tf"),
                MsgType::TfMessage,
                &msgs::TfMessage { transforms },
                t,
                t,
                false,
            )?;
        }
        anyhow::Ok(())
    };
    for (i, line) in estimates_csv.lines().enumerate() {
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        let bad = || anyhow::anyhow!("estimates row {}: malformed", i + 1);
        if f.len() != 10 && f.len() != 46 {
            return Err(bad());
        }
        let v: Vec<f64> = f[3..]
            .iter()
            .map(|x| x.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        let t: f64 = f[0].parse().map_err(|_| bad())?;
        while let Some((tt, from, to, pose)) = next_truth
            && tt <= t
        {
            write_truth(&mut bag, tt, from, to, pose)?;
            next_truth = truth.next();
        }
        let (system, frame) = (f[1], f[2]);
        let rotation =
            crate::offline::unit_quaternion(v[3], v[4], v[5], v[6]).map_err(|_| bad())?;
        let pose = Pose::from_parts(nalgebra::Translation3::new(v[0], v[1], v[2]), rotation);
        let same = pending
            .as_ref()
            .is_some_and(|(pt, ps, _)| pt.to_bits() == t.to_bits() && ps == system);
        if !same {
            flush(&mut bag, pending.take())?;
            pending = Some((t, system.to_string(), Vec::new()));
        }
        if let Some((_, _, transforms)) = &mut pending {
            transforms.push(msgs::TransformStamped {
                header: header(t, &root)?,
                child_frame_id: frame.to_string(),
                transform: pose_msg(&pose),
            });
        }
        if v.len() == 43 {
            let c = DMatrix::from_row_slice(6, 6, &v[7..]);
            let r = rotation.to_rotation_matrix().into_inner();
            let mut j = DMatrix::<f64>::zeros(6, 6);
            j.view_mut((0, 0), (3, 3)).copy_from(&r);
            j.view_mut((3, 3), (3, 3)).copy_from(&r);
            let ros = &j * c * j.transpose();
            let mut cov = [0.0; 36];
            for (k, x) in cov.iter_mut().enumerate() {
                *x = ros[(k / 6, k % 6)];
            }
            let msg = msgs::PoseWithCovarianceStamped {
                header: header(t, &root)?,
                pose: msgs::PoseWithCovariance {
                    pose: pose_msg(&pose),
                    covariance: F64Array(cov),
                },
            };
            bag.write(
                &covariance_topic(system, frame),
                MsgType::PoseWithCovarianceStamped,
                &msg,
                t,
                t,
                false,
            )?;
        }
    }
    flush(&mut bag, pending.take())?;
    while let Some((tt, from, to, pose)) = next_truth {
        write_truth(&mut bag, tt, from, to, pose)?;
        next_truth = truth.next();
    }
    let mut out = bag.finish()?;
    out.flush()
        .with_context(|| format!("cannot write {}", path.display()))
}
