//! The ground-station links (QGroundControl's UDP 14550, MAVSDK's UDP 14540, TCP 5760), split by
//! MAVLink microservice as PX4's mavlink module is: this file holds the link itself (peers,
//! budgets, what goes where), `heartbeat` the streams, `commands`, `params`, `missions`,
//! `offboard` (setpoints and the joystick), `identity`, `tlog`; `net` runs each link as a task
//! on a small tokio runtime.
//!
//! A link meets the control loop only through channels that cannot delay it: requests go in a
//! bounded queue (full: TEMPORARILY_REJECTED), replies come back on a lossless one, telemetry as
//! the latest snapshot, which a slow link skips instead of queueing. Everything received is
//! untrusted: a refused input gets its answer (ACK, PARAM_VALUE with the old value, STATUSTEXT)
//! and a counter, never a panic; what a link sends is bounded per peer and per cause.

pub mod command_rules;
pub mod commands;
pub mod heartbeat;
pub mod identity;
pub mod mission_protocol;
pub mod missions;
pub mod net;
pub mod offboard;
pub mod params;
pub mod peers;
pub mod statustext;
pub mod tlog;

use std::net::SocketAddr;
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::MavHeader;

use super::codec::{command_ack_for_id, decode_datagram_with, encode_v2};
use super::streams::Streams;
use super::telemetry::{self, Snapshot};
use crate::commander::{FlightMode, Request};
use crate::params::Params;
use commands::{Action, CommandIn, IntArgs, RetryMemory, Seen, Storage};
use heartbeat::Available;
pub use params::{decode_param, encode_param};
use peers::PeerTable;
use statustext::{Cause, TextLimiter};
use tlog::Tlog;

/// From a link to the control loop.
#[derive(Debug)]
pub enum ToControl {
    Command {
        request: Request,
        reply: Reply,
    },
    SetParam {
        name: String,
        value: f32,
    },
    /// Several parameters at once (PREFLIGHT_STORAGE read or reset), answered by one ACK.
    SetParams {
        values: Vec<(String, f32)>,
        reply: Reply,
    },
    /// Streamed, no reply: a full queue drops it (the next one follows within 20-500 ms).
    Offboard(crate::commander::OffboardSetpoint),
    Manual(crate::commander::ManualInput),
    /// A ground station's HEARTBEAT reached link `link` (the data-link-loss failsafe's clock).
    GcsHeartbeat {
        link: usize,
    },
    /// KES_CMD_SIM_HOLD, for the control loop itself (not the commander). `retry`: it may be a
    /// retransmission (COMMAND_LONG's confirmation > 0, any COMMAND_INT), so a hold already
    /// reached for it is not started again.
    SimHold {
        request: commands::SimHoldRequest,
        retry: bool,
        reply: Reply,
    },
    /// An uploaded (or cleared) mission, fence or rally list, checked whole: the commander's now.
    Mission {
        kind: crate::commander::mission_items::MissionKind,
        items: Vec<crate::commander::mission_items::MissionItem>,
    },
}

/// Who to answer, and for which command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reply {
    pub link: usize,
    pub addr: SocketAddr,
    pub command: MavCmd,
    pub system_id: u8,
    pub component_id: u8,
    /// The command's identity for retries (`commands::retry_key`).
    pub token: u64,
}

/// Replies from the control loop to the links: every one is delivered (telemetry travels apart,
/// as the latest snapshot).
#[derive(Clone, Debug)]
pub enum ToLink {
    /// A command's answer; `result_param2` is 0 but for KES_CMD_SIM_HOLD (the held sample's
    /// time, ms).
    Ack {
        reply: Reply,
        result: MavResult,
        result_param2: i32,
    },
    StatusText {
        severity: MavSeverity,
        text: String,
    },
    /// A parameter changed (or a set was refused: the value now stored).
    ParamValue {
        index: usize,
        value: f32,
    },
    /// The mission reached item `seq` (MISSION_ITEM_REACHED).
    MissionReached {
        seq: u16,
    },
}

/// What the link refused or could not do; printed at exit.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LinkCounters {
    pub received: u64,
    pub garbage: u64,
    pub bad_frames: u64,
    pub not_for_us: u64,
    pub unsupported_commands: u64,
    pub refused_params: u64,
    pub busy: u64,
    pub unhandled: u64,
    /// Retries answered from memory, not executed again.
    pub retries: u64,
    pub refused_setpoints: u64,
    /// Messages over a peer's send budget, or that its socket or connection could not take.
    pub over_budget: u64,
    pub send_failures: u64,
    pub texts_suppressed: u64,
    pub peers_evicted: u64,
    pub connections: u64,
    pub connections_refused: u64,
    pub tlog_dropped: u64,
    /// Mission-protocol transfers refused or failed (each with its MISSION_ACK).
    pub refused_missions: u64,
}

impl std::fmt::Display for LinkCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} datagrams; refused: garbage {}, bad frames {}, not for us {}, unsupported commands {}, parameters {}, busy {}, unhandled {}",
            self.received, self.garbage, self.bad_frames, self.not_for_us, self.unsupported_commands, self.refused_params, self.busy, self.unhandled)?;
        write!(f, ", setpoints {}; retries answered {}; not sent: over budget {}, send failures {}, texts suppressed {}; peers evicted {}",
            self.refused_setpoints, self.retries, self.over_budget, self.send_failures, self.texts_suppressed, self.peers_evicted)?;
        if self.connections > 0 || self.connections_refused > 0 {
            write!(
                f,
                "; TCP connections {} (refused {})",
                self.connections, self.connections_refused
            )?;
        }
        if self.refused_missions > 0 {
            write!(f, "; mission transfers refused {}", self.refused_missions)?;
        }
        if self.tlog_dropped > 0 {
            write!(f, "; tlog frames dropped {}", self.tlog_dropped)?;
        }
        Ok(())
    }
}

/// UDP peers a link answers at once; a newcomer beyond this replaces the one heard least
/// recently (the configured ground station is never replaced).
pub const MAX_PEERS: usize = 16;
/// TCP clients a link serves at once; more are refused (closed at once).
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
const STREAMED_INPUT_BURST: f64 = 50.0;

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
    peers: PeerTable,
    params: Params,
    to_control: SyncSender<ToControl>,
    snapshot: Snapshot,
    /// The streams' schedule; the control loop wakes the link with a snapshot when the earliest
    /// is due (`next_stream_due`).
    streams: Streams,
    started: Instant,
    last_heartbeat: Option<Instant>,
    last_gcs_heartbeat: Option<Instant>,
    sequence: u8,
    pub counters: LinkCounters,
    /// The parameter file, shared by the links (PREFLIGHT_STORAGE on any of them).
    pub persist: Option<Arc<Mutex<Persist>>>,
    /// This link saves accepted changes into the file (one link does, for all).
    pub saves_params: bool,
    text_id: u16,
    texts: TextLimiter,
    retries: RetryMemory,
    streamed_inputs: peers::TokenBucket,
    pub tlog: Option<Tlog>,
    /// Frames to send, and to whom: the shell (`net`) takes them after each event.
    pub out: Vec<(SocketAddr, Vec<u8>)>,
    /// The mission protocol, shared by the links (one upload at a time, one set of lists).
    pub missions: Arc<Mutex<mission_protocol::Protocol>>,
    /// Where accepted lists are saved (beside the parameter file), if anywhere.
    pub mission_store: Option<missions::Store>,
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
            streamed_inputs: peers::TokenBucket::new(
                STREAMED_INPUT_RATE,
                STREAMED_INPUT_BURST,
                now,
            ),
            tlog: None,
            out: Vec::new(),
            missions: Arc::default(),
            mission_store: None,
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

    /// Our header for the next frame this link sends.
    fn next_header(&mut self) -> MavHeader {
        let header = MavHeader {
            system_id: self.config.system_id as u32,
            component_id: 1,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        header
    }

    fn log_frame(&self, frame: &[u8]) {
        if let Some(t) = &self.tlog {
            t.frame(frame);
        }
    }

    /// A frame to `addr`, within its budget.
    fn send_frame(&mut self, addr: SocketAddr, frame: Vec<u8>, now: Instant) {
        if self.peers.spend(addr, now) {
            self.log_frame(&frame);
            self.out.push((addr, frame));
        } else {
            self.counters.over_budget += 1;
        }
    }

    fn send_to(&mut self, addr: SocketAddr, msg: &MavMessage, now: Instant) {
        let header = self.next_header();
        self.send_frame(addr, encode_v2(header, msg), now);
    }

    /// To the default peer and everyone heard recently (TCP: every client), logged once. For
    /// what bounds itself (streams, heartbeats, rate-limited texts, state changes): no budget,
    /// so a stream burst (before the decimation has measured the speed) cannot starve a text.
    fn broadcast(&mut self, msg: &MavMessage, now: Instant) {
        self.broadcast_within(msg, now, false);
    }

    /// A broadcast a client's input causes (PARAM_VALUE after a set): within each budget.
    fn broadcast_budgeted(&mut self, msg: &MavMessage, now: Instant) {
        self.broadcast_within(msg, now, true);
    }

    fn broadcast_within(&mut self, msg: &MavMessage, now: Instant, budgeted: bool) {
        let header = self.next_header();
        let frame = encode_v2(header, msg);
        let mut logged = false;
        for t in self.peers.targets(now) {
            if !budgeted || self.peers.spend(t, now) {
                if !logged {
                    self.log_frame(&frame);
                    logged = true;
                }
                self.out.push((t, frame.clone()));
            } else {
                self.counters.over_budget += 1;
            }
        }
    }

    /// STATUSTEXT to everyone, printable only, within the rate of its cause.
    fn status_text(&mut self, severity: MavSeverity, text: &str, cause: Cause, now: Instant) {
        if !self.texts.allow(cause, now) {
            return;
        }
        self.text_id = self.text_id.wrapping_add(1).max(1);
        for m in statustext::messages(severity, &statustext::printable(text), self.text_id) {
            self.broadcast(&m, now);
        }
    }

    fn ack(
        &mut self,
        addr: SocketAddr,
        command: MavCmd,
        result: MavResult,
        sys: u8,
        comp: u8,
        now: Instant,
    ) {
        let reply = Reply {
            link: self.index,
            addr,
            command,
            system_id: sys,
            component_id: comp,
            token: 0,
        };
        self.ack_with(&reply, result, 0, now);
    }

    fn ack_with(&mut self, r: &Reply, result: MavResult, result_param2: i32, now: Instant) {
        let msg = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: r.command,
            result,
            progress: 0,
            result_param2,
            target_system: r.system_id,
            target_component: r.component_id,
        });
        self.send_to(r.addr, &msg, now);
    }

    fn for_us(&self, system: u8, component: u8) -> bool {
        (system == 0 || system == self.config.system_id) && (component == 0 || component == 1)
    }

    /// Hands a request to the control loop; a full queue: Err, to be refused at once.
    fn forward(&mut self, request: ToControl) -> Result<(), ()> {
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
        let d = decode_datagram_with(bytes, |frame| {
            if let Some(t) = &tlog {
                t.frame(frame);
            }
        });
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
            self.send_frame(from, ack, now);
        }
        // MAVLink 1 and 2 are both accepted here (pymavlink defaults to 1)
        for m in d.messages {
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
            MavMessage::COMMAND_LONG(c) => {
                if !self.for_us(c.target_system, c.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                let c = CommandIn {
                    command: c.command,
                    params,
                    int: None,
                    confirmation: Some(c.confirmation),
                };
                self.handle_command(from, sender, c, now);
            }
            MavMessage::COMMAND_INT(c) => {
                if !self.for_us(c.target_system, c.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                let int = Some(IntArgs {
                    frame: c.frame,
                    x: c.x,
                    y: c.y,
                });
                let c = CommandIn {
                    command: c.command,
                    params,
                    int,
                    confirmation: None,
                };
                self.handle_command(from, sender, c, now);
            }
            MavMessage::SET_MODE(m) => {
                if m.target_system != self.config.system_id {
                    self.counters.not_for_us += 1;
                    return;
                }
                let main = (m.custom_mode >> 16) & 0xff;
                let sub = (m.custom_mode >> 24) & 0xff;
                match FlightMode::from_px4(main, sub) {
                    Some(mode) => {
                        // legacy SET_MODE has no ACK: the heartbeat shows the result
                        let reply = Reply {
                            link: usize::MAX,
                            addr: from,
                            command: MavCmd::MAV_CMD_DO_SET_MODE,
                            system_id: 0,
                            component_id: 0,
                            token: 0,
                        };
                        let request = Request::SetMode(mode);
                        if self.forward(ToControl::Command { request, reply }).is_err() {
                            self.counters.busy += 1;
                        }
                    }
                    None => {
                        self.counters.unsupported_commands += 1;
                        self.status_text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("Mode {main}.{sub} is not supported"),
                            Cause::Mode,
                            now,
                        );
                    }
                }
            }
            MavMessage::PING(p) => {
                if let Some(r) = identity::ping_reply(&p, sender.0, sender.1) {
                    self.send_to(from, &r, now);
                }
            }
            MavMessage::PARAM_REQUEST_LIST(p) => {
                if !self.for_us(p.target_system, p.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                for i in 0..Params::count() {
                    if let Some(m) = params::param_value(&self.params, i) {
                        self.send_to(from, &m, now);
                    }
                }
            }
            MavMessage::PARAM_REQUEST_READ(p) => {
                if !self.for_us(p.target_system, p.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let index = if p.param_index >= 0 {
                    Some(p.param_index as usize)
                } else {
                    Params::index_of(&params::param_name(&p.param_id))
                };
                match index.and_then(|i| params::param_value(&self.params, i)) {
                    Some(m) => self.send_to(from, &m, now),
                    None => self.counters.refused_params += 1,
                }
            }
            MavMessage::PARAM_SET(p) => {
                if !self.for_us(p.target_system, p.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                self.handle_param_set(from, &p, now);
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
            MavMessage::MANUAL_CONTROL(m) => {
                if m.target != self.config.system_id {
                    self.counters.not_for_us += 1;
                    return;
                }
                if !self.streamed_inputs.take(now)
                    || self
                        .forward(ToControl::Manual(offboard::manual(&m)))
                        .is_err()
                {
                    self.counters.busy += 1;
                }
            }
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

    /// Setpoints must name this system exactly (as PX4's offboard requires).
    fn setpoint_for_us(&mut self, system: u8, component: u8) -> bool {
        let ok = system == self.config.system_id && (component == 0 || component == 1);
        if !ok {
            self.counters.not_for_us += 1;
        }
        ok
    }

    fn frame(&self) -> offboard::Frame {
        let s = &self.snapshot;
        offboard::Frame {
            origin: s.origin,
            home_altitude: s.home.map(|(_, g)| g.altitude),
            yaw: crate::model::Euler::from_quaternion(&s.state.attitude).yaw,
        }
    }

    fn offboard(&mut self, sp: Result<crate::commander::OffboardSetpoint, String>, now: Instant) {
        match sp {
            Ok(sp) => {
                if !self.streamed_inputs.take(now) || self.forward(ToControl::Offboard(sp)).is_err()
                {
                    self.counters.busy += 1;
                }
            }
            Err(why) => {
                self.counters.refused_setpoints += 1;
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("Offboard setpoint refused: {why}"),
                    Cause::Link,
                    now,
                );
            }
        }
    }

    fn handle_command(&mut self, from: SocketAddr, sender: (u8, u8), c: CommandIn, now: Instant) {
        let (sys, comp) = sender;
        log::debug!(
            "{} link: {:?} {:?} {:?} from {from} ({sys}/{comp})",
            self.config.name,
            c.command,
            c.params,
            c.int
        );
        let ctx = commands::Context {
            home_altitude: self.snapshot.home.map(|(_, g)| g.altitude),
        };
        let command = c.command;
        let reply = |token| Reply {
            link: self.index,
            addr: from,
            command,
            system_id: sys,
            component_id: comp,
            token,
        };
        match commands::parse(&c, &ctx) {
            Action::Forward(request) => {
                let token = commands::retry_key((from, sys, comp), &c);
                let sender = commands::sender_key((from, sys, comp));
                match self.retries.seen(token, c.may_be_retry(), now) {
                    // answered when the answer comes, with an ACK of its own
                    Seen::Pending => self.counters.retries += 1,
                    Seen::Answered(result) => {
                        self.counters.retries += 1;
                        self.ack(from, command, result, sys, comp, now);
                    }
                    Seen::New => {
                        let reply = reply(token);
                        match self.forward(ToControl::Command { request, reply }) {
                            Ok(()) => self.retries.forwarded(token, sender, now),
                            Err(()) => {
                                self.counters.busy += 1;
                                self.ack(
                                    from,
                                    command,
                                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                                    sys,
                                    comp,
                                    now,
                                );
                            }
                        }
                    }
                }
            }
            Action::RequestMessage(id) => {
                let (result, msg) =
                    match heartbeat::message(id, &self.snapshot, self.config.system_id) {
                        Available::Now(m) => (MavResult::MAV_RESULT_ACCEPTED, Some(m)),
                        Available::NotYet => (MavResult::MAV_RESULT_TEMPORARILY_REJECTED, None),
                        Available::Unknown => {
                            self.counters.unsupported_commands += 1;
                            (MavResult::MAV_RESULT_UNSUPPORTED, None)
                        }
                    };
                self.ack(from, command, result, sys, comp, now);
                if let Some(m) = msg {
                    self.send_to(from, &m, now);
                }
            }
            Action::SetMessageInterval { id, interval_us } => {
                let known = heartbeat::message(id, &self.snapshot, self.config.system_id)
                    != Available::Unknown;
                let result = if known {
                    // due at once when on, not due at all when off
                    self.streams.set_interval(id, interval_us);
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    self.counters.unsupported_commands += 1;
                    MavResult::MAV_RESULT_UNSUPPORTED
                };
                self.ack(from, command, result, sys, comp, now);
            }
            Action::RunPrearmChecks => {
                self.ack(
                    from,
                    command,
                    MavResult::MAV_RESULT_ACCEPTED,
                    sys,
                    comp,
                    now,
                );
                let status = telemetry::sys_status(&self.snapshot);
                self.broadcast_budgeted(&status, now);
                let mut missing: Vec<&str> = self.snapshot.status.missing();
                if self.snapshot.sensor_timeout {
                    missing.insert(0, "no sensor data");
                }
                let (severity, text) = if missing.is_empty() {
                    (
                        MavSeverity::MAV_SEVERITY_INFO,
                        "Preflight checks passed".to_string(),
                    )
                } else {
                    (
                        MavSeverity::MAV_SEVERITY_WARNING,
                        format!("Preflight checks failed: {}", missing.join(", ")),
                    )
                };
                self.status_text(severity, &text, statustext::event(&text), now);
            }
            Action::Storage(op) => {
                let result = self.storage(op, reply(0), now);
                if let Some(result) = result {
                    self.ack(from, command, result, sys, comp, now);
                }
            }
            Action::SimHold(request) => {
                // the loop answers each send: it tells a retry from a new hold by the hold's
                // state, which the link's memory (one second of wall time) cannot know
                let retry = c.may_be_retry();
                let reply = reply(0);
                if self
                    .forward(ToControl::SimHold {
                        request,
                        retry,
                        reply,
                    })
                    .is_err()
                {
                    self.counters.busy += 1;
                    let result = MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                    self.ack(from, command, result, sys, comp, now);
                }
            }
            Action::Accept => self.ack(
                from,
                command,
                MavResult::MAV_RESULT_ACCEPTED,
                sys,
                comp,
                now,
            ),
            Action::Refuse(result) => {
                if result == MavResult::MAV_RESULT_UNSUPPORTED {
                    self.counters.unsupported_commands += 1;
                }
                self.ack(from, command, result, sys, comp, now);
            }
            // a field broke its rule: DENIED, and the STATUSTEXT names the field (at most one
            // a second however many come)
            Action::Denied(breach) => {
                self.ack(from, command, MavResult::MAV_RESULT_DENIED, sys, comp, now);
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &breach.to_string(),
                    Cause::RefusedCommand,
                    now,
                );
            }
        }
    }

    /// PREFLIGHT_STORAGE: the result now, or None when the control loop answers.
    fn storage(&mut self, op: Storage, reply: Reply, now: Instant) -> Option<MavResult> {
        if self.snapshot.armed {
            self.status_text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "Parameter storage refused while armed",
                Cause::Link,
                now,
            );
            return Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
        }
        let persist = self.persist.clone();
        let target = match (op, &persist) {
            (Storage::ResetToDefaults, _) => {
                // the system id stays: it names this instance (and applies at the next start)
                let mut d = Params::default();
                let _ = d.set("MAV_SYS_ID", self.params.get("MAV_SYS_ID"));
                d
            }
            (_, None) => {
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "No parameter file: start kestrel with --params FILE",
                    Cause::Link,
                    now,
                );
                return Some(MavResult::MAV_RESULT_DENIED);
            }
            (Storage::Write, Some(p)) => {
                let p = p.lock().unwrap_or_else(|e| e.into_inner());
                return Some(match p.saved.save(&p.path) {
                    Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                    Err(e) => {
                        let text = format!("Parameters not saved: {e}");
                        log::error!("{text} ({})", p.path.display());
                        drop(p);
                        self.status_text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &text,
                            Cause::Link,
                            now,
                        );
                        MavResult::MAV_RESULT_FAILED
                    }
                });
            }
            (Storage::Read, Some(p)) => {
                let path = p.lock().unwrap_or_else(|e| e.into_inner()).path.clone();
                let loaded = if path.exists() {
                    Params::load(&path)
                } else {
                    Ok(Params::default())
                };
                match loaded {
                    Ok(l) => l,
                    Err(e) => {
                        self.status_text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("Parameters not read: {e}"),
                            Cause::Link,
                            now,
                        );
                        return Some(MavResult::MAV_RESULT_FAILED);
                    }
                }
            }
        };
        let values = params::changes(&self.params, &target);
        if values.is_empty() {
            return Some(MavResult::MAV_RESULT_ACCEPTED);
        }
        match self.forward(ToControl::SetParams { values, reply }) {
            Ok(()) => None,
            Err(()) => {
                self.counters.busy += 1;
                Some(MavResult::MAV_RESULT_TEMPORARILY_REJECTED)
            }
        }
    }

    fn handle_param_set(&mut self, from: SocketAddr, p: &PARAM_SET_DATA, now: Instant) {
        match params::check_set(&self.params, p) {
            Ok((index, name, value)) => {
                // the control loop applies it and broadcasts the PARAM_VALUE it then holds
                if self.forward(ToControl::SetParam { name, value }).is_err() {
                    self.counters.busy += 1;
                    if let Some(m) = params::param_value(&self.params, index) {
                        self.send_to(from, &m, now);
                    }
                }
            }
            Err(params::SetRefused::Unknown(name)) => {
                self.counters.refused_params += 1;
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("PARAM_SET: unknown parameter {name}"),
                    Cause::UnknownParam,
                    now,
                );
            }
            Err(params::SetRefused::Refused { index, why }) => {
                self.counters.refused_params += 1;
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &why,
                    Cause::RefusedParam,
                    now,
                );
                if let Some(m) = params::param_value(&self.params, index) {
                    self.broadcast_budgeted(&m, now);
                }
            }
        }
    }

    /// When this link's next stream is due, simulated µs (u64::MAX: none is on).
    pub fn next_stream_due(&self) -> u64 {
        self.streams.next_due()
    }

    /// The simulated time of the snapshot this link has, µs.
    pub fn snapshot_time(&self) -> u64 {
        self.snapshot.time_us
    }

    /// The control loop's latest state: what changed is said at once, then the streams due.
    pub fn on_snapshot(&mut self, s: Snapshot, now: Instant) {
        let first = self.snapshot.time_us == 0 && s.time_us > 0;
        let home_changed = s.home != self.snapshot.home;
        let health_changed = s.sensor_timeout != self.snapshot.sensor_timeout;
        let mode_changed =
            s.armed != self.snapshot.armed || s.custom_mode != self.snapshot.custom_mode;
        let landed_changed = s.landed_state != self.snapshot.landed_state;
        let battery_changed = s.battery.warning != self.snapshot.battery.warning;
        let mission_changed = s.mission != self.snapshot.mission;
        self.snapshot = s;
        if mission_changed {
            let m = missions::mission_current(&self.snapshot.mission);
            self.broadcast(&m, now);
        }
        if health_changed {
            // the simulated clock may have stopped: say it now, not when a stream is due
            let status = telemetry::sys_status(&self.snapshot);
            self.broadcast(&status, now);
        }
        if health_changed || mode_changed {
            let hb = telemetry::heartbeat(&self.snapshot);
            self.broadcast(&hb, now);
        }
        if landed_changed {
            let m = telemetry::extended_sys_state(&self.snapshot);
            self.broadcast(&m, now);
        }
        if battery_changed {
            let m = telemetry::battery_status(&self.snapshot);
            self.broadcast(&m, now);
        }
        if home_changed && !first {
            if let Some(h) = telemetry::home_position(&self.snapshot) {
                self.broadcast(&h, now);
            }
        }
        self.stream(now);
    }

    pub fn on_reply(&mut self, m: ToLink, now: Instant) {
        match m {
            ToLink::Ack {
                reply,
                result,
                result_param2,
            } => {
                if reply.link == self.index {
                    // one ACK for the send and one for each retry that came meanwhile
                    let acks = if reply.token == 0 {
                        1
                    } else {
                        self.retries.answered(reply.token, result, now)
                    };
                    for _ in 0..acks {
                        self.ack_with(&reply, result, result_param2, now);
                    }
                }
            }
            ToLink::StatusText { severity, text } => {
                self.status_text(severity, &text, statustext::event(&text), now)
            }
            ToLink::MissionReached { seq } => {
                let m = MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq });
                self.broadcast(&m, now);
            }
            ToLink::ParamValue { index, value } => {
                if let Some(def) = Params::def(index) {
                    let _ = self.params.set(def.name, value);
                    if self.saves_params {
                        self.save_param(index, value, now);
                    }
                }
                if let Some(m) = params::param_value(&self.params, index) {
                    self.broadcast_budgeted(&m, now);
                }
            }
        }
    }

    fn save_param(&mut self, index: usize, value: f32, now: Instant) {
        let Some(persist) = self.persist.clone() else {
            return;
        };
        let Some(def) = Params::def(index) else {
            return;
        };
        let mut p = persist.lock().unwrap_or_else(|e| e.into_inner());
        if p.saved.get_index(index) == Some(value) {
            return;
        }
        let _ = p.saved.set(def.name, value);
        if let Err(e) = p.saved.save(&p.path) {
            let text = format!("Parameters not saved: {e}");
            log::error!("{text} ({})", p.path.display());
            drop(p);
            self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &text, Cause::Link, now);
        }
    }

    /// Sends the streams due at the snapshot's simulated time.
    fn stream(&mut self, now: Instant) {
        let wall = now.saturating_duration_since(self.started).as_secs_f64();
        let (ids, notice) = self.streams.due(self.snapshot.time_us, wall);
        if let Some(text) = notice {
            log::info!("{} link: {text}", self.config.name);
            self.status_text(
                MavSeverity::MAV_SEVERITY_INFO,
                &text,
                statustext::event(&text),
                now,
            );
        }
        for id in ids {
            if let Available::Now(m) = heartbeat::message(id, &self.snapshot, self.config.system_id)
            {
                self.broadcast(&m, now);
            }
        }
    }

    /// When [`tick`](Self::tick) has work next: the next heartbeat, or the mission upload's
    /// retry.
    pub fn next_tick(&self) -> Instant {
        let beat = self
            .last_heartbeat
            .map_or(self.started, |t| t + Duration::from_secs(1));
        let upload = self
            .missions
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .deadline(self.index);
        upload.map_or(beat, |u| u.min(beat))
    }

    /// The wall clock's work: the heartbeat every second (a GCS measures link loss in its own
    /// time), and Kestrel's name with the first one.
    pub fn tick(&mut self, now: Instant) {
        self.mission_tick(now);
        let first = self.last_heartbeat.is_none();
        if self
            .last_heartbeat
            .is_none_or(|t| now.saturating_duration_since(t) >= Duration::from_secs(1))
        {
            // on a 1 s grid (a late tick must not push every later beat back: 1.1 s periods),
            // and back on it from now after a long stall
            self.last_heartbeat = Some(match self.last_heartbeat {
                Some(t) if now.saturating_duration_since(t) < Duration::from_secs(2) => {
                    t + Duration::from_secs(1)
                }
                _ => now,
            });
            let hb = telemetry::heartbeat(&self.snapshot);
            self.broadcast(&hb, now);
        }
        if first {
            let text = identity::startup_text();
            self.status_text(
                MavSeverity::MAV_SEVERITY_INFO,
                &text,
                statustext::event(&text),
                now,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link() -> (GcsLink, std::sync::mpsc::Receiver<ToControl>) {
        let (tx, rx) = std::sync::mpsc::sync_channel(8);
        let config = LinkConfig {
            name: "test",
            bind: "127.0.0.1:0".parse().unwrap(),
            default_peer: Some("127.0.0.1:14550".parse().unwrap()),
            system_id: 1,
            tcp: false,
        };
        (
            GcsLink::new(config, 0, Params::default(), tx, Instant::now()),
            rx,
        )
    }

    fn frame(msg: &MavMessage) -> Vec<u8> {
        encode_v2(
            MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 0,
            },
            msg,
        )
    }

    fn sent(l: &mut GcsLink) -> Vec<MavMessage> {
        l.out
            .drain(..)
            .flat_map(|(_, f)| crate::link::codec::decode_datagram(&f).messages)
            .map(|d| d.message)
            .collect()
    }

    fn command(command: MavCmd, p: [f32; 7]) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            command,
            confirmation: 0,
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
        })
    }

    #[test]
    fn the_link_says_when_its_next_stream_is_due_as_its_streams_schedule_them() {
        let (mut l, _rx) = link();
        let start = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:14550".parse().unwrap();
        let interval = |id: f32, us: f32| {
            frame(&command(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id, us, 0.0, 0.0, 0.0, 0.0, 0.0],
            ))
        };
        assert_eq!(l.next_stream_due(), 0);
        let (mut streamed_at, mut decimated) = (0, false);
        for k in 1..4000u64 {
            let t = k * 4000;
            // real time, then 10x (decimated), then real time again
            let wall_us = match k {
                ..1500 => t,
                1500..3000 => 1500 * 4000 + (k - 1500) * 400,
                _ => 1500 * 4000 + 1500 * 400 + (k - 3000) * 4000,
            };
            let now = start + Duration::from_micros(wall_us);
            match k {
                700 => l.on_bytes(&interval(30.0, 10_000.0), gcs, now),
                900 => l.on_bytes(&interval(32.0, -1.0), gcs, now),
                1100 => l.on_bytes(&interval(32.0, 0.0), gcs, now),
                3500 => l.on_bytes(&interval(31.0, 3_000.0), gcs, now),
                _ => {}
            }
            sent(&mut l);
            let due = l.next_stream_due();
            let s = Snapshot {
                time_us: t,
                ..Snapshot::default()
            };
            // what the streams would send (some not yet available: no GPS, no home)
            let wall = now.saturating_duration_since(l.started).as_secs_f64();
            let mut streams = l.streams.clone();
            let streamed = !streams.due(t, wall).0.is_empty();
            // a lower decimation brings streams forward that were scheduled further apart: they
            // go out at the next snapshot that wakes the link (never later than scheduled)
            let sooner = streams.decimation() < l.streams.decimation();
            l.on_snapshot(s, now);
            assert!(
                streamed == (t >= due) || streamed && sooner,
                "at {t} µs, due {due}, streamed {streamed}"
            );
            streamed_at += streamed as u32;
            decimated |= l.streams.decimation() > 1.5;
        }
        assert!(decimated);
        assert!(streamed_at > 500, "{streamed_at}");
    }

    #[test]
    fn a_field_that_breaks_its_rule_is_denied_and_named_once_a_second() {
        let (mut l, rx) = link();
        let now = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let inf = f32::INFINITY;
        let takeoff = frame(&command(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, inf, f32::NAN, f32::NAN, f32::NAN],
        ));
        for k in 0..100 {
            l.on_bytes(&takeoff, gcs, now + Duration::from_millis(k));
        }
        assert!(rx.try_recv().is_err(), "a refused command reached the loop");
        let out = sent(&mut l);
        let denied = out
            .iter()
            .filter(|m| {
                matches!(m, MavMessage::COMMAND_ACK(a)
                    if a.result == MavResult::MAV_RESULT_DENIED
                        && a.command == MavCmd::MAV_CMD_NAV_TAKEOFF)
            })
            .count();
        assert_eq!(denied, 100);
        let texts: Vec<String> = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap().to_string()),
                _ => None,
            })
            .collect();
        // one text, to each of the two peers (the default one and the sender)
        assert_eq!(texts, ["Takeoff denied: param4 Yaw inf not in ±360"; 2]);
        assert_eq!(l.texts.suppressed, 99);
        // a second on: said again
        l.on_bytes(&takeoff, gcs, now + Duration::from_millis(1100));
        assert_eq!(
            sent(&mut l)
                .iter()
                .filter(|m| matches!(m, MavMessage::STATUSTEXT(_)))
                .count(),
            2
        );
    }

    #[test]
    fn a_retried_command_is_acked_again_but_forwarded_once() {
        let (mut l, rx) = link();
        let now = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let land = frame(&command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]));
        // the resend of a ground station: confirmation counted up
        let mut again = command(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7]);
        if let MavMessage::COMMAND_LONG(c) = &mut again {
            c.confirmation = 1;
        }
        let again = frame(&again);
        l.on_bytes(&land, gcs, now);
        let Ok(ToControl::Command { reply, .. }) = rx.try_recv() else {
            panic!("not forwarded")
        };
        // a retry before the answer: nothing more forwarded, but its own ACK when it comes
        l.on_bytes(&again, gcs, now);
        assert!(rx.try_recv().is_err());
        l.on_reply(
            ToLink::Ack {
                reply,
                result: MavResult::MAV_RESULT_ACCEPTED,
                result_param2: 0,
            },
            now,
        );
        l.on_bytes(&again, gcs, now + Duration::from_millis(500));
        assert!(rx.try_recv().is_err(), "executed twice");
        let acks: Vec<_> = sent(&mut l)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some(a.result),
                _ => None,
            })
            .collect();
        assert_eq!(acks, vec![MavResult::MAV_RESULT_ACCEPTED; 3]);
        // after the window: a new command; and a first transmission (confirmation 0) is new
        // within it too
        l.on_bytes(&again, gcs, now + Duration::from_millis(1700));
        assert!(rx.try_recv().is_ok());
        l.on_bytes(&land, gcs, now + Duration::from_millis(1800));
        assert!(rx.try_recv().is_ok());
        assert_eq!(l.counters.retries, 2);
    }

    #[test]
    fn sim_hold_goes_to_the_control_loop_every_send_and_its_answers_carry_the_time() {
        let (mut l, rx) = link();
        let now = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        let hold = command(
            commands::KES_CMD_SIM_HOLD,
            [2.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        let mut again = hold.clone();
        if let MavMessage::COMMAND_LONG(c) = &mut again {
            c.confirmation = 1;
        }
        l.on_bytes(&frame(&hold), gcs, now);
        l.on_bytes(&frame(&again), gcs, now);
        // both sends reach the loop (it knows whether the hold was reached), the second as a retry
        let got: Vec<_> = rx
            .try_iter()
            .map(|m| match m {
                ToControl::SimHold {
                    request,
                    retry,
                    reply,
                } => (request, retry, reply.token),
                m => panic!("{m:?}"),
            })
            .collect();
        let request = commands::SimHoldRequest::Hold {
            at_us: 2_500_000,
            events: 0,
        };
        assert_eq!(got, vec![(request, false, 0), (request, true, 0)]);
        assert!(sent(&mut l).is_empty(), "the link answered itself");
        let reply = Reply {
            link: 0,
            addr: gcs,
            command: commands::KES_CMD_SIM_HOLD,
            system_id: 255,
            component_id: 190,
            token: 0,
        };
        for (result, result_param2) in [
            (MavResult::MAV_RESULT_IN_PROGRESS, 0),
            (MavResult::MAV_RESULT_ACCEPTED, 2500),
        ] {
            l.on_reply(
                ToLink::Ack {
                    reply,
                    result,
                    result_param2,
                },
                now,
            );
        }
        let acks: Vec<_> = sent(&mut l)
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some((a.result, a.result_param2, a.target_system)),
                _ => None,
            })
            .collect();
        assert_eq!(
            acks,
            vec![
                (MavResult::MAV_RESULT_IN_PROGRESS, 0, 255),
                (MavResult::MAV_RESULT_ACCEPTED, 2500, 255)
            ]
        );
    }

    #[test]
    #[allow(deprecated)]
    fn identity_protocol_version_and_the_empty_plan() {
        let (mut l, _rx) = link();
        let now = Instant::now();
        let gcs: SocketAddr = "127.0.0.1:40000".parse().unwrap();
        for id in [148.0, 300.0, 397.0, 242.0] {
            let mut p = [0.0; 7];
            p[0] = id;
            l.on_bytes(
                &frame(&command(MavCmd::MAV_CMD_REQUEST_MESSAGE, p)),
                gcs,
                now,
            );
        }
        let req = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
        });
        l.on_bytes(&frame(&req), gcs, now);
        let out = sent(&mut l);
        let results: Vec<_> = out
            .iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some(a.result),
                _ => None,
            })
            .collect();
        use MavResult::*;
        assert_eq!(
            results,
            vec![
                MAV_RESULT_ACCEPTED,
                MAV_RESULT_ACCEPTED,
                MAV_RESULT_UNSUPPORTED,
                MAV_RESULT_TEMPORARILY_REJECTED
            ]
        );
        assert!(out.iter().any(
            |m| matches!(m, MavMessage::AUTOPILOT_VERSION(v) if v.flight_sw_version == 0x0110_0000)
        ));
        assert!(out
            .iter()
            .any(|m| matches!(m, MavMessage::PROTOCOL_VERSION(v) if v.max_version == 200)));
        assert!(out
            .iter()
            .any(|m| matches!(m, MavMessage::MISSION_COUNT(c) if c.count == 0
            && c.mission_type == MavMissionType::MAV_MISSION_TYPE_FENCE)));
    }

    #[test]
    fn a_flood_of_spoofed_sources_and_unknown_parameters_stays_bounded() {
        let (mut l, _rx) = link();
        let now = Instant::now();
        let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 1.0,
            target_system: 1,
            target_component: 1,
            param_id: params::param_id("NO_\x1b[31m").into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        let f = frame(&set);
        for port in 0..30_000u16 {
            let from = SocketAddr::from(([10, 0, (port >> 8) as u8, port as u8], 1000 + port));
            l.on_bytes(&f, from, now);
        }
        assert_eq!(l.counters.refused_params, 30_000);
        let out = sent(&mut l);
        // one text, to the peers the table holds, printable
        assert!(out.len() <= MAX_PEERS + 1, "{}", out.len());
        for m in &out {
            let MavMessage::STATUSTEXT(t) = m else {
                panic!("{m:?}")
            };
            assert!(!t.text.contains(&0x1b));
        }
        assert_eq!(l.counters().peers_evicted, 30_000 - MAX_PEERS as u64);
    }

    #[test]
    fn a_burst_of_streams_starves_neither_texts_nor_answers() {
        let (mut l, _rx) = link();
        let now = Instant::now();
        // the simulation racing ahead before the decimation has measured its speed
        for k in 1..2000u64 {
            let s = Snapshot {
                time_us: k * 20_000,
                ..Snapshot::default()
            };
            l.on_snapshot(s, now);
        }
        l.out.clear();
        l.on_reply(
            ToLink::StatusText {
                severity: MavSeverity::MAV_SEVERITY_INFO,
                text: "Ready to arm".into(),
            },
            now,
        );
        let request = command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        l.on_bytes(&frame(&request), "127.0.0.1:14550".parse().unwrap(), now);
        let out = sent(&mut l);
        assert!(out.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(_))));
        assert!(out
            .iter()
            .any(|m| matches!(m, MavMessage::AUTOPILOT_VERSION(_))));
    }

    #[test]
    fn a_flood_of_joystick_samples_cannot_fill_the_control_loop_s_queue() {
        let (tx, rx) = std::sync::mpsc::sync_channel(1000);
        let (mut l, _) = link();
        l.to_control = tx;
        let now = Instant::now();
        let m = MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            x: 100,
            z: 500,
            target: 1,
            ..Default::default()
        });
        for _ in 0..1000 {
            l.on_bytes(&frame(&m), "127.0.0.1:40000".parse().unwrap(), now);
        }
        assert_eq!(rx.try_iter().count(), STREAMED_INPUT_BURST as usize);
        assert_eq!(l.counters.busy, 1000 - STREAMED_INPUT_BURST as u64);
    }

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
