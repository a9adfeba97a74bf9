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
    /// `(cos, sin)` of each ray's angle about the sensor z, computed once.
    directions: Vec<(f64, f64)>,
    schedule: Schedule,
    link: Link,
    rng: StdRng,
}

impl Laser {
    pub(crate) fn new(robot: usize, receiver: &str, c: &LaserConfig, seed: u64) -> Self {
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // validated: ≤ 100 000
        let rays = (c.fov_rad / c.step_rad + 1e-6).floor() as usize + 1;
        let angle_min_rad = -0.5 * c.fov_rad;
        let directions = (0..rays)
            .map(|i| {
                #[allow(clippy::cast_precision_loss)] // ≤ 100 000 rays
                let a = angle_min_rad + i as f64 * c.step_rad;
                (a.cos(), a.sin())
            })
            .collect();
        Self {
            robot,
            receiver: receiver.to_string(),
            sensor: c.sensor.clone(),
            angle_min_rad,
            step_rad: c.step_rad,
            rays,
            min_range_m: c.min_range_m,
            max_range_m: c.max_range_m,
            range_noise_m: c.range_noise_m,
            directions,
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
        // A sweep over the rays: the spans covering ray `i` (`active`, in the order of
        // `spans`, as a filter of `spans` would give them) change only where a span starts
        // or ends, so a ray costs the spans that cover it, and the rays no span covers
        // (most, in an open room) are skipped at once.
        let mut starts: Vec<usize> = (0..spans.len()).collect();
        starts.sort_by_key(|&k| spans[k].0);
        let mut next_start = 0;
        let mut active: Vec<usize> = Vec::with_capacity(spans.len());
        let mut i = 0;
        while i <= last {
            let mut added = false;
            while let Some(&k) = starts.get(next_start).filter(|&&k| spans[k].0 <= i) {
                active.push(k);
                next_start += 1;
                added = true;
            }
            if added {
                active.sort_unstable();
            }
            active.retain(|&k| i <= spans[k].1);
            if active.is_empty() {
                // No span covers the rays before the next start.
                match starts.get(next_start) {
                    Some(&k) => {
                        i = spans[k].0;
                        continue;
                    }
                    None => break,
                }
            }
            let Some(range) = ranges_m.get_mut(i) else {
                break;
            };
            i += 1;
            let (cos, sin) = self.directions.get(i - 1).copied().unwrap_or((1.0, 0.0));
            let dir = origin_from_sensor.rotation * Vector3::new(cos, sin, 0.0);
            let ray = Ray::new(origin, vector_from_na(&dir));
            let mut nearest: Option<f32> = None;
            for &k in &active {
                let collider = spans[k].2;
                let limit = nearest.unwrap_or(max_toi);
                if let Some(toi) = cast_ray(collider, &ray, limit) {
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
        let Some((from_rad, to_rad)) = c.interval_rad else {
            return [Some((0, self.rays.saturating_sub(1))), None, None];
        };
        [-1.0, 0.0, 1.0].map(|k: f64| {
            let lo = (from_rad + k * std::f64::consts::TAU - self.angle_min_rad) / self.step_rad;
            let hi = (to_rad + k * std::f64::consts::TAU - self.angle_min_rad) / self.step_rad;
            let (lo, hi) = (lo.ceil().max(0.0), hi.floor().min(last));
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // within [0, last]
            (lo <= hi).then_some((lo as usize, hi as usize))
        })
    }
}

/// Time of impact of `ray` on `collider` within `max_toi` (solid: 0 from inside).
///
/// A cylinder (the baton) is intersected in closed form: its side `x² + z² = r²` for
/// `|y| ≤ h` and its caps `y = ±h` for `x² + z² ≤ r²` in its local frame. That is the exact
/// answer parry's general support-map ray cast (GJK) approaches iteratively, at a small
/// fraction of its cost. Every other shape goes to parry.
fn cast_ray(collider: &Collider, ray: &Ray, max_toi: f32) -> Option<f32> {
    let Some(cylinder) = collider.shape().as_cylinder() else {
        return collider
            .shape()
            .cast_ray(collider.position(), ray, max_toi, true);
    };
    let local = ray.inverse_transform_by(collider.position());
    let (o, d) = (vector_to_na(local.origin), vector_to_na(local.dir));
    let (h, r) = (f64::from(cylinder.half_height), f64::from(cylinder.radius));
    let radial = |t: f64| {
        let (x, z) = (o.x + t * d.x, o.z + t * d.z);
        x * x + z * z
    };
    if radial(0.0) <= r * r && o.y.abs() <= h {
        return Some(0.0);
    }
    let mut nearest: Option<f64> = None;
    let mut consider = |t: f64| {
        if t >= 0.0 && nearest.is_none_or(|n| t < n) {
            nearest = Some(t);
        }
    };
    // The side, entered from outside: the smaller root of |o + t·d|² = r² in x, z.
    let a = d.x * d.x + d.z * d.z;
    if a > 0.0 {
        let b = o.x * d.x + o.z * d.z;
        let c = o.x * o.x + o.z * o.z - r * r;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if (o.y + t * d.y).abs() <= h {
                consider(t);
            }
        }
    }
    // The caps.
    if d.y != 0.0 {
        for cap in [-h, h] {
            let t = (cap - o.y) / d.y;
            if radial(t) <= r * r {
                consider(t);
            }
        }
    }
    #[allow(clippy::cast_possible_truncation)] // Rapier is f32.
    nearest.map(|t| t as f32).filter(|t| *t <= max_toi)
}

/// A collider some rays may hit, with the angles (about the sensor z) they lie in.
struct Candidate<'a> {
    collider: &'a Collider,
    /// `[from, to]` angles of the rays that may hit it, rad (`from ≤ to`, `to − from < 2π`);
    /// `None` = every angle (the sensor is inside its bounds).
    interval_rad: Option<(f64, f64)>,
}

/// Margin added on both sides of a candidate's angular interval, rad.
const INTERVAL_MARGIN_RAD: f64 = 1e-6;

/// `a` wrapped into `[−π, π)`.
fn wrap_rad(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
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
                interval_rad: None,
            });
            continue;
        }
        let aabb = collider.compute_aabb();
        // The box corners in the sensor frame.
        let corners = aabb
            .vertices()
            .map(|v| sensor_from_origin * nalgebra::Point3::from(vector_to_na(v)));
        // Heights above the scan plane: all on one side = no hit.
        if corners.iter().all(|c| c.z > 0.0) || corners.iter().all(|c| c.z < 0.0) {
            continue;
        }
        let centre = sensor_from_origin * nalgebra::Point3::from(vector_to_na(aabb.center()));
        let radius = f64::from(aabb.half_extents().length());
        let radius_in_plane = (radius * radius - centre.z * centre.z).max(0.0).sqrt();
        let distance = centre.x.hypot(centre.y);
        if distance - radius_in_plane > max_range_m {
            continue;
        }
        out.push(Candidate {
            collider,
            interval_rad: angular_interval(&corners, &centre),
        });
    }
    out
}

/// The angles about the sensor z of the rays that may hit a box, from its corners and centre
/// in the sensor frame; `None` when the sensor is inside the box's shadow on the scan plane.
///
/// A ray in the scan plane hits only points of the plane, and a point of the box in the plane
/// is its own projection onto the plane, which lies in the convex hull of the projected
/// corners. So the rays that can hit the box point into that hull: from outside it, within the
/// angles its corners span. If the corners span π or more around the direction of the centre
/// (inside the hull), the sensor may be inside the hull and every angle is kept.
fn angular_interval(
    corners: &[nalgebra::Point3<f64>; 8],
    centre: &nalgebra::Point3<f64>,
) -> Option<(f64, f64)> {
    let centre_rad = centre.y.atan2(centre.x);
    let (mut lo, mut hi) = (0.0_f64, 0.0_f64);
    for c in corners {
        let d = wrap_rad(c.y.atan2(c.x) - centre_rad);
        lo = lo.min(d);
        hi = hi.max(d);
    }
    (hi - lo < std::f64::consts::PI).then_some((
        centre_rad + lo - INTERVAL_MARGIN_RAD,
        centre_rad + hi + INTERVAL_MARGIN_RAD,
    ))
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
    // The hit points, and the clusters as index ranges into them (two allocations a scan).
    let points: Vec<(usize, Vector3<f64>)> = scan.points_in_sensor().collect();
    let mut clusters: Vec<std::ops::Range<usize>> = Vec::new();
    let mut start = 0;
    for k in 1..=points.len() {
        let joins = match (points.get(k - 1), points.get(k)) {
            (Some((j, q)), Some((i, p))) => *j + 1 == *i && (p - q).norm() <= params.cluster_gap_m,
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
    fn closed_form_cylinder_cast_agrees_with_parrys_gjk() {
        use rapier3d::prelude::{ColliderBuilder, Ray};
        // A 0.5 m cylinder of radius 0.015 m, axis tilted, like a baton in a gripper.
        let collider = ColliderBuilder::cylinder(0.25, 0.015)
            .translation(rapier3d::math::Vector::new(1.0, 0.2, 0.3))
            .rotation(rapier3d::math::Vector::new(0.4, 0.1, 0.2))
            .build();
        let (mut hits, mut misses) = (0, 0);
        for i in 0..400 {
            let a = -0.3 + 0.6 * f64::from(i) / 400.0;
            for (z, pitch) in [(0.1, 0.0), (0.3, 0.02), (0.55, -0.3), (0.0, 0.6)] {
                let dir = Vector3::new(a.cos(), a.sin(), pitch).normalize();
                let ray = Ray::new(
                    vector_from_na(&Vector3::new(0.0, 0.0, z)),
                    vector_from_na(&dir),
                );
                let exact = cast_ray(&collider, &ray, 5.6);
                let gjk = collider
                    .shape()
                    .cast_ray(collider.position(), &ray, 5.6, true);
                match (exact, gjk) {
                    (Some(e), Some(g)) => {
                        let on = |t: f32| {
                            let l = collider.position().inverse_transform_point(ray.point_at(t));
                            (l.x.hypot(l.z) - 0.015).abs().min((l.y.abs() - 0.25).abs())
                        };
                        // Both on the surface (GJK to its tolerance), the closed form closer.
                        assert!(on(e) < 1e-5 && on(e) <= on(g) + 1e-6, "ray {i}: {e} vs {g}");
                        assert!((e - g).abs() < 1e-3, "ray {i}: {e} vs {g}");
                        hits += 1;
                    }
                    (None, None) => misses += 1,
                    // Grazing rays may fall either way within GJK's tolerance.
                    (e, g) => {
                        let t = e.or(g).unwrap();
                        let p = ray.point_at(t);
                        let local = collider.position().inverse_transform_point(p);
                        let radial = local.x.hypot(local.z);
                        assert!(
                            (radial - 0.015).abs() < 1e-4 || (local.y.abs() - 0.25).abs() < 1e-4,
                            "ray {i}: {e:?} vs {g:?}"
                        );
                    }
                }
            }
        }
        assert!(hits > 20 && misses > 100, "hits {hits}, misses {misses}");
        // From inside (solid): time of impact 0.
        let inside = Ray::new(
            rapier3d::math::Vector::new(1.0, 0.2, 0.3),
            rapier3d::math::Vector::X,
        );
        assert_eq!(cast_ray(&collider, &inside, 5.6), Some(0.0));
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
}
