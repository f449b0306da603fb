//! Byte transports for MAVLink links: UDP sockets, a TCP server taking one peer at a time (as
//! PX4's simulators serve), and a TCP client (as PX4 connects to them). Each yields decoded
//! batches with the sender's address; what arrives is untrusted and only decoded here.

use std::io::Write;
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;

use super::codec::{decode_datagram, decode_raw, DecodedDatagram};

/// A byte transport: datagrams (UDP) or a framed stream (TCP).
pub trait Transport {
    /// The next batch of messages, or None when `timeout` passed first.
    fn recv(&mut self, timeout: Duration) -> Option<(SocketAddr, DecodedDatagram)>;
    fn send_to(&mut self, peer: SocketAddr, bytes: &[u8]);
    /// Connections refused (TCP: a second autopilot while one is connected).
    fn refused_connections(&self) -> u64 {
        0
    }
    fn local_addr(&self) -> SocketAddr;
    /// Unpaced links (`--speed max`): before blocking, `recv` may busy-poll for up to `limit`
    /// (adapted to how soon answers came lately); zero turns it off. Transports that cannot
    /// spin ignore it.
    fn set_spin(&mut self, _limit: Duration) {}
    /// Datagrams this end dropped or refused below the MAVLink layer (shared memory: a full
    /// ring, an oversized datagram, a slot no peer should write).
    fn dropped_datagrams(&self) -> u64 {
        0
    }
    /// When the last datagram `recv` returned arrived (None: this transport does not stamp
    /// arrivals; the caller's own clock at the return is all there is).
    fn last_arrival(&self) -> Option<Instant> {
        None
    }
    /// Asks the transport to stamp arrivals from now on; true when it does (then
    /// `last_arrival` answers, and a paced caller may take what came while it slept).
    fn stamp_arrivals(&mut self) -> bool {
        false
    }
}

/// How long a receive busy-polls before it blocks: long enough to catch an answer that comes
/// as soon as the recent ones did (a wake-up from a blocking wait costs tens of µs across
/// cores), never longer than `limit`, and down to nothing while answers take longer than
/// `limit` (a stalled or slow peer costs no CPU). Pure: the waits come in.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SpinBudget {
    limit: Duration,
    budget: Duration,
}

impl SpinBudget {
    /// Spinning of at most `limit` (zero: never), starting at the limit.
    pub fn new(limit: Duration) -> Self {
        Self {
            limit,
            budget: limit,
        }
    }

    /// The most any receive may spin (zero: spinning is off).
    pub fn limit(&self) -> Duration {
        self.limit
    }

    /// How long the next receive may spin.
    pub fn budget(&self) -> Duration {
        self.budget
    }

    /// A receive waited `waited` (from its first empty poll to the datagram): the next one
    /// spins twice that, within the limit; a wait past the limit halves the budget (after a
    /// few, under a microsecond, it is off until an answer within the limit comes again).
    pub fn waited(&mut self, waited: Duration) {
        if waited <= self.limit {
            self.budget = (waited * 2).clamp(Duration::from_micros(2), self.limit);
        } else {
            self.budget /= 2;
            if self.budget < Duration::from_micros(1) {
                self.budget = Duration::ZERO;
            }
        }
    }
}

pub struct UdpTransport {
    socket: UdpSocket,
    buf: Vec<u8>,
    spin: SpinBudget,
    /// The SO_RCVTIMEO now set (None: not yet).
    read_timeout: Option<Duration>,
    /// SO_TIMESTAMPNS is on: each datagram comes with the kernel's arrival time.
    stamping: bool,
    /// The last datagram's arrival (stamping) on this process's monotonic clock.
    arrival: Option<Instant>,
}

/// Room for one SCM_TIMESTAMPNS control message (a timespec), aligned for cmsghdr.
#[repr(C, align(8))]
struct StampBuf([u8; 64]);

/// The arrival time a datagram's SCM_TIMESTAMPNS gives (the realtime clock) on the monotonic
/// clock, by how long ago it was: a step of the realtime clock between the two readings is the
/// only error.
fn arrival_instant(stamp: libc::timespec) -> Instant {
    let now = Instant::now();
    let real = clock_ns(libc::CLOCK_REALTIME) as i128;
    let ago = (real - (stamp.tv_sec as i128 * 1_000_000_000 + stamp.tv_nsec as i128))
        .clamp(0, 1_000_000_000_000) as u64;
    now.checked_sub(Duration::from_nanos(ago)).unwrap_or(now)
}

/// A clock's reading, ns: CLOCK_REALTIME against SO_TIMESTAMPNS, CLOCK_MONOTONIC for the
/// shared-memory slots' posting times.
pub(crate) fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to fill
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Waits this long or longer block in one `recvfrom` under SO_RCVTIMEO (one syscall per
/// receive, woken by the datagram itself); SO_RCVTIMEO counts in kernel ticks (4 ms at 250 Hz),
/// so it is set to a whole number of these, at most the wait, and shorter waits use ppoll.
const COARSE_WAIT: Duration = Duration::from_millis(10);

/// The SO_RCVTIMEO for a wait of `left` (at least [`COARSE_WAIT`]): a multiple of it, never
/// longer than the wait, so that a caller's deadline is never overrun.
fn coarse_timeout(left: Duration) -> Duration {
    let step = COARSE_WAIT.as_nanos();
    Duration::from_nanos(((left.as_nanos() / step) * step).min(u64::MAX as u128) as u64)
}

fn sockaddr_of(addr: SocketAddr) -> (libc::sockaddr_storage, libc::socklen_t) {
    // SAFETY: sockaddr_storage is plain data; zeroed is a valid (AF_UNSPEC) value, and each
    // arm writes the family's own struct, which fits in it
    unsafe {
        let mut ss: libc::sockaddr_storage = std::mem::zeroed();
        let len = match addr {
            SocketAddr::V4(a) => {
                let sin = &mut *(&mut ss as *mut _ as *mut libc::sockaddr_in);
                sin.sin_family = libc::AF_INET as libc::sa_family_t;
                sin.sin_port = a.port().to_be();
                sin.sin_addr.s_addr = u32::from_ne_bytes(a.ip().octets());
                std::mem::size_of::<libc::sockaddr_in>()
            }
            SocketAddr::V6(a) => {
                let sin6 = &mut *(&mut ss as *mut _ as *mut libc::sockaddr_in6);
                sin6.sin6_family = libc::AF_INET6 as libc::sa_family_t;
                sin6.sin6_port = a.port().to_be();
                sin6.sin6_addr.s6_addr = a.ip().octets();
                sin6.sin6_flowinfo = a.flowinfo();
                sin6.sin6_scope_id = a.scope_id();
                std::mem::size_of::<libc::sockaddr_in6>()
            }
        };
        (ss, len as libc::socklen_t)
    }
}

fn socket_addr_of(ss: &libc::sockaddr_storage) -> Option<SocketAddr> {
    // SAFETY: the family says which struct the kernel wrote into the storage
    unsafe {
        match ss.ss_family as libc::c_int {
            libc::AF_INET => {
                let sin = &*(ss as *const _ as *const libc::sockaddr_in);
                let ip = std::net::Ipv4Addr::from(sin.sin_addr.s_addr.to_ne_bytes());
                Some(SocketAddr::from((ip, u16::from_be(sin.sin_port))))
            }
            libc::AF_INET6 => {
                let sin6 = &*(ss as *const _ as *const libc::sockaddr_in6);
                let ip = std::net::Ipv6Addr::from(sin6.sin6_addr.s6_addr);
                Some(SocketAddr::V6(std::net::SocketAddrV6::new(
                    ip,
                    u16::from_be(sin6.sin6_port),
                    sin6.sin6_flowinfo,
                    sin6.sin6_scope_id,
                )))
            }
            _ => None,
        }
    }
}

impl UdpTransport {
    pub fn bind(addr: SocketAddr) -> std::io::Result<Self> {
        // a blocking socket: long waits block in recvfrom itself (SO_RCVTIMEO), short ones in
        // ppoll (SO_RCVTIMEO rounds up to the kernel tick, far too coarse for a free-running
        // plant's sub-millisecond periods); tries and sends pass MSG_DONTWAIT
        let socket = UdpSocket::bind(addr)?;
        Ok(Self {
            socket,
            buf: vec![0; 65536],
            spin: SpinBudget::default(),
            read_timeout: None,
            stamping: false,
            arrival: None,
        })
    }

    /// Waits up to `timeout` for a datagram, leaving it for `recv`: true when one is there.
    pub fn wait_readable(&self, timeout: Duration) -> bool {
        self.readable(timeout)
    }

    /// Waits up to `timeout` for the socket to become readable.
    fn readable(&self, timeout: Duration) -> bool {
        use std::os::fd::AsRawFd;
        let mut pfd = libc::pollfd {
            fd: self.socket.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask
        let n = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        n > 0
    }
}

/// One receive.
enum Poll {
    Datagram(usize, SocketAddr),
    /// Nothing there (or, blocking, nothing within SO_RCVTIMEO; or a signal).
    Empty,
    /// ICMP errors from a peer that went away surface here: nothing was received.
    Failed,
}

impl UdpTransport {
    /// One recvfrom: MSG_DONTWAIT, or blocking under the SO_RCVTIMEO set.
    fn recv_once(&mut self, dont_wait: bool) -> Poll {
        use std::os::fd::AsRawFd;
        // SAFETY: a zeroed sockaddr_storage is valid
        let mut ss: libc::sockaddr_storage = unsafe { std::mem::zeroed() };
        let mut len = std::mem::size_of::<libc::sockaddr_storage>() as libc::socklen_t;
        let flags = if dont_wait { libc::MSG_DONTWAIT } else { 0 };
        let n = if self.stamping {
            self.recv_stamped(&mut ss, &mut len, flags)
        } else {
            // SAFETY: the buffer and the address storage are ours and as long as said
            unsafe {
                libc::recvfrom(
                    self.socket.as_raw_fd(),
                    self.buf.as_mut_ptr() as *mut libc::c_void,
                    self.buf.len(),
                    flags,
                    &mut ss as *mut _ as *mut libc::sockaddr,
                    &mut len,
                )
            }
        };
        if n >= 0 {
            return match socket_addr_of(&ss) {
                Some(from) => Poll::Datagram(n as usize, from),
                None => Poll::Empty,
            };
        }
        match std::io::Error::last_os_error().kind() {
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted => Poll::Empty,
            _ => Poll::Failed,
        }
    }

    /// One recvmsg that also takes the datagram's SCM_TIMESTAMPNS into `arrival` (the
    /// receive's own return time when the kernel gave none).
    fn recv_stamped(
        &mut self,
        ss: &mut libc::sockaddr_storage,
        len: &mut libc::socklen_t,
        flags: libc::c_int,
    ) -> isize {
        use std::os::fd::AsRawFd;
        let mut iov = libc::iovec {
            iov_base: self.buf.as_mut_ptr() as *mut libc::c_void,
            iov_len: self.buf.len(),
        };
        let mut control = StampBuf([0; 64]);
        // SAFETY: a zeroed msghdr is valid; every pointer set below outlives the call
        let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
        msg.msg_name = ss as *mut _ as *mut libc::c_void;
        msg.msg_namelen = *len;
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        msg.msg_control = control.0.as_mut_ptr() as *mut libc::c_void;
        msg.msg_controllen = control.0.len() as _;
        // SAFETY: msg describes buffers of ours, as long as said
        let n = unsafe { libc::recvmsg(self.socket.as_raw_fd(), &mut msg, flags) };
        if n < 0 {
            return n;
        }
        *len = msg.msg_namelen;
        let mut arrival = None;
        // SAFETY: the kernel filled msg_control with msg_controllen bytes of cmsghdrs, walked
        // with the libc macros; a timespec is read unaligned from its data
        unsafe {
            let mut c = libc::CMSG_FIRSTHDR(&msg);
            while !c.is_null() {
                if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SCM_TIMESTAMPNS {
                    let t = std::ptr::read_unaligned(libc::CMSG_DATA(c) as *const libc::timespec);
                    arrival = Some(arrival_instant(t));
                }
                c = libc::CMSG_NXTHDR(&msg, c);
            }
        }
        self.arrival = Some(arrival.unwrap_or_else(Instant::now));
        n
    }

    /// Blocks in one recvfrom for up to `wait` (a multiple of [`COARSE_WAIT`]).
    fn recv_blocking(&mut self, wait: Duration) -> Poll {
        if self.read_timeout != Some(wait) {
            if self.socket.set_read_timeout(Some(wait)).is_err() {
                return Poll::Failed;
            }
            self.read_timeout = Some(wait);
        }
        self.recv_once(false)
    }

    /// A datagram within `timeout`: busy-polled for the spin budget, then waited for (a long
    /// wait blocking in recvfrom, a short one in ppoll).
    fn next_datagram(&mut self, timeout: Duration) -> Option<(usize, SocketAddr)> {
        let start = Instant::now();
        let spinning = !self.spin.limit.is_zero();
        let spin = self.spin.budget().min(timeout);
        // a wait that blocks in recvfrom needs no try first: one syscall per datagram
        let try_first = !spin.is_zero() || timeout < COARSE_WAIT;
        let got = 'wait: {
            if try_first {
                loop {
                    match self.recv_once(true) {
                        Poll::Datagram(n, from) => break 'wait Some((n, from)),
                        Poll::Failed => return None,
                        Poll::Empty if timeout.is_zero() => return None,
                        Poll::Empty if start.elapsed() >= spin => break,
                        Poll::Empty => std::hint::spin_loop(),
                    }
                }
            }
            loop {
                let left = timeout.saturating_sub(start.elapsed());
                let poll = if left >= COARSE_WAIT {
                    self.recv_blocking(coarse_timeout(left))
                } else if left.is_zero() || !self.readable(left) {
                    break 'wait None;
                } else {
                    self.recv_once(true)
                };
                match poll {
                    Poll::Datagram(n, from) => break 'wait Some((n, from)),
                    Poll::Failed => return None,
                    // the wait ran out, or readable yet nothing to take (a datagram with a
                    // bad checksum is dropped late): wait on for what is left
                    Poll::Empty => {}
                }
            }
        };
        if spinning {
            // nothing at all within the timeout counts as a wait past any limit
            self.spin
                .waited(got.map_or(Duration::MAX, |_| start.elapsed()));
        }
        got
    }
}

impl Transport for UdpTransport {
    fn recv(&mut self, timeout: Duration) -> Option<(SocketAddr, DecodedDatagram)> {
        let (n, from) = self.next_datagram(timeout)?;
        Some((from, decode_datagram(&self.buf[..n])))
    }

    fn set_spin(&mut self, limit: Duration) {
        // on one CPU (or pinned to one) a spin would only keep the peer from answering
        let one_cpu = std::thread::available_parallelism().map_or(true, |n| n.get() == 1);
        self.spin = SpinBudget::new(if one_cpu { Duration::ZERO } else { limit });
    }

    fn send_to(&mut self, peer: SocketAddr, bytes: &[u8]) {
        use std::os::fd::AsRawFd;
        let (ss, len) = sockaddr_of(peer);
        // a peer that went away shows up as an error on loopback, and a full buffer drops the
        // datagram (as a nonblocking socket did): nothing to do about either here
        // SAFETY: the bytes and the address are valid for the lengths given
        unsafe {
            libc::sendto(
                self.socket.as_raw_fd(),
                bytes.as_ptr() as *const libc::c_void,
                bytes.len(),
                libc::MSG_DONTWAIT | libc::MSG_NOSIGNAL,
                &ss as *const _ as *const libc::sockaddr,
                len,
            );
        }
    }

    fn local_addr(&self) -> SocketAddr {
        self.socket
            .local_addr()
            .expect("a bound socket has an address")
    }

    fn last_arrival(&self) -> Option<Instant> {
        // (set only by a stamped receive)
        self.arrival
    }

    fn stamp_arrivals(&mut self) -> bool {
        use std::os::fd::AsRawFd;
        if !self.stamping {
            let on: libc::c_int = 1;
            // SAFETY: an int option on our socket
            let r = unsafe {
                libc::setsockopt(
                    self.socket.as_raw_fd(),
                    libc::SOL_SOCKET,
                    libc::SO_TIMESTAMPNS,
                    (&on as *const libc::c_int).cast(),
                    std::mem::size_of::<libc::c_int>() as libc::socklen_t,
                )
            };
            self.stamping = r == 0;
        }
        self.stamping
    }
}

/// The longest a TCP send may wait for a peer that does not read (its socket buffers full):
/// then the peer is dropped, as a full UDP socket drops a datagram, and the loop goes on.
const TCP_WRITE_TIMEOUT: Duration = Duration::from_secs(1);

/// Sends `bytes` on `stream` within [`TCP_WRITE_TIMEOUT`]; false (and the stream shut down, so
/// that its reader ends too) when the peer did not take them.
fn send_or_drop(stream: &mut TcpStream, bytes: &[u8]) -> bool {
    if stream.write_all(bytes).is_ok() {
        return true;
    }
    let _ = stream.shutdown(std::net::Shutdown::Both);
    false
}

/// A TCP server taking one autopilot at a time, as PX4's simulators serve it.
pub struct TcpTransport {
    local: SocketAddr,
    incoming: Receiver<(SocketAddr, DecodedDatagram)>,
    active: Arc<Mutex<Option<(SocketAddr, TcpStream)>>>,
    refused: Arc<AtomicU64>,
}

impl TcpTransport {
    pub fn bind(addr: SocketAddr) -> std::io::Result<Self> {
        let listener = TcpListener::bind(addr)?;
        let local = listener.local_addr()?;
        let (tx, incoming) = mpsc::sync_channel(1024);
        let active: Arc<Mutex<Option<(SocketAddr, TcpStream)>>> = Arc::new(Mutex::new(None));
        let refused = Arc::new(AtomicU64::new(0));
        let (active2, refused2) = (active.clone(), refused.clone());
        std::thread::Builder::new()
            .name("hil-tcp-accept".into())
            .spawn(move || {
                for stream in listener.incoming() {
                    let Ok(stream) = stream else { continue };
                    let Ok(peer) = stream.peer_addr() else {
                        continue;
                    };
                    let mut slot = active2.lock().unwrap_or_else(|e| e.into_inner());
                    if slot.is_some() {
                        refused2.fetch_add(1, Ordering::Relaxed);
                        continue; // dropped: closed
                    }
                    let _ = stream.set_nodelay(true);
                    if stream.set_write_timeout(Some(TCP_WRITE_TIMEOUT)).is_err() {
                        continue;
                    }
                    let Ok(reader) = stream.try_clone() else {
                        continue;
                    };
                    *slot = Some((peer, stream));
                    drop(slot);
                    let (tx, active3) = (tx.clone(), active2.clone());
                    std::thread::spawn(move || {
                        read_stream(reader, peer, &tx);
                        let mut slot = active3.lock().unwrap_or_else(|e| e.into_inner());
                        if slot.as_ref().is_some_and(|(p, _)| *p == peer) {
                            *slot = None;
                        }
                    });
                }
            })?;
        Ok(Self {
            local,
            incoming,
            active,
            refused,
        })
    }
}

/// Reads frames off `stream` until it closes, one message per batch.
fn read_stream(
    stream: TcpStream,
    peer: SocketAddr,
    tx: &mpsc::SyncSender<(SocketAddr, DecodedDatagram)>,
) {
    let mut reader = mavlink::MavlinkReader::new(stream);
    while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
        let mut batch = DecodedDatagram::default();
        match decode_raw(&raw) {
            Some(d) => batch.messages.push(d),
            None => batch.bad_frames = 1,
        }
        if tx.send((peer, batch)).is_err() {
            return;
        }
    }
}

impl Transport for TcpTransport {
    fn recv(&mut self, timeout: Duration) -> Option<(SocketAddr, DecodedDatagram)> {
        match self.incoming.recv_timeout(timeout) {
            Ok(batch) => Some(batch),
            Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => None,
        }
    }

    fn send_to(&mut self, peer: SocketAddr, bytes: &[u8]) {
        let mut slot = self.active.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((p, stream)) = slot.as_mut() {
            if *p == peer && !send_or_drop(stream, bytes) {
                *slot = None;
            }
        }
    }

    fn refused_connections(&self) -> u64 {
        self.refused.load(Ordering::Relaxed)
    }

    fn local_addr(&self) -> SocketAddr {
        self.local
    }
}

/// A TCP client to a simulator's server (PX4's side of `simulator_mavlink`); reconnects.
pub struct TcpClientTransport {
    server: SocketAddr,
    incoming: Receiver<(SocketAddr, DecodedDatagram)>,
    stream: Arc<Mutex<Option<TcpStream>>>,
}

impl TcpClientTransport {
    /// Connects in the background, retrying until the server answers: after 5 ms at first (a
    /// simulator started beside us listens within milliseconds), doubling up to 200 ms.
    pub fn connect(server: SocketAddr) -> Self {
        let (tx, incoming) = mpsc::sync_channel(1024);
        let stream: Arc<Mutex<Option<TcpStream>>> = Arc::new(Mutex::new(None));
        let slot = stream.clone();
        std::thread::Builder::new()
            .name("tcp-client".into())
            .spawn(move || {
                let mut retry = Duration::from_millis(5);
                loop {
                    match TcpStream::connect_timeout(&server, Duration::from_millis(500)) {
                        Ok(s) => {
                            retry = Duration::from_millis(5);
                            let _ = s.set_nodelay(true);
                            if s.set_write_timeout(Some(TCP_WRITE_TIMEOUT)).is_err() {
                                continue;
                            }
                            let Ok(reader) = s.try_clone() else { continue };
                            *slot.lock().unwrap_or_else(|e| e.into_inner()) = Some(s);
                            read_stream(reader, server, &tx);
                            *slot.lock().unwrap_or_else(|e| e.into_inner()) = None;
                        }
                        Err(_) => {
                            std::thread::sleep(retry);
                            retry = (retry * 2).min(Duration::from_millis(200));
                        }
                    }
                }
            })
            .expect("spawning a thread");
        Self {
            server,
            incoming,
            stream,
        }
    }
}

impl Transport for TcpClientTransport {
    fn recv(&mut self, timeout: Duration) -> Option<(SocketAddr, DecodedDatagram)> {
        self.incoming.recv_timeout(timeout).ok()
    }

    fn send_to(&mut self, _peer: SocketAddr, bytes: &[u8]) {
        let mut slot = self.stream.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(s) = slot.as_mut() {
            if !send_or_drop(s, bytes) {
                *slot = None;
            }
        }
    }

    fn local_addr(&self) -> SocketAddr {
        self.server
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const US: Duration = Duration::from_micros(1);

    #[test]
    fn a_tcp_peer_that_does_not_read_is_dropped_within_the_write_timeout_not_waited_for() {
        let server = TcpTransport::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let address = server.local_addr();
        let silent = TcpStream::connect(address).unwrap();
        let peer = silent.local_addr().unwrap();
        let taken = |server: &TcpTransport, who: SocketAddr| {
            let deadline = Instant::now() + Duration::from_secs(10);
            while server.active.lock().unwrap().as_ref().map(|a| a.0) != Some(who) {
                assert!(Instant::now() < deadline, "the connection was not taken");
                std::thread::sleep(Duration::from_millis(1));
            }
        };
        taken(&server, peer);
        // sends until the loopback buffers are full and the write times out (about 1 s), in a
        // thread of its own: a send that blocks for good fails the test instead of hanging it
        let (done, finished) = mpsc::channel();
        std::thread::spawn(move || {
            let mut server = server;
            let chunk = vec![0u8; 1 << 16];
            let mut sent = 0usize;
            while server.active.lock().unwrap().is_some() && sent < 1 << 30 {
                server.send_to(peer, &chunk);
                sent += chunk.len();
            }
            let _ = done.send((server, sent));
        });
        let (server, sent) = finished
            .recv_timeout(Duration::from_secs(30))
            .expect("a send to a peer that does not read blocked for 30 s");
        assert!(
            server.active.lock().unwrap().is_none(),
            "{sent} bytes taken"
        );
        // and the slot is free for the next autopilot
        let next = TcpStream::connect(address).unwrap();
        taken(&server, next.local_addr().unwrap());
        drop(silent);
    }

    #[test]
    fn the_spin_follows_the_answers_within_its_limit_and_stops_for_a_stalled_peer() {
        assert_eq!(SpinBudget::default().budget(), Duration::ZERO);
        let mut s = SpinBudget::new(50 * US);
        assert_eq!(s.budget(), 50 * US);
        s.waited(10 * US);
        assert_eq!(s.budget(), 20 * US);
        s.waited(40 * US);
        assert_eq!(s.budget(), 50 * US, "never past the limit");
        s.waited(Duration::ZERO);
        assert_eq!(s.budget(), 2 * US, "a floor for answers already queued");
        // a peer that stopped answering: halved down to nothing
        s.waited(50 * US);
        for _ in 0..3 {
            s.waited(Duration::MAX);
        }
        assert_eq!(s.budget(), Duration::from_nanos(6250));
        for _ in 0..4 {
            s.waited(Duration::from_secs(1));
        }
        assert_eq!(s.budget(), Duration::ZERO);
        // answering again within the limit: spinning again
        s.waited(7 * US);
        assert_eq!(s.budget(), 14 * US);
    }

    #[test]
    fn a_long_wait_blocks_for_whole_steps_never_past_its_deadline() {
        let ms = Duration::from_millis(1);
        assert_eq!(coarse_timeout(10 * ms), 10 * ms);
        assert_eq!(coarse_timeout(99 * ms + 7 * US), 90 * ms);
        assert_eq!(coarse_timeout(100 * ms), 100 * ms);
        assert_eq!(
            coarse_timeout(Duration::from_secs(3)),
            Duration::from_secs(3)
        );
    }

    #[test]
    fn addresses_convert_both_ways() {
        for a in [
            "127.0.0.1:14550",
            "10.1.2.3:1",
            "[::1]:4560",
            "[fe80::1%2]:5",
        ] {
            let a: SocketAddr = a.parse().unwrap();
            let (ss, len) = sockaddr_of(a);
            assert!(len as usize <= std::mem::size_of::<libc::sockaddr_storage>());
            assert_eq!(socket_addr_of(&ss), Some(a));
        }
    }

    #[test]
    fn a_stamping_transport_gives_each_datagram_its_arrival_time() {
        let mut t = UdpTransport::bind("127.0.0.1:0".parse().unwrap()).unwrap();
        let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
        let hb = super::super::codec::encode_v2(
            super::super::codec::header(1, 1, 0),
            &MavMessage::HEARTBEAT(Default::default()),
        );
        sender.send_to(&hb, t.local_addr()).unwrap();
        assert!(t.recv(Duration::from_secs(10)).is_some());
        assert_eq!(t.last_arrival(), None, "not stamping yet");
        assert!(t.stamp_arrivals());
        for _ in 0..3 {
            let before = Instant::now();
            sender.send_to(&hb, t.local_addr()).unwrap();
            // the datagram waits in the socket: its stamp is when it came, not when it is taken
            assert!(t.wait_readable(Duration::from_secs(10)));
            let ready = Instant::now();
            let (from, batch) = t.recv(Duration::from_secs(10)).expect("the datagram");
            assert_eq!(
                (from, batch.messages.len()),
                (sender.local_addr().unwrap(), 1)
            );
            let at = t.last_arrival().expect("a stamp");
            // the realtime-to-monotonic conversion is good to well under a millisecond
            assert!(at + Duration::from_millis(1) >= before, "{before:?} {at:?}");
            assert!(at <= ready + Duration::from_millis(1), "{ready:?} {at:?}");
        }
    }

    #[test]
    fn a_spinning_transport_receives_and_times_out_as_a_blocking_one() {
        for spin in [Duration::ZERO, 50 * US] {
            let mut t = UdpTransport::bind("127.0.0.1:0".parse().unwrap()).unwrap();
            t.set_spin(spin);
            assert!(t.recv(Duration::ZERO).is_none());
            assert!(t.recv(Duration::from_millis(2)).is_none());
            // past COARSE_WAIT the wait blocks in recvfrom: still none, and back
            assert!(t.recv(Duration::from_millis(25)).is_none());
            let sender = UdpSocket::bind("127.0.0.1:0").unwrap();
            let hb = super::super::codec::encode_v2(
                super::super::codec::header(1, 1, 0),
                &MavMessage::HEARTBEAT(Default::default()),
            );
            sender.send_to(&hb, t.local_addr()).unwrap();
            let (from, batch) = t.recv(Duration::from_secs(10)).expect("the datagram");
            assert_eq!(from, sender.local_addr().unwrap());
            assert_eq!(batch.messages.len(), 1);
            // an empty datagram wakes a receiver with nothing in it
            sender.send_to(&[], t.local_addr()).unwrap();
            let (_, batch) = t.recv(Duration::from_secs(10)).expect("the empty datagram");
            assert!(batch.messages.is_empty() && !batch.garbage);
            // and back the other way
            t.send_to(sender.local_addr().unwrap(), &hb);
            sender
                .set_read_timeout(Some(Duration::from_secs(10)))
                .unwrap();
            let mut buf = [0u8; 64];
            let (n, from) = sender.recv_from(&mut buf).unwrap();
            assert_eq!((&buf[..n], from), (&hb[..], t.local_addr()));
        }
    }
}
