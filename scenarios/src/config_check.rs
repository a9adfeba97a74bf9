//! Checks shared by the applications' `[application]` tables: every refusal names
//! `file:line:column` and the key, every warning is printed once per process.

use std::collections::BTreeSet;
use std::sync::Mutex;

/// Longest simulated run a file may ask for, seconds (a day).
pub(crate) const MAX_DURATION_SECS: f64 = 86_400.0;

/// `file:line:column: application.KEY` for a key of the `[application]` table (the
/// position of its value, or of the table that lacks it; `file: application.KEY` when the
/// text has neither).
pub(crate) fn at_key(text: &str, file: &str, key: &str) -> String {
    let path = format!("application.{key}");
    match worldmodel::key_line_column(text, &path) {
        Some((line, column)) => format!("{file}:{line}:{column}: {path}"),
        None => format!("{file}: {path}"),
    }
}

/// The `[application]` table of a scenario file as `T`; a malformed table is refused at its
/// `file:line:column`.
pub(crate) fn application_table<T: serde::de::DeserializeOwned>(
    text: &str,
    file: &str,
) -> anyhow::Result<T> {
    #[derive(serde::Deserialize)]
    struct Document<T> {
        application: T,
    }
    let document: Document<T> = toml::from_str(text).map_err(|e| {
        let (line, column) = worldmodel::line_column(text, e.span().map_or(0, |s| s.start));
        anyhow::anyhow!("{file}:{line}:{column}: {}", e.message().trim())
    })?;
    Ok(document.application)
}

/// A value of `[application]` checked at load: `Err` names the key and its position.
pub(crate) struct Checker<'a> {
    pub(crate) text: &'a str,
    pub(crate) file: &'a str,
}

impl Checker<'_> {
    /// An error at `key` saying `what`.
    pub(crate) fn refuse(&self, key: &str, what: impl std::fmt::Display) -> anyhow::Error {
        anyhow::anyhow!("{}: {what}", at_key(self.text, self.file, key))
    }

    /// `value` lies in `[lo, hi]` (finite).
    pub(crate) fn in_range(&self, key: &str, value: f64, lo: f64, hi: f64) -> anyhow::Result<()> {
        if value.is_finite() && (lo..=hi).contains(&value) {
            Ok(())
        } else {
            Err(self.refuse(key, format!("{value} is outside [{lo}, {hi}]")))
        }
    }

    /// An application rate at most the physics rate `1/dt_secs` of `sim` (it acts at steps).
    pub(crate) fn at_most_physics_rate(
        &self,
        key: &str,
        rate_hz: f64,
        sim: &sim::SimConfig,
    ) -> anyhow::Result<()> {
        let physics_hz = 1.0 / sim.dt_secs;
        if rate_hz > physics_hz * (1.0 + 1e-9) {
            return Err(self.refuse(
                key,
                format!("{rate_hz} Hz is above the physics rate 1/dt_secs = {physics_hz} Hz"),
            ));
        }
        Ok(())
    }

    /// Prints (once) a warning for each sensor whose latency exceeds `duration_secs`.
    pub(crate) fn warn_of_latencies(&self, sim: &sim::SimConfig, duration_secs: f64) {
        for warning in latency_warnings(sim, duration_secs, self.text, self.file) {
            warn_once(warning);
        }
    }

    /// `value` is finite and positive, at most `hi`.
    pub(crate) fn positive(&self, key: &str, value: f64, hi: f64) -> anyhow::Result<()> {
        if value.is_finite() && value > 0.0 && value <= hi {
            Ok(())
        } else {
            Err(self.refuse(
                key,
                format!("must be a positive number at most {hi}, not {value}"),
            ))
        }
    }
}

/// Prints `warning: MESSAGE` on stderr, once per process for each message (a `--runs 50`
/// loads the file 50 times).
pub(crate) fn warn_once(message: String) {
    static SEEN: Mutex<BTreeSet<String>> = Mutex::new(BTreeSet::new());
    let first = SEEN
        .lock()
        .map(|mut seen| seen.insert(message.clone()))
        .unwrap_or(true);
    if first {
        eprintln!("warning: {message}");
    }
}

/// Warnings for every sensor of `sim` whose latency is longer than `duration_secs` (none of
/// its readings would arrive within the run), each naming `file:line:column` and the key.
pub(crate) fn latency_warnings(
    sim: &sim::SimConfig,
    duration_secs: f64,
    text: &str,
    file: &str,
) -> Vec<String> {
    sim.timings()
        .into_iter()
        .filter(|(_, timing)| timing.latency_secs > duration_secs)
        .map(|(parameter, timing)| {
            let key = format!("{parameter}.latency_secs");
            let at = worldmodel::key_line_column(text, &key)
                .map_or_else(|| file.to_string(), |(l, c)| format!("{file}:{l}:{c}"));
            format!(
                "{at}: {key} = {} s is longer than the run ({duration_secs} s): none of its readings arrives",
                timing.latency_secs
            )
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    #[test]
    fn a_key_is_located_at_its_value_and_a_missing_one_at_its_table() {
        let text = "[sim]\nx = 1\n\n[application]\n\"§\" = \"·\"\nduration_secs = 4.0\n";
        assert_eq!(
            at_key(text, "f.toml", "duration_secs"),
            "f.toml:6:17: application.duration_secs"
        );
        // Missing: the [application] table itself (its first key's line).
        assert!(at_key(text, "f.toml", "nothing").starts_with("f.toml:"));
        assert_eq!(at_key("[sim]\n", "f.toml", "x"), "f.toml: application.x");
    }

    #[test]
    fn a_latency_longer_than_the_run_is_warned_of_with_its_position() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/handover.toml");
        let text = std::fs::read_to_string(path).unwrap();
        let sim = sim::SimConfig::from_toml_str(&text, "h.toml").unwrap();
        // The shipped latencies (at most 0.05 s + 0.1 s jitter) are far inside 45 s.
        assert!(latency_warnings(&sim, 45.0, &text, "h.toml").is_empty());
        // Vicon's 0.05 s exceeds a 0.04 s run; the lasers' 0.02 s does not.
        let warnings = latency_warnings(&sim, 0.04, &text, "h.toml");
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert!(
            warnings[0].starts_with("h.toml:194:44: sim.vicon.timing.latency_secs = 0.05 s"),
            "{warnings:?}"
        );
    }
}
