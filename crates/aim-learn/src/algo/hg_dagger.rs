//! HG-DAgger (Kelly et al. 2019), human-gated IIL as paper Alg. 1 (label `humangated_iil`):
//! the expert watches every step and takes over while its action differs from the agent's,
//! `f(a_r, a_h) = 1` (paper Eq. 2, label `expeq`), handing back when they agree. Only expert
//! steps are learned from (B_h); pi_r is trained by BC on B_h after every step.

use super::{Learner, Losses, Method, MethodKind};
use crate::gate::{action_differs, Control};

pub struct HgDagger {
    /// eps of f(a_r, a_h) for continuous actions: the simulated human's tolerance.
    pub expert_eps: f32,
}

impl Method for HgDagger {
    fn kind(&self) -> MethodKind {
        MethodKind::HgDagger
    }

    /// Alg. 1: the human observes (s, a_r) and intervenes when f(a_r, a_h) = 1. Every step is
    /// expert-involved: the human monitors all of them.
    fn gate(&mut self, l: &Learner, _s: &[f32], a_r: &[f32], a_h: &[f32]) -> Control {
        Control { expert_acts: action_differs(a_r, a_h, self.expert_eps, l.spaces.discrete()), expert_involved: true }
    }

    /// Alg. 1: "Train pi_r on B_h via imitation learning" at every timestep.
    fn after_step(&mut self, learner: &mut Learner, _: Control) -> Losses {
        Losses { policy: learner.train_policy(), proxy_q: None }
    }
}
