//! The links' shell: one tokio task per link on a small single-threaded runtime of its own
//! thread. A task waits on its socket, the control loop's replies and telemetry, and a 100 ms
//! tick at once, hands each event to its `GcsLink`, and sends what that queued — never blocking
//! (a full socket or connection queue drops the frame and counts it).

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::{mpsc, watch};

use super::{GcsLink, LinkCounters, ToLink, MAX_TCP_CLIENTS};
use crate::link::codec::StreamFramer;
use crate::link::telemetry::Snapshot;

/// How often a task looks at the stop flag and the wall clock.
const TICK: Duration = Duration::from_millis(100);
/// Frames queued for one TCP client at most; beyond, dropped (a stalled client must not hold
/// the link).
const TCP_QUEUE: usize = 512;
/// The UDP sockets' receive buffer, bytes: a client's burst (a parameter upload, a flood) must
/// wait for a link that a loaded machine starves, not be dropped by the kernel (Linux caps it
/// at net.core.rmem_max).
const RECEIVE_BUFFER: usize = 2 << 20;

/// A link's socket, bound before the runtime starts (so a taken port is an error at start).
pub enum Socket {
    Udp(std::net::UdpSocket),
    Tcp(std::net::TcpListener),
}

impl Socket {
    pub fn bind(addr: SocketAddr, tcp: bool) -> std::io::Result<Socket> {
        if tcp {
            let l = std::net::TcpListener::bind(addr)?;
            l.set_nonblocking(true)?;
            Ok(Socket::Tcp(l))
        } else {
            let s = std::net::UdpSocket::bind(addr)?;
            s.set_nonblocking(true)?;
            set_receive_buffer(&s, RECEIVE_BUFFER);
            Ok(Socket::Udp(s))
        }
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        match self {
            Socket::Udp(s) => s.local_addr(),
            Socket::Tcp(l) => l.local_addr(),
        }
    }
}

/// SO_RCVBUF; a refusal leaves the system's default, which still works, only drops sooner.
fn set_receive_buffer(socket: &std::net::UdpSocket, bytes: usize) {
    use std::os::fd::AsRawFd;
    let value = bytes as libc::c_int;
    // SAFETY: a valid socket and a c_int option of the size given
    let _ = unsafe {
        libc::setsockopt(
            socket.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&value as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
}

/// One link with its socket and its ends of the control loop's channels.
pub struct LinkTask {
    pub link: GcsLink,
    pub socket: Socket,
    pub replies: mpsc::UnboundedReceiver<ToLink>,
    pub telemetry: watch::Receiver<Snapshot>,
}

/// Starts the links' thread; it ends when `stop` is set and returns each link's name and
/// counters.
pub fn spawn(
    tasks: Vec<LinkTask>,
    stop: Arc<AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<Vec<(&'static str, LinkCounters)>>> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()?;
    std::thread::Builder::new()
        .name("links".into())
        .spawn(move || {
            runtime.block_on(async move {
                let mut handles = Vec::new();
                for t in tasks {
                    handles.push(tokio::spawn(run(t, stop.clone())));
                }
                let mut out = Vec::new();
                for h in handles {
                    if let Ok(link) = h.await {
                        out.push((link.config.name, link.counters()));
                    }
                }
                out
            })
        })
}

async fn run(t: LinkTask, stop: Arc<AtomicBool>) -> GcsLink {
    let LinkTask {
        link,
        socket,
        replies,
        telemetry,
    } = t;
    match socket {
        Socket::Udp(s) => match tokio::net::UdpSocket::from_std(s) {
            Ok(s) => run_udp(link, s, replies, telemetry, stop).await,
            Err(e) => {
                log::error!("{} link: {e}", link.config.name);
                link
            }
        },
        Socket::Tcp(l) => match tokio::net::TcpListener::from_std(l) {
            Ok(l) => run_tcp(link, l, replies, telemetry, stop).await,
            Err(e) => {
                log::error!("{} link: {e}", link.config.name);
                link
            }
        },
    }
}

/// What woke a task.
enum Event {
    Reply(ToLink),
    RepliesClosed,
    Snapshot,
    TelemetryClosed,
    Tick,
}

/// The events all links share, awaited together.
async fn common(
    replies: &mut mpsc::UnboundedReceiver<ToLink>,
    replies_open: bool,
    telemetry: &mut watch::Receiver<Snapshot>,
    telemetry_open: bool,
    tick: &mut tokio::time::Interval,
) -> Event {
    tokio::select! {
        biased;
        m = replies.recv(), if replies_open => m.map_or(Event::RepliesClosed, Event::Reply),
        r = telemetry.changed(), if telemetry_open => {
            if r.is_ok() { Event::Snapshot } else { Event::TelemetryClosed }
        }
        _ = tick.tick() => Event::Tick,
    }
}

/// Handles one shared event; false when the task should stop.
fn on_event(
    link: &mut GcsLink,
    e: Event,
    telemetry: &mut watch::Receiver<Snapshot>,
    open: &mut (bool, bool),
    stop: &AtomicBool,
) -> bool {
    let now = Instant::now();
    match e {
        Event::Reply(m) => link.on_reply(m, now),
        // the control loop has ended (it holds the senders) and we are stopping: at once
        Event::RepliesClosed | Event::TelemetryClosed if stop.load(Ordering::Relaxed) => {
            return false
        }
        Event::RepliesClosed => open.0 = false,
        Event::Snapshot => {
            let s = telemetry.borrow_and_update().clone();
            link.on_snapshot(s, now);
        }
        Event::TelemetryClosed => open.1 = false,
        Event::Tick => {
            if stop.load(Ordering::Relaxed) {
                return false;
            }
            link.tick(now);
        }
    }
    true
}

fn ticker() -> tokio::time::Interval {
    let mut tick = tokio::time::interval(TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tick
}

async fn run_udp(
    mut link: GcsLink,
    socket: tokio::net::UdpSocket,
    mut replies: mpsc::UnboundedReceiver<ToLink>,
    mut telemetry: watch::Receiver<Snapshot>,
    stop: Arc<AtomicBool>,
) -> GcsLink {
    let mut buf = vec![0u8; 65536];
    let mut tick = ticker();
    let mut open = (true, true);
    loop {
        tokio::select! {
            biased;
            e = common(&mut replies, open.0, &mut telemetry, open.1, &mut tick) => {
                if !on_event(&mut link, e, &mut telemetry, &mut open, &stop) {
                    break;
                }
            }
            r = socket.recv_from(&mut buf) => {
                // ICMP errors from a peer that went away surface here: nothing was received
                if let Ok((n, from)) = r {
                    link.on_bytes(&buf[..n], from, Instant::now());
                }
            }
        }
        for (to, frame) in link.out.drain(..) {
            if socket.try_send_to(&frame, to).is_err() {
                link.counters.send_failures += 1;
            }
        }
    }
    link
}

/// What a TCP client's reader tells its link.
enum FromClient {
    Bytes(Vec<u8>),
    Closed,
}

async fn run_tcp(
    mut link: GcsLink,
    listener: tokio::net::TcpListener,
    mut replies: mpsc::UnboundedReceiver<ToLink>,
    mut telemetry: watch::Receiver<Snapshot>,
    stop: Arc<AtomicBool>,
) -> GcsLink {
    let mut tick = ticker();
    let mut open = (true, true);
    // each client's reader hands whole frames over this (bounded: a flooding client waits)
    let (in_tx, mut in_rx) = mpsc::channel::<(SocketAddr, FromClient)>(256);
    let mut writers: HashMap<SocketAddr, mpsc::Sender<Vec<u8>>> = HashMap::new();
    loop {
        tokio::select! {
            biased;
            e = common(&mut replies, open.0, &mut telemetry, open.1, &mut tick) => {
                if !on_event(&mut link, e, &mut telemetry, &mut open, &stop) {
                    break;
                }
            }
            Some((from, m)) = in_rx.recv() => match m {
                FromClient::Bytes(b) => link.on_bytes(&b, from, Instant::now()),
                FromClient::Closed => {
                    writers.remove(&from);
                    link.disconnected(from);
                    log::info!("{} link: {from} disconnected", link.config.name);
                }
            },
            r = listener.accept() => {
                let Ok((stream, from)) = r else { continue };
                if writers.len() >= MAX_TCP_CLIENTS {
                    link.counters.connections_refused += 1;
                    drop(stream);
                    continue;
                }
                let _ = stream.set_nodelay(true);
                let (mut read, mut write) = stream.into_split();
                let (tx, mut rx) = mpsc::channel::<Vec<u8>>(TCP_QUEUE);
                writers.insert(from, tx);
                tokio::spawn(async move {
                    while let Some(frame) = rx.recv().await {
                        if write.write_all(&frame).await.is_err() {
                            break;
                        }
                    }
                });
                let in_tx = in_tx.clone();
                tokio::spawn(async move {
                    let mut framer = StreamFramer::default();
                    let mut buf = vec![0u8; 4096];
                    loop {
                        match read.read(&mut buf).await {
                            Ok(0) | Err(_) => break,
                            Ok(n) => {
                                let frames = framer.push(&buf[..n]);
                                if !frames.is_empty()
                                    && in_tx.send((from, FromClient::Bytes(frames))).await.is_err()
                                {
                                    return;
                                }
                            }
                        }
                    }
                    let _ = in_tx.send((from, FromClient::Closed)).await;
                });
                log::info!("{} link: {from} connected", link.config.name);
                link.connected(from, Instant::now());
            }
        }
        for (to, frame) in link.out.drain(..) {
            match writers.get(&to) {
                Some(w) if w.try_send(frame).is_ok() => {}
                _ => link.counters.send_failures += 1,
            }
        }
    }
    link
}
