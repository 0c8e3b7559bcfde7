//! Trigger-mode spawning (`PGTrafficManager._create_vehicles_once`): spawn candidates along each
//! block's spawn roads, the vehicle groups and the roads that trigger them, and every vehicle's
//! route and destination.

use std::collections::HashMap;

use super::{
    LaneId, Pid, Traffic, TrafficGroup, TrafficState, TrafficVehicle, LANE_CHANGE_FREQ,
    NORMAL_SPEED,
};
use crate::metadrive::accidents::{random_vehicle_class, Accidents};
use crate::metadrive::blocks::Block;
use crate::metadrive::geometry::VehicleClass;
use crate::metadrive::network::{LaneIndex, RoadId, RoadNetwork};
use crate::metadrive::random_state::RandomState;
use crate::metadrive::vehicle::{Vehicle, VehicleParams};

/// Spacing of spawn candidates along a lane, in metres (`VEHICLE_GAP`).
pub const VEHICLE_GAP: f64 = 10.0;
/// Traffic density of the AIM experiments (the spec's configuration).
pub const DEFAULT_DENSITY: f64 = 0.06;
/// Traffic density the map fixtures were recorded with: `SafeMetaDriveEnv`'s own default. At this
/// density [`Traffic::generate`] reproduces every fixture map's recorded traffic.
pub const RECORDED_DENSITY: f64 = 0.05;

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
pub(super) struct Spawn {
    pub(super) class: VehicleClass,
    pub(super) params: VehicleParams,
    pub(super) lane: LaneId,
    pub(super) position: [f64; 2],
    pub(super) heading: f64,
    pub(super) policy_seed: u64,
}

/// The engine/brake-force sample of a vehicle seeded with `seed`, as the fraction `u` of the way
/// from the low to the high end of upstream's ranges ([`VehicleParams::for_class`]).
///
/// `sample_parameters` draws a seed in [0, 1e6) from the vehicle's generator and samples the
/// parameter space with a generator seeded with it: one uniform draw `x`, the same for every
/// entry. Upstream writes the ranges as `BoxSpace(750, 850)` whose arguments are `(max, min)`,
/// so the gym box samples `850 + (750 - 850) x`: the force is the range's high end less `x` of
/// its width, `u = 1 - x`.
pub fn vehicle_u_from_seed(seed: u64) -> f64 {
    1.0 - vehicle_raw_sample(seed)
}

/// The uniform draw `x` behind [`vehicle_u_from_seed`].
fn vehicle_raw_sample(seed: u64) -> f64 {
    let s = RandomState::from_metadrive_seed(seed).randint(0, 1_000_000) as u64;
    RandomState::from_metadrive_seed(s).random_sample()
}

/// The parameters upstream samples for a vehicle of `class` spawned with random seed `seed`:
/// engine and brake forces `high + (low - high) x` ([`vehicle_u_from_seed`]), stored as float32
/// (the gym box's dtype).
pub fn sampled_vehicle_params(class: VehicleClass, seed: u64) -> VehicleParams {
    let x = vehicle_raw_sample(seed);
    let p = VehicleParams::for_class(class, 1.0 - x);
    let (fe, fb) = VehicleParams::force_ranges(class);
    let f32_of = |(lo, hi): (f64, f64)| (hi + (lo - hi) * x) as f32 as f64;
    p.with_forces(f32_of(fe), f32_of(fb))
}

/// The engine's generator (`BaseEngine.np_random`, seeded with the scenario seed at each reset)
/// after the spawns that precede the traffic's, and the random seed it gave the ego.
///
/// Every `spawn_object` draws the new object's random seed from it (`generate_seed`, an integer
/// in [0, 65536)), in the order the managers spawn: the accident objects (each cone, triangle,
/// barrier and broken-down car, `accident_spawns` of them), then the ego, then the traffic
/// vehicles one by one. Traced in the real simulator.
pub fn engine_generator_after_ego(
    scenario_seed: u64,
    accident_spawns: usize,
) -> (RandomState, u64) {
    let mut rng = RandomState::from_metadrive_seed(scenario_seed);
    for _ in 0..accident_spawns {
        rng.randint(0, 65536);
    }
    let ego_seed = rng.randint(0, 65536) as u64;
    (rng, ego_seed)
}

impl Traffic {
    /// Generates Trigger-mode traffic as `PGTrafficManager._create_vehicles_once`: for each block
    /// after the first, spawn candidates every 10 m along each lane of its spawn roads (lanes in
    /// `accident_lanes` excluded), `floor(floor(total lane length / 10) * density)` of them
    /// chosen by a shuffle, classes S/M/L/XL with probabilities 0.2/0.3/0.3/0.2, each group
    /// triggered by the road leading to its block.
    ///
    /// Draws: `rng` is the traffic manager's generator (shuffle, class, policy seed per vehicle,
    /// in upstream's order; [`Accidents::generate`] draws broken-down cars' classes from it
    /// first). `vehicle_rng` is the engine's generator ([`engine_generator_after_ego`]): one seed
    /// per vehicle, from which its engine/brake forces come as upstream's `sample_parameters`
    /// draws them ([`sampled_vehicle_params`]).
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
                let params = sampled_vehicle_params(class, vehicle_rng.randint(0, 65536) as u64);
                let policy_seed = rng.randint(0, 65536) as u64;
                let l = t.graph.lane(lane);
                spawns.push(Spawn {
                    class,
                    params,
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
        let (mut vehicle_rng, _) = engine_generator_after_ego(seed, accidents.len());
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

    /// Appends a group (in upstream list order: the first pushed triggers last).
    pub(super) fn push_group(&mut self, trigger: RoadId, spawns: Vec<Spawn>, goals: &TrafficGoals) {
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
}

#[cfg(test)]
mod tests {
    use crate::metadrive::accidents::Accidents;
    use crate::metadrive::map::{Map, MapConfig};
    use crate::metadrive::network::{LaneIndex, RoadId};
    use crate::metadrive::random_state::RandomState;
    use crate::metadrive::traffic::test_support::*;
    use crate::metadrive::traffic::*;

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
}
