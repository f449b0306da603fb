//! The main job: `kestrel sitl` starts the plant beside itself, runs, and stops both processes
//! (on Ctrl-C or when the plant's --duration ends) leaving no orphan.

use std::collections::BTreeSet;
use std::io::Read;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

fn kestrel() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_kestrel"))
}

/// A loopback port for a process this test starts, chosen at random (so two `cargo test` runs
/// side by side do not pick the same sequence) below the kernel's ephemeral range (so no
/// socket bound to port 0 can take it before the process binds it) and above the ports
/// Kestrel uses by default and the Python suite's range (10000-20000); never the same twice
/// in this process, and free when checked. The process may still lose a race for it:
/// [`run_sitl`] retries with another port.
fn free_port() -> u16 {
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

/// The end of `text`, for failure messages.
fn tail(text: &str) -> &str {
    let mut start = text.len().saturating_sub(4000);
    while !text.is_char_boundary(start) {
        start += 1;
    }
    &text[start..]
}

/// Runs `kestrel sitl` with `args` on a fresh HIL port until it exits by itself, within
/// `limit` of wall time (killed and a panic with its output beyond); retries on another port
/// when the plant could not bind the one it was given. Returns the exit status and stderr.
fn run_sitl(args: &[&str], limit: Duration) -> (std::process::ExitStatus, String) {
    for attempt in 1..=3 {
        let hil = free_port();
        let mut child = Command::new(kestrel())
            .args(args)
            .args([
                "--hil",
                &format!("127.0.0.1:{hil}"),
                "--gcs",
                "127.0.0.1:9",
                "--gcs-bind",
                "127.0.0.1:0",
            ])
            .args(["--api", "127.0.0.1:9", "--api-bind", "127.0.0.1:0"])
            .args(["--tcp-gcs", "127.0.0.1:0"])
            // the telemetry log goes to cargo's scratch folder, not the repository's logs/
            .arg("--log-dir")
            .arg(std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("tlogs"))
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // read stderr as it comes, so a full pipe never blocks the processes
        let mut pipe = child.stderr.take().unwrap();
        let reader = std::thread::spawn(move || {
            let mut err = Vec::new();
            let _ = pipe.read_to_end(&mut err);
            String::from_utf8_lossy(&err).into_owned()
        });
        let start = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if start.elapsed() > limit {
                // the plant dies with kestrel (PR_SET_PDEATHSIG)
                let _ = child.kill();
                let _ = child.wait();
                let err = reader.join().unwrap_or_default();
                panic!(
                    "kestrel sitl {args:?} did not stop within {limit:?} of wall time; \
                     killed. Its stderr ended with:\n{}",
                    tail(&err)
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let err = reader.join().expect("the stderr reader");
        if !status.success() && err.contains("cannot listen on") && attempt < 3 {
            eprintln!("HIL port {hil} was taken before the plant bound it; another port");
            continue;
        }
        return (status, err);
    }
    unreachable!()
}

fn alive(pid: u32) -> bool {
    std::path::Path::new(&format!("/proc/{pid}")).exists()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .unwrap_or_default()
            .contains(") Z ")
}

#[test]
fn sitl_runs_both_processes_and_stops_them() {
    let plant = kestrel().with_file_name("firmware-sim");
    if !plant.exists() {
        // `cargo test` builds the workspace's binaries; without firmware-sim there is no main job
        panic!("{} missing: build the workspace", plant.display());
    }
    // 20 s of simulated time at full speed: well under the wall-clock guard
    let (status, err) = run_sitl(
        &[
            "sitl",
            "--speed",
            "max",
            "--duration",
            "20",
            "--truth-addr",
            "none",
        ],
        Duration::from_secs(60),
    );
    assert!(status.success(), "{err}");
    assert!(
        err.contains("firmware-sim summary") && err.contains("simulated time     20.000 s"),
        "{err}"
    );
    assert!(err.contains("kestrel summary"), "{err}");
    let plant_pid: u32 = err
        .split("plant pid ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .expect("the plant's pid is printed");
    assert!(!alive(plant_pid), "firmware-sim outlived kestrel sitl");
}
