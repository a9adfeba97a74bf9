//! Writes a small recording with the [`Recorder`] and decodes it with the Rerun CLI
//! (`rerun rrd verify`, `rerun rrd print`, from `pip install 'rerun-sdk==0.36.3'`).
//!
//! Without the `rerun` CLI on `PATH` the CLI tests fail with a message saying how to install
//! it, unless `SKIP_RERUN_CLI=1` is set.

#![cfg(feature = "rerun")]
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "tests")]

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Isometry3, Vector3};
use scenarios::{Recorder, entity_path, recording_id};

/// The size of the stream footer at the very end of an `.rrd` file (rerun 0.36: one entry of
/// footer offset u64, length u64 and crc u32, then `RRF2`, `FOOT` and a u32 count).
const STREAM_FOOTER_BYTES: usize = 32;

/// The size of the message header (kind u64, length u64) before the footer's payload.
const MESSAGE_HEADER_BYTES: usize = 16;

/// Where a test writes its files.
fn out_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("recording-{name}.rrd"))
}

/// A small run: two robots' truth and estimates, shapes, laser points, a detection, the model
/// graph before and after a grasp, error scalars and the topology log, at 30 times.
fn write_sample(path: &Path) {
    let mut recorder = Recorder::to_file(path, &recording_id("handover", Some(7))).unwrap();
    assert!(recorder.is_enabled());
    let frames = ["Origin", "youBot A", "Baton"].map(String::from);
    let before = [
        ("Origin", "youBot A", "dynamic"),
        ("Origin", "Baton", "placement"),
        ("Origin", "youBot A", "observation vicon_a"),
    ];
    let after = [
        ("Origin", "youBot A", "dynamic"),
        ("youBot A", "Baton", "placement"),
        ("Origin", "Baton", "estimate"),
    ];
    let edges = |list: &[(&str, &str, &str)]| -> Vec<(String, String, String)> {
        list.iter()
            .map(|(a, b, k)| (a.to_string(), b.to_string(), k.to_string()))
            .collect()
    };

    recorder.set_time_secs(0.0);
    recorder.log_box(
        "world/truth/youBot_A",
        [0.29, 0.19, 0.07],
        [200, 200, 200, 255],
    );
    recorder.log_box("world/A/youBot_A", [0.29, 0.19, 0.07], [230, 120, 40, 200]);
    recorder.log_cylinder("world/truth/Baton", 0.015, 0.5, [230, 200, 40, 255]);
    recorder.log_graph("model/graph", &frames, &edges(&before));
    recorder.log_text("log/topology", "INFO", "start: Placement Origin -> Baton");

    for step in 0..30 {
        let t = f64::from(step) * 0.1;
        recorder.set_time_secs(t);
        let truth = Isometry3::new(
            Vector3::new(0.5 * t, 1.0, 0.07),
            Vector3::new(0.0, 0.0, 0.2 * t),
        );
        let estimate = Isometry3::new(
            Vector3::new(0.5 * t + 0.01, 1.0, 0.07),
            Vector3::new(0.0, 0.0, 0.2 * t),
        );
        recorder.log_pose(&entity_path(&["world", "truth", "youBot A"]), &truth);
        recorder.log_pose(&entity_path(&["world", "A", "youBot A"]), &estimate);
        recorder.log_pose("world/truth/Baton", &Isometry3::translation(2.0, 1.0, 0.25));
        recorder.log_points(
            "world/A/laser/points",
            &[[2.0, 0.99, 0.1], [2.0, 1.0, 0.1], [2.0, 1.01, 0.1]],
            [250, 80, 80, 255],
            0.01,
        );
        recorder.log_points(
            "world/A/laser/detection",
            &[[2.0, 1.0, 0.1]],
            [255, 255, 0, 255],
            0.03,
        );
        recorder.log_arrows(
            "world/A/velocity",
            &[[0.5 * t, 1.0, 0.1]],
            &[[0.5, 0.0, 0.0]],
            [0, 0, 255, 255],
        );
        recorder.log_scalar("errors/A/youBot_A", 0.01);
        if step == 20 {
            recorder.log_graph("model/graph", &frames, &edges(&after));
            recorder.log_text("log/topology", "INFO", "grasp: Placement youBot A -> Baton");
        }
    }
    recorder.finish().unwrap();
}

/// Runs `rerun <args>` and returns its stdout, or `None` when the CLI is missing and
/// `SKIP_RERUN_CLI=1` is set.
fn rerun(args: &[&str]) -> Option<String> {
    match Command::new("rerun").args(args).output() {
        Ok(output) => {
            let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert!(
                output.status.success(),
                "`rerun {}` failed ({}):\n{stdout}\n{stderr}",
                args.join(" "),
                output.status
            );
            Some(stdout + &stderr)
        }
        Err(err) if std::env::var("SKIP_RERUN_CLI").as_deref() == Ok("1") => {
            eprintln!("skipped: cannot run the rerun CLI ({err}) and SKIP_RERUN_CLI=1");
            None
        }
        Err(err) => panic!(
            "cannot run the `rerun` CLI ({err}); install it with `pip install 'rerun-sdk==0.36.3'`, \
             or set SKIP_RERUN_CLI=1 to skip the decode checks"
        ),
    }
}

/// The bytes of an `.rrd` file before its footer message (the chunk manifest).
fn before_footer(bytes: &[u8]) -> &[u8] {
    let trailer = &bytes[bytes.len() - STREAM_FOOTER_BYTES..];
    assert_eq!(&trailer[20..28], b"RRF2FOOT", "not an rrd stream footer");
    let payload_start = u64::from_le_bytes(trailer[0..8].try_into().unwrap());
    let payload_start = usize::try_from(payload_start).unwrap();
    assert!(payload_start > MESSAGE_HEADER_BYTES && payload_start < bytes.len());
    &bytes[..payload_start - MESSAGE_HEADER_BYTES]
}

#[test]
fn recording_decodes_with_the_expected_entities() {
    let path = out_path("entities");
    write_sample(&path);
    let file = path.to_str().unwrap();

    let Some(verify) = rerun(&["rrd", "verify", file]) else {
        return;
    };
    assert!(
        verify.contains("1 file verified"),
        "rrd verify said:\n{verify}"
    );

    let print = rerun(&["rrd", "print", "-vvv", file]).unwrap();
    assert!(
        print.contains("\"consistent_world_models\""),
        "application id missing"
    );
    assert!(
        print.contains("\"handover-seed-7\""),
        "recording id missing"
    );
    for entity in [
        "/world/truth/youBot_A",
        "/world/truth/Baton",
        "/world/A/youBot_A",
        "/world/A/laser/points",
        "/world/A/laser/detection",
        "/world/A/velocity",
        "/model/graph",
        "/errors/A/youBot_A",
        "/log/topology",
    ] {
        assert!(
            print.contains(&format!(" - {entity} - ")),
            "entity {entity} missing"
        );
    }
    for component in [
        "Transform3D:translation",
        "Transform3D:quaternion",
        "Boxes3D:half_sizes",
        "Cylinders3D:lengths",
        "Cylinders3D:radii",
        "Points3D:positions",
        "Arrows3D:vectors",
        "GraphNodes:node_ids",
        "GraphEdges:edges",
        "Scalars:scalars",
        "TextLog:text",
        "ViewCoordinates:xyz",
    ] {
        assert!(print.contains(component), "component {component} missing");
    }
    assert!(
        print.contains("sim_time"),
        "the sim_time timeline is missing"
    );
    assert!(
        !print.contains("log_time"),
        "wall-clock log_time must not be recorded"
    );
    // The graph edges are directed, the relations drawn as nodes labelled with their kind.
    assert!(print.contains("Origin -> Baton (placement)"));
    assert!(print.contains("youBot A -> Baton (placement)"));
    assert!(print.contains("grasp: Placement youBot A -> Baton"));
}

#[test]
fn same_inputs_give_identical_recordings() {
    let first = out_path("same-1");
    let second = out_path("same-2");
    write_sample(&first);
    write_sample(&second);
    let first_bytes = std::fs::read(&first).unwrap();
    let second_bytes = std::fs::read(&second).unwrap();
    // Store info, every chunk, id, timeline and value: byte for byte.
    assert_eq!(before_footer(&first_bytes), before_footer(&second_bytes));
    // The footer (chunk manifest) holds the same entries, but rerun 0.36.3 serialises the
    // arrow field metadata of the manifest from a `HashMap` in random order, so its bytes may
    // differ; its decoded content is compared through `rrd print` below.

    let Some(first_print) = rerun(&["rrd", "print", "-vvv", first.to_str().unwrap()]) else {
        return;
    };
    let second_print = rerun(&["rrd", "print", "-vvv", second.to_str().unwrap()]).unwrap();
    assert_eq!(first_print, second_print);
}

#[test]
fn disabled_recorder_records_nothing_and_finishes() {
    let mut recorder = Recorder::disabled();
    assert!(!recorder.is_enabled());
    recorder.set_time_secs(1.0);
    recorder.log_pose("world/truth/youBot_A", &Isometry3::identity());
    recorder.log_scalar("errors/A/youBot_A", 0.0);
    recorder.flush();
    recorder.finish().unwrap();
}

#[test]
fn unwritable_path_is_an_error() {
    let error = Recorder::to_file("/no/such/dir/out.rrd", "x").unwrap_err();
    assert!(
        format!("{error:#}").contains("/no/such/dir/out.rrd"),
        "{error:#}"
    );
}
