//! OFFBOARD: the last setpoint a companion streamed, with its age in simulated time, turned into
//! the controller's setpoint. Engaged only with a live stream (over 2 Hz), as PX4 does.

use nalgebra::{UnitQuaternion, Vector3};

use super::inputs::OffboardSetpoint;
use crate::control::{wrap_pi, Setpoint, VehicleState};
use crate::model::Euler;

/// The stream is live when its last [`LIVE_COUNT`] setpoints came within this, s (over 2 Hz)...
pub const LIVE_WINDOW: f64 = 1.0;
pub const LIVE_COUNT: usize = 3;
/// ... and the newest is younger than this, s.
pub const LIVE_MAX_AGE: f64 = 0.5;
/// A velocity-only setpoint's integrated position stays this close to the vehicle, m (a
/// velocity it cannot reach must not wind the reference away).
pub const MAX_REFERENCE_LEAD: f64 = 2.0;

#[derive(Clone, Debug, Default)]
pub struct Offboard {
    pub last: Option<OffboardSetpoint>,
    /// Arrival times of the last setpoints, newest last, s.
    arrivals: Vec<f64>,
    /// The position a velocity-only setpoint integrates.
    position_ref: Option<Vector3<f64>>,
    yaw_ref: Option<f64>,
}

impl Offboard {
    /// A setpoint arrived at `now` (simulated s).
    pub fn receive(&mut self, setpoint: OffboardSetpoint, now: f64) {
        self.last = Some(setpoint);
        if self.arrivals.len() >= LIVE_COUNT {
            self.arrivals.remove(0);
        }
        self.arrivals.push(now);
    }

    /// Seconds since the last setpoint (infinite without one).
    pub fn age(&self, now: f64) -> f64 {
        self.arrivals.last().map_or(f64::INFINITY, |t| now - t)
    }

    /// Whether the stream runs faster than 2 Hz now.
    pub fn live(&self, now: f64) -> bool {
        self.arrivals.len() >= LIVE_COUNT
            && self.age(now) < LIVE_MAX_AGE
            && self.arrivals[self.arrivals.len() - 1] - self.arrivals[0] < LIVE_WINDOW
    }

    /// Whether the last setpoint needs a position estimate (every trajectory setpoint does).
    pub fn needs_position(&self) -> bool {
        matches!(self.last, Some(OffboardSetpoint::Trajectory { .. }))
    }

    /// Entering OFFBOARD: the references start from the vehicle.
    pub fn engage(&mut self) {
        self.position_ref = None;
        self.yaw_ref = None;
    }

    /// The controller's setpoint for the last offboard setpoint. `hover_thrust` is the hover
    /// thrust over the maximum (the unit of SET_ATTITUDE_TARGET's thrust), `gravity` m/s².
    pub fn setpoint(
        &mut self,
        state: &VehicleState,
        hover_thrust: f64,
        gravity: f64,
        dt: f64,
    ) -> Setpoint {
        let yaw_now = Euler::from_quaternion(&state.attitude).yaw;
        let yaw_ref = *self.yaw_ref.get_or_insert(yaw_now);
        let Some(last) = self.last else {
            let p = *self.position_ref.get_or_insert(state.position);
            return Setpoint::hold(p, yaw_ref);
        };
        match last {
            OffboardSetpoint::Trajectory {
                position,
                velocity,
                acceleration,
                yaw,
                yaw_rate,
            } => {
                let yaw = match (yaw, yaw_rate) {
                    (Some(y), _) => y,
                    (None, Some(r)) => wrap_pi(yaw_ref + r * dt),
                    (None, None) => yaw_ref,
                };
                self.yaw_ref = Some(yaw);
                let accelerating = acceleration.is_some();
                let acceleration = acceleration.unwrap_or_else(Vector3::zeros);
                let mut sp = match (position, velocity) {
                    (Some(p), v) => {
                        self.position_ref = None;
                        Setpoint {
                            velocity: v.unwrap_or_else(Vector3::zeros),
                            ..Setpoint::hold(p, yaw)
                        }
                    }
                    (None, Some(v)) => {
                        // a position reference integrated from where the vehicle is, so that
                        // the velocity loop's errors do not add up to a drift
                        let mut p = self.position_ref.unwrap_or(state.position) + v * dt;
                        let lead = p - state.position;
                        if lead.norm() > MAX_REFERENCE_LEAD {
                            p = state.position + lead * (MAX_REFERENCE_LEAD / lead.norm());
                        }
                        self.position_ref = Some(p);
                        Setpoint {
                            velocity: v,
                            ..Setpoint::hold(p, yaw)
                        }
                    }
                    (None, None) if accelerating => {
                        // acceleration only: the feedback follows the vehicle
                        self.position_ref = None;
                        Setpoint {
                            velocity: state.velocity,
                            ..Setpoint::hold(state.position, yaw)
                        }
                    }
                    (None, None) => {
                        let p = *self.position_ref.get_or_insert(state.position);
                        Setpoint::hold(p, yaw)
                    }
                };
                sp.acceleration = acceleration;
                sp
            }
            OffboardSetpoint::Attitude {
                attitude,
                body_rates,
                thrust,
            } => {
                self.position_ref = None;
                let q = match (attitude, body_rates) {
                    (Some(q), _) => q,
                    // rates only: level, turning at the commanded yaw rate
                    (None, rates) => UnitQuaternion::from_euler_angles(
                        0.0,
                        0.0,
                        wrap_pi(yaw_ref + rates.map_or(0.0, |r| r.z) * dt),
                    ),
                };
                let yaw = Euler::from_quaternion(&q).yaw;
                self.yaw_ref = Some(yaw);
                // the specific force along the commanded body z, thrust relative to hover;
                // the feedback references follow the vehicle, so only this acts
                let specific = thrust.max(0.0) / hover_thrust.max(0.05) * gravity;
                let acceleration =
                    q * Vector3::new(0.0, 0.0, -specific) + Vector3::new(0.0, 0.0, gravity);
                Setpoint {
                    velocity: state.velocity,
                    acceleration,
                    ..Setpoint::hold(state.position, yaw)
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(
        position: Option<Vector3<f64>>,
        velocity: Option<Vector3<f64>>,
        yaw_rate: Option<f64>,
    ) -> OffboardSetpoint {
        OffboardSetpoint::Trajectory {
            position,
            velocity,
            acceleration: None,
            yaw: None,
            yaw_rate,
        }
    }

    #[test]
    fn the_stream_is_live_above_2_hz_only() {
        let mut o = Offboard::default();
        let sp = traj(Some(Vector3::zeros()), None, None);
        assert!(!o.live(0.0));
        for t in [0.0, 0.6, 1.2, 1.8] {
            o.receive(sp, t);
        }
        assert!(!o.live(1.8), "1.7 Hz");
        let mut o = Offboard::default();
        for k in 0..5 {
            o.receive(sp, k as f64 * 0.1);
        }
        assert!(o.live(0.45));
        assert!(!o.live(1.0), "stopped");
        assert!((o.age(1.0) - 0.6).abs() < 1e-12);
    }

    #[test]
    fn a_velocity_setpoint_integrates_a_position_from_the_vehicle() {
        let mut o = Offboard::default();
        o.receive(
            traj(None, Some(Vector3::new(2.0, 0.0, 0.0)), Some(0.5)),
            0.0,
        );
        o.engage();
        let mut state = VehicleState {
            position: Vector3::new(1.0, 1.0, -5.0),
            ..VehicleState::default()
        };
        let mut sp = o.setpoint(&state, 0.5, 9.81, 0.01);
        assert!((sp.position - Vector3::new(1.02, 1.0, -5.0)).norm() < 1e-12);
        assert_eq!(sp.velocity, Vector3::new(2.0, 0.0, 0.0));
        // a vehicle that follows it: the reference moves at the velocity, the yaw turns
        for _ in 0..99 {
            state.position = sp.position;
            sp = o.setpoint(&state, 0.5, 9.81, 0.01);
        }
        assert!((sp.position.x - 3.0).abs() < 1e-9, "{}", sp.position.x);
        assert!((sp.yaw - 0.5).abs() < 1e-9);
        // a vehicle that cannot follow: the reference stays within reach
        for _ in 0..1000 {
            sp = o.setpoint(&state, 0.5, 9.81, 0.01);
        }
        assert!(((sp.position - state.position).norm() - MAX_REFERENCE_LEAD).abs() < 1e-9);
        // a position setpoint wins, with its velocity feed-forward
        o.receive(
            traj(
                Some(Vector3::new(5.0, 0.0, -3.0)),
                Some(Vector3::new(0.0, 1.0, 0.0)),
                None,
            ),
            1.0,
        );
        let sp = o.setpoint(&state, 0.5, 9.81, 0.01);
        assert_eq!(sp.position, Vector3::new(5.0, 0.0, -3.0));
        assert_eq!(sp.velocity, Vector3::new(0.0, 1.0, 0.0));
    }

    #[test]
    fn an_attitude_setpoint_is_an_acceleration_along_the_commanded_body_z() {
        let mut o = Offboard::default();
        let state = VehicleState {
            position: Vector3::new(1.0, 2.0, -3.0),
            velocity: Vector3::new(0.5, 0.0, 0.1),
            ..VehicleState::default()
        };
        // hover thrust, level: no acceleration
        o.receive(
            OffboardSetpoint::Attitude {
                attitude: Some(UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0)),
                body_rates: None,
                thrust: 0.4,
            },
            0.0,
        );
        let sp = o.setpoint(&state, 0.4, 9.81, 0.01);
        assert!(sp.acceleration.norm() < 1e-9, "{}", sp.acceleration);
        assert_eq!((sp.position, sp.velocity), (state.position, state.velocity));
        assert!((sp.yaw - 1.0).abs() < 1e-12);
        // pitched 0.2 rad nose down at hover thrust / cos: forward at g·tan(0.2), no climb
        let pitch = -0.2f64;
        o.receive(
            OffboardSetpoint::Attitude {
                attitude: Some(UnitQuaternion::from_euler_angles(0.0, pitch, 0.0)),
                body_rates: None,
                thrust: 0.4 / pitch.cos(),
            },
            0.1,
        );
        let sp = o.setpoint(&state, 0.4, 9.81, 0.01);
        assert!(
            (sp.acceleration.x - 9.81 * 0.2f64.tan()).abs() < 1e-9,
            "{}",
            sp.acceleration
        );
        assert!(sp.acceleration.z.abs() < 1e-9);
        // more thrust, level: climbs (NED up is −z)
        o.receive(
            OffboardSetpoint::Attitude {
                attitude: Some(UnitQuaternion::identity()),
                body_rates: None,
                thrust: 0.6,
            },
            0.2,
        );
        assert!((o.setpoint(&state, 0.4, 9.81, 0.01).acceleration.z + 0.5 * 9.81).abs() < 1e-9);
    }
}
