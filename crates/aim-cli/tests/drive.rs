//! End-to-end tests of `aim drive`: run the real `aim` binary.

mod common;

use std::path::PathBuf;

use common::{aim, stderr, stdout};

fn fixture(name: &str) -> PathBuf {
    common::fixture("metadrive").join(name)
}

const TRAIN: &str = "safe_maps_seed100-149.json";
const TEST: &str = "safe_maps_seed1000-1049.json";

#[test]
fn check_maps_passes_on_both_fixture_files() {
    for name in [TRAIN, TEST] {
        let o = aim(&["drive", "check-maps", fixture(name).to_str().unwrap()]);
        assert!(o.status.success(), "{name}: {}{}", stdout(&o), stderr(&o));
        assert_eq!(stdout(&o).trim(), "50 passed, 0 failed", "{name}");
    }
    // Several files: one total.
    let o = aim(&["drive", "check-maps", fixture(TRAIN).to_str().unwrap(), fixture(TEST).to_str().unwrap()]);
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
    assert_eq!(stdout(&o).trim(), "100 passed, 0 failed");
}

#[test]
fn check_maps_names_a_tampered_seed_and_exits_1() {
    let text = std::fs::read_to_string(fixture(TEST)).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    // Move the end of one recorded lane of seed 1017 by half a metre.
    let end = &mut v["1017"]["lanes"][7]["end"][0];
    *end = serde_json::json!(end.as_f64().unwrap() + 0.5);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tampered.json");
    std::fs::write(&path, serde_json::to_string(&v).unwrap()).unwrap();

    let o = aim(&["drive", "check-maps", path.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 2, "{out}");
    assert!(lines[0].contains("tampered.json: seed 1017: "), "{out}");
    assert!(lines[0].contains("end: expected"), "{out}");
    assert_eq!(lines[1], "49 passed, 1 failed");
}

#[test]
fn check_maps_rejects_a_missing_file() {
    let o = aim(&["drive", "check-maps", "/no/such/maps.json"]);
    assert_eq!(o.status.code(), Some(2), "{}{}", stdout(&o), stderr(&o));
    assert!(stderr(&o).contains("cannot read `/no/such/maps.json`"), "{}", stderr(&o));
    assert!(stdout(&o).is_empty(), "{}", stdout(&o));
}

#[test]
fn check_maps_rejects_bad_input_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let not_json = dir.path().join("notes.json");
    std::fs::write(&not_json, "these are not maps\n").unwrap();
    let o = aim(&["drive", "check-maps", not_json.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}{}", stdout(&o), stderr(&o));
    assert!(stderr(&o).contains(&format!("`{}` is not valid JSON", not_json.display())), "{}", stderr(&o));

    // JSON, but not a map fixture: an array, and an entry missing its lanes.
    let array = dir.path().join("array.json");
    std::fs::write(&array, "[1, 2, 3]").unwrap();
    let o = aim(&["drive", "check-maps", array.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("array.json`: expected a JSON object keyed by seed"), "{}", stderr(&o));

    let incomplete = dir.path().join("incomplete.json");
    std::fs::write(&incomplete, r#"{"7": {"blocks": []}}"#).unwrap();
    let o = aim(&["drive", "check-maps", incomplete.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("incomplete.json`: seed 7: bad map JSON"), "{}", stderr(&o));

    // A bad file after a good one: still bad input, nothing checked.
    let o = aim(&["drive", "check-maps", fixture(TEST).to_str().unwrap(), not_json.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stdout(&o).is_empty(), "{}", stdout(&o));
}

#[test]
fn expert_eval_on_the_driving_benchmark_reports_its_figures() {
    let o = aim(&["expert", "eval", "--env", "MetaDrive-Safe-v0", "--split", "test", "--expert", "ppo", "--episodes", "3", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    for key in ["success_rate", "mean_return", "route_completion", "crash_rate", "out_of_road_rate", "mean_cost", "episodes"] {
        assert!(v.get(key).is_some_and(|x| x.is_number()), "missing {key}: {v}");
    }
    assert_eq!(v["episodes"], 3);
    assert_eq!(v["expert"], "ppo");
    // Text output names the figures too.
    let o = aim(&["expert", "eval", "--env", "MetaDrive-Safe-v0", "--split", "test", "--expert", "ppo", "--episodes", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("route completion") && stdout(&o).contains("seeds 1000..1000"), "{}", stdout(&o));
}

#[test]
fn bad_driving_options_are_named() {
    let o = aim(&["expert", "eval", "--env", "MetaDrive-Safe-v0", "--expert", "bfs", "--episodes", "1"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("unknown expert `bfs`"), "{}", stderr(&o));
    let o = aim(&["expert", "eval", "--env", "MetaDrive-Safe-v0", "--split", "validation", "--episodes", "1"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("validation"), "{}", stderr(&o));
    let o = aim(&["expert", "eval", "--env", "MetaDrive-Safe-v0", "--scenarios", "/nonexistent/maps.json", "--episodes", "1"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("/nonexistent/maps.json"), "{}", stderr(&o));
}

#[test]
fn render_draws_a_driving_scenario_and_an_episode() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("map.png");
    let o = aim(&["render", "--env", "MetaDrive-Safe-v0", "--split", "test", "--seed", "1003", "--out", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let png = dir.path().join("episode.png");
    let o = aim(&["render", "--env", "MetaDrive-Safe-v0", "--split", "test", "--seed", "1003", "--expert", "ppo", "--episode", "--out", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("steps, return"), "{}", stderr(&o));
    assert!(png.exists());
}

#[test]
fn the_ramp_fix_makes_seed_1004_finishable() {
    // Upstream's out-ramp on seed 1004 lays a continuous line across the road; with --ramp-fix
    // the ramp runs along the road and the planner arrives.
    let eval = |extra: &[&str]| {
        let mut args = vec!["expert", "eval", "--env", "MetaDrive-Safe-v0", "--split", "test", "--seed", "1004", "--expert", "planner", "--episodes", "1", "--json"];
        args.extend_from_slice(extra);
        let o = aim(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_str::<serde_json::Value>(&stdout(&o)).unwrap()
    };
    let up = eval(&[]);
    assert_eq!(up["success_rate"], 0.0, "{up}");
    assert_eq!(up["out_of_road_rate"], 1.0, "{up}");
    let fixed = eval(&["--ramp-fix"]);
    assert_eq!(fixed["success_rate"], 1.0, "{fixed}");
    // Recorded scenarios are upstream's maps.
    let o = aim(&["expert", "eval", "--env", "MetaDrive-Safe-v0", "--scenarios", fixture(TEST).to_str().unwrap(), "--ramp-fix", "--episodes", "1"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("ramp fix"), "{}", stderr(&o));
    // render takes it too, for MetaDrive only.
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("fixed.png");
    let o = aim(&["render", "--env", "MetaDrive-Safe-v0", "--split", "test", "--seed", "1004", "--ramp-fix", "--out", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(png.exists());
    let o = aim(&["render", "--env", "MiniGrid-FourRooms-v0", "--ramp-fix", "--out", png.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--ramp-fix"), "{}", stderr(&o));
}
