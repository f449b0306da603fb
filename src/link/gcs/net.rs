//! The links' shell: one tokio task per link on a small single-threaded runtime of its own
//! thread. A task waits on its socket, the control loop's replies and telemetry, and its clock's
//! next work (a heartbeat, a retry) at once, hands each event to its `GcsLink`, and sends what that queued — never blocking
//! (a full socket or connection queue drops the frame and counts it).

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::{mpsc, watch};

use super::tcp_slots::{self, Slot};
use super::{GcsLink, LinkCounters, ToLink, MAX_TCP_CLIENTS};
use crate::link::codec::StreamFramer;
use crate::link::telemetry::Snapshot;

/// A task sleeps until its link's wall-clock work is due (the next heartbeat, a mission
/// upload's retry), at most this long (it looks at the stop flag then): a fixed 100 ms tick
/// woke the thread 10 times a second per link.
const MAX_SLEEP: Duration = Duration::from_secs(1);
/// A tick comes at least this long after the last one (the clock's work moves its time on).
const MIN_TICK: Duration = Duration::from_millis(1);
/// Frames queued for one TCP client at most; beyond, dropped (a stalled client must not hold
/// the link), and one whose queue stays full is dropped itself (`tcp_slots`).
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
    set_buffer(socket.as_raw_fd(), libc::SO_RCVBUF, bytes);
}

/// A TCP client's kernel send buffer, bytes: what a client that does not read holds of ours
/// stays small, and it is found out (its queue full) sooner than behind megabytes autotuned.
const TCP_SEND_BUFFER: usize = 64 << 10;

fn set_buffer(fd: std::os::fd::RawFd, option: libc::c_int, bytes: usize) {
    let value = bytes as libc::c_int;
    // SAFETY: a valid socket and a c_int option of the size given
    let _ = unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            option,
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
                // one waiter on the control loop's snapshots, which wakes the link tasks from
                // this thread: with each task waiting on it, one snapshot woke the thread once
                // per task
                let (woken_tx, woken) = watch::channel(());
                if let Some(t) = tasks.first() {
                    let mut upstream = t.telemetry.clone();
                    tokio::spawn(async move {
                        while upstream.changed().await.is_ok() {
                            upstream.borrow_and_update();
                            woken_tx.send_replace(());
                        }
                        // woken_tx goes: the links see the telemetry closed
                    });
                }
                let mut handles = Vec::new();
                for t in tasks {
                    handles.push(tokio::spawn(run(t, woken.clone(), stop.clone())));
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

/// A link's view of the snapshots: the latest (read when it wakes) and the signal that one was
/// sent to wake the links.
struct Telemetry {
    latest: watch::Receiver<Snapshot>,
    woken: watch::Receiver<()>,
}

async fn run(t: LinkTask, woken: watch::Receiver<()>, stop: Arc<AtomicBool>) -> GcsLink {
    let LinkTask {
        link,
        socket,
        replies,
        telemetry,
    } = t;
    let telemetry = Telemetry {
        latest: telemetry,
        woken,
    };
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

/// Brings the link up to the latest snapshot before it answers a client: the control loop
/// replaces it without waking the links when no stream is due, so what the link holds may be
/// older (offboard setpoints are converted with it, requested messages made of it).
fn refresh(link: &mut GcsLink, telemetry: &Telemetry, now: Instant) {
    if telemetry.latest.borrow().time_us != link.snapshot_time() {
        let s = telemetry.latest.borrow().clone();
        link.on_snapshot(s, now);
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
    telemetry: &mut Telemetry,
    telemetry_open: bool,
    tick_at: Instant,
) -> Event {
    tokio::select! {
        biased;
        m = replies.recv(), if replies_open => m.map_or(Event::RepliesClosed, Event::Reply),
        r = telemetry.woken.changed(), if telemetry_open => {
            if r.is_ok() { Event::Snapshot } else { Event::TelemetryClosed }
        }
        _ = tokio::time::sleep_until(tick_at.into()) => Event::Tick,
    }
}

/// Handles one shared event; false when the task should stop.
fn on_event(
    link: &mut GcsLink,
    e: Event,
    telemetry: &mut Telemetry,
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
            telemetry.woken.borrow_and_update();
            let s = telemetry.latest.borrow_and_update().clone();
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
    // both closed: the control loop has ended (it holds the senders), and the stop flag is set
    // right after; nothing is left to do (waiting for the flag cost up to one sleep)
    open.0 || open.1
}

/// When the link's next tick is to come: when its clock's work is due, within
/// [`MAX_SLEEP`] from now and after [`MIN_TICK`] from the last tick.
struct Ticker {
    last: Option<Instant>,
}

impl Ticker {
    fn next(&self, link: &GcsLink) -> Instant {
        let at = link.next_tick().min(Instant::now() + MAX_SLEEP);
        self.last.map_or(at, |t| at.max(t + MIN_TICK))
    }
}

async fn run_udp(
    mut link: GcsLink,
    socket: tokio::net::UdpSocket,
    mut replies: mpsc::UnboundedReceiver<ToLink>,
    mut telemetry: Telemetry,
    stop: Arc<AtomicBool>,
) -> GcsLink {
    let mut buf = vec![0u8; 65536];
    let mut datagrams = Vec::new();
    // the first tick after the first turn of the runtime (before it, the socket is not known
    // to be writable and the first heartbeat would be dropped)
    let mut ticker = Ticker {
        last: Some(Instant::now()),
    };
    let mut open = (true, true);
    let demand = telemetry.latest.borrow().demand.slot();
    loop {
        tokio::select! {
            biased;
            e = common(&mut replies, open.0, &mut telemetry, open.1, ticker.next(&link)) => {
                if matches!(e, Event::Tick) {
                    ticker.last = Some(Instant::now());
                }
                if !on_event(&mut link, e, &mut telemetry, &mut open, &stop) {
                    break;
                }
            }
            r = socket.recv_from(&mut buf) => {
                // ICMP errors from a peer that went away surface here: nothing was received
                if let Ok((n, from)) = r {
                    let now = Instant::now();
                    refresh(&mut link, &telemetry, now);
                    link.on_bytes(&buf[..n], from, now);
                }
            }
        }
        for (to, bytes, frames) in pack(link.out.drain(..), &mut datagrams) {
            if socket.try_send_to(bytes, to).is_err() {
                link.counters.send_failures += frames;
            }
        }
        demand.set(link.next_stream_due());
    }
    link
}

/// Frames to one peer go out packed into datagrams of at most this many bytes, as PX4 packs
/// its messages: one system call, and one wake-up of the receiver, per datagram rather than per
/// frame. Below the Ethernet MTU, so that a remote ground station's path does not fragment them.
const MAX_DATAGRAM: usize = 1200;

/// The frames each peer is sent, in their order, packed into datagrams: (peer, bytes, frames in
/// them). `datagrams` keeps the buffers from one event to the next.
fn pack(
    out: impl Iterator<Item = (SocketAddr, Vec<u8>)>,
    datagrams: &mut Vec<(SocketAddr, Vec<u8>, u64)>,
) -> impl Iterator<Item = (SocketAddr, &[u8], u64)> {
    let mut used = 0;
    for (to, frame) in out {
        // the peer's last datagram, if this frame still fits in it
        let open = datagrams[..used]
            .iter()
            .rposition(|(t, _, _)| *t == to)
            .filter(|&i| datagrams[i].1.len() + frame.len() <= MAX_DATAGRAM);
        let i = open.unwrap_or_else(|| {
            if used == datagrams.len() {
                datagrams.push((to, Vec::with_capacity(MAX_DATAGRAM), 0));
            }
            let d = &mut datagrams[used];
            d.0 = to;
            d.1.clear();
            d.2 = 0;
            used += 1;
            used - 1
        });
        datagrams[i].1.extend_from_slice(&frame);
        datagrams[i].2 += 1;
    }
    datagrams[..used]
        .iter()
        .map(|(to, bytes, frames)| (*to, &bytes[..], *frames))
}

/// What a TCP client's reader tells its link.
enum FromClient {
    Bytes(Vec<u8>),
    Closed,
}

/// One TCP client: its queue to its writer, its slot's activity, and its two tasks (aborted
/// when it is dropped, which closes the connection).
struct Client {
    /// Which connection this is (an address may come back on a later one).
    id: u64,
    tx: mpsc::Sender<Vec<u8>>,
    slot: Slot,
    tasks: [tokio::task::AbortHandle; 2],
}

/// Closes a client's connection and frees its slot.
fn drop_client(link: &mut GcsLink, clients: &mut HashMap<SocketAddr, Client>, addr: SocketAddr) {
    if let Some(c) = clients.remove(&addr) {
        for t in &c.tasks {
            t.abort();
        }
        link.disconnected(addr);
    }
}

async fn run_tcp(
    mut link: GcsLink,
    listener: tokio::net::TcpListener,
    mut replies: mpsc::UnboundedReceiver<ToLink>,
    mut telemetry: Telemetry,
    stop: Arc<AtomicBool>,
) -> GcsLink {
    // the first tick after the first turn of the runtime (before it, the socket is not known
    // to be writable and the first heartbeat would be dropped)
    let mut ticker = Ticker {
        last: Some(Instant::now()),
    };
    let mut open = (true, true);
    // each client's reader hands whole frames over this (bounded: a flooding client waits)
    let (in_tx, mut in_rx) = mpsc::channel::<(SocketAddr, u64, FromClient)>(256);
    let mut clients: HashMap<SocketAddr, Client> = HashMap::new();
    let mut next_id = 0u64;
    let demand = telemetry.latest.borrow().demand.slot();
    loop {
        tokio::select! {
            biased;
            e = common(&mut replies, open.0, &mut telemetry, open.1, ticker.next(&link)) => {
                if matches!(e, Event::Tick) {
                    ticker.last = Some(Instant::now());
                }
                if !on_event(&mut link, e, &mut telemetry, &mut open, &stop) {
                    break;
                }
            }
            Some((from, id, m)) = in_rx.recv() => {
                // what a dropped client's reader had sent before it was aborted
                let Some(c) = clients.get_mut(&from).filter(|c| c.id == id) else { continue };
                match m {
                    FromClient::Bytes(b) => {
                        let now = Instant::now();
                        c.slot.received(now);
                        refresh(&mut link, &telemetry, now);
                        link.on_bytes(&b, from, now);
                    }
                    FromClient::Closed => {
                        drop_client(&mut link, &mut clients, from);
                        log::info!("{} link: {from} disconnected", link.config.name);
                    }
                }
            },
            r = listener.accept() => {
                let Ok((stream, from)) = r else { continue };
                let now = Instant::now();
                if clients.len() >= MAX_TCP_CLIENTS {
                    let slots = clients.iter().map(|(a, c)| (*a, c.slot));
                    let Some(idle) = tcp_slots::evict(slots) else {
                        link.counters.connections_refused += 1;
                        continue;
                    };
                    drop_client(&mut link, &mut clients, idle);
                    link.counters.tcp_evicted += 1;
                    log::debug!("{} link: {idle} evicted, idle longest, for {from}", link.config.name);
                }
                let _ = stream.set_nodelay(true);
                set_buffer(std::os::fd::AsRawFd::as_raw_fd(&stream), libc::SO_SNDBUF, TCP_SEND_BUFFER);
                let (mut read, mut write) = stream.into_split();
                let (tx, mut rx) = mpsc::channel::<Vec<u8>>(TCP_QUEUE);
                let writer = tokio::spawn(async move {
                    while let Some(frame) = rx.recv().await {
                        if write.write_all(&frame).await.is_err() {
                            break;
                        }
                    }
                });
                let in_tx = in_tx.clone();
                next_id += 1;
                let id = next_id;
                let reader = tokio::spawn(async move {
                    let mut framer = StreamFramer::default();
                    let mut buf = vec![0u8; 4096];
                    loop {
                        match read.read(&mut buf).await {
                            Ok(0) | Err(_) => break,
                            Ok(n) => {
                                let frames = framer.push(&buf[..n]);
                                if !frames.is_empty()
                                    && in_tx.send((from, id, FromClient::Bytes(frames))).await.is_err()
                                {
                                    return;
                                }
                            }
                        }
                    }
                    let _ = in_tx.send((from, id, FromClient::Closed)).await;
                });
                let tasks = [writer.abort_handle(), reader.abort_handle()];
                clients.insert(from, Client { id, tx, slot: Slot::new(now), tasks });
                log::info!("{} link: {from} connected", link.config.name);
                link.connected(from, now);
            }
        }
        let now = Instant::now();
        let mut stalled = Vec::new();
        for (to, frame) in link.out.drain(..) {
            let Some(c) = clients.get_mut(&to) else {
                link.counters.send_failures += 1;
                continue;
            };
            let queued = c.tx.try_send(frame).is_ok();
            if !queued {
                link.counters.send_failures += 1;
            }
            if c.slot.sent(queued, now) && !stalled.contains(&to) {
                stalled.push(to);
            }
        }
        for addr in stalled {
            drop_client(&mut link, &mut clients, addr);
            link.counters.tcp_stalled += 1;
            log::debug!(
                "{} link: {addr} dropped: its connection did not drain for {} s",
                link.config.name,
                tcp_slots::STALL_LIMIT.as_secs()
            );
        }
        demand.set(link.next_stream_due());
    }
    link
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_peer_s_frames_go_in_order_in_datagrams_of_at_most_the_limit() {
        let (a, b): (SocketAddr, SocketAddr) = (
            "127.0.0.1:14550".parse().unwrap(),
            "127.0.0.1:14540".parse().unwrap(),
        );
        let mut datagrams = Vec::new();
        // a broadcast's frames alternate between the peers; 30 frames of 100 bytes each
        let out: Vec<_> = (0..30u8)
            .flat_map(|k| [(a, vec![k; 100]), (b, vec![k; 100])])
            .collect();
        let got: Vec<_> = pack(out.into_iter(), &mut datagrams)
            .map(|(to, bytes, n)| (to, bytes.to_vec(), n))
            .collect();
        for peer in [a, b] {
            let mine: Vec<_> = got.iter().filter(|d| d.0 == peer).collect();
            assert!(mine.iter().all(|d| d.1.len() <= MAX_DATAGRAM));
            assert_eq!(mine.iter().map(|d| d.2).collect::<Vec<_>>(), [12, 12, 6]);
            let bytes: Vec<u8> = mine.iter().flat_map(|d| d.1.clone()).collect();
            let want: Vec<u8> = (0..30u8).flat_map(|k| vec![k; 100]).collect();
            assert_eq!(bytes, want);
        }
        // the next event's frames reuse the buffers, and only its own go out
        let again: Vec<_> = pack([(b, vec![7u8; 10])].into_iter(), &mut datagrams)
            .map(|(to, bytes, n)| (to, bytes.to_vec(), n))
            .collect();
        assert_eq!(again, [(b, vec![7u8; 10], 1)]);
        assert_eq!(pack(std::iter::empty(), &mut datagrams).count(), 0);
    }
}
