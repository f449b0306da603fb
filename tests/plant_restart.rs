//! A plant killed with SIGKILL and started again is a new simulation for the autopilot, which
//! flies it again without a restart of its own: while disarmed it resets and becomes ready
//! again; in flight it takes the restart as a sensor failure (failsafe: motors stopped,
//! disarmed) and then recovers the same way.

use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use kestrel::link::codec::{decode_datagram, encode_v2};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use rand::Rng;

/// A free loopback UDP port below the ephemeral range, chosen at random so that two copies of
/// the suite do not collide.
fn free_port() -> u16 {
    let mut rng = rand::rng();
    for _ in 0..1000 {
        let p = rng.random_range(20_000..30_000);
        if UdpSocket::bind(("127.0.0.1", p)).is_ok() {
            return p;
        }
    }
    panic!("no free port")
}

fn bin(name: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_kestrel")).with_file_name(name)
}

/// A child whose stderr goes to a file, killed at drop.
struct Proc {
    child: Child,
    log: std::path::PathBuf,
}

impl Proc {
    fn start(cmd: &mut Command, log: std::path::PathBuf) -> Self {
        let file = std::fs::File::create(&log).unwrap();
        let child = cmd
            .stdout(Stdio::null())
            .stderr(Stdio::from(file))
            .spawn()
            .unwrap();
        Self { child, log }
    }

    fn tail(&self) -> String {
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
struct Gcs {
    socket: UdpSocket,
    autopilot: Option<std::net::SocketAddr>,
    sim_ms: u32,
    texts: Vec<String>,
    armed: bool,
    relative_alt_mm: i32,
}

impl Gcs {
    fn new(port: u16) -> Self {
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
        }
    }

    fn send(&self, msg: &MavMessage) {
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
    fn poll(&mut self) -> Vec<COMMAND_ACK_DATA> {
        let mut buf = [0u8; 2048];
        let mut acks = Vec::new();
        let Ok((n, from)) = self.socket.recv_from(&mut buf) else {
            return acks;
        };
        self.autopilot = Some(from);
        for d in decode_datagram(&buf[..n]).messages {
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
                _ => {}
            }
        }
        acks
    }

    /// Waits until `done` holds, for at most `wall_s` of wall time.
    fn wait(&mut self, what: &str, wall_s: u64, logs: &[&Proc], mut done: impl FnMut(&Gcs) -> bool) {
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
    fn wait_text(&mut self, needle: &str, from: usize, logs: &[&Proc]) {
        self.wait(&format!("STATUSTEXT \"{needle}\""), 60, logs, |g| {
            g.texts[from.min(g.texts.len())..]
                .iter()
                .any(|t| t.contains(needle))
        });
    }

    /// A command, re-sent every second of wall time (as ground stations do) until its ACK.
    fn command(&mut self, command: MavCmd, params: [f32; 7], logs: &[&Proc]) -> MavResult {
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
            logs.iter().map(|p| p.tail()).collect::<Vec<_>>().join("\n----\n")
        );
    }
}

fn start_plant(hil: u16, dir: &std::path::Path, n: u32) -> Proc {
    Proc::start(
        Command::new(bin("firmware-sim")).args([
            "--bind",
            &format!("127.0.0.1:{hil}"),
            "--speed",
            "max",
            "--truth-addr",
            "none",
        ]),
        dir.join(format!("plant{n}.log")),
    )
}

const NAN: f32 = f32::NAN;

#[test]
fn a_restarted_plant_is_flown_again_without_restarting_the_autopilot() {
    let dir = std::env::temp_dir().join(format!("kestrel-restart-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (hil, gcs_port, api) = (free_port(), free_port(), free_port());
    let mut gcs = Gcs::new(gcs_port);
    let autopilot = Proc::start(
        Command::new(bin("kestrel")).args([
            "--hil",
            &format!("127.0.0.1:{hil}"),
            "--gcs",
            &format!("127.0.0.1:{gcs_port}"),
            "--gcs-bind",
            "127.0.0.1:0",
            "--api",
            &format!("127.0.0.1:{api}"),
            "--api-bind",
            "127.0.0.1:0",
        ]),
        dir.join("kestrel.log"),
    );
    let mut plant = start_plant(hil, &dir, 1);
    gcs.wait_text("Ready to arm", 0, &[&autopilot, &plant]);

    // killed while disarmed: a new simulation, ready again
    let _ = plant.child.kill();
    let _ = plant.child.wait();
    let mark = gcs.texts.len();
    gcs.wait_text("Sensor timeout", mark, &[&autopilot]);
    plant = start_plant(hil, &dir, 2);
    gcs.wait_text("Simulator restarted", mark, &[&autopilot, &plant]);
    gcs.wait_text("Ready to arm", mark, &[&autopilot, &plant]);

    // and it flies: arm, take off, climb
    let logs = [&autopilot, &plant];
    assert_eq!(
        gcs.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            &logs
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        gcs.command(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, NAN, NAN, NAN, NAN],
            &logs
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    // MIS_TAKEOFF_ALT's default, 2.5 m
    gcs.wait("a climb to 2 m", 60, &logs, |g| g.relative_alt_mm > 2000);

    // killed in flight: a failsafe, disarmed, then a new simulation ready to fly again
    let _ = plant.child.kill();
    let _ = plant.child.wait();
    let mark = gcs.texts.len();
    plant = start_plant(hil, &dir, 3);
    let logs = [&autopilot, &plant];
    gcs.wait_text("Failsafe: simulator restarted in flight", mark, &logs);
    gcs.wait("disarmed after the failsafe", 30, &logs, |g| !g.armed);
    gcs.wait_text("Ready to arm", mark, &logs);
    assert_eq!(
        gcs.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            &logs
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    drop(plant);
    drop(autopilot);
    std::fs::remove_dir_all(&dir).ok();
}
