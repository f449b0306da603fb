//! Mode changes by SET_MODE / DO_SET_MODE, DO_REPOSITION, DO_CHANGE_SPEED and DO_SET_HOME: each
//! refusal says why (a STATUSTEXT and the Outcome's text).

use super::inputs::{HomeRequest, Reposition};
use super::manual::heading;
use super::trajectory::Trajectory;
use super::{altitude_limit_check, Commander, FlightMode, Outcome, Request};
use crate::control::VehicleState;
use crate::estimation::EstimatorStatus;
use crate::model::geodesy::GeoPoint;

impl Commander {
    fn refuse(&mut self, prefix: &str, why: &str, temporarily: bool) -> Outcome {
        self.say(format!("{prefix} denied: {why}"));
        if temporarily {
            Outcome::TemporarilyRejected(why.to_string())
        } else {
            Outcome::Denied(why.to_string())
        }
    }

    /// SET_MODE / DO_SET_MODE to `mode`.
    pub(super) fn set_mode_request(
        &mut self,
        mode: FlightMode,
        state: &VehicleState,
        status: &EstimatorStatus,
        origin: Option<GeoPoint>,
    ) -> Outcome {
        let name = mode.px4_name();
        match mode {
            FlightMode::Hold => self.handle(Request::Hold, state, status, origin),
            FlightMode::Land => self.handle(Request::Land, state, status, origin),
            FlightMode::ReturnToLaunch => {
                self.handle(Request::ReturnToLaunch, state, status, origin)
            }
            FlightMode::Takeoff if self.armed && !self.landed() && self.climb.is_none() => {
                // already flying: nothing to take off from, hold here
                self.handle(Request::Hold, state, status, origin)
            }
            FlightMode::Takeoff => {
                self.handle(Request::Takeoff { altitude: None }, state, status, origin)
            }
            FlightMode::Mission => self.refuse("Mission", "no mission", false),
            FlightMode::Position | FlightMode::Altitude => {
                if self.mode == mode {
                    return Outcome::Accepted;
                }
                if mode == FlightMode::Position && !status.position_ok {
                    return self.refuse(name, "no position estimate", true);
                }
                if !status.attitude_ok {
                    return self.refuse(name, "no attitude estimate", true);
                }
                if self.manual.age(self.time) > self.config.manual_loss_time {
                    return self.refuse(name, "no manual control input", true);
                }
                let (position, velocity) = self.reference(state);
                self.cancel_climb_quietly();
                self.pending_takeoff = None;
                self.set_mode(mode);
                self.manual.engage(position, velocity, heading(state));
                Outcome::Accepted
            }
            FlightMode::Offboard => {
                if self.mode == mode {
                    return Outcome::Accepted;
                }
                if !self.offboard.live(self.time) {
                    return self.refuse(name, "no setpoint stream over 2 Hz", true);
                }
                if self.offboard.needs_position() && !status.position_ok {
                    return self.refuse(name, "no position estimate", true);
                }
                self.cancel_climb_quietly();
                self.pending_takeoff = None;
                self.set_mode(mode);
                Outcome::Accepted
            }
        }
    }

    /// DO_REPOSITION: fly to the point in Hold; fields not given keep the current target; none
    /// at all is QGC's "pause" (brake and hold here).
    pub(super) fn reposition(
        &mut self,
        r: Reposition,
        state: &VehicleState,
        status: &EstimatorStatus,
        origin: Option<GeoPoint>,
    ) -> Outcome {
        let Some(o) = origin.filter(|_| status.position_ok) else {
            return self.refuse("Reposition", "no position estimate", true);
        };
        if !self.armed || self.landed() {
            return self.refuse("Reposition", "landed", false);
        }
        if !r.change_mode && self.mode != FlightMode::Hold {
            let why = format!("not in Hold ({})", self.mode.px4_name());
            return self.refuse("Reposition", &why, false);
        }
        let (position, velocity) = self.reference(state);
        let pause = r.latitude.is_none()
            && r.longitude.is_none()
            && r.altitude.is_none()
            && r.yaw.is_none();
        if pause {
            self.brake_and_hold(state);
            self.say("Paused: holding");
            return Outcome::Accepted;
        }
        let mut target = match (&self.path, self.mode) {
            (Some(p), FlightMode::Hold) => p.target(),
            (None, FlightMode::Hold) if self.climb.is_none() => self.hold_position,
            _ => position,
        };
        if let (Some(latitude), Some(longitude)) = (r.latitude, r.longitude) {
            let p = o.ned_to(&GeoPoint {
                latitude,
                longitude,
                altitude: o.altitude,
            });
            target.x = p.x;
            target.y = p.y;
        }
        if let Some(altitude) = r.altitude {
            target.z = o.altitude - altitude;
        }
        let home_z = self.home.map_or(state.position.z, |h| h.z);
        if let Err(e) = altitude_limit_check(home_z - target.z, self.config.max_altitude_above_home)
        {
            return self.refuse("Reposition", &e, false);
        }
        let mut limits = self.auto_limits();
        if let Some(v) = r.ground_speed.filter(|v| v.is_finite() && *v > 0.0) {
            limits.horizontal_speed = v;
        }
        if let Some(yaw) = r.yaw {
            self.hold_yaw = yaw;
        } else if self.mode != FlightMode::Hold {
            self.hold_yaw = heading(state);
        }
        self.cancel_climb_quietly();
        self.set_mode(FlightMode::Hold);
        match &mut self.path {
            Some(p) => {
                p.set_target(target);
                p.limits = limits;
            }
            None => self.path = Some(Trajectory::new(position, velocity, target, limits)),
        }
        let distance = (target - position).xy().norm();
        self.say(format!(
            "Reposition: {distance:.0} m away, {:.1} m above home",
            home_z - target.z
        ));
        Outcome::Accepted
    }

    /// DO_CHANGE_SPEED: the auto modes' ground speed (None: MPC_XY_CRUISE again).
    pub(super) fn change_speed(&mut self, ground_speed: Option<f64>) -> Outcome {
        match ground_speed {
            Some(v) if !(v.is_finite() && v > 0.0) => {
                return self.refuse("Speed change", "speed must be positive", false)
            }
            Some(v) => {
                self.auto_speed = Some(v);
                self.say(format!("Speed set to {v:.1} m/s"));
            }
            None => {
                self.auto_speed = None;
                self.say(format!(
                    "Speed set to {:.1} m/s (MPC_XY_CRUISE)",
                    self.config.cruise_speed
                ));
            }
        }
        let limits = self.auto_limits();
        if let Some(p) = &mut self.path {
            p.limits.horizontal_speed = limits.horizontal_speed;
        }
        Outcome::Accepted
    }

    /// DO_SET_HOME: here, or at a point (converted with the origin).
    pub(super) fn set_home(
        &mut self,
        request: HomeRequest,
        state: &VehicleState,
        status: &EstimatorStatus,
        origin: Option<GeoPoint>,
    ) -> Outcome {
        let Some(o) = origin.filter(|_| status.position_ok) else {
            return self.refuse("Set home", "no position estimate", true);
        };
        let (local, geo) = match request {
            HomeRequest::Current => (state.position, o.offset(&state.position)),
            HomeRequest::At(g) => (o.ned_to(&g), g),
        };
        if !local.iter().all(|x| x.is_finite()) {
            return self.refuse("Set home", "not a position", false);
        }
        self.home = Some(local);
        self.home_geo = Some(geo);
        self.say("Home set");
        Outcome::Accepted
    }

    /// Brakes the current reference smoothly to a stop and holds there (Hold).
    pub(super) fn brake_and_hold(&mut self, state: &VehicleState) {
        let (position, velocity) = self.reference(state);
        let was_hold = self.mode == FlightMode::Hold;
        self.cancel_climb_quietly();
        self.set_mode(FlightMode::Hold);
        if !was_hold {
            self.hold_yaw = heading(state);
        }
        if !self.armed || self.landed() {
            self.path = None;
            self.hold_position = state.position;
            return;
        }
        let limits = self.auto_limits();
        let stop = super::trajectory::stopping_point(&position, &velocity, &limits);
        self.hold_position = stop;
        self.path = Some(Trajectory::new(position, velocity, stop, limits));
    }
}
