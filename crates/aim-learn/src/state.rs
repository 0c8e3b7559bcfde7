//! Saving and restoring a run for `--resume`, and atomic file writes.
//!
//! The whole resumable state is one safetensors file, `state/state.safetensors`: networks (weights
//! and Adam moments), buffers and the per-step control log as tensors, the counters, metrics rows,
//! generator state and the method's scalars as JSON in the header's metadata. It is written to a
//! temporary file and renamed, so it is always complete.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use crate::agent::NetSnapshot;
use crate::buffer::Buffer;
use crate::train::{Run, TrainError};

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let io = |source| TrainError::Io { what: "cannot write", path: path.to_path_buf(), source };
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}

/// Saves pi_r's weights (safetensors, atomically).
pub fn save_policy(policy: &crate::agent::Policy, path: &Path) -> Result<(), TrainError> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    policy.save(&tmp)?;
    std::fs::rename(&tmp, path).map_err(|source| TrainError::Io { what: "cannot write", path: path.to_path_buf(), source })
}

/// Saves what `method` acts with ([`crate::algo::Method::save_checkpoint`]; pi_r by default),
/// atomically.
pub fn save_checkpoint(method: &dyn crate::algo::Method, policy: &crate::agent::Policy, path: &Path) -> Result<(), TrainError> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    method.save_checkpoint(policy, &tmp)?;
    std::fs::rename(&tmp, path).map_err(|source| TrainError::Io { what: "cannot write", path: path.to_path_buf(), source })
}

enum Data {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

struct Tensors(Vec<(String, Vec<usize>, Data)>);

impl Tensors {
    fn f32(&mut self, name: impl Into<String>, rows: usize, data: &[f32]) {
        let cols = if rows == 0 { 0 } else { data.len() / rows };
        self.0.push((name.into(), vec![rows, cols], Data::F32(data.to_vec())));
    }
    fn u8(&mut self, name: impl Into<String>, data: Vec<u8>) {
        self.0.push((name.into(), vec![data.len()], Data::U8(data)));
    }
    fn net(&mut self, prefix: &str, s: &NetSnapshot) {
        self.f32(format!("{prefix}.params"), 1, &s.params);
        self.f32(format!("{prefix}.adam_m"), 1, &s.adam_m);
        self.f32(format!("{prefix}.adam_v"), 1, &s.adam_v);
        self.u8(format!("{prefix}.adam_t"), s.adam_t.to_le_bytes().to_vec());
    }
    fn buffer(&mut self, prefix: &str, b: &Buffer) {
        let n = b.len();
        self.f32(format!("{prefix}.obs"), n, &b.obs);
        self.f32(format!("{prefix}.actions"), n, &b.actions);
        self.f32(format!("{prefix}.next_obs"), n, &b.next_obs);
        self.f32(format!("{prefix}.agent_actions"), n, &b.agent_actions);
        self.u8(format!("{prefix}.terminated"), b.terminated.iter().map(|&t| t as u8).collect());
        self.u8(format!("{prefix}.takeover_start"), b.takeover_start.iter().map(|&t| t as u8).collect());
    }
    fn serialize(self, metadata: HashMap<String, String>) -> Vec<u8> {
        let bytes: Vec<Vec<u8>> = self
            .0
            .iter()
            .map(|(_, _, d)| match d {
                Data::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
                Data::U8(v) => v.clone(),
            })
            .collect();
        let views: Vec<(String, TensorView<'_>)> = self
            .0
            .iter()
            .zip(&bytes)
            .map(|((name, shape, d), b)| {
                let dtype = match d {
                    Data::F32(_) => Dtype::F32,
                    Data::U8(_) => Dtype::U8,
                };
                (name.clone(), TensorView::new(dtype, shape.clone(), b).expect("consistent tensor"))
            })
            .collect();
        safetensors::serialize(views, Some(metadata)).expect("serialising tensors")
    }
}

/// Saves the run's resumable state into `dir/state/state.safetensors`.
pub fn save(run: &Run, dir: &Path, wall_s: f64) -> Result<(), TrainError> {
    let mut t = Tensors(Vec::new());
    t.net("policy", &run.learner.policy.snapshot()?);
    for (name, net) in run.method.nets() {
        t.net(name, &net.snapshot()?);
    }
    for (name, p) in run.method.policies() {
        t.net(&name, &p.snapshot()?);
    }
    t.buffer("human", &run.learner.human);
    t.buffer("novice", &run.learner.novice);
    t.u8("control_log", run.control_log.clone());
    let mut meta = HashMap::new();
    meta.insert("scalars".to_string(), run.scalars(wall_s).to_string());
    meta.insert("config".to_string(), run.cfg.to_toml());
    let state_dir = dir.join("state");
    std::fs::create_dir_all(&state_dir).map_err(|source| TrainError::Io { what: "cannot create", path: state_dir.clone(), source })?;
    write_atomic(&state_dir.join("state.safetensors"), &t.serialize(meta))
}

/// Restores `run` from `dir/state/state.safetensors`; leaves it fresh when there is none.
pub fn load(run: &mut Run, dir: &Path) -> Result<(), TrainError> {
    let path = dir.join("state").join("state.safetensors");
    if !path.exists() {
        return Ok(());
    }
    let bytes = std::fs::read(&path).map_err(|source| TrainError::Io { what: "cannot read", path: path.clone(), source })?;
    let bad = |why: String| TrainError::Run(format!("`{}` is not a valid run state: {why}", path.display()));
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let f32s = |name: &str| -> Result<Vec<f32>, TrainError> {
        let v = st.tensor(name).map_err(|_| bad(format!("missing tensor `{name}`")))?;
        if v.dtype() != Dtype::F32 {
            return Err(bad(format!("tensor `{name}` is not F32")));
        }
        Ok(v.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    };
    let u8s = |name: &str| -> Result<Vec<u8>, TrainError> {
        let v = st.tensor(name).map_err(|_| bad(format!("missing tensor `{name}`")))?;
        Ok(v.data().to_vec())
    };
    let net = |prefix: &str| -> Result<NetSnapshot, TrainError> {
        let t = u8s(&format!("{prefix}.adam_t"))?;
        Ok(NetSnapshot {
            params: f32s(&format!("{prefix}.params"))?,
            adam_m: f32s(&format!("{prefix}.adam_m"))?,
            adam_v: f32s(&format!("{prefix}.adam_v"))?,
            adam_t: i32::from_le_bytes(t.try_into().map_err(|_| bad(format!("`{prefix}.adam_t`")))?),
        })
    };
    let buffer = |prefix: &str, b: &mut Buffer| -> Result<(), TrainError> {
        b.obs = f32s(&format!("{prefix}.obs"))?;
        b.actions = f32s(&format!("{prefix}.actions"))?;
        b.next_obs = f32s(&format!("{prefix}.next_obs"))?;
        b.agent_actions = f32s(&format!("{prefix}.agent_actions"))?;
        b.terminated = u8s(&format!("{prefix}.terminated"))?.into_iter().map(|x| x != 0).collect();
        let n = b.terminated.len();
        // States saved before the column existed: no method then read it.
        b.takeover_start = match st.tensor(&format!("{prefix}.takeover_start")) {
            Ok(v) => v.data().iter().map(|&x| x != 0).collect(),
            Err(_) => vec![false; n],
        };
        if b.takeover_start.len() != n || b.obs.len() != n * b.obs_dim || b.next_obs.len() != n * b.obs_dim || b.actions.len() != n * b.act_dim || b.agent_actions.len() != n * b.act_dim {
            return Err(bad(format!("buffer `{prefix}` has the wrong shape for this environment")));
        }
        Ok(())
    };
    run.learner.policy.restore(&net("policy")?).map_err(|e| bad(format!("policy: {e}")))?;
    for (name, q) in run.method.nets_mut() {
        q.restore(&net(name)?).map_err(|e| bad(format!("{name}: {e}")))?;
    }
    for (name, p) in run.method.policies_mut() {
        p.restore(&net(&name)?).map_err(|e| bad(format!("{name}: {e}")))?;
    }
    buffer("human", &mut run.learner.human)?;
    buffer("novice", &mut run.learner.novice)?;
    run.control_log = u8s("control_log")?;
    let scalars: serde_json::Value = serde_json::from_str(meta.get("scalars").ok_or_else(|| bad("no scalars".into()))?).map_err(|e| bad(e.to_string()))?;
    run.restore_scalars(&scalars).map_err(bad)?;
    Ok(())
}
