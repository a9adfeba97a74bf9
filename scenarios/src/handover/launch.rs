//! Processes of a distributed handover over Zenoh (the `zenoh` feature): `scenarios node`
//! runs one role; `scenarios handover --distributed` starts every role as a child process on
//! unix sockets of a fresh directory, waits for them (bounded), reaps every one and gathers
//! the metrics.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use anyhow::{Context as _, bail};
use serde::{Deserialize, Serialize};

use super::Scenario;
use super::distributed::{NodeSettings, Role, run_application, run_sim, run_system};
use crate::transport::{ZenohOptions, ZenohTransport};
use crate::{Children, HandoverOptions, RunMetrics, TransportFigures};

/// What a role writes to its `--json` file when it ends.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct NodeOutcome {
    /// The role.
    pub role: String,
    /// The run's metrics (the sim only).
    pub metrics: Option<RunMetrics>,
    /// What its transport carried.
    pub transport: TransportFigures,
}

/// Everything `scenarios node` needs.
#[derive(Debug, Clone)]
pub struct NodeRun {
    /// The scenario and the run's seed, duration and estimator.
    pub options: HandoverOptions,
    /// The role.
    pub role: Role,
    /// Zenoh endpoints to listen on.
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    pub connect: Vec<String>,
    /// The run's id: its key namespace.
    pub run_id: String,
    /// Find peers by UDP multicast.
    pub multicast: bool,
    /// Lock-step, speed, timeouts, faults.
    pub settings: NodeSettings,
    /// Where the role writes its [`NodeOutcome`].
    pub json: Option<PathBuf>,
}

/// Runs one role until the run ends (or a peer falls silent, or the parent dies); `Ok(true)`
/// when it ended well (the sim: the handover succeeded).
///
/// # Errors
/// The transport cannot open, the scenario is malformed, a peer is silent.
pub fn run_node(run: &NodeRun) -> anyhow::Result<bool> {
    let mut zenoh = ZenohOptions::new(run.run_id.clone());
    zenoh.listen = run.listen.clone();
    zenoh.connect = run.connect.clone();
    zenoh.multicast_scouting = run.multicast;
    zenoh.scouting_delay_ms = Some(200);
    let mut transport = ZenohTransport::open(&zenoh)?;
    // Announce only once linked to every peer it was told to connect to (the others connect
    // to it): when the sim has heard every role, every link of the mesh stands.
    let deadline =
        std::time::Instant::now() + Duration::from_secs_f64(run.settings.peer_timeout_secs);
    while transport.peer_count() < run.connect.len() {
        if std::time::Instant::now() >= deadline {
            bail!(
                "{}: connected to {} of the peers {:?}",
                run.role,
                transport.peer_count(),
                run.connect
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let role = run.role.to_string();
    let (metrics, figures) = match &run.role {
        Role::Sim => {
            let (metrics, figures) = run_sim(&run.options, &run.settings, &mut transport)?;
            (Some(metrics), figures)
        }
        Role::System(name) => (
            None,
            run_system(&run.options, name, &run.settings, &mut transport)?,
        ),
        Role::Application => (
            None,
            run_application(&run.options, &run.settings, &mut transport)?,
        ),
    };
    let success = metrics.as_ref().is_none_or(|m| m.success);
    if let Some(path) = &run.json {
        let outcome = NodeOutcome {
            role,
            metrics,
            transport: figures,
        };
        let text = serde_json::to_string_pretty(&outcome)?;
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(success)
}

/// A fresh directory for one distributed run's sockets and outcome files (removed on drop).
struct RunDir(PathBuf);

impl RunDir {
    fn new(run_id: &str) -> anyhow::Result<Self> {
        let dir = std::env::temp_dir().join(run_id);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(Self(dir))
    }

    fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for RunDir {
    fn drop(&mut self) {
        // Best effort: a leftover directory in the temp dir harms nothing.
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A distributed run's settings beyond the scenario's.
#[derive(Debug, Clone)]
pub struct DistributedRun {
    /// Lock-step, speed, timeouts, faults (per node).
    pub settings: NodeSettings,
    /// The `scenarios` executable to start the roles with (default: this one).
    pub program: Option<PathBuf>,
    /// At most this long for the whole run, wall clock.
    pub wall_timeout: Duration,
}

/// Runs one handover with every role its own child process on unix sockets of a fresh
/// directory; reaps every child, whatever happens; the sim's metrics with every role's
/// transport figures.
///
/// # Errors
/// The scenario is malformed, a child cannot start or fails, the run outlasts its bound.
pub fn run_distributed(
    options: &HandoverOptions,
    run: &DistributedRun,
) -> anyhow::Result<RunMetrics> {
    let scenario = Scenario::load(options)?;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    let run_id = format!("wm-{}-{nanos}", std::process::id());
    let dir = RunDir::new(&run_id)?;
    let program = match &run.program {
        Some(p) => p.clone(),
        None => std::env::current_exe().context("cannot find the scenarios executable")?,
    };
    let mut roles = vec![Role::Sim, Role::Application];
    roles.extend(
        scenario
            .model
            .systems()
            .iter()
            .map(|s| Role::System(s.clone())),
    );
    let socket = |i: usize| {
        format!(
            "unixsock-stream/{}",
            dir.path(&format!("{i}.sock")).display()
        )
    };
    let mut children = Children::new();
    for (i, role) in roles.iter().enumerate() {
        let mut command = Command::new(&program);
        command
            .arg("node")
            .arg("--scenario")
            .arg(&options.scenario)
            .arg("--role")
            .arg(role.to_string())
            .arg("--run-id")
            .arg(&run_id)
            .arg("--listen")
            .arg(socket(i))
            .arg("--parent-pid")
            .arg(std::process::id().to_string())
            .arg("--peer-timeout")
            .arg(run.settings.peer_timeout_secs.to_string())
            .arg("--speed")
            .arg(run.settings.speed.to_string())
            .arg("--loss")
            .arg(run.settings.loss.to_string())
            .arg("--json")
            .arg(dir.path(&format!("{i}.json")));
        // A full mesh: each role connects to every role started before it.
        for j in 0..i {
            command.arg("--connect").arg(socket(j));
        }
        if let Some(seed) = options.seed {
            command.arg("--seed").arg(seed.to_string());
        }
        if let Some(duration) = options.duration_secs {
            command.arg("--duration").arg(duration.to_string());
        }
        if let Some(kind) = options.estimator {
            command.arg("--estimator").arg(kind.to_string());
        }
        if run.settings.lockstep {
            command.arg("--lockstep");
        }
        children.spawn(&role.to_string(), &mut command)?;
    }
    let exits = children.wait_all(run.wall_timeout)?;
    let mut failed: Vec<String> = Vec::new();
    for exit in &exits {
        // The sim exits 1 for a failed handover: that is a result, not a failure to run.
        let run_failed = exit.name == "sim" && exit.status.code() == Some(1);
        if exit.killed || !(exit.status.success() || run_failed) {
            failed.push(format!(
                "{} ({})",
                exit.name,
                if exit.killed {
                    "killed after the wall-clock bound".to_string()
                } else {
                    exit.status.to_string()
                }
            ));
        }
    }
    if !failed.is_empty() {
        bail!(
            "distributed run {run_id}: roles failed: {}",
            failed.join(", ")
        );
    }
    gather(&dir.0, roles.len())
}

/// The sim's metrics with every role's transport figures, from the roles' outcome files.
fn gather(dir: &Path, roles: usize) -> anyhow::Result<RunMetrics> {
    let mut metrics = None;
    let mut transport = BTreeMap::new();
    for i in 0..roles {
        let path = dir.join(format!("{i}.json"));
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("a role wrote no outcome ({})", path.display()))?;
        let outcome: NodeOutcome = serde_json::from_str(&text)
            .with_context(|| format!("a role's outcome is malformed ({})", path.display()))?;
        if outcome.metrics.is_some() {
            metrics = outcome.metrics;
        }
        transport.insert(outcome.role, outcome.transport);
    }
    let mut metrics = metrics.context("the sim reported no metrics")?;
    metrics.transport = Some(transport);
    Ok(metrics)
}
