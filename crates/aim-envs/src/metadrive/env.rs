//! The driving environment: MetaDrive's `SafeMetaDriveEnv` (`MetaDrive-Safe-v0`) and the toy
//! scenario of the paper's appendix (`MetaDrive-Toy-v0`), natively.
//!
//! One step (0.1 s), in MetaDrive's order:
//! 1. the action is clipped to [-1, 1]^2 (NaN -> 0) and drives the ego ([`super::vehicle`]);
//! 2. traffic moves (IDM, lane changes; parked groups start when the ego enters their trigger
//!    road, [`super::traffic`]);
//! 3. contacts: vehicles are solid (overlaps are pushed apart, `crash_vehicle`); static objects
//!    are passed through and charged every step the ego's collision body touches them
//!    (`crash_object`), the body being one physics step ahead of the reported pose and touching
//!    as Bullet's contact test does ([`super::bullet`]);
//! 4. localisation and route progress ([`super::navigation`]); out_of_road when off every lane
//!    surface or when the collision body touches a continuous line (the ramps' decoration lanes'
//!    lines included) or the footprint the sidewalk; with `out_of_route_done`, when off every
//!    lane surface or off the route instead (the line and sidewalk tests skipped, as upstream's
//!    `_is_out_of_road`);
//! 5. reward, cost, termination (arrive_dest or out_of_road), truncation at the horizon; a step
//!    on the sidewalk that is not out of road, a crash or the destination is rewarded -0.0
//!    (`crash_sidewalk_penalty`);
//! 6. the observation: 259 floats (or 275 with the 4 nearest vehicles), [`observation`].
//!
//! Scenarios: `reset(Some(seed))` selects scenario `start + (seed - start) mod count` (a seed in
//! the range selects itself), `reset(None)` draws one uniformly from the environment's own
//! generator. Everything in a scenario (map, objects, traffic, the ego's spawn lane and engine
//! force) is a function of its seed, as in MetaDrive.

use std::collections::HashMap;
use std::sync::Arc;

use serde_json::Value;

use super::accidents::Accidents;
use super::geometry::{Obstacle, ObstacleKind, OrientedBox, Vec2, VehicleClass};
use super::lidar::{Detection, Lidar};
use super::map::{Map, MapConfig, MapLayout};
use super::navigation::{clip01, LaneTable, Navigation};
use super::observation::{expert_observation, OtherVehicle, ENV_OBS_DIM, EXPERT_OBS_DIM};
use super::random_state::RandomState;
use super::traffic::{push_apart, EgoView, Traffic, RECORDED_DENSITY};
use super::vehicle::{Vehicle, VehicleParams};
use crate::rng::Pcg64;
use crate::{Action, Dtype, Env, EnvError, Info, Metrics, Observation, Space, Step};

/// Observation size of `LidarStateObservation` (19 state floats + 240 lidar).
pub const OBS_DIM: usize = ENV_OBS_DIM;
/// Observation size with the 4 nearest vehicles (`num_others = 4`).
pub const OBS_DIM_WITH_OTHERS: usize = EXPERT_OBS_DIM;
/// `(MAX_LANE_NUM + 1) * MAX_LANE_WIDTH` = 4 * 4.5 m, the normaliser of obs entries 0 and 1.
pub const LATERAL_NORM: f64 = 18.0;
/// `MAX_LANE_WIDTH` (m), the normaliser of obs entry 8.
pub const MAX_LANE_WIDTH: f64 = 4.5;
/// Upstream divides the steering value by `MAX_STEERING` = 60 in obs entry 4.
pub const STEERING_OBS_NORM: f64 = 60.0;
/// Rewards (`MetaDriveEnv` defaults).
pub const DRIVING_REWARD: f64 = 1.0;
pub const SPEED_REWARD: f64 = 0.1;
pub const SUCCESS_REWARD: f64 = 10.0;
pub const OUT_OF_ROAD_PENALTY: f64 = 5.0;
pub const CRASH_VEHICLE_PENALTY: f64 = 5.0;
pub const CRASH_OBJECT_PENALTY: f64 = 5.0;
/// `crash_sidewalk_penalty`: a step touching the sidewalk (and nothing above it in the reward's
/// order) is rewarded `-0.0`.
pub const CRASH_SIDEWALK_PENALTY: f64 = 0.0;

/// Which scenarios an environment draws from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// The AIM training split: seeds 100..149.
    Train,
    /// The held-out test split: seeds 1000..1049.
    Test,
}

impl Split {
    /// First seed and count of the split.
    pub fn range(self) -> (u64, u64) {
        match self {
            Split::Train => (100, 50),
            Split::Test => (1000, 50),
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "train" => Ok(Split::Train),
            "test" => Ok(Split::Test),
            _ => Err(format!("unknown split `{s}`: expected `train` (seeds 100-149) or `test` (seeds 1000-1049)")),
        }
    }
}

/// The observation layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ObsLayout {
    /// 259 floats: `LidarStateObservation` as in SafeMetaDriveEnv.
    Lidar259,
    /// 275 floats: the same with the 4 nearest vehicles after entry 18 (the PPO expert's input).
    WithOthers275,
}

/// Where scenarios come from.
#[derive(Clone, Debug)]
pub enum ScenarioSource {
    /// Generated from the seed: maps bit-exact with MetaDrive, traffic and accidents by
    /// MetaDrive's rules.
    Generated,
    /// Loaded from a file in the fixture format (`{seed: {blocks, lanes, objects, traffic,
    /// ego}}`): MetaDrive's exact scenarios; seeds outside the file are generated.
    Recorded(Arc<HashMap<u64, Value>>),
    /// The toy scenario of the paper's appendix (one fixed map, no traffic).
    Toy,
}

/// Configuration of the driving environment.
#[derive(Clone, Debug)]
pub struct DriveConfig {
    /// First scenario seed.
    pub start_seed: u64,
    /// Number of scenarios (`num_scenarios`).
    pub num_scenarios: u64,
    /// Traffic density (vehicles per 10 m of lane, Trigger mode).
    pub traffic_density: f64,
    /// Probability of an accident scene per eligible block.
    pub accident_prob: f64,
    /// Steps before truncation.
    pub horizon: usize,
    /// `out_of_route_done`: out of road is off every lane surface or off the route (the ego's
    /// centre left of the current route road's left edge or right of its right edge), instead of
    /// off every lane surface or on a continuous line or the sidewalk (`_is_out_of_road`'s
    /// `if out_of_route_done ... elif on_continuous_line_done`: with the route test on, the line
    /// and sidewalk tests are skipped). Off by default, as upstream's.
    pub out_of_route_done: bool,
    /// With `out_of_route_done`, the sidewalk test too: out of road is off every lane, on the
    /// sidewalk or off the route, as the AIM authors' `HumanInTheLoopEnv._is_out_of_road`
    /// overrides upstream's (their expert-training env). Off by default.
    pub sidewalk_done: bool,
    /// Map configuration.
    pub map: MapConfig,
    /// Observation layout.
    pub obs: ObsLayout,
    /// Scenario source.
    pub source: ScenarioSource,
}

impl DriveConfig {
    /// The AIM experiments' `SafeMetaDriveEnv` on a split.
    ///
    /// Traffic density: the spec and the AIM configuration say 0.06, but the recorded scenarios
    /// (`fixtures/metadrive/safe_maps_*.json`, dumped from the real simulator) hold exactly the
    /// traffic that density 0.05 (`SafeMetaDriveEnv`'s own default) produces, on all 100 seeds,
    /// and 0.06 does not; we follow the recordings ([`RECORDED_DENSITY`]).
    pub fn safe(split: Split) -> DriveConfig {
        let (start_seed, num_scenarios) = split.range();
        DriveConfig {
            start_seed,
            num_scenarios,
            traffic_density: RECORDED_DENSITY,
            accident_prob: 0.8,
            horizon: 1500,
            out_of_route_done: false,
            sidewalk_done: false,
            map: MapConfig::default(),
            obs: ObsLayout::Lidar259,
            source: ScenarioSource::Generated,
        }
    }

    /// The toy scenario: a curve, a straight with a row of cones and one roadblock, a curve.
    pub fn toy() -> DriveConfig {
        DriveConfig {
            start_seed: 0,
            num_scenarios: 1,
            traffic_density: 0.0,
            accident_prob: 0.0,
            horizon: 1000,
            out_of_route_done: false,
            sidewalk_done: false,
            map: MapConfig { layout: MapLayout::Sequence("CSC".into()), ..MapConfig::default() },
            obs: ObsLayout::Lidar259,
            source: ScenarioSource::Toy,
        }
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |why: &str| Err(EnvError::InvalidConfig { what: "the driving environment".into(), why: why.to_string() });
        if self.num_scenarios == 0 {
            return bad("num_scenarios must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.traffic_density) {
            return bad("traffic_density must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.accident_prob) {
            return bad("accident_prob must be in [0, 1]");
        }
        if self.horizon == 0 {
            return bad("horizon must be at least 1");
        }
        if self.map.ramp_fix && matches!(self.source, ScenarioSource::Recorded(_)) {
            return bad("the ramp fix changes the maps, and recorded scenarios are upstream's maps: use generated scenarios with the ramp fix, or no ramp fix with a scenario file");
        }
        Ok(())
    }
}

/// One scenario: everything that is a function of its seed.
#[derive(Debug)]
pub struct Scenario {
    /// The seed.
    pub seed: u64,
    /// The map.
    pub map: Map,
    /// Its lanes, flat.
    pub table: LaneTable,
    /// Static objects and broken-down vehicles.
    pub accidents: Accidents,
    /// The traffic at reset (parked).
    pub traffic: Traffic,
    /// Ego engine and brake forces (N).
    pub ego_forces: (f64, f64),
}

/// Per-step measurements of the driving environment.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct DriveMetrics {
    /// The scenario seed of the episode.
    pub scenario: u64,
    pub crash_vehicle: bool,
    pub crash_object: bool,
    pub out_of_road: bool,
    pub arrive_dest: bool,
    /// Route completion so far, in [0, 1] (may slightly exceed 1 at the end).
    pub route_completion: f64,
    /// Sum of the costs of the episode so far.
    pub episode_cost: f64,
    /// Ego speed (km/h).
    pub speed_kmh: f64,
}

/// Identifier of the ego among obstacles.
const EGO_ID: u32 = 0;
/// Identifiers of accident obstacles start here; traffic vehicles start at `TRAFFIC_ID0`.
const ACCIDENT_ID0: u32 = 1;
const TRAFFIC_ID0: u32 = 10_000;

/// The native MetaDrive environment.
pub struct MetaDrive {
    id: String,
    cfg: DriveConfig,
    rng: Pcg64,
    seeded: bool,
    cache: HashMap<u64, Arc<Scenario>>,
    scen: Option<Arc<Scenario>>,
    ego: Vehicle,
    traffic: Traffic,
    statics: Vec<Obstacle>,
    broken: Vec<Obstacle>,
    nav: Option<Navigation>,
    lidar: Lidar,
    scan: Vec<f32>,
    detections: Vec<Detection>,
    obstacles: Vec<Obstacle>,
    last_obs: [f32; OBS_DIM],
    last_others: Vec<OtherVehicle>,
    last_action: [f64; 2],
    last_position: [f64; 2],
    last_heading_dir: [f64; 2],
    steps: usize,
    metrics: DriveMetrics,
    out_of_route: bool,
    crash_sidewalk: bool,
}

impl MetaDrive {
    /// A new environment with `cfg`, named `id`.
    pub fn new(id: &str, cfg: DriveConfig) -> Result<MetaDrive, EnvError> {
        cfg.validate()?;
        Ok(MetaDrive {
            id: id.to_string(),
            cfg,
            rng: Pcg64::from_seed(0),
            seeded: false,
            cache: HashMap::new(),
            scen: None,
            ego: Vehicle::new(VehicleParams::ego(0.5), [0.0; 2], 0.0),
            traffic: Traffic::default(),
            statics: Vec::new(),
            broken: Vec::new(),
            nav: None,
            lidar: Lidar::metadrive(),
            scan: vec![1.0; 240],
            detections: Vec::new(),
            obstacles: Vec::new(),
            last_obs: [0.0; OBS_DIM],
            last_others: Vec::new(),
            last_action: [0.0; 2],
            last_position: [0.0; 2],
            last_heading_dir: [1.0, 0.0],
            steps: 0,
            metrics: DriveMetrics::default(),
            out_of_route: false,
            crash_sidewalk: false,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DriveConfig {
        &self.cfg
    }

    /// The scenario of the current episode (`None` before the first reset).
    pub fn scenario(&self) -> Option<&Scenario> {
        self.scen.as_deref()
    }

    /// The ego vehicle.
    pub fn ego(&self) -> &Vehicle {
        &self.ego
    }

    /// The traffic.
    pub fn traffic(&self) -> &Traffic {
        &self.traffic
    }

    /// Static accident objects (cones, warning triangles, barriers) as obstacles.
    pub fn static_objects(&self) -> &[Obstacle] {
        &self.statics
    }

    /// Broken-down vehicles as obstacles.
    pub fn broken_down_vehicles(&self) -> &[Obstacle] {
        &self.broken
    }

    /// The navigation state (`None` before the first reset).
    pub fn navigation(&self) -> Option<&Navigation> {
        self.nav.as_ref()
    }

    /// The latest measurements.
    pub fn metrics(&self) -> &DriveMetrics {
        &self.metrics
    }

    /// `vehicle.out_of_route` after the last step: the ego's centre beyond the left or right edge
    /// of the current route road (whether or not `out_of_route_done` makes it out of road).
    pub fn out_of_route(&self) -> bool {
        self.out_of_route
    }

    /// `crash_sidewalk` after the last step: the ego's footprint on a sidewalk.
    pub fn crash_sidewalk(&self) -> bool {
        self.crash_sidewalk
    }

    /// Steps taken in this episode.
    pub fn elapsed_steps(&self) -> usize {
        self.steps
    }

    /// The ego's footprint.
    pub fn ego_box(&self) -> OrientedBox {
        let s = self.ego.state();
        let p = self.ego.params();
        OrientedBox::new(Vec2::from(s.position), s.heading, p.length, p.width)
    }

    /// The scenario for `seed` (built once, then cached).
    pub fn load_scenario(&mut self, seed: u64) -> Result<Arc<Scenario>, EnvError> {
        if let Some(s) = self.cache.get(&seed) {
            return Ok(s.clone());
        }
        let s = Arc::new(build_scenario(&self.cfg, seed)?);
        self.cache.insert(seed, s.clone());
        Ok(s)
    }

    fn scenario_for(&self, seed: u64) -> u64 {
        let (start, n) = (self.cfg.start_seed, self.cfg.num_scenarios);
        start + (seed as i128 - start as i128).rem_euclid(n as i128) as u64
    }

    /// Starts an episode on scenario `seed` exactly (no wrapping); an error if it cannot be built.
    pub fn reset_to(&mut self, seed: u64) -> Result<(Observation, Info), EnvError> {
        let scen = self.load_scenario(seed)?;
        let spawn = scen.map.ego.clone();
        let (fe, fb) = scen.ego_forces;
        self.ego = Vehicle::new(VehicleParams::ego_with_forces(fe, fb), spawn.position, spawn.heading);
        self.traffic = scen.traffic.clone();
        let accident_obstacles = scen.accidents.obstacles(ACCIDENT_ID0);
        self.statics = accident_obstacles.iter().copied().filter(|o| o.kind.is_static_object()).collect();
        self.broken = accident_obstacles.iter().copied().filter(|o| o.kind.is_vehicle()).collect();
        let spawn_lane = scen.table.lane_index(&spawn.spawn_lane).ok_or_else(|| EnvError::InvalidLayout(format!("scenario {seed}: spawn lane {} is not in the map", spawn.spawn_lane)))?;
        let mut nav = Navigation::new(&scen.table, &scen.map, spawn_lane);
        let st = self.ego.state().clone();
        nav.update(&scen.table, st.position, st.heading_dir());
        self.nav = Some(nav);
        self.last_action = [0.0; 2];
        self.last_position = st.position;
        self.last_heading_dir = st.heading_dir();
        self.steps = 0;
        self.out_of_route = false;
        self.crash_sidewalk = false;
        self.metrics = DriveMetrics { scenario: seed, ..DriveMetrics::default() };
        self.metrics.route_completion = self.nav.as_ref().map_or(0.0, |n| n.route_completion());
        self.scen = Some(scen);
        let obs = self.observe();
        Ok((obs, self.info(0.0)))
    }

    fn info(&self, cost: f64) -> Info {
        Info { success: self.metrics.arrive_dest, cost, metrics: Metrics::MetaDrive(self.metrics.clone()) }
    }

    /// Obstacles other than the ego, for the lidar: accident objects, broken-down and traffic
    /// vehicles.
    fn gather_obstacles(&mut self) {
        self.obstacles.clear();
        self.obstacles.extend_from_slice(&self.statics);
        self.obstacles.extend_from_slice(&self.broken);
        self.traffic.push_obstacles(TRAFFIC_ID0, &mut self.obstacles);
    }

    /// Observes the current state and returns it in the configured layout.
    fn observe(&mut self) -> Observation {
        self.compute_observation();
        let v = match self.cfg.obs {
            ObsLayout::Lidar259 => self.last_obs.to_vec(),
            ObsLayout::WithOthers275 => self.expert_observation().to_vec(),
        };
        Observation::Vector(v)
    }

    /// The latest 259-float observation (`LidarStateObservation`), as returned by the last
    /// reset or step.
    pub fn observation(&self) -> &[f32; OBS_DIM] {
        &self.last_obs
    }

    /// The latest observation in the 275-float layout: the 259 with the 4 nearest vehicles in
    /// range (MetaDrive's PPO expert's input: vehicles whose footprint touches the 50 m disc,
    /// nearest centre first), whatever layout the agent sees.
    pub fn expert_observation(&self) -> [f32; OBS_DIM_WITH_OTHERS] {
        expert_observation(&self.last_obs, &self.last_others)
    }

    fn compute_observation(&mut self) {
        let mut out = [0.0f32; OBS_DIM];
        self.state_obs(&mut out[..19]);
        self.gather_obstacles();
        let st = self.ego.state().clone();
        // Every vehicle is spawned at reset (traffic in Trigger mode, broken-down cars); in the
        // first physics steps a tall one is still above the rays (`bullet`).
        let physics_steps = self.steps * super::vehicle::SUBSTEPS;
        // Before the first physics step a warning triangle's broad-phase box ends exactly at the
        // rays' height, which rejects them (`bullet::lidar_reaches_warning_triangle`).
        let in_ray_plane = |o: &Obstacle| match o.kind {
            ObstacleKind::Vehicle(class) => super::bullet::lidar_reaches_spawned_vehicle(class.height(), physics_steps),
            ObstacleKind::TrafficWarning => super::bullet::lidar_reaches_warning_triangle(physics_steps),
            _ => true,
        };
        self.lidar.scan_detect_where(Vec2::from(st.position), st.heading, &self.obstacles, Some(EGO_ID), &mut self.scan, &mut self.detections, in_ray_plane);
        out[19..].copy_from_slice(&self.scan);
        self.last_obs = out;
        self.last_others.clear();
        for d in self.detections.iter().take(4) {
            let o = &self.obstacles[d.index];
            let vel = self.traffic.velocity_of(d.id, TRAFFIC_ID0).unwrap_or([0.0, 0.0]);
            self.last_others.push(OtherVehicle::from_world(st.position, st.heading, st.velocity, o.center().into(), vel));
        }
    }

    /// Entries 0..19: lateral distances, heading, speed, steering, last action, yaw change,
    /// lateral offset, and the two checkpoints.
    fn state_obs(&self, out: &mut [f32]) {
        let (Some(scen), Some(nav)) = (self.scen.as_deref(), self.nav.as_ref()) else { return };
        let t = &scen.table;
        let st = self.ego.state();
        let p = st.position;
        let (dist_left, dist_right) = route_sides(t, nav, p);
        out[0] = clip01(dist_left / LATERAL_NORM);
        out[1] = clip01(dist_right / LATERAL_NORM);
        // heading_diff against current_ref_lanes[-1]: cos between heading and the lane's right.
        let last_ref = nav.last_ref_lane(t);
        let (s_last, _) = last_ref.local_coordinates(p);
        let lane_h = last_ref.heading_at(s_last);
        let right = if last_ref.is_circular() {
            let c = last_ref.center().unwrap_or([0.0; 2]);
            let (dx, dy) = if last_ref.is_clockwise() { (c[0] - p[0], c[1] - p[1]) } else { (p[0] - c[0], p[1] - c[1]) };
            let nrm = dx.hypot(dy).max(1e-12);
            [dx / nrm, dy / nrm]
        } else {
            [lane_h.sin(), -lane_h.cos()]
        };
        let hd = st.heading_dir();
        let cos = (hd[0] * right[0] + hd[1] * right[1]).clamp(-1.0, 1.0);
        out[2] = (cos / 2.0 + 0.5) as f32;
        out[3] = clip01((st.speed_kmh() + 1.0) / (self.ego.params().max_speed_kmh + 1.0));
        out[4] = clip01((st.steering / STEERING_OBS_NORM + 1.0) / 2.0);
        out[5] = clip01((self.last_action[0] + 1.0) / 2.0);
        out[6] = clip01((self.last_action[1] + 1.0) / 2.0);
        let cos_beta = (hd[0] * self.last_heading_dir[0] + hd[1] * self.last_heading_dir[1]).clamp(0.0, 1.0);
        out[7] = clip01(cos_beta.acos() / 0.1);
        let (_, lat) = t.entry(nav.current_lane).lane.local_coordinates(p);
        out[8] = clip01((lat * 2.0 / MAX_LANE_WIDTH + 1.0) / 2.0);
        out[9..14].copy_from_slice(&nav.checkpoint_info(t, false, p, st.heading));
        out[14..19].copy_from_slice(&nav.checkpoint_info(t, true, p, st.heading));
    }

    /// Pushes the ego and the vehicles it overlaps apart ([`push_apart`], the response traffic
    /// uses among itself) and reports whether it touched a vehicle.
    fn resolve_vehicle_contacts(&mut self) -> bool {
        let mut crashed = false;
        // Broken-down cars: immovable parked bodies.
        for o in &self.broken {
            if let super::geometry::Shape::Box(b) = o.shape {
                let fa = self.ego_box();
                crashed |= push_apart(&mut self.ego, &fa, None, &b);
            }
        }
        for v in self.traffic.vehicles_mut() {
            if v.state == super::traffic::TrafficState::Removed {
                continue; // gone from the map (left every lane)
            }
            let fb = v.footprint();
            let (st, p) = (self.ego.state(), self.ego.params());
            let fa = OrientedBox::new(Vec2::from(st.position), st.heading, p.length, p.width);
            crashed |= push_apart(&mut self.ego, &fa, Some(&mut v.vehicle), &fb);
        }
        crashed
    }

    /// The ego's collision body: its footprint at [`Vehicle::collision_pose`], one physics step
    /// ahead of the reported pose, which is what MetaDrive's contact tests see ([`bullet`]).
    ///
    /// [`bullet`]: super::bullet
    pub fn ego_collision_box(&self) -> OrientedBox {
        let (c, h) = self.ego.collision_pose();
        let p = self.ego.params();
        OrientedBox::new(Vec2::from(c), h, p.length, p.width)
    }

    /// `crash_object`: whether `contactTest` on the chassis names a static object: a barrier it
    /// overlaps (box against box), a cone or warning triangle within Bullet's contact distance
    /// ([`super::bullet::chassis_touches_cylinder`]).
    fn touches_static_object(&self, _scen: &Scenario) -> bool {
        self.static_object_contact(&self.ego_collision_box())
    }

    /// Whether the ego's collision body placed as `body` (a footprint of its size) touches a
    /// static object of the scenario, by the test `crash_object` uses; `false` before the first
    /// reset. Lets tests ask how far a contact is from flipping.
    pub fn static_object_contact(&self, body: &OrientedBox) -> bool {
        use super::accidents::StaticKind;
        use super::bullet::{chassis_angular_motion_disc, chassis_touches_cylinder, CONE, WARNING};
        use super::geometry::Shape;
        let Some(scen) = self.scen.as_deref() else { return false };
        let p = self.ego.params();
        let disc = chassis_angular_motion_disc(p.length, p.width, VehicleClass::Default.height());
        scen.accidents.objects.iter().any(|o| match o.kind {
            StaticKind::Cone => chassis_touches_cylinder(body, disc, &CONE, Vec2::from(o.position), o.heading),
            StaticKind::Warning => chassis_touches_cylinder(body, disc, &WARNING, Vec2::from(o.position), o.heading),
            StaticKind::Barrier => Shape::Box(*body).overlaps(&o.shape),
        })
    }

    /// Whether the ego has arrived: within +-5 m of the final lane's end, laterally on the last
    /// road (`_is_arrive_destination`).
    fn arrived(&self, scen: &Scenario, nav: &Navigation) -> bool {
        let p = self.ego.state().position;
        let fl = &scen.table.lanes[nav.final_lane].lane;
        let (long, lat) = fl.local_coordinates(p);
        let w = nav.lane_width(&scen.table);
        let n = nav.lane_num(&scen.table) as f64;
        long > fl.length() - 5.0 && long < fl.length() + 5.0 && lat <= w / 2.0 && lat >= (0.5 - n) * w
    }
}

/// `_dist_to_route_left_right`: the distances from `p` to the left and to the right edge of the
/// current route road (reference lane 0's lateral plus half the current lane's width; the road's
/// lateral range is lane count times that width, as `get_current_lateral_range` has it for every
/// procedural block but the bottlenecks, which the benchmark never builds). Obs entries 0 and 1,
/// and `out_of_route` when one is negative.
fn route_sides(t: &LaneTable, nav: &Navigation, p: [f64; 2]) -> (f64, f64) {
    let w = nav.lane_width(t);
    let n = nav.lane_num(t) as f64;
    let (_, lat_ref) = nav.ref_lane(t).local_coordinates(p);
    let dist_left = lat_ref + w / 2.0;
    (dist_left, n * w - dist_left)
}

/// Builds the scenario of `seed` under `cfg`.
pub fn build_scenario(cfg: &DriveConfig, seed: u64) -> Result<Scenario, EnvError> {
    let bad = |e: String| EnvError::InvalidLayout(format!("scenario {seed}: {e}"));
    let recorded = match &cfg.source {
        ScenarioSource::Recorded(m) => m.get(&seed),
        _ => None,
    };
    let (map, accidents, traffic) = if let Some(v) = recorded {
        let map = Map::from_fixture_json(v).map_err(|e| bad(e.to_string()))?;
        let accidents = Accidents::from_fixture_json(v).map_err(|e| bad(e.to_string()))?;
        let traffic = Traffic::for_recorded_map(&map.network, &map.blocks, seed, v, &accidents).map_err(|e| bad(e.to_string()))?;
        (map, accidents, traffic)
    } else {
        let map = Map::generate(seed, &cfg.map).map_err(|e| bad(e.to_string()))?;
        let (accidents, traffic) = match cfg.source {
            ScenarioSource::Toy => {
                let accidents = toy_accidents(&map);
                let mut traffic = Traffic::none(&map.network);
                traffic.set_accidents(&accidents);
                (accidents, traffic)
            }
            _ => {
                // The object and traffic managers' generators, both seeded from the scenario
                // seed (this reproduces the recorded objects and traffic of all 100 fixtures).
                let mut object_rng = RandomState::from_metadrive_seed(seed);
                let mut traffic_rng = RandomState::from_metadrive_seed(seed);
                let accidents = Accidents::generate(&map.network, &map.blocks, cfg.accident_prob, cfg.map.lane_width, &mut object_rng, &mut traffic_rng);
                let traffic = Traffic::for_generated_map(&map.network, &map.blocks, seed, cfg.traffic_density, &accidents, &mut traffic_rng);
                (accidents, traffic)
            }
        };
        (map, accidents, traffic)
    };
    let ego_forces = match (map.ego.max_engine_force, map.ego.max_brake_force) {
        (Some(fe), Some(fb)) => (fe, fb),
        _ => {
            // The ego's random seed comes from the engine's generator after the accident objects'
            // (upstream's spawn order), its forces from that seed as any vehicle's.
            let (_, ego_seed) = super::traffic::engine_generator_after_ego(seed, accidents.len());
            let p = super::traffic::sampled_vehicle_params(VehicleClass::Default, ego_seed);
            (p.max_engine_force, p.max_brake_force)
        }
    };
    let table = LaneTable::new(&map);
    Ok(Scenario { seed, map, table, accidents, traffic, ego_forces })
}


/// The toy scenario's objects: on the straight, a row of 10 cones closing the left lane from 30%
/// of its length, and a barrier (roadblock) in the right lane at 70%, so the car must keep to the
/// middle lane or weave between them.
fn toy_accidents(map: &Map) -> Accidents {
    use super::accidents::{StaticKind, StaticObject};
    let mut acc = Accidents::none();
    let Some(block) = map.blocks.iter().find(|b| b.block_type == super::blocks::BlockType::Straight) else { return acc };
    let Some((road, lanes)) = block.network.roads().find(|(r, _)| !r.is_negative()) else { return acc };
    let len = lanes[0].length();
    for k in 0..10 {
        let s = len * 0.3 + k as f64 * 2.0;
        acc.objects.push(StaticObject::new(StaticKind::Cone, lanes[0].position(s, 0.0), lanes[0].heading_at(s), road.lane(0)));
    }
    let last = lanes.len() - 1;
    let s = len * 0.7;
    acc.objects.push(StaticObject::new(StaticKind::Barrier, lanes[last].position(s, 0.0), lanes[last].heading_at(s), road.lane(last)));
    acc.accident_lanes = vec![road.lane(0), road.lane(last)];
    acc
}

impl Env for MetaDrive {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_space(&self) -> Space {
        let n = match self.cfg.obs {
            ObsLayout::Lidar259 => OBS_DIM,
            ObsLayout::WithOthers275 => OBS_DIM_WITH_OTHERS,
        };
        Space::Box { shape: vec![n], low: 0.0, high: 1.0, dtype: Dtype::F32 }
    }

    fn action_space(&self) -> Space {
        Space::Box { shape: vec![2], low: -1.0, high: 1.0, dtype: Dtype::F32 }
    }

    fn max_episode_steps(&self) -> usize {
        self.cfg.horizon
    }

    fn reset(&mut self, seed: Option<u64>) -> (Observation, Info) {
        let scenario = match seed {
            Some(s) => {
                self.rng = Pcg64::from_seed(s);
                self.seeded = true;
                self.scenario_for(s)
            }
            None => {
                if !self.seeded {
                    self.rng = Pcg64::from_seed(crate::entropy_seed());
                    self.seeded = true;
                }
                self.cfg.start_seed + self.rng.integers(0, self.cfg.num_scenarios as i64) as u64
            }
        };
        match self.reset_to(scenario) {
            Ok(r) => r,
            // Every scenario of the configured range is built at most once; a failure here is a
            // map the generator cannot build, which the map tests rule out for the benchmark.
            Err(e) => panic!("MetaDrive reset failed: {e}"),
        }
    }

    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        let a = match action {
            Action::Continuous(v) if v.len() == 2 => {
                let f = |x: f32| if x.is_nan() { 0.0 } else { (x as f64).clamp(-1.0, 1.0) };
                [f(v[0]), f(v[1])]
            }
            other => return Err(EnvError::InvalidAction { env: self.id.clone(), action: other.to_string(), space: self.action_space().to_string() }),
        };
        self.step_inner(a, None)
    }

    fn unwrapped(&self) -> &dyn std::any::Any {
        self
    }
}

/// A recorded ego state, for conformance tests that place the ego where the real simulator had
/// it (see [`MetaDrive::step_to_pose`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EgoPose {
    /// Position (m).
    pub position: [f64; 2],
    /// Heading (rad).
    pub heading: f64,
    /// Velocity (m/s, world frame).
    pub velocity: [f64; 2],
}

impl MetaDrive {
    /// One step in which the ego is placed at `pose` after its dynamics ran (everything else as
    /// [`Env::step`]): lets tests check localisation, rewards, flags and observations against
    /// recordings independently of the vehicle model.
    pub fn step_to_pose(&mut self, action: [f64; 2], pose: EgoPose) -> Result<Step, EnvError> {
        self.step_inner(action, Some(pose))
    }

    /// Puts the ego at a recorded pose. The recording holds the pose and velocity after the step;
    /// the collision body leads the pose by one physics step at the velocity and yaw rate that
    /// step integrated with ([`super::bullet`]), which it does not hold: the velocity is the
    /// recorded one less a fifth of its change over the step (one physics step's worth), the yaw
    /// rate the mean over the step.
    fn place_ego(&mut self, p: &EgoPose, before: &super::vehicle::VehicleState) {
        use super::vehicle::{STEP_DT, SUBSTEPS};
        let yaw_rate = super::lane::wrap_to_pi(p.heading - before.heading) / STEP_DT;
        let k = 1.0 / SUBSTEPS as f64;
        let v_int = [p.velocity[0] - (p.velocity[0] - before.velocity[0]) * k, p.velocity[1] - (p.velocity[1] - before.velocity[1]) * k];
        self.ego.set_pose(p.position, p.heading);
        self.ego.set_velocity(p.velocity, Some(yaw_rate));
        self.ego.set_integration_velocity(v_int, yaw_rate);
    }

    fn step_inner(&mut self, a: [f64; 2], pose: Option<EgoPose>) -> Result<Step, EnvError> {
        let Some(scen) = self.scen.clone() else {
            return Err(EnvError::InvalidConfig { what: self.id.clone(), why: "step before reset".into() });
        };
        let st0 = self.ego.state().clone();
        self.last_position = st0.position;
        self.last_heading_dir = st0.heading_dir();
        self.last_action = a;
        // 1. the ego.
        self.ego.step(a);
        if let Some(p) = pose {
            self.place_ego(&p, &st0);
        }
        // 2. traffic.
        {
            let nav = self.nav.as_ref().expect("navigation after reset");
            let st = self.ego.state();
            let view = EgoView { position: st.position, heading: st.heading, velocity: st.velocity, lane: Some(&scen.table.entry(nav.current_lane).index) };
            self.traffic.step(&view);
        }
        // 3. contacts.
        let crash_vehicle = self.resolve_vehicle_contacts();
        if let Some(p) = pose {
            // The recorded pose is where the ego ended up, contacts included: keep it there (the
            // vehicles it touched are still pushed).
            self.place_ego(&p, &st0);
        }
        let crash_object = self.touches_static_object(&scen);
        // 4. localisation.
        let st = self.ego.state().clone();
        let nav = self.nav.as_mut().expect("navigation after reset");
        nav.update(&scen.table, st.position, st.heading_dir());
        let nav = self.nav.as_ref().expect("navigation after reset");
        // `_state_check`'s sidewalk test: the footprint at the reported pose.
        let crash_sidewalk = scen.table.touches_sidewalk(&self.ego_box());
        let (dist_left, dist_right) = route_sides(&scen.table, nav, st.position);
        self.out_of_route = dist_left < 0.0 || dist_right < 0.0;
        self.crash_sidewalk = crash_sidewalk;
        let out_of_road = !nav.on_lane
            || if self.cfg.out_of_route_done {
                self.out_of_route || (self.cfg.sidewalk_done && crash_sidewalk)
            } else {
                crash_sidewalk || scen.table.touches_prohibited_line(&self.ego_collision_box())
            };
        let arrive_dest = self.arrived(&scen, nav);
        // 5. reward and cost.
        let t = &scen.table;
        let lane = if nav.on_current_road(t, nav.current_lane) { &t.entry(nav.current_lane).lane } else { nav.ref_lane(t) };
        let (long_last, _) = lane.local_coordinates(self.last_position);
        let (long_now, _) = lane.local_coordinates(st.position);
        let mut reward = DRIVING_REWARD * (long_now - long_last) + SPEED_REWARD * st.speed_kmh() / self.ego.params().max_speed_kmh;
        if arrive_dest {
            reward = SUCCESS_REWARD;
        } else if out_of_road {
            reward = -OUT_OF_ROAD_PENALTY;
        } else if crash_vehicle {
            reward = -CRASH_VEHICLE_PENALTY;
        } else if crash_object {
            reward = -CRASH_OBJECT_PENALTY;
        } else if crash_sidewalk {
            reward = -CRASH_SIDEWALK_PENALTY;
        }
        let cost = if out_of_road || crash_vehicle || crash_object { 1.0 } else { 0.0 };
        self.steps += 1;
        self.metrics.crash_vehicle = crash_vehicle;
        self.metrics.crash_object = crash_object;
        self.metrics.out_of_road = out_of_road;
        self.metrics.arrive_dest = arrive_dest;
        self.metrics.route_completion = nav.route_completion();
        self.metrics.episode_cost += cost;
        self.metrics.speed_kmh = st.speed_kmh();
        let terminated = arrive_dest || out_of_road;
        let truncated = self.steps >= self.cfg.horizon;
        let obs = self.observe();
        Ok(Step { obs, reward, terminated, truncated, info: self.info(cost) })
    }
}

/// Loads a scenario file in the fixture format (`{"seed": {...}, ...}`).
pub fn load_scenarios(text: &str) -> Result<HashMap<u64, Value>, String> {
    let v: Value = serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
    let obj = v.as_object().ok_or("expected an object keyed by seed")?;
    let mut out = HashMap::new();
    for (k, v) in obj {
        let seed: u64 = k.parse().map_err(|_| format!("key `{k}` is not a seed"))?;
        out.insert(seed, v.clone());
    }
    Ok(out)
}


impl MetaDrive {
    /// The current scene for the renderer: the map, accident objects, traffic (parked or
    /// driving), broken-down cars and the ego; `None` before the first reset.
    pub fn scene(&self) -> Option<super::render::Scene<'_>> {
        use super::render::{Scene, SceneVehicle, VehicleKind};
        use super::traffic::TrafficState;
        let scen = self.scen.as_deref()?;
        let mut scene = Scene::new(&scen.map);
        scene.objects = self.statics.clone();
        for o in &self.broken {
            if let (ObstacleKind::Vehicle(class), super::geometry::Shape::Box(b)) = (o.kind, o.shape) {
                scene.vehicles.push(SceneVehicle::new(VehicleKind::BrokenDown, class, b.center.into(), b.heading));
            }
        }
        for v in self.traffic.vehicles() {
            let kind = match v.state {
                TrafficState::Parked => VehicleKind::Parked,
                TrafficState::Driving => VehicleKind::Traffic,
                TrafficState::Removed => continue,
            };
            let st = v.vehicle.state();
            scene.vehicles.push(SceneVehicle::new(kind, v.class, st.position, st.heading));
        }
        let st = self.ego.state();
        scene.vehicles.push(SceneVehicle::new(VehicleKind::Ego, VehicleClass::Default, st.position, st.heading));
        scene.legend = true;
        Some(scene)
    }
}

