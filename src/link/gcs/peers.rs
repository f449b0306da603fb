//! Who a link talks to, and how much: a bounded peer table (least recently heard evicted, the
//! configured ground station never) and a send budget per peer. Pure: the clock comes in.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// A token bucket: `rate` messages a second, bursts of `burst`.
#[derive(Clone, Copy, Debug)]
pub struct TokenBucket {
    tokens: f64,
    rate: f64,
    burst: f64,
    last: Instant,
}

impl TokenBucket {
    pub fn new(rate: f64, burst: f64, now: Instant) -> Self {
        Self {
            tokens: burst,
            rate,
            burst,
            last: now,
        }
    }

    /// Takes one token if there is one.
    pub fn take(&mut self, now: Instant) -> bool {
        let dt = now.saturating_duration_since(self.last).as_secs_f64();
        self.last = now;
        self.tokens = (self.tokens + dt * self.rate).min(self.burst);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Messages a second one peer may be sent, and the burst: the streams (at most
/// `streams::LINK_BUDGET`), a whole parameter list and the answers to a client's connect
/// sequence fit; an attacker's requests with a spoofed source cannot make us flood anyone.
pub const PEER_RATE: f64 = 1500.0;
pub const PEER_BURST: f64 = 600.0;

#[derive(Clone, Debug)]
struct Peer {
    addr: SocketAddr,
    last_heard: Instant,
    budget: TokenBucket,
}

/// The peers of one link.
#[derive(Clone, Debug)]
pub struct PeerTable {
    /// Always a target, never evicted (QGC's 14550, MAVSDK's 14540).
    default: Option<Peer>,
    peers: Vec<Peer>,
    max: usize,
    /// A peer silent this long is no longer sent the streams (None: until it is removed,
    /// as a TCP connection is).
    expire: Option<Duration>,
    pub evicted: u64,
}

impl PeerTable {
    pub fn new(
        default: Option<SocketAddr>,
        max: usize,
        expire: Option<Duration>,
        now: Instant,
    ) -> Self {
        Self {
            default: default.map(|addr| Peer {
                addr,
                last_heard: now,
                budget: TokenBucket::new(PEER_RATE, PEER_BURST, now),
            }),
            peers: Vec::new(),
            max,
            expire,
            evicted: 0,
        }
    }

    /// `addr` sent something decodable. A newcomer in a full table replaces the one heard
    /// least recently; true when it is new.
    pub fn heard(&mut self, addr: SocketAddr, now: Instant) -> bool {
        if let Some(d) = self.default.as_mut().filter(|d| d.addr == addr) {
            d.last_heard = now;
            return false;
        }
        if let Some(p) = self.peers.iter_mut().find(|p| p.addr == addr) {
            p.last_heard = now;
            return false;
        }
        let peer = Peer {
            addr,
            last_heard: now,
            budget: TokenBucket::new(PEER_RATE, PEER_BURST, now),
        };
        if self.peers.len() < self.max {
            self.peers.push(peer);
        } else if let Some(oldest) = self.peers.iter_mut().min_by_key(|p| p.last_heard) {
            *oldest = peer;
            self.evicted += 1;
        }
        true
    }

    pub fn remove(&mut self, addr: SocketAddr) {
        self.peers.retain(|p| p.addr != addr);
    }

    pub fn contains(&self, addr: SocketAddr) -> bool {
        self.default.as_ref().is_some_and(|d| d.addr == addr)
            || self.peers.iter().any(|p| p.addr == addr)
    }

    /// Where a broadcast goes: the default peer and every peer heard recently.
    pub fn targets(&self, now: Instant) -> Vec<SocketAddr> {
        let live = |p: &&Peer| {
            self.expire
                .is_none_or(|e| now.saturating_duration_since(p.last_heard) < e)
        };
        self.default
            .iter()
            .chain(self.peers.iter().filter(live))
            .map(|p| p.addr)
            .collect()
    }

    /// One message to `addr` within its budget? An address not in the table (a reply to a
    /// newcomer the table had to drop) is sent to without a budget of its own only once it
    /// talked, so never more than the table holds.
    pub fn spend(&mut self, addr: SocketAddr, now: Instant) -> bool {
        let peer = self
            .default
            .iter_mut()
            .chain(self.peers.iter_mut())
            .find(|p| p.addr == addr);
        match peer {
            Some(p) => p.budget.take(now),
            None => false,
        }
    }

    pub fn len(&self) -> usize {
        self.peers.len() + self.default.is_some() as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn the_table_is_bounded_evicts_the_least_recently_heard_and_keeps_the_default() {
        let t0 = Instant::now();
        let mut t = PeerTable::new(Some(addr(14550)), 4, Some(Duration::from_secs(10)), t0);
        for (k, port) in (1000..1004).enumerate() {
            t.heard(addr(port), t0 + Duration::from_millis(k as u64));
        }
        // 1000 talks again: 1001 is now the least recently heard
        t.heard(addr(1000), t0 + Duration::from_millis(10));
        // a flood of spoofed sources
        for port in 2000..32000 {
            t.heard(addr(port), t0 + Duration::from_millis(20));
        }
        assert_eq!(t.len(), 5);
        assert!(t.contains(addr(14550)));
        assert!(!t.contains(addr(1001)));
        assert!(t.evicted >= 29_996);
        let targets = t.targets(t0 + Duration::from_secs(1));
        assert_eq!(targets.len(), 5);
        assert_eq!(targets[0], addr(14550));
        // silent peers stop getting the streams; the default never does
        assert_eq!(t.targets(t0 + Duration::from_secs(11)), vec![addr(14550)]);
    }

    #[test]
    fn each_peer_has_its_own_send_budget() {
        let t0 = Instant::now();
        let mut t = PeerTable::new(None, 4, None, t0);
        t.heard(addr(1), t0);
        t.heard(addr(2), t0);
        let sent = (0..10_000).filter(|_| t.spend(addr(1), t0)).count();
        assert_eq!(sent, PEER_BURST as usize);
        assert!(t.spend(addr(2), t0), "another peer's budget is its own");
        // refilled with time
        assert!(t.spend(addr(1), t0 + Duration::from_millis(10)));
        // an address that never talked gets nothing
        assert!(!t.spend(addr(3), t0));
    }
}
