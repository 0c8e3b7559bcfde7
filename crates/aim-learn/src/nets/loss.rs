//! Losses shared by the hand-written and the burn implementations.

/// Activation applied to a network's last layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum OutAct {
    /// Raw outputs (logits, Q values).
    Identity,
    /// `tanh`, for bounded continuous actions.
    Tanh,
}

/// A training loss over the network's outputs `y` (`[batch, out]`, after the output activation).
#[derive(Debug, Clone, Copy)]
pub(crate) enum Loss<'a> {
    /// `mean over batch and outputs of (y - target)^2` (PyTorch `mse_loss`); target `[batch, out]`.
    Mse { target: &'a [f32] },
    /// `mean over batch of -log softmax(y)[label]` (PyTorch `cross_entropy`).
    CrossEntropy { labels: &'a [usize] },
    /// `sum_i weights[i] * (y[i, index[i]] - targets[i])^2`; `index` None means output 0.
    WeightedSq { index: Option<&'a [usize]>, targets: &'a [f32], weights: &'a [f32] },
    /// `sum_ij weights[i, j] * (y[i, j] - targets[i, j])^2`; targets and weights `[batch, out]`
    /// (several outputs of one sample regressed in one forward pass).
    MaskedSq { targets: &'a [f32], weights: &'a [f32] },
    /// A given gradient `d loss / d y` (`[batch, out]`, after the output activation), for a
    /// network trained through another one (the TD3-style actor: `-dQ/da / batch`). The value
    /// reported is `sum_ij dy[i, j] * y[i, j]`, the linear loss whose gradient this is.
    OutputGrad { dy: &'a [f32] },
}

impl Loss<'_> {
    /// Checks the lengths against `batch` and `out`; panics with a message on a mismatch.
    pub fn check(&self, batch: usize, out: usize) {
        match self {
            Loss::Mse { target } => assert_eq!(
                target.len(),
                batch * out,
                "MSE target has {} values, expected batch {batch} x {out}",
                target.len()
            ),
            Loss::CrossEntropy { labels } => {
                assert_eq!(labels.len(), batch, "need one label per sample");
                assert!(labels.iter().all(|&l| l < out), "label out of range 0..{out}");
            }
            Loss::WeightedSq { index, targets, weights } => {
                assert_eq!(targets.len(), batch, "need one target per sample");
                assert_eq!(weights.len(), batch, "need one weight per sample");
                match index {
                    Some(ix) => {
                        assert_eq!(ix.len(), batch, "need one output index per sample");
                        assert!(ix.iter().all(|&i| i < out), "output index out of range 0..{out}");
                    }
                    None => assert_eq!(out, 1, "output index needed when there are {out} outputs"),
                }
            }
            Loss::MaskedSq { targets, weights } => {
                assert_eq!(targets.len(), batch * out, "need batch {batch} x {out} targets");
                assert_eq!(weights.len(), batch * out, "need batch {batch} x {out} weights");
            }
            Loss::OutputGrad { dy } => assert_eq!(dy.len(), batch * out, "need batch {batch} x {out} output gradients"),
        }
    }

    /// Loss contribution of sample `i` (with output row `y`) and `d loss / d y` into `dy`.
    ///
    /// The batch mean (for `Mse` and `CrossEntropy`) is included through `batch`.
    #[inline]
    pub fn row(&self, i: usize, batch: usize, y: &[f32], dy: &mut [f32]) -> f64 {
        let out = y.len();
        match self {
            Loss::Mse { target } => {
                let t = &target[i * out..(i + 1) * out];
                let scale = 2.0 / (batch * out) as f32;
                let mut l = 0.0f64;
                for ((d, &yv), &tv) in dy.iter_mut().zip(y).zip(t) {
                    let e = yv - tv;
                    l += (e * e) as f64;
                    *d = scale * e;
                }
                l / (batch * out) as f64
            }
            Loss::CrossEntropy { labels } => {
                let max = y.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                let mut s = 0.0f32;
                for (d, &yv) in dy.iter_mut().zip(y) {
                    *d = (yv - max).exp();
                    s += *d;
                }
                let inv = 1.0 / s;
                let scale = 1.0 / batch as f32;
                for d in dy.iter_mut() {
                    *d *= inv * scale;
                }
                let lab = labels[i];
                dy[lab] -= scale;
                let lse = max as f64 + (s as f64).ln();
                (lse - y[lab] as f64) / batch as f64
            }
            Loss::WeightedSq { index, targets, weights } => {
                dy.fill(0.0);
                let j = index.map_or(0, |ix| ix[i]);
                let e = y[j] - targets[i];
                dy[j] = 2.0 * weights[i] * e;
                (weights[i] * e * e) as f64
            }
            Loss::MaskedSq { targets, weights } => {
                let (t, w) = (&targets[i * out..(i + 1) * out], &weights[i * out..(i + 1) * out]);
                let mut l = 0.0f64;
                for j in 0..out {
                    let e = y[j] - t[j];
                    dy[j] = 2.0 * w[j] * e;
                    l += (w[j] * e * e) as f64;
                }
                l
            }
            Loss::OutputGrad { dy: given } => {
                let g = &given[i * out..(i + 1) * out];
                dy.copy_from_slice(g);
                g.iter().zip(y).map(|(&a, &b)| (a * b) as f64).sum()
            }
        }
    }
}
