//! MetaDrive's PPO expert against the real simulator's recorded behaviour.
//!
//! `fixtures/metadrive/ppo_expert_traj_seed1000-1009.jsonl` holds, per seed, the reset observation
//! and up to 200 steps of the expert driving deterministically: the action applied at step `t`
//! (the mean, clipped to [-1, 1]) and the 259-float observation after it, rounded to 6 decimals. The action of step `t` was computed from the observation recorded
//! with step `t - 1` (the reset observation for `t = 0`), plus 16 floats for other vehicles that the
//! 259-float observation does not hold. Two checks:
//!
//! - every step whose 240 lidar values are all 1.0 (nothing hit within 50 m), with zeros for the
//!   vehicles. Upstream's "detected" vehicles are those whose body touches a 50 m cylinder around
//!   the ego, which a clear lidar does not rule out when a vehicle is just entering that range, so a
//!   few steps may differ; they are listed;
//! - every step where the vehicles are known from the map fixture: vehicles still parked at their
//!   spawn (their block's trigger road not reached, no collision yet), broken-down cars, and
//!   vehicles already driving only when provably out of range. There the 16 floats are rebuilt with
//!   [`OtherVehicle::from_world`] and [`expert_observation`], so the conversion is checked too.

use std::path::PathBuf;

use aim_envs::metadrive::ppo_expert::{
    expert_observation, within_detection_range, OtherVehicle, PpoExpert, ENV_OBS_DIM, STATE_DIM,
};
use serde_json::Value;

/// Tolerance on an action component with no vehicle entries: the inputs carry 6 decimals, which
/// moves the outputs by a few 1e-6 (worst seen 4.1e-6).
const TOL: f32 = 1e-4;
/// Tolerance with parked vehicles rebuilt from the map fixture (positions kept to 1e-4 m; worst
/// seen 9e-5).
const TOL_WITH_VEHICLES: f32 = 5e-4;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/metadrive").join(name)
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("an array").iter().map(|x| x.as_f64().expect("a number")).collect()
}

fn pair(v: &Value) -> [f64; 2] {
    let f = floats(v);
    [f[0], f[1]]
}

/// One recorded decision: the observation the expert saw and the action it took.
struct Decision {
    seed: u64,
    t: usize,
    obs: Vec<f32>,
    action: [f32; 2],
    ego_position: [f64; 2],
    ego_heading: f64,
    ego_velocity: [f64; 2],
    /// Distance along the route's reference lane 0 when the observation was taken, metres.
    travelled: f64,
    /// A vehicle collision happened before the observation (parked cars may have been pushed).
    after_vehicle_crash: bool,
}

fn episodes() -> Vec<(u64, Vec<Decision>)> {
    let text = std::fs::read_to_string(fixture("ppo_expert_traj_seed1000-1009.jsonl")).expect("trajectory fixture");
    let maps: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("safe_maps_seed1000-1049.json")).expect("map fixture"))
            .expect("map json");
    let mut out = Vec::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let ep: Value = serde_json::from_str(line).expect("a json line");
        let seed = ep["seed"].as_u64().expect("seed");
        let route_len = maps[seed.to_string()]["ego"]["route_total_length"].as_f64().expect("route length");
        let steps = ep["steps"].as_array().expect("steps");
        let mut seen = (ep["reset_obs"].clone(), ep["ego"].clone(), 5.0, false);
        let mut decisions = Vec::new();
        for (t, s) in steps.iter().enumerate() {
            let (obs, ego, travelled, crashed) = &seen;
            let obs: Vec<f32> = floats(obs).into_iter().map(|x| x as f32).collect();
            assert_eq!(obs.len(), ENV_OBS_DIM);
            let a = floats(&s["action"]);
            decisions.push(Decision {
                seed,
                t,
                obs,
                action: [a[0] as f32, a[1] as f32],
                ego_position: pair(&ego["position"]),
                ego_heading: ego["heading"].as_f64().expect("heading"),
                ego_velocity: pair(&ego["velocity"]),
                travelled: *travelled,
                after_vehicle_crash: *crashed,
            });
            let crashed = *crashed || s["crash_vehicle"].as_bool().expect("flag");
            let travelled = s["route_completion"].as_f64().expect("completion") * route_len;
            seen = (s["obs"].clone(), s["ego"].clone(), travelled, crashed);
        }
        out.push((seed, decisions));
    }
    out
}

fn max_err(a: [f32; 2], b: [f32; 2]) -> f32 {
    (a[0] - b[0]).abs().max((a[1] - b[1]).abs())
}

#[test]
fn lidar_clear_steps_match_recorded_actions() {
    let expert = PpoExpert::new();
    let (mut n, mut matched, mut worst) = (0, 0, 0f32);
    let mut differing = Vec::new();
    for (_, decisions) in episodes() {
        for d in decisions.iter().filter(|d| d.obs[STATE_DIM..].iter().all(|&x| x == 1.0)) {
            n += 1;
            let err = max_err(expert.act_deterministic(&expert_observation(&d.obs, &[])), d.action);
            if err <= TOL {
                matched += 1;
                worst = worst.max(err);
            } else {
                differing.push(format!("seed {} step {}: {err:.2e}", d.seed, d.t));
            }
        }
    }
    eprintln!("lidar-clear steps: {matched} of {n} within {TOL:e} (worst {worst:.2e}); differing: {differing:?}");
    assert!(n >= 800, "only {n} lidar-clear steps");
    assert!(differing.len() * 100 <= n, "{} of {n} lidar-clear steps differ: {differing:?}", differing.len());
}

/// Footprint (length, width) of MetaDrive's vehicle classes, metres.
fn footprint(cls: &str) -> (f64, f64) {
    match cls {
        "SVehicle" => (4.3, 1.7),
        "MVehicle" => (4.6, 1.85),
        "LVehicle" => (4.87, 2.046),
        "XLVehicle" => (5.74, 2.3),
        "DefaultVehicle" => (4.515, 1.852),
        other => panic!("unknown vehicle class {other}"),
    }
}

struct Parked {
    position: [f64; 2],
    heading: f64,
    length: f64,
    width: f64,
}

fn parked(v: &Value) -> Parked {
    let (length, width) = footprint(v["cls"].as_str().expect("class"));
    Parked { position: pair(&v["position"]), heading: v["heading"].as_f64().expect("heading"), length, width }
}

/// Distance from `p` to a parked vehicle's footprint, metres.
fn footprint_distance(p: [f64; 2], v: &Parked) -> f64 {
    let (s, c) = v.heading.sin_cos();
    let d = [p[0] - v.position[0], p[1] - v.position[1]];
    let along = (c * d[0] + s * d[1]).abs() - v.length / 2.0;
    let across = (-s * d[0] + c * d[1]).abs() - v.width / 2.0;
    along.max(0.0).hypot(across.max(0.0))
}

#[test]
fn steps_with_known_vehicles_match_recorded_actions() {
    let maps: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("safe_maps_seed1000-1049.json")).expect("map fixture"))
            .expect("map json");
    let expert = PpoExpert::new();
    let (mut n, mut with_vehicles, mut worst_none, mut worst_some, mut unknown) = (0, 0, 0f32, 0f32, 0);
    let mut failures = Vec::new();
    for (seed, decisions) in episodes() {
        let map = &maps[seed.to_string()];
        // Start of each route road along lane 0, to tell when the ego reaches a trigger road.
        let lane0_len = |a: &str, b: &str| {
            map["lanes"].as_array().expect("lanes").iter().find_map(|l| {
                let i = l["index"].as_array()?;
                (i[0] == a && i[1] == b && i[2] == 0).then(|| l["length"].as_f64()).flatten()
            })
        };
        let cps: Vec<&str> =
            map["ego"]["checkpoints"].as_array().expect("checkpoints").iter().filter_map(|c| c.as_str()).collect();
        let mut road_start = std::collections::HashMap::new();
        let mut acc = 0.0;
        for w in cps.windows(2) {
            road_start.insert((w[0], w[1]), acc);
            acc += lane0_len(w[0], w[1]).expect("route lane");
        }
        let groups: Vec<(f64, Vec<Parked>)> = map["traffic"]
            .as_array()
            .expect("traffic")
            .iter()
            .map(|g| {
                let r = g["trigger_road"].as_array().expect("trigger road");
                let key = (r[0].as_str().expect("node"), r[1].as_str().expect("node"));
                let start = *road_start.get(&key).expect("trigger road on the route");
                (start, g["vehicles"].as_array().expect("vehicles").iter().map(parked).collect())
            })
            .collect();
        let broken_down: Vec<Parked> = map["objects"]
            .as_array()
            .expect("objects")
            .iter()
            .filter(|o| o["cls"].as_str().is_some_and(|c| c.ends_with("Vehicle")))
            .map(parked)
            .collect();
        let mut triggered_at: Vec<Option<usize>> = vec![None; groups.len()];
        for d in decisions.iter().take_while(|d| !d.after_vehicle_crash) {
            let mut candidates: Vec<&Parked> = broken_down.iter().collect();
            let mut known = true;
            for (g, (start, vehicles)) in groups.iter().enumerate() {
                // Triggered once the ego enters the trigger road (3 m of slack for the estimate).
                if triggered_at[g].is_none() && d.travelled >= start - 3.0 {
                    triggered_at[g] = Some(d.t);
                }
                match triggered_at[g] {
                    None => candidates.extend(vehicles),
                    // Driving: harmless only if it cannot have come within range (IDM cruises at
                    // 30 km/h; allow 1.2 m a step, from 3 steps before the estimated trigger).
                    Some(t0) => {
                        let reach = 1.2 * (d.t - t0 + 3) as f64;
                        if vehicles.iter().any(|v| footprint_distance(d.ego_position, v) - reach <= 50.5) {
                            known = false;
                        }
                    }
                }
            }
            // A footprint within 0.3 m of the 50 m boundary is too close to call.
            if !known || candidates.iter().any(|v| (footprint_distance(d.ego_position, v) - 50.0).abs() < 0.3) {
                unknown += 1;
                continue;
            }
            let others: Vec<OtherVehicle> = candidates
                .iter()
                .filter(|v| within_detection_range(d.ego_position, v.position, v.heading, v.length, v.width))
                .map(|v| {
                    OtherVehicle::from_world(d.ego_position, d.ego_heading, d.ego_velocity, v.position, [0.0, 0.0])
                })
                .collect();
            let err = max_err(expert.act_deterministic(&expert_observation(&d.obs, &others)), d.action);
            n += 1;
            let tol = if others.is_empty() { TOL } else { TOL_WITH_VEHICLES };
            if others.is_empty() {
                worst_none = worst_none.max(err);
            } else {
                with_vehicles += 1;
                worst_some = worst_some.max(err);
            }
            if err > tol {
                failures.push(format!("seed {seed} step {}: {} vehicles, error {err:.2e}", d.t, others.len()));
            }
        }
    }
    eprintln!(
        "known steps: {n} ({with_vehicles} with vehicles), worst error {worst_none:.2e} without and {worst_some:.2e} \
         with vehicles; {unknown} steps not decidable"
    );
    assert!(n >= 400 && with_vehicles >= 10, "too few decidable steps: {n}, {with_vehicles} with vehicles");
    assert!(failures.is_empty(), "{} of {n} steps differ:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn one_action_is_cheap() {
    let expert = PpoExpert::new();
    let (_, decisions) = episodes().swap_remove(0);
    let inputs: Vec<[f32; 275]> = decisions.iter().map(|d| expert_observation(&d.obs, &[])).collect();
    let reps = if cfg!(debug_assertions) { 1 } else { 20 };
    let start = std::time::Instant::now();
    let mut sink = 0f32;
    for _ in 0..reps {
        for x in &inputs {
            sink += expert.act_deterministic(x)[0];
        }
    }
    let per = start.elapsed().as_secs_f64() / (reps * inputs.len()) as f64;
    eprintln!("one deterministic action: {:.1} us (checksum {sink})", per * 1e6);
    if !cfg!(debug_assertions) {
        assert!(per < 200e-6, "an action took {:.1} us", per * 1e6);
    }
}
