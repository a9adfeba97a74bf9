//! The `scan` row: a raw laser scan and the pole detection's parameters, which the replay
//! runs ([`worldmodel::pole_sample`]). Written in place of the detections when a run records
//! its scans (`--record-bag`).
//!
//! ```text
//! t_secs,scan,SYSTEM,SENSOR,STAMP_SECS,DIAMETER,RADIUS,GAP,TOLERANCE,MIN_POINTS,ANGLE_MIN,STEP,R1,...,Rn
//! ```
//!
//! `Ri` empty: no return. Angles and ranges are written as `sensor_msgs/LaserScan` carries
//! them (float32), so a scan row and its bag message read back to the same scan bit for bit.

use worldmodel::{LaserScan, ObservationKind, PoleDetectionConfig};

use super::{Field, LogErrorKind, LogRecord, LogWriter, RowError, number, observation_in};

/// Fields before the ranges.
const FIXED: usize = 12;

/// `x` as the float32 of a `sensor_msgs/LaserScan`.
#[allow(clippy::cast_possible_truncation)] // float32 is the message's precision
pub(crate) fn as_f32(x: f64) -> f64 {
    f64::from(x as f32)
}

pub(super) fn scan_row(model: &worldmodel::Model, f: &[Field<'_>]) -> Result<LogRecord, RowError> {
    if f.len() < FIXED {
        return Err((
            f.last().map_or(1, |x| x.column),
            LogErrorKind::ColumnCount {
                what: "scan".to_string(),
                found: f.len().saturating_sub(2),
                expected: "SYSTEM, SENSOR, STAMP_SECS, 5 detection parameters, ANGLE_MIN, STEP and the ranges"
                    .to_string(),
            },
        ));
    }
    let (system, sensor) = (&f[2], &f[3]);
    let observation = observation_in(model, system, sensor)?;
    if observation.kind != ObservationKind::Position {
        return Err((
            sensor.column,
            LogErrorKind::ScanOfNonPosition {
                sensor: sensor.text.to_string(),
                kind: observation.kind.name().to_string(),
            },
        ));
    }
    let min_points: usize = f[9]
        .text
        .parse()
        .map_err(|_| (f[9].column, LogErrorKind::NotANumber(f[9].text.to_string())))?;
    let ranges_m = f[FIXED..]
        .iter()
        .map(|r| {
            if r.text.is_empty() {
                Ok(None)
            } else {
                number(r).map(Some)
            }
        })
        .collect::<Result<_, _>>()?;
    Ok(LogRecord::Scan {
        scan: LaserScan {
            stamp_secs: number(&f[4])?,
            sensor: sensor.text.to_string(),
            receiver: system.text.to_string(),
            angle_min_rad: number(&f[10])?,
            angle_increment_rad: number(&f[11])?,
            ranges_m,
        },
        diameter_m: number(&f[5])?,
        detection: PoleDetectionConfig {
            search_radius_m: number(&f[6])?,
            cluster_gap_m: number(&f[7])?,
            width_tolerance_m: number(&f[8])?,
            min_points,
        },
    })
}

impl LogWriter {
    /// The writer writes raw scans ([`Self::scan`]) in place of their detections when `on`.
    #[must_use]
    pub fn with_scans(mut self, on: bool) -> Self {
        self.scans = on;
        self
    }

    /// Whether it writes scan rows (and an application then skips its detections).
    pub fn records_scans(&self) -> bool {
        self.scans && self.is_enabled()
    }

    /// A scan `scan.receiver` received at `t_secs`, with the detection to run on it (angles
    /// and ranges at float32, as the bag message carries them).
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn scan(
        &mut self,
        t_secs: f64,
        scan: &LaserScan,
        diameter_m: f64,
        detection: &PoleDetectionConfig,
    ) -> anyhow::Result<()> {
        use std::fmt::Write as _;
        if !self.is_enabled() {
            return Ok(());
        }
        self.start(t_secs, "scan");
        let d = detection;
        let _ = write!(
            self.line,
            ",{},{},{},{diameter_m},{},{},{},{},{},{}",
            scan.receiver,
            scan.sensor,
            scan.stamp_secs,
            d.search_radius_m,
            d.cluster_gap_m,
            d.width_tolerance_m,
            d.min_points,
            as_f32(scan.angle_min_rad),
            as_f32(scan.angle_increment_rad),
        );
        for r in &scan.ranges_m {
            match r {
                Some(r) => {
                    let _ = write!(self.line, ",{}", as_f32(*r));
                }
                None => self.line.push(','),
            }
        }
        self.emit()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests
mod tests {
    use super::*;
    use crate::offline::SensorLog;

    const MODEL: &str = r#"
[model]
systems = ["robot"]
frames = ["Origin", "Laser", "Pole"]
[[model.relations]]
kind = "static"
from = "Origin"
to = "Laser"
transform = { translation = [0.0, 0.0, 0.1] }
[[model.relations]]
kind = "placement"
from = "Origin"
to = "Pole"
dof = "planar"
[[model.observations]]
sensor = "laser"
kind = "position"
from = "Laser"
to = "Pole"
noise = [0.01, 0.01, 0.01]
systems = ["robot"]
[[model.observations]]
sensor = "range"
kind = "distance"
from = "Laser"
to = "Pole"
noise = [0.01]
systems = ["robot"]
"#;

    #[test]
    fn a_written_scan_row_reads_back_with_float32_ranges() {
        let model = worldmodel::parse_model(MODEL, "m.toml").unwrap();
        let path = std::env::temp_dir().join(format!("scan_row_{}.csv", std::process::id()));
        let scan = LaserScan {
            stamp_secs: 0.1,
            sensor: "laser".into(),
            receiver: "robot".into(),
            angle_min_rad: -0.1,
            angle_increment_rad: 0.1,
            ranges_m: vec![Some(1.0 / 3.0), None, Some(2.0)],
        };
        let params = PoleDetectionConfig {
            search_radius_m: 0.5,
            cluster_gap_m: 0.05,
            width_tolerance_m: 0.015,
            min_points: 2,
        };
        let mut w = LogWriter::create(&path).unwrap().with_scans(true);
        assert!(w.records_scans());
        w.scan(0.125, &scan, 0.03, &params).unwrap();
        w.finish().unwrap();
        let log = SensorLog::read(&path, &model).unwrap();
        let _ = std::fs::remove_file(&path);
        let LogRecord::Scan {
            scan: back,
            diameter_m,
            detection,
        } = &log.entries[0].record
        else {
            panic!("not a scan: {:?}", log.entries[0]);
        };
        assert_eq!(log.entries[0].t_secs, 0.125);
        assert_eq!(*diameter_m, 0.03);
        assert_eq!(*detection, params);
        // 1/3 at float32 is 0.3333333432674408 (24-bit mantissa), not 0.333…33.
        assert_eq!(back.ranges_m[0], Some(0.333_333_343_267_440_8));
        assert_eq!(back.ranges_m[1], None);
        assert_eq!(back.ranges_m[2], Some(2.0));
        assert_eq!(back.angle_min_rad, f64::from(-0.1_f32));
        assert_eq!(back.stamp_secs, 0.1);
    }

    #[test]
    fn a_scan_row_with_a_bad_range_a_non_position_sensor_or_too_few_fields_is_refused() {
        let model = worldmodel::parse_model(MODEL, "m.toml").unwrap();
        let e = SensorLog::parse(
            "0.1,scan,robot,laser,0.1,0.03,0.5,0.05,0.015,2,-0.1,0.1,1.0,x\n",
            "l.csv",
            &model,
        )
        .unwrap_err();
        let e = e.first().unwrap();
        assert_eq!((e.line, e.column), (1, 61));
        assert_eq!(e.kind, LogErrorKind::NotANumber("x".into()));
        let e = SensorLog::parse(
            "0.1,scan,robot,range,0.1,0.03,0.5,0.05,0.015,2,-0.1,0.1,1.0\n",
            "l.csv",
            &model,
        )
        .unwrap_err();
        assert_eq!(
            e.first().unwrap().to_string(),
            "l.csv:1:16: sensor `range` (distance) cannot take a laser scan: its detection is a position sample"
        );
        let e = SensorLog::parse("0.1,scan,robot,compass,0.1\n", "l.csv", &model).unwrap_err();
        assert!(matches!(
            e.first().unwrap().kind,
            LogErrorKind::ColumnCount { .. }
        ));
    }

    #[test]
    fn calibrate_names_the_scans_it_cannot_use() {
        let model = worldmodel::parse_model(MODEL, "m.toml").unwrap();
        let row =
            |t: f64| format!("{t},scan,robot,laser,{t},0.03,0.5,0.05,0.015,2,-0.1,0.1,1.0,,1.0\n");
        let log = SensorLog::parse(&(row(0.1) + &row(0.2)), "l.csv", &model).unwrap();
        assert_eq!(
            crate::offline::calibrate::unused_scans(&log),
            [
                "2 laser scans of sensor `laser` (system `robot`, topic `/robot/laser`) not used: \
              a pole detection needs a view's expectation; record the detections \
              (--bag-detections) to calibrate on them"
            ]
        );
    }
}
