//! Byte transports for MAVLink links: UDP sockets, a TCP server taking one peer at a time (as
//! PX4's simulators serve), and a TCP client (as PX4 connects to them). Each yields decoded
//! batches with the sender's address; what arrives is untrusted and only decoded here.

use std::io::Write;
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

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
}

pub struct UdpTransport {
    socket: UdpSocket,
    buf: Vec<u8>,
}

impl UdpTransport {
    pub fn bind(addr: SocketAddr) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(addr)?;
        // waits use ppoll: SO_RCVTIMEO rounds up to the kernel tick (4 ms at 250 Hz), far too
        // coarse for a free-running plant's sub-millisecond periods
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            buf: vec![0; 65536],
        })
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

impl Transport for UdpTransport {
    fn recv(&mut self, timeout: Duration) -> Option<(SocketAddr, DecodedDatagram)> {
        loop {
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, from)) => return Some((from, decode_datagram(&self.buf[..n]))),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    if timeout.is_zero() || !self.readable(timeout) {
                        return None;
                    }
                }
                // ICMP errors from a peer that went away surface here: nothing was received
                Err(_) => return None,
            }
        }
    }

    fn send_to(&mut self, peer: SocketAddr, bytes: &[u8]) {
        // a peer that went away shows up as an error on loopback: nothing to do about it here
        let _ = self.socket.send_to(bytes, peer);
    }

    fn local_addr(&self) -> SocketAddr {
        self.socket
            .local_addr()
            .expect("a bound socket has an address")
    }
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
            if *p == peer && stream.write_all(bytes).is_err() {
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
    /// Connects in the background, retrying every 200 ms until the server answers.
    pub fn connect(server: SocketAddr) -> Self {
        let (tx, incoming) = mpsc::sync_channel(1024);
        let stream: Arc<Mutex<Option<TcpStream>>> = Arc::new(Mutex::new(None));
        let slot = stream.clone();
        std::thread::Builder::new()
            .name("tcp-client".into())
            .spawn(move || loop {
                match TcpStream::connect_timeout(&server, Duration::from_millis(500)) {
                    Ok(s) => {
                        let _ = s.set_nodelay(true);
                        let Ok(reader) = s.try_clone() else { continue };
                        *slot.lock().unwrap_or_else(|e| e.into_inner()) = Some(s);
                        read_stream(reader, server, &tx);
                        *slot.lock().unwrap_or_else(|e| e.into_inner()) = None;
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(200)),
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
            if s.write_all(bytes).is_err() {
                *slot = None;
            }
        }
    }

    fn local_addr(&self) -> SocketAddr {
        self.server
    }
}
