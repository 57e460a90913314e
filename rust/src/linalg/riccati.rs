//! Discrete algebraic Riccati equation by the structure-preserving doubling algorithm
//! (Chu, Fan, Lin, Wang, J. Phys. A 2004): quadratic convergence, no eigen-decomposition.

use super::{ensure_shape, ensure_square, ensure_symmetric_pd, ensure_symmetric_psd, symmetrize};
use crate::error::{ensure_finite, HdmpcError, Result};
use nalgebra::{Complex, DMatrix, Schur};

const MAX_DOUBLINGS: usize = 100;
const DOUBLING_TOL: f64 = 1e-13;

/// Eigenvalues by the real Schur form with an iteration cap: nalgebra's uncapped
/// `complex_eigenvalues` can cycle forever on matrices with repeated unit eigenvalues (the
/// disturbance-augmented models). Looser deflation thresholds are tried before giving up.
pub fn eigenvalues(a: &DMatrix<f64>) -> Result<Vec<Complex<f64>>> {
    let cap = 200 * a.nrows().max(1);
    [f64::EPSILON, 1e-13, 1e-11]
        .into_iter()
        .find_map(|eps| Schur::try_new(a.clone(), eps, cap))
        .map(|s| s.complex_eigenvalues().iter().copied().collect())
        .ok_or_else(|| HdmpcError::Solver("eigenvalue iteration did not converge".into()))
}

/// Largest modulus among the eigenvalues of a square matrix.
pub fn spectral_radius(a: &DMatrix<f64>) -> Result<f64> {
    Ok(eigenvalues(a)?.iter().map(|l| l.norm()).fold(0.0, f64::max))
}

/// PBH test: (A, B) is stabilisable iff rank [A − λI, B] = n for every eigenvalue |λ| ≥ 1.
pub fn is_stabilizable(a: &DMatrix<f64>, b: &DMatrix<f64>) -> Result<bool> {
    let n = a.nrows();
    let m = b.ncols();
    let scale = a.amax().max(b.amax()).max(1.0);
    Ok(eigenvalues(a)?
        .iter()
        .filter(|l| l.norm() >= 1.0 - 1e-10)
        .all(|&lambda| {
            let mut pbh = DMatrix::<Complex<f64>>::zeros(n, n + m);
            for i in 0..n {
                for j in 0..n {
                    pbh[(i, j)] = Complex::new(a[(i, j)], 0.0);
                }
                pbh[(i, i)] -= lambda;
                for j in 0..m {
                    pbh[(i, n + j)] = Complex::new(b[(i, j)], 0.0);
                }
            }
            pbh.svd(false, false).rank(1e-9 * scale) == n
        }))
}

fn check_lq_data(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<()> {
    ensure_square("a", a)?;
    let n = a.nrows();
    ensure_shape("b", b, n, b.ncols())?;
    ensure_shape("q", q, n, n)?;
    ensure_shape("r", r, b.ncols(), b.ncols())?;
    ensure_finite("a", a.iter())?;
    ensure_finite("b", b.iter())?;
    ensure_symmetric_psd("q", q)?;
    ensure_symmetric_pd("r", r)
}

/// Stabilising solution X of X = AᵀXA − AᵀXB(R + BᵀXB)⁻¹BᵀXA + Q.
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>> {
    check_lq_data(a, b, q, r)?;
    if !is_stabilizable(a, b)? {
        return Err(HdmpcError::NotStabilizable {
            what: "(a, b): expected a stabilisable pair; an unstable mode is not reachable".into(),
        });
    }
    let n = a.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let r_inv = symmetrize(r)
        .cholesky()
        .map(|c| c.inverse())
        .ok_or_else(|| HdmpcError::invalid("r", "a positive definite matrix"))?;
    let mut ak = a.clone();
    let mut gk = b * r_inv * b.transpose();
    let mut hk = symmetrize(q);
    for _ in 0..MAX_DOUBLINGS {
        let w = (&id + &gk * &hk).lu();
        let w_inv_a = w.solve(&ak).ok_or_else(not_stabilizing)?;
        let w_inv_g = w.solve(&gk).ok_or_else(not_stabilizing)?;
        let h_next = symmetrize(&(&hk + ak.transpose() * &hk * &w_inv_a));
        gk = symmetrize(&(&gk + &ak * w_inv_g * ak.transpose()));
        ak = &ak * w_inv_a;
        let step = (&h_next - &hk).amax();
        hk = h_next;
        if !hk.iter().all(|v| v.is_finite()) {
            return Err(not_stabilizing());
        }
        if step <= DOUBLING_TOL * hk.amax().max(1.0) {
            let gain = lqr_gain(a, b, r, &hk)?;
            if spectral_radius(&(a - b * gain))? < 1.0 {
                return Ok(hk);
            }
            return Err(not_stabilizing());
        }
    }
    Err(not_stabilizing())
}

fn not_stabilizing() -> HdmpcError {
    HdmpcError::NotStabilizable {
        what: "(a, b, q): expected data with a stabilising Riccati solution ((q, a) detectable)"
            .into(),
    }
}

fn lqr_gain(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    r: &DMatrix<f64>,
    x: &DMatrix<f64>,
) -> Result<DMatrix<f64>> {
    let bt_x = b.transpose() * x;
    (r + &bt_x * b)
        .lu()
        .solve(&(bt_x * a))
        .ok_or_else(not_stabilizing)
}

/// Infinite-horizon discrete LQR: returns (K, X) with u = −K x and X the Riccati solution.
pub fn dlqr(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
    let x = dare(a, b, q, r)?;
    Ok((lqr_gain(a, b, r, &x)?, x))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn residual(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        r: &DMatrix<f64>,
        x: &DMatrix<f64>,
    ) -> f64 {
        let bt_x = b.transpose() * x;
        let k = (r + &bt_x * b).lu().solve(&(&bt_x * a)).unwrap();
        (a.transpose() * x * a - a.transpose() * x * b * k + q - x).amax()
    }

    #[test]
    fn solves_unstable_double_integrator() {
        let a = DMatrix::from_row_slice(2, 2, &[1.1, 1.0, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let q = DMatrix::identity(2, 2);
        let r = DMatrix::from_element(1, 1, 0.1);
        let (k, x) = dlqr(&a, &b, &q, &r).unwrap();
        assert!(residual(&a, &b, &q, &r, &x) < 1e-9);
        assert!(spectral_radius(&(&a - &b * k)).unwrap() < 1.0);
    }

    #[test]
    fn scalar_matches_closed_form() {
        // x = a²x − a²x²b²/(r + b²x) + q  →  b²x² + (r − a²r − qb²)x − qr = 0
        let (a, b, q, r) = (1.2_f64, 0.5_f64, 2.0_f64, 0.3_f64);
        let c1 = r - a * a * r - q * b * b;
        let expected = (-c1 + (c1 * c1 + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
        let x = dare(
            &DMatrix::from_element(1, 1, a),
            &DMatrix::from_element(1, 1, b),
            &DMatrix::from_element(1, 1, q),
            &DMatrix::from_element(1, 1, r),
        )
        .unwrap();
        assert!((x[(0, 0)] - expected).abs() < 1e-10);
    }

    #[test]
    fn refuses_unreachable_unstable_mode() {
        let a = DMatrix::from_row_slice(2, 2, &[1.5, 0.0, 0.0, 0.5]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let err = dare(&a, &b, &DMatrix::identity(2, 2), &DMatrix::identity(1, 1)).unwrap_err();
        assert!(matches!(err, HdmpcError::NotStabilizable { .. }));
    }

    #[test]
    fn terminates_on_repeated_unit_eigenvalues() {
        // The transpose of a disturbance-augmented model [[A, I], [0, I]], which made nalgebra's
        // uncapped Schur iteration cycle.
        let mut aug = DMatrix::<f64>::identity(8, 8);
        for (i, v) in [0.97, 0.966, 0.979, 0.98].into_iter().enumerate() {
            aug[(i, i)] = v;
            aug[(i, i + 4)] = 1.0;
        }
        aug[(0, 2)] = 0.02;
        aug[(1, 3)] = 0.019;
        let at = aug.transpose();
        let c = DMatrix::<f64>::identity(8, 4);
        let x = dare(&at, &c, &DMatrix::identity(8, 8), &DMatrix::identity(4, 4)).unwrap();
        assert!(x.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn refuses_indefinite_r() {
        let a = DMatrix::identity(1, 1) * 0.5;
        let err = dare(&a, &a, &a, &DMatrix::from_element(1, 1, -1.0)).unwrap_err();
        assert!(matches!(err, HdmpcError::InvalidValue { arg: "r", .. }));
    }
}
