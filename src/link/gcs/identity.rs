//! Who Kestrel says it is: AUTOPILOT_VERSION (PX4's interface version, Kestrel's own in the
//! middleware field), PROTOCOL_VERSION, the start-up text, PING answers. Pure.

// PING and PROTOCOL_VERSION are deprecated in MAVLink, yet MAVSDK pings and QGC asks for the
// protocol version at every connect (PX4 1.16 answers both)
#![allow(deprecated)]

use mavlink::dialects::common::*;

/// The PX4 release whose MAVLink interface Kestrel follows.
pub const PX4_VERSION: (u32, u32, u32) = (1, 16, 0);
/// FIRMWARE_VERSION_TYPE_DEV: never OFFICIAL (QGC would say "not the latest release").
pub const VERSION_TYPE_DEV: u32 = 0;

/// PX4's encoding: major << 24 | minor << 16 | patch << 8 | type.
pub fn encode_version(major: u32, minor: u32, patch: u32, kind: u32) -> u32 {
    (major & 0xff) << 24 | (minor & 0xff) << 16 | (patch & 0xff) << 8 | (kind & 0xff)
}

/// "major.minor.patch" (anything after a '-' ignored; a missing number is 0).
pub fn parse_version(text: &str) -> (u32, u32, u32) {
    let core = text.split(['-', '+']).next().unwrap_or("");
    let mut n = core.split('.').map(|p| p.parse::<u32>().unwrap_or(0));
    (
        n.next().unwrap_or(0),
        n.next().unwrap_or(0),
        n.next().unwrap_or(0),
    )
}

/// Kestrel's version, from the package.
pub fn kestrel_version() -> &'static str {
    env!("CARGO_PKG_VERSION")
}

/// Said once at start (and to each new TCP client).
pub fn startup_text() -> String {
    let (major, minor, _) = PX4_VERSION;
    format!(
        "Kestrel {} (PX4 {major}.{minor} interface)",
        kestrel_version()
    )
}

/// What Kestrel serves (the mission protocol for mission, fence and rally lists too).
pub fn capabilities() -> MavProtocolCapability {
    use MavProtocolCapability as C;
    C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | C::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
        | C::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | C::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
        | C::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
}

/// A uid stable per instance: "KEST" and the system id.
pub fn uid(system_id: u8) -> u64 {
    0x4b45_5354_0000_0000 | system_id as u64
}

pub fn autopilot_version(system_id: u8) -> MavMessage {
    let (major, minor, patch) = PX4_VERSION;
    let (km, kn, kp) = parse_version(kestrel_version());
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: capabilities(),
        uid: uid(system_id),
        flight_sw_version: encode_version(major, minor, patch, VERSION_TYPE_DEV),
        middleware_sw_version: encode_version(km, kn, kp, VERSION_TYPE_DEV),
        os_sw_version: 0,
        board_version: 0,
        vendor_id: 0,
        product_id: 0,
        flight_custom_version: *b"kestrel\0",
        middleware_custom_version: [0; 8],
        os_custom_version: [0; 8],
        uid2: [0; 18],
    })
}

/// MAVLink 2 (200), as PX4 answers.
pub fn protocol_version() -> MavMessage {
    MavMessage::PROTOCOL_VERSION(PROTOCOL_VERSION_DATA {
        version: 200,
        min_version: 100,
        max_version: 200,
        spec_version_hash: [0; 8],
        library_version_hash: [0; 8],
    })
}

/// PX4's PING: a request (target 0/0) is answered with the same time and sequence, addressed
/// to its sender; a ping addressed to someone (an answer) is not answered.
pub fn ping_reply(p: &PING_DATA, sender_system: u8, sender_component: u8) -> Option<MavMessage> {
    (p.target_system == 0 && p.target_component == 0).then_some(MavMessage::PING(PING_DATA {
        time_usec: p.time_usec,
        seq: p.seq,
        target_system: sender_system,
        target_component: sender_component,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn versions_are_encoded_as_px4_does() {
        assert_eq!(encode_version(1, 16, 0, VERSION_TYPE_DEV), 0x0110_0000);
        assert_eq!(encode_version(1, 4, 1, 255), 0x0104_01ff);
        assert_eq!(parse_version("0.1.0"), (0, 1, 0));
        assert_eq!(parse_version("2.3.4-rc1"), (2, 3, 4));
        assert_eq!(parse_version("x"), (0, 0, 0));
        let MavMessage::AUTOPILOT_VERSION(v) = autopilot_version(3) else {
            unreachable!()
        };
        // above QGC's 1.4.1 minimum, and not OFFICIAL
        assert!(v.flight_sw_version >= encode_version(1, 4, 1, 0));
        assert_eq!(v.flight_sw_version & 0xff, 0);
        assert_eq!(v.uid, uid(3));
        assert!(v
            .capabilities
            .contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE));
        assert!(v
            .capabilities
            .contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE));
        assert!(startup_text().starts_with("Kestrel 0."));
    }

    #[test]
    fn a_ping_request_is_answered_to_its_sender_an_answer_is_not() {
        let p = PING_DATA {
            time_usec: 42,
            seq: 7,
            target_system: 0,
            target_component: 0,
        };
        let Some(MavMessage::PING(r)) = ping_reply(&p, 255, 190) else {
            panic!("no answer")
        };
        assert_eq!(
            (r.time_usec, r.seq, r.target_system, r.target_component),
            (42, 7, 255, 190)
        );
        assert!(ping_reply(&r, 255, 190).is_none());
    }
}
