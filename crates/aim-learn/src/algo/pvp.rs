//! PVP, Proxy Value Propagation (Peng et al. 2023, "Learning from Active Human Involvement
//! through Proxy Value Propagation"), the human-gated baseline of the AIM paper.
//!
//! | symbol | name here |
//! |---|---|
//! | a_r, a_h | `a_r` (agent proposal, stored with each B_h step), `a_h` (expert action) |
//! | B_h, B_r | `learner.human`, `learner.novice` |
//! | Q, its target | `proxy_q`, `target_q` |
//! | gamma, Polyak tau | `cfg.gamma`, `cfg.tau` |
//!
//! The algorithm (`spec/algorithms.md`, "Baselines"):
//! 1. Gate: human-gated, as HG-DAgger and AIM's warm-up (paper Alg. 1, label `humangated_iil`):
//!    the expert watches every step and takes over when f(a_r, a_h) = 1 (paper Eq. 2, label
//!    `expeq`), handing back when it is 0. Every step is expert-involved. Expert steps go to B_h
//!    with the agent's proposal a_r; agent steps, watched or not, go to B_r.
//! 2. After every step, `grad_steps` gradient steps on the proxy value of a balanced minibatch
//!    (half from B_h, half from B_r; PVP's `use_balance_sample`):
//!    J(Q) = E_{B_h}[(Q(s, a_h) - 1)^2 + (Q(s, a_r) + 1)^2]                  (proxy value)
//!         + 1/2 E_{B_h u B_r}[(1 - start) (Q(s, a) - gamma max_a' Q_target(s', a'))^2]  (TD)
//!    The proxy value applies to the intervention steps only (per-sample mask: the B_h rows);
//!    the TD error is masked on the step where a takeover starts (`start`, PVP's
//!    `intervention_start_stop_td`); the TD is reward-free; 1/2 as in PVP's critic loss. Each
//!    gradient step is followed by the Polyak update of the target (target update interval 1).
//! 3. Policy: BC on B_h (paper Eq. 9, label `eq:bcloss`), as every method of the AIM comparison
//!    (`actor = "bc"`, the default).
//!
//! Sign convention: PVP's, as in its paper: Q high means a good action (the expert's gets +1).
//! AIM's Q^I is the opposite (its expert action is labelled -1 and a high value means "ask for
//! help"); the two are not interchangeable.
//!
//! Decisions where neither paper says (`spec/algorithms.md` records the AIM ones):
//! - the bootstrap: max over a' for discrete actions (PVP-DQN), a' = mu_r(s') for continuous ones
//!   ([`QNet::max_q`]); terminal next states do not bootstrap;
//! - the a_r of the proxy value is the one stored at collection time (PVP's `actions_novice`),
//!   not recomputed from the current policy (AIM recomputes it);
//! - while one buffer is empty the whole minibatch comes from the other.
//!
//! The original PVP trains the policy from Q instead of by BC. For discrete actions that is the
//! DQN form, `actor = "q-greedy"`: pi_r(s) = argmax_a Q(s, a), pi_r being replaced by a copy of Q
//! after every update. For continuous actions it is the TD3-style actor, `actor = "td3"`: after
//! the Q steps, `grad_steps` actor steps maximise mean Q(s, mu_r(s)) over states of B_h u B_r
//! through dQ/da (PVP's TD3 actor loss -Q(s, mu(s)), [`crate::nets::PolicyMlp::actor_step`]).
//! The authors' simulated expert took over when the density of a_r
//! under its Gaussian fell below 1 - free_level (0.95); ours are deterministic, so the gate is f.

use super::{Learner, Losses, Method, MethodKind};
use crate::agent::{Policy, QLabel, QNet};
use crate::buffer::{sample_balanced, sample_union, sample_union_marked};
use crate::gate::{action_differs, Control};

/// PVP's hyperparameters; defaults from the AIM paper's PVP tables and PVP's code.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PvpConfig {
    /// gamma of the TD loss (0.99).
    pub gamma: f64,
    /// Polyak coefficient of the target network (0.005).
    pub tau: f64,
    /// Mask the TD error on the step where a takeover starts (PVP: on).
    pub takeover_start_stop_td: bool,
    /// Minibatches half from B_h, half from B_r (PVP: on); off: uniform over B_h u B_r.
    pub balanced: bool,
    /// Clip TD targets to [-1, 1], the label range (AIM's remedy for the max over unlabelled
    /// actions; PVP does not clip).
    pub clip_td: bool,
    /// How pi_r is trained: `bc` on B_h (the AIM comparison), `q-greedy` (discrete only) or
    /// `td3` (continuous only).
    pub actor: PvpActor,
}

/// See [`PvpConfig::actor`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PvpActor {
    /// BC on B_h (paper Eq. 9), as every method of the AIM comparison.
    #[default]
    Bc,
    /// pi_r(s) = argmax_a Q(s, a) (PVP-DQN; discrete actions only).
    QGreedy,
    /// mu_r maximises Q(s, mu_r(s)) through dQ/da (PVP-TD3; continuous actions only).
    Td3,
}

impl Default for PvpConfig {
    fn default() -> Self {
        Self { gamma: 0.99, tau: 0.005, takeover_start_stop_td: true, balanced: true, clip_td: false, actor: PvpActor::Bc }
    }
}

impl PvpConfig {
    /// Checks the `[pvp]` table.
    pub fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.tau) {
            return Err("`pvp.gamma / pvp.tau`: must lie in [0, 1]".into());
        }
        Ok(())
    }
}

/// Weight of the TD term relative to the proxy value (PVP's `0.5 * mse_loss`).
const TD_WEIGHT: f32 = 0.5;

pub struct Pvp {
    pub cfg: PvpConfig,
    /// The simulated human's eps in f(a_r, a_h) (continuous actions).
    pub expert_eps: f32,
    /// The proxy value Q and its target network.
    pub proxy_q: QNet,
    pub target_q: QNet,
}

impl Pvp {
    pub fn new(cfg: PvpConfig, expert_eps: f32, proxy_q: QNet) -> Self {
        let target_q = proxy_q.clone();
        Self { cfg, expert_eps, proxy_q, target_q }
    }

    /// One gradient step on J(Q) (module docs, step 2), then the Polyak update of the target.
    fn proxy_value_step(&mut self, l: &mut Learner) -> f32 {
        let b = l.batch_size;
        let ad = l.spaces.act_dim;
        let (batch, intervention) = if self.cfg.balanced {
            let (batch, from_h) = sample_balanced(&l.human, &l.novice, b, &mut l.rng);
            (batch, (0..b).map(|i| i < from_h).collect::<Vec<bool>>())
        } else {
            sample_union_marked(&l.human, &l.novice, b, &mut l.rng)
        };
        if batch.is_empty() {
            return 0.0;
        }
        let next_max = self.target_q.max_q(&batch.next_obs, &l.policy);
        let w = 1.0 / b as f32;
        let mut labels = Vec::with_capacity(3 * b);
        for i in 0..batch.len() {
            let sample = Sample {
                action: &batch.actions[i * ad..(i + 1) * ad],
                agent_action: &batch.agent_actions[i * ad..(i + 1) * ad],
                intervention: intervention[i],
                td_masked: self.cfg.takeover_start_stop_td && batch.takeover_start[i],
                td_target: td_target(self.cfg.gamma as f32, batch.terminated[i], next_max[i], self.cfg.clip_td),
            };
            labels.extend(pvp_labels(i, &sample, w));
        }
        let loss = self.proxy_q.fit(&batch.obs, &labels);
        self.target_q.soft_update(&self.proxy_q, self.cfg.tau as f32);
        loss
    }

    /// `actor = "td3"`: `grad_steps` steps of the actor loss -mean Q(s, mu_r(s)) over states
    /// of B_h u B_r; returns that loss (None for discrete actions or no data).
    fn actor_steps(&self, l: &mut Learner) -> Option<f32> {
        let (Policy::Mlp(pi), QNet::Mlp(q)) = (&mut l.policy, &self.proxy_q) else { return None };
        let mut total = 0.0;
        for _ in 0..l.grad_steps {
            let batch = sample_union(&l.human, &l.novice, l.batch_size, &mut l.rng);
            if batch.is_empty() {
                return None;
            }
            total -= pi.actor_step(&batch.obs, q);
        }
        Some(total / l.grad_steps as f32)
    }

    /// `actor = "q-greedy"`: pi_r becomes a copy of Q, acting by argmax_a Q(s, a).
    fn copy_q_into_policy(&self, l: &mut Learner) {
        if let QNet::Grid(q) = &self.proxy_q {
            l.policy = Policy::Grid(q.clone());
        }
    }
}

/// One row of a minibatch, as the proxy-value labels need it.
struct Sample<'a> {
    /// The executed action: a_h on a B_h row, a_r on a B_r row.
    action: &'a [f32],
    /// The agent's proposal a_r (on a B_r row equal to `action`).
    agent_action: &'a [f32],
    /// The row is an intervention step (from B_h).
    intervention: bool,
    /// Its TD error is masked (a takeover started on it).
    td_masked: bool,
    td_target: f32,
}

/// The regression labels of one sample: Q(s, a) -> its TD target (weight 1/2 w) unless masked,
/// and on an intervention Q(s, a_h) -> +1 and Q(s, a_r) -> -1 (weight w each).
fn pvp_labels(row: usize, s: &Sample<'_>, w: f32) -> Vec<QLabel> {
    let mut out = Vec::with_capacity(3);
    if !s.td_masked {
        out.push(QLabel { row, action: s.action.to_vec(), target: s.td_target, weight: TD_WEIGHT * w });
    }
    if s.intervention {
        out.push(QLabel { row, action: s.action.to_vec(), target: 1.0, weight: w });
        out.push(QLabel { row, action: s.agent_action.to_vec(), target: -1.0, weight: w });
    }
    out
}

/// The reward-free TD target gamma * max_a' Q_target(s', a'), 0 past a terminal state; clipped to
/// the label range [-1, 1] with `clip`.
fn td_target(gamma: f32, terminated: bool, next_max: f32, clip: bool) -> f32 {
    let y = if terminated { 0.0 } else { gamma * next_max };
    if clip {
        y.clamp(-1.0, 1.0)
    } else {
        y
    }
}

impl Method for Pvp {
    fn kind(&self) -> MethodKind {
        MethodKind::Pvp
    }

    /// Alg. 1: the human observes (s, a_r) and takes over when f(a_r, a_h) = 1; every step is
    /// expert-involved.
    fn gate(&mut self, l: &Learner, _s: &[f32], a_r: &[f32], a_h: &[f32]) -> Control {
        Control { expert_acts: action_differs(a_r, a_h, self.expert_eps, l.spaces.discrete()), expert_involved: true }
    }

    /// After every step: Q on J(Q), then pi_r (BC on B_h, or the copy of Q).
    fn after_step(&mut self, l: &mut Learner, _: Control) -> Losses {
        let mut total = 0.0;
        for _ in 0..l.grad_steps {
            total += self.proxy_value_step(l);
        }
        let proxy_q = Some(total / l.grad_steps as f32);
        let policy = match self.cfg.actor {
            PvpActor::Bc => l.train_policy(),
            PvpActor::QGreedy => {
                self.copy_q_into_policy(l);
                None
            }
            PvpActor::Td3 => self.actor_steps(l),
        };
        Losses { policy, proxy_q }
    }

    fn nets(&self) -> Vec<(&'static str, &QNet)> {
        vec![("proxy_q", &self.proxy_q), ("target_q", &self.target_q)]
    }

    fn nets_mut(&mut self) -> Vec<(&'static str, &mut QNet)> {
        vec![("proxy_q", &mut self.proxy_q), ("target_q", &mut self.target_q)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::Spaces;
    use crate::buffer::{Buffer, Transition};
    use aim_envs::rng::Pcg64;

    fn sample<'a>(action: &'a [f32], agent_action: &'a [f32], intervention: bool, td_masked: bool) -> Sample<'a> {
        Sample { action, agent_action, intervention, td_masked, td_target: 0.25 }
    }

    #[test]
    fn intervention_rows_get_plus_one_for_a_h_and_minus_one_for_a_r() {
        let l = pvp_labels(2, &sample(&[3.0], &[1.0], true, false), 0.5);
        assert_eq!(
            l,
            vec![
                QLabel { row: 2, action: vec![3.0], target: 0.25, weight: 0.25 },
                QLabel { row: 2, action: vec![3.0], target: 1.0, weight: 0.5 },
                QLabel { row: 2, action: vec![1.0], target: -1.0, weight: 0.5 },
            ]
        );
        // The first step of a takeover: proxy value only, its TD error masked.
        let l = pvp_labels(0, &sample(&[3.0], &[1.0], true, true), 0.5);
        assert_eq!(l.iter().map(|q| q.target).collect::<Vec<_>>(), vec![1.0, -1.0]);
        // An agent step: TD only.
        let l = pvp_labels(1, &sample(&[0.2, -0.1], &[0.2, -0.1], false, false), 0.5);
        assert_eq!(l, vec![QLabel { row: 1, action: vec![0.2, -0.1], target: 0.25, weight: 0.25 }]);
    }

    #[test]
    fn td_targets_are_reward_free_and_clipped_on_request() {
        assert!((td_target(0.99, false, 0.5, false) - 0.495).abs() < 1e-7);
        assert_eq!(td_target(0.99, true, 0.5, false), 0.0);
        assert!((td_target(0.99, false, 3.0, false) - 2.97).abs() < 1e-6);
        assert_eq!(td_target(0.99, false, 3.0, true), 1.0);
        assert_eq!(td_target(0.99, false, -3.0, true), -1.0);
    }

    /// B_h: 4 expert steps (a_h = 3, a_r = 1), the first and third starting a takeover; B_r: 6
    /// agent steps (a = 0).
    fn learner() -> Learner {
        let spaces = Spaces { obs_dim: 147, grid_channels: Some(3), n_actions: Some(4), act_dim: 1 };
        let mut rng = Pcg64::from_seed(9);
        let mut grid = || (0..147).map(|_| rng.integers(0, 11) as f32).collect::<Vec<f32>>();
        let (mut human, mut novice) = (Buffer::new(147, 1), Buffer::new(147, 1));
        for k in 0..4 {
            human.push_step(&Transition { obs: grid(), action: vec![3.0], next_obs: grid(), terminated: false, agent_action: vec![1.0] }, k % 2 == 0);
        }
        for k in 0..6 {
            novice.push(&Transition { obs: grid(), action: vec![0.0], next_obs: grid(), terminated: k == 5, agent_action: vec![0.0] });
        }
        let policy = Policy::new(&spaces, 1e-4, 7);
        Learner { spaces, policy, human, novice, rng: Pcg64::from_seed(2), batch_size: 10, grad_steps: 1, schedule: Default::default() }
    }

    #[test]
    fn the_step_regresses_on_the_balanced_batch_labels() {
        // Replay the step's draws and build its labels by hand: half the batch from B_h with
        // +1 / -1 and TD except at takeover starts, half from B_r with TD only.
        let mut l = learner();
        let mut pvp = Pvp::new(PvpConfig::default(), 0.1, QNet::new(&l.spaces, 1e-3, 4));
        let mut rng = l.rng.clone();
        let (batch, from_h) = sample_balanced(&l.human, &l.novice, 10, &mut rng);
        assert_eq!(from_h, 5);
        let next = pvp.target_q.max_q(&batch.next_obs, &l.policy);
        let mut labels = Vec::new();
        let mut masked = 0;
        for i in 0..10 {
            let td = if batch.terminated[i] { 0.0 } else { 0.99 * next[i] };
            if batch.takeover_start[i] {
                masked += 1;
            } else {
                labels.push(QLabel { row: i, action: vec![batch.actions[i]], target: td, weight: 0.05 });
            }
            if i < 5 {
                assert_eq!((batch.actions[i], batch.agent_actions[i]), (3.0, 1.0));
                labels.push(QLabel { row: i, action: vec![3.0], target: 1.0, weight: 0.1 });
                labels.push(QLabel { row: i, action: vec![1.0], target: -1.0, weight: 0.1 });
            } else {
                assert!(!batch.takeover_start[i] && batch.actions[i] == 0.0);
            }
        }
        assert!(masked > 0, "the batch should hold a takeover start");
        let mut expected = pvp.proxy_q.clone();
        let expected_loss = expected.fit(&batch.obs, &labels);
        assert_eq!(pvp.proxy_value_step(&mut l), expected_loss);
        let probe = l.novice.obs.clone();
        assert_eq!(pvp.proxy_q.q(&probe, &[2.0; 6]), expected.q(&probe, &[2.0; 6]));
        assert_eq!(l.rng.state(), rng.state());
    }

    #[test]
    fn q_greedy_acts_by_the_argmax_of_q() {
        let mut l = learner();
        let cfg = PvpConfig { actor: PvpActor::QGreedy, ..PvpConfig::default() };
        let mut pvp = Pvp::new(cfg, 0.1, QNet::new(&l.spaces, 1e-3, 4));
        let losses = pvp.after_step(&mut l, Control { expert_acts: true, expert_involved: true });
        assert!(losses.policy.is_none() && losses.proxy_q.is_some());
        let s = l.human.obs.clone();
        let QNet::Grid(q) = &pvp.proxy_q else { unreachable!() };
        let greedy: Vec<f32> = q.forward(&s).chunks(4).map(|r| crate::nets::Categorical::new(r).argmax() as f32).collect();
        assert_eq!(l.policy.act_batch(&s), greedy);
    }

    #[test]
    fn the_gate_is_human_gated() {
        let l = learner();
        let mut pvp = Pvp::new(PvpConfig::default(), 0.1, QNet::new(&l.spaces, 1e-3, 4));
        let s = &l.human.obs[..147];
        assert_eq!(pvp.gate(&l, s, &[1.0], &[2.0]), Control { expert_acts: true, expert_involved: true });
        assert_eq!(pvp.gate(&l, s, &[2.0], &[2.0]), Control { expert_acts: false, expert_involved: true });
    }
}
