//! The lane graph traffic drives on: the network's lanes with dense [`LaneId`]s, their roads,
//! connectivity and bounding circles, built once per map so that a step compares no strings.

use std::collections::HashMap;

use crate::metadrive::lane::Lane;
use crate::metadrive::network::{LaneIndex, RoadId, RoadNetwork};

/// Lane `a` precedes lane `b` when `a`'s end is this close to `b`'s start, metres.
pub const LANE_CONNECT_TOLERANCE: f64 = 0.1;

/// Dense identifier of a lane in a [`LaneGraph`].
pub type LaneId = u32;

/// One road of a [`LaneGraph`].
#[derive(Clone, Debug)]
pub(super) struct RoadEntry {
    pub(super) id: RoadId,
    pub(super) from: u32,
    pub(super) to: u32,
    lanes: Vec<LaneId>,
}

/// The network's lanes with dense ids, connectivity and bounding circles.
#[derive(Clone, Debug)]
pub struct LaneGraph {
    lanes: Vec<Lane>,
    index: Vec<LaneIndex>,
    lane_road: Vec<u32>,
    pub(super) roads: Vec<RoadEntry>,
    pub(super) road_by_id: HashMap<RoadId, u32>,
    pub(super) road_by_nodes: HashMap<(u32, u32), u32>,
    pub(super) node_by_name: HashMap<String, u32>,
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

    pub(super) fn road_of(&self, lane: LaneId) -> u32 {
        self.lane_road[lane as usize]
    }

    pub(super) fn road_lanes(&self, road: u32) -> &[LaneId] {
        &self.roads[road as usize].lanes
    }

    /// Position of `lane` within its road (`lane.index[-1]`).
    pub(super) fn lane_pos(&self, lane: LaneId) -> usize {
        self.index[lane as usize].id
    }

    pub(super) fn is_previous(&self, a: LaneId, b: LaneId) -> bool {
        self.successors[a as usize].contains(&b)
    }

    /// `has_connection(a, b)`: a road from `a`'s end node to `b`'s end node exists.
    pub(super) fn has_connection(&self, a: LaneId, b: LaneId) -> bool {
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
    pub(super) fn best_lane(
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
