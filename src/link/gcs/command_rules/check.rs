//! Holding a command to its rules: each field against its own rule (latitude, longitude and
//! altitude with the command's frame and home), the frame, then the rules across fields; the
//! first breach names its field.

use mavlink::dialects::common::MavFrame;

use super::super::commands::{CommandIn, Context};
use super::*;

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
