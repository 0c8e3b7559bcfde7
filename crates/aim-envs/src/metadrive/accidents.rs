//! Accident scenes: traffic cones, warning triangles, barriers and broken-down vehicles
//! (MetaDrive's `TrafficObjectManager`, `manager/object_manager.py`).
//!
//! Only straight (`S`), curve (`C`), in-ramp (`r`) and out-ramp (`R`) blocks take an accident,
//! each with probability `accident_prob` (0.8 in the safety benchmark). With probability 0.33 the
//! scene is a *prohibit* scene: a wedge of 12 cones closing the leftmost or the rightmost lane
//! 15 m before the end of one of the block's first two roads; otherwise, at `s ~ U(L/2, L)` in
//! one lane, half the time a broken-down car with a warning triangle 10 m behind it, half the time
//! a barrier. The draws follow upstream's order on the object manager's generator (and the
//! broken-down car's class on the traffic manager's generator), so with both seeded like
//! upstream (`RandomState::from_metadrive_seed(seed)`) a map generated like upstream's gets
//! upstream's objects.
//!
//! Frames: world x forward, y left; a lane's lateral coordinate is positive to its right.
//! Static objects never move; the ego drives through them (crash_object). Broken-down vehicles
//! are parked vehicles that never move: they count as vehicles for the lidar, for collisions and
//! for the traffic's front-vehicle search.

use serde_json::Value;

use super::blocks::{Block, BlockType};
use super::fixture_json::{json_lane_index, json_point};
use super::geometry::{Obstacle, ObstacleId, Shape, Vec2, VehicleClass};
use super::lane::Lane;
use super::network::{LaneIndex, RoadId, RoadNetwork};
use super::random_state::RandomState;

/// Distance from a broken-down car back to its warning triangle, in metres (`ALERT_DIST`).
pub const ALERT_DIST: f64 = 10.0;
/// Length of the closed area of a cone wedge, in metres (`ACCIDENT_AREA_LEN`).
pub const ACCIDENT_AREA_LEN: f64 = 10.0;
/// Longitudinal spacing of the cones, in metres (`CONE_LONGITUDE`).
pub const CONE_LONGITUDE: f64 = 2.0;
/// Lateral step of the cones, in metres (`CONE_LATERAL`).
pub const CONE_LATERAL: f64 = 1.0;
/// A uniform draw above this gives a prohibit (cone) scene (`PROHIBIT_SCENE_PROB`).
pub const PROHIBIT_SCENE_PROB: f64 = 0.67;
/// Traffic class probabilities S, M, L, XL, Default (`random_vehicle_type` as the traffic manager
/// calls it).
pub const VEHICLE_CLASS_PROBS: [f64; 5] = [0.2, 0.3, 0.3, 0.2, 0.0];

/// Draws a traffic vehicle class like `PGTrafficManager.random_vehicle_type` (one
/// `random_sample()` on `rng`).
pub fn random_vehicle_class(rng: &mut RandomState) -> VehicleClass {
    match rng.choice_weighted(&VEHICLE_CLASS_PROBS) {
        0 => VehicleClass::S,
        1 => VehicleClass::M,
        2 => VehicleClass::L,
        3 => VehicleClass::XL,
        _ => VehicleClass::Default,
    }
}

/// What a static object is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StaticKind {
    /// A traffic cone (circle of radius 0.2 m).
    Cone,
    /// A warning triangle (circle of radius 0.5 m).
    Warning,
    /// A barrier (0.3 m along the lane, 2 m across).
    Barrier,
}

impl StaticKind {
    /// Upstream's class name (`"TrafficCone"`, `"TrafficWarning"`, `"TrafficBarrier"`).
    pub fn upstream_name(self) -> &'static str {
        match self {
            StaticKind::Cone => "TrafficCone",
            StaticKind::Warning => "TrafficWarning",
            StaticKind::Barrier => "TrafficBarrier",
        }
    }

    /// The kind from upstream's class name.
    pub fn from_upstream_name(name: &str) -> Option<StaticKind> {
        match name {
            "TrafficCone" => Some(StaticKind::Cone),
            "TrafficWarning" => Some(StaticKind::Warning),
            "TrafficBarrier" => Some(StaticKind::Barrier),
            _ => None,
        }
    }
}

/// A cone, warning triangle or barrier, standing on `lane`.
#[derive(Clone, Debug, PartialEq)]
pub struct StaticObject {
    /// What it is.
    pub kind: StaticKind,
    /// Centre in world coordinates, metres.
    pub position: [f64; 2],
    /// Heading in radians (the lane's heading where it stands).
    pub heading: f64,
    /// Collision footprint.
    pub shape: Shape,
    /// The lane it was placed on (traffic sees it as an object of that lane).
    pub lane: LaneIndex,
}

impl StaticObject {
    /// A static object of `kind` at `position` with `heading` on `lane`.
    pub fn new(
        kind: StaticKind,
        position: [f64; 2],
        heading: f64,
        lane: LaneIndex,
    ) -> StaticObject {
        let shape = Obstacle::from_upstream(0, kind.upstream_name(), Vec2::from(position), heading)
            .map(|o| o.shape)
            .unwrap_or(Shape::Circle(super::geometry::Circle::new(
                Vec2::from(position),
                0.2,
            )));
        StaticObject {
            kind,
            position,
            heading,
            shape,
            lane,
        }
    }

    /// As an [`Obstacle`] with identifier `id`.
    pub fn obstacle(&self, id: ObstacleId) -> Obstacle {
        let kind = match self.kind {
            StaticKind::Cone => super::geometry::ObstacleKind::TrafficCone,
            StaticKind::Warning => super::geometry::ObstacleKind::TrafficWarning,
            StaticKind::Barrier => super::geometry::ObstacleKind::TrafficBarrier,
        };
        Obstacle {
            id,
            kind,
            shape: self.shape,
        }
    }
}

/// A broken-down vehicle: parked on `lane` at `longitude`, solid, never moves.
#[derive(Clone, Debug, PartialEq)]
pub struct BrokenDownVehicle {
    /// Its class (sets its footprint).
    pub class: VehicleClass,
    /// Centre in world coordinates, metres.
    pub position: [f64; 2],
    /// Heading in radians.
    pub heading: f64,
    /// The lane it stands on.
    pub lane: LaneIndex,
    /// Longitudinal position on `lane`, metres (NaN when loaded from a fixture without it).
    pub longitude: f64,
}

impl BrokenDownVehicle {
    /// As an [`Obstacle`] with identifier `id`.
    pub fn obstacle(&self, id: ObstacleId) -> Obstacle {
        Obstacle::vehicle(id, self.class, Vec2::from(self.position), self.heading)
    }
}

/// Errors reading accident objects from JSON.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AccidentError {
    /// A required field is missing or has the wrong type.
    #[error("accident object {index}: bad or missing field `{field}`")]
    Field {
        /// Position of the object in the list.
        index: usize,
        /// The field.
        field: &'static str,
    },
    /// The class name is not a known static object or vehicle class.
    #[error("accident object {index}: unknown class `{class}`")]
    UnknownClass {
        /// Position of the object in the list.
        index: usize,
        /// The class name.
        class: String,
    },
    /// The value is not a list (or a map entry with an `objects` list).
    #[error("expected a list of objects or a map with `objects`")]
    NotAList,
}

/// All accident scenes of a map.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Accidents {
    /// Cones, warning triangles and barriers, in spawn order.
    pub objects: Vec<StaticObject>,
    /// Broken-down vehicles, in spawn order.
    pub vehicles: Vec<BrokenDownVehicle>,
    /// The lanes holding an accident (`accident_lanes`): traffic does not spawn on them.
    pub accident_lanes: Vec<LaneIndex>,
}

/// The lanes of `road` (empty when the road is unknown).
fn road_lanes<'a>(network: &'a RoadNetwork, road: &RoadId) -> &'a [Lane] {
    network.lanes(road).unwrap_or(&[])
}

impl Accidents {
    /// No accidents.
    pub fn none() -> Accidents {
        Accidents::default()
    }

    /// Generates accident scenes as `TrafficObjectManager.reset` does, drawing from
    /// `object_rng` (the object manager's generator) and, for broken-down cars' classes, from
    /// `traffic_rng` (the traffic manager's generator, which [`super::traffic::Traffic::generate`]
    /// goes on using). `lane_width` is the map's lane width (it sets the cone wedge's lateral
    /// extent: `floor(lane_width)` steps of 1 m). Blocks whose roads are missing from `network`
    /// are skipped after their draws.
    pub fn generate(
        network: &RoadNetwork,
        blocks: &[Block],
        accident_prob: f64,
        lane_width: f64,
        object_rng: &mut RandomState,
        traffic_rng: &mut RandomState,
    ) -> Accidents {
        let mut out = Accidents::default();
        if accident_prob.abs() < 1e-2 {
            return out;
        }
        for block in blocks {
            let bt = block.block_type;
            if !matches!(
                bt,
                BlockType::Straight | BlockType::Curve | BlockType::InRamp | BlockType::OutRamp
            ) {
                continue;
            }
            if object_rng.random_sample() > accident_prob {
                continue;
            }
            let Some(pre) = block.pre_socket.as_ref() else {
                continue;
            };
            let road_1 = RoadId::new(pre.positive.to.clone(), block.road_node(0, 0));
            let road_2 = if bt == BlockType::Straight {
                None
            } else {
                Some(RoadId::new(block.road_node(0, 0), block.road_node(0, 1)))
            };
            let is_ramp = matches!(bt, BlockType::InRamp | BlockType::OutRamp);
            if object_rng.random_sample() > PROHIBIT_SCENE_PROB {
                // Prohibit scene: `choice([road_1, road_2])` except on curves (road_2 there).
                let on_road_2 = if bt == BlockType::Curve {
                    true
                } else {
                    object_rng.choice_index(2) == 1
                };
                let (road, is_road_2) = match (&road_2, on_road_2) {
                    (Some(r2), true) => (r2.clone(), true),
                    _ => (road_1.clone(), false),
                };
                let on_left = object_rng.random_sample() > 0.5 || (is_road_2 && is_ramp);
                let lanes = road_lanes(network, &road);
                if lanes.is_empty() {
                    continue;
                }
                let id = if on_left { 0 } else { lanes.len() - 1 };
                let lane = &lanes[id];
                let index = road.lane(id);
                let longitude = lane.length() - ACCIDENT_AREA_LEN - 5.0;
                out.accident_lanes.push(index.clone());
                out.prohibit_scene(lane, &index, longitude, lane_width, on_left);
            } else {
                let on_road_2 = object_rng.choice_index(2) == 1;
                let (road, is_road_2) = match (&road_2, on_road_2) {
                    (Some(r2), true) => (r2.clone(), true),
                    _ => (road_1.clone(), false),
                };
                let on_left = object_rng.random_sample() > 0.5 || (is_road_2 && is_ramp);
                let lanes = road_lanes(network, &road);
                let n = lanes.len();
                // Only drawn on the left (numpy's randint(0, n - 1): never the rightmost lane).
                let id = if n <= 1 {
                    n.saturating_sub(1)
                } else if on_left {
                    object_rng.randint(0, n as i64 - 1) as usize
                } else {
                    n - 1
                };
                let longitude_u = object_rng.random_sample();
                let breakdown = object_rng.random_sample() > 0.5;
                let Some(lane) = lanes.get(id) else { continue };
                let index = road.lane(id);
                out.accident_lanes.push(index.clone());
                let len = lane.length();
                let longitude = longitude_u * len / 2.0 + len / 2.0;
                if breakdown {
                    let class = random_vehicle_class(traffic_rng);
                    out.vehicles.push(BrokenDownVehicle {
                        class,
                        position: lane.position(longitude, 0.0),
                        heading: lane.heading_at(longitude),
                        lane: index.clone(),
                        longitude,
                    });
                    let s = longitude - ALERT_DIST;
                    out.objects.push(StaticObject::new(
                        StaticKind::Warning,
                        lane.position(s, 0.0),
                        lane.heading_at(s),
                        index,
                    ));
                } else {
                    out.objects.push(StaticObject::new(
                        StaticKind::Barrier,
                        lane.position(longitude, 0.0),
                        lane.heading_at(longitude),
                        index,
                    ));
                }
            }
        }
        out
    }

    /// The cone wedge of `prohibit_scene`: `floor(lateral_len)` cones stepping 1 m inwards from
    /// the lane's outer edge, 6 cones at `floor(lateral_len)` m in, then the same steps back out;
    /// 2 m apart along the lane, centred on `longitude` (s from `longitude - 12` to
    /// `longitude + 10` for 3.5 m lanes). On the left the offsets are measured from the left
    /// edge, on the right from the right edge.
    fn prohibit_scene(
        &mut self,
        lane: &Lane,
        index: &LaneIndex,
        longitude: f64,
        lateral_len: f64,
        on_left: bool,
    ) {
        let lat_num = (lateral_len / CONE_LATERAL).max(0.0) as i64;
        let long_num = (ACCIDENT_AREA_LEN / CONE_LONGITUDE) as i64;
        let mut lats: Vec<f64> = (0..lat_num).map(|l| l as f64 * CONE_LATERAL).collect();
        lats.extend(std::iter::repeat_n(
            lat_num as f64 * CONE_LATERAL,
            (long_num + 1) as usize,
        ));
        lats.extend((0..lat_num).map(|l| (lat_num - l - 1) as f64 * CONE_LATERAL));
        let total = lat_num * 2 + long_num + 1;
        let half = total / 2;
        let side = if on_left { 1.0 } else { -1.0 };
        for (k, lat) in (-half..half).zip(lats) {
            let s = k as f64 * CONE_LONGITUDE + longitude;
            let r = side * (lat - lane.width / 2.0);
            self.objects.push(StaticObject::new(
                StaticKind::Cone,
                lane.position(s, r),
                lane.heading_at(s),
                index.clone(),
            ));
        }
    }

    /// Reads the fixture's `objects` list (or a map entry holding one): `{cls, position,
    /// heading, lane: [from, to, id]}`; vehicle classes (`"MVehicle"`, ...) become broken-down
    /// vehicles, the rest static objects. The accident lanes are the distinct lanes of the
    /// objects, in order of appearance.
    pub fn from_fixture_json(v: &Value) -> Result<Accidents, AccidentError> {
        let list = match v {
            Value::Array(a) => a,
            Value::Object(m) => m
                .get("objects")
                .and_then(Value::as_array)
                .ok_or(AccidentError::NotAList)?,
            _ => return Err(AccidentError::NotAList),
        };
        let mut out = Accidents::default();
        for (i, o) in list.iter().enumerate() {
            let cls = o
                .get("cls")
                .and_then(Value::as_str)
                .ok_or(AccidentError::Field {
                    index: i,
                    field: "cls",
                })?;
            let position = json_point(o.get("position")).ok_or(AccidentError::Field {
                index: i,
                field: "position",
            })?;
            let heading = o
                .get("heading")
                .and_then(Value::as_f64)
                .ok_or(AccidentError::Field {
                    index: i,
                    field: "heading",
                })?;
            let lane = json_lane_index(o.get("lane")).ok_or(AccidentError::Field {
                index: i,
                field: "lane",
            })?;
            if !out.accident_lanes.contains(&lane) {
                out.accident_lanes.push(lane.clone());
            }
            if let Some(kind) = StaticKind::from_upstream_name(cls) {
                out.objects
                    .push(StaticObject::new(kind, position, heading, lane));
            } else if let Some(class) = VehicleClass::from_upstream_name(cls) {
                out.vehicles.push(BrokenDownVehicle {
                    class,
                    position,
                    heading,
                    lane,
                    longitude: f64::NAN,
                });
            } else {
                return Err(AccidentError::UnknownClass {
                    index: i,
                    class: cls.to_string(),
                });
            }
        }
        Ok(out)
    }

    /// Every accident object as an [`Obstacle`], static objects first, identifiers from
    /// `first_id` upwards.
    pub fn obstacles(&self, first_id: ObstacleId) -> Vec<Obstacle> {
        let mut id = first_id;
        let mut out = Vec::with_capacity(self.objects.len() + self.vehicles.len());
        for o in &self.objects {
            out.push(o.obstacle(id));
            id += 1;
        }
        for v in &self.vehicles {
            out.push(v.obstacle(id));
            id += 1;
        }
        out
    }

    /// Number of static objects plus broken-down vehicles (the fixture's `objects` count).
    pub fn len(&self) -> usize {
        self.objects.len() + self.vehicles.len()
    }

    /// Whether there is no accident object.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metadrive::lane::LineType;
    use crate::metadrive::map::Map;

    #[test]
    fn wedge_has_twelve_cones_closing_the_right_lane() {
        let lane = Lane::straight([0.0, 0.0], [100.0, 0.0], 3.5, [LineType::Broken, LineType::Side]);
        let mut a = Accidents::none();
        a.prohibit_scene(&lane, &LaneIndex::new("a", "b", 2), 85.0, 3.5, false);
        assert_eq!(a.objects.len(), 12);
        let lats: Vec<f64> = a.objects.iter().map(|o| lane.local_coordinates(o.position).1).collect();
        let want = [1.75, 0.75, -0.25, -1.25, -1.25, -1.25, -1.25, -1.25, -1.25, -0.25, 0.75, 1.75];
        for (l, w) in lats.iter().zip(want) {
            assert!((l - w).abs() < 1e-9, "{lats:?}");
        }
        assert!((a.objects[0].position[0] - 73.0).abs() < 1e-9 && (a.objects[11].position[0] - 95.0).abs() < 1e-9);
    }

    #[test]
    fn fixture_objects_parse_and_errors_are_reported() {
        let v: Value = serde_json::json!([
            {"cls": "MVehicle", "position": [1.0, 2.0], "heading": 0.0, "lane": ["a", "b", 1]},
            {"cls": "TrafficWarning", "position": [-9.0, 2.0], "heading": 0.0, "lane": ["a", "b", 1]}
        ]);
        let a = Accidents::from_fixture_json(&v).expect("parse");
        assert_eq!((a.vehicles.len(), a.objects.len(), a.accident_lanes.len()), (1, 1, 1));
        assert_eq!(a.obstacles(7).len(), 2);
        let bad: Value = serde_json::json!([{"cls": "Tree", "position": [0.0, 0.0], "heading": 0.0, "lane": ["a", "b", 0]}]);
        assert!(matches!(Accidents::from_fixture_json(&bad), Err(AccidentError::UnknownClass { .. })));
        let bad: Value = serde_json::json!([{"cls": "TrafficCone", "heading": 0.0, "lane": ["a", "b", 0]}]);
        assert_eq!(Accidents::from_fixture_json(&bad), Err(AccidentError::Field { index: 0, field: "position" }));
    }

    #[test]
    fn cone_wedge_layout_matches_upstream() {
        // Seed 1000: the out-ramp's road 2, lane 0, wedge on the left: lateral offsets
        // -1.75, -0.75, 0.25, 1.25 x 6, 0.25, -0.75, -1.75 every 2 m.
        let path = format!(
            "{}/../../fixtures/metadrive/safe_maps_seed1000-1049.json",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {path}: {e}"));
        let file: Value = serde_json::from_str(&text).expect("fixture json");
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
        let s0 = lane.length() - ACCIDENT_AREA_LEN - 5.0;
        acc.prohibit_scene(lane, &cones[0].lane, s0, 3.5, true);
        for (a, b) in acc.objects.iter().zip(&cones) {
            assert!(
                (a.position[0] - b.position[0]).abs() < 1e-3
                    && (a.position[1] - b.position[1]).abs() < 1e-3,
                "{a:?} vs {b:?}"
            );
        }
    }
}
