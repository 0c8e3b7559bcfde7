//! What MetaDrive's contact and ray tests see through Bullet (`metadrive-simulator` 0.4.3 on
//! Panda3D's Bullet), reduced to the plane: the quirks that decide `out_of_road`, `crash_object`
//! and the lane localisation at their boundaries.
//!
//! - **The collision body leads the reported pose by one physics step.** Bullet's discrete
//!   dynamics world interpolates motion states with `m_latencyMotionStateInterpolation` (on by
//!   default): after `doPhysics(0.02, 1, 0.02)` it hands Panda3D the body's transform integrated
//!   back by one fixed step (`integrateTransform(..., m_localTime - m_fixedTimeStep)` with
//!   `m_localTime = 0`), so `vehicle.position` and `heading_theta`, which everything else reads
//!   (navigation, reward, lidar origin, the recordings), are the body's pose after the fourth of
//!   the five physics steps, while `_state_check`'s `contactTest` runs on the body itself, 0.02 s
//!   further along (at 10 m/s, 0.2 m ahead). [`collision_pose`] gives that body pose; the vehicle
//!   model's lagged velocity ([`super::vehicle::Vehicle::collision_pose`]) is the velocity Bullet
//!   integrated the last step with.
//! - **Collision margins.** Convex shapes carry a margin (`setSafeMargin`: 0.04 m, or a tenth of
//!   the smallest half extent if less: 0.02 for a cone of radius 0.2, 0.00375 for a lane line
//!   box). Boxes and cylinders keep their nominal size (the margin is inside), convex hulls (lane
//!   surfaces) grow by it.
//! - **Box against box** (the chassis against line bodies and barriers) goes through Bullet's
//!   box-box detector: contact only when the boxes overlap (touching counts). Measured by placing
//!   the ego in the real simulator: a line 1 mm away is no contact, 0 mm is.
//! - **Box against cylinder** (cones, warning triangles) goes through GJK, which reports a contact
//!   point whenever the distance between the shapes is below the sum of both margins plus the
//!   contact breaking threshold (`0.02 * getAngularMotionDisc()`, the smaller of the two shapes'),
//!   so `contactTest` names an object up to [`cylinder_contact_distance`] away (0.081 m for a
//!   cone, 0.099 m for a warning triangle), provided the broad phase lets the pair through: the
//!   chassis box must overlap the AABB of the object's box `(r, r, h/2)` both in the chassis'
//!   frame and in the world frame ([`chassis_touches_cylinder`]). Measured in the real simulator
//!   by placing the ego beside and before cones and triangles: contacts up to 0.06-0.09 m at
//!   oblique approaches, and as little as what the turned box overhangs the circle when the
//!   object is turned nearly like the car (6 mm for a cone turned 182 degrees from the car,
//!   0.014 m for a triangle turned 88 degrees from it, touching only when aligned). GJK can leave
//!   its loop with a distance well above the exact one (4 cm measured), so contacts near the
//!   distance threshold depend on its iterations: [`super::gjk`] runs Bullet's own, on the planar
//!   pose (the chassis box at its resting height, [`CHASSIS_REST_Z`]). What stays out of reach is
//!   the chassis' pitch and roll (not modelled, 0.2 to 2 degrees in turns and braking, 5 to 11
//!   with two wheels on a sidewalk or against a car): they tilt the box in the chassis frame by
//!   1 to 2 cm at the object's height, which decides the chassis-frame AABB test and GJK for
//!   objects within that of the threshold.
//! - **Ray tests** (lane localisation casts a ray down at the ego's position) report a hit once
//!   the ray passes within 0.01 m of a convex shape (`btSubsimplexConvexCast` stops at a squared
//!   distance of 1e-4): a lane surface is seen [`LANE_SURFACE_REACH`] beyond its polygon.
//! - **Spawn height.** Vehicles are spawned with the bottom of their chassis at half their
//!   height and drop to the ground during the first physics steps ([`spawned_chassis_bottom`]):
//!   an XL vehicle (2.8 m tall) starts 1.4 m up, above the lidar's rays at 1.2 m, so neither the
//!   reset observation nor the first step's sees it ([`lidar_reaches_spawned_vehicle`]).
//! - **Terrain region.** Line segments whose middle lies outside the 1024 m map region
//!   (`TerrainProperty.point_in_map`, `map_region_size = 1024`) get no collision body.

use super::geometry::{OrientedBox, Vec2};

/// Bullet's default collision margin of convex shapes (m).
pub const COLLISION_MARGIN: f64 = 0.04;
/// `btSubsimplexConvexCast`'s hit distance: a ray that passes within this of a shape hits it (m).
pub const RAY_HIT_TOLERANCE: f64 = 0.01;
/// How far beyond its polygon a lane surface (a convex hull with a margin) answers the
/// localisation ray (m).
pub const LANE_SURFACE_REACH: f64 = COLLISION_MARGIN + RAY_HIT_TOLERANCE;
/// `gContactBreakingThreshold`, times a shape's angular motion disc for its breaking threshold.
pub const CONTACT_BREAKING_FACTOR: f64 = 0.02;
/// Half the side of the map region in which line bodies are built (`map_region_size / 2`, m).
pub const MAP_REGION_HALF: f64 = 512.0;
/// Duration of one physics step (s), by which the collision body leads the reported pose.
pub const PHYSICS_DT: f64 = super::vehicle::PHYSICS_DT;

/// `btConvexInternalShape::setSafeMargin`: the default margin, or a tenth of the smallest half
/// extent when that is less.
pub fn safe_margin(min_half_extent: f64) -> f64 {
    COLLISION_MARGIN.min(0.1 * min_half_extent)
}

/// The collision body's pose from a reported pose and the velocities Bullet integrates it with:
/// one physics step ahead.
pub fn collision_pose(
    position: [f64; 2],
    heading: f64,
    velocity: [f64; 2],
    yaw_rate: f64,
) -> ([f64; 2], f64) {
    (
        [
            position[0] + velocity[0] * PHYSICS_DT,
            position[1] + velocity[1] * PHYSICS_DT,
        ],
        heading + yaw_rate * PHYSICS_DT,
    )
}

/// A vertical cylinder's collision parameters (`BulletCylinderShape(radius, height)`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cylinder {
    /// Radius (m).
    pub radius: f64,
    /// Height (m).
    pub height: f64,
}

/// A traffic cone (`TrafficCone`: radius 0.2 m, 2 m tall).
pub const CONE: Cylinder = Cylinder {
    radius: super::geometry::CONE_RADIUS,
    height: 2.0,
};
/// A warning triangle's collision cylinder (`TrafficWarning`: radius 0.5 m, 1.2 m tall).
pub const WARNING: Cylinder = Cylinder {
    radius: super::geometry::WARNING_RADIUS,
    height: 1.2,
};

impl Cylinder {
    /// Its margin (`setSafeMargin` on the half extents `(r, r, h/2)`).
    pub fn margin(&self) -> f64 {
        safe_margin(self.radius.min(self.height / 2.0))
    }

    /// `getAngularMotionDisc`: the radius of the sphere around its AABB (centred).
    pub fn angular_motion_disc(&self) -> f64 {
        (2.0 * self.radius * self.radius + self.height * self.height / 4.0).sqrt()
    }

    /// Half extents of its AABB in a frame turned by `heading` from its own: its box `(r, r, h/2)`
    /// turned (`btTransformAabb` adds the margin back to the core half extents before turning).
    pub fn aabb_half_extents(&self, heading: f64) -> [f64; 2] {
        let (s, c) = heading.sin_cos();
        let e = (c.abs() + s.abs()) * self.radius;
        [e, e]
    }
}

/// The chassis box's `getAngularMotionDisc` (a compound holding the box `L x W x H` lifted by
/// `H/2`): AABB half diagonal plus the distance of the AABB centre from the body origin.
pub fn chassis_angular_motion_disc(length: f64, width: f64, height: f64) -> f64 {
    0.5 * (length * length + width * width + height * height).sqrt() + height / 2.0
}

/// Distance below which `contactTest` reports a contact between the chassis (box margin
/// [`COLLISION_MARGIN`], angular motion disc `chassis_disc`) and a cylinder: both margins plus the
/// smaller contact breaking threshold.
pub fn cylinder_contact_distance(cyl: &Cylinder, chassis_disc: f64) -> f64 {
    COLLISION_MARGIN
        + cyl.margin()
        + CONTACT_BREAKING_FACTOR * cyl.angular_motion_disc().min(chassis_disc)
}

/// Half extents of a box's world AABB in the plane.
pub fn box_aabb_half_extents(b: &OrientedBox) -> [f64; 2] {
    let (s, c) = b.heading.sin_cos();
    let (hl, hw) = b.half_extents();
    [c.abs() * hl + s.abs() * hw, s.abs() * hl + c.abs() * hw]
}

/// Whether two AABBs given by centre and half extents overlap (touching counts).
pub fn aabb_overlap(ca: Vec2, ha: [f64; 2], cb: Vec2, hb: [f64; 2]) -> bool {
    (ca.x - cb.x).abs() <= ha[0] + hb[0] && (ca.y - cb.y).abs() <= ha[1] + hb[1]
}

/// Distance between a box with rounded vertical edges (its core shrunk by `margin`, grown back by
/// a disc of `margin`: Bullet's box) and a disc of `radius` centred at `c` (0 when they overlap).
pub fn rounded_box_disc_distance(b: &OrientedBox, margin: f64, c: Vec2, radius: f64) -> f64 {
    let l = b.to_local(c);
    let (hl, hw) = b.half_extents();
    let dx = (l.x.abs() - (hl - margin)).max(0.0);
    let dy = (l.y.abs() - (hw - margin)).max(0.0);
    (dx.hypot(dy) - margin - radius).max(0.0)
}

/// Whether `contactTest` on the chassis box `chassis` (at its collision pose) names a vertical
/// cylinder `cyl` standing at `c` turned by `heading`. Bullet 2.84's compound algorithm lets the
/// pair through only if two AABB tests pass, then runs GJK:
/// - in the chassis' frame (`btCompoundCollisionAlgorithm` querying the compound's AABB tree): the
///   box against the AABB of the cylinder's core box turned by the relative heading, plus margin;
/// - in the world frame (`ProcessChildShape`): the box's AABB against the cylinder's;
/// - GJK ([`super::gjk`], Bullet's own iteration from the world axis `(0, 1, 0)`): a contact when
///   the distance it reports is below [`cylinder_contact_distance`]; that distance can be well
///   above the exact one when GJK leaves its loop early, so near the threshold the exact
///   distance is not the answer.
///
/// The first test is what makes a car beside a cone see it only a few millimetres away when the
/// two are turned alike (the core box's AABB then hugs the circle) and up to 0.07 m away at
/// 45 degrees.
pub fn chassis_touches_cylinder(
    chassis: &OrientedBox,
    chassis_disc: f64,
    cyl: &Cylinder,
    c: Vec2,
    heading: f64,
) -> bool {
    let (hl, hw) = chassis.half_extents();
    let local = chassis.to_local(c);
    let e = cyl.aabb_half_extents(heading - chassis.heading);
    if local.x.abs() > hl + e[0] || local.y.abs() > hw + e[1] {
        return false;
    }
    if !aabb_overlap(
        chassis.center,
        box_aabb_half_extents(chassis),
        c,
        cyl.aabb_half_extents(heading),
    ) {
        return false;
    }
    // Well apart (beyond the maximum distance even for the exact distance): no contact.
    if rounded_box_disc_distance(chassis, COLLISION_MARGIN, c, cyl.radius) >= cylinder_contact_distance(cyl, chassis_disc) {
        return false;
    }
    use super::gjk::{gjk_contact, Core, Placed, V3};
    let hw = 0.5 * chassis.width;
    let h = super::geometry::VehicleClass::Default.height();
    let box_margin = safe_margin(hw.min(hl).min(h / 2.0));
    // MetaDrive's chassis box: local x to the right, y forward, lifted by half its height above
    // the body origin, which rests at CHASSIS_REST_Z.
    let a = Placed {
        core: Core::Box { half: V3::new(hw - box_margin, hl - box_margin, h / 2.0 - box_margin) },
        margin: box_margin,
        yaw: chassis.heading - std::f64::consts::FRAC_PI_2,
        origin: V3::new(chassis.center.x, chassis.center.y, CHASSIS_REST_Z + h / 2.0),
    };
    let m = cyl.margin();
    let b = Placed {
        core: Core::CylinderZ { radius: cyl.radius - m, half_height: cyl.height / 2.0 - m },
        margin: m,
        yaw: heading,
        origin: V3::new(c.x, c.y, cyl.height / 2.0),
    };
    gjk_contact(&a, &b, cylinder_contact_distance(cyl, chassis_disc))
}

/// Height of the ego's body origin (the bottom of its chassis box) above the ground when the car
/// rests on its suspension (m). Measured in the real simulator: 0.5372 standing, 0.530 to 0.537
/// driving.
pub const CHASSIS_REST_Z: f64 = 0.537;

/// Gravity of the physics world (m/s^2).
pub const GRAVITY: f64 = 9.81;

/// Height of the bottom of a vehicle's chassis box `physics_steps` physics steps after it was
/// spawned (m). `BaseVehicle.reset` puts the chassis origin, which is the bottom of its box (the
/// box is lifted by half its height), at `height / 2`; the body then falls freely (Bullet's
/// integration: `v += g dt; z -= v dt` per step) until its wheels reach the ground and the
/// suspension holds it, far below any height that matters here. Measured in the real simulator:
/// an XL vehicle (2.8 m tall) reports 1.4 m at reset, 1.361 m after one env step and 1.223 m
/// after two (the reported pose lags the body by a physics step: 4 and 9 physics steps).
pub fn spawned_chassis_bottom(height: f64, physics_steps: usize) -> f64 {
    let n = physics_steps as f64;
    height / 2.0 - GRAVITY * PHYSICS_DT * PHYSICS_DT * n * (n + 1.0) / 2.0
}

/// Whether the lidar's rays (horizontal, at [`super::lidar::RAY_HEIGHT`]) can hit a vehicle
/// `height` tall spawned `physics_steps` physics steps ago: its box must reach down to within
/// [`RAY_HIT_TOLERANCE`] of the rays. Only a vehicle taller than twice the rays' height starts
/// above them: upstream's XL vehicles (2.8 m) cannot be seen at reset nor after one step.
pub fn lidar_reaches_spawned_vehicle(height: f64, physics_steps: usize) -> bool {
    spawned_chassis_bottom(height, physics_steps) - RAY_HIT_TOLERANCE <= super::lidar::RAY_HEIGHT
}

/// Height of a warning triangle (`TrafficWarning.HEIGHT`, m): its cylinder stands on the ground,
/// centred at half its height, so its top is exactly at the lidar rays' height.
pub const WARNING_HEIGHT: f64 = 1.2;
/// `gContactBreakingThreshold` (m), by which `btCollisionWorld::updateAabbs` grows every
/// broad-phase bounding box when a simulation step updates it.
pub const CONTACT_BREAKING_THRESHOLD: f64 = 0.02;

/// Whether the lidar's rays can hit a warning triangle `physics_steps` physics steps after the
/// scenario was spawned. A ray first meets the broad phase: `btRayAabb2` against the object's
/// bounding box, the ray horizontal at 1.2 m. Before the first physics step that box is the one
/// computed when the body was placed, the cylinder's exact extent, whose top is
/// [`WARNING_HEIGHT`] = 1.2 m, the rays' height, to the last bit (0.6f + 0.6f = 1.2f); the slab
/// test of a ray lying in the box's top plane gives an exit distance of 0 (`(max_z - z) *
/// BT_LARGE_FLOAT`) and rejects it. After a step the box has grown by
/// [`CONTACT_BREAKING_THRESHOLD`], the ray passes the broad phase, and the ray-cylinder test
/// reports the hit (the ray lies on the top face, within its 1 cm hit tolerance). So the reset
/// observation never sees a warning triangle and every later one does. Measured in the real
/// simulator: rays cast at 1.2 m through 50 triangles on 90 maps (1000-1059, 1100-1129) miss every one at
/// reset and hit every one after one step; rays at 1.19 m hit them at reset too. Cones and
/// barriers (2 m tall) and vehicles span the rays with room to spare.
pub fn lidar_reaches_warning_triangle(physics_steps: usize) -> bool {
    physics_steps > 0
}

/// Whether a line segment's collision body is built (`TerrainProperty.point_in_map` on its
/// middle).
pub fn in_map_region(p: Vec2) -> bool {
    p.x.abs() <= MAP_REGION_HALF && p.y.abs() <= MAP_REGION_HALF
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_match_the_measured_ones() {
        let (cone, warning) = (CONE, WARNING);
        assert!((cone.margin() - 0.02).abs() < 1e-12);
        assert!((warning.margin() - 0.04).abs() < 1e-12);
        let disc = chassis_angular_motion_disc(4.515, 1.852, 1.19);
        // Measured in the real simulator: the largest reported contact distance 0.0807 (cone),
        // 0.0963 (warning triangle).
        let dc = cylinder_contact_distance(&cone, disc);
        let dw = cylinder_contact_distance(&warning, disc);
        assert!(dc > 0.0807 && dc < 0.082, "{dc}");
        assert!(dw > 0.0963 && dw < 0.1, "{dw}");
        // The triangle turned 1.5408 rad overhangs its circle by 0.0147 in its AABB (measured with
        // the car heading +x: a head-on contact at 0.014 m, none at 0.015 m).
        let e = warning.aabb_half_extents(1.5408)[0] - 0.5;
        assert!((e - 0.0147).abs() < 5e-4, "{e}");
    }

    #[test]
    fn a_spawned_xl_vehicle_is_above_the_rays_for_one_step() {
        // Reported heights measured in the real simulator (the pose lags the body by one
        // physics step): 1.4 m at reset, 1.361 after one env step, 1.223 after two.
        assert!((spawned_chassis_bottom(2.8, 0) - 1.4).abs() < 1e-12);
        assert!((spawned_chassis_bottom(2.8, 4) - 1.361).abs() < 1e-3);
        assert!((spawned_chassis_bottom(2.8, 9) - 1.223).abs() < 1e-3);
        assert!(!lidar_reaches_spawned_vehicle(2.8, 0));
        assert!(!lidar_reaches_spawned_vehicle(2.8, 5));
        assert!(lidar_reaches_spawned_vehicle(2.8, 10));
        for h in [1.19, 1.37, 1.7, 1.85] {
            assert!(lidar_reaches_spawned_vehicle(h, 0), "{h}");
        }
    }

    #[test]
    fn head_on_along_an_axis_the_aabb_decides() {
        let warning = WARNING;
        let disc = chassis_angular_motion_disc(4.515, 1.852, 1.19);
        let c = Vec2::new(10.0, 0.0);
        let at = |gap: f64, heading_deg: f64| {
            let h = heading_deg.to_radians();
            let d = Vec2::from_angle(h);
            let centre = c - d * (0.5 + gap + 2.2575);
            OrientedBox::new(centre, h, 4.515, 1.852)
        };
        assert!(chassis_touches_cylinder(
            &at(0.014, 0.0),
            disc,
            &warning,
            c,
            1.5408
        ));
        assert!(!chassis_touches_cylinder(
            &at(0.015, 0.0),
            disc,
            &warning,
            c,
            1.5408
        ));
        // At 30 degrees GJK decides (Bullet 2.84's contactTestPair, Panda3D 1.10.13, at these
        // poses with the chassis at its resting height: contacts at gaps 0.01 to 0.08, reported
        // 0.0864 at 0.08, none from 0.085, below the exact distance's 0.0985).
        for gap in [0.01, 0.014, 0.015, 0.03, 0.05, 0.06, 0.07, 0.08] {
            assert!(chassis_touches_cylinder(&at(gap, 30.0), disc, &warning, c, 1.5408), "{gap}");
        }
        for gap in [0.085, 0.09, 0.1] {
            assert!(!chassis_touches_cylinder(&at(gap, 30.0), disc, &warning, c, 1.5408), "{gap}");
        }
    }
}
