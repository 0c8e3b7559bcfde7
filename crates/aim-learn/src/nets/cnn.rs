//! Hand-written MiniGrid CNN: forward, backward and Adam on plain `f32` slices.
//!
//! The network (paper, MiniGrid; the rl-starter-files model): input `[C, 7, 7]`;
//! conv 2x2 C->16, ReLU, max-pool 2x2 stride 2 (6x6 -> 3x3); conv 2x2 16->16, ReLU (2x2);
//! conv 2x2 16->32, ReLU (1x1); linear 32->n.
//!
//! Per sample everything fits in L1, so the step runs sample by sample: forward, loss row,
//! backward, accumulating the gradient of a fixed chunk of the batch. Chunks run in parallel on
//! rayon; their gradients are summed in chunk order, so the result is the same for every thread
//! count. Inner loops run over the 16 or 32 output channels and vectorise.

use super::loss::Loss;
use super::params::{torch_bound, Adam, AdamConfig, ParamSet};
use super::rng::SplitMix64;
use super::simd::multiversion;
use rayon::prelude::*;

/// Side of the observation image.
pub const GRID: usize = 7;
const C1: usize = 16;
const C2: usize = 16;
const C3: usize = 32;
/// Fixed number of gradient chunks per batch (independent of the thread count).
const N_CHUNKS: usize = 8;

/// Parameter names and shapes (PyTorch layout).
pub(crate) fn cnn_params(c: usize, n: usize) -> ParamSet {
    let mut p = ParamSet::new();
    p.push_zeros("conv1.weight", &[C1, c, 2, 2]);
    p.push_zeros("conv1.bias", &[C1]);
    p.push_zeros("conv2.weight", &[C2, C1, 2, 2]);
    p.push_zeros("conv2.bias", &[C2]);
    p.push_zeros("conv3.weight", &[C3, C2, 2, 2]);
    p.push_zeros("conv3.bias", &[C3]);
    p.push_zeros("head.weight", &[n, C3]);
    p.push_zeros("head.bias", &[n]);
    p
}

/// PyTorch-like initialisation (U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases).
pub(crate) fn cnn_init(c: usize, n: usize, seed: u64) -> ParamSet {
    let mut p = cnn_params(c, n);
    let mut rng = SplitMix64::new(seed);
    let fans = [c * 4, C1 * 4, C2 * 4, C3];
    for (l, fan) in fans.iter().enumerate() {
        let b = torch_bound(*fan);
        p.fill_uniform(2 * l, b, &mut rng);
        p.fill_uniform(2 * l + 1, b, &mut rng);
    }
    p
}

/// Weights re-laid for the kernels (output channel innermost).
#[derive(Debug, Clone)]
struct Packed {
    c: usize,
    n: usize,
    /// `[c*4][16]`, row k = ci*4 + dy*2 + dx.
    w1k: Vec<[f32; C1]>,
    b1: [f32; C1],
    /// `[64][16]`, row k = (dy*2 + dx)*16 + ci.
    w2k: Vec<[f32; C2]>,
    /// `[16][64]`, same k.
    w2r: Vec<[f32; 64]>,
    b2: [f32; C2],
    /// `[64][32]`, row k = (dy*2 + dx)*16 + ci.
    w3k: Vec<[f32; C3]>,
    /// `[32][64]`.
    w3r: Vec<[f32; 64]>,
    b3: [f32; C3],
    /// `[n][32]`.
    w4: Vec<[f32; C3]>,
    b4: Vec<f32>,
}

impl Packed {
    fn new(p: &ParamSet, c: usize, n: usize) -> Self {
        let (w1, b1, w2, b2, w3, b3, w4, b4) =
            (p.get(0), p.get(1), p.get(2), p.get(3), p.get(4), p.get(5), p.get(6), p.get(7));
        let mut w1k = vec![[0.0; C1]; c * 4];
        for o in 0..C1 {
            for k in 0..c * 4 {
                w1k[k][o] = w1[o * c * 4 + k];
            }
        }
        let mut w2k = vec![[0.0; C2]; 64];
        let mut w2r = vec![[0.0; 64]; C2];
        for o in 0..C2 {
            for ci in 0..C1 {
                for t in 0..4 {
                    let v = w2[(o * C1 + ci) * 4 + t];
                    w2k[t * C1 + ci][o] = v;
                    w2r[o][t * C1 + ci] = v;
                }
            }
        }
        let mut w3k = vec![[0.0; C3]; 64];
        let mut w3r = vec![[0.0; 64]; C3];
        for o in 0..C3 {
            for ci in 0..C2 {
                for t in 0..4 {
                    let v = w3[(o * C2 + ci) * 4 + t];
                    w3k[t * C2 + ci][o] = v;
                    w3r[o][t * C2 + ci] = v;
                }
            }
        }
        let w4 = (0..n).map(|j| w4[j * C3..(j + 1) * C3].try_into().unwrap()).collect();
        Self {
            c,
            n,
            w1k,
            b1: b1.try_into().unwrap(),
            w2k,
            w2r,
            b2: b2.try_into().unwrap(),
            w3k,
            w3r,
            b3: b3.try_into().unwrap(),
            w4,
            b4: b4.to_vec(),
        }
    }
}

/// Gradient in the packed layout.
#[derive(Debug, Clone)]
struct PackedGrad {
    w1k: Vec<[f32; C1]>,
    b1: [f32; C1],
    w2k: Vec<[f32; C2]>,
    b2: [f32; C2],
    w3k: Vec<[f32; C3]>,
    b3: [f32; C3],
    w4: Vec<[f32; C3]>,
    b4: Vec<f32>,
}

impl PackedGrad {
    fn zeros(c: usize, n: usize) -> Self {
        Self {
            w1k: vec![[0.0; C1]; c * 4],
            b1: [0.0; C1],
            w2k: vec![[0.0; C2]; 64],
            b2: [0.0; C2],
            w3k: vec![[0.0; C3]; 64],
            b3: [0.0; C3],
            w4: vec![[0.0; C3]; n],
            b4: vec![0.0; n],
        }
    }

    fn add(&mut self, o: &PackedGrad) {
        fn add_rows<const W: usize>(a: &mut [[f32; W]], b: &[[f32; W]]) {
            for (x, y) in a.iter_mut().zip(b) {
                for l in 0..W {
                    x[l] += y[l];
                }
            }
        }
        add_rows(&mut self.w1k, &o.w1k);
        add_rows(std::slice::from_mut(&mut self.b1), std::slice::from_ref(&o.b1));
        add_rows(&mut self.w2k, &o.w2k);
        add_rows(std::slice::from_mut(&mut self.b2), std::slice::from_ref(&o.b2));
        add_rows(&mut self.w3k, &o.w3k);
        add_rows(std::slice::from_mut(&mut self.b3), std::slice::from_ref(&o.b3));
        add_rows(&mut self.w4, &o.w4);
        for (x, y) in self.b4.iter_mut().zip(&o.b4) {
            *x += y;
        }
    }

    /// Writes the gradient in the canonical (PyTorch) layout of [`cnn_params`].
    fn unpack(&self, c: usize, n: usize, out: &mut [f32], p: &ParamSet) {
        let off: Vec<usize> = p.specs.iter().map(|s| s.offset).collect();
        for o in 0..C1 {
            for k in 0..c * 4 {
                out[off[0] + o * c * 4 + k] = self.w1k[k][o];
            }
            out[off[1] + o] = self.b1[o];
        }
        for o in 0..C2 {
            for ci in 0..C1 {
                for t in 0..4 {
                    out[off[2] + (o * C1 + ci) * 4 + t] = self.w2k[t * C1 + ci][o];
                }
            }
            out[off[3] + o] = self.b2[o];
        }
        for o in 0..C3 {
            for ci in 0..C2 {
                for t in 0..4 {
                    out[off[4] + (o * C2 + ci) * 4 + t] = self.w3k[t * C2 + ci][o];
                }
            }
            out[off[5] + o] = self.b3[o];
        }
        for j in 0..n {
            out[off[6] + j * C3..off[6] + (j + 1) * C3].copy_from_slice(&self.w4[j]);
            out[off[7] + j] = self.b4[j];
        }
    }
}

/// Activations of one sample kept for its backward pass.
struct Acts {
    /// Post-ReLU conv1 output, `[36][16]` (row = y*6 + x).
    h1: [[f32; C1]; 36],
    /// Which of the 4 window cells won the max, per pooled cell and channel.
    arg: [[u8; C1]; 9],
    /// Pooled, `[9][16]`.
    p: [[f32; C1]; 9],
    /// Post-ReLU conv2 output flattened as (y*2 + x)*16 + c.
    h2: [f32; 64],
    /// Post-ReLU conv3 output.
    h3: [f32; C3],
}

#[inline(always)]
fn forward_sample(w: &Packed, x: &[f32], a: &mut Acts, logits: &mut [f32]) {
    let c = w.c;
    // conv1 + ReLU
    for y in 0..6 {
        for xx in 0..6 {
            let mut acc = w.b1;
            for ci in 0..c {
                let base = ci * 49 + y * GRID + xx;
                let px = [x[base], x[base + 1], x[base + GRID], x[base + GRID + 1]];
                for t in 0..4 {
                    let wr = &w.w1k[ci * 4 + t];
                    let v = px[t];
                    for o in 0..C1 {
                        acc[o] += v * wr[o];
                    }
                }
            }
            for o in 0..C1 {
                acc[o] = acc[o].max(0.0);
            }
            a.h1[y * 6 + xx] = acc;
        }
    }
    // 2x2 max-pool, stride 2; ties go to the first cell in (dy, dx) order, as in PyTorch.
    for py in 0..3 {
        for px in 0..3 {
            let r0 = (2 * py) * 6 + 2 * px;
            let cells = [r0, r0 + 1, r0 + 6, r0 + 7];
            let mut best = a.h1[cells[0]];
            let mut arg = [0u8; C1];
            for (t, &cell) in cells.iter().enumerate().skip(1) {
                let v = &a.h1[cell];
                for o in 0..C1 {
                    if v[o] > best[o] {
                        best[o] = v[o];
                        arg[o] = t as u8;
                    }
                }
            }
            a.p[py * 3 + px] = best;
            a.arg[py * 3 + px] = arg;
        }
    }
    // conv2 + ReLU
    for y in 0..2 {
        for xx in 0..2 {
            let mut acc = w.b2;
            for t in 0..4 {
                let cell = &a.p[(y + t / 2) * 3 + xx + t % 2];
                for ci in 0..C1 {
                    let wr = &w.w2k[t * C1 + ci];
                    let v = cell[ci];
                    for o in 0..C2 {
                        acc[o] += v * wr[o];
                    }
                }
            }
            for o in 0..C2 {
                a.h2[(y * 2 + xx) * C2 + o] = acc[o].max(0.0);
            }
        }
    }
    // conv3 + ReLU
    let mut acc = w.b3;
    for k in 0..64 {
        let v = a.h2[k];
        let wr = &w.w3k[k];
        for o in 0..C3 {
            acc[o] += v * wr[o];
        }
    }
    for o in 0..C3 {
        a.h3[o] = acc[o].max(0.0);
    }
    // head
    for j in 0..w.n {
        let wr = &w.w4[j];
        let mut s = [0.0f32; 8];
        for q in 0..4 {
            for l in 0..8 {
                s[l] += wr[q * 8 + l] * a.h3[q * 8 + l];
            }
        }
        logits[j] = w.b4[j] + ((s[0] + s[4]) + (s[2] + s[6])) + ((s[1] + s[5]) + (s[3] + s[7]));
    }
}

#[inline(always)]
fn backward_sample(w: &Packed, x: &[f32], a: &Acts, dlogits: &[f32], g: &mut PackedGrad) {
    let c = w.c;
    // head
    let mut dh3 = [0.0f32; C3];
    for j in 0..w.n {
        let d = dlogits[j];
        g.b4[j] += d;
        let gr = &mut g.w4[j];
        let wr = &w.w4[j];
        for o in 0..C3 {
            gr[o] += d * a.h3[o];
            dh3[o] += d * wr[o];
        }
    }
    // conv3
    let mut dz3 = [0.0f32; C3];
    for o in 0..C3 {
        dz3[o] = if a.h3[o] > 0.0 { dh3[o] } else { 0.0 };
        g.b3[o] += dz3[o];
    }
    let mut dh2 = [0.0f32; 64];
    for k in 0..64 {
        let v = a.h2[k];
        let gr = &mut g.w3k[k];
        for o in 0..C3 {
            gr[o] += v * dz3[o];
        }
    }
    for o in 0..C3 {
        let d = dz3[o];
        let wr = &w.w3r[o];
        for k in 0..64 {
            dh2[k] += d * wr[k];
        }
    }
    // conv2
    let mut dp = [[0.0f32; C1]; 9];
    for y in 0..2 {
        for xx in 0..2 {
            let pos = y * 2 + xx;
            let mut dz2 = [0.0f32; C2];
            for o in 0..C2 {
                let h = a.h2[pos * C2 + o];
                dz2[o] = if h > 0.0 { dh2[pos * C2 + o] } else { 0.0 };
                g.b2[o] += dz2[o];
            }
            let mut dpatch = [0.0f32; 64];
            for o in 0..C2 {
                let d = dz2[o];
                let wr = &w.w2r[o];
                for k in 0..64 {
                    dpatch[k] += d * wr[k];
                }
            }
            for t in 0..4 {
                let cell_i = (y + t / 2) * 3 + xx + t % 2;
                let cell = &a.p[cell_i];
                for ci in 0..C1 {
                    let v = cell[ci];
                    let gr = &mut g.w2k[t * C1 + ci];
                    for o in 0..C2 {
                        gr[o] += v * dz2[o];
                    }
                }
                let dc = &mut dp[cell_i];
                for ci in 0..C1 {
                    dc[ci] += dpatch[t * C1 + ci];
                }
            }
        }
    }
    // unpool + ReLU of conv1, then conv1's weight gradient
    let mut dz1 = [[0.0f32; C1]; 36];
    for py in 0..3 {
        for px in 0..3 {
            let r0 = (2 * py) * 6 + 2 * px;
            let cells = [r0, r0 + 1, r0 + 6, r0 + 7];
            let arg = &a.arg[py * 3 + px];
            let d = &dp[py * 3 + px];
            for (t, &cell) in cells.iter().enumerate() {
                let h = &a.h1[cell];
                let dzc = &mut dz1[cell];
                for o in 0..C1 {
                    dzc[o] = if arg[o] as usize == t && h[o] > 0.0 { d[o] } else { 0.0 };
                }
            }
        }
    }
    for y in 0..6 {
        for xx in 0..6 {
            let dzc = &dz1[y * 6 + xx];
            for o in 0..C1 {
                g.b1[o] += dzc[o];
            }
            for ci in 0..c {
                let base = ci * 49 + y * GRID + xx;
                let px = [x[base], x[base + 1], x[base + GRID], x[base + GRID + 1]];
                for t in 0..4 {
                    let v = px[t];
                    let gr = &mut g.w1k[ci * 4 + t];
                    for o in 0..C1 {
                        gr[o] += v * dzc[o];
                    }
                }
            }
        }
    }
}

fn new_acts() -> Acts {
    Acts { h1: [[0.0; C1]; 36], arg: [[0; C1]; 9], p: [[0.0; C1]; 9], h2: [0.0; 64], h3: [0.0; C3] }
}

multiversion! {
    fn forward_rows(w: &Packed, x: &[f32], out: &mut [f32]) {
        let per = w.c * 49;
        let mut a = new_acts();
        for (xs, o) in x.chunks_exact(per).zip(out.chunks_exact_mut(w.n)) {
            forward_sample(w, xs, &mut a, o);
        }
    }
}

multiversion! {
    /// Loss of samples `start..start + len` and their summed gradient into `g` (zeroed first).
    fn train_rows(w: &Packed, x: &[f32], start: usize, len: usize, batch: usize, loss: &Loss, g: &mut PackedGrad) -> f64 {
        let per = w.c * 49;
        let mut a = new_acts();
        let mut logits = vec![0.0f32; w.n];
        let mut dl = vec![0.0f32; w.n];
        let mut total = 0.0f64;
        for i in start..start + len {
            let xs = &x[i * per..(i + 1) * per];
            forward_sample(w, xs, &mut a, &mut logits);
            total += loss.row(i, batch, &logits, &mut dl);
            backward_sample(w, xs, &a, &dl, g);
        }
        total
    }
}

/// The hand-written CNN with its Adam state.
#[derive(Debug, Clone)]
pub(crate) struct NativeCnn {
    pub c: usize,
    pub n: usize,
    pub params: ParamSet,
    packed: Packed,
    grad: Vec<f32>,
    pub adam: Adam,
    chunk_grads: Vec<PackedGrad>,
}

impl NativeCnn {
    pub fn new(c: usize, n: usize, params: ParamSet, adam: AdamConfig) -> Self {
        let np = params.len();
        let packed = Packed::new(&params, c, n);
        Self {
            c,
            n,
            params,
            packed,
            grad: vec![0.0; np],
            adam: Adam::new(adam, np),
            chunk_grads: (0..N_CHUNKS).map(|_| PackedGrad::zeros(c, n)).collect(),
        }
    }

    /// Must be called after any change of `params`.
    pub fn repack(&mut self) {
        self.packed = Packed::new(&self.params, self.c, self.n);
    }

    /// Logits `[batch, n]` for images `[batch, c, 7, 7]`.
    pub fn forward(&self, x: &[f32], batch: usize) -> Vec<f32> {
        let per = self.c * 49;
        assert_eq!(x.len(), batch * per, "input length is not batch x {} x 7 x 7", self.c);
        let mut out = vec![0.0f32; batch * self.n];
        if batch < 64 {
            forward_rows(&self.packed, x, &mut out);
        } else {
            let rows = batch.div_ceil(N_CHUNKS);
            out.par_chunks_mut(rows * self.n)
                .zip(x.par_chunks(rows * per))
                .for_each(|(o, xs)| forward_rows(&self.packed, xs, o));
        }
        out
    }

    /// Loss and gradient (canonical layout, into `self.grad`), no update.
    pub fn loss_and_grad(&mut self, x: &[f32], batch: usize, loss: &Loss) -> f64 {
        let per = self.c * 49;
        assert_eq!(x.len(), batch * per, "input length is not batch x {} x 7 x 7", self.c);
        assert!(batch > 0, "empty batch");
        loss.check(batch, self.n);
        let rows = batch.div_ceil(N_CHUNKS);
        let packed = &self.packed;
        let losses: Vec<f64> = self
            .chunk_grads
            .par_iter_mut()
            .enumerate()
            .map(|(ci, g)| {
                *g = PackedGrad::zeros(packed.c, packed.n);
                let start = (ci * rows).min(batch);
                let len = rows.min(batch - start);
                train_rows(packed, x, start, len, batch, loss, g)
            })
            .collect();
        let (first, rest) = self.chunk_grads.split_first_mut().unwrap();
        for g in rest.iter() {
            first.add(g);
        }
        first.unpack(self.c, self.n, &mut self.grad, &self.params);
        losses.iter().sum()
    }

    #[cfg(test)]
    pub fn grad(&self) -> &[f32] {
        &self.grad
    }

    /// One training step: forward, backward, Adam. Returns the loss before the update.
    pub fn step(&mut self, x: &[f32], batch: usize, loss: &Loss) -> f32 {
        let l = self.loss_and_grad(x, batch, loss);
        self.adam.step(&mut self.params.data, &self.grad);
        self.repack();
        l as f32
    }
}
