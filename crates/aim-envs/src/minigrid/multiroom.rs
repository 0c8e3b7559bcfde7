//! MultiRoom generation, as `minigrid/envs/multiroom.py` (`_gen_grid`, `_placeRoom`).

use super::{Cell, Color, DoorState, Grid};
use crate::rng::Pcg64;

/// A room of the chain: walls on its border, `entry_door` on one of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Room {
    pub top: (i32, i32),
    pub size: (i32, i32),
    pub entry_door: (i32, i32),
    /// The next room's entry door (None for the last room).
    pub exit_door: Option<(i32, i32)>,
}

/// Draws room chains until one of `num_rooms` rooms exists (`numRooms` itself drawn from
/// `min_rooms..=max_rooms`). The draws happen in exactly the Python order.
pub(super) fn place_rooms(
    rng: &mut Pcg64,
    width: usize,
    height: usize,
    min_rooms: usize,
    max_rooms: usize,
    max_room_size: usize,
) -> Vec<Room> {
    let num_rooms = rng.integers(min_rooms as i64, max_rooms as i64 + 1) as usize;
    let mut rooms: Vec<Room> = Vec::new();
    while rooms.len() < num_rooms {
        let mut cur = Vec::new();
        let entry = (rng.integers(0, width as i64 - 2) as i32, rng.integers(0, width as i64 - 2) as i32);
        let mut placer = Placer { rng, width: width as i32, height: height as i32, min_size: 4, max_size: max_room_size as i32 };
        placer.place_room(num_rooms, &mut cur, 2, entry);
        if cur.len() > rooms.len() {
            rooms = cur;
        }
    }
    for i in 1..rooms.len() {
        rooms[i - 1].exit_door = Some(rooms[i].entry_door);
    }
    rooms
}

struct Placer<'a> {
    rng: &'a mut Pcg64,
    width: i32,
    height: i32,
    min_size: i32,
    max_size: i32,
}

impl Placer<'_> {
    fn ri(&mut self, lo: i32, hi: i32) -> i32 {
        self.rng.integers(lo as i64, hi as i64) as i32
    }

    /// `_placeRoom`. Rooms appended by a subtree that later fails stay in the list, and a room
    /// whose children all fail still counts as placed: both as in the Python source.
    fn place_room(&mut self, num_left: usize, rooms: &mut Vec<Room>, entry_wall: u8, entry: (i32, i32)) -> bool {
        let size_x = self.ri(self.min_size, self.max_size + 1);
        let size_y = self.ri(self.min_size, self.max_size + 1);
        let (ex, ey) = entry;
        let (top_x, top_y) = if rooms.is_empty() {
            entry
        } else {
            match entry_wall {
                0 => (ex - size_x + 1, self.ri(ey - size_y + 2, ey)),
                1 => (self.ri(ex - size_x + 2, ex), ey - size_y + 1),
                2 => (ex, self.ri(ey - size_y + 2, ey)),
                _ => (self.ri(ex - size_x + 2, ex), ey),
            }
        };
        if top_x < 0 || top_y < 0 {
            return false;
        }
        // `>=` on the height is asymmetric in the source, and kept.
        if top_x + size_x > self.width || top_y + size_y >= self.height {
            return false;
        }
        let others = &rooms[..rooms.len().saturating_sub(1)];
        for r in others {
            let non_overlap = top_x + size_x < r.top.0
                || r.top.0 + r.size.0 <= top_x
                || top_y + size_y < r.top.1
                || r.top.1 + r.size.1 <= top_y;
            if !non_overlap {
                return false;
            }
        }
        rooms.push(Room { top: (top_x, top_y), size: (size_x, size_y), entry_door: entry, exit_door: None });
        if num_left == 1 {
            return true;
        }
        for _ in 0..8 {
            let walls: Vec<u8> = (0..4).filter(|&w| w != entry_wall).collect();
            let exit_wall = walls[self.ri(0, walls.len() as i32) as usize];
            let next_entry_wall = (exit_wall + 2) % 4;
            let exit = match exit_wall {
                0 => (top_x + size_x - 1, top_y + self.ri(1, size_y - 1)),
                1 => (top_x + self.ri(1, size_x - 1), top_y + size_y - 1),
                2 => (top_x, top_y + self.ri(1, size_y - 1)),
                _ => (top_x + self.ri(1, size_x - 1), top_y),
            };
            if self.place_room(num_left - 1, rooms, next_entry_wall, exit) {
                break;
            }
        }
        true
    }
}

/// Draws the walls of each room and, from the second on, its entry door in a colour other than
/// the previous door's.
pub(super) fn draw_rooms(rng: &mut Pcg64, grid: &mut Grid, rooms: &[Room]) {
    let mut prev_color: Option<Color> = None;
    for (idx, room) in rooms.iter().enumerate() {
        let (tx, ty) = (room.top.0 as usize, room.top.1 as usize);
        let (sx, sy) = (room.size.0 as usize, room.size.1 as usize);
        for i in 0..sx {
            grid.set(tx + i, ty, Cell::Wall);
            grid.set(tx + i, ty + sy - 1, Cell::Wall);
        }
        for j in 0..sy {
            grid.set(tx, ty + j, Cell::Wall);
            grid.set(tx + sx - 1, ty + j, Cell::Wall);
        }
        if idx > 0 {
            let colors: Vec<Color> = Color::SORTED_BY_NAME.iter().copied().filter(|&c| Some(c) != prev_color).collect();
            let color = colors[rng.integers(0, colors.len() as i64) as usize];
            let (dx, dy) = room.entry_door;
            grid.set(dx as usize, dy as usize, Cell::Door { color, state: DoorState::Closed });
            prev_color = Some(color);
        }
    }
}
