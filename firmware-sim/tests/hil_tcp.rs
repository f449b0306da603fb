//! The TCP server mode PX4's simulator_mavlink connects to, one autopilot at a time.

mod common;
use firmware_sim::hil::{HilConfig, HilSession, Speed, TcpTransport, Transport};
use kestrel::link::codec::{encode_v2, header};
use kestrel::mavlink::dialects::common::*;
use kestrel::mavlink::MavlinkReader;
use std::io::Write;
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[test]
fn lockstep_over_tcp_and_a_second_connection_is_refused() {
    let transport = TcpTransport::bind("127.0.0.1:0".parse().unwrap()).unwrap();
    let addr = transport.local_addr();
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let sim = common::ideal(common::EIGHT_METRES_UP);
    let handle = std::thread::spawn(move || {
        let mut session = HilSession::new(
            sim,
            transport,
            HilConfig {
                speed: Speed::Max,
                truth_addr: None,
                ..HilConfig::default()
            },
        );
        session.run(&s);
        session
    });
    let mut stream = TcpStream::connect(addr).unwrap();
    stream.set_nodelay(true).unwrap();
    // a lost or late message fails the test instead of hanging it
    stream.set_read_timeout(Some(common::WAIT)).unwrap();
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    stream.write_all(&encode_v2(header(1, 1, 0), &hb)).unwrap();
    let mut reader = MavlinkReader::new(stream.try_clone().unwrap());
    let hover = (197.94 / 350.0) as f32;
    let mut last = 0;
    let mut answered = 0;
    let deadline = common::Deadline::new(4 * common::WAIT, "250 lockstep answers over TCP");
    while answered < 250 {
        deadline.check();
        let (_, msg) = reader
            .read_any_message::<MavMessage>()
            .expect("a message from the plant over TCP within 10 s");
        if let MavMessage::HIL_SENSOR(s) = msg {
            if answered > 0 {
                assert_eq!(s.time_usec, last + 4000);
            }
            last = s.time_usec;
            let mut c = [0.0f32; 16];
            c[..4].copy_from_slice(&[hover; 4]);
            let m = MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                time_usec: s.time_usec,
                flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
                controls: c,
                mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            });
            stream.write_all(&encode_v2(header(1, 1, 0), &m)).unwrap();
            answered += 1;
        }
    }
    // a second simulator client: accepted by the OS, then closed by the plant
    let mut second = TcpStream::connect(addr).unwrap();
    second
        .set_read_timeout(Some(std::time::Duration::from_secs(5)))
        .unwrap();
    let mut buf = [0u8; 16];
    use std::io::Read;
    assert_eq!(
        second.read(&mut buf).unwrap_or(0),
        0,
        "second client must be closed"
    );
    // the sample after the last answer proves the plant stepped before we stop it
    let deadline = common::Deadline::new(common::WAIT, "the sample after the last answer");
    loop {
        deadline.check();
        if let (_, MavMessage::HIL_SENSOR(s)) = reader
            .read_any_message::<MavMessage>()
            .expect("a message from the plant over TCP within 10 s")
        {
            assert_eq!(s.time_usec, 250 * 4000);
            break;
        }
    }
    stop.store(true, Ordering::Relaxed);
    let deadline = common::Deadline::new(common::WAIT, "the plant's thread to stop");
    while !handle.is_finished() {
        deadline.check();
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let session = handle.join().unwrap();
    assert_eq!(session.sim.time_us(), 250 * 4000);
    assert_eq!(session.transport.refused_connections(), 1);
    assert!((session.sim.truth().position.z + 8.0).abs() < 1e-3);
}
