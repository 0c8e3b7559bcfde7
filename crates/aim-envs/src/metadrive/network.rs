//! The road network: directed roads between named nodes, each road an ordered list of lanes
//! (MetaDrive's `NodeRoadNetwork`, `component/road_network/node_road_network.py`).
//!
//! Node names follow MetaDrive: `">"`, `">>"`, `">>>"` for the first block, then
//! `"{block}{ID}{part}_{road}_"` (for example `"2C0_1_"`); the opposite-direction road of
//! `A -> B` is `-B -> -A` ([`RoadId::negative`]). Lane 0 of a road is its leftmost lane (next to
//! the centre line). Iteration follows insertion order, as Python dicts do, since MetaDrive's
//! lane lists and lookups depend on it. The special road `decoration -> decoration_` holds
//! ramp-merge decoration lanes that no route uses.

use super::lane::Lane;

/// Start node of the decoration road.
pub const DECORATION_START: &str = "decoration";
/// End node of the decoration road.
pub const DECORATION_END: &str = "decoration_";

/// A directed road between two nodes.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RoadId {
    /// Start node.
    pub from: String,
    /// End node.
    pub to: String,
}

impl RoadId {
    /// A road from `from` to `to`.
    pub fn new(from: impl Into<String>, to: impl Into<String>) -> RoadId {
        RoadId {
            from: from.into(),
            to: to.into(),
        }
    }

    /// The opposite-direction road (`Road.__neg__`): `A -> B` becomes `-B -> -A` and back.
    pub fn negative(&self) -> RoadId {
        match self.to.find('-') {
            None => RoadId::new(format!("-{}", self.to), format!("-{}", self.from)),
            Some(i) => RoadId::new(&self.to[i + 1..], &self.from[i + 1..]),
        }
    }

    /// Whether this is an opposite-direction road (its end node contains `-`).
    pub fn is_negative(&self) -> bool {
        self.to.contains('-')
    }

    /// Whether this is the decoration road.
    pub fn is_decoration(&self) -> bool {
        self.from == DECORATION_START && self.to == DECORATION_END
    }

    /// The index of lane `id` on this road.
    pub fn lane(&self, id: usize) -> LaneIndex {
        LaneIndex {
            from: self.from.clone(),
            to: self.to.clone(),
            id,
        }
    }
}

impl std::fmt::Display for RoadId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}, {})", self.from, self.to)
    }
}

/// A lane's index: its road and its position on the road (0 = leftmost).
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct LaneIndex {
    /// Road start node.
    pub from: String,
    /// Road end node.
    pub to: String,
    /// Position on the road, 0 = leftmost.
    pub id: usize,
}

impl LaneIndex {
    /// A lane index.
    pub fn new(from: impl Into<String>, to: impl Into<String>, id: usize) -> LaneIndex {
        LaneIndex {
            from: from.into(),
            to: to.into(),
            id,
        }
    }

    /// The road this lane belongs to.
    pub fn road(&self) -> RoadId {
        RoadId::new(self.from.clone(), self.to.clone())
    }
}

impl std::fmt::Display for LaneIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "({}, {}, {})", self.from, self.to, self.id)
    }
}

/// The roads starting at one node: `(end node, lanes)` in insertion order.
type Outgoing = Vec<(String, Vec<Lane>)>;

/// Roads grouped by start node, both levels in insertion order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RoadNetwork {
    graph: Vec<(String, Outgoing)>,
}

impl RoadNetwork {
    /// An empty network.
    pub fn new() -> RoadNetwork {
        RoadNetwork::default()
    }

    fn node_pos(&self, from: &str) -> Option<usize> {
        self.graph.iter().position(|(f, _)| f == from)
    }

    /// Whether `node` starts at least one road.
    pub fn has_node(&self, node: &str) -> bool {
        self.node_pos(node).is_some()
    }

    /// Appends a lane to road `from -> to` (creating the road if needed).
    pub fn add_lane(&mut self, from: &str, to: &str, lane: Lane) {
        let fi = match self.node_pos(from) {
            Some(i) => i,
            None => {
                self.graph.push((from.to_string(), Vec::new()));
                self.graph.len() - 1
            }
        };
        let tos = &mut self.graph[fi].1;
        match tos.iter().position(|(t, _)| t == to) {
            Some(ti) => tos[ti].1.push(lane),
            None => tos.push((to.to_string(), vec![lane])),
        }
    }

    /// Appends several lanes to a road.
    pub fn add_road(&mut self, road: &RoadId, lanes: Vec<Lane>) {
        for l in lanes {
            self.add_lane(&road.from, &road.to, l);
        }
    }

    /// The lanes of a road, leftmost first.
    pub fn lanes(&self, road: &RoadId) -> Option<&[Lane]> {
        self.lanes_between(&road.from, &road.to)
    }

    /// The lanes of road `from -> to`.
    pub fn lanes_between(&self, from: &str, to: &str) -> Option<&[Lane]> {
        let fi = self.node_pos(from)?;
        self.graph[fi]
            .1
            .iter()
            .find(|(t, _)| t == to)
            .map(|(_, l)| l.as_slice())
    }

    /// Mutable lanes of a road.
    pub fn lanes_mut(&mut self, road: &RoadId) -> Option<&mut Vec<Lane>> {
        let fi = self.node_pos(&road.from)?;
        self.graph[fi]
            .1
            .iter_mut()
            .find(|(t, _)| *t == road.to)
            .map(|(_, l)| l)
    }

    /// One lane.
    pub fn lane(&self, index: &LaneIndex) -> Option<&Lane> {
        self.lanes_between(&index.from, &index.to)?.get(index.id)
    }

    /// Whether the road exists.
    pub fn has_road(&self, road: &RoadId) -> bool {
        self.lanes(road).is_some()
    }

    /// All roads with their lanes, in insertion order (decoration included).
    pub fn roads(&self) -> impl Iterator<Item = (RoadId, &[Lane])> + '_ {
        self.graph.iter().flat_map(|(f, tos)| {
            tos.iter()
                .map(move |(t, l)| (RoadId::new(f.clone(), t.clone()), l.as_slice()))
        })
    }

    /// All road ids in insertion order.
    pub fn road_ids(&self) -> Vec<RoadId> {
        self.roads().map(|(r, _)| r).collect()
    }

    /// Every lane with its index, in insertion order (decoration included).
    pub fn lanes_with_index(&self) -> Vec<(LaneIndex, &Lane)> {
        let mut out = Vec::new();
        for (r, lanes) in self.roads() {
            for (i, l) in lanes.iter().enumerate() {
                out.push((r.lane(i), l));
            }
        }
        out
    }

    /// Number of lanes in the network.
    pub fn lane_count(&self) -> usize {
        self.roads().map(|(_, l)| l.len()).sum()
    }

    /// End nodes of the roads starting at `node`, in insertion order.
    pub fn successors(&self, node: &str) -> Vec<&str> {
        match self.node_pos(node) {
            Some(i) => self.graph[i].1.iter().map(|(t, _)| t.as_str()).collect(),
            None => Vec::new(),
        }
    }

    /// Forward (non-negative, non-decoration) roads in insertion order.
    pub fn positive_roads(&self) -> Vec<RoadId> {
        self.roads()
            .map(|(r, _)| r)
            .filter(|r| !r.is_negative() && !r.is_decoration())
            .collect()
    }

    /// Opposite-direction roads in insertion order.
    pub fn negative_roads(&self) -> Vec<RoadId> {
        self.roads()
            .map(|(r, _)| r)
            .filter(|r| r.is_negative() && !r.is_decoration())
            .collect()
    }

    /// Removes a road, and its start node when it starts nothing else (`remove_road`).
    pub fn remove_road(&mut self, road: &RoadId) -> Option<Vec<Lane>> {
        let fi = self.node_pos(&road.from)?;
        let ti = self.graph[fi].1.iter().position(|(t, _)| *t == road.to)?;
        let (_, lanes) = self.graph[fi].1.remove(ti);
        if self.graph[fi].1.is_empty() {
            self.graph.remove(fi);
        }
        Some(lanes)
    }

    /// Removes every road on every simple path from `start` to `goal` (`remove_all_roads`),
    /// removing each path as the breadth-first search yields it, as MetaDrive's generator does.
    pub fn remove_all_roads(&mut self, start: &str, goal: &str) -> Vec<Lane> {
        let mut removed = Vec::new();
        let mut queue: std::collections::VecDeque<(String, Vec<String>)> =
            std::collections::VecDeque::new();
        queue.push_back((start.to_string(), vec![start.to_string()]));
        while let Some((node, path)) = queue.pop_front() {
            let nexts: Vec<String> = self
                .successors(&node)
                .into_iter()
                .filter(|n| !path.iter().any(|p| p == n))
                .map(String::from)
                .collect();
            for next in nexts {
                if next == goal {
                    let mut full = path.clone();
                    full.push(next.clone());
                    for w in full.windows(2) {
                        if let Some(l) = self.remove_road(&RoadId::new(w[0].clone(), w[1].clone()))
                        {
                            removed.extend(l);
                        }
                    }
                } else if self.has_node(&next) {
                    let mut p = path.clone();
                    p.push(next.clone());
                    queue.push_back((next, p));
                }
            }
        }
        removed
    }

    /// The first path found by breadth-first search from `start` to `goal` (fewest roads;
    /// `shortest_path`), as node names including both ends; empty when unreachable.
    pub fn shortest_path(&self, start: &str, goal: &str) -> Vec<String> {
        let mut queue: std::collections::VecDeque<(String, Vec<String>)> =
            std::collections::VecDeque::new();
        queue.push_back((start.to_string(), vec![start.to_string()]));
        while let Some((node, path)) = queue.pop_front() {
            if !self.has_node(&node) {
                return Vec::new();
            }
            for next in self.successors(&node) {
                if path.iter().any(|p| p == next) {
                    continue;
                }
                if next == goal {
                    let mut p = path.clone();
                    p.push(next.to_string());
                    return p;
                } else if self.has_node(next) {
                    let mut p = path.clone();
                    p.push(next.to_string());
                    queue.push_back((next.to_string(), p));
                }
            }
        }
        Vec::new()
    }

    /// Merges a block's network into this one (`NodeRoadNetwork.add`): its start nodes are
    /// appended (replacing equal ones in place) and the decoration road, holding this network's
    /// decoration lanes followed by `other`'s, moves to the end.
    pub fn merge(&mut self, other: &RoadNetwork) {
        let mut dec: Vec<Lane> = self.decoration_lanes().to_vec();
        dec.extend(other.decoration_lanes().iter().cloned());
        for (f, tos) in &other.graph {
            match self.node_pos(f) {
                Some(i) => self.graph[i].1 = tos.clone(),
                None => self.graph.push((f.clone(), tos.clone())),
            }
        }
        if !dec.is_empty() {
            if let Some(i) = self.node_pos(DECORATION_START) {
                self.graph.remove(i);
            }
            self.graph.push((
                DECORATION_START.to_string(),
                vec![(DECORATION_END.to_string(), dec)],
            ));
        }
    }

    /// Removes a block's roads (`NodeRoadNetwork.__isub__`): every start node of `other` except
    /// the decoration ones, and `other`'s decoration lanes.
    pub fn subtract(&mut self, other: &RoadNetwork) {
        for (f, _) in &other.graph {
            if f == DECORATION_START || f == DECORATION_END {
                continue;
            }
            if let Some(i) = self.node_pos(f) {
                self.graph.remove(i);
            }
        }
        let theirs: Vec<Lane> = other.decoration_lanes().to_vec();
        if !theirs.is_empty() {
            if let Some(mine) = self.lanes_mut(&RoadId::new(DECORATION_START, DECORATION_END)) {
                for l in &theirs {
                    if let Some(p) = mine.iter().position(|m| m == l) {
                        mine.remove(p);
                    }
                }
            }
        }
    }

    /// The decoration lanes (empty when there are none).
    pub fn decoration_lanes(&self) -> &[Lane] {
        self.lanes_between(DECORATION_START, DECORATION_END)
            .unwrap_or(&[])
    }

    /// Every lane sorted by [`Lane::distance`] to `p`, ties in MetaDrive's order
    /// (`GraphLookupTable.get(position, return_all=True)`).
    pub fn lanes_by_distance(&self, p: [f64; 2]) -> Vec<(f64, LaneIndex)> {
        let mut roads: Vec<(f64, RoadId, &[Lane])> = Vec::new();
        for (r, lanes) in self.roads() {
            if r.from == DECORATION_START || lanes.is_empty() {
                continue;
            }
            roads.push((lanes[0].distance(p), r, lanes));
        }
        roads.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal));
        let mut out = Vec::new();
        for (d0, r, lanes) in roads {
            for (i, l) in lanes.iter().enumerate() {
                let d = if i == 0 { d0 } else { l.distance(p) };
                out.push((d, r.lane(i)));
            }
        }
        for (i, l) in self.decoration_lanes().iter().enumerate() {
            out.push((
                l.distance(p),
                LaneIndex::new(DECORATION_START, DECORATION_END, i),
            ));
        }
        out.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal));
        out
    }

    /// The closest lane to `p` by [`Lane::distance`] (`get_closest_lane_index`).
    pub fn closest_lane(&self, p: [f64; 2]) -> Option<(LaneIndex, f64)> {
        self.lanes_by_distance(p)
            .into_iter()
            .next()
            .map(|(d, i)| (i, d))
    }
}

/// A route through the network: the node sequence ("checkpoints") from the spawn road's start
/// to the destination node, as MetaDrive's `NodeNetworkNavigation.set_route` computes it.
#[derive(Clone, Debug, PartialEq)]
pub struct Route {
    /// Node names; consecutive pairs are the route's roads.
    pub checkpoints: Vec<String>,
    /// Sum of the lengths of lane 0 of every route road (m), the denominator of route completion.
    pub total_length: f64,
    /// The rightmost lane of the last road (`final_lane`).
    pub final_lane: LaneIndex,
}

impl Route {
    /// Finds the route from the spawn lane's road to `destination` (a node): the breadth-first
    /// shortest path from the spawn road's start node; when it has at most two nodes the route is
    /// the spawn road itself. `None` if a route road is missing.
    pub fn find(network: &RoadNetwork, spawn_lane: &LaneIndex, destination: &str) -> Option<Route> {
        let mut checkpoints = network.shortest_path(&spawn_lane.from, destination);
        if checkpoints.len() <= 2 {
            checkpoints = vec![spawn_lane.from.clone(), spawn_lane.to.clone()];
        }
        let mut total_length = 0.0;
        for w in checkpoints.windows(2) {
            total_length += network.lanes_between(&w[0], &w[1])?.first()?.length();
        }
        let n = checkpoints.len();
        let last = network.lanes_between(&checkpoints[n - 2], &checkpoints[n - 1])?;
        let final_lane = LaneIndex::new(
            checkpoints[n - 2].clone(),
            checkpoints[n - 1].clone(),
            last.len() - 1,
        );
        Some(Route {
            checkpoints,
            total_length,
            final_lane,
        })
    }

    /// The route's roads in order.
    pub fn roads(&self) -> Vec<RoadId> {
        self.checkpoints
            .windows(2)
            .map(|w| RoadId::new(w[0].clone(), w[1].clone()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metadrive::lane::LineType;

    fn lane(x0: f64, x1: f64) -> Lane {
        Lane::straight([x0, 0.0], [x1, 0.0], 3.5, [LineType::Broken; 2])
    }

    #[test]
    fn negative_roads() {
        let r = RoadId::new(">>", ">>>");
        assert_eq!(r.negative(), RoadId::new("->>>", "->>"));
        assert_eq!(r.negative().negative(), r);
        assert!(r.negative().is_negative());
        let r = RoadId::new("1S0_0_", "2C0_0_");
        assert_eq!(r.negative(), RoadId::new("-2C0_0_", "-1S0_0_"));
    }

    #[test]
    fn paths_and_removal() {
        let mut n = RoadNetwork::new();
        n.add_lane("a", "b", lane(0.0, 1.0));
        n.add_lane("b", "c", lane(1.0, 2.0));
        n.add_lane("a", "c", lane(0.0, 2.0));
        n.add_lane("c", "d", lane(2.0, 3.0));
        assert_eq!(n.shortest_path("a", "d"), vec!["a", "c", "d"]);
        assert_eq!(n.shortest_path("a", "zz"), Vec::<String>::new());
        let removed = n.remove_all_roads("a", "c");
        assert_eq!(removed.len(), 3);
        assert!(!n.has_node("a"));
        assert!(n.has_road(&RoadId::new("c", "d")));
    }

    #[test]
    fn merge_keeps_order_and_moves_decoration() {
        let mut g = RoadNetwork::new();
        let mut b1 = RoadNetwork::new();
        b1.add_lane("a", "b", lane(0.0, 1.0));
        b1.add_lane(DECORATION_START, DECORATION_END, lane(5.0, 6.0));
        g.merge(&b1);
        let mut b2 = RoadNetwork::new();
        b2.add_lane("b", "c", lane(1.0, 2.0));
        g.merge(&b2);
        let ids = g.road_ids();
        assert_eq!(
            ids.last(),
            Some(&RoadId::new(DECORATION_START, DECORATION_END))
        );
        assert_eq!(ids[0], RoadId::new("a", "b"));
        g.subtract(&b1);
        assert!(g.decoration_lanes().is_empty());
        assert!(!g.has_node("a"));
        assert_eq!(
            g.closest_lane([1.5, 0.2]).map(|x| x.0),
            Some(LaneIndex::new("b", "c", 0))
        );
    }
}
