//! Position and velocity from the accelerometer, GPS and barometer: a Kalman filter per world
//! axis with state [position, velocity, accelerometer bias], predicted with the rotated specific
//! force and corrected by GPS position and velocity (NED) and barometric height (down).
//!
//! GPS latency: a fix is stamped with the time it was measured. Its innovation is taken against
//! the estimate buffered at that time and the correction applied to the present state, so a
//! late fix does not drag the estimate back in time.

use nalgebra::{Matrix3, Vector3};
use std::collections::VecDeque;

#[derive(Clone, Debug, PartialEq)]
pub struct PositionNoise {
    /// Acceleration process noise density, m²/s³ (what the model does not know: attitude
    /// error through g, vibration).
    pub accel: f64,
    /// Accelerometer-bias random walk density, m²/s⁵.
    pub accel_bias: f64,
    /// GPS velocity σ, m/s.
    pub gps_velocity: f64,
    /// Least GPS position σ the filter assumes, whatever eph says (PX4's EKF2_GPS_P_NOISE): the
    /// filter then leans on the inertial prediction and averages GPS noise longer, m.
    pub gps_position_min: f64,
    /// Barometric height σ, m.
    pub baro: f64,
}

impl Default for PositionNoise {
    fn default() -> Self {
        Self {
            accel: 0.01,
            accel_bias: 1e-5,
            gps_velocity: 0.15,
            gps_position_min: 0.5,
            baro: 0.12,
        }
    }
}

/// One axis: x = [p, v, b], the accelerometer reads a + b.
#[derive(Clone, Debug)]
struct Axis {
    x: Vector3<f64>,
    p: Matrix3<f64>,
}

impl Axis {
    fn new(position_var: f64) -> Self {
        Self {
            x: Vector3::zeros(),
            p: Matrix3::from_diagonal(&Vector3::new(position_var, 1.0, 0.01)),
        }
    }

    fn predict(&mut self, accel: f64, dt: f64, noise: &PositionNoise, at_rest: bool) {
        let f = Matrix3::new(1.0, dt, -0.5 * dt * dt, 0.0, 1.0, -dt, 0.0, 0.0, 1.0);
        let a = accel - self.x[2];
        self.x[0] += self.x[1] * dt + 0.5 * a * dt * dt;
        self.x[1] += a * dt;
        // white acceleration noise through (dt²/2, dt), bias random walk
        // at rest nothing moves the vehicle: hardly any process noise, so every fix averages in
        let rest = if at_rest { 1e-4 } else { 1.0 };
        let (q, bias_walk) = (noise.accel * rest, noise.accel_bias * rest);
        let qm = Matrix3::new(
            q * dt.powi(3) / 3.0,
            q * dt * dt / 2.0,
            0.0,
            q * dt * dt / 2.0,
            q * dt,
            0.0,
            0.0,
            0.0,
            bias_walk * dt,
        );
        self.p = f * self.p * f.transpose() + qm;
    }

    /// Scalar update of state component `k` with `innovation` and variance `r`; returns the
    /// normalised innovation squared (for gating and health).
    fn correct(&mut self, k: usize, innovation: f64, r: f64) -> f64 {
        let s = self.p[(k, k)] + r;
        let gain = self.p.column(k) / s;
        self.x += gain * innovation;
        let h_row = self.p.row(k).into_owned();
        self.p -= gain * h_row;
        self.p = (self.p + self.p.transpose()) * 0.5;
        innovation * innovation / s
    }
}

/// Past estimates for the delayed GPS fusion.
#[derive(Clone, Copy, Debug)]
struct Snapshot {
    time_us: u64,
    position: Vector3<f64>,
    velocity: Vector3<f64>,
}

#[derive(Clone, Debug)]
pub struct PositionFilter {
    pub noise: PositionNoise,
    axes: [Axis; 3],
    history: VecDeque<Snapshot>,
    /// GPS fixes fused so far.
    pub gps_fused: u64,
    /// GPS fixes refused by the innovation gate.
    pub gps_rejected: u64,
    pub baro_fused: u64,
    /// The vehicle rests on the ground (set by the estimator each sample).
    pub at_rest: bool,
    /// The last GPS fix's horizontal test ratio: its position innovation squared over the
    /// innovation variance, north plus east (about 2 or less for a consistent filter).
    pub gps_test_ratio: f64,
}

impl PositionFilter {
    pub fn new(noise: PositionNoise) -> Self {
        Self {
            noise,
            axes: [Axis::new(100.0), Axis::new(100.0), Axis::new(1.0)],
            history: VecDeque::with_capacity(256),
            gps_fused: 0,
            gps_rejected: 0,
            baro_fused: 0,
            at_rest: false,
            gps_test_ratio: 0.0,
        }
    }

    pub fn position(&self) -> Vector3<f64> {
        Vector3::new(self.axes[0].x[0], self.axes[1].x[0], self.axes[2].x[0])
    }

    pub fn velocity(&self) -> Vector3<f64> {
        Vector3::new(self.axes[0].x[1], self.axes[1].x[1], self.axes[2].x[1])
    }

    /// Accelerometer bias in world axes, m/s².
    pub fn accel_bias(&self) -> Vector3<f64> {
        Vector3::new(self.axes[0].x[2], self.axes[1].x[2], self.axes[2].x[2])
    }

    /// Position variance per axis, m².
    pub fn position_variance(&self) -> Vector3<f64> {
        Vector3::new(
            self.axes[0].p[(0, 0)],
            self.axes[1].p[(0, 0)],
            self.axes[2].p[(0, 0)],
        )
    }

    /// Places the estimate at `position` at rest (the first GPS fix).
    pub fn reset(&mut self, position: Vector3<f64>, horizontal_var: f64, vertical_var: f64) {
        for (i, axis) in self.axes.iter_mut().enumerate() {
            axis.x = Vector3::new(position[i], 0.0, 0.0);
            let var = if i < 2 { horizontal_var } else { vertical_var };
            axis.p = Matrix3::from_diagonal(&Vector3::new(var, 0.25, 0.01));
        }
        self.history.clear();
    }

    /// Moves the horizontal position (and the height when `altitude`) to a GPS fix with its
    /// variance, keeping the velocity: after the fixes were refused for long (a GPS jump the
    /// estimate will not follow otherwise), as EKF2 resets to GPS.
    pub fn reset_to_gps(&mut self, position: &Vector3<f64>, eph: f64, epv: f64, altitude: bool) {
        let (eph, epv) = (
            eph.max(self.noise.gps_position_min),
            epv.max(self.noise.gps_position_min),
        );
        for i in 0..3 {
            if i == 2 && !altitude {
                continue;
            }
            let axis = &mut self.axes[i];
            axis.x[0] = position[i];
            let var = if i < 2 { eph * eph } else { epv * epv };
            // the old position's correlations with velocity and bias say nothing about the new one
            axis.p[(0, 0)] = var;
            axis.p[(0, 1)] = 0.0;
            axis.p[(1, 0)] = 0.0;
            axis.p[(0, 2)] = 0.0;
            axis.p[(2, 0)] = 0.0;
        }
        self.history.clear();
    }

    /// Predicts with the world acceleration `accel` (R·f + g, NED, m/s²) over `dt`.
    pub fn predict(&mut self, time_us: u64, accel: &Vector3<f64>, dt: f64) {
        for i in 0..3 {
            self.axes[i].predict(accel[i], dt, &self.noise, self.at_rest);
        }
        self.history.push_back(Snapshot {
            time_us,
            position: self.position(),
            velocity: self.velocity(),
        });
        // keep one second
        while self
            .history
            .front()
            .is_some_and(|s| s.time_us.saturating_add(1_000_000) < time_us)
        {
            self.history.pop_front();
        }
    }

    fn at(&self, time_us: u64) -> (Vector3<f64>, Vector3<f64>) {
        match self.history.iter().rev().find(|s| s.time_us <= time_us) {
            Some(s) => (s.position, s.velocity),
            None => (self.position(), self.velocity()),
        }
    }

    /// Fuses a GPS fix measured at `time_us`: NED position with σ `eph`/`epv`, NED velocity.
    /// Fixes whose innovation is beyond 5σ are refused (counted), unless the filter has not
    /// converged yet.
    pub fn fuse_gps(
        &mut self,
        time_us: u64,
        position: &Vector3<f64>,
        velocity: &Vector3<f64>,
        eph: f64,
        epv: f64,
        use_altitude: bool,
    ) -> bool {
        let (p_then, v_then) = self.at(time_us);
        let (eph, epv) = (
            eph.max(self.noise.gps_position_min),
            epv.max(self.noise.gps_position_min),
        );
        let r_pos = [eph * eph, eph * eph, epv * epv];
        let gate = self.gps_fused > 10;
        self.gps_test_ratio = (0..2)
            .map(|i| (position[i] - p_then[i]).powi(2) / (self.axes[i].p[(0, 0)] + r_pos[i]))
            .sum::<f64>();
        for i in 0..3 {
            let s = self.axes[i].p[(0, 0)] + r_pos[i];
            let innovation = position[i] - p_then[i];
            if gate && innovation * innovation / s > 25.0 && (i < 2 || use_altitude) {
                self.gps_rejected += 1;
                return false;
            }
        }
        for i in 0..3 {
            // sequential updates: the second innovation must see what the first one changed
            let before = self.axes[i].x;
            if i < 2 || use_altitude {
                self.axes[i].correct(0, position[i] - p_then[i], r_pos[i]);
            }
            let moved = self.axes[i].x - before;
            let r_vel = self.noise.gps_velocity.powi(2);
            self.axes[i].correct(1, velocity[i] - (v_then[i] + moved[1]), r_vel);
        }
        self.gps_fused += 1;
        true
    }

    /// Fuses "not moving" (the vehicle rests on the ground): velocity zero with σ `sigma`. Lets
    /// the filter average every GPS fix on the ground instead of following each one.
    pub fn fuse_zero_velocity(&mut self, sigma: f64) {
        for axis in &mut self.axes {
            let innovation = -axis.x[1];
            axis.correct(1, innovation, sigma * sigma);
        }
    }

    /// Fuses a barometric height as NED down `down` (m); returns the innovation (m).
    pub fn fuse_baro(&mut self, down: f64) -> f64 {
        let innovation = down - self.axes[2].x[0];
        self.axes[2].correct(0, innovation, self.noise.baro.powi(2));
        self.baro_fused += 1;
        innovation
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracks_a_constant_acceleration_with_noisy_gps() {
        let mut f = PositionFilter::new(PositionNoise::default());
        f.reset(Vector3::zeros(), 1.0, 1.0);
        let mut x = 0.0;
        let mut v = 0.0;
        let a = 0.5;
        let mut seed: u64 = 1;
        let mut noise = || {
            // a cheap uniform(−0.5, 0.5) sum, about N(0, 0.29²)
            let mut s = 0.0;
            for _ in 0..4 {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                s += (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            }
            s * 0.5
        };
        for k in 0..2500u64 {
            let dt = 0.004;
            x += v * dt + 0.5 * a * dt * dt;
            v += a * dt;
            // accelerometer with a 0.1 m/s² bias on the x axis
            f.predict(k * 4000, &Vector3::new(a + 0.1, 0.0, 0.0), dt);
            if k % 25 == 0 {
                f.fuse_gps(
                    k * 4000,
                    &Vector3::new(x + noise(), noise(), noise()),
                    &Vector3::new(v, 0.0, 0.0),
                    0.3,
                    0.5,
                    true,
                );
            }
        }
        assert!(
            (f.position().x - x).abs() < 0.3,
            "{} vs {x}",
            f.position().x
        );
        assert!((f.velocity().x - v).abs() < 0.1);
        assert!(
            (f.accel_bias().x - 0.1).abs() < 0.05,
            "bias {}",
            f.accel_bias().x
        );
    }

    #[test]
    fn a_late_fix_is_compared_with_the_estimate_of_its_time() {
        let mut f = PositionFilter::new(PositionNoise::default());
        f.reset(Vector3::zeros(), 0.01, 0.01);
        // moving north at 2 m/s, exactly known
        f.axes[0].x[1] = 2.0;
        for k in 0..50u64 {
            f.predict(k * 4000, &Vector3::zeros(), 0.004);
        }
        let now = f.position().x;
        // a perfect fix measured 100 ms ago says where we were then: no correction due
        let t_then = 49 * 4000 - 100_000;
        let (p_then, _) = f.at(t_then);
        f.fuse_gps(
            t_then,
            &Vector3::new(p_then.x, 0.0, 0.0),
            &Vector3::new(2.0, 0.0, 0.0),
            0.3,
            0.5,
            true,
        );
        assert!(
            (f.position().x - now).abs() < 1e-9,
            "moved by {}",
            f.position().x - now
        );
    }
}
