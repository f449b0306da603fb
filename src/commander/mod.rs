//! The commander: arming and its checks, the auto modes (takeoff, hold, land) with PX4's
//! custom-mode numbers, the land detector and automatic disarm. Pure: commands and state in,
//! setpoints and messages out.

pub mod land_detector;

use nalgebra::Vector3;

use crate::control::{Setpoint, VehicleState};
use crate::estimation::EstimatorStatus;
use crate::model::geodesy::GeoPoint;
pub use land_detector::LandDetector;

/// PX4's main modes and AUTO sub-modes (custom_mode = main << 16 | sub << 24).
pub mod px4_mode {
    pub const MAIN_POSCTL: u32 = 3;
    pub const MAIN_AUTO: u32 = 4;
    pub const MAIN_OFFBOARD: u32 = 6;
    pub const SUB_TAKEOFF: u32 = 2;
    pub const SUB_LOITER: u32 = 3;
    pub const SUB_MISSION: u32 = 4;
    pub const SUB_RTL: u32 = 5;
    pub const SUB_LAND: u32 = 6;

    pub const fn custom_mode(main: u32, sub: u32) -> u32 {
        (main << 16) | (sub << 24)
    }
}

/// What the vehicle is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlightMode {
    /// AUTO.TAKEOFF: climbing to the takeoff altitude (waiting for arming if disarmed).
    Takeoff,
    /// AUTO.LOITER: holding position.
    Hold,
    /// AUTO.LAND: descending to touchdown, then disarming.
    Land,
}

impl FlightMode {
    pub fn custom_mode(&self) -> u32 {
        use px4_mode::*;
        match self {
            FlightMode::Takeoff => custom_mode(MAIN_AUTO, SUB_TAKEOFF),
            FlightMode::Hold => custom_mode(MAIN_AUTO, SUB_LOITER),
            FlightMode::Land => custom_mode(MAIN_AUTO, SUB_LAND),
        }
    }
}

/// MAV_LANDED_STATE, for EXTENDED_SYS_STATE.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LandedState {
    OnGround,
    InAir,
    Takeoff,
    Landing,
}

/// A request from a ground station, already checked for NaN and range by the link.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Request {
    Arm {
        force: bool,
    },
    Disarm {
        force: bool,
    },
    /// Altitude AMSL, m; None: home + MIS_TAKEOFF_ALT.
    Takeoff {
        altitude: Option<f64>,
    },
    Land,
    Hold,
}

/// The answer, mapped onto MAV_RESULT by the link.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Accepted,
    Denied(String),
    TemporarilyRejected(String),
}

/// Numbers the commander takes from the parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CommanderConfig {
    pub takeoff_altitude: f64,
    pub takeoff_speed: f64,
    pub takeoff_acceleration: f64,
    pub land_speed: f64,
    pub descent_speed: f64,
    pub disarm_after_land: f64,
    pub disarm_preflight: f64,
}

impl Default for CommanderConfig {
    fn default() -> Self {
        Self {
            takeoff_altitude: 2.5,
            takeoff_speed: 3.0,
            takeoff_acceleration: 3.0,
            land_speed: 0.5,
            descent_speed: 1.5,
            disarm_after_land: 1.0,
            disarm_preflight: 10.0,
        }
    }
}

/// Where the takeoff's climb reference is.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Climb {
    target_z: f64,
    z: f64,
    speed: f64,
}

#[derive(Clone, Debug)]
pub struct Commander {
    pub config: CommanderConfig,
    pub armed: bool,
    pub mode: FlightMode,
    pub land_detector: LandDetector,
    /// Home in local NED (set at arming) and as a geographic point.
    pub home: Option<Vector3<f64>>,
    pub home_geo: Option<GeoPoint>,
    hold_position: Vector3<f64>,
    hold_yaw: f64,
    pending_takeoff: Option<Option<f64>>,
    climb: Option<Climb>,
    landed_for: f64,
    armed_idle_for: f64,
    /// Messages for STATUSTEXT, taken by the link.
    pub messages: Vec<String>,
}

impl Default for Commander {
    fn default() -> Self {
        Self::new(CommanderConfig::default())
    }
}

impl Commander {
    pub fn new(config: CommanderConfig) -> Self {
        Self {
            config,
            armed: false,
            mode: FlightMode::Hold,
            land_detector: LandDetector::default(),
            home: None,
            home_geo: None,
            hold_position: Vector3::zeros(),
            hold_yaw: 0.0,
            pending_takeoff: None,
            climb: None,
            landed_for: 0.0,
            armed_idle_for: 0.0,
            messages: Vec::new(),
        }
    }

    pub fn landed(&self) -> bool {
        self.land_detector.landed
    }

    /// On the ground and not about to leave it (armed or not): the estimator may assume the
    /// vehicle does not move.
    pub fn resting(&self) -> bool {
        self.landed() && self.climb.is_none()
    }

    pub fn landed_state(&self) -> LandedState {
        match (self.landed(), self.mode) {
            (true, _) if !(self.armed && self.climb.is_some()) => LandedState::OnGround,
            (_, FlightMode::Takeoff) => LandedState::Takeoff,
            (false, FlightMode::Land) => LandedState::Landing,
            _ => LandedState::InAir,
        }
    }

    fn say(&mut self, text: impl Into<String>) {
        self.messages.push(text.into());
    }

    /// Handles a ground-station request at the current `state`.
    pub fn handle(
        &mut self,
        request: Request,
        state: &VehicleState,
        status: &EstimatorStatus,
        origin: Option<GeoPoint>,
    ) -> Outcome {
        match request {
            Request::Arm { force } => {
                if self.armed {
                    return Outcome::Accepted;
                }
                if !force {
                    let missing = status.missing();
                    if !missing.is_empty() {
                        let why = format!("Arming denied: {}", missing.join(", "));
                        self.say(why.clone());
                        return Outcome::Denied(why);
                    }
                    if !self.landed() {
                        self.say("Arming denied: not landed");
                        return Outcome::Denied("not landed".into());
                    }
                }
                self.arm(state, origin);
                Outcome::Accepted
            }
            Request::Disarm { force } => {
                if !self.armed {
                    return Outcome::Accepted;
                }
                if !force && !self.landed() {
                    self.say("Disarming denied: not landed");
                    return Outcome::Denied("not landed".into());
                }
                self.disarm("Disarmed by command");
                Outcome::Accepted
            }
            Request::Takeoff { altitude } => {
                if let (Some(alt), Some(o)) = (altitude, origin) {
                    let target_z = o.altitude - alt;
                    if target_z > state.position.z - 0.5 {
                        let why =
                            format!("Takeoff denied: {alt:.1} m AMSL is not above the vehicle");
                        self.say(why.clone());
                        return Outcome::Denied(why);
                    }
                }
                if altitude.is_some() && origin.is_none() {
                    return Outcome::TemporarilyRejected("no position yet".into());
                }
                self.mode = FlightMode::Takeoff;
                if self.armed {
                    self.start_takeoff(altitude, state, origin);
                } else {
                    self.pending_takeoff = Some(altitude);
                }
                Outcome::Accepted
            }
            Request::Land => {
                if !self.armed || self.landed() {
                    if self.armed {
                        self.mode = FlightMode::Land;
                    }
                    return Outcome::Accepted;
                }
                self.mode = FlightMode::Land;
                self.climb = None;
                self.hold_position = state.position;
                self.say("Landing");
                Outcome::Accepted
            }
            Request::Hold => {
                self.mode = FlightMode::Hold;
                self.climb = None;
                self.hold_position = state.position;
                self.hold_yaw = crate::model::Euler::from_quaternion(&state.attitude).yaw;
                Outcome::Accepted
            }
        }
    }

    /// Takes over a vehicle already flying: armed, airborne, holding `position` at `yaw` (for
    /// studies that start in the air, as the thesis's do).
    pub fn take_over_in_air(&mut self, position: Vector3<f64>, yaw: f64) {
        self.armed = true;
        self.land_detector.set_landed(false);
        self.mode = FlightMode::Hold;
        self.climb = None;
        self.hold_position = position;
        self.hold_yaw = yaw;
        if self.home.is_none() {
            self.home = Some(Vector3::new(0.0, 0.0, 0.0));
        }
    }

    fn arm(&mut self, state: &VehicleState, origin: Option<GeoPoint>) {
        self.armed = true;
        self.home = Some(state.position);
        self.home_geo = origin.map(|o| o.offset(&state.position));
        self.hold_position = state.position;
        self.hold_yaw = crate::model::Euler::from_quaternion(&state.attitude).yaw;
        self.armed_idle_for = 0.0;
        self.say("Armed");
        if let Some(altitude) = self.pending_takeoff.take() {
            self.start_takeoff(altitude, state, origin);
        }
    }

    fn disarm(&mut self, why: &str) {
        self.armed = false;
        self.climb = None;
        self.pending_takeoff = None;
        self.mode = FlightMode::Hold;
        self.say(why);
    }

    fn start_takeoff(
        &mut self,
        altitude: Option<f64>,
        state: &VehicleState,
        origin: Option<GeoPoint>,
    ) {
        let home_z = self.home.map(|h| h.z).unwrap_or(state.position.z);
        let target_z = match (altitude, origin) {
            (Some(alt), Some(o)) => o.altitude - alt,
            _ => home_z - self.config.takeoff_altitude,
        };
        self.hold_position = Vector3::new(state.position.x, state.position.y, target_z);
        self.climb = Some(Climb {
            target_z,
            z: state.position.z,
            speed: 0.0,
        });
        self.mode = FlightMode::Takeoff;
        self.say(format!("Takeoff to {:.1} m above home", home_z - target_z));
    }

    /// One step: the setpoint for the controller, or None when the motors must stay off (or
    /// idle on the ground). `thrust_ratio` is the last collective over the hover thrust.
    pub fn step(&mut self, state: &VehicleState, thrust_ratio: f64, dt: f64) -> Option<Setpoint> {
        let landed = self.land_detector.update(
            state.velocity.z,
            state.velocity.xy().norm(),
            thrust_ratio,
            dt,
        );
        if !self.armed {
            return None;
        }
        if let Some(c) = &mut self.climb {
            // a trapezoid toward the target: accelerate, cruise, brake to stop on it
            let to_go = (c.z - c.target_z).max(0.0);
            let brake = (2.0 * self.config.takeoff_acceleration * to_go).sqrt();
            let previous = c.speed;
            c.speed = (c.speed + self.config.takeoff_acceleration * dt)
                .min(self.config.takeoff_speed)
                .min(brake);
            let accel_up = (c.speed - previous) / dt.max(1e-6);
            c.z = (c.z - c.speed * dt).max(c.target_z);
            let done = c.z <= c.target_z + 1e-6;
            let (z, speed) = (c.z, c.speed);
            if done {
                self.climb = None;
                self.mode = FlightMode::Hold;
                self.say("Takeoff complete");
            }
            let mut sp = Setpoint::hold(
                Vector3::new(self.hold_position.x, self.hold_position.y, z),
                self.hold_yaw,
            );
            sp.velocity.z = if done { 0.0 } else { -speed };
            sp.acceleration.z = if done { 0.0 } else { -accel_up };
            return Some(sp);
        }
        match self.mode {
            FlightMode::Land => {
                if landed {
                    self.landed_for += dt;
                    if self.landed_for >= self.config.disarm_after_land {
                        self.landed_for = 0.0;
                        self.disarm("Landed: disarmed");
                        return None;
                    }
                } else {
                    self.landed_for = 0.0;
                }
                let height = self.home.map(|h| h.z - state.position.z).unwrap_or(0.0);
                let blend = ((height - 1.5) / 3.0).clamp(0.0, 1.0);
                let speed = self.config.land_speed
                    + (self.config.descent_speed - self.config.land_speed) * blend;
                let mut sp = Setpoint::hold(self.hold_position, self.hold_yaw);
                sp.vertical_velocity = Some(speed);
                Some(sp)
            }
            FlightMode::Hold | FlightMode::Takeoff => {
                if landed {
                    // armed on the ground without a takeoff: idle, and give up after a while
                    self.armed_idle_for += dt;
                    if self.armed_idle_for >= self.config.disarm_preflight
                        && self.config.disarm_preflight > 0.0
                    {
                        self.disarm("Disarmed: no takeoff");
                    }
                    return None;
                }
                self.armed_idle_for = 0.0;
                Some(Setpoint::hold(self.hold_position, self.hold_yaw))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ready() -> EstimatorStatus {
        EstimatorStatus {
            imu_ok: true,
            mag_ok: true,
            baro_ok: true,
            gps_ok: true,
            attitude_ok: true,
            position_ok: true,
        }
    }

    #[test]
    fn custom_modes_are_px4s() {
        assert_eq!(FlightMode::Takeoff.custom_mode(), 33_816_576);
        assert_eq!(FlightMode::Hold.custom_mode(), 50_593_792);
        assert_eq!(FlightMode::Land.custom_mode(), 100_925_440);
    }

    #[test]
    fn arming_checks_name_what_is_missing_and_force_skips_them() {
        let mut c = Commander::default();
        let status = EstimatorStatus {
            gps_ok: false,
            ..ready()
        };
        let out = c.handle(
            Request::Arm { force: false },
            &VehicleState::default(),
            &status,
            None,
        );
        assert!(
            matches!(out, Outcome::Denied(ref w) if w.contains("GPS")),
            "{out:?}"
        );
        assert!(!c.armed);
        assert_eq!(
            c.handle(
                Request::Arm { force: true },
                &VehicleState::default(),
                &status,
                None
            ),
            Outcome::Accepted
        );
        assert!(c.armed);
    }

    #[test]
    fn takeoff_before_arming_starts_on_arming_and_climbs_on_a_trapezoid() {
        let mut c = Commander::default();
        let origin = GeoPoint::default();
        let s = VehicleState::default();
        assert_eq!(
            c.handle(
                Request::Takeoff {
                    altitude: Some(origin.altitude + 10.0)
                },
                &s,
                &ready(),
                Some(origin)
            ),
            Outcome::Accepted
        );
        assert_eq!(c.mode, FlightMode::Takeoff);
        assert!(c.step(&s, 0.0, 0.004).is_none(), "disarmed: motors off");
        c.handle(Request::Arm { force: false }, &s, &ready(), Some(origin));
        let mut z = 0.0;
        let mut t: f64 = 0.0;
        let mut peak_speed: f64 = 0.0;
        while c.mode == FlightMode::Takeoff {
            let sp = c
                .step(
                    &VehicleState {
                        position: Vector3::new(0.0, 0.0, z),
                        velocity: Vector3::new(0.0, 0.0, -1.0),
                        ..s
                    },
                    1.0,
                    0.004,
                )
                .unwrap();
            z = sp.position.z;
            peak_speed = peak_speed.max(-sp.velocity.z);
            t += 0.004;
            assert!(t < 10.0);
        }
        assert!((z + 10.0).abs() < 1e-6);
        // 10 m at 3 m/s with 3 m/s² ramps: 10/3 + 1 = 4.33 s
        assert!((t - 4.333).abs() < 0.02, "{t}");
        assert!((peak_speed - 3.0).abs() < 1e-9);
        // a takeoff "below" the vehicle is refused, as PX4 does
        let out = c.handle(
            Request::Takeoff {
                altitude: Some(origin.altitude + 5.0),
            },
            &VehicleState {
                position: Vector3::new(0.0, 0.0, -10.0),
                ..s
            },
            &ready(),
            Some(origin),
        );
        assert!(matches!(out, Outcome::Denied(_)));
    }

    #[test]
    fn land_descends_slowly_near_the_ground_and_disarms_after_touchdown() {
        let mut c = Commander::default();
        let s = VehicleState::default();
        c.handle(Request::Arm { force: false }, &s, &ready(), None);
        c.land_detector.set_landed(false);
        let high = VehicleState {
            position: Vector3::new(0.0, 0.0, -10.0),
            velocity: Vector3::new(0.0, 0.0, 1.5),
            ..s
        };
        c.handle(Request::Land, &high, &ready(), None);
        let sp = c.step(&high, 0.9, 0.004).unwrap();
        assert_eq!(sp.vertical_velocity, Some(1.5));
        let low = VehicleState {
            position: Vector3::new(0.0, 0.0, -0.5),
            velocity: Vector3::new(0.0, 0.0, 0.5),
            ..s
        };
        assert_eq!(
            c.step(&low, 0.9, 0.004).unwrap().vertical_velocity,
            Some(0.5)
        );
        // touchdown: still, low thrust → landed after 0.5 s, disarmed 1 s later
        let mut t: f64 = 0.0;
        while c.armed {
            c.step(&s, 0.3, 0.004);
            t += 0.004;
            assert!(t < 3.0);
        }
        assert!((t - 1.5).abs() < 0.01, "{t}");
        assert!(c.messages.iter().any(|m| m.contains("Landed")));
    }
}
