//! The thesis's 12-state model and its linearisation about hover (eq. 3-3, 3-16, 3-17).
//!
//! State X = [x ẋ y ẏ z ż φ φ̇ θ θ̇ ψ ψ̇] (world NED positions and velocities, ZYX Euler angles
//! and their rates); input u = [u1 u2 u3 u4] (collective thrust N, roll/pitch/yaw torques N·m).

use nalgebra::{DVector, SMatrix, SVector, Vector3, Vector4};

use super::allocation::Allocation;
use super::dynamics::{
    aerodynamic_wrench, gyroscopic_torque, newton_euler, rotor_angular_momentum, RigidBodyState,
    Wrench,
};
use super::rotation::{body_rate_matrix, euler_rate_matrix, euler_rate_matrix_derivative, Euler};
use super::vehicle::Vehicle;

pub const STATES: usize = 12;
pub const INPUTS: usize = 4;
pub type StateVector = SVector<f64, STATES>;
pub type InputVector = SVector<f64, INPUTS>;
pub type StateMatrix = SMatrix<f64, STATES, STATES>;
pub type InputMatrix = SMatrix<f64, STATES, INPUTS>;

/// Indices into the thesis's state vector.
pub mod idx {
    pub const X: usize = 0;
    pub const VX: usize = 1;
    pub const Y: usize = 2;
    pub const VY: usize = 3;
    pub const Z: usize = 4;
    pub const VZ: usize = 5;
    pub const ROLL: usize = 6;
    pub const ROLL_RATE: usize = 7;
    pub const PITCH: usize = 8;
    pub const PITCH_RATE: usize = 9;
    pub const YAW: usize = 10;
    pub const YAW_RATE: usize = 11;
}

/// The hover input u_eq = [mg, 0, 0, 0] (eq. 3-16).
pub fn hover_input(vehicle: &Vehicle) -> InputVector {
    InputVector::new(vehicle.mass * vehicle.gravity, 0.0, 0.0, 0.0)
}

/// Ẋ = f(X, u) of the full nonlinear model, in still air, evaluated through the Newton-Euler
/// equations: rotor speeds follow from u by the inverse allocation (for the gyroscopic term).
pub fn state_derivative(vehicle: &Vehicle, x: &StateVector, u: &InputVector) -> StateVector {
    let e = Euler::new(x[idx::ROLL], x[idx::PITCH], x[idx::YAW]);
    let eta_dot = Vector3::new(x[idx::ROLL_RATE], x[idx::PITCH_RATE], x[idx::YAW_RATE]);
    let w = body_rate_matrix(&e) * eta_dot;
    let q = e.to_quaternion();
    let v_world = Vector3::new(x[idx::VX], x[idx::VY], x[idx::VZ]);
    let state = RigidBodyState {
        position: Vector3::new(x[idx::X], x[idx::Y], x[idx::Z]),
        velocity: q.inverse() * v_world,
        attitude: q,
        body_rates: w,
    };
    let rotor_speed = Allocation::new(vehicle)
        .rotor_speeds_squared(&Vector4::from(*u))
        .map(|s| s.max(0.0).sqrt());
    let still = DVector::zeros(rotor_speed.len());
    let wrench = Wrench {
        force: Vector3::new(0.0, 0.0, -u[0]),
        torque: Vector3::new(u[1], u[2], u[3])
            + gyroscopic_torque(vehicle, &w, &rotor_speed, &still),
    } + aerodynamic_wrench(vehicle, &state.velocity, &w);
    let d = newton_euler(vehicle, &state, &wrench);
    let accel = super::dynamics::world_acceleration(&state, &d);
    // η̈ = Ė ω + E ω̇
    let e_dot = euler_rate_matrix_derivative(&e, &eta_dot);
    let eta_ddot = e_dot * w + euler_rate_matrix(&e) * d.body_rates;
    let mut dx = StateVector::zeros();
    dx[idx::X] = x[idx::VX];
    dx[idx::VX] = accel.x;
    dx[idx::Y] = x[idx::VY];
    dx[idx::VY] = accel.y;
    dx[idx::Z] = x[idx::VZ];
    dx[idx::VZ] = accel.z;
    dx[idx::ROLL] = eta_dot.x;
    dx[idx::ROLL_RATE] = eta_ddot.x;
    dx[idx::PITCH] = eta_dot.y;
    dx[idx::PITCH_RATE] = eta_ddot.y;
    dx[idx::YAW] = eta_dot.z;
    dx[idx::YAW_RATE] = eta_ddot.z;
    dx
}

/// A = ∂f/∂X and B = ∂f/∂u at hover with heading `yaw` (eq. 3-17), written out by hand:
/// ẍ = −g(cψ·θ + sψ·φ), ÿ = −g(sψ·θ − cψ·φ), z̈ = −δu1/m, φ̈ = u2/Ixx, θ̈ = u3/Iyy, ψ̈ = u4/Izz,
/// plus the linear drag −R K Rᵀ v / m, the rotational damping, and the rotors' gyroscopic
/// coupling φ̈ = −hθ̇/Ixx, θ̈ = hφ̇/Iyy when their net angular momentum h = J_R·Σ sᵢΩᵢ at hover
/// is not zero (a vehicle whose rotors hover at unequal speeds; h = 0 for every preset).
pub fn hover_linearisation(vehicle: &Vehicle, yaw: f64) -> (StateMatrix, InputMatrix) {
    use idx::*;
    let g = vehicle.gravity;
    let m = vehicle.mass;
    let [jx, jy, jz] = vehicle.inertia;
    let (sp, cp) = yaw.sin_cos();
    let mut a = StateMatrix::zeros();
    let mut b = InputMatrix::zeros();
    for (p, v) in [
        (X, VX),
        (Y, VY),
        (Z, VZ),
        (ROLL, ROLL_RATE),
        (PITCH, PITCH_RATE),
        (YAW, YAW_RATE),
    ] {
        a[(p, v)] = 1.0;
    }
    a[(VX, PITCH)] = -g * cp;
    a[(VX, ROLL)] = -g * sp;
    a[(VY, PITCH)] = -g * sp;
    a[(VY, ROLL)] = g * cp;
    // linear drag: body K rotated by the heading, −Rψ K Rψᵀ / m
    let [kx, ky, kz] = vehicle.linear_drag;
    a[(VX, VX)] = -(kx * cp * cp + ky * sp * sp) / m;
    a[(VX, VY)] = -(kx - ky) * cp * sp / m;
    a[(VY, VX)] = -(kx - ky) * cp * sp / m;
    a[(VY, VY)] = -(kx * sp * sp + ky * cp * cp) / m;
    a[(VZ, VZ)] = -kz / m;
    let [cx, cy, cz] = vehicle.angular_drag;
    a[(ROLL_RATE, ROLL_RATE)] = -cx / jx;
    a[(PITCH_RATE, PITCH_RATE)] = -cy / jy;
    a[(YAW_RATE, YAW_RATE)] = -cz / jz;
    let h = rotor_angular_momentum(vehicle, &vehicle.hover_rotor_speeds());
    if h != 0.0 {
        a[(ROLL_RATE, PITCH_RATE)] = -h / jx;
        a[(PITCH_RATE, ROLL_RATE)] = h / jy;
    }
    b[(VZ, 0)] = -1.0 / m;
    b[(ROLL_RATE, 1)] = 1.0 / jx;
    b[(PITCH_RATE, 2)] = 1.0 / jy;
    b[(YAW_RATE, 3)] = 1.0 / jz;
    (a, b)
}

/// The hover state at heading `yaw` and height `altitude` above the origin (z = −altitude).
pub fn hover_state(altitude: f64, yaw: f64) -> StateVector {
    let mut x = StateVector::zeros();
    x[idx::Z] = -altitude;
    x[idx::YAW] = yaw;
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    fn finite_difference(
        vehicle: &Vehicle,
        x0: &StateVector,
        u0: &InputVector,
    ) -> (StateMatrix, InputMatrix) {
        let mut a = StateMatrix::zeros();
        let mut b = InputMatrix::zeros();
        for j in 0..STATES {
            let h = 1e-5;
            let mut xp = *x0;
            let mut xm = *x0;
            xp[j] += h;
            xm[j] -= h;
            let col = (state_derivative(vehicle, &xp, u0) - state_derivative(vehicle, &xm, u0))
                / (2.0 * h);
            a.set_column(j, &col);
        }
        for j in 0..INPUTS {
            let h = 1e-4 * u0[0].max(1.0);
            let mut up = *u0;
            let mut um = *u0;
            up[j] += h;
            um[j] -= h;
            let col = (state_derivative(vehicle, x0, &up) - state_derivative(vehicle, x0, &um))
                / (2.0 * h);
            b.set_column(j, &col);
        }
        (a, b)
    }

    #[test]
    fn hover_is_an_equilibrium() {
        let v = Vehicle::draganflyer();
        let dx = state_derivative(&v, &hover_state(8.0, 0.3), &hover_input(&v));
        assert!(dx.norm() < 1e-9, "{dx}");
    }

    #[test]
    fn analytic_linearisation_matches_finite_differences() {
        // the seeds' ideal vehicle and the default one with drag, at two headings
        // and a vehicle whose rotors hover at unequal speeds, where the gyroscopic term counts
        let mut uneven = crate::model::fixtures::fl_cw();
        uneven.rotor[0].thrust_coefficient = Some(4e-5);
        uneven.rotor_inertia = 1e-3;
        assert!(rotor_angular_momentum(&uneven, &uneven.hover_rotor_speeds()).abs() > 1e-4);
        for vehicle in [
            Vehicle::draganflyer().without_aerodynamics(),
            Vehicle::draganflyer(),
            uneven,
        ] {
            for yaw in [0.0, 0.9] {
                let (a, b) = hover_linearisation(&vehicle, yaw);
                let (an, bn) =
                    finite_difference(&vehicle, &hover_state(8.0, yaw), &hover_input(&vehicle));
                assert!((a - an).abs().max() < 1e-5, "A differs:\n{a}\n{an}");
                assert!(
                    (b - bn).abs().max() < 1e-5 * b.abs().max(),
                    "B differs:\n{b}\n{bn}"
                );
            }
        }
    }

    #[test]
    fn thesis_structure_at_zero_yaw() {
        let v = Vehicle::draganflyer().without_aerodynamics();
        let (a, b) = hover_linearisation(&v, 0.0);
        assert_eq!(a[(idx::VX, idx::PITCH)], -v.gravity);
        assert_eq!(a[(idx::VY, idx::ROLL)], v.gravity);
        assert_eq!(b[(idx::VZ, 0)], -1.0 / v.mass);
        assert_eq!(b[(idx::ROLL_RATE, 1)], 1.0 / 0.0086);
        // 6 integrator links + 2 gravity couplings, nothing else
        assert_eq!(a.iter().filter(|x| **x != 0.0).count(), 8);
    }
}
