//! Top-down pictures of a MiniGrid layout, drawn like the Python package's `render()`:
//! walls grey, doors in their colours (closed: filled with a handle; open: an outline), the goal
//! green, the agent a red triangle pointing where it faces, and the cells it sees lightened.

use super::{Cell, DoorState, MiniGrid};

pub use crate::image::RgbImage;

/// Draws the grid with `tile` pixels a cell (MiniGrid uses 32).
pub fn render(env: &MiniGrid, tile: usize) -> RgbImage {
    let g = env.grid();
    let mut img = RgbImage::new(g.width * tile, g.height * tile);
    let visible: std::collections::HashSet<(i32, i32)> = env.visible_cells().into_iter().collect();
    let line = (tile / 32).max(1);
    for y in 0..g.height {
        for x in 0..g.width {
            let (px, py) = (x * tile, y * tile);
            // Grid lines on the top and left of every tile.
            img.fill(px, py, px + tile, py + line, [100, 100, 100]);
            img.fill(px, py, px + line, py + tile, [100, 100, 100]);
            let t = |f: f64| (f * tile as f64).round() as usize;
            match g.get(x, y) {
                Cell::Empty => {}
                Cell::Wall => img.fill(px, py, px + tile, py + tile, [100, 100, 100]),
                Cell::Goal => img.fill(px, py, px + tile, py + tile, [0, 255, 0]),
                Cell::Floor => img.fill(px + line, py + line, px + tile, py + tile, [0, 0, 128]),
                Cell::Lava => img.fill(px, py, px + tile, py + tile, [255, 128, 0]),
                Cell::Door { color, state } => {
                    let c = color.rgb();
                    match state {
                        DoorState::Open => {
                            // An outline along the tile's edge, like an open door seen from above.
                            img.fill(px + t(0.88), py, px + tile, py + tile, c);
                            img.fill(px + t(0.92), py + t(0.04), px + t(0.96), py + t(0.96), [0, 0, 0]);
                        }
                        DoorState::Closed | DoorState::Locked => {
                            // MiniGrid draws a black inside; a dark shade of the colour keeps
                            // grey doors visible against grey walls.
                            let dark = c.map(|v| (v as f64 * 0.45) as u8);
                            img.fill(px, py, px + tile, py + tile, c);
                            img.fill(px + t(0.04), py + t(0.04), px + t(0.96), py + t(0.96), [0, 0, 0]);
                            img.fill(px + t(0.08), py + t(0.08), px + t(0.92), py + t(0.92), c);
                            img.fill(px + t(0.12), py + t(0.12), px + t(0.88), py + t(0.88), dark);
                            if state == DoorState::Closed {
                                // The handle.
                                img.fill(px + t(0.70), py + t(0.45), px + t(0.82), py + t(0.55), c);
                            } else {
                                img.fill(px + t(0.52), py + t(0.45), px + t(0.88), py + t(0.55), c);
                            }
                        }
                    }
                }
            }
        }
    }
    // The agent: a triangle pointing in its direction.
    let (ax, ay) = env.agent_pos();
    if ax >= 0 && ay >= 0 {
        let (cx, cy) = ((ax as f64 + 0.5) * tile as f64, (ay as f64 + 0.5) * tile as f64);
        let angle = env.agent_dir() as f64 * std::f64::consts::FRAC_PI_2;
        let rot = |x: f64, y: f64| {
            let (s, c) = angle.sin_cos();
            (cx + (x * c - y * s) * tile as f64, cy + (x * s + y * c) * tile as f64)
        };
        let tri = [rot(0.37, 0.0), rot(-0.37, -0.31), rot(-0.37, 0.31)];
        let (x0, y0) = (ax as usize * tile, ay as usize * tile);
        for py in y0..y0 + tile {
            for px in x0..x0 + tile {
                if in_triangle((px as f64 + 0.5, py as f64 + 0.5), tri) {
                    let o = (py * img.width + px) * 3;
                    img.data[o..o + 3].copy_from_slice(&[255, 0, 0]);
                }
            }
        }
    }
    // Lighten what the agent sees (MiniGrid blends 30% white).
    for &(x, y) in &visible {
        if x < 0 || y < 0 || x as usize >= g.width || y as usize >= g.height {
            continue;
        }
        for py in y as usize * tile..(y as usize + 1) * tile {
            for px in x as usize * tile..(x as usize + 1) * tile {
                let o = (py * img.width + px) * 3;
                for c in &mut img.data[o..o + 3] {
                    *c = (*c as f64 + 0.3 * (255.0 - *c as f64)) as u8;
                }
            }
        }
    }
    img
}

fn in_triangle(p: (f64, f64), t: [(f64, f64); 3]) -> bool {
    let sign = |a: (f64, f64), b: (f64, f64), c: (f64, f64)| (a.0 - c.0) * (b.1 - c.1) - (b.0 - c.0) * (a.1 - c.1);
    let d1 = sign(p, t[0], t[1]);
    let d2 = sign(p, t[1], t[2]);
    let d3 = sign(p, t[2], t[0]);
    let neg = d1 < 0.0 || d2 < 0.0 || d3 < 0.0;
    let pos = d1 > 0.0 || d2 > 0.0 || d3 > 0.0;
    !(neg && pos)
}

/// A terminal picture: MiniGrid's text rendering, with the agent's view marked by `.` on empty
/// cells it sees.
pub fn ascii(env: &MiniGrid) -> String {
    let text = super::pprint(env);
    let visible: std::collections::HashSet<(i32, i32)> = env.visible_cells().into_iter().collect();
    let mut out = String::new();
    for (y, row) in text.lines().enumerate() {
        let chars: Vec<char> = row.chars().collect();
        for (x, pair) in chars.chunks(2).enumerate() {
            if pair == [' ', ' '] && visible.contains(&(x as i32, y as i32)) {
                out.push_str(" .");
            } else {
                out.extend(pair);
            }
        }
        out.push('\n');
    }
    out
}
