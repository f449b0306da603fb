//! Parameter files survive SIGKILL: the autopilot is killed at random moments while it applies
//! and saves PARAM_SETs, and restarted on the same file, 100 times for a file named
//! `params.toml` and 100 times for one named `params.tmp` (once its save's own temporary). After
//! every kill the file must load and hold, for each parameter, the last value the autopilot
//! acknowledged (its PARAM_VALUE echo, sent after the save) or the one set after it that was
//! not acknowledged yet, never anything else; and the restarted autopilot must serve it.
//!
//! No plant: the control loop applies a PARAM_SET within ~100 ms of wall time without one. Every
//! wait is bounded in wall time. `KESTREL_KILL_SEED=n` replays a run's kill moments.

use std::fs::File;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use kestrel::params::Params;
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const KILLS: usize = 100;
/// The autopilot's system id without --instance.
const SYSTEM_ID: u8 = 1;
/// Longest wall time from spawn to the autopilot's first HEARTBEAT.
const START_TIMEOUT: Duration = Duration::from_secs(10);
/// A PARAM_SET not echoed within this is sent again.
const RESEND_AFTER: Duration = Duration::from_millis(400);
/// Kill moments, after the first HEARTBEAT: the control loop takes requests every ~100 ms.
const KILL_WINDOW_MS: u64 = 260;
/// Aimed kills: this long after a run's first echo, µs. The link saves the parameters of one
/// round one after the other and echoes each after its save, so the first echo means the next
/// saves are under way.
const AIM_WINDOW_US: std::ops::Range<u64> = 0..3000;
/// An aimed kill that heard no echo comes after this.
const AIM_GIVE_UP: Duration = Duration::from_secs(1);

/// The parameters set, each with a value sequence that never meets its default.
const TRACKED: [(&str, f32, f32, u32); 3] = [
    // name, first value, step, values in the cycle
    ("MPC_XY_P", 0.01, 0.01, 170),       // 0.01 … 1.70 (default 1.8)
    ("MIS_TAKEOFF_ALT", 3.0, 0.25, 380), // 3 … 97.75 (default 2.5)
    ("COM_DISARM_PRFLT", 11.0, 0.5, 90), // 11 … 55.5 (default 10)
];

fn value_of(param: usize, k: u32) -> f32 {
    let (_, first, step, n) = TRACKED[param];
    first + step * (k % n) as f32
}

/// A free UDP port below the ephemeral range, held (as a sink) until dropped.
fn bind_random_port(rng: &mut ChaCha8Rng) -> UdpSocket {
    for _ in 0..200 {
        let port = rng.random_range(20_000..32_000);
        if let Ok(s) = UdpSocket::bind(("127.0.0.1", port)) {
            return s;
        }
    }
    panic!("no free UDP port in 20000..32000 after 200 tries")
}

fn frame(msg: &MavMessage, sequence: u8) -> Vec<u8> {
    let header = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence,
    };
    let mut buf = Vec::new();
    mavlink::write_v2_msg(&mut buf, header, msg).expect("a Vec takes any frame");
    buf
}

fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    id
}

fn param_name(id: &[u8; 16]) -> String {
    let end = id.iter().position(|&b| b == 0).unwrap_or(16);
    String::from_utf8_lossy(&id[..end]).into_owned()
}

/// The temporary directory of one run, removed (with a child still running killed) on drop.
struct Scratch {
    dir: PathBuf,
    child: Option<Child>,
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if let Some(c) = &mut self.child {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn log_tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}

/// What the autopilot said, as far as the test cares.
enum Heard {
    Heartbeat(SocketAddr),
    ParamValue(String, f32),
}

struct Client {
    socket: UdpSocket,
    buf: Vec<u8>,
    sequence: u8,
}

impl Client {
    fn send(&mut self, to: SocketAddr, msg: &MavMessage) {
        self.sequence = self.sequence.wrapping_add(1);
        self.socket
            .send_to(&frame(msg, self.sequence), to)
            .expect("sending on loopback");
    }

    fn set(&mut self, to: SocketAddr, name: &str, value: f32) {
        self.send(
            to,
            &MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: value,
                target_system: SYSTEM_ID,
                target_component: 1,
                param_id: param_id(name).into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }),
        );
    }

    /// Everything in one datagram, or nothing within the socket's read timeout.
    fn receive(&mut self) -> Vec<Heard> {
        let Ok((n, from)) = self.socket.recv_from(&mut self.buf) else {
            return Vec::new();
        };
        let mut reader = mavlink::MavlinkReader::new(&self.buf[..n]);
        let mut out = Vec::new();
        while let Ok((_, msg)) = reader.read_any_message::<MavMessage>() {
            match msg {
                MavMessage::HEARTBEAT(_) => out.push(Heard::Heartbeat(from)),
                MavMessage::PARAM_VALUE(p) => {
                    out.push(Heard::ParamValue(param_name(&p.param_id), p.param_value))
                }
                _ => {}
            }
        }
        out
    }

    /// Drops what a killed autopilot left in the socket.
    fn drain(&mut self) {
        self.socket.set_nonblocking(true).unwrap();
        while self.socket.recv_from(&mut self.buf).is_ok() {}
        self.socket.set_nonblocking(false).unwrap();
    }
}

#[derive(Default, Debug)]
struct Tally {
    kills: usize,
    acknowledged: usize,
    values_checked: usize,
    /// Kills aimed at a round of saves (the others come at a random moment).
    aimed: usize,
    /// Kills after which a save's temporary was left beside the file (the kill hit a save).
    kills_in_a_save: usize,
    /// Kills after which the file held a value set but not yet echoed (saved, echo not sent).
    unacknowledged_but_saved: usize,
}

fn kill_and_restart(file_name: &str) {
    let seed = std::env::var("KESTREL_KILL_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as u64
                ^ std::process::id() as u64
        });
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let started = Instant::now();
    let dir = std::env::temp_dir().join(format!(
        "kestrel-params-kill-{}-{file_name}-{seed:x}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut scratch = Scratch {
        dir: dir.clone(),
        child: None,
    };
    let path = dir.join(file_name);
    let log = dir.join("kestrel.log");
    let context = |what: &str| {
        format!("{what} (file {file_name}, seed {seed}; replay with KESTREL_KILL_SEED={seed})\n--- kestrel's log, last lines ---\n{}", log_tail(&log))
    };

    // the sinks for the plant's and the API link's traffic, and the test's own socket
    let hil = bind_random_port(&mut rng);
    let api = bind_random_port(&mut rng);
    let socket = bind_random_port(&mut rng);
    socket
        .set_read_timeout(Some(Duration::from_millis(10)))
        .unwrap();
    let gcs = socket.local_addr().unwrap();
    let mut client = Client {
        socket,
        buf: vec![0; 65536],
        sequence: 0,
    };

    // the file starts with values of its own, so that "loaded the defaults" cannot pass
    let mut k = [0u32; TRACKED.len()];
    let mut initial = Params::default();
    for (i, (name, ..)) in TRACKED.iter().enumerate() {
        initial.set(name, value_of(i, 0)).unwrap();
    }
    initial.save(&path).unwrap();
    // how long one save takes here (the window a kill must hit), for the summary
    let probe = dir.join("probe.toml");
    let t = Instant::now();
    for _ in 0..20 {
        initial.save(&probe).unwrap();
    }
    let save_time = t.elapsed() / 20;
    std::fs::remove_file(&probe).unwrap();
    // per parameter: the last value known to be stored, and the one set after it, not echoed
    let mut acked: Vec<f32> = (0..TRACKED.len()).map(|i| value_of(i, 0)).collect();
    let mut pending: Vec<Option<(f32, Instant)>> = vec![None; TRACKED.len()];
    let mut tally = Tally::default();

    for cycle in 0..=KILLS {
        // 1. the file as the last kill left it
        let loaded = Params::load(&path).unwrap_or_else(|e| {
            panic!(
                "{}",
                context(&format!("after kill {cycle}: the file does not load: {e}"))
            )
        });
        for (i, (name, ..)) in TRACKED.iter().enumerate() {
            let got = loaded.get(name);
            let unacked = pending[i].map(|(v, _)| v);
            if got != acked[i] && Some(got) != unacked {
                panic!(
                    "{}",
                    context(&format!(
                        "after kill {cycle}: {name} = {got} in the file; acknowledged {}, in flight {unacked:?}",
                        acked[i]
                    ))
                );
            }
            if Some(got) == unacked && got != acked[i] {
                tally.unacknowledged_but_saved += 1;
            }
            tally.values_checked += 1;
            acked[i] = got;
            pending[i] = None;
        }
        let mut expected_file = Params::default();
        for (i, (name, ..)) in TRACKED.iter().enumerate() {
            expected_file.set(name, acked[i]).unwrap();
        }
        assert_eq!(
            loaded,
            expected_file,
            "{}",
            context(&format!(
                "after kill {cycle}: a parameter nobody set changed"
            ))
        );
        if cycle == KILLS {
            break;
        }

        // 2. restart on it
        client.drain();
        let child = Command::new(env!("CARGO_BIN_EXE_kestrel"))
            .arg("--params")
            .arg(&path)
            .args(["--hil", &hil.local_addr().unwrap().to_string()])
            .args(["--gcs", &gcs.to_string(), "--gcs-bind", "127.0.0.1:0"])
            .args(["--api", &api.local_addr().unwrap().to_string()])
            .args(["--api-bind", "127.0.0.1:0"])
            // no TCP server, and the telemetry log in the scratch folder (not the repository's logs/)
            .args(["--tcp-gcs", "none", "--log-dir"])
            .arg(&dir)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(File::create(&log).unwrap())
            .spawn()
            .expect("cannot start kestrel");
        scratch.child = Some(child);
        let up = Instant::now();
        let autopilot = loop {
            if let Some(Heard::Heartbeat(from)) = client
                .receive()
                .into_iter()
                .find(|h| matches!(h, Heard::Heartbeat(_)))
            {
                break from;
            }
            let child = scratch.child.as_mut().unwrap();
            if let Ok(Some(status)) = child.try_wait() {
                panic!(
                    "{}",
                    context(&format!(
                        "restart {cycle}: kestrel exited with {status} before its first HEARTBEAT"
                    ))
                );
            }
            assert!(
                up.elapsed() < START_TIMEOUT,
                "{}",
                context(&format!(
                    "restart {cycle}: no HEARTBEAT within {START_TIMEOUT:?}"
                ))
            );
        };
        // the restarted autopilot serves what the file holds
        for (name, ..) in TRACKED {
            client.send(
                autopilot,
                &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: SYSTEM_ID,
                    target_component: 1,
                    param_id: param_id(name).into(),
                }),
            );
        }

        // 3. sets, one in flight per parameter, until the kill moment: at random, or (every
        // other run) aimed at the saves that follow the first echo
        let aimed = rng.random_bool(0.5);
        let aim_offset = Duration::from_micros(rng.random_range(AIM_WINDOW_US));
        let mut kill_at = if aimed {
            Instant::now() + AIM_GIVE_UP
        } else {
            Instant::now() + Duration::from_millis(rng.random_range(0..KILL_WINDOW_MS))
        };
        let mut aimed_yet = false;
        let mut served = vec![false; TRACKED.len()];
        while Instant::now() < kill_at {
            for i in 0..TRACKED.len() {
                let due = match pending[i] {
                    None => true,
                    Some((_, sent)) => sent.elapsed() > RESEND_AFTER,
                };
                if due {
                    let v = match pending[i] {
                        Some((v, _)) => v,
                        None => {
                            k[i] += 1;
                            value_of(i, k[i])
                        }
                    };
                    client.set(autopilot, TRACKED[i].0, v);
                    pending[i] = Some((v, Instant::now()));
                }
            }
            for heard in client.receive() {
                let Heard::ParamValue(name, value) = heard else {
                    continue;
                };
                let Some(i) = TRACKED.iter().position(|(n, ..)| *n == name) else {
                    continue;
                };
                if !served[i] {
                    // the first is the answer to the read (sent before any set): what it loaded
                    assert_eq!(
                        value,
                        acked[i],
                        "{}",
                        context(&format!("restart {cycle}: {name} served after loading"))
                    );
                }
                served[i] = true;
                if pending[i].is_some_and(|(v, _)| v == value) {
                    acked[i] = value;
                    pending[i] = None;
                    tally.acknowledged += 1;
                    if aimed && !aimed_yet {
                        aimed_yet = true;
                        kill_at = Instant::now() + aim_offset;
                    }
                }
            }
        }

        // 4. kill
        let mut child = scratch.child.take().unwrap();
        child.kill().expect("SIGKILL");
        child.wait().expect("reaping kestrel");
        tally.kills += 1;
        tally.aimed += aimed as usize;
        let leftovers = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| {
                let n = e.file_name().to_string_lossy().into_owned();
                n.starts_with(&format!(".{file_name}.")) && n.ends_with(".tmp")
            })
            .count();
        if leftovers > 0 {
            tally.kills_in_a_save += 1;
        }
    }

    let elapsed = started.elapsed();
    eprintln!(
        "params_kill {file_name}: {tally:?} in {elapsed:.1?} (one save {save_time:.1?}; seed {seed})"
    );
    assert_eq!(tally.kills, KILLS);
    // the kills must have come while values were being saved, or the test shows nothing
    assert!(
        tally.acknowledged >= KILLS,
        "only {} PARAM_SETs acknowledged in {KILLS} runs: the autopilot hardly answered",
        tally.acknowledged
    );
}

#[test]
fn acknowledged_parameters_survive_sigkill_in_params_toml() {
    kill_and_restart("params.toml");
}

#[test]
fn acknowledged_parameters_survive_sigkill_in_params_tmp() {
    kill_and_restart("params.tmp");
}
