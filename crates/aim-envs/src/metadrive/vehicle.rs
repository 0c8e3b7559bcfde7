//! Vehicle dynamics at 0.1 s per env step, calibrated to MetaDrive's Bullet behaviour.
//!
//! MetaDrive (`metadrive-simulator` 0.4.3) drives its cars with Bullet's raycast vehicle
//! (`btRaycastVehicle`), stepped 5 times per env step at 0.02 s. This module keeps the parts of
//! that model which decide the planar motion and drops the rest (suspension rays, pitch and roll
//! as bodies, the collision world):
//!
//! - a rigid chassis in the plane: velocity `(u, w)` in the body frame (forward, left) and a yaw
//!   rate; mass and yaw inertia of the chassis box (`m (L^2 + W^2) / 12`, times a calibration
//!   factor, see [`YAW_INERTIA_FACTOR`]);
//! - four wheel contacts at the axles (front wheels turned by the steering angle) that each
//!   physics step apply a forward and a side impulse, as Bullet's `updateFriction` does:
//!   - side: `-0.2 * v_side * m_eff`, Bullet's `resolveSingleBilateral` (it removes 20% of the
//!     contact's sideways velocity per step: this is where the yaw-rate lag comes from, and at low
//!     lateral acceleration the car follows the kinematic bicycle);
//!   - forward: the engine impulse `F_e * throttle * dt`, or else a rolling-friction impulse that
//!     stops the contact but at most the brake value (2.0 while coasting, `|throttle| * F_b` when
//!     braking; a Bullet brake value is an impulse per physics step, so coasting decelerates
//!     `4 * 2.0 / 0.02 / m` = 0.36 m/s^2 and braking `200 * F_b * |a| / m`);
//!   - friction limit per wheel: when `(0.5 * forward)^2 + (side / 0.92)^2` exceeds
//!     `(N * dt * friction)^2` both impulses are scaled down to it (Bullet's skid handling, with
//!     its factor 0.5 on the forward impulse; the 0.92 is ours, see [`LATERAL_GRIP`]), `N`
//!     being the wheel's load;
//! - wheel loads with longitudinal and lateral load transfer driven by the accelerations through
//!   a 0.1 s lag (the suspension): this yields Bullet's braking curve (linear to about 8 m/s^2,
//!   then rising at about a third of the slope, higher on the first step of a hard brake) and the
//!   lateral saturation near 8 m/s^2, with speed shed by the scrubbing tyres in hard turns;
//! - the pose reported after a step lags the internal velocity by one physics step (position and
//!   heading advance with the velocity and yaw rate from the step before), which is what the
//!   recorded MetaDrive trajectories show (the first step from rest moves 6, not 10 or 15,
//!   `a dt^2`).
//!
//! Frame: world x forward, y left, heading in radians anticlockwise from +x; positive steering
//! turns left. Units: metres, seconds, kilograms, newtons, radians (km/h only where named).
//!
//! Measured against the recorded MetaDrive trajectories
//! (`fixtures/metadrive/ppo_expert_traj_seed1000-1009.jsonl`, the PPO expert's actions replayed
//! open loop from the reset state, integration test `tests/metadrive_vehicle.rs`), mean (max)
//! drift over the 10 seeds: after 10 steps 0.00 km/h, 0.01 deg, 0.001 m; after 50 steps
//! 0.00 km/h, 0.02 (0.06) deg, 0.02 (0.05) m; after 100 steps 0.20 (0.67) km/h, 0.44 (1.1) deg,
//! 0.17 (0.38) m; after 200 steps (9 seeds) 0.82 (2.1) km/h, 1.0 (2.2) deg, 1.3 (3.1) m.
//! Not modelled: Bullet's jitter of a car held by full brake at rest (it reads 0.3 to 0.7 km/h,
//! ours stands still), pitch and roll as motions, bumps from objects driven through.

use super::geometry::VehicleClass;

/// Duration of one physics step, in seconds (`physics_world_step_size`).
pub const PHYSICS_DT: f64 = 0.02;
/// Physics steps per env step (`decision_repeat`).
pub const SUBSTEPS: usize = 5;
/// Duration of one env step, in seconds.
pub const STEP_DT: f64 = PHYSICS_DT * SUBSTEPS as f64;
/// Gravity, in m/s^2.
pub const GRAVITY: f64 = 9.81;
/// Brake value (an impulse per physics step, per wheel, in N s) that MetaDrive sets on every wheel
/// while the throttle is not negative; it acts only when the engine force is zero.
pub const COAST_BRAKE: f64 = 2.0;
/// Fraction of a contact's sideways velocity that one physics step removes (Bullet's
/// `contactDamping` in `resolveSingleBilateral`).
pub const SIDE_CONTACT_DAMPING: f64 = 0.2;
/// Calibration factor on the chassis box's yaw inertia (fitted to the recorded yaw-rate response
/// after steering jumps; Bullet's box inertia alone responds about 20% too fast).
pub const YAW_INERTIA_FACTOR: f64 = 1.2;
/// Time constant of the load transfer (suspension lag), in seconds.
pub const LOAD_TRANSFER_TAU: f64 = 0.1;
/// Bullet's forward-impulse weight in the friction limit (`fwdFactor` in `updateFriction`).
const FORWARD_FRICTION_FACTOR: f64 = 0.5;
/// Share of the friction limit available sideways (calibrated: with the full limit the lateral
/// acceleration saturates at `friction * g`, 8.8 m/s^2 for the ego, above the 7 to 8.5 m/s^2
/// measured in MetaDrive; 0.92 puts it near 8.0). The recorded trajectories never reach the
/// limit, so they do not constrain this value.
pub const LATERAL_GRIP: f64 = 0.92;

/// The physical parameters of one vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleParams {
    /// Which MetaDrive class this is.
    pub class: VehicleClass,
    /// Length along the heading, in metres.
    pub length: f64,
    /// Width across the heading, in metres.
    pub width: f64,
    /// Mass, in kilograms.
    pub mass: f64,
    /// Distance from the centre (the reported position) forward to the front axle, in metres
    /// (upstream `FRONT_WHEELBASE`).
    pub front_axle: f64,
    /// Distance from the centre backward to the rear axle, in metres (upstream `REAR_WHEELBASE`).
    pub rear_axle: f64,
    /// Lateral distance from the centre line to each wheel, in metres
    /// (`LATERAL_TIRE_TO_CENTER`).
    pub half_track: f64,
    /// Front wheel angle at full steering, in radians (`max_steering`, 40 degrees for the ego).
    pub max_steer: f64,
    /// Engine force per wheel at full throttle, in newtons (`max_engine_force`).
    pub max_engine_force: f64,
    /// Brake value per wheel at full brake (`max_brake_force`), an impulse per physics step in N s.
    pub max_brake_force: f64,
    /// Speed above which the engine is cut, in km/h (`max_speed_km_h`).
    pub max_speed_kmh: f64,
    /// Tyre friction coefficient (`wheel_friction`).
    pub wheel_friction: f64,
    /// Height of the centre of mass above the wheel contacts, in metres, for the load transfer
    /// (fitted: 0.567 m reproduces the braking curve; Bullet's chassis sits 0.2 m, 0.3 m for XL,
    /// above the wheel axes, plus the suspension).
    pub cg_height: f64,
}

/// Upstream's per-class constants: (mass, front axle, rear axle, half track, max steer deg,
/// engine force range, brake force range, friction, centre-of-mass height).
struct ClassConstants {
    mass: f64,
    front_axle: f64,
    rear_axle: f64,
    half_track: f64,
    max_steer_deg: f64,
    engine: (f64, f64),
    brake: (f64, f64),
    friction: f64,
    cg_height: f64,
}

/// Constants from `component/vehicle/vehicle_type.py` and `component/pg_space.py`
/// (`VehicleParameterSpace`).
fn class_constants(class: VehicleClass) -> ClassConstants {
    match class {
        VehicleClass::Default => ClassConstants {
            mass: 1100.0,
            front_axle: 1.05234,
            rear_axle: 1.4166,
            half_track: 0.815,
            max_steer_deg: 40.0,
            engine: (750.0, 850.0),
            brake: (80.0, 180.0),
            friction: 0.9,
            cg_height: 0.567,
        },
        VehicleClass::S => ClassConstants {
            mass: 800.0,
            front_axle: 1.385,
            rear_axle: 1.11,
            half_track: 0.7,
            max_steer_deg: 50.0,
            engine: (350.0, 550.0),
            brake: (35.0, 80.0),
            friction: 0.9,
            cg_height: 0.567,
        },
        VehicleClass::M => ClassConstants {
            mass: 1200.0,
            front_axle: 1.285,
            rear_axle: 1.203,
            half_track: 0.803,
            max_steer_deg: 45.0,
            engine: (650.0, 850.0),
            brake: (60.0, 150.0),
            friction: 0.75,
            cg_height: 0.567,
        },
        VehicleClass::L => ClassConstants {
            mass: 1300.0,
            front_axle: 1.5301,
            rear_axle: 1.218261,
            half_track: 0.75,
            max_steer_deg: 40.0,
            engine: (450.0, 650.0),
            brake: (60.0, 120.0),
            friction: 0.8,
            cg_height: 0.567,
        },
        VehicleClass::XL => ClassConstants {
            mass: 1600.0,
            front_axle: 1.726,
            rear_axle: 1.075,
            half_track: 0.931,
            max_steer_deg: 35.0,
            engine: (500.0, 700.0),
            brake: (50.0, 100.0),
            friction: 0.7,
            cg_height: 0.667,
        },
    }
}

impl VehicleParams {
    /// A vehicle of `class` whose engine and brake forces sit at fraction `u` (clamped to [0, 1])
    /// of upstream's ranges, the same `u` for both as MetaDrive samples them (the ego's
    /// F_e = 750 + 100u, F_b = 80 + 100u; S 350-550 / 35-80, M 650-850 / 60-150,
    /// L 450-650 / 60-120, XL 500-700 / 50-100).
    pub fn for_class(class: VehicleClass, u: f64) -> Self {
        let c = class_constants(class);
        let u = if u.is_finite() {
            u.clamp(0.0, 1.0)
        } else {
            0.5
        };
        VehicleParams {
            class,
            length: class.length(),
            width: class.width(),
            mass: c.mass,
            front_axle: c.front_axle,
            rear_axle: c.rear_axle,
            half_track: c.half_track,
            max_steer: c.max_steer_deg.to_radians(),
            max_engine_force: c.engine.0 + (c.engine.1 - c.engine.0) * u,
            max_brake_force: c.brake.0 + (c.brake.1 - c.brake.0) * u,
            max_speed_kmh: 80.0,
            wheel_friction: c.friction,
            cg_height: c.cg_height,
        }
    }

    /// Upstream's engine and brake force ranges of `class` (N): `((low, high), (low, high))`.
    pub fn force_ranges(class: VehicleClass) -> ((f64, f64), (f64, f64)) {
        let c = class_constants(class);
        (c.engine, c.brake)
    }

    /// The ego (`DefaultVehicle`) with F_e = 750 + 100u and F_b = 80 + 100u.
    pub fn ego(u: f64) -> Self {
        Self::for_class(VehicleClass::Default, u)
    }

    /// The ego with the forces given explicitly (the map fixtures record them per seed).
    pub fn ego_with_forces(max_engine_force: f64, max_brake_force: f64) -> Self {
        Self::ego(0.0).with_forces(max_engine_force, max_brake_force)
    }

    /// A traffic vehicle of `class` from its recorded engine force: the map fixtures record only
    /// `max_engine_force`, so the shared sample `u` is recovered from it and gives the brake force.
    pub fn traffic_from_engine_force(class: VehicleClass, max_engine_force: f64) -> Self {
        let c = class_constants(class);
        let u = (max_engine_force - c.engine.0) / (c.engine.1 - c.engine.0);
        let mut p = Self::for_class(class, u);
        if max_engine_force.is_finite() && max_engine_force >= 0.0 {
            p.max_engine_force = max_engine_force;
        }
        p
    }

    /// These parameters with other engine and brake forces (non-finite or negative values are
    /// ignored).
    pub fn with_forces(mut self, max_engine_force: f64, max_brake_force: f64) -> Self {
        if max_engine_force.is_finite() && max_engine_force >= 0.0 {
            self.max_engine_force = max_engine_force;
        }
        if max_brake_force.is_finite() && max_brake_force >= 0.0 {
            self.max_brake_force = max_brake_force;
        }
        self
    }

    /// Axle-to-axle distance, in metres.
    pub fn wheelbase(&self) -> f64 {
        self.front_axle + self.rear_axle
    }

    /// Yaw moment of inertia used by the model, in kg m^2.
    pub fn yaw_inertia(&self) -> f64 {
        self.mass * (self.length * self.length + self.width * self.width) / 12.0
            * YAW_INERTIA_FACTOR
    }

    /// Maximum speed in m/s.
    pub fn max_speed(&self) -> f64 {
        self.max_speed_kmh / 3.6
    }
}

/// The dynamic state of a vehicle after its last step, in the world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleState {
    /// Position of the chassis centre, in metres (what MetaDrive reports as `vehicle.position`).
    pub position: [f64; 2],
    /// Heading, in radians anticlockwise from +x, wrapped to (-pi, pi].
    pub heading: f64,
    /// Velocity of the chassis centre, in m/s.
    pub velocity: [f64; 2],
    /// Yaw rate, in rad/s (anticlockwise positive).
    pub yaw_rate: f64,
    /// The steering value MetaDrive calls `vehicle.steering`: the clipped steering action in
    /// [-1, 1] (positive left). The observation's entry 4 is `(steering / 60 + 1) / 2`.
    pub steering: f64,
    /// Current front wheel angle, in radians (`steering * max_steer`).
    pub wheel_angle: f64,
    /// The clipped throttle/brake action of the last step, in [-1, 1].
    pub throttle_brake: f64,
    /// Signed heading change over the last step, in radians (wrapped to (-pi, pi]).
    pub heading_change: f64,
}

impl VehicleState {
    /// Speed (norm of the velocity), in m/s.
    pub fn speed(&self) -> f64 {
        self.velocity[0].hypot(self.velocity[1])
    }

    /// Speed in km/h (`vehicle.speed_km_h`; the observation's entry 3 is `(speed_kmh + 1) / 81`).
    pub fn speed_kmh(&self) -> f64 {
        self.speed() * 3.6
    }

    /// Unit vector along the heading.
    pub fn heading_dir(&self) -> [f64; 2] {
        let (s, c) = self.heading.sin_cos();
        [c, s]
    }

    /// Velocity in the vehicle frame: (forward, left), in m/s.
    pub fn body_velocity(&self) -> [f64; 2] {
        let (s, c) = self.heading.sin_cos();
        [
            c * self.velocity[0] + s * self.velocity[1],
            -s * self.velocity[0] + c * self.velocity[1],
        ]
    }

    /// The observation's entry 7 before clipping: the unsigned yaw change over the last step
    /// divided by 0.1, `arccos(clip(cos(dh), 0, 1)) / 0.1` as upstream computes it.
    pub fn yaw_change_obs(&self) -> f64 {
        self.heading_change.cos().clamp(0.0, 1.0).acos() / 0.1
    }
}

/// A vehicle: parameters, state and the hidden states of the model.
#[derive(Clone, Debug)]
pub struct Vehicle {
    params: VehicleParams,
    state: VehicleState,
    /// Velocity one physics step ago (the pose advances with it), world frame, m/s.
    lagged_velocity: [f64; 2],
    /// Yaw rate one physics step ago, rad/s.
    lagged_yaw_rate: f64,
    /// Lagged longitudinal deceleration for the load transfer, m/s^2 (positive when braking).
    load_long: f64,
    /// Lagged lateral acceleration for the load transfer, m/s^2 (positive to the left).
    load_lat: f64,
    /// Precomputed per-vehicle constants.
    k: Consts,
}

/// Constants derived from the parameters once.
#[derive(Clone, Debug)]
struct Consts {
    inv_mass: f64,
    inv_inertia: f64,
    /// Static load per front / rear wheel, N.
    static_front: f64,
    static_rear: f64,
    /// Load moved to the front axle's wheels per m/s^2 of deceleration, N per wheel.
    long_front: f64,
    long_rear: f64,
    /// Load moved between left and right wheels per m/s^2 of lateral acceleration, N per wheel.
    lat_front: f64,
    lat_rear: f64,
    /// Rear-wheel side impulse gain (`0.2 * m_eff`), N s per m/s; the rear jacobians do not
    /// depend on the steering.
    rear_side_gain: f64,
    rear_fwd_jac: f64,
    rear_cn: f64,
    rear_cf: [f64; 2],
    load_alpha: f64,
}

impl Consts {
    fn new(p: &VehicleParams) -> Self {
        let m = p.mass.max(1e-6);
        let inertia = p.yaw_inertia().max(1e-6);
        let l = p.wheelbase().max(1e-6);
        let h = p.cg_height;
        // Bullet scales the side impulses' roll arm by `rollInfluence` 0.5.
        let h_roll = 0.5 * h;
        let track = (2.0 * p.half_track).max(1e-6);
        let inv_mass = 1.0 / m;
        let inv_inertia = 1.0 / inertia;
        let xr = -p.rear_axle;
        let rear_cn = xr; // x * cos(0) + y * sin(0)
        let rear_side_jac = 1.0 / (inv_mass + rear_cn * rear_cn * inv_inertia);
        // cf = x sin(0) - y cos(0) = -y; the same magnitude for both rear wheels.
        let cf = p.half_track;
        Consts {
            inv_mass,
            inv_inertia,
            static_front: m * GRAVITY * p.rear_axle / (2.0 * l),
            static_rear: m * GRAVITY * p.front_axle / (2.0 * l),
            long_front: m * h / (2.0 * l),
            long_rear: m * h / (2.0 * l),
            lat_front: m * h_roll / track * p.rear_axle / l,
            lat_rear: m * h_roll / track * p.front_axle / l,
            rear_side_gain: SIDE_CONTACT_DAMPING * rear_side_jac,
            rear_fwd_jac: 1.0 / (inv_mass + cf * cf * inv_inertia),
            rear_cn,
            rear_cf: [-p.half_track, p.half_track],
            load_alpha: 1.0 - (-PHYSICS_DT / LOAD_TRANSFER_TAU).exp(),
        }
    }
}

/// Clip an action component to [-1, 1], NaN to 0.
#[inline]
fn clean_action(a: f64) -> f64 {
    if a.is_nan() {
        0.0
    } else {
        a.clamp(-1.0, 1.0)
    }
}

/// Wrap an angle to (-pi, pi].
#[inline]
fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    if a > -PI && a <= PI {
        return a;
    }
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI {
        w + 2.0 * PI
    } else {
        w
    }
}

/// `(sin x, cos x)`; a Taylor series for the small angles a heading moves in one physics step
/// (error below 1e-12 under 0.1 rad), the library call otherwise.
#[inline]
fn small_sin_cos(x: f64) -> (f64, f64) {
    if x.abs() < 0.1 {
        let x2 = x * x;
        let sin = x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0)));
        let cos = 1.0 - x2 / 2.0 * (1.0 - x2 / 12.0 * (1.0 - x2 / 30.0 * (1.0 - x2 / 56.0)));
        (sin, cos)
    } else {
        x.sin_cos()
    }
}

/// What the wheels do during one env step.
enum Drive {
    /// Engine impulse per wheel per physics step, N s.
    Engine(f64),
    /// Brake value per wheel (the largest rolling-friction impulse), N s.
    Brake(f64),
}

impl Vehicle {
    /// A vehicle at rest at `position` with `heading` (radians).
    pub fn new(params: VehicleParams, position: [f64; 2], heading: f64) -> Self {
        let k = Consts::new(&params);
        let mut v = Vehicle {
            params,
            state: VehicleState {
                position,
                heading: 0.0,
                velocity: [0.0; 2],
                yaw_rate: 0.0,
                steering: 0.0,
                wheel_angle: 0.0,
                throttle_brake: 0.0,
                heading_change: 0.0,
            },
            lagged_velocity: [0.0; 2],
            lagged_yaw_rate: 0.0,
            load_long: 0.0,
            load_lat: 0.0,
            k,
        };
        v.reset(position, heading, 0.0);
        v
    }

    /// The parameters.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// The state after the last step.
    pub fn state(&self) -> &VehicleState {
        &self.state
    }

    /// Place the vehicle (spawn): position, heading (radians) and speed (m/s, along the heading;
    /// negative values count as 0). Yaw rate, steering, load transfer and the last heading change
    /// are cleared.
    pub fn reset(&mut self, position: [f64; 2], heading: f64, speed: f64) {
        let heading = if heading.is_finite() {
            wrap_angle(heading)
        } else {
            0.0
        };
        let speed = if speed.is_finite() {
            speed.max(0.0)
        } else {
            0.0
        };
        let (s, c) = heading.sin_cos();
        let position = if position.iter().all(|x| x.is_finite()) {
            position
        } else {
            [0.0; 2]
        };
        self.state = VehicleState {
            position,
            heading,
            velocity: [c * speed, s * speed],
            yaw_rate: 0.0,
            steering: 0.0,
            wheel_angle: 0.0,
            throttle_brake: 0.0,
            heading_change: 0.0,
        };
        self.lagged_velocity = self.state.velocity;
        self.lagged_yaw_rate = 0.0;
        self.load_long = 0.0;
        self.load_lat = 0.0;
    }

    /// Set the pose (position in metres, heading in radians) and keep the velocity and yaw rate.
    pub fn set_pose(&mut self, position: [f64; 2], heading: f64) {
        if position.iter().all(|x| x.is_finite()) {
            self.state.position = position;
        }
        if heading.is_finite() {
            self.state.heading = wrap_angle(heading);
        }
    }

    /// The pose of the collision body that MetaDrive's contact tests see (position, heading): one
    /// physics step ahead of the reported pose, advanced with the velocity and yaw rate the last
    /// physics step integrated with ([`super::bullet`]).
    pub fn collision_pose(&self) -> ([f64; 2], f64) {
        super::bullet::collision_pose(
            self.state.position,
            self.state.heading,
            self.lagged_velocity,
            self.lagged_yaw_rate,
        )
    }

    /// Set the velocity (world frame, m/s) and optionally the yaw rate (rad/s); the pose's
    /// one-step lag restarts from the new values.
    pub fn set_velocity(&mut self, velocity: [f64; 2], yaw_rate: Option<f64>) {
        if velocity.iter().all(|x| x.is_finite()) {
            self.state.velocity = velocity;
            self.lagged_velocity = velocity;
        }
        if let Some(r) = yaw_rate.filter(|r| r.is_finite()) {
            self.state.yaw_rate = r;
            self.lagged_yaw_rate = r;
        }
    }

    /// Set only the velocity and yaw rate the last physics step integrated the pose with (what
    /// [`Vehicle::collision_pose`] advances by), leaving the current ones.
    pub fn set_integration_velocity(&mut self, velocity: [f64; 2], yaw_rate: f64) {
        if velocity.iter().all(|x| x.is_finite()) {
            self.lagged_velocity = velocity;
        }
        if yaw_rate.is_finite() {
            self.lagged_yaw_rate = yaw_rate;
        }
    }

    /// Move the vehicle by `displacement` (metres, world frame) without touching its velocity:
    /// for separating overlapping bodies.
    pub fn translate(&mut self, displacement: [f64; 2]) {
        if displacement.iter().all(|x| x.is_finite()) {
            self.state.position[0] += displacement[0];
            self.state.position[1] += displacement[1];
        }
    }

    /// Apply an impulse (N s, world frame) at a point (metres, world frame): the velocity changes
    /// by `impulse / m` and the yaw rate by `(r x impulse) / I`, `r` from the centre to the point.
    /// Collisions between vehicles are resolved by the caller through this.
    pub fn apply_impulse(&mut self, impulse: [f64; 2], point: [f64; 2]) {
        if !impulse.iter().chain(point.iter()).all(|x| x.is_finite()) {
            return;
        }
        let dv = [impulse[0] * self.k.inv_mass, impulse[1] * self.k.inv_mass];
        let rx = point[0] - self.state.position[0];
        let ry = point[1] - self.state.position[1];
        let dr = (rx * impulse[1] - ry * impulse[0]) * self.k.inv_inertia;
        self.state.velocity[0] += dv[0];
        self.state.velocity[1] += dv[1];
        self.state.yaw_rate += dr;
        self.lagged_velocity[0] += dv[0];
        self.lagged_velocity[1] += dv[1];
        self.lagged_yaw_rate += dr;
    }

    /// One env step (0.1 s = 5 physics steps) under `action = [steering, throttle_brake]`, each
    /// clipped to [-1, 1] with NaN read as 0. Steering sets the front wheels to
    /// `steering * max_steer` (positive left). Throttle >= 0: engine force `F_e * throttle` per
    /// wheel, cut when the speed exceeds `max_speed_kmh` at the start of the step (then the car
    /// coasts on the 2.0 brake); throttle < 0: brake `|throttle| * F_b` per wheel, no reverse.
    pub fn step(&mut self, action: [f64; 2]) {
        let steering = clean_action(action[0]);
        let throttle = clean_action(action[1]);
        let p = &self.params;
        let delta = steering * p.max_steer;
        let drive = if throttle >= 0.0 {
            let force = if self.state.speed_kmh() > p.max_speed_kmh {
                0.0
            } else {
                p.max_engine_force * throttle
            };
            if force != 0.0 {
                Drive::Engine(force * PHYSICS_DT)
            } else {
                Drive::Brake(COAST_BRAKE)
            }
        } else {
            Drive::Brake(-throttle * p.max_brake_force)
        };
        let heading_before = self.state.heading;

        // Front wheel geometry is fixed during the step.
        let k = &self.k;
        let (sd, cd) = delta.sin_cos();
        let xf = p.front_axle;
        let yl = p.half_track;
        // Per front wheel (left, right): moment arms of the side (cn) and forward (cf) directions.
        let front_cn = [xf * cd + yl * sd, xf * cd - yl * sd];
        let front_cf = [xf * sd - yl * cd, xf * sd + yl * cd];
        let front_side_gain = [
            SIDE_CONTACT_DAMPING / (k.inv_mass + front_cn[0] * front_cn[0] * k.inv_inertia),
            SIDE_CONTACT_DAMPING / (k.inv_mass + front_cn[1] * front_cn[1] * k.inv_inertia),
        ];
        let front_fwd_jac = [
            1.0 / (k.inv_mass + front_cf[0] * front_cf[0] * k.inv_inertia),
            1.0 / (k.inv_mass + front_cf[1] * front_cf[1] * k.inv_inertia),
        ];
        let xr = -p.rear_axle;
        let mu_dt = p.wheel_friction * PHYSICS_DT;

        let mut pos = self.state.position;
        let mut psi = self.state.heading;
        let [mut vx, mut vy] = self.state.velocity;
        let mut r = self.state.yaw_rate;
        let mut lag_v = self.lagged_velocity;
        let mut lag_r = self.lagged_yaw_rate;
        let mut q_long = self.load_long;
        let mut q_lat = self.load_lat;

        // cos and sin of the heading, advanced by small rotations between physics steps.
        let (mut s_psi, mut c_psi) = psi.sin_cos();
        for _ in 0..SUBSTEPS {
            let (s, c) = (s_psi, c_psi);
            let r_before = r;
            let u = c * vx + s * vy;
            let w = -s * vx + c * vy;

            // Wheel loads (N): left (+y) wheels lose load when accelerating to the left.
            // Transfers are bounded so that no wheel carries a negative load and the total stays
            // the car's weight.
            let nf = (k.static_front + k.long_front * q_long).clamp(0.0, 2.0 * k.static_front);
            let nr = (k.static_rear - k.long_rear * q_long).clamp(0.0, 2.0 * k.static_rear);
            let tf = (k.lat_front * q_lat).clamp(-nf, nf);
            let tr = (k.lat_rear * q_lat).clamp(-nr, nr);
            let loads = [nf - tf, nf + tf, nr - tr, nr + tr];

            let (mut du, mut dw, mut dr) = (0.0, 0.0, 0.0);
            for i in 0..4 {
                let front = i < 2;
                let yw = if i % 2 == 0 { yl } else { -yl };
                let xw = if front { xf } else { xr };
                // Contact point velocity in the body frame.
                let vcx = u - r * yw;
                let vcy = w + r * xw;
                let (fx, fy, cn, cf, side_gain, fwd_jac) = if front {
                    (
                        cd,
                        sd,
                        front_cn[i],
                        front_cf[i],
                        front_side_gain[i],
                        front_fwd_jac[i],
                    )
                } else {
                    (
                        1.0,
                        0.0,
                        k.rear_cn,
                        k.rear_cf[i - 2],
                        k.rear_side_gain,
                        k.rear_fwd_jac,
                    )
                };
                // Side direction n = (-fy, fx).
                let v_side = -fy * vcx + fx * vcy;
                let mut side = -side_gain * v_side;
                let mut fwd = match drive {
                    Drive::Engine(imp) => imp,
                    Drive::Brake(b) => {
                        let v_fwd = fx * vcx + fy * vcy;
                        (-v_fwd * fwd_jac / 4.0).clamp(-b, b)
                    }
                };
                let max_imp = loads[i].max(0.0) * mu_dt;
                let x = FORWARD_FRICTION_FACTOR * fwd;
                let y = side * (1.0 / LATERAL_GRIP);
                let sq = x * x + y * y;
                if sq > max_imp * max_imp {
                    let f = max_imp / sq.sqrt();
                    fwd *= f;
                    side *= f;
                }
                du += fwd * fx - side * fy;
                dw += fwd * fy + side * fx;
                dr += fwd * cf + side * cn;
            }

            let ax = du * k.inv_mass / PHYSICS_DT;
            let ay = dw * k.inv_mass / PHYSICS_DT;
            q_long += (-ax - q_long) * k.load_alpha;
            q_lat += (ay - q_lat) * k.load_alpha;

            let u = u + du * k.inv_mass;
            let w = w + dw * k.inv_mass;
            r += dr * k.inv_inertia;

            // Pose advances with the previous physics step's velocity.
            pos[0] += lag_v[0] * PHYSICS_DT;
            pos[1] += lag_v[1] * PHYSICS_DT;
            let d_psi = lag_r * PHYSICS_DT;
            psi += d_psi;
            let (sd, cd) = small_sin_cos(d_psi);
            (s_psi, c_psi) = (s * cd + c * sd, c * cd - s * sd);
            lag_v = [vx, vy];
            lag_r = r_before;
            vx = c * u - s * w;
            vy = s * u + c * w;
        }

        self.state.position = pos;
        self.state.heading = wrap_angle(psi);
        self.state.velocity = [vx, vy];
        self.state.yaw_rate = r;
        self.state.steering = steering;
        self.state.wheel_angle = delta;
        self.state.throttle_brake = throttle;
        self.state.heading_change = wrap_angle(self.state.heading - heading_before);
        self.lagged_velocity = lag_v;
        self.lagged_yaw_rate = lag_r;
        self.load_long = q_long;
        self.load_lat = q_lat;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ego with F_e = 800, F_b = 130 (u = 0.5), at rest at the origin heading +x.
    fn ego() -> Vehicle {
        Vehicle::new(VehicleParams::ego(0.5), [0.0, 0.0], 0.0)
    }

    fn ego_at(speed_kmh: f64, brake_force: f64) -> Vehicle {
        let mut v = Vehicle::new(
            VehicleParams::ego(0.5).with_forces(800.0, brake_force),
            [0.0; 2],
            0.0,
        );
        v.reset([0.0, 0.0], 0.0, speed_kmh / 3.6);
        v
    }

    fn within(x: f64, target: f64, rel: f64) -> bool {
        (x - target).abs() <= rel * target.abs()
    }

    #[test]
    fn params_match_upstream() {
        let e = VehicleParams::ego(0.25);
        assert_eq!(e.class, VehicleClass::Default);
        assert_eq!((e.length, e.width, e.mass), (4.515, 1.852, 1100.0));
        assert!((e.wheelbase() - 2.46894).abs() < 1e-9);
        assert!((e.max_steer - 40f64.to_radians()).abs() < 1e-12);
        assert!((e.max_engine_force - 775.0).abs() < 1e-9);
        assert!((e.max_brake_force - 105.0).abs() < 1e-9);
        assert_eq!(e.max_speed_kmh, 80.0);
        let lengths: Vec<f64> = [
            VehicleClass::S,
            VehicleClass::M,
            VehicleClass::L,
            VehicleClass::XL,
        ]
        .iter()
        .map(|&c| VehicleParams::for_class(c, 0.0).length)
        .collect();
        assert_eq!(lengths, vec![4.3, 4.6, 4.87, 5.74]);
        let s = VehicleParams::traffic_from_engine_force(VehicleClass::S, 385.79);
        assert_eq!(s.mass, 800.0);
        assert!((s.max_engine_force - 385.79).abs() < 1e-9);
        let u = (385.79 - 350.0) / 200.0;
        assert!((s.max_brake_force - (35.0 + 45.0 * u)).abs() < 1e-9);
        let xl = VehicleParams::for_class(VehicleClass::XL, 1.0);
        assert_eq!(
            (xl.max_engine_force, xl.max_brake_force, xl.mass),
            (700.0, 100.0, 1600.0)
        );
        assert!((xl.max_steer - 35f64.to_radians()).abs() < 1e-12);
        // Out-of-range u is clamped, forces given explicitly override.
        assert_eq!(VehicleParams::ego(7.0).max_engine_force, 850.0);
        let f = VehicleParams::ego_with_forces(837.28, 167.28);
        assert_eq!((f.max_engine_force, f.max_brake_force), (837.28, 167.28));
        assert_eq!(
            VehicleParams::ego(0.0)
                .with_forces(f64::NAN, -1.0)
                .max_engine_force,
            750.0
        );
    }

    #[test]
    fn first_step_from_rest_matches_metadrive_record() {
        // Seed 1000 of the PPO-expert fixture: ego F_e = 837.28..., first action.
        let p = VehicleParams::ego_with_forces(837.2841796875, 167.28419494628906);
        let mut v = Vehicle::new(p, [5.0, 0.0], 0.0);
        v.step([-0.02840815857052803, 1.0]);
        let s = v.state();
        assert!(
            (s.speed_kmh() - 1.0960099832922607).abs() < 1e-4,
            "{}",
            s.speed_kmh()
        );
        assert!(
            (s.position[0] - 5.0073065757751465).abs() < 2e-4,
            "{:?}",
            s.position
        );
        assert!(
            (s.heading - -4.154531300493147e-05).abs() < 2e-5,
            "{}",
            s.heading
        );
        assert!(s.position[1] < 0.0 && s.velocity[1] < 0.0);
        assert_eq!(s.steering, -0.02840815857052803);
    }

    #[test]
    fn full_throttle_adds_about_one_kmh_per_step() {
        let mut v = ego();
        let mut last = 0.0;
        for _ in 0..20 {
            v.step([0.0, 1.0]);
            let dv = v.state().speed_kmh() - last;
            last = v.state().speed_kmh();
            // 4 F_e / m per second, 0.1 s per step.
            let expected = 4.0 * 800.0 / 1100.0 * STEP_DT * 3.6;
            assert!(within(dv, expected, 0.01), "{dv} vs {expected}");
            assert!(within(dv, 1.0, 0.1));
        }
        // Half throttle: half the acceleration.
        let mut h = ego_at(30.0, 130.0);
        h.step([0.0, 0.5]);
        assert!(within(
            h.state().speed_kmh() - 30.0,
            0.5 * 4.0 * 800.0 / 1100.0 * 0.36,
            0.01
        ));
    }

    #[test]
    fn zero_to_eighty_and_top_speed() {
        let mut v = ego();
        let mut steps = 0;
        while v.state().speed_kmh() < 80.0 {
            v.step([0.0, 1.0]);
            steps += 1;
            assert!(steps < 200);
        }
        let t = steps as f64 * STEP_DT;
        assert!(within(t, 8.0, 0.1), "0-80 km/h in {t} s");
        let mut top = 0.0f64;
        for _ in 0..300 {
            v.step([0.0, 1.0]);
            top = top.max(v.state().speed_kmh());
        }
        // The engine is cut above 80 km/h, so the speed saws just above it.
        assert!(top > 80.0 && top < 81.5, "top speed {top}");
        assert!(v.state().speed_kmh() > 79.0);
    }

    #[test]
    fn coasting_decelerates_036() {
        let mut v = ego_at(60.0, 130.0);
        for _ in 0..10 {
            v.step([0.0, 0.0]);
        }
        let a = (60.0 - v.state().speed_kmh()) / 3.6 / 1.0;
        assert!(within(a, 0.36, 0.1), "coasting {a} m/s^2");
        // The engine cut above max speed coasts the same way.
        let mut f = ego_at(85.0, 130.0);
        f.step([0.0, 1.0]);
        assert!(within(
            (85.0 - f.state().speed_kmh()) / 3.6 / STEP_DT,
            0.36,
            0.1
        ));
    }

    #[test]
    fn braking_curve_from_60_kmh() {
        // Spec figures (measured with F_b of about 90): mean deceleration from 60 km/h, here
        // measured until the speed has halved.
        for (brake, target) in [
            (0.1, 1.6),
            (0.25, 4.1),
            (0.5, 8.1),
            (0.75, 9.7),
            (1.0, 11.2),
        ] {
            let mut v = ego_at(60.0, 90.0);
            let mut steps = 0;
            while v.state().speed_kmh() > 30.0 {
                v.step([0.0, -brake]);
                steps += 1;
                assert!(steps < 200);
            }
            let a = (60.0 - v.state().speed_kmh()) / 3.6 / (steps as f64 * STEP_DT);
            assert!(within(a, target, 0.1), "brake {brake}: {a} vs {target}");
        }
    }

    #[test]
    fn no_reverse_and_clean_actions() {
        let mut v = ego_at(10.0, 130.0);
        for _ in 0..50 {
            v.step([0.0, -1.0]);
            assert!(v.state().body_velocity()[0] > -0.05);
        }
        assert!(v.state().speed_kmh() < 0.2, "{}", v.state().speed_kmh());
        let start = v.state().position;
        for _ in 0..20 {
            v.step([0.0, -1.0]);
        }
        assert!((v.state().position[0] - start[0]).abs() < 0.05);
        // Clipping and NaN.
        let mut a = ego_at(30.0, 130.0);
        let mut b = ego_at(30.0, 130.0);
        a.step([5.0, 3.0]);
        b.step([1.0, 1.0]);
        assert_eq!(a.state(), b.state());
        let mut c = ego_at(30.0, 130.0);
        let mut d = ego_at(30.0, 130.0);
        c.step([f64::NAN, f64::NAN]);
        d.step([0.0, 0.0]);
        assert_eq!(c.state(), d.state());
        assert_eq!(c.state().steering, 0.0);
        assert_eq!(c.state().throttle_brake, 0.0);
    }

    /// Hold `steer` for `steps` steps from `v0_kmh`, coasting; return the vehicle.
    fn hold(v0_kmh: f64, steer: f64, steps: usize) -> Vehicle {
        let mut v = ego_at(v0_kmh, 130.0);
        for _ in 0..steps {
            v.step([steer, 0.0]);
        }
        v
    }

    fn kinematic_yaw_rate(p: &VehicleParams, speed: f64, steer: f64) -> f64 {
        let d = steer * p.max_steer;
        let l = p.wheelbase();
        let beta = (p.rear_axle / l * d.tan()).atan();
        speed * beta.cos() * d.tan() / l
    }

    #[test]
    fn kinematic_bicycle_at_low_lateral_acceleration() {
        let mut checked = 0;
        for v0 in [10.0, 20.0, 30.0, 50.0, 70.0] {
            for steer in [-0.3, -0.05, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5] {
                let v = hold(v0, steer, 20);
                let s = v.state();
                let rk = kinematic_yaw_rate(v.params(), s.speed(), steer);
                if (s.speed() * rk).abs() > 5.0 {
                    continue;
                }
                checked += 1;
                assert!(
                    within(s.yaw_rate, rk, 0.05),
                    "v0 {v0} steer {steer}: {} vs {rk}",
                    s.yaw_rate
                );
                // The per-step heading change agrees too.
                assert!(within(s.heading_change / STEP_DT, rk, 0.05));
            }
        }
        assert!(checked >= 30);
    }

    #[test]
    fn lateral_acceleration_saturates_and_sheds_speed() {
        let mut peak = 0.0f64;
        for v0 in [50.0, 60.0, 70.0, 80.0] {
            for steer in [0.3, 0.5, 1.0] {
                let mut v = ego_at(v0, 130.0);
                let mut peak_here = 0.0f64;
                for k in 0..30 {
                    // Lateral acceleration: speed times the turn rate of the velocity vector.
                    let before = v.state().velocity;
                    v.step([steer, 0.0]);
                    let s = v.state();
                    let turn = (before[0] * s.velocity[1] - before[1] * s.velocity[0])
                        .atan2(before[0] * s.velocity[0] + before[1] * s.velocity[1]);
                    if k >= 3 {
                        peak_here = peak_here.max(s.speed() * turn / STEP_DT);
                    }
                }
                assert!(
                    peak_here > 6.0 && peak_here < 8.5,
                    "v0 {v0} steer {steer}: {peak_here}"
                );
                peak = peak.max(peak_here);
                // Hard turns shed far more speed than coasting straight (0.36 m/s^2 * 3 s).
                let lost = v0 - v.state().speed_kmh();
                assert!(
                    lost > 3.0 * 3.0 * 0.36 * 3.6,
                    "v0 {v0} steer {steer}: lost {lost} km/h"
                );
            }
        }
        assert!(
            (7.0..=8.5).contains(&peak),
            "peak lateral acceleration {peak}"
        );
    }

    #[test]
    fn yaw_rate_lags_the_steering() {
        for v0 in [20.0, 40.0, 60.0] {
            let mut v = ego_at(v0, 130.0);
            let mut per_step = Vec::new();
            for _ in 0..20 {
                v.step([0.05, 0.0]);
                per_step.push(v.state().heading_change / STEP_DT / v.state().speed());
            }
            let fin = per_step[19];
            // Far from the final value after one step, there after 3 to 4 (0.3 to 0.4 s).
            assert!(per_step[0] / fin < 0.5, "{per_step:?}");
            assert!(per_step[1] / fin < 0.95, "{per_step:?}");
            assert!(per_step[3] / fin > 0.95, "{per_step:?}");
        }
    }

    #[test]
    fn observation_helpers() {
        let mut v = ego_at(36.0, 130.0);
        v.step([0.3, 0.0]);
        let s = v.state().clone();
        assert!((s.wheel_angle - 0.3 * 40f64.to_radians()).abs() < 1e-12);
        assert_eq!(s.steering, 0.3);
        assert!(s.heading_change > 0.0);
        assert!((s.yaw_change_obs() - s.heading_change / 0.1).abs() < 1e-9);
        assert!((s.speed_kmh() - s.speed() * 3.6).abs() < 1e-12);
        let [c, sn] = s.heading_dir();
        assert!((c - s.heading.cos()).abs() < 1e-12 && (sn - s.heading.sin()).abs() < 1e-12);
        // Heading wraps across pi.
        let mut w = Vehicle::new(
            VehicleParams::ego(0.5),
            [0.0; 2],
            std::f64::consts::PI - 0.001,
        );
        w.reset([0.0; 2], std::f64::consts::PI - 0.001, 10.0);
        for _ in 0..10 {
            w.step([0.5, 0.0]);
        }
        let h = w.state().heading;
        assert!(h < 0.0 && h > -std::f64::consts::PI, "{h}");
        assert!(w.state().heading_change > 0.0 && w.state().heading_change < 0.2);
    }

    #[test]
    fn set_state_and_impulses() {
        let mut v = ego();
        v.reset([10.0, -3.5], 0.5, 10.0);
        let s = v.state();
        assert_eq!(s.position, [10.0, -3.5]);
        assert!((s.speed() - 10.0).abs() < 1e-12);
        assert!((s.velocity[1] / s.velocity[0] - 0.5f64.tan()).abs() < 1e-12);
        v.set_velocity([0.0, 2.0], Some(0.1));
        assert_eq!(v.state().velocity, [0.0, 2.0]);
        assert_eq!(v.state().yaw_rate, 0.1);
        v.set_pose([1.0, 2.0], 4.0);
        assert_eq!(v.state().position, [1.0, 2.0]);
        assert!((v.state().heading - (4.0 - 2.0 * std::f64::consts::PI)).abs() < 1e-12);
        v.translate([0.5, -0.5]);
        assert_eq!(v.state().position, [1.5, 1.5]);
        // An impulse through the centre changes only the velocity.
        v.set_velocity([0.0, 0.0], Some(0.0));
        v.apply_impulse([1100.0, 0.0], [1.5, 1.5]);
        assert!((v.state().velocity[0] - 1.0).abs() < 1e-12);
        assert_eq!(v.state().yaw_rate, 0.0);
        // Off the centre it also spins the car: a push to +x at a point to the left turns it
        // clockwise.
        v.apply_impulse([100.0, 0.0], [1.5, 2.5]);
        assert!(v.state().yaw_rate < 0.0);
        // Bad input is ignored.
        let before = v.state().clone();
        v.apply_impulse([f64::NAN, 0.0], [0.0, 0.0]);
        v.translate([f64::INFINITY, 0.0]);
        v.set_velocity([f64::NAN, 1.0], Some(f64::NAN));
        assert_eq!(v.state(), &before);
        // After a step the pushed car carries on moving.
        v.step([0.0, 0.0]);
        assert!(v.state().position[0] > 1.5);
    }

    #[test]
    fn traffic_classes_drive() {
        for class in [
            VehicleClass::S,
            VehicleClass::M,
            VehicleClass::L,
            VehicleClass::XL,
        ] {
            let p = VehicleParams::for_class(class, 0.5);
            let expected = 4.0 * p.max_engine_force / p.mass * 0.36;
            let mut v = Vehicle::new(p, [0.0; 2], 0.0);
            for _ in 0..30 {
                v.step([0.0, 1.0]);
            }
            assert!(
                within(v.state().speed_kmh(), 30.0 * expected, 0.01),
                "{class:?}"
            );
            for _ in 0..30 {
                v.step([0.3, 0.0]);
            }
            assert!(v.state().heading > 0.3, "{class:?}");
            assert!(v.state().speed_kmh() > 5.0);
        }
    }

    /// Cost of one env step; run with `--ignored --nocapture` in release mode.
    #[test]
    #[ignore]
    fn step_cost() {
        let mut cars: Vec<Vehicle> = (0..8)
            .map(|i| {
                let mut v = Vehicle::new(VehicleParams::ego(0.5), [0.0, 3.5 * i as f64], 0.0);
                v.reset([0.0, 3.5 * i as f64], 0.0, 10.0);
                v
            })
            .collect();
        let n = 250_000;
        let t = std::time::Instant::now();
        for k in 0..n {
            let a = [
                ((k % 17) as f64 / 8.0 - 1.0) * 0.3,
                ((k % 23) as f64 / 11.0 - 1.0),
            ];
            for c in cars.iter_mut() {
                c.step(a);
            }
        }
        let dt = t.elapsed().as_secs_f64();
        let per = dt / (n as f64 * cars.len() as f64);
        println!("vehicle step: {:.1} ns", per * 1e9);
        assert!(cars.iter().all(|c| c.state().position[0].is_finite()));
    }
}
