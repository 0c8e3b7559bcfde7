//! The interactive training loop shared by every method, its run directory, and resuming.
//!
//! Each step: the agent proposes a_r = mu_r(s); the expert is asked for a_h (always: the gate and
//! the analyses need it); the method's gate decides who acts; the executed step goes to B_h
//! (expert) or B_r (agent); the method trains. The run stops when the expert-involved steps reach
//! the budget, or after `max_total_steps` environment steps (default 5 x budget). The agent is
//! evaluated alone on held-out seeds every `eval_every` expert-involved steps (and at 0 and at
//! the end).
//!
//! A run directory holds:
//! - `config.toml`: the resolved configuration (every default filled in);
//! - `metrics.csv`: one row per evaluation (columns in [`MetricsRow`]);
//! - `summary.json`: the final figures ([`Summary`]);
//! - `best.safetensors`, `last.safetensors`: pi_r at the best and at the last evaluation;
//! - `state/`: everything needed to resume (networks, optimizers, buffers, generator, counters),
//!   saved at the end of every episode in which an evaluation happened. `state/state.json` is
//!   written last and names the generation of the files it belongs to, so a run killed at any
//!   point resumes from the last complete state and, being deterministic, ends as if never
//!   interrupted.
//!
//! Seeds: training episode k of run seed s is reset with `1_000_000 * (s + 1) + k`; evaluation
//! uses `eval_seed_start..eval_seed_start + eval_episodes` (default 0..50), a disjoint range.

use std::path::{Path, PathBuf};
use std::time::Instant;

use aim_envs::metadrive::env::Split;
use aim_envs::registry::{ActionSet, MakeOptions};
use aim_envs::rng::{splitmix64, Pcg64, Pcg64State};
use aim_envs::Env;

use crate::agent::{encode_obs, Policy, QNet, Spaces};
use crate::algo::aim::{Aim, AimConfig, Objective};
use crate::algo::aim_reward::aim_reward;
use crate::algo::bc::Bc;
use crate::algo::ensemble_dagger::{EnsembleDagger, EnsembleDaggerConfig};
use crate::algo::hg_dagger::HgDagger;
use crate::algo::thrifty_dagger::{ThriftyDagger, ThriftyDaggerConfig};
use crate::algo::pvp::{Pvp, PvpActor, PvpConfig};
use crate::algo::{Learner, Losses, Method, METHODS};
use crate::buffer::{Buffer, Transition};
use crate::eval::{evaluate_with, EvalResult};
use crate::expert::{make_named_expert, Expert};
use crate::gate::Accounting;
use crate::state;

/// Seeds of training episodes start here (times seed + 1); evaluation seeds lie below.
pub const TRAIN_SEED_STRIDE: u64 = 1_000_000;

/// A training run's configuration. Every field has a default but `env` and `method`; the
/// resolved configuration (defaults filled in) is saved in the run directory.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Environment id (`MiniGrid-MultiRoom-N6-S6-v0`).
    pub env: String,
    /// One of [`METHODS`].
    pub method: String,
    /// Seed of the run: networks, minibatches, training episodes.
    #[serde(default)]
    pub seed: u64,
    /// Expert-involved steps the run may use (paper: 2,000).
    #[serde(default = "default_budget")]
    pub budget: u64,
    /// MiniGrid action set: `paper` (left, right, forward, toggle) or `full`.
    #[serde(default = "default_actions")]
    pub actions: ActionSet,
    /// Observations stacked (1: none; the authors' MiniGrid code used 4).
    #[serde(default = "one")]
    pub frame_stack: usize,
    /// Adam learning rate of every network (paper: 1e-4).
    #[serde(default = "default_lr")]
    pub lr: f64,
    /// Minibatch size (paper: 200 MiniGrid, 1024 MetaDrive).
    #[serde(default)]
    pub batch_size: Option<usize>,
    /// Gradient steps per iteration (paper: 32 MiniGrid, 1 MetaDrive).
    #[serde(default)]
    pub grad_steps: Option<usize>,
    /// Evaluate every this many expert-involved steps.
    #[serde(default = "default_eval_every")]
    pub eval_every: u64,
    /// Episodes of each evaluation (paper: 50).
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: u64,
    /// First seed of the held-out evaluation episodes.
    #[serde(default)]
    pub eval_seed_start: u64,
    /// The run also ends after this many environment steps (default 5 x budget). The paper caps
    /// the expert-involved steps at 2,000, yet its robot-gated runs stop well before spending
    /// them (MiniGrid AIM: 0.4K expert data, 4.4K total steps): a total-step horizon is implied.
    #[serde(default)]
    pub max_total_steps: Option<u64>,
    /// The simulated human's eps in f(a_r, a_h) for continuous actions (discrete: unused).
    #[serde(default = "default_expert_eps")]
    pub expert_eps: f64,
    /// The simulated human (`bfs` on MiniGrid; `planner`, `ppo` or `ppo-sampled` on MetaDrive);
    /// default: the environment's own (see `aim_learn::expert::make_expert`).
    #[serde(default)]
    pub expert: Option<String>,
    /// MetaDrive: the scenarios trained on (default `train`, seeds 100-149).
    #[serde(default)]
    pub split: Option<Split>,
    /// MetaDrive: the scenarios evaluated on (default `test`, seeds 1000-1049: evaluation
    /// episode k runs test map 1000 + k).
    #[serde(default)]
    pub eval_split: Option<Split>,
    /// AIM's options (also those of its ablations `aim-no-td` and `aim-reward`).
    #[serde(default)]
    pub aim: AimConfig,
    /// Ensemble-DAgger's options.
    #[serde(default)]
    pub ensemble_dagger: EnsembleDaggerConfig,
    /// Thrifty-DAgger's options.
    #[serde(default)]
    pub thrifty_dagger: ThriftyDaggerConfig,
    /// PVP's options.
    #[serde(default)]
    pub pvp: PvpConfig,
}

fn default_budget() -> u64 {
    2000
}
fn default_actions() -> ActionSet {
    ActionSet::Paper
}
fn one() -> usize {
    1
}
fn default_lr() -> f64 {
    1e-4
}
fn default_eval_every() -> u64 {
    100
}
fn default_eval_episodes() -> u64 {
    50
}
fn default_expert_eps() -> f64 {
    0.1
}

impl TrainConfig {
    /// A configuration with every default for `env` and `method`.
    pub fn new(env: &str, method: &str) -> Self {
        toml::from_str(&format!("env = {env:?}\nmethod = {method:?}\n")).expect("defaults parse")
    }

    /// Fills environment-dependent defaults (paper hyperparameters) and checks every value.
    pub fn resolve(mut self, spaces: &Spaces) -> Result<Self, TrainError> {
        let grid = spaces.grid_channels.is_some();
        if self.is_metadrive() {
            // The MiniGrid action set does not apply; the splits get their defaults.
            self.actions = ActionSet::Full;
            self.split.get_or_insert(Split::Train);
            self.eval_split.get_or_insert(Split::Test);
        }
        self.batch_size.get_or_insert(if grid { 200 } else { 1024 });
        self.grad_steps.get_or_insert(if grid { 32 } else { 1 });
        self.max_total_steps.get_or_insert(self.budget.saturating_mul(5));
        self.ensemble_dagger.resolve(grid);
        self.thrifty_dagger.resolve(grid);
        if self.method == "aim-no-td" {
            // The ablation "AIM - no TD" (paper Table 4): J_TD = 0.
            self.aim.td = false;
        }
        if self.method == "pvp" && self.pvp.actor == PvpActor::QGreedy && !spaces.discrete() {
            return Err(TrainError::Config("`pvp.actor`: `q-greedy` needs discrete actions (for continuous ones: `td3`)".into()));
        }
        if self.method == "pvp" && self.pvp.actor == PvpActor::Td3 && spaces.discrete() {
            return Err(TrainError::Config("`pvp.actor`: `td3` needs continuous actions (for discrete ones: `q-greedy`)".into()));
        }
        self.validate()?;
        Ok(self)
    }

    fn validate(&self) -> Result<(), TrainError> {
        let bad = |key: &str, why: String| Err(TrainError::Config(format!("`{key}`: {why}")));
        if !METHODS.contains(&self.method.as_str()) {
            return bad("method", format!("unknown method `{}`; known: {}", self.method, METHODS.join(", ")));
        }
        if self.budget == 0 {
            return bad("budget", "must be at least 1 expert-involved step".into());
        }
        if self.eval_every == 0 {
            return bad("eval_every", "must be at least 1".into());
        }
        if self.eval_episodes == 0 {
            return bad("eval_episodes", "must be at least 1".into());
        }
        if self.seed >= 1_000_000 {
            return bad("seed", format!("{} is too large: seeds must be below 1000000", self.seed));
        }
        if self.eval_seed_start.saturating_add(self.eval_episodes) > TRAIN_SEED_STRIDE {
            return bad("eval_seed_start", format!("evaluation seeds must stay below {TRAIN_SEED_STRIDE}, disjoint from training seeds"));
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr", format!("must be a positive number, got {}", self.lr));
        }
        if self.batch_size == Some(0) {
            return bad("batch_size", "must be at least 1".into());
        }
        if self.grad_steps == Some(0) {
            return bad("grad_steps", "must be at least 1".into());
        }
        if self.frame_stack == 0 {
            return bad("frame_stack", "must be at least 1".into());
        }
        if self.is_metadrive() && self.frame_stack != 1 {
            return bad("frame_stack", "frame stacking is a MiniGrid option".into());
        }
        if !self.is_metadrive() && (self.split.is_some() || self.eval_split.is_some()) {
            return bad("split", format!("scenario splits are MetaDrive options; `{}` has none", self.env));
        }
        if !(self.aim.delta > 0.0 && self.aim.delta < 1.0) {
            return bad("aim.delta", format!("must lie in (0, 1), got {}", self.aim.delta));
        }
        if !(0.0..=1.0).contains(&self.aim.gamma) || !(0.0..=1.0).contains(&self.aim.tau) {
            return bad("aim.gamma / aim.tau", "must lie in [0, 1]".into());
        }
        if !(0.0..=1.0).contains(&self.pvp.gamma) || !(0.0..=1.0).contains(&self.pvp.tau) {
            return bad("pvp.gamma / pvp.tau", "must lie in [0, 1]".into());
        }
        if self.aim.warmup_steps == Some(0) {
            return bad("aim.warmup_steps", "must be at least 1".into());
        }
        self.ensemble_dagger.validate().map_err(TrainError::Config)?;
        self.thrifty_dagger.validate().map_err(TrainError::Config)?;
        Ok(())
    }

    /// Whether the environment is a driving one (continuous control, scenario splits).
    pub fn is_metadrive(&self) -> bool {
        aim_envs::registry::METADRIVE_IDS.contains(&self.env.as_str())
    }

    /// Options of the training environment (`eval = false`) or the evaluation one.
    pub fn make_options(&self, eval: bool) -> MakeOptions {
        if self.is_metadrive() {
            let split = if eval { self.eval_split.unwrap_or(Split::Test) } else { self.split.unwrap_or(Split::Train) };
            let split = (self.env != "MetaDrive-Toy-v0").then_some(split);
            return MakeOptions { split, ..MakeOptions::default() };
        }
        MakeOptions { actions: self.actions, frame_stack: self.frame_stack, ..MakeOptions::default() }
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("config serialises")
    }
}

/// Errors of training and evaluation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Env(#[from] aim_envs::EnvError),
    #[error(transparent)]
    Spaces(#[from] crate::agent::SpaceError),
    #[error(transparent)]
    Expert(#[from] crate::expert::ExpertError),
    #[error(transparent)]
    Net(#[from] crate::nets::NetError),
    #[error("{0}")]
    Run(String),
    /// The progress callback asked to stop; the run can be resumed from its last saved state.
    #[error("interrupted; resume with --resume")]
    Interrupted,
    #[error("{what} `{path}`: {source}")]
    Io { what: &'static str, path: PathBuf, source: std::io::Error },
}

/// One row of `metrics.csv`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MetricsRow {
    pub expert_involved_steps: u64,
    pub expert_data: u64,
    pub total_steps: u64,
    pub episodes: u64,
    /// Overall: expert data / total steps so far.
    pub intervention_rate: f64,
    /// Expert-controlled share of the steps since the previous row.
    pub window_intervention_rate: f64,
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    pub beta: Option<f64>,
    pub eps: Option<f64>,
    /// Mean BC loss since the previous row.
    pub policy_loss: Option<f64>,
    /// Mean proxy-Q loss J since the previous row.
    pub proxy_q_loss: Option<f64>,
    /// Mean route completion of the evaluation (driving only).
    #[serde(default)]
    pub route_completion: Option<f64>,
    /// Mean episode cost of the evaluation.
    #[serde(default)]
    pub mean_cost: f64,
    pub wall_s: f64,
}

impl MetricsRow {
    pub const HEADER: &'static str = "expert_involved_steps,expert_data,total_steps,episodes,intervention_rate,window_intervention_rate,success_rate,mean_return,mean_length,beta,eps,policy_loss,proxy_q_loss,route_completion,mean_cost,wall_s";

    fn csv(&self) -> String {
        let o = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3}",
            self.expert_involved_steps,
            self.expert_data,
            self.total_steps,
            self.episodes,
            self.intervention_rate,
            self.window_intervention_rate,
            self.success_rate,
            self.mean_return,
            self.mean_length,
            o(self.beta),
            o(self.eps),
            o(self.policy_loss),
            o(self.proxy_q_loss),
            o(self.route_completion),
            self.mean_cost,
            self.wall_s
        )
    }
}

/// Figures of a checkpoint in the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CheckpointFigures {
    pub success_rate: f64,
    pub mean_return: f64,
    pub mean_length: f64,
    /// Mean route completion (driving only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub route_completion: Option<f64>,
    /// Mean episode cost.
    #[serde(default)]
    pub mean_cost: f64,
    /// Expert-involved steps when the checkpoint was taken.
    pub expert_involved_steps: u64,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    pub method: String,
    pub env: String,
    pub seed: u64,
    pub expert_involved_steps: u64,
    pub expert_data: u64,
    pub total_steps: u64,
    pub intervention_rate: f64,
    pub takeovers: u64,
    pub episodes: u64,
    pub best: CheckpointFigures,
    pub last: CheckpointFigures,
    /// Intervention rate (expert-controlled share) in each quarter of the steps after warm-up.
    pub intervention_rate_quarters: [f64; 4],
    pub wall_s: f64,
}

/// What the loop reports as it goes.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub expert_involved_steps: u64,
    pub budget: u64,
    pub total_steps: u64,
    pub last_eval: Option<EvalResult>,
}

/// Everything a run holds in memory; what `state/` saves.
pub struct Run {
    pub cfg: TrainConfig,
    pub spaces: Spaces,
    env: Box<dyn Env>,
    eval_env: Box<dyn Env>,
    expert: Box<dyn Expert>,
    pub learner: Learner,
    pub method: Box<dyn Method>,
    pub acc: Accounting,
    pub rows: Vec<MetricsRow>,
    /// Per step: bit 0 expert acted, bit 1 expert involved, bit 2 during warm-up.
    pub control_log: Vec<u8>,
    best: Option<CheckpointFigures>,
    next_eval: u64,
    losses: LossMeans,
    window_start: (u64, u64),
    wall_offset: f64,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
struct LossMeans {
    policy: (f64, u64),
    proxy_q: (f64, u64),
}

impl LossMeans {
    fn add(&mut self, l: Losses) {
        if let Some(p) = l.policy {
            self.policy.0 += p as f64;
            self.policy.1 += 1;
        }
        if let Some(q) = l.proxy_q {
            self.proxy_q.0 += q as f64;
            self.proxy_q.1 += 1;
        }
    }
    fn take(&mut self) -> (Option<f64>, Option<f64>) {
        let m = |(s, n): (f64, u64)| (n > 0).then(|| s / n as f64);
        let out = (m(self.policy), m(self.proxy_q));
        *self = Self::default();
        out
    }
}

/// Makes the method named by the configuration.
fn make_method(cfg: &TrainConfig, spaces: &Spaces, seed: u64) -> Box<dyn Method> {
    match cfg.method.as_str() {
        "bc" => Box::new(Bc),
        "hg-dagger" => Box::new(HgDagger { expert_eps: cfg.expert_eps as f32 }),
        "aim" => Box::new(Aim::new(cfg.aim.clone(), cfg.expert_eps as f32, QNet::new(spaces, cfg.lr as f32, seed))),
        // AIM with `aim.td = false`, set by `TrainConfig::resolve`.
        "aim-no-td" => Box::new(Aim::new(cfg.aim.clone(), cfg.expert_eps as f32, QNet::new(spaces, cfg.lr as f32, seed)).variant("aim-no-td", Objective::Labels)),
        "aim-reward" => Box::new(aim_reward(cfg.aim.clone(), cfg.expert_eps as f32, QNet::new(spaces, cfg.lr as f32, seed))),
        "pvp" => Box::new(Pvp::new(cfg.pvp.clone(), cfg.expert_eps as f32, QNet::new(spaces, cfg.lr as f32, seed))),
        "ensemble-dagger" => Box::new(EnsembleDagger::new(cfg.ensemble_dagger.clone(), spaces, cfg.lr as f32, seed)),
        "thrifty-dagger" => Box::new(ThriftyDagger::new(cfg.thrifty_dagger.clone(), spaces, cfg.lr as f32, seed)),
        other => unreachable!("validated method {other}"),
    }
}

impl Run {
    /// A fresh run from a configuration (resolved and validated here).
    pub fn new(cfg: TrainConfig) -> Result<Self, TrainError> {
        let probe = aim_envs::make_with(&cfg.env, &cfg.make_options(false))?;
        let spaces = Spaces::new(&probe.observation_space(), &probe.action_space())?;
        let cfg = cfg.resolve(&spaces)?;
        let env = aim_envs::make_with(&cfg.env, &cfg.make_options(false))?;
        let eval_env = aim_envs::make_with(&cfg.env, &cfg.make_options(true))?;
        let expert = make_named_expert(&*env, cfg.actions, cfg.expert.as_deref())?;
        let s = cfg.seed;
        let learner = Learner {
            spaces: spaces.clone(),
            policy: Policy::new(&spaces, cfg.lr as f32, splitmix64(s ^ 0x9011C7)),
            human: Buffer::new(spaces.obs_dim, spaces.act_dim),
            novice: Buffer::new(spaces.obs_dim, spaces.act_dim),
            rng: Pcg64::from_seed(splitmix64(s ^ 0xBA7C4)),
            batch_size: cfg.batch_size.expect("resolved"),
            grad_steps: cfg.grad_steps.expect("resolved"),
        };
        let method = make_method(&cfg, &spaces, splitmix64(s ^ 0x9F0C5));
        Ok(Self {
            cfg,
            spaces,
            env,
            eval_env,
            expert,
            learner,
            method,
            acc: Accounting::default(),
            rows: Vec::new(),
            control_log: Vec::new(),
            best: None,
            next_eval: 0,
            losses: LossMeans::default(),
            window_start: (0, 0),
            wall_offset: 0.0,
        })
    }

    fn train_seed(&self, episode: u64) -> u64 {
        TRAIN_SEED_STRIDE * (self.cfg.seed + 1) + episode
    }

    fn done(&self) -> bool {
        self.acc.expert_involved_steps >= self.cfg.budget || self.acc.total_steps >= self.cfg.max_total_steps.expect("resolved")
    }

    /// Runs (or continues) training to the end of the budget. `dir`: the run directory, where
    /// checkpoints, metrics and the summary are written. `progress` is called after every step;
    /// returning false stops the run ([`TrainError::Interrupted`]) as a kill would.
    pub fn train(&mut self, dir: &Path, progress: &mut dyn FnMut(&Progress) -> bool) -> Result<Summary, TrainError> {
        let start = Instant::now();
        let wall = |offset: f64| offset + start.elapsed().as_secs_f64();
        while !self.done() {
            // One episode.
            let (mut obs, _) = self.env.reset(Some(self.train_seed(self.acc.episodes)));
            let mut s = encode_obs(&obs);
            let mut prev_expert = false;
            let mut evaluated = false;
            loop {
                if self.acc.expert_involved_steps >= self.next_eval {
                    self.evaluate(dir, wall(self.wall_offset))?;
                    evaluated = true;
                }
                if self.done() {
                    break;
                }
                let a_r = self.method.act(&s).unwrap_or_else(|| self.learner.policy.act(&s));
                let a_h = self.spaces.from_action(&self.expert.act(&*self.env, &obs)?);
                let warming = self.method.in_warm_up();
                let control = self.method.gate(&self.learner, &s, &a_r, &a_h, prev_expert);
                let a = if control.expert_acts { &a_h } else { &a_r };
                let step = self.env.step(&self.spaces.to_action(a))?;
                let s_next = encode_obs(&step.obs);
                let t = Transition { obs: s, action: a.clone(), next_obs: s_next.clone(), terminated: step.terminated, agent_action: a_r.clone() };
                if control.expert_acts {
                    // A takeover starts where the previous step of the episode was the agent's.
                    self.learner.human.push_step(&t, !prev_expert);
                } else {
                    self.learner.novice.push(&t);
                }
                self.method.observe_success(&self.learner, control, step.info.success);
                self.acc.record(control, prev_expert);
                self.control_log.push(control.expert_acts as u8 | (control.expert_involved as u8) << 1 | (warming as u8) << 2);
                let l = self.method.after_step(&mut self.learner, control);
                self.losses.add(l);
                prev_expert = control.expert_acts;
                let go_on = progress(&Progress {
                    expert_involved_steps: self.acc.expert_involved_steps,
                    budget: self.cfg.budget,
                    total_steps: self.acc.total_steps,
                    last_eval: self.rows.last().map(|r| EvalResult { episodes: self.cfg.eval_episodes, success_rate: r.success_rate, mean_return: r.mean_return, mean_length: r.mean_length, mean_cost: r.mean_cost, route_completion: r.route_completion }),
                });
                if !go_on {
                    return Err(TrainError::Interrupted);
                }
                if step.done() {
                    break;
                }
                s = s_next;
                obs = step.obs;
            }
            self.acc.episodes += 1;
            let l = self.method.after_episode(&mut self.learner);
            self.losses.add(l);
            if evaluated && !self.done() {
                state::save(self, dir, wall(self.wall_offset))?;
            }
        }
        // The final evaluation, unless one was just made at this very point.
        if self.rows.last().map(|r| r.total_steps) != Some(self.acc.total_steps) {
            self.evaluate(dir, wall(self.wall_offset))?;
        }
        let summary = self.summary(wall(self.wall_offset));
        state::save(self, dir, wall(self.wall_offset))?;
        state::write_atomic(&dir.join("summary.json"), serde_json::to_string_pretty(&summary).expect("json").as_bytes())?;
        Ok(summary)
    }

    /// Evaluates pi_r alone, appends a metrics row, and saves the best and last checkpoints.
    fn evaluate(&mut self, dir: &Path, wall_s: f64) -> Result<(), TrainError> {
        let (method, policy) = (&self.method, &self.learner.policy);
        let mut act = |s: &[f32]| method.act(s).unwrap_or_else(|| policy.act(s));
        let r = evaluate_with(&mut *self.eval_env, &mut act, &self.spaces, self.cfg.eval_episodes, self.cfg.eval_seed_start)?;
        let (policy_loss, proxy_q_loss) = self.losses.take();
        let g = self.method.gate_values();
        let (t0, e0) = self.window_start;
        let dt = self.acc.total_steps - t0;
        let row = MetricsRow {
            expert_involved_steps: self.acc.expert_involved_steps,
            expert_data: self.acc.expert_data,
            total_steps: self.acc.total_steps,
            episodes: self.acc.episodes,
            intervention_rate: self.acc.intervention_rate(),
            window_intervention_rate: if dt == 0 { 0.0 } else { (self.acc.expert_data - e0) as f64 / dt as f64 },
            success_rate: r.success_rate,
            mean_return: r.mean_return,
            mean_length: r.mean_length,
            beta: g.beta.filter(|b| b.is_finite()),
            eps: g.eps,
            policy_loss,
            proxy_q_loss,
            route_completion: r.route_completion,
            mean_cost: r.mean_cost,
            wall_s,
        };
        self.window_start = (self.acc.total_steps, self.acc.expert_data);
        let figures = CheckpointFigures {
            success_rate: r.success_rate,
            mean_return: r.mean_return,
            mean_length: r.mean_length,
            route_completion: r.route_completion,
            mean_cost: r.mean_cost,
            expert_involved_steps: self.acc.expert_involved_steps,
        };
        let better = match self.best {
            None => true,
            Some(b) => (r.success_rate, r.mean_return) > (b.success_rate, b.mean_return),
        };
        state::save_checkpoint(&*self.method, &self.learner.policy, &dir.join("last.safetensors"))?;
        if better {
            self.best = Some(figures);
            state::save_checkpoint(&*self.method, &self.learner.policy, &dir.join("best.safetensors"))?;
        }
        self.rows.push(row);
        write_metrics(dir, &self.rows)?;
        self.next_eval = (self.acc.expert_involved_steps / self.cfg.eval_every + 1) * self.cfg.eval_every;
        Ok(())
    }

    fn summary(&self, wall_s: f64) -> Summary {
        let last = self.rows.last().expect("evaluated at the end");
        // Quarters of the steps after warm-up.
        let after: Vec<u8> = self.control_log.iter().copied().filter(|c| c & 4 == 0).collect();
        let mut quarters = [0.0; 4];
        for (q, slot) in quarters.iter_mut().enumerate() {
            let (a, b) = (after.len() * q / 4, after.len() * (q + 1) / 4);
            if b > a {
                *slot = after[a..b].iter().filter(|&&c| c & 1 == 1).count() as f64 / (b - a) as f64;
            }
        }
        Summary {
            method: self.cfg.method.clone(),
            env: self.cfg.env.clone(),
            seed: self.cfg.seed,
            expert_involved_steps: self.acc.expert_involved_steps,
            expert_data: self.acc.expert_data,
            total_steps: self.acc.total_steps,
            intervention_rate: self.acc.intervention_rate(),
            takeovers: self.acc.takeovers,
            episodes: self.acc.episodes,
            best: self.best.unwrap_or_default(),
            last: CheckpointFigures {
                success_rate: last.success_rate,
                mean_return: last.mean_return,
                mean_length: last.mean_length,
                route_completion: last.route_completion,
                mean_cost: last.mean_cost,
                expert_involved_steps: last.expert_involved_steps,
            },
            intervention_rate_quarters: quarters,
            wall_s,
        }
    }

    /// The resumable state besides networks and buffers.
    pub(crate) fn scalars(&self, wall_s: f64) -> serde_json::Value {
        serde_json::json!({
            "acc": self.acc,
            "rows": self.rows,
            "best": self.best,
            "next_eval": self.next_eval,
            "losses": self.losses,
            "window_start": self.window_start,
            "wall_s": wall_s,
            "rng": rng_to_json(&self.learner.rng.state()),
            "method": self.method.state(),
        })
    }

    pub(crate) fn restore_scalars(&mut self, v: &serde_json::Value) -> Result<(), String> {
        let get = |k: &str| v.get(k).cloned().ok_or_else(|| format!("missing `{k}`"));
        self.acc = serde_json::from_value(get("acc")?).map_err(|e| e.to_string())?;
        self.rows = serde_json::from_value(get("rows")?).map_err(|e| e.to_string())?;
        self.best = serde_json::from_value(get("best")?).map_err(|e| e.to_string())?;
        self.next_eval = serde_json::from_value(get("next_eval")?).map_err(|e| e.to_string())?;
        self.losses = serde_json::from_value(get("losses")?).map_err(|e| e.to_string())?;
        self.window_start = serde_json::from_value(get("window_start")?).map_err(|e| e.to_string())?;
        self.wall_offset = get("wall_s")?.as_f64().unwrap_or(0.0);
        self.learner.rng = Pcg64::from_state(rng_from_json(&get("rng")?)?);
        self.method.restore(&get("method")?)
    }
}

fn rng_to_json(s: &Pcg64State) -> serde_json::Value {
    serde_json::json!({ "state": s.state.to_string(), "inc": s.inc.to_string(), "has_uint32": s.has_uint32, "uinteger": s.uinteger })
}

fn rng_from_json(v: &serde_json::Value) -> Result<Pcg64State, String> {
    let num = |k: &str| v[k].as_str().and_then(|s| s.parse::<u128>().ok()).ok_or_else(|| format!("rng `{k}`"));
    Ok(Pcg64State {
        state: num("state")?,
        inc: num("inc")?,
        has_uint32: v["has_uint32"].as_bool().ok_or("rng has_uint32")?,
        uinteger: v["uinteger"].as_u64().ok_or("rng uinteger")? as u32,
    })
}

/// Rewrites `metrics.csv` with all rows (atomically).
fn write_metrics(dir: &Path, rows: &[MetricsRow]) -> Result<(), TrainError> {
    let mut text = String::from(MetricsRow::HEADER);
    text.push('\n');
    for r in rows {
        text.push_str(&r.csv());
        text.push('\n');
    }
    state::write_atomic(&dir.join("metrics.csv"), text.as_bytes())
}

/// Starts a new run in `dir`, which must not exist or be empty.
pub fn start(cfg: TrainConfig, dir: &Path, progress: &mut dyn FnMut(&Progress) -> bool) -> Result<Summary, TrainError> {
    if dir.exists() {
        let empty = std::fs::read_dir(dir).map_err(|source| TrainError::Io { what: "cannot read run directory", path: dir.into(), source })?.next().is_none();
        if !empty {
            return Err(TrainError::Run(format!(
                "`{}` is not empty: refusing to overwrite it (resume a run with --resume {}, or choose another --out)",
                dir.display(),
                dir.display()
            )));
        }
    }
    let mut run = Run::new(cfg)?;
    std::fs::create_dir_all(dir).map_err(|source| TrainError::Io { what: "cannot create run directory", path: dir.into(), source })?;
    state::write_atomic(&dir.join("config.toml"), run.cfg.to_toml().as_bytes())?;
    run.train(dir, progress)
}

/// Loads a run directory's configuration (`config.toml`).
pub fn load_config(dir: &Path) -> Result<TrainConfig, TrainError> {
    let path = dir.join("config.toml");
    if !dir.is_dir() {
        return Err(TrainError::Run(format!("`{}` is not a directory", dir.display())));
    }
    let text = std::fs::read_to_string(&path)
        .map_err(|_| TrainError::Run(format!("`{}` is not a run directory: it has no config.toml", dir.display())))?;
    toml::from_str(&text).map_err(|e| TrainError::Config(format!("{}: {e}", path.display())))
}

/// Continues the run in `dir` from its last saved state (or from the start if none was saved).
/// A finished run is reported as it is.
pub fn resume(dir: &Path, progress: &mut dyn FnMut(&Progress) -> bool) -> Result<Summary, TrainError> {
    let cfg = load_config(dir)?;
    let mut run = Run::new(cfg)?;
    state::load(&mut run, dir)?;
    if run.done() {
        if let Ok(text) = std::fs::read_to_string(dir.join("summary.json")) {
            if let Ok(s) = serde_json::from_str(&text) {
                return Ok(s);
            }
        }
    }
    run.train(dir, progress)
}

/// Evaluates the weights at `path` (a run's `best.safetensors` or `last.safetensors`) with the
/// run's configuration, on `episodes` episodes from `seed_start` (default: the run's
/// evaluation seeds).
pub fn evaluate_checkpoint(cfg: TrainConfig, path: &Path, episodes: u64, seed_start: Option<u64>) -> Result<(EvalResult, TrainConfig), TrainError> {
    let probe = aim_envs::make_with(&cfg.env, &cfg.make_options(true))?;
    let spaces = Spaces::new(&probe.observation_space(), &probe.action_space())?;
    let cfg = cfg.resolve(&spaces)?;
    let mut env = aim_envs::make_with(&cfg.env, &cfg.make_options(true))?;
    let mut policy = Policy::new(&spaces, cfg.lr as f32, 0);
    // What the method acts with (pi_r, or an ensemble).
    let mut method = make_method(&cfg, &spaces, 0);
    method.load_checkpoint(&mut policy, path)?;
    let mut act = |s: &[f32]| method.act(s).unwrap_or_else(|| policy.act(s));
    let r = evaluate_with(&mut *env, &mut act, &spaces, episodes, seed_start.unwrap_or(cfg.eval_seed_start))?;
    Ok((r, cfg))
}

/// Checks shared by the methods' tests.
#[cfg(test)]
pub(crate) mod test_support {
    use super::*;

    /// Trains `cfg()` twice (the same summary), interrupts a third copy after 120 steps and
    /// resumes it (the same summary again), and re-evaluates the last checkpoint (the run's last
    /// figures). Returns the summary and the directory holding the first run (as `r/`).
    pub(crate) fn deterministic_resumable_run(cfg: impl Fn() -> TrainConfig) -> (Summary, tempfile::TempDir) {
        let a = tempfile::tempdir().unwrap();
        let full = start(cfg(), &a.path().join("r"), &mut |_| true).unwrap();
        let b = tempfile::tempdir().unwrap();
        let again = start(cfg(), &b.path().join("r"), &mut |_| true).unwrap();
        assert_eq!(Summary { wall_s: 0.0, ..full.clone() }, Summary { wall_s: 0.0, ..again });
        assert!(full.total_steps > full.expert_involved_steps, "the agent drove some steps: {full:?}");
        let dir = b.path().join("cut");
        let err = start(cfg(), &dir, &mut |p| p.total_steps < 120).unwrap_err();
        assert!(matches!(err, TrainError::Interrupted));
        let resumed = resume(&dir, &mut |_| true).unwrap();
        assert_eq!(Summary { wall_s: 0.0, ..resumed }, Summary { wall_s: 0.0, ..full.clone() });
        let run = load_config(&a.path().join("r")).unwrap();
        let (r, _) = evaluate_checkpoint(run, &a.path().join("r/last.safetensors"), 2, None).unwrap();
        assert_eq!((r.success_rate, r.mean_return), (full.last.success_rate, full.last.mean_return));
        (full, a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(method: &str, seed: u64) -> TrainConfig {
        let mut c = TrainConfig::new("MiniGrid-MultiRoom-N2-S4-v0", method);
        c.seed = seed;
        c.budget = 120;
        c.eval_every = 40;
        c.eval_episodes = 3;
        c.batch_size = Some(16);
        c.grad_steps = Some(2);
        c.max_total_steps = Some(600);
        c
    }

    fn without_wall(mut rows: Vec<MetricsRow>) -> Vec<MetricsRow> {
        rows.iter_mut().for_each(|r| r.wall_s = 0.0);
        rows
    }

    #[test]
    fn same_config_and_seed_give_the_same_run() {
        for method in METHODS {
            let a = tempfile::tempdir().unwrap();
            let b = tempfile::tempdir().unwrap();
            let sa = start(tiny(method, 3), &a.path().join("r"), &mut |_| true).unwrap();
            let sb = start(tiny(method, 3), &b.path().join("r"), &mut |_| true).unwrap();
            assert_eq!(Summary { wall_s: 0.0, ..sa.clone() }, Summary { wall_s: 0.0, ..sb }, "{method}");
            let ma = std::fs::read_to_string(a.path().join("r/metrics.csv")).unwrap();
            let mb = std::fs::read_to_string(b.path().join("r/metrics.csv")).unwrap();
            let strip = |s: &str| s.lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect::<Vec<_>>();
            assert_eq!(strip(&ma), strip(&mb), "{method}");
            // The run ends when the budget is spent or at the total-step cap.
            assert!(sa.expert_involved_steps == 120 || sa.total_steps == 600, "{method}: {sa:?}");
        }
    }

    #[test]
    fn an_interrupted_run_resumes_to_the_same_result() {
        for method in ["aim", "hg-dagger", "pvp"] {
            let whole = tempfile::tempdir().unwrap();
            let full = start(tiny(method, 1), &whole.path().join("r"), &mut |_| true).unwrap();
            let cut = tempfile::tempdir().unwrap();
            let dir = cut.path().join("r");
            let err = start(tiny(method, 1), &dir, &mut |p| p.total_steps < 70).unwrap_err();
            assert!(matches!(err, TrainError::Interrupted));
            assert!(!dir.join("summary.json").exists());
            let resumed = resume(&dir, &mut |_| true).unwrap();
            assert_eq!(Summary { wall_s: 0.0, ..resumed }, Summary { wall_s: 0.0, ..full }, "{method}");
            let a: Vec<MetricsRow> = without_wall(read_rows(&whole.path().join("r")));
            let b: Vec<MetricsRow> = without_wall(read_rows(&dir));
            assert_eq!(a, b, "{method}");
        }
    }

    #[test]
    fn pvp_runs_are_deterministic_over_a_few_hundred_steps() {
        // Both actors; the q-greedy one acts by a copy of Q, so Q's training steers the run.
        for actor in [PvpActor::Bc, PvpActor::QGreedy] {
            let cfg = || {
                let mut c = tiny("pvp", 5);
                c.budget = 300;
                c.eval_every = 100;
                c.pvp.actor = actor;
                c
            };
            let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
            let sa = start(cfg(), &a.path().join("r"), &mut |_| true).unwrap();
            let sb = start(cfg(), &b.path().join("r"), &mut |_| true).unwrap();
            assert_eq!(Summary { wall_s: 0.0, ..sa.clone() }, Summary { wall_s: 0.0, ..sb }, "{actor:?}");
            assert_eq!(without_wall(read_rows(&a.path().join("r"))), without_wall(read_rows(&b.path().join("r"))), "{actor:?}");
            // Human-gated: every step is expert-involved.
            assert_eq!((sa.expert_involved_steps, sa.total_steps), (300, 300), "{actor:?}");
            assert!(read_rows(&a.path().join("r")).iter().skip(1).all(|r| r.proxy_q_loss.is_some()));
        }
    }

    #[test]
    fn pvp_td3_actor_trains_the_policy_through_q_on_continuous_actions() {
        let cfg = || {
            let mut c = TrainConfig::new("MetaDrive-Toy-v0", "pvp");
            c.budget = 60;
            c.eval_every = 30;
            c.eval_episodes = 1;
            c.batch_size = Some(16);
            c.pvp.actor = PvpActor::Td3;
            c
        };
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let sa = start(cfg(), &a.path().join("r"), &mut |_| true).unwrap();
        let sb = start(cfg(), &b.path().join("r"), &mut |_| true).unwrap();
        assert_eq!(Summary { wall_s: 0.0, ..sa }, Summary { wall_s: 0.0, ..sb });
        let rows = read_rows(&a.path().join("r"));
        // The policy loss is the actor's -mean Q, reported once training has begun.
        assert!(rows.iter().skip(1).all(|r| r.policy_loss.is_some() && r.proxy_q_loss.is_some()), "{rows:?}");
    }

    #[test]
    fn method_options_appear_in_the_resolved_config() {
        let d = tempfile::tempdir().unwrap();
        start(tiny("aim-no-td", 0), &d.path().join("r"), &mut |p| p.total_steps < 1).unwrap_err();
        let cfg = load_config(&d.path().join("r")).unwrap();
        assert!(!cfg.aim.td, "aim-no-td is AIM with J_TD = 0");
        let text = std::fs::read_to_string(d.path().join("r/config.toml")).unwrap();
        assert!(text.contains("[pvp]") && text.contains("takeover_start_stop_td = true") && text.contains("actor = \"bc\""), "{text}");
        let mut c = TrainConfig::new("MetaDrive-Toy-v0", "pvp");
        c.pvp.actor = PvpActor::QGreedy;
        let e = Run::new(c).err().unwrap().to_string();
        assert!(e.contains("`pvp.actor`"), "{e}");
        let mut c = TrainConfig::new("MiniGrid-MultiRoom-N2-S4-v0", "pvp");
        c.pvp.actor = PvpActor::Td3;
        let e = Run::new(c).err().unwrap().to_string();
        assert!(e.contains("`pvp.actor`") && e.contains("continuous"), "{e}");
        let e = toml::from_str::<TrainConfig>("env = \"x\"\nmethod = \"pvp\"\n[pvp]\ntua = 0.1\n").unwrap_err().to_string();
        assert!(e.contains("tua"), "{e}");
    }

    fn read_rows(dir: &Path) -> Vec<MetricsRow> {
        // The rows as the state keeps them: the same numbers metrics.csv prints.
        let cfg = load_config(dir).unwrap();
        let mut run = Run::new(cfg).unwrap();
        state::load(&mut run, dir).unwrap();
        run.rows
    }

    #[test]
    fn a_non_empty_directory_is_never_overwritten() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join("keep.txt"), "x").unwrap();
        let err = start(tiny("bc", 0), d.path(), &mut |_| true).unwrap_err().to_string();
        assert!(err.contains("refusing to overwrite"), "{err}");
        assert_eq!(std::fs::read_to_string(d.path().join("keep.txt")).unwrap(), "x");
        let err = resume(d.path(), &mut |_| true).unwrap_err().to_string();
        assert!(err.contains("not a run directory"), "{err}");
    }

    #[test]
    fn bad_values_are_named() {
        let mut c = tiny("bc", 0);
        c.budget = 0;
        assert!(Run::new(c).err().unwrap().to_string().contains("`budget`"));
        let c = tiny("dagger", 0);
        let e = Run::new(c).err().unwrap().to_string();
        assert!(e.contains("unknown method `dagger`") && e.contains("hg-dagger"), "{e}");
        let e = toml::from_str::<TrainConfig>("env = \"x\"\nmethod = \"bc\"\nbugdet = 3\n").unwrap_err().to_string();
        assert!(e.contains("bugdet"), "{e}");
    }
}
