//! Top-down pictures of a MetaDrive map and what is on it, drawn by hand into an [`RgbImage`].
//!
//! Frame: the world frame of [`super::lane`] (x forward at the spawn, y to the left, metres) seen
//! from above with north up: world +x is image right and world +y is image **up**, so a left turn
//! on the road is a left turn in the picture. The picture covers every lane (and the 2.2 m strip
//! beyond side lines) plus [`MARGIN`] metres; see [`View`].
//!
//! Layers, bottom to top: grass; sidewalks (a strip beyond each side line, as upstream's
//! `_generate_sidewalk_from_line`, without its 0.2 m gap); asphalt, each lane filled as a strip of
//! quadrilaterals along its centre line between its two edges (an extending ramp lane between
//! `-width/2` and `width_at(s) - width/2`, as upstream's `ExtendingLane.polygon`); the route's
//! roads in a tinted asphalt; lane lines as upstream builds them in `create_in_world` (the left
//! line of every lane and the right line of a road's last lane: broken white in 2 m dashes with
//! 2 m gaps, continuous white, the yellow centre line, side lines white, guard rails grey); a
//! chequered band across the end of the route's last road (the destination); the trajectory;
//! cones (orange discs), warning triangles (red) and barriers (red-orange boxes); vehicles as
//! filled rotated boxes with a dark outline and a windscreen stripe at the front; the legend.
//!
//! Lines and small objects are drawn at least about 1 px wide whatever the scale; nothing is
//! anti-aliased. A pixel belongs to a shape when its centre lies inside (edges included), so
//! neighbouring strips leave no seams.

use super::geometry::{
    Obstacle, ObstacleKind, OrientedBox, Shape, Vec2, VehicleClass, CONE_RADIUS, WARNING_RADIUS,
};
use super::lane::{Lane, LaneKind, LineColor, LineType};
use super::map::Map;
use super::network::RoadId;

pub use crate::image::RgbImage;

/// Metres of grass around the outermost lane edges (sidewalks included).
pub const MARGIN: f64 = 10.0;
/// Width of the sidewalk strip drawn beyond a side line (m): upstream's `SIDEWALK_WIDTH` (2 m)
/// plus its 0.2 m offset from the line.
pub const SIDEWALK_WIDTH: f64 = 2.2;
/// Painted width of lane lines (m), upstream's `LANE_LINE_WIDTH`; drawn at least 1 px wide.
pub const LINE_WIDTH: f64 = 0.15;
/// Length of one dash of a broken line, and of the gap after it (m): upstream samples the line
/// every 2 m and paints every other interval.
pub const DASH_LENGTH: f64 = 2.0;
/// Depth of the chequered destination band along the road (m).
pub const DESTINATION_DEPTH: f64 = 3.0;
/// Width of the trajectory polyline (m); drawn at least 2 px wide.
pub const TRAJECTORY_WIDTH: f64 = 0.4;
/// Largest picture side in pixels; a finer scale is reduced to fit.
pub const MAX_SIDE: usize = 8192;

/// The colours used, as RGB.
pub mod palette {
    /// Background.
    pub const GRASS: [u8; 3] = [104, 140, 76];
    /// Sidewalk strips beyond side lines.
    pub const SIDEWALK: [u8; 3] = [196, 192, 182];
    /// Lane surface.
    pub const ASPHALT: [u8; 3] = [72, 72, 76];
    /// Lane surface of the route's roads.
    pub const ROUTE: [u8; 3] = [84, 96, 140];
    /// Broken and continuous white lines, side lines.
    pub const WHITE_LINE: [u8; 3] = [240, 240, 240];
    /// The centre line (MetaDrive's `PGLineColor.YELLOW`, (1.0, 0.784, 0.0)).
    pub const YELLOW_LINE: [u8; 3] = [255, 200, 0];
    /// Guard rails.
    pub const GUARDRAIL: [u8; 3] = [150, 150, 150];
    /// Traffic cones.
    pub const CONE: [u8; 3] = [255, 140, 0];
    /// Warning triangles (with a white centre).
    pub const WARNING: [u8; 3] = [220, 20, 20];
    /// Barriers.
    pub const BARRIER: [u8; 3] = [235, 70, 20];
    /// The ego vehicle.
    pub const EGO: [u8; 3] = [0, 200, 255];
    /// Moving traffic.
    pub const TRAFFIC: [u8; 3] = [250, 215, 50];
    /// Traffic waiting for its trigger (parked).
    pub const PARKED: [u8; 3] = [222, 222, 222];
    /// Broken-down (accident) vehicles.
    pub const BROKEN_DOWN: [u8; 3] = [150, 60, 170];
    /// Vehicle outlines and the windscreen stripe's shade.
    pub const OUTLINE: [u8; 3] = [20, 20, 20];
    /// The trajectory.
    pub const TRAJECTORY: [u8; 3] = [255, 0, 220];
    /// Dark squares of the destination band (the others are [`WHITE_LINE`]).
    pub const CHECKER: [u8; 3] = [10, 10, 10];
    /// Legend background.
    pub const LEGEND_BG: [u8; 3] = [250, 250, 245];
    /// Legend text and frame.
    pub const TEXT: [u8; 3] = [20, 20, 20];
}

/// What a drawn vehicle is; decides its colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum VehicleKind {
    /// The agent's car ([`palette::EGO`]).
    Ego,
    /// Traffic that is driving ([`palette::TRAFFIC`]).
    Traffic,
    /// Traffic parked until the ego enters its trigger road ([`palette::PARKED`]).
    Parked,
    /// A broken-down car of an accident scene ([`palette::BROKEN_DOWN`]).
    BrokenDown,
}

impl VehicleKind {
    /// The fill colour.
    pub fn color(self) -> [u8; 3] {
        match self {
            VehicleKind::Ego => palette::EGO,
            VehicleKind::Traffic => palette::TRAFFIC,
            VehicleKind::Parked => palette::PARKED,
            VehicleKind::BrokenDown => palette::BROKEN_DOWN,
        }
    }

    fn label(self) -> &'static str {
        match self {
            VehicleKind::Ego => "EGO",
            VehicleKind::Traffic => "TRAFFIC",
            VehicleKind::Parked => "PARKED TRAFFIC",
            VehicleKind::BrokenDown => "BROKEN-DOWN CAR",
        }
    }
}

/// A vehicle to draw: its footprint (a box, length along the heading) and kind.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneVehicle {
    /// What it is.
    pub kind: VehicleKind,
    /// Its footprint in world coordinates (m, rad).
    pub footprint: OrientedBox,
}

impl SceneVehicle {
    /// A vehicle of `class` centred at `center` (m) with `heading` (rad, anticlockwise from +x).
    pub fn new(kind: VehicleKind, class: VehicleClass, center: [f64; 2], heading: f64) -> Self {
        SceneVehicle {
            kind,
            footprint: OrientedBox::new(
                Vec2::new(center[0], center[1]),
                heading,
                class.length(),
                class.width(),
            ),
        }
    }
}

/// Everything a picture shows: plain inputs, no simulation state.
#[derive(Clone, Debug)]
pub struct Scene<'a> {
    /// The map: lanes, line types, route and destination (`map.ego.route`).
    pub map: &'a Map,
    /// Static objects: cones, warning triangles, barriers (an obstacle of vehicle kind is drawn
    /// as a broken-down car).
    pub objects: Vec<Obstacle>,
    /// Vehicles, drawn in order (draw the ego last to keep it on top).
    pub vehicles: Vec<SceneVehicle>,
    /// A path to draw (world points, m), e.g. the ego's positions over an episode.
    pub trajectory: Option<Vec<[f64; 2]>>,
    /// Whether to draw a legend (colour swatches with labels, no title) in the top-left corner.
    pub legend: bool,
}

impl<'a> Scene<'a> {
    /// The bare map: no objects, vehicles, trajectory or legend.
    pub fn new(map: &'a Map) -> Scene<'a> {
        Scene {
            map,
            objects: Vec::new(),
            vehicles: Vec::new(),
            trajectory: None,
            legend: false,
        }
    }

    /// The map as it is after reset, from what it records: its static objects (recorded
    /// vehicles among them as broken-down cars), its traffic (parked, except groups triggered by
    /// the ego's spawn road, which drive), and the ego (a `DefaultVehicle`) at its spawn; with a
    /// legend. Generated maps record no objects or traffic, so only the ego appears.
    pub fn at_spawn(map: &'a Map) -> Scene<'a> {
        let mut scene = Scene::new(map);
        let mut next_id = 0u32;
        for o in &map.objects {
            let c = Vec2::new(o.position[0], o.position[1]);
            if let Some(class) = VehicleClass::from_upstream_name(&o.class) {
                scene.vehicles.push(SceneVehicle::new(
                    VehicleKind::BrokenDown,
                    class,
                    o.position,
                    o.heading,
                ));
            } else if let Some(obstacle) = Obstacle::from_upstream(next_id, &o.class, c, o.heading)
            {
                scene.objects.push(obstacle);
                next_id += 1;
            }
        }
        let spawn_road = map.ego.spawn_lane.road();
        for group in &map.traffic {
            let kind = if group.trigger_road == spawn_road {
                VehicleKind::Traffic
            } else {
                VehicleKind::Parked
            };
            for v in &group.vehicles {
                let class = VehicleClass::from_upstream_name(&v.class).unwrap_or(VehicleClass::M);
                scene
                    .vehicles
                    .push(SceneVehicle::new(kind, class, v.position, v.heading));
            }
        }
        scene.vehicles.push(SceneVehicle::new(
            VehicleKind::Ego,
            VehicleClass::Default,
            map.ego.position,
            map.ego.heading,
        ));
        scene.legend = true;
        scene
    }
}

/// How large to draw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scale {
    /// This many pixels a metre (reduced if a side would exceed [`MAX_SIDE`]).
    PixelsPerMetre(f64),
    /// A picture this many pixels wide (at most [`MAX_SIDE`]); the height follows the map.
    Width(usize),
}

/// The world rectangle a picture shows and its pixel grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    /// World coordinates (m) of the picture's bottom-left corner.
    pub min: [f64; 2],
    /// World coordinates (m) of the picture's top-right corner.
    pub max: [f64; 2],
    /// Pixels a metre, the same on both axes.
    pub pixels_per_metre: f64,
    /// Picture width in pixels.
    pub width: usize,
    /// Picture height in pixels.
    pub height: usize,
}

impl View {
    /// The view of a world rectangle (`min` bottom-left, `max` top-right, m) at `scale`. The
    /// rectangle is widened to whole pixels; degenerate rectangles get 1 m.
    pub fn new(min: [f64; 2], max: [f64; 2], scale: Scale) -> View {
        let w = (max[0] - min[0]).max(1.0);
        let h = (max[1] - min[1]).max(1.0);
        let mut ppm = match scale {
            Scale::PixelsPerMetre(p) if p.is_finite() && p > 0.0 => p,
            Scale::PixelsPerMetre(_) => 1.0,
            Scale::Width(px) => px.clamp(1, MAX_SIDE) as f64 / w,
        };
        let side = MAX_SIDE as f64;
        let capped = w * ppm > side || h * ppm > side;
        if capped {
            ppm = (side / w).min(side / h);
        }
        let width = match scale {
            Scale::Width(px) if !capped => px.clamp(1, MAX_SIDE),
            _ => ((w * ppm).ceil() as usize).clamp(1, MAX_SIDE),
        };
        let height = ((h * ppm).ceil() as usize).clamp(1, MAX_SIDE);
        View {
            min,
            max: [min[0] + width as f64 / ppm, min[1] + height as f64 / ppm],
            pixels_per_metre: ppm,
            width,
            height,
        }
    }

    /// The view of a whole map: every lane with its edges and sidewalk strips, plus [`MARGIN`].
    pub fn of_map(map: &Map, scale: Scale) -> View {
        let (min, max) = map_bounds(map);
        View::new(
            [min[0] - MARGIN, min[1] - MARGIN],
            [max[0] + MARGIN, max[1] + MARGIN],
            scale,
        )
    }

    /// Continuous pixel coordinates `[column, row]` of a world point (pixel `(i, j)` spans
    /// `[i, i+1) x [j, j+1)`; rows grow downwards, world y upwards).
    pub fn to_pixel(&self, p: [f64; 2]) -> [f64; 2] {
        [
            (p[0] - self.min[0]) * self.pixels_per_metre,
            (self.max[1] - p[1]) * self.pixels_per_metre,
        ]
    }

    /// The pixel `(column, row)` containing a world point, if inside the picture.
    pub fn pixel_of(&self, p: [f64; 2]) -> Option<(usize, usize)> {
        let [x, y] = self.to_pixel(p);
        if x < 0.0 || y < 0.0 {
            return None;
        }
        let (i, j) = (x.floor() as usize, y.floor() as usize);
        (i < self.width && j < self.height).then_some((i, j))
    }

    /// World coordinates of the centre of pixel `(column, row)`.
    pub fn pixel_center(&self, column: usize, row: usize) -> [f64; 2] {
        [
            self.min[0] + (column as f64 + 0.5) / self.pixels_per_metre,
            self.max[1] - (row as f64 + 0.5) / self.pixels_per_metre,
        ]
    }
}

/// Draws `scene` over its whole map at `scale`.
pub fn render(scene: &Scene, scale: Scale) -> RgbImage {
    render_in(scene, &View::of_map(scene.map, scale))
}

/// Draws `scene` into a given view (e.g. a window following the ego); what lies outside the
/// view is clipped.
pub fn render_in(scene: &Scene, view: &View) -> RgbImage {
    let mut c = Canvas::new(view);
    c.img
        .data
        .chunks_exact_mut(3)
        .for_each(|p| p.copy_from_slice(&palette::GRASS));
    let network = &scene.map.network;
    let route: Vec<RoadId> = scene.map.ego.route.roads();
    let lanes: Vec<(RoadId, usize, usize, &Lane)> = network
        .roads()
        .flat_map(|(r, ls)| {
            let n = ls.len();
            ls.iter()
                .enumerate()
                .map(move |(i, l)| (r.clone(), i, n, l))
        })
        .collect();
    let step = arc_step(view.pixels_per_metre);

    // Sidewalks beyond side lines (on the side of the line, unlike upstream's always-right).
    for (_, _, _, lane) in &lanes {
        for side in [Side::Left, Side::Right] {
            if lane.line_types[side.index()] == LineType::Side {
                let sign = side.sign();
                c.fill_strip(
                    lane,
                    step,
                    |s| edge_lateral(lane, s, side),
                    |s| edge_lateral(lane, s, side) + sign * SIDEWALK_WIDTH,
                    palette::SIDEWALK,
                );
            }
        }
    }
    // Asphalt; the route's roads on top.
    for on_route in [false, true] {
        for (road, _, _, lane) in &lanes {
            if route.contains(road) == on_route {
                let color = if on_route {
                    palette::ROUTE
                } else {
                    palette::ASPHALT
                };
                c.fill_strip(
                    lane,
                    step,
                    |s| edge_lateral(lane, s, Side::Left),
                    |s| edge_lateral(lane, s, Side::Right),
                    color,
                );
            }
        }
    }
    // Lane lines: the left line of every lane and the right line of a road's last lane.
    let half_line = (0.5 * LINE_WIDTH * view.pixels_per_metre).max(0.55);
    for (_, i, n, lane) in &lanes {
        let sides: &[Side] = if i + 1 == *n {
            &[Side::Left, Side::Right]
        } else {
            &[Side::Left]
        };
        for &side in sides {
            let k = side.index();
            let color = match (lane.line_types[k], lane.line_colors[k]) {
                (LineType::None, _) => continue,
                (LineType::Guardrail, _) => palette::GUARDRAIL,
                (_, LineColor::Yellow) => palette::YELLOW_LINE,
                (_, LineColor::Grey) => palette::WHITE_LINE,
            };
            let len = lane.length();
            if lane.line_types[k] == LineType::Broken {
                let mut s0 = 0.0;
                while s0 < len {
                    let s1 = (s0 + DASH_LENGTH).min(len);
                    let pts = c.lane_line(lane, side, s0, s1, step);
                    c.polyline(&pts, half_line, color);
                    s0 += 2.0 * DASH_LENGTH;
                }
            } else {
                let pts = c.lane_line(lane, side, 0.0, len, step);
                c.polyline(&pts, half_line, color);
            }
        }
    }
    // The destination: a chequered band across the end of the route's last road.
    if let Some(last) = route.last() {
        if let Some(ls) = network.lanes(last) {
            for lane in ls {
                c.checker_band(lane);
            }
        }
    }
    // The trajectory.
    if let Some(points) = &scene.trajectory {
        let half = (0.5 * TRAJECTORY_WIDTH * view.pixels_per_metre).max(1.0);
        let px: Vec<[f64; 2]> = points.iter().map(|&p| view.to_pixel(p)).collect();
        c.polyline(&px, half, palette::TRAJECTORY);
    }
    // Static objects.
    for o in &scene.objects {
        c.obstacle(o);
    }
    // Vehicles.
    for v in &scene.vehicles {
        c.vehicle(&v.footprint, v.kind.color());
    }
    if scene.legend {
        let entries = legend_entries(scene);
        c.legend(&entries);
    }
    c.img
}

/// The world bounding box of every lane surface with its sidewalk strips: `(min, max)`.
pub fn map_bounds(map: &Map) -> ([f64; 2], [f64; 2]) {
    let mut min = [f64::INFINITY; 2];
    let mut max = [f64::NEG_INFINITY; 2];
    for (_, lanes) in map.network.roads() {
        for lane in lanes {
            let reach = 0.5 * lane.width + SIDEWALK_WIDTH;
            for s in samples(lane, 0.0, lane.length(), 2.0) {
                for lat in [-reach, reach] {
                    let p = lane.position(s, lat);
                    for k in 0..2 {
                        min[k] = min[k].min(p[k]);
                        max[k] = max[k].max(p[k]);
                    }
                }
            }
        }
    }
    if !min[0].is_finite() {
        return ([0.0, 0.0], [1.0, 1.0]);
    }
    (min, max)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Side {
    Left,
    Right,
}

impl Side {
    fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    /// Lateral sign pointing away from the lane on this side (lateral is positive to the right).
    fn sign(self) -> f64 {
        match self {
            Side::Left => -1.0,
            Side::Right => 1.0,
        }
    }
}

/// Lateral offset (m, positive right) of a lane's edge at `s`: `-width/2` on the left; on the
/// right `width/2`, or `width_at(s) - width/2` for an extending lane (upstream's polygon and
/// line clamp).
fn edge_lateral(lane: &Lane, s: f64, side: Side) -> f64 {
    match (side, lane.kind()) {
        (Side::Left, _) => -0.5 * lane.width,
        (Side::Right, LaneKind::Extending(_)) => lane.width_at(s) - 0.5 * lane.width,
        (Side::Right, _) => 0.5 * lane.width,
    }
}

/// Longitudinal sample step on arcs (m): about 2 px, between 0.25 m and 1 m.
fn arc_step(ppm: f64) -> f64 {
    (2.0 / ppm).clamp(0.25, 1.0)
}

/// Longitudinal positions from `s0` to `s1` (both included): the two ends on straight lanes,
/// every `step` metres on arcs. An extending lane's width is linear in `s`, so its ends suffice.
fn samples(lane: &Lane, s0: f64, s1: f64, step: f64) -> Vec<f64> {
    if !lane.is_circular() || s1 - s0 <= step {
        return vec![s0, s1];
    }
    let n = ((s1 - s0) / step).ceil() as usize;
    (0..=n)
        .map(|i| s0 + (s1 - s0) * i as f64 / n as f64)
        .collect()
}

/// A legend line: a swatch and its label.
#[derive(Clone, Copy, Debug)]
enum Swatch {
    Fill([u8; 3]),
    Line([u8; 3]),
    Checker,
}

fn legend_entries(scene: &Scene) -> Vec<(Swatch, &'static str)> {
    let mut out = vec![
        (Swatch::Fill(palette::ROUTE), "ROUTE"),
        (Swatch::Checker, "DESTINATION"),
    ];
    if scene.trajectory.is_some() {
        out.push((Swatch::Line(palette::TRAJECTORY), "TRAJECTORY"));
    }
    for kind in [
        VehicleKind::Ego,
        VehicleKind::Traffic,
        VehicleKind::Parked,
        VehicleKind::BrokenDown,
    ] {
        let present = scene.vehicles.iter().any(|v| v.kind == kind)
            || (kind == VehicleKind::BrokenDown
                && scene.objects.iter().any(|o| o.kind.is_vehicle()));
        if present {
            out.push((Swatch::Fill(kind.color()), kind.label()));
        }
    }
    for (kind, color, label) in [
        (ObstacleKind::TrafficCone, palette::CONE, "CONE"),
        (
            ObstacleKind::TrafficWarning,
            palette::WARNING,
            "WARNING TRIANGLE",
        ),
        (ObstacleKind::TrafficBarrier, palette::BARRIER, "BARRIER"),
    ] {
        if scene.objects.iter().any(|o| o.kind == kind) {
            out.push((Swatch::Fill(color), label));
        }
    }
    out
}

/// Pixel-space drawing on an image.
struct Canvas {
    img: RgbImage,
    view: View,
}

impl Canvas {
    fn new(view: &View) -> Canvas {
        Canvas {
            img: RgbImage::new(view.width, view.height),
            view: *view,
        }
    }

    fn put(&mut self, i: usize, j: usize, rgb: [u8; 3]) {
        let o = (j * self.img.width + i) * 3;
        self.img.data[o..o + 3].copy_from_slice(&rgb);
    }

    /// Fills the convex polygon `poly` (pixel coordinates, either orientation): every pixel
    /// whose centre lies inside or on the boundary.
    fn fill_convex(&mut self, poly: &[[f64; 2]], rgb: [u8; 3]) {
        if poly.len() < 3 || poly.iter().any(|p| !p[0].is_finite() || !p[1].is_finite()) {
            return;
        }
        let area2: f64 = (0..poly.len())
            .map(|k| {
                let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        if area2.abs() < 1e-12 {
            return;
        }
        let orient = area2.signum();
        let (mut x0, mut y0, mut x1, mut y1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for p in poly {
            x0 = x0.min(p[0]);
            y0 = y0.min(p[1]);
            x1 = x1.max(p[0]);
            y1 = y1.max(p[1]);
        }
        let (w, h) = (self.img.width as f64, self.img.height as f64);
        if x1 < 0.0 || y1 < 0.0 || x0 >= w || y0 >= h {
            return;
        }
        let i0 = (x0 - 0.5).ceil().max(0.0) as usize;
        let j0 = (y0 - 0.5).ceil().max(0.0) as usize;
        let i1 = ((x1 - 0.5).floor().min(w - 1.0)).max(-1.0);
        let j1 = ((y1 - 0.5).floor().min(h - 1.0)).max(-1.0);
        if i1 < 0.0 || j1 < 0.0 {
            return;
        }
        let (i1, j1) = (i1 as usize, j1 as usize);
        // Edge functions, scaled so the tolerance is in pixels.
        let edges: Vec<(f64, f64, f64)> = (0..poly.len())
            .filter_map(|k| {
                let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                let n = dx.hypot(dy);
                (n > 1e-12).then(|| (dx / n, dy / n, (a[0] * dy - a[1] * dx) / n))
            })
            .collect();
        for j in j0..=j1 {
            let y = j as f64 + 0.5;
            for i in i0..=i1 {
                let x = i as f64 + 0.5;
                let inside = edges
                    .iter()
                    .all(|&(dx, dy, c)| orient * (dx * y - dy * x + c) >= -1e-9);
                if inside {
                    self.put(i, j, rgb);
                }
            }
        }
    }

    /// Fills a lane strip between lateral offsets `lo(s)` and `hi(s)` (m, positive right).
    fn fill_strip(
        &mut self,
        lane: &Lane,
        step: f64,
        lo: impl Fn(f64) -> f64,
        hi: impl Fn(f64) -> f64,
        rgb: [u8; 3],
    ) {
        let ss = samples(lane, 0.0, lane.length(), step);
        for w in ss.windows(2) {
            let (a, b) = (w[0], w[1]);
            let quad = [
                self.view.to_pixel(lane.position(a, lo(a))),
                self.view.to_pixel(lane.position(a, hi(a))),
                self.view.to_pixel(lane.position(b, hi(b))),
                self.view.to_pixel(lane.position(b, lo(b))),
            ];
            // A quad of an extending lane's pointed end is a triangle; both are convex.
            self.fill_convex(&quad, rgb);
        }
    }

    /// Pixel points of one side line of a lane from `s0` to `s1`.
    fn lane_line(&self, lane: &Lane, side: Side, s0: f64, s1: f64, step: f64) -> Vec<[f64; 2]> {
        samples(lane, s0, s1, step)
            .into_iter()
            .map(|s| {
                self.view
                    .to_pixel(lane.position(s, edge_lateral(lane, s, side)))
            })
            .collect()
    }

    /// A thick polyline (pixel coordinates, half-width in pixels) with round joints.
    fn polyline(&mut self, pts: &[[f64; 2]], half: f64, rgb: [u8; 3]) {
        for w in pts.windows(2) {
            self.segment(w[0], w[1], half, rgb);
        }
        if half > 1.0 {
            for p in pts {
                self.disc(*p, half, rgb);
            }
        }
    }

    fn segment(&mut self, a: [f64; 2], b: [f64; 2], half: f64, rgb: [u8; 3]) {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let n = dx.hypot(dy);
        if n < 1e-9 {
            self.disc(a, half, rgb);
            return;
        }
        let (nx, ny) = (-dy / n * half, dx / n * half);
        self.fill_convex(
            &[
                [a[0] + nx, a[1] + ny],
                [b[0] + nx, b[1] + ny],
                [b[0] - nx, b[1] - ny],
                [a[0] - nx, a[1] - ny],
            ],
            rgb,
        );
    }

    /// A filled disc (pixel centre and radius); at least the pixel under the centre.
    fn disc(&mut self, c: [f64; 2], r: f64, rgb: [u8; 3]) {
        let (w, h) = (self.img.width as f64, self.img.height as f64);
        if !(c[0].is_finite() && c[1].is_finite()) || c[0] + r < 0.0 || c[1] + r < 0.0 {
            return;
        }
        if c[0] - r >= w || c[1] - r >= h {
            return;
        }
        let i0 = (c[0] - r - 0.5).ceil().max(0.0) as usize;
        let j0 = (c[1] - r - 0.5).ceil().max(0.0) as usize;
        let i1 = (c[0] + r - 0.5).floor().min(w - 1.0);
        let j1 = (c[1] + r - 0.5).floor().min(h - 1.0);
        let mut any = false;
        if i1 >= 0.0 && j1 >= 0.0 {
            for j in j0..=j1 as usize {
                for i in i0..=i1 as usize {
                    let (x, y) = (i as f64 + 0.5 - c[0], j as f64 + 0.5 - c[1]);
                    if x * x + y * y <= r * r {
                        self.put(i, j, rgb);
                        any = true;
                    }
                }
            }
        }
        if !any && c[0] >= 0.0 && c[1] >= 0.0 && c[0] < w && c[1] < h {
            self.put(c[0] as usize, c[1] as usize, rgb);
        }
    }

    /// A box in world coordinates, each half-extent grown to at least `min_half_px` pixels.
    fn world_box(&mut self, b: &OrientedBox, min_half_px: f64, rgb: [u8; 3]) {
        let ppm = self.view.pixels_per_metre;
        let grown = OrientedBox::new(
            b.center,
            b.heading,
            b.length.max(2.0 * min_half_px / ppm),
            b.width.max(2.0 * min_half_px / ppm),
        );
        let px: Vec<[f64; 2]> = grown
            .corners()
            .iter()
            .map(|c| self.view.to_pixel([c.x, c.y]))
            .collect();
        self.fill_convex(&px, rgb);
    }

    fn obstacle(&mut self, o: &Obstacle) {
        let ppm = self.view.pixels_per_metre;
        match (o.kind, o.shape) {
            (ObstacleKind::Vehicle(_), Shape::Box(b)) => self.vehicle(&b, palette::BROKEN_DOWN),
            (ObstacleKind::TrafficBarrier, Shape::Box(b)) => {
                self.world_box(&b, 1.5, palette::BARRIER);
            }
            (ObstacleKind::TrafficWarning, s) => {
                // An upright triangle (a warning sign seen from the road), red with a white centre.
                let c = s.center();
                let r = (WARNING_RADIUS * ppm).max(3.5);
                let p = self.view.to_pixel([c.x, c.y]);
                let tri = |rr: f64| -> Vec<[f64; 2]> {
                    (0..3)
                        .map(|k| {
                            let a = -std::f64::consts::FRAC_PI_2
                                + k as f64 * 2.0 * std::f64::consts::PI / 3.0;
                            [p[0] + rr * a.cos(), p[1] + rr * a.sin()]
                        })
                        .collect()
                };
                self.fill_convex(&tri(r), palette::WARNING);
                if r >= 5.0 {
                    self.fill_convex(&tri(0.4 * r), palette::WHITE_LINE);
                }
            }
            (_, s) => {
                let c = s.center();
                let r = match s {
                    Shape::Circle(c) => c.radius,
                    Shape::Box(_) => CONE_RADIUS,
                };
                let p = self.view.to_pixel([c.x, c.y]);
                self.disc(p, (r * ppm).max(2.0), palette::CONE);
            }
        }
    }

    /// A vehicle: an outlined box with a dark windscreen stripe near the front.
    fn vehicle(&mut self, b: &OrientedBox, rgb: [u8; 3]) {
        let ppm = self.view.pixels_per_metre;
        let border = 1.0 / ppm;
        let big = b.length * ppm >= 6.0 && b.width * ppm >= 4.0;
        if !big {
            self.world_box(b, 1.0, rgb);
            return;
        }
        self.world_box(b, 0.0, palette::OUTLINE);
        let inner = OrientedBox::new(
            b.center,
            b.heading,
            b.length - 2.0 * border,
            b.width - 2.0 * border,
        );
        self.world_box(&inner, 0.0, rgb);
        // Windscreen: a band across the box from 18% to 32% of the length behind the front.
        let (u, _) = b.axes();
        let depth = (0.14 * b.length).max(1.0 / ppm);
        let offset = 0.5 * b.length - 0.25 * b.length;
        let shade = [
            (rgb[0] as u16 * 2 / 5) as u8,
            (rgb[1] as u16 * 2 / 5) as u8,
            (rgb[2] as u16 * 2 / 5) as u8,
        ];
        let wind = OrientedBox::new(
            b.center + u * offset,
            b.heading,
            depth,
            b.width - 4.0 * border,
        );
        self.world_box(&wind, 0.0, shade);
    }

    /// The chequered destination band at the end of a lane: squares about 1 m, two rows deep
    /// across its width, over the last [`DESTINATION_DEPTH`] metres.
    fn checker_band(&mut self, lane: &Lane) {
        let len = lane.length();
        let depth = DESTINATION_DEPTH.min(len);
        let (lo, hi) = (
            edge_lateral(lane, len, Side::Left),
            edge_lateral(lane, len, Side::Right),
        );
        let across = ((hi - lo) / 1.0).round().max(1.0) as usize;
        let along = (depth / 1.0).round().max(1.0) as usize;
        for a in 0..along {
            let s0 = len - depth + depth * a as f64 / along as f64;
            let s1 = len - depth + depth * (a + 1) as f64 / along as f64;
            for k in 0..across {
                let l0 = lo + (hi - lo) * k as f64 / across as f64;
                let l1 = lo + (hi - lo) * (k + 1) as f64 / across as f64;
                let color = if (a + k) % 2 == 0 {
                    palette::CHECKER
                } else {
                    palette::WHITE_LINE
                };
                let quad = [
                    self.view.to_pixel(lane.position(s0, l0)),
                    self.view.to_pixel(lane.position(s0, l1)),
                    self.view.to_pixel(lane.position(s1, l1)),
                    self.view.to_pixel(lane.position(s1, l0)),
                ];
                self.fill_convex(&quad, color);
            }
        }
    }

    /// The legend: a framed box in the top-left corner with a swatch and a label per line.
    fn legend(&mut self, entries: &[(Swatch, &str)]) {
        if entries.is_empty() {
            return;
        }
        // Text 2x the 5x7 font on pictures at least 600 px wide, else 1x.
        let k = if self.img.width >= 600 { 2 } else { 1 };
        let (glyph_w, glyph_h) = (6 * k, 7 * k);
        let line_h = glyph_h + 4 * k;
        let swatch = glyph_h;
        let pad = 4 * k;
        let text_w = entries
            .iter()
            .map(|(_, t)| t.chars().count() * glyph_w)
            .max()
            .unwrap_or(0);
        let w = pad + swatch + 2 * pad + text_w + pad;
        let h = pad + entries.len() * line_h - 4 * k + pad;
        let (x0, y0) = (4 * k, 4 * k);
        if x0 + w + 2 > self.img.width || y0 + h + 2 > self.img.height {
            return;
        }
        self.rect(x0, y0, w + 2, h + 2, palette::TEXT);
        self.rect(x0 + 1, y0 + 1, w, h, palette::LEGEND_BG);
        for (n, (sw, label)) in entries.iter().enumerate() {
            let sx = x0 + 1 + pad;
            let sy = y0 + 1 + pad + n * line_h;
            match *sw {
                Swatch::Fill(rgb) => {
                    self.rect(sx, sy, swatch, swatch, palette::TEXT);
                    self.rect(sx + 1, sy + 1, swatch - 2, swatch - 2, rgb);
                }
                Swatch::Line(rgb) => {
                    self.rect(sx, sy + swatch / 2 - k, swatch, 2 * k, rgb);
                }
                Swatch::Checker => {
                    let q = swatch / 2;
                    self.rect(sx, sy, swatch, swatch, palette::WHITE_LINE);
                    self.rect(sx, sy, q, q, palette::CHECKER);
                    self.rect(sx + q, sy + q, swatch - q, swatch - q, palette::CHECKER);
                    self.frame(sx, sy, swatch, swatch, palette::TEXT);
                }
            }
            self.text(sx + swatch + 2 * pad, sy, label, k, palette::TEXT);
        }
    }

    fn rect(&mut self, x: usize, y: usize, w: usize, h: usize, rgb: [u8; 3]) {
        for j in y..(y + h).min(self.img.height) {
            for i in x..(x + w).min(self.img.width) {
                self.put(i, j, rgb);
            }
        }
    }

    fn frame(&mut self, x: usize, y: usize, w: usize, h: usize, rgb: [u8; 3]) {
        self.rect(x, y, w, 1, rgb);
        self.rect(x, y + h - 1, w, 1, rgb);
        self.rect(x, y, 1, h, rgb);
        self.rect(x + w - 1, y, 1, h, rgb);
    }

    /// Upper-case text in the built-in 5x7 font, each font pixel `k` x `k` image pixels.
    fn text(&mut self, x: usize, y: usize, s: &str, k: usize, rgb: [u8; 3]) {
        for (n, ch) in s.chars().enumerate() {
            let rows = glyph(ch);
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        self.rect(x + (n * 6 + col) * k, y + r * k, k, k, rgb);
                    }
                }
            }
        }
    }
}

/// A 5x7 glyph, one byte a row, the five low bits left to right; unknown characters blank.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '/' => [0x01, 0x02, 0x02, 0x04, 0x08, 0x08, 0x10],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        _ => [0; 7],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metadrive::lane::ExtensionDirection;
    use crate::metadrive::map::{MapConfig, MapLayout};

    fn map() -> Map {
        Map::generate(
            3,
            &MapConfig {
                layout: MapLayout::Sequence("CS".into()),
                ..MapConfig::default()
            },
        )
        .expect("map")
    }

    fn at(img: &RgbImage, view: &View, p: [f64; 2]) -> [u8; 3] {
        let (i, j) = view.pixel_of(p).expect("inside the picture");
        let o = (j * img.width + i) * 3;
        [img.data[o], img.data[o + 1], img.data[o + 2]]
    }

    #[test]
    fn image_size_follows_the_bounds() {
        let m = map();
        let (min, max) = map_bounds(&m);
        let v = View::of_map(&m, Scale::PixelsPerMetre(4.0));
        let img = render(&Scene::new(&m), Scale::PixelsPerMetre(4.0));
        assert_eq!((img.width, img.height), (v.width, v.height));
        assert_eq!(img.data.len(), img.width * img.height * 3);
        let w = (max[0] - min[0] + 2.0 * MARGIN) * 4.0;
        let h = (max[1] - min[1] + 2.0 * MARGIN) * 4.0;
        assert_eq!(img.width, w.ceil() as usize);
        assert_eq!(img.height, h.ceil() as usize);
        // A target width is kept exactly, and the height follows the aspect ratio.
        let img = render(&Scene::new(&m), Scale::Width(300));
        assert_eq!(img.width, 300);
        let aspect = (max[1] - min[1] + 2.0 * MARGIN) / (max[0] - min[0] + 2.0 * MARGIN);
        assert!((img.height as f64 - 300.0 * aspect).abs() <= 1.0);
        // An absurd scale is capped.
        let v = View::of_map(&m, Scale::PixelsPerMetre(1e6));
        assert!(v.width <= MAX_SIDE && v.height <= MAX_SIDE);
    }

    #[test]
    fn lane_centres_are_asphalt_and_far_away_is_grass() {
        let m = map();
        let scene = Scene::new(&m);
        let view = View::of_map(&m, Scale::PixelsPerMetre(5.0));
        let img = render_in(&scene, &view);
        let route = m.ego.route.roads();
        let mut checked = 0;
        for (road, lanes) in m.network.roads() {
            if road.is_decoration() {
                continue;
            }
            for lane in lanes {
                // Mid-lane, away from the destination band at the end.
                let p = lane.position(0.4 * lane.length(), 0.0);
                let expect = if route.contains(&road) {
                    palette::ROUTE
                } else {
                    palette::ASPHALT
                };
                let got = at(&img, &view, p);
                // Lanes of other roads may overlap inside junctions; either surface is fine.
                assert!(
                    got == expect || got == palette::ASPHALT || got == palette::ROUTE,
                    "{road}: {got:?} at {p:?}"
                );
                checked += 1;
            }
        }
        assert!(checked > 20);
        // The spawn lane is on the route: tinted.
        let spawn = m.spawn_lane().expect("spawn lane");
        assert_eq!(at(&img, &view, spawn.position(5.0, 0.0)), palette::ROUTE);
        // The picture's corner lies in the margin: grass.
        assert_eq!(img.data[..3], palette::GRASS);
        let corner = view.pixel_center(view.width - 1, 0);
        assert_eq!(at(&img, &view, corner), palette::GRASS);
    }

    #[test]
    fn lines_are_drawn_at_least_one_pixel_wide() {
        let m = map();
        let view = View::of_map(&m, Scale::PixelsPerMetre(2.0));
        let img = render_in(&Scene::new(&m), &view);
        // The yellow centre line of the first road (lane 0's left edge), sampled along it.
        let l0 = m
            .network
            .lane(&crate::metadrive::network::LaneIndex::new(">", ">>", 0))
            .expect("lane 0");
        assert_eq!(l0.line_colors[0], LineColor::Yellow);
        let mut yellow = 0;
        for k in 0..10 {
            let p = l0.position(0.5 + k as f64, -0.5 * l0.width);
            if at(&img, &view, p) == palette::YELLOW_LINE {
                yellow += 1;
            }
        }
        assert!(yellow >= 9, "{yellow} of 10 samples yellow");
        // Broken lines: white on a dash, asphalt in the gap.
        let broken = m
            .network
            .lane(&crate::metadrive::network::LaneIndex::new(">>", ">>>", 1))
            .expect("lane");
        assert_eq!(broken.line_types[0], LineType::Broken);
        assert_eq!(
            at(&img, &view, broken.position(1.0, -0.5 * broken.width)),
            palette::WHITE_LINE
        );
        let gap = at(&img, &view, broken.position(3.0, -0.5 * broken.width));
        assert_ne!(gap, palette::WHITE_LINE);
    }

    #[test]
    fn vehicles_objects_and_trajectory_in_their_colours() {
        let m = map();
        let mut scene = Scene::at_spawn(&m);
        let lane = m.spawn_lane().expect("spawn lane").clone();
        scene.vehicles.insert(
            0,
            SceneVehicle::new(
                VehicleKind::Traffic,
                VehicleClass::L,
                lane.position(30.0, 0.0),
                lane.heading_at(30.0),
            ),
        );
        let cone_at = lane.position(15.0, 1.0);
        let warn_at = lane.position(20.0, 0.0);
        scene
            .objects
            .push(Obstacle::cone(0, Vec2::new(cone_at[0], cone_at[1])));
        scene
            .objects
            .push(Obstacle::warning(1, Vec2::new(warn_at[0], warn_at[1])));
        let traj_at = lane.position(40.0, 0.0);
        scene.trajectory = Some(vec![lane.position(35.0, 0.0), lane.position(45.0, 0.0)]);
        let view = View::of_map(&m, Scale::PixelsPerMetre(6.0));
        let img = render_in(&scene, &view);
        // The ego's centre is its colour; behind the windscreen, at its rear, too.
        assert_eq!(at(&img, &view, m.ego.position), palette::EGO);
        let rear = lane.position(5.0 - 1.5, 0.0);
        assert_eq!(at(&img, &view, rear), palette::EGO);
        assert_eq!(
            at(&img, &view, lane.position(30.0 - 1.5, 0.0)),
            palette::TRAFFIC
        );
        assert_eq!(at(&img, &view, cone_at), palette::CONE);
        assert_eq!(at(&img, &view, warn_at), palette::WARNING);
        assert_eq!(at(&img, &view, traj_at), palette::TRAJECTORY);
        // Beside the ego (2 m to its right, outside its 1.85 m width) is road, not the ego.
        let beside = lane.position(5.0, 2.0);
        assert_ne!(at(&img, &view, beside), palette::EGO);
        // The legend's frame is drawn in the top-left corner.
        let o = (8 * img.width + 8) * 3;
        assert_eq!(img.data[o..o + 3], palette::TEXT);
    }

    #[test]
    fn destination_band_is_chequered() {
        let m = map();
        let view = View::of_map(&m, Scale::PixelsPerMetre(4.0));
        let img = render_in(&Scene::new(&m), &view);
        let fl = m.network.lane(&m.ego.route.final_lane).expect("final lane");
        let len = fl.length();
        let mut colours = std::collections::HashSet::new();
        for k in 0..6 {
            let lat = -0.45 * fl.width + 0.18 * fl.width * k as f64 / 2.0;
            colours.insert(at(
                &img,
                &view,
                fl.position(len - 0.5 - 0.5 * k as f64, lat),
            ));
        }
        assert!(colours.contains(&palette::CHECKER), "{colours:?}");
        assert!(colours.contains(&palette::WHITE_LINE), "{colours:?}");
    }

    #[test]
    fn extending_lane_strip_narrows_to_a_point() {
        // An R (out-ramp) block has extending decoration lanes.
        let m = Map::generate(
            5,
            &MapConfig {
                layout: MapLayout::Sequence("R".into()),
                ..MapConfig::default()
            },
        )
        .expect("map");
        let ext: Vec<&Lane> = m
            .network
            .roads()
            .filter(|(r, _)| r.is_decoration())
            .flat_map(|(_, ls)| ls.iter())
            .filter(|l| matches!(l.kind(), LaneKind::Extending(_)))
            .collect();
        assert!(!ext.is_empty());
        for l in ext {
            let narrow = match l.kind() {
                LaneKind::Extending(ExtensionDirection::Extend) => 0.0,
                _ => l.length(),
            };
            assert!(
                (edge_lateral(l, narrow, Side::Right) - edge_lateral(l, narrow, Side::Left)).abs()
                    < 1e-9
            );
        }
        let img = render(&Scene::new(&m), Scale::PixelsPerMetre(3.0));
        assert!(img.width > 100);
    }

    /// Writes `/tmp/render-1000.png` (fixture seed 1000 after reset: recorded objects and
    /// traffic, and a made-up trajectory along the middle lane of each route road), a close-up of
    /// its out-ramp and accident cones (`/tmp/render-1000-zoom.png`), and seed 1043 (a roundabout,
    /// a broken-down car with a warning triangle, barriers) as `/tmp/render-1043.png`.
    #[test]
    #[ignore = "writes pictures to /tmp for a person to look at"]
    fn write_fixture_pngs() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/metadrive/safe_maps_seed1000-1049.json"
        );
        let text = std::fs::read_to_string(path).expect("fixture");
        let v: serde_json::Value = serde_json::from_str(&text).expect("json");
        for seed in ["1000", "1043"] {
            let m = Map::from_fixture_json(&v[seed]).expect("map");
            let mut scene = Scene::at_spawn(&m);
            let mut traj = Vec::new();
            for road in m.ego.route.roads() {
                if let Some(ls) = m.network.lanes(&road) {
                    let l = &ls[ls.len() / 2];
                    traj.extend(l.polyline(2.0, 0.0));
                }
            }
            scene.trajectory = Some(traj);
            let t = std::time::Instant::now();
            let img = render(&scene, Scale::PixelsPerMetre(4.0));
            eprintln!(
                "seed {seed}: {}x{} in {:.1} ms",
                img.width,
                img.height,
                t.elapsed().as_secs_f64() * 1e3
            );
            std::fs::write(format!("/tmp/render-{seed}.png"), png_stored(&img)).expect("write");
            if seed == "1000" {
                let view = View::new([40.0, -25.0], [200.0, 25.0], Scale::PixelsPerMetre(10.0));
                let img = render_in(&scene, &view);
                std::fs::write("/tmp/render-1000-zoom.png", png_stored(&img)).expect("write");
            }
        }
    }

    /// A minimal PNG (deflate "stored" blocks, no compression) for the ignored test above.
    fn png_stored(img: &RgbImage) -> Vec<u8> {
        fn crc32(bytes: &[u8]) -> u32 {
            let mut c = 0xFFFF_FFFFu32;
            for &b in bytes {
                c ^= b as u32;
                for _ in 0..8 {
                    c = if c & 1 != 0 {
                        0xEDB8_8320 ^ (c >> 1)
                    } else {
                        c >> 1
                    };
                }
            }
            !c
        }
        fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
            out.extend((data.len() as u32).to_be_bytes());
            let mut body = kind.to_vec();
            body.extend_from_slice(data);
            out.extend_from_slice(&body);
            out.extend(crc32(&body).to_be_bytes());
        }
        let mut raw = Vec::with_capacity((img.width * 3 + 1) * img.height);
        for row in img.data.chunks_exact(img.width * 3) {
            raw.push(0);
            raw.extend_from_slice(row);
        }
        let mut z = vec![0x78, 0x01];
        let blocks: Vec<&[u8]> = raw.chunks(65_535).collect();
        for (k, b) in blocks.iter().enumerate() {
            z.push((k + 1 == blocks.len()) as u8);
            z.extend((b.len() as u16).to_le_bytes());
            z.extend((!(b.len() as u16)).to_le_bytes());
            z.extend_from_slice(b);
        }
        let (mut a, mut b) = (1u32, 0u32);
        for &x in &raw {
            a = (a + x as u32) % 65_521;
            b = (b + a) % 65_521;
        }
        z.extend(((b << 16) | a).to_be_bytes());
        let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = Vec::new();
        ihdr.extend((img.width as u32).to_be_bytes());
        ihdr.extend((img.height as u32).to_be_bytes());
        ihdr.extend([8, 2, 0, 0, 0]);
        chunk(&mut out, b"IHDR", &ihdr);
        chunk(&mut out, b"IDAT", &z);
        chunk(&mut out, b"IEND", &[]);
        out
    }
}
