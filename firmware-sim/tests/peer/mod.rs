// Helpers for the tests that drive the plant as PX4 does: a test peer that behaves as PX4's
// simulator module (src/modules/simulation/simulator_mavlink in PX4 v1.16), on a free loopback
// port chosen at random (so that two copies of the suite run side by side); the plant it talks
// to is `testkit`'s, in a thread.
#![allow(dead_code)]

use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use kestrel::link::codec::{decode_datagram, encode_v2, header};
use kestrel::mavlink::dialects::common::*;
use kestrel::mavlink::MavlinkReader;
// the plant in a thread and the ports, shared with kestrel's tests
// each test crate uses a part of these, as of the rest of this module
#[allow(unused_imports)]
pub use testkit::{config, on_free_port, tcp_plant, udp_plant, Plant};

/// How the test peer reaches the plant.
enum Link {
    Udp {
        sock: UdpSocket,
        /// Where the plant is: given, or learnt from what it sent (PX4's UDP mode).
        plant: Option<SocketAddr>,
        queue: std::collections::VecDeque<MavMessage>,
    },
    Tcp {
        stream: TcpStream,
        incoming: Receiver<MavMessage>,
    },
}

/// A stand-in for PX4's simulator module: it speaks first with SET_MESSAGE_INTERVAL for
/// HIL_STATE_QUATERNION, refuses samples stamped 0 or not after the last one (PX4's
/// vehicle_imu rejects them), sends no actuator message until it has seen `boot_us` of
/// simulated time pass (PX4's boot sleeps on simulated time, and its outputs are not
/// published before), and then answers every sample with HIL_ACTUATOR_CONTROLS stamped with
/// the sample's time (PX4's clock is set from it).
pub struct Px4Peer {
    link: Link,
    seq: u8,
    pub boot_us: u64,
    /// Motor outputs once booted (PX4: armed or not by its commander).
    pub controls: [f32; 4],
    pub armed: bool,
    /// When false the peer stops answering (to watch the plant stand still).
    pub answering: bool,
    /// Accepted samples: (time_usec, fields_updated, zacc, wall instant).
    pub samples: Vec<(u64, u32, f32, Instant)>,
    /// Refused samples' stamps.
    pub refused: Vec<u64>,
    /// Stamps of the samples answered.
    pub answered: Vec<u64>,
    /// HIL_STATE_QUATERNION: (time_usec, alt mm).
    pub truth: Vec<(u64, i32)>,
    pub gps: Vec<u64>,
    pub acks: Vec<COMMAND_ACK_DATA>,
    /// When it first spoke (the plant's clock starts then).
    pub first_sent: Option<Instant>,
}

impl Px4Peer {
    fn new(link: Link, boot_us: u64) -> Self {
        Self {
            link,
            seq: 0,
            boot_us,
            controls: [0.0; 4],
            armed: false,
            answering: true,
            samples: Vec::new(),
            refused: Vec::new(),
            answered: Vec::new(),
            truth: Vec::new(),
            gps: Vec::new(),
            acks: Vec::new(),
            first_sent: None,
        }
    }

    /// Over UDP from a random free port, to the plant at `plant`.
    pub fn udp(plant: SocketAddr, boot_us: u64) -> Self {
        let sock = on_free_port(UdpSocket::bind);
        sock.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        Self::new(
            Link::Udp {
                sock,
                plant: Some(plant),
                queue: Default::default(),
            },
            boot_us,
        )
    }

    /// PX4's UDP mode (`simulator_mavlink start -u PORT`): bound to a random free port, it
    /// waits for the simulator's first datagram and answers where that came from. Returns the
    /// peer and the address the plant must send to.
    pub fn udp_listening(boot_us: u64) -> (Self, SocketAddr) {
        let sock = on_free_port(UdpSocket::bind);
        sock.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let addr = sock.local_addr().unwrap();
        let link = Link::Udp {
            sock,
            plant: None,
            queue: Default::default(),
        };
        (Self::new(link, boot_us), addr)
    }

    /// Waits (at most 5 s) for the first datagram in PX4's UDP mode.
    pub fn wait_for_simulator(&mut self) {
        let start = Instant::now();
        while matches!(self.link, Link::Udp { plant: None, .. }) {
            assert!(
                start.elapsed() < Duration::from_secs(5),
                "the plant never spoke"
            );
            let _ = self.poll_for(Duration::from_millis(200));
        }
    }

    /// Over TCP, as a client of the plant's server (PX4's `simulator_mavlink start -c 4560`).
    pub fn tcp(plant: SocketAddr, boot_us: u64) -> Self {
        let stream = TcpStream::connect(plant).unwrap();
        stream.set_nodelay(true).unwrap();
        let reader = stream.try_clone().unwrap();
        let (tx, incoming) = mpsc::channel();
        std::thread::spawn(move || {
            let mut r = MavlinkReader::new(reader);
            while let Ok((_, m)) = r.read_any_message::<MavMessage>() {
                if tx.send(m).is_err() {
                    return;
                }
            }
        });
        Self::new(Link::Tcp { stream, incoming }, boot_us)
    }

    pub fn send(&mut self, msg: &MavMessage) {
        // PX4's MAV_SYS_ID 1, MAV_COMP_ID 1
        let bytes = encode_v2(header(1, 1, self.seq), msg);
        self.seq = self.seq.wrapping_add(1);
        self.first_sent.get_or_insert_with(Instant::now);
        match &mut self.link {
            Link::Udp { sock, plant, .. } => {
                let to = plant.expect("PX4's UDP mode sends only once the simulator spoke");
                sock.send_to(&bytes, to).unwrap();
            }
            Link::Tcp { stream, .. } => {
                use std::io::Write;
                stream.write_all(&bytes).unwrap();
            }
        }
    }

    /// Closes a TCP connection (PX4 stopped).
    pub fn disconnect(&mut self) {
        if let Link::Tcp { stream, .. } = &self.link {
            let _ = stream.shutdown(std::net::Shutdown::Both);
        }
    }

    /// SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION, `interval_us`), as PX4 sends it: targets 0.
    pub fn request_truth(&mut self, interval_us: f32) {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: 0,
            target_component: 0,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            confirmation: 0,
            param1: 115.0,
            param2: interval_us,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
        }));
    }

    /// PX4's simulator heartbeat: autopilot 12, everything else 0 (built explicitly).
    pub fn heartbeat(&mut self) {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_GENERIC,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_UNINIT,
            mavlink_version: 3,
        }));
    }

    fn next_message(&mut self, timeout: Duration) -> Option<MavMessage> {
        match &mut self.link {
            Link::Udp { sock, queue, plant } => {
                let deadline = Instant::now() + timeout;
                let mut buf = [0u8; 2048];
                while queue.is_empty() {
                    if Instant::now() >= deadline {
                        return None;
                    }
                    if let Ok((n, from)) = sock.recv_from(&mut buf) {
                        // PX4 answers whoever sent last (its recvfrom's address)
                        *plant = Some(from);
                        queue.extend(
                            decode_datagram(&buf[..n])
                                .messages
                                .into_iter()
                                .map(|d| d.message),
                        );
                    }
                }
                queue.pop_front()
            }
            Link::Tcp { incoming, .. } => incoming.recv_timeout(timeout).ok(),
        }
    }

    /// Simulated time since the first accepted sample, µs.
    pub fn elapsed_us(&self) -> u64 {
        match (self.samples.first(), self.samples.last()) {
            (Some(a), Some(b)) => b.0 - a.0,
            _ => 0,
        }
    }

    pub fn booted(&self) -> bool {
        !self.samples.is_empty() && self.elapsed_us() >= self.boot_us
    }

    /// Handles one message; returns false after 5 s of wall time without any.
    pub fn poll(&mut self) -> bool {
        self.poll_for(Duration::from_secs(5))
    }

    /// Handles one message; returns false after `timeout` without any.
    pub fn poll_for(&mut self, timeout: Duration) -> bool {
        let Some(msg) = self.next_message(timeout) else {
            return false;
        };
        match msg {
            MavMessage::HIL_SENSOR(s) => {
                let last = self.samples.last().map(|x| x.0);
                if s.time_usec == 0 || last.is_some_and(|l| s.time_usec <= l) {
                    self.refused.push(s.time_usec);
                    return true;
                }
                self.samples
                    .push((s.time_usec, s.fields_updated.bits(), s.zacc, Instant::now()));
                if self.booted() && self.answering {
                    let mut c = [0.0f32; 16];
                    c[..4].copy_from_slice(&self.controls);
                    let m = MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                        time_usec: s.time_usec,
                        flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
                        controls: c,
                        mode: if self.armed {
                            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                        } else {
                            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                        },
                    });
                    self.send(&m);
                    self.answered.push(s.time_usec);
                }
            }
            MavMessage::HIL_STATE_QUATERNION(q) => self.truth.push((q.time_usec, q.alt)),
            MavMessage::HIL_GPS(g) => self.gps.push(g.time_usec),
            MavMessage::COMMAND_ACK(a) => self.acks.push(a),
            _ => {}
        }
        true
    }

    /// Polls until `done` holds; panics after 5 s without a message or `wall_s` in all.
    pub fn run_until(&mut self, wall_s: f64, mut done: impl FnMut(&Px4Peer) -> bool) {
        let start = Instant::now();
        while !done(self) {
            assert!(self.poll(), "the plant went silent");
            assert!(
                start.elapsed().as_secs_f64() < wall_s,
                "not done within {wall_s} s of wall time"
            );
        }
    }
}
