//! Pole detection in a laser scan (paper §6.1): the application's processing step, the same
//! for simulated and recorded scans.

use nalgebra::Vector3;

use super::{LaserScan, PoleDetectionConfig};

/// Finds the pole (baton) in a scan near where the application expects it (paper §6.1).
///
/// 1. Split the scan into clusters of consecutive hits whose neighbours are closer than
///    the cluster gap (a ray without return also splits). The gap is `cluster_gap_m`, or
///    three standard deviations of the difference of two ranges when the scan's own noise
///    makes that wider: a noisier scanner would otherwise cut a 3 cm pole into slivers too
///    narrow to pass the width test. The range noise is read off the scan (see
///    [`range_noise_m`]), never configured.
/// 2. Keep clusters of at least `min_points` that lie *entirely* within `search_radius_m`
///    of `expected_in_sensor` (x, y in the scan plane; z ignored), so a wall or a robot
///    reaching into the search circle is not mistaken for the pole.
/// 3. Accept a cluster whose width matches `diameter_m` within `width_tolerance_m`. The
///    width is the cluster's end-to-end extent across the line of sight,
///    `(θ_last − θ_first + step) · mean range` (the Euclidean chord between the end points
///    would be dominated by the ~1 cm range noise at 3 cm diameter).
/// 4. The pole axis lies behind the visible arc: the mean of points spread uniformly across
///    the visible half-circle is `π/4 · r` in front of the axis, so the centre is the mean
///    point moved `π/4 · r` farther along its bearing.
///
/// Returns the centre of the pole axis in the scan plane, in the Sensor frame (z = 0), or
/// `None` when nothing matches (out of range, outside the search radius, occluded). Of
/// several matches the one closest to the expectation wins.
///
/// # Example
/// ```
/// // A synthetic scan: a 3 cm pole 1 m ahead, rays every 0.36°.
/// let step = 0.36_f64.to_radians();
/// let ranges = (0..667)
///     .map(|i| {
///         let a = -333.0 * step + f64::from(i) * step;
///         // Ray-circle intersection with the pole centred at (1.015, 0).
///         let (c, r) = (1.015_f64, 0.015_f64);
///         let b = c * a.cos();
///         let disc = b * b - (c * c - r * r);
///         (disc >= 0.0).then(|| b - disc.sqrt())
///     })
///     .collect();
/// let scan = worldmodel::LaserScan {
///     stamp_secs: 0.0, sensor: "laser_a".into(), receiver: "youbot_a".into(),
///     angle_min_rad: -333.0 * step, angle_increment_rad: step, ranges_m: ranges,
/// };
/// let params = worldmodel::PoleDetectionConfig {
///     search_radius_m: 0.5, cluster_gap_m: 0.05, width_tolerance_m: 0.015, min_points: 2,
/// };
/// let expected = nalgebra::Vector3::new(1.1, 0.05, 0.0);
/// let centre = worldmodel::detect_pole(&scan, &expected, 0.03, &params).unwrap();
/// assert!((centre - nalgebra::Vector3::new(1.015, 0.0, 0.0)).norm() < 0.005);
/// ```
pub fn detect_pole(
    scan: &LaserScan,
    expected_in_sensor: &Vector3<f64>,
    diameter_m: f64,
    params: &PoleDetectionConfig,
) -> Option<Vector3<f64>> {
    let expected = Vector3::new(expected_in_sensor.x, expected_in_sensor.y, 0.0);
    // The hit points, and the clusters as index ranges into them (two allocations a scan).
    let points: Vec<(usize, Vector3<f64>)> = scan.points_in_sensor().collect();
    let gap_m = params
        .cluster_gap_m
        .max(3.0 * std::f64::consts::SQRT_2 * range_noise_m(scan));
    let mut clusters: Vec<std::ops::Range<usize>> = Vec::new();
    let mut start = 0;
    for k in 1..=points.len() {
        let joins = match (points.get(k - 1), points.get(k)) {
            (Some((j, q)), Some((i, p))) => *j + 1 == *i && (p - q).norm() <= gap_m,
            _ => false,
        };
        if !joins {
            clusters.push(start..k);
            start = k;
        }
    }
    let radius = 0.5 * diameter_m;
    clusters
        .iter()
        .filter_map(|range| points.get(range.clone()))
        .filter(|c| !c.is_empty() && c.len() >= params.min_points)
        .filter(|c| {
            c.iter()
                .all(|(_, p)| (p - expected).norm() <= params.search_radius_m)
        })
        .filter_map(|c| {
            let (first, last) = (c.first()?.0, c.last()?.0);
            #[allow(clippy::cast_precision_loss)] // cluster sizes are small
            let n = c.len() as f64;
            let mean = c.iter().fold(Vector3::zeros(), |s, (_, p)| s + p) / n;
            let mean_range = c.iter().map(|(_, p)| p.norm()).sum::<f64>() / n;
            #[allow(clippy::cast_precision_loss)] // ray indices ≤ 100 000
            let span_rad =
                (last - first) as f64 * scan.angle_increment_rad + scan.angle_increment_rad;
            let width = span_rad * mean_range;
            if (width - diameter_m).abs() > params.width_tolerance_m {
                return None;
            }
            // A pole stands in front of what is beside it: a ray just off either edge that
            // returns closer is an occluder, and the cluster a slice of something behind it
            // (the side of a base next to the baton), not a pole.
            let occluded = [first.checked_sub(1), Some(last + 1)]
                .into_iter()
                .flatten()
                .filter_map(|i| scan.ranges_m.get(i).copied().flatten())
                .any(|r| r < mean_range);
            if occluded {
                return None;
            }
            let bearing = mean.try_normalize(1e-12)?;
            let centre = mean + bearing * (std::f64::consts::FRAC_PI_4 * radius);
            Some(centre)
        })
        .min_by(|a, b| (a - expected).norm().total_cmp(&(b - expected).norm()))
}

/// The standard deviation of a scan's range noise, estimated from the scan itself: the
/// median absolute second difference of the ranges of three consecutive rays that all
/// return, scaled to a standard deviation (`1.4826 · median / √6`: for independent noise of
/// std σ the second difference has std σ√6; on the smooth surfaces that make most of a
/// scan the geometry adds next to nothing, and the median ignores the few triples across
/// an edge). 0 with fewer than three such triples.
pub fn range_noise_m(scan: &LaserScan) -> f64 {
    let mut second: Vec<f64> = scan
        .ranges_m
        .windows(3)
        .filter_map(|w| match w {
            [Some(a), Some(b), Some(c)] => Some((a - 2.0 * b + c).abs()),
            _ => None,
        })
        .collect();
    if second.len() < 3 {
        return 0.0;
    }
    let mid = second.len() / 2;
    let (_, median, _) = second.select_nth_unstable_by(mid, f64::total_cmp);
    1.4826 * *median / 6.0_f64.sqrt()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may panic
mod tests {
    use super::*;

    const STEP: f64 = 0.006_283_185_307_179_587; // 0.36°

    fn params() -> PoleDetectionConfig {
        PoleDetectionConfig {
            search_radius_m: 0.5,
            cluster_gap_m: 0.03,
            width_tolerance_m: 0.015,
            min_points: 2,
        }
    }

    /// A noise-free scan of circles (centre x, y, radius) and a wall x = `wall_x`.
    fn scan(circles: &[(f64, f64, f64)], wall_x: Option<f64>) -> LaserScan {
        let ranges_m = (0..667)
            .map(|i| {
                let a = -333.0 * STEP + f64::from(i) * STEP;
                let (dx, dy) = (a.cos(), a.sin());
                let mut best: Option<f64> = None;
                for (cx, cy, r) in circles {
                    let b = cx * dx + cy * dy;
                    let disc = b * b - (cx * cx + cy * cy - r * r);
                    if disc >= 0.0 && b - disc.sqrt() > 0.0 {
                        let t = b - disc.sqrt();
                        best = Some(best.map_or(t, |x| x.min(t)));
                    }
                }
                if let Some(w) = wall_x
                    && dx > 1e-9
                {
                    let t = w / dx;
                    best = Some(best.map_or(t, |x| x.min(t)));
                }
                best.filter(|t| *t <= 5.6)
            })
            .collect();
        LaserScan {
            stamp_secs: 0.0,
            sensor: "laser".into(),
            receiver: "robot".into(),
            angle_min_rad: -333.0 * STEP,
            angle_increment_rad: STEP,
            ranges_m,
        }
    }

    #[test]
    fn a_slice_of_a_post_beside_a_closer_pole_is_not_a_pole() {
        // A pole at 0.8 m hides most of a 5 cm post 0.3 m behind it: the visible 2-3 cm
        // sliver has the pole's width but a closer return right beside it.
        let s = scan(&[(0.8, 0.0, 0.015), (1.1, 0.036, 0.025)], None);
        let c = detect_pole(&s, &Vector3::new(1.1, 0.05, 0.0), 0.03, &params());
        assert!(
            c.is_none_or(|c| (c - Vector3::new(0.8, 0.0, 0.0)).norm() < 0.005),
            "{c:?}"
        );
    }

    #[test]
    fn pole_centre_is_behind_the_arc_by_about_the_radius() {
        for (x, y) in [(1.0, 0.0), (0.7, 0.4), (2.0, -0.5)] {
            let s = scan(&[(x, y, 0.015)], None);
            let c = detect_pole(&s, &Vector3::new(x + 0.1, y, 0.0), 0.03, &params()).unwrap();
            assert!(
                (c - Vector3::new(x, y, 0.0)).norm() < 0.004,
                "({x}, {y}): {c:?}"
            );
        }
    }

    #[test]
    fn thick_posts_walls_and_poles_reaching_out_of_the_circle_are_refused() {
        let p = params();
        // A 10 cm post is too wide.
        let s = scan(&[(1.0, 0.0, 0.05)], None);
        assert!(detect_pole(&s, &Vector3::new(1.0, 0.0, 0.0), 0.03, &p).is_none());
        // A wall through the search circle is one long cluster leaving it.
        let s = scan(&[], Some(1.0));
        assert!(detect_pole(&s, &Vector3::new(1.0, 0.0, 0.0), 0.03, &p).is_none());
        // A pole 2 cm in front of a wall merges with it (closer than the cluster gap) and
        // is refused; 30 cm in front of it, it is found.
        let s = scan(&[(1.0, 0.0, 0.015)], Some(1.02));
        assert!(detect_pole(&s, &Vector3::new(1.0, 0.0, 0.0), 0.03, &p).is_none());
        let s = scan(&[(1.0, 0.0, 0.015)], Some(1.3));
        assert!(detect_pole(&s, &Vector3::new(1.0, 0.0, 0.0), 0.03, &p).is_some());
        // Two poles: the one closer to the expectation wins.
        let s = scan(&[(1.0, 0.2, 0.015), (1.0, -0.2, 0.015)], None);
        let c = detect_pole(&s, &Vector3::new(1.0, -0.15, 0.0), 0.03, &p).unwrap();
        assert!(c.y < -0.1);
    }

    /// Gaussian noise of std `sigma` on every range (Box-Muller on a 64-bit LCG).
    fn noisy(mut s: LaserScan, sigma: f64, seed: u64) -> LaserScan {
        let mut state = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        let mut uniform = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            #[allow(clippy::cast_precision_loss)] // 53 bits
            let u = (state >> 11) as f64 / (1u64 << 53) as f64;
            u.max(1e-300)
        };
        for r in s.ranges_m.iter_mut().flatten() {
            let (u, v) = (uniform(), uniform());
            *r += sigma * (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos();
        }
        s
    }

    #[test]
    fn the_range_noise_is_read_off_the_scan() {
        // A wall 1.5 m ahead fills the scan; its geometry adds next to nothing.
        for sigma in [0.0, 0.01, 0.02, 0.04] {
            let s = noisy(scan(&[], Some(1.5)), sigma, 7);
            let got = range_noise_m(&s);
            assert!(
                (got - sigma).abs() <= 0.15 * sigma + 1e-4,
                "σ {sigma}: estimated {got}"
            );
        }
    }

    #[test]
    fn a_pole_is_found_in_scans_twice_as_noisy_as_the_shipped_laser() {
        // The other robot's side 0.6 m behind the pole (a wall segment fills most of the
        // scan, as the bases do), a 3 cm pole 0.8 m ahead: with 2 cm range noise the
        // consecutive ranges differ by more than the 3 cm cluster gap on about a third of
        // the pole's neighbouring rays. Measured: 196 of 200 found within 2 cm (the worst 1.9
        // cm off), the fixed gap alone found 84; held at 190.
        let truth = Vector3::new(0.8, 0.05, 0.0);
        let mut found = 0;
        for seed in 0..200 {
            let s = noisy(scan(&[(truth.x, truth.y, 0.015)], Some(1.4)), 0.02, seed);
            let c = detect_pole(&s, &Vector3::new(0.85, 0.0, 0.0), 0.03, &params());
            if c.is_some_and(|c| (c - truth).norm() < 0.02) {
                found += 1;
            }
        }
        assert!(found >= 190, "{found} of 200");
    }
}
