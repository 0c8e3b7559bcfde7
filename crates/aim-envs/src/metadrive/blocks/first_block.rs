//! The first block `I` (upstream's `first_block.py`): the spawn road `> -> >>` and the road
//! `>> -> >>>` after it, along +x, with their opposite roads.

use std::collections::BTreeMap;

use super::road_builder::{extend_straight_lane, Ctx, Style};
use super::{Block, BlockType, Socket, ENTRANCE_LENGTH};
use crate::metadrive::lane::{Lane, LineType};
use crate::metadrive::network::{RoadId, RoadNetwork};
use crate::metadrive::random_state::RandomState;

impl Block {
    /// Builds the first block `I` (lanes `> -> >>` of 10 m and `>> -> >>>` of
    /// `exit_length - 10` m along +x, the rightmost lane on y = 0, plus their opposite roads).
    pub fn first(lane_width: f64, lane_num: usize, exit_length: f64) -> Block {
        let global = RoadNetwork::new();
        let mut ctx = Ctx {
            global: &global,
            net: RoadNetwork::new(),
            check: false,
        };
        let basic = Lane::straight(
            [0.0, 0.0],
            [ENTRANCE_LENGTH, 0.0],
            lane_width,
            [LineType::Broken, LineType::Side],
        );
        let spawn_road = RoadId::new(">", ">>");
        ctx.create_road_from(basic.clone(), lane_num, &spawn_road, Style::default());
        ctx.create_adverse_road(&spawn_road);
        let next = extend_straight_lane(
            &basic,
            exit_length - ENTRANCE_LENGTH,
            [LineType::Broken, LineType::Side],
        );
        let other = RoadId::new(">>", ">>>");
        ctx.create_road_from(next, lane_num, &other, Style::default());
        ctx.create_adverse_road(&other);
        let name = "0I".to_string();
        Block {
            block_type: BlockType::First,
            index: 0,
            sockets: vec![Socket::from_positive(
                format!("{name}-socket0"),
                other.clone(),
            )],
            name,
            pre_socket: None,
            params: BTreeMap::new(),
            network: ctx.net,
            respawn_roads: vec![other],
            extra_spawn_roads: Vec::new(),
            ramp_fix: false,
            rng: RandomState::new(0),
            trials: 0,
            part_idx: 0,
            road_idx: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::metadrive::blocks::*;
    use crate::metadrive::lane::{LineColor, LineType};
    use crate::metadrive::network::RoadId;

    #[test]
    fn first_block_layout() {
        let b = Block::first(3.5, 3, 50.0);
        let lanes = b
            .network
            .lanes(&RoadId::new(">", ">>"))
            .expect("spawn road");
        assert_eq!(lanes.len(), 3);
        for (i, l) in lanes.iter().enumerate() {
            let y = (2 - i) as f64 * 3.5;
            assert!((l.start()[1] - y).abs() < 1e-12 && (l.end()[0] - 10.0).abs() < 1e-12);
        }
        assert_eq!(
            lanes[0].line_types,
            [LineType::Continuous, LineType::Broken]
        );
        assert_eq!(lanes[0].line_colors[0], LineColor::Yellow);
        assert_eq!(lanes[2].line_types, [LineType::Broken, LineType::Side]);
        let opp = b
            .network
            .lanes(&RoadId::new("->>", "->"))
            .expect("opposite road");
        assert!(
            (opp[0].start()[1] - 10.5).abs() < 1e-12 && (opp[2].start()[1] - 17.5).abs() < 1e-12
        );
        assert!((opp[0].start()[0] - 10.0).abs() < 1e-12);
        let main = b.network.lanes(&RoadId::new(">>", ">>>")).expect("road 2");
        assert!((main[0].length() - 40.0).abs() < 1e-12);
        assert_eq!(b.sockets[0].positive, RoadId::new(">>", ">>>"));
    }
}
