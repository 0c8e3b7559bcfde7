//! The per-step log of a training run (`steps.csv.gz`), what `aim report` draws from.
//!
//! One row per environment step, in the order the steps happened. While the run goes on the log
//! is a plain `steps.csv` in the run directory, flushed whenever the resumable state is saved;
//! resuming cuts it back to the saved state's step count (so a killed run's log matches its
//! state exactly); the finished run compresses it to `steps.csv.gz` (gzip). Python opens it with
//! `pandas.read_csv("steps.csv.gz")`.
//!
//! Columns ([`HEADER`] + the action columns):
//! - `step`: 1-based environment step of the run; `expert_involved`, `expert_data`: the counters
//!   after this step; `episode`: 0-based training episode;
//! - `actor`: `agent` or `expert` (who acted); `involved`: 1 when the step counted against the
//!   budget; `warm_up`: 1 during the method's warm-up;
//! - `takeover`: `start` on the first expert step of a takeover, `end` on the step where control
//!   went back to the agent, else empty;
//! - `q_i`: AIM's proxy value Q^I(s, a_r) (empty for other methods); `beta`: AIM's
//!   switch-to-human threshold; `uncertainty`: the ensemble's Var(a_r) minus its threshold
//!   (Ensemble-DAgger: chi; Thrifty-DAgger: its novelty threshold), empty elsewhere;
//! - `reward`, `cost`; `event`: how the episode ended on its last step (`success`, `crash`,
//!   `out_of_road`, `timeout`, `terminated`; `stall_reset` where the simulated human ended a
//!   stuck episode, `stall_reset` in the configuration), else empty;
//! - `x`, `y`, `heading`: where the agent was when a_r and a_h were asked for (before the step):
//!   MetaDrive's ego position (m) and heading (rad); MiniGrid's agent cell and direction (0 east,
//!   1 south, 2 west, 3 north);
//! - `a_r_0..`, `a_h_0..`: the agent's proposal a_r and the expert's answer a_h (the simulated
//!   expert is asked at every step, also when it is not in control). MiniGrid: the action index.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use aim_envs::{Env, Metrics, Step};

pub use crate::gate::action_differs;

/// The log of a running run.
pub const LIVE_FILE: &str = "steps.csv";
/// The log of a finished run.
pub const FILE: &str = "steps.csv.gz";

/// The fixed columns, before `a_r_*` and `a_h_*`.
pub const HEADER: &str = "step,expert_involved,expert_data,episode,actor,involved,warm_up,takeover,q_i,beta,uncertainty,reward,cost,event,x,y,heading";

/// Who acted on a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Actor {
    Agent,
    Expert,
}

/// Takeover boundaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Takeover {
    None,
    /// The first expert step of a takeover.
    Start,
    /// The step on which control went back to the agent.
    End,
}

/// How an episode ended, on its last step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    None,
    Success,
    Crash,
    OutOfRoad,
    /// The time limit.
    Timeout,
    /// Any other termination.
    Terminated,
    /// The simulated human ended the episode: the agent stood still too long (`stall_reset`).
    StallReset,
}

impl Event {
    /// The event of a step.
    pub fn of(step: &Step) -> Self {
        if !step.done() {
            return Event::None;
        }
        if step.info.success {
            return Event::Success;
        }
        if let Metrics::MetaDrive(m) = &step.info.metrics {
            if m.crash_vehicle || m.crash_object {
                return Event::Crash;
            }
            if m.out_of_road {
                return Event::OutOfRoad;
            }
        }
        if step.truncated && !step.terminated {
            Event::Timeout
        } else {
            Event::Terminated
        }
    }

    fn name(self) -> &'static str {
        match self {
            Event::None => "",
            Event::Success => "success",
            Event::Crash => "crash",
            Event::OutOfRoad => "out_of_road",
            Event::Timeout => "timeout",
            Event::Terminated => "terminated",
            Event::StallReset => "stall_reset",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "" => Event::None,
            "success" => Event::Success,
            "crash" => Event::Crash,
            "out_of_road" => Event::OutOfRoad,
            "timeout" => Event::Timeout,
            "terminated" => Event::Terminated,
            "stall_reset" => Event::StallReset,
            _ => return None,
        })
    }
}

/// One row of the log.
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    pub step: u64,
    pub expert_involved: u64,
    pub expert_data: u64,
    pub episode: u64,
    pub actor: Actor,
    pub involved: bool,
    pub warm_up: bool,
    pub takeover: Takeover,
    pub q_i: Option<f64>,
    pub beta: Option<f64>,
    pub uncertainty: Option<f64>,
    pub reward: f64,
    pub cost: f64,
    pub event: Event,
    /// Position and heading (see the module docs).
    pub pose: Option<(f64, f64, f64)>,
    pub a_r: Vec<f32>,
    pub a_h: Vec<f32>,
}

/// The pose of the agent now: MetaDrive's ego, MiniGrid's agent (None for other environments).
pub fn pose(env: &dyn Env) -> Option<(f64, f64, f64)> {
    let any = env.unwrapped();
    if let Some(g) = any.downcast_ref::<aim_envs::minigrid::MiniGrid>() {
        let (x, y) = g.agent_pos();
        return Some((x as f64, y as f64, g.agent_dir() as f64));
    }
    let md = any.downcast_ref::<aim_envs::metadrive::env::MetaDrive>()?;
    let s = md.ego().state();
    Some((s.position[0], s.position[1], s.heading))
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.6}")).unwrap_or_default()
}

impl StepRecord {
    fn to_line(&self) -> String {
        let (x, y, h) = match self.pose {
            Some((x, y, h)) => (format!("{x:.3}"), format!("{y:.3}"), format!("{h:.4}")),
            None => Default::default(),
        };
        let mut line = format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{x},{y},{h}",
            self.step,
            self.expert_involved,
            self.expert_data,
            self.episode,
            if self.actor == Actor::Expert { "expert" } else { "agent" },
            self.involved as u8,
            self.warm_up as u8,
            match self.takeover {
                Takeover::None => "",
                Takeover::Start => "start",
                Takeover::End => "end",
            },
            opt(self.q_i),
            opt(self.beta),
            opt(self.uncertainty),
            self.reward,
            self.cost,
            self.event.name(),
        );
        for v in self.a_r.iter().chain(&self.a_h) {
            line.push_str(&format!(",{v}"));
        }
        line
    }
}

/// The header line for actions of dimension `act_dim`.
pub fn header(act_dim: usize) -> String {
    let mut h = HEADER.to_string();
    for who in ["a_r", "a_h"] {
        for i in 0..act_dim {
            h.push_str(&format!(",{who}_{i}"));
        }
    }
    h
}

/// Writes the log of a running run.
pub struct StepLogWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl StepLogWriter {
    /// Starts a fresh log in `dir` (replacing a stale one).
    pub fn create(dir: &Path, act_dim: usize) -> std::io::Result<Self> {
        let path = dir.join(LIVE_FILE);
        let mut out = BufWriter::new(File::create(&path)?);
        writeln!(out, "{}", header(act_dim))?;
        Ok(Self { path, out })
    }

    /// Continues the log in `dir` after `steps` steps: rows past them (written after the state
    /// that is resumed was saved) are cut. A missing log starts afresh with a note in `Err`.
    pub fn resume(dir: &Path, act_dim: usize, steps: u64) -> std::io::Result<Self> {
        let path = dir.join(LIVE_FILE);
        let file = File::open(&path)?;
        let mut keep = 0u64;
        let mut rows = 0u64;
        let mut reader = BufReader::new(file);
        let mut line = String::new();
        // The header, then `steps` rows.
        while rows <= steps {
            line.clear();
            let n = reader.read_line(&mut line)?;
            if n == 0 || !line.ends_with('\n') {
                break;
            }
            if rows == 0 && line.trim_end() != header(act_dim) {
                return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, format!("`{}` has other columns than this run's", path.display())));
            }
            keep += n as u64;
            rows += 1;
        }
        if rows != steps + 1 {
            return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, format!("`{}` holds {} steps, the saved state {steps}", path.display(), rows.saturating_sub(1))));
        }
        let file = std::fs::OpenOptions::new().write(true).open(&path)?;
        file.set_len(keep)?;
        let mut out = BufWriter::new(file);
        use std::io::Seek;
        out.seek(std::io::SeekFrom::End(0))?;
        Ok(Self { path, out })
    }

    pub fn push(&mut self, r: &StepRecord) -> std::io::Result<()> {
        writeln!(self.out, "{}", r.to_line())
    }

    /// Writes what is buffered (before the state is saved).
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        self.out.get_ref().sync_data()
    }

    /// Compresses the finished log to `steps.csv.gz` (atomically) and removes `steps.csv`.
    pub fn finish(mut self) -> std::io::Result<PathBuf> {
        self.out.flush()?;
        let dir = self.path.parent().expect("run directory").to_path_buf();
        let gz = dir.join(FILE);
        let tmp = dir.join(format!(".{FILE}.tmp"));
        {
            let mut input = File::open(&self.path)?;
            let mut enc = flate2::write::GzEncoder::new(BufWriter::new(File::create(&tmp)?), flate2::Compression::default());
            std::io::copy(&mut input, &mut enc)?;
            enc.finish()?.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        }
        std::fs::rename(&tmp, &gz)?;
        std::fs::remove_file(&self.path)?;
        Ok(gz)
    }
}

/// Why a log could not be read.
#[derive(Debug, thiserror::Error)]
pub enum StepLogError {
    #[error("cannot read `{path}`: {error}")]
    Io { path: PathBuf, error: std::io::Error },
    #[error("`{path}` line {line}: {why}")]
    Malformed { path: PathBuf, line: usize, why: String },
}

/// A log read back.
#[derive(Debug, Clone, PartialEq)]
pub struct StepLog {
    pub act_dim: usize,
    pub rows: Vec<StepRecord>,
}

/// The log of the run in `dir` (`steps.csv.gz`, or `steps.csv` of a run still going), if any.
pub fn find(dir: &Path) -> Option<PathBuf> {
    [FILE, LIVE_FILE].iter().map(|f| dir.join(f)).find(|p| p.is_file())
}

/// Reads a log (`.csv.gz` or `.csv`).
pub fn read(path: &Path) -> Result<StepLog, StepLogError> {
    let io = |error| StepLogError::Io { path: path.to_path_buf(), error };
    let file = File::open(path).map_err(io)?;
    let mut text = String::new();
    if path.extension().is_some_and(|e| e == "gz") {
        flate2::read::MultiGzDecoder::new(file).read_to_string(&mut text).map_err(io)?;
    } else {
        BufReader::new(file).read_to_string(&mut text).map_err(io)?;
    }
    parse(&text).map_err(|(line, why)| StepLogError::Malformed { path: path.to_path_buf(), line, why })
}

/// Parses a log's text; the error is (1-based line, why).
pub fn parse(text: &str) -> Result<StepLog, (usize, String)> {
    let mut lines = text.lines();
    let head = lines.next().ok_or((1, "empty: no header".to_string()))?;
    let fixed = HEADER.split(',').count();
    let cols: Vec<&str> = head.split(',').collect();
    if cols.len() < fixed || cols[..fixed].join(",") != HEADER || (cols.len() - fixed) % 2 != 0 {
        return Err((1, format!("not a step log header (expected `{HEADER},a_r_0,...,a_h_0,...`)")));
    }
    let act_dim = (cols.len() - fixed) / 2;
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let n = i + 2;
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != cols.len() {
            return Err((n, format!("{} fields, the header has {}", f.len(), cols.len())));
        }
        let num = |k: usize| f[k].parse::<f64>().map_err(|_| (n, format!("`{}` is not a number in column `{}`", f[k], cols[k])));
        let int = |k: usize| f[k].parse::<u64>().map_err(|_| (n, format!("`{}` is not a count in column `{}`", f[k], cols[k])));
        let optn = |k: usize| if f[k].is_empty() { Ok(None) } else { num(k).map(Some) };
        let flag = |k: usize| match f[k] {
            "0" => Ok(false),
            "1" => Ok(true),
            s => Err((n, format!("`{s}` in column `{}`: expected 0 or 1", cols[k]))),
        };
        let pose = match (optn(14)?, optn(15)?, optn(16)?) {
            (Some(x), Some(y), Some(h)) => Some((x, y, h)),
            _ => None,
        };
        let acts = |from: usize| (from..from + act_dim).map(|k| num(k).map(|v| v as f32)).collect::<Result<Vec<f32>, _>>();
        rows.push(StepRecord {
            step: int(0)?,
            expert_involved: int(1)?,
            expert_data: int(2)?,
            episode: int(3)?,
            actor: match f[4] {
                "agent" => Actor::Agent,
                "expert" => Actor::Expert,
                s => return Err((n, format!("`{s}` in column `actor`: expected agent or expert"))),
            },
            involved: flag(5)?,
            warm_up: flag(6)?,
            takeover: match f[7] {
                "" => Takeover::None,
                "start" => Takeover::Start,
                "end" => Takeover::End,
                s => return Err((n, format!("`{s}` in column `takeover`: expected start, end or nothing"))),
            },
            q_i: optn(8)?,
            beta: optn(9)?,
            uncertainty: optn(10)?,
            reward: num(11)?,
            cost: num(12)?,
            event: Event::parse(f[13]).ok_or((n, format!("`{}` in column `event`", f[13])))?,
            pose,
            a_r: acts(fixed)?,
            a_h: acts(fixed + act_dim)?,
        });
    }
    Ok(StepLog { act_dim, rows })
}

/// The intervention rate over training: for each window of `window` consecutive steps, the
/// share of steps the expert acted on, as (step at the window's end, expert-involved steps
/// there, rate). A last partial window counts if it holds at least half a window.
pub fn windowed_intervention_rate(rows: &[StepRecord], window: usize) -> Vec<(u64, u64, f64)> {
    let window = window.max(1);
    rows.chunks(window)
        .filter(|c| c.len() * 2 >= window)
        .map(|c| {
            let last = c.last().expect("non-empty chunk");
            (last.step, last.expert_involved, c.iter().filter(|r| r.actor == Actor::Expert).count() as f64 / c.len() as f64)
        })
        .collect()
}

/// A safety-critical state: MetaDrive's ||a_h||_2 > 0.5 (a sharp turn or a hard brake); on
/// discrete actions every state counts.
pub fn safety_critical(a_h: &[f32], discrete: bool) -> bool {
    discrete || a_h.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt() > 0.5
}

/// The deviation ratio over training: per window of `window` steps, among the safety-critical
/// states of the window, the share where f(a_r, a_h) = 1; as (step at the window's end,
/// expert-involved steps there, ratio, safety-critical states in the window). Windows without
/// a safety-critical state are left out.
pub fn deviation_ratio(rows: &[StepRecord], window: usize, discrete: bool, eps: f64) -> Vec<(u64, u64, f64, usize)> {
    let window = window.max(1);
    rows.chunks(window)
        .filter_map(|c| {
            let crit: Vec<&StepRecord> = c.iter().filter(|r| safety_critical(&r.a_h, discrete)).collect();
            if crit.is_empty() {
                return None;
            }
            let dev = crit.iter().filter(|r| action_differs(&r.a_r, &r.a_h, eps as f32, discrete)).count();
            let last = c.last().expect("non-empty");
            Some((last.step, last.expert_involved, dev as f64 / crit.len() as f64, crit.len()))
        })
        .collect()
}

/// Where a run's expert-involved budget went, from its step log ([`budget_use`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BudgetUse {
    /// Expert-involved steps of the run.
    pub involved: u64,
    /// Of them, during the warm-up (the expert watching or driving).
    pub warm_up: u64,
    /// After the warm-up, steps the expert acted on (takeovers).
    pub takeover: u64,
    /// After the warm-up, steps the expert watched while the agent acted (human-gated methods).
    pub watched: u64,
    /// Expert-involved steps after the warm-up spent standing still: from the step where the
    /// agent has stood still for `stall_steps` steps in a row until it moves or the episode ends
    /// (a car pushed against an obstacle, a MiniGrid agent turning on one cell).
    pub stalled: u64,
    /// Takeovers after the warm-up (runs of consecutive expert steps), and the longest.
    pub takeovers: u64,
    pub longest_takeover: u64,
}

/// MetaDrive: moving under 1 km/h is standing (one step is 0.1 s, so 1 km/h is 2.8 cm a step).
const STANDING_M_PER_STEP: f64 = 1.0 / 3.6 * 0.1;

/// The breakdown of the budget of `rows` (see [`BudgetUse`]); `grid`: MiniGrid poses (cells),
/// where standing is staying on one cell. Needs the poses of the log for `stalled` (0 without).
pub fn budget_use(rows: &[StepRecord], grid: bool, stall_steps: usize) -> BudgetUse {
    let mut u = BudgetUse::default();
    let (mut still, mut run) = (0usize, 0u64);
    for (i, r) in rows.iter().enumerate() {
        // Standing: this step's pose (before the step) is the previous step's, in one episode.
        let prev = i.checked_sub(1).map(|j| &rows[j]).filter(|p| p.episode == r.episode);
        let standing = match (prev.and_then(|p| p.pose), r.pose) {
            (Some(a), Some(b)) if grid => (a.0, a.1) == (b.0, b.1),
            (Some(a), Some(b)) => (a.0 - b.0).hypot(a.1 - b.1) < STANDING_M_PER_STEP,
            _ => false,
        };
        still = if standing { still + 1 } else { 0 };
        let expert = r.actor == Actor::Expert;
        if r.involved {
            u.involved += 1;
            if r.warm_up {
                u.warm_up += 1;
            } else {
                if expert {
                    u.takeover += 1;
                } else {
                    u.watched += 1;
                }
                u.stalled += (still >= stall_steps) as u64;
            }
        }
        let in_takeover = expert && !r.warm_up;
        run = if in_takeover && prev.is_some_and(|p| p.actor == Actor::Expert && !p.warm_up) { run + 1 } else { in_takeover as u64 };
        if in_takeover && run == 1 {
            u.takeovers += 1;
        }
        u.longest_takeover = u.longest_takeover.max(run);
    }
    u
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(step: u64, expert: bool, a_r: f32, a_h: f32) -> StepRecord {
        StepRecord {
            step,
            expert_involved: step,
            expert_data: 0,
            episode: 0,
            actor: if expert { Actor::Expert } else { Actor::Agent },
            involved: expert,
            warm_up: false,
            takeover: Takeover::None,
            q_i: None,
            beta: None,
            uncertainty: None,
            reward: 0.0,
            cost: 0.0,
            event: Event::None,
            pose: None,
            a_r: vec![a_r, 0.0],
            a_h: vec![a_h, 0.0],
        }
    }

    #[test]
    fn budget_use_by_hand() {
        // MetaDrive poses; steps 1-3 warm-up (the expert drives 1-2, watches 3); then the
        // agent drives 4-5, the expert takes over 6-11 with the car stuck from step 7 (pose as
        // step 6), the agent 12, the expert 13 (a second takeover); a new episode at 14 (the
        // expert, same pose as 13: not standing, since it is a new episode).
        let mut rows: Vec<StepRecord> = (1..=14).map(|s| rec(s, [1, 2, 6, 7, 8, 9, 10, 11, 13, 14].contains(&s), 0.0, 0.0)).collect();
        for r in &mut rows {
            let s = r.step;
            r.warm_up = s <= 3;
            r.involved = r.actor == Actor::Expert || s == 3;
            r.episode = (s >= 14) as u64;
            let x = if (7..=11).contains(&s) { 6.0 } else if s >= 13 { 13.0 } else { s as f64 };
            r.pose = Some((x, 0.0, 0.0));
        }
        let u = budget_use(&rows, false, 3);
        assert_eq!(u, BudgetUse { involved: 11, warm_up: 3, takeover: 8, watched: 0, stalled: 3, takeovers: 3, longest_takeover: 6 });
        // Step 7 is the first standing step: with stall_steps 3, steps 9-11 count as stalled.
        assert_eq!(budget_use(&rows, false, 1).stalled, 5);
        // A grid agent: standing is one cell; moving 1 cell a step is moving.
        let g = budget_use(&rows, true, 3);
        assert_eq!((g.stalled, g.takeover), (3, 8));
        // Without poses nothing counts as standing.
        rows.iter_mut().for_each(|r| r.pose = None);
        assert_eq!(budget_use(&rows, false, 1).stalled, 0);
    }

    #[test]
    fn windowed_intervention_rate_by_hand() {
        // Steps 1-10: the expert acts on 2, 3, 4 and 9, 10.
        let rows: Vec<_> = (1..=10).map(|s| rec(s, [2, 3, 4, 9, 10].contains(&s), 0.0, 0.0)).collect();
        let w = windowed_intervention_rate(&rows, 4);
        // Windows 1-4 (3 of 4), 5-8 (0 of 4), 9-10 (2 of 2, half a window: kept).
        assert_eq!(w, vec![(4, 4, 0.75), (8, 8, 0.0), (10, 10, 1.0)]);
        // A window of 6: 1-6 (3 of 6), 7-10 (2 of 4, kept).
        assert_eq!(windowed_intervention_rate(&rows, 6), vec![(6, 6, 0.5), (10, 10, 0.5)]);
        // A remainder under half a window is dropped.
        assert_eq!(windowed_intervention_rate(&rows[..9], 4).len(), 2);
    }

    #[test]
    fn deviation_ratio_by_hand() {
        // Continuous: safety-critical where |a_h| > 0.5; deviating where (a_r - a_h)^2 > 0.1.
        let rows = vec![
            rec(1, false, 0.9, 0.9), // critical, agrees
            rec(2, false, 0.0, 0.9), // critical, deviates
            rec(3, false, 0.0, 0.2), // not critical (deviates, ignored)
            rec(4, false, -0.8, -0.6), // critical, (0.2)^2 = 0.04 <= 0.1: agrees
            rec(5, false, 0.0, 0.1), // not critical
            rec(6, false, 0.0, 0.3), // not critical
        ];
        let d = deviation_ratio(&rows, 3, false, 0.1);
        // Window 1-3: 1 of 2 critical deviate; window 4-6: 0 of 1.
        assert_eq!(d, vec![(3, 3, 0.5, 2), (6, 6, 0.0, 1)]);
        // Discrete: every state is critical; deviation is another action index.
        let g = vec![rec(1, false, 2.0, 2.0), rec(2, false, 1.0, 2.0), rec(3, false, 3.0, 0.0), rec(4, false, 0.0, 0.0)];
        assert_eq!(deviation_ratio(&g, 4, true, 0.0), vec![(4, 4, 0.5, 4)]);
        // A window with no critical state is left out.
        assert!(deviation_ratio(&rows[4..], 2, false, 0.1).is_empty());
    }

    #[test]
    fn a_log_round_trips_and_resumes_cut_to_the_state() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = StepLogWriter::create(dir.path(), 2).unwrap();
        let mut rows = Vec::new();
        for s in 1..=5u64 {
            let mut r = rec(s, s % 2 == 0, 0.25 * s as f32, -0.5);
            r.q_i = (s > 2).then_some(0.5);
            r.takeover = if s == 2 { Takeover::Start } else { Takeover::None };
            r.event = if s == 5 { Event::Crash } else { Event::None };
            r.pose = Some((1.5, -2.0, 0.25));
            w.push(&r).unwrap();
            rows.push(r);
        }
        w.flush().unwrap();
        drop(w);
        // Resume after 3 steps: rows 4 and 5 (written after the state) are cut.
        let mut w = StepLogWriter::resume(dir.path(), 2, 3).unwrap();
        w.push(&rows[3]).unwrap();
        let gz = w.finish().unwrap();
        assert!(!dir.path().join(LIVE_FILE).exists());
        let back = read(&gz).unwrap();
        assert_eq!(back.act_dim, 2);
        assert_eq!(back.rows, rows[..4].to_vec());
        // A state further than the log is refused.
        let mut w = StepLogWriter::create(dir.path(), 2).unwrap();
        w.push(&rows[0]).unwrap();
        w.flush().unwrap();
        assert!(StepLogWriter::resume(dir.path(), 2, 3).is_err());
    }

    #[test]
    fn malformed_logs_name_the_line() {
        assert!(parse("").is_err());
        assert_eq!(parse("a,b").unwrap_err().0, 1);
        let h = header(1);
        let bad = format!("{h}\n1,1,1,0,robot,1,0,,,,,0,0,,,,,0,0\n");
        let e = parse(&bad).unwrap_err();
        assert_eq!(e.0, 2);
        assert!(e.1.contains("robot"), "{}", e.1);
    }
}
