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
//!   - friction limit per wheel: when `(0.5 * forward)^2 + side^2` exceeds
//!     `(N * dt * friction)^2` both impulses are scaled down to it (Bullet's skid handling, with
//!     its factor 0.5 on the forward impulse), `N` being the wheel's load;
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
//! (`fixtures/metadrive/ppo_expert_traj_seed1000-1009.jsonl`, actions replayed open loop):
//! see the integration test `tests/metadrive_vehicle.rs` for the drift figures.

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
        let u = if u.is_finite() { u.clamp(0.0, 1.0) } else { 0.5 };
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
        self.mass * (self.length * self.length + self.width * self.width) / 12.0 * YAW_INERTIA_FACTOR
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
        [c * self.velocity[0] + s * self.velocity[1], -s * self.velocity[0] + c * self.velocity[1]]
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
        let heading = if heading.is_finite() { wrap_angle(heading) } else { 0.0 };
        let speed = if speed.is_finite() { speed.max(0.0) } else { 0.0 };
        let (s, c) = heading.sin_cos();
        let position = if position.iter().all(|x| x.is_finite()) { position } else { [0.0; 2] };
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

        for _ in 0..SUBSTEPS {
            let (s, c) = psi.sin_cos();
            let r_before = r;
            let u = c * vx + s * vy;
            let w = -s * vx + c * vy;

            // Wheel loads (N): left (+y) wheels lose load when accelerating to the left.
            let nf = k.static_front + k.long_front * q_long;
            let nr = k.static_rear - k.long_rear * q_long;
            let loads = [
                nf - k.lat_front * q_lat,
                nf + k.lat_front * q_lat,
                nr - k.lat_rear * q_lat,
                nr + k.lat_rear * q_lat,
            ];

            let (mut du, mut dw, mut dr) = (0.0, 0.0, 0.0);
            for i in 0..4 {
                let front = i < 2;
                let yw = if i % 2 == 0 { yl } else { -yl };
                let xw = if front { xf } else { xr };
                // Contact point velocity in the body frame.
                let vcx = u - r * yw;
                let vcy = w + r * xw;
                let (fx, fy, cn, cf, side_gain, fwd_jac) = if front {
                    (cd, sd, front_cn[i], front_cf[i], front_side_gain[i], front_fwd_jac[i])
                } else {
                    (1.0, 0.0, k.rear_cn, k.rear_cf[i - 2], k.rear_side_gain, k.rear_fwd_jac)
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
                let sq = x * x + side * side;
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
            q_lat += (ay + u * r - q_lat) * k.load_alpha;

            let u = u + du * k.inv_mass;
            let w = w + dw * k.inv_mass;
            r += dr * k.inv_inertia;

            // Pose advances with the previous physics step's velocity.
            pos[0] += lag_v[0] * PHYSICS_DT;
            pos[1] += lag_v[1] * PHYSICS_DT;
            psi += lag_r * PHYSICS_DT;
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
