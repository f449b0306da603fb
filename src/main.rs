//! `kestrel`: the autopilot process, and `kestrel sitl`, which starts the plant beside it.
//! Thin shell: flags, files, threads, sockets, Ctrl-C.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode};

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
    /// Instance i: adds i to the HIL, API and local GCS ports and to the system id.
    #[arg(long, default_value_t = 0, global = true)]
    instance: u16,
    /// MAVLink system id (1-254); default: MAV_SYS_ID from --params, else instance + 1.
    #[arg(long, value_name = "ID", global = true)]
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
    #[arg(long, default_value_t = 250.0, value_name = "HZ", global = true)]
    rate: f64,
    /// Hold the simulation after its first step until a ground station releases it with
    /// KES_CMD_SIM_HOLD (deterministic scripted runs: nothing moves before the script is ready).
    #[arg(long, global = true)]
    start_held: bool,
    /// Unpaced lockstep: how long a receive on the simulator link may busy-poll before it
    /// blocks, µs (adapted to how soon the answers come, never longer; `sitl` passes it to the
    /// plant too). Default 0, but 50 over shared memory with `--pin none`; on one CPU it is
    /// never used (README, Performance).
    #[arg(long, value_name = "US", global = true)]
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
    /// Simulated seconds per wall second, or "max".
    #[arg(long, default_value = "1")]
    speed: String,
    /// Seed of the plant's noise and turbulence.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scenario TOML for the plant.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Truth log (CSV) the plant writes.
    #[arg(long, value_name = "FILE")]
    truth_log: Option<PathBuf>,
    /// Where the plant streams ground truth ("none" to stop it).
    #[arg(long, value_name = "ADDR|none")]
    truth_addr: Option<String>,
    /// Stop after this many simulated seconds.
    #[arg(long, value_name = "SECONDS")]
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

fn offset(addr: &str, i: u16) -> SocketAddr {
    let mut a: SocketAddr = addr.parse().expect("a literal address");
    a.set_port(a.port() + i);
    a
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
        None => u8::try_from(args.instance + 1)
            .ok()
            .filter(|id| *id < 255)
            .ok_or_else(|| "--instance must be below 254".to_string()),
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

/// Runs the autopilot until Ctrl-C (or until `stop` is set by someone else).
fn run_autopilot(
    args: &AutopilotArgs,
    stop: Arc<AtomicBool>,
    hil_link: HilLink,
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
    let summary = if args.tcp {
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
        l.counters.to_string()
    } else if let Some(mut transport) = hil_link.shm {
        transport.set_spin(hil_link.spin);
        let mut l = ControlLoop::new(autopilot, transport, hil, system_id, links, loop_dt);
        l.start_held = args.start_held;
        l.run(&stop);
        let dropped = l.transport.dropped_datagrams();
        if dropped > 0 {
            log::warn!("shared-memory link: {dropped} datagrams dropped or refused");
        }
        l.counters.to_string()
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
        l.counters.to_string()
    };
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

fn sitl(args: &AutopilotArgs, sitl: &SitlArgs, stop: Arc<AtomicBool>) -> Result<(), String> {
    // check our own configuration before starting anything
    build_autopilot(args)?;
    let plant = find_plant()?;
    let shm_wanted = sitl.hil_transport == HilTransport::Shm;
    let Placement { cpu, spin_us } = placement(&sitl.pin, &sitl.speed, shm_wanted, args.spin_us)?;
    if let Some(cpu) = cpu {
        pin_to(cpu)?;
    }
    // on one CPU the transports do not spin (UdpTransport::set_spin; shared memory spins only
    // while the peer posts from another CPU)
    // UDP: our end of the simulator link is bound first and the plant told to send there, so
    // that neither waits for the other's first datagram
    let shm_path = shm_wanted.then(|| ShmTransport::fresh_path(args.instance));
    let shm = match &shm_path {
        Some(_) if args.tcp => {
            return Err("--tcp and --hil-transport shm exclude each other".into())
        }
        Some(path) => Some(
            ShmTransport::create(path, Side::Autopilot)
                .map_err(|e| format!("cannot create {}: {e}", path.display()))?,
        ),
        None => None,
    };
    let shm_waker: Option<ShmWaker> = shm.as_ref().map(|t| t.waker());
    let bound = if args.tcp || shm.is_some() {
        None
    } else {
        Some(
            UdpTransport::bind("127.0.0.1:0".parse().expect("literal"))
                .map_err(|e| format!("cannot open the simulator link: {e}"))?,
        )
    };
    let ours = bound.as_ref().map(|t| t.local_addr());
    let mut child = spawn_plant(&plant, args, sitl, ours, shm_path.as_deref(), spin_us)?;
    let pid = child.id();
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
        .map_err(|e| format!("cannot watch the plant: {e}"))?;
    let hil_link = HilLink {
        bound,
        shm,
        spin: std::time::Duration::from_micros(spin_us),
    };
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
            run_autopilot(args, stop.clone(), hil_link)
        });
        // stop when the plant ends (a --duration ran out, or it failed): at once, waking the
        // control loop from its wait with an empty datagram
        if let Ok(Ended::Plant(status)) = ended.recv() {
            if !status.as_ref().is_ok_and(|s| s.success()) && !stop.load(Ordering::Relaxed) {
                log::error!("sitl: firmware-sim exited with {status:?}");
            }
            stop.store(true, Ordering::SeqCst);
            if let (Some(addr), Ok(sock)) = (ours, std::net::UdpSocket::bind("127.0.0.1:0")) {
                let _ = sock.send_to(&[], addr);
            }
            if let Some(w) = &shm_waker {
                w.wake();
            }
            plant_status = Some(status);
        }
        autopilot
            .join()
            .unwrap_or_else(|_| Err("the autopilot thread panicked".into()))
    });
    if plant_status.is_some() {
        return result;
    }
    // the autopilot stopped first (Ctrl-C reached the plant too: same process group); give
    // the plant a moment to print its summary
    unsafe {
        libc::kill(pid as i32, libc::SIGINT);
    }
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
    while let Some(left) = deadline.checked_duration_since(std::time::Instant::now()) {
        if let Ok(Ended::Plant(_)) = ended.recv_timeout(left) {
            return result;
        }
    }
    unsafe {
        libc::kill(pid as i32, libc::SIGKILL);
    }
    let _ = ended.recv_timeout(std::time::Duration::from_secs(2));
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
        None | Some(Cmd::Run) => {
            let spin = std::time::Duration::from_micros(cli.autopilot.spin_us.unwrap_or(0));
            run_autopilot(
                &cli.autopilot,
                stop,
                HilLink {
                    spin,
                    ..Default::default()
                },
            )
        }
        Some(Cmd::Sitl(s)) => sitl(&cli.autopilot, s, stop),
        Some(Cmd::Params) => {
            print!("{}", kestrel::params::markdown());
            Ok(())
        }
        Some(Cmd::Lqr) => build_autopilot(&cli.autopilot).and_then(|(ap, _)| lqr_json(&ap)),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("kestrel: {e}");
            ExitCode::from(2)
        }
    }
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
