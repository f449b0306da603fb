//! `kestrel`: the autopilot process, and `kestrel sitl`, which starts the plant beside it.
//! Thin shell: flags, files, threads, sockets, Ctrl-C.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::sync_channel;
use std::sync::{Arc, Mutex};

use clap::{Args, Parser, Subcommand};
use kestrel::autopilot::Autopilot;
use kestrel::link::gcs::net::{LinkTask, Socket};
use kestrel::link::gcs::{identity, tlog::Tlog, GcsLink, LinkConfig, Persist};
use kestrel::link::shm::{ShmTransport, ShmWaker, Side};
use kestrel::link::telemetry::Snapshot;
use kestrel::link::transport::{TcpClientTransport, Transport, UdpTransport};
use kestrel::model::Vehicle;
use kestrel::params::Params;
use kestrel::scheduler::{ControlLoop, LoopLinks};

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
}

#[derive(Args, Debug, Clone)]
struct AutopilotArgs {
    /// Instance i: adds i to the HIL, API, local GCS and TCP ports and to the system id
    /// (i + 1): 0-253; up to 46125 (19410+i, the highest port, is then 65535) with --sysid or
    /// MAV_SYS_ID from --params.
    #[arg(
        long,
        default_value_t = 0,
        global = true,
        allow_negative_numbers = true
    )]
    instance: u16,
    /// MAVLink system id (1-254); default: MAV_SYS_ID from --params, else instance + 1.
    #[arg(long, value_name = "ID", global = true, allow_negative_numbers = true)]
    sysid: Option<u8>,
    /// The simulator's HIL address (default 127.0.0.1:4560+i).
    #[arg(long, value_name = "ADDR", global = true)]
    hil: Option<SocketAddr>,
    /// Connect to the simulator over TCP, as PX4 does, instead of UDP.
    #[arg(long, global = true)]
    tcp: bool,
    /// Where the GCS stream goes (QGroundControl's port).
    #[arg(
        long,
        default_value = "127.0.0.1:14550",
        value_name = "ADDR",
        global = true
    )]
    gcs: SocketAddr,
    /// Where the API/offboard stream goes (default 127.0.0.1:14540+i, MAVSDK's port).
    #[arg(long, value_name = "ADDR", global = true)]
    api: Option<SocketAddr>,
    /// Local address of the GCS link (default 127.0.0.1:18570+i).
    #[arg(long, value_name = "ADDR", global = true)]
    gcs_bind: Option<SocketAddr>,
    /// Local address of the API link (default 127.0.0.1:14580+i).
    #[arg(long, value_name = "ADDR", global = true)]
    api_bind: Option<SocketAddr>,
    /// The ground stations' TCP server (QGC, MAVProxy: tcp:127.0.0.1:5760); default
    /// 127.0.0.1:5760+i, "none" for no TCP link.
    #[arg(long, value_name = "ADDR|none", global = true)]
    tcp_gcs: Option<String>,
    /// Where each run's telemetry log of the ground-station links (.tlog) is written.
    #[arg(long, default_value = "logs", value_name = "DIR", global = true)]
    log_dir: PathBuf,
    /// Vehicle TOML file (default: the thesis's DraganFlyer); the plant gets the same one.
    #[arg(long, value_name = "FILE", global = true)]
    vehicle: Option<PathBuf>,
    /// Parameter file: loaded at start, saved on every accepted change.
    #[arg(long, value_name = "FILE", global = true)]
    params: Option<PathBuf>,
    /// Controller (sets KES_CTRL): pid or lqr.
    #[arg(long, value_name = "pid|lqr", global = true)]
    controller: Option<String>,
    /// Fly on ground truth instead of the estimator (sets KES_EST_SRC = 1).
    #[arg(long, global = true)]
    truth: bool,
    /// Loop rate the LQR is first designed for, Hz (redesigned for the plant's actual rate).
    #[arg(
        long,
        default_value_t = 250.0,
        value_name = "HZ",
        global = true,
        allow_negative_numbers = true
    )]
    rate: f64,
    /// Hold the simulation after its first step until a ground station releases it with
    /// KES_CMD_SIM_HOLD (deterministic scripted runs: nothing moves before the script is ready).
    #[arg(long, global = true)]
    start_held: bool,
    /// Unpaced lockstep: how long a receive on the simulator link may busy-poll before it
    /// blocks, µs (adapted to how soon the answers come, never longer; `sitl` passes it to the
    /// plant too). Default 0, but 50 over shared memory with `--pin none`; on one CPU it is
    /// never used (README, Performance).
    #[arg(long, value_name = "US", global = true, allow_negative_numbers = true)]
    spin_us: Option<u64>,
    /// More console output (-v debug, -vv trace); RUST_LOG overrides (e.g. RUST_LOG=warn).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum HilTransport {
    Udp,
    Shm,
}

#[derive(Args, Debug, Clone)]
struct SitlArgs {
    /// Simulated seconds per wall second (above 0, at most 10000), or "max".
    #[arg(
        long,
        default_value = "1",
        value_name = "FACTOR|max",
        allow_negative_numbers = true
    )]
    speed: String,
    /// Seed of the plant's noise and turbulence.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    seed: u64,
    /// Scenario TOML for the plant.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Truth log (CSV) the plant writes (its folder must exist).
    #[arg(long, value_name = "FILE")]
    truth_log: Option<PathBuf>,
    /// Where the plant streams ground truth ("none" to stop it).
    #[arg(long, value_name = "ADDR|none")]
    truth_addr: Option<String>,
    /// Stop after this many simulated seconds.
    #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Run both processes, and all their threads, on one CPU (lockstep then hands the core back
    /// and forth instead of waking the other process on another core): a CPU number, "auto"
    /// (the default: at `--speed max`, the CPU after the one its caller last ran on, so that a
    /// watching script keeps its own; paced, none) or "none" (over shared memory, unpinned,
    /// receives spin up to 50 µs while the peer is on another CPU).
    #[arg(long, default_value = "auto", value_name = "CPU|auto|none")]
    pin: String,
    /// The simulator link between the two processes: "udp" (PX4's simulator protocol over
    /// loopback, the default) or "shm" (the same MAVLink frames through shared memory: faster
    /// lockstep and fewer wake-ups; both processes on this host).
    #[arg(long, default_value = "udp", value_name = "udp|shm")]
    hil_transport: HilTransport,
    /// Extra flags for firmware-sim, after `--`.
    #[arg(last = true)]
    plant_args: Vec<String>,
}

/// A default address with the instance added to its port ([`check_args`] keeps it in range).
fn offset(addr: &str, i: u16) -> SocketAddr {
    let mut a: SocketAddr = addr.parse().expect("a literal address");
    a.set_port(a.port().saturating_add(i));
    a
}

/// The highest default port an instance adds to: the truth stream's 19410+i (`kestrel sitl`).
const HIGHEST_PORT_BASE: u16 = 19410;
/// The highest instance whose ports all fit in a u16 (46125; with --sysid or MAV_SYS_ID from
/// the parameter file: without them the system id, instance + 1, stops it at 253).
const MAX_INSTANCE: u16 = u16::MAX - HIGHEST_PORT_BASE;
/// The largest speed factor the plant takes (firmware-sim's `Speed`).
const MAX_SPEED: f64 = 10_000.0;

/// Why a command failed: its one-line message, and its exit status.
#[derive(Debug, PartialEq)]
enum Failure {
    /// A flag's value refused before anything started: exit 2, as clap's own usage errors.
    Usage(String),
    /// A failure while starting or running (the plant died, the autopilot panicked): exit 1.
    Run(String),
}

impl Failure {
    fn code(&self) -> u8 {
        match self {
            Failure::Usage(_) => 2,
            Failure::Run(_) => 1,
        }
    }

    fn message(&self) -> &str {
        match self {
            Failure::Usage(m) | Failure::Run(m) => m,
        }
    }
}

/// The flags both commands share that the autopilot's own checks ([`build_autopilot`]) do
/// not see: checked before a socket or a log is opened.
fn check_args(args: &AutopilotArgs) -> Result<(), String> {
    if args.instance > MAX_INSTANCE {
        return Err(format!(
            "--instance must be at most {MAX_INSTANCE} (its highest port, {HIGHEST_PORT_BASE}+i, \
             must fit in 65535), got {}",
            args.instance
        ));
    }
    match args.tcp_gcs.as_deref() {
        None | Some("none") => {}
        Some(a) => {
            a.parse::<SocketAddr>()
                .map_err(|_| format!("--tcp-gcs must be host:port or none, got {a}"))?;
        }
    }
    Ok(())
}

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
fn check_sitl_args(args: &AutopilotArgs, sitl: &SitlArgs) -> Result<(), String> {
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

/// The parameter file's values (a missing file: the defaults, and it is created on the first
/// change).
fn load_params(path: &Path) -> Result<Params, String> {
    if path.exists() {
        Params::load(path)
    } else {
        Ok(Params::default())
    }
}

/// The autopilot the flags describe, and the parameter file's own values (what it persists:
/// without the command line's overrides).
fn build_autopilot(args: &AutopilotArgs) -> Result<(Autopilot, Option<Persist>), String> {
    let vehicle = match &args.vehicle {
        Some(p) => Vehicle::load(p).map_err(|e| e.to_string())?,
        None => Vehicle::draganflyer(),
    };
    let persist = match &args.params {
        Some(path) => Some(Persist {
            path: path.clone(),
            saved: load_params(path)?,
        }),
        None => None,
    };
    let mut params = persist
        .as_ref()
        .map_or_else(Params::default, |p| p.saved.clone());
    match args.controller.as_deref() {
        Some("pid") => params
            .set("KES_CTRL", 0.0)
            .map(|_| ())
            .map_err(|e| e.to_string())?,
        Some("lqr") => params
            .set("KES_CTRL", 1.0)
            .map(|_| ())
            .map_err(|e| e.to_string())?,
        Some(other) => return Err(format!("--controller {other}: give pid or lqr")),
        None => {}
    }
    if args.truth {
        params.set("KES_EST_SRC", 1.0).map_err(|e| e.to_string())?;
    }
    if !(args.rate.is_finite() && (100.0..=1000.0).contains(&args.rate)) {
        return Err(format!("--rate {}: must be in [100, 1000] Hz", args.rate));
    }
    let id = system_id(args, &params)?;
    params
        .set("MAV_SYS_ID", id as f32)
        .map_err(|e| e.to_string())?;
    let autopilot = Autopilot::new(vehicle, params, 1.0 / args.rate)?;
    Ok((autopilot, persist))
}

/// The system id: --sysid, else a MAV_SYS_ID the parameter file sets, else instance + 1 (so
/// instances stay apart, as PX4's SITL numbers them).
fn system_id(args: &AutopilotArgs, file: &Params) -> Result<u8, String> {
    let from_file = file.get("MAV_SYS_ID") as u8;
    match args.sysid {
        Some(0 | 255) => Err("--sysid must be in 1..=254".into()),
        Some(id) => Ok(id),
        None if from_file != 1 => Ok(from_file),
        None => u8::try_from(u32::from(args.instance) + 1)
            .ok()
            .filter(|id| *id < 255)
            .ok_or_else(|| {
                format!(
                    "--instance {} needs --sysid (or MAV_SYS_ID in --params): the system id, \
                     instance + 1, must be at most 254",
                    args.instance
                )
            }),
    }
}

/// How `sitl` hands the autopilot its simulator link: a socket bound before the plant
/// started (the plant was told to send there first), and the spin for an unpaced plant.
#[derive(Default)]
struct HilLink {
    bound: Option<UdpTransport>,
    /// `--hil-transport shm`: the mapping the plant was told to attach to.
    shm: Option<ShmTransport>,
    spin: std::time::Duration,
}

/// What a run of the autopilot left: its telemetry log, and how many samples of the plant it
/// took (None while the control loop runs, so also after a panic in it).
#[derive(Debug, Default)]
struct RunInfo {
    tlog: Option<PathBuf>,
    samples: Option<u64>,
}

/// A run that failed before the plant's first sample (a plant that refused its flags or could
/// not write its truth log, a link that could not open) keeps no telemetry log: it would hold
/// a few heartbeats of nothing.
fn discard_unused_tlog(info: &RunInfo) {
    if let (Some(path), Some(0)) = (&info.tlog, info.samples) {
        match std::fs::remove_file(path) {
            Ok(()) => log::info!(
                "telemetry log {} removed: the run failed before the plant's first sample",
                path.display()
            ),
            Err(e) => log::warn!("cannot remove the telemetry log {}: {e}", path.display()),
        }
    }
}

/// Runs the autopilot until Ctrl-C (or until `stop` is set by someone else); `info` tells what
/// it left.
fn run_autopilot(
    args: &AutopilotArgs,
    stop: Arc<AtomicBool>,
    hil_link: HilLink,
    info: &mut RunInfo,
) -> Result<(), String> {
    let (mut autopilot, mut persist) = build_autopilot(args)?;
    // the mission, fence and rally points persist beside the parameter file
    let mission_store = args
        .params
        .as_deref()
        .map(kestrel::link::gcs::missions::Store::beside);
    let lists = match &mission_store {
        Some(store) => {
            let (lists, errors) = store.load_all();
            for e in errors {
                log::warn!("stored list not read (starting without it): {e}");
            }
            lists
        }
        None => Default::default(),
    };
    for kind in kestrel::commander::mission_items::MissionKind::ALL {
        let items = lists[kind.index()].clone();
        if !items.is_empty() {
            log::info!("{} of {} items read", kind.name(), items.len());
            autopilot.set_mission(kind, items);
        }
    }
    let missions = Arc::new(Mutex::new(
        kestrel::link::gcs::mission_protocol::Protocol::with_lists(lists),
    ));
    let i = args.instance;
    let system_id = autopilot.params.get("MAV_SYS_ID") as u8;
    let hil = args.hil.unwrap_or_else(|| offset("127.0.0.1:4560", i));
    let api = args.api.unwrap_or_else(|| offset("127.0.0.1:14540", i));
    let tcp = match args.tcp_gcs.as_deref() {
        Some("none") => None,
        Some(a) => Some((
            a.parse::<SocketAddr>()
                .map_err(|e| format!("--tcp-gcs {a}: {e}"))?,
            true,
        )),
        None => Some((offset("127.0.0.1:5760", i), false)),
    };
    let mut links = vec![
        LinkConfig {
            name: "gcs",
            bind: args
                .gcs_bind
                .unwrap_or_else(|| offset("127.0.0.1:18570", i)),
            default_peer: Some(args.gcs),
            system_id,
            tcp: false,
        },
        LinkConfig {
            name: "api",
            bind: args
                .api_bind
                .unwrap_or_else(|| offset("127.0.0.1:14580", i)),
            default_peer: Some(api),
            system_id,
            tcp: false,
        },
    ];
    if let Some((bind, _)) = tcp {
        links.push(LinkConfig {
            name: "tcp",
            bind,
            default_peer: None,
            system_id,
            tcp: true,
        });
    }
    log::info!("{}", identity::startup_text());
    // the ground-station links' telemetry log; without it the links still run
    let tlog = match Tlog::create(&args.log_dir, i) {
        Ok((log, path)) => {
            log::info!("telemetry log {}", path.display());
            info.tlog = Some(path);
            info.samples = Some(0);
            Some(log)
        }
        Err(e) => {
            log::error!(
                "no telemetry log: cannot write in {}: {e}",
                args.log_dir.display()
            );
            None
        }
    };
    let persist = persist.take().map(|p| Arc::new(Mutex::new(p)));
    // requests: bounded (a full queue answers TEMPORARILY_REJECTED); replies: lossless;
    // telemetry: the latest snapshot, which each link takes when it can
    let (to_control, from_links) = sync_channel(64);
    let (telemetry, telemetry_rx) = tokio::sync::watch::channel(Snapshot::default());
    let mut to_links = Vec::new();
    let mut tasks = Vec::new();
    for config in links {
        let name = config.name;
        let socket = match Socket::bind(config.bind, config.tcp) {
            Ok(s) => s,
            // the default TCP port of a second instance on the same instance number: go on
            // without it (the UDP links serve), but an explicit --tcp-gcs must work
            Err(e) if config.tcp && tcp.is_some_and(|(_, explicit)| !explicit) => {
                log::warn!(
                    "no TCP link: cannot listen on {}: {e} (--tcp-gcs ADDR chooses another)",
                    config.bind
                );
                continue;
            }
            Err(e) => {
                return Err(format!(
                    "cannot open the {name} link on {}: {e}",
                    config.bind
                ))
            }
        };
        let index = to_links.len();
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        to_links.push(tx);
        let local = socket.local_addr().map_err(|e| e.to_string())?;
        let mut link = GcsLink::new(
            config,
            index,
            autopilot.params.clone(),
            to_control.clone(),
            std::time::Instant::now(),
        );
        link.persist = persist.clone();
        link.missions = missions.clone();
        link.mission_store = mission_store.clone();
        link.saves_params = index == 0;
        if name != "api" {
            link.tlog = tlog.clone();
        }
        match link.config.default_peer {
            Some(peer) => log::info!("{name} link on {local} streaming to {peer}"),
            None => log::info!("{name} link: TCP server on {local}"),
        }
        tasks.push(LinkTask {
            link,
            socket,
            replies: rx,
            telemetry: telemetry_rx.clone(),
        });
    }
    drop(tlog);
    let links_thread = kestrel::link::gcs::net::spawn(tasks, stop.clone())
        .map_err(|e| format!("cannot start the links: {e}"))?;
    log::info!(
        "system {system_id}, controller {}, {}; simulator {}",
        autopilot.controller_name(),
        if autopilot.uses_truth() {
            "flying on ground truth"
        } else {
            "flying on the estimator"
        },
        if hil_link.shm.is_some() {
            "over shared memory".to_string()
        } else {
            format!("at {} {hil}", if args.tcp { "TCP" } else { "UDP" })
        }
    );
    let loop_dt = 1.0 / args.rate;
    let links = LoopLinks {
        from_links,
        to_links,
        telemetry,
    };
    // unknown while the loop runs (a panic in it leaves the log)
    info.samples = None;
    let (summary, samples) = if args.tcp {
        let mut l = ControlLoop::new(
            autopilot,
            TcpClientTransport::connect(hil),
            hil,
            system_id,
            links,
            loop_dt,
        );
        l.start_held = args.start_held;
        l.run(&stop);
        (l.counters.to_string(), l.counters.sensor_messages)
    } else if let Some(mut transport) = hil_link.shm {
        transport.set_spin(hil_link.spin);
        let mut l = ControlLoop::new(autopilot, transport, hil, system_id, links, loop_dt);
        l.start_held = args.start_held;
        l.run(&stop);
        let dropped = l.transport.dropped_datagrams();
        if dropped > 0 {
            log::warn!("shared-memory link: {dropped} datagrams dropped or refused");
        }
        (l.counters.to_string(), l.counters.sensor_messages)
    } else {
        let mut transport = match hil_link.bound {
            Some(t) => {
                // the plant speaks first (it was given our address): start the loop once it
                // has, so that our first messages find its socket bound and none is lost
                let started = std::time::Instant::now();
                while !t.wait_readable(std::time::Duration::from_millis(100))
                    && !stop.load(Ordering::Relaxed)
                    && started.elapsed() < std::time::Duration::from_secs(10)
                {}
                t
            }
            None => UdpTransport::bind("127.0.0.1:0".parse().expect("literal"))
                .map_err(|e| e.to_string())?,
        };
        transport.set_spin(hil_link.spin);
        let mut l = ControlLoop::new(autopilot, transport, hil, system_id, links, loop_dt);
        l.start_held = args.start_held;
        l.run(&stop);
        (l.counters.to_string(), l.counters.sensor_messages)
    };
    info.samples = Some(samples);
    stop.store(true, Ordering::Relaxed);
    eprintln!("kestrel summary\n{summary}");
    for (name, counters) in links_thread.join().unwrap_or_default() {
        eprintln!("  {name} link           {counters}");
    }
    Ok(())
}

/// firmware-sim beside this executable; built on the spot when `cargo run` built only kestrel.
fn find_plant() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let dir = exe.parent().ok_or("no directory for this executable")?;
    let plant = dir.join("firmware-sim");
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").map(PathBuf::from);
    let built_at = std::fs::metadata(&plant).and_then(|m| m.modified()).ok();
    let stale = match (&manifest, built_at) {
        // started by cargo: a plant older than the sources would fly yesterday's physics
        (Some(root), Some(t)) => newest_source(root).is_some_and(|s| s > t),
        _ => false,
    };
    if built_at.is_some() && !stale {
        return Ok(plant);
    }
    // started by `cargo run`, which builds only kestrel: build the plant beside it. It reuses
    // kestrel's dependencies (same features: see Cargo.toml), so only the plant's own crates
    // compile.
    if let Ok(cargo) = std::env::var("CARGO") {
        let release = dir.file_name().is_some_and(|n| n == "release");
        let profile = if release { " --release" } else { "" };
        if stale {
            eprintln!("kestrel: the plant is older than its sources: rebuilding it");
        } else {
            eprintln!(
                "kestrel: building the plant (firmware-sim) once with `cargo build{profile} -p \
                 firmware-sim`: its own crates only, about {} s on 2 cores; later starts skip this",
                if release { 30 } else { 15 }
            );
        }
        let started = std::time::Instant::now();
        let mut cmd = Command::new(cargo);
        cmd.args(["build", "-p", "firmware-sim"]);
        if release {
            cmd.arg("--release");
        }
        if let Some(root) = &manifest {
            cmd.current_dir(root);
        }
        let status = cmd.status().map_err(|e| format!("cannot run cargo: {e}"))?;
        if status.success() && plant.exists() {
            eprintln!(
                "kestrel: plant built in {:.0} s; starting it",
                started.elapsed().as_secs_f64()
            );
            return Ok(plant);
        }
    }
    Err(format!(
        "{} not found: build it with `cargo build --release --workspace`",
        plant.display()
    ))
}

/// When the newest file the plant is built from was written (the sources of both crates and
/// the manifests); None outside a checkout.
fn newest_source(root: &Path) -> Option<std::time::SystemTime> {
    fn walk(path: &Path, newest: &mut Option<std::time::SystemTime>) {
        let Ok(meta) = std::fs::metadata(path) else {
            return;
        };
        if meta.is_dir() {
            for entry in std::fs::read_dir(path).into_iter().flatten().flatten() {
                walk(&entry.path(), newest);
            }
        } else if let Ok(t) = meta.modified() {
            *newest = (*newest).max(Some(t));
        }
    }
    let mut newest = None;
    for part in [
        "src",
        "firmware-sim/src",
        "Cargo.toml",
        "Cargo.lock",
        "firmware-sim/Cargo.toml",
    ] {
        walk(&root.join(part), &mut newest);
    }
    newest
}

fn spawn_plant(
    plant: &Path,
    args: &AutopilotArgs,
    sitl: &SitlArgs,
    peer: Option<SocketAddr>,
    shm: Option<&Path>,
    spin_us: u64,
) -> Result<Child, String> {
    let i = args.instance;
    let hil = args.hil.unwrap_or_else(|| offset("127.0.0.1:4560", i));
    let truth = sitl
        .truth_addr
        .clone()
        .unwrap_or_else(|| offset("127.0.0.1:19410", i).to_string());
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

/// How an unpaced pair is placed, and how long its receives may spin, µs.
#[derive(Debug, PartialEq, Eq)]
struct Placement {
    cpu: Option<usize>,
    spin_us: u64,
}

/// Unpaced shared memory without pinning spins this long by default, µs: a post is seen in
/// well under a µs across cores, and the spin only runs while the peer is on another CPU.
const SHM_SPIN_US: u64 = 50;

/// Where `--pin` puts the pair and how long it spins (`--spin-us`, else a default). "auto",
/// unpaced: both run on one CPU, the one after the CPU the caller (the parent process: a
/// script watching the run, a campaign's worker) last ran on, so that the caller keeps a CPU
/// of its own (on the 2-core machine a watching script on the pair's CPU took lockstep from
/// about 300x to 180-210x); a wake-up across cores costs ~50 µs here, and over shared memory
/// the pair apart and spinning was faster on average but not steadier (README, Performance).
/// Unpinned ("none"), shared memory spins for up to [`SHM_SPIN_US`] while the peer is on
/// another CPU.
fn placement(pin: &str, speed: &str, shm: bool, spin_us: Option<u64>) -> Result<Placement, String> {
    let unpaced = speed == "max";
    let cpu = match pin {
        "none" => None,
        "auto" if unpaced => {
            // SAFETY: no arguments; returns the calling thread's CPU or -1
            let own = usize::try_from(unsafe { libc::sched_getcpu() }).ok();
            own.map(|own| beside_caller(caller_cpu(), &allowed_cpus(), own))
        }
        "auto" => None,
        n => Some(
            n.parse()
                .map_err(|_| format!("--pin {n}: give a CPU number, auto or none"))?,
        ),
    };
    let spin_us = spin_us.unwrap_or(if shm && unpaced && cpu.is_none() {
        SHM_SPIN_US
    } else {
        0
    });
    Ok(Placement { cpu, spin_us })
}

/// The CPU for an "auto" pair: the first of `allowed` after the caller's CPU (cyclic), so
/// that the two do not share one; this process's own CPU when there is no other (one CPU
/// allowed) or the caller's is not known.
fn beside_caller(caller: Option<usize>, allowed: &[usize], own: usize) -> usize {
    match caller {
        Some(c) if allowed.len() > 1 => allowed
            .iter()
            .copied()
            .find(|&k| k > c)
            .unwrap_or(allowed[0]),
        _ => own,
    }
}

/// The CPU the parent process last ran on (/proc/PPID/stat, field 39), if it can be read.
fn caller_cpu() -> Option<usize> {
    let stat = std::fs::read_to_string(format!(
        "/proc/{}/stat",
        std::os::unix::process::parent_id()
    ))
    .ok()?;
    // the fields after the command name, which is in parentheses and may hold spaces
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(36)?.parse().ok()
}

/// The CPUs this process may run on, in order.
fn allowed_cpus() -> Vec<usize> {
    // SAFETY: a zeroed cpu_set_t is valid; sched_getaffinity fills it; CPU_ISSET reads within it
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return vec![];
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&k| libc::CPU_ISSET(k, &set))
            .collect()
    }
}

/// Runs this process (its threads to come, and the children it starts) on one CPU.
fn pin_to(cpu: usize) -> Result<(), String> {
    // SAFETY: a zeroed cpu_set_t is an empty set; CPU_SET stays within it for cpu < CPU_SETSIZE
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if cpu >= libc::CPU_SETSIZE as usize {
            return Err(format!("--pin {cpu}: no such CPU"));
        }
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(format!("--pin {cpu}: {}", std::io::Error::last_os_error()));
        }
    }
    Ok(())
}

/// What ended first in `sitl`.
enum Ended {
    Plant(std::io::Result<std::process::ExitStatus>),
    Autopilot,
}

/// What the plant's stderr says about why it stopped: clap's "error: ..." line (a flag it
/// refused), a panic's message, else its last "firmware-sim: ..." line (its own failures are
/// one such line, its last).
#[derive(Debug, Default)]
struct PlantWords {
    refused: Option<String>,
    panic: Option<String>,
    in_panic: bool,
    last: Option<String>,
}

impl PlantWords {
    fn read(&mut self, line: &str) {
        if std::mem::take(&mut self.in_panic) {
            self.panic
                .get_or_insert_with(|| format!("panicked: {line}"));
        } else if let Some(e) = line.strip_prefix("error: ") {
            self.refused.get_or_insert_with(|| e.to_string());
        } else if line.starts_with("thread '") && line.contains(" panicked at ") {
            self.in_panic = true;
        } else if let Some(m) = line.strip_prefix("firmware-sim: ") {
            self.last = Some(m.to_string());
        }
    }

    fn message(self) -> Option<String> {
        self.refused.or(self.panic).or(self.last)
    }
}

/// Copies the plant's stderr to ours, line by line; at its end (the plant's exit) gives what
/// it said about why it stopped.
fn relay_plant_stderr(
    pipe: std::process::ChildStderr,
) -> std::io::Result<std::sync::mpsc::Receiver<Option<String>>> {
    let (tx, rx) = sync_channel(1);
    std::thread::Builder::new()
        .name("plant-stderr".into())
        .spawn(move || {
            use std::io::{BufRead, Write};
            let mut reader = std::io::BufReader::new(pipe);
            let mut words = PlantWords::default();
            let mut line = Vec::new();
            while matches!(reader.read_until(b'\n', &mut line), Ok(n) if n > 0) {
                let _ = std::io::stderr().write_all(&line);
                words.read(String::from_utf8_lossy(&line).trim_end());
                line.clear();
            }
            let _ = tx.send(words.message());
        })?;
    Ok(rx)
}

/// A signal's name ("SIGKILL"), for the common ones.
fn signal_name(signal: i32) -> Option<&'static str> {
    Some(match signal {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGTERM => "SIGTERM",
        _ => return None,
    })
}

/// The failure a plant's exit is, if it is one, with what the plant said: its exit status 2 is
/// a flag it refused (a usage error, ours too), any other a failure, as is a signal.
fn plant_failure(
    status: &std::io::Result<std::process::ExitStatus>,
    said: Option<String>,
) -> Option<Failure> {
    use std::os::unix::process::ExitStatusExt;
    let status = match status {
        Ok(s) if s.success() => return None,
        Ok(s) => s,
        Err(e) => return Some(Failure::Run(format!("cannot wait for firmware-sim: {e}"))),
    };
    let why = said.map(|w| format!(": {w}")).unwrap_or_default();
    Some(match (status.code(), status.signal()) {
        (Some(2), _) => Failure::Usage(format!("firmware-sim refused its flags{why}")),
        (Some(code), _) => Failure::Run(format!("firmware-sim failed (exit status {code}){why}")),
        (None, Some(signal)) => Failure::Run(format!(
            "firmware-sim was killed by signal {signal}{}",
            signal_name(signal)
                .map(|n| format!(" ({n})"))
                .unwrap_or_default()
        )),
        (None, None) => Failure::Run(format!("firmware-sim ended: {status}")),
    })
}

/// `kestrel sitl`: the flags checked, the plant started beside the autopilot, both run until
/// Ctrl-C, the plant's end (--duration) or a failure of either.
fn sitl(args: &AutopilotArgs, sitl: &SitlArgs, stop: Arc<AtomicBool>) -> Result<(), Failure> {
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

/// The two processes of `sitl`, started and awaited.
fn run_sitl(
    args: &AutopilotArgs,
    sitl: &SitlArgs,
    stop: Arc<AtomicBool>,
    plant: &Path,
    spin_us: u64,
    info: &mut RunInfo,
) -> Result<(), Failure> {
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
        args.gcs,
        args.tcp_gcs
            .clone()
            .unwrap_or_else(|| offset("127.0.0.1:5760", args.instance).to_string()),
        args.api.unwrap_or_else(|| offset("127.0.0.1:14540", args.instance))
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

/// The console: one line per event, `kestrel LEVEL message`; level from RUST_LOG, else -v.
fn init_logging(verbose: u8) {
    use std::io::Write;
    let level = match verbose {
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(level))
        .format(|buf, record| writeln!(buf, "kestrel {:5} {}", record.level(), record.args()))
        .init();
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
        None | Some(Cmd::Run) => run(&cli.autopilot, stop),
        Some(Cmd::Sitl(s)) => sitl(&cli.autopilot, s, stop),
        Some(Cmd::Params) => {
            print!("{}", kestrel::params::markdown());
            Ok(())
        }
        Some(Cmd::Lqr) => build_autopilot(&cli.autopilot)
            .map_err(Failure::Usage)
            .and_then(|(ap, _)| lqr_json(&ap).map_err(Failure::Run)),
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

/// `kestrel` (run): the autopilot against a simulator already running.
fn run(args: &AutopilotArgs, stop: Arc<AtomicBool>) -> Result<(), Failure> {
    check_args(args).map_err(Failure::Usage)?;
    build_autopilot(args).map_err(Failure::Usage)?;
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

fn lqr_json(ap: &Autopilot) -> Result<(), String> {
    use kestrel::control::lqr::LqrDesign;
    let params = &ap.params;
    let weights = kestrel::control::lqr::LqrWeights::from_params(params);
    let dt = 1.0 / 250.0;
    let d = LqrDesign::new(&ap.vehicle, &weights, dt).map_err(|e| e.to_string())?;
    let m = |x: &nalgebra::DMatrix<f64>| {
        let rows: Vec<String> = (0..x.nrows())
            .map(|r| {
                format!(
                    "[{}]",
                    (0..x.ncols())
                        .map(|c| format!("{:e}", x[(r, c)]))
                        .collect::<Vec<_>>()
                        .join(",")
                )
            })
            .collect();
        format!("[{}]", rows.join(","))
    };
    let k = nalgebra::DMatrix::from_iterator(4, d.k.ncols(), d.k.iter().cloned());
    println!(
        "{{\"dt\":{dt},\"a\":{},\"b\":{},\"q\":{},\"r\":{},\"ad\":{},\"bd\":{},\"p\":{},\"k\":{}}}",
        m(&d.a),
        m(&d.b),
        m(&d.q),
        m(&d.r),
        m(&d.ad),
        m(&d.bd),
        m(&d.p),
        m(&k)
    );
    Ok(())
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
    fn sitl_checks_what_it_hands_the_plant() {
        let check = |args: &[&str]| {
            let cli = parse(&[&["sitl"], args].concat()).expect("clap takes it");
            check_sitl_args(&cli.autopilot, sitl_of(&cli))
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
        assert_eq!(id(&["--instance", "46125", "--sysid", "7"]), Ok(7));
        assert!(id(&["--instance", "46126", "--sysid", "7"])
            .unwrap_err()
            .contains("at most 46125"));
        // 65535 + 1 wrapped to system id 0 in a release build
        assert!(id(&["--instance", "65535", "--sysid", "7"]).is_err());
        assert!(id(&["--instance", "65535"]).is_err());
        assert_eq!(
            offset("127.0.0.1:19410", MAX_INSTANCE).port(),
            u16::MAX,
            "the highest port fits"
        );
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

    #[test]
    fn the_plant_s_end_is_a_failure_with_its_own_words() {
        use std::os::unix::process::ExitStatusExt;
        let ended = |raw: i32| Ok(std::process::ExitStatus::from_raw(raw));
        assert_eq!(plant_failure(&ended(0), None), None);
        assert_eq!(
            plant_failure(
                &ended(2 << 8),
                Some("unexpected argument '--x' found".into())
            ),
            Some(Failure::Usage(
                "firmware-sim refused its flags: unexpected argument '--x' found".into()
            ))
        );
        let f = plant_failure(&ended(1 << 8), Some("cannot write the truth log x".into()));
        assert_eq!(f.as_ref().map(Failure::code), Some(1));
        assert!(f
            .unwrap()
            .message()
            .ends_with(": cannot write the truth log x"));
        assert_eq!(
            plant_failure(&ended(libc::SIGKILL), Some("first answer".into())),
            Some(Failure::Run(
                "firmware-sim was killed by signal 9 (SIGKILL)".into()
            ))
        );
        // what it says: clap's error line, a panic's message, else its last line of its own
        let mut words = PlantWords::default();
        for line in [
            "firmware-sim: DraganFlyer on UDP 127.0.0.1:4560; waiting for an autopilot",
            "firmware-sim: cannot write the truth log /proc/x: No such file or directory",
        ] {
            words.read(line);
        }
        assert_eq!(
            words.message().as_deref(),
            Some("cannot write the truth log /proc/x: No such file or directory")
        );
        let mut words = PlantWords::default();
        for line in [
            "error: invalid value '0' for '--speed <FACTOR|max>': '0' is not a speed",
            "",
            "For more information, try '--help'.",
        ] {
            words.read(line);
        }
        assert_eq!(
            words.message().as_deref(),
            Some("invalid value '0' for '--speed <FACTOR|max>': '0' is not a speed")
        );
        let mut words = PlantWords::default();
        for line in [
            "firmware-sim: first answer at 0.004 s of simulated time: lockstep from here",
            "thread 'main' (42) panicked at firmware-sim/src/hil.rs:1:1:",
            "index out of bounds",
            "note: run with `RUST_BACKTRACE=1`",
        ] {
            words.read(line);
        }
        assert_eq!(
            words.message().as_deref(),
            Some("panicked: index out of bounds")
        );
    }

    #[test]
    fn auto_puts_the_pair_beside_its_caller() {
        assert_eq!(beside_caller(Some(0), &[0, 1], 0), 1);
        assert_eq!(beside_caller(Some(1), &[0, 1], 1), 0);
        assert_eq!(beside_caller(Some(2), &[0, 1, 2, 3], 2), 3);
        assert_eq!(beside_caller(Some(3), &[0, 1, 2, 3], 0), 0);
        // a caller outside the allowed set: the next allowed one
        assert_eq!(beside_caller(Some(0), &[2, 3], 2), 2);
        // one CPU, or the caller unknown: where this process runs
        assert_eq!(beside_caller(Some(0), &[0], 0), 0);
        assert_eq!(beside_caller(None, &[0, 1], 1), 1);
        // this test's own parent (cargo) ran on some CPU
        assert!(caller_cpu().is_some());
        assert!(!allowed_cpus().is_empty());
    }

    #[test]
    fn auto_pins_unpaced_runs_and_unpinned_shared_memory_spins() {
        for shm in [false, true] {
            let p = placement("auto", "max", shm, None).unwrap();
            assert!(p.cpu.is_some());
            assert_eq!(p.spin_us, 0);
        }
        let shm = placement("none", "max", true, None).unwrap();
        assert_eq!((shm.cpu, shm.spin_us), (None, SHM_SPIN_US));
        assert_eq!(placement("none", "max", false, None).unwrap().spin_us, 0);
        // paced: nowhere, no spin; a given spin or CPU wins
        assert_eq!(
            placement("auto", "1", true, None).unwrap(),
            Placement {
                cpu: None,
                spin_us: 0
            }
        );
        assert_eq!(placement("auto", "max", true, Some(0)).unwrap().spin_us, 0);
        assert_eq!(
            placement("0", "max", true, None).unwrap(),
            Placement {
                cpu: Some(0),
                spin_us: 0
            }
        );
        assert!(placement("x", "max", false, None).is_err());
    }
}
