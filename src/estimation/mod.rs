//! The estimator: attitude (complementary filter) and position/velocity (Kalman filter) from
//! the sensors, with health and convergence flags for the arming checks. Pure: samples in,
//! state out; the clock is the samples' timestamps.

pub mod attitude;
pub mod hover_thrust;
pub mod position;

use nalgebra::Vector3;

use crate::control::VehicleState;
use crate::model::geodesy::GeoPoint;
pub use attitude::{AttitudeFilter, AttitudeGains};
pub use hover_thrust::{HoverThrustConfig, HoverThrustEstimator};
pub use position::{PositionFilter, PositionNoise};

/// One IMU sample (HIL_SENSOR), SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuInput {
    pub time_us: u64,
    /// Specific force, body FRD, m/s².
    pub accel: Vector3<f64>,
    /// rad/s.
    pub gyro: Vector3<f64>,
    /// Gauss, when a new sample came.
    pub mag: Option<Vector3<f64>>,
    /// Pressure altitude, m, when a new sample came.
    pub baro_altitude: Option<f64>,
}

/// One GPS fix (HIL_GPS).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsInput {
    /// When it was measured, µs.
    pub time_us: u64,
    pub position: GeoPoint,
    /// NED, m/s.
    pub velocity: Vector3<f64>,
    /// Accuracy (1σ), m.
    pub eph: f64,
    pub epv: f64,
    pub fix_type: u8,
    pub satellites: u8,
}

/// What the arming checks and SYS_STATUS need to know.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct EstimatorStatus {
    pub imu_ok: bool,
    pub mag_ok: bool,
    pub baro_ok: bool,
    pub gps_ok: bool,
    pub attitude_ok: bool,
    pub position_ok: bool,
}

impl EstimatorStatus {
    /// What keeps the vehicle from arming, for STATUSTEXT.
    pub fn missing(&self) -> Vec<&'static str> {
        let mut m = Vec::new();
        for (ok, what) in [
            (self.imu_ok, "no IMU"),
            (self.mag_ok, "no magnetometer"),
            (self.baro_ok, "no barometer"),
            (self.gps_ok, "no 3D GPS fix"),
            (self.attitude_ok, "attitude not converged"),
            (self.position_ok, "position not converged"),
        ] {
            if !ok {
                m.push(what);
            }
        }
        m
    }

    pub fn ready(&self) -> bool {
        self.missing().is_empty()
    }
}

/// Sensor gaps (in sample time) after which a sensor counts as lost, µs.
const MAG_TIMEOUT_US: u64 = 500_000;
const BARO_TIMEOUT_US: u64 = 500_000;
const GPS_TIMEOUT_US: u64 = 1_000_000;
/// Horizontal position variance under which the estimate counts as converged, m².
const POSITION_CONVERGED_VAR: f64 = 0.045 * 0.045;
/// Vertical position variance under which the estimate counts as converged, m².
const HEIGHT_CONVERGED_VAR: f64 = 0.1 * 0.1;
/// Once converged, the variances may grow this much before it no longer counts: the
/// variance breathes between GPS fixes, and arming must not flicker with it.
const CONVERGED_HYSTERESIS: f64 = 2.0;
/// GPS fixes averaged for the local origin.
const ORIGIN_FIXES: usize = 10;

#[derive(Clone, Debug)]
pub struct Estimator {
    pub attitude: AttitudeFilter,
    pub position: PositionFilter,
    gravity: f64,
    /// The local NED origin: mean of the first fixes, on the ground.
    origin: Option<GeoPoint>,
    origin_fixes: Vec<GeoPoint>,
    baro_reference: Option<f64>,
    baro_samples: Vec<f64>,
    last_imu_us: Option<u64>,
    last_mag_us: Option<u64>,
    last_baro_us: Option<u64>,
    last_gps_us: Option<u64>,
    /// IMU samples refused (out of time order, non-finite).
    pub refused_samples: u64,
    /// Set by the autopilot while disarmed on the ground: fuse zero velocity.
    pub at_rest: bool,
    last_rest_fusion_us: u64,
    /// The position estimate converged (judged at each GPS fix, with hysteresis).
    position_converged: bool,
}

impl Estimator {
    pub fn new(gains: AttitudeGains, noise: PositionNoise, gravity: f64) -> Self {
        Self {
            attitude: AttitudeFilter::new(gains),
            position: PositionFilter::new(noise),
            gravity,
            origin: None,
            origin_fixes: Vec::new(),
            baro_reference: None,
            baro_samples: Vec::new(),
            last_imu_us: None,
            last_mag_us: None,
            last_baro_us: None,
            last_gps_us: None,
            refused_samples: 0,
            at_rest: false,
            last_rest_fusion_us: 0,
            position_converged: false,
        }
    }

    pub fn origin(&self) -> Option<GeoPoint> {
        self.origin
    }

    /// One IMU sample; returns false when it was refused (time not increasing, not finite).
    pub fn update_imu(&mut self, s: &ImuInput) -> bool {
        let finite = s.accel.iter().chain(s.gyro.iter()).all(|x| x.is_finite())
            && s.mag.is_none_or(|m| m.iter().all(|x| x.is_finite()))
            && s.baro_altitude.is_none_or(f64::is_finite);
        let dt = match self.last_imu_us {
            Some(last) if s.time_us <= last => {
                self.refused_samples += 1;
                return false;
            }
            Some(last) => (s.time_us - last) as f64 * 1e-6,
            None => 0.0,
        };
        if !finite || dt > 1.0 {
            self.refused_samples += 1;
            // a gap this long: start integrating afresh from this sample
            if finite {
                self.last_imu_us = Some(s.time_us);
            }
            return false;
        }
        self.last_imu_us = Some(s.time_us);
        if s.mag.is_some() {
            self.last_mag_us = Some(s.time_us);
        }
        let still = s.gyro.norm() < 0.1 && (s.accel.norm() - self.gravity).abs() < 0.5;
        if self.at_rest && still && self.attitude.initialised() {
            self.attitude.learn_bias_at_rest(&s.gyro, dt);
        }
        // the vehicle's own acceleration is taken as zero: differenced GPS velocity proved too
        // noisy a gravity reference, and the accelerometer gate covers manoeuvres
        self.attitude.update(
            &s.gyro,
            &s.accel,
            s.mag.as_ref(),
            &Vector3::zeros(),
            self.gravity,
            dt,
        );
        if let Some(alt) = s.baro_altitude {
            self.last_baro_us = Some(s.time_us);
            match self.baro_reference {
                None => {
                    self.baro_samples.push(alt);
                    if self.baro_samples.len() >= 25 {
                        let mean =
                            self.baro_samples.iter().sum::<f64>() / self.baro_samples.len() as f64;
                        self.baro_reference = Some(mean);
                    }
                }
                Some(reference) if self.origin.is_some() => {
                    self.position.fuse_baro(-(alt - reference))
                }
                Some(_) => {}
            }
        }
        if self.attitude.initialised() && self.origin.is_some() && dt > 0.0 {
            let a = self.attitude.attitude() * s.accel + Vector3::new(0.0, 0.0, self.gravity);
            self.position.at_rest = self.at_rest && still;
            self.position.predict(s.time_us, &a, dt);
            // at rest, and the IMU agrees (no rotation, one g): zero velocity at 25 Hz
            if self.at_rest && still && s.time_us >= self.last_rest_fusion_us.saturating_add(40_000)
            {
                self.last_rest_fusion_us = s.time_us;
                self.position.fuse_zero_velocity(0.05);
            }
        }
        true
    }

    /// One GPS fix.
    pub fn update_gps(&mut self, g: &GpsInput) {
        let finite = g.position.latitude.is_finite()
            && g.position.longitude.is_finite()
            && g.position.altitude.is_finite()
            && g.velocity.iter().all(|x| x.is_finite())
            && g.position.latitude.abs() <= 90.0
            && g.position.longitude.abs() <= 180.0;
        if g.fix_type < 3 || !finite {
            return;
        }
        self.last_gps_us = Some(g.time_us);
        let Some(origin) = self.origin else {
            self.origin_fixes.push(g.position);
            if self.origin_fixes.len() >= ORIGIN_FIXES {
                let n = self.origin_fixes.len() as f64;
                let mean = GeoPoint {
                    latitude: self.origin_fixes.iter().map(|p| p.latitude).sum::<f64>() / n,
                    longitude: self.origin_fixes.iter().map(|p| p.longitude).sum::<f64>() / n,
                    altitude: self.origin_fixes.iter().map(|p| p.altitude).sum::<f64>() / n,
                };
                self.origin = Some(mean);
                let here = mean.ned_to(&g.position);
                self.position.reset(here, g.eph * g.eph, g.epv * g.epv);
            }
            return;
        };
        let ned = origin.ned_to(&g.position);
        // with a barometer the height comes from it; GPS altitude only without one
        let use_altitude = !self.baro_healthy();
        self.position.fuse_gps(
            g.time_us,
            &ned,
            &g.velocity,
            g.eph.max(0.1),
            g.epv.max(0.1),
            use_altitude,
        );
        let var = self.position.position_variance();
        let k = if self.position_converged {
            CONVERGED_HYSTERESIS
        } else {
            1.0
        };
        self.position_converged = self.position.gps_fused >= 10
            && var.x < k * POSITION_CONVERGED_VAR
            && var.y < k * POSITION_CONVERGED_VAR
            && var.z < k * HEIGHT_CONVERGED_VAR;
    }

    fn recent(&self, last: Option<u64>, timeout: u64) -> bool {
        match (last, self.last_imu_us) {
            (Some(t), Some(now)) => now.saturating_sub(t) <= timeout,
            _ => false,
        }
    }

    fn baro_healthy(&self) -> bool {
        self.baro_reference.is_some() && self.recent(self.last_baro_us, BARO_TIMEOUT_US)
    }

    pub fn status(&self) -> EstimatorStatus {
        let gps_ok = self.recent(self.last_gps_us, GPS_TIMEOUT_US);
        EstimatorStatus {
            imu_ok: self.last_imu_us.is_some(),
            mag_ok: self.recent(self.last_mag_us, MAG_TIMEOUT_US),
            baro_ok: self.baro_healthy(),
            gps_ok,
            attitude_ok: self.attitude.initialised() && self.attitude.samples > 250,
            // converged: horizontal σ under 4.5 cm, vertical under 10 cm (at a GPS fix)
            position_ok: self.origin.is_some() && gps_ok && self.position_converged,
        }
    }

    /// The estimated state (gyro corrected for its estimated bias).
    pub fn state(&self, gyro: &Vector3<f64>) -> VehicleState {
        VehicleState {
            position: self.position.position(),
            velocity: self.position.velocity(),
            attitude: self.attitude.attitude(),
            body_rates: gyro - self.attitude.gyro_bias(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A normal sample (Box-Muller), σ = `sigma`.
    fn normal(rng: &mut impl Rng, sigma: f64) -> f64 {
        let (u, v): (f64, f64) = (rng.random(), rng.random());
        sigma * (-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    /// At rest with white GPS noise: once ready, the estimator stays ready (the variance
    /// breathes between fixes; the arming checks must not flicker with it).
    #[test]
    fn readiness_does_not_flicker_at_rest() {
        for seed in 0..4 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut e = Estimator::new(AttitudeGains::default(), PositionNoise::default(), 9.81);
            e.at_rest = true;
            let home = GeoPoint::default();
            let (mut ready_at, mut lost) = (None, 0);
            for k in 0..(60 * 250u64) {
                let t = 4000 * (k + 1);
                e.update_imu(&ImuInput {
                    time_us: t,
                    accel: Vector3::new(0.0, 0.0, -9.81),
                    gyro: Vector3::zeros(),
                    mag: (k % 5 == 0).then(|| Vector3::new(0.2176, 0.0114, 0.4277)),
                    baro_altitude: (k % 5 == 0).then_some(home.altitude),
                });
                if k % 25 == 0 {
                    let offset = Vector3::new(normal(&mut rng, 0.3), normal(&mut rng, 0.3), 0.0);
                    e.update_gps(&GpsInput {
                        time_us: t,
                        position: home.offset(&offset),
                        velocity: Vector3::zeros(),
                        eph: 0.3,
                        epv: 0.5,
                        fix_type: 3,
                        satellites: 10,
                    });
                }
                match (e.status().ready(), ready_at) {
                    (true, None) => ready_at = Some(t),
                    (false, Some(_)) => lost += 1,
                    _ => {}
                }
            }
            assert!(ready_at.is_some(), "seed {seed}: never ready");
            assert_eq!(lost, 0, "seed {seed}: ready at {ready_at:?}, then lost it");
        }
    }
}
