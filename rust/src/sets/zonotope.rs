//! Zonotopes {c + G ξ : ‖ξ‖∞ ≤ 1}: exact support functions, Minkowski sums (generators
//! concatenated) and linear maps, and an exact H-rep: every facet normal is orthogonal to
//! r − 1 generators, where r is the dimension of the zonotope's affine hull.

use super::affine::range_and_complement;
use super::polytope::{ensure_map, ensure_tol, MapSide, Polytope};
use crate::error::{ensure_finite, ensure_vector, HdmpcError, Result};
use nalgebra::{DMatrix, DVector};

/// Candidate facet normals allowed before `to_polytope` refuses (reduce the order first).
const MAX_FACET_CANDIDATES: usize = 200_000;

#[derive(Clone, Debug, PartialEq)]
pub struct Zonotope {
    center: DVector<f64>,
    generators: DMatrix<f64>,
}

impl Zonotope {
    /// `generators` of shape (n, m), one generator per column; m = 0 is the point {c}.
    pub fn new(center: DVector<f64>, generators: DMatrix<f64>) -> Result<Self> {
        if center.is_empty() {
            return Err(HdmpcError::invalid("center", "dimension ≥ 1"));
        }
        if generators.nrows() != center.len() {
            return Err(HdmpcError::dimension(
                "generators",
                format!("({}, m)", center.len()),
                format!("({}, {})", generators.nrows(), generators.ncols()),
            ));
        }
        ensure_finite("center", center.iter())?;
        ensure_finite("generators", generators.iter())?;
        Ok(Self { center, generators })
    }

    pub fn dim(&self) -> usize {
        self.center.len()
    }

    pub fn center(&self) -> &DVector<f64> {
        &self.center
    }

    pub fn generators(&self) -> &DMatrix<f64> {
        &self.generators
    }

    /// cᵀd + ‖Gᵀd‖₁.
    pub fn support(&self, d: &[f64]) -> Result<f64> {
        ensure_vector("d", d, self.dim())?;
        let d = DVector::from_column_slice(d);
        Ok(self.support_at(&d))
    }

    pub(crate) fn support_at(&self, d: &DVector<f64>) -> f64 {
        self.center.dot(d) + (self.generators.transpose() * d).abs().sum()
    }

    pub fn minkowski_sum(&self, z: &Zonotope) -> Result<Self> {
        if z.dim() != self.dim() {
            return Err(HdmpcError::dimension(
                "Z",
                format!("a set in dimension {}", self.dim()),
                format!("dimension {}", z.dim()),
            ));
        }
        let mut g = DMatrix::zeros(self.dim(), self.generators.ncols() + z.generators.ncols());
        g.columns_mut(0, self.generators.ncols())
            .copy_from(&self.generators);
        g.columns_mut(self.generators.ncols(), z.generators.ncols())
            .copy_from(&z.generators);
        Ok(Self {
            center: &self.center + &z.center,
            generators: g,
        })
    }

    /// {M x : x ∈ Z} for M of shape (k, n).
    pub fn linear_map(&self, m: &DMatrix<f64>) -> Result<Self> {
        ensure_map(m, MapSide::From(self.dim()))?;
        Ok(Self {
            center: m * &self.center,
            generators: m * &self.generators,
        })
    }

    /// The exact H-rep. Generators shorter than tol are dropped; a flat zonotope gets pairs of
    /// opposite rows for its affine hull.
    pub fn to_polytope(&self, tol: f64) -> Result<Polytope> {
        ensure_tol(tol)?;
        let n = self.dim();
        let long: Vec<_> = self
            .generators
            .column_iter()
            .filter(|g| g.norm() > tol)
            .map(|g| g.into_owned())
            .collect();
        let g = if long.is_empty() {
            DMatrix::zeros(n, 0)
        } else {
            DMatrix::from_columns(&long)
        };
        let (range, complement) = range_and_complement(&g, tol);
        let mut rows: Vec<DVector<f64>> = Vec::new();
        for u in complement.column_iter() {
            rows.push(u.into_owned());
            rows.push(-u);
        }
        for normal in facet_normals(&(range.transpose() * &g))? {
            rows.push(&range * normal);
        }
        let b = DVector::from_iterator(rows.len(), rows.iter().map(|u| self.support_at(u)));
        let a = DMatrix::from_rows(&rows.iter().map(|r| r.transpose()).collect::<Vec<_>>());
        Polytope::new(a, b)
    }
}

/// Unit normals ±u of the facets of a full-rank zonotope with generators `g` (r × m): u is
/// the generalised cross product of each independent choice of r − 1 generators.
fn facet_normals(g: &DMatrix<f64>) -> Result<Vec<DVector<f64>>> {
    let (r, m) = g.shape();
    if r == 0 {
        return Ok(Vec::new());
    }
    let count = binomial(m, r - 1);
    if count > MAX_FACET_CANDIDATES {
        return Err(HdmpcError::invalid(
            "generators",
            format!(
                "at most {MAX_FACET_CANDIDATES} facet candidates (C({m}, {})); reduce the order",
                r - 1
            ),
        ));
    }
    let mut normals: Vec<DVector<f64>> = Vec::new();
    for subset in combinations(m, r - 1) {
        let cols = DMatrix::from_fn(r, r - 1, |i, j| g[(i, subset[j])]);
        let u = cross_product(&cols);
        let norm = u.norm();
        if norm <= 1e-12 * g.amax().max(1.0).powi(r as i32 - 1) {
            continue;
        }
        let u = u / norm;
        if normals
            .iter()
            .any(|v| (v - &u).amax() < 1e-9 || (v + &u).amax() < 1e-9)
        {
            continue;
        }
        normals.push(-&u);
        normals.push(u);
    }
    Ok(normals)
}

/// The vector orthogonal to the r − 1 columns of `cols`, by cofactor expansion.
fn cross_product(cols: &DMatrix<f64>) -> DVector<f64> {
    let r = cols.nrows();
    DVector::from_fn(r, |j, _| {
        let minor = cols.clone().remove_row(j);
        let sign = if j % 2 == 0 { 1.0 } else { -1.0 };
        if minor.nrows() == 0 {
            sign
        } else {
            sign * minor.determinant()
        }
    })
}

fn binomial(n: usize, k: usize) -> usize {
    (0..k).fold(1usize, |acc, i| acc.saturating_mul(n - i) / (i + 1))
}

/// All k-subsets of 0..n in lexicographic order.
fn combinations(n: usize, k: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut idx: Vec<usize> = (0..k).collect();
    if k > n {
        return out;
    }
    loop {
        out.push(idx.clone());
        let Some(i) = (0..k).rev().find(|&i| idx[i] < n - k + i) else {
            return out;
        };
        idx[i] += 1;
        for j in i + 1..k {
            idx[j] = idx[j - 1] + 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = 1e-7;

    #[test]
    fn hexagon_has_six_facets_and_matching_support() {
        let z = Zonotope::new(
            DVector::from_vec(vec![1.0, -1.0]),
            DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 1.0, 0.0, 1.0, 1.0]),
        )
        .unwrap();
        let p = z.to_polytope(TOL).unwrap();
        assert_eq!(p.a().nrows(), 6);
        for d in [[1.0, 0.3], [-0.2, 1.0], [-1.0, -1.0]] {
            let (hz, hp) = (z.support(&d).unwrap(), p.support(&d).unwrap());
            assert!((hz - hp).abs() < 1e-6, "{hz} vs {hp}");
        }
        assert!((p.volume(TOL).unwrap() - 3.0 * 4.0).abs() < 1e-8);
    }

    #[test]
    fn flat_zonotope_in_three_dimensions() {
        let z = Zonotope::new(
            DVector::zeros(3),
            DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0]),
        )
        .unwrap();
        let p = z.to_polytope(TOL).unwrap();
        assert_eq!(p.vertices(TOL).unwrap().len(), 4);
        assert!(!p.contains(&[0.0, 0.0, 0.01], TOL).unwrap());
    }

    #[test]
    fn combinations_are_complete() {
        assert_eq!(combinations(5, 2).len(), 10);
        assert_eq!(combinations(3, 0), vec![Vec::<usize>::new()]);
        assert_eq!(binomial(60, 2), 1770);
    }
}
