//! Small dense LPs over Clarabel: maximise cᵀx s.t. A x ≤ b. The set operations read an
//! unbounded LP as a support value of +∞ and an infeasible one as an empty set, so both are
//! outcomes here, not errors. Optima are polished onto their active rows (see `polish`), so a
//! value is exact to round-off rather than to the interior-point tolerance.

use crate::error::{HdmpcError, Result};
use crate::qp::csc_from_dense;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolution, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus,
};
use nalgebra::{DMatrix, DVector, Dyn, SVD};

/// Singular values of the active rows below this fraction of the largest are dependence.
const RANK: f64 = 1e-10;
/// Round-off level, relative to the data, for a polished point's KKT conditions: c a
/// nonnegative combination of the active rows, each of them tight, every row satisfied. Far
/// below the solver's 1e-8, far above the ~1e-15 of a backward-stable solve.
const KKT: f64 = 1e-11;
/// Least cᵀd, relative to ‖c‖₁, over the box ‖d‖∞ ≤ 1 that makes a recession direction d a
/// ray of unboundedness: far above the interior-point tolerance of the ray LP's value.
const RAY: f64 = 1e-7;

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
/// that `settle_breakdown` cannot decide is an error.
pub fn maximize(c: &[f64], a: &DMatrix<f64>, b: &[f64]) -> Result<Lp> {
    match interior_point(c, a, b) {
        Err(HdmpcError::Solver(msg)) => settle_breakdown(c, a, b, msg),
        outcome => outcome,
    }
}

/// Unboundedness along a weak ray is where Clarabel's infeasibility detection stalls: on an
/// unbounded set with a line in it (the tracking MPC's (x, θ) constraint set under joint
/// rows, cᵀv ~ 4e-3 along an exact null direction v of A) it ran out of iterations instead of
/// certifying dual infeasibility. The LP is unbounded exactly when it is feasible and some
/// d with A d ≤ 0 has cᵀd > 0; both are LPs on which the solver does not stall (the first is
/// bounded by a box on d, the second has c = 0). A breakdown on a bounded LP stays an error.
fn settle_breakdown(c: &[f64], a: &DMatrix<f64>, b: &[f64], msg: String) -> Result<Lp> {
    let (m, n) = a.shape();
    // A d ≤ 0, then d ≤ 1 and −d ≤ 1 row by row.
    let rays = DMatrix::from_fn(m + 2 * n, n, |i, j| match i.checked_sub(m) {
        None => a[(i, j)],
        Some(k) if k == j => 1.0,
        Some(k) if k == j + n => -1.0,
        Some(_) => 0.0,
    });
    let bounds: Vec<f64> = (0..m + 2 * n)
        .map(|i| if i < m { 0.0 } else { 1.0 })
        .collect();
    let ray = interior_point(c, &rays, &bounds)?.value();
    let scale: f64 = c.iter().map(|v| v.abs()).sum();
    if ray <= RAY * scale {
        return Err(HdmpcError::Solver(msg));
    }
    Ok(match interior_point(&vec![0.0; n], a, b)? {
        Lp::Infeasible => Lp::Infeasible,
        _ => Lp::Unbounded,
    })
}

fn interior_point(c: &[f64], a: &DMatrix<f64>, b: &[f64]) -> Result<Lp> {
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
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            let x = polished_optimum(c, a, b, sol);
            Ok(Lp::Optimal {
                value: c.iter().zip(&x).map(|(ci, xi)| ci * xi).sum(),
                x,
                duals: sol.z.clone(),
            })
        }
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Ok(Lp::Infeasible),
        SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => Ok(Lp::Unbounded),
        other => Err(HdmpcError::Solver(format!(
            "LP of {m} rows in {n} variables ended with status {other:?}"
        ))),
    }
}

/// The optimum moved onto its active rows by `polish`, or the solver's own where no active
/// set among the candidates certifies. Rows are ranked by dual over slack and prefixes of
/// that ranking tried: first the solver's split (dual above slack), then shorter ones, then
/// up to n rows longer. Near a degenerate optimum the split is unsure either way: a row at a
/// distance of ~1e-5 can still have the larger dual, an active row with a small multiplier
/// the smaller one.
fn polished_optimum(
    c: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
    sol: &DefaultSolution<f64>,
) -> Vec<f64> {
    let (m, n) = a.shape();
    let (z, s) = (&sol.z, &sol.s);
    let mut order: Vec<usize> = (0..m).collect();
    // z_i/s_i descending, compared crosswise since a slack may be 0.
    order.sort_by(|&i, &j| (z[j] * s[i]).total_cmp(&(z[i] * s[j])));
    let split = order.iter().filter(|&&i| z[i] > s[i]).count();
    (1..=split)
        .rev()
        .chain(split + 1..=m.min(split + n))
        .find_map(|k| polish(c, a, b, &sol.x, z, &order[..k]))
        .unwrap_or_else(|| sol.x.clone())
}

/// The interior-point optimum x is only feasible to the solver's tolerance (~1e-8), and cᵀx
/// is off by about Σ zᵢ (aᵢᵀx − bᵢ): at a sharp vertex, where nearly parallel rows meet
/// (the image of a thin polytope, say), the duals z reach 10²–10³ and the value misses by
/// up to 4e-6. The least-norm step onto the equalities of the `active` rows lands on the optimal
/// face to round-off. It is taken only when the KKT conditions hold there to round-off:
/// duals ≥ 0 on those rows that combine to c (`duals_certify`), each of them tight, and
/// every row satisfied; the point is then optimal whatever the solver's own accuracy.
fn polish(
    c: &[f64],
    a: &DMatrix<f64>,
    b: &[f64],
    x: &[f64],
    z: &[f64],
    active: &[usize],
) -> Option<Vec<f64>> {
    let rows = DMatrix::from_fn(active.len(), a.ncols(), |i, j| a[(active[i], j)]);
    let x = DVector::from_column_slice(x);
    let gap = DVector::from_iterator(active.len(), active.iter().map(|&i| b[i])) - &rows * &x;
    let z = DVector::from_iterator(active.len(), active.iter().map(|&i| z[i]));
    let c = DVector::from_column_slice(c);
    let dual_gap = &c - rows.transpose() * &z;
    let svd = rows.svd(true, true);
    let cut = RANK * svd.singular_values.max();
    if !duals_certify(&svd, cut, &c, z, &dual_gap) {
        return None;
    }
    let polished = x + svd.solve(&gap, cut).ok()?;
    let mut is_active = vec![false; a.nrows()];
    active.iter().for_each(|&i| is_active[i] = true);
    let scale = 1.0 + polished.amax();
    let kkt = (0..a.nrows()).all(|i| {
        let excess = a.row(i).transpose().dot(&polished) - b[i];
        let limit = KKT * (b[i].abs() + a.row(i).norm() * scale);
        // Tight, not merely feasible: parallel active rows with different offsets leave the
        // least-squares point strictly between them, inside the set but off the optimum.
        excess <= limit && (!is_active[i] || excess >= -limit)
    });
    kkt.then(|| polished.iter().copied().collect())
}

/// Whether duals y ≥ 0 with A_Iᵀ y = c exist, to round-off, for the active rows A_I = U Σ Vᵀ
/// (`svd`). Tried: the solver's duals z plus the least-norm correction of their residual
/// `dual_gap` = c − A_Iᵀ z. Starting from z, not from 0, matters for dependent rows (a flat
/// set's opposite pairs), where the least-norm y itself gives one of a pair a negative dual.
/// The sign is what rules out a wrong active set: a vertex next to the optimum has tight,
/// feasible rows whose span holds c too.
fn duals_certify(
    svd: &SVD<f64, Dyn, Dyn>,
    cut: f64,
    c: &DVector<f64>,
    z: DVector<f64>,
    dual_gap: &DVector<f64>,
) -> bool {
    let (Some(u), Some(v_t)) = (svd.u.as_ref(), svd.v_t.as_ref()) else {
        return false;
    };
    let mut rest = c.clone();
    let mut y = z;
    for (k, sigma) in svd.singular_values.iter().enumerate() {
        if *sigma > cut {
            let v = v_t.row(k).transpose();
            rest -= &v * v.dot(c);
            y += u.column(k) * (v.dot(dual_gap) / sigma);
        }
    }
    let signed = y.iter().all(|yi| *yi >= -KKT * y.amax());
    rest.norm() <= KKT * c.norm() && signed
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
    fn a_weak_ray_along_a_line_of_the_set_is_unbounded() {
        // A slab |x₀ + x₁| ≤ 1 in 3-D (a plane of lines in it) and a direction with only a
        // small component along the line x₀ = −x₁: unbounded.
        let a = DMatrix::from_row_slice(2, 3, &[1.0, 1.0, 0.0, -1.0, -1.0, 0.0]);
        let b = [1.0, 1.0];
        let ray = settle_breakdown(&[1.0, 1.0 - 4e-3, 0.0], &a, &b, String::new());
        assert_eq!(ray.unwrap(), Lp::Unbounded);
        let bounded = settle_breakdown(&[1.0, 1.0, 0.0], &a, &b, "kept".into());
        assert!(matches!(bounded, Err(HdmpcError::Solver(m)) if m == "kept"));
        let empty = settle_breakdown(&[0.0, 1.0, 0.0], &a, &[-1.0, -1.0], String::new());
        assert_eq!(empty.unwrap(), Lp::Infeasible);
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

    /// A wedge of half-angle ~1e-3 along x with its tip at (10, 0): the tip's duals are ~500.
    fn thin_wedge() -> (DMatrix<f64>, Vec<f64>) {
        let (eps, tip) = (1e-3, 10.0);
        let norm = (1.0f64 + eps * eps).sqrt();
        let a = DMatrix::from_row_slice(
            3,
            2,
            &[eps / norm, 1.0 / norm, eps / norm, -1.0 / norm, -1.0, 0.0],
        );
        (a, vec![eps * tip / norm, eps * tip / norm, 0.0])
    }

    #[test]
    fn the_tip_of_a_thin_wedge_is_exact_to_round_off() {
        // The interior-point value alone misses by 5e-9 here (and by 4e-6 at the tip of the
        // 3-D needle in tests/test_sets.py); polished, round-off is left.
        let (a, b) = thin_wedge();
        for c in [[1.0, 0.0], [0.8, 0.6], [0.8, -0.6]] {
            let lp = maximize(&c, &a, &b).unwrap();
            assert!((lp.value() - 10.0 * c[0]).abs() < 1e-12, "{c:?}: {lp:?}");
        }
    }

    #[test]
    fn a_neighbouring_vertex_or_a_point_between_parallel_rows_is_not_certified() {
        let near = |p: Option<Vec<f64>>, q: [f64; 2]| {
            p.is_some_and(|p| p.iter().zip(q).all(|(u, v)| (u - v).abs() < 1e-14))
        };
        let (a, b) = unit_square();
        let (x, z) = ([0.9, 0.9], [0.0; 4]);
        // c = (1, 0.001) is maximal at (1, 1); (1, 0) needs a negative dual on y ≥ 0.
        let c = [1.0, 1e-3];
        assert!(near(polish(&c, &a, &b, &x, &z, &[0, 2]), [1.0, 1.0]));
        assert_eq!(polish(&c, &a, &b, &x, &z, &[0, 3]), None);
        // x ≤ 1 and x ≤ 1.5 both taken as active: least squares lands at x = 1.25.
        let mut a = a.insert_row(4, 0.0);
        a[(4, 0)] = 1.0;
        let b = [b, vec![1.5]].concat();
        let z = [0.0; 5];
        assert_eq!(polish(&[1.0, 0.0], &a, &b, &x, &z, &[0, 4]), None);
        assert!(near(polish(&[1.0, 0.0], &a, &b, &x, &z, &[0]), [1.0, 0.9]));
    }
}
