//! Every registered environment against the [`Env`] contract of the crate documentation, as
//! Gymnasium's `check_env` does: the spaces, observations inside the observation space, sampled
//! actions accepted, seeding (`reset(Some(seed))` reproduces an episode whatever came before,
//! `reset(None)` continues the generator's stream), `terminated` and `truncated` (the time limit
//! truncates and does not terminate), what happens after the end of an episode, and invalid
//! actions (an error, the environment unchanged), plus the driving environment's documented
//! clipping of out-of-range and NaN actions.
//!
//! Each id runs as built by [`aim_envs::make`] and with the options the AIM experiments train
//! and evaluate with (MiniGrid's four paper actions, also with a frame stack; MetaDrive's train
//! and test splits, where it has them).

use aim_envs::metadrive::env::Split;
use aim_envs::registry::{self, ActionSet, MakeOptions};
use aim_envs::rng::splitmix64;
use aim_envs::{Action, Dtype, Env, EnvError, Info, Observation, Space, Step};

/// Steps of the fixed action sequences.
const STEPS: usize = 40;
/// Seeds tried for variety between seeds.
const SEEDS: [u64; 6] = [0, 1, 2, 3, 1000, 123_456_789];

/// The one registered id with a single scenario: every seed gives the same start.
const SINGLE_SCENARIO: &str = "MetaDrive-Toy-v0";

/// One environment under test: a name for the messages and how to build it.
struct Case {
    name: String,
    id: &'static str,
    options: MakeOptions,
    /// MiniGrid (discrete actions, grid images) rather than the driving environment.
    grid: bool,
}

impl Case {
    fn make(&self) -> Box<dyn Env> {
        registry::make_with(self.id, &self.options).unwrap_or_else(|e| panic!("{}: {e}", self.name))
    }

    /// Whether different seeds should give different starts.
    fn has_variety(&self) -> bool {
        self.id != SINGLE_SCENARIO
    }
}

/// Every registered id as [`aim_envs::make`] builds it, then with the experiments' options.
fn cases() -> Vec<Case> {
    let mut out = Vec::new();
    for id in registry::ids() {
        let env = aim_envs::make(id).unwrap_or_else(|e| panic!("{id}: {e}"));
        assert_eq!(env.id(), id);
        let grid = matches!(env.action_space(), Space::Discrete { .. });
        let mut push = |tag: &str, options: MakeOptions| {
            out.push(Case { name: format!("{id} ({tag})"), id, options, grid });
        };
        push("make", MakeOptions::default());
        if grid {
            let paper = MakeOptions { actions: ActionSet::Paper, ..MakeOptions::default() };
            push("paper actions", paper.clone());
            push("paper actions, 3 frames", MakeOptions { frame_stack: 3, ..paper });
        } else {
            // The train split is the default; the test split where the environment has splits.
            let test = MakeOptions { split: Some(Split::Test), ..MakeOptions::default() };
            if registry::make_with(id, &test).is_ok() {
                push("test split", test);
            }
        }
    }
    assert!(out.len() > registry::ids().len());
    out
}

/// A generator for the test's own choices.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(1);
        splitmix64(self.0)
    }

    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// An action sampled from `space`; boxes sometimes give their exact bounds.
fn sample(space: &Space, rng: &mut Rng) -> Action {
    match space {
        Space::Discrete { n } => Action::Discrete((rng.next() % *n as u64) as usize),
        Space::Box { low, high, .. } => Action::Continuous(
            (0..space.flat_dim())
                .map(|_| match rng.next() % 8 {
                    0 => *low,
                    1 => *high,
                    _ => (low + (high - low) * rng.unit()).clamp(*low, *high),
                })
                .collect(),
        ),
    }
}

fn sequence(space: &Space, seed: u64, n: usize) -> Vec<Action> {
    let mut rng = Rng(seed);
    (0..n).map(|_| sample(space, &mut rng)).collect()
}

/// Panics unless `obs` lies in `space`: grid images for `u8` boxes of shape
/// `[width, height, channels]`, float vectors for `f32` boxes, every element within the bounds.
fn assert_in_space(name: &str, space: &Space, obs: &Observation) {
    let Space::Box { shape, low, high, dtype } = space else {
        panic!("{name}: observation space {space} is not a box");
    };
    match (dtype, obs) {
        (Dtype::U8, Observation::Grid(g)) => {
            assert_eq!(shape, &vec![g.width, g.height, g.channels], "{name}: grid shape against {space}");
            assert_eq!(g.image.len(), space.flat_dim(), "{name}: image size against {space}");
            assert!(g.direction < 4, "{name}: direction {}", g.direction);
            if let Some(b) = g.image.iter().find(|&&b| (b as f32) < *low || (b as f32) > *high) {
                panic!("{name}: image value {b} outside {space}");
            }
        }
        (Dtype::F32, Observation::Vector(v)) => {
            assert_eq!(v.len(), space.flat_dim(), "{name}: vector size against {space}");
            if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !(**x >= *low && **x <= *high)) {
                panic!("{name}: observation[{i}] = {x} outside {space}");
            }
        }
        (_, obs) => panic!("{name}: observation {obs:?} does not match {space}"),
    }
    assert_eq!(obs.to_f32().len(), space.flat_dim(), "{name}: flattened observation size");
}

/// The per-step invariants: the observation in its space, a finite reward, a finite non-negative
/// cost, success only on a terminal step.
fn assert_step(name: &str, space: &Space, step: &Step) {
    assert_in_space(name, space, &step.obs);
    assert!(step.reward.is_finite(), "{name}: reward {}", step.reward);
    assert_info(name, &step.info);
    if step.info.success {
        assert!(step.terminated, "{name}: success on a step that does not terminate");
    }
    assert_eq!(step.done(), step.terminated || step.truncated);
}

fn assert_info(name: &str, info: &Info) {
    assert!(info.cost.is_finite() && info.cost >= 0.0, "{name}: cost {}", info.cost);
}

/// Steps `env` through `actions`, resetting with `reset(None)` at episode ends; returns the steps
/// and the observations of those resets.
fn rollout(name: &str, env: &mut dyn Env, actions: &[Action]) -> Vec<(Step, Option<Observation>)> {
    let space = env.observation_space();
    let mut out = Vec::with_capacity(actions.len());
    for a in actions {
        let step = env.step(a).unwrap_or_else(|e| panic!("{name}: sampled action {a} refused: {e}"));
        assert_step(name, &space, &step);
        let reset = step.done().then(|| {
            let (obs, info) = env.reset(None);
            assert_in_space(name, &space, &obs);
            assert_info(name, &info);
            obs
        });
        out.push((step, reset));
    }
    out
}

#[test]
fn spaces_are_well_formed_and_stable() {
    for case in cases() {
        let name = &case.name;
        let mut env = case.make();
        assert_eq!(env.id(), case.id, "{name}: id");
        assert!(env.max_episode_steps() > 0, "{name}: max_episode_steps");
        let (obs_space, act_space) = (env.observation_space(), env.action_space());
        match &obs_space {
            Space::Box { shape, low, high, .. } => {
                assert!(!shape.is_empty() && shape.iter().all(|&d| d > 0), "{name}: shape {shape:?}");
                assert!(low.is_finite() && high.is_finite() && low < high, "{name}: {obs_space}");
            }
            Space::Discrete { .. } => panic!("{name}: discrete observations are not supported by the learners"),
        }
        match &act_space {
            Space::Discrete { n } => assert!(*n > 0, "{name}: {act_space}"),
            Space::Box { shape, low, high, dtype } => {
                assert!(!shape.is_empty() && shape.iter().all(|&d| d > 0), "{name}: shape {shape:?}");
                assert!(low.is_finite() && high.is_finite() && low < high, "{name}: {act_space}");
                assert_eq!(*dtype, Dtype::F32, "{name}: continuous actions are f32");
            }
        }
        for seed in [0, 5] {
            env.reset(Some(seed));
            assert_eq!(env.observation_space(), obs_space, "{name}: observation space changed at reset");
            assert_eq!(env.action_space(), act_space, "{name}: action space changed at reset");
            env.step(&sequence(&act_space, seed, 1)[0]).unwrap();
            assert_eq!(env.observation_space(), obs_space, "{name}: observation space changed at a step");
        }
    }
}

#[test]
fn sampled_actions_are_in_the_space_and_accepted() {
    for case in cases() {
        let name = &case.name;
        let mut env = case.make();
        let space = env.action_space();
        let actions = sequence(&space, 11, 4 * STEPS);
        for a in &actions {
            assert!(space.contains(a), "{name}: sampled {a} not in {space}");
        }
        let (obs, info) = env.reset(Some(3));
        assert_in_space(name, &env.observation_space(), &obs);
        assert_info(name, &info);
        assert!(!info.success, "{name}: success at reset");
        rollout(name, &mut *env, &actions);
    }
}

#[test]
fn same_seed_same_trajectory_whatever_came_before() {
    for case in cases() {
        let name = &case.name;
        let (mut a, mut b) = (case.make(), case.make());
        let actions = sequence(&a.action_space(), 21, STEPS);
        // `b` has a history (another seed, some steps) before it is reseeded.
        b.reset(Some(99));
        rollout(name, &mut *b, &actions[..STEPS / 2]);
        for seed in [4, 17] {
            let (ra, rb) = (a.reset(Some(seed)), b.reset(Some(seed)));
            assert_eq!(ra, rb, "{name}: reset(Some({seed})) differs between two environments");
            let (ta, tb) = (rollout(name, &mut *a, &actions), rollout(name, &mut *b, &actions));
            for (t, (sa, sb)) in ta.iter().zip(&tb).enumerate() {
                assert_eq!(sa, sb, "{name}: seed {seed}, step {t} differs for the same actions");
            }
        }
    }
}

#[test]
fn different_seeds_give_different_starts() {
    for case in cases().into_iter().filter(Case::has_variety) {
        let mut env = case.make();
        let first = env.reset(Some(SEEDS[0])).0;
        let differs = SEEDS[1..].iter().any(|&s| env.reset(Some(s)).0 != first);
        assert!(differs, "{}: seeds {SEEDS:?} all give the same observation", case.name);
    }
}

#[test]
fn reset_without_seed_continues_the_stream() {
    for case in cases() {
        let name = &case.name;
        let (mut a, mut b) = (case.make(), case.make());
        let start = a.reset(Some(8)).0;
        b.reset(Some(8));
        let mut unseeded = Vec::new();
        for k in 0..4 {
            let (oa, ob) = (a.reset(None), b.reset(None));
            assert_eq!(oa, ob, "{name}: unseeded reset {k} after reset(Some(8)) differs between two environments");
            assert_in_space(name, &a.observation_space(), &oa.0);
            unseeded.push(oa.0);
        }
        if case.has_variety() {
            // The stream moves on: not every unseeded reset repeats the seeded one.
            assert!(unseeded.iter().any(|o| *o != start), "{name}: reset(None) repeats reset(Some(8))");
        }
        // A never-seeded environment seeds itself (OS entropy) and works.
        let mut c = case.make();
        let (obs, _) = c.reset(None);
        assert_in_space(name, &c.observation_space(), &obs);
        c.step(&sequence(&c.action_space(), 1, 1)[0]).unwrap();
    }
}

/// An action that never reaches the goal: MiniGrid turns left in place (action 0 in both action
/// sets), the car brakes fully where it spawned.
fn idle_action(case: &Case) -> Action {
    if case.grid {
        Action::Discrete(0)
    } else {
        Action::Continuous(vec![0.0, -1.0])
    }
}

#[test]
fn the_time_limit_truncates_and_does_not_terminate() {
    for case in cases() {
        let name = &case.name;
        let mut env = case.make();
        let space = env.observation_space();
        let (idle, max) = (idle_action(&case), env.max_episode_steps());
        let start = env.reset(Some(2));
        for t in 1..=max {
            let step = env.step(&idle).unwrap();
            assert_step(name, &space, &step);
            assert!(!step.terminated, "{name}: idling terminated at step {t} of {max}");
            assert!(!step.info.success, "{name}: success while idling");
            assert_eq!(step.truncated, t == max, "{name}: truncated at step {t} of {max}");
        }
        // Past the end the contract says "call reset next"; stepping on anyway must not panic,
        // and an accepted step stays past the time limit.
        for _ in 0..3 {
            if let Ok(step) = env.step(&idle) {
                assert!(step.truncated, "{name}: a step past the time limit is not truncated");
            }
        }
        // A reset starts over exactly.
        assert_eq!(env.reset(Some(2)), start, "{name}: reset after the time limit differs from the first");
        let step = env.step(&idle).unwrap();
        assert!(!step.done(), "{name}: the first step after a reset is done");
    }
}

#[test]
fn stepping_before_the_first_reset_does_not_panic() {
    for case in cases() {
        let mut env = case.make();
        let a = sequence(&env.action_space(), 5, 1).remove(0);
        // Not defined by the contract (reset first); an error or a step, but no panic.
        let _ = env.step(&a);
        let (obs, _) = env.reset(Some(1));
        assert_in_space(&case.name, &env.observation_space(), &obs);
    }
}

/// Actions outside `space`: the wrong variant, an index past the end, the wrong length.
fn invalid_actions(space: &Space) -> Vec<Action> {
    match space {
        Space::Discrete { n } => vec![
            Action::Discrete(*n),
            Action::Discrete(n + 1),
            Action::Discrete(usize::MAX),
            Action::Continuous(vec![0.0]),
            Action::Continuous(vec![]),
        ],
        Space::Box { .. } => {
            let d = space.flat_dim();
            vec![
                Action::Discrete(0),
                Action::Continuous(vec![]),
                Action::Continuous(vec![0.0; d - 1]),
                Action::Continuous(vec![0.0; d + 1]),
                Action::Continuous(vec![f32::NAN; 2 * d]),
            ]
        }
    }
}

#[test]
fn invalid_actions_are_errors_and_change_nothing() {
    for case in cases() {
        let name = &case.name;
        let (mut a, mut b) = (case.make(), case.make());
        let space = a.action_space();
        let bad = invalid_actions(&space);
        let good = sequence(&space, 31, 10);
        assert_eq!(a.reset(Some(6)), b.reset(Some(6)));
        for g in &good {
            // `a` is offered every invalid action before each valid one; `b` only the valid ones.
            for x in &bad {
                assert!(!space.contains(x), "{name}: {x} should be outside {space}");
                match a.step(x) {
                    Err(EnvError::InvalidAction { env, action, space: s }) => {
                        assert_eq!(env, case.id, "{name}: the error names the environment");
                        assert_eq!(action, x.to_string());
                        assert_eq!(s, space.to_string());
                    }
                    Err(e) => panic!("{name}: {x} gave {e}, not InvalidAction"),
                    Ok(_) => panic!("{name}: invalid action {x} accepted"),
                }
            }
            let (sa, sb) = (a.step(g).unwrap(), b.step(g).unwrap());
            assert_eq!(sa, sb, "{name}: an invalid action changed the environment");
            if sa.done() {
                assert_eq!(a.reset(None), b.reset(None));
            }
        }
    }
}

/// The driving environment clips each action value to [-1, 1] and reads NaN as 0 (MetaDrive's
/// behaviour, `metadrive::env` step 1), rather than refusing values outside the box.
#[test]
fn metadrive_clips_out_of_range_and_nan_actions() {
    let pairs: [([f32; 2], [f32; 2]); 5] = [
        ([5.0, -3.0], [1.0, -1.0]),
        ([-1.5, 1.0001], [-1.0, 1.0]),
        ([f32::INFINITY, f32::NEG_INFINITY], [1.0, -1.0]),
        ([f32::NAN, 0.5], [0.0, 0.5]),
        ([0.3, f32::NAN], [0.3, 0.0]),
    ];
    let mut checked = 0;
    for case in cases().into_iter().filter(|c| !c.grid) {
        let name = &case.name;
        let (mut a, mut b) = (case.make(), case.make());
        assert_eq!(a.reset(Some(101)), b.reset(Some(101)));
        for t in 0..STEPS {
            let (raw, clipped) = pairs[t % pairs.len()];
            let (sa, sb) = (a.step(&Action::Continuous(raw.to_vec())), b.step(&Action::Continuous(clipped.to_vec())));
            let (sa, sb) = (sa.unwrap_or_else(|e| panic!("{name}: {raw:?} refused: {e}")), sb.unwrap());
            assert_eq!(sa, sb, "{name}: step {t}: {raw:?} does not act as {clipped:?}");
            if sa.done() {
                assert_eq!(a.reset(None), b.reset(None));
            }
        }
        checked += 1;
    }
    assert!(checked >= 2, "no driving environment registered");
}
