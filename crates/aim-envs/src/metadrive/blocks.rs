//! The block vocabulary of MetaDrive's procedural maps (`component/pgblock/*`): the first block
//! `I`, straight `S`, curve `C`, in-ramp `r`, out-ramp `R`, 4-way intersection `X`, T-junction
//! `T` and roundabout `O`, with their sockets (the road pairs a next block plugs into).
//!
//! Each block builds its own [`RoadNetwork`] from the socket it plugs into, exactly as upstream
//! (same node names, lane order, line types and colours, floating-point operation order), and
//! reports whether its outer sidewalk edges overlap roads already in the map (upstream's
//! `check_lane_on_road`), which drives the retries of the map generator in [`super::map`].

use std::collections::{BTreeMap, VecDeque};
use std::f64::consts::PI;

use super::lane::{ExtensionDirection, Lane, LineColor, LineType};
use super::network::{RoadId, RoadNetwork, DECORATION_END, DECORATION_START};
use super::random_state::RandomState;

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
    rng: RandomState,
    trials: u32,
    part_idx: usize,
    road_idx: usize,
}

/// How `create_road_from` styles the lanes of a new road.
#[derive(Clone, Copy, Debug)]
struct Style {
    toward_smaller: bool,
    center: LineType,
    side: LineType,
    inner: LineType,
    center_color: LineColor,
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
struct Ctx<'a> {
    global: &'a RoadNetwork,
    net: RoadNetwork,
    check: bool,
}

impl Ctx<'_> {
    /// `check_lane_on_road`: true when samples 1, 2, ... m along `lane`, at `positive` half
    /// widths to its right, fall on a lane already in the map.
    fn crosses(&self, lane: &Lane, positive: f64, ignored: Option<&RoadId>) -> bool {
        if !self.check {
            return false;
        }
        check_lane_on_road(self.global, lane, positive, ignored)
    }

    /// `CreateRoadFrom`: `lane_num` lanes from `lane` (the rightmost when `toward_smaller`,
    /// else the leftmost), added to `road`; returns "no overlap" for `lane`'s sidewalk edge.
    fn create_road_from(&mut self, lane: Lane, lane_num: usize, road: &RoadId, st: Style) -> bool {
        self.create_road_from_ignoring(lane, lane_num, road, st, None)
    }

    fn create_road_from_ignoring(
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
    fn create_adverse_road(&mut self, positive: &RoadId) -> bool {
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

    fn road_lanes(&self, road: &RoadId) -> Vec<Lane> {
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
            rng: RandomState::new(0),
            trials: 0,
            part_idx: 0,
            road_idx: 0,
        }
    }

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
                BlockType::InRamp => self.plug_in_ramp(&mut ctx),
                BlockType::OutRamp => self.plug_out_ramp(&mut ctx),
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

    fn plug_straight(&mut self, ctx: &mut Ctx) -> bool {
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

    fn plug_curve(&mut self, ctx: &mut Ctx) -> bool {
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

    fn ramp_geometry() -> (f64, f64) {
        let a = 10.0f64.to_radians();
        (a.sin(), a.cos())
    }

    fn plug_in_ramp(&mut self, ctx: &mut Ctx) -> bool {
        const RADIUS: f64 = 40.0;
        const CONNECT: f64 = 20.0;
        const RAMP_LEN: f64 = 15.0;
        const EXTRA_PART: f64 = 10.0;
        const SOCKET_LEN: f64 = 20.0;
        const LANE_TYPE: [LineType; 2] = [LineType::Continuous, LineType::Continuous];
        let angle = 10.0f64.to_radians();
        let length = self.param("length");
        let extension_length = self.param("extension_length");
        let lanes = self.positive_lanes(ctx);
        let Some(basic) = lanes.last().cloned() else {
            return false;
        };
        let n = lanes.len();
        let w = basic.width_at(0.0);
        let cont_side = Style {
            side: LineType::Continuous,
            ..Style::default()
        };
        self.set_part_idx(0);
        let (sin_a, cos_a) = Self::ramp_geometry();
        let longitude_len = sin_a * RADIUS * 2.0 + cos_a * CONNECT + RAMP_LEN;
        let extend_lane = extend_straight_lane(
            &basic,
            longitude_len + EXTRA_PART,
            [LineType::Broken, LineType::Continuous],
        );
        let extend_road = RoadId::new(self.pre().positive.to, self.add_road_node());
        let mut ok = ctx.create_road_from(extend_lane, n, &extend_road, cont_side);
        if let Some(l) = ctx.net.lanes_mut(&extend_road).and_then(|v| v.last_mut()) {
            l.line_types = [
                if n != 1 {
                    LineType::Broken
                } else {
                    LineType::Continuous
                },
                LineType::Continuous,
            ];
        }
        ok = ctx.create_adverse_road(&extend_road) && ok;
        if let Some(l) = ctx
            .net
            .lanes_mut(&extend_road.negative())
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
        let extend_lane = ctx.road_lanes(&extend_road).pop().unwrap_or(basic.clone());
        // main acceleration part
        let acc_side_lane = extend_straight_lane(
            &extend_lane,
            length + extension_length,
            [extend_lane.line_types[0], LineType::Side],
        );
        let acc_road = RoadId::new(extend_road.to.clone(), self.add_road_node());
        ok = ctx.create_road_from(acc_side_lane, n, &acc_road, cont_side) && ok;
        ok = ctx.create_adverse_road(&acc_road) && ok;
        if let Some(l) = ctx.net.lanes_mut(&acc_road).and_then(|v| v.last_mut()) {
            l.line_types = [
                if n == 1 {
                    LineType::Continuous
                } else {
                    LineType::Broken
                },
                LineType::Broken,
            ];
        }
        let acc_side_lane = ctx.road_lanes(&acc_road).pop().unwrap_or(basic.clone());
        // socket part
        let socket_side_lane =
            extend_straight_lane(&acc_side_lane, SOCKET_LEN, acc_side_lane.line_types);
        let socket_road = RoadId::new(acc_road.to.clone(), self.add_road_node());
        ok = ctx.create_road_from(socket_side_lane, n, &socket_road, cont_side) && ok;
        ok = ctx.create_adverse_road(&socket_road) && ok;
        self.add_socket(socket_road);
        // ramp part
        self.set_part_idx(1);
        let lateral_dist = (1.0 - cos_a) * RADIUS * 2.0 + sin_a * CONNECT;
        let end_point = extend_lane.position(EXTRA_PART + RAMP_LEN, lateral_dist + w);
        let start_point = extend_lane.position(EXTRA_PART, lateral_dist + w);
        let mut straight_part = Lane::straight(start_point, end_point, w, LANE_TYPE);
        straight_part.speed_limit = 12.0;
        let straight_road = RoadId::new(self.add_road_node(), self.add_road_node());
        ctx.net.add_lane(
            &straight_road.from,
            &straight_road.to,
            straight_part.clone(),
        );
        if ok {
            ok = !ctx.crosses(&straight_part, 0.95, None);
        }
        self.respawn_roads.push(straight_road.clone());
        let (bend_1, connect_part) = create_bend_straight(
            &straight_part,
            CONNECT,
            RADIUS,
            angle,
            false,
            w,
            LANE_TYPE,
            12.0,
        );
        let bend_1_road = RoadId::new(straight_road.to.clone(), self.add_road_node());
        let connect_road = RoadId::new(bend_1_road.to.clone(), self.add_road_node());
        ctx.net
            .add_lane(&bend_1_road.from, &bend_1_road.to, bend_1.clone());
        ctx.net
            .add_lane(&connect_road.from, &connect_road.to, connect_part.clone());
        if ok {
            ok = !ctx.crosses(&bend_1, 0.95, None) && !ctx.crosses(&connect_part, 0.95, None);
        }
        let (bend_2, mut acc_lane) = create_bend_straight(
            &connect_part,
            length,
            RADIUS,
            angle,
            true,
            w,
            LANE_TYPE,
            12.0,
        );
        acc_lane.line_types = [LineType::Broken, LineType::Continuous];
        let bend_2_road = RoadId::new(connect_road.to.clone(), self.road_node(0, 0));
        ctx.net
            .add_lane(&bend_2_road.from, &bend_2_road.to, bend_2.clone());
        ctx.net
            .add_lane(&acc_road.from, &acc_road.to, acc_lane.clone());
        if ok {
            ok = !ctx.crosses(&bend_2, 0.95, None) && !ctx.crosses(&acc_lane, 0.95, None);
        }
        let start = acc_lane.end();
        let merge = Lane::extending(
            ExtensionDirection::Shrink,
            start,
            [start[0] + extension_length, start[1]],
            w,
            [LineType::None, LineType::Continuous],
        );
        ctx.net.add_lane(DECORATION_START, DECORATION_END, merge);
        ok
    }

    fn plug_out_ramp(&mut self, ctx: &mut Ctx) -> bool {
        const RADIUS: f64 = 40.0;
        const CONNECT: f64 = 20.0;
        const RAMP_LEN: f64 = 15.0;
        const EXTRA_LEN: f64 = 15.0;
        const LANE_TYPE: [LineType; 2] = [LineType::Continuous, LineType::Continuous];
        let angle = 10.0f64.to_radians();
        let (sin_a, cos_a) = Self::ramp_geometry();
        let dec_lane_len = self.param("length");
        let extension_len = self.param("extension_length");
        let longitude_len = sin_a * RADIUS * 2.0 + cos_a * CONNECT + RAMP_LEN + EXTRA_LEN;
        let lanes = self.positive_lanes(ctx);
        let Some(basic) = lanes.last().cloned() else {
            return false;
        };
        let n = lanes.len();
        let w = basic.width_at(0.0);
        let cont_side = Style {
            side: LineType::Continuous,
            ..Style::default()
        };
        self.set_part_idx(0);
        let dec_lane = extend_straight_lane(
            &basic,
            dec_lane_len + extension_len,
            [basic.line_types[0], LineType::Side],
        );
        let dec_road = RoadId::new(self.pre().positive.to, self.add_road_node());
        let mut ok = ctx.create_road_from(dec_lane, n, &dec_road, cont_side);
        ok = ctx.create_adverse_road(&dec_road) && ok;
        if let Some(l) = ctx.net.lanes_mut(&dec_road).and_then(|v| v.last_mut()) {
            l.line_types = [
                if n == 1 {
                    LineType::Continuous
                } else {
                    LineType::Broken
                },
                LineType::Broken,
            ];
        }
        let dec_right_lane = ctx.road_lanes(&dec_road).pop().unwrap_or(basic.clone());
        let extend_lane = extend_straight_lane(
            &dec_right_lane,
            longitude_len,
            [dec_right_lane.line_types[0], LineType::Continuous],
        );
        let extend_road = RoadId::new(dec_road.to.clone(), self.add_road_node());
        ok = ctx.create_road_from(extend_lane, n, &extend_road, cont_side) && ok;
        ok = ctx.create_adverse_road(&extend_road) && ok;
        if let Some(l) = ctx
            .net
            .lanes_mut(&extend_road.negative())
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
        self.add_socket(extend_road);
        self.set_part_idx(1);
        let start = dec_right_lane.position(0.0, w);
        let merge = Lane::extending(
            ExtensionDirection::Extend,
            start,
            [start[0] + extension_len, start[1]],
            w,
            [LineType::None, LineType::Continuous],
        );
        let merge_end = merge.end();
        ctx.net.add_lane(DECORATION_START, DECORATION_END, merge);
        let deacc_end = dec_right_lane.position(dec_right_lane.length(), w);
        let deacc_lane = Lane::straight(
            merge_end,
            deacc_end,
            w,
            [LineType::Broken, LineType::Continuous],
        );
        ctx.net
            .add_lane(&dec_road.from, &dec_road.to, deacc_lane.clone());
        if ok {
            ok = !ctx.crosses(&deacc_lane, 0.95, None);
        }
        let (bend_1, connect_part) = create_bend_straight(
            &deacc_lane,
            CONNECT,
            RADIUS,
            angle,
            true,
            w,
            LANE_TYPE,
            12.0,
        );
        let bend_1_road = RoadId::new(dec_road.to.clone(), self.add_road_node());
        let connect_road = RoadId::new(bend_1_road.to.clone(), self.add_road_node());
        ctx.net
            .add_lane(&bend_1_road.from, &bend_1_road.to, bend_1.clone());
        ctx.net
            .add_lane(&connect_road.from, &connect_road.to, connect_part.clone());
        if ok {
            ok = !ctx.crosses(&bend_1, 0.95, None) && !ctx.crosses(&connect_part, 0.95, None);
        }
        let (bend_2, straight_part) = create_bend_straight(
            &connect_part,
            RAMP_LEN,
            RADIUS,
            angle,
            false,
            w,
            LANE_TYPE,
            12.0,
        );
        let bend_2_road = RoadId::new(connect_road.to.clone(), self.add_road_node());
        let straight_road = RoadId::new(bend_2_road.to.clone(), self.add_road_node());
        ctx.net
            .add_lane(&bend_2_road.from, &bend_2_road.to, bend_2.clone());
        ctx.net.add_lane(
            &straight_road.from,
            &straight_road.to,
            straight_part.clone(),
        );
        if ok {
            ok = !ctx.crosses(&bend_2, 0.95, None) && !ctx.crosses(&straight_part, 0.95, None);
        }
        ok
    }

    fn plug_intersection(&mut self, ctx: &mut Ctx) -> bool {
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

    /// T-junction: removes the arm `t_type` (0 right, 1 straight, 2 left of the entry) and every
    /// turn into or out of it (`TInterSection._exclude_lanes`).
    fn exclude_lanes(&mut self, ctx: &mut Ctx) {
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

    fn plug_roundabout(&mut self, ctx: &mut Ctx) -> bool {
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

#[cfg(test)]
mod tests {
    use super::*;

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
