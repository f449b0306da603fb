//! The rules of the commands that set where home is, where the mission stands, and the mode;
//! with the rules across their fields.

use super::*;

pub(super) const COMMANDS: [CommandRules; 5] = [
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
