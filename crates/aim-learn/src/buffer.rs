//! Replay buffers: the human buffer B_h and the novice buffer B_r.
//!
//! Observations are stored already encoded for the networks (flat `f32`, see
//! [`crate::agent::encode_obs`]); actions as flat `f32` (a discrete action is its index).
//! B_h holds `(s, a_h, s', a_r)` for every step the expert controlled (`a_r`: what the agent
//! proposed there); B_r holds `(s, a_r, s')` for every step the agent controlled.

use aim_envs::rng::Pcg64;

/// One stored step.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub obs: Vec<f32>,
    /// The action executed (a_h in B_h, a_r in B_r).
    pub action: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// `s'` is terminal (no bootstrapping from it).
    pub terminated: bool,
    /// The agent's proposal at `s` (equal to `action` in B_r).
    pub agent_action: Vec<f32>,
}

/// A growing buffer of transitions in flat arrays (no capacity limit: interactive imitation
/// collects thousands of steps, not millions).
#[derive(Debug, Clone, PartialEq)]
pub struct Buffer {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub terminated: Vec<bool>,
    pub agent_actions: Vec<f32>,
}

/// Rows gathered from one or two buffers.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub terminated: Vec<bool>,
    pub agent_actions: Vec<f32>,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.terminated.len()
    }
    pub fn is_empty(&self) -> bool {
        self.terminated.is_empty()
    }
}

impl Buffer {
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self { obs_dim, act_dim, obs: vec![], actions: vec![], next_obs: vec![], terminated: vec![], agent_actions: vec![] }
    }

    pub fn len(&self) -> usize {
        self.terminated.len()
    }

    pub fn is_empty(&self) -> bool {
        self.terminated.is_empty()
    }

    pub fn push(&mut self, t: &Transition) {
        assert_eq!(t.obs.len(), self.obs_dim);
        assert_eq!(t.next_obs.len(), self.obs_dim);
        assert_eq!(t.action.len(), self.act_dim);
        assert_eq!(t.agent_action.len(), self.act_dim);
        self.obs.extend_from_slice(&t.obs);
        self.actions.extend_from_slice(&t.action);
        self.next_obs.extend_from_slice(&t.next_obs);
        self.terminated.push(t.terminated);
        self.agent_actions.extend_from_slice(&t.agent_action);
    }

    /// Observations of rows `i` (for thresholds computed over the buffer).
    pub fn obs_rows(&self, idx: &[usize]) -> Vec<f32> {
        let d = self.obs_dim;
        let mut out = Vec::with_capacity(idx.len() * d);
        for &i in idx {
            out.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
        }
        out
    }

    /// Appends rows `idx` to `batch`.
    pub fn gather_into(&self, idx: &[usize], batch: &mut Batch) {
        let (d, a) = (self.obs_dim, self.act_dim);
        for &i in idx {
            batch.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            batch.next_obs.extend_from_slice(&self.next_obs[i * d..(i + 1) * d]);
            batch.actions.extend_from_slice(&self.actions[i * a..(i + 1) * a]);
            batch.agent_actions.extend_from_slice(&self.agent_actions[i * a..(i + 1) * a]);
            batch.terminated.push(self.terminated[i]);
        }
    }

    /// `n` rows drawn uniformly with replacement.
    pub fn sample(&self, n: usize, rng: &mut Pcg64) -> Batch {
        let idx = sample_indices(self.len(), n, rng);
        let mut b = Batch::default();
        self.gather_into(&idx, &mut b);
        b
    }
}

/// `n` indices in `0..len`, uniform with replacement (none when `len` is 0).
pub fn sample_indices(len: usize, n: usize, rng: &mut Pcg64) -> Vec<usize> {
    if len == 0 {
        return Vec::new();
    }
    (0..n).map(|_| rng.integers(0, len as i64) as usize).collect()
}

/// `n` rows drawn uniformly from the union of two buffers (B_h u B_r), with replacement.
pub fn sample_union(a: &Buffer, b: &Buffer, n: usize, rng: &mut Pcg64) -> Batch {
    let total = a.len() + b.len();
    let mut batch = Batch::default();
    let idx = sample_indices(total, n, rng);
    for i in idx {
        if i < a.len() {
            a.gather_into(&[i], &mut batch);
        } else {
            b.gather_into(&[i - a.len()], &mut batch);
        }
    }
    batch
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: f32) -> Transition {
        Transition { obs: vec![v, v], action: vec![v], next_obs: vec![v + 1.0, v + 1.0], terminated: v > 2.0, agent_action: vec![-v] }
    }

    #[test]
    fn push_sample_and_union() {
        let mut a = Buffer::new(2, 1);
        let mut b = Buffer::new(2, 1);
        a.push(&t(1.0));
        b.push(&t(3.0));
        let mut rng = Pcg64::from_seed(0);
        let s = a.sample(4, &mut rng);
        assert_eq!(s.obs, vec![1.0; 8]);
        assert_eq!(s.agent_actions, vec![-1.0; 4]);
        let u = sample_union(&a, &b, 200, &mut rng);
        let from_b = u.terminated.iter().filter(|&&x| x).count();
        assert!(from_b > 60 && from_b < 140, "{from_b}");
        assert!(Buffer::new(2, 1).sample(3, &mut rng).is_empty());
    }
}
