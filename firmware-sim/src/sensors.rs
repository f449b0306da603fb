//! Sensor models: IMU, magnetometer, barometer and GPS as PX4 expects them, with seeded noise.
//!
//! Each sensor draws from its own ChaCha stream of the run's seed, so changing one sensor's
//! rate or noise leaves the others' noise untouched, and the same seed gives the same samples.

use kestrel::model::atmosphere;
use kestrel::model::geodesy::GeoPoint;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Noise, bias, rates and placement of the sensors. Defaults are documented in the README.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Accelerometer white noise σ, m/s².
    pub accel_noise: f64,
    /// σ of the accelerometer's constant bias drawn per run, m/s².
    pub accel_bias: f64,
    /// Gyro white noise σ, rad/s.
    pub gyro_noise: f64,
    /// σ of the gyro's constant bias drawn per run, rad/s.
    pub gyro_bias: f64,
    /// Magnetometer white noise σ, gauss.
    pub mag_noise: f64,
    /// Barometer noise σ expressed as altitude, m.
    pub baro_noise: f64,
    /// σ of the GPS position error per horizontal axis (north, east), m; also the reported
    /// `eph`.
    pub gps_horizontal_noise: f64,
    /// σ of the GPS position error, vertical, m; also the reported `epv`.
    pub gps_vertical_noise: f64,
    /// GPS velocity noise σ per axis (white, as a receiver's Doppler velocity), m/s.
    pub gps_velocity_noise: f64,
    /// Correlation time of the GPS position error, s. Above 0 the error is a receiver's: a
    /// first-order Gauss-Markov bias plus a small white part (`gps_*_white`), together of the σ
    /// above; 0: all of it white, fix to fix (the older model).
    pub gps_correlation_time: f64,
    /// The white part of the horizontal error per axis in the correlated model, m.
    pub gps_horizontal_white: f64,
    /// The white part of the vertical error in the correlated model, m.
    pub gps_vertical_white: f64,
    /// Magnetometer rate, Hz.
    pub mag_rate: f64,
    /// Barometer rate, Hz.
    pub baro_rate: f64,
    /// GPS rate, Hz.
    pub gps_rate: f64,
    /// Delay between a GPS measurement and its delivery, s.
    pub gps_latency: f64,
    /// Earth magnetic field in world NED, gauss (default: Zurich).
    pub earth_field: [f64; 3],
    /// Home point: the origin of NED, on the ground.
    pub home: GeoPoint,
    /// Satellites reported in HIL_GPS.
    pub satellites: u8,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            accel_noise: 0.05,
            accel_bias: 0.02,
            gyro_noise: 0.005,
            gyro_bias: 0.002,
            mag_noise: 0.005,
            baro_noise: 0.1,
            gps_horizontal_noise: 0.3,
            gps_vertical_noise: 0.5,
            gps_velocity_noise: 0.1,
            gps_correlation_time: 60.0,
            gps_horizontal_white: 0.01,
            gps_vertical_white: 0.02,
            mag_rate: 50.0,
            baro_rate: 50.0,
            gps_rate: 10.0,
            gps_latency: 0.0,
            earth_field: [0.2176, 0.0114, 0.4277],
            home: GeoPoint::default(),
            satellites: 10,
        }
    }
}

impl SensorConfig {
    /// The same sensors with every noise and bias set to zero (for open-loop checks).
    pub fn noiseless(mut self) -> Self {
        self.accel_noise = 0.0;
        self.accel_bias = 0.0;
        self.gyro_noise = 0.0;
        self.gyro_bias = 0.0;
        self.mag_noise = 0.0;
        self.baro_noise = 0.0;
        self.gps_horizontal_noise = 0.0;
        self.gps_vertical_noise = 0.0;
        self.gps_velocity_noise = 0.0;
        self.gps_horizontal_white = 0.0;
        self.gps_vertical_white = 0.0;
        self
    }

    /// The same sensors with the older GPS error: white, fix to fix, of the same σ.
    pub fn white_gps(mut self) -> Self {
        self.gps_correlation_time = 0.0;
        self
    }

    /// σ of the correlated (Gauss-Markov) part of the GPS error: horizontal, vertical, m.
    pub fn gps_bias_sigma(&self) -> (f64, f64) {
        if self.gps_correlation_time <= 0.0 {
            return (0.0, 0.0);
        }
        let part = |total: f64, white: f64| (total * total - white * white).max(0.0).sqrt();
        (
            part(self.gps_horizontal_noise, self.gps_horizontal_white),
            part(self.gps_vertical_noise, self.gps_vertical_white),
        )
    }

    /// Refuses rates and noises that are not physical.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("accel_noise", self.accel_noise),
            ("accel_bias", self.accel_bias),
            ("gyro_noise", self.gyro_noise),
            ("gyro_bias", self.gyro_bias),
            ("mag_noise", self.mag_noise),
            ("baro_noise", self.baro_noise),
            ("gps_horizontal_noise", self.gps_horizontal_noise),
            ("gps_vertical_noise", self.gps_vertical_noise),
            ("gps_velocity_noise", self.gps_velocity_noise),
            ("gps_correlation_time", self.gps_correlation_time),
            ("gps_horizontal_white", self.gps_horizontal_white),
            ("gps_vertical_white", self.gps_vertical_white),
            ("gps_latency", self.gps_latency),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "sensors.{name} = {v}: must be finite and not negative"
                ));
            }
        }
        for (name, v) in [
            ("mag_rate", self.mag_rate),
            ("baro_rate", self.baro_rate),
            ("gps_rate", self.gps_rate),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 1000.0) {
                return Err(format!("sensors.{name} = {v}: must be in (0, 1000] Hz"));
            }
        }
        if self.gps_horizontal_white > self.gps_horizontal_noise
            || self.gps_vertical_white > self.gps_vertical_noise
        {
            return Err(format!(
                "sensors.gps_horizontal_white / gps_vertical_white = {} / {}: the white part cannot exceed the whole error ({} / {} m)",
                self.gps_horizontal_white,
                self.gps_vertical_white,
                self.gps_horizontal_noise,
                self.gps_vertical_noise
            ));
        }
        if self.gps_latency > 1.0 {
            return Err(format!(
                "sensors.gps_latency = {}: at most 1 s",
                self.gps_latency
            ));
        }
        Ok(())
    }
}

/// What the sensors measure from: the true state at one instant.
#[derive(Clone, Copy, Debug)]
pub struct Truth {
    pub time: f64,
    /// World NED position, m.
    pub position: Vector3<f64>,
    /// World NED velocity, m/s.
    pub velocity: Vector3<f64>,
    pub attitude: nalgebra::UnitQuaternion<f64>,
    pub body_rates: Vector3<f64>,
    /// Specific force in body FRD, m/s².
    pub specific_force: Vector3<f64>,
}

/// One HIL_SENSOR's worth of measurements, SI units; `None` for a sensor with no new sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    pub time: f64,
    pub accel: Vector3<f64>,
    pub gyro: Vector3<f64>,
    /// Gauss.
    pub mag: Option<Vector3<f64>>,
    pub baro: Option<BaroSample>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BaroSample {
    /// Static pressure, hPa.
    pub pressure: f64,
    /// Pressure altitude, m.
    pub pressure_altitude: f64,
    /// °C.
    pub temperature: f64,
}

/// One HIL_GPS fix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpsSample {
    /// When the fix was measured, s.
    pub time: f64,
    pub position: GeoPoint,
    /// World NED velocity, m/s.
    pub velocity: Vector3<f64>,
    /// Horizontal and vertical accuracy (1σ), m.
    pub eph: f64,
    pub epv: f64,
    pub satellites: u8,
}

struct Gaussian(ChaCha8Rng);

impl Gaussian {
    fn new(seed: u64, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        Self(rng)
    }
    fn scalar(&mut self, sigma: f64) -> f64 {
        let n: f64 = StandardNormal.sample(&mut self.0);
        sigma * n
    }
    fn vector(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.scalar(sigma), self.scalar(sigma), self.scalar(sigma))
    }
}

/// Schedules samples at `rate` Hz against the simulated clock.
#[derive(Clone, Copy, Debug)]
struct Schedule {
    period: f64,
    next: f64,
}

impl Schedule {
    fn new(rate: f64) -> Self {
        Self {
            period: 1.0 / rate,
            next: 0.0,
        }
    }
    /// True when a sample is due at `time`: samples fall on multiples of the period (a first
    /// call late in time fires once, then returns to the grid).
    fn due(&mut self, time: f64) -> bool {
        if time + 1e-9 >= self.next {
            self.next = ((time + 1e-9) / self.period).floor() * self.period + self.period;
            true
        } else {
            false
        }
    }
}

/// All the vehicle's sensors.
pub struct SensorSuite {
    pub config: SensorConfig,
    accel_rng: Gaussian,
    gyro_rng: Gaussian,
    mag_rng: Gaussian,
    baro_rng: Gaussian,
    gps_rng: Gaussian,
    accel_bias: Vector3<f64>,
    gyro_bias: Vector3<f64>,
    /// The correlated part of the GPS position error (world NED), None until the first fix.
    gps_bias: Option<Vector3<f64>>,
    mag_schedule: Schedule,
    baro_schedule: Schedule,
    gps_schedule: Schedule,
    gps_pending: std::collections::VecDeque<GpsSample>,
}

impl SensorSuite {
    pub fn new(config: SensorConfig, seed: u64) -> Self {
        let mut bias_rng = Gaussian::new(seed, 0);
        let accel_bias = bias_rng.vector(config.accel_bias);
        let gyro_bias = bias_rng.vector(config.gyro_bias);
        Self {
            accel_rng: Gaussian::new(seed, 1),
            gyro_rng: Gaussian::new(seed, 2),
            mag_rng: Gaussian::new(seed, 3),
            baro_rng: Gaussian::new(seed, 4),
            gps_rng: Gaussian::new(seed, 5),
            accel_bias,
            gyro_bias,
            gps_bias: None,
            mag_schedule: Schedule::new(config.mag_rate),
            baro_schedule: Schedule::new(config.baro_rate),
            gps_schedule: Schedule::new(config.gps_rate),
            gps_pending: Default::default(),
            config,
        }
    }

    /// The constant biases this run drew (accelerometer, gyro).
    pub fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.accel_bias, self.gyro_bias)
    }

    /// Samples the IMU (always), and the magnetometer and barometer when theirs are due.
    pub fn sample_imu(&mut self, truth: &Truth) -> ImuSample {
        let c = &self.config;
        let accel = truth.specific_force + self.accel_bias + self.accel_rng.vector(c.accel_noise);
        let gyro = truth.body_rates + self.gyro_bias + self.gyro_rng.vector(c.gyro_noise);
        let mag = self.mag_schedule.due(truth.time).then(|| {
            truth.attitude.inverse() * Vector3::from(c.earth_field)
                + self.mag_rng.vector(c.mag_noise)
        });
        let baro = self.baro_schedule.due(truth.time).then(|| {
            let altitude = c.home.altitude - truth.position.z;
            // noise as altitude, then through the ISA so pressure and altitude agree
            let measured = altitude + self.baro_rng.scalar(c.baro_noise);
            let pressure = atmosphere::pressure(measured);
            BaroSample {
                pressure: pressure / 100.0,
                pressure_altitude: atmosphere::pressure_altitude(pressure),
                temperature: atmosphere::temperature(altitude) - 273.15,
            }
        });
        ImuSample {
            time: truth.time,
            accel,
            gyro,
            mag,
            baro,
        }
    }

    /// Measures a GPS fix when one is due, and returns the fix whose latency has elapsed.
    pub fn sample_gps(&mut self, truth: &Truth, dt: f64) -> Option<GpsSample> {
        if self.gps_schedule.due(truth.time) {
            let c = &self.config;
            let error = if c.gps_correlation_time > 0.0 {
                // a receiver's error: a first-order Gauss-Markov bias, started from its
                // stationary distribution, plus a small white part
                let (bh, bv) = c.gps_bias_sigma();
                let a = (-(1.0 / c.gps_rate) / c.gps_correlation_time).exp();
                let q = (1.0 - a * a).sqrt();
                let draw = Vector3::new(
                    self.gps_rng.scalar(1.0),
                    self.gps_rng.scalar(1.0),
                    self.gps_rng.scalar(1.0),
                );
                let sigma = Vector3::new(bh, bh, bv);
                let bias = match self.gps_bias {
                    None => draw.component_mul(&sigma),
                    Some(b) => b * a + draw.component_mul(&sigma) * q,
                };
                self.gps_bias = Some(bias);
                bias + Vector3::new(
                    self.gps_rng.scalar(c.gps_horizontal_white),
                    self.gps_rng.scalar(c.gps_horizontal_white),
                    self.gps_rng.scalar(c.gps_vertical_white),
                )
            } else {
                Vector3::new(
                    self.gps_rng.scalar(c.gps_horizontal_noise),
                    self.gps_rng.scalar(c.gps_horizontal_noise),
                    self.gps_rng.scalar(c.gps_vertical_noise),
                )
            };
            let velocity = truth.velocity + self.gps_rng.vector(c.gps_velocity_noise);
            self.gps_pending.push_back(GpsSample {
                time: truth.time,
                position: c.home.offset(&(truth.position + error)),
                velocity,
                eph: c.gps_horizontal_noise.max(0.01),
                epv: c.gps_vertical_noise.max(0.01),
                satellites: c.satellites,
            });
        }
        let latency = self.config.gps_latency;
        match self.gps_pending.front() {
            Some(s) if s.time + latency <= truth.time + dt * 1e-3 => self.gps_pending.pop_front(),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn at_rest(time: f64) -> Truth {
        Truth {
            time,
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::from_euler_angles(0.1, -0.2, 1.0),
            body_rates: Vector3::zeros(),
            specific_force: Vector3::new(0.0, 0.0, -9.81),
        }
    }

    #[test]
    fn magnetometer_norm_is_the_earth_field() {
        let mut s = SensorSuite::new(SensorConfig::default().noiseless(), 1);
        let field = Vector3::from(SensorConfig::default().earth_field).norm();
        let m = s.sample_imu(&at_rest(0.0)).mag.unwrap();
        assert!((m.norm() - field).abs() < 1e-12);
    }

    #[test]
    fn rates_follow_the_configuration() {
        let mut s = SensorSuite::new(SensorConfig::default(), 1);
        let (mut mags, mut baros, mut gps) = (0, 0, 0);
        for k in 0..2500 {
            let t = k as f64 * 0.004;
            let imu = s.sample_imu(&at_rest(t));
            mags += imu.mag.is_some() as u32;
            baros += imu.baro.is_some() as u32;
            gps += s.sample_gps(&at_rest(t), 0.004).is_some() as u32;
        }
        assert_eq!((mags, baros, gps), (500, 500, 100));
    }

    #[test]
    fn noise_has_the_configured_sigma_and_the_seed_decides_it() {
        let cfg = SensorConfig {
            accel_bias: 0.0,
            ..SensorConfig::default()
        };
        let mut s = SensorSuite::new(cfg.clone(), 9);
        let n = 20_000;
        let mut sum2 = 0.0;
        for k in 0..n {
            let a = s.sample_imu(&at_rest(k as f64 * 0.004)).accel;
            sum2 += (a.x - 0.0).powi(2);
        }
        let sigma = (sum2 / n as f64).sqrt();
        assert!((sigma - 0.05).abs() < 0.002, "{sigma}");
        let first = |seed| {
            SensorSuite::new(cfg.clone(), seed)
                .sample_imu(&at_rest(0.0))
                .accel
        };
        assert_eq!(first(3), first(3));
        assert_ne!(first(3), first(4));
    }

    #[test]
    fn gps_latency_delays_delivery() {
        let cfg = SensorConfig {
            gps_latency: 0.1,
            ..SensorConfig::default().noiseless()
        };
        let mut s = SensorSuite::new(cfg, 1);
        let mut first = None;
        for k in 0..100 {
            let t = k as f64 * 0.004;
            if let Some(g) = s.sample_gps(&at_rest(t), 0.004) {
                first = Some((t, g.time));
                break;
            }
        }
        let (delivered, measured) = first.unwrap();
        assert_eq!(measured, 0.0);
        assert!((delivered - 0.1).abs() < 0.0041, "{delivered}");
    }
}
