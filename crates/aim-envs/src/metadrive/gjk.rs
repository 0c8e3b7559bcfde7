//! Bullet 2.84's convex-convex contact query, the one `contactTest` runs between the ego's
//! chassis box and a cone or warning triangle (`btConvexConvexAlgorithm` ->
//! `btGjkPairDetector::getClosestPointsNonVirtual` with a `btVoronoiSimplexSolver`), ported step
//! by step (in double precision; Bullet runs it in single).
//!
//! Why not the exact distance: GJK starts from the world axis `(0, 1, 0)` and leaves its loop as
//! soon as a support point shows the shapes' cores farther apart along the current axis than the
//! query's maximum distance (both margins plus the contact breaking threshold); it then reports
//! the length of its current closest vector, which can be well above the true distance, and that
//! decides whether a contact point is added. So near the threshold a contact depends on the path
//! GJK takes: measured on recordings, a warning triangle 5.6 cm from the chassis and a cone
//! 7.3 cm from it (thresholds 9.85 and 8.08 cm) report no contact in the real simulator, and this
//! port (and Bullet itself, placed at the same poses) agrees. Checked against Bullet 2.84
//! (Panda3D 1.10.13's `contactTestPair`, the chassis at its resting height, untilted) on 4,000
//! random placements of the chassis 0 to 12 cm from a cone or a warning triangle: this port and
//! the chassis-frame and world AABB tests agree on all 4,000 (1,975 contacts); the exact
//! distance against the threshold disagreed on 410.

/// A 3-vector.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct V3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl V3 {
    pub const ZERO: V3 = V3 { x: 0.0, y: 0.0, z: 0.0 };

    pub const fn new(x: f64, y: f64, z: f64) -> V3 {
        V3 { x, y, z }
    }

    pub fn dot(self, o: V3) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z
    }

    pub fn cross(self, o: V3) -> V3 {
        V3::new(self.y * o.z - self.z * o.y, self.z * o.x - self.x * o.z, self.x * o.y - self.y * o.x)
    }

    pub fn len2(self) -> f64 {
        self.dot(self)
    }
}

impl std::ops::Add for V3 {
    type Output = V3;
    fn add(self, o: V3) -> V3 {
        V3::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl std::ops::Sub for V3 {
    type Output = V3;
    fn sub(self, o: V3) -> V3 {
        V3::new(self.x - o.x, self.y - o.y, self.z - o.z)
    }
}

impl std::ops::Mul<f64> for V3 {
    type Output = V3;
    fn mul(self, k: f64) -> V3 {
        V3::new(self.x * k, self.y * k, self.z * k)
    }
}

impl std::ops::Neg for V3 {
    type Output = V3;
    fn neg(self) -> V3 {
        V3::new(-self.x, -self.y, -self.z)
    }
}

/// The core (the shape without its margin) of a convex shape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Core {
    /// `btBoxShape`: half extents less the margin (`m_implicitShapeDimensions`).
    Box { half: V3 },
    /// `btCylinderShapeZ`: radius and half height less the margin.
    CylinderZ { radius: f64, half_height: f64 },
}

impl Core {
    /// `localGetSupportVertexWithoutMarginNonVirtual`.
    fn support(&self, v: V3) -> V3 {
        match *self {
            Core::Box { half } => V3::new(
                if v.x >= 0.0 { half.x } else { -half.x },
                if v.y >= 0.0 { half.y } else { -half.y },
                if v.z >= 0.0 { half.z } else { -half.z },
            ),
            Core::CylinderZ { radius, half_height } => {
                let s = (v.x * v.x + v.y * v.y).sqrt();
                let z = if v.z < 0.0 { -half_height } else { half_height };
                if s != 0.0 {
                    let d = radius / s;
                    V3::new(v.x * d, v.y * d, z)
                } else {
                    V3::new(radius, 0.0, z)
                }
            }
        }
    }
}

/// A convex shape placed in the world: its core, its margin, and a transform turned about the
/// vertical only (the planar model has no pitch or roll).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placed {
    pub core: Core,
    pub margin: f64,
    /// Yaw of the shape's local x axis (rad, anticlockwise from world x).
    pub yaw: f64,
    pub origin: V3,
}

impl Placed {
    /// World direction to local.
    fn to_local(&self, v: V3) -> V3 {
        let (s, c) = self.yaw.sin_cos();
        V3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z)
    }

    /// Local point to world, relative to `offset`.
    fn to_world(&self, p: V3, offset: V3) -> V3 {
        let (s, c) = self.yaw.sin_cos();
        V3::new(c * p.x - s * p.y, s * p.x + c * p.y, p.z) + (self.origin - offset)
    }
}

/// `REL_ERROR2` (single precision build).
const REL_ERROR2: f64 = 1.0e-6;
/// `SIMD_EPSILON` = `FLT_EPSILON`.
const SIMD_EPSILON: f64 = f32::EPSILON as f64;
/// `gGjkEpaPenetrationTolerance`.
const PENETRATION_TOLERANCE: f64 = 0.001;
/// `VORONOI_DEFAULT_EQUAL_VERTEX_THRESHOLD`.
const EQUAL_VERTEX_THRESHOLD: f64 = 0.0001;

/// Whether Bullet's GJK query between `a` and `b` adds a contact point when the query's maximum
/// distance is `max_distance` (`marginA + marginB + contact breaking threshold`): the distance it
/// reports (its closest vector's length less both margins) is negative or below `max_distance`,
/// or the cores overlap (the penetration solver's case, always a contact here).
pub fn gjk_contact(a: &Placed, b: &Placed, max_distance: f64) -> bool {
    let max_d2 = max_distance * max_distance;
    let offset = (a.origin + b.origin) * 0.5;
    let margin = a.margin + b.margin;
    let mut v = V3::new(0.0, 1.0, 0.0);
    let mut squared_distance = 1e18; // BT_LARGE_FLOAT
    let mut simplex = Simplex::default();
    let mut check_simplex = false;
    let mut degenerate = 0;
    let mut iterations = 0;
    loop {
        let p = a.to_world(a.core.support(a.to_local(-v)), offset);
        let q = b.to_world(b.core.support(b.to_local(v)), offset);
        let w = p - q;
        let delta = v.dot(w);
        if delta > 0.0 && delta * delta > squared_distance * max_d2 {
            degenerate = 10;
            check_simplex = true;
            break;
        }
        if simplex.contains(w) {
            degenerate = 1;
            check_simplex = true;
            break;
        }
        let f0 = squared_distance - delta;
        if f0 <= squared_distance * REL_ERROR2 {
            degenerate = if f0 <= 0.0 { 2 } else { 11 };
            check_simplex = true;
            break;
        }
        simplex.add(w);
        let Some(new_v) = simplex.closest() else {
            degenerate = 3;
            check_simplex = true;
            break;
        };
        if new_v.len2() < REL_ERROR2 {
            v = new_v;
            degenerate = 6;
            check_simplex = true;
            break;
        }
        let previous = squared_distance;
        squared_distance = new_v.len2();
        if previous - squared_distance <= SIMD_EPSILON * previous {
            degenerate = 12;
            check_simplex = true;
            break;
        }
        v = new_v;
        iterations += 1;
        if iterations > 1000 {
            break;
        }
        if simplex.n == 4 {
            degenerate = 13;
            break;
        }
    }
    let mut distance = 0.0;
    let mut valid = false;
    if check_simplex {
        let l2 = v.len2();
        if l2 > SIMD_EPSILON * SIMD_EPSILON {
            distance = l2.sqrt() - margin;
            valid = true;
        }
    }
    // The penetration depth solver runs when GJK found no separating vector or the cores
    // (nearly) touch: the shapes overlap.
    if !valid || (degenerate != 0 && distance + margin < PENETRATION_TOLERANCE) {
        return true;
    }
    distance < 0.0 || distance * distance < max_d2
}

/// `btUsageBitfield`.
#[derive(Clone, Copy, Default)]
struct Used([bool; 4]);

/// `btSubSimplexClosestResult`.
#[derive(Clone, Copy, Default)]
struct SubResult {
    point: V3Opt,
    used: Used,
    bary: [f64; 4],
    degenerate: bool,
}

#[derive(Clone, Copy, Default)]
struct V3Opt(f64, f64, f64);

impl From<V3> for V3Opt {
    fn from(v: V3) -> V3Opt {
        V3Opt(v.x, v.y, v.z)
    }
}

impl From<V3Opt> for V3 {
    fn from(v: V3Opt) -> V3 {
        V3::new(v.0, v.1, v.2)
    }
}

impl SubResult {
    fn valid(&self) -> bool {
        self.bary.iter().all(|&b| b >= 0.0)
    }
}

/// `btVoronoiSimplexSolver`, keeping only what the distance needs (the support points on each
/// shape are not).
#[derive(Default)]
struct Simplex {
    w: [V3Opt; 4],
    n: usize,
    last_w: Option<V3Opt>,
}

impl Simplex {
    fn vertex(&self, i: usize) -> V3 {
        self.w[i].into()
    }

    fn add(&mut self, w: V3) {
        self.last_w = Some(w.into());
        self.w[self.n] = w.into();
        self.n += 1;
    }

    fn contains(&self, w: V3) -> bool {
        (0..self.n).any(|i| (self.vertex(i) - w).len2() <= EQUAL_VERTEX_THRESHOLD) || self.last_w.map(V3::from) == Some(w)
    }

    fn remove(&mut self, i: usize) {
        self.n -= 1;
        self.w[i] = self.w[self.n];
    }

    fn reduce(&mut self, used: Used) {
        if self.n >= 4 && !used.0[3] {
            self.remove(3);
        }
        if self.n >= 3 && !used.0[2] {
            self.remove(2);
        }
        if self.n >= 2 && !used.0[1] {
            self.remove(1);
        }
        if self.n >= 1 && !used.0[0] {
            self.remove(0);
        }
    }

    /// `updateClosestVectorAndPoints` and `closest`: the point of the simplex nearest the
    /// origin, reducing the simplex to the vertices that support it; `None` when invalid.
    fn closest(&mut self) -> Option<V3> {
        match self.n {
            1 => Some(self.vertex(0)),
            2 => {
                let (from, to) = (self.vertex(0), self.vertex(1));
                let mut diff = -from;
                let v = to - from;
                let mut t = v.dot(diff);
                let mut used = Used::default();
                if t > 0.0 {
                    let vv = v.dot(v);
                    if t < vv {
                        t /= vv;
                        diff = diff - v * t;
                        used.0[0] = true;
                        used.0[1] = true;
                    } else {
                        t = 1.0;
                        used.0[1] = true;
                    }
                } else {
                    t = 0.0;
                    used.0[0] = true;
                }
                let _ = diff;
                let bary = [1.0 - t, t, 0.0, 0.0];
                let closest = from + v * t;
                self.reduce(used);
                bary.iter().all(|&b| b >= 0.0).then_some(closest)
            }
            3 => {
                let r = closest_on_triangle(V3::ZERO, self.vertex(0), self.vertex(1), self.vertex(2));
                let c = self.vertex(0) * r.bary[0] + self.vertex(1) * r.bary[1] + self.vertex(2) * r.bary[2];
                self.reduce(r.used);
                r.valid().then_some(c)
            }
            4 => {
                let (a, b, c, d) = (self.vertex(0), self.vertex(1), self.vertex(2), self.vertex(3));
                let (separated, r) = closest_on_tetrahedron(V3::ZERO, a, b, c, d);
                if separated {
                    let p = a * r.bary[0] + b * r.bary[1] + c * r.bary[2] + d * r.bary[3];
                    self.reduce(r.used);
                    r.valid().then_some(p)
                } else if r.degenerate {
                    None
                } else {
                    Some(V3::ZERO)
                }
            }
            _ => None,
        }
    }
}

/// `closestPtPointTriangle` (Ericson).
fn closest_on_triangle(p: V3, a: V3, b: V3, c: V3) -> SubResult {
    let mut r = SubResult::default();
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        r.point = a.into();
        r.used.0[0] = true;
        r.bary = [1.0, 0.0, 0.0, 0.0];
        return r;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        r.point = b.into();
        r.used.0[1] = true;
        r.bary = [0.0, 1.0, 0.0, 0.0];
        return r;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        r.point = (a + ab * v).into();
        r.used.0[0] = true;
        r.used.0[1] = true;
        r.bary = [1.0 - v, v, 0.0, 0.0];
        return r;
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        r.point = c.into();
        r.used.0[2] = true;
        r.bary = [0.0, 0.0, 1.0, 0.0];
        return r;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        r.point = (a + ac * w).into();
        r.used.0[0] = true;
        r.used.0[2] = true;
        r.bary = [1.0 - w, 0.0, w, 0.0];
        return r;
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        r.point = (b + (c - b) * w).into();
        r.used.0[1] = true;
        r.used.0[2] = true;
        r.bary = [0.0, 1.0 - w, w, 0.0];
        return r;
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    r.point = (a + ab * v + ac * w).into();
    r.used.0 = [true, true, true, false];
    r.bary = [1.0 - v - w, v, w, 0.0];
    r
}

/// `pointOutsideOfPlane`: 1 outside, 0 inside, -1 for a degenerate tetrahedron (single
/// precision threshold).
fn outside_of_plane(p: V3, a: V3, b: V3, c: V3, d: V3) -> i32 {
    let normal = (b - a).cross(c - a);
    let sign_p = (p - a).dot(normal);
    let sign_d = (d - a).dot(normal);
    if sign_d * sign_d < 1e-4 * 1e-4 {
        return -1;
    }
    i32::from(sign_p * sign_d < 0.0)
}

/// `closestPtPointTetrahedron`: (whether `p` is outside, the result).
fn closest_on_tetrahedron(p: V3, a: V3, b: V3, c: V3, d: V3) -> (bool, SubResult) {
    let mut fin = SubResult { point: p.into(), used: Used([true; 4]), ..SubResult::default() };
    let o_abc = outside_of_plane(p, a, b, c, d);
    let o_acd = outside_of_plane(p, a, c, d, b);
    let o_adb = outside_of_plane(p, a, d, b, c);
    let o_bdc = outside_of_plane(p, b, d, c, a);
    if o_abc < 0 || o_acd < 0 || o_adb < 0 || o_bdc < 0 {
        fin.degenerate = true;
        return (false, fin);
    }
    if o_abc == 0 && o_acd == 0 && o_adb == 0 && o_bdc == 0 {
        return (false, fin);
    }
    let mut best = f32::MAX as f64;
    // Each face with the map from the triangle's vertices to the tetrahedron's.
    let faces: [(i32, [V3; 3], [usize; 3]); 4] = [
        (o_abc, [a, b, c], [0, 1, 2]),
        (o_acd, [a, c, d], [0, 2, 3]),
        (o_adb, [a, d, b], [0, 3, 1]),
        (o_bdc, [b, d, c], [1, 3, 2]),
    ];
    for (outside, tri, map) in faces {
        if outside == 0 {
            continue;
        }
        let t = closest_on_triangle(p, tri[0], tri[1], tri[2]);
        let q = V3::from(t.point);
        let d2 = (q - p).len2();
        if d2 < best {
            best = d2;
            fin.point = t.point;
            fin.used = Used::default();
            fin.bary = [0.0; 4];
            for k in 0..3 {
                fin.used.0[map[k]] = t.used.0[k];
                fin.bary[map[k]] = t.bary[k];
            }
        }
    }
    (true, fin)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cylinder(x: f64, y: f64, r: f64, hh: f64, m: f64) -> Placed {
        Placed { core: Core::CylinderZ { radius: r - m, half_height: hh - m }, margin: m, yaw: 0.3, origin: V3::new(x, y, hh) }
    }

    /// The ego's chassis box as MetaDrive builds it: local x to the right, y forward.
    fn chassis(x: f64, y: f64, heading: f64) -> Placed {
        let m = 0.04;
        Placed { core: Core::Box { half: V3::new(0.926 - m, 2.2575 - m, 0.595 - m) }, margin: m, yaw: heading - std::f64::consts::FRAC_PI_2, origin: V3::new(x, y, 0.537 + 0.595) }
    }

    #[test]
    fn far_apart_and_overlapping() {
        let car = chassis(0.0, 0.0, 0.0);
        assert!(!gjk_contact(&car, &cylinder(3.0, 0.0, 0.2, 1.0, 0.02), 0.0808));
        assert!(gjk_contact(&car, &cylinder(2.0, 0.0, 0.2, 1.0, 0.02), 0.0808));
        assert!(gjk_contact(&car, &cylinder(0.0, 0.0, 0.5, 0.6, 0.04), 0.0985));
        // Straight ahead, no early exit: a contact once the gap is below the maximum distance.
        assert!(gjk_contact(&car, &cylinder(2.2575 + 0.2 + 0.05, 0.0, 0.2, 1.0, 0.02), 0.0808));
        assert!(!gjk_contact(&car, &cylinder(2.2575 + 0.2 + 0.12, 0.0, 0.2, 1.0, 0.02), 0.0808));
    }

    #[test]
    fn exact_is_not_what_bullet_reports() {
        // Poses from recordings of the real simulator (seed 141 step 90, seed 1067 step 128):
        // the planar distance is below the maximum distance, but Bullet 2.84's contactTestPair at
        // these poses reports no contact, nor does the real step; GJK exits early.
        let car = chassis(62.1250, 4.9287, 0.8496);
        let tri = Placed { yaw: 0.4220, origin: V3::new(64.48287515524692, 6.6020741935879315, 0.6), ..cylinder(0.0, 0.0, 0.5, 0.6, 0.04) };
        assert!(!gjk_contact(&car, &tri, 0.0985));
        let car = chassis(87.0709, 7.2739, 0.1887);
        let cone = Placed { yaw: 0.0, origin: V3::new(84.85602188110352, 5.75, 1.0), ..cylinder(0.0, 0.0, 0.2, 1.0, 0.02) };
        assert!(!gjk_contact(&car, &cone, 0.0808));
    }
}
