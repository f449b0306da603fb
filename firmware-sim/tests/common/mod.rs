// Shared set-up for the plant's integration tests.
#![allow(dead_code)]

use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::model::Vehicle;

/// The seeds' ideal vehicle (no aerodynamics), noiseless sensors, starting from `scenario`.
pub fn ideal(scenario: &str) -> Simulator {
    Simulator::new(SimConfig {
        vehicle: Vehicle::draganflyer().without_aerodynamics(),
        sensors: SensorConfig::default().noiseless(),
        scenario: Scenario::parse(scenario, "test.toml").unwrap(),
        ..SimConfig::default()
    })
    .unwrap()
}

/// Runs `seconds` of simulated time with fixed rotor speeds (rad/s), rotors starting there.
pub fn run_open_loop(sim: &mut Simulator, rotor_speed: [f64; 4], seconds: f64) {
    let max = sim.plant.vehicle.max_rotor_speed;
    sim.plant.state.rotor_speed = rotor_speed.into();
    let controls = rotor_speed.map(|w| w / max);
    let steps = (seconds * 1e6 / sim.period_us() as f64).round() as usize;
    for _ in 0..steps {
        sim.set_motors(&controls, true);
        sim.advance();
    }
}

pub const EIGHT_METRES_UP: &str = "[initial]\nposition = [0.0, 0.0, -8.0]\n";
