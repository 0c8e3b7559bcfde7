//! FourRooms generation, as `minigrid/envs/fourrooms.py`.

use super::{Cell, Grid};
use crate::rng::Pcg64;

/// Outer walls, then the four inner walls with one gap each, in the Python order.
pub(super) fn draw_walls(rng: &mut Pcg64, grid: &mut Grid) {
    let (w, h) = (grid.width, grid.height);
    grid.horz_wall(0, 0, w);
    grid.horz_wall(0, h - 1, w);
    grid.vert_wall(0, 0, h);
    grid.vert_wall(w - 1, 0, h);
    let (room_w, room_h) = (w / 2, h / 2);
    for j in 0..2 {
        for i in 0..2 {
            let (x_l, y_t) = (i * room_w, j * room_h);
            let (x_r, y_b) = (x_l + room_w, y_t + room_h);
            if i + 1 < 2 {
                grid.vert_wall(x_r, y_t, room_h);
                let y = rng.integers(y_t as i64 + 1, y_b as i64) as usize;
                grid.set(x_r, y, Cell::Empty);
            }
            if j + 1 < 2 {
                grid.horz_wall(x_l, y_b, room_w);
                let x = rng.integers(x_l as i64 + 1, x_r as i64) as usize;
                grid.set(x, y_b, Cell::Empty);
            }
        }
    }
}
