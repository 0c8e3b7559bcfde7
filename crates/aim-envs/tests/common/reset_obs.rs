//! The reset observation against a recording of the real simulator, shared by the recording
//! tests: the 19 state entries within 1e-4, the 240 lidar rays within 0.01 (0.5 m).

/// Tolerance of a state entry at reset.
pub const RESET_STATE_TOL: f64 = 1e-4;
/// Tolerance of a lidar ray at reset (0.5 m).
pub const RESET_LIDAR_TOL: f64 = 0.01;

/// Compares `obs` with the recorded `want` entry by entry, pushing each disagreement (labelled
/// `label`) onto `bad`; returns the largest state and lidar differences and the rays off.
pub fn compare_reset(obs: &[f32], want: &[f64], label: &str, bad: &mut Vec<String>) -> (f64, f64, usize) {
    let (mut worst_state, mut worst_lidar, mut rays_off) = (0.0f64, 0.0f64, 0);
    for i in 0..259 {
        let d = (obs[i] as f64 - want[i]).abs();
        if i < 19 {
            worst_state = worst_state.max(d);
            if d > RESET_STATE_TOL {
                bad.push(format!("{label} reset entry {i}: ours {} recorded {}", obs[i], want[i]));
            }
        } else {
            worst_lidar = worst_lidar.max(d);
            if d > RESET_LIDAR_TOL {
                rays_off += 1;
                bad.push(format!("{label} reset ray {}: ours {} recorded {}", i - 19, obs[i], want[i]));
            }
        }
    }
    (worst_state, worst_lidar, rays_off)
}
