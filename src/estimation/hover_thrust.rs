//! The hover-thrust estimator, after PX4's `mc_hover_thrust_estimator`: a one-state Kalman
//! filter on the thrust that carries the weight, from the vertical acceleration and the
//! collective the controller commanded.
//!
//! State: the hover thrust h, normalised by the vehicle model's maximum thrust
//! (T_max = 4·b·Ω_max², PX4's MPC_THR_HOVER units). Model: h is a random walk,
//! ḣ = w, E[w²] = HTE_HT_NOISE² per second. Measurement: the upward acceleration
//! a_up = g·(t/h − 1) + v, where t is the commanded collective's vertical part in the same units
//! (t = T·cos(tilt)/T_max, lagged by the model's motor time constant) and v the acceleration
//! noise, whose variance the filter learns from its innovations (as PX4's does). Linearised,
//! H = ∂a_up/∂h = −g·t/h²; K = P·H/(H²P + R); an innovation beyond HTE_ACC_GATE standard
//! deviations is not fused (it still raises the noise estimate, so that a real change gets in).
//!
//! A thrust-coefficient or mass error of the model shows as a hover thrust away from
//! m·g/T_max; the controllers scale their thrust by h·T_max/(m·g), so the error leaves no
//! steady offset.

/// HTE_* parameters in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HoverThrustConfig {
    /// HTE_HT_NOISE: random-walk σ of the hover thrust, normalised thrust per √s.
    pub process_noise: f64,
    /// HTE_HT_ERR_INIT: initial σ of the hover thrust, normalised thrust.
    pub initial_error: f64,
    /// HTE_ACC_GATE: innovation gate, standard deviations.
    pub gate: f64,
    /// HTE_VXY_THR, HTE_VZ_THR: above these speeds (m/s) drag spoils the model: no fusion.
    pub max_horizontal_speed: f64,
    pub max_vertical_speed: f64,
    pub gravity: f64,
}

impl Default for HoverThrustConfig {
    fn default() -> Self {
        Self {
            process_noise: 0.0036,
            initial_error: 0.1,
            gate: 3.0,
            max_horizontal_speed: 10.0,
            max_vertical_speed: 2.0,
            gravity: 9.81,
        }
    }
}

/// Limits of the estimate (normalised thrust), as PX4's.
pub const HOVER_THRUST_MIN: f64 = 0.05;
pub const HOVER_THRUST_MAX: f64 = 0.95;
/// Bounds and time constant of the learnt acceleration noise variance (m²/s⁴, s).
const ACC_VAR_MIN: f64 = 0.01;
const ACC_VAR_MAX: f64 = 100.0;
const ACC_VAR_INITIAL: f64 = 5.0;
const ACC_VAR_TIME_CONSTANT: f64 = 1.0;

/// What one fusion did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HoverThrustFusion {
    pub innovation: f64,
    /// innovation² / (gate² · S); above 1 the sample was not fused.
    pub test_ratio: f64,
    pub fused: bool,
}

#[derive(Clone, Debug)]
pub struct HoverThrustEstimator {
    pub config: HoverThrustConfig,
    hover: f64,
    variance: f64,
    acc_variance: f64,
    /// Samples fused since the last reset.
    pub fused: u64,
}

impl HoverThrustEstimator {
    /// Starts at `hover` (normalised thrust) with σ = HTE_HT_ERR_INIT.
    pub fn new(config: HoverThrustConfig, hover: f64) -> Self {
        Self {
            config,
            hover: hover.clamp(HOVER_THRUST_MIN, HOVER_THRUST_MAX),
            variance: config.initial_error.powi(2),
            acc_variance: ACC_VAR_INITIAL,
            fused: 0,
        }
    }

    /// Back to `hover` with the initial uncertainty.
    pub fn reset(&mut self, hover: f64) {
        *self = Self::new(self.config, hover);
    }

    /// The hover thrust, normalised by the model's maximum thrust.
    pub fn hover_thrust(&self) -> f64 {
        self.hover
    }

    /// Its standard deviation.
    pub fn sigma(&self) -> f64 {
        self.variance.sqrt()
    }

    /// The learnt acceleration noise σ, m/s².
    pub fn acceleration_sigma(&self) -> f64 {
        self.acc_variance.sqrt()
    }

    /// Grows the uncertainty over `dt` seconds.
    pub fn predict(&mut self, dt: f64) {
        if dt > 0.0 && dt.is_finite() {
            self.variance = (self.variance + self.config.process_noise.powi(2) * dt)
                .min(self.config.initial_error.powi(2).max(1e-6) * 4.0);
        }
    }

    /// Whether the motion allows a fusion (drag small against the thrust).
    pub fn in_envelope(&self, horizontal_speed: f64, vertical_speed: f64) -> bool {
        horizontal_speed < self.config.max_horizontal_speed
            && vertical_speed.abs() < self.config.max_vertical_speed
    }

    /// Fuses one upward acceleration `acc_up` (m/s²) against the vertical normalised thrust
    /// `thrust` that produced it, `dt` s after the last.
    pub fn fuse(&mut self, acc_up: f64, thrust: f64, dt: f64) -> Option<HoverThrustFusion> {
        if !(acc_up.is_finite() && thrust.is_finite()) || thrust <= 0.0 {
            return None;
        }
        let g = self.config.gravity;
        let h = self.hover;
        let predicted = g * (thrust / h - 1.0);
        let jacobian = -g * thrust / (h * h);
        let innovation = acc_up - predicted;
        let hph = jacobian * jacobian * self.variance;
        let s = hph + self.acc_variance;
        let test_ratio = innovation * innovation / (self.config.gate.powi(2) * s);
        // the acceleration noise, learnt from what the state's uncertainty does not explain
        let alpha = (dt / ACC_VAR_TIME_CONSTANT).clamp(0.0, 1.0);
        let residual = (innovation * innovation - hph).max(0.0);
        self.acc_variance = (self.acc_variance + alpha * (residual - self.acc_variance))
            .clamp(ACC_VAR_MIN, ACC_VAR_MAX);
        let fused = test_ratio <= 1.0;
        if fused {
            let gain = self.variance * jacobian / s;
            self.hover = (h + gain * innovation).clamp(HOVER_THRUST_MIN, HOVER_THRUST_MAX);
            self.variance = ((1.0 - gain * jacobian) * self.variance).max(1e-10);
            self.fused += 1;
        }
        Some(HoverThrustFusion {
            innovation,
            test_ratio,
            fused,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic N(0, σ²) samples (xorshift and Box-Muller), no dependency.
    struct Noise(u64, f64);

    impl Noise {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn sample(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            self.1 * (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    /// A vertical point mass whose rotors give `efficiency` of the commanded thrust, held at
    /// hover by a controller that trusts the estimate.
    fn converge(efficiency: f64, seconds: f64) -> (HoverThrustEstimator, f64) {
        let model_hover = 0.32;
        let mut e = HoverThrustEstimator::new(HoverThrustConfig::default(), model_hover);
        let mut noise = Noise(0x9e37_79b9_7f4a_7c15, 0.3);
        let dt = 0.004;
        let mut t = 0.0;
        while t < seconds {
            // the controller's command: hover by the estimate, plus a small excitation
            let thrust = e.hover_thrust() * (1.0 + 0.05 * (3.0 * t).sin());
            let acc = 9.81 * (thrust * efficiency / model_hover - 1.0) + noise.sample();
            e.predict(dt);
            e.fuse(acc, thrust, dt);
            t += dt;
        }
        let truth = model_hover / efficiency;
        (e, truth)
    }

    #[test]
    fn converges_to_the_hover_thrust_of_a_35_percent_thrust_error_within_two_seconds() {
        for efficiency in [0.65, 1.35, 1.0] {
            let (e, truth) = converge(efficiency, 2.0);
            let err = (e.hover_thrust() - truth).abs() / truth;
            assert!(
                err < 0.02,
                "efficiency {efficiency}: {} vs {truth}",
                e.hover_thrust()
            );
            assert!(e.sigma() < 0.02);
        }
    }

    #[test]
    fn gates_an_outlier_and_stays_bounded() {
        let mut e = HoverThrustEstimator::new(HoverThrustConfig::default(), 0.5);
        for _ in 0..500 {
            e.predict(0.004);
            e.fuse(0.0, 0.5, 0.004);
        }
        let before = e.hover_thrust();
        let f = e.fuse(80.0, 0.5, 0.004).unwrap();
        assert!(!f.fused && f.test_ratio > 1.0);
        assert_eq!(e.hover_thrust(), before);
        // nonsense in: nothing changes; the estimate never leaves its limits
        assert!(e.fuse(f64::NAN, 0.5, 0.004).is_none());
        assert!(e.fuse(0.0, 0.0, 0.004).is_none());
        for _ in 0..20_000 {
            e.predict(0.004);
            e.fuse(-9.81, 0.9, 0.004);
        }
        assert!(e.hover_thrust() <= HOVER_THRUST_MAX);
    }

    #[test]
    fn fuses_only_in_its_speed_envelope() {
        let e = HoverThrustEstimator::new(HoverThrustConfig::default(), 0.5);
        assert!(e.in_envelope(3.0, 1.0));
        assert!(!e.in_envelope(3.0, -2.5));
        assert!(!e.in_envelope(11.0, 0.0));
    }
}
