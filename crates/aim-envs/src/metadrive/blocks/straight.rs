//! The straight block `S` (upstream's `straight.py`).

use super::road_builder::{extend_straight_lane, Ctx, Style};
use super::Block;
use crate::metadrive::lane::LineType;
use crate::metadrive::network::RoadId;

impl Block {
    pub(super) fn plug_straight(&mut self, ctx: &mut Ctx) -> bool {
        self.set_part_idx(0);
        let lanes = self.positive_lanes(ctx);
        let Some(basic) = lanes.last() else {
            return false;
        };
        let new_lane = extend_straight_lane(
            basic,
            self.param("length"),
            [LineType::Broken, LineType::Side],
        );
        let start = self.pre().positive.to;
        let end = self.add_road_node();
        let road = RoadId::new(start, end);
        let mut ok = ctx.create_road_from(new_lane, lanes.len(), &road, Style::default());
        ok = ctx.create_adverse_road(&road) && ok;
        self.add_socket(road);
        ok
    }
}
