//! The thesis's LQ-servo (§4.2.2, eq. 4-4): the 12 hover states plus the integrals of the x, y,
//! z and ψ errors, designed on `model::linear`'s hover linearisation.
//!
//! Discrete design at the loop rate: the controller runs as a sampled system, so the gain is
//! computed for the zero-order-hold discretisation of (A, B) at the loop period and the
//! discrete Riccati equation, which accounts for the sample-and-hold the continuous design
//! ignores. Position and velocity errors are rotated into the heading frame, where the
//! linearisation at ψ = 0 holds at any yaw.

use nalgebra::{DMatrix, DVector, SMatrix, SVector, Vector3};

use super::riccati::{discretise, dlqr_gain, RiccatiError};
use super::{wrap_pi, Controller, Integrator, Saturation, Setpoint, ThrustTorque, VehicleState};
use crate::model::linear::{hover_linearisation, idx, INPUTS, STATES};
use crate::model::rotation::{euler_rates, Euler};
use crate::model::Vehicle;
use crate::params::Params;

/// Position errors beyond this are clipped (m): the linear design knows no tilt limit, so a far
/// setpoint must not ask for a tilt the hover model no longer describes.
pub const POSITION_ERROR_LIMIT: f64 = 1.0;
/// The collective never drops below this fraction of the weight: torque authority needs thrust.
pub const MIN_THRUST_RATIO: f64 = 0.3;

/// Bounds of the servo's integrals of the x, y, z (m·s) and ψ (rad·s) errors.
pub const INTEGRATOR_LIMITS: [f64; 4] = [2.0, 2.0, 2.0, 1.0];

/// The largest tilt an acceleration feed-forward asks for, rad.
pub const MAX_FEED_FORWARD_TILT: f64 = 0.6;

/// The bounds of what the LQ-servo commands, as the PID cascade's (PX4's parameters).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LqrLimits {
    /// The largest tilt (roll, pitch) the servo commands, rad: MPC_TILTMAX_AIR.
    pub tilt_max: f64,
    /// The largest roll and pitch rate it commands, rad/s: MC_ROLLRATE_MAX.
    pub roll_rate_max: f64,
    /// The largest yaw rate it commands, rad/s: MC_YAWRATE_MAX.
    pub yaw_rate_max: f64,
    /// The fastest climb and descent a position error may ask for, m/s: MPC_Z_VEL_MAX_UP and
    /// MPC_Z_VEL_MAX_DN (the PID cascade bounds its velocity setpoint to them).
    pub up_speed: f64,
    pub down_speed: f64,
}

impl LqrLimits {
    pub fn from_params(p: &Params) -> Self {
        let deg = |n: &str| (p.get(n) as f64).to_radians();
        Self {
            tilt_max: deg("MPC_TILTMAX_AIR"),
            roll_rate_max: deg("MC_ROLLRATE_MAX"),
            yaw_rate_max: deg("MC_YAWRATE_MAX"),
            up_speed: p.get("MPC_Z_VEL_MAX_UP") as f64,
            down_speed: p.get("MPC_Z_VEL_MAX_DN") as f64,
        }
    }
}

impl Default for LqrLimits {
    /// The parameter table's defaults (42°, 220°/s, 200°/s).
    fn default() -> Self {
        Self::from_params(&Params::default())
    }
}

/// The attitude rows of u = −K·x as the cascade they are, with its demands bounded.
///
/// Each torque row splits into the part on its own angle and rate and the rest (position,
/// velocity, integrals, any cross-coupling): u = −k_a·(x_a − d) − k_r·x_r with d = −rest/k_a.
/// So d is the angle error the outer states ask for, and the attitude the row steers to is
/// the current angle minus x_a plus d: the *tilt demand*. Bounding it (the (roll, pitch) demand
/// as a vector, to `tilt_max`, which also bounds the true tilt acos(cos φ cos θ)) and then the
/// rate demand −k_a·(angle error)/k_r the angle part implies (to the rate limits), gives the
/// linear law exactly while nothing is limited (small-signal behaviour unchanged) and a
/// commanded tilt and rate within PX4's limits beyond.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoundedTorques {
    /// The collective's deviation from hover (row 0 of u: never bounded here), N.
    pub collective: f64,
    /// Roll, pitch, yaw torque (the rows 1..4 of u).
    pub torque: Vector3<f64>,
    /// The (roll, pitch) attitude demand, after the bound, rad.
    pub tilt_demand: [f64; 2],
    /// The tilt demand was bounded.
    pub tilt_limited: bool,
    /// A rate demand was bounded (roll or pitch, yaw).
    pub rate_limited: [bool; 2],
}

/// [`BoundedTorques`] of `k`·`x` at the attitude `angles` (roll, pitch: where the vehicle is,
/// so that x_a = angle − reference).
pub fn bounded_torques(
    k: &SMatrix<f64, INPUTS, SERVO_STATES>,
    x: &SVector<f64, SERVO_STATES>,
    angles: [f64; 2],
    limits: &LqrLimits,
) -> BoundedTorques {
    let linear = -k * x;
    let mut out = BoundedTorques {
        collective: linear[0],
        torque: Vector3::new(linear[1], linear[2], linear[3]),
        tilt_demand: angles,
        tilt_limited: false,
        rate_limited: [false; 2],
    };
    let rows = [
        (1, idx::ROLL, idx::ROLL_RATE),
        (2, idx::PITCH, idx::PITCH_RATE),
        (3, idx::YAW, idx::YAW_RATE),
    ];
    // the split of each row: (k_a, k_r, rest); a row without its own angle and rate gains
    // (a degenerate design) stays linear
    let split = rows.map(|(r, a, v)| {
        let (ka, kr) = (k[(r, a)], k[(r, v)]);
        let rest = (k.row(r) * x)[0] - ka * x[a] - kr * x[v];
        (ka > 1e-9 && kr > 1e-9).then_some((ka, kr, rest))
    });
    // the tilt demand, bounded as a vector
    let (Some((ka0, _, rest0)), Some((ka1, _, rest1))) = (split[0], split[1]) else {
        return out;
    };
    let demand = [
        angles[0] - x[idx::ROLL] - rest0 / ka0,
        angles[1] - x[idx::PITCH] - rest1 / ka1,
    ];
    let norm = demand[0].hypot(demand[1]);
    let scale = if norm > limits.tilt_max {
        limits.tilt_max / norm
    } else {
        1.0
    };
    out.tilt_limited = scale < 1.0;
    out.tilt_demand = demand.map(|d| d * scale);
    let angle_err = [
        angles[0] - out.tilt_demand[0],
        angles[1] - out.tilt_demand[1],
    ];
    // the rate demands, bounded per axis
    for (axis, &(_, a, v)) in rows.iter().enumerate() {
        let Some((ka, kr, rest)) = split[axis] else {
            continue;
        };
        let (err, max) = if axis < 2 {
            (angle_err[axis], limits.roll_rate_max)
        } else {
            // yaw: no tilt, the whole rest is the outer demand
            (x[a] + rest / ka, limits.yaw_rate_max)
        };
        let rate_demand = -ka * err / kr;
        let bounded = rate_demand.clamp(-max, max);
        if bounded != rate_demand {
            out.rate_limited[usize::from(axis == 2)] = true;
        }
        out.torque[axis] = -kr * (x[v] - bounded);
    }
    out
}

/// The yaw error is integrated only while the heading is steady (|ψ̇| below this, rad/s): while
/// it turns, the rate term is removing the error, and integrating it too would leave an offset
/// the small integral weight takes seconds to unwind (S2's 0.8 rad/s yaw kick).
pub const YAW_INTEGRATION_MAX_RATE: f64 = 0.05;

/// States of the LQ-servo: the thesis's 12 plus ∫e_x, ∫e_y, ∫e_z, ∫e_ψ.
pub const SERVO_STATES: usize = STATES + 4;

/// Diagonal weights of the design (per the thesis's state order).
#[derive(Clone, Debug, PartialEq)]
pub struct LqrWeights {
    /// Q on x, y, z errors (1/m²).
    pub position: Vector3<f64>,
    /// Q on the velocity errors.
    pub velocity: Vector3<f64>,
    /// Q on roll, pitch, yaw.
    pub angle: Vector3<f64>,
    /// Q on the Euler rates.
    pub angle_rate: Vector3<f64>,
    /// Q on the integrals of the x, y, z and ψ errors.
    pub integral: [f64; 4],
    /// R on the inputs per unit of the vehicle: δu1/m (m/s²) and the torques over the inertia
    /// (τ/Ixx, τ/Iyy, τ/Izz, rad/s²). In these units the hover model's input matrix is the same
    /// for every vehicle (ẍ = gθ, z̈ = −δu1/m, φ̈ = u2/Ixx, ...), so the same weights give the
    /// same closed loop on a 0.5 kg and a 1 kg quadrotor; [`weight_matrices`] turns them into
    /// the R on N and N·m that the design uses (R_N = r/m², R_τ = r/J²).
    pub input: [f64; 4],
}

impl LqrWeights {
    /// The weights the parameters hold.
    pub fn from_params(p: &Params) -> Self {
        let g = |n: &str| p.get(n) as f64;
        Self {
            position: Vector3::repeat(g("KES_LQR_Q_POS")),
            velocity: Vector3::repeat(g("KES_LQR_Q_VEL")),
            angle: Vector3::new(g("KES_LQR_Q_ANG"), g("KES_LQR_Q_ANG"), g("KES_LQR_Q_YAW")),
            angle_rate: Vector3::new(
                g("KES_LQR_Q_RATE"),
                g("KES_LQR_Q_RATE"),
                g("KES_LQR_Q_YAWRT"),
            ),
            integral: [g("KES_LQR_Q_INT"); 4],
            input: [
                g("KES_LQR_R_THR"),
                g("KES_LQR_R_TRQ"),
                g("KES_LQR_R_TRQ"),
                g("KES_LQR_R_YAW"),
            ],
        }
    }
}

impl Default for LqrWeights {
    /// The parameter table's defaults.
    fn default() -> Self {
        Self::from_params(&Params::default())
    }
}

/// The augmented (Ā, B̄) of the LQ-servo: ξ̇ = −C e for the four tracked outputs.
pub fn servo_model(vehicle: &Vehicle) -> (DMatrix<f64>, DMatrix<f64>) {
    let (a, b) = hover_linearisation(vehicle, 0.0);
    let n = SERVO_STATES;
    let mut aa = DMatrix::zeros(n, n);
    let mut bb = DMatrix::zeros(n, INPUTS);
    aa.view_mut((0, 0), (STATES, STATES)).copy_from(&a);
    bb.view_mut((0, 0), (STATES, INPUTS)).copy_from(&b);
    for (k, s) in [idx::X, idx::Y, idx::Z, idx::YAW].iter().enumerate() {
        aa[(STATES + k, *s)] = -1.0;
    }
    (aa, bb)
}

/// The weight matrices of `w` in the servo's state order, R in the vehicle's N and N·m.
pub fn weight_matrices(w: &LqrWeights, vehicle: &Vehicle) -> (DMatrix<f64>, DMatrix<f64>) {
    let mut q = DVector::zeros(SERVO_STATES);
    for (axis, (p, v)) in [(idx::X, idx::VX), (idx::Y, idx::VY), (idx::Z, idx::VZ)]
        .iter()
        .enumerate()
    {
        q[*p] = w.position[axis];
        q[*v] = w.velocity[axis];
    }
    for (axis, (a, r)) in [
        (idx::ROLL, idx::ROLL_RATE),
        (idx::PITCH, idx::PITCH_RATE),
        (idx::YAW, idx::YAW_RATE),
    ]
    .iter()
    .enumerate()
    {
        q[*a] = w.angle[axis];
        q[*r] = w.angle_rate[axis];
    }
    for k in 0..4 {
        q[STATES + k] = w.integral[k];
    }
    let [jx, jy, jz] = vehicle.inertia;
    let per_unit = [vehicle.mass, jx, jy, jz];
    let r: Vec<f64> = w
        .input
        .iter()
        .zip(per_unit)
        .map(|(r, unit)| r / (unit * unit))
        .collect();
    (
        DMatrix::from_diagonal(&q),
        DMatrix::from_diagonal(&DVector::from_vec(r)),
    )
}

/// A designed LQ-servo: gain and the matrices it came from.
#[derive(Clone, Debug)]
pub struct LqrDesign {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub q: DMatrix<f64>,
    pub r: DMatrix<f64>,
    /// Discrete (A_d, B_d) at `dt`.
    pub ad: DMatrix<f64>,
    pub bd: DMatrix<f64>,
    pub p: DMatrix<f64>,
    pub k: SMatrix<f64, INPUTS, SERVO_STATES>,
    pub dt: f64,
}

impl LqrDesign {
    pub fn new(vehicle: &Vehicle, weights: &LqrWeights, dt: f64) -> Result<Self, RiccatiError> {
        let (a, b) = servo_model(vehicle);
        let (q, r) = weight_matrices(weights, vehicle);
        let (ad, bd) = discretise(&a, &b, dt);
        let (k, p) = dlqr_gain(&ad, &bd, &q, &r)?;
        let k = SMatrix::<f64, INPUTS, SERVO_STATES>::from_iterator(k.iter().cloned());
        Ok(Self {
            a,
            b,
            q,
            r,
            ad,
            bd,
            p,
            k,
            dt,
        })
    }

    /// Eigenvalues of A_d − B_d K (all inside the unit circle when the design is stable).
    pub fn closed_loop_eigenvalues(&self) -> Vec<nalgebra::Complex<f64>> {
        let kd = DMatrix::from_iterator(INPUTS, SERVO_STATES, self.k.iter().cloned());
        eigenvalues(&self.ad - &self.bd * kd)
    }
}

/// The eigenvalues of `m`. nalgebra's unbounded Schur iteration can stall on a closed loop whose
/// integrator modes sit close to 1, so it is bounded here and retried on the transpose (the
/// same spectrum, another iteration path).
pub fn eigenvalues(m: DMatrix<f64>) -> Vec<nalgebra::Complex<f64>> {
    let transpose = m.transpose();
    for candidate in [m, transpose] {
        if let Some(schur) = candidate.try_schur(f64::EPSILON, 10_000) {
            return schur.complex_eigenvalues().iter().cloned().collect();
        }
    }
    panic!("the Schur iteration did not converge on the matrix or its transpose")
}

/// The LQ-servo as a [`Controller`].
#[derive(Clone, Debug)]
pub struct LqrController {
    pub design: LqrDesign,
    mass: f64,
    gravity: f64,
    /// The collective (N, as the mixer counts it) that carries the weight: the estimator's,
    /// m·g until it says otherwise.
    hover_thrust: f64,
    integral: SVector<f64, 4>,
    saturation: Saturation,
    /// The tilt and rate bounds ([`bounded_torques`]).
    pub limits: LqrLimits,
    /// The last step's bounds were active: (tilt or roll/pitch rate, yaw rate).
    limited: (bool, bool),
    /// The last step's collective was held up at MIN_THRUST_RATIO (a saturation the mixer
    /// does not see).
    at_floor: bool,
}

impl LqrController {
    pub fn new(vehicle: &Vehicle, weights: &LqrWeights, dt: f64) -> Result<Self, RiccatiError> {
        Ok(Self {
            design: LqrDesign::new(vehicle, weights, dt)?,
            mass: vehicle.mass,
            gravity: vehicle.gravity,
            hover_thrust: vehicle.mass * vehicle.gravity,
            integral: SVector::zeros(),
            saturation: Saturation::default(),
            limits: LqrLimits::default(),
            limited: (false, false),
            at_floor: false,
        })
    }

    /// The 12-state error in the heading frame, with the position errors bounded so that a far
    /// setpoint asks for a bounded tilt.
    /// Also whether the vertical error was bounded to the climb or descent speed limit.
    fn error_state(&self, state: &VehicleState, sp: &Setpoint) -> (SVector<f64, STATES>, bool) {
        let e = Euler::from_quaternion(&state.attitude);
        let eta_dot = euler_rates(&e, &state.body_rates);
        let (s, c) = e.yaw.sin_cos();
        let to_heading = |v: Vector3<f64>| Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z);
        let mut pos_err = to_heading(state.position - sp.position);
        let mut vel_err = to_heading(state.velocity - sp.velocity);
        if let Some(vz) = sp.vertical_velocity {
            pos_err.z = 0.0;
            vel_err.z = state.velocity.z - vz;
        }
        // the collective row settles where k_z·e_z + k_vz·e_vz = 0: a vertical position error
        // e_z asks for a speed (k_z/k_vz)·e_z, bounded here to MPC_Z_VEL_MAX_UP/DN (NED: a
        // positive error is a target above, a climb)
        let (kz, kvz) = (self.design.k[(0, idx::Z)], self.design.k[(0, idx::VZ)]);
        let mut z_speed_limited = false;
        if kz.abs() > 1e-9 && (kvz / kz) > 0.0 {
            let per_speed = kvz / kz;
            let (up, down) = (
                self.limits.up_speed.max(0.1),
                self.limits.down_speed.max(0.1),
            );
            // smoothly (tanh: the small-signal law unchanged, the bound approached without a
            // corner that would kick the collective when the descent ends)
            let bound = if pos_err.z > 0.0 {
                up * per_speed
            } else {
                down * per_speed
            };
            z_speed_limited = pos_err.z.abs() > 0.5 * bound;
            pos_err.z = bound * (pos_err.z / bound).tanh();
        }
        pos_err = pos_err.map(|x| x.clamp(-POSITION_ERROR_LIMIT, POSITION_ERROR_LIMIT));
        vel_err = vel_err.map(|x| x.clamp(-4.0, 4.0));
        let mut x = SVector::<f64, STATES>::zeros();
        x[idx::X] = pos_err.x;
        x[idx::VX] = vel_err.x;
        x[idx::Y] = pos_err.y;
        x[idx::VY] = vel_err.y;
        x[idx::Z] = pos_err.z;
        x[idx::VZ] = vel_err.z;
        // the acceleration feed-forward as the tilt that gives it on the hover model
        // (ẍ = −gθ, ÿ = gφ in the heading frame), bounded where that model holds
        let a = to_heading(sp.acceleration);
        let pitch_ref = (-a.x / self.gravity).clamp(-MAX_FEED_FORWARD_TILT, MAX_FEED_FORWARD_TILT);
        let roll_ref = (a.y / self.gravity).clamp(-MAX_FEED_FORWARD_TILT, MAX_FEED_FORWARD_TILT);
        x[idx::ROLL] = e.roll - roll_ref;
        x[idx::ROLL_RATE] = eta_dot.x;
        x[idx::PITCH] = e.pitch - pitch_ref;
        x[idx::PITCH_RATE] = eta_dot.y;
        x[idx::YAW] = wrap_pi(e.yaw - sp.yaw);
        x[idx::YAW_RATE] = eta_dot.z;
        (x, z_speed_limited)
    }
}

impl Controller for LqrController {
    fn update(&mut self, state: &VehicleState, setpoint: &Setpoint, dt: f64) -> ThrustTorque {
        let (x, z_speed_limited) = self.error_state(state, setpoint);
        // ξ̇ = r − y = −e for x, y, z, ψ; held while the mixer saturates (anti-windup)
        let blocked = self.saturation.thrust_upper || self.saturation.thrust_lower || self.at_floor;
        if setpoint.ground_contact {
            // pressed into the ground: nothing to integrate, what was integrated bleeds
            self.integral *= super::ground_bleed(dt);
        }
        let errors = [x[idx::X], x[idx::Y], x[idx::Z], x[idx::YAW]];
        let limits = INTEGRATOR_LIMITS;
        // integrate only near the setpoint (conditional integration): far away the servo
        // would wind up on errors the proportional part is already removing. The vertical one
        // is never frozen for good: beyond its band it integrates the error bounded to the
        // band, so an offset the feed-forward leaves is always removed
        let near = [0.5, 0.5, 0.5, 0.3];
        for k in 0..4 {
            if setpoint.feed_forward_only || setpoint.ground_contact {
                break;
            }
            let far = errors[k].abs() > near[k];
            if k == 2 && far && !blocked && setpoint.vertical_velocity.is_none() && !z_speed_limited
            {
                let e = errors[k].clamp(-near[k], near[k]);
                self.integral[k] = (self.integral[k] - e * dt).clamp(-limits[k], limits[k]);
                continue;
            }
            // and not while the tilt or rate demand is bounded: the bound, not the error,
            // decides the response then (conditional integration as anti-windup)
            let freeze = far
                || (k == 2 && (blocked || setpoint.vertical_velocity.is_some() || z_speed_limited))
                || (k == 3
                    && (self.limited.0
                        || self.limited.1
                        || x[idx::YAW_RATE].abs() > YAW_INTEGRATION_MAX_RATE))
                || (k < 2
                    && (self.limited.0
                        || self.saturation.positive[0]
                        || self.saturation.negative[0]
                        || self.saturation.positive[1]
                        || self.saturation.negative[1]));
            if !freeze {
                self.integral[k] = (self.integral[k] - errors[k] * dt).clamp(-limits[k], limits[k]);
            }
        }
        let mut full = SVector::<f64, SERVO_STATES>::zeros();
        full.fixed_rows_mut::<STATES>(0).copy_from(&x);
        // the loops stepping aside: no integral acts (held for when they come back)
        if !setpoint.feed_forward_only {
            full.fixed_rows_mut::<4>(STATES).copy_from(&self.integral);
        }
        let e = Euler::from_quaternion(&state.attitude);
        let bounded = bounded_torques(&self.design.k, &full, [e.roll, e.pitch], &self.limits);
        self.limited = (
            bounded.tilt_limited || bounded.rate_limited[0],
            bounded.rate_limited[1],
        );
        // gravity feed-forward with tilt compensation: the linear model's δu1 is about mg.
        // Everything in the model's newtons is scaled by the estimated hover thrust over the
        // model's weight, so a thrust or mass error of the model changes no closed-loop pole
        let tilt = (e.roll.cos() * e.pitch.cos()).max(0.5);
        let weight = self.mass * self.gravity;
        let scale = self.hover_thrust / weight;
        // the vertical acceleration feed-forward: m·(−a_z) more collective
        let feed_forward = -self.mass * setpoint.acceleration.z;
        let collective = weight + bounded.collective + feed_forward;
        self.at_floor = collective < MIN_THRUST_RATIO * weight;
        let thrust = scale * collective.max(MIN_THRUST_RATIO * weight) / tilt;
        ThrustTorque {
            thrust,
            torque: bounded.torque,
        }
    }

    fn saturation(&mut self, saturation: &Saturation) {
        self.saturation = *saturation;
    }

    fn reset(&mut self) {
        self.integral = SVector::zeros();
        self.saturation = Saturation::default();
        self.limited = (false, false);
        self.at_floor = false;
    }

    fn set_hover_thrust(&mut self, thrust: f64) {
        if thrust.is_finite() && thrust > 0.0 {
            self.hover_thrust = thrust;
        }
    }

    fn name(&self) -> &'static str {
        "lqr"
    }

    fn integrators(&self) -> Vec<Integrator> {
        let names = ["x", "y", "z", "yaw"];
        (0..4)
            .map(|k| Integrator {
                name: names[k],
                value: self.integral[k],
                bound: INTEGRATOR_LIMITS[k],
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hover_state(position: Vector3<f64>, velocity: Vector3<f64>) -> VehicleState {
        VehicleState {
            position,
            velocity,
            attitude: nalgebra::UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
        }
    }

    fn design() -> LqrDesign {
        LqrDesign::new(&Vehicle::draganflyer(), &LqrWeights::default(), 0.004).unwrap()
    }

    #[test]
    fn the_bound_is_the_linear_law_while_nothing_is_limited() {
        let d = design();
        let limits = LqrLimits::default();
        for k in 0..50 {
            let f = k as f64 / 50.0;
            let mut x = SVector::<f64, SERVO_STATES>::zeros();
            x[idx::X] = 0.1 * (7.0 * f).sin();
            x[idx::VX] = 0.15 * (3.0 * f).cos();
            x[idx::Y] = -0.08 * (5.0 * f).cos();
            x[idx::VY] = 0.1 * (11.0 * f).sin();
            x[idx::ROLL] = 0.05 * (13.0 * f).sin();
            x[idx::PITCH_RATE] = 0.2 * (2.0 * f).cos();
            x[idx::YAW] = 0.1 * f;
            x[STATES + 1] = 0.1 * f;
            let angles = [x[idx::ROLL], x[idx::PITCH]];
            let b = bounded_torques(&d.k, &x, angles, &limits);
            let u = -d.k * x;
            assert!(!b.tilt_limited && b.rate_limited == [false; 2], "{x}");
            for i in 0..3 {
                assert!((b.torque[i] - u[i + 1]).abs() < 1e-12, "{b:?} {u}");
            }
        }
    }

    #[test]
    fn far_errors_ask_for_no_more_than_the_tilt_and_rate_limits() {
        let d = design();
        let limits = LqrLimits::default();
        assert!((limits.tilt_max - 42f64.to_radians()).abs() < 1e-9);
        // the thesis's S2 kick (Ẋ +2, Ẏ +3 m/s) and S1's far setpoint, level and tilted
        for (pos, vel, roll, pitch) in [
            (0.0, 0.0, 0.0, 0.0),
            (1.0, 1.0, 0.0, 0.0),
            (-1.0, 1.0, 0.2, 0.4),
            (0.5, -1.0, -0.6, 0.3),
        ] {
            let mut x = SVector::<f64, SERVO_STATES>::zeros();
            x[idx::X] = pos;
            x[idx::Y] = 0.5 * pos.abs();
            x[idx::VX] = 2.0 + vel;
            x[idx::VY] = 3.0;
            x[idx::ROLL] = roll;
            x[idx::PITCH] = pitch;
            let b = bounded_torques(&d.k, &x, [roll, pitch], &limits);
            // the linear law would ask for far more than 42°
            let (ka, kr) = (d.k[(1, idx::ROLL)], d.k[(1, idx::ROLL_RATE)]);
            let rest = (d.k.row(1) * x)[0] - ka * x[idx::ROLL] - kr * x[idx::ROLL_RATE];
            assert!((rest / ka).abs() > 1.0, "{}", rest / ka);
            assert!(b.tilt_limited);
            let [r, p] = b.tilt_demand;
            assert!(r.hypot(p) <= limits.tilt_max + 1e-12, "{b:?}");
            // the true tilt of the demand is within the limit too
            assert!((r.cos() * p.cos()).acos() <= limits.tilt_max + 1e-12);
            // toward the errors: a +y velocity error asks for negative roll (ÿ = gφ)
            assert!(r < 0.0, "{b:?}");
            // the torque is the bounded rate demand's, which is within MC_ROLLRATE_MAX
            for (axis, (a, v)) in [(idx::ROLL, idx::ROLL_RATE), (idx::PITCH, idx::PITCH_RATE)]
                .into_iter()
                .enumerate()
            {
                let (ka, kr) = (d.k[(axis + 1, a)], d.k[(axis + 1, v)]);
                let rate_demand = b.torque[axis] / kr + x[v];
                assert!(rate_demand.abs() <= limits.roll_rate_max + 1e-9, "{b:?}");
                let unbounded = -ka * ([roll, pitch][axis] - b.tilt_demand[axis]) / kr;
                assert!(
                    (rate_demand - unbounded.clamp(-limits.roll_rate_max, limits.roll_rate_max))
                        .abs()
                        < 1e-9
                );
            }
        }
        // a large yaw error asks for at most MC_YAWRATE_MAX
        let mut x = SVector::<f64, SERVO_STATES>::zeros();
        x[idx::YAW] = 3.0;
        let b = bounded_torques(&d.k, &x, [0.0, 0.0], &limits);
        let kr = d.k[(3, idx::YAW_RATE)];
        assert!(b.rate_limited[1]);
        assert!(
            (b.torque[2] / kr - -limits.yaw_rate_max).abs() < 1e-9,
            "{b:?}"
        );
    }

    #[test]
    fn a_far_vertical_target_asks_for_no_more_than_the_climb_and_descent_limits() {
        let v = Vehicle::draganflyer();
        let mut c = LqrController::new(&v, &LqrWeights::default(), 0.004).unwrap();
        let (up, down) = (c.limits.up_speed, c.limits.down_speed);
        let weight = v.mass * v.gravity;
        let collective_of = |c: &mut LqrController, target_z: f64, vz: f64| {
            c.reset();
            let sp = Setpoint::hold(Vector3::new(0.0, 0.0, target_z), 0.0);
            c.update(
                &hover_state(Vector3::zeros(), Vector3::new(0.0, 0.0, vz)),
                &sp,
                0.004,
            )
            .thrust
                - weight
        };
        let mut collective = |target_z: f64, vz: f64| collective_of(&mut c, target_z, vz);
        // 50 m above: at rest it pushes up; climbing at MPC_Z_VEL_MAX_UP it no longer
        // accelerates, and 10 % beyond it brakes (NED: a climb is a negative vz)
        assert!(collective(-50.0, 0.0) > 0.0);
        assert!(
            collective(-50.0, -up).abs() < 0.05 * weight,
            "{}",
            collective(-50.0, -up)
        );
        assert!(collective(-50.0, -1.1 * up) < 0.0);
        // 50 m below: the same about MPC_Z_VEL_MAX_DN
        assert!(collective(50.0, 0.0) < 0.0);
        assert!(
            collective(50.0, down).abs() < 0.05 * weight,
            "{}",
            collective(50.0, down)
        );
        assert!(collective(50.0, 1.1 * down) > 0.0);
        // near the setpoint the law is the linear one: 5 cm off, the same as without the bound
        let near = collective(-0.05, 0.0);
        c.limits.up_speed = 100.0;
        assert!((collective_of(&mut c, -0.05, 0.0) - near).abs() < 1e-3 * weight);
    }

    #[test]
    fn the_servo_integrators_hold_while_the_bound_decides() {
        let v = Vehicle::draganflyer();
        let mut c = LqrController::new(&v, &LqrWeights::default(), 0.004).unwrap();
        let sp = Setpoint::hold(Vector3::new(0.0, 0.0, -8.0), 0.0);
        // near the setpoint (inside the integration band) but 4 m/s off: the tilt is bounded
        let fast = hover_state(Vector3::new(0.3, 0.3, -8.0), Vector3::new(4.0, 4.0, 0.0));
        // (the first step integrates: the bound is known from the step before)
        c.update(&fast, &sp, 0.004);
        let first = c.integral;
        for _ in 0..100 {
            let out = c.update(&fast, &sp, 0.004);
            assert!(out.torque.iter().all(|t| t.is_finite()));
        }
        assert!(c.limited.0);
        assert_eq!(c.integral, first);
        // at rest there, nothing is bounded and they integrate
        let slow = hover_state(Vector3::new(0.1, 0.1, -8.0), Vector3::zeros());
        for _ in 0..100 {
            c.update(&slow, &sp, 0.004);
        }
        assert!(!c.limited.0);
        assert!(
            c.integral[0] < -0.02 && c.integral[1] < -0.02,
            "{}",
            c.integral
        );
        // reset clears the bound's state with the integrators
        c.update(&fast, &sp, 0.004);
        c.reset();
        assert_eq!(c.limited, (false, false));
    }

    #[test]
    fn the_yaw_error_is_integrated_only_while_the_heading_is_steady() {
        let v = Vehicle::draganflyer();
        let mut c = LqrController::new(&v, &LqrWeights::default(), 0.004).unwrap();
        let sp = Setpoint::hold(Vector3::new(0.0, 0.0, -8.0), 0.0);
        let mut turning = hover_state(Vector3::new(0.0, 0.0, -8.0), Vector3::zeros());
        turning.attitude = nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1);
        turning.body_rates = Vector3::new(0.0, 0.0, 0.5);
        for _ in 0..50 {
            c.update(&turning, &sp, 0.004);
        }
        assert_eq!(c.integral[3], 0.0);
        let steady = VehicleState {
            body_rates: Vector3::zeros(),
            ..turning
        };
        for _ in 0..50 {
            c.update(&steady, &sp, 0.004);
        }
        assert!(
            (c.integral[3] + 0.1 * 50.0 * 0.004).abs() < 1e-9,
            "{}",
            c.integral[3]
        );
    }

    #[test]
    fn design_is_stable_with_margin() {
        let v = Vehicle::draganflyer();
        let d = LqrDesign::new(&v, &LqrWeights::default(), 0.004).unwrap();
        let ev = d.closed_loop_eigenvalues();
        let mut rates: Vec<f64> = ev.iter().map(|e| -(e.norm().ln()) / 0.004).collect();
        rates.sort_by(f64::total_cmp);
        eprintln!("closed-loop pole decay rates (1/s): {rates:.2?}");
        let worst = ev.iter().map(|e| e.norm()).fold(0.0, f64::max);
        assert!(worst < 1.0, "closed-loop spectral radius {worst}");
        // every mode decays; the integrators' are the slowest (their weights are small on purpose)
        assert!(rates[0] > 0.01, "slowest pole {}", rates[0]);
    }

    /// The 1 kg quad_x of issue 8, from the file the SITL flies it with.
    fn quad_x_1kg() -> Vehicle {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/vehicles/quad_x_1kg.toml");
        Vehicle::load(std::path::Path::new(path)).expect("vehicles/quad_x_1kg.toml")
    }

    /// What `plant` does per unit of what the autopilot's `model` asks, at hover: each torque's
    /// angular acceleration over the one the model expects (the model's mixer turns the demand
    /// into rotor speed fractions, the plant's rotors into torques). The collective's is 1: the
    /// hover-thrust estimate scales it.
    fn authority(model: &Vehicle, plant: &Vehicle) -> [f64; 4] {
        let mixer = super::super::mixer::Mixer::new(model);
        let plant_allocation = crate::model::Allocation::new(plant);
        let plant_inputs = |demand: &ThrustTorque| {
            let controls = mixer.mix(demand).controls;
            let squares = DVector::from_iterator(
                4,
                controls.iter().map(|c| (c * plant.max_rotor_speed).powi(2)),
            );
            plant_allocation.inputs_from_squares(&squares)
        };
        // the collective that holds the plant up, in the model's newtons
        let per_newton = plant_inputs(&ThrustTorque {
            thrust: 1.0,
            torque: Vector3::zeros(),
        })[0];
        let hover = plant.mass * plant.gravity / per_newton;
        let level = ThrustTorque {
            thrust: hover,
            torque: Vector3::zeros(),
        };
        let base = plant_inputs(&level);
        let mut gain = [1.0; 4];
        for axis in 0..3 {
            let step = 1e-4;
            let mut demand = level;
            demand.torque[axis] = step;
            let torque = (plant_inputs(&demand)[axis + 1] - base[axis + 1]) / step;
            gain[axis + 1] = torque / plant.inertia[axis] * model.inertia[axis];
        }
        gain
    }

    /// The decay rate (1/s) of the least damped oscillatory mode (faster than 2 rad/s; the
    /// integrators' slow real modes aside) of `design`'s loop closed around its own hover model
    /// with the inputs scaled by `gain` and delayed by a first-order motor lag `tau` (s), which
    /// the design does not know; any growing mode counts whatever its frequency.
    fn mismatched_decay(design: &LqrDesign, gain: [f64; 4], tau: f64) -> f64 {
        let (n, m) = (SERVO_STATES, INPUTS);
        let mut a = DMatrix::zeros(n + m, n + m);
        let mut b = DMatrix::zeros(n + m, m);
        a.view_mut((0, 0), (n, n)).copy_from(&design.a);
        for i in 0..m {
            for r in 0..n {
                a[(r, n + i)] = design.b[(r, i)] * gain[i];
            }
            a[(n + i, n + i)] = -1.0 / tau;
            b[(n + i, i)] = 1.0 / tau;
        }
        let (ad, bd) = discretise(&a, &b, design.dt);
        let mut k = DMatrix::zeros(m, n + m);
        for i in 0..m {
            for j in 0..n {
                k[(i, j)] = design.k[(i, j)];
            }
        }
        eigenvalues(ad - bd * k)
            .iter()
            .filter_map(|e| {
                let growth = e.norm().ln() / design.dt;
                let frequency = e.im.atan2(e.re).abs() / design.dt;
                (frequency > 2.0 || growth > 0.0).then_some(-growth)
            })
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn the_draganflyers_design_keeps_its_margin_on_the_1kg_quad_x() {
        // issue 8's case: the autopilot keeps the DraganFlyer's numbers (quad_x layout) and flies
        // the 1 kg quad_x: half the torque per unit of inertia its design expects and a 50 ms
        // motor lag it does not model. The weights of 13:31 (Q_ANG 1.311, Q_RATE 0.02558,
        // R_TRQ 0.001146, R_YAW 0.01083) left its pitch-rate mode growing at +0.4 1/s (9 rad/s):
        // on the two-process SITL 5 of 6 seeds fell into a 0.5 rad oscillation and lost height
        let model = Vehicle {
            frame: crate::model::FrameGeometry::X,
            ..Vehicle::draganflyer()
        };
        let plant = quad_x_1kg();
        let gain = authority(&model, &plant);
        assert!(
            (gain[1] - 0.498).abs() < 0.005 && (gain[3] - 0.52).abs() < 0.01,
            "{gain:?}"
        );
        let design = LqrDesign::new(&model, &LqrWeights::default(), 0.004).unwrap();
        let nominal = mismatched_decay(&design, [1.0; 4], model.motor_time_constant);
        let quad_x = mismatched_decay(&design, gain, plant.motor_time_constant);
        // and a plant a little worse still: 10 % less authority, a 60 ms lag
        let worse = mismatched_decay(&design, gain.map(|g| 0.9 * g), 0.06);
        eprintln!("decay of the least damped mode: nominal {nominal:.2}, quad_x {quad_x:.2}, worse {worse:.2} 1/s");
        assert!(nominal > 2.0, "{nominal}");
        assert!(quad_x > 1.0, "{quad_x}");
        assert!(worse > 0.0, "{worse}");
        // the weights of 13:31 fail it
        let w1331 = LqrWeights {
            angle: Vector3::repeat(1.311),
            angle_rate: Vector3::repeat(0.02558),
            input: [0.1425, 0.001146, 0.001146, 0.01083],
            position: Vector3::repeat(117.0),
            velocity: Vector3::repeat(0.55),
            ..LqrWeights::default()
        };
        let d1331 = LqrDesign::new(&model, &w1331, 0.004).unwrap();
        assert!(mismatched_decay(&d1331, gain, plant.motor_time_constant) < 0.0);
    }

    #[test]
    fn the_same_weights_give_the_same_closed_loop_on_a_heavier_vehicle() {
        let small = Vehicle::draganflyer().without_aerodynamics();
        let big = Vehicle {
            mass: 1.0,
            inertia: [0.025, 0.025, 0.030],
            thrust_coefficient: 5e-6,
            drag_coefficient: 1e-7,
            max_rotor_speed: 1000.0,
            ..Vehicle::draganflyer().without_aerodynamics()
        };
        let w = LqrWeights::default();
        let poles = |v: &Vehicle| {
            let mut p: Vec<f64> = LqrDesign::new(v, &w, 0.004)
                .unwrap()
                .closed_loop_eigenvalues()
                .iter()
                .map(|e| e.norm())
                .collect();
            p.sort_by(f64::total_cmp);
            p
        };
        let (a, b) = (poles(&small), poles(&big));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9, "{a:?} vs {b:?}");
        }
        // the gains scale with the vehicle: thrust per m/s of descent with the mass
        let k = |v: &Vehicle| LqrDesign::new(v, &w, 0.004).unwrap().k[(0, idx::VZ)];
        assert!((k(&big) / k(&small) - 2.0).abs() < 1e-6);
    }
}
