//! The laser scanner (ray casts against the colliders) and pole detection (paper §6.1).

use nalgebra::Vector3;
use rand::rngs::StdRng;
use rapier3d::prelude::{Collider, PhysicsWorld, Ray, RigidBodyHandle};
use worldmodel::Pose;

use super::channel::{Link, Schedule, gaussian, sensor_rng};
use crate::convert::{vector_from_na, vector_to_na};
use crate::output::LaserScan;
use crate::{LaserConfig, PoleDetectionConfig};

/// A 2-D scanner mounted on a robot; rays ignore the robot's own base. Rays are cast with
/// parry's exact shape ray casts against the colliders of the Rapier world.
#[derive(Clone, Debug)]
pub(crate) struct Laser {
    pub(crate) robot: usize,
    pub(crate) receiver: String,
    sensor: String,
    angle_min_rad: f64,
    step_rad: f64,
    rays: usize,
    min_range_m: f64,
    max_range_m: f64,
    range_noise_m: f64,
    schedule: Schedule,
    link: Link,
    rng: StdRng,
}

impl Laser {
    pub(crate) fn new(robot: usize, receiver: &str, c: &LaserConfig, seed: u64) -> Self {
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // validated: ≤ 100 000
        let rays = (c.fov_rad / c.step_rad + 1e-6).floor() as usize + 1;
        Self {
            robot,
            receiver: receiver.to_string(),
            sensor: c.sensor.clone(),
            angle_min_rad: -0.5 * c.fov_rad,
            step_rad: c.step_rad,
            rays,
            min_range_m: c.min_range_m,
            max_range_m: c.max_range_m,
            range_noise_m: c.range_noise_m,
            schedule: Schedule::new(c.timing.rate_hz),
            link: Link::new(&c.timing),
            rng: sensor_rng(seed, &c.sensor),
        }
    }

    pub(crate) fn due(&mut self, t_secs: f64) -> bool {
        self.schedule.due(t_secs) && !self.link.lost(t_secs)
    }

    /// Casts the rays from `origin_from_sensor` against every collider except those of
    /// `own_base`.
    ///
    /// Exact, but culled: a collider is only tried by the rays inside the angular interval
    /// that its bounding sphere covers in the scan plane, and not at all when the scan plane
    /// misses its bounding box or it lies beyond the maximum range. In an open room most
    /// rays therefore cost nothing.
    pub(crate) fn scan(
        &mut self,
        t_secs: f64,
        physics: &PhysicsWorld,
        origin_from_sensor: &Pose,
        own_base: RigidBodyHandle,
    ) -> (f64, LaserScan) {
        let candidates = candidates(physics, origin_from_sensor, own_base, self.max_range_m);
        // Ray index ranges each candidate covers.
        let last = self.rays.saturating_sub(1);
        let spans: Vec<(usize, usize, &Collider)> = candidates
            .iter()
            .flat_map(|c| {
                self.index_spans(c)
                    .into_iter()
                    .flatten()
                    .map(move |(a, b)| (a, b, c.collider))
            })
            .collect();
        let origin = vector_from_na(&origin_from_sensor.translation.vector);
        #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
        let max_toi = self.max_range_m as f32;
        let mut ranges_m = vec![None; self.rays];
        for (i, range) in ranges_m.iter_mut().enumerate().take(last + 1) {
            let mut hits = spans
                .iter()
                .filter(|(a, b, _)| *a <= i && i <= *b)
                .peekable();
            if hits.peek().is_none() {
                continue;
            }
            #[allow(clippy::cast_precision_loss)] // ≤ 100 000 rays
            let a = self.angle_min_rad + i as f64 * self.step_rad;
            let dir = origin_from_sensor.rotation * Vector3::new(a.cos(), a.sin(), 0.0);
            let ray = Ray::new(origin, vector_from_na(&dir));
            let mut nearest: Option<f32> = None;
            for (_, _, collider) in hits {
                let limit = nearest.unwrap_or(max_toi);
                if let Some(toi) = collider
                    .shape()
                    .cast_ray(collider.position(), &ray, limit, true)
                {
                    nearest = Some(toi);
                }
            }
            *range = nearest.and_then(|toi| {
                let r = f64::from(toi) + gaussian(&mut self.rng, self.range_noise_m);
                (r >= self.min_range_m && r <= self.max_range_m).then_some(r)
            });
        }
        let scan = LaserScan {
            stamp_secs: t_secs,
            sensor: self.sensor.clone(),
            receiver: self.receiver.clone(),
            angle_min_rad: self.angle_min_rad,
            angle_increment_rad: self.step_rad,
            ranges_m,
        };
        (self.link.delay_secs(&mut self.rng), scan)
    }
}

impl Laser {
    /// The ray index ranges `[first, last]` within the angular interval of a candidate
    /// (trying the interval shifted by ±2π as well).
    fn index_spans(&self, c: &Candidate<'_>) -> [Option<(usize, usize)>; 3] {
        #[allow(clippy::cast_precision_loss)] // ≤ 100 000 rays
        let last = self.rays.saturating_sub(1) as f64;
        let Some(half) = c.half_width_rad else {
            return [Some((0, self.rays.saturating_sub(1))), None, None];
        };
        [-1.0, 0.0, 1.0].map(|k: f64| {
            let lo = (c.centre_rad - half + k * std::f64::consts::TAU - self.angle_min_rad)
                / self.step_rad;
            let hi = (c.centre_rad + half + k * std::f64::consts::TAU - self.angle_min_rad)
                / self.step_rad;
            let (lo, hi) = (lo.ceil().max(0.0), hi.floor().min(last));
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // within [0, last]
            (lo <= hi).then_some((lo as usize, hi as usize))
        })
    }
}

/// A collider some rays may hit, with the angles (about the sensor z) they lie in.
struct Candidate<'a> {
    collider: &'a Collider,
    centre_rad: f64,
    /// Half width of the interval; `None` = every angle (the sensor is inside the sphere).
    half_width_rad: Option<f64>,
}

fn candidates<'a>(
    physics: &'a PhysicsWorld,
    origin_from_sensor: &Pose,
    own_base: RigidBodyHandle,
    max_range_m: f64,
) -> Vec<Candidate<'a>> {
    let sensor_from_origin = origin_from_sensor.inverse();
    let mut out = Vec::new();
    for (_, collider) in physics.colliders.iter() {
        if collider.parent() == Some(own_base) || collider.is_sensor() || !collider.is_enabled() {
            continue;
        }
        if let Some(half_space) = collider.shape().as_halfspace() {
            // The scan disc (radius max_range_m) misses the half-space when its lowest point
            // along the outward normal stays outside.
            let n = collider.position().rotation * half_space.normal;
            let n = vector_to_na(n);
            let p = vector_to_na(collider.position().translation);
            let scan_normal = origin_from_sensor.rotation * Vector3::z();
            let along = n.dot(&scan_normal);
            let lowest = n.dot(&(origin_from_sensor.translation.vector - p))
                - max_range_m * (1.0 - along * along).max(0.0).sqrt();
            if lowest > 0.0 {
                continue;
            }
            out.push(Candidate {
                collider,
                centre_rad: 0.0,
                half_width_rad: None,
            });
            continue;
        }
        let aabb = collider.compute_aabb();
        // Heights of the box corners above the scan plane: all on one side = no hit.
        let heights = aabb
            .vertices()
            .map(|v| (sensor_from_origin * nalgebra::Point3::from(vector_to_na(v))).z);
        if heights.iter().all(|h| *h > 0.0) || heights.iter().all(|h| *h < 0.0) {
            continue;
        }
        let centre = sensor_from_origin * nalgebra::Point3::from(vector_to_na(aabb.center()));
        let radius = f64::from(aabb.half_extents().length());
        let radius_in_plane = (radius * radius - centre.z * centre.z).max(0.0).sqrt();
        let distance = centre.x.hypot(centre.y);
        if distance - radius_in_plane > max_range_m {
            continue;
        }
        let half_width_rad =
            (distance > radius_in_plane).then(|| (radius_in_plane / distance).asin() + 1e-6);
        out.push(Candidate {
            collider,
            centre_rad: centre.y.atan2(centre.x),
            half_width_rad,
        });
    }
    out
}

/// Finds the pole (baton) in a scan near where the application expects it (paper §6.1).
///
/// 1. Split the scan into clusters of consecutive hits whose neighbours are closer than
///    `cluster_gap_m` (a ray without return also splits).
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
/// let scan = sim::LaserScan {
///     stamp_secs: 0.0, sensor: "laser_a".into(), receiver: "youbot_a".into(),
///     angle_min_rad: -333.0 * step, angle_increment_rad: step, ranges_m: ranges,
/// };
/// let params = sim::PoleDetectionConfig {
///     search_radius_m: 0.5, cluster_gap_m: 0.05, width_tolerance_m: 0.015, min_points: 2,
/// };
/// let expected = nalgebra::Vector3::new(1.1, 0.05, 0.0);
/// let centre = sim::detect_pole(&scan, &expected, 0.03, &params).unwrap();
/// assert!((centre - nalgebra::Vector3::new(1.015, 0.0, 0.0)).norm() < 0.005);
/// ```
pub fn detect_pole(
    scan: &LaserScan,
    expected_in_sensor: &Vector3<f64>,
    diameter_m: f64,
    params: &PoleDetectionConfig,
) -> Option<Vector3<f64>> {
    let expected = Vector3::new(expected_in_sensor.x, expected_in_sensor.y, 0.0);
    let mut clusters: Vec<Vec<(usize, Vector3<f64>)>> = Vec::new();
    let mut current: Vec<(usize, Vector3<f64>)> = Vec::new();
    for (i, p) in scan.points_in_sensor() {
        let joins = current
            .last()
            .is_some_and(|(j, q)| *j + 1 == i && (p - q).norm() <= params.cluster_gap_m);
        if !joins && !current.is_empty() {
            clusters.push(std::mem::take(&mut current));
        }
        current.push((i, p));
    }
    if !current.is_empty() {
        clusters.push(current);
    }
    let radius = 0.5 * diameter_m;
    clusters
        .iter()
        .filter(|c| c.len() >= params.min_points)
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
            let bearing = mean.try_normalize(1e-12)?;
            let centre = mean + bearing * (std::f64::consts::FRAC_PI_4 * radius);
            Some(centre)
        })
        .min_by(|a, b| (a - expected).norm().total_cmp(&(b - expected).norm()))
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
}
