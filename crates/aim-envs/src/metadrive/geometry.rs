//! Planar geometry for the MetaDrive port: vectors, footprints, overlap tests and ray casts.
//!
//! Frame: MetaDrive's world frame, x forward, y left, angles in radians anticlockwise from +x.
//! Everything here is 2-D: upstream's lidar casts horizontal rays at 1.2 m above the ground and
//! every object it can see spans that height (but for a tall vehicle still dropping after its
//! spawn, see [`super::bullet`]), so a footprint (the object's outline seen from above) decides
//! what a ray hits; collisions between footprints stand for Bullet's contact tests, whose
//! margins and thresholds [`super::bullet`] adds.
//!
//! Footprints, from `metadrive-simulator` 0.4.3:
//! - vehicles (`component/vehicle/vehicle_type.py`): a box, length along the heading
//!   ([`VehicleClass`]);
//! - traffic cones (`TrafficCone`): a cylinder of radius 0.2 m, 2 m tall;
//! - warning triangles (`TrafficWarning`): a cylinder of radius 0.5 m, 1.2 m tall, whose top is at
//!   the lidar's height (see [`WARNING_LIDAR_RADIUS`]);
//! - barriers (`TrafficBarrier`): a box 0.3 m along its heading by 2 m across (upstream's
//!   `WIDTH = 0.3` lies along the heading, because static objects, unlike vehicles, have no 90
//!   degree offset between their heading and their local y axis), 2 m tall.

use std::ops::{Add, AddAssign, Mul, Neg, Sub, SubAssign};

/// A point or vector in the plane, in metres (world frame unless said otherwise).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Vec2 {
    /// Forward (world +x) component.
    pub x: f64,
    /// Left (world +y) component.
    pub y: f64,
}

impl Vec2 {
    /// The zero vector.
    pub const ZERO: Vec2 = Vec2 { x: 0.0, y: 0.0 };

    /// A vector from its components.
    #[inline]
    pub const fn new(x: f64, y: f64) -> Self {
        Vec2 { x, y }
    }

    /// The unit vector at `angle` radians anticlockwise from +x.
    #[inline]
    pub fn from_angle(angle: f64) -> Self {
        let (s, c) = angle.sin_cos();
        Vec2 { x: c, y: s }
    }

    /// Dot product.
    #[inline]
    pub fn dot(self, o: Vec2) -> f64 {
        self.x * o.x + self.y * o.y
    }

    /// z component of the 3-D cross product (positive when `o` is anticlockwise from `self`).
    #[inline]
    pub fn cross(self, o: Vec2) -> f64 {
        self.x * o.y - self.y * o.x
    }

    /// Squared Euclidean norm.
    #[inline]
    pub fn norm_sq(self) -> f64 {
        self.dot(self)
    }

    /// Euclidean norm.
    #[inline]
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }

    /// The vector turned 90 degrees anticlockwise (to the left).
    #[inline]
    pub fn perp(self) -> Vec2 {
        Vec2 {
            x: -self.y,
            y: self.x,
        }
    }

    /// The vector rotated anticlockwise by the angle whose cosine and sine are `c` and `s`.
    #[inline]
    pub fn rotate_cs(self, c: f64, s: f64) -> Vec2 {
        Vec2 {
            x: c * self.x - s * self.y,
            y: s * self.x + c * self.y,
        }
    }

    /// The vector rotated anticlockwise by `angle` radians.
    #[inline]
    pub fn rotate(self, angle: f64) -> Vec2 {
        let (s, c) = angle.sin_cos();
        self.rotate_cs(c, s)
    }

    /// Polar angle in radians, in (-pi, pi].
    #[inline]
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }
}

impl From<[f64; 2]> for Vec2 {
    #[inline]
    fn from(a: [f64; 2]) -> Self {
        Vec2 { x: a[0], y: a[1] }
    }
}

impl From<Vec2> for [f64; 2] {
    #[inline]
    fn from(v: Vec2) -> Self {
        [v.x, v.y]
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    #[inline]
    fn add(self, o: Vec2) -> Vec2 {
        Vec2 {
            x: self.x + o.x,
            y: self.y + o.y,
        }
    }
}

impl AddAssign for Vec2 {
    #[inline]
    fn add_assign(&mut self, o: Vec2) {
        self.x += o.x;
        self.y += o.y;
    }
}

impl Sub for Vec2 {
    type Output = Vec2;
    #[inline]
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2 {
            x: self.x - o.x,
            y: self.y - o.y,
        }
    }
}

impl SubAssign for Vec2 {
    #[inline]
    fn sub_assign(&mut self, o: Vec2) {
        self.x -= o.x;
        self.y -= o.y;
    }
}

impl Mul<f64> for Vec2 {
    type Output = Vec2;
    #[inline]
    fn mul(self, k: f64) -> Vec2 {
        Vec2 {
            x: self.x * k,
            y: self.y * k,
        }
    }
}

impl Mul<Vec2> for f64 {
    type Output = Vec2;
    #[inline]
    fn mul(self, v: Vec2) -> Vec2 {
        v * self
    }
}

impl Neg for Vec2 {
    type Output = Vec2;
    #[inline]
    fn neg(self) -> Vec2 {
        Vec2 {
            x: -self.x,
            y: -self.y,
        }
    }
}

/// Wraps an angle in radians to [-pi, pi).
#[inline]
pub fn wrap_to_pi(angle: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    (angle + PI).rem_euclid(TAU) - PI
}

/// Ray hit against a box given in its own frame: `o` and `d` are the ray origin and direction in
/// the box frame (box centred at 0, half extents `hx`, `hy`). Returns the entry distance in units
/// of `|d|`, or `None` when the ray misses, the box is behind, or the origin is inside or on the
/// boundary.
#[inline]
pub(crate) fn ray_box_local(ox: f64, oy: f64, dx: f64, dy: f64, hx: f64, hy: f64) -> Option<f64> {
    let mut t_enter = f64::NEG_INFINITY;
    let mut t_exit = f64::INFINITY;
    for (o, d, h) in [(ox, dx, hx), (oy, dy, hy)] {
        if d.abs() < 1e-300 {
            if o.abs() > h {
                return None;
            }
        } else {
            let inv = 1.0 / d;
            let (t1, t2) = ((-h - o) * inv, (h - o) * inv);
            let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
            if lo > t_enter {
                t_enter = lo;
            }
            if hi < t_exit {
                t_exit = hi;
            }
        }
    }
    if t_enter > t_exit || t_enter <= 0.0 {
        None
    } else {
        Some(t_enter)
    }
}

/// Ray hit against a circle of radius `r` centred at `m` relative to the ray origin (that is,
/// `m = centre - origin`) with unit direction `d`. Returns the entry distance, or `None` when the
/// ray misses, the circle is behind, or the origin is inside or on it.
#[inline]
pub(crate) fn ray_circle_rel(mx: f64, my: f64, dx: f64, dy: f64, r: f64) -> Option<f64> {
    let c = mx * mx + my * my - r * r;
    if c <= 0.0 {
        return None;
    }
    let b = mx * dx + my * dy;
    if b <= 0.0 {
        return None;
    }
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    Some(b - disc.sqrt())
}

/// A rectangle of `length` (along `heading`) by `width` (across it), centred at `center`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrientedBox {
    /// Centre, in metres.
    pub center: Vec2,
    /// Direction of the length axis, radians anticlockwise from +x.
    pub heading: f64,
    /// Extent along the heading, in metres.
    pub length: f64,
    /// Extent across the heading, in metres.
    pub width: f64,
}

impl OrientedBox {
    /// A box from its centre, heading, length (along the heading) and width.
    pub const fn new(center: Vec2, heading: f64, length: f64, width: f64) -> Self {
        OrientedBox {
            center,
            heading,
            length,
            width,
        }
    }

    /// Unit vectors along the length axis (forward) and the width axis (left).
    #[inline]
    pub fn axes(&self) -> (Vec2, Vec2) {
        let u = Vec2::from_angle(self.heading);
        (u, u.perp())
    }

    /// Half the length and half the width.
    #[inline]
    pub fn half_extents(&self) -> (f64, f64) {
        (0.5 * self.length, 0.5 * self.width)
    }

    /// Radius of the smallest circle about the centre that contains the box (half the diagonal).
    #[inline]
    pub fn bounding_radius(&self) -> f64 {
        0.5 * self.length.hypot(self.width)
    }

    /// The four corners, anticlockwise from front-left: front-left, rear-left, rear-right,
    /// front-right.
    pub fn corners(&self) -> [Vec2; 4] {
        let (u, v) = self.axes();
        let (hl, hw) = self.half_extents();
        let (a, b) = (u * hl, v * hw);
        let c = self.center;
        [c + a + b, c - a + b, c - a - b, c + a - b]
    }

    /// `p` in the box frame: (along the heading, to the left), relative to the centre.
    #[inline]
    pub fn to_local(&self, p: Vec2) -> Vec2 {
        let (u, v) = self.axes();
        let r = p - self.center;
        Vec2::new(r.dot(u), r.dot(v))
    }

    /// Whether `p` lies inside the box or on its boundary.
    pub fn contains(&self, p: Vec2) -> bool {
        let l = self.to_local(p);
        let (hl, hw) = self.half_extents();
        l.x.abs() <= hl && l.y.abs() <= hw
    }

    /// Distance from `p` to the box (0 inside).
    pub fn distance_to_point(&self, p: Vec2) -> f64 {
        let l = self.to_local(p);
        let (hl, hw) = self.half_extents();
        let dx = (l.x.abs() - hl).max(0.0);
        let dy = (l.y.abs() - hw).max(0.0);
        dx.hypot(dy)
    }

    /// Whether the two boxes overlap (touching counts), by the separating axis theorem.
    pub fn overlaps_box(&self, other: &OrientedBox) -> bool {
        let (u1, v1) = self.axes();
        let (u2, v2) = other.axes();
        let (a1, b1) = self.half_extents();
        let (a2, b2) = other.half_extents();
        let d = other.center - self.center;
        for axis in [u1, v1, u2, v2] {
            let r1 = a1 * u1.dot(axis).abs() + b1 * v1.dot(axis).abs();
            let r2 = a2 * u2.dot(axis).abs() + b2 * v2.dot(axis).abs();
            if d.dot(axis).abs() > r1 + r2 {
                return false;
            }
        }
        true
    }

    /// Whether the box and the circle overlap (touching counts).
    pub fn overlaps_circle(&self, circle: &Circle) -> bool {
        self.distance_to_point(circle.center) <= circle.radius
    }

    /// Distance along the ray from `origin` with unit direction `dir` to where it enters the box;
    /// `None` when it misses, when the box is behind, or when `origin` is inside or on the box
    /// (Bullet's ray test reports no hit on a convex shape that contains the ray's start).
    pub fn ray_hit(&self, origin: Vec2, dir: Vec2) -> Option<f64> {
        let (u, v) = self.axes();
        let o = origin - self.center;
        let (hl, hw) = self.half_extents();
        ray_box_local(o.dot(u), o.dot(v), dir.dot(u), dir.dot(v), hl, hw)
    }
}

/// A disc of `radius` metres centred at `center`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Circle {
    /// Centre, in metres.
    pub center: Vec2,
    /// Radius, in metres.
    pub radius: f64,
}

impl Circle {
    /// A circle from its centre and radius.
    pub const fn new(center: Vec2, radius: f64) -> Self {
        Circle { center, radius }
    }

    /// Whether `p` lies inside the disc or on its boundary.
    pub fn contains(&self, p: Vec2) -> bool {
        (p - self.center).norm_sq() <= self.radius * self.radius
    }

    /// Distance from `p` to the disc (0 inside).
    pub fn distance_to_point(&self, p: Vec2) -> f64 {
        ((p - self.center).norm() - self.radius).max(0.0)
    }

    /// Whether the two discs overlap (touching counts).
    pub fn overlaps_circle(&self, other: &Circle) -> bool {
        let r = self.radius + other.radius;
        (other.center - self.center).norm_sq() <= r * r
    }

    /// Distance along the ray from `origin` with unit direction `dir` to where it enters the disc;
    /// `None` when it misses, when the disc is behind, or when `origin` is inside or on it.
    pub fn ray_hit(&self, origin: Vec2, dir: Vec2) -> Option<f64> {
        let m = self.center - origin;
        ray_circle_rel(m.x, m.y, dir.x, dir.y, self.radius)
    }
}

/// A footprint: a box or a disc.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// A rectangle (vehicles, barriers).
    Box(OrientedBox),
    /// A disc (cones, warning triangles).
    Circle(Circle),
}

impl Shape {
    /// The centre of the footprint.
    pub fn center(&self) -> Vec2 {
        match self {
            Shape::Box(b) => b.center,
            Shape::Circle(c) => c.center,
        }
    }

    /// Radius of a circle about [`Shape::center`] that contains the footprint.
    pub fn bounding_radius(&self) -> f64 {
        match self {
            Shape::Box(b) => b.bounding_radius(),
            Shape::Circle(c) => c.radius,
        }
    }

    /// Whether `p` lies inside the footprint or on its boundary.
    pub fn contains(&self, p: Vec2) -> bool {
        match self {
            Shape::Box(b) => b.contains(p),
            Shape::Circle(c) => c.contains(p),
        }
    }

    /// Distance from `p` to the footprint (0 inside).
    pub fn distance_to_point(&self, p: Vec2) -> f64 {
        match self {
            Shape::Box(b) => b.distance_to_point(p),
            Shape::Circle(c) => c.distance_to_point(p),
        }
    }

    /// Whether the two footprints overlap (touching counts).
    pub fn overlaps(&self, other: &Shape) -> bool {
        match (self, other) {
            (Shape::Box(a), Shape::Box(b)) => a.overlaps_box(b),
            (Shape::Box(a), Shape::Circle(c)) | (Shape::Circle(c), Shape::Box(a)) => {
                a.overlaps_circle(c)
            }
            (Shape::Circle(a), Shape::Circle(b)) => a.overlaps_circle(b),
        }
    }

    /// Distance along a ray (unit `dir`) to where it enters the footprint; see
    /// [`OrientedBox::ray_hit`] and [`Circle::ray_hit`].
    pub fn ray_hit(&self, origin: Vec2, dir: Vec2) -> Option<f64> {
        match self {
            Shape::Box(b) => b.ray_hit(origin, dir),
            Shape::Circle(c) => c.ray_hit(origin, dir),
        }
    }

    /// Moves the footprint to a new centre and heading (a disc ignores the heading).
    pub fn set_pose(&mut self, center: Vec2, heading: f64) {
        match self {
            Shape::Box(b) => {
                b.center = center;
                b.heading = heading;
            }
            Shape::Circle(c) => c.center = center,
        }
    }
}

/// Radius of a traffic cone, in metres (`TrafficCone.RADIUS`).
pub const CONE_RADIUS: f64 = 0.2;
/// Radius of a warning triangle's collision cylinder, in metres (`TrafficWarning.RADIUS`).
pub const WARNING_RADIUS: f64 = 0.5;
/// Radius at which the lidar sees a warning triangle, in metres.
///
/// The triangle's cylinder is 1.2 m tall and stands on the ground, so its top face is exactly at
/// the lidar's height (1.2 m). Bullet rounds a cylinder's edges by its collision margin (0.04 m)
/// and reports a ray hit once the ray is within about 0.01 m of the shape, so at the top face the
/// rays see a disc of radius between 0.46 and 0.49 m. Fitted on the recorded trajectories
/// (5,000 rays on triangles): median 0.470.
pub const WARNING_LIDAR_RADIUS: f64 = 0.47;
/// Extent of a barrier along its heading, in metres (`TrafficBarrier.WIDTH`).
pub const BARRIER_DEPTH: f64 = 0.3;
/// Extent of a barrier across its heading, in metres (`TrafficBarrier.LENGTH`).
pub const BARRIER_SPAN: f64 = 2.0;

/// MetaDrive's vehicle classes (`component/vehicle/vehicle_type.py`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum VehicleClass {
    /// `DefaultVehicle`, the ego car: 4.515 x 1.852 x 1.19 m.
    Default,
    /// `SVehicle`: 4.3 x 1.7 x 1.7 m.
    S,
    /// `MVehicle`: 4.6 x 1.85 x 1.37 m.
    M,
    /// `LVehicle`: 4.87 x 2.046 x 1.85 m.
    L,
    /// `XLVehicle`: 5.74 x 2.3 x 2.8 m.
    XL,
}

impl VehicleClass {
    /// Length along the heading, in metres.
    pub const fn length(self) -> f64 {
        match self {
            VehicleClass::Default => 4.515,
            VehicleClass::S => 4.3,
            VehicleClass::M => 4.6,
            VehicleClass::L => 4.87,
            VehicleClass::XL => 5.74,
        }
    }

    /// Width across the heading, in metres.
    pub const fn width(self) -> f64 {
        match self {
            VehicleClass::Default => 1.852,
            VehicleClass::S => 1.7,
            VehicleClass::M => 1.85,
            VehicleClass::L => 2.046,
            VehicleClass::XL => 2.3,
        }
    }

    /// Height, in metres (every class is taller than the lidar's 1.2 m).
    pub const fn height(self) -> f64 {
        match self {
            VehicleClass::Default => 1.19,
            VehicleClass::S => 1.7,
            VehicleClass::M => 1.37,
            VehicleClass::L => 1.85,
            VehicleClass::XL => 2.8,
        }
    }

    /// The class from upstream's class name (`"SVehicle"`, `"DefaultVehicle"`, ...), as written in
    /// the map fixtures.
    pub fn from_upstream_name(name: &str) -> Option<Self> {
        match name {
            "DefaultVehicle" | "TrafficDefaultVehicle" | "StaticDefaultVehicle" => {
                Some(VehicleClass::Default)
            }
            "SVehicle" => Some(VehicleClass::S),
            "MVehicle" => Some(VehicleClass::M),
            "LVehicle" => Some(VehicleClass::L),
            "XLVehicle" => Some(VehicleClass::XL),
            _ => None,
        }
    }
}

/// What an obstacle is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ObstacleKind {
    /// A vehicle (the ego, traffic, or a broken-down car); a rigid body.
    Vehicle(VehicleClass),
    /// A traffic cone; a static object.
    TrafficCone,
    /// A warning triangle; a static object.
    TrafficWarning,
    /// A barrier; a static object.
    TrafficBarrier,
}

impl ObstacleKind {
    /// Whether this is a vehicle (counts for `crash_vehicle` and for the expert's nearest-vehicle
    /// features).
    pub fn is_vehicle(self) -> bool {
        matches!(self, ObstacleKind::Vehicle(_))
    }

    /// Whether this is a static traffic object (counts for `crash_object`).
    pub fn is_static_object(self) -> bool {
        !self.is_vehicle()
    }
}

/// Identifier of an obstacle, unique within one environment.
pub type ObstacleId = u32;

/// Something the lidar can see and the ego can collide with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Obstacle {
    /// Unique identifier (the ego has one too, so the lidar can leave it out).
    pub id: ObstacleId,
    /// What it is.
    pub kind: ObstacleKind,
    /// Its collision footprint.
    pub shape: Shape,
}

impl Obstacle {
    /// A vehicle of `class` centred at `center` with `heading`.
    pub fn vehicle(id: ObstacleId, class: VehicleClass, center: Vec2, heading: f64) -> Self {
        Obstacle {
            id,
            kind: ObstacleKind::Vehicle(class),
            shape: Shape::Box(OrientedBox::new(
                center,
                heading,
                class.length(),
                class.width(),
            )),
        }
    }

    /// A traffic cone at `center`.
    pub fn cone(id: ObstacleId, center: Vec2) -> Self {
        Obstacle {
            id,
            kind: ObstacleKind::TrafficCone,
            shape: Shape::Circle(Circle::new(center, CONE_RADIUS)),
        }
    }

    /// A warning triangle at `center`.
    pub fn warning(id: ObstacleId, center: Vec2) -> Self {
        Obstacle {
            id,
            kind: ObstacleKind::TrafficWarning,
            shape: Shape::Circle(Circle::new(center, WARNING_RADIUS)),
        }
    }

    /// A barrier at `center` with `heading` (the lane's heading): 0.3 m along it, 2 m across.
    pub fn barrier(id: ObstacleId, center: Vec2, heading: f64) -> Self {
        Obstacle {
            id,
            kind: ObstacleKind::TrafficBarrier,
            shape: Shape::Box(OrientedBox::new(
                center,
                heading,
                BARRIER_DEPTH,
                BARRIER_SPAN,
            )),
        }
    }

    /// An obstacle from upstream's class name (`"TrafficCone"`, `"TrafficWarning"`,
    /// `"TrafficBarrier"`, or a vehicle class such as `"MVehicle"`), as written in the map
    /// fixtures; `None` for an unknown name.
    pub fn from_upstream(id: ObstacleId, class: &str, center: Vec2, heading: f64) -> Option<Self> {
        match class {
            "TrafficCone" => Some(Obstacle::cone(id, center)),
            "TrafficWarning" => Some(Obstacle::warning(id, center)),
            "TrafficBarrier" => Some(Obstacle::barrier(id, center, heading)),
            other => VehicleClass::from_upstream_name(other)
                .map(|c| Obstacle::vehicle(id, c, center, heading)),
        }
    }

    /// Centre of the footprint.
    pub fn center(&self) -> Vec2 {
        self.shape.center()
    }

    /// Moves the obstacle (a moving vehicle's new pose after a step).
    pub fn set_pose(&mut self, center: Vec2, heading: f64) {
        self.shape.set_pose(center, heading);
    }

    /// Whether the two obstacles' footprints overlap (touching counts).
    pub fn overlaps(&self, other: &Obstacle) -> bool {
        self.shape.overlaps(&other.shape)
    }

    /// The footprint the lidar sees: the collision footprint, except a warning triangle, seen
    /// with radius [`WARNING_LIDAR_RADIUS`].
    pub fn lidar_shape(&self) -> Shape {
        match (self.kind, self.shape) {
            (ObstacleKind::TrafficWarning, Shape::Circle(c)) => {
                Shape::Circle(Circle::new(c.center, WARNING_LIDAR_RADIUS))
            }
            (_, s) => s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    const EPS: f64 = 1e-12;

    #[test]
    fn vec2_basics() {
        let a = Vec2::new(3.0, 4.0);
        assert_eq!(a.norm(), 5.0);
        assert_eq!(a.dot(Vec2::new(1.0, 0.0)), 3.0);
        assert_eq!(Vec2::new(1.0, 0.0).cross(Vec2::new(0.0, 1.0)), 1.0);
        let r = Vec2::new(1.0, 0.0).rotate(FRAC_PI_2);
        assert!((r - Vec2::new(0.0, 1.0)).norm() < EPS);
        assert_eq!(a.perp(), Vec2::new(-4.0, 3.0));
        assert_eq!(<[f64; 2]>::from(a), [3.0, 4.0]);
        assert!((wrap_to_pi(3.0 * PI) + PI).abs() < EPS);
        assert!((wrap_to_pi(0.5) - 0.5).abs() < EPS);
    }

    #[test]
    fn box_corners_and_containment() {
        let b = OrientedBox::new(Vec2::new(1.0, 2.0), FRAC_PI_2, 4.0, 2.0);
        let c = b.corners();
        // Heading +y: front-left corner is at (1 - 1, 2 + 2).
        assert!((c[0] - Vec2::new(0.0, 4.0)).norm() < EPS);
        assert!((c[2] - Vec2::new(2.0, 0.0)).norm() < EPS);
        assert!(b.contains(Vec2::new(1.0, 3.9)));
        assert!(!b.contains(Vec2::new(2.1, 2.0)));
        assert!((b.distance_to_point(Vec2::new(4.0, 2.0)) - 2.0).abs() < EPS);
        assert_eq!(b.distance_to_point(Vec2::new(1.0, 2.0)), 0.0);
        assert!((b.bounding_radius() - 0.5 * 20f64.sqrt()).abs() < EPS);
    }

    #[test]
    fn box_box_sat() {
        let a = OrientedBox::new(Vec2::ZERO, 0.0, 4.0, 2.0);
        // Side by side, 0.1 m gap.
        assert!(!a.overlaps_box(&OrientedBox::new(Vec2::new(0.0, 2.1), 0.0, 4.0, 2.0)));
        assert!(a.overlaps_box(&OrientedBox::new(Vec2::new(0.0, 1.9), 0.0, 4.0, 2.0)));
        // Touching counts.
        assert!(a.overlaps_box(&OrientedBox::new(Vec2::new(4.0, 0.0), 0.0, 4.0, 2.0)));
        // A 45-degree box whose corner pokes into a's front face only on the rotated axes.
        let d = 2.0 + 0.5 * 2f64.sqrt() * 1.0; // corner reaches x = 2 exactly for a unit square
        assert!(a.overlaps_box(&OrientedBox::new(
            Vec2::new(d - 0.01, 0.0),
            FRAC_PI_4,
            1.0,
            1.0
        )));
        assert!(!a.overlaps_box(&OrientedBox::new(
            Vec2::new(d + 0.01, 0.0),
            FRAC_PI_4,
            1.0,
            1.0
        )));
        // Separated only along the rotated box's width axis: a thin box across a's corner
        // diagonal, its centre t metres out from the corner (2, 1) along (1, 1)/sqrt(2); its
        // half width is 0.1, so it overlaps for t <= 0.1 though the x and y axes overlap either way.
        let at = |t: f64| {
            let c = Vec2::new(2.0, 1.0) + Vec2::new(1.0, 1.0) * (t * 0.5f64.sqrt());
            OrientedBox::new(c, -FRAC_PI_4, 2.0, 0.2)
        };
        assert!(a.overlaps_box(&at(0.05)));
        assert!(!a.overlaps_box(&at(0.2)));
        assert!(!at(0.2).overlaps_box(&a));
    }

    #[test]
    fn box_circle_and_circle_circle() {
        let a = OrientedBox::new(Vec2::ZERO, 0.0, 4.0, 2.0);
        assert!(a.overlaps_circle(&Circle::new(Vec2::new(2.15, 0.0), 0.2)));
        assert!(!a.overlaps_circle(&Circle::new(Vec2::new(2.25, 0.0), 0.2)));
        // Near a corner the distance is Euclidean.
        let c = Circle::new(Vec2::new(2.0 + 0.15, 1.0 + 0.15), 0.2);
        assert!(!a.overlaps_circle(&c)); // corner distance 0.212 > 0.2
        assert!(a.overlaps_circle(&Circle::new(c.center, 0.22)));
        let c1 = Circle::new(Vec2::ZERO, 1.0);
        assert!(c1.overlaps_circle(&Circle::new(Vec2::new(1.9, 0.0), 1.0)));
        assert!(!c1.overlaps_circle(&Circle::new(Vec2::new(2.1, 0.0), 1.0)));
        let s1 = Shape::Circle(Circle::new(Vec2::new(0.0, 1.1), 0.2));
        let s2 = Shape::Box(a);
        assert!(s1.overlaps(&s2) && s2.overlaps(&s1));
    }

    #[test]
    fn ray_box_hits() {
        let b = OrientedBox::new(Vec2::new(10.0, 0.0), 0.0, 4.0, 2.0);
        let x = Vec2::new(1.0, 0.0);
        assert!((b.ray_hit(Vec2::ZERO, x).unwrap() - 8.0).abs() < EPS);
        // Behind.
        assert!(b.ray_hit(Vec2::ZERO, -x).is_none());
        // Miss.
        assert!(b.ray_hit(Vec2::new(0.0, 1.01), x).is_none());
        // Origin inside: no hit (Bullet's convention).
        assert!(b.ray_hit(Vec2::new(10.0, 0.0), x).is_none());
        // Rotated box hit on its side face.
        let r = OrientedBox::new(Vec2::new(0.0, 10.0), FRAC_PI_2, 4.0, 2.0);
        assert!((r.ray_hit(Vec2::ZERO, Vec2::new(0.0, 1.0)).unwrap() - 8.0).abs() < EPS);
        assert!((r.ray_hit(Vec2::new(-5.0, 10.0), x).unwrap() - 4.0).abs() < EPS);
        // Oblique ray.
        let d = Vec2::new(1.0, 1.0) * (0.5f64.sqrt());
        let t = b.ray_hit(Vec2::new(0.0, -9.0), d).unwrap();
        let p = Vec2::new(0.0, -9.0) + d * t;
        assert!((p.y + 1.0).abs() < 1e-9 && (p.x - 8.0).abs() < 1e-9);
    }

    #[test]
    fn ray_circle_hits() {
        let c = Circle::new(Vec2::new(10.0, 0.0), 0.2);
        let x = Vec2::new(1.0, 0.0);
        assert!((c.ray_hit(Vec2::ZERO, x).unwrap() - 9.8).abs() < EPS);
        assert!(c.ray_hit(Vec2::ZERO, -x).is_none());
        assert!(c.ray_hit(Vec2::new(0.0, 0.21), x).is_none());
        assert!(c.ray_hit(Vec2::new(10.0, 0.1), x).is_none());
        let t = c.ray_hit(Vec2::new(0.0, 0.1), x).unwrap();
        assert!((t - (10.0 - (0.04f64 - 0.01).sqrt())).abs() < EPS);
    }

    #[test]
    fn obstacles_from_upstream_names() {
        let b = Obstacle::from_upstream(3, "TrafficBarrier", Vec2::new(1.0, 2.0), 0.0).unwrap();
        match b.shape {
            Shape::Box(bx) => {
                assert_eq!((bx.length, bx.width), (0.3, 2.0));
            }
            _ => panic!("barrier is a box"),
        }
        assert!(b.kind.is_static_object());
        let v = Obstacle::from_upstream(4, "XLVehicle", Vec2::ZERO, 1.0).unwrap();
        assert_eq!(v.kind, ObstacleKind::Vehicle(VehicleClass::XL));
        assert!(v.kind.is_vehicle());
        assert_eq!(v.shape.bounding_radius(), 0.5 * 5.74f64.hypot(2.3));
        let w = Obstacle::from_upstream(5, "TrafficWarning", Vec2::ZERO, 0.0).unwrap();
        assert_eq!(w.shape.bounding_radius(), WARNING_RADIUS);
        assert_eq!(w.lidar_shape().bounding_radius(), WARNING_LIDAR_RADIUS);
        assert!(Obstacle::from_upstream(6, "Pedestrian", Vec2::ZERO, 0.0).is_none());
        let mut c = Obstacle::cone(7, Vec2::ZERO);
        c.set_pose(Vec2::new(1.0, 1.0), 2.0);
        assert_eq!(c.center(), Vec2::new(1.0, 1.0));
    }
}
