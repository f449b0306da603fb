//! The flags both commands share (the autopilot's), and the checks the autopilot's own do not
//! make; the ports an instance uses are the port plan's (`ports.rs`).

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Args;

/// The autopilot's flags, which both commands share (global: before or after the command).
#[derive(Args, Debug, Clone)]
pub struct AutopilotArgs {
    /// Instance i: its ports from the port plan (docs/PORTS-AND-MESSAGES.md) and the system id
    /// i + 1: 0-253; up to 839 (the plan's last) with --sysid or MAV_SYS_ID from --params.
    #[arg(
        long,
        default_value_t = 0,
        global = true,
        allow_negative_numbers = true
    )]
    pub instance: u16,
    /// MAVLink system id (1-254); default: MAV_SYS_ID from --params, else instance + 1.
    #[arg(long, value_name = "ID", global = true, allow_negative_numbers = true)]
    pub sysid: Option<u8>,
    /// The simulator's HIL address (default 127.0.0.1:4560+i).
    #[arg(long, value_name = "ADDR", global = true)]
    pub hil: Option<SocketAddr>,
    /// Connect to the simulator over TCP, as PX4 does, instead of UDP.
    #[arg(long, global = true)]
    pub tcp: bool,
    /// Where the GCS stream goes (default 127.0.0.1:14550, QGroundControl's port, for every
    /// instance).
    #[arg(long, value_name = "ADDR", global = true)]
    pub gcs: Option<SocketAddr>,
    /// Where the API/offboard stream goes (default MAVSDK's port: 127.0.0.1:14540+i for i < 10,
    /// else 127.0.0.1:15540+i).
    #[arg(long, value_name = "ADDR", global = true)]
    pub api: Option<SocketAddr>,
    /// Local address of the GCS link (default 127.0.0.1:18570+i).
    #[arg(long, value_name = "ADDR", global = true)]
    pub gcs_bind: Option<SocketAddr>,
    /// Local address of the API link (default 127.0.0.1:14580+i).
    #[arg(long, value_name = "ADDR", global = true)]
    pub api_bind: Option<SocketAddr>,
    /// The ground stations' TCP server (QGC, MAVProxy: tcp:127.0.0.1:5760); default
    /// 127.0.0.1:5760+i, "none" for no TCP link.
    #[arg(long, value_name = "ADDR|none", global = true)]
    pub tcp_gcs: Option<String>,
    /// Where each run's telemetry log of the ground-station links (.tlog) is written.
    #[arg(long, default_value = "logs", value_name = "DIR", global = true)]
    pub log_dir: PathBuf,
    /// Vehicle TOML file (default: the thesis's DraganFlyer); the plant gets the same one.
    #[arg(long, value_name = "FILE", global = true)]
    pub vehicle: Option<PathBuf>,
    /// Parameter file: loaded at start, saved on every accepted change.
    #[arg(long, value_name = "FILE", global = true)]
    pub params: Option<PathBuf>,
    /// Controller (sets KES_CTRL): pid or lqr.
    #[arg(long, value_name = "pid|lqr", global = true)]
    pub controller: Option<String>,
    /// Fly on ground truth instead of the estimator (sets KES_EST_SRC = 1).
    #[arg(long, global = true)]
    pub truth: bool,
    /// Loop rate the LQR is first designed for, Hz (redesigned for the plant's actual rate).
    #[arg(
        long,
        default_value_t = 250.0,
        value_name = "HZ",
        global = true,
        allow_negative_numbers = true
    )]
    pub rate: f64,
    /// Hold the simulation after its first step until a ground station releases it with
    /// KES_CMD_SIM_HOLD (deterministic scripted runs: nothing moves before the script is ready).
    #[arg(long, global = true)]
    pub start_held: bool,
    /// Scripts may hold this simulation with KES_CMD_SIM_HOLD (implied by --start-held);
    /// without either, a hold is DENIED: any process on the host could freeze it.
    #[arg(long, global = true)]
    pub allow_sim_hold: bool,
    /// Unpaced lockstep: how long a receive on the simulator link may busy-poll before it
    /// blocks, µs (adapted to how soon the answers come, never longer; `sitl` passes it to the
    /// plant too). Default 0, but 50 over shared memory with `--pin none`; on one CPU it is
    /// never used (README, Performance).
    #[arg(long, value_name = "US", global = true, allow_negative_numbers = true)]
    pub spin_us: Option<u64>,
    /// MAVLink 2 signing on every ground-station link: the 32-byte secret as 64 hex characters
    /// in FILE (mode 0600: a file group or others may read is refused); outgoing frames are
    /// signed, signed frames checked. SETUP_SIGNING signed with this key replaces it in FILE.
    #[arg(long, value_name = "FILE", global = true)]
    pub signing_key: Option<PathBuf>,
    /// Drop (and count) every message not signed with --signing-key's key, except unsigned
    /// HEARTBEAT and RADIO_STATUS; MAVLink 1 is refused. Without a usable key: no start.
    #[arg(long, global = true)]
    pub require_signing: bool,
    /// More console output (-v debug, -vv trace); RUST_LOG overrides (e.g. RUST_LOG=warn).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
}

/// The flags both commands share that the autopilot's own checks
/// ([`build_autopilot`](super::build_autopilot)) do not see: checked before a socket or a log
/// is opened.
pub(crate) fn check_args(args: &AutopilotArgs) -> Result<(), String> {
    // the instance within the port plan, and --tcp-gcs an address or none
    super::ports::Addresses::of(args)?;
    // a loose, missing or malformed key, or signing required without one: no start
    crate::link::gcs::signing::from_flags(args.signing_key.as_deref(), args.require_signing)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;
    use crate::run::configure::system_id;
    use clap::Parser;

    /// The autopilot's flags, as the binary parses them.
    #[derive(Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        autopilot: AutopilotArgs,
    }

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("kestrel").chain(args.iter().copied()))
    }

    #[test]
    fn the_instance_keeps_the_system_id_and_the_ports_in_range() {
        let id = |args: &[&str]| {
            let cli = parse(args).unwrap();
            check_args(&cli.autopilot)?;
            system_id(&cli.autopilot, &Params::default())
        };
        assert_eq!(id(&["--instance", "0"]), Ok(1));
        assert_eq!(id(&["--instance", "253"]), Ok(254));
        assert!(id(&["--instance", "254"])
            .unwrap_err()
            .contains("needs --sysid"));
        assert_eq!(id(&["--instance", "254", "--sysid", "7"]), Ok(7));
        assert_eq!(id(&["--instance", "839", "--sysid", "7"]), Ok(7));
        assert!(id(&["--instance", "840", "--sysid", "7"])
            .unwrap_err()
            .contains("at most 839"));
        // 65535 + 1 wrapped to system id 0 in a release build
        assert!(id(&["--instance", "65535", "--sysid", "7"]).is_err());
        assert!(id(&["--instance", "65535"]).is_err());
    }
}
