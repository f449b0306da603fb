//! Helpers of the Rust integration tests that talk to the processes: free ports, children that
//! are always stopped, and a small ground station with bounded waits.
#![allow(dead_code)]

use std::collections::BTreeSet;
use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use kestrel::link::codec::{decode_datagram, encode_v2};
use mavlink::dialects::common::*;
use mavlink::MavHeader;

/// A loopback port for a process this test starts, chosen at random (so two `cargo test` runs
/// side by side do not pick the same sequence) below the kernel's ephemeral range (so no
/// socket bound to port 0 can take it before the process binds it) and above the ports
/// Kestrel uses by default and the Python suite's range (10000-20000); never the same twice
/// in this process, and free when checked. The process may still lose a race for it:
/// a test that starts one may retry with another port.
pub fn free_port() -> u16 {
    static HANDED_OUT: Mutex<BTreeSet<u16>> = Mutex::new(BTreeSet::new());
    let ephemeral_low = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u16>().ok())
        .unwrap_or(32768);
    let (lo, hi) = (21000u16, ephemeral_low.saturating_sub(1000).max(22000));
    let mut handed_out = HANDED_OUT.lock().unwrap();
    for _ in 0..1000 {
        let p = rand::random_range(lo..hi);
        if handed_out.contains(&p) {
            continue;
        }
        let free = std::net::UdpSocket::bind(("127.0.0.1", p)).is_ok()
            && std::net::TcpListener::bind(("127.0.0.1", p)).is_ok();
        if free {
            handed_out.insert(p);
            return p;
        }
    }
    panic!("no free loopback port in {lo}..{hi} after 1000 tries")
}

pub fn bin(name: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_kestrel")).with_file_name(name)
}

/// A temporary folder of the test's own, removed when it goes out of scope (also when the test
/// fails).
pub struct TempDir(pub std::path::PathBuf);

impl TempDir {
    pub fn new(what: &str) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "kestrel-{what}-{}-{}",
            std::process::id(),
            free_port()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    pub fn join(&self, name: &str) -> std::path::PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// `kestrel` (the autopilot alone) streaming its GCS link to `gcs_port` on loopback, with every
/// other port free and its own.
pub fn autopilot_command(hil_port: u16, gcs_port: u16) -> Command {
    let mut cmd = Command::new(bin("kestrel"));
    cmd.args(["--hil", &format!("127.0.0.1:{hil_port}")])
        .args([
            "--gcs",
            &format!("127.0.0.1:{gcs_port}"),
            "--gcs-bind",
            "127.0.0.1:0",
        ])
        .args([
            "--api",
            &format!("127.0.0.1:{}", free_port()),
            "--api-bind",
            "127.0.0.1:0",
        ])
        .args(["--tcp-gcs", "127.0.0.1:0"])
        .arg("--log-dir")
        .arg(tlog_dir());
    cmd
}

/// Where the tests' processes write their telemetry logs: cargo's scratch folder for
/// integration tests (under target/), never the repository's logs/.
pub fn tlog_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("tlogs")
}

/// A child whose stderr goes to a file, killed at drop.
pub struct Proc {
    pub child: Child,
    pub log: std::path::PathBuf,
}

impl Proc {
    pub fn start(cmd: &mut Command, log: std::path::PathBuf) -> Self {
        let file = std::fs::File::create(&log).unwrap();
        let child = cmd
            .stdout(Stdio::null())
            .stderr(Stdio::from(file))
            .spawn()
            .unwrap();
        Self { child, log }
    }

    pub fn tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(30)..].join("\n")
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The ground station's side: telemetry in, commands out, STATUSTEXTs kept.
pub struct Gcs {
    pub socket: UdpSocket,
    pub autopilot: Option<std::net::SocketAddr>,
    pub sim_ms: u32,
    pub texts: Vec<String>,
    pub armed: bool,
    pub relative_alt_mm: i32,
    pub param_values: Vec<(String, f32)>,
    /// The system id of the last message heard.
    pub system_id: u8,
}

impl Gcs {
    pub fn new(port: u16) -> Self {
        let socket = UdpSocket::bind(("127.0.0.1", port)).unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        Self {
            socket,
            autopilot: None,
            sim_ms: 0,
            texts: Vec::new(),
            armed: false,
            relative_alt_mm: 0,
            param_values: Vec::new(),
            system_id: 0,
        }
    }

    pub fn send(&self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        if let Some(to) = self.autopilot {
            self.socket.send_to(&encode_v2(header, msg), to).unwrap();
        }
    }

    /// Takes what arrived in the next 100 ms; returns the COMMAND_ACKs.
    pub fn poll(&mut self) -> Vec<COMMAND_ACK_DATA> {
        let mut buf = [0u8; 2048];
        let mut acks = Vec::new();
        let Ok((n, from)) = self.socket.recv_from(&mut buf) else {
            return acks;
        };
        self.autopilot = Some(from);
        for d in decode_datagram(&buf[..n]).messages {
            self.system_id = d.header.system_id as u8;
            match d.message {
                MavMessage::STATUSTEXT(t) => {
                    let end = t.text.iter().position(|&b| b == 0).unwrap_or(50);
                    self.texts
                        .push(String::from_utf8_lossy(&t.text[..end]).into_owned());
                }
                MavMessage::HEARTBEAT(h) => {
                    self.armed = h
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
                }
                MavMessage::LOCAL_POSITION_NED(p) => self.sim_ms = p.time_boot_ms,
                MavMessage::GLOBAL_POSITION_INT(p) => {
                    self.sim_ms = p.time_boot_ms;
                    self.relative_alt_mm = p.relative_alt;
                }
                MavMessage::COMMAND_ACK(a) => acks.push(a),
                MavMessage::PARAM_VALUE(v) => {
                    let end = v.param_id.iter().position(|&b| b == 0).unwrap_or(16);
                    let name = String::from_utf8_lossy(&v.param_id[..end]).into_owned();
                    self.param_values.push((name, v.param_value));
                }
                _ => {}
            }
        }
        acks
    }

    /// Waits until `done` holds, for at most `wall_s` of wall time.
    pub fn wait(
        &mut self,
        what: &str,
        wall_s: u64,
        logs: &[&Proc],
        mut done: impl FnMut(&Gcs) -> bool,
    ) {
        let start = Instant::now();
        while !done(self) {
            assert!(
                start.elapsed() < Duration::from_secs(wall_s),
                "waited {wall_s} s of wall time for {what} (simulated time {:.1} s); texts {:?}\n{}",
                self.sim_ms as f64 / 1000.0,
                self.texts,
                logs.iter().map(|p| p.tail()).collect::<Vec<_>>().join("\n----\n")
            );
            self.poll();
        }
    }

    /// Waits for a STATUSTEXT containing `needle` said after index `from`.
    pub fn wait_text(&mut self, needle: &str, from: usize, logs: &[&Proc]) {
        self.wait(&format!("STATUSTEXT \"{needle}\""), 120, logs, |g| {
            g.texts[from.min(g.texts.len())..]
                .iter()
                .any(|t| t.contains(needle))
        });
    }

    /// A command, re-sent every second of wall time (as ground stations do) until its ACK.
    pub fn command(&mut self, command: MavCmd, params: [f32; 7], logs: &[&Proc]) -> MavResult {
        let start = Instant::now();
        for confirmation in 0..10u8 {
            self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                target_system: 1,
                target_component: 1,
                command,
                confirmation,
                param1: params[0],
                param2: params[1],
                param3: params[2],
                param4: params[3],
                param5: params[4],
                param6: params[5],
                param7: params[6],
            }));
            let sent = Instant::now();
            while sent.elapsed() < Duration::from_secs(1) {
                if let Some(a) = self.poll().into_iter().find(|a| a.command == command) {
                    return a.result;
                }
            }
        }
        panic!(
            "no COMMAND_ACK for {command:?} in {:.0} s; texts {:?}\n{}",
            start.elapsed().as_secs_f64(),
            self.texts,
            logs.iter()
                .map(|p| p.tail())
                .collect::<Vec<_>>()
                .join("\n----\n")
        );
    }

    /// ARM_DISARM(1) until its ACK, which must be ACCEPTED.
    pub fn arm(&mut self, logs: &[&Proc]) {
        let result = self.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            logs,
        );
        assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED, "arming refused");
    }

    /// PARAM_SET of a float, re-sent every second of wall time until its PARAM_VALUE comes.
    pub fn set_param(&mut self, name: &str, value: f32, logs: &[&Proc]) -> f32 {
        let mut id = [0u8; 16];
        id[..name.len()].copy_from_slice(name.as_bytes());
        for _ in 0..10 {
            let mark = self.param_values.len();
            self.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: value,
                target_system: 1,
                target_component: 1,
                param_id: id.into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }));
            let sent = Instant::now();
            while sent.elapsed() < Duration::from_secs(1) {
                self.poll();
                if let Some((_, v)) = self.param_values[mark..].iter().find(|(n, _)| n == name) {
                    return *v;
                }
            }
        }
        panic!(
            "no PARAM_VALUE for {name}; texts {:?}\n{}",
            self.texts,
            logs.iter()
                .map(|p| p.tail())
                .collect::<Vec<_>>()
                .join("\n----\n")
        );
    }
}
