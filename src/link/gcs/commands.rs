//! COMMAND_LONG and COMMAND_INT: what each asks, its fields held to their rules
//! (`command_rules`, one table for every command) before anything acts on it, and the memory of
//! recent commands that answers a retry without running it twice. Pure: the vehicle's home and
//! the clock come in.

// GET_HOME_POSITION and the *_INT frames are superseded in MAVLink, yet MAVProxy, QGC and MAVSDK
// send them
#![allow(deprecated)]

use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavFrame, MavResult};

use super::command_rules::{self, Breach, ALTITUDE_MAX, ALTITUDE_MIN};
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
    /// A field broke its rule: DENIED, and a STATUSTEXT names the field.
    Denied(Breach),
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

/// KES_CMD_SIM_HOLD's parameters, their rules held: the time to the millisecond (param1 is a
/// float: whole milliseconds keep a hold asked twice on the same sample), +inf with an event.
fn sim_hold(p: &[f32; 7]) -> Action {
    let events = if p[1].is_nan() { 0 } else { p[1] as u32 };
    let t = p[0];
    if t.is_nan() || t < 0.0 {
        return Action::SimHold(SimHoldRequest::Release);
    }
    let at_us = if t.is_infinite() {
        u64::MAX
    } else {
        // at most 1e9 s (its rule): 1e15 us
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
    a.is_finite() && (ALTITUDE_MIN as f64..=ALTITUDE_MAX as f64).contains(&a)
}

/// The horizontal position of a command whose rules hold (params 5/6 in degrees, or
/// COMMAND_INT's x/y in degE7, both INT32_MAX meaning "not given"): None when not given.
fn horizontal(c: &CommandIn) -> Option<(f64, f64)> {
    match c.int {
        Some(i) if i.x == i32::MAX && i.y == i32::MAX => None,
        Some(i) => Some((i.x as f64 * 1e-7, i.y as f64 * 1e-7)),
        None if c.params[4].is_nan() || c.params[5].is_nan() => None,
        None => Some((c.params[4] as f64, c.params[5] as f64)),
    }
}

/// The altitude of a command whose rules hold, AMSL: param7 (COMMAND_LONG: AMSL; COMMAND_INT:
/// by its frame, relative ones from home, which must be known). Ok(None) for NaN.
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

/// What `c` asks. Its fields are held to their rules first (`command_rules::check`): one that
/// breaks its rule is DENIED, the refusal naming it (`Action::Denied`). What passes is read
/// here; a valid value Kestrel does not serve is UNSUPPORTED.
pub fn parse(c: &CommandIn, ctx: &Context) -> Action {
    use MavCmd::*;
    let Some(rules) = command_rules::rules(c.command) else {
        return UNSUPPORTED;
    };
    if let Err(breach) = command_rules::check(rules, c, ctx) {
        return Action::Denied(breach);
    }
    let p = c.params;
    // a NaN the rules allow in a bit mask or enum means 0
    let int_or_0 = |x: f32| if x.is_nan() { 0 } else { x as u32 };
    match c.command {
        MAV_CMD_COMPONENT_ARM_DISARM => {
            let force = p[1] == 21196.0;
            if p[0] == 1.0 {
                Action::Forward(Request::Arm { force })
            } else {
                Action::Forward(Request::Disarm { force })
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
            let position = horizontal(c);
            let altitude = match altitude(c, ctx) {
                Ok(a) => a,
                Err(a) => return a,
            };
            let ground_speed = match p[0] {
                s if s.is_nan() || s == -1.0 => None,
                s => Some(s as f64),
            };
            // rad, as MAVLink and PX4 read it (MAVSDK's goto_location sends radians)
            let yaw = (!p[3].is_nan()).then_some(p[3] as f64);
            let flags = int_or_0(p[1]);
            // MAV_DO_REPOSITION_FLAGS_RELATIVE_YAW: a yaw from the current heading
            if flags & 2 != 0 && yaw.is_some() {
                return UNSUPPORTED;
            }
            Action::Forward(Request::Reposition(Reposition {
                latitude: position.map(|(lat, _)| lat),
                longitude: position.map(|(_, lon)| lon),
                altitude,
                yaw,
                ground_speed,
                // MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
                change_mode: flags & 1 != 0,
            }))
        }
        MAV_CMD_DO_CHANGE_SPEED => {
            // param1 speed type: 0 airspeed, 1 ground speed (a multicopter treats both alike);
            // 2, 3 climb and descent speeds are not served
            if matches!(int_or_0(p[0]), 2 | 3) {
                return UNSUPPORTED;
            }
            match p[1] {
                -1.0 => Action::Accept,
                -2.0 => Action::Forward(Request::ChangeSpeed { ground_speed: None }),
                s => Action::Forward(Request::ChangeSpeed {
                    ground_speed: Some(s as f64),
                }),
            }
        }
        MAV_CMD_DO_SET_HOME => {
            if p[0] == 1.0 {
                return Action::Forward(Request::SetHome(HomeRequest::Current));
            }
            // with p1 0 the rules ask for the position and the altitude
            let Some((latitude, longitude)) = horizontal(c) else {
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
        MAV_CMD_MISSION_START => Action::Forward(Request::MissionStart {
            first: (!p[0].is_nan()).then_some(p[0] as u16),
        }),
        MAV_CMD_DO_SET_MISSION_CURRENT => {
            if p[0] < 0.0 {
                // -1: reset the mission without changing the item (Kestrel resets with a change)
                return UNSUPPORTED;
            }
            Action::Forward(Request::SetMissionCurrent { seq: p[0] as u16 })
        }
        MAV_CMD_DO_SET_MODE => {
            // the rules ask for the custom-mode flag (PX4 reads its own custom modes only)
            let (main, sub) = (p[1] as u32, int_or_0(p[2]));
            match FlightMode::from_px4(main, sub) {
                Some(mode) => Action::Forward(Request::SetMode(mode)),
                None => UNSUPPORTED,
            }
        }
        MAV_CMD_REQUEST_MESSAGE => Action::RequestMessage(p[0] as u32),
        MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => Action::RequestMessage(148),
        MAV_CMD_SET_MESSAGE_INTERVAL => Action::SetMessageInterval {
            id: p[0] as u32,
            interval_us: p[1] as f64,
        },
        MAV_CMD_PREFLIGHT_STORAGE => match p[0] as u32 {
            0 => Action::Storage(Storage::Read),
            1 => Action::Storage(Storage::Write),
            2 => Action::Storage(Storage::ResetToDefaults),
            // sensor calibrations and "all" (Kestrel has no calibration to keep apart)
            _ => UNSUPPORTED,
        },
        MAV_CMD_RUN_PREARM_CHECKS => Action::RunPrearmChecks,
        KES_CMD_SIM_HOLD => sim_hold(&p),
        // every command of the rule table is read above (`what_the_clients_send_is_still_accepted`)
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
    use super::super::command_rules::Slot;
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

    /// A COMMAND_INT as the link builds it: params[4..6] hold x and y as floats.
    fn int(command: MavCmd, params: [f32; 7], frame: MavFrame, x: i32, y: i32) -> CommandIn {
        let mut params = params;
        params[4] = x as f32;
        params[5] = y as f32;
        CommandIn {
            command,
            params,
            int: Some(IntArgs { frame, x, y }),
            confirmation: None,
        }
    }

    /// DENIED for a field that broke its rule, the refusal naming `.0`.
    #[derive(Debug)]
    struct DeniedAt(Slot);

    fn denied_at(slot: Slot) -> DeniedAt {
        DeniedAt(slot)
    }

    impl PartialEq<DeniedAt> for Action {
        fn eq(&self, other: &DeniedAt) -> bool {
            matches!(self, Action::Denied(b) if b.slot == other.0)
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
            denied_at(Slot::Param(0))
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
            denied_at(Slot::Param(6))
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
        assert_eq!(parse(&local, &home), denied_at(Slot::Frame));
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
            denied_at(Slot::Param(0))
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
        // change altitude, relative frame, with a speed and a yaw (rad, as MAVLink and PX4
        // read it and MAVSDK's goto_location sends it)
        let alt = int(
            R,
            [5.0, 0.0, 0.0, std::f32::consts::FRAC_PI_2, 0.0, 0.0, 10.0],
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
        assert!((r.yaw.unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        // a yaw of 90 is degrees sent where radians belong
        assert_eq!(
            parse(&long(R, [-1.0, 1.0, 0.0, 90.0, NAN, NAN, NAN]), &home),
            denied_at(Slot::Param(3))
        );
        // out of range
        assert_eq!(
            parse(
                &int(R, [NAN; 7], MavFrame::MAV_FRAME_GLOBAL, 950_000_000, 0),
                &home
            ),
            denied_at(Slot::Param(4))
        );
        assert_eq!(
            parse(&long(R, [NAN, 0.0, 0.0, NAN, 47.0, NAN, NAN]), &home),
            denied_at(Slot::Param(5))
        );
        assert_eq!(
            parse(&long(R, [-5.0, 0.0, 0.0, NAN, NAN, NAN, NAN]), &home),
            denied_at(Slot::Param(0))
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
        assert_eq!(parse(&nan_speed, &ctx), denied_at(Slot::Param(1)));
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
            denied_at(Slot::Param(1))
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
            denied_at(Slot::Param(4))
        );
        assert_eq!(
            parse(
                &long(MAV_CMD_DO_SET_HOME, [0.0, 0.0, 0.0, 0.0, 91.0, 8.5, 500.0]),
                &ctx
            ),
            denied_at(Slot::Param(4))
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
            denied_at(Slot::Param(0))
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
            denied_at(Slot::Param(0))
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
            denied_at(Slot::Param(1))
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
            denied_at(Slot::Param(0))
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
        assert_eq!(hold(f32::INFINITY, 0.0), denied_at(Slot::Param(0)));
        assert_eq!(hold(1.0, 4.0), denied_at(Slot::Param(1)));
        assert_eq!(hold(1.0, 0.5), denied_at(Slot::Param(1)));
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

    /// Issue 18, item 4: fields that cannot be right were accepted and ignored; each is now
    /// DENIED naming the field.
    #[test]
    fn every_field_the_issue_names_is_refused_naming_it() {
        use MavCmd::*;
        let home = Context {
            home_altitude: Some(488.0),
        };
        let bad = [f32::INFINITY, f32::NEG_INFINITY, 1e38];
        // NAV_TAKEOFF param1..param6, from MAVProxy's `takeoff 10` and MAVSDK's all-NaN takeoff
        for base in [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0], [NAN; 7]] {
            for k in 0..6 {
                for v in bad {
                    let mut p = base;
                    p[k] = v;
                    let a = parse(&long(MAV_CMD_NAV_TAKEOFF, p), &home);
                    assert_eq!(a, denied_at(Slot::Param(k)), "param{} = {v}", k + 1);
                    let Action::Denied(b) = a else { unreachable!() };
                    let text = b.to_string();
                    assert!(
                        text.starts_with(&format!("Takeoff denied: param{} ", k + 1)),
                        "{text}"
                    );
                }
            }
        }
        // COMMAND_INT x/y beyond ±90/±180 degE7, or only one of them "not given"
        let takeoff = |x: i32, y: i32| {
            int(
                MAV_CMD_NAV_TAKEOFF,
                [NAN, 0.0, 0.0, NAN, 0.0, 0.0, 10.0],
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                x,
                y,
            )
        };
        for (x, y, slot) in [
            (950_000_000, 0, 4),
            (-900_000_001, 0, 4),
            (i32::MIN, 0, 4),
            (0, 1_800_000_001, 5),
            (0, i32::MIN, 5),
            (i32::MAX, 85_455_940, 4),
            (473_977_420, i32::MAX, 5),
            // NaN's bits sent as an integer (PX4 refuses it too)
            (0x7ff8_0000, 0x7ff8_0000, 4),
        ] {
            let a = parse(&takeoff(x, y), &home);
            assert_eq!(a, denied_at(Slot::Param(slot)), "x {x}, y {y}");
            let Action::Denied(b) = a else { unreachable!() };
            let name = if slot == 4 {
                "x Latitude"
            } else {
                "y Longitude"
            };
            assert!(b.to_string().contains(name), "{b}");
        }
        assert_eq!(
            parse(&takeoff(i32::MAX, i32::MAX), &home),
            Action::Forward(Request::Takeoff {
                altitude: Some(498.0)
            })
        );
        // DO_REPOSITION yaw 1e38 (only its finiteness was checked) and flags 1e38 (saturated
        // to a mask with CHANGE_MODE set)
        let r = MAV_CMD_DO_REPOSITION;
        let yaw = long(r, [-1.0, 1.0, 0.0, 1e38, NAN, NAN, NAN]);
        assert_eq!(parse(&yaw, &home), denied_at(Slot::Param(3)));
        let yaw_int = int(
            r,
            [-1.0, 1.0, 0.0, 1e38, 0.0, 0.0, 500.0],
            MavFrame::MAV_FRAME_GLOBAL_INT,
            473_977_420,
            85_455_940,
        );
        assert_eq!(parse(&yaw_int, &home), denied_at(Slot::Param(3)));
        for flags in [1e38, -1.0, 0.5, 4.0, f32::INFINITY] {
            let c = long(r, [-1.0, flags, 0.0, NAN, NAN, NAN, NAN]);
            assert_eq!(parse(&c, &home), denied_at(Slot::Param(1)), "flags {flags}");
        }
        // DO_SET_MODE base mode 1e38 (`as u32` saturated to all bits, custom flag included),
        // and a sub mode 1e38 (read as 0)
        let mode = |p: [f32; 3]| {
            parse(
                &long(MAV_CMD_DO_SET_MODE, [p[0], p[1], p[2], 0.0, 0.0, 0.0, 0.0]),
                &home,
            )
        };
        assert_eq!(mode([1e38, 4.0, 3.0]), denied_at(Slot::Param(0)));
        assert_eq!(mode([1.0, 4.0, 1e38]), denied_at(Slot::Param(2)));
        assert_eq!(mode([1.0, 4.5, 3.0]), denied_at(Slot::Param(1)));
        // ARM with param2 inf (read as "not forced"), and an unused field at 1e38
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, f32::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0]
                ),
                &home
            ),
            denied_at(Slot::Param(1))
        );
        assert_eq!(
            parse(
                &long(
                    MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1e38]
                ),
                &home
            ),
            denied_at(Slot::Param(6))
        );
        // a takeoff in a local frame, whatever its altitude (NaN passed before)
        let local = int(
            MAV_CMD_NAV_TAKEOFF,
            [NAN; 7],
            MavFrame::MAV_FRAME_LOCAL_NED,
            0,
            0,
        );
        assert_eq!(parse(&local, &home), denied_at(Slot::Frame));
        // what a refusal says
        let Action::Denied(b) = parse(&yaw, &home) else {
            unreachable!()
        };
        assert_eq!(
            b.to_string(),
            "Reposition denied: param4 Yaw 1e38 not in ±6.2831855"
        );
        let Action::Denied(b) = parse(&takeoff(950_000_000, 0), &home) else {
            unreachable!()
        };
        assert_eq!(
            b.to_string(),
            "Takeoff denied: x Latitude 950000000 not in ±900000000"
        );
        let Action::Denied(b) = parse(&local, &home) else {
            unreachable!()
        };
        assert_eq!(
            b.to_string(),
            "Takeoff denied: frame LOCAL_NED not a global frame (0, 3, 5, 6)"
        );
    }

    /// Valid values Kestrel does not serve: UNSUPPORTED, not DENIED.
    #[test]
    fn valid_values_kestrel_does_not_serve_are_unsupported() {
        use MavCmd::*;
        let ctx = Context::default();
        for c in [
            long(
                MAV_CMD_PREFLIGHT_STORAGE,
                [3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            long(
                MAV_CMD_PREFLIGHT_STORAGE,
                [4.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            long(
                MAV_CMD_DO_SET_MISSION_CURRENT,
                [-1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            long(MAV_CMD_DO_REPOSITION, [-1.0, 3.0, 0.0, 0.5, NAN, NAN, NAN]),
            long(
                MAV_CMD_DO_CHANGE_SPEED,
                [3.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0],
            ),
        ] {
            assert_eq!(parse(&c, &ctx), UNSUPPORTED, "{c:?}");
        }
        // RELATIVE_YAW without a yaw changes nothing
        assert!(matches!(
            parse(
                &long(MAV_CMD_DO_REPOSITION, [-1.0, 3.0, 0.0, NAN, NAN, NAN, NAN]),
                &ctx
            ),
            Action::Forward(Request::Reposition(_))
        ));
    }

    /// What QGroundControl, MAVSDK, MAVProxy, pymavlink and the test clients send (tests/python
    /// and the tools) is accepted, also with any placeholder clients put in the empty fields.
    #[test]
    fn what_the_clients_send_is_still_accepted() {
        use MavCmd::*;
        use MavFrame::*;
        let home = Context {
            home_altitude: Some(488.0),
        };
        let (lat, lon) = (473_977_420, 85_455_940);
        let cases = [
            (
                "MAVSDK arm",
                long(
                    MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, NAN, NAN, NAN, NAN, NAN, NAN],
                ),
            ),
            (
                "MAVSDK kill",
                long(
                    MAV_CMD_COMPONENT_ARM_DISARM,
                    [0.0, 21196.0, NAN, NAN, NAN, NAN, NAN],
                ),
            ),
            (
                "pymavlink arm",
                long(
                    MAV_CMD_COMPONENT_ARM_DISARM,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            ("MAVSDK takeoff", long(MAV_CMD_NAV_TAKEOFF, [NAN; 7])),
            (
                "MAVProxy takeoff 10",
                long(MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0]),
            ),
            (
                "QGC takeoff",
                long(MAV_CMD_NAV_TAKEOFF, [-1.0, 0.0, 0.0, NAN, NAN, NAN, 498.0]),
            ),
            (
                "tests' takeoff",
                long(MAV_CMD_NAV_TAKEOFF, [0.0, 0.0, 0.0, NAN, NAN, NAN, NAN]),
            ),
            (
                "takeoff, relative",
                int(
                    MAV_CMD_NAV_TAKEOFF,
                    [0.0, 0.0, 0.0, NAN, 0.0, 0.0, 6.0],
                    MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    0,
                    0,
                ),
            ),
            (
                "takeoff, AMSL",
                int(
                    MAV_CMD_NAV_TAKEOFF,
                    [0.0, 0.0, 0.0, NAN, 0.0, 0.0, 494.0],
                    MAV_FRAME_GLOBAL,
                    0,
                    0,
                ),
            ),
            ("MAVSDK land", long(MAV_CMD_NAV_LAND, [NAN; 7])),
            (
                "tests' land",
                long(MAV_CMD_NAV_LAND, [0.0, 0.0, 0.0, NAN, NAN, NAN, NAN]),
            ),
            ("pymavlink land", long(MAV_CMD_NAV_LAND, [0.0; 7])),
            ("MAVProxy land", long(MAV_CMD_DO_LAND_START, [0.0; 7])),
            ("MAVProxy rtl", long(MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7])),
            ("RTL, NaN", long(MAV_CMD_NAV_RETURN_TO_LAUNCH, [NAN; 7])),
            (
                "QGC go-to",
                int(
                    MAV_CMD_DO_REPOSITION,
                    [-1.0, 1.0, 0.0, NAN, 0.0, 0.0, 500.0],
                    MAV_FRAME_GLOBAL,
                    lat,
                    lon,
                ),
            ),
            (
                "MAVSDK goto_location",
                int(
                    MAV_CMD_DO_REPOSITION,
                    [NAN, 1.0, NAN, 0.0, 0.0, 0.0, 496.0],
                    MAV_FRAME_GLOBAL_INT,
                    lat,
                    lon,
                ),
            ),
            (
                "MAVSDK goto_location, yaw 270",
                int(
                    MAV_CMD_DO_REPOSITION,
                    [NAN, 1.0, NAN, 4.712389, 0.0, 0.0, 496.0],
                    MAV_FRAME_GLOBAL_INT,
                    lat,
                    lon,
                ),
            ),
            (
                "QGC pause",
                long(MAV_CMD_DO_REPOSITION, [-1.0, 1.0, 0.0, NAN, NAN, NAN, NAN]),
            ),
            (
                "QGC change altitude",
                long(
                    MAV_CMD_DO_REPOSITION,
                    [-1.0, 1.0, 0.0, NAN, NAN, NAN, 500.0],
                ),
            ),
            (
                "tests' go-to",
                long(
                    MAV_CMD_DO_REPOSITION,
                    [-1.0, 1.0, 0.0, NAN, 47.39, 8.54, 500.0],
                ),
            ),
            (
                "go-to, altitude kept",
                long(
                    MAV_CMD_DO_REPOSITION,
                    [-1.0, 1.0, 0.0, NAN, 47.39, 8.54, NAN],
                ),
            ),
            (
                "pymavlink go-to",
                int(
                    MAV_CMD_DO_REPOSITION,
                    [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 10.0],
                    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    lat,
                    lon,
                ),
            ),
            (
                "MAVSDK set_current_speed",
                long(
                    MAV_CMD_DO_CHANGE_SPEED,
                    [1.0, 5.0, -1.0, 0.0, NAN, NAN, NAN],
                ),
            ),
            (
                "tests' speed",
                long(
                    MAV_CMD_DO_CHANGE_SPEED,
                    [1.0, 2.0, -1.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            (
                "speed back to the default",
                long(
                    MAV_CMD_DO_CHANGE_SPEED,
                    [1.0, -2.0, -1.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            (
                "speed, no change",
                long(
                    MAV_CMD_DO_CHANGE_SPEED,
                    [1.0, -1.0, -1.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            (
                "home here",
                long(MAV_CMD_DO_SET_HOME, [1.0, 0.0, 0.0, NAN, NAN, NAN, NAN]),
            ),
            (
                "home at",
                long(MAV_CMD_DO_SET_HOME, [0.0, 0.0, 0.0, NAN, 47.5, 8.5, 490.0]),
            ),
            (
                "QGC home at",
                int(
                    MAV_CMD_DO_SET_HOME,
                    [0.0, 0.0, 0.0, NAN, 0.0, 0.0, 490.0],
                    MAV_FRAME_GLOBAL,
                    lat,
                    lon,
                ),
            ),
            ("MAVProxy home", long(MAV_CMD_GET_HOME_POSITION, [0.0; 7])),
            ("QGC mission start", long(MAV_CMD_MISSION_START, [0.0; 7])),
            (
                "tests' mission start",
                long(MAV_CMD_MISSION_START, [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            ),
            (
                "mission item",
                long(
                    MAV_CMD_DO_SET_MISSION_CURRENT,
                    [2.0, NAN, NAN, NAN, NAN, NAN, NAN],
                ),
            ),
            (
                "pymavlink mode",
                long(MAV_CMD_DO_SET_MODE, [1.0, 4.0, 5.0, 0.0, 0.0, 0.0, 0.0]),
            ),
            (
                "MAVProxy long DO_SET_MODE 1 4 3",
                long(MAV_CMD_DO_SET_MODE, [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0]),
            ),
            (
                "MAVSDK hold, armed",
                long(MAV_CMD_DO_SET_MODE, [129.0, 4.0, 3.0, NAN, NAN, NAN, NAN]),
            ),
            (
                "MAVSDK offboard, HITL armed",
                long(MAV_CMD_DO_SET_MODE, [161.0, 6.0, 0.0, NAN, NAN, NAN, NAN]),
            ),
            (
                "run_mission's mode",
                long(MAV_CMD_DO_SET_MODE, [1.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0]),
            ),
            (
                "QGC request",
                long(
                    MAV_CMD_REQUEST_MESSAGE,
                    [300.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            (
                "MAVSDK request",
                long(
                    MAV_CMD_REQUEST_MESSAGE,
                    [148.0, NAN, NAN, NAN, NAN, NAN, NAN],
                ),
            ),
            (
                "MAVSDK capabilities",
                long(
                    MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                    [1.0, NAN, NAN, NAN, NAN, NAN, NAN],
                ),
            ),
            (
                "tests' capabilities",
                long(
                    MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            (
                "interval",
                long(
                    MAV_CMD_SET_MESSAGE_INTERVAL,
                    [147.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            (
                "MAVSDK's interval (1e6 / 3 Hz)",
                long(
                    MAV_CMD_SET_MESSAGE_INTERVAL,
                    [33.0, 333_333.34, NAN, NAN, NAN, NAN, 0.0],
                ),
            ),
            (
                "interval off",
                long(
                    MAV_CMD_SET_MESSAGE_INTERVAL,
                    [30.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            (
                "interval default",
                long(
                    MAV_CMD_SET_MESSAGE_INTERVAL,
                    [30.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            ("storage read", long(MAV_CMD_PREFLIGHT_STORAGE, [0.0; 7])),
            (
                "storage write",
                long(
                    MAV_CMD_PREFLIGHT_STORAGE,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            (
                "storage reset",
                long(
                    MAV_CMD_PREFLIGHT_STORAGE,
                    [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            ("prearm checks", long(MAV_CMD_RUN_PREARM_CHECKS, [0.0; 7])),
            (
                "run_mission's hold",
                long(KES_CMD_SIM_HOLD, [5.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            ),
            (
                "run free",
                long(KES_CMD_SIM_HOLD, [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            ),
            (
                "hold on an event",
                long(
                    KES_CMD_SIM_HOLD,
                    [f32::INFINITY, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ),
            ),
            (
                "hold by COMMAND_INT",
                int(
                    KES_CMD_SIM_HOLD,
                    [5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    MAV_FRAME_GLOBAL,
                    0,
                    0,
                ),
            ),
        ];
        let accepted =
            |c: &CommandIn| !matches!(parse(c, &home), Action::Refuse(_) | Action::Denied(_));
        let mut served = std::collections::HashSet::new();
        for (what, c) in cases {
            assert!(accepted(&c), "{what}: {:?}", parse(&c, &home));
            served.insert(c.command as u32);
            let rules = command_rules::rules(c.command).unwrap();
            for (i, f) in rules.params.iter().enumerate() {
                if f.rule != command_rules::Rule::Unused {
                    continue;
                }
                for filler in [0.0, -1.0, 1.0, NAN, 65_535.0] {
                    let mut other = c;
                    other.params[i] = filler;
                    if let Some(a) = other.int.as_mut().filter(|_| i == 4 || i == 5) {
                        let n = if filler.is_nan() {
                            i32::MAX
                        } else {
                            filler as i32
                        };
                        other.params[i] = n as f32;
                        *(if i == 4 { &mut a.x } else { &mut a.y }) = n;
                    }
                    assert!(accepted(&other), "{what} with {filler} in param{}", i + 1);
                }
            }
        }
        // every command of the table has a client's form here
        assert_eq!(served.len(), command_rules::COMMANDS.len());
    }

    /// An independent reading of each rule, for the property test.
    fn obeys_independently(
        rules: &command_rules::CommandRules,
        c: &CommandIn,
        ctx: &Context,
        slot: Slot,
    ) -> bool {
        use command_rules::{FrameRule, Nan, Rule};
        let i = match slot {
            Slot::Frame => {
                return rules.frame == FrameRule::NotRead
                    || c.int
                        .is_none_or(|a| [0, 3, 5, 6].contains(&(a.frame as u32)))
            }
            Slot::Param(i) => i,
        };
        let v = c.params[i];
        let nan_ok = |n: Nan| n != Nan::Refused;
        let listed = |l: &[(f32, &str)]| l.iter().any(|(s, _)| *s == v);
        match (rules.params[i].rule, c.int) {
            (Rule::Unused, Some(a)) if i == 4 || i == 5 => {
                let n = if i == 4 { a.x } else { a.y };
                n == i32::MAX || (-65_535..=65_535).contains(&n)
            }
            (Rule::Latitude { .. }, Some(a)) => {
                (a.x, a.y) == (i32::MAX, i32::MAX) || (-900_000_000..=900_000_000).contains(&a.x)
            }
            (Rule::Longitude { .. }, Some(a)) => {
                (a.x, a.y) == (i32::MAX, i32::MAX)
                    || (-1_800_000_000..=1_800_000_000).contains(&a.y)
            }
            // NaN: not given, unless the other coordinate is
            (Rule::Latitude { .. }, None) => {
                (v.is_nan() && !(-180.0..=180.0).contains(&c.params[5]))
                    || (-90.0..=90.0).contains(&v)
            }
            (Rule::Longitude { .. }, None) => {
                (v.is_nan() && !(-90.0..=90.0).contains(&c.params[4]))
                    || (-180.0..=180.0).contains(&v)
            }
            (Rule::Altitude { nan }, _) if v.is_nan() => nan_ok(nan),
            (Rule::Altitude { .. }, _) => {
                let frame = c.int.map(|a| a.frame as u32);
                match (frame, ctx.home_altitude) {
                    (None | Some(0 | 5), _) => (-500.0..=10_000.0).contains(&v),
                    (Some(3 | 6), Some(h)) => (-500.0..=10_000.0).contains(&(v as f64 + h)),
                    _ => (-10_500.0..=10_500.0).contains(&v),
                }
            }
            (Rule::Unused, _) => v.is_nan() || (-65_535.0..=65_535.0).contains(&v),
            (_, _) if v.is_nan() => match rules.params[i].rule {
                Rule::Number { nan, .. }
                | Rule::Whole { nan, .. }
                | Rule::OneOf { nan, .. }
                | Rule::Bits { nan, .. } => nan_ok(nan),
                _ => unreachable!(),
            },
            (
                Rule::Number {
                    min,
                    max,
                    above_min,
                    special,
                    ..
                },
                _,
            ) => listed(special) || ((min < v || (!above_min && min == v)) && v <= max),
            (
                Rule::Whole {
                    min, max, special, ..
                },
                _,
            ) => listed(special) || (v.round() == v && min <= v && v <= max),
            (Rule::OneOf { values, .. }, _) => listed(values),
            (Rule::Bits { known, .. }, _) => {
                let mask: u32 = known.iter().map(|(b, _)| b).sum();
                v.round() == v && (0.0..=mask as f32).contains(&v) && (v as u32) & !mask == 0
            }
        }
    }

    /// Thousands of generated commands, every command of the table with the values clients and
    /// attackers send: never a panic; either DENIED naming a field that breaks its rule, or
    /// every field obeys its rule and what is acted on is sound.
    #[test]
    fn generated_commands_are_refused_naming_a_field_or_obey_every_rule() {
        use command_rules::{CommandRules, Nan, Rule, COMMANDS};
        use num_traits::FromPrimitive;
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(18);
        let frames: Vec<MavFrame> = (0..64).filter_map(MavFrame::from_u32).collect();
        assert!(frames.len() > 15);
        let global: Vec<MavFrame> = frames
            .iter()
            .copied()
            .filter(|f| command_rules::global_frame(*f))
            .collect();
        let pool = [
            NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e38,
            -1e38,
            f32::MAX,
            -f32::MAX,
            f32::MIN_POSITIVE,
            -0.0,
            0.0,
            1.0,
            -1.0,
        ];
        let int_pool = [
            i32::MIN,
            i32::MAX,
            i32::MAX - 1,
            0,
            1,
            -1,
            0x7ff8_0000,
            900_000_001,
            -1_800_000_001,
        ];
        let homes = [None, Some(488.0), Some(-450.0), Some(9_900.0)];
        let in_rule = |rng: &mut rand_chacha::ChaCha8Rng, rule: Rule| -> f32 {
            let nan = |n: Nan| n != Nan::Refused;
            match rule {
                Rule::Unused => [0.0, -1.0, 1.0, NAN, rng.random_range(-70_000.0..70_000.0)]
                    [rng.random_range(0..5)],
                Rule::Number {
                    min,
                    max,
                    special,
                    nan: n,
                    ..
                } => match rng.random_range(0..10) {
                    0 if !special.is_empty() => special[rng.random_range(0..special.len())].0,
                    1 if nan(n) => NAN,
                    2 => min,
                    3 => max,
                    _ => rng.random_range(min..=max),
                },
                Rule::Whole {
                    min,
                    max,
                    special,
                    nan: n,
                } => match rng.random_range(0..10) {
                    0 if !special.is_empty() => special[rng.random_range(0..special.len())].0,
                    1 if nan(n) => NAN,
                    2 => rng.random_range(min..=max) + 0.5,
                    // small numbers: the modes, items and ids that exist
                    3..=5 => rng.random_range(min as i64..=min as i64 + 8) as f32,
                    _ => rng.random_range(min as i64..=max as i64) as f32,
                },
                Rule::OneOf { values, nan: n } => match rng.random_range(0..10) {
                    0 if nan(n) => NAN,
                    1 => values.len() as f32 + 17.0,
                    _ => values[rng.random_range(0..values.len())].0,
                },
                Rule::Bits { known, nan: n } => match rng.random_range(0..10) {
                    0 if nan(n) => NAN,
                    1 => 1024.0,
                    _ => known
                        .iter()
                        .filter(|_| rng.random_bool(0.5))
                        .map(|(b, _)| *b as f32)
                        .sum(),
                },
                Rule::Latitude { .. } => match rng.random_range(0..8) {
                    0 => NAN,
                    _ => rng.random_range(-95.0..95.0),
                },
                Rule::Longitude { .. } => match rng.random_range(0..8) {
                    0 => NAN,
                    _ => rng.random_range(-185.0..185.0),
                },
                Rule::Altitude { .. } => match rng.random_range(0..8) {
                    0 => NAN,
                    _ => rng.random_range(-600.0..10_100.0),
                },
            }
        };
        let in_rule_e7 = |rng: &mut rand_chacha::ChaCha8Rng, rule: Rule| -> i32 {
            match rule {
                Rule::Latitude { .. } => rng.random_range(-920_000_000..920_000_000),
                Rule::Longitude { .. } => rng.random_range(-1_850_000_000..1_850_000_000),
                _ => rng.random_range(-70_000..70_000),
            }
        };
        let sound = |c: &CommandIn, a: &Action| -> bool {
            let alt = |a: Option<f64>| a.is_none_or(|a| (-500.0..=10_000.0).contains(&a));
            match *a {
                Action::Forward(Request::Takeoff { altitude }) => alt(altitude),
                Action::Forward(Request::Reposition(r)) => {
                    r.latitude.is_some() == r.longitude.is_some()
                        && r.latitude.is_none_or(|l| l.abs() <= 90.0)
                        && r.longitude.is_none_or(|l| l.abs() <= 180.0)
                        && alt(r.altitude)
                        && r.yaw
                            .is_none_or(|y| y.abs() <= std::f32::consts::TAU as f64)
                        && r.ground_speed.is_none_or(|s| s > 0.0 && s <= 100.0)
                        && r.change_mode == (!c.params[1].is_nan() && c.params[1] as u32 & 1 == 1)
                }
                Action::Forward(Request::ChangeSpeed { ground_speed }) => {
                    ground_speed.is_none_or(|s| s > 0.0 && s <= 100.0)
                }
                Action::Forward(Request::SetHome(HomeRequest::At(g))) => {
                    g.latitude.abs() <= 90.0 && g.longitude.abs() <= 180.0 && alt(Some(g.altitude))
                }
                Action::Forward(Request::Arm { .. }) => c.params[0] == 1.0,
                Action::Forward(Request::Disarm { .. }) => c.params[0] == 0.0,
                Action::RequestMessage(id) => id <= 16_777_215,
                Action::SetMessageInterval { id, interval_us } => {
                    id <= 16_777_215 && (interval_us == -1.0 || (0.0..=2e9).contains(&interval_us))
                }
                Action::SimHold(SimHoldRequest::Hold { at_us, events }) => {
                    events & !3 == 0
                        && if at_us == u64::MAX {
                            events != 0
                        } else {
                            at_us <= 1_000_000_000_000_000
                        }
                }
                _ => true,
            }
        };
        let mut outcomes = std::collections::HashMap::<u32, (u32, u32)>::new();
        let n = 40_000;
        for k in 0..n {
            let rules: &CommandRules = &COMMANDS[rng.random_range(0..COMMANDS.len())];
            let mut params = [0f32; 7];
            for (i, f) in rules.params.iter().enumerate() {
                params[i] = if rng.random_bool(0.35) {
                    pool[rng.random_range(0..pool.len())]
                } else {
                    in_rule(&mut rng, f.rule)
                };
            }
            let int = rng.random_bool(0.5).then(|| {
                let frame = if rng.random_bool(0.5) {
                    global[rng.random_range(0..global.len())]
                } else {
                    frames[rng.random_range(0..frames.len())]
                };
                let mut xy = [4, 5].map(|i| {
                    if rng.random_bool(0.3) {
                        int_pool[rng.random_range(0..int_pool.len())]
                    } else {
                        in_rule_e7(&mut rng, rules.params[i].rule)
                    }
                });
                if rng.random_bool(0.1) {
                    xy = [i32::MAX; 2];
                }
                IntArgs {
                    frame,
                    x: xy[0],
                    y: xy[1],
                }
            });
            if let Some(a) = int {
                params[4] = a.x as f32;
                params[5] = a.y as f32;
            }
            let c = CommandIn {
                command: rules.command,
                params,
                int,
                confirmation: Some(0),
            };
            let ctx = Context {
                home_altitude: homes[rng.random_range(0..homes.len())],
            };
            let a = std::panic::catch_unwind(|| parse(&c, &ctx))
                .unwrap_or_else(|_| panic!("#{k}: parse panicked on {c:?} with {ctx:?}"));
            let slots = std::iter::once(Slot::Frame).chain((0..7).map(Slot::Param));
            let all_obey = slots
                .clone()
                .all(|s| obeys_independently(rules, &c, &ctx, s));
            let across = rules.also.and_then(|also| (also.check)(&c));
            let e = outcomes.entry(c.command as u32).or_default();
            match a {
                Action::Denied(b) => {
                    e.1 += 1;
                    assert_eq!(b.command, c.command);
                    // the field named breaks its own rule, or a rule across fields
                    let own = !obeys_independently(rules, &c, &ctx, b.slot);
                    let cross = b.why.is_some() && across.is_some_and(|(s, _)| s == b.slot);
                    assert!(own || cross, "#{k}: {b} for {c:?} with {ctx:?}");
                    // and it is the first that does
                    for s in slots.take_while(|s| *s != b.slot) {
                        assert!(obeys_independently(rules, &c, &ctx, s), "#{k}: {b}, {s:?}");
                    }
                    let text = b.to_string();
                    assert!(text.starts_with(&format!("{} denied: ", rules.title)));
                    assert!(text.contains(&command_rules::slot_name(b.slot, int.is_some())));
                }
                Action::Refuse(r) => {
                    e.0 += 1;
                    assert!(all_obey && across.is_none(), "#{k}: {r:?} for {c:?}");
                    match r {
                        MavResult::MAV_RESULT_UNSUPPORTED => {}
                        // a relative altitude without home
                        MavResult::MAV_RESULT_TEMPORARILY_REJECTED => assert!(
                            ctx.home_altitude.is_none()
                                && int.is_some_and(|i| [3, 6].contains(&(i.frame as u32)))
                                && !c.params[6].is_nan(),
                            "#{k}: {c:?}"
                        ),
                        r => panic!("#{k}: {r:?} naming no field for {c:?} with {ctx:?}"),
                    }
                }
                a => {
                    e.0 += 1;
                    assert!(
                        all_obey && across.is_none(),
                        "#{k}: {a:?} for {c:?} with {ctx:?}"
                    );
                    assert!(sound(&c, &a), "#{k}: {a:?} from {c:?} with {ctx:?}");
                }
            }
        }
        // every command both passed its rules and broke one, often
        for r in COMMANDS {
            let (yes, no) = outcomes[&(r.command as u32)];
            assert!(
                yes >= 20 && no >= 20,
                "{:?}: {yes} passed, {no} denied",
                r.command
            );
        }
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
