//! The flags of `kestrel sitl` (what it hands the plant and understands itself), and their
//! checks before anything starts.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use clap::Args;

use crate::run::AutopilotArgs;

/// The simulator link between the two processes (`--hil-transport`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum HilTransport {
    Udp,
    Shm,
}

/// `kestrel sitl`'s own flags: what it hands the plant, and where the pair runs.
#[derive(Args, Debug, Clone)]
pub struct SitlArgs {
    /// Simulated seconds per wall second (above 0, at most 10000), or "max".
    #[arg(
        long,
        default_value = "1",
        value_name = "FACTOR|max",
        allow_negative_numbers = true
    )]
    pub speed: String,
    /// Seed of the plant's noise and turbulence.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub seed: u64,
    /// Scenario TOML for the plant.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Truth log (CSV) the plant writes (its folder must exist).
    #[arg(long, value_name = "FILE")]
    pub truth_log: Option<PathBuf>,
    /// Where the plant streams ground truth ("none" to stop it).
    #[arg(long, value_name = "ADDR|none")]
    pub truth_addr: Option<String>,
    /// Stop after this many simulated seconds.
    #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// Run both processes, and all their threads, on one CPU (lockstep then hands the core back
    /// and forth instead of waking the other process on another core): a CPU number, "auto"
    /// (the default: at `--speed max`, the CPU after the one its caller last ran on, so that a
    /// watching script keeps its own; paced, none) or "none" (over shared memory, unpinned,
    /// receives spin up to 50 µs while the peer is on another CPU).
    #[arg(long, default_value = "auto", value_name = "CPU|auto|none")]
    pub pin: String,
    /// The simulator link between the two processes: "udp" (PX4's simulator protocol over
    /// loopback, the default) or "shm" (the same MAVLink frames through shared memory: faster
    /// lockstep and fewer wake-ups; both processes on this host).
    #[arg(long, default_value = "udp", value_name = "udp|shm")]
    pub hil_transport: HilTransport,
    /// Extra flags for firmware-sim, after `--`.
    #[arg(last = true)]
    pub plant_args: Vec<String>,
}

/// The largest speed factor the plant takes (firmware-sim's `Speed`).
const MAX_SPEED: f64 = 10_000.0;

/// `--speed`: a factor in (0, MAX_SPEED], or "max".
fn check_speed(speed: &str) -> Result<(), String> {
    if speed == "max" {
        return Ok(());
    }
    match speed.parse::<f64>() {
        Ok(f) if f > 0.0 && f <= MAX_SPEED => Ok(()),
        Ok(f) if f > MAX_SPEED => Err(format!(
            "--speed must be at most {MAX_SPEED} or max, got {speed}"
        )),
        _ => Err(format!(
            "--speed must be a positive number or max, got {speed}"
        )),
    }
}

/// What `sitl` hands the plant and understands itself, checked before anything starts (the
/// plant checks them again, and the rest).
pub(super) fn check_sitl_args(args: &AutopilotArgs, sitl: &SitlArgs) -> Result<(), String> {
    check_speed(&sitl.speed)?;
    if let Some(d) = sitl.duration {
        if !(d.is_finite() && d > 0.0) {
            let d = if d.is_nan() {
                "nan".into()
            } else {
                d.to_string()
            };
            return Err(format!(
                "--duration must be a positive number of seconds, got {d}"
            ));
        }
    }
    match sitl.truth_addr.as_deref() {
        None | Some("none") => {}
        Some(a) => {
            a.parse::<SocketAddr>()
                .map_err(|_| format!("--truth-addr must be host:port or none, got {a}"))?;
        }
    }
    if let Some(log) = &sitl.truth_log {
        let dir = log
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if log.is_dir() {
            return Err(format!("--truth-log {} is a folder", log.display()));
        }
        if !dir.is_dir() {
            return Err(format!(
                "--truth-log {}: there is no folder {}",
                log.display(),
                dir.display()
            ));
        }
    }
    if args.tcp && sitl.hil_transport == HilTransport::Shm {
        return Err("--tcp and --hil-transport shm exclude each other".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    /// `kestrel sitl`'s command line, shaped as the binary's.
    #[derive(Parser, Debug)]
    struct Cli {
        #[command(subcommand)]
        command: Cmd,
        #[command(flatten)]
        autopilot: AutopilotArgs,
    }

    #[derive(clap::Subcommand, Debug)]
    enum Cmd {
        Sitl(SitlArgs),
    }

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("kestrel").chain(args.iter().copied()))
    }

    #[test]
    fn sitl_checks_what_it_hands_the_plant() {
        let check = |args: &[&str]| {
            let cli = parse(&[&["sitl"], args].concat()).expect("clap takes it");
            let Cmd::Sitl(sitl) = &cli.command;
            check_sitl_args(&cli.autopilot, sitl)
        };
        for speed in ["max", "1", "0.5", "10000"] {
            assert_eq!(check(&["--speed", speed]), Ok(()), "{speed}");
        }
        for speed in ["0", "-1", "abc", "nan", "", "-0"] {
            assert_eq!(
                check(&["--speed", speed]),
                Err(format!(
                    "--speed must be a positive number or max, got {speed}"
                ))
            );
        }
        for speed in ["1e9", "inf", "10001"] {
            assert!(check(&["--speed", speed])
                .unwrap_err()
                .contains("at most 10000"));
        }
        for d in ["nan", "-1", "0", "inf"] {
            assert_eq!(
                check(&["--duration", d]),
                Err(format!(
                    "--duration must be a positive number of seconds, got {d}"
                ))
            );
        }
        assert!(check(&["--truth-addr", "nowhere"]).is_err());
        assert_eq!(check(&["--truth-addr", "none"]), Ok(()));
        assert!(check(&["--truth-log", "/nonexistent-kestrel/t.csv"])
            .unwrap_err()
            .contains("no folder /nonexistent-kestrel"));
        assert_eq!(check(&["--truth-log", "t.csv"]), Ok(()));
        assert!(check(&["--tcp", "--hil-transport", "shm"]).is_err());
    }
}
