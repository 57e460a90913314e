//! Small dense LPs over Clarabel: maximise cᵀx s.t. A x ≤ b. The set operations read an
//! unbounded LP as a support value of +∞ and an infeasible one as an empty set, so both are
//! outcomes here, not errors.

use crate::error::{HdmpcError, Result};
use crate::qp::csc_from_dense;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::DMatrix;

#[derive(Clone, Debug, PartialEq)]
pub enum Lp {
    /// An optimal point, its value cᵀx, and one dual per row of A (y ≥ 0, Aᵀy = c).
    Optimal {
        x: Vec<f64>,
        value: f64,
        duals: Vec<f64>,
    },
    Unbounded,
    Infeasible,
}

impl Lp {
    /// The optimal value with the support-function conventions: +∞ unbounded, −∞ infeasible.
    pub fn value(&self) -> f64 {
        match self {
            Self::Optimal { value, .. } => *value,
            Self::Unbounded => f64::INFINITY,
            Self::Infeasible => f64::NEG_INFINITY,
        }
    }
}

/// Solves max cᵀx s.t. A x ≤ b. Only a solver breakdown (iteration limit, numerical failure)
/// is an error.
pub fn maximize(c: &[f64], a: &DMatrix<f64>, b: &[f64]) -> Result<Lp> {
    let (m, n) = a.shape();
    if c.len() != n || b.len() != m {
        return Err(HdmpcError::dimension(
            "lp",
            format!("c of length {n}, b of length {m}"),
            format!("{} and {}", c.len(), b.len()),
        ));
    }
    if m == 0 {
        // Clarabel needs at least one row; the free LP is decided by c alone.
        return Ok(if c.iter().all(|v| *v == 0.0) {
            Lp::Optimal {
                x: vec![0.0; n],
                value: 0.0,
                duals: Vec::new(),
            }
        } else {
            Lp::Unbounded
        });
    }
    let q: Vec<f64> = c.iter().map(|v| -v).collect();
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(200)
        .build()
        .map_err(|e| HdmpcError::Solver(e.to_string()))?;
    let mut solver = DefaultSolver::new(
        &csc_from_dense(&DMatrix::zeros(n, n), true),
        &q,
        &csc_from_dense(a, false),
        b,
        &[NonnegativeConeT(m)],
        settings,
    )
    .map_err(|e| HdmpcError::Solver(e.to_string()))?;
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(Lp::Optimal {
            value: c.iter().zip(&sol.x).map(|(ci, xi)| ci * xi).sum(),
            x: sol.x.clone(),
            duals: sol.z.clone(),
        }),
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Ok(Lp::Infeasible),
        SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => Ok(Lp::Unbounded),
        other => Err(HdmpcError::Solver(format!(
            "LP of {m} rows in {n} variables ended with status {other:?}"
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_square() -> (DMatrix<f64>, Vec<f64>) {
        let a = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0]);
        (a, vec![1.0, 0.0, 1.0, 0.0])
    }

    #[test]
    fn optimum_unbounded_and_infeasible_are_told_apart() {
        let (a, b) = unit_square();
        let lp = maximize(&[1.0, 2.0], &a, &b).unwrap();
        assert!((lp.value() - 3.0).abs() < 1e-7, "{lp:?}");
        let half = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        assert_eq!(maximize(&[0.0, 1.0], &half, &[1.0]).unwrap(), Lp::Unbounded);
        let clash = DMatrix::from_row_slice(2, 1, &[1.0, -1.0]);
        assert_eq!(
            maximize(&[1.0], &clash, &[-1.0, -1.0]).unwrap(),
            Lp::Infeasible
        );
    }

    #[test]
    fn duals_certify_the_optimum() {
        let (a, b) = unit_square();
        if let Lp::Optimal { duals, .. } = maximize(&[1.0, 2.0], &a, &b).unwrap() {
            let aty = a.transpose() * nalgebra::DVector::from_vec(duals);
            assert!((aty[0] - 1.0).abs() < 1e-7 && (aty[1] - 2.0).abs() < 1e-7);
        } else {
            panic!("expected an optimum");
        }
    }
}
