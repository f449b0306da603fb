//! A ground-station link (QGroundControl's 14550, MAVSDK's 14540): heartbeat, telemetry streams,
//! commands with a COMMAND_ACK each, the parameter protocol. Runs on its own thread and meets the
//! control loop only through channels that cannot delay it: requests go in a bounded queue
//! (full: TEMPORARILY_REJECTED), replies come back on a lossless one, telemetry as the latest
//! snapshot, which a slow link skips instead of queueing.
//!
//! Everything received is untrusted: a refused input gets its answer (ACK, PARAM_VALUE with the
//! old value, STATUSTEXT) and a counter, never a panic.

use std::net::{SocketAddr, UdpSocket};
use std::sync::mpsc::SyncSender;
use std::time::{Duration, Instant};

use tokio::sync::{mpsc::UnboundedReceiver, watch};

use mavlink::dialects::common::*;
use mavlink::MavHeader;

use super::codec::{command_ack_for_id, decode_datagram, encode_v2};
use super::streams::Streams;
use super::telemetry::{self, Snapshot};
use crate::commander::{px4_mode, Request};
use crate::params::{ParamType, Params};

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
    /// Streamed, no reply: a full queue drops it (the next one follows within 20-500 ms).
    Offboard(crate::commander::OffboardSetpoint),
    Manual(crate::commander::ManualInput),
    /// A ground station's HEARTBEAT reached link `link` (the data-link-loss failsafe's clock).
    GcsHeartbeat {
        link: usize,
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
}

/// Replies from the control loop to the links: every one is delivered (telemetry travels apart,
/// as the latest snapshot).
#[derive(Clone, Debug)]
pub enum ToLink {
    Ack {
        reply: Reply,
        result: MavResult,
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
}

impl std::fmt::Display for LinkCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} datagrams; refused: garbage {}, bad frames {}, not for us {}, unsupported commands {}, parameters {}, busy {}, unhandled {}",
            self.received, self.garbage, self.bad_frames, self.not_for_us, self.unsupported_commands, self.refused_params, self.busy, self.unhandled)
    }
}

/// Peers a link answers at once; a newcomer beyond this replaces the longest silent one.
const MAX_PEERS: usize = 16;
/// How long a link sleeps in its socket at most between looks at the control loop's output:
/// telemetry is the latest snapshot, so a look every 20 ms skips nothing that matters...
const POLL: Duration = Duration::from_millis(20);
/// ...but while a reply is awaited (a request went to the control loop), it looks every
/// millisecond, for at most this long, so an ACK goes out at once.
const REPLY_POLL: Duration = Duration::from_millis(1);
const REPLY_WAIT: Duration = Duration::from_millis(200);
/// The link socket's receive buffer, bytes: a client's burst (a parameter upload, a flood)
/// must wait for a link thread that a loaded machine starves, not be dropped by the kernel
/// (Linux caps it at net.core.rmem_max).
const RECEIVE_BUFFER: usize = 2 << 20;

/// SO_RCVBUF; a refusal leaves the system's default, which still works, only drops sooner.
fn set_receive_buffer(socket: &UdpSocket, bytes: usize) {
    use std::os::fd::AsRawFd;
    let value = bytes as libc::c_int;
    // SAFETY: a valid socket and a c_int option of the size given
    let _ = unsafe {
        libc::setsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&value as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
}

/// An unknown parameter's name is said in a STATUSTEXT at most this often (the rest counted).
const UNKNOWN_PARAM_TEXT_EVERY: Duration = Duration::from_secs(1);

fn stream_message(id: u32, s: &Snapshot) -> Option<MavMessage> {
    match id {
        30 => Some(telemetry::attitude(s)),
        31 => Some(telemetry::attitude_quaternion(s)),
        32 => s.origin.map(|_| telemetry::local_position(s)),
        33 => telemetry::global_position(s),
        24 => telemetry::gps_raw(s),
        1 => Some(telemetry::sys_status(s)),
        245 => Some(telemetry::extended_sys_state(s)),
        242 => telemetry::home_position(s),
        74 => Some(telemetry::vfr_hud(s)),
        2 => Some(telemetry::system_time(s)),
        0 => Some(telemetry::heartbeat(s)),
        148 => Some(telemetry::autopilot_version(0)),
        _ => None,
    }
}

/// The link's configuration.
#[derive(Clone, Debug)]
pub struct LinkConfig {
    pub name: &'static str,
    pub bind: SocketAddr,
    /// Where the stream goes before anyone talks (QGC 14550, MAVSDK 14540).
    pub default_peer: SocketAddr,
    pub system_id: u8,
}

/// PX4 sends INT32 parameters bytewise in the float field.
pub fn encode_param(kind: ParamType, value: f32) -> f32 {
    match kind {
        ParamType::Float => value,
        ParamType::Int => f32::from_bits(value as i32 as u32),
    }
}

/// Reads a PARAM_SET value: floats as they are; integers bytewise (PX4, QGC, MAVSDK) or, when the
/// float is itself a whole number, as a cast (pymavlink scripts).
pub fn decode_param(kind: ParamType, raw: f32) -> f32 {
    match kind {
        ParamType::Float => raw,
        ParamType::Int => {
            if raw.is_finite() && raw.fract() == 0.0 && raw.abs() < 16_777_216.0 && raw != 0.0 {
                raw
            } else {
                raw.to_bits() as i32 as f32
            }
        }
    }
}

fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    for (d, s) in id.iter_mut().zip(name.bytes()) {
        *d = s;
    }
    id
}

fn param_name(id: &[u8; 16]) -> String {
    let end = id.iter().position(|&b| b == 0).unwrap_or(16);
    String::from_utf8_lossy(&id[..end]).into_owned()
}

/// A NaN-free, finite parameter of a command, or None.
fn finite(x: f32) -> Option<f64> {
    x.is_finite().then_some(x as f64)
}

/// What a command asks, or the MAV_RESULT refusing it at once.
pub fn parse_command(command: MavCmd, params: [f32; 7]) -> Result<Request, MavResult> {
    use MavCmd::*;
    match command {
        MAV_CMD_COMPONENT_ARM_DISARM => {
            let force = params[1] == 21196.0;
            if params[0] == 1.0 {
                Ok(Request::Arm { force })
            } else if params[0] == 0.0 {
                Ok(Request::Disarm { force })
            } else {
                Err(MavResult::MAV_RESULT_DENIED)
            }
        }
        MAV_CMD_NAV_TAKEOFF => match params[6] {
            a if a.is_nan() => Ok(Request::Takeoff { altitude: None }),
            a if a.is_finite() && (-500.0..=10_000.0).contains(&a) => Ok(Request::Takeoff {
                altitude: Some(a as f64),
            }),
            _ => Err(MavResult::MAV_RESULT_DENIED),
        },
        MAV_CMD_NAV_LAND => Ok(Request::Land),
        MAV_CMD_DO_SET_MODE => {
            let (main, sub) = (finite(params[1]), finite(params[2]).unwrap_or(0.0));
            match main {
                Some(m) => {
                    mode_request(m as u32, sub as u32).ok_or(MavResult::MAV_RESULT_UNSUPPORTED)
                }
                None => Err(MavResult::MAV_RESULT_DENIED),
            }
        }
        _ => Err(MavResult::MAV_RESULT_UNSUPPORTED),
    }
}

/// The request for a PX4 (main, sub) mode this commander has.
pub fn mode_request(main: u32, sub: u32) -> Option<Request> {
    use px4_mode::*;
    match (main, sub) {
        (MAIN_AUTO, SUB_LOITER) => Some(Request::Hold),
        (MAIN_AUTO, SUB_LAND) => Some(Request::Land),
        (MAIN_AUTO, SUB_TAKEOFF) => Some(Request::Takeoff { altitude: None }),
        _ => None,
    }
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
    index: usize,
    socket: UdpSocket,
    peers: Vec<(SocketAddr, Instant)>,
    params: Params,
    to_control: SyncSender<ToControl>,
    replies: UnboundedReceiver<ToLink>,
    telemetry: watch::Receiver<Snapshot>,
    snapshot: Snapshot,
    streams: Streams,
    started: Instant,
    /// A request went to the control loop: poll fast until its reply (or this time).
    reply_due: Option<Instant>,
    poll: Duration,
    last_unknown_param_text: Option<Instant>,
    last_heartbeat: Option<Instant>,
    sequence: u8,
    pub counters: LinkCounters,
    buf: Vec<u8>,
    /// Where accepted parameter changes are saved (the first link only).
    pub persist: Option<Persist>,
    text_id: u16,
}

impl GcsLink {
    pub fn new(
        config: LinkConfig,
        index: usize,
        params: Params,
        to_control: SyncSender<ToControl>,
        replies: UnboundedReceiver<ToLink>,
        telemetry: watch::Receiver<Snapshot>,
    ) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(config.bind)?;
        socket.set_read_timeout(Some(POLL))?;
        set_receive_buffer(&socket, RECEIVE_BUFFER);
        Ok(Self {
            config,
            index,
            socket,
            peers: Vec::new(),
            params,
            to_control,
            replies,
            telemetry,
            snapshot: Snapshot::default(),
            streams: Streams::default(),
            started: Instant::now(),
            reply_due: None,
            poll: POLL,
            last_unknown_param_text: None,
            last_heartbeat: None,
            sequence: 0,
            counters: LinkCounters::default(),
            buf: vec![0; 65536],
            persist: None,
            text_id: 0,
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.socket.local_addr().expect("bound")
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

    fn send_to(&mut self, addr: SocketAddr, msg: &MavMessage) {
        let header = self.next_header();
        let _ = self.socket.send_to(&encode_v2(header, msg), addr);
    }

    /// Hands a request to the control loop (a full queue: Err, to be refused at once) and
    /// looks for its reply often until it comes.
    fn forward(&mut self, request: ToControl) -> Result<(), ()> {
        self.to_control.try_send(request).map_err(|_| ())?;
        self.reply_due = Some(Instant::now() + REPLY_WAIT);
        Ok(())
    }

    /// Remembers who talked; the table is bounded (a flood of spoofed sources evicts only the
    /// longest silent peers, never grows the table).
    fn saw_peer(&mut self, from: SocketAddr) {
        let now = Instant::now();
        if let Some(p) = self.peers.iter_mut().find(|(a, _)| *a == from) {
            p.1 = now;
        } else if self.peers.len() < MAX_PEERS {
            self.peers.push((from, now));
        } else if let Some(oldest) = self.peers.iter_mut().min_by_key(|(_, t)| *t) {
            *oldest = (from, now);
        }
    }

    /// To the default peer and everyone who talked in the last 10 s.
    fn broadcast(&mut self, msg: &MavMessage) {
        let now = Instant::now();
        self.peers
            .retain(|(_, t)| now.duration_since(*t) < Duration::from_secs(10));
        let mut targets: Vec<SocketAddr> = self.peers.iter().map(|(a, _)| *a).collect();
        if !targets.contains(&self.config.default_peer) {
            targets.push(self.config.default_peer);
        }
        for t in targets {
            self.send_to(t, msg);
        }
    }

    /// STATUSTEXT; a text longer than one message's 50 bytes goes out in chunks sharing an id,
    /// as MAVLink 2 defines (clients that ignore chunks still see its first 50 bytes).
    fn status_text(&mut self, severity: MavSeverity, text: &str) {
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
        let id = if chunks.len() > 1 {
            self.text_id = self.text_id.wrapping_add(1).max(1);
            self.text_id
        } else {
            0
        };
        for (seq, chunk) in chunks.iter().enumerate() {
            let mut field = [0u8; 50];
            field[..chunk.len()].copy_from_slice(chunk);
            let msg = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: field.into(),
                id,
                chunk_seq: seq as u8,
            });
            self.broadcast(&msg);
        }
    }

    fn param_value(&self, index: usize) -> Option<MavMessage> {
        let def = Params::def(index)?;
        let value = self.params.get_index(index)?;
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: encode_param(def.kind, value),
            param_count: Params::count() as u16,
            param_index: index as u16,
            param_id: param_id(def.name).into(),
            param_type: match def.kind {
                ParamType::Float => MavParamType::MAV_PARAM_TYPE_REAL32,
                ParamType::Int => MavParamType::MAV_PARAM_TYPE_INT32,
            },
        }))
    }

    fn ack(&mut self, addr: SocketAddr, command: MavCmd, result: MavResult, sys: u8, comp: u8) {
        let msg = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: sys,
            target_component: comp,
        });
        self.send_to(addr, &msg);
    }

    fn for_us(&self, system: u8, component: u8) -> bool {
        (system == 0 || system == self.config.system_id) && (component == 0 || component == 1)
    }

    // REQUEST_AUTOPILOT_CAPABILITIES is superseded, but older clients still send it
    #[allow(deprecated)]
    fn handle_command(
        &mut self,
        from: SocketAddr,
        h: &MavHeader,
        command: MavCmd,
        params: [f32; 7],
    ) {
        let (sys, comp) = (h.system_id as u8, h.component_id);
        log::debug!(
            "{} link: {command:?} {params:?} from {from} ({sys}/{comp})",
            self.config.name
        );
        match command {
            MavCmd::MAV_CMD_REQUEST_MESSAGE | MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                let id = if command == MavCmd::MAV_CMD_REQUEST_MESSAGE {
                    params[0]
                } else {
                    148.0
                };
                let msg = finite(id).and_then(|id| stream_message(id as u32, &self.snapshot));
                match msg {
                    Some(m) => {
                        let m = match m {
                            MavMessage::AUTOPILOT_VERSION(_) => {
                                telemetry::autopilot_version(self.config.system_id)
                            }
                            m => m,
                        };
                        self.ack(from, command, MavResult::MAV_RESULT_ACCEPTED, sys, comp);
                        self.send_to(from, &m);
                    }
                    None => {
                        self.counters.unsupported_commands += 1;
                        self.ack(from, command, MavResult::MAV_RESULT_UNSUPPORTED, sys, comp);
                    }
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let (id, interval) = (finite(params[0]), finite(params[1]));
                let result = match (id, interval) {
                    (Some(id), Some(iv))
                        if stream_message(id as u32, &self.snapshot).is_some()
                            || self.streams.interval(id as u32).is_some() =>
                    {
                        self.streams.set_interval(id as u32, iv);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    (Some(_), Some(_)) => MavResult::MAV_RESULT_UNSUPPORTED,
                    _ => MavResult::MAV_RESULT_DENIED,
                };
                self.ack(from, command, result, sys, comp);
            }
            _ => match parse_command(command, params) {
                Ok(request) => {
                    let reply = Reply {
                        link: self.index,
                        addr: from,
                        command,
                        system_id: sys,
                        component_id: comp,
                    };
                    match self.forward(ToControl::Command { request, reply }) {
                        Ok(()) => {}
                        Err(()) => {
                            self.counters.busy += 1;
                            self.ack(
                                from,
                                command,
                                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                                sys,
                                comp,
                            );
                        }
                    }
                }
                Err(result) => {
                    if result == MavResult::MAV_RESULT_UNSUPPORTED {
                        self.counters.unsupported_commands += 1;
                    }
                    self.ack(from, command, result, sys, comp);
                }
            },
        }
    }

    fn handle_param_set(&mut self, from: SocketAddr, p: &PARAM_SET_DATA) {
        let name = param_name(&p.param_id);
        let Some(index) = Params::index_of(&name) else {
            self.counters.refused_params += 1;
            // said at most once a second (a flood of them must not flood the ground stations),
            // the name printable only
            let now = Instant::now();
            if self
                .last_unknown_param_text
                .is_none_or(|t| now.duration_since(t) >= UNKNOWN_PARAM_TEXT_EVERY)
            {
                self.last_unknown_param_text = Some(now);
                let printable: String = name
                    .chars()
                    .map(|c| if c.is_ascii_graphic() { c } else { '?' })
                    .collect();
                self.status_text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("PARAM_SET: unknown parameter {printable}"),
                );
            }
            return;
        };
        let def = Params::def(index).expect("index from the table");
        let type_ok = matches!(
            (def.kind, p.param_type),
            (ParamType::Float, MavParamType::MAV_PARAM_TYPE_REAL32)
                | (ParamType::Int, MavParamType::MAV_PARAM_TYPE_INT32)
        );
        let value = decode_param(def.kind, p.param_value);
        let result = if type_ok {
            let mut trial = self.params.clone();
            trial.set(&name, value).map(|_| ())
        } else {
            Err(crate::params::ParamError::Rejected(format!(
                "{name}: wrong type {:?}",
                p.param_type
            )))
        };
        match result {
            Ok(()) => {
                // the control loop applies it and broadcasts the PARAM_VALUE it then holds
                if self.forward(ToControl::SetParam { name, value }).is_err() {
                    self.counters.busy += 1;
                    if let Some(m) = self.param_value(index) {
                        self.send_to(from, &m);
                    }
                }
            }
            Err(e) => {
                self.counters.refused_params += 1;
                self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &format!("{e}"));
                if let Some(m) = self.param_value(index) {
                    self.broadcast(&m);
                }
            }
        }
    }

    // the legacy SET_MODE is deprecated, yet QGroundControl changes PX4 modes with it
    #[allow(deprecated)]
    fn handle(&mut self, from: SocketAddr, header: MavHeader, msg: MavMessage) {
        match msg {
            MavMessage::HEARTBEAT(_) => {}
            MavMessage::COMMAND_LONG(c) => {
                if !self.for_us(c.target_system, c.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                self.handle_command(from, &header, c.command, params);
            }
            MavMessage::COMMAND_INT(c) => {
                if !self.for_us(c.target_system, c.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                self.handle_command(from, &header, c.command, params);
            }
            MavMessage::SET_MODE(m) => {
                if m.target_system != self.config.system_id {
                    self.counters.not_for_us += 1;
                    return;
                }
                let main = (m.custom_mode >> 16) & 0xff;
                let sub = (m.custom_mode >> 24) & 0xff;
                match mode_request(main, sub) {
                    Some(request) => {
                        // legacy SET_MODE has no ACK: the heartbeat shows the result
                        let reply = Reply {
                            link: usize::MAX,
                            addr: from,
                            command: MavCmd::MAV_CMD_DO_SET_MODE,
                            system_id: 0,
                            component_id: 0,
                        };
                        if self.forward(ToControl::Command { request, reply }).is_err() {
                            self.counters.busy += 1;
                        }
                    }
                    None => {
                        self.counters.unsupported_commands += 1;
                        self.status_text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("Mode {main}.{sub} is not supported"),
                        );
                    }
                }
            }
            MavMessage::PARAM_REQUEST_LIST(p) => {
                if !self.for_us(p.target_system, p.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                for i in 0..Params::count() {
                    if let Some(m) = self.param_value(i) {
                        self.send_to(from, &m);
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
                    Params::index_of(&param_name(&p.param_id))
                };
                match index.and_then(|i| self.param_value(i)) {
                    Some(m) => self.send_to(from, &m),
                    None => self.counters.refused_params += 1,
                }
            }
            MavMessage::PARAM_SET(p) => {
                if !self.for_us(p.target_system, p.target_component) {
                    self.counters.not_for_us += 1;
                    return;
                }
                self.handle_param_set(from, &p);
            }
            _ => self.counters.unhandled += 1,
        }
    }

    /// The control loop's latest state: what changed is said at once, then the streams due.
    fn on_snapshot(&mut self, s: Snapshot) {
        let first = self.snapshot.time_us == 0 && s.time_us > 0;
        let home_changed = s.home != self.snapshot.home;
        let health_changed = s.sensor_timeout != self.snapshot.sensor_timeout;
        let mode_changed =
            s.armed != self.snapshot.armed || s.custom_mode != self.snapshot.custom_mode;
        self.snapshot = s;
        if health_changed {
            // the simulated clock may have stopped: say it now, not when a stream is due
            let status = telemetry::sys_status(&self.snapshot);
            self.broadcast(&status);
        }
        if health_changed || mode_changed {
            let hb = telemetry::heartbeat(&self.snapshot);
            self.broadcast(&hb);
        }
        if home_changed && !first {
            if let Some(h) = telemetry::home_position(&self.snapshot) {
                self.broadcast(&h);
            }
        }
        self.stream();
    }

    fn on_reply(&mut self, m: ToLink) {
        match m {
            ToLink::Ack { reply, result } => {
                if reply.link == self.index {
                    self.ack(
                        reply.addr,
                        reply.command,
                        result,
                        reply.system_id,
                        reply.component_id,
                    );
                }
            }
            ToLink::StatusText { severity, text } => self.status_text(severity, &text),
            ToLink::ParamValue { index, value } => {
                if let Some(def) = Params::def(index) {
                    let _ = self.params.set(def.name, value);
                    if let Some(p) = &mut self.persist {
                        if p.saved.get_index(index) != Some(value) {
                            let _ = p.saved.set(def.name, value);
                            if let Err(e) = p.saved.save(&p.path) {
                                let text = format!("Parameters not saved: {e}");
                                log::error!("{text} ({})", p.path.display());
                                self.status_text(MavSeverity::MAV_SEVERITY_WARNING, &text);
                            }
                        }
                    }
                }
                if let Some(m) = self.param_value(index) {
                    self.broadcast(&m);
                }
            }
        }
    }

    /// Sends the streams due at the snapshot's simulated time.
    fn stream(&mut self) {
        let wall = self.started.elapsed().as_secs_f64();
        let (ids, notice) = self.streams.due(self.snapshot.time_us, wall);
        if let Some(text) = notice {
            log::info!("{} link: {text}", self.config.name);
            self.status_text(MavSeverity::MAV_SEVERITY_INFO, &text);
        }
        for id in ids {
            if let Some(m) = stream_message(id, &self.snapshot) {
                self.broadcast(&m);
            }
        }
    }

    /// Serves until `stop` is set.
    pub fn run(&mut self, stop: &std::sync::atomic::AtomicBool) {
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            // heartbeat on the wall clock: a GCS measures link loss in its own time
            if self
                .last_heartbeat
                .is_none_or(|t| t.elapsed() >= Duration::from_secs(1))
            {
                self.last_heartbeat = Some(Instant::now());
                let hb = telemetry::heartbeat(&self.snapshot);
                self.broadcast(&hb);
            }
            // replies first: an ACK never waits behind telemetry
            while let Ok(m) = self.replies.try_recv() {
                self.reply_due = None;
                self.on_reply(m);
            }
            let poll = match self.reply_due {
                Some(t) if Instant::now() < t => REPLY_POLL,
                _ => POLL,
            };
            if poll != self.poll && self.socket.set_read_timeout(Some(poll)).is_ok() {
                self.poll = poll;
            }
            if self.telemetry.has_changed().unwrap_or(false) {
                let s = self.telemetry.borrow_and_update().clone();
                self.on_snapshot(s);
            }
            if let Ok((n, from)) = self.socket.recv_from(&mut self.buf) {
                let d = decode_datagram(&self.buf[..n]);
                self.counters.received += 1;
                if d.garbage {
                    self.counters.garbage += 1;
                }
                self.counters.bad_frames += d.bad_frames as u64;
                if !d.messages.is_empty() || !d.unknown_commands.is_empty() {
                    self.saw_peer(from);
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
                    let _ = self.socket.send_to(&ack, from);
                }
                // MAVLink 1 and 2 are both accepted here (pymavlink defaults to 1)
                for m in d.messages {
                    self.handle(from, m.header, m.message);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_are_checked_before_they_reach_the_commander() {
        let nan = f32::NAN;
        assert_eq!(
            parse_command(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            Ok(Request::Arm { force: false })
        );
        assert_eq!(
            parse_command(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 21196.0, nan, nan, nan, nan, nan]
            ),
            Ok(Request::Arm { force: true })
        );
        assert_eq!(
            parse_command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [nan; 7]),
            Err(MavResult::MAV_RESULT_DENIED)
        );
        assert_eq!(
            parse_command(MavCmd::MAV_CMD_NAV_TAKEOFF, [nan; 7]),
            Ok(Request::Takeoff { altitude: None })
        );
        assert_eq!(
            parse_command(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, f32::INFINITY]
            ),
            Err(MavResult::MAV_RESULT_DENIED)
        );
        assert_eq!(
            parse_command(
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0]
            ),
            Ok(Request::Hold)
        );
        assert_eq!(
            parse_command(
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, 7.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            Err(MavResult::MAV_RESULT_UNSUPPORTED)
        );
        assert_eq!(
            parse_command(MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, [0.0; 7]),
            Err(MavResult::MAV_RESULT_UNSUPPORTED)
        );
    }

    #[test]
    fn int_params_travel_bytewise_and_casts_are_understood() {
        assert_eq!(encode_param(ParamType::Int, 1.0).to_bits(), 1);
        assert_eq!(decode_param(ParamType::Int, f32::from_bits(1)), 1.0);
        assert_eq!(decode_param(ParamType::Int, 1.0), 1.0);
        assert_eq!(decode_param(ParamType::Int, 0.0), 0.0);
        assert_eq!(decode_param(ParamType::Float, 2.5), 2.5);
    }
}
