//! The plant's rigid body, rotors and ground, stepped with fixed-step RK4.
//!
//! Why RK4 at 1 ms (4 substeps of the 250 Hz sensor period): the fastest dynamics are the motor
//! lag (20 ms) and the rate loop closed around it (a few tens of ms); RK4's error at h = 1 ms is
//! O(h⁴) on them, far below sensor noise, while a 1 ms step keeps ground contact crisp. Both the
//! physics and sensor rates are options.
//!
//! Ground contact: the legs are a spring-damper (natural frequency [`CONTACT_FREQUENCY`],
//! damping ratio [`CONTACT_DAMPING_RATIO`], per unit of mass) that acts while the body is below
//! the ground plane, so a touchdown decelerates the vehicle over a few tens of milliseconds and
//! the force shows in the accelerometer. The contact is plastic: when the compression stops (the
//! vertical speed reaches zero) the vehicle comes to rest on the plane z = 0, level, and is held
//! there until thrust lifts it; it neither sinks nor bounces. The moment of touchdown is located
//! inside the step, so the touchdown speed (and a hard landing) is that of the first contact.

use kestrel::model::dynamics::{
    aerodynamic_wrench, gyroscopic_torque, newton_euler, RigidBodyDerivative, RigidBodyState,
    Wrench,
};
use kestrel::model::{Allocation, Vehicle};
use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};

/// Everything the physics integrates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantState {
    pub body: RigidBodyState,
    /// Ωᵢ, rad/s, in the frame's motor order.
    pub rotor_speed: Vector4<f64>,
}

/// The world's influence on the plant over one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Disturbance {
    /// Wind velocity in world NED, m/s (acts through the aerodynamic drag).
    pub wind: Vector3<f64>,
    /// External force in world NED, N (the thesis's "side jerk").
    pub force: Vector3<f64>,
    /// External torque in body FRD, N·m.
    pub torque: Vector3<f64>,
}

/// A touchdown faster than this is reported as a hard landing, m/s.
pub const HARD_LANDING_SPEED: f64 = 2.0;

/// Natural frequency of the legs on the ground (stiffness per unit mass ω²), rad/s.
pub const CONTACT_FREQUENCY: f64 = 50.0;
/// Damping ratio of the legs on the ground.
pub const CONTACT_DAMPING_RATIO: f64 = 0.35;

/// What the integrator measured over one step: what an ideal IMU accumulates.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepIntegrals {
    /// ∫ specific force dt in body FRD (the accelerometer's Δv), m/s.
    pub delta_velocity: Vector3<f64>,
    /// ∫ body rates dt (the gyro's Δθ), rad.
    pub delta_angle: Vector3<f64>,
}

impl std::ops::AddAssign for StepIntegrals {
    fn add_assign(&mut self, o: Self) {
        self.delta_velocity += o.delta_velocity;
        self.delta_angle += o.delta_angle;
    }
}

/// The quadrotor: vehicle, state, rotor commands and faults, and its contact with the ground.
#[derive(Clone, Debug)]
pub struct Plant {
    pub vehicle: Vehicle,
    allocation: Allocation,
    /// The allocation's M as a 4×4 matrix for four rotors: the same column-by-column product
    /// as the dynamic one (nalgebra multiplies both alike, so the same bits), unrolled, sixteen
    /// times a sensor period.
    forward4: Option<Matrix4<f64>>,
    pub state: PlantState,
    /// Commanded rotor speed, rad/s.
    pub rotor_command: Vector4<f64>,
    /// Thrust and drag-torque multiplier of each rotor (1 healthy, 0 failed).
    pub rotor_efficiency: Vector4<f64>,
    /// Resting on the ground: held there until thrust lifts it.
    pub landed: bool,
    /// Touchdowns faster than [`HARD_LANDING_SPEED`].
    pub hard_landings: u32,
    /// Vertical speed of the last touchdown, m/s.
    pub last_touchdown_speed: Option<f64>,
}

impl Plant {
    /// A plant at `initial`; it is landed when it starts on or below the ground (z ≥ 0).
    pub fn new(vehicle: Vehicle, initial: PlantState) -> Self {
        let allocation = Allocation::new(&vehicle);
        let forward4 = (allocation.rotor_count() == 4)
            .then(|| Matrix4::from_iterator(allocation.forward.iter().cloned()));
        let mut plant = Self {
            vehicle,
            allocation,
            forward4,
            state: initial,
            rotor_command: initial.rotor_speed,
            rotor_efficiency: Vector4::repeat(1.0),
            landed: false,
            hard_landings: 0,
            last_touchdown_speed: None,
        };
        if plant.state.body.position.z >= 0.0 {
            plant.rest_on_ground();
        }
        plant
    }

    /// Sets the commanded rotor speeds from normalised `controls` in [0, 1].
    pub fn command(&mut self, controls: &[f64; 4]) {
        let max = self.vehicle.max_rotor_speed;
        self.rotor_command = Vector4::from(*controls).map(|c| c.clamp(0.0, 1.0) * max);
    }

    /// Every force and torque but gravity at `state`, with the rotor accelerations.
    fn wrench(&self, state: &PlantState, d: &Disturbance) -> (Wrench, Vector4<f64>) {
        let tau_m = self.vehicle.motor_time_constant;
        let rotor_accel = (self.rotor_command - state.rotor_speed) / tau_m;
        // a weakened rotor makes thrust and drag torque as a slower one would
        let effective = state
            .rotor_speed
            .component_mul(&self.rotor_efficiency.map(f64::sqrt));
        let u = match &self.forward4 {
            // Allocation::inputs_from_rotor_speeds, on the stack
            Some(m) => m * effective.map(|w| w * w),
            None => self.allocation.inputs_from_rotor_speeds(&effective),
        };
        let body = &state.body;
        let air = body.velocity - body.attitude.inverse() * d.wind;
        let rotors = Wrench {
            force: Vector3::new(0.0, 0.0, -u[0]),
            torque: Vector3::new(u[1], u[2], u[3])
                + gyroscopic_torque(
                    &self.vehicle,
                    &body.body_rates,
                    &state.rotor_speed,
                    &rotor_accel,
                ),
        };
        let ground = Vector3::new(0.0, 0.0, self.contact_force(body));
        let external = Wrench {
            force: body.attitude.inverse() * (d.force + ground),
            torque: d.torque,
        };
        let wrench = rotors + aerodynamic_wrench(&self.vehicle, &air, &body.body_rates) + external;
        (wrench, rotor_accel)
    }

    /// The legs' push on the body, world NED z (≤ 0: upward), N: a spring-damper while the
    /// body is below the ground plane, pushing only.
    fn contact_force(&self, body: &RigidBodyState) -> f64 {
        let z = body.position.z;
        if z <= 0.0 {
            return 0.0;
        }
        let m = self.vehicle.mass;
        let w = CONTACT_FREQUENCY;
        let vz = body.world_velocity().z;
        let push = m * w * w * z + 2.0 * CONTACT_DAMPING_RATIO * w * m * vz;
        -push.max(0.0)
    }

    /// The state derivative, the rotor accelerations and the specific force (body FRD).
    fn derivative(
        &self,
        state: &PlantState,
        d: &Disturbance,
    ) -> (RigidBodyDerivative, Vector4<f64>, Vector3<f64>) {
        let (wrench, rotor_accel) = self.wrench(state, d);
        (
            newton_euler(&self.vehicle, &state.body, &wrench),
            rotor_accel,
            wrench.force / self.vehicle.mass,
        )
    }

    /// One RK4 step from `s0`: the new state and the step's integrals, RK4-weighted like the
    /// state itself.
    fn rk4(&self, s0: &PlantState, dt: f64, d: &Disturbance) -> (PlantState, StepIntegrals) {
        let (k1, r1, f1) = self.derivative(s0, d);
        let s1 = advance(s0, &k1, &r1, dt / 2.0);
        let (k2, r2, f2) = self.derivative(&s1, d);
        let s2 = advance(s0, &k2, &r2, dt / 2.0);
        let (k3, r3, f3) = self.derivative(&s2, d);
        let s3 = advance(s0, &k3, &r3, dt);
        let (k4, r4, f4) = self.derivative(&s3, d);
        let sum = RigidBodyDerivative {
            position: k1.position + (k2.position + k3.position) * 2.0 + k4.position,
            velocity: k1.velocity + (k2.velocity + k3.velocity) * 2.0 + k4.velocity,
            attitude: k1.attitude + (k2.attitude + k3.attitude) * 2.0 + k4.attitude,
            body_rates: k1.body_rates + (k2.body_rates + k3.body_rates) * 2.0 + k4.body_rates,
        };
        let rotor_sum = r1 + (r2 + r3) * 2.0 + r4;
        let w = |a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>, e: Vector3<f64>| {
            (a + (b + c) * 2.0 + e) * (dt / 6.0)
        };
        let integrals = StepIntegrals {
            delta_velocity: w(f1, f2, f3, f4),
            delta_angle: w(
                s0.body.body_rates,
                s1.body.body_rates,
                s2.body.body_rates,
                s3.body.body_rates,
            ),
        };
        (advance(s0, &sum, &rotor_sum, dt / 6.0), integrals)
    }

    /// What the accelerometer reads resting on the ground: −g along world down, in the body.
    fn resting_specific_force(&self) -> Vector3<f64> {
        self.state.body.attitude.inverse() * Vector3::new(0.0, 0.0, -self.vehicle.gravity)
    }

    /// Specific force in body FRD at the current state, m/s² (what an ideal accelerometer reads).
    pub fn specific_force(&self, d: &Disturbance) -> Vector3<f64> {
        if self.landed {
            // the ground carries the weight: the accelerometer reads −g along world down
            return self.resting_specific_force();
        }
        let (wrench, _) = self.wrench(&self.state, d);
        wrench.force / self.vehicle.mass
    }

    /// Advances the state by `dt` seconds; returns what an ideal IMU integrated over the step.
    pub fn step(&mut self, dt: f64, d: &Disturbance) -> StepIntegrals {
        if self.landed {
            return self.step_on_ground(dt, d);
        }
        let s0 = self.state;
        let (s1, mut integrals) = self.rk4(&s0, dt, d);
        let (z0, z1) = (s0.body.position.z, s1.body.position.z);
        if z0 <= 0.0 && z1 > 0.0 {
            // touchdown inside the step: fly to the contact, then on the legs
            let alpha = (z0 / (z0 - z1)).clamp(0.0, 1.0);
            let (at_contact, first) = self.rk4(&s0, alpha * dt, d);
            self.state = at_contact;
            self.touch_down();
            let (s1, second) = self.rk4(&self.state, (1.0 - alpha) * dt, d);
            self.state = s1;
            integrals = first;
            integrals += second;
        } else {
            self.state = s1;
        }
        let body = &self.state.body;
        if body.position.z > 0.0 && body.world_velocity().z <= 0.0 {
            // the legs stopped the descent: the vehicle comes to rest (plastic contact), level;
            // that levelling is a rotation of the body, which the gyro measures (left out, a
            // vehicle hopping on its legs drifted its attitude estimate by tens of degrees)
            // (and the legs' grip stops what horizontal speed is left: a change of velocity the
            // accelerometer measures, as a vehicle's estimate needs to see it stop)
            let (before, moving) = (body.attitude, body.world_velocity());
            self.rest_on_ground();
            let level = self.state.body.attitude;
            integrals.delta_angle += (before.inverse() * level).scaled_axis();
            integrals.delta_velocity += level.inverse() * -moving;
        }
        integrals
    }

    /// On the ground the body is held level at rest; only the rotors move, until the thrust's
    /// upward pull exceeds the weight and everything else pushing down.
    fn step_on_ground(&mut self, dt: f64, d: &Disturbance) -> StepIntegrals {
        // the motor lag is linear: integrate it exactly toward the command
        let decay = (-dt / self.vehicle.motor_time_constant).exp();
        self.state.rotor_speed =
            self.rotor_command + (self.state.rotor_speed - self.rotor_command) * decay;
        let (wrench, _) = self.wrench(&self.state, d);
        let world_force = self.state.body.attitude * wrench.force;
        let net_down = world_force.z + self.vehicle.mass * self.vehicle.gravity;
        // a thrust equal to the weight to rounding does not lift it
        if net_down < -1e-9 * self.vehicle.mass * self.vehicle.gravity {
            self.landed = false;
        }
        StepIntegrals {
            delta_velocity: self.resting_specific_force() * dt,
            delta_angle: Vector3::zeros(),
        }
    }

    /// The first contact of a touchdown: its speed is recorded (hard landings counted).
    fn touch_down(&mut self) {
        let speed = self.state.body.world_velocity().z.max(0.0);
        self.last_touchdown_speed = Some(speed);
        if speed > HARD_LANDING_SPEED {
            self.hard_landings += 1;
        }
    }

    fn rest_on_ground(&mut self) {
        let (_, _, yaw) = self.state.body.attitude.euler_angles();
        let body = &mut self.state.body;
        body.position.z = 0.0;
        body.velocity = Vector3::zeros();
        body.body_rates = Vector3::zeros();
        body.attitude = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        self.landed = true;
    }
}

/// s + k·h, with the quaternion renormalised.
fn advance(s: &PlantState, k: &RigidBodyDerivative, rotor: &Vector4<f64>, h: f64) -> PlantState {
    let q: Quaternion<f64> = *s.body.attitude.quaternion() + k.attitude * h;
    PlantState {
        body: RigidBodyState {
            position: s.body.position + k.position * h,
            velocity: s.body.velocity + k.velocity * h,
            attitude: UnitQuaternion::from_quaternion(q),
            body_rates: s.body.body_rates + k.body_rates * h,
        },
        rotor_speed: s.rotor_speed + rotor * h,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_quadrotors_4x4_allocation_gives_the_dynamic_ones_bits() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for frame in [
            kestrel::model::FrameGeometry::Plus,
            kestrel::model::FrameGeometry::X,
        ] {
            let vehicle = Vehicle {
                frame,
                ..Vehicle::draganflyer()
            };
            let plant = airborne(&vehicle, 10.0, 300.0);
            let m = plant.forward4.expect("four rotors");
            for _ in 0..10_000 {
                let w = Vector4::from_fn(|_, _| rng.random_range(-10.0..1200.0));
                let fast = m * w.map(|w| w * w);
                let slow = plant.allocation.inputs_from_rotor_speeds(&w);
                assert_eq!(fast.map(f64::to_bits), slow.map(f64::to_bits), "{w}");
            }
        }
    }

    fn airborne(vehicle: &Vehicle, altitude: f64, rotor: f64) -> Plant {
        let mut body = RigidBodyState::default();
        body.position.z = -altitude;
        Plant::new(
            vehicle.clone(),
            PlantState {
                body,
                rotor_speed: Vector4::repeat(rotor),
            },
        )
    }

    #[test]
    fn quaternion_stays_unit_under_fast_rotation() {
        let v = Vehicle::draganflyer().without_aerodynamics();
        let mut p = airborne(&v, 100.0, 0.0);
        p.state.body.body_rates = Vector3::new(5.0, -3.0, 8.0);
        for _ in 0..5000 {
            p.step(0.001, &Disturbance::default());
        }
        assert!((p.state.body.attitude.quaternion().norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn torque_free_spin_conserves_energy_and_angular_momentum() {
        // asymmetric body spinning near its intermediate axis: the hardest case for ω×Jω
        let v = Vehicle {
            inertia: [0.0086, 0.0123, 0.0172],
            rotor_inertia: 0.0,
            ..Vehicle::draganflyer().without_aerodynamics()
        };
        let mut p = airborne(&v, 1e6, 0.0);
        p.vehicle.gravity = 9.81;
        p.state.body.body_rates = Vector3::new(0.3, 4.0, 0.2);
        let j = Vector3::from(v.inertia);
        let energy = |p: &Plant| {
            0.5 * p
                .state
                .body
                .body_rates
                .dot(&j.component_mul(&p.state.body.body_rates))
        };
        // angular momentum is conserved in the world frame; its norm in any frame
        let momentum =
            |p: &Plant| p.state.body.attitude * j.component_mul(&p.state.body.body_rates);
        let (e0, h0) = (energy(&p), momentum(&p));
        for _ in 0..10_000 {
            p.step(0.001, &Disturbance::default());
        }
        let (e1, h1) = (energy(&p), momentum(&p));
        assert!(((e1 - e0) / e0).abs() < 1e-6, "energy {e0} -> {e1}");
        assert!(((h1.norm() - h0.norm()) / h0.norm()).abs() < 1e-6);
        assert!(
            (h1 - h0).norm() / h0.norm() < 1e-6,
            "world momentum {h0} -> {h1}"
        );
        // and the body really tumbled
        assert!(p.state.body.body_rates.y.abs() < 3.9 || p.state.body.body_rates.x.abs() > 0.5);
    }

    #[test]
    fn rests_on_ground_until_thrust_exceeds_weight() {
        let v = Vehicle::draganflyer();
        let mut p = Plant::new(
            v.clone(),
            PlantState {
                body: RigidBodyState::default(),
                rotor_speed: Vector4::zeros(),
            },
        );
        assert!(p.landed);
        // 95 % of hover speed: thrust 90 % of weight, stays put
        let below = 0.95 * v.hover_rotor_speed() / v.max_rotor_speed;
        p.command(&[below; 4]);
        for _ in 0..2000 {
            p.step(0.001, &Disturbance::default());
        }
        assert!(p.landed && p.state.body.position.z == 0.0);
        let above = 1.1 * v.hover_rotor_speed() / v.max_rotor_speed;
        p.command(&[above; 4]);
        for _ in 0..1000 {
            p.step(0.001, &Disturbance::default());
        }
        assert!(!p.landed && p.state.body.position.z < -0.1);
        // motors off: falls, touches down, does not sink or bounce
        p.command(&[0.0; 4]);
        for _ in 0..5000 {
            p.step(0.001, &Disturbance::default());
        }
        assert!(p.landed);
        assert_eq!(p.state.body.position.z, 0.0);
        assert_eq!(p.state.body.world_velocity(), Vector3::zeros());
        assert!(p.last_touchdown_speed.unwrap() > 0.5);
    }

    #[test]
    fn a_fall_from_ten_metres_is_a_hard_landing() {
        let v = Vehicle::draganflyer().without_aerodynamics();
        let mut p = airborne(&v, 10.0, 0.0);
        for _ in 0..3000 {
            p.step(0.001, &Disturbance::default());
        }
        // sqrt(2 g h) = 14 m/s
        let speed = p.last_touchdown_speed.unwrap();
        assert!(
            (speed - (2.0f64 * 9.81 * 10.0).sqrt()).abs() < 0.05,
            "{speed}"
        );
        assert_eq!(p.hard_landings, 1);
    }

    #[test]
    fn rotor_speeds_follow_the_first_order_lag() {
        let v = Vehicle::draganflyer();
        let mut p = airborne(&v, 1000.0, 0.0);
        p.command(&[1.0; 4]);
        let tau = v.motor_time_constant;
        let n = (tau / 0.001).round() as usize;
        for _ in 0..n {
            p.step(0.001, &Disturbance::default());
        }
        let expected = v.max_rotor_speed * (1.0 - (-1.0f64).exp());
        assert!((p.state.rotor_speed[0] - expected).abs() < 1e-3 * expected);
    }

    #[test]
    fn wind_pushes_through_drag() {
        let v = Vehicle::draganflyer();
        let mut p = airborne(&v, 100.0, v.hover_rotor_speed());
        p.command(&[v.hover_rotor_speed() / v.max_rotor_speed; 4]);
        let d = Disturbance {
            wind: Vector3::new(5.0, 0.0, 0.0),
            ..Default::default()
        };
        for _ in 0..200 {
            p.step(0.001, &d);
        }
        // initial acceleration (k v + c v²)/m = (0.05·5 + 0.02·25)/0.5 = 1.5 m/s²
        let vx = p.state.body.world_velocity().x;
        assert!((vx - 1.5 * 0.2).abs() < 0.02, "{vx}");
    }
}
