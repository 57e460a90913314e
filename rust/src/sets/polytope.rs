//! H-polytopes {x : A x ≤ b} with rows scaled to unit Euclidean norm, so that every tolerance
//! is a distance in the units of x. Support functions, containment and redundancy use LPs;
//! vertices, hulls, Minkowski sums, singular maps and volumes go through the double
//! description enumeration of `dd`, after reducing a flat set to its affine hull.

use super::affine::{hyperplane_basis, null_space, range_and_complement};
use super::dd::vertices_in_box;
use super::lp::{maximize, Lp};
use crate::error::{ensure_finite, ensure_vector, HdmpcError, Result};
use nalgebra::{DMatrix, DVector};

/// Rows whose norm falls below this (relative to the largest row) are constant constraints.
const ZERO_ROW: f64 = 1e-10;
/// A dual above this marks a row as an implicit equality (interior-point duals of the other
/// rows sit near the solver tolerance, 1e-8).
const DUAL_SUPPORT: f64 = 1e-6;
/// Singular values below this fraction of the largest make a square map singular.
const SINGULAR: f64 = 1e-10;

#[derive(Clone, Debug, PartialEq)]
pub struct Polytope {
    a: DMatrix<f64>,
    b: DVector<f64>,
}

/// A set's affine hull x = origin + basis z and its H-rep in the coordinates z, where it is
/// full-dimensional; `interior` is a point at distance > tol from every row.
struct Chart {
    origin: DVector<f64>,
    basis: DMatrix<f64>,
    a: DMatrix<f64>,
    b: Vec<f64>,
}

impl Chart {
    fn lift(&self, z: &DVector<f64>) -> DVector<f64> {
        &self.origin + &self.basis * z
    }

    fn vertices(&self, arg: &'static str, tol: f64) -> Result<Vec<DVector<f64>>> {
        let r = self.basis.ncols();
        if r == 0 {
            return Ok(vec![self.origin.clone()]);
        }
        let (lo, hi) = enclosing_box(&self.a, &self.b)?.ok_or_else(|| unbounded(arg))?;
        let z = vertices_in_box(&self.a, &self.b, &lo, &hi, tol);
        Ok(z.iter().map(|z| self.lift(z)).collect())
    }
}

fn unbounded(arg: &'static str) -> HdmpcError {
    HdmpcError::invalid(arg, "a bounded polytope for this operation")
}

fn dimension_mismatch(arg: &'static str, want: usize, got: usize) -> HdmpcError {
    HdmpcError::dimension(
        arg,
        format!("a set in dimension {want}"),
        format!("dimension {got}"),
    )
}

/// A box strictly around a bounded {A x ≤ b} (2n LPs), or None when it is unbounded.
fn enclosing_box(a: &DMatrix<f64>, b: &[f64]) -> Result<Option<(Vec<f64>, Vec<f64>)>> {
    let n = a.ncols();
    let (mut lo, mut hi) = (vec![0.0; n], vec![0.0; n]);
    for j in 0..n {
        let mut e = vec![0.0; n];
        e[j] = 1.0;
        hi[j] = maximize(&e, a, b)?.value();
        e[j] = -1.0;
        lo[j] = -maximize(&e, a, b)?.value();
    }
    if lo.iter().chain(&hi).any(|v| !v.is_finite()) {
        return Ok(None);
    }
    let pad = 0.25 * lo.iter().zip(&hi).map(|(l, h)| h - l).fold(0.0, f64::max) + 1e-3;
    Ok(Some((
        lo.iter().map(|v| v - pad).collect(),
        hi.iter().map(|v| v + pad).collect(),
    )))
}

fn select_rows(m: &DMatrix<f64>, rows: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), m.ncols(), |i, j| m[(rows[i], j)])
}

impl Polytope {
    /// {x : A x ≤ b}; rows are rescaled to unit norm, zero rows dropped (or, when 0 ≤ b_i
    /// fails, the set becomes the canonical empty set). No rows: all of ℝⁿ.
    pub fn new(a: DMatrix<f64>, b: DVector<f64>) -> Result<Self> {
        if a.ncols() == 0 {
            return Err(HdmpcError::invalid(
                "a",
                "at least one column (dimension ≥ 1)",
            ));
        }
        if b.len() != a.nrows() {
            return Err(HdmpcError::dimension(
                "b",
                format!("({},)", a.nrows()),
                format!("({},)", b.len()),
            ));
        }
        ensure_finite("a", a.iter())?;
        ensure_finite("b", b.iter())?;
        Ok(Self::normalized(&a, &b))
    }

    /// Like `new` without validation, for rows computed from already valid data.
    pub(crate) fn normalized(a: &DMatrix<f64>, b: &DVector<f64>) -> Self {
        let n = a.ncols();
        let scale = (0..a.nrows()).map(|i| a.row(i).norm()).fold(1.0, f64::max);
        let mut rows = Vec::new();
        let mut rhs = Vec::new();
        for i in 0..a.nrows() {
            let norm = a.row(i).norm();
            if norm <= ZERO_ROW * scale {
                if b[i] < -ZERO_ROW * scale {
                    return Self::empty(n);
                }
                continue;
            }
            rows.push(a.row(i) / norm);
            rhs.push(b[i] / norm);
        }
        let a = if rows.is_empty() {
            DMatrix::zeros(0, n)
        } else {
            DMatrix::from_rows(&rows)
        };
        Self {
            a,
            b: DVector::from_vec(rhs),
        }
    }

    /// The canonical empty set: x₁ ≤ −1 and −x₁ ≤ −1.
    pub fn empty(n: usize) -> Self {
        let mut a = DMatrix::zeros(2, n);
        a[(0, 0)] = 1.0;
        a[(1, 0)] = -1.0;
        Self {
            a,
            b: DVector::from_element(2, -1.0),
        }
    }

    /// The box lb ≤ x ≤ ub; infinite bounds give no row.
    pub fn from_box(lb: &[f64], ub: &[f64]) -> Result<Self> {
        if lb.len() != ub.len() {
            return Err(HdmpcError::dimension(
                "ub",
                format!("({},)", lb.len()),
                format!("({},)", ub.len()),
            ));
        }
        if lb.iter().chain(ub).any(|v| v.is_nan()) {
            return Err(HdmpcError::NonFinite { arg: "lb" });
        }
        if lb.iter().zip(ub).any(|(l, u)| l > u) {
            return Err(HdmpcError::invalid("lb", "lb ≤ ub elementwise"));
        }
        let n = lb.len();
        let mut rows = Vec::new();
        let mut rhs = Vec::new();
        for j in 0..n {
            for (sign, bound) in [(1.0, ub[j]), (-1.0, -lb[j])] {
                if bound.is_finite() {
                    let mut row = DVector::zeros(n);
                    row[j] = sign;
                    rows.push(row.transpose());
                    rhs.push(bound);
                }
            }
        }
        let a = if rows.is_empty() {
            DMatrix::zeros(0, n)
        } else {
            DMatrix::from_rows(&rows)
        };
        Self::new(a, DVector::from_vec(rhs))
    }

    /// The convex hull of the rows of `v` (k × n); k = 0 gives the empty set. Flat hulls are
    /// represented with pairs of opposite rows for their affine hull.
    pub fn from_vertices(v: &DMatrix<f64>, tol: f64) -> Result<Self> {
        if v.ncols() == 0 {
            return Err(HdmpcError::invalid(
                "v",
                "at least one column (dimension ≥ 1)",
            ));
        }
        ensure_finite("v", v.iter())?;
        ensure_tol(tol)?;
        let points: Vec<DVector<f64>> = (0..v.nrows()).map(|i| v.row(i).transpose()).collect();
        hull(&points, v.ncols(), tol)
    }

    pub fn dim(&self) -> usize {
        self.a.ncols()
    }

    pub fn a(&self) -> &DMatrix<f64> {
        &self.a
    }

    pub fn b(&self) -> &DVector<f64> {
        &self.b
    }

    /// h_P(d) = sup{dᵀx : x ∈ P}: +∞ when unbounded along d, −∞ for the empty set.
    pub fn support(&self, d: &[f64]) -> Result<f64> {
        ensure_vector("d", d, self.dim())?;
        Ok(maximize(d, &self.a, self.b.as_slice())?.value())
    }

    /// Whether A x ≤ b + tol holds row by row.
    pub fn contains(&self, x: &[f64], tol: f64) -> Result<bool> {
        ensure_vector("x", x, self.dim())?;
        ensure_tol(tol)?;
        let x = DVector::from_column_slice(x);
        Ok((&self.a * x - &self.b).iter().all(|v| *v <= tol))
    }

    /// Whether Q ⊆ P within tol: h_Q(a_i) ≤ b_i + tol for every row of P. ∅ is in every set.
    pub fn contains_set(&self, q: &Polytope, tol: f64) -> Result<bool> {
        self.same_dim("Q", q)?;
        ensure_tol(tol)?;
        if q.is_empty(tol)? {
            return Ok(true);
        }
        for i in 0..self.a.nrows() {
            if q.support(self.a.row(i).transpose().as_slice())? > self.b[i] + tol {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Mutual containment within tol.
    pub fn equals(&self, q: &Polytope, tol: f64) -> Result<bool> {
        Ok(self.contains_set(q, tol)? && q.contains_set(self, tol)?)
    }

    /// max t s.t. A x + t ≤ b (t capped at 1 when `capped`): the depth of the deepest point.
    fn depth(&self, capped: bool) -> Result<Lp> {
        let (m, n) = self.a.shape();
        let rows = m + usize::from(capped);
        let mut a = DMatrix::zeros(rows, n + 1);
        a.view_mut((0, 0), (m, n)).copy_from(&self.a);
        a.view_mut((0, n), (m, 1)).fill(1.0);
        let mut b: Vec<f64> = self.b.iter().copied().collect();
        if capped {
            a[(m, n)] = 1.0;
            b.push(1.0);
        }
        let mut c = vec![0.0; n + 1];
        c[n] = 1.0;
        maximize(&c, &a, &b)
    }

    /// Empty when even A x ≤ b + tol·1 has no solution.
    pub fn is_empty(&self, tol: f64) -> Result<bool> {
        ensure_tol(tol)?;
        Ok(self.depth(true)?.value() < -tol)
    }

    pub fn is_bounded(&self, tol: f64) -> Result<bool> {
        if self.is_empty(tol)? {
            return Ok(true);
        }
        Ok(enclosing_box(&self.a, self.b.as_slice())?.is_some())
    }

    /// The largest Euclidean ball inside P: (centre, radius); radius 0 for a flat set.
    pub fn chebyshev_ball(&self, tol: f64) -> Result<(Vec<f64>, f64)> {
        if self.is_empty(tol)? {
            return Err(HdmpcError::invalid("self", "a non-empty polytope"));
        }
        match self.depth(false)? {
            Lp::Optimal { x, value, .. } => Ok((x[..self.dim()].to_vec(), value.max(0.0))),
            _ => Err(HdmpcError::invalid(
                "self",
                "a polytope with a finite Chebyshev radius (this one contains balls of any size)",
            )),
        }
    }

    /// The tightest box [lb, ub] around P; ±∞ where P is unbounded.
    pub fn bounding_box(&self, tol: f64) -> Result<(Vec<f64>, Vec<f64>)> {
        if self.is_empty(tol)? {
            return Err(HdmpcError::invalid("self", "a non-empty polytope"));
        }
        let n = self.dim();
        let mut lb = vec![0.0; n];
        let mut ub = vec![0.0; n];
        for j in 0..n {
            let mut e = vec![0.0; n];
            e[j] = 1.0;
            ub[j] = self.support(&e)?;
            e[j] = -1.0;
            lb[j] = -self.support(&e)?;
        }
        Ok((lb, ub))
    }

    /// The affine hull and reduced H-rep, or None for the empty set. Implicit equalities are
    /// the rows with positive duals of the depth LP when its optimum is 0.
    fn chart(&self, tol: f64) -> Result<Option<Chart>> {
        let n = self.dim();
        let mut origin = DVector::zeros(n);
        let mut basis = DMatrix::identity(n, n);
        loop {
            let Some(reduced) = self.restricted(&origin, &basis, tol) else {
                return Ok(None);
            };
            if basis.ncols() == 0 {
                return Ok(Some(Chart {
                    origin,
                    basis,
                    a: reduced.a,
                    b: reduced.b.iter().copied().collect(),
                }));
            }
            let Lp::Optimal { value, duals, .. } = reduced.depth(true)? else {
                return Ok(None);
            };
            if value < -tol {
                return Ok(None);
            }
            if value > tol {
                return Ok(Some(Chart {
                    origin,
                    basis,
                    b: reduced.b.iter().copied().collect(),
                    a: reduced.a,
                }));
            }
            let mut eq = Vec::new();
            for i in (0..reduced.a.nrows()).filter(|&i| duals[i] > DUAL_SUPPORT) {
                // A dual can sit above the threshold on a degenerate optimum; an implicit
                // equality is confirmed when min a_iᵀz over the set reaches b_i.
                let row: Vec<f64> = reduced.a.row(i).iter().map(|v| -v).collect();
                if reduced.b[i] + reduced.support(&row)? <= tol {
                    eq.push(i);
                }
            }
            let e = select_rows(&reduced.a, &eq);
            let rhs = DVector::from_iterator(eq.len(), eq.iter().map(|&i| reduced.b[i]));
            let null = null_space(&e, 1e-9);
            if eq.is_empty() || null.ncols() == basis.ncols() {
                return Err(HdmpcError::Solver(
                    "affine hull: a flat set without a detectable implicit equality".into(),
                ));
            }
            let z0 = e
                .clone()
                .svd(true, true)
                .solve(&rhs, 1e-12)
                .map_err(|m| HdmpcError::Solver(m.into()))?;
            origin += &basis * z0;
            basis = &basis * null;
        }
    }

    /// P in the coordinates z of x = origin + basis z, or None when a constant row fails.
    fn restricted(&self, origin: &DVector<f64>, basis: &DMatrix<f64>, tol: f64) -> Option<Self> {
        let a = &self.a * basis;
        let b = &self.b - &self.a * origin;
        let keep: Vec<usize> = (0..a.nrows())
            .filter(|&i| a.row(i).norm() > ZERO_ROW)
            .collect();
        if (0..a.nrows()).any(|i| !keep.contains(&i) && b[i] < -tol) {
            return None;
        }
        let rows = select_rows(&a, &keep);
        let rhs = DVector::from_iterator(keep.len(), keep.iter().map(|&i| b[i]));
        Some(Self::normalized(&rows, &rhs))
    }

    /// The vertices, for bounded sets of any dimension; none if empty.
    pub fn vertices(&self, tol: f64) -> Result<Vec<DVector<f64>>> {
        self.vertices_named("self", tol)
    }

    /// `vertices` with `arg` naming this set in the error for an unbounded one.
    fn vertices_named(&self, arg: &'static str, tol: f64) -> Result<Vec<DVector<f64>>> {
        ensure_tol(tol)?;
        match self.chart(tol)? {
            None => Ok(Vec::new()),
            Some(chart) => Ok(dedup(chart.vertices(arg, tol)?, tol)),
        }
    }

    /// Lebesgue volume in ℝⁿ: 0 for empty and flat sets; unbounded sets are refused.
    pub fn volume(&self, tol: f64) -> Result<f64> {
        ensure_tol(tol)?;
        match self.chart(tol)? {
            None => Ok(0.0),
            Some(chart) if chart.basis.ncols() < self.dim() => {
                if self.is_bounded(tol)? {
                    Ok(0.0)
                } else {
                    Err(unbounded("self"))
                }
            }
            Some(chart) => volume_of_points(&dedup(chart.vertices("self", tol)?, tol), tol),
        }
    }

    /// The image {M x : x ∈ P} for any M of shape (k, n). Invertible square maps act on the
    /// H-rep; others map the vertices (bounded P only).
    pub fn linear_map(&self, m: &DMatrix<f64>, tol: f64) -> Result<Self> {
        ensure_map(m, MapSide::From(self.dim()))?;
        ensure_tol(tol)?;
        if self.is_empty(tol)? {
            return Ok(Self::empty(m.nrows()));
        }
        if m.is_square() {
            let sv = m.singular_values();
            if sv.min() > SINGULAR * sv.max() {
                if let Some(inv) = m.clone().try_inverse() {
                    return Ok(Self::normalized(&(&self.a * inv), &self.b));
                }
            }
        }
        let images: Vec<DVector<f64>> = self.vertices(tol)?.iter().map(|v| m * v).collect();
        hull(&images, m.nrows(), tol)
    }

    /// {x : M x ∈ P} for M of shape (n, k).
    pub fn preimage(&self, m: &DMatrix<f64>) -> Result<Self> {
        ensure_map(m, MapSide::Into(self.dim()))?;
        Ok(Self::normalized(&(&self.a * m), &self.b))
    }

    pub fn intersect(&self, q: &Polytope) -> Result<Self> {
        self.same_dim("Q", q)?;
        let mut a = DMatrix::zeros(self.a.nrows() + q.a.nrows(), self.dim());
        a.rows_mut(0, self.a.nrows()).copy_from(&self.a);
        a.rows_mut(self.a.nrows(), q.a.nrows()).copy_from(&q.a);
        let b = DVector::from_iterator(a.nrows(), self.b.iter().chain(q.b.iter()).copied());
        Ok(Self { a, b })
    }

    /// P ⊕ Q as the hull of the pairwise vertex sums (bounded sets); ∅ ⊕ Q = ∅.
    pub fn minkowski_sum(&self, q: &Polytope, tol: f64) -> Result<Self> {
        self.same_dim("Q", q)?;
        ensure_tol(tol)?;
        let (vp, vq) = (self.vertices(tol)?, q.vertices_named("Q", tol)?);
        let sums: Vec<DVector<f64>> = vp
            .iter()
            .flat_map(|p| vq.iter().map(move |v| p + v))
            .collect();
        hull(&sums, self.dim(), tol)
    }

    /// P ⊖ Q = {x : x + Q ⊆ P} = {A x ≤ b − h_Q(a_i)}. Conventions: P ⊖ P = {0} for bounded
    /// P; P ⊖ ∅ = P (not the vacuous ℝⁿ); ∅ if Q is unbounded along a row of P.
    pub fn pontryagin_difference(&self, q: &Polytope, tol: f64) -> Result<Self> {
        self.same_dim("Q", q)?;
        ensure_tol(tol)?;
        if q.is_empty(tol)? {
            return Ok(self.clone());
        }
        let mut b = self.b.clone();
        for i in 0..self.a.nrows() {
            let h = q.support(self.a.row(i).transpose().as_slice())?;
            if h == f64::INFINITY {
                return Ok(Self::empty(self.dim()));
            }
            b[i] -= h;
        }
        Ok(Self {
            a: self.a.clone(),
            b,
        })
    }

    /// The same set without duplicate or redundant rows (one LP per row); the canonical empty
    /// set if empty.
    pub fn remove_redundancy(&self, tol: f64) -> Result<Self> {
        ensure_tol(tol)?;
        if self.is_empty(tol)? {
            return Ok(Self::empty(self.dim()));
        }
        let m = self.a.nrows();
        let mut keep = vec![true; m];
        for i in 0..m {
            let rest: Vec<usize> = (0..m).filter(|&j| j != i && keep[j]).collect();
            let mut a = select_rows(&self.a, &rest);
            a = a.insert_row(rest.len(), 0.0);
            a.row_mut(rest.len()).copy_from(&self.a.row(i));
            let mut b: Vec<f64> = rest.iter().map(|&j| self.b[j]).collect();
            // The copy of row i, moved out by 1, keeps the LP bounded along a_i.
            b.push(self.b[i] + 1.0);
            let value = maximize(self.a.row(i).transpose().as_slice(), &a, &b)?.value();
            if value <= self.b[i] + tol {
                keep[i] = false;
            }
        }
        let rows: Vec<usize> = (0..m).filter(|&i| keep[i]).collect();
        Ok(Self {
            a: select_rows(&self.a, &rows),
            b: DVector::from_iterator(rows.len(), rows.iter().map(|&i| self.b[i])),
        })
    }

    /// f·P for f > 0.
    pub fn scale(&self, f: f64) -> Result<Self> {
        if !(f.is_finite() && f > 0.0) {
            return Err(HdmpcError::invalid("factor", "a finite factor > 0"));
        }
        Ok(Self {
            a: self.a.clone(),
            b: &self.b * f,
        })
    }

    /// P + t.
    pub fn translate(&self, t: &[f64]) -> Result<Self> {
        ensure_vector("t", t, self.dim())?;
        Ok(Self {
            a: self.a.clone(),
            b: &self.b + &self.a * DVector::from_column_slice(t),
        })
    }

    fn same_dim(&self, arg: &'static str, q: &Polytope) -> Result<()> {
        if q.dim() == self.dim() {
            Ok(())
        } else {
            Err(dimension_mismatch(arg, self.dim(), q.dim()))
        }
    }
}

pub(crate) fn ensure_tol(tol: f64) -> Result<()> {
    if tol.is_finite() && tol > 0.0 {
        Ok(())
    } else {
        Err(HdmpcError::invalid("tol", "a finite tolerance > 0"))
    }
}

/// Which side of a linear map M a set of dimension n sits on.
pub(crate) enum MapSide {
    /// M maps the set: shape (k, n).
    From(usize),
    /// M maps into the set: shape (n, k).
    Into(usize),
}

/// M finite and of a shape that fits the set, with k ≥ 1; the error names `M`.
pub(crate) fn ensure_map(m: &DMatrix<f64>, side: MapSide) -> Result<()> {
    let (fits, expected) = match side {
        MapSide::From(n) => (
            m.ncols() == n && m.nrows() > 0,
            format!("(k, {n}) with k ≥ 1"),
        ),
        MapSide::Into(n) => (
            m.nrows() == n && m.ncols() > 0,
            format!("({n}, k) with k ≥ 1"),
        ),
    };
    if !fits {
        return Err(HdmpcError::dimension(
            "M",
            expected,
            format!("({}, {})", m.nrows(), m.ncols()),
        ));
    }
    ensure_finite("M", m.iter())
}

/// Points closer than tol (max norm) to an earlier point are dropped.
fn dedup(points: Vec<DVector<f64>>, tol: f64) -> Vec<DVector<f64>> {
    let mut out: Vec<DVector<f64>> = Vec::with_capacity(points.len());
    for p in points {
        if !out.iter().any(|q| (q - &p).amax() <= tol) {
            out.push(p);
        }
    }
    out
}

/// Convex hull in ℝⁿ: facets from the vertices of the polar set about the centroid, within
/// the points' affine hull; that hull's equations become pairs of opposite rows. Every input
/// point satisfies every row; near-degenerate points (within tol of a facet) may move the facet
/// outwards by up to tol.
pub(crate) fn hull(points: &[DVector<f64>], n: usize, tol: f64) -> Result<Polytope> {
    if points.is_empty() {
        return Ok(Polytope::empty(n));
    }
    let centroid = points.iter().fold(DVector::zeros(n), |s, p| s + p) / points.len() as f64;
    let spread = DMatrix::from_columns(&points.iter().map(|p| p - &centroid).collect::<Vec<_>>());
    let (range, complement) = range_and_complement(&spread, tol);
    let mut rows: Vec<DVector<f64>> = Vec::new();
    let mut rhs = Vec::new();
    for u in complement.column_iter() {
        let offset = u.dot(&centroid);
        rows.push(u.into_owned());
        rhs.push(offset);
        rows.push(-u);
        rhs.push(-offset);
    }
    let chain = if n == 2 && range.ncols() == 2 {
        // In the plane the hull's edges come from gift wrapping: no enumeration (whose
        // near-parallel facets are the fragile case), O(k·h) for k points and h vertices.
        // Fewer than three vertices (points collinear within tol) take the general route.
        planar_hull(points, tol).filter(|c| c.len() >= 3)
    } else {
        None
    };
    if let Some(chain) = chain {
        for (i, p) in chain.iter().enumerate() {
            let q = &chain[(i + 1) % chain.len()];
            let normal = DVector::from_vec(vec![q[1] - p[1], p[0] - q[0]]);
            let offset = points
                .iter()
                .map(|x| normal.dot(x))
                .fold(f64::NEG_INFINITY, f64::max);
            rows.push(normal);
            rhs.push(offset);
        }
    } else if range.ncols() > 0 {
        let z = range.transpose() * &spread;
        for y in polar_vertices(&z, tol)? {
            let normal = &range * y;
            // The offset from the points themselves, not from 1 + normalᵀc: a point within tol
            // of a facet then still satisfies it, so the H-rep never cuts off an input point.
            let offset = points
                .iter()
                .map(|p| normal.dot(p))
                .fold(f64::NEG_INFINITY, f64::max);
            rhs.push(offset);
            rows.push(normal);
        }
    }
    let a = DMatrix::from_rows(&rows.iter().map(|r| r.transpose()).collect::<Vec<_>>());
    Ok(Polytope::normalized(&a, &DVector::from_vec(rhs)))
}

/// The points that are vertices of their hull: those whose active facets (within tol) have
/// normals spanning ℝⁿ. Cheaper and LP-free compared with enumerating the hull's vertices.
pub(crate) fn extreme_points(
    points: &[DVector<f64>],
    n: usize,
    tol: f64,
) -> Result<Vec<DVector<f64>>> {
    if n == 2 && points.len() >= 3 {
        if let Some(chain) = planar_hull(points, tol) {
            return Ok(chain);
        }
    }
    let h = hull(points, n, tol)?;
    let extreme = points.iter().filter(|p| {
        let active: Vec<usize> = (0..h.a.nrows())
            .filter(|&i| h.b[i] - h.a.row(i).transpose().dot(p) <= tol)
            .collect();
        let normals = select_rows(&h.a, &active);
        range_and_complement(&normals.transpose(), 1e-9).0.ncols() == n
    });
    Ok(dedup(extreme.cloned().collect(), tol))
}

/// The hull's vertices of points in the plane, counter-clockwise, by gift wrapping: each step
/// takes the point with no other point to its right, so the result does not depend on any
/// sort order (coordinates equal to round-off made a sorted monotone chain drop corners).
/// Points within tol of the current edge's line count as on it, the farthest wins. `None` if
/// the wrap does not close within one step per point (tolerance-inconsistent input).
fn planar_hull(points: &[DVector<f64>], tol: f64) -> Option<Vec<DVector<f64>>> {
    let lowest = (0..points.len()).min_by(|&i, &j| {
        let (p, q) = (&points[i], &points[j]);
        p[1].total_cmp(&q[1]).then(p[0].total_cmp(&q[0]))
    })?;
    let xy = |i: usize| (points[i][0], points[i][1]);
    let mut chain = vec![lowest];
    let mut at = lowest;
    for _ in 0..points.len() {
        let (ax, ay) = xy(at);
        let mut next = if at == 0 { 1 } else { 0 };
        for r in 0..points.len() {
            if r == at {
                continue;
            }
            let ((qx, qy), (rx, ry)) = (xy(next), xy(r));
            let (pq, pr) = ((qx - ax, qy - ay), (rx - ax, ry - ay));
            let cross = pq.0 * pr.1 - pq.1 * pr.0;
            let reach = pq.0.hypot(pq.1);
            let ahead = pq.0 * pr.0 + pq.1 * pr.1 > 0.0;
            let farther = pr.0.hypot(pr.1) > reach;
            // A point within tol of the edge's line replaces the candidate only if it lies
            // beyond it on the same side of `at`: collinear points behind are not next.
            let on_line = reach <= tol || cross.abs() <= tol * reach;
            if (!on_line && cross < 0.0) || (on_line && farther && (ahead || reach <= tol)) {
                next = r;
            }
        }
        // Closed once back at the start, or at a point within tol of it.
        let (nx, ny) = xy(next);
        let (lx, ly) = xy(lowest);
        if next == lowest
            || ((nx - lx).abs() <= tol && (ny - ly).abs() <= tol)
            || chain.contains(&next)
        {
            return Some(dedup(
                chain.iter().map(|&i| points[i].clone()).collect(),
                tol,
            ));
        }
        chain.push(next);
        at = next;
    }
    None
}

/// Vertices of {y : z_iᵀ y ≤ 1} for points z_i (columns) whose hull has 0 in its interior: each
/// is the normal y of a facet yᵀz ≤ 1 of that hull.
fn polar_vertices(z: &DMatrix<f64>, tol: f64) -> Result<Vec<DVector<f64>>> {
    let radius = z.column_iter().map(|c| c.norm()).fold(0.0, f64::max);
    let far: Vec<usize> = (0..z.ncols())
        .filter(|&i| z.column(i).norm() > tol)
        .collect();
    let a = DMatrix::from_fn(far.len(), z.nrows(), |i, j| {
        z[(j, far[i])] / z.column(far[i]).norm()
    });
    let b: Vec<f64> = far.iter().map(|&i| 1.0 / z.column(i).norm()).collect();
    let (lo, hi) = enclosing_box(&a, &b)?
        .ok_or_else(|| HdmpcError::Solver("hull: the polar set is unbounded".into()))?;
    // A point at primal distance d from a facet has polar slack ≥ d / radius².
    Ok(vertices_in_box(
        &a,
        &b,
        &lo,
        &hi,
        tol / radius.max(1.0).powi(2),
    ))
}

/// Volume of the hull of full-dimensional points in ℝʳ: cones from the centroid over each facet.
fn volume_of_points(points: &[DVector<f64>], tol: f64) -> Result<f64> {
    let r = points.first().map_or(0, |p| p.len());
    if r == 1 {
        let xs = points.iter().map(|p| p[0]);
        return Ok(xs.clone().fold(f64::NEG_INFINITY, f64::max) - xs.fold(f64::INFINITY, f64::min));
    }
    let centroid = points.iter().fold(DVector::zeros(r), |s, p| s + p) / points.len() as f64;
    let spread = DMatrix::from_columns(&points.iter().map(|p| p - &centroid).collect::<Vec<_>>());
    if range_and_complement(&spread, tol).0.ncols() < r {
        return Ok(0.0);
    }
    let facets = hull(points, r, tol)?;
    let mut volume = 0.0;
    for i in 0..facets.a.nrows() {
        let normal = facets.a.row(i).transpose();
        let height = facets.b[i] - normal.dot(&centroid);
        let basis = hyperplane_basis(&normal);
        let on: Vec<DVector<f64>> = points
            .iter()
            .filter(|p| (normal.dot(p) - facets.b[i]).abs() <= tol)
            .map(|p| basis.transpose() * (p - &centroid))
            .collect();
        volume += height * volume_of_points(&on, tol)? / r as f64;
    }
    Ok(volume)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boxed(lb: &[f64], ub: &[f64]) -> Polytope {
        Polytope::from_box(lb, ub).unwrap()
    }

    const TOL: f64 = 1e-7;

    #[test]
    fn box_support_and_volume() {
        let p = boxed(&[-1.0, 0.0], &[2.0, 3.0]);
        assert!((p.support(&[1.0, 1.0]).unwrap() - 5.0).abs() < 1e-7);
        assert!((p.volume(TOL).unwrap() - 9.0).abs() < 1e-9);
        assert_eq!(p.vertices(TOL).unwrap().len(), 4);
    }

    #[test]
    fn minkowski_sum_of_a_triangle_and_a_square() {
        let tri = Polytope::from_vertices(
            &DMatrix::from_row_slice(3, 2, &[0.0, 0.0, 1.0, 0.0, 0.0, 1.0]),
            TOL,
        )
        .unwrap();
        let sq = boxed(&[-1.0, -1.0], &[1.0, 1.0]);
        let sum = tri.minkowski_sum(&sq, TOL).unwrap();
        // Area: 4 (square) + 0.5 (triangle) + perimeter-weighted strips: 2·1 + 2·1 = 8.5.
        assert!((sum.volume(TOL).unwrap() - 8.5).abs() < 1e-9);
        assert_eq!(sum.vertices(TOL).unwrap().len(), 5);
    }

    #[test]
    fn difference_with_itself_is_the_origin() {
        let p = boxed(&[-1.0, -2.0], &[1.0, 3.0]);
        let d = p.pontryagin_difference(&p, TOL).unwrap();
        assert!(!d.is_empty(TOL).unwrap());
        let v = d.vertices(TOL).unwrap();
        assert_eq!(v.len(), 1);
        assert!(v[0].amax() < 1e-6, "{v:?}");
        assert_eq!(d.volume(TOL).unwrap(), 0.0);
    }

    #[test]
    fn singular_map_gives_a_segment() {
        let p = boxed(&[-1.0, -1.0], &[1.0, 1.0]);
        let seg = p
            .linear_map(&DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 0.0, 0.0]), TOL)
            .unwrap();
        let v = seg.vertices(TOL).unwrap();
        assert_eq!(v.len(), 2, "{v:?}");
        assert!(seg.contains(&[2.0, 0.0], TOL).unwrap());
        assert!(!seg.contains(&[0.0, 0.1], TOL).unwrap());
    }

    #[test]
    fn redundancy_and_emptiness() {
        let p = boxed(&[0.0, 0.0], &[1.0, 1.0]);
        let extra = Polytope::new(
            DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 0.0]),
            DVector::from_vec(vec![5.0, 1.0]),
        )
        .unwrap();
        let both = p.intersect(&extra).unwrap();
        assert_eq!(both.remove_redundancy(TOL).unwrap().a().nrows(), 4);
        let far = boxed(&[3.0, 3.0], &[4.0, 4.0]);
        assert!(p.intersect(&far).unwrap().is_empty(TOL).unwrap());
        assert!(p.intersect(&far).unwrap().vertices(TOL).unwrap().is_empty());
    }

    #[test]
    fn unbounded_sets_are_refused_where_vertices_are_needed() {
        let half = Polytope::new(
            DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
            DVector::from_vec(vec![1.0]),
        )
        .unwrap();
        assert!(!half.is_bounded(TOL).unwrap());
        assert_eq!(half.support(&[0.0, 1.0]).unwrap(), f64::INFINITY);
        assert!(half
            .vertices(TOL)
            .unwrap_err()
            .to_string()
            .contains("bounded"));
    }

    #[test]
    fn cube_volume_in_three_dimensions() {
        let c = boxed(&[0.0, 0.0, 0.0], &[1.0, 2.0, 3.0]);
        assert!((c.volume(TOL).unwrap() - 6.0).abs() < 1e-9);
        let rot = DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 2.0, 0.0, 0.0]);
        assert!((c.linear_map(&rot, TOL).unwrap().volume(TOL).unwrap() - 12.0).abs() < 1e-8);
    }
}
