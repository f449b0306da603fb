//! From rotor speeds squared to the seeds' inputs (u1, u2, u3, u4) and back.
//!
//! u1 is the collective thrust (N, along body −z), u2..u4 the roll, pitch and yaw torques (N·m,
//! body FRD). For the "+" frame this is the thesis's eq. 3-12:
//! u1 = bΣω², u2 = bl(ω4² − ω2²), u3 = bl(ω1² − ω3²), u4 = d(−ω1² + ω2² − ω3² + ω4²).

use nalgebra::{Matrix4, Vector3, Vector4};

use super::vehicle::{FrameGeometry, Vehicle};

/// One rotor: where it sits and which way it spins.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rotor {
    /// Position of the rotor axis in body FRD, m (z = 0: rotors in the plane of the CoG).
    pub position: Vector3<f64>,
    /// +1 when it spins clockwise seen from above (angular momentum along body +z, down), −1
    /// otherwise. Its drag torque on the body is −spin·dΩ² about z.
    pub spin: f64,
}

impl Rotor {
    /// The four rotors of `frame` with arm length `l`, in the frame's motor order.
    pub fn layout(frame: FrameGeometry, l: f64) -> [Rotor; 4] {
        let r = |x: f64, y: f64, spin: f64| Rotor {
            position: Vector3::new(x, y, 0.0),
            spin,
        };
        match frame {
            FrameGeometry::Plus => [
                r(l, 0.0, 1.0),
                r(0.0, l, -1.0),
                r(-l, 0.0, 1.0),
                r(0.0, -l, -1.0),
            ],
            FrameGeometry::X => {
                let a = l / std::f64::consts::SQRT_2;
                [r(a, a, -1.0), r(-a, -a, -1.0), r(a, -a, 1.0), r(-a, a, 1.0)]
            }
        }
    }
}

/// The 4×4 map M with [u1, u2, u3, u4] = M·[Ω1², Ω2², Ω3², Ω4²], and its inverse.
#[derive(Clone, Debug, PartialEq)]
pub struct Allocation {
    pub forward: Matrix4<f64>,
    pub inverse: Matrix4<f64>,
}

impl Allocation {
    pub fn new(vehicle: &Vehicle) -> Self {
        let b = vehicle.thrust_coefficient;
        let d = vehicle.drag_coefficient;
        let mut forward = Matrix4::zeros();
        for (i, rotor) in vehicle.rotors().iter().enumerate() {
            // thrust (0, 0, −bΩ²) at r gives torque r × F = (−y·bΩ², x·bΩ², 0)
            forward[(0, i)] = b;
            forward[(1, i)] = -rotor.position.y * b;
            forward[(2, i)] = rotor.position.x * b;
            forward[(3, i)] = -rotor.spin * d;
        }
        let inverse = forward
            .try_inverse()
            .expect("a quadrotor allocation with b, d, l > 0 is invertible");
        Self { forward, inverse }
    }

    /// (u1, u2, u3, u4) produced by rotor speeds `rotor_speed` (rad/s).
    pub fn inputs_from_rotor_speeds(&self, rotor_speed: &Vector4<f64>) -> Vector4<f64> {
        self.forward * rotor_speed.map(|w| w * w)
    }

    /// Rotor speeds squared that produce `inputs` = (u1, u2, u3, u4); entries may be negative
    /// when the request is not achievable.
    pub fn rotor_speeds_squared(&self, inputs: &Vector4<f64>) -> Vector4<f64> {
        self.inverse * inputs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plus_frame_is_the_thesis_eq_3_12() {
        let v = Vehicle::draganflyer();
        let a = Allocation::new(&v);
        let w = Vector4::new(190.0, 200.0, 210.0, 220.0);
        let u = a.inputs_from_rotor_speeds(&w);
        let (b, d, l) = (v.thrust_coefficient, v.drag_coefficient, v.arm_length);
        let w2 = w.map(|x| x * x);
        let expected = Vector4::new(
            b * w2.sum(),
            b * l * (w2[3] - w2[1]),
            b * l * (w2[0] - w2[2]),
            d * (-w2[0] + w2[1] - w2[2] + w2[3]),
        );
        assert!((u - expected).norm() < 1e-12 * expected.norm());
    }

    #[test]
    fn x_frame_rolls_right_with_the_left_rotors_and_yaws_with_the_ccw_pair() {
        let v = Vehicle {
            frame: FrameGeometry::X,
            ..Vehicle::draganflyer()
        };
        let a = Allocation::new(&v);
        // motors 2 (back-left) and 3 (front-left) up: positive roll (right side down)
        let u = a.inputs_from_rotor_speeds(&Vector4::new(200.0, 210.0, 210.0, 200.0));
        assert!(u[1] > 0.0 && u[2].abs() < 1e-12);
        // motors 1 and 2 (CCW) up: positive yaw (clockwise seen from above)
        let u = a.inputs_from_rotor_speeds(&Vector4::new(210.0, 210.0, 200.0, 200.0));
        assert!(u[3] > 0.0 && u[1].abs() < 1e-12 && u[2].abs() < 1e-12);
    }

    #[test]
    fn inverse_round_trips_for_both_frames() {
        for frame in [FrameGeometry::Plus, FrameGeometry::X] {
            let v = Vehicle {
                frame,
                ..Vehicle::draganflyer()
            };
            let a = Allocation::new(&v);
            let w = Vector4::new(150.0, 260.0, 199.0, 310.0);
            let back = a.rotor_speeds_squared(&a.inputs_from_rotor_speeds(&w));
            assert!((back - w.map(|x| x * x)).norm() < 1e-6);
        }
    }
}
