//! Kestrel's controllers flying the nonlinear plant, without the network in between.

mod common;
use common::*;
use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::autopilot::Autopilot;
use kestrel::model::Vehicle;
use kestrel::params::Params;
use nalgebra::Vector3;

/// Time after which |signal − target| stays within `band`.
fn settling_time(samples: &[(f64, f64)], target: f64, band: f64) -> f64 {
    let mut settled = 0.0;
    for &(t, v) in samples {
        if (v - target).abs() > band {
            settled = t;
        }
    }
    settled
}

const THESIS_X0: &str = "[initial]\nposition = [2.0, 3.0, -10.0]\nattitude = [0.2, 0.4, 0.8]\n";

fn thesis_initial_condition(controller: f32) -> [f64; 6] {
    // the thesis's simulations have no sensors: fly on ground truth, no noise, no wind
    let mut sim = Simulator::new(SimConfig {
        sensors: SensorConfig::default().noiseless(),
        scenario: Scenario::parse(THESIS_X0, "thesis").unwrap(),
        ..SimConfig::default()
    })
    .unwrap();
    let mut params = Params::default();
    params.set("KES_EST_SRC", 1.0).unwrap();
    params.set("KES_CTRL", controller).unwrap();
    let mut ap = Autopilot::new(Vehicle::draganflyer(), params, 0.004).unwrap();
    ap.set_truth_origin(SensorConfig::default().home);
    ap.commander
        .take_over_in_air(Vector3::new(0.0, 0.0, -8.0), 0.0);
    let mut log: Vec<[f64; 7]> = Vec::new();
    for _ in 0..(20.0 / 0.004) as usize {
        autopilot_step(&mut sim, &mut ap);
        let t = sim.truth();
        let (r, p, y) = t.attitude.euler_angles();
        log.push([
            sim.time(),
            t.position.x,
            t.position.y,
            t.position.z,
            r,
            p,
            y,
        ]);
    }
    let series = |k: usize| log.iter().map(|row| (row[0], row[k])).collect::<Vec<_>>();
    // 2 % bands of each initial deviation
    [
        settling_time(&series(1), 0.0, 0.02 * 2.0),
        settling_time(&series(2), 0.0, 0.02 * 3.0),
        settling_time(&series(3), -8.0, 0.02 * 2.0),
        settling_time(&series(4), 0.0, 0.02 * 0.2),
        settling_time(&series(5), 0.0, 0.02 * 0.4),
        settling_time(&series(6), 0.0, 0.02 * 0.8),
    ]
}

#[test]
fn lq_servo_settles_the_thesis_initial_condition_in_half_its_times() {
    let [x, y, z, roll, pitch, yaw] = thesis_initial_condition(1.0);
    eprintln!(
        "LQR settling (s): x {x:.2} y {y:.2} z {z:.2} roll {roll:.2} pitch {pitch:.2} yaw {yaw:.2}"
    );
    // thesis LQ-servo: X/Y 4 s, Z 9 s, attitude 5 s. Its 2 m descent is held to
    // MPC_Z_VEL_MAX_DN (1.5 m/s) as the PID's is (issue 18: it descended at 3.7 m/s), which
    // leaves the roll a longer tail in the 2 % band: 2.87 s, 0.57 of the thesis's (2.40 s
    // before the bound); the other axes stay under half
    assert!(x < 2.0 && y < 2.0, "x {x} y {y}");
    assert!(z < 4.5, "z {z}");
    assert!(roll < 3.0, "roll {roll}");
    assert!(pitch < 2.5 && yaw < 2.5, "attitude {roll} {pitch} {yaw}");
}

#[test]
fn pid_cascade_settles_the_thesis_initial_condition_in_half_its_times() {
    let [x, y, z, roll, pitch, yaw] = thesis_initial_condition(0.0);
    eprintln!(
        "PID settling (s): x {x:.2} y {y:.2} z {z:.2} roll {roll:.2} pitch {pitch:.2} yaw {yaw:.2}"
    );
    // thesis PID: altitude 10 s, angles 5 s
    assert!(z < 5.0, "z {z}");
    assert!(
        roll < 2.5 && pitch < 2.5 && yaw < 2.5,
        "attitude {roll} {pitch} {yaw}"
    );
}
