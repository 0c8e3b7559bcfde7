//! The methods, one file each, on the shared [`Learner`] (policy, buffers, generator) and gate
//! machinery ([`crate::gate`]). Each file holds only what makes its method different: the gate
//! (who controls a step) and what is trained after it.

use aim_envs::rng::Pcg64;

use crate::agent::{Policy, Spaces};
use crate::buffer::Buffer;
use crate::gate::Control;

pub mod aim;
pub mod aim_reward;
pub mod bc;
pub mod ensemble_dagger;
pub mod hg_dagger;
pub mod thrifty_dagger;
pub mod pvp;

/// The method names accepted by `aim train --method`.
pub const METHODS: &[&str] = &["aim", "bc", "hg-dagger", "ensemble-dagger", "thrifty-dagger", "pvp", "aim-no-td", "aim-reward"];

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
}

impl Learner {
    /// "Train pi_r on B_h": `grad_steps` Adam steps of the BC loss on minibatches of B_h.
    /// Returns the mean loss, or None while B_h is empty.
    pub fn train_policy(&mut self) -> Option<f32> {
        if self.human.is_empty() {
            return None;
        }
        let mut total = 0.0;
        for _ in 0..self.grad_steps {
            let batch = self.human.sample(self.batch_size, &mut self.rng);
            total += self.policy.bc_step(&batch.obs, &batch.actions);
        }
        Some(total / self.grad_steps as f32)
    }
}

/// What a step's training produced, for the metrics.
#[derive(Debug, Clone, Copy, Default)]
pub struct Losses {
    pub policy: Option<f32>,
    pub proxy_q: Option<f32>,
}

/// The gate's current thresholds, for the metrics (None where a method has none).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GateValues {
    pub beta: Option<f64>,
    pub eps: Option<f64>,
}

/// One interactive learning method.
pub trait Method: Send {
    fn name(&self) -> &'static str;

    /// The gate: at encoded state `s` the agent proposes `a_r` and the expert would take
    /// `a_h`; `expert_in_control` says whether the expert controlled the previous step of this
    /// episode. Decides who acts and whether the expert had to watch.
    fn gate(&mut self, learner: &Learner, s: &[f32], a_r: &[f32], a_h: &[f32], expert_in_control: bool) -> Control;

    /// Called after the step was stored in B_h (expert acted) or B_r (agent acted).
    fn after_step(&mut self, learner: &mut Learner, control: Control) -> Losses;

    /// Called when an episode ends (terminated or truncated).
    fn after_episode(&mut self, _learner: &mut Learner) -> Losses {
        Losses::default()
    }

    fn gate_values(&self) -> GateValues {
        GateValues::default()
    }

    /// Still in a human-gated warm-up (AIM's first trajectories).
    fn in_warm_up(&self) -> bool {
        false
    }

    /// The method's own state for resuming (networks are saved by [`Method::save_nets`]).
    fn state(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
    fn restore(&mut self, _state: &serde_json::Value) -> Result<(), String> {
        Ok(())
    }
    /// Networks of the method besides pi_r, by name, for checkpoints.
    fn nets(&self) -> Vec<(&'static str, &crate::agent::QNet)> {
        Vec::new()
    }
    fn nets_mut(&mut self) -> Vec<(&'static str, &mut crate::agent::QNet)> {
        Vec::new()
    }

    /// The agent's proposal a_r at encoded state `s`, where the method acts with something
    /// other than pi_r (an ensemble); None: a_r = mu_r(s) of `learner.policy`. The training loop
    /// and the evaluations act with it.
    fn act(&self, _s: &[f32]) -> Option<Vec<f32>> {
        None
    }
    /// Called right after the step was stored (in B_h when `control.expert_acts`, else B_r: it
    /// is that buffer's last row), with the environment's task-success flag of the step.
    fn observe_success(&mut self, _learner: &Learner, _control: Control, _success: bool) {}
    /// Policies of the method besides pi_r (ensemble members), by name, for the resumable state.
    fn policies(&self) -> Vec<(String, &Policy)> {
        Vec::new()
    }
    fn policies_mut(&mut self) -> Vec<(String, &mut Policy)> {
        Vec::new()
    }
    /// Writes what the method acts with to a checkpoint (`best`/`last.safetensors`); default:
    /// pi_r's weights.
    fn save_checkpoint(&self, policy: &Policy, path: &std::path::Path) -> Result<(), crate::nets::NetError> {
        policy.save(path)
    }
    /// Reads a checkpoint written by [`Method::save_checkpoint`] (`aim eval`).
    fn load_checkpoint(&mut self, policy: &mut Policy, path: &std::path::Path) -> Result<(), crate::nets::NetError> {
        policy.load(path)
    }
}
