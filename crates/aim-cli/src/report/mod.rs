//! `aim report`: the paper's figures from a run or a sweep directory, as PNG files, `report.md`
//! and one self-contained `report.html` (the images embedded).
//!
//! What each figure reads:
//! - training curves, cumulative expert data: every run's `metrics.csv`;
//! - windowed intervention rate, deviation ratio, AIM's gate (Q^I and beta), the uncertainty
//!   trace, the intervention map: the per-step logs (`steps.csv.gz`, `aim train --log-steps`,
//!   on by default in sweeps). Runs without them get the metrics figures, and the report says
//!   which figures are missing and how to get them;
//! - where the expert-involved budget went (warm-up, takeovers, standing still), a table in
//!   `report.md`: the per-step logs.

pub mod plot;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use aim_learn::steplog::{self, Actor, StepLog, StepRecord, Takeover};
use aim_learn::eval::STALL_STEPS;
use aim_learn::train::{Summary, TrainConfig};
use anyhow::Context;
use base64::Engine as _;
use plotters::style::RGBColor;

use plot::{Mark, MapPanel, Panel, Series, Span};

/// Steps a window of the step-log figures spans, at most; shorter runs get a tenth of the
/// shortest logged run (at least 10 steps).
pub const WINDOW: usize = 500;

/// The window of the step-log figures for these runs.
pub fn window(runs: &[RunData]) -> usize {
    runs.iter().filter_map(|r| r.steps.as_ref().map(|s| s.rows.len() / 10)).min().unwrap_or(WINDOW).clamp(10, WINDOW)
}

/// One run of the report.
pub struct RunData {
    pub dir: PathBuf,
    pub method: String,
    pub env: String,
    pub seed: u64,
    pub config: TrainConfig,
    pub metrics: Table,
    pub summary: Option<Summary>,
    pub steps: Option<StepLog>,
}

/// A CSV read by its header.
#[derive(Debug, Clone, Default)]
pub struct Table {
    pub cols: Vec<String>,
    pub rows: Vec<Vec<Option<f64>>>,
}

impl Table {
    pub fn parse(text: &str, what: &Path) -> anyhow::Result<Self> {
        let mut lines = text.lines();
        let cols: Vec<String> = lines.next().with_context(|| format!("`{}` is empty", what.display()))?.split(',').map(str::to_string).collect();
        let mut rows = Vec::new();
        for (i, l) in lines.enumerate() {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != cols.len() {
                anyhow::bail!("`{}` line {}: {} fields, the header has {}", what.display(), i + 2, f.len(), cols.len());
            }
            rows.push(f.iter().map(|v| v.parse::<f64>().ok()).collect());
        }
        Ok(Self { cols, rows })
    }

    /// The column `name` (None where empty or absent).
    pub fn col(&self, name: &str) -> Vec<Option<f64>> {
        match self.cols.iter().position(|c| c == name) {
            Some(k) => self.rows.iter().map(|r| r[k]).collect(),
            None => vec![None; self.rows.len()],
        }
    }

    /// (x, y) pairs of two columns where both are set.
    pub fn pairs(&self, x: &str, y: &str) -> Vec<(f64, f64)> {
        self.col(x).into_iter().zip(self.col(y)).filter_map(|(a, b)| Some((a?, b?))).collect()
    }
}

/// What `aim report` was pointed at.
pub struct Source {
    pub dir: PathBuf,
    /// `sweep.toml`'s text, for a sweep.
    pub sweep: Option<toml::Table>,
    pub runs: Vec<RunData>,
    /// Runs of the sweep left out: (directory name, why).
    pub excluded: Vec<(String, String)>,
}

fn is_run(dir: &Path) -> bool {
    dir.join("config.toml").is_file()
}

/// Reads a run directory.
pub fn load_run(dir: &Path) -> anyhow::Result<RunData> {
    let config = aim_learn::train::load_config(dir)?;
    let mpath = dir.join("metrics.csv");
    let text = std::fs::read_to_string(&mpath).with_context(|| format!("`{}` has no metrics.csv: the run has not evaluated yet", dir.display()))?;
    let metrics = Table::parse(&text, &mpath)?;
    let summary = match std::fs::read_to_string(dir.join("summary.json")) {
        Ok(t) => Some(serde_json::from_str(&t).with_context(|| format!("`{}`", dir.join("summary.json").display()))?),
        Err(_) => None,
    };
    let steps = match steplog::find(dir) {
        Some(p) => Some(steplog::read(&p)?),
        None => None,
    };
    Ok(RunData { dir: dir.to_path_buf(), method: config.method.name().to_string(), env: config.env.id.clone(), seed: config.seed, config, metrics, summary, steps })
}

/// Reads a run or a sweep directory.
pub fn load(dir: &Path) -> anyhow::Result<Source> {
    if !dir.is_dir() {
        anyhow::bail!("`{}` is not a directory: expected a run directory (from `aim train`) or a sweep directory (from `aim sweep`)", dir.display());
    }
    let spath = dir.join("sweep.toml");
    if spath.is_file() {
        let text = std::fs::read_to_string(&spath).with_context(|| format!("cannot read `{}`", spath.display()))?;
        let sweep: toml::Table = toml::from_str(&text).with_context(|| format!("`{}` is not a sweep description", spath.display()))?;
        let mut names: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("cannot read `{}`", dir.display()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir() && is_run(p))
            .collect();
        names.sort();
        let (mut runs, mut excluded) = (Vec::new(), Vec::new());
        for p in names {
            let name = p.file_name().unwrap_or_default().to_string_lossy().to_string();
            if let Ok(t) = std::fs::read_to_string(p.join(aim_learn::train::FAILED_FILE)) {
                let why = serde_json::from_str::<serde_json::Value>(&t).ok().and_then(|v| v.get("message").and_then(|e| e.as_str()).map(str::to_string)).unwrap_or_else(|| "training diverged".into());
                excluded.push((name, format!("failed: {why}")));
                continue;
            }
            if !p.join("summary.json").is_file() {
                excluded.push((name, "unfinished (no summary.json): rerun the sweep's command to finish it".into()));
                continue;
            }
            match load_run(&p) {
                Ok(r) => runs.push(r),
                Err(e) => excluded.push((name, format!("unreadable: {e:#}"))),
            }
        }
        if runs.is_empty() {
            anyhow::bail!("the sweep `{}` has no finished run to report on{}", dir.display(), list_excluded(&excluded));
        }
        // The sweep's method order.
        let order: Vec<String> = sweep.get("methods").and_then(|m| m.as_array()).map(|a| a.iter().filter_map(|v| v.as_str().map(str::to_string)).collect()).unwrap_or_default();
        runs.sort_by_key(|r| (order.iter().position(|m| *m == r.method).unwrap_or(usize::MAX), r.seed));
        return Ok(Source { dir: dir.to_path_buf(), sweep: Some(sweep), runs, excluded });
    }
    if is_run(dir) {
        let run = load_run(dir)?;
        return Ok(Source { dir: dir.to_path_buf(), sweep: None, runs: vec![run], excluded: Vec::new() });
    }
    anyhow::bail!("`{}` is neither a run directory (it has no config.toml, which `aim train` writes) nor a sweep directory (no sweep.toml, which `aim sweep` writes)", dir.display())
}

fn list_excluded(ex: &[(String, String)]) -> String {
    ex.iter().map(|(n, w)| format!("\n  {n}: {w}")).collect()
}

/// A method's colour, the same in every figure.
pub fn color(method: &str) -> RGBColor {
    match method {
        "aim" => RGBColor(214, 39, 40),
        "bc" => RGBColor(127, 127, 127),
        "hg-dagger" => RGBColor(31, 119, 180),
        "pvp" => RGBColor(148, 103, 189),
        "ensemble-dagger" => RGBColor(44, 160, 44),
        "thrifty-dagger" => RGBColor(255, 127, 14),
        "aim-no-td" => RGBColor(227, 119, 194),
        "aim-reward" => RGBColor(140, 86, 75),
        _ => RGBColor(23, 190, 207),
    }
}

/// Mean and sample standard deviation.
pub fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let sd = if v.len() > 1 { (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() } else { 0.0 };
    (m, sd)
}

/// Mean and spread over runs of curves (x, y): on the union of their x, each run's value the
/// last at or before x (a run that stopped early keeps its last value); x before a run's first
/// point leave it out.
pub fn aggregate(curves: &[Vec<(f64, f64)>]) -> (Vec<(f64, f64)>, Vec<(f64, f64, f64)>) {
    let mut xs: Vec<f64> = curves.iter().flatten().map(|p| p.0).collect();
    xs.sort_by(|a, b| a.total_cmp(b));
    xs.dedup();
    let (mut line, mut band) = (Vec::new(), Vec::new());
    for x in xs {
        let vals: Vec<f64> = curves.iter().filter_map(|c| c.iter().take_while(|p| p.0 <= x).last().map(|p| p.1)).collect();
        if vals.is_empty() {
            continue;
        }
        let (m, sd) = mean_sd(&vals);
        line.push((x, m));
        band.push((x, m - sd, m + sd));
    }
    (line, band)
}

/// Items grouped by key, the keys in the order first seen.
fn group<T>(items: impl IntoIterator<Item = (String, T)>) -> Vec<(String, Vec<T>)> {
    let mut out: Vec<(String, Vec<T>)> = Vec::new();
    for (k, v) in items {
        match out.iter_mut().find(|(m, _)| *m == k) {
            Some((_, vs)) => vs.push(v),
            None => out.push((k, vec![v])),
        }
    }
    out
}

/// The runs grouped by method, in order.
fn by_method(runs: &[RunData]) -> Vec<(String, Vec<&RunData>)> {
    group(runs.iter().map(|r| (r.method.clone(), r)))
}

/// The shared legend of a figure: each method with its number of seeds.
fn legend(groups: &[(String, Vec<&RunData>)]) -> Vec<(String, RGBColor)> {
    groups.iter().map(|(m, runs)| (format!("{m} ({})", seeds_note(runs)), color(m))).collect()
}

fn seeds_note(runs: &[&RunData]) -> String {
    let n = runs.len();
    format!("{n} seed{}", if n == 1 { "" } else { "s" })
}

/// A written figure.
pub struct Figure {
    pub file: String,
    pub title: String,
    pub caption: String,
    pub png: Vec<u8>,
}

const PANEL: (u32, u32) = (760, 520);

fn is_drive(env: &str) -> bool {
    env.starts_with("MetaDrive")
}

/// Training curves against expert-involved steps.
fn curves(src: &Source, env: &str, n_seeds: &str) -> anyhow::Result<Figure> {
    let groups = by_method(&src.runs);
    let mut metrics = vec![("success_rate", "success rate", Some((0.0, 1.0))), ("mean_return", "episodic return", None)];
    if is_drive(env) {
        metrics.push(("crash_rate", "crash rate (episodes with a crash)", Some((0.0, 1.0))));
        metrics.push(("route_completion", "route completion", Some((0.0, 1.0))));
    }
    let mut panels = Vec::new();
    for (col, label, range) in &metrics {
        let mut p = Panel { title: label.to_string(), x_label: "expert-involved steps".into(), y_label: label.to_string(), y_range: *range, ..Panel::default() };
        for (m, runs) in &groups {
            let cs: Vec<Vec<(f64, f64)>> = runs.iter().map(|r| r.metrics.pairs("expert_involved_steps", col)).filter(|c| !c.is_empty()).collect();
            if cs.is_empty() {
                continue;
            }
            let (line, band) = aggregate(&cs);
            p.series.push(Series { label: format!("{m} ({})", seeds_note(runs)), color: color(m), points: line, band, dashed: false, dots: false });
        }
        p.no_legend = true;
        panels.push(p);
    }
    let png = plot::panels_png(&format!("{env}: evaluation over training, mean ± sd over {n_seeds}"), &panels, 2, PANEL, &legend(&groups))?;
    let caption = "Each point is one evaluation of the agent alone, deterministic, on the run's held-out episodes \
        (the mean of its episodes; no further smoothing: the paper's running average of window 40 smooths noisier per-episode training figures). \
        The line is the mean over seeds, the band ± one standard deviation; a run that stopped before the others (its total-step cap) keeps its last value."
        .to_string();
    Ok(Figure { file: "curves.png".into(), title: "Training curves".into(), caption, png })
}

/// The cumulative expert data and the intervention rate against environment steps.
fn intervention(src: &Source, env: &str, n_seeds: &str) -> anyhow::Result<Figure> {
    let win = window(&src.runs);
    let groups = by_method(&src.runs);
    let mut rate = Panel { title: "intervention rate (expert-controlled share)".into(), x_label: "environment steps".into(), y_label: "intervention rate".into(), y_range: Some((0.0, 1.05)), legend_upper: true, ..Panel::default() };
    let mut data = Panel { title: "cumulative expert data".into(), x_label: "environment steps".into(), y_label: "expert-controlled steps".into(), ..Panel::default() };
    let mut from_logs = true;
    for (m, runs) in &groups {
        let curves: Vec<Vec<(f64, f64)>> = runs
            .iter()
            .map(|r| match &r.steps {
                Some(s) => steplog::windowed_intervention_rate(&s.rows, win).into_iter().map(|(step, _, v)| (step as f64, v)).collect(),
                None => {
                    from_logs = false;
                    r.metrics.pairs("total_steps", "window_intervention_rate").into_iter().filter(|p| p.0 > 0.0).collect()
                }
            })
            .collect();
        let (line, band) = aggregate(&curves);
        rate.series.push(Series { label: format!("{m} ({})", seeds_note(runs)), color: color(m), points: line, band, dashed: false, dots: false });
        let cum: Vec<Vec<(f64, f64)>> = runs
            .iter()
            .map(|r| match &r.steps {
                Some(s) => s.rows.iter().step_by(25).chain(s.rows.last()).map(|x| (x.step as f64, x.expert_data as f64)).collect(),
                None => r.metrics.pairs("total_steps", "expert_data"),
            })
            .collect();
        let (line, band) = aggregate(&cum);
        data.series.push(Series { label: format!("{m}"), color: color(m), points: line, band, dashed: false, dots: false });
    }
    rate.no_legend = true;
    data.no_legend = true;
    let png = plot::panels_png(&format!("{env}: how often the expert is asked, mean ± sd over {n_seeds}"), &[rate, data], 2, PANEL, &legend(&groups))?;
    let caption = if from_logs {
        format!("Left: the share of steps the expert controlled, in consecutive windows of {win} environment steps (from the per-step logs). Right: expert-controlled steps so far.")
    } else {
        "Left: the share of steps the expert controlled between consecutive evaluations (from metrics.csv; some runs have no per-step log, which would give windows of fixed length). Right: expert-controlled steps so far.".into()
    };
    Ok(Figure { file: "intervention.png".into(), title: "Intervention rate and expert data".into(), caption, png })
}

/// The deviation ratio over training (step logs).
fn deviation(src: &Source, env: &str, n_seeds: &str) -> anyhow::Result<Option<Figure>> {
    let win = window(&src.runs);
    let groups = by_method(&src.runs);
    let discrete = !is_drive(env);
    let mut p = Panel {
        title: if discrete { "share of states where a_r differs from a_h".into() } else { "deviation ratio at safety-critical states (||a_h|| > 0.5)".into() },
        x_label: "environment steps".into(),
        y_label: "deviation ratio".into(),
        y_range: Some((0.0, 1.05)),
        legend_upper: true,
        ..Panel::default()
    };
    for (m, runs) in &groups {
        let cs: Vec<Vec<(f64, f64)>> = runs
            .iter()
            .filter_map(|r| r.steps.as_ref().map(|s| steplog::deviation_ratio(&s.rows, win, discrete, r.config.expert_eps).into_iter().map(|(step, _, v, _)| (step as f64, v)).collect()))
            .collect();
        if cs.is_empty() {
            continue;
        }
        let (line, band) = aggregate(&cs);
        p.series.push(Series { label: format!("{m} ({} seed{})", cs.len(), if cs.len() == 1 { "" } else { "s" }), color: color(m), points: line, band, dashed: false, dots: false });
    }
    if p.series.is_empty() {
        return Ok(None);
    }
    let png = plot::panels_png(&format!("{env}: does the agent act as the expert would? ({n_seeds})"), &[p], 1, (1300, 600), &[])?;
    let caption = if discrete {
        format!("In windows of {win} environment steps, the share of states where the agent's proposal a_r is another action than the expert's a_h (f(a_r, a_h) = 1). On discrete actions every state counts as safety-critical.")
    } else {
        format!("Among the safety-critical states of each window of {win} environment steps (the expert's action ||a_h||_2 > 0.5: a sharp turn or a brake), the share where f(a_r, a_h) = 1 (||a_r - a_h||^2 above the simulated expert's eps). The expert is asked at every step, also when it is not in control.")
    };
    Ok(Some(Figure { file: "deviation.png".into(), title: "Deviation ratio".into(), caption, png }))
}

/// Per-window means of a step-log value.
fn window_means(rows: &[StepRecord], win: usize, f: impl Fn(&StepRecord) -> Option<f64>) -> Vec<(f64, f64)> {
    rows.chunks(win)
        .filter_map(|c| {
            let v: Vec<f64> = c.iter().filter_map(&f).filter(|x| x.is_finite()).collect();
            (!v.is_empty()).then(|| (c.last().expect("chunk").step as f64, v.iter().sum::<f64>() / v.len() as f64))
        })
        .collect()
}

/// AIM's proxy value on the agent's actions and its threshold over training (step logs).
fn aim_gate(src: &Source, env: &str) -> anyhow::Result<Option<Figure>> {
    let win = window(&src.runs);
    let groups = by_method(&src.runs);
    let mut p = Panel { title: "Q^I(s, a_r) and the threshold beta".into(), x_label: "environment steps".into(), y_label: "proxy value".into(), legend_upper: true, ..Panel::default() };
    for (m, runs) in &groups {
        let logs: Vec<&StepLog> = runs.iter().filter_map(|r| r.steps.as_ref()).filter(|s| s.rows.iter().any(|r| r.q_i.is_some())).collect();
        if logs.is_empty() {
            continue;
        }
        let q: Vec<_> = logs.iter().map(|s| window_means(&s.rows, win, |r| r.q_i)).collect();
        let b: Vec<_> = logs.iter().map(|s| window_means(&s.rows, win, |r| r.beta)).collect();
        let (ql, qb) = aggregate(&q);
        let (bl, _) = aggregate(&b);
        let n = logs.len();
        p.series.push(Series { label: format!("{m}: mean Q^I(s, a_r) ({n} seed{})", if n == 1 { "" } else { "s" }), color: color(m), points: ql, band: qb, dashed: false, dots: false });
        p.series.push(Series { label: format!("{m}: beta"), color: color(m), points: bl, band: Vec::new(), dashed: true, dots: false });
    }
    if p.series.is_empty() {
        return Ok(None);
    }
    let png = plot::panels_png(&format!("{env}: AIM's proxy value on the agent's actions"), &[p], 1, (1300, 600), &[])?;
    let caption = format!(
        "The mean over each window of {win} environment steps of AIM's proxy value Q^I(s, a_r) at the agent's proposals (Eq. 5: +1 where the expert would take over, -1 where not), \
         and the switch-to-human threshold beta it is compared with (Eq. 7; dashed). The agent asks for help where Q^I(s, a_r) > beta: as the agent aligns with the expert, Q^I falls."
    );
    Ok(Some(Figure { file: "aim_gate.png".into(), title: "AIM's proxy value and threshold".into(), caption, png }))
}

/// Var(a_r) - threshold of an ensemble method along two late training episodes, against where a
/// human-gated expert (HG-DAgger's rule, f(a_r, a_h) = 1) would take over (step logs).
fn uncertainty(src: &Source, env: &str) -> anyhow::Result<Option<Figure>> {
    let Some(run) = src.runs.iter().find(|r| r.steps.as_ref().is_some_and(|s| s.rows.iter().any(|x| x.uncertainty.is_some()))) else { return Ok(None) };
    let log = run.steps.as_ref().expect("checked");
    let discrete = !is_drive(env);
    // The last two episodes with at least 20 steps after the warm-up (their steps after it; the
    // last may be cut by the budget).
    let mut episodes: BTreeMap<u64, Vec<&StepRecord>> = BTreeMap::new();
    for r in log.rows.iter().filter(|r| !r.warm_up) {
        episodes.entry(r.episode).or_default().push(r);
    }
    let mut chosen: Vec<(u64, Vec<&StepRecord>)> = episodes.into_iter().filter(|(_, v)| v.len() >= 20).collect();
    if chosen.is_empty() {
        return Ok(None);
    }
    let keep = chosen.len().min(2);
    let chosen = chosen.split_off(chosen.len() - keep);
    let mut panels = Vec::new();
    for (ep, rows) in &chosen {
        let mut p = Panel { title: format!("training episode {ep}"), x_label: "step of the episode after the warm-up".into(), y_label: "Var(a_r) - threshold".into(), legend_upper: true, ..Panel::default() };
        let pts: Vec<(f64, f64)> = rows.iter().enumerate().filter_map(|(i, r)| r.uncertainty.map(|u| (i as f64, u))).collect();
        p.series.push(Series::line(format!("{} uncertainty", run.method), color(&run.method), pts));
        p.series.push(Series { label: "gate (0)".into(), color: RGBColor(0, 0, 0), points: vec![(0.0, 0.0), (rows.len() as f64, 0.0)], band: Vec::new(), dashed: true, dots: false });
        let spans = |pred: &dyn Fn(&StepRecord) -> bool, color: RGBColor| -> Vec<Span> {
            let mut out: Vec<Span> = Vec::new();
            for (i, r) in rows.iter().enumerate() {
                if pred(r) {
                    match out.last_mut() {
                        Some(s) if s.to == i as f64 => s.to = i as f64 + 1.0,
                        _ => out.push(Span { from: i as f64, to: i as f64 + 1.0, color }),
                    }
                }
            }
            out
        };
        let (human, robot) = (RGBColor(31, 119, 180), RGBColor(214, 39, 40));
        let eps = run.config.expert_eps;
        p.spans.extend(spans(&|r| steplog::action_differs(&r.a_r, &r.a_h, eps as f32, discrete), human));
        p.spans.extend(spans(&|r| r.actor == Actor::Expert, robot));
        p.span_labels = vec![("a human-gated expert would take over (f(a_r, a_h) = 1)".into(), human), (format!("{} asked: the expert acted", run.method), robot)];
        panels.push(p);
    }
    let png = plot::panels_png(&format!("{env}: {} seed {}, its uncertainty against the expert's judgement", run.method, run.seed), &panels, 1, (1300, 470), &[])?;
    let caption = "Along the last two training episodes with 20 steps or more after the warm-up (their steps after it; the last may be cut by the budget): the ensemble's variance of a_r minus its switch-to-human threshold (above 0: the method asks; Thrifty-DAgger also asks where its risk critic says the agent may fail), \
        the steps where the agent's action differs from the expert's (where a human-gated expert, as in HG-DAgger, would take over), and where the expert acted."
        .to_string();
    Ok(Some(Figure { file: "uncertainty.png".into(), title: "Uncertainty against intervention".into(), caption, png }))
}

/// The toy scenario top-down: the agent's steering along its last episodes and the states where
/// each method asked for help (step logs of `MetaDrive-Toy-v0` runs).
fn intervention_map(src: &Source) -> anyhow::Result<Option<Figure>> {
    use aim_envs::metadrive::env::MetaDrive;
    use aim_envs::metadrive::render::{render_in, Scale, View};
    let mut picked: Vec<&RunData> = Vec::new();
    for m in ["aim", "thrifty-dagger", "ensemble-dagger"] {
        if let Some(r) = src.runs.iter().find(|r| r.env == "MetaDrive-Toy-v0" && r.method == m && r.steps.is_some()) {
            picked.push(r);
        }
    }
    if picked.is_empty() {
        return Ok(None);
    }
    let mut maps = Vec::new();
    for run in &picked {
        let cfg = run.config.resolve().with_context(|| format!("`{}`", run.dir.display()))?;
        let mut env = aim_envs::make_with(cfg.env_id(), &cfg.train_env)?;
        env.reset(Some(cfg.train_seed(0)));
        let md: &MetaDrive = env.unwrapped().downcast_ref().context("MetaDrive-Toy-v0 is a MetaDrive environment")?;
        let scene = md.scene().context("after reset")?;
        let view = View::of_map(scene.map, Scale::Width(560));
        let img = render_in(&scene, &view);
        let log = run.steps.as_ref().expect("picked with a log");
        let to_px = |x: f64, y: f64| {
            let p = view.to_pixel([x, y]);
            (p[0], p[1])
        };
        let mut marks = Vec::new();
        // The agent's steering along its last 3 episodes: an arrow along heading + steering.
        let last_eps: Vec<u64> = {
            let mut e: Vec<u64> = log.rows.iter().map(|r| r.episode).collect();
            e.dedup();
            e.into_iter().rev().take(3).collect()
        };
        for r in log.rows.iter().filter(|r| last_eps.contains(&r.episode)).step_by(4) {
            if let (Some((x, y, h)), Some(&steer)) = (r.pose, r.a_r.first()) {
                let dir = h + steer as f64 * 40f64.to_radians();
                let len = 10.0;
                marks.push(Mark::Arrow { from: to_px(x, y), to: to_px(x + len * dir.cos(), y + len * dir.sin()), color: RGBColor(20, 20, 20) });
            }
        }
        // Where it asked for help (a takeover starting after the warm-up), over the whole run.
        let mut asked = 0;
        for r in log.rows.iter().filter(|r| r.takeover == Takeover::Start && !r.warm_up) {
            if let Some((x, y, _)) = r.pose {
                marks.push(Mark::Ring { at: to_px(x, y), radius: 6, color: color(&run.method) });
                asked += 1;
            }
        }
        let steps = log.rows.last().map(|r| r.step).unwrap_or(0);
        maps.push(MapPanel { caption: format!("{} seed {}: {asked} requests in {steps} steps", run.method, run.seed), width: img.width, height: img.height, rgb: img.data, marks });
    }
    let legend: Vec<(String, RGBColor)> = std::iter::once(("agent's steering (last 3 episodes)".to_string(), RGBColor(20, 20, 20))).chain(picked.iter().map(|r| (format!("{} asked for help", r.method), color(&r.method)))).collect();
    let png = plot::maps_png("MetaDrive-Toy-v0: where each method asks for help", &maps, &legend)?;
    let caption = "The toy scenario from above (a curve, a straight with cones and a roadblock, a curve). Arrows: the agent's proposed steering along its last three training episodes \
        (the heading turned by a_r's steering times 40 degrees, every fourth step, 10 m long). Rings: the states where the method asked for help (a takeover started after the warm-up), over the whole run."
        .to_string();
    Ok(Some(Figure { file: "intervention_map.png".into(), title: "Where the methods ask for help".into(), caption, png }))
}

/// What `aim report` trains besides drawing (both off by default).
#[derive(Debug, Clone)]
pub struct Options {
    /// BC from scratch on the first T expert samples of each run ([`aim_learn::analysis::data_quality`]).
    pub data_quality: bool,
    /// An AIM proxy value trained on each run's buffers ([`aim_learn::analysis::proxy_value`]).
    pub proxy_value: bool,
    /// Adam steps of each BC training.
    pub bc_steps: usize,
    /// Evaluation episodes of each BC policy (default: the run's).
    pub episodes: Option<u64>,
    /// Adam steps of each proxy-value fit.
    pub proxy_steps: usize,
    /// Sizes T of the data-quality figure (default [`DATA_SIZES`]).
    pub data_sizes: Vec<usize>,
    /// Count the data-quality samples from the run's first, warm-up included.
    pub data_with_warm_up: bool,
}

/// Sizes T of the data-quality figure.
pub const DATA_SIZES: [usize; 6] = [50, 125, 250, 500, 1000, 2000];
/// Points of the proxy-value figure.
const PROXY_POINTS: usize = 10;

/// BC from scratch on each run's first T expert samples.
fn data_quality(src: &Source, env: &str, n_seeds: &str, opts: &Options) -> anyhow::Result<Figure> {
    use rayon::prelude::*;
    type RunQuality = (String, (String, Vec<(usize, f64, f64)>));
    let results: Vec<anyhow::Result<RunQuality>> = src
        .runs
        .par_iter()
        .map(|r| {
            let data = aim_learn::analysis::load(&r.dir).with_context(|| format!("`{}`", r.dir.display()))?;
            let episodes = opts.episodes.unwrap_or(data.cfg.eval_episodes);
            let q = aim_learn::analysis::data_quality(&data, &opts.data_sizes, opts.bc_steps, episodes, opts.data_with_warm_up).with_context(|| format!("`{}`", r.dir.display()))?;
            Ok((format!("{} {}", r.method, r.seed), (r.method.clone(), q)))
        })
        .collect();
    let results = results.into_iter().collect::<anyhow::Result<Vec<_>>>()?;
    let per_run: Vec<String> = results.iter().map(|(run, (_, q))| format!("{run}: {}", q.iter().map(|x| format!("T {} {:.2}", x.0, x.1)).collect::<Vec<_>>().join(", "))).collect();
    let by = group(results.into_iter().map(|(_, (m, q))| (m, q.iter().map(|x| (x.0 as f64, x.1)).collect::<Vec<(f64, f64)>>())));
    let from = if opts.data_with_warm_up { "warm-up included" } else { "after the warm-up" };
    let mut p = Panel { title: "BC from scratch on each method's first T expert samples".into(), x_label: format!("expert samples T ({from})"), y_label: "success rate".into(), y_range: Some((0.0, 1.0)), no_legend: true, ..Panel::default() };
    for (m, curves) in &by {
        // Mean over the seeds that collected T samples (no carrying forward here).
        let mut xs: Vec<f64> = curves.iter().flatten().map(|p| p.0).collect();
        xs.sort_by(|a, b| a.total_cmp(b));
        xs.dedup();
        let (mut line, mut band) = (Vec::new(), Vec::new());
        for x in xs {
            let v: Vec<f64> = curves.iter().filter_map(|c| c.iter().find(|p| p.0 == x).map(|p| p.1)).collect();
            let (mu, sd) = mean_sd(&v);
            line.push((x, mu));
            band.push((x, mu - sd, mu + sd));
        }
        p.series.push(Series { label: m.clone(), color: color(m), points: line, band, dashed: false, dots: false });
    }
    let groups = by_method(&src.runs);
    let png = plot::panels_png(&format!("{env}: quality of the expert data each method asked for ({n_seeds})"), &[p], 1, (1300, 600), &legend(&groups))?;
    let caption = format!(
        "A fresh policy trained by BC ({} Adam steps, the run's minibatch size and learning rate) on the first T expert-labelled samples each run collected ({}), for T in {:?}, then evaluated alone on the run's evaluation episodes. A method's line stops at the most samples its runs collected; a point is the mean over the seeds that reached it. Success per run: {}.",
        opts.bc_steps,
        if opts.data_with_warm_up { "counting from the first, warm-up included" } else { "after its warm-up" },
        opts.data_sizes,
        per_run.join("; ")
    );
    Ok(Figure { file: "data_quality.png".into(), title: "Data quality".into(), caption, png })
}

/// An AIM proxy value trained on each run's own buffers, on its agent's proposals.
fn proxy_value(src: &Source, env: &str, n_seeds: &str, opts: &Options) -> anyhow::Result<Figure> {
    use rayon::prelude::*;
    let results: Vec<anyhow::Result<(String, Vec<(f64, f64)>)>> = src
        .runs
        .par_iter()
        .map(|r| {
            let data = aim_learn::analysis::load(&r.dir).with_context(|| format!("`{}`", r.dir.display()))?;
            let c = aim_learn::analysis::proxy_value(&data, PROXY_POINTS, opts.proxy_steps);
            Ok((r.method.clone(), c.into_iter().map(|(x, v)| (x as f64, v)).collect()))
        })
        .collect();
    let groups = by_method(&src.runs);
    let mut p = Panel { title: "mean Q^I(s, a_r) of a proxy value trained on the run's expert data".into(), x_label: "environment steps".into(), y_label: "proxy value Q^I(s, a_r)".into(), y_range: Some((-1.05, 1.05)), no_legend: true, ..Panel::default() };
    let by = group(results.into_iter().collect::<anyhow::Result<Vec<_>>>()?);
    for (m, cs) in &by {
        let (line, band) = aggregate(cs);
        p.series.push(Series { label: m.clone(), color: color(m), points: line, band, dashed: false, dots: false });
    }
    let png = plot::panels_png(&format!("{env}: how fast each agent aligns with the expert ({n_seeds})"), &[p], 1, (1300, 600), &legend(&groups))?;
    let caption = format!(
        "At {PROXY_POINTS} points of each run, an AIM proxy value trained from scratch ({} Adam steps of J_AIM, Eq. 3: Q(s, a_h) -> -1, Q(s, a_r) -> +1 where the agent's proposal differed) on the expert data collected so far, and its mean on the agent's proposals over the steps since the previous point. Lower: the agent proposes what the expert would do.",
        opts.proxy_steps
    );
    Ok(Figure { file: "proxy_value.png".into(), title: "Proxy value of each method's agent".into(), caption, png })
}

/// The commands that produced the data.
fn commands(src: &Source) -> Vec<String> {
    match &src.sweep {
        Some(s) => {
            let env = s.get("env").and_then(|v| v.as_str()).unwrap_or("?");
            let methods: Vec<&str> = s.get("methods").and_then(|m| m.as_array()).map(|a| a.iter().filter_map(|v| v.as_str()).collect()).unwrap_or_default();
            let seeds: Vec<String> = s.get("seeds").and_then(|m| m.as_array()).map(|a| a.iter().map(|v| v.to_string()).collect()).unwrap_or_default();
            let budget = s.get("budget").map(|v| v.to_string()).unwrap_or_default();
            let cfg = if src.dir.join("shared-config.toml").is_file() { format!(" --config {}", src.dir.join("shared-config.toml").display()) } else { String::new() };
            vec![format!("aim sweep --env {env} --methods {} --seeds {} --budget {budget}{cfg} --out {}", methods.join(","), seeds.join(","), src.dir.display())]
        }
        None => {
            let r = &src.runs[0];
            vec![format!("aim train --config {} --out {}   # config.toml holds every value of the run", r.dir.join("config.toml").display(), r.dir.display())]
        }
    }
}

/// Builds every figure it can; returns them and the notes on those it could not.
pub fn figures(src: &Source, opts: &Options) -> anyhow::Result<(Vec<Figure>, Vec<String>)> {
    let envs: Vec<&str> = {
        let mut e: Vec<&str> = src.runs.iter().map(|r| r.env.as_str()).collect();
        e.dedup();
        e
    };
    if envs.len() > 1 {
        anyhow::bail!("`{}` mixes environments ({}): report on one environment at a time", src.dir.display(), envs.join(", "));
    }
    let env = envs[0];
    let seeds: Vec<u64> = {
        let mut s: Vec<u64> = src.runs.iter().map(|r| r.seed).collect();
        s.sort();
        s.dedup();
        s
    };
    let n_seeds = format!("{} seed{}", seeds.len(), if seeds.len() == 1 { "" } else { "s" });
    let mut figs = vec![curves(src, env, &n_seeds)?, intervention(src, env, &n_seeds)?];
    let mut notes = Vec::new();
    let without: Vec<String> = src.runs.iter().filter(|r| r.steps.is_none()).map(|r| format!("{} seed {}", r.method, r.seed)).collect();
    let how = "rerun with `aim train --log-steps` (sweeps log by default)";
    if !without.is_empty() && without.len() == src.runs.len() {
        notes.push(format!("None of the {} runs has a per-step log (`steps.csv.gz`); the figures below come from their metrics.csv alone.", src.runs.len()));
    } else if !without.is_empty() {
        notes.push(format!(
            "{} of {} runs have no per-step log (`steps.csv.gz`): {}. The deviation ratio, AIM's proxy value, the uncertainty trace and the intervention map need it, and leave those runs out; {how}.",
            without.len(),
            src.runs.len(),
            without.join(", ")
        ));
    }
    match deviation(src, env, &n_seeds)? {
        Some(f) => figs.push(f),
        None => notes.push(format!("No deviation-ratio figure: no run has a per-step log; {how}.")),
    }
    match aim_gate(src, env)? {
        Some(f) => figs.push(f),
        None => notes.push("No figure of AIM's proxy value: it needs an AIM run (aim, aim-no-td, aim-reward) with a per-step log.".into()),
    }
    match uncertainty(src, env)? {
        Some(f) => figs.push(f),
        None => notes.push("No uncertainty trace: it needs an Ensemble-DAgger or Thrifty-DAgger run with a per-step log and an episode of 20 steps or more after its warm-up.".into()),
    }
    if opts.proxy_value {
        figs.push(proxy_value(src, env, &n_seeds, opts)?);
    } else {
        notes.push("No proxy-value figure (an AIM proxy value trained on each method's buffers): `aim report --proxy-value` trains it.".into());
    }
    if opts.data_quality {
        figs.push(data_quality(src, env, &n_seeds, opts)?);
    } else {
        notes.push("No data-quality figure (BC from scratch on each method's first T expert samples): `aim report --data-quality` trains it.".into());
    }
    match intervention_map(src)? {
        Some(f) => figs.push(f),
        None => notes.push("No intervention map: it is drawn for runs on MetaDrive-Toy-v0 with per-step logs, e.g. `aim sweep --env MetaDrive-Toy-v0 --methods aim,thrifty-dagger --seeds 0 --budget 2000 --out runs/toy`.".into()),
    }
    Ok((figs, notes))
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// A Markdown pipe table as HTML (other lines as paragraphs).
fn md_block_to_html(md: &str) -> String {
    let mut out = String::new();
    let mut in_table = false;
    for line in md.lines() {
        let t = line.trim();
        if t.starts_with('|') {
            let cells: Vec<&str> = t.trim_matches('|').split('|').map(str::trim).collect();
            if cells.iter().all(|c| c.chars().all(|ch| ch == '-' || ch == ':')) {
                continue;
            }
            if !in_table {
                out.push_str("<table>\n<tr>");
                cells.iter().for_each(|c| write!(out, "<th>{}</th>", html_escape(c)).unwrap());
                out.push_str("</tr>\n");
                in_table = true;
            } else {
                out.push_str("<tr>");
                cells.iter().for_each(|c| write!(out, "<td>{}</td>", html_escape(c)).unwrap());
                out.push_str("</tr>\n");
            }
        } else {
            if in_table {
                out.push_str("</table>\n");
                in_table = false;
            }
            if !t.is_empty() {
                writeln!(out, "<p>{}</p>", html_escape(t.trim_start_matches("- "))).unwrap();
            }
        }
    }
    if in_table {
        out.push_str("</table>\n");
    }
    out
}

/// Writes the figures, `report.md` and `report.html` into `out`; returns the written paths.
pub fn write(src: &Source, out: &Path, opts: &Options) -> anyhow::Result<Vec<PathBuf>> {
    let (figs, notes) = figures(src, opts)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create `{}`", out.display()))?;
    let mut written = Vec::new();
    for f in &figs {
        let p = out.join(&f.file);
        crate::output::write_atomic(&p, &f.png)?;
        written.push(p);
    }
    let env = &src.runs[0].env;
    let title = format!("{}: {} {}", env, if src.sweep.is_some() { "sweep" } else { "run" }, src.dir.display());
    let table = std::fs::read_to_string(src.dir.join("table.md")).ok();
    let cmds = commands(src);
    let report_cmd = format!(
        "aim report {} --out {}{}{}",
        src.dir.display(),
        out.display(),
        if opts.proxy_value { format!(" --proxy-value --proxy-steps {}", opts.proxy_steps) } else { String::new() },
        if opts.data_quality {
            let sizes = opts.data_sizes.iter().map(|t| t.to_string()).collect::<Vec<_>>().join(",");
            format!(" --data-quality --bc-steps {} --data-sizes {sizes}{}", opts.bc_steps, if opts.data_with_warm_up { " --data-with-warm-up" } else { "" })
        } else {
            String::new()
        }
    );

    let mut md = format!("# {title}\n\n");
    md.push_str("## How the data was made\n\n```\n");
    for c in &cmds {
        md.push_str(c);
        md.push('\n');
    }
    md.push_str(&report_cmd);
    md.push_str("\n```\n\n");
    let summary_md = match &table {
        Some(t) => t.clone(),
        None => run_table(src),
    };
    md.push_str("## Results\n\n");
    md.push_str(&summary_md);
    md.push('\n');
    let budget_md = budget_table(src);
    if let Some(b) = &budget_md {
        md.push_str(&format!("\n## {BUDGET_TITLE}\n\n{b}"));
    }
    if !src.excluded.is_empty() {
        md.push_str(&format!("\n**Runs left out of every figure ({}):**\n\n", src.excluded.len()));
        for (n, w) in &src.excluded {
            md.push_str(&format!("- {n}: {w}\n"));
        }
    }
    if !notes.is_empty() {
        md.push_str("\n## Figures not drawn\n\n");
        for n in &notes {
            md.push_str(&format!("- {n}\n"));
        }
    }
    md.push_str("\n## Figures\n\n");
    for f in &figs {
        md.push_str(&format!("### {}\n\n![{}]({})\n\n{}\n\n", f.title, f.title, f.file, f.caption));
    }

    let mut html = String::new();
    html.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n");
    write!(html, "<title>{}</title>\n", html_escape(&title)).unwrap();
    html.push_str("<style>body{font-family:'DejaVu Sans',Helvetica,Arial,sans-serif;max-width:1600px;margin:2em auto;padding:0 1.5em;color:#222;line-height:1.45}\
        h1{font-size:1.6em}h2{margin-top:1.6em;border-bottom:1px solid #ddd}figure{margin:1.5em 0}img{max-width:100%;border:1px solid #ddd}\
        figcaption{color:#444;max-width:70em}table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:.3em .7em;text-align:right}\
        td:first-child,th:first-child{text-align:left;white-space:nowrap}pre{background:#f5f5f5;padding:.8em;overflow-x:auto}.note{color:#8a4b00}</style></head><body>\n");
    write!(html, "<h1>{}</h1>\n<h2>How the data was made</h2>\n<pre>", html_escape(&title)).unwrap();
    for c in cmds.iter().chain(std::iter::once(&report_cmd)) {
        writeln!(html, "{}", html_escape(c)).unwrap();
    }
    html.push_str("</pre>\n<h2>Results</h2>\n");
    html.push_str(&md_block_to_html(&summary_md));
    if let Some(b) = &budget_md {
        write!(html, "<h2>{BUDGET_TITLE}</h2>\n{}", md_block_to_html(b)).unwrap();
    }
    if !src.excluded.is_empty() {
        write!(html, "<p class=\"note\"><b>Runs left out of every figure ({}):</b></p><ul>", src.excluded.len()).unwrap();
        for (n, w) in &src.excluded {
            write!(html, "<li>{}: {}</li>", html_escape(n), html_escape(w)).unwrap();
        }
        html.push_str("</ul>\n");
    }
    if !notes.is_empty() {
        html.push_str("<h2>Figures not drawn</h2><ul>");
        for n in &notes {
            write!(html, "<li class=\"note\">{}</li>", html_escape(n)).unwrap();
        }
        html.push_str("</ul>\n");
    }
    html.push_str("<h2>Figures</h2>\n");
    for f in &figs {
        let b64 = base64::engine::general_purpose::STANDARD.encode(&f.png);
        write!(
            html,
            "<figure id=\"{id}\"><h3>{t}</h3><img alt=\"{file}\" data-file=\"{file}\" src=\"data:image/png;base64,{b64}\"><figcaption>{c}</figcaption></figure>\n",
            id = f.file.trim_end_matches(".png"),
            t = html_escape(&f.title),
            file = f.file,
            c = html_escape(&f.caption)
        )
        .unwrap();
    }
    html.push_str("</body></html>\n");
    let (mdp, htp) = (out.join("report.md"), out.join("report.html"));
    crate::output::write_atomic(&mdp, md.as_bytes())?;
    crate::output::write_atomic(&htp, html.as_bytes())?;
    written.push(mdp);
    written.push(htp);
    Ok(written)
}

const BUDGET_TITLE: &str = "Where the expert-involved budget went";

/// Per run with a step log, where its expert-involved steps went ([`steplog::budget_use`]):
/// the warm-up, takeovers, watching the agent, and how many were spent standing still for
/// [`STALL_STEPS`]+ steps (a simulated human pushing a stuck car wastes the budget); None
/// without a logged run.
fn budget_table(src: &Source) -> Option<String> {
    let mut t = format!(
        "Expert-involved steps per run, from the step logs. Standing still: after the warm-up, the agent had not moved (MetaDrive: under 1 km/h; MiniGrid: one cell) for {STALL_STEPS} steps or more.\n\n\
         | method | seed | best success | expert-involved | warm-up | takeover steps | watched | standing still | takeovers | longest takeover |\n|---|---|---|---|---|---|---|---|---|---|\n"
    );
    let logged: Vec<(&RunData, &StepLog)> = src.runs.iter().filter_map(|r| Some((r, r.steps.as_ref()?))).collect();
    for (r, log) in &logged {
        let u = steplog::budget_use(&log.rows, !is_drive(&r.env), STALL_STEPS);
        t.push_str(&format!(
            "| {} | {} | {:.2} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.method, r.seed, best_success(r), u.involved, u.warm_up, u.takeover, u.watched, u.stalled, u.takeovers, u.longest_takeover
        ));
    }
    (!logged.is_empty()).then_some(t)
}

/// The best success rate of a run's evaluations so far (NaN before the first).
fn best_success(r: &RunData) -> f64 {
    r.metrics.col("success_rate").into_iter().flatten().fold(f64::NAN, f64::max)
}

/// The figures of single runs as a table (a sweep has its own `table.md`).
fn run_table(src: &Source) -> String {
    let mut t = String::from("| method | seed | best success | last success | expert-involved steps | expert data | total steps |\n|---|---|---|---|---|---|---|\n");
    for r in &src.runs {
        let (best, last, inv, data, total) = match &r.summary {
            Some(s) => (format!("{:.2}", s.best.success_rate), format!("{:.2}", s.last.success_rate), s.expert_involved_steps.to_string(), s.expert_data.to_string(), s.total_steps.to_string()),
            None => {
                let best = best_success(r);
                let last = r.metrics.col("success_rate").into_iter().flatten().last().unwrap_or(f64::NAN);
                let g = |c: &str| r.metrics.col(c).into_iter().flatten().last().map(|v| format!("{v:.0}")).unwrap_or_default();
                (format!("{best:.2}"), format!("{last:.2} (unfinished)"), g("expert_involved_steps"), g("expert_data"), g("total_steps"))
            }
        };
        t.push_str(&format!("| {} | {} | {best} | {last} | {inv} | {data} | {total} |\n", r.method, r.seed));
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn aggregate_carries_a_stopped_run_forward() {
        let a = vec![(0.0, 0.0), (100.0, 1.0), (200.0, 1.0)];
        let b = vec![(0.0, 0.0), (100.0, 0.0)];
        let (line, band) = aggregate(&[a, b]);
        assert_eq!(line, vec![(0.0, 0.0), (100.0, 0.5), (200.0, 0.5)]);
        let sd = (0.5f64).sqrt();
        assert!((band[1].2 - (0.5 + sd)).abs() < 1e-12);
    }

    #[test]
    fn markdown_tables_become_html() {
        let h = md_block_to_html("title\n\n| a | b |\n|---|---|\n| 1 | <2> |\n");
        assert!(h.contains("<th>a</th>") && h.contains("<td>&lt;2&gt;</td>") && h.contains("<p>title</p>"), "{h}");
    }
}
