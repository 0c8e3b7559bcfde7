//! Conformance: every recorded MiniGrid episode (from the Python package) replays exactly, seeded
//! and transplanted. The recordings live in `fixtures/minigrid/` at the repository root.

use std::path::PathBuf;

use aim_envs::minigrid::fixture::{check_file, collect_files};

#[test]
fn every_fixture_matches_in_both_modes() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/minigrid");
    let files = collect_files(&[root]).expect("fixtures directory");
    assert!(files.len() >= 80, "expected the 80 recorded episodes, found {}", files.len());
    let failures: Vec<String> = files
        .iter()
        .filter_map(|f| check_file(f).err().map(|e| format!("{}: {e}", f.display())))
        .collect();
    assert!(failures.is_empty(), "{} of {} fixtures differ:\n{}", failures.len(), files.len(), failures.join("\n"));
}

fn fixture(rel: &str) -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/minigrid").join(rel);
    std::fs::read_to_string(p).unwrap()
}

/// The replay is not vacuous: a changed reward, image cell or seed is caught and named.
#[test]
fn a_tampered_recording_is_reported() {
    use aim_envs::minigrid::fixture::{check_text, Failure, Mode};
    let text = fixture("MiniGrid-MultiRoom-N6-S6-v0/expert/seed_3.jsonl");
    let last = text.lines().last().unwrap();
    let reward: f64 = serde_json::from_str::<serde_json::Value>(last).unwrap()["reward"].as_f64().unwrap();
    assert!(reward > 0.0);
    let tampered = text.replace(&format!("\"reward\":{reward}"), "\"reward\":0.5");
    assert_ne!(tampered, text);
    match check_text(&tampered) {
        Err(Failure::Mismatch { mode: Mode::Seeded, field, .. }) => assert_eq!(field, "reward"),
        other => panic!("expected a reward mismatch, got {other:?}"),
    }
    let reseeded = text.replacen("\"seed\":3", "\"seed\":4", 1);
    assert!(matches!(check_text(&reseeded), Err(Failure::Mismatch { mode: Mode::Seeded, step: 0, .. })));
}

/// The BFS expert chooses the recorded expert's actions, and reaches the goal.
#[test]
fn bfs_expert_reproduces_the_recorded_expert() {
    use aim_envs::minigrid::{BfsExpert, MiniGrid};
    use aim_envs::{make, Action, Env};
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/minigrid");
    let files = collect_files(&[root]).unwrap();
    let mut expert = BfsExpert::new();
    let mut checked = 0;
    for f in files.iter().filter(|f| f.parent().unwrap().ends_with("expert")) {
        let text = std::fs::read_to_string(f).unwrap();
        let reset: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
        let mut env = make(reset["env_id"].as_str().unwrap()).unwrap();
        env.reset(Some(reset["seed"].as_u64().unwrap()));
        let actions: Vec<usize> = serde_json::from_value(reset["actions"].clone()).unwrap();
        for (t, &recorded) in actions.iter().enumerate() {
            let mg: &MiniGrid = env.unwrapped().downcast_ref().unwrap();
            let ours = expert.act(mg).unwrap() as usize;
            assert_eq!(ours, recorded, "{} step {}", f.display(), t + 1);
            env.step(&Action::Discrete(ours)).unwrap();
        }
        checked += 1;
    }
    assert_eq!(checked, 40);
}
