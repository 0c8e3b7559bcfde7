//! The training thread of `aim serve`: an [`Interactive`] run whose expert is the person at the
//! page. It owns the environment, steps it at its real-time rate, draws each frame, and takes
//! the person's actions where the method asks (robot-gated: a help request; human-gated and
//! AIM's warm-up: the person watches and takes over by pressing).
//!
//! Who gives a_h at a step where the method involves the expert:
//! - a help request (AIM after its warm-up, Ensemble-/Thrifty-DAgger, BC, whose expert drives):
//!   MiniGrid waits for a key; MetaDrive waits for the first input of the request, then reads
//!   the person's controls at every 10 Hz step (released: no steering, no throttle);
//! - watching (HG-DAgger, PVP, AIM's warm-up): the agent drives at the set rate; a key pressed
//!   (MiniGrid) or controls held (MetaDrive) take over that step, else a_h = a_r (agreement).
//!
//! Nothing trains on missing actions: without a connected page, or paused, the run waits.

use std::collections::VecDeque;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use aim_envs::{Env, Expert, Observation};
use aim_learn::algo::MethodKind;
use aim_learn::session::Interactive;
use aim_learn::train::Summary;
use base64::Engine as _;
use serde_json::{json, Value};

/// What the server passes to the training thread.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// The person's action (MiniGrid: one key press; MetaDrive: the controls now, None when
    /// released), with the page's clock at the key press and the server's at its receipt.
    Action { seq: u64, action: Option<Vec<f32>>, t_key_ms: f64, t_recv_ms: f64 },
    Pause,
    Resume,
    /// The controlling page connected, or its connection was lost.
    Connected,
    Disconnected,
    /// Samples of "frame received to frame drawn" measured by the page, ms.
    Drawn(Vec<f64>),
}

/// What the training thread shares with the server: the frames, the status.
pub struct Hub {
    pub frames: tokio::sync::broadcast::Sender<Arc<str>>,
    /// The latest frame, for a page that connects.
    pub latest: Mutex<Option<Arc<str>>>,
    /// The status (`/status`): counters, the latest B_h actions, latency, state.
    pub status: Mutex<Value>,
}

impl Hub {
    pub fn new() -> Self {
        Self { frames: tokio::sync::broadcast::channel(64).0, latest: Mutex::new(None), status: Mutex::new(json!({})) }
    }

    fn publish(&self, msg: Value) {
        let text: Arc<str> = msg.to_string().into();
        *self.latest.lock().expect("not poisoned") = Some(text.clone());
        let _ = self.frames.send(text);
    }
}

/// The latency samples of a session (ms), on one clock (the page's and the server's, both the
/// machine's wall clock on loopback).
#[derive(Debug, Default, Clone)]
pub struct Latency {
    /// Key press on the page to its receipt by the server (the controls the next step reads).
    pub key_to_registered: Vec<f64>,
    /// Key press to the environment step that applied it.
    pub key_to_applied: Vec<f64>,
    /// The step applied (frame sent) to the frame drawn on the page.
    pub applied_to_drawn: Vec<f64>,
}

fn percentiles(v: &[f64]) -> Value {
    let f: Vec<f32> = v.iter().map(|&x| x as f32).collect();
    let q = |p| aim_learn::gate::quantile(&f, p).map(|x| (x as f64 * 10.0).round() / 10.0);
    json!({ "n": v.len(), "p50": q(0.5), "p95": q(0.95), "p99": q(0.99) })
}

impl Latency {
    pub fn summary(&self) -> Value {
        json!({
            "key_to_registered_ms": percentiles(&self.key_to_registered),
            "key_to_applied_ms": percentiles(&self.key_to_applied),
            "applied_to_drawn_ms": percentiles(&self.applied_to_drawn),
        })
    }
}

pub fn now_ms() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64() * 1000.0).unwrap_or(0.0)
}

/// How the person takes part in a step the method involves them in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Involvement {
    /// The method asks for help (or its expert drives): the person must act.
    Request,
    /// The person watches and may take over.
    Watching,
}

/// A person's action not yet used by a step.
#[derive(Debug, Clone)]
struct Pressed {
    seq: u64,
    action: Vec<f32>,
    t_key_ms: f64,
}

pub struct Trainer {
    pub run: Interactive,
    pub env: Box<dyn Env>,
    pub eval_env: Box<dyn Env>,
    /// A simulated expert beside the person: its answers go to `shadow.csv`, never applied.
    pub shadow: Option<Box<dyn Expert>>,
    pub inputs: Receiver<Input>,
    pub hub: Arc<Hub>,
    pub stop: Arc<AtomicBool>,
    /// Seconds between agent steps (MetaDrive 0.1, its real-time rate).
    pub period: Duration,
    pub dir: PathBuf,
    connected: bool,
    paused: bool,
    /// MiniGrid: key presses in order. MetaDrive: the controls held now.
    pressed: VecDeque<Pressed>,
    held: Option<Pressed>,
    /// The held controls' seq already applied (its latency recorded once).
    applied_seq: Option<u64>,
    pub latency: Latency,
    last_eval: Option<Value>,
    shadow_log: Option<std::fs::File>,
    state: &'static str,
}

impl Trainer {
    pub fn new(run: Interactive, env: Box<dyn Env>, eval_env: Box<dyn Env>, shadow: Option<Box<dyn Expert>>, inputs: Receiver<Input>, hub: Arc<Hub>, stop: Arc<AtomicBool>, period: Duration) -> anyhow::Result<Self> {
        let dir = run.dir().to_path_buf();
        let shadow_log = match &shadow {
            Some(_) => {
                let path = dir.join("shadow.csv");
                let fresh = !path.exists();
                let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&path).map_err(|e| anyhow::anyhow!("cannot write `{}`: {e}", path.display()))?;
                if fresh {
                    writeln!(f, "step,asked,person,shadow,agent").ok();
                }
                Some(f)
            }
            None => None,
        };
        let last_eval = run.session().last_eval().map(|e| serde_json::to_value(e).expect("json"));
        let t = Self {
            run,
            env,
            eval_env,
            shadow,
            inputs,
            hub,
            stop,
            period,
            dir,
            connected: false,
            paused: false,
            pressed: VecDeque::new(),
            held: None,
            applied_seq: None,
            latency: Latency::default(),
            last_eval,
            shadow_log,
            state: "waiting",
        };
        // `/status` tells the run's counters from the start (a resumed run's too).
        t.update_status(None);
        Ok(t)
    }

    fn discrete(&self) -> bool {
        self.run.session().learner.spaces.discrete()
    }

    /// Takes one input into the person's state.
    fn take(&mut self, input: Input) {
        match input {
            Input::Action { seq, action, t_key_ms, t_recv_ms } => {
                if t_key_ms.is_finite() && t_key_ms > 0.0 {
                    self.latency.key_to_registered.push((t_recv_ms - t_key_ms).max(0.0));
                }
                match action {
                    Some(a) if self.discrete() => self.pressed.push_back(Pressed { seq, action: a, t_key_ms }),
                    Some(a) => self.held = Some(Pressed { seq, action: a, t_key_ms }),
                    None => self.held = None,
                }
            }
            Input::Pause => self.paused = true,
            Input::Resume => self.paused = false,
            Input::Connected => self.connected = true,
            Input::Disconnected => {
                // Never train on missing actions: the run waits for the page to come back; the
                // controls held are released (the keys pressed before stay answers).
                self.connected = false;
                self.held = None;
            }
            Input::Drawn(v) => self.latency.applied_to_drawn.extend(v.into_iter().filter(|x| x.is_finite() && *x >= 0.0)),
        }
    }

    /// Takes the inputs that arrive within `wait` (at least those already there); returns early
    /// once `until` holds.
    fn pump(&mut self, wait: Duration, until: &dyn Fn(&Self) -> bool) {
        let deadline = Instant::now() + wait;
        loop {
            while let Ok(i) = self.inputs.try_recv() {
                self.take(i);
            }
            if until(self) || self.stop.load(Ordering::Relaxed) {
                return;
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return;
            }
            match self.inputs.recv_timeout(left.min(Duration::from_millis(50))) {
                Ok(i) => self.take(i),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {
                    self.stop.store(true, Ordering::Relaxed);
                    return;
                }
            }
        }
    }

    fn ready(&self) -> bool {
        self.connected && !self.paused
    }

    /// Waits while no page is connected or the person paused; false when stopping.
    fn wait_ready(&mut self) -> bool {
        while !self.ready() {
            if self.stop.load(Ordering::Relaxed) {
                return false;
            }
            let state = if self.connected { "paused" } else { "waiting for the page" };
            if self.state != state {
                self.state = state;
                self.publish_status(None);
            }
            self.pump(Duration::from_millis(200), &|t| t.ready());
        }
        !self.stop.load(Ordering::Relaxed)
    }

    /// Runs until the budget is spent (the summary) or a stop (None: resume later).
    pub fn run(&mut self) -> anyhow::Result<Option<Summary>> {
        let method = self.run.session().cfg.method;
        let mut obs: Option<Observation> = None;
        let mut in_request = false;
        let mut next_step = Instant::now();
        // A proposal left unanswered when the page went away: answered once it is back.
        let mut pending: Option<(aim_learn::session::Proposal, Option<Involvement>)> = None;
        let mut last_applied: Option<(f64, Option<u64>)> = None;
        loop {
            if !self.wait_ready() {
                return Ok(None);
            }
            if pending.is_none() {
                if obs.is_none() && !self.run.done() {
                    let (o, _) = self.env.reset(Some(self.run.next_episode_seed()));
                    self.run.begin_episode(&o)?;
                    obs = Some(o);
                    in_request = false;
                }
                if self.run.evaluation_due() {
                    self.state = "evaluating";
                    self.publish_status(None);
                    let r = {
                        let act = self.run.session().actor();
                        aim_learn::eval::evaluate_run(&mut *self.eval_env, &mut |s| act(s), self.run.session())?
                    };
                    self.run.record_evaluation(r)?;
                    self.last_eval = Some(serde_json::to_value(r).expect("json"));
                }
                if self.run.done() {
                    let summary = self.run.finish()?;
                    self.state = "done";
                    self.publish_status(Some(&summary));
                    return Ok(Some(summary));
                }
            }
            self.state = "running";
            let o = obs.clone().expect("an episode goes on");
            let resumed = pending.is_some();
            let (p, involvement) = match pending.take() {
                Some(x) => x,
                None => {
                    let p = self.run.propose()?;
                    let watching = matches!(method, MethodKind::HgDagger | MethodKind::Pvp) || (matches!(method, MethodKind::Aim | MethodKind::AimNoTd | MethodKind::AimReward) && self.run.session().method.in_warm_up());
                    let inv = p.asks.then_some(if watching { Involvement::Watching } else { Involvement::Request });
                    (p, inv)
                }
            };
            let starts_request = involvement == Some(Involvement::Request) && (!in_request || resumed);
            in_request = involvement == Some(Involvement::Request);
            if starts_request && !resumed {
                // Keys pressed before the person could see this request (its frame is published just
                // below) are not its answer.
                while let Ok(i) = self.inputs.try_recv() {
                    self.take(i);
                }
                self.pressed.clear();
            }
            // The frame of this state, with the time its step was applied (the previous one).
            self.publish_frame(&p.a_r, involvement, last_applied.take());
            // The person's answer: the key or controls used, and a_h.
            let used: Option<Pressed> = match involvement {
                None => {
                    self.pace(next_step);
                    // Not asked: keys pressed meanwhile answer nothing.
                    self.pressed.clear();
                    None
                }
                Some(Involvement::Request) if self.discrete() => {
                    self.pump(Duration::from_secs(24 * 3600), &|t| !t.pressed.is_empty() || !t.ready());
                    self.pressed.pop_front()
                }
                Some(Involvement::Request) => {
                    if starts_request {
                        // The request's first step waits for the person's first input.
                        self.pump(Duration::from_secs(24 * 3600), &|t| t.held.is_some() || !t.ready());
                    } else {
                        self.pace(next_step);
                    }
                    self.held.clone()
                }
                Some(Involvement::Watching) if self.discrete() => {
                    self.pump(next_step.saturating_duration_since(Instant::now()), &|t| !t.pressed.is_empty() || !t.ready());
                    self.pressed.pop_front()
                }
                Some(Involvement::Watching) => {
                    self.pace(next_step);
                    self.held.clone()
                }
            };
            if used.is_none() && (!self.ready() || self.stop.load(Ordering::Relaxed)) {
                // Lost or paused before the person answered: nothing is applied; the same
                // proposal is asked again once the page is back. (An answer given before the
                // page went is applied: it is not missing.)
                pending = Some((p, involvement));
                continue;
            }
            let act_dim = self.run.session().learner.spaces.act_dim;
            let a_h: Option<Vec<f32>> = match (involvement, &used) {
                (None, _) => None,
                (Some(_), Some(u)) => Some(u.action.clone()),
                // A request on MetaDrive with the controls released: no steering, no throttle.
                (Some(Involvement::Request), None) => Some(vec![0.0; act_dim]),
                // Watching without taking over: the person agrees with a_r.
                (Some(Involvement::Watching), None) => Some(p.a_r.clone()),
            };
            let shadow = match &mut self.shadow {
                Some(e) => Some(self.run.session().learner.spaces.from_action(&e.act(&*self.env, &o)?)),
                None => None,
            };
            let a = self.run.act(a_h.as_deref())?;
            let step = self.env.step(&self.run.session().learner.spaces.to_action(&a))?;
            let t_applied = now_ms();
            if let Some(u) = &used {
                if self.applied_seq != Some(u.seq) && u.t_key_ms > 0.0 {
                    self.latency.key_to_applied.push((t_applied - u.t_key_ms).max(0.0));
                }
                self.applied_seq = Some(u.seq);
            }
            if let (Some(f), Some(s)) = (&mut self.shadow_log, &shadow) {
                let fmt = |v: &[f32]| v.iter().map(|x| format!("{x}")).collect::<Vec<_>>().join(" ");
                let person = a_h.as_deref().map(fmt).unwrap_or_default();
                writeln!(f, "{},{},{person},{},{}", self.run.session().acc.total_steps + 1, p.asks, fmt(s), fmt(&p.a_r)).ok();
            }
            self.run.observe(&step.obs, step.terminated, step.truncated, step.info.success)?;
            next_step = Instant::now() + self.period;
            obs = if step.done() { None } else { Some(step.obs) };
            last_applied = Some((t_applied, used.map(|u| u.seq)));
        }
    }

    fn pace(&mut self, next_step: Instant) {
        let wait = next_step.saturating_duration_since(Instant::now());
        self.pump(wait, &|t| !t.ready());
    }

    fn frame_png(&self) -> Option<Vec<u8>> {
        use aim_envs::metadrive::env::MetaDrive;
        use aim_envs::metadrive::render::{render_in, Scale, View};
        use aim_envs::minigrid::MiniGrid;
        let inner = self.env.unwrapped();
        let img = if let Some(g) = inner.downcast_ref::<MiniGrid>() {
            aim_envs::minigrid::render::render(g, 24)
        } else if let Some(md) = inner.downcast_ref::<MetaDrive>() {
            let scene = md.scene()?;
            let p = md.ego().state().position;
            let r = 45.0;
            render_in(&scene, &View::new([p[0] - r, p[1] - r], [p[0] + r, p[1] + r], Scale::PixelsPerMetre(5.0)))
        } else {
            return None;
        };
        crate::commands::render::encode_png_with(img.width as u32, img.height as u32, &img.data, png::Compression::Fast).ok()
    }

    /// A frame: the picture, the agent's proposal and whether it asks; `applied`: the step just
    /// applied (server time, the person's input seq) for the latency of drawing it.
    fn publish_frame(&mut self, a_r: &[f32], involvement: Option<Involvement>, applied: Option<(f64, Option<u64>)>) {
        let png = self.frame_png().map(|b| base64::engine::general_purpose::STANDARD.encode(b));
        let values = self.run.step_values();
        let s = self.run.session();
        let msg = json!({
            "type": "frame",
            "step": s.acc.total_steps,
            "episode": s.acc.episodes,
            "png": png,
            "a_r": if a_r.is_empty() { Value::Null } else { json!(a_r) },
            "asks": involvement.is_some(),
            "request": involvement == Some(Involvement::Request),
            "watching": involvement == Some(Involvement::Watching),
            "expert_in_control": s.acc.expert_in_control,
            "t_applied": applied.map(|a| a.0),
            "applied_seq": applied.and_then(|a| a.1),
            "q_i": values.and_then(|v| v.q_i),
            "beta": values.and_then(|v| v.beta),
            "uncertainty": values.and_then(|v| v.uncertainty),
            "panel": self.panel(),
        });
        self.hub.publish(msg);
        self.update_status(None);
    }

    fn panel(&self) -> Value {
        let s = self.run.session();
        json!({
            "expert_involved_steps": s.acc.expert_involved_steps,
            "budget": s.cfg.budget,
            "budget_left": s.cfg.budget.saturating_sub(s.acc.expert_involved_steps),
            "expert_data": s.acc.expert_data,
            "total_steps": s.acc.total_steps,
            "episodes": s.acc.episodes,
            "intervention_rate": s.acc.intervention_rate(),
            "takeovers": s.acc.takeovers,
            "warm_up": s.method.in_warm_up(),
            "last_eval": self.last_eval,
            "state": self.state,
            "latency": self.latency.summary(),
        })
    }

    fn publish_status(&mut self, summary: Option<&Summary>) {
        let msg = json!({ "type": "status", "state": self.state, "panel": self.panel(), "summary": summary });
        let _ = self.hub.frames.send(msg.to_string().into());
        self.update_status(summary);
    }

    fn update_status(&self, summary: Option<&Summary>) {
        let s = self.run.session();
        let h = &s.learner.human;
        let d = s.learner.spaces.act_dim;
        let n = h.len();
        let tail: Vec<&[f32]> = (n.saturating_sub(50)..n).map(|i| &h.actions[i * d..(i + 1) * d]).collect();
        let mut st = self.hub.status.lock().expect("not poisoned");
        *st = json!({
            "state": self.state,
            "connected": self.connected,
            "paused": self.paused,
            "panel": self.panel(),
            "human_actions": tail,
            "human_buffer_len": n,
            "summary": summary,
            "dir": self.dir,
        });
    }

    /// Writes `latency.json` in the run directory (the figures of this session).
    pub fn write_latency(&self) -> anyhow::Result<()> {
        let v = json!({ "summary": self.latency.summary(), "period_ms": self.period.as_secs_f64() * 1000.0, "samples": {
            "key_to_registered_ms": self.latency.key_to_registered,
            "key_to_applied_ms": self.latency.key_to_applied,
            "applied_to_drawn_ms": self.latency.applied_to_drawn,
        }});
        crate::output::write_atomic(&self.dir.join("latency.json"), serde_json::to_string_pretty(&v)?.as_bytes())
    }
}
