//! A privileged rule-based driver for [`MetaDrive`]: it reads the true state (lanes, route,
//! objects, traffic) and drives the route. It serves as an expert for imitation learning and as a
//! check that every scenario is solvable.
//!
//! Each step, [`Planner::act`]:
//! 1. locates the ego on the route: route road `k`, lane slot (0 = leftmost) and `s` along it;
//! 2. projects every obstacle (cones, warning triangles, barriers, broken-down cars, traffic) onto
//!    the route's lanes as longitudinal intervals that would block a car driving at the lane
//!    centre (with a clearance margin); a lane that ends without continuing into the next route
//!    road counts as blocked at its end;
//! 3. chooses the target lane: on the current road, the reachable lane (across broken lines only)
//!    with the longest free distance ahead, with hysteresis; one lane at a time, only when the
//!    neighbour lane has room ahead and behind and the dividing line may be crossed for the
//!    whole manoeuvre;
//! 4. builds the path along the target lane's chain of successor lanes, with a lane change
//!    blended in as a cosine lateral offset over `3 s` of travel (lateral acceleration under
//!    about 2 m/s^2);
//! 5. steers by pure pursuit from the pose predicted 0.25 s ahead (the car's yaw lags), with a
//!    look-ahead growing with speed;
//! 6. sets the speed: the minimum of a curvature limit along the path (lateral acceleration
//!    `max_lat_accel`, reached with a comfortable deceleration) and an IDM-style interaction
//!    term with the nearest blocker on the path; the acceleration becomes throttle or brake by
//!    the vehicle's own engine and brake forces.
//!
//! Frames and signs follow [`super::lane`]: world x/y in metres, headings in radians
//! anticlockwise, lane lateral coordinates positive to the right. Actions: steering in [-1, 1]
//! (positive = left, times the 40 deg maximum wheel angle), throttle in [0, 1], brake as negative
//! throttle.
//!
//! The planner is deterministic: the same environment state gives the same action.

use super::env::{MetaDrive, Scenario};
use super::geometry::{Obstacle, Shape, Vec2};
use super::navigation::LaneTable;
use super::traffic::TrafficState;
use crate::{Action, Env};

/// Duration of one environment step, in seconds.
const DT: f64 = 0.1;
/// A lane's end and a lane's start closer than this are connected (m).
const CONNECT_TOLERANCE: f64 = 0.6;

/// Tuning of the [`Planner`].
#[derive(Clone, Debug, PartialEq)]
pub struct PlannerConfig {
    /// Cruise speed on straight roads (m/s).
    pub cruise_speed: f64,
    /// Largest lateral acceleration planned on arcs (m/s^2).
    pub max_lat_accel: f64,
    /// Deceleration planned when slowing for bends (m/s^2).
    pub comfort_decel: f64,
    /// Largest acceleration requested (m/s^2).
    pub max_accel: f64,
    /// Hardest deceleration requested (m/s^2).
    pub max_decel: f64,
    /// How far ahead lanes are compared (m).
    pub horizon: f64,
    /// Clearance kept between the ego's side and a static object when passing it (m).
    pub static_margin: f64,
    /// Clearance kept between the ego's side and another vehicle when passing it (m).
    pub vehicle_margin: f64,
    /// Standstill gap to the blocker ahead, bumper to nearest point (m).
    pub min_gap: f64,
    /// Time headway to a leader (s).
    pub time_headway: f64,
    /// A lane must be this much freer (m) than the current one to change into it.
    pub change_hysteresis: f64,
    /// Duration of a lane change at the current speed (s); the blend length is
    /// `speed * change_time`, at least `min_change_length`.
    pub change_time: f64,
    /// Shortest lane-change blend (m).
    pub min_change_length: f64,
    /// Pose prediction time compensating the steering lag (s).
    pub lag_compensation: f64,
    /// Natural frequency of the lateral tracking loop (rad/s).
    pub steer_bandwidth: f64,
    /// Damping ratio of the lateral tracking loop.
    pub steer_damping: f64,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        PlannerConfig {
            cruise_speed: 14.0,
            max_lat_accel: 2.5,
            comfort_decel: 2.0,
            max_accel: 2.5,
            max_decel: 8.0,
            horizon: 150.0,
            static_margin: 0.35,
            vehicle_margin: 0.5,
            min_gap: 4.0,
            time_headway: 1.2,
            change_hysteresis: 10.0,
            change_time: 3.0,
            min_change_length: 8.0,
            lag_compensation: 0.1,
            steer_bandwidth: 1.5,
            steer_damping: 0.9,
        }
    }
}

/// What blocks a lane.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlockerKind {
    /// A cone, warning triangle or barrier.
    Static,
    /// A traffic vehicle (parked or driving) or a broken-down car.
    Vehicle,
    /// The lane ends without continuing into the next route road.
    LaneEnd,
    /// A continuous or side line of another lane crosses this one (touching it ends the
    /// episode as out of road).
    Line,
    /// Such a line crosses every lane of the road: the route is cut there, nothing can avoid it
    /// (the planner drives on rather than wait forever).
    LineCut,
}

/// An obstacle's extent along one lane: it would touch a car centred on the lane (plus margin)
/// for `s0 <= s <= s1`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Blocker {
    /// Near end along the lane (m).
    s0: f64,
    /// Far end along the lane (m).
    s1: f64,
    /// Its speed along the lane (m/s; 0 for static objects).
    speed: f64,
    kind: BlockerKind,
    /// Its lateral extent relative to the lane centre (m, positive right), unpadded.
    l0: f64,
    /// See `l0`.
    l1: f64,
}

/// The first blocker found along a chain of lanes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance from the query point to the blocker's near end, along the lanes (m; negative when
    /// the blocker already overlaps the query point; infinite when none within the horizon).
    pub dist: f64,
    /// The blocker's speed along the lane (m/s).
    pub speed: f64,
    /// What it is (`None` when nothing was found).
    pub kind: Option<BlockerKind>,
}

impl Hit {
    const FREE: Hit = Hit {
        dist: f64::INFINITY,
        speed: 0.0,
        kind: None,
    };
}

/// One lane of a route road.
#[derive(Clone, Debug)]
struct RouteLane {
    /// Index into the scenario's [`LaneTable`].
    entry: usize,
    /// Length (m).
    length: f64,
    /// Slots of the next route road's lanes whose start meets this lane's end.
    succ: Vec<usize>,
    /// Whether the line to the left neighbour (slot - 1) may be crossed.
    left_ok: bool,
    /// Whether the line to the right neighbour (slot + 1) may be crossed.
    right_ok: bool,
}

/// The route as a chain of roads with their lanes' connections.
#[derive(Clone, Debug)]
struct RouteGraph {
    seed: u64,
    /// Table road index of each route road.
    roads: Vec<usize>,
    /// Lanes of each route road, by slot.
    lanes: Vec<Vec<RouteLane>>,
    /// Static blockers (objects and broken-down cars) per route road and slot, sorted by `s0`.
    statics: Vec<Vec<Vec<Blocker>>>,
}

impl RouteGraph {
    fn new(
        scen: &Scenario,
        route_roads: &[usize],
        statics: &[Obstacle],
        broken: &[Obstacle],
        cfg: &PlannerConfig,
        half_width: f64,
    ) -> RouteGraph {
        let t = &scen.table;
        let mut lanes: Vec<Vec<RouteLane>> = Vec::with_capacity(route_roads.len());
        for &r in route_roads {
            let range = t.road_lanes(r);
            let n = range.len();
            let road_lanes = range
                .clone()
                .enumerate()
                .map(|(slot, e)| {
                    let lane = &t.lanes[e].lane;
                    let left_ok = slot > 0 && {
                        let other = &t.lanes[range.start + slot - 1].lane;
                        !lane.line_types[0].is_prohibited() && !other.line_types[1].is_prohibited()
                    };
                    let right_ok = slot + 1 < n && {
                        let other = &t.lanes[range.start + slot + 1].lane;
                        !lane.line_types[1].is_prohibited() && !other.line_types[0].is_prohibited()
                    };
                    RouteLane {
                        entry: e,
                        length: lane.length(),
                        succ: Vec::new(),
                        left_ok,
                        right_ok,
                    }
                })
                .collect();
            lanes.push(road_lanes);
        }
        for k in 0..route_roads.len().saturating_sub(1) {
            let next: Vec<[f64; 2]> = lanes[k + 1]
                .iter()
                .map(|l| t.lanes[l.entry].lane.start())
                .collect();
            for l in lanes[k].iter_mut() {
                let end = t.lanes[l.entry].lane.end();
                l.succ = next
                    .iter()
                    .enumerate()
                    .filter(|(_, p)| (p[0] - end[0]).hypot(p[1] - end[1]) < CONNECT_TOLERANCE)
                    .map(|(j, _)| j)
                    .collect();
            }
        }
        let mut g = RouteGraph {
            seed: scen.seed,
            roads: route_roads.to_vec(),
            statics: Vec::new(),
            lanes,
        };
        let mut st: Vec<Vec<Vec<Blocker>>> = g
            .lanes
            .iter()
            .map(|ls| vec![Vec::new(); ls.len()])
            .collect();
        for o in statics {
            g.project(
                t,
                &o.shape,
                0.0,
                BlockerKind::Static,
                half_width + cfg.static_margin,
                0,
                &mut st,
            );
        }
        for o in broken {
            g.project(
                t,
                &o.shape,
                0.0,
                BlockerKind::Vehicle,
                half_width + cfg.vehicle_margin,
                0,
                &mut st,
            );
        }
        g.add_line_blockers(t, half_width, &mut st);
        for road in st.iter_mut() {
            for l in road.iter_mut() {
                l.sort_by(|a, b| a.s0.total_cmp(&b.s0));
            }
        }
        g.statics = st;
        g
    }

    /// Marks where a car centred on a route lane (footprint grown by `LINE_MARGIN` on each side)
    /// would touch a continuous or side line: lines of other lanes that cross the route's lanes
    /// (MetaDrive's out-ramps off roads not heading along +x have such a deceleration lane, built
    /// along +x by upstream's `create_extension`, whose continuous line runs across the road).
    /// Where no path across the road's parallel lanes avoids the lines (a flood fill over lane
    /// centres and the half-way positions between neighbours that may be crossed), the road is
    /// cut and its line blockers are [`BlockerKind::LineCut`].
    fn add_line_blockers(&self, t: &LaneTable, half_width: f64, out: &mut [Vec<Vec<Blocker>>]) {
        const LINE_MARGIN: f64 = 0.2;
        const STEP: f64 = 0.5;
        let length = 4.515 + 2.0 * LINE_MARGIN;
        let width = 2.0 * (half_width + LINE_MARGIN);
        for (k, road) in self.lanes.iter().enumerate() {
            let lane0 = &t.lanes[road[0].entry].lane;
            let len0 = road[0].length;
            let w = lane0.width;
            // Slots parallel to lane 0 (lateral offset slot * width at both ends).
            let parallel: Vec<bool> = road
                .iter()
                .enumerate()
                .map(|(i, l)| {
                    let lane = &t.lanes[l.entry].lane;
                    let a = lane0.local_coordinates(lane.start());
                    let b = lane0.local_coordinates(lane.end());
                    (a.1 - i as f64 * w).abs() < 0.3
                        && (b.1 - i as f64 * w).abs() < 0.3
                        && (l.length - len0).abs() < 0.05 * len0 + 1.0
                })
                .collect();
            let n_bins = (len0 / STEP).ceil() as usize + 1;
            // Free cells: lateral position j / 2 lane widths from lane 0, along lane 0.
            let n_lat = 2 * road.len() - 1;
            let mut free = vec![vec![true; n_bins]; n_lat];
            let mut any_blocked = false;
            for (j, col) in free.iter_mut().enumerate() {
                let (a, b) = (j / 2, j.div_ceil(2));
                if !parallel[a] || !parallel[b] || (a != b && !road[a].right_ok) {
                    col.iter_mut().for_each(|c| *c = false);
                    continue;
                }
                for (i, cell) in col.iter_mut().enumerate() {
                    let s = (i as f64 * STEP).min(len0);
                    let c = lane0.position(s, j as f64 * w / 2.0);
                    let bx = super::geometry::OrientedBox::new(
                        Vec2::from(c),
                        lane0.heading_at(s),
                        length,
                        width,
                    );
                    if t.touches_prohibited_line(&bx) {
                        *cell = false;
                        any_blocked = true;
                    }
                }
            }
            // Per-slot blockers from the lane-centre cells (the slot's own lane, if not parallel).
            let mut spans_of = |slot: usize| -> Vec<(f64, f64)> {
                let l = &road[slot];
                let lane = &t.lanes[l.entry].lane;
                let mut spans: Vec<(f64, f64)> = Vec::new();
                let n = (l.length / STEP).ceil() as usize;
                for i in 0..=n {
                    let s = (i as f64 * STEP).min(l.length);
                    let blocked = if parallel[slot] {
                        !free[2 * slot][i.min(n_bins - 1)]
                    } else {
                        let c = lane.position(s, 0.0);
                        let bx = super::geometry::OrientedBox::new(
                            Vec2::from(c),
                            lane.heading_at(s),
                            length,
                            width,
                        );
                        t.touches_prohibited_line(&bx)
                    };
                    if blocked {
                        match spans.last_mut() {
                            Some(last) if s - last.1 <= STEP + 1e-9 => last.1 = s,
                            _ => spans.push((s, s)),
                        }
                    }
                }
                spans
            };
            let per_slot: Vec<Vec<(f64, f64)>> = (0..road.len()).map(&mut spans_of).collect();
            let cut = any_blocked && !crosses(&free);
            for (slot, spans) in per_slot.iter().enumerate() {
                for &(s0, s1) in spans {
                    let kind = if cut {
                        BlockerKind::LineCut
                    } else {
                        BlockerKind::Line
                    };
                    out[k][slot].push(Blocker {
                        s0: s0 - 0.5 * length,
                        s1: s1 + 0.5 * length,
                        speed: 0.0,
                        kind,
                        l0: -0.5 * width,
                        l1: 0.5 * width,
                    });
                }
            }
        }
    }

    /// Adds the blocker intervals of `shape` (moving at `velocity_along` along each lane, see
    /// [`project_shape`]) to the lanes of route roads `k_from..` that it would touch.
    #[allow(clippy::too_many_arguments)]
    fn project(
        &self,
        t: &LaneTable,
        shape: &Shape,
        speed: f64,
        kind: BlockerKind,
        reach: f64,
        k_from: usize,
        out: &mut [Vec<Vec<Blocker>>],
    ) {
        let c: [f64; 2] = shape.center().into();
        let rad = shape.bounding_radius();
        for (k, road) in self.lanes.iter().enumerate().skip(k_from) {
            for (slot, l) in road.iter().enumerate() {
                let e = &t.lanes[l.entry];
                if !e.in_bounds(c, rad) {
                    continue;
                }
                if let Some((s0, s1, l0, l1)) = project_shape(&e.lane, shape, reach) {
                    out[k][slot].push(Blocker {
                        s0,
                        s1,
                        speed,
                        kind,
                        l0,
                        l1,
                    });
                }
            }
        }
    }

    fn lane_count(&self, k: usize) -> usize {
        self.lanes[k].len()
    }
}

/// Whether free cells `free[lateral][s]` connect the first column (`s = 0`) to the last, moving
/// along `s` and sideways one lateral step at a time.
fn crosses(free: &[Vec<bool>]) -> bool {
    let n_lat = free.len();
    let n = free.first().map_or(0, |c| c.len());
    if n == 0 {
        return true;
    }
    let mut seen = vec![vec![false; n]; n_lat];
    let mut stack: Vec<(usize, usize)> =
        (0..n_lat).filter(|&j| free[j][0]).map(|j| (j, 0)).collect();
    for &(j, i) in &stack {
        seen[j][i] = true;
    }
    while let Some((j, i)) = stack.pop() {
        if i + 1 == n {
            return true;
        }
        let mut nb = vec![(j, i + 1)];
        if i > 0 {
            nb.push((j, i - 1));
        }
        if j > 0 {
            nb.push((j - 1, i));
        }
        if j + 1 < n_lat {
            nb.push((j + 1, i));
        }
        for (a, b) in nb {
            if free[a][b] && !seen[a][b] {
                seen[a][b] = true;
                stack.push((a, b));
            }
        }
    }
    false
}

/// The interval `[s0, s1]` along `lane` over which `shape` comes within `reach` of the lane's
/// centre line, if it does anywhere on the lane (with 10 m of slack beyond either end).
fn project_shape(
    lane: &super::lane::Lane,
    shape: &Shape,
    reach: f64,
) -> Option<(f64, f64, f64, f64)> {
    let (mut s0, mut s1, mut l0, mut l1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    match shape {
        Shape::Box(b) => {
            for p in b.corners() {
                let (s, l) = lane.local_coordinates(p.into());
                s0 = s0.min(s);
                s1 = s1.max(s);
                l0 = l0.min(l);
                l1 = l1.max(l);
            }
        }
        Shape::Circle(c) => {
            let (s, l) = lane.local_coordinates(c.center.into());
            s0 = s - c.radius;
            s1 = s + c.radius;
            l0 = l - c.radius;
            l1 = l + c.radius;
        }
    }
    let len = lane.length();
    if s1 < -10.0 || s0 > len + 10.0 || s1 - s0 > 20.0 {
        return None;
    }
    (l1 > -reach && l0 < reach).then_some((s0, s1, l0, l1))
}

/// The ego's place on the route.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Place {
    /// Route road.
    k: usize,
    /// Lane slot on it.
    slot: usize,
    /// Longitudinal coordinate on that lane (m).
    s: f64,
    /// Lateral coordinate (m, positive right).
    lat: f64,
}

/// A lane change in progress: the lateral offset (relative to the target lane) blends from
/// `offset` to 0 between odometer readings `start` and `start + length`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Blend {
    start: f64,
    length: f64,
    offset: f64,
}

impl Blend {
    /// The planned lateral offset at odometer reading `odo` (m).
    fn offset_at(&self, odo: f64) -> f64 {
        let u = ((odo - self.start) / self.length).clamp(0.0, 1.0);
        self.offset * 0.5 * (1.0 + (std::f64::consts::PI * u).cos())
    }
}

/// One point of the planned path.
#[derive(Clone, Copy, Debug, PartialEq)]
struct PathPoint {
    /// World position (m).
    p: [f64; 2],
    /// Distance from the ego's projection along the path (m).
    d: f64,
    /// Curvature magnitude of the lane there (1/m).
    kappa: f64,
    /// Heading of the path there (rad), from the neighbouring points.
    heading: f64,
    /// Signed curvature of the path there (1/m, positive turning left), from the points.
    curvature: f64,
}

/// What the planner decided at the last step (for diagnostics).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Decision {
    /// Route road index, lane slot and `s` of the ego.
    pub place: Option<(usize, usize, f64, f64)>,
    /// Target lane slot on the ego's route road.
    pub target_slot: Option<usize>,
    /// Nearest blocker on the path.
    pub leader: Option<Hit>,
    /// Speed the curvature limit allows now (m/s).
    pub curve_speed: f64,
    /// Acceleration requested (m/s^2).
    pub accel: f64,
    /// The action.
    pub action: [f32; 2],
}

/// The privileged planner; see the module documentation.
#[derive(Clone, Debug)]
pub struct Planner {
    cfg: PlannerConfig,
    graph: Option<RouteGraph>,
    /// Target lane: route road and slot.
    target: Option<(usize, usize)>,
    blend: Option<Blend>,
    /// Distance driven this episode (m).
    odo: f64,
    /// Steps since the last lane change began.
    since_change: usize,
    /// Last step seen (to detect resets).
    last_step: usize,
    /// Last ego route road (localisation never goes back).
    last_k: usize,
    /// Dynamic blockers, per route road and slot (reused buffers).
    dynamic: Vec<Vec<Vec<Blocker>>>,
    decision: Decision,
}

impl Default for Planner {
    fn default() -> Self {
        Planner::new(PlannerConfig::default())
    }
}

/// Summary of one episode driven by the planner.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpisodeReport {
    /// Scenario seed.
    pub seed: u64,
    /// Steps taken.
    pub steps: usize,
    /// Sum of rewards.
    pub ret: f64,
    /// Sum of costs.
    pub cost: f64,
    /// Whether it ended at the destination.
    pub success: bool,
    /// Whether it ended out of road.
    pub out_of_road: bool,
    /// Steps with a vehicle contact (any vehicle the environment counts).
    pub crash_vehicle_steps: usize,
    /// Of those, steps where the only vehicle touched is one traffic had removed (it left every
    /// lane; the environment still counts its body).
    pub crash_removed_steps: usize,
    /// Steps with a static-object contact.
    pub crash_object_steps: usize,
    /// Final route completion.
    pub route_completion: f64,
    /// Whether a continuous line cuts across the whole route (see [`Planner::route_cuts`]): no
    /// car can finish such a scenario.
    pub route_cut: bool,
    /// Ego positions (m), one per step including the start, when recorded.
    pub trajectory: Vec<[f64; 2]>,
}

impl Planner {
    /// A planner with `cfg`.
    pub fn new(cfg: PlannerConfig) -> Planner {
        Planner {
            cfg,
            graph: None,
            target: None,
            blend: None,
            odo: 0.0,
            since_change: usize::MAX / 2,
            last_step: 0,
            last_k: 0,
            dynamic: Vec::new(),
            decision: Decision::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PlannerConfig {
        &self.cfg
    }

    /// Forgets the episode (call after `env.reset`; [`Planner::act`] also detects a new episode
    /// by the environment's step counter or scenario).
    pub fn reset(&mut self) {
        self.target = None;
        self.blend = None;
        self.odo = 0.0;
        self.since_change = usize::MAX / 2;
        self.last_step = 0;
        self.last_k = 0;
        self.decision = Decision::default();
    }

    /// Where continuous or side lines cut across every lane of a route road in the current
    /// episode's scenario (known after the first [`Planner::act`]): route road index and the
    /// stretch `[s0, s1]` (m along its lanes) that no car can pass without ending out of road.
    pub fn route_cuts(&self) -> Vec<(usize, f64, f64)> {
        let Some(g) = &self.graph else {
            return Vec::new();
        };
        let mut out = Vec::new();
        for (k, road) in g.statics.iter().enumerate() {
            if let Some(first) = road.first() {
                for b in first.iter().filter(|b| b.kind == BlockerKind::LineCut) {
                    out.push((k, b.s0, b.s1));
                }
            }
        }
        out
    }

    /// What the planner decided at the last step.
    pub fn decision(&self) -> &Decision {
        &self.decision
    }

    /// The action `[steering, throttle]` for the environment's current state; `[0, -1]` (brake)
    /// before the first reset.
    pub fn act(&mut self, env: &MetaDrive) -> [f32; 2] {
        let (Some(scen), Some(nav)) = (env.scenario(), env.navigation()) else {
            return [0.0, -1.0];
        };
        let step = env.elapsed_steps();
        if step == 0 || step < self.last_step {
            self.reset();
        }
        self.last_step = step;
        if self
            .graph
            .as_ref()
            .is_none_or(|g| g.seed != scen.seed || g.roads != nav.route_roads())
        {
            let hw = env.ego().params().width / 2.0;
            self.graph = Some(RouteGraph::new(
                scen,
                nav.route_roads(),
                env.static_objects(),
                env.broken_down_vehicles(),
                &self.cfg,
                hw,
            ));
            self.reset();
        }
        let Some(graph) = self.graph.take() else {
            return [0.0, -1.0];
        };
        let a = self.act_on(env, scen, &graph);
        self.graph = Some(graph);
        self.decision.action = a;
        a
    }

    fn act_on(&mut self, env: &MetaDrive, scen: &Scenario, g: &RouteGraph) -> [f32; 2] {
        let t = &scen.table;
        let st = env.ego().state().clone();
        let params = env.ego().params().clone();
        let v = st.speed();
        if self.last_step > 0 {
            self.odo += v * DT;
        }
        self.since_change = self.since_change.saturating_add(1);
        let nav = env.navigation().expect("navigation after reset");
        let Some(place) = self.locate(t, g, nav.current_road(), st.position) else {
            // Off the route entirely: brake.
            return [0.0, -1.0];
        };
        self.last_k = place.k;
        self.project_traffic(env, t, g, place.k);

        // Target lane bookkeeping: follow it across road boundaries.
        let mut target = match self.target {
            Some((k, slot)) if k == place.k => slot,
            Some((k, slot)) if k < place.k => {
                let mut s = slot;
                let mut ok = true;
                for kk in k..place.k {
                    match self.best_successor(g, kk, s) {
                        Some(n) => s = n,
                        None => {
                            ok = false;
                            break;
                        }
                    }
                }
                if ok {
                    s
                } else {
                    place.slot
                }
            }
            _ => place.slot,
        };
        let hl = params.length / 2.0;
        let hw = params.width / 2.0;
        let w = t.lanes[g.lanes[place.k][target].entry].lane.width;
        // Where the ego is relative to the target lane.
        let (mut s_t, lat_t) = t.lanes[g.lanes[place.k][target].entry]
            .lane
            .local_coordinates(st.position);
        let changing =
            self.blend.is_some_and(|b| self.odo < b.start + b.length) || lat_t.abs() > 0.6 * w;
        if !changing && self.since_change > 20 {
            if let Some(n) = self.choose_lane(g, t, place.k, target, s_t, v, hl) {
                let lane = &t.lanes[g.lanes[place.k][n].entry].lane;
                let (s_n, lat_n) = lane.local_coordinates(st.position);
                let length = (v * self.cfg.change_time).max(self.cfg.min_change_length);
                self.blend = Some(Blend {
                    start: self.odo,
                    length,
                    offset: lat_n,
                });
                self.since_change = 0;
                target = n;
                s_t = s_n;
            }
        }
        self.target = Some((place.k, target));
        let blend = self.blend.filter(|b| self.odo < b.start + b.length);

        // The path along the target chain.
        let d_max = (v * v / (2.0 * self.cfg.comfort_decel) + 40.0).max(60.0);
        let path = self.build_path(g, t, place.k, target, s_t, blend, d_max);

        // Steering: curvature feedforward plus heading and lateral feedback, from the pose
        // predicted `lag_compensation` seconds ahead (the yaw rate lags the wheel angle).
        let steer = self.steer(&path, &st, &params);

        // Speed: curvature limit along the path.
        let reaction = v * 0.3;
        let mut v_curve = self.cfg.cruise_speed;
        for p in &path {
            if p.kappa > 1e-6 {
                let vl = (self.cfg.max_lat_accel / p.kappa).sqrt();
                let d = (p.d - reaction).max(0.0);
                v_curve = v_curve.min((vl * vl + 2.0 * self.cfg.comfort_decel * d).sqrt());
            }
        }
        // Final stretch: nothing to slow for (arrival is checked every step).
        let a_free = (1.0 * (v_curve - v)).clamp(-self.cfg.max_decel, self.cfg.max_accel);
        // Interaction with the nearest blocker on the target chain (and on the lane being left
        // while the change is not done).
        let mut leader = self.scan(g, place.k, target, s_t, self.cfg.horizon);
        if place.slot != target {
            // The lane being left: its blockers count where the planned path still overlaps them.
            let own = self.own_lane_leader(g, t, place, target, blend, hw);
            if own.dist < leader.dist {
                leader = own;
            }
        }
        let yield_hit = self.yield_leader(env, t, &path, v, hl, hw);
        if yield_hit.dist < leader.dist {
            leader = yield_hit;
        }
        let mut a_int = f64::INFINITY;
        if leader.kind.is_some() && leader.kind != Some(BlockerKind::LineCut) {
            let gap = leader.dist - hl;
            let vl = leader.speed.max(0.0);
            let b = self.cfg.comfort_decel;
            let s_star = self.cfg.min_gap
                + (v * self.cfg.time_headway
                    + v * (v - vl) / (2.0 * (self.cfg.max_accel * b).sqrt()))
                .max(0.0);
            a_int = if gap <= 0.5 {
                -self.cfg.max_decel
            } else {
                self.cfg.max_accel * (1.0 - (s_star / gap).powi(2))
            };
        }
        let a = a_free
            .min(a_int)
            .clamp(-self.cfg.max_decel, self.cfg.max_accel);
        let throttle = accel_to_throttle(a, v, &params);
        self.decision.place = Some((place.k, place.slot, place.s, place.lat));
        self.decision.target_slot = Some(target);
        self.decision.leader = leader.kind.map(|_| leader);
        self.decision.curve_speed = v_curve;
        self.decision.accel = a;
        [steer as f32, throttle as f32]
    }

    /// The ego's route road, lane and lane coordinates: the lane of route road `k` (from the
    /// navigation's road, never behind the last one found) nearest laterally, moving on to the
    /// next route road once past the lane's end.
    fn locate(&self, t: &LaneTable, g: &RouteGraph, nav_road: usize, p: [f64; 2]) -> Option<Place> {
        let nk = g
            .roads
            .iter()
            .enumerate()
            .skip(self.last_k)
            .find(|(_, &r)| r == nav_road)
            .map(|(k, _)| k);
        let mut k = nk.unwrap_or(self.last_k).max(self.last_k);
        loop {
            let best = g.lanes[k]
                .iter()
                .enumerate()
                .map(|(slot, l)| {
                    let (s, lat) = t.lanes[l.entry].lane.local_coordinates(p);
                    Place { k, slot, s, lat }
                })
                .min_by(|a, b| a.lat.abs().total_cmp(&b.lat.abs()))?;
            let len = g.lanes[k][best.slot].length;
            if best.s > len && k + 1 < g.roads.len() {
                k += 1;
                continue;
            }
            return Some(best);
        }
    }

    /// Projects traffic vehicles onto the lanes of route roads `k..` (moving vehicles also at
    /// where they will be within 1.5 s when they cross the lane rather than follow it).
    fn project_traffic(&mut self, env: &MetaDrive, t: &LaneTable, g: &RouteGraph, k: usize) {
        if self.dynamic.len() != g.lanes.len()
            || self
                .dynamic
                .iter()
                .zip(&g.lanes)
                .any(|(a, b)| a.len() != b.len())
        {
            self.dynamic = g
                .lanes
                .iter()
                .map(|ls| vec![Vec::new(); ls.len()])
                .collect();
        }
        for road in self.dynamic.iter_mut() {
            for l in road.iter_mut() {
                l.clear();
            }
        }
        let reach = env.ego().params().width / 2.0 + self.cfg.vehicle_margin;
        let ego_p = env.ego().state().position;
        for tv in env.traffic().vehicles() {
            if tv.state == TrafficState::Removed {
                continue;
            }
            let fp = tv.footprint();
            let c: [f64; 2] = fp.center.into();
            if (c[0] - ego_p[0]).hypot(c[1] - ego_p[1]) > self.cfg.horizon + 20.0 {
                continue;
            }
            let vel = tv.vehicle.state().velocity;
            let speed = vel[0].hypot(vel[1]);
            let k_from = k.saturating_sub(1);
            for kk in k_from..g.lanes.len() {
                for (slot, l) in g.lanes[kk].iter().enumerate() {
                    let e = &t.lanes[l.entry];
                    if !e.in_bounds(c, fp.bounding_radius() + speed * 1.5) {
                        continue;
                    }
                    let (s, _) = e.lane.local_coordinates(c);
                    let dir = e.lane.direction_at(s.clamp(0.0, l.length));
                    let along = vel[0] * dir[0] + vel[1] * dir[1];
                    let hit = project_shape(&e.lane, &Shape::Box(fp), reach);
                    if let Some((s0, s1, l0, l1)) = hit {
                        self.dynamic[kk][slot].push(Blocker {
                            s0,
                            s1,
                            speed: along,
                            kind: BlockerKind::Vehicle,
                            l0,
                            l1,
                        });
                    }
                }
            }
        }
    }

    /// Yielding to traffic that crosses or merges into the path: each driving vehicle is moved
    /// along its lane for `CONFLICT_HORIZON` seconds; where its footprint meets the ego's
    /// footprint placed on the path (headings more than 30 deg apart), the time window it
    /// occupies that stretch is compared with when the ego, accelerating from its speed to the
    /// cruise speed, would be there. On overlap (with a second of margin each side) the ego
    /// yields: the start of the stretch becomes a stationary blocker, unless it is too close to
    /// stop before (then it goes on).
    fn yield_leader(
        &self,
        env: &MetaDrive,
        t: &LaneTable,
        path: &[PathPoint],
        v: f64,
        hl: f64,
        hw: f64,
    ) -> Hit {
        const CONFLICT_HORIZON: f64 = 4.0;
        const DT_PRED: f64 = 0.25;
        let mut best = Hit::FREE;
        if path.len() < 2 {
            return best;
        }
        let ego_p = env.ego().state().position;
        let margin = self.cfg.vehicle_margin;
        let d_reach = path.last().map_or(0.0, |p| p.d);
        // Time for the ego to reach path distance d from its speed, accelerating to cruise.
        let a = self.cfg.max_accel;
        let vc = self.cfg.cruise_speed.max(v);
        let time_to = |d: f64| -> f64 {
            let d = d.max(0.0);
            let d_acc = (vc * vc - v * v) / (2.0 * a);
            if d <= d_acc {
                ((v * v + 2.0 * a * d).sqrt() - v) / a
            } else {
                (vc - v) / a + (d - d_acc) / vc
            }
        };
        for tv in env.traffic().vehicles() {
            if tv.state != TrafficState::Driving {
                continue;
            }
            let st = tv.vehicle.state();
            let speed = st.speed();
            let c = st.position;
            if speed < 0.5
                || (c[0] - ego_p[0]).hypot(c[1] - ego_p[1])
                    > d_reach + speed * CONFLICT_HORIZON + 10.0
            {
                continue;
            }
            let fp = tv.footprint();
            let own = t
                .lane_index(tv.lane(env.traffic().graph()))
                .map(|i| &t.lanes[i].lane);
            let (s_v, lat_v) = own.map_or((0.0, 0.0), |l| l.local_coordinates(c));
            let reach = fp.bounding_radius() + 0.5 * (4.515f64).hypot(1.852) + margin;
            // Conflict stretch on the path and the vehicle's time window there.
            let (mut d_in, mut d_out, mut t_first, mut t_last) = (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            );
            let steps = (CONFLICT_HORIZON / DT_PRED) as usize;
            for i in 0..=steps {
                let tau = i as f64 * DT_PRED;
                let mut b = fp;
                match own {
                    Some(lane) => {
                        let s2 = s_v + speed * tau;
                        let len = lane.length();
                        if s2 <= len {
                            b.center = Vec2::from(lane.position(s2, lat_v));
                            b.heading = lane.heading_at(s2);
                        } else {
                            let e = lane.position(len, lat_v);
                            let h = lane.heading_at(len);
                            b.center =
                                Vec2::new(e[0] + (s2 - len) * h.cos(), e[1] + (s2 - len) * h.sin());
                            b.heading = h;
                        }
                    }
                    None => {
                        b.center =
                            Vec2::new(c[0] + st.velocity[0] * tau, c[1] + st.velocity[1] * tau);
                    }
                }
                for p in path {
                    let dx = p.p[0] - b.center.x;
                    let dy = p.p[1] - b.center.y;
                    if dx * dx + dy * dy > reach * reach {
                        continue;
                    }
                    // Only crossing or merging traffic: followers and leaders are the IDM's.
                    if wrap(b.heading - p.heading).abs() < 0.5 {
                        continue;
                    }
                    let eb = super::geometry::OrientedBox::new(
                        Vec2::from(p.p),
                        p.heading,
                        2.0 * hl + 2.0 * margin,
                        2.0 * hw + 2.0 * margin,
                    );
                    if eb.overlaps_box(&b) {
                        d_in = d_in.min(p.d);
                        d_out = d_out.max(p.d);
                        t_first = t_first.min(tau);
                        t_last = t_last.max(tau);
                    }
                }
            }
            if !d_in.is_finite() {
                continue;
            }
            // When would the ego occupy the stretch?
            let t_in = time_to(d_in - hl);
            let t_out = time_to(d_out + hl);
            let clear_before = t_out + 1.0 < t_first;
            let arrives_after = t_in > t_last + 1.0 && t_last < CONFLICT_HORIZON - DT_PRED;
            if clear_before || arrives_after {
                continue;
            }
            // Can the ego stop before the stretch?
            let stop = v * v / (2.0 * 0.6 * self.cfg.max_decel) + v * 0.2;
            if d_in - hl < stop + 0.5 {
                continue;
            }
            let dist = d_in + hl - self.cfg.min_gap + 1.0;
            if dist < best.dist {
                best = Hit {
                    dist,
                    speed: 0.0,
                    kind: Some(BlockerKind::Vehicle),
                };
            }
        }
        best
    }

    /// The first blocker of the ego's own lane (`place.slot`, road `place.k`, while changing into
    /// `target`) that the planned path (lateral offset `blend`) would still touch.
    fn own_lane_leader(
        &self,
        g: &RouteGraph,
        t: &LaneTable,
        place: Place,
        target: usize,
        blend: Option<Blend>,
        hw: f64,
    ) -> Hit {
        let w = t.lanes[g.lanes[place.k][place.slot].entry].lane.width;
        // Own lane centre in target-lane lateral coordinates (slots grow to the right).
        let c_own = (place.slot as f64 - target as f64) * w;
        let mut best = Hit::FREE;
        for (list, is_static) in [
            (&g.statics[place.k][place.slot], true),
            (&self.dynamic[place.k][place.slot], false),
        ] {
            for b in list.iter() {
                let d = b.s0 - place.s;
                if b.s0 < place.s - 1.0 || d >= best.dist {
                    continue;
                }
                let o = blend.map_or(0.0, |bl| bl.offset_at(self.odo + d.max(0.0)));
                let centre = o - c_own;
                let m = hw
                    + if is_static {
                        self.cfg.static_margin
                    } else {
                        self.cfg.vehicle_margin
                    };
                if b.l1 > centre - m && b.l0 < centre + m {
                    best = Hit {
                        dist: d,
                        speed: if is_static { 0.0 } else { b.speed },
                        kind: Some(b.kind),
                    };
                }
            }
        }
        best
    }

    /// The first blocker along the chain from `(k, slot, s)`, searching `budget` metres. At a
    /// lane end the best successor (longest free distance) is followed.
    fn scan(&self, g: &RouteGraph, k: usize, slot: usize, s: f64, budget: f64) -> Hit {
        self.scan_depth(g, k, slot, s, budget, 0)
    }

    fn scan_depth(
        &self,
        g: &RouteGraph,
        k: usize,
        slot: usize,
        s: f64,
        budget: f64,
        depth: usize,
    ) -> Hit {
        let mut best = Hit::FREE;
        // Blockers whose near end is behind the query point by more than this are passed.
        let tail = 1.0;
        let lists = [&g.statics[k][slot], &self.dynamic[k][slot]];
        for list in lists {
            for b in list.iter() {
                if b.s0 >= s - tail && b.s0 - s < best.dist {
                    best = Hit {
                        dist: b.s0 - s,
                        speed: if b.kind == BlockerKind::Static {
                            0.0
                        } else {
                            b.speed
                        },
                        kind: Some(b.kind),
                    };
                }
            }
        }
        let l = &g.lanes[k][slot];
        let remaining = l.length - s;
        if best.kind.is_some() && best.dist <= remaining {
            return best;
        }
        if remaining > budget || depth > 40 {
            return best;
        }
        if k + 1 >= g.lanes.len() {
            return best; // the destination road: free beyond its end
        }
        if l.succ.is_empty() {
            let end = Hit {
                dist: remaining,
                speed: 0.0,
                kind: Some(BlockerKind::LaneEnd),
            };
            return if end.dist < best.dist { end } else { best };
        }
        let mut next = Hit {
            dist: f64::NEG_INFINITY,
            speed: 0.0,
            kind: None,
        };
        for &j in &l.succ {
            let h = self.scan_depth(g, k + 1, j, s - l.length, budget, depth + 1);
            if h.dist > next.dist {
                next = h;
            }
        }
        if next.dist < best.dist {
            next
        } else {
            best
        }
    }

    /// The successor of lane `(k, slot)` with the longest free distance (ties: the first).
    fn best_successor(&self, g: &RouteGraph, k: usize, slot: usize) -> Option<usize> {
        let l = &g.lanes[k][slot];
        let mut best: Option<(usize, f64)> = None;
        for &j in &l.succ {
            let h = self.scan(g, k + 1, j, 0.0, self.cfg.horizon);
            if best.is_none_or(|(_, d)| h.dist > d) {
                best = Some((j, h.dist));
            }
        }
        best.map(|b| b.0)
    }

    /// How good lane `slot` of road `k` is from `s`: the free distance ahead, lengthened by what
    /// a moving leader covers in a while, capped at the horizon.
    fn lane_score(&self, g: &RouteGraph, k: usize, slot: usize, s: f64) -> f64 {
        let h = self.scan(g, k, slot, s, self.cfg.horizon);
        let extra = if h.kind == Some(BlockerKind::Vehicle) {
            6.0 * h.speed.max(0.0)
        } else {
            0.0
        };
        (h.dist + extra).min(self.cfg.horizon)
    }

    /// The neighbour lane to change into now, if any: towards the best-scoring reachable lane,
    /// when it is freer by the hysteresis, the line may be crossed for the whole manoeuvre, and
    /// the neighbour has room ahead and behind.
    #[allow(clippy::too_many_arguments)]
    fn choose_lane(
        &self,
        g: &RouteGraph,
        t: &LaneTable,
        k: usize,
        cur: usize,
        s: f64,
        v: f64,
        hl: f64,
    ) -> Option<usize> {
        let n = g.lane_count(k);
        let cur_score = self.lane_score(g, k, cur, s);
        let length = (v * self.cfg.change_time).max(self.cfg.min_change_length);
        let mut best: Option<(usize, f64)> = None;
        // Reachable lanes: walk left and right across crossable lines.
        for dir in [-1i64, 1] {
            let mut slot = cur as i64;
            loop {
                let l = &g.lanes[k][slot as usize];
                let ok = if dir < 0 { l.left_ok } else { l.right_ok };
                let nxt = slot + dir;
                if !ok || nxt < 0 || nxt >= n as i64 {
                    break;
                }
                slot = nxt;
                let sc = self.lane_score(g, k, slot as usize, s)
                    - 3.0 * (slot - cur as i64).abs() as f64;
                if best.is_none_or(|(_, b)| sc > b) {
                    best = Some((slot as usize, sc));
                }
            }
        }
        let (goal, score) = best?;
        if score < cur_score + self.cfg.change_hysteresis {
            return None;
        }
        let nb = if goal > cur { cur + 1 } else { cur - 1 };
        // The neighbour must be free for the manoeuvre (and beyond by a margin).
        if self.lane_score(g, k, nb, s) < length + 15.0 {
            return None;
        }
        // The crossing happens around half the blend; the line must be crossable until then.
        if !self.line_crossable(g, k, cur, nb, s, 0.8 * length) {
            return None;
        }
        // The neighbour must really lie beside the current lane here (MetaDrive's out-ramp
        // deceleration lane can run diagonally across its road).
        let w = t.lanes[g.lanes[k][cur].entry].lane.width;
        let here = t.lanes[g.lanes[k][cur].entry]
            .lane
            .position(s.clamp(0.0, g.lanes[k][cur].length), 0.0);
        let (_, lat_nb) = t.lanes[g.lanes[k][nb].entry].lane.local_coordinates(here);
        if (lat_nb.abs() - w).abs() > 0.5 {
            return None;
        }
        // Room for vehicles in the neighbour lane.
        if !self.gap_ok(g, k, nb, s, v, hl) {
            return None;
        }
        Some(nb)
    }

    /// Whether the line between lanes `a` and `b` (neighbours) of road `k` may be crossed from
    /// `s` for `dist` metres (following successors that stay neighbours).
    fn line_crossable(
        &self,
        g: &RouteGraph,
        k: usize,
        a: usize,
        b: usize,
        s: f64,
        dist: f64,
    ) -> bool {
        let la = &g.lanes[k][a];
        let ok = if b < a { la.left_ok } else { la.right_ok };
        if !ok {
            return false;
        }
        let remaining = la.length - s;
        if remaining >= dist || k + 1 >= g.lanes.len() {
            return true;
        }
        let lb = &g.lanes[k][b];
        for &na in &la.succ {
            for &nb in &lb.succ {
                if (na as i64 - nb as i64).abs() == 1
                    && self.line_crossable(g, k + 1, na, nb, 0.0, dist - remaining)
                {
                    return true;
                }
            }
        }
        false
    }

    /// Whether vehicles in lane `(k, slot)` leave room around `s` for the ego at speed `v`.
    fn gap_ok(&self, g: &RouteGraph, k: usize, slot: usize, s: f64, v: f64, hl: f64) -> bool {
        let check = |list: &[Blocker], off: f64| {
            list.iter().all(|b| {
                if b.kind != BlockerKind::Vehicle {
                    return true;
                }
                let (s0, s1) = (b.s0 + off, b.s1 + off);
                let front = s0 - (s + hl);
                let back = (s - hl) - s1;
                if front >= 0.0 {
                    front > 6.0 + (v - b.speed).max(0.0) * 3.0
                } else if back >= 0.0 {
                    back > 6.0 + (b.speed - v).max(0.0) * 4.0
                } else {
                    false
                }
            })
        };
        if !check(&self.dynamic[k][slot], 0.0) || !check(&g.statics[k][slot], 0.0) {
            return false;
        }
        // The next road's lanes of this one, for vehicles just ahead.
        if k + 1 < g.lanes.len() {
            let l = &g.lanes[k][slot];
            for &j in &l.succ {
                if !check(&self.dynamic[k + 1][j], l.length) {
                    return false;
                }
            }
        }
        true
    }

    /// Points every metre along the chain of the target lane from `s`, with the lane-change
    /// offset blended in, out to `d_max` metres (straight on past the route's end).
    #[allow(clippy::too_many_arguments)]
    fn build_path(
        &self,
        g: &RouteGraph,
        t: &LaneTable,
        k0: usize,
        slot0: usize,
        s0: f64,
        blend: Option<Blend>,
        d_max: f64,
    ) -> Vec<PathPoint> {
        let mut out = Vec::with_capacity(d_max as usize + 2);
        let (mut k, mut slot, mut s) = (k0, slot0, s0.max(0.0));
        let mut d = 0.0;
        let step = 1.0;
        while d <= d_max {
            let l = &g.lanes[k][slot];
            if s > l.length {
                if k + 1 < g.lanes.len() {
                    if let Some(n) = self.best_successor(g, k, slot) {
                        s -= l.length;
                        k += 1;
                        slot = n;
                        continue;
                    }
                }
                // Beyond the last lane: straight on along its end heading.
                let lane = &t.lanes[l.entry].lane;
                let off = blend.map_or(0.0, |b| b.offset_at(self.odo + d));
                let end = lane.position(l.length, off);
                let h = lane.heading_at(l.length);
                let x = s - l.length;
                out.push(PathPoint {
                    p: [end[0] + x * h.cos(), end[1] + x * h.sin()],
                    d,
                    kappa: 0.0,
                    heading: 0.0,
                    curvature: 0.0,
                });
            } else {
                let lane = &t.lanes[l.entry].lane;
                let off = blend.map_or(0.0, |b| b.offset_at(self.odo + d));
                let r = lane.radius();
                let kappa = if lane.is_circular() && r > 0.0 {
                    // lateral is positive to the right; right of an anticlockwise arc is outside.
                    let rr = if lane.is_clockwise() {
                        r - off
                    } else {
                        r + off
                    };
                    1.0 / rr.max(1.0)
                } else {
                    0.0
                };
                out.push(PathPoint {
                    p: lane.position(s, off),
                    d,
                    kappa,
                    heading: 0.0,
                    curvature: 0.0,
                });
            }
            s += step;
            d += step;
        }
        // Headings by central differences, curvature from heading changes.
        let n = out.len();
        for i in 0..n {
            let a = out[i.saturating_sub(1)].p;
            let b = out[(i + 1).min(n - 1)].p;
            out[i].heading = (b[1] - a[1]).atan2(b[0] - a[0]);
        }
        for i in 0..n {
            let (a, b) = (out[i.saturating_sub(1)], out[(i + 1).min(n - 1)]);
            let dd = b.d - a.d;
            out[i].curvature = if dd > 0.0 {
                wrap(b.heading - a.heading) / dd
            } else {
                0.0
            };
        }
        out
    }

    /// The steering action for `path` (see [`Planner::act`]).
    fn steer(
        &self,
        path: &[PathPoint],
        st: &super::vehicle::VehicleState,
        params: &super::vehicle::VehicleParams,
    ) -> f64 {
        if path.len() < 2 {
            return 0.0;
        }
        let v = st.speed();
        let tp = self.cfg.lag_compensation;
        let psi = st.heading + st.yaw_rate * tp;
        let mid = st.heading + st.yaw_rate * tp / 2.0;
        let pos = [
            st.position[0] + v * tp * mid.cos(),
            st.position[1] + v * tp * mid.sin(),
        ];
        // Nearest path point to the predicted position (the path is sampled every metre).
        let (mut i, mut best) = (0, f64::INFINITY);
        for (j, p) in path.iter().enumerate() {
            let d = (p.p[0] - pos[0]).hypot(p.p[1] - pos[1]);
            if d < best {
                best = d;
                i = j;
            } else if d > best + 5.0 {
                break;
            }
        }
        let p = path[i];
        // Refine along the local tangent.
        let (c, sn) = (p.heading.cos(), p.heading.sin());
        let dx = pos[0] - p.p[0];
        let dy = pos[1] - p.p[1];
        let along = dx * c + dy * sn;
        let left = -dx * sn + dy * c;
        let heading_ref = p.heading + p.curvature * along;
        let he = wrap(psi - heading_ref);
        // Feedforward curvature: averaged over the next couple of metres.
        let j1 = (i + 2).min(path.len() - 1);
        let kff = path[i..=j1].iter().map(|q| q.curvature).sum::<f64>() / (j1 - i + 1) as f64;
        let l = params.wheelbase();
        let vv = v.max(3.0);
        let wn = self.cfg.steer_bandwidth;
        let zeta = self.cfg.steer_damping;
        let k_h = 2.0 * zeta * wn * l / vv;
        let k_e = wn * wn * l / (vv * vv);
        let delta = (l * kff).atan() - k_h * he - (k_e * left).clamp(-0.5, 0.5);
        (delta / params.max_steer).clamp(-1.0, 1.0)
    }
}

/// An angle wrapped to (-pi, pi].
fn wrap(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut x = a % two_pi;
    if x > std::f64::consts::PI {
        x -= two_pi;
    } else if x <= -std::f64::consts::PI {
        x += two_pi;
    }
    x
}

/// The throttle (or brake, negative) that gives acceleration `a` (m/s^2) at speed `v` (m/s),
/// from the vehicle's engine force (4 wheels, `4 F_e / m` at full throttle), coasting
/// deceleration (0.36 m/s^2 at throttle 0) and brake gain (about `0.15 F_b` m/s^2 per unit).
fn accel_to_throttle(a: f64, v: f64, p: &super::vehicle::VehicleParams) -> f64 {
    let engine = 4.0 * p.max_engine_force / p.mass;
    let coast = 0.36;
    if a >= -coast {
        ((a + coast) / engine).clamp(0.0, 1.0)
    } else {
        let gain = 0.15 * p.max_brake_force;
        let u = (a / gain).clamp(-1.0, 0.0);
        if v < 0.3 {
            u.min(-0.5)
        } else {
            u
        }
    }
}

/// Drives one episode of `env` on scenario `seed` with `planner`, recording the trajectory when
/// `record` is set.
pub fn run_episode(
    env: &mut MetaDrive,
    planner: &mut Planner,
    seed: u64,
    record: bool,
) -> EpisodeReport {
    env.reset(Some(seed));
    planner.reset();
    let mut rep = EpisodeReport {
        seed,
        ..EpisodeReport::default()
    };
    let mut first = true;
    if record {
        rep.trajectory.push(env.ego().state().position);
    }
    loop {
        let a = planner.act(env);
        if first {
            rep.route_cut = !planner.route_cuts().is_empty();
            first = false;
        }
        let Ok(step) = env.step(&Action::Continuous(a.to_vec())) else {
            break;
        };
        rep.steps += 1;
        rep.ret += step.reward;
        rep.cost += step.info.cost;
        let m = env.metrics();
        if m.crash_vehicle {
            rep.crash_vehicle_steps += 1;
            // Contacts are pushed apart within the step: look slightly beyond the footprint.
            let mut ego = env.ego_box();
            ego.length += 0.6;
            ego.width += 0.6;
            let removed = env
                .traffic()
                .vehicles()
                .iter()
                .any(|v| v.state == TrafficState::Removed && v.footprint().overlaps_box(&ego));
            let live = env
                .traffic()
                .vehicles()
                .iter()
                .any(|v| v.state != TrafficState::Removed && v.footprint().overlaps_box(&ego));
            if removed && !live {
                rep.crash_removed_steps += 1;
            }
        }
        if m.crash_object {
            rep.crash_object_steps += 1;
        }
        if record {
            rep.trajectory.push(env.ego().state().position);
        }
        if step.terminated || step.truncated {
            rep.success = m.arrive_dest;
            rep.out_of_road = m.out_of_road;
            rep.route_completion = m.route_completion;
            break;
        }
    }
    rep
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metadrive::env::{DriveConfig, Split};

    #[test]
    fn blend_goes_from_offset_to_zero_smoothly() {
        let b = Blend {
            start: 10.0,
            length: 20.0,
            offset: -3.5,
        };
        assert_eq!(b.offset_at(0.0), -3.5);
        assert_eq!(b.offset_at(10.0), -3.5);
        assert!((b.offset_at(20.0) + 1.75).abs() < 1e-12);
        assert!(b.offset_at(30.0).abs() < 1e-12);
        assert_eq!(b.offset_at(50.0), 0.0);
    }

    #[test]
    fn throttle_mapping_signs() {
        let p = crate::metadrive::vehicle::VehicleParams::ego(0.5);
        assert_eq!(accel_to_throttle(10.0, 5.0, &p), 1.0);
        assert!(accel_to_throttle(0.0, 5.0, &p) > 0.0);
        assert_eq!(accel_to_throttle(-0.36, 5.0, &p), 0.0);
        assert!(accel_to_throttle(-3.0, 5.0, &p) < 0.0);
        assert_eq!(accel_to_throttle(-100.0, 5.0, &p), -1.0);
        // Standing still: hold the brake.
        assert!(accel_to_throttle(-0.5, 0.0, &p) <= -0.5);
    }

    #[test]
    fn flood_fill_finds_a_way_round_or_a_cut() {
        let open = vec![vec![true; 5]; 3];
        assert!(crosses(&open));
        let mut wall = open.clone();
        for col in wall.iter_mut() {
            col[2] = false;
        }
        assert!(!crosses(&wall));
        // A diagonal staircase with a gap on one side is passable.
        let mut stairs = open;
        stairs[0][1] = false;
        stairs[1][2] = false;
        assert!(crosses(&stairs));
    }

    #[test]
    fn route_lanes_connect_on_a_test_map() {
        let mut env = MetaDrive::new("MetaDrive-Safe-v0", DriveConfig::safe(Split::Test)).unwrap();
        env.reset(Some(1000));
        let mut p = Planner::default();
        let a = p.act(&env);
        assert!(a.iter().all(|x| x.is_finite() && (-1.0..=1.0).contains(x)));
        let g = p.graph.as_ref().unwrap();
        // Every route road but the last has at least one lane continuing into the next one, and
        // the successors' starts meet the lane ends.
        let t = &env.scenario().unwrap().table;
        for k in 0..g.lanes.len() - 1 {
            assert!(
                g.lanes[k].iter().any(|l| !l.succ.is_empty()),
                "road {k} leads nowhere"
            );
            for l in &g.lanes[k] {
                for &j in &l.succ {
                    let e = t.lanes[l.entry].lane.end();
                    let s = t.lanes[g.lanes[k + 1][j].entry].lane.start();
                    assert!((e[0] - s[0]).hypot(e[1] - s[1]) < CONNECT_TOLERANCE);
                }
            }
        }
    }

    #[test]
    fn brakes_before_reset() {
        let env = MetaDrive::new("MetaDrive-Safe-v0", DriveConfig::safe(Split::Test)).unwrap();
        assert_eq!(Planner::default().act(&env), [0.0, -1.0]);
    }
}
