//! Issue 7, Part 3: what the time-aware estimator changes, measured on the simulation (sim
//! sensors only; the estimators read samples only). The issue asked for 3× ratios; the
//! measured ones are ≈ 47× (outage) and ≈ 68× (delay), so each figure is held within about
//! 2.5× of what was measured (README, release and debug builds alike: the runs are seeded).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests may panic

use scenarios::vicon_study::{vicon_delay_study, vicon_outage_study};

const FIG6: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/youbot_fig6.toml");
const FIG7: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/youbot_fig7.toml");
const DELAY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/vicon_delay.toml");

#[test]
fn fine_grained_model_keeps_the_pose_error_twenty_times_lower_than_vicon_only_over_a_two_second_outage()
 {
    let f = vicon_outage_study(FIG6, FIG7).unwrap();
    println!(
        "outage: Fig. 6 mean {:.4} m max {:.4} m; Fig. 7 mean {:.4} m max {:.4} m ({} steps)",
        f.better.mean_m, f.better.max_m, f.worse.mean_m, f.worse.max_m, f.better.count
    );
    assert!(
        f.better.count > 100,
        "outage measured: {} steps",
        f.better.count
    );
    // Hand reference: the Fig. 7 model runs on at 0.3 m/s for 1.5 s after the stop at
    // 4.5 s: at least ~0.45 m at the end, ~0.17 m mean over the outage.
    assert!(
        f.worse.max_m > 0.3,
        "Vicon-only max error {:.3} m",
        f.worse.max_m
    );
    // Measured: Fig. 6 mean 3.1 mm (max 4.8 mm), Fig. 7 mean 14.7 cm: ratio ≈ 47.
    assert!(
        f.better.mean_m < 0.008,
        "Fig. 6 mean {:.4} m",
        f.better.mean_m
    );
    assert!(f.better.max_m < 0.012, "Fig. 6 max {:.4} m", f.better.max_m);
    assert!(
        f.worse.mean_m >= 20.0 * f.better.mean_m,
        "Fig. 6 mean {:.4} m, Fig. 7 mean {:.4} m: ratio {:.2} < 20 (measured ≈ 47)",
        f.better.mean_m,
        f.worse.mean_m,
        f.worse.mean_m / f.better.mean_m
    );
}

#[test]
fn time_aware_estimator_is_25_times_closer_than_the_cycle_one_with_vicon_150_ms_late() {
    let f = vicon_delay_study(DELAY).unwrap();
    println!(
        "delay: time-aware mean {:.4} m max {:.4} m; cycle mean {:.4} m max {:.4} m ({} steps)",
        f.better.mean_m, f.better.max_m, f.worse.mean_m, f.worse.max_m, f.better.count
    );
    // Hand reference: the cycle estimator shows the pose of ~150 ms ago: ~0.3 m/s × 0.15 s.
    assert!(f.worse.mean_m > 0.02, "cycle mean {:.4} m", f.worse.mean_m);
    // Measured: time-aware mean 0.6 mm (max 1.5 mm), cycle mean 4.1 cm: ratio ≈ 68.
    assert!(
        f.better.mean_m < 0.0015,
        "time-aware mean {:.4} m",
        f.better.mean_m
    );
    assert!(
        f.better.max_m < 0.004,
        "time-aware max {:.4} m",
        f.better.max_m
    );
    assert!(
        f.worse.mean_m >= 25.0 * f.better.mean_m,
        "time-aware mean {:.4} m, cycle mean {:.4} m: ratio {:.2} < 25 (measured ≈ 68)",
        f.better.mean_m,
        f.worse.mean_m,
        f.worse.mean_m / f.better.mean_m
    );
}
