//! stable-baselines3 policies as experts, read from their zip files with no Python or torch:
//! `--expert sb3:FILE.zip` acts with the mean (Box) or the argmax (Discrete), as SB3's
//! `predict(obs, deterministic=True)`; `sb3-sampled:FILE.zip` samples, as
//! `predict(obs, deterministic=False)` (a Gaussian draw, a categorical draw, or DQN's
//! epsilon-greedy with its last `exploration_rate`), from a generator seeded by the run's seed.
//!
//! # What an SB3 zip holds
//! `data` (JSON: the algorithm's attributes; the spaces and `policy_kwargs` each with readable
//! fields beside a cloudpickle blob, which we never execute) and `policy.pth` (a torch zip of the
//! policy's `state_dict`, read by the `pytorch-reader` crate). The network is rebuilt from the
//! state dict's names and shapes:
//! - actor-critic policies (PPO, A2C): `[pi_]features_extractor` -> `mlp_extractor.shared_net`
//!   (SB3 < 1.8) -> `mlp_extractor.policy_net` (Linear + activation pairs) -> `action_net`
//!   (Gaussian mean with the state-independent `log_std`, or categorical logits);
//! - DQN: `q_net.features_extractor` -> `q_net.q_net` (Linear layers, the activation between
//!   them) = Q values;
//! - features extractors: `FlattenExtractor` (MlpPolicy) and `NatureCNN` (CnnPolicy: convolutions
//!   8/4, 4/2, 3/1, ReLU, then a Linear + ReLU); any other class is refused by name.
//!
//! The activation is `policy_kwargs.activation_fn` (default: tanh for actor-critic policies,
//! ReLU for DQN). Observations are preprocessed as SB3 does: an image space (uint8, 3 axes,
//! bounds 0 and 255) is divided by 255 unless `normalize_images` is false, and a channel-last
//! observation is transposed to the channel-first space the policy was trained on
//! (`VecTransposeImage`). Box actions are clipped to the action space's bounds, as `predict` does.

pub mod export;

use std::io::{Cursor, Read, Write};
use std::path::{Path, PathBuf};

use aim_envs::{Action, Env, Expert, ExpertError, Observation, Space};

use crate::neural_expert::normal;
use crate::nets::{Categorical, SplitMix64, UniformRng};

/// Why an SB3 zip cannot be used as an expert.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Sb3Error {
    #[error("cannot read SB3 policy `{path}`: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error("`{path}` is not a stable-baselines3 policy this reader can use: {why}")]
    Unsupported { path: PathBuf, why: String },
    #[error("SB3 policy `{path}` does not fit `{env}`: {why}")]
    Mismatch { path: PathBuf, env: String, why: String },
}

/// A hidden-layer activation, as `policy_kwargs.activation_fn` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
    Elu,
    LeakyRelu,
    Sigmoid,
    Silu,
}

impl Activation {
    /// From the class's repr (`<class 'torch.nn.modules.activation.ReLU'>`) or its name.
    fn parse(repr: &str) -> Option<Self> {
        let name = class_name(repr);
        Some(match name.rsplit('.').next().unwrap_or(&name) {
            "ReLU" => Activation::Relu,
            "Tanh" => Activation::Tanh,
            "ELU" => Activation::Elu,
            "LeakyReLU" => Activation::LeakyRelu,
            "Sigmoid" => Activation::Sigmoid,
            "SiLU" => Activation::Silu,
            _ => return None,
        })
    }

    fn apply(self, x: &mut [f32]) {
        for v in x {
            *v = match self {
                Activation::Relu => v.max(0.0),
                Activation::Tanh => v.tanh(),
                Activation::Elu => {
                    if *v > 0.0 {
                        *v
                    } else {
                        v.exp_m1()
                    }
                }
                Activation::LeakyRelu => {
                    if *v >= 0.0 {
                        *v
                    } else {
                        0.01 * *v
                    }
                }
                Activation::Sigmoid => 1.0 / (1.0 + (-*v).exp()),
                Activation::Silu => *v / (1.0 + (-*v).exp()),
            };
        }
    }
}

/// `<class 'a.b.C'>` -> `a.b.C` (anything else unchanged).
fn class_name(repr: &str) -> String {
    repr.trim().strip_prefix("<class '").and_then(|s| s.strip_suffix("'>")).unwrap_or(repr.trim()).to_string()
}

/// A fully connected layer, PyTorch's layout (`weight` `[out, in]`).
#[derive(Debug, Clone)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
    n_out: usize,
}

impl Dense {
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        debug_assert_eq!(x.len(), self.n_in);
        (0..self.n_out)
            .map(|o| {
                let row = &self.w[o * self.n_in..(o + 1) * self.n_in];
                let s: f64 = row.iter().zip(x).map(|(&w, &v)| w as f64 * v as f64).sum();
                (s + self.b[o] as f64) as f32
            })
            .collect()
    }
}

/// A 2-D convolution without padding (`weight` `[out, in, k, k]`).
#[derive(Debug, Clone)]
struct Conv {
    w: Vec<f32>,
    b: Vec<f32>,
    c_in: usize,
    c_out: usize,
    k: usize,
    stride: usize,
}

impl Conv {
    /// `x` is `[c_in, h, w]`; returns `[c_out, h', w']` and `(h', w')`.
    fn forward(&self, x: &[f32], h: usize, w: usize) -> (Vec<f32>, usize, usize) {
        let (oh, ow) = ((h - self.k) / self.stride + 1, (w - self.k) / self.stride + 1);
        let mut out = vec![0.0f32; self.c_out * oh * ow];
        for o in 0..self.c_out {
            let wo = &self.w[o * self.c_in * self.k * self.k..(o + 1) * self.c_in * self.k * self.k];
            for i in 0..oh {
                for j in 0..ow {
                    let mut s = self.b[o] as f64;
                    for c in 0..self.c_in {
                        for di in 0..self.k {
                            let xr = &x[(c * h + i * self.stride + di) * w + j * self.stride..][..self.k];
                            let wr = &wo[(c * self.k + di) * self.k..][..self.k];
                            s += xr.iter().zip(wr).map(|(&a, &b)| a as f64 * b as f64).sum::<f64>();
                        }
                    }
                    out[(o * oh + i) * ow + j] = s as f32;
                }
            }
        }
        (out, oh, ow)
    }
}

/// The features extractor.
#[derive(Debug, Clone)]
enum Extractor {
    /// `FlattenExtractor`: the observation as one vector.
    Flatten,
    /// `NatureCNN` over a channel-first image `[c, h, w]`.
    NatureCnn { convs: Vec<Conv>, linear: Dense },
}

/// What the last layer means.
#[derive(Debug, Clone)]
pub enum Head {
    /// A diagonal Gaussian: the layer's output is the mean, `log_std` state-independent; actions
    /// clipped to `[low, high]`.
    Gaussian { log_std: Vec<f32>, low: Vec<f32>, high: Vec<f32> },
    /// Categorical logits.
    Categorical,
    /// DQN's Q values (argmax; sampled: epsilon-greedy with `exploration_rate`).
    QValues { exploration_rate: f64 },
}

/// An SB3 policy's actor, rebuilt from its zip.
#[derive(Debug, Clone)]
pub struct Sb3Policy {
    /// `PPO/A2C` (an actor-critic policy) or `DQN`, as read from the state dict.
    pub kind: &'static str,
    /// The features extractor's class.
    pub extractor_name: &'static str,
    /// The observation space's shape as the policy was trained on it (after SB3's transpose).
    pub obs_shape: Vec<usize>,
    /// Whether observations are divided by 255 (an image space with `normalize_images`).
    pub normalize_images: bool,
    /// The hidden layers' activation.
    pub activation: Activation,
    /// `Some(n)`: Discrete(n) actions; None: a Box of `head`'s bounds.
    pub n_actions: Option<usize>,
    /// The stable-baselines3 version that saved it (`_stable_baselines3_version`).
    pub sb3_version: Option<String>,
    pub head: Head,
    extractor: Extractor,
    /// Hidden layers, each followed by `activation`.
    hidden: Vec<Dense>,
    /// The output layer (mean, logits or Q values).
    out: Dense,
}

/// Numbers of a numpy repr (`[-1. -1.]`, `[[0 0] [0 0]]`, `-1.0`, `inf`); `None` if truncated
/// (`...`) or unreadable.
fn numbers(repr: &str) -> Option<Vec<f64>> {
    if repr.contains("...") {
        return None;
    }
    let cleaned: String = repr.chars().map(|c| if c == '[' || c == ']' || c == ',' || c == '\n' { ' ' } else { c }).collect();
    cleaned.split_whitespace().map(|t| t.parse::<f64>().ok()).collect()
}

/// A space's bounds (`low` or `high`) as numbers, one per element (`None` where unreadable).
fn bounds(space: &serde_json::Value, which: &str, n: usize) -> Option<Vec<f64>> {
    let from = |v: &serde_json::Value| -> Option<Vec<f64>> {
        match v {
            serde_json::Value::String(s) => numbers(s),
            serde_json::Value::Number(x) => x.as_f64().map(|x| vec![x]),
            serde_json::Value::Array(a) => a.iter().map(|x| x.as_f64()).collect(),
            _ => None,
        }
    };
    let full = space.get(which).and_then(from).filter(|v| v.len() == n);
    full.or_else(|| {
        let r = space.get(format!("{which}_repr")).and_then(from)?;
        match r.len() {
            1 => Some(vec![r[0]; n]),
            l if l == n => Some(r),
            _ => None,
        }
    })
}

/// A space's class (`Box`, `Discrete`, ...) from its `:type:`.
fn space_type(space: &serde_json::Value) -> String {
    let t = space.get(":type:").and_then(|t| t.as_str()).map(class_name).unwrap_or_default();
    t.rsplit('.').next().unwrap_or("").to_string()
}

fn space_shape(space: &serde_json::Value) -> Option<Vec<usize>> {
    let s = space.get("_shape").or_else(|| space.get("shape"))?;
    s.as_array()?.iter().map(|d| d.as_u64().map(|d| d as usize)).collect()
}

fn as_usize(v: &serde_json::Value) -> Option<usize> {
    v.as_u64().map(|n| n as usize).or_else(|| v.as_str().and_then(|s| s.trim().parse().ok()))
}

/// The state dict: name -> (shape, f32 values).
type StateDict = std::collections::HashMap<String, (Vec<usize>, Vec<f32>)>;

fn read_state_dict(pth: &[u8], path: &Path) -> Result<StateDict, Sb3Error> {
    let unsupported = |why: String| Sb3Error::Unsupported { path: path.to_path_buf(), why };
    // pytorch-reader reads tensors from a file: `policy.pth` goes to a temporary one.
    let mut tmp = tempfile::NamedTempFile::new().map_err(|error| Sb3Error::Io { path: path.to_path_buf(), error })?;
    tmp.write_all(pth).and_then(|_| tmp.flush()).map_err(|error| Sb3Error::Io { path: path.to_path_buf(), error })?;
    let reader = pytorch_reader::PytorchReader::new(tmp.path()).map_err(|e| unsupported(format!("its `policy.pth` is not a readable torch file ({e})")))?;
    let mut out = StateDict::new();
    for (name, t) in reader.tensors() {
        let bytes = t.read().map_err(|e| unsupported(format!("tensor `{name}` of `policy.pth`: {e}")))?;
        let values: Vec<f32> = match t.dtype() {
            pytorch_reader::DType::F32 => bytes.chunks_exact(4).map(|c| f32::from_ne_bytes([c[0], c[1], c[2], c[3]])).collect(),
            pytorch_reader::DType::F64 => bytes.chunks_exact(8).map(|c| f64::from_ne_bytes(c.try_into().expect("8 bytes")) as f32).collect(),
            // Integer buffers (BatchNorm's counters, ...) play no part in acting.
            _ => continue,
        };
        if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
            return Err(unsupported(format!("tensor `{name}` holds a non-finite value ({}) at index {bad}", values[bad])));
        }
        out.insert(name.clone(), (t.shape().to_vec(), values));
    }
    Ok(out)
}

/// The indices `i` of the `{prefix}.{i}.weight` tensors, in order.
fn layer_indices(sd: &StateDict, prefix: &str) -> Vec<usize> {
    let mut idx: Vec<usize> = sd
        .keys()
        .filter_map(|k| k.strip_prefix(prefix)?.strip_prefix('.')?.strip_suffix(".weight")?.parse().ok())
        .collect();
    idx.sort_unstable();
    idx
}

impl Sb3Policy {
    /// Reads an SB3 zip.
    pub fn load(path: &Path) -> Result<Self, Sb3Error> {
        let bytes = std::fs::read(path).map_err(|error| Sb3Error::Io { path: path.to_path_buf(), error })?;
        Self::from_bytes(&bytes, path)
    }

    /// Reads an SB3 zip's bytes (`path` labels errors).
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, Sb3Error> {
        let unsupported = |why: String| Sb3Error::Unsupported { path: path.to_path_buf(), why };
        let mut zip = zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| unsupported(format!("not a zip file ({e})")))?;
        let mut entry = |name: &str| -> Result<Option<Vec<u8>>, Sb3Error> {
            let mut f = match zip.by_name(name) {
                Ok(f) => f,
                Err(zip::result::ZipError::FileNotFound) => return Ok(None),
                Err(e) => return Err(unsupported(format!("entry `{name}`: {e}"))),
            };
            let mut v = Vec::new();
            f.read_to_end(&mut v).map_err(|e| unsupported(format!("entry `{name}`: {e}")))?;
            Ok(Some(v))
        };
        let data = entry("data")?.ok_or_else(|| unsupported("no `data` entry (an SB3 zip is written by `model.save`)".into()))?;
        let pth = entry("policy.pth")?.ok_or_else(|| unsupported("no `policy.pth` entry (an SB3 zip is written by `model.save`)".into()))?;
        let sb3_version = entry("_stable_baselines3_version")?.map(|v| String::from_utf8_lossy(&v).trim().to_string());
        let data: serde_json::Value = serde_json::from_slice(&data).map_err(|e| unsupported(format!("its `data` is not JSON ({e})")))?;
        let sd = read_state_dict(&pth, path)?;
        Self::build(&data, &sd, sb3_version, path)
    }

    fn build(data: &serde_json::Value, sd: &StateDict, sb3_version: Option<String>, path: &Path) -> Result<Self, Sb3Error> {
        let unsupported = |why: String| Sb3Error::Unsupported { path: path.to_path_buf(), why };
        let kwargs = data.get("policy_kwargs").cloned().unwrap_or(serde_json::Value::Null);
        if data.get("use_sde").and_then(|v| v.as_bool()) == Some(true) {
            return Err(unsupported("it uses gSDE (`use_sde`), which this reader does not implement".into()));
        }
        // Which policy: from the state dict's module names.
        let has = |p: &str| sd.keys().any(|k| k.starts_with(p));
        let (kind, fe_prefix) = if has("q_net.") {
            ("DQN", "q_net.features_extractor.")
        } else if has("action_net.") {
            ("PPO/A2C", if has("pi_features_extractor.") { "pi_features_extractor." } else { "features_extractor." })
        } else if has("actor.") || has("critic.") {
            return Err(unsupported("an off-policy actor (SAC, TD3, DDPG): this reader takes PPO and A2C (ActorCriticPolicy) and DQN policies".into()));
        } else {
            return Err(unsupported("its state dict has neither `action_net` (PPO, A2C) nor `q_net` (DQN)".into()));
        };
        // The features extractor.
        let named_fe = kwargs.get("features_extractor_class").and_then(|v| v.as_str()).map(class_name);
        let fe_keys: Vec<&String> = sd.keys().filter(|k| k.starts_with(fe_prefix)).collect();
        let nature = fe_keys.iter().any(|k| k.starts_with(&format!("{fe_prefix}cnn.")));
        match named_fe.as_deref().map(|n| n.rsplit('.').next().unwrap_or(n)) {
            None | Some("FlattenExtractor") | Some("NatureCNN") => {}
            Some(_) => {
                return Err(unsupported(format!(
                    "its features extractor `{}` is a custom class; this reader understands `FlattenExtractor` (MlpPolicy) and `NatureCNN` (CnnPolicy)",
                    named_fe.unwrap_or_default()
                )))
            }
        }
        let expected_fe = ["cnn.0.weight", "cnn.0.bias", "cnn.2.weight", "cnn.2.bias", "cnn.4.weight", "cnn.4.bias", "linear.0.weight", "linear.0.bias"];
        if (!fe_keys.is_empty() && !nature) || (nature && fe_keys.len() != expected_fe.len()) || (nature && !expected_fe.iter().all(|k| sd.contains_key(&format!("{fe_prefix}{k}")))) {
            return Err(unsupported(format!(
                "its features extractor (`{}`, tensors {}) is neither `FlattenExtractor` nor `NatureCNN`",
                named_fe.unwrap_or_else(|| "unnamed".into()),
                fe_keys.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(", ")
            )));
        }
        let activation = match kwargs.get("activation_fn").and_then(|v| v.as_str()) {
            None if kind == "DQN" => Activation::Relu,
            None => Activation::Tanh,
            Some(a) => Activation::parse(a).ok_or_else(|| unsupported(format!("activation `{}` is not one of ReLU, Tanh, ELU, LeakyReLU, Sigmoid, SiLU", class_name(a))))?,
        };
        let normalize = kwargs.get("normalize_images").and_then(|v| v.as_bool()).unwrap_or(true);

        // The observation space.
        let obs_space = data.get("observation_space").ok_or_else(|| unsupported("`data` has no `observation_space`".into()))?;
        match space_type(obs_space).as_str() {
            "Box" => {}
            t => return Err(unsupported(format!("observation space `{t}`: this reader takes Box observations (not Dict, Discrete, ...)"))),
        }
        let obs_shape = space_shape(obs_space).ok_or_else(|| unsupported("the observation space has no readable shape".into()))?;
        let obs_len: usize = obs_shape.iter().product();
        let dtype = obs_space.get("dtype").and_then(|v| v.as_str()).unwrap_or("float32");
        // SB3's `is_image_space`: uint8, three axes, every bound 0 and 255. Past 1,000 elements
        // numpy's repr shows only each axis's first and last three (`...`): then those must be.
        let all = |which: &str, want: f64| match bounds(obs_space, which, obs_len) {
            Some(v) => v.iter().all(|&x| x == want),
            None => obs_space.get(which).and_then(|v| v.as_str()).and_then(|r| numbers(&r.replace("...", " "))).is_some_and(|v| !v.is_empty() && v.iter().all(|&x| x == want)),
        };
        let is_image = obs_shape.len() == 3 && dtype == "uint8" && all("low", 0.0) && all("high", 255.0);

        // The action space.
        let act_space = data.get("action_space").ok_or_else(|| unsupported("`data` has no `action_space`".into()))?;
        let n_actions = match space_type(act_space).as_str() {
            "Discrete" => Some(act_space.get("n").and_then(as_usize).ok_or_else(|| unsupported("the Discrete action space has no readable `n`".into()))?),
            "Box" => None,
            t => return Err(unsupported(format!("action space `{t}`: this reader takes Box and Discrete actions"))),
        };

        let tensor = |name: &str, shape: &[usize]| -> Result<Vec<f32>, Sb3Error> {
            let (s, v) = sd.get(name).ok_or_else(|| unsupported(format!("tensor `{name}` is missing from `policy.pth`")))?;
            if s != shape {
                return Err(unsupported(format!("tensor `{name}` is {s:?}, expected {shape:?}")));
            }
            Ok(v.clone())
        };
        let dense = |name: &str, n_in: usize| -> Result<Dense, Sb3Error> {
            let (s, _) = sd.get(&format!("{name}.weight")).ok_or_else(|| unsupported(format!("tensor `{name}.weight` is missing from `policy.pth`")))?;
            if s.len() != 2 || s[1] != n_in {
                return Err(unsupported(format!("tensor `{name}.weight` is {s:?}, expected [_, {n_in}] (it follows a layer of {n_in})")));
            }
            let n_out = s[0];
            Ok(Dense { w: tensor(&format!("{name}.weight"), &[n_out, n_in])?, b: tensor(&format!("{name}.bias"), &[n_out])?, n_in, n_out })
        };

        // Features extractor -> features.
        let (extractor, mut width) = if nature {
            if obs_shape.len() != 3 {
                return Err(unsupported(format!("NatureCNN needs an image observation, the space is {obs_shape:?}")));
            }
            let (mut c, mut h, mut w) = (obs_shape[0], obs_shape[1], obs_shape[2]);
            let mut convs = Vec::new();
            for (i, (k, stride)) in [(8usize, 4usize), (4, 2), (3, 1)].into_iter().enumerate() {
                let name = format!("{fe_prefix}cnn.{}", 2 * i);
                let (s, _) = &sd[&format!("{name}.weight")];
                if s.len() != 4 || s[1] != c || s[2] != k || s[3] != k {
                    return Err(unsupported(format!("tensor `{name}.weight` is {s:?}, NatureCNN expects [_, {c}, {k}, {k}]")));
                }
                if h < k || w < k {
                    return Err(unsupported(format!("NatureCNN layer {i} needs at least {k}x{k} inputs, it gets {h}x{w}")));
                }
                let c_out = s[0];
                convs.push(Conv { w: tensor(&format!("{name}.weight"), &[c_out, c, k, k])?, b: tensor(&format!("{name}.bias"), &[c_out])?, c_in: c, c_out, k, stride });
                (c, h, w) = (c_out, (h - k) / stride + 1, (w - k) / stride + 1);
            }
            let linear = dense(&format!("{fe_prefix}linear.0"), c * h * w)?;
            let width = linear.n_out;
            (Extractor::NatureCnn { convs, linear }, width)
        } else {
            (Extractor::Flatten, obs_len)
        };

        // Hidden layers and the output layer.
        let mut hidden = Vec::new();
        let out = if kind == "DQN" {
            let idx = layer_indices(sd, "q_net.q_net");
            let (last, rest) = idx.split_last().ok_or_else(|| unsupported("`q_net.q_net` has no layer".into()))?;
            for i in rest {
                let l = dense(&format!("q_net.q_net.{i}"), width)?;
                width = l.n_out;
                hidden.push(l);
            }
            dense(&format!("q_net.q_net.{last}"), width)?
        } else {
            for prefix in ["mlp_extractor.shared_net", "mlp_extractor.policy_net"] {
                for i in layer_indices(sd, prefix) {
                    let l = dense(&format!("{prefix}.{i}"), width)?;
                    width = l.n_out;
                    hidden.push(l);
                }
            }
            dense("action_net", width)?
        };

        let head = match (kind, n_actions) {
            ("DQN", Some(n)) => {
                if out.n_out != n {
                    return Err(unsupported(format!("the Q network has {} outputs for Discrete({n})", out.n_out)));
                }
                Head::QValues { exploration_rate: data.get("exploration_rate").and_then(|v| v.as_f64()).unwrap_or(0.0) }
            }
            ("DQN", None) => return Err(unsupported("a DQN policy with a Box action space".into())),
            (_, Some(n)) => {
                if out.n_out != n {
                    return Err(unsupported(format!("`action_net` has {} outputs for Discrete({n})", out.n_out)));
                }
                Head::Categorical
            }
            (_, None) => {
                let shape = space_shape(act_space).ok_or_else(|| unsupported("the Box action space has no readable shape".into()))?;
                let d: usize = shape.iter().product();
                if out.n_out != d {
                    return Err(unsupported(format!("`action_net` has {} outputs for a Box of {shape:?}", out.n_out)));
                }
                if data.get("policy_kwargs").and_then(|k| k.get("squash_output")).and_then(|v| v.as_bool()) == Some(true) {
                    return Err(unsupported("`squash_output` (tanh-squashed actions) is not implemented".into()));
                }
                let low = bounds(act_space, "low", d).ok_or_else(|| unsupported("the Box action space's `low` is unreadable".into()))?;
                let high = bounds(act_space, "high", d).ok_or_else(|| unsupported("the Box action space's `high` is unreadable".into()))?;
                Head::Gaussian { log_std: tensor("log_std", &[d])?, low: low.iter().map(|&v| v as f32).collect(), high: high.iter().map(|&v| v as f32).collect() }
            }
        };
        Ok(Self {
            kind,
            extractor_name: if nature { "NatureCNN" } else { "FlattenExtractor" },
            obs_shape,
            normalize_images: is_image && normalize,
            activation,
            n_actions,
            sb3_version,
            head,
            extractor,
            hidden,
            out,
        })
    }

    /// The last layer's output for one preprocessed observation (flat, in the policy's
    /// `obs_shape` order): the Gaussian mean (unclipped), the logits or the Q values.
    pub fn forward(&self, obs: &[f32]) -> Vec<f32> {
        let mut x = match &self.extractor {
            Extractor::Flatten => obs.to_vec(),
            Extractor::NatureCnn { convs, linear } => {
                let (mut x, mut h, mut w) = (obs.to_vec(), self.obs_shape[1], self.obs_shape[2]);
                for c in convs {
                    (x, h, w) = c.forward(&x, h, w);
                    Activation::Relu.apply(&mut x);
                }
                let mut y = linear.forward(&x);
                Activation::Relu.apply(&mut y);
                y
            }
        };
        for l in &self.hidden {
            x = l.forward(&x);
            self.activation.apply(&mut x);
        }
        self.out.forward(&x)
    }

    /// SB3's `predict`: deterministic where `rng` is None, sampled otherwise. Box actions come
    /// clipped to the action space; discrete ones as one float (the index).
    pub fn act(&self, obs: &[f32], mut rng: Option<&mut SplitMix64>) -> Vec<f32> {
        let y = self.forward(obs);
        match &self.head {
            Head::Gaussian { log_std, low, high } => y
                .iter()
                .zip(log_std)
                .zip(low.iter().zip(high))
                .map(|((&m, &ls), (&lo, &hi))| match rng.as_deref_mut() {
                    None => m.clamp(lo, hi),
                    Some(r) => (m + ls.exp() * normal(r)).clamp(lo, hi),
                })
                .collect(),
            Head::Categorical => {
                let c = Categorical::new(&y);
                vec![match rng {
                    None => c.argmax(),
                    Some(r) => c.sample(r),
                } as f32]
            }
            Head::QValues { exploration_rate } => {
                let greedy = Categorical::new(&y).argmax();
                // DQN.predict: a uniform action with probability `exploration_rate`.
                vec![match rng {
                    Some(r) => {
                        if r.next_f64() < *exploration_rate {
                            (r.next_u64() % y.len() as u64) as usize
                        } else {
                            greedy
                        }
                    }
                    None => greedy,
                } as f32]
            }
        }
    }
}

/// How an environment's observation becomes the policy's input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Layout {
    /// Already in the policy's order.
    AsIs,
    /// A channel-last image `[a, b, c]` to the policy's channel-first `[c, a, b]`.
    ChannelFirst { a: usize, b: usize, c: usize },
}

impl Sb3Policy {
    /// How observations of `space` map onto the policy's input, or why they cannot.
    fn layout(&self, space: &Space) -> Result<Layout, String> {
        match space {
            Space::Box { shape, .. } => self.layout_of(shape),
            Space::Discrete { n } => Err(format!("the environment's observations are Discrete({n})")),
        }
    }

    /// [`Self::layout`] for observations of `shape`.
    fn layout_of(&self, shape: &[usize]) -> Result<Layout, String> {
        if shape == self.obs_shape || (shape.iter().product::<usize>() == self.obs_shape.iter().product::<usize>() && shape.len() == 1 && self.obs_shape.len() == 1) {
            return Ok(Layout::AsIs);
        }
        if let ([a, b, c], [pc, pa, pb]) = (shape, self.obs_shape.as_slice()) {
            if (a, b, c) == (pa, pb, pc) {
                return Ok(Layout::ChannelFirst { a: *a, b: *b, c: *c });
            }
        }
        Err(format!("the policy reads observations of shape {:?}, the environment gives {shape:?}", self.obs_shape))
    }

    /// Checks that the policy reads `env`'s observations and acts in its action space.
    pub fn check_env(&self, env: &dyn Env, path: &Path) -> Result<(), Sb3Error> {
        let bad = |why: String| Sb3Error::Mismatch { path: path.to_path_buf(), env: env.id().to_string(), why };
        self.layout(&env.observation_space()).map_err(bad)?;
        match (env.action_space(), self.n_actions, &self.head) {
            (Space::Discrete { n }, Some(m), _) if n == m => Ok(()),
            (Space::Box { shape, low, high, .. }, None, Head::Gaussian { low: pl, high: ph, .. }) if shape.iter().product::<usize>() == pl.len() => {
                if pl.iter().all(|&v| v == low) && ph.iter().all(|&v| v == high) {
                    Ok(())
                } else {
                    Err(bad(format!("the policy's actions lie in [{pl:?}, {ph:?}], the environment's in [{low}, {high}]")))
                }
            }
            (space, n, head) => Err(bad(format!(
                "the policy acts in {}, the environment's action space is {space}",
                match (n, head) {
                    (Some(n), _) => format!("Discrete({n})"),
                    (None, Head::Gaussian { low, .. }) => format!("a Box of {}", low.len()),
                    _ => "?".into(),
                }
            ))),
        }
    }

    /// The policy's input for one observation of an environment it fits ([`Self::check_env`]).
    pub fn input(&self, obs: &Observation) -> Vec<f32> {
        let raw: Vec<f32> = match obs {
            Observation::Grid(g) => g.image.iter().map(|&v| v as f32).collect(),
            Observation::Vector(v) => v.clone(),
        };
        let shape = match obs {
            Observation::Grid(g) => vec![g.width, g.height, g.channels],
            Observation::Vector(v) => vec![v.len()],
        };
        let x = match self.layout_of(&shape).unwrap_or(Layout::AsIs) {
            Layout::AsIs => raw,
            Layout::ChannelFirst { a, b, c } => {
                let mut t = vec![0.0f32; raw.len()];
                for i in 0..a {
                    for j in 0..b {
                        for k in 0..c {
                            t[(k * a + i) * b + j] = raw[(i * b + j) * c + k];
                        }
                    }
                }
                t
            }
        };
        // SB3 divides in float32: `obs.float() / 255.0`.
        if self.normalize_images {
            x.into_iter().map(|v| v / 255.0).collect()
        } else {
            x
        }
    }
}

/// `sb3:PATH` or `sb3-sampled:PATH` -> (PATH, sampled).
pub fn parse_name(name: &str) -> Option<(&str, bool)> {
    name.strip_prefix("sb3-sampled:").map(|p| (p, true)).or_else(|| name.strip_prefix("sb3:").map(|p| (p, false)))
}

/// An [`Sb3Policy`] as an [`Expert`].
pub struct Sb3Expert {
    name: String,
    policy: Sb3Policy,
    rng: Option<SplitMix64>,
}

impl Sb3Expert {
    /// The expert `name` (`sb3:PATH` / `sb3-sampled:PATH`) for `env`; `seed` seeds the sampling.
    pub fn new(env: &dyn Env, name: &str, seed: u64) -> Result<Self, Sb3Error> {
        let (path, sampled) = parse_name(name).ok_or_else(|| Sb3Error::Unsupported { path: name.into(), why: "expected `sb3:FILE.zip` or `sb3-sampled:FILE.zip`".into() })?;
        let path = Path::new(path);
        let policy = Sb3Policy::load(path)?;
        policy.check_env(env, path)?;
        Ok(Self { name: name.to_string(), policy, rng: sampled.then(|| SplitMix64::new(seed ^ 0x5B3_5A3)) })
    }

    pub fn policy(&self) -> &Sb3Policy {
        &self.policy
    }
}

impl Expert for Sb3Expert {
    fn name(&self) -> &str {
        &self.name
    }

    fn act(&mut self, _env: &dyn Env, obs: &Observation) -> Result<Action, ExpertError> {
        let a = self.policy.act(&self.policy.input(obs), self.rng.as_mut());
        Ok(match self.policy.n_actions {
            Some(_) => Action::Discrete(a[0] as usize),
            None => Action::Continuous(a),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numpy_reprs() {
        assert_eq!(numbers("[-1. -1.]"), Some(vec![-1.0, -1.0]));
        assert_eq!(numbers("[-2.  0.]"), Some(vec![-2.0, 0.0]));
        assert_eq!(numbers("-inf"), Some(vec![f64::NEG_INFINITY]));
        assert_eq!(numbers("[[0 0]\n [0 255]]"), Some(vec![0.0, 0.0, 0.0, 255.0]));
        assert_eq!(numbers("[0 0 ... 0 0]"), None);
        assert_eq!(class_name("<class 'torch.nn.modules.activation.ReLU'>"), "torch.nn.modules.activation.ReLU");
        assert_eq!(Activation::parse("<class 'torch.nn.modules.activation.Tanh'>"), Some(Activation::Tanh));
        assert_eq!(Activation::parse("<class 'torch.nn.modules.activation.Mish'>"), None);
        assert_eq!(parse_name("sb3:a/b.zip"), Some(("a/b.zip", false)));
        assert_eq!(parse_name("sb3-sampled:b.zip"), Some(("b.zip", true)));
        assert_eq!(parse_name("b.zip"), None);
    }

    #[test]
    fn conv_by_hand() {
        // One 2x2 kernel of ones, stride 1, over a 3x3 ramp.
        let c = Conv { w: vec![1.0; 4], b: vec![0.5], c_in: 1, c_out: 1, k: 2, stride: 1 };
        let (y, h, w) = c.forward(&[0., 1., 2., 3., 4., 5., 6., 7., 8.], 3, 3);
        assert_eq!((h, w), (2, 2));
        assert_eq!(y, vec![8.5, 12.5, 20.5, 24.5]);
    }
}
