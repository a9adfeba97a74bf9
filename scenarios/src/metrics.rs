//! Metrics of a run (`--json`): outcome, timing, the position error of every estimate
//! against what it stands for, per world view and frame, and the odometry drift.
//!
//! Maps are `BTreeMap`s so the JSON lists views and frames in a fixed (sorted) order and the
//! same run gives the same file, wall-clock fields aside.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Position-error statistics of one view's estimate of one frame, in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Mean of the position errors, metres.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub mean_m: f64,
    /// Largest position error, metres.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub max_m: f64,
    /// How many errors were averaged.
    pub samples: u64,
}

/// Errors per view, then per frame: `errors[view][frame]`.
pub type ErrorsByView = BTreeMap<String, BTreeMap<String, ErrorStats>>;

/// Statistics per frame: `stats[frame]`.
pub type StatsByFrame = BTreeMap<String, ErrorStats>;

/// The key under which ground-truth-only figures (the odometry drift) are accumulated.
pub(crate) const TRUTH: &str = "truth";

/// The metrics of one run, written by `--json` (these keys exactly).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// The scenario's name.
    pub scenario: String,
    /// The seed the run used.
    pub seed: u64,
    /// Whether the run as a whole succeeded (for the handover: [`Verdict::success`]).
    pub success: bool,
    /// Why the application gave up, `phase: cause` (a timeout or a lost track), or `None`
    /// when it completed its plan (the run may still fail its [`Verdict`]).
    #[serde(default)]
    pub failure_reason: Option<String>,
    /// Whether the baton was handed over to B's gripper.
    pub handover_success: bool,
    /// Whether the baton lay on the floor when the run ended.
    pub baton_on_floor_at_end: bool,
    /// Simulated time, seconds.
    pub sim_secs: f64,
    /// Wall-clock time the run took, seconds.
    pub wall_secs: f64,
    /// `sim_secs / wall_secs` (see [`real_time_factor`]).
    pub real_time_factor: f64,
    /// Position error of each view's estimate of each frame against what the estimate stands
    /// for: the frame's true pose, or for a Start Position the true odometry frame (the true
    /// base pose composed with the inverse of the odometry reading).
    pub errors: ErrorsByView,
    /// Odometry drift per Start Position: the distance of the true odometry frame from the
    /// true start pose, m (ground truth only; no view involved).
    #[serde(default)]
    pub odometry_drift_m: StatsByFrame,
    /// The baton's position error while a gripper holds it, per view: under
    /// `"Baton (held)"` while the view's own robot holds it, under
    /// `"Baton (held by the other)"` while the other robot does (handover; empty otherwise).
    #[serde(default)]
    pub baton_held_m: ErrorsByView,
    /// The share of control ticks at which each view answered each tracked frame (had an
    /// estimate of it in the room frame), in `[0, 1]`: `coverage[view][frame]`. The error
    /// figures count only the ticks answered; this shows the gaps.
    #[serde(default)]
    pub coverage: CoverageByView,
    /// A distributed run's transport figures per role (`sim`, `application`,
    /// `system:NAME`); `null` for a run in one process (always written: the wire encoding
    /// that carries a role's outcome to its parent has no optional fields).
    #[serde(default)]
    pub transport: Option<BTreeMap<String, TransportFigures>>,
}

/// Shares per view, then per frame: `coverage[view][frame]`, in `[0, 1]`.
pub type CoverageByView = BTreeMap<String, BTreeMap<String, f64>>;

/// The coverage of an accumulator fed 1 for each tick answered and 0 for each one missed:
/// the mean per view and frame.
pub(crate) fn coverage(answered: &ErrorAccumulator) -> CoverageByView {
    answered
        .stats()
        .into_iter()
        .map(|(view, frames)| {
            let frames = frames.into_iter().map(|(f, s)| (f, s.mean_m)).collect();
            (view, frames)
        })
        .collect()
}

/// What one role's transport carried in a distributed run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransportFigures {
    /// Messages published.
    pub sent: u64,
    /// Messages received and decoded.
    pub received: u64,
    /// Messages dropped as malformed or foreign (each key logged once).
    pub malformed: u64,
    /// Messages dropped on purpose by the fault injection (`--loss`).
    #[serde(default)]
    pub dropped: u64,
    /// Sensor samples that reached the role's view.
    #[serde(default)]
    pub samples: u64,
    /// Samples per wall-clock second over the run.
    #[serde(default)]
    pub samples_per_sec: f64,
    /// Added latency of a physics step's deliveries, from the sim's send to the role's
    /// receipt: median, ms.
    #[serde(default)]
    pub latency_median_ms: f64,
    /// The same, 99th percentile, ms.
    #[serde(default)]
    pub latency_p99_ms: f64,
    /// Physics steps whose deliveries never arrived (free-running: a gap in the sequence).
    #[serde(default)]
    pub missed_steps: u64,
    /// Times the sim stopped a system's bases because its commands were missing
    /// (`watchdog_secs`).
    #[serde(default)]
    pub watchdog_stops: u64,
    /// Times the role was killed and started again (`--kill ... --restart-after`); its
    /// other figures are those of its last life.
    #[serde(default)]
    pub restarts: u64,
    /// Snapshots of the common model fetched from the application (a system that missed a
    /// change, or started late).
    #[serde(default)]
    pub snapshots: u64,
    /// Topology changes that reached the role's view after samples stamped later than the
    /// change (each applied at its stamp, behind the view's present).
    #[serde(default)]
    pub changes_behind_present: u64,
    /// The most any change was behind the view's present when it arrived, s.
    #[serde(default)]
    pub change_lag_max_secs: f64,
}

impl RunMetrics {
    /// These metrics with the wall-clock fields (`wall_secs`, `real_time_factor`) set to zero,
    /// for comparing two runs of the same seed.
    pub fn without_wall_clock(&self) -> Self {
        Self {
            wall_secs: 0.0,
            real_time_factor: 0.0,
            transport: None,
            ..self.clone()
        }
    }
}

/// What the end of a handover shows, from ground truth (for the metrics only; the
/// application never sees it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Verdict {
    /// The giver lifted the baton off the floor.
    pub lifted: bool,
    /// The receiver's gripper, and only it, holds the baton at the end.
    pub held_by_receiver_at_end: bool,
    /// The baton touched the floor at some moment after the pick-up.
    pub floor_after_pickup: bool,
    /// The baton lies on the floor at the end.
    pub on_floor_at_end: bool,
    /// The robots are apart at the end (their bases farther apart than two half-diagonals).
    pub apart: bool,
}

impl Verdict {
    /// A handover succeeds when the baton was lifted, is held by the receiver at the end,
    /// never touched the floor after the pick-up, is not on the floor at the end, and the
    /// robots are apart.
    pub fn success(&self) -> bool {
        self.failure().is_none()
    }

    /// What ground truth says went wrong, `None` when [`Verdict::success`]: the unmet
    /// conditions, joined by "; ", prefixed "verdict: " (the run's `failure_reason` when the
    /// application itself saw nothing wrong).
    pub fn failure(&self) -> Option<String> {
        let unmet: Vec<&str> = [
            (!self.lifted, "the baton was never lifted"),
            (
                !self.held_by_receiver_at_end,
                "the receiver alone does not hold the baton at the end",
            ),
            (
                self.floor_after_pickup,
                "the baton touched the floor after the pick-up",
            ),
            (self.on_floor_at_end, "the baton is on the floor at the end"),
            (!self.apart, "the robots are not apart at the end"),
        ]
        .into_iter()
        .filter_map(|(unmet, what)| unmet.then_some(what))
        .collect();
        (!unmet.is_empty()).then(|| format!("verdict: {}", unmet.join("; ")))
    }
}

/// `sim_secs / wall_secs`, or infinity when no wall-clock time passed (serialised as `null`).
pub fn real_time_factor(sim_secs: f64, wall_secs: f64) -> f64 {
    if wall_secs > 0.0 {
        sim_secs / wall_secs
    } else {
        f64::INFINITY
    }
}

/// Running sums of position errors per (view, frame), turned into [`ErrorStats`] at the end.
///
/// ```
/// use scenarios::ErrorAccumulator;
///
/// let mut errors = ErrorAccumulator::default();
/// errors.add("A", "Baton", 0.01);
/// errors.add("A", "Baton", 0.03);
/// let stats = &errors.stats()["A"]["Baton"];
/// assert!((stats.mean_m - 0.02).abs() < 1e-12);
/// assert_eq!(stats.max_m, 0.03);
/// assert_eq!(stats.samples, 2);
/// ```
#[derive(Debug, Clone, Default)]
pub struct ErrorAccumulator {
    sums: BTreeMap<String, BTreeMap<String, Sum>>,
}

#[derive(Debug, Clone, Copy, Default)]
struct Sum {
    total_m: f64,
    max_m: f64,
    samples: u64,
}

impl ErrorAccumulator {
    /// An accumulator with no samples.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one position error (metres, a distance, so normally `>= 0`) of `view`'s estimate of
    /// `frame`. A NaN error makes that frame's mean and max NaN (`null` in JSON), so a broken
    /// estimate shows instead of being skipped.
    pub fn add(&mut self, view: &str, frame: &str, error_m: f64) {
        // Keys are allocated only the first time a view or frame is seen.
        if !self.sums.contains_key(view) {
            self.sums.insert(view.to_owned(), BTreeMap::new());
        }
        let Some(frames) = self.sums.get_mut(view) else {
            return;
        };
        if !frames.contains_key(frame) {
            frames.insert(frame.to_owned(), Sum::default());
        }
        let Some(sum) = frames.get_mut(frame) else {
            return;
        };
        sum.total_m += error_m;
        sum.max_m = if error_m.is_nan() || sum.max_m.is_nan() {
            f64::NAN
        } else {
            sum.max_m.max(error_m)
        };
        sum.samples += 1;
    }

    /// Adds the distance between an estimated and a true position (same frame, metres).
    pub fn add_position(
        &mut self,
        view: &str,
        frame: &str,
        p_estimated: &nalgebra::Point3<f64>,
        p_true: &nalgebra::Point3<f64>,
    ) {
        self.add(view, frame, nalgebra::distance(p_estimated, p_true));
    }

    /// The statistics so far, per view and frame.
    pub fn stats(&self) -> ErrorsByView {
        self.sums
            .iter()
            .map(|(view, frames)| {
                let frames = frames
                    .iter()
                    .map(|(frame, sum)| {
                        let stats = ErrorStats {
                            mean_m: sum.total_m / sum.samples as f64,
                            max_m: sum.max_m,
                            samples: sum.samples,
                        };
                        (frame.clone(), stats)
                    })
                    .collect();
                (view.clone(), frames)
            })
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    /// The top-level keys of a JSON object, in its order.
    fn keys_of(json: &serde_json::Value) -> Vec<&str> {
        json.as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect()
    }

    fn run(seed: u64, success: bool) -> RunMetrics {
        RunMetrics {
            scenario: "handover".to_owned(),
            seed,
            success,
            failure_reason: (!success).then(|| "cruise: timeout".to_owned()),
            handover_success: success,
            baton_on_floor_at_end: !success,
            sim_secs: 30.0,
            wall_secs: 1.5,
            real_time_factor: real_time_factor(30.0, 1.5),
            errors: ErrorsByView::new(),
            odometry_drift_m: StatsByFrame::new(),
            baton_held_m: ErrorsByView::new(),
            transport: None,
            coverage: CoverageByView::new(),
        }
    }

    #[test]
    fn mean_and_max_per_view_and_frame() {
        let mut errors = ErrorAccumulator::new();
        // A/Baton: 0.1, 0.4, 0.25 -> mean 0.75 / 3 = 0.25, max 0.4
        errors.add("A", "Baton", 0.1);
        errors.add("A", "Baton", 0.4);
        errors.add("A", "Baton", 0.25);
        // A/youBot B: 2.0 -> mean 2.0, max 2.0
        errors.add("A", "youBot B", 2.0);
        // B/Baton: 0.0, 1.0 -> mean 0.5, max 1.0
        errors.add("B", "Baton", 0.0);
        errors.add("B", "Baton", 1.0);
        let stats = errors.stats();
        let a_baton = stats["A"]["Baton"];
        assert!((a_baton.mean_m - 0.25).abs() < 1e-15);
        assert_eq!(a_baton.max_m, 0.4);
        assert_eq!(a_baton.samples, 3);
        assert_eq!(
            stats["A"]["youBot B"],
            ErrorStats {
                mean_m: 2.0,
                max_m: 2.0,
                samples: 1
            }
        );
        assert_eq!(
            stats["B"]["Baton"],
            ErrorStats {
                mean_m: 0.5,
                max_m: 1.0,
                samples: 2
            }
        );
        assert_eq!(stats.len(), 2);
        assert_eq!(stats["A"].len(), 2);
    }

    #[test]
    fn position_error_is_euclidean_distance() {
        let mut errors = ErrorAccumulator::new();
        // 3-4-5 triangle: distance 0.5 m.
        errors.add_position(
            "A",
            "Baton",
            &nalgebra::Point3::new(1.0, 2.0, 0.0),
            &nalgebra::Point3::new(1.3, 2.4, 0.0),
        );
        let stats = errors.stats();
        assert!((stats["A"]["Baton"].mean_m - 0.5).abs() < 1e-12);
    }

    #[test]
    fn nan_error_shows_in_mean_and_max() {
        let mut errors = ErrorAccumulator::new();
        errors.add("A", "Baton", 0.1);
        errors.add("A", "Baton", f64::NAN);
        errors.add("A", "Baton", 0.2);
        let stats = errors.stats()["A"]["Baton"];
        assert!(stats.mean_m.is_nan());
        assert!(stats.max_m.is_nan());
        assert_eq!(stats.samples, 3);
    }

    #[test]
    fn coverage_is_the_share_of_ticks_answered() {
        // A answered 3 of 4 ticks of the baton, B 0 of 2: 0.75 and 0.
        let mut answered = ErrorAccumulator::new();
        for hit in [1.0, 1.0, 0.0, 1.0] {
            answered.add("A", "Baton", hit);
        }
        answered.add("B", "Baton", 0.0);
        answered.add("B", "Baton", 0.0);
        let c = coverage(&answered);
        assert_eq!(c["A"]["Baton"], 0.75);
        assert_eq!(c["B"]["Baton"], 0.0);
    }

    #[test]
    fn a_run_with_a_nan_error_reads_back_from_json_and_the_wire_encoding() {
        // A view that answered no tick has a NaN mean: JSON writes it null and reads NaN
        // back; the wire encoding (a distributed role's outcome) carries the f64 itself.
        let mut metrics = run(7, true);
        let mut errors = ErrorAccumulator::new();
        errors.add("A", "Baton", 0.1 + 0.2);
        metrics.errors = errors.stats();
        metrics
            .errors
            .get_mut("A")
            .unwrap()
            .get_mut("Baton")
            .unwrap()
            .max_m = f64::NAN;
        let wire: RunMetrics =
            crate::transport::decode(&crate::transport::encode(&metrics).unwrap()).unwrap();
        let json: RunMetrics =
            serde_json::from_str(&serde_json::to_string(&metrics).unwrap()).unwrap();
        for back in [wire, json] {
            let stats = back.errors["A"]["Baton"];
            assert_eq!(stats.mean_m.to_bits(), (0.1f64 + 0.2).to_bits());
            assert!(stats.max_m.is_nan());
            assert_eq!(back.seed, 7);
        }
    }

    #[test]
    fn json_has_exactly_the_required_keys() {
        let mut metrics = run(7, true);
        let mut errors = ErrorAccumulator::new();
        errors.add("A", "Baton", 0.5);
        metrics.errors = errors.stats();
        let json = serde_json::to_value(&metrics).unwrap();
        let keys = keys_of(&json);
        let mut expected = vec![
            "scenario",
            "seed",
            "success",
            "failure_reason",
            "handover_success",
            "baton_on_floor_at_end",
            "sim_secs",
            "wall_secs",
            "real_time_factor",
            "errors",
            "odometry_drift_m",
            "baton_held_m",
            "coverage",
            // Written in every run (null in one process) so a distributed run's outcome
            // decodes with the same shape.
            "transport",
        ];
        expected.sort_unstable();
        let mut keys_sorted = keys.clone();
        keys_sorted.sort_unstable();
        assert_eq!(keys_sorted, expected);
        assert_eq!(json["real_time_factor"], 20.0);
        assert_eq!(json["transport"], serde_json::Value::Null);
        assert_eq!(
            json["errors"]["A"]["Baton"],
            serde_json::json!({"mean_m": 0.5, "max_m": 0.5, "samples": 1})
        );
    }

    #[test]
    fn multi_run_success_rate_and_first_seed() {
        use crate::batch::{Application as _, RunError};
        let runs = vec![run(3, true), run(4, false), run(5, true), run(6, true)];
        let error = RunError {
            seed: Some(7),
            log: None,
            error: "boom".to_string(),
        };
        let multi = crate::MultiRunMetrics::new(
            "handover".to_string(),
            Some(3),
            runs,
            vec![error],
            crate::HandoverApp::success,
            |runs| crate::HandoverApp::summary(runs, 0.0),
        );
        // 3 of 5: the run that could not run counts as not succeeded.
        assert_eq!(multi.runs, 5);
        assert_eq!(multi.seed, Some(3));
        assert_eq!(multi.scenario, "handover");
        assert_eq!(multi.success_rate, 0.6);
        assert!(!multi.all_succeeded());
        let json = serde_json::to_value(&multi).unwrap();
        let keys = keys_of(&json);
        let mut expected = [
            "scenario",
            "seed",
            "runs",
            "success_rate",
            "failure_reasons",
            "run_errors",
            "run_metrics",
        ];
        expected.sort_unstable();
        assert_eq!(keys, expected);
        assert_eq!(json["run_metrics"].as_array().unwrap().len(), 4);
        assert_eq!(json["run_errors"][0]["seed"], 7);
        assert_eq!(
            json["failure_reasons"],
            serde_json::json!({"cruise: timeout": 1})
        );
    }

    #[test]
    fn without_wall_clock_zeroes_only_wall_clock_fields() {
        let a = run(7, true);
        let mut b = run(7, true);
        b.wall_secs = 3.0;
        b.real_time_factor = 10.0;
        assert_ne!(a, b);
        assert_eq!(a.without_wall_clock(), b.without_wall_clock());
        assert_eq!(a.without_wall_clock().sim_secs, 30.0);
    }

    const GOOD: Verdict = Verdict {
        lifted: true,
        held_by_receiver_at_end: true,
        floor_after_pickup: false,
        on_floor_at_end: false,
        apart: true,
    };

    #[test]
    fn success_needs_every_condition_and_each_alone_fails_it() {
        assert!(GOOD.success());
        let failing = [
            Verdict {
                lifted: false,
                ..GOOD
            },
            Verdict {
                held_by_receiver_at_end: false,
                ..GOOD
            },
            Verdict {
                floor_after_pickup: true,
                ..GOOD
            },
            Verdict {
                on_floor_at_end: true,
                ..GOOD
            },
            Verdict {
                apart: false,
                ..GOOD
            },
        ];
        let reasons = [
            "verdict: the baton was never lifted",
            "verdict: the receiver alone does not hold the baton at the end",
            "verdict: the baton touched the floor after the pick-up",
            "verdict: the baton is on the floor at the end",
            "verdict: the robots are not apart at the end",
        ];
        for (v, reason) in failing.into_iter().zip(reasons) {
            assert!(!v.success(), "{v:?} must fail");
            assert_eq!(v.failure().as_deref(), Some(reason));
        }
        assert_eq!(GOOD.failure(), None);
        let two = Verdict {
            lifted: false,
            apart: false,
            ..GOOD
        };
        assert_eq!(
            two.failure().as_deref(),
            Some("verdict: the baton was never lifted; the robots are not apart at the end")
        );
    }

    #[test]
    fn failure_reason_round_trips_and_defaults_to_none() {
        let failed = run(4, false);
        let json = serde_json::to_string(&failed).unwrap();
        let back: RunMetrics = serde_json::from_str(&json).unwrap();
        assert_eq!(back.failure_reason.as_deref(), Some("cruise: timeout"));
        let mut value = serde_json::to_value(run(5, true)).unwrap();
        value.as_object_mut().unwrap().remove("failure_reason");
        let old: RunMetrics = serde_json::from_value(value).unwrap();
        assert_eq!(old.failure_reason, None);
    }

    #[test]
    fn real_time_factor_of_zero_wall_time_is_infinite() {
        assert_eq!(real_time_factor(10.0, 2.0), 5.0);
        assert!(real_time_factor(10.0, 0.0).is_infinite());
    }
}
