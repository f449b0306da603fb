//! Loopback ports for the tests: one a process will bind later, or one bound here at once.

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::sync::Mutex;

use rand::Rng;

/// A loopback port for a process this test starts, chosen at random (so two `cargo test` runs
/// side by side do not pick the same sequence) below the kernel's ephemeral range (so no
/// socket bound to port 0 can take it before the process binds it) and above the ports
/// Kestrel uses by default and the Python suite's range (10000-20000); never the same twice
/// in this process, and free when checked. The process may still lose a race for it:
/// a test that starts one may retry with another port.
pub fn free_port() -> u16 {
    static HANDED_OUT: Mutex<BTreeSet<u16>> = Mutex::new(BTreeSet::new());
    let ephemeral_low = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u16>().ok())
        .unwrap_or(32768);
    let (lo, hi) = (21000u16, ephemeral_low.saturating_sub(1000).max(22000));
    let mut handed_out = HANDED_OUT.lock().unwrap();
    for _ in 0..1000 {
        let p = rand::random_range(lo..hi);
        if handed_out.contains(&p) {
            continue;
        }
        let free = std::net::UdpSocket::bind(("127.0.0.1", p)).is_ok()
            && std::net::TcpListener::bind(("127.0.0.1", p)).is_ok();
        if free {
            handed_out.insert(p);
            return p;
        }
    }
    panic!("no free loopback port in {lo}..{hi} after 1000 tries")
}

/// Binds with `bind` on a random loopback port in 20000–30000 until one is free (a socket of
/// the test itself, taken at once: no race).
pub fn on_free_port<T>(mut bind: impl FnMut(SocketAddr) -> std::io::Result<T>) -> T {
    let mut rng = rand::rng();
    for _ in 0..1000 {
        let port: u16 = rng.random_range(20_000..30_000);
        if let Ok(t) = bind(SocketAddr::from(([127, 0, 0, 1], port))) {
            return t;
        }
    }
    panic!("no free loopback port in 20000–30000")
}
