//! Signing, the link's side: the tally of what the door (`signing`) let in or kept out of one
//! datagram, SETUP_SIGNING (the key changes only by a message signed with the current one), and
//! MAV_SIGN_CFG, which the command line sets and no PARAM_SET changes.

use std::net::SocketAddr;
use std::time::Instant;

use mavlink::dialects::common::*;

use super::signing::{self, Door, SecretKey};
use super::statustext;
use super::{params, GcsLink, LinkCounters};
use crate::params::Params;

/// SETUP_SIGNING's message id.
const SETUP_SIGNING_ID: u32 = 256;
/// HEARTBEAT's: let in unsigned where signing is required, but then it keeps no link alive.
const HEARTBEAT_ID: u32 = 0;

/// What the door made of one datagram's frames.
#[derive(Debug, Default)]
pub(super) struct DoorTally {
    pub signed: u64,
    pub unsigned_dropped: u64,
    pub bad_signature: u64,
    pub replayed: u64,
    /// Bit k: the k-th SETUP_SIGNING let in carried a good signature.
    setup_signed: u32,
    setups: u32,
    /// The same for HEARTBEATs: bit k, the k-th was signed.
    heartbeat_signed: u64,
    heartbeats: u32,
}

impl DoorTally {
    /// Counts one frame's verdict; whether it goes on to be decoded.
    pub fn note(&mut self, door: Door, frame: &[u8]) -> bool {
        match door {
            Door::Accept { signed } => {
                self.signed += signed as u64;
                let id = match frame[0] == mavlink::MAV_STX_V2 {
                    true => u32::from_le_bytes([frame[7], frame[8], frame[9], 0]),
                    false => frame[5] as u32,
                };
                if id == SETUP_SIGNING_ID {
                    if signed && self.setups < 32 {
                        self.setup_signed |= 1 << self.setups;
                    }
                    self.setups += 1;
                } else if id == HEARTBEAT_ID {
                    if signed && self.heartbeats < 64 {
                        self.heartbeat_signed |= 1 << self.heartbeats;
                    }
                    self.heartbeats += 1;
                }
                true
            }
            Door::UnsignedDropped => {
                self.unsigned_dropped += 1;
                false
            }
            Door::BadSignature => {
                self.bad_signature += 1;
                false
            }
            Door::Replayed => {
                self.replayed += 1;
                false
            }
        }
    }

    /// Whether the k-th SETUP_SIGNING of the datagram was signed with our key.
    pub fn setup_signed(&self, k: u32) -> bool {
        k < 32 && self.setup_signed & (1 << k) != 0
    }

    /// Whether the k-th HEARTBEAT of the datagram was signed with our key.
    pub fn heartbeat_signed(&self, k: u32) -> bool {
        k < 64 && self.heartbeat_signed & (1 << k) != 0
    }

    fn dropped(&self) -> u64 {
        self.unsigned_dropped + self.bad_signature + self.replayed
    }

    /// Into the link's counters; a `-v` line for the first drops and then every thousandth.
    pub fn add_to(&self, c: &mut LinkCounters, link: &str, from: SocketAddr) {
        let before = c.unsigned_dropped + c.bad_signature + c.replayed;
        c.signed += self.signed;
        c.unsigned_dropped += self.unsigned_dropped;
        c.bad_signature += self.bad_signature;
        c.replayed += self.replayed;
        let after = before + self.dropped();
        if after > before && (before < 10 || after / 1000 > before / 1000) {
            log::debug!(
                "{link} link: {} frames from {from} dropped at the door; {}",
                self.dropped(),
                c.signing()
            );
        }
    }
}

impl GcsLink {
    /// The door for one frame: this link's signing, or none (a signed frame cannot be checked).
    pub(super) fn door(
        signing: &mut Option<signing::LinkSigning>,
        frame: &[u8],
        wall: u64,
    ) -> Door {
        match signing {
            Some(s) => s.door(frame, wall),
            None => signing::door_without_key(frame),
        }
    }

    /// SETUP_SIGNING: a new key, only from a sender that signed it with the current one; never
    /// a key where none is configured, and never "no key" (signing cannot be switched off
    /// from the network). Saved over the key file (atomically, 0600) and confirmed by a
    /// STATUSTEXT that never holds the key.
    pub(super) fn on_setup_signing(&mut self, s: &SETUP_SIGNING_DATA, signed: bool, now: Instant) {
        if !self.for_us(s.target_system, s.target_component) {
            self.counters.not_for_us += 1;
            return;
        }
        let refusal = match &self.signing {
            None => Some("Signing key refused: no key configured (--signing-key)".to_string()),
            Some(_) if !signed => Some("Signing key refused: not signed with the key".to_string()),
            Some(_) if s.secret_key.iter().all(|&b| b == 0) => {
                Some("Signing key refused: signing cannot be turned off".to_string())
            }
            Some(l) => match l
                .shared
                .rotate(SecretKey(s.secret_key), s.initial_timestamp)
            {
                Ok(()) => None,
                Err(e) => Some(format!("Signing key not saved: {e}")),
            },
        };
        let (severity, text) = match refusal {
            Some(why) => {
                self.counters.refused_key_changes += 1;
                log::warn!("{} link: {why}", self.config.name);
                (MavSeverity::MAV_SEVERITY_WARNING, why)
            }
            None => {
                log::info!(
                    "{} link: signing key updated by SETUP_SIGNING",
                    self.config.name
                );
                (
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    "Signing key updated".to_string(),
                )
            }
        };
        self.status_text(severity, &text, statustext::event(&text), now);
    }

    /// A PARAM_SET of MAV_SIGN_CFG: refused (the command line sets it), the value kept echoed
    /// to the sender. False for any other parameter.
    pub(super) fn refuse_sign_cfg(
        &mut self,
        from: SocketAddr,
        p: &PARAM_SET_DATA,
        now: Instant,
    ) -> bool {
        if params::param_name(&p.param_id) != "MAV_SIGN_CFG"
            || !self.for_us(p.target_system, p.target_component)
        {
            return false;
        }
        self.counters.refused_params += 1;
        let text = "MAV_SIGN_CFG is read-only: set by --signing-key";
        self.status_text(
            MavSeverity::MAV_SEVERITY_WARNING,
            text,
            statustext::Cause::RefusedParam,
            now,
        );
        if let Some(m) =
            Params::index_of("MAV_SIGN_CFG").and_then(|i| params::param_value(&self.params, i))
        {
            self.send_to(from, &m, now);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::super::signing::{signature_holds, LinkSigning, Shared, SigningConfig};
    use super::super::test_support::*;
    use super::*;
    use crate::link::codec::{decode_datagram, frame_v2, header, sign_frame};

    fn key(b: u8) -> SecretKey {
        SecretKey([b; 32])
    }

    /// A link signing with key 42 from a key file in its own folder (`require`: unsigned out).
    fn signing_link(require: bool, dir: &str) -> (GcsLink, std::path::PathBuf) {
        let (mut l, _rx) = link();
        let dir = std::env::temp_dir().join(format!("kestrel-{dir}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("signing.key");
        signing::save_key(&path, &key(42)).unwrap();
        let config = SigningConfig {
            key_path: path.clone(),
            key: key(42),
            require,
        };
        l.signing = Some(LinkSigning::new(Shared::new(&config), 0));
        (l, path)
    }

    fn signed(msg: &MavMessage, k: &SecretKey, ts: u64) -> Vec<u8> {
        let mut raw = frame_v2(header(255, 190, 0), msg);
        sign_frame(&mut raw, k, 5, ts);
        raw.raw_bytes().to_vec()
    }

    fn setup(new: u8) -> MavMessage {
        MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: 0,
            target_system: 1,
            target_component: 1,
            secret_key: [new; 32],
        })
    }

    fn texts(out: &[MavMessage]) -> Vec<String> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn without_a_key_a_signed_frame_is_dropped_and_setup_signing_refused() {
        // before: a frame flagged as signed, junk signature and all, was executed
        let (mut l, rx) = link();
        let from: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let now = Instant::now();
        let arm = command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        l.on_bytes(&signed(&arm, &key(9), 1), from, now);
        assert!(rx.try_recv().is_err(), "the ARM went on");
        assert_eq!(l.counters.bad_signature, 1);
        assert!(!l.counters.to_string().contains("garbage 1"));
        // and no key can be set from the network where none is configured
        l.on_bytes(&frame(&setup(7)), from, now);
        assert_eq!(l.counters.refused_key_changes, 1);
        let t = texts(&sent(&mut l));
        assert!(t.iter().any(|t| t.contains("no key configured")), "{t:?}");
    }

    #[test]
    fn setup_signing_rotates_the_key_only_when_signed_with_it() {
        let (mut l, path) = signing_link(false, "rotate");
        let from: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let now = Instant::now();
        let wall = signing::wall_timestamp(std::time::SystemTime::now());
        // unsigned, or signed with another key: refused, the file unchanged
        l.on_bytes(&frame(&setup(7)), from, now);
        assert!(texts(&sent(&mut l))
            .iter()
            .any(|t| t.contains("not signed with the key")));
        l.on_bytes(&signed(&setup(7), &key(8), wall), from, now);
        assert_eq!(l.counters.bad_signature, 1);
        // all zeros (signing off) is refused even signed
        l.on_bytes(&signed(&setup(0), &key(42), wall + 1), from, now);
        assert_eq!(l.counters.refused_key_changes, 2);
        assert_eq!(signing::load_key(&path).unwrap(), key(42));
        // signed with the key: rotated, saved 0600, confirmed without the key
        l.out.clear();
        l.on_bytes(&signed(&setup(7), &key(42), wall + 2), from, now);
        assert_eq!(signing::load_key(&path).unwrap(), key(7));
        let frames: Vec<Vec<u8>> = l.out.drain(..).map(|(_, f)| f).collect();
        let t: Vec<String> = frames
            .iter()
            .flat_map(|f| decode_datagram(f).messages)
            .filter_map(|d| match d.message {
                MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect();
        // (to the default ground station and the sender)
        assert!(
            !t.is_empty() && t.iter().all(|t| t == "Signing key updated"),
            "{t:?}"
        );
        // what the link sends from now on is signed with the new key
        for f in &frames {
            assert!(f[2] & 1 == 1 && signature_holds(f, &key(7)), "{f:02x?}");
        }
        assert_eq!(l.counters.signed, 2);
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn an_unsigned_heartbeat_is_let_in_but_keeps_no_link_alive_where_signing_is_required() {
        let (mut l, path) = signing_link(true, "heartbeat");
        let (tx, rx) = std::sync::mpsc::sync_channel(8);
        l.to_control = tx;
        let from: SocketAddr = "127.0.0.1:40001".parse().unwrap();
        let now = Instant::now();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            ..HEARTBEAT_DATA::default()
        });
        l.on_bytes(&frame(&hb), from, now);
        assert!(
            rx.try_recv().is_err(),
            "an unsigned heartbeat kept the GCS link alive"
        );
        assert_eq!(l.counters.unsigned_dropped, 0, "let in, not dropped");
        let wall = signing::wall_timestamp(std::time::SystemTime::now());
        l.on_bytes(&signed(&hb, &key(42), wall), from, now);
        assert!(matches!(rx.try_recv(), Ok(ToControl::GcsHeartbeat { .. })));
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn required_signing_counts_what_it_drops_and_shows_it() {
        let (mut l, path) = signing_link(true, "required");
        let from: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let now = Instant::now();
        let arm = command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        l.on_bytes(&frame(&arm), from, now);
        assert_eq!(l.counters.unsigned_dropped, 1);
        let wall = signing::wall_timestamp(std::time::SystemTime::now());
        let good = signed(&arm, &key(42), wall);
        l.on_bytes(&good, from, now);
        l.on_bytes(&good, from, now);
        assert_eq!((l.counters.signed, l.counters.replayed), (1, 1));
        let shown = l.counters().to_string();
        assert!(
            shown.contains("signing: signed 1, unsigned dropped 1, bad signature 0, replayed 1"),
            "{shown}"
        );
        // MAV_SIGN_CFG: no PARAM_SET changes it, the value kept is echoed
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 0.0,
            target_system: 1,
            target_component: 1,
            param_id: params::param_id("MAV_SIGN_CFG").into(),
            param_type: MavParamType::MAV_PARAM_TYPE_INT32,
        });
        l.out.clear();
        l.on_bytes(&signed(&set, &key(42), wall + 1), from, now);
        let out = sent(&mut l);
        assert!(out.iter().any(|m| matches!(m, MavMessage::PARAM_VALUE(p) if p.param_id.to_str().unwrap_or("") == "MAV_SIGN_CFG")));
        assert_eq!(l.counters.refused_params, 1);
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }
}
