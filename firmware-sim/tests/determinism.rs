//! The same seed and the same inputs give byte-identical truth logs; another seed does not.

use firmware_sim::scenario::Scenario;
use firmware_sim::sim::{SimConfig, Simulator};
use firmware_sim::truth::TruthLog;

const GUSTY: &str = r#"
turbulence = 0.5
[initial]
position = [0.0, 0.0, -10.0]
attitude = [0.05, -0.02, 0.3]
[[event]]
time = 1.0
kind = "gust"
wind = [3.0, 1.0, 0.0]
duration = 1.5
[[event]]
time = 2.0
kind = "motor_efficiency"
motor = 3
efficiency = 0.9
"#;

/// Runs 4 s with an open-loop actuator script, or with a crude feedback loop on the noisy
/// gyro and accelerometer (so sensor noise reaches the truth).
fn run(seed: u64, scenario: &str, feedback: bool) -> Vec<u8> {
    let mut sim = Simulator::new(SimConfig {
        seed,
        scenario: Scenario::parse(scenario, "t").unwrap(),
        ..SimConfig::default()
    })
    .unwrap();
    let hover = sim.plant.vehicle.hover_rotor_speed() / sim.plant.vehicle.max_rotor_speed;
    let mut log = TruthLog::new(Vec::new()).unwrap();
    let mut gyro = nalgebra::Vector3::zeros();
    for k in 0..1000 {
        let t = k as f64 * 0.004;
        let wobble = 0.01 * (3.0 * t).sin();
        let mut c = [
            hover + wobble,
            hover - wobble,
            hover + wobble,
            hover - wobble,
        ];
        if feedback {
            // damp roll and pitch rates from the measured gyro
            let (p, q) = (gyro.x * 0.02, gyro.y * 0.02);
            c = [hover - q, hover + p, hover + q, hover - p];
        }
        sim.set_motors(&c, true);
        sim.advance();
        gyro = sim.sample().imu.gyro;
        log.record(&sim.truth()).unwrap();
    }
    log.into_inner()
}

#[test]
fn same_seed_same_inputs_identical_logs() {
    let a = run(7, GUSTY, false);
    assert_eq!(a, run(7, GUSTY, false));
    assert!(a.len() > 100_000);
    let b = run(7, "[initial]\nposition = [0.0, 0.0, -10.0]\n", true);
    assert_eq!(b, run(7, "[initial]\nposition = [0.0, 0.0, -10.0]\n", true));
}

#[test]
fn another_seed_gives_another_log() {
    // through the turbulence
    assert_ne!(run(7, GUSTY, false), run(8, GUSTY, false));
    // through the sensor noise, in closed loop
    let calm = "[initial]\nposition = [0.0, 0.0, -10.0]\n";
    assert_ne!(run(7, calm, true), run(8, calm, true));
}
