//! Replay buffers: the human buffer B_h and the novice buffer B_r.
//!
//! Observations are stored already encoded for the networks (flat `f32`, see
//! [`crate::agent::encode_obs`]); actions as flat `f32` (a discrete action is its index).
//! B_h holds `(s, a_h, s', a_r)` for every step the expert controlled (`a_r`: what the agent
//! proposed there); B_r holds `(s, a_r, s')` for every step the agent controlled. B_h also marks
//! the steps on which a takeover started (PVP masks their TD error).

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
    /// The row is the first expert-controlled step of a takeover (the previous step of its
    /// episode was the agent's, or it opened the episode); false in B_r.
    pub takeover_start: Vec<bool>,
}

/// Rows gathered from one or two buffers.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub terminated: Vec<bool>,
    pub agent_actions: Vec<f32>,
    pub takeover_start: Vec<bool>,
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
        Self { obs_dim, act_dim, obs: vec![], actions: vec![], next_obs: vec![], terminated: vec![], agent_actions: vec![], takeover_start: vec![] }
    }

    pub fn len(&self) -> usize {
        self.terminated.len()
    }

    pub fn is_empty(&self) -> bool {
        self.terminated.is_empty()
    }

    /// Appends a step that did not start a takeover (every B_r step).
    pub fn push(&mut self, t: &Transition) {
        self.push_step(t, false);
    }

    /// Appends a step; `takeover_start`: the expert took control on it (see
    /// [`Buffer::takeover_start`]).
    pub fn push_step(&mut self, t: &Transition, takeover_start: bool) {
        assert_eq!(t.obs.len(), self.obs_dim);
        assert_eq!(t.next_obs.len(), self.obs_dim);
        assert_eq!(t.action.len(), self.act_dim);
        assert_eq!(t.agent_action.len(), self.act_dim);
        self.obs.extend_from_slice(&t.obs);
        self.actions.extend_from_slice(&t.action);
        self.next_obs.extend_from_slice(&t.next_obs);
        self.terminated.push(t.terminated);
        self.agent_actions.extend_from_slice(&t.agent_action);
        self.takeover_start.push(takeover_start);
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
            batch.takeover_start.push(self.takeover_start[i]);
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
    sample_union_marked(a, b, n, rng).0
}

/// [`sample_union`], also saying of each row whether it came from `a` (the same draws).
pub fn sample_union_marked(a: &Buffer, b: &Buffer, n: usize, rng: &mut Pcg64) -> (Batch, Vec<bool>) {
    let total = a.len() + b.len();
    let mut batch = Batch::default();
    let idx = sample_indices(total, n, rng);
    let from_a: Vec<bool> = idx.iter().map(|&i| i < a.len()).collect();
    for i in idx {
        if i < a.len() {
            a.gather_into(&[i], &mut batch);
        } else {
            b.gather_into(&[i - a.len()], &mut batch);
        }
    }
    (batch, from_a)
}

/// A balanced batch (PVP): `n / 2` rows from `a` followed by `n - n / 2` from `b`, each
/// uniform with replacement; all `n` from one buffer while the other is empty. Returns the
/// batch and how many of its leading rows came from `a`.
pub fn sample_balanced(a: &Buffer, b: &Buffer, n: usize, rng: &mut Pcg64) -> (Batch, usize) {
    let from_a = match (a.is_empty(), b.is_empty()) {
        (false, false) => n / 2,
        (false, true) => n,
        (true, _) => 0,
    };
    let mut batch = Batch::default();
    a.gather_into(&sample_indices(a.len(), from_a, rng), &mut batch);
    b.gather_into(&sample_indices(b.len(), n - from_a, rng), &mut batch);
    (batch, from_a)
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
        let (u, from_a) = sample_union_marked(&a, &b, 50, &mut rng);
        assert!(u.terminated.iter().zip(&from_a).all(|(&t, &fa)| t != fa), "a's rows are the non-terminal ones");
        assert!(Buffer::new(2, 1).sample(3, &mut rng).is_empty());
    }

    #[test]
    fn takeover_starts_are_stored_and_gathered() {
        let mut a = Buffer::new(2, 1);
        a.push_step(&t(1.0), true);
        a.push(&t(2.0));
        assert_eq!(a.takeover_start, vec![true, false]);
        let mut b = Batch::default();
        a.gather_into(&[1, 0, 0], &mut b);
        assert_eq!(b.takeover_start, vec![false, true, true]);
        assert_eq!(b.obs, vec![2.0, 2.0, 1.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn balanced_batches_take_half_from_each_buffer() {
        let (mut h, mut r) = (Buffer::new(2, 1), Buffer::new(2, 1));
        let mut rng = Pcg64::from_seed(4);
        // Only one buffer has data: the whole batch comes from it.
        assert!(sample_balanced(&h, &r, 5, &mut rng).0.is_empty());
        h.push_step(&t(1.0), true);
        let (batch, from_h) = sample_balanced(&h, &r, 5, &mut rng);
        assert_eq!((batch.len(), from_h), (5, 5));
        // Both: the first n / 2 rows from B_h, the rest from B_r, however unequal the sizes.
        for k in 0..50 {
            r.push(&t(10.0 + k as f32));
        }
        let (batch, from_h) = sample_balanced(&h, &r, 9, &mut rng);
        assert_eq!((batch.len(), from_h), (9, 4));
        assert!(batch.actions[..4].iter().all(|&a| a == 1.0));
        assert!(batch.actions[4..].iter().all(|&a| a >= 10.0));
        assert_eq!(batch.takeover_start, [vec![true; 4], vec![false; 5]].concat());
        let (batch, from_h) = sample_balanced(&Buffer::new(2, 1), &r, 3, &mut rng);
        assert_eq!((batch.len(), from_h), (3, 0));
    }
}
