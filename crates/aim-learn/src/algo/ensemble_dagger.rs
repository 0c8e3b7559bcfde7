//! Ensemble-DAgger (Menda, Driggs-Campbell and Kochenderfer 2019), robot-gated, as the AIM
//! paper compares it (appendix table "Ensemble-DAgger"; `spec/algorithms.md`).
//!
//! | symbol | name here |
//! |---|---|
//! | the novice pi_r | `ensemble` (K = 5 policies on bootstraps of B_h, [`crate::ensemble`]) |
//! | a_r | the ensemble mean (continuous) / soft vote (discrete) |
//! | Var(a_r), chi | `ensemble.variance(s)`, `cfg.chi` (1e-3 MetaDrive, 5e-3 MiniGrid) |
//! | tau (Menda's discrepancy bound) | `cfg.tau` (off in the AIM comparison) |
//! | eps (switch back, AIM Eq. 8) | `eps` |
//!
//! The algorithm:
//! 1. BC warm-up: the expert drives `warmup_steps` steps (200 MetaDrive, 100 MiniGrid), every
//!    one expert-involved and stored in B_h; the ensemble trains on B_h after each.
//! 2. eps = E_{B_h}[||a_r(s) - a_h||^2] with a_r the ensemble's action (AIM Eq. 8, label
//!    `eqswtorobot`; the AIM appendix: "When training AIM and the robot-gated baselines
//!    Ensemble-DAgger and Thrifty-DAgger, we use the same switch-to-agent threshold"), set
//!    once at the end of the warm-up.
//! 3. Loop: the agent acts while Var(a_r) <= chi. Otherwise the expert takes over and keeps
//!    control until ||a_r - a_h||^2 <= eps (discrete: a_r = a_h); the agreeing step is still
//!    the expert's, as in AIM. Expert steps go to B_h, agent steps to B_r; after every expert step
//!    each member takes `grad_steps` BC steps (Eq. 9) on its bootstrap, as AIM trains pi_r
//!    (Alg. 2; `policy_on_agent_steps` also trains after agent steps).
//!
//! Which of Menda's two rules: the agent acts in Menda et al. only while both the doubt rule
//! Var <= chi and the discrepancy rule ||a_r - a_h|| <= tau hold. The discrepancy rule needs a_h
//! at every step, i.e. an expert watching every step, which would make the method human-gated;
//! the AIM comparison counts Ensemble-DAgger as robot-gated (its table: 2K expert data, rate
//! 0.55, 3.6K total steps: only takeover steps counted) and gives only the variance threshold.
//! So the default is the doubt rule alone with takeover steps as the expert-involved ones;
//! `tau = Some(t)` adds Menda's discrepancy rule ||a_r - a_h||^2 > t (squared, like every other
//! distance here) and then counts every step as expert-involved.

use super::{decode_state, encode_state, Learner, Losses, Method, MethodKind, StateError, StepValues};
use crate::agent::Spaces;
use crate::ensemble::{Ensemble, EnsembleState};
use crate::gate::{action_differs, action_distance, Control, Phase, RobotGate, WarmUp};

/// Ensemble-DAgger's options; defaults from the AIM paper's appendix tables.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnsembleDaggerConfig {
    /// Policies in the ensemble (paper: 5).
    pub members: usize,
    /// BC warm-up: expert-driven steps before the gate opens (200 MetaDrive, 100 MiniGrid).
    pub warmup_steps: Option<u64>,
    /// chi: the expert takes over where the ensemble variance exceeds it (1e-3 MetaDrive,
    /// 5e-3 MiniGrid).
    pub chi: Option<f64>,
    /// Menda's discrepancy rule: also hand over where ||a_r - a_h||^2 > tau, with the expert
    /// watching every step (all steps expert-involved). None in the AIM comparison.
    pub tau: Option<f64>,
    /// Also train the ensemble after agent steps, when B_h did not grow. The default trains it
    /// after each expert step only, as AIM trains pi_r (Alg. 2): the paper trains the policy
    /// the same way in every method to compare the intervention criteria alone.
    pub policy_on_agent_steps: bool,
}

impl Default for EnsembleDaggerConfig {
    fn default() -> Self {
        Self { members: 5, warmup_steps: None, chi: None, tau: None, policy_on_agent_steps: false }
    }
}

impl EnsembleDaggerConfig {
    /// Fills the environment-dependent defaults (`grid`: MiniGrid).
    pub fn resolve(&mut self, grid: bool) {
        self.warmup_steps.get_or_insert(if grid { 100 } else { 200 });
        self.chi.get_or_insert(if grid { 5e-3 } else { 1e-3 });
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.members < 2 {
            return Err(format!("`ensemble_dagger.members`: an ensemble needs at least 2 policies, got {}", self.members));
        }
        if self.chi.is_some_and(|c| !(c >= 0.0 && c.is_finite())) {
            return Err("`ensemble_dagger.chi`: must be a finite number >= 0".into());
        }
        if self.tau.is_some_and(|t| !(t >= 0.0 && t.is_finite())) {
            return Err("`ensemble_dagger.tau`: must be a finite number >= 0".into());
        }
        Ok(())
    }
}

pub struct EnsembleDagger {
    pub cfg: EnsembleDaggerConfig,
    pub ensemble: Ensemble,
    /// Who is in control: the BC warm-up, then the takeovers.
    gate: RobotGate,
    /// The switch-back threshold (AIM Eq. 8).
    eps: f64,
}

/// What Ensemble-DAgger resumes from besides its networks.
#[derive(serde::Serialize, serde::Deserialize)]
struct EnsembleDaggerState {
    phase: Phase,
    eps: f64,
    ensemble: EnsembleState,
}

impl EnsembleDagger {
    /// `cfg` must be resolved ([`EnsembleDaggerConfig::resolve`]).
    pub fn new(cfg: EnsembleDaggerConfig, spaces: &Spaces, lr: f32, seed: u64) -> Self {
        let ensemble = Ensemble::new(spaces, cfg.members, lr, seed);
        let gate = RobotGate::new(WarmUp::ExpertDrives { steps: cfg.warmup_steps.unwrap_or(0) });
        Self { cfg, ensemble, gate, eps: 0.0 }
    }

    fn chi(&self) -> f64 {
        self.cfg.chi.unwrap_or(1e-3)
    }
}

impl Method for EnsembleDagger {
    fn ensemble(&self) -> Option<&Ensemble> {
        Some(&self.ensemble)
    }

    fn ensemble_mut(&mut self) -> Option<&mut Ensemble> {
        Some(&mut self.ensemble)
    }

    fn kind(&self) -> MethodKind {
        MethodKind::EnsembleDagger
    }

    fn gate(&mut self, l: &Learner, s: &[f32], a_r: &[f32], a_h: &[f32]) -> Control {
        let discrete = l.spaces.discrete();
        let (ensemble, chi, tau, eps) = (&self.ensemble, self.chi(), self.cfg.tau, self.eps as f32);
        // Switch to human: Menda's doubt rule, the ensemble disagrees (Var(a_r) > chi), or, where
        // enabled, the discrepancy rule (the expert watching every step). Back: once
        // ||a_r - a_h||^2 <= eps, that step still the expert's. The warm-up: the expert drives.
        let to_human = || ensemble.variance(s)[0] as f64 > chi || tau.is_some_and(|t| action_distance(a_r, a_h, discrete) as f64 > t);
        let c = self.gate.control(a_r, a_h, discrete, to_human, || !action_differs(a_r, a_h, eps, discrete));
        Control { expert_involved: c.expert_involved || tau.is_some(), ..c }
    }

    fn asks(&self, _: &Learner, s: &[f32], _a_r: &[f32]) -> bool {
        // With the discrepancy rule the expert watches every step.
        self.cfg.tau.is_some() || self.gate.asks(|| self.ensemble.variance(s)[0] as f64 > self.chi())
    }

    fn after_step(&mut self, l: &mut Learner, control: Control) -> Losses {
        // After each expert step (B_h grew), every member: grad_steps BC steps on its bootstrap
        // of B_h (Eq. 9), as AIM trains pi_r in Alg. 2.
        let policy = if control.expert_acts || self.cfg.policy_on_agent_steps {
            self.ensemble.train(&l.human, l.batch_size, l.grad_steps, &mut l.rng)
        } else {
            None
        };
        if self.gate.after_step().is_some() {
            // The end of the warm-up: eps (AIM Eq. 8) with the ensemble's a_r.
            self.eps = l.mean_discrepancy(|obs| self.ensemble.act_batch(obs));
        }
        Losses { policy, proxy_q: None }
    }

    fn after_episode(&mut self, _l: &mut Learner) -> Losses {
        self.gate.after_episode();
        Losses::default()
    }

    fn in_warm_up(&self) -> bool {
        self.gate.in_warm_up()
    }

    /// chi (the switch-to-human threshold) and eps (the switch-back threshold).
    fn step_values(&self, _l: &Learner, s: &[f32], _a_r: &[f32]) -> StepValues {
        StepValues { uncertainty: Some(self.ensemble.variance(s)[0] as f64 - self.chi()), ..StepValues::default() }
    }

    fn gate_values(&self) -> Vec<(&'static str, Option<f64>)> {
        let gated = !self.gate.in_warm_up();
        vec![("ensemble_dagger.chi", gated.then_some(self.chi())), ("ensemble_dagger.eps", gated.then_some(self.eps))]
    }

    fn save_state(&self) -> String {
        encode_state(&EnsembleDaggerState { phase: self.gate.phase(), eps: self.eps, ensemble: self.ensemble.state() })
    }

    fn load_state(&mut self, json: &str) -> Result<(), StateError> {
        let s: EnsembleDaggerState = decode_state(MethodKind::EnsembleDagger, json)?;
        self.gate.restore(s.phase);
        self.eps = s.eps;
        self.ensemble.restore(&s.ensemble).map_err(|why| StateError { method: "ensemble-dagger", error: serde::de::Error::custom(why) })
    }

}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::Policy;
    use crate::agent::Spaces;
    use crate::buffer::{Buffer, Transition};
    use crate::train::TrainConfig;
    use aim_envs::rng::Pcg64;

    fn learner() -> Learner {
        let spaces = Spaces { obs_dim: 3, grid_channels: None, n_actions: None, act_dim: 2 };
        let mut human = Buffer::new(3, 2);
        for i in 0..10 {
            let v = i as f32 / 10.0;
            human.push(&Transition { obs: vec![v, 1.0, -v], action: vec![v, 0.0], next_obs: vec![0.0; 3], terminated: false, agent_action: vec![0.0; 2] });
        }
        Learner { policy: Policy::new(&spaces, 1e-3, 0), spaces, human, novice: Buffer::new(3, 2), rng: Pcg64::from_seed(3), batch_size: 4, grad_steps: 1, schedule: Default::default() }
    }

    fn method(l: &Learner, tau: Option<f64>) -> EnsembleDagger {
        let mut cfg = EnsembleDaggerConfig { tau, ..Default::default() };
        cfg.resolve(false);
        EnsembleDagger::new(cfg, &l.spaces, 1e-3, 1)
    }

    #[test]
    fn defaults_follow_the_appendix_tables() {
        let mut c = EnsembleDaggerConfig::default();
        c.resolve(true);
        assert_eq!((c.members, c.warmup_steps, c.chi, c.tau), (5, Some(100), Some(5e-3), None));
        let mut c = EnsembleDaggerConfig::default();
        c.resolve(false);
        assert_eq!((c.warmup_steps, c.chi), (Some(200), Some(1e-3)));
        assert!(EnsembleDaggerConfig { members: 1, ..c.clone() }.validate().is_err());
        assert!(EnsembleDaggerConfig { chi: Some(-1.0), ..c }.validate().is_err());
    }

    #[test]
    fn eps_is_the_ensembles_mean_discrepancy_on_b_h() {
        let l = learner();
        let m = method(&l, None);
        let a = m.ensemble.act_batch(&l.human.obs);
        let expected: f64 = (0..10).map(|i| action_distance(&a[2 * i..2 * i + 2], &l.human.actions[2 * i..2 * i + 2], false) as f64).sum::<f64>() / 10.0;
        assert_eq!(l.mean_discrepancy(|o| m.ensemble.act_batch(o)), expected);
    }

    #[test]
    fn the_doubt_rule_hands_over_and_agreement_hands_back() {
        let l = learner();
        let mut m = method(&l, None);
        let s = [0.5, 1.0, -0.5];
        // Warm-up: the expert drives.
        assert_eq!(m.gate(&l, &s, &[0.0, 0.0], &[0.0, 0.0]), Control { expert_acts: true, expert_involved: true });
        m.gate.restore(Phase::RobotGated { takeover: false });
        m.eps = 0.01;
        let var = m.ensemble.variance(&s)[0] as f64;
        // Variance above chi: the expert acts (robot-gated: only then involved)...
        m.cfg.chi = Some(var * 0.5);
        assert_eq!(m.gate(&l, &s, &[0.0, 0.0], &[1.0, 0.0]), Control { expert_acts: true, expert_involved: true });
        // ...and keeps control while the actions differ, whatever the variance,
        m.cfg.chi = Some(var * 2.0);
        assert!(m.gate(&l, &s, &[0.0, 0.0], &[1.0, 0.0]).expert_acts);
        // the agreeing step is still the expert's,
        assert!(m.gate(&l, &s, &[0.0, 0.0], &[0.05, 0.0]).expert_acts);
        // then the agent drives, unwatched, while the variance is below chi.
        assert_eq!(m.gate(&l, &s, &[0.0, 0.0], &[1.0, 0.0]), Control { expert_acts: false, expert_involved: false });
        // A new episode ends a takeover.
        let mut l = l;
        m.gate.restore(Phase::RobotGated { takeover: true });
        m.after_episode(&mut l);
        assert!(!m.gate(&l, &s, &[0.0, 0.0], &[1.0, 0.0]).expert_acts);
    }

    #[test]
    fn the_discrepancy_rule_watches_every_step() {
        let l = learner();
        let mut m = method(&l, Some(0.1));
        m.gate.restore(Phase::RobotGated { takeover: false });
        m.cfg.chi = Some(f64::MAX);
        assert_eq!(m.gate(&l, &[0.0; 3], &[0.0, 0.0], &[0.2, 0.0]), Control { expert_acts: false, expert_involved: true });
        assert_eq!(m.gate(&l, &[0.0; 3], &[0.0, 0.0], &[0.5, 0.0]), Control { expert_acts: true, expert_involved: true });
    }

    #[test]
    fn the_ensemble_trains_after_expert_steps_only_unless_asked() {
        let mut l = learner();
        let mut m = method(&l, None);
        m.gate.restore(Phase::RobotGated { takeover: false });
        let agent = Control { expert_acts: false, expert_involved: false };
        let expert = Control { expert_acts: true, expert_involved: true };
        assert!(m.after_step(&mut l, agent).policy.is_none(), "B_h did not grow: no BC step");
        assert!(m.after_step(&mut l, expert).policy.is_some());
        m.cfg.policy_on_agent_steps = true;
        assert!(m.after_step(&mut l, agent).policy.is_some());
    }

    fn tiny(seed: u64) -> TrainConfig {
        let mut c = crate::train::test_support::tiny(MethodKind::EnsembleDagger, seed);
        (c.budget, c.eval_every, c.eval_episodes, c.max_total_steps) = (150, 50, 2, Some(400));
        c.ensemble_dagger.warmup_steps = Some(40);
        c
    }

    #[test]
    fn runs_are_deterministic_resume_exactly_and_checkpoints_hold_the_ensemble() {
        // Same runs, exact resume, and the last checkpoint is the ensemble (it evaluates to the
        // run's last figures)...
        let (_, a) = crate::train::test_support::deterministic_resumable_run(|| tiny(2));
        // ...not a single policy's file.
        let mut p = Policy::new(&Spaces { obs_dim: 147, grid_channels: Some(3), n_actions: Some(4), act_dim: 1 }, 1e-4, 0);
        assert!(p.load(&a.path().join("r/last.safetensors")).is_err(), "not a single policy's file");
    }
}
