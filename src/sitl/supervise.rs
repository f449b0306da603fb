//! The two processes of `sitl`, started and awaited: the simulator link prepared, the plant
//! spawned and watched, the autopilot run beside it, and whichever ends first stopping the
//! other.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use super::plant_exit::{plant_failure, relay_plant_stderr};
use super::spawn::{spawn_plant, truth_addr};
use super::{HilTransport, SitlArgs};
use crate::link::shm::{ShmTransport, ShmWaker, Side};
use crate::link::transport::{Transport, UdpTransport};
use crate::run::{run_autopilot, Addresses, AutopilotArgs, Failure, HilLink, RunInfo};

/// What ended first in `sitl`.
enum Ended {
    Plant(std::io::Result<std::process::ExitStatus>),
    Autopilot,
}

/// The two processes of `sitl`, started and awaited.
pub(super) fn run_sitl(
    args: &AutopilotArgs,
    sitl: &SitlArgs,
    stop: Arc<AtomicBool>,
    plant: &Path,
    spin_us: u64,
    info: &mut RunInfo,
) -> Result<(), Failure> {
    // every port of this run, from the plan unless a flag gave it, said before anything opens
    let ports = Addresses::of(args).map_err(Failure::Usage)?;
    log::info!("sitl: {}", ports.describe(Some(&truth_addr(&ports, sitl))));
    // on one CPU the transports do not spin (UdpTransport::set_spin; shared memory spins only
    // while the peer posts from another CPU)
    // UDP: our end of the simulator link is bound first and the plant told to send there, so
    // that neither waits for the other's first datagram
    let shm_path =
        (sitl.hil_transport == HilTransport::Shm).then(|| ShmTransport::fresh_path(args.instance));
    let shm = match &shm_path {
        Some(path) => Some(
            ShmTransport::create(path, Side::Autopilot)
                .map_err(|e| Failure::Run(format!("cannot create {}: {e}", path.display())))?,
        ),
        None => None,
    };
    let shm_waker: Option<ShmWaker> = shm.as_ref().map(|t| t.waker());
    let bound = if args.tcp || shm.is_some() {
        None
    } else {
        Some(
            UdpTransport::bind("127.0.0.1:0".parse().expect("literal"))
                .map_err(|e| Failure::Run(format!("cannot open the simulator link: {e}")))?,
        )
    };
    let ours = bound.as_ref().map(|t| t.local_addr());
    let mut child =
        spawn_plant(plant, args, sitl, ours, shm_path.as_deref(), spin_us).map_err(Failure::Run)?;
    let pid = child.id();
    // the plant's stderr comes through us: copied as it comes, and its last word kept
    let plant_said = child.stderr.take().map(relay_plant_stderr);
    let plant_said = match plant_said {
        Some(Ok(rx)) => Some(rx),
        Some(Err(e)) => {
            log::warn!("sitl: the plant's stderr is not read: {e}");
            None
        }
        None => None,
    };
    log::info!(
        "sitl: plant pid {pid} ({}); ground stations: UDP {} (QGroundControl listens there) or TCP {}, MAVSDK UDP {}",
        plant.display(),
        ports.gcs_target,
        ports.tcp.map_or("none".to_string(), |a| a.to_string()),
        ports.api_target
    );
    let (ended_tx, ended) = std::sync::mpsc::channel();
    let plant_tx = ended_tx.clone();
    std::thread::Builder::new()
        .name("plant-wait".into())
        .spawn(move || {
            let _ = plant_tx.send(Ended::Plant(child.wait()));
        })
        .map_err(|e| Failure::Run(format!("cannot watch the plant: {e}")))?;
    let hil_link = HilLink {
        bound,
        shm,
        spin: std::time::Duration::from_micros(spin_us),
    };
    // the plant's end, and whether we were stopping already (Ctrl-C reaches it too)
    let mut plant_status = None;
    let result = std::thread::scope(|scope| {
        let autopilot = scope.spawn(|| {
            // sent when the autopilot returns and when it panics alike: otherwise the wait
            // below would last as long as the plant, which in lockstep waits for it forever
            struct SaysEnded<'a>(&'a std::sync::mpsc::Sender<Ended>);
            impl Drop for SaysEnded<'_> {
                fn drop(&mut self) {
                    let _ = self.0.send(Ended::Autopilot);
                }
            }
            let _ended = SaysEnded(&ended_tx);
            run_autopilot(args, stop.clone(), hil_link, info)
        });
        // stop when the plant ends (a --duration ran out, or it failed): at once, waking the
        // control loop from its wait with an empty datagram
        if let Ok(Ended::Plant(status)) = ended.recv() {
            let stopping = stop.swap(true, Ordering::SeqCst);
            if let (Some(addr), Ok(sock)) = (ours, std::net::UdpSocket::bind("127.0.0.1:0")) {
                let _ = sock.send_to(&[], addr);
            }
            if let Some(w) = &shm_waker {
                w.wake();
            }
            plant_status = Some((status, stopping));
        }
        autopilot
            .join()
            .unwrap_or_else(|_| Err("the autopilot thread panicked".into()))
    });
    let result = result.map_err(Failure::Run);
    // what the plant said, once its stderr has ended (it has exited, or is about to)
    let plant_said = |wait: std::time::Duration| {
        plant_said
            .as_ref()
            .and_then(|rx| rx.recv_timeout(wait).ok())
            .flatten()
    };
    if let Some((status, stopping)) = plant_status {
        let said = plant_said(std::time::Duration::from_secs(2));
        return match plant_failure(&status, said) {
            // a plant that fails on its own ends the run with its failure; one that ends as we
            // stop (Ctrl-C reached it too) does not
            Some(failure) if !stopping => Err(failure),
            _ => result,
        };
    }
    // the autopilot stopped first (Ctrl-C reached the plant too: same process group); give
    // the plant a moment to print its summary
    unsafe {
        libc::kill(pid as i32, libc::SIGINT);
    }
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
    let mut plant_ended = false;
    while let Some(left) = deadline.checked_duration_since(std::time::Instant::now()) {
        if let Ok(Ended::Plant(_)) = ended.recv_timeout(left) {
            plant_ended = true;
            break;
        }
    }
    if !plant_ended {
        unsafe {
            libc::kill(pid as i32, libc::SIGKILL);
        }
        let _ = ended.recv_timeout(std::time::Duration::from_secs(2));
    }
    // its last lines (the summary) copied before we exit
    plant_said(std::time::Duration::from_secs(1));
    result
}
