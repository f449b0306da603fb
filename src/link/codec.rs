//! MAVLink framing over datagrams and byte streams: decode what arrives (untrusted), encode what
//! leaves. Nothing here panics on input.

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkVersion, Message};

/// One message taken off the wire.
#[derive(Clone, Debug)]
pub struct Decoded {
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub message: MavMessage,
}

/// What a datagram held: its messages, and how many frames or bytes were refused.
#[derive(Clone, Debug, Default)]
pub struct DecodedDatagram {
    pub messages: Vec<Decoded>,
    /// Frames with a valid CRC whose payload does not decode (bad enum values, for instance).
    pub bad_frames: u32,
    /// True when the datagram held bytes but no valid frame at all (garbage, unknown message
    /// ids, CRC failures, truncated frames).
    pub garbage: bool,
}

/// Decodes one CRC-checked raw frame; None when its payload does not parse.
pub fn decode_raw(raw: &MAVLinkMessageRaw) -> Option<Decoded> {
    let version = raw.version();
    let message = MavMessage::parse(version, raw.message_id(), raw.payload()).ok()?;
    Some(Decoded {
        header: MavHeader {
            system_id: raw.system_id(),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        },
        version,
        message,
    })
}

/// Decodes every MAVLink 1 or 2 frame in `bytes`.
pub fn decode_datagram(bytes: &[u8]) -> DecodedDatagram {
    let mut out = DecodedDatagram::default();
    let mut reader = mavlink::MavlinkReader::new(bytes);
    while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
        match decode_raw(&raw) {
            Some(d) => out.messages.push(d),
            None => out.bad_frames += 1,
        }
    }
    out.garbage = !bytes.is_empty() && out.messages.is_empty() && out.bad_frames == 0;
    out
}

/// A MAVLink 2 frame of `message` from `header`.
pub fn encode_v2(header: MavHeader, message: &MavMessage) -> Vec<u8> {
    let mut buf = Vec::with_capacity(64);
    mavlink::write_v2_msg(&mut buf, header, message).expect("writing to a Vec cannot fail");
    buf
}

/// A MAVLink 1 frame (for tests that play a MAVLink 1 peer).
pub fn encode_v1(header: MavHeader, message: &MavMessage) -> Vec<u8> {
    let mut buf = Vec::with_capacity(64);
    mavlink::write_v1_msg(&mut buf, header, message).expect("writing to a Vec cannot fail");
    buf
}

/// A header from `system_id`/`component_id`, sequence counted by the caller.
pub fn header(system_id: u8, component_id: u8, sequence: u8) -> MavHeader {
    MavHeader {
        system_id: system_id.into(),
        component_id,
        sequence,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    #[test]
    fn round_trip_both_versions_and_several_frames_per_datagram() {
        let mut bytes = encode_v2(header(1, 1, 0), &heartbeat());
        bytes.extend(encode_v1(header(2, 1, 1), &heartbeat()));
        let d = decode_datagram(&bytes);
        assert_eq!(d.messages.len(), 2);
        assert_eq!(d.messages[0].version, MavlinkVersion::V2);
        assert_eq!(d.messages[1].version, MavlinkVersion::V1);
        assert_eq!(d.messages[1].header.system_id, 2);
        assert!(!d.garbage);
    }

    #[test]
    fn garbage_and_corrupt_frames_are_refused_without_panic() {
        assert!(decode_datagram(b"\xfd\x09garbage that is not mavlink").garbage);
        let mut frame = encode_v2(header(1, 1, 0), &heartbeat());
        let n = frame.len();
        frame[n - 3] ^= 0xff; // break the CRC
        assert!(decode_datagram(&frame).garbage);
        // truncated frame
        let frame = encode_v2(header(1, 1, 0), &heartbeat());
        assert!(decode_datagram(&frame[..frame.len() - 4]).garbage);
        // every prefix and random bytes: never a panic
        let mut x: u32 = 12345;
        for len in 0..300 {
            let bytes: Vec<u8> = (0..len)
                .map(|_| {
                    x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
                    (x >> 16) as u8
                })
                .collect();
            let _ = decode_datagram(&bytes);
        }
        assert!(!decode_datagram(&[]).garbage);
    }
}
