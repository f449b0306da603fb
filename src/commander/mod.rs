//! The commander: arming and its checks, the modes with PX4's custom-mode numbers (takeoff,
//! hold and reposition, land, return, offboard, position and altitude control), the failsafes,
//! the land detector and automatic disarm. Pure: commands and state in, setpoints and messages
//! out. Each concern has its own file; this one holds the state and the step.

pub mod envelope;
pub mod failsafe;
pub mod failure_detector;
pub mod fence;
pub mod inputs;
pub mod land_detector;
pub mod manual;
pub mod mission;
pub mod mission_items;
mod modes;
pub mod offboard;
pub mod rtl;
#[cfg(test)]
mod toy;
pub mod trajectory;

use nalgebra::Vector3;

use crate::autopilot::battery::BatteryWarning;
use crate::control::{Setpoint, VehicleState};
use crate::estimation::EstimatorStatus;
use crate::model::geodesy::GeoPoint;
pub use envelope::{Breach, Envelope};
pub use failure_detector::{Failure, FailureConfig, FailureDetector, FailureInput};
pub use inputs::{HomeRequest, ManualInput, OffboardSetpoint, Reposition};
pub use land_detector::{LandDetector, LandDetectorConfig, LandInput};
use manual::{heading, Manual, ManualLimits};
use offboard::Offboard;
use rtl::{Rtl, RtlPhase};
use trajectory::{Limits, Trajectory};

/// On ground contact in LAND the collective's ceiling falls from the hover thrust to nothing
/// over this long, s: whatever the controller's descent-rate gain, the thrust drops below the
/// land detector's threshold.
pub const LAND_SPOOL_DOWN_TIME: f64 = 1.0;

/// PX4's main modes and AUTO sub-modes (custom_mode = main << 16 | sub << 24).
pub mod px4_mode {
    pub const MAIN_MANUAL: u32 = 1;
    pub const MAIN_ALTCTL: u32 = 2;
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
    /// AUTO.RTL: climb to RTL_RETURN_ALT, fly home, descend, land, disarm.
    ReturnToLaunch,
    /// AUTO.MISSION: flying the stored mission.
    Mission,
    /// POSCTL: sticks command velocities; centred, the position holds.
    Position,
    /// ALTCTL: sticks command tilt; the altitude holds.
    Altitude,
    /// OFFBOARD: following the setpoints a companion streams.
    Offboard,
}

impl FlightMode {
    pub fn custom_mode(&self) -> u32 {
        use px4_mode::*;
        match self {
            FlightMode::Takeoff => custom_mode(MAIN_AUTO, SUB_TAKEOFF),
            FlightMode::Hold => custom_mode(MAIN_AUTO, SUB_LOITER),
            FlightMode::Land => custom_mode(MAIN_AUTO, SUB_LAND),
            FlightMode::ReturnToLaunch => custom_mode(MAIN_AUTO, SUB_RTL),
            FlightMode::Mission => custom_mode(MAIN_AUTO, SUB_MISSION),
            FlightMode::Position => custom_mode(MAIN_POSCTL, 0),
            FlightMode::Altitude => custom_mode(MAIN_ALTCTL, 0),
            FlightMode::Offboard => custom_mode(MAIN_OFFBOARD, 0),
        }
    }

    /// The mode a PX4 (main, sub) custom mode names, if Kestrel has it.
    pub fn from_px4(main: u32, sub: u32) -> Option<FlightMode> {
        use px4_mode::*;
        Some(match (main, sub) {
            (MAIN_AUTO, SUB_TAKEOFF) => FlightMode::Takeoff,
            (MAIN_AUTO, SUB_LOITER) => FlightMode::Hold,
            (MAIN_AUTO, SUB_LAND) => FlightMode::Land,
            (MAIN_AUTO, SUB_RTL) => FlightMode::ReturnToLaunch,
            (MAIN_AUTO, SUB_MISSION) => FlightMode::Mission,
            (MAIN_POSCTL, _) => FlightMode::Position,
            (MAIN_ALTCTL, _) => FlightMode::Altitude,
            (MAIN_OFFBOARD, _) => FlightMode::Offboard,
            _ => return None,
        })
    }

    /// PX4's name of the mode, for the log.
    pub fn px4_name(&self) -> &'static str {
        match self {
            FlightMode::Takeoff => "AUTO.TAKEOFF",
            FlightMode::Hold => "AUTO.LOITER",
            FlightMode::Land => "AUTO.LAND",
            FlightMode::ReturnToLaunch => "AUTO.RTL",
            FlightMode::Mission => "AUTO.MISSION",
            FlightMode::Position => "POSCTL",
            FlightMode::Altitude => "ALTCTL",
            FlightMode::Offboard => "OFFBOARD",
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
    /// DO_SET_MODE or SET_MODE to any mode (Hold, Land and Takeoff behave as their requests).
    SetMode(FlightMode),
    ReturnToLaunch,
    Reposition(Reposition),
    /// DO_CHANGE_SPEED: ground speed of the auto modes, m/s (None: back to MPC_XY_CRUISE).
    ChangeSpeed {
        ground_speed: Option<f64>,
    },
    SetHome(HomeRequest),
    /// MISSION_START from `first` (None: where the mission is).
    MissionStart {
        first: Option<u16>,
    },
    /// MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: the mission item to fly next.
    SetMissionCurrent {
        seq: u16,
    },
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
    /// GF_MAX_VER_DIST: the highest target above home a takeoff may have, m; 0 disables.
    pub max_altitude_above_home: f64,
    /// GF_MAX_HOR_DIST: the farthest target from home, m; 0 disables.
    pub max_distance_from_home: f64,
    /// KES_GND_MARGIN: how far below home a target may lie, m.
    pub ground_margin: f64,
    /// LNDMC_*.
    pub land_detector: LandDetectorConfig,
    /// FD_* and the ESC check.
    pub failure: FailureConfig,
    /// MPC_XY_CRUISE, MPC_ACC_HOR, MPC_Z_VEL_MAX_UP: the auto modes' limits.
    pub cruise_speed: f64,
    pub horizontal_acceleration: f64,
    /// MPC_JERK_AUTO, m/s³: the auto modes' jerk limit.
    pub jerk: f64,
    /// MPC_XY_VEL_MAX: no reference runs faster than the controller will fly.
    pub max_horizontal_speed: f64,
    pub up_speed: f64,
    /// MPC_VEL_MANUAL, MPC_MAN_Y_MAX (rad/s), COM_RC_LOSS_T.
    pub manual_speed: f64,
    pub manual_yaw_rate: f64,
    pub manual_loss_time: f64,
    /// RTL_RETURN_ALT, RTL_DESCEND_ALT, RTL_LAND_DELAY.
    pub rtl_return_alt: f64,
    pub rtl_descend_alt: f64,
    pub rtl_land_delay: f64,
    /// NAV_DLL_ACT, COM_OF_LOSS_T, COM_LOW_BAT_ACT.
    pub datalink_action: i32,
    pub offboard_loss_time: f64,
    pub low_battery_action: i32,
    /// GF_ACTION (PX4's numbers; 2 hold, PX4's default): what a geofence breach does.
    pub fence_action: i32,
    /// The model's gravity, m/s² (offboard attitude setpoints, ALTCTL tilt).
    pub gravity: f64,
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
            max_altitude_above_home: 120.0,
            max_distance_from_home: 0.0,
            ground_margin: 0.0,
            land_detector: LandDetectorConfig::default(),
            failure: FailureConfig::default(),
            cruise_speed: 5.0,
            horizontal_acceleration: 3.0,
            jerk: trajectory::JERK,
            max_horizontal_speed: 12.0,
            up_speed: 3.0,
            manual_speed: 10.0,
            manual_yaw_rate: 150f64.to_radians(),
            manual_loss_time: 0.5,
            rtl_return_alt: 60.0,
            rtl_descend_alt: 30.0,
            rtl_land_delay: 0.0,
            datalink_action: 0,
            offboard_loss_time: 1.0,
            low_battery_action: 3,
            fence_action: 2,
            gravity: 9.80665,
        }
    }
}

/// A setpoint whose target is this close above home (or below it) asks for the ground: the
/// vehicle descends onto it at MPC_LAND_SPEED and the land detector takes over, m.
pub const GROUND_TARGET_HEIGHT: f64 = 0.1;
/// ... once the vehicle is this low above home, m.
pub const GROUND_APPROACH_HEIGHT: f64 = 1.5;
/// The position error's weight in the descent a setpoint asks for, 1/s (MPC_Z_P's default):
/// the land detector's "commanded to descend" does not depend on the controller.
pub const DESCENT_POSITION_GAIN: f64 = 1.0;
/// A setpoint asks to climb when its target is this far above the vehicle, m, or it asks for
/// an upward speed or acceleration beyond these (m/s, m/s²).
pub const CLIMB_TARGET_ABOVE: f64 = 0.3;
pub const CLIMB_SPEED: f64 = 0.1;
pub const CLIMB_ACCELERATION: f64 = 0.5;

/// The descent speed a setpoint asks for at `state`, m/s (down positive): its vertical velocity,
/// or its velocity feed-forward and position error.
pub fn descent_demand(sp: &Setpoint, state: &VehicleState) -> f64 {
    sp.vertical_velocity
        .unwrap_or(sp.velocity.z + DESCENT_POSITION_GAIN * (sp.position.z - state.position.z))
}

/// Whether a setpoint asks the vehicle up off the ground.
pub fn climb_demanded(sp: &Setpoint, state: &VehicleState) -> bool {
    if sp.feed_forward_only {
        return sp.acceleration.z < -CLIMB_ACCELERATION;
    }
    match sp.vertical_velocity {
        Some(v) => v < -CLIMB_SPEED,
        None => {
            state.position.z - sp.position.z > CLIMB_TARGET_ABOVE
                || sp.velocity.z < -CLIMB_SPEED
                || sp.acceleration.z < -CLIMB_ACCELERATION
        }
    }
}

/// Where the vertical reference of a takeoff (or of the stop that ends one) is: a trapezoid in
/// speed toward `target_z`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Climb {
    target_z: f64,
    z: f64,
    speed: f64,
    /// A HOLD came during the climb: braking to a stop, not completing a takeoff.
    stopping: bool,
}

#[derive(Clone, Debug)]
pub struct Commander {
    pub config: CommanderConfig,
    pub armed: bool,
    pub mode: FlightMode,
    pub land_detector: LandDetector,
    pub failure_detector: FailureDetector,
    /// The failure that terminated the last flight (cleared at arming), for the link (PX4
    /// reports MAV_STATE_FLIGHT_TERMINATION).
    pub termination: Option<Failure>,
    /// Time in ground contact during LAND, s (the collective's ceiling winds down).
    contact_for: f64,
    /// Home in local NED (set at arming) and as a geographic point.
    pub home: Option<Vector3<f64>>,
    pub home_geo: Option<GeoPoint>,
    hold_position: Vector3<f64>,
    hold_yaw: f64,
    pending_takeoff: Option<Option<f64>>,
    climb: Option<Climb>,
    landed_for: f64,
    armed_idle_for: f64,
    /// Airborne since arming: a landing outside LAND (POSCTL, offboard) disarms after
    /// COM_DISARM_LAND, as PX4 does in every mode.
    flew: bool,
    /// The last setpoint asked to descend (the land detector's "commanded down", any mode).
    asks_down: bool,
    /// Offboard setpoints ignored for a position outside the envelope.
    pub ignored_setpoints: u64,
    /// The last offboard setpoint was ignored (the next good one ends the STATUSTEXT's silence).
    ignoring_setpoints: bool,
    /// Messages for STATUSTEXT, taken by the link.
    pub messages: Vec<String>,
    /// Simulated time, s (the sum of the steps): offboard and manual inputs age on it.
    pub time: f64,
    /// Hold's moving reference (a reposition, a smooth stop) and the return's legs.
    path: Option<Trajectory>,
    /// DO_CHANGE_SPEED's ground speed (None: MPC_XY_CRUISE).
    pub auto_speed: Option<f64>,
    rtl: Option<Rtl>,
    pub offboard: Offboard,
    pub manual: Manual,
    pub failsafe_state: failsafe::Failsafe,
    pub battery_warning: BatteryWarning,
    /// The hover thrust over the maximum, set by the autopilot each step.
    pub hover_thrust: f64,
    /// On the ground in a mode that flies from there (throttle up, offboard): not resting.
    leaving_ground: bool,
    /// The stored mission, fence and rally points, and where AUTO.MISSION is in the mission.
    pub mission: mission::Mission,
    /// A geofence breach was acted on (again only after being back inside).
    fence_breached: bool,
    /// The fence's zones in local NED, kept while the fence and the origin stay the same.
    fence_zones: fence::ZoneCache,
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
            land_detector: LandDetector::new(config.land_detector),
            failure_detector: FailureDetector::new(config.failure),
            termination: None,
            contact_for: 0.0,
            home: None,
            home_geo: None,
            hold_position: Vector3::zeros(),
            hold_yaw: 0.0,
            pending_takeoff: None,
            climb: None,
            landed_for: 0.0,
            armed_idle_for: 0.0,
            flew: false,
            asks_down: false,
            ignored_setpoints: 0,
            ignoring_setpoints: false,
            messages: Vec::new(),
            time: 0.0,
            path: None,
            auto_speed: None,
            rtl: None,
            offboard: Offboard::default(),
            manual: Manual::default(),
            failsafe_state: failsafe::Failsafe::default(),
            battery_warning: BatteryWarning::None,
            hover_thrust: 0.5,
            leaving_ground: false,
            mission: mission::Mission::default(),
            fence_breached: false,
            fence_zones: fence::ZoneCache::default(),
        }
    }

    pub fn landed(&self) -> bool {
        self.land_detector.landed
    }

    /// On the ground and not about to leave it (armed or not): the estimator may assume the
    /// vehicle does not move.
    pub fn resting(&self) -> bool {
        self.landed() && self.climb.is_none() && !self.leaving_ground
    }

    /// Descending to touch down: LAND, or the return's last phase.
    pub fn landing(&self) -> bool {
        self.mode == FlightMode::Land
            || (self.mode == FlightMode::ReturnToLaunch
                && self.rtl.is_some_and(|r| r.phase == RtlPhase::Land))
            || (self.mode == FlightMode::Mission && self.mission.landing())
    }

    /// The return's phase, while in AUTO.RTL.
    pub fn rtl_phase(&self) -> Option<RtlPhase> {
        self.rtl.map(|r| r.phase)
    }

    /// EXTENDED_SYS_STATE's landed state, with PX4's meaning in every mode.
    pub fn landed_state(&self) -> LandedState {
        // a takeoff's climb leaves the ground at once; a throttle or offboard takeoff when the
        // land detector says so (as PX4's)
        let leaving = self.armed && self.climb.is_some();
        match (self.landed(), self.mode) {
            (true, _) if !leaving => LandedState::OnGround,
            (_, FlightMode::Takeoff) => LandedState::Takeoff,
            (false, _) if self.landing() => LandedState::Landing,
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
                    if let Some(why) = self.tilt_check(state) {
                        let why = format!("Arming denied: {why}");
                        self.say(why.clone());
                        return Outcome::Denied(why);
                    }
                    if self.battery_warning >= BatteryWarning::Critical {
                        self.say("Arming denied: battery critical");
                        return Outcome::Denied("battery critical".into());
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
                if altitude.is_some() && origin.is_none() {
                    return Outcome::TemporarilyRejected("no position yet".into());
                }
                let altitude = altitude
                    .zip(origin)
                    .map(|(a, o)| self.takeoff_meaning(a, state, o));
                let target_z = self.takeoff_target_z(altitude, state, origin);
                if let Some(alt) = altitude {
                    if target_z > state.position.z - 0.5 {
                        let why =
                            format!("Takeoff denied: {alt:.1} m AMSL is not above the vehicle");
                        self.say(why.clone());
                        return Outcome::Denied(why);
                    }
                }
                let target = Vector3::new(state.position.x, state.position.y, target_z);
                if let Err(e) = self.envelope_check(&target, state) {
                    let why = format!("Takeoff denied: {e}");
                    self.say(why.clone());
                    return Outcome::Denied(why);
                }
                self.set_mode(FlightMode::Takeoff);
                if !self.armed {
                    // replaces any takeoff already pending
                    self.pending_takeoff = Some(altitude);
                } else if let Some(c) = &mut self.climb {
                    // a new target for the climb under way (or the stop braking): the reference
                    // goes on from where it is, at the speed it has
                    c.target_z = target_z;
                    c.stopping = false;
                    self.hold_position.z = target_z;
                    let above = self.home_z(state) - target_z;
                    self.say(format!("Takeoff to {above:.1} m above home"));
                } else {
                    self.start_takeoff(altitude, state, origin);
                }
                Outcome::Accepted
            }
            Request::Land => self.land(state),
            Request::Hold => {
                let stop = match self.climb {
                    Some(c) if self.armed && !self.landed() => Some(c),
                    _ => None,
                };
                if let Some(mut c) = stop {
                    // climbing: brake at the takeoff's acceleration and hold where the reference
                    // stops (the setpoint stays continuous; it moves on by the stopping distance)
                    let a = self.config.takeoff_acceleration.max(1e-3);
                    let stop_z = c.z - c.speed * c.speed / (2.0 * a);
                    c.target_z = stop_z.max(c.target_z);
                    c.stopping = true;
                    self.climb = Some(c);
                    self.hold_position.z = c.target_z;
                    self.say("Takeoff stopped: holding");
                    self.mode = FlightMode::Hold;
                } else {
                    self.cancel_takeoff();
                    // in the air the reference brakes smoothly; on the ground it holds here
                    self.brake_and_hold(state);
                }
                Outcome::Accepted
            }
            Request::SetMode(mode) => self.set_mode_request(mode, state, status, origin),
            Request::ReturnToLaunch => self.start_rtl(state),
            Request::Reposition(r) => self.reposition(r, state, status, origin),
            Request::ChangeSpeed { ground_speed } => self.change_speed(ground_speed),
            Request::SetHome(h) => self.set_home(h, state, status, origin),
            Request::MissionStart { first } => self.mission_start(first, state, status, origin),
            Request::SetMissionCurrent { seq } => self.set_mission_current(seq, state),
        }
    }

    /// LAND: descend from where the vehicle is (on the ground: stay down and disarm).
    fn land(&mut self, state: &VehicleState) -> Outcome {
        let cancelled = self.cancel_takeoff();
        self.set_mode(FlightMode::Land);
        if !self.armed {
            return Outcome::Accepted;
        }
        self.landed_for = 0.0;
        self.hold_position = state.position;
        // on the ground the land detector disarms after COM_DISARM_LAND
        if !self.landed() || !cancelled {
            self.say("Landing");
        }
        Outcome::Accepted
    }

    /// Changes the mode; leaving one drops its references (entering OFFBOARD starts its own).
    fn set_mode(&mut self, mode: FlightMode) {
        if mode != self.mode {
            self.path = None;
            self.rtl = None;
            if mode == FlightMode::Offboard {
                self.offboard.engage();
            }
        }
        self.mode = mode;
    }

    /// Where the reference is and how fast it moves: the climb's, the path's, the hold's, or
    /// the vehicle's (a mode that takes over goes on from there without a step).
    fn reference(&self, state: &VehicleState) -> (Vector3<f64>, Vector3<f64>) {
        if let Some(c) = self.climb {
            return (
                Vector3::new(self.hold_position.x, self.hold_position.y, c.z),
                Vector3::new(0.0, 0.0, -c.speed),
            );
        }
        if let Some(p) = &self.path {
            let s = p.sample();
            return (s.position, s.velocity);
        }
        if self.mode == FlightMode::Hold && self.armed && !self.landed() {
            return (self.hold_position, Vector3::zeros());
        }
        (state.position, state.velocity)
    }

    /// Ends a climb without a word (a mode that takes over from the reference).
    fn cancel_climb_quietly(&mut self) {
        self.climb = None;
    }

    /// The auto modes' limits (MPC_XY_CRUISE or DO_CHANGE_SPEED's, MPC_ACC_HOR, MPC_Z_VEL_MAX_*).
    fn auto_limits(&self) -> Limits {
        let c = &self.config;
        Limits {
            horizontal_speed: self
                .auto_speed
                .unwrap_or(c.cruise_speed)
                .clamp(0.1, c.max_horizontal_speed.max(0.1)),
            horizontal_acceleration: c.horizontal_acceleration.max(0.1),
            up_speed: c.up_speed.max(0.1),
            down_speed: c.descent_speed.max(0.1),
            vertical_acceleration: c.takeoff_acceleration.max(0.1),
            jerk: c.jerk.max(0.1),
        }
    }

    fn manual_limits(&self) -> ManualLimits {
        let c = &self.config;
        ManualLimits {
            horizontal_speed: c.manual_speed.min(c.max_horizontal_speed),
            horizontal_acceleration: c.horizontal_acceleration.max(0.1),
            up_speed: c.up_speed,
            down_speed: c.descent_speed,
            vertical_acceleration: c.takeoff_acceleration.max(0.1),
            yaw_rate: c.manual_yaw_rate,
        }
    }

    /// NAV_TAKEOFF's param7: below home's AMSL altitude it means metres above home (MAVProxy's
    /// `takeoff 10`), else AMSL as PX4 reads it; said either way. Returns the AMSL altitude.
    fn takeoff_meaning(&mut self, altitude: f64, state: &VehicleState, origin: GeoPoint) -> f64 {
        let home_amsl = origin.altitude - self.home_z(state);
        if altitude < home_amsl {
            self.say(format!(
                "Takeoff: {altitude:.1} m read as height above home"
            ));
            home_amsl + altitude
        } else {
            self.say(format!(
                "Takeoff to {altitude:.1} m AMSL ({:.1} m above home)",
                altitude - home_amsl
            ));
            altitude
        }
    }

    /// An offboard setpoint from a link, at the current `state`: a position outside the
    /// envelope is ignored (counted; said once until a good one comes), as if it never came.
    pub fn receive_offboard(&mut self, setpoint: OffboardSetpoint, state: &VehicleState) {
        if let OffboardSetpoint::Trajectory {
            position: Some(p), ..
        } = setpoint
        {
            if let Err(e) = self.envelope_check(&p, state) {
                self.ignored_setpoints += 1;
                if !self.ignoring_setpoints {
                    self.ignoring_setpoints = true;
                    self.say(format!("Offboard setpoint ignored: {e}"));
                }
                return;
            }
        }
        self.ignoring_setpoints = false;
        self.offboard.receive(setpoint, self.time);
    }

    /// Forgets a pending takeoff (disarmed) or the climb of one (armed); true if there was one.
    fn cancel_takeoff(&mut self) -> bool {
        let had = self.pending_takeoff.take().is_some() || self.climb.take().is_some();
        if had {
            self.say("Takeoff cancelled");
        }
        had
    }

    /// Home's z in local NED: where the vehicle is while disarmed (arming sets home there).
    fn home_z(&self, state: &VehicleState) -> f64 {
        self.home_local(state).z
    }

    /// Home in local NED: where the vehicle is while disarmed (arming sets home there).
    pub(super) fn home_local(&self, state: &VehicleState) -> Vector3<f64> {
        match (self.armed, self.home) {
            (true, Some(h)) => h,
            _ => state.position,
        }
    }

    /// The envelope the parameters set.
    pub fn envelope(&self) -> Envelope {
        let c = &self.config;
        Envelope {
            ground_margin: c.ground_margin,
            max_height: c.max_altitude_above_home,
            max_distance: c.max_distance_from_home,
        }
    }

    /// Checks a target (local NED) against the envelope around home: the one check every
    /// target passes (takeoff, reposition, mission items, offboard positions).
    pub fn envelope_check(
        &self,
        target: &Vector3<f64>,
        state: &VehicleState,
    ) -> Result<envelope::Resolved, Breach> {
        self.envelope().check(target, &self.home_local(state))
    }

    /// Where a takeoff to `altitude` AMSL (None: MIS_TAKEOFF_ALT above home) ends, local NED z.
    fn takeoff_target_z(
        &self,
        altitude: Option<f64>,
        state: &VehicleState,
        origin: Option<GeoPoint>,
    ) -> f64 {
        match (altitude, origin) {
            (Some(alt), Some(o)) => o.altitude - alt,
            _ => self.home_z(state) - self.config.takeoff_altitude,
        }
    }

    /// Takes over a vehicle already flying: armed, airborne, holding `position` at `yaw` (for
    /// studies that start in the air, as the thesis's do).
    pub fn take_over_in_air(&mut self, position: Vector3<f64>, yaw: f64) {
        self.armed = true;
        self.land_detector.set_landed(false);
        self.set_mode(FlightMode::Hold);
        self.climb = None;
        self.hold_position = position;
        self.hold_yaw = yaw;
        if self.home.is_none() {
            self.home = Some(Vector3::new(0.0, 0.0, 0.0));
        }
    }

    /// Sets home where the vehicle is once its global position is first valid, as PX4 does (so a
    /// ground station sees HOME_POSITION before arming); arming sets it again.
    pub fn update_home(
        &mut self,
        state: &VehicleState,
        origin: Option<GeoPoint>,
        position_valid: bool,
    ) {
        if self.home.is_some() || self.armed || !position_valid {
            return;
        }
        if let Some(o) = origin {
            self.home = Some(state.position);
            self.home_geo = Some(o.offset(&state.position));
            self.say("Home set");
        }
    }

    fn arm(&mut self, state: &VehicleState, origin: Option<GeoPoint>) {
        self.armed = true;
        self.home = Some(state.position);
        self.home_geo = origin.map(|o| o.offset(&state.position));
        self.hold_position = state.position;
        self.hold_yaw = crate::model::Euler::from_quaternion(&state.attitude).yaw;
        self.armed_idle_for = 0.0;
        self.flew = false;
        self.termination = None;
        self.say("Armed");
        if let Some(altitude) = self.pending_takeoff.take() {
            self.start_takeoff(altitude, state, origin);
        }
    }

    /// Roll or pitch beyond the failure detector's limits (a vehicle on its back), for arming.
    fn tilt_check(&self, state: &VehicleState) -> Option<String> {
        let (roll, pitch, _) = state.attitude.euler_angles();
        let f = &self.config.failure;
        if f.max_roll > 0.0 && roll.abs() > f.max_roll {
            return Some(format!(
                "roll {:.0} deg > FD_FAIL_R",
                roll.abs().to_degrees()
            ));
        }
        if f.max_pitch > 0.0 && pitch.abs() > f.max_pitch {
            return Some(format!(
                "pitch {:.0} deg > FD_FAIL_P",
                pitch.abs().to_degrees()
            ));
        }
        None
    }

    /// The failure detector's step, while armed: a failure terminates the flight (disarms, the
    /// motors stop) with a STATUSTEXT naming it. `motor_time_constant` is the model's, s.
    pub fn failure_check(
        &mut self,
        input: &FailureInput,
        motor_time_constant: f64,
        dt: f64,
    ) -> Option<Failure> {
        if !self.armed {
            return None;
        }
        self.failure_detector.config = self.config.failure;
        let failure = self
            .failure_detector
            .update(input, motor_time_constant, dt)?;
        let text = failure.text(&self.config.failure);
        self.disarm(&text);
        self.termination = Some(failure);
        Some(failure)
    }

    /// The collective ceiling (fraction of the hover thrust) LAND asks for now, if any.
    pub fn thrust_ceiling(&self) -> Option<f64> {
        (self.contact_for > 0.0).then(|| (1.0 - self.contact_for / LAND_SPOOL_DOWN_TIME).max(0.0))
    }

    fn disarm(&mut self, why: &str) {
        self.failure_detector.reset();
        self.contact_for = 0.0;
        self.armed = false;
        self.climb = None;
        self.pending_takeoff = None;
        self.leaving_ground = false;
        self.set_mode(FlightMode::Hold);
        self.say(why);
    }

    fn start_takeoff(
        &mut self,
        altitude: Option<f64>,
        state: &VehicleState,
        origin: Option<GeoPoint>,
    ) {
        let target_z = self.takeoff_target_z(altitude, state, origin);
        let above = self.home_z(state) - target_z;
        let target = Vector3::new(state.position.x, state.position.y, target_z);
        if let Err(e) = self.envelope_check(&target, state) {
            // checked when it was requested; the limit (or home) changed since
            self.set_mode(FlightMode::Hold);
            self.say(format!("Takeoff cancelled: {e}"));
            return;
        }
        self.hold_position = Vector3::new(state.position.x, state.position.y, target_z);
        self.climb = Some(Climb {
            target_z,
            z: state.position.z,
            speed: 0.0,
            stopping: false,
        });
        self.set_mode(FlightMode::Takeoff);
        self.say(format!("Takeoff to {above:.1} m above home"));
    }

    /// One step: the setpoint for the controller, or None when the motors must stay off (or
    /// idle on the ground). `thrust_ratio` is the last collective over the hover thrust.
    pub fn step(&mut self, state: &VehicleState, thrust_ratio: f64, dt: f64) -> Option<Setpoint> {
        self.time += dt;
        let was_landed = self.land_detector.landed;
        self.land_detector.config = self.config.land_detector;
        self.land_detector.hold_time = self.config.land_detector.hold_time;
        let landed = self.land_detector.update_with(
            &LandInput {
                vertical_speed: state.velocity.z,
                horizontal_speed: state.velocity.xy().norm(),
                rotation: state.body_rates.norm(),
                thrust_ratio,
                descending: self.armed
                    && self.climb.is_none()
                    && (self.landing() || self.asks_down),
            },
            dt,
        );
        if !self.armed {
            return None;
        }
        if was_landed && !landed {
            // liftoff: the first second must show the expected attitude response
            self.failure_detector.start_takeoff_check();
        }
        self.watchdogs(state);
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
            let (z, speed, stopping) = (c.z, c.speed, c.stopping);
            if done {
                self.climb = None;
                self.mode = FlightMode::Hold;
                if !stopping {
                    self.say("Takeoff complete");
                }
            }
            let mut sp = Setpoint::hold(
                Vector3::new(self.hold_position.x, self.hold_position.y, z),
                self.hold_yaw,
            );
            sp.velocity.z = if done { 0.0 } else { -speed };
            sp.acceleration.z = if done { 0.0 } else { -accel_up };
            return Some(sp);
        }
        if !landed {
            self.leaving_ground = false;
            self.flew = true;
        }
        let sp = self.mode_setpoint(state, landed, dt);
        self.ground_guard(sp, state, landed, dt)
    }

    /// What the mode asks for this step (None: idle on the ground, or disarmed).
    fn mode_setpoint(&mut self, state: &VehicleState, landed: bool, dt: f64) -> Option<Setpoint> {
        match self.mode {
            FlightMode::Land => self.land_step(state, landed, dt),
            FlightMode::ReturnToLaunch => self.rtl_step(state, landed, dt),
            FlightMode::Mission => self.mission_step(state, landed, dt),
            FlightMode::Offboard => {
                // from the ground too: a companion takes off by its setpoints
                self.leaving_ground = landed;
                let (hover, g) = (self.hover_thrust, self.config.gravity);
                Some(self.offboard.setpoint(state, hover, g, dt))
            }
            FlightMode::Position | FlightMode::Altitude => {
                if landed && self.manual.climb_demand() <= 0.0 {
                    // on the ground until the throttle asks for a climb
                    self.leaving_ground = false;
                    self.manual
                        .engage(state.position, Vector3::zeros(), heading(state));
                    return self.idle_on_ground(dt);
                }
                self.leaving_ground = landed;
                let limits = self.manual_limits();
                Some(if self.mode == FlightMode::Position {
                    self.manual.position_mode(state, &limits, dt)
                } else {
                    self.manual
                        .altitude_mode(state, &limits, self.config.gravity, dt)
                })
            }
            _ => {
                if landed {
                    return self.idle_on_ground(dt);
                }
                if let Some(path) = &mut self.path {
                    let s = path.step(dt);
                    if path.arrived() {
                        self.hold_position = path.target();
                        self.path = None;
                    }
                    return Some(Setpoint {
                        velocity: s.velocity,
                        acceleration: s.acceleration,
                        ..Setpoint::hold(s.position, self.hold_yaw)
                    });
                }
                Some(Setpoint::hold(self.hold_position, self.hold_yaw))
            }
        }
    }

    /// The ground under every mode's setpoint, as PX4's land detector and position controller
    /// treat it whatever the mode: a target at or below the ground is descended onto at
    /// MPC_LAND_SPEED; a descent the ground stops is ground contact, where the collective winds
    /// down and the integrators bleed; landed, a setpoint that does not ask to climb idles and
    /// disarms after COM_DISARM_LAND.
    fn ground_guard(
        &mut self,
        sp: Option<Setpoint>,
        state: &VehicleState,
        landed: bool,
        dt: f64,
    ) -> Option<Setpoint> {
        let Some(mut sp) = sp.filter(|_| self.armed) else {
            self.asks_down = false;
            self.contact_for = 0.0;
            return None;
        };
        let home_z = self.home_z(state);
        let low = home_z - state.position.z < GROUND_APPROACH_HEIGHT;
        if !sp.feed_forward_only
            && sp.vertical_velocity.is_none()
            && home_z - sp.position.z <= GROUND_TARGET_HEIGHT
            && low
        {
            sp.vertical_velocity = Some(self.config.land_speed);
        }
        if !sp.feed_forward_only {
            self.limit_velocity(&mut sp);
        }
        let down = !sp.feed_forward_only
            && descent_demand(&sp, state) >= 0.9 * self.config.land_speed.max(0.1);
        self.asks_down = down;
        if landed && !climb_demanded(&sp, state) {
            self.contact_for = 0.0;
            self.leaving_ground = false;
            return self.idle_on_ground(dt);
        }
        if down && self.land_detector.ground_contact {
            self.contact_for += dt;
        } else {
            self.contact_for = 0.0;
        }
        self.armed_idle_for = 0.0;
        sp.ground_contact = down && self.land_detector.ground_contact;
        if sp.ground_contact {
            // as PX4's position controller in ground contact: nothing horizontal is asked (a
            // tilt against the ground only rocks the vehicle on its legs), the heading held
            sp.position.x = state.position.x;
            sp.position.y = state.position.y;
            sp.velocity.x = 0.0;
            sp.velocity.y = 0.0;
            sp.acceleration = Vector3::zeros();
            sp.yaw = manual::heading(state);
        }
        if let Some(c) = self.thrust_ceiling() {
            sp.max_thrust = Some(sp.max_thrust.map_or(c, |m| m.min(c)));
        }
        Some(sp)
    }

    /// The velocity reference within MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP and MPC_Z_VEL_MAX_DN,
    /// whatever asked for it (an offboard stream, a trajectory, the sticks).
    fn limit_velocity(&self, sp: &mut Setpoint) {
        let c = &self.config;
        let (xy_max, up, down) = (
            c.max_horizontal_speed.max(0.1),
            c.up_speed.max(0.1),
            c.descent_speed.max(0.1),
        );
        let xy = sp.velocity.xy().norm();
        if xy > xy_max {
            sp.velocity.x *= xy_max / xy;
            sp.velocity.y *= xy_max / xy;
        }
        sp.velocity.z = sp.velocity.z.clamp(-up, down);
        sp.vertical_velocity = sp.vertical_velocity.map(|v| v.clamp(-up, down));
    }

    /// Armed on the ground: idle, and disarm after COM_DISARM_PRFLT without a takeoff, or
    /// COM_DISARM_LAND after a landing.
    fn idle_on_ground(&mut self, dt: f64) -> Option<Setpoint> {
        self.armed_idle_for += dt;
        let (limit, why) = if self.flew {
            (self.config.disarm_after_land, "Landed: disarmed")
        } else {
            (self.config.disarm_preflight, "Disarmed: no takeoff")
        };
        if self.armed_idle_for >= limit && limit > 0.0 {
            self.disarm(why);
        }
        None
    }

    /// One step of a landing (LAND, or the return's last phase) over `hold_position`: slow
    /// near the ground, the collective wound down on contact, disarmed once landed.
    fn land_step(&mut self, state: &VehicleState, landed: bool, dt: f64) -> Option<Setpoint> {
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
        // (on the ground the collective winds down, whatever the controller asks: ground_guard)
        let height = self.home.map(|h| h.z - state.position.z).unwrap_or(0.0);
        let blend = ((height - 1.5) / 3.0).clamp(0.0, 1.0);
        let speed =
            self.config.land_speed + (self.config.descent_speed - self.config.land_speed) * blend;
        let mut sp = Setpoint::hold(self.hold_position, self.hold_yaw);
        sp.vertical_velocity = Some(speed);
        Some(sp)
    }
}

#[cfg(test)]
mod tests;
