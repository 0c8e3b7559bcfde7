//! MetaDrive's own PPO expert, run natively.
//!
//! `metadrive-simulator` 0.4.3 ships a PPO policy trained by its authors
//! (`metadrive/examples/ppo_expert/numpy_expert.py`, weights `expert_weights.npz`, Apache-2.0; the
//! licence and NOTICE are in `crates/aim-envs/assets/`). This module embeds those weights (converted
//! to safetensors, float32, unchanged) and reproduces its forward pass:
//!
//! ```text
//! x  = obs275 with x[10] = 1 - x[10] and x[15] = 1 - x[15]     ("coordinate correction")
//! h1 = tanh(x  · fc_1.kernel   + fc_1.bias)                   275 -> 256
//! h2 = tanh(h1 · fc_2.kernel   + fc_2.bias)                   256 -> 256
//! y  =      h2 · fc_out.kernel + fc_out.bias                  256 -> 4   (no activation)
//! mean = y[0..2], log_std = y[2..4]                           (steering, throttle/brake)
//! ```
//!
//! Upstream returns `mean` unclipped when deterministic and a draw of `N(mean, exp(log_std))`
//! unclipped otherwise; the environment clips every action to `[-1, 1]` before applying it, so
//! [`PpoExpert::act_deterministic`] and [`PpoExpert::act_sampled`] return the clipped action, which
//! is what the car executes.
//!
//! # The 275-float observation
//!
//! The expert observes with its own `LidarStateObservation` (lidar 240 rays of 50 m,
//! `num_others = 4`, no side or lane-line detectors, no noise). It is the environment's 259-float
//! observation with 16 floats inserted after index 18, before the 240 lidar values:
//! `[0..19)` state and navigation, `[19..35)` the four nearest other vehicles, `[35..275)` lidar.
//! The layout belongs to the environment ([`super::observation`]); it is re-exported here. See
//! [`expert_observation`] and [`OtherVehicle`].

use std::fmt;

pub use super::observation::{
    expert_observation, within_detection_range, OtherVehicle, ENV_OBS_DIM, EXPERT_OBS_DIM, MAX_SPEED_KMH, NUM_OTHERS,
    PERCEIVE_DISTANCE_M, STATE_DIM,
};

/// Width of the two hidden layers.
pub const HIDDEN: usize = 256;
/// Dimension of an action: (steering, throttle/brake).
pub const ACTION_DIM: usize = 2;
/// Entries of the 275-float observation that the expert flips (`x = 1 - x`) before its network:
/// the lateral coordinate of each navigation checkpoint (upstream's "coordinate correction").
pub const FLIPPED_ENTRIES: [usize; 2] = [10, 15];

/// The weights shipped with the crate (safetensors, float32, kernels stored `[in, out]`).
pub static EMBEDDED_WEIGHTS: &[u8] = include_bytes!("../../assets/metadrive_ppo_expert.safetensors");

/// Why a safetensors file could not be read as the expert's weights.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PpoExpertError {
    /// The bytes are not a valid safetensors file.
    #[error("invalid safetensors file: {0}")]
    Format(String),
    /// A required tensor is absent.
    #[error("tensor `{0}` is missing")]
    Missing(String),
    /// A tensor has the wrong shape.
    #[error("tensor `{name}` has shape {found:?}, expected {expected:?}")]
    Shape { name: String, expected: Vec<usize>, found: Vec<usize> },
    /// A tensor is not float32.
    #[error("tensor `{name}` has dtype {found}, expected F32")]
    Dtype { name: String, found: String },
    /// A tensor holds NaN or an infinity.
    #[error("tensor `{0}` holds a non-finite value")]
    NonFinite(String),
}

/// MetaDrive's PPO expert: a tanh MLP 275 -> 256 -> 256 -> 4 in f32.
///
/// Holds about 550 KB of weights; `Send + Sync`, so one instance (behind an `Arc`) can serve many
/// threads.
#[derive(Clone, PartialEq)]
pub struct PpoExpert {
    /// `fc_1.kernel`, row-major `[in = 275][out = 256]`.
    w1: Vec<f32>,
    b1: Vec<f32>,
    /// `fc_2.kernel`, row-major `[in = 256][out = 256]`.
    w2: Vec<f32>,
    b2: Vec<f32>,
    /// `fc_out.kernel`, row-major `[in = 256][out = 4]`.
    w_out: Vec<f32>,
    b_out: [f32; 4],
}

impl fmt::Debug for PpoExpert {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PpoExpert")
            .field("layers", &[EXPERT_OBS_DIM, HIDDEN, HIDDEN, 2 * ACTION_DIM])
            .finish_non_exhaustive()
    }
}

impl Default for PpoExpert {
    fn default() -> Self {
        Self::new()
    }
}

impl PpoExpert {
    /// The expert with the weights embedded in the crate.
    pub fn new() -> Self {
        // The embedded file is part of the build and checked by the unit tests below.
        Self::from_safetensors(EMBEDDED_WEIGHTS).expect("the embedded PPO expert weights are valid")
    }

    /// Reads the weights from a safetensors file holding `fc_1.kernel [275, 256]`, `fc_1.bias
    /// [256]`, `fc_2.kernel [256, 256]`, `fc_2.bias [256]`, `fc_out.kernel [256, 4]` and
    /// `fc_out.bias [4]`, all F32, kernels `[in, out]` (other tensors are ignored).
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, PpoExpertError> {
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| PpoExpertError::Format(e.to_string()))?;
        let get = |name: &str, shape: &[usize]| -> Result<Vec<f32>, PpoExpertError> {
            let view = st.tensor(name).map_err(|_| PpoExpertError::Missing(name.to_string()))?;
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(PpoExpertError::Dtype { name: name.to_string(), found: format!("{:?}", view.dtype()) });
            }
            if view.shape() != shape {
                return Err(PpoExpertError::Shape {
                    name: name.to_string(),
                    expected: shape.to_vec(),
                    found: view.shape().to_vec(),
                });
            }
            let values: Vec<f32> =
                view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            if values.iter().any(|v| !v.is_finite()) {
                return Err(PpoExpertError::NonFinite(name.to_string()));
            }
            Ok(values)
        };
        let out = 2 * ACTION_DIM;
        let b_out = get("fc_out.bias", &[out])?;
        Ok(Self {
            w1: get("fc_1.kernel", &[EXPERT_OBS_DIM, HIDDEN])?,
            b1: get("fc_1.bias", &[HIDDEN])?,
            w2: get("fc_2.kernel", &[HIDDEN, HIDDEN])?,
            b2: get("fc_2.bias", &[HIDDEN])?,
            w_out: get("fc_out.kernel", &[HIDDEN, out])?,
            b_out: [b_out[0], b_out[1], b_out[2], b_out[3]],
        })
    }

    /// The raw network on an already corrected input (entries 10 and 15 flipped): the 4 outputs
    /// `[mean_steer, mean_throttle, log_std_steer, log_std_throttle]`.
    pub fn forward(&self, x: &[f32; EXPERT_OBS_DIM]) -> [f32; 4] {
        let mut h1 = [0f32; HIDDEN];
        dense(x, &self.w1, &self.b1, &mut h1);
        h1.iter_mut().for_each(|v| *v = v.tanh());
        let mut h2 = [0f32; HIDDEN];
        dense(&h1, &self.w2, &self.b2, &mut h2);
        h2.iter_mut().for_each(|v| *v = v.tanh());
        let mut y = [0f32; 4];
        dense(&h2, &self.w_out, &self.b_out, &mut y);
        y
    }

    /// Mean and log standard deviation of the Gaussian policy, `(steering, throttle)` each, for a
    /// 275-float observation as the expert's own observer produces it (not yet corrected: this
    /// function flips entries 10 and 15 itself). Build it with [`expert_observation`].
    ///
    /// # Panics
    /// If `obs275.len() != 275`.
    pub fn mean_and_log_std(&self, obs275: &[f32]) -> ([f32; 2], [f32; 2]) {
        assert_eq!(obs275.len(), EXPERT_OBS_DIM, "the PPO expert reads {EXPERT_OBS_DIM} floats");
        let mut x = [0f32; EXPERT_OBS_DIM];
        x.copy_from_slice(obs275);
        for i in FLIPPED_ENTRIES {
            x[i] = 1.0 - x[i];
        }
        let y = self.forward(&x);
        ([y[0], y[1]], [y[2], y[3]])
    }

    /// The deterministic action: the mean, clipped to `[-1, 1]` as the environment clips it
    /// (what MetaDrive executes for `expert(vehicle, deterministic=True)`).
    ///
    /// # Panics
    /// If `obs275.len() != 275`.
    pub fn act_deterministic(&self, obs275: &[f32]) -> [f32; 2] {
        let (mean, _) = self.mean_and_log_std(obs275);
        mean.map(|m| m.clamp(-1.0, 1.0))
    }

    /// A stochastic action: `mean + exp(log_std) * z` per component with `z` drawn from
    /// `standard_normal` (steering first, then throttle, as numpy's `normal(mean, std)` fills its
    /// array), clipped to `[-1, 1]` as the environment clips it. Any source of N(0, 1) samples
    /// will do; two are drawn per call.
    ///
    /// # Panics
    /// If `obs275.len() != 275`.
    pub fn act_sampled(&self, obs275: &[f32], standard_normal: &mut impl FnMut() -> f64) -> [f32; 2] {
        let (mean, log_std) = self.mean_and_log_std(obs275);
        let mut a = [0f32; 2];
        for k in 0..ACTION_DIM {
            let v = f64::from(mean[k]) + f64::from(log_std[k]).exp() * standard_normal();
            // NaN from a broken sampler becomes 0, as the environment treats a NaN action.
            a[k] = if v.is_nan() { 0.0 } else { v.clamp(-1.0, 1.0) as f32 };
        }
        a
    }
}

/// `out = b + x · w` with `w` row-major `[x.len()][out.len()]`. Rows are taken four at a time
/// (the inner loop runs over contiguous outputs, which the compiler vectorises, and reads and
/// writes `out` once per four rows); groups of four zero inputs are skipped (MetaDrive's
/// observation has many zeros, and adding `0 * w` to a finite sum changes nothing).
#[inline]
fn dense(x: &[f32], w: &[f32], b: &[f32], out: &mut [f32]) {
    let n = out.len();
    debug_assert_eq!(w.len(), x.len() * n);
    out.copy_from_slice(b);
    let mut xs = x.chunks_exact(4);
    let mut ws = w.chunks_exact(4 * n);
    for (x4, w4) in (&mut xs).zip(&mut ws) {
        if x4.iter().all(|&v| v == 0.0) {
            continue;
        }
        let (r0, rest) = w4.split_at(n);
        let (r1, rest) = rest.split_at(n);
        let (r2, r3) = rest.split_at(n);
        let (x0, x1, x2, x3) = (x4[0], x4[1], x4[2], x4[3]);
        for ((((o, &a), &b), &c), &d) in out.iter_mut().zip(r0).zip(r1).zip(r2).zip(r3) {
            *o += (x0 * a + x1 * b) + (x2 * c + x3 * d);
        }
    }
    for (&xi, row) in xs.remainder().iter().zip(w[x.len() / 4 * 4 * n..].chunks_exact(n)) {
        for (o, &wij) in out.iter_mut().zip(row) {
            *o += xi * wij;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic input in [0, 1], reproducible in numpy: `((i * a + b) % 101) / 100`.
    fn pattern(a: usize, b: usize) -> [f32; EXPERT_OBS_DIM] {
        std::array::from_fn(|i| ((i * a + b) % 101) as f32 / 100.0)
    }

    #[test]
    fn embedded_weights_load() {
        let e = PpoExpert::new();
        assert_eq!(e.w1.len(), EXPERT_OBS_DIM * HIDDEN);
        assert_eq!(e.w2.len(), HIDDEN * HIDDEN);
        assert_eq!(e.w_out.len(), HIDDEN * 4);
    }

    /// Reference values from numpy 2.4 on `metadrive_ppo_expert_weights.npz` (float32 throughout,
    /// the forward pass of upstream `numpy_expert.py`, entries 10 and 15 flipped), for inputs
    /// `pattern(a, b)` before the flip.
    #[test]
    fn forward_matches_numpy() {
        let cases: [((usize, usize), [f32; 4]); 3] = [
            ((37, 11), [0.967_898_25, 1.478_030_9, -1.628_459_9, -0.597_546_04]),
            ((53, 7), [-1.153_864_5, -2.470_687_2, -2.924_228, -0.316_099_82]),
            ((1, 0), [-1.197_599_8, -0.549_419_5, -2.527_766_2, -1.320_923_6]),
        ];
        let e = PpoExpert::new();
        let mut worst = 0f32;
        for ((a, b), want) in cases {
            let (mean, log_std) = e.mean_and_log_std(&pattern(a, b));
            let got = [mean[0], mean[1], log_std[0], log_std[1]];
            for k in 0..4 {
                worst = worst.max((got[k] - want[k]).abs());
                assert!(
                    (got[k] - want[k]).abs() < 1e-5,
                    "pattern({a},{b}) output {k}: {} vs numpy {}",
                    got[k],
                    want[k]
                );
            }
        }
        eprintln!("largest difference from numpy: {worst:e}");
    }

    #[test]
    fn deterministic_action_is_clipped_mean() {
        let e = PpoExpert::new();
        for (a, b) in [(37, 11), (53, 7), (1, 0), (3, 50)] {
            let x = pattern(a, b);
            let (mean, _) = e.mean_and_log_std(&x);
            let act = e.act_deterministic(&x);
            for k in 0..2 {
                assert_eq!(act[k], mean[k].clamp(-1.0, 1.0));
            }
        }
    }

    #[test]
    fn sampled_action_uses_mean_and_std() {
        let e = PpoExpert::new();
        let x = pattern(53, 7);
        let (mean, log_std) = e.mean_and_log_std(&x);
        // z = 0 gives the (clipped) mean.
        assert_eq!(e.act_sampled(&x, &mut || 0.0), e.act_deterministic(&x));
        // z = (1, -0.5): steering first, then throttle.
        let mut zs = [1.0, -0.5].into_iter();
        let a = e.act_sampled(&x, &mut || zs.next().unwrap_or(0.0));
        let want0 = (f64::from(mean[0]) + f64::from(log_std[0]).exp()).clamp(-1.0, 1.0) as f32;
        let want1 = (f64::from(mean[1]) - 0.5 * f64::from(log_std[1]).exp()).clamp(-1.0, 1.0) as f32;
        assert_eq!(a, [want0, want1]);
        // Huge draws are clipped, NaN becomes 0.
        assert_eq!(e.act_sampled(&x, &mut || 1e9), [1.0, 1.0]);
        assert_eq!(e.act_sampled(&x, &mut || f64::NAN), [0.0, 0.0]);
    }

    #[test]
    fn flip_is_applied_to_entries_10_and_15() {
        let e = PpoExpert::new();
        let x = pattern(37, 11);
        let mut corrected = x;
        corrected[10] = 1.0 - corrected[10];
        corrected[15] = 1.0 - corrected[15];
        let y = e.forward(&corrected);
        let (mean, log_std) = e.mean_and_log_std(&x);
        assert_eq!([mean[0], mean[1], log_std[0], log_std[1]], y);
    }

    #[test]
    fn bad_weights_are_rejected() {
        assert!(matches!(PpoExpert::from_safetensors(b"not a file"), Err(PpoExpertError::Format(_))));
        // A valid file with a tensor of the wrong shape.
        let data: Vec<u8> = (0..4).flat_map(|_| 1f32.to_le_bytes()).collect();
        let view =
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2, 2], &data).expect("a valid view");
        let bytes = safetensors::serialize([("fc_out.bias", view)], None).expect("serialisable");
        assert!(matches!(PpoExpert::from_safetensors(&bytes), Err(PpoExpertError::Shape { .. })));
        let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![4], &data).expect("a valid view");
        let bytes = safetensors::serialize([("fc_out.bias", view)], None).expect("serialisable");
        assert!(matches!(PpoExpert::from_safetensors(&bytes), Err(PpoExpertError::Missing(_))));
    }
}
