//! The T-junction `T` (upstream's `t_intersection.py` as `std_t_intersection.py` configures it):
//! a 4-way intersection with one arm removed.

use super::road_builder::Ctx;
use super::{Block, Socket};
use crate::metadrive::lane::{LineColor, LineType};
use crate::metadrive::network::RoadId;

impl Block {
    /// T-junction: removes the arm `t_type` (0 right, 1 straight, 2 left of the entry) and every
    /// turn into or out of it (`TInterSection._exclude_lanes`).
    pub(super) fn exclude_lanes(&mut self, ctx: &mut Ctx) {
        let t = self.param("t_type") as usize;
        let pre = self.pre();
        let mut all: Vec<Socket> = self.sockets.clone();
        all.push(pre.clone());
        if t >= 3 || all.len() < 4 {
            return;
        }
        let start_node = all[t].negative.to.clone();
        let end_node = all[t].positive.from.clone();
        for (i, sock) in all.iter().enumerate() {
            if i == t {
                continue;
            }
            let exit_node = if i != 3 {
                sock.positive.from.clone()
            } else {
                sock.negative.from.clone()
            };
            ctx.net.remove_all_roads(&start_node, &exit_node);
            let entry_node = if i != 3 {
                sock.negative.to.clone()
            } else {
                sock.positive.to.clone()
            };
            ctx.net.remove_all_roads(&entry_node, &end_node);
        }
        // _change_vis
        let next = &all[(t + 1) % 4];
        let last = &all[(t + 3) % 4];
        let (mut next_pos, mut next_neg) = (next.positive.clone(), next.negative.clone());
        let (mut last_pos, mut last_neg) = (last.positive.clone(), last.negative.clone());
        if t == 2 {
            std::mem::swap(&mut next_pos, &mut next_neg);
        }
        if t == 0 {
            std::mem::swap(&mut last_pos, &mut last_neg);
        }
        let roads = [
            RoadId::new(last_neg.to.clone(), next_pos.from.clone()),
            RoadId::new(next_neg.to.clone(), last_pos.from.clone()),
        ];
        for (i, road) in roads.iter().enumerate() {
            let outside = if i == 0 {
                LineType::Side
            } else {
                LineType::None
            };
            if let Some(lanes) = ctx.net.lanes_mut(road) {
                let len = lanes.len();
                for (k, lane) in lanes.iter_mut().enumerate() {
                    lane.line_types = if k != len - 1 {
                        [LineType::None; 2]
                    } else {
                        [LineType::None, outside]
                    };
                    if k == 0 {
                        lane.line_colors = [LineColor::Yellow, LineColor::Grey];
                        if i == 1 {
                            lane.line_types[0] = LineType::None;
                        }
                    }
                }
            }
        }
        let removed = self.sockets.remove(t);
        ctx.net
            .remove_all_roads(&removed.positive.from, &removed.positive.to);
        ctx.net
            .remove_all_roads(&removed.negative.from, &removed.negative.to);
        if let Some(p) = self
            .respawn_roads
            .iter()
            .position(|r| *r == removed.negative)
        {
            self.respawn_roads.remove(p);
        }
    }
}
