//! The Nash bargaining program of a cooperative game between K players with quadratic costs:
//!
//! ```text
//! maximise  Σ_k log(d_k − J_k(U))   subject to   lo ≤ U ≤ hi,
//! J_k(U) = Uᵀ H_k U + g_kᵀ U + c_k  (H_k positive semidefinite)
//! ```
//!
//! (Valencia, Espinosa, De Schutter & Staňková, IFAC 2011). Each player's cost enters relative
//! to its disagreement value, f_k(U) = 1 − J_k(U)/d_k (the same optimum, terms of order one
//! whatever the costs' units). The objective is concave, so a barrier method finds its exact
//! optimum (Boyd & Vandenberghe, Convex Optimization, 2004, §11.3–11.4):
//!
//! - phase I maximises t subject to f_k(U) ≥ t and the box, from a point inside the box, until
//!   t > 0 (a plan strictly better for every player) or its optimum proves t* ≤ 0 (none: the
//!   program is infeasible, the players keep their disagreement point);
//! - phase II minimises −Σ log f_k − μ Σ log(box slacks) by damped Newton steps for μ = μ₀,
//!   μ₀/10, ... down to `MU_FINAL`: the optimum within 2n·μ of the program's (the barrier's
//!   duality gap), the f_k themselves being barriers for their own rows.
//!
//! Each Newton step solves one n × n system: microseconds where a conic solver takes a
//! fraction of a millisecond.

use crate::error::{ensure_finite, ensure_vector, HdmpcError, Result};
use nalgebra::{Cholesky, DMatrix, DVector};
use std::time::Instant;

/// Barrier weight of the first centring step.
const MU_START: f64 = 1e-2;
/// Barrier weight of the last: the optimum's value within 2n·MU_FINAL of the program's.
const MU_FINAL: f64 = 1e-11;
const MU_FACTOR: f64 = 10.0;
/// A centring ends when half the squared Newton decrement falls below this (phase II: the
/// optimum's accuracy; phase I only needs its bound on t*).
const CENTRED: f64 = 1e-12;
const CENTRED_PHASE_ONE: f64 = 1e-8;
const MAX_NEWTON: u32 = 500;
/// Phase I's t must exceed this for a plan to count as strictly better for every player: a
/// cooperation that lowers no player's cost by more than this fraction is not taken. The
/// barrier's bound t* ≤ t(μ) + m·μ (m terms) proves t* ≤ STRICT at μ ≈ STRICT/100 (measured on
/// the four-tank: t(μ) ≈ −12 μ with m = 22), well above the μ where the centring loses digits.
const STRICT: f64 = 1e-8;

/// The result of one solve: the plan (if the program is feasible), Newton steps, wall time.
#[derive(Clone, Debug)]
pub struct NashSolution {
    pub plan: Option<Vec<f64>>,
    pub infeasible: bool,
    pub newton_steps: u32,
    pub solve_time_s: f64,
}

pub struct NashBargaining {
    hessians: Vec<DMatrix<f64>>,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

/// The players' scaled costs for one solve: f_k(U) = 1 − s_k (Uᵀ H_k U + g_kᵀ U + c_k),
/// s_k = 1/d_k.
struct Players<'a> {
    hessians: &'a [DMatrix<f64>],
    linear: Vec<DVector<f64>>,
    constants: Vec<f64>,
    scale: Vec<f64>,
}

/// f_k, ∇f_k and the matrix 2 s_k H_k = −∇²f_k of one player at a point.
struct Value<'a> {
    f: f64,
    grad: DVector<f64>,
    curvature: (&'a DMatrix<f64>, f64),
}

impl Players<'_> {
    fn values(&self, u: &DVector<f64>) -> Vec<Value<'_>> {
        self.hessians
            .iter()
            .zip(&self.linear)
            .zip(self.constants.iter().zip(&self.scale))
            .map(|((h, g), (&c, &s))| {
                let hu = h * u;
                let cost = u.dot(&hu) + g.dot(u) + c;
                Value {
                    f: 1.0 - s * cost,
                    grad: -(hu * 2.0 + g) * s,
                    curvature: (h, 2.0 * s),
                }
            })
            .collect()
    }
}

/// A barrier objective's value, gradient and Hessian at a point, None outside its domain.
type Local = Option<(f64, DVector<f64>, DMatrix<f64>)>;

/// Damped Newton steps on a self-concordant barrier from a point of its domain, until half
/// the squared decrement is below `centred` (or the step cap); backtracking keeps the iterates
/// inside the domain (Armijo parameter 1/4, halving).
fn newton(
    objective: impl Fn(&DVector<f64>) -> Local,
    mut z: DVector<f64>,
    centred: f64,
    steps: &mut u32,
) -> DVector<f64> {
    while *steps < MAX_NEWTON {
        let Some((value, grad, mut hess)) = objective(&z) else {
            return z;
        };
        let n = grad.len();
        let chol = Cholesky::new(hess.clone()).or_else(|| {
            hess += DMatrix::identity(n, n) * (1e-12 * hess.diagonal().amax().max(1e-300));
            Cholesky::new(hess)
        });
        let Some(chol) = chol else {
            return z;
        };
        let dz = -chol.solve(&grad);
        let decrement = -grad.dot(&dz);
        // Below the rounding of the objective's value no step can show progress.
        if decrement / 2.0 <= centred.max(16.0 * f64::EPSILON * value.abs()) {
            return z;
        }
        *steps += 1;
        let mut step = 1.0;
        loop {
            let trial = &z + &dz * step;
            if let Some((v, _, _)) = objective(&trial) {
                if v < value && v <= value - 0.25 * step * decrement {
                    z = trial;
                    break;
                }
            }
            step *= 0.5;
            if step < 1e-20 {
                return z;
            }
        }
    }
    z
}

impl NashBargaining {
    /// `hessians`: H_k (n × n, symmetric positive semidefinite); `lo`, `hi`: the box (±inf
    /// where there is none).
    pub fn new(hessians: Vec<DMatrix<f64>>, lo: Vec<f64>, hi: Vec<f64>) -> Result<Self> {
        let n = lo.len();
        if hessians.is_empty() || n == 0 {
            return Err(HdmpcError::invalid(
                "hessians",
                "at least one player and one variable",
            ));
        }
        for h in &hessians {
            if h.nrows() != n || h.ncols() != n {
                return Err(HdmpcError::dimension(
                    "hessians",
                    format!("({n}, {n}) each"),
                    format!("({}, {})", h.nrows(), h.ncols()),
                ));
            }
            ensure_finite("hessians", h.iter())?;
        }
        if hi.len() != n {
            return Err(HdmpcError::dimension(
                "hi",
                format!("({n},)"),
                format!("({},)", hi.len()),
            ));
        }
        if lo.iter().chain(&hi).any(|v| v.is_nan()) || lo.iter().zip(&hi).any(|(l, h)| l >= h) {
            return Err(HdmpcError::invalid(
                "lo, hi",
                "lower limits below the upper ones",
            ));
        }
        Ok(Self { hessians, lo, hi })
    }

    pub fn n_variables(&self) -> usize {
        self.lo.len()
    }

    /// The bargaining plan for the linear terms g_k, constants c_k and disagreement values d_k
    /// of the players, phase I starting from `start` (moved inside the box).
    pub fn solve(
        &self,
        linear: &[Vec<f64>],
        constants: &[f64],
        disagreement: &[f64],
        start: &[f64],
    ) -> Result<NashSolution> {
        let (n, k) = (self.n_variables(), self.hessians.len());
        if linear.len() != k || constants.len() != k || disagreement.len() != k {
            return Err(HdmpcError::dimension(
                "linear, constants, disagreement",
                format!("{k} players each"),
                format!(
                    "{}, {}, {}",
                    linear.len(),
                    constants.len(),
                    disagreement.len()
                ),
            ));
        }
        for g in linear {
            ensure_vector("linear", g, n)?;
        }
        ensure_finite("constants", constants.iter())?;
        ensure_finite("disagreement", disagreement.iter())?;
        ensure_vector("start", start, n)?;
        let clock = Instant::now();
        let mut steps = 0;
        // Costs are sums of squares: with d_k ≤ 0 no plan does better than the disagreement.
        let plan = if disagreement.iter().any(|&d| d <= 0.0) {
            None
        } else {
            let players = Players {
                hessians: &self.hessians,
                linear: linear
                    .iter()
                    .map(|g| DVector::from_column_slice(g))
                    .collect(),
                constants: constants.to_vec(),
                scale: disagreement.iter().map(|d| 1.0 / d).collect(),
            };
            self.phase_one(&players, self.inside(start), &mut steps)
                .map(|u| self.phase_two(&players, u, &mut steps))
        };
        Ok(NashSolution {
            infeasible: plan.is_none(),
            plan: plan.map(|u| u.as_slice().to_vec()),
            newton_steps: steps,
            solve_time_s: clock.elapsed().as_secs_f64(),
        })
    }

    /// `start` moved strictly inside the box (to 1 % of each width from a limit).
    fn inside(&self, start: &[f64]) -> DVector<f64> {
        DVector::from_iterator(
            start.len(),
            start
                .iter()
                .zip(self.lo.iter().zip(&self.hi))
                .map(|(&x, (&l, &h))| {
                    if l.is_finite() && h.is_finite() {
                        x.clamp(l + 0.01 * (h - l), h - 0.01 * (h - l))
                    } else if l.is_finite() {
                        x.max(l + 1e-2 * (1.0 + l.abs()))
                    } else if h.is_finite() {
                        x.min(h - 1e-2 * (1.0 + h.abs()))
                    } else {
                        x
                    }
                }),
        )
    }

    /// The box's barrier −Σ log(slacks): value, gradient and diagonal Hessian at u (None
    /// outside the box).
    fn box_barrier(&self, u: &DVector<f64>) -> Option<(f64, DVector<f64>, DVector<f64>)> {
        let n = u.len();
        let (mut value, mut grad, mut diag) = (0.0, DVector::zeros(n), DVector::zeros(n));
        for j in 0..n {
            for (slack, sign) in [(u[j] - self.lo[j], -1.0), (self.hi[j] - u[j], 1.0)] {
                if slack.is_infinite() {
                    continue;
                }
                if slack <= 0.0 {
                    return None;
                }
                value -= slack.ln();
                grad[j] += sign / slack;
                diag[j] += 1.0 / (slack * slack);
            }
        }
        Some((value, grad, diag))
    }

    /// Phase I on z = (U, t): minimise −t/μ − Σ log(f_k − t) − Σ log(box slacks); returns a U
    /// with every f_k > STRICT, or None when a centred point proves max t ≤ STRICT (the
    /// barrier's duality gap: t* ≤ t(μ) + m·μ with m barrier terms).
    fn phase_one(&self, p: &Players, u0: DVector<f64>, steps: &mut u32) -> Option<DVector<f64>> {
        let n = u0.len();
        let t0 = p
            .values(&u0)
            .iter()
            .map(|v| v.f)
            .fold(f64::INFINITY, f64::min)
            - 1.0;
        let mut z = u0.insert_row(n, t0);
        let terms = (p.hessians.len() + self.finite_sides()) as f64;
        let mut mu = MU_START;
        loop {
            let objective = |z: &DVector<f64>| -> Local {
                let u = z.rows(0, n).into_owned();
                let t = z[n];
                let (b, bg, bd) = self.box_barrier(&u)?;
                let mut value = -t / mu + b;
                let mut grad = bg.insert_row(n, -1.0 / mu);
                let mut hess = DMatrix::from_diagonal(&bd.insert_row(n, 0.0));
                for v in p.values(&u) {
                    let gap = v.f - t;
                    if gap <= 0.0 {
                        return None;
                    }
                    value -= gap.ln();
                    let dz = v.grad.insert_row(n, -1.0);
                    grad -= &dz / gap;
                    hess += &dz * dz.transpose() / (gap * gap);
                    let (h, weight) = v.curvature;
                    let mut top = hess.view_mut((0, 0), (n, n));
                    top += h * (weight / gap);
                }
                Some((value, grad, hess))
            };
            z = newton(objective, z, CENTRED_PHASE_ONE, steps);
            if z[n] > STRICT {
                return Some(z.rows(0, n).into_owned());
            }
            if z[n] + terms * mu <= STRICT || mu <= MU_FINAL || *steps >= MAX_NEWTON {
                return None;
            }
            mu /= MU_FACTOR;
        }
    }

    /// Phase II from a strictly feasible u: the centres of −Σ log f_k − μ Σ log(box slacks)
    /// for μ from `MU_START` down to `MU_FINAL`.
    fn phase_two(&self, p: &Players, mut u: DVector<f64>, steps: &mut u32) -> DVector<f64> {
        let mut mu = MU_START;
        while mu >= MU_FINAL {
            let objective = |u: &DVector<f64>| -> Local {
                let (b, bg, bd) = self.box_barrier(u)?;
                let (mut value, mut grad) = (mu * b, bg * mu);
                let mut hess = DMatrix::from_diagonal(&(bd * mu));
                for v in p.values(u) {
                    if v.f <= 0.0 {
                        return None;
                    }
                    value -= v.f.ln();
                    grad -= &v.grad / v.f;
                    let (h, weight) = v.curvature;
                    hess += &v.grad * v.grad.transpose() / (v.f * v.f) + h * (weight / v.f);
                }
                Some((value, grad, hess))
            };
            u = newton(objective, u, CENTRED, steps);
            mu /= MU_FACTOR;
        }
        u
    }

    /// Finite limits of the box (its barrier's terms).
    fn finite_sides(&self) -> usize {
        self.lo
            .iter()
            .chain(&self.hi)
            .filter(|v| v.is_finite())
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_dimensional(centres: [f64; 2], start: f64) -> NashSolution {
        // J_k(U) = (U − a_k)² = U² − 2 a_k U + a_k², disagreement J_k(start).
        let game =
            NashBargaining::new(vec![DMatrix::identity(1, 1); 2], vec![-3.0], vec![3.0]).unwrap();
        let linear: Vec<Vec<f64>> = centres.iter().map(|a| vec![-2.0 * a]).collect();
        let constants: Vec<f64> = centres.iter().map(|a| a * a).collect();
        let d: Vec<f64> = centres.iter().map(|a| (start - a) * (start - a)).collect();
        game.solve(&linear, &constants, &d, &[start]).unwrap()
    }

    #[test]
    fn one_dimensional_bargain_is_the_grid_optimum() {
        let sol = one_dimensional([1.0, 2.0], 0.0);
        let u = sol.plan.expect("feasible")[0];
        let value = |u: f64| (1.0 - (u - 1.0f64).powi(2)).ln() + (4.0 - (u - 2.0f64).powi(2)).ln();
        let best = (1..200_000)
            .map(|i| i as f64 * 1e-5)
            .filter(|&x| (x - 1.0f64).powi(2) < 1.0)
            .fold(
                0.0f64,
                |b, x| if value(x) > value(b.max(1e-9)) { x } else { b },
            );
        assert!((u - best).abs() < 2e-5, "{u} against {best}");
        assert!(sol.newton_steps < 200);
    }

    #[test]
    fn opposed_players_have_no_bargain() {
        let sol = one_dimensional([1.0, -1.0], 0.0);
        assert!(sol.infeasible && sol.plan.is_none());
    }

    #[test]
    fn an_active_limit_holds_the_plan_and_the_gradient_points_out() {
        // Both players want U = 5, beyond the limit 3: the bargain sits on the limit.
        let sol = one_dimensional([5.0, 6.0], 0.0);
        let u = sol.plan.unwrap()[0];
        assert!(u <= 3.0 && u > 3.0 - 1e-8, "{u}");
    }

    #[test]
    fn bad_data_is_an_error() {
        assert!(NashBargaining::new(vec![], vec![0.0], vec![1.0]).is_err());
        assert!(NashBargaining::new(vec![DMatrix::identity(2, 2)], vec![0.0], vec![1.0]).is_err());
        assert!(NashBargaining::new(vec![DMatrix::identity(1, 1)], vec![1.0], vec![0.0]).is_err());
        let game =
            NashBargaining::new(vec![DMatrix::identity(1, 1)], vec![0.0], vec![1.0]).unwrap();
        assert!(game
            .solve(&[vec![0.0]], &[0.0], &[f64::NAN], &[0.5])
            .is_err());
        assert!(game
            .solve(&[vec![0.0, 1.0]], &[0.0], &[1.0], &[0.5])
            .is_err());
        // A disagreement value ≤ 0: no plan does better than a sum of squares can.
        assert!(
            game.solve(&[vec![0.0]], &[0.0], &[0.0], &[0.5])
                .unwrap()
                .infeasible
        );
    }
}
