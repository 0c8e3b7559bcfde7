//! MiniGrid MultiRoom and FourRooms, bit-exact with the Python `minigrid` package 3.2.0.
//!
//! ## Description
//! A top-down grid world. The agent must reach the green goal square; in MultiRoom it traverses
//! a chain of rooms, opening the door of each in turn. Same seed, same layout, same observations
//! and rewards as the Python package (see `spec/minigrid.md` and the conformance tests against the
//! recorded fixtures).
//!
//! ## Action Space
//! `Discrete(7)`:
//!
//! | n | action | effect here |
//! |---|---|---|
//! | 0 | left | turn left |
//! | 1 | right | turn right |
//! | 2 | forward | move forward if the cell ahead is empty, an open door or the goal |
//! | 3 | pickup | no-op (nothing to pick up) |
//! | 4 | drop | no-op |
//! | 5 | toggle | open or close the door ahead (unlocked doors) |
//! | 6 | done | no-op |
//!
//! The AIM paper uses left, right, forward and toggle: [`crate::registry::ActionSet::Paper`].
//!
//! ## Observation Space
//! `Box(0, 255, [7, 7, 3], U8)`: the agent's 7x7 egocentric view, each cell encoded as
//! (object, colour, state); cells hidden behind walls or closed doors are 0. The direction is
//! given beside the image.
//!
//! ## Rewards
//! `1 - 0.9 * step_count / max_steps` on reaching the goal, 0 otherwise.
//!
//! ## Starting State
//! MultiRoom: a random chain of rooms; the agent somewhere in the first, facing a random
//! direction; the goal somewhere in the last. FourRooms: random gaps in the four walls; agent
//! and goal anywhere.
//!
//! ## Episode End
//! Terminated: the agent steps onto the goal (or lava). Truncated: `step_count >= max_steps`
//! (`20 * max_rooms` for MultiRoom, 100 for FourRooms).
//!
//! ## Version History
//! - `MiniGrid-MultiRoom-N4-S5-v0` has **six** rooms: upstream registered it with
//!   `minNumRooms=6, maxNumRooms=6` by mistake and kept it for compatibility; `-v1` has four.
//! - `MiniGrid-MultiRoom-N6-S6-v0` is not registered upstream: it is the configuration the AIM
//!   authors trained on (`MultiRoomEnv(6, 6, 6)`).

use std::any::Any;

use crate::rng::Pcg64;
use crate::{Action, Dtype, Env, EnvError, GridObservation, Info, Metrics, Observation, Space, Step};

pub mod expert;
pub mod fixture;
mod fourrooms;
mod multiroom;
pub mod render;

pub use expert::BfsExpert;
pub use multiroom::Room;

/// The side of the agent's square view.
pub const VIEW: usize = 7;
/// The AIM paper's actions: left, right, forward, toggle.
pub const PAPER_ACTIONS: [usize; 4] = [0, 1, 2, 5];
/// Unit vectors of the four directions: right, down, left, up.
pub const DIR_TO_VEC: [(i32, i32); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];

/// MiniGrid's actions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MiniGridAction {
    Left = 0,
    Right = 1,
    Forward = 2,
    Pickup = 3,
    Drop = 4,
    Toggle = 5,
    Done = 6,
}

impl MiniGridAction {
    pub const ALL: [MiniGridAction; 7] = [
        Self::Left,
        Self::Right,
        Self::Forward,
        Self::Pickup,
        Self::Drop,
        Self::Toggle,
        Self::Done,
    ];

    pub fn from_index(i: usize) -> Option<Self> {
        Self::ALL.get(i).copied()
    }
}

/// Object colours, with MiniGrid's indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Color {
    Red = 0,
    Green = 1,
    Blue = 2,
    Purple = 3,
    Yellow = 4,
    Grey = 5,
}

impl Color {
    /// In the order of their names sorted alphabetically, as MultiRoom draws door colours.
    pub const SORTED_BY_NAME: [Color; 6] =
        [Color::Blue, Color::Green, Color::Grey, Color::Purple, Color::Red, Color::Yellow];

    pub fn from_index(i: u8) -> Option<Self> {
        [Color::Red, Color::Green, Color::Blue, Color::Purple, Color::Yellow, Color::Grey].get(i as usize).copied()
    }

    /// The first letter of the name in capitals, as MiniGrid's text rendering prints it.
    pub fn letter(self) -> char {
        match self {
            Color::Red => 'R',
            Color::Green => 'G',
            Color::Blue => 'B',
            Color::Purple => 'P',
            Color::Yellow => 'Y',
            Color::Grey => 'G',
        }
    }

    /// MiniGrid's RGB for the colour.
    pub fn rgb(self) -> [u8; 3] {
        match self {
            Color::Red => [255, 0, 0],
            Color::Green => [0, 255, 0],
            Color::Blue => [0, 0, 255],
            Color::Purple => [112, 39, 195],
            Color::Yellow => [255, 255, 0],
            Color::Grey => [100, 100, 100],
        }
    }
}

/// A door's state, with MiniGrid's indices.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum DoorState {
    Open = 0,
    Closed = 1,
    Locked = 2,
}

/// What a grid cell holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Cell {
    Empty,
    Wall,
    Floor,
    Goal,
    Lava,
    Door { color: Color, state: DoorState },
}

impl Cell {
    /// MiniGrid's (object, colour, state) encoding.
    #[inline]
    pub fn encode(self) -> [u8; 3] {
        match self {
            Cell::Empty => [1, 0, 0],
            Cell::Wall => [2, Color::Grey as u8, 0],
            Cell::Floor => [3, Color::Blue as u8, 0],
            Cell::Goal => [8, Color::Green as u8, 0],
            Cell::Lava => [9, Color::Red as u8, 0],
            Cell::Door { color, state } => [4, color as u8, state as u8],
        }
    }

    /// The inverse of [`Cell::encode`], for layouts loaded from files.
    pub fn decode(code: [u8; 3]) -> Option<Cell> {
        Some(match code[0] {
            1 => Cell::Empty,
            2 => Cell::Wall,
            3 => Cell::Floor,
            8 => Cell::Goal,
            9 => Cell::Lava,
            4 => Cell::Door {
                color: Color::from_index(code[1])?,
                state: match code[2] {
                    0 => DoorState::Open,
                    1 => DoorState::Closed,
                    2 => DoorState::Locked,
                    _ => return None,
                },
            },
            _ => return None,
        })
    }

    /// The agent may stand here.
    #[inline]
    pub fn can_overlap(self) -> bool {
        matches!(self, Cell::Empty | Cell::Floor | Cell::Goal | Cell::Lava | Cell::Door { state: DoorState::Open, .. })
    }

    /// Light passes through (MiniGrid's `see_behind`).
    #[inline]
    pub fn see_behind(self) -> bool {
        !matches!(self, Cell::Wall | Cell::Door { state: DoorState::Closed | DoorState::Locked, .. })
    }
}

/// A `width x height` grid of cells, indexed by (x, y).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Grid {
    pub width: usize,
    pub height: usize,
    cells: Vec<Cell>,
}

impl Grid {
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, cells: vec![Cell::Empty; width * height] }
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> Cell {
        self.cells[y * self.width + x]
    }

    /// The cell at (x, y), or a wall outside the grid (as MiniGrid's `slice`).
    #[inline]
    pub fn get_or_wall(&self, x: i32, y: i32) -> Cell {
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            Cell::Wall
        } else {
            self.cells[y as usize * self.width + x as usize]
        }
    }

    #[inline]
    pub fn set(&mut self, x: usize, y: usize, cell: Cell) {
        self.cells[y * self.width + x] = cell;
    }

    pub fn horz_wall(&mut self, x: usize, y: usize, length: usize) {
        for i in x..x + length {
            self.set(i, y, Cell::Wall);
        }
    }

    pub fn vert_wall(&mut self, x: usize, y: usize, length: usize) {
        for j in y..y + length {
            self.set(x, j, Cell::Wall);
        }
    }
}

/// The two layouts of MiniGrid this crate generates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum MiniGridConfig {
    /// `MultiRoomEnv(minNumRooms, maxNumRooms, maxRoomSize)`, 25x25.
    MultiRoom { min_rooms: usize, max_rooms: usize, max_room_size: usize },
    /// `FourRoomsEnv`, 19x19.
    FourRooms,
}

impl MiniGridConfig {
    pub fn size(&self) -> usize {
        match self {
            MiniGridConfig::MultiRoom { .. } => 25,
            MiniGridConfig::FourRooms => 19,
        }
    }

    pub fn max_steps(&self) -> usize {
        match self {
            MiniGridConfig::MultiRoom { max_rooms, .. } => max_rooms * 20,
            MiniGridConfig::FourRooms => 100,
        }
    }

    pub fn mission(&self) -> &'static str {
        match self {
            MiniGridConfig::MultiRoom { .. } => "traverse the rooms to get to the goal",
            MiniGridConfig::FourRooms => "reach the goal",
        }
    }
}

/// A layout given from outside (a recorded episode, a hand-made level), see
/// [`MiniGrid::load_layout`].
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    pub grid: Grid,
    pub agent_pos: (i32, i32),
    pub agent_dir: u8,
    pub max_steps: usize,
}

/// Per-step measurements of a MiniGrid environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MiniGridMetrics {
    pub step_count: usize,
    pub agent_pos: (i32, i32),
    pub agent_dir: u8,
}

/// A MiniGrid environment. See the module documentation.
#[derive(Debug, Clone)]
pub struct MiniGrid {
    id: String,
    config: MiniGridConfig,
    rng: Option<Pcg64>,
    grid: Grid,
    agent_pos: (i32, i32),
    agent_dir: u8,
    step_count: usize,
    max_steps: usize,
    rooms: Vec<Room>,
    goal_pos: (i32, i32),
}

impl MiniGrid {
    /// A MiniGrid environment of the given configuration; `id` is the name it reports.
    pub fn new(id: &str, config: MiniGridConfig) -> Result<Self, EnvError> {
        if let MiniGridConfig::MultiRoom { min_rooms, max_rooms, max_room_size } = config {
            let bad = |why: String| EnvError::InvalidConfig { what: format!("MultiRoom `{id}`"), why };
            if min_rooms == 0 || min_rooms > max_rooms {
                return Err(bad(format!("need 1 <= min_rooms <= max_rooms, got {min_rooms} and {max_rooms}")));
            }
            if !(4..=23).contains(&max_room_size) {
                return Err(bad(format!("max_room_size must be in 4..=23, got {max_room_size}")));
            }
        }
        let size = config.size();
        Ok(Self {
            id: id.to_string(),
            config,
            rng: None,
            grid: Grid::new(size, size),
            agent_pos: (-1, -1),
            agent_dir: 0,
            step_count: 0,
            max_steps: config.max_steps(),
            rooms: Vec::new(),
            goal_pos: (-1, -1),
        })
    }

    pub fn config(&self) -> MiniGridConfig {
        self.config
    }
    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    pub fn agent_pos(&self) -> (i32, i32) {
        self.agent_pos
    }
    pub fn agent_dir(&self) -> u8 {
        self.agent_dir
    }
    pub fn step_count(&self) -> usize {
        self.step_count
    }
    pub fn max_steps(&self) -> usize {
        self.max_steps
    }
    /// MultiRoom's rooms in order (empty for FourRooms and loaded layouts).
    pub fn rooms(&self) -> &[Room] {
        &self.rooms
    }
    pub fn goal_pos(&self) -> (i32, i32) {
        self.goal_pos
    }
    pub fn mission(&self) -> &'static str {
        self.config.mission()
    }
    /// The generator's state (None before the first reset).
    pub fn rng(&self) -> Option<&Pcg64> {
        self.rng.as_ref()
    }

    /// The cell in front of the agent.
    pub fn front_pos(&self) -> (i32, i32) {
        let (dx, dy) = DIR_TO_VEC[self.agent_dir as usize];
        (self.agent_pos.0 + dx, self.agent_pos.1 + dy)
    }

    /// Replaces the current episode's layout by `layout` (step count 0) and returns the first
    /// observation. The generator is left as it is.
    pub fn load_layout(&mut self, layout: Layout) -> Result<(Observation, Info), EnvError> {
        let Layout { grid, agent_pos, agent_dir, max_steps } = layout;
        let (x, y) = agent_pos;
        if x < 0 || y < 0 || x as usize >= grid.width || y as usize >= grid.height {
            return Err(EnvError::InvalidLayout(format!("agent position {agent_pos:?} outside the {}x{} grid", grid.width, grid.height)));
        }
        if agent_dir > 3 {
            return Err(EnvError::InvalidLayout(format!("agent direction {agent_dir}, expected 0..=3")));
        }
        if !grid.get(x as usize, y as usize).can_overlap() {
            return Err(EnvError::InvalidLayout(format!("agent at {agent_pos:?} stands on {:?}", grid.get(x as usize, y as usize))));
        }
        if max_steps == 0 {
            return Err(EnvError::InvalidLayout("max_steps must be positive".into()));
        }
        self.goal_pos = (0..grid.height)
            .flat_map(|y| (0..grid.width).map(move |x| (x, y)))
            .find(|&(x, y)| grid.get(x, y) == Cell::Goal)
            .map(|(x, y)| (x as i32, y as i32))
            .unwrap_or((-1, -1));
        self.grid = grid;
        self.agent_pos = agent_pos;
        self.agent_dir = agent_dir;
        self.max_steps = max_steps;
        self.step_count = 0;
        self.rooms.clear();
        Ok((self.gen_obs(), self.info(false)))
    }

    /// MiniGrid's `place_obj`: draws cells in `top..top+size` (clipped to the grid) until one is
    /// empty and not the agent's; places `cell` there (if any) and returns the position.
    fn place_obj(&mut self, cell: Option<Cell>, top: (i32, i32), size: (i32, i32)) -> (i32, i32) {
        let rng = self.rng.as_mut().expect("seeded before generation");
        let top = (top.0.max(0), top.1.max(0));
        let (w, h) = (self.grid.width as i32, self.grid.height as i32);
        loop {
            let x = rng.integers(top.0 as i64, (top.0 + size.0).min(w) as i64) as i32;
            let y = rng.integers(top.1 as i64, (top.1 + size.1).min(h) as i64) as i32;
            if self.grid.get(x as usize, y as usize) != Cell::Empty || (x, y) == self.agent_pos {
                continue;
            }
            if let Some(c) = cell {
                self.grid.set(x as usize, y as usize, c);
            }
            return (x, y);
        }
    }

    /// MiniGrid's `place_agent` with a random direction.
    fn place_agent(&mut self, top: (i32, i32), size: (i32, i32)) {
        self.agent_pos = (-1, -1);
        self.agent_pos = self.place_obj(None, top, size);
        self.agent_dir = self.rng.as_mut().expect("seeded").integers(0, 4) as u8;
    }

    fn gen_grid(&mut self) {
        let size = self.config.size();
        self.grid = Grid::new(size, size);
        match self.config {
            MiniGridConfig::MultiRoom { min_rooms, max_rooms, max_room_size } => {
                let rng = self.rng.as_mut().expect("seeded");
                let rooms = multiroom::place_rooms(rng, size, size, min_rooms, max_rooms, max_room_size);
                multiroom::draw_rooms(rng, &mut self.grid, &rooms);
                self.rooms = rooms;
                let first = self.rooms[0];
                let last = *self.rooms.last().expect("at least one room");
                self.place_agent(first.top, first.size);
                self.goal_pos = self.place_obj(Some(Cell::Goal), last.top, last.size);
            }
            MiniGridConfig::FourRooms => {
                fourrooms::draw_walls(self.rng.as_mut().expect("seeded"), &mut self.grid);
                self.rooms.clear();
                let whole = (size as i32, size as i32);
                self.place_agent((0, 0), whole);
                self.goal_pos = self.place_obj(Some(Cell::Goal), (0, 0), whole);
            }
        }
    }

    /// The observation as MiniGrid's `gen_obs` computes it (`see_through_walls = false`).
    pub fn gen_obs(&self) -> Observation {
        let mut image = vec![0u8; VIEW * VIEW * 3];
        self.write_obs_image(&mut image);
        Observation::Grid(GridObservation { image, width: VIEW, height: VIEW, channels: 3, direction: self.agent_dir })
    }

    /// Writes the 7x7x3 image into `out` (`[x][y][channel]`).
    pub fn write_obs_image(&self, out: &mut [u8]) {
        let view = self.view_cells();
        let mask = visibility(&view);
        for vx in 0..VIEW {
            for vy in 0..VIEW {
                let o = (vx * VIEW + vy) * 3;
                if mask[vx][vy] {
                    // The agent's own cell shows what it carries: nothing.
                    let cell = if (vx, vy) == (VIEW / 2, VIEW - 1) { Cell::Empty } else { view[vx][vy] };
                    out[o..o + 3].copy_from_slice(&cell.encode());
                } else {
                    out[o..o + 3].copy_from_slice(&[0, 0, 0]);
                }
            }
        }
    }

    /// The cells of the agent's view, `[vx][vy]`, the agent at (3, 6) facing -vy.
    pub fn view_cells(&self) -> [[Cell; VIEW]; VIEW] {
        let (fx, fy) = DIR_TO_VEC[self.agent_dir as usize];
        let (rx, ry) = (-fy, fx);
        let (ax, ay) = self.agent_pos;
        let mut view = [[Cell::Wall; VIEW]; VIEW];
        for (vx, col) in view.iter_mut().enumerate() {
            for (vy, cell) in col.iter_mut().enumerate() {
                let f = (VIEW - 1 - vy) as i32;
                let r = vx as i32 - (VIEW / 2) as i32;
                *cell = self.grid.get_or_wall(ax + fx * f + rx * r, ay + fy * f + ry * r);
            }
        }
        view
    }

    /// World positions of the cells the agent sees (for rendering its view).
    pub fn visible_cells(&self) -> Vec<(i32, i32)> {
        let (fx, fy) = DIR_TO_VEC[self.agent_dir as usize];
        let (rx, ry) = (-fy, fx);
        let mask = visibility(&self.view_cells());
        let mut out = Vec::new();
        for (vx, col) in mask.iter().enumerate() {
            for (vy, &seen) in col.iter().enumerate() {
                if seen {
                    let f = (VIEW - 1 - vy) as i32;
                    let r = vx as i32 - (VIEW / 2) as i32;
                    out.push((self.agent_pos.0 + fx * f + rx * r, self.agent_pos.1 + fy * f + ry * r));
                }
            }
        }
        out
    }

    fn info(&self, success: bool) -> Info {
        Info {
            success,
            cost: 0.0,
            metrics: Metrics::MiniGrid(MiniGridMetrics {
                step_count: self.step_count,
                agent_pos: self.agent_pos,
                agent_dir: self.agent_dir,
            }),
        }
    }

    /// One step with a typed action; see the module documentation for the rules.
    pub fn step_action(&mut self, action: MiniGridAction) -> Step {
        self.step_count += 1;
        let mut reward = 0.0;
        let mut terminated = false;
        let mut success = false;
        let (fx, fy) = self.front_pos();
        let front = self.grid.get_or_wall(fx, fy);
        match action {
            MiniGridAction::Left => self.agent_dir = (self.agent_dir + 3) % 4,
            MiniGridAction::Right => self.agent_dir = (self.agent_dir + 1) % 4,
            MiniGridAction::Forward => {
                if front.can_overlap() {
                    self.agent_pos = (fx, fy);
                }
                if front == Cell::Goal {
                    terminated = true;
                    success = true;
                    reward = goal_reward(self.step_count, self.max_steps);
                }
                if front == Cell::Lava {
                    terminated = true;
                }
            }
            MiniGridAction::Toggle => {
                if let Cell::Door { color, state } = front {
                    let state = match state {
                        DoorState::Open => DoorState::Closed,
                        DoorState::Closed => DoorState::Open,
                        DoorState::Locked => DoorState::Locked, // needs a key; none to carry here
                    };
                    self.grid.set(fx as usize, fy as usize, Cell::Door { color, state });
                }
            }
            MiniGridAction::Pickup | MiniGridAction::Drop | MiniGridAction::Done => {}
        }
        let truncated = self.step_count >= self.max_steps;
        Step { obs: self.gen_obs(), reward, terminated, truncated, info: self.info(success) }
    }
}

/// MiniGrid's `process_vis` on the 7x7 view, the agent at (3, 6).
fn visibility(view: &[[Cell; VIEW]; VIEW]) -> [[bool; VIEW]; VIEW] {
    let mut mask = [[false; VIEW]; VIEW];
    mask[VIEW / 2][VIEW - 1] = true;
    for j in (0..VIEW).rev() {
        for i in 0..VIEW - 1 {
            if !mask[i][j] || !view[i][j].see_behind() {
                continue;
            }
            mask[i + 1][j] = true;
            if j > 0 {
                mask[i + 1][j - 1] = true;
                mask[i][j - 1] = true;
            }
        }
        for i in (1..VIEW).rev() {
            if !mask[i][j] || !view[i][j].see_behind() {
                continue;
            }
            mask[i - 1][j] = true;
            if j > 0 {
                mask[i - 1][j - 1] = true;
                mask[i][j - 1] = true;
            }
        }
    }
    mask
}

impl Env for MiniGrid {
    fn id(&self) -> &str {
        &self.id
    }
    fn observation_space(&self) -> Space {
        Space::Box { shape: vec![VIEW, VIEW, 3], low: 0.0, high: 255.0, dtype: Dtype::U8 }
    }
    fn action_space(&self) -> Space {
        Space::Discrete { n: 7 }
    }
    fn max_episode_steps(&self) -> usize {
        self.max_steps
    }
    fn reset(&mut self, seed: Option<u64>) -> (Observation, Info) {
        match (seed, &self.rng) {
            (Some(s), _) => self.rng = Some(Pcg64::from_seed(s)),
            (None, None) => self.rng = Some(Pcg64::from_seed(crate::entropy_seed())),
            (None, Some(_)) => {}
        }
        self.max_steps = self.config.max_steps();
        self.gen_grid();
        self.step_count = 0;
        (self.gen_obs(), self.info(false))
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvError> {
        match action {
            Action::Discrete(a) if *a < 7 => Ok(self.step_action(MiniGridAction::ALL[*a])),
            _ => Err(EnvError::InvalidAction {
                env: self.id.clone(),
                action: action.to_string(),
                space: self.action_space().to_string(),
            }),
        }
    }
    fn unwrapped(&self) -> &dyn Any {
        self
    }
}

/// MiniGrid's text rendering (`str(env)`): two characters a cell, rows joined by newlines.
pub fn pprint(env: &MiniGrid) -> String {
    let g = env.grid();
    let mut out = String::with_capacity(g.height * (2 * g.width + 1));
    for y in 0..g.height {
        for x in 0..g.width {
            if (x as i32, y as i32) == env.agent_pos() {
                let c = ['>', 'V', '<', '^'][env.agent_dir() as usize];
                out.push(c);
                out.push(c);
                continue;
            }
            match g.get(x, y) {
                Cell::Empty => out.push_str("  "),
                Cell::Door { state: DoorState::Open, .. } => out.push_str("__"),
                Cell::Door { color, state: DoorState::Locked } => {
                    out.push('L');
                    out.push(color.letter());
                }
                Cell::Door { color, state: DoorState::Closed } => {
                    out.push('D');
                    out.push(color.letter());
                }
                Cell::Wall => out.push_str("WG"),
                Cell::Floor => out.push_str("FB"),
                Cell::Goal => out.push_str("GG"),
                Cell::Lava => out.push_str("VR"),
            }
        }
        if y + 1 < g.height {
            out.push('\n');
        }
    }
    out
}

/// The reward on reaching the goal, in minigrid's operation order (`MiniGridEnv._reward`):
/// `1 - 0.9 * (step_count / max_steps)`. Written as `1 - 0.9 * step_count / max_steps` it
/// differs in the last bit for some step counts (8 of 40: 0.82 vs 0.8200000000000001), and the
/// recordings compare exactly.
pub fn goal_reward(step_count: usize, max_steps: usize) -> f64 {
    1.0 - 0.9 * (step_count as f64 / max_steps as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry;

    #[test]
    fn the_goal_reward_follows_minigrids_operation_order() {
        // Step counts where the two orders differ in the last bit; ours is minigrid's.
        let mut differing = 0;
        for max_steps in [40, 80, 100, 120] {
            for k in 1..=max_steps {
                let other = 1.0 - 0.9 * k as f64 / max_steps as f64;
                let ours = goal_reward(k, max_steps);
                assert_eq!(ours, 1.0 - 0.9 * (k as f64 / max_steps as f64));
                differing += (ours != other) as usize;
            }
        }
        assert!(differing > 0, "the orders never differ: the test would not catch a change");
        // Python: 1 - 0.9 * (8 / 40) == 0.82, while 1 - 0.9 * 8 / 40 == 0.8200000000000001.
        assert_eq!(goal_reward(8, 40), 0.82);
        assert_eq!(goal_reward(16, 40), 0.6399999999999999);
    }

    #[test]
    fn same_seed_same_episode() {
        for id in registry::SPECS.iter().filter(|s| !s.is_metadrive()).map(|s| s.id) {
            let mut a = registry::make(id).unwrap();
            let mut b = registry::make(id).unwrap();
            assert_eq!(a.reset(Some(11)), b.reset(Some(11)), "{id}: reset differs for the same seed");
            for t in 0..50 {
                let act = Action::Discrete([0, 1, 2, 5][(crate::rng::splitmix64(t) % 4) as usize]);
                assert_eq!(a.step(&act).unwrap(), b.step(&act).unwrap(), "{id}: step {t} differs");
            }
        }
    }

    #[test]
    fn reset_without_seed_continues_the_stream() {
        let mut a = registry::make("MiniGrid-FourRooms-v0").unwrap();
        let mut b = registry::make("MiniGrid-FourRooms-v0").unwrap();
        a.reset(Some(3));
        b.reset(Some(3));
        let (oa, _) = a.reset(None);
        let (ob, _) = b.reset(None);
        assert_eq!(oa, ob);
    }

    /// Recorded from the Python package (minigrid 3.2.0, numpy 2.4.6): `reset(seed=s)` then
    /// `reset()` three times, agent position, direction (and goal for MultiRoom) after each.
    #[test]
    fn unseeded_resets_continue_the_stream_like_python() {
        let mut mr = registry::make("MiniGrid-MultiRoom-N6-S6-v0").unwrap();
        let expected = [((18, 3), 0, (15, 19)), ((19, 10), 2, (5, 4)), ((11, 4), 1, (12, 10)), ((13, 12), 2, (22, 14))];
        for (i, want) in expected.iter().enumerate() {
            mr.reset(if i == 0 { Some(5) } else { None });
            let g: &MiniGrid = mr.unwrapped().downcast_ref().unwrap();
            assert_eq!((g.agent_pos(), g.agent_dir(), g.goal_pos()), *want, "MultiRoom reset {i}");
        }
        let mut fr = registry::make("MiniGrid-FourRooms-v0").unwrap();
        let expected = [((17, 4), 1), ((17, 8), 1), ((5, 4), 0)];
        for (i, want) in expected.iter().enumerate() {
            fr.reset(if i == 0 { Some(123) } else { None });
            let g: &MiniGrid = fr.unwrapped().downcast_ref().unwrap();
            assert_eq!((g.agent_pos(), g.agent_dir()), *want, "FourRooms reset {i}");
        }
    }

    #[test]
    fn paper_actions_and_frame_stack() {
        use crate::registry::{make_with, ActionSet, MakeOptions};
        let mut plain = registry::make("MiniGrid-MultiRoom-N6-S6-v0").unwrap();
        let mut env = make_with("MiniGrid-MultiRoom-N6-S6-v0", &MakeOptions { actions: ActionSet::Paper, frame_stack: 3, ..MakeOptions::default() }).unwrap();
        assert_eq!(env.action_space(), Space::Discrete { n: 4 });
        assert_eq!(env.observation_space().flat_dim(), 7 * 7 * 9);
        let (first, _) = env.reset(Some(2));
        let (p0, _) = plain.reset(Some(2));
        let (Observation::Grid(s), Observation::Grid(p)) = (&first, &p0) else { panic!() };
        // After reset every frame is the first observation.
        for cell in 0..49 {
            for f in 0..3 {
                assert_eq!(s.image[cell * 9 + f * 3..cell * 9 + f * 3 + 3], p.image[cell * 3..cell * 3 + 3]);
            }
        }
        let mut history = vec![p.image.clone()];
        for t in 0..10u64 {
            let a = (crate::rng::splitmix64(t) % 4) as usize;
            let st = env.step(&Action::Discrete(a)).unwrap();
            let sp = plain.step(&Action::Discrete(PAPER_ACTIONS[a])).unwrap();
            assert_eq!(st.reward, sp.reward);
            let (Observation::Grid(s), Observation::Grid(p)) = (&st.obs, &sp.obs) else { panic!() };
            history.push(p.image.clone());
            // Frames oldest first; the newest is the plain observation.
            let n = history.len();
            for cell in 0..49 {
                assert_eq!(s.image[cell * 9 + 6..cell * 9 + 9], p.image[cell * 3..cell * 3 + 3]);
                if n >= 3 {
                    assert_eq!(s.image[cell * 9..cell * 9 + 3], history[n - 3][cell * 3..cell * 3 + 3]);
                }
            }
        }
        assert!(env.step(&Action::Discrete(4)).is_err());
        assert!(make_with("MiniGrid-FourRooms-v0", &MakeOptions { actions: ActionSet::Full, frame_stack: 0, ..MakeOptions::default() }).is_err());
    }

    #[test]
    fn out_of_range_action_is_an_error() {
        let mut env = registry::make("MiniGrid-FourRooms-v0").unwrap();
        env.reset(Some(0));
        let err = env.step(&Action::Discrete(7)).unwrap_err().to_string();
        assert!(err.contains("Discrete(7)"), "{err}");
        assert!(env.step(&Action::Continuous(vec![0.0])).is_err());
    }

    #[test]
    fn observations_lie_in_their_space() {
        for id in registry::SPECS.iter().filter(|s| !s.is_metadrive()).map(|s| s.id) {
            let mut env = registry::make(id).unwrap();
            let (obs, _) = env.reset(Some(5));
            let Observation::Grid(g) = obs else { panic!() };
            assert_eq!(g.image.len(), env.observation_space().flat_dim());
        }
    }
}
