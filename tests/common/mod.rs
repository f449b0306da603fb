//! Helpers of the Rust integration tests that talk to the processes: the binaries and their
//! command lines, and a small ground station with bounded waits. Free ports, temporary folders,
//! children that are always stopped and the plant come from `testkit`, which firmware-sim's
//! tests share.
#![allow(dead_code)]

use std::net::UdpSocket;
use std::process::Command;
use std::time::{Duration, Instant};

use kestrel::link::codec::{decode_datagram, encode_v2};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
// each test crate uses a part of these, as of the rest of this module
#[allow(unused_imports)]
pub use testkit::{free_port, Proc, TempDir};

pub fn bin(name: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_kestrel")).with_file_name(name)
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

/// The plant, `firmware-sim`, on loopback port `hil_port`: unpaced, no truth stream.
pub fn plant_command(hil_port: u16) -> Command {
    testkit::plant::command(&bin("firmware-sim"), hil_port)
}

/// Where the tests' processes write their telemetry logs: cargo's scratch folder for
/// integration tests (under target/), never the repository's logs/.
pub fn tlog_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("tlogs")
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
