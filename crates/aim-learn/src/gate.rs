//! Shared machinery of the gate: the action difference, quantile thresholds, and the exact
//! accounting of expert involvement (paper Sec. 5.2).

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
}

impl Accounting {
    /// Records one step; `prev_expert` is whether the previous step of the same episode was the
    /// expert's (a takeover starts when it was not).
    pub fn record(&mut self, c: Control, prev_expert: bool) {
        self.total_steps += 1;
        if c.expert_involved {
            self.expert_involved_steps += 1;
        }
        if c.expert_acts {
            self.expert_data += 1;
            if !prev_expert {
                self.takeovers += 1;
            }
        }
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
    fn accounting_counts_takeovers_and_rate() {
        let mut a = Accounting::default();
        let agent = Control { expert_acts: false, expert_involved: false };
        let expert = Control { expert_acts: true, expert_involved: true };
        a.record(agent, false);
        a.record(expert, false);
        a.record(expert, true);
        a.record(agent, true);
        assert_eq!((a.total_steps, a.expert_data, a.expert_involved_steps, a.takeovers), (4, 2, 2, 1));
        assert_eq!(a.intervention_rate(), 0.5);
    }
}
