//! The port plan on the running processes (issue 20, item 5): two SITLs 40 instances apart,
//! side by side on their default ports, never stream into each other's API link (the old plan
//! sent instance i's API telemetry to 14540+i, instance i-40's API port 14580+(i-40)), and each
//! says its plan at start. The plan's disjointness over every instance: src/run/ports.rs.

use std::net::{TcpListener, UdpSocket};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::{bin, Proc, TempDir};
use kestrel::run::PortPlan;

/// The longest a run here may take, of wall time.
const LIMIT: Duration = Duration::from_secs(60);

/// A default port of `plan` that something else holds now (the plant's HIL port, the links'
/// own and the TCP server's), if any.
fn taken(i: u16, plan: &PortPlan) -> Option<String> {
    for (kind, port) in [
        ("HIL", plan.hil),
        ("GCS", plan.gcs_bind),
        ("API", plan.api_bind),
    ] {
        if let Err(e) = UdpSocket::bind(("127.0.0.1", port)) {
            return Some(format!("instance {i}'s {kind} port UDP {port}: {e}"));
        }
    }
    TcpListener::bind(("127.0.0.1", plan.tcp))
        .err()
        .map(|e| format!("instance {i}'s TCP port {}: {e}", plan.tcp))
}

/// `kestrel sitl --instance i` at full speed for `duration` simulated seconds on its default
/// ports, but for its GCS stream (the discard port, not a QGroundControl that may be running).
fn sitl(i: u16, duration: &str, dir: &TempDir) -> Proc {
    let plant = bin("firmware-sim");
    assert!(
        plant.exists(),
        "{} missing: build the workspace",
        plant.display()
    );
    let mut cmd = Command::new(bin("kestrel"));
    // the plant beside kestrel as it is, never a nested cargo build
    cmd.env_remove("CARGO_MANIFEST_DIR").env_remove("CARGO");
    cmd.args(["sitl", "--instance", &i.to_string()])
        .args(["--speed", "max", "--duration", duration])
        .args(["--gcs", "127.0.0.1:9"])
        .arg("--log-dir")
        .arg(dir.join("tlogs"));
    Proc::start(&mut cmd, dir.join(&format!("sitl-{i}.log")))
}

/// Waits (bounded) until `p` exits, its stderr as it left it.
fn wait_exit(p: &mut Proc) -> String {
    let start = Instant::now();
    while p.child.try_wait().unwrap().is_none() {
        assert!(
            start.elapsed() < LIMIT,
            "kestrel sitl did not end within {LIMIT:?}:\n{}",
            p.tail()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::fs::read_to_string(&p.log).unwrap()
}

/// Waits (bounded) for a line of `p`'s stderr containing `needle`.
fn wait_line(p: &mut Proc, needle: &str) {
    let start = Instant::now();
    while !std::fs::read_to_string(&p.log)
        .unwrap_or_default()
        .contains(needle)
    {
        assert!(
            p.child.try_wait().unwrap().is_none(),
            "kestrel sitl ended before {needle:?}:\n{}",
            p.tail()
        );
        assert!(
            start.elapsed() < LIMIT,
            "no {needle:?} within {LIMIT:?}:\n{}",
            p.tail()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The datagrams a link received, from the summary's `  NAME link  N datagrams; ...`.
fn received(stderr: &str, link: &str) -> u64 {
    let line = stderr
        .lines()
        .find(|l| l.trim_start().starts_with(&format!("{link} link ")) && l.contains("datagrams"))
        .unwrap_or_else(|| panic!("no {link} link summary:\n{stderr}"));
    line.split_whitespace().nth(2).unwrap().parse().unwrap()
}

/// The plan line `kestrel sitl` prints at start, as it should read for instance i.
fn plan_line(i: u16) -> String {
    let p = PortPlan::for_instance(i).unwrap();
    format!(
        "sitl: ports of instance {i}: HIL 127.0.0.1:{}, GCS 127.0.0.1:{} -> 127.0.0.1:9, \
         API 127.0.0.1:{} -> 127.0.0.1:{}, TCP 127.0.0.1:{}, truth -> 127.0.0.1:{}",
        p.hil, p.gcs_bind, p.api_bind, p.api_target, p.tcp, p.truth
    )
}

#[test]
fn two_instances_40_apart_on_their_default_ports_never_stream_into_each_other() {
    // 201 and 241 (system ids 202 and 242): above the instances the suite and the tools pick
    let (a, b) = (201, 241);
    for i in [a, b] {
        if let Some(why) = taken(i, &PortPlan::for_instance(i).unwrap()) {
            eprintln!("SKIPPED: a default port is taken ({why}); the test needs them free");
            return;
        }
    }
    let dir = TempDir::new("ports");
    // a runs until b has run its course beside it: side by side for all of b's run
    let mut first = sitl(a, "100000", &dir);
    wait_line(&mut first, "first answer at");
    let mut second = sitl(b, "10", &dir);
    let second_said = wait_exit(&mut second);
    assert!(
        first.child.try_wait().unwrap().is_none(),
        "instance {a} ended before {b} did:\n{}",
        first.tail()
    );
    // SAFETY: a signal to the child this test started, still running (just checked)
    assert_eq!(
        unsafe { libc::kill(first.child.id() as i32, libc::SIGINT) },
        0
    );
    let first_said = wait_exit(&mut first);
    for (i, said) in [(a, &first_said), (b, &second_said)] {
        assert!(said.contains("kestrel summary"), "instance {i}:\n{said}");
        // nobody else talks to the API links: every datagram there would be the other's
        assert_eq!(
            received(said, "api"),
            0,
            "instance {i}'s API link heard the other instance:\n{said}"
        );
        assert!(said.contains(&plan_line(i)), "instance {i}'s plan:\n{said}");
    }
}

#[test]
fn kestrel_says_its_ports_and_instance_10_streams_to_mavsdk_not_to_qgroundcontrol() {
    let out = Command::new(bin("kestrel"))
        .args(["ports", "--instance", "10"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let json = String::from_utf8(out.stdout).unwrap();
    assert!(
        json.contains("\"api_target\": \"127.0.0.1:15550\""),
        "{json}"
    );
    assert!(
        json.contains("\"gcs_target\": \"127.0.0.1:14550\""),
        "{json}"
    );
    // instance 9, PX4's last: MAVSDK's 14540+i as before
    let out = Command::new(bin("kestrel"))
        .args(["ports", "--instance", "9"])
        .output()
        .unwrap();
    let json = String::from_utf8(out.stdout).unwrap();
    assert!(
        json.contains("\"api_target\": \"127.0.0.1:14549\""),
        "{json}"
    );
    // `kestrel` alone says its links' plan at start (before it opens them: its own binds here)
    let dir = TempDir::new("ports-run");
    let mut run = Proc::start(
        Command::new(bin("kestrel"))
            .args([
                "--instance",
                "10",
                "--hil",
                "127.0.0.1:9",
                "--gcs",
                "127.0.0.1:9",
            ])
            .args(["--gcs-bind", "127.0.0.1:0", "--api-bind", "127.0.0.1:0"])
            .args(["--tcp-gcs", "none", "--log-dir"])
            .arg(dir.join("tlogs")),
        dir.join("run.log"),
    );
    wait_line(
        &mut run,
        "ports of instance 10: HIL 127.0.0.1:9, GCS 127.0.0.1:0 -> 127.0.0.1:9, \
         API 127.0.0.1:0 -> 127.0.0.1:15550, TCP none",
    );
}
