//! `kestrel` (run): the autopilot process against a simulator that is already running, and
//! what `kestrel sitl` shares with it: the flags, the autopilot they describe, its wiring to
//! the links and the simulator, the console's log and the exit statuses.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

mod args;
mod configure;
mod failure;
mod logging;
mod lqr;
pub mod ports;
mod wiring;

pub(crate) use args::check_args;
pub use args::AutopilotArgs;
pub use configure::build_autopilot;
pub use failure::Failure;
pub use logging::init_logging;
pub use lqr::lqr_json;
pub use ports::{print_ports, Addresses, PortPlan};
pub(crate) use wiring::{discard_unused_tlog, run_autopilot, HilLink, RunInfo};

/// `kestrel` (run): the autopilot against a simulator already running.
pub fn run(args: &AutopilotArgs, stop: Arc<AtomicBool>) -> Result<(), Failure> {
    check_args(args).map_err(Failure::Usage)?;
    build_autopilot(args).map_err(Failure::Usage)?;
    // the links' ports and the simulator's, as the plan and the flags give them
    let ports = Addresses::of(args).map_err(Failure::Usage)?;
    log::info!("{}", ports.describe(None));
    let spin = std::time::Duration::from_micros(args.spin_us.unwrap_or(0));
    let mut info = RunInfo::default();
    let result = run_autopilot(
        args,
        stop,
        HilLink {
            spin,
            ..Default::default()
        },
        &mut info,
    )
    .map_err(Failure::Run);
    if result.is_err() {
        discard_unused_tlog(&info);
    }
    result
}
