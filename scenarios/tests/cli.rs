//! The command line as a user runs it (the built `scenarios` binary): the shared run options,
//! one JSON shape for one run and many, exit statuses, and `--shard` + `merge`.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "tests")]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The workspace root (the binary finds its defaults there from the test's directory).
fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A fresh directory for this test's files.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("scenarios-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs `scenarios ARGS` in the workspace.
fn scenarios(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scenarios"))
        .args(args)
        .current_dir(workspace())
        .output()
        .unwrap()
}

fn text(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&text(path)).unwrap()
}

fn keys(value: &serde_json::Value) -> Vec<String> {
    value.as_object().unwrap().keys().cloned().collect()
}

fn arg(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// Three shards of a 9-seed sweep, merged, give the bytes of one `--runs 9` invocation; the
/// merged report covers the nine seeds in order, with the sweep's success rate.
#[test]
fn three_merged_shards_equal_one_sweep_byte_for_byte() {
    let dir = scratch("shards");
    let sweep = [
        "multilateration",
        "--duration",
        "2.1",
        "--seed",
        "5",
        "--runs",
        "9",
    ];
    let all = dir.join("all.jsonl");
    let all_json = dir.join("all.json");
    let out = scenarios(
        &[
            &sweep[..],
            &["--jsonl", arg(&all), "--json", arg(&all_json)],
        ]
        .concat(),
    );
    assert!(out.status.code().is_some_and(|c| c <= 1), "{out:?}");
    let mut shards = Vec::new();
    for i in 0..3 {
        let shard = dir.join(format!("shard{i}.jsonl"));
        let spec = format!("{i}/3");
        let out = scenarios(&[&sweep[..], &["--shard", &spec, "--jsonl", arg(&shard)]].concat());
        assert!(out.status.code().is_some_and(|c| c <= 1), "{out:?}");
        // Shard i holds the seeds 5 + k with k % 3 == i: three lines each.
        assert_eq!(text(&shard).lines().count(), 3);
        shards.push(shard);
    }
    let merged = dir.join("merged.jsonl");
    let merged_json = dir.join("merged.json");
    // Given in any order.
    let out = scenarios(&[
        "merge",
        arg(&shards[2]),
        arg(&shards[0]),
        arg(&shards[1]),
        "--jsonl",
        arg(&merged),
        "--json",
        arg(&merged_json),
    ]);
    assert!(out.status.code().is_some_and(|c| c <= 1), "{out:?}");
    assert_eq!(
        std::fs::read(&merged).unwrap(),
        std::fs::read(&all).unwrap()
    );

    let lines: Vec<serde_json::Value> = text(&all)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let seeds: Vec<u64> = lines.iter().map(|l| l["seed"].as_u64().unwrap()).collect();
    assert_eq!(seeds, (5..14).collect::<Vec<_>>());
    for line in &lines {
        assert_eq!(line["application"], "multilateration");
        assert_eq!(line["runs"], 9);
        assert_eq!(line["first_seed"], 5);
        assert_eq!(line["duration_secs"], 2.1);
        assert!(line["metrics"].is_object() && line.get("error").is_none());
        // Reproducible: no wall-clock figures.
        assert!(line["metrics"].get("wall_secs").is_none());
    }
    let (one, merged) = (json(&all_json), json(&merged_json));
    assert_eq!(keys(&one), keys(&merged));
    for key in ["scenario", "seed", "runs", "success_rate"] {
        assert_eq!(one[key], merged[key], "{key}");
    }
    assert_eq!(one["nees"]["steps"], merged["nees"]["steps"]);
    assert_eq!(merged["runs"], 9);
    let merged_seeds: Vec<u64> = merged["run_metrics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["seed"].as_u64().unwrap())
        .collect();
    assert_eq!(merged_seeds, seeds);
}

/// `merge` refuses, with exit status 2 and the culprit named: a seed twice, a seed missing,
/// a shard of another scenario.
#[test]
fn merge_refuses_duplicate_missing_and_foreign_shards() {
    let dir = scratch("refuse");
    let sweep = [
        "multilateration",
        "--duration",
        "0.5",
        "--seed",
        "1",
        "--runs",
        "4",
    ];
    let mut shards = Vec::new();
    for i in 0..2 {
        let shard = dir.join(format!("s{i}.jsonl"));
        let spec = format!("{i}/2");
        scenarios(&[&sweep[..], &["--shard", &spec, "--jsonl", arg(&shard)]].concat());
        shards.push(shard);
    }
    let refused = |args: &[&str], says: &str| {
        let out = scenarios(&[&["merge"][..], args].concat());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{stderr}");
        assert!(stderr.contains(says), "{stderr}");
    };
    refused(
        &[arg(&shards[0])],
        "2 of the sweep's 4 seeds from 1 missing (the first: [2, 4])",
    );
    refused(
        &[arg(&shards[0]), arg(&shards[1]), arg(&shards[0])],
        "seed 1 again",
    );
    // A line of another scenario file (its hash differs).
    let foreign = dir.join("foreign.jsonl");
    let line = text(&shards[1]).lines().next().unwrap().to_string();
    let hash = serde_json::from_str::<serde_json::Value>(&line).unwrap()["scenario_hash"]
        .as_str()
        .unwrap()
        .to_string();
    std::fs::write(&foreign, line.replace(&hash, "0123456789abcdef") + "\n").unwrap();
    refused(
        &[arg(&shards[0]), arg(&foreign)],
        &format!(
            "{}:1: scenario_hash 0123456789abcdef differs from {hash}",
            foreign.display()
        ),
    );
    let out = scenarios(&["merge", arg(&shards[0]), arg(&shards[1])]);
    assert!(out.status.code().is_some_and(|c| c <= 1), "{out:?}");
}

/// Every application writes the same top-level keys for one run and for many, and exits 1
/// when a run fails, 2 on refused input.
#[test]
fn one_run_and_many_share_the_json_shape_and_the_exit_statuses() {
    let dir = scratch("shape");
    let common = [
        "scenario",
        "seed",
        "runs",
        "success_rate",
        "run_errors",
        "run_metrics",
    ];
    let mut logs = Vec::new();
    for (application, extra) in [
        ("handover", &["failure_reasons"][..]),
        ("multilateration", &["wall_secs", "checkpoints", "nees"][..]),
    ] {
        let one = dir.join(format!("{application}-1.json"));
        let many = dir.join(format!("{application}-2.json"));
        let log = dir.join(format!("{application}.csv"));
        // 1 s: the handover has not handed over (a failed run: exit 1); the multilateration
        // has not reached its 2 s goal either.
        let base = [application, "--duration", "1"];
        let out =
            scenarios(&[&base[..], &["--json", arg(&one), "--record-log", arg(&log)]].concat());
        assert_eq!(out.status.code(), Some(1), "{out:?}");
        let out = scenarios(&[&base[..], &["--runs", "2", "--json", arg(&many)]].concat());
        assert_eq!(out.status.code(), Some(1), "{out:?}");
        let (one, many) = (json(&one), json(&many));
        assert_eq!(keys(&one), keys(&many), "{application}");
        for key in common.iter().chain(extra) {
            assert!(one.get(*key).is_some(), "{application}: no `{key}`");
        }
        assert_eq!(
            (one["runs"].as_u64(), many["runs"].as_u64()),
            (Some(1), Some(2))
        );
        assert_eq!(many["run_metrics"].as_array().unwrap().len(), 2);
        // A scenario file that does not exist is refused input.
        let out = scenarios(&[application, "--scenario", "no/such.toml"]);
        assert_eq!(out.status.code(), Some(2), "{out:?}");
        logs.push(log);
    }
    // replay: the model from the log's `# scenario:` line; one log and two, the same keys.
    let one = dir.join("replay-1.json");
    let many = dir.join("replay-2.json");
    let out = scenarios(&["replay", "--log", arg(&logs[1]), "--json", arg(&one)]);
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let out = scenarios(&[
        "replay",
        "--log",
        arg(&logs[1]),
        "--log",
        arg(&logs[1]),
        "--json",
        arg(&many),
    ]);
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let (one, many) = (json(&one), json(&many));
    assert_eq!(keys(&one), keys(&many));
    for key in common {
        assert!(one.get(key).is_some(), "replay: no `{key}`");
    }
    assert_eq!(many["runs"], 2);
    assert_eq!(one["seed"], serde_json::Value::Null);
    // A malformed row: refused input, exit 2, naming file:line.
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, text(&logs[1]) + "garbage\n").unwrap();
    let out = scenarios(&["replay", "--log", arg(&bad)]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains(&format!("{}:", bad.display())), "{stderr}");
}

/// A run that cannot run (here: its sensor log cannot be created) is reported under `run_errors`
/// with its seed, the other runs' report is still written, and the exit status is 1.
#[test]
fn a_run_that_cannot_run_does_not_abort_the_report() {
    let dir = scratch("errors");
    let report = dir.join("report.json");
    let jsonl = dir.join("runs.jsonl");
    let missing = dir.join("no/such/dir/log.csv");
    let out = scenarios(&[
        "multilateration",
        "--duration",
        "0.5",
        "--seed",
        "3",
        "--runs",
        "2",
        "--record-log",
        arg(&missing),
        "--json",
        arg(&report),
        "--jsonl",
        arg(&jsonl),
    ]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("multilateration seed 3: ERROR"), "{stdout}");
    assert!(stdout.contains("multilateration seed 4: ERROR"), "{stdout}");
    let report = json(&report);
    assert_eq!(report["runs"], 2);
    assert_eq!(report["success_rate"], 0.0);
    assert_eq!(report["run_metrics"].as_array().unwrap().len(), 0);
    let errors = report["run_errors"].as_array().unwrap();
    assert_eq!(errors.len(), 2);
    assert_eq!(errors[0]["seed"], 3);
    assert!(
        errors[1]["error"]
            .as_str()
            .unwrap()
            .contains("cannot create the log"),
        "{errors:?}"
    );
    // One line per run, each with its error instead of metrics.
    let lines: Vec<serde_json::Value> = text(&jsonl)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert!(
        lines
            .iter()
            .all(|l| l.get("metrics").is_none() && l["error"].is_string())
    );
}

/// `--distributed --save`: a recorder process writes the run's recording (truth, estimates,
/// errors); the recordings a distributed run has no role for are refused (exit 2, named).
#[cfg(all(feature = "zenoh", feature = "rerun"))]
#[test]
fn a_distributed_run_records_through_its_recorder_role_and_refuses_the_rest() {
    let dir = scratch("distributed-record");
    let rrd = dir.join("run.rrd");
    let out = scenarios(&[
        "handover",
        "--distributed",
        "--lockstep",
        "--duration",
        "1.5",
        "--save",
        arg(&rrd),
    ]);
    // The run ends before any handover: exit 1 (a failed run), its recording written.
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let contents = scenarios::read_rrd(&rrd).unwrap();
    let ticks = |entity: &str, component: &str| {
        contents
            .recording
            .cells_of(entity, component)
            .filter(|c| c.entity == entity)
            .count()
    };
    // 1.5 s at 20 Hz: 30 control ticks, each with the truth and both views' estimates.
    assert_eq!(ticks("/world/truth/Baton", "Transform3D:translation"), 30);
    assert_eq!(
        ticks("/world/youbot_a/youBot_A", "Transform3D:translation"),
        30
    );
    assert_eq!(ticks("/errors/youbot_b/youBot_B", "Scalars:scalars"), 30);
    let log = dir.join("run.csv");
    let out = scenarios(&["handover", "--distributed", "--record-log", arg(&log)]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--record-log"), "{stderr}");
    assert!(!log.exists());
}
