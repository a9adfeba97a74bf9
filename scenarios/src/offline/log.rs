//! The sensor log: CSV, one row per sample (or ground-truth pose, or topology change), in the
//! order an application handed them to the world model. Format: see the README section
//! "Sensor logs" and [`SensorLog`].

mod scan;

use std::fmt;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, Quaternion, Translation3, UnitQuaternion, Vector3};
use worldmodel::{
    FrameId, Measurement, Model, ObservationKind, PlacementDof, Pose, QUATERNION_NORM_TOLERANCE,
    RelationKind, Sample,
};

/// The first line the writer puts in every log (a comment; readers skip it).
pub const LOG_HEADER: &str =
    "# scenarios sensor log v1: t_secs,record,... (see README, Sensor logs)";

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
        const SHOWN: usize = 10;
        for (i, e) in self.0.iter().take(SHOWN).enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        if self.0.len() > SHOWN {
            write!(f, "\n... and {} more malformed rows", self.0.len() - SHOWN)?;
        }
        Ok(())
    }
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

// ---- writing ----

/// Appends `v` as a CSV field (shortest round-trip form: a written log reads back bit for bit).
fn push_number(line: &mut String, v: f64) {
    use std::fmt::Write as _;
    let _ = write!(line, ",{v}");
}

fn push_pose(line: &mut String, p: &Pose) {
    let t = p.translation.vector;
    let q = p.rotation.coords; // [x, y, z, w]
    for v in [t.x, t.y, t.z, q[0], q[1], q[2], q[3]] {
        push_number(line, v);
    }
}

/// The values of a measurement in log order.
fn push_measurement(line: &mut String, value: &Measurement) {
    match value {
        Measurement::Pose(p) => push_pose(line, p),
        Measurement::Position(v) => v.iter().for_each(|x| push_number(line, *x)),
        Measurement::Orientation(q) => q.coords.iter().for_each(|x| push_number(line, *x)),
        Measurement::Distance(d) | Measurement::Yaw(d) | Measurement::Height(d) => {
            push_number(line, *d)
        }
        Measurement::State(q) => q.iter().for_each(|x| push_number(line, *x)),
    }
}

/// Writes a sensor log as an application runs (`--record-log PATH`); a disabled writer
/// does nothing.
#[derive(Debug, Default)]
pub struct LogWriter {
    out: Option<(PathBuf, std::io::BufWriter<std::fs::File>)>,
    line: String,
    /// Whether the application writes its raw laser scans (`scan` rows) in place of their
    /// detections.
    scans: bool,
}

impl LogWriter {
    /// A writer that writes nothing.
    pub fn disabled() -> Self {
        Self::default()
    }

    /// A writer to `path` (created or truncated), with the header comment written.
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        use anyhow::Context as _;
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create the log {}", path.display()))?;
        let mut writer = Self {
            out: Some((path.to_path_buf(), std::io::BufWriter::new(file))),
            line: String::new(),
            scans: false,
        };
        writer.raw(LOG_HEADER)?;
        Ok(writer)
    }

    /// A writer to `path` if given, else a disabled one.
    pub fn maybe_create(path: Option<&Path>) -> anyhow::Result<Self> {
        path.map_or_else(|| Ok(Self::disabled()), Self::create)
    }

    /// Whether it writes.
    pub fn is_enabled(&self) -> bool {
        self.out.is_some()
    }

    fn raw(&mut self, text: &str) -> anyhow::Result<()> {
        use anyhow::Context as _;
        if let Some((path, out)) = &mut self.out {
            writeln!(out, "{text}").with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }

    fn emit(&mut self) -> anyhow::Result<()> {
        let line = std::mem::take(&mut self.line);
        let result = self.raw(&line);
        self.line = line;
        result
    }

    fn start(&mut self, t_secs: f64, record: &str) {
        self.line.clear();
        self.line.push_str(&format!("{t_secs},{record}"));
    }

    /// A sample `system` received at `t_secs` (`batch`: pushed with the other batch rows of
    /// this time and system in one call).
    pub fn sample(
        &mut self,
        t_secs: f64,
        system: &str,
        sample: &Sample,
        batch: bool,
    ) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        self.start(t_secs, if batch { "batch" } else { "sample" });
        self.line.push_str(&format!(",{system},{}", sample.sensor));
        push_number(&mut self.line, sample.stamp_secs);
        push_measurement(&mut self.line, &sample.value);
        if let Some(c) = &sample.covariance {
            for i in 0..c.nrows() {
                for j in 0..c.ncols() {
                    push_number(&mut self.line, c[(i, j)]);
                }
            }
        }
        self.emit()
    }

    /// The true `from_from_to` at `t_secs`.
    pub fn truth(&mut self, t_secs: f64, from: &str, to: &str, pose: &Pose) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        self.start(t_secs, "truth");
        self.line.push_str(&format!(",{from},{to}"));
        push_pose(&mut self.line, pose);
        self.emit()
    }

    /// The fields after `t_secs` of a topology change row (`remove,…` / `add,…`; a bag
    /// carries them as text). `None` for other records and a Dynamic Connection.
    pub(crate) fn change_fields(record: &LogRecord) -> Option<String> {
        let mut line = String::new();
        match record {
            LogRecord::Remove { from, to } => line.push_str(&format!("remove,{from},{to}")),
            LogRecord::Add { from, to, kind } => {
                line.push_str(&format!("add,{from},{to}"));
                match kind {
                    RelationKind::Static { transform } => {
                        line.push_str(",static");
                        push_pose(&mut line, transform);
                    }
                    RelationKind::Placement { dof, prior } => {
                        line.push_str(match dof {
                            PlacementDof::Planar => ",placement,planar",
                            PlacementDof::Full => ",placement,full",
                        });
                        if let Some(p) = prior {
                            push_pose(&mut line, p);
                        }
                    }
                    RelationKind::Dynamic { .. } => return None,
                }
            }
            _ => return None,
        }
        Some(line)
    }

    /// The relation `from → to` was removed at `t_secs`.
    pub fn remove(&mut self, t_secs: f64, from: &str, to: &str) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        self.start(t_secs, "remove");
        self.line.push_str(&format!(",{from},{to}"));
        self.emit()
    }

    /// The relation `from → to` of `kind` was added at `t_secs` (a Dynamic Connection
    /// cannot be written: an error).
    pub fn add(
        &mut self,
        t_secs: f64,
        from: &str,
        to: &str,
        kind: &RelationKind,
    ) -> anyhow::Result<()> {
        if !self.is_enabled() {
            return Ok(());
        }
        let record = LogRecord::Add {
            from: from.to_string(),
            to: to.to_string(),
            kind: kind.clone(),
        };
        let Some(fields) = Self::change_fields(&record) else {
            anyhow::bail!("the sensor log cannot carry the Dynamic Connection {from} -> {to}")
        };
        self.line.clear();
        self.line.push_str(&format!("{t_secs},{fields}"));
        self.emit()
    }

    /// Flushes the file.
    pub fn finish(&mut self) -> anyhow::Result<()> {
        use anyhow::Context as _;
        if let Some((path, out)) = &mut self.out {
            out.flush()
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        Ok(())
    }
}

/// The logical relations of a model, for finding the topology changes an application made
/// (see [`LogWriter::changes`]).
pub(crate) type RelationSnapshot = Vec<(worldmodel::RelationId, String, String, RelationKind)>;

/// The relations of `model` now.
pub(crate) fn snapshot(model: &Model) -> RelationSnapshot {
    model
        .relations()
        .map(|(id, r)| {
            (
                id,
                model.frame_name(r.from).to_string(),
                model.frame_name(r.to).to_string(),
                r.kind.clone(),
            )
        })
        .collect()
}

impl LogWriter {
    /// Writes the topology changes between two snapshots at `t_secs`: removals first, then
    /// additions (the order of a grasp, which replaces one placement by another).
    pub(crate) fn changes(
        &mut self,
        t_secs: f64,
        before: &RelationSnapshot,
        after: &RelationSnapshot,
    ) -> anyhow::Result<()> {
        for (id, from, to, _) in before {
            if !after.iter().any(|(a, ..)| a == id) {
                self.remove(t_secs, from, to)?;
            }
        }
        for (id, from, to, kind) in after {
            if !before.iter().any(|(b, ..)| b == id) {
                self.add(t_secs, from, to, kind)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    const MODEL: &str = r#"
[model]
systems = ["robot"]
frames = ["Origin", "Start", "Robot", "Sender"]
[[model.relations]]
kind = "static"
from = "Origin"
to = "Sender"
transform = { translation = [1.0, 0.0, 0.0] }
[[model.relations]]
kind = "placement"
from = "Origin"
to = "Start"
dof = "planar"
[[model.relations]]
kind = "dynamic"
from = "Start"
to = "Robot"
motion = "omni_base"
[[model.observations]]
sensor = "odometry"
kind = "pose"
from = "Start"
to = "Robot"
noise = [0.01, 0.01, 0.01, 0.01, 0.01, 0.01]
systems = ["robot"]
[[model.observations]]
sensor = "range"
kind = "distance"
from = "Sender"
to = "Robot"
noise = [0.05]
systems = ["robot"]
"#;

    fn model() -> Model {
        worldmodel::parse_model(MODEL, "m.toml").unwrap()
    }

    fn first_error(text: &str) -> LogError {
        SensorLog::parse(text, "log.csv", &model())
            .unwrap_err()
            .first()
            .unwrap()
            .clone()
    }

    #[test]
    fn a_written_log_reads_back_bit_for_bit() {
        let path = std::env::temp_dir().join("offline_log_roundtrip.csv");
        let mut w = LogWriter::create(&path).unwrap();
        let odometry = Sample::new(
            0.1,
            "odometry",
            Measurement::Pose(Pose::from_parts(
                Translation3::new(0.1, -1.0 / 3.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7),
            )),
        );
        let range = Sample::new(
            0.1 + 1e-17,
            "range",
            Measurement::Distance(std::f64::consts::PI),
        )
        .with_covariance(DMatrix::from_element(1, 1, 0.0025));
        w.sample(0.1, "robot", &odometry, false).unwrap();
        w.sample(0.12, "robot", &range, true).unwrap();
        w.truth(0.12, "Origin", "Start", &Pose::translation(-2.0, 7.0, 0.0))
            .unwrap();
        w.remove(0.2, "Origin", "Start").unwrap();
        let kind = RelationKind::Placement {
            dof: PlacementDof::Full,
            prior: Some(Pose::translation(0.5, 0.25, 1e-300)),
        };
        w.add(0.2, "Origin", "Start", &kind).unwrap();
        w.finish().unwrap();
        let log = SensorLog::read(&path, &model()).unwrap();
        assert_eq!(log.entries.len(), 5);
        let LogRecord::Sample { sample, batch, .. } = &log.entries[0].record else {
            panic!()
        };
        assert!(!batch);
        assert_eq!(sample, &odometry);
        let LogRecord::Sample { sample, batch, .. } = &log.entries[1].record else {
            panic!()
        };
        assert!(batch);
        assert_eq!(sample.stamp_secs.to_bits(), (0.1f64 + 1e-17).to_bits());
        assert_eq!(sample, &range);
        assert_eq!(
            log.entries[4].record,
            LogRecord::Add {
                from: "Origin".into(),
                to: "Start".into(),
                kind
            }
        );
        assert_eq!(log.entries[4].line, 6);
    }

    #[test]
    fn malformed_rows_name_line_and_column() {
        let e = first_error("0.1,sample,robot,compass,0.1,0.3\n");
        assert_eq!((e.line, e.column), (1, 18));
        assert_eq!(e.kind, LogErrorKind::UnknownSensor("compass".into()));

        let e = first_error("# c\n0.1,sample,robot,range,0.1,1.0,2.0,3.0\n");
        assert_eq!((e.line, e.column), (2, 32));
        assert!(matches!(e.kind, LogErrorKind::ColumnCount { found: 3, .. }));

        let e = first_error("0.1,sample,robot,range,0.1,NaN\n");
        assert_eq!((e.line, e.column), (1, 28));
        assert_eq!(e.kind, LogErrorKind::NonFinite("NaN".into()));

        let e = first_error("0.1,sample,robot,range,0.1,abc\n");
        assert_eq!(e.kind, LogErrorKind::NotANumber("abc".into()));

        let e = first_error("0.2,sample,robot,range,0.2,1.0\n0.1,sample,robot,range,0.1,1.0\n");
        assert_eq!((e.line, e.column), (2, 1));
        assert!(matches!(e.kind, LogErrorKind::TimeBackwards { .. }));

        let e = first_error("0.1,sample,other,range,0.1,1.0\n");
        assert_eq!(e.column, 12);
        assert!(matches!(e.kind, LogErrorKind::SensorNotInSystem { .. }));

        let e = first_error("0.1,truth,Origin,Nowhere,0,0,0,0,0,0,1\n");
        assert_eq!(e.kind, LogErrorKind::UnknownFrame("Nowhere".into()));

        let e = first_error("0.1,sample,robot,odometry,0.1,0,0,0,0,0,0,2\n");
        assert_eq!(e.kind, LogErrorKind::NotNormalized(2.0));

        let e = first_error("0.1,sample,robot,range,0.1,1.0,-1.0\n");
        assert_eq!(e.column, 32);
        assert_eq!(
            e.kind,
            LogErrorKind::CovarianceNotPositiveDefinite("range".into())
        );

        let e = first_error("0.1,jump,robot\n");
        assert_eq!(
            (e.column, &e.kind),
            (5, &LogErrorKind::UnknownRecord("jump".into()))
        );
        assert_eq!(
            e.to_string(),
            "log.csv:1:5: unknown record `jump` (expected sample, batch, scan, truth, remove or add)"
        );
    }

    #[test]
    fn an_empty_log_is_an_error() {
        let e = first_error("# only a comment\n\n");
        assert_eq!(e.kind, LogErrorKind::Empty);
        assert_eq!(e.to_string(), "log.csv: the log has no rows");
    }

    #[test]
    fn a_malformed_row_loses_nothing_else() {
        let text = "0.1,sample,robot,range,0.1,1.0\n0.2,sample,robot,range,0.2,x\n0.3,sample,robot,range,0.3,1.5\n";
        let (log, errors) = SensorLog::parse_lenient(text, "log.csv", &model());
        assert_eq!(errors.len(), 1);
        assert_eq!(errors[0].line, 2);
        assert_eq!(log.entries.len(), 2);
        assert_eq!(log.entries[1].line, 3);
        // The strict parse reports every malformed row, not only the first.
        let text = "0.1,sample,robot,range,0.1,x\n0.2,sample,robot,range,0.2,y\n";
        assert_eq!(
            SensorLog::parse(text, "log.csv", &model())
                .unwrap_err()
                .0
                .len(),
            2
        );
    }
}
