//! The commander's takeoff, hold, land and arming tests (the newer modes test in their own files).
use super::*;

fn ready() -> EstimatorStatus {
    EstimatorStatus {
        imu_ok: true,
        mag_ok: true,
        baro_ok: true,
        gps_ok: true,
        attitude_ok: true,
        position_ok: true,
    }
}

#[test]
fn land_winds_the_thrust_down_on_ground_contact_whatever_the_controller_asks() {
    // the LQR: on the ground in LAND it asked for 0.72 of the hover thrust for ever
    let mut c = Commander::default();
    let s = VehicleState::default();
    c.handle(Request::Arm { force: false }, &s, &ready(), None);
    c.land_detector.set_landed(false);
    c.handle(Request::Land, &s, &ready(), None);
    let mut ratio = 0.72;
    let mut t: f64 = 0.0;
    while c.armed {
        let sp = c.step(&s, ratio, 0.004);
        // the autopilot applies the ceiling to the controller's demand
        ratio = sp
            .and_then(|sp| sp.max_thrust)
            .map_or(0.72, |ceiling| ceiling.min(0.72));
        t += 0.004;
        assert!(t < 5.0, "still armed: ceiling {:?}", c.thrust_ceiling());
    }
    // contact after 0.25 s, below 0.7 at 0.28 s more, landed 0.5 s later, disarmed 1 s later
    assert!((t - 2.03).abs() < 0.05, "{t}");
    assert!(c.messages.iter().any(|m| m == "Landed: disarmed"));
    assert_eq!(c.thrust_ceiling(), None);
}

#[test]
fn a_vehicle_on_its_back_is_not_armed_and_never_keeps_its_motors_running() {
    let mut c = Commander::default();
    let back = VehicleState {
        attitude: nalgebra::UnitQuaternion::from_euler_angles(3.1, 0.0, 0.0),
        ..VehicleState::default()
    };
    let out = c.handle(Request::Arm { force: false }, &back, &ready(), None);
    assert!(
        matches!(&out, Outcome::Denied(w) if w.contains("FD_FAIL_R")),
        "{out:?}"
    );
    assert!(!c.armed);
    // forced, or turned over once armed: the failure detector stops the motors
    c.handle(Request::Arm { force: true }, &back, &ready(), None);
    assert!(c.armed);
    let input = FailureInput {
        attitude: back.attitude,
        body_rates: Vector3::zeros(),
        commanded_angular_accel: Vector3::zeros(),
    };
    let mut t = 0.0;
    while c.armed {
        c.failure_check(&input, 0.02, 0.004);
        assert!(c.step(&back, 0.0, 0.004).is_none() || c.armed);
        t += 0.004;
        assert!(t < 1.0, "still armed");
    }
    assert!(
        c.messages
            .last()
            .is_some_and(|m| m.starts_with("Flight termination: roll")),
        "{:?}",
        c.messages
    );
    assert!(matches!(c.termination, Some(Failure::Roll(_))));
}

#[test]
fn home_is_set_once_the_position_is_valid_and_again_at_arming() {
    let mut c = Commander::default();
    let origin = GeoPoint::default();
    let here = VehicleState {
        position: Vector3::new(1.0, 2.0, 0.0),
        ..VehicleState::default()
    };
    c.update_home(&here, Some(origin), false);
    assert_eq!(c.home, None, "no valid position yet");
    c.update_home(&here, Some(origin), true);
    assert_eq!(c.home, Some(here.position));
    assert!(c.home_geo.is_some());
    assert_eq!(c.messages, ["Home set"]);
    // once: moving on the ground does not move it, arming does
    let there = VehicleState {
        position: Vector3::new(3.0, 2.0, 0.0),
        ..VehicleState::default()
    };
    c.update_home(&there, Some(origin), true);
    assert_eq!(c.home, Some(here.position));
    c.handle(
        Request::Arm { force: false },
        &there,
        &ready(),
        Some(origin),
    );
    assert_eq!(c.home, Some(there.position));
}

#[test]
fn custom_modes_are_px4s() {
    assert_eq!(FlightMode::Takeoff.custom_mode(), 33_816_576);
    assert_eq!(FlightMode::Hold.custom_mode(), 50_593_792);
    assert_eq!(FlightMode::Land.custom_mode(), 100_925_440);
}

#[test]
fn arming_checks_name_what_is_missing_and_force_skips_them() {
    let mut c = Commander::default();
    let status = EstimatorStatus {
        gps_ok: false,
        ..ready()
    };
    let out = c.handle(
        Request::Arm { force: false },
        &VehicleState::default(),
        &status,
        None,
    );
    assert!(
        matches!(out, Outcome::Denied(ref w) if w.contains("GPS")),
        "{out:?}"
    );
    assert!(!c.armed);
    assert_eq!(
        c.handle(
            Request::Arm { force: true },
            &VehicleState::default(),
            &status,
            None
        ),
        Outcome::Accepted
    );
    assert!(c.armed);
}

#[test]
fn takeoff_before_arming_starts_on_arming_and_climbs_on_a_trapezoid() {
    let mut c = Commander::default();
    let origin = GeoPoint::default();
    let s = VehicleState::default();
    assert_eq!(
        c.handle(
            Request::Takeoff {
                altitude: Some(origin.altitude + 10.0)
            },
            &s,
            &ready(),
            Some(origin)
        ),
        Outcome::Accepted
    );
    assert_eq!(c.mode, FlightMode::Takeoff);
    assert!(c.step(&s, 0.0, 0.004).is_none(), "disarmed: motors off");
    c.handle(Request::Arm { force: false }, &s, &ready(), Some(origin));
    let mut z = 0.0;
    let mut t: f64 = 0.0;
    let mut peak_speed: f64 = 0.0;
    while c.mode == FlightMode::Takeoff {
        let sp = c
            .step(
                &VehicleState {
                    position: Vector3::new(0.0, 0.0, z),
                    velocity: Vector3::new(0.0, 0.0, -1.0),
                    ..s
                },
                1.0,
                0.004,
            )
            .unwrap();
        z = sp.position.z;
        peak_speed = peak_speed.max(-sp.velocity.z);
        t += 0.004;
        assert!(t < 10.0);
    }
    assert!((z + 10.0).abs() < 1e-6);
    // 10 m at 3 m/s with 3 m/s² ramps: 10/3 + 1 = 4.33 s
    assert!((t - 4.333).abs() < 0.02, "{t}");
    assert!((peak_speed - 3.0).abs() < 1e-9);
    // a takeoff "below" the vehicle is refused, as PX4 does
    let out = c.handle(
        Request::Takeoff {
            altitude: Some(origin.altitude + 5.0),
        },
        &VehicleState {
            position: Vector3::new(0.0, 0.0, -10.0),
            ..s
        },
        &ready(),
        Some(origin),
    );
    assert!(matches!(out, Outcome::Denied(_)));
}

#[test]
fn land_descends_slowly_near_the_ground_and_disarms_after_touchdown() {
    let mut c = Commander::default();
    let s = VehicleState::default();
    c.handle(Request::Arm { force: false }, &s, &ready(), None);
    c.land_detector.set_landed(false);
    let high = VehicleState {
        position: Vector3::new(0.0, 0.0, -10.0),
        velocity: Vector3::new(0.0, 0.0, 1.5),
        ..s
    };
    c.handle(Request::Land, &high, &ready(), None);
    let sp = c.step(&high, 0.9, 0.004).unwrap();
    assert_eq!(sp.vertical_velocity, Some(1.5));
    let low = VehicleState {
        position: Vector3::new(0.0, 0.0, -0.5),
        velocity: Vector3::new(0.0, 0.0, 0.5),
        ..s
    };
    assert_eq!(
        c.step(&low, 0.9, 0.004).unwrap().vertical_velocity,
        Some(0.5)
    );
    // touchdown: still, low thrust → landed after 0.5 s, disarmed 1 s later
    let mut t: f64 = 0.0;
    while c.armed {
        c.step(&s, 0.3, 0.004);
        t += 0.004;
        assert!(t < 3.0);
    }
    assert!((t - 1.5).abs() < 0.01, "{t}");
    assert!(c.messages.iter().any(|m| m.contains("Landed")));
}

/// A vehicle that follows the setpoint exactly, on the ground below z = 0; returns the
/// setpoints (None: motors off or idle).
struct Toy {
    state: VehicleState,
    dt: f64,
}

impl Toy {
    fn on_ground() -> Self {
        Self {
            state: VehicleState::default(),
            dt: 0.004,
        }
    }

    fn thrust_ratio(&self) -> f64 {
        if self.state.position.z < -0.01 || self.state.velocity.z < -0.01 {
            1.0
        } else {
            0.3
        }
    }

    fn step(&mut self, c: &mut Commander) -> Option<Setpoint> {
        let sp = c.step(&self.state, self.thrust_ratio(), self.dt);
        match sp {
            Some(sp) => match sp.vertical_velocity {
                Some(vz) => {
                    self.state.position.z += vz * self.dt;
                    self.state.velocity.z = vz;
                }
                None => {
                    self.state.position = sp.position;
                    self.state.velocity = sp.velocity;
                }
            },
            None => self.state.velocity = Vector3::zeros(),
        }
        if self.state.position.z >= 0.0 {
            self.state.position.z = 0.0;
            self.state.velocity.z = self.state.velocity.z.min(0.0);
        }
        sp
    }

    /// Steps for `seconds`, or until `until` holds; returns the setpoints.
    fn run(
        &mut self,
        c: &mut Commander,
        seconds: f64,
        until: impl Fn(&Commander) -> bool,
    ) -> Vec<Option<Setpoint>> {
        let mut out = Vec::new();
        for _ in 0..(seconds / self.dt).round() as usize {
            out.push(self.step(c));
            if until(c) {
                break;
            }
        }
        out
    }
}

fn handle(c: &mut Commander, r: Request, toy: &Toy) -> Outcome {
    c.handle(r, &toy.state, &ready(), Some(GeoPoint::default()))
}

fn takeoff_to(height: f64) -> Request {
    Request::Takeoff {
        altitude: Some(GeoPoint::default().altitude + height),
    }
}

#[test]
fn land_right_after_arming_with_a_takeoff_stays_down_and_disarms() {
    // the README's sequence: TAKEOFF (pending), ARM (the climb starts), LAND at once
    let mut c = Commander::default();
    let mut toy = Toy::on_ground();
    assert_eq!(handle(&mut c, takeoff_to(10.0), &toy), Outcome::Accepted);
    assert_eq!(
        handle(&mut c, Request::Arm { force: false }, &toy),
        Outcome::Accepted
    );
    assert_eq!(c.landed_state(), LandedState::Takeoff);
    toy.run(&mut c, 0.02, |_| false); // the climb has begun, the detector still says landed
    assert!(c.landed());
    assert_eq!(handle(&mut c, Request::Land, &toy), Outcome::Accepted);
    assert_eq!(c.mode, FlightMode::Land);
    assert_eq!(c.landed_state(), LandedState::OnGround);
    assert!(c.resting());
    let sps = toy.run(&mut c, 5.0, |c| !c.armed);
    assert!(!c.armed, "still armed after 5 s on the ground");
    // COM_DISARM_LAND = 1 s after the LAND (the detector never saw a liftoff)
    let t = sps.len() as f64 * toy.dt;
    assert!((t - 1.0).abs() < 0.05, "disarmed after {t} s");
    assert!(
        toy.state.position.z > -0.01,
        "left the ground: {}",
        toy.state.position.z
    );
    for sp in sps.iter().flatten() {
        assert!(sp.vertical_velocity.is_some_and(|v| v > 0.0), "{sp:?}");
    }
    assert!(
        c.messages.iter().any(|m| m == "Takeoff cancelled"),
        "{:?}",
        c.messages
    );
    assert!(
        c.messages.iter().any(|m| m == "Landed: disarmed"),
        "{:?}",
        c.messages
    );
}

#[test]
fn land_or_hold_before_arming_cancels_the_pending_takeoff() {
    for (request, mode) in [
        (Request::Land, FlightMode::Land),
        (Request::Hold, FlightMode::Hold),
    ] {
        let mut c = Commander::default();
        let mut toy = Toy::on_ground();
        handle(&mut c, Request::Takeoff { altitude: None }, &toy);
        assert_eq!(handle(&mut c, request, &toy), Outcome::Accepted);
        assert_eq!(c.mode, mode);
        assert!(c.messages.iter().any(|m| m == "Takeoff cancelled"));
        handle(&mut c, Request::Arm { force: false }, &toy);
        assert!(c.armed);
        assert_eq!(c.mode, mode, "arming must not start the cancelled takeoff");
        assert_eq!(c.landed_state(), LandedState::OnGround);
        let sps = toy.run(&mut c, 15.0, |c| !c.armed);
        assert!(toy.state.position.z > -0.01, "{request:?}: climbed");
        assert!(!c.armed, "{request:?}: still armed");
        let t = sps.len() as f64 * toy.dt;
        // LAND: disarmed as landed (COM_DISARM_LAND); HOLD: idle until COM_DISARM_PRFLT
        let expected = if mode == FlightMode::Land { 1.0 } else { 10.0 };
        assert!(
            (t - expected).abs() < 0.05,
            "{request:?}: disarmed after {t} s"
        );
    }
}

#[test]
fn hold_on_the_ground_with_the_climb_starting_cancels_it() {
    let mut c = Commander::default();
    let mut toy = Toy::on_ground();
    handle(&mut c, Request::Arm { force: false }, &toy);
    handle(&mut c, takeoff_to(10.0), &toy);
    toy.run(&mut c, 0.02, |_| false);
    assert!(c.landed());
    handle(&mut c, Request::Hold, &toy);
    assert_eq!(c.mode, FlightMode::Hold);
    assert!(
        toy.run(&mut c, 2.0, |_| false)
            .iter()
            .all(|sp| sp.is_none()),
        "idle on the ground"
    );
    assert!(c.armed && c.resting());
}

#[test]
fn land_during_the_climb_descends_from_where_it_is() {
    let mut c = Commander::default();
    let mut toy = Toy::on_ground();
    handle(&mut c, takeoff_to(10.0), &toy);
    handle(&mut c, Request::Arm { force: false }, &toy);
    toy.run(&mut c, 10.0, |_| false);
    assert_eq!(
        c.mode,
        FlightMode::Hold,
        "the takeoff completes when nothing interrupts it"
    );
    assert!((toy.state.position.z + 10.0).abs() < 1e-6);

    // at 4 m on the way up
    let mut c = Commander::default();
    let mut toy = Toy::on_ground();
    toy.state.position.x = 3.0;
    handle(&mut c, takeoff_to(10.0), &toy);
    handle(&mut c, Request::Arm { force: false }, &toy);
    toy.run(&mut c, 10.0, |c: &Commander| {
        c.climb.is_some_and(|k| k.z < -4.0)
    });
    assert_eq!(c.landed_state(), LandedState::Takeoff);
    assert!(!c.landed());
    let z0 = toy.state.position.z;
    assert_eq!(handle(&mut c, Request::Land, &toy), Outcome::Accepted);
    assert_eq!(c.mode, FlightMode::Land);
    assert_eq!(c.landed_state(), LandedState::Landing);
    let first = toy.step(&mut c).unwrap();
    assert!(
        first.vertical_velocity.is_some_and(|v| v > 0.0),
        "{first:?}"
    );
    assert_eq!(first.position.x, 3.0);
    assert!(toy.state.position.z > z0, "not descending");
    let sps = toy.run(&mut c, 30.0, |c| !c.armed);
    assert!(!c.armed, "did not land and disarm");
    assert!(sps
        .iter()
        .flatten()
        .all(|sp| sp.vertical_velocity.is_some()));
    assert!(!c.messages.iter().any(|m| m == "Takeoff complete"));
}

#[test]
fn hold_during_the_climb_stops_smoothly_and_holds() {
    let mut c = Commander::default();
    let mut toy = Toy::on_ground();
    handle(&mut c, takeoff_to(20.0), &toy);
    handle(&mut c, Request::Arm { force: false }, &toy);
    toy.run(&mut c, 10.0, |c: &Commander| {
        c.climb.is_some_and(|k| k.z < -5.0)
    });
    let climb = c.climb.unwrap();
    assert!((climb.speed - 3.0).abs() < 1e-9, "cruising: {climb:?}");
    let before = toy.state.position;
    assert_eq!(handle(&mut c, Request::Hold, &toy), Outcome::Accepted);
    assert_eq!(c.mode, FlightMode::Hold);
    assert_eq!(c.landed_state(), LandedState::InAir);
    // the reference brakes at MPC's takeoff acceleration: v²/2a = 1.5 m further, no step
    let stopping = 3.0 * 3.0 / (2.0 * c.config.takeoff_acceleration);
    let mut last = before;
    let mut max_step: f64 = 0.0;
    for sp in toy.run(&mut c, 5.0, |_| false) {
        let sp = sp.unwrap();
        assert!(sp.vertical_velocity.is_none());
        max_step = max_step.max((sp.position - last).norm());
        last = sp.position;
    }
    assert!(
        max_step <= 3.0 * toy.dt + 1e-9,
        "position setpoint stepped {max_step} m"
    );
    let climbed = before.z - last.z;
    assert!(
        (climbed - stopping).abs() < 0.02,
        "stopped {climbed} m above where HOLD came (stopping distance {stopping} m)"
    );
    assert_eq!((last.x, last.y), (before.x, before.y));
    assert!(c.climb.is_none() && c.mode == FlightMode::Hold);
    // and it holds there
    let held = toy.run(&mut c, 2.0, |_| false);
    assert!(held
        .iter()
        .flatten()
        .all(|sp| sp.position == last && sp.velocity == Vector3::zeros()));
    assert!(
        !c.messages.iter().any(|m| m == "Takeoff complete"),
        "{:?}",
        c.messages
    );
}

#[test]
fn a_new_takeoff_during_the_climb_retargets_it_without_a_jump() {
    let mut c = Commander::default();
    let mut toy = Toy::on_ground();
    handle(&mut c, takeoff_to(5.0), &toy);
    // a second one before arming replaces the first
    handle(&mut c, takeoff_to(12.0), &toy);
    handle(&mut c, Request::Arm { force: false }, &toy);
    toy.run(&mut c, 10.0, |c: &Commander| {
        c.climb.is_some_and(|k| k.z < -3.0)
    });
    assert_eq!(handle(&mut c, takeoff_to(8.0), &toy), Outcome::Accepted);
    let mut last = toy.state.position;
    for sp in toy.run(&mut c, 10.0, |_| false).into_iter().flatten() {
        assert!((sp.position - last).norm() <= 3.0 * toy.dt + 1e-9);
        last = sp.position;
    }
    assert!((last.z + 8.0).abs() < 1e-6, "ended at {}", -last.z);
    assert_eq!(c.mode, FlightMode::Hold);
    assert!(c.messages.iter().any(|m| m == "Takeoff complete"));
}

#[test]
fn the_altitude_limit_bounds_takeoff_targets() {
    // (the envelope's own limits are tested in envelope.rs)

    // in flight at 10 m, a takeoff to 10 000 m AMSL is denied and changes nothing
    let mut c = Commander::default();
    let mut toy = Toy::on_ground();
    handle(&mut c, takeoff_to(10.0), &toy);
    handle(&mut c, Request::Arm { force: false }, &toy);
    toy.run(&mut c, 10.0, |_| false);
    assert_eq!(c.mode, FlightMode::Hold);
    let out = handle(
        &mut c,
        Request::Takeoff {
            altitude: Some(10_000.0),
        },
        &toy,
    );
    assert!(
        matches!(&out, Outcome::Denied(w) if w.contains("GF_MAX_VER_DIST 120 m exceeded")),
        "{out:?}"
    );
    let text = c.messages.last().unwrap();
    assert!(
        text.starts_with("Takeoff denied: GF_MAX_VER_DIST 120 m"),
        "{text}"
    );
    assert!(
        text[..50].contains("GF_MAX_VER_DIST 120 m"),
        "the limit is in the first chunk"
    );
    assert_eq!(c.mode, FlightMode::Hold);
    assert!(c.climb.is_none());
    // 110 m more is within it
    assert_eq!(handle(&mut c, takeoff_to(120.0), &toy), Outcome::Accepted);
    // on the ground, the default takeoff altitude is checked too
    let mut c = Commander::new(CommanderConfig {
        max_altitude_above_home: 2.0,
        ..CommanderConfig::default()
    });
    let toy = Toy::on_ground();
    let out = handle(&mut c, Request::Takeoff { altitude: None }, &toy);
    assert!(matches!(out, Outcome::Denied(_)), "{out:?}");
    assert_eq!(c.mode, FlightMode::Hold);
    c.config.max_altitude_above_home = 0.0;
    assert_eq!(handle(&mut c, takeoff_to(500.0), &toy), Outcome::Accepted);
}

/// The flight envelope and the ground in every mode, on the commander's toy plant.
mod envelope {
    use nalgebra::Vector3;

    use crate::commander::toy::{Toy, DT};
    use crate::commander::*;

    #[test]
    fn the_envelope_refuses_targets_below_the_ground_above_the_ceiling_and_beyond_the_distance() {
        let mut c = Commander::default();
        c.config.max_distance_from_home = 50.0;
        let mut toy = Toy::flying_at(&mut c, 10.0);
        let hold = toy.state.position;
        // the COMMAND_INT frame 0 (AMSL) with z = 10: 478 m below a home at 488 m
        let low = Request::Reposition(Reposition {
            altitude: Some(10.0),
            ..Reposition::default()
        });
        assert_eq!(
            toy.handle(&mut c, low),
            Outcome::Denied("478.0 m below home".into())
        );
        assert_eq!(
            c.messages.last().unwrap(),
            "Reposition denied: 478.0 m below home"
        );
        let far = GeoPoint::default().offset(&Vector3::new(60.0, 0.0, -10.0));
        let out = toy.handle(
            &mut c,
            Request::Reposition(Reposition {
                latitude: Some(far.latitude),
                longitude: Some(far.longitude),
                ..Reposition::default()
            }),
        );
        assert!(
            matches!(&out, Outcome::Denied(w) if w.starts_with("GF_MAX_HOR_DIST 50 m exceeded")),
            "{out:?}"
        );
        toy.run(&mut c, 5.0, |_, _| false);
        assert!((toy.state.position - hold).norm() < 1e-9, "moved");
        // KES_GND_MARGIN lets a target lie that far below home
        c.config.ground_margin = 5.0;
        let below = Request::Reposition(Reposition {
            altitude: Some(GeoPoint::default().altitude - 4.0),
            ..Reposition::default()
        });
        assert_eq!(toy.handle(&mut c, below), Outcome::Accepted);
    }

    #[test]
    fn a_target_at_or_below_the_ground_lands_there_and_disarms_in_hold_and_offboard() {
        for offboard in [false, true] {
            let mut c = Commander::default();
            c.config.ground_margin = 3.0;
            let mut toy = Toy::flying_at(&mut c, 5.0);
            let target = Vector3::new(3.0, 0.0, 2.0); // 2 m below home: within the margin
            if offboard {
                let sp = OffboardSetpoint::Trajectory {
                    position: Some(target),
                    velocity: None,
                    acceleration: None,
                    yaw: None,
                    yaw_rate: None,
                };
                c.receive_offboard(sp, &toy.state);
                assert_eq!(
                    toy.handle(&mut c, Request::SetMode(FlightMode::Offboard)),
                    Outcome::Accepted
                );
            } else {
                let p = GeoPoint::default().offset(&target);
                let r = Request::Reposition(Reposition {
                    latitude: Some(p.latitude),
                    longitude: Some(p.longitude),
                    altitude: Some(p.altitude),
                    ..Reposition::default()
                });
                assert_eq!(toy.handle(&mut c, r), Outcome::Accepted);
            }
            let mut touchdown = None;
            let mut t = 0.0;
            // (one offboard setpoint: its stream's loss is COM_OF_LOSS_T's, 1 s, which only
            // holds; the toy lands within it)
            toy.run(&mut c, 60.0, |c, toy| {
                t += DT;
                if touchdown.is_none() && toy.state.position.z >= 0.0 {
                    touchdown = Some(t);
                }
                !c.armed
            });
            let touchdown = touchdown.expect("never touched down");
            assert!(!c.armed, "offboard {offboard}: {:?}", c.messages);
            assert_eq!(c.landed_state(), LandedState::OnGround);
            assert!(c.messages.iter().any(|m| m == "Landed: disarmed"));
            // contact, maybe landed, landed, COM_DISARM_LAND: within 3 s of touching down
            assert!(
                t - touchdown < 3.0,
                "disarmed {:.2} s after touchdown",
                t - touchdown
            );
        }
    }

    #[test]
    fn an_offboard_position_outside_the_envelope_is_ignored_and_said_once() {
        let mut c = Commander::default();
        let toy = Toy::flying_at(&mut c, 5.0);
        let at = |z: f64| OffboardSetpoint::Trajectory {
            position: Some(Vector3::new(0.0, 0.0, z)),
            velocity: None,
            acceleration: None,
            yaw: None,
            yaw_rate: None,
        };
        c.messages.clear();
        for _ in 0..10 {
            c.receive_offboard(at(50.0), &toy.state);
        }
        c.receive_offboard(at(f64::NAN), &toy.state);
        assert_eq!(c.ignored_setpoints, 11);
        assert_eq!(c.messages, ["Offboard setpoint ignored: 50.0 m below home"]);
        assert!(c.offboard.last.is_none());
        c.receive_offboard(at(-3.0), &toy.state);
        assert!(c.offboard.last.is_some());
        c.receive_offboard(at(-500.0), &toy.state);
        assert_eq!(c.messages.len(), 2, "{:?}", c.messages);
    }

    #[test]
    fn flying_beyond_gf_max_hor_dist_takes_the_geofence_action() {
        let mut c = Commander::default();
        let mut toy = Toy::flying_at(&mut c, 10.0);
        let p = GeoPoint::default().offset(&Vector3::new(30.0, 0.0, -10.0));
        let r = Request::Reposition(Reposition {
            latitude: Some(p.latitude),
            longitude: Some(p.longitude),
            ..Reposition::default()
        });
        assert_eq!(toy.handle(&mut c, r), Outcome::Accepted);
        toy.run(&mut c, 30.0, |_, _| false);
        c.config.max_distance_from_home = 20.0;
        c.config.fence_action = 5; // Land
        c.fence_check(&toy.state);
        assert_eq!(c.mode, FlightMode::Land, "{:?}", c.messages);
        assert!(c
            .messages
            .iter()
            .any(|m| m.starts_with("Geofence breached: GF_MAX_HOR_DIST 20 m exceeded: 30 m")));
    }
}
