//! Conformance against episodes recorded from the Python `minigrid` package.
//!
//! A recording (`<env id>/<policy>/seed_<n>.jsonl`, format in `spec/minigrid.md`) holds a reset
//! line (layout, generator trace and state, first observation, actions) and one line per step.
//! [`check_file`] replays it twice:
//!
//! - **seeded**: the environment is made from the id and reset with the recorded seed; the
//!   layout, the agent, the PCG64 state after reset and the first observation must match;
//! - **transplanted**: the recorded layout is loaded as it is ([`MiniGrid::load_layout`]), so
//!   that the step logic is checked apart from generation;
//!
//! and in both compares, step by step, the image, direction, reward, terminated, truncated, the
//! agent's position and direction and the step count. The first difference is reported.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::{Cell, Grid, Layout, MiniGrid};
use crate::{registry, Action, Env, Observation};

#[derive(Debug, Deserialize)]
struct RngState {
    state: String,
    inc: String,
    has_uint32: u8,
    uinteger: u64,
}

#[derive(Debug, Deserialize)]
struct ResetLine {
    kind: String,
    env_id: String,
    seed: u64,
    width: usize,
    height: usize,
    max_steps: usize,
    grid_xy: Vec<Vec<[u8; 3]>>,
    agent_pos: [i32; 2],
    agent_dir: u8,
    rng_state_after_reset: RngState,
    image: Vec<Vec<[u8; 3]>>,
    direction: u8,
    #[serde(default)]
    pprint: Option<Vec<String>>,
    actions: Vec<usize>,
}

#[derive(Debug, Deserialize)]
struct StepLine {
    kind: String,
    t: usize,
    action: usize,
    image: Vec<Vec<[u8; 3]>>,
    direction: u8,
    reward: f64,
    terminated: bool,
    truncated: bool,
    agent_pos: [i32; 2],
    agent_dir: u8,
    step_count: usize,
}

/// Which replay found a difference.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Seeded,
    Transplanted,
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Mode::Seeded => "seeded",
            Mode::Transplanted => "transplanted",
        })
    }
}

/// Why a recording did not pass.
#[derive(Debug, Clone, PartialEq)]
pub enum Failure {
    /// The file could not be read.
    Io(String),
    /// A line is not what the format says (1-based line number).
    Malformed { line: usize, why: String },
    /// The replay differs from the recording; `step` 0 is the reset.
    Mismatch { mode: Mode, step: usize, field: String, expected: String, got: String },
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Failure::Io(e) => write!(f, "cannot read: {e}"),
            Failure::Malformed { line, why } => write!(f, "line {line}: malformed: {why}"),
            Failure::Mismatch { mode, step, field, expected, got } => {
                write!(f, "{mode} step {step}: {field}: expected {expected}, got {got}")
            }
        }
    }
}

/// All `.jsonl` files under `paths` (files as given, directories recursively), sorted.
pub fn collect_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>, String> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), String> {
        let entries = std::fs::read_dir(dir).map_err(|e| format!("cannot read directory `{}`: {e}", dir.display()))?;
        for entry in entries {
            let path = entry.map_err(|e| format!("cannot read directory `{}`: {e}", dir.display()))?.path();
            if path.is_dir() {
                walk(&path, out)?;
            } else if path.extension().is_some_and(|e| e == "jsonl") {
                out.push(path);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let before = out.len();
            walk(p, &mut out)?;
            out[before..].sort();
        } else if p.is_file() {
            out.push(p.clone());
        } else {
            return Err(format!("no such file or directory: `{}`", p.display()));
        }
    }
    Ok(out)
}

/// Replays one recording in both modes; `Ok` when everything matches.
pub fn check_file(path: &Path) -> Result<(), Failure> {
    let text = std::fs::read_to_string(path).map_err(|e| Failure::Io(e.to_string()))?;
    check_text(&text)
}

/// [`check_file`] on the text of a recording.
pub fn check_text(text: &str) -> Result<(), Failure> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((_, first)) = lines.next() else {
        return Err(Failure::Malformed { line: 1, why: "empty file".into() });
    };
    let reset: ResetLine = serde_json::from_str(first).map_err(|e| Failure::Malformed { line: 1, why: e.to_string() })?;
    if reset.kind != "reset" {
        return Err(Failure::Malformed { line: 1, why: format!("expected kind \"reset\", got {:?}", reset.kind) });
    }
    let mut steps = Vec::new();
    for (i, line) in lines {
        let step: StepLine = serde_json::from_str(line).map_err(|e| Failure::Malformed { line: i + 1, why: e.to_string() })?;
        if step.kind != "step" {
            return Err(Failure::Malformed { line: i + 1, why: format!("expected kind \"step\", got {:?}", step.kind) });
        }
        if step.t != steps.len() + 1 {
            return Err(Failure::Malformed { line: i + 1, why: format!("step t = {}, expected {}", step.t, steps.len() + 1) });
        }
        steps.push(step);
    }
    // A recording cut short (at a line boundary) is not a pass: it holds every listed action,
    // or ends where its episode ends (a random policy's list runs past the time limit).
    let ended = steps.last().is_some_and(|s| s.terminated || s.truncated);
    if steps.len() > reset.actions.len() || (steps.len() < reset.actions.len() && !ended) {
        return Err(Failure::Malformed { line: steps.len() + 2, why: format!("truncated: {} step lines for the {} recorded actions", steps.len(), reset.actions.len()) });
    }
    let recorded: Vec<usize> = steps.iter().map(|s| s.action).collect();
    if recorded != reset.actions[..recorded.len().min(reset.actions.len())] {
        return Err(Failure::Malformed { line: 1, why: "the actions list disagrees with the step lines".into() });
    }
    if reset.grid_xy.len() != reset.width || reset.grid_xy.iter().any(|c| c.len() != reset.height) {
        return Err(Failure::Malformed { line: 1, why: format!("grid_xy is not {}x{}", reset.width, reset.height) });
    }
    check_shape(&reset.image, 1)?;
    for (i, s) in steps.iter().enumerate() {
        check_shape(&s.image, i + 2)?;
    }

    let config = match registry::spec(&reset.env_id).map(|s| s.family) {
        Ok(registry::Family::MiniGrid(c)) => c,
        _ => return Err(Failure::Malformed { line: 1, why: format!("unknown MiniGrid env_id {:?}", reset.env_id) }),
    };
    let mut env = MiniGrid::new(&reset.env_id, config).map_err(|e| Failure::Malformed { line: 1, why: e.to_string() })?;

    // Seeded: the layout comes from the seed.
    let (obs, _) = env.reset(Some(reset.seed));
    let mismatch = |mode, step, field: &str, expected: String, got: String| Failure::Mismatch {
        mode,
        step,
        field: field.to_string(),
        expected,
        got,
    };
    let m = Mode::Seeded;
    let got_grid = grid_xy(env.grid());
    if got_grid != reset.grid_xy {
        let (x, y) = first_grid_difference(&reset.grid_xy, &got_grid);
        return Err(mismatch(m, 0, &format!("grid_xy[{x}][{y}]"), format!("{:?}", reset.grid_xy[x][y]), format!("{:?}", got_grid[x][y])));
    }
    let st = env.rng().expect("seeded").state();
    let rs = &reset.rng_state_after_reset;
    let expected_state = (rs.state.clone(), rs.inc.clone(), rs.has_uint32 != 0, rs.uinteger);
    let got_state = (st.state.to_string(), st.inc.to_string(), st.has_uint32, st.uinteger as u64);
    if expected_state != got_state {
        return Err(mismatch(m, 0, "rng_state_after_reset", format!("{expected_state:?}"), format!("{got_state:?}")));
    }
    if let Some(pp) = &reset.pprint {
        let got = super::pprint(&env);
        let got: Vec<&str> = got.lines().collect();
        if let Some(row) = (0..pp.len().max(got.len())).find(|&r| pp.get(r).map(|s| s.as_str()) != got.get(r).copied()) {
            return Err(mismatch(m, 0, &format!("pprint row {row}"), format!("{:?}", pp.get(row)), format!("{:?}", got.get(row))));
        }
    }
    compare_obs(m, 0, &obs, &reset.image, reset.direction)?;
    compare_agent(m, 0, &env, reset.agent_pos, reset.agent_dir, 0)?;
    replay(m, &mut env, &steps)?;

    // Transplanted: the layout is loaded from the file.
    let m = Mode::Transplanted;
    let mut grid = Grid::new(reset.width, reset.height);
    for (x, col) in reset.grid_xy.iter().enumerate() {
        for (y, code) in col.iter().enumerate() {
            let cell = Cell::decode(*code)
                .ok_or_else(|| Failure::Malformed { line: 1, why: format!("grid_xy[{x}][{y}] = {code:?} is not a supported cell") })?;
            grid.set(x, y, cell);
        }
    }
    let layout = Layout { grid, agent_pos: (reset.agent_pos[0], reset.agent_pos[1]), agent_dir: reset.agent_dir, max_steps: reset.max_steps };
    let (obs, _) = env.load_layout(layout).map_err(|e| Failure::Malformed { line: 1, why: e.to_string() })?;
    compare_obs(m, 0, &obs, &reset.image, reset.direction)?;
    replay(m, &mut env, &steps)
}

fn check_shape(image: &[Vec<[u8; 3]>], line: usize) -> Result<(), Failure> {
    if image.len() != super::VIEW || image.iter().any(|c| c.len() != super::VIEW) {
        return Err(Failure::Malformed { line, why: "image is not 7x7x3".into() });
    }
    Ok(())
}

fn replay(mode: Mode, env: &mut MiniGrid, steps: &[StepLine]) -> Result<(), Failure> {
    for s in steps {
        let step = env.step(&Action::Discrete(s.action)).map_err(|e| Failure::Malformed { line: s.t + 1, why: e.to_string() })?;
        let t = s.t;
        let field = |field: &str, expected: String, got: String| Failure::Mismatch { mode, step: t, field: field.into(), expected, got };
        compare_obs(mode, t, &step.obs, &s.image, s.direction)?;
        if step.reward != s.reward {
            return Err(field("reward", s.reward.to_string(), step.reward.to_string()));
        }
        if step.terminated != s.terminated {
            return Err(field("terminated", s.terminated.to_string(), step.terminated.to_string()));
        }
        if step.truncated != s.truncated {
            return Err(field("truncated", s.truncated.to_string(), step.truncated.to_string()));
        }
        compare_agent(mode, t, env, s.agent_pos, s.agent_dir, s.step_count)?;
    }
    Ok(())
}

fn compare_obs(mode: Mode, step: usize, obs: &Observation, image: &[Vec<[u8; 3]>], direction: u8) -> Result<(), Failure> {
    let Observation::Grid(g) = obs else { unreachable!("MiniGrid observations are grids") };
    for (x, col) in image.iter().enumerate() {
        for (y, expected) in col.iter().enumerate() {
            let o = (x * super::VIEW + y) * 3;
            let got = &g.image[o..o + 3];
            if got != expected {
                return Err(Failure::Mismatch { mode, step, field: format!("image[{x}][{y}]"), expected: format!("{expected:?}"), got: format!("{got:?}") });
            }
        }
    }
    if g.direction != direction {
        return Err(Failure::Mismatch { mode, step, field: "direction".into(), expected: direction.to_string(), got: g.direction.to_string() });
    }
    Ok(())
}

fn compare_agent(mode: Mode, step: usize, env: &MiniGrid, pos: [i32; 2], dir: u8, step_count: usize) -> Result<(), Failure> {
    let got = env.agent_pos();
    if got != (pos[0], pos[1]) {
        return Err(Failure::Mismatch { mode, step, field: "agent_pos".into(), expected: format!("{pos:?}"), got: format!("[{}, {}]", got.0, got.1) });
    }
    if env.agent_dir() != dir {
        return Err(Failure::Mismatch { mode, step, field: "agent_dir".into(), expected: dir.to_string(), got: env.agent_dir().to_string() });
    }
    if env.step_count() != step_count {
        return Err(Failure::Mismatch { mode, step, field: "step_count".into(), expected: step_count.to_string(), got: env.step_count().to_string() });
    }
    Ok(())
}

fn grid_xy(grid: &Grid) -> Vec<Vec<[u8; 3]>> {
    (0..grid.width).map(|x| (0..grid.height).map(|y| grid.get(x, y).encode()).collect()).collect()
}

fn first_grid_difference(a: &[Vec<[u8; 3]>], b: &[Vec<[u8; 3]>]) -> (usize, usize) {
    for x in 0..a.len() {
        for y in 0..a[x].len() {
            if a[x][y] != b[x][y] {
                return (x, y);
            }
        }
    }
    (0, 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn malformed_input_names_the_line() {
        assert!(matches!(check_text(""), Err(Failure::Malformed { line: 1, .. })));
        assert!(matches!(check_text("{not json"), Err(Failure::Malformed { line: 1, .. })));
        let f = check_text("{\"kind\":\"step\"}").unwrap_err();
        assert!(matches!(f, Failure::Malformed { line: 1, .. }), "{f}");
    }
}
