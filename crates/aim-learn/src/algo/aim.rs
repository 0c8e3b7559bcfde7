//! AIM, the Adaptive Intervention Mechanism: paper Alg. 2 (label `ouralgo`), "Robot-Gated
//! Interactive Imitation Learning with Adaptive Intervention Mechanism" (ICML 2025).
//!
//! | symbol | name here |
//! |---|---|
//! | a_r, a_h | `a_r` (agent proposal), `a_h` (expert action) |
//! | B_h, B_r | `learner.human`, `learner.novice` |
//! | Q^I, its target | `proxy_q`, `target_q` |
//! | beta, eps, delta | `beta`, `eps`, `cfg.delta` |
//! | gamma, Polyak tau | `cfg.gamma`, `cfg.tau` |
//!
//! The algorithm:
//! 1. Warm-up: human-gated IIL (Alg. 1) for n trajectories (`warmup_trajectories`, default 2):
//!    the expert watches every step and takes over when f(a_r, a_h) = 1; pi_r trained on B_h.
//! 2. Initialise Q^I with J = J_AIM + J_TD (Eq. 5, label `eq:qloss`), eps by Eq. 8 (label
//!    `eqswtorobot`), beta by Eq. 6 (label `eqswtohuman`).
//! 3. Loop: if Q^I(s, a_r) > beta (the gate I^r of Eq. 7) the expert takes over and keeps
//!    control until ||a_r - a_h||^2 <= eps (for discrete actions: until a_r = a_h); each takeover
//!    step, including the one on which they agree, goes to B_h and is followed by BC on B_h.
//!    Each agent step goes to B_r and is followed by training Q^I on J. beta is updated after
//!    each demonstration (takeover) and at the end of each episode.
//!
//! Decisions where the paper is silent (`spec/algorithms.md`): for continuous actions the
//! max over a' in J_TD is taken at a' = mu_r(s'); terminal next states do not bootstrap; beta is
//! computed over all of B_r, or a uniform sample of `beta_sample` states when B_r is larger; TD
//! targets are clipped to [-1, 1], the range of the proxy value; the
//! initial Q^I is trained for `q_init_steps` gradient steps (default: `grad_steps` per warm-up
//! step).
//!
//! Differences from the authors' code, available as options (never defaults):
//! 1. The authors trained without J_TD: `td = false` (`--no-td`).
//! 2. They warmed up for a fixed number of expert steps (400 MiniGrid, 200 MetaDrive):
//!    `warmup_steps = Some(n)`.
//! 3. eps recomputed as training goes: `recompute_eps = true` (the paper sets it once).
//! 4. MiniGrid: delta 0.1 (`delta`), seven actions and four stacked frames (env options).

use super::{GateValues, Learner, Losses, Method};
use crate::agent::QNet;
use crate::buffer::{sample_indices, sample_union};
use crate::gate::{action_differs, action_distance, quantile, Control};

/// AIM's hyperparameters; defaults from the paper's tables.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AimConfig {
    /// n: trajectories of human-gated warm-up (paper: n <= 2; default 2).
    pub warmup_trajectories: u64,
    /// Warm up for this many expert-involved steps instead of trajectories (authors' code).
    pub warmup_steps: Option<u64>,
    /// delta: beta is the (1 - delta) quantile of Q^I(s, a_r) over B_r (paper: 0.05).
    pub delta: f64,
    /// gamma of J_TD (paper: 0.99).
    pub gamma: f64,
    /// Polyak coefficient of the target network (0.005).
    pub tau: f64,
    /// Include J_TD in J (the paper does; the authors' code did not).
    pub td: bool,
    /// Recompute eps (Eq. 8) after every takeover instead of once after warm-up.
    pub recompute_eps: bool,
    /// Most B_r states over which beta is computed (a uniform sample beyond).
    pub beta_sample: usize,
    /// Gradient steps of the initial Q^I training; None: grad_steps per warm-up step.
    pub q_init_steps: Option<u64>,
}

impl Default for AimConfig {
    fn default() -> Self {
        Self {
            warmup_trajectories: 2,
            warmup_steps: None,
            delta: 0.05,
            gamma: 0.99,
            tau: 0.005,
            td: true,
            recompute_eps: false,
            beta_sample: 1024,
            q_init_steps: None,
        }
    }
}

/// Where AIM is in Alg. 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
enum Phase {
    /// Human-gated warm-up; counts finished trajectories and steps.
    WarmUp { trajectories: u64, steps: u64 },
    /// Robot-gated; `takeover` is true while the expert keeps control.
    RobotGated { takeover: bool },
}

pub struct Aim {
    pub cfg: AimConfig,
    /// The simulated human's eps in f(a_r, a_h) during the warm-up (continuous actions).
    pub expert_eps: f32,
    /// Q^I and its target network.
    pub proxy_q: QNet,
    pub target_q: QNet,
    phase: Phase,
    /// Switch-to-human threshold (Eq. 6).
    beta: f64,
    /// Switch-to-agent threshold (Eq. 8).
    eps: f64,
    last_q: Option<f64>,
}

impl Aim {
    pub fn new(cfg: AimConfig, expert_eps: f32, proxy_q: QNet) -> Self {
        let target_q = proxy_q.clone();
        Self { cfg, expert_eps, proxy_q, target_q, phase: Phase::WarmUp { trajectories: 0, steps: 0 }, beta: f64::INFINITY, eps: 0.0, last_q: None }
    }

    fn warm_up_done(&self) -> bool {
        match self.phase {
            Phase::WarmUp { trajectories, steps } => match self.cfg.warmup_steps {
                Some(n) => steps >= n,
                None => trajectories >= self.cfg.warmup_trajectories,
            },
            Phase::RobotGated { .. } => false,
        }
    }

    /// Alg. 2, after the warm-up: initialise Q^I with J, then eps by Eq. 8 and beta by Eq. 6.
    fn finish_warm_up(&mut self, l: &mut Learner) -> Losses {
        let Phase::WarmUp { steps, .. } = self.phase else { unreachable!() };
        let n = self.cfg.q_init_steps.unwrap_or(steps * l.grad_steps as u64).max(1);
        let mut total = 0.0;
        for _ in 0..n {
            total += self.proxy_q_step(l);
        }
        self.eps = switch_to_agent_threshold(l);
        self.beta = self.switch_to_human_threshold(l);
        self.phase = Phase::RobotGated { takeover: false };
        Losses { policy: None, proxy_q: Some(total / n as f32) }
    }

    /// One gradient step on J = J_AIM + J_TD (Eq. 5), then the Polyak update of the target.
    ///
    /// J_AIM (Eq. 3, label `eqlaim`) = E_{B_h}[(Q(s, a_h) + 1)^2]
    ///                               + E_{B_h, a_r = pi_r(s)}[f(a_r, a_h) (Q(s, a_r) - 1)^2]
    /// J_TD (Eq. 4, label `eq:td-loss`) = E_{B_h u B_r}[(Q(s, a) - gamma max_a' Q_target(s', a'))^2]
    fn proxy_q_step(&mut self, l: &mut Learner) -> f32 {
        if l.human.is_empty() {
            return 0.0;
        }
        let b = l.batch_size;
        let discrete = l.spaces.discrete();
        let human = l.human.sample(b, &mut l.rng);
        // a_r recomputed from the current policy (easy to miss: not the stored proposal).
        let a_r = l.policy.act_batch(&human.obs);
        let ad = l.spaces.act_dim;
        let w = 1.0 / b as f32;
        let mut obs = human.obs.clone();
        let mut actions = human.actions.clone();
        let mut targets = vec![-1.0; b];
        let mut weights = vec![w; b];
        // Second term: label +1 where the agent's action differs from the expert's (mask f).
        obs.extend_from_slice(&human.obs);
        actions.extend_from_slice(&a_r);
        for i in 0..b {
            let f = action_differs(&a_r[i * ad..(i + 1) * ad], &human.actions[i * ad..(i + 1) * ad], self.eps as f32, discrete);
            targets.push(1.0);
            weights.push(if f { w } else { 0.0 });
        }
        if self.cfg.td {
            let td = sample_union(&l.human, &l.novice, b, &mut l.rng);
            let next_max = self.target_q.max_q(&td.next_obs, &l.policy);
            for i in 0..td.len() {
                let bootstrap = if td.terminated[i] { 0.0 } else { next_max[i] };
                // The proxy value lives in [-1, 1] (its labels are -1 and +1 and J_TD has no
                // reward), so the bootstrap target is projected onto it; without this the max
                // over unlabelled actions feeds back and Q^I diverges (measured: beta 1e6).
                targets.push((self.cfg.gamma as f32 * bootstrap).clamp(-1.0, 1.0));
                weights.push(w);
            }
            obs.extend_from_slice(&td.obs);
            actions.extend_from_slice(&td.actions);
        }
        let loss = self.proxy_q.regression_step(&obs, &actions, &targets, &weights);
        self.target_q.soft_update(&self.proxy_q, self.cfg.tau as f32);
        loss
    }

    /// beta (Eq. 6, label `eqswtohuman`): the (1 - delta) quantile of Q^I(s, pi_r(s)), s in B_r.
    fn switch_to_human_threshold(&mut self, l: &mut Learner) -> f64 {
        let n = l.novice.len();
        if n == 0 {
            return f64::INFINITY; // no agent data yet: never ask (the warm-up had no agent step)
        }
        let idx: Vec<usize> = if n <= self.cfg.beta_sample { (0..n).collect() } else { sample_indices(n, self.cfg.beta_sample, &mut l.rng) };
        let s = l.novice.obs_rows(&idx);
        let q = self.proxy_q.q(&s, &l.policy.act_batch(&s));
        quantile(&q, 1.0 - self.cfg.delta).map(f64::from).unwrap_or(f64::INFINITY)
    }
}

/// eps (Eq. 8, label `eqswtorobot`) = E_{(s, a_h) in B_h}[||pi_r(s) - a_h||^2] (for discrete
/// actions: the rate of disagreement).
fn switch_to_agent_threshold(l: &Learner) -> f64 {
    if l.human.is_empty() {
        return 0.0;
    }
    let a_r = l.policy.act_batch(&l.human.obs);
    let ad = l.spaces.act_dim;
    let discrete = l.spaces.discrete();
    let total: f64 = (0..l.human.len())
        .map(|i| action_distance(&a_r[i * ad..(i + 1) * ad], &l.human.actions[i * ad..(i + 1) * ad], discrete) as f64)
        .sum();
    total / l.human.len() as f64
}

impl Method for Aim {
    fn name(&self) -> &'static str {
        "aim"
    }

    fn gate(&mut self, l: &Learner, s: &[f32], a_r: &[f32], a_h: &[f32], expert_in_control: bool) -> Control {
        let discrete = l.spaces.discrete();
        match self.phase {
            // Alg. 1 during the warm-up: the expert watches and takes over when f(a_r, a_h) = 1.
            Phase::WarmUp { .. } => Control { expert_acts: action_differs(a_r, a_h, self.expert_eps, discrete), expert_involved: true },
            Phase::RobotGated { takeover } => {
                let q = self.proxy_q.q(s, a_r)[0] as f64;
                self.last_q = Some(q);
                // Alg. 2: a takeover continues from the previous step, or starts when
                // Q^I(s, a_r) > beta (the switch-to-human gate I^r, Eq. 7).
                let expert_acts = (takeover && expert_in_control) || q > self.beta;
                if expert_acts {
                    // ...until ||a_r - a_h||^2 <= eps: the agreeing step is still the expert's.
                    let agree = !action_differs(a_r, a_h, self.eps as f32, discrete);
                    self.phase = Phase::RobotGated { takeover: !agree };
                }
                Control { expert_acts, expert_involved: expert_acts }
            }
        }
    }

    fn after_step(&mut self, l: &mut Learner, control: Control) -> Losses {
        match &mut self.phase {
            Phase::WarmUp { steps, .. } => {
                *steps += 1;
                let mut losses = Losses { policy: l.train_policy(), proxy_q: None };
                if self.cfg.warmup_steps.is_some() && self.warm_up_done() {
                    losses.proxy_q = self.finish_warm_up(l).proxy_q;
                }
                losses
            }
            Phase::RobotGated { takeover } => {
                if control.expert_acts {
                    // Alg. 2: "Train pi_r on B_h with the loss function Eq. 9".
                    let demonstration_ended = !*takeover;
                    let policy = l.train_policy();
                    if demonstration_ended {
                        // "After each human demonstration, AIM updates beta" (Sec. 4.3).
                        self.beta = self.switch_to_human_threshold(l);
                        if self.cfg.recompute_eps {
                            self.eps = switch_to_agent_threshold(l);
                        }
                    }
                    Losses { policy, proxy_q: None }
                } else {
                    // Alg. 2: "Train Q^I with the loss function J".
                    let mut total = 0.0;
                    for _ in 0..l.grad_steps {
                        total += self.proxy_q_step(l);
                    }
                    Losses { policy: None, proxy_q: Some(total / l.grad_steps as f32) }
                }
            }
        }
    }

    fn after_episode(&mut self, l: &mut Learner) -> Losses {
        match &mut self.phase {
            Phase::WarmUp { trajectories, .. } => {
                *trajectories += 1;
                if self.cfg.warmup_steps.is_none() && self.warm_up_done() {
                    return self.finish_warm_up(l);
                }
                Losses::default()
            }
            Phase::RobotGated { takeover } => {
                *takeover = false;
                // beta kept current as Q^I trains on agent steps: also at every episode end.
                self.beta = self.switch_to_human_threshold(l);
                Losses::default()
            }
        }
    }

    fn in_warm_up(&self) -> bool {
        matches!(self.phase, Phase::WarmUp { .. })
    }

    fn gate_values(&self) -> GateValues {
        match self.phase {
            Phase::WarmUp { .. } => GateValues::default(),
            Phase::RobotGated { .. } => GateValues { beta: Some(self.beta), eps: Some(self.eps), last_q: self.last_q },
        }
    }

    fn state(&self) -> serde_json::Value {
        serde_json::json!({ "phase": self.phase, "beta": self.beta, "eps": self.eps, "last_q": self.last_q })
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<(), String> {
        self.phase = serde_json::from_value(state["phase"].clone()).map_err(|e| format!("aim phase: {e}"))?;
        self.beta = state["beta"].as_f64().unwrap_or(f64::INFINITY);
        self.eps = state["eps"].as_f64().ok_or("aim eps missing")?;
        self.last_q = state["last_q"].as_f64();
        Ok(())
    }

    fn nets(&self) -> Vec<(&'static str, &QNet)> {
        vec![("proxy_q", &self.proxy_q), ("target_q", &self.target_q)]
    }

    fn nets_mut(&mut self) -> Vec<(&'static str, &mut QNet)> {
        vec![("proxy_q", &mut self.proxy_q), ("target_q", &mut self.target_q)]
    }
}
