//! Behaviour cloning: the expert controls every step (2K expert steps = 2K total); pi_r is
//! trained on B_h by the BC loss (paper Eq. 9, label `eq:bcloss`) after every step.

use super::{Learner, Losses, Method, MethodKind};
use crate::gate::Control;

pub struct Bc;

impl Method for Bc {
    fn kind(&self) -> MethodKind {
        MethodKind::Bc
    }

    /// The expert drives and, by definition, watches every step.
    fn gate(&mut self, _: &Learner, _s: &[f32], _a_r: &[f32], _a_h: &[f32]) -> Control {
        Control { expert_acts: true, expert_involved: true }
    }

    fn after_step(&mut self, learner: &mut Learner, _: Control) -> Losses {
        Losses { policy: learner.train_policy(), proxy_q: None }
    }
}
