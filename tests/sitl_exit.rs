//! The process contract of `kestrel sitl` (README, Exit statuses): 0 a clean stop, 1 a failure
//! while running (the plant died), 2 a usage error (a flag's value refused, by kestrel or by
//! the plant); the failure's one line is the last on stderr, and a failed start leaves no
//! telemetry log.
//!
//! Every address is given (free ports, as tests/sitl.rs does), and each test has an unusual
//! instance of its own (with --sysid) besides: the instance only names things here.

use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

mod common;
use common::{free_port, Gcs, TempDir};

/// The longest a run here may take to end by itself, of wall time.
const EXIT_WAIT: Duration = Duration::from_secs(60);

/// Builds the plant beside kestrel once, before the first run, when it is older than its
/// sources: the runs below are then told nothing of cargo, so that none rebuilds it on its own
/// (`kestrel sitl` started by cargo does, when a source changed since: minutes, under a
/// shared target folder, within a run's bound).
fn plant_built() {
    static BUILT: std::sync::Once = std::sync::Once::new();
    BUILT.call_once(|| {
        let Ok(cargo) = std::env::var("CARGO") else {
            return;
        };
        let release = common::bin("kestrel")
            .parent()
            .is_some_and(|d| d.ends_with("release"));
        let mut build = Command::new(cargo);
        build
            .args(["build", "-p", "firmware-sim"])
            .current_dir(env!("CARGO_MANIFEST_DIR"));
        if release {
            build.arg("--release");
        }
        let status = build.status().expect("cargo runs");
        assert!(status.success(), "cargo build -p firmware-sim: {status}");
    });
}

/// A `kestrel sitl` run: its stderr as lines, its telemetry-log folder.
struct Sitl {
    child: Child,
    lines: Receiver<String>,
    stderr: String,
    logs: Option<TempDir>,
}

impl Sitl {
    /// `kestrel sitl` on instance `instance` with `--sysid` if given, streaming to the ground
    /// station on `gcs_port` if given (else the discard port), every other port its own; `args`
    /// after ours.
    fn start(instance: u16, sysid: Option<u8>, gcs_port: Option<u16>, args: &[&str]) -> Self {
        plant_built();
        let logs = TempDir::new("sitl-exit");
        let gcs = format!("127.0.0.1:{}", gcs_port.unwrap_or(9));
        let mut cmd = Command::new(common::bin("kestrel"));
        // the plant as plant_built left it
        cmd.env_remove("CARGO_MANIFEST_DIR").env_remove("CARGO");
        cmd.arg("sitl")
            .args(["--instance", &instance.to_string()])
            .args(["--hil", &format!("127.0.0.1:{}", free_port())])
            .args(["--gcs", &gcs, "--gcs-bind", "127.0.0.1:0"])
            .args(["--api", "127.0.0.1:9", "--api-bind", "127.0.0.1:0"])
            .args(["--tcp-gcs", "127.0.0.1:0"])
            .arg("--log-dir")
            .arg(logs.join("tlogs"));
        if let Some(id) = sysid {
            cmd.args(["--sysid", &id.to_string()]);
        }
        let mut child = cmd
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("kestrel starts");
        // read as it comes, so that a full pipe never blocks the processes
        let pipe = child.stderr.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(pipe).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self {
            child,
            lines,
            stderr: String::new(),
            logs: Some(logs),
        }
    }

    /// Waits (at most `limit`) for a line of stderr containing `needle`.
    fn wait_line(&mut self, needle: &str, limit: Duration) -> String {
        let end = Instant::now() + limit;
        loop {
            let left = end.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.stderr.push_str(&line);
                    self.stderr.push('\n');
                    if line.contains(needle) {
                        return line;
                    }
                }
                Err(e) => panic!(
                    "no line with {needle:?} on kestrel's stderr ({e:?}, {limit:?}); it said:\n{}",
                    self.stderr
                ),
            }
        }
    }

    /// Waits (at most [`EXIT_WAIT`]) for kestrel to exit by itself; its status and the whole
    /// of its stderr.
    fn exit(mut self) -> (ExitStatus, String, TempDir) {
        let start = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if start.elapsed() > EXIT_WAIT {
                let _ = self.child.kill();
                let _ = self.child.wait();
                self.drain(Duration::from_secs(2));
                panic!(
                    "kestrel sitl did not exit within {EXIT_WAIT:?}; killed. Its stderr:\n{}",
                    self.stderr
                );
            }
            // a bounded poll on the process's exit
            std::thread::sleep(Duration::from_millis(20));
        };
        // the rest of its stderr: its pipe ends with kestrel (and with a plant that outlived
        // it, which the bound covers)
        self.drain(Duration::from_secs(10));
        let logs = self.logs.take().expect("taken once");
        (status, std::mem::take(&mut self.stderr), logs)
    }

    fn drain(&mut self, limit: Duration) {
        let end = Instant::now() + limit;
        loop {
            match self
                .lines
                .recv_timeout(end.saturating_duration_since(Instant::now()))
            {
                Ok(line) => {
                    self.stderr.push_str(&line);
                    self.stderr.push('\n');
                }
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return,
            }
        }
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The telemetry logs a run left in its folder.
fn tlogs(logs: &TempDir) -> Vec<std::path::PathBuf> {
    std::fs::read_dir(logs.join("tlogs"))
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default()
}

/// The last line of `text`.
fn last_line(text: &str) -> &str {
    text.trim_end().lines().last().unwrap_or("")
}

/// `kestrel sitl ARGS` exits 2 with `message` as its last line, leaving no telemetry log.
fn refused(instance: u16, sysid: Option<u8>, args: &[&str], message: &str) {
    let (status, stderr, logs) = Sitl::start(instance, sysid, None, args).exit();
    assert_eq!(status.code(), Some(2), "{args:?}: {stderr}");
    assert_eq!(
        last_line(&stderr),
        format!("kestrel: {message}"),
        "{args:?}"
    );
    assert_eq!(tlogs(&logs), Vec::<std::path::PathBuf>::new(), "{args:?}");
}

#[test]
fn a_speed_of_zero_is_refused_before_anything_starts() {
    refused(
        801,
        Some(200),
        &["--speed", "0", "--duration", "5"],
        "--speed must be a positive number or max, got 0",
    );
}

#[test]
fn a_negative_speed_is_a_value_refused_not_a_flag_unknown() {
    refused(
        802,
        Some(200),
        &["--speed", "-1", "--duration", "5"],
        "--speed must be a positive number or max, got -1",
    );
}

#[test]
fn every_bad_speed_and_duration_is_refused_with_its_own_line() {
    for (args, message) in [
        (
            ["--speed", "abc", "--duration", "5"],
            "--speed must be a positive number or max, got abc",
        ),
        (
            ["--speed", "nan", "--duration", "5"],
            "--speed must be a positive number or max, got nan",
        ),
        (
            ["--speed", "1e9", "--duration", "5"],
            "--speed must be at most 10000 or max, got 1e9",
        ),
        (
            ["--speed", "inf", "--duration", "5"],
            "--speed must be at most 10000 or max, got inf",
        ),
        (
            ["--speed", "max", "--duration", "nan"],
            "--duration must be a positive number of seconds, got nan",
        ),
    ] {
        refused(803, Some(200), &args, message);
    }
}

#[test]
fn a_flag_the_plant_refuses_is_a_usage_error_with_the_plant_s_words() {
    refused(
        804,
        Some(200),
        &["--speed", "max", "--duration", "5", "--", "--no-such-flag"],
        "firmware-sim refused its flags: unexpected argument '--no-such-flag' found",
    );
}

#[test]
fn a_truth_log_that_cannot_be_written_fails_the_run_with_the_plant_s_words() {
    // a folder that is not there: refused by kestrel itself, before anything starts
    refused(
        805,
        Some(200),
        &[
            "--speed",
            "max",
            "--duration",
            "5",
            "--truth-log",
            "/nonexistent-kestrel-dir/truth.csv",
        ],
        "--truth-log /nonexistent-kestrel-dir/truth.csv: there is no folder \
         /nonexistent-kestrel-dir",
    );
    // a folder where no file can be created (also as root): the plant's own message
    let path = "/proc/kestrel-sitl-exit-truth.csv";
    let (status, stderr, logs) = Sitl::start(
        805,
        Some(200),
        None,
        &["--speed", "max", "--duration", "5", "--truth-log", path],
    )
    .exit();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert!(
        last_line(&stderr).starts_with(&format!(
            "kestrel: firmware-sim failed (exit status 1): cannot write the truth log {path}: "
        )),
        "{stderr}"
    );
    assert!(
        stderr.contains(&format!("firmware-sim: cannot write the truth log {path}")),
        "the plant's own line is passed on: {stderr}"
    );
    assert_eq!(tlogs(&logs), Vec::<std::path::PathBuf>::new(), "{stderr}");
}

/// The children of process `pid` (every thread's).
fn children(pid: u32) -> Vec<u32> {
    let mut found = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))
        .into_iter()
        .flatten()
    {
        let Ok(task) = task else { continue };
        let text = std::fs::read_to_string(task.path().join("children")).unwrap_or_default();
        found.extend(
            text.split_whitespace()
                .filter_map(|p| p.parse::<u32>().ok()),
        );
    }
    found
}

#[test]
fn a_plant_killed_in_flight_makes_sitl_fail_naming_the_signal() {
    // paced, for longer than the test: the plant is killed while both run
    let mut sitl = Sitl::start(806, Some(200), None, &["--speed", "1", "--duration", "300"]);
    sitl.wait_line("firmware-sim: first answer at", Duration::from_secs(30));
    // the plant: kestrel's child, the one it names
    let plant = children(sitl.child.id())
        .into_iter()
        .find(|pid| sitl.stderr.contains(&format!("plant pid {pid} ")))
        .unwrap_or_else(|| {
            panic!(
                "no child of kestrel is the plant it names:\n{}",
                sitl.stderr
            )
        });
    // SAFETY: a signal to a process this test started (kestrel's child, alive: just listed)
    assert_eq!(unsafe { libc::kill(plant as i32, libc::SIGKILL) }, 0);
    let (status, stderr, logs) = sitl.exit();
    assert_eq!(status.code(), Some(1), "{stderr}");
    assert_eq!(
        last_line(&stderr),
        "kestrel: firmware-sim was killed by signal 9 (SIGKILL)"
    );
    // the run had started: its telemetry log is kept
    assert_eq!(tlogs(&logs).len(), 1, "{stderr}");
}

#[test]
fn instances_0_to_253_have_system_ids_1_to_254_and_above_need_a_sysid() {
    // 253: system id 254, heard on the ground station's port
    let port = free_port();
    let mut gcs = Gcs::new(port);
    let sitl = Sitl::start(
        253,
        None,
        Some(port),
        &["--speed", "1", "--duration", "300", "--truth-addr", "none"],
    );
    let start = Instant::now();
    while gcs.autopilot.is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "nothing heard from --instance 253"
        );
        gcs.poll();
    }
    assert_eq!(gcs.system_id, 254);
    drop(sitl);
    // 254 needs --sysid, and runs with one
    refused(
        254,
        None,
        &["--speed", "max", "--duration", "1"],
        "--instance 254 needs --sysid (or MAV_SYS_ID in --params): the system id, instance + \
         1, must be at most 254",
    );
    let (status, stderr, _) =
        Sitl::start(254, Some(201), None, &["--speed", "max", "--duration", "1"]).exit();
    assert!(status.success(), "{stderr}");
    // the port plan's limit: 840 instances, each with ports of its own
    refused(
        840,
        Some(201),
        &["--speed", "max", "--duration", "1"],
        "--instance must be at most 839 (the port plan has 840 ports of each kind), got 840",
    );
}
