//! `kestrel`: the autopilot process, and `kestrel sitl`, which starts the plant beside it.
//! Thin shell: the command line parsed, Ctrl-C caught, the command dispatched (`kestrel::run`,
//! `kestrel::sitl`) and its failure turned into an exit status.

use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use clap::{Parser, Subcommand};
use kestrel::run::{build_autopilot, init_logging, lqr_json, AutopilotArgs, Failure};
use kestrel::sitl::SitlArgs;

/// Kestrel: a SITL quadrotor autopilot that ground stations fly as they fly PX4.
#[derive(Parser, Debug)]
#[command(name = "kestrel", version)]
struct Cli {
    #[command(subcommand)]
    command: Option<Cmd>,
    #[command(flatten)]
    autopilot: AutopilotArgs,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run the autopilot against a simulator that is already running (the default).
    Run,
    /// Start firmware-sim and the autopilot as two processes; Ctrl-C stops both.
    Sitl(SitlArgs),
    /// Print the parameter table as Markdown (docs/PARAMS.md).
    Params,
    /// Print the LQ-servo design (A, B, Q, R, P, K) as JSON.
    Lqr,
    /// Print the ports of --instance (the port plan, with the flags' addresses) as JSON.
    Ports,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(cli.autopilot.verbose);
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed)) {
        eprintln!("kestrel: cannot install the Ctrl-C handler: {e}");
        return ExitCode::from(1);
    }
    let result = match &cli.command {
        None | Some(Cmd::Run) => kestrel::run::run(&cli.autopilot, stop),
        Some(Cmd::Sitl(s)) => kestrel::sitl::sitl(&cli.autopilot, s, stop),
        Some(Cmd::Params) => {
            print!("{}", kestrel::params::markdown());
            Ok(())
        }
        Some(Cmd::Lqr) => build_autopilot(&cli.autopilot)
            .map_err(Failure::Usage)
            .and_then(|(ap, _)| lqr_json(&ap).map_err(Failure::Run)),
        Some(Cmd::Ports) => kestrel::run::print_ports(&cli.autopilot),
    };
    // 0: a clean stop; 1: a failure while running; 2: a usage error (README, Exit statuses)
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(failure) => {
            eprintln!("kestrel: {}", failure.message());
            ExitCode::from(failure.code())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("kestrel").chain(args.iter().copied()))
    }

    fn sitl_of(cli: &Cli) -> &SitlArgs {
        match &cli.command {
            Some(Cmd::Sitl(s)) => s,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_negative_number_is_a_value_not_a_flag() {
        let cli = parse(&["sitl", "--speed", "-1", "--duration", "-2"]).unwrap();
        assert_eq!(sitl_of(&cli).speed, "-1");
        assert_eq!(sitl_of(&cli).duration, Some(-2.0));
        // refused by its type, as a value
        let e = parse(&["--instance", "-1"]).unwrap_err();
        assert_eq!(e.kind(), clap::error::ErrorKind::ValueValidation, "{e}");
    }
}
