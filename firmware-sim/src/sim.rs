//! The simulation without I/O: plant, sensors and scenario on one simulated clock.
//!
//! One call to [`Simulator::advance`] is one sensor period; the HIL shell sends what
//! [`Simulator::sample`] measures and feeds back what the autopilot commands. The same
//! configuration and the same commands give the same run, bit for bit.
//!
//! The IMU measures as real IMUs do: the accelerometer reports the mean specific force over
//! the sensor period (Δv / Δt from the integrator, as an anti-alias filter gives) and the gyro
//! the mean body rate (Δθ / Δt), before noise and bias. [`Simulator::hold`] moves the clock by
//! one period with the vehicle held where it is (before the autopilot's first answer).

use kestrel::model::dynamics::RigidBodyState;
use kestrel::model::Vehicle;
use nalgebra::{UnitQuaternion, Vector3, Vector4};

use crate::dynamics::{Disturbance, Plant, PlantState, StepIntegrals};
use crate::scenario::{Environment, Event, EventKind, InitialRotors, Scenario, TurbulenceModel};
use crate::sensors::{GpsSample, ImuSample, SensorConfig, SensorSuite, Truth};

/// Everything a run is made of.
#[derive(Clone, Debug)]
pub struct SimConfig {
    pub vehicle: Vehicle,
    pub sensors: SensorConfig,
    pub seed: u64,
    /// HIL_SENSOR rate, Hz (the autopilot's loop rate in lockstep).
    pub sensor_rate: f64,
    /// RK4 steps per sensor period.
    pub physics_substeps: u32,
    pub scenario: Scenario,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            vehicle: Vehicle::draganflyer(),
            sensors: SensorConfig::default(),
            seed: 1,
            sensor_rate: 250.0,
            physics_substeps: 4,
            scenario: Scenario::default(),
        }
    }
}

/// What the sensors produced for one period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorOutputs {
    pub imu: ImuSample,
    pub gps: Option<GpsSample>,
}

/// The true state at one instant, for logs, ground truth and tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthRecord {
    /// Simulated time, µs.
    pub time_us: u64,
    /// World NED, m.
    pub position: Vector3<f64>,
    /// World NED, m/s.
    pub velocity: Vector3<f64>,
    /// World NED, m/s².
    pub acceleration: Vector3<f64>,
    pub attitude: UnitQuaternion<f64>,
    pub body_rates: Vector3<f64>,
    pub rotor_speed: Vector4<f64>,
    pub wind: Vector3<f64>,
    pub landed: bool,
}

pub struct Simulator {
    pub plant: Plant,
    pub sensors: SensorSuite,
    environment: Environment,
    events: Vec<Event>,
    next_event: usize,
    time_us: u64,
    period_us: u64,
    substeps: u32,
    /// RK4 steps taken.
    pub physics_steps: u64,
    last_specific_force: Vector3<f64>,
    last_acceleration: Vector3<f64>,
    /// Mean specific force (body FRD) and body rate over the last period: what the IMU measures.
    mean_specific_force: Vector3<f64>,
    mean_body_rates: Vector3<f64>,
    /// The clock moved with the vehicle held still (see [`Simulator::hold`]).
    held: bool,
    turbulence: Turbulence,
}

/// Dryden's low-altitude scales (MIL-F-8785C, MIL-HDBK-1797) at height `h_m`: (σ_u/σ_w,
/// L_u = L_v, L_w) with the lengths in metres.
pub fn dryden_scales(h_m: f64) -> (f64, f64, f64) {
    let h_ft = h_m / 0.3048;
    let k = 0.177 + 0.000823 * h_ft;
    (1.0 / k.powf(0.4), h_ft / k.powf(1.2) * 0.3048, h_m)
}

/// Seeded turbulence, from its own stream of the seed.
struct Turbulence {
    model: TurbulenceModel,
    sigma: f64,
    time_constant: f64,
    altitude: f64,
    rng: rand_chacha::ChaCha8Rng,
    /// Dryden: u, and (z, ż) of the second-order v and w filters, in the wind frame.
    u: f64,
    v: [f64; 2],
    w: [f64; 2],
}

impl Turbulence {
    fn new(scenario: &Scenario, seed: u64) -> Self {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(6);
        Self {
            model: scenario.turbulence_model,
            sigma: scenario.turbulence,
            time_constant: scenario.turbulence_time_constant,
            altitude: scenario.turbulence_altitude,
            rng,
            u: 0.0,
            v: [0.0; 2],
            w: [0.0; 2],
        }
    }

    /// The turbulence velocity (world NED, m/s) one step of `dt` after `current`, with the
    /// steady wind `steady` carrying it (Dryden).
    fn step(&mut self, current: Vector3<f64>, steady: Vector3<f64>, dt: f64) -> Vector3<f64> {
        use rand_distr::{Distribution, StandardNormal};
        if self.sigma == 0.0 {
            return Vector3::zeros();
        }
        let mut n = || -> f64 { StandardNormal.sample(&mut self.rng) };
        match self.model {
            TurbulenceModel::GaussMarkov => {
                let a = (-dt / self.time_constant).exp();
                let noise = Vector3::new(n(), n(), n());
                current * a + noise * (self.sigma * (1.0 - a * a).sqrt())
            }
            TurbulenceModel::Dryden => {
                let (ratio, l_uv, l_w) = dryden_scales(self.altitude);
                let (sigma_w, sigma_uv) = (self.sigma, self.sigma * ratio);
                // frozen turbulence passing at the wind speed (at least 1 m/s)
                let horizontal = Vector3::new(steady.x, steady.y, 0.0);
                let speed = steady.norm().max(1.0);
                // u: first order, exact (a Gauss-Markov process of σ_u and τ = L_u / V)
                let a = (-dt * speed / l_uv).exp();
                self.u = self.u * a + sigma_uv * (1.0 - a * a).sqrt() * n();
                // v, w: σ √(L/(πV)) (1 + √3 τ s) / (1 + τ s)² on white noise of unit
                // intensity (×√π: Dryden's spectra are one-sided in ω)
                let second = |state: &mut [f64; 2], sigma: f64, l: f64, noise: f64| -> f64 {
                    let tau = l / speed;
                    let eta = noise / dt.sqrt();
                    let [z, zd] = *state;
                    let zdd = (eta - z - 2.0 * tau * zd) / (tau * tau);
                    *state = [z + dt * zd, zd + dt * zdd];
                    sigma * (l / speed).sqrt() * (z + 3f64.sqrt() * tau * zd)
                };
                let (nv, nw) = (n(), n());
                let v = second(&mut self.v, sigma_uv, l_uv, nv);
                let w = second(&mut self.w, sigma_w, l_w, nw);
                let along = if horizontal.norm() > 1e-9 {
                    horizontal.normalize()
                } else {
                    Vector3::x()
                };
                let across = Vector3::z().cross(&along);
                along * self.u + across * v + Vector3::z() * w
            }
        }
    }
}

impl Simulator {
    pub fn new(config: SimConfig) -> Result<Self, String> {
        config.vehicle.validate().map_err(|e| e.to_string())?;
        config.sensors.validate()?;
        if !(config.sensor_rate.is_finite() && (100.0..=1000.0).contains(&config.sensor_rate)) {
            return Err(format!(
                "sensor rate {} Hz: must be in [100, 1000]",
                config.sensor_rate
            ));
        }
        let period_us = (1e6 / config.sensor_rate).round() as u64;
        if (period_us as f64 - 1e6 / config.sensor_rate).abs() > 1e-6 {
            return Err(format!(
                "sensor rate {} Hz: its period must be a whole number of µs",
                config.sensor_rate
            ));
        }
        if !(1..=100).contains(&config.physics_substeps) {
            return Err(format!(
                "physics substeps {}: must be in 1..=100",
                config.physics_substeps
            ));
        }
        let init = &config.scenario.initial;
        let attitude =
            UnitQuaternion::from_euler_angles(init.attitude[0], init.attitude[1], init.attitude[2]);
        let airborne = init.position[2] < 0.0;
        let rotor = match (init.rotors, airborne) {
            (InitialRotors::Hover, _) | (InitialRotors::Auto, true) => {
                config.vehicle.hover_rotor_speed()
            }
            _ => 0.0,
        };
        let state = PlantState {
            body: RigidBodyState {
                position: Vector3::from(init.position),
                velocity: attitude.inverse() * Vector3::from(init.velocity),
                attitude,
                body_rates: Vector3::from(init.body_rates),
            },
            rotor_speed: Vector4::repeat(rotor),
        };
        let mut plant = Plant::new(config.vehicle.clone(), state);
        plant.rotor_command = Vector4::repeat(rotor);
        let sensors = SensorSuite::new(config.sensors.clone(), config.seed);
        let mut sim = Self {
            plant,
            sensors,
            environment: Environment::new(Vector3::from(config.scenario.wind)),
            events: config.scenario.events.clone(),
            next_event: 0,
            time_us: 0,
            period_us,
            substeps: config.physics_substeps,
            physics_steps: 0,
            last_specific_force: Vector3::zeros(),
            last_acceleration: Vector3::zeros(),
            mean_specific_force: Vector3::zeros(),
            mean_body_rates: Vector3::zeros(),
            held: false,
            turbulence: Turbulence::new(&config.scenario, config.seed),
        };
        sim.last_specific_force = sim.plant.specific_force(&sim.disturbance(0.0));
        sim.last_acceleration = sim.acceleration();
        sim.mean_specific_force = sim.last_specific_force;
        sim.mean_body_rates = sim.plant.state.body.body_rates;
        Ok(sim)
    }

    pub fn time_us(&self) -> u64 {
        self.time_us
    }

    pub fn time(&self) -> f64 {
        self.time_us as f64 * 1e-6
    }

    pub fn period_us(&self) -> u64 {
        self.period_us
    }

    /// Commands the motors: `controls` in [0, 1] of the maximum rotor speed while `armed`,
    /// stopped otherwise.
    pub fn set_motors(&mut self, controls: &[f64; 4], armed: bool) {
        if armed {
            self.plant.command(controls);
        } else {
            self.plant.command(&[0.0; 4]);
        }
    }

    fn disturbance(&self, t: f64) -> Disturbance {
        Disturbance {
            wind: self.environment.wind(t),
            force: self.environment.force(t),
            torque: self.environment.torque(t),
        }
    }

    fn apply_due_events(&mut self, t: f64) {
        while let Some(event) = self.events.get(self.next_event) {
            if event.time > t + 1e-9 {
                break;
            }
            let event = event.clone();
            self.next_event += 1;
            let body = &mut self.plant.state.body;
            match event.kind {
                EventKind::WindStep { wind } => self.environment.set_wind(Vector3::from(wind)),
                EventKind::Gust { wind, duration } => {
                    self.environment
                        .add_gust(event.time, duration, Vector3::from(wind))
                }
                EventKind::VelocityKick { velocity } => {
                    body.velocity += body.attitude.inverse() * Vector3::from(velocity);
                    self.plant.landed = false;
                }
                EventKind::RateKick { body_rates } => {
                    body.body_rates += Vector3::from(body_rates);
                    self.plant.landed = false;
                }
                EventKind::ForceImpulse { force, duration } => {
                    self.environment
                        .add_force(event.time, duration, Vector3::from(force))
                }
                EventKind::TorqueImpulse { torque, duration } => {
                    self.environment
                        .add_torque(event.time, duration, Vector3::from(torque))
                }
                EventKind::MotorFailure { motor } => self.plant.rotor_efficiency[motor - 1] = 0.0,
                EventKind::MotorEfficiency { motor, efficiency } => {
                    self.plant.rotor_efficiency[motor - 1] = efficiency
                }
                EventKind::SetState {
                    position,
                    attitude,
                    velocity,
                    body_rates,
                } => {
                    let q =
                        UnitQuaternion::from_euler_angles(attitude[0], attitude[1], attitude[2]);
                    body.position = Vector3::from(position);
                    body.attitude = q;
                    body.velocity = q.inverse() * Vector3::from(velocity);
                    body.body_rates = Vector3::from(body_rates);
                    self.plant.landed = position[2] >= 0.0 && self.plant.landed;
                }
            }
        }
    }

    /// Steps the physics through one sensor period.
    pub fn advance(&mut self) {
        let period = self.period_us as f64 * 1e-6;
        self.environment.turbulence = self.turbulence.step(
            self.environment.turbulence,
            self.environment.steady_wind(),
            period,
        );
        let h_us = self.period_us as f64 / self.substeps as f64;
        let h = h_us * 1e-6;
        let mut integrals = StepIntegrals::default();
        for k in 0..self.substeps {
            let t = (self.time_us as f64 + h_us * k as f64) * 1e-6;
            self.apply_due_events(t);
            let d = self.disturbance(t);
            integrals += self.plant.step(h, &d);
            self.physics_steps += 1;
        }
        self.time_us += self.period_us;
        self.held = false;
        self.mean_specific_force = integrals.delta_velocity / period;
        self.mean_body_rates = integrals.delta_angle / period;
        let d = self.disturbance(self.time());
        self.last_specific_force = self.plant.specific_force(&d);
        self.last_acceleration = self.acceleration();
    }

    /// Moves the clock by one sensor period and nothing else: the vehicle is held where it is
    /// (no physics, no events, no turbulence), as if on a stand. Its sensors measure a vehicle
    /// at rest in its attitude: the accelerometer −g along world down, the gyro and GPS
    /// velocity zero. Used before the autopilot's first answer, so that its clock runs while a
    /// vehicle that starts in the air waits for it.
    pub fn hold(&mut self) {
        self.time_us += self.period_us;
        self.held = true;
        let attitude = self.plant.state.body.attitude;
        self.mean_specific_force =
            attitude.inverse() * Vector3::new(0.0, 0.0, -self.plant.vehicle.gravity);
        self.mean_body_rates = Vector3::zeros();
        self.last_specific_force = self.mean_specific_force;
        self.last_acceleration = self.acceleration();
    }

    /// World acceleration implied by the specific force: a = R f + g.
    fn acceleration(&self) -> Vector3<f64> {
        let g = Vector3::new(0.0, 0.0, self.plant.vehicle.gravity);
        self.plant.state.body.attitude * self.last_specific_force + g
    }

    /// What the sensors measure from: the IMU the period's means, the others the instant.
    fn sensor_truth(&self) -> Truth {
        let body = &self.plant.state.body;
        Truth {
            time: self.time(),
            position: body.position,
            velocity: if self.held {
                Vector3::zeros()
            } else {
                body.world_velocity()
            },
            attitude: body.attitude,
            body_rates: self.mean_body_rates,
            specific_force: self.mean_specific_force,
        }
    }

    /// Measures the current state: IMU (with mag and baro when due) and GPS when a fix is due.
    pub fn sample(&mut self) -> SensorOutputs {
        let truth = self.sensor_truth();
        let imu = self.sensors.sample_imu(&truth);
        let gps = self
            .sensors
            .sample_gps(&truth, self.period_us as f64 * 1e-6);
        SensorOutputs { imu, gps }
    }

    pub fn truth(&self) -> TruthRecord {
        let body = &self.plant.state.body;
        TruthRecord {
            time_us: self.time_us,
            position: body.position,
            velocity: body.world_velocity(),
            acceleration: self.last_acceleration,
            attitude: body.attitude,
            body_rates: body.body_rates,
            rotor_speed: self.plant.state.rotor_speed,
            wind: self.environment.wind(self.time()),
            landed: self.plant.landed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn turbulence_stats(text: &str, seconds: f64) -> (Vector3<f64>, Vector3<f64>) {
        let scenario = Scenario::parse(text, "s.toml").unwrap();
        let mut t = Turbulence::new(&scenario, 3);
        let steady = Vector3::from(scenario.wind);
        let dt = 0.004;
        let n = (seconds / dt) as usize;
        let mut x = Vector3::zeros();
        let (mut sum, mut sq) = (Vector3::zeros(), Vector3::zeros());
        for _ in 0..n {
            x = t.step(x, steady, dt);
            sum += x;
            sq += x.component_mul(&x);
        }
        let mean = sum / n as f64;
        (
            mean,
            (sq / n as f64 - mean.component_mul(&mean)).map(f64::sqrt),
        )
    }

    #[test]
    fn dryden_intensities_and_scales() {
        // 10 m: σ_u/σ_w = 1.89, L_u = 67 m, L_w = 10 m
        let (ratio, l_uv, l_w) = dryden_scales(10.0);
        assert!((ratio - 1.889).abs() < 0.01, "{ratio}");
        assert!((l_uv - 67.1).abs() < 0.5 && l_w == 10.0, "{l_uv}");
        // wind along east: u along east, v along north; σ over a long run (L_u/V = 13 s)
        let text = "wind = [0.0, 5.0, 0.0]\nturbulence_model = \"dryden\"\nturbulence = 0.5\nturbulence_altitude = 10\n";
        let (_, sd) = turbulence_stats(text, 40_000.0);
        let sigma_uv = 0.5 * ratio;
        assert!((sd.y / sigma_uv - 1.0).abs() < 0.1, "u {sd}");
        assert!((sd.x / sigma_uv - 1.0).abs() < 0.1, "v {sd}");
        assert!((sd.z / 0.5 - 1.0).abs() < 0.1, "w {sd}");
        // the older model keeps its σ
        let (_, sd) = turbulence_stats("turbulence = 0.5\n", 5_000.0);
        assert!((sd.x / 0.5 - 1.0).abs() < 0.1, "{sd}");
        let bad = "turbulence_model = \"von_karman\"\n";
        assert!(Scenario::parse(bad, "s.toml").is_err());
    }

    #[test]
    fn set_state_poses_the_vehicle() {
        let scenario = Scenario::parse(
            "[initial]\nposition = [0.0, 0.0, -8.0]\n[[event]]\ntime = 0.1\nkind = \"set_state\"\nposition = [2.0, 3.0, -10.0]\nattitude = [0.2, 0.4, 0.8]\nvelocity = [1.0, 0.0, 0.0]\n",
            "s.toml",
        )
        .unwrap();
        let mut sim = Simulator::new(SimConfig {
            scenario,
            ..SimConfig::default()
        })
        .unwrap();
        for _ in 0..25 {
            sim.advance();
        }
        let before = sim.truth();
        assert!((before.position - Vector3::new(0.0, 0.0, -8.0)).norm() < 0.01);
        sim.advance();
        let t = sim.truth();
        let (r, p, y) = t.attitude.euler_angles();
        assert!((t.position.x - 2.0).abs() < 0.01, "{}", t.position);
        assert!((t.position.y - 3.0).abs() < 0.01 && (t.position.z + 10.0).abs() < 0.01);
        assert!((r - 0.2).abs() < 0.01 && (p - 0.4).abs() < 0.01 && (y - 0.8).abs() < 0.01);
        assert!((t.velocity.x - 1.0).abs() < 0.05);
    }
}
