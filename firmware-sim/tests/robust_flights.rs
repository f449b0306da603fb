//! Issue 8: the autopilot on plants it does not know exactly, through the in-process simulator
//! (no network; default sensor noise, fixed seeds, deterministic). Takeoff to 10 m, hover, land
//! and disarm with both controllers on two vehicles with matched models, with the autopilot's
//! model off the plant's (mass, thrust coefficient, inertia, motor lag), and the failure cases:
//! a wrong rotor layout, a motor failure and a vehicle on its back end with the motors off
//! within 1 s of the attitude limit.
//!
//! `cargo test --release -p firmware-sim --test robust_flights -- --nocapture` prints the
//! figures of every flight.

use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::autopilot::Autopilot;
use kestrel::commander::Request;
use kestrel::model::vehicle::FrameGeometry;
use kestrel::model::Vehicle;
use kestrel::params::Params;
use nalgebra::Vector3;

const PID: f32 = 0.0;
const LQR: f32 = 1.0;
const DT: f64 = 0.004;

/// The third-party plant of the issue: a 1 kg quad_x, from the file the SITL flies it with.
fn quad_x_1kg() -> Vehicle {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../vehicles/quad_x_1kg.toml");
    Vehicle::load(std::path::Path::new(path)).expect("vehicles/quad_x_1kg.toml")
}

fn name(controller: f32) -> &'static str {
    if controller == LQR {
        "lqr"
    } else {
        "pid"
    }
}

/// What one flight showed (times from the takeoff's acceptance, heights above the arming
/// point, from ground truth).
#[derive(Debug, Default)]
struct Flight {
    t95: Option<f64>,
    overshoot: f64,
    rms_horizontal: f64,
    rms_vertical: f64,
    mean_vertical: f64,
    /// The mean over the last 5 s of the hover.
    mean_vertical_late: f64,
    touchdown_speed: Option<f64>,
    /// From the LAND request to the disarm, s.
    disarm_after_land: Option<f64>,
    disarmed: bool,
    /// Touchdowns after the LAND (more than one: it bounced).
    touchdowns: u32,
    /// The hover-thrust estimate at the end over the plant's true hover thrust, − 1.
    hover_error: f64,
    texts: Vec<String>,
}

impl std::fmt::Display for Flight {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "t95 {:.2} s, overshoot {:.3} m, hover RMS {:.3} / {:.3} m (mean {:+.3}, last 5 s {:+.3}), touchdown {:.2} m/s ({} contact), disarmed {:.1} s after LAND; hover thrust estimate {:+.1} %",
            self.t95.unwrap_or(f64::NAN),
            self.overshoot,
            self.rms_horizontal,
            self.rms_vertical,
            self.mean_vertical,
            self.mean_vertical_late,
            self.touchdown_speed.unwrap_or(f64::NAN),
            self.touchdowns,
            self.disarm_after_land.unwrap_or(f64::NAN),
            self.hover_error * 100.0
        )
    }
}

fn params(controller: f32) -> Params {
    let mut p = Params::default();
    p.set("KES_CTRL", controller).unwrap();
    p.set("MIS_TAKEOFF_ALT", 10.0).unwrap();
    p
}

/// Takeoff to 10 m, hover until 25 s after the takeoff was accepted, LAND, until disarmed.
fn fly(plant: Vehicle, model: Vehicle, controller: f32, seed: u64) -> Flight {
    fly_with(plant, model, params(controller), seed)
}

fn fly_with(plant: Vehicle, model: Vehicle, params: Params, seed: u64) -> Flight {
    // the hover thrust as a fraction of the maximum: what the estimator should find
    let plant_hover = 1.0 / plant.thrust_to_weight();
    // white GPS noise, as the bars were set: a receiver's slowly wandering bias (the
    // plant's default) moves the hold point in truth whatever the controller does, which the
    // Python suite measures separately as the spread about the mean hover point
    let mut sim = Simulator::new(SimConfig {
        vehicle: plant,
        seed,
        sensors: SensorConfig::default().white_gps(),
        ..SimConfig::default()
    })
    .unwrap();
    let mut ap = Autopilot::new(model, params, DT).unwrap();
    let home = SensorConfig::default().home;
    ap.set_truth_origin(home);
    let mut flight = Flight::default();
    let (mut t_ack, mut t_land) = (None::<f64>, None::<f64>);
    let mut start = Vector3::zeros();
    let mut hover = Vec::new();
    let mut touchdowns = 0;
    let mut late = Vec::new();
    let mut peak: f64 = f64::MIN;
    while sim.time() < 120.0 {
        let out = firmware_sim::direct::fly_one_period(&mut sim, &mut ap, &home);
        let now = sim.time();
        let truth = sim.truth();
        match (t_ack, t_land) {
            (None, _) => {
                if ap.status().ready() && now > 2.0 {
                    assert_eq!(
                        ap.request(Request::Arm { force: false }),
                        kestrel::commander::Outcome::Accepted
                    );
                    ap.request(Request::Takeoff { altitude: None });
                    t_ack = Some(now);
                    start = truth.position;
                }
            }
            (Some(ta), None) => {
                let height = start.z - truth.position.z;
                peak = peak.max(height);
                if flight.t95.is_none() && height >= 9.5 {
                    flight.t95 = Some(now - ta);
                }
                if now - ta >= 10.0 {
                    hover.push((truth.position - start).xy().norm());
                    flight.mean_vertical += height - 10.0;
                    flight.rms_vertical += (height - 10.0).powi(2);
                }
                if now - ta >= 20.0 {
                    late.push(height - 10.0);
                }
                if now - ta >= 25.0 {
                    assert_eq!(
                        ap.request(Request::Land),
                        kestrel::commander::Outcome::Accepted
                    );
                    t_land = Some(now);
                    sim.plant.last_touchdown_speed = None;
                }
                assert!(out.armed, "disarmed in flight: {:?}", ap.commander.messages);
            }
            (Some(_), Some(tl)) => {
                if std::env::var("TRACE_LAND").is_ok() && start.z - truth.position.z < 0.3 {
                    let st = ap.state();
                    eprintln!(
                        "t {:.3} h {:.3} vz {:.3} est vz {:.3} thrust {:.3} ratio {:.3} contact {} maybe {} landed {} ceiling {:?} hover {:.4}",
                        now - tl,
                        start.z - truth.position.z,
                        truth.velocity.z,
                        st.velocity.z,
                        ap.last_demand.thrust,
                        ap.thrust_ratio(),
                        ap.commander.land_detector.ground_contact,
                        ap.commander.land_detector.maybe_landed,
                        ap.commander.landed(),
                        ap.commander.thrust_ceiling(),
                        ap.hover.hover_thrust()
                    );
                }
                if let Some(v) = sim.plant.last_touchdown_speed.take() {
                    touchdowns += 1;
                    flight.touchdown_speed = Some(flight.touchdown_speed.unwrap_or(0.0).max(v));
                }
                if !out.armed {
                    flight.disarmed = true;
                    flight.disarm_after_land = Some(now - tl);
                    break;
                }
            }
        }
    }
    let n = hover.len().max(1) as f64;
    flight.rms_horizontal = (hover.iter().map(|h| h * h).sum::<f64>() / n).sqrt();
    flight.rms_vertical = (flight.rms_vertical / n).sqrt();
    flight.mean_vertical /= n;
    flight.mean_vertical_late = late.iter().sum::<f64>() / late.len().max(1) as f64;
    flight.overshoot = peak - 10.0;
    flight.touchdowns = touchdowns;
    flight.texts = std::mem::take(&mut ap.commander.messages);
    flight.hover_error = ap.hover.hover_thrust() / plant_hover - 1.0;
    flight
}

fn check_matched(what: &str, f: &Flight) {
    eprintln!("{what}: {f}");
    assert!(f.t95.is_some_and(|t| t <= 6.0), "{what}: {f}");
    assert!(f.overshoot <= 0.2, "{what}: {f}");
    assert!(f.rms_horizontal <= 0.15, "{what}: {f}");
    assert!(f.rms_vertical <= 0.08, "{what}: {f}");
    assert!(f.touchdown_speed.is_some_and(|v| v <= 0.7), "{what}: {f}");
    assert!(f.disarmed, "{what}: {f} {:?}", f.texts);
    assert!(
        f.texts.iter().any(|t| t == "Landed: disarmed"),
        "{what}: {:?}",
        f.texts
    );
}

#[test]
fn both_controllers_fly_the_1kg_quad_x_the_draganflyer_and_the_fl_cw_quad_matched() {
    let example = |file: &str| {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../vehicles")
            .join(file);
        Vehicle::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    };
    let cases = [
        ("1 kg quad_x", quad_x_1kg()),
        ("0.5 kg DraganFlyer", Vehicle::draganflyer()),
        // the numbering neither preset has: FL-CW, FR-CCW, BR-CW, BL-CCW
        ("0.5 kg FL-CW quad", example("quad_fl_cw.toml")),
        (
            "1 kg quad_x (vehicles/quad_x_1kg.toml)",
            example("quad_x_1kg.toml"),
        ),
    ];
    for (vehicle, v) in cases {
        for controller in [PID, LQR] {
            let f = fly(v.clone(), v.clone(), controller, 11);
            check_matched(
                &format!("{} on the {vehicle}, matched", name(controller)),
                &f,
            );
        }
    }
}

/// The autopilot's model of the DraganFlyer, off the plant by one factor.
fn mismatched() -> Vec<(&'static str, Vehicle)> {
    let v = Vehicle::draganflyer;
    let scaled_inertia = |k: f64| {
        let mut m = v();
        m.inertia = m.inertia.map(|j| j * k);
        m
    };
    vec![
        ("mass -30 %", Vehicle { mass: 0.35, ..v() }),
        ("mass +30 %", Vehicle { mass: 0.65, ..v() }),
        (
            "thrust coefficient -35 %",
            Vehicle {
                thrust_coefficient: 3.13e-5 * 0.65,
                ..v()
            },
        ),
        (
            "thrust coefficient +35 %",
            Vehicle {
                thrust_coefficient: 3.13e-5 * 1.35,
                ..v()
            },
        ),
        ("inertia -30 %", scaled_inertia(0.7)),
        ("inertia +30 %", scaled_inertia(1.3)),
        (
            "motor time constant x2",
            Vehicle {
                motor_time_constant: 0.04,
                ..v()
            },
        ),
        (
            "motor time constant /2",
            Vehicle {
                motor_time_constant: 0.01,
                ..v()
            },
        ),
    ]
}

fn check_mismatch(what: &str, f: &Flight) {
    eprintln!("{what}: {f}");
    assert!(
        f.t95.is_some_and(|t| t <= 10.0),
        "{what}: did not climb: {f}"
    );
    assert!(f.rms_vertical <= 0.15, "{what}: {f}");
    assert!(
        f.mean_vertical.abs() <= 0.05,
        "{what}: a steady offset: {f}"
    );
    assert!(f.touchdown_speed.is_some_and(|v| v <= 1.0), "{what}: {f}");
    assert!(f.disarmed, "{what}: {f} {:?}", f.texts);
    assert!(f.hover_error.abs() < 0.03, "{what}: {f}");
}

fn mismatch_flights(controller: f32) {
    for (what, model) in mismatched() {
        let f = fly(Vehicle::draganflyer(), model, controller, 12);
        check_mismatch(&format!("{} with the model's {what}", name(controller)), &f);
    }
    // the case: the DraganFlyer's numbers flying the 1 kg quad_x (the right layout)
    let model = Vehicle {
        frame: FrameGeometry::X,
        ..Vehicle::draganflyer()
    };
    let f = fly(quad_x_1kg(), model, controller, 13);
    let what = format!(
        "{} with the DraganFlyer's numbers on the 1 kg quad_x",
        name(controller)
    );
    check_mismatch(&what, &f);
    // an earlier set of LQ weights oscillated here (0.466 m, 17 touchdowns); both now read 0.17 m
    assert!(f.rms_horizontal <= 0.25 && f.touchdowns <= 2, "{what}: {f}");
}

#[test]
fn pid_holds_without_offset_and_lands_with_the_model_off() {
    mismatch_flights(PID);
}

#[test]
fn without_the_estimator_the_bounded_vertical_integrators_still_remove_the_offset() {
    // the case, MPC_USE_HTE = 0: the feed-forward is 35 % wrong, the integrators (never
    // frozen for good) take it up
    for controller in [PID, LQR] {
        let mut p = params(controller);
        p.set("MPC_USE_HTE", 0.0).unwrap();
        let model = Vehicle {
            thrust_coefficient: 3.13e-5 * 1.35,
            ..Vehicle::draganflyer()
        };
        let f = fly_with(Vehicle::draganflyer(), model, p, 14);
        let what = format!(
            "{} without the hover-thrust estimator, thrust coefficient +35 %",
            name(controller)
        );
        eprintln!("{what}: {f}");
        assert!(f.rms_vertical <= 0.15, "{what}: {f}");
        // the integrators converge more slowly than the estimator (the LQ-servo's integral
        // weight is the thesis's small one: tens of seconds), but they do converge
        assert!(f.mean_vertical_late.abs() <= 0.08, "{what}: {f}");
        assert!(
            f.mean_vertical_late.abs() < f.mean_vertical.abs(),
            "{what}: {f}"
        );
        assert!(f.disarmed, "{what}: {f} {:?}", f.texts);
    }
}

#[test]
fn lqr_holds_without_offset_and_lands_with_the_model_off() {
    mismatch_flights(LQR);
}

/// Flies until the motors stop or `seconds` pass; returns the time from the first moment roll
/// or pitch exceeded 60° to the motors' stop, and the texts.
fn until_motors_off(
    sim: &mut Simulator,
    ap: &mut Autopilot,
    seconds: f64,
    takeoff: bool,
) -> (Option<f64>, Vec<String>) {
    let home = SensorConfig::default().home;
    let mut exceeded: Option<f64> = None;
    let mut beyond = 0.0;
    let mut requested = !takeoff;
    let mut was_armed = false;
    let mut max_tilt = f64::NAN;
    let end = sim.time() + seconds;
    while sim.time() < end {
        let out = firmware_sim::direct::fly_one_period(sim, ap, &home);
        if !requested && ap.status().ready() && sim.time() > 2.0 {
            ap.request(Request::Arm { force: false });
            ap.request(Request::Takeoff { altitude: None });
            requested = true;
        }
        let (r, p, _) = sim.truth().attitude.euler_angles();
        let tilt = (r.cos() * p.cos()).clamp(-1.0, 1.0).acos();
        if was_armed && max_tilt.is_nan() || tilt > max_tilt {
            max_tilt = tilt;
        }
        if r.abs() > 60f64.to_radians() || p.abs() > 60f64.to_radians() {
            beyond += DT;
            if exceeded.is_none() {
                exceeded = Some(sim.time());
            }
        }
        was_armed |= out.armed;
        if was_armed && !out.armed && out.controls.iter().all(|c| *c == 0.0) {
            let t = sim.time();
            // the plant's rotors spin down from here: no thrust is commanded any more (0: they
            // stopped before the limit was reached)
            eprintln!("  largest tilt until then {:.0} deg", max_tilt.to_degrees());
            return (
                Some(exceeded.map_or(0.0, |e| t - e)),
                std::mem::take(&mut ap.commander.messages),
            );
        }
    }
    eprintln!("  {beyond:.3} s beyond 60 deg in all");
    (None, std::mem::take(&mut ap.commander.messages))
}

#[test]
fn a_takeoff_in_wind_and_turbulence_passes_the_esc_check() {
    for controller in [PID, LQR] {
        for (vehicle, v) in [
            ("DraganFlyer", Vehicle::draganflyer()),
            ("1 kg quad_x", quad_x_1kg()),
        ] {
            let mut sim = Simulator::new(SimConfig {
                vehicle: v.clone(),
                seed: 31,
                scenario: Scenario::parse(
                    "wind = [4.0, 2.0, 0.0]\nturbulence = 1.5\nturbulence_time_constant = 0.5\n",
                    "gusty.toml",
                )
                .unwrap(),
                ..SimConfig::default()
            })
            .unwrap();
            let mut ap = Autopilot::new(v, params(controller), DT).unwrap();
            let home = SensorConfig::default().home;
            ap.set_truth_origin(home);
            let mut t_ack = None;
            let mut highest: f64 = 0.0;
            while sim.time() < 60.0 {
                let out = firmware_sim::direct::fly_one_period(&mut sim, &mut ap, &home);
                match t_ack {
                    None if ap.status().ready() && sim.time() > 2.0 => {
                        ap.request(Request::Arm { force: false });
                        ap.request(Request::Takeoff { altitude: None });
                        t_ack = Some(sim.time());
                    }
                    Some(ta) => {
                        highest = highest.max(-sim.truth().position.z);
                        assert!(
                            out.armed,
                            "{} on the {vehicle}: {:?}",
                            name(controller),
                            ap.commander.messages
                        );
                        if sim.time() - ta > 12.0 {
                            break;
                        }
                    }
                    None => {}
                }
            }
            eprintln!(
                "{} on the {vehicle} in wind and turbulence: climbed to {highest:.1} m, still armed",
                name(controller)
            );
            assert!(highest > 9.0);
        }
    }
}

#[test]
fn a_wrong_layout_stops_the_motors_at_takeoff() {
    for controller in [PID, LQR] {
        // a "+" mixer on the x plant
        let model = Vehicle {
            frame: FrameGeometry::Plus,
            ..quad_x_1kg()
        };
        let mut sim = Simulator::new(SimConfig {
            vehicle: quad_x_1kg(),
            seed: 21,
            ..SimConfig::default()
        })
        .unwrap();
        let mut ap = Autopilot::new(model, params(controller), DT).unwrap();
        ap.set_truth_origin(SensorConfig::default().home);
        let (after, texts) = until_motors_off(&mut sim, &mut ap, 60.0, true);
        eprintln!(
            "{} with a + mixer on the x plant: motors off {:.2} s after 60 deg (0: before); {:?}",
            name(controller),
            after.unwrap_or(f64::NAN),
            texts.last()
        );
        let after = after.expect("the motors kept running");
        assert!(after <= 1.0, "{after} s");
        assert!(
            texts
                .iter()
                .any(|t| t.starts_with("ESC check failed") || t.starts_with("Flight termination")),
            "{texts:?}"
        );
        assert!(!ap.commander.armed);
    }
}

#[test]
fn a_motor_failure_or_a_vehicle_on_its_back_stops_the_motors() {
    for controller in [PID, LQR] {
        // motor 1 fails in hover at 8 m: the vehicle flips
        let scenario = "[initial]\nposition = [0.0, 0.0, -8.0]\n[[event]]\ntime = 3.0\nkind = \"motor_failure\"\nmotor = 1\n";
        let mut sim = Simulator::new(SimConfig {
            seed: 22,
            sensors: SensorConfig::default().noiseless(),
            scenario: Scenario::parse(scenario, "failure.toml").unwrap(),
            ..SimConfig::default()
        })
        .unwrap();
        let mut p = params(controller);
        p.set("KES_EST_SRC", 1.0).unwrap();
        let mut ap = Autopilot::new(Vehicle::draganflyer(), p.clone(), DT).unwrap();
        ap.set_truth_origin(SensorConfig::default().home);
        ap.commander
            .take_over_in_air(Vector3::new(0.0, 0.0, -8.0), 0.0);
        let (after, texts) = until_motors_off(&mut sim, &mut ap, 10.0, false);
        eprintln!(
            "{} with motor 1 failed at 8 m: motors off {:.2} s after 60 deg; {:?}",
            name(controller),
            after.unwrap_or(f64::NAN),
            texts.last()
        );
        let after = after.expect("the motors kept running");
        assert!(after <= 1.0 && after > 0.0, "{after} s");
        assert!(
            texts.iter().any(|t| t.starts_with("Flight termination")),
            "{texts:?}"
        );

        // on its back in the air
        let scenario = "[initial]\nposition = [0.0, 0.0, -8.0]\nattitude = [3.0, 0.0, 0.0]\n";
        let mut sim = Simulator::new(SimConfig {
            seed: 23,
            sensors: SensorConfig::default().noiseless(),
            scenario: Scenario::parse(scenario, "back.toml").unwrap(),
            ..SimConfig::default()
        })
        .unwrap();
        let mut ap = Autopilot::new(Vehicle::draganflyer(), p, DT).unwrap();
        ap.set_truth_origin(SensorConfig::default().home);
        ap.commander
            .take_over_in_air(Vector3::new(0.0, 0.0, -8.0), 0.0);
        let (after, texts) = until_motors_off(&mut sim, &mut ap, 5.0, false);
        eprintln!(
            "{} on its back: motors off {:.2} s after 60 deg; {:?}",
            name(controller),
            after.unwrap_or(f64::NAN),
            texts.last()
        );
        assert!(after.expect("the motors kept running") <= 1.0);
    }
}
