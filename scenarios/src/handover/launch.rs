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
    /// Where the role writes its [`NodeOutcome`] as JSON.
    pub json: Option<PathBuf>,
    /// Where the role writes its [`NodeOutcome`] in the wire encoding (lossless: a parent
    /// reads it back bit for bit, where JSON's decimal floats need not parse back exactly).
    pub outcome: Option<PathBuf>,
    /// The recorder role's Rerun recording (`--save`).
    pub save: Option<PathBuf>,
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
        Role::Recorder => {
            let save = run
                .save
                .as_deref()
                .context("the recorder role needs --save PATH.rrd")?;
            (
                None,
                super::distributed::run_recorder(
                    &run.options,
                    &run.settings,
                    &mut transport,
                    save,
                )?,
            )
        }
    };
    let success = metrics.as_ref().is_none_or(|m| m.success);
    let outcome = NodeOutcome {
        role,
        metrics,
        transport: figures,
    };
    if let Some(path) = &run.json {
        let text = serde_json::to_string_pretty(&outcome)?;
        std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = &run.outcome {
        let bytes = crate::transport::encode(&outcome)?;
        std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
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

/// A role killed mid-run (a fault of a distributed run), and restarted.
#[derive(Debug, Clone, PartialEq)]
pub struct Kill {
    /// The role killed (a system: the sim and the application hold the run).
    pub role: Role,
    /// When, simulated s (as the sim's clock says).
    pub at_secs: f64,
    /// Restarted this long after, wall-clock s; `None`: never.
    pub restart_after_secs: Option<f64>,
}

impl std::str::FromStr for Kill {
    type Err = String;

    /// `system:NAME@SECS`.
    fn from_str(text: &str) -> Result<Self, String> {
        let (role, at) = text
            .rsplit_once('@')
            .ok_or_else(|| format!("`{text}`: expected ROLE@SECS, e.g. system:youbot_b@12.0"))?;
        let role: Role = role.parse()?;
        if !matches!(role, Role::System(_)) {
            return Err(format!(
                "`{text}`: only a system can be killed (the sim and the application hold the run)"
            ));
        }
        let at_secs: f64 = at
            .parse()
            .map_err(|e| format!("`{text}`: the time `{at}` is not a number ({e})"))?;
        if !at_secs.is_finite() || at_secs < 0.0 {
            return Err(format!(
                "`{text}`: the time must be finite and non-negative"
            ));
        }
        Ok(Self {
            role,
            at_secs,
            restart_after_secs: None,
        })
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
    /// A role to kill mid-run (free-running only), and when to restart it.
    pub kill: Option<Kill>,
    /// A Rerun recording of the run by a `recorder` role, to this file.
    pub save: Option<PathBuf>,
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
    if run.save.is_some() {
        roles.push(Role::Recorder);
    }
    if run.kill.is_some() && run.settings.lockstep {
        bail!("--kill needs a free-running run: in lock-step the sim waits for the killed role");
    }
    if let Some(kill) = &run.kill
        && !roles.contains(&kill.role)
    {
        bail!("--kill {}: the model has no such role", kill.role);
    }
    let socket = |name: &str| {
        format!(
            "unixsock-stream/{}",
            dir.path(&format!("{name}.sock")).display()
        )
    };
    let clock = dir.path("clock");
    // One role's command line; `connect`: the roles it connects to (a full mesh: each
    // connects to every role started before it; a restarted one to every other).
    let command_of = |i: usize, listen: &str, connect: &[usize]| {
        let role = &roles[i];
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
            .arg(socket(listen))
            .arg("--parent-pid")
            .arg(std::process::id().to_string())
            .arg("--peer-timeout")
            .arg(run.settings.peer_timeout_secs.to_string())
            .arg("--speed")
            .arg(run.settings.speed.to_string())
            .arg("--loss")
            .arg(run.settings.loss.to_string())
            .arg("--delay")
            .arg(run.settings.delay_secs.to_string())
            .arg("--jitter")
            .arg(run.settings.jitter_secs.to_string())
            .arg("--change-delay")
            .arg(run.settings.change_delay_secs.to_string())
            .arg("--watchdog")
            .arg(run.settings.watchdog_secs.to_string())
            .arg("--outcome")
            .arg(dir.path(&format!("{i}.outcome")));
        for j in connect {
            command.arg("--connect").arg(socket(&j.to_string()));
        }
        if *role == Role::Sim {
            command.arg("--clock-file").arg(&clock);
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
        if let Some(save) = &run.save {
            command.arg("--with-recorder");
            if *role == Role::Recorder {
                command.arg("--save").arg(save);
            }
        }
        command
    };
    let mut children = Children::new();
    for (i, role) in roles.iter().enumerate() {
        let before: Vec<usize> = (0..i).collect();
        children.spawn(
            &role.to_string(),
            &mut command_of(i, &i.to_string(), &before),
        )?;
    }
    let deadline = std::time::Instant::now() + run.wall_timeout;
    let mut exits = Vec::new();
    let mut restarts = 0u64;
    if let Some(kill) = &run.kill {
        let name = kill.role.to_string();
        let index = roles
            .iter()
            .position(|r| *r == kill.role)
            .unwrap_or_default();
        // Wait for the sim's clock to pass the time (or the run to end first).
        let killed = loop {
            exits.extend(children.try_reap()?);
            if children.running().iter().all(|(n, _)| *n != name) {
                break false;
            }
            let now: Option<f64> = std::fs::read_to_string(&clock)
                .ok()
                .and_then(|t| t.trim().parse().ok());
            if now.is_some_and(|t| t >= kill.at_secs) {
                children.kill(&name)?;
                break true;
            }
            if std::time::Instant::now() >= deadline {
                break false;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        if killed && let Some(after) = kill.restart_after_secs {
            std::thread::sleep(Duration::from_secs_f64(after));
            let others: Vec<usize> = (0..roles.len()).filter(|j| *j != index).collect();
            children.spawn(&name, &mut command_of(index, &format!("{index}r"), &others))?;
            restarts += 1;
        }
    }
    let left = deadline.saturating_duration_since(std::time::Instant::now());
    exits.extend(children.wait_all(left)?);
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
    let mut metrics = gather(&dir.0, roles.len())?;
    if let Some(kill) = &run.kill
        && let Some(figures) = metrics
            .transport
            .as_mut()
            .and_then(|t| t.get_mut(&kill.role.to_string()))
    {
        figures.restarts = restarts;
    }
    Ok(metrics)
}

/// The sim's metrics with every role's transport figures, from the roles' outcome files.
fn gather(dir: &Path, roles: usize) -> anyhow::Result<RunMetrics> {
    let mut metrics = None;
    let mut transport = BTreeMap::new();
    for i in 0..roles {
        let path = dir.join(format!("{i}.outcome"));
        let bytes = std::fs::read(&path)
            .with_context(|| format!("a role wrote no outcome ({})", path.display()))?;
        let outcome: NodeOutcome = crate::transport::decode(&bytes)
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

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, reason = "tests")]
mod tests {
    use super::*;

    #[test]
    fn a_kill_names_a_system_and_a_time() {
        let kill: Kill = "system:youbot_b@12.5".parse().unwrap();
        assert_eq!(kill.role, Role::System("youbot_b".into()));
        assert_eq!(kill.at_secs, 12.5);
        assert_eq!(kill.restart_after_secs, None);
        for (bad, says) in [
            ("system:youbot_b", "ROLE@SECS"),
            ("sim@3", "only a system"),
            ("application@3", "only a system"),
            ("system:youbot_b@soon", "not a number"),
            ("system:youbot_b@-1", "non-negative"),
            ("system:youbot_b@NaN", "finite"),
            ("robot@1", "unknown role"),
        ] {
            let error = bad.parse::<Kill>().unwrap_err();
            assert!(error.contains(says), "{bad}: {error}");
        }
    }
}
