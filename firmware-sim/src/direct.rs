//! Flying a Kestrel autopilot on the simulator directly, without the network in between: the
//! same samples the HIL link carries, for tests, tuning and controller studies.

use kestrel::autopilot::{ActuatorOutput, Autopilot, TruthSample};
use kestrel::estimation::{GpsInput, ImuInput};
use kestrel::model::geodesy::GeoPoint;

use crate::sim::Simulator;

/// One sensor period: `ap` gets the samples (and ground truth around `home`), its answer
/// commands the motors, the plant steps.
pub fn fly_one_period(sim: &mut Simulator, ap: &mut Autopilot, home: &GeoPoint) -> ActuatorOutput {
    let out = sim.sample();
    if let Some(g) = out.gps {
        ap.on_gps(&GpsInput {
            time_us: (g.time * 1e6).round() as u64,
            position: g.position,
            velocity: g.velocity,
            eph: g.eph,
            epv: g.epv,
            fix_type: 3,
            satellites: g.satellites,
        });
    }
    let truth = sim.truth();
    ap.on_truth(&TruthSample {
        position: home.offset(&truth.position),
        velocity: truth.velocity,
        attitude: truth.attitude,
        body_rates: truth.body_rates,
    });
    let o = ap.on_imu(&ImuInput {
        time_us: sim.time_us(),
        accel: out.imu.accel,
        gyro: out.imu.gyro,
        mag: out.imu.mag,
        baro_altitude: out.imu.baro.map(|b| b.pressure_altitude),
    });
    sim.set_motors(&o.controls, o.armed);
    sim.advance();
    o
}
