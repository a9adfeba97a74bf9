//! `scenarios`: run an application on the world model headless, optionally recording it.
//!
//! ```text
//! scenarios handover        [RUN OPTIONS] [--distributed [--lockstep] ...]
//! scenarios multilateration [RUN OPTIONS]
//! RUN OPTIONS: [--scenario PATH.toml] [--seed N] [--runs N] [--shard I/K] [--duration SECS]
//!              [--estimator cycle|time-aware|ukf] [--json PATH] [--jsonl PATH]
//!              [--save PATH.rrd | --spawn] [--record-log PATH.csv]
//! scenarios replay --log LOG.csv [--log ...] [--system NAME] [--out ESTIMATES.csv]
//!                  [--scenario MODEL.toml] [--estimator ...] [--json PATH] [--save PATH.rrd | --spawn]
//! scenarios calibrate --log LOG.csv --param NAME [--param NAME ...] [--no-truth]
//!                     [--json PATH] [--write-model PATH.toml] [--scenario MODEL.toml]
//! scenarios lint --scenario PATH.toml [--json [PATH]] [--estimator cycle|time-aware|ukf]
//! scenarios merge A.jsonl B.jsonl ... [--jsonl OUT] [--json SUMMARY]
//! ```
//!
//! Exit status, every subcommand: 0 when every run succeeded, 1 when a run failed or could
//! not run (for the handover: the baton did not end in B's gripper, or touched the floor; for
//! the multilateration: the start-position error at `goal_secs`, 2 s, was over
//! `goal_start_error_m`, 5 cm; for a replay: a view without an answer at the log's truth; for
//! a calibration: a parameter the log cannot observe), 2 on refused input such as a malformed
//! scenario file (the error chain is printed, naming file, line and column) or bad arguments.
//! `lint` exits 0 with warnings, 2 when a query the application declares it needs cannot be
//! answered at all. A handover or multilateration run prints the lint's warnings on stderr
//! when it starts. `RUST_LOG` (e.g. `RUST_LOG=scenarios=debug`) turns on the trace events.

use std::process::ExitCode;

use clap::Parser as _;
use scenarios::{Cli, Command, HandoverApp, HandoverArgs};

/// Exit status of a run that completed but did not succeed.
const EXIT_RUN_FAILED: u8 = 1;
/// Exit status of an error (bad file, bad arguments, I/O).
const EXIT_ERROR: u8 = 2;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .without_time()
        .init();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Handover(args) => handover(args),
        Command::Multilateration(args) => scenarios::run_multilateration_command(args),
        Command::Replay(args) => scenarios::run_replay_command(args),
        Command::Calibrate(args) => scenarios::run_calibrate_command(args),
        Command::Lint(args) => scenarios::run_lint_command(args),
        Command::Merge(args) => scenarios::run_merge_command(args),
        #[cfg(feature = "zenoh")]
        Command::Node(args) => node(args),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(EXIT_RUN_FAILED),
        Err(err) => {
            eprintln!("error: {err}");
            for cause in err.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(EXIT_ERROR)
        }
    }
}

/// Runs `scenarios handover`; `Ok(true)` when every run succeeded. With `--runs N` the seeds
/// run in parallel (one after the other with `--distributed`) and are reported in seed order.
fn handover(args: &HandoverArgs) -> anyhow::Result<bool> {
    let app = HandoverApp {
        distributed: args.distributed.then(|| args.distributed_args.clone()),
        bag: args.bag.clone(),
    };
    scenarios::run_batch(&app, &args.run)
}

/// Runs `scenarios node`: one role of a distributed handover.
#[cfg(feature = "zenoh")]
fn node(args: &scenarios::NodeArgs) -> anyhow::Result<bool> {
    let scenario = scenarios::find_file(
        args.scenario
            .as_deref()
            .unwrap_or(std::path::Path::new(scenarios::DEFAULT_HANDOVER_SCENARIO)),
    );
    let run = scenarios::NodeRun {
        options: scenarios::HandoverOptions {
            scenario,
            seed: args.seed,
            duration_secs: args.duration,
            estimator: args.estimator,
        },
        role: args.role.clone(),
        listen: args.listen.clone(),
        connect: args.connect.clone(),
        run_id: args.run_id.clone(),
        multicast: args.multicast,
        settings: scenarios::NodeSettings {
            clock_file: args.clock_file.clone(),
            recorder: args.with_recorder || args.role == scenarios::NodeRole::Recorder,
            ..args.distributed.settings(args.parent_pid)
        },
        json: args.json.clone(),
        outcome: args.outcome.clone(),
        save: args.save.clone(),
    };
    if args.distributed.kill.is_some() {
        anyhow::bail!("--kill is an option of `handover --distributed`, not of one node");
    }
    scenarios::run_node(&run)
}
