//! Fidelity of the native vehicle model against the real simulator: the recorded PPO-expert
//! trajectories (`fixtures/metadrive/ppo_expert_traj_seed1000-1009.jsonl`, MetaDrive 0.4.3) are
//! replayed open loop from the ego's reset state, with the ego's engine and brake forces from the
//! map fixtures, and the drift in speed, heading and position is measured after 10, 50, 100 and
//! 200 steps. Run with `--nocapture` to see the figures.

use aim_envs::metadrive::vehicle::{Vehicle, VehicleParams};
use serde_json::Value;
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures/metadrive")
        .join(name)
}

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn pair(v: &Value) -> [f64; 2] {
    [f(&v[0]), f(&v[1])]
}

fn wrap(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    (a + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI
}

/// Per horizon: (speed km/h, heading deg, position m) absolute errors of each seed reaching it.
type Drift = Vec<(usize, Vec<[f64; 3]>)>;

fn replay() -> Drift {
    let maps: Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("safe_maps_seed1000-1049.json")).expect("map fixture"),
    )
    .expect("map json");
    let text =
        std::fs::read_to_string(fixture("ppo_expert_traj_seed1000-1009.jsonl")).expect("traj");
    let horizons = [10usize, 50, 100, 200];
    let mut out: Drift = horizons.iter().map(|&h| (h, Vec::new())).collect();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let d: Value = serde_json::from_str(line).expect("traj json");
        let seed = d["seed"].as_u64().expect("seed");
        let ego = &maps[seed.to_string()]["ego"];
        let params =
            VehicleParams::ego_with_forces(f(&ego["max_engine_force"]), f(&ego["max_brake_force"]));
        let e0 = &d["ego"];
        let mut car = Vehicle::new(params, pair(&e0["position"]), f(&e0["heading"]));
        car.set_velocity(pair(&e0["velocity"]), Some(0.0));
        for (t, step) in d["steps"].as_array().expect("steps").iter().enumerate() {
            car.step(pair(&step["action"]));
            let n = t + 1;
            if let Some(slot) = out.iter_mut().find(|(h, _)| *h == n) {
                let g = &step["ego"];
                let s = car.state();
                let gp = pair(&g["position"]);
                slot.1.push([
                    (s.speed_kmh() - f(&g["speed_kmh"])).abs(),
                    wrap(s.heading - f(&g["heading"])).abs().to_degrees(),
                    (s.position[0] - gp[0]).hypot(s.position[1] - gp[1]),
                ]);
            }
        }
    }
    out
}

#[test]
fn open_loop_drift_against_metadrive_trajectories() {
    let drift = replay();
    // Tolerances on the mean over seeds and on the worst seed, widening with the horizon:
    // (horizon, mean [km/h, deg, m], max [km/h, deg, m]).
    let tol: [(usize, [f64; 3], [f64; 3]); 4] = [
        (10, [0.05, 0.05, 0.01], [0.1, 0.1, 0.02]),
        (50, [0.05, 0.1, 0.05], [0.1, 0.2, 0.1]),
        (100, [0.5, 1.5, 0.5], [1.5, 3.0, 1.0]),
        (200, [2.0, 2.5, 3.0], [5.0, 5.0, 7.0]),
    ];
    for ((h, errs), (th, mean_tol, max_tol)) in drift.iter().zip(tol.iter()) {
        assert_eq!(h, th);
        assert!(!errs.is_empty());
        let n = errs.len() as f64;
        let mut mean = [0.0; 3];
        let mut max = [0.0f64; 3];
        for e in errs {
            for k in 0..3 {
                mean[k] += e[k] / n;
                max[k] = max[k].max(e[k]);
            }
        }
        println!(
            "after {h:3} steps ({} seeds): mean |dv| {:.3} km/h, |dh| {:.3} deg, |dp| {:.3} m; \
             max {:.3} km/h, {:.3} deg, {:.3} m",
            errs.len(),
            mean[0],
            mean[1],
            mean[2],
            max[0],
            max[1],
            max[2]
        );
        for k in 0..3 {
            assert!(
                mean[k] <= mean_tol[k],
                "horizon {h}: mean drift {mean:?} over {mean_tol:?}"
            );
            assert!(
                max[k] <= max_tol[k],
                "horizon {h}: max drift {max:?} over {max_tol:?}"
            );
        }
    }
}

/// One-step errors: before every step the car is put in the recorded state (position, heading,
/// velocity; the yaw rate from the recorded heading change of the step before; the model's
/// load-transfer states carry over), then stepped once and compared with the next record.
/// Steps from below 1.5 km/h are left out: there Bullet's car jitters between 0.3 and 0.7 km/h
/// under full brake, which the model does not reproduce (it stands still).
#[test]
fn one_step_errors_against_metadrive_trajectories() {
    let maps: Value = serde_json::from_str(
        &std::fs::read_to_string(fixture("safe_maps_seed1000-1049.json")).expect("map fixture"),
    )
    .expect("map json");
    let text =
        std::fs::read_to_string(fixture("ppo_expert_traj_seed1000-1009.jsonl")).expect("traj");
    let (mut sv, mut sh, mut sp, mut n) = (0.0, 0.0, 0.0, 0usize);
    let (mut max_v, mut max_h) = (0.0f64, 0.0f64);
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let d: Value = serde_json::from_str(line).expect("traj json");
        let seed = d["seed"].as_u64().expect("seed");
        let ego = &maps[seed.to_string()]["ego"];
        let params =
            VehicleParams::ego_with_forces(f(&ego["max_engine_force"]), f(&ego["max_brake_force"]));
        let mut states = vec![&d["ego"]];
        let steps = d["steps"].as_array().expect("steps");
        states.extend(steps.iter().map(|s| &s["ego"]));
        let mut car = Vehicle::new(
            params,
            pair(&states[0]["position"]),
            f(&states[0]["heading"]),
        );
        for (k, step) in steps.iter().enumerate() {
            let g0 = states[k];
            let g1 = states[k + 1];
            let r = if k > 0 {
                wrap(f(&g0["heading"]) - f(&states[k - 1]["heading"])) / 0.1
            } else {
                0.0
            };
            car.set_pose(pair(&g0["position"]), f(&g0["heading"]));
            car.set_velocity(pair(&g0["velocity"]), Some(r));
            car.step(pair(&step["action"]));
            if f(&g0["speed_kmh"]) < 1.5 {
                continue;
            }
            let s = car.state();
            let dv = s.speed_kmh() - f(&g1["speed_kmh"]);
            let dh = wrap(s.heading - f(&g1["heading"])).to_degrees();
            let gp = pair(&g1["position"]);
            let dp = (s.position[0] - gp[0]).hypot(s.position[1] - gp[1]);
            sv += dv * dv;
            sh += dh * dh;
            sp += dp * dp;
            max_v = max_v.max(dv.abs());
            max_h = max_h.max(dh.abs());
            n += 1;
        }
    }
    let nf = n as f64;
    let (rv, rh, rp) = ((sv / nf).sqrt(), (sh / nf).sqrt(), (sp / nf).sqrt());
    println!(
        "one step ({n} steps): rms |dv| {rv:.4} km/h (max {max_v:.3}), rms |dh| {rh:.4} deg \
         (max {max_h:.3}), rms |dp| {rp:.4} m"
    );
    assert!(n > 1500);
    assert!(rv < 0.1 && max_v < 1.0, "speed: rms {rv}, max {max_v}");
    assert!(rh < 0.3 && max_h < 2.5, "heading: rms {rh}, max {max_h}");
    assert!(rp < 0.01, "position: rms {rp}");
}
