//! Hand-written MLP: forward, backward and Adam on plain `f32` slices, matrix products on `gemm`.
//!
//! Layout: activations row-major `[batch, features]`; layer `i` has `l{i}.weight` `[out, in]` and
//! `l{i}.bias` `[out]` (PyTorch's layout), hidden layers ReLU or tanh ([`Activation`]), last
//! layer [`OutAct`].

// Kernels index several arrays with the same loop counter; iterators would hide that.
#![allow(clippy::needless_range_loop)]

use super::loss::{Loss, OutAct};
use super::params::{torch_bound, Adam, AdamConfig, ParamSet};
use super::rng::{SplitMix64, UniformRng};
use super::simd::{multiversion, V16};
use super::{Activation, Init};

/// Parameter names and shapes of an MLP with layer widths `dims` (`[in, h1, .., out]`).
pub(crate) fn mlp_params(dims: &[usize]) -> ParamSet {
    let mut p = ParamSet::new();
    for i in 0..dims.len() - 1 {
        p.push_zeros(&format!("l{i}.weight"), &[dims[i + 1], dims[i]]);
        p.push_zeros(&format!("l{i}.bias"), &[dims[i + 1]]);
    }
    p
}

/// PyTorch-like initialisation: weights and biases U(-1/sqrt(in), 1/sqrt(in)), layer by layer.
pub(crate) fn mlp_init(dims: &[usize], seed: u64) -> ParamSet {
    let mut p = mlp_params(dims);
    let mut rng = SplitMix64::new(seed);
    for i in 0..dims.len() - 1 {
        let b = torch_bound(dims[i]);
        p.fill_uniform(2 * i, b, &mut rng);
        p.fill_uniform(2 * i + 1, b, &mut rng);
    }
    p
}

/// The weights `init` gives an MLP with layer widths `dims` (see [`Init`]).
pub(crate) fn mlp_init_with(dims: &[usize], init: Init, seed: u64) -> ParamSet {
    match init {
        Init::Torch => mlp_init(dims, seed),
        Init::Orthogonal { hidden_gain, out_gain } => {
            let mut p = mlp_params(dims);
            let mut rng = SplitMix64::new(seed);
            let nl = dims.len() - 1;
            for i in 0..nl {
                let gain = if i + 1 < nl { hidden_gain } else { out_gain };
                let w = orthogonal(dims[i + 1], dims[i], gain, &mut rng);
                p.get_mut(2 * i).copy_from_slice(&w);
                // Biases stay 0.
            }
            p
        }
    }
}

/// A standard normal draw (Box-Muller, f64).
fn std_normal(rng: &mut SplitMix64) -> f64 {
    let u1 = rng.next_f64().max(1e-300);
    let u2 = rng.next_f64();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// `torch.nn.init.orthogonal_` of a `[rows, cols]` matrix (row-major): the Q factor of the QR
/// decomposition of a standard normal matrix (of its transpose where `rows < cols`), R's
/// diagonal made positive, times `gain`. Rows (or columns, whichever are fewer) are then
/// orthonormal up to the gain. Gram-Schmidt twice over in f64 (our generator, so the numbers
/// differ from PyTorch's; the distribution is the same).
pub(crate) fn orthogonal(rows: usize, cols: usize, gain: f32, rng: &mut SplitMix64) -> Vec<f32> {
    let a: Vec<f64> = (0..rows * cols).map(|_| std_normal(rng)).collect();
    // A tall n x k matrix, stored by columns: column j of `a`, or of its transpose.
    let (n, k) = if rows >= cols { (rows, cols) } else { (cols, rows) };
    let mut q = vec![0.0f64; n * k];
    for j in 0..k {
        for i in 0..n {
            q[j * n + i] = if rows >= cols { a[i * cols + j] } else { a[j * cols + i] };
        }
    }
    for j in 0..k {
        let (done, rest) = q.split_at_mut(j * n);
        let v = &mut rest[..n];
        // Modified Gram-Schmidt, twice (re-orthogonalisation keeps Q orthogonal to f64 precision).
        for _ in 0..2 {
            for p in 0..j {
                let qp = &done[p * n..(p + 1) * n];
                let r: f64 = qp.iter().zip(v.iter()).map(|(x, y)| x * y).sum();
                v.iter_mut().zip(qp).for_each(|(x, y)| *x -= r * y);
            }
        }
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        v.iter_mut().for_each(|x| *x /= norm);
    }
    let mut w = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let v = if rows >= cols { q[c * n + r] } else { q[r * n + c] };
            w[r * cols + c] = (v * gain as f64) as f32;
        }
    }
    w
}

thread_local! {
    /// Set by [`serial`]: this thread's matrix products run on it alone.
    static SERIAL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with this thread's matrix products on this thread only (no fork into the pool),
/// for callers that run networks side by side on the pool's threads themselves (PPO's actor
/// and critic, one each). Results are the same either way: the products split over output
/// blocks, never over the summed dimension.
pub fn serial<R>(f: impl FnOnce() -> R) -> R {
    let before = SERIAL.with(|s| s.replace(true));
    let r = f();
    SERIAL.with(|s| s.set(before));
    r
}

/// `C[m, n] = (acc ? C : 0) + A[m, k] * B[k, n]`; `C` row-major with row stride `ldc`, `A` and `B`
/// given by pointer, row stride and column stride.
///
/// # Safety
/// The pointers must cover the described matrices.
#[allow(clippy::too_many_arguments)]
unsafe fn matmul(
    m: usize,
    n: usize,
    k: usize,
    c: *mut f32,
    ldc: usize,
    acc: bool,
    a: *const f32,
    a_rs: usize,
    a_cs: usize,
    b: *const f32,
    b_rs: usize,
    b_cs: usize,
) {
    // Threads only pay off on large products; gemm splits over output blocks, not over k, so
    // the result does not depend on the thread count.
    let par = if m * n * k >= 1 << 18 && !SERIAL.with(|s| s.get()) {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c,
            1,
            ldc as isize,
            acc,
            a,
            a_cs as isize,
            a_rs as isize,
            b,
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        )
    }
}

/// `y[j] = b[j] + dot(w[j, :], x)` for `R` consecutive rows starting at `j`.
#[inline(always)]
fn matvec_rows<S: V16, const R: usize>(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32], j: usize) {
    let n_in = x.len();
    let full = n_in / 16 * 16;
    let rows: [&[f32]; R] = std::array::from_fn(|r| &w[(j + r) * n_in..(j + r + 1) * n_in]);
    let mut acc = [S::zero(); R];
    let mut k = 0;
    while k < full {
        let xv = S::ld(&x[k..]);
        for r in 0..R {
            acc[r] = S::ld(&rows[r][k..]).fma(xv, acc[r]);
        }
        k += 16;
    }
    for r in 0..R {
        let mut s = 0.0f32;
        for kk in full..n_in {
            s += rows[r][kk] * x[kk];
        }
        y[j + r] = b[j + r] + acc[r].hsum() + s;
    }
}

/// `y[j] = b[j] + dot(w[j, :], x)` for a row-major `w` `[y.len(), x.len()]`, six rows at a
/// time (six independent accumulators, each load of `x` feeding six products). Six, not eight:
/// eight rows of two AVX2 registers each are 16 accumulators plus `x`, one more than the 16
/// registers, and the spills made batch-1 acting slower and its speed hostage to the compiler's
/// choices (11.5 against 11.0 us here for the 259-256-256-2 MLP). Each row's sum is the same
/// either way.
#[inline(always)]
fn matvec_g<S: V16>(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    let n_out = y.len();
    let mut j = 0;
    while j + 6 <= n_out {
        matvec_rows::<S, 6>(w, b, x, y, j);
        j += 6;
    }
    while j < n_out {
        matvec_rows::<S, 1>(w, b, x, y, j);
        j += 1;
    }
}

/// [`matvec_g`] on AVX2 where available. AVX2 even on AVX-512 machines: the rows (259 or 256
/// floats) are not 64-byte aligned, and the split 512-bit loads made batch-1 acting slower
/// (11.3 us against 9.1 us for the 259-256-256-2 MLP, measured here).
fn matvec(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn v3(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
            matvec_g::<super::simd::Avx2x2>(w, b, x, y)
        }
        if super::simd::level() >= 3 {
            // SAFETY: the CPU has AVX2 and FMA (checked at run time).
            return unsafe { v3(w, b, x, y) };
        }
    }
    matvec_g::<super::simd::Scalar16>(w, b, x, y)
}

multiversion! {
    fn relu_inplace(x: &mut [f32]) {
        for v in x.iter_mut() {
            *v = v.max(0.0);
        }
    }
}

multiversion! {
    /// `d *= (h > 0)`.
    fn relu_mask(d: &mut [f32], h: &[f32]) {
        for (dv, &hv) in d.iter_mut().zip(h) {
            if hv <= 0.0 {
                *dv = 0.0;
            }
        }
    }
}

/// `tanh` as a rational function (Eigen's `generic_fast_tanh_float`, non-FMA constants):
/// within a few ulp of `f32::tanh`, never beyond [-1, 1], and branch-free so that LLVM
/// vectorises a loop of it (libm's `tanhf` is a scalar call, several times the cost of a
/// hidden layer's product at PPO's widths).
#[inline(always)]
pub(crate) fn tanh_fast(a: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    let x = if a > CLAMP {
        CLAMP
    } else if a < -CLAMP {
        -CLAMP
    } else {
        a
    };
    let x2 = x * x;
    let mut p = x2 * -2.760_768_5e-16 + 2.000_187_9e-13;
    p = x2 * p + -8.604_671_5e-11;
    p = x2 * p + 5.122_297e-8;
    p = x2 * p + 1.485_722_4e-5;
    p = x2 * p + 6.372_619_3e-4;
    p = x2 * p + 4.893_524_6e-3;
    p *= x;
    let mut q = x2 * 1.198_258_4e-6 + 1.185_347_1e-4;
    q = x2 * q + 2.268_434_6e-3;
    q = x2 * q + 4.893_525e-3;
    // NaN passes through both comparisons and comes out NaN, as from `f32::tanh`.
    if a.abs() < 4e-4 {
        a
    } else {
        p / q
    }
}

multiversion! {
    fn tanh_inplace(x: &mut [f32]) {
        for v in x.iter_mut() {
            *v = tanh_fast(*v);
        }
    }
}

multiversion! {
    /// `d *= 1 - h^2` (the tanh's derivative from its output `h`).
    fn tanh_grad(d: &mut [f32], h: &[f32]) {
        for (dv, &hv) in d.iter_mut().zip(h) {
            *dv *= 1.0 - hv * hv;
        }
    }
}

/// The hidden activation, in place.
fn hidden_act(act: Activation, x: &mut [f32]) {
    match act {
        Activation::Relu => relu_inplace(x),
        Activation::Tanh => tanh_inplace(x),
    }
}

/// The hidden activation's backward: `d` times its derivative at outputs `h`.
fn hidden_grad(act: Activation, d: &mut [f32], h: &[f32]) {
    match act {
        Activation::Relu => relu_mask(d, h),
        Activation::Tanh => tanh_grad(d, h),
    }
}

multiversion! {
    /// `x *= s`.
    fn scale_inplace(x: &mut [f32], s: f32) {
        for v in x.iter_mut() {
            *v *= s;
        }
    }
}

/// `sum of x^2` in f64, in order (the gradient-norm clip's norm).
pub(crate) fn sq_norm(x: &[f32]) -> f64 {
    // Four f64 partial sums, fixed order: deterministic and fast enough for a once-a-step norm.
    let mut acc = [0.0f64; 4];
    let chunks = x.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for j in 0..4 {
            acc[j] += (c[j] as f64) * (c[j] as f64);
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for &v in rest {
        s += (v as f64) * (v as f64);
    }
    s
}

/// Scales a gradient (unless `scale` is 1: bit-identical to an unscaled step) and takes one Adam
/// step with it.
pub(crate) fn adam_step_scaled(adam: &mut Adam, params: &mut [f32], grad: &mut [f32], scale: f32) {
    if scale != 1.0 {
        scale_inplace(grad, scale);
    }
    adam.step(params, grad);
}

multiversion! {
    /// `db[j] = sum over rows of dz[row, j]`, rows in order.
    fn col_sums(dz: &[f32], db: &mut [f32]) {
        let n = db.len();
        db.fill(0.0);
        for row in dz.chunks_exact(n) {
            for (d, &v) in db.iter_mut().zip(row) {
                *d += v;
            }
        }
    }
}

fn apply_out_act(act: OutAct, y: &mut [f32]) {
    if act == OutAct::Tanh {
        for v in y.iter_mut() {
            *v = v.tanh();
        }
    }
}

/// The hand-written MLP with its Adam state and reusable work buffers.
#[derive(Debug, Clone)]
pub(crate) struct NativeMlp {
    pub dims: Vec<usize>,
    pub hidden_act: Activation,
    pub out_act: OutAct,
    pub params: ParamSet,
    grad: Vec<f32>,
    pub adam: Adam,
    /// Post-activation outputs of every layer of the last training forward.
    acts: Vec<Vec<f32>>,
    /// Gradient buffers (two, swapped between layers).
    dz: Vec<f32>,
    dh: Vec<f32>,
}

impl NativeMlp {
    pub fn new(dims: &[usize], hidden_act: Activation, out_act: OutAct, params: ParamSet, adam: AdamConfig) -> Self {
        let n = params.len();
        Self {
            dims: dims.to_vec(),
            hidden_act,
            out_act,
            params,
            grad: vec![0.0; n],
            adam: Adam::new(adam, n),
            acts: vec![Vec::new(); dims.len() - 1],
            dz: Vec::new(),
            dh: Vec::new(),
        }
    }

    fn n_layers(&self) -> usize {
        self.dims.len() - 1
    }

    /// Forward of a batch into `acts` (one buffer per layer).
    fn forward_into(&self, x: &[f32], batch: usize, acts: &mut [Vec<f32>]) {
        let nl = self.n_layers();
        for l in 0..nl {
            let (n_in, n_out) = (self.dims[l], self.dims[l + 1]);
            let (before, rest) = acts.split_at_mut(l);
            let input: &[f32] = if l == 0 { x } else { &before[l - 1] };
            let out = &mut rest[0];
            out.resize(batch * n_out, 0.0);
            let w = self.params.get(2 * l);
            let b = self.params.get(2 * l + 1);
            if batch == 1 {
                matvec(w, b, input, out);
            } else {
                for row in out.chunks_exact_mut(n_out) {
                    row.copy_from_slice(b);
                }
                // Z = X W^T + b: W^T element (k, j) = w[j * n_in + k].
                unsafe {
                    matmul(
                        batch,
                        n_out,
                        n_in,
                        out.as_mut_ptr(),
                        n_out,
                        true,
                        input.as_ptr(),
                        n_in,
                        1,
                        w.as_ptr(),
                        1,
                        n_in,
                    );
                }
            }
            if l + 1 < nl {
                hidden_act(self.hidden_act, out);
            } else {
                apply_out_act(self.out_act, out);
            }
        }
    }

    /// Outputs `[batch, out]` for inputs `[batch, in]`.
    pub fn forward(&self, x: &[f32], batch: usize) -> Vec<f32> {
        assert_eq!(x.len(), batch * self.dims[0], "input length is not batch x {}", self.dims[0]);
        let mut acts = vec![Vec::new(); self.n_layers()];
        self.forward_into(x, batch, &mut acts);
        acts.pop().unwrap()
    }

    /// Loss and parameter gradient (into `self.grad`), no update.
    pub fn loss_and_grad(&mut self, x: &[f32], batch: usize, loss: &Loss) -> f64 {
        let nl = self.n_layers();
        let n_out = self.dims[nl];
        assert_eq!(x.len(), batch * self.dims[0], "input length is not batch x {}", self.dims[0]);
        loss.check(batch, n_out);
        let mut acts = std::mem::take(&mut self.acts);
        self.forward_into(x, batch, &mut acts);
        let mut dz = std::mem::take(&mut self.dz);
        dz.resize(batch * n_out, 0.0);
        let y = &acts[nl - 1];
        let mut total = 0.0f64;
        for i in 0..batch {
            let yr = &y[i * n_out..(i + 1) * n_out];
            let dr = &mut dz[i * n_out..(i + 1) * n_out];
            total += loss.row(i, batch, yr, dr);
        }
        self.acts = acts;
        self.backward_kept(x, batch, dz);
        total
    }

    /// Outputs `[batch, out]` for inputs `[batch, in]`, keeping every layer's activations for a
    /// following [`NativeMlp::grad_from_output`] of the same inputs.
    pub fn forward_keep(&mut self, x: &[f32], batch: usize) -> Vec<f32> {
        assert_eq!(x.len(), batch * self.dims[0], "input length is not batch x {}", self.dims[0]);
        let mut acts = std::mem::take(&mut self.acts);
        self.forward_into(x, batch, &mut acts);
        let y = acts[self.n_layers() - 1].clone();
        self.acts = acts;
        y
    }

    /// The parameter gradient (into `self.grad`) of `sum_ij dy[i, j] * y[i, j]`, `y` the outputs
    /// of the last [`NativeMlp::forward_keep`], which must have had these inputs.
    pub fn grad_from_output(&mut self, x: &[f32], batch: usize, dy: &[f32]) {
        let n_out = self.dims[self.n_layers()];
        assert_eq!(dy.len(), batch * n_out, "output gradient is not batch x {n_out}");
        assert!(self.acts.last().is_some_and(|y| y.len() == batch * n_out), "grad_from_output needs a forward_keep of the same batch first");
        let mut dz = std::mem::take(&mut self.dz);
        dz.clear();
        dz.extend_from_slice(dy);
        self.backward_kept(x, batch, dz);
    }

    /// Backward from `dz` = d loss / d outputs (after the output activation) through the kept
    /// activations, into `self.grad`; keeps `dz` as a work buffer.
    fn backward_kept(&mut self, x: &[f32], batch: usize, mut dz: Vec<f32>) {
        let nl = self.n_layers();
        let acts = std::mem::take(&mut self.acts);
        let mut dh = std::mem::take(&mut self.dh);
        if self.out_act == OutAct::Tanh {
            for (d, &v) in dz.iter_mut().zip(&acts[nl - 1]) {
                *d *= 1.0 - v * v;
            }
        }
        for l in (0..nl).rev() {
            let (n_in, n_o) = (self.dims[l], self.dims[l + 1]);
            let input: &[f32] = if l == 0 { x } else { &acts[l - 1] };
            let (gw, gb) = {
                let sw = &self.params.specs[2 * l];
                let sb = &self.params.specs[2 * l + 1];
                (sw.offset, sb.offset)
            };
            // dW = dZ^T X: dZ^T element (j, b) = dz[b * n_o + j].
            unsafe {
                matmul(
                    n_o,
                    n_in,
                    batch,
                    self.grad.as_mut_ptr().add(gw),
                    n_in,
                    false,
                    dz.as_ptr(),
                    1,
                    n_o,
                    input.as_ptr(),
                    n_in,
                    1,
                );
            }
            col_sums(&dz, &mut self.grad[gb..gb + n_o]);
            if l > 0 {
                // dH = dZ W, then through the hidden activation.
                dh.resize(batch * n_in, 0.0);
                let w = self.params.get(2 * l);
                unsafe {
                    matmul(
                        batch,
                        n_in,
                        n_o,
                        dh.as_mut_ptr(),
                        n_in,
                        false,
                        dz.as_ptr(),
                        n_o,
                        1,
                        w.as_ptr(),
                        n_in,
                        1,
                    );
                }
                hidden_grad(self.hidden_act, &mut dh, &acts[l - 1]);
                std::mem::swap(&mut dz, &mut dh);
            }
        }
        self.acts = acts;
        self.dz = dz;
        self.dh = dh;
    }

    /// `sum of squares` of the gradient held (from the last [`NativeMlp::loss_and_grad`] or
    /// [`NativeMlp::grad_from_output`]).
    pub fn grad_sq_norm(&self) -> f64 {
        sq_norm(&self.grad)
    }

    /// One Adam step with the held gradient times `scale`.
    pub fn apply_grad(&mut self, scale: f32) {
        adam_step_scaled(&mut self.adam, &mut self.params.data, &mut self.grad, scale);
    }

    /// The gradient with respect to the inputs `x` (`[batch, in]`) of `sum_ij dout[i, j] *
    /// y[i, j]`, `y` the outputs after the output activation: `dout` backpropagated to the
    /// input, the parameters untouched (for dQ/da, the TD3-style actor's gradient).
    pub fn input_grad(&self, x: &[f32], batch: usize, dout: &[f32]) -> Vec<f32> {
        let nl = self.n_layers();
        assert_eq!(x.len(), batch * self.dims[0], "input length is not batch x {}", self.dims[0]);
        assert_eq!(dout.len(), batch * self.dims[nl], "output gradient is not batch x {}", self.dims[nl]);
        let mut acts = vec![Vec::new(); nl];
        self.forward_into(x, batch, &mut acts);
        let mut dz = dout.to_vec();
        if self.out_act == OutAct::Tanh {
            for (d, &v) in dz.iter_mut().zip(&acts[nl - 1]) {
                *d *= 1.0 - v * v;
            }
        }
        let mut dh = Vec::new();
        for l in (0..nl).rev() {
            let (n_in, n_o) = (self.dims[l], self.dims[l + 1]);
            // dH = dZ W, then (below the first layer) through the hidden activation.
            dh.clear();
            dh.resize(batch * n_in, 0.0);
            let w = self.params.get(2 * l);
            unsafe {
                matmul(batch, n_in, n_o, dh.as_mut_ptr(), n_in, false, dz.as_ptr(), n_o, 1, w.as_ptr(), n_in, 1);
            }
            if l > 0 {
                hidden_grad(self.hidden_act, &mut dh, &acts[l - 1]);
            }
            std::mem::swap(&mut dz, &mut dh);
        }
        dz
    }

    /// Gradient of the last [`NativeMlp::loss_and_grad`].
    #[cfg(test)]
    pub fn grad(&self) -> &[f32] {
        &self.grad
    }

    /// One training step: forward, backward, Adam. Returns the loss before the update.
    pub fn step(&mut self, x: &[f32], batch: usize, loss: &Loss) -> f32 {
        let l = self.loss_and_grad(x, batch, loss);
        self.adam.step(&mut self.params.data, &self.grad);
        l as f32
    }
}
