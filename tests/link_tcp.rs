//! The ground-station links over real sockets: `kestrel sitl --speed max` serves TCP clients on
//! their own connections beside the UDP ground station, answers identity and the (empty) plan,
//! answers a retried command twice but runs it once, and writes a telemetry log that parses;
//! clients that connect and never read cannot lock a ground station out of its slots.

mod common;

use std::io::{Read, Write};
use std::net::{TcpStream, UdpSocket};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{bin, free_port, Proc, TempDir};
use kestrel::link::codec::{decode_datagram, encode_v2, StreamFramer};
use kestrel::link::gcs::tlog;
use mavlink::dialects::common::*;
use mavlink::MavHeader;

/// A TCP ground station: frames out, messages in, every wait bounded in wall time (what it
/// waits for is wall-paced: heartbeats and answers).
struct TcpGcs {
    stream: TcpStream,
    framer: StreamFramer,
    /// Decoded, not yet looked at (one read may bring several messages).
    pending: std::collections::VecDeque<(MavHeader, MavMessage)>,
    sequence: u8,
}

impl TcpGcs {
    fn connect(port: u16, logs: &[&Proc]) -> Self {
        let start = Instant::now();
        loop {
            if let Ok(stream) = TcpStream::connect(("127.0.0.1", port)) {
                stream
                    .set_read_timeout(Some(Duration::from_millis(100)))
                    .unwrap();
                return Self {
                    stream,
                    framer: StreamFramer::default(),
                    pending: Default::default(),
                    sequence: 0,
                };
            }
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "no TCP server on {port} within 30 s\n{}",
                logs.iter().map(|p| p.tail()).collect::<Vec<_>>().join("\n")
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn send(&mut self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.stream.write_all(&encode_v2(header, msg)).unwrap();
    }

    /// The first message `pick` takes within `wall_s`.
    fn wait<T>(
        &mut self,
        what: &str,
        wall_s: u64,
        logs: &[&Proc],
        mut pick: impl FnMut(&MavHeader, &MavMessage) -> Option<T>,
    ) -> T {
        let start = Instant::now();
        let mut buf = [0u8; 4096];
        while start.elapsed() < Duration::from_secs(wall_s) {
            while let Some((h, m)) = self.pending.pop_front() {
                if let Some(t) = pick(&h, &m) {
                    return t;
                }
            }
            let n = match self.stream.read(&mut buf) {
                Ok(0) => panic!("the TCP server closed the connection waiting for {what}"),
                Ok(n) => n,
                Err(_) => continue,
            };
            let frames = self.framer.push(&buf[..n]);
            for d in decode_datagram(&frames).messages {
                self.pending.push_back((d.header, d.message));
            }
        }
        panic!(
            "no {what} within {wall_s} s over TCP\n{}",
            logs.iter().map(|p| p.tail()).collect::<Vec<_>>().join("\n")
        )
    }

    fn command(&mut self, command: MavCmd, p: [f32; 7], confirmation: u8) {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            command,
            confirmation,
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
        }));
    }

    fn ack(&mut self, command: MavCmd, logs: &[&Proc]) -> MavResult {
        self.wait(
            &format!("COMMAND_ACK for {command:?}"),
            10,
            logs,
            |_, m| match m {
                MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                _ => None,
            },
        )
    }
}

#[test]
fn tcp_clients_identity_plan_retries_and_the_tlog() {
    let dir = TempDir::new("link-tcp");
    let logs = dir.join("logs");
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let tcp_port = free_port();
    let mut cmd = Command::new(bin("kestrel"));
    cmd.args(["sitl", "--speed", "max", "--truth-addr", "none"])
        .args(["--hil", &format!("127.0.0.1:{}", free_port())])
        .args(["--gcs", &gcs.local_addr().unwrap().to_string()])
        .args(["--gcs-bind", "127.0.0.1:0"])
        .args(["--api", &format!("127.0.0.1:{}", free_port())])
        .args(["--api-bind", "127.0.0.1:0"])
        .args(["--tcp-gcs", &format!("127.0.0.1:{tcp_port}")])
        .arg("--log-dir")
        .arg(&logs);
    let mut sitl = Proc::start(&mut cmd, dir.join("sitl.log"));

    // two TCP clients, each on its own connection, both hear the autopilot
    let mut a = TcpGcs::connect(tcp_port, &[&sitl]);
    let mut b = TcpGcs::connect(tcp_port, &[&sitl]);
    for c in [&mut a, &mut b] {
        let hb = c.wait("HEARTBEAT", 10, &[&sitl], |h, m| match m {
            MavMessage::HEARTBEAT(hb) if h.system_id == 1 && h.component_id == 1 => {
                Some(hb.clone())
            }
            _ => None,
        });
        assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
    }
    // and so does the UDP ground station
    let start = Instant::now();
    let mut buf = [0u8; 2048];
    let mut udp_heartbeat = false;
    while !udp_heartbeat && start.elapsed() < Duration::from_secs(10) {
        if let Ok((n, _)) = gcs.recv_from(&mut buf) {
            udp_heartbeat = decode_datagram(&buf[..n])
                .messages
                .iter()
                .any(|d| matches!(d.message, MavMessage::HEARTBEAT(_)));
        }
    }
    assert!(udp_heartbeat, "no HEARTBEAT on UDP\n{}", sitl.tail());

    // QGC's connect: AUTOPILOT_VERSION, PROTOCOL_VERSION
    a.command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        0,
    );
    assert_eq!(
        a.ack(MavCmd::MAV_CMD_REQUEST_MESSAGE, &[&sitl]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let v = a.wait("AUTOPILOT_VERSION", 10, &[&sitl], |_, m| match m {
        MavMessage::AUTOPILOT_VERSION(v) => Some(v.clone()),
        _ => None,
    });
    assert_eq!(v.flight_sw_version, 0x0110_0000, "PX4 1.16.0, type DEV");
    assert!(v
        .capabilities
        .contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2));
    a.command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [300.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        0,
    );
    assert_eq!(
        a.ack(MavCmd::MAV_CMD_REQUEST_MESSAGE, &[&sitl]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    #[allow(deprecated)]
    let max = a.wait("PROTOCOL_VERSION", 10, &[&sitl], |_, m| match m {
        MavMessage::PROTOCOL_VERSION(p) => Some(p.max_version),
        _ => None,
    });
    assert_eq!(max, 200);

    // the plan sync: every list is empty
    for t in [
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        MavMissionType::MAV_MISSION_TYPE_FENCE,
        MavMissionType::MAV_MISSION_TYPE_RALLY,
    ] {
        a.send(&MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 0,
                mission_type: t,
            },
        ));
        let count = a.wait("MISSION_COUNT", 10, &[&sitl], |_, m| match m {
            MavMessage::MISSION_COUNT(c) if c.mission_type == t => Some(c.count),
            _ => None,
        });
        assert_eq!(count, 0);
    }

    // a command resent as ground stations resend it (confirmation counted up): two ACKs, one
    // execution (a disarm while disarmed: accepted)
    let disarm = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    b.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, disarm, 0);
    assert_eq!(
        b.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, &[&sitl]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    b.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, disarm, 1);
    assert_eq!(
        b.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, &[&sitl]),
        MavResult::MAV_RESULT_ACCEPTED
    );

    // stop it as Ctrl-C does: the summary says what the links did
    let tcp_line = stop_and_tcp_summary(&mut sitl);
    assert!(tcp_line.contains("retries answered 1;"), "{tcp_line}");
    assert!(tcp_line.contains("TCP connections 2"), "{tcp_line}");

    // the telemetry log: timestamped MAVLink 2 frames, both ways
    let files: Vec<_> = std::fs::read_dir(&logs)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "tlog"))
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let bytes = std::fs::read(&files[0]).unwrap();
    let records = tlog::records(&bytes).unwrap_or_else(|e| panic!("{e}"));
    assert!(records.len() > 20, "{} records", records.len());
    assert!(records.iter().all(|(_, f)| f[0] == 0xFD), "MAVLink 2 only");
    let now = tlog::now_us();
    assert!(records
        .iter()
        .all(|(t, _)| *t <= now && now - *t < 3_600_000_000));
    let senders: std::collections::BTreeSet<u8> = records.iter().map(|(_, f)| f[5]).collect();
    assert!(
        senders.contains(&1) && senders.contains(&255),
        "{senders:?}"
    );
}

/// `kestrel sitl` with `flags` on free ports, its TCP server on the port returned, no truth
/// stream, its logs in a folder of its own.
fn sitl_on_free_ports(name: &str, flags: &[&str]) -> (TempDir, u16, Proc) {
    let dir = TempDir::new(name);
    let tcp_port = free_port();
    let mut cmd = Command::new(bin("kestrel"));
    cmd.arg("sitl")
        .args(flags)
        .args(["--truth-addr", "none"])
        .args(["--hil", &format!("127.0.0.1:{}", free_port())])
        .args(["--gcs", &format!("127.0.0.1:{}", free_port())])
        .args(["--gcs-bind", "127.0.0.1:0"])
        .args(["--api", &format!("127.0.0.1:{}", free_port())])
        .args(["--api-bind", "127.0.0.1:0"])
        .args(["--tcp-gcs", &format!("127.0.0.1:{tcp_port}")])
        .arg("--log-dir")
        .arg(dir.join("logs"));
    let sitl = Proc::start(&mut cmd, dir.join("sitl.log"));
    (dir, tcp_port, sitl)
}

/// Stops `kestrel sitl` as Ctrl-C does and returns its tcp link's summary line.
fn stop_and_tcp_summary(sitl: &mut Proc) -> String {
    unsafe {
        libc::kill(sitl.child.id() as i32, libc::SIGINT);
    }
    let start = Instant::now();
    while sitl.child.try_wait().unwrap().is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "kestrel did not stop\n{}",
            sitl.tail()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let log = std::fs::read_to_string(&sitl.log).unwrap();
    log.lines()
        .find(|l| l.starts_with("  tcp link"))
        .unwrap_or_else(|| panic!("no tcp link line in\n{log}"))
        .to_string()
}

#[test]
fn eight_clients_that_never_read_cannot_lock_a_ground_station_out() {
    let (_dir, tcp_port, mut sitl) = sitl_on_free_ports("link-tcp-slots", &["--speed", "1"]);
    // eight clients take every slot and never read nor send
    let holders: Vec<TcpGcs> = (0..8)
        .map(|_| TcpGcs::connect(tcp_port, &[&sitl]))
        .collect();
    std::thread::sleep(Duration::from_millis(500));
    // a ground station still gets in, and hears the autopilot within 10 s of wall time (the
    // heartbeat is 1 Hz of wall time)
    let mut gcs = TcpGcs::connect(tcp_port, &[&sitl]);
    let started = Instant::now();
    gcs.wait("HEARTBEAT", 10, &[&sitl], |h, m| {
        matches!(m, MavMessage::HEARTBEAT(_) if h.system_id == 1 && h.component_id == 1)
            .then_some(())
    });
    assert!(started.elapsed() < Duration::from_secs(10));
    let tcp_line = stop_and_tcp_summary(&mut sitl);
    drop(holders);
    // the slot it took was the oldest silent holder's
    assert!(tcp_line.contains("TCP connections 9"), "{tcp_line}");
    assert!(tcp_line.contains("evicted idle 1)"), "{tcp_line}");
}

/// A TCP client on loopback whose receive buffer is `bytes` from the start (before the window
/// is advertised), so that not reading fills its connection soon.
fn connect_with_receive_buffer(port: u16, bytes: libc::c_int) -> TcpStream {
    use std::os::fd::FromRawFd;
    // SAFETY: a new socket of ours, options and address of the sizes given; the fd is handed to
    // the TcpStream, which closes it
    unsafe {
        let fd = libc::socket(libc::AF_INET, libc::SOCK_STREAM, 0);
        assert!(fd >= 0);
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&bytes as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        );
        let addr = libc::sockaddr_in {
            sin_family: libc::AF_INET as libc::sa_family_t,
            sin_port: port.to_be(),
            sin_addr: libc::in_addr {
                s_addr: u32::from_ne_bytes([127, 0, 0, 1]),
            },
            sin_zero: [0; 8],
        };
        let r = libc::connect(
            fd,
            (&addr as *const libc::sockaddr_in).cast(),
            std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t,
        );
        assert_eq!(r, 0, "connect to {port}");
        TcpStream::from_raw_fd(fd)
    }
}

#[test]
fn a_client_whose_connection_does_not_drain_is_dropped() {
    let (_dir, tcp_port, mut sitl) = sitl_on_free_ports("link-tcp-stall", &["-v", "--speed", "4"]);
    drop(TcpGcs::connect(tcp_port, &[&sitl])); // the server is up
    let mut stalled = TcpGcs {
        stream: connect_with_receive_buffer(tcp_port, 1024),
        framer: StreamFramer::default(),
        pending: Default::default(),
        sequence: 0,
    };
    // asks for two streams at their fastest, then never reads
    for id in [30.0, 31.0] {
        let interval = [id, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        stalled.command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, interval, 0);
    }
    // its queue fills (the kernel's buffers first: about 20 s), stays full 2 s: dropped
    let start = Instant::now();
    let said = |p: &Proc| {
        std::fs::read_to_string(&p.log).is_ok_and(|l| l.contains("did not drain for 2 s"))
    };
    while !said(&sitl) {
        assert!(
            start.elapsed() < Duration::from_secs(90),
            "a client that never reads is still served after 90 s\n{}",
            sitl.tail()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let tcp_line = stop_and_tcp_summary(&mut sitl);
    drop(stalled);
    assert!(tcp_line.contains("dropped not draining 1,"), "{tcp_line}");
}
