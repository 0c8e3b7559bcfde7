//! `aim_iil._native`: the native environments and experts for Python (PyO3).
//!
//! The Python package (`aim_iil/__init__.py`) wraps these in Gymnasium's API; this module only
//! moves data: observations out as numpy arrays, actions in, errors as Python exceptions. The
//! GIL is released while Rust steps.

use aim_envs::{Action, Env as _, Info, Metrics, Observation, Space};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyKeyError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rayon::prelude::*;
use std::sync::Mutex;

/// The option names `make` takes (`aim_envs::MakeOptions`' fields).
const OPTIONS: &[&str] = &["actions", "frame_stack", "split", "scenarios", "with_others", "scenario_seeds", "traffic_density", "ramp_fix", "out_of_route_done", "sidewalk_done", "horizon"];

/// `MakeOptions` from a JSON object of some of its fields (the rest at their defaults).
fn options(json: Option<&str>) -> PyResult<aim_envs::MakeOptions> {
    let mut base = serde_json::to_value(aim_envs::MakeOptions::default()).expect("options serialise");
    if let Some(text) = json {
        let given: serde_json::Value = serde_json::from_str(text).map_err(|e| PyValueError::new_err(format!("options are not JSON: {e}")))?;
        let obj = given.as_object().ok_or_else(|| PyTypeError::new_err("options must be keyword arguments"))?;
        for (k, v) in obj {
            if !OPTIONS.contains(&k.as_str()) {
                return Err(PyTypeError::new_err(format!("unknown option `{k}`: expected one of {}", OPTIONS.join(", "))));
            }
            base[k] = v.clone();
        }
    }
    serde_json::from_value(base).map_err(|e| PyValueError::new_err(format!("bad option value: {e}")))
}

fn make(id: &str, json: Option<&str>) -> PyResult<Box<dyn aim_envs::Env>> {
    let opts = options(json)?;
    aim_envs::make_with(id, &opts).map_err(|e| match e {
        aim_envs::EnvError::UnknownId { .. } => PyKeyError::new_err(e.to_string()),
        other => PyValueError::new_err(other.to_string()),
    })
}

fn env_err(e: aim_envs::EnvError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A space as a JSON string for the Python side (`{"kind": "discrete", "n": 7}` or
/// `{"kind": "box", "shape": [...], "low": .., "high": .., "dtype": "uint8"|"float32"}`).
fn space_json(s: &Space) -> String {
    match s {
        Space::Discrete { n } => format!("{{\"kind\":\"discrete\",\"n\":{n}}}"),
        Space::Box { shape, low, high, dtype } => format!(
            "{{\"kind\":\"box\",\"shape\":{shape:?},\"low\":{low},\"high\":{high},\"dtype\":\"{}\"}}",
            match dtype {
                aim_envs::Dtype::U8 => "uint8",
                aim_envs::Dtype::F32 => "float32",
            }
        ),
    }
}

/// An observation for Python: MiniGrid a dict of `image` (uint8, `[x][y][channel]`) and
/// `direction`; vectors a float32 array.
fn obs_to_py<'py>(py: Python<'py>, obs: &Observation) -> PyResult<Bound<'py, PyAny>> {
    match obs {
        Observation::Grid(g) => {
            let image = PyArray1::from_slice(py, &g.image).reshape([g.width, g.height, g.channels])?;
            let d = PyDict::new(py);
            d.set_item("image", image)?;
            d.set_item("direction", g.direction as i64)?;
            Ok(d.into_any())
        }
        Observation::Vector(v) => Ok(PyArray1::from_slice(py, v).into_any()),
    }
}

fn info_to_py<'py>(py: Python<'py>, info: &Info) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("success", info.success)?;
    d.set_item("cost", info.cost)?;
    match &info.metrics {
        Metrics::MiniGrid(m) => {
            d.set_item("step_count", m.step_count)?;
            d.set_item("agent_pos", (m.agent_pos.0, m.agent_pos.1))?;
            d.set_item("agent_dir", m.agent_dir)?;
        }
        Metrics::MetaDrive(m) => {
            d.set_item("scenario", m.scenario)?;
            d.set_item("crash_vehicle", m.crash_vehicle)?;
            d.set_item("crash_object", m.crash_object)?;
            d.set_item("out_of_road", m.out_of_road)?;
            d.set_item("arrive_dest", m.arrive_dest)?;
            d.set_item("route_completion", m.route_completion)?;
            d.set_item("episode_cost", m.episode_cost)?;
            d.set_item("speed_kmh", m.speed_kmh)?;
        }
        _ => {}
    }
    Ok(d)
}

/// An action from Python for `space`: an integer for a discrete space, a sequence or array of
/// floats of the box's size for a continuous one.
fn action_from_py(space: &Space, a: &Bound<'_, PyAny>) -> PyResult<Action> {
    match space {
        Space::Discrete { n } => {
            let i: i64 = match a.extract::<i64>() {
                Ok(i) => i,
                Err(_) => {
                    // A 0-d or one-element integer array.
                    let arr: PyReadonlyArrayDyn<'_, i64> = a.extract().map_err(|_| PyTypeError::new_err(format!("action {a}: expected an integer in 0..{n}")))?;
                    if arr.len() != 1 {
                        return Err(PyValueError::new_err(format!("action of shape {:?}: expected one integer in 0..{n}", arr.shape())));
                    }
                    arr.as_slice()?[0]
                }
            };
            if i < 0 || i as usize >= *n {
                return Err(PyValueError::new_err(format!("action {i} is outside Discrete({n})")));
            }
            Ok(Action::Discrete(i as usize))
        }
        Space::Box { shape, .. } => {
            let want: usize = shape.iter().product();
            let v: Vec<f32> = if let Ok(arr) = a.extract::<PyReadonlyArrayDyn<'_, f32>>() {
                arr.as_array().iter().copied().collect()
            } else if let Ok(arr) = a.extract::<PyReadonlyArrayDyn<'_, f64>>() {
                arr.as_array().iter().map(|&x| x as f32).collect()
            } else {
                a.extract::<Vec<f32>>().map_err(|_| PyTypeError::new_err(format!("action {a}: expected {want} floats (a list or a float32/float64 array)")))?
            };
            if v.len() != want {
                return Err(PyValueError::new_err(format!("action with {} values: the action space {space} takes {want}", v.len())));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(PyValueError::new_err(format!("action {v:?} is not finite")));
            }
            Ok(Action::Continuous(v))
        }
    }
}

/// One native environment.
#[pyclass(module = "aim_iil._native")]
struct Env {
    /// In a mutex only to be `Sync` as PyO3 asks; `&mut self` methods reach it without locking.
    inner: Mutex<Box<dyn aim_envs::Env>>,
    action_space: Space,
    last_obs: Option<Observation>,
}

impl Env {
    fn env(&self) -> std::sync::MutexGuard<'_, Box<dyn aim_envs::Env>> {
        self.inner.lock().expect("not poisoned")
    }
}

#[pymethods]
impl Env {
    /// `Env(id, options_json=None)`.
    #[new]
    #[pyo3(signature = (id, options_json=None))]
    fn new(id: &str, options_json: Option<&str>) -> PyResult<Self> {
        let inner = make(id, options_json)?;
        Ok(Self { action_space: inner.action_space(), inner: Mutex::new(inner), last_obs: None })
    }

    #[getter]
    fn id(&self) -> String {
        self.env().id().to_string()
    }

    #[getter]
    fn max_episode_steps(&self) -> usize {
        self.env().max_episode_steps()
    }

    /// (observation space, action space) as JSON.
    fn spaces(&self) -> (String, String) {
        (space_json(&self.env().observation_space()), space_json(&self.action_space))
    }

    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyDict>)> {
        let inner = self.inner.get_mut().expect("not poisoned");
        let (obs, info) = py.allow_threads(|| inner.reset(seed));
        let out = (obs_to_py(py, &obs)?, info_to_py(py, &info)?);
        self.last_obs = Some(obs);
        Ok(out)
    }

    /// (observation, reward, terminated, truncated, info).
    fn step<'py>(&mut self, py: Python<'py>, action: &Bound<'py, PyAny>) -> PyResult<(Bound<'py, PyAny>, f64, bool, bool, Bound<'py, PyDict>)> {
        if self.last_obs.is_none() {
            return Err(PyRuntimeError::new_err("step before reset: call reset() first"));
        }
        let a = action_from_py(&self.action_space, action)?;
        let inner = self.inner.get_mut().expect("not poisoned");
        let step = py.allow_threads(|| inner.step(&a)).map_err(env_err)?;
        let out = (obs_to_py(py, &step.obs)?, step.reward, step.terminated, step.truncated, info_to_py(py, &step.info)?);
        self.last_obs = Some(step.obs);
        Ok(out)
    }
}

/// An expert acting on an [`Env`]'s current state: the environment's built-in ones (`bfs`,
/// `planner`, `ppo`, `ppo-sampled`), a shipped neural one (`neural`, `neural-paper`, ...) or an
/// expert file (`aim expert train`).
#[pyclass(module = "aim_iil._native")]
struct Expert {
    inner: Mutex<Box<dyn aim_envs::Expert>>,
}

#[pymethods]
impl Expert {
    #[new]
    #[pyo3(signature = (env, name, seed=0))]
    fn new(env: &Env, name: &str, seed: u64) -> PyResult<Self> {
        let inner = aim_learn::neural_expert::make_expert(&**env.env(), name, seed).map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(Self { inner: Mutex::new(inner) })
    }

    #[getter]
    fn name(&self) -> String {
        self.inner.lock().expect("not poisoned").name().to_string()
    }

    /// The expert's action on an observation alone (neural experts and expert files; the
    /// built-in ones read the environment's full state: `act`). `env` gives the spaces.
    fn act_obs<'py>(&mut self, py: Python<'py>, env: &Env, obs: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let expert = self.inner.get_mut().expect("not poisoned");
        if aim_envs::expert::EXPERT_NAMES.contains(&expert.name()) {
            return Err(PyValueError::new_err(format!("`{}` reads the environment's full state, not an observation: use act(env)", expert.name())));
        }
        let inner = env.env();
        let spaces = aim_learn::agent::Spaces::new(&inner.observation_space(), &inner.action_space()).map_err(|e| PyValueError::new_err(e.to_string()))?;
        let o = learner_obs(&spaces, obs)?;
        match expert.act(&**inner, &o).map_err(|e| PyValueError::new_err(e.to_string()))? {
            Action::Discrete(i) => Ok((i as i64).into_pyobject(py)?.into_any()),
            Action::Continuous(v) => Ok(PyArray1::from_slice(py, &v).into_any()),
        }
    }

    /// The expert's action in `env`'s current state (an int, or a float32 array).
    fn act<'py>(&mut self, py: Python<'py>, env: &Env) -> PyResult<Bound<'py, PyAny>> {
        let obs = env.last_obs.as_ref().ok_or_else(|| PyRuntimeError::new_err("the environment has not been reset"))?;
        let expert = self.inner.get_mut().expect("not poisoned");
        match expert.act(&**env.env(), obs).map_err(|e| PyValueError::new_err(e.to_string()))? {
            Action::Discrete(i) => Ok((i as i64).into_pyobject(py)?.into_any()),
            Action::Continuous(v) => Ok(PyArray1::from_slice(py, &v).into_any()),
        }
    }
}

/// N environments of one id stepped together on Rust threads; observations, rewards and flags
/// come back as numpy arrays. An environment whose episode ends is reset in the same step
/// (Gymnasium's same-step autoreset): its row holds the new episode's first observation, and
/// `final_obs` the last one of the ended episode.
#[pyclass(module = "aim_iil._native")]
struct VecEnv {
    envs: Mutex<Vec<Box<dyn aim_envs::Env>>>,
    action_space: Space,
    obs_space: Space,
    obs_len: usize,
    /// Seeds of the next automatic resets, per environment (None: unseeded).
    next_seed: Vec<Option<u64>>,
    started: bool,
}

fn flat_obs(o: &Observation, out: &mut [f32]) {
    match o {
        Observation::Grid(g) => out.iter_mut().zip(&g.image).for_each(|(d, &s)| *d = s as f32),
        Observation::Vector(v) => out.copy_from_slice(v),
    }
}

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (id, num_envs, options_json=None))]
    fn new(id: &str, num_envs: usize, options_json: Option<&str>) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(PyValueError::new_err("num_envs must be at least 1"));
        }
        let envs = (0..num_envs).map(|_| make(id, options_json)).collect::<PyResult<Vec<_>>>()?;
        let obs_len = envs[0].observation_space().flat_dim();
        Ok(Self { action_space: envs[0].action_space(), obs_space: envs[0].observation_space(), envs: Mutex::new(envs), obs_len, next_seed: vec![None; num_envs], started: false })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.next_seed.len()
    }

    fn spaces(&self) -> (String, String) {
        (space_json(&self.obs_space), space_json(&self.action_space))
    }

    /// Resets every environment (environment i with `seed + i`); the observations as a float32
    /// array `[n, obs...]` (MiniGrid: the image as floats).
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let (n, d) = (self.next_seed.len(), self.obs_len);
        let mut out = vec![0f32; n * d];
        let envs = self.envs.get_mut().expect("not poisoned");
        py.allow_threads(|| {
            envs.par_iter_mut().zip(out.par_chunks_mut(d)).enumerate().for_each(|(i, (e, o))| {
                let (obs, _) = e.reset(seed.map(|s| s.wrapping_add(i as u64)));
                flat_obs(&obs, o);
            })
        });
        // Later automatic resets continue each environment's own seed stream.
        self.next_seed = (0..n).map(|i| seed.map(|s| s.wrapping_add((n + i) as u64))).collect();
        self.started = true;
        Ok(PyArray1::from_vec(py, out))
    }

    /// Steps every environment with its row of `actions` (ints `[n]` for a discrete space,
    /// floats `[n, act_dim]` for a box). Returns (obs `[n*obs]`, rewards `[n]`, terminated `[n]`,
    /// truncated `[n]`, final_obs `[n*obs]`, success `[n]`, cost `[n]`).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<bool>>, Bound<'py, PyArray1<bool>>, Bound<'py, PyArray1<f32>>, Bound<'py, PyArray1<bool>>, Bound<'py, PyArray1<f64>>)> {
        if !self.started {
            return Err(PyRuntimeError::new_err("step before reset: call reset() first"));
        }
        let (n, d) = (self.next_seed.len(), self.obs_len);
        let acts: Vec<Action> = match &self.action_space {
            Space::Discrete { n: k } => {
                let a: PyReadonlyArrayDyn<'_, i64> = actions.extract().map_err(|_| PyTypeError::new_err(format!("actions: expected an int64 array of shape ({n},)")))?;
                if a.len() != n {
                    return Err(PyValueError::new_err(format!("actions of shape {:?}: expected ({n},)", a.shape())));
                }
                a.as_array().iter().map(|&i| if i < 0 || i as usize >= *k { Err(PyValueError::new_err(format!("action {i} is outside Discrete({k})"))) } else { Ok(Action::Discrete(i as usize)) }).collect::<PyResult<_>>()?
            }
            Space::Box { shape, .. } => {
                let k: usize = shape.iter().product();
                let v: Vec<f32> = if let Ok(a) = actions.extract::<PyReadonlyArrayDyn<'_, f32>>() {
                    a.as_array().iter().copied().collect()
                } else {
                    let a: PyReadonlyArrayDyn<'_, f64> = actions.extract().map_err(|_| PyTypeError::new_err(format!("actions: expected a float array of shape ({n}, {k})")))?;
                    a.as_array().iter().map(|&x| x as f32).collect()
                };
                if v.len() != n * k {
                    return Err(PyValueError::new_err(format!("actions with {} values: expected shape ({n}, {k})", v.len())));
                }
                v.chunks(k).map(|c| Action::Continuous(c.to_vec())).collect()
            }
        };
        let mut obs = vec![0f32; n * d];
        let mut fin = vec![0f32; n * d];
        let mut rew = vec![0f64; n];
        let mut term = vec![false; n];
        let mut trunc = vec![false; n];
        let mut succ = vec![false; n];
        let mut cost = vec![0f64; n];
        let envs = self.envs.get_mut().expect("not poisoned");
        let seeds = &mut self.next_seed;
        let errors: Vec<String> = py.allow_threads(|| {
            envs.par_iter_mut()
                .zip(acts.par_iter())
                .zip(obs.par_chunks_mut(d).zip(fin.par_chunks_mut(d)))
                .zip(rew.par_iter_mut().zip(term.par_iter_mut()).zip(trunc.par_iter_mut().zip(succ.par_iter_mut().zip(cost.par_iter_mut()))))
                .zip(seeds.par_iter_mut())
                .filter_map(|((((e, a), (o, f)), ((r, te), (tr, (su, co)))), seed)| {
                    let s = match e.step(a) {
                        Ok(s) => s,
                        Err(err) => return Some(err.to_string()),
                    };
                    (*r, *te, *tr, *su, *co) = (s.reward, s.terminated, s.truncated, s.info.success, s.info.cost);
                    if s.done() {
                        flat_obs(&s.obs, f);
                        let (o2, _) = e.reset(*seed);
                        *seed = seed.map(|x| x.wrapping_add(n as u64));
                        flat_obs(&o2, o);
                    } else {
                        flat_obs(&s.obs, o);
                    }
                    None
                })
                .collect()
        });
        if let Some(e) = errors.first() {
            return Err(PyValueError::new_err(e.clone()));
        }
        Ok((PyArray1::from_vec(py, obs), PyArray1::from_vec(py, rew), PyArray1::from_vec(py, term), PyArray1::from_vec(py, trunc), PyArray1::from_vec(py, fin), PyArray1::from_vec(py, succ), PyArray1::from_vec(py, cost)))
    }
}


/// A `TrainConfig` from the JSON the Python side builds of its keyword arguments.
fn config_from_json(json: &str) -> PyResult<aim_learn::train::TrainConfig> {
    serde_json::from_str(json).map_err(|e| {
        // The position is in JSON the caller never wrote.
        let msg = e.to_string();
        let msg = msg.rsplit_once(" at line ").map_or(msg.as_str(), |(m, _)| m);
        PyValueError::new_err(format!("invalid configuration: {msg}"))
    })
}

fn train_err(e: aim_learn::train::TrainError) -> PyErr {
    use aim_learn::train::TrainError as E;
    match e {
        E::Config(_) | E::Env(_) | E::Spaces(_) | E::Expert(_) | E::ExpertFile(_) => PyValueError::new_err(e.to_string()),
        other => PyRuntimeError::new_err(other.to_string()),
    }
}

/// The agent's spaces of an external environment from Python: `(obs_dim, grid_channels or None,
/// n_actions or None, act_dim)`.
type SpacesTuple = (usize, Option<usize>, Option<usize>, usize);

fn spaces_from(t: SpacesTuple) -> PyResult<aim_learn::agent::Spaces> {
    let (obs_dim, grid_channels, n_actions, act_dim) = t;
    if grid_channels.is_some() != n_actions.is_some() {
        return Err(PyValueError::new_err("unsupported spaces: grid observations need discrete actions, vector observations continuous ones"));
    }
    if obs_dim == 0 || act_dim == 0 || grid_channels.is_some_and(|c| c == 0 || obs_dim != 49 * c) || n_actions.is_some_and(|n| n < 2 || act_dim != 1) {
        return Err(PyValueError::new_err(format!("unsupported spaces {t:?}: a 7x7xC image with Discrete(n >= 2), or a vector with a box of actions")));
    }
    Ok(aim_learn::agent::Spaces { obs_dim, grid_channels, n_actions, act_dim })
}

/// An observation for the learner: a 7x7xC integer image (grid spaces) or a float vector.
fn learner_obs(spaces: &aim_learn::agent::Spaces, obs: &Bound<'_, PyAny>) -> PyResult<Observation> {
    match spaces.grid_channels {
        Some(c) => {
            let want = [aim_learn::nets::GRID, aim_learn::nets::GRID, c];
            let arr: PyReadonlyArrayDyn<'_, u8> = obs.extract().map_err(|_| PyTypeError::new_err(format!("observation: expected a uint8 image array of shape {want:?}")))?;
            if arr.shape() != want {
                return Err(PyValueError::new_err(format!("observation of shape {:?}: expected {want:?}", arr.shape())));
            }
            let image: Vec<u8> = arr.as_array().iter().copied().collect();
            Ok(Observation::Grid(aim_envs::GridObservation { image, width: want[0], height: want[1], channels: c, direction: 0 }))
        }
        None => {
            let v: Vec<f32> = if let Ok(a) = obs.extract::<PyReadonlyArrayDyn<'_, f32>>() {
                a.as_array().iter().copied().collect()
            } else if let Ok(a) = obs.extract::<PyReadonlyArrayDyn<'_, f64>>() {
                a.as_array().iter().map(|&x| x as f32).collect()
            } else {
                return Err(PyTypeError::new_err(format!("observation: expected a float32 or float64 array of {} values", spaces.obs_dim)));
            };
            if v.len() != spaces.obs_dim {
                return Err(PyValueError::new_err(format!("observation with {} values: expected {}", v.len(), spaces.obs_dim)));
            }
            Ok(Observation::Vector(v))
        }
    }
}

/// An action of the learner from Python (an expert's answer): an integer, or floats.
fn learner_action(spaces: &aim_learn::agent::Spaces, a: &Bound<'_, PyAny>) -> PyResult<Vec<f32>> {
    let space = match spaces.n_actions {
        Some(n) => Space::Discrete { n },
        None => Space::Box { shape: vec![spaces.act_dim], low: -1.0, high: 1.0, dtype: aim_envs::Dtype::F32 },
    };
    Ok(spaces.from_action(&action_from_py(&space, a)?))
}

fn action_to_py<'py>(py: Python<'py>, spaces: &aim_learn::agent::Spaces, a: &[f32]) -> PyResult<Bound<'py, PyAny>> {
    if spaces.discrete() {
        Ok((a[0] as i64).into_pyobject(py)?.into_any())
    } else {
        Ok(PyArray1::from_slice(py, a).into_any())
    }
}

/// One training run driven step by step from Python (`aim_learn::session::Interactive`): the
/// same run directory, metrics, checkpoints and state as `aim train`.
#[pyclass(module = "aim_iil._native")]
struct Learner {
    inner: Mutex<aim_learn::session::Interactive>,
    spaces: aim_learn::agent::Spaces,
}

impl Learner {
    fn run(&mut self) -> &mut aim_learn::session::Interactive {
        self.inner.get_mut().expect("not poisoned")
    }
    fn wrap(inner: aim_learn::session::Interactive) -> Self {
        let spaces = inner.session().learner.spaces.clone();
        Self { inner: Mutex::new(inner), spaces }
    }
}

#[pymethods]
impl Learner {
    /// A new run: `config_json` a `TrainConfig` as JSON (method, env.id, ...), `out` its
    /// directory; `spaces` for an environment outside the registry.
    #[staticmethod]
    #[pyo3(signature = (config_json, out, spaces=None))]
    fn start(py: Python<'_>, config_json: &str, out: &str, spaces: Option<SpacesTuple>) -> PyResult<Self> {
        let cfg = config_from_json(config_json)?;
        let external = spaces.map(spaces_from).transpose()?;
        let out = std::path::PathBuf::from(out);
        py.allow_threads(|| aim_learn::session::Interactive::start(&cfg, external, &out)).map(Self::wrap).map_err(train_err)
    }

    /// Continues the run in `out` from its last saved state.
    #[staticmethod]
    #[pyo3(signature = (out, spaces=None))]
    fn resume(py: Python<'_>, out: &str, spaces: Option<SpacesTuple>) -> PyResult<Self> {
        let external = spaces.map(spaces_from).transpose()?;
        let out = std::path::PathBuf::from(out);
        py.allow_threads(|| aim_learn::session::Interactive::resume(&out, external)).map(Self::wrap).map_err(train_err)
    }

    /// The resolved configuration (`config.toml`).
    #[getter]
    fn config_toml(&mut self) -> String {
        self.run().session().cfg.config().to_toml()
    }
    /// (obs_dim, grid_channels, n_actions, act_dim).
    #[getter]
    fn spaces(&self) -> SpacesTuple {
        (self.spaces.obs_dim, self.spaces.grid_channels, self.spaces.n_actions, self.spaces.act_dim)
    }
    #[getter]
    fn registered(&mut self) -> bool {
        self.run().session().cfg.spec.is_some()
    }
    /// The counters: expert_involved_steps, expert_data, total_steps, episodes, takeovers, budget,
    /// max_total_steps, eval_episodes, eval_seed_start.
    fn counters<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.run().session();
        let d = PyDict::new(py);
        d.set_item("expert_involved_steps", s.acc.expert_involved_steps)?;
        d.set_item("expert_data", s.acc.expert_data)?;
        d.set_item("total_steps", s.acc.total_steps)?;
        d.set_item("episodes", s.acc.episodes)?;
        d.set_item("takeovers", s.acc.takeovers)?;
        d.set_item("budget", s.cfg.budget)?;
        d.set_item("max_total_steps", s.cfg.max_total_steps)?;
        d.set_item("eval_episodes", s.cfg.eval_episodes)?;
        d.set_item("eval_seed_start", s.cfg.eval_seed_start)?;
        d.set_item("in_warm_up", s.method.in_warm_up())?;
        Ok(d)
    }
    /// The episodes of the evaluation due now: `(seed, times)` pairs (`eval_draw_from` draws
    /// them at random; by default each of `eval_episodes` seeds once).
    fn eval_plan(&mut self) -> Vec<(u64, u64)> {
        self.run().session().eval_plan()
    }
    /// The gate's thresholds now (`aim.beta`, ...), as in metrics.csv.
    fn gate_values(&mut self) -> Vec<(String, Option<f64>)> {
        self.run().session().method.gate_values().into_iter().map(|(k, v)| (k.to_string(), v)).collect()
    }
    fn done(&mut self) -> bool {
        self.run().done()
    }
    fn next_episode_seed(&mut self) -> u64 {
        self.run().next_episode_seed()
    }
    fn evaluation_due(&mut self) -> bool {
        self.run().evaluation_due()
    }
    fn begin_episode(&mut self, obs: &Bound<'_, PyAny>) -> PyResult<()> {
        let o = learner_obs(&self.spaces, obs)?;
        self.run().begin_episode(&o).map_err(train_err)
    }
    /// The agent's greedy action on `obs` (what evaluations act with).
    fn predict<'py>(&mut self, py: Python<'py>, obs: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let o = learner_obs(&self.spaces, obs)?;
        let run = self.inner.get_mut().expect("not poisoned");
        let a = py.allow_threads(move || run.predict(&o)).map_err(train_err)?;
        action_to_py(py, &self.spaces, &a)
    }
    /// (a_r, asks) at the current state.
    fn propose<'py>(&mut self, py: Python<'py>) -> PyResult<(Bound<'py, PyAny>, bool)> {
        let run = self.inner.get_mut().expect("not poisoned");
        let p = py.allow_threads(|| run.propose()).map_err(train_err)?;
        Ok((action_to_py(py, &self.spaces, &p.a_r)?, p.asks))
    }
    /// The gate with the expert's answer (None where the agent did not ask); the action to
    /// execute.
    #[pyo3(signature = (a_h=None))]
    fn act<'py>(&mut self, py: Python<'py>, a_h: Option<&Bound<'py, PyAny>>) -> PyResult<Bound<'py, PyAny>> {
        let a_h = a_h.filter(|a| !a.is_none()).map(|a| learner_action(&self.spaces, a)).transpose()?;
        let run = self.inner.get_mut().expect("not poisoned");
        let a = py.allow_threads(|| run.act(a_h.as_deref())).map_err(train_err)?;
        action_to_py(py, &self.spaces, &a)
    }
    /// What the environment returned for the executed action; trains (the GIL released).
    fn observe(&mut self, py: Python<'_>, obs: &Bound<'_, PyAny>, terminated: bool, truncated: bool, success: bool) -> PyResult<()> {
        let o = learner_obs(&self.spaces, obs)?;
        let run = self.inner.get_mut().expect("not poisoned");
        py.allow_threads(|| run.observe(&o, terminated, truncated, success)).map_err(train_err)
    }
    /// Records an evaluation made now: a dict with success_rate, mean_return, mean_length,
    /// mean_cost and optionally route_completion and crash_rate, and episodes.
    fn record_evaluation(&mut self, py: Python<'_>, figures: &Bound<'_, PyDict>) -> PyResult<()> {
        let get = |k: &str| -> PyResult<Option<f64>> {
            match figures.get_item(k)? {
                None => Ok(None),
                Some(v) if v.is_none() => Ok(None),
                Some(v) => v.extract::<f64>().map(Some).map_err(|_| PyTypeError::new_err(format!("evaluation figure `{k}`: expected a number, got {v}"))),
            }
        };
        let need = |k: &str| -> PyResult<f64> { get(k)?.ok_or_else(|| PyKeyError::new_err(format!("evaluation figures lack `{k}`"))) };
        let r = aim_learn::eval::EvalResult {
            episodes: need("episodes")? as u64,
            success_rate: need("success_rate")?,
            mean_return: need("mean_return")?,
            mean_length: need("mean_length")?,
            mean_cost: get("mean_cost")?.unwrap_or(0.0),
            route_completion: get("route_completion")?,
            crash_rate: get("crash_rate")?,
        };
        for (k, v) in [("success_rate", Some(r.success_rate)), ("mean_return", Some(r.mean_return)), ("mean_length", Some(r.mean_length)), ("mean_cost", Some(r.mean_cost)), ("route_completion", r.route_completion), ("crash_rate", r.crash_rate)] {
            if v.is_some_and(|x| !x.is_finite()) {
                return Err(PyValueError::new_err(format!("evaluation figure `{k}` is not finite")));
            }
        }
        let run = self.inner.get_mut().expect("not poisoned");
        py.allow_threads(|| run.record_evaluation(r)).map_err(train_err)
    }
    /// Ends the run; the summary as JSON (`summary.json`).
    fn finish(&mut self, py: Python<'_>) -> PyResult<String> {
        let run = self.inner.get_mut().expect("not poisoned");
        let s = py.allow_threads(|| run.finish()).map_err(train_err)?;
        Ok(serde_json::to_string(&s).expect("summary serialises"))
    }
}

/// A run's checkpoint loaded to act (`best.safetensors` or `last.safetensors`): what the method
/// acts with, pi_r or its ensemble, in the format `aim train` and the learner write.
#[pyclass(module = "aim_iil._native")]
struct Policy {
    /// In a mutex only to be `Sync` as PyO3 asks.
    actor: Mutex<aim_learn::train::CheckpointPolicy>,
    spaces: aim_learn::agent::Spaces,
}

#[pymethods]
impl Policy {
    /// `Policy(run_dir, checkpoint="best", spaces=None)`; `spaces` for an external environment.
    #[new]
    #[pyo3(signature = (run_dir, checkpoint="best", spaces=None))]
    fn new(run_dir: &str, checkpoint: &str, spaces: Option<SpacesTuple>) -> PyResult<Self> {
        if !matches!(checkpoint, "best" | "last") {
            return Err(PyValueError::new_err(format!("checkpoint `{checkpoint}`: expected `best` or `last`")));
        }
        let dir = std::path::Path::new(run_dir);
        let cfg = aim_learn::train::load_config(dir).map_err(train_err)?;
        let cfg = aim_learn::session::resolve_for(&aim_learn::train::TrainConfig { log_steps: false, ..cfg }, spaces.map(spaces_from).transpose()?).map_err(train_err)?;
        let path = dir.join(format!("{checkpoint}.safetensors"));
        let actor = aim_learn::train::CheckpointPolicy::load(&cfg, &path).map_err(train_err)?;
        Ok(Self { actor: Mutex::new(actor), spaces: cfg.spaces })
    }

    /// The greedy action on `obs`.
    fn predict<'py>(&mut self, py: Python<'py>, obs: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let o = learner_obs(&self.spaces, obs)?;
        let a = self.actor.get_mut().expect("not poisoned").act(&aim_learn::agent::encode_obs(&o));
        action_to_py(py, &self.spaces, &a)
    }
}

/// `aim train` from Python: trains `config_json` natively (the registry's environment and
/// simulated expert) into `out`; the summary as JSON. The GIL is released.
#[pyfunction]
fn train(py: Python<'_>, config_json: &str, out: &str) -> PyResult<String> {
    let cfg = config_from_json(config_json)?;
    let out = std::path::PathBuf::from(out);
    let s = py.allow_threads(|| aim_learn::train::start(cfg, &out, &mut |_| true)).map_err(train_err)?;
    Ok(serde_json::to_string(&s).expect("summary serialises"))
}

/// The BFS expert on a MiniGrid state given from outside (the `minigrid` package's
/// `grid.encode()`, `agent_pos`, `agent_dir`): the first action of a shortest plan, as
/// MiniGrid's action index, or None when the goal cannot be reached.
#[pyfunction]
fn minigrid_bfs(grid: PyReadonlyArrayDyn<'_, u8>, agent_pos: (i32, i32), agent_dir: u8) -> PyResult<Option<usize>> {
    use aim_envs::minigrid::{BfsExpert, Cell, Grid, Layout, MiniGrid, MiniGridConfig};
    let shape = grid.shape().to_vec();
    if shape.len() != 3 || shape[2] != 3 {
        return Err(PyValueError::new_err(format!("grid of shape {shape:?}: expected (width, height, 3), as grid.encode() returns")));
    }
    let (w, h) = (shape[0], shape[1]);
    let a = grid.as_array();
    let mut g = Grid::new(w, h);
    for x in 0..w {
        for y in 0..h {
            let code = [a[[x, y, 0]], a[[x, y, 1]], a[[x, y, 2]]];
            let cell = Cell::decode(code).ok_or_else(|| PyValueError::new_err(format!("grid cell ({x}, {y}) = {code:?} is not a MiniGrid object")))?;
            g.set(x, y, cell);
        }
    }
    let mut env = MiniGrid::new("external", MiniGridConfig::FourRooms).map_err(env_err)?;
    env.load_layout(Layout { grid: g, agent_pos, agent_dir, max_steps: 1 }).map_err(env_err)?;
    Ok(BfsExpert::new().act(&env).map(|a| a as usize))
}

/// Every registered environment id.
#[pyfunction]
fn ids() -> Vec<&'static str> {
    aim_envs::registry::ids()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    m.add_class::<Expert>()?;
    m.add_class::<Learner>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(ids, m)?)?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(minigrid_bfs, m)?)?;
    Ok(())
}
