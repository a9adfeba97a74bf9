//! The `[application]` table of a multilateration scenario file.

use serde::Deserialize;

use crate::config_check::{Checker, MAX_DURATION_SECS};

/// One segment of the commanded motion: the body twist of the base from `from_secs` until
/// the next segment starts (or the run ends).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionSegment {
    /// Start of the segment, seconds of simulated time.
    pub from_secs: f64,
    /// `[vx, vy, wz]`: linear velocity in the base frame (m/s) and yaw rate (rad/s). The
    /// simulated base clamps it to its limits.
    pub twist: [f64; 3],
}

/// Parameters of the multilateration application (paper §6.2). The estimator is not among
/// them: the view's estimator is chosen by the model (`[model] estimator`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MultilaterationConfig {
    /// Simulated duration of a run, seconds.
    pub duration_secs: f64,
    /// The system whose world view the application reads (the youBot's own).
    pub system: String,
    /// The room frame (REP 105 `map`).
    pub origin: String,
    /// The start position of the youBot (REP 105 `odom`); its placement in `origin` is what
    /// the estimator has to find.
    pub start: String,
    /// The youBot's base frame (REP 105 `base_link`).
    pub base: String,
    /// Rate at which the application steps: commands, reads the estimates, takes metrics, Hz.
    pub rate_hz: f64,
    /// Time at which the start-position error is checked, seconds.
    pub goal_secs: f64,
    /// The run fails when the start-position error at `goal_secs` is larger, metres.
    pub goal_start_error_m: f64,
    /// The commanded motion, segments in increasing `from_secs`; before the first segment and
    /// without any, the base stands still.
    #[serde(default)]
    pub motion: Vec<MotionSegment>,
}

impl MultilaterationConfig {
    /// Parses and checks the `[application]` table of a scenario file; errors name
    /// `file:line:column` (or `file` and the key for a value out of range).
    ///
    /// # Example
    /// ```
    /// let text = r#"
    /// [application]
    /// duration_secs = 10.0
    /// system = "youbot"
    /// origin = "Origin"
    /// start = "Start Position"
    /// base = "youBot"
    /// rate_hz = 50.0
    /// goal_secs = 2.0
    /// goal_start_error_m = 0.05
    /// [[application.motion]]
    /// from_secs = 0.0
    /// twist = [0.4, -0.4, 0.0]
    /// "#;
    /// let app = scenarios::MultilaterationConfig::from_toml_str(text, "m.toml")?;
    /// assert_eq!(app.twist_at(1.0), [0.4, -0.4, 0.0]);
    /// # Ok::<(), anyhow::Error>(())
    /// ```
    pub fn from_toml_str(text: &str, file: &str) -> anyhow::Result<Self> {
        let config: Self = crate::config_check::application_table(text, file)?;
        config.validate(&Checker { text, file })?;
        Ok(config)
    }

    fn validate(&self, c: &Checker<'_>) -> anyhow::Result<()> {
        c.positive("duration_secs", self.duration_secs, MAX_DURATION_SECS)?;
        c.positive("rate_hz", self.rate_hz, 1e6)?;
        // The goal lies within the run: at most duration_secs.
        c.positive("goal_secs", self.goal_secs, self.duration_secs)?;
        c.positive("goal_start_error_m", self.goal_start_error_m, 1e6)?;
        let mut previous = f64::NEG_INFINITY;
        for (i, segment) in self.motion.iter().enumerate() {
            let key = format!("motion[{i}].from_secs");
            c.in_range(&key, segment.from_secs, 0.0, MAX_DURATION_SECS)?;
            if segment.from_secs <= previous {
                return Err(c.refuse(&key, "must be later than the segment before"));
            }
            for (k, v) in segment.twist.iter().enumerate() {
                c.in_range(&format!("motion[{i}].twist[{k}]"), *v, -1e6, 1e6)?;
            }
            previous = segment.from_secs;
        }
        Ok(())
    }

    /// Checks the table against the rest of the file: the system and frames it names are in
    /// the `[model]`, the rate at most the physics rate. Warns (once) of a sensor latency
    /// longer than the run.
    ///
    /// # Errors
    /// The first name or value refused, with `file:line:column` and the key.
    pub fn check_against(
        &self,
        model: &worldmodel::Model,
        sim: &sim::SimConfig,
        text: &str,
        file: &str,
    ) -> anyhow::Result<()> {
        let c = Checker { text, file };
        for (key, name) in [
            ("origin", &self.origin),
            ("start", &self.start),
            ("base", &self.base),
        ] {
            if model.frame(name).is_err() {
                return Err(c.refuse(key, format!("`{name}` is not a frame of [model]")));
            }
        }
        if !model.systems().iter().any(|s| s == &self.system) {
            return Err(c.refuse(
                "system",
                format!("`{}` is not a system of [model]", self.system),
            ));
        }
        // The metrics compare with the simulation's truth of the same frames.
        let in_sim = [
            ("origin", self.origin == sim.frames.origin),
            (
                "start",
                sim.robots.iter().any(|r| r.frames.start == self.start),
            ),
            (
                "base",
                sim.robots.iter().any(|r| r.frames.base == self.base),
            ),
        ];
        for (key, found) in in_sim {
            if !found {
                return Err(c.refuse(
                    key,
                    "is not the matching frame of a robot (or the origin) of [sim]",
                ));
            }
        }
        c.at_most_physics_rate("rate_hz", self.rate_hz, sim)?;
        c.warn_of_latencies(sim, self.duration_secs);
        Ok(())
    }

    /// The commanded body twist `[vx, vy, wz]` at time `t_secs`: that of the last segment
    /// started at or before it, zero before the first.
    pub fn twist_at(&self, t_secs: f64) -> [f64; 3] {
        self.motion
            .iter()
            .take_while(|s| s.from_secs <= t_secs)
            .last()
            .map_or([0.0; 3], |s| s.twist)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    const BASE: &str = r#"
[application]
duration_secs = 10.0
system = "youbot"
origin = "Origin"
start = "Start Position"
base = "youBot"
rate_hz = 50.0
goal_secs = 2.0
goal_start_error_m = 0.05
"#;

    #[test]
    fn twist_follows_the_segments() {
        let text = format!(
            "{BASE}[[application.motion]]\nfrom_secs = 1.0\ntwist = [0.1, 0.0, 0.0]\n\
             [[application.motion]]\nfrom_secs = 3.0\ntwist = [0.0, 0.2, 0.5]\n"
        );
        let app = MultilaterationConfig::from_toml_str(&text, "m.toml").unwrap();
        assert_eq!(app.twist_at(0.5), [0.0; 3]);
        assert_eq!(app.twist_at(1.0), [0.1, 0.0, 0.0]);
        assert_eq!(app.twist_at(2.9), [0.1, 0.0, 0.0]);
        assert_eq!(app.twist_at(3.0), [0.0, 0.2, 0.5]);
    }

    #[test]
    fn bad_values_name_the_key() {
        let text = BASE.replace("rate_hz = 50.0", "rate_hz = 0.0");
        assert_ne!(text, BASE);
        let err = MultilaterationConfig::from_toml_str(&text, "m.toml").unwrap_err();
        assert!(err.to_string().contains("application.rate_hz"), "{err}");

        let text = format!(
            "{BASE}[[application.motion]]\nfrom_secs = 2.0\ntwist = [0.1, 0.0, 0.0]\n\
             [[application.motion]]\nfrom_secs = 1.0\ntwist = [0.0, 0.2, 0.5]\n"
        );
        let err = MultilaterationConfig::from_toml_str(&text, "m.toml").unwrap_err();
        assert!(err.to_string().contains("application.motion[1]"), "{err}");
    }

    #[test]
    fn a_goal_after_the_end_of_the_run_is_refused_at_its_line() {
        let text = BASE.replace("goal_secs = 2.0", "goal_secs = 20.0");
        assert_ne!(text, BASE);
        let err = MultilaterationConfig::from_toml_str(&text, "m.toml").unwrap_err();
        // `goal_secs` is on line 9 of BASE, its value at column 13.
        assert!(
            err.to_string()
                .starts_with("m.toml:9:13: application.goal_secs"),
            "{err}"
        );
    }

    #[test]
    fn unknown_key_names_line_and_column() {
        let text = format!("{BASE}estimator = \"ukf\"\n");
        let err = MultilaterationConfig::from_toml_str(&text, "m.toml").unwrap_err();
        let message = err.to_string();
        assert!(message.starts_with("m.toml:11:"), "{message}");
        assert!(message.contains("estimator"), "{message}");
    }
}
