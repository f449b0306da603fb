//! POSCTL and ALTCTL from the virtual joystick (MANUAL_CONTROL): sticks to velocities (POSCTL)
//! or to tilt (ALTCTL), throttle to a climb rate, yaw stick to a yaw rate. The references move
//! within the acceleration limits, so centred sticks brake smoothly and hold.

use nalgebra::Vector3;

use super::inputs::ManualInput;
use crate::control::{wrap_pi, Setpoint, VehicleState};
use crate::model::Euler;

/// Stick deflections below this count as centred (the rest is rescaled to 0..1).
pub const DEADZONE: f64 = 0.05;
/// The tilt at full stick in ALTCTL (PX4's MPC_MAN_TILT_MAX default), rad.
pub const MANUAL_TILT_MAX: f64 = 35.0 * std::f64::consts::PI / 180.0;
/// The position reference stays this close to the vehicle, m.
pub const MAX_REFERENCE_LEAD: f64 = 2.0;

/// MPC_VEL_MANUAL, MPC_ACC_HOR, MPC_Z_VEL_MAX_UP/DN, MPC_MAN_Y_MAX.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ManualLimits {
    pub horizontal_speed: f64,
    pub horizontal_acceleration: f64,
    pub up_speed: f64,
    pub down_speed: f64,
    pub vertical_acceleration: f64,
    /// rad/s.
    pub yaw_rate: f64,
}

impl Default for ManualLimits {
    fn default() -> Self {
        Self {
            horizontal_speed: 10.0,
            horizontal_acceleration: 3.0,
            up_speed: 3.0,
            down_speed: 1.5,
            vertical_acceleration: 3.0,
            yaw_rate: 150f64.to_radians(),
        }
    }
}

/// A stick value with the deadzone taken out, −1..1.
pub fn shape(x: f64) -> f64 {
    let x = if x.is_finite() {
        x.clamp(-1.0, 1.0)
    } else {
        0.0
    };
    if x.abs() <= DEADZONE {
        0.0
    } else {
        x.signum() * (x.abs() - DEADZONE) / (1.0 - DEADZONE)
    }
}

#[derive(Clone, Debug, Default)]
pub struct Manual {
    pub last: Option<ManualInput>,
    received_at: Option<f64>,
    position_ref: Vector3<f64>,
    velocity_ref: Vector3<f64>,
    yaw_ref: f64,
}

impl Manual {
    pub fn receive(&mut self, input: ManualInput, now: f64) {
        self.last = Some(input);
        self.received_at = Some(now);
    }

    /// Seconds since the last input (infinite without one).
    pub fn age(&self, now: f64) -> f64 {
        self.received_at.map_or(f64::INFINITY, |t| now - t)
    }

    /// The sticks, centred when none came.
    fn sticks(&self) -> ManualInput {
        self.last.unwrap_or(ManualInput {
            throttle: 0.5,
            ..ManualInput::default()
        })
    }

    /// The climb (+) or descent (−) the throttle asks for, −1..1.
    pub fn climb_demand(&self) -> f64 {
        shape((self.sticks().throttle - 0.5) * 2.0)
    }

    /// Entering POSCTL or ALTCTL (or leaving the ground): the references start at `position`
    /// moving at `velocity`.
    pub fn engage(&mut self, position: Vector3<f64>, velocity: Vector3<f64>, yaw: f64) {
        self.position_ref = position;
        self.velocity_ref = velocity;
        self.yaw_ref = yaw;
    }

    /// The vertical reference and the yaw: throttle → climb rate, yaw stick → yaw rate.
    fn vertical_and_yaw(&mut self, limits: &ManualLimits, dt: f64) -> (f64, f64) {
        let s = self.sticks();
        let climb = self.climb_demand();
        let wanted = if climb > 0.0 {
            -climb * limits.up_speed
        } else {
            -climb * limits.down_speed
        };
        let max = limits.vertical_acceleration * dt;
        let previous = self.velocity_ref.z;
        self.velocity_ref.z += (wanted - previous).clamp(-max, max);
        self.position_ref.z += (previous + self.velocity_ref.z) * 0.5 * dt;
        self.yaw_ref = wrap_pi(self.yaw_ref + shape(s.yaw) * limits.yaw_rate * dt);
        ((self.velocity_ref.z - previous) / dt, self.yaw_ref)
    }

    /// Keeps the position reference within reach of the vehicle.
    fn bound_lead(&mut self, state: &VehicleState) {
        let lead = self.position_ref - state.position;
        if lead.norm() > MAX_REFERENCE_LEAD {
            self.position_ref = state.position + lead * (MAX_REFERENCE_LEAD / lead.norm());
        }
    }

    /// POSCTL: sticks → velocity in the heading frame up to MPC_VEL_MANUAL; centred, the
    /// reference brakes at MPC_ACC_HOR and holds where it stops.
    pub fn position_mode(
        &mut self,
        state: &VehicleState,
        limits: &ManualLimits,
        dt: f64,
    ) -> Setpoint {
        let dt = dt.max(1e-6);
        let s = self.sticks();
        let (sin, cos) = self.yaw_ref.sin_cos();
        let (fwd, right) = (shape(s.pitch), shape(s.roll));
        let mut heading = nalgebra::Vector2::new(fwd, right);
        if heading.norm() > 1.0 {
            heading /= heading.norm();
        }
        heading *= limits.horizontal_speed;
        let wanted = nalgebra::Vector2::new(
            cos * heading.x - sin * heading.y,
            sin * heading.x + cos * heading.y,
        );
        let previous = self.velocity_ref;
        let mut dv = wanted - previous.xy();
        let max = limits.horizontal_acceleration * dt;
        if dv.norm() > max {
            dv *= max / dv.norm();
        }
        self.velocity_ref.x += dv.x;
        self.velocity_ref.y += dv.y;
        self.position_ref.x += (previous.x + self.velocity_ref.x) * 0.5 * dt;
        self.position_ref.y += (previous.y + self.velocity_ref.y) * 0.5 * dt;
        let (az, yaw) = self.vertical_and_yaw(limits, dt);
        self.bound_lead(state);
        Setpoint {
            velocity: self.velocity_ref,
            acceleration: Vector3::new(dv.x / dt, dv.y / dt, az),
            ..Setpoint::hold(self.position_ref, yaw)
        }
    }

    /// ALTCTL: sticks → horizontal acceleration (tilt up to [`MANUAL_TILT_MAX`]) with no
    /// horizontal position or velocity feedback (it drifts with the wind); the altitude holds.
    pub fn altitude_mode(
        &mut self,
        state: &VehicleState,
        limits: &ManualLimits,
        gravity: f64,
        dt: f64,
    ) -> Setpoint {
        let dt = dt.max(1e-6);
        let s = self.sticks();
        let (sin, cos) = self.yaw_ref.sin_cos();
        let scale = gravity * MANUAL_TILT_MAX.tan();
        let (fwd, right) = (shape(s.pitch) * scale, shape(s.roll) * scale);
        let accel = Vector3::new(cos * fwd - sin * right, sin * fwd + cos * right, 0.0);
        self.position_ref.x = state.position.x;
        self.position_ref.y = state.position.y;
        self.velocity_ref.x = state.velocity.x;
        self.velocity_ref.y = state.velocity.y;
        let (az, yaw) = self.vertical_and_yaw(limits, dt);
        self.bound_lead(state);
        Setpoint {
            velocity: self.velocity_ref,
            acceleration: Vector3::new(accel.x, accel.y, az),
            ..Setpoint::hold(self.position_ref, yaw)
        }
    }
}

/// The heading of `state`.
pub fn heading(state: &VehicleState) -> f64 {
    Euler::from_quaternion(&state.attitude).yaw
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.04;

    fn input(pitch: f64, roll: f64, yaw: f64, throttle: f64) -> ManualInput {
        ManualInput {
            pitch,
            roll,
            yaw,
            throttle,
        }
    }

    /// Flies POSCTL for `seconds` on a vehicle that follows the reference exactly.
    fn fly(m: &mut Manual, state: &mut VehicleState, seconds: f64) -> Setpoint {
        let limits = ManualLimits::default();
        let mut sp = Setpoint::hold(state.position, 0.0);
        for _ in 0..(seconds / DT).round() as usize {
            sp = m.position_mode(state, &limits, DT);
            state.position = sp.position;
            state.velocity = sp.velocity;
        }
        sp
    }

    #[test]
    fn full_forward_stick_flies_at_mpc_vel_manual_in_the_heading_frame() {
        let mut m = Manual::default();
        let mut state = VehicleState {
            position: Vector3::new(0.0, 0.0, -10.0),
            ..VehicleState::default()
        };
        // heading east
        m.engage(
            state.position,
            Vector3::zeros(),
            std::f64::consts::FRAC_PI_2,
        );
        m.receive(input(1.0, 0.0, 0.0, 0.5), 0.0);
        let sp = fly(&mut m, &mut state, 5.0);
        assert!(
            (sp.velocity - Vector3::new(0.0, 10.0, 0.0)).norm() < 1e-9,
            "{}",
            sp.velocity
        );
        assert!((sp.position.z + 10.0).abs() < 1e-12, "altitude held");
        // half right stick: 0.5 → (0.5 − 0.05)/0.95 of the speed, to the south
        m.receive(input(0.0, 0.5, 0.0, 0.5), 5.0);
        let sp = fly(&mut m, &mut state, 5.0);
        let expected = 10.0 * 0.45 / 0.95;
        assert!(
            (sp.velocity - Vector3::new(-expected, 0.0, 0.0)).norm() < 1e-9,
            "{}",
            sp.velocity
        );
        // centred: brakes at MPC_ACC_HOR and holds
        m.receive(input(0.02, -0.03, 0.0, 0.52), 10.0);
        let before = state.position;
        let sp = fly(&mut m, &mut state, 3.0);
        assert_eq!(sp.velocity, Vector3::zeros());
        let braked = (sp.position - before).norm();
        assert!(
            (braked - expected * expected / 6.0).abs() < 0.05,
            "{braked}"
        );
        let held = fly(&mut m, &mut state, 2.0);
        assert_eq!(held.position, sp.position);
    }

    #[test]
    fn throttle_climbs_and_descends_and_the_yaw_stick_turns() {
        let mut m = Manual::default();
        let mut state = VehicleState {
            position: Vector3::new(0.0, 0.0, -10.0),
            ..VehicleState::default()
        };
        m.engage(state.position, Vector3::zeros(), 0.0);
        m.receive(input(0.0, 0.0, 1.0, 1.0), 0.0);
        let sp = fly(&mut m, &mut state, 3.0);
        assert!((sp.velocity.z + 3.0).abs() < 1e-9, "{}", sp.velocity.z);
        assert!((sp.yaw - wrap_pi(150f64.to_radians() * 3.0)).abs() < 1e-9);
        m.receive(input(0.0, 0.0, 0.0, 0.0), 3.0);
        let sp = fly(&mut m, &mut state, 3.0);
        assert!((sp.velocity.z - 1.5).abs() < 1e-9);
        assert_eq!(m.climb_demand(), -1.0);
    }

    #[test]
    fn altitude_mode_tilts_without_position_feedback() {
        let mut m = Manual::default();
        let state = VehicleState {
            position: Vector3::new(3.0, 4.0, -10.0),
            velocity: Vector3::new(1.0, 0.0, 0.0),
            ..VehicleState::default()
        };
        m.engage(state.position, Vector3::zeros(), 0.0);
        m.receive(input(1.0, 0.0, 0.0, 0.5), 0.0);
        let sp = m.altitude_mode(&state, &ManualLimits::default(), 9.81, DT);
        assert_eq!((sp.position.x, sp.position.y), (3.0, 4.0));
        assert_eq!((sp.velocity.x, sp.velocity.y), (1.0, 0.0));
        assert!((sp.acceleration.x - 9.81 * MANUAL_TILT_MAX.tan()).abs() < 1e-9);
        assert_eq!(sp.position.z, -10.0);
        // centred: no acceleration, it drifts at the speed it has
        m.receive(input(0.0, 0.0, 0.0, 0.5), 0.1);
        let sp = m.altitude_mode(&state, &ManualLimits::default(), 9.81, DT);
        assert_eq!(sp.acceleration, Vector3::zeros());
        assert_eq!(sp.velocity.x, 1.0);
    }
}
