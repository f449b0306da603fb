//! Mode changes by SET_MODE / DO_SET_MODE, DO_REPOSITION, DO_CHANGE_SPEED and DO_SET_HOME: each
//! refusal says why (a STATUSTEXT and the Outcome's text).

use super::inputs::{HomeRequest, Reposition};
use super::manual::heading;
use super::trajectory::Trajectory;
use super::{Commander, FlightMode, Outcome, Request};
use crate::control::VehicleState;
use crate::estimation::EstimatorStatus;
use crate::model::geodesy::GeoPoint;

/// A position the modes can fly on: an origin and a GPS fix (the estimator's "converged" is the
/// arming check's stricter bar; in flight its variance breathes above it).
pub(super) fn position_valid(status: &EstimatorStatus, origin: Option<GeoPoint>) -> bool {
    origin.is_some() && (status.position_ok || status.gps_ok)
}

impl Commander {
    pub(super) fn refuse(&mut self, prefix: &str, why: &str, temporarily: bool) -> Outcome {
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
            FlightMode::Mission => self.mission_start(None, state, status, origin),
            FlightMode::Position | FlightMode::Altitude => {
                if self.mode == mode {
                    return Outcome::Accepted;
                }
                if mode == FlightMode::Position && !position_valid(status, origin) {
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
                if self.offboard.needs_position() && !position_valid(status, origin) {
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
        let Some(o) = origin.filter(|_| position_valid(status, origin)) else {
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
        if let Err(e) = self.envelope_check(&target, state) {
            return self.refuse("Reposition", &e.to_string(), false);
        }
        let mut limits = self.auto_limits();
        if let Some(v) = r.ground_speed.filter(|v| v.is_finite() && *v > 0.0) {
            limits.horizontal_speed = v.min(self.config.max_horizontal_speed.max(0.1));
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
        let Some(o) = origin.filter(|_| position_valid(status, origin)) else {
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

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::super::toy::{ready, Toy, DT};
    use super::super::{CommanderConfig, LandedState, ManualInput, OffboardSetpoint};
    use super::*;

    fn goto(north: f64, east: f64, height: f64, change_mode: bool) -> Request {
        let p = GeoPoint::default().offset(&Vector3::new(north, east, -height));
        Request::Reposition(Reposition {
            latitude: Some(p.latitude),
            longitude: Some(p.longitude),
            altitude: Some(p.altitude),
            change_mode,
            ..Reposition::default()
        })
    }

    #[test]
    fn every_mode_drives_the_heartbeat_and_the_landed_state() {
        use super::super::px4_mode::*;
        for (mode, main, sub) in [
            (FlightMode::Position, MAIN_POSCTL, 0),
            (FlightMode::Altitude, MAIN_ALTCTL, 0),
            (FlightMode::Offboard, MAIN_OFFBOARD, 0),
            (FlightMode::ReturnToLaunch, MAIN_AUTO, SUB_RTL),
            (FlightMode::Mission, MAIN_AUTO, SUB_MISSION),
            (FlightMode::Hold, MAIN_AUTO, SUB_LOITER),
        ] {
            assert_eq!(mode.custom_mode(), custom_mode(main, sub));
            assert_eq!(FlightMode::from_px4(main, sub), Some(mode));
        }
        let mut c = Commander::default();
        let mut toy = Toy::on_ground();
        assert_eq!(c.landed_state(), LandedState::OnGround);
        toy.handle(&mut c, Request::Takeoff { altitude: None });
        toy.handle(&mut c, Request::Arm { force: false });
        assert_eq!(c.landed_state(), LandedState::Takeoff);
        toy.run(&mut c, 30.0, |c, _| c.mode == FlightMode::Hold);
        assert_eq!(c.landed_state(), LandedState::InAir);
        // POSCTL in the air is in the air
        c.manual.receive(
            ManualInput {
                throttle: 0.5,
                ..Default::default()
            },
            c.time,
        );
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Position)),
            Outcome::Accepted
        );
        toy.run(&mut c, 0.1, |_, _| false);
        assert_eq!(c.landed_state(), LandedState::InAir);
        toy.handle(&mut c, Request::Land);
        toy.run(&mut c, 0.1, |_, _| false);
        assert_eq!(c.landed_state(), LandedState::Landing);
    }

    #[test]
    fn mission_is_refused_until_there_is_one() {
        let mut c = Commander::default();
        let toy = Toy::on_ground();
        let out = toy.handle(&mut c, Request::SetMode(FlightMode::Mission));
        assert_eq!(out, Outcome::Denied("no mission".into()));
        assert_eq!(c.messages.last().unwrap(), "Mission denied: no mission");
        let out = toy.handle(&mut c, Request::MissionStart { first: None });
        assert!(matches!(out, Outcome::Denied(w) if w.contains("no mission")));
        assert_eq!(c.mode, FlightMode::Hold);
    }

    #[test]
    fn takeoff_param7_below_home_is_a_height_above_home() {
        let mut c = Commander::default();
        let mut toy = Toy::on_ground();
        // MAVProxy's `takeoff 10`
        let out = toy.handle(
            &mut c,
            Request::Takeoff {
                altitude: Some(10.0),
            },
        );
        assert_eq!(out, Outcome::Accepted);
        assert!(
            c.messages
                .iter()
                .any(|m| m == "Takeoff: 10.0 m read as height above home"),
            "{:?}",
            c.messages
        );
        toy.handle(&mut c, Request::Arm { force: false });
        toy.run(&mut c, 30.0, |c, _| c.mode == FlightMode::Hold);
        assert!((toy.state.position.z + 10.0).abs() < 1e-6);
        // QGC's AMSL altitude is AMSL, and said so
        let out = toy.handle(
            &mut c,
            Request::Takeoff {
                altitude: Some(488.0 + 15.0),
            },
        );
        assert_eq!(out, Outcome::Accepted);
        assert!(c
            .messages
            .iter()
            .any(|m| m.starts_with("Takeoff to 503.0 m AMSL")));
        toy.run(&mut c, 30.0, |c, _| c.mode == FlightMode::Hold);
        assert!((toy.state.position.z + 15.0).abs() < 1e-6);
        // an over-the-limit relative one is still checked
        let out = toy.handle(
            &mut c,
            Request::Takeoff {
                altitude: Some(400.0),
            },
        );
        assert!(matches!(out, Outcome::Denied(w) if w.contains("GF_MAX_VER_DIST")));
    }

    #[test]
    fn reposition_flies_there_in_hold_and_pause_brakes_smoothly() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        assert_eq!(
            toy.handle(&mut c, goto(40.0, 30.0, 20.0, false)),
            Outcome::Accepted
        );
        assert_eq!(c.mode, FlightMode::Hold);
        let mut peak: f64 = 0.0;
        toy.run(&mut c, 5.0, |_, t| {
            peak = peak.max(t.state.velocity.xy().norm());
            false
        });
        assert!((peak - 5.0).abs() < 1e-6, "MPC_XY_CRUISE: {peak}");
        // pause (QGC: every field NaN): brake at MPC_ACC_HOR, no step, hold where it stops
        let v = toy.state.velocity;
        let expected =
            super::super::trajectory::stopping_point(&toy.state.position, &v, &c.auto_limits());
        assert_eq!(
            toy.handle(&mut c, Request::Reposition(Reposition::default())),
            Outcome::Accepted
        );
        assert!(c.messages.iter().any(|m| m == "Paused: holding"));
        let mut last = toy.state.velocity;
        toy.run(&mut c, 10.0, |_, t| {
            assert!(
                (t.state.velocity - last).norm() < 10.0 * DT,
                "a velocity step"
            );
            last = t.state.velocity;
            false
        });
        assert!(
            (toy.state.position - expected).norm() < 1e-3,
            "{} vs {expected}",
            toy.state.position
        );
        assert_eq!(toy.state.velocity, Vector3::zeros());
        // change altitude only (QGC: lat/lon NaN): the horizontal target stays
        let here = toy.state.position;
        let out = toy.handle(
            &mut c,
            Request::Reposition(Reposition {
                altitude: Some(488.0 + 25.0),
                ..Reposition::default()
            }),
        );
        assert_eq!(out, Outcome::Accepted);
        toy.run(&mut c, 30.0, |c, _| c.path.is_none());
        assert!((toy.state.position - Vector3::new(here.x, here.y, -25.0)).norm() < 1e-6);
        // a faster leg with DO_CHANGE_SPEED, and back to cruise
        assert_eq!(
            toy.handle(
                &mut c,
                Request::ChangeSpeed {
                    ground_speed: Some(8.0)
                }
            ),
            Outcome::Accepted
        );
        toy.handle(&mut c, goto(-100.0, 0.0, 25.0, false));
        let mut peak: f64 = 0.0;
        toy.run(&mut c, 60.0, |c, t| {
            peak = peak.max(t.state.velocity.xy().norm());
            c.path.is_none()
        });
        assert!((peak - 8.0).abs() < 1e-6, "{peak}");
        assert!((toy.state.position.x + 100.0).abs() < 1e-3);
        toy.handle(&mut c, Request::ChangeSpeed { ground_speed: None });
        assert_eq!(c.auto_limits().horizontal_speed, 5.0);
        // never faster than MPC_XY_VEL_MAX, or the reference would run away from the vehicle
        toy.handle(
            &mut c,
            Request::ChangeSpeed {
                ground_speed: Some(50.0),
            },
        );
        assert_eq!(c.auto_limits().horizontal_speed, 12.0);
        toy.handle(&mut c, Request::ChangeSpeed { ground_speed: None });
        // above GF_MAX_VER_DIST: denied, nothing changes
        let out = toy.handle(&mut c, goto(0.0, 0.0, 500.0, false));
        assert!(
            matches!(&out, Outcome::Denied(w) if w.contains("GF_MAX_VER_DIST")),
            "{out:?}"
        );
        assert!(c
            .messages
            .last()
            .unwrap()
            .starts_with("Reposition denied: GF_MAX_VER_DIST"));
        assert!(c.path.is_none());
    }

    #[test]
    fn reposition_outside_hold_needs_the_change_mode_flag() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        c.manual.receive(
            ManualInput {
                throttle: 0.5,
                ..Default::default()
            },
            c.time,
        );
        toy.handle(&mut c, Request::SetMode(FlightMode::Position));
        let out = toy.handle(&mut c, goto(10.0, 0.0, 10.0, false));
        assert_eq!(out, Outcome::Denied("not in Hold (POSCTL)".into()));
        assert_eq!(c.mode, FlightMode::Position);
        assert_eq!(
            toy.handle(&mut c, goto(10.0, 0.0, 10.0, true)),
            Outcome::Accepted
        );
        assert_eq!(c.mode, FlightMode::Hold);
        toy.run(&mut c, 30.0, |c, _| c.path.is_none());
        assert!((toy.state.position - Vector3::new(10.0, 0.0, -10.0)).norm() < 1e-6);
        // on the ground: refused
        let mut c = Commander::default();
        let toy = Toy::on_ground();
        toy.handle(&mut c, Request::Arm { force: false });
        assert_eq!(
            toy.handle(&mut c, goto(10.0, 0.0, 10.0, true)),
            Outcome::Denied("landed".into())
        );
    }

    #[test]
    fn set_home_here_or_at_a_point_and_never_without_a_position() {
        let mut c = Commander::default();
        let mut toy = Toy::on_ground();
        toy.state.position = Vector3::new(5.0, -3.0, 0.0);
        assert_eq!(
            toy.handle(&mut c, Request::SetHome(HomeRequest::Current)),
            Outcome::Accepted
        );
        assert_eq!(c.home, Some(toy.state.position));
        assert_eq!(c.messages.last().unwrap(), "Home set");
        let there = GeoPoint::default().offset(&Vector3::new(100.0, 50.0, -2.0));
        toy.handle(&mut c, Request::SetHome(HomeRequest::At(there)));
        assert!((c.home.unwrap() - Vector3::new(100.0, 50.0, -2.0)).norm() < 1e-6);
        assert_eq!(c.home_geo, Some(there));
        let mut c = Commander::default();
        let out = c.handle(
            Request::SetHome(HomeRequest::Current),
            &toy.state,
            &EstimatorStatus::default(),
            None,
        );
        assert!(matches!(out, Outcome::TemporarilyRejected(_)));
        assert_eq!(c.home, None);
        assert_eq!(
            c.messages.last().unwrap(),
            "Set home denied: no position estimate"
        );
    }

    fn position_setpoint(p: Vector3<f64>) -> OffboardSetpoint {
        OffboardSetpoint::Trajectory {
            position: Some(p),
            velocity: None,
            acceleration: None,
            yaw: None,
            yaw_rate: None,
        }
    }

    #[test]
    fn offboard_needs_a_live_stream_follows_it_and_holds_when_it_stops() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        let out = toy.handle(&mut c, Request::SetMode(FlightMode::Offboard));
        assert_eq!(
            out,
            Outcome::TemporarilyRejected("no setpoint stream over 2 Hz".into())
        );
        assert_eq!(
            c.messages.last().unwrap(),
            "OFFBOARD denied: no setpoint stream over 2 Hz"
        );
        // 1 Hz is not enough
        let target = Vector3::new(3.0, 4.0, -12.0);
        for _ in 0..3 {
            c.offboard.receive(position_setpoint(target), c.time);
            toy.run(&mut c, 1.0, |_, _| false);
        }
        assert!(matches!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Offboard)),
            Outcome::TemporarilyRejected(_)
        ));
        // 10 Hz is
        for _ in 0..5 {
            c.offboard.receive(position_setpoint(target), c.time);
            toy.run(&mut c, 0.1, |_, _| false);
        }
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Offboard)),
            Outcome::Accepted
        );
        assert_eq!(c.mode.custom_mode(), 393_216);
        for _ in 0..10 {
            c.offboard.receive(position_setpoint(target), c.time);
            toy.run(&mut c, 0.1, |_, _| false);
        }
        assert_eq!(toy.state.position, target);
        // silence: Hold after COM_OF_LOSS_T (1 s), said, holding where it was
        let t0 = c.time;
        toy.run(&mut c, 3.0, |c, _| c.mode != FlightMode::Offboard);
        let waited = c.time - t0;
        assert_eq!(c.mode, FlightMode::Hold);
        assert!((waited - 0.9).abs() < 0.02, "after {waited} s");
        assert_eq!(c.messages.last().unwrap(), "Offboard lost: holding");
        toy.run(&mut c, 2.0, |_, _| false);
        assert!((toy.state.position - target).norm() < 1e-9);
    }

    #[test]
    fn posctl_needs_the_joystick_flies_its_sticks_and_holds_when_it_stops() {
        let mut c = Commander::new(CommanderConfig::default());
        let mut toy = Toy::flying_at(&mut c, 10.0);
        let out = toy.handle(&mut c, Request::SetMode(FlightMode::Position));
        assert_eq!(
            out,
            Outcome::TemporarilyRejected("no manual control input".into())
        );
        let stick = |pitch: f64, throttle: f64| ManualInput {
            pitch,
            throttle,
            ..Default::default()
        };
        c.manual.receive(stick(0.0, 0.5), c.time);
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Position)),
            Outcome::Accepted
        );
        // full forward at 25 Hz for 6 s: MPC_VEL_MANUAL north (heading 0)
        for _ in 0..150 {
            c.manual.receive(stick(1.0, 0.5), c.time);
            toy.run(&mut c, 0.04, |_, _| false);
        }
        assert!(
            (toy.state.velocity - Vector3::new(10.0, 0.0, 0.0)).norm() < 1e-6,
            "{}",
            toy.state.velocity
        );
        assert!((toy.state.position.z + 10.0).abs() < 1e-9);
        // centred: brakes and holds
        for _ in 0..150 {
            c.manual.receive(stick(0.0, 0.5), c.time);
            toy.run(&mut c, 0.04, |_, _| false);
        }
        assert_eq!(toy.state.velocity, Vector3::zeros());
        let held = toy.state.position;
        // the joystick stops: Hold after COM_RC_LOSS_T, where it is
        toy.run(&mut c, 2.0, |_, _| false);
        assert_eq!(c.mode, FlightMode::Hold);
        assert!(c
            .messages
            .iter()
            .any(|m| m == "Manual control lost: holding"));
        assert!((toy.state.position - held).norm() < 1e-9);
    }

    #[test]
    fn altctl_and_posctl_take_off_by_throttle_and_idle_otherwise() {
        let mut c = Commander::default();
        let mut toy = Toy::on_ground();
        c.manual.receive(
            ManualInput {
                throttle: 0.5,
                ..Default::default()
            },
            c.time,
        );
        assert_eq!(
            toy.handle(&mut c, Request::SetMode(FlightMode::Altitude)),
            Outcome::Accepted
        );
        toy.handle(&mut c, Request::Arm { force: false });
        for _ in 0..25 {
            c.manual.receive(
                ManualInput {
                    throttle: 0.5,
                    ..Default::default()
                },
                c.time,
            );
            toy.run(&mut c, 0.04, |_, _| false);
        }
        assert!(toy.last.is_none(), "idle on the ground");
        assert_eq!(c.landed_state(), LandedState::OnGround);
        for _ in 0..100 {
            c.manual.receive(
                ManualInput {
                    throttle: 1.0,
                    ..Default::default()
                },
                c.time,
            );
            toy.run(&mut c, 0.04, |_, _| false);
        }
        assert!(
            toy.state.position.z < -5.0,
            "climbed to {}",
            -toy.state.position.z
        );
        assert!(!c.landed());
        assert_eq!(c.landed_state(), LandedState::InAir);
        // throttle down: descends at MPC_Z_VEL_MAX_DN, lands, disarms after COM_DISARM_LAND
        let mut landed_at = None;
        for _ in 0..500 {
            c.manual.receive(
                ManualInput {
                    throttle: 0.0,
                    ..Default::default()
                },
                c.time,
            );
            toy.run(&mut c, 0.04, |_, _| false);
            if c.landed() && landed_at.is_none() {
                landed_at = Some(c.time);
            }
            if !c.armed {
                break;
            }
        }
        assert!(!c.armed, "still armed");
        let after = c.time - landed_at.unwrap();
        assert!(
            (after - 1.0).abs() < 0.05,
            "disarmed {after} s after landing"
        );
        assert_eq!(c.messages.last().unwrap(), "Landed: disarmed");
        let _ = ready();
    }
}
