//! The novice policy pi_r and the proxy Q-function Q^I over both kinds of action space, on the
//! networks of [`crate::nets`]: the paper's CNN for grid observations with discrete actions, MLPs
//! for vector observations with continuous actions. Algorithms see flat `f32` observations and
//! actions only (a discrete action is its index).

use std::path::Path;

use aim_envs::{Action, Observation, Space};

use crate::nets::{self, CnnConfig, GridCnn, MlpConfig, NetError, OptimizerState, PolicyMlp, QMlp};

/// A network's weights and Adam state, as saved in a run's resumable state.
#[derive(Debug, Clone, PartialEq)]
pub struct NetSnapshot {
    pub params: Vec<f32>,
    pub adam_m: Vec<f32>,
    pub adam_v: Vec<f32>,
    pub adam_t: i32,
}

impl NetSnapshot {
    fn from_parts((params, o): (Vec<f32>, OptimizerState)) -> Self {
        Self { params, adam_m: o.m, adam_v: o.v, adam_t: o.t }
    }
    fn optimizer(&self) -> OptimizerState {
        OptimizerState { m: self.adam_m.clone(), v: self.adam_v.clone(), t: self.adam_t }
    }
}

/// What the networks are built for.
#[derive(Debug, Clone, PartialEq)]
pub struct Spaces {
    /// Encoded observation length.
    pub obs_dim: usize,
    /// Grid observations: channels of the image (3 per stacked frame); None for vectors.
    pub grid_channels: Option<usize>,
    /// Discrete: number of actions. Continuous: None.
    pub n_actions: Option<usize>,
    /// Stored action length (1 for discrete).
    pub act_dim: usize,
}

/// Why an environment cannot be learned on.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SpaceError {
    #[error("unsupported combination: observation space {obs}, action space {act} (grid observations need discrete actions, vector observations continuous ones)")]
    Unsupported { obs: String, act: String },
}

impl Spaces {
    pub fn new(obs: &Space, act: &Space) -> Result<Self, SpaceError> {
        let unsupported = || SpaceError::Unsupported { obs: obs.to_string(), act: act.to_string() };
        match (obs, act) {
            (Space::Box { shape, .. }, Space::Discrete { n }) if shape.len() == 3 && shape[0] == nets::GRID && shape[1] == nets::GRID => {
                Ok(Self { obs_dim: obs.flat_dim(), grid_channels: Some(shape[2]), n_actions: Some(*n), act_dim: 1 })
            }
            (Space::Box { shape, .. }, Space::Box { shape: ashape, .. }) if shape.len() == 1 && ashape.len() == 1 => {
                Ok(Self { obs_dim: shape[0], grid_channels: None, n_actions: None, act_dim: ashape[0] })
            }
            _ => Err(unsupported()),
        }
    }

    pub fn discrete(&self) -> bool {
        self.n_actions.is_some()
    }

    /// An action of the environment from its flat form.
    pub fn to_action(&self, a: &[f32]) -> Action {
        if self.discrete() {
            Action::Discrete(a[0] as usize)
        } else {
            Action::Continuous(a.to_vec())
        }
    }

    /// The flat form of an action.
    pub fn from_action(&self, a: &Action) -> Vec<f32> {
        match a {
            Action::Discrete(i) => vec![*i as f32],
            Action::Continuous(v) => v.clone(),
        }
    }
}

/// Encodes an observation for the networks: grid images to `[channels, 7, 7]` floats, vectors
/// as they are.
pub fn encode_obs(obs: &Observation) -> Vec<f32> {
    match obs {
        Observation::Grid(g) => nets::images_to_input(&g.image, g.channels),
        Observation::Vector(v) => v.clone(),
    }
}

/// The paper's MiniGrid CNN with `outputs` outputs, Adam at `lr`, initialised from `seed`.
pub fn cnn(spaces: &Spaces, outputs: usize, lr: f32, seed: u64) -> GridCnn {
    GridCnn::new(&CnnConfig::new(spaces.grid_channels.expect("grid"), outputs).with_lr(lr), seed)
}

/// The novice policy pi_r: deterministic mu_r(s) (argmax of the logits, or the tanh output).
#[derive(Clone)]
pub enum Policy {
    Grid(GridCnn),
    Mlp(PolicyMlp),
}

impl Policy {
    pub fn new(spaces: &Spaces, lr: f32, seed: u64) -> Self {
        match spaces.n_actions {
            Some(n) => Policy::Grid(cnn(spaces, n, lr, seed)),
            None => Policy::Mlp(PolicyMlp::new(&MlpConfig::new(spaces.obs_dim, spaces.act_dim).with_lr(lr), seed)),
        }
    }

    /// mu_r(s) for one encoded observation, flat.
    pub fn act(&self, obs: &[f32]) -> Vec<f32> {
        match self {
            Policy::Grid(net) => vec![net.act(obs) as f32],
            Policy::Mlp(net) => net.act(obs),
        }
    }

    /// mu_r(s) for a batch of encoded observations, flat `[batch, act_dim]`.
    pub fn act_batch(&self, obs: &[f32]) -> Vec<f32> {
        if obs.is_empty() {
            return Vec::new();
        }
        match self {
            Policy::Grid(net) => {
                let n = net.config().n_outputs;
                net.forward(obs).chunks_exact(n).map(|l| nets::Categorical::new(l).argmax() as f32).collect()
            }
            Policy::Mlp(net) => net.forward(obs),
        }
    }

    /// One gradient step of the BC loss on (s, a_h) pairs (paper Eq. 9, label `eq:bcloss`):
    /// MSE for continuous actions, cross-entropy for discrete ones. Returns the loss.
    pub fn bc_step(&mut self, obs: &[f32], expert_actions: &[f32]) -> f32 {
        match self {
            Policy::Grid(net) => {
                let labels: Vec<usize> = expert_actions.iter().map(|&a| a as usize).collect();
                net.bc_step(obs, &labels)
            }
            Policy::Mlp(net) => net.bc_step(obs, expert_actions),
        }
    }

    pub fn snapshot(&self) -> Result<NetSnapshot, NetError> {
        Ok(NetSnapshot::from_parts(match self {
            Policy::Grid(n) => n.snapshot()?,
            Policy::Mlp(n) => n.snapshot()?,
        }))
    }

    pub fn restore(&mut self, s: &NetSnapshot) -> Result<(), NetError> {
        match self {
            Policy::Grid(n) => n.restore(&s.params, &s.optimizer()),
            Policy::Mlp(n) => n.restore(&s.params, &s.optimizer()),
        }
    }

    pub fn save(&self, path: &Path) -> Result<(), NetError> {
        match self {
            Policy::Grid(n) => n.save(path),
            Policy::Mlp(n) => n.save(path),
        }
    }

    pub fn load(&mut self, path: &Path) -> Result<(), NetError> {
        match self {
            Policy::Grid(n) => n.load(path),
            Policy::Mlp(n) => n.load(path),
        }
    }
}

/// A regression label of [`QNet::fit`]: Q(s_row, action) towards `target` with `weight`.
#[derive(Debug, Clone, PartialEq)]
pub struct QLabel {
    pub row: usize,
    pub action: Vec<f32>,
    pub target: f32,
    pub weight: f32,
}

/// A Q-function over (s, a): one output per action on the CNN, concat(s, a) -> 1 on the MLP.
#[derive(Clone)]
pub enum QNet {
    Grid(GridCnn),
    Mlp(QMlp),
}

impl QNet {
    pub fn new(spaces: &Spaces, lr: f32, seed: u64) -> Self {
        match spaces.n_actions {
            Some(n) => QNet::Grid(cnn(spaces, n, lr, seed)),
            None => QNet::Mlp(QMlp::new(&MlpConfig::new(spaces.obs_dim, spaces.act_dim).with_lr(lr), seed)),
        }
    }

    /// As [`QNet::new`] with the MLP's hidden widths `hidden` (the CNN has no widths to set).
    pub fn with_hidden(spaces: &Spaces, lr: f32, seed: u64, hidden: &[usize]) -> Self {
        match spaces.n_actions {
            Some(n) => QNet::Grid(cnn(spaces, n, lr, seed)),
            None => QNet::Mlp(QMlp::new(&MlpConfig::new(spaces.obs_dim, spaces.act_dim).with_hidden(hidden).with_lr(lr), seed)),
        }
    }

    /// Q(s_i, a_i) for a batch.
    pub fn q(&self, obs: &[f32], actions: &[f32]) -> Vec<f32> {
        if obs.is_empty() {
            return Vec::new();
        }
        match self {
            QNet::Grid(net) => {
                let n = net.config().n_outputs;
                net.forward(obs).chunks_exact(n).zip(actions).map(|(row, &a)| row[a as usize]).collect()
            }
            QNet::Mlp(net) => net.forward(obs, actions),
        }
    }

    /// max_a' Q(s', a') for a batch: over all outputs for discrete actions; at the agent's action
    /// a' = mu_r(s') for continuous ones (`spec/algorithms.md`: the paper does not say).
    pub fn max_q(&self, obs: &[f32], policy: &Policy) -> Vec<f32> {
        if obs.is_empty() {
            return Vec::new();
        }
        match self {
            QNet::Grid(net) => {
                let n = net.config().n_outputs;
                net.forward(obs).chunks_exact(n).map(|row| row.iter().copied().fold(f32::NEG_INFINITY, f32::max)).collect()
            }
            QNet::Mlp(net) => net.forward(obs, &policy.act_batch(obs)),
        }
    }

    /// One Adam step on `sum_l w_l (Q(s_{row_l}, a_l) - y_l)^2` over labels on the rows of
    /// `obs`. On the CNN all labels of a row share one forward pass (labels on the same
    /// (row, action) are merged into their weighted mean: the same gradient). Returns the loss.
    pub fn fit(&mut self, obs: &[f32], labels: &[QLabel]) -> f32 {
        match self {
            QNet::Grid(net) => {
                let n = net.config().n_outputs;
                let rows = obs.len() / (net.config().channels * nets::GRID * nets::GRID);
                let mut targets = vec![0.0f32; rows * n];
                let mut weights = vec![0.0f32; rows * n];
                for l in labels {
                    let k = l.row * n + l.action[0] as usize;
                    let w = weights[k] + l.weight;
                    if w > 0.0 {
                        targets[k] = (targets[k] * weights[k] + l.target * l.weight) / w;
                    }
                    weights[k] = w;
                }
                net.masked_regression_step(obs, &targets, &weights)
            }
            QNet::Mlp(net) => {
                let d = net.config().obs_dim;
                let mut o = Vec::with_capacity(labels.len() * d);
                let mut a = Vec::new();
                for l in labels {
                    o.extend_from_slice(&obs[l.row * d..(l.row + 1) * d]);
                    a.extend_from_slice(&l.action);
                }
                let t: Vec<f32> = labels.iter().map(|l| l.target).collect();
                let w: Vec<f32> = labels.iter().map(|l| l.weight).collect();
                net.q_regression_step(&o, &a, &t, &w)
            }
        }
    }

    /// Polyak averaging of a target network towards `online`.
    pub fn soft_update(&mut self, online: &QNet, tau: f32) {
        match (self, online) {
            (QNet::Grid(t), QNet::Grid(o)) => t.soft_update(o, tau),
            (QNet::Mlp(t), QNet::Mlp(o)) => t.soft_update(o, tau),
            _ => unreachable!("a target network has the online network's kind"),
        }
    }

    pub fn snapshot(&self) -> Result<NetSnapshot, NetError> {
        Ok(NetSnapshot::from_parts(match self {
            QNet::Grid(n) => n.snapshot()?,
            QNet::Mlp(n) => n.snapshot()?,
        }))
    }

    pub fn restore(&mut self, s: &NetSnapshot) -> Result<(), NetError> {
        match self {
            QNet::Grid(n) => n.restore(&s.params, &s.optimizer()),
            QNet::Mlp(n) => n.restore(&s.params, &s.optimizer()),
        }
    }

    pub fn save(&self, path: &Path) -> Result<(), NetError> {
        match self {
            QNet::Grid(n) => n.save(path),
            QNet::Mlp(n) => n.save(path),
        }
    }

    pub fn load(&mut self, path: &Path) -> Result<(), NetError> {
        match self {
            QNet::Grid(n) => n.load(path),
            QNet::Mlp(n) => n.load(path),
        }
    }
}
