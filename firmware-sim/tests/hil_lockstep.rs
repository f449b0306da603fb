//! The HIL link in lockstep over UDP: freewheel, one period per answer, standing still, resends.

mod common;
use common::*;
use firmware_sim::sim::{SimConfig, Simulator};

#[test]
fn freewheel_holds_the_clock_until_the_first_answer() {
    let plant = start_plant(ideal(EIGHT_METRES_UP), |_| {});
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    // the plant repeats the t = 0 sample while nobody answers
    for _ in 0..3 {
        let (s, _) = ap.sensor();
        assert_eq!(s.time_usec, 0);
    }
    let session = plant.finish();
    // a vehicle starting in the air waited: no time passed, it did not fall
    assert_eq!(session.sim.time_us(), 0);
    assert_eq!(session.sim.truth().position.z, -8.0);
}

#[test]
fn time_advances_one_period_per_answer_and_stands_still_without() {
    let plant = start_plant(ideal(EIGHT_METRES_UP), |_| {});
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    let hover = 197.94 / 350.0;
    let (mut s, _) = ap.sensor();
    for k in 0..500u64 {
        // skip freewheel repeats of the first sample
        let deadline = Deadline::new(WAIT, "the sample at k periods");
        while s.time_usec != k * 4000 {
            deadline.check();
            assert!(
                s.time_usec < k * 4000,
                "time ran ahead: {} at answer {k}",
                s.time_usec
            );
            s = ap.sensor().0;
        }
        ap.actuators(s.time_usec, [hover; 4], true);
        s = ap.sensor_after(s.time_usec).0;
        assert_eq!(s.time_usec, (k + 1) * 4000, "one period per answer");
    }
    // no answer: the plant resends the same sample (every 50 ms here) and its clock stands
    for _ in 0..3 {
        let (again, _) = ap.sensor();
        assert_eq!(again.time_usec, 500 * 4000);
    }
    let session = plant.finish();
    assert_eq!(session.sim.time_us(), 500 * 4000);
    assert_eq!(session.counters.lockstep_answers, 500);
    assert!(session.counters.resent_samples >= 3);
    assert_eq!(session.sim.physics_steps, 2000);
}

#[test]
fn stale_and_duplicate_answers_do_not_step_the_plant() {
    let plant = start_plant(ideal(EIGHT_METRES_UP), |_| {});
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    let (s, _) = ap.sensor();
    ap.actuators(s.time_usec, [0.5; 4], true);
    let (s1, _) = ap.sensor_after(s.time_usec);
    assert_eq!(s1.time_usec, 4000);
    // an old answer (for t = 0) and one from the future: both refused as stale
    ap.actuators(1, [0.5; 4], true);
    ap.actuators(999_999, [0.5; 4], true);
    ap.actuators(s1.time_usec, [0.5; 4], true);
    let (s2, _) = ap.sensor_after(s1.time_usec);
    assert_eq!(s2.time_usec, 8000);
    let session = plant.finish();
    assert_eq!(session.counters.stale_actuators, 2);
    assert_eq!(session.sim.time_us(), 8000);
}

#[test]
fn sensor_groups_and_gps_rate_in_simulated_time() {
    let sim = Simulator::new(SimConfig::default()).unwrap();
    let plant = start_plant(sim, |_| {});
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    let (mut s, _) = ap.sensor();
    let mut gps_times = Vec::new();
    let mut groups = std::collections::BTreeMap::new();
    let deadline = Deadline::new(4 * WAIT, "2 s of simulated time");
    while s.time_usec < 2_000_000 {
        deadline.check();
        ap.actuators(s.time_usec, [0.0; 4], false);
        let (next, others) = ap.sensor_after(s.time_usec);
        for m in others {
            if let kestrel::mavlink::dialects::common::MavMessage::HIL_GPS(g) = m {
                assert_eq!(g.fix_type, 3);
                // a resent sample brings its fix again
                if gps_times.last() != Some(&g.time_usec) {
                    gps_times.push(g.time_usec);
                }
            }
        }
        *groups.entry(next.fields_updated.bits()).or_insert(0) += 1;
        s = next;
    }
    plant.finish();
    // 10 Hz GPS: one fix every 100 ms of simulated time
    assert!(
        gps_times.windows(2).all(|w| w[1] - w[0] == 100_000),
        "{gps_times:?}"
    );
    assert_eq!(gps_times.len(), 20);
    // accel+gyro every sample, mag+baro at 50 Hz with them
    assert_eq!(groups.get(&0x3F), Some(&400));
    assert_eq!(groups.get(&0x1BFF), Some(&100));
    assert_eq!(groups.len(), 2);
}
