//! Helpers of the traffic tests: small straight maps, groups pushed by hand, the ego's view, overlap
//! checks and the map fixtures.

use serde_json::Value;

use super::*;
use crate::metadrive::geometry::{OrientedBox, VehicleClass};
use crate::metadrive::lane::{Lane, LineType};
use crate::metadrive::network::{LaneIndex, RoadId, RoadNetwork};
use crate::metadrive::vehicle::VehicleParams;

/// A straight 3-lane map along +x: road `a -> b` (0..50 m, the trigger road), `b -> c`
/// (50..50+len m), lane 0 leftmost at y = 7.
pub(super) fn straight_network(len: f64) -> RoadNetwork {
    straight_network_lanes(len, 3)
}

/// [`straight_network`] with `lanes` lanes (lane i centred at y = (2 - i) * 3.5).
pub(super) fn straight_network_lanes(len: f64, lanes: usize) -> RoadNetwork {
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

pub(super) fn goals() -> TrafficGoals {
    TrafficGoals {
        forward: "c".into(),
        backward: String::new(),
    }
}

/// Pushes a group of vehicles of class M on road `b -> c` at (lane id, s).
pub(super) fn push(t: &mut Traffic, trigger: RoadId, cars: &[(usize, f64)], seed: u64) {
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

pub(super) fn ego_at<'a>(x: f64, y: f64, speed: f64, lane: &'a LaneIndex) -> EgoView<'a> {
    EgoView {
        position: [x, y],
        heading: 0.0,
        velocity: [speed, 0.0],
        lane: Some(lane),
    }
}

pub(super) fn first_overlap(t: &Traffic) -> Option<(usize, usize)> {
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

pub(super) fn any_overlap(t: &Traffic) -> bool {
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

pub(super) fn fixture(name: &str) -> Value {
    let p = format!(
        "{}/../../fixtures/metadrive/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let s = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("read {p}: {e}"));
    serde_json::from_str(&s).expect("fixture json")
}

pub(super) fn seeds(file: &Value) -> Vec<(u64, &Value)> {
    let mut v: Vec<(u64, &Value)> = file
        .as_object()
        .expect("object")
        .iter()
        .map(|(k, v)| (k.parse().expect("seed"), v))
        .collect();
    v.sort_by_key(|x| x.0);
    v
}
