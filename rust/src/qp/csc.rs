//! Sparse (CSC) assembly: triplets, the few products the stacking needs, and the kernel of the
//! per-sample path. Nothing here makes a dense copy, so the stacked QP of a large sparse model
//! costs memory in proportion to its non-zeros.

use crate::error::{ensure_finite, HdmpcError, Result};
use crate::linalg::{ensure_symmetric_pd, ensure_symmetric_psd};
use clarabel::algebra::CscMatrix;
use nalgebra::{DMatrix, Dyn, Matrix, Storage};

/// CSC copy of `m` without its exact zeros; with `upper` only entries with row ≤ column are kept
/// (Clarabel takes the upper triangle of P and would otherwise copy it).
pub fn csc_from_dense(m: &DMatrix<f64>, upper: bool) -> CscMatrix<f64> {
    let mut t = Triplets::default();
    t.push_dense(0, 0, m, 1.0);
    let full = t.into_csc(m.nrows(), m.ncols());
    if upper {
        full.to_triu()
    } else {
        full
    }
}

/// Dense copy of a CSC matrix (set-up time only).
pub fn csc_to_dense(m: &CscMatrix<f64>) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(m.m, m.n);
    for (i, j, v) in entries(m) {
        out[(i, j)] += v;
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

/// (row, column, value) of every stored entry, column by column.
pub fn entries(m: &CscMatrix<f64>) -> impl Iterator<Item = (usize, usize, f64)> + '_ {
    (0..m.n).flat_map(move |j| {
        (m.colptr[j]..m.colptr[j + 1]).map(move |k| (m.rowval[k], j, m.nzval[k]))
    })
}

/// The matrix of `shape` with `values[k]` at (`rows[k]`, `cols[k]`), repeats summed; explicit
/// zeros stay stored, so that they can mark a pattern. `arg` names the matrix in errors.
pub fn csc_from_triplets(
    arg: &'static str,
    shape: (usize, usize),
    rows: &[i64],
    cols: &[i64],
    values: &[f64],
) -> Result<CscMatrix<f64>> {
    let (m, n) = shape;
    if rows.len() != values.len() || cols.len() != values.len() {
        return Err(HdmpcError::invalid(
            arg,
            format!(
                "rows, cols and values of one length, got {}, {} and {}",
                rows.len(),
                cols.len(),
                values.len()
            ),
        ));
    }
    let index = |v: &[i64], bound: usize| -> Option<Vec<usize>> {
        v.iter()
            .map(|&i| usize::try_from(i).ok().filter(|&i| i < bound))
            .collect()
    };
    let (Some(i), Some(j)) = (index(rows, m), index(cols, n)) else {
        return Err(HdmpcError::invalid(
            arg,
            format!("row indices in 0..{m} and column indices in 0..{n}"),
        ));
    };
    ensure_finite(arg, values.iter())?;
    Ok(CscMatrix::new_from_triplets(m, n, i, j, values.to_vec()))
}

/// Entries of a matrix under assembly; repeated entries add up.
#[derive(Clone, Debug, Default)]
pub struct Triplets {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl Triplets {
    /// Adds `v` at (i, j); exact zeros are not stored.
    pub fn push(&mut self, i: usize, j: usize, v: f64) {
        if v != 0.0 {
            self.rows.push(i);
            self.cols.push(j);
            self.vals.push(v);
        }
    }

    /// Adds `scale · m` with its top-left corner at (row, col).
    pub fn push_dense<S: Storage<f64, Dyn, Dyn>>(
        &mut self,
        row: usize,
        col: usize,
        m: &Matrix<f64, Dyn, Dyn, S>,
        scale: f64,
    ) {
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                self.push(row + i, col + j, scale * m[(i, j)]);
            }
        }
    }

    pub fn push_csc(&mut self, row: usize, col: usize, m: &CscMatrix<f64>, scale: f64) {
        for (i, j, v) in entries(m) {
            self.push(row + i, col + j, scale * v);
        }
    }

    pub fn push_identity(&mut self, row: usize, col: usize, n: usize, scale: f64) {
        for i in 0..n {
            self.push(row + i, col + i, scale);
        }
    }

    /// The m × n matrix, rows sorted within each column, repeats summed, exact zeros (entries
    /// that cancelled) dropped.
    pub fn into_csc(self, m: usize, n: usize) -> CscMatrix<f64> {
        debug_assert!(self.rows.iter().all(|&i| i < m) && self.cols.iter().all(|&j| j < n));
        let mut out = CscMatrix::new_from_triplets(m, n, self.rows, self.cols, self.vals);
        out.dropzeros();
        out
    }
}

/// Σ scale_i · M_i over matrices of one shape.
pub fn sum(parts: &[(&CscMatrix<f64>, f64)]) -> CscMatrix<f64> {
    let (m, n) = parts.first().map_or((0, 0), |(a, _)| (a.m, a.n));
    let mut t = Triplets::default();
    for (part, scale) in parts {
        debug_assert_eq!((part.m, part.n), (m, n));
        t.push_csc(0, 0, part, *scale);
    }
    t.into_csc(m, n)
}

/// The blocks stacked on top of each other (all with the same number of columns).
pub fn vstack(parts: &[&CscMatrix<f64>]) -> CscMatrix<f64> {
    let n = parts.first().map_or(0, |a| a.n);
    let mut t = Triplets::default();
    let mut at = 0;
    for part in parts {
        t.push_csc(at, 0, part, 1.0);
        at += part.m;
    }
    t.into_csc(at, n)
}

/// Rows `rows` of `m`.
pub fn select_rows(m: &CscMatrix<f64>, rows: std::ops::Range<usize>) -> CscMatrix<f64> {
    let mut t = Triplets::default();
    for (i, j, v) in entries(m).filter(|(i, _, _)| rows.contains(i)) {
        t.push(i - rows.start, j, v);
    }
    t.into_csc(rows.len(), m.n)
}

/// `m` with zero columns appended up to `n` columns.
pub fn widen(mut m: CscMatrix<f64>, n: usize) -> CscMatrix<f64> {
    debug_assert!(n >= m.n);
    let nnz = m.nzval.len();
    m.colptr.resize(n + 1, nnz);
    m.n = n;
    m
}

pub fn transpose(m: &CscMatrix<f64>) -> CscMatrix<f64> {
    let mut t = Triplets::default();
    for (i, j, v) in entries(m) {
        t.push(j, i, v);
    }
    t.into_csc(m.n, m.m)
}

/// A · B, column by column (Gustavson): time in proportion to the multiplications done.
pub fn matmul(a: &CscMatrix<f64>, b: &CscMatrix<f64>) -> CscMatrix<f64> {
    debug_assert_eq!(a.n, b.m);
    let mut acc = vec![0.0; a.m];
    let mut seen = vec![usize::MAX; a.m];
    let mut column = Vec::new();
    let mut colptr = Vec::with_capacity(b.n + 1);
    let (mut rowval, mut nzval) = (Vec::new(), Vec::new());
    colptr.push(0);
    for j in 0..b.n {
        column.clear();
        for kb in b.colptr[j]..b.colptr[j + 1] {
            let (k, bkj) = (b.rowval[kb], b.nzval[kb]);
            for ka in a.colptr[k]..a.colptr[k + 1] {
                let i = a.rowval[ka];
                if seen[i] != j {
                    seen[i] = j;
                    acc[i] = 0.0;
                    column.push(i);
                }
                acc[i] += a.nzval[ka] * bkj;
            }
        }
        column.sort_unstable();
        for &i in column.iter().filter(|&&i| acc[i] != 0.0) {
            rowval.push(i);
            nzval.push(acc[i]);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(a.m, b.n, colptr, rowval, nzval)
}

/// linalg's symmetric (semi)definiteness check on each irreducible block of `m`: the index sets
/// connected through the pattern of M + Mᵀ. A symmetric matrix is (semi)definite exactly when
/// every such block is, and a block-diagonal weight of a large plant then costs its blocks'
/// eigenvalues instead of the whole matrix's. The tolerances are relative to each block's
/// largest entry.
pub fn ensure_blockwise(arg: &'static str, m: &CscMatrix<f64>, definite: bool) -> Result<()> {
    debug_assert_eq!(m.m, m.n);
    let mut parent: Vec<usize> = (0..m.n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for (i, j, _) in entries(m) {
        let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
        parent[ri.max(rj)] = ri.min(rj);
    }
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); m.n];
    for i in 0..m.n {
        let r = root(&mut parent, i);
        members[r].push(i);
    }
    // Position of each index inside its block.
    let mut local = vec![0; m.n];
    for block in &members {
        for (at, &i) in block.iter().enumerate() {
            local[i] = at;
        }
    }
    for block in members.iter().filter(|b| !b.is_empty()) {
        let mut dense = DMatrix::zeros(block.len(), block.len());
        for &j in block {
            for k in m.colptr[j]..m.colptr[j + 1] {
                dense[(local[m.rowval[k]], local[j])] += m.nzval[k];
            }
        }
        if definite {
            ensure_symmetric_pd(arg, &dense)?;
        } else {
            ensure_symmetric_psd(arg, &dense)?;
        }
    }
    Ok(())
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

    #[test]
    fn products_sums_and_stacks_match_dense() {
        let a = DMatrix::from_fn(4, 3, |i, j| {
            if (i + j) % 3 == 0 {
                0.0
            } else {
                (i * 3 + j) as f64 - 4.0
            }
        });
        let b = DMatrix::from_fn(3, 5, |i, j| {
            if (i * j) % 2 == 1 {
                0.0
            } else {
                1.5 - (i + 2 * j) as f64
            }
        });
        let (sa, sb) = (csc_from_dense(&a, false), csc_from_dense(&b, false));
        assert_eq!(csc_to_dense(&matmul(&sa, &sb)), &a * &b);
        assert_eq!(csc_to_dense(&transpose(&sa)), a.transpose());
        assert_eq!(csc_to_dense(&sum(&[(&sa, 2.0), (&sa, -1.0)])), a.clone());
        let stacked = vstack(&[&sa, &transpose(&sb)]);
        assert_eq!(csc_to_dense(&select_rows(&stacked, 4..9)), b.transpose());
        // A product whose entries cancel stores none of them.
        let cancel = csc_from_dense(&DMatrix::from_row_slice(1, 2, &[1.0, -1.0]), false);
        let ones = csc_from_dense(&DMatrix::from_element(2, 1, 1.0), false);
        assert_eq!(matmul(&cancel, &ones).nzval.len(), 0);
    }

    #[test]
    fn triplets_sum_repeats_keep_zeros_and_are_checked() {
        let m = csc_from_triplets(
            "a",
            (2, 3),
            &[0, 1, 0, 1],
            &[2, 0, 2, 1],
            &[1.0, 2.0, 3.0, 0.0],
        )
        .unwrap();
        assert_eq!(m.nzval.len(), 3, "the explicit zero at (1, 1) is kept");
        let want = DMatrix::from_row_slice(2, 3, &[0.0, 0.0, 4.0, 2.0, 0.0, 0.0]);
        assert_eq!(csc_to_dense(&m), want);
        for (rows, cols, values) in [
            (&[0, 2][..], &[0, 0][..], &[1.0, 1.0][..]),
            (&[0, -1], &[0, 0], &[1.0, 1.0]),
            (&[0, 0], &[0, 3], &[1.0, 1.0]),
            (&[0], &[0, 1], &[1.0, 1.0]),
            (&[0, 1], &[0, 1], &[1.0, f64::NAN]),
        ] {
            let err = csc_from_triplets("a", (2, 3), rows, cols, values).unwrap_err();
            assert!(err.to_string().starts_with('a'), "{err}");
        }
    }

    #[test]
    fn definiteness_is_judged_per_block() {
        // Blocks {0, 2} (indefinite) and {1}.
        let mut m = DMatrix::zeros(3, 3);
        m[(0, 0)] = 1.0;
        m[(1, 1)] = 2.0;
        m[(2, 2)] = 1.0;
        m[(0, 2)] = 2.0;
        m[(2, 0)] = 2.0;
        let err = ensure_blockwise("w", &csc_from_dense(&m, false), false).unwrap_err();
        assert!(err.to_string().contains("semidefinite"), "{err}");
        m[(0, 2)] = 0.5;
        m[(2, 0)] = 0.5;
        assert!(ensure_blockwise("w", &csc_from_dense(&m, false), true).is_ok());
        m[(2, 0)] = 0.4;
        let err = ensure_blockwise("w", &csc_from_dense(&m, false), false).unwrap_err();
        assert!(err.to_string().contains("symmetric"), "{err}");
        m[(2, 0)] = 0.5;
        m[(1, 1)] = 0.0;
        assert!(ensure_blockwise("w", &csc_from_dense(&m, false), false).is_ok());
        assert!(ensure_blockwise("w", &csc_from_dense(&m, false), true).is_err());
    }
}
