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
/// Horizontal position variance under which the estimate counts as converged, m²: σ 10 cm,
/// 25 fixes averaged at rest (the origin's ten and each later one), 2.5 s of GPS (PX4 is ready
/// in about 3.5 s). The takeoff point is held where this average puts it.
const POSITION_CONVERGED_VAR: f64 = 0.1 * 0.1;
/// Vertical position variance under which the estimate counts as converged, m².
const HEIGHT_CONVERGED_VAR: f64 = 0.1 * 0.1;
/// Once converged, the variances may grow this much before it no longer counts: the
/// variance breathes between GPS fixes, and arming must not flicker with it.
const CONVERGED_HYSTERESIS: f64 = 2.0;
/// GPS fixes averaged for the local origin.
const ORIGIN_FIXES: usize = 10;
/// The GPS checks (as EKF2's EKF2_REQ_NSATS, EKF2_REQ_EPH, EKF2_REQ_EPV): a 3D fix with this many
/// satellites and accuracies at most these (m), passing without a break for GPS_CHECK_US.
const GPS_MIN_SATELLITES: u8 = 6;
const GPS_MAX_EPH: f64 = 3.0;
const GPS_MAX_EPV: f64 = 5.0;
const GPS_CHECK_US: u64 = 1_000_000;
/// Fixes refused by the innovation gate for this long: the position is reset to GPS, as EKF2
/// does after EKF2_NOAID_TOUT (a jump the estimate would otherwise never follow), µs.
const GPS_RESET_US: u64 = 5_000_000;
/// The pre-flight consistency checks (as EKF2's pre-flight innovation checks, judged while at
/// rest on the ground): innovations low-passed with this time constant, s, must stay under the
/// first limit to become consistent and lose it only beyond the second (no flicker).
const INNOVATION_TAU: f64 = 1.0;
/// Tilt innovation, rad (3°, 6°).
const TILT_LIMITS: (f64, f64) = (0.05, 0.1);
/// Heading innovation against the magnetometer, rad (6°, 11°).
const HEADING_LIMITS: (f64, f64) = (0.1, 0.2);
/// Horizontal GPS test ratio (innovation² over its variance, north plus east; about 0.8 at rest
/// with the plant's white GPS, whose σ is under the filter's floor; 2 when the filter is right).
const GPS_RATIO_LIMITS: (f64, f64) = (2.0, 6.0);
/// IMU samples after initialisation before the tilt counts as aligned (EKF2 aligns in about 1 s).
const ALIGN_SAMPLES: u64 = 250;

/// First-order low-pass; the first sample starts it (a filter started at zero would pass a
/// consistency check it has no evidence for).
fn lowpass<T>(state: &mut Option<T>, x: T, alpha: f64) -> T
where
    T: Copy
        + std::ops::Add<Output = T>
        + std::ops::Sub<Output = T>
        + std::ops::Mul<f64, Output = T>,
{
    let y = match *state {
        Some(s) => s + (x - s) * alpha,
        None => x,
    };
    *state = Some(y);
    y
}

/// Under `limits.0` to pass, over `limits.1` to fail once passed.
fn within(value: f64, limits: (f64, f64), passed: bool) -> bool {
    value < if passed { limits.1 } else { limits.0 }
}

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
    /// Tilt and heading agree with the accelerometer and magnetometer (judged at rest).
    attitude_aligned: bool,
    tilt_innovation: Option<Vector3<f64>>,
    /// The heading innovation's (cos, sin, 0), low-passed: a wrong heading near 180° flips the
    /// innovation's sign fix to fix, and the angle's own mean would cancel it.
    heading_innovation: Option<Vector3<f64>>,
    gps_ratio: Option<f64>,
    gps_consistent: bool,
    /// Since when the GPS checks have passed without a break, µs.
    gps_good_since: Option<u64>,
    /// Since when every fix has been refused, µs.
    gps_refused_since: Option<u64>,
    /// Position resets to GPS after long refusals.
    pub gps_resets: u64,
    /// When the heading innovation was last low-passed, µs.
    last_mag_judged_us: Option<u64>,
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
            attitude_aligned: false,
            tilt_innovation: None,
            heading_innovation: None,
            gps_ratio: None,
            gps_consistent: false,
            gps_good_since: None,
            gps_refused_since: None,
            gps_resets: 0,
            last_mag_judged_us: None,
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
        self.judge_attitude(dt);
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
                    self.position.fuse_baro(-(alt - reference));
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
        let quality =
            g.satellites >= GPS_MIN_SATELLITES && g.eph <= GPS_MAX_EPH && g.epv <= GPS_MAX_EPV;
        self.gps_good_since = match self.gps_good_since {
            _ if !quality => None,
            None => Some(g.time_us),
            since => since,
        };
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
                // the estimate starts at the fixes' mean (the origin), as certain as n fixes
                // make it with the filter's own GPS noise floor: their information is not thrown away
                let floor = self.position.noise.gps_position_min;
                let (eph, epv) = (g.eph.max(floor), g.epv.max(floor));
                self.position
                    .reset(Vector3::zeros(), eph * eph / n, epv * epv / n);
            }
            return;
        };
        let ned = origin.ned_to(&g.position);
        // with a barometer the height comes from it; GPS altitude only without one
        let use_altitude = !self.baro_healthy();
        let fused = self.position.fuse_gps(
            g.time_us,
            &ned,
            &g.velocity,
            g.eph.max(0.1),
            g.epv.max(0.1),
            use_altitude,
        );
        if fused {
            self.gps_refused_since = None;
        } else {
            let since = *self.gps_refused_since.get_or_insert(g.time_us);
            if g.time_us.saturating_sub(since) >= GPS_RESET_US {
                // the GPS moved and stayed: follow it, and converge again from its accuracy
                self.position.reset_to_gps(&ned, g.eph, g.epv, use_altitude);
                self.gps_resets += 1;
                self.gps_refused_since = None;
                self.gps_ratio = None;
                self.gps_consistent = false;
                self.position_converged = false;
            }
        }
        if self.at_rest {
            let ratio = lowpass(
                &mut self.gps_ratio,
                self.position.gps_test_ratio,
                (0.1 / INNOVATION_TAU).min(1.0),
            );
            self.gps_consistent = within(ratio, GPS_RATIO_LIMITS, self.gps_consistent);
        }
        let var = self.position.position_variance();
        let k = if self.position_converged {
            CONVERGED_HYSTERESIS
        } else {
            1.0
        };
        let checks_passed = self
            .gps_good_since
            .is_some_and(|t| g.time_us.saturating_sub(t) >= GPS_CHECK_US);
        self.position_converged = checks_passed
            && fused
            && self.gps_consistent
            && var.x < k * POSITION_CONVERGED_VAR
            && var.y < k * POSITION_CONVERGED_VAR
            && var.z < k * HEIGHT_CONVERGED_VAR;
    }

    /// Tilt and heading against the accelerometer and magnetometer, on the ground (in flight
    /// the vehicle's own acceleration tilts the reference; the judgement made on the ground stands).
    fn judge_attitude(&mut self, dt: f64) {
        if !self.at_rest || !self.attitude.initialised() {
            return;
        }
        let alpha = (dt / INNOVATION_TAU).clamp(0.0, 1.0);
        if let Some(i) = self.attitude.tilt_innovation {
            lowpass(&mut self.tilt_innovation, i, alpha);
        }
        if let Some(h) = self.attitude.heading_innovation {
            // magnetometer samples come at their own rate: the filter counts its time since the last
            let dt_mag = self
                .last_mag_judged_us
                .map_or(dt, |t| (self.last_imu_us.unwrap_or(t) - t) as f64 * 1e-6);
            self.last_mag_judged_us = self.last_imu_us;
            let alpha = (dt_mag / INNOVATION_TAU).clamp(0.0, 1.0);
            lowpass(
                &mut self.heading_innovation,
                Vector3::new(h.cos(), h.sin(), 0.0),
                alpha,
            );
        }
        let aligned = self.attitude_aligned;
        let tilt_ok = self
            .tilt_innovation
            .is_some_and(|v| within(v.norm(), TILT_LIMITS, aligned));
        // without a magnetometer the heading is unknown: never aligned
        let heading_ok = self
            .heading_innovation
            .is_some_and(|v| within(v.y.atan2(v.x).abs(), HEADING_LIMITS, aligned));
        self.attitude_aligned = self.attitude.samples >= ALIGN_SAMPLES && tilt_ok && heading_ok;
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
            attitude_ok: self.attitude.initialised() && self.attitude_aligned,
            // GPS checks passed, the fixes consistent with the estimate, σ under 10 cm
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
    use nalgebra::UnitQuaternion;
    use rand::{Rng, SeedableRng};

    /// A normal sample (Box-Muller), σ = `sigma`.
    fn normal(rng: &mut impl Rng, sigma: f64) -> f64 {
        let (u, v): (f64, f64) = (rng.random(), rng.random());
        sigma * (-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    /// The plant's default sensors at rest (firmware-sim's `SensorConfig` defaults and models):
    /// IMU noise and a bias drawn per run, the Zurich field with noise at 50 Hz, barometer at
    /// 50 Hz, GPS at 10 Hz with a receiver's error (Gauss-Markov, τ 60 s, plus a small white
    /// part) or white noise of the same σ. The vehicle stands level with heading `yaw`.
    struct Plant {
        rng: rand_chacha::ChaCha8Rng,
        yaw: f64,
        accel_bias: Vector3<f64>,
        gyro_bias: Vector3<f64>,
        gps_bias: Vector3<f64>,
        correlated: bool,
        home: GeoPoint,
        k: u64,
    }

    const FIELD: [f64; 3] = [0.2176, 0.0114, 0.4277];

    impl Plant {
        fn new(seed: u64, correlated: bool, yaw: f64) -> Self {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut draw = |s: f64| {
                Vector3::new(
                    normal(&mut rng, s),
                    normal(&mut rng, s),
                    normal(&mut rng, s),
                )
            };
            let (accel_bias, gyro_bias) = (draw(0.02), draw(0.002));
            let mut p = Self {
                rng,
                yaw,
                accel_bias,
                gyro_bias,
                gps_bias: Vector3::zeros(),
                correlated,
                home: GeoPoint::default(),
                k: 0,
            };
            // the receiver's error starts from its stationary distribution
            let b = p.noise3(0.3, 0.5);
            p.gps_bias = b;
            p
        }

        fn noise3(&mut self, horizontal: f64, vertical: f64) -> Vector3<f64> {
            Vector3::new(
                normal(&mut self.rng, horizontal),
                normal(&mut self.rng, horizontal),
                normal(&mut self.rng, vertical),
            )
        }

        fn time_us(&self) -> u64 {
            4000 * (self.k + 1)
        }

        /// The next 4 ms period: its IMU sample and, every 100 ms, a GPS fix (GPS first, as the
        /// HIL link delivers them).
        fn step(&mut self, field: Option<Vector3<f64>>) -> (ImuInput, Option<GpsInput>) {
            let t = self.time_us();
            let body = UnitQuaternion::from_euler_angles(0.0, 0.0, self.yaw).inverse();
            let gps = self.k.is_multiple_of(25).then(|| {
                let error = if self.correlated {
                    // first-order Gauss-Markov over 0.1 s with τ 60 s, σ 0.3 / 0.5 m in all
                    let a = (-0.1f64 / 60.0).exp();
                    let drive = (1.0 - a * a).sqrt();
                    let w = self.noise3(0.3 * drive, 0.5 * drive);
                    self.gps_bias = self.gps_bias * a + w;
                    self.gps_bias + self.noise3(0.01, 0.02)
                } else {
                    self.noise3(0.3, 0.5)
                };
                let v = self.noise3(0.1, 0.1);
                GpsInput {
                    time_us: t,
                    position: self.home.offset(&error),
                    velocity: v,
                    eph: 0.3,
                    epv: 0.5,
                    fix_type: 3,
                    satellites: 10,
                }
            });
            let accel =
                body * Vector3::new(0.0, 0.0, -9.81) + self.accel_bias + self.noise3(0.05, 0.05);
            let gyro = self.gyro_bias + self.noise3(0.005, 0.005);
            let mag_noise = self.noise3(0.005, 0.005);
            let baro = self.home.altitude + normal(&mut self.rng, 0.1);
            let slow = self.k.is_multiple_of(5);
            let earth = field.unwrap_or(Vector3::from(FIELD));
            let imu = ImuInput {
                time_us: t,
                accel,
                gyro,
                mag: slow.then(|| body * earth + mag_noise),
                baro_altitude: slow.then_some(baro),
            };
            self.k += 1;
            (imu, gps)
        }
    }

    fn at_rest_estimator() -> Estimator {
        let mut e = Estimator::new(AttitudeGains::default(), PositionNoise::default(), 9.81);
        e.at_rest = true;
        e
    }

    /// One period into the estimator.
    fn feed(e: &mut Estimator, (imu, gps): (ImuInput, Option<GpsInput>)) {
        if let Some(g) = gps {
            e.update_gps(&g);
        }
        e.update_imu(&imu);
    }

    /// Issue 9: ready to arm within 5 s of simulated time with the plant's default sensors
    /// (Gauss-Markov GPS) and with white GPS, for several seeds and headings, and then ready
    /// without a break for two minutes at rest (the receiver's error wanders meanwhile).
    #[test]
    fn ready_within_5_s_with_the_default_sensors_and_stays_ready() {
        for correlated in [true, false] {
            for seed in 0..6 {
                let yaw = [0.0, 2.0, -2.9][seed as usize % 3];
                let mut plant = Plant::new(seed, correlated, yaw);
                let mut e = at_rest_estimator();
                let (mut ready_at, mut lost) = (None, 0);
                while plant.time_us() < 120_000_000 {
                    let t = plant.time_us();
                    feed(&mut e, plant.step(None));
                    match (e.status().ready(), ready_at) {
                        (true, None) => ready_at = Some(t),
                        (false, Some(_)) => lost += 1,
                        _ => {}
                    }
                }
                let ready_at = ready_at.expect("never ready");
                assert!(
                    ready_at <= 5_000_000,
                    "seed {seed}, correlated {correlated}: ready at {ready_at} µs"
                );
                assert_eq!(
                    lost, 0,
                    "seed {seed}, correlated {correlated}: ready, then lost"
                );
                let heading = e.attitude.attitude().euler_angles().2;
                let error = (heading - yaw - 0.0114f64.atan2(0.2176) + 3.0f64.to_radians()).sin();
                assert!(error.abs() < 0.02, "heading error {error}");
            }
        }
    }

    /// A disturbed field at power-on (the first magnetometer samples 90° off): the attitude
    /// starts with a wrong heading, and the vehicle is not ready until the magnetometer has
    /// pulled the heading back.
    #[test]
    fn a_wrong_initial_heading_delays_readiness() {
        let mut plant = Plant::new(3, true, 0.5);
        let mut e = at_rest_estimator();
        let turned = UnitQuaternion::from_euler_angles(0.0, 0.0, 1.6) * Vector3::from(FIELD);
        let mut ready_at = None;
        while plant.time_us() < 60_000_000 && ready_at.is_none() {
            let disturbed = (plant.time_us() < 100_000).then_some(turned);
            feed(&mut e, plant.step(disturbed));
            if e.status().ready() {
                ready_at = Some(plant.time_us());
            }
        }
        let ready_at = ready_at.expect("never ready");
        assert!(
            ready_at > 6_000_000,
            "ready at {ready_at} µs with the heading still off"
        );
        assert!(!e.status().missing().contains(&"position not converged"));
        // when it becomes ready, the heading is right
        let heading = e.attitude.attitude().euler_angles().2;
        let truth = 0.5 + 3.0f64.to_radians() - 0.0114f64.atan2(0.2176);
        assert!(
            (heading - truth).abs() < 0.12,
            "heading off by {}",
            heading - truth
        );
    }

    /// A GPS that jumps and stays there (a receiver reacquiring): the fixes are refused or
    /// disagree with the estimate, the position is not converged, and only once the estimate
    /// has followed the GPS (reset to it after 5 s of refusals) and converged again is the
    /// vehicle ready. The same jump after readiness takes it away.
    #[test]
    fn a_gps_jump_delays_readiness() {
        for (jump_at, jump) in [(2_000_000, 5.0), (10_000_000, 5.0), (2_000_000, 3.0)] {
            let mut plant = Plant::new(5, false, 0.0);
            let mut e = at_rest_estimator();
            let (mut ready_before, mut ready_again) = (false, None);
            while plant.time_us() < 40_000_000 && ready_again.is_none() {
                let t = plant.time_us();
                let (imu, mut gps) = plant.step(None);
                if t >= jump_at {
                    if let Some(g) = gps.as_mut() {
                        g.position = g.position.offset(&Vector3::new(jump, 0.0, 0.0));
                    }
                }
                feed(&mut e, (imu, gps));
                let ready = e.status().ready();
                if t < jump_at {
                    ready_before |= ready;
                } else if ready && t > jump_at + 200_000 {
                    ready_again = Some(t);
                }
                if t >= jump_at && t < jump_at + 5_000_000 {
                    assert!(
                        !ready || t < jump_at + 200_000,
                        "ready at {t} µs after the jump"
                    );
                }
            }
            assert_eq!(ready_before, jump_at > 5_000_000);
            let again = ready_again.expect("never ready after the jump");
            assert!(again > jump_at + 5_000_000, "ready again at {again} µs");
            // far beyond the gate, the fixes are refused until the reset; at the gate's edge
            // a noisy fix now and then gets through and the estimate creeps there instead
            assert_eq!(e.gps_resets, u64::from(jump > 4.0));
            // and it is where the GPS now says it is (after the creep, within the test ratio's
            // acceptance: the innovation under about 0.7 m)
            let p = e.position.position();
            let near = if jump > 4.0 { 0.3 } else { 0.75 };
            assert!((p.x - jump).abs() < near && p.y.abs() < 0.3, "estimate {p}");
        }
    }

    /// Without a magnetometer the heading is unknown: the attitude is level but never counts
    /// as converged (the arming checks name it).
    #[test]
    fn without_a_magnetometer_the_attitude_does_not_converge() {
        let mut plant = Plant::new(1, true, 0.0);
        let mut e = at_rest_estimator();
        while plant.time_us() < 10_000_000 {
            let (mut imu, gps) = plant.step(None);
            imu.mag = None;
            feed(&mut e, (imu, gps));
        }
        let (roll, pitch, _) = e.attitude.attitude().euler_angles();
        assert!(roll.abs() < 0.01 && pitch.abs() < 0.01);
        let missing = e.status().missing();
        assert!(missing.contains(&"attitude not converged"), "{missing:?}");
        assert!(missing.contains(&"no magnetometer"), "{missing:?}");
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
