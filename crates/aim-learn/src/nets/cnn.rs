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

// Kernels index several arrays with the same loop counter; iterators would hide that.
#![allow(clippy::needless_range_loop)]

use super::loss::Loss;
use super::params::{torch_bound, Adam, AdamConfig, ParamSet};
use super::rng::SplitMix64;
use super::simd::{dispatch_v16, V16};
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
#[derive(Clone, Copy)]
struct Acts {
    /// Post-ReLU conv1 output, `[36][16]` (row = y*6 + x).
    h1: [[f32; C1]; 36],
    /// 1 where the pooled gradient flows back to this conv1 cell (argmax and ReLU), else 0.
    m1: [[f32; C1]; 36],
    /// Pooled, `[9][16]`.
    p: [[f32; C1]; 9],
    /// Post-ReLU conv2 output, `[4 positions][16]` (flattened k = pos*16 + c).
    h2: [[f32; C2]; 4],
    /// Post-ReLU conv3 output.
    h3: [f32; C3],
}

const ZERO_ACTS: Acts = Acts {
    h1: [[0.0; C1]; 36],
    m1: [[0.0; C1]; 36],
    p: [[0.0; C1]; 9],
    h2: [[0.0; C2]; 4],
    h3: [0.0; C3],
};

/// Samples per block of the backward pass: their deltas are kept, then each weight gradient is
/// accumulated over the block in registers.
const BLOCK: usize = 8;

/// Deltas of one block of samples.
struct Deltas {
    /// Pre-activation gradient of conv1, `[36][16]` per sample.
    dz1: [[[f32; C1]; 36]; BLOCK],
    /// Pre-activation gradient of conv2, `[4][16]` per sample.
    dz2: [[[f32; C2]; 4]; BLOCK],
    /// Pre-activation gradient of conv3.
    dz3: [[f32; C3]; BLOCK],
}

const ZERO_DELTAS: Deltas =
    Deltas { dz1: [[[0.0; C1]; 36]; BLOCK], dz2: [[[0.0; C2]; 4]; BLOCK], dz3: [[0.0; C3]; BLOCK] };

/// Row-major index into the 3x3 pooled map of window cell `t` (t = dy*2 + dx) of conv2
/// position `pos` (pos = y*2 + x).
#[inline(always)]
fn p_cell(pos: usize, t: usize) -> usize {
    (pos / 2 + t / 2) * 3 + pos % 2 + t % 2
}

#[inline(always)]
fn forward_sample<S: V16>(w: &Packed, x: &[f32], a: &mut Acts, logits: &mut [f32], train: bool) {
    let c = w.c;
    // conv1 + ReLU, one output row at a time (six independent accumulators).
    for y in 0..6 {
        let b = S::load(&w.b1);
        let mut acc = [b; 6];
        for ci in 0..c {
            for t in 0..4 {
                let wr = S::load(&w.w1k[ci * 4 + t]);
                let row = &x[ci * 49 + (y + t / 2) * GRID + t % 2..][..6];
                for xx in 0..6 {
                    acc[xx] = S::splat(row[xx]).fma(wr, acc[xx]);
                }
            }
        }
        for xx in 0..6 {
            acc[xx].max(S::zero()).store(&mut a.h1[y * 6 + xx]);
        }
    }
    // 2x2 max-pool, stride 2. For training, m1 marks the cell each gradient flows back to: the
    // first maximum in (dy, dx) order (PyTorch's choice on ties), and only if it passed the ReLU.
    for py in 0..3 {
        for px in 0..3 {
            let r0 = (2 * py) * 6 + 2 * px;
            let cells = [r0, r0 + 1, r0 + 6, r0 + 7];
            let v = cells.map(|cl| S::load(&a.h1[cl]));
            let best = v[0].max(v[1]).max(v[2].max(v[3]));
            best.store(&mut a.p[py * 3 + px]);
            if train {
                let mut free = best.gt0_01();
                for t in 0..4 {
                    let hit = v[t].eq01(best).mul(free);
                    hit.store(&mut a.m1[cells[t]]);
                    free = free.sub(hit);
                }
            }
        }
    }
    // conv2 + ReLU: four positions, input channels split in two halves (eight accumulators).
    let mut acc = [[S::zero(); 4]; 2];
    acc[0] = [S::load(&w.b2); 4];
    for t in 0..4 {
        for ci in 0..C1 / 2 {
            for half in 0..2 {
                let cj = ci + half * (C1 / 2);
                let wr = S::load(&w.w2k[t * C1 + cj]);
                for pos in 0..4 {
                    let v = a.p[p_cell(pos, t)][cj];
                    acc[half][pos] = S::splat(v).fma(wr, acc[half][pos]);
                }
            }
        }
    }
    for pos in 0..4 {
        acc[0][pos].add(acc[1][pos]).max(S::zero()).store(&mut a.h2[pos]);
    }
    // conv3 + ReLU: four partial sums over the 64 inputs, two halves of the 32 outputs.
    let mut acc = [[S::zero(); 2]; 4];
    acc[0] = [S::ld(&w.b3[..16]), S::ld(&w.b3[16..])];
    for k in 0..16 {
        for part in 0..4 {
            let v = S::splat(a.h2[part][k]);
            let wr = &w.w3k[part * 16 + k];
            acc[part][0] = v.fma(S::ld(&wr[..16]), acc[part][0]);
            acc[part][1] = v.fma(S::ld(&wr[16..]), acc[part][1]);
        }
    }
    for h in 0..2 {
        let z = acc[0][h].add(acc[1][h]).add(acc[2][h].add(acc[3][h]));
        let dst: &mut [f32; 16] = (&mut a.h3[h * 16..h * 16 + 16]).try_into().unwrap();
        z.max(S::zero()).store(dst);
    }
    // head
    let (h3lo, h3hi) = (S::ld(&a.h3[..16]), S::ld(&a.h3[16..]));
    for j in 0..w.n {
        let wr = &w.w4[j];
        logits[j] = w.b4[j] + S::ld(&wr[..16]).fma(h3lo, S::ld(&wr[16..]).mul(h3hi)).hsum();
    }
}

/// Back-propagates one sample's output gradient to the pre-activation deltas of every layer
/// (slot `s` of `d`), and accumulates the head's gradient.
#[inline(always)]
fn backward_deltas<S: V16>(w: &Packed, a: &Acts, dlogits: &[f32], d: &mut Deltas, s: usize, g: &mut PackedGrad) {
    // head
    let (h3lo, h3hi) = (S::ld(&a.h3[..16]), S::ld(&a.h3[16..]));
    let mut dh3 = [S::zero(); 2];
    for j in 0..w.n {
        let dj = S::splat(dlogits[j]);
        g.b4[j] += dlogits[j];
        dj.mul(h3lo).add_to(&mut g.w4[j][..16]);
        dj.mul(h3hi).add_to(&mut g.w4[j][16..]);
        dh3[0] = dj.fma(S::ld(&w.w4[j][..16]), dh3[0]);
        dh3[1] = dj.fma(S::ld(&w.w4[j][16..]), dh3[1]);
    }
    let dz3lo = dh3[0].mul(h3lo.gt0_01());
    let dz3hi = dh3[1].mul(h3hi.gt0_01());
    {
        let dst = &mut d.dz3[s];
        dz3lo.store((&mut dst[..16]).try_into().unwrap());
        dz3hi.store((&mut dst[16..]).try_into().unwrap());
    }
    let dz3 = d.dz3[s];
    // conv3 input gradient: dh2 = W3^T dz3 (two partial sums over the outputs).
    let mut dh2 = [[S::zero(); 4]; 2];
    for o in 0..C3 / 2 {
        for half in 0..2 {
            let oo = o + half * (C3 / 2);
            let dv = S::splat(dz3[oo]);
            let wr = &w.w3r[oo];
            for q in 0..4 {
                dh2[half][q] = dv.fma(S::ld(&wr[q * 16..]), dh2[half][q]);
            }
        }
    }
    // conv2: pre-activation delta, then the gradient of its input patches.
    for pos in 0..4 {
        let dz = dh2[0][pos].add(dh2[1][pos]).mul(S::load(&a.h2[pos]).gt0_01());
        dz.store(&mut d.dz2[s][pos]);
    }
    let dz2 = d.dz2[s];
    let mut dpatch = [[S::zero(); 4]; 4];
    for o in 0..C2 {
        let wr = &w.w2r[o];
        let wq: [S; 4] = std::array::from_fn(|q| S::ld(&wr[q * 16..]));
        for pos in 0..4 {
            let dv = S::splat(dz2[pos][o]);
            for q in 0..4 {
                dpatch[pos][q] = dv.fma(wq[q], dpatch[pos][q]);
            }
        }
    }
    // Patch row block t of position pos is pooled cell p_cell(pos, t).
    let mut dp = [S::zero(); 9];
    for pos in 0..4 {
        for t in 0..4 {
            let i = p_cell(pos, t);
            dp[i] = dp[i].add(dpatch[pos][t]);
        }
    }
    // unpool (through m1, which includes conv1's ReLU)
    let dz1 = &mut d.dz1[s];
    for cell in 0..36 {
        let (y, xx) = (cell / 6, cell % 6);
        dp[(y / 2) * 3 + xx / 2].mul(S::load(&a.m1[cell])).store(&mut dz1[cell]);
    }
}

/// Weight gradients of conv1..conv3 over the first `ns` samples of a block, accumulated in
/// registers and added to `g`.
#[inline(always)]
fn block_weight_grads<S: V16>(w: &Packed, xs: &[&[f32]; BLOCK], acts: &[Acts; BLOCK], d: &Deltas, ns: usize, g: &mut PackedGrad) {
    // conv1: rows (ci, t) for t = 0..4, two partial sums (even and odd cells).
    for ci in 0..w.c {
        let mut acc = [[S::zero(); 4]; 2];
        for s in 0..ns {
            let xc = &xs[s][ci * 49..(ci + 1) * 49];
            for cell in 0..36 {
                let half = cell % 2;
                let (y, xx) = (cell / 6, cell % 6);
                let dz = S::load(&d.dz1[s][cell]);
                for t in 0..4 {
                    let v = S::splat(xc[(y + t / 2) * GRID + xx + t % 2]);
                    acc[half][t] = v.fma(dz, acc[half][t]);
                }
            }
        }
        for t in 0..4 {
            acc[0][t].add(acc[1][t]).add_to(&mut g.w1k[ci * 4 + t]);
        }
    }
    let mut bacc = [S::zero(); 2];
    for s in 0..ns {
        for cell in 0..36 {
            bacc[cell % 2] = bacc[cell % 2].add(S::load(&d.dz1[s][cell]));
        }
    }
    bacc[0].add(bacc[1]).add_to(&mut g.b1);
    // conv2: rows (t, ci) in blocks of 8 input channels.
    for t in 0..4 {
        for cb in 0..C1 / 8 {
            let mut acc = [S::zero(); 8];
            for s in 0..ns {
                for pos in 0..4 {
                    let cell = &acts[s].p[p_cell(pos, t)];
                    let dz = S::load(&d.dz2[s][pos]);
                    for r in 0..8 {
                        acc[r] = S::splat(cell[cb * 8 + r]).fma(dz, acc[r]);
                    }
                }
            }
            for r in 0..8 {
                acc[r].add_to(&mut g.w2k[t * C1 + cb * 8 + r]);
            }
        }
    }
    let mut bacc = [S::zero(); 4];
    for s in 0..ns {
        for pos in 0..4 {
            bacc[pos] = bacc[pos].add(S::load(&d.dz2[s][pos]));
        }
    }
    bacc[0].add(bacc[1]).add(bacc[2].add(bacc[3])).add_to(&mut g.b2);
    // conv3: rows k in blocks of 4.
    for kb in 0..16 {
        let mut acc = [[S::zero(); 2]; 4];
        for s in 0..ns {
            let dzlo = S::ld(&d.dz3[s][..16]);
            let dzhi = S::ld(&d.dz3[s][16..]);
            for r in 0..4 {
                let k = kb * 4 + r;
                let v = S::splat(acts[s].h2[k / 16][k % 16]);
                acc[r][0] = v.fma(dzlo, acc[r][0]);
                acc[r][1] = v.fma(dzhi, acc[r][1]);
            }
        }
        for r in 0..4 {
            acc[r][0].add_to(&mut g.w3k[kb * 4 + r][..16]);
            acc[r][1].add_to(&mut g.w3k[kb * 4 + r][16..]);
        }
    }
    let mut bacc = [S::zero(); 2];
    for s in 0..ns {
        bacc[0] = bacc[0].add(S::ld(&d.dz3[s][..16]));
        bacc[1] = bacc[1].add(S::ld(&d.dz3[s][16..]));
    }
    bacc[0].add_to(&mut g.b3[..16]);
    bacc[1].add_to(&mut g.b3[16..]);
}

#[inline(always)]
fn forward_rows_g<S: V16>(w: &Packed, x: &[f32], out: &mut [f32]) {
    let per = w.c * 49;
    let mut a = ZERO_ACTS;
    for (xs, o) in x.chunks_exact(per).zip(out.chunks_exact_mut(w.n)) {
        forward_sample::<S>(w, xs, &mut a, o, false);
    }
}

dispatch_v16! {
    /// Outputs `[rows, n]` for images `[rows, c, 7, 7]`.
    fn forward_rows => forward_rows_g(w: &Packed, x: &[f32], out: &mut [f32])
}

#[inline(always)]
fn train_rows_g<S: V16>(w: &Packed, x: &[f32], start: usize, len: usize, batch: usize, loss: &Loss, g: &mut PackedGrad) -> f64 {
    let per = w.c * 49;
    let mut acts = Box::new([ZERO_ACTS; BLOCK]);
    let mut d = Box::new(ZERO_DELTAS);
    let mut logits = vec![0.0f32; w.n];
    let mut dl = vec![0.0f32; w.n];
    let mut total = 0.0f64;
    let mut i = start;
    while i < start + len {
        let ns = BLOCK.min(start + len - i);
        let mut xs: [&[f32]; BLOCK] = [&[]; BLOCK];
        for s in 0..ns {
            let xi = &x[(i + s) * per..(i + s + 1) * per];
            xs[s] = xi;
            forward_sample::<S>(w, xi, &mut acts[s], &mut logits, true);
            total += loss.row(i + s, batch, &logits, &mut dl);
            backward_deltas::<S>(w, &acts[s], &dl, &mut d, s, g);
        }
        block_weight_grads::<S>(w, &xs, &acts, &d, ns, g);
        i += ns;
    }
    total
}

dispatch_v16! {
    /// Loss of samples `start..start + len` and their summed gradient added to `g`.
    fn train_rows => train_rows_g(w: &Packed, x: &[f32], start: usize, len: usize, batch: usize, loss: &Loss, g: &mut PackedGrad) -> f64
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
        let rows = batch.div_ceil(N_CHUNKS);
        if batch < 64 {
            forward_rows(&self.packed, x, &mut out);
        } else if rayon::current_num_threads() == 1 {
            // One thread: run the chunks here, not through the pool (each hand-off to a pool
            // thread costs a futex wake; measured 13% of an AIM run at --threads 1).
            for (o, xs) in out.chunks_mut(rows * self.n).zip(x.chunks(rows * per)) {
                forward_rows(&self.packed, xs, o);
            }
        } else {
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
        let chunk = |(ci, g): (usize, &mut PackedGrad)| {
            *g = PackedGrad::zeros(packed.c, packed.n);
            let start = (ci * rows).min(batch);
            let len = rows.min(batch - start);
            train_rows(packed, x, start, len, batch, loss, g)
        };
        // The same chunks in the same order either way; one thread runs them here.
        let losses: Vec<f64> = if rayon::current_num_threads() == 1 {
            self.chunk_grads.iter_mut().enumerate().map(chunk).collect()
        } else {
            self.chunk_grads.par_iter_mut().enumerate().map(chunk).collect()
        };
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

    /// Sum of squares of the gradient of the last [`NativeCnn::loss_and_grad`].
    pub fn grad_sq_norm(&self) -> f64 {
        super::dense::sq_norm(&self.grad)
    }

    /// One Adam step with the held gradient times `scale`.
    pub fn apply_grad(&mut self, scale: f32) {
        super::dense::adam_step_scaled(&mut self.adam, &mut self.params.data, &mut self.grad, scale);
        self.repack();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::simd::Scalar16;

    /// The portable path computes the same function as the dispatched SIMD path (which fuses
    /// multiply-adds, hence a tolerance).
    #[test]
    fn portable_path_matches_simd_path() {
        let (c, n, batch) = (6, 5, 11);
        let p = cnn_init(c, n, 21);
        let w = Packed::new(&p, c, n);
        let mut r = crate::nets::SplitMix64::new(4);
        use crate::nets::UniformRng;
        let x: Vec<f32> = (0..batch * c * 49).map(|_| (r.next_u64() % 11) as f32).collect();
        let labels: Vec<usize> = (0..batch).map(|i| i % n).collect();
        let loss = Loss::CrossEntropy { labels: &labels };
        let mut y0 = vec![0.0; batch * n];
        let mut y1 = vec![0.0; batch * n];
        forward_rows(&w, &x, &mut y0);
        forward_rows_g::<Scalar16>(&w, &x, &mut y1);
        for (a, b) in y0.iter().zip(&y1) {
            assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "forward {a} vs {b}");
        }
        let mut g0 = PackedGrad::zeros(c, n);
        let mut g1 = PackedGrad::zeros(c, n);
        let l0 = train_rows(&w, &x, 0, batch, batch, &loss, &mut g0);
        let l1 = train_rows_g::<Scalar16>(&w, &x, 0, batch, batch, &loss, &mut g1);
        assert!((l0 - l1).abs() <= 1e-5 * l1.abs());
        let mut f0 = vec![0.0; p.len()];
        let mut f1 = vec![0.0; p.len()];
        g0.unpack(c, n, &mut f0, &p);
        g1.unpack(c, n, &mut f1, &p);
        let scale = f1.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        for (a, b) in f0.iter().zip(&f1) {
            assert!((a - b).abs() <= 1e-4 * scale, "gradient {a} vs {b}");
        }
    }
}
