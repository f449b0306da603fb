//! HEARTBEAT and the telemetry streams: which message an id names, made from the snapshot, and
//! whether it can be sent yet. Pure; the schedule is `link::streams`.

use mavlink::dialects::common::MavMessage;

use super::{identity, missions};
use crate::link::telemetry::{self, Snapshot};

/// What a message id gives now.
// made and sent at once, never stored: the size of its message is no cost
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Available {
    Now(MavMessage),
    /// A message Kestrel sends, not yet available (no home, no fix, no origin).
    NotYet,
    /// Not a message Kestrel sends.
    Unknown,
}

/// Every message Kestrel sends on request or in a stream.
pub const SENDABLE: [u32; 17] = [
    0, 1, 2, 24, 30, 31, 32, 33, 42, 49, 74, 141, 147, 148, 242, 245, 300,
];

/// The message `id` from the snapshot `s` (`system_id` for AUTOPILOT_VERSION's uid).
pub fn message(id: u32, s: &Snapshot, system_id: u8) -> Available {
    let some = |m: Option<MavMessage>| m.map_or(Available::NotYet, Available::Now);
    match id {
        0 => Available::Now(telemetry::heartbeat(s)),
        1 => Available::Now(telemetry::sys_status(s)),
        2 => Available::Now(telemetry::system_time(s)),
        24 => some(telemetry::gps_raw(s)),
        30 => Available::Now(telemetry::attitude(s)),
        31 => Available::Now(telemetry::attitude_quaternion(s)),
        32 => some(s.origin.map(|_| telemetry::local_position(s))),
        33 => some(telemetry::global_position(s)),
        42 => Available::Now(missions::mission_current(&s.mission)),
        49 => some(telemetry::gps_global_origin(s)),
        74 => Available::Now(telemetry::vfr_hud(s)),
        141 => Available::Now(telemetry::altitude(s)),
        147 => Available::Now(telemetry::battery_status(s)),
        148 => Available::Now(identity::autopilot_version(system_id)),
        242 => some(telemetry::home_position(s)),
        245 => Available::Now(telemetry::extended_sys_state(s)),
        300 => Available::Now(identity::protocol_version()),
        _ => Available::Unknown,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_sendable_id_is_known_and_names_its_message() {
        let s = Snapshot::default();
        for id in SENDABLE {
            match message(id, &s, 1) {
                Available::Now(m) => {
                    assert_eq!(mavlink::Message::message_id(&m), id)
                }
                Available::NotYet => {}
                Available::Unknown => panic!("{id} unknown"),
            }
        }
        assert_eq!(message(242, &s, 1), Available::NotYet);
        assert_eq!(message(397, &s, 1), Available::Unknown);
    }
}
