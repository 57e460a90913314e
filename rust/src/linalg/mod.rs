//! Dense linear algebra the controllers need and nalgebra does not provide: the matrix exponential,
//! the discrete algebraic Riccati equation and stabilisability tests.

mod expm;
mod riccati;

pub use expm::expm;
pub use riccati::{dare, dlqr, eigenvalues, is_stabilizable, spectral_radius};

use crate::error::{HdmpcError, Result};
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

/// Symmetric part, (M + Mᵀ)/2: Riccati iterates drift from symmetry by rounding.
pub fn symmetrize(m: &DMatrix<f64>) -> DMatrix<f64> {
    (m + m.transpose()) * 0.5
}
