//! The 4-way intersection `X` (upstream's `intersection.py` as `std_intersection.py` configures
//! it: no lane-number change): four parts of left turns, straights and right turns, three exits.

use std::collections::VecDeque;

use super::road_builder::{create_bend_straight, extend_straight_lane, Ctx, Style};
use super::Block;
use crate::metadrive::lane::{Lane, LineColor, LineType};
use crate::metadrive::network::RoadId;

impl Block {
    pub(super) fn plug_intersection(&mut self, ctx: &mut Ctx) -> bool {
        let radius = self.param("radius");
        let pre = self.pre();
        let positive_lane_num = self.positive_lanes(ctx).len();
        let mut decrease_increase: i64 = if self.param("decrease_increase") == 0.0 {
            -1
        } else {
            1
        };
        if positive_lane_num <= 1 {
            decrease_increase = 1;
        } else if positive_lane_num >= 4 {
            decrease_increase = -1;
        }
        let change = self.param("change_lane_num") as i64;
        let lane_num_intersect =
            (positive_lane_num as i64 + decrease_increase * change).max(1) as usize;
        let mut ok = true;
        let mut attach_road = pre.positive.clone();
        let mut attach_lanes: Vec<Lane> = self.positive_lanes(ctx);
        let mut nodes: VecDeque<String> = VecDeque::from(vec![
            self.road_node(0, 0),
            self.road_node(1, 0),
            self.road_node(2, 0),
            pre.negative.from.clone(),
        ]);
        for i in 0..4 {
            let (right_lane, success) = self.create_intersection_part(
                ctx,
                &attach_lanes,
                &attach_road,
                radius,
                &mut nodes,
                i,
                positive_lane_num,
                lane_num_intersect,
            );
            ok = ok && success;
            if i != 3 {
                let lane_num = if i == 1 {
                    positive_lane_num
                } else {
                    lane_num_intersect
                };
                let exit_road = RoadId::new(self.road_node(i, 0), self.road_node(i, 1));
                ok = ctx.create_road_from(right_lane, lane_num, &exit_road, Style::default()) && ok;
                ok = ctx.create_adverse_road(&exit_road) && ok;
                self.respawn_roads.push(exit_road.negative());
                self.add_socket(exit_road.clone());
                attach_road = exit_road.negative();
                attach_lanes = ctx.road_lanes(&attach_road);
            }
        }
        ok
    }

    #[allow(clippy::too_many_arguments)]
    fn create_intersection_part(
        &self,
        ctx: &mut Ctx,
        attach_lanes: &[Lane],
        attach_road: &RoadId,
        radius: f64,
        nodes: &mut VecDeque<String>,
        part_idx: usize,
        positive_lane_num: usize,
        lane_num_intersect: usize,
    ) -> (Lane, bool) {
        let lane_num = if part_idx == 0 || part_idx == 2 {
            lane_num_intersect
        } else {
            positive_lane_num
        };
        let quarter = 90.0f64.to_radians();
        let none2 = [LineType::None, LineType::None];
        let mut non_cross = true;
        let left = &attach_lanes[0];
        // left turn (no lane-number change: StdInterSection)
        let left_turn_radius = radius + lane_num as f64 * left.width_at(0.0);
        let (left_bend, _) = create_bend_straight(
            left,
            35.0,
            left_turn_radius,
            quarter,
            false,
            left.width_at(0.0),
            none2,
            20.0,
        );
        let left_style = Style {
            toward_smaller: false,
            center: LineType::None,
            side: LineType::None,
            inner: LineType::None,
            center_color: LineColor::Yellow,
        };
        let was = ctx.check;
        ctx.check = false; // the result of these roads is not used upstream
        ctx.create_road_from(
            left_bend,
            positive_lane_num.min(lane_num_intersect),
            &RoadId::new(attach_road.to.clone(), nodes[2].clone()),
            left_style,
        );
        ctx.check = was;
        // straight through
        let straight_len = 2.0 * radius + (2 * lane_num - 1) as f64 * attach_lanes[0].width_at(0.0);
        for l in attach_lanes {
            let next = extend_straight_lane(l, straight_len, none2);
            ctx.net.add_lane(&attach_road.to, &nodes[1], next);
        }
        // right turn
        let right_turn_lane = &attach_lanes[attach_lanes.len() - 1];
        let (right_bend, mut right_straight) = create_bend_straight(
            right_turn_lane,
            35.0,
            radius,
            quarter,
            true,
            right_turn_lane.width_at(0.0),
            [LineType::None, LineType::Side],
            20.0,
        );
        non_cross = !ctx.crosses(&right_bend, 1.0, None) && non_cross;
        let right_style = Style {
            toward_smaller: true,
            center: LineType::None,
            side: LineType::Side,
            inner: LineType::None,
            center_color: LineColor::Yellow,
        };
        let was = ctx.check;
        ctx.check = false;
        ctx.create_road_from(
            right_bend,
            positive_lane_num.min(lane_num_intersect),
            &RoadId::new(attach_road.to.clone(), nodes[0].clone()),
            right_style,
        );
        ctx.check = was;
        nodes.rotate_left(1);
        right_straight.line_types = [LineType::Broken, LineType::Side];
        (right_straight, non_cross)
    }
}
