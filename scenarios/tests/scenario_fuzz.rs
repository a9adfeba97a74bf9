//! A scenario fuzzer: random edits of every shipped file (numbers scaled, negated, NaN,
//! infinite, 0, 1e12; keys removed or duplicated; strings swapped for unknown names; tables
//! dropped). Every case either runs to completion within a bounded simulated time or is
//! refused with a message naming a file position (`file:line:column`) or the key edited;
//! never a panic, never a hang (each case runs on a thread under a wall-clock bound).
//!
//! `cargo test -p scenarios --test scenario_fuzz` runs a few cases;
//! `SCENARIO_FUZZ_CASES=500 SCENARIO_FUZZ_SIM_SECS=40 cargo test --release -p scenarios
//! --no-default-features --test scenario_fuzz -- --nocapture` the larger run (counts printed).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests

use std::cell::RefCell;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use scenarios::{HandoverOptions, MultilaterationOptions, MultilaterationRecording, Recorder};
use toml::de::{DeTable, DeValue};

/// The shipped files and what runs them.
const FILES: &[(&str, App)] = &[
    ("handover.toml", App::Handover),
    ("handover_single.toml", App::Handover),
    ("handover_vicon_outage.toml", App::Handover),
    ("multilateration.toml", App::Multilateration),
    ("multilateration_slip.toml", App::Multilateration),
    ("vicon_delay.toml", App::SimAndModel),
    ("youbot_fig6.toml", App::SimAndModel),
    ("youbot_fig7.toml", App::SimAndModel),
    ("youbot_world.toml", App::Model),
];

#[derive(Clone, Copy, Debug)]
enum App {
    Handover,
    Multilateration,
    /// A `[sim]` and a `[model]` without an application: the simulation's samples fed to
    /// the model's views.
    SimAndModel,
    /// A `[model]` alone: loaded and its views derived.
    Model,
}

/// Wall-clock bound of one case (a debug build of a 2 s handover takes about a second).
const CASE_WALL_SECS: u64 = 120;

#[derive(Clone, Debug)]
enum Edit {
    /// A number multiplied (negated: -1, zeroed: 0).
    Scale(f64),
    /// A number replaced by this TOML literal (`nan`, `inf`, `1e12`, ...).
    Set(&'static str),
    /// A key removed with its value.
    Remove,
    /// A key written twice.
    Duplicate,
    /// A string replaced by a name nothing has.
    UnknownName,
    /// A whole `[table]` (header to the next header) dropped.
    DropTable,
}

fn edit_strategy() -> impl Strategy<Value = Edit> {
    prop_oneof![
        prop::sample::select(vec![-1.0, 0.0, 0.5, 2.0, 10.0, 1e-3]).prop_map(Edit::Scale),
        prop::sample::select(vec!["nan", "inf", "-inf", "0", "1e12", "-1e12", "1e-12"])
            .prop_map(Edit::Set),
        Just(Edit::Remove),
        Just(Edit::Duplicate),
        Just(Edit::UnknownName),
        Just(Edit::DropTable),
    ]
}

/// A value of the document: its dotted key, the span of its key (none for an array
/// element) and of its value, whether it is a number or a string, inside an inline table.
#[derive(Clone, Debug)]
struct Leaf {
    path: String,
    key: Option<Range<usize>>,
    value: Range<usize>,
    kind: Kind,
    inline: bool,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Integer,
    Float,
    String,
    Other,
}

fn leaves(text: &str) -> Vec<Leaf> {
    let root = DeTable::parse(text).unwrap();
    let mut out = Vec::new();
    walk_table(text, root.get_ref(), "", false, &mut out);
    out
}

fn walk_table(text: &str, table: &DeTable<'_>, prefix: &str, inline: bool, out: &mut Vec<Leaf>) {
    for (k, v) in table {
        let path = if prefix.is_empty() {
            k.get_ref().to_string()
        } else {
            format!("{prefix}.{}", k.get_ref())
        };
        walk_value(text, v, path, Some(k.span()), inline, out);
    }
}

fn walk_value(
    text: &str,
    v: &toml::Spanned<DeValue<'_>>,
    path: String,
    key: Option<Range<usize>>,
    inline: bool,
    out: &mut Vec<Leaf>,
) {
    let kind = match v.get_ref() {
        DeValue::Integer(_) => Kind::Integer,
        DeValue::Float(_) => Kind::Float,
        DeValue::String(_) => Kind::String,
        _ => Kind::Other,
    };
    out.push(Leaf {
        path: path.clone(),
        key,
        value: v.span(),
        kind,
        inline,
    });
    match v.get_ref() {
        DeValue::Table(t) => {
            let is_inline = text
                .get(v.span().start..)
                .is_some_and(|s| s.starts_with('{'));
            walk_table(text, t, &path, is_inline, out);
        }
        DeValue::Array(a) => {
            for (i, e) in a.iter().enumerate() {
                walk_value(text, e, format!("{path}[{i}]"), None, true, out);
            }
        }
        _ => {}
    }
}

/// The edited text and the key it touched, or `None` when the edit does not apply to the
/// value picked (the case then edits the first value it applies to after it).
fn apply(text: &str, leaf: &Leaf, edit: &Edit) -> Option<(String, String)> {
    let splice = |range: Range<usize>, with: &str| {
        format!("{}{with}{}", &text[..range.start], &text[range.end..])
    };
    let literal = text.get(leaf.value.clone())?;
    let edited = match edit {
        Edit::Scale(k) if matches!(leaf.kind, Kind::Integer | Kind::Float) => {
            let v: f64 = literal.replace('_', "").parse().ok()?;
            let scaled = v * k;
            let with = if leaf.kind == Kind::Integer {
                format!("{}", scaled.round().clamp(-9e15, 9e15) as i64)
            } else {
                format!("{scaled:?}")
            };
            splice(leaf.value.clone(), &with)
        }
        Edit::Set(to) if matches!(leaf.kind, Kind::Integer | Kind::Float) => {
            splice(leaf.value.clone(), to)
        }
        Edit::UnknownName if leaf.kind == Kind::String => {
            splice(leaf.value.clone(), "\"Nowhere Z\"")
        }
        Edit::Remove => {
            let key = leaf.key.clone()?;
            let mut end = leaf.value.end;
            if leaf.inline {
                // `a = 1, b = 2`: drop `a = 1, `.
                let rest = &text[end..];
                let trimmed = rest.trim_start_matches([' ', '\t']);
                if trimmed.starts_with(',') {
                    end += rest.len() - trimmed.len() + 1;
                }
            }
            splice(key.start..end, "")
        }
        Edit::Duplicate => {
            let key = leaf.key.clone()?;
            let entry = &text[key.start..leaf.value.end];
            let sep = if leaf.inline { ", " } else { "\n" };
            splice(leaf.value.end..leaf.value.end, &format!("{sep}{entry}"))
        }
        Edit::DropTable => {
            // The header line at or before the value, to the next header.
            let line_start = |at: usize| text[..at].rfind('\n').map_or(0, |i| i + 1);
            let mut at = line_start(leaf.value.start);
            while !text[at..].starts_with('[') {
                if at == 0 {
                    return None;
                }
                at = line_start(at - 1);
            }
            let header_end = text[at..].find('\n').map_or(text.len(), |i| at + i + 1);
            let next = text[header_end..]
                .match_indices("\n[")
                .next()
                .map_or(text.len(), |(i, _)| header_end + i + 1);
            let header = text[at..header_end].trim().to_string();
            return Some((splice(at..next, ""), header));
        }
        _ => return None,
    };
    Some((edited, leaf.path.clone()))
}

#[derive(Debug)]
enum Outcome {
    Completed,
    Refused(String),
}

/// Runs the application of `app` on the file at `path`, for at most `sim_secs`.
fn run(app: App, path: &Path, sim_secs: f64) -> anyhow::Result<Outcome> {
    match app {
        App::Handover => {
            let options = HandoverOptions {
                scenario: path.to_path_buf(),
                seed: None,
                duration_secs: Some(sim_secs),
                estimator: None,
            };
            scenarios::run_handover(&options, &mut Recorder::disabled())?;
        }
        App::Multilateration => {
            let options = MultilaterationOptions {
                scenario: path.to_path_buf(),
                seed: None,
                duration_secs: Some(sim_secs),
                estimator: None,
            };
            scenarios::run_multilateration(&options, &mut MultilaterationRecording::disabled())?;
        }
        App::SimAndModel => {
            let file = path.display().to_string();
            let text = std::fs::read_to_string(path)?;
            let model = worldmodel::parse_model(&text, &file)?;
            let config = sim::SimConfig::from_toml_str_checked(&text, &file)?;
            let mut sim = sim::World::new(&config)?;
            let mut world = worldmodel::World::from_model(model);
            if let Some(robot) = sim.robot_index("youbot") {
                sim.set_base_twist(robot, 0.3, 0.0, 0.1)?;
            }
            while sim.time_secs() < sim_secs {
                for d in sim.step().samples {
                    if world.model().observation_of(&d.sample.sensor).is_err() {
                        continue;
                    }
                    match world.push_sample(&d.receiver, d.sample) {
                        Ok(()) | Err(worldmodel::Error::StaleSample { .. }) => {}
                        Err(e) => return Err(e.into()),
                    }
                }
            }
        }
        App::Model => {
            let file = path.display().to_string();
            let text = std::fs::read_to_string(path)?;
            let world = worldmodel::World::from_model(worldmodel::parse_model(&text, &file)?);
            for system in world.model().systems() {
                world.explain(system)?;
            }
        }
    }
    Ok(Outcome::Completed)
}

/// Whether a refusal names a position in `file` (`file:LINE:COLUMN`) or the `key` edited
/// (its last part).
fn names_position_or_key(message: &str, file: &str, key: &str) -> bool {
    let positioned = message.match_indices(file).any(|(i, _)| {
        let rest = &message[i + file.len()..];
        let mut parts = rest.strip_prefix(':').unwrap_or("").splitn(3, ':');
        let line = parts.next().unwrap_or("");
        let column = parts.next().unwrap_or("");
        !line.is_empty()
            && line.chars().all(|c| c.is_ascii_digit())
            && !column.is_empty()
            && column.chars().all(|c| c.is_ascii_digit())
    });
    let last = key
        .rsplit('.')
        .next()
        .unwrap_or(key)
        .split('[')
        .next()
        .unwrap_or(key)
        .trim_matches(['[', ']']);
    positioned || (!last.is_empty() && message.contains(last))
}

#[derive(Default, Debug)]
struct Counts {
    cases: usize,
    completed: usize,
    refused: usize,
    refused_by_position: usize,
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets")
}

#[test]
fn every_edit_of_a_shipped_file_runs_or_is_refused_naming_a_key_or_position() {
    let cases = env_or("SCENARIO_FUZZ_CASES", 18_u32);
    let sim_secs = env_or("SCENARIO_FUZZ_SIM_SECS", 1.5_f64);
    let texts: Vec<String> = FILES
        .iter()
        .map(|(name, _)| std::fs::read_to_string(assets().join(name)).unwrap())
        .collect();
    let all_leaves: Vec<Vec<Leaf>> = texts.iter().map(|t| leaves(t)).collect();
    let dir = std::env::temp_dir().join(format!("scenario-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let counts = RefCell::new(Counts::default());
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 8,
        ..Config::default()
    });
    let strategy = (
        0..FILES.len(),
        any::<prop::sample::Index>(),
        edit_strategy(),
    );
    let result = runner.run(&strategy, |(f, pick, edit)| {
        let (name, app) = FILES[f];
        let (text, leaves) = (&texts[f], &all_leaves[f]);
        let start = pick.index(leaves.len());
        let Some((edited, key)) = (0..leaves.len())
            .map(|k| &leaves[(start + k) % leaves.len()])
            .find_map(|leaf| apply(text, leaf, &edit))
        else {
            return Ok(());
        };
        let path = dir.join(name);
        std::fs::write(&path, &edited).unwrap();
        let file = path.display().to_string();
        let (tx, rx) = mpsc::channel();
        let run_path = path.clone();
        std::thread::spawn(move || {
            let outcome = run(app, &run_path, sim_secs);
            let _ = tx.send(outcome.map_err(|e| format!("{e:#}")));
        });
        let outcome = match rx.recv_timeout(Duration::from_secs(CASE_WALL_SECS)) {
            Ok(Ok(o)) => o,
            Ok(Err(message)) => Outcome::Refused(message),
            Err(mpsc::RecvTimeoutError::Timeout) => {
                return Err(TestCaseError::fail(format!(
                    "{name}: {edit:?} of `{key}`: no answer within {CASE_WALL_SECS} s (a hang)"
                )));
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                return Err(TestCaseError::fail(format!(
                    "{name}: {edit:?} of `{key}`: the run panicked"
                )));
            }
        };
        let mut c = counts.borrow_mut();
        c.cases += 1;
        match outcome {
            Outcome::Completed => c.completed += 1,
            Outcome::Refused(message) => {
                c.refused += 1;
                if !names_position_or_key(&message, &file, &key) {
                    return Err(TestCaseError::fail(format!(
                        "{name}: {edit:?} of `{key}` refused without naming it or a position: {message}"
                    )));
                }
                if message.contains(&format!("{file}:")) {
                    c.refused_by_position += 1;
                }
            }
        }
        Ok(())
    });
    let c = counts.into_inner();
    println!(
        "scenario fuzz: {} cases ({} simulated s each at most): {} completed, {} refused ({} with a file position)",
        c.cases, sim_secs, c.completed, c.refused, c.refused_by_position
    );
    let _ = std::fs::remove_dir_all(&dir);
    result.unwrap();
    assert!(c.cases > 0, "no case applied an edit");
}

#[test]
fn the_leaves_of_a_document_are_found_with_their_spans() {
    let text = "[a]\nx = 1\ny = { z = \"s\", w = [2.5] }\n";
    let l = leaves(text);
    let find = |p: &str| l.iter().find(|l| l.path == p).unwrap();
    assert_eq!(&text[find("a.x").value.clone()], "1");
    assert_eq!(find("a.x").kind, Kind::Integer);
    assert_eq!(&text[find("a.y.z").value.clone()], "\"s\"");
    assert!(find("a.y.z").inline);
    assert_eq!(&text[find("a.y.w[0]").value.clone()], "2.5");
    // Removing an inline key keeps the table valid; duplicating one is a TOML error.
    let (removed, _) = apply(text, find("a.y.z"), &Edit::Remove).unwrap();
    assert_eq!(removed, "[a]\nx = 1\ny = {  w = [2.5] }\n");
    let (dup, _) = apply(text, find("a.x"), &Edit::Duplicate).unwrap();
    assert_eq!(dup, "[a]\nx = 1\nx = 1\ny = { z = \"s\", w = [2.5] }\n");
    let (dropped, header) = apply(text, find("a.x"), &Edit::DropTable).unwrap();
    assert_eq!((dropped.as_str(), header.as_str()), ("", "[a]"));
    assert!(names_position_or_key("f.toml:3:4: bad", "f.toml", "q"));
    assert!(names_position_or_key(
        "`sim.dt_secs` is bad",
        "f.toml",
        "sim.dt_secs"
    ));
    assert!(!names_position_or_key(
        "f.toml: bad",
        "f.toml",
        "sim.dt_secs"
    ));
}
