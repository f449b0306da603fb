//! The HIL link in lockstep over UDP: the running clock before the first answer, one period per
//! answer, standing still, resends.

mod common;
use common::*;
use firmware_sim::hil::{HilConfig, Speed, Transport};
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::mavlink::dialects::common::HIL_SENSOR_DATA;

/// Answers the first sample; returns the sample the plant then waits on in lockstep (samples
/// of the running clock sent before the answer arrived may be queued before it: the pending
/// one is the last before the stream pauses).
fn answer_first(ap: &mut FakeAutopilot, controls: [f32; 4], armed: bool) -> HIL_SENSOR_DATA {
    let (s, _) = ap.sensor();
    ap.actuators(s.time_usec, controls, armed);
    pending(ap)
}

/// The last sample before a 20 ms pause (the plant resends after 50 ms here).
fn pending(ap: &mut FakeAutopilot) -> HIL_SENSOR_DATA {
    ap.pending_sensor(std::time::Duration::from_millis(20))
}

#[test]
fn unpaced_the_first_sample_waits_for_its_answer_then_the_clock_runs_with_the_vehicle_held() {
    let wait = std::time::Duration::from_millis(300);
    let plant = start_plant(ideal(EIGHT_METRES_UP), |c| c.first_answer_wait = wait);
    let mut ap = FakeAutopilot::new(plant.addr);
    let started = std::time::Instant::now();
    ap.heartbeat();
    // the first sample is one period in, never 0, and waits for an answer; then, none having
    // come, one period per sample at real time
    let mut times = Vec::new();
    let mut second_at = None;
    while times.len() < 50 {
        let (s, _) = ap.sensor();
        if times.len() == 1 {
            second_at = Some(std::time::Instant::now());
        }
        times.push(s.time_usec);
    }
    assert_eq!(times[0], 4000);
    assert!(times.windows(2).all(|w| w[1] - w[0] == 4000), "{times:?}");
    let last_at = std::time::Instant::now();
    let second_at = second_at.unwrap();
    assert!(second_at - started >= wait, "the first sample waited");
    // at real-time pace from the wait's end ("max" boots at real time): the 50th sample is sent
    // 48 periods of 4 ms after the second, so it cannot arrive before the wait and those 192 ms
    // (a bound from below that load cannot break: the second sample's arrival, which a loaded
    // test thread sees late while the plant keeps to its schedule, is not the reference)
    let wall = (last_at - started).as_secs_f64();
    assert!(wall >= wait.as_secs_f64() + 0.192, "{wall} s");
    let session = plant.finish();
    // a vehicle starting in the air waited: no physics, it did not fall
    assert!(session.sim.time_us() >= 50 * 4000);
    assert_eq!(session.sim.physics_steps, 0);
    assert_eq!(session.sim.truth().position.z, -8.0);
    assert_eq!(session.counters.lockstep_answers, 0);
    assert!(session.counters.boot_samples >= 50);
}

#[test]
fn unpaced_an_autopilot_that_answers_at_once_gets_one_boot_sample_every_time() {
    for _ in 0..3 {
        let plant = start_plant(ideal(EIGHT_METRES_UP), |_| {});
        let mut ap = FakeAutopilot::new(plant.addr);
        ap.heartbeat();
        let (s, _) = ap.sensor();
        assert_eq!(s.time_usec, 4000);
        ap.actuators(s.time_usec, [0.0; 4], false);
        let mut s = ap.sensor_after(s.time_usec).0;
        assert_eq!(s.time_usec, 8000, "lockstep from the first sample");
        for _ in 0..10 {
            ap.actuators(s.time_usec, [0.0; 4], false);
            s = ap.sensor_after(s.time_usec).0;
        }
        let session = plant.finish();
        assert_eq!(session.counters.boot_samples, 1);
        assert_eq!(session.lockstep_from_us, Some(4000));
        assert_eq!(session.sim.time_us(), 4000 * 12);
    }
}

#[test]
fn a_sample_travels_in_one_datagram() {
    let sim = Simulator::new(SimConfig::default()).unwrap();
    let plant = start_plant(sim, |_| {});
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    let (mut s, _) = ap.sensor();
    let mut with_gps = 0;
    while s.time_usec < 400_000 {
        ap.actuators(s.time_usec, [0.0; 4], false);
        let messages = ap.datagram().expect("a sample");
        use kestrel::mavlink::dialects::common::MavMessage;
        let sensors: Vec<_> = messages
            .iter()
            .filter_map(|m| match m {
                MavMessage::HIL_SENSOR(x) => Some(x.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(sensors.len(), 1, "{messages:?}");
        // its fix and its ground truth with it, stamped as it is
        for m in &messages {
            match m {
                MavMessage::HIL_GPS(g) => {
                    assert_eq!(g.time_usec, sensors[0].time_usec);
                    with_gps += 1;
                }
                MavMessage::HIL_STATE_QUATERNION(q) => {
                    assert_eq!(q.time_usec, sensors[0].time_usec)
                }
                _ => {}
            }
        }
        s = sensors[0].clone();
    }
    assert!(with_gps >= 3, "{with_gps}");
    plant.finish();
}

#[test]
fn time_advances_one_period_per_answer_and_stands_still_without() {
    let plant = start_plant(ideal(EIGHT_METRES_UP), |_| {});
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    let hover = 197.94 / 350.0;
    let mut s = answer_first(&mut ap, [hover; 4], true);
    let t0 = s.time_usec;
    for k in 0..500u64 {
        assert_eq!(s.time_usec, t0 + k * 4000, "one period per answer");
        ap.actuators(s.time_usec, [hover; 4], true);
        s = ap.sensor_after(s.time_usec).0;
    }
    // no answer: the plant resends the same sample (every 50 ms here) and its clock stands
    for _ in 0..3 {
        let (again, _) = ap.sensor();
        assert_eq!(again.time_usec, t0 + 500 * 4000);
    }
    let session = plant.finish();
    assert_eq!(session.sim.time_us(), t0 + 500 * 4000);
    assert_eq!(
        session.counters.lockstep_answers,
        501 - session.counters.stale_actuators
    );
    assert!(session.counters.resent_samples >= 3);
    assert_eq!(
        session.sim.physics_steps,
        4 * session.counters.lockstep_answers
    );
}

#[test]
fn stale_and_duplicate_answers_do_not_step_the_plant() {
    let plant = start_plant(ideal(EIGHT_METRES_UP), |_| {});
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    let s1 = answer_first(&mut ap, [0.5; 4], true);
    let stale_at_start = s1.time_usec / 4000 - 2;
    // an old answer and one from the future: both refused as stale
    ap.actuators(1, [0.5; 4], true);
    ap.actuators(999_999_999, [0.5; 4], true);
    ap.actuators(s1.time_usec, [0.5; 4], true);
    let (s2, _) = ap.sensor_after(s1.time_usec);
    assert_eq!(s2.time_usec, s1.time_usec + 4000);
    let session = plant.finish();
    // (answers to samples of the running clock still on their way count as stale too)
    assert!(session.counters.stale_actuators >= 2);
    assert!(session.counters.stale_actuators <= 2 + stale_at_start);
    assert_eq!(session.sim.time_us(), s1.time_usec + 4000);
}

#[test]
fn sensor_groups_and_gps_rate_in_simulated_time() {
    let sim = Simulator::new(SimConfig::default()).unwrap();
    let plant = start_plant(sim, |_| {});
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    let mut s = answer_first(&mut ap, [0.0; 4], false);
    let mut gps_times = Vec::new();
    let mut groups = std::collections::BTreeMap::new();
    while s.time_usec < 2_000_000 {
        ap.actuators(s.time_usec, [0.0; 4], false);
        let (next, others) = ap.sensor_after(s.time_usec);
        for m in others {
            if let kestrel::mavlink::dialects::common::MavMessage::HIL_GPS(g) = m {
                assert_eq!(g.fix_type, 3);
                gps_times.push(g.time_usec);
            }
        }
        // mag+baro at 50 Hz of simulated time, on its grid
        assert_eq!(
            next.fields_updated.bits() == 0x1BFF,
            next.time_usec % 20_000 == 0,
            "{} at {}",
            next.fields_updated.bits(),
            next.time_usec
        );
        *groups.entry(next.fields_updated.bits()).or_insert(0) += 1;
        s = next;
    }
    plant.finish();
    // 10 Hz GPS: one fix every 100 ms of simulated time
    assert!(
        gps_times.windows(2).all(|w| w[1] - w[0] == 100_000),
        "{gps_times:?}"
    );
    // (the fix of 2 s comes in the datagram of the sample of 2 s, the loop's last)
    assert_eq!(*gps_times.last().unwrap(), 2_000_000);
    // accel+gyro every sample, mag+baro with them
    assert!(groups.get(&0x3F).is_some_and(|&n| n > 350));
    assert!(groups.get(&0x1BFF).is_some_and(|&n| n > 90));
    assert_eq!(groups.len(), 2);
}

/// SET_MESSAGE_INTERVAL for ODOMETRY (331), as Kestrel's autopilot on ground truth asks.
fn ask_odometry(ap: &mut FakeAutopilot, interval_us: f32) {
    use kestrel::mavlink::dialects::common::*;
    ap.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 0,
        target_component: 0,
        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        confirmation: 0,
        param1: 331.0,
        param2: interval_us,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
    }));
}

#[test]
fn odometry_only_when_asked_and_before_its_sample_in_float() {
    use kestrel::mavlink::dialects::common::{MavFrame, MavMessage, MavResult};
    let plant = start_plant(
        ideal("[initial]\nposition = [0.123456, -2.5, -8.0]\nvelocity = [0.3, 0.0, 0.0]\n"),
        |_| {},
    );
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    let hover = 197.94 / 350.0;
    // PX4 never asks for it: none comes unasked
    let mut s = answer_first(&mut ap, [hover; 4], true);
    for _ in 0..20 {
        ap.actuators(s.time_usec, [hover; 4], true);
        let (next, others) = ap.sensor_after(s.time_usec);
        assert!(!others.iter().any(|m| matches!(m, MavMessage::ODOMETRY(_))));
        s = next;
    }
    ask_odometry(&mut ap, 4000.0);
    let mut acked = false;
    let mut with_odometry = 0;
    for _ in 0..40 {
        ap.actuators(s.time_usec, [hover; 4], true);
        let (next, others) = ap.sensor_after(s.time_usec);
        acked |= others.iter().any(|m| {
            matches!(m, MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED)
        });
        // one ODOMETRY per sample, stamped as the HIL_SENSOR it comes before
        let odometry: Vec<_> = others
            .iter()
            .filter_map(|m| match m {
                MavMessage::ODOMETRY(o) => Some(o.clone()),
                _ => None,
            })
            .collect();
        if let Some(o) = odometry.last() {
            assert_eq!(o.time_usec, next.time_usec);
            assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
            assert_eq!(o.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
            // float: not HIL_STATE_QUATERNION's centimetres
            assert!(o.x > 0.1234 && o.x < 0.25, "{}", o.x);
            assert!(
                (o.y + 2.5).abs() < 1e-3 && (o.z + 8.0).abs() < 1e-3,
                "{} {}",
                o.y,
                o.z
            );
            assert!(o.vx > 0.2 && o.vx < 0.31, "{}", o.vx);
            assert!(o.pose_covariance[0].is_nan());
            with_odometry += 1;
        }
        s = next;
    }
    assert!(acked, "no COMMAND_ACK for SET_MESSAGE_INTERVAL(331)");
    assert!(
        with_odometry >= 35,
        "{with_odometry} of 40 samples had ODOMETRY"
    );
    // -1 stops it
    ask_odometry(&mut ap, -1.0);
    for _ in 0..10 {
        ap.actuators(s.time_usec, [hover; 4], true);
        s = ap.sensor_after(s.time_usec).0;
    }
    let session = plant.finish();
    let sent = session.counters.odometry_messages;
    assert!((35..=45).contains(&sent), "{sent} ODOMETRY sent");
}

/// A HIL link whose peer never stops sending: every receive has an actuator message at once.
struct Flood(kestrel::link::codec::DecodedDatagram);

const FLOODER: std::net::SocketAddr = std::net::SocketAddr::V4(std::net::SocketAddrV4::new(
    std::net::Ipv4Addr::LOCALHOST,
    14999,
));

impl Transport for Flood {
    fn recv(
        &mut self,
        _timeout: std::time::Duration,
    ) -> Option<(std::net::SocketAddr, kestrel::link::codec::DecodedDatagram)> {
        Some((FLOODER, self.0.clone()))
    }
    fn send_to(&mut self, _peer: std::net::SocketAddr, _bytes: &[u8]) {}
    fn local_addr(&self) -> std::net::SocketAddr {
        FLOODER
    }
}

#[test]
fn a_flood_on_the_hil_port_cannot_hold_the_clock_lockstep_or_free_running() {
    use kestrel::link::codec::{decode_datagram, encode_v2, header};
    use kestrel::mavlink::dialects::common::{MavMessage, HIL_ACTUATOR_CONTROLS_DATA};
    let frame = encode_v2(
        header(1, 1, 0),
        &MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA::default()),
    );
    let datagram = decode_datagram(&frame);
    assert_eq!(datagram.messages.len(), 1);
    for lockstep in [true, false] {
        let config = HilConfig {
            lockstep,
            speed: Speed::Max,
            truth_addr: None,
            duration: Some(1.0),
            ..Default::default()
        };
        // in a thread of its own: a plant the flood holds fails the test (within WAIT) instead
        // of hanging it
        let plant = Plant::spawn(ideal(EIGHT_METRES_UP), Flood(datagram.clone()), config);
        let t = plant.join().sim.time();
        assert!(t >= 1.0 - 1e-9, "lockstep {lockstep}: {t} s");
    }
}
