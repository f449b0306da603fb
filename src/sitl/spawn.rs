//! Starting the plant: the flags `sitl` hands it, its stderr through us, and its death with
//! ours (the parent-death signal).

use std::net::SocketAddr;
use std::path::Path;
use std::process::{Child, Command, Stdio};

use super::SitlArgs;
use crate::run::{Addresses, AutopilotArgs};

/// Where the plant streams ground truth: `--truth-addr` (an address or none), else the plan's.
pub(super) fn truth_addr(ports: &Addresses, sitl: &SitlArgs) -> String {
    sitl.truth_addr
        .clone()
        .unwrap_or_else(|| ports.truth.to_string())
}

/// Starts the plant with the flags that make it `sitl`'s: its HIL address, speed, seed and
/// truth stream, the simulator link (`peer`: our bound UDP end; `shm`: the mapping), the spin
/// and what `sitl` passes on.
pub(super) fn spawn_plant(
    plant: &Path,
    args: &AutopilotArgs,
    sitl: &SitlArgs,
    peer: Option<SocketAddr>,
    shm: Option<&Path>,
    spin_us: u64,
) -> Result<Child, String> {
    // the plant's ports from the plan, unless a flag gave them (src/run/ports.rs)
    let ports = Addresses::of(args)?;
    let hil = ports.hil;
    let truth = truth_addr(&ports, sitl);
    let mut cmd = Command::new(plant);
    cmd.args([
        "--bind",
        &hil.to_string(),
        "--speed",
        &sitl.speed,
        "--seed",
        &sitl.seed.to_string(),
        "--truth-addr",
        &truth,
    ]);
    if args.tcp {
        cmd.arg("--tcp");
    }
    if let Some(p) = peer {
        cmd.arg("--peer").arg(p.to_string());
    }
    if let Some(p) = shm {
        cmd.arg("--shm").arg(p);
    }
    cmd.arg("--spin-us").arg(spin_us.to_string());
    if let Some(v) = &args.vehicle {
        cmd.arg("--vehicle").arg(v);
    }
    if let Some(s) = &sitl.scenario {
        cmd.arg("--scenario").arg(s);
    }
    if let Some(l) = &sitl.truth_log {
        cmd.arg("--truth-log").arg(l);
    }
    if let Some(d) = sitl.duration {
        cmd.arg("--duration").arg(d.to_string());
    }
    cmd.args(&sitl.plant_args);
    // through us: its last word is what `sitl` says when it fails
    cmd.stderr(Stdio::piped());
    // the plant dies with us, even if we are killed (the signal is tied to this thread, the
    // main one, which lives as long as the run)
    #[cfg(target_os = "linux")]
    unsafe {
        use std::os::unix::process::CommandExt;
        let parent = libc::getpid();
        cmd.pre_exec(move || {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            // killed between fork and prctl: the signal will never come, so do not start
            if libc::getppid() != parent {
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        });
    }
    cmd.spawn()
        .map_err(|e| format!("cannot start {}: {e}", plant.display()))
}
