//! Traffic in MetaDrive's Trigger mode (`manager/traffic_manager.py`) driven by its IDM policy
//! (`policy/idm_policy.py`).
//!
//! Each block after the first gets a group of parked vehicles. A group starts driving when the
//! ego enters its trigger road (the road leading to its block); groups trigger strictly in map
//! order, at most one per step, as upstream pops them from the end of a reversed list. Parked
//! vehicles are solid and visible. Driving vehicles follow their lane with a heading and a
//! lateral PID, keep their speed with IDM (target 30 km/h, units km/h as upstream writes it), and
//! consider lane changes every 50 steps. A vehicle whose centre leaves every lane surface is
//! removed; nothing respawns. Vehicles drive with the [`Vehicle`] dynamics at 0.1 s a step.
//!
//! Frames: world x forward, y left, headings in radians anticlockwise from +x; a lane's lateral
//! coordinate is positive to its right.
//!
//! Lanes are addressed internally by dense [`LaneId`]s of a [`LaneGraph`] built once from the
//! [`RoadNetwork`], so a step allocates nothing and compares no strings (the ego's lane index is
//! looked up only when it changes).

use std::collections::HashMap;

use serde_json::Value;

use super::accidents::{json_lane_index, json_point, json_road, random_vehicle_class, Accidents};
use super::blocks::Block;
use super::geometry::{wrap_to_pi, Obstacle, ObstacleId, OrientedBox, Vec2, VehicleClass};
use super::lane::Lane;
use super::network::{LaneIndex, RoadId, RoadNetwork};
use super::random_state::RandomState;
use super::vehicle::{Vehicle, VehicleParams};

/// Spacing of spawn candidates along a lane, in metres (`VEHICLE_GAP`).
pub const VEHICLE_GAP: f64 = 10.0;
/// IDM's cruise speed, km/h (`NORMAL_SPEED`).
pub const NORMAL_SPEED: f64 = 30.0;
/// IDM's speed while waiting for a forced lane change, km/h (`CREEP_SPEED`).
pub const CREEP_SPEED: f64 = 5.0;
/// Speed assumed for an empty lane when comparing lanes, km/h (`MAX_SPEED`).
pub const IDM_MAX_SPEED: f64 = 100.0;
/// IDM jam distance, metres (`DISTANCE_WANTED`; centre-to-centre as upstream measures it).
pub const DISTANCE_WANTED: f64 = 10.0;
/// IDM time gap, seconds (`TIME_WANTED`, multiplied by a speed in km/h as upstream does).
pub const TIME_WANTED: f64 = 1.5;
/// IDM velocity exponent (`DELTA`).
pub const IDM_DELTA: f64 = 10.0;
/// IDM comfortable deceleration factor (`-ACC_FACTOR * DEACC_FACTOR`).
pub const IDM_DECEL: f64 = 5.0;
/// Steps between lane-change considerations (`LANE_CHANGE_FREQ`).
pub const LANE_CHANGE_FREQ: i64 = 50;
/// Speed gain a lane change must bring, km/h (`LANE_CHANGE_SPEED_INCREASE`).
pub const LANE_CHANGE_SPEED_INCREASE: f64 = 10.0;
/// Free gap needed ahead and behind in the target lane, metres (`SAFE_LANE_CHANGE_DISTANCE`).
pub const SAFE_LANE_CHANGE_DISTANCE: f64 = 15.0;
/// How far ahead and behind objects are searched along the lanes, metres (`MAX_LONG_DIST`).
pub const MAX_LONG_DIST: f64 = 30.0;
/// Lane `a` precedes lane `b` when `a`'s end is this close to `b`'s start, metres.
pub const LANE_CONNECT_TOLERANCE: f64 = 0.1;
/// A road is "reached" once the vehicle is this close to its start, metres (`CKPT_UPDATE_RANGE`).
pub const CKPT_UPDATE_RANGE: f64 = 5.0;
/// Traffic density of the AIM experiments (the spec's configuration).
pub const DEFAULT_DENSITY: f64 = 0.06;
/// Traffic density the map fixtures were recorded with: `SafeMetaDriveEnv`'s own default. At this
/// density [`Traffic::generate`] reproduces every fixture map's recorded traffic.
pub const RECORDED_DENSITY: f64 = 0.05;

/// Radius of the lidar broad phase that gathers the objects the IDM considers, metres
/// (`get_surrounding_objects(radius=50)`; compared with centre distances here, padded by half a
/// long vehicle).
pub const SURROUNDING_RADIUS: f64 = 50.0 + 2.5;

/// Dense identifier of a lane in a [`LaneGraph`].
pub type LaneId = u32;

/// One road of a [`LaneGraph`].
#[derive(Clone, Debug)]
struct RoadEntry {
    id: RoadId,
    from: u32,
    to: u32,
    lanes: Vec<LaneId>,
}

/// The network's lanes with dense ids, connectivity and bounding circles.
#[derive(Clone, Debug)]
pub struct LaneGraph {
    lanes: Vec<Lane>,
    index: Vec<LaneIndex>,
    lane_road: Vec<u32>,
    roads: Vec<RoadEntry>,
    road_by_id: HashMap<RoadId, u32>,
    road_by_nodes: HashMap<(u32, u32), u32>,
    node_by_name: HashMap<String, u32>,
    /// `successors[a]`: lanes `b` with `a.is_previous_lane_of(b)`.
    successors: Vec<Vec<LaneId>>,
    /// Bounding circle (centre, radius) of each lane surface.
    bounds: Vec<([f64; 2], f64)>,
}

impl LaneGraph {
    /// Indexes every lane of `network` (decoration lanes included: they are lane surfaces).
    pub fn new(network: &RoadNetwork) -> LaneGraph {
        let mut g = LaneGraph {
            lanes: Vec::new(),
            index: Vec::new(),
            lane_road: Vec::new(),
            roads: Vec::new(),
            road_by_id: HashMap::new(),
            road_by_nodes: HashMap::new(),
            node_by_name: HashMap::new(),
            successors: Vec::new(),
            bounds: Vec::new(),
        };
        for (road, lanes) in network.roads() {
            let from = g.node(&road.from);
            let to = g.node(&road.to);
            let rid = g.roads.len() as u32;
            let mut ids = Vec::with_capacity(lanes.len());
            for (i, l) in lanes.iter().enumerate() {
                let id = g.lanes.len() as LaneId;
                g.lanes.push(l.clone());
                g.index.push(road.lane(i));
                g.lane_road.push(rid);
                g.bounds.push(bounding_circle(l));
                ids.push(id);
            }
            g.road_by_id.insert(road.clone(), rid);
            g.road_by_nodes.insert((from, to), rid);
            g.roads.push(RoadEntry {
                id: road,
                from,
                to,
                lanes: ids,
            });
        }
        let n = g.lanes.len();
        g.successors = vec![Vec::new(); n];
        for a in 0..n {
            let end = g.lanes[a].end();
            for b in 0..n {
                let s = g.lanes[b].start();
                if (end[0] - s[0]).hypot(end[1] - s[1]) < LANE_CONNECT_TOLERANCE {
                    g.successors[a].push(b as LaneId);
                }
            }
        }
        g
    }

    fn node(&mut self, name: &str) -> u32 {
        if let Some(&i) = self.node_by_name.get(name) {
            return i;
        }
        let i = self.node_by_name.len() as u32;
        self.node_by_name.insert(name.to_string(), i);
        i
    }

    /// Number of lanes.
    pub fn len(&self) -> usize {
        self.lanes.len()
    }

    /// Whether the graph has no lane.
    pub fn is_empty(&self) -> bool {
        self.lanes.is_empty()
    }

    /// The lane with dense id `id`.
    pub fn lane(&self, id: LaneId) -> &Lane {
        &self.lanes[id as usize]
    }

    /// The network index of lane `id`.
    pub fn lane_index(&self, id: LaneId) -> &LaneIndex {
        &self.index[id as usize]
    }

    /// The dense id of a network lane index.
    pub fn lane_id(&self, index: &LaneIndex) -> Option<LaneId> {
        let road = self.road_by_id.get(&index.road())?;
        self.roads[*road as usize].lanes.get(index.id).copied()
    }

    fn road_of(&self, lane: LaneId) -> u32 {
        self.lane_road[lane as usize]
    }

    fn road_lanes(&self, road: u32) -> &[LaneId] {
        &self.roads[road as usize].lanes
    }

    /// Position of `lane` within its road (`lane.index[-1]`).
    fn lane_pos(&self, lane: LaneId) -> usize {
        self.index[lane as usize].id
    }

    fn is_previous(&self, a: LaneId, b: LaneId) -> bool {
        self.successors[a as usize].contains(&b)
    }

    /// `has_connection(a, b)`: a road from `a`'s end node to `b`'s end node exists.
    fn has_connection(&self, a: LaneId, b: LaneId) -> bool {
        let ra = &self.roads[self.road_of(a) as usize];
        let rb = &self.roads[self.road_of(b) as usize];
        self.road_by_nodes.contains_key(&(ra.to, rb.to))
    }

    /// Whether `p` lies on lane `id`'s surface (with the bounding-circle shortcut).
    fn contains(&self, id: LaneId, p: [f64; 2]) -> bool {
        let (c, r) = self.bounds[id as usize];
        let dx = p[0] - c[0];
        let dy = p[1] - c[1];
        if dx * dx + dy * dy > r * r {
            return false;
        }
        self.lanes[id as usize].on_lane(p)
    }

    /// Among `candidates` containing `p`, the closest one (by [`Lane::distance`]) whose heading
    /// at `p` points the same way as `heading` (cos > 0). Also reports whether any candidate
    /// contains `p` at all.
    fn best_lane(
        &self,
        candidates: impl Iterator<Item = LaneId>,
        p: [f64; 2],
        heading: [f64; 2],
    ) -> (Option<LaneId>, bool) {
        let mut best: Option<(f64, LaneId)> = None;
        let mut any = false;
        for id in candidates {
            if !self.contains(id, p) {
                continue;
            }
            any = true;
            let lane = &self.lanes[id as usize];
            let (s, _) = lane.local_coordinates(p);
            let h = lane.heading_at(s);
            if h.cos() * heading[0] + h.sin() * heading[1] <= 0.0 {
                continue;
            }
            let d = lane.distance(p);
            if best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, id));
            }
        }
        (best.map(|(_, id)| id), any)
    }
}

/// A lane's bounding circle, padded by its width.
fn bounding_circle(l: &Lane) -> ([f64; 2], f64) {
    let pts = l.polyline(2.0, 0.0);
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &pts {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let c = [(x0 + x1) / 2.0, (y0 + y1) / 2.0];
    let mut r: f64 = 0.0;
    for p in &pts {
        r = r.max((p[0] - c[0]).hypot(p[1] - c[1]));
    }
    let w = l.width.max(l.width_at(0.0)).max(l.width_at(l.length()));
    (c, r + w + 2.0)
}

/// A PID controller as upstream's `PIDController`: the result is
/// `-(k_p e + k_i sum(e) + k_d (e - e_prev))`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pid {
    /// Proportional gain.
    pub k_p: f64,
    /// Integral gain.
    pub k_i: f64,
    /// Derivative gain.
    pub k_d: f64,
    p_error: f64,
    i_error: f64,
    d_error: f64,
}

impl Pid {
    /// A controller with zero state.
    pub const fn new(k_p: f64, k_i: f64, k_d: f64) -> Pid {
        Pid {
            k_p,
            k_i,
            k_d,
            p_error: 0.0,
            i_error: 0.0,
            d_error: 0.0,
        }
    }

    /// Feeds `error` and returns the control.
    pub fn update(&mut self, error: f64) -> f64 {
        self.i_error += error;
        self.d_error = error - self.p_error;
        self.p_error = error;
        -self.k_p * self.p_error - self.k_i * self.i_error - self.k_d * self.d_error
    }
}

/// Whether a traffic vehicle waits, drives, or has left the map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TrafficState {
    /// Parked until the ego enters its group's trigger road; solid and visible.
    Parked,
    /// Driving under IDM.
    Driving,
    /// Left every lane: gone for good (no longer an obstacle).
    Removed,
}

/// One traffic vehicle, its route and its IDM policy state.
#[derive(Clone, Debug)]
pub struct TrafficVehicle {
    /// Its class.
    pub class: VehicleClass,
    /// Its dynamics (parameters from its class and engine-force sample).
    pub vehicle: Vehicle,
    /// Parked, driving or removed.
    pub state: TrafficState,
    /// The trigger group it belongs to (index into [`Traffic::groups`]).
    pub group: usize,
    /// The seed of its policy's generator (upstream's `generate_seed()` for the IDM policy).
    pub policy_seed: u64,
    /// Current lane (`vehicle.lane`, updated after each step).
    lane: LaneId,
    /// Route roads (checkpoint pairs) as road ids of the graph.
    route: Vec<u32>,
    /// Route checkpoints (node ids), `route.len() + 1` of them.
    route_nodes: Vec<u32>,
    /// Index of the current route road.
    cur: usize,
    /// `routing_target_lane`.
    routing_target: Option<LaneId>,
    /// Steps since the last lane change (`overtake_timer`).
    overtake_timer: i64,
    /// Current IDM target speed, km/h.
    target_speed: f64,
    heading_pid: Pid,
    lateral_pid: Pid,
    rng: RandomState,
    /// Last action applied ([steering, throttle]).
    last_action: [f64; 2],
}

impl TrafficVehicle {
    /// The vehicle's footprint.
    pub fn footprint(&self) -> OrientedBox {
        let s = self.vehicle.state();
        OrientedBox::new(
            Vec2::from(s.position),
            s.heading,
            self.class.length(),
            self.class.width(),
        )
    }

    /// The vehicle's current lane (network index) in `graph`.
    pub fn lane<'a>(&self, graph: &'a LaneGraph) -> &'a LaneIndex {
        graph.lane_index(self.lane)
    }

    /// The dense id of the current lane.
    pub fn lane_id(&self) -> LaneId {
        self.lane
    }

    /// The route's roads.
    pub fn route<'a>(&self, graph: &'a LaneGraph) -> Vec<&'a RoadId> {
        self.route
            .iter()
            .map(|&r| &graph.roads[r as usize].id)
            .collect()
    }

    /// The last action applied, `[steering, throttle]` in [-1, 1].
    pub fn last_action(&self) -> [f64; 2] {
        self.last_action
    }

    /// Lanes of the current route road (`current_ref_lanes`).
    fn current_lanes<'a>(&self, g: &'a LaneGraph) -> &'a [LaneId] {
        g.road_lanes(self.route[self.cur])
    }

    /// Lanes of the next route road (`next_ref_lanes`), if any.
    fn next_lanes<'a>(&self, g: &'a LaneGraph) -> Option<&'a [LaneId]> {
        self.route.get(self.cur + 1).map(|&r| g.road_lanes(r))
    }
}

/// A vehicle group and the road whose entry by the ego starts it.
#[derive(Clone, Debug, PartialEq)]
pub struct TrafficGroup {
    /// The road leading to the group's block (`pre_block_socket.positive_road`).
    pub trigger_road: RoadId,
    /// Indices into [`Traffic::vehicles`].
    pub vehicles: Vec<usize>,
}

/// What traffic needs to know about the ego each step (its state before the step's physics).
#[derive(Clone, Copy, Debug)]
pub struct EgoView<'a> {
    /// Centre, metres.
    pub position: [f64; 2],
    /// Heading, radians.
    pub heading: f64,
    /// Velocity, m/s, world frame.
    pub velocity: [f64; 2],
    /// The ego's current lane (its navigation's lane); `None` when unknown.
    pub lane: Option<&'a LaneIndex>,
}

/// Something the IDM sees: a vehicle (traffic, ego, broken-down) or a static object.
#[derive(Clone, Copy, Debug)]
struct Obj {
    pos: [f64; 2],
    vel_kmh: [f64; 2],
    speed_kmh: f64,
    lane: LaneId,
    /// Longitudinal position on `lane`.
    s: f64,
    /// Index of the traffic vehicle it is, if it is one.
    owner: Option<usize>,
}

/// Objects ahead and behind in the left, own and right lanes (`FrontBackObjects`). Distances
/// are `None` where the lane does not exist and [`MAX_LONG_DIST`] where nothing was found.
#[derive(Clone, Copy, Debug)]
struct FrontBack {
    front: [Option<usize>; 3],
    back: [Option<usize>; 3],
    front_dist: [Option<f64>; 3],
    back_dist: [Option<f64>; 3],
}

/// Reads a distance that upstream asserts exists; a missing lane reads as 0 (the lane-change
/// branches that call this only run when the lane exists).
fn dist(d: Option<f64>) -> f64 {
    d.unwrap_or(0.0)
}

/// Errors reading recorded traffic.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrafficError {
    /// A required field is missing or has the wrong type.
    #[error("traffic group {group}, vehicle {vehicle:?}: bad or missing field `{field}`")]
    Field {
        /// Group position in the list.
        group: usize,
        /// Vehicle position in the group, if the problem is in a vehicle.
        vehicle: Option<usize>,
        /// The field.
        field: &'static str,
    },
    /// A class name that is not a vehicle class.
    #[error("traffic vehicle class `{0}` is unknown")]
    UnknownClass(String),
    /// A lane index not in the network.
    #[error("traffic vehicle lane {0} is not in the network")]
    UnknownLane(String),
    /// The value is not a list of groups (or a map entry with a `traffic` list).
    #[error("expected a list of traffic groups or a map with `traffic`")]
    NotAList,
}

/// Where traffic heads (`auto_assign_task`): vehicles on forward roads drive to the end node of
/// one socket of the last block, vehicles on opposite roads to the end of the first block's
/// socket's opposite road. Upstream draws the socket with a fresh generator seeded by the
/// scenario seed, so every vehicle of a map gets the same one.
#[derive(Clone, Debug, PartialEq)]
pub struct TrafficGoals {
    /// Destination node for vehicles on forward roads.
    pub forward: String,
    /// Destination node for vehicles on opposite-direction roads.
    pub backward: String,
}

impl TrafficGoals {
    /// Goals from the map's blocks and the scenario seed.
    pub fn from_blocks(blocks: &[Block], scenario_seed: u64) -> TrafficGoals {
        let pick = |b: Option<&Block>, forward: bool| -> String {
            let Some(b) = b else { return String::new() };
            if b.sockets.is_empty() {
                return String::new();
            }
            let i = RandomState::from_metadrive_seed(scenario_seed).choice_index(b.sockets.len());
            let s = &b.sockets[i.min(b.sockets.len() - 1)];
            if forward {
                s.positive.to.clone()
            } else {
                s.negative.to.clone()
            }
        };
        TrafficGoals {
            forward: pick(blocks.last(), true),
            backward: pick(blocks.first(), false),
        }
    }
}

/// A spawn request: class, lane, longitudinal position, engine-force sample, policy seed.
#[derive(Clone, Debug)]
struct Spawn {
    class: VehicleClass,
    params: VehicleParams,
    lane: LaneId,
    position: [f64; 2],
    heading: f64,
    policy_seed: u64,
}

/// All traffic vehicles of a map, their trigger groups and the lanes they drive on.
/// `Traffic::default()` is no traffic on an empty network.
#[derive(Clone, Debug)]
pub struct Traffic {
    graph: LaneGraph,
    vehicles: Vec<TrafficVehicle>,
    groups: Vec<TrafficGroup>,
    /// Trigger road ids of `groups` in the graph (`u32::MAX` when the road is unknown).
    group_roads: Vec<u32>,
    /// Groups not triggered yet, in upstream's list order (the next one is the last).
    pending: Vec<usize>,
    /// Indices of vehicles driving (in trigger order, as `_traffic_vehicles`).
    active: Vec<usize>,
    /// Static objects and broken-down vehicles as IDM objects (fixed).
    statics: Vec<Obj>,
    /// Footprints of the broken-down vehicles: solid and immovable for traffic.
    blockers: Vec<OrientedBox>,
    /// Ego lane cache: the index last seen and its id.
    ego_lane: Option<(LaneIndex, Option<LaneId>)>,
    /// Scratch: objects of the current step.
    objs: Vec<Obj>,
    /// Scratch: actions of the current step.
    actions: Vec<[f64; 2]>,
    steps: u64,
    contacts: u64,
}

impl Default for Traffic {
    fn default() -> Traffic {
        Traffic::empty(&RoadNetwork::new())
    }
}

impl Traffic {
    fn empty(network: &RoadNetwork) -> Traffic {
        Traffic {
            graph: LaneGraph::new(network),
            vehicles: Vec::new(),
            groups: Vec::new(),
            group_roads: Vec::new(),
            pending: Vec::new(),
            active: Vec::new(),
            statics: Vec::new(),
            blockers: Vec::new(),
            ego_lane: None,
            objs: Vec::new(),
            actions: Vec::new(),
            steps: 0,
            contacts: 0,
        }
    }

    /// No traffic on `network` (the toy scenario).
    pub fn none(network: &RoadNetwork) -> Traffic {
        Traffic::empty(network)
    }

    /// Generates Trigger-mode traffic as `PGTrafficManager._create_vehicles_once`: for each block
    /// after the first, spawn candidates every 10 m along each lane of its spawn roads (lanes in
    /// `accident_lanes` excluded), `floor(floor(total lane length / 10) * density)` of them
    /// chosen by a shuffle, classes S/M/L/XL with probabilities 0.2/0.3/0.3/0.2, each group
    /// triggered by the road leading to its block.
    ///
    /// Draws: `rng` is the traffic manager's generator (shuffle, class, policy seed per vehicle,
    /// in upstream's order; [`Accidents::generate`] draws broken-down cars' classes from it
    /// first). `vehicle_rng` stands in for the engine's generator: one seed per vehicle, from
    /// which its engine/brake-force sample comes as upstream's `sample_parameters` does.
    /// Destinations come from `goals`.
    pub fn generate(
        network: &RoadNetwork,
        blocks: &[Block],
        density: f64,
        accident_lanes: &[LaneIndex],
        goals: &TrafficGoals,
        rng: &mut RandomState,
        vehicle_rng: &mut RandomState,
    ) -> Traffic {
        let mut t = Traffic::empty(network);
        if density.abs() < 1e-2 {
            return t;
        }
        let mut groups: Vec<(RoadId, Vec<Spawn>)> = Vec::new();
        for block in blocks.iter().skip(1) {
            let mut candidates: Vec<(LaneId, f64)> = Vec::new();
            let mut total_length = 0.0;
            for road in block.intermediate_spawn_roads() {
                let Some(lanes) = network.lanes(&road) else {
                    continue;
                };
                for (i, lane) in lanes.iter().enumerate() {
                    total_length += lane.length();
                    let index = road.lane(i);
                    if accident_lanes.contains(&index) {
                        continue;
                    }
                    let Some(id) = t.graph.lane_id(&index) else {
                        continue;
                    };
                    let n = (lane.length() / VEHICLE_GAP) as usize;
                    candidates.extend((0..n).map(|k| (id, k as f64 * VEHICLE_GAP)));
                }
            }
            let spawn_points = (total_length / VEHICLE_GAP).floor();
            let total = (spawn_points * density).floor().max(0.0) as usize;
            rng.shuffle(&mut candidates);
            let mut spawns = Vec::new();
            for &(lane, s) in candidates.iter().take(total) {
                let class = random_vehicle_class(rng);
                let u = vehicle_u_from_seed(vehicle_rng.randint(0, 65536) as u64);
                let policy_seed = rng.randint(0, 65536) as u64;
                let l = t.graph.lane(lane);
                spawns.push(Spawn {
                    class,
                    params: VehicleParams::for_class(class, u),
                    lane,
                    position: l.position(s, 0.0),
                    heading: l.heading_at(s),
                    policy_seed,
                });
            }
            let trigger = block
                .trigger_road()
                .cloned()
                .unwrap_or_else(|| RoadId::new("", ""));
            groups.push((trigger, spawns));
        }
        groups.reverse();
        for (trigger, spawns) in groups {
            t.push_group(trigger, spawns, goals);
        }
        t
    }

    /// Builds traffic from the fixture's `traffic` list (or a map entry holding one), in its
    /// order (upstream's `block_triggered_vehicles`, the next group to trigger last): each group
    /// `{trigger_road: [from, to], vehicles: [{cls, position, heading, lane, longitude,
    /// max_engine_force}]}`. Forces come from the recorded engine force
    /// ([`VehicleParams::traffic_from_engine_force`]); policy seeds are drawn from `rng`.
    pub fn from_fixture_json(
        network: &RoadNetwork,
        v: &Value,
        goals: &TrafficGoals,
        rng: &mut RandomState,
    ) -> Result<Traffic, TrafficError> {
        let list = match v {
            Value::Array(a) => a,
            Value::Object(m) => m
                .get("traffic")
                .and_then(Value::as_array)
                .ok_or(TrafficError::NotAList)?,
            _ => return Err(TrafficError::NotAList),
        };
        let mut t = Traffic::empty(network);
        for (gi, g) in list.iter().enumerate() {
            let field = |f: &'static str, vehicle: Option<usize>| TrafficError::Field {
                group: gi,
                vehicle,
                field: f,
            };
            let trigger = json_road(g.get("trigger_road")).ok_or(field("trigger_road", None))?;
            let vs = g
                .get("vehicles")
                .and_then(Value::as_array)
                .ok_or(field("vehicles", None))?;
            let mut spawns = Vec::with_capacity(vs.len());
            for (vi, o) in vs.iter().enumerate() {
                let cls = o
                    .get("cls")
                    .and_then(Value::as_str)
                    .ok_or(field("cls", Some(vi)))?;
                let class = VehicleClass::from_upstream_name(cls)
                    .ok_or_else(|| TrafficError::UnknownClass(cls.to_string()))?;
                let position = json_point(o.get("position")).ok_or(field("position", Some(vi)))?;
                let heading = o
                    .get("heading")
                    .and_then(Value::as_f64)
                    .ok_or(field("heading", Some(vi)))?;
                let index = json_lane_index(o.get("lane")).ok_or(field("lane", Some(vi)))?;
                let lane = t
                    .graph
                    .lane_id(&index)
                    .ok_or_else(|| TrafficError::UnknownLane(index.to_string()))?;
                let force = o
                    .get("max_engine_force")
                    .and_then(Value::as_f64)
                    .unwrap_or(f64::NAN);
                let params = if force.is_finite() {
                    VehicleParams::traffic_from_engine_force(class, force)
                } else {
                    VehicleParams::for_class(class, 0.5)
                };
                let policy_seed = rng.randint(0, 65536) as u64;
                spawns.push(Spawn {
                    class,
                    params,
                    lane,
                    position,
                    heading,
                    policy_seed,
                });
            }
            t.push_group(trigger, spawns, goals);
        }
        Ok(t)
    }

    /// Generated traffic for scenario `seed` on a generated map, wired as upstream: goals from
    /// the blocks and the seed, the engine's per-vehicle seeds stood in for by a generator seeded
    /// with `seed + 1`, `traffic_rng` the traffic manager's generator (after
    /// [`Accidents::generate`] used it), the accidents registered as IDM objects.
    pub fn for_generated_map(
        network: &RoadNetwork,
        blocks: &[Block],
        seed: u64,
        density: f64,
        accidents: &Accidents,
        traffic_rng: &mut RandomState,
    ) -> Traffic {
        let goals = TrafficGoals::from_blocks(blocks, seed);
        let mut vehicle_rng = RandomState::from_metadrive_seed(seed.wrapping_add(1));
        let mut t = Traffic::generate(
            network,
            blocks,
            density,
            &accidents.accident_lanes,
            &goals,
            traffic_rng,
            &mut vehicle_rng,
        );
        t.set_accidents(accidents);
        t
    }

    /// Recorded traffic of one fixture map entry `v` (scenario `seed`), with goals from the
    /// blocks, policy seeds from a generator seeded with `seed`, the accidents registered.
    pub fn for_recorded_map(
        network: &RoadNetwork,
        blocks: &[Block],
        seed: u64,
        v: &Value,
        accidents: &Accidents,
    ) -> Result<Traffic, TrafficError> {
        let goals = TrafficGoals::from_blocks(blocks, seed);
        let mut rng = RandomState::from_metadrive_seed(seed);
        let mut t = Traffic::from_fixture_json(network, v, &goals, &mut rng)?;
        t.set_accidents(accidents);
        Ok(t)
    }

    /// The velocity (m/s, world frame) of the traffic vehicle whose obstacle identifier is `id`
    /// (as given by [`Traffic::push_obstacles`] with `first_id`).
    pub fn velocity_of(&self, id: ObstacleId, first_id: ObstacleId) -> Option<[f64; 2]> {
        let i = id.checked_sub(first_id)? as usize;
        let v = self.vehicles.get(i)?;
        (v.state != TrafficState::Removed).then(|| v.vehicle.state().velocity)
    }

    /// Appends a group (in upstream list order: the first pushed triggers last).
    fn push_group(&mut self, trigger: RoadId, spawns: Vec<Spawn>, goals: &TrafficGoals) {
        let gi = self.groups.len();
        let mut ids = Vec::with_capacity(spawns.len());
        for sp in spawns {
            let (route, route_nodes) = self.route_for(sp.lane, goals);
            let mut rng = RandomState::from_metadrive_seed(sp.policy_seed);
            let overtake_timer = rng.randint(0, LANE_CHANGE_FREQ);
            ids.push(self.vehicles.len());
            self.vehicles.push(TrafficVehicle {
                class: sp.class,
                vehicle: Vehicle::new(sp.params, sp.position, sp.heading),
                state: TrafficState::Parked,
                group: gi,
                policy_seed: sp.policy_seed,
                lane: sp.lane,
                route,
                route_nodes,
                cur: 0,
                routing_target: None,
                overtake_timer,
                target_speed: NORMAL_SPEED,
                heading_pid: Pid::new(1.7, 0.01, 3.5),
                lateral_pid: Pid::new(0.3, 0.002, 0.05),
                rng,
                last_action: [0.0; 2],
            });
        }
        let road = self
            .graph
            .road_by_id
            .get(&trigger)
            .copied()
            .unwrap_or(u32::MAX);
        self.groups.push(TrafficGroup {
            trigger_road: trigger,
            vehicles: ids,
        });
        self.group_roads.push(road);
        // Pending list = all groups in list order; triggering pops from the end.
        self.pending.push(gi);
    }

    /// `set_route`: the shortest checkpoint path from the lane's start node to the goal; a
    /// single road (the spawn road) when that path has fewer than three nodes.
    fn route_for(&self, lane: LaneId, goals: &TrafficGoals) -> (Vec<u32>, Vec<u32>) {
        let g = &self.graph;
        let road = &g.roads[g.road_of(lane) as usize];
        let goal = if road.id.is_negative() {
            &goals.backward
        } else {
            &goals.forward
        };
        // Only the graph is needed: BFS over node ids, the same visiting order as the network's.
        let path = self.shortest_path(road.from, goal);
        let nodes: Vec<u32> = if path.len() <= 2 {
            vec![road.from, road.to]
        } else {
            path
        };
        let mut roads = Vec::with_capacity(nodes.len() - 1);
        for w in nodes.windows(2) {
            match g.road_by_nodes.get(&(w[0], w[1])) {
                Some(&r) => roads.push(r),
                None => break,
            }
        }
        if roads.is_empty() {
            return (vec![g.road_of(lane)], vec![road.from, road.to]);
        }
        let n = roads.len() + 1;
        (roads, nodes[..n].to_vec())
    }

    /// Breadth-first search from node `start` to the node named `goal` over the graph's roads,
    /// successors in insertion order (`RoadNetwork::shortest_path`).
    fn shortest_path(&self, start: u32, goal: &str) -> Vec<u32> {
        let g = &self.graph;
        let Some(&goal) = g.node_by_name.get(goal) else {
            return Vec::new();
        };
        if start == goal {
            return Vec::new();
        }
        // Outgoing roads per node in insertion order.
        let mut out: HashMap<u32, Vec<u32>> = HashMap::new();
        let mut has_out = std::collections::HashSet::new();
        for r in &g.roads {
            out.entry(r.from).or_default().push(r.to);
            has_out.insert(r.from);
        }
        let mut queue = std::collections::VecDeque::new();
        queue.push_back(vec![start]);
        while let Some(path) = queue.pop_front() {
            let node = *path.last().unwrap_or(&start);
            let Some(nexts) = out.get(&node) else {
                return Vec::new();
            };
            for &next in nexts {
                if path.contains(&next) {
                    continue;
                }
                let mut p = path.clone();
                p.push(next);
                if next == goal {
                    return p;
                } else if has_out.contains(&next) {
                    queue.push_back(p);
                }
            }
        }
        Vec::new()
    }

    /// Registers the accident objects: static objects and broken-down vehicles become objects
    /// the IDM sees in their lanes (upstream's lidar broad phase returns both). Call once after
    /// construction; replaces earlier ones.
    pub fn set_accidents(&mut self, accidents: &Accidents) {
        self.statics.clear();
        self.blockers = accidents
            .vehicles
            .iter()
            .map(|v| {
                OrientedBox::new(
                    Vec2::from(v.position),
                    v.heading,
                    v.class.length(),
                    v.class.width(),
                )
            })
            .collect();
        for o in &accidents.objects {
            if let Some(lane) = self.graph.lane_id(&o.lane) {
                let s = self.graph.lane(lane).local_coordinates(o.position).0;
                self.statics.push(Obj {
                    pos: o.position,
                    vel_kmh: [0.0; 2],
                    speed_kmh: 0.0,
                    lane,
                    s,
                    owner: None,
                });
            }
        }
        for v in &accidents.vehicles {
            if let Some(lane) = self.graph.lane_id(&v.lane) {
                let s = self.graph.lane(lane).local_coordinates(v.position).0;
                self.statics.push(Obj {
                    pos: v.position,
                    vel_kmh: [0.0; 2],
                    speed_kmh: 0.0,
                    lane,
                    s,
                    owner: None,
                });
            }
        }
    }

    /// The lane graph.
    pub fn graph(&self) -> &LaneGraph {
        &self.graph
    }

    /// All vehicles ever spawned (removed ones keep their slot, with state `Removed`).
    pub fn vehicles(&self) -> &[TrafficVehicle] {
        &self.vehicles
    }

    /// Mutable access to the vehicles (for the caller's collision response through
    /// [`Vehicle::apply_impulse`] / [`Vehicle::translate`]).
    pub fn vehicles_mut(&mut self) -> &mut [TrafficVehicle] {
        &mut self.vehicles
    }

    /// The trigger groups in upstream's list order (the first to trigger is last).
    pub fn groups(&self) -> &[TrafficGroup] {
        &self.groups
    }

    /// Number of groups not triggered yet.
    pub fn pending_groups(&self) -> usize {
        self.pending.len()
    }

    /// Number of vehicles not removed (parked or driving).
    pub fn present_count(&self) -> usize {
        self.vehicles
            .iter()
            .filter(|v| v.state != TrafficState::Removed)
            .count()
    }

    /// Number of env steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Number of vehicle-vehicle contacts resolved so far (pairs pushed apart, summed over steps).
    pub fn contacts(&self) -> u64 {
        self.contacts
    }

    /// Every vehicle not removed as an [`Obstacle`], identifiers `first_id + vehicle index`.
    pub fn obstacles(&self, first_id: ObstacleId) -> Vec<Obstacle> {
        let mut out = Vec::with_capacity(self.vehicles.len());
        self.push_obstacles(first_id, &mut out);
        out
    }

    /// Appends every vehicle not removed to `out` (identifiers `first_id + vehicle index`).
    pub fn push_obstacles(&self, first_id: ObstacleId, out: &mut Vec<Obstacle>) {
        for (i, v) in self.vehicles.iter().enumerate() {
            if v.state == TrafficState::Removed {
                continue;
            }
            let s = v.vehicle.state();
            out.push(Obstacle::vehicle(
                first_id + i as ObstacleId,
                v.class,
                Vec2::from(s.position),
                s.heading,
            ));
        }
    }

    fn ego_lane_id(&mut self, lane: Option<&LaneIndex>) -> Option<LaneId> {
        let lane = lane?;
        if let Some((cached, id)) = &self.ego_lane {
            if cached == lane {
                return *id;
            }
        }
        let id = self.graph.lane_id(lane);
        self.ego_lane = Some((lane.clone(), id));
        id
    }

    /// One env step (0.1 s): triggers the next group if the ego is on its trigger road, lets
    /// every driving vehicle choose its action from the current states (the ego's included:
    /// pass its state before this step's physics), steps their dynamics, relocates them on the
    /// network and removes those whose centre left every lane.
    pub fn step(&mut self, ego: &EgoView) {
        self.steps += 1;
        let ego_lane = self.ego_lane_id(ego.lane);
        // Trigger (upstream: one group per step, the last of the list).
        if let (Some(lane), Some(&gi)) = (ego_lane, self.pending.last()) {
            if self.graph.road_of(lane) == self.group_roads[gi] {
                self.pending.pop();
                for &vi in &self.groups[gi].vehicles {
                    if self.vehicles[vi].state == TrafficState::Parked {
                        self.vehicles[vi].state = TrafficState::Driving;
                        self.active.push(vi);
                    }
                }
            }
        }
        if self.active.is_empty() {
            return;
        }
        // Objects the IDM sees.
        let mut objs = std::mem::take(&mut self.objs);
        objs.clear();
        if let Some(lane) = ego_lane {
            let s = self.graph.lane(lane).local_coordinates(ego.position).0;
            let vel_kmh = [ego.velocity[0] * 3.6, ego.velocity[1] * 3.6];
            objs.push(Obj {
                pos: ego.position,
                vel_kmh,
                speed_kmh: vel_kmh[0].hypot(vel_kmh[1]),
                lane,
                s,
                owner: None,
            });
        }
        for (i, v) in self.vehicles.iter().enumerate() {
            if v.state == TrafficState::Removed {
                continue;
            }
            let st = v.vehicle.state();
            let s = self.graph.lane(v.lane).local_coordinates(st.position).0;
            let vel_kmh = [st.velocity[0] * 3.6, st.velocity[1] * 3.6];
            objs.push(Obj {
                pos: st.position,
                vel_kmh,
                speed_kmh: vel_kmh[0].hypot(vel_kmh[1]),
                lane: v.lane,
                s,
                owner: Some(i),
            });
        }
        objs.extend_from_slice(&self.statics);
        // Decide.
        let mut actions = std::mem::take(&mut self.actions);
        actions.clear();
        for k in 0..self.active.len() {
            let vi = self.active[k];
            let a = act(&self.graph, &mut self.vehicles[vi], vi, &objs);
            actions.push(a);
        }
        // Move (parked cars only when something pushed them), separate, relocate, remove.
        for (k, &vi) in self.active.iter().enumerate() {
            let v = &mut self.vehicles[vi];
            v.last_action = actions[k];
            v.vehicle.step(actions[k]);
        }
        for v in self.vehicles.iter_mut() {
            if v.state == TrafficState::Parked && v.vehicle.state().speed() > 1e-3 {
                v.vehicle.step([0.0, 0.0]);
            }
        }
        self.contacts += resolve_contacts(&mut self.vehicles, &self.blockers);
        let mut removed = false;
        for &vi in &self.active {
            let v = &mut self.vehicles[vi];
            if !localize(&self.graph, v) {
                v.state = TrafficState::Removed;
                removed = true;
            }
        }
        if removed {
            let vehicles = &self.vehicles;
            self.active
                .retain(|&vi| vehicles[vi].state == TrafficState::Driving);
        }
        self.objs = objs;
        self.actions = actions;
    }
}

/// Minimum translation separating two overlapping boxes: the unit normal pointing from `a` to
/// `b` and the penetration depth along it (separating-axis test on the four box axes); `None`
/// when they do not overlap.
fn box_penetration(a: &OrientedBox, b: &OrientedBox) -> Option<(Vec2, f64)> {
    let d = b.center - a.center;
    let (au, av) = a.axes();
    let (bu, bv) = b.axes();
    let (ahl, ahw) = a.half_extents();
    let (bhl, bhw) = b.half_extents();
    let mut best: Option<(Vec2, f64)> = None;
    for axis in [au, av, bu, bv] {
        let ra = ahl * au.dot(axis).abs() + ahw * av.dot(axis).abs();
        let rb = bhl * bu.dot(axis).abs() + bhw * bv.dot(axis).abs();
        let dist = d.dot(axis);
        let depth = ra + rb - dist.abs();
        if depth <= 0.0 {
            return None;
        }
        if best.is_none_or(|(_, bd)| depth < bd) {
            let n = if dist >= 0.0 { axis } else { -axis };
            best = Some((n, depth));
        }
    }
    best
}

/// Extra separation added when pushing overlapping vehicles apart, metres.
const CONTACT_SLOP: f64 = 1e-3;

/// The contact response between two overlapping vehicles (Bullet pushes them apart upstream,
/// e.g. where lanes merge or cross), shared by traffic and the ego: `a` (footprint `fa`) and `b`
/// (footprint `fb`) are separated along the minimum-translation axis in proportion to their
/// inverse masses, and their approach speed along it is removed by an inelastic impulse at their
/// centres. `b = None` is an immovable body (a broken-down car). Returns whether they touched.
pub fn push_apart(a: &mut Vehicle, fa: &OrientedBox, b: Option<&mut Vehicle>, fb: &OrientedBox) -> bool {
    let r = fa.bounding_radius() + fb.bounding_radius();
    if (fb.center - fa.center).norm_sq() > r * r {
        return false;
    }
    let Some((nrm, depth)) = box_penetration(fa, fb) else {
        return false;
    };
    let depth = depth + CONTACT_SLOP;
    let wa = 1.0 / a.params().mass;
    let wb = b.as_ref().map_or(0.0, |b| 1.0 / b.params().mass);
    let share_a = wa / (wa + wb);
    a.translate([-nrm.x * depth * share_a, -nrm.y * depth * share_a]);
    let va = Vec2::from(a.state().velocity);
    let vb = b.as_ref().map_or(Vec2::ZERO, |b| Vec2::from(b.state().velocity));
    let approach = (va - vb).dot(nrm);
    let jn = approach / (wa + wb);
    if approach > 0.0 {
        a.apply_impulse([-nrm.x * jn, -nrm.y * jn], [fa.center.x, fa.center.y]);
    }
    if let Some(b) = b {
        b.translate([nrm.x * depth * (1.0 - share_a), nrm.y * depth * (1.0 - share_a)]);
        if approach > 0.0 {
            b.apply_impulse([nrm.x * jn, nrm.y * jn], [fb.center.x, fb.center.y]);
        }
    }
    true
}

/// Contacts among traffic vehicles ([`push_apart`]); broken-down vehicles (`blockers`) are
/// immovable, and parked pairs are left alone.
fn resolve_contacts(vehicles: &mut [TrafficVehicle], blockers: &[OrientedBox]) -> u64 {
    let n = vehicles.len();
    let mut contacts = 0;
    for i in 0..n {
        if vehicles[i].state == TrafficState::Removed {
            continue;
        }
        for j in i + 1..n {
            if vehicles[j].state == TrafficState::Removed
                || (vehicles[i].state == TrafficState::Parked && vehicles[j].state == TrafficState::Parked)
            {
                continue;
            }
            let (fa, fb) = (vehicles[i].footprint(), vehicles[j].footprint());
            let (head, tail) = vehicles.split_at_mut(j);
            contacts += push_apart(&mut head[i].vehicle, &fa, Some(&mut tail[0].vehicle), &fb) as u64;
        }
        if vehicles[i].state != TrafficState::Driving {
            continue;
        }
        for b in blockers {
            let fa = vehicles[i].footprint();
            contacts += push_apart(&mut vehicles[i].vehicle, &fa, None, b) as u64;
        }
    }
    contacts
}

/// The engine/brake-force sample of a vehicle seeded with `seed` (`sample_parameters`: a seed
/// in [0, 1e6) from the vehicle's generator, one uniform draw from a generator seeded with it).
pub fn vehicle_u_from_seed(seed: u64) -> f64 {
    let s = RandomState::from_metadrive_seed(seed).randint(0, 1_000_000) as u64;
    RandomState::from_metadrive_seed(s).random_sample()
}

/// `FrontBackObjects.get_find_front_back_objs`: the nearest objects ahead and behind (within
/// [`MAX_LONG_DIST`] along the lanes) in `lanes` = [left, own, right], looking into the next
/// lane ahead and the previous lane behind when the lane itself has none.
fn front_back(
    g: &LaneGraph,
    objs: &[Obj],
    me: usize,
    lanes: [Option<LaneId>; 3],
    position: [f64; 2],
) -> FrontBack {
    let mut fb = FrontBack {
        front: [None; 3],
        back: [None; 3],
        front_dist: [None; 3],
        back_dist: [None; 3],
    };
    for (i, lane) in lanes.iter().enumerate() {
        let Some(lane) = *lane else { continue };
        let l = g.lane(lane);
        let cur_long = l.local_coordinates(position).0;
        let left_long = l.length() - cur_long;
        let mut min_front = MAX_LONG_DIST;
        let mut min_back = MAX_LONG_DIST;
        let mut found_front = false;
        let mut found_back = false;
        for (oi, o) in objs.iter().enumerate() {
            if o.owner == Some(me) {
                continue;
            }
            let (dx, dy) = (o.pos[0] - position[0], o.pos[1] - position[1]);
            if dx * dx + dy * dy > SURROUNDING_RADIUS * SURROUNDING_RADIUS {
                continue;
            }
            if o.lane == lane {
                let long = o.s - cur_long;
                if min_front > long && long > 0.0 {
                    min_front = long;
                    fb.front[i] = Some(oi);
                    found_front = true;
                }
                if long < 0.0 && long.abs() < min_back {
                    min_back = long.abs();
                    fb.back[i] = Some(oi);
                    found_back = true;
                }
            } else if !found_front && g.is_previous(lane, o.lane) {
                let long = o.s + left_long;
                if min_front > long && long > 0.0 {
                    min_front = long;
                    fb.front[i] = Some(oi);
                }
            } else if !found_back && g.is_previous(o.lane, lane) {
                let long = g.lane(o.lane).length() - o.s + cur_long;
                if min_back > long {
                    min_back = long;
                    fb.back[i] = Some(oi);
                }
            }
        }
        fb.front_dist[i] = Some(min_front);
        fb.back_dist[i] = Some(min_back);
    }
    fb
}

/// `IDMPolicy.move_to_next_road`: keeps the routing target lane on the current route road.
fn move_to_next_road(g: &LaneGraph, v: &mut TrafficVehicle) -> bool {
    let current = v.current_lanes(g);
    let Some(target) = v.routing_target else {
        v.routing_target = Some(v.lane);
        return current.contains(&v.lane);
    };
    if !current.contains(&target) {
        for &l in current {
            if g.is_previous(target, l) || g.has_connection(target, l) {
                v.routing_target = Some(l);
                return true;
            }
        }
        false
    } else if current.contains(&v.lane) && target != v.lane {
        v.routing_target = Some(v.lane);
        v.overtake_timer = v.rng.randint(0, LANE_CHANGE_FREQ / 2);
        true
    } else {
        true
    }
}

/// `IDMPolicy.lane_change_policy`: returns (front object, its distance, lane to steer to).
fn lane_change_policy(
    g: &LaneGraph,
    v: &mut TrafficVehicle,
    me: usize,
    objs: &[Obj],
) -> (Option<usize>, f64, LaneId) {
    let current = v.current_lanes(g);
    let target = v.routing_target.unwrap_or(v.lane);
    let idx = g.lane_pos(target);
    let lanes = [
        if idx > 0 {
            current.get(idx - 1).copied()
        } else {
            None
        },
        Some(target),
        current.get(idx + 1).copied(),
    ];
    let position = v.vehicle.state().position;
    let fb = front_back(g, objs, me, lanes, position);
    let mut available: Vec<usize> = (0..current.len()).collect();
    let next = v.next_lanes(g);
    let diff = next.map_or(0, |n| current.len() as i64 - n.len() as i64);
    let speed = |o: Option<usize>| o.map(|i| objs[i].speed_kmh);
    if diff > 0 {
        let next = next.unwrap_or(&[]);
        let range: Vec<usize> = if !next.is_empty() && g.is_previous(current[0], next[0]) {
            (0..next.len()).collect()
        } else {
            (diff as usize..current.len()).collect()
        };
        available = range.clone();
        if !range.contains(&idx) {
            let last = range.last().copied().unwrap_or(0);
            if idx > last {
                if dist(fb.back_dist[0]) < SAFE_LANE_CHANGE_DISTANCE || dist(fb.front_dist[0]) < 5.0
                {
                    v.target_speed = CREEP_SPEED;
                    return (fb.front[1], dist(fb.front_dist[1]), target);
                }
                v.target_speed = NORMAL_SPEED;
                return (fb.front[0], dist(fb.front_dist[0]), current[idx - 1]);
            } else {
                if dist(fb.back_dist[2]) < SAFE_LANE_CHANGE_DISTANCE || dist(fb.front_dist[2]) < 5.0
                {
                    v.target_speed = CREEP_SPEED;
                    return (fb.front[1], dist(fb.front_dist[1]), target);
                }
                v.target_speed = NORMAL_SPEED;
                return (fb.front[2], dist(fb.front_dist[2]), current[idx + 1]);
            }
        }
    }
    let my_speed = v.vehicle.state().speed_kmh();
    if (my_speed - NORMAL_SPEED).abs() > 3.0
        && fb.front[1].is_some()
        && (speed(fb.front[1]).unwrap_or(0.0) - NORMAL_SPEED).abs() > 3.0
        && v.overtake_timer > LANE_CHANGE_FREQ
    {
        let side_speed = |i: usize| -> Option<f64> {
            if fb.front[i].is_some() {
                speed(fb.front[i])
            } else if fb.front_dist[i].is_some()
                && dist(fb.front_dist[i]) > SAFE_LANE_CHANGE_DISTANCE
                && dist(fb.back_dist[i]) > SAFE_LANE_CHANGE_DISTANCE
            {
                Some(IDM_MAX_SPEED)
            } else {
                None
            }
        };
        let right = side_speed(2);
        let front = speed(fb.front[1]).unwrap_or(IDM_MAX_SPEED);
        let left = side_speed(0);
        let pos = current.iter().position(|&l| l == target).unwrap_or(idx) as i64;
        if let Some(ls) = left {
            if ls - front > LANE_CHANGE_SPEED_INCREASE {
                let e = pos - 1;
                if e >= 0 && available.contains(&(e as usize)) {
                    return (fb.front[0], dist(fb.front_dist[0]), current[e as usize]);
                }
            }
        }
        if let Some(rs) = right {
            if rs - front > LANE_CHANGE_SPEED_INCREASE {
                let e = pos + 1;
                if e >= 0 && available.contains(&(e as usize)) {
                    return (fb.front[2], dist(fb.front_dist[2]), current[e as usize]);
                }
            }
        }
    }
    v.target_speed = NORMAL_SPEED;
    v.overtake_timer += 1;
    (fb.front[1], dist(fb.front_dist[1]), target)
}

/// `IDMPolicy.act`: [steering, acceleration] for vehicle `me`.
fn act(g: &LaneGraph, v: &mut TrafficVehicle, me: usize, objs: &[Obj]) -> [f64; 2] {
    let success = move_to_next_road(g, v);
    let (front, front_dist, steer_lane) = if success {
        lane_change_policy(g, v, me, objs)
    } else {
        let target = v.routing_target.unwrap_or(v.lane);
        let fb = front_back(
            g,
            objs,
            me,
            [None, Some(target), None],
            v.vehicle.state().position,
        );
        (fb.front[1], dist(fb.front_dist[1]), target)
    };
    let st = v.vehicle.state().clone();
    // Steering: heading PID on the lane heading 1 m ahead plus lateral PID.
    let lane = g.lane(steer_lane);
    let (long, lat) = lane.local_coordinates(st.position);
    let lane_heading = lane.heading_at(long + 1.0);
    let mut steering = v.heading_pid.update(-wrap_to_pi(lane_heading - st.heading));
    steering += v.lateral_pid.update(-lat);
    // IDM acceleration, km/h.
    let speed = st.speed_kmh().max(0.0);
    let target = if v.target_speed == 0.0 {
        1e-2
    } else {
        v.target_speed
    };
    let mut acc = 1.0 - (speed / target).powf(IDM_DELTA);
    if let Some(fi) = front {
        let f = &objs[fi];
        let (hs, hc) = st.heading.sin_cos();
        let dv =
            (st.velocity[0] * 3.6 - f.vel_kmh[0]) * hc + (st.velocity[1] * 3.6 - f.vel_kmh[1]) * hs;
        let d_star = DISTANCE_WANTED + speed * TIME_WANTED + speed * dv / (2.0 * IDM_DECEL.sqrt());
        let d = if front_dist.abs() > 1e-2 {
            front_dist
        } else {
            1e-2_f64.copysign(front_dist)
        };
        acc -= (d_star / d).powi(2);
    }
    [clip1(steering), clip1(acc)]
}

fn clip1(x: f64) -> f64 {
    if x.is_nan() {
        0.0
    } else {
        x.clamp(-1.0, 1.0)
    }
}

/// `update_localization` for a traffic vehicle: picks its lane (current route road first, then
/// the next, then the closest lane containing it), advances the route, and returns `on_lane`
/// (whether its centre is on any lane surface).
fn localize(g: &LaneGraph, v: &mut TrafficVehicle) -> bool {
    let st = v.vehicle.state();
    let p = st.position;
    let h = [st.heading.cos(), st.heading.sin()];
    let (mut lane, mut on_lane) = g.best_lane(v.current_lanes(g).iter().copied(), p, h);
    if lane.is_none() {
        if let Some(next) = v.next_lanes(g) {
            let (l, any) = g.best_lane(next.iter().copied(), p, h);
            lane = l;
            on_lane |= any;
        }
    }
    if lane.is_none() {
        let (l, any) = g.best_lane(0..g.len() as LaneId, p, h);
        lane = l;
        on_lane |= any;
    }
    let Some(lane) = lane else { return on_lane };
    v.lane = lane;
    // `_update_target_checkpoints`.
    let n_roads = v.route.len();
    if v.cur + 1 < n_roads {
        let from = g.roads[g.road_of(lane) as usize].from;
        let long = g.lane(lane).local_coordinates(p).0;
        let nodes = &v.route_nodes;
        if long < CKPT_UPDATE_RANGE && nodes[v.cur + 1..].contains(&from) {
            if let Some(k) = nodes[v.cur + 1..nodes.len() - 1]
                .iter()
                .position(|&x| x == from)
            {
                v.cur = v.cur + 1 + k;
            }
        }
    }
    on_lane
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metadrive::accidents::StaticKind;
    use crate::metadrive::lane::LineType;
    use crate::metadrive::map::{Map, MapConfig};

    /// A straight 3-lane map along +x: road `a -> b` (0..50 m, the trigger road), `b -> c`
    /// (50..50+len m), lane 0 leftmost at y = 7.
    fn straight_network(len: f64) -> RoadNetwork {
        straight_network_lanes(len, 3)
    }

    /// [`straight_network`] with `lanes` lanes (lane i centred at y = (2 - i) * 3.5).
    fn straight_network_lanes(len: f64, lanes: usize) -> RoadNetwork {
        let mut n = RoadNetwork::new();
        for i in 0..lanes {
            let y = (2 - i) as f64 * 3.5;
            let lt = [LineType::Broken, LineType::Broken];
            n.add_lane("a", "b", Lane::straight([0.0, y], [50.0, y], 3.5, lt));
            n.add_lane(
                "b",
                "c",
                Lane::straight([50.0, y], [50.0 + len, y], 3.5, lt),
            );
        }
        n
    }

    fn goals() -> TrafficGoals {
        TrafficGoals {
            forward: "c".into(),
            backward: String::new(),
        }
    }

    /// Pushes a group of vehicles of class M on road `b -> c` at (lane id, s).
    fn push(t: &mut Traffic, trigger: RoadId, cars: &[(usize, f64)], seed: u64) {
        let road = RoadId::new("b", "c");
        let spawns = cars
            .iter()
            .enumerate()
            .map(|(k, &(lane, s))| {
                let id = t.graph.lane_id(&road.lane(lane)).expect("lane");
                let l = t.graph.lane(id);
                Spawn {
                    class: VehicleClass::M,
                    params: VehicleParams::for_class(VehicleClass::M, 0.5),
                    lane: id,
                    position: l.position(s, 0.0),
                    heading: l.heading_at(s),
                    policy_seed: seed + k as u64,
                }
            })
            .collect();
        t.push_group(trigger, spawns, &goals());
    }

    fn ego_at<'a>(x: f64, y: f64, speed: f64, lane: &'a LaneIndex) -> EgoView<'a> {
        EgoView {
            position: [x, y],
            heading: 0.0,
            velocity: [speed, 0.0],
            lane: Some(lane),
        }
    }

    fn first_overlap(t: &Traffic) -> Option<(usize, usize)> {
        let v = t.vehicles();
        for i in 0..v.len() {
            for j in i + 1..v.len() {
                if v[i].state != TrafficState::Removed
                    && v[j].state != TrafficState::Removed
                    && v[i].footprint().overlaps_box(&v[j].footprint())
                {
                    return Some((i, j));
                }
            }
        }
        None
    }

    fn any_overlap(t: &Traffic) -> bool {
        let boxes: Vec<OrientedBox> = t
            .vehicles()
            .iter()
            .filter(|v| v.state != TrafficState::Removed)
            .map(|v| v.footprint())
            .collect();
        for i in 0..boxes.len() {
            for j in i + 1..boxes.len() {
                if boxes[i].overlaps_box(&boxes[j]) {
                    return true;
                }
            }
        }
        false
    }

    #[test]
    fn pid_matches_upstream_sign_convention() {
        let mut p = Pid::new(1.0, 0.5, 2.0);
        // error 1: -(1 + 0.5 + 2) ; error 1 again: -(1 + 1 + 0).
        assert_eq!(p.update(1.0), -3.5);
        assert_eq!(p.update(1.0), -2.0);
    }

    #[test]
    fn free_road_speed_approaches_idm_target() {
        let net = straight_network(2000.0);
        let mut t = Traffic::none(&net);
        push(&mut t, RoadId::new("a", "b"), &[(1, 0.0)], 7);
        let ego_lane = LaneIndex::new("a", "b", 1);
        let mut speeds = Vec::new();
        for _ in 0..400 {
            t.step(&ego_at(5.0, 3.5, 0.0, &ego_lane));
            speeds.push(t.vehicles()[0].vehicle.state().speed_kmh());
        }
        let v = &t.vehicles()[0];
        assert_eq!(v.state, TrafficState::Driving);
        let last = speeds[speeds.len() - 1];
        assert!((27.0..=31.0).contains(&last), "free-road speed {last} km/h");
        // It stays in its lane centre.
        let (_, lat) = t
            .graph
            .lane(v.lane)
            .local_coordinates(v.vehicle.state().position);
        assert!(lat.abs() < 0.05, "lateral offset {lat}");
        assert_eq!(t.graph.lane_index(v.lane), &LaneIndex::new("b", "c", 1));
    }

    #[test]
    fn stops_behind_a_stopped_car_without_collision() {
        // One lane: with free neighbouring lanes IDM overtakes a stopped car (as upstream).
        let net = straight_network_lanes(500.0, 1);
        let mut t = Traffic::none(&net);
        // Group 0 (triggers last: never here) holds a parked car at s = 150.
        push(&mut t, RoadId::new("x", "y"), &[(0, 150.0)], 1);
        // Group 1 (triggers first) holds the follower at s = 0.
        push(&mut t, RoadId::new("a", "b"), &[(0, 0.0)], 2);
        let ego_lane = LaneIndex::new("a", "b", 0);
        let mut min_gap = f64::MAX;
        for _ in 0..600 {
            t.step(&ego_at(5.0, 7.0, 0.0, &ego_lane));
            assert!(!any_overlap(&t));
            let d = t.vehicles()[0].vehicle.state().position[0]
                - t.vehicles()[1].vehicle.state().position[0];
            min_gap = min_gap.min(d);
        }
        let follower = &t.vehicles()[1];
        assert_eq!(t.vehicles()[0].state, TrafficState::Parked);
        assert!(
            follower.vehicle.state().speed_kmh() < 0.5,
            "still moving: {}",
            follower.vehicle.state().speed_kmh()
        );
        // IDM's jam distance is 10 m centre to centre; the car stops a little short of it.
        assert!(
            (7.0..=12.5).contains(&min_gap),
            "stopped at centre distance {min_gap}"
        );
    }

    #[test]
    fn follows_a_slower_leader_without_collision() {
        let net = straight_network(2000.0);
        let mut t = Traffic::none(&net);
        push(&mut t, RoadId::new("b", "c"), &[(1, 0.0)], 3);
        // The ego drives 40 m ahead in the same lane at a steady 15 km/h.
        let ego_lane = LaneIndex::new("b", "c", 1);
        let mut ego_x = 90.0;
        let v_ego = 15.0 / 3.6;
        let mut min_gap = f64::MAX;
        for _ in 0..600 {
            t.step(&ego_at(ego_x, 3.5, v_ego, &ego_lane));
            ego_x += v_ego * 0.1;
            let car = t.vehicles()[0].vehicle.state();
            min_gap = min_gap.min(ego_x - car.position[0]);
        }
        let car = t.vehicles()[0].vehicle.state();
        // Speeds differ by more than 3 km/h from 30 but the other lanes are free: it may pass.
        let passed = car.position[0] > ego_x;
        let lane = t.vehicles()[0].lane_id();
        if !passed {
            assert!(min_gap > 8.0, "came within {min_gap} m");
            assert!(car.speed_kmh() < 17.0, "follower speed {}", car.speed_kmh());
        } else {
            assert_ne!(t.graph.lane_pos(lane), 1, "passed in the leader's lane");
        }
    }

    #[test]
    fn parked_group_waits_for_its_trigger_road_in_order() {
        let net = straight_network(500.0);
        let mut t = Traffic::none(&net);
        // List order: group 0 triggers on b -> c (second), group 1 on a -> b (first).
        push(&mut t, RoadId::new("b", "c"), &[(0, 200.0)], 4);
        push(&mut t, RoadId::new("a", "b"), &[(2, 100.0)], 5);
        let start: Vec<[f64; 2]> = t
            .vehicles()
            .iter()
            .map(|v| v.vehicle.state().position)
            .collect();
        // Ego on b -> c first: group 1 is next in line, so nothing triggers.
        let on_bc = LaneIndex::new("b", "c", 0);
        for _ in 0..30 {
            t.step(&ego_at(60.0, 7.0, 0.0, &on_bc));
        }
        assert!(t.vehicles().iter().all(|v| v.state == TrafficState::Parked));
        for (v, p) in t.vehicles().iter().zip(&start) {
            assert_eq!(v.vehicle.state().position, *p);
        }
        // Ego enters a -> b: group 1 drives, group 0 still waits.
        let on_ab = LaneIndex::new("a", "b", 0);
        for _ in 0..30 {
            t.step(&ego_at(5.0, 7.0, 0.0, &on_ab));
        }
        assert_eq!(t.vehicles()[1].state, TrafficState::Driving);
        assert!(t.vehicles()[1].vehicle.state().position[0] > start[1][0] + 1.0);
        assert_eq!(t.vehicles()[0].state, TrafficState::Parked);
        assert_eq!(t.vehicles()[0].vehicle.state().position, start[0]);
        assert_eq!(t.pending_groups(), 1);
        // Then b -> c triggers group 0.
        t.step(&ego_at(60.0, 7.0, 0.0, &on_bc));
        assert_eq!(t.vehicles()[0].state, TrafficState::Driving);
        assert_eq!(t.pending_groups(), 0);
    }

    #[test]
    fn overtakes_a_stopped_car_when_the_next_lane_is_free() {
        let net = straight_network(500.0);
        let mut t = Traffic::none(&net);
        push(&mut t, RoadId::new("x", "y"), &[(1, 150.0)], 1);
        push(&mut t, RoadId::new("a", "b"), &[(1, 0.0)], 2);
        let ego_lane = LaneIndex::new("a", "b", 0);
        for _ in 0..400 {
            t.step(&ego_at(5.0, 7.0, 0.0, &ego_lane));
            assert!(!any_overlap(&t));
        }
        let v = &t.vehicles()[1];
        assert!(
            v.vehicle.state().position[0] > 200.0 + 10.0,
            "at {:?}",
            v.vehicle.state().position
        );
        assert_ne!(t.graph.lane_pos(v.lane_id()), 1);
    }

    #[test]
    fn car_leaving_the_map_is_removed() {
        let net = straight_network(60.0);
        let mut t = Traffic::none(&net);
        push(&mut t, RoadId::new("a", "b"), &[(1, 40.0)], 6);
        let ego_lane = LaneIndex::new("a", "b", 1);
        for _ in 0..300 {
            t.step(&ego_at(5.0, 3.5, 0.0, &ego_lane));
        }
        assert_eq!(t.vehicles()[0].state, TrafficState::Removed);
        assert_eq!(t.present_count(), 0);
        assert!(t.obstacles(0).is_empty());
    }

    #[test]
    fn static_objects_in_the_lane_stop_the_car() {
        let net = straight_network_lanes(500.0, 1);
        let mut t = Traffic::none(&net);
        push(&mut t, RoadId::new("a", "b"), &[(0, 0.0)], 8);
        let mut acc = Accidents::none();
        let lane = LaneIndex::new("b", "c", 0);
        acc.objects
            .push(crate::metadrive::accidents::StaticObject::new(
                StaticKind::Barrier,
                [200.0, 7.0],
                0.0,
                lane.clone(),
            ));
        t.set_accidents(&acc);
        let ego_lane = LaneIndex::new("a", "b", 0);
        for _ in 0..600 {
            t.step(&ego_at(5.0, 7.0, 0.0, &ego_lane));
        }
        let car = t.vehicles()[0].vehicle.state();
        assert!(car.position[0] < 200.0 - 5.0, "car at {}", car.position[0]);
        assert!(car.speed_kmh() < 0.5);
    }

    #[test]
    fn busy_road_has_no_overlaps() {
        let net = straight_network(1500.0);
        let mut t = Traffic::none(&net);
        let cars: Vec<(usize, f64)> = (0..12)
            .map(|k| (k % 3, 20.0 * (k / 3) as f64 + 3.0 * (k % 3) as f64))
            .collect();
        push(&mut t, RoadId::new("a", "b"), &cars, 100);
        let ego_lane = LaneIndex::new("a", "b", 0);
        for step in 0..800 {
            t.step(&ego_at(5.0, 7.0, 0.0, &ego_lane));
            assert!(!any_overlap(&t), "overlap at step {step}");
        }
        assert_eq!(t.present_count(), 12);
        assert_eq!(t.contacts(), 0, "IDM alone kept them apart");
    }

    fn fixture(name: &str) -> Value {
        let p = format!(
            "{}/../../fixtures/metadrive/{name}",
            env!("CARGO_MANIFEST_DIR")
        );
        let s = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("read {p}: {e}"));
        serde_json::from_str(&s).expect("fixture json")
    }

    fn seeds(file: &Value) -> Vec<(u64, &Value)> {
        let mut v: Vec<(u64, &Value)> = file
            .as_object()
            .expect("object")
            .iter()
            .map(|(k, v)| (k.parse().expect("seed"), v))
            .collect();
        v.sort_by_key(|x| x.0);
        v
    }

    #[test]
    fn recorded_traffic_and_objects_load_for_every_test_seed() {
        let file = fixture("safe_maps_seed1000-1049.json");
        let mut rng = RandomState::new(0);
        let mut total_vehicles = 0;
        for (seed, entry) in seeds(&file) {
            let map = Map::from_fixture_json(entry).expect("map");
            let goals = TrafficGoals::from_blocks(&map.blocks, seed);
            let t =
                Traffic::from_fixture_json(&map.network, entry, &goals, &mut rng).expect("traffic");
            let groups = entry["traffic"].as_array().expect("traffic");
            let n: usize = groups
                .iter()
                .map(|g| g["vehicles"].as_array().map_or(0, |v| v.len()))
                .sum();
            assert_eq!(t.vehicles().len(), n, "seed {seed}");
            assert_eq!(t.groups().len(), groups.len(), "seed {seed}");
            assert_eq!(t.groups().len(), map.blocks.len() - 1, "seed {seed}");
            // Group triggers are the roads leading to the blocks, the last group's the first.
            for (g, b) in t.groups().iter().rev().zip(map.blocks.iter().skip(1)) {
                assert_eq!(Some(&g.trigger_road), b.trigger_road(), "seed {seed}");
            }
            for v in t.vehicles() {
                assert_eq!(v.state, TrafficState::Parked);
                assert!(!v.route.is_empty());
                assert_eq!(
                    v.route[0],
                    t.graph.road_of(v.lane),
                    "seed {seed}: route starts on the spawn road"
                );
            }
            let acc = Accidents::from_fixture_json(entry).expect("objects");
            assert_eq!(
                acc.len(),
                entry["objects"].as_array().map_or(0, |o| o.len())
            );
            total_vehicles += n;
        }
        assert_eq!(total_vehicles, 188);
    }

    #[test]
    fn recorded_traffic_drives_on_its_map() {
        // Trigger everything on a recorded map and drive 300 steps: cars follow their routes,
        // leave at dead ends, never overlap.
        let file = fixture("safe_maps_seed1000-1049.json");
        let mut rng = RandomState::new(0);
        let mut overlaps = 0;
        let mut removed = 0;
        let mut total = 0;
        let mut contacts = 0;
        for (seed, entry) in seeds(&file).into_iter().take(20) {
            let map = Map::from_fixture_json(entry).expect("map");
            let goals = TrafficGoals::from_blocks(&map.blocks, seed);
            let mut t =
                Traffic::from_fixture_json(&map.network, entry, &goals, &mut rng).expect("traffic");
            let acc = Accidents::from_fixture_json(entry).expect("objects");
            t.set_accidents(&acc);
            // Walk the ego over the trigger roads (far away from the traffic).
            let triggers: Vec<RoadId> = t
                .groups()
                .iter()
                .rev()
                .map(|g| g.trigger_road.clone())
                .collect();
            for r in &triggers {
                let lane = r.lane(0);
                t.step(&EgoView {
                    position: [1e6, 1e6],
                    heading: 0.0,
                    velocity: [0.0; 2],
                    lane: Some(&lane),
                });
            }
            assert_eq!(t.pending_groups(), 0, "seed {seed}");
            for _ in 0..300 {
                t.step(&EgoView {
                    position: [1e6, 1e6],
                    heading: 0.0,
                    velocity: [0.0; 2],
                    lane: None,
                });
                if let Some((i, j)) = first_overlap(&t) {
                    if overlaps < 20 {
                        let vi = &t.vehicles()[i];
                        let vj = &t.vehicles()[j];
                        eprintln!(
                            "seed {seed} step {}: {} {:?} {:?} / {} {:?} {:?}",
                            t.steps(),
                            vi.lane(t.graph()),
                            vi.vehicle.state().position,
                            vi.state,
                            vj.lane(t.graph()),
                            vj.vehicle.state().position,
                            vj.state
                        );
                    }
                    overlaps += 1;
                }
            }
            total += t.vehicles().len();
            removed += t.vehicles().len() - t.present_count();
            contacts += t.contacts();
        }
        eprintln!("recorded traffic, 20 maps x 300 steps: {total} cars, {removed} left the map, {contacts} contacts resolved, {overlaps} steps with an overlap after the step");
        // Where lanes merge or cross, IDM does not see the other road's cars and they touch (as
        // upstream, where Bullet pushes them apart); contacts are resolved within the step.
        assert_eq!(overlaps, 0);
    }

    /// Generates accidents and traffic for `seed` the way upstream's managers draw them.
    fn generate_for(seed: u64, map: &Map, density: f64) -> (Accidents, Traffic) {
        let mut obj_rng = RandomState::from_metadrive_seed(seed);
        let mut traffic_rng = RandomState::from_metadrive_seed(seed);
        let mut vehicle_rng = RandomState::from_metadrive_seed(seed);
        let acc = Accidents::generate(
            &map.network,
            &map.blocks,
            0.8,
            3.5,
            &mut obj_rng,
            &mut traffic_rng,
        );
        let goals = TrafficGoals::from_blocks(&map.blocks, seed);
        let mut t = Traffic::generate(
            &map.network,
            &map.blocks,
            density,
            &acc.accident_lanes,
            &goals,
            &mut traffic_rng,
            &mut vehicle_rng,
        );
        t.set_accidents(&acc);
        (acc, t)
    }

    #[test]
    fn generated_counts_match_the_recorded_ones() {
        // The fixtures were recorded with SafeMetaDriveEnv's default density 0.05, not 0.06: at
        // 0.05 every map gets the recorded counts.
        let (maps, same_counts, exact_objects, exact_traffic) =
            compare_generated_with_recorded(RECORDED_DENSITY, false);
        assert_eq!(maps, 100);
        assert_eq!(same_counts, 100);
        assert_eq!(exact_objects, 100);
        // On the recorded lanes (coordinates rounded to 0.1 mm) a 20 m ramp lane can come out
        // a hair over 20 m where upstream's is a hair under, adding a spawn candidate.
        assert!(exact_traffic >= 80, "{exact_traffic}");
        // On natively generated maps both are identical to upstream's, seed for seed.
        let (maps, same_counts, exact_objects, exact_traffic) =
            compare_generated_with_recorded(RECORDED_DENSITY, true);
        assert!(maps >= 98, "{maps} native maps built");
        assert_eq!(
            (same_counts, exact_objects, exact_traffic),
            (maps, maps, maps)
        );
        compare_generated_with_recorded(DEFAULT_DENSITY, false);
        compare_generated_with_recorded(DEFAULT_DENSITY, true);
    }

    /// Generated vs recorded accidents and traffic on the 100 fixture maps (recorded or natively
    /// generated map): (maps, maps with the same counts, with identical objects, with identical
    /// traffic classes and positions).
    fn compare_generated_with_recorded(density: f64, native: bool) -> (usize, usize, usize, usize) {
        let mut ours = (0usize, 0usize);
        let mut rec = (0usize, 0usize);
        let mut exact_objects = 0;
        let mut exact_traffic = 0;
        let mut same_counts = 0;
        let mut maps = 0;
        for name in ["safe_maps_seed100-149.json", "safe_maps_seed1000-1049.json"] {
            let file = fixture(name);
            for (seed, entry) in seeds(&file) {
                // Generate on the recorded map (its blocks and lanes), so the comparison is about
                // traffic and accidents only.
                let recorded_map = Map::from_fixture_json(entry).expect("map");
                let map = if native {
                    match Map::generate(seed, &MapConfig::default()) {
                        Ok(m) => m,
                        Err(_) => continue,
                    }
                } else {
                    recorded_map.clone()
                };
                let (acc, t) = generate_for(seed, &map, density);
                let rec_acc = Accidents::from_fixture_json(entry).expect("objects");
                let mut rng = RandomState::new(1);
                let goals = TrafficGoals::from_blocks(&map.blocks, seed);
                let Ok(rec_t) = Traffic::from_fixture_json(&map.network, entry, &goals, &mut rng)
                else {
                    continue;
                };
                maps += 1;
                ours.0 += t.vehicles().len();
                ours.1 += acc.len();
                rec.0 += rec_t.vehicles().len();
                rec.1 += rec_acc.len();
                if t.vehicles().len() == rec_t.vehicles().len() && acc.len() == rec_acc.len() {
                    same_counts += 1;
                }
                let close = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]) < 1e-3;
                let objects_equal = acc.objects.len() == rec_acc.objects.len()
                    && acc.vehicles.len() == rec_acc.vehicles.len()
                    && acc
                        .objects
                        .iter()
                        .zip(&rec_acc.objects)
                        .all(|(a, b)| a.kind == b.kind && close(a.position, b.position))
                    && acc
                        .vehicles
                        .iter()
                        .zip(&rec_acc.vehicles)
                        .all(|(a, b)| a.class == b.class && close(a.position, b.position));
                if objects_equal {
                    exact_objects += 1;
                }
                let traffic_equal = t.vehicles().len() == rec_t.vehicles().len()
                    && t.groups() == rec_t.groups()
                    && t.vehicles().iter().zip(rec_t.vehicles()).all(|(a, b)| {
                        a.class == b.class
                            && close(a.vehicle.state().position, b.vehicle.state().position)
                    });
                if traffic_equal {
                    exact_traffic += 1;
                }
            }
        }
        let m = maps as f64;
        eprintln!(
            "native map {native}, density {density}, {maps} maps: vehicles/map ours {:.2} recorded {:.2}; objects/map ours {:.2} recorded {:.2}; \
             same counts {same_counts}, identical objects {exact_objects}, identical traffic {exact_traffic}",
            ours.0 as f64 / m,
            rec.0 as f64 / m,
            ours.1 as f64 / m,
            rec.1 as f64 / m
        );
        (maps, same_counts, exact_objects, exact_traffic)
    }

    #[test]
    fn convenience_constructors_and_velocity_lookup() {
        let file = fixture("safe_maps_seed1000-1049.json");
        let entry = &file["1003"];
        let map = Map::from_fixture_json(entry).expect("map");
        let acc = Accidents::from_fixture_json(entry).expect("objects");
        let t = Traffic::for_recorded_map(&map.network, &map.blocks, 1003, entry, &acc)
            .expect("traffic");
        assert_eq!(t.vehicles().len(), 5);
        assert_eq!(t.velocity_of(100, 100), Some([0.0, 0.0]));
        assert_eq!(t.velocity_of(99, 100), None);
        let mut obj_rng = RandomState::from_metadrive_seed(1003);
        let mut traffic_rng = RandomState::from_metadrive_seed(1003);
        let acc = Accidents::generate(
            &map.network,
            &map.blocks,
            0.8,
            3.5,
            &mut obj_rng,
            &mut traffic_rng,
        );
        let t = Traffic::for_generated_map(
            &map.network,
            &map.blocks,
            1003,
            RECORDED_DENSITY,
            &acc,
            &mut traffic_rng,
        );
        assert_eq!(t.vehicles().len(), 5);
        assert_eq!(Traffic::default().vehicles().len(), 0);
    }

    #[test]
    fn cone_wedge_layout_matches_upstream() {
        // Seed 1000: the out-ramp's road 2, lane 0, wedge on the left: lateral offsets
        // -1.75, -0.75, 0.25, 1.25 x 6, 0.25, -0.75, -1.75 every 2 m.
        let file = fixture("safe_maps_seed1000-1049.json");
        let entry = &file["1000"];
        let rec = Accidents::from_fixture_json(entry).expect("objects");
        let cones: Vec<_> = rec
            .objects
            .iter()
            .filter(|o| o.kind == StaticKind::Cone)
            .collect();
        assert_eq!(cones.len(), 12);
        let map = Map::from_fixture_json(entry).expect("map");
        let lane = map.network.lane(&cones[0].lane).expect("lane");
        let mut acc = Accidents::none();
        let s0 = lane.length() - ACCIDENT_AREA_LEN_FOR_TEST - 5.0;
        acc.prohibit_scene_for_test(lane, &cones[0].lane, s0, 3.5, true);
        for (a, b) in acc.objects.iter().zip(&cones) {
            assert!(
                (a.position[0] - b.position[0]).abs() < 1e-3
                    && (a.position[1] - b.position[1]).abs() < 1e-3,
                "{a:?} vs {b:?}"
            );
        }
    }

    const ACCIDENT_AREA_LEN_FOR_TEST: f64 = crate::metadrive::accidents::ACCIDENT_AREA_LEN;

    #[test]
    fn step_cost_with_five_cars() {
        let net = straight_network(100_000.0);
        let mut t = Traffic::none(&net);
        let cars: Vec<(usize, f64)> = (0..5).map(|k| (k % 3, 25.0 * k as f64)).collect();
        push(&mut t, RoadId::new("a", "b"), &cars, 200);
        let mut acc = Accidents::none();
        for k in 0..12 {
            acc.objects
                .push(crate::metadrive::accidents::StaticObject::new(
                    StaticKind::Cone,
                    [5000.0 + 2.0 * k as f64, 7.0],
                    0.0,
                    LaneIndex::new("b", "c", 0),
                ));
        }
        t.set_accidents(&acc);
        let ego_lane = LaneIndex::new("a", "b", 0);
        let ego = ego_at(5.0, 7.0, 0.0, &ego_lane);
        for _ in 0..100 {
            t.step(&ego);
        }
        let n = 20_000;
        let t0 = std::time::Instant::now();
        for _ in 0..n {
            t.step(&ego);
        }
        let per = t0.elapsed().as_secs_f64() / n as f64 * 1e6;
        eprintln!("Traffic::step, 5 driving cars + 12 cones: {per:.2} us");
        assert_eq!(t.present_count(), 5);
        assert!(per < 50.0, "{per} us a step");
    }
}
