//! Dense linear algebra the controllers need and nalgebra does not provide: the matrix exponential,
//! the discrete algebraic Riccati equation and stabilisability tests.

mod expm;
mod riccati;

pub use expm::expm;
pub use riccati::{dare, dlqr, eigenvalues, is_stabilizable, spectral_radius};

use crate::error::{ensure_finite, HdmpcError, Result};
use nalgebra::DMatrix;

/// Fails unless `m` is square; `arg` names the argument in the error.
pub fn ensure_square(arg: &'static str, m: &DMatrix<f64>) -> Result<()> {
    if m.nrows() == m.ncols() {
        Ok(())
    } else {
        Err(HdmpcError::dimension(
            arg,
            "(n, n)",
            format!("({}, {})", m.nrows(), m.ncols()),
        ))
    }
}

/// Fails unless `m` has exactly the shape (rows, cols).
pub fn ensure_shape(arg: &'static str, m: &DMatrix<f64>, rows: usize, cols: usize) -> Result<()> {
    if m.nrows() == rows && m.ncols() == cols {
        Ok(())
    } else {
        Err(HdmpcError::dimension(
            arg,
            format!("({rows}, {cols})"),
            format!("({}, {})", m.nrows(), m.ncols()),
        ))
    }
}

/// Finite, symmetric (to 1e-9 relative) and positive semidefinite: a cost or covariance weight.
pub fn ensure_symmetric_psd(arg: &'static str, m: &DMatrix<f64>) -> Result<()> {
    ensure_square(arg, m)?;
    ensure_finite(arg, m.iter())?;
    let scale = m.amax().max(1.0);
    if (m - m.transpose()).amax() > 1e-9 * scale {
        return Err(HdmpcError::invalid(arg, "a symmetric matrix"));
    }
    if m.nrows() > 0 && m.clone().symmetric_eigenvalues().min() < -1e-10 * scale {
        return Err(HdmpcError::invalid(
            arg,
            "a symmetric positive semidefinite matrix",
        ));
    }
    Ok(())
}

/// Finite, symmetric and positive definite (its Cholesky factor exists).
pub fn ensure_symmetric_pd(arg: &'static str, m: &DMatrix<f64>) -> Result<()> {
    ensure_symmetric_psd(arg, m)?;
    if m.clone().cholesky().is_none() {
        return Err(HdmpcError::invalid(
            arg,
            "a symmetric positive definite matrix",
        ));
    }
    Ok(())
}

/// Symmetric part, (M + Mᵀ)/2: Riccati iterates drift from symmetry by rounding.
pub fn symmetrize(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}
