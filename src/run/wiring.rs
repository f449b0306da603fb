//! The autopilot process's wiring: the ground-station links opened, the telemetry log, the
//! stored lists, the control loop started on its simulator link, and the summary at the end.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::sync_channel;
use std::sync::{Arc, Mutex};

use super::{build_autopilot, Addresses, AutopilotArgs};
use crate::link::gcs::net::{LinkTask, Socket};
use crate::link::gcs::{identity, tlog::Tlog, GcsLink, LinkConfig};
use crate::link::shm::ShmTransport;
use crate::link::telemetry::Snapshot;
use crate::link::transport::{TcpClientTransport, Transport, UdpTransport};
use crate::scheduler::{ControlLoop, LoopLinks};

/// How `sitl` hands the autopilot its simulator link: a socket bound before the plant
/// started (the plant was told to send there first), and the spin for an unpaced plant.
#[derive(Default)]
pub(crate) struct HilLink {
    pub(crate) bound: Option<UdpTransport>,
    /// `--hil-transport shm`: the mapping the plant was told to attach to.
    pub(crate) shm: Option<ShmTransport>,
    pub(crate) spin: std::time::Duration,
}

/// What a run of the autopilot left: its telemetry log, and how many samples of the plant it
/// took (None while the control loop runs, so also after a panic in it).
#[derive(Debug, Default)]
pub(crate) struct RunInfo {
    tlog: Option<PathBuf>,
    samples: Option<u64>,
}

/// A run that failed before the plant's first sample (a plant that refused its flags or could
/// not write its truth log, a link that could not open) keeps no telemetry log: it would hold
/// a few heartbeats of nothing.
pub(crate) fn discard_unused_tlog(info: &RunInfo) {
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
pub(crate) fn run_autopilot(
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
        .map(crate::link::gcs::missions::Store::beside);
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
    for kind in crate::commander::mission_items::MissionKind::ALL {
        let items = lists[kind.index()].clone();
        if !items.is_empty() {
            log::info!("{} of {} items read", kind.name(), items.len());
            autopilot.set_mission(kind, items);
        }
    }
    let missions = Arc::new(Mutex::new(
        crate::link::gcs::mission_protocol::Protocol::with_lists(lists),
    ));
    let i = args.instance;
    let system_id = autopilot.params.get("MAV_SYS_ID") as u8;
    // every port from the plan, unless a flag gave it (src/run/ports.rs)
    let ports = Addresses::of(args)?;
    let hil = ports.hil;
    let tcp = ports.tcp.map(|bind| (bind, ports.tcp_explicit));
    let mut links = vec![
        LinkConfig {
            name: "gcs",
            bind: ports.gcs_bind,
            default_peer: Some(ports.gcs_target),
            system_id,
            tcp: false,
        },
        LinkConfig {
            name: "api",
            bind: ports.api_bind,
            default_peer: Some(ports.api_target),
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
    // one key and one clock for every link (SETUP_SIGNING on any of them rotates it for all)
    let signing =
        crate::link::gcs::signing::from_flags(args.signing_key.as_deref(), args.require_signing)?
            .map(|config| {
                log::info!(
                    "MAVLink 2 signing with the key in {}{}",
                    config.key_path.display(),
                    if config.require {
                        ": required on every link"
                    } else {
                        " (unsigned messages accepted: --require-signing refuses them)"
                    }
                );
                crate::link::gcs::signing::Shared::new(&config)
            });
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
        // link ids: 0 GCS, 1 API, 2 TCP (one stream each, so replay checks never mix them)
        link.signing = signing
            .as_ref()
            .map(|s| crate::link::gcs::signing::LinkSigning::new(s.clone(), index as u8));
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
    let links_thread = crate::link::gcs::net::spawn(tasks, stop.clone())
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
        l.may_hold = args.start_held || args.allow_sim_hold;
        l.run(&stop);
        (l.counters.to_string(), l.counters.sensor_messages)
    } else if let Some(mut transport) = hil_link.shm {
        transport.set_spin(hil_link.spin);
        let mut l = ControlLoop::new(autopilot, transport, hil, system_id, links, loop_dt);
        l.start_held = args.start_held;
        l.may_hold = args.start_held || args.allow_sim_hold;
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
        l.may_hold = args.start_held || args.allow_sim_hold;
        l.run(&stop);
        (l.counters.to_string(), l.counters.sensor_messages)
    };
    info.samples = Some(samples);
    stop.store(true, Ordering::Relaxed);
    eprintln!("kestrel summary\n{summary}");
    for (name, counters) in links_thread.join().unwrap_or_default() {
        eprintln!("  {name} link           {counters}");
    }
    if let Some(s) = &signing {
        s.save_timestamp(true);
    }
    Ok(())
}
