//! Rotations between body FRD and world NED.
//!
//! R = Rz(ψ) Ry(θ) Rx(φ) (slides eq. 2, thesis eq. 3-1) maps body vectors into the world. Euler
//! rates follow from body rates by the transfer matrix of slides eq. 9 (thesis eq. 3-2).
//! Attitude is kept as a unit quaternion; Euler angles are for people and the linear model.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Euler angles (roll φ, pitch θ, yaw ψ), rad, in ZYX order.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Euler {
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
}

impl Euler {
    pub fn new(roll: f64, pitch: f64, yaw: f64) -> Self {
        Self { roll, pitch, yaw }
    }

    pub fn as_vector(&self) -> Vector3<f64> {
        Vector3::new(self.roll, self.pitch, self.yaw)
    }

    pub fn from_vector(v: &Vector3<f64>) -> Self {
        Self::new(v.x, v.y, v.z)
    }

    /// The attitude quaternion with the same rotation as `rotation_matrix(self)`.
    pub fn to_quaternion(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(self.roll, self.pitch, self.yaw)
    }

    /// Euler angles of a quaternion (θ in [−π/2, π/2]).
    pub fn from_quaternion(q: &UnitQuaternion<f64>) -> Self {
        let (roll, pitch, yaw) = q.euler_angles();
        Self { roll, pitch, yaw }
    }
}

/// R = Rz(ψ) Ry(θ) Rx(φ), written out as in slides eq. 2.
pub fn rotation_matrix(e: &Euler) -> Matrix3<f64> {
    let (sf, cf) = e.roll.sin_cos();
    let (st, ct) = e.pitch.sin_cos();
    let (sp, cp) = e.yaw.sin_cos();
    Matrix3::new(
        cp * ct,
        cp * st * sf - sp * cf,
        cp * st * cf + sp * sf,
        sp * ct,
        sp * st * sf + cp * cf,
        sp * st * cf - cp * sf,
        -st,
        ct * sf,
        ct * cf,
    )
}

/// E(η) with η̇ = E(η)·ω (slides eq. 9): [1 sφtθ cφtθ; 0 cφ −sφ; 0 sφ/cθ cφ/cθ].
/// Singular at θ = ±π/2, which is why the plant integrates a quaternion instead.
pub fn euler_rate_matrix(e: &Euler) -> Matrix3<f64> {
    let (sf, cf) = e.roll.sin_cos();
    let (st, ct) = e.pitch.sin_cos();
    let tt = st / ct;
    Matrix3::new(1.0, sf * tt, cf * tt, 0.0, cf, -sf, 0.0, sf / ct, cf / ct)
}

/// Ė(η, η̇) = ∂E/∂φ·φ̇ + ∂E/∂θ·θ̇, differentiated by hand from slides eq. 9.
pub fn euler_rate_matrix_derivative(e: &Euler, eta_dot: &Vector3<f64>) -> Matrix3<f64> {
    let (sf, cf) = e.roll.sin_cos();
    let (st, ct) = e.pitch.sin_cos();
    let tt = st / ct;
    let d_roll = Matrix3::new(
        0.0,
        cf * tt,
        -sf * tt,
        0.0,
        -sf,
        -cf,
        0.0,
        cf / ct,
        -sf / ct,
    );
    let c2 = ct * ct;
    let d_pitch = Matrix3::new(
        0.0,
        sf / c2,
        cf / c2,
        0.0,
        0.0,
        0.0,
        0.0,
        sf * tt / ct,
        cf * tt / ct,
    );
    d_roll * eta_dot.x + d_pitch * eta_dot.y
}

/// W(η) = E(η)⁻¹ with ω = W(η)·η̇ (thesis's T⁻¹ of eq. 3-8).
pub fn body_rate_matrix(e: &Euler) -> Matrix3<f64> {
    let (sf, cf) = e.roll.sin_cos();
    let (st, ct) = e.pitch.sin_cos();
    Matrix3::new(1.0, 0.0, -st, 0.0, cf, sf * ct, 0.0, -sf, cf * ct)
}

/// Euler rates η̇ from body rates ω.
pub fn euler_rates(e: &Euler, body_rates: &Vector3<f64>) -> Vector3<f64> {
    euler_rate_matrix(e) * body_rates
}

/// The skew matrix S(ω) with S(ω)v = ω × v (slides eq. 8).
pub fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn rotation_matrix_is_orthonormal_and_matches_the_quaternion() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..1000 {
            let e = Euler::new(
                rng.random_range(-3.1..3.1),
                rng.random_range(-1.5..1.5),
                rng.random_range(-3.1..3.1),
            );
            let r = rotation_matrix(&e);
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
            let q = e.to_quaternion();
            assert!((q.to_rotation_matrix().matrix() - r).norm() < 1e-12);
            let back = Euler::from_quaternion(&q);
            assert!((back.as_vector() - e.as_vector()).norm() < 1e-9);
        }
    }

    #[test]
    fn euler_rate_matrices_are_inverse_and_identity_at_level() {
        let e = Euler::new(0.3, -0.4, 1.2);
        let p = euler_rate_matrix(&e) * body_rate_matrix(&e);
        assert!((p - Matrix3::identity()).norm() < 1e-12);
        assert!((euler_rate_matrix(&Euler::default()) - Matrix3::identity()).norm() < 1e-15);
    }

    #[test]
    fn euler_rates_agree_with_the_derivative_of_the_rotation() {
        // Ṙ = R S(ω) (slides eq. 7), so R(η + η̇ dt) ≈ R(η)(I + S(ω) dt).
        let e = Euler::new(0.2, 0.4, 0.8);
        let w = Vector3::new(0.3, -0.2, 0.5);
        let dt = 1e-6;
        let de = euler_rates(&e, &w) * dt;
        let r1 = rotation_matrix(&Euler::from_vector(&(e.as_vector() + de)));
        let r0 = rotation_matrix(&e);
        let rdot = (r1 - r0) / dt;
        assert!((rdot - r0 * skew(&w)).norm() < 1e-5);
    }

    #[test]
    fn euler_rate_matrix_derivative_matches_finite_differences() {
        let e = Euler::new(0.5, -0.7, 2.0);
        let eta_dot = Vector3::new(0.4, -1.1, 0.3);
        let h = 1e-6;
        let ep = Euler::from_vector(&(e.as_vector() + eta_dot * h));
        let em = Euler::from_vector(&(e.as_vector() - eta_dot * h));
        let numeric = (euler_rate_matrix(&ep) - euler_rate_matrix(&em)) / (2.0 * h);
        assert!((numeric - euler_rate_matrix_derivative(&e, &eta_dot)).norm() < 1e-8);
    }
}
