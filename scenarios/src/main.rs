//! `scenarios`: run an application on the world model headless, optionally recording it.
//!
//! ```text
//! scenarios handover [--scenario PATH.toml] [--seed N] [--runs N] [--duration SECS]
//!                    [--estimator cycle|time-aware|ukf] [--json PATH] [--save PATH.rrd] [--spawn]
//! scenarios multilateration [--scenario PATH.toml] [--seed N] [--runs N] [--duration SECS]
//!                           [--json PATH] [--save PATH.rrd] [--spawn]
//! scenarios replay --scenario MODEL.toml --log LOG.csv [--system NAME]
//!                  [--estimator cycle|time-aware|ukf] [--out ESTIMATES.csv] [--json PATH]
//! scenarios calibrate --scenario MODEL.toml --log LOG.csv --param NAME [--param NAME ...]
//!                     [--json PATH] [--write-model PATH.toml]
//! scenarios lint --scenario PATH.toml [--json [PATH]] [--estimator cycle|time-aware|ukf]
//! ```
//! (handover and multilateration also take `--record-log PATH.csv`.)
//!
//! Exit status: 0 when every run succeeded, 1 when a run failed (for the handover: the baton
//! did not end in B's gripper, or touched the floor; for the multilateration: the start-position
//! error at `goal_secs`, 2 s, was over `goal_start_error_m`, 5 cm), 2 on an error such as a malformed
//! scenario file (the error chain is printed, naming file, line and column) or bad arguments.
//! `lint` exits 0 with warnings, 2 when a query the application declares it needs cannot be
//! answered at all. A handover or multilateration run prints the lint's warnings on stderr
//! when it starts.

use std::path::Path;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Parser as _;
use scenarios::{
    Cli, Command, HandoverArgs, MultiRunMetrics, RunMetrics, run_handover_recorded, run_seeds,
    scenario_name,
};

/// Exit status of a run that completed but did not succeed.
const EXIT_RUN_FAILED: u8 = 1;
/// Exit status of an error (bad file, bad arguments, I/O).
const EXIT_ERROR: u8 = 2;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Handover(args) => handover(args),
        Command::Multilateration(args) => scenarios::run_multilateration_command(args),
        Command::Replay(args) => scenarios::run_replay_command(args),
        Command::Calibrate(args) => scenarios::run_calibrate_command(args),
        Command::Lint(args) => scenarios::run_lint_command(args),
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
/// run in parallel ([`run_seeds`]) and are reported in seed order.
fn handover(args: &HandoverArgs) -> anyhow::Result<bool> {
    let scenario = args.scenario_path();
    let name = scenario_name(&scenario);
    scenarios::print_lint_warnings(&scenario, args.estimator);
    // Without --seed, the first run takes the scenario's seed and the others follow it.
    let first_seed = match args.seed {
        Some(seed) => seed,
        None => {
            sim::SimConfig::from_file(&scenario)
                .with_context(|| format!("reading the seed of {}", scenario.display()))?
                .seed
        }
    };
    let seeds: Vec<u64> = (0..args.runs).map(|i| first_seed.wrapping_add(i)).collect();
    let one_run = |seed: u64| -> anyhow::Result<RunMetrics> {
        if args.distributed {
            return distributed(args, seed);
        }
        let run_index = seed.wrapping_sub(first_seed);
        let mut recorder = args
            .recording
            .recorder(&name, Some(seed), run_index, args.runs)?;
        let user_log = args
            .record_log
            .as_deref()
            .map(|p| scenarios::save_path_for_run(p, run_index, args.runs));
        let keep = user_log.is_some();
        let log = args.bag.log_path(user_log, run_index, args.runs);
        let scans = args.bag.records_scans();
        let options = args.options(Some(seed));
        let metrics = run_handover_recorded(&options, &mut recorder, log.as_deref(), scans)
            .with_context(|| format!("the handover of {} failed to run", scenario.display()))?;
        recorder.finish().context("cannot finish the recording")?;
        if let Some(log) = &log {
            let estimator = args.estimator;
            args.bag
                .finish_run(&scenario, log, keep, estimator, run_index, args.runs)?;
        }
        Ok(metrics)
    };
    // A distributed run starts its own processes: one seed after the other.
    let results: Vec<_> = if args.distributed {
        seeds.iter().map(|&seed| one_run(seed)).collect()
    } else {
        run_seeds(&seeds, &name, one_run)
    };
    let runs = results.into_iter().collect::<anyhow::Result<Vec<_>>>()?;
    for run in &runs {
        println!("{}", summary_line(run));
    }

    let all_succeeded = runs.iter().all(|run| run.success);
    if runs.len() > 1 {
        let multi = MultiRunMetrics::from_runs(runs).context("no runs")?;
        println!(
            "{} of {} runs succeeded (success rate {:.3})",
            multi.run_metrics.iter().filter(|run| run.success).count(),
            multi.runs,
            multi.success_rate
        );
        if let Some(path) = &args.json {
            write_json(path, &multi)?;
        }
    } else if let (Some(path), Some(metrics)) = (&args.json, runs.first()) {
        write_json(path, metrics)?;
    }
    Ok(all_succeeded)
}

/// One distributed handover of `seed` (every role a child process over Zenoh).
#[cfg(feature = "zenoh")]
fn distributed(args: &HandoverArgs, seed: u64) -> anyhow::Result<RunMetrics> {
    let settings = args.distributed_args.settings(None);
    // Free-running at speed K takes duration / K of wall time; lock-step as long as it takes.
    let duration = args.duration.unwrap_or(120.0);
    let wall = if settings.lockstep {
        600.0
    } else {
        duration / settings.speed + 60.0
    };
    let run = scenarios::DistributedRun {
        settings,
        program: None,
        wall_timeout: std::time::Duration::from_secs_f64(wall),
    };
    scenarios::run_distributed(&args.options(Some(seed)), &run)
}

/// Without the `zenoh` feature there is no distributed run.
#[cfg(not(feature = "zenoh"))]
fn distributed(_args: &HandoverArgs, _seed: u64) -> anyhow::Result<RunMetrics> {
    anyhow::bail!(
        "--distributed needs the `zenoh` feature (a build without it runs in one process)"
    )
}

/// Runs `scenarios node`: one role of a distributed handover.
#[cfg(feature = "zenoh")]
fn node(args: &scenarios::NodeArgs) -> anyhow::Result<bool> {
    let scenario = match &args.scenario {
        Some(path) => path.clone(),
        None => std::path::PathBuf::from(scenarios::DEFAULT_HANDOVER_SCENARIO),
    };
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
        settings: args.distributed.settings(args.parent_pid),
        json: args.json.clone(),
    };
    scenarios::run_node(&run)
}

/// One line per run: outcome, simulated time and real-time factor.
fn summary_line(metrics: &RunMetrics) -> String {
    format!(
        "{} seed {}: {}{} (handover {}, baton on floor at end: {}), {:.1} s simulated in {:.2} s ({:.0}x real time)",
        metrics.scenario,
        metrics.seed,
        if metrics.success { "success" } else { "FAILED" },
        metrics
            .failure_reason
            .as_ref()
            .map_or_else(String::new, |r| format!(" [{r}]")),
        if metrics.handover_success {
            "done"
        } else {
            "not done"
        },
        metrics.baton_on_floor_at_end,
        metrics.sim_secs,
        metrics.wall_secs,
        metrics.real_time_factor,
    )
}

/// Writes `value` as pretty JSON with a final newline.
fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let mut text = serde_json::to_string_pretty(value).context("cannot serialise the metrics")?;
    text.push('\n');
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}
