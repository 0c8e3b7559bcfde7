//! End-to-end tests: run the real `aim` binary.

mod common;

use std::path::{Path, PathBuf};

use common::{aim, stderr, stdout};

fn fixtures() -> PathBuf {
    common::fixture("minigrid")
}

#[test]
fn check_fixtures_passes_on_the_recordings() {
    let o = aim(&["minigrid", "check-fixtures", fixtures().to_str().unwrap()]);
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));
    assert_eq!(stdout(&o).trim(), "80 passed, 0 failed");
}

#[test]
fn check_fixtures_reports_bad_files_and_exits_nonzero() {
    let dir = tempfile::tempdir().unwrap();
    let good = fixtures().join("MiniGrid-FourRooms-v0/expert/seed_0.jsonl");
    let text = std::fs::read_to_string(&good).unwrap();
    // A malformed third line.
    let mut lines: Vec<&str> = text.lines().collect();
    lines[2] = "{\"kind\":\"step\",\"t\":2";
    std::fs::write(dir.path().join("broken.jsonl"), lines.join("\n")).unwrap();
    // A recording whose step 1 says the agent turned the other way.
    let first_step = text.lines().nth(1).unwrap();
    let v: serde_json::Value = serde_json::from_str(first_step).unwrap();
    let dir_now = v["agent_dir"].as_u64().unwrap();
    let changed = first_step.replace(&format!("\"agent_dir\":{dir_now}"), &format!("\"agent_dir\":{}", (dir_now + 2) % 4));
    std::fs::write(dir.path().join("differs.jsonl"), text.replacen(first_step, &changed, 1)).unwrap();
    std::fs::copy(&good, dir.path().join("good.jsonl")).unwrap();

    let o = aim(&["minigrid", "check-fixtures", dir.path().to_str().unwrap()]);
    // A malformed file is bad input: exit 2 (a recording that only differs: exit 1, below).
    assert_eq!(o.status.code(), Some(2), "{}{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 3, "{out}");
    assert!(lines[0].contains("broken.jsonl: line 3: malformed"), "{out}");
    assert!(lines[1].contains("differs.jsonl: seeded step 1: agent_dir: expected"), "{out}");
    assert_eq!(lines[2], "1 passed, 2 failed");
    std::fs::remove_file(dir.path().join("broken.jsonl")).unwrap();
    let o = aim(&["minigrid", "check-fixtures", dir.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}{}", stdout(&o), stderr(&o));
}

#[test]
fn check_fixtures_refuses_a_truncated_recording() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(fixtures().join("MiniGrid-FourRooms-v0/expert/seed_0.jsonl")).unwrap();
    // Cut at a line boundary: the reset line alone.
    std::fs::write(dir.path().join("cut.jsonl"), format!("{}\n", text.lines().next().unwrap())).unwrap();
    let o = aim(&["minigrid", "check-fixtures", dir.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("truncated: 0 step lines"), "{}", stdout(&o));
    assert!(stdout(&o).contains("0 passed, 1 failed"), "{}", stdout(&o));
}

#[test]
fn check_fixtures_rejects_a_missing_path() {
    let o = aim(&["minigrid", "check-fixtures", "/no/such/place"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no such file or directory: `/no/such/place`"), "{}", stderr(&o));
}

#[test]
fn expert_solves_1000_seeds_of_every_minigrid_id() {
    for (id, expected_len) in [
        ("MiniGrid-MultiRoom-N2-S4-v0", None),
        ("MiniGrid-MultiRoom-N4-S5-v0", Some(33.0)),
        ("MiniGrid-MultiRoom-N4-S5-v1", None),
        ("MiniGrid-MultiRoom-N6-v0", None),
        ("MiniGrid-MultiRoom-N6-S6-v0", None),
        ("MiniGrid-FourRooms-v0", Some(16.2)),
    ] {
        let o = aim(&["expert", "eval", "--env", id, "--episodes", "1000", "--seed", "0", "--json"]);
        assert!(o.status.success(), "{id}: {}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        assert_eq!(v["episodes"], 1000);
        assert_eq!(v["success_rate"], 1.0, "{id}: {v}");
        if let Some(len) = expected_len {
            let got = v["mean_length"].as_f64().unwrap();
            // spec/minigrid.md, measured over 500 seeds: N4-S5-v0 33.0, FourRooms 16.2.
            assert!((got - len).abs() < 0.5, "{id}: mean length {got}, expected about {len}");
        }
        assert!(v["mean_return"].as_f64().unwrap() > 0.5);
    }
}

#[test]
fn expert_eval_prints_text_by_default() {
    let o = aim(&["expert", "eval", "--env", "MiniGrid-FourRooms-v0", "--episodes", "5"]);
    assert!(o.status.success());
    let out = stdout(&o);
    let line = out.lines().find(|l| l.starts_with("success rate")).unwrap_or_else(|| panic!("{out}"));
    assert_eq!(line.split_whitespace().last(), Some("1.000"), "{out}");
}

#[test]
fn unknown_env_and_bad_numbers_are_clear_errors() {
    let o = aim(&["expert", "eval", "--env", "MiniGrid-MultiRom-N6-S6-v0"]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("unknown environment id `MiniGrid-MultiRom-N6-S6-v0`"), "{e}");
    assert!(e.contains("did you mean `MiniGrid-MultiRoom-N6-S6-v0`"), "{e}");
    for bad in [["--seed", "-1"], ["--seed", "abc"], ["--episodes", "0"]] {
        let o = aim(&["expert", "eval", "--env", "MiniGrid-FourRooms-v0", bad[0], bad[1]]);
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
        assert!(stderr(&o).contains(bad[0]), "{bad:?}: {}", stderr(&o));
    }
}

fn is_png(path: &Path) -> bool {
    std::fs::read(path).map(|b| b.starts_with(b"\x89PNG\r\n\x1a\n")).unwrap_or(false)
}

#[test]
fn render_writes_a_png_and_ascii() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("room.png");
    let o = aim(&["render", "--env", "MiniGrid-MultiRoom-N6-S6-v0", "--seed", "0", "--out", out.to_str().unwrap(), "--ascii"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(is_png(&out));
    let text = stdout(&o);
    assert_eq!(text.lines().count(), 25);
    assert!(text.contains("GG") && text.contains("WG"), "{text}");
    // Nothing but the PNG is left in the directory (no temporary files).
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn render_refuses_bad_output_names_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("room.jpg");
    let o = aim(&["render", "--env", "MiniGrid-FourRooms-v0", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("expected a file name ending in .png"), "{}", stderr(&o));
    let missing = dir.path().join("no/such/dir/x.png");
    let o = aim(&["render", "--env", "MiniGrid-FourRooms-v0", "--out", missing.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("does not exist"), "{}", stderr(&o));
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    let o = aim(&["render", "--env", "MiniGrid-FourRooms-v0"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn bench_env_reports_json() {
    let o = aim(&["bench", "env", "--env", "MiniGrid-MultiRoom-N6-S6-v0", "--steps", "20000", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(v["steps_per_s"].as_f64().unwrap() > 0.0);
    assert!(v["resets_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["steps"], 20000);
}

#[test]
fn envs_lists_the_registry() {
    let o = aim(&["envs", "--json"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let ids: Vec<&str> = v["envs"].as_array().unwrap().iter().map(|e| e["id"].as_str().unwrap()).collect();
    assert!(ids.contains(&"MiniGrid-MultiRoom-N6-S6-v0"));
    assert!(ids.contains(&"MiniGrid-FourRooms-v0"));
}
