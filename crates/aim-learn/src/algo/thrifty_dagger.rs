//! Thrifty-DAgger (Hoque et al. 2021), robot-gated, as the AIM paper compares it (appendix table
//! "Thrifty-DAgger"; `spec/algorithms.md`).
//!
//! | symbol | name here |
//! |---|---|
//! | the novice pi_r, a_r | `ensemble` (K = 5, [`crate::ensemble`]), its mean / soft vote |
//! | novelty | the ensemble variance at s |
//! | Q_risk^1, Q_risk^2, targets | `q1`, `q2`, `q1_target`, `q2_target` |
//! | safety(s, a) | min(Q_risk^1, Q_risk^2)(s, a), in [0, 1] |
//! | beta_H, eps_H | switch to human: novelty > beta_H or safety(s, a_r) < eps_H |
//! | beta_R, eps_R | back to robot: ||a_r - a_h||^2 <= beta_R and safety(s, a_r) > eps_R |
//! | delta_1, delta_2 | `cfg.novelty_quantile` (0.05), `cfg.risk_quantile` (0.01) |
//!
//! The algorithm:
//! 1. BC warm-up: the expert drives `warmup_steps` steps (200 MetaDrive, 100 MiniGrid), all
//!    expert-involved and stored in B_h; after each, the ensemble trains on B_h (each member on
//!    its bootstrap) and the risk critics on all data.
//! 2. At its end: beta_R = E_{B_h}[||a_r(s) - a_h||^2] (AIM Eq. 8, the threshold all robot-gated
//!    methods share in the AIM comparison; Hoque's "mean discrepancy on the training data"), set
//!    once; beta_H, eps_H, eps_R from the B_h states (no robot step exists yet; Hoque used a
//!    held-out split of the offline demonstrations for beta_H and a priori 0.48 / 0.495).
//! 3. Loop: while the robot drives, the expert takes over where novelty > beta_H (novelty) or
//!    else where safety(s, a_r) < eps_H (risk); a takeover, including the step that starts it,
//!    ends at the expert step where ||a_r - a_h||^2 <= beta_R and safety(s, a_r) > eps_R (that
//!    step is still the expert's, as in Hoque's code and AIM). Expert steps are the
//!    expert-involved ones. After every expert step: BC for every member (as AIM trains pi_r,
//!    Alg. 2; `policy_on_agent_steps` also after agent steps); after every step: one
//!    `grad_steps` round of the risk critics.
//! 4. Every `update_every` (25) steps after the warm-up, once B_r holds that many states:
//!    beta_H = the (1 - delta_1) quantile of novelty, eps_H = the delta_2 quantile of safety,
//!    eps_R = the median safety, over the robot states B_r (all, or a uniform sample of
//!    `threshold_sample`), with the current networks.
//!
//! The risk critics Q_risk(s, a) estimate the discounted probability of task success:
//! y = r + gamma (1 - terminal) min(Q^1_target, Q^2_target)(s', a_r(s')), r = 1 on the step that
//! succeeds (`info.success`, passed in by [`Method::observe_success`]), the target action the
//! ensemble's at s' (Hoque's `compute_loss_q`); trained on B_h u B_r, a fraction `pos_fraction`
//! (0.1) of each minibatch drawn from the successful steps (Hoque's `pos_fraction`), Polyak
//! targets (tau 0.005 per step). The networks: [`QNet`] (MLP concat(s, a) -> 1; CNN with one
//! output per action). Hoque's critics end in a sigmoid; the networks here have a linear output
//! and no cross-entropy loss, so the critics regress (squared error) onto the target clipped to
//! [0, 1], and safety clips min(Q^1, Q^2) to [0, 1]: the same fixed point, values in the same
//! range.
//!
//! Decisions: gamma defaults to 0.99, the AIM paper's Thrifty-DAgger table (Hoque's code used
//! 0.9999, which `spec/algorithms.md` quotes; the paper wins where they disagree: set
//! `thrifty_dagger.gamma = 0.9999` for Hoque's). Thresholds are recomputed over B_r with the
//! current networks (the networks train every step here; Hoque's retrained per round and used
//! the values recorded while acting). Time-limit ends bootstrap (they are not terminal).

use super::{decode_state, encode_state, Learner, Losses, Method, MethodKind, StateError, StepValues};
use crate::agent::{QLabel, QNet, Spaces};
use crate::buffer::{sample_indices, Batch};
use crate::ensemble::{Ensemble, EnsembleState};
use crate::gate::{action_differs, quantile, Control, Phase, RobotGate, WarmUp};

/// Thrifty-DAgger's options; defaults from the AIM paper's appendix tables.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThriftyDaggerConfig {
    /// Policies in the ensemble (paper: 5).
    pub members: usize,
    /// BC warm-up: expert-driven steps before the gate opens (200 MetaDrive, 100 MiniGrid).
    pub warmup_steps: Option<u64>,
    /// delta_1: beta_H is the (1 - delta_1) quantile of novelty (paper: 0.05).
    pub novelty_quantile: f64,
    /// delta_2: eps_H is the delta_2 quantile of safety (paper: 0.01).
    pub risk_quantile: f64,
    /// Steps between threshold updates (paper: 25).
    pub update_every: u64,
    /// Discount of the risk critics (AIM paper table: 0.99; Hoque's code: 0.9999).
    pub gamma: f64,
    /// Polyak coefficient of the critics' targets.
    pub tau: f64,
    /// Share of each critic minibatch drawn from successful steps (Hoque's code: 0.1).
    pub pos_fraction: f64,
    /// Most B_r states over which the thresholds are computed (a uniform sample beyond).
    pub threshold_sample: usize,
    /// The risk criterion (Q_risk); false: novelty only, the switch back on discrepancy alone.
    pub risk: bool,
    /// Also train the ensemble after agent steps, when B_h did not grow. The default trains it
    /// after each expert step only, as AIM trains pi_r (Alg. 2); the risk critics, which learn
    /// from all data, train after every step either way.
    pub policy_on_agent_steps: bool,
}

impl Default for ThriftyDaggerConfig {
    fn default() -> Self {
        Self {
            members: 5,
            warmup_steps: None,
            novelty_quantile: 0.05,
            risk_quantile: 0.01,
            update_every: 25,
            gamma: 0.99,
            tau: 0.005,
            pos_fraction: 0.1,
            threshold_sample: 1024,
            risk: true,
            policy_on_agent_steps: false,
        }
    }
}

impl ThriftyDaggerConfig {
    /// Fills the environment-dependent defaults (`grid`: MiniGrid).
    pub fn resolve(&mut self, grid: bool) {
        self.warmup_steps.get_or_insert(if grid { 100 } else { 200 });
    }

    pub fn validate(&self) -> Result<(), String> {
        let bad = |k: &str, why: &str| Err(format!("`thrifty_dagger.{k}`: {why}"));
        if self.members < 2 {
            return bad("members", "an ensemble needs at least 2 policies");
        }
        for (k, v) in [("novelty_quantile", self.novelty_quantile), ("risk_quantile", self.risk_quantile)] {
            if !(v > 0.0 && v < 1.0) {
                return bad(k, "must lie in (0, 1)");
            }
        }
        for (k, v) in [("gamma", self.gamma), ("tau", self.tau), ("pos_fraction", self.pos_fraction)] {
            if !(0.0..=1.0).contains(&v) {
                return bad(k, "must lie in [0, 1]");
            }
        }
        if self.update_every == 0 || self.threshold_sample == 0 {
            return bad("update_every / threshold_sample", "must be at least 1");
        }
        Ok(())
    }
}

/// The four thresholds of the gate.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Thresholds {
    /// Switch to human where novelty exceeds it.
    pub beta_h: f64,
    /// Switch to human where safety falls below it.
    pub eps_h: f64,
    /// Back to robot where the squared discrepancy is at most it...
    pub beta_r: f64,
    /// ...and safety exceeds it.
    pub eps_r: f64,
}

/// Why the expert took over (for the counts in the state).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
struct Switches {
    novelty: u64,
    risk: u64,
    back: u64,
}

/// What Thrifty-DAgger resumes from besides its networks.
#[derive(serde::Serialize, serde::Deserialize)]
struct ThriftyDaggerState {
    phase: Phase,
    since_update: u64,
    thresholds: Thresholds,
    switches: Switches,
    success_human: Vec<u32>,
    success_novice: Vec<u32>,
    ensemble: EnsembleState,
}

pub struct ThriftyDagger {
    pub cfg: ThriftyDaggerConfig,
    pub ensemble: Ensemble,
    pub q1: QNet,
    pub q2: QNet,
    pub q1_target: QNet,
    pub q2_target: QNet,
    /// Who is in control: the BC warm-up, then the takeovers.
    gate: RobotGate,
    /// Steps since the thresholds were last computed (after the warm-up).
    since_update: u64,
    th: Thresholds,
    switches: Switches,
    /// Rows of B_h and of B_r whose step succeeded (r = 1), ascending.
    success_human: Vec<u32>,
    success_novice: Vec<u32>,
}

impl ThriftyDagger {
    /// `cfg` must be resolved ([`ThriftyDaggerConfig::resolve`]).
    pub fn new(cfg: ThriftyDaggerConfig, spaces: &Spaces, lr: f32, seed: u64) -> Self {
        let ensemble = Ensemble::new(spaces, cfg.members, lr, seed);
        let q1 = QNet::new(spaces, lr, aim_envs::rng::splitmix64(seed ^ 0x51));
        let q2 = QNet::new(spaces, lr, aim_envs::rng::splitmix64(seed ^ 0x52));
        let (q1_target, q2_target) = (q1.clone(), q2.clone());
        let gate = RobotGate::new(WarmUp::ExpertDrives { steps: cfg.warmup_steps.unwrap_or(0) });
        Self {
            cfg,
            ensemble,
            q1,
            q2,
            q1_target,
            q2_target,
            gate,
            since_update: 0,
            th: Thresholds::default(),
            switches: Switches::default(),
            success_human: Vec::new(),
            success_novice: Vec::new(),
        }
    }

    pub fn thresholds(&self) -> Thresholds {
        self.th
    }

    /// safety(s, a) = min(Q^1, Q^2)(s, a) clipped to [0, 1], for a batch.
    pub fn safety(&self, obs: &[f32], actions: &[f32]) -> Vec<f32> {
        let (a, b) = (self.q1.q(obs, actions), self.q2.q(obs, actions));
        a.iter().zip(&b).map(|(x, y)| x.min(*y).clamp(0.0, 1.0)).collect()
    }

    /// A critic minibatch of `n` rows from B_h u B_r with each row's reward (success) flag:
    /// min(#successes, floor(pos_fraction n)) rows drawn from the successful steps, the rest
    /// uniformly from all steps.
    fn critic_batch(&self, l: &mut Learner, n: usize) -> (Batch, Vec<bool>) {
        let (nh, nr) = (l.human.len(), l.novice.len());
        let n_succ = self.success_human.len() + self.success_novice.len();
        let n_pos = if n_succ == 0 { 0 } else { ((self.cfg.pos_fraction * n as f64).floor() as usize).min(n) };
        let mut batch = Batch::default();
        let mut reward = Vec::with_capacity(n);
        for j in 0..n {
            let (human, row) = if j < n_pos {
                let k = l.rng.integers(0, n_succ as i64) as usize;
                match self.success_human.get(k) {
                    Some(&r) => (true, r as usize),
                    None => (false, self.success_novice[k - self.success_human.len()] as usize),
                }
            } else {
                let k = sample_indices(nh + nr, 1, &mut l.rng)[0];
                if k < nh {
                    (true, k)
                } else {
                    (false, k - nh)
                }
            };
            let (buf, succ) = if human { (&l.human, &self.success_human) } else { (&l.novice, &self.success_novice) };
            buf.gather_into(&[row], &mut batch);
            reward.push(succ.binary_search(&(row as u32)).is_ok());
        }
        (batch, reward)
    }

    /// One gradient step of both critics on y = r + gamma (1 - terminal) min target Q(s', a_r(s')),
    /// y clipped to [0, 1]; then the Polyak update of the targets. Returns the summed loss.
    fn critic_step(&mut self, l: &mut Learner) -> f32 {
        if l.human.is_empty() && l.novice.is_empty() {
            return 0.0;
        }
        let b = l.batch_size;
        let ad = l.spaces.act_dim;
        let (batch, reward) = self.critic_batch(l, b);
        let next_a = self.ensemble.act_batch(&batch.next_obs);
        let t1 = self.q1_target.q(&batch.next_obs, &next_a);
        let t2 = self.q2_target.q(&batch.next_obs, &next_a);
        let w = 1.0 / b as f32;
        let labels: Vec<QLabel> = (0..batch.len())
            .map(|i| QLabel {
                row: i,
                action: batch.actions[i * ad..(i + 1) * ad].to_vec(),
                target: risk_target(self.cfg.gamma as f32, reward[i], batch.terminated[i], t1[i].min(t2[i])),
                weight: w,
            })
            .collect();
        let loss = self.q1.fit(&batch.obs, &labels) + self.q2.fit(&batch.obs, &labels);
        self.q1_target.soft_update(&self.q1, self.cfg.tau as f32);
        self.q2_target.soft_update(&self.q2, self.cfg.tau as f32);
        loss
    }

    /// beta_H, eps_H, eps_R over `states` (B_r, or B_h at the end of the warm-up).
    fn quantile_thresholds(&self, states: &[f32]) -> Option<(f64, f64, f64)> {
        let (a_r, novelty) = self.ensemble.act_and_variance(states);
        let safety = self.safety(states, &a_r);
        let q = |v: &[f32], p: f64| quantile(v, p).map(f64::from);
        Some((q(&novelty, 1.0 - self.cfg.novelty_quantile)?, q(&safety, self.cfg.risk_quantile)?, q(&safety, 0.5)?))
    }

    /// Recomputes beta_H, eps_H, eps_R over the robot states of B_r (or of B_h when `warm_up`).
    fn update_thresholds(&mut self, l: &mut Learner, warm_up: bool) {
        let buf = if warm_up { &l.human } else { &l.novice };
        let n = buf.len();
        let idx: Vec<usize> = if n <= self.cfg.threshold_sample { (0..n).collect() } else { sample_indices(n, self.cfg.threshold_sample, &mut l.rng) };
        if let Some((beta_h, eps_h, eps_r)) = self.quantile_thresholds(&buf.obs_rows(&idx)) {
            self.th = Thresholds { beta_h, eps_h, eps_r, ..self.th };
        }
    }
}

/// The critics' target: 1 on the successful step; else gamma * min target Q at s' unless s'
/// is terminal; clipped to [0, 1], the range of a probability.
fn risk_target(gamma: f32, success: bool, terminated: bool, next_min: f32) -> f32 {
    let r = if success { 1.0 } else { 0.0 };
    let bootstrap = if terminated { 0.0 } else { next_min };
    (r + gamma * bootstrap).clamp(0.0, 1.0)
}

impl Method for ThriftyDagger {
    fn ensemble(&self) -> Option<&Ensemble> {
        Some(&self.ensemble)
    }

    fn ensemble_mut(&mut self) -> Option<&mut Ensemble> {
        Some(&mut self.ensemble)
    }

    fn kind(&self) -> MethodKind {
        MethodKind::ThriftyDagger
    }

    fn gate(&mut self, l: &Learner, s: &[f32], a_r: &[f32], a_h: &[f32]) -> Control {
        if self.gate.in_warm_up() {
            // The BC warm-up: the expert drives.
            return self.gate.control(a_r, a_h, l.spaces.discrete(), || true, || false);
        }
        let risk = self.cfg.risk;
        let safety = if risk { self.safety(s, a_r)[0] as f64 } else { 1.0 };
        let (ensemble, th, switches) = (&self.ensemble, self.th, &mut self.switches);
        let discrete = l.spaces.discrete();
        // Switch to human: novel (ensemble variance above beta_H), or else risky.
        let to_human = || {
            if ensemble.variance(s)[0] as f64 > th.beta_h {
                switches.novelty += 1;
                true
            } else if risk && safety < th.eps_h {
                switches.risk += 1;
                true
            } else {
                false
            }
        };
        // Back to robot after this (expert) step once the actions agree and a_r is safe.
        let mut backs = 0;
        let to_agent = || {
            let back = !action_differs(a_r, a_h, th.beta_r as f32, discrete) && (!risk || safety > th.eps_r);
            backs += back as u64;
            back
        };
        let c = self.gate.control(a_r, a_h, discrete, to_human, to_agent);
        self.switches.back += backs;
        c
    }

    fn asks(&self, _: &Learner, s: &[f32], a_r: &[f32]) -> bool {
        let risk = self.cfg.risk;
        self.gate.asks(|| self.ensemble.variance(s)[0] as f64 > self.th.beta_h || (risk && (self.safety(s, a_r)[0] as f64) < self.th.eps_h))
    }

    /// r = 1 on the step that succeeds: the last row of the buffer it was stored in.
    fn observe_success(&mut self, l: &Learner, control: Control, success: bool) {
        if success {
            let (list, len) = if control.expert_acts { (&mut self.success_human, l.human.len()) } else { (&mut self.success_novice, l.novice.len()) };
            if let Some(row) = len.checked_sub(1) {
                list.push(row as u32);
            }
        }
    }

    fn after_step(&mut self, l: &mut Learner, control: Control) -> Losses {
        let policy = if control.expert_acts || self.cfg.policy_on_agent_steps {
            self.ensemble.train(&l.human, l.batch_size, l.grad_steps, &mut l.rng)
        } else {
            None
        };
        let proxy_q = if self.cfg.risk {
            let total: f32 = (0..l.grad_steps).map(|_| self.critic_step(l)).sum();
            Some(total / l.grad_steps as f32)
        } else {
            None
        };
        if self.gate.in_warm_up() {
            if self.gate.after_step().is_some() {
                // The end of the warm-up: beta_R (AIM Eq. 8) with the ensemble's a_r.
                self.th.beta_r = l.mean_discrepancy(|obs| self.ensemble.act_batch(obs));
                self.update_thresholds(l, true);
                self.since_update = 0;
            }
        } else {
            self.since_update += 1;
            if self.since_update >= self.cfg.update_every && l.novice.len() as u64 >= self.cfg.update_every {
                self.since_update = 0;
                self.update_thresholds(l, false);
            }
        }
        Losses { policy, proxy_q }
    }

    fn after_episode(&mut self, _l: &mut Learner) -> Losses {
        self.gate.after_episode();
        Losses::default()
    }

    fn in_warm_up(&self) -> bool {
        self.gate.in_warm_up()
    }

    /// The four thresholds: beta_H and eps_H (switch to human), beta_R and eps_R (back).
    fn step_values(&self, _l: &Learner, s: &[f32], _a_r: &[f32]) -> StepValues {
        StepValues { uncertainty: Some(self.ensemble.variance(s)[0] as f64 - self.th.beta_h), ..StepValues::default() }
    }

    fn gate_values(&self) -> Vec<(&'static str, Option<f64>)> {
        let g = |v: f64| (!self.gate.in_warm_up()).then_some(v);
        vec![
            ("thrifty_dagger.beta_h", g(self.th.beta_h)),
            ("thrifty_dagger.eps_h", g(self.th.eps_h)),
            ("thrifty_dagger.beta_r", g(self.th.beta_r)),
            ("thrifty_dagger.eps_r", g(self.th.eps_r)),
        ]
    }

    fn save_state(&self) -> String {
        encode_state(&ThriftyDaggerState {
            phase: self.gate.phase(),
            since_update: self.since_update,
            thresholds: self.th,
            switches: self.switches,
            success_human: self.success_human.clone(),
            success_novice: self.success_novice.clone(),
            ensemble: self.ensemble.state(),
        })
    }

    fn load_state(&mut self, json: &str) -> Result<(), StateError> {
        let s: ThriftyDaggerState = decode_state(MethodKind::ThriftyDagger, json)?;
        self.gate.restore(s.phase);
        self.since_update = s.since_update;
        self.th = s.thresholds;
        self.switches = s.switches;
        self.success_human = s.success_human;
        self.success_novice = s.success_novice;
        self.ensemble.restore(&s.ensemble).map_err(|why| StateError { method: "thrifty-dagger", error: serde::de::Error::custom(why) })
    }

    fn nets(&self) -> Vec<(&'static str, &QNet)> {
        vec![("risk_q1", &self.q1), ("risk_q2", &self.q2), ("risk_q1_target", &self.q1_target), ("risk_q2_target", &self.q2_target)]
    }

    fn nets_mut(&mut self) -> Vec<(&'static str, &mut QNet)> {
        vec![("risk_q1", &mut self.q1), ("risk_q2", &mut self.q2), ("risk_q1_target", &mut self.q1_target), ("risk_q2_target", &mut self.q2_target)]
    }

}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::Policy;
    use crate::buffer::{Buffer, Transition};
    use crate::train::TrainConfig;
    use aim_envs::rng::Pcg64;

    fn spaces() -> Spaces {
        Spaces { obs_dim: 3, grid_channels: None, n_actions: None, act_dim: 2 }
    }

    fn learner() -> Learner {
        let mut human = Buffer::new(3, 2);
        let mut novice = Buffer::new(3, 2);
        for i in 0..40 {
            let v = i as f32 / 40.0;
            let t = Transition { obs: vec![v, 1.0, -v], action: vec![v, 0.0], next_obs: vec![v + 0.1, 1.0, -v], terminated: i % 10 == 9, agent_action: vec![0.0; 2] };
            human.push(&t);
            // B_r rows are told apart from B_h rows by their second feature.
            novice.push(&Transition { obs: vec![v, 2.0, -v], ..t });
        }
        Learner { policy: Policy::new(&spaces(), 1e-3, 0), spaces: spaces(), human, novice, rng: Pcg64::from_seed(3), batch_size: 20, grad_steps: 1, schedule: Default::default() }
    }

    fn method() -> ThriftyDagger {
        let mut cfg = ThriftyDaggerConfig::default();
        cfg.resolve(false);
        ThriftyDagger::new(cfg, &spaces(), 1e-3, 1)
    }

    #[test]
    fn defaults_follow_the_appendix_tables() {
        let mut c = ThriftyDaggerConfig::default();
        c.resolve(true);
        assert_eq!((c.members, c.warmup_steps, c.novelty_quantile, c.risk_quantile, c.update_every), (5, Some(100), 0.05, 0.01, 25));
        assert!(c.validate().is_ok());
        assert!(ThriftyDaggerConfig { risk_quantile: 1.0, ..c.clone() }.validate().unwrap_err().contains("risk_quantile"));
        assert!(ThriftyDaggerConfig { gamma: 1.5, ..c }.validate().is_err());
    }

    #[test]
    fn risk_targets_are_success_or_discounted_safety_in_unit_range() {
        assert_eq!(risk_target(0.99, true, true, 0.3), 1.0);
        assert!((risk_target(0.99, false, false, 0.5) - 0.495).abs() < 1e-7);
        assert_eq!(risk_target(0.99, false, true, 0.5), 0.0, "failure ends: no bootstrap");
        assert_eq!(risk_target(0.99, false, false, 3.0), 1.0);
        assert_eq!(risk_target(0.99, false, false, -3.0), 0.0);
    }

    #[test]
    fn critic_batches_oversample_successes_and_label_them() {
        let mut l = learner();
        let mut m = method();
        m.success_human = vec![9];
        m.success_novice = vec![19, 29];
        let (batch, reward) = m.critic_batch(&mut l, 20);
        assert_eq!(batch.len(), 20);
        // At least the 2 rows reserved for successes (floor(0.1 * 20)); each flagged row is one.
        assert!(reward.iter().filter(|&&r| r).count() >= 2);
        for (i, &r) in reward.iter().enumerate() {
            let v = batch.obs[i * 3];
            let row = (v * 40.0).round() as u32;
            let human = batch.obs[i * 3 + 1] == 1.0;
            assert_eq!(r, if human { row == 9 } else { [19, 29].contains(&row) }, "row {row}, human {human}");
        }
        // Successes are recorded on the row the step was stored in.
        m.observe_success(&l, Control { expert_acts: false, expert_involved: false }, true);
        m.observe_success(&l, Control { expert_acts: true, expert_involved: true }, false);
        assert_eq!(m.success_human, vec![9]);
        assert_eq!(m.success_novice, vec![19, 29, 39]);
    }

    #[test]
    fn critics_learn_towards_the_targets() {
        let mut l = learner();
        let mut m = method();
        m.success_human = (0..40).collect();
        let s = &l.human.obs[..3].to_vec();
        let a = [0.0, 0.0];
        let before = m.safety(s, &a)[0];
        for _ in 0..400 {
            m.critic_step(&mut l);
        }
        // Every step succeeds here: safety of the stored actions goes to 1.
        let after = m.safety(s, &l.human.actions[..2])[0];
        assert!(after > 0.7 && after > before, "{before} -> {after}");
    }

    #[test]
    fn thresholds_are_quantiles_and_both_gates_switch() {
        let mut l = learner();
        let mut m = method();
        m.gate.restore(Phase::WarmUp { trajectories: 0, steps: 199 });
        m.after_step(&mut l, Control { expert_acts: true, expert_involved: true });
        assert_eq!(m.gate.phase(), Phase::RobotGated { takeover: false });
        let th = m.thresholds();
        assert_eq!(th.beta_r, l.mean_discrepancy(|o| m.ensemble.act_batch(o)));
        let (a, nov) = m.ensemble.act_and_variance(&l.human.obs);
        let saf = m.safety(&l.human.obs, &a);
        assert_eq!(th.beta_h, quantile(&nov, 0.95).unwrap() as f64);
        assert_eq!(th.eps_h, quantile(&saf, 0.01).unwrap() as f64);
        assert_eq!(th.eps_r, quantile(&saf, 0.5).unwrap() as f64);

        let s = [0.5, 1.0, -0.5];
        let a_r = m.ensemble.act(&s);
        let (nov, saf) = (m.ensemble.variance(&s)[0] as f64, m.safety(&s, &a_r)[0] as f64);
        let far: Vec<f32> = a_r.iter().map(|x| x + 1.0).collect();
        let robot = Control { expert_acts: false, expert_involved: false };
        let expert = Control { expert_acts: true, expert_involved: true };
        // Neither novel nor risky: the robot drives, unwatched.
        m.th = Thresholds { beta_h: nov * 2.0, eps_h: saf - 0.1, beta_r: 0.01, eps_r: saf - 0.1 };
        assert_eq!(m.gate(&l, &s, &a_r, &far), robot);
        // Novel: the expert takes over...
        m.th.beta_h = nov * 0.5;
        assert_eq!(m.gate(&l, &s, &a_r, &far), expert);
        assert_eq!(m.switches.novelty, 1);
        // ...and keeps control while the actions differ;
        m.th.beta_h = nov * 2.0;
        assert_eq!(m.gate(&l, &s, &a_r, &far), expert);
        // agreement with a safe a_r hands back after this expert step,
        assert_eq!(m.gate(&l, &s, &a_r, &a_r), expert);
        assert_eq!(m.gate(&l, &s, &a_r, &far), robot);
        // but not while a_r is unsafe (safety <= eps_R).
        m.th.eps_r = saf + 0.1;
        m.gate.restore(Phase::RobotGated { takeover: true });
        assert_eq!(m.gate(&l, &s, &a_r, &a_r), expert);
        // Risky (safety below eps_H), though not novel: the expert takes over.
        m.th = Thresholds { beta_h: nov * 2.0, eps_h: saf + 0.1, beta_r: 0.01, eps_r: 0.0 };
        m.gate.restore(Phase::RobotGated { takeover: false });
        assert_eq!(m.gate(&l, &s, &a_r, &far), expert);
        assert_eq!(m.switches.risk, 1);
    }

    #[test]
    fn thresholds_follow_b_r_every_update_every_steps() {
        let mut l = learner();
        let mut m = method();
        m.gate.restore(Phase::RobotGated { takeover: false });
        m.since_update = 23;
        let before = m.thresholds();
        m.after_step(&mut l, Control { expert_acts: false, expert_involved: false });
        assert_eq!(m.thresholds(), before, "24 steps: not yet");
        m.after_step(&mut l, Control { expert_acts: false, expert_involved: false });
        let (a, nov) = m.ensemble.act_and_variance(&l.novice.obs);
        assert_eq!(m.thresholds().beta_h, quantile(&nov, 0.95).unwrap() as f64);
        assert_eq!(m.thresholds().eps_r, quantile(&m.safety(&l.novice.obs, &a), 0.5).unwrap() as f64);
        assert_eq!(m.since_update, 0);
    }

    #[test]
    fn the_ensemble_trains_after_expert_steps_and_the_critics_after_every_step() {
        let mut l = learner();
        let mut m = method();
        m.gate.restore(Phase::RobotGated { takeover: false });
        let agent = Control { expert_acts: false, expert_involved: false };
        let losses = m.after_step(&mut l, agent);
        assert!(losses.policy.is_none() && losses.proxy_q.is_some(), "{losses:?}");
        let losses = m.after_step(&mut l, Control { expert_acts: true, expert_involved: true });
        assert!(losses.policy.is_some() && losses.proxy_q.is_some());
        m.cfg.policy_on_agent_steps = true;
        assert!(m.after_step(&mut l, agent).policy.is_some());
    }

    fn tiny(seed: u64) -> TrainConfig {
        let mut c = crate::train::test_support::tiny(MethodKind::ThriftyDagger, seed);
        (c.budget, c.eval_every, c.eval_episodes, c.max_total_steps) = (150, 50, 2, Some(400));
        c.thrifty_dagger.warmup_steps = Some(40);
        c
    }

    #[test]
    fn runs_are_deterministic_resume_exactly_and_checkpoints_hold_the_ensemble() {
        crate::train::test_support::deterministic_resumable_run(|| tiny(4));
    }
}
