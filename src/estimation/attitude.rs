//! Attitude from gyro, accelerometer and magnetometer: a quaternion complementary filter
//! (Mahony) with gyro-bias estimation. The accelerometer corrects tilt only while it reads about
//! one g (minus the vehicle's own acceleration when known); the magnetometer corrects heading
//! only, so a disturbed field cannot tilt the estimate.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

#[derive(Clone, Debug, PartialEq)]
pub struct AttitudeGains {
    /// Proportional gain of the accelerometer correction, rad/s per rad.
    pub accel_p: f64,
    /// Proportional gain of the magnetometer (heading) correction.
    pub mag_p: f64,
    /// Integral gain: the gyro-bias estimate's speed.
    pub bias_i: f64,
    /// Magnetic declination, rad (east positive).
    pub declination: f64,
}

impl Default for AttitudeGains {
    fn default() -> Self {
        Self {
            accel_p: 0.4,
            mag_p: 0.3,
            bias_i: 0.02,
            declination: 3.0f64.to_radians(),
        }
    }
}

#[derive(Clone, Debug)]
pub struct AttitudeFilter {
    pub gains: AttitudeGains,
    attitude: UnitQuaternion<f64>,
    gyro_bias: Vector3<f64>,
    initialised: bool,
    last_mag: Option<Vector3<f64>>,
    /// IMU samples since initialisation.
    pub samples: u64,
    waited: u64,
    /// The last sample's tilt innovation (measured × expected gravity direction, body, about
    /// the angle in rad), None when the accelerometer gate left it out.
    pub tilt_innovation: Option<Vector3<f64>>,
    /// The last magnetometer sample's heading innovation: the angle from the horizontal field as
    /// the estimate puts it in the world to north plus the declination, rad; None without one.
    pub heading_innovation: Option<f64>,
}

/// IMU samples to wait for a first magnetometer sample before starting without one.
const WAIT_FOR_MAG_SAMPLES: u64 = 500;

impl AttitudeFilter {
    pub fn new(gains: AttitudeGains) -> Self {
        Self {
            gains,
            attitude: UnitQuaternion::identity(),
            gyro_bias: Vector3::zeros(),
            initialised: false,
            last_mag: None,
            samples: 0,
            waited: 0,
            tilt_innovation: None,
            heading_innovation: None,
        }
    }

    pub fn attitude(&self) -> UnitQuaternion<f64> {
        self.attitude
    }

    pub fn gyro_bias(&self) -> Vector3<f64> {
        self.gyro_bias
    }

    pub fn initialised(&self) -> bool {
        self.initialised
    }

    /// At rest the gyro reads its bias: learn it with a 1 s time constant (the in-flight
    /// integral alone takes tens of seconds, and a bias left over tilts the estimate).
    pub fn learn_bias_at_rest(&mut self, gyro: &Vector3<f64>, dt: f64) {
        let alpha = (dt / 1.0).clamp(0.0, 1.0);
        self.gyro_bias += (gyro - self.gyro_bias) * alpha;
    }

    /// Tilt from the specific force at rest, heading from the magnetometer.
    fn initialise(&mut self, accel: &Vector3<f64>, mag: &Vector3<f64>) {
        let roll = (-accel.y).atan2(-accel.z);
        let pitch = accel
            .x
            .atan2((accel.y * accel.y + accel.z * accel.z).sqrt());
        let tilt = UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
        let m = tilt * mag;
        let yaw = (-m.y).atan2(m.x) + self.gains.declination;
        self.attitude = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        self.initialised = true;
    }

    /// One IMU sample: `gyro` rad/s, `accel` specific force m/s² (body FRD), `mag` gauss when a
    /// new one came, `accel_world` the vehicle's own acceleration (NED, m/s²) if known.
    pub fn update(
        &mut self,
        gyro: &Vector3<f64>,
        accel: &Vector3<f64>,
        mag: Option<&Vector3<f64>>,
        accel_world: &Vector3<f64>,
        gravity: f64,
        dt: f64,
    ) {
        if let Some(m) = mag {
            self.last_mag = Some(*m);
        }
        self.tilt_innovation = None;
        self.heading_innovation = None;
        if !self.initialised {
            self.waited += 1;
            match self.last_mag {
                Some(m) => self.initialise(accel, &m),
                // no magnetometer at all: level from the accelerometer, heading north (unknown)
                None if self.waited > WAIT_FOR_MAG_SAMPLES => {
                    self.initialise(accel, &Vector3::new(1.0, 0.0, 0.0));
                    self.attitude = {
                        let (r, p, _) = self.attitude.euler_angles();
                        UnitQuaternion::from_euler_angles(r, p, 0.0)
                    };
                }
                None => {}
            }
            return;
        }
        self.samples += 1;
        let q = self.attitude;
        let mut correction = Vector3::zeros();
        // gravity: the measured specific force against the expected R^T(a − g)
        let expected = q.inverse() * (accel_world - Vector3::new(0.0, 0.0, gravity));
        let (na, ne) = (accel.norm(), expected.norm());
        if na > 1e-3 && ne > 1e-3 && (na - ne).abs() < 0.25 * gravity {
            // ω = k (u_meas × u_est) turns the estimate toward the measurement
            let innovation = (accel / na).cross(&(expected / ne));
            self.tilt_innovation = Some(innovation);
            correction += innovation * self.gains.accel_p;
        }
        if let Some(m) = mag {
            // heading only: compare the horizontal field direction in the world with north+declination
            let mw = q * m;
            let h = Vector3::new(mw.x, mw.y, 0.0);
            if h.norm() > 1e-6 {
                let h = h / h.norm();
                let reference = Vector3::new(
                    self.gains.declination.cos(),
                    self.gains.declination.sin(),
                    0.0,
                );
                let err_world = Vector3::new(0.0, 0.0, h.cross(&reference).z);
                self.heading_innovation = Some(err_world.z.atan2(h.dot(&reference)));
                correction += q.inverse() * err_world * self.gains.mag_p;
            }
        }
        // the bias integrates the correction (the gyro reads rate + bias)
        self.gyro_bias -= correction * self.gains.bias_i / self.gains.accel_p.max(1e-6) * dt;
        let bias_limit = 0.2;
        self.gyro_bias = self.gyro_bias.map(|b| b.clamp(-bias_limit, bias_limit));
        let rate = gyro - self.gyro_bias + correction;
        let dq = Quaternion::from_parts(0.0, rate) * 0.5;
        let next = q.quaternion() + q.quaternion() * dq * dt;
        self.attitude = UnitQuaternion::from_quaternion(next);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at_rest(q: &UnitQuaternion<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let accel = q.inverse() * Vector3::new(0.0, 0.0, -9.81);
        let decl: f64 = 3.0f64.to_radians();
        let field = Vector3::new(0.48 * 0.45 * decl.cos(), 0.48 * 0.45 * decl.sin(), 0.43);
        (accel, q.inverse() * field)
    }

    #[test]
    fn initialises_from_accel_and_mag() {
        let truth = UnitQuaternion::from_euler_angles(0.1, -0.2, 2.5);
        let (a, m) = at_rest(&truth);
        let mut f = AttitudeFilter::new(AttitudeGains::default());
        f.update(
            &Vector3::zeros(),
            &a,
            Some(&m),
            &Vector3::zeros(),
            9.81,
            0.004,
        );
        assert!(f.attitude().angle_to(&truth) < 1e-9);
    }

    #[test]
    fn converges_and_learns_the_gyro_bias() {
        let truth = UnitQuaternion::from_euler_angles(0.05, 0.02, -1.0);
        let (a, m) = at_rest(&truth);
        let mut f = AttitudeFilter::new(AttitudeGains::default());
        // start 0.3 rad off in heading and tilted
        f.update(
            &Vector3::zeros(),
            &a,
            Some(&m),
            &Vector3::zeros(),
            9.81,
            0.004,
        );
        f.attitude = UnitQuaternion::from_euler_angles(0.2, -0.1, -0.7);
        let bias = Vector3::new(0.01, -0.008, 0.005);
        for k in 0..250 * 120 {
            let mag = (k % 5 == 0).then_some(&m);
            f.update(&bias, &a, mag, &Vector3::zeros(), 9.81, 0.004);
        }
        assert!(
            f.attitude().angle_to(&truth) < 0.01,
            "error {}",
            f.attitude().angle_to(&truth)
        );
        assert!(
            (f.gyro_bias() - bias).norm() < 1e-3,
            "bias {}",
            f.gyro_bias()
        );
    }
}
