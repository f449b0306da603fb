//! How the rules are said: a value as a STATUSTEXT shows it, a breach's refusal naming its
//! field, and the rule table of docs/PORTS-AND-MESSAGES.md ("Commands"), generated.

use std::fmt;

use mavlink::dialects::common::{MavCmd, MavFrame};

use super::super::commands::KES_CMD_SIM_HOLD;
use super::*;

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

impl Rule {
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
    use super::super::super::commands::{CommandIn, Context};
    use super::*;

    const DOC: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/PORTS-AND-MESSAGES.md");
    const BEGIN: &str = "<!-- BEGIN command rules";
    const END: &str = "<!-- END command rules -->";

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
