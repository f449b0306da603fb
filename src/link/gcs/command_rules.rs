//! Every field of every command Kestrel serves, declared once, as `src/params` declares the
//! parameters: its name as MAVLink's common.xml labels it, its unit, its rule and what Kestrel
//! does with it. `check` holds a command to its rules before `commands::parse` acts on it: a
//! field that breaks its rule is DENIED, and the refusal (`Breach`) names the field. The rule
//! table of docs/PORTS-AND-MESSAGES.md ("Commands") is generated from here (`markdown`); a unit
//! test fails when it is stale. Pure.

// GET_HOME_POSITION and REQUEST_AUTOPILOT_CAPABILITIES are superseded in MAVLink, yet MAVProxy
// and MAVSDK send them
#![allow(deprecated)]

use std::f32::consts::TAU;
use std::fmt;

use mavlink::dialects::common::{MavCmd, MavFrame};

use super::commands::{CommandIn, Context, KES_CMD_SIM_HOLD};

/// An empty (unused, reserved) field holds NaN or a finite value at most this far from 0: the
/// 0, -1, 1 or UINT16_MAX clients put in fields they do not use. ±inf, 1e38 or f32::MAX in one
/// is not a placeholder but garbage, and is refused.
pub const UNUSED_BOUND: f32 = 65_535.0;
/// The altitudes a vehicle can be asked for, m AMSL.
pub const ALTITUDE_MIN: f32 = -500.0;
pub const ALTITUDE_MAX: f32 = 10_000.0;
/// An altitude in a relative (or other) frame is at most this far from its reference, m (the
/// span of the AMSL range); with home known it must also land in the AMSL range.
pub const RELATIVE_ALTITUDE_BOUND: f32 = ALTITUDE_MAX - ALTITUDE_MIN;
/// COMMAND_INT's x/y in degE7.
pub const LATITUDE_E7: u32 = 900_000_000;
pub const LONGITUDE_E7: u32 = 1_800_000_000;
/// COMMAND_INT's "not given" for x and y (both).
pub const NOT_GIVEN_E7: i32 = i32::MAX;

/// What NaN means in a field.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Nan {
    /// Not allowed: the field must hold a value.
    Refused,
    /// Allowed, meaning this ("keep the current value", "the default"...).
    Means(&'static str),
}

impl Nan {
    fn allowed(self) -> bool {
        matches!(self, Nan::Means(_))
    }
}

/// A field's rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Rule {
    /// Not used: NaN or within ±`UNUSED_BOUND` (COMMAND_INT's x, y: also INT32_MAX).
    Unused,
    /// A number in `min..=max` (`above_min`: `min` itself excluded), or one of `special`.
    Number {
        min: f32,
        max: f32,
        above_min: bool,
        special: &'static [(f32, &'static str)],
        nan: Nan,
    },
    /// A whole number in `min..=max`, or one of `special`.
    Whole {
        min: f32,
        max: f32,
        special: &'static [(f32, &'static str)],
        nan: Nan,
    },
    /// One of the values of an enum (MAV_BOOL, MAV_RESULT...), each with its name.
    OneOf {
        values: &'static [(f32, &'static str)],
        nan: Nan,
    },
    /// A bit mask of the known bits only.
    Bits {
        known: &'static [(u32, &'static str)],
        nan: Nan,
    },
    /// Degrees in COMMAND_LONG (NaN: not given), degE7 in COMMAND_INT's x (INT32_MAX with y:
    /// not given); latitude and longitude are given both or neither.
    Latitude {
        nan: Nan,
    },
    Longitude {
        nan: Nan,
    },
    /// m: COMMAND_LONG AMSL; COMMAND_INT's z by its frame (GLOBAL, GLOBAL_INT: AMSL; the
    /// RELATIVE_ALT ones: above home, which must then lie in the AMSL range too).
    Altitude {
        nan: Nan,
    },
}

/// One field of a command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Field {
    /// As MAVLink's common.xml labels it ("Empty", "Reserved" for unused ones).
    pub name: &'static str,
    pub unit: &'static str,
    pub rule: Rule,
    /// What Kestrel does with it ("" for an unused field).
    pub note: &'static str,
}

/// COMMAND_INT's `frame`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameRule {
    /// Any frame: the command has no position, or Kestrel reads none of it.
    NotRead,
    /// GLOBAL (0), GLOBAL_RELATIVE_ALT (3), GLOBAL_INT (5), GLOBAL_RELATIVE_ALT_INT (6).
    Global,
}

/// A rule across fields: Some((field, why)) when it is broken.
#[derive(Clone, Copy)]
pub struct Also {
    pub check: fn(&CommandIn) -> Option<(Slot, &'static str)>,
    pub text: &'static str,
}

impl fmt::Debug for Also {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.text)
    }
}

/// The rules of one command.
#[derive(Clone, Copy, Debug)]
pub struct CommandRules {
    pub command: MavCmd,
    /// How a refusal's STATUSTEXT names it ("Takeoff denied: ...").
    pub title: &'static str,
    pub frame: FrameRule,
    /// param1..param7 (COMMAND_INT: param5/param6 are x/y, param7 is z).
    pub params: [Field; 7],
    pub also: Option<Also>,
}

/// Which field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    /// param1..param7 as 0..6.
    Param(usize),
    Frame,
}

/// The value a refused field held.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value {
    Float(f32),
    Int(i32),
    Frame(MavFrame),
}

/// A field that broke its rule: the command is DENIED and the STATUSTEXT (`to_string`) names
/// the field, its value and the rule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Breach {
    pub command: MavCmd,
    pub slot: Slot,
    /// COMMAND_INT (its param5..7 are x, y, z).
    pub int: bool,
    pub value: Value,
    /// A rule across fields, or of the frame; None: the field's own rule.
    pub why: Option<&'static str>,
}

const fn field(name: &'static str, unit: &'static str, rule: Rule, note: &'static str) -> Field {
    Field {
        name,
        unit,
        rule,
        note,
    }
}

const EMPTY: Field = field("Empty", "", Rule::Unused, "");
const RESERVED: Field = field("Reserved", "", Rule::Unused, "");

const fn number(min: f32, max: f32, nan: Nan) -> Rule {
    Rule::Number {
        min,
        max,
        above_min: false,
        special: &[],
        nan,
    }
}

const fn whole(min: f32, max: f32, nan: Nan) -> Rule {
    Rule::Whole {
        min,
        max,
        special: &[],
        nan,
    }
}

/// A yaw in degrees: ±360 covers both -180..180 and 0..360.
const YAW_DEG: Rule = number(-360.0, 360.0, Nan::Means("the current heading"));
const MESSAGE_ID: Rule = whole(0.0, 16_777_215.0, Nan::Refused);
const RESPONSE_TARGET: Rule = Rule::OneOf {
    values: &[
        (0.0, "flight-stack default"),
        (1.0, "requester"),
        (2.0, "broadcast"),
    ],
    nan: Nan::Means("0"),
};
const MAV_BOOL_NAMES: [(f32, &str); 2] = [(0.0, "false"), (1.0, "true")];

const fn latitude(nan: &'static str, note: &'static str) -> Field {
    field(
        "Latitude",
        "deg (x: degE7)",
        Rule::Latitude {
            nan: Nan::Means(nan),
        },
        note,
    )
}

const fn longitude(nan: &'static str, note: &'static str) -> Field {
    field(
        "Longitude",
        "deg (y: degE7)",
        Rule::Longitude {
            nan: Nan::Means(nan),
        },
        note,
    )
}

const fn altitude(nan: Nan, note: &'static str) -> Field {
    field("Altitude", "m", Rule::Altitude { nan }, note)
}

/// Every command `commands::parse` serves; a command not here is UNSUPPORTED.
pub static COMMANDS: &[CommandRules] = &[
    CommandRules {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        title: "Arm/disarm",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Arm",
                "",
                Rule::OneOf {
                    values: &[(1.0, "arm"), (0.0, "disarm")],
                    nan: Nan::Refused,
                },
                "",
            ),
            field(
                "Force",
                "",
                Rule::OneOf {
                    values: &[(0.0, "checked"), (21196.0, "forced")],
                    nan: Nan::Means("0"),
                },
                "21196: arming skips the checks, disarming works in flight",
            ),
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_NAV_TAKEOFF,
        title: "Takeoff",
        frame: FrameRule::Global,
        params: [
            field(
                "Pitch",
                "deg",
                number(-90.0, 90.0, Nan::Means("none")),
                "not read (a multicopter climbs straight up); QGC sends -1",
            ),
            EMPTY,
            field(
                "Flags",
                "",
                Rule::Bits {
                    known: &[(1, "HORIZONTAL_POSITION_NOT_REQUIRED")],
                    nan: Nan::Means("0"),
                },
                "not read",
            ),
            field(
                "Yaw",
                "deg",
                YAW_DEG,
                "not read: the vehicle keeps its heading",
            ),
            latitude("here", "not read: the vehicle takes off where it is"),
            longitude("here", "not read"),
            altitude(
                Nan::Means("home + MIS_TAKEOFF_ALT"),
                "COMMAND_LONG: the commander reads a value below home's altitude as metres above home (MAVProxy's `takeoff 10`)",
            ),
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_NAV_LAND,
        title: "Land",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Abort Alt",
                "m",
                number(0.0, ALTITUDE_MAX, Nan::Means("the default")),
                "not read",
            ),
            field(
                "Land Mode",
                "",
                Rule::OneOf {
                    values: &[(0.0, "DISABLED"), (1.0, "OPPORTUNISTIC"), (2.0, "REQUIRED")],
                    nan: Nan::Means("0"),
                },
                "not read: no beacon, a normal landing (as MAVLink says for 1 and 2)",
            ),
            EMPTY,
            field("Yaw Angle", "deg", YAW_DEG, "not read"),
            latitude("here", "not read: the vehicle lands where it is (as PX4)"),
            longitude("here", "not read"),
            altitude(Nan::Means("the ground"), "not read"),
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_DO_LAND_START,
        title: "Land start",
        frame: FrameRule::NotRead,
        params: [
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
            latitude(
                "not given",
                "not read (MAVLink: ignored in commands, 0); MAVProxy's `land`",
            ),
            longitude("not given", "not read"),
            altitude(Nan::Means("not given"), "not read"),
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
        title: "Return",
        frame: FrameRule::NotRead,
        params: [EMPTY, EMPTY, EMPTY, EMPTY, EMPTY, EMPTY, EMPTY],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_DO_REPOSITION,
        title: "Reposition",
        frame: FrameRule::Global,
        params: [
            field(
                "Speed",
                "m/s",
                Rule::Number {
                    min: 0.0,
                    max: 100.0,
                    above_min: true,
                    special: &[(-1.0, "the default")],
                    nan: Nan::Means("the default"),
                },
                "the ground speed of this go-to",
            ),
            field(
                "Bitmask",
                "",
                Rule::Bits {
                    known: &[(1, "CHANGE_MODE"), (2, "RELATIVE_YAW")],
                    nan: Nan::Means("0"),
                },
                "CHANGE_MODE: Hold (AUTO.LOITER) to go there, else honoured in Hold only; RELATIVE_YAW with a yaw: UNSUPPORTED",
            ),
            field(
                "Radius",
                "m",
                number(0.0, 10_000.0, Nan::Means("none")),
                "not read (a plane's loiter radius)",
            ),
            field(
                "Yaw",
                "rad",
                number(-TAU, TAU, Nan::Means("the current heading")),
                "the heading at the goal, from north (MAVSDK's goto_location sends radians)",
            ),
            latitude("keep the current position", ""),
            longitude("keep the current position", ""),
            altitude(
                Nan::Means("keep the current altitude"),
                "all of p5-p7 NaN with p1 -1, p2 1: QGC's pause (hold here)",
            ),
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_DO_CHANGE_SPEED,
        title: "Speed change",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Speed Type",
                "",
                Rule::OneOf {
                    values: &[
                        (0.0, "AIRSPEED"),
                        (1.0, "GROUNDSPEED"),
                        (2.0, "CLIMB_SPEED"),
                        (3.0, "DESCENT_SPEED"),
                    ],
                    nan: Nan::Means("1"),
                },
                "0 and 1 alike (a multicopter); 2, 3: UNSUPPORTED",
            ),
            field(
                "Speed",
                "m/s",
                Rule::Number {
                    min: 0.0,
                    max: 100.0,
                    above_min: true,
                    special: &[(-1.0, "no change"), (-2.0, "back to MPC_XY_CRUISE")],
                    nan: Nan::Refused,
                },
                "the auto modes' ground speed; -1: ACCEPTED, nothing sent on",
            ),
            field(
                "Throttle",
                "%",
                Rule::Number {
                    min: 0.0,
                    max: 100.0,
                    above_min: false,
                    special: &[(-1.0, "no change"), (-2.0, "the default")],
                    nan: Nan::Means("no change"),
                },
                "not read (no throttle setpoint on a multicopter)",
            ),
            RESERVED,
            RESERVED,
            RESERVED,
            RESERVED,
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_DO_SET_HOME,
        title: "Set home",
        frame: FrameRule::Global,
        params: [
            field(
                "Use Current",
                "",
                Rule::OneOf {
                    values: &[(1.0, "here"), (0.0, "at p5-p7")],
                    nan: Nan::Refused,
                },
                "",
            ),
            field(
                "Roll",
                "deg",
                number(-180.0, 180.0, Nan::Means("not set")),
                "not read",
            ),
            field(
                "Pitch",
                "deg",
                number(-90.0, 90.0, Nan::Means("not set")),
                "not read",
            ),
            field(
                "Yaw",
                "deg",
                number(-180.0, 180.0, Nan::Means("the default heading")),
                "not read",
            ),
            latitude("not given", "needed with p1 0"),
            longitude("not given", "needed with p1 0"),
            altitude(Nan::Means("not given"), "needed with p1 0"),
        ],
        also: Some(Also {
            check: set_home_position,
            text: "p1 0: p5/p6 (x/y) and p7 given",
        }),
    },
    CommandRules {
        command: MavCmd::MAV_CMD_GET_HOME_POSITION,
        title: "Home request",
        frame: FrameRule::NotRead,
        params: [
            RESERVED, RESERVED, RESERVED, RESERVED, RESERVED, RESERVED, RESERVED,
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_MISSION_START,
        title: "Mission start",
        frame: FrameRule::NotRead,
        params: [
            field(
                "First Item",
                "",
                whole(0.0, 65_535.0, Nan::Means("where the mission is")),
                "",
            ),
            field(
                "Last Item",
                "",
                whole(0.0, 65_535.0, Nan::Means("the last")),
                "not read: the mission runs to its end (as PX4)",
            ),
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
        title: "Mission item",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Number",
                "",
                Rule::Whole {
                    min: 0.0,
                    max: 65_535.0,
                    special: &[(-1.0, "the current item")],
                    nan: Nan::Refused,
                },
                "-1 (a reset only): UNSUPPORTED",
            ),
            field(
                "Reset Mission",
                "",
                Rule::OneOf {
                    values: &MAV_BOOL_NAMES,
                    nan: Nan::Means("0"),
                },
                "not read: the jump counters are reset always",
            ),
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        title: "Mode change",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Mode",
                "",
                Rule::Bits {
                    known: &[
                        (1, "CUSTOM_MODE_ENABLED"),
                        (2, "TEST_ENABLED"),
                        (4, "AUTO_ENABLED"),
                        (8, "GUIDED_ENABLED"),
                        (16, "STABILIZE_ENABLED"),
                        (32, "HIL_ENABLED"),
                        (64, "MANUAL_INPUT_ENABLED"),
                        (128, "SAFETY_ARMED"),
                    ],
                    nan: Nan::Refused,
                },
                "CUSTOM_MODE_ENABLED needed (PX4 reads its own modes only); the other bits not read",
            ),
            field(
                "Custom Mode",
                "",
                whole(0.0, 255.0, Nan::Refused),
                "PX4's main mode; one Kestrel lacks (MANUAL, ACRO, STABILIZED...): UNSUPPORTED",
            ),
            field(
                "Custom Submode",
                "",
                whole(0.0, 255.0, Nan::Means("0")),
                "PX4's sub mode",
            ),
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
        ],
        also: Some(Also {
            check: set_mode_custom,
            text: "p1 has CUSTOM_MODE_ENABLED (1)",
        }),
    },
    CommandRules {
        command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
        title: "Message request",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Message ID",
                "",
                MESSAGE_ID,
                "one Kestrel does not send: UNSUPPORTED",
            ),
            field(
                "Req Param 1",
                "",
                Rule::Unused,
                "not read (no message Kestrel sends takes one)",
            ),
            field("Req Param 2", "", Rule::Unused, "not read"),
            field("Req Param 3", "", Rule::Unused, "not read"),
            field("Req Param 4", "", Rule::Unused, "not read"),
            field("Req Param 5", "", Rule::Unused, "not read"),
            field(
                "Response Target",
                "",
                RESPONSE_TARGET,
                "not read: to the requester",
            ),
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        title: "Capabilities request",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Version",
                "",
                Rule::OneOf {
                    values: &MAV_BOOL_NAMES,
                    nan: Nan::Means("1"),
                },
                "answered whatever it is (as PX4)",
            ),
            RESERVED,
            RESERVED,
            RESERVED,
            RESERVED,
            RESERVED,
            RESERVED,
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        title: "Message interval",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Message ID",
                "",
                MESSAGE_ID,
                "one Kestrel does not send: UNSUPPORTED",
            ),
            field(
                "Interval",
                "us",
                Rule::Number {
                    min: 0.0,
                    max: 2e9,
                    above_min: false,
                    special: &[(-1.0, "off")],
                    nan: Nan::Refused,
                },
                "0: the default rate; > 0 clamped to 1000...100 000 000 (at most 2e9, as MESSAGE_INTERVAL's int32 says it)",
            ),
            field("Req Param 3", "", Rule::Unused, "not read (no index)"),
            field("Req Param 4", "", Rule::Unused, "not read"),
            field("Req Param 5", "", Rule::Unused, "not read"),
            field("Req Param 6", "", Rule::Unused, "not read"),
            field(
                "Response Target",
                "",
                RESPONSE_TARGET,
                "not read: the link's peers",
            ),
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
        title: "Parameter storage",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Parameter Storage",
                "",
                Rule::OneOf {
                    values: &[
                        (0.0, "READ_PERSISTENT"),
                        (1.0, "WRITE_PERSISTENT"),
                        (2.0, "RESET_FACTORY_DEFAULT"),
                        (3.0, "RESET_SENSOR_DEFAULT"),
                        (4.0, "RESET_ALL_DEFAULT"),
                    ],
                    nan: Nan::Refused,
                },
                "3, 4: UNSUPPORTED",
            ),
            RESERVED,
            field(
                "Logging Rate",
                "Hz",
                Rule::Whole {
                    min: 0.0,
                    max: 100_000.0,
                    special: &[(-1.0, "stop")],
                    nan: Nan::Means("0"),
                },
                "not read (no onboard log)",
            ),
            RESERVED,
            EMPTY,
            EMPTY,
            EMPTY,
        ],
        also: None,
    },
    CommandRules {
        command: MavCmd::MAV_CMD_RUN_PREARM_CHECKS,
        title: "Preflight check",
        frame: FrameRule::NotRead,
        params: [EMPTY, EMPTY, EMPTY, EMPTY, EMPTY, EMPTY, EMPTY],
        also: None,
    },
    CommandRules {
        command: KES_CMD_SIM_HOLD,
        title: "Simulation hold",
        frame: FrameRule::NotRead,
        params: [
            field(
                "Time",
                "s",
                Rule::Number {
                    min: -1e9,
                    max: 1e9,
                    above_min: false,
                    special: &[(f32::INFINITY, "at no time")],
                    nan: Nan::Means("release"),
                },
                "the simulated time to hold at, to the ms; negative: release; inf: only with an event",
            ),
            field(
                "Events",
                "",
                Rule::Bits {
                    known: &[(1, "DISARMED"), (2, "MISSION_COMPLETE")],
                    nan: Nan::Means("0"),
                },
                "hold also at the first sample at which one holds",
            ),
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
            EMPTY,
        ],
        also: Some(Also {
            check: sim_hold_at_no_time,
            text: "p1 inf needs an event in p2",
        }),
    },
];

/// DO_SET_HOME at a point (p1 0) needs the point.
fn set_home_position(c: &CommandIn) -> Option<(Slot, &'static str)> {
    const WHY: &str = "not given, needed with param1 0";
    if c.params[0] != 0.0 {
        return None;
    }
    let given = match c.int {
        Some(i) => i.x != NOT_GIVEN_E7,
        None => !c.params[4].is_nan(),
    };
    if !given {
        Some((Slot::Param(4), WHY))
    } else if c.params[6].is_nan() {
        Some((Slot::Param(6), WHY))
    } else {
        None
    }
}

/// DO_SET_MODE: PX4 reads its own custom modes only.
fn set_mode_custom(c: &CommandIn) -> Option<(Slot, &'static str)> {
    let base = c.params[0];
    (base.is_finite() && (base as u32) & 1 == 0)
        .then_some((Slot::Param(0), "lacks CUSTOM_MODE_ENABLED (1)"))
}

/// KES_CMD_SIM_HOLD at no time holds on an event or never.
fn sim_hold_at_no_time(c: &CommandIn) -> Option<(Slot, &'static str)> {
    let events = c.params[1];
    (c.params[0] == f32::INFINITY && (events.is_nan() || events == 0.0))
        .then_some((Slot::Param(0), "needs an event in param2"))
}

/// The rules of `command`; None: not served (UNSUPPORTED).
pub fn rules(command: MavCmd) -> Option<&'static CommandRules> {
    COMMANDS.iter().find(|r| r.command == command)
}

/// A value as a STATUSTEXT shows it: "inf", "NaN", "1e38", "47.397743".
pub fn show(v: f32) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else if v != 0.0 && (v.abs() >= 1e10 || v.abs() < 1e-4) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn range_text(min: f32, max: f32, above_min: bool) -> String {
    if min == -max && !above_min {
        format!("±{}", show(max))
    } else if above_min {
        format!(">{}..{}", show(min), show(max))
    } else {
        format!("{}..{}", show(min), show(max))
    }
}

fn specials_text(special: &[(f32, &str)]) -> String {
    special
        .iter()
        .map(|(v, _)| show(*v))
        .collect::<Vec<_>>()
        .join(", ")
}

fn whole_number(v: f32) -> bool {
    v.is_finite() && v.fract() == 0.0
}

/// Is a degE7 COMMAND_INT x/y within `bound`, or both not given?
fn e7_ok(v: i32, other: i32, bound: u32) -> bool {
    (v == NOT_GIVEN_E7 && other == NOT_GIVEN_E7) || v.unsigned_abs() <= bound
}

/// How a COMMAND_INT's frame places z.
enum AltFrame {
    Amsl,
    Relative,
    Other,
}

fn alt_frame(c: &CommandIn) -> AltFrame {
    match c.int.map(|i| i.frame) {
        None | Some(MavFrame::MAV_FRAME_GLOBAL) | Some(MavFrame::MAV_FRAME_GLOBAL_INT) => {
            AltFrame::Amsl
        }
        Some(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT)
        | Some(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) => AltFrame::Relative,
        Some(_) => AltFrame::Other,
    }
}

/// The frames a command with a position takes.
pub fn global_frame(f: MavFrame) -> bool {
    matches!(
        f,
        MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_INT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    )
}

impl Rule {
    /// Does a plain number `v` obey the rule? (Latitude, longitude and altitude take the
    /// command: `field_ok`.)
    pub fn admits(&self, v: f32) -> bool {
        match *self {
            Rule::Unused => v.is_nan() || v.abs() <= UNUSED_BOUND,
            Rule::Number {
                min,
                max,
                above_min,
                special,
                nan,
            } => {
                if v.is_nan() {
                    return nan.allowed();
                }
                special.iter().any(|(s, _)| *s == v)
                    || (v.is_finite() && (if above_min { v > min } else { v >= min }) && v <= max)
            }
            Rule::Whole {
                min,
                max,
                special,
                nan,
            } => {
                if v.is_nan() {
                    return nan.allowed();
                }
                special.iter().any(|(s, _)| *s == v) || (whole_number(v) && v >= min && v <= max)
            }
            Rule::OneOf { values, nan } => {
                if v.is_nan() {
                    return nan.allowed();
                }
                values.iter().any(|(s, _)| *s == v)
            }
            Rule::Bits { known, nan } => {
                if v.is_nan() {
                    return nan.allowed();
                }
                let mask = known.iter().fold(0u32, |m, (b, _)| m | b);
                whole_number(v) && v >= 0.0 && v <= mask as f32 && (v as u32) & !mask == 0
            }
            Rule::Latitude { .. } => v.is_nan() || v.abs() <= 90.0,
            Rule::Longitude { .. } => v.is_nan() || v.abs() <= 180.0,
            Rule::Altitude { nan } => {
                if v.is_nan() {
                    return nan.allowed();
                }
                v.is_finite() && v.abs() <= RELATIVE_ALTITUDE_BOUND
            }
        }
    }

    /// What a refusal says of a value that breaks the rule ("not in ±360"); `xy`: COMMAND_INT's
    /// x or y.
    pub fn complaint(&self, xy: bool) -> String {
        match *self {
            Rule::Unused if xy => {
                format!("not INT32_MAX or within ±{} (unused)", show(UNUSED_BOUND))
            }
            Rule::Unused => format!("not NaN or within ±{} (unused)", show(UNUSED_BOUND)),
            Rule::Number {
                min,
                max,
                above_min,
                special,
                ..
            } => {
                let range = range_text(min, max, above_min);
                if special.is_empty() {
                    format!("not in {range}")
                } else {
                    format!("not {} or in {range}", specials_text(special))
                }
            }
            Rule::Whole {
                min, max, special, ..
            } => {
                let range = range_text(min, max, false);
                if special.is_empty() {
                    format!("not a whole number in {range}")
                } else {
                    format!(
                        "not {} or a whole number in {range}",
                        specials_text(special)
                    )
                }
            }
            Rule::OneOf { values, .. } => format!("not one of {}", specials_text(values)),
            Rule::Bits { known, .. } => format!(
                "not a bit mask of {}",
                known
                    .iter()
                    .map(|(b, _)| b.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Rule::Latitude { .. } if xy => format!("not in ±{LATITUDE_E7}"),
            Rule::Latitude { .. } => "not in ±90".into(),
            Rule::Longitude { .. } if xy => format!("not in ±{LONGITUDE_E7}"),
            Rule::Longitude { .. } => "not in ±180".into(),
            Rule::Altitude { .. } => format!(
                "not in {}..{} m AMSL",
                show(ALTITUDE_MIN),
                show(ALTITUDE_MAX)
            ),
        }
    }

    /// The rule as docs/PORTS-AND-MESSAGES.md says it; `xy`: the field is param5 or param6.
    pub fn describe(&self, xy: bool) -> String {
        let nan_text = |nan: Nan| match nan {
            Nan::Refused => "; NaN refused".to_string(),
            Nan::Means(m) => format!("; NaN: {m}"),
        };
        let specials = |special: &[(f32, &str)]| {
            special
                .iter()
                .map(|(v, m)| format!("{}: {m}, ", show(*v)))
                .collect::<String>()
        };
        match *self {
            Rule::Unused if xy => format!(
                "unused: NaN or within ±{} (x, y: INT32_MAX too)",
                show(UNUSED_BOUND)
            ),
            Rule::Unused => format!("unused: NaN or within ±{}", show(UNUSED_BOUND)),
            Rule::Number {
                min,
                max,
                above_min,
                special,
                nan,
            } => format!(
                "{}{}{}",
                specials(special),
                range_text(min, max, above_min),
                nan_text(nan)
            ),
            Rule::Whole {
                min,
                max,
                special,
                nan,
            } => format!(
                "{}whole number {}{}",
                specials(special),
                range_text(min, max, false),
                nan_text(nan)
            ),
            Rule::OneOf { values, nan } => {
                let v = specials(values);
                format!("one of {}{}", v.trim_end_matches(", "), nan_text(nan))
            }
            Rule::Bits { known, nan } => format!(
                "bit mask of {}{}",
                known
                    .iter()
                    .map(|(b, m)| format!("{b} {m}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                nan_text(nan)
            ),
            Rule::Latitude { nan } => format!(
                "±90 deg; x: ±{LATITUDE_E7} degE7; latitude and longitude both or neither{}",
                nan_text(nan).replace("NaN", "NaN (x = y = INT32_MAX)")
            ),
            Rule::Longitude { nan } => format!(
                "±180 deg; y: ±{LONGITUDE_E7} degE7{}",
                nan_text(nan).replace("NaN", "NaN (x = y = INT32_MAX)")
            ),
            Rule::Altitude { nan } => format!(
                "{}..{} m AMSL; COMMAND_INT z by its frame, a RELATIVE_ALT one from home (which must be known: else TEMPORARILY_REJECTED){}",
                show(ALTITUDE_MIN),
                show(ALTITUDE_MAX),
                nan_text(nan)
            ),
        }
    }
}

/// The field `i` (0..6) of `c` against `rule`: Err(why) when broken (None: the rule's own
/// complaint).
fn field_ok(
    rule: &Rule,
    c: &CommandIn,
    ctx: &Context,
    i: usize,
) -> Result<(), Option<&'static str>> {
    let v = c.params[i];
    match (rule, c.int, i) {
        (Rule::Unused, Some(a), 4 | 5) => {
            let n = if i == 4 { a.x } else { a.y };
            (n == NOT_GIVEN_E7 || n.unsigned_abs() <= UNUSED_BOUND as u32)
                .then_some(())
                .ok_or(None)
        }
        (Rule::Latitude { .. }, Some(a), 4) => {
            e7_ok(a.x, a.y, LATITUDE_E7).then_some(()).ok_or(None)
        }
        (Rule::Longitude { .. }, Some(a), 5) => {
            e7_ok(a.y, a.x, LONGITUDE_E7).then_some(()).ok_or(None)
        }
        (Rule::Latitude { .. } | Rule::Longitude { .. }, None, 4 | 5) => {
            let other = c.params[9 - i];
            // the other coordinate as a value (one that breaks its own rule is named itself)
            let other_given = other.is_finite() && other.abs() <= if i == 4 { 180.0 } else { 90.0 };
            if v.is_nan() {
                if !other_given {
                    Ok(())
                } else if i == 4 {
                    Err(Some("while param6 is given"))
                } else {
                    Err(Some("while param5 is given"))
                }
            } else if rule.admits(v) {
                Ok(())
            } else {
                Err(None)
            }
        }
        (Rule::Altitude { nan }, _, _) => {
            if v.is_nan() {
                return nan.allowed().then_some(()).ok_or(None);
            }
            if !v.is_finite() {
                return Err(None);
            }
            match alt_frame(c) {
                AltFrame::Amsl => (ALTITUDE_MIN..=ALTITUDE_MAX)
                    .contains(&v)
                    .then_some(())
                    .ok_or(None),
                AltFrame::Relative => {
                    const FROM_HOME: &str = "not in -500..10000 m AMSL from home";
                    match ctx.home_altitude {
                        Some(h) => (ALTITUDE_MIN as f64..=ALTITUDE_MAX as f64)
                            .contains(&(v as f64 + h))
                            .then_some(())
                            .ok_or(Some(FROM_HOME)),
                        // no home yet: TEMPORARILY_REJECTED by `commands::parse`
                        None => (v.abs() <= RELATIVE_ALTITUDE_BOUND)
                            .then_some(())
                            .ok_or(Some(FROM_HOME)),
                    }
                }
                AltFrame::Other => rule.admits(v).then_some(()).ok_or(None),
            }
        }
        _ => rule.admits(v).then_some(()).ok_or(None),
    }
}

/// Does field `slot` of `c` obey its own rule (the frame: its frame rule)?
pub fn obeys(rules: &CommandRules, c: &CommandIn, ctx: &Context, slot: Slot) -> bool {
    match slot {
        Slot::Frame => match (rules.frame, c.int) {
            (FrameRule::Global, Some(i)) => global_frame(i.frame),
            _ => true,
        },
        Slot::Param(i) => field_ok(&rules.params[i].rule, c, ctx, i).is_ok(),
    }
}

fn breach(c: &CommandIn, slot: Slot, why: Option<&'static str>) -> Breach {
    let value = match (slot, c.int) {
        (Slot::Frame, Some(i)) => Value::Frame(i.frame),
        (Slot::Param(4), Some(i)) => Value::Int(i.x),
        (Slot::Param(5), Some(i)) => Value::Int(i.y),
        (Slot::Param(k), _) => Value::Float(c.params[k]),
        (Slot::Frame, None) => Value::Float(f32::NAN),
    };
    Breach {
        command: c.command,
        slot,
        int: c.int.is_some(),
        value,
        why,
    }
}

/// Holds `c` to the rules of its command: the frame, each field in order, then the rules
/// across fields. Err: the first field that breaks its rule.
pub fn check(rules: &CommandRules, c: &CommandIn, ctx: &Context) -> Result<(), Breach> {
    if !obeys(rules, c, ctx, Slot::Frame) {
        return Err(breach(
            c,
            Slot::Frame,
            Some("not a global frame (0, 3, 5, 6)"),
        ));
    }
    for (i, f) in rules.params.iter().enumerate() {
        if let Err(why) = field_ok(&f.rule, c, ctx, i) {
            return Err(breach(c, Slot::Param(i), why));
        }
    }
    if let Some(also) = rules.also {
        if let Some((slot, why)) = (also.check)(c) {
            return Err(breach(c, slot, Some(why)));
        }
    }
    Ok(())
}

/// How a field is named: "param4", and for COMMAND_INT "x", "y", "z".
pub fn slot_name(slot: Slot, int: bool) -> String {
    match (slot, int) {
        (Slot::Frame, _) => "frame".into(),
        (Slot::Param(4), true) => "x".into(),
        (Slot::Param(5), true) => "y".into(),
        (Slot::Param(6), true) => "z".into(),
        (Slot::Param(i), _) => format!("param{}", i + 1),
    }
}

fn frame_name(f: MavFrame) -> String {
    let s = format!("{f:?}");
    s.strip_prefix("MAV_FRAME_").unwrap_or(&s).to_string()
}

impl fmt::Display for Breach {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let rules = rules(self.command);
        let title = rules.map_or("Command", |r| r.title);
        let value = match self.value {
            Value::Float(v) => show(v),
            Value::Int(n) => n.to_string(),
            Value::Frame(fr) => frame_name(fr),
        };
        let slot = slot_name(self.slot, self.int);
        match self.slot {
            Slot::Frame => write!(
                f,
                "{title} denied: {slot} {value} {}",
                self.why.unwrap_or("not a global frame")
            ),
            Slot::Param(i) => {
                let field = rules.map(|r| r.params[i]);
                let name = field.map_or("", |fd| fd.name);
                let why = match (self.why, field) {
                    (Some(w), _) => w.to_string(),
                    (None, Some(fd)) => fd.rule.complaint(self.int && (i == 4 || i == 5)),
                    (None, None) => "refused".into(),
                };
                write!(f, "{title} denied: {slot} {name} {value} {why}")
            }
        }
    }
}

fn command_name(c: MavCmd) -> String {
    if c == KES_CMD_SIM_HOLD {
        return "KES_CMD_SIM_HOLD = USER_1".into();
    }
    let s = format!("{c:?}");
    s.strip_prefix("MAV_CMD_").unwrap_or(&s).to_string()
}

fn slots_text(from: usize, to: usize) -> String {
    let one = |i: usize| match i {
        4 => "p5 / x".to_string(),
        5 => "p6 / y".to_string(),
        6 => "p7 / z".to_string(),
        _ => format!("p{}", i + 1),
    };
    if from == to {
        one(from)
    } else {
        format!("p{}–p{}", from + 1, to + 1)
    }
}

/// The rule table of docs/PORTS-AND-MESSAGES.md "Commands", between its markers.
pub fn markdown() -> String {
    let mut s = String::from(
        "| command (id) | field | name | unit | rule | Kestrel |\n|---|---|---|---|---|---|\n",
    );
    for r in COMMANDS {
        let mut first = format!("{} ({})", command_name(r.command), r.command as u32);
        let mut row = |s: &mut String, slot: String, f: &Field, rule: String| {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} |\n",
                std::mem::take(&mut first),
                slot,
                f.name,
                f.unit,
                rule,
                f.note
            ));
        };
        if r.frame == FrameRule::Global {
            let frame = field("", "", Rule::Unused, "any other frame: DENIED");
            row(
                &mut s,
                "frame (COMMAND_INT)".into(),
                &frame,
                "GLOBAL (0), GLOBAL_RELATIVE_ALT (3), GLOBAL_INT (5), GLOBAL_RELATIVE_ALT_INT (6)"
                    .into(),
            );
        }
        let mut i = 0;
        while i < 7 {
            let f = &r.params[i];
            // consecutive unused fields of one name share a row
            let mut j = i;
            while f.rule == Rule::Unused && f.note.is_empty() && j + 1 < 7 && r.params[j + 1] == *f
            {
                j += 1;
            }
            let xy = (i..=j).any(|k| k == 4 || k == 5);
            row(&mut s, slots_text(i, j), f, f.rule.describe(xy));
            i = j + 1;
        }
        if let Some(also) = r.also {
            let f = field("", "", Rule::Unused, "");
            row(&mut s, "also".into(), &f, also.text.into());
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    const DOC: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/PORTS-AND-MESSAGES.md");
    const BEGIN: &str = "<!-- BEGIN command rules";
    const END: &str = "<!-- END command rules -->";

    #[test]
    fn the_table_is_sound() {
        let mut seen = std::collections::HashSet::new();
        for r in COMMANDS {
            assert!(seen.insert(r.command as u32), "{:?} twice", r.command);
            assert!(
                !r.title.is_empty() && r.title.len() <= 20,
                "{:?}",
                r.command
            );
            for (i, f) in r.params.iter().enumerate() {
                assert!(!f.name.is_empty(), "{:?} param{}", r.command, i + 1);
                for text in [f.name, f.unit, f.note] {
                    assert!(!text.contains('|'), "{text}: breaks the Markdown table");
                }
                // x and y are integers: they take only these rules
                if i == 4 || i == 5 {
                    assert!(
                        matches!(
                            f.rule,
                            Rule::Unused | Rule::Latitude { .. } | Rule::Longitude { .. }
                        ),
                        "{:?} param{}",
                        r.command,
                        i + 1
                    );
                }
                if matches!(f.rule, Rule::Latitude { .. }) {
                    assert_eq!(i, 4);
                    assert!(matches!(r.params[5].rule, Rule::Longitude { .. }));
                }
                if let Rule::Number { min, max, .. } | Rule::Whole { min, max, .. } = f.rule {
                    assert!(min < max && min.is_finite() && max.is_finite());
                }
            }
            // every command with a position checks its frame, or reads none of it
            if r.frame == FrameRule::Global {
                assert!(matches!(r.params[6].rule, Rule::Altitude { .. }));
            }
        }
        assert_eq!(COMMANDS.len(), 18);
    }

    #[test]
    fn a_breach_names_its_field_within_one_statustext_chunk() {
        let c = CommandIn {
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            params: [0.0, 0.0, 0.0, f32::INFINITY, f32::NAN, f32::NAN, f32::NAN],
            int: None,
            confirmation: Some(0),
        };
        let b = check(rules(c.command).unwrap(), &c, &Context::default()).unwrap_err();
        let text = b.to_string();
        assert_eq!(text, "Takeoff denied: param4 Yaw inf not in ±360");
        assert!(text.len() <= 50);
        assert_eq!(show(1e38), "1e38");
        assert_eq!(show(-f32::MAX), "-3.4028235e38");
        assert_eq!(show(47.5), "47.5");
        assert_eq!(show(-0.0), "-0");
    }

    fn block(doc: &str) -> Option<(usize, usize)> {
        let begin = doc.find(BEGIN)?;
        let start = begin + doc[begin..].find('\n')? + 1;
        let end = doc[start..].find(END)? + start;
        Some((start, end))
    }

    /// The table in docs/PORTS-AND-MESSAGES.md is `markdown()`; `KESTREL_BLESS=1` rewrites it.
    #[test]
    fn the_docs_table_is_generated_from_the_rules() {
        let doc = std::fs::read_to_string(DOC).unwrap();
        let (start, end) = block(&doc).unwrap_or_else(|| {
            panic!("docs/PORTS-AND-MESSAGES.md has no `{BEGIN} ... -->` ... `{END}` block")
        });
        let want = markdown();
        if doc[start..end] == want {
            return;
        }
        if std::env::var("KESTREL_BLESS").is_ok_and(|v| v == "1") {
            let fresh = format!("{}{}{}", &doc[..start], want, &doc[end..]);
            std::fs::write(DOC, fresh).unwrap();
            return;
        }
        panic!(
            "docs/PORTS-AND-MESSAGES.md's command rule table is stale: regenerate it with \
             `KESTREL_BLESS=1 cargo test --release --lib link::gcs::command_rules`, or put this \
             between its markers:\n{want}"
        );
    }
}
