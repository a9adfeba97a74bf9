//! `scenarios lint`: before a run, what each view of a scenario file can and cannot derive
//! ([`worldmodel::World::lint`]), with the queries its `[application]` declares it needs and
//! the `[model]` sensors its `[sim]` never delivers.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Args;
use serde::Serialize;
use worldmodel::{EstimatorKind, Lint, Query, World};

use crate::{HandoverConfig, MultilaterationConfig};

/// Options of `scenarios lint`.
#[derive(Debug, Args)]
pub struct LintArgs {
    /// Scenario or model file (TOML); relative paths are taken from the current directory,
    /// else from the workspace root.
    #[arg(long, value_name = "PATH.toml")]
    pub scenario: PathBuf,

    /// Write the report as JSON to this file (`-` or no value: to stdout, instead of the
    /// text).
    #[arg(long, value_name = "PATH", num_args = 0..=1, default_missing_value = "-")]
    pub json: Option<PathBuf>,

    /// Lint every view on this estimator instead of the file's choice.
    #[arg(long, value_name = "cycle|time-aware|ukf", value_parser = crate::cli::parse_estimator)]
    pub estimator: Option<EstimatorKind>,
}

/// A `[model]` sensor that `[sim]` does not deliver to a system the model names.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Undelivered {
    /// The sensor.
    pub sensor: String,
    /// The system the model sends it to.
    pub system: String,
    /// The systems `[sim]` delivers it to.
    pub delivered_to: Vec<String>,
}

impl std::fmt::Display for Undelivered {
    /// ``[model] sensor `arm_a_j1` goes to system `youbot_b`, but [sim] delivers it to
    /// ["youbot_a"] only``.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "[model] sensor `{}` goes to system `{}`, but [sim] delivers it to ",
            self.sensor, self.system
        )?;
        if self.delivered_to.is_empty() {
            write!(f, "no system")
        } else {
            write!(f, "{:?} only", self.delivered_to)
        }
    }
}

/// The lint of one scenario file.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScenarioLint {
    /// The file.
    pub file: String,
    /// The application its `[application]` table is for (`handover`, `multilateration`), if
    /// any: its declared queries are checked.
    pub application: Option<String>,
    /// The queries the application declares it needs.
    pub queries: Vec<Query>,
    /// The views' findings.
    pub lint: Lint,
    /// `[model]` sensors `[sim]` never delivers (empty without a `[sim]` table).
    pub undelivered: Vec<Undelivered>,
}

impl ScenarioLint {
    /// Every finding as a line, for the warnings a run prints.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = self.lint.warnings();
        out.extend(self.undelivered.iter().map(ToString::to_string));
        out
    }
}

impl std::fmt::Display for ScenarioLint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{}{}:",
            self.file,
            self.application
                .as_ref()
                .map_or_else(String::new, |a| format!(" ({a})"))
        )?;
        write!(f, "{}", self.lint)?;
        for u in &self.undelivered {
            writeln!(f, "{u}")?;
        }
        Ok(())
    }
}

/// Lints the scenario file `text` (named `file`): every view of its `[model]` (on
/// `estimator` instead of the file's choice, when given), the queries its `[application]`
/// declares, the deliveries of its `[sim]`.
///
/// # Errors
/// A `[model]` that does not load (file:line:column), a malformed `[sim]` or
/// `[application]` table.
pub fn lint_scenario(
    text: &str,
    file: &str,
    estimator: Option<EstimatorKind>,
) -> anyhow::Result<ScenarioLint> {
    let model = worldmodel::parse_model(text, file)?;
    let document: toml::Table = toml::from_str(text).with_context(|| format!("reading {file}"))?;
    let undelivered = if document.contains_key("sim") {
        let sim = sim::SimConfig::from_toml_str(text, file)?;
        crate::runner::undelivered(&model, &sim)
    } else {
        Vec::new()
    };
    let (application, queries) = declared_queries(&document, text, file, &model)?;
    let world = match estimator {
        Some(kind) => World::from_model_with(model, kind),
        None => World::from_model(model),
    };
    Ok(ScenarioLint {
        file: file.to_string(),
        application,
        lint: world.lint(&queries),
        queries,
        undelivered,
    })
}

/// The queries the `[application]` table declares: the handover's robots need their base in
/// the origin and in their start position, their gripper and laser in the base, the baton's
/// position; the multilateration needs the start position and the base in the origin.
fn declared_queries(
    document: &toml::Table,
    text: &str,
    file: &str,
    model: &worldmodel::Model,
) -> anyhow::Result<(Option<String>, Vec<Query>)> {
    let Some(app) = document.get("application").and_then(|a| a.as_table()) else {
        return Ok((None, Vec::new()));
    };
    if app.contains_key("robots") {
        let config = HandoverConfig::from_toml_str(text, file)?;
        let mut queries = Vec::new();
        for robot in &config.robots {
            // The system whose view the robot acts on: the one that receives its laser.
            let system = model
                .observation_of(&robot.laser)
                .ok()
                .and_then(|id| model.observation(id))
                .and_then(|o| o.systems.first().cloned())
                .unwrap_or_else(|| robot.name.clone());
            queries.extend([
                Query::pose(&system, &config.origin, &robot.base),
                Query::pose(&system, &robot.start, &robot.base),
                Query::pose(&system, &robot.base, &robot.gripper),
                Query::pose(&system, &robot.base, &robot.sensor),
                Query::position(&system, &config.origin, &config.baton),
            ]);
        }
        return Ok((Some("handover".to_string()), queries));
    }
    let config = MultilaterationConfig::from_toml_str(text, file)?;
    Ok((
        Some("multilateration".to_string()),
        vec![
            Query::pose(&config.system, &config.origin, &config.start),
            Query::pose(&config.system, &config.origin, &config.base),
        ],
    ))
}

/// Prints the lint's warnings of a scenario file on stderr (what a run does when it starts);
/// a file that does not lint is left to the run to report.
pub fn print_lint_warnings(path: &Path, estimator: Option<EstimatorKind>) {
    let file = path.display().to_string();
    let Ok(text) = std::fs::read_to_string(path) else {
        return;
    };
    if let Ok(lint) = lint_scenario(&text, &file, estimator) {
        for warning in lint.warnings() {
            eprintln!("warning: {file}: {warning}");
        }
    }
}

/// Runs `scenarios lint`: prints the report (text, or JSON with `--json`); `Ok(true)` with or
/// without warnings, an error (exit status 2) when a query the application declares it needs
/// cannot be answered at all.
pub fn run_lint_command(args: &LintArgs) -> anyhow::Result<bool> {
    let path = crate::find_file(&args.scenario);
    let file = path.display().to_string();
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {file}"))?;
    let lint = lint_scenario(&text, &file, args.estimator)?;
    match &args.json {
        Some(out) => {
            let mut json =
                serde_json::to_string_pretty(&lint).context("cannot serialise the lint")?;
            json.push('\n');
            if out.as_os_str() == "-" {
                print!("{json}");
            } else {
                std::fs::write(out, json)
                    .with_context(|| format!("cannot write {}", out.display()))?;
            }
        }
        None => print!("{lint}"),
    }
    if lint.lint.has_unanswerable_query() {
        let names: Vec<String> = lint
            .lint
            .views
            .iter()
            .flat_map(|v| {
                v.queries.iter().filter_map(move |q| match &q.status {
                    worldmodel::QueryStatus::Unanswerable { reason } => Some(format!(
                        "`{} -> {}` in view `{}` ({reason})",
                        q.query.from, q.query.to, v.system
                    )),
                    _ => None,
                })
            })
            .collect();
        anyhow::bail!(
            "{file}: a query the application needs cannot be answered: {}",
            names.join("; ")
        );
    }
    Ok(true)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    fn shipped(name: &str) -> (String, String) {
        let path = crate::find_file(&Path::new("assets").join(name));
        (std::fs::read_to_string(&path).unwrap(), name.to_string())
    }

    #[test]
    fn lint_takes_json_with_or_without_a_path() {
        use clap::Parser as _;
        let parse = |args: &[&str]| {
            let cli = crate::Cli::try_parse_from(args.iter().copied()).unwrap();
            match cli.command {
                crate::Command::Lint(args) => args.json,
                _ => panic!("not lint"),
            }
        };
        let base = ["scenarios", "lint", "--scenario", "a.toml"];
        assert_eq!(parse(&base), None);
        assert_eq!(
            parse(&[&base[..], &["--json"]].concat()),
            Some(PathBuf::from("-"))
        );
        assert_eq!(
            parse(&[&base[..], &["--json", "out.json"]].concat()),
            Some(PathBuf::from("out.json"))
        );
    }

    #[test]
    fn an_undelivered_sensor_is_a_finding_not_an_error() {
        let (text, file) = shipped("handover.toml");
        assert!(
            lint_scenario(&text, &file, None)
                .unwrap()
                .undelivered
                .is_empty()
        );
        let unshared = text.replace("shared_with = [\"youbot_b\"]", "");
        let lint = lint_scenario(&unshared, &file, None).unwrap();
        // Arm A's five joint encoders and its gripper's: the model sends them to B too.
        let sensors: Vec<&str> = lint.undelivered.iter().map(|u| u.sensor.as_str()).collect();
        assert!(
            sensors.contains(&"arm_a_j1") && sensors.contains(&"arm_a_j5"),
            "{sensors:?}"
        );
        assert!(lint.undelivered.iter().all(|u| u.system == "youbot_b"));
    }

    #[test]
    fn the_multilateration_declares_its_start_and_base_queries_and_answers_them() {
        let (text, file) = shipped("multilateration.toml");
        let lint = lint_scenario(&text, &file, None).unwrap();
        assert_eq!(lint.application.as_deref(), Some("multilateration"));
        assert_eq!(lint.queries.len(), 2);
        assert!(!lint.lint.has_unanswerable_query());
        assert!(lint.warnings().iter().all(|w| !w.contains("CANNOT")));
    }

    #[test]
    fn a_query_of_a_start_position_no_sensor_reaches_is_unanswerable() {
        // Without its ranging and compass, the start position is its prior only.
        let (text, file) = shipped("multilateration.toml");
        let mut model = worldmodel::parse_model(&text, &file).unwrap();
        for sensor in ["range_1", "range_2", "range_3", "range_4", "compass"] {
            model.remove_observation(sensor).unwrap();
        }
        let lint =
            World::from_model(model).lint(&[Query::pose("youbot", "Origin", "Start Position")]);
        assert!(lint.has_unanswerable_query());
    }
}
