//! Localisation and route progress of the ego, as MetaDrive's `NodeNetworkNavigation` does it:
//! which lane the ego is on, the reference lanes of the current and next route roads, the two
//! checkpoints of the observation (entries 9..18), and route completion.
//!
//! The per-step work runs on a flat [`LaneTable`] (every lane with its bounding box), built once
//! per map, so localisation costs a handful of bounding-box tests and a few lane projections.

use super::bullet::{in_map_region, LANE_SURFACE_REACH};
use super::geometry::{OrientedBox, Vec2};
use super::lane::{Lane, LaneKind};
use super::map::Map;
use super::network::{LaneIndex, RoadId, DECORATION_START};

/// Distance at which a checkpoint direction is cropped (`NAVI_POINT_DIST`, m).
pub const NAVI_POINT_DIST: f64 = 50.0;
/// How far into the next road the next-road heading is read (`PRE_NOTIFY_DIST`, m).
pub const PRE_NOTIFY_DIST: f64 = 40.0;
/// A checkpoint is passed when the ego is within this far of the next road's start (m).
pub const CKPT_UPDATE_RANGE: f64 = 5.0;
/// `BlockParameterSpace.CURVE` radius maximum, the normaliser of obs entries 11 and 16 (m).
pub const CURVE_RADIUS_MAX: f64 = 60.0;
/// `BlockParameterSpace.CURVE` angle maximum, the normaliser of obs entries 13 and 18 (deg).
pub const CURVE_ANGLE_MAX_DEG: f64 = 135.0;
/// Bullet's default collision margin of convex shapes (m).
pub const BULLET_MARGIN: f64 = super::bullet::COLLISION_MARGIN;
/// Lane polygons are sampled every metre, and arc polygons extend this far past their ends along
/// the end tangents (`POLYGON_SAMPLE_RATE`, m).
const ARC_SURFACE_EXTENSION: f64 = 1.0;

/// One lane of the map with its identity and a bounding box of its surface.
#[derive(Clone, Debug)]
pub struct LaneEntry {
    /// `(from, to, i)`.
    pub index: LaneIndex,
    /// Index of its road in [`LaneTable::roads`].
    pub road: usize,
    /// Position within its road (0 = leftmost).
    pub slot: usize,
    /// The geometry.
    pub lane: Lane,
    /// Axis-aligned bounds `[xmin, ymin, xmax, ymax]` of the surface plus one lane width.
    bounds: [f64; 4],
    /// The lane body of an arc or an extending lane: the convex hull of its polygon
    /// (anticlockwise); `None` for straight lanes, whose hull is their rectangle.
    hull: Option<Vec<Vec2>>,
}

impl LaneEntry {
    fn new(index: LaneIndex, road: usize, slot: usize, lane: &Lane) -> LaneEntry {
        let hull = match lane.kind() {
            LaneKind::Straight => None,
            LaneKind::Circular | LaneKind::Extending(_) => Some(convex_hull(lane_polygon(lane))),
        };
        let mut bounds = lane_bounds(lane);
        if let Some(h) = &hull {
            for p in h {
                bounds[0] = bounds[0].min(p.x - 1.0);
                bounds[1] = bounds[1].min(p.y - 1.0);
                bounds[2] = bounds[2].max(p.x + 1.0);
                bounds[3] = bounds[3].max(p.y + 1.0);
            }
        }
        LaneEntry { index, road, slot, lane: lane.clone(), bounds, hull }
    }

    /// Whether `p` lies on the lane surface, the body MetaDrive's ray localisation hits
    /// (`_construct_lane`): a `BulletConvexHullShape` of the lane's polygon (`lane.polygon`,
    /// sampled every metre while `s < length + 1`, so to `ceil(length)`; arcs add 1 m along the
    /// end tangents), which a ray sees [`LANE_SURFACE_REACH`] beyond it (its 0.04 m margin, and
    /// the ray test's 0.01 m). On an arc the hull also covers the inside of the bend up to the
    /// chord.
    pub fn surface_contains(&self, p: [f64; 2]) -> bool {
        if !self.in_bounds(p, 0.0) {
            return false;
        }
        let m = LANE_SURFACE_REACH;
        if let Some(h) = &self.hull {
            return convex_contains(h, Vec2::from(p), m);
        }
        let (s, lat) = self.lane.local_coordinates(p);
        let l = self.lane.length();
        s >= -m && s <= l.ceil() + m && lat.abs() <= self.lane.width / 2.0 + m
    }

    /// Whether `p` lies within the bounding box grown by `margin`.
    pub fn in_bounds(&self, p: [f64; 2], margin: f64) -> bool {
        let b = &self.bounds;
        p[0] >= b[0] - margin && p[0] <= b[2] + margin && p[1] >= b[1] - margin && p[1] <= b[3] + margin
    }
}

/// `lane.polygon` of an arc or an extending lane, as upstream builds it (the point order does not
/// matter for its convex hull).
fn lane_polygon(lane: &Lane) -> Vec<Vec2> {
    let l = lane.length();
    // np.arange(0, length + 1, 1)
    let n = (l + 1.0).ceil().max(1.0) as usize;
    let longs: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let last = *longs.last().unwrap_or(&0.0);
    let mut out = Vec::with_capacity(2 * n + 4);
    match lane.kind() {
        LaneKind::Circular => {
            let sd = Vec2::from(lane.direction_at(0.0));
            let ed = Vec2::from(lane.direction_at(l));
            let w = lane.width;
            for lat in [w / 2.0, -w / 2.0] {
                for &s in &longs {
                    out.push(Vec2::from(lane.position(s, lat)));
                }
                out.push(Vec2::from(lane.position(0.0, lat)) - sd * ARC_SURFACE_EXTENSION);
                out.push(Vec2::from(lane.position(last, lat)) + ed * ARC_SURFACE_EXTENSION);
            }
        }
        _ => {
            let w = lane.width;
            for &s in &longs {
                out.push(Vec2::from(lane.position(s, -w / 2.0)));
                out.push(Vec2::from(lane.position(s, lane.width_at(s) - w / 2.0)));
            }
        }
    }
    out
}

/// The convex hull of `pts`, anticlockwise (Andrew's monotone chain).
fn convex_hull(mut pts: Vec<Vec2>) -> Vec<Vec2> {
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let mut hull: Vec<Vec2> = Vec::with_capacity(pts.len() + 1);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Vec2>> = if pass == 0 { Box::new(pts.iter()) } else { Box::new(pts.iter().rev()) };
        for &p in iter {
            while hull.len() >= start + 2 && (hull[hull.len() - 1] - hull[hull.len() - 2]).cross(p - hull[hull.len() - 2]) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Whether `p` lies in the convex polygon `hull` (anticlockwise) or within `margin` of it.
fn convex_contains(hull: &[Vec2], p: Vec2, margin: f64) -> bool {
    let n = hull.len();
    let mut inside = true;
    let mut best = f64::INFINITY;
    for i in 0..n {
        let a = hull[i];
        let b = hull[(i + 1) % n];
        let e = b - a;
        if e.cross(p - a) < 0.0 {
            inside = false;
        }
        let t = ((p - a).dot(e) / e.norm_sq().max(1e-300)).clamp(0.0, 1.0);
        best = best.min((p - (a + e * t)).norm());
    }
    inside || best <= margin
}

/// Every lane of a map, flat, with the roads as index ranges.
#[derive(Clone, Debug)]
pub struct LaneTable {
    /// All lanes (decoration lanes excluded).
    pub lanes: Vec<LaneEntry>,
    /// Roads: id and the range of their lanes in `lanes`.
    pub roads: Vec<(RoadId, std::ops::Range<usize>)>,
    /// The decoration lanes (the ramps' merge parts): no road of the route, but upstream builds
    /// their lane bodies and lines like any other lane's.
    pub decorations: Vec<LaneEntry>,
    /// Collision bodies of the continuous and side lines.
    pub lines: Vec<OrientedBox>,
    /// The sidewalks beyond the side lines ([`Sidewalk`]).
    pub sidewalks: Vec<Sidewalk>,
}

impl LaneTable {
    /// Builds the table of `map`'s network.
    pub fn new(map: &Map) -> LaneTable {
        let mut lanes = Vec::new();
        let mut roads = Vec::new();
        let mut decorations = Vec::new();
        for (road, road_lanes) in map.network.roads() {
            if road.from == DECORATION_START {
                decorations.extend(road_lanes.iter().enumerate().map(|(slot, lane)| LaneEntry::new(road.lane(slot), usize::MAX, slot, lane)));
                continue;
            }
            let start = lanes.len();
            for (slot, lane) in road_lanes.iter().enumerate() {
                lanes.push(LaneEntry::new(road.lane(slot), roads.len(), slot, lane));
            }
            roads.push((road, start..lanes.len()));
        }
        let mut lines = line_bodies(&lanes, &roads);
        decoration_line_bodies(&decorations, &mut lines);
        let sidewalks = sidewalks(&lanes, &roads);
        LaneTable { lanes, roads, decorations, lines, sidewalks }
    }

    /// Index of a road, if the map has it.
    pub fn road_index(&self, road: &RoadId) -> Option<usize> {
        self.roads.iter().position(|(r, _)| r == road)
    }

    /// The lanes of road `r` (indices into `lanes`).
    pub fn road_lanes(&self, r: usize) -> std::ops::Range<usize> {
        self.roads[r].1.clone()
    }

    /// Index of a lane.
    pub fn lane_index(&self, index: &LaneIndex) -> Option<usize> {
        let r = self.road_index(&index.road())?;
        let range = self.road_lanes(r);
        (index.id < range.len()).then(|| range.start + index.id)
    }

    /// The lane of a localisation index: `lanes[i]`, or for `i >= lanes.len()` the decoration
    /// lane `decorations[i - lanes.len()]` (see [`LaneTable::localize`]).
    pub fn entry(&self, i: usize) -> &LaneEntry {
        match self.lanes.get(i) {
            Some(e) => e,
            None => &self.decorations[i - self.lanes.len()],
        }
    }

    /// MetaDrive's `ray_localization`: the lanes whose surface holds `p`, nearest (L1 lane
    /// distance) first, keeping only lanes heading the same way as `heading_dir` when
    /// `heading_filter`; and whether `p` is on any lane surface at all. The decoration lanes'
    /// bodies answer the ray like any lane's: they are in the list too, with the indices
    /// `lanes.len() + k` ([`LaneTable::entry`]), and `_get_current_lane` picks one as the
    /// current lane when it is the nearest lane hit and no lane of the current or next route
    /// road is (the ego's centre off the main road, on the ramp's taper: with
    /// `out_of_route_done` such an episode goes on).
    pub fn localize(&self, p: [f64; 2], heading_dir: [f64; 2], heading_filter: bool, out: &mut Vec<(f64, usize)>) -> bool {
        out.clear();
        let mut on_lane = false;
        for (i, e) in self.lanes.iter().chain(self.decorations.iter()).enumerate() {
            if !e.surface_contains(p) {
                continue;
            }
            on_lane = true;
            let (s, _) = e.lane.local_coordinates(p);
            let h = e.lane.heading_at(s);
            if heading_filter && h.cos() * heading_dir[0] + h.sin() * heading_dir[1] <= 0.0 {
                continue;
            }
            out.push((e.lane.distance(p), i));
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
        on_lane
    }

    /// Whether `footprint` touches a continuous, side or guard-rail line (MetaDrive's contact
    /// with the line bodies; touching one is out of road).
    pub fn touches_prohibited_line(&self, footprint: &OrientedBox) -> bool {
        let c = footprint.center;
        let reach = footprint.bounding_radius() + LANE_SEGMENT_LENGTH;
        self.lines.iter().any(|seg| (seg.center - c).norm_sq() <= reach * reach && seg.overlaps_box(footprint))
    }

    /// `crash_sidewalk`: whether `footprint` (the ego's length by width at its reported pose)
    /// touches a sidewalk, as `rect_region_detection` finds it: a box of that footprint swept
    /// down through the sidewalk bodies (`convexSweepTest`). Against the sidewalks' triangle
    /// meshes (no margin) Bullet 2.84 casts with `btContinuousConvexCollision`, which sees the
    /// box with its collision margin (0.04 m) rounding its vertical edges and reports a hit
    /// once the distance drops to [`SWEEP_HIT_DISTANCE`] ([`Sidewalk::touches_rounded_box`]):
    /// a corner reaching a few millimetres into a sidewalk is no hit. Measured in the real
    /// simulator, upstream's own polygons at recorded poses: footprints whose rounded box stays
    /// 6.4 and 9.4 mm off a sidewalk (the plain box 1.4 and 4.5 mm inside it) report none, one
    /// 0.6 mm off (8.2 mm inside) reports a hit.
    pub fn touches_sidewalk(&self, footprint: &OrientedBox) -> bool {
        let m = super::bullet::safe_margin(0.5 * footprint.width.min(footprint.length));
        self.sidewalks.iter().any(|w| w.touches_rounded_box(footprint, m, SWEEP_HIT_DISTANCE))
    }
}

/// `btContinuousConvexCollision`'s hit distance (`radius = 0.001`, m): a cast stops and reports a
/// hit once the shapes are this close.
pub const SWEEP_HIT_DISTANCE: f64 = 0.001;

/// Spacing of a sidewalk polygon's points along its lane (`SIDEWALK_LENGTH`, m).
pub const SIDEWALK_STEP: f64 = 3.0;
/// Gap between the lane edge and the sidewalk (m, `_generate_sidewalk_from_line`'s 0.2).
pub const SIDEWALK_GAP: f64 = 0.2;
/// Sidewalk width (`SIDEWALK_WIDTH`, m).
pub const SIDEWALK_WIDTH: f64 = 2.0;

/// A sidewalk: the body `PGBlock._generate_sidewalk_from_line` builds beyond the right side line
/// (`PGLineType.SIDE`) of each road's last lane, a polygon from `w/2 + 0.2` to `w/2 + 2.2` to
/// the right of the lane, its points every 3 m along it (`np.arange(0, length + 3, 3)`, each
/// capped at `length + 0.1`), clipped to the map region (`TerrainProperty.clip_polygon`), then
/// extruded into a triangle mesh (`_construct_sidewalk`). An arc whose radius is below the
/// sidewalk's outer lateral gets none (upstream warns and skips it).
#[derive(Clone, Debug)]
pub struct Sidewalk {
    /// The polygon (the near edge forward, then the far edge back).
    pub polygon: Vec<Vec2>,
    /// Axis-aligned bounds `[xmin, ymin, xmax, ymax]`.
    bounds: [f64; 4],
}

impl Sidewalk {
    /// The sidewalk of `lane`, if upstream builds one.
    pub fn of_lane(lane: &Lane) -> Option<Sidewalk> {
        let start_lat = lane.width_at(0.0) / 2.0 + SIDEWALK_GAP;
        let side_lat = start_lat + SIDEWALK_WIDTH;
        if lane.radius() != 0.0 && side_lat > lane.radius() {
            return None;
        }
        let l = lane.length();
        // np.arange(0, l + 3, 3): ceil((l + 3) / 3) values.
        let n = ((l + SIDEWALK_STEP) / SIDEWALK_STEP).ceil().max(0.0) as usize;
        let longs: Vec<f64> = (0..n).map(|k| (k as f64 * SIDEWALK_STEP).min(l + 0.1)).collect();
        let mut pts: Vec<Vec2> = longs.iter().map(|&s| Vec2::from(lane.position(s, start_lat))).collect();
        pts.extend(longs.iter().rev().map(|&s| Vec2::from(lane.position(s, side_lat))));
        let polygon = clip_to_map_region(pts);
        if polygon.len() < 3 {
            return None;
        }
        let mut bounds = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
        for p in &polygon {
            bounds = [bounds[0].min(p.x), bounds[1].min(p.y), bounds[2].max(p.x), bounds[3].max(p.y)];
        }
        Some(Sidewalk { polygon, bounds })
    }

    /// Whether the box with its corners rounded by `margin` (Bullet's box: the box shrunk by the
    /// margin, grown back by a disc of that radius) comes within `tol` of the polygon.
    pub fn touches_rounded_box(&self, b: &OrientedBox, margin: f64, tol: f64) -> bool {
        let grown = OrientedBox::new(b.center, b.heading, b.length + 2.0 * tol, b.width + 2.0 * tol);
        if !self.overlaps_box(&grown) {
            return false;
        }
        let inner = OrientedBox::new(b.center, b.heading, b.length - 2.0 * margin, b.width - 2.0 * margin);
        if self.overlaps_box(&inner) {
            return true;
        }
        // Neither holds the other: within margin + tol of the inner box's edges.
        let c = inner.corners();
        let n = self.polygon.len();
        (0..n).any(|i| {
            let (p, q) = (self.polygon[i], self.polygon[(i + 1) % n]);
            (0..4).any(|k| segment_distance(p, q, c[k], c[(k + 1) % 4]) <= margin + tol)
        })
    }

    /// Whether the box and the polygon overlap (touching counts).
    pub fn overlaps_box(&self, b: &OrientedBox) -> bool {
        let r = b.bounding_radius();
        let c = b.center;
        let bb = &self.bounds;
        if c.x + r < bb[0] || c.x - r > bb[2] || c.y + r < bb[1] || c.y - r > bb[3] {
            return false;
        }
        let corners = b.corners();
        let n = self.polygon.len();
        // An edge of the polygon crosses an edge of the box, or one holds a vertex of the other.
        for i in 0..n {
            let (p, q) = (self.polygon[i], self.polygon[(i + 1) % n]);
            for k in 0..4 {
                if segments_intersect(p, q, corners[k], corners[(k + 1) % 4]) {
                    return true;
                }
            }
        }
        b.contains(self.polygon[0]) || point_in_polygon(&self.polygon, c)
    }
}

/// The sidewalks of every road's last lane whose right line is a side line.
fn sidewalks(lanes: &[LaneEntry], roads: &[(RoadId, std::ops::Range<usize>)]) -> Vec<Sidewalk> {
    roads
        .iter()
        .filter_map(|(_, range)| range.clone().last())
        .filter(|&i| lanes[i].lane.line_types[1] == super::lane::LineType::Side)
        .filter_map(|i| Sidewalk::of_lane(&lanes[i].lane))
        .collect()
}

/// Whether segments `ab` and `cd` intersect (touching counts).
fn segments_intersect(a: Vec2, b: Vec2, c: Vec2, d: Vec2) -> bool {
    let (d1, d2) = ((b - a).cross(c - a), (b - a).cross(d - a));
    let (d3, d4) = ((d - c).cross(a - c), (d - c).cross(b - c));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0)) && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0)) {
        return true;
    }
    let on = |p: Vec2, q: Vec2, r: Vec2, cr: f64| cr == 0.0 && r.x >= p.x.min(q.x) && r.x <= p.x.max(q.x) && r.y >= p.y.min(q.y) && r.y <= p.y.max(q.y);
    on(a, b, c, d1) || on(a, b, d, d2) || on(c, d, a, d3) || on(c, d, b, d4)
}

/// Distance between segments `ab` and `cd`.
fn segment_distance(a: Vec2, b: Vec2, c: Vec2, d: Vec2) -> f64 {
    if segments_intersect(a, b, c, d) {
        return 0.0;
    }
    let point_segment = |p: Vec2, a: Vec2, b: Vec2| {
        let e = b - a;
        let t = ((p - a).dot(e) / e.norm_sq().max(1e-300)).clamp(0.0, 1.0);
        (p - (a + e * t)).norm()
    };
    point_segment(a, c, d).min(point_segment(b, c, d)).min(point_segment(c, a, b)).min(point_segment(d, a, b))
}

/// Crossing-number test of `p` in `poly`.
fn point_in_polygon(poly: &[Vec2], p: Vec2) -> bool {
    let n = poly.len();
    let mut inside = false;
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// `pts` clipped to the map region `[-512, 512]^2` (Sutherland-Hodgman; a polygon inside it is
/// returned as is).
fn clip_to_map_region(pts: Vec<Vec2>) -> Vec<Vec2> {
    use super::bullet::MAP_REGION_HALF as H;
    if pts.iter().all(|&p| in_map_region(p)) {
        return pts;
    }
    let mut poly = pts;
    // Each half-plane as (inside test, intersection of a segment with its boundary).
    for (axis, sign) in [(0usize, 1.0f64), (0, -1.0), (1, 1.0), (1, -1.0)] {
        let coord = |p: Vec2| (if axis == 0 { p.x } else { p.y }) * sign;
        let inside = |p: Vec2| coord(p) <= H;
        let mut out = Vec::with_capacity(poly.len() + 4);
        for i in 0..poly.len() {
            let (cur, prev) = (poly[i], poly[(i + poly.len() - 1) % poly.len()]);
            let cut = |a: Vec2, b: Vec2| {
                let t = (H - coord(a)) / (coord(b) - coord(a));
                a + (b - a) * t
            };
            if inside(cur) {
                if !inside(prev) {
                    out.push(cut(prev, cur));
                }
                out.push(cur);
            } else if inside(prev) {
                out.push(cut(prev, cur));
            }
        }
        poly = out;
        if poly.is_empty() {
            break;
        }
    }
    poly
}

/// Length of the segments continuous lines are built from (`LANE_SEGMENT_LENGTH`, m).
pub const LANE_SEGMENT_LENGTH: f64 = 4.0;
/// Width of a line's collision body (`LANE_LINE_WIDTH / 2`: the box half-width is a quarter).
pub const LINE_BODY_WIDTH: f64 = 0.075;

/// The collision bodies of the prohibited lines, as `PGBlock.create_in_world` builds them: the
/// left line of every lane and the right line of each road's last lane, continuous lines cut
/// into chords of 4 m along the lane (`get_polyline(4, +-width/2)`), each a thin box.
fn line_bodies(lanes: &[LaneEntry], roads: &[(RoadId, std::ops::Range<usize>)]) -> Vec<OrientedBox> {
    let mut out = Vec::new();
    for (_, range) in roads {
        for i in range.clone() {
            let lane = &lanes[i].lane;
            let last = i + 1 == range.end;
            for (side, lat) in [(0usize, -lane.width / 2.0), (1, lane.width / 2.0)] {
                if (side == 1 && !last) || !lane.line_types[side].is_prohibited() {
                    continue;
                }
                let l = lane.length();
                let mut pts = Vec::new();
                let mut s = 0.0;
                while s < l {
                    pts.push(lane.position(s, lat));
                    s += LANE_SEGMENT_LENGTH;
                }
                pts.push(lane.position(l, lat));
                push_segments(&pts, &mut out);
            }
        }
    }
    out
}

/// One line body per chord of `pts` (`_construct_continuous_line`), skipping chords whose middle
/// lies outside the map region and empty ones (`_construct_lane_line_segment`).
fn push_segments(pts: &[[f64; 2]], out: &mut Vec<OrientedBox>) {
    for w in pts.windows(2) {
        let (a, b) = (Vec2::from(w[0]), Vec2::from(w[1]));
        let d = b - a;
        let len = d.norm();
        let mid = (a + b) * 0.5;
        if len > 0.0 && in_map_region(mid) {
            out.push(OrientedBox::new(mid, d.angle(), len, LINE_BODY_WIDTH));
        }
    }
}

/// The line bodies of the decoration lanes. Each ramp block's network holds its decoration lane
/// alone on the decoration road, so both its lines are built (`choose_side = [True, True]`): the
/// left one is `NONE`, the right one `CONTINUOUS`, along `ExtendingLane.get_polyline(4, +w/2)`,
/// whose lateral is capped at the lane's edge, `width_at(s) - w/2`: the line runs from the lane's
/// narrow end diagonally across to its full width. With MetaDrive 0.4.3's out-ramp, whose merge
/// part is laid along world +x whatever the road's heading (`create_extension`), that line crosses
/// the main road unless the road heads along +x.
fn decoration_line_bodies(decorations: &[LaneEntry], out: &mut Vec<OrientedBox>) {
    for e in decorations {
        let lane = &e.lane;
        for (side, lateral) in [(0usize, -lane.width / 2.0), (1, lane.width / 2.0)] {
            if !lane.line_types[side].is_prohibited() {
                continue;
            }
            let l = lane.length();
            let mut pts = Vec::new();
            let mut k = 0usize;
            loop {
                let s = k as f64 * LANE_SEGMENT_LENGTH;
                if s >= l {
                    break;
                }
                pts.push(lane.position(s, lateral.min(lane.width_at(s) - lane.width / 2.0)));
                k += 1;
            }
            pts.push(lane.position(l, lateral.min(lane.width_at(l) - lane.width / 2.0)));
            push_segments(&pts, out);
        }
    }
}

fn lane_bounds(lane: &Lane) -> [f64; 4] {
    let mut b = [f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY];
    let w = lane.width;
    let l = lane.length();
    let n = ((l / 2.0).ceil() as usize).max(1);
    for k in 0..=n {
        let s = l * k as f64 / n as f64;
        for lat in [-w, w] {
            let p = lane.position(s, lat);
            b[0] = b[0].min(p[0]);
            b[1] = b[1].min(p[1]);
            b[2] = b[2].max(p[0]);
            b[3] = b[3].max(p[1]);
        }
    }
    let m = ARC_SURFACE_EXTENSION + 1.0;
    [b[0] - m, b[1] - m, b[2] + m, b[3] + m]
}

/// The ego's route progress (`NodeNetworkNavigation` state).
#[derive(Clone, Debug)]
pub struct Navigation {
    /// Route nodes.
    pub checkpoints: Vec<String>,
    /// Road index (in the [`LaneTable`]) of each route road `checkpoints[k] -> checkpoints[k+1]`.
    route_roads: Vec<usize>,
    /// `_target_checkpoints_index`: the current and next route road (equal on the last road).
    target: [usize; 2],
    /// Lane the ego is localised on ([`LaneTable::entry`] index: a decoration lane, the ramps'
    /// taper, is `lanes.len() + k`).
    pub current_lane: usize,
    /// Whether the ego's centre is on some lane surface.
    pub on_lane: bool,
    /// Length of lane 0 over the whole route (m).
    pub total_length: f64,
    /// Distance travelled along the reference lanes (m).
    pub travelled_length: f64,
    last_long_in_ref: f64,
    /// The final lane (rightmost lane of the last road), index into the table.
    pub final_lane: usize,
    scratch: Vec<(f64, usize)>,
}

/// The 5 checkpoint floats of one route road (obs entries 9..13 or 14..18).
pub type CheckpointInfo = [f32; 5];

impl Navigation {
    /// Starts navigation on `spawn_lane` along the map's route (`set_route`).
    pub fn new(table: &LaneTable, map: &Map, spawn_lane: usize) -> Navigation {
        let checkpoints = map.ego.route.checkpoints.clone();
        let route_roads: Vec<usize> = checkpoints
            .windows(2)
            .map(|w| table.road_index(&RoadId::new(w[0].clone(), w[1].clone())).expect("route road in the map"))
            .collect();
        let target = if route_roads.len() <= 1 { [0, 0] } else { [0, 1] };
        let final_lane = table.lane_index(&map.ego.route.final_lane).expect("final lane in the map");
        Navigation {
            checkpoints,
            total_length: map.ego.route.total_length,
            route_roads,
            target,
            current_lane: spawn_lane,
            on_lane: true,
            travelled_length: 0.0,
            last_long_in_ref: 0.0,
            final_lane,
            scratch: Vec::new(),
        }
    }

    /// Road index of the current route road.
    pub fn current_road(&self) -> usize {
        self.route_roads[self.target[0]]
    }

    /// Road index of the next route road (`None` on the last road).
    pub fn next_road(&self) -> Option<usize> {
        (self.target[0] != self.target[1]).then(|| self.route_roads[self.target[1]])
    }

    /// The route roads (table indices) in order.
    pub fn route_roads(&self) -> &[usize] {
        &self.route_roads
    }

    /// Route completion: travelled length over the route's lane-0 length.
    pub fn route_completion(&self) -> f64 {
        self.travelled_length / self.total_length
    }

    /// `update_localization`: localise the ego at `p` with heading vector `dir`, pass
    /// checkpoints, and accumulate the travelled length.
    pub fn update(&mut self, table: &LaneTable, p: [f64; 2], dir: [f64; 2]) {
        // _get_current_lane: a lane of the current road, else of the next road, else the nearest.
        let mut hits = std::mem::take(&mut self.scratch);
        self.on_lane = table.localize(p, dir, true, &mut hits);
        let cur = table.road_lanes(self.current_road());
        let mut lane = hits.iter().map(|h| h.1).find(|i| cur.contains(i));
        if lane.is_none() {
            if let Some(next) = self.next_road() {
                let next = table.road_lanes(next);
                lane = hits.iter().map(|h| h.1).find(|i| next.contains(i));
            }
        }
        if lane.is_none() {
            lane = hits.first().map(|h| h.1);
        }
        self.scratch = hits;
        if let Some(l) = lane {
            self.current_lane = l;
        }
        // _update_target_checkpoints.
        let entry = table.entry(self.current_lane);
        let (long, _) = entry.lane.local_coordinates(p);
        let mut new_target = None;
        if self.target[0] != self.target[1] && long < CKPT_UPDATE_RANGE {
            let start = &entry.index.from;
            let n = self.checkpoints.len();
            if let Some(k) = (self.target[1]..n - 1).find(|&k| &self.checkpoints[k] == start) {
                new_target = Some([k, if k + 1 == n - 1 { k } else { k + 1 }]);
            }
        }
        // Travelled length along the reference lane of the road the ego was on (the switch to
        // the next road happens after this, as upstream).
        let ref_lane = &table.lanes[table.road_lanes(self.current_road()).start].lane;
        let (long_in_ref, _) = ref_lane.local_coordinates(p);
        self.travelled_length += long_in_ref - self.last_long_in_ref;
        self.last_long_in_ref = long_in_ref;
        if let Some(t) = new_target {
            self.target = t;
            let ref_lane = &table.lanes[table.road_lanes(self.current_road()).start].lane;
            self.last_long_in_ref = ref_lane.local_coordinates(p).0;
        }
    }

    /// Number of lanes of the current road (`get_current_lane_num`).
    pub fn lane_num(&self, table: &LaneTable) -> usize {
        table.road_lanes(self.current_road()).len()
    }

    /// Width of the lane the ego is on (`get_current_lane_width`).
    pub fn lane_width(&self, table: &LaneTable) -> f64 {
        table.entry(self.current_lane).lane.width
    }

    /// Reference lane 0 of the current road.
    pub fn ref_lane<'t>(&self, table: &'t LaneTable) -> &'t Lane {
        &table.lanes[table.road_lanes(self.current_road()).start].lane
    }

    /// The last reference lane of the current road (`current_ref_lanes[-1]`).
    pub fn last_ref_lane<'t>(&self, table: &'t LaneTable) -> &'t Lane {
        &table.lanes[table.road_lanes(self.current_road()).end - 1].lane
    }

    /// Whether lane `i` belongs to the current road.
    pub fn on_current_road(&self, table: &LaneTable, i: usize) -> bool {
        table.road_lanes(self.current_road()).contains(&i)
    }

    /// `_get_info_for_checkpoint` for the current road (`next = false`) or the next one (the
    /// current one on the last road): ego->checkpoint vector in the ego frame (cropped to 50 m),
    /// bend radius, direction and angle, each mapped into [0, 1].
    pub fn checkpoint_info(&self, table: &LaneTable, next: bool, p: [f64; 2], heading: f64) -> CheckpointInfo {
        let road = if next { self.next_road().unwrap_or(self.current_road()) } else { self.current_road() };
        let lane = &table.lanes[table.road_lanes(road).start].lane;
        let n = self.lane_num(table) as f64;
        let w = self.lane_width(table);
        let later_middle = (n / 2.0 - 0.5) * w;
        let c = lane.position(lane.length(), later_middle);
        let (mut dx, mut dy) = (c[0] - p[0], c[1] - p[1]);
        let d = dx.hypot(dy);
        if d > NAVI_POINT_DIST {
            dx *= NAVI_POINT_DIST / d;
            dy *= NAVI_POINT_DIST / d;
        }
        let (cs, sn) = (heading.cos(), heading.sin());
        let forward = dx * cs + dy * sn;
        let left = -dx * sn + dy * cs;
        let (mut radius, mut dir, mut angle) = (0.0, 0.0, 0.0);
        if lane.is_circular() {
            radius = lane.radius() / (CURVE_RADIUS_MAX + n * w);
            // upstream: dir = -direction, direction = +1 anticlockwise, -1 clockwise.
            dir = if lane.is_clockwise() { 1.0 } else { -1.0 };
            angle = lane.angle().abs();
        }
        [
            clip01((forward / NAVI_POINT_DIST + 1.0) / 2.0),
            clip01((left / NAVI_POINT_DIST + 1.0) / 2.0),
            clip01(radius),
            clip01((dir + 1.0) / 2.0),
            clip01((angle.to_degrees() / CURVE_ANGLE_MAX_DEG + 1.0) / 2.0),
        ]
    }
}

/// Clip to [0, 1] as f32.
pub fn clip01(x: f64) -> f32 {
    x.clamp(0.0, 1.0) as f32
}
