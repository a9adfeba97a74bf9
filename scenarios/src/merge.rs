//! `scenarios merge A.jsonl B.jsonl … [--jsonl OUT] [--json SUMMARY]`: joins the `--jsonl`
//! files of the shards of one sweep (`--shard I/K`) into the file one invocation over every
//! seed writes, and recomputes the report.
//!
//! Refused (exit status 2), naming `file:line`: a line that is not a run line; lines of
//! different applications, scenarios (hash), revisions, estimators, durations or sweeps
//! (first seed, runs); a seed twice; a seed of the sweep missing. The lines are written back
//! sorted by seed, each as it was read, so the merged file equals, byte for byte, the one of
//! a single `--runs N` invocation.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Args;

use crate::batch::{Application, BatchReport, RunError, RunLine, write_json, write_lines};

/// Options of `scenarios merge`.
#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The `--jsonl` files of the shards (any order).
    #[arg(required = true, value_name = "SHARD.jsonl")]
    pub inputs: Vec<PathBuf>,

    /// Write the merged lines, sorted by seed, to this file.
    #[arg(long, value_name = "PATH.jsonl")]
    pub jsonl: Option<PathBuf>,

    /// Write the recomputed report (the `--json` shape of a run with every seed; wall-clock
    /// figures zero, as the lines do not keep them) to this file.
    #[arg(long, value_name = "PATH.json")]
    pub json: Option<PathBuf>,
}

/// One line read: where, its text, what it says.
struct Read {
    at: String,
    text: String,
    line: RunLine,
}

/// Runs `scenarios merge`; `Ok(true)` when every run of the sweep ran and met its goal.
pub fn run_merge_command(args: &MergeArgs) -> anyhow::Result<bool> {
    let mut lines = Vec::new();
    for path in &args.inputs {
        let path = crate::find_file(path);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        for (i, text) in text.lines().enumerate() {
            if text.trim().is_empty() {
                continue;
            }
            let at = format!("{}:{}", path.display(), i + 1);
            let line: RunLine = serde_json::from_str(text)
                .with_context(|| format!("{at}: not a --jsonl run line"))?;
            lines.push(Read {
                at,
                text: text.to_string(),
                line,
            });
        }
    }
    let first = lines.first().context("no run lines in the files given")?;
    let first = Read {
        at: first.at.clone(),
        text: String::new(),
        line: first.line.clone(),
    };
    let key = |l: &RunLine| {
        [
            ("application", l.application.clone()),
            ("scenario", l.scenario.clone()),
            ("scenario_hash", l.scenario_hash.clone()),
            ("revision", l.revision.clone()),
            ("estimator", format!("{:?}", l.estimator)),
            ("duration_secs", format!("{:?}", l.duration_secs)),
            ("first_seed", l.first_seed.to_string()),
            ("runs", l.runs.to_string()),
        ]
    };
    let expected = key(&first.line);
    for read in &lines {
        for ((field, want), (_, got)) in expected.iter().zip(key(&read.line)) {
            anyhow::ensure!(
                *want == got,
                "{}: {field} {got} differs from {want} of {} (not a shard of the same sweep)",
                read.at,
                first.at
            );
        }
    }
    let (first_seed, runs) = (first.line.first_seed, first.line.runs);
    let index = |seed: u64| seed.wrapping_sub(first_seed);
    lines.sort_by_key(|read| index(read.line.seed));
    for pair in lines.windows(2) {
        if let [a, b] = pair {
            anyhow::ensure!(
                a.line.seed != b.line.seed,
                "{}: seed {} again (first at {})",
                b.at,
                b.line.seed,
                a.at
            );
        }
    }
    if let Some(outside) = lines.iter().find(|read| index(read.line.seed) >= runs) {
        anyhow::bail!(
            "{}: seed {} is not among the sweep's {runs} seeds from {first_seed}",
            outside.at,
            outside.line.seed
        );
    }
    // Sorted, unique and in range: the lines hold every seed exactly when there are `runs`.
    if lines.len() as u64 != runs {
        let present: std::collections::BTreeSet<u64> =
            lines.iter().map(|read| index(read.line.seed)).collect();
        let missing: Vec<u64> = (0..runs)
            .filter(|k| !present.contains(k))
            .take(10)
            .map(|k| first_seed.wrapping_add(k))
            .collect();
        anyhow::bail!(
            "{} of the sweep's {runs} seeds from {first_seed} missing (the first: {missing:?})",
            runs - lines.len() as u64
        );
    }

    let application = first.line.application.clone();
    let all = match application.as_str() {
        crate::HandoverApp::NAME => merged::<crate::HandoverApp>(&lines, args.json.as_deref())?,
        crate::MultilaterationApp::NAME => {
            merged::<crate::MultilaterationApp>(&lines, args.json.as_deref())?
        }
        other => anyhow::bail!("{}: unknown application `{other}`", first.at),
    };
    if let Some(path) = &args.jsonl {
        let texts: Vec<String> = lines.iter().map(|read| read.text.clone()).collect();
        write_lines(path, &texts)?;
    }
    Ok(all)
}

/// The report of the merged lines as `A` computes it; printed, written to `json` when given.
fn merged<A: Application>(lines: &[Read], json: Option<&Path>) -> anyhow::Result<bool> {
    let mut run_metrics = Vec::new();
    let mut errors = Vec::new();
    for read in lines {
        match (&read.line.metrics, &read.line.error) {
            (Some(metrics), _) => run_metrics.push(
                A::from_record(metrics.clone())
                    .with_context(|| format!("{}: the metrics of a {} run", read.at, A::NAME))?,
            ),
            (None, error) => errors.push(RunError {
                seed: Some(read.line.seed),
                log: None,
                error: error.clone().unwrap_or_default(),
            }),
        }
    }
    let (scenario, seed) = lines
        .first()
        .map(|read| (read.line.scenario.clone(), read.line.first_seed))
        .context("no lines")?;
    let report = BatchReport::new(
        scenario,
        Some(seed),
        run_metrics,
        errors,
        A::success,
        |runs| A::summary(runs, 0.0),
    );
    println!("{}", A::summary_line(&report));
    if let Some(path) = json {
        write_json(path, &report)?;
    }
    Ok(report.all_succeeded())
}
