//! The link itself: its peers, its channels to the control loop, and the dispatch of what
//! arrives (datagrams, TCP connections, the control loop's replies) to each microservice's room
//! (`command_service`, `param_service`, `missions`, `offboard_service`, `stream_service`).

use std::net::SocketAddr;
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::MavHeader;

use super::commands::RetryMemory;
use super::peers::{self, PeerTable};
use super::signing_service::DoorTally;
use super::statustext::{self, TextLimiter};
use super::tlog::Tlog;
use super::{
    identity, mission_protocol, missions, offboard, signing, LinkCounters, ToControl, ToLink,
};
use crate::link::codec::{command_ack_for_id, decode_datagram_with};
use crate::link::streams::Streams;
use crate::link::telemetry::{self, Snapshot};
use crate::params::Params;

/// UDP peers a link answers at once; a newcomer beyond this replaces the one heard least
/// recently (the configured ground station is never replaced).
pub const MAX_PEERS: usize = 16;
/// TCP clients a link serves at once; a newcomer beyond takes the slot of the one idle longest
/// (`tcp_slots`).
pub const MAX_TCP_CLIENTS: usize = 8;
/// A UDP peer silent this long is no longer sent the streams.
pub const PEER_EXPIRY: Duration = Duration::from_secs(10);
/// GCS heartbeats are passed to the control loop at most this often (a flood of them must not
/// fill its queue).
const GCS_HEARTBEAT_EVERY: Duration = Duration::from_millis(100);
/// Offboard setpoints and joystick samples a link passes on per second of wall time, and the
/// burst: a 50 Hz offboard stream and a 25 Hz joystick fit; a flood of them cannot fill the
/// control loop's queue and crowd out commands.
const STREAMED_INPUT_RATE: f64 = 200.0;
pub(super) const STREAMED_INPUT_BURST: f64 = 50.0;

/// The link's configuration.
#[derive(Clone, Debug)]
pub struct LinkConfig {
    pub name: &'static str,
    pub bind: SocketAddr,
    /// Where the stream goes before anyone talks (QGC 14550, MAVSDK 14540); None for TCP.
    pub default_peer: Option<SocketAddr>,
    pub system_id: u8,
    pub tcp: bool,
}

/// The parameter file and what it holds: the file's values and every change accepted since, but
/// not the command line's overrides (`--controller` applies to one run, not to the file).
#[derive(Clone, Debug)]
pub struct Persist {
    pub path: std::path::PathBuf,
    pub saved: Params,
}

pub struct GcsLink {
    pub config: LinkConfig,
    pub index: usize,
    pub(super) peers: PeerTable,
    pub(super) params: Params,
    pub(super) to_control: SyncSender<ToControl>,
    pub(super) snapshot: Snapshot,
    /// The streams' schedule; the control loop wakes the link with a snapshot when the earliest
    /// is due (`next_stream_due`).
    pub(super) streams: Streams,
    pub(super) started: Instant,
    pub(super) last_heartbeat: Option<Instant>,
    pub(super) last_gcs_heartbeat: Option<Instant>,
    pub(super) sequence: u8,
    pub counters: LinkCounters,
    /// The parameter file, shared by the links (PREFLIGHT_STORAGE on any of them).
    pub persist: Option<Arc<Mutex<Persist>>>,
    /// This link saves accepted changes into the file (one link does, for all).
    pub saves_params: bool,
    pub(super) text_id: u16,
    pub(super) texts: TextLimiter,
    pub(super) retries: RetryMemory,
    pub(super) param_fanout: super::param_fanout::ParamFanout,
    pub(super) streamed_inputs: peers::TokenBucket,
    pub tlog: Option<Tlog>,
    /// Frames to send, and to whom: the shell (`net`) takes them after each event.
    pub out: Vec<(SocketAddr, Vec<u8>)>,
    /// The mission protocol, shared by the links (one upload at a time, one set of lists).
    pub missions: Arc<Mutex<mission_protocol::Protocol>>,
    /// Where accepted lists are saved (beside the parameter file), if anywhere.
    pub mission_store: Option<missions::Store>,
    /// MAVLink 2 signing (`--signing-key`): what arrives is checked at the door, what leaves
    /// is signed. None: no key (a frame flagged as signed is dropped, it cannot be checked).
    pub signing: Option<signing::LinkSigning>,
}

impl GcsLink {
    pub fn new(
        config: LinkConfig,
        index: usize,
        params: Params,
        to_control: SyncSender<ToControl>,
        now: Instant,
    ) -> Self {
        let peers = if config.tcp {
            PeerTable::new(None, MAX_TCP_CLIENTS, None, now)
        } else {
            PeerTable::new(config.default_peer, MAX_PEERS, Some(PEER_EXPIRY), now)
        };
        Self {
            config,
            index,
            peers,
            params,
            to_control,
            snapshot: Snapshot::default(),
            streams: Streams::default(),
            started: now,
            last_heartbeat: None,
            last_gcs_heartbeat: None,
            sequence: 0,
            counters: LinkCounters::default(),
            persist: None,
            saves_params: false,
            text_id: 0,
            texts: TextLimiter::default(),
            retries: RetryMemory::default(),
            param_fanout: Default::default(),
            streamed_inputs: peers::TokenBucket::new(
                STREAMED_INPUT_RATE,
                STREAMED_INPUT_BURST,
                now,
            ),
            tlog: None,
            out: Vec::new(),
            missions: Arc::default(),
            mission_store: None,
            signing: None,
        }
    }

    /// The counters, with those kept elsewhere brought in.
    pub fn counters(&self) -> LinkCounters {
        let mut c = self.counters.clone();
        c.texts_suppressed = self.texts.suppressed;
        c.peers_evicted = self.peers.evicted;
        c.tlog_dropped = self.tlog.as_ref().map_or(0, |t| t.dropped());
        c
    }

    pub(super) fn for_us(&self, system: u8, component: u8) -> bool {
        (system == 0 || system == self.config.system_id) && (component == 0 || component == 1)
    }

    /// Hands a request to the control loop; a full queue: Err, to be refused at once.
    pub(super) fn forward(&mut self, request: ToControl) -> Result<(), ()> {
        self.to_control.try_send(request).map_err(|_| ())
    }

    /// A TCP client connected: it is a peer from now on, and hears who we are at once.
    pub fn connected(&mut self, addr: SocketAddr, now: Instant) {
        self.counters.connections += 1;
        self.peers.heard(addr, now);
        let hb = telemetry::heartbeat(&self.snapshot);
        self.send_to(addr, &hb, now);
        for m in statustext::messages(MavSeverity::MAV_SEVERITY_INFO, &identity::startup_text(), 0)
        {
            self.send_to(addr, &m, now);
        }
    }

    pub fn disconnected(&mut self, addr: SocketAddr) {
        self.peers.remove(addr);
    }

    /// The bytes of one datagram (UDP) or of the whole frames a connection delivered (TCP).
    pub fn on_bytes(&mut self, bytes: &[u8], from: SocketAddr, now: Instant) {
        let tlog = self.tlog.clone();
        // the wall clock only where it is needed: a new signed stream's window
        let wall = match &self.signing {
            Some(_) => signing::wall_timestamp(std::time::SystemTime::now()),
            None => 0,
        };
        let mut tally = DoorTally::default();
        let link_signing = &mut self.signing;
        let d = decode_datagram_with(bytes, |frame| {
            if let Some(t) = &tlog {
                t.frame(frame);
            }
            tally.note(Self::door(link_signing, frame, wall), frame)
        });
        tally.add_to(&mut self.counters, self.config.name, from);
        self.counters.received += 1;
        if d.garbage {
            self.counters.garbage += 1;
        }
        self.counters.bad_frames += d.bad_frames as u64;
        if !d.messages.is_empty() || !d.unknown_commands.is_empty() {
            self.peers.heard(from, now);
        }
        for i in &d.unknown_mission_items {
            self.on_unknown_mission_item(from, i, now);
        }
        // a command id the dialect does not define: UNSUPPORTED, as for any unknown one
        for c in &d.unknown_commands {
            if !self.for_us(c.target_system, c.target_component) {
                self.counters.not_for_us += 1;
                continue;
            }
            self.counters.unsupported_commands += 1;
            let header = self.next_header();
            let ack = command_ack_for_id(
                header,
                c.command,
                MavResult::MAV_RESULT_UNSUPPORTED,
                c.header.system_id as u8,
                c.header.component_id,
            );
            let ack = self.signed(ack);
            self.send_frame(from, ack, now);
        }
        // MAVLink 1 and 2 are both accepted here (pymavlink defaults to 1), unless signing is
        // required (the door kept MAVLink 1 out)
        let (mut setups, mut heartbeats) = (0, 0);
        let required = self.signing.as_ref().is_some_and(|s| s.shared.require);
        for m in d.messages {
            match &m.message {
                MavMessage::SETUP_SIGNING(s) => {
                    self.on_setup_signing(s, tally.setup_signed(setups), now);
                    setups += 1;
                    continue;
                }
                MavMessage::HEARTBEAT(_) => {
                    heartbeats += 1;
                    // an unsigned one where signing is required: its sender hears us (it was
                    // let in for that), but it cannot keep the ground-station link alive
                    if required && !tally.heartbeat_signed(heartbeats - 1) {
                        continue;
                    }
                }
                _ => {}
            }
            self.handle(from, m.header, m.message, now);
        }
    }

    // the legacy SET_MODE is deprecated, yet QGroundControl changes PX4 modes with it
    #[allow(deprecated)]
    fn handle(&mut self, from: SocketAddr, header: MavHeader, msg: MavMessage, now: Instant) {
        let sender = (header.system_id as u8, header.component_id);
        match msg {
            MavMessage::HEARTBEAT(h) => {
                if h.mavtype == MavType::MAV_TYPE_GCS
                    && self
                        .last_gcs_heartbeat
                        .is_none_or(|t| now.saturating_duration_since(t) >= GCS_HEARTBEAT_EVERY)
                {
                    self.last_gcs_heartbeat = Some(now);
                    // a full queue: the next heartbeat comes within a second
                    let _ = self.forward(ToControl::GcsHeartbeat { link: self.index });
                }
            }
            MavMessage::COMMAND_LONG(c) => self.on_command_long(from, sender, &c, now),
            MavMessage::COMMAND_INT(c) => self.on_command_int(from, sender, &c, now),
            MavMessage::SET_MODE(m) => self.on_set_mode(from, &m, now),
            MavMessage::PING(p) => {
                if let Some(r) = identity::ping_reply(&p, sender.0, sender.1) {
                    self.send_to(from, &r, now);
                }
            }
            MavMessage::PARAM_REQUEST_LIST(p) => self.on_param_request_list(from, &p, now),
            MavMessage::PARAM_REQUEST_READ(p) => self.on_param_request_read(from, &p, now),
            MavMessage::PARAM_SET(p) => {
                if !self.refuse_sign_cfg(from, &p, now) {
                    self.on_param_set(from, &p, now)
                }
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => {
                if self.setpoint_for_us(s.target_system, s.target_component) {
                    let sp = offboard::local_ned(&s, &self.frame());
                    self.offboard(sp, now);
                }
            }
            MavMessage::SET_POSITION_TARGET_GLOBAL_INT(s) => {
                if self.setpoint_for_us(s.target_system, s.target_component) {
                    let sp = offboard::global_int(&s, &self.frame());
                    self.offboard(sp, now);
                }
            }
            MavMessage::SET_ATTITUDE_TARGET(s) => {
                if self.setpoint_for_us(s.target_system, s.target_component) {
                    let sp = offboard::attitude_target(&s);
                    self.offboard(sp, now);
                }
            }
            MavMessage::MANUAL_CONTROL(m) => self.on_manual(&m, now),
            m if missions::targets(&m).is_some() => {
                let (sys, comp) = missions::targets(&m).expect("checked");
                if !self.for_us(sys, comp) {
                    self.counters.not_for_us += 1;
                    return;
                }
                self.on_mission(from, sender, &m, now);
            }
            _ => self.counters.unhandled += 1,
        }
    }

    /// A reply from the control loop, to the room it concerns.
    pub fn on_reply(&mut self, m: ToLink, now: Instant) {
        match m {
            ToLink::Ack {
                reply,
                result,
                result_param2,
            } => self.on_ack(&reply, result, result_param2, now),
            ToLink::StatusText { severity, text } => {
                self.status_text(severity, &text, statustext::event(&text), now)
            }
            ToLink::MissionReached { seq } => {
                let m = MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq });
                self.broadcast(&m, now);
            }
            ToLink::ParamValue { index, value, to } => self.on_param_value(index, value, to, now),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;

    #[test]
    fn gcs_heartbeats_are_passed_on_at_a_bounded_rate() {
        let (mut l, rx) = link();
        let now = Instant::now();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        for _ in 0..100 {
            l.on_bytes(&frame(&hb), "127.0.0.1:40000".parse().unwrap(), now);
        }
        assert!(matches!(
            rx.try_recv(),
            Ok(ToControl::GcsHeartbeat { link: 0 })
        ));
        assert!(rx.try_recv().is_err());
    }
}
