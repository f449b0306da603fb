//! The example vehicles of `vehicles/` flown by the PID cascade on the plant, in-process: the
//! plant and the autopilot read the same TOML, so the mixer's motor order is the plant's. A
//! short takeoff and hover shows they agree (no flip, heading held); the same flight with the
//! autopilot on another numbering than the plant's does flip, so the check can fail.

mod common;
use common::*;
use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::autopilot::Autopilot;
use kestrel::commander::{Outcome, Request};
use kestrel::model::{FrameGeometry, Vehicle};
use kestrel::params::Params;
use std::path::Path;

fn example(file: &str) -> Vehicle {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../vehicles")
        .join(file);
    Vehicle::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// Turbulence from the start and a kick on every axis once in the air, so that every torque
/// the mixer makes is used.
const DISTURBED: &str = r#"
turbulence = 0.5
[[event]]
time = 5.0
kind = "rate_kick"
body_rates = [0.4, -0.4, 0.4]
"#;

/// What a flight showed.
#[derive(Debug)]
struct Flight {
    /// Largest roll or pitch, rad.
    max_tilt: f64,
    /// Largest heading change from the start, rad, and at the end.
    max_yaw_change: f64,
    final_yaw_change: f64,
    /// Over the last 3 s: mean and largest deviation of the height above the target, m.
    mean_height_error: f64,
    max_height_error: f64,
    /// Horizontal distance from the start at the end, m.
    drift: f64,
    /// Why the failure detector stopped the motors, if it did.
    terminated: Option<String>,
}

/// Takes off from the ground to `MIS_TAKEOFF_ALT` with the PID cascade on `autopilot_vehicle`
/// and flies `seconds` in all on a plant built from `plant_vehicle`.
fn takeoff_and_hover(plant_vehicle: Vehicle, autopilot_vehicle: Vehicle, seconds: f64) -> Flight {
    const ALTITUDE: f64 = 3.0;
    let mut sim = Simulator::new(SimConfig {
        vehicle: plant_vehicle,
        scenario: Scenario::parse(DISTURBED, "disturbed").unwrap(),
        ..SimConfig::default()
    })
    .unwrap();
    let mut params = Params::default();
    params.set("KES_EST_SRC", 1.0).unwrap();
    params.set("KES_CTRL", 0.0).unwrap();
    params.set("MIS_TAKEOFF_ALT", ALTITUDE as f32).unwrap();
    let mut ap = Autopilot::new(autopilot_vehicle, params, 0.004).unwrap();
    ap.set_truth_origin(SensorConfig::default().home);
    for _ in 0..250 {
        autopilot_step(&mut sim, &mut ap);
    }
    assert_eq!(
        ap.request(Request::Takeoff { altitude: None }),
        Outcome::Accepted
    );
    assert_eq!(ap.request(Request::Arm { force: false }), Outcome::Accepted);
    let start = sim.truth();
    let (_, _, yaw0) = start.attitude.euler_angles();
    let mut flight = Flight {
        max_tilt: 0.0,
        max_yaw_change: 0.0,
        final_yaw_change: 0.0,
        mean_height_error: 0.0,
        max_height_error: 0.0,
        drift: 0.0,
        terminated: None,
    };
    let steps = (seconds / 0.004) as usize;
    let last = steps - (3.0 / 0.004) as usize;
    for k in 0..steps {
        autopilot_step(&mut sim, &mut ap);
        let t = sim.truth();
        let (roll, pitch, yaw) = t.attitude.euler_angles();
        flight.max_tilt = flight.max_tilt.max(roll.abs()).max(pitch.abs());
        let dyaw = (yaw - yaw0 + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        flight.max_yaw_change = flight.max_yaw_change.max(dyaw.abs());
        flight.final_yaw_change = dyaw;
        if k >= last {
            let e = -t.position.z - ALTITUDE;
            flight.mean_height_error += e / (steps - last) as f64;
            flight.max_height_error = flight.max_height_error.max(e.abs());
        }
        flight.drift = (t.position.xy() - start.position.xy()).norm();
    }
    flight.terminated = ap.commander.termination.as_ref().map(|f| format!("{f:?}"));
    flight
}

fn assert_hovers(file: &str) {
    let v = example(file);
    let f = takeoff_and_hover(v.clone(), v, 12.0);
    eprintln!("{file}: {f:?}");
    assert!(f.max_tilt < 0.15, "{file}: tilted {} rad", f.max_tilt);
    assert!(
        f.max_yaw_change < 0.1,
        "{file}: heading moved {} rad",
        f.max_yaw_change
    );
    assert!(
        f.final_yaw_change.abs() < 0.02,
        "{file}: heading not held: {f:?}"
    );
    assert!(f.max_height_error < 0.3, "{file}: {f:?}");
    assert!(f.mean_height_error.abs() < 0.1, "{file}: {f:?}");
    assert!(f.drift < 0.3, "{file}: drifted {} m", f.drift);
}

#[test]
fn quad_x_1kg_takes_off_and_hovers() {
    assert_hovers("quad_x_1kg.toml");
}

#[test]
fn quad_fl_cw_takes_off_and_hovers() {
    assert_hovers("quad_fl_cw.toml");
}

#[test]
fn an_autopilot_on_another_numbering_than_the_plants_is_stopped_at_takeoff() {
    // issue 8's case: the "+" preset flying the 1 kg quad_x; and the FL-CW and x numberings
    // swapped between the plant and the autopilot. (A "+" autopilot on the FL-CW plant is not
    // here: it is the same spin pattern turned by 45°, which flies, badly.)
    let fl = example("quad_fl_cw.toml");
    let x = example("quad_x_1kg.toml");
    let x_as_plus = Vehicle {
        frame: FrameGeometry::Plus,
        ..x.clone()
    };
    let x_as_fl = Vehicle {
        rotor: fl.rotor.clone(),
        ..x.clone()
    };
    let fl_as_x = Vehicle {
        rotor: Vec::new(),
        frame: FrameGeometry::X,
        arm_length: 0.225,
        ..fl.clone()
    };
    for (name, plant, autopilot) in [
        ("quad_x plant, + autopilot", x.clone(), x_as_plus),
        ("quad_x plant, FL-CW autopilot", x, x_as_fl),
        ("FL-CW plant, quad_x autopilot", fl, fl_as_x),
    ] {
        let f = takeoff_and_hover(plant, autopilot, 6.0);
        eprintln!("{name}: {f:?}");
        // the takeoff's ESC check (or the attitude limit) stops the motors before it flips
        assert!(
            f.terminated.is_some() && f.max_tilt < 1.0,
            "a wrong numbering went unnoticed: {name}: {f:?}"
        );
    }
}
