//! Untrusted input on the HIL port: refused, counted, never a panic, never a disturbance.

mod common;
use common::*;
use kestrel::mavlink::dialects::common::*;

#[test]
fn garbage_mavlink1_unknown_ids_nan_and_a_second_sender() {
    let plant = start_plant(ideal(EIGHT_METRES_UP), |_| {});
    let mut ap = FakeAutopilot::new(plant.addr);
    // MAVLink 1 heartbeat first: refused, does not make the sender the peer
    ap.send_v1(&FakeAutopilot::heartbeat_message());
    ap.heartbeat();
    let hover = (197.94 / 350.0) as f32;
    let (mut s, _) = ap.sensor();
    ap.actuators(s.time_usec, [hover; 4], true);
    s = ap.sensor().0;
    let deadline = Deadline::new(WAIT, "the sample at t = 4 ms");
    while s.time_usec != 4000 {
        deadline.check();
        s = ap.sensor().0;
    }

    // garbage, empty, a frame with a broken CRC, an unknown message id
    ap.send_raw(b"this is not mavlink at all");
    ap.send_raw(&[0xfd; 300]);
    let mut frame = kestrel::link::codec::encode_v2(
        kestrel::link::codec::header(1, 1, 0),
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    );
    let n = frame.len();
    frame[n - 1] ^= 0x55;
    ap.send_raw(&frame);
    // a v2 frame with message id 0xABCDEF, which no dialect knows
    ap.send_raw(&[0xfd, 1, 0, 0, 0, 1, 1, 0xef, 0xcd, 0xab, 0x00, 0x12, 0x34]);
    // a message the plant does not handle
    ap.send(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
    }));
    // NaN controls for the pending sample: refused, but they answer it with the old command
    let mut c = [0.0f32; 16];
    c[0] = f32::NAN;
    ap.send(&MavMessage::HIL_ACTUATOR_CONTROLS(
        HIL_ACTUATOR_CONTROLS_DATA {
            time_usec: s.time_usec,
            flags: HilActuatorControlsFlags::empty(),
            controls: c,
            mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        },
    ));
    s = ap.sensor_after(s.time_usec).0;
    assert_eq!(s.time_usec, 8000);

    // a second autopilot: ignored while the first one is alive
    let mut intruder = FakeAutopilot::new(plant.addr);
    intruder.heartbeat();
    intruder.actuators(s.time_usec, [1.0; 4], true);
    // out-of-range controls are clamped
    ap.actuators(s.time_usec, [hover, hover, hover, hover + 5.0], true);
    s = ap.sensor_after(s.time_usec).0;
    assert_eq!(s.time_usec, 12_000);
    for _ in 0..100 {
        ap.actuators(s.time_usec, [hover; 4], true);
        s = ap.sensor_after(s.time_usec).0;
    }
    let session = plant.finish();
    let c = &session.counters;
    assert_eq!(c.mavlink1_refused, 1);
    assert!(c.garbage_datagrams >= 4, "{c:?}");
    assert_eq!(c.unhandled_messages, 1);
    assert_eq!(c.refused_controls, 1);
    assert_eq!(c.clamped_controls, 1);
    assert_eq!(c.foreign_messages, 2);
    // the vehicle hovered through it all: the intruder's full throttle never reached it, and the
    // clamped rotor 4 got one 4 ms step at full speed
    let z = session.sim.truth().position.z;
    assert!((z + 8.0).abs() < 0.05, "z {z}");
}
