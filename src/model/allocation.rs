//! From rotor speeds squared to the seeds' inputs (u1, u2, u3, u4) and back, for any rotor
//! geometry.
//!
//! u1 is the collective thrust (N, along body −z), u2..u4 the roll, pitch and yaw torques (N·m,
//! body FRD). Rotor i at (xᵢ, yᵢ) in the plane of the centre of gravity, with thrust coefficient
//! bᵢ, drag coefficient dᵢ and spin sᵢ (+1 clockwise seen from above), pushes bᵢΩᵢ² along −z, so
//! its torque is r × F = (−yᵢ·bᵢΩᵢ², xᵢ·bᵢΩᵢ², 0), and its drag reaction is −sᵢdᵢΩᵢ² about z:
//!
//! u1 = Σ bᵢΩᵢ², u2 = Σ −yᵢbᵢΩᵢ², u3 = Σ xᵢbᵢΩᵢ², u4 = Σ −sᵢdᵢΩᵢ².
//!
//! For the "+" frame this is the thesis's eq. 3-12:
//! u1 = bΣω², u2 = bl(ω4² − ω2²), u3 = bl(ω1² − ω3²), u4 = d(−ω1² + ω2² − ω3² + ω4²).
//!
//! The 4×n matrix is inverted exactly for a quadrotor and by the Moore-Penrose pseudo-inverse
//! Mᵀ(MMᵀ)⁻¹ (the least-squares rotor speeds) for a hexa- or octorotor.
//!
//! It knows rotors only: a vehicle's allocation, `Allocation::new(&vehicle)`, is built in
//! `vehicle.rs`, which resolves the vehicle's rotors, so the dependency runs one way.

use nalgebra::{DVector, DVectorView, Matrix4, Matrix4xX, MatrixXx4, Vector3, Vector4};

/// The most rotors a vehicle may have.
pub const MAX_ROTORS: usize = 8;

/// One rotor: where it sits, which way it spins, and how hard it pushes and drags.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rotor {
    /// Position of the rotor axis in body FRD, m (z = 0: rotors in the plane of the CoG).
    pub position: Vector3<f64>,
    /// +1 when it spins clockwise seen from above (angular momentum along body +z, down), −1
    /// otherwise. Its drag torque on the body is −spin·dΩ² about z; PX4's CA_ROTORn_KM has the
    /// sign of −spin.
    pub spin: f64,
    /// b, N·s²: thrust bΩ².
    pub thrust_coefficient: f64,
    /// d, N·m·s²: drag torque dΩ².
    pub drag_coefficient: f64,
}

/// Why a rotor geometry cannot fly.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct GeometryError(pub String);

/// Rotor speeds (or their squares, or their accelerations), one per rotor in motor order.
pub trait PerRotor {
    fn per_rotor(&self) -> &[f64];
}

impl PerRotor for [f64] {
    fn per_rotor(&self) -> &[f64] {
        self
    }
}

impl<const N: usize> PerRotor for [f64; N] {
    fn per_rotor(&self) -> &[f64] {
        self
    }
}

impl PerRotor for Vec<f64> {
    fn per_rotor(&self) -> &[f64] {
        self
    }
}

impl PerRotor for Vector4<f64> {
    fn per_rotor(&self) -> &[f64] {
        self.as_slice()
    }
}

impl PerRotor for DVector<f64> {
    fn per_rotor(&self) -> &[f64] {
        self.as_slice()
    }
}

/// How the collective thrust is spread over the rotors with no torque.
#[derive(Clone, Debug, PartialEq)]
pub enum Collective {
    /// Every rotor the same Ω²: the collective thrust per Ω² is Σbᵢ (the value here). The rotors
    /// all have the same b and, spun equally, give no torque (every preset, any symmetric
    /// layout).
    Uniform(f64),
    /// Ω² per newton of each rotor, the inverse allocation of (1, 0, 0, 0); all positive.
    Shaped(DVector<f64>),
}

/// The 4×n map M with [u1, u2, u3, u4] = M·[Ω1², …, Ωn²], and its (pseudo-)inverse.
#[derive(Clone, Debug, PartialEq)]
pub struct Allocation {
    /// M, 4×n.
    pub forward: Matrix4xX<f64>,
    /// n×4: M⁻¹ for a quadrotor, Mᵀ(MMᵀ)⁻¹ otherwise; M·inverse = I.
    pub inverse: MatrixXx4<f64>,
    pub collective: Collective,
}

/// Relative size below which a direction of M counts as missing.
const SINGULAR: f64 = 1e-6;

impl Allocation {
    /// The allocation of `rotors`, refused when they cannot give independent thrust and roll,
    /// pitch and yaw torques, or when some rotor would have to pull downward to hover.
    pub fn from_rotors(rotors: &[Rotor]) -> Result<Self, GeometryError> {
        let n = rotors.len();
        if !(4..=MAX_ROTORS).contains(&n) {
            return Err(GeometryError(format!(
                "{n} rotors: a vehicle needs 4 to {MAX_ROTORS} to control thrust, roll, pitch and \
                 yaw"
            )));
        }
        for (i, r) in rotors.iter().enumerate() {
            let k = i + 1;
            if !(r.position.iter().all(|c| c.is_finite())) {
                return Err(GeometryError(format!("rotor {k}: position is not finite")));
            }
            if !(r.thrust_coefficient.is_finite() && r.thrust_coefficient > 0.0) {
                return Err(GeometryError(format!(
                    "rotor {k}: thrust_coefficient = {} must be finite and positive",
                    r.thrust_coefficient
                )));
            }
            if !(r.drag_coefficient.is_finite() && r.drag_coefficient > 0.0) {
                return Err(GeometryError(format!(
                    "rotor {k}: drag_coefficient = {} must be finite and positive",
                    r.drag_coefficient
                )));
            }
            if r.spin.abs() != 1.0 {
                return Err(GeometryError(format!("rotor {k}: spin must be +1 or -1")));
            }
        }
        let mut forward = Matrix4xX::zeros(n);
        for (i, rotor) in rotors.iter().enumerate() {
            let b = rotor.thrust_coefficient;
            // thrust (0, 0, −bΩ²) at r gives torque r × F = (−y·bΩ², x·bΩ², 0)
            forward[(0, i)] = b;
            forward[(1, i)] = -rotor.position.y * b;
            forward[(2, i)] = rotor.position.x * b;
            forward[(3, i)] = -rotor.spin * rotor.drag_coefficient;
        }
        check_rank(&forward, rotors)?;
        let inverse = if n == 4 {
            let m = Matrix4::from_iterator(forward.iter().cloned());
            let inv = m
                .try_inverse()
                .ok_or_else(|| GeometryError("the 4×4 allocation is singular".into()))?;
            MatrixXx4::from_iterator(4, inv.iter().cloned())
        } else {
            let mt = forward.transpose();
            let gram: Matrix4<f64> = &forward * &mt;
            let gram_inv = gram
                .try_inverse()
                .ok_or_else(|| GeometryError("the allocation is singular".into()))?;
            mt * gram_inv
        };
        let collective = collective(rotors, &forward, &inverse)?;
        Ok(Self {
            forward,
            inverse,
            collective,
        })
    }

    pub fn rotor_count(&self) -> usize {
        self.forward.ncols()
    }

    /// (u1, u2, u3, u4) produced by rotor speeds `rotor_speed` (rad/s).
    pub fn inputs_from_rotor_speeds(&self, rotor_speed: &(impl PerRotor + ?Sized)) -> Vector4<f64> {
        let w = rotor_speed.per_rotor();
        let n = self.rotor_count();
        assert_eq!(w.len(), n, "one speed per rotor");
        // on the stack: the plant calls this four times per physics step
        let mut squares = [0.0; MAX_ROTORS];
        for (s, w) in squares.iter_mut().zip(w) {
            *s = w * w;
        }
        &self.forward * DVectorView::from_slice(&squares[..n], n)
    }

    /// (u1, u2, u3, u4) produced by rotor speeds squared `squares` (rad²/s²).
    pub fn inputs_from_squares(&self, squares: &DVector<f64>) -> Vector4<f64> {
        &self.forward * squares
    }

    /// Rotor speeds squared that produce `inputs` = (u1, u2, u3, u4), the least-squares ones
    /// with more than four rotors; entries may be negative when the request is not achievable.
    pub fn rotor_speeds_squared(&self, inputs: &Vector4<f64>) -> DVector<f64> {
        &self.inverse * inputs
    }
}

/// Refuses a geometry whose M lacks a direction: names the combination of thrust and torques
/// the rotors cannot produce on its own.
fn check_rank(forward: &Matrix4xX<f64>, rotors: &[Rotor]) -> Result<(), GeometryError> {
    // each row in its own units, so that a small vehicle is not "nearly singular"
    let mut scaled = forward.clone();
    for row in 0..4 {
        let size = scaled.row(row).amax();
        if size == 0.0 {
            return Err(GeometryError(missing(row, rotors)));
        }
        scaled.row_mut(row).scale_mut(1.0 / size);
    }
    let svd = nalgebra::SVD::new(scaled.transpose(), false, true);
    let sigma = &svd.singular_values;
    let (k, smallest) = sigma.argmin();
    if smallest > SINGULAR * sigma.max() {
        return Ok(());
    }
    // the left null vector of M: the combination of (u1..u4) no rotor speeds can change alone
    let v_t = svd.v_t.expect("asked for V");
    let null = v_t.row(k);
    let names = ["thrust", "roll torque", "pitch torque", "yaw torque"];
    let tied: Vec<&str> = (0..4)
        .filter(|&i| null[i].abs() > 1e-3)
        .map(|i| names[i])
        .collect();
    let mut why = format!(
        "the allocation is singular: {} cannot be controlled independently",
        tied.join(" and ")
    );
    if rotors.iter().all(|r| r.spin == rotors[0].spin) {
        why.push_str(" (every rotor spins the same way)");
    }
    Err(GeometryError(why))
}

fn missing(row: usize, rotors: &[Rotor]) -> String {
    let same_spin = rotors.iter().all(|r| r.spin == rotors[0].spin);
    match row {
        1 => "no rotor is off the x axis (every y = 0): no roll torque".into(),
        2 => "no rotor is off the y axis (every x = 0): no pitch torque".into(),
        3 if same_spin => "every rotor spins the same way: no yaw torque".into(),
        _ => "the allocation is singular".into(),
    }
}

fn collective(
    rotors: &[Rotor],
    forward: &Matrix4xX<f64>,
    inverse: &MatrixXx4<f64>,
) -> Result<Collective, GeometryError> {
    let b0 = rotors[0].thrust_coefficient;
    if rotors.iter().all(|r| r.thrust_coefficient == b0) {
        // the torque of equal rotor speeds, against what the rotors can do
        let sums: Vec<(f64, f64)> = (1..4)
            .map(|row| {
                let r = forward.row(row);
                (r.sum(), r.abs().sum())
            })
            .collect();
        if sums.iter().all(|(s, a)| s.abs() <= 1e-12 * a) {
            return Ok(Collective::Uniform(rotors.len() as f64 * b0));
        }
    }
    let shape = inverse.column(0).into_owned();
    if let Some(i) = (0..shape.len()).find(|&i| shape[i] <= 0.0) {
        return Err(GeometryError(format!(
            "rotor {} would have to push downward for a level hover without torque: the \
             centre of gravity (the origin of the rotor positions) must lie within the rotors",
            i + 1
        )));
    }
    Ok(Collective::Shaped(shape))
}

#[cfg(test)]
mod tests {
    use super::*;
    // the tests build their rotors from vehicles, as the autopilot and the plant do
    use crate::model::fixtures::{fl_cw, hexa, spec};
    use crate::model::vehicle::{FrameGeometry, RotorSpec, SpinDirection, Vehicle};

    fn quad(frame: FrameGeometry) -> Vehicle {
        Vehicle {
            frame,
            ..Vehicle::draganflyer()
        }
    }

    /// The allocation as it was hard-coded before the geometry became data.
    fn old_forward(frame: FrameGeometry, b: f64, d: f64, l: f64) -> Matrix4<f64> {
        let (pos, spin): ([(f64, f64); 4], [f64; 4]) = match frame {
            FrameGeometry::Plus => (
                [(l, 0.0), (0.0, l), (-l, 0.0), (0.0, -l)],
                [1., -1., 1., -1.],
            ),
            FrameGeometry::X => {
                let a = l / std::f64::consts::SQRT_2;
                ([(a, a), (-a, -a), (a, -a), (-a, a)], [-1., -1., 1., 1.])
            }
        };
        let mut m = Matrix4::zeros();
        for i in 0..4 {
            m[(0, i)] = b;
            m[(1, i)] = -pos[i].1 * b;
            m[(2, i)] = pos[i].0 * b;
            m[(3, i)] = -spin[i] * d;
        }
        m
    }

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
    fn presets_expand_to_the_old_hard_coded_matrices_exactly() {
        for frame in [FrameGeometry::Plus, FrameGeometry::X] {
            let v = quad(frame);
            let a = Allocation::new(&v);
            let old = old_forward(
                frame,
                v.thrust_coefficient,
                v.drag_coefficient,
                v.arm_length,
            );
            let old_inverse = old.try_inverse().unwrap();
            for i in 0..4 {
                for j in 0..4 {
                    assert_eq!(a.forward[(i, j)].to_bits(), old[(i, j)].to_bits());
                    assert_eq!(a.inverse[(i, j)].to_bits(), old_inverse[(i, j)].to_bits());
                }
            }
            assert_eq!(
                a.collective,
                Collective::Uniform(4.0 * v.thrust_coefficient)
            );
            // the same products as the old static matrices, bit for bit
            let w = Vector4::new(150.0, 260.0, 199.0, 310.0);
            let old_u = old * w.map(|x| x * x);
            let u = a.inputs_from_rotor_speeds(&w);
            assert_eq!(u, old_u);
            let old_w2 = old_inverse * old_u;
            let w2 = a.rotor_speeds_squared(&u);
            assert_eq!(w2.as_slice(), old_w2.as_slice());
        }
    }

    #[test]
    fn x_frame_rolls_right_with_the_left_rotors_and_yaws_with_the_ccw_pair() {
        let a = Allocation::new(&quad(FrameGeometry::X));
        // motors 2 (back-left) and 3 (front-left) up: positive roll (right side down)
        let u = a.inputs_from_rotor_speeds(&Vector4::new(200.0, 210.0, 210.0, 200.0));
        assert!(u[1] > 0.0 && u[2].abs() < 1e-12);
        // motors 1 and 2 (CCW) up: positive yaw (clockwise seen from above)
        let u = a.inputs_from_rotor_speeds(&Vector4::new(210.0, 210.0, 200.0, 200.0));
        assert!(u[3] > 0.0 && u[1].abs() < 1e-12 && u[2].abs() < 1e-12);
    }

    #[test]
    fn fl_cw_quad_torques_come_from_its_own_numbering() {
        let a = Allocation::new(&fl_cw());
        assert!(matches!(a.collective, Collective::Uniform(_)));
        // 1 (front-left) and 4 (back-left) up: roll right
        let u = a.inputs_from_rotor_speeds(&[210.0, 200.0, 200.0, 210.0]);
        assert!(u[1] > 0.0 && u[2].abs() < 1e-12 && u[3].abs() < 1e-12);
        // 1 and 2 (the front) up: pitch up
        let u = a.inputs_from_rotor_speeds(&[210.0, 210.0, 200.0, 200.0]);
        assert!(u[2] > 0.0 && u[1].abs() < 1e-12 && u[3].abs() < 1e-12);
        // 2 and 4 (CCW) up: positive yaw
        let u = a.inputs_from_rotor_speeds(&[200.0, 210.0, 200.0, 210.0]);
        assert!(u[3] > 0.0 && u[1].abs() < 1e-12 && u[2].abs() < 1e-12);
    }

    #[test]
    fn allocation_times_inverse_is_the_identity() {
        for v in [
            quad(FrameGeometry::Plus),
            quad(FrameGeometry::X),
            fl_cw(),
            hexa(),
        ] {
            let a = Allocation::new(&v);
            let product = &a.forward * &a.inverse;
            assert!(
                (product - Matrix4::identity()).abs().max() < 1e-12,
                "{}: {}",
                a.rotor_count(),
                &a.forward * &a.inverse
            );
            if a.rotor_count() == 4 {
                // and the other way round: the rotor speeds come back
                let w = DVector::from_vec(vec![150.0, 260.0, 199.0, 310.0]);
                let back = a.rotor_speeds_squared(&a.inputs_from_rotor_speeds(&w));
                assert!((back - w.map(|x| x * x)).norm() < 1e-6);
            }
        }
    }

    #[test]
    fn hexa_pseudo_inverse_is_the_least_squares_split() {
        let v = hexa();
        let a = Allocation::new(&v);
        assert_eq!(a.rotor_count(), 6);
        assert!(matches!(a.collective, Collective::Uniform(_)));
        // a pure thrust is shared equally
        let w2 = a.rotor_speeds_squared(&Vector4::new(6.0, 0.0, 0.0, 0.0));
        for x in w2.iter() {
            assert!((x - 6.0 / (6.0 * v.thrust_coefficient)).abs() < 1e-6 * x);
        }
        // a torque request is met with no thrust change
        let u = Vector4::new(0.0, 0.01, -0.02, 0.003);
        let back = a.inputs_from_squares(&a.rotor_speeds_squared(&u));
        assert!((back - u).norm() < 1e-12);
    }

    #[test]
    fn per_rotor_coefficients_enter_the_matrix() {
        let mut v = fl_cw();
        v.rotor[2].thrust_coefficient = Some(4e-5);
        v.rotor[2].drag_coefficient = Some(1.2e-6);
        let a = Allocation::new(&v);
        assert_eq!(a.forward[(0, 2)], 4e-5);
        assert_eq!(a.forward[(3, 2)], -1.2e-6);
        assert_eq!(a.forward[(0, 0)], v.thrust_coefficient);
        // an uneven vehicle hovers with uneven rotors but no torque
        let Collective::Shaped(shape) = &a.collective else {
            panic!("not uniform")
        };
        let u = a.inputs_from_squares(&(shape * 4.9));
        assert!((u - Vector4::new(4.9, 0.0, 0.0, 0.0)).norm() < 1e-12);
        assert!(shape[2] < shape[0]);
    }

    #[test]
    fn geometries_that_cannot_fly_are_refused_with_the_reason() {
        use SpinDirection::{Ccw, Cw};
        let refuse = |rotor: Vec<RotorSpec>| {
            let v = Vehicle {
                rotor,
                ..Vehicle::draganflyer()
            };
            Allocation::from_rotors(&v.rotors()).unwrap_err().0
        };
        // every rotor the same way: yaw tied to thrust
        let e = refuse(vec![
            spec(0.2, 0.2, Cw),
            spec(-0.2, -0.2, Cw),
            spec(0.2, -0.2, Cw),
            spec(-0.2, 0.2, Cw),
        ]);
        assert!(e.contains("yaw") && e.contains("same way"), "{e}");
        // the CW pair on one side: roll and yaw tied
        let e = refuse(vec![
            spec(0.2, 0.2, Cw),
            spec(-0.2, 0.2, Cw),
            spec(0.2, -0.2, Ccw),
            spec(-0.2, -0.2, Ccw),
        ]);
        eprintln!("{e}");
        assert!(e.contains("singular") && e.contains("roll"), "{e}");
        // all on a line along x
        let e = refuse(vec![
            spec(0.3, 0.0, Cw),
            spec(0.1, 0.0, Ccw),
            spec(-0.1, 0.0, Cw),
            spec(-0.3, 0.0, Ccw),
        ]);
        assert!(e.contains("roll"), "{e}");
        // three rotors
        let e = refuse(vec![
            spec(0.2, 0.0, Cw),
            spec(-0.1, 0.2, Ccw),
            spec(-0.1, -0.2, Cw),
        ]);
        assert!(e.contains("3 rotors"), "{e}");
        // the centre of gravity outside the rotors
        let e = refuse(vec![
            spec(1.2, 0.2, Cw),
            spec(1.2, -0.2, Ccw),
            spec(0.8, -0.2, Cw),
            spec(0.8, 0.2, Ccw),
        ]);
        eprintln!("{e}");
        assert!(e.contains("downward"), "{e}");
    }
}
