//! The same seed and the same commands give the same truth log as when these hashes were
//! taken (issue 19: moving code between files changes no result bit). A flight in process on
//! the noisy sensors, for each controller: boot, arm and take off, 20 m north, land, disarm.
//! A change meant to alter the flight updates the hashes, and says so in its commit.

use firmware_sim::sensors::SensorConfig;
use firmware_sim::sim::{SimConfig, Simulator};
use firmware_sim::truth::TruthLog;
use kestrel::autopilot::Autopilot;
use kestrel::commander::{Outcome, Reposition, Request};
use kestrel::model::Vehicle;
use kestrel::params::Params;
use nalgebra::Vector3;
use sha2::{Digest, Sha256};

/// The truth log's SHA-256 and the time of disarming.
fn fly(controller: f32) -> (String, f64) {
    let mut sim = Simulator::new(SimConfig {
        seed: 42,
        ..SimConfig::default()
    })
    .unwrap();
    let mut params = Params::default();
    params.set("KES_CTRL", controller).unwrap();
    let mut ap = Autopilot::new(Vehicle::draganflyer(), params, 0.004).unwrap();
    let home = SensorConfig::default().home;
    ap.set_truth_origin(home);
    let mut log = TruthLog::new(Vec::new()).unwrap();
    let (mut armed_at, mut north_at, mut land_at) = (None, None, None);
    let mut disarmed_at = None;
    while sim.time() < 120.0 && disarmed_at.is_none() {
        let out = firmware_sim::direct::fly_one_period(&mut sim, &mut ap, &home);
        log.record(&sim.truth()).unwrap();
        let now = sim.time();
        if armed_at.is_none() && ap.status().ready() && now > 2.0 {
            assert_eq!(ap.request(Request::Arm { force: false }), Outcome::Accepted);
            assert_eq!(
                ap.request(Request::Takeoff { altitude: None }),
                Outcome::Accepted
            );
            armed_at = Some(now);
        }
        if let (Some(t), None) = (armed_at, north_at) {
            if now > t + 15.0 {
                let there = home.offset(&Vector3::new(20.0, 0.0, 0.0));
                let r = ap.request(Request::Reposition(Reposition {
                    latitude: Some(there.latitude),
                    longitude: Some(there.longitude),
                    ..Reposition::default()
                }));
                assert_eq!(r, Outcome::Accepted);
                north_at = Some(now);
            }
        }
        if let (Some(t), None) = (north_at, land_at) {
            if now > t + 15.0 {
                assert_eq!(ap.request(Request::Land), Outcome::Accepted);
                land_at = Some(now);
            }
        }
        if land_at.is_some() && !out.armed {
            disarmed_at = Some(now);
        }
    }
    let t = disarmed_at.expect("the vehicle landed and disarmed within 120 s");
    let digest = Sha256::digest(log.into_inner());
    (digest.iter().map(|b| format!("{b:02x}")).collect(), t)
}

#[test]
fn the_pid_flight_is_the_same_to_the_bit() {
    let (hash, t) = fly(0.0);
    eprintln!("PID: disarmed at {t:.3} s, truth log sha256 {hash}");
    assert_eq!(
        hash, "ea22ee3c0a1fd3f8e2f569e6f1e6c7e65aaaf89b07baed943df3e62ac7f6d9d7",
        "the PID flight changed (disarmed at {t:.3} s)"
    );
}

#[test]
fn the_lq_servo_flight_is_the_same_to_the_bit() {
    let (hash, t) = fly(1.0);
    eprintln!("LQR: disarmed at {t:.3} s, truth log sha256 {hash}");
    assert_eq!(
        hash, "254449caccea2eff76a959e75c8a7eecbde377651d8d725589116dc92c68e894",
        "the LQ-servo flight changed (disarmed at {t:.3} s)"
    );
}
