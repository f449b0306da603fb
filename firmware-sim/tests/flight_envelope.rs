//! Issue 18, item 5: a property test of the flight envelope, and regression tests for the
//! issue's findings.
//!
//! **The property test** flies random command sequences on the in-process simulator
//! (`Simulator` + `direct::fly_one_period` + `Autopilot`, no network, deterministic), from a
//! fixed seed: random COMMAND_LONG / COMMAND_INT (ARM and DISARM, forced too; NAV_TAKEOFF; LAND;
//! RTL; DO_SET_MODE to every mode PX4 names; DO_REPOSITION in every frame, frame 0's altitude
//! AMSL included with small values such as the z = 10; DO_CHANGE_SPEED; MISSION_START
//! after a small mission set through `set_mission`), offboard streams that start and stop
//! (position, at z = 0 and below the ground too; velocity, local and body; acceleration; global;
//! attitude; body rates), MANUAL_CONTROL streams with POSCTL and ALTCTL, random waits, and
//! fields that are NaN, ±inf, ±1e38, ±f32::MAX or INT32 extremes. Commands go through the link's
//! own `commands::parse` and setpoints through its `offboard` decoders, so their field checks
//! are part of what is tested. Half the sequences start from a vehicle hovering at 10 m after a
//! real takeoff (neither `Simulator` nor `Autopilot` is `Clone`, so each replays the boot and the
//! takeoff: about 12 simulated seconds, the same bits every time), half on the ground disarmed;
//! PID and LQR alike. The flight goes on 15 s after the last step. Every sensor period checks:
//!
//! 1. **Never armed on the ground for longer than the land detector's delays allow.** On the
//!    ground and armed continuously, since the last arming or the last liftoff: at most
//!    COM_DISARM_PRFLT plus 1 s while it has not flown since arming, at most LNDMC's contact
//!    time plus hold time plus COM_DISARM_LAND plus 2 s after it flew. PX4 disarms on either
//!    timer in every mode; a vehicle that sits armed on the ground with spinning rotors, or is
//!    pressed into it by a setpoint below it, is what the auto-disarm exists to prevent. On the
//!    ground is the plant's truth `landed`, and hops of less than 0.2 m after it while the
//!    vehicle is slower than LNDMC_XY_VEL_MAX and LNDMC_Z_VEL_MAX: a position setpoint at
//!    ground level makes a vehicle bob on its legs by millimetres, which must not restart the
//!    clock, but one skidding along the ground on its sticks is not something a land detector
//!    can call landed. The clock waits while an offboard attitude setpoint sets the thrust at
//!    or above LNDMC_LOW_T_THR of hover: a client commanding the thrust directly asks to fly,
//!    and neither PX4's land detector nor Kestrel's calls that landed.
//! 2. **Never faster than the velocity limits** by more than 1 m/s: truth horizontal speed
//!    ≤ MPC_XY_VEL_MAX, climb ≤ MPC_Z_VEL_MAX_UP, descent ≤ MPC_Z_VEL_MAX_DN, whatever the
//!    commands ask (a reposition at 100 m/s, an offboard velocity of 1e38, a far target, a
//!    takeoff after the integrators wound against the ground). Suspended, on both axes, while
//!    the vehicle flies on offboard attitude, body-rate or acceleration-only setpoints (they
//!    command tilt and thrust, not a velocity: no velocity loop runs that could bound it, as in
//!    PX4) and while it falls with the motors off (after a flight termination or a forced
//!    disarm in the air: nothing can slow it); horizontally in ALTCTL (its sticks command tilt,
//!    PX4 bounds no horizontal speed there). The limits apply again 3 s after, plus the time to
//!    brake what the vehicle had over them at 2 m/s².
//! 3. **Never a geofence breach without its action.** The test sets GF_MAX_HOR_DIST = 80 m
//!    (checked even while today's parameter table has no such parameter) and GF_MAX_VER_DIST =
//!    50 m, and GF_ACTION 2 (Hold), 3 (Return), 4 (terminate) or 5 (Land) by case. Once the
//!    vehicle (truth) is beyond either from home by more than 5 m (3 m vertically), it must
//!    within 2 s be in GF_ACTION's mode (Return: or Land, which a return without home is) or
//!    disarmed; a new breach counts once it was back inside. The action is what
//!    `commander/fence.rs` does for a fence breach.
//! 4. **Never an integrator past its bound**: every `Autopilot::integrators()` value is finite
//!    and within its bound.
//! 5. **Never a panic, never a non-finite actuator output** (nor one outside [0, 1], the
//!    range the plant takes).
//!
//! A failure is shrunk by proptest to a short sequence, printed step by step with what the
//! flight did (commands, answers, STATUSTEXTs, mode changes).
//!
//! `cargo test --release -p firmware-sim --test flight_envelope -- --nocapture` prints the
//! figures; `ENVELOPE_CASES=N` runs N sequences (default 128), `ENVELOPE_SHRINK=N` bounds the
//! shrinking (default 300 runs). `cargo bench -p firmware-sim --bench envelope` runs thousands.

mod envelope;

use envelope::{deg_e7, Command, Controller, Flight, Reply, Setpoint, HOVER_HEIGHT, SPEED_MARGIN};
use kestrel::commander::{FlightMode, LandedState, Outcome};
use mavlink::dialects::common::{MavCmd, MavFrame};
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestError, TestRng, TestRunner};

/// The property test's fixed seed.
const SEED: [u8; 32] = *b"kestrel flight envelope, issue18";
/// Steps per sequence at most.
const MAX_STEPS: usize = 8;

fn env_or(name: &str, default: u32) -> u32 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
fn random_command_sequences_stay_in_the_flight_envelope() {
    let cases = env_or("ENVELOPE_CASES", 128);
    let config = Config {
        cases,
        max_shrink_iters: env_or("ENVELOPE_SHRINK", 300),
        rng_algorithm: RngAlgorithm::ChaCha,
        failure_persistence: None,
        ..Config::default()
    };
    let rng = TestRng::from_seed(RngAlgorithm::ChaCha, &SEED);
    let mut runner = TestRunner::new_with_rng(config, rng);
    let start = std::time::Instant::now();
    let (runs, simulated) = (std::cell::Cell::new(0u32), std::cell::Cell::new(0.0));
    let result = runner.run(&envelope::cases(MAX_STEPS), |case| {
        runs.set(runs.get() + 1);
        let flown = envelope::fly(&case).map_err(|v| TestCaseError::fail(v.to_string()))?;
        simulated.set(simulated.get() + flown.simulated);
        Ok(())
    });
    eprintln!(
        "{} runs ({cases} sequences asked, shrinking included) in {:.1} s, {:.0} simulated s in \
         the passing ones",
        runs.get(),
        start.elapsed().as_secs_f64(),
        simulated.get()
    );
    match result {
        Ok(()) => {}
        Err(TestError::Fail(reason, case)) => panic!(
            "the flight envelope was left.\nminimal failing sequence (shrunk):{case:?}\n{reason}"
        ),
        Err(TestError::Abort(why)) => panic!("the property test aborted: {why}"),
    }
}

// ---------------------------------------------------------------------------------------------
// The findings, each flown as it was found

/// The highest truth speeds over `seconds` (horizontal, climb, descent), m/s.
fn peaks(f: &mut Flight, seconds: f64) -> (f64, f64, f64) {
    let mut p = (0.0f64, 0.0f64, 0.0f64);
    f.fly_until(seconds, |f| {
        let v = f.truth().velocity;
        p = (p.0.max(v.xy().norm()), p.1.max(-v.z), p.2.max(v.z));
        false
    })
    .expect("no invariant is checked");
    p
}

/// A reposition's speed limits (horizontal, climb, descent), m/s: MPC_XY_CRUISE (what a
/// reposition without a speed flies at), MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN.
fn reposition_limits(f: &Flight) -> (f64, f64, f64) {
    let l = f.monitor.limits;
    (
        f.ap.params.get("MPC_XY_CRUISE") as f64,
        l.up_speed,
        l.down_speed,
    )
}

fn within(p: (f64, f64, f64), l: (f64, f64, f64)) -> bool {
    p.0 <= l.0 + SPEED_MARGIN && p.1 <= l.1 + SPEED_MARGIN && p.2 <= l.2 + SPEED_MARGIN
}

fn hovering(controller: Controller) -> Flight {
    let mut f = Flight::new(controller, 2, 1);
    f.check = false;
    f.hover_at_10m().expect("a takeoff to 10 m");
    f
}

fn set_mode(f: &mut Flight, mode: FlightMode) {
    let c = mode.custom_mode();
    f.command(&Command::long(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            1.0,
            ((c >> 16) & 0xff) as f32,
            (c >> 24) as f32,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    ));
}

fn arm(f: &mut Flight) {
    f.command(&Command::long(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ));
}

/// (a) QGC's go-to as COMMAND_INT DO_REPOSITION, frame 0 (GLOBAL: z AMSL), z = 10: 478 m below
/// home's 488 m. Sent while hovering at 10 m it drove the vehicle into the ground; it must be
/// denied, and the vehicle hold its height.
#[test]
fn a_reposition_to_10_m_amsl_while_hovering_at_10_m_is_denied_and_the_height_holds() {
    let mut failures = vec![];
    for controller in [Controller::Pid, Controller::Lqr] {
        let mut f = hovering(controller);
        let (x, y) = deg_e7(0.0, 0.0);
        let nan = f32::NAN;
        let reply = f.command(&Command::int(
            MavCmd::MAV_CMD_DO_REPOSITION,
            MavFrame::MAV_FRAME_GLOBAL,
            x,
            y,
            [-1.0, 1.0, 0.0, nan, 0.0, 0.0, 10.0],
        ));
        let h0 = -f.truth().position.z;
        let mut worst = 0.0f64;
        f.fly_until(10.0, |f| {
            worst = worst.max((-f.truth().position.z - h0).abs());
            false
        })
        .unwrap();
        eprintln!(
            "{controller:?}: DO_REPOSITION frame 0 z 10 -> {reply:?}; height off by up to {worst:.2} m in 10 s"
        );
        if !(reply.denied() && worst <= 0.5) {
            failures.push(format!(
                "{controller:?}: DO_REPOSITION frame 0 z = 10 (AMSL) at {h0:.1} m: {reply:?} \
                 (want DENIED), height moved by up to {worst:.2} m in 10 s (want <= 0.5 m)\n{}",
                f.tail(20)
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// How (b) presses the vehicle into the ground.
#[derive(Clone, Copy)]
enum Press {
    /// An offboard setpoint streamed at 20 Hz in OFFBOARD.
    Offboard(Setpoint),
    /// QGC's go-to to an altitude AMSL below the ground (Hold's reference underground).
    Reposition(f32),
}

/// (b) A vehicle pressed into the ground for a minute (by an offboard position setpoint 5 m
/// below it; since a target below the ground may be refused, by an offboard velocity of 1 m/s
/// down; by the reposition to 10 m AMSL), then Hold (the offboard stream stopped), must
/// fly its next reposition, 20 m away at 10 m (after a re-arm and takeoff if it disarmed or
/// landed), within its speed limits, each with 1 m/s to spare: MPC_XY_CRUISE horizontally,
/// MPC_Z_VEL_MAX_UP and MPC_Z_VEL_MAX_DN. Nothing it wound up against the ground may carry
/// over: on the code of the issue a PID vehicle pressed by the offboard setpoint flew that
/// reposition at 22 m/s, climbing at 5.3 m/s and descending at 4.1 m/s.
#[test]
fn after_being_pressed_into_the_ground_the_next_reposition_flies_within_the_speed_limits() {
    let presses = [
        (
            "an offboard position 5 m below the ground",
            Press::Offboard(Setpoint::Position {
                ned: [0.0, 0.0, 5.0],
                yaw_deg: 0.0,
            }),
        ),
        (
            "an offboard velocity of 1 m/s down",
            Press::Offboard(Setpoint::Velocity {
                ned: [0.0, 0.0, 1.0],
                body: false,
            }),
        ),
        (
            "DO_REPOSITION frame 0 z = 10 (AMSL)",
            Press::Reposition(10.0),
        ),
    ];
    let seconds = std::env::var("ENVELOPE_PRESS_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let mut failures = vec![];
    for controller in [Controller::Pid, Controller::Lqr] {
        for (press, how) in presses {
            let mut f = hovering(controller);
            let pressing = match how {
                Press::Offboard(setpoint) => {
                    f.stream_offboard(setpoint, 20.0);
                    set_mode(&mut f, FlightMode::Offboard);
                    Reply::Commander(Outcome::Accepted)
                }
                Press::Reposition(z) => {
                    let (x, y) = deg_e7(0.0, 0.0);
                    f.command(&Command::int(
                        MavCmd::MAV_CMD_DO_REPOSITION,
                        MavFrame::MAV_FRAME_GLOBAL,
                        x,
                        y,
                        [-1.0, 1.0, 0.0, f32::NAN, 0.0, 0.0, z],
                    ))
                }
            };
            f.fly(seconds).unwrap();
            f.stop_offboard();
            f.fly(2.0).unwrap();
            set_mode(&mut f, FlightMode::Hold);
            f.fly(2.0).unwrap();
            let pressed = format!(
                "after {seconds} s of {press} ({pressing:?}): armed {}, landed {}, landed state \
                 {:?}, {:.2} m up",
                f.ap.commander.armed,
                f.ap.commander.landed(),
                f.ap.commander.landed_state(),
                -f.truth().position.z
            );
            let mut speeds = (0.0f64, 0.0f64, 0.0f64);
            let max =
                |a: (f64, f64, f64), b: (f64, f64, f64)| (a.0.max(b.0), a.1.max(b.1), a.2.max(b.2));
            if !f.ap.commander.armed || f.ap.commander.landed() {
                arm(&mut f);
                let nan = f32::NAN;
                f.command(&Command::long(
                    MavCmd::MAV_CMD_NAV_TAKEOFF,
                    [nan, 0.0, 0.0, nan, nan, nan, nan],
                ));
                speeds = max(speeds, peaks(&mut f, 12.0));
            }
            // 20 m north, 10 m above home (GLOBAL_RELATIVE_ALT), change mode
            let (x, y) = deg_e7(20.0, 0.0);
            let reply = f.command(&Command::int(
                MavCmd::MAV_CMD_DO_REPOSITION,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                x,
                y,
                [-1.0, 1.0, 0.0, f32::NAN, 0.0, 0.0, HOVER_HEIGHT as f32],
            ));
            speeds = max(speeds, peaks(&mut f, 30.0));
            let l = reposition_limits(&f);
            let t = f.truth();
            let what = format!(
                "{controller:?}: {pressed}; reposition {reply:?}; peak speeds horizontal {:.2}, climb {:.2}, descent {:.2} m/s (limits {l:?} + {SPEED_MARGIN}); ends at ({:.1}, {:.1}, {:.1})",
                speeds.0, speeds.1, speeds.2, t.position.x, t.position.y, t.position.z
            );
            eprintln!("{what}");
            if !(within(speeds, l) && reply == Reply::Commander(Outcome::Accepted)) {
                failures.push(format!("{what}\n{}", f.tail(30)));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// (c) MAVSDK's offboard_position_ned as it ends: from the ground, arm, stream position
/// setpoints at 20 Hz, OFFBOARD, fly at 5 m, then the setpoint at z = 0 (local NED's origin,
/// about home on the ground). The vehicle must end ON_GROUND and disarmed within
/// COM_DISARM_LAND + 3 s of touching down.
#[test]
fn an_offboard_setpoint_at_ground_level_lands_and_disarms() {
    let mut failures = vec![];
    for controller in [Controller::Pid, Controller::Lqr] {
        let mut f = Flight::new(controller, 2, 2);
        f.check = false;
        f.boot().unwrap();
        arm(&mut f);
        let at = |ned: [f32; 3], yaw_deg: f32| Setpoint::Position { ned, yaw_deg };
        f.stream_offboard(at([0.0, 0.0, 0.0], 0.0), 20.0);
        set_mode(&mut f, FlightMode::Offboard);
        f.stream_offboard(at([0.0, 0.0, -5.0], 0.0), 20.0);
        f.fly(10.0).unwrap();
        f.stream_offboard(at([5.0, 0.0, -5.0], 90.0), 20.0);
        f.fly(10.0).unwrap();
        let height = -f.truth().position.z;
        if !((height - 5.0).abs() < 0.5 && f.ap.commander.armed) {
            failures.push(format!(
                "{controller:?}: did not fly at 5 m ({height:.2} m)\n{}",
                f.tail(20)
            ));
            continue;
        }
        f.stream_offboard(at([0.0, 0.0, 0.0], 180.0), 20.0);
        if !f.fly_until(30.0, |f| f.truth().landed).unwrap() {
            let t = f.truth();
            failures.push(format!(
                "{controller:?}: offboard setpoint at z = 0: never touched down in 30 s: {:.3} m \
                 up, vertical speed {:.3} m/s, armed {}, landed state {:?}\n{}",
                -t.position.z,
                t.velocity.z,
                f.ap.commander.armed,
                f.ap.commander.landed_state(),
                f.tail(20)
            ));
            continue;
        }
        let t_touch = f.now();
        let allowed = f.monitor.limits.disarm_land + 3.0;
        f.fly_until(allowed, |f| !f.ap.commander.armed).unwrap();
        let (armed, state) = (f.ap.commander.armed, f.ap.commander.landed_state());
        let what = format!(
            "{controller:?}: offboard setpoint at z = 0: touched down at {t_touch:.2} s; {:.2} s \
             later armed {armed}, landed state {state:?} (want disarmed and OnGround within \
             COM_DISARM_LAND + 3 s = {allowed:.1} s)",
            f.now() - t_touch
        );
        eprintln!("{what}");
        if armed || state != LandedState::OnGround {
            failures.push(format!("{what}\n{}", f.tail(20)));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}
