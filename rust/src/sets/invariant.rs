//! Invariant sets of x⁺ = A x + w and x⁺ = A x + B u: the RKKM05 ε-outer approximation of the
//! minimal RPI set, the (robust) maximal positively invariant set of Gilbert & Tan (1991), and
//! the maximal control invariant set by the pre-set iteration X_{k+1} = Pre(X_k) ∩ X_k.

use super::polytope::{ensure_tol, extreme_points, hull, Polytope};
use super::zonotope::Zonotope;
use crate::error::{ensure_finite, HdmpcError, Result};
use crate::linalg::{ensure_shape, ensure_square, spectral_radius};
use nalgebra::{DMatrix, DVector};

/// A disturbance set: either kind of set the toolbox has.
#[derive(Clone, Copy, Debug)]
pub enum SetRef<'a> {
    Polytope(&'a Polytope),
    Zonotope(&'a Zonotope),
}

impl SetRef<'_> {
    pub fn dim(&self) -> usize {
        match self {
            Self::Polytope(p) => p.dim(),
            Self::Zonotope(z) => z.dim(),
        }
    }

    fn support(&self, d: &DVector<f64>) -> Result<f64> {
        match self {
            Self::Polytope(p) => p.support(d.as_slice()),
            Self::Zonotope(z) => z.support(d.as_slice()),
        }
    }
}

/// Support function by the cheapest exact route: closed form for a zonotope, a maximum over
/// vertices for a bounded polytope (instead of one LP per direction).
enum Oracle {
    Points(Vec<DVector<f64>>),
    Zonotope(Zonotope),
}

impl Oracle {
    fn support(&self, d: &DVector<f64>) -> f64 {
        match self {
            Self::Points(v) => v.iter().map(|p| p.dot(d)).fold(f64::NEG_INFINITY, f64::max),
            Self::Zonotope(z) => z.support_at(d),
        }
    }
}

/// F(α, s) = (1 − α)⁻¹ ⊕_{i<s} Aⁱ W with F_∞ ⊆ F(α, s) ⊆ F_∞ ⊕ B∞(ε).
#[derive(Clone, Debug)]
pub struct Mrpi {
    pub set: Polytope,
    /// The same set as a zonotope when W is one.
    pub zonotope: Option<Zonotope>,
    pub s: usize,
    pub alpha: f64,
    /// M(s) of RKKM05 eq. (13): F_s ⊆ B∞(M(s)).
    pub m_s: f64,
}

/// RKKM05 Algorithm 1. α(s) = max_i h_W((Aˢ)ᵀ f_i) / g_i over the rows f_iᵀ w ≤ g_i of W (the
/// transpose matters: h_W(Aˢ f_i) is a known bug that only agrees for symmetric A).
pub fn mrpi_outer(
    a: &DMatrix<f64>,
    w: SetRef<'_>,
    eps: f64,
    max_s: usize,
    tol: f64,
) -> Result<Mrpi> {
    let n = check_dynamics(a, w.dim(), "W")?;
    if !(eps.is_finite() && eps > 0.0) {
        return Err(HdmpcError::invalid("eps", "a finite ε > 0"));
    }
    ensure_tol(tol)?;
    let rho = spectral_radius(a)?;
    if rho >= 1.0 {
        return Err(HdmpcError::invalid(
            "A",
            format!("a Schur matrix (spectral radius < 1), got spectral radius {rho:.6}"),
        ));
    }
    let (h_rep, oracle) = match w {
        SetRef::Polytope(p) => {
            ensure_origin_interior(p, tol)?;
            (p.clone(), Oracle::Points(p.vertices(tol)?))
        }
        SetRef::Zonotope(z) => {
            let h_rep = z.to_polytope(tol)?;
            ensure_origin_interior(&h_rep, tol)?;
            (h_rep, Oracle::Zonotope(z.clone()))
        }
    };
    let rows: Vec<DVector<f64>> = h_rep.a().row_iter().map(|r| r.transpose()).collect();
    let unit = |j: usize, sign: f64| DVector::from_fn(n, |i, _| if i == j { sign } else { 0.0 });
    let mut sums = vec![0.0; 2 * n];
    let mut power = DMatrix::identity(n, n);
    for s in 1..=max_s {
        for j in 0..n {
            sums[2 * j] += oracle.support(&(power.transpose() * unit(j, 1.0)));
            sums[2 * j + 1] += oracle.support(&(power.transpose() * unit(j, -1.0)));
        }
        power = a * power;
        let alpha = rows
            .iter()
            .zip(h_rep.b().iter())
            .map(|(f, g)| oracle.support(&(power.transpose() * f)) / g)
            .fold(0.0, f64::max);
        let m_s = sums.iter().copied().fold(0.0, f64::max);
        if alpha <= eps / (eps + m_s) {
            return finish_mrpi(a, &oracle, s, alpha, m_s, tol);
        }
    }
    Err(HdmpcError::invalid(
        "max_iterations",
        format!("α(s) ≤ ε/(ε + M(s)) within {max_s} terms (ρ(A) = {rho:.6}; raise the limit or ε)"),
    ))
}

fn finish_mrpi(
    a: &DMatrix<f64>,
    oracle: &Oracle,
    s: usize,
    alpha: f64,
    m_s: f64,
    tol: f64,
) -> Result<Mrpi> {
    let scale = 1.0 / (1.0 - alpha);
    let n = a.nrows();
    let (set, zonotope) = match oracle {
        Oracle::Zonotope(z) => {
            let mut sum = z.clone();
            let mut image = z.clone();
            for _ in 1..s {
                image = image.linear_map(a)?;
                sum = sum.minkowski_sum(&image)?;
            }
            let scaled = sum.linear_map(&(DMatrix::identity(n, n) * scale))?;
            (scaled.to_polytope(tol)?, Some(scaled))
        }
        Oracle::Points(vw) => {
            let mut points = vw.clone();
            let mut image = vw.clone();
            for _ in 1..s {
                image = image.iter().map(|v| a * v).collect();
                let sums: Vec<DVector<f64>> = points
                    .iter()
                    .flat_map(|p| image.iter().map(move |v| p + v))
                    .collect();
                // Only the extreme points of each partial sum feed the next one.
                points = extreme_points(&sums, n, tol)?;
            }
            (hull(&points, n, tol)?.scale(scale)?, None)
        }
    };
    Ok(Mrpi {
        set,
        zonotope,
        s,
        alpha,
        m_s,
    })
}

fn check_dynamics(a: &DMatrix<f64>, dim: usize, set_arg: &'static str) -> Result<usize> {
    ensure_square("A", a)?;
    ensure_finite("A", a.iter())?;
    if dim != a.nrows() {
        return Err(HdmpcError::dimension(
            set_arg,
            format!("a set in dimension {}", a.nrows()),
            format!("dimension {dim}"),
        ));
    }
    Ok(a.nrows())
}

fn ensure_origin_interior(w: &Polytope, tol: f64) -> Result<()> {
    let fail = || HdmpcError::invalid("W", "a bounded set with the origin in its interior");
    if w.is_empty(tol)? || !w.is_bounded(tol)? || w.b().iter().any(|g| *g <= tol) {
        return Err(fail());
    }
    Ok(())
}

/// An invariant set and the number of iterations that determined it.
#[derive(Clone, Debug)]
pub struct Invariant {
    pub set: Polytope,
    pub iterations: usize,
}

fn not_determined(max_iterations: usize, hint: &str) -> HdmpcError {
    HdmpcError::invalid(
        "max_iterations",
        format!("a set finitely determined within {max_iterations} iterations (it was not{hint})"),
    )
}

/// The largest O ⊆ X with A O ⊕ W ⊆ O: rows H Aᵏ x ≤ h − Σ_{j<k} h_W((H Aʲ)ᵀ), only violated
/// ones appended (pympc's residual test); stops when a whole step adds none.
pub fn max_positively_invariant(
    a: &DMatrix<f64>,
    x: &Polytope,
    w: Option<SetRef<'_>>,
    max_iterations: usize,
    tol: f64,
) -> Result<Invariant> {
    check_dynamics(a, x.dim(), "X")?;
    if let Some(w) = w {
        check_dynamics(a, w.dim(), "W")?;
    }
    ensure_tol(tol)?;
    let x = x.remove_redundancy(tol)?;
    // Gilbert & Tan's finite determination assumes A asymptotically stable: say when it is
    // not, since more iterations may then never help. Without it the iterates can also shrink
    // towards a point or a sliver on which the LPs stall (an unstable spiral: O∞ = {0} only in
    // the limit), which is the same verdict, not a solver fault.
    let rho = spectral_radius(a)?;
    let hint = if rho >= 1.0 {
        format!("; A's spectral radius is {rho:.4} ≥ 1, so O∞ need not be finitely determined")
    } else {
        String::new()
    };
    match gilbert_tan(a, &x, w, max_iterations, tol) {
        Ok(Some(set)) => Ok(set),
        Ok(None) => Err(not_determined(max_iterations, &hint)),
        Err(HdmpcError::Solver(msg)) if rho >= 1.0 => Err(not_determined(
            max_iterations,
            &format!("{hint}; an LP on the shrinking set failed: {msg}"),
        )),
        Err(e) => Err(e),
    }
}

/// The iteration of `max_positively_invariant`; None when it did not stop within the limit.
fn gilbert_tan(
    a: &DMatrix<f64>,
    x: &Polytope,
    w: Option<SetRef<'_>>,
    max_iterations: usize,
    tol: f64,
) -> Result<Option<Invariant>> {
    let n = x.dim();
    let (h, g) = (x.a().clone(), x.b().clone());
    let mut rows: Vec<DVector<f64>> = h.row_iter().map(|r| r.transpose()).collect();
    let mut rhs: Vec<f64> = g.iter().copied().collect();
    let mut tightening = vec![0.0; h.nrows()];
    let mut power = DMatrix::identity(n, n);
    for k in 1..=max_iterations {
        if let Some(w) = w {
            for (i, t) in tightening.iter_mut().enumerate() {
                *t += w.support(&(power.transpose() * h.row(i).transpose()))?;
            }
        }
        power = a * power;
        let current = stack(&rows, &rhs, n)?;
        if current.is_empty(tol)? {
            return Ok(Some(Invariant {
                set: Polytope::empty(n),
                iterations: k,
            }));
        }
        let mut added = false;
        for i in 0..h.nrows() {
            let row = power.transpose() * h.row(i).transpose();
            let bound = g[i] - tightening[i];
            if current.support(row.as_slice())? > bound + tol * row.norm().max(tol) {
                rows.push(row);
                rhs.push(bound);
                added = true;
            }
        }
        if !added {
            return Ok(Some(Invariant {
                set: current.remove_redundancy(tol)?,
                iterations: k,
            }));
        }
    }
    Ok(None)
}

fn stack(rows: &[DVector<f64>], rhs: &[f64], n: usize) -> Result<Polytope> {
    let a = DMatrix::from_fn(rows.len(), n, |i, j| rows[i][j]);
    Polytope::new(a, DVector::from_column_slice(rhs))
}

/// The largest C ⊆ X such that every x ∈ C has u ∈ U with A x + B u ∈ C. Pre(C) ∩ C is the
/// projection onto x of the vertices of {(x, u) : x ∈ C, A x + B u ∈ C, u ∈ U}; stops when
/// C ⊆ Pre(C) within tol.
pub fn max_control_invariant(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    x: &Polytope,
    u: &Polytope,
    max_iterations: usize,
    tol: f64,
) -> Result<Invariant> {
    let n = check_dynamics(a, x.dim(), "X")?;
    let m = u.dim();
    ensure_shape("B", b, n, m)?;
    ensure_finite("B", b.iter())?;
    ensure_tol(tol)?;
    for (arg, set) in [("X", x), ("U", u)] {
        if set.is_empty(tol)? || !set.is_bounded(tol)? {
            return Err(HdmpcError::invalid(arg, "a bounded non-empty polytope"));
        }
    }
    let mut c = x.remove_redundancy(tol)?;
    for k in 1..=max_iterations {
        let lifted = lift(&c, a, b, u);
        let vertices = lifted.vertices(tol)?;
        if vertices.is_empty() {
            return Ok(Invariant {
                set: Polytope::empty(n),
                iterations: k,
            });
        }
        let projected: Vec<DVector<f64>> =
            vertices.iter().map(|v| v.rows(0, n).into_owned()).collect();
        let next = hull(&projected, n, tol)?.remove_redundancy(tol)?;
        if next.contains_set(&c, tol)? {
            return Ok(Invariant {
                set: next,
                iterations: k,
            });
        }
        c = next;
    }
    Err(not_determined(max_iterations, ""))
}

/// {(x, u) : C x ≤ d, C (A x + B u) ≤ d, U u ≤ e}.
fn lift(c: &Polytope, a: &DMatrix<f64>, b: &DMatrix<f64>, u: &Polytope) -> Polytope {
    let (n, m) = (a.nrows(), b.ncols());
    let (rc, ru) = (c.a().nrows(), u.a().nrows());
    let mut big = DMatrix::zeros(2 * rc + ru, n + m);
    big.view_mut((0, 0), (rc, n)).copy_from(c.a());
    big.view_mut((rc, 0), (rc, n)).copy_from(&(c.a() * a));
    big.view_mut((rc, n), (rc, m)).copy_from(&(c.a() * b));
    big.view_mut((2 * rc, n), (ru, m)).copy_from(u.a());
    let rhs = DVector::from_iterator(
        2 * rc + ru,
        c.b()
            .iter()
            .chain(c.b().iter())
            .chain(u.b().iter())
            .copied(),
    );
    Polytope::normalized(&big, &rhs)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: f64 = 1e-7;

    fn rkkm05() -> (DMatrix<f64>, Polytope) {
        let a = DMatrix::from_row_slice(2, 2, &[-0.17, -0.03, -1.17, -0.03]);
        (a, Polytope::from_box(&[-1.0, -1.0], &[1.0, 1.0]).unwrap())
    }

    #[test]
    fn mrpi_is_robustly_invariant_and_zonotope_agrees() {
        let (a, w) = rkkm05();
        let r = mrpi_outer(&a, SetRef::Polytope(&w), 1e-3, 100, TOL).unwrap();
        let z = Zonotope::new(DVector::zeros(2), DMatrix::identity(2, 2)).unwrap();
        let rz = mrpi_outer(&a, SetRef::Zonotope(&z), 1e-3, 100, TOL).unwrap();
        assert_eq!((r.s, rz.s), (rz.s, r.s));
        assert!((r.alpha - rz.alpha).abs() < 1e-12);
        assert!(r.set.equals(&rz.set, 1e-6).unwrap());
        let image = r
            .set
            .linear_map(&a, TOL)
            .unwrap()
            .minkowski_sum(&w, TOL)
            .unwrap();
        assert!(r.set.contains_set(&image, 1e-6).unwrap());
    }

    #[test]
    fn non_schur_dynamics_and_bad_disturbance_are_refused() {
        let (a, w) = rkkm05();
        let err =
            mrpi_outer(&(a.clone() * 10.0), SetRef::Polytope(&w), 1e-3, 100, TOL).unwrap_err();
        assert!(err.to_string().starts_with("A:"), "{err}");
        let off = Polytope::from_box(&[0.0, -1.0], &[1.0, 1.0]).unwrap();
        let err = mrpi_outer(&a, SetRef::Polytope(&off), 1e-3, 100, TOL).unwrap_err();
        assert!(err.to_string().starts_with("W:"), "{err}");
    }

    #[test]
    fn mpi_of_a_contraction_is_the_constraint_set() {
        let a = DMatrix::identity(2, 2) * 0.5;
        let x = Polytope::from_box(&[-1.0, -1.0], &[1.0, 1.0]).unwrap();
        let o = max_positively_invariant(&a, &x, None, 50, TOL).unwrap();
        assert!(o.set.equals(&x, 1e-6).unwrap());
        let w = Polytope::from_box(&[-0.1, -0.1], &[0.1, 0.1]).unwrap();
        let robust = max_positively_invariant(&a, &x, Some(SetRef::Polytope(&w)), 50, TOL).unwrap();
        // x ∈ O iff 0.5ᵏ|x| + 0.1 Σ_{j<k} 0.5ʲ ≤ 1 for all k: |x| ≤ 1 (k = 0) and 0.5|x| + 0.1 ≤ 1.
        assert!(robust.set.equals(&x, 1e-6).unwrap());
        let big = Polytope::from_box(&[-0.6, -0.6], &[0.6, 0.6]).unwrap();
        let none = max_positively_invariant(&a, &x, Some(SetRef::Polytope(&big)), 50, TOL).unwrap();
        assert!(none.set.is_empty(TOL).unwrap());
    }

    #[test]
    fn control_invariant_set_of_the_double_integrator_is_invariant() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[1.0, 0.5]);
        let x = Polytope::from_box(&[-5.0, -5.0], &[5.0, 5.0]).unwrap();
        let u = Polytope::from_box(&[-1.0], &[1.0]).unwrap();
        let c = max_control_invariant(&a, &b, &x, &u, 100, TOL).unwrap().set;
        assert!(x.contains_set(&c, TOL).unwrap());
        assert!(c.volume(TOL).unwrap() > 1.0);
        for v in c.vertices(TOL).unwrap() {
            let feasible = (-100..=100).any(|k| {
                let uk = k as f64 / 100.0;
                let next = &a * &v + &b * uk;
                c.contains(next.as_slice(), 1e-6).unwrap()
            });
            assert!(feasible, "vertex {v:?} has no admissible input");
        }
    }
}
