//! An exact re-solve of a QP, min ½xᵀPx + qᵀx s.t. A_E x = b_E, A_I x ≤ b_I, on the rows that
//! were active at its last solution. Where q and b move little from one solve to the next (the
//! steady-state target of a plant whose disturbance estimate drifts) the active rows stay, and
//! the optimum is the solution of one linear system,
//!
//! ```text
//! [ P    A_Sᵀ ] [x]   [−q ]
//! [ A_S  0    ] [y] = [b_S],    S = E ∪ W (W: the kept active inequalities),
//! ```
//!
//! whose LDLᵀ factor is kept while S stays. The solution is taken only if it is optimal: the
//! inequalities outside W hold, the multipliers y_W are non-negative, and the system's residual
//! is within the tolerance (so the answer never rests on S being right). The factor is of the
//! regularised matrix (δ on the primal block, −δ on the other, quasi-definite: QDLDL factors it
//! in any order) and iterative refinement against the exact one removes δ's effect.

use super::csc::Triplets;
use clarabel::algebra::CscMatrix;
use clarabel::qdldl::{QDLDLFactorisation, QDLDLSettingsBuilder};

/// The regularisation δ of the factor (refinement takes it out).
const DELTA: f64 = 1e-9;
/// The KKT system's residual accepted, relative to the data's scale: refinement reaches the
/// rounding of a well-conditioned system; one it cannot bring this low goes to Clarabel.
const RESIDUAL_TOL: f64 = 1e-11;
/// Violation of a row outside S, and negative multiplier on one in S, accepted (relative):
/// a hundred times tighter than the interior-point method's 1e-8, which this path replaces.
const TOL: f64 = 1e-10;
const REFINEMENTS: usize = 8;

/// A by rows (the KKT matrix takes rows of A as columns; the residuals need A x).
#[derive(Clone, Debug)]
pub struct RowMajor {
    start: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl RowMajor {
    pub fn new(a: &CscMatrix<f64>) -> Self {
        let mut start = vec![0; a.m + 1];
        for &i in &a.rowval {
            start[i + 1] += 1;
        }
        for i in 0..a.m {
            start[i + 1] += start[i];
        }
        let mut next = start.clone();
        let (mut cols, mut vals) = (vec![0; a.nzval.len()], vec![0.0; a.nzval.len()]);
        for j in 0..a.n {
            for k in a.colptr[j]..a.colptr[j + 1] {
                let i = a.rowval[k];
                cols[next[i]] = j;
                vals[next[i]] = a.nzval[k];
                next[i] += 1;
            }
        }
        Self { start, cols, vals }
    }

    pub fn rows(&self) -> usize {
        self.start.len() - 1
    }

    fn row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        (self.start[i]..self.start[i + 1]).map(move |k| (self.cols[k], self.vals[k]))
    }

    fn dot(&self, i: usize, x: &[f64]) -> f64 {
        self.row(i).map(|(j, v)| v * x[j]).sum()
    }
}

/// The factor of the KKT matrix on the rows S.
pub struct KeptActiveSet {
    /// S: every equality row, then the kept inequality rows, ascending.
    rows: Vec<usize>,
    kept: Vec<bool>,
    factor: QDLDLFactorisation<f64>,
}

impl KeptActiveSet {
    /// The factor for the equalities and the inequality rows `active` (indices of A's rows,
    /// each ≥ n_eq); None if it cannot be factored (then every solve goes to the caller's
    /// method).
    pub fn new(p: &CscMatrix<f64>, a: &RowMajor, n_eq: usize, active: &[usize]) -> Option<Self> {
        let m = a.rows();
        let n = p.n;
        let rows: Vec<usize> = (0..n_eq).chain(active.iter().copied()).collect();
        let mut kept = vec![false; m];
        for &i in &rows {
            kept[i] = true;
        }
        let mut kkt = Triplets::default();
        for j in 0..n {
            for k in p.colptr[j]..p.colptr[j + 1] {
                if p.rowval[k] <= j {
                    kkt.push(p.rowval[k], j, p.nzval[k]);
                }
            }
            kkt.push(j, j, DELTA);
        }
        for (c, &i) in rows.iter().enumerate() {
            for (j, v) in a.row(i) {
                kkt.push(j, n + c, v);
            }
            kkt.push(n + c, n + c, -DELTA);
        }
        let size = n + rows.len();
        let signs: Vec<i8> = (0..size).map(|k| if k < n { 1 } else { -1 }).collect();
        let settings = QDLDLSettingsBuilder::default().Dsigns(signs).build().ok()?;
        let factor = QDLDLFactorisation::new(&kkt.into_csc(size, size), Some(settings)).ok()?;
        Some(Self { rows, kept, factor })
    }

    /// Whether S's inequality rows are `active`.
    pub fn holds(&self, n_eq: usize, active: &[usize]) -> bool {
        self.rows[n_eq..] == *active
    }

    /// The optimum (x, and z with one multiplier per row of A, zero outside S) if S's solution
    /// is optimal, else None.
    pub fn solve(
        &mut self,
        p: &CscMatrix<f64>,
        a: &RowMajor,
        q: &[f64],
        b: &[f64],
        n_eq: usize,
    ) -> Option<(Vec<f64>, Vec<f64>)> {
        let n = q.len();
        let rhs: Vec<f64> = q
            .iter()
            .map(|v| -v)
            .chain(self.rows.iter().map(|&i| b[i]))
            .collect();
        let scale = 1.0 + rhs.iter().fold(0.0, |acc: f64, v| acc.max(v.abs()));
        let mut xy = rhs.clone();
        self.factor.solve(&mut xy);
        for _ in 0..REFINEMENTS {
            let mut residual = self.residual(p, a, &rhs, &xy, n);
            if residual.iter().all(|r| r.abs() <= RESIDUAL_TOL * scale) {
                break;
            }
            self.factor.solve(&mut residual);
            xy.iter_mut().zip(&residual).for_each(|(v, d)| *v += d);
        }
        let residual = self.residual(p, a, &rhs, &xy, n);
        if !xy.iter().all(|v| v.is_finite())
            || residual.iter().any(|r| r.abs() > RESIDUAL_TOL * scale)
        {
            return None;
        }
        let (x, y) = xy.split_at(n);
        let y_scale = 1.0 + y.iter().fold(0.0, |acc: f64, v| acc.max(v.abs()));
        let mut z = vec![0.0; b.len()];
        for (&i, &yi) in self.rows.iter().zip(y) {
            if i >= n_eq && yi < -TOL * y_scale {
                return None;
            }
            z[i] = if i >= n_eq { yi.max(0.0) } else { yi };
        }
        let outside_hold = (n_eq..b.len())
            .filter(|&i| !self.kept[i])
            .all(|i| a.dot(i, x) <= b[i] + TOL * (1.0 + b[i].abs()));
        outside_hold.then(|| (x.to_vec(), z))
    }

    /// rhs − K (x, y) with the exact (unregularised) K.
    fn residual(
        &self,
        p: &CscMatrix<f64>,
        a: &RowMajor,
        rhs: &[f64],
        xy: &[f64],
        n: usize,
    ) -> Vec<f64> {
        let (x, y) = xy.split_at(n);
        let mut out = rhs.to_vec();
        for (j, &xj) in x.iter().enumerate() {
            for k in p.colptr[j]..p.colptr[j + 1] {
                out[p.rowval[k]] -= p.nzval[k] * xj;
            }
        }
        for (c, (&i, &yc)) in self.rows.iter().zip(y).enumerate() {
            let mut ax = 0.0;
            for (j, v) in a.row(i) {
                out[j] -= v * yc;
                ax += v * x[j];
            }
            out[n + c] -= ax;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qp::csc_from_dense;
    use nalgebra::DMatrix;

    /// min ‖x − t‖² s.t. x₁ + x₂ = 1, x ≤ 0.8: t = (2, 0) puts x₁ on its bound.
    fn problem() -> (CscMatrix<f64>, RowMajor) {
        let p = csc_from_dense(&(DMatrix::identity(2, 2) * 2.0), false);
        let a = DMatrix::from_row_slice(3, 2, &[1.0, 1.0, 1.0, 0.0, 0.0, 1.0]);
        (p, RowMajor::new(&csc_from_dense(&a, false)))
    }

    #[test]
    fn the_optimum_on_the_active_rows_and_none_where_they_are_wrong() {
        let (p, a) = problem();
        let b = [1.0, 0.8, 0.8];
        let q = |t: [f64; 2]| vec![-2.0 * t[0], -2.0 * t[1]];
        let mut bound = KeptActiveSet::new(&p, &a, 1, &[1]).unwrap();
        let (x, z) = bound.solve(&p, &a, &q([2.0, 0.0]), &b, 1).unwrap();
        assert!((x[0] - 0.8).abs() < 1e-12 && (x[1] - 0.2).abs() < 1e-12);
        // Stationarity 2(x − t) + z₀(1, 1) + z₁(1, 0) = 0: z₀ = −0.4, z₁ = 2.8.
        assert!((z[0] + 0.4).abs() < 1e-10 && (z[1] - 2.8).abs() < 1e-10 && z[2] == 0.0);
        // At t = (0.5, 0.5) the bound's multiplier would be negative: not the optimum.
        assert!(bound.solve(&p, &a, &q([0.5, 0.5]), &b, 1).is_none());
        // Without the bound, t = (2, 0) violates it: not the optimum either.
        let mut free = KeptActiveSet::new(&p, &a, 1, &[]).unwrap();
        assert!(free.solve(&p, &a, &q([2.0, 0.0]), &b, 1).is_none());
        let (x, _) = free.solve(&p, &a, &q([0.5, 0.5]), &b, 1).unwrap();
        assert!((x[0] - 0.5).abs() < 1e-12 && (x[1] - 0.5).abs() < 1e-12);
        assert!(bound.holds(1, &[1]) && !bound.holds(1, &[]));
    }
}
