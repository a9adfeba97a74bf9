//! The handover with every role its own process over Zenoh (issue 18): lock-step runs equal
//! the single-process run of the same seed field by field (wall clock aside), and no role
//! outlives its run or its parent.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use std::path::PathBuf;
#[cfg(feature = "zenoh")]
use std::time::Duration;

use scenarios::transport::MemoryHub;
#[cfg(feature = "zenoh")]
use scenarios::{DistributedRun, run_distributed};
use scenarios::{
    HandoverOptions, NodeSettings, Recorder, RunMetrics, run_application, run_handover, run_sim,
    run_system,
};

fn shipped() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/handover.toml")
}

fn options(seed: u64, duration_secs: Option<f64>) -> HandoverOptions {
    HandoverOptions {
        scenario: shipped(),
        seed: Some(seed),
        duration_secs,
        estimator: None,
    }
}

fn lockstep_settings() -> NodeSettings {
    NodeSettings {
        lockstep: true,
        ..NodeSettings::default()
    }
}

#[cfg(feature = "zenoh")]
fn lockstep() -> DistributedRun {
    DistributedRun {
        settings: lockstep_settings(),
        program: Some(PathBuf::from(env!("CARGO_BIN_EXE_scenarios"))),
        wall_timeout: Duration::from_secs(600),
        kill: None,
        save: None,
    }
}

/// Compares two runs' metrics field by field, wall clock and transport figures aside.
fn assert_same(seed: u64, one: &RunMetrics, split: &RunMetrics) {
    let (a, b) = (one.without_wall_clock(), split.without_wall_clock());
    assert_eq!(a.success, b.success, "seed {seed}: success");
    assert_eq!(
        a.failure_reason, b.failure_reason,
        "seed {seed}: failure reason"
    );
    assert_eq!(a.handover_success, b.handover_success, "seed {seed}");
    assert_eq!(
        a.sim_secs.to_bits(),
        b.sim_secs.to_bits(),
        "seed {seed}: sim_secs"
    );
    // Every error statistic to the bit (serialised as JSON, floats in round-trip form).
    assert_eq!(
        serde_json::to_string(&a.errors).unwrap(),
        serde_json::to_string(&b.errors).unwrap(),
        "seed {seed}: errors"
    );
    assert_eq!(
        serde_json::to_string(&a.baton_held_m).unwrap(),
        serde_json::to_string(&b.baton_held_m).unwrap(),
        "seed {seed}: baton held"
    );
    assert_eq!(a, b, "seed {seed}");
}

/// The roles in threads of this process over the in-process transport, lock-step: the sim's
/// metrics.
fn over_memory_hub(options: &HandoverOptions) -> RunMetrics {
    let hub = MemoryHub::new();
    let settings = lockstep_settings();
    let (mut sim, mut app) = (hub.endpoint("sim"), hub.endpoint("application"));
    let (mut a, mut b) = (
        hub.endpoint("system:youbot_a"),
        hub.endpoint("system:youbot_b"),
    );
    std::thread::scope(|scope| {
        let app = scope.spawn(|| run_application(options, &settings, &mut app));
        let a = scope.spawn(|| run_system(options, "youbot_a", &settings, &mut a));
        let b = scope.spawn(|| run_system(options, "youbot_b", &settings, &mut b));
        let (metrics, figures) = run_sim(options, &settings, &mut sim).unwrap();
        for role in [app, a, b] {
            let figures = role.join().unwrap().unwrap();
            assert_eq!(figures.malformed, 0);
        }
        assert_eq!(figures.malformed, 0);
        metrics
    })
}

/// The roles split over a transport change nothing: three seeds through the grasp (the
/// first topology change, at about 10 s) and one whole run, each role in its own thread with
/// its own world model over the in-process transport (every message encoded and decoded),
/// equal the single-process runs field by field, to the bit (ten seeds over processes below).
#[test]
fn lockstep_roles_over_the_memory_hub_equal_the_single_process_run() {
    for (seed, duration) in (1..=3).map(|s| (s, Some(14.0))).chain([(20_261_213, None)]) {
        let options = options(seed, duration);
        let one = run_handover(&options, &mut Recorder::disabled()).unwrap();
        assert_same(seed, &one, &over_memory_hub(&options));
    }
}

/// The recorder role writes what it hears and changes nothing: through the grasp over the
/// in-process transport, the sim's metrics equal the single-process run's, and the
/// recording holds the truth, each view's estimates and errors of every tracked frame, and
/// the grasp's topology changes; the mean of each recorded error series equals the mean
/// error the sim's metrics computed on their own from the same ticks.
#[cfg(feature = "rerun")]
#[test]
fn a_recorder_role_records_truth_estimates_errors_and_changes() {
    let seed = 2;
    let options = options(seed, Some(14.0));
    let one = run_handover(&options, &mut Recorder::disabled()).unwrap();
    let path = std::env::temp_dir().join(format!("recorder_role_{}.rrd", std::process::id()));
    let hub = MemoryHub::new();
    let settings = NodeSettings {
        recorder: true,
        ..lockstep_settings()
    };
    let (mut sim, mut app, mut rec) = (
        hub.endpoint("sim"),
        hub.endpoint("application"),
        hub.endpoint("recorder"),
    );
    let (mut a, mut b) = (
        hub.endpoint("system:youbot_a"),
        hub.endpoint("system:youbot_b"),
    );
    let split = std::thread::scope(|scope| {
        let app = scope.spawn(|| run_application(&options, &settings, &mut app));
        let a = scope.spawn(|| run_system(&options, "youbot_a", &settings, &mut a));
        let b = scope.spawn(|| run_system(&options, "youbot_b", &settings, &mut b));
        let rec = scope.spawn(|| scenarios::run_recorder(&options, &settings, &mut rec, &path));
        let (metrics, _) = run_sim(&options, &settings, &mut sim).unwrap();
        for role in [app, a, b, rec] {
            assert_eq!(role.join().unwrap().unwrap().malformed, 0);
        }
        metrics
    });
    assert_same(seed, &one, &split);
    let contents = scenarios::read_rrd(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    let recording = &contents.recording;
    // A scalar cell reads `PrimitiveArray<Float64>\n[\n  4.2e-5,\n]`.
    let value = |c: &scenarios::Cell| -> f64 {
        let inner = c.value.split(['[', ']']).nth(1).unwrap_or("");
        inner
            .trim()
            .trim_end_matches(',')
            .parse()
            .unwrap_or_else(|_| panic!("{c:?}"))
    };
    for (view, frames) in [
        (
            "youbot_a",
            ["youBot A", "youBot B", "Baton", "Start Position A"],
        ),
        (
            "youbot_b",
            ["youBot A", "youBot B", "Baton", "Start Position B"],
        ),
    ] {
        for frame in frames {
            let entity = format!("/{}", scenarios::entity_path(&["world", view, frame]));
            assert!(
                recording
                    .cells_of(&entity, "Transform3D:translation")
                    .count()
                    > 100,
                "{entity}"
            );
            let truth = format!("/{}", scenarios::entity_path(&["world", "truth", frame]));
            assert!(
                recording
                    .cells_of(&truth, "Transform3D:translation")
                    .count()
                    > 100
            );
            let errors = format!("/{}", scenarios::entity_path(&["errors", view, frame]));
            let series: Vec<f64> = recording
                .cells_of(&errors, "Scalars:scalars")
                .filter(|c| c.entity == errors)
                .map(value)
                .collect();
            #[allow(clippy::cast_precision_loss)] // a few hundred ticks
            let mean = series.iter().sum::<f64>() / series.len() as f64;
            let stats = &split.errors[view][frame];
            assert_eq!(series.len() as u64, stats.samples, "{view} {frame}: ticks");
            assert!(
                (mean - stats.mean_m).abs() <= 1e-9 * stats.mean_m,
                "{view} {frame}: recorded mean {mean} over {} ticks, metrics {stats:?}",
                series.len()
            );
        }
    }
    assert!(
        recording
            .cells_of("/log/topology", "TextLog:text")
            .any(|c| c.value.contains("AddPlacement") && c.value.contains("Baton")),
        "no grasp in the topology log"
    );
}

/// Issue 18, item 3 over the wire: every decision of the application reaches the systems
/// 0.3 s late (lock-step, so the run is deterministic). Each topology change then arrives
/// after samples stamped later than it, is applied at its stamp, and the handover still
/// succeeds. Measured (seed 20261213): both systems got all four changes behind their
/// present, by up to 0.29 s (0.3 s less the physics step, 10 ms, between the decision's tick
/// and the newest sample the view has when the change is applied).
#[test]
fn changes_that_arrive_after_later_samples_are_applied_at_their_stamps() {
    let options = options(20_261_213, None);
    let hub = MemoryHub::new();
    let settings = NodeSettings {
        change_delay_secs: 0.3,
        ..lockstep_settings()
    };
    let (mut sim, mut app) = (hub.endpoint("sim"), hub.endpoint("application"));
    let (mut a, mut b) = (
        hub.endpoint("system:youbot_a"),
        hub.endpoint("system:youbot_b"),
    );
    let (metrics, systems) = std::thread::scope(|scope| {
        let app = scope.spawn(|| run_application(&options, &settings, &mut app));
        let a = scope.spawn(|| run_system(&options, "youbot_a", &settings, &mut a));
        let b = scope.spawn(|| run_system(&options, "youbot_b", &settings, &mut b));
        let (metrics, _) = run_sim(&options, &settings, &mut sim).unwrap();
        app.join().unwrap().unwrap();
        let systems = [a.join().unwrap().unwrap(), b.join().unwrap().unwrap()];
        (metrics, systems)
    });
    assert!(metrics.success, "{metrics:?}");
    for figures in &systems {
        // The run's four changes (the giver's grasp: Origin -> Baton removed, Gripper A ->
        // Baton added; the receiver's grasp: Gripper B -> Baton added; the release: Gripper
        // A -> Baton removed), each behind the view's present.
        assert_eq!(figures.changes_behind_present, 4, "{figures:?}");
        assert!(
            figures.change_lag_max_secs > 0.1 && figures.change_lag_max_secs <= 0.3 + 1e-9,
            "{figures:?}"
        );
    }
}

/// The split over processes changes nothing: a whole lock-step distributed handover equals
/// the single-process run of the same seed, and carries every role's transport figures.
#[cfg(feature = "zenoh")]
#[test]
fn a_lockstep_distributed_handover_equals_the_single_process_run() {
    let seed = 20_261_213;
    let one = run_handover(&options(seed, None), &mut Recorder::disabled()).unwrap();
    let split = run_distributed(&options(seed, None), &lockstep()).unwrap();
    assert!(one.success, "{one:?}");
    assert_same(seed, &one, &split);
    let transport = split.transport.as_ref().unwrap();
    // sim, application, youbot_a, youbot_b.
    assert_eq!(transport.len(), 4, "{transport:?}");
    for (role, figures) in transport {
        assert_eq!(figures.malformed, 0, "{role}");
        assert!(figures.received > 0, "{role}: {figures:?}");
    }
}

/// Ten seeds over processes, each through the grasp (the first topology change, at about
/// 10 s), field by field to the bit: the start-up handshake loses no message, and the
/// roles' outcomes reach the launcher in the wire encoding (JSON's decimal floats need not
/// parse back to the same bits).
#[cfg(feature = "zenoh")]
#[test]
fn lockstep_process_runs_equal_their_single_process_runs_through_the_grasp() {
    for seed in 1..=10 {
        let duration = Some(14.0);
        let one = run_handover(&options(seed, duration), &mut Recorder::disabled()).unwrap();
        let split = run_distributed(&options(seed, duration), &lockstep()).unwrap();
        assert_same(seed, &one, &split);
    }
}

/// Whether a process with this id exists and is not a zombie.
#[cfg(feature = "zenoh")]
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        !stat
            .rsplit(')')
            .next()
            .unwrap_or("")
            .trim_start()
            .starts_with('Z')
    })
}

/// Waits at most `bound` for `pid` to be gone.
#[cfg(feature = "zenoh")]
fn gone_within(pid: u32, bound: Duration) -> bool {
    let deadline = std::time::Instant::now() + bound;
    while std::time::Instant::now() < deadline {
        if !alive(pid) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    !alive(pid)
}

/// A node whose peers never come ends with an error after its peer timeout (1 s here),
/// rather than waiting for ever.
#[cfg(feature = "zenoh")]
#[test]
fn a_node_whose_peers_are_silent_exits_with_an_error() {
    let dir = std::env::temp_dir().join(format!("wm-test-silent-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let socket = format!("unixsock-stream/{}", dir.join("s.sock").display());
    let mut children = scenarios::Children::new();
    let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_scenarios"));
    command
        .args(["node", "--role", "system:youbot_a", "--peer-timeout", "1"])
        .args(["--run-id", "silent", "--listen", &socket])
        .arg("--scenario")
        .arg(shipped())
        .stderr(std::process::Stdio::null());
    children.spawn("system", &mut command).unwrap();
    let exits = children.wait_all(Duration::from_secs(60)).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!exits[0].killed, "it had to be killed: {exits:?}");
    assert_eq!(exits[0].status.code(), Some(2), "{exits:?}");
}

/// A node whose parent dies ends by itself: `sh` starts it with `--parent-pid` of the shell
/// and exits; the node must be gone soon after (never an orphan left running).
#[cfg(feature = "zenoh")]
#[test]
fn a_node_whose_parent_dies_exits_by_itself() {
    let dir = std::env::temp_dir().join(format!("wm-test-orphan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let socket = format!("unixsock-stream/{}", dir.join("o.sock").display());
    let script = format!(
        "{exe} node --role application --run-id orphan --peer-timeout 600 --listen {socket} \
         --scenario {scenario} --parent-pid $$ 2>/dev/null & echo $!; sleep 0.5",
        exe = env!("CARGO_BIN_EXE_scenarios"),
        scenario = shipped().display(),
    );
    let output = std::process::Command::new("sh")
        .args(["-c", &script])
        .output()
        .unwrap();
    let pid: u32 = String::from_utf8_lossy(&output.stdout)
        .trim()
        .parse()
        .unwrap();
    let gone = gone_within(pid, Duration::from_secs(30));
    if !gone {
        // Never leave it behind, even when the test fails.
        let _ = std::process::Command::new("kill")
            .arg(pid.to_string())
            .status();
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert!(gone, "node {pid} outlived its parent by 30 s");
}

/// A system killed mid-run and restarted recovers: the restarted process rebuilds its model
/// from the application's snapshot (the grasp's changes, made before it started) and the
/// samples that follow, and the run goes on to its end with every role exiting by itself.
/// While it is gone the sim's watchdog stops its robot's base.
#[cfg(feature = "zenoh")]
#[test]
fn a_killed_and_restarted_system_recovers_from_the_snapshot() {
    let options = options(20_261_213, Some(16.0));
    let run = DistributedRun {
        settings: NodeSettings {
            lockstep: false,
            speed: 2.0,
            ..NodeSettings::default()
        },
        program: Some(PathBuf::from(env!("CARGO_BIN_EXE_scenarios"))),
        wall_timeout: Duration::from_secs(120),
        kill: Some(scenarios::Kill {
            role: scenarios::NodeRole::System("youbot_b".into()),
            at_secs: 12.0,
            restart_after_secs: Some(0.5),
        }),
        save: None,
    };
    let metrics = run_distributed(&options, &run).unwrap();
    let transport = metrics.transport.as_ref().unwrap();
    let b = &transport["system:youbot_b"];
    assert_eq!(b.restarts, 1, "{b:?}");
    // The grasp (about 10 s) changed the model before the restart: the new process fetched
    // it, and took samples after it.
    assert!(b.snapshots >= 1, "{b:?}");
    assert!(b.samples > 0, "{b:?}");
    assert!(
        transport["sim"].watchdog_stops >= 1,
        "{:?}",
        transport["sim"]
    );
    assert!(
        (metrics.sim_secs - 16.0).abs() < 0.01,
        "{}",
        metrics.sim_secs
    );
}

/// Lock-step cannot lose a role: the kill is refused before anything starts.
#[cfg(feature = "zenoh")]
#[test]
fn a_kill_in_lockstep_is_refused() {
    let run = DistributedRun {
        kill: Some("system:youbot_b@3".parse().unwrap()),
        save: None,
        ..lockstep()
    };
    let error = run_distributed(&options(1, Some(5.0)), &run).unwrap_err();
    assert!(error.to_string().contains("free-running"), "{error}");
}
