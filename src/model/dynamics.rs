//! The seeds' equations of motion, pure functions shared by the plant and the autopilot.
//!
//! Newton-Euler in the body frame (slides eq. 16-17): m(V̇ + ω×V) = F, J·ω̇ + ω×Jω = τ, with
//! the rotor thrust bΩ², drag torque dΩ² (eq. 22, 24), the rotors' gyroscopic torque
//! J_R·Ω·(q, −p, 0) (eq. 23), and aerodynamic drag on the airspeed. A second, independent
//! derivation in Euler-Lagrange form (slides eq. 44-51) is kept to check the first.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use super::allocation::{Allocation, PerRotor};
use super::rotation::{body_rate_matrix, Euler};
use super::vehicle::Vehicle;

/// Rigid-body state: position and velocity of the centre of gravity, attitude and body rates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidBodyState {
    /// Position in world NED, m.
    pub position: Vector3<f64>,
    /// Velocity in body FRD, m/s (the V of eq. 16).
    pub velocity: Vector3<f64>,
    /// Body-to-world rotation.
    pub attitude: UnitQuaternion<f64>,
    /// Body rates ω = (p, q, r), rad/s.
    pub body_rates: Vector3<f64>,
}

impl Default for RigidBodyState {
    fn default() -> Self {
        Self {
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            attitude: UnitQuaternion::identity(),
            body_rates: Vector3::zeros(),
        }
    }
}

impl RigidBodyState {
    /// Velocity in world NED, m/s.
    pub fn world_velocity(&self) -> Vector3<f64> {
        self.attitude * self.velocity
    }

    pub fn euler(&self) -> Euler {
        Euler::from_quaternion(&self.attitude)
    }
}

/// Time derivative of a [`RigidBodyState`]; the attitude part is the quaternion's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidBodyDerivative {
    pub position: Vector3<f64>,
    pub velocity: Vector3<f64>,
    pub attitude: Quaternion<f64>,
    pub body_rates: Vector3<f64>,
}

/// Force and torque on the body other than gravity, both in body FRD (N, N·m).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Wrench {
    pub force: Vector3<f64>,
    pub torque: Vector3<f64>,
}

impl std::ops::Add for Wrench {
    type Output = Wrench;
    fn add(self, o: Wrench) -> Wrench {
        Wrench {
            force: self.force + o.force,
            torque: self.torque + o.torque,
        }
    }
}

/// Gravity in world NED, m/s².
pub fn gravity_world(vehicle: &Vehicle) -> Vector3<f64> {
    Vector3::new(0.0, 0.0, vehicle.gravity)
}

pub fn inertia_matrix(vehicle: &Vehicle) -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::from(vehicle.inertia))
}

/// Thrust and drag torques of the rotors at `rotor_speed` (rad/s): force (0, 0, −u1), torque
/// (u2, u3, u4) (eq. 22, 24 / thesis 3-12).
pub fn rotor_wrench(allocation: &Allocation, rotor_speed: &(impl PerRotor + ?Sized)) -> Wrench {
    let u = allocation.inputs_from_rotor_speeds(rotor_speed);
    Wrench {
        force: Vector3::new(0.0, 0.0, -u[0]),
        torque: Vector3::new(u[1], u[2], u[3]),
    }
}

/// Net angular momentum of the rotors about body z, J_R·Σ sᵢΩᵢ, kg·m²/s, with each rotor's spin
/// sᵢ (+1 clockwise seen from above, [`crate::model::Rotor::spin`]).
pub fn rotor_angular_momentum(vehicle: &Vehicle, rotor_speed: &(impl PerRotor + ?Sized)) -> f64 {
    let speed = rotor_speed.per_rotor();
    assert_eq!(speed.len(), vehicle.rotor_count(), "one speed per rotor");
    vehicle.rotor_inertia
        * (0..speed.len())
            .map(|i| vehicle.rotor_spin(i) * speed[i])
            .sum::<f64>()
}

/// Gyroscopic torque of the spinning rotors, −ω × (0, 0, h), which is the slides' eq. 23
/// J_R·Ω·(q, −p, 0) with Ω = −Σ sᵢΩᵢ (the counter-clockwise rotors' speeds minus the clockwise
/// ones'); plus the reaction −J_R·Σ sᵢΩ̇ᵢ about z while the rotors accelerate
/// (`rotor_acceleration`, rad/s²).
pub fn gyroscopic_torque(
    vehicle: &Vehicle,
    body_rates: &Vector3<f64>,
    rotor_speed: &(impl PerRotor + ?Sized),
    rotor_acceleration: &(impl PerRotor + ?Sized),
) -> Vector3<f64> {
    let h = rotor_angular_momentum(vehicle, rotor_speed);
    let h_dot = rotor_angular_momentum(vehicle, rotor_acceleration);
    Vector3::new(-body_rates.y * h, body_rates.x * h, -h_dot)
}

/// Aerodynamic drag on the body: linear and quadratic in the airspeed per body axis, and
/// rotational damping. `air_velocity_body` is the body's velocity relative to the air, in FRD.
pub fn aerodynamic_wrench(
    vehicle: &Vehicle,
    air_velocity_body: &Vector3<f64>,
    body_rates: &Vector3<f64>,
) -> Wrench {
    let mut force = Vector3::zeros();
    let mut torque = Vector3::zeros();
    for i in 0..3 {
        let v = air_velocity_body[i];
        force[i] = -vehicle.linear_drag[i] * v - vehicle.quadratic_drag[i] * v.abs() * v;
        torque[i] = -vehicle.angular_drag[i] * body_rates[i];
    }
    Wrench { force, torque }
}

/// Newton-Euler (slides eq. 16-17): V̇ = F/m + Rᵀg − ω×V, ω̇ = J⁻¹(τ − ω×Jω), ṗ = R·V,
/// q̇ = ½ q ⊗ (0, ω). `wrench` is every force and torque but gravity.
pub fn newton_euler(
    vehicle: &Vehicle,
    state: &RigidBodyState,
    wrench: &Wrench,
) -> RigidBodyDerivative {
    let w = state.body_rates;
    let j = Vector3::from(vehicle.inertia);
    let jw = j.component_mul(&w);
    let gravity_body = state.attitude.inverse() * gravity_world(vehicle);
    let velocity = wrench.force / vehicle.mass + gravity_body - w.cross(&state.velocity);
    let body_rates = (wrench.torque - w.cross(&jw)).component_div(&j);
    let attitude = state.attitude.quaternion() * Quaternion::from_parts(0.0, w) * 0.5;
    RigidBodyDerivative {
        position: state.attitude * state.velocity,
        velocity,
        attitude,
        body_rates,
    }
}

/// World-frame acceleration ξ̈ from the Newton-Euler derivative: d(RV)/dt = R(V̇ + ω×V).
pub fn world_acceleration(state: &RigidBodyState, d: &RigidBodyDerivative) -> Vector3<f64> {
    state.attitude * (d.velocity + state.body_rates.cross(&state.velocity))
}

/// Specific force in body FRD (what an accelerometer reads): the non-gravitational force / m.
pub fn specific_force(vehicle: &Vehicle, wrench: &Wrench) -> Vector3<f64> {
    wrench.force / vehicle.mass
}

/// The Euler-Lagrange form (slides eq. 44-51), derived separately from [`newton_euler`].
pub mod euler_lagrange {
    use super::*;

    /// ∂W/∂φ and ∂W/∂θ of W(η) = body_rate_matrix (W does not depend on ψ).
    fn body_rate_matrix_partials(e: &Euler) -> [Matrix3<f64>; 3] {
        let (sf, cf) = e.roll.sin_cos();
        let (st, ct) = e.pitch.sin_cos();
        let d_roll = Matrix3::new(0.0, 0.0, 0.0, 0.0, -sf, cf * ct, 0.0, -cf, -sf * ct);
        let d_pitch = Matrix3::new(0.0, 0.0, -ct, 0.0, 0.0, -sf * st, 0.0, 0.0, -cf * st);
        [d_roll, d_pitch, Matrix3::zeros()]
    }

    /// 𝕁(η) = Wᵀ J W, the inertia seen by the Euler angles (slides eq. 48).
    pub fn euler_inertia(vehicle: &Vehicle, e: &Euler) -> Matrix3<f64> {
        let w = body_rate_matrix(e);
        w.transpose() * inertia_matrix(vehicle) * w
    }

    /// C(η, η̇) from the Christoffel symbols of 𝕁(η): C_ij = Σ_k ½(∂_k𝕁_ij + ∂_j𝕁_ik − ∂_i𝕁_jk)·η̇_k.
    pub fn coriolis_matrix(vehicle: &Vehicle, e: &Euler, eta_dot: &Vector3<f64>) -> Matrix3<f64> {
        let j = inertia_matrix(vehicle);
        let w = body_rate_matrix(e);
        let dw = body_rate_matrix_partials(e);
        let dj: Vec<Matrix3<f64>> = dw
            .iter()
            .map(|d| d.transpose() * j * w + w.transpose() * j * d)
            .collect();
        Matrix3::from_fn(|i, jj| {
            (0..3)
                .map(|k| 0.5 * (dj[k][(i, jj)] + dj[jj][(i, k)] - dj[i][(jj, k)]) * eta_dot[k])
                .sum()
        })
    }

    /// η̈ from 𝕁(η)η̈ + C(η, η̇)η̇ = Wᵀτ (the generalised torque of the body torque τ).
    pub fn euler_acceleration(
        vehicle: &Vehicle,
        e: &Euler,
        eta_dot: &Vector3<f64>,
        torque_body: &Vector3<f64>,
    ) -> Vector3<f64> {
        let w = body_rate_matrix(e);
        let rhs = w.transpose() * torque_body - coriolis_matrix(vehicle, e, eta_dot) * eta_dot;
        euler_inertia(vehicle, e)
            .lu()
            .solve(&rhs)
            .expect("𝕁(η) is invertible away from θ = ±π/2")
    }

    /// ξ̈ from m ξ̈ + (0, 0, −mg) = R·F in NED (slides eq. 46 with z down).
    pub fn translational_acceleration(
        vehicle: &Vehicle,
        e: &Euler,
        force_body: &Vector3<f64>,
    ) -> Vector3<f64> {
        super::super::rotation::rotation_matrix(e) * force_body / vehicle.mass
            + gravity_world(vehicle)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::fixtures::{fl_cw, hexa};
    use crate::model::rotation::{euler_rate_matrix, euler_rate_matrix_derivative, euler_rates};
    use crate::model::vehicle::SpinDirection;
    use crate::model::FrameGeometry;
    use nalgebra::Vector4;
    use rand::{Rng, SeedableRng};

    /// η̈ from Newton-Euler: η̈ = Ė(η, η̇)ω + E(η)ω̇ with E = euler_rate_matrix.
    fn euler_acceleration_from_newton_euler(
        v: &Vehicle,
        e: &Euler,
        w: &Vector3<f64>,
        tau: &Vector3<f64>,
    ) -> Vector3<f64> {
        let state = RigidBodyState {
            attitude: e.to_quaternion(),
            body_rates: *w,
            ..Default::default()
        };
        let d = newton_euler(
            v,
            &state,
            &Wrench {
                force: Vector3::zeros(),
                torque: *tau,
            },
        );
        let eta_dot = euler_rates(e, w);
        let e_dot = euler_rate_matrix_derivative(e, &eta_dot);
        e_dot * w + euler_rate_matrix(e) * d.body_rates
    }

    #[test]
    fn newton_euler_and_euler_lagrange_agree_on_random_states() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
        // an asymmetric body makes every Coriolis term count
        let v = Vehicle {
            inertia: [0.0086, 0.0123, 0.0172],
            ..Vehicle::draganflyer()
        };
        let mut worst: f64 = 0.0;
        for _ in 0..500 {
            let e = Euler::new(
                rng.random_range(-1.2..1.2),
                rng.random_range(-1.2..1.2),
                rng.random_range(-3.0..3.0),
            );
            let w = Vector3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            let tau = Vector3::new(
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.02..0.02),
            );
            let eta_dot = euler_rates(&e, &w);
            let el = euler_lagrange::euler_acceleration(&v, &e, &eta_dot, &tau);
            let ne = euler_acceleration_from_newton_euler(&v, &e, &w, &tau);
            let rel = (el - ne).norm() / ne.norm().max(1e-9);
            worst = worst.max(rel);

            // translation: R·F/m + g against d(RV)/dt from the body-frame equation
            let state = RigidBodyState {
                attitude: e.to_quaternion(),
                body_rates: w,
                velocity: Vector3::new(
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-5.0..5.0),
                ),
                ..Default::default()
            };
            let f = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-10.0..0.0),
            );
            let d = newton_euler(
                &v,
                &state,
                &Wrench {
                    force: f,
                    torque: tau,
                },
            );
            let a_ne = world_acceleration(&state, &d);
            let a_el = euler_lagrange::translational_acceleration(&v, &e, &f);
            assert!(
                (a_ne - a_el).norm() <= 1e-9 * a_el.norm(),
                "{a_ne} vs {a_el}"
            );
        }
        assert!(worst < 1e-9, "worst relative difference {worst:e}");
    }

    #[test]
    fn hover_thrust_balances_gravity() {
        let v = Vehicle::draganflyer();
        let a = Allocation::new(&v);
        let wh = v.hover_rotor_speed();
        let wrench = rotor_wrench(&a, &Vector4::repeat(wh));
        let d = newton_euler(&v, &RigidBodyState::default(), &wrench);
        assert!(d.velocity.norm() < 1e-12 && d.body_rates.norm() < 1e-12);
    }

    #[test]
    fn gyroscopic_torque_is_slides_eq_23() {
        let v = Vehicle::draganflyer();
        let speeds = Vector4::new(200.0, 180.0, 210.0, 170.0);
        let (p, q) = (0.4, -0.7);
        let tau = gyroscopic_torque(&v, &Vector3::new(p, q, 0.1), &speeds, &Vector4::zeros());
        // Ω = −Ω1 + Ω2 − Ω3 + Ω4 for the thesis's spins
        let omega = -speeds[0] + speeds[1] - speeds[2] + speeds[3];
        let expected = Vector3::new(q, -p, 0.0) * v.rotor_inertia * omega;
        assert!((tau - expected).norm() < 1e-15);
    }

    #[test]
    fn gyroscopic_torque_follows_each_rotors_spin_direction() {
        let x = Vehicle {
            frame: FrameGeometry::X,
            ..Vehicle::draganflyer()
        };
        for v in [Vehicle::draganflyer(), x, fl_cw(), hexa()] {
            let specs = v.rotor_specs();
            let (p, q) = (0.5, -0.3);
            for (i, spec) in specs.iter().enumerate() {
                // rotor i alone at 200 rad/s
                let mut speeds = vec![0.0; specs.len()];
                speeds[i] = 200.0;
                let tau = gyroscopic_torque(
                    &v,
                    &Vector3::new(p, q, 0.0),
                    &speeds,
                    &vec![0.0; specs.len()],
                );
                // a clockwise rotor's angular momentum points down (+z): −ω×h gives (−q, p)·J_R·Ω
                let sign = match spec.direction {
                    SpinDirection::Cw => 1.0,
                    SpinDirection::Ccw => -1.0,
                };
                let expected = Vector3::new(-q, p, 0.0) * sign * v.rotor_inertia * 200.0;
                assert!(
                    (tau - expected).norm() < 1e-15,
                    "rotor {}: {tau} vs {expected}",
                    i + 1
                );
                // and spinning it up yaws the body the other way
                let mut accel = vec![0.0; specs.len()];
                accel[i] = 1000.0;
                let tau = gyroscopic_torque(&v, &Vector3::zeros(), &vec![0.0; specs.len()], &accel);
                assert_eq!(tau.z, -sign * v.rotor_inertia * 1000.0);
            }
            // balanced vehicles at equal speeds: no gyroscopic torque
            let equal = vec![200.0; specs.len()];
            let tau = gyroscopic_torque(&v, &Vector3::new(p, q, 0.0), &equal, &equal);
            assert!(tau.norm() < 1e-15);
        }
    }
}
