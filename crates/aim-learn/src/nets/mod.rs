//! Networks for AIM behind one small interface: the algorithms never touch burn.
//!
//! - [`PolicyMlp`]: obs -> 256 -> 256 -> act, ReLU, tanh output; BC by MSE. Options
//!   ([`MlpConfig`]): tanh hidden layers ([`Activation`]), a linear output ([`PolicyOutput`]),
//!   orthogonal initialisation ([`Init`]), as stable-baselines3's PPO `MlpPolicy`.
//! - [`ValueMlp`]: a state value, obs -> hidden -> 1 (PPO's critic).
//! - [`QMlp`]: proxy Q for continuous actions, concat(obs, action) -> 256 -> 256 -> 1.
//! - [`GridCnn`]: the paper's MiniGrid CNN, as a categorical policy (cross-entropy) or as a
//!   discrete proxy Q (one output per action).
//!
//! Each network owns its Adam optimizer ([`AdamConfig`], PyTorch defaults). Two engines compute
//! the same functions: [`Engine::Native`] (hand-written kernels, the default, fast on small
//! networks) and [`Engine::Burn`] (burn 0.22 flex backend, the reference; compiled only with the
//! `reference-engine` feature, which the tests turn on and the `aim` binary leaves off, see
//! [`Engine::check`]). Weights start from a
//! seed by our own generator, so both engines start from the same numbers, and are saved as
//! safetensors with PyTorch names and layouts (`l0.weight` `[out, in]`, `conv1.weight`
//! `[out, in, 2, 2]`).
//!
//! A target network is a `clone()` of the online network, moved with
//! [`QMlp::soft_update`] / [`GridCnn::soft_update`].

#[cfg(feature = "reference-engine")]
mod burn_ref;
#[cfg(not(feature = "reference-engine"))]
#[path = "burn_stub.rs"]
mod burn_ref;
mod categorical;
mod cnn;
mod dense;
mod error;
mod loss;
mod params;
mod rng;
pub(crate) mod simd;
#[cfg(test)]
mod tests;

pub use categorical::Categorical;
pub use cnn::GRID;
pub use error::NetError;
pub use params::{Adam, AdamConfig, OptimizerState, ParamSet, ParamSpec};
pub(crate) use dense::sq_norm;
pub use dense::serial;
pub use rng::{SplitMix64, UniformRng};

use burn_ref::{BurnCnn, BurnMlp};
use cnn::NativeCnn;
use dense::NativeMlp;
use loss::{Loss, OutAct};
use std::path::Path;

/// Which implementation computes a network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Engine {
    /// Hand-written kernels on `f32` slices (AVX-512/AVX2 dispatch, rayon over the batch).
    #[default]
    Native,
    /// burn 0.22.1, flex backend (autodiff for training, `valid()` copies for acting).
    ///
    /// Needs the `reference-engine` feature of aim-learn (on for its tests, benches and
    /// examples; off for the `aim` binary). The variant exists either way, so configurations
    /// naming it still (de)serialize; building a network with it without the feature panics with
    /// [`Engine::check`]'s message.
    Burn,
}

impl Engine {
    /// Whether this build can compute networks with this engine ([`Engine::Burn`] needs the
    /// `reference-engine` feature).
    pub fn is_available(self) -> bool {
        match self {
            Engine::Native => true,
            Engine::Burn => cfg!(feature = "reference-engine"),
        }
    }

    /// `Ok` where [`Engine::is_available`], else [`NetError::Unsupported`] saying how to get the
    /// engine. The network constructors panic with this message, so code that takes the engine
    /// from its user should call this first.
    pub fn check(self) -> Result<(), NetError> {
        if self.is_available() {
            Ok(())
        } else {
            Err(NetError::Unsupported(format!(
                "the {self:?} engine is not in this build: aim-learn was built without the \
                 reference engine (enable its `reference-engine` feature, e.g. \
                 `cargo build --release -p aim-learn --features reference-engine`)"
            )))
        }
    }

    /// Panics with [`Engine::check`]'s message where the engine is not available.
    fn require(self) {
        if let Err(e) = self.check() {
            panic!("{e}");
        }
    }
}

/// Sets the number of threads of the (global rayon) pool used by both engines.
///
/// Call it once, before the first network call; `None` takes `RAYON_NUM_THREADS` or else the
/// number of CPUs. Returns the thread count in effect (later calls cannot change it). The
/// native engine's results do not depend on the thread count; burn's may.
pub fn init_threads(n: Option<usize>) -> usize {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = n {
        b = b.num_threads(n);
    }
    let _ = b.build_global();
    rayon::current_num_threads()
}

/// The activation of an MLP's hidden layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Activation {
    /// `max(x, 0)` (the paper's networks, the default).
    #[default]
    Relu,
    /// `tanh(x)` (stable-baselines3's `MlpPolicy` for PPO and A2C).
    Tanh,
}

impl Activation {
    /// The name in configurations and expert files (`relu`, `tanh`).
    pub fn name(self) -> &'static str {
        match self {
            Activation::Relu => "relu",
            Activation::Tanh => "tanh",
        }
    }
}

/// What [`PolicyMlp`]'s last layer applies (the Gaussian mean of a PPO actor, or a BC policy's
/// action).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyOutput {
    /// `tanh`: bounded actions (the default).
    #[default]
    Tanh,
    /// No activation (stable-baselines3's `action_net`): the caller clips where it must.
    Linear,
}

impl PolicyOutput {
    /// The name in configurations and expert files (`tanh`, `linear`).
    pub fn name(self) -> &'static str {
        match self {
            PolicyOutput::Tanh => "tanh",
            PolicyOutput::Linear => "linear",
        }
    }

    fn out_act(self) -> OutAct {
        match self {
            PolicyOutput::Tanh => OutAct::Tanh,
            PolicyOutput::Linear => OutAct::Identity,
        }
    }
}

/// How an MLP's weights start.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Init {
    /// PyTorch's `nn.Linear` default: weights and biases U(-1/sqrt(in), 1/sqrt(in)).
    #[default]
    Torch,
    /// `torch.nn.init.orthogonal_` on every weight (the hidden layers' with `hidden_gain`, the
    /// last layer's with `out_gain`), biases 0: stable-baselines3's `ortho_init` (gains
    /// sqrt(2) hidden, 0.01 for the action mean, 1 for a value).
    Orthogonal { hidden_gain: f32, out_gain: f32 },
}

/// Configuration of an MLP ([`PolicyMlp`], [`QMlp`] or [`ValueMlp`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MlpConfig {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
    /// Hidden layer widths (paper: `[256, 256]`).
    pub hidden: Vec<usize>,
    /// Optimizer.
    pub adam: AdamConfig,
    /// Implementation.
    pub engine: Engine,
    /// Hidden activation (default ReLU).
    #[serde(default)]
    pub activation: Activation,
    /// [`PolicyMlp`]'s output (default tanh; the other networks' output is always linear).
    #[serde(default)]
    pub output: PolicyOutput,
    /// Weight initialisation (default PyTorch's).
    #[serde(default)]
    pub init: Init,
}

impl MlpConfig {
    /// Two hidden layers of 256, ReLU, Adam lr 1e-4, PyTorch init, native engine.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            hidden: vec![256, 256],
            adam: AdamConfig::default(),
            engine: Engine::Native,
            activation: Activation::Relu,
            output: PolicyOutput::Tanh,
            init: Init::Torch,
        }
    }

    /// Replaces the hidden activation.
    pub fn with_activation(mut self, activation: Activation) -> Self {
        self.activation = activation;
        self
    }

    /// Replaces [`PolicyMlp`]'s output activation.
    pub fn with_output(mut self, output: PolicyOutput) -> Self {
        self.output = output;
        self
    }

    /// Replaces the initialisation.
    pub fn with_init(mut self, init: Init) -> Self {
        self.init = init;
        self
    }

    /// Replaces Adam's epsilon.
    pub fn with_adam_eps(mut self, eps: f32) -> Self {
        self.adam.eps = eps;
        self
    }

    /// Replaces the hidden widths.
    pub fn with_hidden(mut self, hidden: &[usize]) -> Self {
        self.hidden = hidden.to_vec();
        self
    }

    /// Replaces the learning rate.
    pub fn with_lr(mut self, lr: f32) -> Self {
        self.adam.lr = lr;
        self
    }

    /// Replaces the engine.
    pub fn with_engine(mut self, engine: Engine) -> Self {
        self.engine = engine;
        self
    }
}

/// Configuration of a [`GridCnn`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CnnConfig {
    /// Input channels: 3 per stacked frame.
    pub channels: usize,
    /// Outputs: discrete actions (logits, or Q values).
    pub n_outputs: usize,
    /// Optimizer.
    pub adam: AdamConfig,
    /// Implementation.
    pub engine: Engine,
}

impl CnnConfig {
    /// Adam lr 1e-4, native engine.
    pub fn new(channels: usize, n_outputs: usize) -> Self {
        Self { channels, n_outputs, adam: AdamConfig::default(), engine: Engine::Native }
    }

    /// Replaces the learning rate.
    pub fn with_lr(mut self, lr: f32) -> Self {
        self.adam.lr = lr;
        self
    }

    /// Replaces the engine.
    pub fn with_engine(mut self, engine: Engine) -> Self {
        self.engine = engine;
        self
    }
}

/// An MLP with either engine (shared by [`PolicyMlp`] and [`QMlp`]).
#[derive(Clone)]
enum MlpCore {
    Native(NativeMlp),
    Burn(Box<BurnMlp>, ParamSet),
}

impl MlpCore {
    fn new(dims: &[usize], out_act: OutAct, cfg: &MlpConfig, seed: u64) -> Self {
        assert!(dims.iter().all(|&d| d > 0), "layer widths must be positive: {dims:?}");
        cfg.engine.require();
        let p = dense::mlp_init_with(dims, cfg.init, seed);
        match cfg.engine {
            Engine::Native => MlpCore::Native(NativeMlp::new(dims, cfg.activation, out_act, p, cfg.adam)),
            Engine::Burn => {
                MlpCore::Burn(Box::new(BurnMlp::new(dims, cfg.activation, out_act, &p, cfg.adam)), p)
            }
        }
    }

    /// The native network, for the two-phase steps (a held gradient, then an update) that only
    /// it has.
    fn native(&mut self) -> Result<&mut NativeMlp, NetError> {
        match self {
            MlpCore::Native(m) => Ok(m),
            MlpCore::Burn(..) => Err(two_phase_needs_native()),
        }
    }

    fn grad_sq_norm(&self) -> Result<f64, NetError> {
        match self {
            MlpCore::Native(m) => Ok(m.grad_sq_norm()),
            MlpCore::Burn(..) => Err(two_phase_needs_native()),
        }
    }

    fn apply_grad(&mut self, scale: f32) -> Result<(), NetError> {
        self.native()?.apply_grad(scale);
        Ok(())
    }

    fn forward(&self, x: &[f32], batch: usize) -> Vec<f32> {
        match self {
            MlpCore::Native(m) => m.forward(x, batch),
            MlpCore::Burn(m, _) => m.forward(x, batch),
        }
    }

    fn step(&mut self, x: &[f32], batch: usize, loss: &Loss) -> f32 {
        match self {
            MlpCore::Native(m) => m.step(x, batch, loss),
            MlpCore::Burn(m, _) => m.step(x, batch, loss),
        }
    }

    /// See [`NativeMlp::input_grad`]; the burn engine computes it on a native copy.
    fn input_grad(&self, x: &[f32], batch: usize, dout: &[f32]) -> Vec<f32> {
        match self {
            MlpCore::Native(m) => m.input_grad(x, batch, dout),
            MlpCore::Burn(m, _) => NativeMlp::new(m.dims(), m.hidden_act(), m.out_act(), self.params(), m.adam_cfg()).input_grad(x, batch, dout),
        }
    }

    fn params(&self) -> ParamSet {
        match self {
            MlpCore::Native(m) => m.params.clone(),
            MlpCore::Burn(m, p) => {
                let mut p = p.clone();
                m.export(&mut p);
                p
            }
        }
    }

    /// Replaces the weights (same names and shapes) and resets the optimizer.
    fn set_params(&mut self, p: ParamSet) {
        match self {
            MlpCore::Native(m) => {
                assert_eq!(m.params.specs, p.specs);
                m.params = p;
                m.adam.reset();
            }
            MlpCore::Burn(m, template) => {
                assert_eq!(template.specs, p.specs);
                let (dims, hidden, act, cfg) = (m.dims().to_vec(), m.hidden_act(), m.out_act(), m.adam_cfg());
                **m = BurnMlp::new(&dims, hidden, act, &p, cfg);
            }
        }
    }

    fn soft_update(&mut self, online: &MlpCore, tau: f32) {
        match (self, online) {
            (MlpCore::Native(t), MlpCore::Native(o)) => t.params.soft_update_from(&o.params, tau),
            (t, o) => {
                let mut p = t.params();
                p.soft_update_from(&o.params(), tau);
                t.set_params(p);
            }
        }
    }

    fn set_lr(&mut self, lr: f32) {
        match self {
            MlpCore::Native(m) => m.adam.cfg.lr = lr,
            MlpCore::Burn(m, _) => m.set_lr(lr),
        }
    }

    fn load(&mut self, path: &Path) -> Result<(), NetError> {
        let mut p = self.params();
        p.load(path)?;
        self.set_params(p);
        Ok(())
    }
}

fn two_phase_needs_native() -> NetError {
    NetError::Unsupported("a gradient held apart from its update (e.g. one gradient-norm clip over several networks) needs the native engine".into())
}

fn batch_of(len: usize, per: usize, what: &str) -> usize {
    assert!(per > 0 && len.is_multiple_of(per), "{what}: length {len} is not a multiple of {per}");
    len / per
}

/// Deterministic continuous policy: obs -> hidden (ReLU or tanh) -> act, tanh or linear output
/// ([`MlpConfig::output`]).
#[derive(Clone)]
pub struct PolicyMlp {
    cfg: MlpConfig,
    core: MlpCore,
}

impl PolicyMlp {
    /// A network initialised from `seed` (PyTorch-like init; same seed, same weights, either engine).
    ///
    /// Panics where `cfg.engine` is not in this build ([`Engine::check`]).
    pub fn new(cfg: &MlpConfig, seed: u64) -> Self {
        let mut dims = vec![cfg.obs_dim];
        dims.extend(&cfg.hidden);
        dims.push(cfg.act_dim);
        Self { cfg: cfg.clone(), core: MlpCore::new(&dims, cfg.output.out_act(), cfg, seed) }
    }

    /// The configuration.
    pub fn config(&self) -> &MlpConfig {
        &self.cfg
    }

    /// Action for one observation.
    pub fn act(&self, obs: &[f32]) -> Vec<f32> {
        assert_eq!(obs.len(), self.cfg.obs_dim, "observation size");
        self.core.forward(obs, 1)
    }

    /// Actions `[batch, act_dim]` for observations `[batch, obs_dim]` (batch from the length).
    pub fn forward(&self, obs: &[f32]) -> Vec<f32> {
        let b = batch_of(obs.len(), self.cfg.obs_dim, "observations");
        self.core.forward(obs, b)
    }

    /// One Adam step on the BC loss `mean((pi(s) - target)^2)` over batch and action dims
    /// (PyTorch `mse_loss`). Returns the loss before the step.
    pub fn bc_step(&mut self, obs: &[f32], target: &[f32]) -> f32 {
        let b = batch_of(obs.len(), self.cfg.obs_dim, "observations");
        self.core.step(obs, b, &Loss::Mse { target })
    }

    /// One Adam step of the TD3-style actor (Fujimoto et al. 2018, continuous PVP): maximise
    /// `mean_i Q(s_i, pi(s_i))` by the chain rule through `dQ/da`. Returns that mean before the
    /// step.
    pub fn actor_step(&mut self, obs: &[f32], q: &QMlp) -> f32 {
        let b = batch_of(obs.len(), self.cfg.obs_dim, "observations");
        let a = self.core.forward(obs, b);
        let mean_q = q.forward(obs, &a).iter().sum::<f32>() / b as f32;
        // d(-mean Q)/da, handed to the policy as its output gradient.
        let dy: Vec<f32> = q.action_grad(obs, &a).iter().map(|g| -g / b as f32).collect();
        self.core.step(obs, b, &Loss::OutputGrad { dy: &dy });
        mean_q
    }

    /// One Adam step on a loss given by its gradient `dy = d loss / d pi(s)` (`[batch, act_dim]`,
    /// after the tanh), e.g. a policy-gradient objective through a Gaussian mean. Returns
    /// `sum_ij dy[i, j] * pi(s_i)[j]`.
    pub fn output_grad_step(&mut self, obs: &[f32], dy: &[f32]) -> f32 {
        let b = batch_of(obs.len(), self.cfg.obs_dim, "observations");
        self.core.step(obs, b, &Loss::OutputGrad { dy })
    }

    /// The gradient of a loss given by its output gradient, held for [`Self::apply_grad`]
    /// instead of stepped: one forward of `obs`, `dy = f(outputs)` (`d loss / d outputs`,
    /// `[batch, act_dim]`, after the output activation), one backward. With
    /// [`Self::grad_sq_norm`] and [`Self::apply_grad`] a caller updates several networks from
    /// one loss (PPO's actor, critic and spread under one gradient-norm clip). Native engine
    /// only ([`NetError::Unsupported`] otherwise).
    pub fn grad_through(&mut self, obs: &[f32], f: impl FnOnce(&[f32]) -> Vec<f32>) -> Result<(), NetError> {
        let b = batch_of(obs.len(), self.cfg.obs_dim, "observations");
        let m = self.core.native()?;
        let y = m.forward_keep(obs, b);
        let dy = f(&y);
        m.grad_from_output(obs, b, &dy);
        Ok(())
    }

    /// The sum of squares of the gradient held by [`Self::grad_through`].
    pub fn grad_sq_norm(&self) -> Result<f64, NetError> {
        self.core.grad_sq_norm()
    }

    /// One Adam step with the held gradient times `scale` (1: the gradient as it is).
    pub fn apply_grad(&mut self, scale: f32) -> Result<(), NetError> {
        self.core.apply_grad(scale)
    }

    /// Copy of the weights.
    pub fn params(&self) -> ParamSet {
        self.core.params()
    }

    /// Replaces the weights (the names and shapes of [`Self::params`]); resets the optimizer.
    pub fn set_params(&mut self, p: ParamSet) {
        self.core.set_params(p);
    }

    /// Changes the learning rate.
    pub fn set_lr(&mut self, lr: f32) {
        self.core.set_lr(lr);
    }

    /// Saves the weights (safetensors).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), NetError> {
        self.params().save(path.as_ref())
    }

    /// Loads weights saved by a network of the same configuration; resets the optimizer.
    pub fn load(&mut self, path: impl AsRef<Path>) -> Result<(), NetError> {
        self.core.load(path.as_ref())
    }

    /// `self = tau * online + (1 - tau) * self` on the weights (not the optimizer).
    pub fn soft_update(&mut self, online: &PolicyMlp, tau: f32) {
        self.core.soft_update(&online.core, tau);
    }
}

/// Proxy Q for continuous actions: concat(obs, action) -> hidden (ReLU) -> 1.
#[derive(Clone)]
pub struct QMlp {
    cfg: MlpConfig,
    core: MlpCore,
}

impl QMlp {
    /// A network initialised from `seed`; its input is `obs_dim + act_dim`.
    ///
    /// Panics where `cfg.engine` is not in this build ([`Engine::check`]).
    pub fn new(cfg: &MlpConfig, seed: u64) -> Self {
        let mut dims = vec![cfg.obs_dim + cfg.act_dim];
        dims.extend(&cfg.hidden);
        dims.push(1);
        Self { cfg: cfg.clone(), core: MlpCore::new(&dims, OutAct::Identity, cfg, seed) }
    }

    /// The configuration.
    pub fn config(&self) -> &MlpConfig {
        &self.cfg
    }

    fn concat(&self, obs: &[f32], actions: &[f32]) -> (Vec<f32>, usize) {
        let (od, ad) = (self.cfg.obs_dim, self.cfg.act_dim);
        let b = batch_of(obs.len(), od, "observations");
        assert_eq!(actions.len(), b * ad, "actions: need batch {b} x {ad} values");
        let mut x = Vec::with_capacity(b * (od + ad));
        for i in 0..b {
            x.extend_from_slice(&obs[i * od..(i + 1) * od]);
            x.extend_from_slice(&actions[i * ad..(i + 1) * ad]);
        }
        (x, b)
    }

    /// `Q(s_i, a_i)` for a batch (`obs` `[batch, obs_dim]`, `actions` `[batch, act_dim]`).
    pub fn forward(&self, obs: &[f32], actions: &[f32]) -> Vec<f32> {
        let (x, b) = self.concat(obs, actions);
        self.core.forward(&x, b)
    }

    /// `dQ(s_i, a_i) / da_i` for a batch, `[batch, act_dim]`.
    pub fn action_grad(&self, obs: &[f32], actions: &[f32]) -> Vec<f32> {
        let (x, b) = self.concat(obs, actions);
        let (od, ad) = (self.cfg.obs_dim, self.cfg.act_dim);
        let g = self.core.input_grad(&x, b, &vec![1.0; b]);
        g.chunks_exact(od + ad).flat_map(|row| row[od..].to_vec()).collect()
    }

    /// One Adam step on `sum_i weights[i] * (Q(s_i, a_i) - targets[i])^2`.
    ///
    /// The sum is not divided by the batch: pass `1/n` weights for a mean, 0 to mask a sample.
    /// Returns the loss before the step.
    pub fn q_regression_step(&mut self, obs: &[f32], actions: &[f32], targets: &[f32], weights: &[f32]) -> f32 {
        let (x, b) = self.concat(obs, actions);
        self.core.step(&x, b, &Loss::WeightedSq { index: None, targets, weights })
    }

    /// Copy of the weights.
    pub fn params(&self) -> ParamSet {
        self.core.params()
    }

    /// Changes the learning rate.
    pub fn set_lr(&mut self, lr: f32) {
        self.core.set_lr(lr);
    }

    /// Saves the weights (safetensors).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), NetError> {
        self.params().save(path.as_ref())
    }

    /// Loads weights saved by a network of the same configuration; resets the optimizer.
    pub fn load(&mut self, path: impl AsRef<Path>) -> Result<(), NetError> {
        self.core.load(path.as_ref())
    }

    /// Polyak update of a target copy: `self = tau * online + (1 - tau) * self` on the weights.
    pub fn soft_update(&mut self, online: &QMlp, tau: f32) {
        self.core.soft_update(&online.core, tau);
    }
}

/// A state-value network: obs -> hidden (ReLU or tanh) -> 1, no output activation
/// (`cfg.act_dim` and `cfg.output` unused).
#[derive(Clone)]
pub struct ValueMlp {
    cfg: MlpConfig,
    core: MlpCore,
}

impl ValueMlp {
    /// A network initialised from `seed`.
    ///
    /// Panics where `cfg.engine` is not in this build ([`Engine::check`]).
    pub fn new(cfg: &MlpConfig, seed: u64) -> Self {
        let mut dims = vec![cfg.obs_dim];
        dims.extend(&cfg.hidden);
        dims.push(1);
        Self { cfg: cfg.clone(), core: MlpCore::new(&dims, OutAct::Identity, cfg, seed) }
    }

    /// `V(s_i)` for observations `[batch, obs_dim]`.
    pub fn forward(&self, obs: &[f32]) -> Vec<f32> {
        let b = batch_of(obs.len(), self.cfg.obs_dim, "observations");
        self.core.forward(obs, b)
    }

    /// One Adam step on `mean_i (V(s_i) - targets[i])^2`. Returns the loss before the step.
    pub fn regression_step(&mut self, obs: &[f32], targets: &[f32]) -> f32 {
        let b = batch_of(obs.len(), self.cfg.obs_dim, "observations");
        self.core.step(obs, b, &Loss::Mse { target: targets })
    }

    /// The gradient of `mean_i (V(s_i) - targets[i])^2`, held for [`Self::apply_grad`] (see
    /// [`PolicyMlp::grad_through`]). Returns the loss. Native engine only.
    pub fn regression_grad(&mut self, obs: &[f32], targets: &[f32]) -> Result<f32, NetError> {
        let b = batch_of(obs.len(), self.cfg.obs_dim, "observations");
        Ok(self.core.native()?.loss_and_grad(obs, b, &Loss::Mse { target: targets }) as f32)
    }

    /// The sum of squares of the gradient held by [`Self::regression_grad`].
    pub fn grad_sq_norm(&self) -> Result<f64, NetError> {
        self.core.grad_sq_norm()
    }

    /// One Adam step with the held gradient times `scale`.
    pub fn apply_grad(&mut self, scale: f32) -> Result<(), NetError> {
        self.core.apply_grad(scale)
    }

    /// The configuration.
    pub fn config(&self) -> &MlpConfig {
        &self.cfg
    }

    /// Copy of the weights.
    pub fn params(&self) -> ParamSet {
        self.core.params()
    }
}

/// Converts MiniGrid images (u8, each laid out `[x][y][channel]`, index `(x*7 + y)*channels + c`)
/// to the network's f32 layout `[batch, channels, 7 (x), 7 (y)]`, values unchanged.
///
/// The batch comes from the length. Stacked frames are extra channels (`channels = 3 * frames`).
pub fn images_to_input(images: &[u8], channels: usize) -> Vec<f32> {
    let per = GRID * GRID * channels;
    let b = batch_of(images.len(), per, "images");
    let mut out = vec![0.0f32; b * per];
    for (img, o) in images.chunks_exact(per).zip(out.chunks_exact_mut(per)) {
        image_to_input_into(img, channels, o);
    }
    out
}

/// One image of [`images_to_input`], written into `out` (`channels * 49` values).
pub fn image_to_input_into(image: &[u8], channels: usize, out: &mut [f32]) {
    let per = GRID * GRID * channels;
    assert_eq!(image.len(), per, "image: need 7 x 7 x {channels} bytes");
    assert_eq!(out.len(), per, "output: need {channels} x 7 x 7 values");
    for x in 0..GRID {
        for y in 0..GRID {
            for c in 0..channels {
                out[(c * GRID + x) * GRID + y] = image[(x * GRID + y) * channels + c] as f32;
            }
        }
    }
}

#[derive(Clone)]
enum CnnCore {
    Native(Box<NativeCnn>),
    Burn(Box<BurnCnn>, ParamSet),
}

/// The paper's MiniGrid CNN: input `[batch, channels, 7, 7]` (see [`images_to_input`]); conv 2x2
/// 16, ReLU, max-pool 2x2, conv 2x2 16, ReLU, conv 2x2 32, ReLU, linear 32 -> n_outputs.
///
/// As a policy the outputs are logits ([`GridCnn::bc_step`] is cross-entropy); as a discrete
/// proxy Q there is one output per action ([`GridCnn::q_regression_step`]).
#[derive(Clone)]
pub struct GridCnn {
    cfg: CnnConfig,
    core: CnnCore,
}

impl GridCnn {
    /// A network initialised from `seed` (PyTorch-like init; same seed, same weights, either engine).
    ///
    /// Panics where `cfg.engine` is not in this build ([`Engine::check`]).
    pub fn new(cfg: &CnnConfig, seed: u64) -> Self {
        assert!(cfg.channels > 0 && cfg.n_outputs > 0, "channels and outputs must be positive");
        cfg.engine.require();
        let p = cnn::cnn_init(cfg.channels, cfg.n_outputs, seed);
        let core = match cfg.engine {
            Engine::Native => {
                CnnCore::Native(Box::new(NativeCnn::new(cfg.channels, cfg.n_outputs, p, cfg.adam)))
            }
            Engine::Burn => CnnCore::Burn(
                Box::new(BurnCnn::new(cfg.channels, cfg.n_outputs, &p, cfg.adam)),
                p,
            ),
        };
        Self { cfg: cfg.clone(), core }
    }

    /// The configuration.
    pub fn config(&self) -> &CnnConfig {
        &self.cfg
    }

    fn batch(&self, images: &[f32]) -> usize {
        batch_of(images.len(), self.cfg.channels * GRID * GRID, "images")
    }

    /// Outputs `[batch, n_outputs]` for images `[batch, channels, 7, 7]`.
    pub fn forward(&self, images: &[f32]) -> Vec<f32> {
        let b = self.batch(images);
        match &self.core {
            CnnCore::Native(m) => m.forward(images, b),
            CnnCore::Burn(m, _) => m.forward(images, b),
        }
    }

    /// Outputs for one image `[channels, 7, 7]`.
    pub fn logits(&self, image: &[f32]) -> Vec<f32> {
        assert_eq!(image.len(), self.cfg.channels * GRID * GRID, "image size");
        self.forward(image)
    }

    /// Greedy action (argmax of the outputs) for one image.
    pub fn act(&self, image: &[f32]) -> usize {
        Categorical::new(&self.logits(image)).argmax()
    }

    /// Action sampled from softmax(logits) for one image.
    pub fn act_sample(&self, image: &[f32], rng: &mut impl UniformRng) -> usize {
        Categorical::new(&self.logits(image)).sample(rng)
    }

    fn step(&mut self, images: &[f32], loss: &Loss) -> f32 {
        let b = self.batch(images);
        match &mut self.core {
            CnnCore::Native(m) => m.step(images, b, loss),
            CnnCore::Burn(m, _) => m.step(images, b, loss),
        }
    }

    /// One Adam step on the cross-entropy `mean_i -log softmax(f(s_i))[labels[i]]`.
    /// Returns the loss before the step.
    pub fn bc_step(&mut self, images: &[f32], labels: &[usize]) -> f32 {
        self.step(images, &Loss::CrossEntropy { labels })
    }

    /// One Adam step on `sum_i weights[i] * (Q(s_i)[actions[i]] - targets[i])^2`.
    ///
    /// The sum is not divided by the batch: pass `1/n` weights for a mean, 0 to mask a sample.
    /// Returns the loss before the step.
    pub fn q_regression_step(&mut self, images: &[f32], actions: &[usize], targets: &[f32], weights: &[f32]) -> f32 {
        self.step(images, &Loss::WeightedSq { index: Some(actions), targets, weights })
    }

    /// One Adam step on `sum_ij weights[i, j] * (Q(s_i)[j] - targets[i, j])^2` (targets and
    /// weights `[batch, n_outputs]`): several actions of one state in one forward pass.
    /// Returns the loss before the step.
    pub fn masked_regression_step(&mut self, images: &[f32], targets: &[f32], weights: &[f32]) -> f32 {
        self.step(images, &Loss::MaskedSq { targets, weights })
    }

    /// One Adam step on a loss given by its gradient `dy = d loss / d outputs` (`[batch,
    /// n_outputs]`), e.g. a policy-gradient objective through the logits. Returns
    /// `sum_ij dy[i, j] * outputs[i, j]`.
    pub fn output_grad_step(&mut self, images: &[f32], dy: &[f32]) -> f32 {
        self.step(images, &Loss::OutputGrad { dy })
    }

    /// One Adam step on `mean_i (outputs[i, 0] - targets[i])^2` of a one-output network (a
    /// state value). Returns the loss before the step.
    pub fn value_step(&mut self, images: &[f32], targets: &[f32]) -> f32 {
        self.step(images, &Loss::Mse { target: targets })
    }

    fn held_grad(&mut self, images: &[f32], loss: &Loss) -> Result<f32, NetError> {
        let b = self.batch(images);
        match &mut self.core {
            CnnCore::Native(m) => Ok(m.loss_and_grad(images, b, loss) as f32),
            CnnCore::Burn(..) => Err(two_phase_needs_native()),
        }
    }

    /// [`Self::output_grad_step`]'s gradient, held for [`Self::apply_grad`] instead of stepped
    /// (see [`PolicyMlp::grad_through`]). Native engine only.
    pub fn output_grad(&mut self, images: &[f32], dy: &[f32]) -> Result<f32, NetError> {
        self.held_grad(images, &Loss::OutputGrad { dy })
    }

    /// [`Self::value_step`]'s gradient, held for [`Self::apply_grad`]. Native engine only.
    pub fn value_grad(&mut self, images: &[f32], targets: &[f32]) -> Result<f32, NetError> {
        self.held_grad(images, &Loss::Mse { target: targets })
    }

    /// The sum of squares of the gradient held.
    pub fn grad_sq_norm(&self) -> Result<f64, NetError> {
        match &self.core {
            CnnCore::Native(m) => Ok(m.grad_sq_norm()),
            CnnCore::Burn(..) => Err(two_phase_needs_native()),
        }
    }

    /// One Adam step with the held gradient times `scale`.
    pub fn apply_grad(&mut self, scale: f32) -> Result<(), NetError> {
        match &mut self.core {
            CnnCore::Native(m) => {
                m.apply_grad(scale);
                Ok(())
            }
            CnnCore::Burn(..) => Err(two_phase_needs_native()),
        }
    }

    /// Copy of the weights.
    pub fn params(&self) -> ParamSet {
        match &self.core {
            CnnCore::Native(m) => m.params.clone(),
            CnnCore::Burn(m, p) => {
                let mut p = p.clone();
                m.export(&mut p);
                p
            }
        }
    }

    /// Replaces the weights (the names and shapes of [`Self::params`]); resets the optimizer.
    pub fn set_params(&mut self, p: ParamSet) {
        match &mut self.core {
            CnnCore::Native(m) => {
                assert_eq!(m.params.specs, p.specs);
                m.params = p;
                m.repack();
                m.adam.reset();
            }
            CnnCore::Burn(m, template) => {
                assert_eq!(template.specs, p.specs);
                **m = BurnCnn::new(self.cfg.channels, self.cfg.n_outputs, &p, self.cfg.adam);
            }
        }
    }

    /// Changes the learning rate.
    pub fn set_lr(&mut self, lr: f32) {
        self.cfg.adam.lr = lr;
        match &mut self.core {
            CnnCore::Native(m) => m.adam.cfg.lr = lr,
            CnnCore::Burn(m, _) => m.set_lr(lr),
        }
    }

    /// Saves the weights (safetensors).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), NetError> {
        self.params().save(path.as_ref())
    }

    /// Loads weights saved by a network of the same configuration; resets the optimizer.
    pub fn load(&mut self, path: impl AsRef<Path>) -> Result<(), NetError> {
        let mut p = self.params();
        p.load(path.as_ref())?;
        self.set_params(p);
        Ok(())
    }

    /// Polyak update of a target copy: `self = tau * online + (1 - tau) * self` on the weights.
    pub fn soft_update(&mut self, online: &GridCnn, tau: f32) {
        match (&mut self.core, &online.core) {
            (CnnCore::Native(t), CnnCore::Native(o)) => {
                t.params.soft_update_from(&o.params, tau);
                t.repack();
            }
            _ => {
                let mut p = self.params();
                p.soft_update_from(&online.params(), tau);
                self.set_params(p);
            }
        }
    }
}


/// Weights and optimizer state of a network, for resuming a run exactly (native engine only:
/// the burn reference engine keeps its optimizer state inside burn).
macro_rules! snapshot_impl {
    ($ty:ty, $core:ident, $native:path) => {
        impl $ty {
            /// The weights (flat, in [`ParamSet`] order) and Adam's state.
            pub fn snapshot(&self) -> Result<(Vec<f32>, OptimizerState), NetError> {
                match &self.core {
                    $native(m) => Ok((m.params.data.clone(), m.adam.export())),
                    _ => Err(NetError::Unsupported("snapshots need the native engine".into())),
                }
            }

            /// Restores what [`Self::snapshot`] gave.
            pub fn restore(&mut self, params: &[f32], adam: &OptimizerState) -> Result<(), NetError> {
                match &mut self.core {
                    $native(m) => {
                        if params.len() != m.params.data.len() || !m.adam.import(adam) {
                            return Err(NetError::Unsupported(format!(
                                "snapshot of {} parameters does not fit a network of {}",
                                params.len(),
                                m.params.data.len()
                            )));
                        }
                        m.params.data.copy_from_slice(params);
                        snapshot_impl!(@after $core m);
                        Ok(())
                    }
                    _ => Err(NetError::Unsupported("snapshots need the native engine".into())),
                }
            }
        }
    };
    (@after cnn $m:ident) => { $m.repack(); };
    (@after mlp $m:ident) => {};
}

snapshot_impl!(GridCnn, cnn, CnnCore::Native);
snapshot_impl!(PolicyMlp, mlp, MlpCore::Native);
snapshot_impl!(QMlp, mlp, MlpCore::Native);
snapshot_impl!(ValueMlp, mlp, MlpCore::Native);
