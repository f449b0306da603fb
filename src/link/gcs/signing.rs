//! MAVLink 2 message signing (mavlink.io, "Message Signing"), failing closed: the key file
//! (64 hex characters, refused when group or others may read it, as ssh refuses a loose key),
//! the door every received frame passes (a bad signature, a replay, an unsigned frame where
//! signing is required: dropped and counted), the signature and timestamp of every frame sent,
//! and the key's rotation by SETUP_SIGNING. The SHA-256 is mavlink's
//! (`MAVLinkV2MessageRaw::calculate_signature`).

use std::collections::HashMap;
use std::io::Write;
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use mavlink::consts::v2::{IFLAG_SIGNED, SIGNATURE_VALUE_SIZE};
use mavlink::MAVLinkV2MessageRaw;

/// The secret's length, bytes.
pub const KEY_LEN: usize = 32;
/// What the signing guide lets through unsigned where signing is required: HEARTBEAT (0), so a
/// ground station without the key still sees the vehicle, and RADIO_STATUS (109), which radios
/// insert.
pub const UNSIGNED_ALLOWED: [u32; 2] = [0, 109];
/// 2015-01-01 00:00:00 UTC, the signing timestamp's epoch, in Unix seconds.
const EPOCH_2015: u64 = 1_420_070_400;
/// A new stream's first timestamp may be this much older than our time, in 10 µs units: one
/// minute, as the guide says.
pub const NEW_STREAM_WINDOW: u64 = 60 * 100_000;
/// Streams (system, component, link id) whose last timestamp is kept; only frames signed with
/// the key add one, and beyond this the stalest goes.
const MAX_STREAMS: usize = 256;
/// The timestamp is saved beside the key at least this often, in 10 µs units (the guide: at
/// least once a minute), so that a restart never goes back.
const SAVE_EVERY: u64 = 60 * 100_000;
/// MAV_SIGN_CFG's values (PX4's: 0 off, 1 on except on USB, 2 on everywhere; Kestrel has no USB,
/// so 1 is "signing, unsigned accepted" and 2 "signing required").
pub const CFG_OFF: f32 = 0.0;
pub const CFG_SIGNING: f32 = 1.0;
pub const CFG_REQUIRED: f32 = 2.0;

/// The secret; never printed.
#[derive(Clone, PartialEq, Eq)]
pub struct SecretKey(pub [u8; KEY_LEN]);

impl std::fmt::Debug for SecretKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SecretKey(..)")
    }
}

impl SecretKey {
    /// The key file's text: 64 hex characters and a newline.
    pub fn to_hex(&self) -> String {
        let mut s: String = self.0.iter().map(|b| format!("{b:02x}")).collect();
        s.push('\n');
        s
    }
}

/// A key file's text: 64 hex characters, whitespace around them ignored.
pub fn parse_key(text: &str) -> Result<SecretKey, String> {
    let hex = text.trim();
    if hex.len() != 2 * KEY_LEN || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!(
            "must hold the 32-byte secret as 64 hex characters (found {} characters)",
            hex.len()
        ));
    }
    let mut key = [0u8; KEY_LEN];
    for (i, k) in key.iter_mut().enumerate() {
        *k = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
    }
    Ok(SecretKey(key))
}

/// A mode that lets group or others read the file is refused.
pub fn loose_mode(mode: u32) -> bool {
    mode & 0o077 != 0
}

/// The key from its file, refused when the file is loose, missing or malformed.
pub fn load_key(path: &Path) -> Result<SecretKey, String> {
    let what = |e: String| format!("--signing-key {}: {e}", path.display());
    let meta = std::fs::metadata(path).map_err(|e| what(e.to_string()))?;
    let mode = meta.permissions().mode() & 0o777;
    if loose_mode(mode) {
        return Err(what(format!(
            "readable by group or others (mode {mode:03o}): chmod 600 it"
        )));
    }
    let text = std::fs::read_to_string(path).map_err(|e| what(e.to_string()))?;
    parse_key(&text).map_err(what)
}

/// Writes `text` to `path` atomically (a temporary beside it, mode 0600, then renamed over).
fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let _ = std::fs::remove_file(&tmp);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)?;
    f.write_all(text.as_bytes())?;
    f.sync_all()?;
    std::fs::rename(&tmp, path)
}

/// Saves a new key over the key file: atomically, mode 0600.
pub fn save_key(path: &Path, key: &SecretKey) -> std::io::Result<()> {
    write_private(path, &key.to_hex())
}

/// Where the last timestamp is kept: beside the key.
pub fn timestamp_path(key: &Path) -> PathBuf {
    let mut p = key.as_os_str().to_owned();
    p.push(".timestamp");
    PathBuf::from(p)
}

/// The wall clock as a signing timestamp: 10 µs units since 2015-01-01 (0 before it).
pub fn wall_timestamp(now: SystemTime) -> u64 {
    let us = now
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    us.saturating_sub(EPOCH_2015 * 1_000_000) / 10
}

fn wall_now() -> u64 {
    wall_timestamp(SystemTime::now())
}

/// What the flags ask for: the key file, and whether every message must be signed.
#[derive(Clone, Debug)]
pub struct SigningConfig {
    pub key_path: PathBuf,
    pub key: SecretKey,
    pub require: bool,
}

impl SigningConfig {
    /// MAV_SIGN_CFG for this configuration (none: 0).
    pub fn cfg(config: Option<&Self>) -> f32 {
        match config {
            None => CFG_OFF,
            Some(c) if c.require => CFG_REQUIRED,
            Some(_) => CFG_SIGNING,
        }
    }
}

/// The flags' signing: `--require-signing` without a usable key refuses to start (never falls
/// back to unsigned).
pub fn from_flags(key: Option<&Path>, require: bool) -> Result<Option<SigningConfig>, String> {
    match key {
        None if require => {
            Err("--require-signing needs --signing-key FILE: refusing to run unsigned".to_string())
        }
        None => Ok(None),
        Some(path) => Ok(Some(SigningConfig {
            key_path: path.to_path_buf(),
            key: load_key(path)?,
            require,
        })),
    }
}

/// What the links share: the key (SETUP_SIGNING on any link rotates it for all) and the clock
/// of the timestamps they sign with, which never goes back (also across restarts: it starts at
/// the later of the wall clock and the last one saved beside the key).
#[derive(Debug)]
pub struct Shared {
    key: Mutex<SecretKey>,
    key_path: PathBuf,
    pub require: bool,
    clock: AtomicU64,
    saved: AtomicU64,
}

impl Shared {
    pub fn new(config: &SigningConfig) -> Arc<Self> {
        let stored = std::fs::read_to_string(timestamp_path(&config.key_path))
            .ok()
            .and_then(|t| t.trim().parse::<u64>().ok())
            .unwrap_or(0);
        Arc::new(Self::starting_at(config, stored.max(wall_now())))
    }

    fn starting_at(config: &SigningConfig, timestamp: u64) -> Self {
        Self {
            key: Mutex::new(config.key.clone()),
            key_path: config.key_path.clone(),
            require: config.require,
            clock: AtomicU64::new(timestamp),
            saved: AtomicU64::new(timestamp),
        }
    }

    pub fn key(&self) -> SecretKey {
        self.key.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// The next timestamp to sign with: later than every one before, and not behind `wall`.
    pub fn next_timestamp(&self, wall: u64) -> u64 {
        let prev = self
            .clock
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |t| {
                Some(wall.max(t + 1))
            })
            .unwrap_or_else(|t| t);
        wall.max(prev + 1)
    }

    /// Our time for a new stream's window: the clock, brought up to the wall's.
    pub fn now(&self, wall: u64) -> u64 {
        self.clock.load(Ordering::Relaxed).max(wall)
    }

    /// An accepted timestamp later than ours moves ours on (the guide's rule).
    pub fn observe(&self, timestamp: u64) {
        self.clock.fetch_max(timestamp, Ordering::Relaxed);
    }

    /// Saves the clock beside the key when a minute has passed since the last save (or always,
    /// `force`: at exit), so that a restart starts after it.
    pub fn save_timestamp(&self, force: bool) {
        let t = self.clock.load(Ordering::Relaxed);
        let last = self.saved.load(Ordering::Relaxed);
        if !force && t < last + SAVE_EVERY {
            return;
        }
        if self
            .saved
            .compare_exchange(last, t, Ordering::Relaxed, Ordering::Relaxed)
            .is_ok()
        {
            if let Err(e) = write_private(&timestamp_path(&self.key_path), &format!("{t}\n")) {
                log::warn!("signing timestamp not saved: {e}");
            }
        }
    }

    /// SETUP_SIGNING's new key, signed with the current one: saved over the key file first
    /// (atomically, 0600), then used by every link.
    pub fn rotate(&self, key: SecretKey, initial_timestamp: u64) -> std::io::Result<()> {
        save_key(&self.key_path, &key)?;
        *self.key.lock().unwrap_or_else(|e| e.into_inner()) = key;
        self.observe(initial_timestamp);
        Ok(())
    }
}

/// The last timestamp of each stream (system, component, link id) a signed frame came on.
#[derive(Debug, Default)]
pub struct ReplayTable {
    last: HashMap<(u32, u8, u8), u64>,
}

impl ReplayTable {
    /// Whether a frame of `stream` with `timestamp` is fresh: later than the stream's last one;
    /// a new stream's within the window of our time `now`.
    pub fn fresh(&self, stream: (u32, u8, u8), timestamp: u64, now: u64) -> bool {
        match self.last.get(&stream) {
            Some(&last) => timestamp > last,
            None => timestamp + NEW_STREAM_WINDOW >= now,
        }
    }

    /// A frame of `stream` was accepted with `timestamp`.
    pub fn accept(&mut self, stream: (u32, u8, u8), timestamp: u64) {
        if !self.last.contains_key(&stream) && self.last.len() >= MAX_STREAMS {
            if let Some(stalest) = self.last.iter().min_by_key(|(_, t)| **t).map(|(k, _)| *k) {
                self.last.remove(&stalest);
            }
        }
        self.last.insert(stream, timestamp);
    }

    pub fn len(&self) -> usize {
        self.last.len()
    }

    pub fn is_empty(&self) -> bool {
        self.last.is_empty()
    }
}

/// What the door made of one frame (CRC already checked).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Door {
    /// In: `signed` when it carried a good signature.
    Accept { signed: bool },
    /// Unsigned (or MAVLink 1, which cannot be signed) where signing is required.
    UnsignedDropped,
    /// Signed, but not with our key (or we have none to check it with).
    BadSignature,
    /// Signed with our key, but not newer than its stream's last frame (or a new stream's
    /// first frame older than the window).
    Replayed,
}

/// The door of a link that has no key: a frame flagged as signed cannot be checked, and is
/// dropped (a library without signing must drop them, the guide says); the rest pass.
pub fn door_without_key(frame: &[u8]) -> Door {
    if frame[0] == mavlink::MAV_STX_V2 && frame[2] & IFLAG_SIGNED != 0 {
        Door::BadSignature
    } else {
        Door::Accept { signed: false }
    }
}

/// Compares without stopping at the first difference (the time says nothing of the value).
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

/// Whether a signed MAVLink 2 frame's signature is `key`'s.
pub fn signature_holds(frame: &[u8], key: &SecretKey) -> bool {
    let raw = crate::link::codec::raw_v2(frame);
    let mut want = [0u8; SIGNATURE_VALUE_SIZE];
    raw.calculate_signature(&key.0, &mut want);
    same(&want, raw.signature_value())
}

/// Signs a MAVLink 2 frame held in `raw` (unsigned, its checksum sealed by `seal`): the signed
/// flag set, the checksum made again (it covers the flags), then link id, timestamp and
/// signature written after it.
pub fn sign_raw(
    raw: &mut MAVLinkV2MessageRaw,
    key: &SecretKey,
    link_id: u8,
    timestamp: u64,
    seal: impl FnOnce(&mut [u8]),
) {
    *raw.incompatibility_flags_mut() |= IFLAG_SIGNED;
    seal(raw.as_mut_slice());
    *raw.signature_link_id_mut() = link_id;
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&timestamp.to_le_bytes()[..6]);
    let mut sig = [0u8; SIGNATURE_VALUE_SIZE];
    raw.calculate_signature(&key.0, &mut sig);
    raw.signature_value_mut().copy_from_slice(&sig);
}

/// One link's signing: its link id, what the links share, the streams it has heard.
#[derive(Debug)]
pub struct LinkSigning {
    pub shared: Arc<Shared>,
    pub link_id: u8,
    pub replay: ReplayTable,
}

impl LinkSigning {
    pub fn new(shared: Arc<Shared>, link_id: u8) -> Self {
        Self {
            shared,
            link_id,
            replay: ReplayTable::default(),
        }
    }

    /// The door for one CRC-checked frame, `wall` the wall clock's timestamp.
    pub fn door(&mut self, frame: &[u8], wall: u64) -> Door {
        let v2 = frame[0] == mavlink::MAV_STX_V2;
        if !v2 || frame[2] & IFLAG_SIGNED == 0 {
            let id = if v2 {
                u32::from_le_bytes([frame[7], frame[8], frame[9], 0])
            } else {
                frame[5] as u32
            };
            // MAVLink 1 cannot be signed: where signing is required, even its heartbeat is out
            return if self.shared.require && !(v2 && UNSIGNED_ALLOWED.contains(&id)) {
                Door::UnsignedDropped
            } else {
                Door::Accept { signed: false }
            };
        }
        if !signature_holds(frame, &self.shared.key()) {
            return Door::BadSignature;
        }
        let raw = crate::link::codec::raw_v2(frame);
        let stream = (raw.system_id(), raw.component_id(), raw.signature_link_id());
        let timestamp = raw.signature_timestamp();
        if !self.replay.fresh(stream, timestamp, self.shared.now(wall)) {
            return Door::Replayed;
        }
        self.replay.accept(stream, timestamp);
        self.shared.observe(timestamp);
        Door::Accept { signed: true }
    }

    /// Signs a frame about to be sent (see [`sign_raw`]).
    pub fn sign(&self, raw: &mut MAVLinkV2MessageRaw) {
        let timestamp = self.shared.next_timestamp(wall_now());
        crate::link::codec::sign_frame(raw, &self.shared.key(), self.link_id, timestamp);
        self.shared.save_timestamp(false);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::{encode_v2, frame_v2, header, sign_frame};
    use mavlink::dialects::common::*;

    fn key(b: u8) -> SecretKey {
        SecretKey([b; KEY_LEN])
    }

    fn config(require: bool) -> SigningConfig {
        SigningConfig {
            key_path: std::env::temp_dir().join("kestrel-signing-unit-test.key"),
            key: key(42),
            require,
        }
    }

    fn link(require: bool, now: u64) -> LinkSigning {
        LinkSigning::new(Arc::new(Shared::starting_at(&config(require), now)), 0)
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    fn arm() -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 1.0,
            target_system: 1,
            target_component: 1,
            ..COMMAND_LONG_DATA::default()
        })
    }

    /// `msg` signed as a ground station would sign it.
    fn signed(msg: &MavMessage, k: &SecretKey, link_id: u8, ts: u64) -> Vec<u8> {
        let mut raw = frame_v2(header(255, 190, 0), msg);
        sign_frame(&mut raw, k, link_id, ts);
        raw.raw_bytes().to_vec()
    }

    #[test]
    fn key_files_hold_64_hex_characters() {
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF";
        let k = parse_key(&format!("  {hex}\n")).unwrap();
        assert_eq!(k.0[1], 0x11);
        assert_eq!(k.0[31], 0xff);
        assert_eq!(parse_key(&k.to_hex()).unwrap(), k);
        assert!(parse_key(&hex[..62]).is_err());
        assert!(parse_key(&format!("{}zz", &hex[..62])).is_err());
        assert!(parse_key("").is_err());
        // multi-byte characters where a hex digit should be: refused, no panic on a boundary
        assert!(parse_key(&format!("é{}", &hex[..62])).is_err());
        assert!(!format!("{k:?}").contains("11"), "the key is never printed");
    }

    #[test]
    fn a_key_file_group_or_others_can_read_is_refused_and_a_rotated_key_is_private() {
        assert!(loose_mode(0o644) && loose_mode(0o640) && loose_mode(0o604));
        assert!(!loose_mode(0o600) && !loose_mode(0o400) && !loose_mode(0o700));
        let dir = std::env::temp_dir().join(format!("kestrel-signing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("key");
        save_key(&path, &key(7)).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        assert_eq!(load_key(&path).unwrap(), key(7));
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(load_key(&path).unwrap_err().contains("group or others"));
        assert!(load_key(&dir.join("missing")).is_err());
        assert!(from_flags(None, true)
            .unwrap_err()
            .contains("--signing-key"));
        assert!(from_flags(None, false).unwrap().is_none());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn our_signature_is_mavlinks_and_a_bad_one_is_refused() {
        // the wall clock's: mavlink's verifier checks a new stream against it
        let now = wall_now();
        let mut l = link(true, now);
        let f = signed(&arm(), &key(42), 3, now);
        // mavlink's own reader and verifier take our frame
        let sd = mavlink::SigningData::from_config(mavlink::SigningConfig::new(
            [42; 32], 0, false, false,
        ));
        let mut reader = mavlink::MavlinkReader::new(&f[..]);
        let raw = match reader.read_any_raw_message::<MavMessage>().unwrap() {
            mavlink::MAVLinkMessageRaw::V2(r) => r,
            _ => panic!("v2"),
        };
        assert!(sd.verify_signature(&raw));
        assert_eq!(l.door(&f, now), Door::Accept { signed: true });
        // another key, or a flipped signature byte: refused
        let other = signed(&arm(), &key(43), 3, now + 1);
        assert_eq!(l.door(&other, now), Door::BadSignature);
        let mut junk = signed(&arm(), &key(42), 3, now + 2);
        let n = junk.len();
        junk[n - 1] ^= 1;
        assert_eq!(l.door(&junk, now), Door::BadSignature);
        // unsigned: dropped where required, except HEARTBEAT; MAVLink 1 always
        let plain = encode_v2(header(255, 190, 0), &arm());
        assert_eq!(l.door(&plain, now), Door::UnsignedDropped);
        let hb = encode_v2(header(255, 190, 0), &heartbeat());
        assert_eq!(l.door(&hb, now), Door::Accept { signed: false });
        let v1 = crate::link::codec::encode_v1(header(255, 190, 0), &heartbeat());
        assert_eq!(l.door(&v1, now), Door::UnsignedDropped);
        // not required: unsigned passes, a bad signature still does not
        let mut lax = link(false, now);
        assert_eq!(lax.door(&plain, now), Door::Accept { signed: false });
        assert_eq!(lax.door(&other, now), Door::BadSignature);
        // no key at all: a frame flagged as signed cannot be checked
        assert_eq!(door_without_key(&f), Door::BadSignature);
        assert_eq!(door_without_key(&plain), Door::Accept { signed: false });
    }

    #[test]
    fn a_replayed_or_stale_frame_is_refused_per_stream() {
        let now = 5_000_000_000;
        let mut l = link(true, now);
        let first = signed(&arm(), &key(42), 1, now);
        assert_eq!(l.door(&first, now), Door::Accept { signed: true });
        // the same bytes again, or an older timestamp on the same stream
        assert_eq!(l.door(&first, now), Door::Replayed);
        assert_eq!(
            l.door(&signed(&arm(), &key(42), 1, now - 1), now),
            Door::Replayed
        );
        assert_eq!(
            l.door(&signed(&arm(), &key(42), 1, now + 1), now),
            Door::Accept { signed: true }
        );
        // another link id is another stream: within the window of our time (now + 1, the last
        // accepted) it starts, beyond it is stale
        assert_eq!(
            l.door(
                &signed(&arm(), &key(42), 2, now + 1 - NEW_STREAM_WINDOW),
                now
            ),
            Door::Accept { signed: true }
        );
        assert_eq!(
            l.door(&signed(&arm(), &key(42), 4, now - NEW_STREAM_WINDOW), now),
            Door::Replayed
        );
        // the table stays bounded whatever the streams
        let mut t = ReplayTable::default();
        for s in 0..2000u32 {
            t.accept((s, 1, 0), s as u64);
        }
        assert_eq!(t.len(), MAX_STREAMS);
    }

    #[test]
    fn timestamps_never_go_back() {
        let s = Shared::starting_at(&config(false), 100);
        assert_eq!(s.next_timestamp(50), 101, "the wall behind: one more");
        assert_eq!(s.next_timestamp(50), 102);
        assert_eq!(s.next_timestamp(500), 500, "the wall ahead: the wall");
        s.observe(1000);
        assert_eq!(s.next_timestamp(500), 1001);
        assert_eq!(s.now(10), 1001);
        // 2015-01-01 is 0; a second is 100 000 units
        let epoch = SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(EPOCH_2015);
        assert_eq!(wall_timestamp(epoch), 0);
        assert_eq!(
            wall_timestamp(epoch + std::time::Duration::from_secs(1)),
            100_000
        );
        assert_eq!(wall_timestamp(SystemTime::UNIX_EPOCH), 0);
    }
}
