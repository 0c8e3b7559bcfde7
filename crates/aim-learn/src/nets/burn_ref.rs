//! The burn (flex backend) implementations: the reference the hand-written kernels are checked
//! against, and a fallback selectable with [`crate::nets::Engine::Burn`].
//!
//! Weights come in and go out as a [`ParamSet`] in PyTorch layout, so both engines start from the
//! same numbers. Acting goes through a `valid()` copy (forwarding the autodiff model without a
//! backward would slow every later backward; see shared/spec/networks.md).

use super::loss::{Loss, OutAct};
use super::params::{AdamConfig, ParamSet};
use super::Activation;
use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::Linear;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, relu};
use burn::tensor::{Device, Tensor, TensorData};

fn inference_device() -> Device {
    Device::flex()
}

fn train_device() -> Device {
    Device::flex().autodiff()
}

fn adam(cfg: &AdamConfig) -> ModuleOptimizer {
    burn::optim::AdamConfig::new()
        .with_beta_1(cfg.beta1)
        .with_beta_2(cfg.beta2)
        .with_epsilon(cfg.eps)
        .init()
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("f32 tensor")
}

/// Linear layer from a PyTorch-layout `[out, in]` weight (burn stores `[in, out]`).
fn linear_from(w: &[f32], b: &[f32], n_in: usize, n_out: usize, dev: &Device) -> Linear {
    let mut wt = vec![0.0f32; n_in * n_out];
    for o in 0..n_out {
        for i in 0..n_in {
            wt[i * n_out + o] = w[o * n_in + i];
        }
    }
    Linear {
        weight: Param::from_data(TensorData::new(wt, [n_in, n_out]), dev),
        bias: Some(Param::from_data(TensorData::new(b.to_vec(), [n_out]), dev)),
    }
}

fn linear_export(l: &Linear, w: &mut [f32], b: &mut [f32]) {
    let [n_in, n_out] = l.weight.val().dims();
    let wt = to_vec(l.weight.val());
    for o in 0..n_out {
        for i in 0..n_in {
            w[o * n_in + i] = wt[i * n_out + o];
        }
    }
    b.copy_from_slice(&to_vec(l.bias.as_ref().expect("bias").val()));
}

fn scalar(t: Tensor<1>) -> f32 {
    to_vec(t)[0]
}

/// Builds the loss tensor for outputs `y` `[batch, out]` (after the output activation).
fn loss_tensor(y: Tensor<2>, loss: &Loss, dev: &Device) -> Tensor<1> {
    let [batch, out] = y.dims();
    let one_hot = |idx: &mut dyn Iterator<Item = usize>| {
        let mut v = vec![0.0f32; batch * out];
        for (i, j) in idx.enumerate() {
            v[i * out + j] = 1.0;
        }
        Tensor::<2>::from_data(TensorData::new(v, [batch, out]), dev)
    };
    match loss {
        Loss::Mse { target } => {
            let t = Tensor::<2>::from_data(TensorData::new(target.to_vec(), [batch, out]), dev);
            (y - t).square().mean()
        }
        Loss::CrossEntropy { labels } => {
            let oh = one_hot(&mut labels.iter().copied());
            (log_softmax(y, 1) * oh).sum().mul_scalar(-1.0 / batch as f32)
        }
        Loss::WeightedSq { index, targets, weights } => {
            let q = match index {
                Some(ix) => (y * one_hot(&mut ix.iter().copied())).sum_dim(1),
                None => y,
            };
            let t = Tensor::<2>::from_data(TensorData::new(targets.to_vec(), [batch, 1]), dev);
            let w = Tensor::<2>::from_data(TensorData::new(weights.to_vec(), [batch, 1]), dev);
            ((q - t).square() * w).sum()
        }
        Loss::MaskedSq { targets, weights } => {
            let t = Tensor::<2>::from_data(TensorData::new(targets.to_vec(), [batch, out]), dev);
            let w = Tensor::<2>::from_data(TensorData::new(weights.to_vec(), [batch, out]), dev);
            ((y - t).square() * w).sum()
        }
        Loss::OutputGrad { dy } => {
            let g = Tensor::<2>::from_data(TensorData::new(dy.to_vec(), [batch, out]), dev);
            (y * g).sum()
        }
    }
}

#[derive(Module, Debug)]
struct MlpModule {
    layers: Vec<Linear>,
}

impl MlpModule {
    /// # Shapes
    /// - x: `[batch, dims[0]]`, output `[batch, dims[last]]`.
    fn forward(&self, x: Tensor<2>, hidden_act: Activation, out_act: OutAct) -> Tensor<2> {
        let nl = self.layers.len();
        let mut h = x;
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(h);
            if i + 1 < nl {
                h = match hidden_act {
                    Activation::Relu => relu(h),
                    Activation::Tanh => h.tanh(),
                };
            }
        }
        match out_act {
            OutAct::Identity => h,
            OutAct::Tanh => h.tanh(),
        }
    }
}

/// Burn MLP with its optimizer.
#[derive(Clone)]
pub(crate) struct BurnMlp {
    dims: Vec<usize>,
    hidden_act: Activation,
    out_act: OutAct,
    model: Option<MlpModule>,
    valid: MlpModule,
    optim: ModuleOptimizer,
    adam_cfg: AdamConfig,
}

impl BurnMlp {
    pub fn new(dims: &[usize], hidden_act: Activation, out_act: OutAct, p: &ParamSet, adam_cfg: AdamConfig) -> Self {
        let dev = train_device();
        let layers = (0..dims.len() - 1)
            .map(|l| linear_from(p.get(2 * l), p.get(2 * l + 1), dims[l], dims[l + 1], &dev))
            .collect();
        let model = MlpModule { layers };
        Self {
            dims: dims.to_vec(),
            hidden_act,
            out_act,
            valid: model.valid(),
            model: Some(model),
            optim: adam(&adam_cfg),
            adam_cfg,
        }
    }

    pub fn export(&self, p: &mut ParamSet) {
        let m = self.model.as_ref().unwrap();
        for (l, layer) in m.layers.iter().enumerate() {
            let (sw, sb) = (p.specs[2 * l].clone(), p.specs[2 * l + 1].clone());
            let (head, tail) = p.data.split_at_mut(sb.offset);
            linear_export(
                layer,
                &mut head[sw.offset..sw.offset + sw.len()],
                &mut tail[..sb.len()],
            );
        }
    }

    pub fn forward(&self, x: &[f32], batch: usize) -> Vec<f32> {
        assert_eq!(x.len(), batch * self.dims[0], "input length is not batch x {}", self.dims[0]);
        let t = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [batch, self.dims[0]]), &inference_device());
        to_vec(self.valid.forward(t, self.hidden_act, self.out_act))
    }

    /// Loss and gradient in the canonical layout (for tests), no update.
    #[cfg(test)]
    pub fn loss_and_grad(&self, x: &[f32], batch: usize, loss: &Loss, p: &ParamSet) -> (f32, Vec<f32>) {
        let dev = train_device();
        let m = self.model.as_ref().unwrap();
        let xt = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [batch, self.dims[0]]), &dev);
        let lt = loss_tensor(m.forward(xt, self.hidden_act, self.out_act), loss, &dev);
        let grads = lt.backward();
        let mut g = vec![0.0f32; p.len()];
        for (l, layer) in m.layers.iter().enumerate() {
            let (sw, sb) = (&p.specs[2 * l], &p.specs[2 * l + 1]);
            let gw = layer.weight.grad(&grads).expect("weight grad");
            let gb = layer.bias.as_ref().unwrap().grad(&grads).expect("bias grad");
            let tmp = Linear { weight: Param::from_tensor(gw), bias: Some(Param::from_tensor(gb)) };
            let (head, tail) = g.split_at_mut(sb.offset);
            linear_export(&tmp, &mut head[sw.offset..sw.offset + sw.len()], &mut tail[..sb.len()]);
        }
        (scalar(lt), g)
    }

    pub fn step(&mut self, x: &[f32], batch: usize, loss: &Loss) -> f32 {
        assert_eq!(x.len(), batch * self.dims[0], "input length is not batch x {}", self.dims[0]);
        loss.check(batch, *self.dims.last().unwrap());
        let dev = train_device();
        let m = self.model.take().unwrap();
        let xt = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [batch, self.dims[0]]), &dev);
        let lt = loss_tensor(m.forward(xt, self.hidden_act, self.out_act), loss, &dev);
        let grads = GradientsParams::from_grads(lt.backward(), &m);
        let m = self.optim.step(self.adam_cfg.lr as f64, m, grads);
        self.valid = m.valid();
        self.model = Some(m);
        scalar(lt)
    }

    pub fn set_lr(&mut self, lr: f32) {
        self.adam_cfg.lr = lr;
    }

    pub fn dims(&self) -> &[usize] {
        &self.dims
    }

    pub fn out_act(&self) -> OutAct {
        self.out_act
    }

    pub fn hidden_act(&self) -> Activation {
        self.hidden_act
    }

    pub fn adam_cfg(&self) -> AdamConfig {
        self.adam_cfg
    }
}

#[derive(Module, Debug)]
struct CnnModule {
    conv1: Conv2d,
    pool: MaxPool2d,
    conv2: Conv2d,
    conv3: Conv2d,
    head: Linear,
}

impl CnnModule {
    /// # Shapes
    /// - x: `[batch, c, 7, 7]`, output `[batch, n]`.
    fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let [batch, _, _, _] = x.dims();
        let x = relu(self.conv1.forward(x)); // [batch, 16, 6, 6]
        let x = self.pool.forward(x); // [batch, 16, 3, 3]
        let x = relu(self.conv2.forward(x)); // [batch, 16, 2, 2]
        let x = relu(self.conv3.forward(x)); // [batch, 32, 1, 1]
        self.head.forward(x.reshape([batch, 32])) // [batch, n]
    }
}

fn conv_from(w: &[f32], b: &[f32], cin: usize, cout: usize, dev: &Device) -> Conv2d {
    let base = Conv2dConfig::new([cin, cout], [2, 2]).init(dev);
    Conv2d {
        weight: Param::from_data(TensorData::new(w.to_vec(), [cout, cin, 2, 2]), dev),
        bias: Some(Param::from_data(TensorData::new(b.to_vec(), [cout]), dev)),
        ..base
    }
}

/// Burn CNN with its optimizer.
#[derive(Clone)]
pub(crate) struct BurnCnn {
    c: usize,
    n: usize,
    model: Option<CnnModule>,
    valid: CnnModule,
    optim: ModuleOptimizer,
    adam_cfg: AdamConfig,
}

impl BurnCnn {
    pub fn new(c: usize, n: usize, p: &ParamSet, adam_cfg: AdamConfig) -> Self {
        let dev = train_device();
        let model = CnnModule {
            conv1: conv_from(p.get(0), p.get(1), c, 16, &dev),
            pool: MaxPool2dConfig::new([2, 2]).with_strides([2, 2]).init(),
            conv2: conv_from(p.get(2), p.get(3), 16, 16, &dev),
            conv3: conv_from(p.get(4), p.get(5), 16, 32, &dev),
            head: linear_from(p.get(6), p.get(7), 32, n, &dev),
        };
        Self { c, n, valid: model.valid(), model: Some(model), optim: adam(&adam_cfg), adam_cfg }
    }

    fn conv_tensors(m: &CnnModule) -> [(Tensor<4>, Tensor<1>); 3] {
        [&m.conv1, &m.conv2, &m.conv3]
            .map(|cv| (cv.weight.val(), cv.bias.as_ref().unwrap().val()))
    }

    pub fn export(&self, p: &mut ParamSet) {
        let m = self.model.as_ref().unwrap();
        for (l, (w, b)) in Self::conv_tensors(m).into_iter().enumerate() {
            p.get_mut(2 * l).copy_from_slice(&to_vec(w));
            p.get_mut(2 * l + 1).copy_from_slice(&to_vec(b));
        }
        let (sw, sb) = (p.specs[6].clone(), p.specs[7].clone());
        let (head, tail) = p.data.split_at_mut(sb.offset);
        linear_export(&m.head, &mut head[sw.offset..sw.offset + sw.len()], &mut tail[..sb.len()]);
    }

    fn input(&self, x: &[f32], batch: usize, dev: &Device) -> Tensor<4> {
        assert_eq!(x.len(), batch * self.c * 49, "input length is not batch x {} x 7 x 7", self.c);
        Tensor::<4>::from_data(TensorData::new(x.to_vec(), [batch, self.c, 7, 7]), dev)
    }

    pub fn forward(&self, x: &[f32], batch: usize) -> Vec<f32> {
        to_vec(self.valid.forward(self.input(x, batch, &inference_device())))
    }

    /// Loss and gradient in the canonical layout (for tests), no update.
    #[cfg(test)]
    pub fn loss_and_grad(&self, x: &[f32], batch: usize, loss: &Loss, p: &ParamSet) -> (f32, Vec<f32>) {
        let dev = train_device();
        let m = self.model.as_ref().unwrap();
        let lt = loss_tensor(m.forward(self.input(x, batch, &dev)), loss, &dev);
        let grads = lt.backward();
        let mut g = vec![0.0f32; p.len()];
        for (l, cv) in [&m.conv1, &m.conv2, &m.conv3].into_iter().enumerate() {
            let gw = cv.weight.grad(&grads).expect("conv weight grad");
            let gb = cv.bias.as_ref().unwrap().grad(&grads).expect("conv bias grad");
            let (sw, sb) = (&p.specs[2 * l], &p.specs[2 * l + 1]);
            g[sw.offset..sw.offset + sw.len()].copy_from_slice(&to_vec(gw));
            g[sb.offset..sb.offset + sb.len()].copy_from_slice(&to_vec(gb));
        }
        let gw = m.head.weight.grad(&grads).expect("head weight grad");
        let gb = m.head.bias.as_ref().unwrap().grad(&grads).expect("head bias grad");
        let tmp = Linear { weight: Param::from_tensor(gw), bias: Some(Param::from_tensor(gb)) };
        let (sw, sb) = (&p.specs[6], &p.specs[7]);
        let (head, tail) = g.split_at_mut(sb.offset);
        linear_export(&tmp, &mut head[sw.offset..sw.offset + sw.len()], &mut tail[..sb.len()]);
        (scalar(lt), g)
    }

    pub fn step(&mut self, x: &[f32], batch: usize, loss: &Loss) -> f32 {
        loss.check(batch, self.n);
        let dev = train_device();
        let m = self.model.take().unwrap();
        let lt = loss_tensor(m.forward(self.input(x, batch, &dev)), loss, &dev);
        let grads = GradientsParams::from_grads(lt.backward(), &m);
        let m = self.optim.step(self.adam_cfg.lr as f64, m, grads);
        self.valid = m.valid();
        self.model = Some(m);
        scalar(lt)
    }

    pub fn set_lr(&mut self, lr: f32) {
        self.adam_cfg.lr = lr;
    }
}
