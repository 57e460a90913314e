//! Dense → CSC conversion and the one sparse kernel the per-sample path needs.

use clarabel::algebra::CscMatrix;
use nalgebra::DMatrix;

/// CSC copy of `m` without its exact zeros; with `upper` only entries with row ≤ column are kept
/// (Clarabel takes the upper triangle of P and would otherwise copy it).
pub fn csc_from_dense(m: &DMatrix<f64>, upper: bool) -> CscMatrix<f64> {
    let (rows, cols) = m.shape();
    let mut colptr = Vec::with_capacity(cols + 1);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for j in 0..cols {
        let last = if upper { (j + 1).min(rows) } else { rows };
        for i in 0..last {
            let v = m[(i, j)];
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

/// Dense copy of a CSC matrix (set-up time only).
pub fn csc_to_dense(m: &CscMatrix<f64>) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(m.m, m.n);
    for j in 0..m.n {
        for k in m.colptr[j]..m.colptr[j + 1] {
            out[(m.rowval[k], j)] += m.nzval[k];
        }
    }
    out
}

/// y += M x.
pub fn csc_matvec_add(m: &CscMatrix<f64>, x: &[f64], y: &mut [f64]) {
    debug_assert_eq!(x.len(), m.n);
    debug_assert_eq!(y.len(), m.m);
    for (j, &xj) in x.iter().enumerate() {
        if xj == 0.0 {
            continue;
        }
        for k in m.colptr[j]..m.colptr[j + 1] {
            y[m.rowval[k]] += m.nzval[k] * xj;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matvec_matches_dense() {
        let m = DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 2.0, 0.0, -3.0, 4.0]);
        let csc = csc_from_dense(&m, false);
        assert_eq!(csc.nzval.len(), 4);
        let mut y = vec![1.0, 1.0];
        csc_matvec_add(&csc, &[1.0, 2.0, 3.0], &mut y);
        assert_eq!(y, vec![8.0, 7.0]);
    }
}
