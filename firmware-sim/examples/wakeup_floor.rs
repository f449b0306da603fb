//! What merely waking 250 times a second costs on this machine: the floor under "each process
//! ≤ 1 % of one core at real time" (README, Performance). A benchmark, not a test.
//!
//! Two threads play plant and autopilot with no physics and no control, each exchange an empty
//! HEARTBEAT frame, paced by the plant thread's 4 ms sleep:
//! - `timer`: the plant thread only sleeps to each 4 ms deadline;
//! - `udp`: it sleeps, sends a sample over loopback UDP and blocks on the answer (Kestrel's UDP
//!   lockstep at real time: two wake-ups per period for the plant, one for the autopilot);
//! - `shm`: it sleeps, takes the answer that came meanwhile and posts the next sample through
//!   the shared-memory link (one wake-up each).
//!
//! Prints each thread's time on a CPU as a percentage of one core.
//!
//!   cargo run --release -p firmware-sim --example wakeup_floor [-- SECONDS]

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use kestrel::link::codec::{encode_v2, header};
use kestrel::link::shm::{ShmTransport, Side, SHM_PEER};
use kestrel::link::transport::{Transport, UdpTransport};
use kestrel::mavlink::dialects::common::MavMessage;

const PERIOD: Duration = Duration::from_millis(4);

/// The calling thread's time on a CPU, s (/proc/thread-self/schedstat: ns, exact).
fn thread_cpu_s() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(f64::NAN, |ns| ns * 1e-9)
}

fn frame() -> Vec<u8> {
    encode_v2(header(1, 1, 0), &MavMessage::HEARTBEAT(Default::default()))
}

/// Runs `step` once per period for `seconds`; its thread's CPU, % of one core.
fn paced(seconds: f64, mut step: impl FnMut()) -> f64 {
    let start = Instant::now();
    let c0 = thread_cpu_s();
    let mut due = start;
    while start.elapsed().as_secs_f64() < seconds {
        due += PERIOD;
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        step();
    }
    100.0 * (thread_cpu_s() - c0) / start.elapsed().as_secs_f64()
}

/// The autopilot's side: answers every datagram until `stop` arrives; its thread's CPU.
fn answering<T: Transport + Send + 'static>(
    mut t: T,
    peer: SocketAddr,
) -> std::thread::JoinHandle<f64> {
    std::thread::spawn(move || {
        let (start, c0, bytes) = (Instant::now(), thread_cpu_s(), frame());
        loop {
            match t.recv(Duration::from_secs(1)) {
                Some((_, batch)) if batch.messages.is_empty() => break,
                Some(_) => t.send_to(peer, &bytes),
                None => break,
            }
        }
        100.0 * (thread_cpu_s() - c0) / start.elapsed().as_secs_f64()
    })
}

fn main() {
    let seconds: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10.0);
    let bytes = frame();
    println!("250 Hz for {seconds} s per case; CPU time per thread, % of one core");

    let cpu = paced(seconds, || {});
    println!("timer: the plant thread {cpu:.2} %");

    let local = "127.0.0.1:0".parse().unwrap();
    let mut plant = UdpTransport::bind(local).unwrap();
    let autopilot = UdpTransport::bind(local).unwrap();
    let (p_addr, a_addr) = (plant.local_addr(), autopilot.local_addr());
    let answerer = answering(autopilot, p_addr);
    let cpu = paced(seconds, || {
        plant.send_to(a_addr, &bytes);
        let _ = plant.recv(Duration::from_secs(1));
    });
    plant.send_to(a_addr, &[]);
    let other = answerer.join().unwrap();
    println!("udp: the plant thread {cpu:.2} %, the autopilot thread {other:.2} %");

    let path = std::env::temp_dir().join(format!("kestrel-wakeup-{}", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let autopilot = ShmTransport::create(&path, Side::Autopilot).unwrap();
    let mut plant = ShmTransport::attach(&path, Side::Plant).unwrap();
    let answerer = answering(autopilot, SHM_PEER);
    let cpu = paced(seconds, || {
        let _ = plant.recv(Duration::ZERO);
        plant.send_to(SHM_PEER, &bytes);
    });
    plant.send_to(SHM_PEER, &[]);
    let other = answerer.join().unwrap();
    let _ = std::fs::remove_file(&path);
    println!("shm: the plant thread {cpu:.2} %, the autopilot thread {other:.2} %");
}
