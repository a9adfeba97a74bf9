//! One message of a bag into log rows: by its channel's role and the mapped sensor's
//! observation kind, with the frame-id checks and the covariance conversions.

use nalgebra::{DMatrix, Matrix3, Translation3, UnitQuaternion, Vector3};
use worldmodel::{Measurement, Model, ObservationKind, Pose, RelationKind, Sample};

use super::map::TopicMap;
use super::msgs::{self, MsgType, PoseMsg};
use super::read::{BagErrorKind, ChannelInfo, Role, Times};
use crate::offline::{LogRecord, SensorLog, unit_quaternion, value_dims};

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
pub(super) fn convert(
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
