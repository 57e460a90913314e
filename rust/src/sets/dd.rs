//! Vertex enumeration of a bounded, full-dimensional H-polytope by the double description
//! method (Motzkin et al.; Fukuda & Prodon 1996): start from a box that strictly encloses the
//! polytope, cut by one inequality at a time, and create a vertex on every edge that crosses
//! the cut. Edges are found by the combinatorial adjacency test on incidence sets, which keeps
//! degenerate vertices (more than n active rows) correct without any perturbation.

use nalgebra::{DMatrix, DVector};

/// Relative slack below which a vertex is classified as on a hyperplane: round-off level only.
/// The combinatorial adjacency test is exact only if the incidence sets are those of a real
/// polytope. A wider band (1e-9 was used) declares vertices incident to hyperplanes that merely
/// pass near them; with many nearly parallel rows (hulls of clustered points, Minkowski sums,
/// flat sets whose paired rows have offsets ~1e-18) a third vertex then seems to contain the
/// common rows of a true edge, the edge is rejected and its new vertex is never created:
/// vertices (or polar vertices, i.e. hull facets) silently vanish. Near-degenerate vertices
/// split into near-duplicates instead, which the callers merge within their `tol`.
const DEGENERACY: f64 = 1e-12;

/// Up to this many n-row subsets the vertices are found by trying every subset: order- and
/// tolerance-robust, where the double description's incidence bookkeeping can drop vertices on
/// many nearly parallel rows (found by the property tests in 3-D). About 0.2 µs a subset
/// (measured: 6.7 ms for the 34 000 of a 60-row polar in 3-D), so ~30 ms at the limit; beyond
/// it the double description runs.
const MAX_SUBSETS: usize = 150_000;

/// C(m, n), saturating.
fn subsets(m: usize, n: usize) -> usize {
    if n > m {
        return 0;
    }
    (0..n).fold(1usize, |c, i| c.saturating_mul(m - i) / (i + 1))
}

/// Every point where n linearly independent rows meet and no row is violated by more than tol;
/// points within tol (max norm) of one already found are the same vertex.
fn vertices_by_subsets(a: &DMatrix<f64>, b: &[f64], tol: f64) -> Vec<DVector<f64>> {
    let (m, n) = a.shape();
    let mut out: Vec<DVector<f64>> = Vec::new();
    let mut pick: Vec<usize> = (0..n).collect();
    loop {
        let rows = DMatrix::from_fn(n, n, |i, j| a[(pick[i], j)]);
        let rhs = DVector::from_iterator(n, pick.iter().map(|&i| b[i]));
        // Rows have unit norm: |det| is the volume they span. Only exactly (to round-off)
        // dependent rows are skipped; nearly parallel rows still meet at a real vertex, and a
        // far-off intersection is rejected by the feasibility test.
        let lu = rows.lu();
        if lu.determinant().abs() > 1e-14 {
            if let Some(x) = lu.solve(&rhs) {
                let feasible = x.iter().all(|v| v.is_finite())
                    && (0..m).all(|i| a.row(i).transpose().dot(&x) <= b[i] + tol);
                let known =
                    |v: &DVector<f64>| v.iter().zip(x.iter()).all(|(p, q)| (p - q).abs() <= tol);
                if feasible && !out.iter().any(known) {
                    out.push(x);
                }
            }
        }
        // Next n-subset in lexicographic order.
        let Some(i) = (0..n).rev().find(|&i| pick[i] < m - n + i) else {
            return out;
        };
        pick[i] += 1;
        for j in i + 1..n {
            pick[j] = pick[j - 1] + 1;
        }
    }
}

/// Incidence set as a bit set over the rows (the polytope's rows, then 2n box facets).
#[derive(Clone, Debug)]
struct Bits(Vec<u64>);

impl Bits {
    fn new(len: usize) -> Self {
        Self(vec![0; len.div_ceil(64)])
    }

    fn set(&mut self, i: usize) {
        self.0[i / 64] |= 1 << (i % 64);
    }

    fn contains(&self, i: usize) -> bool {
        self.0[i / 64] & (1 << (i % 64)) != 0
    }

    fn and(&self, other: &Self) -> Self {
        Self(self.0.iter().zip(&other.0).map(|(a, b)| a & b).collect())
    }

    fn count(&self) -> usize {
        self.0.iter().map(|w| w.count_ones() as usize).sum()
    }

    fn is_subset_of(&self, other: &Self) -> bool {
        self.0.iter().zip(&other.0).all(|(a, b)| a & !b == 0)
    }
}

struct Vertex {
    x: DVector<f64>,
    incident: Bits,
}

/// Vertices of {x : A x ≤ b} ∩ [lo, hi] where the box must strictly contain the polytope (its
/// facets then never appear in the result) and the polytope must be full-dimensional. A point
/// within `tol` (at most 1e-9 of the box size) of a hyperplane (rows of unit norm) counts as
/// lying on it.
pub fn vertices_in_box(
    a: &DMatrix<f64>,
    b: &[f64],
    lo: &[f64],
    hi: &[f64],
    tol: f64,
) -> Vec<DVector<f64>> {
    let (m, n) = a.shape();
    if m < n {
        // Fewer rows than dimensions: nothing bounded, so no vertex.
        return Vec::new();
    }
    if subsets(m, n) <= MAX_SUBSETS {
        vertices_by_subsets(a, b, tol)
    } else {
        double_description(a, b, lo, hi, tol)
    }
}

fn double_description(
    a: &DMatrix<f64>,
    b: &[f64],
    lo: &[f64],
    hi: &[f64],
    tol: f64,
) -> Vec<DVector<f64>> {
    let (m, n) = a.shape();
    let size = lo.iter().chain(hi).fold(1.0f64, |s, v| s.max(v.abs()));
    let tol = tol.min(DEGENERACY * size);
    let bits = m + 2 * n;
    let mut verts: Vec<Vertex> = (0..1usize << n)
        .map(|mask| {
            let mut incident = Bits::new(bits);
            let x = DVector::from_fn(n, |j, _| {
                let upper = (mask >> j) & 1;
                incident.set(m + 2 * j + upper);
                if upper == 1 {
                    hi[j]
                } else {
                    lo[j]
                }
            });
            Vertex { x, incident }
        })
        .collect();
    for (k, bk) in b.iter().enumerate() {
        let row = a.row(k).transpose();
        let slack: Vec<f64> = verts.iter().map(|v| bk - row.dot(&v.x)).collect();
        if slack.iter().all(|s| *s >= -tol) {
            mark_on_hyperplane(&mut verts, &slack, k, tol);
            continue;
        }
        let mut created = Vec::new();
        for (i, u) in verts.iter().enumerate().filter(|(i, _)| slack[*i] > tol) {
            for (j, w) in verts.iter().enumerate().filter(|(j, _)| slack[*j] < -tol) {
                let common = u.incident.and(&w.incident);
                if !adjacent(&verts, i, j, &common, n) {
                    continue;
                }
                let t = slack[i] / (slack[i] - slack[j]);
                let mut incident = common;
                incident.set(k);
                created.push(Vertex {
                    x: &u.x + (&w.x - &u.x) * t,
                    incident,
                });
            }
        }
        mark_on_hyperplane(&mut verts, &slack, k, tol);
        let mut kept: Vec<Vertex> = verts
            .into_iter()
            .zip(&slack)
            .filter(|(_, s)| **s >= -tol)
            .map(|(v, _)| v)
            .collect();
        kept.extend(created);
        verts = kept;
    }
    verts.into_iter().map(|v| polish(a, b, v)).collect()
}

/// Re-solves a vertex from its active rows: interpolation along successive edges compounds
/// rounding errors, the least-squares solution of A_I x = b_I does not.
fn polish(a: &DMatrix<f64>, b: &[f64], v: Vertex) -> DVector<f64> {
    let (m, n) = a.shape();
    let active: Vec<usize> = (0..m).filter(|&i| v.incident.contains(i)).collect();
    if active.len() < n {
        return v.x;
    }
    let rows = DMatrix::from_fn(active.len(), n, |i, j| a[(active[i], j)]);
    let rhs = DVector::from_iterator(active.len(), active.iter().map(|&i| b[i]));
    match rows.svd(true, true).solve(&rhs, 1e-12) {
        Ok(x) if (&x - &v.x).amax() <= 1e-6 * (1.0 + v.x.amax()) => x,
        _ => v.x,
    }
}

fn mark_on_hyperplane(verts: &mut [Vertex], slack: &[f64], k: usize, tol: f64) {
    for (v, s) in verts.iter_mut().zip(slack) {
        if s.abs() <= tol {
            v.incident.set(k);
        }
    }
}

/// Two vertices span an edge iff they share at least n − 1 active rows and no third vertex is
/// active on all of those.
fn adjacent(verts: &[Vertex], i: usize, j: usize, common: &Bits, n: usize) -> bool {
    common.count() + 1 >= n
        && !verts
            .iter()
            .enumerate()
            .any(|(l, v)| l != i && l != j && common.is_subset_of(&v.incident))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sorted(mut v: Vec<DVector<f64>>) -> Vec<Vec<f64>> {
        let mut out: Vec<Vec<f64>> = v.drain(..).map(|x| x.iter().copied().collect()).collect();
        out.sort_by(|p, q| p.partial_cmp(q).unwrap());
        out
    }

    #[test]
    fn triangle_inside_a_box() {
        // x ≥ 0, y ≥ 0, x + y ≤ 1.
        let s = 0.5f64.sqrt();
        let a = DMatrix::from_row_slice(3, 2, &[-1.0, 0.0, 0.0, -1.0, s, s]);
        let v = double_description(&a, &[0.0, 0.0, s], &[-1.0, -1.0], &[2.0, 2.0], 1e-9);
        let v = sorted(v);
        assert_eq!(v.len(), 3, "{v:?}");
        let expect = [[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]];
        for (p, q) in v.iter().zip(expect) {
            assert!((p[0] - q[0]).abs() < 1e-12 && (p[1] - q[1]).abs() < 1e-12);
        }
    }

    #[test]
    fn degenerate_apex_of_a_pyramid_is_one_vertex() {
        // Square pyramid: base z ≥ 0 on [−1,1]², apex (0,0,1) with four facets through it.
        let mut rows = vec![[0.0, 0.0, -1.0]];
        for (x, y) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let norm: f64 = (x * x + y * y + 1.0f64).sqrt();
            rows.push([x / norm, y / norm, 1.0 / norm]);
        }
        let a = DMatrix::from_fn(5, 3, |i, j| rows[i][j]);
        let b: Vec<f64> = (0..5)
            .map(|i| if i == 0 { 0.0 } else { 1.0 / 2f64.sqrt() })
            .collect();
        for v in [
            double_description(&a, &b, &[-2.0; 3], &[2.0; 3], 1e-9),
            vertices_by_subsets(&a, &b, 1e-9),
        ] {
            assert_eq!(v.len(), 5, "{v:?}");
            assert!(v
                .iter()
                .any(|p| (p - DVector::from_vec(vec![0.0, 0.0, 1.0])).norm() < 1e-12));
        }
    }

    #[test]
    fn both_enumerations_agree_on_a_polytope_with_many_facets() {
        // Tangent planes of the unit sphere at a spiral of points: 60 rows in 3-D.
        let m = 60;
        let rows: Vec<[f64; 3]> = (0..m)
            .map(|k| {
                let z = 1.0 - 2.0 * (k as f64 + 0.5) / m as f64;
                let (r, phi) = ((1.0 - z * z).sqrt(), 2.399963 * k as f64);
                [r * phi.cos(), r * phi.sin(), z]
            })
            .collect();
        let a = DMatrix::from_fn(m, 3, |i, j| rows[i][j]);
        let b = vec![1.0; m];
        let dd = sorted(double_description(&a, &b, &[-5.0; 3], &[5.0; 3], 1e-9));
        let brute = sorted(vertices_by_subsets(&a, &b, 1e-9));
        assert!(dd.len() >= 2 * m - 4, "{} vertices", dd.len());
        assert_eq!(dd.len(), brute.len());
        for (p, q) in dd.iter().zip(&brute) {
            assert!(
                p.iter().zip(q).all(|(x, y)| (x - y).abs() < 1e-9),
                "{p:?} vs {q:?}"
            );
        }
    }
}
