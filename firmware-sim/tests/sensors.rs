//! The sensors against the true state: at rest, in free fall, rotated, climbing.

mod common;
use common::*;
use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::model::Vehicle;
use nalgebra::Vector3;

fn noisy(scenario: &str, seed: u64) -> Simulator {
    Simulator::new(SimConfig {
        seed,
        scenario: Scenario::parse(scenario, "test.toml").unwrap(),
        vehicle: Vehicle::draganflyer().without_aerodynamics(),
        ..SimConfig::default()
    })
    .unwrap()
}

fn mean_and_sigma(samples: &[Vector3<f64>]) -> (Vector3<f64>, Vector3<f64>) {
    let n = samples.len() as f64;
    let mean: Vector3<f64> = samples.iter().sum::<Vector3<f64>>() / n;
    let var = samples
        .iter()
        .map(|s| (s - mean).component_mul(&(s - mean)))
        .sum::<Vector3<f64>>()
        / n;
    (mean, var.map(f64::sqrt))
}

#[test]
fn at_rest_on_the_ground_the_accelerometer_reads_minus_g() {
    let mut sim = noisy("", 11);
    assert!(sim.plant.landed);
    let mut accel = Vec::new();
    let mut gyro = Vec::new();
    for _ in 0..2500 {
        sim.advance();
        let s = sim.sample();
        accel.push(s.imu.accel);
        gyro.push(s.imu.gyro);
    }
    let (bias_a, bias_g) = sim.sensors.biases();
    let (mean, sigma) = mean_and_sigma(&accel);
    let expected = Vector3::new(0.0, 0.0, -9.81) + bias_a;
    // mean within 4σ/√N of truth + the run's bias; σ as configured
    assert!(
        (mean - expected).amax() < 4.0 * 0.05 / 50.0,
        "mean {mean}, expected {expected}"
    );
    assert!(
        (sigma - Vector3::repeat(0.05)).amax() < 0.004,
        "sigma {sigma}"
    );
    assert!((mean - Vector3::new(0.0, 0.0, -9.81)).amax() < 0.1);
    let (gmean, gsigma) = mean_and_sigma(&gyro);
    assert!((gmean - bias_g).amax() < 4.0 * 0.005 / 50.0);
    assert!((gsigma - Vector3::repeat(0.005)).amax() < 0.0004);
}

#[test]
fn in_free_fall_the_accelerometer_reads_about_zero() {
    let mut sim = noisy(
        "[initial]\nposition = [0.0, 0.0, -500.0]\nrotors = \"off\"\n",
        12,
    );
    let mut accel = Vec::new();
    for _ in 0..500 {
        sim.set_motors(&[0.0; 4], false);
        sim.advance();
        accel.push(sim.sample().imu.accel);
    }
    let (mean, _) = mean_and_sigma(&accel);
    assert!(mean.amax() < 0.1, "free-fall specific force {mean}");
    // and the vehicle really fell
    assert!(sim.truth().velocity.z > 15.0);
}

#[test]
fn the_magnetometer_measures_the_configured_field_in_any_attitude() {
    let mut sim = Simulator::new(SimConfig {
        sensors: SensorConfig::default().noiseless(),
        scenario: Scenario::parse("[initial]\nposition = [0.0, 0.0, -50.0]\nattitude = [0.3, -0.5, 2.0]\nbody_rates = [0.5, 0.2, 1.0]\n", "t").unwrap(),
        ..SimConfig::default()
    })
    .unwrap();
    let field = Vector3::from(SensorConfig::default().earth_field);
    let mut seen = 0;
    for _ in 0..250 {
        sim.advance();
        let s = sim.sample();
        if let Some(m) = s.imu.mag {
            seen += 1;
            assert!((m.norm() - field.norm()).abs() < 1e-9);
            // rotating it back into the world gives the field itself
            assert!((sim.truth().attitude * m - field).norm() < 1e-9);
        }
    }
    // 50 Hz over 1 s: the first (late) call plus the grid from 0.02 to 1.0
    assert_eq!(seen, 51);
}

#[test]
fn the_barometer_tracks_the_true_altitude() {
    let mut sim = noisy(EIGHT_METRES_UP, 13);
    let wh = sim.plant.vehicle.hover_rotor_speed();
    let home = SensorConfig::default().home.altitude;
    let mut errors = Vec::new();
    sim.plant.state.rotor_speed = nalgebra::Vector4::repeat(1.05 * wh);
    for _ in 0..750 {
        sim.set_motors(&[1.05 * wh / sim.plant.vehicle.max_rotor_speed; 4], true);
        sim.advance();
        let s = sim.sample();
        if let Some(b) = s.imu.baro {
            let truth = home - sim.truth().position.z;
            errors.push(b.pressure_altitude - truth);
            // hPa and altitude agree through the ISA
            let p = kestrel::model::atmosphere::pressure(b.pressure_altitude) / 100.0;
            assert!((p - b.pressure).abs() < 1e-9);
        }
    }
    let climbed = -8.0 - sim.truth().position.z;
    assert!(climbed > 2.0, "climbed {climbed} m");
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    assert!((rms - 0.1).abs() < 0.03, "baro rms error {rms} m");
}

#[test]
fn gps_reports_the_position_around_home_with_its_noise() {
    // the white model: the correlated one (the default) is measured in gps_error.rs
    let mut sim = Simulator::new(SimConfig {
        seed: 14,
        scenario: Scenario::parse("[initial]\nposition = [30.0, -40.0, -20.0]\n", "t").unwrap(),
        vehicle: Vehicle::draganflyer().without_aerodynamics(),
        sensors: SensorConfig::default().white_gps(),
        ..SimConfig::default()
    })
    .unwrap();
    let home = SensorConfig::default().home;
    let mut errors = Vec::new();
    for _ in 0..2500 {
        let wh = sim.plant.vehicle.hover_rotor_speed() / sim.plant.vehicle.max_rotor_speed;
        sim.set_motors(&[wh; 4], true);
        sim.advance();
        if let Some(g) = sim.sample().gps {
            errors.push(home.ned_to(&g.position) - sim.truth().position);
        }
    }
    assert_eq!(errors.len(), 101);
    let (mean, sigma) = mean_and_sigma(&errors);
    assert!(mean.amax() < 0.2, "{mean}");
    assert!(
        (sigma.x - 0.3).abs() < 0.1 && (sigma.z - 0.5).abs() < 0.15,
        "{sigma}"
    );
}
