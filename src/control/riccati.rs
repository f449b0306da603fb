//! Discrete-time LQR: zero-order-hold discretisation and the discrete algebraic Riccati
//! equation P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q, solved by the structure-preserving doubling
//! algorithm (quadratic convergence: a few tens of iterations where the plain fixed-point
//! iteration needs thousands at 250 Hz).

use nalgebra::DMatrix;

/// Why a design failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RiccatiError {
    #[error("the Riccati iteration did not converge (is (A, B) stabilisable and Q, R positive?)")]
    NoConvergence,
    #[error("a matrix in the Riccati iteration is singular")]
    Singular,
    #[error("matrix sizes do not fit")]
    Shape,
}

/// (A_d, B_d) of ẋ = Ax + Bu held constant over `dt` (exact, via the matrix exponential).
pub fn discretise(a: &DMatrix<f64>, b: &DMatrix<f64>, dt: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let (n, m) = (a.nrows(), b.ncols());
    let mut big = DMatrix::zeros(n + m, n + m);
    big.view_mut((0, 0), (n, n)).copy_from(&(a * dt));
    big.view_mut((0, n), (n, m)).copy_from(&(b * dt));
    let e = big.exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, m)).into_owned(),
    )
}

/// The stabilising solution P of the discrete ARE.
pub fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, RiccatiError> {
    let n = a.nrows();
    if a.ncols() != n
        || b.nrows() != n
        || q.shape() != (n, n)
        || r.shape() != (b.ncols(), b.ncols())
    {
        return Err(RiccatiError::Shape);
    }
    let r_inv = r.clone().try_inverse().ok_or(RiccatiError::Singular)?;
    let identity = DMatrix::<f64>::identity(n, n);
    let mut ak = a.clone();
    let mut gk = b * &r_inv * b.transpose();
    let mut hk = q.clone();
    for _ in 0..200 {
        let w = (&identity + &gk * &hk)
            .try_inverse()
            .ok_or(RiccatiError::Singular)?;
        let aw = &ak * &w;
        let a_next = &aw * &ak;
        let g_next = &gk + &aw * &gk * ak.transpose();
        let h_next = &hk + ak.transpose() * &hk * &w * &ak;
        let change = (&h_next - &hk).norm();
        let scale = h_next.norm().max(1e-300);
        ak = a_next;
        gk = g_next;
        hk = h_next;
        if change <= 1e-13 * scale {
            // symmetrise away rounding
            return Ok((&hk + hk.transpose()) * 0.5);
        }
    }
    Err(RiccatiError::NoConvergence)
}

/// K = (R + BᵀPB)⁻¹BᵀPA, the gain of u = −Kx.
pub fn dlqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), RiccatiError> {
    let p = solve_dare(a, b, q, r)?;
    let btp = b.transpose() * &p;
    let k = (r + &btp * b).try_inverse().ok_or(RiccatiError::Singular)? * btp * a;
    Ok((k, p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_dare_has_the_closed_form() {
        // x' = a x + b u: P solves b²P² + (r(1 − a²) − q b²)P − q r = 0
        let (a, b, q, r) = (1.05, 0.5, 2.0, 0.3);
        let p = solve_dare(
            &DMatrix::from_element(1, 1, a),
            &DMatrix::from_element(1, 1, b),
            &DMatrix::from_element(1, 1, q),
            &DMatrix::from_element(1, 1, r),
        )
        .unwrap()[(0, 0)];
        let (qa, qb, qc) = (b * b, r * (1.0 - a * a) - q * b * b, -q * r);
        let expected = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
        assert!((p - expected).abs() < 1e-12 * expected, "{p} vs {expected}");
    }

    #[test]
    fn double_integrator_solution_satisfies_the_equation() {
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let (ad, bd) = discretise(&a, &b, 0.004);
        // ZOH of a double integrator is known exactly
        assert!(
            (ad[(0, 1)] - 0.004).abs() < 1e-15
                && (bd[(0, 0)] - 0.5 * 0.004f64.powi(2)).abs() < 1e-15
        );
        let q = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![10.0, 1.0]));
        let r = DMatrix::from_element(1, 1, 0.1);
        let (k, p) = dlqr_gain(&ad, &bd, &q, &r).unwrap();
        let btpb = (bd.transpose() * &p * &bd)[(0, 0)];
        let residual = ad.transpose() * &p * &ad
            - ad.transpose() * &p * &bd * (1.0 / (0.1 + btpb)) * bd.transpose() * &p * &ad
            + &q
            - &p;
        assert!(
            residual.norm() < 1e-8 * p.norm(),
            "residual {}",
            residual.norm()
        );
        let closed = &ad - &bd * &k;
        for ev in closed.complex_eigenvalues().iter() {
            assert!(ev.norm() < 1.0);
        }
    }
}
