//! Evaluation: the agent alone, deterministic (mu_r), on held-out seeds.

use aim_envs::{Env, Info, Metrics};

use crate::agent::{encode_obs, Policy, Spaces};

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
    let (mut successes, mut ret, mut len, mut cost) = (0u64, 0.0, 0u64, 0.0);
    let (mut route, mut crashes, mut stalls): (Option<f64>, u64, u64) = (None, 0, 0);
    for i in 0..episodes {
        let (mut obs, _) = env.reset(Some(seed_start + i));
        let (mut crashed, mut watch) = (false, StallWatch::new(stall_steps));
        loop {
            let a = act(&encode_obs(&obs));
            let step = env.step(&spaces.to_action(&a))?;
            ret += step.reward;
            cost += step.info.cost;
            len += 1;
            watch.observe(&step.info);
            if step.info.success {
                successes += 1;
            }
            if let Metrics::MetaDrive(m) = &step.info.metrics {
                crashed |= m.crash_vehicle || m.crash_object;
            }
            if step.done() {
                if let Metrics::MetaDrive(m) = &step.info.metrics {
                    *route.get_or_insert(0.0) += m.route_completion;
                }
                crashes += crashed as u64;
                stalls += watch.stalled() as u64;
                break;
            }
            obs = step.obs;
        }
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

    /// Whether the episode has stalled so far.
    pub fn stalled(&self) -> bool {
        self.stalled
    }
}
