//! The plant as a drop-in simulator for stock PX4: a test peer that behaves as PX4 v1.16's
//! simulator module (SET_MESSAGE_INTERVAL first, samples stamped 0 or not increasing refused,
//! no actuator message before 2 s of simulated time, then an answer to every sample) boots on
//! the plant's running clock and steps it into lockstep, over TCP and over UDP.

mod peer;
use firmware_sim::hil::Speed;
use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::mavlink::dialects::common::MavResult;
use kestrel::model::Vehicle;
use peer::*;

const PERIOD: u64 = 4000;
const BOOT: u64 = 2_000_000;

/// The ideal vehicle 8 m up, rotors at hover, default (noisy) sensors.
fn eight_metres_up() -> Simulator {
    Simulator::new(SimConfig {
        vehicle: Vehicle::draganflyer().without_aerodynamics(),
        sensors: SensorConfig::default(),
        scenario: Scenario::parse("[initial]\nposition = [0.0, 0.0, -8.0]\n", "t").unwrap(),
        ..SimConfig::default()
    })
    .unwrap()
}

fn hover() -> f32 {
    let v = Vehicle::draganflyer();
    (v.hover_rotor_speed() / v.max_rotor_speed) as f32
}

/// What every PX4-like run must show, whatever the transport. Over UDP (`lossless` false) a
/// test thread starved of CPU on a loaded machine may lose datagrams of the boot, which flows
/// without waiting for anyone (PX4 would see a gap): there the boot's samples may skip whole
/// periods and its counts are looser.
fn check_boot_and_lockstep(p: &mut Px4Peer, speed: f64, lossless: bool) {
    // PX4 boots: samples flow from the first period on, never stamped 0, always increasing;
    // once booted it answers, here with the hover command
    p.controls = [hover(); 4];
    p.armed = true;
    p.run_until(30.0, |p| p.booted());
    let booted_at = p.samples.len();
    assert!(p.refused.is_empty(), "refused stamps {:?}", p.refused);
    assert_eq!(p.samples[0].0 % PERIOD, 0);
    assert!(p.samples[0].0 > 0);
    let gaps: Vec<_> = p
        .samples
        .windows(2)
        .filter(|w| w[1].0 - w[0].0 != PERIOD)
        .map(|w| (w[0].0, w[1].0))
        .collect();
    if lossless {
        assert!(gaps.is_empty(), "one period per sample; gaps {gaps:?}");
    } else {
        assert!(gaps.iter().all(|(a, b)| (b - a) % PERIOD == 0), "{gaps:?}");
        assert!(gaps.len() <= 3, "{gaps:?}");
    }
    // at the real-time pace times the speed factor: the sample of 2 s is not due before 2 s
    // (divided by the speed) after the peer first spoke (PX4 over UDP in its own mode: after
    // the plant spoke, which is earlier)
    let wall = p.samples[booted_at - 1]
        .3
        .duration_since(p.first_sent.unwrap().min(p.samples[0].3))
        .as_secs_f64();
    let expected = (p.samples[booted_at - 1].0 - PERIOD) as f64 * 1e-6 / speed;
    assert!(
        wall > 0.98 * expected && wall < 1.5 * expected + 0.5,
        "a boot of {expected:.3} s of wall time took {wall:.3} s at speed {speed}"
    );
    // GPS and ground truth flowed on the running clock, and the vehicle was held 8 m up
    let (fixes, truths) = if lossless { (19, 350) } else { (8, 150) };
    assert!(p.gps.len() >= fixes, "{} fixes while booting", p.gps.len());
    let boot_truth: Vec<_> = p.truth.iter().filter(|t| t.0 <= BOOT).collect();
    assert!(
        boot_truth.len() >= truths,
        "{} truth messages",
        boot_truth.len()
    );
    assert!(boot_truth.windows(2).all(|w| w[0].1 == w[1].1), "held");

    // then PX4 answers every sample and the plant steps with it, one period per answer
    p.run_until(60.0, |p| p.elapsed_us() >= BOOT + 2_000_000);
    if lossless {
        assert!(p.refused.is_empty(), "refused stamps {:?}", p.refused);
    } else {
        // a resend (the answer late on a loaded machine) repeats a sample already seen
        let seen: std::collections::BTreeSet<u64> = p.samples.iter().map(|s| s.0).collect();
        assert!(
            p.refused.iter().all(|t| seen.contains(t)),
            "{:?}",
            p.refused
        );
    }
    let refused_before = p.refused.len();
    // in lockstep nothing is lost: a lost sample would be resent
    assert!(p.samples[booted_at - 1..]
        .windows(2)
        .all(|w| w[1].0 - w[0].0 == PERIOD));
    // ground truth at the 5000 µs PX4 asked for: 200 Hz of simulated time, over the last
    // second (lockstep, also when a loaded machine made the peer lag behind the boot)
    let last = p.samples.last().unwrap().0;
    // (distinct stamps: a resent sample over UDP carries its truth again)
    let lockstep_truth = p
        .truth
        .iter()
        .map(|t| t.0)
        .filter(|&t| t > last - 1_000_000 - PERIOD && t <= last - PERIOD)
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    assert!(
        (199..=201).contains(&lockstep_truth),
        "{lockstep_truth} HIL_STATE_QUATERNION in the last 1 s"
    );

    // no answer: the plant stands still (and over UDP resends the sample it waits on)
    p.answering = false;
    // the last sample was answered: the plant steps once more and waits on the next
    let waiting = p.answered.last().unwrap() + PERIOD;
    let start = std::time::Instant::now();
    while start.elapsed().as_secs_f64() < 0.3 {
        p.poll_for(std::time::Duration::from_millis(20));
    }
    assert_eq!(p.samples.last().unwrap().0, waiting, "time stood still");
    let resends = &p.refused[refused_before..];
    if lossless {
        assert!(resends.is_empty(), "no resend over TCP: {resends:?}");
    } else {
        assert!(
            !resends.is_empty(),
            "resends seen (and refused as PX4 would)"
        );
        assert!(resends.iter().all(|&t| t == waiting), "{resends:?}");
    }
}

fn check_session(
    session: &firmware_sim::hil::HilSession<impl firmware_sim::hil::Transport>,
    p: &Px4Peer,
) {
    let c = &session.counters;
    let last_answer = *p.answered.last().unwrap();
    // lockstep: the plant waits on the sample after the last answer
    assert_eq!(session.sim.time_us(), last_answer + PERIOD);
    assert_eq!(
        c.lockstep_answers + c.stale_actuators,
        p.answered.len() as u64
    );
    // answers to boot samples that were on their way when the first answer arrived (as many
    // as the peer lagged behind the running clock; on a loaded machine, tens)
    assert!(c.stale_actuators < 100, "{c:?}");
    assert!(c.boot_samples >= BOOT / PERIOD, "{c:?}");
    assert_eq!(c.foreign_messages, 0, "{c:?}");
    // the physics moved only in lockstep, and the vehicle hovered
    assert_eq!(session.sim.physics_steps, 4 * c.lockstep_answers);
    let z = session.sim.truth().position.z;
    assert!((z + 8.0).abs() < 0.05, "z {z}");
}

#[test]
fn px4_over_tcp_boots_on_the_running_clock_then_locks_step() {
    let plant = tcp_plant(eight_metres_up(), config(|c| c.speed = Speed::Factor(1.0)));
    let mut p = Px4Peer::tcp(plant.addr, BOOT);
    // PX4's receive thread asks for ground truth first; its send thread's heartbeat follows
    p.request_truth(5000.0);
    p.heartbeat();
    check_boot_and_lockstep(&mut p, 1.0, true);
    assert_eq!(p.acks.len(), 1);
    assert_eq!(p.acks[0].result, MavResult::MAV_RESULT_ACCEPTED);
    let session = plant.finish();
    check_session(&session, &p);
}

#[test]
fn px4_over_udp_set_message_interval_alone_makes_the_peer() {
    // no HEARTBEAT at all: the request for ground truth is the first and only thing it says
    let plant = udp_plant(eight_metres_up(), config(|c| c.speed = Speed::Factor(4.0)));
    let mut p = Px4Peer::udp(plant.addr, BOOT);
    p.request_truth(5000.0);
    check_boot_and_lockstep(&mut p, 4.0, false);
    assert_eq!(p.acks.len(), 1);
    assert_eq!(p.acks[0].result, MavResult::MAV_RESULT_ACCEPTED);
    let session = plant.finish();
    check_session(&session, &p);
}

#[test]
fn truth_interval_minus_one_is_off_and_zero_the_default() {
    let plant = udp_plant(eight_metres_up(), config(|c| c.speed = Speed::Factor(20.0)));
    let mut p = Px4Peer::udp(plant.addr, 500_000);
    p.request_truth(-1.0);
    p.run_until(30.0, |p| p.booted());
    assert!(
        p.truth.is_empty(),
        "{} truth messages after -1",
        p.truth.len()
    );
    p.request_truth(0.0);
    // the ACK follows the samples sent before the request was handled
    p.run_until(30.0, |p| p.acks.len() == 2);
    let asked_at = p.samples.last().unwrap().0;
    p.run_until(30.0, |p| {
        p.samples.last().unwrap().0 >= asked_at + 1_200_000
    });
    // back to the plant's default (50 Hz) from the next sample on
    let after: std::collections::BTreeSet<_> = p
        .truth
        .iter()
        .map(|t| t.0)
        .filter(|&t| t > asked_at)
        .collect();
    let span = (p.samples.last().unwrap().0 - asked_at) as f64 * 1e-6;
    let rate = after.len() as f64 / span;
    assert!((rate - 50.0).abs() < 3.0, "{rate} Hz");
    assert!(p
        .acks
        .iter()
        .all(|a| a.result == MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(p.acks.len(), 2);
    plant.finish();
}

#[test]
fn px4_udp_mode_waits_for_the_plant_to_speak_first() {
    // `simulator_mavlink start -u PORT`: PX4 binds and waits; the plant is given its address
    let (mut p, px4) = Px4Peer::udp_listening(BOOT);
    let plant = udp_plant(
        eight_metres_up(),
        config(|c| {
            c.speed = Speed::Factor(4.0);
            c.peer = Some(px4);
        }),
    );
    p.wait_for_simulator();
    p.request_truth(5000.0);
    p.heartbeat();
    check_boot_and_lockstep(&mut p, 4.0, false);
    assert_eq!(p.acks.len(), 1);
    let session = plant.finish();
    check_session(&session, &p);
}

#[test]
fn a_second_px4_over_tcp_after_the_first_has_gone_gets_the_pending_sample() {
    let plant = tcp_plant(
        eight_metres_up(),
        config(|c| {
            c.speed = Speed::Factor(20.0);
            c.peer_timeout = std::time::Duration::from_millis(200);
        }),
    );
    let mut first = Px4Peer::tcp(plant.addr, 200_000);
    first.controls = [hover(); 4];
    first.armed = true;
    first.request_truth(5000.0);
    first.run_until(30.0, |p| p.answered.len() >= 50);
    let waiting = first.answered.last().unwrap() + PERIOD;
    first.disconnect();
    std::thread::sleep(std::time::Duration::from_millis(300));
    // PX4 restarted: a new connection; it speaks, and gets the sample the plant waits on
    let mut second = Px4Peer::tcp(plant.addr, 0);
    second.controls = [hover(); 4];
    second.armed = true;
    second.request_truth(5000.0);
    second.run_until(10.0, |p| p.answered.len() >= 10);
    // the sample the plant waits on: after the first's last answer, or that one itself (the
    // last answer may die with its connection: closing a socket with unread data resets it);
    // later when the first lagged behind the running clock and its answers were stale
    assert!(
        second.samples[0].0 >= waiting - PERIOD,
        "{} vs {waiting}",
        second.samples[0].0
    );
    assert!(second.samples.windows(2).all(|w| w[1].0 - w[0].0 == PERIOD));
    // the sample after the last answer: the plant stepped
    second.answering = false;
    let next = second.answered.last().unwrap() + PERIOD;
    second.run_until(10.0, |p| p.samples.last().unwrap().0 == next);
    let session = plant.finish();
    assert_eq!(session.sim.time_us(), next, "{:?}", session.counters);
}

#[test]
fn px4_unpaced_boots_on_the_running_clock_after_its_first_sample_waited_unanswered() {
    // PX4 answers nothing before it has booted on simulated time: at "max" the first sample
    // waits its bounded while, then the clock runs at real time as at speed 1
    let wait = std::time::Duration::from_millis(200);
    let plant = udp_plant(
        eight_metres_up(),
        config(|c| {
            c.speed = Speed::Max;
            c.first_answer_wait = wait;
        }),
    );
    let mut p = Px4Peer::udp(plant.addr, 300_000);
    p.request_truth(5000.0);
    p.controls = [hover(); 4];
    p.armed = true;
    p.run_until(30.0, |p| p.booted());
    // from the first period on, nothing refused, never back (a starved test thread may lose
    // a boot datagram: whole periods)
    assert_eq!(p.samples[0].0, PERIOD);
    assert!(p.refused.is_empty(), "{:?}", p.refused);
    assert!(p
        .samples
        .windows(2)
        .all(|w| w[1].0 > w[0].0 && (w[1].0 - w[0].0) % PERIOD == 0));
    assert!(
        p.samples[1].3 - p.first_sent.unwrap() >= wait,
        "the first sample waited"
    );
    p.run_until(30.0, |p| p.elapsed_us() >= 600_000);
    let session = plant.finish();
    let c = &session.counters;
    assert!(c.boot_samples >= 300_000 / PERIOD, "{c:?}");
    assert!(session.lockstep_from_us.is_some_and(|t| t >= 300_000));
    assert_eq!(session.sim.physics_steps, 4 * c.lockstep_answers);
}
