//! Shared machinery of the gate: the action difference f(a_r, a_h) (Eq. 2), the switch-back
//! threshold eps (Eq. 8), quantile thresholds, the robot-gated takeover ([`RobotGate`]: who is
//! in control), and the exact accounting of expert involvement (paper Sec. 5.2).

/// `||a_r - a_h||^2` for continuous actions; for discrete ones (single index) 0 when equal, 1
/// otherwise.
pub fn action_distance(a_r: &[f32], a_h: &[f32], discrete: bool) -> f32 {
    if discrete {
        if a_r == a_h {
            0.0
        } else {
            1.0
        }
    } else {
        a_r.iter().zip(a_h).map(|(x, y)| (x - y) * (x - y)).sum()
    }
}

/// `f(a_r, a_h)` of paper Eq. 2 (label `expeq`): `[||a_r - a_h||^2 > eps]` for continuous
/// actions, `[a_r != a_h]` for discrete ones (eps is ignored there).
pub fn action_differs(a_r: &[f32], a_h: &[f32], eps: f32, discrete: bool) -> bool {
    if discrete {
        a_r != a_h
    } else {
        action_distance(a_r, a_h, false) > eps
    }
}

/// The `q` quantile of `values` with linear interpolation between order statistics (numpy's
/// default `quantile` method). `None` for no values.
pub fn quantile(values: &[f32], q: f64) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mut v: Vec<f32> = values.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    let frac = (pos - lo as f64) as f32;
    Some(v[lo] + (v[hi] - v[lo]) * frac)
}

/// eps of Eq. 8 (label `eqswtorobot`): E_{(s, a_h) in B_h}[||a_r(s) - a_h||^2] with `a_r` the
/// agent's actions at the B_h states (for discrete actions: the rate of disagreement); 0 for an
/// empty B_h. Every robot-gated method switches back on it (the AIM appendix: "we use the same
/// switch-to-agent threshold").
pub fn mean_discrepancy(a_r: &[f32], a_h: &[f32], act_dim: usize, discrete: bool) -> f64 {
    let n = a_h.len() / act_dim.max(1);
    if n == 0 {
        return 0.0;
    }
    let total: f64 = (0..n).map(|i| action_distance(&a_r[i * act_dim..(i + 1) * act_dim], &a_h[i * act_dim..(i + 1) * act_dim], discrete) as f64).sum();
    total / n as f64
}

/// How a robot-gated method warms up before its gate opens.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WarmUp {
    /// BC: the expert drives `steps` steps (Ensemble-DAgger, Thrifty-DAgger).
    ExpertDrives { steps: u64 },
    /// Human-gated IIL (Alg. 1): the expert watches every step and takes over where
    /// f(a_r, a_h) = 1 with the simulated human's `eps` (AIM), until `end`.
    HumanGated { end: WarmUpEnd, eps: f32 },
}

/// When a human-gated warm-up ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WarmUpEnd {
    /// After this many expert-involved steps (the authors' code).
    Steps(u64),
    /// At the end of this many trajectories (the paper's n).
    Trajectories(u64),
}

/// Where a robot-gated method is: warming up, or gated with the expert in control or not.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Phase {
    /// The warm-up; counts finished trajectories and steps.
    WarmUp { trajectories: u64, steps: u64 },
    /// Robot-gated; `takeover` is true while the expert keeps control.
    RobotGated { takeover: bool },
}

/// What the warm-up had done when it ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WarmUpDone {
    pub steps: u64,
    pub trajectories: u64,
}

/// The takeover of every robot-gated method (AIM Alg. 2, Ensemble-DAgger, Thrifty-DAgger): it
/// owns who is in control. After the warm-up the agent acts until the method's switch-to-human
/// test holds; the expert then keeps control until the method's switch-back test holds on an
/// expert step (that agreeing step is still the expert's); an episode end hands control back.
/// A method supplies only the two tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotGate {
    pub warm_up: WarmUp,
    phase: Phase,
}

impl RobotGate {
    pub fn new(warm_up: WarmUp) -> Self {
        Self { warm_up, phase: Phase::WarmUp { trajectories: 0, steps: 0 } }
    }

    pub fn in_warm_up(&self) -> bool {
        matches!(self.phase, Phase::WarmUp { .. })
    }

    /// Whether the expert keeps control into the next step (a takeover goes on).
    pub fn takeover(&self) -> bool {
        self.phase == Phase::RobotGated { takeover: true }
    }

    /// Who controls this step. In the warm-up its rule decides; after it, a takeover goes on,
    /// or starts where `to_human()` holds (asked only while the agent is in control); on every
    /// expert step `to_agent()` says whether control goes back to the agent after it.
    pub fn control(&mut self, a_r: &[f32], a_h: &[f32], discrete: bool, to_human: impl FnOnce() -> bool, to_agent: impl FnOnce() -> bool) -> Control {
        match self.phase {
            Phase::WarmUp { .. } => {
                let expert_acts = match self.warm_up {
                    WarmUp::ExpertDrives { .. } => true,
                    WarmUp::HumanGated { eps, .. } => action_differs(a_r, a_h, eps, discrete),
                };
                Control { expert_acts, expert_involved: true }
            }
            Phase::RobotGated { takeover } => {
                let expert_acts = takeover || to_human();
                if expert_acts {
                    self.phase = Phase::RobotGated { takeover: !to_agent() };
                }
                Control { expert_acts, expert_involved: expert_acts }
            }
        }
    }

    /// Whether the expert is involved in this step, known before its action is: every step of
    /// the warm-up and of a takeover, else where `to_human()` holds. It is what
    /// [`RobotGate::control`] will return as `expert_involved` for the same `to_human`, so a
    /// caller can ask the expert for a_h only then (a person, [`crate::session`]).
    pub fn asks(&self, to_human: impl FnOnce() -> bool) -> bool {
        match self.phase {
            Phase::WarmUp { .. } | Phase::RobotGated { takeover: true } => true,
            Phase::RobotGated { takeover: false } => to_human(),
        }
    }

    /// Counts a step; `Some` when it ended a warm-up measured in steps (the gate is then open).
    pub fn after_step(&mut self) -> Option<WarmUpDone> {
        let Phase::WarmUp { trajectories, steps } = &mut self.phase else { return None };
        *steps += 1;
        let done = match self.warm_up {
            WarmUp::ExpertDrives { steps: n } | WarmUp::HumanGated { end: WarmUpEnd::Steps(n), .. } => *steps >= n,
            WarmUp::HumanGated { end: WarmUpEnd::Trajectories(_), .. } => false,
        };
        let out = WarmUpDone { steps: *steps, trajectories: *trajectories };
        done.then(|| self.open(out))
    }

    /// The episode ended: a takeover ends with it. `Some` when it ended a warm-up measured in
    /// trajectories.
    pub fn after_episode(&mut self) -> Option<WarmUpDone> {
        match &mut self.phase {
            Phase::WarmUp { trajectories, steps } => {
                *trajectories += 1;
                let out = WarmUpDone { steps: *steps, trajectories: *trajectories };
                match self.warm_up {
                    WarmUp::HumanGated { end: WarmUpEnd::Trajectories(n), .. } if out.trajectories >= n => Some(self.open(out)),
                    _ => None,
                }
            }
            Phase::RobotGated { takeover } => {
                *takeover = false;
                None
            }
        }
    }

    fn open(&mut self, done: WarmUpDone) -> WarmUpDone {
        self.phase = Phase::RobotGated { takeover: false };
        done
    }

    /// The phase, for the resumable state.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn restore(&mut self, phase: Phase) {
        self.phase = phase;
    }
}

/// Who controlled one step, and whether the expert had to watch it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Control {
    /// The expert's action was executed (the step goes to B_h).
    pub expert_acts: bool,
    /// The expert had to pay attention: every step of a human-gated method or of a warm-up,
    /// the takeover steps of a robot-gated method.
    pub expert_involved: bool,
}

/// Counts of the protocol (paper Sec. 5.2).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Accounting {
    /// Steps the expert had to watch: the budget (2,000 in the paper).
    pub expert_involved_steps: u64,
    /// |B_h|: steps the expert controlled.
    pub expert_data: u64,
    /// All environment steps.
    pub total_steps: u64,
    /// Takeovers that started (a run of consecutive expert-controlled steps).
    pub takeovers: u64,
    pub episodes: u64,
    /// The expert controlled the previous step of the current episode.
    #[serde(default)]
    pub expert_in_control: bool,
}

impl Accounting {
    /// Records one step; returns whether it starts a takeover (the expert acts and the previous
    /// step of the episode was the agent's, or there was none).
    pub fn record(&mut self, c: Control) -> bool {
        self.total_steps += 1;
        if c.expert_involved {
            self.expert_involved_steps += 1;
        }
        let starts = c.expert_acts && !self.expert_in_control;
        if c.expert_acts {
            self.expert_data += 1;
        }
        self.takeovers += starts as u64;
        self.expert_in_control = c.expert_acts;
        starts
    }

    /// Records the end of an episode.
    pub fn end_episode(&mut self) {
        self.episodes += 1;
        self.expert_in_control = false;
    }

    /// Overall intervention rate: expert data / total data.
    pub fn intervention_rate(&self) -> f64 {
        if self.total_steps == 0 {
            0.0
        } else {
            self.expert_data as f64 / self.total_steps as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_matches_numpy_linear() {
        // np.quantile([1, 2, 3, 4, 10], 0.95) = 8.8
        assert!((quantile(&[4.0, 1.0, 10.0, 3.0, 2.0], 0.95).unwrap() - 8.8).abs() < 1e-6);
        assert_eq!(quantile(&[5.0], 0.3), Some(5.0));
        assert_eq!(quantile(&[], 0.5), None);
        assert_eq!(quantile(&[0.0, 1.0], 0.5), Some(0.5));
    }

    #[test]
    fn differences() {
        assert!(action_differs(&[1.0], &[2.0], 0.0, true));
        assert!(!action_differs(&[2.0], &[2.0], 10.0, true));
        assert_eq!(action_distance(&[0.0, 1.0], &[1.0, -1.0], false), 5.0);
        assert!(!action_differs(&[0.0, 1.0], &[1.0, -1.0], 5.0, false));
        assert!(action_differs(&[0.0, 1.0], &[1.0, -1.0], 4.9, false));
    }

    #[test]
    fn the_takeover_lasts_until_the_switch_back_step_which_is_the_experts() {
        let mut g = RobotGate::new(WarmUp::ExpertDrives { steps: 2 });
        // The BC warm-up: the expert drives, the tests are not asked.
        let never = || -> bool { panic!("asked in the warm-up") };
        assert_eq!(g.control(&[0.0], &[1.0], true, never, never), Control { expert_acts: true, expert_involved: true });
        assert_eq!(g.after_step(), None);
        g.control(&[0.0], &[1.0], true, never, never);
        assert_eq!(g.after_step(), Some(WarmUpDone { steps: 2, trajectories: 0 }));
        // Gated: the agent acts unwatched while the switch-to-human test fails.
        assert_eq!(g.control(&[0.0], &[1.0], true, || false, never), Control { expert_acts: false, expert_involved: false });
        // A takeover starts, the actions disagree: the expert keeps control, not asking again.
        assert!(g.control(&[0.0], &[1.0], true, || true, || false).expert_acts);
        assert!(g.takeover());
        assert!(g.control(&[0.0], &[1.0], true, never, || false).expert_acts);
        // The agreeing step is still the expert's; then the agent.
        assert!(g.control(&[1.0], &[1.0], true, never, || true).expert_acts);
        assert!(!g.takeover());
        assert!(!g.control(&[0.0], &[1.0], true, || false, never).expert_acts);
        // An episode end hands control back.
        g.control(&[0.0], &[1.0], true, || true, || false);
        assert!(g.takeover());
        assert_eq!(g.after_episode(), None);
        assert!(!g.takeover());
    }

    #[test]
    fn a_human_gated_warm_up_takes_over_on_disagreement_and_ends_by_trajectories_or_steps() {
        let mut g = RobotGate::new(WarmUp::HumanGated { end: WarmUpEnd::Trajectories(2), eps: 0.0 });
        let never = || -> bool { panic!() };
        assert_eq!(g.control(&[1.0], &[1.0], true, never, never), Control { expert_acts: false, expert_involved: true });
        assert!(g.control(&[0.0], &[1.0], true, never, never).expert_acts);
        assert_eq!(g.after_step(), None);
        assert_eq!(g.after_episode(), None);
        assert_eq!(g.after_episode(), Some(WarmUpDone { steps: 1, trajectories: 2 }));
        assert!(!g.in_warm_up());
        let mut g = RobotGate::new(WarmUp::HumanGated { end: WarmUpEnd::Steps(1), eps: 0.0 });
        assert_eq!(g.after_step(), Some(WarmUpDone { steps: 1, trajectories: 0 }));
    }

    #[test]
    fn eps_is_the_mean_squared_discrepancy() {
        assert_eq!(mean_discrepancy(&[0.0, 0.0, 1.0, 1.0], &[1.0, 0.0, 1.0, 3.0], 2, false), 2.5);
        assert_eq!(mean_discrepancy(&[1.0, 2.0], &[1.0, 3.0], 1, true), 0.5);
        assert_eq!(mean_discrepancy(&[], &[], 2, false), 0.0);
    }

    #[test]
    fn accounting_counts_takeovers_and_rate() {
        let mut a = Accounting::default();
        let agent = Control { expert_acts: false, expert_involved: false };
        let expert = Control { expert_acts: true, expert_involved: true };
        assert!(!a.record(agent));
        assert!(a.record(expert));
        assert!(!a.record(expert));
        a.record(agent);
        assert_eq!((a.total_steps, a.expert_data, a.expert_involved_steps, a.takeovers), (4, 2, 2, 1));
        a.record(expert);
        a.end_episode();
        assert!(a.record(expert), "an episode's first expert step starts a takeover");
        assert_eq!((a.takeovers, a.episodes), (3, 1));
        assert_eq!(a.intervention_rate(), 4.0 / 6.0);
    }
}
