//! `firmware-sim`: the plant process. Thin shell: flags, files, sockets, Ctrl-C.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use clap::Parser;
use firmware_sim::hil::{
    HilConfig, HilSession, Speed, TcpTransport, Transport, TransportKind, UdpTransport,
};
use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::link::shm::{ShmTransport, Side};
use kestrel::model::Vehicle;

/// The Kestrel plant: the seeds' 6-DoF quadrotor with noisy sensors, served over PX4's
/// simulator MAVLink API (HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION out; HIL_ACTUATOR_CONTROLS in).
///
/// A flag given twice takes its last value, so `kestrel sitl --vehicle A -- --vehicle B` flies
/// the autopilot's model A on a plant B (model-mismatch studies).
///
/// Exit status: 0 a clean stop (Ctrl-C, SIGTERM, --duration reached), 1 a failure (a socket
/// or the truth log that cannot be opened), 2 a usage error (a flag or file refused); each
/// failure is one line on stderr, "firmware-sim: ...".
#[derive(Parser, Debug)]
#[command(
    name = "firmware-sim",
    version,
    args_override_self = true,
    // `--speed -1` is a speed refused, not an unknown flag
    allow_negative_numbers = true
)]
struct Cli {
    /// Vehicle TOML file (default: the thesis's DraganFlyer).
    #[arg(long, value_name = "FILE")]
    vehicle: Option<PathBuf>,
    /// Sensor TOML file: noise, biases, rates, home, earth field (default: README's table).
    #[arg(long, value_name = "FILE")]
    sensors: Option<PathBuf>,
    /// Scenario TOML file: initial state, wind, events.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Seed of every random process (sensor noise, biases, turbulence).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Sensor (and lockstep) rate, Hz.
    #[arg(long, default_value_t = 250.0, value_name = "HZ")]
    sensor_rate: f64,
    /// Physics (RK4) rate, Hz; a whole multiple of the sensor rate.
    #[arg(long, default_value_t = 1000.0, value_name = "HZ")]
    physics_rate: f64,
    /// Simulated seconds per wall second, or "max" for unpaced.
    #[arg(long, default_value = "1", value_name = "FACTOR|max")]
    speed: Speed,
    /// Unpaced (`--speed max`): how long a receive may busy-poll for the answer before it
    /// blocks, µs (adapted to how soon the answers come, never longer; only when more than one
    /// CPU is available: on one it would keep the autopilot from answering); 0 never (the
    /// default: on a shared 2-core machine spinning lost to blocking).
    #[arg(long, default_value_t = 0, value_name = "US")]
    spin_us: u64,
    /// Free-running: step on the wall clock without waiting for the autopilot.
    #[arg(long)]
    no_lockstep: bool,
    /// Serve TCP (as PX4's simulators do) instead of UDP.
    #[arg(long)]
    tcp: bool,
    /// Serve the autopilot over the shared-memory mapping it created at this path (`kestrel
    /// sitl --hil-transport shm` does), instead of UDP: the same MAVLink frames, for a plant
    /// and an autopilot on one host.
    #[arg(long, value_name = "PATH", conflicts_with_all = ["tcp", "peer"])]
    shm: Option<PathBuf>,
    /// Address the HIL link listens on.
    #[arg(long, default_value = "127.0.0.1:4560", value_name = "ADDR")]
    bind: SocketAddr,
    /// UDP: serve this autopilot address from the start, speaking first (PX4's UDP mode,
    /// `simulator_mavlink start -u 14560`, waits for the simulator's first datagram).
    #[arg(long, value_name = "ADDR")]
    peer: Option<SocketAddr>,
    /// Where ground truth (HIL_STATE_QUATERNION) is streamed for tools; "none" to stop it.
    #[arg(long, default_value = "127.0.0.1:19410", value_name = "ADDR|none")]
    truth_addr: String,
    /// Ground-truth rate, Hz (0: off until the autopilot asks).
    #[arg(long, default_value_t = 50.0, value_name = "HZ")]
    truth_rate: f64,
    /// Truth log (CSV) path: one row per sensor period, numbers with fixed decimals (time
    /// 1 µs, position 0.1 mm, velocity 0.1 mm/s, quaternion 1e-7, angles 1 µrad, rates 1e-5
    /// rad/s, rotors 0.01 rad/s, wind 1 mm/s; trailing zeros left out). A row is at most 346
    /// bytes, so at the default 250 Hz the log grows by at most 86.5 kB per simulated second
    /// (about 36 kB in flight, 18-28 kB at rest).
    #[arg(long, value_name = "FILE")]
    truth_log: Option<PathBuf>,
    /// Stop after this many simulated seconds.
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// Turn every sensor noise and bias off.
    #[arg(long)]
    no_noise: bool,
    /// Do not send the magnetometer.
    #[arg(long)]
    no_mag: bool,
    /// Do not send the barometer.
    #[arg(long)]
    no_baro: bool,
    /// Do not send GPS.
    #[arg(long)]
    no_gps: bool,
    /// GPS position error: "correlated" (a receiver's: Gauss-Markov bias of
    /// `gps_correlation_time`, 60 s, plus small white noise) or "white" (fix to fix, same σ).
    #[arg(long, default_value = "correlated", value_name = "correlated|white")]
    gps_error: GpsError,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum GpsError {
    Correlated,
    White,
}

fn load_toml<T: serde::de::DeserializeOwned>(path: &PathBuf) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    toml::from_str(&text).map_err(|e| {
        let line = e
            .span()
            .map(|s| text[..s.start].matches('\n').count() + 1)
            .unwrap_or(0);
        format!("{}:{line}: {}", path.display(), e.message())
    })
}

fn build(cli: &Cli) -> Result<(SimConfig, HilConfig), String> {
    let vehicle = match &cli.vehicle {
        Some(p) => Vehicle::load(p).map_err(|e| e.to_string())?,
        None => Vehicle::draganflyer(),
    };
    let mut sensors: SensorConfig = match &cli.sensors {
        Some(p) => load_toml(p)?,
        None => SensorConfig::default(),
    };
    if cli.no_noise {
        sensors = sensors.noiseless();
    }
    if cli.gps_error == GpsError::White {
        sensors = sensors.white_gps();
    }
    let scenario = match &cli.scenario {
        Some(p) => Scenario::load(p).map_err(|e| e.to_string())?,
        None => Scenario::default(),
    };
    let ratio = cli.physics_rate / cli.sensor_rate;
    if !(ratio.is_finite() && ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-9) {
        return Err(format!(
            "--physics-rate {} must be a whole multiple of --sensor-rate {}",
            cli.physics_rate, cli.sensor_rate
        ));
    }
    if let Some(d) = cli.duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(format!(
                "--duration {d}: must be a positive number of seconds"
            ));
        }
    }
    if !(cli.truth_rate.is_finite() && (0.0..=1000.0).contains(&cli.truth_rate)) {
        return Err(format!(
            "--truth-rate {}: must be in [0, 1000] Hz",
            cli.truth_rate
        ));
    }
    let truth_addr =
        match cli.truth_addr.as_str() {
            "none" => None,
            a => Some(a.parse::<SocketAddr>().map_err(|_| {
                format!("--truth-addr '{a}' is not an address (host:port) or 'none'")
            })?),
        };
    if cli.peer.is_some() && cli.tcp {
        return Err("--peer is for UDP: over TCP the autopilot connects to --bind".into());
    }
    let home = sensors.home;
    let sim = SimConfig {
        vehicle,
        sensors,
        seed: cli.seed,
        sensor_rate: cli.sensor_rate,
        physics_substeps: ratio.round() as u32,
        scenario,
    };
    let hil = HilConfig {
        bind: cli.bind,
        transport: if cli.tcp {
            TransportKind::Tcp
        } else if cli.shm.is_some() {
            TransportKind::Shm
        } else {
            TransportKind::Udp
        },
        lockstep: !cli.no_lockstep,
        speed: cli.speed,
        truth_addr,
        truth_rate: cli.truth_rate,
        duration: cli.duration,
        home,
        // over shared memory there is one peer, and the plant speaks first
        peer: if cli.shm.is_some() {
            Some(kestrel::link::shm::SHM_PEER)
        } else {
            cli.peer
        },
        // dropped on one CPU by the transport (UdpTransport::set_spin)
        spin: std::time::Duration::from_micros(cli.spin_us),
        send_mag: !cli.no_mag,
        send_baro: !cli.no_baro,
        send_gps: !cli.no_gps,
        ..HilConfig::default()
    };
    Ok((sim, hil))
}

fn serve<T: Transport>(
    cli: &Cli,
    sim: Simulator,
    transport: T,
    hil: HilConfig,
) -> Result<(), String> {
    // first: a log that cannot be written starts nothing (and one is created only once the
    // link is open)
    let truth_log = match &cli.truth_log {
        Some(path) => Some(
            std::fs::File::create(path)
                .map_err(|e| format!("cannot write the truth log {}: {e}", path.display()))?,
        ),
        None => None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .map_err(|e| format!("cannot install the Ctrl-C handler: {e}"))?;
    firmware_sim::hil::console(format_args!(
        "{} (thrust/weight {:.1}) on {} ({}, {}); waiting for an autopilot",
        sim.plant.vehicle.name,
        sim.plant.vehicle.thrust_to_weight(),
        match &cli.shm {
            Some(path) => format!("shared memory {}", path.display()),
            None => format!(
                "{} {}",
                if cli.tcp { "TCP" } else { "UDP" },
                transport.local_addr()
            ),
        },
        if hil.lockstep {
            "lockstep"
        } else {
            "free-running"
        },
        hil.speed
    ));
    let paced = matches!(hil.speed, Speed::Factor(_));
    let mut session = HilSession::new(sim, transport, hil);
    if let (Some(path), Some(file)) = (&cli.truth_log, truth_log) {
        session
            .log_truth_to(Box::new(std::io::BufWriter::new(file)))
            .map_err(|e| format!("cannot write the truth log {}: {e}", path.display()))?;
    }
    if paced {
        precise_sleeps();
    }
    session.run(&stop);
    say(&session.summary());
    Ok(())
}

/// To stderr, whatever becomes of it (`kestrel sitl` reads it through a pipe: gone with
/// kestrel, a write must not panic).
fn say(text: &str) {
    use std::io::Write;
    let _ = std::io::stderr().write_all(text.as_bytes());
}

/// Paced, the plant sleeps to each sample's deadline: Linux lets a normal thread's timer fire up
/// to 50 µs late to batch wake-ups (timer slack), which is a quarter of the 200 µs jitter budget.
/// 1 ns asks for the deadline itself; the wake-ups are no more frequent.
fn precise_sleeps() {
    // SAFETY: PR_SET_TIMERSLACK takes an integer and touches only the calling thread's slack
    let r = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    if r != 0 {
        firmware_sim::hil::console(format_args!(
            "timer slack left at the default: {}",
            std::io::Error::last_os_error()
        ));
    }
}

/// Exit status 2: a flag or a file refused (clap's own usage errors exit 2 too).
const USAGE: u8 = 2;
/// Exit status 1: a failure while starting or running.
const FAILED: u8 = 1;

fn main() -> ExitCode {
    let cli = Cli::parse();
    match start(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, e)) => {
            say(&format!("firmware-sim: {e}\n"));
            ExitCode::from(code)
        }
    }
}

/// Checks the flags, opens the truth log and the link, serves until the end.
fn start(cli: &Cli) -> Result<(), (u8, String)> {
    let (sim_config, hil) = build(cli).map_err(|e| (USAGE, e))?;
    let sim = Simulator::new(sim_config).map_err(|e| (USAGE, e.to_string()))?;
    let result = match hil.transport {
        TransportKind::Udp => UdpTransport::bind(hil.bind)
            .map_err(|e| format!("cannot listen on UDP {}: {e}", hil.bind))
            .and_then(|t| serve(cli, sim, t, hil)),
        TransportKind::Tcp => TcpTransport::bind(hil.bind)
            .map_err(|e| format!("cannot listen on TCP {}: {e}", hil.bind))
            .and_then(|t| serve(cli, sim, t, hil)),
        TransportKind::Shm => {
            let path = cli.shm.clone().expect("Shm comes from --shm");
            ShmTransport::attach(&path, Side::Plant)
                .map_err(|e| format!("cannot attach to {}: {e}", path.display()))
                .and_then(|t| serve(cli, sim, t, hil))
        }
    };
    result.map_err(|e| (FAILED, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_repeated_flag_takes_its_last_value() {
        let cli = Cli::try_parse_from([
            "firmware-sim",
            "--vehicle",
            "a.toml",
            "--seed",
            "3",
            "--vehicle",
            "b.toml",
        ])
        .unwrap();
        assert_eq!(cli.vehicle, Some(PathBuf::from("b.toml")));
        assert_eq!(cli.seed, 3);
    }

    #[test]
    fn a_negative_number_is_a_value_refused_not_an_unknown_flag() {
        let parse = |args: &[&str]| {
            Cli::try_parse_from(std::iter::once("firmware-sim").chain(args.iter().copied()))
        };
        let e = parse(&["--speed", "-1"]).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert_eq!(e.kind(), clap::error::ErrorKind::ValueValidation, "{e}");
        assert!(e.to_string().contains("'-1' is not a speed"), "{e}");
        // clap takes it; the checks refuse it, with the flag named
        let cli = parse(&["--duration", "-1"]).unwrap();
        let e = build(&cli).unwrap_err();
        assert!(e.contains("--duration -1: must be a positive"), "{e}");
        let cli = parse(&["--duration", "nan"]).unwrap();
        assert!(build(&cli).is_err());
        assert!(parse(&["--speed", "0"]).is_err());
        assert!(parse(&["--speed", "inf"]).is_err());
    }
}
