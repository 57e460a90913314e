//! Orthonormal bases for ranges and null spaces, shared by the affine-hull reductions of
//! H- and V-polytopes.

use nalgebra::DMatrix;

const EIGEN_NOISE: f64 = 1e-13;

/// Splits ℝⁿ into the range of the columns of `m` (singular values above `tol`) and its
/// orthogonal complement, both as orthonormal columns.
pub fn range_and_complement(m: &DMatrix<f64>, tol: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = m.nrows();
    // Eigenvalues of M Mᵀ are the squared singular values; its eigenvectors span all of ℝⁿ,
    // which the thin SVD would not give for the complement.
    let eig = (m * m.transpose()).symmetric_eigen();
    // Exact zeros come out of the eigensolver as ~1e-16·λ_max, which tol² may not cover.
    let cut = (tol * tol).max(EIGEN_NOISE * eig.eigenvalues.amax());
    let (mut range, mut complement) = (Vec::new(), Vec::new());
    for i in 0..n {
        let col = eig.eigenvectors.column(i).into_owned();
        if eig.eigenvalues[i] > cut {
            range.push(col);
        } else {
            complement.push(col);
        }
    }
    (columns(n, &range), columns(n, &complement))
}

fn columns(n: usize, cols: &[nalgebra::DVector<f64>]) -> DMatrix<f64> {
    if cols.is_empty() {
        DMatrix::zeros(n, 0)
    } else {
        DMatrix::from_columns(cols)
    }
}

/// Orthonormal basis of {z : E z = 0}.
pub fn null_space(e: &DMatrix<f64>, tol: f64) -> DMatrix<f64> {
    range_and_complement(&e.transpose(), tol).1
}

/// Orthonormal basis of the complement of the line through `a` (a unit vector).
pub fn hyperplane_basis(a: &nalgebra::DVector<f64>) -> DMatrix<f64> {
    null_space(&DMatrix::from_row_slice(1, a.len(), a.as_slice()), 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_a_rank_one_matrix() {
        let m = DMatrix::from_row_slice(3, 2, &[1.0, 2.0, 1.0, 2.0, 0.0, 0.0]);
        let (r, c) = range_and_complement(&m, 1e-9);
        assert_eq!((r.ncols(), c.ncols()), (1, 2));
        assert!((r.transpose() * &c).amax() < 1e-12);
        assert!((c.transpose() * &m).amax() < 1e-12);
    }
}
