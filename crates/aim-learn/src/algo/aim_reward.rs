//! "AIM - reward", the ablation of paper Table 4 (label `ablation-mdrive-2000`, Sec. "Ablation
//! Studies"): instead of labelling Q^I (J_AIM, Eq. 3, label `eqlaim`), rewards are given at
//! interventions and Q^I is learned by TD alone, Q(s, a) -> r + gamma max_a' Q_target(s', a').
//! Everything else is AIM's ([`super::aim`]): the warm-up, the gate Q^I(s, a_r) > beta (Eq. 7),
//! beta (Eq. 6), eps (Eq. 8), the BC policy (Eq. 9), the target network and its Polyak update.
//!
//! Sign convention: the paper writes r(s, a_h) = +1 and r(s, a_r) = -1 (PVP's convention: a high
//! value is good). AIM's Q^I is the other way round: high means "the expert would intervene",
//! and the gate asks for help when Q^I > beta. To keep that gate, the rewards here are the
//! paper's negated: r(s, a_h) = [`R_HUMAN`] = -1, r(s, a_r) = [`R_AGENT`] = +1.
//!
//! The rewarded pairs are the ones J_AIM labels:
//! 1. every B_h transition (s, a_h, s') ("at any intervention": every B_h step is one), r = -1;
//! 2. (s, a_r) with a_r = pi_r(s) recomputed from the current policy, where f(a_r, a_h) = 1,
//!    r = +1. a_r was never executed at s, so its successor is unknown: it bootstraps from the
//!    s' that a_h reached (a decision of ours; the paper does not say);
//! 3. B_r transitions carry no reward (r = 0), as in AIM's J_TD.
//!
//! The loss keeps AIM's two minibatches, with J_AIM's labels replaced by reward targets: the pairs
//! 1 and 2 of a B_h minibatch, plus (with `td`, the default) the TD of a minibatch of B_h u B_r
//! (rewards 1 and 3). `td = false` leaves the B_h pairs alone.
//!
//! Targets: y = r + gamma * bootstrap, no bootstrap past a terminal state; the bootstrap is
//! AIM's (max over a' for discrete actions, or a' = mu_r(s'); `td_bootstrap`). They are projected
//! onto [-1/(1 - gamma), 1/(1 - gamma)], the range of a discounted sum of rewards in [-1, 1]: the
//! counterpart of AIM's clip to its label range [-1, 1] (the max over unlabelled actions feeds
//! back either way).

use super::aim::Aim;
use super::Learner;
use crate::agent::QLabel;
use crate::buffer::sample_union_marked;
use crate::gate::action_differs;

/// r(s, a_h) at an intervention, in AIM's sign convention (the paper's +1).
pub const R_HUMAN: f32 = -1.0;
/// r(s, a_r) at an intervention where the agent's action differs (the paper's -1).
pub const R_AGENT: f32 = 1.0;

/// The rewards of one B_h sample: r(s, a_h), and r(s, a_r) where f(a_r, a_h) = 1.
fn intervention_rewards(a_h: &[f32], a_r: &[f32], eps: f32, discrete: bool) -> (f32, Option<f32>) {
    (R_HUMAN, action_differs(a_r, a_h, eps, discrete).then_some(R_AGENT))
}

/// y = r + gamma * bootstrap (0 past a terminal state), projected onto +-1/(1 - gamma).
fn reward_td_target(gamma: f32, reward: f32, terminated: bool, next_max: f32) -> f32 {
    let bootstrap = if terminated { 0.0 } else { next_max };
    let bound = 1.0 / (1.0 - gamma);
    (reward + gamma * bootstrap).clamp(-bound, bound)
}

/// One gradient step of the reward-labelled TD loss on Q^I, then the Polyak update of the target
/// (what [`Aim`] runs in place of J = J_AIM + J_TD: `MethodKind::AimReward` passes it in with
/// [`Aim::with_objective`]).
pub fn reward_td_step(aim: &mut Aim, l: &mut Learner) -> f32 {
    if l.human.is_empty() {
        return 0.0;
    }
    let b = l.batch_size;
    let ad = l.spaces.act_dim;
    let discrete = l.spaces.discrete();
    let gamma = aim.cfg.gamma as f32;
    let w = 1.0 / b as f32;
    // 1 and 2: the intervention pairs of a B_h minibatch, a_r recomputed from the current policy.
    let human = l.human.sample(b, &mut l.rng);
    let a_r = l.policy.act_batch(&human.obs);
    let next_max = aim.bootstrap(&human.next_obs, l);
    let mut labels = Vec::with_capacity(3 * b);
    for i in 0..b {
        let (a_h, a_ri) = (&human.actions[i * ad..(i + 1) * ad], &a_r[i * ad..(i + 1) * ad]);
        let (r_h, r_r) = intervention_rewards(a_h, a_ri, aim.eps as f32, discrete);
        let target = |r| reward_td_target(gamma, r, human.terminated[i], next_max[i]);
        labels.push(QLabel { row: i, action: a_h.to_vec(), target: target(r_h), weight: w });
        if let Some(r) = r_r {
            labels.push(QLabel { row: i, action: a_ri.to_vec(), target: target(r), weight: w });
        }
    }
    let mut obs = human.obs;
    // 1 and 3: TD on B_h u B_r, each transition with its reward.
    if aim.cfg.td {
        let (td, from_human) = sample_union_marked(&l.human, &l.novice, b, &mut l.rng);
        let next_max = aim.bootstrap(&td.next_obs, l);
        for i in 0..td.len() {
            let r = if from_human[i] { R_HUMAN } else { 0.0 };
            let target = reward_td_target(gamma, r, td.terminated[i], next_max[i]);
            labels.push(QLabel { row: b + i, action: td.actions[i * ad..(i + 1) * ad].to_vec(), target, weight: w });
        }
        obs.extend_from_slice(&td.obs);
    }
    let loss = aim.proxy_q.fit(&obs, &labels);
    aim.target_q.soft_update(&aim.proxy_q, aim.cfg.tau as f32);
    loss
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::{Policy, QNet, Spaces};
    use crate::algo::aim::AimConfig;
    use crate::algo::{Method, MethodKind};
    use crate::buffer::{Buffer, Transition};
    use aim_envs::rng::Pcg64;

    #[test]
    fn rewards_keep_aims_sign_convention() {
        // The expert's action is "no intervention needed" (-1), a deviating agent action +1.
        assert_eq!(intervention_rewards(&[2.0], &[1.0], 0.0, true), (-1.0, Some(1.0)));
        assert_eq!(intervention_rewards(&[2.0], &[2.0], 0.0, true), (-1.0, None));
        // Continuous: the mask is f(a_r, a_h) = ||a_r - a_h||^2 > eps.
        assert_eq!(intervention_rewards(&[0.0, 0.0], &[0.1, 0.1], 0.05, false).1, None);
        assert_eq!(intervention_rewards(&[0.0, 0.0], &[0.2, 0.1], 0.05, false).1, Some(1.0));
    }

    #[test]
    fn td_targets_add_the_reward_and_stay_in_the_value_range() {
        assert!((reward_td_target(0.99, 1.0, false, 0.5) - 1.495).abs() < 1e-6);
        assert!((reward_td_target(0.99, -1.0, false, 0.5) - (-0.505)).abs() < 1e-6);
        assert_eq!(reward_td_target(0.99, 0.0, true, 0.5), 0.0);
        assert_eq!(reward_td_target(0.99, 1.0, true, 0.5), 1.0);
        assert!((reward_td_target(0.99, 1.0, false, 1e6) - 100.0).abs() < 1e-3);
        assert!((reward_td_target(0.99, -1.0, false, -1e6) + 100.0).abs() < 1e-3);
    }

    /// B_h of 6 expert steps on random grids (a_h = 3), B_r of 4 agent steps.
    fn learner() -> Learner {
        let spaces = Spaces { obs_dim: 147, grid_channels: Some(3), n_actions: Some(4), act_dim: 1 };
        let mut rng = Pcg64::from_seed(5);
        let mut grid = || (0..147).map(|_| rng.integers(0, 11) as f32).collect::<Vec<f32>>();
        let (mut human, mut novice) = (Buffer::new(147, 1), Buffer::new(147, 1));
        for k in 0..10 {
            let t = Transition { obs: grid(), action: vec![3.0], next_obs: grid(), terminated: k % 3 == 0, agent_action: vec![0.0] };
            if k < 6 {
                human.push_step(&t, k % 2 == 0);
            } else {
                novice.push(&t);
            }
        }
        let policy = Policy::new(&spaces, 1e-4, 7);
        Learner { spaces, policy, human, novice, rng: Pcg64::from_seed(1), batch_size: 8, grad_steps: 1, schedule: Default::default() }
    }

    #[test]
    fn the_step_regresses_on_exactly_the_reward_targets() {
        // Replay the step's draws on a copy of the generator and rebuild every target by hand;
        // a net trained on those labels must come out identical to the method's.
        let mut l = learner();
        let spaces = l.spaces.clone();
        let mut m = Aim::new(MethodKind::AimReward, AimConfig::default(), 0.1, QNet::new(&spaces, 1e-3, 3)).with_objective(reward_td_step);
        assert_eq!(m.kind(), MethodKind::AimReward);
        let mut rng = l.rng.clone();
        let human = l.human.sample(8, &mut rng);
        let (td, from_human) = sample_union_marked(&l.human, &l.novice, 8, &mut rng);
        let a_r = l.policy.act_batch(&human.obs);
        let nh = m.target_q.max_q(&human.next_obs, &l.policy);
        let nt = m.target_q.max_q(&td.next_obs, &l.policy);
        let mut labels = Vec::new();
        for i in 0..8 {
            let y = |r: f32| (r + 0.99 * if human.terminated[i] { 0.0 } else { nh[i] }).clamp(-100.0, 100.0);
            labels.push(QLabel { row: i, action: vec![3.0], target: y(-1.0), weight: 0.125 });
            if a_r[i] != 3.0 {
                labels.push(QLabel { row: i, action: vec![a_r[i]], target: y(1.0), weight: 0.125 });
            }
        }
        for i in 0..8 {
            let r = if from_human[i] { -1.0 } else { 0.0 };
            let y = (r + 0.99 * if td.terminated[i] { 0.0 } else { nt[i] }).clamp(-100.0, 100.0);
            labels.push(QLabel { row: 8 + i, action: vec![td.actions[i]], target: y, weight: 0.125 });
        }
        let mut obs = human.obs.clone();
        obs.extend_from_slice(&td.obs);
        let mut expected = m.proxy_q.clone();
        let expected_loss = expected.fit(&obs, &labels);
        let loss = reward_td_step(&mut m, &mut l);
        assert_eq!(loss, expected_loss);
        let probe = l.human.obs.clone();
        assert_eq!(m.proxy_q.q(&probe, &vec![1.0; 6]), expected.q(&probe, &vec![1.0; 6]));
        assert_eq!(l.rng.state(), rng.state(), "the same draws");
    }
}
