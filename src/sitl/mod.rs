//! `kestrel sitl`: the plant (firmware-sim) found or built, placed, started beside the
//! autopilot and supervised, as two processes that Ctrl-C stops together.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

mod args;
mod find;
mod placement;
mod plant_exit;
mod spawn;
mod supervise;

use args::check_sitl_args;
pub use args::{HilTransport, SitlArgs};
use find::find_plant;
use placement::{pin_to, placement, Placement};
use supervise::run_sitl;

use crate::run::{
    build_autopilot, check_args, discard_unused_tlog, AutopilotArgs, Failure, RunInfo,
};

/// `kestrel sitl`: the flags checked, the plant started beside the autopilot, both run until
/// Ctrl-C, the plant's end (--duration) or a failure of either.
pub fn sitl(args: &AutopilotArgs, sitl: &SitlArgs, stop: Arc<AtomicBool>) -> Result<(), Failure> {
    // check our own configuration, and what we hand the plant, before starting anything
    check_args(args).map_err(Failure::Usage)?;
    check_sitl_args(args, sitl).map_err(Failure::Usage)?;
    build_autopilot(args).map_err(Failure::Usage)?;
    let shm_wanted = sitl.hil_transport == HilTransport::Shm;
    let Placement { cpu, spin_us } =
        placement(&sitl.pin, &sitl.speed, shm_wanted, args.spin_us).map_err(Failure::Usage)?;
    let plant = find_plant().map_err(Failure::Run)?;
    if let Some(cpu) = cpu {
        pin_to(cpu).map_err(Failure::Usage)?;
    }
    let mut info = RunInfo::default();
    let result = run_sitl(args, sitl, stop, &plant, spin_us, &mut info);
    if result.is_err() {
        discard_unused_tlog(&info);
    }
    result
}
