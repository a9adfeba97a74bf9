//! The sensor log: CSV, one row per sample (or ground-truth pose, or topology change), in the
//! order an application handed them to the world model. Format: see the README section
//! "Sensor logs" and [`SensorLog`].

mod scan;

use std::fmt;
use std::path::Path;

use nalgebra::{DMatrix, Quaternion, Translation3, UnitQuaternion, Vector3};
use worldmodel::{
    FrameId, Measurement, Model, ObservationKind, PlacementDof, Pose, QUATERNION_NORM_TOLERANCE,
    RelationKind, Sample,
};

/// The first line the writer puts in every log (a comment; readers skip it).
pub const LOG_HEADER: &str =
    "# scenarios sensor log v1: t_secs,record,... (see README, Sensor logs)";

/// The comment after the header that names the scenario file a log was recorded with;
/// `replay` and `calibrate` read the model from it when `--scenario` is not given.
pub const SCENARIO_COMMENT: &str = "# scenario: ";

/// What one row of a log says.
#[derive(Clone, Debug, PartialEq)]
pub enum LogRecord {
    /// A sample `system` received. `batch`: pushed together with the neighbouring `batch`
    /// rows of the same time and system (one [`worldmodel::World::push_samples`] call).
    Sample {
        /// The receiving system.
        system: String,
        /// The sample (its `stamp_secs` is the measurement time).
        sample: Sample,
        /// Whether it belongs to a batch.
        batch: bool,
    },
    /// A laser scan `scan.receiver` received (a bag's `sensor_msgs/LaserScan`); replaying it
    /// runs the application's pole detection ([`worldmodel::pole_sample`]), whose result is
    /// a position sample of `scan.sensor`. A CSV log carries them as `scan` rows when the run
    /// recorded its scans (`--record-bag`), else the detections.
    Scan {
        /// The scan (its sensor, receiver, stamp).
        scan: worldmodel::LaserScan,
        /// The pole's diameter, m.
        diameter_m: f64,
        /// The detection's parameters.
        detection: worldmodel::PoleDetectionConfig,
    },
    /// The true `from_from_to` at the row's time: what an estimate of `from → to` stands
    /// for (for a Start Position: the true odometry frame).
    Truth {
        /// Reference frame.
        from: String,
        /// Frame whose pose is given.
        to: String,
        /// `from_from_to`.
        pose: Pose,
    },
    /// The logical relation between two frames was removed.
    Remove {
        /// Parent frame.
        from: String,
        /// Child frame.
        to: String,
    },
    /// A logical relation was added (a static connection or a placement).
    Add {
        /// Parent frame.
        from: String,
        /// Child frame.
        to: String,
        /// Its kind.
        kind: RelationKind,
    },
}

/// One row of a log: the time it happened (arrival time for a sample), its line, its record.
#[derive(Clone, Debug, PartialEq)]
pub struct LogEntry {
    /// When the row happened, seconds (never decreasing through a log).
    pub t_secs: f64,
    /// Its line in the file (1-based).
    pub line: usize,
    /// What it says.
    pub record: LogRecord,
}

/// A parsed sensor log.
///
/// Rows (`#` starts a comment line; blank lines and a header line starting `t_secs` are
/// skipped; fields are separated by commas, names trimmed):
///
/// ```text
/// t_secs,sample,SYSTEM,SENSOR,STAMP_SECS,V1,...,Vn[,C11,...,Cdd]
/// t_secs,batch,SYSTEM,SENSOR,STAMP_SECS,V1,...,Vn[,C11,...,Cdd]
/// t_secs,truth,FROM,TO,X,Y,Z,QX,QY,QZ,QW
/// t_secs,remove,FROM,TO
/// t_secs,add,FROM,TO,static,X,Y,Z,QX,QY,QZ,QW
/// t_secs,add,FROM,TO,placement,planar|full[,X,Y,Z,QX,QY,QZ,QW]
/// t_secs,scan,SYSTEM,SENSOR,STAMP_SECS,DIAMETER,RADIUS,GAP,TOLERANCE,MIN_POINTS,ANGLE_MIN,STEP,R1,...,Rn
/// ```
///
/// Values per observation kind: pose 7 (x y z qx qy qz qw), position 3, orientation 4
/// (qx qy qz qw), distance / yaw / height 1, state one per position variable of the observed
/// Dynamic Connection; the optional covariance is row-major d × d over the residual
/// (pose 6: x y z and a rotation vector; position and orientation 3; state n; others 1).
///
/// # Example
/// ```
/// let model = worldmodel::parse_model(r#"
/// [model]
/// systems = ["robot"]
/// frames = ["Origin", "Sender", "Robot"]
/// [[model.relations]]
/// kind = "static"
/// from = "Origin"
/// to = "Sender"
/// transform = { translation = [1.0, 0.0, 0.0] }
/// [[model.observations]]
/// sensor = "range"
/// kind = "distance"
/// from = "Sender"
/// to = "Robot"
/// noise = [0.05]
/// systems = ["robot"]
/// "#, "model.toml")?;
/// let log = scenarios::SensorLog::parse("0.5,sample,robot,range,0.5,2.0\n", "log.csv", &model)?;
/// assert_eq!(log.samples(), 1);
/// let err = scenarios::SensorLog::parse("0.5,sample,robot,range,0.5,2.0,1.0,3\n", "log.csv", &model)
///     .unwrap_err();
/// assert_eq!(err.to_string(), "log.csv:1:32: sensor `range` (distance): 3 values, expected 1 (or 2 with its covariance)");
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SensorLog {
    /// The file name used in errors.
    pub file: String,
    /// The rows in file order.
    pub entries: Vec<LogEntry>,
}

/// What is wrong with one row of a log.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LogErrorKind {
    /// The file could not be read.
    #[error("cannot read the log: {0}")]
    Io(String),
    /// The log has no rows.
    #[error("the log has no rows")]
    Empty,
    /// The second field is not a known record.
    #[error("unknown record `{0}` (expected sample, batch, scan, truth, remove or add)")]
    UnknownRecord(String),
    /// A sample of a sensor the model has no observation for.
    #[error("unknown sensor `{0}`: no observation of the model")]
    UnknownSensor(String),
    /// A sample for a system the model does not have, or whose view the sensor does not reach.
    #[error("sensor `{sensor}` does not reach system `{system}`")]
    SensorNotInSystem {
        /// The sensor.
        sensor: String,
        /// The system named in the row.
        system: String,
    },
    /// A frame the model does not have.
    #[error("unknown frame `{0}`")]
    UnknownFrame(String),
    /// Too few or too many fields.
    #[error("{what}: {found} values, expected {expected}")]
    ColumnCount {
        /// What the row is (e.g. the sensor and its kind).
        what: String,
        /// How many values were found.
        found: usize,
        /// What was expected.
        expected: String,
    },
    /// A field that is not a number.
    #[error("`{0}` is not a number")]
    NotANumber(String),
    /// A NaN or infinite value.
    #[error("non-finite value `{0}`")]
    NonFinite(String),
    /// The row's time is before the previous row's.
    #[error("time goes backwards: {t_secs} s after {previous_secs} s")]
    TimeBackwards {
        /// This row's time.
        t_secs: f64,
        /// The previous row's time.
        previous_secs: f64,
    },
    /// A quaternion far from unit norm.
    #[error("quaternion is not normalized (|q| = {0})")]
    NotNormalized(f64),
    /// A covariance that is not symmetric positive definite.
    #[error("the covariance of sensor `{0}` is not symmetric positive definite")]
    CovarianceNotPositiveDefinite(String),
    /// A scan row of a sensor that is not a position observation (the pole detection's
    /// result is a position sample).
    #[error(
        "sensor `{sensor}` ({kind}) cannot take a laser scan: its detection is a position sample"
    )]
    ScanOfNonPosition {
        /// The sensor.
        sensor: String,
        /// Its observation kind.
        kind: String,
    },
    /// A relation kind the log cannot carry.
    #[error("cannot add `{0}` (only static and placement)")]
    UnsupportedRelation(String),
}

/// A malformed row: the file, line and column (1-based, of the culprit field) and what.
#[derive(Clone, Debug, PartialEq)]
pub struct LogError {
    /// The file.
    pub file: String,
    /// Line, 1-based (0: the file as a whole).
    pub line: usize,
    /// Column of the culprit field, 1-based (0: the row or file as a whole).
    pub column: usize,
    /// What is wrong.
    pub kind: LogErrorKind,
}

impl fmt::Display for LogError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            write!(f, "{}: {}", self.file, self.kind)
        } else {
            write!(
                f,
                "{}:{}:{}: {}",
                self.file, self.line, self.column, self.kind
            )
        }
    }
}

impl std::error::Error for LogError {}

/// Every malformed row of a log (at least one).
#[derive(Clone, Debug, PartialEq)]
pub struct LogErrors(pub Vec<LogError>);

impl LogErrors {
    /// The first error.
    pub fn first(&self) -> Option<&LogError> {
        self.0.first()
    }
}

impl fmt::Display for LogErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write_first_errors(f, &self.0, "rows")
    }
}

/// The first ten of `errors`, one a line, then how many more malformed `what` there are.
pub(crate) fn write_first_errors<E: fmt::Display>(
    f: &mut fmt::Formatter<'_>,
    errors: &[E],
    what: &str,
) -> fmt::Result {
    const SHOWN: usize = 10;
    for (i, e) in errors.iter().take(SHOWN).enumerate() {
        if i > 0 {
            writeln!(f)?;
        }
        write!(f, "{e}")?;
    }
    if errors.len() > SHOWN {
        write!(
            f,
            "\n... and {} more malformed {what}",
            errors.len() - SHOWN
        )?;
    }
    Ok(())
}

impl std::error::Error for LogErrors {}

/// One field of a row and the column it starts at.
struct Field<'a> {
    text: &'a str,
    column: usize,
}

/// Splits a line at commas, trimming each field, with 1-based start columns.
fn fields(line: &str) -> Vec<Field<'_>> {
    let mut out = Vec::new();
    let mut start = 0;
    for part in line.split(',') {
        let lead = part.len() - part.trim_start().len();
        out.push(Field {
            text: part.trim(),
            column: line[..start + lead].chars().count() + 1,
        });
        start += part.len() + 1;
    }
    out
}

/// A row failure: the column and the kind.
type RowError = (usize, LogErrorKind);

fn number(field: &Field<'_>) -> Result<f64, RowError> {
    let value: f64 = field.text.parse().map_err(|_| {
        (
            field.column,
            LogErrorKind::NotANumber(field.text.to_string()),
        )
    })?;
    if value.is_finite() {
        Ok(value)
    } else {
        Err((
            field.column,
            LogErrorKind::NonFinite(field.text.to_string()),
        ))
    }
}

fn numbers(fields: &[Field<'_>]) -> Result<Vec<f64>, RowError> {
    fields.iter().map(number).collect()
}

/// A unit quaternion from `[x, y, z, w]`: taken as written when within 1e-9 of unit norm
/// (so a written log reads back bit for bit), normalized within the model's tolerance,
/// refused beyond.
fn rotation(xyzw: &[f64], column: usize) -> Result<UnitQuaternion<f64>, RowError> {
    unit_quaternion(xyzw[0], xyzw[1], xyzw[2], xyzw[3])
        .map_err(|norm| (column, LogErrorKind::NotNormalized(norm)))
}

/// The unit quaternion `x, y, z, w` as [`rotation`] takes it (a bag's too); `Err(|q|)` when
/// off unit norm beyond the model's tolerance.
pub(crate) fn unit_quaternion(x: f64, y: f64, z: f64, w: f64) -> Result<UnitQuaternion<f64>, f64> {
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if (norm - 1.0).abs() <= 1e-9 {
        Ok(UnitQuaternion::new_unchecked(q))
    } else if (norm - 1.0).abs() <= QUATERNION_NORM_TOLERANCE {
        Ok(UnitQuaternion::new_normalize(q))
    } else {
        Err(norm)
    }
}

fn pose(values: &[f64], column: usize) -> Result<Pose, RowError> {
    Ok(Pose::from_parts(
        Translation3::new(values[0], values[1], values[2]),
        rotation(&values[3..7], column)?,
    ))
}

fn frame<'a>(model: &Model, field: &Field<'a>) -> Result<&'a str, RowError> {
    model.frame(field.text).map(|_| field.text).map_err(|_| {
        (
            field.column,
            LogErrorKind::UnknownFrame(field.text.to_string()),
        )
    })
}

/// The number of values and of residual components a sample of `kind` has.
pub(crate) fn value_dims(
    model: &Model,
    kind: ObservationKind,
    from: FrameId,
    to: FrameId,
) -> (usize, usize) {
    match kind {
        ObservationKind::Pose => (7, 6),
        ObservationKind::Position => (3, 3),
        ObservationKind::Orientation => (4, 3),
        ObservationKind::Distance | ObservationKind::Yaw | ObservationKind::Height => (1, 1),
        ObservationKind::State => {
            let n = model
                .relation_between(from, to)
                .and_then(|id| model.relation(id))
                .map_or(0, |r| match &r.kind {
                    RelationKind::Dynamic { motion } => motion.position_dim(),
                    _ => 0,
                });
            (n, n)
        }
    }
}

fn measurement(kind: ObservationKind, v: &[f64], column: usize) -> Result<Measurement, RowError> {
    Ok(match kind {
        ObservationKind::Pose => Measurement::Pose(pose(v, column)?),
        ObservationKind::Position => Measurement::Position(Vector3::new(v[0], v[1], v[2])),
        ObservationKind::Orientation => Measurement::Orientation(rotation(v, column)?),
        ObservationKind::Distance => Measurement::Distance(v[0]),
        ObservationKind::Yaw => Measurement::Yaw(v[0]),
        ObservationKind::Height => Measurement::Height(v[0]),
        ObservationKind::State => Measurement::State(v.to_vec()),
    })
}

/// The observation of the sensor named in `sensor`, which must reach the system named in
/// `system`.
fn observation_in<'m>(
    model: &'m Model,
    system: &Field<'_>,
    sensor: &Field<'_>,
) -> Result<&'m worldmodel::Observation, RowError> {
    let unknown = || {
        (
            sensor.column,
            LogErrorKind::UnknownSensor(sensor.text.to_string()),
        )
    };
    let id = model.observation_of(sensor.text).map_err(|_| unknown())?;
    let observation = model.observation(id).ok_or_else(unknown)?;
    if !observation.systems.iter().any(|s| s == system.text) {
        return Err((
            system.column,
            LogErrorKind::SensorNotInSystem {
                sensor: sensor.text.to_string(),
                system: system.text.to_string(),
            },
        ));
    }
    Ok(observation)
}

fn sample_row(model: &Model, f: &[Field<'_>], batch: bool) -> Result<LogRecord, RowError> {
    let row_end = f.last().map_or(1, |x| x.column);
    if f.len() < 6 {
        return Err((
            row_end,
            LogErrorKind::ColumnCount {
                what: "sample".to_string(),
                found: f.len().saturating_sub(5),
                expected: "SYSTEM, SENSOR, STAMP_SECS and the values".to_string(),
            },
        ));
    }
    let (system, sensor) = (&f[2], &f[3]);
    let observation = observation_in(model, system, sensor)?;
    let stamp_secs = number(&f[4])?;
    let values = &f[5..];
    let (n, d) = value_dims(model, observation.kind, observation.from, observation.to);
    if values.len() != n && values.len() != n + d * d {
        let culprit = values.get(n).unwrap_or(&f[f.len() - 1]).column;
        return Err((
            culprit,
            LogErrorKind::ColumnCount {
                what: format!("sensor `{}` ({})", sensor.text, observation.kind.name()),
                found: values.len(),
                expected: format!("{n} (or {} with its covariance)", n + d * d),
            },
        ));
    }
    let v = numbers(values)?;
    let value = measurement(observation.kind, &v[..n], values[0].column)?;
    let mut sample = Sample::new(stamp_secs, sensor.text, value);
    if v.len() > n {
        let covariance = DMatrix::from_row_slice(d, d, &v[n..]);
        let symmetric = (&covariance - covariance.transpose()).amax() <= 1e-12 * covariance.amax();
        if !symmetric || covariance.clone().cholesky().is_none() {
            return Err((
                values[n].column,
                LogErrorKind::CovarianceNotPositiveDefinite(sensor.text.to_string()),
            ));
        }
        sample = sample.with_covariance(covariance);
    }
    Ok(LogRecord::Sample {
        system: system.text.to_string(),
        sample,
        batch,
    })
}

fn expect_count(f: &[Field<'_>], what: &str, counts: &[usize]) -> Result<(), RowError> {
    if counts.contains(&f.len()) {
        return Ok(());
    }
    let culprit = f
        .get(counts.iter().copied().min().unwrap_or(0))
        .or(f.last())
        .map_or(1, |x| x.column);
    let expected: Vec<String> = counts.iter().map(|c| (c - 2).to_string()).collect();
    Err((
        culprit,
        LogErrorKind::ColumnCount {
            what: what.to_string(),
            found: f.len().saturating_sub(2),
            expected: expected.join(" or "),
        },
    ))
}

fn row(model: &Model, f: &[Field<'_>]) -> Result<(f64, LogRecord), RowError> {
    let t_secs = number(&f[0])?;
    let Some(record) = f.get(1) else {
        return Err((
            f[0].column,
            LogErrorKind::ColumnCount {
                what: "row".to_string(),
                found: 0,
                expected: "a record after the time".to_string(),
            },
        ));
    };
    let parsed = match record.text {
        "sample" => sample_row(model, f, false)?,
        "batch" => sample_row(model, f, true)?,
        "scan" => scan::scan_row(model, f)?,
        "truth" => {
            expect_count(f, "truth", &[11])?;
            let (from, to) = (frame(model, &f[2])?, frame(model, &f[3])?);
            let v = numbers(&f[4..])?;
            LogRecord::Truth {
                from: from.to_string(),
                to: to.to_string(),
                pose: pose(&v, f[7].column)?,
            }
        }
        "remove" => {
            expect_count(f, "remove", &[4])?;
            LogRecord::Remove {
                from: frame(model, &f[2])?.to_string(),
                to: frame(model, &f[3])?.to_string(),
            }
        }
        "add" => {
            if f.len() < 5 {
                expect_count(f, "add", &[5])?;
            }
            let (from, to) = (frame(model, &f[2])?, frame(model, &f[3])?);
            let kind = match f[4].text {
                "static" => {
                    expect_count(f, "add static", &[12])?;
                    let v = numbers(&f[5..])?;
                    RelationKind::Static {
                        transform: pose(&v, f[8].column)?,
                    }
                }
                "placement" => {
                    expect_count(f, "add placement", &[6, 13])?;
                    let dof = match f[5].text {
                        "planar" => PlacementDof::Planar,
                        "full" => PlacementDof::Full,
                        other => {
                            return Err((
                                f[5].column,
                                LogErrorKind::UnsupportedRelation(format!("placement {other}")),
                            ));
                        }
                    };
                    let prior = if f.len() == 13 {
                        Some(pose(&numbers(&f[6..])?, f[9].column)?)
                    } else {
                        None
                    };
                    RelationKind::Placement { dof, prior }
                }
                other => {
                    return Err((
                        f[4].column,
                        LogErrorKind::UnsupportedRelation(other.to_string()),
                    ));
                }
            };
            LogRecord::Add {
                from: from.to_string(),
                to: to.to_string(),
                kind,
            }
        }
        other => {
            return Err((
                record.column,
                LogErrorKind::UnknownRecord(other.to_string()),
            ));
        }
    };
    Ok((t_secs, parsed))
}

impl SensorLog {
    /// Parses a log against `model` (sensors, their kinds and systems, frames). Every
    /// malformed row is reported ([`LogErrors`], each naming file:line:column); an empty log
    /// is an error.
    pub fn parse(text: &str, file: &str, model: &Model) -> Result<SensorLog, LogErrors> {
        let (log, errors) = Self::parse_lenient(text, file, model);
        if errors.is_empty() {
            Ok(log)
        } else {
            Err(LogErrors(errors))
        }
    }

    /// Parses a log, keeping every well-formed row and returning the malformed ones' errors
    /// beside it (a malformed row loses nothing else; a row whose time goes backwards is
    /// dropped).
    pub fn parse_lenient(text: &str, file: &str, model: &Model) -> (SensorLog, Vec<LogError>) {
        let mut log = SensorLog {
            file: file.to_string(),
            entries: Vec::new(),
        };
        let mut errors = Vec::new();
        let mut previous_secs = f64::NEG_INFINITY;
        for (index, line) in text.lines().enumerate() {
            let trimmed = line.trim();
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let f = fields(line);
            if f[0].text == "t_secs" {
                continue;
            }
            let error = |(column, kind): RowError| LogError {
                file: file.to_string(),
                line: index + 1,
                column,
                kind,
            };
            match row(model, &f) {
                Ok((t_secs, _)) if t_secs < previous_secs => {
                    errors.push(error((
                        f[0].column,
                        LogErrorKind::TimeBackwards {
                            t_secs,
                            previous_secs,
                        },
                    )));
                }
                Ok((t_secs, record)) => {
                    previous_secs = t_secs;
                    log.entries.push(LogEntry {
                        t_secs,
                        line: index + 1,
                        record,
                    });
                }
                Err(e) => errors.push(error(e)),
            }
        }
        if log.entries.is_empty() && errors.is_empty() {
            errors.push(LogError {
                file: file.to_string(),
                line: 0,
                column: 0,
                kind: LogErrorKind::Empty,
            });
        }
        (log, errors)
    }

    /// Reads and parses a log file; see [`Self::parse`].
    pub fn read(path: &Path, model: &Model) -> Result<SensorLog, LogErrors> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| {
            LogErrors(vec![LogError {
                file: file.clone(),
                line: 0,
                column: 0,
                kind: LogErrorKind::Io(e.to_string()),
            }])
        })?;
        Self::parse(&text, &file, model)
    }

    /// How many sample rows it has.
    pub fn samples(&self) -> usize {
        self.entries
            .iter()
            .filter(|e| matches!(e.record, LogRecord::Sample { .. }))
            .count()
    }

    /// Whether it has ground-truth rows.
    pub fn has_truth(&self) -> bool {
        self.entries
            .iter()
            .any(|e| matches!(e.record, LogRecord::Truth { .. }))
    }
}

mod write;
pub use write::LogWriter;
pub(crate) use write::snapshot;

#[cfg(test)]
mod tests;
