//! Every field of every command Kestrel serves, declared once, as `src/params` declares the
//! parameters: its name as MAVLink's common.xml labels it, its unit, its rule and what Kestrel
//! does with it. `check` holds a command to its rules before `commands::parse` acts on it: a
//! field that breaks its rule is DENIED, and the refusal (`Breach`) names the field. The rule
//! table of docs/PORTS-AND-MESSAGES.md ("Commands") is generated from here (`markdown`); a unit
//! test fails when it is stale. Pure. The table is declared by command family (`flight`,
//! `home_mission_mode`, `system`), the types and the table's shared fields here; `check` holds
//! a command to its rules, `text` says them.

// GET_HOME_POSITION and REQUEST_AUTOPILOT_CAPABILITIES are superseded in MAVLink, yet MAVProxy
// and MAVSDK send them (for every file of this folder)
#![allow(deprecated)]

use std::fmt;

use mavlink::dialects::common::{MavCmd, MavFrame};

use super::commands::CommandIn;

mod check;
mod flight;
mod home_mission_mode;
mod system;
mod text;

pub use check::{check, global_frame, obeys};
pub use text::{markdown, show, slot_name};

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

/// Every command `commands::parse` serves; a command not here is UNSUPPORTED. Declared by
/// family (`flight`, `home_mission_mode`, `system`), in this order (the docs' table's).
pub static COMMANDS: &[CommandRules] = &ALL;

/// How many commands Kestrel serves.
const SERVED: usize =
    flight::COMMANDS.len() + home_mission_mode::COMMANDS.len() + system::COMMANDS.len();

const ALL: [CommandRules; SERVED] = concat([
    &flight::COMMANDS,
    &home_mission_mode::COMMANDS,
    &system::COMMANDS,
]);

/// The families one after another, at compile time.
const fn concat<const N: usize>(families: [&[CommandRules]; 3]) -> [CommandRules; N] {
    let mut all = [families[0][0]; N];
    let (mut n, mut f) = (0, 0);
    while f < families.len() {
        let mut i = 0;
        while i < families[f].len() {
            all[n] = families[f][i];
            n += 1;
            i += 1;
        }
        f += 1;
    }
    assert!(n == N);
    all
}

/// The rules of `command`; None: not served (UNSUPPORTED).
pub fn rules(command: MavCmd) -> Option<&'static CommandRules> {
    COMMANDS.iter().find(|r| r.command == command)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
