//! The thesis's initial-condition study (§4.1, §4.2.2) on the nonlinear plant with ground truth:
//! prints the 2 % settling time of each state for a controller and parameter overrides.
//!
//! cargo run --release -p firmware-sim --example initial_condition -- KES_CTRL=1 KES_LQR_Q_POS=60
//!
//! Environment: INITIAL (a scenario's text, instead of the thesis's x0), PLANT and MODEL (vehicle
//! TOML files for the plant and for the autopilot's model; the DraganFlyer by default).

use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::autopilot::Autopilot;
use kestrel::model::Vehicle;
use kestrel::params::Params;
use nalgebra::Vector3;

fn main() {
    let mut params = Params::default();
    params.set("KES_EST_SRC", 1.0).unwrap();
    for arg in std::env::args().skip(1) {
        let (name, value) = arg.split_once('=').expect("NAME=VALUE");
        if let Err(e) = params.set(name, value.parse().expect("a number")) {
            eprintln!("{e}");
            std::process::exit(2);
        }
    }
    let vehicle = |var: &str| {
        std::env::var(var).map_or_else(
            |_| Vehicle::draganflyer(),
            |path| Vehicle::load(std::path::Path::new(&path)).unwrap_or_else(|e| panic!("{e}")),
        )
    };
    let mut sim = Simulator::new(SimConfig {
        vehicle: vehicle("PLANT"),
        sensors: SensorConfig::default().noiseless(),
        scenario: Scenario::parse(
            &std::env::var("INITIAL").unwrap_or(
                "[initial]\nposition = [2.0, 3.0, -10.0]\nattitude = [0.2, 0.4, 0.8]\n".into(),
            ),
            "thesis",
        )
        .unwrap(),
        ..SimConfig::default()
    })
    .unwrap();
    let home = SensorConfig::default().home;
    let mut ap = Autopilot::new(vehicle("MODEL"), params, 0.004).unwrap();
    ap.set_truth_origin(home);
    ap.commander
        .take_over_in_air(Vector3::new(0.0, 0.0, -8.0), 0.0);
    let bands = [0.04, 0.06, 0.04, 0.004, 0.008, 0.016];
    let targets = [0.0, 0.0, -8.0, 0.0, 0.0, 0.0];
    let mut settled = [0.0f64; 6];
    let mut peak_tilt: f64 = 0.0;
    for _ in 0..5000 {
        firmware_sim::direct::fly_one_period(&mut sim, &mut ap, &home);
        let t = sim.truth();
        let (r, p, y) = t.attitude.euler_angles();
        if std::env::var("TRACE").is_ok() && sim.time_us().is_multiple_of(40_000) {
            eprintln!("t {:.2} pos {:.3} {:.3} {:.3} vel {:.2} {:.2} att {:.4} {:.4} {:.4} demand {:.2} {:.3} {:.3} {:.3} hover {:.4}", sim.time(), t.position.x, t.position.y, t.position.z, t.velocity.x, t.velocity.y, r, p, y, ap.last_demand.thrust, ap.last_demand.torque.x, ap.last_demand.torque.y, ap.last_demand.torque.z, ap.hover.hover_thrust());
        }
        peak_tilt = peak_tilt.max((r.cos() * p.cos()).acos());
        let v = [t.position.x, t.position.y, t.position.z, r, p, y];
        for k in 0..6 {
            if (v[k] - targets[k]).abs() > bands[k] {
                settled[k] = sim.time();
            }
        }
    }
    println!(
        "{}: settling x {:.2} y {:.2} z {:.2} roll {:.2} pitch {:.2} yaw {:.2} s; peak tilt {:.0} deg",
        ap.controller_name(),
        settled[0], settled[1], settled[2], settled[3], settled[4], settled[5], peak_tilt.to_degrees()
    );
}
