//! The handover with each role its own process (paper §3 Fig. 2): `sim` (the simulation and
//! its devices, the only holder of ground truth), one `system:NAME` per system of the model
//! (its own copy of the model, its own view and estimator, its own robots' control) and the
//! `application` (the common logical model: every topology change, and the tasks). They run
//! the same code as the single-process run ([`super::HandoverRun`]): [`Reality`],
//! [`SystemNode`] and [`Machine`], with their messages carried by a [`Transport`].
//!
//! Keys (under the run's namespace `wm/<run id>/`):
//!
//! | key | from → to | message |
//! |---|---|---|
//! | `hello/<role>` | every role → every role | [`Hello`], until the run starts |
//! | `sim/step/<system>` | sim → system | [`StepMsg`]: one physics step's samples and scans |
//! | `system/<system>/reports` | system → application | [`ReportsMsg`] at a control tick |
//! | `system/<system>/commands` | system → sim | [`CommandsMsg`] at a control tick |
//! | `app/decision` | application → systems, sim, recorder | [`DecisionMsg`]: task, progress, changes |
//! | `system/<system>/estimates` | system → sim, recorder | [`EstimatesMsg`], for the metrics |
//! | `app/snapshot` | queryable of the application | [`SnapshotMsg`]: every change so far |
//! | `sim/truth` | sim → recorder | [`TruthMsg`] at a control tick (only with a recorder) |
//! | `sim/end` | sim → every role | [`EndMsg`] |
//!
//! The `recorder` (optional, `NodeSettings::recorder`) writes a Rerun recording of what it
//! hears: each view's estimates, the sim's ground truth, their errors, the topology changes.
//!
//! Lock-step: the sim takes its next physics step only once every system has sent its
//! commands and estimates of a control tick and the application its decision: the run is the
//! single-process run, message for message. Free-running: the sim paces simulated time to the
//! wall clock and takes whatever has arrived.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use serde::{Deserialize, Serialize, de::DeserializeOwned};
use worldmodel::{Pose, Sample, World};

use super::machine::Progress;
use super::protocol::{ModelChange, Report, Task};
use super::{Commands, HandoverConfig, Machine, Reality, Scenario, SystemNode};
use crate::offline::LogWriter;
use crate::transport::{Received, Transport};
use crate::{HandoverOptions, RunMetrics, TransportFigures};

mod handshake;
mod link;
mod recorder;

use handshake::announce;
use link::Link;
pub use recorder::run_recorder;

/// A role announces itself until the run starts, with the roles it has heard.
///
/// Hearing a peer's hello proves the route from that peer: the peer declared its
/// subscriptions before it announced, and a hello reaches only a peer whose own subscription
/// it has learnt. So a role that has heard every other role can reach each of them, and the
/// sim starts the run only when every role has said so: no message of the run is lost to a
/// route still being set up.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// `sim`, `application`, `system:NAME`, `recorder`.
    pub role: String,
    /// The roles it has heard a hello from, sorted.
    pub heard: Vec<String>,
}

/// One physics step's deliveries to one system.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepMsg {
    /// The step's number (1 for the first).
    pub step: u64,
    /// Simulated time after the step, s.
    pub t_secs: f64,
    /// A control tick is due after it.
    pub control: bool,
    /// The samples that arrived at the system, in order.
    pub samples: Vec<Sample>,
    /// The laser scans that arrived at it, in order.
    pub scans: Vec<sim::LaserScan>,
    /// Wall-clock time the sim sent it, ns since the Unix epoch (for the latency figures
    /// only; nothing decides on it).
    pub sent_unix_ns: u64,
}

/// Nanoseconds since the Unix epoch now (0 if the clock is before it).
fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// A system's reports of a control tick.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReportsMsg {
    /// The step of the tick.
    pub step: u64,
    /// Its time, s.
    pub t_secs: f64,
    /// One per robot the system drives.
    pub reports: Vec<Report>,
}

/// A system's commands of a control tick.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommandsMsg {
    /// The step of the tick.
    pub step: u64,
    /// What its robots are told.
    pub commands: Commands,
}

/// The application's decision at a control tick.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DecisionMsg {
    /// The step of the tick.
    pub step: u64,
    /// Its time, s: the changes are applied at it.
    pub t_secs: f64,
    /// The sequence number of the first change (changes are numbered from 0 over the run).
    pub first_seq: u64,
    /// The topology changes, with their whole content.
    pub changes: Vec<ModelChange>,
    /// The task until the next tick.
    pub task: Task,
    /// Where the application is.
    pub progress: Progress,
}

/// A system's estimates after a control tick, for the metrics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimatesMsg {
    /// The step of the tick.
    pub step: u64,
    /// One per tracked frame, in Origin.
    pub estimates: Vec<Option<Pose>>,
}

/// The ground truth of what the views estimate at a control tick, for the recorder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthMsg {
    /// The step of the tick.
    pub step: u64,
    /// Its time, s.
    pub t_secs: f64,
    /// One per tracked frame (as [`EstimatesMsg::estimates`]), in Origin, of what its
    /// estimate stands for (a Start Position: the odometry frame).
    pub truth: Vec<Option<Pose>>,
}

/// Every topology change so far: what a system that missed one rebuilds its model from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SnapshotMsg {
    /// The changes, numbered from 0, with the time each was made at.
    pub changes: Vec<(u64, f64, ModelChange)>,
    /// The current task.
    pub task: Task,
}

/// The run is over.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EndMsg {
    /// Simulated time at the end, s.
    pub t_secs: f64,
}

/// A role of a distributed run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Role {
    /// The simulation.
    Sim,
    /// One system of the model.
    System(String),
    /// The application.
    Application,
    /// The Rerun recording of what it hears (optional).
    Recorder,
}

impl std::str::FromStr for Role {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "sim" => Ok(Role::Sim),
            "application" => Ok(Role::Application),
            "recorder" => Ok(Role::Recorder),
            _ => match text.strip_prefix("system:") {
                Some(name) if !name.is_empty() => Ok(Role::System(name.to_string())),
                _ => Err(format!(
                    "unknown role `{text}`: sim, application, recorder or system:NAME"
                )),
            },
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Role::Sim => f.write_str("sim"),
            Role::Application => f.write_str("application"),
            Role::Recorder => f.write_str("recorder"),
            Role::System(name) => write!(f, "system:{name}"),
        }
    }
}

/// How a node runs.
#[derive(Clone, Debug)]
pub struct NodeSettings {
    /// Lock-step (deterministic) or free-running.
    pub lockstep: bool,
    /// Free-running: simulated seconds per wall second.
    pub speed: f64,
    /// A peer silent this long ends the node with an error, s.
    pub peer_timeout_secs: f64,
    /// The parent process: the node ends when it is gone.
    pub parent_pid: Option<u32>,
    /// Probability that a sample on a system's sample topic is lost (seeded by the run's
    /// seed and the system).
    pub loss: f64,
    /// Extra delay of every sample on a system's sample topic, simulated s.
    pub delay_secs: f64,
    /// Jitter on that delay: each sample waits `delay + jitter · u` more, `u` uniform in
    /// [0, 1) (seeded), in order (a link does not reorder), simulated s.
    pub jitter_secs: f64,
    /// Every decision of the application reaches a system this much later (its task and
    /// topology changes), simulated s.
    pub change_delay_secs: f64,
    /// The sim stops a system's bases when that system's commands have been missing this
    /// long (free-running: a robot's driver watchdog; a killed system's robot stands),
    /// simulated s.
    pub watchdog_secs: f64,
    /// The sim writes its simulated time there at each control tick (for the parent of a
    /// distributed run: when to kill a role).
    pub clock_file: Option<std::path::PathBuf>,
    /// A `recorder` role takes part in the run (the handshake waits for it; the sim
    /// publishes the ground truth for it).
    pub recorder: bool,
}

impl Default for NodeSettings {
    fn default() -> Self {
        Self {
            lockstep: true,
            speed: 1.0,
            peer_timeout_secs: 10.0,
            parent_pid: None,
            loss: 0.0,
            delay_secs: 0.0,
            jitter_secs: 0.0,
            change_delay_secs: 0.0,
            watchdog_secs: 0.5,
            clock_file: None,
            recorder: false,
        }
    }
}

/// A node's inbox: messages by key, decoded on demand, malformed ones counted and dropped.
struct Mailbox<'t> {
    transport: &'t mut dyn Transport,
    queues: BTreeMap<String, VecDeque<Vec<u8>>>,
    figures: TransportFigures,
    warned: std::collections::BTreeSet<String>,
    settings: NodeSettings,
}

impl<'t> Mailbox<'t> {
    fn new(transport: &'t mut dyn Transport, settings: NodeSettings) -> Self {
        Self {
            transport,
            queues: BTreeMap::new(),
            figures: TransportFigures::default(),
            warned: std::collections::BTreeSet::new(),
            settings,
        }
    }

    fn put<T: Serialize>(&mut self, key: &str, message: &T) -> anyhow::Result<()> {
        let bytes = crate::transport::encode(message)?;
        self.transport.put(key, &bytes)?;
        self.figures.sent += 1;
        Ok(())
    }

    /// Receives for at most `slice`, queueing what came (answering snapshot queries with
    /// `snapshot`).
    fn pump(&mut self, slice: Duration, snapshot: Option<&SnapshotMsg>) -> anyhow::Result<()> {
        if let Some(pid) = self.settings.parent_pid
            && std::os::unix::process::parent_id() != pid
        {
            bail!("the parent process {pid} is gone");
        }
        match self.transport.recv_timeout(slice)? {
            Some(Received::Put { key, payload }) => {
                self.queues.entry(key).or_default().push_back(payload);
            }
            Some(Received::Query { key, id }) => {
                if let Some(snapshot) = snapshot {
                    let bytes = crate::transport::encode(snapshot)?;
                    self.transport.reply(id, &bytes)?;
                } else {
                    self.note_malformed(&key, "a query this node does not serve");
                }
            }
            None => {}
        }
        Ok(())
    }

    fn note_malformed(&mut self, key: &str, why: &str) {
        self.figures.malformed += 1;
        if self.warned.insert(key.to_string()) {
            eprintln!("warning: dropped a message on `{key}`: {why}");
        }
    }

    /// The next decodable message on `key` already received, if any.
    fn take<T: DeserializeOwned>(&mut self, key: &str) -> Option<T> {
        loop {
            let bytes = self.queues.get_mut(key)?.pop_front()?;
            match crate::transport::decode::<T>(&bytes) {
                Ok(message) => {
                    self.figures.received += 1;
                    return Some(message);
                }
                Err(e) => self.note_malformed(key, &e.to_string()),
            }
        }
    }

    /// Waits for a message on `key` that `accept` takes (others on that key are dropped as
    /// stale), at most the peer timeout.
    fn wait_for<T: DeserializeOwned>(
        &mut self,
        key: &str,
        accept: impl Fn(&T) -> bool,
        snapshot: Option<&SnapshotMsg>,
    ) -> anyhow::Result<T> {
        let deadline = Instant::now() + Duration::from_secs_f64(self.settings.peer_timeout_secs);
        loop {
            while let Some(message) = self.take::<T>(key) {
                if accept(&message) {
                    return Ok(message);
                }
            }
            if Instant::now() >= deadline {
                bail!(
                    "no message on `{key}` for {} s: the peer is silent",
                    self.settings.peer_timeout_secs
                );
            }
            self.pump(Duration::from_millis(50), snapshot)?;
        }
    }
}

/// The tracked frames' estimates etc. need the same loading as the single-process run.
fn load(options: &HandoverOptions) -> anyhow::Result<(Scenario, f64)> {
    let scenario = Scenario::load(options)?;
    let duration = options.duration_secs.unwrap_or(scenario.app.duration_secs);
    Ok((scenario, duration))
}

/// Runs the `sim` role: the physics and the devices; waits for every other role, steps, sends
/// each system its deliveries, applies the commands and judges the run. Returns the metrics.
///
/// # Errors
/// A malformed scenario, a transport failure, a silent peer, a refused command.
pub fn run_sim(
    options: &HandoverOptions,
    settings: &NodeSettings,
    transport: &mut dyn Transport,
) -> anyhow::Result<(RunMetrics, TransportFigures)> {
    let wall = Instant::now();
    let (scenario, duration) = load(options)?;
    let systems = scenario.model.systems().to_vec();
    let mut reality = Reality::new(&scenario, duration)?;
    let tracked = super::tracked_frames(&scenario.app);
    transport.subscribe("system/*/commands")?;
    transport.subscribe("system/*/estimates")?;
    transport.subscribe("app/decision")?;
    transport.subscribe("hello/*")?;
    let mut mail = Mailbox::new(transport, settings.clone());
    // The run starts once every role has heard every other: then every route stands.
    announce(&mut mail, "sim", &scenario, |_, handshake| {
        handshake.all_heard_all()
    })?;
    let mut log = LogWriter::disabled();
    let started = Instant::now();
    let mut commanded_at: BTreeMap<String, f64> = BTreeMap::new();
    let mut stopped: std::collections::BTreeSet<String> = std::collections::BTreeSet::new();
    while !reality.is_done() {
        if !settings.lockstep {
            // Free-running: what has arrived goes to the robots before the next physics step,
            // as a driver applies a command when it comes (the commands of a control tick
            // reach the step after it, as in lock-step, when they arrive in time).
            while let Some(d) = mail.take::<DecisionMsg>("app/decision") {
                reality.set_progress(d.progress);
            }
            for system in &systems {
                while let Some(mut c) =
                    mail.take::<CommandsMsg>(&format!("system/{system}/commands"))
                {
                    reality.apply(&mut c.commands)?;
                    commanded_at.insert(system.clone(), reality.time_secs());
                }
            }
        }
        let control = reality.step_physics();
        let step = reality.steps();
        let t = reality.time_secs();
        let mut out = reality.take_output();
        for system in &systems {
            let message = StepMsg {
                step,
                t_secs: t,
                control,
                samples: out
                    .samples
                    .iter()
                    .filter(|d| *d.receiver == **system)
                    .map(|d| d.sample.clone())
                    .collect(),
                scans: out
                    .scans
                    .iter()
                    .filter(|s| s.receiver == *system)
                    .cloned()
                    .collect(),
                sent_unix_ns: unix_ns(),
            };
            mail.put(&format!("sim/step/{system}"), &message)?;
        }
        out.samples.clear();
        reality.give_back(out);
        if control && settings.recorder {
            let truth = tracked
                .iter()
                .map(|frame| super::record::truth_of_estimate(reality.sim(), &scenario.app, frame))
                .collect();
            mail.put(
                "sim/truth",
                &TruthMsg {
                    step,
                    t_secs: t,
                    truth,
                },
            )?;
        }
        if control {
            if settings.lockstep {
                let decision: DecisionMsg =
                    mail.wait_for("app/decision", |d: &DecisionMsg| d.step >= step, None)?;
                reality.set_progress(decision.progress);
                let mut estimates = Vec::new();
                for system in &systems {
                    let mut commands: CommandsMsg = mail.wait_for(
                        &format!("system/{system}/commands"),
                        |c: &CommandsMsg| c.step >= step,
                        None,
                    )?;
                    reality.apply(&mut commands.commands)?;
                    let e: EstimatesMsg = mail.wait_for(
                        &format!("system/{system}/estimates"),
                        |e: &EstimatesMsg| e.step >= step,
                        None,
                    )?;
                    estimates.push((system.as_str(), e.estimates));
                }
                reality.accumulate_errors(&scenario.model, &estimates, t, &mut log)?;
            } else {
                // Free-running: the estimates that have arrived.
                let mut estimates = Vec::new();
                for system in &systems {
                    // The driver's watchdog: a silent controller's base stops (once).
                    let since = commanded_at.get(system).copied().unwrap_or(0.0);
                    if t - since > settings.watchdog_secs && !stopped.contains(system) {
                        reality.stop_robots_of(system)?;
                        stopped.insert(system.clone());
                        mail.figures.watchdog_stops += 1;
                    } else if t - since <= settings.watchdog_secs {
                        stopped.remove(system);
                    }
                    let mut last = None;
                    while let Some(e) =
                        mail.take::<EstimatesMsg>(&format!("system/{system}/estimates"))
                    {
                        last = Some(e.estimates);
                    }
                    if let Some(e) = last {
                        estimates.push((system.as_str(), e));
                    }
                }
                reality.accumulate_errors(&scenario.model, &estimates, t, &mut log)?;
            }
        }
        reality.observe_outcome();
        if control && let Some(path) = &settings.clock_file {
            // Best effort: the parent reads it only to time a fault.
            let _ = std::fs::write(path, format!("{t}"));
        }
        if !settings.lockstep {
            // Pace simulated time to the wall clock, taking in messages meanwhile.
            let due = Duration::from_secs_f64(t / settings.speed.max(1e-9));
            loop {
                let now = started.elapsed();
                if now >= due {
                    break;
                }
                mail.pump((due - now).min(Duration::from_millis(5)), None)?;
            }
            mail.pump(Duration::ZERO, None)?;
        }
    }
    mail.put(
        "sim/end",
        &EndMsg {
            t_secs: reality.time_secs(),
        },
    )?;
    let figures = mail.figures.clone();
    Ok((reality.metrics(wall.elapsed().as_secs_f64()), figures))
}

fn has(mail: &Mailbox<'_>, key: &str) -> bool {
    mail.queues.get(key).is_some_and(|q| !q.is_empty())
}

/// Runs one `system:NAME` role: its own model copy and view, fed by its own sensors; the
/// pole detection on its scans; its robots' control on the application's tasks.
///
/// # Errors
/// A malformed scenario, an unknown system, a transport failure, a silent peer.
pub fn run_system(
    options: &HandoverOptions,
    system: &str,
    settings: &NodeSettings,
    transport: &mut dyn Transport,
) -> anyhow::Result<TransportFigures> {
    let (scenario, _) = load(options)?;
    if !scenario.model.systems().iter().any(|s| s == system) {
        bail!(
            "the model has no system `{system}` (it has {:?})",
            scenario.model.systems()
        );
    }
    let app = scenario.app.clone();
    let mut world = scenario.world(options.estimator)?;
    let mut node = SystemNode::new(system, &app, world.model())?;
    let frames = super::tracked_frames(&app);
    let step_key = format!("sim/step/{system}");
    transport.subscribe(&step_key)?;
    transport.subscribe("app/decision")?;
    transport.subscribe("sim/end")?;
    // Declared last: a peer that has heard this role knows every subscription above.
    transport.subscribe("hello/*")?;
    let mut mail = Mailbox::new(transport, settings.clone());
    let role = format!("system:{system}");
    announce(&mut mail, &role, &scenario, |m, _| has(m, &step_key))?;
    let mut next_seq = 0u64;
    let mut last_heard = Instant::now();
    let started = Instant::now();
    let mut latencies_ms = Vec::new();
    let mut samples = 0u64;
    let mut dropped = 0u64;
    let mut last_step: Option<u64> = None;
    let mut link = Link::new(settings, scenario.sim_config.seed, system);
    // Decisions not applied yet, in order: each is applied at the first step at least
    // `change_delay_secs` after its tick (without a delay: at once).
    let mut late: VecDeque<DecisionMsg> = VecDeque::new();
    let delay = settings.change_delay_secs;
    loop {
        if has(&mail, "sim/end") {
            break;
        }
        if !settings.lockstep {
            while let Some(d) = mail.take::<DecisionMsg>("app/decision") {
                late.push_back(d);
            }
        }
        let Some(step) = mail.take::<StepMsg>(&step_key) else {
            if last_heard.elapsed().as_secs_f64() > settings.peer_timeout_secs {
                bail!("{role}: the simulation is silent");
            }
            mail.pump(Duration::from_millis(50), None)?;
            continue;
        };
        last_heard = Instant::now();
        // The steps come in order; a gap is a lost message (lock-step: the run is broken).
        let expected = last_step.map_or(1, |s| s + 1);
        if step.step < expected {
            continue; // a duplicate
        }
        if step.step > expected && (settings.lockstep || last_step.is_some()) {
            if settings.lockstep {
                bail!(
                    "{role}: the simulation's steps {expected}..{} never arrived",
                    step.step - 1
                );
            }
            mail.figures.missed_steps += step.step - expected;
        }
        last_step = Some(step.step);
        while let Some(d) = late.pop_front_if(|d| d.t_secs + delay <= step.t_secs) {
            apply_decision(&mut world, &mut node, &mut next_seq, &d, &mut mail)?;
        }
        #[allow(clippy::cast_precision_loss)] // latencies of at most hours
        latencies_ms.push(unix_ns().saturating_sub(step.sent_unix_ns) as f64 * 1e-6);
        for sample in step.samples {
            if !link.pass() {
                dropped += 1;
                continue;
            }
            link.send(step.t_secs, sample);
        }
        while let Some(sample) = link.due(step.t_secs) {
            samples += 1;
            node.ingest(&mut world, sample)?;
        }
        for scan in &step.scans {
            node.scan(&mut world, &app, scan)?;
        }
        if step.control {
            let mut commands = Commands::default();
            let reports = node.tick(&world, &app, step.t_secs, &mut commands)?;
            mail.put(
                &format!("system/{system}/reports"),
                &ReportsMsg {
                    step: step.step,
                    t_secs: step.t_secs,
                    reports,
                },
            )?;
            mail.put(
                &format!("system/{system}/commands"),
                &CommandsMsg {
                    step: step.step,
                    commands,
                },
            )?;
            if settings.lockstep {
                let d: DecisionMsg =
                    mail.wait_for("app/decision", |d: &DecisionMsg| d.step >= step.step, None)?;
                late.push_back(d);
                // Its tick's decision, at once unless `change_delay_secs` holds it back.
                while let Some(d) = late.pop_front_if(|d| d.t_secs + delay <= step.t_secs) {
                    apply_decision(&mut world, &mut node, &mut next_seq, &d, &mut mail)?;
                }
            }
            mail.put(
                &format!("system/{system}/estimates"),
                &EstimatesMsg {
                    step: step.step,
                    estimates: node.estimates(&world, &app, &frames),
                },
            )?;
        }
    }
    let mut figures = mail.figures.clone();
    figures.samples = samples;
    figures.dropped = dropped;
    #[allow(clippy::cast_precision_loss)] // counts far below 2^52
    {
        figures.samples_per_sec = samples as f64 / started.elapsed().as_secs_f64().max(1e-9);
    }
    latencies_ms.sort_by(f64::total_cmp);
    figures.latency_median_ms = percentile(&latencies_ms, 0.5);
    figures.latency_p99_ms = percentile(&latencies_ms, 0.99);
    Ok(figures)
}

/// The `q` quantile of sorted values (nearest rank; 0 for none).
fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_precision_loss
    )]
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// Applies a decision to a system's model copy: its changes in sequence (a gap: the missed
/// ones from the application's snapshot first), then its task.
fn apply_decision(
    world: &mut World,
    node: &mut SystemNode,
    next_seq: &mut u64,
    d: &DecisionMsg,
    mail: &mut Mailbox<'_>,
) -> anyhow::Result<()> {
    if d.first_seq > *next_seq {
        let timeout = Duration::from_secs_f64(mail.settings.peer_timeout_secs);
        let bytes = mail
            .transport
            .get("app/snapshot", timeout)?
            .context("missed a topology change, and the application answers no snapshot")?;
        let snapshot: SnapshotMsg = crate::transport::decode(&bytes)?;
        mail.figures.snapshots += 1;
        for (seq, t_secs, change) in &snapshot.changes {
            if *seq >= *next_seq && *seq < d.first_seq {
                change.apply(world, *t_secs)?;
                *next_seq = seq + 1;
            }
        }
    }
    let present = world
        .view(node.system())
        .ok()
        .and_then(worldmodel::WorldView::present_secs);
    for (k, change) in d.changes.iter().enumerate() {
        let seq = d.first_seq + k as u64;
        if seq < *next_seq {
            continue; // already applied (from a snapshot)
        }
        if let Some(lag) = present.map(|p| p - d.t_secs).filter(|lag| *lag > 0.0) {
            mail.figures.changes_behind_present += 1;
            mail.figures.change_lag_max_secs = mail.figures.change_lag_max_secs.max(lag);
        }
        change
            .apply(world, d.t_secs)
            .with_context(|| format!("the topology change #{seq} {change:?} was refused"))?;
        *next_seq = seq + 1;
    }
    node.follow(d.task.clone());
    Ok(())
}

/// Runs the `application` role: the common logical model; decides each control tick on the
/// systems' reports and publishes the decision; answers snapshot queries.
///
/// # Errors
/// A malformed scenario, a transport failure, a silent peer.
pub fn run_application(
    options: &HandoverOptions,
    settings: &NodeSettings,
    transport: &mut dyn Transport,
) -> anyhow::Result<TransportFigures> {
    let (scenario, _) = load(options)?;
    let app: HandoverConfig = scenario.app.clone();
    let roles = scenario.roles()?;
    let systems = scenario.model.systems().to_vec();
    let mut model = scenario.model.clone();
    transport.subscribe("system/*/reports")?;
    transport.subscribe("sim/end")?;
    transport.declare_queryable("app/snapshot")?;
    // Declared last: a peer that has heard this role knows every declaration above.
    transport.subscribe("hello/*")?;
    let mut mail = Mailbox::new(transport, settings.clone());
    let first = format!("system/{}/reports", systems.first().context("no system")?);
    announce(&mut mail, "application", &scenario, |m, _| {
        has(m, &first) || has(m, "sim/end")
    })?;
    let mut machine = Machine::default();
    let mut snapshot = SnapshotMsg {
        changes: Vec::new(),
        task: machine.task(),
    };
    let mut last_step = 0u64;
    let mut heard = Instant::now();
    loop {
        // The reports of the next tick from every system (free-running: from those that sent
        // one within a control period or two).
        let mut gathered: BTreeMap<&str, ReportsMsg> = BTreeMap::new();
        let mut first_at: Option<Instant> = None;
        loop {
            if has(&mail, "sim/end") {
                return Ok(mail.figures.clone());
            }
            for system in &systems {
                let key = format!("system/{system}/reports");
                while let Some(m) = mail.take::<ReportsMsg>(&key) {
                    if m.step > last_step {
                        first_at.get_or_insert_with(Instant::now);
                        gathered.insert(system.as_str(), m);
                    }
                }
            }
            if gathered.len() == systems.len() {
                break;
            }
            let waited = first_at.map(|f| f.elapsed().as_secs_f64());
            if !settings.lockstep && waited.is_some_and(|w| w > 0.2) {
                break;
            }
            if heard.elapsed().as_secs_f64() > settings.peer_timeout_secs {
                bail!(
                    "application: no system reported for {} s",
                    settings.peer_timeout_secs
                );
            }
            mail.pump(Duration::from_millis(20), Some(&snapshot))?;
        }
        heard = Instant::now();
        let mut reports = Vec::new();
        let mut tick: Option<(u64, f64)> = None;
        for (system, message) in gathered {
            match tick {
                Some((step, _)) if settings.lockstep && message.step != step => bail!(
                    "`{system}` reported step {} in the tick of step {step}",
                    message.step
                ),
                Some((step, _)) if message.step <= step => {}
                _ => tick = Some((message.step, message.t_secs)),
            }
            reports.extend(message.reports);
        }
        let Some((step, t)) = tick else { continue };
        last_step = step;
        let decision = machine.tick(&app, roles, &reports, t);
        let first_seq = snapshot.changes.len() as u64;
        for (k, change) in decision.changes.iter().enumerate() {
            change
                .apply_to_model(&mut model)
                .with_context(|| format!("the application's own change {change:?} failed"))?;
            snapshot
                .changes
                .push((first_seq + k as u64, t, change.clone()));
        }
        snapshot.task = machine.task();
        mail.put(
            "app/decision",
            &DecisionMsg {
                step,
                t_secs: t,
                first_seq,
                changes: decision.changes,
                task: machine.task(),
                progress: machine.progress(),
            },
        )?;
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, reason = "tests")]
mod tests {
    use super::*;
    #[test]
    fn roles_parse_and_print_back() {
        for text in ["sim", "application", "recorder", "system:youbot_b"] {
            assert_eq!(text.parse::<Role>().unwrap().to_string(), text);
        }
        for bad in ["", "system:", "Recorder", "System:a"] {
            assert!(bad.parse::<Role>().is_err(), "{bad}");
        }
    }
}
