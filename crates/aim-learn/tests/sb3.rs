//! stable-baselines3 zips as experts, against SB3's own answers: the fixtures in
//! `tests/fixtures/sb3/` were written by `scripts/sb3_fixtures.py` (SB3 and torch, run by hand),
//! each a zip and the (observation, `predict` action, distribution parameters) of a few hundred
//! observations. Argmax actions must be equal, means, logits and Q values within 1e-5.

use std::io::Read;
use std::path::{Path, PathBuf};

use aim_envs::{Action, GridObservation, Observation};
use aim_learn::neural_expert::make_expert;
use aim_learn::sb3::{Head, Sb3Policy};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sb3")
}

struct Fixture {
    zip: PathBuf,
    json: serde_json::Value,
}

fn fixture(name: &str) -> Fixture {
    let mut s = String::new();
    flate2::read::GzDecoder::new(std::fs::File::open(dir().join(format!("{name}.json.gz"))).unwrap()).read_to_string(&mut s).unwrap();
    Fixture { zip: dir().join(format!("{name}.zip")), json: serde_json::from_str(&s).unwrap() }
}

fn floats(v: &serde_json::Value) -> Vec<f32> {
    match v {
        serde_json::Value::Array(a) => a.iter().flat_map(floats).collect(),
        x => vec![x.as_f64().unwrap() as f32],
    }
}

/// The observation as an environment of ours would give it.
fn observation(f: &Fixture, flat: &[f32]) -> Observation {
    let shape: Vec<usize> = f.json["obs_shape"].as_array().unwrap().iter().map(|d| d.as_u64().unwrap() as usize).collect();
    if f.json["obs_dtype"] == "uint8" && shape.len() == 3 {
        Observation::Grid(GridObservation { image: flat.iter().map(|&v| v as u8).collect(), width: shape[0], height: shape[1], channels: shape[2], direction: 0 })
    } else {
        Observation::Vector(flat.to_vec())
    }
}

/// `a` within `tol` of `b`, absolute below 1 and relative above; returns the largest
/// absolute difference.
fn close(a: &[f32], b: &[f32], tol: f32, what: &str) -> f32 {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    let mut worst = 0.0f32;
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{what}[{i}]: ours {x}, SB3 {y}");
        worst = worst.max((x - y).abs());
    }
    worst
}

/// Every case of fixture `name`: our network's output and action against SB3's.
fn check(name: &str) -> (Sb3Policy, usize) {
    let f = fixture(name);
    let p = Sb3Policy::load(&f.zip).unwrap_or_else(|e| panic!("{name}: {e}"));
    let cases = f.json["cases"].as_array().unwrap();
    assert!(!cases.is_empty(), "{name}: no cases");
    let mut worst = 0.0f32;
    for (i, c) in cases.iter().enumerate() {
        let x = p.input(&observation(&f, &floats(&c["obs"])));
        let y = p.forward(&x);
        let act = p.act(&x, None);
        let what = format!("{name} case {i}");
        match &p.head {
            Head::Gaussian { log_std, .. } => {
                worst = worst.max(close(&y, &floats(&c["mean"]), 1e-5, &format!("{what} mean")));
                close(log_std, &floats(&c["log_std"]), 1e-7, &format!("{what} log_std"));
                close(&act, &floats(&c["action"]), 1e-5, &format!("{what} action"));
            }
            Head::Categorical => {
                worst = worst.max(close(&y, &floats(&c["logits"]), 1e-5, &format!("{what} logits")));
                assert_eq!(act[0] as u64, c["action"].as_u64().unwrap(), "{what} action");
            }
            Head::QValues { .. } => {
                worst = worst.max(close(&y, &floats(&c["q_values"]), 1e-5, &format!("{what} q_values")));
                assert_eq!(act[0] as u64, c["action"].as_u64().unwrap(), "{what} action");
            }
        }
    }
    eprintln!("{name}: {} cases, actions equal, largest output difference {worst:e}", cases.len());
    (p, cases.len())
}

#[test]
fn ppo_mlp_gaussian_equals_sb3() {
    let (p, n) = check("ppo_mlp_box");
    assert_eq!((p.kind, p.extractor_name, p.n_actions), ("PPO/A2C", "FlattenExtractor", None));
    assert!(n >= 100);
}

#[test]
fn ppo_with_separate_extractors_equals_sb3() {
    check("ppo_mlp_box_noshare");
}

#[test]
fn a2c_relu_with_bounds_equals_sb3() {
    let (p, _) = check("a2c_mlp_box_relu");
    assert_eq!(p.activation, aim_learn::sb3::Activation::Relu);
    match &p.head {
        Head::Gaussian { low, high, .. } => assert_eq!((low.as_slice(), high.as_slice()), (&[-2.0, 0.0][..], &[2.0, 1.0][..])),
        h => panic!("{h:?}"),
    }
}

#[test]
fn ppo_mlp_discrete_on_minigrid_images_equals_sb3() {
    let (p, _) = check("ppo_mlp_discrete_minigrid");
    // SB3 trained it on the transposed (3, 7, 7) image divided by 255.
    assert_eq!(p.obs_shape, vec![3, 7, 7]);
    assert!(p.normalize_images);
}

#[test]
fn dqn_mlp_equals_sb3() {
    check("dqn_mlp_minigrid");
}

#[test]
fn ppo_cnn_equals_sb3() {
    let (p, _) = check("ppo_cnn_minigrid_rgb");
    assert_eq!(p.extractor_name, "NatureCNN");
}

#[test]
fn dqn_cnn_equals_sb3() {
    let (p, _) = check("dqn_cnn_minigrid_rgb");
    assert_eq!((p.kind, p.extractor_name), ("DQN", "NatureCNN"));
}

#[test]
fn a_custom_extractor_is_refused_by_name() {
    let e = Sb3Policy::load(&dir().join("ppo_custom_extractor.zip")).err().unwrap().to_string();
    assert!(e.contains("MinigridCNN") && e.contains("custom class") && e.contains("NatureCNN"), "{e}");
}

#[test]
fn not_an_sb3_zip() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("x.zip");
    std::fs::write(&p, b"hello").unwrap();
    let e = Sb3Policy::load(&p).err().unwrap().to_string();
    assert!(e.contains("x.zip") && e.contains("not a zip"), "{e}");
    let e = Sb3Policy::load(&d.path().join("missing.zip")).err().unwrap().to_string();
    assert!(e.contains("cannot read") && e.contains("missing.zip"), "{e}");
}

#[test]
fn as_experts_of_the_native_environments() {
    let grid = aim_envs::make("MiniGrid-MultiRoom-N4-S5-v0").unwrap();
    let drive = aim_envs::make("MetaDrive-Safe-v0").unwrap();
    let zip = |n: &str| dir().join(format!("{n}.zip")).display().to_string();
    // A MiniGrid policy on MiniGrid, its actions those of the policy on the raw image.
    let mut e = make_expert(&*grid, &format!("sb3:{}", zip("ppo_mlp_discrete_minigrid")), 0).unwrap();
    let mut env = aim_envs::make("MiniGrid-MultiRoom-N4-S5-v0").unwrap();
    let (obs, _) = env.reset(Some(3));
    let p = Sb3Policy::load(Path::new(&zip("ppo_mlp_discrete_minigrid"))).unwrap();
    let want = p.act(&p.input(&obs), None)[0] as usize;
    assert_eq!(e.act(&*env, &obs).unwrap(), Action::Discrete(want));
    // The MetaDrive-shaped policy reads MetaDrive's 259 floats and acts in its box.
    let mut e = make_expert(&*drive, &format!("sb3:{}", zip("ppo_mlp_box")), 0).unwrap();
    let mut env = aim_envs::make("MetaDrive-Safe-v0").unwrap();
    let (obs, _) = env.reset(Some(100));
    match e.act(&*env, &obs).unwrap() {
        Action::Continuous(a) => assert!(a.len() == 2 && a.iter().all(|v| (-1.0..=1.0).contains(v))),
        a => panic!("{a:?}"),
    }
    // Sampled: seeded (the same seed, the same draws), and not the mean.
    let draws = |seed| {
        let mut e = make_expert(&*drive, &format!("sb3-sampled:{}", zip("ppo_mlp_box")), seed).unwrap();
        (0..5).map(|_| e.act(&*env, &obs).unwrap()).collect::<Vec<_>>()
    };
    assert_eq!(draws(1), draws(1));
    assert_ne!(draws(1), draws(2));
    // Wrong observation size, wrong action space: refused, saying which.
    let e = make_expert(&*drive, &format!("sb3:{}", zip("a2c_mlp_box_relu")), 0).err().unwrap().to_string();
    assert!(e.contains("[12]") && e.contains("[259]") && e.contains("MetaDrive-Safe-v0"), "{e}");
    let e = make_expert(&*grid, &format!("sb3:{}", zip("ppo_mlp_box")), 0).err().unwrap().to_string();
    assert!(e.contains("does not fit") && e.contains("MiniGrid-MultiRoom-N4-S5-v0"), "{e}");
    let paper = aim_envs::make_with("MiniGrid-MultiRoom-N4-S5-v0", &aim_envs::registry::MakeOptions { actions: aim_envs::registry::ActionSet::Paper, ..Default::default() }).unwrap();
    let e = make_expert(&*paper, &format!("sb3:{}", zip("dqn_mlp_minigrid")), 0).err().unwrap().to_string();
    assert!(e.contains("Discrete(7)") && e.contains("Discrete(4)"), "{e}");
    assert_eq!(aim_learn::neural_expert::action_set("MiniGrid-MultiRoom-N4-S5-v0", &format!("sb3:{}", zip("dqn_mlp_minigrid"))), Some(aim_envs::registry::ActionSet::Full));
}
