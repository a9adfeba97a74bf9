//! The laser scanner (ray casts against the colliders). The pole detection on its scans is the
//! application's ([`worldmodel::detect_pole`]).

use nalgebra::Vector3;
use rand::rngs::StdRng;
use rapier3d::prelude::{Collider, PhysicsWorld, Ray, RigidBodyHandle};
use worldmodel::Pose;

use super::channel::{Link, Schedule, gaussian, sensor_rng};
use crate::LaserConfig;
use crate::convert::{vector_from_na, vector_to_na};
use worldmodel::LaserScan;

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

#[cfg(test)]
#[allow(clippy::unwrap_used)] // tests may panic
mod tests {
    use super::*;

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
}
