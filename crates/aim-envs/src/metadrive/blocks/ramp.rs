//! The ramps on a straight, `r` and `R` (upstream's `ramp.py`: `InRampOnStraight` and
//! `OutRampOnStraight`), built by one builder.
//!
//! Both are a straight main road of the socket's lane count along which a one-lane ramp joins
//! (in-ramp) or leaves (out-ramp) at node `0_0`:
//!
//! - part 0, the main road: for the in-ramp the road beside the ramp's bends, the acceleration
//!   road and the socket road; for the out-ramp the deceleration road and the road beside the
//!   ramp's bends, which is the socket;
//! - part 1, the ramp: a straight of [`RAMP_LEN`] and two opposite bends of [`RADIUS`] joined by a
//!   straight of [`CONNECT`], which leave from (or arrive at) the speed-change lane, an extra
//!   rightmost lane of the acceleration (deceleration) road; a decoration lane is where the
//!   speed-change lane narrows in (widens out).
//!
//! Upstream's bug, reproduced by default: `create_extension` (`create_pg_block_utils.py` line 29)
//! ends the decoration lane `extension_length` metres along world +x, not along the road. Unless
//! the road heads exactly along +x, the out-ramp's decoration lane (its right line continuous)
//! and the deceleration lane, which starts where the decoration lane ends, run diagonally across
//! the main road, and the exit ramp, which continues from the deceleration lane, leaves at an
//! angle; the in-ramp's decoration lane points along +x from the acceleration lane's end. With
//! [`Block::set_ramp_fix`] both are laid along the lane they attach to.

use super::road_builder::{create_bend_straight, extend_straight_lane, Ctx, Style};
use super::Block;
use crate::metadrive::lane::{ExtensionDirection, Lane, LineType};
use crate::metadrive::network::{RoadId, DECORATION_END, DECORATION_START};

/// Angle of each of the ramp's bends (degrees).
const ANGLE_DEG: f64 = 10.0;
/// Radius of the ramp's bends (m).
const RADIUS: f64 = 40.0;
/// Length of the straight between the ramp's bends (m).
const CONNECT: f64 = 20.0;
/// Length of the ramp's straight away from the main road (m).
const RAMP_LEN: f64 = 15.0;
/// In-ramp: the main road runs this much further before the ramp's straight starts beside it (m).
const IN_EXTRA_PART: f64 = 10.0;
/// In-ramp: length of the socket road after the acceleration road (m).
const IN_SOCKET_LEN: f64 = 20.0;
/// Out-ramp: the road beside the ramp's bends is this much longer than they are (m).
const OUT_EXTRA_LEN: f64 = 15.0;
/// Line types of the ramp's lanes.
const LANE_TYPE: [LineType; 2] = [LineType::Continuous, LineType::Continuous];
/// Speed limit of the ramp's lanes (km/h).
const RAMP_SPEED_LIMIT: f64 = 12.0;

/// Which way a ramp carries traffic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Ramp {
    /// `r`: onto the main road.
    In,
    /// `R`: off the main road.
    Out,
}

/// What runs beside a road of the main carriageway; it decides that road's line types.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Beside {
    /// The speed-change lane, the road's extra rightmost lane: the right line of the last main
    /// lane is broken.
    SpeedChangeLane,
    /// The ramp's bends: the opposite road's outermost lane gets a side line, and no left line
    /// when it is the only lane.
    Bends,
    /// Nothing (the in-ramp's socket road).
    Nothing,
}

impl Block {
    /// Builds an in-ramp or out-ramp block; returns "no overlap".
    pub(super) fn plug_ramp(&mut self, ctx: &mut Ctx, ramp: Ramp) -> bool {
        let angle = ANGLE_DEG.to_radians();
        let (sin_a, cos_a) = (angle.sin(), angle.cos());
        let length = self.param("length");
        let extension_length = self.param("extension_length");
        // How far along the main road the ramp's bends and straight reach.
        let longitude_len = sin_a * RADIUS * 2.0 + cos_a * CONNECT + RAMP_LEN;
        let lanes = self.positive_lanes(ctx);
        let Some(basic) = lanes.last().cloned() else {
            return false;
        };
        let n = lanes.len();
        let w = basic.width_at(0.0);
        self.set_part_idx(0);
        let start = self.pre().positive.to;
        // The main road: (the speed-change road, the rightmost lane of the road beside the bends).
        let (mut ok, speed_road, beside_lane) = match ramp {
            Ramp::In => {
                let (beside_road, beside_lane, ok_1) = self.ramp_main_road(
                    ctx,
                    start,
                    &basic,
                    longitude_len + IN_EXTRA_PART,
                    n,
                    Beside::Bends,
                );
                let (acc_road, acc_side_lane, ok_2) = self.ramp_main_road(
                    ctx,
                    beside_road.to.clone(),
                    &beside_lane,
                    length + extension_length,
                    n,
                    Beside::SpeedChangeLane,
                );
                let (socket_road, _, ok_3) = self.ramp_main_road(
                    ctx,
                    acc_road.to.clone(),
                    &acc_side_lane,
                    IN_SOCKET_LEN,
                    n,
                    Beside::Nothing,
                );
                self.add_socket(socket_road);
                (ok_3 && ok_2 && ok_1, acc_road, beside_lane)
            }
            Ramp::Out => {
                let (dec_road, dec_right_lane, ok_1) = self.ramp_main_road(
                    ctx,
                    start,
                    &basic,
                    length + extension_length,
                    n,
                    Beside::SpeedChangeLane,
                );
                let (beside_road, _, ok_2) = self.ramp_main_road(
                    ctx,
                    dec_road.to.clone(),
                    &dec_right_lane,
                    longitude_len + OUT_EXTRA_LEN,
                    n,
                    Beside::Bends,
                );
                self.add_socket(beside_road);
                (ok_2 && ok_1, dec_road, dec_right_lane)
            }
        };
        // The ramp, its roads and lanes in driving order.
        self.set_part_idx(1);
        let bend = |from: &Lane, clockwise: bool, following_length: f64| {
            create_bend_straight(
                from,
                following_length,
                RADIUS,
                angle,
                clockwise,
                w,
                LANE_TYPE,
                RAMP_SPEED_LIMIT,
            )
        };
        let chain: [(RoadId, Lane); 5] = match ramp {
            Ramp::In => {
                // From beside the main road: left, then right into the acceleration lane.
                let lateral_dist = (1.0 - cos_a) * RADIUS * 2.0 + sin_a * CONNECT;
                let end_point = beside_lane.position(IN_EXTRA_PART + RAMP_LEN, lateral_dist + w);
                let start_point = beside_lane.position(IN_EXTRA_PART, lateral_dist + w);
                let mut straight_part = Lane::straight(start_point, end_point, w, LANE_TYPE);
                straight_part.speed_limit = RAMP_SPEED_LIMIT;
                let (bend_1, connect_part) = bend(&straight_part, false, CONNECT);
                let (bend_2, mut acc_lane) = bend(&connect_part, true, length);
                acc_lane.line_types = [LineType::Broken, LineType::Continuous];
                let straight_road = RoadId::new(self.add_road_node(), self.add_road_node());
                let bend_1_road = RoadId::new(straight_road.to.clone(), self.add_road_node());
                let connect_road = RoadId::new(bend_1_road.to.clone(), self.add_road_node());
                let bend_2_road = RoadId::new(connect_road.to.clone(), self.road_node(0, 0));
                self.respawn_roads.push(straight_road.clone());
                [
                    (straight_road, straight_part),
                    (bend_1_road, bend_1),
                    (connect_road, connect_part),
                    (bend_2_road, bend_2),
                    (speed_road, acc_lane),
                ]
            }
            Ramp::Out => {
                // The deceleration lane widens out of the main road, then right and left away.
                let start = beside_lane.position(0.0, w);
                let end = if self.ramp_fix {
                    beside_lane.position(extension_length, w)
                } else {
                    // Upstream's `create_extension`: along world +x, whatever the road's heading.
                    [start[0] + extension_length, start[1]]
                };
                let merge = Lane::extending(
                    ExtensionDirection::Extend,
                    start,
                    end,
                    w,
                    [LineType::None, LineType::Continuous],
                );
                let merge_end = merge.end();
                ctx.net.add_lane(DECORATION_START, DECORATION_END, merge);
                let deacc_end = beside_lane.position(beside_lane.length(), w);
                let deacc_lane = Lane::straight(
                    merge_end,
                    deacc_end,
                    w,
                    [LineType::Broken, LineType::Continuous],
                );
                let (bend_1, connect_part) = bend(&deacc_lane, true, CONNECT);
                let (bend_2, straight_part) = bend(&connect_part, false, RAMP_LEN);
                let bend_1_road = RoadId::new(speed_road.to.clone(), self.add_road_node());
                let connect_road = RoadId::new(bend_1_road.to.clone(), self.add_road_node());
                let bend_2_road = RoadId::new(connect_road.to.clone(), self.add_road_node());
                let straight_road = RoadId::new(bend_2_road.to.clone(), self.add_road_node());
                [
                    (speed_road, deacc_lane),
                    (bend_1_road, bend_1),
                    (connect_road, connect_part),
                    (bend_2_road, bend_2),
                    (straight_road, straight_part),
                ]
            }
        };
        for (road, lane) in &chain {
            ctx.net.add_lane(&road.from, &road.to, lane.clone());
            if ok {
                ok = !ctx.crosses(lane, 0.95, None);
            }
        }
        if ramp == Ramp::In {
            // The acceleration lane narrows into the main road.
            let acc_lane = &chain[4].1;
            let start = acc_lane.end();
            let end = if self.ramp_fix {
                acc_lane.position(acc_lane.length() + extension_length, 0.0)
            } else {
                // Upstream's `create_extension`: along world +x, whatever the road's heading.
                [start[0] + extension_length, start[1]]
            };
            let merge = Lane::extending(
                ExtensionDirection::Shrink,
                start,
                end,
                w,
                [LineType::None, LineType::Continuous],
            );
            ctx.net.add_lane(DECORATION_START, DECORATION_END, merge);
        }
        ok
    }

    /// A road of the main carriageway: `length` metres straight on from `prev` (the rightmost
    /// lane of the road before), from node `start` to a new node, `n` lanes with a continuous
    /// outer line, and its opposite road, their line types set for what runs `beside` it.
    /// Returns the road, its rightmost lane and "no overlap".
    fn ramp_main_road(
        &mut self,
        ctx: &mut Ctx,
        start: String,
        prev: &Lane,
        length: f64,
        n: usize,
        beside: Beside,
    ) -> (RoadId, Lane, bool) {
        let cont_side = Style {
            side: LineType::Continuous,
            ..Style::default()
        };
        // The lane's own line types are replaced by `create_road_from`'s.
        let lane = extend_straight_lane(prev, length, prev.line_types);
        let road = RoadId::new(start, self.add_road_node());
        let mut ok = ctx.create_road_from(lane, n, &road, cont_side);
        ok = ctx.create_adverse_road(&road) && ok;
        match beside {
            Beside::SpeedChangeLane => {
                if let Some(l) = ctx.net.lanes_mut(&road).and_then(|v| v.last_mut()) {
                    l.line_types = [
                        if n == 1 {
                            LineType::Continuous
                        } else {
                            LineType::Broken
                        },
                        LineType::Broken,
                    ];
                }
            }
            Beside::Bends => {
                if let Some(l) = ctx
                    .net
                    .lanes_mut(&road.negative())
                    .and_then(|v| v.last_mut())
                {
                    l.line_types = [
                        if n == 1 {
                            LineType::None
                        } else {
                            LineType::Broken
                        },
                        LineType::Side,
                    ];
                }
            }
            Beside::Nothing => {}
        }
        let rightmost = ctx.road_lanes(&road).pop().unwrap_or(prev.clone());
        (road, rightmost, ok)
    }
}
