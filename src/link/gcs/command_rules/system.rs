//! The rules of the commands about the link and the simulation: message requests and
//! intervals, parameter storage, the preflight check, KES_CMD_SIM_HOLD; with the hold's rule
//! across its fields.
use super::super::commands::KES_CMD_SIM_HOLD;

use super::*;

pub(super) const COMMANDS: [CommandRules; 6] = [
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

/// KES_CMD_SIM_HOLD at no time holds on an event or never.
fn sim_hold_at_no_time(c: &CommandIn) -> Option<(Slot, &'static str)> {
    let events = c.params[1];
    (c.params[0] == f32::INFINITY && (events.is_nan() || events == 0.0))
        .then_some((Slot::Param(0), "needs an event in param2"))
}
