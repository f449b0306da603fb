//! The rules of the commands that fly: arm and disarm, take off, land, return, go to a point,
//! change speed.
use std::f32::consts::TAU;

use super::*;

pub(super) const COMMANDS: [CommandRules; 7] = [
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
];
