//! The PID cascade in PX4's structure: position P → velocity PID (feed-forward, anti-windup) →
//! acceleration → thrust vector and attitude setpoint (tilt limit) → attitude P on the
//! quaternion error (shortest way round) → body-rate PID (derivative on measurement,
//! integrator limits, saturation feedback) → collective thrust and torques.
//!
//! Gains carry PX4's names but SI units: the rate loop's output is an angular acceleration
//! (rad/s² per rad/s of error) turned into torque by the inertia, not a normalised torque.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use super::{Controller, Integrator, Saturation, Setpoint, ThrustTorque, VehicleState};
use crate::model::Vehicle;
use crate::params::Params;

/// Bound of the vertical velocity integrator, m/s² (half of g: with the hover-thrust estimate
/// it only trims what the estimate leaves).
pub const Z_INTEGRATOR_LIMIT: f64 = 5.0;

/// Bound of each horizontal velocity integrator, m/s².
pub const XY_INTEGRATOR_LIMIT: f64 = 3.0;

/// The cascade's gains and limits.
#[derive(Clone, Debug, PartialEq)]
pub struct PidGains {
    /// MPC_XY_P, 1/s.
    pub xy_p: f64,
    /// MPC_Z_P, 1/s.
    pub z_p: f64,
    /// MPC_XY_VEL_P_ACC, MPC_XY_VEL_I_ACC, MPC_XY_VEL_D_ACC (1/s, 1/s², 1).
    pub xy_vel_p: f64,
    pub xy_vel_i: f64,
    pub xy_vel_d: f64,
    /// MPC_Z_VEL_P_ACC, MPC_Z_VEL_I_ACC, MPC_Z_VEL_D_ACC.
    pub z_vel_p: f64,
    pub z_vel_i: f64,
    pub z_vel_d: f64,
    /// MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN, m/s.
    pub xy_vel_max: f64,
    pub z_vel_max_up: f64,
    pub z_vel_max_dn: f64,
    /// MPC_TILTMAX_AIR, rad.
    pub tilt_max: f64,
    /// MC_ROLL_P, MC_PITCH_P, MC_YAW_P, 1/s.
    pub attitude_p: Vector3<f64>,
    /// MC_ROLLRATE_P/I/D, MC_PITCHRATE_P/I/D, MC_YAWRATE_P/I/D.
    pub rate_p: Vector3<f64>,
    pub rate_i: Vector3<f64>,
    pub rate_d: Vector3<f64>,
    /// MC_ROLLRATE_MAX (roll and pitch), MC_YAWRATE_MAX, rad/s.
    pub roll_rate_max: f64,
    pub yaw_rate_max: f64,
    /// Limit of each rate integrator, rad/s² (MC_RR_INT_LIM in SI).
    pub rate_integrator_limit: f64,
    /// Outer (position and velocity) loop period, s.
    pub outer_period: f64,
}

impl PidGains {
    /// The gains the parameters hold (PX4's names, SI units).
    pub fn from_params(p: &Params) -> Self {
        let g = |n: &str| p.get(n) as f64;
        Self {
            xy_p: g("MPC_XY_P"),
            z_p: g("MPC_Z_P"),
            xy_vel_p: g("MPC_XY_VEL_P_ACC"),
            xy_vel_i: g("MPC_XY_VEL_I_ACC"),
            xy_vel_d: g("MPC_XY_VEL_D_ACC"),
            z_vel_p: g("MPC_Z_VEL_P_ACC"),
            z_vel_i: g("MPC_Z_VEL_I_ACC"),
            z_vel_d: g("MPC_Z_VEL_D_ACC"),
            xy_vel_max: g("MPC_XY_VEL_MAX"),
            z_vel_max_up: g("MPC_Z_VEL_MAX_UP"),
            z_vel_max_dn: g("MPC_Z_VEL_MAX_DN"),
            tilt_max: g("MPC_TILTMAX_AIR").to_radians(),
            attitude_p: Vector3::new(g("MC_ROLL_P"), g("MC_PITCH_P"), g("MC_YAW_P")),
            rate_p: Vector3::new(g("MC_ROLLRATE_P"), g("MC_PITCHRATE_P"), g("MC_YAWRATE_P")),
            rate_i: Vector3::new(g("MC_ROLLRATE_I"), g("MC_PITCHRATE_I"), g("MC_YAWRATE_I")),
            rate_d: Vector3::new(g("MC_ROLLRATE_D"), g("MC_PITCHRATE_D"), g("MC_YAWRATE_D")),
            roll_rate_max: g("MC_ROLLRATE_MAX").to_radians(),
            yaw_rate_max: g("MC_YAWRATE_MAX").to_radians(),
            rate_integrator_limit: 20.0,
            outer_period: 1.0 / g("KES_POS_RATE"),
        }
    }
}

impl Default for PidGains {
    /// The parameter table's defaults.
    fn default() -> Self {
        Self::from_params(&Params::default())
    }
}

/// The attitude whose body z axis is `body_z` (world NED) and whose heading is `yaw`.
pub fn attitude_from_thrust_direction(body_z: &Vector3<f64>, yaw: f64) -> UnitQuaternion<f64> {
    let z = body_z.normalize();
    let y_c = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
    let mut x = y_c.cross(&z);
    if x.norm() < 1e-6 {
        // thrust horizontal along the heading's y: any x in the plane will do
        x = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    }
    let x = x.normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    UnitQuaternion::from_rotation_matrix(&r)
}

/// Body rates that turn `attitude` toward `setpoint` the short way: gain × rotation vector of
/// q⁻¹·q_sp, in body axes.
pub fn attitude_error(
    attitude: &UnitQuaternion<f64>,
    setpoint: &UnitQuaternion<f64>,
) -> Vector3<f64> {
    let e = attitude.inverse() * setpoint;
    let mut q = *e.quaternion();
    if q.w < 0.0 {
        q = -q;
    }
    let v = q.imag();
    let s = v.norm();
    if s < 1e-12 {
        return Vector3::zeros();
    }
    let angle = 2.0 * s.atan2(q.w);
    v / s * angle
}

/// The body-rate PID with derivative on measurement and clamped, saturation-aware integrators.
#[derive(Clone, Debug, Default)]
pub struct RateController {
    integral: Vector3<f64>,
    last_rates: Option<Vector3<f64>>,
    filtered_accel: Vector3<f64>,
    saturation: Saturation,
}

impl RateController {
    /// Torque (N·m) for `rates_sp` given measured `rates`, with the inertia `j` and the
    /// gyroscopic feed-forward ω×Jω.
    pub fn update(
        &mut self,
        gains: &PidGains,
        j: &Vector3<f64>,
        rates: &Vector3<f64>,
        rates_sp: &Vector3<f64>,
        dt: f64,
    ) -> Vector3<f64> {
        self.update_on(gains, j, rates, rates_sp, false, dt)
    }

    /// `update`, told whether the vehicle is in ground contact (the ground holds the attitude:
    /// the integrators bleed instead of winding against it).
    pub fn update_on(
        &mut self,
        gains: &PidGains,
        j: &Vector3<f64>,
        rates: &Vector3<f64>,
        rates_sp: &Vector3<f64>,
        ground_contact: bool,
        dt: f64,
    ) -> Vector3<f64> {
        let error = rates_sp - rates;
        // derivative of the measurement, low-passed at ~30 Hz
        let accel = match self.last_rates {
            Some(last) if dt > 0.0 => (rates - last) / dt,
            _ => Vector3::zeros(),
        };
        self.last_rates = Some(*rates);
        let alpha = (dt / (dt + 1.0 / (2.0 * std::f64::consts::PI * 30.0))).clamp(0.0, 1.0);
        self.filtered_accel += (accel - self.filtered_accel) * alpha;
        if ground_contact {
            self.integral *= super::ground_bleed(dt);
        }
        for axis in 0..3 {
            if ground_contact {
                break;
            }
            let step = gains.rate_i[axis] * error[axis] * dt;
            // stop integrating toward the side the mixer could not deliver
            let blocked = (step > 0.0 && self.saturation.positive[axis])
                || (step < 0.0 && self.saturation.negative[axis]);
            if !blocked {
                self.integral[axis] = (self.integral[axis] + step)
                    .clamp(-gains.rate_integrator_limit, gains.rate_integrator_limit);
            }
        }
        let angular_accel = gains.rate_p.component_mul(&error) + self.integral
            - gains.rate_d.component_mul(&self.filtered_accel);
        j.component_mul(&angular_accel) + rates.cross(&j.component_mul(rates))
    }

    pub fn set_saturation(&mut self, s: &Saturation) {
        self.saturation = *s;
    }

    /// The three rate integrators (roll, pitch, yaw), rad/s².
    pub fn integral(&self) -> Vector3<f64> {
        self.integral
    }

    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

/// The whole cascade.
#[derive(Clone, Debug)]
pub struct PidCascade {
    pub gains: PidGains,
    mass: f64,
    gravity: f64,
    inertia: Vector3<f64>,
    /// The collective (N, as the mixer counts it) that carries the weight (the estimator's).
    hover_thrust: f64,
    velocity_integral: Vector3<f64>,
    last_velocity: Option<Vector3<f64>>,
    outer_elapsed: f64,
    /// The outer loop's last outputs, held between its runs.
    thrust_vector: Vector3<f64>,
    attitude_setpoint: UnitQuaternion<f64>,
    rate: RateController,
    saturation: Saturation,
    horizontal_limited: bool,
    /// The last setpoint's ground contact (the rate loop runs outside `outer`).
    ground_contact: bool,
}

impl PidCascade {
    pub fn new(vehicle: &Vehicle, gains: PidGains) -> Self {
        Self {
            gains,
            mass: vehicle.mass,
            gravity: vehicle.gravity,
            inertia: Vector3::from(vehicle.inertia),
            hover_thrust: vehicle.mass * vehicle.gravity,
            velocity_integral: Vector3::zeros(),
            last_velocity: None,
            outer_elapsed: f64::INFINITY,
            thrust_vector: Vector3::new(0.0, 0.0, -vehicle.mass * vehicle.gravity),
            attitude_setpoint: UnitQuaternion::identity(),
            rate: RateController::default(),
            saturation: Saturation::default(),
            horizontal_limited: false,
            ground_contact: false,
        }
    }

    /// Position and velocity loops: the thrust vector (world NED, N) and attitude setpoint.
    fn outer(&mut self, state: &VehicleState, sp: &Setpoint, dt: f64) {
        let g = &self.gains;
        // position P → velocity setpoint, limited
        let pos_err = sp.position - state.position;
        let mut vel_sp =
            Vector3::new(g.xy_p * pos_err.x, g.xy_p * pos_err.y, g.z_p * pos_err.z) + sp.velocity;
        if let Some(vz) = sp.vertical_velocity {
            vel_sp.z = vz;
        }
        let xy = vel_sp.xy();
        if xy.norm() > g.xy_vel_max {
            let s = g.xy_vel_max / xy.norm();
            vel_sp.x *= s;
            vel_sp.y *= s;
        }
        vel_sp.z = vel_sp.z.clamp(-g.z_vel_max_up, g.z_vel_max_dn);
        // velocity PID → acceleration setpoint; D on the measured velocity
        let vel_err = vel_sp - state.velocity;
        let accel_meas = match self.last_velocity {
            Some(v) if dt > 0.0 => (state.velocity - v) / dt,
            _ => Vector3::zeros(),
        };
        self.last_velocity = Some(state.velocity);
        let p = Vector3::new(g.xy_vel_p, g.xy_vel_p, g.z_vel_p);
        let i = Vector3::new(g.xy_vel_i, g.xy_vel_i, g.z_vel_i);
        let d = Vector3::new(g.xy_vel_d, g.xy_vel_d, g.z_vel_d);
        // plus the reference's acceleration feed-forward (trajectories, offboard, ALTCTL); alone
        // when the loops step aside
        let accel_sp = if sp.feed_forward_only {
            sp.acceleration
        } else {
            p.component_mul(&vel_err) + self.velocity_integral - d.component_mul(&accel_meas)
                + sp.acceleration
        };
        // thrust vector F = m(a − g), at least 10 % of the weight upward, tilt-limited; in the
        // mixer's newtons the mass is the estimated hover thrust over g (PX4's normalisation by
        // MPC_THR_HOVER), so a thrust or mass error of the model leaves the loop gains as tuned
        let effective_mass = self.hover_thrust / self.gravity;
        let mut force = (accel_sp - Vector3::new(0.0, 0.0, self.gravity)) * effective_mass;
        let min_up = 0.1 * self.hover_thrust;
        // the floor on the collective is a saturation too: integrating further down there
        // would only wind (a target below the ground)
        let at_floor = force.z > -min_up;
        force.z = force.z.min(-min_up);
        let max_xy = -force.z * g.tilt_max.tan();
        let f_xy = force.xy().norm();
        self.horizontal_limited = f_xy > max_xy;
        if self.horizontal_limited {
            force.x *= max_xy / f_xy;
            force.y *= max_xy / f_xy;
        }
        // anti-windup: integrate only where the output was not limited, and only near the
        // setpoint (a manoeuvre's large errors are the proportional term's to remove)
        let step = i.component_mul(&vel_err) * dt;
        if sp.ground_contact {
            // pressed into the ground: nothing to integrate, what was integrated bleeds
            self.velocity_integral *= super::ground_bleed(dt);
        } else if !self.horizontal_limited && vel_err.xy().norm() < 0.5 && !sp.feed_forward_only {
            let limit = XY_INTEGRATOR_LIMIT;
            self.velocity_integral.x = (self.velocity_integral.x + step.x).clamp(-limit, limit);
            self.velocity_integral.y = (self.velocity_integral.y + step.y).clamp(-limit, limit);
        }
        // the vertical integrator is bounded, never frozen for good: a large error is
        // integrated at a bounded rate (as if it were 0.5 m/s), so an offset that persists is
        // always removed. NED: negative step.z asks for more upward thrust
        let step_z = g.z_vel_i * vel_err.z.clamp(-0.5, 0.5) * dt;
        let z_blocked = (step_z < 0.0 && self.saturation.thrust_upper)
            || (step_z > 0.0 && (self.saturation.thrust_lower || at_floor))
            || sp.ground_contact
            // a commanded climb or descent is the feed-forward's and P's: the drag it meets
            // must not wind into the hover integrator (it would overshoot at the top)
            || sp.velocity.z.abs() > 0.1
            || sp.feed_forward_only;
        if !z_blocked {
            self.velocity_integral.z =
                (self.velocity_integral.z + step_z).clamp(-Z_INTEGRATOR_LIMIT, Z_INTEGRATOR_LIMIT);
        }
        self.thrust_vector = force;
        self.attitude_setpoint = attitude_from_thrust_direction(&(-force), sp.yaw);
    }

    /// The attitude setpoint of the last outer-loop run.
    pub fn attitude_setpoint(&self) -> UnitQuaternion<f64> {
        self.attitude_setpoint
    }

    /// Attitude P and rate PID toward `attitude_sp`, with collective `thrust` (N).
    pub fn attitude_and_rate(
        &mut self,
        state: &VehicleState,
        attitude_sp: &UnitQuaternion<f64>,
        thrust: f64,
        dt: f64,
    ) -> ThrustTorque {
        let g = &self.gains;
        let mut rates_sp = g
            .attitude_p
            .component_mul(&attitude_error(&state.attitude, attitude_sp));
        rates_sp.x = rates_sp.x.clamp(-g.roll_rate_max, g.roll_rate_max);
        rates_sp.y = rates_sp.y.clamp(-g.roll_rate_max, g.roll_rate_max);
        rates_sp.z = rates_sp.z.clamp(-g.yaw_rate_max, g.yaw_rate_max);
        let torque = self.rate.update_on(
            g,
            &self.inertia,
            &state.body_rates,
            &rates_sp,
            self.ground_contact,
            dt,
        );
        ThrustTorque { thrust, torque }
    }

    /// The rate loop alone (for tests and acro-like use).
    pub fn rate_loop(
        &mut self,
        rates: &Vector3<f64>,
        rates_sp: &Vector3<f64>,
        dt: f64,
    ) -> Vector3<f64> {
        self.rate
            .update(&self.gains, &self.inertia, rates, rates_sp, dt)
    }
}

impl Controller for PidCascade {
    fn update(&mut self, state: &VehicleState, setpoint: &Setpoint, dt: f64) -> ThrustTorque {
        self.ground_contact = setpoint.ground_contact;
        self.outer_elapsed += dt;
        if self.outer_elapsed >= self.gains.outer_period - 1e-9 {
            let outer_dt = if self.outer_elapsed.is_finite() {
                self.outer_elapsed
            } else {
                self.gains.outer_period
            };
            self.outer(state, setpoint, outer_dt);
            self.outer_elapsed = 0.0;
        }
        // collective: the thrust vector projected on the current body z (thrust acts along −z)
        let body_z = state.attitude * Vector3::z();
        let thrust = (-self.thrust_vector.dot(&body_z)).max(0.0);
        let attitude_sp = self.attitude_setpoint;
        self.attitude_and_rate(state, &attitude_sp, thrust, dt)
    }

    fn saturation(&mut self, saturation: &Saturation) {
        self.saturation = *saturation;
        self.rate.set_saturation(saturation);
    }

    fn reset(&mut self) {
        let gains = self.gains.clone();
        let (mass, gravity, inertia) = (self.mass, self.gravity, self.inertia);
        let hover_thrust = self.hover_thrust;
        *self = Self {
            gains,
            mass,
            gravity,
            inertia,
            hover_thrust,
            velocity_integral: Vector3::zeros(),
            last_velocity: None,
            outer_elapsed: f64::INFINITY,
            thrust_vector: Vector3::new(0.0, 0.0, -hover_thrust),
            attitude_setpoint: UnitQuaternion::identity(),
            rate: RateController::default(),
            saturation: Saturation::default(),
            horizontal_limited: false,
            ground_contact: false,
        };
    }

    fn set_hover_thrust(&mut self, thrust: f64) {
        if thrust.is_finite() && thrust > 0.0 {
            self.hover_thrust = thrust;
        }
    }

    fn name(&self) -> &'static str {
        "pid"
    }

    fn integrators(&self) -> Vec<Integrator> {
        let v = self.velocity_integral;
        let r = self.rate.integral();
        let rate = self.gains.rate_integrator_limit;
        vec![
            Integrator {
                name: "velocity_x",
                value: v.x,
                bound: XY_INTEGRATOR_LIMIT,
            },
            Integrator {
                name: "velocity_y",
                value: v.y,
                bound: XY_INTEGRATOR_LIMIT,
            },
            Integrator {
                name: "velocity_z",
                value: v.z,
                bound: Z_INTEGRATOR_LIMIT,
            },
            Integrator {
                name: "roll_rate",
                value: r.x,
                bound: rate,
            },
            Integrator {
                name: "pitch_rate",
                value: r.y,
                bound: rate,
            },
            Integrator {
                name: "yaw_rate",
                value: r.z,
                bound: rate,
            },
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thrust_direction_gives_level_attitude_with_heading() {
        let q = attitude_from_thrust_direction(&Vector3::new(0.0, 0.0, 1.0), 0.7);
        let (r, p, y) = q.euler_angles();
        assert!(r.abs() < 1e-12 && p.abs() < 1e-12 && (y - 0.7).abs() < 1e-12);
        // thrust (along −z) tilted forward (north) at zero yaw: nose down, negative pitch
        let q = attitude_from_thrust_direction(&Vector3::new(-0.3, 0.0, 1.0), 0.0);
        let (r, p, _) = q.euler_angles();
        assert!(p < -0.2 && r.abs() < 1e-9);
    }

    #[test]
    fn the_acceleration_feed_forward_tilts_and_alone_when_the_loops_step_aside() {
        let v = Vehicle::draganflyer();
        let mut c = PidCascade::new(&v, PidGains::default());
        let state = VehicleState {
            position: Vector3::new(0.0, 0.0, -10.0),
            ..VehicleState::default()
        };
        // a wound velocity integrator (as after flying against drag)
        c.velocity_integral = Vector3::new(1.0, 0.0, 0.0);
        let a = Vector3::new(v.gravity * 0.1f64.tan(), 0.0, 0.0);
        let mut sp = Setpoint::hold(state.position, 0.0);
        sp.acceleration = a;
        c.outer(&state, &sp, 0.02);
        let with_loops = c.attitude_setpoint().euler_angles().1;
        assert!(
            with_loops < -0.1 - 0.05,
            "the integrator adds: {with_loops}"
        );
        sp.feed_forward_only = true;
        c.outer(&state, &sp, 0.02);
        let alone = c.attitude_setpoint().euler_angles().1;
        assert!((alone + 0.1).abs() < 1e-9, "pitch {alone}");
        assert_eq!(c.velocity_integral, Vector3::new(1.0, 0.0, 0.0), "held");
    }

    #[test]
    fn attitude_error_goes_the_short_way_round() {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.0);
        let sp = UnitQuaternion::from_euler_angles(0.0, 0.0, 170f64.to_radians());
        let e = attitude_error(&q, &sp);
        assert!((e.z - 170f64.to_radians()).abs() < 1e-9);
        let sp = UnitQuaternion::from_euler_angles(0.0, 0.0, -170f64.to_radians());
        assert!((attitude_error(&q, &sp).z + 170f64.to_radians()).abs() < 1e-9);
        // across ±180°: from 170° to −170° is +20°, not −340°
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 170f64.to_radians());
        assert!((attitude_error(&q, &sp).z - 20f64.to_radians()).abs() < 1e-9);
    }
}

#[cfg(test)]
mod loop_tests {
    //! The rate and attitude loops closed around the hover model's rotational dynamics
    //! J·ω̇ = τ − ω×Jω, with the rotors' first-order lag on the torque.
    use super::*;
    use crate::control::mixer::Mixer;

    struct Body {
        q: UnitQuaternion<f64>,
        w: Vector3<f64>,
        torque: Vector3<f64>,
        j: Vector3<f64>,
        tau_m: f64,
    }

    impl Body {
        fn new(v: &Vehicle, q: UnitQuaternion<f64>) -> Self {
            Self {
                q,
                w: Vector3::zeros(),
                torque: Vector3::zeros(),
                j: Vector3::from(v.inertia),
                tau_m: v.motor_time_constant,
            }
        }
        fn step(&mut self, command: &Vector3<f64>, dt: f64) {
            self.torque += (command - self.torque) * (dt / self.tau_m);
            let jw = self.j.component_mul(&self.w);
            self.w += (self.torque - self.w.cross(&jw)).component_div(&self.j) * dt;
            self.q *= UnitQuaternion::from_scaled_axis(self.w * dt);
        }
    }

    #[test]
    fn rate_loop_rises_within_150_ms_with_little_overshoot() {
        let v = Vehicle::draganflyer();
        for axis in 0..3 {
            let mut c = PidCascade::new(&v, PidGains::default());
            let mut b = Body::new(&v, UnitQuaternion::identity());
            let mut sp = Vector3::zeros();
            sp[axis] = 1.0;
            let dt = 0.004;
            let (mut t10, mut t90, mut peak) = (None, None, 0.0f64);
            for k in 0..500 {
                let t = k as f64 * dt;
                let tau = c.rate_loop(&b.w, &sp, dt);
                b.step(&tau, dt);
                let y = b.w[axis];
                peak = peak.max(y);
                if t10.is_none() && y >= 0.1 {
                    t10 = Some(t);
                }
                if t90.is_none() && y >= 0.9 {
                    t90 = Some(t);
                }
            }
            let rise = t90.unwrap() - t10.unwrap();
            assert!(
                rise <= 0.15,
                "axis {axis}: rise time {rise:.3} s (gains {:?})",
                c.gains.rate_p
            );
            assert!(
                peak <= 1.10,
                "axis {axis}: overshoot {:.1} %",
                (peak - 1.0) * 100.0
            );
            // the integrator's slow tail: within 2 % after 2 s
            assert!(
                (b.w[axis] - 1.0).abs() < 0.02,
                "axis {axis}: {} after 2 s",
                b.w[axis]
            );
        }
    }

    fn recover(
        initial: UnitQuaternion<f64>,
        target: UnitQuaternion<f64>,
        seconds: f64,
    ) -> (Body, f64) {
        let v = Vehicle::draganflyer();
        let mixer = Mixer::new(&v);
        let mut c = PidCascade::new(&v, PidGains::default());
        let mut b = Body::new(&v, initial);
        let mut max_error: f64 = 0.0;
        for _ in 0..(seconds / 0.004) as usize {
            let state = VehicleState {
                attitude: b.q,
                body_rates: b.w,
                ..Default::default()
            };
            let demand = c.attitude_and_rate(&state, &target, v.mass * v.gravity, 0.004);
            // through the real mixer: the torques the rotors can give
            let mixed = mixer.mix(&demand);
            c.saturation(&mixed.saturation);
            b.step(&mixed.achieved.torque, 0.004);
            max_error = max_error.max(b.q.angle_to(&target));
        }
        (b, max_error)
    }

    #[test]
    fn attitude_recovers_from_0_8_rad_on_every_axis() {
        for axis in 0..3 {
            let mut e = Vector3::zeros();
            e[axis] = 0.8;
            let initial = UnitQuaternion::from_scaled_axis(e);
            let (b, _) = recover(initial, UnitQuaternion::identity(), 3.0);
            let err = b.q.angle_to(&UnitQuaternion::identity());
            assert!(err < 0.01, "axis {axis}: {err} rad left after 3 s");
            assert!(b.w.norm() < 0.05);
        }
    }

    #[test]
    fn a_170_degree_yaw_error_is_turned_the_short_way() {
        let start = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.0);
        let target = UnitQuaternion::from_euler_angles(0.0, 0.0, 170f64.to_radians());
        // yaw authority is the rotors' drag torque alone: give it 5 s
        let (b, max_error) = recover(start, target, 5.0);
        assert!(
            b.q.angle_to(&target) < 0.01,
            "did not arrive: {}",
            b.q.angle_to(&target)
        );
        // the long way would pass 190° from the target
        assert!(
            max_error <= 170f64.to_radians() + 1e-6,
            "went the long way: {max_error}"
        );
        // and from −170° to +170° it crosses ±180°: 20°, never 340°
        let start = UnitQuaternion::from_euler_angles(0.0, 0.0, -170f64.to_radians());
        let (b, max_error) = recover(start, target, 5.0);
        assert!(b.q.angle_to(&target) < 0.01);
        assert!(max_error <= 20f64.to_radians() + 1e-6, "{max_error}");
    }
}
