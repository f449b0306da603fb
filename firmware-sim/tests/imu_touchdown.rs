//! The IMU as real IMUs measure: the period's mean specific force (Δv / Δt from the integrator)
//! and mean rate (Δθ / Δt); a touchdown that the averaged accelerometer sees; rest and hover
//! readings as before.

use firmware_sim::scenario::Scenario;
use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::model::Vehicle;
use nalgebra::Vector3;

const G: f64 = 9.81;

fn ideal(scenario: &str) -> Simulator {
    Simulator::new(SimConfig {
        vehicle: Vehicle::draganflyer().without_aerodynamics(),
        sensors: SensorConfig::default().noiseless(),
        scenario: Scenario::parse(scenario, "t").unwrap(),
        ..SimConfig::default()
    })
    .unwrap()
}

fn hover(sim: &Simulator) -> f64 {
    sim.plant.vehicle.hover_rotor_speed() / sim.plant.vehicle.max_rotor_speed
}

/// One sample: simulated time, accelerometer, landed.
type Row = (f64, Vector3<f64>, bool);

/// Descends at `speed` with the rotors at hover (thrust = weight, no drag: the speed holds)
/// from 0.3 m onto the ground; returns (time, accel, landed) per sample and the contact time.
fn touchdown(speed: f64) -> (Simulator, Vec<Row>, f64) {
    let mut sim = ideal(&format!(
        "[initial]\nposition = [0.0, 0.0, -0.3]\nvelocity = [0.0, 0.0, {speed}]\nrotors = \"hover\"\n"
    ));
    let h = hover(&sim);
    let mut rows = Vec::new();
    let mut contact = None;
    for _ in 0..500 {
        sim.set_motors(&[h; 4], true);
        sim.advance();
        if contact.is_none() && sim.plant.last_touchdown_speed.is_some() {
            contact = Some(sim.time());
        }
        rows.push((sim.time(), sim.sample().imu.accel, sim.plant.landed));
    }
    (sim, rows, contact.expect("a touchdown"))
}

#[test]
fn a_touchdown_at_0_7_m_per_s_shows_in_the_averaged_accelerometer() {
    let (sim, rows, contact) = touchdown(0.7);
    let v = sim.plant.last_touchdown_speed.unwrap();
    assert!((v - 0.7).abs() < 1e-3, "touchdown speed {v}");
    let near: Vec<_> = rows
        .iter()
        .filter(|r| (r.0 - contact).abs() <= 0.3)
        .collect();
    let peak = near.iter().map(|r| r.1.norm()).fold(0.0, f64::max);
    let above: Vec<_> = near.iter().filter(|r| r.1.norm() > 1.3 * G).collect();
    eprintln!(
        "touchdown at 0.7 m/s: averaged accel peak {:.2} g; {} samples above 1.3 g over {:.0} ms",
        peak / G,
        above.len(),
        (above.last().unwrap().0 - above[0].0) * 1e3 + 4.0
    );
    assert!(peak > 1.3 * G, "peak {peak} m/s²");
    // several samples: the legs take tens of milliseconds, not one step
    assert!(above.len() >= 3, "{} samples above 1.3 g", above.len());
    // descending at constant speed before, resting after: exactly 1 g as before
    for r in rows.iter().filter(|r| r.0 < contact - 0.004) {
        assert!((r.1 - Vector3::new(0.0, 0.0, -G)).norm() < 1e-9, "{r:?}");
    }
    let rest: Vec<_> = rows.iter().filter(|r| r.0 > contact + 0.1).collect();
    for r in &rest {
        assert!(r.2, "resting, not bouncing: {r:?}");
        assert!((r.1 - Vector3::new(0.0, 0.0, -G)).norm() < 1e-12, "{r:?}");
    }
    // it rests on the ground: not below it, not moving, and no hard landing
    let t = sim.truth();
    assert_eq!(t.position.z, 0.0);
    assert_eq!(t.velocity, Vector3::zeros());
    assert_eq!(sim.plant.hard_landings, 0);
    // from the first contact to rest: the landed flag never drops once set
    let first_landed = rows.iter().position(|r| r.2).unwrap();
    assert!(rows[first_landed..].iter().all(|r| r.2));
    assert!(
        rows[first_landed].0 - contact < 0.1,
        "came to rest within 0.1 s"
    );
}

#[test]
fn a_fast_touchdown_is_a_hard_landing_and_still_rests() {
    let (sim, rows, _) = touchdown(3.0);
    assert_eq!(sim.plant.hard_landings, 1);
    let v = sim.plant.last_touchdown_speed.unwrap();
    assert!((v - 3.0).abs() < 1e-3, "{v}");
    let peak = rows.iter().map(|r| r.1.norm()).fold(0.0, f64::max);
    assert!(peak > 4.0 * G, "{} g", peak / G);
    assert_eq!(sim.truth().position.z, 0.0);
    assert!(rows.last().unwrap().2);
}

#[test]
fn the_accelerometer_is_the_mean_specific_force_over_the_period() {
    // tilted, climbing, without rotation: Δv/Δt of the integrator in the world is R·f̄ + g
    let mut sim = ideal("[initial]\nposition = [0.0, 0.0, -50.0]\nattitude = [0.2, -0.1, 0.5]\n");
    let h = hover(&sim) * 1.1;
    sim.plant.state.rotor_speed = nalgebra::Vector4::repeat(h * sim.plant.vehicle.max_rotor_speed);
    for _ in 0..50 {
        let v0 = sim.truth().velocity;
        sim.set_motors(&[h; 4], true);
        sim.advance();
        let v1 = sim.truth().velocity;
        let f = sim.sample().imu.accel;
        let world = sim.truth().attitude * f + Vector3::new(0.0, 0.0, G);
        let dv_dt = (v1 - v0) / 0.004;
        assert!((world - dv_dt).norm() < 1e-9, "{world} vs {dv_dt}");
    }
}

#[test]
fn the_gyro_is_the_mean_rate_over_the_period() {
    // the yaw scenario: yaw accelerates, so the end-of-period rate and the mean differ
    let mut sim = ideal("[initial]\nposition = [0.0, 0.0, -50.0]\n");
    let v = sim.plant.vehicle.clone();
    let wh = v.hover_rotor_speed();
    let (slow, fast) = ((wh * wh - 2000.0).sqrt(), (wh * wh + 2000.0).sqrt());
    sim.plant.state.rotor_speed = nalgebra::Vector4::new(slow, fast, slow, fast);
    let c = [slow, fast, slow, fast].map(|w| w / v.max_rotor_speed);
    let mut differs = false;
    for _ in 0..100 {
        let (_, _, yaw0) = sim.truth().attitude.euler_angles();
        sim.set_motors(&c, true);
        sim.advance();
        let (_, _, yaw1) = sim.truth().attitude.euler_angles();
        let gyro = sim.sample().imu.gyro;
        let mean_rate = (yaw1 - yaw0) / 0.004;
        assert!(
            (gyro.z - mean_rate).abs() < 1e-9,
            "{} vs {mean_rate}",
            gyro.z
        );
        differs |= (sim.truth().body_rates.z - gyro.z).abs() > 1e-6;
    }
    assert!(
        differs,
        "the end-of-period rate is not what the gyro reports"
    );
}

#[test]
fn hover_and_rest_readings_are_unchanged() {
    let mut sim = ideal("[initial]\nposition = [0.0, 0.0, -8.0]\n");
    let h = hover(&sim);
    for _ in 0..250 {
        sim.set_motors(&[h; 4], true);
        sim.advance();
        let s = sim.sample().imu;
        assert!((s.accel - Vector3::new(0.0, 0.0, -G)).norm() < 1e-9);
        assert!(s.gyro.norm() < 1e-12);
    }
    let mut sim = ideal("");
    for _ in 0..250 {
        sim.advance();
        let s = sim.sample().imu;
        assert_eq!(s.accel, Vector3::new(0.0, 0.0, -G));
        assert_eq!(s.gyro, Vector3::zeros());
    }
}
