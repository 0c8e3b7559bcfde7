//! The roundabout `O` (upstream's `roundabout.py`): four circular parts, three exits.

use super::road_builder::{create_bend_straight, Ctx, Style};
use super::Block;
use crate::metadrive::lane::{Lane, LineType};
use crate::metadrive::network::RoadId;

impl Block {
    pub(super) fn plug_roundabout(&mut self, ctx: &mut Ctx) -> bool {
        let pre = self.pre();
        let mut ok = true;
        let mut attach_road = pre.positive.clone();
        let radius_exit = self.param("exit_radius");
        let radius_inner = self.param("inner_radius");
        let angle = self.param("angle");
        for i in 0..4 {
            let (exit_road, success) =
                self.create_circular_part(ctx, &attach_road, i, radius_exit, radius_inner, angle);
            ok = ok && success;
            if i < 3 {
                ok = ctx.create_adverse_road(&exit_road) && ok;
                attach_road = exit_road.negative();
            }
        }
        self.respawn_roads = self.sockets.iter().map(|s| s.negative.clone()).collect();
        ok
    }

    fn create_circular_part(
        &mut self,
        ctx: &mut Ctx,
        road: &RoadId,
        part_idx: usize,
        radius_exit: f64,
        radius_inner: f64,
        angle: f64,
    ) -> (RoadId, bool) {
        let mut none_cross = true;
        self.set_part_idx(part_idx);
        let lanes = if part_idx == 0 {
            ctx.global
                .lanes(road)
                .map(|l| l.to_vec())
                .unwrap_or_default()
        } else {
            ctx.road_lanes(road)
        };
        let n = lanes.len();
        let w = lanes.last().map(|l| l.width_at(0.0)).unwrap_or(3.5);
        let radius_big = (n * 2 - 1) as f64 * w + radius_inner;
        let bs = [LineType::Broken, LineType::Side];
        // circular part 0
        let seg_start = road.to.clone();
        let seg_end = self.add_road_node();
        let segment = RoadId::new(seg_start, seg_end.clone());
        let Some(right_lane) = lanes.last() else {
            return (segment, false);
        };
        let (bend, straight) = create_bend_straight(
            right_lane,
            10.0,
            radius_exit,
            angle.to_radians(),
            true,
            w,
            bs,
            20.0,
        );
        let ignore_node = self.road_node((part_idx + 3) % 4, 0);
        let ignore = RoadId::new(ignore_node.clone(), ignore_node);
        none_cross =
            ctx.create_road_from_ignoring(bend, n, &segment, Style::default(), Some(&ignore))
                && none_cross;
        set_ring_types(ctx, &segment, n);
        // circular part 1
        let tool = Lane::straight(
            straight.position(-5.0, 0.0),
            straight.position(0.0, 0.0),
            3.5,
            [LineType::Broken; 2],
        );
        let (bend, straight_to_next) = create_bend_straight(
            &tool,
            10.0,
            radius_big,
            (2.0 * angle - 90.0).to_radians(),
            false,
            w,
            bs,
            20.0,
        );
        let seg_end2 = self.add_road_node();
        let segment = RoadId::new(seg_end, seg_end2.clone());
        none_cross = ctx.create_road_from(bend, n, &segment, Style::default()) && none_cross;
        self.extra_spawn_roads.push(segment);
        // circular part 2 and the exit straight
        let tool = Lane::straight(
            straight_to_next.position(-5.0, 0.0),
            straight_to_next.position(0.0, 0.0),
            3.5,
            [LineType::Broken; 2],
        );
        let (bend, straight) = create_bend_straight(
            &tool,
            35.0,
            radius_exit,
            angle.to_radians(),
            true,
            w,
            bs,
            20.0,
        );
        let seg_end3 = if part_idx < 3 {
            self.add_road_node()
        } else {
            self.pre().negative.from
        };
        let segment = RoadId::new(seg_end2, seg_end3.clone());
        none_cross = ctx.create_road_from(bend, n, &segment, Style::default()) && none_cross;
        set_ring_types(ctx, &segment, n);
        let exit_end = self.add_road_node();
        let exit_road = RoadId::new(seg_end3, exit_end);
        if part_idx < 3 {
            none_cross =
                ctx.create_road_from(straight, n, &exit_road, Style::default()) && none_cross;
            self.add_socket(exit_road.clone());
        }
        // circular part 3
        let segment = RoadId::new(
            self.road_node(part_idx, 1),
            self.road_node((part_idx + 1) % 4, 0),
        );
        let tool = Lane::straight(
            straight_to_next.position(-6.0, 0.0),
            straight_to_next.position(0.0, 0.0),
            3.5,
            [LineType::Broken; 2],
        );
        let beneath = (n * 2 - 1) as f64 * w / 2.0 + radius_exit;
        let cos = angle.to_radians().cos();
        let radius_this_seg = beneath / cos - radius_exit;
        let (bend, _) = create_bend_straight(
            &tool,
            5.0,
            radius_this_seg,
            (180.0 - 2.0 * angle).to_radians(),
            false,
            w,
            bs,
            20.0,
        );
        let was = ctx.check;
        ctx.check = false;
        ctx.create_road_from(bend, n, &segment, Style::default());
        ctx.check = was;
        if let Some(lanes) = ctx.net.lanes_mut(&segment) {
            for (k, lane) in lanes.iter_mut().enumerate() {
                lane.line_types = if k == 0 {
                    if n > 1 {
                        [LineType::Continuous, LineType::Broken]
                    } else {
                        [LineType::Continuous, LineType::None]
                    }
                } else {
                    [LineType::Broken, LineType::Broken]
                };
            }
        }
        (exit_road, none_cross)
    }
}

/// Roundabout entry/exit arcs: no lines except the outer side.
fn set_ring_types(ctx: &mut Ctx, road: &RoadId, n: usize) {
    if let Some(lanes) = ctx.net.lanes_mut(road) {
        for (k, lane) in lanes.iter_mut().enumerate() {
            lane.line_types = if k + 1 == n {
                [LineType::None, LineType::Side]
            } else {
                [LineType::None; 2]
            };
        }
    }
}
