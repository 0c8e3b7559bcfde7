//! The methods, one file each, on the shared [`Learner`] (policy, buffers, generator) and gate
//! machinery ([`crate::gate`]). Each file holds only what makes its method different: the gate
//! (who controls a step) and what is trained after it.
//!
//! [`MethodKind`] is the list of methods: its name, its builder, its own checks of the
//! configuration, and its place in a sweep's schedule. Adding a method is one new file here
//! plus one variant of [`MethodKind`] (with its arms in the `match`es below).

use aim_envs::rng::Pcg64;

use crate::agent::{Policy, QNet, Spaces};
use crate::buffer::Buffer;
use crate::ensemble::Ensemble;
use crate::gate::Control;

pub mod aim;
pub mod aim_reward;
pub mod bc;
pub mod ensemble_dagger;
pub mod hg_dagger;
pub mod pvp;
pub mod thrifty_dagger;

use aim::{Aim, AimConfig};
use ensemble_dagger::{EnsembleDagger, EnsembleDaggerConfig};
use pvp::{Pvp, PvpActor, PvpConfig};
use thrifty_dagger::{ThriftyDagger, ThriftyDaggerConfig};

/// Every method `aim train --method` accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
#[clap(rename_all = "kebab-case")]
pub enum MethodKind {
    /// AIM (paper Alg. 2), robot-gated by the proxy Q-function.
    Aim,
    /// Behaviour cloning: the expert drives every step.
    Bc,
    /// HG-DAgger: human-gated, the expert takes over where f(a_r, a_h) = 1.
    HgDagger,
    /// Ensemble-DAgger: robot-gated by the variance of an ensemble.
    EnsembleDagger,
    /// Thrifty-DAgger: robot-gated by novelty and risk.
    ThriftyDagger,
    /// PVP: human-gated, with a proxy value.
    Pvp,
    /// The ablation "AIM - no TD" (paper Table 4): J_TD = 0.
    AimNoTd,
    /// The ablation "AIM - reward" (paper Table 4): Q^I by TD on intervention rewards.
    AimReward,
}

impl MethodKind {
    /// Every method, in the order of help texts and tables.
    pub const ALL: [MethodKind; 8] = [
        MethodKind::Aim,
        MethodKind::Bc,
        MethodKind::HgDagger,
        MethodKind::EnsembleDagger,
        MethodKind::ThriftyDagger,
        MethodKind::Pvp,
        MethodKind::AimNoTd,
        MethodKind::AimReward,
    ];

    /// The name in configs, flags, run directories and tables.
    pub fn name(self) -> &'static str {
        match self {
            MethodKind::Aim => "aim",
            MethodKind::Bc => "bc",
            MethodKind::HgDagger => "hg-dagger",
            MethodKind::EnsembleDagger => "ensemble-dagger",
            MethodKind::ThriftyDagger => "thrifty-dagger",
            MethodKind::Pvp => "pvp",
            MethodKind::AimNoTd => "aim-no-td",
            MethodKind::AimReward => "aim-reward",
        }
    }

    /// The known names, comma-separated, for messages.
    pub fn names() -> String {
        Self::ALL.map(Self::name).join(", ")
    }

    /// Where the method's runs fall in a sweep's longest-first schedule (0 first): the methods
    /// that train networks on every step of up to 5 x budget steps first (Thrifty-DAgger's twin
    /// critics, AIM's proxy Q), the ensembles trained on expert steps next, the human-gated runs
    /// of `budget` steps last.
    pub fn cost_rank(self) -> usize {
        match self {
            MethodKind::ThriftyDagger => 0,
            MethodKind::AimReward => 1,
            MethodKind::Aim => 2,
            MethodKind::AimNoTd => 3,
            MethodKind::EnsembleDagger => 4,
            MethodKind::Pvp => 5,
            MethodKind::HgDagger => 6,
            MethodKind::Bc => 7,
        }
    }

    /// The method's own settings on top of the tables: the ablations are AIM with one part
    /// changed; some options need a kind of action space.
    pub fn resolve(self, o: &mut MethodOptions, spaces: &Spaces) -> Result<(), String> {
        match self {
            // "AIM - no TD": J = J_AIM.
            MethodKind::AimNoTd => o.aim.td = false,
            MethodKind::Pvp if o.pvp.actor == PvpActor::QGreedy && !spaces.discrete() => {
                return Err("`pvp.actor`: `q-greedy` needs discrete actions (for continuous ones: `td3`)".into())
            }
            MethodKind::Pvp if o.pvp.actor == PvpActor::Td3 && spaces.discrete() => {
                return Err("`pvp.actor`: `td3` needs continuous actions (for discrete ones: `q-greedy`)".into())
            }
            _ => {}
        }
        Ok(())
    }

    /// Builds the method from resolved options; `seed` seeds its networks.
    pub fn build(self, o: &MethodOptions, spaces: &Spaces, seed: u64) -> Box<dyn Method> {
        let q = || match &o.aim.proxy_hidden {
            Some(h) if matches!(self, MethodKind::Aim | MethodKind::AimNoTd | MethodKind::AimReward) => QNet::with_hidden(spaces, o.lr, seed, h),
            _ => QNet::new(spaces, o.lr, seed),
        };
        match self {
            MethodKind::Bc => Box::new(bc::Bc),
            MethodKind::HgDagger => Box::new(hg_dagger::HgDagger { expert_eps: o.expert_eps }),
            MethodKind::Aim | MethodKind::AimNoTd => Box::new(Aim::new(self, o.aim.clone(), o.expert_eps, q())),
            MethodKind::AimReward => Box::new(Aim::new(self, o.aim.clone(), o.expert_eps, q()).with_objective(aim_reward::reward_td_step)),
            MethodKind::Pvp => Box::new(Pvp::new(o.pvp.clone(), o.expert_eps, q())),
            MethodKind::EnsembleDagger => Box::new(EnsembleDagger::new(o.ensemble_dagger.clone(), spaces, o.lr, seed)),
            MethodKind::ThriftyDagger => Box::new(ThriftyDagger::new(o.thrifty_dagger.clone(), spaces, o.lr, seed)),
        }
    }

    /// The name of the metrics column of the method's second loss, where it has one.
    pub fn aux_loss_column(self) -> Option<&'static str> {
        match self {
            MethodKind::Aim | MethodKind::AimNoTd | MethodKind::AimReward => Some("aim.proxy_q_loss"),
            MethodKind::Pvp => Some("pvp.proxy_q_loss"),
            MethodKind::ThriftyDagger => Some("thrifty_dagger.risk_q_loss"),
            MethodKind::Bc | MethodKind::HgDagger | MethodKind::EnsembleDagger => None,
        }
    }
}

impl std::fmt::Display for MethodKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for MethodKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| format!("unknown method `{s}`; known: {}", Self::names()))
    }
}

/// What the builders read: the learning rate, the simulated human's eps, and every method's
/// table.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodOptions {
    pub lr: f32,
    /// The simulated human's eps in f(a_r, a_h) for continuous actions (discrete: unused).
    pub expert_eps: f32,
    pub aim: AimConfig,
    pub ensemble_dagger: EnsembleDaggerConfig,
    pub thrifty_dagger: ThriftyDaggerConfig,
    pub pvp: PvpConfig,
}

impl MethodOptions {
    /// Fills every table's environment-dependent defaults (`grid`: MiniGrid) and checks each
    /// table's values.
    pub fn resolve(&mut self, grid: bool) -> Result<(), String> {
        self.ensemble_dagger.resolve(grid);
        self.thrifty_dagger.resolve(grid);
        self.aim.validate()?;
        self.pvp.validate()?;
        self.ensemble_dagger.validate()?;
        self.thrifty_dagger.validate()
    }
}

/// Shared by every method: pi_r, B_h, B_r, and the generator of minibatches.
#[derive(Clone)]
pub struct Learner {
    pub spaces: Spaces,
    /// pi_r, trained by BC on B_h in every method (paper Eq. 9, label `eq:bcloss`).
    pub policy: Policy,
    /// B_h: (s, a_h, s', a_r) for every expert-controlled step.
    pub human: Buffer,
    /// B_r: (s, a_r, s') for every agent-controlled step.
    pub novice: Buffer,
    pub rng: Pcg64,
    pub batch_size: usize,
    pub grad_steps: usize,
    /// When pi_r trains (every call, or in bursts as the authors' code did).
    pub schedule: BurstSchedule,
}

/// When a network trains on B_h: at every call, or in bursts as the authors' code did (pi_r
/// through `policy_delay`, AIM's Q^I through `aim.proxy_every`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BurstSchedule {
    /// 1: at every call (the paper). n > 1: nothing until B_h holds n samples more than at the
    /// last training, then a burst sized by the new samples (the authors' `policy_delay`: 25 new
    /// samples, 25 x 5 = 125 Adam steps).
    pub every: usize,
    /// B_h's size at the last training.
    pub trained_at: usize,
}

impl Default for BurstSchedule {
    fn default() -> Self {
        Self { every: 1, trained_at: 0 }
    }
}

impl BurstSchedule {
    /// A burst is due once B_h (`len` samples) holds `every` more samples than at the last
    /// training: marks it trained and returns how many samples are new.
    pub fn due(&mut self, len: usize) -> Option<usize> {
        let new = len.saturating_sub(self.trained_at);
        if new < self.every {
            return None;
        }
        self.trained_at = len;
        Some(new)
    }
}

impl Learner {
    /// "Train pi_r on B_h": `grad_steps` Adam steps of the BC loss on minibatches of B_h (or,
    /// with a [`BurstSchedule`] burst, none or a burst). Returns the mean loss, or None while
    /// B_h is empty or no training happened.
    pub fn train_policy(&mut self) -> Option<f32> {
        let steps = if self.schedule.every <= 1 { self.grad_steps } else { self.grad_steps * self.schedule.due(self.human.len())? };
        self.bc_steps(steps)
    }

    /// `n` Adam steps of the BC loss on minibatches of B_h; the mean loss, or None while B_h is
    /// empty.
    pub fn bc_steps(&mut self, n: usize) -> Option<f32> {
        if self.human.is_empty() || n == 0 {
            return None;
        }
        let mut total = 0.0;
        for _ in 0..n {
            let batch = self.human.sample(self.batch_size, &mut self.rng);
            total += self.policy.bc_step(&batch.obs, &batch.actions);
        }
        Some(total / n as f32)
    }

    /// eps of Eq. 8 over B_h for the agent's batch action `act_batch` (pi_r, or an ensemble's):
    /// [`crate::gate::mean_discrepancy`].
    pub fn mean_discrepancy(&self, act_batch: impl FnOnce(&[f32]) -> Vec<f32>) -> f64 {
        if self.human.is_empty() {
            return 0.0;
        }
        let a_r = act_batch(&self.human.obs);
        crate::gate::mean_discrepancy(&a_r, &self.human.actions, self.spaces.act_dim, self.spaces.discrete())
    }
}

/// What a step's training produced, for the metrics.
#[derive(Debug, Clone, Copy, Default)]
pub struct Losses {
    pub policy: Option<f32>,
    /// The method's second loss (AIM's and PVP's proxy Q, Thrifty-DAgger's risk critics): its
    /// column is [`MethodKind::aux_loss_column`].
    pub proxy_q: Option<f32>,
}

/// A method's resumable state could not be read back.
#[derive(Debug, thiserror::Error)]
#[error("the saved state of `{method}` does not fit: {error}")]
pub struct StateError {
    pub method: &'static str,
    pub error: serde_json::Error,
}

/// Encodes a method's typed state (see [`Method::save_state`]).
pub fn encode_state<T: serde::Serialize>(state: &T) -> String {
    serde_json::to_string(state).expect("method states serialise")
}

/// Decodes a method's typed state (see [`Method::load_state`]).
pub fn decode_state<T: serde::de::DeserializeOwned>(method: MethodKind, json: &str) -> Result<T, StateError> {
    serde_json::from_str(json).map_err(|error| StateError { method: method.name(), error })
}

/// The gate's values at one step, for the per-step log.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepValues {
    /// AIM: the proxy value Q^I(s, a_r).
    pub q_i: Option<f64>,
    /// AIM: the switch-to-human threshold beta.
    pub beta: Option<f64>,
    /// Ensembles: Var(a_r) minus the switch-to-human threshold (positive: the gate asks).
    pub uncertainty: Option<f64>,
}

/// One interactive learning method.
pub trait Method: Send {
    fn kind(&self) -> MethodKind;

    /// The gate: at encoded state `s` the agent proposes `a_r` and the expert would take `a_h`.
    /// Decides who acts and whether the expert had to watch (robot-gated methods through their
    /// [`crate::gate::RobotGate`], which knows whether a takeover goes on).
    fn gate(&mut self, learner: &Learner, s: &[f32], a_r: &[f32], a_h: &[f32]) -> Control;

    /// Whether the expert must give a_h at encoded state `s` with proposal `a_r`: exactly the
    /// `expert_involved` that [`Method::gate`] then returns (where it is false, the gate does not
    /// read a_h). Human-gated methods watch every step; robot-gated ones ask in their warm-up,
    /// during a takeover, and where their switch-to-human test holds.
    fn asks(&self, _learner: &Learner, _s: &[f32], _a_r: &[f32]) -> bool {
        true
    }

    /// Called after the step was stored in B_h (expert acted) or B_r (agent acted).
    fn after_step(&mut self, learner: &mut Learner, control: Control) -> Losses;

    /// Called when an episode ends (terminated or truncated).
    fn after_episode(&mut self, _learner: &mut Learner) -> Losses {
        Losses::default()
    }

    /// The gate's thresholds for the metrics, each under its column name (`aim.beta`,
    /// `ensemble_dagger.chi`, ...); the same names at every call, None where not set yet.
    fn gate_values(&self) -> Vec<(&'static str, Option<f64>)> {
        Vec::new()
    }

    /// What the per-step log records of the gate at state `s` with proposal `a_r`
    /// ([`crate::steplog`]): AIM's Q^I(s, a_r) and beta, an ensemble's Var(a_r) minus its
    /// threshold. Asked only when the run logs its steps.
    fn step_values(&self, _learner: &Learner, _s: &[f32], _a_r: &[f32]) -> StepValues {
        StepValues::default()
    }

    /// Still in a warm-up (AIM's human-gated trajectories, the ensembles' BC steps).
    fn in_warm_up(&self) -> bool {
        false
    }

    /// The method's own resumable state besides networks (a typed struct, [`encode_state`]).
    fn save_state(&self) -> String {
        "null".into()
    }
    fn load_state(&mut self, _json: &str) -> Result<(), StateError> {
        Ok(())
    }
    /// Networks of the method besides pi_r, by name, for the resumable state.
    fn nets(&self) -> Vec<(&'static str, &QNet)> {
        Vec::new()
    }
    fn nets_mut(&mut self) -> Vec<(&'static str, &mut QNet)> {
        Vec::new()
    }

    /// The ensemble the method acts with instead of pi_r (Ensemble-DAgger, Thrifty-DAgger):
    /// a_r is its action, its members are saved in the state and it is the checkpoint.
    fn ensemble(&self) -> Option<&Ensemble> {
        None
    }
    fn ensemble_mut(&mut self) -> Option<&mut Ensemble> {
        None
    }

    /// The agent's proposal a_r at encoded state `s`, where the method acts with something
    /// other than pi_r (an ensemble); None: a_r = mu_r(s) of `learner.policy`. The training loop
    /// and the evaluations act with it.
    fn act(&self, s: &[f32]) -> Option<Vec<f32>> {
        self.ensemble().map(|e| e.act(s))
    }
    /// Called right after the step was stored (in B_h when `control.expert_acts`, else B_r: it
    /// is that buffer's last row), with the environment's task-success flag of the step.
    fn observe_success(&mut self, _learner: &Learner, _control: Control, _success: bool) {}
    /// Policies of the method besides pi_r (ensemble members), by name, for the resumable state.
    fn policies(&self) -> Vec<(String, &Policy)> {
        self.ensemble().map(Ensemble::named).unwrap_or_default()
    }
    fn policies_mut(&mut self) -> Vec<(String, &mut Policy)> {
        self.ensemble_mut().map(Ensemble::named_mut).unwrap_or_default()
    }
    /// Writes what the method acts with (pi_r, or its ensemble) to a checkpoint
    /// (`best`/`last.safetensors`).
    fn save_checkpoint(&self, policy: &Policy, path: &std::path::Path) -> Result<(), crate::nets::NetError> {
        match self.ensemble() {
            Some(e) => e.save(path),
            None => policy.save(path),
        }
    }
    /// Reads a checkpoint written by [`Method::save_checkpoint`] (`aim eval`).
    fn load_checkpoint(&mut self, policy: &mut Policy, path: &std::path::Path) -> Result<(), crate::nets::NetError> {
        match self.ensemble_mut() {
            Some(e) => e.load(path),
            None => policy.load(path),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_ranks_are_distinct() {
        let mut ranks: Vec<usize> = MethodKind::ALL.iter().map(|m| m.cost_rank()).collect();
        ranks.sort_unstable();
        ranks.dedup();
        assert_eq!(ranks.len(), MethodKind::ALL.len());
        for m in MethodKind::ALL {
            assert_eq!(m.name().parse::<MethodKind>().unwrap(), m);
            let json = serde_json::to_string(&m).unwrap();
            assert_eq!(json, format!("\"{}\"", m.name()));
            assert_eq!(<MethodKind as clap::ValueEnum>::from_str(m.name(), false).unwrap(), m);
        }
        let e = "dagger".parse::<MethodKind>().unwrap_err();
        assert!(e.contains("unknown method `dagger`") && e.contains("hg-dagger"), "{e}");
        assert!(MethodKind::ThriftyDagger.cost_rank() < MethodKind::Aim.cost_rank());
        assert!(MethodKind::Aim.cost_rank() < MethodKind::Bc.cost_rank());
    }
}
