//! The block vocabulary of MetaDrive's procedural maps (`component/pgblock/*`): the first block
//! `I`, straight `S`, curve `C`, in-ramp `r`, out-ramp `R`, 4-way intersection `X`, T-junction
//! `T` and roundabout `O`, with their sockets (the road pairs a next block plugs into).
//!
//! Each block builds its own [`RoadNetwork`] from the socket it plugs into, exactly as upstream
//! (same node names, lane order, line types and colours, floating-point operation order), and
//! reports whether its outer sidewalk edges overlap roads already in the map (upstream's
//! `check_lane_on_road`), which drives the retries of the map generator in [`super::map`].
//!
//! Files, after upstream's `component/pgblock/`: `first_block` (`I`), `straight` (`S`), `curve`
//! (`C`), `ramp` (`r` and `R`, one builder), `std_intersection` (`X`), `std_t_intersection` (`T`),
//! `roundabout` (`O`), and `road_builder`, the road construction they share; here the block
//! types, their parameters and sockets, and the construction they go through.

mod curve;
mod first_block;
mod ramp;
mod road_builder;
mod roundabout;
mod std_intersection;
mod std_t_intersection;
mod straight;

pub use road_builder::check_lane_on_road;

use std::collections::BTreeMap;

use ramp::Ramp;
use road_builder::Ctx;

use crate::metadrive::lane::Lane;
use crate::metadrive::network::{RoadId, RoadNetwork};
use crate::metadrive::random_state::RandomState;

/// Sidewalk width beyond the road edge (m), `PGDrivableAreaProperty.SIDEWALK_WIDTH`.
pub const SIDEWALK_WIDTH: f64 = 2.0;
/// Gap between the edge line and the sidewalk used by the overlap test (m).
pub const SIDEWALK_LINE_DIST: f64 = 0.6;
/// Length of the first block's entrance road `> -> >>` (m).
pub const ENTRANCE_LENGTH: f64 = 10.0;

/// A block type and its one-letter id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BlockType {
    /// `I`: the first block, 10 m + (exit_length - 10) m straight along +x.
    First,
    /// `S`: straight, `length` 40..80 m.
    Straight,
    /// `C`: curve (`length` of the straight after the arc 40..80, `radius` 25..60, `angle`
    /// 45..135 deg, `dir` 0 = left / 1 = right).
    Curve,
    /// `r`: in-ramp on a straight (`length`, `extension_length` 20..40 m).
    InRamp,
    /// `R`: out-ramp on a straight (`length`, `extension_length` 20..40 m).
    OutRamp,
    /// `X`: 4-way intersection (turn radius 10 m, exits 35 m), three sockets.
    Intersection,
    /// `T`: T-junction (`t_type` 0..2 picks the removed arm), two sockets.
    TIntersection,
    /// `O`: roundabout (`exit_radius` 5..15, `inner_radius` 15..45, `angle` 60), three sockets.
    Roundabout,
}

impl BlockType {
    /// The one-letter id.
    pub fn id(self) -> char {
        match self {
            BlockType::First => 'I',
            BlockType::Straight => 'S',
            BlockType::Curve => 'C',
            BlockType::InRamp => 'r',
            BlockType::OutRamp => 'R',
            BlockType::Intersection => 'X',
            BlockType::TIntersection => 'T',
            BlockType::Roundabout => 'O',
        }
    }

    /// The block type with this id.
    pub fn from_id(c: char) -> Option<BlockType> {
        Some(match c {
            'I' => BlockType::First,
            'S' => BlockType::Straight,
            'C' => BlockType::Curve,
            'r' => BlockType::InRamp,
            'R' => BlockType::OutRamp,
            'X' => BlockType::Intersection,
            'T' => BlockType::TIntersection,
            'O' => BlockType::Roundabout,
            _ => return None,
        })
    }

    /// Parameter space, sorted by name as gym's `Dict` space sorts it.
    fn param_space(self) -> &'static [(&'static str, Space)] {
        use Space::*;
        match self {
            BlockType::First => &[],
            BlockType::Straight => &[("length", Box(40.0, 80.0))],
            BlockType::Curve => &[
                ("angle", Box(45.0, 135.0)),
                ("dir", Discrete(0, 1)),
                ("length", Box(40.0, 80.0)),
                ("radius", Box(25.0, 60.0)),
            ],
            BlockType::InRamp | BlockType::OutRamp => &[
                ("extension_length", Box(20.0, 40.0)),
                ("length", Box(20.0, 40.0)),
            ],
            BlockType::Intersection => &[
                ("change_lane_num", Discrete(0, 1)),
                ("decrease_increase", Discrete(0, 1)),
                ("radius", Const(10.0)),
            ],
            BlockType::TIntersection => &[
                ("change_lane_num", Discrete(0, 1)),
                ("decrease_increase", Discrete(0, 1)),
                ("radius", Const(10.0)),
                ("t_type", Discrete(0, 2)),
            ],
            BlockType::Roundabout => &[
                ("angle", Const(60.0)),
                ("exit_radius", Box(5.0, 15.0)),
                ("inner_radius", Box(15.0, 45.0)),
            ],
        }
    }
}

/// One entry of a parameter space (MetaDrive's `BoxSpace`, `DiscreteSpace`, `ConstantSpace`,
/// all wrapped in float32 / int64 gym boxes of shape (1,)).
#[derive(Clone, Copy, Debug)]
enum Space {
    Box(f64, f64),
    Discrete(i64, i64),
    Const(f64),
}

impl Space {
    /// The value for the space's uniform draw `u` (every entry of a block gets the same `u`
    /// because upstream seeds each sub-space with the same seed).
    fn value(self, u: f64) -> f64 {
        match self {
            Space::Box(lo, hi) => (lo + (hi - lo) * u) as f32 as f64,
            Space::Discrete(lo, hi) => {
                let lo = lo as f64;
                let hi = hi as f64 + 1.0;
                (lo + (hi - lo) * u).floor()
            }
            Space::Const(v) => v,
        }
    }
}

/// A socket: a forward road a next block continues from, with its opposite-direction road.
#[derive(Clone, Debug, PartialEq)]
pub struct Socket {
    /// `"{block name}-socket{i}"`.
    pub index: String,
    /// The forward road (ends at the node the next block starts from).
    pub positive: RoadId,
    /// The opposite-direction road (starts where the next block's roads end).
    pub negative: RoadId,
}

impl Socket {
    fn from_positive(index: String, positive: RoadId) -> Socket {
        let negative = positive.negative();
        Socket {
            index,
            positive,
            negative,
        }
    }

    /// Whether `node` is one of the socket's road nodes.
    pub fn is_socket_node(&self, node: &str) -> bool {
        [
            &self.positive.from,
            &self.positive.to,
            &self.negative.from,
            &self.negative.to,
        ]
        .iter()
        .any(|n| *n == node)
    }
}

/// A block of a map: its type, sampled parameters, its roads, sockets and traffic spawn roads.
#[derive(Clone, Debug)]
pub struct Block {
    /// The block type.
    pub block_type: BlockType,
    /// Position in the map (0 = first block).
    pub index: usize,
    /// `"{index}{id}"`, e.g. `"2C"`.
    pub name: String,
    /// The previous block's socket this block plugs into (`None` for the first block).
    pub pre_socket: Option<Socket>,
    /// Sampled parameters by name (as the fixtures' `config`; `dir`, `t_type` etc. as floats).
    pub params: BTreeMap<String, f64>,
    /// This block's sockets in order (`get_socket_list()`).
    pub sockets: Vec<Socket>,
    /// The roads this block added to the map, in upstream's order (decoration lanes included).
    pub network: RoadNetwork,
    /// Roads where traffic may spawn (`get_respawn_roads()`), after upstream's removals.
    pub respawn_roads: Vec<RoadId>,
    /// Roundabout only: the inner ring roads that also take traffic (`intermediate_spawn_places`).
    pub extra_spawn_roads: Vec<RoadId>,
    /// Ramps (`r`, `R`) only: lay the merge taper along the road (see [`Block::set_ramp_fix`]).
    ramp_fix: bool,
    rng: RandomState,
    trials: u32,
    part_idx: usize,
    road_idx: usize,
}

impl Block {
    /// A block of `block_type` at `index` plugging into `pre_socket`, with its own generator
    /// seeded like `get_np_random(seed)`; samples its parameters once, as upstream's constructor
    /// does (those values are replaced at each [`Block::construct`]).
    pub fn new(block_type: BlockType, index: usize, pre_socket: Socket, seed: u64) -> Block {
        let mut b = Block {
            block_type,
            index,
            name: format!("{}{}", index, block_type.id()),
            pre_socket: Some(pre_socket),
            params: BTreeMap::new(),
            sockets: Vec::new(),
            network: RoadNetwork::new(),
            respawn_roads: Vec::new(),
            extra_spawn_roads: Vec::new(),
            ramp_fix: false,
            rng: RandomState::from_metadrive_seed(seed),
            trials: 0,
            part_idx: 0,
            road_idx: 0,
        };
        b.sample_parameters();
        b
    }

    /// A block with given parameters (for replaying a recorded map): no random draws.
    pub fn with_params(
        block_type: BlockType,
        index: usize,
        pre_socket: Socket,
        params: BTreeMap<String, f64>,
    ) -> Block {
        let mut b = Block::new(block_type, index, pre_socket, 0);
        b.params = params;
        b
    }

    /// Builds the ramps' merge tapers along their road instead of upstream's world +x (takes
    /// effect at the next [`Block::construct`] or [`Block::build`]; other blocks ignore it).
    ///
    /// Upstream's `create_extension` (`component/pgblock/create_pg_block_utils.py`, line 29,
    /// `extension_end = start_position + [extension_lane_length, 0.0]`) ends the taper
    /// `extension_lane_length` metres along world +x whatever the road's heading. The out-ramp
    /// then lays its decoration lane, and the deceleration lane that starts at its end, across
    /// the road, and the exit ramp continues from that deceleration lane; the in-ramp lays its
    /// decoration lane from the acceleration lane's end along +x. With the fix both end
    /// `extension_lane_length` metres along the lane they attach to, which is what upstream
    /// builds when the road heads exactly along +x.
    pub fn set_ramp_fix(&mut self, on: bool) {
        self.ramp_fix = on;
    }

    /// Whether the ramps' merge tapers are built along their road ([`Block::set_ramp_fix`]).
    pub fn ramp_fix(&self) -> bool {
        self.ramp_fix
    }

    /// Number of construction attempts so far (`number_of_sample_trial`).
    pub fn trials(&self) -> u32 {
        self.trials
    }

    /// `sample_parameters`: a seed from the block's generator, one uniform draw from a generator
    /// seeded with it, mapped through every entry of the parameter space.
    fn sample_parameters(&mut self) {
        let seed = self.rng.randint(0, 1_000_000) as u64;
        let u = RandomState::from_metadrive_seed(seed).random_sample();
        self.params = self
            .block_type
            .param_space()
            .iter()
            .map(|(k, s)| (k.to_string(), s.value(u)))
            .collect();
        if matches!(
            self.block_type,
            BlockType::Intersection | BlockType::TIntersection
        ) {
            // StdInterSection / StdTInterSection force change_lane_num = 0.
            self.params.insert("change_lane_num".into(), 0.0);
        }
    }

    /// A parameter (0 when absent).
    pub fn param(&self, name: &str) -> f64 {
        self.params.get(name).copied().unwrap_or(0.0)
    }

    /// Socket names in order (`get_socket_indices()`).
    pub fn socket_indices(&self) -> Vec<String> {
        self.sockets.iter().map(|s| s.index.clone()).collect()
    }

    /// `get_socket(i)`: the socket, and for intersections and roundabouts, the removal of its
    /// opposite road from the traffic spawn roads (a block now occupies it).
    pub fn take_socket(&mut self, i: usize) -> Option<Socket> {
        let s = self.sockets.get(i)?.clone();
        if matches!(
            self.block_type,
            BlockType::Intersection | BlockType::TIntersection | BlockType::Roundabout
        ) {
            if let Some(p) = self.respawn_roads.iter().position(|r| *r == s.negative) {
                self.respawn_roads.remove(p);
            }
        }
        Some(s)
    }

    /// The trigger road of this block's traffic (`pre_block_socket.positive_road`).
    pub fn trigger_road(&self) -> Option<&RoadId> {
        self.pre_socket.as_ref().map(|s| &s.positive)
    }

    /// Roads whose lanes take traffic in MetaDrive's Trigger mode (`get_intermediate_spawn_lanes`),
    /// in upstream's order: intersections their spawn roads; roundabouts spawn roads then the ring
    /// roads; other blocks their forward roads then spawn roads not among them (the in-ramp
    /// without its socket road).
    pub fn intermediate_spawn_roads(&self) -> Vec<RoadId> {
        match self.block_type {
            BlockType::Intersection | BlockType::TIntersection => self.respawn_roads.clone(),
            BlockType::Roundabout => {
                let mut v = self.respawn_roads.clone();
                v.extend(self.extra_spawn_roads.iter().cloned());
                v
            }
            _ => {
                let mut v = self.network.positive_roads();
                for r in &self.respawn_roads {
                    if !v.contains(r) {
                        v.push(r.clone());
                    }
                }
                if self.block_type == BlockType::InRamp {
                    if let Some(s) = self.sockets.first() {
                        v.retain(|r| *r != s.positive);
                    }
                }
                v
            }
        }
    }

    fn set_part_idx(&mut self, x: usize) {
        self.part_idx = x;
        self.road_idx = 0;
    }

    fn add_road_node(&mut self) -> String {
        self.road_idx += 1;
        self.road_node(self.part_idx, self.road_idx - 1)
    }

    /// `"{block}{ID}{part}_{road}_"`.
    pub fn road_node(&self, part: usize, road: usize) -> String {
        format!("{}{}{}_{}_", self.index, self.block_type.id(), part, road)
    }

    fn add_socket(&mut self, positive: RoadId) {
        let idx = format!("{}-socket{}", self.name, self.sockets.len());
        self.sockets.push(Socket::from_positive(idx, positive));
    }

    /// Removes this block's roads from the map and clears its topology (`destruct_block`).
    pub fn destruct(&mut self, global: &mut RoadNetwork) {
        if self.block_type == BlockType::First {
            return;
        }
        global.subtract(&self.network);
        self.network = RoadNetwork::new();
        self.sockets.clear();
        self.respawn_roads.clear();
        self.extra_spawn_roads.clear();
    }

    /// `construct_block`: samples new parameters, builds the block against the map `global`,
    /// adds its roads to `global`, and returns whether it fits without overlap.
    pub fn construct(&mut self, global: &mut RoadNetwork) -> bool {
        self.sample_parameters();
        self.build(global, true)
    }

    /// Builds the block with its current parameters (overlap checks when `check`) and adds its
    /// roads to `global`. Returns false on overlap (always true without checks).
    pub fn build(&mut self, global: &mut RoadNetwork, check: bool) -> bool {
        global.subtract(&self.network);
        self.network = RoadNetwork::new();
        self.sockets.clear();
        self.respawn_roads.clear();
        self.extra_spawn_roads.clear();
        self.part_idx = 0;
        self.road_idx = 0;
        self.trials += 1;
        let ok = {
            let mut ctx = Ctx {
                global,
                net: RoadNetwork::new(),
                check,
            };
            let ok = match self.block_type {
                BlockType::First => true,
                BlockType::Straight => self.plug_straight(&mut ctx),
                BlockType::Curve => self.plug_curve(&mut ctx),
                BlockType::InRamp => self.plug_ramp(&mut ctx, Ramp::In),
                BlockType::OutRamp => self.plug_ramp(&mut ctx, Ramp::Out),
                BlockType::Intersection => self.plug_intersection(&mut ctx),
                BlockType::TIntersection => {
                    let ok = self.plug_intersection(&mut ctx);
                    self.exclude_lanes(&mut ctx);
                    ok
                }
                BlockType::Roundabout => self.plug_roundabout(&mut ctx),
            };
            self.network = ctx.net;
            ok
        };
        global.merge(&self.network);
        ok
    }

    fn pre(&self) -> Socket {
        self.pre_socket
            .clone()
            .unwrap_or_else(|| Socket::from_positive(String::new(), RoadId::new(">>", ">>>")))
    }

    /// Forward lanes of the socket this block plugs into.
    fn positive_lanes(&self, ctx: &Ctx) -> Vec<Lane> {
        ctx.global
            .lanes(&self.pre().positive)
            .map(|l| l.to_vec())
            .unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_parameters_share_one_draw() {
        let first = Block::first(3.5, 3, 50.0);
        let s = first.sockets[0].clone();
        let b = Block::new(BlockType::Curve, 1, s, 1234);
        let u = (b.param("length") - 40.0) / 40.0;
        assert!(((b.param("radius") - 25.0) / 35.0 - u).abs() < 1e-6);
        assert!(((b.param("angle") - 45.0) / 90.0 - u).abs() < 1e-6);
        assert_eq!(b.param("dir"), (2.0 * u).floor());
    }
}
