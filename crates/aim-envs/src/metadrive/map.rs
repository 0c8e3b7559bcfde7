//! Procedural maps from a seed (MetaDrive's BIG algorithm, `component/algorithm/BIG.py`) and
//! maps loaded from the fixture JSON, plus a comparison of the two.
//!
//! [`Map::generate`] reproduces `PGMap` for `SafeMetaDriveEnv`: the first block, then blocks
//! sampled from the v2 distribution (C 0.3, S 0.1, r 0.1, R 0.1, X 0.15, T 0.15, O 0.1) with the
//! generator `get_np_random(seed)`, each constructed up to 5 times on overlap before the
//! previous block is rebuilt. It also reproduces the ego spawn (lane `(">", ">>", i)` with
//! `i = get_np_random(seed).randint(lane_num)`, the agent manager's draw, at s = 5) and the route
//! (destination: a socket of the last block chosen by `get_np_random(seed).choice(sockets)`;
//! breadth-first shortest path).

use std::collections::BTreeMap;

use serde_json::Value;

use super::blocks::{Block, BlockType, Socket};
use super::fixture_json::{arr, lane_index, line_pair, num, point, road_id, string, FormatError};
use super::lane::{ExtensionDirection, Lane, LaneKind, LineColor, LineType};
use super::network::{LaneIndex, RoadId, RoadNetwork, Route};
use super::random_state::RandomState;

/// Longitudinal spawn position of the ego on its lane (m), `spawn_longitude`.
pub const EGO_SPAWN_LONGITUDE: f64 = 5.0;
/// BIG's maximum construction attempts per block.
pub const MAX_TRIAL: u32 = 5;

/// Block types and probabilities of `PGBlockDistConfig.BLOCK_TYPE_DISTRIBUTION_V2` (zero-weight
/// entries kept: they take part in the cumulative sum).
const BLOCK_DIST: [(Option<BlockType>, f64); 15] = [
    (Some(BlockType::Curve), 0.3),
    (Some(BlockType::Straight), 0.1),
    (Some(BlockType::InRamp), 0.1),
    (Some(BlockType::OutRamp), 0.1),
    (Some(BlockType::Intersection), 0.15),
    (Some(BlockType::TIntersection), 0.15),
    (Some(BlockType::Roundabout), 0.1),
    (None, 0.0),
    (None, 0.0),
    (None, 0.0),
    (None, 0.0),
    (None, 0.0),
    (None, 0.0),
    (None, 0.0),
    (None, 0.0),
];

/// Errors from map generation and loading.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The fixture JSON is not in the expected format.
    #[error("bad map JSON: {0}")]
    Format(String),
    /// An unknown block id.
    #[error("unknown block id {0:?}")]
    UnknownBlock(String),
    /// The generator could not place the blocks.
    #[error("map generation failed: {0}")]
    Generation(String),
}

impl From<FormatError> for MapError {
    fn from(e: FormatError) -> MapError {
        MapError::Format(e.0)
    }
}

/// How the blocks after the first are chosen.
#[derive(Clone, Debug, PartialEq)]
pub enum MapLayout {
    /// This many blocks sampled from the block distribution.
    BlockNum(usize),
    /// A fixed sequence of block ids, e.g. `"COT"` (parameters still random).
    Sequence(String),
}

/// Map configuration (`map_config` of `MetaDriveEnv`).
#[derive(Clone, Debug, PartialEq)]
pub struct MapConfig {
    /// Blocks after the first.
    pub layout: MapLayout,
    /// Forward lanes per road.
    pub lane_num: usize,
    /// Lane width (m).
    pub lane_width: f64,
    /// Length of the first block (m), `exit_length`.
    pub exit_length: f64,
    /// Build the ramps' merge tapers along their road (not upstream's: see
    /// [`Block::set_ramp_fix`]). False, the default, is upstream's geometry, the one the
    /// recorded fixtures and the paper's numbers have. The generator's overlap tests see the
    /// fixed lanes, so a block can fit on a different try (of the 100 benchmark maps only seed
    /// 1004's out-ramp, which took upstream three tries, gets other parameters), and traffic
    /// and accidents, drawn per lane, may differ where the ramp's lanes do.
    pub ramp_fix: bool,
}

impl Default for MapConfig {
    /// `SafeMetaDriveEnv`'s maps: 3 blocks, 3 lanes of 3.5 m, first block 50 m.
    fn default() -> MapConfig {
        MapConfig {
            layout: MapLayout::BlockNum(3),
            lane_num: 3,
            lane_width: 3.5,
            exit_length: 50.0,
            ramp_fix: false,
        }
    }
}

/// A static object recorded in a fixture (accident cones, warning triangles, barriers, broken-down
/// cars).
#[derive(Clone, Debug, PartialEq)]
pub struct MapObject {
    /// Upstream class name: `TrafficCone`, `TrafficWarning`, `TrafficBarrier`, `SVehicle`, ...
    pub class: String,
    /// World position (m).
    pub position: [f64; 2],
    /// Heading (rad).
    pub heading: f64,
    /// The lane it was placed on.
    pub lane: LaneIndex,
}

/// A traffic vehicle recorded in a fixture.
#[derive(Clone, Debug, PartialEq)]
pub struct TrafficVehicle {
    /// `SVehicle`, `MVehicle`, `LVehicle` or `XLVehicle`.
    pub class: String,
    /// World position (m).
    pub position: [f64; 2],
    /// Heading (rad).
    pub heading: f64,
    /// Spawn lane.
    pub lane: LaneIndex,
    /// Spawn longitudinal position on the lane (m).
    pub longitude: f64,
    /// Sampled maximum engine force (N).
    pub max_engine_force: f64,
}

/// The traffic of one block: parked until the ego enters `trigger_road`.
#[derive(Clone, Debug, PartialEq)]
pub struct TrafficGroup {
    /// The road whose entry by the ego starts these vehicles.
    pub trigger_road: RoadId,
    /// The vehicles.
    pub vehicles: Vec<TrafficVehicle>,
}

/// The ego's spawn and route.
#[derive(Clone, Debug, PartialEq)]
pub struct EgoSpawn {
    /// Spawn lane (a lane of road `> -> >>`).
    pub spawn_lane: LaneIndex,
    /// Spawn position (m): the lane's centre at s = 5.
    pub position: [f64; 2],
    /// Spawn heading (rad).
    pub heading: f64,
    /// The route to the destination.
    pub route: Route,
    /// Recorded maximum engine force (N); `None` for generated maps (sampled by the vehicle).
    pub max_engine_force: Option<f64>,
    /// Recorded maximum brake force (N); `None` for generated maps.
    pub max_brake_force: Option<f64>,
}

/// A map: its blocks, the road network, the ego's spawn and route, and (for fixtures) the
/// recorded objects and traffic.
#[derive(Clone, Debug)]
pub struct Map {
    /// The seed it was generated from (or recorded under).
    pub seed: Option<u64>,
    /// The configuration.
    pub config: MapConfig,
    /// Blocks in order (block 0 is the first block).
    pub blocks: Vec<Block>,
    /// All roads.
    pub network: RoadNetwork,
    /// The ego's spawn and route.
    pub ego: EgoSpawn,
    /// Static objects (empty for generated maps).
    pub objects: Vec<MapObject>,
    /// Traffic per block in upstream's order (empty for generated maps).
    pub traffic: Vec<TrafficGroup>,
}

enum Step {
    Forward,
    Destruct,
    Sibling,
    Back,
}

impl Map {
    /// The map MetaDrive builds for `seed` (`engine.global_random_seed`).
    pub fn generate(seed: u64, config: &MapConfig) -> Result<Map, MapError> {
        let mut rng = RandomState::from_metadrive_seed(seed);
        let mut global = RoadNetwork::new();
        let first = Block::first(config.lane_width, config.lane_num, config.exit_length);
        global.merge(&first.network);
        let mut blocks = vec![first];
        let (block_num, sequence): (usize, Option<Vec<BlockType>>) = match &config.layout {
            MapLayout::BlockNum(n) => (n + 1, None),
            MapLayout::Sequence(s) => {
                let seq = s
                    .chars()
                    .map(|c| {
                        BlockType::from_id(c).ok_or_else(|| MapError::UnknownBlock(c.to_string()))
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                (seq.len() + 1, Some(seq))
            }
        };
        let mut step = Step::Forward;
        let mut iterations = 0usize;
        loop {
            iterations += 1;
            if iterations > 100_000 {
                return Err(MapError::Generation(format!(
                    "seed {seed}: no layout found"
                )));
            }
            match step {
                Step::Forward => {
                    if blocks.len() >= block_num {
                        break;
                    }
                    let block_type = match &sequence {
                        Some(seq) => seq[blocks.len() - 1],
                        None => {
                            let p: Vec<f64> = BLOCK_DIST.iter().map(|x| x.1).collect();
                            let i = rng.choice_weighted(&p);
                            BLOCK_DIST[i].0.ok_or_else(|| {
                                MapError::Generation("zero-weight block drawn".into())
                            })?
                        }
                    };
                    let last = blocks.len() - 1;
                    let n_sockets = blocks[last].sockets.len();
                    let si = rng.choice_index(n_sockets);
                    let socket = blocks[last]
                        .take_socket(si)
                        .ok_or_else(|| MapError::Generation("block without sockets".into()))?;
                    let block_seed = rng.randint(0, 10_000) as u64;
                    let mut block = Block::new(block_type, blocks.len(), socket, block_seed);
                    block.set_ramp_fix(config.ramp_fix);
                    let ok = block.construct(&mut global);
                    blocks.push(block);
                    step = if ok { Step::Forward } else { Step::Destruct };
                }
                Step::Destruct => {
                    let b = blocks
                        .last_mut()
                        .ok_or_else(|| MapError::Generation("no block".into()))?;
                    b.destruct(&mut global);
                    step = if b.trials() < MAX_TRIAL {
                        Step::Sibling
                    } else {
                        Step::Back
                    };
                }
                Step::Sibling => {
                    if blocks.len() == 1 {
                        step = Step::Forward;
                        continue;
                    }
                    let b = blocks
                        .last_mut()
                        .ok_or_else(|| MapError::Generation("no block".into()))?;
                    if b.trials() < MAX_TRIAL {
                        let ok = b.construct(&mut global);
                        step = if ok { Step::Forward } else { Step::Destruct };
                    } else {
                        step = Step::Back;
                    }
                }
                Step::Back => {
                    blocks.pop();
                    if let Some(b) = blocks.last_mut() {
                        b.destruct(&mut global);
                    }
                    step = Step::Sibling;
                }
            }
        }
        let ego = ego_spawn(seed, config, &blocks, &global)?;
        Ok(Map {
            seed: Some(seed),
            config: config.clone(),
            blocks,
            network: global,
            ego,
            objects: Vec::new(),
            traffic: Vec::new(),
        })
    }

    /// Rebuilds a map from its block list (types, previous-socket names, parameters) without
    /// overlap checks or random draws, as upstream's `_config_generate` does.
    pub fn from_block_specs(
        specs: &[BlockSpec],
        config: &MapConfig,
    ) -> Result<(Vec<Block>, RoadNetwork), MapError> {
        let mut global = RoadNetwork::new();
        let first = Block::first(config.lane_width, config.lane_num, config.exit_length);
        global.merge(&first.network);
        let mut blocks = vec![first];
        for (i, spec) in specs.iter().enumerate().skip(1) {
            let prev = blocks
                .last_mut()
                .ok_or_else(|| MapError::Format("no first block".into()))?;
            let si = match &spec.pre_socket {
                Some(name) => prev
                    .sockets
                    .iter()
                    .position(|s| &s.index == name)
                    .ok_or_else(|| {
                        MapError::Format(format!("block {}: unknown socket {name}", spec.name))
                    })?,
                None => 0,
            };
            let socket: Socket = prev
                .take_socket(si)
                .ok_or_else(|| MapError::Format("missing socket".into()))?;
            let mut b = Block::with_params(spec.block_type, i, socket, spec.params.clone());
            b.set_ramp_fix(config.ramp_fix);
            b.build(&mut global, false);
            blocks.push(b);
        }
        Ok((blocks, global))
    }

    /// Loads one map of a fixture file (the value of one seed's entry).
    ///
    /// The network is the recorded lanes; the blocks (sockets, spawn roads) are rebuilt from the
    /// recorded block list with [`Map::from_block_specs`].
    pub fn from_fixture_json(v: &Value) -> Result<Map, MapError> {
        let config = MapConfig::default();
        let specs = parse_block_specs(v)?;
        let (blocks, _) = Map::from_block_specs(&specs, &config)?;
        let mut network = RoadNetwork::new();
        for l in arr(v, "lanes")? {
            let (idx, lane) = parse_lane(l)?;
            network.add_lane(&idx.from, &idx.to, lane);
        }
        let objects = arr(v, "objects")?
            .iter()
            .map(|o| {
                Ok(MapObject {
                    class: string(o, "cls")?,
                    position: point(o.get("position"))?,
                    heading: num(o, "heading")?,
                    lane: lane_index(o.get("lane"))?,
                })
            })
            .collect::<Result<Vec<_>, MapError>>()?;
        let traffic = arr(v, "traffic")?
            .iter()
            .map(|t| {
                let vehicles = arr(t, "vehicles")?
                    .iter()
                    .map(|x| {
                        Ok(TrafficVehicle {
                            class: string(x, "cls")?,
                            position: point(x.get("position"))?,
                            heading: num(x, "heading")?,
                            lane: lane_index(x.get("lane"))?,
                            longitude: num(x, "longitude")?,
                            max_engine_force: num(x, "max_engine_force")?,
                        })
                    })
                    .collect::<Result<Vec<_>, MapError>>()?;
                Ok(TrafficGroup {
                    trigger_road: road_id(t.get("trigger_road"))?,
                    vehicles,
                })
            })
            .collect::<Result<Vec<_>, MapError>>()?;
        let e = v
            .get("ego")
            .ok_or_else(|| MapError::Format("missing ego".into()))?;
        let checkpoints = e
            .get("checkpoints")
            .and_then(Value::as_array)
            .ok_or_else(|| MapError::Format("missing ego.checkpoints".into()))?
            .iter()
            .map(|c| {
                c.as_str()
                    .map(String::from)
                    .ok_or_else(|| MapError::Format("checkpoint not a string".into()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let ego = EgoSpawn {
            spawn_lane: lane_index(e.get("spawn_lane"))?,
            position: point(e.get("position"))?,
            heading: num(e, "heading")?,
            route: Route {
                checkpoints,
                total_length: num(e, "route_total_length")?,
                final_lane: lane_index(e.get("final_lane"))?,
            },
            max_engine_force: e.get("max_engine_force").and_then(Value::as_f64),
            max_brake_force: e.get("max_brake_force").and_then(Value::as_f64),
        };
        Ok(Map {
            seed: None,
            config,
            blocks,
            network,
            ego,
            objects,
            traffic,
        })
    }

    /// The lane the ego spawns on.
    pub fn spawn_lane(&self) -> Option<&Lane> {
        self.network.lane(&self.ego.spawn_lane)
    }
}

/// One block of a recorded map: type, name, previous socket and parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockSpec {
    /// Block type.
    pub block_type: BlockType,
    /// Block name, e.g. `"2C"`.
    pub name: String,
    /// The previous block's socket name (`None` for the first block).
    pub pre_socket: Option<String>,
    /// Parameters.
    pub params: BTreeMap<String, f64>,
}

/// The ego spawn and route of a generated map.
fn ego_spawn(
    seed: u64,
    config: &MapConfig,
    blocks: &[Block],
    network: &RoadNetwork,
) -> Result<EgoSpawn, MapError> {
    let lane_id =
        RandomState::from_metadrive_seed(seed).randint(0, config.lane_num as i64) as usize;
    let spawn_lane = LaneIndex::new(">", ">>", lane_id);
    let lane = network
        .lane(&spawn_lane)
        .ok_or_else(|| MapError::Generation("no spawn lane".into()))?;
    let position = lane.position(EGO_SPAWN_LONGITUDE, 0.0);
    let heading = lane.heading_at(EGO_SPAWN_LONGITUDE);
    let last = blocks
        .last()
        .ok_or_else(|| MapError::Generation("no blocks".into()))?;
    let sockets = &last.sockets;
    if sockets.is_empty() {
        return Err(MapError::Generation("last block has no socket".into()));
    }
    // Upstream's follow-up loop never changes the drawn socket (it only shrinks the list).
    let socket = &sockets[RandomState::from_metadrive_seed(seed).choice_index(sockets.len())];
    let destination = socket.positive.to.clone();
    let route = Route::find(network, &spawn_lane, &destination)
        .ok_or_else(|| MapError::Generation(format!("no route to {destination}")))?;
    Ok(EgoSpawn {
        spawn_lane,
        position,
        heading,
        route,
        max_engine_force: None,
        max_brake_force: None,
    })
}

fn parse_block_specs(v: &Value) -> Result<Vec<BlockSpec>, MapError> {
    arr(v, "blocks")?
        .iter()
        .map(|b| {
            let id = string(b, "id")?;
            let block_type = id
                .chars()
                .next()
                .and_then(BlockType::from_id)
                .filter(|_| id.chars().count() == 1)
                .ok_or_else(|| MapError::UnknownBlock(id.clone()))?;
            let params = match b.get("config").and_then(Value::as_object) {
                Some(m) => m
                    .iter()
                    .map(|(k, x)| {
                        x.as_f64()
                            .map(|f| (k.clone(), f))
                            .ok_or_else(|| MapError::Format(format!("parameter {k} not a number")))
                    })
                    .collect::<Result<BTreeMap<_, _>, _>>()?,
                None => BTreeMap::new(),
            };
            Ok(BlockSpec {
                block_type,
                name: string(b, "name")?,
                pre_socket: b
                    .get("pre_socket")
                    .and_then(Value::as_str)
                    .map(String::from),
                params,
            })
        })
        .collect()
}

fn parse_lane(l: &Value) -> Result<(LaneIndex, Lane), MapError> {
    let idx = lane_index(l.get("index"))?;
    let width = num(l, "width")?;
    let line_types = line_pair(l.get("line_types"), LineType::from_fixture_name)?;
    let line_colors = line_pair(l.get("line_colors"), LineColor::from_fixture_name)?;
    let kind = string(l, "kind")?;
    let mut lane = match kind.as_str() {
        "straight" => Lane::straight(
            point(l.get("start"))?,
            point(l.get("end"))?,
            width,
            line_types,
        ),
        "extending" => {
            let d = match l.get("direction").and_then(Value::as_str) {
                Some("EXTEND") => ExtensionDirection::Extend,
                Some("SHRINK") => ExtensionDirection::Shrink,
                other => {
                    return Err(MapError::Format(format!(
                        "bad extension direction {other:?}"
                    )))
                }
            };
            Lane::extending(
                d,
                point(l.get("start"))?,
                point(l.get("end"))?,
                width,
                line_types,
            )
        }
        "circular" => Lane::circular(
            point(l.get("center"))?,
            num(l, "radius")?,
            num(l, "start_phase")?,
            num(l, "angle")?,
            l.get("clockwise")
                .and_then(Value::as_bool)
                .ok_or_else(|| MapError::Format("missing clockwise".into()))?,
            width,
            line_types,
        ),
        other => return Err(MapError::Format(format!("unknown lane kind {other:?}"))),
    };
    lane.line_colors = line_colors;
    Ok((idx, lane))
}

/// One difference between a generated map and a reference map.
#[derive(Clone, Debug, PartialEq)]
pub struct Mismatch {
    /// What differs, e.g. `"block 2 param radius"` or `"lane (1S0_0_, 2C0_0_, 1) end"`.
    pub what: String,
    /// The reference (fixture) value.
    pub expected: String,
    /// The generated value.
    pub got: String,
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: expected {}, got {}",
            self.what, self.expected, self.got
        )
    }
}

/// Position tolerance of [`compare`] (m).
pub const POSITION_TOL: f64 = 1e-3;
/// Relative tolerance of [`compare`] for block parameters.
pub const PARAM_REL_TOL: f64 = 1e-4;

fn mm(
    out: &mut Vec<Mismatch>,
    what: impl Into<String>,
    expected: impl std::fmt::Debug,
    got: impl std::fmt::Debug,
) {
    out.push(Mismatch {
        what: what.into(),
        expected: format!("{expected:?}"),
        got: format!("{got:?}"),
    });
}

fn pt_close(a: [f64; 2], b: [f64; 2]) -> bool {
    (a[0] - b[0]).abs() <= POSITION_TOL && (a[1] - b[1]).abs() <= POSITION_TOL
}

/// Compares a generated map with a reference map: block ids, names, previous sockets and
/// parameters (relative 1e-4), every lane (same index set; kind, width, length, line types and
/// colours, start/end/centre points and radius within 1e-3 m, arc sweep and direction), and the
/// ego spawn lane, position, route checkpoints, route length (0.01 m, the fixture's rounding)
/// and final lane. Objects and traffic are not compared.
pub fn compare(generated: &Map, fixture: &Map) -> Vec<Mismatch> {
    let mut out = Vec::new();
    if generated.blocks.len() != fixture.blocks.len() {
        mm(
            &mut out,
            "block count",
            fixture.blocks.len(),
            generated.blocks.len(),
        );
    }
    for (i, (g, f)) in generated.blocks.iter().zip(&fixture.blocks).enumerate() {
        if g.block_type != f.block_type {
            mm(
                &mut out,
                format!("block {i} type"),
                f.block_type.id(),
                g.block_type.id(),
            );
            continue;
        }
        let gp = g.pre_socket.as_ref().map(|s| s.index.clone());
        let fp = f.pre_socket.as_ref().map(|s| s.index.clone());
        if gp != fp {
            mm(&mut out, format!("block {i} pre_socket"), fp, gp);
        }
        for (k, fv) in &f.params {
            match g.params.get(k) {
                Some(gv) if (gv - fv).abs() <= PARAM_REL_TOL * fv.abs().max(1.0) => {}
                other => mm(&mut out, format!("block {i} param {k}"), fv, other),
            }
        }
    }
    // lanes, matched by index (decoration lanes by order)
    let mut g_lanes: BTreeMap<(LaneIndex, usize), &Lane> = BTreeMap::new();
    let mut f_lanes: BTreeMap<(LaneIndex, usize), &Lane> = BTreeMap::new();
    for (map, dst) in [
        (&generated.network, &mut g_lanes),
        (&fixture.network, &mut f_lanes),
    ] {
        let mut seen: BTreeMap<LaneIndex, usize> = BTreeMap::new();
        for (r, lanes) in map.roads() {
            for (i, l) in lanes.iter().enumerate() {
                let idx = if r.is_decoration() {
                    r.lane(0)
                } else {
                    r.lane(i)
                };
                let n = seen.entry(idx.clone()).or_insert(0);
                dst.insert((idx, *n), l);
                *n += 1;
            }
        }
    }
    for (k, f) in &f_lanes {
        let name = format!("lane {}#{}", k.0, k.1);
        let Some(g) = g_lanes.get(k) else {
            mm(&mut out, format!("{name} presence"), "present", "missing");
            continue;
        };
        compare_lane(&mut out, &name, g, f);
    }
    for k in g_lanes.keys() {
        if !f_lanes.contains_key(k) {
            mm(
                &mut out,
                format!("lane {}#{} presence", k.0, k.1),
                "absent",
                "present",
            );
        }
    }
    let (ge, fe) = (&generated.ego, &fixture.ego);
    if ge.spawn_lane != fe.spawn_lane {
        mm(&mut out, "ego spawn_lane", &fe.spawn_lane, &ge.spawn_lane);
    }
    if !pt_close(ge.position, fe.position) {
        mm(&mut out, "ego position", fe.position, ge.position);
    }
    if ge.route.checkpoints != fe.route.checkpoints {
        mm(
            &mut out,
            "ego checkpoints",
            &fe.route.checkpoints,
            &ge.route.checkpoints,
        );
    }
    if (ge.route.total_length - fe.route.total_length).abs() > 0.01 {
        mm(
            &mut out,
            "ego route_total_length",
            fe.route.total_length,
            ge.route.total_length,
        );
    }
    if ge.route.final_lane != fe.route.final_lane {
        mm(
            &mut out,
            "ego final_lane",
            &fe.route.final_lane,
            &ge.route.final_lane,
        );
    }
    out
}

fn compare_lane(out: &mut Vec<Mismatch>, name: &str, g: &Lane, f: &Lane) {
    if g.kind() != f.kind() {
        mm(out, format!("{name} kind"), f.kind(), g.kind());
        return;
    }
    if (g.width - f.width).abs() > 1e-9 {
        mm(out, format!("{name} width"), f.width, g.width);
    }
    if (g.length() - f.length()).abs() > POSITION_TOL {
        mm(out, format!("{name} length"), f.length(), g.length());
    }
    if g.line_types != f.line_types {
        mm(
            out,
            format!("{name} line_types"),
            f.line_types,
            g.line_types,
        );
    }
    if g.line_colors != f.line_colors {
        mm(
            out,
            format!("{name} line_colors"),
            f.line_colors,
            g.line_colors,
        );
    }
    if !pt_close(g.start(), f.start()) {
        mm(out, format!("{name} start"), f.start(), g.start());
    }
    if !pt_close(g.end(), f.end()) {
        mm(out, format!("{name} end"), f.end(), g.end());
    }
    if g.kind() == LaneKind::Circular {
        if let (Some(gc), Some(fc)) = (g.center(), f.center()) {
            if !pt_close(gc, fc) {
                mm(out, format!("{name} center"), fc, gc);
            }
        }
        if (g.radius() - f.radius()).abs() > POSITION_TOL {
            mm(out, format!("{name} radius"), f.radius(), g.radius());
        }
        if g.is_clockwise() != f.is_clockwise() {
            mm(
                out,
                format!("{name} clockwise"),
                f.is_clockwise(),
                g.is_clockwise(),
            );
        }
        if (g.angle() - f.angle()).abs() > 1e-6 {
            mm(out, format!("{name} angle"), f.angle(), g.angle());
        }
    }
}

/// The result of checking one seed of a fixture file.
#[derive(Clone, Debug)]
pub struct SeedCheck {
    /// The seed (the fixture's key).
    pub seed: u64,
    /// Differences; empty when the generated map matches.
    pub mismatches: Vec<Mismatch>,
}

impl SeedCheck {
    /// Whether the seed matched.
    pub fn passed(&self) -> bool {
        self.mismatches.is_empty()
    }
}

impl std::fmt::Display for SeedCheck {
    /// `seed S: ok` or `seed S: K mismatches; first: ...` (at most three listed).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.mismatches.is_empty() {
            return write!(f, "seed {}: ok", self.seed);
        }
        let first: Vec<String> = self
            .mismatches
            .iter()
            .take(3)
            .map(|m| m.to_string())
            .collect();
        write!(
            f,
            "seed {}: {} mismatches; first: {}",
            self.seed,
            self.mismatches.len(),
            first.join("; ")
        )
    }
}

/// Generates every seed of a fixture file (an object keyed by seed) and compares it with the
/// recorded map; a map that fails to generate or load is reported as one mismatch.
pub fn check_fixture_maps(file: &Value, config: &MapConfig) -> Result<Vec<SeedCheck>, MapError> {
    let obj = file
        .as_object()
        .ok_or_else(|| MapError::Format("fixture file is not an object keyed by seed".into()))?;
    let mut out = Vec::new();
    for (k, v) in obj {
        let seed: u64 = k
            .parse()
            .map_err(|_| MapError::Format(format!("key {k:?} is not a seed")))?;
        let mismatches = match (Map::generate(seed, config), Map::from_fixture_json(v)) {
            (Ok(g), Ok(f)) => compare(&g, &f),
            (Err(e), _) => vec![Mismatch {
                what: "generation".into(),
                expected: "a map".into(),
                got: e.to_string(),
            }],
            (_, Err(e)) => vec![Mismatch {
                what: "fixture".into(),
                expected: "a map".into(),
                got: e.to_string(),
            }],
        };
        out.push(SeedCheck { seed, mismatches });
    }
    out.sort_by_key(|c| c.seed);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_layout_builds() {
        let cfg = MapConfig {
            layout: MapLayout::Sequence("COT".into()),
            ..MapConfig::default()
        };
        let m = Map::generate(0, &cfg).expect("map");
        let ids: String = m.blocks.iter().map(|b| b.block_type.id()).collect();
        assert_eq!(ids, "ICOT");
        assert!(m.ego.route.checkpoints.len() > 4);
        assert!(m.spawn_lane().is_some());
    }

    #[test]
    fn unknown_block_id_is_an_error() {
        let cfg = MapConfig {
            layout: MapLayout::Sequence("CZ".into()),
            ..MapConfig::default()
        };
        assert!(matches!(
            Map::generate(0, &cfg),
            Err(MapError::UnknownBlock(_))
        ));
    }
}
