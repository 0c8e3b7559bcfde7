//! An ensemble of novice policies on bootstraps of B_h: the novice of the robot-gated baselines
//! Ensemble-DAgger (Menda et al. 2019) and Thrifty-DAgger (Hoque et al. 2021).
//!
//! - Members: `K` (default 5) [`Policy`] networks, each initialised from its own seed.
//! - Bootstraps, kept online as B_h grows ("online bagging", Oza and Russell 2001): when a row
//!   is added to B_h, every member draws a count `k ~ Poisson(1)` for it, once, and keeps it for
//!   the rest of the run. A member's bootstrap is the multiset in which row `i` appears `k_i`
//!   times; its minibatches are drawn uniformly with replacement from that multiset, which is
//!   resampling B_h with replacement (for a fixed B_h of n rows, multinomial(n, 1/n) counts and
//!   independent Poisson(1) counts agree as n grows). Counts are drawn once, not redrawn as B_h
//!   grows, so a member's earlier training stays on its own bootstrap. While a member's multiset
//!   is empty (each row is left out with probability e^-1, so only at the very start) it samples
//!   B_h uniformly.
//! - Action (the novice action a_r): continuous, the mean of the members' actions (Menda;
//!   Hoque's `Ensemble.act`); discrete, the argmax of the mean of the members' softmax
//!   probabilities (a soft vote; ties to the lowest index).
//! - Novelty (the ensemble variance): continuous, the mean over action dimensions of the
//!   population variance across members (Hoque's `np.square(np.std(vals, axis=0)).mean()`);
//!   discrete, the same over the members' probability vectors: the mean over actions of the
//!   variance across members of p_m(a). It lies in [0, 0.25] (a probability varies by at most
//!   0.25); 0 when all members output the same distribution. The variance of one-hot votes was
//!   not chosen: it jumps to >= 0.04 on any disagreement, so a threshold of 5e-3 would only mean
//!   "all members vote alike".
//!
//! Checkpoints: one safetensors file with every member's tensors under `member{m}.` (e.g.
//! `member3.l0.weight`); [`Ensemble::save`] / [`Ensemble::load`].

use std::path::Path;

use aim_envs::rng::{splitmix64, Pcg64};

use crate::agent::{Policy, Spaces};
use crate::buffer::Buffer;
use crate::nets::{Categorical, NetError, ParamSet};

/// K policies on Poisson(1) bootstraps of B_h.
#[derive(Clone)]
pub struct Ensemble {
    pub members: Vec<Policy>,
    /// `counts[m][i]`: how many times B_h row `i` is in member `m`'s bootstrap.
    counts: Vec<Vec<u8>>,
    /// `rows[m]`: member `m`'s bootstrap as a list of B_h rows (row `i` `counts[m][i]` times).
    rows: Vec<Vec<u32>>,
    discrete: bool,
    act_dim: usize,
}

/// The saved part of an ensemble besides its networks: the bootstrap counts.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnsembleState {
    pub counts: Vec<Vec<u8>>,
}

impl Ensemble {
    /// `k` members with Adam at `lr`; member `m` is initialised from `splitmix64(seed + m)`.
    pub fn new(spaces: &Spaces, k: usize, lr: f32, seed: u64) -> Self {
        let members = (0..k as u64).map(|m| Policy::new(spaces, lr, splitmix64(seed.wrapping_add(m)))).collect();
        Self { members, counts: vec![Vec::new(); k], rows: vec![Vec::new(); k], discrete: spaces.discrete(), act_dim: spaces.act_dim }
    }

    pub fn len(&self) -> usize {
        self.members.len()
    }

    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// B_h rows whose bootstrap counts are drawn.
    pub fn rows_seen(&self) -> usize {
        self.counts.first().map_or(0, Vec::len)
    }

    /// Member `m`'s bootstrap count of every B_h row seen.
    pub fn counts(&self, m: usize) -> &[u8] {
        &self.counts[m]
    }

    /// Draws the bootstrap counts of the B_h rows added since the last call (B_h now has
    /// `human_len` rows): for each new row, one Poisson(1) count per member.
    pub fn sync(&mut self, human_len: usize, rng: &mut Pcg64) {
        for i in self.rows_seen()..human_len {
            for m in 0..self.members.len() {
                let k = poisson1(rng);
                self.counts[m].push(k);
                self.rows[m].extend(std::iter::repeat_n(i as u32, k as usize));
            }
        }
    }

    /// One BC step (paper Eq. 9) for every member on a minibatch of `batch` rows from its own
    /// bootstrap, `grad_steps` times; draws the counts of new B_h rows first. Returns the mean
    /// loss over members and steps, or None while B_h is empty.
    pub fn train(&mut self, human: &Buffer, batch: usize, grad_steps: usize, rng: &mut Pcg64) -> Option<f32> {
        if human.is_empty() || self.members.is_empty() {
            return None;
        }
        self.sync(human.len(), rng);
        let ad = human.act_dim;
        let mut total = 0.0;
        for m in 0..self.members.len() {
            for _ in 0..grad_steps {
                let rows = &self.rows[m];
                let idx: Vec<usize> = if rows.is_empty() {
                    (0..batch).map(|_| rng.integers(0, human.len() as i64) as usize).collect()
                } else {
                    (0..batch).map(|_| rows[rng.integers(0, rows.len() as i64) as usize] as usize).collect()
                };
                let obs = human.obs_rows(&idx);
                let mut actions = Vec::with_capacity(batch * ad);
                for &i in &idx {
                    actions.extend_from_slice(&human.actions[i * ad..(i + 1) * ad]);
                }
                total += self.members[m].bc_step(&obs, &actions);
            }
        }
        Some(total / (self.members.len() * grad_steps) as f32)
    }

    /// Each member's outputs for a batch of encoded observations, flat `[batch, width]`:
    /// the actions (continuous) or the softmax probabilities (discrete).
    pub fn member_outputs(&self, obs: &[f32]) -> Vec<Vec<f32>> {
        self.members
            .iter()
            .map(|p| match p {
                Policy::Grid(net) => {
                    let n = net.config().n_outputs;
                    if obs.is_empty() {
                        return Vec::new();
                    }
                    net.forward(obs).chunks_exact(n).flat_map(|l| Categorical::new(l).probs()).collect()
                }
                Policy::Mlp(_) => p.act_batch(obs),
            })
            .collect()
    }

    /// The width of one member output row.
    fn width(&self) -> usize {
        match self.members.first() {
            Some(Policy::Grid(net)) => net.config().n_outputs,
            _ => self.act_dim,
        }
    }

    /// The novice's actions and the novelty (ensemble variance) for a batch, in one pass.
    pub fn act_and_variance(&self, obs: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let outs = self.member_outputs(obs);
        let (mean, var) = mean_and_variance(&outs, self.width());
        let actions = if self.discrete { mean.chunks_exact(self.width()).map(|p| Categorical::new(p).argmax() as f32).collect() } else { mean };
        (actions, var)
    }

    /// The novice's actions for a batch, flat `[batch, act_dim]`.
    pub fn act_batch(&self, obs: &[f32]) -> Vec<f32> {
        self.act_and_variance(obs).0
    }

    /// The novice's action at one encoded state.
    pub fn act(&self, s: &[f32]) -> Vec<f32> {
        self.act_batch(s)
    }

    /// The novelty (ensemble variance) at each state of a batch.
    pub fn variance(&self, obs: &[f32]) -> Vec<f32> {
        self.act_and_variance(obs).1
    }

    pub fn state(&self) -> EnsembleState {
        EnsembleState { counts: self.counts.clone() }
    }

    /// Restores the bootstrap counts (the networks are restored by the run's state).
    pub fn restore(&mut self, s: &EnsembleState) -> Result<(), String> {
        if s.counts.len() != self.members.len() || s.counts.windows(2).any(|w| w[0].len() != w[1].len()) {
            return Err(format!("ensemble state has {} members of unequal lengths; expected {}", s.counts.len(), self.members.len()));
        }
        self.counts = s.counts.clone();
        self.rows = s.counts.iter().map(|c| c.iter().enumerate().flat_map(|(i, &k)| std::iter::repeat_n(i as u32, k as usize)).collect()).collect();
        Ok(())
    }

    /// The members by name (`member0`, ...), for the run's resumable state.
    pub fn named(&self) -> Vec<(String, &Policy)> {
        self.members.iter().enumerate().map(|(m, p)| (format!("member{m}"), p)).collect()
    }

    pub fn named_mut(&mut self) -> Vec<(String, &mut Policy)> {
        self.members.iter_mut().enumerate().map(|(m, p)| (format!("member{m}"), p)).collect()
    }

    /// All members' weights in one parameter set, tensor names prefixed `member{m}.`.
    fn params(&self) -> ParamSet {
        let mut all = ParamSet::new();
        for (m, p) in self.members.iter().enumerate() {
            let ps = policy_params(p);
            for (i, spec) in ps.specs.iter().enumerate() {
                let k = all.push_zeros(&format!("member{m}.{}", spec.name), &spec.shape);
                all.get_mut(k).copy_from_slice(ps.get(i));
            }
        }
        all
    }

    /// Saves every member's weights in one safetensors file.
    pub fn save(&self, path: &Path) -> Result<(), NetError> {
        self.params().save(path)
    }

    /// Loads a file written by [`Ensemble::save`] for an ensemble of the same shape (weights
    /// only; the optimizers keep their state).
    pub fn load(&mut self, path: &Path) -> Result<(), NetError> {
        let mut all = self.params();
        all.load(path)?;
        let mut offset = 0;
        for p in &mut self.members {
            let mut snap = p.snapshot()?;
            let n = snap.params.len();
            snap.params.copy_from_slice(&all.data[offset..offset + n]);
            offset += n;
            p.restore(&snap)?;
        }
        Ok(())
    }
}

fn policy_params(p: &Policy) -> ParamSet {
    match p {
        Policy::Grid(n) => n.params(),
        Policy::Mlp(n) => n.params(),
    }
}

/// The mean over members and the novelty of each row: `outputs[m]` is member `m`'s flat
/// `[batch, width]` output. Novelty of a row = mean over the `width` columns of the population
/// variance (divided by K) across members.
pub fn mean_and_variance(outputs: &[Vec<f32>], width: usize) -> (Vec<f32>, Vec<f32>) {
    let k = outputs.len();
    let Some(first) = outputs.first() else { return (Vec::new(), Vec::new()) };
    let n = first.len();
    let mut mean = vec![0.0f64; n];
    for o in outputs {
        for (s, &v) in mean.iter_mut().zip(o) {
            *s += v as f64;
        }
    }
    mean.iter_mut().for_each(|s| *s /= k as f64);
    let mut var = vec![0.0f64; n / width.max(1)];
    for o in outputs {
        for (j, (&v, &mu)) in o.iter().zip(&mean).enumerate() {
            var[j / width] += (v as f64 - mu).powi(2);
        }
    }
    let var = var.into_iter().map(|s| (s / (k * width) as f64) as f32).collect();
    (mean.into_iter().map(|v| v as f32).collect(), var)
}

/// A Poisson(1) count (Knuth's product of uniforms), capped at 255.
pub fn poisson1(rng: &mut Pcg64) -> u8 {
    let limit = (-1.0f64).exp();
    let mut k = 0u8;
    let mut p = 1.0f64;
    loop {
        p *= (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        if p <= limit || k == u8::MAX {
            return k;
        }
        k += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::buffer::Transition;

    #[test]
    fn poisson_counts_have_mean_and_variance_one() {
        let mut rng = Pcg64::from_seed(5);
        let n = 20000;
        let draws: Vec<f64> = (0..n).map(|_| poisson1(&mut rng) as f64).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n as f64;
        let zeros = draws.iter().filter(|&&d| d == 0.0).count() as f64 / n as f64;
        assert!((mean - 1.0).abs() < 0.03 && (var - 1.0).abs() < 0.05, "{mean} {var}");
        assert!((zeros - (-1.0f64).exp()).abs() < 0.02, "{zeros}");
    }

    #[test]
    fn mean_and_population_variance_per_row() {
        // Two rows of two action dims, three members.
        let outs = vec![vec![0.0, 1.0, 0.5, 0.5], vec![0.0, 0.0, 0.5, 0.5], vec![0.0, -1.0, 0.5, 0.5]];
        let (mean, var) = mean_and_variance(&outs, 2);
        assert_eq!(mean, vec![0.0, 0.0, 0.5, 0.5]);
        // Row 0: dim 0 variance 0, dim 1 variance (1 + 0 + 1) / 3; mean over dims = 1/3.
        assert!((var[0] - 1.0 / 3.0).abs() < 1e-7, "{var:?}");
        assert_eq!(var[1], 0.0);
        // Probability vectors: two members at one-hot opposite ends give the largest variance.
        let (_, v) = mean_and_variance(&[vec![1.0, 0.0], vec![0.0, 1.0]], 2);
        assert_eq!(v, vec![0.25]);
    }

    fn buffer(n: usize) -> Buffer {
        let mut b = Buffer::new(3, 2);
        for i in 0..n {
            let v = i as f32 / n as f32;
            b.push(&Transition { obs: vec![v, -v, 1.0], action: vec![v, -v], next_obs: vec![0.0; 3], terminated: false, agent_action: vec![0.0, 0.0] });
        }
        b
    }

    fn spaces() -> Spaces {
        Spaces { obs_dim: 3, grid_channels: None, n_actions: None, act_dim: 2 }
    }

    #[test]
    fn bootstraps_are_drawn_once_per_row_and_restored() {
        let mut e = Ensemble::new(&spaces(), 5, 1e-3, 1);
        let mut rng = Pcg64::from_seed(2);
        let h = buffer(400);
        e.sync(300, &mut rng);
        let before: Vec<Vec<u8>> = (0..5).map(|m| e.counts(m).to_vec()).collect();
        e.sync(400, &mut rng);
        assert_eq!(e.rows_seen(), 400);
        for m in 0..5 {
            // Earlier rows keep their counts; the bootstrap has about |B_h| rows.
            assert_eq!(&e.counts(m)[..300], &before[m][..]);
            let total: usize = e.counts(m).iter().map(|&k| k as usize).sum();
            assert!((300..500).contains(&total), "{total}");
            assert_eq!(e.rows[m].len(), total);
        }
        assert_ne!(e.counts(0), e.counts(1), "members draw their own bootstraps");
        let mut f = Ensemble::new(&spaces(), 5, 1e-3, 1);
        f.restore(&e.state()).unwrap();
        assert_eq!(f.rows, e.rows);
        assert!(Ensemble::new(&spaces(), 4, 1e-3, 1).restore(&e.state()).is_err());
        // Training draws the counts of new rows itself.
        let mut g = Ensemble::new(&spaces(), 5, 1e-3, 1);
        assert!(g.train(&h, 8, 1, &mut rng).is_some());
        assert_eq!(g.rows_seen(), 400);
        assert!(g.train(&Buffer::new(3, 2), 8, 1, &mut rng).is_none());
    }

    #[test]
    fn members_differ_act_is_the_mean_and_saves_round_trip() {
        let e = Ensemble::new(&spaces(), 5, 1e-3, 1);
        let s = [0.3, -0.3, 1.0];
        let outs = e.member_outputs(&s);
        assert_ne!(outs[0], outs[1], "members start from their own seeds");
        let (mean, var) = mean_and_variance(&outs, 2);
        assert_eq!(e.act(&s), mean);
        assert_eq!(e.variance(&s), var);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("e.safetensors");
        e.save(&path).unwrap();
        let mut f = Ensemble::new(&spaces(), 5, 1e-3, 99);
        assert_ne!(f.act(&s), e.act(&s));
        f.load(&path).unwrap();
        assert_eq!(f.act(&s), e.act(&s));
        // A single policy's file is not an ensemble checkpoint.
        e.members[0].save(&path).unwrap();
        assert!(f.load(&path).is_err());
    }

    #[test]
    fn discrete_action_is_the_soft_vote() {
        let sp = Spaces { obs_dim: 147, grid_channels: Some(3), n_actions: Some(4), act_dim: 1 };
        let e = Ensemble::new(&sp, 3, 1e-3, 4);
        let s: Vec<f32> = (0..147).map(|i| (i % 11) as f32).collect();
        let outs = e.member_outputs(&s);
        assert_eq!(outs[0].len(), 4);
        assert!((outs[0].iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let (mean, var) = mean_and_variance(&outs, 4);
        assert_eq!(e.act(&s), vec![Categorical::new(&mean).argmax() as f32]);
        assert!(var[0] >= 0.0 && var[0] <= 0.25);
    }
}
