//! The run options every application subcommand shares (`--scenario --seed --runs --shard
//! --duration --estimator --json --jsonl --save --spawn --record-log`), and where a file named
//! on the command line is found.
//!
//! Each application's `Args` struct flattens the groups that apply to it (one
//! `#[command(flatten)]` line each), so the options are spelled, documented and checked in
//! one place: [`RunArgs`] for the live runs (`handover`, `multilateration`),
//! [`ScenarioArgs`] + [`EstimatorArgs`] + [`OutputArgs`] for `replay`, [`ScenarioArgs`] for
//! `calibrate`.

use std::path::{Path, PathBuf};

use clap::Args;
use worldmodel::EstimatorKind;

use crate::RecordingArgs;

/// The largest `--runs`.
pub(crate) const MAX_RUNS: u64 = 1_000_000;

/// `--scenario`: the scenario (or model) file.
#[derive(Debug, Clone, Default, Args)]
#[command(next_help_heading = "Run options")]
pub struct ScenarioArgs {
    /// Scenario file (TOML), relative to the current directory, else to the workspace above
    /// it or above the executable. Default: `assets/<application>.toml` (handover,
    /// multilateration); the file the log names (replay, calibrate).
    #[arg(long, value_name = "PATH.toml")]
    pub scenario: Option<PathBuf>,
}

impl ScenarioArgs {
    /// The file to read: `--scenario` found as documented, or `default` (a path relative to
    /// the workspace, such as `assets/handover.toml`) found the same way.
    pub fn path(&self, default: &str) -> PathBuf {
        find_file(self.scenario.as_deref().unwrap_or(Path::new(default)))
    }
}

/// `--estimator`.
#[derive(Debug, Clone, Copy, Default, Args)]
#[command(next_help_heading = "Run options")]
pub struct EstimatorArgs {
    /// Run every view on this estimator instead of the scenario file's choice.
    #[arg(long, value_name = "cycle|time-aware|ukf", value_parser = crate::cli::parse_estimator)]
    pub estimator: Option<EstimatorKind>,
}

/// `--seed --runs --shard --duration --jsonl`: which seeds run, for how long, and the
/// line-per-run record of a sweep.
#[derive(Debug, Clone, Args)]
#[command(next_help_heading = "Run options")]
pub struct SweepArgs {
    /// Random seed of the first run; default: the scenario file's seed.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,

    /// Run this many times with seeds seed, seed+1, ..., seed+N-1 (in parallel on all cores;
    /// reported in seed order).
    #[arg(long, value_name = "N", default_value_t = 1,
          value_parser = clap::value_parser!(u64).range(1..=MAX_RUNS))]
    pub runs: u64,

    /// Run only shard I of K (0-based, so `$SLURM_ARRAY_TASK_ID` passes unchanged): the seeds
    /// seed+k of the N runs with k % K == I. `scenarios merge` joins the shards' --jsonl.
    #[arg(long, value_name = "I/K", value_parser = parse_shard)]
    pub shard: Option<Shard>,

    /// Simulated duration in seconds; default: the scenario file's duration.
    #[arg(long, value_name = "SECS", value_parser = parse_duration_secs)]
    pub duration: Option<f64>,

    /// Write one JSON line per run (scenario hash, revision, estimator, seed, its metrics or
    /// its error) to this file, atomically, in seed order.
    #[arg(long, value_name = "PATH.jsonl")]
    pub jsonl: Option<PathBuf>,
}

impl SweepArgs {
    /// The seeds this invocation runs, in order: `first + k` for `k` in `0..runs` (wrapping),
    /// only those of its shard.
    ///
    /// ```
    /// use clap::Parser as _;
    /// let cli = scenarios::Cli::try_parse_from(
    ///     ["scenarios", "multilateration", "--seed", "10", "--runs", "7", "--shard", "1/3"],
    /// ).unwrap();
    /// let scenarios::Command::Multilateration(args) = cli.command else { unreachable!() };
    /// assert_eq!(args.run.sweep.seeds(10), [11, 14]);
    /// ```
    pub fn seeds(&self, first: u64) -> Vec<u64> {
        let shard = self.shard.unwrap_or(Shard { index: 0, count: 1 });
        (0..self.runs)
            .filter(|k| k % shard.count == shard.index)
            .map(|k| first.wrapping_add(k))
            .collect()
    }
}

/// `--json --save --spawn`: where the figures and the recording go.
#[derive(Debug, Clone, Default, Args)]
#[command(next_help_heading = "Run options")]
pub struct OutputArgs {
    /// Write the figures as JSON to this file: `scenario`, `seed`, `runs`, `success_rate`,
    /// the application's summary, `run_errors` (runs that could not run) and `run_metrics`
    /// (one entry per run), the same shape for one run and many.
    #[arg(long, value_name = "PATH.json")]
    pub json: Option<PathBuf>,

    /// Where the recording goes.
    #[command(flatten)]
    pub recording: RecordingArgs,
}

/// The options of a live run of an application (`handover`, `multilateration`).
#[derive(Debug, Clone, Args)]
#[command(next_help_heading = "Run options")]
pub struct RunArgs {
    /// `--scenario`.
    #[command(flatten)]
    pub scenario: ScenarioArgs,

    /// `--seed --runs --shard --duration --jsonl`.
    #[command(flatten)]
    pub sweep: SweepArgs,

    /// `--estimator`.
    #[command(flatten)]
    pub estimator: EstimatorArgs,

    /// `--json --save --spawn`.
    #[command(flatten)]
    pub output: OutputArgs,

    /// Write a sensor log (CSV, see the README) of the run to this file (with --runs N > 1:
    /// one file per run, PATH with `-run<i>` before the extension).
    #[arg(long, value_name = "PATH.csv")]
    pub record_log: Option<PathBuf>,
}

/// `--shard I/K`: shard `index` of `count`, 0-based.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// Which shard, `0..count`.
    pub index: u64,
    /// How many shards.
    pub count: u64,
}

/// Parses `I/K` with `K >= 1` and `I < K`.
fn parse_shard(text: &str) -> Result<Shard, String> {
    let bad = || format!("`{text}` is not a shard I/K with 0 <= I < K (0-based)");
    let (index, count) = text.split_once('/').ok_or_else(bad)?;
    let index: u64 = index.trim().parse().map_err(|_| bad())?;
    let count: u64 = count.trim().parse().map_err(|_| bad())?;
    if count == 0 || index >= count {
        return Err(bad());
    }
    Ok(Shard { index, count })
}

/// Parses a positive, finite number of seconds.
pub(crate) fn parse_duration_secs(text: &str) -> Result<f64, String> {
    let secs: f64 = text
        .parse()
        .map_err(|err| format!("`{text}` is not a number of seconds: {err}"))?;
    if secs.is_finite() && secs > 0.0 {
        Ok(secs)
    } else {
        Err(format!(
            "the duration must be positive and finite, not {text}"
        ))
    }
}

/// A file named on the command line (`--scenario`, `--log`) or a default such as
/// `assets/handover.toml`: `path` if absolute or existing relative to the current directory,
/// else `path` under the workspace (see [`workspace_dir`]) if it exists there, else `path`
/// unchanged (so the error names what was typed). Never a path fixed at compile time: an
/// installed binary finds the files of the tree it runs in.
pub fn find_file(path: &Path) -> PathBuf {
    if path.is_absolute() || path.exists() {
        return path.to_path_buf();
    }
    let from_cwd = std::env::current_dir().ok();
    let from_exe = std::env::current_exe().ok();
    [from_cwd, from_exe]
        .iter()
        .flatten()
        .filter_map(|start| workspace_dir(start))
        .map(|workspace| workspace.join(path))
        .find(|candidate| candidate.exists())
        .unwrap_or_else(|| path.to_path_buf())
}

/// The nearest directory at or above `start` that holds a `Cargo.toml` declaring a
/// `[workspace]` and an `assets` folder: this workspace's root.
pub fn workspace_dir(start: &Path) -> Option<PathBuf> {
    start
        .ancestors()
        .find(|dir| {
            dir.join("assets").is_dir()
                && std::fs::read_to_string(dir.join("Cargo.toml"))
                    .is_ok_and(|text| text.lines().any(|line| line.trim() == "[workspace]"))
        })
        .map(Path::to_path_buf)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_partition_the_seeds() {
        assert_eq!(parse_shard("0/1"), Ok(Shard { index: 0, count: 1 }));
        assert_eq!(parse_shard("2/3"), Ok(Shard { index: 2, count: 3 }));
        for bad in ["3/3", "1/0", "a/2", "1", "-1/2", "1/2/3"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
        let sweep = |shard| SweepArgs {
            seed: None,
            runs: 10,
            shard,
            duration: None,
            jsonl: None,
        };
        assert_eq!(sweep(None).seeds(5), (5..15).collect::<Vec<_>>());
        // k % 3 == i: {0,3,6,9}, {1,4,7}, {2,5,8}, each seed once over the shards.
        assert_eq!(
            sweep(Some(Shard { index: 0, count: 3 })).seeds(5),
            [5, 8, 11, 14]
        );
        assert_eq!(
            sweep(Some(Shard { index: 1, count: 3 })).seeds(5),
            [6, 9, 12]
        );
        assert_eq!(
            sweep(Some(Shard { index: 2, count: 3 })).seeds(5),
            [7, 10, 13]
        );
        // More shards than runs: some shards run nothing.
        assert!(
            sweep(Some(Shard {
                index: 10,
                count: 11
            }))
            .seeds(0)
            .is_empty()
        );
        // Seeds wrap at the end of u64 as they did before.
        assert_eq!(
            SweepArgs {
                runs: 2,
                ..sweep(None)
            }
            .seeds(u64::MAX),
            [u64::MAX, 0]
        );
    }

    #[test]
    fn files_are_found_in_the_workspace_not_at_a_compiled_path() {
        // The test runs in the crate directory, below the workspace root.
        let cwd = std::env::current_dir().unwrap();
        let workspace = workspace_dir(&cwd).unwrap();
        assert!(workspace.join("assets/handover.toml").is_file());
        assert_eq!(
            workspace_dir(&workspace.join("scenarios/src")),
            Some(workspace.clone())
        );
        assert_eq!(
            find_file(Path::new("assets/handover.toml")),
            workspace.join("assets/handover.toml")
        );
        // Relative to the current directory first.
        assert_eq!(find_file(Path::new("Cargo.toml")), Path::new("Cargo.toml"));
        assert_eq!(
            find_file(Path::new("no/such/file.toml")),
            Path::new("no/such/file.toml")
        );
        // Outside any workspace nothing is found.
        assert_eq!(workspace_dir(Path::new("/")), None);
    }
}
