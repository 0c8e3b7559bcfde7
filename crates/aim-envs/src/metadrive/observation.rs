//! The observation layouts of the driving environment: MetaDrive's `LidarStateObservation`.
//!
//! The environment observes 259 floats: `[0..19)` state and navigation (lateral distances,
//! heading, speed, steering, last action, yaw change, lateral offset, the two checkpoints; see
//! [`super::env`]), then `[19..259)` the 240 lidar values. The 275-float layout (`num_others = 4`,
//! no side or lane-line detectors, no noise: the observer of MetaDrive's own PPO expert) has 16
//! floats inserted after index 18, before the 240 lidar values: `[0..19)` state and navigation, `[19..35)` the four nearest
//! other vehicles, `[35..275)` lidar. See [`expert_observation`] and [`OtherVehicle`].

/// Length of the environment's observation (19 state/navigation floats + 240 lidar).
pub const ENV_OBS_DIM: usize = 259;
/// Length of the expert's observation ([`ENV_OBS_DIM`] + [`NUM_OTHERS`] * 4).
pub const EXPERT_OBS_DIM: usize = 275;
/// Number of leading state and navigation floats shared by both layouts.
pub const STATE_DIM: usize = 19;
/// Number of other vehicles in the expert's observation.
pub const NUM_OTHERS: usize = 4;
/// Perception radius of the expert's lidar, metres; also the scale of relative positions.
pub const PERCEIVE_DISTANCE_M: f64 = 50.0;
/// The ego's maximum speed, km/h; the scale of relative velocities.
pub const MAX_SPEED_KMH: f64 = 80.0;

/// Another vehicle as the expert sees it: position and velocity relative to the ego, in the ego's
/// frame (x forward along the ego's heading, y to its left).
///
/// Upstream (`Lidar.get_surrounding_vehicles_info`) takes position = the other's centre minus the
/// ego's centre, and velocity = the other's body velocity minus the ego's, both in km/h for the
/// velocity, rotated into the ego frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OtherVehicle {
    /// Longitudinal offset of the other's centre, metres (positive ahead).
    pub forward_m: f64,
    /// Lateral offset of the other's centre, metres (positive to the ego's left).
    pub left_m: f64,
    /// Longitudinal relative velocity, km/h (positive: moving forward faster than the ego).
    pub dv_forward_kmh: f64,
    /// Lateral relative velocity, km/h (positive: moving to the ego's left relative to it).
    pub dv_left_kmh: f64,
}

impl OtherVehicle {
    /// From world-frame states: positions in metres, headings in radians anticlockwise from +x,
    /// velocities in m/s (the body's linear velocity, not heading times speed).
    pub fn from_world(
        ego_position: [f64; 2],
        ego_heading: f64,
        ego_velocity_ms: [f64; 2],
        other_position: [f64; 2],
        other_velocity_ms: [f64; 2],
    ) -> Self {
        let (s, c) = ego_heading.sin_cos();
        let to_ego = |v: [f64; 2]| (c * v[0] + s * v[1], -s * v[0] + c * v[1]);
        let (forward_m, left_m) = to_ego([other_position[0] - ego_position[0], other_position[1] - ego_position[1]]);
        let kmh = 3.6;
        let (dv_forward_kmh, dv_left_kmh) = to_ego([
            (other_velocity_ms[0] - ego_velocity_ms[0]) * kmh,
            (other_velocity_ms[1] - ego_velocity_ms[1]) * kmh,
        ]);
        Self { forward_m, left_m, dv_forward_kmh, dv_left_kmh }
    }

    /// Distance between the two centres, metres (the sort key upstream).
    pub fn distance_m(&self) -> f64 {
        self.forward_m.hypot(self.left_m)
    }

    /// The 4 observation floats: `(dx/50+1)/2, (dy/50+1)/2, (dvx/80+1)/2, (dvy/80+1)/2`, each
    /// clipped to `[0, 1]` (a centre may lie beyond 50 m while the body is detected).
    pub fn encode(&self) -> [f32; 4] {
        let e = |v: f64, scale: f64| ((v / scale + 1.0) / 2.0).clamp(0.0, 1.0) as f32;
        [
            e(self.forward_m, PERCEIVE_DISTANCE_M),
            e(self.left_m, PERCEIVE_DISTANCE_M),
            e(self.dv_forward_kmh, MAX_SPEED_KMH),
            e(self.dv_left_kmh, MAX_SPEED_KMH),
        ]
    }
}

/// Whether the expert's observer lists a vehicle among its "detected" others.
///
/// Upstream the candidates are not the vehicles hit by lidar rays but every object whose collision
/// shape touches a broad-phase cylinder of radius 50 m around the ego's centre
/// (`Lidar.get_surrounding_objects`); of those, vehicles count (traffic, parked or moving, and
/// broken-down cars). So a vehicle is detected when its footprint (a `length` x `width` rectangle
/// centred at `centre`, `heading` radians, metres) comes within 50 m of the ego's centre, even when
/// occluded or missed by every ray. Bullet's collision margin (a few centimetres) is ignored.
pub fn within_detection_range(ego_position: [f64; 2], centre: [f64; 2], heading: f64, length: f64, width: f64) -> bool {
    let (s, c) = heading.sin_cos();
    let d = [ego_position[0] - centre[0], ego_position[1] - centre[1]];
    let along = (c * d[0] + s * d[1]).abs() - length / 2.0;
    let across = (-s * d[0] + c * d[1]).abs() - width / 2.0;
    along.max(0.0).hypot(across.max(0.0)) < PERCEIVE_DISTANCE_M
}

/// The expert's 275-float observation from the environment's 259 floats and the other vehicles
/// detected (see [`within_detection_range`]): the nearest [`NUM_OTHERS`] by centre distance, in
/// that order, are encoded ([`OtherVehicle::encode`]) after index 18; missing ones are zeros.
/// The result is not yet corrected: the PPO expert (`PpoExpert::mean_and_log_std` and friends)
/// flips entries 10 and 15 itself.
///
/// # Panics
/// If `obs259.len() != 259`.
pub fn expert_observation(obs259: &[f32], others: &[OtherVehicle]) -> [f32; EXPERT_OBS_DIM] {
    assert_eq!(obs259.len(), ENV_OBS_DIM, "the environment's observation has {ENV_OBS_DIM} floats");
    let mut out = [0f32; EXPERT_OBS_DIM];
    out[..STATE_DIM].copy_from_slice(&obs259[..STATE_DIM]);
    out[STATE_DIM + 4 * NUM_OTHERS..].copy_from_slice(&obs259[STATE_DIM..]);
    let mut nearest: Vec<&OtherVehicle> = others.iter().collect();
    nearest.sort_by(|a, b| a.distance_m().total_cmp(&b.distance_m()));
    for (k, v) in nearest.iter().take(NUM_OTHERS).enumerate() {
        let at = STATE_DIM + 4 * k;
        out[at..at + 4].copy_from_slice(&v.encode());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn other_vehicle_frame_and_encoding() {
        // Ego heading +90 deg (facing +y) at the origin, moving at 10 m/s along +y.
        let h = std::f64::consts::FRAC_PI_2;
        // A parked car 20 m ahead and 5 m to the left (world (-5, 20)).
        let v = OtherVehicle::from_world([0.0, 0.0], h, [0.0, 10.0], [-5.0, 20.0], [0.0, 0.0]);
        assert!((v.forward_m - 20.0).abs() < 1e-12 && (v.left_m - 5.0).abs() < 1e-12);
        assert!((v.dv_forward_kmh + 36.0).abs() < 1e-12 && v.dv_left_kmh.abs() < 1e-12);
        let enc = v.encode();
        let want = [0.7f32, 0.55, ((-36.0f64 / 80.0 + 1.0) / 2.0) as f32, 0.5];
        for k in 0..4 {
            assert!((enc[k] - want[k]).abs() < 1e-6, "{enc:?} vs {want:?}");
        }
        // Beyond the scale the floats are clipped.
        let far = OtherVehicle { forward_m: 52.0, left_m: -60.0, dv_forward_kmh: 200.0, dv_left_kmh: -200.0 };
        assert_eq!(far.encode(), [1.0, 0.0, 1.0, 0.0]);
    }

    #[test]
    fn expert_observation_layout_and_order() {
        let obs: Vec<f32> = (0..ENV_OBS_DIM).map(|i| i as f32 / 1000.0).collect();
        let v = |d: f64| OtherVehicle { forward_m: d, left_m: 0.0, dv_forward_kmh: 0.0, dv_left_kmh: 0.0 };
        let others = [v(30.0), v(-10.0), v(40.0), v(20.0), v(5.0)];
        let x = expert_observation(&obs, &others);
        assert_eq!(&x[..19], &obs[..19]);
        assert_eq!(&x[35..], &obs[19..]);
        // Nearest four by distance: 5, -10, 20, 30 (40 dropped).
        let firsts: Vec<f32> = (0..4).map(|k| x[19 + 4 * k]).collect();
        let want: Vec<f32> = [5.0, -10.0, 20.0, 30.0].iter().map(|d| v(*d).encode()[0]).collect();
        assert_eq!(firsts, want);
        // Missing vehicles are zeros.
        let x = expert_observation(&obs, &others[..1]);
        assert_eq!(x[19], v(30.0).encode()[0]);
        assert!(x[23..35].iter().all(|&f| f == 0.0));
    }

    #[test]
    fn detection_range_uses_the_footprint() {
        // A 5 m long car along +x whose centre is 52 m ahead: its rear is at 49.5 m.
        assert!(within_detection_range([0.0, 0.0], [52.0, 0.0], 0.0, 5.0, 2.0));
        // The same car turned across the road: its nearest face is at 51 m.
        assert!(!within_detection_range([0.0, 0.0], [52.0, 0.0], std::f64::consts::FRAC_PI_2, 5.0, 2.0));
        assert!(within_detection_range([0.0, 0.0], [0.0, 0.0], 0.3, 5.0, 2.0));
    }
}
