//! The TCP server mode PX4's simulator_mavlink connects to, one autopilot at a time.

mod common;
use firmware_sim::hil::Transport;
use kestrel::link::codec::{encode_v2, header};
use kestrel::mavlink::dialects::common::*;
use kestrel::mavlink::MavlinkReader;
use std::io::Write;
use std::net::TcpStream;

#[test]
fn lockstep_over_tcp_and_a_second_connection_is_refused() {
    let plant = testkit::tcp_plant(
        common::ideal(common::EIGHT_METRES_UP),
        testkit::config(|_| {}),
    );
    let addr = plant.addr;
    let mut stream = TcpStream::connect(addr).unwrap();
    stream.set_nodelay(true).unwrap();
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    stream.write_all(&encode_v2(header(1, 1, 0), &hb)).unwrap();
    let mut reader = MavlinkReader::new(stream.try_clone().unwrap());
    let hover = (197.94 / 350.0) as f32;
    let mut last = 0;
    let mut answered = 0;
    while answered < 250 {
        let (_, msg) = reader.read_any_message::<MavMessage>().unwrap();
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
    loop {
        if let (_, MavMessage::HIL_SENSOR(s)) = reader.read_any_message::<MavMessage>().unwrap() {
            assert_eq!(s.time_usec, last + 4000);
            break;
        }
    }
    let session = plant.finish();
    assert_eq!(session.sim.time_us(), last + 4000);
    // every answer stepped the plant, but those to samples of the running clock already on
    // their way when the first answer arrived
    let c = &session.counters;
    assert_eq!(c.lockstep_answers + c.stale_actuators, 250);
    assert_eq!(session.transport.refused_connections(), 1);
    assert!((session.sim.truth().position.z + 8.0).abs() < 1e-3);
}
