//! STATUSTEXT: chunked as MAVLink 2 defines, stripped of control characters, and rate-limited
//! per cause so that no input can make a link flood its ground stations with text. Pure.

use std::time::Instant;

use mavlink::dialects::common::{MavMessage, MavSeverity, STATUSTEXT_DATA};

use super::peers::TokenBucket;

/// The text with every control character (ESC, BEL, NUL, newlines...) shown as `?`.
pub fn printable(text: &str) -> String {
    text.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

/// The STATUSTEXT messages of `text`: one of up to 50 bytes with id 0, or 50-byte chunks
/// sharing the id `chunk_id` (clients that ignore chunks still see the first 50 bytes).
pub fn messages(severity: MavSeverity, text: &str, chunk_id: u16) -> Vec<MavMessage> {
    let bytes = text.as_bytes();
    let mut chunks: Vec<&[u8]> = if bytes.len() <= 50 {
        vec![bytes]
    } else {
        bytes.chunks(50).collect()
    };
    if chunks.len() > 1 && bytes.len().is_multiple_of(50) {
        // the last chunk is the one with a NUL: a text of exactly 100, 150... bytes needs one more
        chunks.push(&[]);
    }
    let id = if chunks.len() > 1 { chunk_id } else { 0 };
    chunks
        .iter()
        .enumerate()
        .map(|(seq, chunk)| {
            let mut field = [0u8; 50];
            field[..chunk.len()].copy_from_slice(chunk);
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: field.into(),
                id,
                chunk_seq: seq as u8,
            })
        })
        .collect()
}

/// Why a text is said: its own rate limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Cause {
    /// Caused by what a client sent (an unknown parameter, a refused value or mode, a command
    /// field that broke its rule): at most one a second per cause, the rest counted.
    UnknownParam,
    RefusedParam,
    RefusedCommand,
    Mode,
    Link,
    /// An event of the control loop (arming, modes, failsafes): said once each by it, so only
    /// a burst beyond what a flight produces is cut (a client hammering a refused command).
    /// One bucket per kind of event (`event`), so a hammered refusal cannot silence a failsafe.
    Event(u64),
}

/// The cause of a control-loop text: its words before the first ':' or digit ("Arming
/// denied", "Takeoff to", "Failsafe").
pub fn event(text: &str) -> Cause {
    use std::hash::{Hash, Hasher};
    let kind = text
        .split(|c: char| c == ':' || c.is_ascii_digit())
        .next()
        .unwrap_or("");
    let mut h = std::collections::hash_map::DefaultHasher::new();
    kind.hash(&mut h);
    Cause::Event(h.finish())
}

/// Causes remembered at most (the oldest forgotten first).
const MAX_CAUSES: usize = 32;

/// One bucket per cause.
#[derive(Clone, Debug, Default)]
pub struct TextLimiter {
    buckets: Vec<(Cause, TokenBucket)>,
    pub suppressed: u64,
}

impl TextLimiter {
    fn bucket(cause: Cause, now: Instant) -> TokenBucket {
        match cause {
            Cause::Event(_) => TokenBucket::new(20.0, 40.0, now),
            _ => TokenBucket::new(1.0, 1.0, now),
        }
    }

    /// May a text of `cause` be said now?
    pub fn allow(&mut self, cause: Cause, now: Instant) -> bool {
        let i = match self.buckets.iter().position(|(c, _)| *c == cause) {
            Some(i) => i,
            None => {
                if self.buckets.len() >= MAX_CAUSES {
                    self.buckets.remove(0);
                }
                self.buckets.push((cause, Self::bucket(cause, now)));
                self.buckets.len() - 1
            }
        };
        let ok = self.buckets[i].1.take(now);
        if !ok {
            self.suppressed += 1;
        }
        ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn control_characters_are_shown_as_question_marks() {
        assert_eq!(printable("NO_\x1b[31m001\x07"), "NO_?[31m001?");
        assert_eq!(printable("2.5 m − ok"), "2.5 m − ok");
    }

    #[test]
    fn long_texts_are_chunked_with_a_final_nul() {
        assert_eq!(
            messages(MavSeverity::MAV_SEVERITY_INFO, "short", 7).len(),
            1
        );
        let m = messages(MavSeverity::MAV_SEVERITY_INFO, &"x".repeat(100), 7);
        assert_eq!(m.len(), 3);
        let MavMessage::STATUSTEXT(t) = &m[2] else {
            unreachable!()
        };
        assert_eq!((t.id, t.chunk_seq, t.text[0]), (7, 2, 0));
    }

    #[test]
    fn each_cause_has_its_own_rate() {
        let t0 = Instant::now();
        let mut l = TextLimiter::default();
        let said = (0..1000)
            .filter(|_| l.allow(Cause::UnknownParam, t0))
            .count();
        assert_eq!(said, 1);
        assert!(l.allow(Cause::RefusedParam, t0));
        assert!(l.allow(Cause::UnknownParam, t0 + Duration::from_secs(1)));
        let denied = event("Arming denied: no 3D GPS fix");
        assert_eq!(denied, event("Arming denied: position not converged"));
        let events = (0..1000).filter(|_| l.allow(denied, t0)).count();
        assert_eq!(events, 40);
        assert_eq!(l.suppressed, 999 + 960);
        // a hammered refusal leaves the other events their own rate
        assert!(l.allow(event("Failsafe: data link lost"), t0));
    }
}
