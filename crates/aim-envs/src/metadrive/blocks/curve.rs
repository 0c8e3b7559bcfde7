//! The curve block `C` (upstream's `curve.py`): an arc and the straight after it.

use super::road_builder::{create_bend_straight, Ctx, Style};
use super::Block;
use crate::metadrive::lane::LineType;
use crate::metadrive::network::RoadId;

impl Block {
    pub(super) fn plug_curve(&mut self, ctx: &mut Ctx) -> bool {
        let lanes = self.positive_lanes(ctx);
        let Some(basic) = lanes.last() else {
            return false;
        };
        let n = lanes.len();
        let start = self.pre().positive.to;
        let end = self.add_road_node();
        let road = RoadId::new(start, end.clone());
        let (curve, straight) = create_bend_straight(
            basic,
            self.param("length"),
            self.param("radius"),
            self.param("angle").to_radians(),
            self.param("dir") != 0.0,
            basic.width,
            [LineType::Broken, LineType::Side],
            20.0,
        );
        let mut ok = ctx.create_road_from(curve, n, &road, Style::default());
        ok = ctx.create_adverse_road(&road) && ok;
        let end2 = self.add_road_node();
        let road2 = RoadId::new(end, end2);
        ok = ctx.create_road_from(straight, n, &road2, Style::default()) && ok;
        ok = ctx.create_adverse_road(&road2) && ok;
        self.add_socket(road2);
        ok
    }
}
