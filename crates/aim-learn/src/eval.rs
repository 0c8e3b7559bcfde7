//! Evaluation: the agent alone, deterministic (mu_r), on held-out seeds.

use aim_envs::{Env, Info, Metrics};

use aim_envs::rng::{splitmix64, Pcg64};

use crate::agent::{encode_obs, Policy, Spaces};
use crate::config::Resolved;
use crate::session::Session;

/// Figures of one evaluation.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalResult {
    pub episodes: u64,
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    pub mean_cost: f64,
    /// Mean route completion at the episode ends, where the environment has it (driving).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub route_completion: Option<f64>,
    /// Share of episodes with a crash into a vehicle or an object (driving).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crash_rate: Option<f64>,
}

/// Runs `episodes` episodes with seeds `seed_start..`, the policy acting alone and greedily.
pub fn evaluate(env: &mut dyn Env, policy: &Policy, spaces: &Spaces, episodes: u64, seed_start: u64) -> Result<EvalResult, aim_envs::EnvError> {
    evaluate_with(env, &mut |s| policy.act(s), spaces, episodes, seed_start)
}

/// [`evaluate`] with the agent's action given by `act` on the encoded observation (a method's
/// own actor, e.g. an ensemble).
pub fn evaluate_with(env: &mut dyn Env, act: &mut dyn FnMut(&[f32]) -> Vec<f32>, spaces: &Spaces, episodes: u64, seed_start: u64) -> Result<EvalResult, aim_envs::EnvError> {
    evaluate_with_stalls(env, act, spaces, episodes, seed_start, STALL_STEPS).map(|(r, _)| r)
}

/// [`evaluate_with`], also returning the share of episodes that stalled ([`StallWatch`] with
/// `stall_steps`).
pub fn evaluate_with_stalls(env: &mut dyn Env, act: &mut dyn FnMut(&[f32]) -> Vec<f32>, spaces: &Spaces, episodes: u64, seed_start: u64, stall_steps: usize) -> Result<(EvalResult, f64), aim_envs::EnvError> {
    evaluate_seeds(env, act, spaces, &in_order(seed_start, episodes), stall_steps)
}

/// The episodes of a run's evaluation: `(seed, times)`. By default each of `eval_episodes`
/// seeds from `eval_seed_start` once. With `eval_draw_from = n` (the AIM authors' evaluation:
/// every episode on a random test map), `eval_episodes` seeds drawn uniformly with replacement
/// from `eval_seed_start..eval_seed_start + n`, by a generator seeded with the run's seed and
/// `at` (the expert-involved steps of the evaluation), so a resumed run draws the same.
pub fn eval_plan(cfg: &Resolved, at: u64) -> Vec<(u64, u64)> {
    let (start, episodes) = (cfg.eval_seed_start, cfg.eval_episodes);
    let Some(n) = cfg.eval_draw_from else {
        return in_order(start, episodes);
    };
    let mut rng = Pcg64::from_seed(splitmix64(splitmix64(cfg.seed ^ 0xE7A1_D4A3) ^ at));
    let mut times = std::collections::BTreeMap::new();
    for _ in 0..episodes {
        *times.entry(start + rng.integers(0, n as i64) as u64).or_insert(0) += 1;
    }
    times.into_iter().collect()
}

/// Each of `episodes` seeds from `start` once.
fn in_order(start: u64, episodes: u64) -> Vec<(u64, u64)> {
    (start..start + episodes).map(|s| (s, 1)).collect()
}

/// Evaluates the agent on the evaluation due now in `session` ([`Session::eval_plan`]).
pub fn evaluate_run(env: &mut dyn Env, act: &mut dyn FnMut(&[f32]) -> Vec<f32>, session: &Session) -> Result<EvalResult, aim_envs::EnvError> {
    evaluate_seeds(env, act, &session.cfg.spaces, &session.eval_plan(), STALL_STEPS).map(|(r, _)| r)
}

/// Runs one episode per `(seed, times)` and counts it `times` times: a seeded reset and a
/// greedy agent make an episode a function of its seed, so a seed drawn twice is run once.
pub fn evaluate_seeds(env: &mut dyn Env, act: &mut dyn FnMut(&[f32]) -> Vec<f32>, spaces: &Spaces, seeds: &[(u64, u64)], stall_steps: usize) -> Result<(EvalResult, f64), aim_envs::EnvError> {
    let (mut successes, mut ret, mut len, mut cost) = (0u64, 0.0, 0u64, 0.0);
    let (mut route, mut crashes, mut stalls): (Option<f64>, u64, u64) = (None, 0, 0);
    let episodes: u64 = seeds.iter().map(|&(_, k)| k).sum();
    for &(seed, k) in seeds {
        let (mut obs, _) = env.reset(Some(seed));
        let (mut crashed, mut watch) = (false, StallWatch::new(stall_steps));
        let (mut e_ret, mut e_len, mut e_cost, mut success) = (0.0, 0u64, 0.0, false);
        loop {
            let a = act(&encode_obs(&obs));
            let step = env.step(&spaces.to_action(&a))?;
            e_ret += step.reward;
            e_cost += step.info.cost;
            e_len += 1;
            watch.observe(&step.info);
            success |= step.info.success;
            if let Metrics::MetaDrive(m) = &step.info.metrics {
                crashed |= m.crash_vehicle || m.crash_object;
            }
            if step.done() {
                if let Metrics::MetaDrive(m) = &step.info.metrics {
                    *route.get_or_insert(0.0) += k as f64 * m.route_completion;
                }
                break;
            }
            obs = step.obs;
        }
        let kf = k as f64;
        (successes, ret, len, cost) = (successes + k * success as u64, ret + kf * e_ret, len + k * e_len, cost + kf * e_cost);
        crashes += k * crashed as u64;
        stalls += k * watch.stalled() as u64;
    }
    let n = episodes.max(1) as f64;
    let r = EvalResult { episodes, success_rate: successes as f64 / n, mean_return: ret / n, mean_length: len as f64 / n, mean_cost: cost / n, crash_rate: route.is_some().then(|| crashes as f64 / n), route_completion: route.map(|r| r / n) };
    Ok((r, stalls as f64 / n))
}

/// Steps in a row standing still, short of the goal, after which an episode counts as stalled.
pub const STALL_STEPS: usize = 100;

/// Watches one episode for a stall: standing still for `limit`+ steps in a row short of the goal
/// (MetaDrive: below 1 km/h; MiniGrid: on one cell, turning counts as standing).
#[derive(Debug, Clone)]
pub struct StallWatch {
    limit: usize,
    still: usize,
    last_pos: Option<(i32, i32)>,
    stalled: bool,
}

impl Default for StallWatch {
    /// The stall rate's watch ([`STALL_STEPS`]).
    fn default() -> Self {
        Self::new(STALL_STEPS)
    }
}

impl StallWatch {
    pub fn new(limit: usize) -> Self {
        Self { limit, still: 0, last_pos: None, stalled: false }
    }

    /// Takes the info of the episode's next step.
    pub fn observe(&mut self, info: &Info) {
        let standing = match &info.metrics {
            Metrics::MetaDrive(m) => m.speed_kmh < 1.0,
            Metrics::MiniGrid(m) => self.last_pos.replace(m.agent_pos) == Some(m.agent_pos),
            _ => false,
        };
        self.still = if standing { self.still + 1 } else { 0 };
        self.stalled |= self.still >= self.limit && !info.success;
    }

    /// Steps the agent has stood still in a row, up to the last observed step.
    pub fn standing_for(&self) -> usize {
        self.still
    }

    /// Whether the episode has stalled so far.
    pub fn stalled(&self) -> bool {
        self.stalled
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::MethodKind;
    use crate::config::TrainConfig;

    fn resolved_on(env: &str, draw_from: Option<u64>, episodes: u64) -> Resolved {
        let mut c = TrainConfig::new(env, MethodKind::Bc);
        (c.eval_draw_from, c.eval_episodes, c.eval_seed_start, c.seed) = (draw_from, episodes, 7, 3);
        c.resolve().unwrap()
    }

    fn resolved(draw_from: Option<u64>, episodes: u64) -> Resolved {
        resolved_on("MiniGrid-MultiRoom-N2-S4-v0", draw_from, episodes)
    }

    #[test]
    fn the_default_plan_runs_each_seed_once_in_order() {
        assert_eq!(eval_plan(&resolved(None, 4), 100), vec![(7, 1), (8, 1), (9, 1), (10, 1)]);
    }

    #[test]
    fn a_drawn_plan_draws_its_episodes_from_the_pool_the_same_at_the_same_step() {
        let cfg = resolved(Some(5), 100);
        let plan = eval_plan(&cfg, 40);
        assert_eq!(plan.iter().map(|&(_, k)| k).sum::<u64>(), 100);
        assert!(plan.iter().all(|&(s, k)| (7..12).contains(&s) && k > 0));
        assert!(plan.windows(2).all(|w| w[0].0 < w[1].0), "{plan:?}");
        // Five seeds, a hundred draws: every one drawn, unevenly.
        assert_eq!(plan.len(), 5);
        assert!(plan.iter().any(|&(_, k)| k != 20), "{plan:?}");
        assert_eq!(eval_plan(&cfg, 40), plan, "the same evaluation draws the same (resume)");
        assert_ne!(eval_plan(&cfg, 50), plan, "each evaluation draws anew");
    }

    #[test]
    fn a_seed_drawn_k_times_counts_k_times() {
        let cfg = resolved_on("MetaDrive-Safe-v0", None, 1);
        let mut env = aim_envs::make_with(cfg.env_id(), &cfg.eval_env).unwrap();
        // Straight ahead at half throttle: episodes differ by map.
        let mut act = |_: &[f32]| vec![0.0, 0.5];
        let one = |env: &mut dyn Env, act: &mut dyn FnMut(&[f32]) -> Vec<f32>, s: u64| evaluate_seeds(env, act, &cfg.spaces, &[(s, 1)], STALL_STEPS).unwrap().0;
        let a = one(&mut *env, &mut act, 0);
        let (s, b) = (1..50).map(|s| (s, one(&mut *env, &mut act, s))).find(|(_, b)| (b.mean_length, b.mean_return) != (a.mean_length, a.mean_return)).expect("two different episodes");
        let (w, _) = evaluate_seeds(&mut *env, &mut act, &cfg.spaces, &[(0, 1), (s, 3)], STALL_STEPS).unwrap();
        assert_eq!(w.episodes, 4);
        let mix = |x: f64, y: f64| (x + 3.0 * y) / 4.0;
        assert!((w.mean_length - mix(a.mean_length, b.mean_length)).abs() < 1e-9);
        assert!((w.mean_return - mix(a.mean_return, b.mean_return)).abs() < 1e-9);
        assert!((w.success_rate - mix(a.success_rate, b.success_rate)).abs() < 1e-9);
    }

    #[test]
    fn a_pool_of_zero_seeds_is_refused() {
        let mut c = TrainConfig::new("MiniGrid-MultiRoom-N2-S4-v0", MethodKind::Bc);
        c.eval_draw_from = Some(0);
        let e = c.resolve().unwrap_err().to_string();
        assert!(e.contains("eval_draw_from"), "{e}");
    }
}
