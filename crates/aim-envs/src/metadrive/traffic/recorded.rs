//! Traffic loaded from the fixture JSON: the vehicles MetaDrive recorded per scenario, in its
//! group order, with their recorded engine forces.

use serde_json::Value;

use super::{Spawn, Traffic, TrafficGoals};
use crate::metadrive::accidents::Accidents;
use crate::metadrive::blocks::Block;
use crate::metadrive::fixture_json::{json_lane_index, json_point, json_road};
use crate::metadrive::geometry::VehicleClass;
use crate::metadrive::network::RoadNetwork;
use crate::metadrive::random_state::RandomState;
use crate::metadrive::vehicle::VehicleParams;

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

impl Traffic {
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
}

#[cfg(test)]
mod tests {
    use crate::metadrive::accidents::Accidents;
    use crate::metadrive::map::Map;
    use crate::metadrive::random_state::RandomState;
    use crate::metadrive::traffic::test_support::*;
    use crate::metadrive::traffic::*;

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
}
