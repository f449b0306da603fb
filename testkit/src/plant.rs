//! The plant for a test: a HIL session served in a thread on a loopback port the OS picks
//! (bound before the session starts, so no port is chosen before it is taken), or the
//! `firmware-sim` process on a given port.

use std::net::SocketAddr;
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use firmware_sim::hil::{
    HilConfig, HilSession, Speed, TcpTransport, Transport, TransportKind, UdpTransport,
};
use firmware_sim::sim::Simulator;

use crate::wait::{Deadline, WAIT};

/// A plant served in a thread until `stop` is set (or its duration has passed).
pub struct Plant<T: Transport> {
    pub addr: SocketAddr,
    pub stop: Arc<AtomicBool>,
    pub handle: JoinHandle<HilSession<T>>,
}

impl<T: Transport + Send + 'static> Plant<T> {
    /// `sim` served over `transport` (already bound) with `config`, in a thread.
    pub fn spawn(sim: Simulator, transport: T, config: HilConfig) -> Self {
        let addr = transport.local_addr();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let handle = std::thread::spawn(move || {
            let mut session = HilSession::new(sim, transport, config);
            session.run(&s);
            session
        });
        Plant { addr, stop, handle }
    }
}

impl<T: Transport> Plant<T> {
    /// Stops the plant and returns its session.
    pub fn finish(self) -> HilSession<T> {
        self.stop.store(true, Ordering::Relaxed);
        self.join()
    }

    /// The session once the plant's thread ends by itself (its --duration), within [`WAIT`].
    pub fn join(self) -> HilSession<T> {
        let deadline = Deadline::new(WAIT, "the plant's thread to stop");
        while !self.handle.is_finished() {
            deadline.check();
            std::thread::sleep(Duration::from_millis(5));
        }
        self.handle.join().expect("the plant's thread panicked")
    }
}

/// The test configuration: an ephemeral loopback port, unpaced, no truth address, short
/// resends; `tweak` changes the rest.
pub fn config(tweak: impl FnOnce(&mut HilConfig)) -> HilConfig {
    let mut c = HilConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        speed: Speed::Max,
        truth_addr: None,
        resend_after: Duration::from_millis(50),
        ..HilConfig::default()
    };
    tweak(&mut c);
    c
}

/// A plant over UDP on `c.bind`.
pub fn udp_plant(sim: Simulator, c: HilConfig) -> Plant<UdpTransport> {
    let transport = UdpTransport::bind(c.bind).unwrap();
    Plant::spawn(sim, transport, c)
}

/// A plant serving TCP on `c.bind` (PX4's `simulator_mavlink start -c`).
pub fn tcp_plant(sim: Simulator, mut c: HilConfig) -> Plant<TcpTransport> {
    c.transport = TransportKind::Tcp;
    let transport = TcpTransport::bind(c.bind).unwrap();
    Plant::spawn(sim, transport, c)
}

/// A plant over UDP with the test configuration, `tweak`ed.
pub fn start_plant(sim: Simulator, tweak: impl FnOnce(&mut HilConfig)) -> Plant<UdpTransport> {
    udp_plant(sim, config(tweak))
}

/// The `firmware-sim` process at `exe` listening on loopback port `hil_port`, unpaced, with no
/// truth stream: the plant a test of the processes starts (with [`crate::Proc::start`]).
pub fn command(exe: &Path, hil_port: u16) -> Command {
    let mut cmd = Command::new(exe);
    cmd.args([
        "--bind",
        &format!("127.0.0.1:{hil_port}"),
        "--speed",
        "max",
        "--truth-addr",
        "none",
    ]);
    cmd
}
