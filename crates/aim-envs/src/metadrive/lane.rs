//! Straight and circular lanes in longitudinal/lateral coordinates, with MetaDrive's conventions
//! (`component/lane/{straight_lane,circular_lane,extension_lane}.py`).
//!
//! World frame: x forward at the spawn, y to the left (MetaDrive 0.4's right-handed frame), angles
//! in radians anticlockwise from +x. A lane's longitudinal coordinate `s` runs from 0 at its start
//! to [`Lane::length`] at its end (metres, along the centre line); its lateral coordinate is
//! positive to the **right** of the driving direction. Line types are given as `[left, right]`.

use std::f64::consts::PI;

/// The kind of line painted on one side of a lane (MetaDrive's `PGLineType`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LineType {
    /// No line (`UNKNOWN_LINE`), e.g. inside intersections.
    None,
    /// Broken white line (`ROAD_LINE_BROKEN_SINGLE_WHITE`): may be crossed.
    Broken,
    /// Continuous line (`ROAD_LINE_SOLID_SINGLE_WHITE`); yellow when it is the centre line (see
    /// [`LineColor`]). Touching it counts as out of road.
    Continuous,
    /// Road edge with a sidewalk beyond it (`ROAD_EDGE_BOUNDARY`, `PGLineType.SIDE`).
    Side,
    /// Guard rail (`GUARDRAIL`); unused by the procedural blocks.
    Guardrail,
}

impl LineType {
    /// The name MetaDrive (and the fixtures) use for this line type.
    pub fn fixture_name(self) -> &'static str {
        match self {
            LineType::None => "UNKNOWN_LINE",
            LineType::Broken => "ROAD_LINE_BROKEN_SINGLE_WHITE",
            LineType::Continuous => "ROAD_LINE_SOLID_SINGLE_WHITE",
            LineType::Side => "ROAD_EDGE_BOUNDARY",
            LineType::Guardrail => "GUARDRAIL",
        }
    }

    /// Parses a fixture name (see [`LineType::fixture_name`]).
    pub fn from_fixture_name(name: &str) -> Option<LineType> {
        Some(match name {
            "UNKNOWN_LINE" => LineType::None,
            "ROAD_LINE_BROKEN_SINGLE_WHITE" => LineType::Broken,
            "ROAD_LINE_SOLID_SINGLE_WHITE" => LineType::Continuous,
            "ROAD_EDGE_BOUNDARY" => LineType::Side,
            "GUARDRAIL" => LineType::Guardrail,
            _ => return None,
        })
    }

    /// Whether touching this line ends an episode (`PGLineType.prohibit`: continuous or side).
    pub fn is_prohibited(self) -> bool {
        matches!(self, LineType::Continuous | LineType::Side)
    }
}

/// The colour of a lane line (`PGLineColor`): the centre line (left line of lane 0) is yellow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum LineColor {
    /// `(1, 1, 1, 1)`.
    Grey,
    /// `(1.0, 0.7843137254901961, 0.0, 1)`.
    Yellow,
}

impl LineColor {
    /// The colour as MetaDrive prints it (and as the fixtures store it).
    pub fn fixture_name(self) -> &'static str {
        match self {
            LineColor::Grey => "(1, 1, 1, 1)",
            LineColor::Yellow => "(1.0, 0.7843137254901961, 0.0, 1)",
        }
    }

    /// Parses a fixture colour string.
    pub fn from_fixture_name(name: &str) -> Option<LineColor> {
        match name {
            "(1, 1, 1, 1)" => Some(LineColor::Grey),
            "(1.0, 0.7843137254901961, 0.0, 1)" => Some(LineColor::Yellow),
            _ => None,
        }
    }
}

/// How an extending (ramp merge) lane's width varies along it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ExtensionDirection {
    /// Width grows linearly from 0 at the start to `width` at the end.
    Extend,
    /// Width shrinks linearly from `width` at the start to 0 at the end.
    Shrink,
}

/// The shape of a lane, as stored in the fixtures (`kind`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LaneKind {
    /// A straight segment.
    Straight,
    /// A circular arc.
    Circular,
    /// A straight decoration lane of varying width (ramp merge part, never driven on by the route).
    Extending(ExtensionDirection),
}

#[derive(Clone, Debug, PartialEq)]
enum Geometry {
    Straight {
        start: [f64; 2],
        end: [f64; 2],
        length: f64,
        heading: f64,
        direction: [f64; 2],
        direction_lateral: [f64; 2],
        extension: Option<ExtensionDirection>,
    },
    Circular {
        center: [f64; 2],
        radius: f64,
        start_phase: f64,
        angle: f64,
        clockwise: bool,
        end_phase: f64,
        /// -1 clockwise, +1 anticlockwise.
        direction: f64,
        length: f64,
    },
}

/// One lane: its centre-line geometry, width (m), line types and colours `[left, right]`, and the
/// speed limit MetaDrive assigns (m/s; 1000 = none).
#[derive(Clone, Debug, PartialEq)]
pub struct Lane {
    geometry: Geometry,
    /// Nominal width in metres (an extending lane's width at its wide end).
    pub width: f64,
    /// `[left, right]` line types.
    pub line_types: [LineType; 2],
    /// `[left, right]` line colours.
    pub line_colors: [LineColor; 2],
    /// Speed limit in m/s as MetaDrive sets it (1000 for plain straight lanes, 20 for bends made by
    /// `create_bend_straight`, 12 on ramps).
    pub speed_limit: f64,
}

/// `wrap_to_pi` as MetaDrive computes it: `x % 2pi`, minus `2pi` when above `pi`; result in
/// `(-pi, pi]`.
pub fn wrap_to_pi(x: f64) -> f64 {
    let two_pi = 2.0 * PI;
    let mut a = py_mod(x, two_pi);
    if a > PI {
        a -= two_pi;
    }
    a
}

/// Python's float `%` (result has the sign of the divisor).
pub(crate) fn py_mod(a: f64, b: f64) -> f64 {
    let m = a % b;
    if m != 0.0 && ((b < 0.0) != (m < 0.0)) {
        m + b
    } else {
        m
    }
}

/// Python's float `//`.
pub(crate) fn py_floordiv(a: f64, b: f64) -> f64 {
    let m = a % b;
    let mut div = (a - m) / b;
    if m != 0.0 && ((b < 0.0) != (m < 0.0)) {
        div -= 1.0;
    }
    if div != 0.0 {
        let mut f = div.floor();
        if div - f > 0.5 {
            f += 1.0;
        }
        f
    } else {
        0.0f64.copysign(a / b)
    }
}

fn norm(x: f64, y: f64) -> f64 {
    (x * x + y * y).sqrt()
}

impl Lane {
    /// A straight lane from `start` to `end` (speed limit 1000).
    pub fn straight(start: [f64; 2], end: [f64; 2], width: f64, line_types: [LineType; 2]) -> Lane {
        Lane {
            geometry: straight_geometry(start, end, None),
            width,
            line_types,
            line_colors: [LineColor::Grey; 2],
            speed_limit: 1000.0,
        }
    }

    /// An extending (variable-width) straight lane, MetaDrive's `ExtendingLane` (speed limit 20).
    pub fn extending(
        direction: ExtensionDirection,
        start: [f64; 2],
        end: [f64; 2],
        width: f64,
        line_types: [LineType; 2],
    ) -> Lane {
        Lane {
            geometry: straight_geometry(start, end, Some(direction)),
            width,
            line_types,
            line_colors: [LineColor::Grey; 2],
            speed_limit: 20.0,
        }
    }

    /// A circular lane around `center` with centre-line `radius` (m), starting at polar angle
    /// `start_phase` (wrapped to `(-pi, pi]`) and sweeping `angle` (> 0, rad) clockwise or
    /// anticlockwise (speed limit 1000).
    pub fn circular(
        center: [f64; 2],
        radius: f64,
        start_phase: f64,
        angle: f64,
        clockwise: bool,
        width: f64,
        line_types: [LineType; 2],
    ) -> Lane {
        let start_phase = wrap_to_pi(start_phase);
        let end_phase = start_phase + if clockwise { -angle } else { angle };
        let length = (radius * (end_phase - start_phase)).abs();
        Lane {
            geometry: Geometry::Circular {
                center,
                radius,
                start_phase,
                angle,
                clockwise,
                end_phase,
                direction: if clockwise { -1.0 } else { 1.0 },
                length,
            },
            width,
            line_types,
            line_colors: [LineColor::Grey; 2],
            speed_limit: 1000.0,
        }
    }

    /// The lane's shape.
    pub fn kind(&self) -> LaneKind {
        match &self.geometry {
            Geometry::Straight {
                extension: Some(d), ..
            } => LaneKind::Extending(*d),
            Geometry::Straight { .. } => LaneKind::Straight,
            Geometry::Circular { .. } => LaneKind::Circular,
        }
    }

    /// Whether the lane is a circular arc.
    pub fn is_circular(&self) -> bool {
        matches!(self.geometry, Geometry::Circular { .. })
    }

    /// Length of the centre line in metres.
    pub fn length(&self) -> f64 {
        match &self.geometry {
            Geometry::Straight { length, .. } | Geometry::Circular { length, .. } => *length,
        }
    }

    /// Width at longitudinal `s` (constant except for extending lanes).
    pub fn width_at(&self, s: f64) -> f64 {
        match &self.geometry {
            Geometry::Straight {
                extension: Some(ExtensionDirection::Extend),
                length,
                ..
            } => s / length * self.width,
            Geometry::Straight {
                extension: Some(ExtensionDirection::Shrink),
                length,
                ..
            } => self.width - s / length * self.width,
            _ => self.width,
        }
    }

    /// Centre-line start point (`position(0, 0)`; for straight lanes the stored `start`).
    pub fn start(&self) -> [f64; 2] {
        match &self.geometry {
            Geometry::Straight { start, .. } => *start,
            Geometry::Circular { .. } => self.position(0.0, 0.0),
        }
    }

    /// Centre-line end point (`position(length, 0)`; for straight lanes the stored `end`).
    pub fn end(&self) -> [f64; 2] {
        match &self.geometry {
            Geometry::Straight { end, .. } => *end,
            Geometry::Circular { length, .. } => self.position(*length, 0.0),
        }
    }

    /// Arc radius in metres; 0 for straight lanes (as `PGLane.radius`).
    pub fn radius(&self) -> f64 {
        match &self.geometry {
            Geometry::Circular { radius, .. } => *radius,
            _ => 0.0,
        }
    }

    /// Arc centre, `None` for straight lanes.
    pub fn center(&self) -> Option<[f64; 2]> {
        match &self.geometry {
            Geometry::Circular { center, .. } => Some(*center),
            _ => None,
        }
    }

    /// Arc start phase (polar angle of the start around the centre, in `(-pi, pi]`); `None` for
    /// straight lanes.
    pub fn start_phase(&self) -> Option<f64> {
        match &self.geometry {
            Geometry::Circular { start_phase, .. } => Some(*start_phase),
            _ => None,
        }
    }

    /// Arc end phase, `start_phase -/+ angle` (not wrapped); `None` for straight lanes.
    pub fn end_phase(&self) -> Option<f64> {
        match &self.geometry {
            Geometry::Circular { end_phase, .. } => Some(*end_phase),
            _ => None,
        }
    }

    /// Arc sweep in radians (> 0); 0 for straight lanes.
    pub fn angle(&self) -> f64 {
        match &self.geometry {
            Geometry::Circular { angle, .. } => *angle,
            _ => 0.0,
        }
    }

    /// Whether an arc turns clockwise (to the right); false for straight lanes.
    pub fn is_clockwise(&self) -> bool {
        matches!(
            self.geometry,
            Geometry::Circular {
                clockwise: true,
                ..
            }
        )
    }

    /// Unit lateral direction of a straight lane (to the right of its heading).
    pub fn direction_lateral(&self) -> Option<[f64; 2]> {
        match &self.geometry {
            Geometry::Straight {
                direction_lateral, ..
            } => Some(*direction_lateral),
            _ => None,
        }
    }

    /// World position of lane coordinates (`s` metres along, `lateral` metres to the right).
    pub fn position(&self, s: f64, lateral: f64) -> [f64; 2] {
        match &self.geometry {
            Geometry::Straight {
                start,
                direction,
                direction_lateral,
                ..
            } => [
                start[0] + s * direction[0] + lateral * direction_lateral[0],
                start[1] + s * direction[1] + lateral * direction_lateral[1],
            ],
            Geometry::Circular {
                center,
                radius,
                start_phase,
                direction,
                ..
            } => {
                let phi = direction * s / radius + start_phase;
                let r = radius + lateral * direction;
                [center[0] + r * phi.cos(), center[1] + r * phi.sin()]
            }
        }
    }

    /// Heading (rad, anticlockwise from +x) of the lane at `s`; not wrapped on arcs.
    pub fn heading_at(&self, s: f64) -> f64 {
        match &self.geometry {
            Geometry::Straight { heading, .. } => *heading,
            Geometry::Circular {
                start_phase,
                direction,
                radius,
                ..
            } => {
                let phi = direction * s / radius + start_phase;
                phi + PI / 2.0 * direction
            }
        }
    }

    /// Unit heading vector at `s`.
    pub fn direction_at(&self, s: f64) -> [f64; 2] {
        let h = self.heading_at(s);
        [h.cos(), h.sin()]
    }

    /// Lane coordinates `(s, lateral)` of a world point (MetaDrive's `local_coordinates`; on
    /// arcs `s` may be negative or exceed the length for points beyond the ends).
    pub fn local_coordinates(&self, p: [f64; 2]) -> (f64, f64) {
        match &self.geometry {
            Geometry::Straight {
                start,
                direction,
                direction_lateral,
                ..
            } => {
                let dx = p[0] - start[0];
                let dy = p[1] - start[1];
                (
                    dx * direction[0] + dy * direction[1],
                    dx * direction_lateral[0] + dy * direction_lateral[1],
                )
            }
            Geometry::Circular {
                center,
                radius,
                start_phase,
                clockwise,
                end_phase,
                direction,
                length,
                ..
            } => {
                let dx = p[0] - center[0];
                let dy = p[1] - center[1];
                let abs_phase = wrap_to_pi(dy.atan2(dx));
                let sp = wrap_to_pi(*start_phase);
                let ep = wrap_to_pi(*end_phase);
                let d_start = wrap_to_pi(abs_phase - sp).abs();
                let d_end = wrap_to_pi(abs_phase - ep).abs();
                let s = if d_start > d_end {
                    let diff = if *clockwise {
                        end_phase - abs_phase
                    } else {
                        abs_phase - end_phase
                    };
                    wrap_to_pi(diff) * radius + length
                } else {
                    let diff = if *clockwise {
                        start_phase - abs_phase
                    } else {
                        abs_phase - start_phase
                    };
                    wrap_to_pi(diff) * radius
                };
                let lateral = direction * (norm(dx, dy) - radius);
                (s, lateral)
            }
        }
    }

    /// MetaDrive's L1 lane distance: `|lateral|` plus how far `s` lies outside `[0, length]`.
    pub fn distance(&self, p: [f64; 2]) -> f64 {
        let (s, r) = self.local_coordinates(p);
        let a = s - self.length();
        let b = -s;
        r.abs() + a.max(0.0) + b.max(0.0)
    }

    /// Whether a point lies on the lane surface: `0 <= s <= length` and `|lateral| <= width(s)/2`.
    pub fn on_lane(&self, p: [f64; 2]) -> bool {
        self.on_lane_with_margin(p, 0.0)
    }

    /// [`Lane::on_lane`] with the half width enlarged by `margin` metres (may be negative).
    pub fn on_lane_with_margin(&self, p: [f64; 2], margin: f64) -> bool {
        let (s, r) = self.local_coordinates(p);
        (0.0..=self.length()).contains(&s) && r.abs() <= self.width_at(s) / 2.0 + margin
    }

    /// Points every `interval` metres along the lane at `lateral`, plus the end point
    /// (`get_polyline`).
    pub fn polyline(&self, interval: f64, lateral: f64) -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        let len = self.length();
        let mut i = 0usize;
        loop {
            let s = i as f64 * interval;
            if s >= len {
                break;
            }
            out.push(self.position(s, lateral));
            i += 1;
        }
        out.push(self.position(len, lateral));
        out
    }

    /// A copy of a straight lane moved to new endpoints, keeping the cached length, heading and
    /// directions of the original, exactly as `CreateRoadFrom` does by assigning `start`/`end`
    /// without `update_properties()`. Circular lanes are returned unchanged.
    pub(crate) fn with_start_end_keep_props(&self, start: [f64; 2], end: [f64; 2]) -> Lane {
        let mut l = self.clone();
        if let Geometry::Straight {
            start: s, end: e, ..
        } = &mut l.geometry
        {
            *s = start;
            *e = end;
        }
        l
    }

    /// A copy of a straight lane with new endpoints and recomputed properties
    /// (`update_properties()`).
    pub(crate) fn with_start_end(&self, start: [f64; 2], end: [f64; 2]) -> Lane {
        let mut l = self.clone();
        let ext = match &self.geometry {
            Geometry::Straight { extension, .. } => *extension,
            Geometry::Circular { .. } => return l,
        };
        l.geometry = straight_geometry(start, end, ext);
        l
    }

    /// A copy of a circular lane with a new radius (`update_properties()`: length recomputed,
    /// phases kept). Straight lanes are returned unchanged.
    pub(crate) fn with_radius(&self, new_radius: f64) -> Lane {
        let mut l = self.clone();
        if let Geometry::Circular {
            radius,
            start_phase,
            end_phase,
            length,
            ..
        } = &mut l.geometry
        {
            *radius = new_radius;
            *length = (new_radius * (*end_phase - *start_phase)).abs();
        }
        l
    }

    /// Points used by MetaDrive's `get_lanes_bounding_box` for one side of a road.
    pub(crate) fn contour_points(
        &self,
        lateral_dir: f64,
        extra_lateral: f64,
        out: &mut Vec<[f64; 2]>,
    ) {
        let len = self.length();
        out.push(self.position(0.1, lateral_dir * (self.width / 2.0 + extra_lateral)));
        out.push(self.position(len - 0.1, lateral_dir * (self.width / 2.0 + extra_lateral)));
        if let Geometry::Circular {
            center,
            radius,
            start_phase,
            clockwise,
            end_phase,
            direction,
            ..
        } = &self.geometry
        {
            let pi_2 = PI / 2.0;
            let mut sp = py_floordiv(*start_phase, pi_2) * pi_2;
            if *clockwise {
                sp += pi_2;
            }
            for k in 0..4 {
                let phi = sp + k as f64 * pi_2 * direction;
                if direction * phi > direction * end_phase {
                    break;
                }
                let r = radius - lateral_dir * (self.width / 2.0 + extra_lateral) * direction;
                out.push([center[0] + r * phi.cos(), center[1] + r * phi.sin()]);
            }
        }
    }
}

fn straight_geometry(
    start: [f64; 2],
    end: [f64; 2],
    extension: Option<ExtensionDirection>,
) -> Geometry {
    let dx = end[0] - start[0];
    let dy = end[1] - start[1];
    let length = norm(dx, dy);
    let direction = [dx / length, dy / length];
    Geometry::Straight {
        start,
        end,
        length,
        heading: dy.atan2(dx),
        direction,
        direction_lateral: [direction[1], -direction[0]],
        extension,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const B: [LineType; 2] = [LineType::Broken, LineType::Broken];

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn straight_lateral_is_right() {
        let l = Lane::straight([0.0, 0.0], [10.0, 0.0], 3.5, B);
        let p = l.position(5.0, 1.0);
        assert!(close(p[0], 5.0) && close(p[1], -1.0));
        let (s, r) = l.local_coordinates([3.0, 2.0]);
        assert!(close(s, 3.0) && close(r, -2.0));
        assert!(l.on_lane([3.0, 1.7]));
        assert!(!l.on_lane([3.0, 1.8]));
        assert!(!l.on_lane([-0.1, 0.0]));
        assert!(close(l.distance([12.0, 1.0]), 3.0));
    }

    #[test]
    fn straight_round_trip() {
        let l = Lane::straight([1.0, 2.0], [-20.0, 30.0], 3.5, B);
        for &(s, r) in &[(0.0, 0.0), (3.0, -1.5), (17.2, 1.7), (40.0, 0.3)] {
            let (s2, r2) = l.local_coordinates(l.position(s, r));
            assert!(close(s, s2) && close(r, r2), "{s} {r} -> {s2} {r2}");
        }
    }

    #[test]
    fn clockwise_arc() {
        // Right turn from heading +x at (0, 0): centre below.
        let l = Lane::circular([0.0, -10.0], 10.0, PI / 2.0, PI / 2.0, true, 3.5, B);
        assert!(close(l.length(), 10.0 * PI / 2.0));
        let p0 = l.position(0.0, 0.0);
        assert!(close(p0[0], 0.0) && close(p0[1], 0.0));
        assert!(close(l.heading_at(0.0), 0.0));
        let pe = l.end();
        assert!(close(pe[0], 10.0) && close(pe[1], -10.0));
        assert!(close(l.heading_at(l.length()), -PI / 2.0));
        // Positive lateral = right = towards the centre.
        let p = l.position(0.0, 1.0);
        assert!(close(p[1], -1.0));
        for &(s, r) in &[(0.0, 0.0), (3.0, -1.5), (12.0, 1.7), (15.0, 0.3)] {
            let (s2, r2) = l.local_coordinates(l.position(s, r));
            assert!(close(s, s2) && close(r, r2), "{s} {r} -> {s2} {r2}");
        }
    }

    #[test]
    fn anticlockwise_arc() {
        // Left turn from heading +x at (0, 0): centre above.
        let l = Lane::circular([0.0, 10.0], 10.0, -PI / 2.0, PI / 3.0, false, 3.5, B);
        assert!(close(l.heading_at(0.0), 0.0));
        let s = l.length() / 2.0;
        assert!(close(l.heading_at(s), PI / 6.0));
        let p = l.position(0.0, 1.0);
        assert!(
            close(p[1], -1.0),
            "right of a left turn is away from the centre"
        );
        for &(s, r) in &[(0.0, 0.0), (3.0, -1.5), (9.0, 1.7)] {
            let (s2, r2) = l.local_coordinates(l.position(s, r));
            assert!(close(s, s2) && close(r, r2), "{s} {r} -> {s2} {r2}");
        }
        // A point before the start has negative s.
        let (s_before, _) = l.local_coordinates([-2.0, 0.0]);
        assert!(s_before < 0.0);
    }

    #[test]
    fn arc_across_pi() {
        // Start phase near pi, anticlockwise through the +-pi cut.
        let l = Lane::circular([0.0, 0.0], 20.0, 3.0, 1.0, false, 3.5, B);
        for &(s, r) in &[(0.5, 0.0), (10.0, 1.0), (19.5, -1.0)] {
            let (s2, r2) = l.local_coordinates(l.position(s, r));
            assert!(
                (s - s2).abs() < 1e-9 && (r - r2).abs() < 1e-9,
                "{s} {r} -> {s2} {r2}"
            );
        }
    }

    #[test]
    fn wrap() {
        assert!(close(wrap_to_pi(3.0 * PI / 2.0), -PI / 2.0));
        assert!(close(wrap_to_pi(-3.0 * PI / 2.0), PI / 2.0));
        assert!(close(wrap_to_pi(PI), PI));
        assert_eq!(py_floordiv(-0.5, 1.0), -1.0);
        assert_eq!(py_floordiv(3.5, 1.0), 3.0);
    }

    #[test]
    fn extending_width() {
        let l = Lane::extending(ExtensionDirection::Extend, [0.0, 0.0], [10.0, 0.0], 3.5, B);
        assert!(close(l.width_at(5.0), 1.75));
        let l = Lane::extending(ExtensionDirection::Shrink, [0.0, 0.0], [10.0, 0.0], 3.5, B);
        assert!(close(l.width_at(0.0), 3.5));
    }

    #[test]
    fn names_round_trip() {
        for t in [
            LineType::None,
            LineType::Broken,
            LineType::Continuous,
            LineType::Side,
            LineType::Guardrail,
        ] {
            assert_eq!(LineType::from_fixture_name(t.fixture_name()), Some(t));
        }
        for c in [LineColor::Grey, LineColor::Yellow] {
            assert_eq!(LineColor::from_fixture_name(c.fixture_name()), Some(c));
        }
    }
}
