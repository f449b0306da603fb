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
}

impl DoorTally {
    /// Counts one frame's verdict; whether it goes on to be decoded.
    pub fn note(&mut self, door: Door, frame: &[u8]) -> bool {
        match door {
            Door::Accept { signed } => {
                self.signed += signed as u64;
                let v2 = frame[0] == mavlink::MAV_STX_V2;
                if v2 && u32::from_le_bytes([frame[7], frame[8], frame[9], 0]) == SETUP_SIGNING_ID {
                    if signed && self.setups < 32 {
                        self.setup_signed |= 1 << self.setups;
                    }
                    self.setups += 1;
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
    pub(super) fn door(signing: &mut Option<signing::LinkSigning>, frame: &[u8], wall: u64) -> Door {
        match signing {
            Some(s) => s.door(frame, wall),
            None => signing::door_without_key(frame),
        }
    }

    /// SETUP_SIGNING: a new key, only from a sender that signed it with the current one; never
    /// a key where none is configured, and never "no key" (signing cannot be switched off
    /// from the network). Saved over the key file (atomically, 0600) and confirmed by a
    /// STATUSTEXT that never holds the key.
    pub(super) fn on_setup_signing(
        &mut self,
        s: &SETUP_SIGNING_DATA,
        signed: bool,
        now: Instant,
    ) {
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
            Some(l) => match l.shared.rotate(SecretKey(s.secret_key), s.initial_timestamp) {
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
                log::info!("{} link: signing key updated by SETUP_SIGNING", self.config.name);
                (MavSeverity::MAV_SEVERITY_NOTICE, "Signing key updated".to_string())
            }
        };
        self.status_text(severity, &text, statustext::event(&text), now);
    }

    /// A PARAM_SET of MAV_SIGN_CFG: refused (the command line sets it), the value kept echoed
    /// to the sender. False for any other parameter.
    pub(super) fn refuse_sign_cfg(&mut self, from: SocketAddr, p: &PARAM_SET_DATA, now: Instant) -> bool {
        if params::param_name(&p.param_id) != "MAV_SIGN_CFG" || !self.for_us(p.target_system, p.target_component) {
            return false;
        }
        self.counters.refused_params += 1;
        let text = "MAV_SIGN_CFG is read-only: set by --signing-key";
        self.status_text(MavSeverity::MAV_SEVERITY_WARNING, text, statustext::Cause::RefusedParam, now);
        if let Some(m) = Params::index_of("MAV_SIGN_CFG").and_then(|i| params::param_value(&self.params, i)) {
            self.send_to(from, &m, now);
        }
        true
    }
}
