//! MAVLink framing over datagrams and byte streams: decode what arrives (untrusted), encode what
//! leaves. Nothing here panics on input.

use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, COMMAND_ACK_DATA};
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
    /// COMMAND_LONG / COMMAND_INT frames whose command id the dialect does not define: they do
    /// not decode, but deserve their COMMAND_ACK (UNSUPPORTED) all the same.
    pub unknown_commands: Vec<UnknownCommand>,
    /// MISSION_ITEM / MISSION_ITEM_INT frames with a command, frame or mission type the dialect
    /// does not define: the upload they belong to is refused with the matching result.
    pub unknown_mission_items: Vec<UnknownMissionItem>,
    /// Frames with a valid CRC that the door (`decode_datagram_with`'s gate: signing) kept out.
    pub refused: u32,
}

/// A mission item the dialect cannot hold, read from the raw frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnknownMissionItem {
    pub header: MavHeader,
    pub seq: u16,
    pub command: u16,
    pub target_system: u8,
    pub target_component: u8,
    pub frame: u8,
    pub mission_type: u8,
}

/// MISSION_ITEM (39) and MISSION_ITEM_INT (73) share their layout: seq at 28, command at 30,
/// targets at 32 and 33, frame at 34, mission_type (an extension) at 37.
fn unknown_mission_item(raw: &MAVLinkMessageRaw) -> Option<UnknownMissionItem> {
    if !matches!(raw.message_id(), 39 | 73) {
        return None;
    }
    let mut p = [0u8; 38];
    let n = raw.payload().len().min(38);
    p[..n].copy_from_slice(&raw.payload()[..n]);
    Some(UnknownMissionItem {
        header: MavHeader {
            system_id: raw.system_id(),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        },
        seq: u16::from_le_bytes([p[28], p[29]]),
        command: u16::from_le_bytes([p[30], p[31]]),
        target_system: p[32],
        target_component: p[33],
        frame: p[34],
        mission_type: p[37],
    })
}

/// A command the dialect has no MAV_CMD for, read from the raw frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnknownCommand {
    pub header: MavHeader,
    pub command: u16,
    pub target_system: u8,
    pub target_component: u8,
}

/// COMMAND_LONG (76) and COMMAND_INT (75) both carry the command at bytes 28..30 of the
/// payload and the target system and component right after it.
fn unknown_command(raw: &MAVLinkMessageRaw) -> Option<UnknownCommand> {
    if !matches!(raw.message_id(), 75 | 76) {
        return None;
    }
    let mut p = [0u8; 32];
    let n = raw.payload().len().min(32);
    p[..n].copy_from_slice(&raw.payload()[..n]); // MAVLink 2 drops trailing zeros
    Some(UnknownCommand {
        header: MavHeader {
            system_id: raw.system_id(),
            component_id: raw.component_id(),
            sequence: raw.sequence(),
        },
        command: u16::from_le_bytes([p[28], p[29]]),
        target_system: p[30],
        target_component: p[31],
    })
}

/// A MAVLink 2 COMMAND_ACK for a command id the dialect's MavCmd cannot hold: a normal frame
/// with the command field written in and the checksum made again.
pub fn command_ack_for_id(
    header: MavHeader,
    command: u16,
    result: MavResult,
    target_system: u8,
    target_component: u8,
) -> Vec<u8> {
    let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        result,
        progress: 0,
        result_param2: 0,
        target_system,
        target_component,
    });
    let mut frame = encode_v2(header, &ack);
    patch_payload(&mut frame, 0, &command.to_le_bytes());
    frame
}

/// Where a MAVLink 2 frame's payload begins (an 8-bit system id): magic, len, incompat, compat,
/// seq, sys, comp, id (3 bytes).
const V2_PAYLOAD: usize = 10;

/// Writes the checksum of one MAVLink 2 frame (`frame[..V2_PAYLOAD]` its header, the payload
/// after it) from its header and payload, with the message's CRC_EXTRA.
pub(crate) fn seal_v2(frame: &mut [u8]) {
    let len = frame[1] as usize;
    let id = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
    let end = V2_PAYLOAD + len;
    let crc = super::crc::calculate_crc(&frame[1..end], MavMessage::extra_crc(id));
    frame[end..end + 2].copy_from_slice(&crc.to_le_bytes());
}

/// Writes `bytes` at `offset` into the payload of one MAVLink 2 frame and makes its checksum
/// again (with the message's CRC_EXTRA), for fields the generated types cannot hold.
pub fn patch_payload(frame: &mut [u8], offset: usize, bytes: &[u8]) {
    frame[V2_PAYLOAD + offset..V2_PAYLOAD + offset + bytes.len()].copy_from_slice(bytes);
    seal_v2(frame);
}

/// Decodes one CRC-checked frame (MAVLink 1, or 2 with an 8-bit system id) from its bytes, as
/// [`decode_raw`] decodes it from its raw copy; None when it does not parse or has a 32-bit
/// system id.
fn decode_in_place(frame: &[u8], version: MavlinkVersion) -> Option<Decoded> {
    let (sequence, system_id, component_id, id, payload_at) = match version {
        MavlinkVersion::V1 => (frame[2], frame[3], frame[4], frame[5] as u32, 6),
        MavlinkVersion::V2 if frame[2] & mavlink::consts::v2::IFLAG_SYSID32 == 0 => (
            frame[4],
            frame[5],
            frame[6],
            u32::from_le_bytes([frame[7], frame[8], frame[9], 0]),
            V2_PAYLOAD,
        ),
        MavlinkVersion::V2 => return None,
    };
    let payload = &frame[payload_at..payload_at + frame[1] as usize];
    let message = MavMessage::parse(version, id, payload).ok()?;
    Some(Decoded {
        header: MavHeader {
            system_id: system_id.into(),
            component_id,
            sequence,
        },
        version,
        message,
    })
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

/// One whole frame (`bytes`, as `next_frame` found it) copied into mavlink's raw frame of its
/// version, for the generated parsers.
fn raw_frame(bytes: &[u8], version: MavlinkVersion) -> MAVLinkMessageRaw {
    match version {
        MavlinkVersion::V1 => {
            let mut r = mavlink::MAVLinkV1MessageRaw::new();
            r.as_mut_slice()[..bytes.len()].copy_from_slice(bytes);
            MAVLinkMessageRaw::V1(r)
        }
        MavlinkVersion::V2 => {
            let mut r = mavlink::MAVLinkV2MessageRaw::new();
            r.as_mut_slice()[..bytes.len()].copy_from_slice(bytes);
            MAVLinkMessageRaw::V2(r)
        }
    }
}

/// Decodes every MAVLink 1 or 2 frame in `bytes`.
pub fn decode_datagram(bytes: &[u8]) -> DecodedDatagram {
    decode_datagram_with(bytes, |_| true)
}

thread_local! {
    /// A message list its reader gave back ([`recycle`]): the next datagram's, so that the
    /// control loop's receive allocates nothing.
    static SPARE: std::cell::Cell<Vec<Decoded>> = const { std::cell::Cell::new(Vec::new()) };
}

/// Gives a datagram's message list back (emptied) for the next datagram this thread decodes.
pub fn recycle(mut messages: Vec<Decoded>) {
    messages.clear();
    SPARE.with(|s| s.set(messages));
}

/// Decodes every frame in `bytes`, handing each CRC-checked frame's bytes to `frame` first (the
/// telemetry log keeps what arrived as it arrived; the signing door decides): a frame it says
/// false of is not decoded, and counts in `refused`.
pub fn decode_datagram_with(bytes: &[u8], mut frame: impl FnMut(&[u8]) -> bool) -> DecodedDatagram {
    let mut messages = SPARE.with(|s| s.take());
    if messages.capacity() == 0 {
        // a lockstep step's datagram: ODOMETRY, HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION
        messages.reserve(4);
    }
    let mut out = DecodedDatagram {
        messages,
        ..DecodedDatagram::default()
    };
    let mut at = 0;
    while let Some((start, len, version)) = next_frame(bytes, at) {
        at = start + len;
        let bytes = &bytes[start..at];
        if !frame(bytes) {
            out.refused += 1;
            continue;
        }
        // the common case where the frame lies: copying it into a zeroed 280-byte buffer first
        // cost more than the parse (the generated parsers zero-extend a truncated payload alike)
        if let Some(d) = decode_in_place(bytes, version) {
            out.messages.push(d);
            continue;
        }
        let raw = raw_frame(bytes, version);
        match decode_raw(&raw) {
            Some(d) => out.messages.push(d),
            None => match (unknown_command(&raw), unknown_mission_item(&raw)) {
                (Some(c), _) => out.unknown_commands.push(c),
                (None, Some(i)) => out.unknown_mission_items.push(i),
                (None, None) => out.bad_frames += 1,
            },
        }
    }
    out.garbage = !bytes.is_empty()
        && out.messages.is_empty()
        && out.refused == 0
        && out.bad_frames == 0
        && out.unknown_commands.is_empty()
        && out.unknown_mission_items.is_empty();
    out
}

/// The next frame with a valid CRC in `bytes` from `at`: its start, length and version; None
/// when no whole one is left. The rules of mavlink's `MavlinkReader` on a stream that ends with
/// `bytes` (a candidate that fails is skipped by its magic byte only; an incomplete one ends
/// the search), without the reader's buffer, which was allocated for every datagram.
fn next_frame(bytes: &[u8], at: usize) -> Option<(usize, usize, MavlinkVersion)> {
    match scan(bytes, at) {
        Scan::Frame(at, len, version) => Some((at, len, version)),
        Scan::Incomplete(_) | Scan::Nothing => None,
    }
}

/// What [`scan`] found.
enum Scan {
    /// A frame with a valid CRC: its start, length and version.
    Frame(usize, usize, MavlinkVersion),
    /// A candidate from here on that the bytes end before (a stream waits for the rest).
    Incomplete(usize),
    /// No magic byte left.
    Nothing,
}

/// [`next_frame`]'s search, saying where an incomplete candidate begins.
fn scan(bytes: &[u8], mut at: usize) -> Scan {
    use mavlink::consts::v2;
    loop {
        let Some(k) = bytes.get(at..).and_then(|rest| {
            rest.iter()
                .position(|&b| b == mavlink::MAV_STX || b == mavlink::MAV_STX_V2)
        }) else {
            return Scan::Nothing;
        };
        at += k;
        let c = &bytes[at..];
        let v2 = c[0] == mavlink::MAV_STX_V2;
        let flags = match (v2, c.get(2)) {
            (false, _) => 0,
            (true, Some(&f)) => f,
            (true, None) => return Scan::Incomplete(at),
        };
        let Some(&payload) = c.get(1) else {
            return Scan::Incomplete(at);
        };
        let payload = payload as usize;
        if flags & !v2::SUPPORTED_IFLAGS != 0 {
            at += 1;
            continue;
        }
        let sysid32 = flags & v2::IFLAG_SYSID32 != 0;
        let header = match (v2, sysid32) {
            (false, _) => mavlink::consts::v1::HEADER_SIZE,
            (true, false) => v2::MIN_HEADER_SIZE,
            (true, true) => v2::MIN_HEADER_SIZE + v2::SYSID32_EXTRA_HEADER_SIZE,
        };
        let signature = if flags & v2::IFLAG_SIGNED != 0 {
            v2::SIGNATURE_SIZE
        } else {
            0
        };
        let checksum_at = 1 + header + payload;
        let len = checksum_at + 2 + signature;
        if c.len() < len {
            return Scan::Incomplete(at);
        }
        let id = match (v2, sysid32) {
            (false, _) => c[5] as u32,
            (true, false) => u32::from_le_bytes([c[7], c[8], c[9], 0]),
            (true, true) => u32::from_le_bytes([c[10], c[11], c[12], 0]),
        };
        let expected = u16::from_le_bytes([c[checksum_at], c[checksum_at + 1]]);
        if super::crc::calculate_crc(&c[1..checksum_at], MavMessage::extra_crc(id)) == expected {
            let version = if v2 {
                MavlinkVersion::V2
            } else {
                MavlinkVersion::V1
            };
            return Scan::Frame(at, len, version);
        }
        at += 1;
    }
}

/// Cuts a byte stream (TCP) into whole frames by the rules of a datagram's ([`next_frame`], as
/// mavlink's reader: a candidate whose CRC fails, or whose flags are unknown, is skipped by its
/// magic byte only, so a stray magic byte in junk does not swallow the frame after it): bytes go
/// in as they arrive, the frames with a valid CRC come out, an incomplete candidate waits for the
/// rest. The buffer never holds more than one candidate's worth (at most 280 bytes).
#[derive(Debug, Default)]
pub struct StreamFramer {
    pending: Vec<u8>,
    /// Bytes dropped: junk before a frame, and candidates that were not frames.
    pub skipped: u64,
}

impl StreamFramer {
    /// Adds `bytes`; returns the complete frames found, concatenated (for `decode_datagram`).
    pub fn push(&mut self, bytes: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        self.pending.extend_from_slice(bytes);
        let mut start = 0;
        loop {
            match scan(&self.pending, start) {
                Scan::Frame(at, len, _) => {
                    self.skipped += (at - start) as u64;
                    out.extend_from_slice(&self.pending[at..at + len]);
                    start = at + len;
                }
                Scan::Incomplete(at) => {
                    self.skipped += (at - start) as u64;
                    start = at;
                    break;
                }
                Scan::Nothing => {
                    self.skipped += (self.pending.len() - start) as u64;
                    start = self.pending.len();
                    break;
                }
            }
        }
        self.pending.drain(..start);
        out
    }
}

/// A MAVLink 2 frame of `message` from `header`.
pub fn encode_v2(header: MavHeader, message: &MavMessage) -> Vec<u8> {
    // one allocation of the frame's size (a Vec grown while writing took two)
    frame_v2(header, message).raw_bytes().to_vec()
}

/// A MAVLink 2 frame on the stack (`raw_bytes()` is what goes on the wire): the control loop
/// answers every step without allocating.
pub fn frame_v2(header: MavHeader, message: &MavMessage) -> mavlink::MAVLinkV2MessageRaw {
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    if header.system_id > u8::MAX as u32 {
        // a 32-bit system id has a longer header: mavlink's own serialiser
        raw.serialize_message(header, message);
        return raw;
    }
    // what `serialize_message` writes (no incompatibility or compatibility flags), with the
    // checksum of `super::crc` (mavlink's costs four times as much)
    let b = raw.as_mut_slice();
    let len = message.ser(MavlinkVersion::V2, &mut b[V2_PAYLOAD..V2_PAYLOAD + 255]);
    let [id0, id1, id2, _] = message.message_id().to_le_bytes();
    b[..V2_PAYLOAD].copy_from_slice(&[
        mavlink::MAV_STX_V2,
        len as u8,
        0,
        0,
        header.sequence,
        header.system_id as u8,
        header.component_id,
        id0,
        id1,
        id2,
    ]);
    seal_v2(b);
    raw
}

/// Signs a MAVLink 2 frame built by [`frame_v2`]: the signed flag, the checksum again, then
/// the link id, the timestamp (10 µs since 2015) and mavlink's SHA-256 signature after it.
pub fn sign_frame(
    raw: &mut mavlink::MAVLinkV2MessageRaw,
    key: &crate::link::gcs::signing::SecretKey,
    link_id: u8,
    timestamp: u64,
) {
    crate::link::gcs::signing::sign_raw(raw, key, link_id, timestamp, seal_v2);
}

/// A MAVLink 2 frame's bytes back in mavlink's raw frame (to sign it, or to check its
/// signature); what does not fit a frame is cut.
pub fn raw_v2(frame: &[u8]) -> mavlink::MAVLinkV2MessageRaw {
    let mut r = mavlink::MAVLinkV2MessageRaw::new();
    let n = frame.len().min(r.as_mut_slice().len());
    r.as_mut_slice()[..n].copy_from_slice(&frame[..n]);
    r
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

    /// A COMMAND_LONG frame whose command field says `id`, whatever the dialect defines.
    pub fn command_long_with_id(id: u16, target_system: u8) -> Vec<u8> {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system,
            target_component: 1,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            confirmation: 0,
            param1: 1.0,
            param2: 0.0,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
        });
        let header = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 7,
        };
        let mut frame = encode_v2(header, &msg);
        patch_payload(&mut frame, 28, &id.to_le_bytes());
        frame
    }

    #[test]
    fn a_message_list_given_back_serves_the_next_datagram() {
        let bytes = encode_v2(header(1, 1, 0), &heartbeat());
        let first = decode_datagram(&bytes).messages;
        assert_eq!(first.len(), 1);
        let at = first.as_ptr();
        recycle(first);
        let second = decode_datagram(&bytes).messages;
        assert_eq!((second.as_ptr(), second.len()), (at, 1));
    }

    /// What mavlink's reader takes from a datagram: the frames' bytes, in order.
    fn reader_frames(bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut reader = mavlink::MavlinkReader::new(bytes);
        let mut out = Vec::new();
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            out.push(match &raw {
                MAVLinkMessageRaw::V1(r) => r.raw_bytes().to_vec(),
                MAVLinkMessageRaw::V2(r) => r.raw_bytes().to_vec(),
            });
        }
        out
    }

    #[test]
    fn datagrams_split_into_the_frames_mavlinks_reader_finds() {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            // xorshift64*: a fixed sequence, no dependency
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            state.wrapping_mul(0x2545_F491_4F6C_DD1D)
        };
        let frames = [
            encode_v2(header(1, 1, 7), &heartbeat()),
            encode_v1(header(2, 1, 8), &heartbeat()),
            encode_v2(
                header(1, 1, 9),
                &MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                    time_usec: 4000,
                    controls: [0.25; 16],
                    mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                    flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
                }),
            ),
        ];
        let mut found = 0;
        for case in 0..3000 {
            let mut bytes = Vec::new();
            for _ in 0..next() % 5 {
                match next() % 6 {
                    // a whole frame, one cut short, one with a byte flipped, noise, a lone magic
                    0 | 1 => bytes.extend(&frames[(next() % 3) as usize]),
                    2 => {
                        let f = &frames[(next() % 3) as usize];
                        bytes.extend(&f[..(next() as usize % f.len())]);
                    }
                    3 => {
                        let mut f = frames[(next() % 3) as usize].clone();
                        let k = next() as usize % f.len();
                        f[k] ^= 1 << (next() % 8);
                        bytes.extend(f);
                    }
                    4 => bytes.extend((0..next() % 40).map(|_| next() as u8)),
                    _ => bytes.push(if next() % 2 == 0 { 0xFD } else { 0xFE }),
                }
            }
            let mut ours = Vec::new();
            decode_datagram_with(&bytes, |f| {
                ours.push(f.to_vec());
                true
            });
            assert_eq!(ours, reader_frames(&bytes), "case {case}: {bytes:02x?}");
            found += ours.len();
        }
        assert!(found > 1000, "{found}");
    }

    #[test]
    fn frames_on_the_stack_are_the_bytes_mavlink_writes() {
        let text = STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_INFO,
            text: {
                let mut t = [0u8; 50];
                t[..5].copy_from_slice(b"hello");
                t.into()
            },
            id: 0,
            chunk_seq: 0,
        };
        let actuators = HIL_ACTUATOR_CONTROLS_DATA {
            time_usec: 123_456,
            controls: [0.5; 16],
            mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
        };
        for (i, m) in [
            heartbeat(),
            MavMessage::STATUSTEXT(text),
            MavMessage::HIL_ACTUATOR_CONTROLS(actuators),
        ]
        .iter()
        .enumerate()
        {
            let h = header(1, 1, i as u8);
            let mut want = Vec::new();
            mavlink::write_v2_msg(&mut want, h, m).unwrap();
            assert_eq!(frame_v2(h, m).raw_bytes(), &want[..]);
            assert_eq!(encode_v2(h, m), want);
        }
    }

    #[test]
    fn frames_are_mavlinks_for_every_message_with_random_payloads() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut payload = [0u8; 255];
        let mut checked = 0;
        for id in 0..20_000u32 {
            if MavMessage::default_message_from_id(id).is_none() {
                continue;
            }
            for k in 0..20 {
                rng.fill(&mut payload[..]);
                let n = rng.random_range(0..=255);
                let Ok(m) = MavMessage::parse(MavlinkVersion::V2, id, &payload[..n]) else {
                    continue;
                };
                let h = MavHeader {
                    // and once a 32-bit system id, which takes mavlink's own serialiser
                    system_id: if k == 0 {
                        70_000
                    } else {
                        rng.random::<u8>().into()
                    },
                    component_id: rng.random(),
                    sequence: rng.random(),
                };
                let mut want = Vec::new();
                mavlink::write_v2_msg(&mut want, h, &m).unwrap();
                assert_eq!(frame_v2(h, &m).raw_bytes(), &want[..], "message {id}");
                // and decoded where it lies as from mavlink's raw copy, in both versions
                let mut v1 = Vec::new();
                if id < 256 && h.system_id < 256 {
                    mavlink::write_v1_msg(&mut v1, h, &m).unwrap();
                }
                for bytes in [&want, &v1] {
                    let Some((_, len, version)) = next_frame(bytes, 0) else {
                        continue;
                    };
                    let raw = raw_frame(&bytes[..len], version);
                    let a = decode_in_place(bytes, version);
                    let b = decode_raw(&raw);
                    if h.system_id > 255 {
                        assert!(a.is_none());
                        continue;
                    }
                    let (a, b) = (a.expect("decodes"), b.expect("decodes"));
                    assert_eq!((a.header, a.version), (b.header, b.version), "message {id}");
                    // (bit for bit: NaN fields make the messages unequal to themselves)
                    assert_eq!(
                        frame_v2(h, &a.message).raw_bytes(),
                        frame_v2(h, &b.message).raw_bytes(),
                        "message {id}"
                    );
                }
                checked += 1;
            }
        }
        assert!(checked > 2_000, "{checked}");
    }

    #[test]
    fn a_command_id_the_dialect_lacks_is_read_from_the_raw_frame_and_acked() {
        for id in [0u16, 3, 12345, 65535] {
            let d = decode_datagram(&command_long_with_id(id, 1));
            assert!(
                d.messages.is_empty() && !d.garbage && d.bad_frames == 0,
                "{id}: {d:?}"
            );
            let c = d.unknown_commands[0];
            assert_eq!((c.command, c.target_system, c.target_component), (id, 1, 1));
            assert_eq!(c.header.system_id, 255);
            // the ACK carries the same id, with a valid checksum
            let header = MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: 0,
            };
            let ack = command_ack_for_id(header, id, MavResult::MAV_RESULT_UNSUPPORTED, 255, 190);
            let mut reader = mavlink::MavlinkReader::new(&ack[..]);
            let raw = reader
                .read_any_raw_message::<MavMessage>()
                .expect("a frame whose checksum holds");
            assert_eq!(raw.message_id(), 77);
            let p = raw.payload();
            assert_eq!(u16::from_le_bytes([p[0], p[1]]), id);
            assert_eq!(p[2], MavResult::MAV_RESULT_UNSUPPORTED as u8);
        }
    }

    #[test]
    fn a_byte_stream_is_cut_into_whole_frames_whatever_the_pieces() {
        let mut stream = b"junk".to_vec();
        stream.extend(encode_v2(header(1, 1, 0), &heartbeat()));
        stream.extend(encode_v1(header(2, 1, 1), &heartbeat()));
        stream.extend(encode_v2(header(3, 1, 2), &heartbeat()));
        for piece in [1, 3, 7, 64] {
            let mut framer = StreamFramer::default();
            let mut ids = Vec::new();
            for chunk in stream.chunks(piece) {
                let frames = framer.push(chunk);
                for m in decode_datagram(&frames).messages {
                    ids.push(m.header.system_id);
                }
            }
            assert_eq!(ids, vec![1, 2, 3], "pieces of {piece}");
            assert_eq!(framer.skipped, 4);
            assert!(framer.pending.is_empty());
        }
    }

    #[test]
    fn a_stray_magic_byte_in_a_stream_does_not_swallow_the_frames_after_it() {
        // as mavlink's reader reads them (it gives 2 and 20): a v1 candidate of 16 bytes and a
        // v2 one of 255 with unknown flags, both over real frames, fail and are skipped by one
        // byte; before, the stream was cut at their declared lengths (1 and 19 came out)
        for (junk, n) in [(&[0xFEu8, 0x10][..], 2u8), (&[0xFD, 0xFF, 0x80][..], 20)] {
            let mut stream = junk.to_vec();
            for i in 0..n {
                stream.extend(encode_v2(header(1, 1, i), &heartbeat()));
            }
            let mut reader = mavlink::MavlinkReader::new(&stream[..]);
            let mut by_reader = 0;
            while reader.read_any_raw_message::<MavMessage>().is_ok() {
                by_reader += 1;
            }
            assert_eq!(by_reader, n);
            for piece in [1, 5, stream.len()] {
                let mut framer = StreamFramer::default();
                let mut got = 0;
                for chunk in stream.chunks(piece) {
                    got += decode_datagram(&framer.push(chunk)).messages.len();
                }
                assert_eq!(got, n as usize, "{junk:02x?} in pieces of {piece}");
                assert!(framer.pending.is_empty());
            }
        }
    }

    #[test]
    fn a_frame_the_door_refuses_is_not_decoded_and_is_no_garbage() {
        let mut bytes = encode_v2(header(1, 1, 0), &heartbeat());
        bytes.extend(encode_v2(header(2, 1, 1), &heartbeat()));
        let mut k = 0;
        let d = decode_datagram_with(&bytes, |_| {
            k += 1;
            k == 2
        });
        assert_eq!((d.messages.len(), d.refused), (1, 1));
        assert_eq!(d.messages[0].header.system_id, 2);
        let none = decode_datagram_with(&bytes[..bytes.len() / 2], |_| false);
        assert_eq!(none.refused, 1);
        assert!(
            !none.garbage,
            "a refused frame is counted where it was refused"
        );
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
    fn a_datagram_longer_than_the_read_ahead_gives_all_its_frames() {
        // more than one frame's 280 bytes, and frames cut across the read-ahead
        let mut bytes = Vec::new();
        for i in 0..20u8 {
            bytes.extend(encode_v2(header(i, 1, i), &heartbeat()));
            let text = STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_INFO,
                text: [b'k'; 50].into(),
                id: 0,
                chunk_seq: 0,
            };
            bytes.extend(encode_v2(header(i, 1, i), &MavMessage::STATUSTEXT(text)));
        }
        assert!(bytes.len() > 1000);
        let d = decode_datagram(&bytes);
        assert_eq!(d.messages.len(), 40);
        assert_eq!(d.bad_frames, 0);
        assert_eq!(d.messages[39].header.system_id, 19);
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
