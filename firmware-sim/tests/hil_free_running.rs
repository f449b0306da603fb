//! Free-running (--no-lockstep): the plant steps on the wall clock and counts late answers.

mod common;
use common::*;
use firmware_sim::hil::Speed;

#[test]
fn steps_without_waiting_and_counts_missing_and_late_answers() {
    let plant = start_plant(ideal(EIGHT_METRES_UP), |c| {
        c.lockstep = false;
        c.speed = Speed::Factor(1.0);
        c.duration = Some(0.4);
    });
    let mut ap = FakeAutopilot::new(plant.addr);
    ap.heartbeat();
    let (s, _) = ap.sensor();
    ap.actuators(s.time_usec, [0.0; 4], false);
    // answer only every fourth sample, and stamp them with an old time
    let mut seen = 0;
    let deadline = Deadline::new(WAIT, "0.4 s of free-running samples");
    while let Some((s, _)) = ap.next_sensor() {
        deadline.check();
        seen += 1;
        if seen % 4 == 0 {
            ap.actuators(s.time_usec.saturating_sub(8000), [0.0; 4], false);
        }
        if s.time_usec >= 396_000 {
            break;
        }
    }
    let session = plant.join();
    assert!((session.sim.time() - 0.4).abs() < 1e-9);
    let c = &session.counters;
    // 100 periods; about three in four had no answer, and every answer but the first (for the
    // sample it came after) was late. Counted against what the plant received: on a loaded
    // machine this thread may see, and so answer, fewer samples.
    assert!(c.missed_periods >= 60, "{c:?}");
    assert!(c.actuator_messages >= 5, "{c:?}");
    assert!(c.late_actuators + 1 >= c.actuator_messages, "{c:?}");
}
