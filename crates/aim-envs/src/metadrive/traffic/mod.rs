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
//!
//! Files: [`LaneGraph`] (`lane_graph`), the lane-keeping [`Pid`] (`pid`), the IDM policy with its
//! lane changes (`idm`), contacts between vehicles ([`push_apart`], `contacts`), Trigger-mode
//! spawning and routes ([`Traffic::generate`], `spawn`), recorded traffic
//! ([`Traffic::from_fixture_json`], `recorded`); here the vehicles, the groups and the step.

mod contacts;
mod idm;
mod lane_graph;
mod pid;
mod recorded;
mod spawn;
#[cfg(test)]
mod test_support;

pub use contacts::push_apart;
pub use idm::{
    CREEP_SPEED, DISTANCE_WANTED, IDM_DECEL, IDM_DELTA, IDM_MAX_SPEED, LANE_CHANGE_FREQ,
    LANE_CHANGE_SPEED_INCREASE, MAX_LONG_DIST, NORMAL_SPEED, SAFE_LANE_CHANGE_DISTANCE,
    SURROUNDING_RADIUS, TIME_WANTED,
};
pub use lane_graph::{LaneGraph, LaneId, LANE_CONNECT_TOLERANCE};
pub use pid::Pid;
pub use recorded::TrafficError;
pub use spawn::{
    engine_generator_after_ego, sampled_vehicle_params, vehicle_u_from_seed, TrafficGoals,
    DEFAULT_DENSITY, RECORDED_DENSITY, VEHICLE_GAP,
};

use contacts::resolve_contacts;
use idm::{act, Obj};
use spawn::Spawn;

use crate::metadrive::accidents::Accidents;
use crate::metadrive::geometry::{Obstacle, ObstacleId, OrientedBox, Vec2, VehicleClass};
use crate::metadrive::network::{LaneIndex, RoadId, RoadNetwork};
use crate::metadrive::random_state::RandomState;
use crate::metadrive::vehicle::Vehicle;

/// A road is "reached" once the vehicle is this close to its start, metres (`CKPT_UPDATE_RANGE`).
pub const CKPT_UPDATE_RANGE: f64 = 5.0;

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
    pub(super) fn empty(network: &RoadNetwork) -> Traffic {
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

    /// The velocity (m/s, world frame) of the traffic vehicle whose obstacle identifier is `id`
    /// (as given by [`Traffic::push_obstacles`] with `first_id`).
    pub fn velocity_of(&self, id: ObstacleId, first_id: ObstacleId) -> Option<[f64; 2]> {
        let i = id.checked_sub(first_id)? as usize;
        let v = self.vehicles.get(i)?;
        (v.state != TrafficState::Removed).then(|| v.vehicle.state().velocity)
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
    use super::test_support::*;
    use super::*;
    use crate::metadrive::accidents::StaticKind;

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
