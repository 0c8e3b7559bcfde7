//! A training run one step at a time, driven from outside: [`Session`] holds everything of a
//! run but its environment and its expert (the method, pi_r, B_h and B_r, the accounting, the
//! metrics, the best checkpoint), and [`Interactive`] adds a run directory and the protocol of a
//! step, so that a caller who owns the environment and the expert (a Python loop, a robot, a
//! person at a keyboard) trains exactly as `aim train` does:
//!
//! ```text
//! seed = run.next_episode_seed()             # reset the environment with it
//! loop:
//!     if run.evaluation_due(): evaluate pi_r alone, then run.record_evaluation(figures)
//!     if run.done(): break
//!     a_r, asks = run.propose(s)             # the agent's action; does it ask for help?
//!     a = run.act(a_h if asks else None)     # the gate: the action to execute
//!     s', r, terminated, truncated = env.step(a)
//!     run.observe(s', r, terminated, truncated, success, cost)   # stores, trains
//! run.finish()                               # the final evaluation must be recorded first
//! ```
//!
//! The expert is asked for a_h only where the method involves it ([`Method::asks`]): every
//! step of a human-gated method and of a warm-up, the steps of a takeover, and where a
//! robot-gated method's switch-to-human test holds. The native loop ([`crate::train::Run`]) is
//! this protocol with the registry's environment and simulated expert; a unit test drives a
//! [`Session`] by hand and gets the same run, for every method.

use std::path::{Path, PathBuf};
use std::time::Instant;

use aim_envs::rng::{splitmix64, Pcg64};
use aim_envs::Observation;

use crate::agent::{encode_obs, Policy};
use crate::algo::{Learner, Losses, Method};
use crate::buffer::{Buffer, Transition};
use crate::config::{Resolved, TrainConfig};
use crate::error::TrainError;
use crate::eval::EvalResult;
use crate::gate::{Accounting, Control};
use crate::metrics::{quarters, write_metrics, CheckpointFigures, LossMeans, MetricsRow, Summary};
use crate::state::{self, EpisodeProgress, RunState, Scalars};

/// Written into a run directory whose training diverged (what happened, as JSON).
pub const FAILED_FILE: &str = "failed.json";

/// Everything a run holds in memory but its environments and expert; what `state/` saves.
pub struct Session {
    pub cfg: Resolved,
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
    /// Wall time of the run before this process (a resumed run's).
    pub wall_offset: f64,
}

impl Session {
    /// A fresh run of a resolved configuration: pi_r, the buffers and the method, seeded.
    pub fn new(cfg: Resolved) -> Self {
        let s = cfg.seed;
        let spaces = cfg.spaces.clone();
        let learner = Learner {
            policy: Policy::new(&spaces, cfg.methods.lr, splitmix64(s ^ 0x9011C7)),
            human: Buffer::new(spaces.obs_dim, spaces.act_dim),
            novice: Buffer::new(spaces.obs_dim, spaces.act_dim),
            rng: Pcg64::from_seed(splitmix64(s ^ 0xBA7C4)),
            batch_size: cfg.batch_size,
            grad_steps: cfg.grad_steps,
            schedule: crate::algo::BurstSchedule { every: cfg.policy_delay, trained_at: 0 },
            spaces,
        };
        let method = cfg.method.build(&cfg.methods, &cfg.spaces, splitmix64(s ^ 0x9F0C5));
        Self {
            cfg,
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
        }
    }

    /// The budget of expert-involved steps is spent, or the total-step horizon reached.
    pub fn done(&self) -> bool {
        self.acc.expert_involved_steps >= self.cfg.budget || self.acc.total_steps >= self.cfg.max_total_steps
    }

    /// An evaluation is due before the next step (every `eval_every` expert-involved steps,
    /// and at 0).
    pub fn evaluation_due(&self) -> bool {
        self.acc.expert_involved_steps >= self.next_eval
    }

    /// The episodes of the evaluation due now ([`crate::eval::eval_plan`] at the expert-involved
    /// steps so far).
    pub fn eval_plan(&self) -> Vec<(u64, u64)> {
        crate::eval::eval_plan(&self.cfg, self.acc.expert_involved_steps)
    }

    /// The seed of the next training episode.
    pub fn next_episode_seed(&self) -> u64 {
        self.cfg.train_seed(self.acc.episodes)
    }

    /// The agent's action a_r at encoded state `s`: mu_r(s), or the method's own actor.
    pub fn propose(&self, s: &[f32]) -> Vec<f32> {
        self.method.act(s).unwrap_or_else(|| self.learner.policy.act(s))
    }

    /// Whether the expert must give a_h at `s` with proposal `a_r` ([`Method::asks`]).
    pub fn asks(&self, s: &[f32], a_r: &[f32]) -> bool {
        self.method.asks(&self.learner, s, a_r)
    }

    /// The gate: who acts at `s`. Where [`Session::asks`] was false, `a_h` is not read.
    pub fn gate(&mut self, s: &[f32], a_r: &[f32], a_h: &[f32]) -> Control {
        self.method.gate(&self.learner, s, a_r, a_h)
    }

    /// Records an executed step `t` under `control` (`warming`: taken in the warm-up; `success`:
    /// the environment's task-success flag), stores it in B_h or B_r, and trains. Returns
    /// whether the step started a takeover.
    pub fn record(&mut self, dir: &Path, t: &Transition, control: Control, warming: bool, success: bool) -> Result<bool, TrainError> {
        let takeover_start = self.acc.record(control);
        if control.expert_acts {
            self.learner.human.push_step(t, takeover_start);
        } else {
            self.learner.novice.push(t);
        }
        self.method.observe_success(&self.learner, control, success);
        self.control_log.push(control.expert_acts as u8 | (control.expert_involved as u8) << 1 | (warming as u8) << 2);
        let l = self.method.after_step(&mut self.learner, control);
        self.check_losses(dir, l)?;
        self.losses.add(l);
        Ok(takeover_start)
    }

    /// Records the end of an episode (terminated or truncated) and trains what trains then.
    pub fn end_episode(&mut self, dir: &Path) -> Result<(), TrainError> {
        self.acc.end_episode();
        let l = self.method.after_episode(&mut self.learner);
        self.check_losses(dir, l)?;
        self.losses.add(l);
        Ok(())
    }

    /// The agent alone, greedily: what evaluations act with.
    pub fn actor(&self) -> impl Fn(&[f32]) -> Vec<f32> + '_ {
        |s| self.propose(s)
    }

    /// The figures of the latest evaluation.
    pub fn last_eval(&self) -> Option<EvalResult> {
        self.rows.last().map(|r| EvalResult { episodes: self.cfg.eval_episodes, success_rate: r.success_rate, mean_return: r.mean_return, mean_length: r.mean_length, mean_cost: r.mean_cost, route_completion: r.route_completion, crash_rate: r.crash_rate })
    }

    /// Records an evaluation of the agent alone made now: appends a metrics row, writes
    /// `metrics.csv`, saves the last checkpoint and, if better, the best one.
    pub fn record_evaluation(&mut self, dir: &Path, r: EvalResult, wall_s: f64) -> Result<(), TrainError> {
        self.check_weights(dir)?;
        let (policy_loss, aux_loss) = self.losses.take();
        let mut method_columns: Vec<(String, Option<f64>)> = Vec::new();
        if let Some(name) = self.cfg.method.aux_loss_column() {
            method_columns.push((name.to_string(), aux_loss));
        }
        method_columns.extend(self.method.gate_values().into_iter().map(|(k, v)| (k.to_string(), v)));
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
            route_completion: r.route_completion,
            mean_cost: r.mean_cost,
            crash_rate: r.crash_rate,
            policy_loss,
            method: method_columns,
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
        self.save_checkpoint(&dir.join("last.safetensors"))?;
        if better {
            self.best = Some(figures);
            self.save_checkpoint(&dir.join("best.safetensors"))?;
        }
        self.rows.push(row);
        write_metrics(dir, &self.rows)?;
        self.next_eval = (self.acc.expert_involved_steps / self.cfg.eval_every + 1) * self.cfg.eval_every;
        Ok(())
    }

    /// Whether the last evaluation was made at this very step (then the run needs no final one).
    pub fn evaluated_now(&self) -> bool {
        self.rows.last().map(|r| r.total_steps) == Some(self.acc.total_steps)
    }

    /// Saves what the method acts with ([`Method::save_checkpoint`]; pi_r by default), atomically.
    fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        state::write_atomic_with(path, |tmp| self.method.save_checkpoint(&self.learner.policy, tmp))
    }

    /// The health check after every update: a non-finite loss stops the run.
    fn check_losses(&self, dir: &Path, l: Losses) -> Result<(), TrainError> {
        let named = [("the policy loss (`policy_loss`)".to_string(), l.policy), (format!("`{}`", self.cfg.method.aux_loss_column().unwrap_or("proxy_q_loss")), l.proxy_q)];
        match named.into_iter().find(|(_, v)| v.is_some_and(|x| !x.is_finite())) {
            Some((what, Some(v))) => Err(self.diverged(dir, what, v as f64)),
            _ => Ok(()),
        }
    }

    /// The health check before anything is written: every network's weights are finite.
    pub fn check_weights(&self, dir: &Path) -> Result<(), TrainError> {
        let mut nets = vec![("policy".to_string(), self.learner.policy.snapshot()?)];
        for (name, net) in self.method.nets() {
            nets.push((name.to_string(), net.snapshot()?));
        }
        for (name, p) in self.method.policies() {
            nets.push((name, p.snapshot()?));
        }
        for (name, snap) in nets {
            if let Some(v) = snap.params.iter().find(|x| !x.is_finite()) {
                return Err(self.diverged(dir, format!("a weight of network `{name}`"), *v as f64));
            }
        }
        Ok(())
    }

    /// Records the divergence in `dir/failed.json` (so a sweep does not average or retry the
    /// run) and builds the error.
    fn diverged(&self, dir: &Path, what: String, value: f64) -> TrainError {
        let hint = format!("; lower `lr` (now {}) or check the configuration", self.cfg.methods.lr);
        let err = TrainError::Diverged { what, value, step: self.acc.total_steps, expert_involved: self.acc.expert_involved_steps, hint };
        let record = serde_json::json!({ "reason": "diverged", "message": err.to_string(), "total_steps": self.acc.total_steps });
        let _ = state::write_atomic(&dir.join(FAILED_FILE), serde_json::to_string_pretty(&record).expect("json").as_bytes());
        err
    }

    /// The final figures.
    pub fn summary(&self, wall_s: f64) -> Summary {
        let last = self.rows.last().expect("evaluated at the end");
        Summary {
            method: self.cfg.method.name().to_string(),
            env: self.cfg.env_id().to_string(),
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
            intervention_rate_quarters: quarters(&self.control_log),
            wall_s,
        }
    }

    /// Names of every network in the resumable state: pi_r, then the method's.
    fn net_names(&self) -> Vec<String> {
        let mut names = vec!["policy".to_string()];
        names.extend(self.method.nets().into_iter().map(|(n, _)| n.to_string()));
        names.extend(self.method.policies().into_iter().map(|(n, _)| n));
        names
    }

    /// The resumable state, as a plain value; `episode`: the unfinished episode it was saved in.
    pub fn state(&self, wall_s: f64, episode: Option<EpisodeProgress>) -> Result<RunState, TrainError> {
        let mut nets = vec![("policy".to_string(), self.learner.policy.snapshot()?)];
        for (name, net) in self.method.nets() {
            nets.push((name.to_string(), net.snapshot()?));
        }
        for (name, p) in self.method.policies() {
            nets.push((name, p.snapshot()?));
        }
        Ok(RunState {
            nets,
            human: self.learner.human.clone(),
            novice: self.learner.novice.clone(),
            control_log: self.control_log.clone(),
            scalars: Scalars {
                acc: self.acc,
                rows: self.rows.clone(),
                best: self.best,
                next_eval: self.next_eval,
                losses: self.losses,
                window_start: self.window_start,
                wall_s,
                rng: self.learner.rng.state().into(),
                method: self.method.save_state(),
                episode,
                policy_trained_at: self.learner.schedule.trained_at,
            },
            config_toml: self.cfg.config().to_toml(),
        })
    }

    /// Continues from the state saved in `dir`, if any; returns the unfinished episode it was
    /// saved in, if it was.
    pub fn restore(&mut self, dir: &Path) -> Result<Option<EpisodeProgress>, TrainError> {
        let spaces = &self.learner.spaces;
        let Some(st) = state::load(dir, &self.net_names(), spaces.obs_dim, spaces.act_dim)? else { return Ok(None) };
        let bad = |why: String| TrainError::Run(format!("`{}` holds a run state that does not fit its config: {why}", dir.display()));
        let mut nets = st.nets.into_iter();
        let (_, policy) = nets.next().expect("pi_r is the first network");
        self.learner.policy.restore(&policy).map_err(|e| bad(format!("policy: {e}")))?;
        for (name, q) in self.method.nets_mut() {
            let (_, snap) = nets.next().expect("one snapshot per name");
            q.restore(&snap).map_err(|e| bad(format!("{name}: {e}")))?;
        }
        for (name, p) in self.method.policies_mut() {
            let (_, snap) = nets.next().expect("one snapshot per name");
            p.restore(&snap).map_err(|e| bad(format!("{name}: {e}")))?;
        }
        self.learner.human = st.human;
        self.learner.novice = st.novice;
        self.control_log = st.control_log;
        let sc = st.scalars;
        self.acc = sc.acc;
        self.rows = sc.rows;
        self.best = sc.best;
        self.next_eval = sc.next_eval;
        self.losses = sc.losses;
        self.window_start = sc.window_start;
        self.wall_offset = sc.wall_s;
        self.learner.rng = Pcg64::from_state(sc.rng.to_state().map_err(bad)?);
        self.learner.schedule.trained_at = sc.policy_trained_at;
        self.method.load_state(&sc.method)?;
        Ok(sc.episode)
    }
}

/// Where an [`Interactive`] run is within a step.
#[derive(Debug, Clone, PartialEq)]
enum StepPhase {
    /// No episode is going on: reset the environment with [`Interactive::next_episode_seed`]
    /// and give its first observation to [`Interactive::begin_episode`].
    BetweenEpisodes,
    /// At state `s`: [`Interactive::propose`] next.
    AtState { s: Vec<f32> },
    /// a_r proposed at `s`: [`Interactive::act`] next.
    Proposed { s: Vec<f32>, a_r: Vec<f32>, asks: bool },
    /// The action was chosen: execute it, then [`Interactive::observe`].
    Acted { s: Vec<f32>, a_r: Vec<f32>, a: Vec<f32>, control: Control, warming: bool },
}

/// What the agent does at a state: its action, and whether it asks the expert for a_h.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    pub a_r: Vec<f32>,
    /// The expert must give a_h for this step (its answer decides or is recorded).
    pub asks: bool,
}

/// A [`Session`] in a run directory, driven one step at a time by a caller who owns the
/// environment and the expert (module docs). Writes the same files as `aim train`:
/// `config.toml`, `metrics.csv`, `best`/`last.safetensors`, `summary.json` and `state/`, saved
/// at the end of every episode in which an evaluation happened; [`Interactive::resume`]
/// continues from there with a new episode.
pub struct Interactive {
    session: Session,
    dir: PathBuf,
    phase: StepPhase,
    evaluated_this_episode: bool,
    started: Instant,
    _lock: state::DirLock,
}

impl Interactive {
    /// A new run of `cfg` in `dir` (which must not exist or be empty), on an environment of
    /// the registry (`env.id`) or an external one with the spaces `external` gives.
    pub fn start(cfg: &TrainConfig, external: Option<crate::agent::Spaces>, dir: &Path) -> Result<Self, TrainError> {
        let resolved = resolve_for(cfg, external)?;
        let lock = crate::train::claim_new_dir(dir, &resolved)?;
        Ok(Self::with(Session::new(resolved), dir, lock))
    }

    /// Continues the run in `dir` from its last saved state, with a new episode. `external`:
    /// the spaces of the environment, where it is not in the registry.
    pub fn resume(dir: &Path, external: Option<crate::agent::Spaces>) -> Result<Self, TrainError> {
        let cfg = crate::train::load_config(dir)?;
        let mut session = Session::new(resolve_for(&cfg, external)?);
        let lock = state::DirLock::acquire(dir, "run")?;
        state::remove_stale_temp_files(dir);
        state::remove_stale_temp_files(&dir.join("state"));
        if session.restore(dir)?.is_some() {
            return Err(TrainError::Run(format!("`{}` was saved in the middle of an episode by `aim train`: resume it with `aim train --resume`", dir.display())));
        }
        Ok(Self::with(session, dir, lock))
    }

    fn with(session: Session, dir: &Path, lock: state::DirLock) -> Self {
        Self { session, dir: dir.to_path_buf(), phase: StepPhase::BetweenEpisodes, evaluated_this_episode: false, started: Instant::now(), _lock: lock }
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn wall(&self) -> f64 {
        self.session.wall_offset + self.started.elapsed().as_secs_f64()
    }

    fn out_of_order(&self, call: &str) -> TrainError {
        let next = match self.phase {
            StepPhase::BetweenEpisodes => "begin_episode (with the first observation of a reset)",
            StepPhase::AtState { .. } => "propose",
            StepPhase::Proposed { .. } => "act",
            StepPhase::Acted { .. } => "observe (with what the environment returned)",
        };
        TrainError::Run(format!("{call} called out of order: the run expects {next} next"))
    }

    /// The budget is spent or the horizon reached: record the final evaluation (if
    /// [`Interactive::evaluation_due`]) and call [`Interactive::finish`].
    pub fn done(&self) -> bool {
        self.session.done()
    }

    /// The seed to reset the environment with for the next training episode (the native
    /// loop's: `TRAIN_SEED_STRIDE * (seed + 1) + episode`).
    pub fn next_episode_seed(&self) -> u64 {
        self.session.next_episode_seed()
    }

    /// The first observation of an episode (after a reset).
    pub fn begin_episode(&mut self, obs: &Observation) -> Result<(), TrainError> {
        if self.phase != StepPhase::BetweenEpisodes {
            return Err(self.out_of_order("begin_episode"));
        }
        let s = self.encode(obs)?;
        self.phase = StepPhase::AtState { s };
        Ok(())
    }

    /// An evaluation is due now: evaluate the agent alone ([`Interactive::actor`]) and give its
    /// figures to [`Interactive::record_evaluation`]. At the end of the run an evaluation is due
    /// unless one was made at its last step.
    pub fn evaluation_due(&self) -> bool {
        if self.session.done() {
            !self.session.evaluated_now()
        } else {
            self.session.evaluation_due()
        }
    }

    /// Records an evaluation made now (metrics row, checkpoints).
    pub fn record_evaluation(&mut self, r: EvalResult) -> Result<(), TrainError> {
        if matches!(self.phase, StepPhase::Proposed { .. } | StepPhase::Acted { .. }) {
            return Err(self.out_of_order("record_evaluation"));
        }
        let wall = self.wall();
        self.session.record_evaluation(&self.dir, r, wall)?;
        self.evaluated_this_episode = true;
        Ok(())
    }

    /// The agent's greedy action on an observation (what evaluations act with).
    pub fn predict(&self, obs: &Observation) -> Result<Vec<f32>, TrainError> {
        Ok(self.session.propose(&self.encode(obs)?))
    }

    /// The agent's action at the current state, and whether it asks the expert for a_h.
    pub fn propose(&mut self) -> Result<Proposal, TrainError> {
        let StepPhase::AtState { s } = &self.phase else { return Err(self.out_of_order("propose")) };
        if self.session.done() {
            return Err(TrainError::Run("the run is done (its budget is spent): record the final evaluation and finish".into()));
        }
        let s = s.clone();
        let a_r = self.session.propose(&s);
        let asks = self.session.asks(&s, &a_r);
        self.phase = StepPhase::Proposed { s, a_r: a_r.clone(), asks };
        Ok(Proposal { a_r, asks })
    }

    /// The gate's values at the current proposal (AIM's Q^I(s, a_r) and beta, an ensemble's
    /// uncertainty), for a live display; None before [`Interactive::propose`].
    pub fn step_values(&self) -> Option<crate::algo::StepValues> {
        match &self.phase {
            StepPhase::Proposed { s, a_r, .. } => Some(self.session.method.step_values(&self.session.learner, s, a_r)),
            _ => None,
        }
    }

    /// The gate, with the expert's a_h where the agent asked (else None, or a_h anyway: a
    /// watching simulated expert's answer is not used then). Returns the action to execute.
    pub fn act(&mut self, a_h: Option<&[f32]>) -> Result<Vec<f32>, TrainError> {
        let StepPhase::Proposed { s, a_r, asks } = &self.phase else { return Err(self.out_of_order("act")) };
        let (s, a_r, asks) = (s.clone(), a_r.clone(), *asks);
        let a_h = match a_h {
            Some(a) => {
                self.check_action(a, "a_h")?;
                a.to_vec()
            }
            None if asks => return Err(TrainError::Run("the agent asked for help at this step: give the expert's action a_h".into())),
            // Not read by the gate (asks is false).
            None => a_r.clone(),
        };
        let warming = self.session.method.in_warm_up();
        let control = self.session.gate(&s, &a_r, &a_h);
        debug_assert_eq!(control.expert_involved, asks, "Method::asks must agree with the gate");
        let a = if control.expert_acts { a_h } else { a_r.clone() };
        self.phase = StepPhase::Acted { s, a_r, a: a.clone(), control, warming };
        Ok(a)
    }

    /// What the environment returned for the executed action: the next observation, whether
    /// the episode terminated or was truncated, and its task-success flag. Stores the step,
    /// trains, and at an episode's end saves the state (if it had an evaluation).
    pub fn observe(&mut self, next_obs: &Observation, terminated: bool, truncated: bool, success: bool) -> Result<(), TrainError> {
        let StepPhase::Acted { .. } = &self.phase else { return Err(self.out_of_order("observe")) };
        let s_next = self.encode(next_obs)?;
        let StepPhase::Acted { s, a_r, a, control, warming } = std::mem::replace(&mut self.phase, StepPhase::BetweenEpisodes) else { unreachable!() };
        let t = Transition { obs: s, action: a, next_obs: s_next.clone(), terminated, agent_action: a_r };
        self.session.record(&self.dir, &t, control, warming, success)?;
        if terminated || truncated {
            self.end_episode()?;
        } else if self.session.done() && !self.session.evaluation_due() {
            // The budget ends the episode here, as in the native loop: counted first, then the
            // final evaluation. (Where an evaluation falls due at this step, it comes first and
            // `finish` ends the episode.)
            self.end_episode()?;
        } else {
            self.phase = StepPhase::AtState { s: s_next };
        }
        Ok(())
    }

    fn end_episode(&mut self) -> Result<(), TrainError> {
        self.phase = StepPhase::BetweenEpisodes;
        self.session.end_episode(&self.dir)?;
        if self.evaluated_this_episode && !self.session.done() {
            self.save()?;
        }
        // An evaluation between two episodes belongs to the next one (as the native loop's,
        // made after its reset).
        self.evaluated_this_episode = false;
        Ok(())
    }

    /// Ends the run: writes the final state and `summary.json`. The final evaluation must have
    /// been recorded ([`Interactive::evaluation_due`] is false).
    pub fn finish(&mut self) -> Result<Summary, TrainError> {
        if !self.session.done() {
            return Err(TrainError::Run(format!(
                "the run is not done: {} of {} expert-involved steps, {} of {} steps",
                self.session.acc.expert_involved_steps, self.session.cfg.budget, self.session.acc.total_steps, self.session.cfg.max_total_steps
            )));
        }
        if self.evaluation_due() {
            return Err(TrainError::Run("record the final evaluation first (evaluation_due is true)".into()));
        }
        if matches!(self.phase, StepPhase::AtState { .. }) {
            // The budget ended the episode at an evaluation: the native loop counts it after.
            self.end_episode()?;
        }
        let wall = self.wall();
        let summary = self.session.summary(wall);
        self.save()?;
        state::write_atomic(&self.dir.join("summary.json"), serde_json::to_string_pretty(&summary).expect("json").as_bytes())?;
        Ok(summary)
    }

    fn save(&self) -> Result<(), TrainError> {
        self.session.check_weights(&self.dir)?;
        state::save(&self.session.state(self.wall(), None)?, &self.dir)
    }

    fn encode(&self, obs: &Observation) -> Result<Vec<f32>, TrainError> {
        let s = encode_obs(obs);
        let spaces = &self.session.learner.spaces;
        let channels_ok = match (obs, spaces.grid_channels) {
            (Observation::Grid(g), Some(c)) => g.channels == c && g.width == crate::nets::GRID && g.height == crate::nets::GRID,
            (Observation::Vector(_), None) => true,
            _ => false,
        };
        if !channels_ok || s.len() != spaces.obs_dim {
            let want = match spaces.grid_channels {
                Some(c) => format!("a {g}x{g}x{c} image", g = crate::nets::GRID),
                None => format!("{} floats", spaces.obs_dim),
            };
            let got = match obs {
                Observation::Grid(g) => format!("a {}x{}x{} image", g.width, g.height, g.channels),
                Observation::Vector(v) => format!("{} floats", v.len()),
            };
            return Err(TrainError::Run(format!("observation: got {got}, the run's observation space takes {want}")));
        }
        if s.iter().any(|x| !x.is_finite()) {
            return Err(TrainError::Run("observation: holds a NaN or infinite value".into()));
        }
        Ok(s)
    }

    fn check_action(&self, a: &[f32], what: &str) -> Result<(), TrainError> {
        let spaces = &self.session.learner.spaces;
        match spaces.n_actions {
            Some(n) => {
                if a.len() != 1 || a[0] < 0.0 || a[0].fract() != 0.0 || a[0] as usize >= n {
                    return Err(TrainError::Run(format!("{what}: {a:?} is not an action of Discrete({n}): expected one integer in 0..{n}")));
                }
            }
            None => {
                if a.len() != spaces.act_dim || a.iter().any(|x| !x.is_finite()) {
                    return Err(TrainError::Run(format!("{what}: {a:?} is not an action of the run: expected {} finite floats", spaces.act_dim)));
                }
            }
        }
        Ok(())
    }
}

/// Resolves `cfg` for the registry's environment (whose spaces `external`, if given, must
/// be), or for an external one with the spaces `external` gives.
pub fn resolve_for(cfg: &TrainConfig, external: Option<crate::agent::Spaces>) -> Result<Resolved, TrainError> {
    if cfg.log_steps {
        return Err(TrainError::Config("`log_steps`: the per-step log is written by `aim train` only (it records the simulated expert's a_h at every step)".into()));
    }
    if aim_envs::registry::spec(&cfg.env.id).is_err() {
        let spaces = external.ok_or_else(|| TrainError::Config(format!("`env.id`: `{}` is not a registered environment: give its observation and action spaces", cfg.env.id)))?;
        return cfg.resolve_external(spaces);
    }
    let r = cfg.resolve()?;
    match external {
        Some(s) if s != r.spaces => Err(TrainError::Config(format!("the environment's spaces ({s:?}) are not those of the registered `{}` ({:?})", cfg.env.id, r.spaces))),
        _ => Ok(r),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::MethodKind;
    use crate::train::test_support::tiny;
    use aim_envs::Env as _;

    /// The loop of the module docs, with the registry's environment and simulated expert as a
    /// caller would own them; the expert is asked only where the agent asks. Returns the
    /// summary and how many times the expert was asked.
    fn drive(cfg: &TrainConfig, dir: &Path, stop_after: Option<u64>) -> Result<(Summary, u64), TrainError> {
        let mut run = if dir.join("state").exists() { Interactive::resume(dir, None)? } else { Interactive::start(cfg, None, dir)? };
        let r = run.session().cfg.clone();
        let mut env = aim_envs::make_with(r.env_id(), &r.train_env)?;
        let mut eval_env = aim_envs::make_with(r.env_id(), &r.eval_env)?;
        let mut expert = crate::neural_expert::make_expert(&*env, &r.expert, r.seed)?;
        let mut asked = 0;
        let mut obs: Option<Observation> = None;
        loop {
            if obs.is_none() && !run.done() {
                let (o, _) = env.reset(Some(run.next_episode_seed()));
                run.begin_episode(&o)?;
                obs = Some(o);
            }
            if run.evaluation_due() {
                let e = {
                    let act = run.session().actor();
                    crate::eval::evaluate_run(&mut *eval_env, &mut |s| act(s), run.session())?
                };
                run.record_evaluation(e)?;
            }
            if run.done() {
                return Ok((run.finish()?, asked));
            }
            let o = obs.as_ref().expect("an episode goes on");
            let p = run.propose()?;
            let a_h = if p.asks {
                asked += 1;
                Some(r.spaces.from_action(&expert.act(&*env, o)?))
            } else {
                None
            };
            let a = run.act(a_h.as_deref())?;
            let step = env.step(&r.spaces.to_action(&a))?;
            run.observe(&step.obs, step.terminated, step.truncated, step.info.success)?;
            obs = (!step.done()).then_some(step.obs);
            if stop_after.is_some_and(|n| run.session().acc.total_steps >= n) && obs.is_none() {
                return Err(TrainError::Interrupted);
            }
        }
    }

    #[test]
    fn a_session_driven_step_by_step_is_the_native_run_and_asks_only_where_involved() {
        for method in MethodKind::ALL {
            let d = tempfile::tempdir().unwrap();
            let native = crate::train::start(tiny(method, 4), &d.path().join("native"), &mut |_| true).unwrap();
            let (driven, asked) = drive(&tiny(method, 4), &d.path().join("driven"), None).unwrap();
            assert_eq!(Summary { wall_s: 0.0, ..driven.clone() }, Summary { wall_s: 0.0, ..native.clone() }, "{method}");
            // The expert was asked exactly on the expert-involved steps.
            assert_eq!(asked, native.expert_involved_steps, "{method}");
            let strip = |p: &Path| std::fs::read_to_string(p).unwrap().lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect::<Vec<_>>();
            assert_eq!(strip(&d.path().join("native/metrics.csv")), strip(&d.path().join("driven/metrics.csv")), "{method}");
            assert_eq!(std::fs::read(d.path().join("native/last.safetensors")).unwrap(), std::fs::read(d.path().join("driven/last.safetensors")).unwrap(), "{method}");
            let (cn, cd) = (crate::train::load_config(&d.path().join("native")).unwrap(), crate::train::load_config(&d.path().join("driven")).unwrap());
            assert_eq!(cn, cd, "{method}");
        }
    }

    #[test]
    fn a_stopped_session_resumes_to_the_same_run_and_the_native_resume_reads_it() {
        for method in [MethodKind::Aim, MethodKind::ThriftyDagger] {
            let d = tempfile::tempdir().unwrap();
            let (whole, _) = drive(&tiny(method, 6), &d.path().join("whole"), None).unwrap();
            let cut = d.path().join("cut");
            assert!(matches!(drive(&tiny(method, 6), &cut, Some(150)), Err(TrainError::Interrupted)));
            let (resumed, _) = drive(&tiny(method, 6), &cut, None).unwrap();
            assert_eq!(Summary { wall_s: 0.0, ..resumed }, Summary { wall_s: 0.0, ..whole.clone() }, "{method}");
            // The same state files: `aim train --resume` reads a Python-made run.
            let again = d.path().join("again");
            assert!(matches!(drive(&tiny(method, 6), &again, Some(150)), Err(TrainError::Interrupted)));
            let native = crate::train::resume(&again, &mut |_| true).unwrap();
            assert_eq!(Summary { wall_s: 0.0, ..native }, Summary { wall_s: 0.0, ..whole }, "{method}");
        }
    }

    #[test]
    fn calls_out_of_order_and_bad_values_are_refused_by_name() {
        let d = tempfile::tempdir().unwrap();
        let mut run = Interactive::start(&tiny(MethodKind::Aim, 0), None, &d.path().join("r")).unwrap();
        let e = run.propose().unwrap_err().to_string();
        assert!(e.contains("propose called out of order") && e.contains("begin_episode"), "{e}");
        let mut env = aim_envs::make("MiniGrid-MultiRoom-N2-S4-v0").unwrap();
        let (o, _) = env.reset(Some(0));
        let e = run.begin_episode(&Observation::Vector(vec![0.0; 3])).unwrap_err().to_string();
        assert!(e.contains("got 3 floats") && e.contains("7x7x3 image"), "{e}");
        run.begin_episode(&o).unwrap();
        run.record_evaluation(EvalResult { episodes: 1, ..EvalResult::default() }).unwrap();
        let p = run.propose().unwrap();
        assert!(p.asks, "AIM's warm-up watches every step");
        let e = run.act(None).unwrap_err().to_string();
        assert!(e.contains("asked for help"), "{e}");
        let e = run.act(Some(&[9.0])).unwrap_err().to_string();
        assert!(e.contains("a_h") && e.contains("Discrete(4)"), "{e}");
        run.act(Some(&[2.0])).unwrap();
        let e = run.finish().unwrap_err().to_string();
        assert!(e.contains("not done"), "{e}");
        // A second writer of the same directory is refused while this one lives.
        let e = Interactive::resume(&d.path().join("r"), None).err().unwrap().to_string();
        assert!(e.contains("in use"), "{e}");
        let mut c = tiny(MethodKind::Aim, 0);
        c.log_steps = true;
        let e = Interactive::start(&c, None, &d.path().join("s")).err().unwrap().to_string();
        assert!(e.contains("`log_steps`"), "{e}");
        // An external environment: any spaces, no `[env]` options, the caller's expert.
        let spaces = crate::agent::Spaces { obs_dim: 5, grid_channels: None, n_actions: None, act_dim: 2 };
        let mut c = TrainConfig::new("MiniGrid-MultiRoom-N2-S4-v0", MethodKind::Aim);
        c.env = crate::config::EnvConfig::new("my-robot");
        let run = Interactive::start(&c, Some(spaces.clone()), &d.path().join("ext")).unwrap();
        assert_eq!((run.session().cfg.batch_size, run.session().cfg.expert.as_str()), (1024, "external"));
        drop(run);
        let e = crate::train::resume(&d.path().join("ext"), &mut |_| true).unwrap_err().to_string();
        assert!(e.contains("my-robot"), "{e}");
        c.env.frame_stack = Some(2);
        let e = Interactive::start(&c, Some(spaces), &d.path().join("ext2")).err().unwrap().to_string();
        assert!(e.contains("`env`") && e.contains("my-robot"), "{e}");
    }
}
