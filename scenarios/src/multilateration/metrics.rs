//! Metrics of a multilateration run (`--json`) and of `--runs N`: errors of the start
//! placement and the robot against ground truth, checkpoints, estimator timing and the
//! Bar-Shalom NEES consistency test over seeds.
//!
//! What the start-position error is measured against: the pose in Origin of the frame the
//! odometry integrates in, `truth(base) · odometry⁻¹` (REP 105's `odom`), which is what an
//! estimator can recover; it drifts away from the true start pose with wheel slip and radius
//! errors, reported separately as `odometry_drift_m`.

use serde::{Deserialize, Serialize};

/// The times of the checkpoints, seconds (those within the run's duration are reported).
pub const CHECKPOINT_SECS: [f64; 5] = [0.5, 1.0, 2.0, 5.0, 10.0];

/// NEES samples before this time are not tested (the filter is still converging), seconds.
pub const NEES_SKIP_SECS: f64 = 1.0;

/// Degrees of freedom of the start placement's NEES: x, y, yaw.
pub const NEES_DOF: usize = 3;

/// Two-sided probability of the NEES interval.
pub const NEES_CONFIDENCE: f64 = 0.95;

/// The errors at one checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Simulated time of the application step at or after the checkpoint, seconds.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub t_secs: f64,
    /// Distance of the estimated start position from the true odometry frame, metres.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub start_position_error_m: f64,
    /// Distance of the estimated base position from the true one, metres.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub robot_position_error_m: f64,
    /// Absolute yaw difference between the estimated start and the true odometry frame, rad.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub start_yaw_error_rad: f64,
}

/// The metrics of one run, written by `--json` (these keys exactly).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MultilaterationMetrics {
    /// The scenario's name (file stem).
    pub scenario: String,
    /// The seed the run used.
    pub seed: u64,
    /// Whether the start-position error at the goal time was within the goal.
    pub success: bool,
    /// The goal time, seconds (`[application] goal_secs`).
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub goal_secs: f64,
    /// The start-position error at the goal time, metres (`NaN`/`null` if no estimate).
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub goal_start_position_error_m: f64,
    /// Simulated time, seconds.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub sim_secs: f64,
    /// Wall-clock time of the run, seconds.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub wall_secs: f64,
    /// `sim_secs / wall_secs`.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub real_time_factor: f64,
    /// At the end: distance of the estimated start position from the true odometry frame, m.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub start_position_error_m: f64,
    /// At the end: distance of the true odometry frame from the true start pose, metres.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub odometry_drift_m: f64,
    /// At the end: distance of the estimated base position from the true one, metres.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub robot_position_error_m: f64,
    /// At the end: absolute yaw error of the estimated start, rad.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub start_yaw_error_rad: f64,
    /// The errors at 0.5, 1, 2, 5 and 10 s (those within the duration).
    pub checkpoints: Vec<Checkpoint>,
    /// Median wall-clock time the estimator took per application step (all samples that
    /// arrived during it), microseconds.
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub estimator_step_median_us: f64,
    /// Mean NEES of the start placement over the application steps after the first second
    /// (expected: 3 for a consistent filter).
    #[serde(deserialize_with = "crate::batch::f64_or_nan")]
    pub nees_mean: f64,
    /// The NEES of the start placement at each application step (`NaN` while no estimate
    /// with covariance exists); aggregated over seeds by [`NeesStats::from_runs`].
    #[serde(skip)]
    pub nees: Vec<f64>,
    /// The simulated time of each entry of `nees`, seconds.
    #[serde(skip)]
    pub nees_t_secs: Vec<f64>,
}

impl MultilaterationMetrics {
    /// These metrics with the wall-clock fields set to zero, for comparing two runs.
    pub fn without_wall_clock(&self) -> Self {
        Self {
            wall_secs: 0.0,
            real_time_factor: 0.0,
            estimator_step_median_us: 0.0,
            ..self.clone()
        }
    }
}

/// The Bar-Shalom NEES test over `runs` seeds: at every application step after the first
/// second the NEES of the start placement averaged over the runs must lie in the two-sided
/// 95 % interval of `χ²(n·runs) / runs` (n = 3; for 50 runs [2.36, 3.72]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NeesStats {
    /// Degrees of freedom per run (x, y, yaw).
    pub dof: usize,
    /// Runs averaged.
    pub runs: usize,
    /// Lower bound of the interval of the average NEES.
    pub lower: f64,
    /// Upper bound.
    pub upper: f64,
    /// Application steps tested (after the first second, every run with an estimate).
    pub steps: usize,
    /// Share of the tested steps whose average NEES lies inside the interval.
    pub fraction_in_bounds: f64,
    /// Share below the interval (covariance too large: pessimistic).
    pub fraction_below: f64,
    /// Share above the interval (covariance too small: overconfident).
    pub fraction_above: f64,
    /// Mean over the tested steps of the average NEES.
    pub mean: f64,
}

impl NeesStats {
    /// The statistics of the NEES series of `runs` (all with the same application steps).
    /// Steps before [`NEES_SKIP_SECS`] and steps where any run has no NEES are left out.
    pub fn from_runs(runs: &[MultilaterationMetrics]) -> Option<Self> {
        let first = runs.first()?;
        let steps = runs.iter().map(|r| r.nees.len()).min()?;
        let (lower, upper) = average_nees_bounds(NEES_DOF, runs.len(), NEES_CONFIDENCE);
        let mut tested = 0usize;
        let (mut inside, mut below, mut above) = (0usize, 0usize, 0usize);
        let mut sum = 0.0;
        for k in 0..steps {
            if first.nees_t_secs.get(k).is_none_or(|t| *t < NEES_SKIP_SECS) {
                continue;
            }
            let values: Vec<f64> = runs.iter().filter_map(|r| r.nees.get(k).copied()).collect();
            if values.len() != runs.len() || values.iter().any(|v| !v.is_finite()) {
                continue;
            }
            let average = values.iter().sum::<f64>() / values.len() as f64;
            tested += 1;
            sum += average;
            if average < lower {
                below += 1;
            } else if average > upper {
                above += 1;
            } else {
                inside += 1;
            }
        }
        let share = |n: usize| {
            if tested == 0 {
                f64::NAN
            } else {
                n as f64 / tested as f64
            }
        };
        Some(Self {
            dof: NEES_DOF,
            runs: runs.len(),
            lower,
            upper,
            steps: tested,
            fraction_in_bounds: share(inside),
            fraction_below: share(below),
            fraction_above: share(above),
            mean: if tested == 0 {
                f64::NAN
            } else {
                sum / tested as f64
            },
        })
    }
}

/// The median of the values (the mean of the middle two for an even count); `NaN` if there
/// are none or any is `NaN`.
///
/// ```
/// assert_eq!(scenarios::median([3.0, 1.0, 2.0]), 2.0);
/// assert_eq!(scenarios::median([4.0, 1.0, 2.0, 3.0]), 2.5);
/// assert!(scenarios::median([1.0, f64::NAN]).is_nan());
/// ```
pub fn median(values: impl IntoIterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.into_iter().collect();
    if v.is_empty() || v.iter().any(|x| x.is_nan()) {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let mid = v.len() / 2;
    if v.len() % 2 == 1 {
        v[mid]
    } else {
        0.5 * (v[mid - 1] + v[mid])
    }
}

/// The two-sided `confidence` interval of the NEES averaged over `runs` runs of a
/// `dof`-dimensional consistent estimator: `[χ²ₖ(α/2), χ²ₖ(1 − α/2)] / runs` with
/// `k = dof · runs` (Bar-Shalom, Li, Kirubarajan 2001, §5.4.2). The χ² quantiles use the
/// Wilson–Hilferty approximation (relative error below 1e-3 for k ≥ 30).
///
/// ```
/// let (lo, hi) = scenarios::average_nees_bounds(3, 50, 0.95);
/// assert!((lo - 2.36).abs() < 0.005 && (hi - 3.72).abs() < 0.005); // Bar-Shalom's table
/// ```
pub fn average_nees_bounds(dof: usize, runs: usize, confidence: f64) -> (f64, f64) {
    let k = (dof * runs.max(1)) as f64;
    let z = normal_quantile(0.5 + confidence / 2.0);
    let quantile = |z: f64| {
        let c = 2.0 / (9.0 * k);
        k * (1.0 - c + z * c.sqrt()).max(0.0).powi(3)
    };
    let n = runs.max(1) as f64;
    (quantile(-z) / n, quantile(z) / n)
}

/// The standard normal quantile (Acklam's rational approximation, relative error < 1.2e-9).
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    #[test]
    fn normal_quantile_matches_tables() {
        // Abramowitz & Stegun, table 26.5.
        assert!((normal_quantile(0.975) - 1.959_963_985).abs() < 1e-8);
        assert!((normal_quantile(0.5)).abs() < 1e-12);
        assert!((normal_quantile(0.001) + 3.090_232_306).abs() < 1e-8);
    }

    #[test]
    fn nees_bounds_match_chi_square_tables() {
        // χ²₃ one run: 0.2158 and 9.348 (table values; Wilson-Hilferty is coarse at k = 3:
        // 0.181 and 9.33).
        let (lo, hi) = average_nees_bounds(3, 1, 0.95);
        assert!((lo - 0.2158).abs() < 0.04, "{lo}");
        assert!((hi - 9.348).abs() < 0.1, "{hi}");
        // χ²₁₅₀: 117.98 and 185.80 (tables), divided by 50 runs.
        let (lo, hi) = average_nees_bounds(3, 50, 0.95);
        assert!((lo - 117.98 / 50.0).abs() < 0.003, "{lo}");
        assert!((hi - 185.80 / 50.0).abs() < 0.003, "{hi}");
    }

    fn run(nees: Vec<f64>) -> MultilaterationMetrics {
        let n = nees.len();
        MultilaterationMetrics {
            scenario: "m".into(),
            seed: 0,
            success: true,
            goal_secs: 2.0,
            goal_start_position_error_m: 0.0,
            sim_secs: 0.0,
            wall_secs: 0.0,
            real_time_factor: 0.0,
            start_position_error_m: 0.0,
            odometry_drift_m: 0.0,
            robot_position_error_m: 0.0,
            start_yaw_error_rad: 0.0,
            checkpoints: vec![],
            estimator_step_median_us: 0.0,
            nees_mean: 0.0,
            nees,
            nees_t_secs: (0..n).map(|k| k as f64 * 0.5).collect(),
        }
    }

    #[test]
    fn nees_fraction_counts_steps_after_the_first_second() {
        // Steps at 0, 0.5 (skipped), 1.0, 1.5, 2.0: averages 3 (in), 10 (above), 0.1 (below).
        let a = run(vec![100.0, 100.0, 2.0, 12.0, 0.1]);
        let b = run(vec![100.0, 100.0, 4.0, 8.0, 0.1]);
        let stats = NeesStats::from_runs(&[a, b]).unwrap();
        assert_eq!(stats.steps, 3);
        assert!((stats.fraction_in_bounds - 1.0 / 3.0).abs() < 1e-12);
        assert!((stats.fraction_above - 1.0 / 3.0).abs() < 1e-12);
        assert!((stats.fraction_below - 1.0 / 3.0).abs() < 1e-12);
        assert!((stats.mean - (3.0 + 10.0 + 0.1) / 3.0).abs() < 1e-12);
    }
}
