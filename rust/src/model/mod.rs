//! Linear time-invariant models: zero-order-hold discretisation and steady-state targets.

use crate::error::{ensure_finite, ensure_vector, HdmpcError, Result};
use crate::linalg::{ensure_shape, ensure_square, expm};
use crate::qp::active_set::ActiveSetQp;
use nalgebra::{DMatrix, DVector};
use std::ops::AddAssign;

/// x⁺ = A x + B u (discrete) or ẋ = A x + B u (continuous), y = C x + D u.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearModel {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
}

impl LinearModel {
    /// Checks shapes and finiteness; every error names the offending matrix.
    pub fn new(a: DMatrix<f64>, b: DMatrix<f64>, c: DMatrix<f64>, d: DMatrix<f64>) -> Result<Self> {
        ensure_square("a", &a)?;
        let (nx, nu, ny) = (a.nrows(), b.ncols(), c.nrows());
        ensure_shape("b", &b, nx, nu)?;
        ensure_shape("c", &c, ny, nx)?;
        ensure_shape("d", &d, ny, nu)?;
        for (name, m) in [("a", &a), ("b", &b), ("c", &c), ("d", &d)] {
            ensure_finite(name, m.iter())?;
        }
        Ok(Self { a, b, c, d })
    }

    pub fn nx(&self) -> usize {
        self.a.nrows()
    }

    pub fn nu(&self) -> usize {
        self.b.ncols()
    }

    /// Exact discretisation for inputs held constant over each sample of `ts` seconds:
    /// exp([[A, B], [0, 0]] ts) = [[Ad, Bd], [0, I]].
    pub fn discretize_zoh(&self, ts: f64) -> Result<Self> {
        if !(ts.is_finite() && ts > 0.0) {
            return Err(HdmpcError::invalid("ts", "a finite sampling time > 0 s"));
        }
        let (nx, nu) = (self.nx(), self.nu());
        let mut block = DMatrix::zeros(nx + nu, nx + nu);
        block.view_mut((0, 0), (nx, nx)).copy_from(&(&self.a * ts));
        block.view_mut((0, nx), (nx, nu)).copy_from(&(&self.b * ts));
        let e = expm(&block)?;
        Ok(Self {
            a: e.view((0, 0), (nx, nx)).into_owned(),
            b: e.view((0, nx), (nx, nu)).into_owned(),
            c: self.c.clone(),
            d: self.d.clone(),
        })
    }
}

/// The steady-state equations' matrix [I − A, −B; H, 0] (rows: n_x + n_r, columns: n_x + n_u),
/// after checking shapes and finiteness of A, B and H.
pub fn target_matrix(a: &DMatrix<f64>, b: &DMatrix<f64>, h: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    ensure_square("a", a)?;
    let (nx, nu, nr) = (a.nrows(), b.ncols(), h.nrows());
    ensure_shape("b", b, nx, nu)?;
    ensure_shape("h", h, nr, nx)?;
    for (name, m) in [("a", a), ("b", b), ("h", h)] {
        ensure_finite(name, m.iter())?;
    }
    let mut m = DMatrix::zeros(nx + nr, nx + nu);
    m.view_mut((0, 0), (nx, nx))
        .copy_from(&(DMatrix::identity(nx, nx) - a));
    m.view_mut((0, nx), (nx, nu)).copy_from(&(-b));
    m.view_mut((nx, 0), (nr, nx)).copy_from(h);
    Ok(m)
}

/// Pseudo-inverse of a finite matrix; the SVD iteration is capped, so no input can hang it.
pub fn pseudo_inverse(m: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    let svd = nalgebra::SVD::try_new(
        m.clone(),
        true,
        true,
        f64::EPSILON,
        100 * (m.nrows() + m.ncols()),
    )
    .ok_or_else(|| HdmpcError::Solver("singular value decomposition did not converge".into()))?;
    svd.pseudo_inverse(1e-12 * m.amax().max(1.0))
        .map_err(|e| HdmpcError::Solver(e.to_string()))
}

/// Steady state (x_s, u_s) of x⁺ = A x + B u + c with H x_s = r:
/// [I − A, −B; H, 0] [x_s; u_s] = [c; r], solved in the least-squares, minimum-norm sense when the
/// system is not square. Returns the pair and the residual norm of the equations.
pub fn steady_state_target(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    h: &DMatrix<f64>,
    c: &DVector<f64>,
    r: &DVector<f64>,
) -> Result<(DVector<f64>, DVector<f64>, f64)> {
    let m = target_matrix(a, b, h)?;
    let (nx, nu, nr) = (a.nrows(), b.ncols(), h.nrows());
    ensure_vector("c", c.as_slice(), nx)?;
    ensure_vector("r", r.as_slice(), nr)?;
    let mut rhs = DVector::zeros(nx + nr);
    rhs.rows_mut(0, nx).copy_from(c);
    rhs.rows_mut(nx, nr).copy_from(r);
    let sol = pseudo_inverse(&m)? * &rhs;
    let residual = (&m * &sol - &rhs).norm();
    Ok((
        sol.rows(0, nx).into_owned(),
        sol.rows(nx, nu).into_owned(),
        residual,
    ))
}

/// The target calculation under limits (Muske & Badgwell, J. Process Control 12, 2002): for a
/// set-point no admissible steady state reaches, the steady state closest to it,
///
/// ```text
/// min ‖H x_s − r‖² + ε(‖x_s‖² + ‖u_s‖²)  s.t.  (I − A) x_s − B u_s = d,  limits on x_s, u_s
/// ```
///
/// as a dense QP for the active-set solver, built once (ε keeps the Hessian definite), beside the
/// least-squares map of `steady_state_target`, also built once: `target` is the standard target
/// calculation of the regulator and the distributed schemes' target layer (least squares, this
/// QP where that leaves the limits).
pub struct AdmissibleTarget {
    qp: ActiveSetQp,
    tracked: DMatrix<f64>,
    b_in: Vec<f64>,
    least_squares: DMatrix<f64>,
    lower: Vec<f64>,
    upper: Vec<f64>,
}

const TARGET_REGULARIZATION: f64 = 1e-8;

impl AdmissibleTarget {
    /// `bounds`: x_min, x_max, u_min, u_max (±∞ allowed: no row).
    pub fn new(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        tracked: &DMatrix<f64>,
        bounds: &[DVector<f64>; 4],
    ) -> Result<Self> {
        let (nx, nu) = (a.nrows(), b.ncols());
        ensure_square("a", a)?;
        ensure_shape("b", b, nx, nu)?;
        ensure_shape("h", tracked, tracked.nrows(), nx)?;
        for (arg, v, n) in [
            ("x_min", &bounds[0], nx),
            ("x_max", &bounds[1], nx),
            ("u_min", &bounds[2], nu),
            ("u_max", &bounds[3], nu),
        ] {
            // ±∞ is allowed (no limit), NaN is not.
            if v.len() != n {
                return Err(HdmpcError::dimension(
                    arg,
                    format!("({n},)"),
                    format!("({},)", v.len()),
                ));
            }
            if v.iter().any(|x| x.is_nan()) {
                return Err(HdmpcError::invalid(arg, "no NaN"));
            }
        }
        let n = nx + nu;
        let mut h = DMatrix::identity(n, n) * (2.0 * TARGET_REGULARIZATION);
        let hth = tracked.transpose() * tracked * 2.0;
        h.view_mut((0, 0), (nx, nx)).add_assign(&hth);
        let mut a_eq = DMatrix::zeros(nx, n);
        a_eq.view_mut((0, 0), (nx, nx))
            .copy_from(&(DMatrix::identity(nx, nx) - a));
        a_eq.view_mut((0, nx), (nx, nu)).copy_from(&(-b));
        let [x_lo, x_hi, u_lo, u_hi] = bounds;
        let (lo, hi): (Vec<f64>, Vec<f64>) = (
            x_lo.iter().chain(u_lo.iter()).copied().collect(),
            x_hi.iter().chain(u_hi.iter()).copied().collect(),
        );
        let mut rows = Vec::new();
        let mut b_in = Vec::new();
        for (k, (&l, &u)) in lo.iter().zip(&hi).enumerate() {
            if u.is_finite() {
                rows.push((k, 1.0));
                b_in.push(u);
            }
            if l.is_finite() {
                rows.push((k, -1.0));
                b_in.push(-l);
            }
        }
        let mut a_in = DMatrix::zeros(rows.len(), n);
        for (i, &(k, sign)) in rows.iter().enumerate() {
            a_in[(i, k)] = sign;
        }
        let qp = ActiveSetQp::new(h, a_eq, a_in, 200)?;
        Ok(Self {
            qp,
            tracked: tracked.clone(),
            b_in,
            least_squares: pseudo_inverse(&target_matrix(a, b, tracked)?)?,
            lower: lo,
            upper: hi,
        })
    }

    /// (x_s; u_s) stacked for the additive term `c` and the set-point deviation `r`, and whether
    /// the least-squares target left the limits (then the closest admissible steady state, if
    /// there is one).
    pub fn target(&mut self, c: &[f64], r: &[f64]) -> Result<(DVector<f64>, bool)> {
        let nx = self.tracked.ncols();
        ensure_vector("c", c, nx)?;
        ensure_vector("r", r, self.tracked.nrows())?;
        let rhs = DVector::from_iterator(nx + r.len(), c.iter().chain(r).copied());
        let target = &self.least_squares * &rhs;
        let outside = target
            .iter()
            .zip(self.lower.iter().zip(&self.upper))
            .any(|(&v, (&lo, &hi))| v < lo || v > hi);
        if !outside {
            return Ok((target, false));
        }
        let limited = self.solve(c, rhs.rows(nx, r.len()))?;
        Ok((limited.unwrap_or(target), true))
    }

    /// (x_s; u_s) stacked, or None if the QP has no solution (no admissible steady state).
    pub fn solve(
        &mut self,
        d: &[f64],
        r: nalgebra::DVectorView<'_, f64>,
    ) -> Result<Option<DVector<f64>>> {
        let nx = self.tracked.ncols();
        ensure_vector("r", r.as_slice(), self.tracked.nrows())?;
        let mut g = vec![0.0; self.qp.n_variables()];
        let grad = self.tracked.transpose() * r * (-2.0);
        g[..nx].copy_from_slice(grad.as_slice());
        let sol = self.qp.solve(&g, d, &self.b_in, &[])?;
        Ok(sol.converged.then(|| DVector::from_vec(sol.x)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zoh_of_scalar_lag_is_exact() {
        let m = LinearModel::new(
            DMatrix::from_element(1, 1, -0.5),
            DMatrix::from_element(1, 1, 2.0),
            DMatrix::identity(1, 1),
            DMatrix::zeros(1, 1),
        )
        .unwrap();
        let d = m.discretize_zoh(3.0).unwrap();
        let ad = (-1.5f64).exp();
        assert!((d.a[(0, 0)] - ad).abs() < 1e-15);
        assert!((d.b[(0, 0)] - 2.0 * (1.0 - ad) / 0.5).abs() < 1e-14);
    }

    #[test]
    fn target_solves_square_system() {
        let a = DMatrix::from_row_slice(2, 2, &[0.9, 0.1, 0.0, 0.8]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let h = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let (xs, us, res) = steady_state_target(
            &a,
            &b,
            &h,
            &DVector::zeros(2),
            &DVector::from_element(1, 2.0),
        )
        .unwrap();
        assert!(res < 1e-12);
        assert!((xs[0] - 2.0).abs() < 1e-12);
        assert!((&a * &xs + &b * &us - &xs).norm() < 1e-12);
    }

    #[test]
    fn bad_sampling_time_is_refused() {
        let m = LinearModel::new(
            DMatrix::zeros(1, 1),
            DMatrix::zeros(1, 1),
            DMatrix::zeros(1, 1),
            DMatrix::zeros(1, 1),
        )
        .unwrap();
        assert!(matches!(
            m.discretize_zoh(-1.0),
            Err(HdmpcError::InvalidValue { arg: "ts", .. })
        ));
    }
}
