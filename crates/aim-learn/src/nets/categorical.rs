//! Categorical distribution over discrete actions, from logits.

use super::rng::UniformRng;

/// Softmax distribution of a logits vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Categorical {
    logits: Vec<f32>,
}

impl Categorical {
    /// From logits (any finite values).
    pub fn new(logits: &[f32]) -> Self {
        assert!(!logits.is_empty(), "no logits");
        Self { logits: logits.to_vec() }
    }

    /// The logits.
    pub fn logits(&self) -> &[f32] {
        &self.logits
    }

    /// Index of the largest logit (the first one on ties): the deterministic action.
    pub fn argmax(&self) -> usize {
        let mut best = 0;
        for (i, &v) in self.logits.iter().enumerate() {
            if v > self.logits[best] {
                best = i;
            }
        }
        best
    }

    /// `log softmax(logits)`.
    pub fn log_probs(&self) -> Vec<f32> {
        let max = self.logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        let lse = max + self.logits.iter().map(|&v| (v - max).exp()).sum::<f32>().ln();
        self.logits.iter().map(|&v| v - lse).collect()
    }

    /// `softmax(logits)`.
    pub fn probs(&self) -> Vec<f32> {
        self.log_probs().into_iter().map(f32::exp).collect()
    }

    /// A draw by inverse CDF with one uniform number from `rng`.
    pub fn sample(&self, rng: &mut impl UniformRng) -> usize {
        let u = rng.next_f64();
        let probs = self.probs();
        let mut acc = 0.0f64;
        for (i, &p) in probs.iter().enumerate() {
            acc += p as f64;
            if u < acc {
                return i;
            }
        }
        // Rounding left the total below u: the last action with positive probability.
        probs.iter().rposition(|&p| p > 0.0).unwrap_or(probs.len() - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::SplitMix64;

    #[test]
    fn argmax_takes_first_of_ties() {
        assert_eq!(Categorical::new(&[1.0, 3.0, 3.0, -1.0]).argmax(), 1);
    }

    #[test]
    fn probs_sum_to_one_and_sampling_follows_them() {
        let c = Categorical::new(&[0.0, (3.0f32).ln(), -100.0]);
        let p = c.probs();
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((p[1] - 0.75).abs() < 1e-6);
        let mut rng = SplitMix64::new(3);
        let mut counts = [0usize; 3];
        for _ in 0..20_000 {
            counts[c.sample(&mut rng)] += 1;
        }
        assert_eq!(counts[2], 0);
        let f1 = counts[1] as f64 / 20_000.0;
        assert!((f1 - 0.75).abs() < 0.015, "frequency {f1}");
        // Same seed, same draws.
        let mut a = SplitMix64::new(9);
        let mut b = SplitMix64::new(9);
        let da: Vec<usize> = (0..50).map(|_| c.sample(&mut a)).collect();
        let db: Vec<usize> = (0..50).map(|_| c.sample(&mut b)).collect();
        assert_eq!(da, db);
    }
}
