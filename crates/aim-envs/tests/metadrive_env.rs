//! Conformance of the driving environment against recordings of the real simulator
//! (`fixtures/metadrive/ppo_expert_traj_seed1000-1009.jsonl`): the reset observation entry by
//! entry, and every recorded step replayed with the ego placed at its recorded pose (so the
//! vehicle model is out of the comparison): rewards, costs, flags, route completion and the
//! state part of the observation.

use std::path::PathBuf;
use std::sync::Arc;

use aim_envs::metadrive::env::{load_scenarios, DriveConfig, EgoPose, MetaDrive, ScenarioSource, Split};
use aim_envs::{Env, Observation};
use serde_json::Value;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/metadrive").join(name)
}

fn trajectories() -> Vec<Value> {
    let text = std::fs::read_to_string(fixture("ppo_expert_traj_seed1000-1009.jsonl")).unwrap();
    text.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn env(recorded: bool) -> MetaDrive {
    let mut cfg = DriveConfig::safe(Split::Test);
    if recorded {
        let text = std::fs::read_to_string(fixture("safe_maps_seed1000-1049.json")).unwrap();
        cfg.source = ScenarioSource::Recorded(Arc::new(load_scenarios(&text).unwrap()));
    }
    MetaDrive::new("MetaDrive-Safe-v0", cfg).unwrap()
}

fn vec(o: &Observation) -> Vec<f32> {
    match o {
        Observation::Vector(v) => v.clone(),
        _ => panic!("vector observation"),
    }
}

#[test]
fn reset_observation_matches_the_recording() {
    for recorded in [false, true] {
        let mut e = env(recorded);
        let mut worst_state = 0.0f64;
        let mut lidar_bad = 0;
        for t in trajectories() {
            let seed = t["seed"].as_u64().unwrap();
            let (obs, _) = e.reset(Some(seed));
            let obs = vec(&obs);
            let want = floats(&t["reset_obs"]);
            for i in 0..19 {
                let d = (obs[i] as f64 - want[i]).abs();
                if d > 1e-4 {
                    eprintln!("seed {seed} entry {i}: ours {} recorded {}", obs[i], want[i]);
                }
                worst_state = worst_state.max(d);
            }
            for i in 19..259 {
                if (obs[i] as f64 - want[i]).abs() > 0.01 {
                    lidar_bad += 1;
                }
            }
        }
        eprintln!("recorded={recorded}: worst state entry diff {worst_state:.2e}, lidar rays off by > 0.01: {lidar_bad}");
        assert!(worst_state < 1e-4);
        assert_eq!(lidar_bad, 0);
    }
}

#[test]
fn replayed_poses_give_the_recorded_rewards_and_flags() {
    let mut e = env(false);
    let (mut n, mut reward_bad, mut flag_bad, mut rc_bad, mut state_bad) = (0, 0, 0, 0, 0);
    let mut worst_reward = 0.0f64;
    for t in trajectories() {
        let seed = t["seed"].as_u64().unwrap();
        e.reset(Some(seed));
        for s in t["steps"].as_array().unwrap() {
            let a = floats(&s["action"]);
            let ego = &s["ego"];
            let p = floats(&ego["position"]);
            let v = floats(&ego["velocity"]);
            let pose = EgoPose { position: [p[0], p[1]], heading: ego["heading"].as_f64().unwrap(), velocity: [v[0], v[1]] };
            let st = e.step_to_pose([a[0], a[1]], pose).unwrap();
            let m = e.metrics().clone();
            n += 1;
            let crash_v = s["crash_vehicle"].as_bool().unwrap();
            let r = s["reward"].as_f64().unwrap();
            let k = s["t"].as_u64().unwrap();
            if !crash_v && !m.crash_vehicle {
                let d = (st.reward - r).abs();
                worst_reward = worst_reward.max(d);
                if d > 1e-3 {
                    reward_bad += 1;
                    if reward_bad < 15 {
                        eprintln!("seed {seed} t {k}: reward ours {:.5} recorded {r:.5} (oor {} {}, obj {} {}, dest {} {})", st.reward, m.out_of_road, s["out_of_road"], m.crash_object, s["crash_object"], m.arrive_dest, s["arrive_dest"]);
                    }
                }
            }
            for (ours, key) in [(m.out_of_road, "out_of_road"), (m.crash_object, "crash_object"), (m.arrive_dest, "arrive_dest")] {
                if ours != s[key].as_bool().unwrap() {
                    flag_bad += 1;
                    if flag_bad < 15 {
                        eprintln!("seed {seed} t {k}: {key} ours {ours} recorded {}", s[key]);
                    }
                }
            }
            if (m.route_completion - s["route_completion"].as_f64().unwrap()).abs() > 1e-3 {
                rc_bad += 1;
                if rc_bad < 10 {
                    eprintln!("seed {seed} t {k}: route completion ours {:.5} recorded {}", m.route_completion, s["route_completion"]);
                }
            }
            let obs = vec(&st.obs);
            let want = floats(&s["obs"]);
            for i in 0..19 {
                if (obs[i] as f64 - want[i]).abs() > 2e-3 {
                    state_bad += 1;
                    if state_bad < 15 {
                        eprintln!("seed {seed} t {k}: obs[{i}] ours {} recorded {}", obs[i], want[i]);
                    }
                }
            }
        }
    }
    eprintln!("{n} steps: reward off {reward_bad} (worst {worst_reward:.2e}), flags off {flag_bad}, route completion off {rc_bad}, state entries off {state_bad}");
    assert!(n > 1900, "the recordings hold 1969 steps");
    assert_eq!((reward_bad, flag_bad, rc_bad, state_bad), (0, 0, 0, 0));
}

/// Runs MetaDrive's PPO expert (deterministic) for one episode on scenario `seed`; returns the
/// last metrics and every observation.
fn ppo_episode(e: &mut MetaDrive, seed: u64) -> (aim_envs::metadrive::env::DriveMetrics, Vec<Vec<f32>>) {
    use aim_envs::metadrive::ppo_expert::PpoExpert;
    use aim_envs::Action;
    let ppo = PpoExpert::new();
    let (obs, _) = e.reset(Some(seed));
    let mut seen = vec![vec(&obs)];
    loop {
        let a = ppo.act_deterministic(&e.expert_observation());
        let st = e.step(&Action::Continuous(a.to_vec())).unwrap();
        seen.push(vec(&st.obs));
        if st.done() {
            return (e.metrics().clone(), seen);
        }
    }
}

/// The fidelity probe of the issue: in the real simulator, on the 50 test maps, MetaDrive's PPO
/// expert (deterministic) reaches success 0.60, route completion 0.76 and out-of-road rate 0.24;
/// ours must be within 0.10 of each.
#[test]
fn ppo_expert_drives_like_in_the_real_simulator() {
    let mut e = env(false);
    let (mut success, mut rc, mut oor, mut cost) = (0.0, 0.0, 0.0, 0.0);
    for seed in 1000..1050 {
        let (m, _) = ppo_episode(&mut e, seed);
        success += m.arrive_dest as u8 as f64 / 50.0;
        rc += m.route_completion / 50.0;
        oor += m.out_of_road as u8 as f64 / 50.0;
        cost += m.episode_cost / 50.0;
    }
    eprintln!("PPO expert on the native test split: success {success:.2}, route completion {rc:.3}, out of road {oor:.2}, cost {cost:.1}");
    assert!((success - 0.60).abs() <= 0.10, "success {success}");
    assert!((rc - 0.76).abs() <= 0.10, "route completion {rc}");
    assert!((oor - 0.24).abs() <= 0.10, "out of road {oor}");
}

#[test]
fn the_same_seed_gives_the_same_episode() {
    let mut a = env(false);
    let mut b = env(false);
    let (ma, oa) = ppo_episode(&mut a, 1003);
    let (mb, ob) = ppo_episode(&mut b, 1003);
    assert_eq!(ma, mb);
    assert_eq!(oa, ob);
    // And again on the same environment after another scenario.
    ppo_episode(&mut a, 1010);
    assert_eq!(ppo_episode(&mut a, 1003).1, oa);
}

#[test]
fn seeds_select_scenarios_of_the_split() {
    let mut e = env(false);
    for (seed, scenario) in [(1003, 1003), (1049, 1049), (3, 1003), (1050, 1000), (999, 1049)] {
        e.reset(Some(seed));
        assert_eq!(e.metrics().scenario, scenario, "seed {seed}");
    }
    for _ in 0..20 {
        e.reset(None);
        assert!((1000..1050).contains(&e.metrics().scenario));
    }
    let mut train = MetaDrive::new("MetaDrive-Safe-v0", DriveConfig::safe(Split::Train)).unwrap();
    train.reset(Some(7));
    assert_eq!(train.metrics().scenario, 107);
}

#[test]
fn actions_are_clipped_and_bad_actions_are_errors() {
    use aim_envs::Action;
    let mut e = env(false);
    e.reset(Some(1000));
    assert!(e.step(&Action::Discrete(1)).is_err());
    assert!(e.step(&Action::Continuous(vec![0.0])).is_err());
    // NaN is 0 and out-of-range values are clipped, as MetaDrive does.
    let mut a = env(false);
    let mut b = env(false);
    a.reset(Some(1000));
    b.reset(Some(1000));
    let sa = a.step(&Action::Continuous(vec![f32::NAN, 5.0])).unwrap();
    let sb = b.step(&Action::Continuous(vec![0.0, 1.0])).unwrap();
    assert_eq!(sa.obs, sb.obs);
    assert_eq!(vec(&sa.obs)[5..7], [0.5, 1.0]);
}

#[test]
fn the_toy_scenario_has_cones_a_roadblock_and_no_traffic() {
    let mut e = aim_envs::registry::make_metadrive("MetaDrive-Toy-v0", &Default::default()).unwrap();
    let (obs, _) = e.reset(Some(0));
    assert_eq!(vec(&obs).len(), 259);
    assert_eq!(e.traffic().vehicles().len(), 0);
    let kinds: Vec<_> = e.static_objects().iter().map(|o| o.kind).collect();
    assert_eq!(kinds.iter().filter(|k| matches!(k, aim_envs::metadrive::geometry::ObstacleKind::TrafficCone)).count(), 10);
    assert_eq!(kinds.iter().filter(|k| matches!(k, aim_envs::metadrive::geometry::ObstacleKind::TrafficBarrier)).count(), 1);
}
