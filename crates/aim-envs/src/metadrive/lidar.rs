//! MetaDrive's 240-ray lidar (`component/sensors/lidar.py`, `distance_detector.py`), natively.
//!
//! Upstream casts `num_lasers` horizontal rays of `distance` metres at 1.2 m above the ground from
//! the ego's position (`vehicle.position`, the centre of its chassis box: there is no mount offset),
//! ray `i` at `heading + i * 2*pi/num_lasers` (anticlockwise; ray 0 ahead, 60 left, 120 behind,
//! 180 right for 240 rays). Each ray reports the hit fraction of the closest object it meets
//! (`distance / range`, 1 when nothing is within range). It sees vehicles (parked or moving) and
//! traffic objects (cones, warning triangles, barriers), never lane lines, sidewalks or the ego
//! itself; a ray whose start lies inside an object does not see that object (Bullet's ray test
//! ignores a convex shape that contains the ray's start). Upstream first masks out rays that cannot
//! reach any object near the ego (`_get_lidar_mask`); its mask is conservative, so it changes
//! nothing but the cost. No noise. Everything spans the rays' height, except a tall vehicle in its
//! first physics steps: vehicles are spawned with the bottom of their chassis at half their height
//! and drop, so the rays pass under an XL vehicle (2.8 m) at reset and after the first step
//! ([`Lidar::scan_where`], [`super::bullet::lidar_reaches_spawned_vehicle`]); it is still in the
//! broad-phase set.
//!
//! The "detected objects" that upstream returns beside the cloud points, from which
//! `get_surrounding_vehicles_info` picks the expert's 4 nearest vehicles, are not the objects hit
//! by rays: they are every object whose collision shape touches a broad-phase cylinder of radius
//! `distance` about the ego (`get_surrounding_objects`), occluded or not. [`Lidar::scan_detect`]
//! reproduces that set for vehicles ([`Detection`]), sorted by centre distance (upstream's sort
//! key), and also says which of them a ray actually hit.
//!
//! # Cost
//!
//! A scan works in the ego's frame with a table of ray directions, culls obstacles farther than
//! `range` plus their bounding radius, and tests each remaining obstacle only against the rays in
//! the angular interval its bounding circle subtends. That is exact (the brute-force
//! [`Lidar::scan_brute_force`] agrees, see the tests). Measured in release on this project's
//! 2-core machine: 1.0 us for a road-like scene of 18 obstacles (12 cones, a car with its warning
//! triangle, a barrier, 4 cars), 1.7 us for random scenes of 10 obstacles within 35 m plus 5
//! beyond range (77 ray tests a scan), against about 60 us for the brute force.
//!
//! # Agreement with the real simulator
//!
//! Checked ray by ray against the recorded trajectories of the PPO expert on seeds 1000 to 1009
//! (test `matches_recorded_lidar`, 1979 scans, 474,960 rays), with the map fixture's objects and
//! the traffic vehicles until they are triggered (moving traffic is not simulated there):
//! - scenes with all traffic parked (48,720 rays): every ray within 0.01 (0.5 m) of the recorded
//!   value, 99.98% within 2 cm;
//! - all scenes: 98.6% within 0.01; no ray reads farther than recorded (we never see an obstacle
//!   that was not there); the other 1.4% read nearer in the recording, the moving cars.
//! - recorded minus ours, per kind of obstacle hit: cones (4,424 rays) median -2.9 mm, 5th
//!   percentile -1.1 cm; warning triangles (4,968) median +0.3 mm, 5th to 95th percentile -1.1 to
//!   +0.8 cm; barriers (105) median -0.1 mm; parked vehicles (56) median -6 mm, all within 6.4 cm.
//!
//! Bullet reports a hit once the ray is within about 1 cm of a shape (its convex cast stops at a
//! squared distance of 1e-4), so recorded distances run 0 to 1 cm shorter than the exact ones
//! here, more at grazing incidence.

use super::geometry::{ray_box_local, ray_circle_rel, Obstacle, ObstacleId, Shape, Vec2};

/// Number of rays of MetaDrive's default lidar.
pub const NUM_RAYS: usize = 240;
/// Range of MetaDrive's default lidar, in metres.
pub const RANGE: f64 = 50.0;
/// Height of the rays above the ground, in metres (`Lidar.DEFAULT_HEIGHT`): every obstacle kind
/// spans it, which is why the scan can be planar.
pub const RAY_HEIGHT: f64 = 1.2;

/// A horizontal lidar: `num_rays` rays evenly spaced anticlockwise from the heading, `range`
/// metres long, cast from the ego's centre.
#[derive(Clone, Debug, PartialEq)]
pub struct Lidar {
    num_rays: usize,
    range: f64,
    /// Unit direction of each ray in the ego frame (x ahead, y left).
    dirs: Vec<Vec2>,
}

/// A vehicle in the lidar's broad-phase set (upstream's "detected objects"), as filled by
/// [`Lidar::scan_detect`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// Index of the vehicle in the obstacle slice that was scanned.
    pub index: usize,
    /// Its identifier.
    pub id: ObstacleId,
    /// Distance between the ego's centre and the vehicle's centre, metres (the sort key).
    pub center_distance: f64,
    /// Distance of the nearest ray hit that landed on this vehicle (it was the closest object
    /// along that ray), metres; `None` when no ray reached it (occluded, or between rays).
    pub ray_distance: Option<f64>,
}

/// An obstacle prepared for one scan: its footprint in the ego frame.
#[derive(Clone, Copy)]
struct Local {
    /// Centre relative to the ego, in the ego frame.
    m: Vec2,
    /// Distance to the centre.
    dist: f64,
    /// Bounding radius.
    radius: f64,
    geom: LocalGeom,
}

#[derive(Clone, Copy)]
enum LocalGeom {
    Circle {
        r: f64,
    },
    /// A box: its axis (cos, sin) in the ego frame, the ray origin in its frame, half extents.
    Box {
        cu: f64,
        su: f64,
        ox: f64,
        oy: f64,
        hl: f64,
        hw: f64,
    },
}

impl Default for Lidar {
    fn default() -> Self {
        Lidar::metadrive()
    }
}

impl Lidar {
    /// A lidar of `num_rays` rays (at least 1) and `range` metres (positive).
    ///
    /// # Panics
    /// If `num_rays == 0` or `range` is not positive and finite.
    pub fn new(num_rays: usize, range: f64) -> Self {
        assert!(num_rays > 0, "a lidar needs at least one ray");
        assert!(
            range > 0.0 && range.is_finite(),
            "lidar range must be positive"
        );
        let step = std::f64::consts::TAU / num_rays as f64;
        // Same angles as upstream: np.arange(0, n) * (2*pi/n).
        let dirs = (0..num_rays)
            .map(|i| Vec2::from_angle(i as f64 * step))
            .collect();
        Lidar {
            num_rays,
            range,
            dirs,
        }
    }

    /// MetaDrive's lidar: 240 rays of 50 m.
    pub fn metadrive() -> Self {
        Lidar::new(NUM_RAYS, RANGE)
    }

    /// Number of rays.
    pub fn num_rays(&self) -> usize {
        self.num_rays
    }

    /// Range in metres.
    pub fn range(&self) -> f64 {
        self.range
    }

    /// Angle between neighbouring rays, radians.
    pub fn ray_spacing(&self) -> f64 {
        std::f64::consts::TAU / self.num_rays as f64
    }

    /// Angle of ray `i` relative to the heading, radians anticlockwise.
    pub fn ray_angle(&self, i: usize) -> f64 {
        i as f64 * self.ray_spacing()
    }

    /// Scans from `origin` (the ego's centre, world frame) with the ego's `heading` and writes, for
    /// each ray, the distance to the closest obstacle hit divided by the range (1.0 when nothing is
    /// within range) into `out`. The obstacle whose id is `exclude` (the ego) is ignored.
    ///
    /// # Panics
    /// If `out.len() != self.num_rays()`.
    pub fn scan(
        &self,
        origin: Vec2,
        heading: f64,
        obstacles: &[Obstacle],
        exclude: Option<ObstacleId>,
        out: &mut [f32],
    ) {
        self.scan_where(origin, heading, obstacles, exclude, out, |_| true);
    }

    /// [`Lidar::scan`] against only the obstacles for which `in_ray_plane` holds (the others
    /// stand clear of the rays' height: a tall vehicle still dropping to the ground after its
    /// spawn).
    pub fn scan_where(
        &self,
        origin: Vec2,
        heading: f64,
        obstacles: &[Obstacle],
        exclude: Option<ObstacleId>,
        out: &mut [f32],
        in_ray_plane: impl Fn(&Obstacle) -> bool,
    ) {
        assert_eq!(out.len(), self.num_rays, "one output value per ray");
        out.fill(1.0);
        let (s, c) = heading.sin_cos();
        let inv_range = 1.0 / self.range;
        for ob in obstacles {
            if Some(ob.id) == exclude || !in_ray_plane(ob) {
                continue;
            }
            if let Some(local) = self.prepare(origin, c, s, ob) {
                self.for_each_hit(&local, |i, t| {
                    let v = (t * inv_range) as f32;
                    if v < out[i] {
                        out[i] = v;
                    }
                });
            }
        }
    }

    /// [`Lidar::scan`], and also lists in `detected` (cleared first) every vehicle whose footprint
    /// comes within the range of `origin` (upstream's broad-phase set), nearest centre first,
    /// with the distance at which rays hit it if any did.
    ///
    /// # Panics
    /// If `out.len() != self.num_rays()`.
    pub fn scan_detect(
        &self,
        origin: Vec2,
        heading: f64,
        obstacles: &[Obstacle],
        exclude: Option<ObstacleId>,
        out: &mut [f32],
        detected: &mut Vec<Detection>,
    ) {
        self.scan_detect_where(origin, heading, obstacles, exclude, out, detected, |_| true);
    }

    /// [`Lidar::scan_detect`] whose rays see only the obstacles for which `in_ray_plane` holds
    /// ([`Lidar::scan_where`]); the broad-phase set holds every vehicle in range (upstream's
    /// detector cylinder is 5 m tall).
    #[allow(clippy::too_many_arguments)]
    pub fn scan_detect_where(
        &self,
        origin: Vec2,
        heading: f64,
        obstacles: &[Obstacle],
        exclude: Option<ObstacleId>,
        out: &mut [f32],
        detected: &mut Vec<Detection>,
        in_ray_plane: impl Fn(&Obstacle) -> bool,
    ) {
        self.scan_where(origin, heading, obstacles, exclude, out, &in_ray_plane);
        detected.clear();
        let (s, c) = heading.sin_cos();
        let inv_range = 1.0 / self.range;
        for (index, ob) in obstacles.iter().enumerate() {
            if Some(ob.id) == exclude || !ob.kind.is_vehicle() {
                continue;
            }
            let center_distance = (ob.center() - origin).norm();
            if center_distance - ob.shape.bounding_radius() >= self.range
                || ob.shape.distance_to_point(origin) >= self.range
            {
                continue;
            }
            let mut ray_distance: Option<f64> = None;
            if !in_ray_plane(ob) {
                // not hit by any ray, still in the broad phase
            } else if let Some(local) = self.prepare(origin, c, s, ob) {
                self.for_each_hit(&local, |i, t| {
                    // This vehicle is the closest object along ray i when its hit is the recorded
                    // value (ties at the same f32 distance are vanishingly rare).
                    if (t * inv_range) as f32 == out[i] && ray_distance.is_none_or(|d| t < d) {
                        ray_distance = Some(t);
                    }
                });
            }
            detected.push(Detection {
                index,
                id: ob.id,
                center_distance,
                ray_distance,
            });
        }
        detected.sort_by(|a, b| a.center_distance.total_cmp(&b.center_distance));
    }

    /// Reference implementation: every ray against every obstacle, in the world frame. Same
    /// contract as [`Lidar::scan`]; slow, for tests.
    pub fn scan_brute_force(
        &self,
        origin: Vec2,
        heading: f64,
        obstacles: &[Obstacle],
        exclude: Option<ObstacleId>,
        out: &mut [f32],
    ) {
        assert_eq!(out.len(), self.num_rays, "one output value per ray");
        for (i, o) in out.iter_mut().enumerate() {
            let dir = Vec2::from_angle(heading + self.ray_angle(i));
            let mut best = self.range;
            for ob in obstacles {
                if Some(ob.id) == exclude {
                    continue;
                }
                if let Some(t) = ob.lidar_shape().ray_hit(origin, dir) {
                    if t < best {
                        best = t;
                    }
                }
            }
            *o = (best / self.range) as f32;
        }
    }

    /// The obstacle's lidar footprint in the ego frame, or `None` when no ray can reach it.
    #[inline]
    fn prepare(&self, origin: Vec2, c: f64, s: f64, ob: &Obstacle) -> Option<Local> {
        let shape = ob.lidar_shape();
        let w = shape.center() - origin;
        let radius = shape.bounding_radius();
        let reach = self.range + radius;
        let dist_sq = w.norm_sq();
        if dist_sq > reach * reach {
            return None;
        }
        // World -> ego frame: rotate by -heading.
        let m = Vec2::new(c * w.x + s * w.y, -s * w.x + c * w.y);
        let geom = match shape {
            Shape::Circle(ci) => LocalGeom::Circle { r: ci.radius },
            Shape::Box(b) => {
                let (sb, cb) = b.heading.sin_cos();
                // The box axis relative to the ego heading.
                let cu = cb * c + sb * s;
                let su = sb * c - cb * s;
                // Ray origin (the ego, at -m from the box centre) in the box frame.
                let ox = -(m.x * cu + m.y * su);
                let oy = -(-m.x * su + m.y * cu);
                LocalGeom::Box {
                    cu,
                    su,
                    ox,
                    oy,
                    hl: 0.5 * b.length,
                    hw: 0.5 * b.width,
                }
            }
        };
        Some(Local {
            m,
            dist: dist_sq.sqrt(),
            radius,
            geom,
        })
    }

    /// The rays `lo..=hi` (indices modulo the number of rays) that can reach the prepared
    /// obstacle: those within the angle its bounding circle subtends, or all of them when the ray
    /// origin lies inside that circle.
    #[inline]
    fn ray_interval(&self, l: &Local) -> (i64, i64) {
        let n = self.num_rays as i64;
        if l.dist <= l.radius {
            return (0, n - 1);
        }
        let step = self.ray_spacing();
        let phi = l.m.y.atan2(l.m.x);
        let span = (l.radius / l.dist).asin();
        // Slack so that rounding never drops a ray; extra rays are tested exactly anyway.
        let lo = ((phi - span) / step - 1e-6).ceil() as i64;
        let hi = ((phi + span) / step + 1e-6).floor() as i64;
        if hi - lo + 1 >= n {
            (0, n - 1)
        } else {
            (lo, hi)
        }
    }

    /// Calls `f(ray, distance)` for every ray that hits the prepared obstacle within range.
    #[inline]
    fn for_each_hit(&self, l: &Local, mut f: impl FnMut(usize, f64)) {
        let n = self.num_rays as i64;
        let (lo, hi) = self.ray_interval(l);
        let range = self.range;
        for k in lo..=hi {
            let i = k.rem_euclid(n) as usize;
            let d = self.dirs[i];
            let t = match l.geom {
                LocalGeom::Circle { r } => ray_circle_rel(l.m.x, l.m.y, d.x, d.y, r),
                LocalGeom::Box {
                    cu,
                    su,
                    ox,
                    oy,
                    hl,
                    hw,
                } => {
                    let dx = d.x * cu + d.y * su;
                    let dy = -d.x * su + d.y * cu;
                    ray_box_local(ox, oy, dx, dy, hl, hw)
                }
            };
            if let Some(t) = t {
                if t <= range {
                    f(i, t);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metadrive::geometry::{ObstacleKind, VehicleClass};
    use std::f64::consts::PI;

    /// SplitMix64, for reproducible random scenes.
    struct Rng(u64);
    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
        }
    }

    fn random_obstacle(rng: &mut Rng, id: ObstacleId, spread: f64) -> Obstacle {
        let c = Vec2::new(rng.uniform(-spread, spread), rng.uniform(-spread, spread));
        let h = rng.uniform(-PI, PI);
        match rng.next_u64() % 7 {
            0 => Obstacle::cone(id, c),
            1 => Obstacle::warning(id, c),
            2 => Obstacle::barrier(id, c, h),
            3 => Obstacle::vehicle(id, VehicleClass::S, c, h),
            4 => Obstacle::vehicle(id, VehicleClass::M, c, h),
            5 => Obstacle::vehicle(id, VehicleClass::L, c, h),
            _ => Obstacle::vehicle(id, VehicleClass::XL, c, h),
        }
    }

    #[test]
    fn ray_layout() {
        let l = Lidar::metadrive();
        assert_eq!(l.num_rays(), 240);
        assert!((l.ray_angle(60) - PI / 2.0).abs() < 1e-12);
        assert!((l.ray_angle(120) - PI).abs() < 1e-12);
        assert!((l.ray_angle(180) - 1.5 * PI).abs() < 1e-12);
        assert!((l.ray_spacing().to_degrees() - 1.5).abs() < 1e-12);
        // Ray 0 ahead, 60 left, 120 behind, 180 right, with the ego heading north.
        let h = PI / 2.0;
        let o = Vec2::new(3.0, -4.0);
        let mut out = [0f32; NUM_RAYS];
        for (ray, offset) in [
            (0, Vec2::new(0.0, 10.0)),
            (60, Vec2::new(-10.0, 0.0)),
            (120, Vec2::new(0.0, -10.0)),
            (180, Vec2::new(10.0, 0.0)),
        ] {
            let cone = Obstacle::cone(1, o + offset);
            l.scan(o, h, &[cone], None, &mut out);
            let hits: Vec<usize> = (0..NUM_RAYS).filter(|&i| out[i] < 1.0).collect();
            assert_eq!(hits, vec![ray], "cone at {offset:?}");
        }
    }

    #[test]
    fn measured_figures() {
        let l = Lidar::metadrive();
        let mut out = [0f32; NUM_RAYS];
        let ego = Obstacle::vehicle(0, VehicleClass::Default, Vec2::new(5.0, 0.0), 0.0);
        // A cone 10 m ahead reads 9.80 m.
        let obs = [ego, Obstacle::cone(1, Vec2::new(15.0, 0.0))];
        l.scan(Vec2::new(5.0, 0.0), 0.0, &obs, Some(0), &mut out);
        assert!(
            (out[0] as f64 * 50.0 - 9.80).abs() < 1e-4,
            "{}",
            out[0] * 50.0
        );
        // A vehicle 15 m ahead reads 15 - L/2, for every class, at any heading of the ego.
        for class in [
            VehicleClass::S,
            VehicleClass::M,
            VehicleClass::L,
            VehicleClass::XL,
        ] {
            for h in [0.0, 0.7, -2.0] {
                let o = Vec2::new(-3.0, 8.0);
                let obs = [Obstacle::vehicle(
                    7,
                    class,
                    o + Vec2::from_angle(h) * 15.0,
                    h,
                )];
                l.scan(o, h, &obs, None, &mut out);
                let want = 15.0 - class.length() / 2.0;
                assert!(
                    (out[0] as f64 * 50.0 - want).abs() < 1e-4,
                    "{class:?} {}",
                    out[0] * 50.0
                );
                // Behind: the same vehicle at 15 m behind reads 15 - L/2 on ray 120.
                let obs = [Obstacle::vehicle(
                    7,
                    class,
                    o - Vec2::from_angle(h) * 15.0,
                    h,
                )];
                l.scan(o, h, &obs, None, &mut out);
                assert!((out[120] as f64 * 50.0 - want).abs() < 1e-4);
            }
        }
        // Nothing: all ones. The ego alone is never seen.
        l.scan(Vec2::new(5.0, 0.0), 0.0, &[ego], Some(0), &mut out);
        assert!(out.iter().all(|&v| v == 1.0));
        // Out of range, and just in range.
        let far = [Obstacle::cone(1, Vec2::new(50.3, 0.0))];
        l.scan(Vec2::ZERO, 0.0, &far, None, &mut out);
        assert!(out.iter().all(|&v| v == 1.0));
        let near = [Obstacle::cone(1, Vec2::new(50.1, 0.0))];
        l.scan(Vec2::ZERO, 0.0, &near, None, &mut out);
        assert!((out[0] - (49.9 / 50.0) as f32).abs() < 1e-7);
    }

    #[test]
    fn occlusion_and_inside() {
        let l = Lidar::metadrive();
        let mut out = [0f32; NUM_RAYS];
        // A cone behind a barrier is hidden on the rays the barrier covers.
        let obs = [
            Obstacle::cone(1, Vec2::new(20.0, 0.0)),
            Obstacle::barrier(2, Vec2::new(10.0, 0.0), 0.0),
        ];
        l.scan(Vec2::ZERO, 0.0, &obs, None, &mut out);
        assert!((out[0] as f64 * 50.0 - 9.85).abs() < 1e-4);
        // Origin inside the barrier: the barrier is not seen, the cone behind it is.
        l.scan(Vec2::new(10.0, 0.0), 0.0, &obs, None, &mut out);
        let hit: Vec<usize> = (0..NUM_RAYS).filter(|&i| out[i] < 1.0).collect();
        assert_eq!(hit, vec![0]);
        assert!((out[0] as f64 * 50.0 - 9.8).abs() < 1e-4);
        // Origin inside a cone (the ego driving through one): nothing is seen.
        let cone = [Obstacle::cone(1, Vec2::new(0.1, 0.0))];
        l.scan(Vec2::ZERO, 0.0, &cone, None, &mut out);
        assert!(out.iter().all(|&v| v == 1.0));
    }

    #[test]
    fn fast_scan_equals_brute_force_on_random_scenes() {
        let l = Lidar::metadrive();
        let mut rng = Rng(0x5EED);
        let (mut fast, mut slow) = ([0f32; NUM_RAYS], [0f32; NUM_RAYS]);
        let mut hits = 0usize;
        for scene in 0..2000 {
            // Dense near scenes and sparse far ones, some obstacles around the origin itself.
            let spread = if scene % 2 == 0 { 15.0 } else { 70.0 };
            let n = 1 + (rng.next_u64() % 20) as usize;
            let obs: Vec<Obstacle> = (0..n)
                .map(|k| random_obstacle(&mut rng, k as u32, spread))
                .collect();
            let origin = Vec2::new(rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0));
            let heading = rng.uniform(-4.0, 4.0);
            let exclude = if scene % 3 == 0 { Some(0) } else { None };
            l.scan(origin, heading, &obs, exclude, &mut fast);
            l.scan_brute_force(origin, heading, &obs, exclude, &mut slow);
            for i in 0..NUM_RAYS {
                assert_eq!(
                    fast[i] < 1.0,
                    slow[i] < 1.0,
                    "scene {scene} ray {i}: {} vs {}",
                    fast[i],
                    slow[i]
                );
                assert!(
                    (fast[i] - slow[i]).abs() <= 2e-6,
                    "scene {scene} ray {i}: {} vs {}",
                    fast[i],
                    slow[i]
                );
                hits += (fast[i] < 1.0) as usize;
            }
        }
        assert!(hits > 50_000, "the scenes exercise hits: {hits}");
    }

    #[test]
    fn detections_are_the_broad_phase_vehicles_nearest_first() {
        let l = Lidar::metadrive();
        let mut out = [0f32; NUM_RAYS];
        let mut det = Vec::new();
        let o = Vec2::ZERO;
        let obs = [
            Obstacle::vehicle(0, VehicleClass::Default, o, 0.0), // the ego
            Obstacle::vehicle(1, VehicleClass::M, Vec2::new(30.0, 0.0), 0.0), // hidden behind 2
            Obstacle::vehicle(2, VehicleClass::S, Vec2::new(10.0, 0.0), 0.0),
            Obstacle::cone(3, Vec2::new(5.0, 3.0)), // not a vehicle
            Obstacle::vehicle(4, VehicleClass::XL, Vec2::new(0.0, 52.0), PI / 2.0), // body within 50 m
            Obstacle::vehicle(5, VehicleClass::L, Vec2::new(0.0, -53.1), PI / 2.0), // body beyond 50 m
        ];
        l.scan_detect(o, 0.0, &obs, Some(0), &mut out, &mut det);
        let ids: Vec<u32> = det.iter().map(|d| d.id).collect();
        assert_eq!(ids, vec![2, 1, 4]);
        assert!((det[0].ray_distance.unwrap() - (10.0 - 2.15)).abs() < 1e-9);
        assert_eq!(det[1].ray_distance, None, "occluded");
        assert!((det[2].ray_distance.unwrap() - (52.0 - 5.74 / 2.0)).abs() < 1e-9);
        assert_eq!(det[1].index, 1);
        let mut plain = [0f32; NUM_RAYS];
        l.scan(o, 0.0, &obs, Some(0), &mut plain);
        assert_eq!(out, plain);
        // A vehicle whose only part within 50 m is a corner between rays 0 and 1 is detected,
        // with no ray distance.
        let bearing = 0.75f64.to_radians();
        let (hl, hw) = (
            VehicleClass::XL.length() / 2.0,
            VehicleClass::XL.width() / 2.0,
        );
        let h = bearing - (hw / hl).atan();
        let corner = Vec2::from_angle(bearing) * 49.95;
        let centre = corner + Vec2::new(hl, hw).rotate(h);
        let thin = [Obstacle::vehicle(9, VehicleClass::XL, centre, h)];
        l.scan_detect(o, 0.0, &thin, None, &mut out, &mut det);
        assert_eq!(det.len(), 1);
        assert_eq!(det[0].ray_distance, None);
    }

    /// Cost of one scan: about ten obstacles within 50 m (and a few beyond), MetaDrive's lidar.
    #[test]
    fn scan_cost() {
        let l = Lidar::metadrive();
        let mut rng = Rng(42);
        let scenes: Vec<Vec<Obstacle>> = (0..64)
            .map(|_| {
                let mut v: Vec<Obstacle> = (0..10)
                    .map(|k| random_obstacle(&mut rng, k + 1, 35.0))
                    .collect();
                v.extend((0..5).map(|k| random_obstacle(&mut rng, k + 20, 150.0)));
                v.push(Obstacle::vehicle(0, VehicleClass::Default, Vec2::ZERO, 0.3));
                v
            })
            .collect();
        let mut out = [0f32; NUM_RAYS];
        let reps = if cfg!(debug_assertions) { 200 } else { 20_000 };
        let t0 = std::time::Instant::now();
        let mut acc = 0f32;
        for r in 0..reps {
            l.scan(
                Vec2::ZERO,
                0.3 + r as f64 * 1e-4,
                &scenes[r % scenes.len()],
                Some(0),
                &mut out,
            );
            acc += out[r % NUM_RAYS];
        }
        let fast = t0.elapsed().as_secs_f64() / reps as f64;
        let t0 = std::time::Instant::now();
        for r in 0..reps / 20 {
            l.scan_brute_force(
                Vec2::ZERO,
                0.3,
                &scenes[r % scenes.len()],
                Some(0),
                &mut out,
            );
            acc += out[r % NUM_RAYS];
        }
        let slow = t0.elapsed().as_secs_f64() / (reps / 20) as f64;
        let tests: usize = scenes
            .iter()
            .map(|sc| {
                sc.iter()
                    .filter(|o| o.id != 0)
                    .filter_map(|o| l.prepare(Vec2::ZERO, 0.3f64.cos(), 0.3f64.sin(), o))
                    .map(|p| {
                        let (lo, hi) = l.ray_interval(&p);
                        (hi - lo + 1) as usize
                    })
                    .sum::<usize>()
            })
            .sum();
        println!(
            "lidar scan, random scenes (10 obstacles within 35 m, 5 beyond range): {:.2} us fast \
             ({:.0} ray tests a scan), {:.1} us brute force (checksum {acc})",
            fast * 1e6,
            tests as f64 / scenes.len() as f64,
            slow * 1e6
        );
        // A MetaDrive-like scene: a wedge of 12 cones 25 m ahead, a broken-down car with its
        // warning triangle, a barrier, 3 traffic cars, the ego.
        let mut road: Vec<Obstacle> = (0..12)
            .map(|k| {
                Obstacle::cone(
                    k + 1,
                    Vec2::new(20.0 + 2.0 * k as f64, 7.0 - 0.3 * k.min(11 - k) as f64),
                )
            })
            .collect();
        road.push(Obstacle::vehicle(
            20,
            VehicleClass::M,
            Vec2::new(40.0, 3.5),
            0.0,
        ));
        road.push(Obstacle::warning(21, Vec2::new(30.0, 3.5)));
        road.push(Obstacle::barrier(22, Vec2::new(45.0, 0.0), 0.0));
        road.push(Obstacle::vehicle(
            23,
            VehicleClass::S,
            Vec2::new(12.0, 0.0),
            0.0,
        ));
        road.push(Obstacle::vehicle(
            24,
            VehicleClass::L,
            Vec2::new(-15.0, 3.5),
            0.0,
        ));
        road.push(Obstacle::vehicle(
            25,
            VehicleClass::XL,
            Vec2::new(60.0, 7.0),
            0.0,
        ));
        road.push(Obstacle::vehicle(0, VehicleClass::Default, Vec2::ZERO, 0.0));
        let t0 = std::time::Instant::now();
        for r in 0..reps {
            l.scan(
                Vec2::new(r as f64 * 1e-5, 0.0),
                0.01,
                &road,
                Some(0),
                &mut out,
            );
            acc += out[r % NUM_RAYS];
        }
        let road_t = t0.elapsed().as_secs_f64() / reps as f64;
        println!(
            "lidar scan, road scene (18 obstacles): {:.2} us (checksum {acc})",
            road_t * 1e6
        );
        if !cfg!(debug_assertions) {
            assert!(
                fast < 10e-6,
                "a scan must cost well under 10 us, took {:.2} us",
                fast * 1e6
            );
        }
    }

    // ---------------------------------------------------------------------------------------
    // Oracle: the real simulator's lidar readings along the PPO expert's recorded trajectories.
    // ---------------------------------------------------------------------------------------

    use serde_json::Value;

    fn fixture(name: &str) -> String {
        let p = format!(
            "{}/../../fixtures/metadrive/{name}",
            env!("CARGO_MANIFEST_DIR")
        );
        std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("read {p}: {e}"))
    }

    fn xy(v: &Value) -> Vec2 {
        Vec2::new(v[0].as_f64().expect("x"), v[1].as_f64().expect("y"))
    }

    /// Whether `p` lies on the surface of a lane of the map fixture (straight or circular).
    fn on_lane(p: Vec2, lane: &Value) -> bool {
        let half_w = lane["width"].as_f64().expect("width") / 2.0;
        if lane["kind"] == "circular" {
            let c = xy(&lane["center"]);
            let r = (p - c).norm();
            if (r - lane["radius"].as_f64().expect("radius")).abs() > half_w {
                return false;
            }
            let phase = (p - c).angle();
            let start = lane["start_phase"].as_f64().expect("start_phase");
            let angle = lane["angle"].as_f64().expect("angle");
            let d = if lane["clockwise"].as_bool().expect("clockwise") {
                start - phase
            } else {
                phase - start
            };
            let d = d.rem_euclid(2.0 * PI);
            let d = if d > PI + angle / 2.0 {
                d - 2.0 * PI
            } else {
                d
            };
            (0.0..=angle).contains(&d)
        } else {
            let (s, e) = (xy(&lane["start"]), xy(&lane["end"]));
            let len = (e - s).norm();
            let u = (e - s) * (1.0 / len);
            let r = p - s;
            let lon = r.dot(u);
            (0.0..=len).contains(&lon) && r.cross(u).abs() <= half_w
        }
    }

    #[derive(Default, Debug)]
    struct Tally {
        rays: usize,
        /// Rays of scenes whose traffic was all parked.
        parked_rays: usize,
        within_001: usize,
        within_2cm: usize,
        parked_within_001: usize,
        parked_within_2cm: usize,
        /// Recorded nearer than ours by more than 0.01 while some traffic was moving.
        nearer_moving: usize,
        /// Recorded nearer than ours by more than 0.01 with all traffic parked.
        nearer_parked: usize,
        /// Recorded farther than ours by more than 0.01 (something we see that was not there).
        farther: usize,
        hits_recorded: usize,
    }

    /// Builds each seed's obstacles from the map fixture (accident objects, and the traffic
    /// vehicles until the ego reaches their trigger road, when they start to drive), scans from
    /// the recorded ego pose of the reset observation and every recorded step, and compares the
    /// 240 rays with the recorded observation entries 19..259.
    #[test]
    fn matches_recorded_lidar() {
        let maps: Value =
            serde_json::from_str(&fixture("safe_maps_seed1000-1049.json")).expect("maps json");
        let l = Lidar::metadrive();
        let mut out = [0f32; NUM_RAYS];
        let mut tally = Tally::default();
        let mut per_kind: std::collections::BTreeMap<&str, Vec<f64>> = Default::default();
        let mut worst: Vec<(f32, u64, i64, usize, f32, f32)> = Vec::new();
        for line in fixture("ppo_expert_traj_seed1000-1009.jsonl").lines() {
            let traj: Value = serde_json::from_str(line).expect("trajectory json");
            let seed = traj["seed"].as_u64().expect("seed");
            let map = &maps[seed.to_string()];
            let lanes = map["lanes"].as_array().expect("lanes");
            let mut statics = Vec::new();
            let mut next_id = 1u32;
            for o in map["objects"].as_array().expect("objects") {
                let cls = o["cls"].as_str().expect("cls");
                let ob = Obstacle::from_upstream(
                    next_id,
                    cls,
                    xy(&o["position"]),
                    o["heading"].as_f64().expect("heading"),
                )
                .unwrap_or_else(|| panic!("unknown class {cls}"));
                statics.push(ob);
                next_id += 1;
            }
            let mut groups: Vec<((String, String), Vec<Obstacle>)> = Vec::new();
            for g in map["traffic"].as_array().expect("traffic") {
                let road = (
                    g["trigger_road"][0].as_str().expect("road").to_string(),
                    g["trigger_road"][1].as_str().expect("road").to_string(),
                );
                let mut vs = Vec::new();
                for v in g["vehicles"].as_array().expect("vehicles") {
                    let cls = v["cls"].as_str().expect("cls");
                    vs.push(
                        Obstacle::from_upstream(
                            next_id,
                            cls,
                            xy(&v["position"]),
                            v["heading"].as_f64().expect("h"),
                        )
                        .unwrap_or_else(|| panic!("unknown class {cls}")),
                    );
                    next_id += 1;
                }
                groups.push((road, vs));
            }
            let steps = traj["steps"].as_array().expect("steps");
            // First step whose ego pose lies on each group's trigger road. Upstream triggers in
            // the next step's before_step, so the observation of that step still sees them parked.
            let mut first: Vec<Option<i64>> = vec![None; groups.len()];
            for st in steps {
                let p = xy(&st["ego"]["position"]);
                let t = st["t"].as_i64().expect("t");
                for (gi, (road, _)) in groups.iter().enumerate() {
                    if first[gi].is_none()
                        && lanes.iter().any(|ln| {
                            ln["index"][0] == road.0.as_str()
                                && ln["index"][1] == road.1.as_str()
                                && on_lane(p, ln)
                        })
                    {
                        first[gi] = Some(t);
                    }
                }
            }
            let mut poses = vec![(-1i64, &traj["ego"], &traj["reset_obs"])];
            poses.extend(
                steps
                    .iter()
                    .map(|st| (st["t"].as_i64().expect("t"), &st["ego"], &st["obs"])),
            );
            for (t, ego, obs) in poses {
                let mut scene = statics.clone();
                let mut moving = false;
                for (gi, (_, vs)) in groups.iter().enumerate() {
                    if first[gi].is_none_or(|f| t <= f) {
                        scene.extend_from_slice(vs);
                    } else {
                        moving = true;
                    }
                }
                let origin = xy(&ego["position"]);
                let heading = ego["heading"].as_f64().expect("heading");
                l.scan(origin, heading, &scene, None, &mut out);
                let rec = obs.as_array().expect("obs");
                assert_eq!(rec.len(), 259);
                for i in 0..NUM_RAYS {
                    let r = rec[19 + i].as_f64().expect("ray") as f32;
                    let d = r - out[i];
                    tally.rays += 1;
                    tally.hits_recorded += (r < 1.0) as usize;
                    let ok = d.abs() <= 0.01;
                    let tight = d.abs() * 50.0 <= 0.02;
                    tally.within_001 += ok as usize;
                    tally.within_2cm += tight as usize;
                    if !moving {
                        tally.parked_rays += 1;
                        tally.parked_within_001 += ok as usize;
                        tally.parked_within_2cm += tight as usize;
                    }
                    if ok && out[i] < 1.0 {
                        // Which obstacle our ray hit first, for the per-kind error figures.
                        let dir = Vec2::from_angle(heading + l.ray_angle(i));
                        let owner = scene
                            .iter()
                            .filter_map(|o| {
                                o.lidar_shape().ray_hit(origin, dir).map(|t| (t, o.kind))
                            })
                            .min_by(|a, b| a.0.total_cmp(&b.0));
                        if let Some((_, kind)) = owner {
                            let key = match kind {
                                ObstacleKind::Vehicle(_) => "vehicle",
                                ObstacleKind::TrafficCone => "cone",
                                ObstacleKind::TrafficWarning => "warning",
                                ObstacleKind::TrafficBarrier => "barrier",
                            };
                            per_kind.entry(key).or_default().push(d as f64 * 50.0);
                        }
                    }
                    if !ok {
                        if d > 0.0 {
                            tally.farther += 1;
                        } else if moving {
                            tally.nearer_moving += 1;
                        } else {
                            tally.nearer_parked += 1;
                        }
                        if !(d < 0.0 && moving) {
                            worst.push((d.abs(), seed, t, i, r * 50.0, out[i] * 50.0));
                        }
                    }
                }
            }
        }
        println!("{tally:#?}");
        for (kind, errs) in per_kind.iter_mut() {
            errs.sort_by(|a, b| a.total_cmp(b));
            let q = |p: f64| errs[((errs.len() - 1) as f64 * p).round() as usize];
            println!(
                "lidar oracle, {kind}: {} rays, recorded - ours (m): min {:.4} p5 {:.4} median {:.4} p95 {:.4} max {:.4}",
                errs.len(),
                q(0.0),
                q(0.05),
                q(0.5),
                q(0.95),
                q(1.0)
            );
        }
        worst.sort_by(|a, b| b.0.total_cmp(&a.0));
        for w in worst.iter().take(20) {
            println!(
                "seed {} t {} ray {}: recorded {:.3} m, ours {:.3} m",
                w.1, w.2, w.3, w.4, w.5
            );
        }
        assert_eq!(tally.rays, 10 * 240 + 240 * 1969);
        // With all traffic parked, the scene is fully known: every ray agrees within 0.01.
        assert_eq!(tally.parked_within_001, tally.parked_rays, "{tally:?}");
        assert!(
            tally.parked_within_2cm as f64 >= 0.99 * tally.parked_rays as f64,
            "{tally:?}"
        );
        // With traffic moving, we never see an obstacle that was not there; recorded hits
        // nearer than ours are the moving cars, which this test does not simulate.
        assert_eq!(tally.farther, 0, "{tally:?}");
        assert!(
            tally.within_001 as f64 >= 0.98 * tally.rays as f64,
            "{tally:?}"
        );
    }
}
