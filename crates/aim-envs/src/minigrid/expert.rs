//! An optimal MiniGrid expert: breadth-first search over (position, direction, open doors).
//!
//! It reads the full state of the environment (it stands in for a human who sees everything) and
//! re-plans from whatever state it is asked about, so it can answer "what would the expert do
//! here" at every step, whether or not it is in control. The search uses the AIM paper's four
//! actions and expands them in the order forward, left, right, toggle from a FIFO queue (the
//! order of the expert that recorded the fixtures: it chooses their actions exactly),
//! and ends at the first forward onto the goal: the answer is the first action of a shortest
//! plan, the same answer every time for the same state.

use std::collections::HashMap;
use std::collections::VecDeque;

use super::{Cell, DoorState, MiniGrid, MiniGridAction, DIR_TO_VEC};

/// The expansion order of the search (it decides between equally short plans).
pub const EXPERT_ACTIONS: [MiniGridAction; 4] =
    [MiniGridAction::Forward, MiniGridAction::Left, MiniGridAction::Right, MiniGridAction::Toggle];

/// Door bits above which visited states are kept in a hash map instead of a dense table.
const DENSE_DOOR_LIMIT: usize = 10;

/// The expert's answer: the first action of a shortest plan and the plan's length in steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Plan {
    pub action: MiniGridAction,
    pub length: usize,
}

/// Breadth-first-search expert; keeps its scratch table between calls.
#[derive(Debug, Default, Clone)]
pub struct BfsExpert {
    /// Dense table: for each state, 0 when unvisited, else 1 + index of the first action.
    dense: Vec<u8>,
    sparse: HashMap<u64, u8>,
}

/// The visited table of one search: dense for few doors, a hash map otherwise.
struct Visited<'a> {
    dense: Option<&'a mut Vec<u8>>,
    sparse: &'a mut HashMap<u64, u8>,
}

impl Visited<'_> {
    /// Marks `k` with `v` unless it was visited; returns whether it was new.
    fn mark(&mut self, k: u64, v: u8) -> bool {
        match &mut self.dense {
            Some(d) => {
                let slot = &mut d[k as usize];
                let new = *slot == 0;
                if new {
                    *slot = v;
                }
                new
            }
            None => {
                if self.sparse.contains_key(&k) {
                    false
                } else {
                    self.sparse.insert(k, v);
                    true
                }
            }
        }
    }

    fn get(&self, k: u64) -> u8 {
        match &self.dense {
            Some(d) => d[k as usize],
            None => self.sparse[&k],
        }
    }
}

impl BfsExpert {
    pub fn new() -> Self {
        Self::default()
    }

    /// A shortest plan from the environment's current state, or None when the goal cannot be
    /// reached (never the case in generated MultiRoom or FourRooms layouts).
    pub fn plan(&mut self, env: &MiniGrid) -> Option<Plan> {
        let grid = env.grid();
        let (w, h) = (grid.width as i32, grid.height as i32);
        // Door index by cell; the initial open-door mask.
        let mut door_index = vec![u8::MAX; (w * h) as usize];
        let mut n_doors = 0usize;
        let mut mask0: u32 = 0;
        for y in 0..h {
            for x in 0..w {
                if let Cell::Door { state, .. } = grid.get(x as usize, y as usize) {
                    if n_doors >= 31 {
                        return None; // more doors than any generated layout; not supported
                    }
                    door_index[(y * w + x) as usize] = n_doors as u8;
                    if state == DoorState::Open {
                        mask0 |= 1 << n_doors;
                    }
                    n_doors += 1;
                }
            }
        }
        let cells = (w * h) as u64;
        let key = |x: i32, y: i32, dir: u8, mask: u32| -> u64 {
            ((mask as u64 * cells + (y * w + x) as u64) << 2) | dir as u64
        };
        let decode = |k: u64| -> (i32, i32, u8, u32) {
            let dir = (k & 3) as u8;
            let rest = k >> 2;
            let pos = (rest % cells) as i32;
            ((pos % w), (pos / w), dir, (rest / cells) as u32)
        };
        let dense = n_doors <= DENSE_DOOR_LIMIT;
        self.sparse.clear();
        if dense {
            let n = (cells as usize * 4) << n_doors;
            self.dense.clear();
            self.dense.resize(n, 0);
        }
        let mut visited = Visited { dense: dense.then_some(&mut self.dense), sparse: &mut self.sparse };
        let mut queue: VecDeque<(u64, u16)> = VecDeque::new();
        let (ax, ay) = env.agent_pos();
        let start = key(ax, ay, env.agent_dir(), mask0);
        visited.mark(start, u8::MAX);
        queue.push_back((start, 0));
        while let Some((k, depth)) = queue.pop_front() {
            let (x, y, dir, mask) = decode(k);
            // The first action of the plan that reached this state (None at the start).
            let first_action = (k != start).then(|| visited.get(k) - 1);
            for (ai, &action) in EXPERT_ACTIONS.iter().enumerate() {
                let fa = first_action.unwrap_or(ai as u8);
                let next = match action {
                    MiniGridAction::Left => key(x, y, (dir + 3) % 4, mask),
                    MiniGridAction::Right => key(x, y, (dir + 1) % 4, mask),
                    MiniGridAction::Forward => {
                        let (dx, dy) = DIR_TO_VEC[dir as usize];
                        let (nx, ny) = (x + dx, y + dy);
                        let cell = grid.get_or_wall(nx, ny);
                        let passable = match cell {
                            Cell::Door { state: DoorState::Locked, .. } => false,
                            Cell::Door { .. } => mask & (1 << door_index[(ny * w + nx) as usize]) != 0,
                            Cell::Lava => false,
                            c => c.can_overlap(),
                        };
                        if !passable {
                            continue;
                        }
                        if cell == Cell::Goal {
                            return Some(Plan { action: EXPERT_ACTIONS[fa as usize], length: depth as usize + 1 });
                        }
                        key(nx, ny, dir, mask)
                    }
                    _ => {
                        let (dx, dy) = DIR_TO_VEC[dir as usize];
                        let (nx, ny) = (x + dx, y + dy);
                        match grid.get_or_wall(nx, ny) {
                            Cell::Door { state: DoorState::Open | DoorState::Closed, .. } => {
                                key(x, y, dir, mask ^ (1 << door_index[(ny * w + nx) as usize]))
                            }
                            _ => continue,
                        }
                    }
                };
                if visited.mark(next, fa + 1) {
                    queue.push_back((next, depth + 1));
                }
            }
        }
        None
    }

    /// The expert's action from the environment's current state (None when the goal is
    /// unreachable).
    pub fn act(&mut self, env: &MiniGrid) -> Option<MiniGridAction> {
        self.plan(env).map(|p| p.action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Action, Env};

    #[test]
    fn expert_solves_and_plan_length_is_exact() {
        let mut env = crate::minigrid::MiniGrid::new("m", crate::minigrid::MiniGridConfig::MultiRoom { min_rooms: 6, max_rooms: 6, max_room_size: 6 }).unwrap();
        let mut expert = BfsExpert::new();
        for seed in 0..20 {
            env.reset(Some(seed));
            let planned = expert.plan(&env).unwrap().length;
            let mut steps = 0;
            loop {
                let a = expert.act(&env).unwrap();
                let s = env.step(&Action::Discrete(a as usize)).unwrap();
                steps += 1;
                // Re-planning after each step shortens the plan by exactly one.
                if s.terminated {
                    assert!(s.info.success);
                    break;
                }
                assert_eq!(expert.plan(&env).unwrap().length, planned - steps, "seed {seed}");
            }
            assert_eq!(steps, planned);
        }
    }
}
