//! The main job: `kestrel sitl` starts the plant beside itself, runs, and stops both processes
//! (on Ctrl-C or when the plant's --duration ends) leaving no orphan.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::free_port;

fn kestrel() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_kestrel"))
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

#[test]
fn on_ground_truth_the_autopilot_flies_on_odometry_and_a_seed_logs_the_same_truth() {
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("truth-odometry");
    std::fs::create_dir_all(&dir).unwrap();
    let run = |name: &str| {
        let log = dir.join(name);
        let log_arg = log.to_string_lossy().into_owned();
        let (status, err) = run_sitl(
            &[
                "sitl",
                "--speed",
                "max",
                "--duration",
                "4",
                "--truth",
                "--seed",
                "3",
                "--truth-addr",
                "none",
                "--truth-log",
                &log_arg,
            ],
            Duration::from_secs(60),
        );
        assert!(status.success(), "{err}");
        (std::fs::read(&log).unwrap(), err)
    };
    let (a, err) = run("a.csv");
    // the float truth came, and was asked for: HIL_STATE_QUATERNION too (its anchor)
    let received = |what: &str| -> u64 {
        err.split(&format!("{what} "))
            .nth(1)
            .and_then(|s| s.split(|c: char| !c.is_ascii_digit()).next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no {what} count in:\n{}", tail(&err)))
    };
    assert!(err.contains("ODOMETRY"), "{}", tail(&err));
    let odometry = err
        .lines()
        .find(|l| l.contains("also received"))
        .map(|l| {
            l.split("ODOMETRY ")
                .nth(1)
                .unwrap_or("0")
                .trim()
                .to_string()
        })
        .unwrap_or_default();
    assert!(
        odometry.parse::<u64>().is_ok_and(|n| n > 500),
        "ODOMETRY received: {odometry:?}\n{}",
        tail(&err)
    );
    assert!(received("HIL_STATE_QUATERNION") > 0);
    let (b, _) = run("b.csv");
    assert!(a.len() > 10_000);
    assert!(a == b, "the same seed gave two truth logs");
}

#[test]
fn over_shared_memory_sitl_runs_paced_and_unpaced_and_leaves_no_mapping_behind() {
    for speed in ["max", "5"] {
        let (status, err) = run_sitl(
            &[
                "sitl",
                "--hil-transport",
                "shm",
                "--speed",
                speed,
                "--duration",
                "4",
                "--truth-addr",
                "none",
            ],
            Duration::from_secs(60),
        );
        assert!(status.success(), "{}", tail(&err));
        assert!(err.contains("on shared memory"), "{}", tail(&err));
        assert!(err.contains("simulated time     4.000 s"), "{}", tail(&err));
        // nothing lost or resent; unpaced, nothing dropped and every sample answered once after
        // a boot of one sample (paced, the boot runs on the wall clock and may take a sample
        // more, and its samples fill the ring if the autopilot takes more than 13 ms to start)
        assert!(
            err.contains("missed periods 0, resent samples 0)"),
            "{}",
            tail(&err)
        );
        if speed == "max" {
            assert!(err.contains("transport drops 0"), "{}", tail(&err));
            assert!(
                err.contains("actuator messages  1000 (stale 0, late 0,"),
                "{}",
                tail(&err)
            );
        }
        let pid: u32 = err
            .split("plant pid ")
            .nth(1)
            .and_then(|s| s.split_whitespace().next())
            .and_then(|s| s.parse().ok())
            .expect("the plant's pid is printed");
        assert!(!alive(pid), "firmware-sim outlived kestrel sitl");
        let mapping = err
            .split("on shared memory ")
            .nth(1)
            .and_then(|s| s.split_whitespace().next())
            .expect("the plant names the mapping");
        assert!(
            !std::path::Path::new(mapping).exists(),
            "{mapping} was left behind"
        );
    }
}
