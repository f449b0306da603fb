//! Take off to 10 m and hover 30 s on the estimator with default sensor noise, no network:
//! prints the climb, overshoot and hover errors from truth, and the estimator's own error.
//!
//! cargo run --release -p firmware-sim --example hover -- KES_CTRL=1 [SEED=n] [NAME=VALUE ...]

use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use kestrel::autopilot::Autopilot;
use kestrel::commander::Request;
use kestrel::model::Vehicle;
use kestrel::params::Params;

fn main() {
    let mut params = Params::default();
    let mut seed = 1;
    for arg in std::env::args().skip(1) {
        let (name, value) = arg.split_once('=').expect("NAME=VALUE");
        if name == "SEED" {
            seed = value.parse().expect("a seed");
            continue;
        }
        params
            .set(name, value.parse().expect("a number"))
            .unwrap_or_else(|e| panic!("{e}"));
    }
    params.set("MIS_TAKEOFF_ALT", 10.0).unwrap();
    let mut sensors = SensorConfig::default();
    if let Ok(v) = std::env::var("GPS_NOISE") {
        sensors.gps_horizontal_noise = v.parse().unwrap();
    }
    if std::env::var("PERFECT_IMU").is_ok() {
        sensors.accel_noise = 0.0;
        sensors.accel_bias = 0.0;
        sensors.gyro_noise = 0.0;
        sensors.gyro_bias = 0.0;
        sensors.mag_noise = 0.0;
    }
    if let Ok(v) = std::env::var("GPS_VEL_NOISE") {
        sensors.gps_velocity_noise = v.parse().unwrap();
    }
    let mut sim = Simulator::new(SimConfig {
        seed,
        sensors,
        ..SimConfig::default()
    })
    .unwrap();
    let mut ap = Autopilot::new(Vehicle::draganflyer(), params, 0.004).unwrap();
    let home = SensorConfig::default().home;
    ap.set_truth_origin(home);
    let (mut t_ack, mut armed_at) = (None, None);
    let mut rows = Vec::new();
    let mut est_err = Vec::new();
    let mut tilt_err: Vec<f64> = Vec::new();
    for _ in 0..(60.0 / 0.004) as usize {
        firmware_sim::direct::fly_one_period(&mut sim, &mut ap, &home);
        if t_ack.is_none() && ap.status().ready() && sim.time() > 2.0 {
            ap.request(Request::Arm { force: false });
            ap.request(Request::Takeoff { altitude: None });
            t_ack = Some(sim.time());
            armed_at = Some(sim.truth().position);
        }
        let t = sim.truth();
        if let Some(ta) = t_ack {
            rows.push((sim.time() - ta, t.position));
            if sim.time() - ta > 12.0 && sim.time() - ta < 32.0 {
                // the estimator's own error, also while the controllers fly on truth
                if let Some(origin) = ap.estimator.origin() {
                    let truth_local = origin.ned_to(&home.offset(&t.position));
                    est_err.push(ap.estimator.position.position() - truth_local);
                }
                // tilt error: the angle between estimated and true body z axes
                let ze = ap.estimator.attitude.attitude() * nalgebra::Vector3::z();
                let zt = t.attitude * nalgebra::Vector3::z();
                tilt_err.push(ze.angle(&zt));
            }
        }
    }
    let p0 = armed_at.unwrap();
    let height = |p: &nalgebra::Vector3<f64>| p0.z - p.z;
    let reached = rows
        .iter()
        .find(|(_, p)| height(p) >= 9.5)
        .map(|r| r.0)
        .unwrap_or(f64::NAN);
    let overshoot = rows.iter().map(|(_, p)| height(p)).fold(f64::MIN, f64::max) - 10.0;
    let hover: Vec<_> = rows
        .iter()
        .filter(|(t, _)| *t >= 12.0 && *t <= 32.0)
        .collect();
    let rms = |v: Vec<f64>| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    let h = rms(hover
        .iter()
        .map(|(_, p)| ((p.x - p0.x).powi(2) + (p.y - p0.y).powi(2)).sqrt())
        .collect());
    let v = rms(hover.iter().map(|(_, p)| height(p) - 10.0).collect());
    let mean = est_err.iter().sum::<nalgebra::Vector3<f64>>() / est_err.len() as f64;
    let wander = rms(est_err.iter().map(|e| (e - mean).xy().norm()).collect());
    let att = rms(tilt_err.clone());
    println!("  estimator error: mean {mean:.3?}, wander about it {wander:.3} m; attitude error RMS {att:.4} rad");
    let eh = rms(est_err.iter().map(|e| e.xy().norm()).collect());
    let ev = rms(est_err.iter().map(|e| e.z).collect());
    println!("{}: 9.5 m at +{reached:.2} s, overshoot {overshoot:.3} m, hover RMS {h:.3} m horizontal / {v:.3} m vertical; estimator RMS {eh:.3} / {ev:.3} m", ap.controller_name());
}
