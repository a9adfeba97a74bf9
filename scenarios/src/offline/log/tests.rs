//! Tests of the sensor log: parsing, refusals, writing and reading back.
#![allow(clippy::unwrap_used, reason = "tests")]

use super::*;

/// The model of the sensor-log and bag tests (shared with `tests/bag_input.rs`).
const MODEL: &str = include_str!("../../../tests/data/range_robot.toml");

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
