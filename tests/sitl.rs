//! The main job: `kestrel sitl` starts the plant beside itself, runs, and stops both processes
//! (on Ctrl-C or when the plant's --duration ends) leaving no orphan.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn kestrel() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_kestrel"))
}

fn free_port() -> u16 {
    // below the ephemeral range, so no port-0 socket of the processes can take it
    for p in (21000..28000).step_by(37) {
        if std::net::UdpSocket::bind(("127.0.0.1", p)).is_ok() {
            return p;
        }
    }
    panic!("no free port")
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
    let hil = free_port();
    let mut child = Command::new(kestrel())
        .args([
            "sitl",
            "--speed",
            "max",
            "--duration",
            "20",
            "--truth-addr",
            "none",
        ])
        .args([
            "--hil",
            &format!("127.0.0.1:{hil}"),
            "--gcs",
            "127.0.0.1:9",
            "--gcs-bind",
            "127.0.0.1:0",
        ])
        .args(["--api", "127.0.0.1:9", "--api-bind", "127.0.0.1:0"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // 20 s of simulated time at full speed: well under the wall-clock guard below
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "kestrel sitl did not stop after the plant's duration"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    use std::io::Read;
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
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
