//! OFFBOARD: the last setpoint a companion streamed, with its age in simulated time, turned into
//! the controller's setpoint. Engaged only with a live stream (over 2 Hz), as PX4 does.

use nalgebra::{UnitQuaternion, Vector3};

use super::inputs::OffboardSetpoint;
use crate::control::{wrap_pi, Setpoint, VehicleState};
use crate::model::Euler;

/// The stream is live (over 2 Hz) when its newest setpoint is younger than this and came this
/// soon after the one before, s...
pub const LIVE_MAX_AGE: f64 = 0.5;
/// ... or is the first of a new stream, the one before older than this, s (MAVSDK sends one
/// setpoint and asks for OFFBOARD at once, then streams at 20 Hz; PX4 accepts that).
pub const NEW_STREAM_GAP: f64 = 2.0;
/// Arrival times kept.
const KEPT: usize = 3;
/// A velocity-only setpoint's position reference is anchored once the vehicle flies within this
/// of the commanded velocity, m/s.
pub const ANCHOR_SPEED_ERROR: f64 = 0.2;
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
    /// The velocity a velocity-only stream's reference is anchored for.
    velocity_cmd: Option<Vector3<f64>>,
}

impl Offboard {
    /// A setpoint arrived at `now` (simulated s).
    pub fn receive(&mut self, setpoint: OffboardSetpoint, now: f64) {
        self.last = Some(setpoint);
        if self.arrivals.len() >= KEPT {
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
        let n = self.arrivals.len();
        if n == 0 || self.age(now) >= LIVE_MAX_AGE {
            return false;
        }
        let gap = if n >= 2 {
            self.arrivals[n - 1] - self.arrivals[n - 2]
        } else {
            f64::INFINITY
        };
        !(LIVE_MAX_AGE..=NEW_STREAM_GAP).contains(&gap)
    }

    /// Whether the last setpoint needs a position estimate (every trajectory setpoint does).
    pub fn needs_position(&self) -> bool {
        matches!(self.last, Some(OffboardSetpoint::Trajectory { .. }))
    }

    /// Entering OFFBOARD: the references start from the vehicle.
    pub fn engage(&mut self) {
        self.position_ref = None;
        self.velocity_cmd = None;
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
                        self.velocity_cmd = None;
                        Setpoint {
                            velocity: v.unwrap_or_else(Vector3::zeros),
                            ..Setpoint::hold(p, yaw)
                        }
                    }
                    (None, Some(v)) => {
                        // pure velocity control while the vehicle changes to the commanded
                        // velocity (the reference follows it: nothing pulls it back to where
                        // the change began); once it flies it, a position reference integrated
                        // from there, so that the velocity loop's errors add up to no drift
                        if self
                            .velocity_cmd
                            .is_none_or(|w| (w - v).norm() > ANCHOR_SPEED_ERROR)
                        {
                            self.position_ref = None;
                            self.velocity_cmd = Some(v);
                        }
                        let settled = (state.velocity - v).norm() < ANCHOR_SPEED_ERROR;
                        let mut p = match self.position_ref {
                            Some(p) => p + v * dt,
                            None if settled => state.position + v * dt,
                            None => {
                                return Setpoint {
                                    velocity: v,
                                    acceleration,
                                    ..Setpoint::hold(state.position, yaw)
                                }
                            }
                        };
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
                        self.velocity_cmd = None;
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
                self.velocity_cmd = None;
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
                    feed_forward_only: true,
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
        // the first setpoint of a new stream counts while fresh (MAVSDK's offboard start)
        o.receive(sp, 10.0);
        assert!(o.live(10.1));
        assert!(!o.live(10.6));
        let mut fresh = Offboard::default();
        fresh.receive(sp, 3.0);
        assert!(fresh.live(3.05));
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
        // still at rest: pure velocity control, the reference on the vehicle
        assert_eq!(sp.position, state.position);
        assert_eq!(sp.velocity, Vector3::new(2.0, 0.0, 0.0));
        // flying the velocity: anchored there, the reference moves at it, the yaw turns
        state.velocity = Vector3::new(2.0, 0.0, 0.0);
        for _ in 0..100 {
            sp = o.setpoint(&state, 0.5, 9.81, 0.01);
            state.position = sp.position;
        }
        assert!((sp.position.x - 3.0).abs() < 1e-9, "{}", sp.position.x);
        assert!((sp.yaw - 0.505).abs() < 1e-9, "{}", sp.yaw);
        // a vehicle that cannot follow: the reference stays within reach
        for _ in 0..1000 {
            sp = o.setpoint(&state, 0.5, 9.81, 0.01);
        }
        assert!(((sp.position - state.position).norm() - MAX_REFERENCE_LEAD).abs() < 1e-9);
        // from a position setpoint to a velocity while still moving: nothing pulls the vehicle
        // back to where the change came until it flies the new velocity
        o.receive(traj(Some(Vector3::new(5.0, 0.0, -5.0)), None, None), 0.5);
        o.setpoint(&state, 0.5, 9.81, 0.01);
        o.receive(traj(None, Some(Vector3::new(0.0, 1.0, 0.0)), None), 0.6);
        let mut moving = VehicleState {
            position: Vector3::new(5.0, 0.0, -5.0),
            velocity: Vector3::new(1.5, 0.0, 0.0),
            ..VehicleState::default()
        };
        let sp = o.setpoint(&moving, 0.5, 9.81, 0.01);
        assert_eq!(sp.position, moving.position);
        moving.position.x = 5.3;
        moving.velocity = Vector3::new(0.1, 0.95, 0.0);
        let sp = o.setpoint(&moving, 0.5, 9.81, 0.01);
        assert!(
            (sp.position - Vector3::new(5.3, 0.01, -5.0)).norm() < 1e-12,
            "{}",
            sp.position
        );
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
