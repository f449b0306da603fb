//! The ground-truth stream for tools (HIL_STATE_QUATERNION to 19410+i, where PX4's simulator
//! sends it): sent at its rate while someone listens, probed four times a simulated second
//! while nobody does (a listener that comes is streamed to within half a second).
//!
//! Why: on loopback every datagram to a closed port comes back as an ICMP port-unreachable,
//! processed in the sender's own send call (loopback is exempt from ICMP rate limits); at
//! 50 Hz that cost the paced plant 0.1–0.5 % of a core with no listener, the common case
//! (`kestrel sitl` streams truth by default). The socket is connected, so the kernel reports
//! the refusal to it (ECONNREFUSED on the next send, or as the pending SO_ERROR).

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};

/// While nobody listens, one probe per this much simulated time, µs.
pub const PROBE_INTERVAL_US: u64 = 250_000;

/// Counts for the plant's summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TruthStreamCounters {
    /// Datagrams that went out (probes included).
    pub sent: u64,
    /// Times the stream found nobody listening (a refused send or probe).
    pub refusals: u64,
    /// Times a listener appeared after a refusal.
    pub listeners_found: u64,
}

pub struct TruthStream {
    socket: UdpSocket,
    addr: SocketAddr,
    /// Whether the last we heard is that someone listens (so it is assumed at the start).
    listening: bool,
    /// Not listening: the simulated time of the next probe, µs.
    next_probe_us: u64,
    pub counters: TruthStreamCounters,
}

impl TruthStream {
    /// A socket of the address's family, connected to it (so that the kernel reports a
    /// refusal to it and drops anyone else's datagrams).
    pub fn connect(addr: SocketAddr) -> std::io::Result<Self> {
        let local: SocketAddr = if addr.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            ([0u16; 8], 0).into()
        };
        let socket = UdpSocket::bind(local)?;
        socket.connect(addr)?;
        socket.set_nonblocking(true)?;
        Ok(Self {
            socket,
            addr,
            listening: true,
            next_probe_us: 0,
            counters: TruthStreamCounters::default(),
        })
    }

    pub fn listening(&self) -> bool {
        self.listening
    }

    /// Whether a state due at simulated time `t_us` should go out: always while someone
    /// listens; otherwise only when a probe is due. A listener that appeared takes the next
    /// probe and is found by the one after (that probe was not refused).
    pub fn wants(&mut self, t_us: u64) -> bool {
        if self.listening {
            return true;
        }
        if t_us < self.next_probe_us {
            return false;
        }
        match self.socket.take_error() {
            // the last probe was refused: nobody yet; this one goes out
            Ok(Some(e)) if e.kind() == ErrorKind::ConnectionRefused => {}
            // no refusal since the last probe: someone took it
            _ => {
                self.listening = true;
                self.counters.listeners_found += 1;
            }
        }
        true
    }

    /// Sends one state at simulated time `t_us` (after `wants` said so).
    pub fn send(&mut self, bytes: &[u8], t_us: u64) {
        match self.socket.send(bytes) {
            Ok(_) => {
                self.counters.sent += 1;
                if !self.listening {
                    self.next_probe_us = t_us + PROBE_INTERVAL_US;
                }
            }
            // an earlier datagram was refused (this one did not go out): nobody listens; a
            // probe goes out now, so that the next one knows whether it was taken
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => {
                self.listening = false;
                self.counters.refusals += 1;
                if self.socket.send(bytes).is_ok() {
                    self.counters.sent += 1;
                }
                self.next_probe_us = t_us + PROBE_INTERVAL_US;
            }
            // a full buffer or another transient error: this state is dropped
            Err(_) => {}
        }
    }

    /// One line for the summary.
    pub fn describe(&self) -> String {
        let c = &self.counters;
        format!(
            "to {}: {} sent; found nobody listening {}, found a listener {} (after nobody); {}",
            self.addr,
            c.sent,
            c.refusals,
            c.listeners_found,
            if self.listening {
                "listened to at the end"
            } else {
                "nobody listening at the end"
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    /// Waits (bounded) until the kernel has reported a refusal to the stream's socket: on
    /// loopback the ICMP comes back within the send, but a loaded machine may defer it.
    fn refusal_pending(s: &TruthStream) -> bool {
        use std::os::fd::AsRawFd;
        let mut pfd = libc::pollfd {
            fd: s.socket.as_raw_fd(),
            events: 0,
            revents: 0,
        };
        // SAFETY: one valid pollfd
        let n = unsafe { libc::poll(&mut pfd, 1, 5_000) };
        n > 0 && pfd.revents & libc::POLLERR != 0
    }

    #[test]
    fn nobody_listening_is_probed_four_times_a_second_and_a_listener_is_found_by_the_probe_after_the_one_it_took(
    ) {
        // a port nobody holds: bound, its address taken, closed
        let addr = UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap();
        let mut stream = TruthStream::connect(addr).unwrap();
        let period = 20_000; // 50 Hz
        let mut t = 0;
        // the first state goes out (someone is assumed); its refusal comes back
        assert!(stream.wants(t));
        stream.send(b"state", t);
        assert!(
            refusal_pending(&stream),
            "no refusal from a closed port within 5 s"
        );
        t += period;
        // the next send learns of it: nobody listens, a probe goes out
        assert!(stream.wants(t));
        stream.send(b"state", t);
        assert!(!stream.listening());
        assert_eq!(stream.counters.refusals, 1);
        assert!(refusal_pending(&stream));
        // until the next probe nothing is sent
        let probed = t;
        let mut wanted = 0;
        while t + period < probed + PROBE_INTERVAL_US {
            t += period;
            wanted += stream.wants(t) as u32;
        }
        assert_eq!(wanted, 0);
        // the next probe finds its predecessor refused, goes out, still nobody
        t = probed + PROBE_INTERVAL_US;
        assert!(stream.wants(t));
        stream.send(b"state", t);
        assert!(!stream.listening());
        assert_eq!(stream.counters.sent, 3);
        // a listener takes the port: the probe after is not refused, so the stream resumes
        let listener = UdpSocket::bind(addr).unwrap();
        listener
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        // (the probe before it was refused; that refusal is taken by this probe's check)
        assert!(refusal_pending(&stream));
        t += PROBE_INTERVAL_US;
        assert!(stream.wants(t));
        stream.send(b"probe", t);
        let mut buf = [0u8; 16];
        let n = listener
            .recv(&mut buf)
            .expect("the probe reaches the listener");
        assert_eq!(&buf[..n], b"probe");
        t += PROBE_INTERVAL_US;
        assert!(stream.wants(t), "the probe was taken: the stream resumes");
        assert!(stream.listening());
        assert_eq!(stream.counters.listeners_found, 1);
        for _ in 0..3 {
            t += period;
            assert!(stream.wants(t));
            stream.send(b"state", t);
            let n = listener
                .recv(&mut buf)
                .expect("the stream reaches the listener");
            assert_eq!(&buf[..n], b"state");
        }
        // the listener goes away: the stream notices at its next send
        drop(listener);
        t += period;
        stream.send(b"state", t);
        assert!(refusal_pending(&stream));
        t += period;
        assert!(stream.wants(t));
        stream.send(b"state", t);
        assert!(!stream.listening());
        assert_eq!(stream.counters.refusals, 2);
        assert!(!stream.wants(t + period));
    }
}
