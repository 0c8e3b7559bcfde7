//! Our MLP experts as stable-baselines3 zips (`aim expert export --sb3 FILE.zip`), so that tools
//! which load SB3 (`PPO.load(FILE)`, the rl-zoo, the AIM authors' code) can use them.
//!
//! What SB3 2.x's `PPO.load` needs, written by hand: `data` (JSON; the spaces, the policy class
//! and `policy_kwargs` each as a small standard pickle in `:serialized:`, beside readable
//! fields), `policy.pth` (a torch zip: `data.pkl` an `OrderedDict` of tensors rebuilt by
//! `torch._utils._rebuild_tensor_v2` from raw little-endian storages), `policy.optimizer.pth`
//! (Adam's state dict with no moments: SB3 loads both files exactly), `pytorch_variables.pth`,
//! and the version entries. The policy is an `ActorCriticPolicy` (`MlpPolicy`) with
//! `net_arch = dict(pi=hidden, vf=[])` and the expert's activation; the expert file holds no
//! critic, so `value_net` is zero. Only a linear Gaussian mean and an unnormalised observation can
//! be written: SB3's `MlpPolicy` has no tanh on its mean and no observation normalisation inside.

use std::io::Write;

use aim_envs::Space;

use crate::neural_expert::{Actor, NeuralPolicy};
use crate::nets::{Activation, PolicyOutput};

/// Why an expert cannot be written as an SB3 zip.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    #[error("this expert cannot be written as a stable-baselines3 MlpPolicy: {0}")]
    Inexpressible(String),
    #[error("writing the zip: {0}")]
    Zip(String),
}

/// A minimal pickle writer (protocol 2): the values `torch.load(weights_only=True)` and
/// `cloudpickle.loads` take.
#[derive(Debug, Clone)]
enum Pk {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Tuple(Vec<Pk>),
    List(Vec<Pk>),
    Dict(Vec<(Pk, Pk)>),
    /// A module-level name (`GLOBAL module\nname\n`).
    Global(&'static str, &'static str),
    /// `callable(*args)` (`REDUCE`).
    Call(Box<Pk>, Vec<Pk>),
    /// A persistent id tuple (`BINPERSID`: torch's storages).
    Persistent(Vec<Pk>),
}

fn s(v: &str) -> Pk {
    Pk::Str(v.to_string())
}

impl Pk {
    fn write(&self, out: &mut Vec<u8>) {
        match self {
            Pk::None => out.push(b'N'),
            Pk::Bool(b) => out.push(if *b { 0x88 } else { 0x89 }),
            Pk::Int(i) => {
                if let Ok(v) = i32::try_from(*i) {
                    out.push(b'J');
                    out.extend(v.to_le_bytes());
                } else {
                    // LONG1: little-endian two's complement.
                    out.extend([0x8a, 8]);
                    out.extend(i.to_le_bytes());
                }
            }
            Pk::Float(f) => {
                out.push(b'G');
                out.extend(f.to_be_bytes());
            }
            Pk::Str(v) => {
                out.push(b'X');
                out.extend((v.len() as u32).to_le_bytes());
                out.extend(v.as_bytes());
            }
            Pk::Tuple(items) => {
                out.push(b'(');
                items.iter().for_each(|x| x.write(out));
                out.push(b't');
            }
            Pk::List(items) => {
                out.push(b']');
                if !items.is_empty() {
                    out.push(b'(');
                    items.iter().for_each(|x| x.write(out));
                    out.push(b'e');
                }
            }
            Pk::Dict(items) => {
                out.push(b'}');
                if !items.is_empty() {
                    out.push(b'(');
                    for (k, v) in items {
                        k.write(out);
                        v.write(out);
                    }
                    out.push(b'u');
                }
            }
            Pk::Global(m, n) => {
                out.push(b'c');
                out.extend(m.as_bytes());
                out.push(b'\n');
                out.extend(n.as_bytes());
                out.push(b'\n');
            }
            Pk::Call(f, args) => {
                f.write(out);
                Pk::Tuple(args.clone()).write(out);
                out.push(b'R');
            }
            Pk::Persistent(items) => {
                Pk::Tuple(items.clone()).write(out);
                out.push(b'Q');
            }
        }
    }

    /// The whole pickle: `PROTO 2`, the value, `STOP`.
    fn dumps(&self) -> Vec<u8> {
        let mut out = vec![0x80, 2];
        self.write(&mut out);
        out.push(b'.');
        out
    }
}

fn ordered_dict(items: Vec<(Pk, Pk)>) -> Pk {
    // OrderedDict([(k, v), ...]).
    Pk::Call(Box::new(Pk::Global("collections", "OrderedDict")), vec![Pk::List(items.into_iter().map(|(k, v)| Pk::Tuple(vec![k, v])).collect())])
}

/// A torch file (`torch.save`'s zip) of named f32 tensors.
fn torch_file(prefix: &str, root: impl FnOnce(&mut dyn FnMut(&[usize], &[f32]) -> Pk) -> Pk) -> Result<Vec<u8>, ExportError> {
    let mut storages: Vec<Vec<u8>> = Vec::new();
    let mut tensor = |shape: &[usize], values: &[f32]| -> Pk {
        let key = storages.len().to_string();
        storages.push(values.iter().flat_map(|v| v.to_le_bytes()).collect());
        let mut stride = vec![1i64; shape.len()];
        for i in (0..shape.len().saturating_sub(1)).rev() {
            stride[i] = stride[i + 1] * shape[i + 1] as i64;
        }
        Pk::Call(
            Box::new(Pk::Global("torch._utils", "_rebuild_tensor_v2")),
            vec![
                Pk::Persistent(vec![s("storage"), Pk::Global("torch", "FloatStorage"), s(&key), s("cpu"), Pk::Int(values.len() as i64)]),
                Pk::Int(0),
                Pk::Tuple(shape.iter().map(|&d| Pk::Int(d as i64)).collect()),
                Pk::Tuple(stride.into_iter().map(Pk::Int).collect()),
                Pk::Bool(false),
                ordered_dict(Vec::new()),
            ],
        )
    };
    let pkl = root(&mut tensor).dumps();
    let mut entries: Vec<(String, Vec<u8>)> = vec![(format!("{prefix}/data.pkl"), pkl), (format!("{prefix}/byteorder"), b"little".to_vec())];
    for (i, st) in storages.into_iter().enumerate() {
        entries.push((format!("{prefix}/data/{i}"), st));
    }
    entries.push((format!("{prefix}/version"), b"3\n".to_vec()));
    zip_bytes(&entries, zip::CompressionMethod::Stored)
}

fn zip_bytes(entries: &[(String, Vec<u8>)], method: zip::CompressionMethod) -> Result<Vec<u8>, ExportError> {
    let err = |e: &dyn std::fmt::Display| ExportError::Zip(e.to_string());
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    // torch reads its records from 64-byte aligned offsets when it maps them; align as it writes.
    let opts = zip::write::SimpleFileOptions::default().compression_method(method).with_alignment(64);
    for (name, bytes) in entries {
        w.start_file(name.as_str(), opts).map_err(|e| err(&e))?;
        w.write_all(bytes).map_err(|e| err(&e))?;
    }
    Ok(w.finish().map_err(|e| err(&e))?.into_inner())
}

/// A gymnasium space's `data` entry: a pickle calling its constructor, and readable fields.
fn space_entry(space: &Space) -> serde_json::Value {
    use base64::Engine as _;
    let b64 = |p: &Pk| base64::engine::general_purpose::STANDARD.encode(p.dumps());
    match space {
        Space::Box { shape, low, high, .. } => {
            let shape_pk = Pk::Tuple(shape.iter().map(|&d| Pk::Int(d as i64)).collect());
            let call = Pk::Call(Box::new(Pk::Global("gymnasium.spaces.box", "Box")), vec![Pk::Float(*low as f64), Pk::Float(*high as f64), shape_pk, s("float32")]);
            serde_json::json!({
                ":type:": "<class 'gymnasium.spaces.box.Box'>",
                ":serialized:": b64(&call),
                "dtype": "float32",
                "_shape": shape,
                "low_repr": format!("{low:?}"),
                "high_repr": format!("{high:?}"),
            })
        }
        Space::Discrete { n } => {
            let call = Pk::Call(Box::new(Pk::Global("gymnasium.spaces.discrete", "Discrete")), vec![Pk::Int(*n as i64)]);
            serde_json::json!({":type:": "<class 'gymnasium.spaces.discrete.Discrete'>", ":serialized:": b64(&call), "n": n, "_shape": []})
        }
    }
}

/// The SB3 zip of `policy`, an MLP expert acting in `obs_space` -> `act_space`; `version` is
/// written as the saving stable-baselines3 version.
pub fn to_sb3_zip(policy: &NeuralPolicy, obs_space: &Space, act_space: &Space) -> Result<Vec<u8>, ExportError> {
    use base64::Engine as _;
    let no = |why: &str| ExportError::Inexpressible(why.to_string());
    let (net, log_std) = match &policy.actor {
        Actor::Gaussian { net, log_std } => (net, log_std),
        Actor::Categorical(_) => return Err(no("it is the MiniGrid CNN (only MLP experts with continuous actions are written)")),
    };
    let cfg = net.config();
    if cfg.output != PolicyOutput::Linear {
        return Err(no("its mean has a tanh output; SB3's MlpPolicy has a linear mean (train with `--recipe aim-authors`, or another linear-mean expert)"));
    }
    if policy.norm.is_some() {
        return Err(no("it normalises its observations; SB3's MlpPolicy has no normalisation inside (VecNormalize is a separate file)"));
    }
    let (activation_module, activation_name) = match cfg.activation {
        Activation::Relu => ("torch.nn.modules.activation", "ReLU"),
        Activation::Tanh => ("torch.nn.modules.activation", "Tanh"),
    };
    let act_dim = log_std.len();
    let params = net.params();
    let n_layers = params.specs.len() / 2;
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
    for l in 0..n_layers {
        let name = if l + 1 < n_layers { format!("mlp_extractor.policy_net.{}", 2 * l) } else { "action_net".to_string() };
        for part in ["weight", "bias"] {
            let spec = params.specs.iter().find(|p| p.name == format!("l{l}.{part}")).ok_or_else(|| no("its MLP tensors are not named `l{i}.weight` / `l{i}.bias`"))?;
            tensors.push((format!("{name}.{part}"), spec.shape.clone(), params.data[spec.offset..spec.offset + spec.len()].to_vec()));
        }
    }
    tensors.push(("log_std".into(), vec![act_dim], log_std.clone()));
    // No critic in an expert file: a zero value head on the features (`vf=[]`).
    tensors.push(("value_net.weight".into(), vec![1, cfg.obs_dim], vec![0.0; cfg.obs_dim]));
    tensors.push(("value_net.bias".into(), vec![1], vec![0.0]));
    let n_params = tensors.len();
    let policy_pth = torch_file("policy", |t| ordered_dict(tensors.iter().map(|(n, shape, v)| (s(n), t(shape, v))).collect()))?;
    let adam_group = Pk::Dict(vec![
        (s("lr"), Pk::Float(3e-4)),
        (s("betas"), Pk::Tuple(vec![Pk::Float(0.9), Pk::Float(0.999)])),
        (s("eps"), Pk::Float(1e-5)),
        (s("weight_decay"), Pk::Int(0)),
        (s("amsgrad"), Pk::Bool(false)),
        (s("maximize"), Pk::Bool(false)),
        (s("foreach"), Pk::None),
        (s("capturable"), Pk::Bool(false)),
        (s("differentiable"), Pk::Bool(false)),
        (s("fused"), Pk::None),
        (s("params"), Pk::List((0..n_params as i64).map(Pk::Int).collect())),
    ]);
    let optimizer_pth = torch_file("policy.optimizer", |_| Pk::Dict(vec![(s("state"), Pk::Dict(Vec::new())), (s("param_groups"), Pk::List(vec![adam_group]))]))?;
    let variables_pth = torch_file("pytorch_variables", |_| Pk::Dict(Vec::new()))?;

    let b64 = |p: &Pk| base64::engine::general_purpose::STANDARD.encode(p.dumps());
    let net_arch = serde_json::json!({"pi": cfg.hidden, "vf": []});
    let kwargs_pk = Pk::Dict(vec![
        (s("net_arch"), Pk::Dict(vec![(s("pi"), Pk::List(cfg.hidden.iter().map(|&h| Pk::Int(h as i64)).collect())), (s("vf"), Pk::List(Vec::new()))])),
        (s("activation_fn"), Pk::Global(activation_module, activation_name)),
    ]);
    let meta = &policy.meta;
    let data = serde_json::json!({
        "policy_class": {
            ":type:": "<class 'abc.ABCMeta'>",
            ":serialized:": b64(&Pk::Global("stable_baselines3.common.policies", "ActorCriticPolicy")),
            "__module__": "stable_baselines3.common.policies",
        },
        "verbose": 0,
        "policy_kwargs": {
            ":type:": "<class 'dict'>",
            ":serialized:": b64(&kwargs_pk),
            "net_arch": net_arch,
            "activation_fn": format!("<class '{activation_module}.{activation_name}'>"),
        },
        "observation_space": space_entry(obs_space),
        "action_space": space_entry(act_space),
        "n_envs": 1,
        "n_steps": 2048,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "ent_coef": 0.0,
        "vf_coef": 0.5,
        "max_grad_norm": 0.5,
        "rollout_buffer_class": null,
        "rollout_buffer_kwargs": {},
        "batch_size": 64,
        "n_epochs": 10,
        "clip_range": 0.2,
        "clip_range_vf": null,
        "normalize_advantage": true,
        "target_kl": null,
        "aim_expert": {"env": meta.env, "algo": meta.algo, "steps": meta.steps, "seed": meta.seed, "command": meta.command},
    });
    // The algorithm's other attributes (split from the above: `json!`'s recursion limit).
    let rest = serde_json::json!({
        "num_timesteps": meta.steps,
        "_total_timesteps": meta.steps,
        "_num_timesteps_at_start": 0,
        "seed": meta.seed,
        "action_noise": null,
        "learning_rate": 3e-4,
        "tensorboard_log": null,
        "_last_obs": null,
        "_last_episode_starts": null,
        "_last_original_obs": null,
        "_episode_num": 0,
        "use_sde": false,
        "sde_sample_freq": -1,
        "_current_progress_remaining": 0.0,
        "_stats_window_size": 100,
        "ep_info_buffer": null,
        "ep_success_buffer": null,
        "_n_updates": 0,
    });
    let mut data = data;
    if let (Some(d), serde_json::Value::Object(r)) = (data.as_object_mut(), rest) {
        d.extend(r);
    }
    let system_info = format!("- OS: written by aim {}\n- Python: none (written natively)\n- Stable-Baselines3: 2.3.0\n- PyTorch: none\n- GPU Enabled: False\n- Numpy: none\n- Cloudpickle: none\n- Gymnasium: 1.0.0\n", env!("CARGO_PKG_VERSION"));
    zip_bytes(
        &[
            ("data".into(), serde_json::to_vec_pretty(&data).expect("JSON")),
            ("pytorch_variables.pth".into(), variables_pth),
            ("policy.pth".into(), policy_pth),
            ("policy.optimizer.pth".into(), optimizer_pth),
            ("_stable_baselines3_version".into(), b"2.3.0".to_vec()),
            ("system_info.txt".into(), system_info.into_bytes()),
        ],
        zip::CompressionMethod::Deflated,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::neural_expert::{ExpertMeta, FORMAT};
    use crate::nets::{MlpConfig, PolicyMlp, SplitMix64, UniformRng};
    use aim_envs::registry::ActionSet;

    fn expert(activation: Activation, output: PolicyOutput, obs_dim: usize) -> NeuralPolicy {
        let cfg = MlpConfig::new(obs_dim, 2).with_hidden(&[16, 8]).with_activation(activation).with_output(output);
        let mut net = PolicyMlp::new(&cfg, 7);
        let mut p = net.params();
        p.data.iter_mut().for_each(|v| *v *= 3.0);
        net.set_params(p);
        let meta = ExpertMeta {
            format: FORMAT.into(),
            env: "MetaDrive-Safe-v0".into(),
            obs_dim,
            act_dim: Some(2),
            n_actions: None,
            hidden: vec![16, 8],
            activation,
            mean_output: output,
            channels: None,
            actions: ActionSet::Full,
            algo: "ppo".into(),
            steps: 10,
            seed: 1,
            command: "test".into(),
            figures: serde_json::Value::Null,
        };
        NeuralPolicy { meta, actor: Actor::Gaussian { net, log_std: vec![-0.5, 0.25] }, norm: None }
    }

    #[test]
    fn an_exported_expert_reads_back_acting_the_same() {
        let obs_space = Space::Box { shape: vec![259], low: 0.0, high: 1.0, dtype: aim_envs::Dtype::F32 };
        let act_space = Space::Box { shape: vec![2], low: -1.0, high: 1.0, dtype: aim_envs::Dtype::F32 };
        for activation in [Activation::Tanh, Activation::Relu] {
            let e = expert(activation, PolicyOutput::Linear, 259);
            let bytes = to_sb3_zip(&e, &obs_space, &act_space).unwrap();
            let back = super::super::Sb3Policy::from_bytes(&bytes, std::path::Path::new("x.zip")).unwrap();
            assert_eq!((back.kind, back.n_actions, back.obs_shape.clone()), ("PPO/A2C", None, vec![259]));
            let mut rng = SplitMix64::new(4);
            let mut clipped = 0;
            for _ in 0..200 {
                let obs: Vec<f32> = (0..259).map(|_| rng.next_f64() as f32 * 2.0).collect();
                let (ours, theirs) = (e.act(&obs, None), back.act(&obs, None));
                clipped += ours.iter().filter(|a| a.abs() == 1.0).count();
                assert!(ours.iter().zip(&theirs).all(|(a, b)| (a - b).abs() <= 1e-5), "{ours:?} {theirs:?}");
            }
            assert!(clipped > 0, "some means beyond [-1, 1]");
            match &back.head {
                super::super::Head::Gaussian { log_std, .. } => assert_eq!(log_std, &vec![-0.5, 0.25]),
                h => panic!("{h:?}"),
            }
        }
    }

    #[test]
    fn what_sb3_cannot_express_is_refused() {
        let obs_space = Space::Box { shape: vec![4], low: 0.0, high: 1.0, dtype: aim_envs::Dtype::F32 };
        let act_space = Space::Box { shape: vec![2], low: -1.0, high: 1.0, dtype: aim_envs::Dtype::F32 };
        let e = to_sb3_zip(&expert(Activation::Relu, PolicyOutput::Tanh, 4), &obs_space, &act_space).err().unwrap().to_string();
        assert!(e.contains("tanh output") && e.contains("linear mean"), "{e}");
        let mut n = expert(Activation::Tanh, PolicyOutput::Linear, 4);
        n.norm = Some((vec![0.0; 4], vec![1.0; 4]));
        let e = to_sb3_zip(&n, &obs_space, &act_space).err().unwrap().to_string();
        assert!(e.contains("normalises"), "{e}");
    }

    #[test]
    fn pickles_by_hand() {
        // pickle.dumps((1, 'a', None, True, 1.5), protocol=2) with BININT and BINUNICODE.
        let p = Pk::Tuple(vec![Pk::Int(1), s("a"), Pk::None, Pk::Bool(true), Pk::Float(1.5)]).dumps();
        assert_eq!(p, [&[0x80, 2, b'(', b'J', 1, 0, 0, 0, b'X', 1, 0, 0, 0, b'a', b'N', 0x88, b'G'][..], &1.5f64.to_be_bytes(), b"t."].concat());
        assert_eq!(Pk::Global("collections", "OrderedDict").dumps(), b"\x80\x02ccollections\nOrderedDict\n.".to_vec());
    }
}
