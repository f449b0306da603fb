//! Controllers: one trait, one `update` signature, so a new one drops in. The PID cascade and
//! the LQ-servo are math only; the loop that schedules them lives in `crate::autopilot`.

pub mod lqr;
pub mod mixer;
pub mod pid;
pub mod riccati;

use nalgebra::{UnitQuaternion, Vector3};

/// What the controllers know of the vehicle (from the estimator or ground truth).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleState {
    /// World NED, m.
    pub position: Vector3<f64>,
    /// World NED, m/s.
    pub velocity: Vector3<f64>,
    /// Body to world.
    pub attitude: UnitQuaternion<f64>,
    /// Body FRD, rad/s (bias-corrected).
    pub body_rates: Vector3<f64>,
}

impl Default for VehicleState {
    fn default() -> Self {
        Self {
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
        }
    }
}

/// What the commander asks for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Setpoint {
    /// World NED, m.
    pub position: Vector3<f64>,
    /// Velocity feed-forward, world NED, m/s.
    pub velocity: Vector3<f64>,
    /// Acceleration feed-forward, world NED, m/s².
    pub acceleration: Vector3<f64>,
    /// Heading, rad.
    pub yaw: f64,
    /// When set, the vertical axis follows this velocity (m/s, down positive) instead of the
    /// position's z (landing).
    pub vertical_velocity: Option<f64>,
    /// A ceiling on the collective, as a fraction of the estimated hover thrust (the commander
    /// winds it down on ground contact; the autopilot applies it to any controller).
    pub max_thrust: Option<f64>,
    /// The position and velocity loops step aside (their integrators held, not applied): the
    /// acceleration feed-forward alone sets tilt and collective (offboard attitude setpoints).
    pub feed_forward_only: bool,
    /// The vehicle rests on the ground while the setpoint asks it lower (the land detector's
    /// ground contact, in any mode): every integrator bleeds instead of winding against the
    /// ground, as PX4's controllers reset theirs in ground contact.
    pub ground_contact: bool,
}

impl Setpoint {
    pub fn hold(position: Vector3<f64>, yaw: f64) -> Self {
        Self {
            position,
            velocity: Vector3::zeros(),
            acceleration: Vector3::zeros(),
            yaw,
            vertical_velocity: None,
            max_thrust: None,
            feed_forward_only: false,
            ground_contact: false,
        }
    }
}

/// The seeds' inputs: collective thrust u1 (N) and body torques (u2, u3, u4) (N·m).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ThrustTorque {
    pub thrust: f64,
    pub torque: Vector3<f64>,
}

/// Which way the mixer could not follow, per axis (roll, pitch, yaw) and for the thrust.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Saturation {
    /// The axis wanted more positive torque than it got.
    pub positive: [bool; 3],
    pub negative: [bool; 3],
    pub thrust_upper: bool,
    pub thrust_lower: bool,
}

/// How fast the integrators bleed in ground contact: e-folding time, s.
pub const GROUND_BLEED_TIME: f64 = 0.2;

/// The factor an integrator keeps over `dt` in ground contact.
pub fn ground_bleed(dt: f64) -> f64 {
    (-dt.max(0.0) / GROUND_BLEED_TIME).exp()
}

/// One integrator of a controller and the bound it is clamped to (for the envelope's checks and
/// the logs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Integrator {
    pub name: &'static str,
    pub value: f64,
    pub bound: f64,
}

/// Every controller: from state and setpoint to thrust and torques.
pub trait Controller: Send {
    /// One control step of `dt` seconds. `state` in SI units (NED, FRD); returns u1 in N and
    /// torques in N·m about the body axes.
    fn update(&mut self, state: &VehicleState, setpoint: &Setpoint, dt: f64) -> ThrustTorque;
    /// What the mixer could not do last step, for anti-windup.
    fn saturation(&mut self, _saturation: &Saturation) {}
    /// Forget integrators and filters (on arming).
    fn reset(&mut self);
    /// The collective (N, as the mixer counts it) that the hover-thrust estimator finds carries
    /// the weight. Controllers scale their thrust by it over the model's m·g, so that a thrust or
    /// mass error of the vehicle model leaves no offset; m·g until called.
    fn set_hover_thrust(&mut self, _thrust: f64) {}
    /// A name for logs.
    fn name(&self) -> &'static str;
    /// Every integrator with its bound (|value| never exceeds it).
    fn integrators(&self) -> Vec<Integrator>;
}

/// Bisection between `ok`, where `fits` holds, and `bad`, where it does not (`fits` holds on
/// the side of `ok` and not beyond some point), for `iterations` halvings: the last value found
/// to fit.
pub fn bisect_fitting(
    mut ok: f64,
    mut bad: f64,
    iterations: u32,
    fits: impl Fn(f64) -> bool,
) -> f64 {
    for _ in 0..iterations {
        let mid = 0.5 * (ok + bad);
        if fits(mid) {
            ok = mid;
        } else {
            bad = mid;
        }
    }
    ok
}

/// Wraps an angle into (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let mut x =
        (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
    if x <= -std::f64::consts::PI {
        x += 2.0 * std::f64::consts::PI;
    }
    x
}
