//! Benchmark: RK4 physics steps per second of the default vehicle on one core.
//! `cargo bench -p firmware-sim --bench physics`

use std::hint::black_box;
use std::time::Instant;

use firmware_sim::dynamics::{Disturbance, Plant, PlantState};
use kestrel::model::dynamics::RigidBodyState;
use kestrel::model::Vehicle;
use nalgebra::{Vector3, Vector4};

fn main() {
    let vehicle = Vehicle::draganflyer();
    let wh = vehicle.hover_rotor_speed();
    let mut body = RigidBodyState::default();
    body.position.z = -1e6; // far from the ground: every step is a full RK4 step
    let mut plant = Plant::new(
        vehicle.clone(),
        PlantState {
            body,
            rotor_speed: Vector4::repeat(wh),
        },
    );
    let d = Disturbance {
        wind: Vector3::new(2.0, 1.0, 0.0),
        ..Default::default()
    };
    let controls = [wh / vehicle.max_rotor_speed * 1.001; 4];
    let mut best = 0.0f64;
    for _ in 0..5 {
        let n = 2_000_000;
        let start = Instant::now();
        for k in 0..n {
            if k % 4 == 0 {
                plant.command(black_box(&controls));
            }
            plant.step(0.001, &d);
        }
        let rate = n as f64 / start.elapsed().as_secs_f64();
        best = best.max(rate);
        black_box(&plant.state);
    }
    println!(
        "physics: {:.2} million RK4 steps/s (best of 5 runs of 2M steps)",
        best / 1e6
    );

    // the whole simulator: physics, sensors and events per sensor period
    let scenario = firmware_sim::scenario::Scenario::parse(
        "[initial]\nposition = [0.0, 0.0, -1e6]\n",
        "bench",
    )
    .unwrap();
    let config = firmware_sim::sim::SimConfig {
        scenario,
        ..Default::default()
    };
    let mut sim = firmware_sim::sim::Simulator::new(config).unwrap();
    let n = 200_000;
    let start = Instant::now();
    for _ in 0..n {
        sim.set_motors(&controls, true);
        sim.advance();
        black_box(sim.sample());
    }
    let rate = n as f64 / start.elapsed().as_secs_f64();
    println!(
        "simulator: {:.0} sensor periods/s ({:.0}x real time at 250 Hz, without I/O)",
        rate,
        rate / 250.0
    );
}
