//! COMMAND_LONG and COMMAND_INT: what each asks, checked before anything acts on it (NaN, range,
//! frames), and the memory of recent commands that answers a retry without running it twice.
//! Pure: the vehicle's home and the clock come in.

// GET_HOME_POSITION and the *_INT frames are superseded in MAVLink, yet MAVProxy, QGC and MAVSDK
// send them
#![allow(deprecated)]

use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavFrame, MavResult};

use crate::commander::{FlightMode, HomeRequest, Reposition, Request};
use crate::model::geodesy::GeoPoint;

/// COMMAND_INT's own fields: the frame and x, y as integers (degE7 for positions).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntArgs {
    pub frame: MavFrame,
    pub x: i32,
    pub y: i32,
}

/// One command as it arrived. For COMMAND_INT, params[4..6] hold x and y as floats (for
/// commands that read them as plain numbers) and `int` the exact values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CommandIn {
    pub command: MavCmd,
    pub params: [f32; 7],
    pub int: Option<IntArgs>,
    /// COMMAND_LONG's `confirmation`: 0 the first transmission, 1-255 retransmissions (QGC and
    /// MAVSDK count it up on a resend); COMMAND_INT has none (None).
    pub confirmation: Option<u8>,
}

impl CommandIn {
    /// Could this be a retransmission? A COMMAND_LONG with confirmation 0 is a first one by
    /// MAVLink's definition; a COMMAND_INT cannot say.
    pub fn may_be_retry(&self) -> bool {
        self.confirmation != Some(0)
    }
}

/// The parameter file operations of PREFLIGHT_STORAGE.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Storage {
    Read,
    Write,
    ResetToDefaults,
}

/// What the link does with a command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Action {
    /// The commander decides (the ACK comes back from the control loop).
    Forward(Request),
    /// A message sent by the link (ACK first).
    RequestMessage(u32),
    SetMessageInterval {
        id: u32,
        interval_us: f64,
    },
    RunPrearmChecks,
    Storage(Storage),
    /// KES_CMD_SIM_HOLD: the control loop holds or releases the simulation (it answers).
    SimHold(SimHoldRequest),
    /// Accepted, nothing to do (DO_CHANGE_SPEED with "no change").
    Accept,
    Refuse(MavResult),
}

/// Kestrel's command that holds the simulation (MAV_CMD_USER_1): param1 the simulated time to
/// hold at, s (negative or NaN: run free), param2 the events to hold on too (`HOLD_ON_*` bits).
pub const KES_CMD_SIM_HOLD: MavCmd = MavCmd::MAV_CMD_USER_1;
/// Hold also at the first sample at which the vehicle is disarmed.
pub const HOLD_ON_DISARMED: u32 = 1;
/// Hold also at the first sample at which the mission is complete (MISSION_STATE 5).
pub const HOLD_ON_MISSION_COMPLETE: u32 = 2;

/// What a KES_CMD_SIM_HOLD asks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimHoldRequest {
    /// Run free.
    Release,
    /// Hold at the first sample stamped at or after `at_us` (u64::MAX: at no time), or at the
    /// first at which one of `events` holds.
    Hold { at_us: u64, events: u32 },
}

/// KES_CMD_SIM_HOLD's parameters: the time to the millisecond (param1 is a float: whole
/// milliseconds keep a hold asked twice on the same sample), +inf only with an event.
fn sim_hold(p: &[f32; 7]) -> Action {
    let events = match p[1] {
        e if e.is_nan() => 0,
        e => match whole(e, (HOLD_ON_DISARMED | HOLD_ON_MISSION_COMPLETE) as f64) {
            Some(bits) => bits,
            None => return DENIED,
        },
    };
    let t = p[0];
    if t.is_nan() || t < 0.0 {
        return Action::SimHold(SimHoldRequest::Release);
    }
    let at_us = if t.is_infinite() {
        if events == 0 {
            return DENIED;
        }
        u64::MAX
    } else {
        (t as f64 * 1e3).round() as u64 * 1000
    };
    Action::SimHold(SimHoldRequest::Hold { at_us, events })
}

/// What parsing needs of the vehicle.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Context {
    /// Home, AMSL m.
    pub home_altitude: Option<f64>,
}

const DENIED: Action = Action::Refuse(MavResult::MAV_RESULT_DENIED);
const UNSUPPORTED: Action = Action::Refuse(MavResult::MAV_RESULT_UNSUPPORTED);
const LATER: Action = Action::Refuse(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);

/// An altitude AMSL a vehicle can be asked for, m.
fn plausible_altitude(a: f64) -> bool {
    a.is_finite() && (-500.0..=10_000.0).contains(&a)
}

fn finite(x: f32) -> Option<f64> {
    x.is_finite().then_some(x as f64)
}

/// A whole number in `range`, else None.
fn whole(x: f32, max: f64) -> Option<u32> {
    (x.is_finite() && x >= 0.0 && (x as f64) <= max && x.fract() == 0.0).then_some(x as u32)
}

/// The horizontal position of a command (params 5/6 in degrees, or COMMAND_INT's x/y in
/// degE7, INT32_MAX meaning "not given"): Ok(None) when not given, Err when out of range.
fn horizontal(c: &CommandIn) -> Result<Option<(f64, f64)>, ()> {
    let (lat, lon) = match c.int {
        Some(i) if i.x == i32::MAX || i.y == i32::MAX => return Ok(None),
        Some(i) => (i.x as f64 * 1e-7, i.y as f64 * 1e-7),
        None => match (finite(c.params[4]), finite(c.params[5])) {
            (Some(lat), Some(lon)) => (lat, lon),
            _ if c.params[4].is_nan() && c.params[5].is_nan() => return Ok(None),
            _ => return Err(()),
        },
    };
    if lat.abs() <= 90.0 && lon.abs() <= 180.0 {
        Ok(Some((lat, lon)))
    } else {
        Err(())
    }
}

/// The altitude of a command, AMSL: param7 (COMMAND_LONG: AMSL; COMMAND_INT: by its frame,
/// relative ones from home). Ok(None) for NaN.
fn altitude(c: &CommandIn, ctx: &Context) -> Result<Option<f64>, Action> {
    let z = c.params[6];
    if z.is_nan() {
        return Ok(None);
    }
    let amsl = match c.int.map(|i| i.frame) {
        None | Some(MavFrame::MAV_FRAME_GLOBAL) | Some(MavFrame::MAV_FRAME_GLOBAL_INT) => z as f64,
        Some(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT)
        | Some(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) => {
            z as f64 + ctx.home_altitude.ok_or(LATER)?
        }
        Some(_) => return Err(DENIED),
    };
    if plausible_altitude(amsl) {
        Ok(Some(amsl))
    } else {
        Err(DENIED)
    }
}

/// What `c` asks.
pub fn parse(c: &CommandIn, ctx: &Context) -> Action {
    use MavCmd::*;
    let p = c.params;
    match c.command {
        MAV_CMD_COMPONENT_ARM_DISARM => {
            let force = p[1] == 21196.0;
            match p[0] {
                1.0 => Action::Forward(Request::Arm { force }),
                0.0 => Action::Forward(Request::Disarm { force }),
                _ => DENIED,
            }
        }
        MAV_CMD_NAV_TAKEOFF => match altitude(c, ctx) {
            Ok(altitude) => Action::Forward(Request::Takeoff { altitude }),
            Err(a) => a,
        },
        MAV_CMD_NAV_LAND => Action::Forward(Request::Land),
        // MAVProxy's `land`: the mission's landing, and with no mission (issue 10) land here
        MAV_CMD_DO_LAND_START => Action::Forward(Request::Land),
        MAV_CMD_NAV_RETURN_TO_LAUNCH => Action::Forward(Request::ReturnToLaunch),
        MAV_CMD_DO_REPOSITION => {
            let Ok(position) = horizontal(c) else {
                return DENIED;
            };
            let altitude = match altitude(c, ctx) {
                Ok(a) => a,
                Err(a) => return a,
            };
            let ground_speed = match p[0] {
                s if s.is_nan() || s == -1.0 => None,
                s if s.is_finite() && s > 0.0 && s <= 100.0 => Some(s as f64),
                _ => return DENIED,
            };
            let yaw = match p[3] {
                y if y.is_nan() => None,
                y if y.is_finite() => Some((y as f64).to_radians()),
                _ => return DENIED,
            };
            // MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (bit 0 of param2)
            let change_mode = p[1].is_finite() && (p[1] as u32) & 1 == 1;
            Action::Forward(Request::Reposition(Reposition {
                latitude: position.map(|(lat, _)| lat),
                longitude: position.map(|(_, lon)| lon),
                altitude,
                yaw,
                ground_speed,
                change_mode,
            }))
        }
        MAV_CMD_DO_CHANGE_SPEED => {
            // param1 speed type: 0 airspeed, 1 ground speed (a multicopter treats both alike);
            // 2, 3 climb and descent speeds are not served
            match whole(p[0], 3.0) {
                Some(0 | 1) => {}
                Some(_) => return UNSUPPORTED,
                None if p[0].is_nan() => {}
                None => return DENIED,
            }
            match p[1] {
                -1.0 => Action::Accept,
                -2.0 => Action::Forward(Request::ChangeSpeed { ground_speed: None }),
                s if s.is_finite() && s > 0.0 && s <= 100.0 => {
                    Action::Forward(Request::ChangeSpeed {
                        ground_speed: Some(s as f64),
                    })
                }
                _ => DENIED,
            }
        }
        MAV_CMD_DO_SET_HOME => {
            if p[0] == 1.0 {
                return Action::Forward(Request::SetHome(HomeRequest::Current));
            }
            let Ok(Some((latitude, longitude))) = horizontal(c) else {
                return DENIED;
            };
            match altitude(c, ctx) {
                Ok(Some(altitude)) => {
                    Action::Forward(Request::SetHome(HomeRequest::At(GeoPoint {
                        latitude,
                        longitude,
                        altitude,
                    })))
                }
                Ok(None) => DENIED,
                Err(a) => a,
            }
        }
        // the older form of REQUEST_MESSAGE(HOME_POSITION), answered the same way
        MAV_CMD_GET_HOME_POSITION => Action::RequestMessage(242),
        MAV_CMD_MISSION_START => match p[0] {
            f if f.is_nan() => Action::Forward(Request::MissionStart { first: None }),
            f => match whole(f, u16::MAX as f64) {
                Some(first) => Action::Forward(Request::MissionStart {
                    first: Some(first as u16),
                }),
                None => DENIED,
            },
        },
        MAV_CMD_DO_SET_MISSION_CURRENT => match whole(p[0], u16::MAX as f64) {
            Some(seq) => Action::Forward(Request::SetMissionCurrent { seq: seq as u16 }),
            None => DENIED,
        },
        MAV_CMD_DO_SET_MODE => {
            // base mode: the custom-mode flag must be set (PX4 reads its own custom modes only)
            let custom = p[0].is_finite() && (p[0] as u32) & 1 == 1;
            match (custom, whole(p[1], 255.0)) {
                (true, Some(main)) => {
                    let sub = whole(p[2], 255.0).unwrap_or(0);
                    match FlightMode::from_px4(main, sub) {
                        Some(mode) => Action::Forward(Request::SetMode(mode)),
                        None => UNSUPPORTED,
                    }
                }
                _ => DENIED,
            }
        }
        MAV_CMD_REQUEST_MESSAGE => match whole(p[0], 16_777_215.0) {
            Some(id) => Action::RequestMessage(id),
            None => DENIED,
        },
        #[allow(deprecated)]
        MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => Action::RequestMessage(148),
        MAV_CMD_SET_MESSAGE_INTERVAL => match (whole(p[0], 16_777_215.0), finite(p[1])) {
            (Some(id), Some(interval_us)) if interval_us >= -1.0 => {
                Action::SetMessageInterval { id, interval_us }
            }
            _ => DENIED,
        },
        MAV_CMD_PREFLIGHT_STORAGE => match whole(p[0], 2.0) {
            Some(0) => Action::Storage(Storage::Read),
            Some(1) => Action::Storage(Storage::Write),
            Some(2) => Action::Storage(Storage::ResetToDefaults),
            _ => DENIED,
        },
        MAV_CMD_RUN_PREARM_CHECKS => Action::RunPrearmChecks,
        KES_CMD_SIM_HOLD => sim_hold(&p),
        _ => UNSUPPORTED,
    }
}

/// How long a command's answer is remembered: a retry within it gets the same answer.
pub const RETRY_WINDOW: Duration = Duration::from_secs(1);
/// Commands remembered at most (the oldest forgotten first).
const RETRY_MEMORY: usize = 64;
/// A command the control loop has not answered within this is forgotten (it always answers;
/// this only bounds the memory).
const PENDING_LIMIT: Duration = Duration::from_secs(5);

/// What the memory says of a command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Seen {
    New,
    /// Sent on, not answered yet: its ACK will answer the retry too.
    Pending,
    Answered(MavResult),
}

#[derive(Clone, Copy, Debug)]
struct Entry {
    key: u64,
    sender: u64,
    at: Instant,
    result: Option<MavResult>,
    /// Retries that came while it was pending: each gets its ACK when the answer comes.
    owed: u32,
}

/// The commands forwarded recently, by key (sender, command, parameters).
#[derive(Clone, Debug, Default)]
pub struct RetryMemory {
    entries: Vec<Entry>,
}

/// Who sent a command (address, system, component), for the memory.
pub fn sender_key(sender: (std::net::SocketAddr, u8, u8)) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    sender.hash(&mut h);
    h.finish()
}

/// The identity of a command for retries: who sent it, what, with which parameters (the
/// `confirmation` counter that ground stations count up on a resend is left out).
pub fn retry_key(sender: (std::net::SocketAddr, u8, u8), c: &CommandIn) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    sender.hash(&mut h);
    (c.command as u32).hash(&mut h);
    for p in c.params {
        p.to_bits().hash(&mut h);
    }
    if let Some(i) = c.int {
        (i.frame as u32, i.x, i.y).hash(&mut h);
    }
    h.finish()
}

impl RetryMemory {
    fn prune(&mut self, now: Instant) {
        self.entries.retain(|e| {
            let age = now.saturating_duration_since(e.at);
            match e.result {
                Some(_) => age < RETRY_WINDOW,
                None => age < PENDING_LIMIT,
            }
        });
    }

    /// What the memory says of command `key`; a first transmission (`retry` false) is always
    /// new.
    pub fn seen(&mut self, key: u64, retry: bool, now: Instant) -> Seen {
        self.prune(now);
        if !retry {
            return Seen::New;
        }
        match self.entries.iter_mut().find(|e| e.key == key) {
            None => Seen::New,
            Some(e) => match e.result {
                None => {
                    e.owed = e.owed.saturating_add(1).min(8);
                    Seen::Pending
                }
                Some(r) => Seen::Answered(r),
            },
        }
    }

    /// Command `key` from `sender` went to the control loop. Only a sender's latest command
    /// can be retried: a repetition after another command is a new command.
    pub fn forwarded(&mut self, key: u64, sender: u64, now: Instant) {
        self.prune(now);
        self.entries.retain(|e| e.sender != sender && e.key != key);
        if self.entries.len() >= RETRY_MEMORY {
            self.entries.remove(0);
        }
        self.entries.push(Entry {
            key,
            sender,
            at: now,
            result: None,
            owed: 0,
        });
    }

    /// The control loop answered; returns how many ACKs that answer owes (the send and the
    /// retries that came while it was pending: at least 1). Only an accepted command is
    /// remembered: a refused one changed nothing, so its retry is judged afresh (the vehicle
    /// may be ready by now).
    pub fn answered(&mut self, key: u64, result: MavResult, now: Instant) -> u32 {
        let owed = self
            .entries
            .iter()
            .find(|e| e.key == key)
            .map_or(0, |e| e.owed);
        if result == MavResult::MAV_RESULT_ACCEPTED {
            if let Some(e) = self.entries.iter_mut().find(|e| e.key == key) {
                e.result = Some(result);
                e.at = now;
                e.owed = 0;
            }
        } else {
            self.entries.retain(|e| e.key != key);
        }
        1 + owed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NAN: f32 = f32::NAN;

    fn long(command: MavCmd, params: [f32; 7]) -> CommandIn {
        CommandIn {
            command,
            params,
            int: None,
            confirmation: Some(0),
        }
    }

    fn int(command: MavCmd, params: [f32; 7], frame: MavFrame, x: i32, y: i32) -> CommandIn {
        CommandIn {
            command,
            params,
            int: Some(IntArgs { frame, x, y }),
            confirmation: None,
        }
    }

    #[test]
    fn arming_takeoff_and_modes() {
        let ctx = Context::default();
        use MavCmd::*;
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 21196.0, NAN, NAN, NAN, NAN, NAN]
                ),
                &ctx
            ),
            Action::Forward(Request::Arm { force: true })
        );
        assert_eq!(
            parse(&long(MAV_CMD_COMPONENT_ARM_DISARM, [NAN; 7]), &ctx),
            DENIED
        );
        assert_eq!(
            parse(&long(MAV_CMD_NAV_TAKEOFF, [NAN; 7]), &ctx),
            Action::Forward(Request::Takeoff { altitude: None })
        );
        // MAVProxy's `takeoff 10`: passed raw, the commander reads it
        assert_eq!(
            parse(
                &long(MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0]),
                &ctx
            ),
            Action::Forward(Request::Takeoff {
                altitude: Some(10.0)
            })
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_NAV_TAKEOFF,
                    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, f32::INFINITY]
                ),
                &ctx
            ),
            DENIED
        );
        // COMMAND_INT relative to home: needs home
        let rel = int(
            MAV_CMD_NAV_TAKEOFF,
            [NAN, 0.0, 0.0, NAN, 0.0, 0.0, 10.0],
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            0,
            0,
        );
        assert_eq!(parse(&rel, &ctx), LATER);
        let home = Context {
            home_altitude: Some(488.0),
        };
        assert_eq!(
            parse(&rel, &home),
            Action::Forward(Request::Takeoff {
                altitude: Some(498.0)
            })
        );
        let local = int(
            MAV_CMD_NAV_TAKEOFF,
            [0.0; 7],
            MavFrame::MAV_FRAME_LOCAL_NED,
            0,
            0,
        );
        assert_eq!(parse(&local, &home), DENIED);
        assert_eq!(
            parse(
                &long(MAV_CMD_DO_SET_MODE, [1.0, 4.0, 5.0, 0.0, 0.0, 0.0, 0.0]),
                &ctx
            ),
            Action::Forward(Request::SetMode(FlightMode::ReturnToLaunch))
        );
        assert_eq!(
            parse(
                &long(MAV_CMD_DO_SET_MODE, [1.0, 6.0, NAN, 0.0, 0.0, 0.0, 0.0]),
                &ctx
            ),
            Action::Forward(Request::SetMode(FlightMode::Offboard))
        );
        // no custom-mode flag; a mode PX4 has and Kestrel not (ACRO)
        assert_eq!(
            parse(
                &long(MAV_CMD_DO_SET_MODE, [0.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0]),
                &ctx
            ),
            DENIED
        );
        assert_eq!(
            parse(
                &long(MAV_CMD_DO_SET_MODE, [1.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
                &ctx
            ),
            UNSUPPORTED
        );
        assert_eq!(
            parse(&long(MAV_CMD_DO_FLIGHTTERMINATION, [0.0; 7]), &ctx),
            UNSUPPORTED
        );
    }

    #[test]
    fn reposition_as_qgc_and_mavsdk_send_it() {
        use MavCmd::MAV_CMD_DO_REPOSITION as R;
        let home = Context {
            home_altitude: Some(488.0),
        };
        // QGC's go-to: COMMAND_INT, frame GLOBAL, z AMSL
        let goto = int(
            R,
            [-1.0, 1.0, 0.0, NAN, 0.0, 0.0, 500.0],
            MavFrame::MAV_FRAME_GLOBAL,
            473_977_420,
            85_455_940,
        );
        let Action::Forward(Request::Reposition(r)) = parse(&goto, &home) else {
            panic!()
        };
        assert!((r.latitude.unwrap() - 47.397742).abs() < 1e-9);
        assert_eq!(
            (r.altitude, r.ground_speed, r.yaw, r.change_mode),
            (Some(500.0), None, None, true)
        );
        // QGC's pause: all NaN
        let pause = long(R, [-1.0, 1.0, 0.0, NAN, NAN, NAN, NAN]);
        let Action::Forward(Request::Reposition(r)) = parse(&pause, &home) else {
            panic!()
        };
        assert_eq!((r.latitude, r.longitude, r.altitude), (None, None, None));
        // change altitude, relative frame, with a speed and a yaw
        let alt = int(
            R,
            [5.0, 0.0, 0.0, 90.0, 0.0, 0.0, 10.0],
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            i32::MAX,
            i32::MAX,
        );
        let Action::Forward(Request::Reposition(r)) = parse(&alt, &home) else {
            panic!()
        };
        assert_eq!(
            (r.latitude, r.altitude, r.ground_speed, r.change_mode),
            (None, Some(498.0), Some(5.0), false)
        );
        assert!((r.yaw.unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        // out of range
        assert_eq!(
            parse(
                &int(R, [NAN; 7], MavFrame::MAV_FRAME_GLOBAL, 950_000_000, 0),
                &home
            ),
            DENIED
        );
        assert_eq!(
            parse(&long(R, [NAN, 0.0, 0.0, NAN, 47.0, NAN, NAN]), &home),
            DENIED
        );
        assert_eq!(
            parse(&long(R, [-5.0, 0.0, 0.0, NAN, NAN, NAN, NAN]), &home),
            DENIED
        );
    }

    #[test]
    fn speed_home_mission_and_the_link_s_own() {
        use MavCmd::*;
        let ctx = Context {
            home_altitude: Some(488.0),
        };
        let nan_speed = long(
            MAV_CMD_DO_CHANGE_SPEED,
            [1.0, NAN, -1.0, 0.0, 0.0, 0.0, 0.0],
        );
        assert_eq!(parse(&nan_speed, &ctx), DENIED);
        assert_eq!(
            parse(&long(MAV_CMD_DO_LAND_START, [NAN; 7]), &ctx),
            Action::Forward(Request::Land)
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_DO_CHANGE_SPEED,
                    [1.0, 5.0, -1.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            Action::Forward(Request::ChangeSpeed {
                ground_speed: Some(5.0)
            })
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_DO_CHANGE_SPEED,
                    [1.0, -1.0, -1.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            Action::Accept
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_DO_CHANGE_SPEED,
                    [1.0, -2.0, -1.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            Action::Forward(Request::ChangeSpeed { ground_speed: None })
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_DO_CHANGE_SPEED,
                    [1.0, 1e6, -1.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            DENIED
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_DO_CHANGE_SPEED,
                    [2.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            UNSUPPORTED
        );
        assert_eq!(
            parse(
                &long(MAV_CMD_DO_SET_HOME, [1.0, 0.0, 0.0, 0.0, NAN, NAN, NAN]),
                &ctx
            ),
            Action::Forward(Request::SetHome(HomeRequest::Current))
        );
        assert_eq!(
            parse(
                &long(MAV_CMD_DO_SET_HOME, [0.0, 0.0, 0.0, 0.0, 47.5, 8.5, 500.0]),
                &ctx
            ),
            Action::Forward(Request::SetHome(HomeRequest::At(GeoPoint {
                latitude: 47.5,
                longitude: 8.5,
                altitude: 500.0
            })))
        );
        assert_eq!(
            parse(
                &long(MAV_CMD_DO_SET_HOME, [0.0, 0.0, 0.0, 0.0, NAN, NAN, NAN]),
                &ctx
            ),
            DENIED
        );
        assert_eq!(
            parse(
                &long(MAV_CMD_DO_SET_HOME, [0.0, 0.0, 0.0, 0.0, 91.0, 8.5, 500.0]),
                &ctx
            ),
            DENIED
        );
        assert_eq!(
            parse(
                &long(MAV_CMD_MISSION_START, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
                &ctx
            ),
            Action::Forward(Request::MissionStart { first: Some(0) })
        );
        assert_eq!(
            parse(
                &long(MAV_CMD_MISSION_START, [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
                &ctx
            ),
            DENIED
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_REQUEST_MESSAGE,
                    [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            Action::RequestMessage(242)
        );
        assert_eq!(
            parse(&long(MAV_CMD_REQUEST_MESSAGE, [NAN; 7]), &ctx),
            DENIED
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_SET_MESSAGE_INTERVAL,
                    [30.0, 2e7, 0.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            Action::SetMessageInterval {
                id: 30,
                interval_us: 2e7
            }
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_SET_MESSAGE_INTERVAL,
                    [30.0, -5.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            DENIED
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_PREFLIGHT_STORAGE,
                    [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            Action::Storage(Storage::ResetToDefaults)
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_PREFLIGHT_STORAGE,
                    [7.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &ctx
            ),
            DENIED
        );
        assert_eq!(
            parse(&long(MAV_CMD_GET_HOME_POSITION, [0.0; 7]), &ctx),
            Action::RequestMessage(242)
        );
    }

    #[test]
    fn sim_hold_times_events_and_release() {
        let ctx = Context::default();
        let hold = |p0: f32, p1: f32| {
            parse(
                &long(KES_CMD_SIM_HOLD, [p0, p1, 0.0, 0.0, 0.0, 0.0, 0.0]),
                &ctx,
            )
        };
        use SimHoldRequest::*;
        assert_eq!(
            hold(2.5, 0.0),
            Action::SimHold(Hold {
                at_us: 2_500_000,
                events: 0
            })
        );
        // a float's error stays below the millisecond
        assert_eq!(
            hold(10.3, NAN),
            Action::SimHold(Hold {
                at_us: 10_300_000,
                events: 0
            })
        );
        assert_eq!(
            hold(f32::INFINITY, 1.0),
            Action::SimHold(Hold {
                at_us: u64::MAX,
                events: HOLD_ON_DISARMED
            })
        );
        assert_eq!(
            hold(60.0, 3.0),
            Action::SimHold(Hold {
                at_us: 60_000_000,
                events: HOLD_ON_DISARMED | HOLD_ON_MISSION_COMPLETE
            })
        );
        assert_eq!(hold(-1.0, 0.0), Action::SimHold(Release));
        assert_eq!(hold(NAN, 0.0), Action::SimHold(Release));
        // a hold at no time and on nothing, unknown events
        assert_eq!(hold(f32::INFINITY, 0.0), DENIED);
        assert_eq!(hold(1.0, 4.0), DENIED);
        assert_eq!(hold(1.0, 0.5), DENIED);
        // COMMAND_INT reads the same params
        let c = int(
            KES_CMD_SIM_HOLD,
            [1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            MavFrame::MAV_FRAME_GLOBAL,
            0,
            0,
        );
        assert_eq!(
            parse(&c, &ctx),
            Action::SimHold(Hold {
                at_us: 1_000_000,
                events: HOLD_ON_MISSION_COMPLETE
            })
        );
    }

    #[test]
    fn a_retry_is_answered_from_memory_within_a_second_and_only_when_accepted() {
        let t0 = Instant::now();
        let from = ("127.0.0.1:14550".parse().unwrap(), 255, 190);
        let who = sender_key(from);
        let c = long(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
        let k = retry_key(from, &c);
        let mut m = RetryMemory::default();
        assert_eq!(m.seen(k, true, t0), Seen::New);
        m.forwarded(k, who, t0);
        assert_eq!(m.seen(k, true, t0), Seen::Pending);
        // the retry that came while pending is owed its own ACK
        assert_eq!(m.answered(k, MavResult::MAV_RESULT_ACCEPTED, t0), 2);
        let later = t0 + Duration::from_millis(900);
        assert_eq!(
            m.seen(k, true, later),
            Seen::Answered(MavResult::MAV_RESULT_ACCEPTED)
        );
        // confirmation 0 is a first transmission: new whatever came before
        assert_eq!(m.seen(k, false, later), Seen::New);
        assert_eq!(m.seen(k, true, t0 + Duration::from_millis(1100)), Seen::New);
        // another sender, other params: another command
        let other = long(
            MavCmd::MAV_CMD_NAV_LAND,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        assert_ne!(retry_key(from, &other), k);
        // a repetition after another command of the same sender is new
        m.forwarded(k, who, t0);
        m.answered(k, MavResult::MAV_RESULT_ACCEPTED, t0);
        let k2 = retry_key(from, &other);
        m.forwarded(k2, who, t0);
        assert_eq!(m.seen(k, true, t0), Seen::New);
        // refused: forgotten, the retry is judged again
        m.forwarded(k, who, t0);
        m.answered(k, MavResult::MAV_RESULT_DENIED, t0);
        assert_eq!(m.seen(k, true, t0), Seen::New);
        // bounded
        for i in 0..1000 {
            m.forwarded(i, i, t0);
        }
        assert!(m.entries.len() <= RETRY_MEMORY);
    }
}
