//! Building a block's roads (upstream's `create_pg_block_utils.py` and `check_lane_on_road`):
//! roads of several lanes from one lane (`CreateRoadFrom`), their opposite-direction roads
//! (`CreateAdverseRoad`), straight extensions and bends, and the overlap test against the map.

use std::f64::consts::PI;

use super::{SIDEWALK_LINE_DIST, SIDEWALK_WIDTH};
use crate::metadrive::lane::{Lane, LineColor, LineType};
use crate::metadrive::network::{RoadId, RoadNetwork};

/// How `create_road_from` styles the lanes of a new road.
#[derive(Clone, Copy, Debug)]
pub(super) struct Style {
    pub(super) toward_smaller: bool,
    pub(super) center: LineType,
    pub(super) side: LineType,
    pub(super) inner: LineType,
    pub(super) center_color: LineColor,
}

impl Default for Style {
    fn default() -> Style {
        Style {
            toward_smaller: true,
            center: LineType::Continuous,
            side: LineType::Side,
            inner: LineType::Broken,
            center_color: LineColor::Yellow,
        }
    }
}

/// Road building context: the block's network under construction and the map so far.
pub(super) struct Ctx<'a> {
    pub(super) global: &'a RoadNetwork,
    pub(super) net: RoadNetwork,
    pub(super) check: bool,
}

impl Ctx<'_> {
    /// `check_lane_on_road`: true when samples 1, 2, ... m along `lane`, at `positive` half
    /// widths to its right, fall on a lane already in the map.
    pub(super) fn crosses(&self, lane: &Lane, positive: f64, ignored: Option<&RoadId>) -> bool {
        if !self.check {
            return false;
        }
        check_lane_on_road(self.global, lane, positive, ignored)
    }

    /// `CreateRoadFrom`: `lane_num` lanes from `lane` (the rightmost when `toward_smaller`,
    /// else the leftmost), added to `road`; returns "no overlap" for `lane`'s sidewalk edge.
    pub(super) fn create_road_from(
        &mut self,
        lane: Lane,
        lane_num: usize,
        road: &RoadId,
        st: Style,
    ) -> bool {
        self.create_road_from_ignoring(lane, lane_num, road, st, None)
    }

    pub(super) fn create_road_from_ignoring(
        &mut self,
        lane: Lane,
        lane_num: usize,
        road: &RoadId,
        st: Style,
        ignore: Option<&RoadId>,
    ) -> bool {
        let n_side = lane_num.saturating_sub(1);
        let lane_width = lane.width_at(0.0);
        let mut origin = lane;
        let mut lanes: Vec<Lane> = Vec::with_capacity(lane_num);
        let mut cur = origin.clone();
        for i in (1..=n_side).rev() {
            let mut side = if origin.is_circular() {
                let r1 = cur.radius();
                let cw = cur.is_clockwise();
                let r2 = if !st.toward_smaller {
                    if cw {
                        r1 - lane_width
                    } else {
                        r1 + lane_width
                    }
                } else if cw {
                    r1 + lane_width
                } else {
                    r1 - lane_width
                };
                cur.with_radius(r2)
            } else {
                let w = if st.toward_smaller {
                    -lane_width
                } else {
                    lane_width
                };
                let start = cur.position(0.0, w);
                let end = cur.position(cur.length(), w);
                cur.with_start_end_keep_props(start, end)
            };
            side.line_types = if i == 1 {
                if st.toward_smaller {
                    [st.center, st.inner]
                } else {
                    [st.inner, st.side]
                }
            } else {
                [st.inner, st.inner]
            };
            lanes.push(side.clone());
            cur = side;
        }
        if st.toward_smaller {
            lanes.reverse();
            origin.line_types = [
                if !lanes.is_empty() {
                    st.inner
                } else {
                    st.center
                },
                st.side,
            ];
            lanes.push(origin.clone());
        } else {
            if !lanes.is_empty() {
                let last0 = lanes[lanes.len() - 1].line_types[0];
                origin.line_types = [origin.line_types[0], last0];
            }
            lanes.insert(0, origin.clone());
        }
        let factor = (SIDEWALK_WIDTH + SIDEWALK_LINE_DIST + lane_width / 2.0) * 2.0 / lane_width;
        let no_cross = !self.crosses(&origin, factor, ignore);
        if n_side == 0 {
            if let Some(l) = lanes.last_mut() {
                l.line_types = [st.center, st.side];
            }
        }
        if let Some(l) = lanes.first_mut() {
            l.line_colors = [st.center_color, LineColor::Grey];
        }
        for l in lanes {
            self.net.add_lane(&road.from, &road.to, l);
        }
        no_cross
    }

    /// `CreateAdverseRoad`: the opposite-direction road of `positive` (same lane count, mirrored
    /// across the centre line).
    pub(super) fn create_adverse_road(&mut self, positive: &RoadId) -> bool {
        let st = Style::default();
        let lanes = match self.net.lanes(positive) {
            Some(l) if !l.is_empty() => l.to_vec(),
            _ => return true,
        };
        let reference = &lanes[lanes.len() - 1];
        let num = lanes.len() * 2;
        let width = reference.width_at(0.0);
        let mut sym = if reference.is_circular() {
            let start_phase = reference.end_phase().unwrap_or(0.0);
            let new_cw = !reference.is_clockwise();
            let radius = if !new_cw {
                reference.radius() + (num - 1) as f64 * width
            } else {
                reference.radius() - (num - 1) as f64 * width
            };
            Lane::circular(
                reference.center().unwrap_or([0.0, 0.0]),
                radius,
                start_phase,
                reference.angle(),
                new_cw,
                width,
                reference.line_types,
            )
        } else {
            let start = reference.position(reference.length(), -((num - 1) as f64) * width);
            let end = reference.position(0.0, -((num - 1) as f64) * width);
            Lane::straight(start, end, width, reference.line_types)
        };
        sym.speed_limit = reference.speed_limit;
        let ok = self.create_road_from(sym, num / 2, &positive.negative(), st);
        if let Some(l) = self.net.lanes_mut(positive).and_then(|v| v.first_mut()) {
            l.line_colors = [st.center_color, LineColor::Grey];
        }
        ok
    }

    pub(super) fn road_lanes(&self, road: &RoadId) -> Vec<Lane> {
        self.net.lanes(road).map(|l| l.to_vec()).unwrap_or_default()
    }
}

/// `ExtendStraightLane`: a copy of straight `lane` continuing from its end for `extend_length`.
pub(crate) fn extend_straight_lane(
    lane: &Lane,
    extend_length: f64,
    line_types: [LineType; 2],
) -> Lane {
    let start = lane.end();
    let end = lane.position(lane.length() + extend_length, 0.0);
    let mut l = lane.with_start_end(start, end);
    l.line_types = line_types;
    l
}

/// `create_bend_straight`: an arc continuing straight `prev` (clockwise = turning right) and the
/// straight of `following_length` after it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn create_bend_straight(
    prev: &Lane,
    following_length: f64,
    radius: f64,
    angle: f64,
    clockwise: bool,
    width: f64,
    line_types: [LineType; 2],
    speed_limit: f64,
) -> (Lane, Lane) {
    let bend_direction = if clockwise { 1.0 } else { -1.0 };
    let center = prev.position(prev.length(), bend_direction * radius);
    let lat = prev.direction_lateral().unwrap_or([0.0, -1.0]);
    let start_phase = lat[1].atan2(lat[0]) + if clockwise { PI } else { 0.0 };
    let mut bend = Lane::circular(
        center,
        radius,
        start_phase,
        angle,
        clockwise,
        width,
        line_types,
    );
    bend.speed_limit = speed_limit;
    let length = 2.0 * radius * angle / 2.0;
    let bend_end = bend.position(length, 0.0);
    let vx = bend_end[0] - center[0];
    let vy = bend_end[1] - center[1];
    let n = (vx * vx + vy * vy).sqrt();
    let nxt = if !clockwise {
        [-vy / n, vx / n]
    } else {
        [vy / n, -vx / n]
    };
    let end = [
        nxt[0] * following_length + bend_end[0],
        nxt[1] * following_length + bend_end[1],
    ];
    let mut following = Lane::straight(bend_end, end, width, line_types);
    following.speed_limit = speed_limit;
    (bend, following)
}

/// `get_lanes_bounding_box(lanes, extra_lateral=3)` as `(x_max, x_min, y_max, y_min)`.
fn lanes_bounding_box(lanes: &[Lane]) -> (f64, f64, f64, f64) {
    let mut pts = Vec::with_capacity(12);
    lanes[0].contour_points(-1.0, 3.0, &mut pts);
    lanes[lanes.len() - 1].contour_points(1.0, 3.0, &mut pts);
    let mut b = (
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
    );
    for p in pts {
        b.0 = b.0.max(p[0]);
        b.1 = b.1.min(p[0]);
        b.2 = b.2.max(p[1]);
        b.3 = b.3.min(p[1]);
    }
    b
}

/// MetaDrive's `check_lane_on_road`: whether points every metre along `lane` (s = 1, 2, ...,
/// below its length), at lateral `positive * width / 2`, lie on any lane of `network` (the
/// decoration road and `ignored` excepted).
pub fn check_lane_on_road(
    network: &RoadNetwork,
    lane: &Lane,
    positive: f64,
    ignored: Option<&RoadId>,
) -> bool {
    let own = lanes_bounding_box(std::slice::from_ref(lane));
    let n = lane.length() as i64;
    let samples: Vec<[f64; 2]> = (1..n)
        .map(|i| lane.position(i as f64, positive * lane.width_at(i as f64) / 2.0))
        .collect();
    for (road, lanes) in network.roads() {
        if ignored == Some(&road) || road.is_decoration() || lanes.is_empty() {
            continue;
        }
        let b = lanes_bounding_box(lanes);
        if b.1 > own.0 || own.1 > b.0 || b.3 > own.2 || own.3 > b.2 {
            continue;
        }
        for l in lanes {
            for p in &samples {
                let (s, lat) = l.local_coordinates(*p);
                if lat.abs() <= l.width_at(s) / 2.0 && 0.0 <= s && s <= l.length() {
                    return true;
                }
            }
        }
    }
    false
}
