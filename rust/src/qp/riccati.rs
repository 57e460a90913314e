//! Structured primal–dual interior-point method for the sparse MPC QP (Rao, Wright & Rawlings,
//! J. Optim. Theory Appl. 99(3), 1998): the Newton system of every iteration is an LQ problem,
//! solved by a Riccati recursion in O(N (n_x + n_u)³) instead of a sparse LDLᵀ of the whole KKT
//! matrix. Mehrotra's predictor–corrector drives the barrier.
//!
//! It accepts exactly the sparse stacking of `problem.rs` without terminal equality or tracking:
//!
//! ```text
//! variables  u_0..u_{N−1}, x_1..x_N, and optionally one slack ε
//! minimise   ½ Σ (u_kᵀH_u,k u_k + x_{k+1}ᵀH_x,k x_{k+1}) + ½ h_ε ε² + qᵀz
//! subject to x_{k+1} − A_k x_k − B_k u_k = b_k          (x_0 is a parameter, folded into b_0)
//!            a_r z_{j(r)} + δ_r ε ≤ h_r                 (one variable per row, or ε alone)
//! ```
//!
//! The single soft-constraint slack ε couples every stage; it is eliminated by a Schur complement
//! (one extra LQ solve per iteration), so the recursion stays banded. Each pass over the rows
//! does all the row-wise work of its phase at once: on MPC problems the rows outnumber the
//! stage-wise arithmetic. A converged (or stalled) iterate is then polished on its active set and
//! replaced only by a KKT-certified optimum, so plans come out exact where a bound is weakly
//! active, as the active-set method's do.

use super::problem::ParametricQp;
use crate::error::{HdmpcError, Result};
use clarabel::algebra::CscMatrix;

/// Fraction of the distance to the boundary of the positive orthant a step may cover.
const STEP_TO_BOUNDARY: f64 = 0.99;
/// `Rows::var` of a row on ε alone.
const NO_VAR: usize = usize::MAX;
/// Penalty weight of an active row in the polishing step, relative to the Hessian's largest
/// entry. Each augmented-Lagrangian round shrinks the active rows' residual by about its
/// inverse, but the residual's round-off floor grows with it and the multiplier update ρ·g
/// multiplies that floor again: 1e6 left the multipliers noisy to 2e-3 on a drawn case, 1e3
/// reaches a 1e-13 floor in 2–3 rounds (measured).
const POLISH_PENALTY: f64 = 1e3;
const POLISH_ROUNDS: u32 = 8;
/// The polishing rounds stop once the active rows' residual is this fraction of the tolerance.
const POLISH_RESIDUAL: f64 = 1e-4;

/// Outcome of one solve.
#[derive(Clone, Debug, PartialEq)]
pub struct RiccatiSolution {
    pub z: Vec<f64>,
    /// Multiplier of every inequality row.
    pub multipliers: Vec<f64>,
    pub iterations: u32,
    pub converged: bool,
    /// Whether the iterate was replaced by the verified optimum of its active set.
    pub polished: bool,
    pub objective: f64,
}

#[derive(Clone, Copy)]
struct Dims {
    n: usize,
    nx: usize,
    nu: usize,
    nz: usize,
    slack: Option<usize>,
}

impl Dims {
    fn x_start(&self) -> usize {
        self.n * self.nu
    }
}

/// n_x and n_u for the stage kernels: compile-time constants for the common small sizes, so
/// that their few-entry loops unroll (measured 2–3× on the four-tank agents' QPs), or runtime
/// values for any other size. One generic code path serves both.
trait StageDims: Copy {
    fn nx(self) -> usize;
    fn nu(self) -> usize;
}

#[derive(Clone, Copy)]
struct Fixed<const NX: usize, const NU: usize>;

impl<const NX: usize, const NU: usize> StageDims for Fixed<NX, NU> {
    #[inline(always)]
    fn nx(self) -> usize {
        NX
    }
    #[inline(always)]
    fn nu(self) -> usize {
        NU
    }
}

#[derive(Clone, Copy)]
struct Runtime {
    nx: usize,
    nu: usize,
}

impl StageDims for Runtime {
    #[inline(always)]
    fn nx(self) -> usize {
        self.nx
    }
    #[inline(always)]
    fn nu(self) -> usize {
        self.nu
    }
}

/// Calls a stage kernel with the `StageDims` matching `dims`.
macro_rules! with_stage_dims {
    ($dims:expr, $f:ident($($arg:expr),* $(,)?)) => {
        match ($dims.nx, $dims.nu) {
            (1, 1) => $f(Fixed::<1, 1>, $($arg),*),
            (2, 1) => $f(Fixed::<2, 1>, $($arg),*),
            (2, 2) => $f(Fixed::<2, 2>, $($arg),*),
            (3, 1) => $f(Fixed::<3, 1>, $($arg),*),
            (4, 1) => $f(Fixed::<4, 1>, $($arg),*),
            (4, 2) => $f(Fixed::<4, 2>, $($arg),*),
            (nx, nu) => $f(Runtime { nx, nu }, $($arg),*),
        }
    };
}

/// The stage data, row-major blocks: A_k (n_x×n_x), B_k (n_x×n_u), H_u,k, H_x,k (of x_{k+1}).
struct Stages {
    a: Vec<f64>,
    b: Vec<f64>,
    h_u: Vec<f64>,
    h_x: Vec<f64>,
    h_slack: f64,
}

/// Inequality rows, `coef · z[var] + slack_coef · ε ≤ h`, stored column-wise for tight loops.
struct Rows {
    var: Vec<usize>,
    coef: Vec<f64>,
    slack_coef: Vec<f64>,
}

/// The Riccati recursion of one stage-wise Hessian: per stage, the cost-to-go Hessian of
/// x_{k+1}, the inverse of the input Hessian (explicit: a multiplication, not a division, sits
/// on the solve's dependency chain) and the feedback gain.
#[derive(Clone)]
struct Factor {
    value: Vec<f64>,
    inv_huu: Vec<f64>,
    gain: Vec<f64>,
}

/// Scratch vectors of the stage recursions.
struct StageScratch {
    h_u: Vec<f64>,
    h_x: Vec<f64>,
    feedforward: Vec<f64>,
    pb: Vec<f64>,
    pa: Vec<f64>,
    hux: Vec<f64>,
    huu: Vec<f64>,
    w: Vec<f64>,
    g_u: Vec<f64>,
    lin: Vec<f64>,
    nu_k: Vec<f64>,
    nu_prev: Vec<f64>,
}

/// Iterates and per-iteration vectors, allocated once: z-sized, row-sized, and dynamics-sized.
struct Iterate {
    z: Vec<f64>,
    lambda: Vec<f64>,
    s: Vec<f64>,
    hz: Vec<f64>,
    grad: Vec<f64>,
    diag: Vec<f64>,
    border: Vec<f64>,
    y1: Vec<f64>,
    g: Vec<f64>,
    dz: Vec<f64>,
    r_p: Vec<f64>,
    sigma: Vec<f64>,
    /// 1/s and 1/λ of the iterate: the row loops of both directions multiply instead of divide.
    inv_s: Vec<f64>,
    inv_lambda: Vec<f64>,
    r_c: Vec<f64>,
    d_lambda: Vec<f64>,
    d_s: Vec<f64>,
    d_lambda_aff: Vec<f64>,
    d_s_aff: Vec<f64>,
    r_e: Vec<f64>,
    minus_e: Vec<f64>,
    zero_e: Vec<f64>,
    /// cᵀy₁ of the current factorisation.
    c_y1: f64,
}

pub struct RiccatiIpm {
    dims: Dims,
    stages: Stages,
    rows: Rows,
    max_iter: u32,
    tolerance: f64,
    /// ρ of the polishing step: `POLISH_PENALTY` times (1 + the Hessian's largest entry).
    polish_penalty: f64,
    /// The recursion without barrier terms: it gives the unconstrained optimum in one solve,
    /// which is the answer whenever it violates no row.
    unconstrained: Factor,
    factor: Factor,
    scratch: StageScratch,
    it: Iterate,
}

fn csc_entries(m: &CscMatrix<f64>) -> impl Iterator<Item = (usize, usize, f64)> + '_ {
    (0..m.n).flat_map(move |j| {
        (m.colptr[j]..m.colptr[j + 1]).map(move |k| (m.rowval[k], j, m.nzval[k]))
    })
}

fn not_structured(why: &str) -> HdmpcError {
    HdmpcError::invalid(
        "solver",
        format!(
            "'clarabel' or 'active-set' for this problem: the Riccati solver needs the plain \
             sparse MPC form ({why})"
        ),
    )
}

/// Where a decision variable sits: input i of stage k, state i of x_{k+1}, or the slack.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Var {
    U(usize, usize),
    X(usize, usize),
    Slack,
}

impl Dims {
    fn var(&self, j: usize) -> Var {
        if Some(j) == self.slack {
            Var::Slack
        } else if j < self.x_start() {
            Var::U(j / self.nu, j % self.nu)
        } else {
            let i = j - self.x_start();
            Var::X(i / self.nx, i % self.nx)
        }
    }
}

impl RiccatiIpm {
    pub fn new(qp: &ParametricQp, max_iter: u32, tolerance: f64) -> Result<Self> {
        let (n, nx, nu) = (qp.horizon, qp.nx, qp.nu);
        if qp.form != super::Form::Sparse {
            return Err(not_structured("the condensed form"));
        }
        if !qp.vars.xs.is_empty() || qp.n_eq != n * nx {
            return Err(not_structured("tracking or a terminal equality"));
        }
        if qp.control_horizon != n {
            return Err(not_structured("a control horizon shorter than the horizon"));
        }
        let dims = Dims {
            n,
            nx,
            nu,
            nz: qp.vars.len,
            slack: qp.vars.slack,
        };
        let mut stages = Stages {
            a: vec![0.0; n * nx * nx],
            b: vec![0.0; n * nx * nu],
            h_u: vec![0.0; n * nu * nu],
            h_x: vec![0.0; n * nx * nx],
            h_slack: 0.0,
        };
        read_hessian(&dims, &mut stages, &qp.hessian_upper)?;
        let rows = read_constraints(&dims, &mut stages, &qp.a, qp.n_ineq)?;
        let mut scratch = StageScratch::new(&dims);
        scratch.h_u.copy_from_slice(&stages.h_u);
        scratch.h_x.copy_from_slice(&stages.h_x);
        let mut unconstrained = Factor::new(&dims);
        with_stage_dims!(
            dims,
            riccati_factor(&dims, &stages, &mut unconstrained, &mut scratch)
        );
        let h_max = stages
            .h_u
            .iter()
            .chain(&stages.h_x)
            .fold(stages.h_slack.abs(), |a, v| a.max(v.abs()));
        Ok(Self {
            polish_penalty: POLISH_PENALTY * (1.0 + h_max),
            it: Iterate::new(&dims, qp.n_ineq),
            factor: unconstrained.clone(),
            unconstrained,
            scratch,
            dims,
            stages,
            rows,
            max_iter,
            tolerance,
        })
    }

    /// Solves with gradient `q` and right-hand side `b` (dynamics rows first) of the stacked QP.
    pub fn solve(&mut self, q: &[f64], b: &[f64]) -> RiccatiSolution {
        let d = self.dims;
        let (b_dyn, h) = b.split_at(d.n * d.nx);
        if self.try_unconstrained(q, b_dyn, h) {
            // Only ε ≥ 0 binds: its multiplier is ε's cost (on the first such row, should there
            // be several); every other row is slack.
            let it = &mut self.it;
            it.lambda.iter_mut().for_each(|l| *l = 0.0);
            let eps_row =
                (0..h.len()).find(|&r| self.rows.var[r] == NO_VAR && self.rows.slack_coef[r] < 0.0);
            if let (Some(e), Some(r)) = (self.dims.slack, eps_row) {
                it.lambda[r] = q[e] / -self.rows.slack_coef[r];
            }
            return self.finish(q, 0, true, false);
        }
        self.start(b_dyn, h, (1.0 + max_abs(q)).sqrt());
        let m = h.len().max(1) as f64;
        // ε's cost is the soft-constraint penalty, orders above the rest of q: its residual is
        // judged on its own scale, so that it does not loosen the test on the plan.
        let q_eps = d.slack.map_or(0.0, |e| q[e].abs());
        let q_plan = q
            .iter()
            .enumerate()
            .filter(|(j, _)| Some(*j) != d.slack)
            .fold(0.0f64, |a, (_, v)| a.max(v.abs()));
        let (b_scale, h_scale) = (1.0 + max_abs(b_dyn), 1.0 + max_abs(h));
        let mut iterations = self.max_iter;
        // One pass more than steps: the iterate after the last step is tested too.
        for iteration in 0..=self.max_iter {
            let (gap, r_p_max, border_curvature) = self.linearise(q, h);
            with_stage_dims!(
                d,
                dynamics_residual(&d, &self.stages, &self.it.z, b_dyn, &mut self.it.r_e)
            );
            let objective = objective_from(&self.it.z, &self.it.hz, q);
            if gap <= self.tolerance * objective.abs().max(1.0)
                && r_p_max <= self.tolerance * h_scale
                && max_abs(&self.it.r_e) <= self.tolerance * b_scale
                && with_stage_dims!(
                    d,
                    dual_residual(&d, &self.stages, &self.it.grad, &mut self.scratch)
                ) <= self.tolerance * (1.0 + q_plan.max(self.plan_gradient_scale(q)))
                && d.slack.map_or(true, |e| {
                    self.it.grad[e].abs() <= self.tolerance * (1.0 + q_eps)
                })
            {
                let polished = self.polish(q, b_dyn, h);
                return self.finish(q, iteration, true, polished);
            }
            if iteration == self.max_iter {
                break;
            }
            self.factorize();
            let mu = gap / m;
            let it = &mut self.it;
            for r in 0..it.r_c.len() {
                it.r_c[r] = it.lambda[r] * it.s[r];
            }
            let alpha = self.direction(true, border_curvature).min(1.0);
            let it = &mut self.it;
            let mut mu_affine = 0.0;
            for r in 0..it.r_c.len() {
                mu_affine +=
                    (it.lambda[r] + alpha * it.d_lambda[r]) * (it.s[r] + alpha * it.d_s[r]);
            }
            let centring = if mu > 0.0 {
                (mu_affine / m / mu).powi(3)
            } else {
                0.0
            };
            std::mem::swap(&mut it.d_lambda, &mut it.d_lambda_aff);
            std::mem::swap(&mut it.d_s, &mut it.d_s_aff);
            for r in 0..it.r_c.len() {
                it.r_c[r] =
                    it.lambda[r] * it.s[r] + it.d_lambda_aff[r] * it.d_s_aff[r] - centring * mu;
            }
            let alpha = (STEP_TO_BOUNDARY * self.direction(false, border_curvature)).min(1.0);
            let it = &mut self.it;
            if !alpha.is_finite() || it.dz.iter().any(|v| !v.is_finite()) {
                iterations = iteration;
                break;
            }
            axpy(alpha, &it.dz, &mut it.z);
            axpy(alpha, &it.d_lambda, &mut it.lambda);
            axpy(alpha, &it.d_s, &mut it.s);
        }
        // A KKT-verified polish is the optimum whether or not the barrier had converged.
        let polished = self.polish(q, b_dyn, h);
        self.finish(q, iterations, polished, polished)
    }

    fn finish(
        &mut self,
        q: &[f64],
        iterations: u32,
        converged: bool,
        polished: bool,
    ) -> RiccatiSolution {
        let it = &mut self.it;
        it.hz.iter_mut().for_each(|v| *v = 0.0);
        with_stage_dims!(
            self.dims,
            hessian_product_add(&self.dims, &self.stages, &it.z, &mut it.hz)
        );
        RiccatiSolution {
            objective: objective_from(&it.z, &it.hz, q),
            z: it.z.clone(),
            multipliers: it.lambda.clone(),
            iterations,
            converged,
            polished,
        }
    }

    /// max(‖Hz‖∞, ‖Gᵀλ‖∞) over the plan, the scale of the dual residual's terms (as Clarabel's
    /// relative test): its round-off grows with them as rows become active, and an absolute
    /// 1e-8 was never met on a drawn problem whose residual then grew until the step overflowed.
    fn plan_gradient_scale(&self, q: &[f64]) -> f64 {
        let it = &self.it;
        (0..self.dims.nz)
            .filter(|j| Some(*j) != self.dims.slack)
            .fold(0.0f64, |a, j| {
                let constraint_force = it.grad[j] - it.hz[j] - q[j];
                a.max(it.hz[j].abs()).max(constraint_force.abs())
            })
    }

    /// Active-set polish, as OSQP's: an interior point stopped at gap `tolerance` leaves the plan
    /// only √gap-accurate where a bound is weakly active (its multiplier near 0), 1.9e-5 on a
    /// drawn 2-state problem. The rows whose multiplier exceeds their slack are taken as
    /// equalities, and an augmented Lagrangian over the same bordered Riccati recursion finds
    /// that equality-constrained optimum (each round one LQ solve; the penalty is the barrier's
    /// σ on the active rows). It replaces the iterate only if it passes the KKT test (every row
    /// satisfied, the active ones with equality, their multipliers non-negative; stationarity
    /// holds by construction). Leaves `it.z`, `it.lambda` untouched when it fails.
    fn polish(&mut self, q: &[f64], b_dyn: &[f64], h: &[f64]) -> bool {
        let curvature = self.polish_curvature();
        self.factorize();
        let h_scale = 1.0 + max_abs(h);
        let mut eps = 0.0;
        for round in 0..POLISH_ROUNDS {
            eps = self.polish_round(q, b_dyn, h, curvature, round == 0);
            if self.update_polish_multipliers(h, eps) <= POLISH_RESIDUAL * self.tolerance * h_scale
            {
                break;
            }
        }
        if !self.polish_is_optimal(h, eps) {
            return false;
        }
        let it = &mut self.it;
        it.z.copy_from_slice(&it.dz);
        it.lambda.copy_from_slice(&it.d_lambda);
        true
    }

    /// One augmented-Lagrangian minimisation: `it.dz` (and the returned ε) minimise the cost
    /// plus Σ_active yᵣgᵣ + ½ρgᵣ² with y in `it.d_lambda`, gᵣ = aᵣz + δᵣε − hᵣ. The first round
    /// also solves for ε's border response y₁, which later rounds reuse.
    fn polish_round(
        &mut self,
        q: &[f64],
        b_dyn: &[f64],
        h: &[f64],
        curvature: f64,
        first: bool,
    ) -> f64 {
        let d = self.dims;
        let (st, rows, it) = (&self.stages, &self.rows, &mut self.it);
        let (fac, sc) = (&self.factor, &mut self.scratch);
        it.g.copy_from_slice(q);
        let mut g_eps = 0.0;
        for (r, h_r) in h.iter().enumerate() {
            if it.sigma[r] > 0.0 {
                let w = it.d_lambda[r] - it.sigma[r] * h_r;
                if rows.var[r] != NO_VAR {
                    it.g[rows.var[r]] += rows.coef[r] * w;
                }
                g_eps += rows.slack_coef[r] * w;
            }
        }
        if first && d.slack.is_some() {
            let (f, e, y) = (
                [&it.g[..], &it.border[..]],
                [b_dyn, &it.zero_e[..]],
                [&mut it.dz[..], &mut it.y1[..]],
            );
            with_stage_dims!(d, lq_solve(&d, st, fac, f, e, sc, y));
            it.c_y1 = dot(&it.border, &it.y1);
        } else {
            let (f, e, y) = ([&it.g[..]], [b_dyn], [&mut it.dz[..]]);
            with_stage_dims!(d, lq_solve(&d, st, fac, f, e, sc, y));
        }
        let Some(e) = d.slack else {
            return 0.0;
        };
        let eps = -(it.g[e] + g_eps + dot(&it.border, &it.dz)) / (curvature + it.c_y1);
        axpy(eps, &it.y1, &mut it.dz);
        it.dz[e] = eps;
        eps
    }

    /// y ← y + ρg on the active rows; returns their largest |g|.
    fn update_polish_multipliers(&mut self, h: &[f64], eps: f64) -> f64 {
        let (rows, it) = (&self.rows, &mut self.it);
        let mut worst = 0.0f64;
        for (r, h_r) in h.iter().enumerate() {
            if it.sigma[r] > 0.0 {
                let residual = row_value(rows, r, &it.dz, eps) - h_r;
                it.d_lambda[r] += it.sigma[r] * residual;
                worst = worst.max(residual.abs());
            }
        }
        worst
    }

    /// KKT at the tolerance: stationarity holds by construction, so the rows must hold, the
    /// active ones with equality (complementarity), with non-negative multipliers.
    fn polish_is_optimal(&self, h: &[f64], eps: f64) -> bool {
        let (rows, it) = (&self.rows, &self.it);
        let tol = self.tolerance;
        let (h_scale, y_scale) = (1.0 + max_abs(h), 1.0 + max_abs(&it.d_lambda));
        h.iter().enumerate().all(|(r, h_r)| {
            let residual = row_value(rows, r, &it.dz, eps) - h_r;
            let excess = if it.sigma[r] > 0.0 {
                residual.abs()
            } else {
                residual
            };
            excess <= tol * h_scale && it.d_lambda[r] >= -tol * y_scale
        })
    }

    /// Marks the active rows (multiplier above slack) with the penalty σ = ρ and their starting
    /// multipliers in `it.d_lambda`, the others with 0; fills the stage diagonals and the ε
    /// border of Σ ρ gᵣgᵣᵀ, and returns ε's curvature.
    fn polish_curvature(&mut self) -> f64 {
        let (st, rho) = (&self.stages, self.polish_penalty);
        let (rows, it) = (&self.rows, &mut self.it);
        it.diag.iter_mut().for_each(|v| *v = 0.0);
        it.border.iter_mut().for_each(|v| *v = 0.0);
        let mut curvature = st.h_slack;
        for r in 0..it.lambda.len() {
            let active = it.lambda[r] > it.s[r];
            it.sigma[r] = if active { rho } else { 0.0 };
            it.d_lambda[r] = if active { it.lambda[r] } else { 0.0 };
            if !active {
                continue;
            }
            let (j, a, delta) = (rows.var[r], rows.coef[r], rows.slack_coef[r]);
            if j != NO_VAR {
                it.diag[j] += a * a * rho;
                it.border[j] += a * delta * rho;
            }
            curvature += delta * delta * rho;
        }
        if let Some(e) = self.dims.slack {
            it.border[e] = 0.0;
        }
        curvature
    }

    /// The minimiser with every row ignored and ε = 0, left in `it.z` if it satisfies every row:
    /// then it is the optimum (all multipliers zero but ε ≥ 0's, which is its cost q_ε > 0).
    fn try_unconstrained(&mut self, q: &[f64], b_dyn: &[f64], h: &[f64]) -> bool {
        if self.dims.slack.is_some_and(|e| q[e] <= 0.0) {
            return false;
        }
        let it = &mut self.it;
        let (d, st, fac, sc) = (
            &self.dims,
            &self.stages,
            &self.unconstrained,
            &mut self.scratch,
        );
        with_stage_dims!(d, lq_solve(d, st, fac, [q], [b_dyn], sc, [&mut it.z[..]]));
        let tol = self.tolerance * (1.0 + max_abs(h));
        let rows = &self.rows;
        (0..h.len()).all(|r| {
            let v = rows.var[r];
            let value = if v == NO_VAR {
                0.0
            } else {
                rows.coef[r] * it.z[v]
            };
            value <= h[r] + tol
        })
    }

    /// Inputs at the centre of their bounds (0 where unbounded), states from the dynamics, ε = 0,
    /// slacks s = max(h − Gz, 1), multipliers `multiplier`. Multipliers on the scale of the
    /// gradient (√(1 + ‖q‖∞)) took 11 iterations against 16 for multipliers of 1 on the
    /// four-tank agents' QPs, whose soft-constraint penalty puts 1e4 in q (measured).
    fn start(&mut self, b_dyn: &[f64], h: &[f64], multiplier: f64) {
        let d = self.dims;
        let (rows, it) = (&self.rows, &mut self.it);
        let x0 = d.x_start();
        // Reuse two scratch vectors as the inputs' lower and upper bounds.
        let (lo, hi) = (&mut it.g[..x0], &mut it.dz[..x0]);
        lo.iter_mut().for_each(|v| *v = f64::NEG_INFINITY);
        hi.iter_mut().for_each(|v| *v = f64::INFINITY);
        for (r, h_r) in h.iter().enumerate() {
            let j = rows.var[r];
            if j < x0 && rows.slack_coef[r] == 0.0 {
                let limit = h_r / rows.coef[r];
                if rows.coef[r] > 0.0 {
                    hi[j] = hi[j].min(limit);
                } else {
                    lo[j] = lo[j].max(limit);
                }
            }
        }
        it.z.iter_mut().for_each(|v| *v = 0.0);
        for j in 0..x0 {
            it.z[j] = match (lo[j].is_finite(), hi[j].is_finite()) {
                (true, true) => 0.5 * (lo[j] + hi[j]),
                (true, false) => lo[j] + 1.0,
                (false, true) => hi[j] - 1.0,
                (false, false) => 0.0,
            };
        }
        with_stage_dims!(d, simulate_states(&d, &self.stages, b_dyn, &mut it.z));
        for (r, h_r) in h.iter().enumerate() {
            it.s[r] = (h_r - row_value(rows, r, &it.z, 0.0)).max(1.0);
            it.lambda[r] = multiplier;
        }
    }

    /// One pass over the rows at the current iterate: the primal residual r_p = Gz + s − h, the
    /// Lagrangian gradient Hz + q + Gᵀλ (equality multipliers left out: the Newton step projects
    /// them away), σ = λ/s, and the barrier terms GᵀΣG split into stage diagonals, the ε border
    /// and ε's own curvature (returned with λᵀs and max |r_p|).
    fn linearise(&mut self, q: &[f64], h: &[f64]) -> (f64, f64, f64) {
        let d = self.dims;
        let (rows, it) = (&self.rows, &mut self.it);
        it.hz.iter_mut().for_each(|v| *v = 0.0);
        with_stage_dims!(d, hessian_product_add(&d, &self.stages, &it.z, &mut it.hz));
        it.grad.copy_from_slice(&it.hz);
        axpy(1.0, q, &mut it.grad);
        it.diag.iter_mut().for_each(|v| *v = 0.0);
        it.border.iter_mut().for_each(|v| *v = 0.0);
        let eps = d.slack.map_or(0.0, |e| it.z[e]);
        let (mut gap, mut r_p_max, mut curvature, mut grad_eps) =
            (0.0, 0.0f64, self.stages.h_slack, 0.0);
        for (r, h_r) in h.iter().enumerate() {
            let (j, a, delta) = (rows.var[r], rows.coef[r], rows.slack_coef[r]);
            let (lam, s) = (it.lambda[r], it.s[r]);
            let inv_s = 1.0 / s;
            let sigma = lam * inv_s;
            it.inv_s[r] = inv_s;
            it.inv_lambda[r] = 1.0 / lam;
            let mut value = delta * eps;
            if j != NO_VAR {
                value += a * it.z[j];
                it.grad[j] += a * lam;
                it.diag[j] += a * a * sigma;
                it.border[j] += a * delta * sigma;
            }
            let r_p = value + s - h_r;
            it.r_p[r] = r_p;
            it.sigma[r] = sigma;
            if r_p.abs() > r_p_max {
                r_p_max = r_p.abs();
            }
            gap += lam * s;
            grad_eps += delta * lam;
            curvature += delta * delta * sigma;
        }
        if let Some(e) = d.slack {
            it.grad[e] += grad_eps;
            it.border[e] = 0.0;
        }
        (gap, r_p_max, curvature)
    }

    /// Factorises the barrier-augmented recursion.
    fn factorize(&mut self) {
        let d = self.dims;
        let (sc, it) = (&mut self.scratch, &mut self.it);
        sc.h_u.copy_from_slice(&self.stages.h_u);
        sc.h_x.copy_from_slice(&self.stages.h_x);
        for k in 0..d.n {
            for i in 0..d.nu {
                sc.h_u[k * d.nu * d.nu + i * d.nu + i] += it.diag[k * d.nu + i];
            }
            for i in 0..d.nx {
                sc.h_x[k * d.nx * d.nx + i * d.nx + i] += it.diag[d.x_start() + k * d.nx + i];
            }
        }
        with_stage_dims!(d, riccati_factor(&d, &self.stages, &mut self.factor, sc));
    }

    /// Newton direction for the complementarity residual in `it.r_c` (λ∘s minus its target),
    /// after eliminating ds and dλ: a bordered LQ problem in (z, ε) whose ε is eliminated by
    /// its Schur complement, with curvature `curvature` and the LQ response y₁ to the border c
    /// (solved beside the predictor, reused by the corrector). Leaves dz, dλ, ds in `it` and
    /// returns the largest step that keeps λ and s non-negative (capped at 1/0.99).
    fn direction(&mut self, predictor: bool, curvature: f64) -> f64 {
        let d = self.dims;
        let (rows, it) = (&self.rows, &mut self.it);
        it.g.copy_from_slice(&it.grad);
        // ε's entry is summed in a register: adding to it.g[e] row after row would chain every
        // row through one memory location.
        let mut g_eps = 0.0;
        for r in 0..it.r_c.len() {
            let w = it.sigma[r] * it.r_p[r] - it.r_c[r] * it.inv_s[r];
            if rows.var[r] != NO_VAR {
                it.g[rows.var[r]] += rows.coef[r] * w;
            }
            g_eps += rows.slack_coef[r] * w;
        }
        if let Some(e) = d.slack {
            it.g[e] += g_eps;
        }
        for (m, r) in it.minus_e.iter_mut().zip(&it.r_e) {
            *m = -r;
        }
        let (st, fac, sc) = (&self.stages, &self.factor, &mut self.scratch);
        if predictor && d.slack.is_some() {
            it.zero_e.iter_mut().for_each(|v| *v = 0.0);
            let (f, e, y) = (
                [&it.g[..], &it.border[..]],
                [&it.minus_e[..], &it.zero_e[..]],
                [&mut it.dz[..], &mut it.y1[..]],
            );
            with_stage_dims!(d, lq_solve(&d, st, fac, f, e, sc, y));
            it.c_y1 = dot(&it.border, &it.y1);
        } else {
            with_stage_dims!(
                d,
                lq_solve(
                    &d,
                    st,
                    fac,
                    [&it.g[..]],
                    [&it.minus_e[..]],
                    sc,
                    [&mut it.dz[..]]
                )
            );
        }
        let mut d_eps = 0.0;
        if let Some(e) = d.slack {
            d_eps = -(it.g[e] + dot(&it.border, &it.dz)) / (curvature + it.c_y1);
            axpy(d_eps, &it.y1, &mut it.dz);
            it.dz[e] = d_eps;
        }
        // The step to the boundary is 1 / max(−dλ/λ, −ds/s): no division inside the loop.
        let mut inverse_step = STEP_TO_BOUNDARY;
        for r in 0..it.r_c.len() {
            let j = rows.var[r];
            let coupled = if j == NO_VAR {
                0.0
            } else {
                rows.coef[r] * it.dz[j]
            };
            let g_dz = coupled + rows.slack_coef[r] * d_eps;
            let dl = it.sigma[r] * (g_dz + it.r_p[r]) - it.r_c[r] * it.inv_s[r];
            let ds = -(it.r_c[r] + it.s[r] * dl) * it.inv_lambda[r];
            it.d_lambda[r] = dl;
            it.d_s[r] = ds;
            // Plain comparisons: f64::max's NaN handling would lengthen the loop's dependency chain.
            let (a, b) = (-dl * it.inv_lambda[r], -ds * it.inv_s[r]);
            if a > inverse_step {
                inverse_step = a;
            }
            if b > inverse_step {
                inverse_step = b;
            }
        }
        1.0 / inverse_step
    }
}

fn read_hessian(d: &Dims, st: &mut Stages, upper: &CscMatrix<f64>) -> Result<()> {
    let (nx, nu) = (d.nx, d.nu);
    for (i, j, v) in csc_entries(upper) {
        match (d.var(i), d.var(j)) {
            (Var::U(k, a), Var::U(l, b)) if k == l => {
                st.h_u[k * nu * nu + a * nu + b] = v;
                st.h_u[k * nu * nu + b * nu + a] = v;
            }
            (Var::X(k, a), Var::X(l, b)) if k == l => {
                st.h_x[k * nx * nx + a * nx + b] = v;
                st.h_x[k * nx * nx + b * nx + a] = v;
            }
            (Var::Slack, Var::Slack) => st.h_slack = v,
            _ => return Err(not_structured("a Hessian coupling two stages")),
        }
    }
    Ok(())
}

fn read_constraints(d: &Dims, st: &mut Stages, a: &CscMatrix<f64>, n_ineq: usize) -> Result<Rows> {
    let (nx, nu) = (d.nx, d.nu);
    let n_eq = d.n * nx;
    let mut rows = Rows {
        var: vec![NO_VAR; n_ineq],
        coef: vec![0.0; n_ineq],
        slack_coef: vec![0.0; n_ineq],
    };
    let mut identity_seen = vec![false; n_eq];
    for (row, j, v) in csc_entries(a) {
        if row >= n_eq {
            let r = row - n_eq;
            if d.var(j) == Var::Slack {
                rows.slack_coef[r] = v;
            } else if rows.var[r] != NO_VAR {
                return Err(not_structured("a row with two variables"));
            } else {
                rows.var[r] = j;
                rows.coef[r] = v;
            }
            continue;
        }
        let (k, i) = (row / nx, row % nx);
        match d.var(j) {
            Var::X(l, c) if l == k && c == i && v == 1.0 => identity_seen[row] = true,
            Var::X(l, c) if l + 1 == k => st.a[k * nx * nx + i * nx + c] = -v,
            Var::U(l, c) if l == k => st.b[k * nx * nu + i * nu + c] = -v,
            _ => return Err(not_structured("dynamics rows of another shape")),
        }
    }
    if identity_seen.iter().any(|seen| !seen) {
        return Err(not_structured("dynamics rows of another shape"));
    }
    Ok(rows)
}

fn row_value(rows: &Rows, r: usize, z: &[f64], eps: f64) -> f64 {
    let j = rows.var[r];
    let v = if j == NO_VAR {
        0.0
    } else {
        rows.coef[r] * z[j]
    };
    v + rows.slack_coef[r] * eps
}

/// States x_1..x_N of `z` from its inputs and the dynamics.
fn simulate_states<S: StageDims>(sd: S, d: &Dims, st: &Stages, b_dyn: &[f64], z: &mut [f64]) {
    let (nx, nu) = (sd.nx(), sd.nu());
    for k in 0..d.n {
        let (head, tail) = z.split_at_mut(d.x_start() + k * nx);
        let next = &mut tail[..nx];
        next.copy_from_slice(&b_dyn[k * nx..(k + 1) * nx]);
        if k > 0 {
            let prev = &head[d.x_start() + (k - 1) * nx..];
            mat_vec_add(1.0, &st.a[k * nx * nx..], nx, nx, prev, next);
        }
        mat_vec_add(
            1.0,
            &st.b[k * nx * nu..],
            nx,
            nu,
            &head[k * nu..(k + 1) * nu],
            next,
        );
    }
}

fn dynamics_residual<S: StageDims>(
    sd: S,
    d: &Dims,
    st: &Stages,
    z: &[f64],
    b_dyn: &[f64],
    r: &mut [f64],
) {
    let (nx, nu, x0) = (sd.nx(), sd.nu(), d.x_start());
    for k in 0..d.n {
        let out = &mut r[k * nx..(k + 1) * nx];
        for (i, o) in out.iter_mut().enumerate() {
            *o = z[x0 + k * nx + i] - b_dyn[k * nx + i];
        }
        if k > 0 {
            mat_vec_add(
                -1.0,
                &st.a[k * nx * nx..],
                nx,
                nx,
                &z[x0 + (k - 1) * nx..],
                out,
            );
        }
        mat_vec_add(-1.0, &st.b[k * nx * nu..], nx, nu, &z[k * nu..], out);
    }
}

fn hessian_product_add<S: StageDims>(sd: S, d: &Dims, st: &Stages, z: &[f64], out: &mut [f64]) {
    let (nx, nu, x0) = (sd.nx(), sd.nu(), d.x_start());
    for k in 0..d.n {
        let (u, x) = (k * nu, x0 + k * nx);
        mat_vec_add(
            1.0,
            &st.h_u[k * nu * nu..],
            nu,
            nu,
            &z[u..u + nu],
            &mut out[u..u + nu],
        );
        mat_vec_add(
            1.0,
            &st.h_x[k * nx * nx..],
            nx,
            nx,
            &z[x..x + nx],
            &mut out[x..x + nx],
        );
    }
    if let Some(e) = d.slack {
        out[e] += st.h_slack * z[e];
    }
}

fn objective_from(z: &[f64], hz: &[f64], q: &[f64]) -> f64 {
    z.iter()
        .zip(hz)
        .zip(q)
        .map(|((z, hz), q)| z * (0.5 * hz + q))
        .sum()
}

/// ∞-norm of the Lagrangian gradient on the inputs after the best equality multipliers: the
/// costates ν_k follow backwards from the state blocks, which they make exactly zero.
fn dual_residual<S: StageDims>(
    sd: S,
    d: &Dims,
    st: &Stages,
    grad: &[f64],
    sc: &mut StageScratch,
) -> f64 {
    let (n, nx, nu, x0) = (d.n, sd.nx(), sd.nu(), d.x_start());
    for (v, g) in sc
        .nu_k
        .iter_mut()
        .zip(&grad[x0 + (n - 1) * nx..x0 + n * nx])
    {
        *v = -g;
    }
    let mut worst = 0.0f64;
    for k in (0..n).rev() {
        let residual = &mut sc.g_u[..nu];
        residual.copy_from_slice(&grad[k * nu..(k + 1) * nu]);
        mat_t_vec_add(-1.0, &st.b[k * nx * nu..], nx, nu, &sc.nu_k, residual);
        worst = worst.max(max_abs(residual));
        if k > 0 {
            for (p, g) in sc
                .nu_prev
                .iter_mut()
                .zip(&grad[x0 + (k - 1) * nx..x0 + k * nx])
            {
                *p = -g;
            }
            mat_t_vec_add(1.0, &st.a[k * nx * nx..], nx, nx, &sc.nu_k, &mut sc.nu_prev);
            std::mem::swap(&mut sc.nu_k, &mut sc.nu_prev);
        }
    }
    worst
}

/// Backward Riccati recursion over the stage Hessians in `sc.h_u`, `sc.h_x`.
fn riccati_factor<S: StageDims>(
    sd: S,
    d: &Dims,
    st: &Stages,
    f: &mut Factor,
    sc: &mut StageScratch,
) {
    let (n, nx, nu) = (d.n, sd.nx(), sd.nu());
    let (xx, xu, uu) = (nx * nx, nx * nu, nu * nu);
    f.value[(n - 1) * xx..n * xx].copy_from_slice(&sc.h_x[(n - 1) * xx..n * xx]);
    for k in (0..n).rev() {
        let (a, b) = (&st.a[k * xx..(k + 1) * xx], &st.b[k * xu..(k + 1) * xu]);
        mat_mul(&f.value[k * xx..(k + 1) * xx], b, nx, nx, nu, &mut sc.pb);
        sc.huu.copy_from_slice(&sc.h_u[k * uu..(k + 1) * uu]);
        mat_t_mul_add(b, &sc.pb, nx, nu, nu, &mut sc.huu);
        invert_spd(&mut sc.huu, nu, &mut f.inv_huu[k * uu..(k + 1) * uu]);
        if k == 0 {
            break;
        }
        mat_mul(&f.value[k * xx..(k + 1) * xx], a, nx, nx, nx, &mut sc.pa);
        // K = −H_uu⁻¹ BᵀPA, and the cost-to-go of x_k: H_x + AᵀPA + (BᵀPA)ᵀK.
        sc.hux.iter_mut().for_each(|g| *g = 0.0);
        mat_t_mul_add(b, &sc.pa, nx, nu, nx, &mut sc.hux);
        let gain = &mut f.gain[k * xu..(k + 1) * xu];
        mat_mul(&f.inv_huu[k * uu..(k + 1) * uu], &sc.hux, nu, nu, nx, gain);
        gain.iter_mut().for_each(|g| *g = -*g);
        let prev = &mut f.value[(k - 1) * xx..k * xx];
        prev.copy_from_slice(&sc.h_x[(k - 1) * xx..k * xx]);
        mat_t_mul_add(a, &sc.pa, nx, nx, nx, prev);
        mat_t_mul_add(&sc.hux, gain, nu, nx, nx, prev);
        symmetrize(prev, nx);
    }
}

/// min ½yᵀK y + fᵀy subject to y_{x,k+1} = A_k y_{x,k} + B_k y_{u,k} + e_k with y_{x,0} = 0,
/// K the block-diagonal Hessian factorised in `fac`, for R right-hand sides (f, e) at once: each
/// recursion is one long dependency chain, and R of them interleave at the cost of one. y's slack
/// entry is left at 0. Index loops, not slice copies: the vectors are a few entries long.
// The recursion's data (dims, stages, factor), its R right-hand sides and outputs, and scratch:
// grouping them into structs would only rename the borrows at every call site.
#[allow(clippy::too_many_arguments)]
fn lq_solve<S: StageDims, const R: usize>(
    sd: S,
    d: &Dims,
    st: &Stages,
    fac: &Factor,
    f: [&[f64]; R],
    e: [&[f64]; R],
    sc: &mut StageScratch,
    mut y: [&mut [f64]; R],
) {
    let (n, nx, nu, xf) = (d.n, sd.nx(), sd.nu(), d.x_start());
    let (xx, xu, uu) = (nx * nx, nx * nu, nu * nu);
    let (w, g_u, lin) = (&mut sc.w, &mut sc.g_u, &mut sc.lin);
    for r in 0..R {
        for i in 0..nx {
            lin[r * nx + i] = f[r][xf + (n - 1) * nx + i];
        }
    }
    for k in (0..n).rev() {
        let (p, a, b) = (&fac.value[k * xx..], &st.a[k * xx..], &st.b[k * xu..]);
        let (inv, gain) = (&fac.inv_huu[k * uu..], &fac.gain[k * xu..]);
        for r in 0..R {
            for i in 0..nx {
                let mut v = lin[r * nx + i];
                for j in 0..nx {
                    v += p[i * nx + j] * e[r][k * nx + j];
                }
                w[r * nx + i] = v;
            }
            for c in 0..nu {
                let mut v = f[r][k * nu + c];
                for i in 0..nx {
                    v += b[i * nu + c] * w[r * nx + i];
                }
                g_u[r * nu + c] = v;
            }
            for c in 0..nu {
                let mut v = 0.0;
                for t in 0..nu {
                    v -= inv[c * nu + t] * g_u[r * nu + t];
                }
                sc.feedforward[(r * n + k) * nu + c] = v;
            }
            if k > 0 {
                for c in 0..nx {
                    let mut v = f[r][xf + (k - 1) * nx + c];
                    for i in 0..nx {
                        v += a[i * nx + c] * w[r * nx + i];
                    }
                    for i in 0..nu {
                        v += gain[i * nx + c] * g_u[r * nu + i];
                    }
                    lin[r * nx + c] = v;
                }
            }
        }
    }
    for (r, y) in y.iter_mut().enumerate() {
        if let Some(s) = d.slack {
            y[s] = 0.0;
        }
        for k in 0..n {
            let (a, b, gain) = (&st.a[k * xx..], &st.b[k * xu..], &fac.gain[k * xu..]);
            for c in 0..nu {
                let mut v = sc.feedforward[(r * n + k) * nu + c];
                if k > 0 {
                    for j in 0..nx {
                        v += gain[c * nx + j] * y[xf + (k - 1) * nx + j];
                    }
                }
                y[k * nu + c] = v;
            }
            for i in 0..nx {
                let mut v = e[r][k * nx + i];
                if k > 0 {
                    for j in 0..nx {
                        v += a[i * nx + j] * y[xf + (k - 1) * nx + j];
                    }
                }
                for c in 0..nu {
                    v += b[i * nu + c] * y[k * nu + c];
                }
                y[xf + k * nx + i] = v;
            }
        }
    }
}

impl Factor {
    fn new(d: &Dims) -> Self {
        Self {
            value: vec![0.0; d.n * d.nx * d.nx],
            inv_huu: vec![0.0; d.n * d.nu * d.nu],
            gain: vec![0.0; d.n * d.nu * d.nx],
        }
    }
}

impl StageScratch {
    fn new(d: &Dims) -> Self {
        let (n, nx, nu) = (d.n, d.nx, d.nu);
        Self {
            h_u: vec![0.0; n * nu * nu],
            h_x: vec![0.0; n * nx * nx],
            feedforward: vec![0.0; 2 * n * nu],
            pb: vec![0.0; nx * nu],
            pa: vec![0.0; nx * nx],
            hux: vec![0.0; nu * nx],
            huu: vec![0.0; nu * nu],
            w: vec![0.0; 2 * nx],
            g_u: vec![0.0; 2 * nu.max(1)],
            lin: vec![0.0; 2 * nx],
            nu_k: vec![0.0; nx],
            nu_prev: vec![0.0; nx],
        }
    }
}

impl Iterate {
    fn new(d: &Dims, m: usize) -> Self {
        let (nz, ne) = (d.nz, d.n * d.nx);
        let z = || vec![0.0; nz];
        let r = || vec![0.0; m];
        let e = || vec![0.0; ne];
        Self {
            z: z(),
            hz: z(),
            grad: z(),
            diag: z(),
            border: z(),
            y1: z(),
            g: z(),
            dz: z(),
            lambda: r(),
            s: r(),
            r_p: r(),
            sigma: r(),
            inv_s: r(),
            inv_lambda: r(),
            r_c: r(),
            d_lambda: r(),
            d_s: r(),
            d_lambda_aff: r(),
            d_s_aff: r(),
            r_e: e(),
            minus_e: e(),
            zero_e: e(),
            c_y1: 0.0,
        }
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter()
        .fold(0.0, |a, x| if x.abs() > a { x.abs() } else { a })
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

#[inline]
fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    y.iter_mut().zip(x).for_each(|(y, x)| *y += alpha * x);
}

/// out += α M x, M row-major rows×cols (only its first rows·cols entries are read).
#[inline]
fn mat_vec_add(alpha: f64, m: &[f64], rows: usize, cols: usize, x: &[f64], out: &mut [f64]) {
    for (i, o) in out.iter_mut().enumerate().take(rows) {
        *o += alpha
            * m[i * cols..(i + 1) * cols]
                .iter()
                .zip(x)
                .map(|(m, x)| m * x)
                .sum::<f64>();
    }
}

/// out += α Mᵀ x, M row-major rows×cols.
#[inline]
fn mat_t_vec_add(alpha: f64, m: &[f64], rows: usize, cols: usize, x: &[f64], out: &mut [f64]) {
    for (i, xi) in x.iter().enumerate().take(rows) {
        for (o, m) in out[..cols].iter_mut().zip(&m[i * cols..(i + 1) * cols]) {
            *o += alpha * m * xi;
        }
    }
}

/// out = L R, L rows×inner, R inner×cols, all row-major.
#[inline]
fn mat_mul(l: &[f64], r: &[f64], rows: usize, inner: usize, cols: usize, out: &mut [f64]) {
    for i in 0..rows {
        for j in 0..cols {
            out[i * cols + j] = (0..inner).map(|t| l[i * inner + t] * r[t * cols + j]).sum();
        }
    }
}

/// out += Lᵀ R, L inner×rows, R inner×cols, all row-major.
#[inline]
fn mat_t_mul_add(l: &[f64], r: &[f64], inner: usize, rows: usize, cols: usize, out: &mut [f64]) {
    for t in 0..inner {
        for i in 0..rows {
            let lt = l[t * rows + i];
            for j in 0..cols {
                out[i * cols + j] += lt * r[t * cols + j];
            }
        }
    }
}

fn symmetrize(m: &mut [f64], n: usize) {
    for i in 0..n {
        for j in i + 1..n {
            let v = 0.5 * (m[i * n + j] + m[j * n + i]);
            m[i * n + j] = v;
            m[j * n + i] = v;
        }
    }
}

/// `inverse` = M⁻¹ for a symmetric positive definite n×n `m` (overwritten by its Cholesky factor
/// L, row-major). The barrier terms keep every stage Hessian positive definite; a non-positive
/// pivot can only come from rounding and is clamped so the step stays finite.
#[inline]
fn invert_spd(m: &mut [f64], n: usize, inverse: &mut [f64]) {
    if n == 1 {
        inverse[0] = 1.0 / m[0].max(f64::MIN_POSITIVE);
        return;
    }
    for j in 0..n {
        let d = m[j * n + j] - (0..j).map(|t| m[j * n + t] * m[j * n + t]).sum::<f64>();
        let ljj = d.max(f64::MIN_POSITIVE).sqrt();
        m[j * n + j] = ljj;
        for i in j + 1..n {
            let v = m[i * n + j] - (0..j).map(|t| m[i * n + t] * m[j * n + t]).sum::<f64>();
            m[i * n + j] = v / ljj;
        }
    }
    // Column c of M⁻¹ solves L Lᵀ x = e_c.
    for c in 0..n {
        let x = &mut inverse[c * n..(c + 1) * n];
        for i in 0..n {
            let rhs = if i == c { 1.0 } else { 0.0 };
            x[i] = (rhs - (0..i).map(|t| m[i * n + t] * x[t]).sum::<f64>()) / m[i * n + i];
        }
        for i in (0..n).rev() {
            x[i] = (x[i] - (i + 1..n).map(|t| m[t * n + i] * x[t]).sum::<f64>()) / m[i * n + i];
        }
    }
    // The columns were stored as rows: M⁻¹ is symmetric, so that is M⁻¹ itself.
}

#[cfg(test)]
mod tests {
    use super::super::{
        Backend, Form, MpcParams, MpcSpec, ParametricQp, QpSolver, QpStatus, SolverOptions,
        Terminal,
    };
    use nalgebra::{DMatrix, DVector};

    use crate::qp::active_set::tests::Lcg;

    fn scaled(rng: &mut Lcg, n: usize, scale: f64) -> Vec<f64> {
        rng.vector(n).into_iter().map(|v| scale * v).collect()
    }

    fn random_spec(rng: &mut Lcg, nx: usize, nu: usize, horizon: usize) -> MpcSpec {
        let a = DMatrix::from_fn(nx, nx, |i, j| if i == j { 0.9 } else { 0.2 * rng.next() });
        let b = DMatrix::from_fn(nx, nu, |_, _| rng.next());
        let m = DMatrix::from_fn(nx, nx, |_, _| rng.next());
        MpcSpec {
            a,
            b,
            q: &m * m.transpose() + DMatrix::identity(nx, nx) * 0.1,
            r: DMatrix::identity(nu, nu) * 0.05,
            p: DMatrix::identity(nx, nx) * 3.0,
            horizon,
            control_horizon: horizon,
            x_min: DVector::from_fn(nx, |i, _| if i == 0 { -0.6 } else { f64::NEG_INFINITY }),
            x_max: DVector::from_fn(nx, |i, _| if i + 1 == nx { 0.5 } else { f64::INFINITY }),
            u_min: DVector::from_element(nu, -0.4),
            u_max: DVector::from_element(nu, 0.7),
            terminal: Terminal::Free,
            tracking: None,
            soft_linear: 50.0,
            soft_quadratic: 1.0,
            stage: None,
        }
    }

    fn solver(spec: &MpcSpec, form: Form, backend: Backend) -> QpSolver {
        let qp = ParametricQp::build(spec, form).unwrap();
        let options = SolverOptions {
            backend,
            ..Default::default()
        };
        QpSolver::new(qp, &options).unwrap()
    }

    #[test]
    fn matches_the_exact_active_set_optimum_on_random_mpc_problems() {
        let mut rng = Lcg(7);
        let (mut slack_active, mut unconstrained) = (0, 0);
        for (nx, nu, horizon) in [(2, 1, 6), (3, 2, 12), (4, 2, 20), (2, 1, 30)] {
            let spec = random_spec(&mut rng, nx, nu, horizon);
            let mut ipm = solver(&spec, Form::Sparse, Backend::Riccati);
            assert_eq!(ipm.backend_name(), "riccati");
            let mut exact = solver(&spec, Form::Condensed, Backend::ActiveSet);
            for _ in 0..6 {
                let p = MpcParams {
                    x0: {
                        let scale = if rng.next() > 0.0 { 1.5 } else { 0.05 };
                        scaled(&mut rng, nx, scale)
                    },
                    x_ref: scaled(&mut rng, nx, 0.2),
                    c: scaled(&mut rng, horizon * nx, 0.05),
                    u_lin: scaled(&mut rng, horizon * nu, 0.3),
                    ..Default::default()
                };
                let (a, b) = (ipm.solve(&p).unwrap(), exact.solve(&p).unwrap());
                assert_eq!(a.status, QpStatus::Solved);
                assert_eq!(b.status, QpStatus::Solved);
                let scale = b.objective.abs().max(1.0);
                assert!(
                    (a.objective - b.objective).abs() < 1e-7 * scale,
                    "{} vs {}",
                    a.objective,
                    b.objective
                );
                assert!(
                    (a.slack - b.slack).abs() < 1e-6,
                    "slack {} vs {}",
                    a.slack,
                    b.slack
                );
                slack_active += usize::from(b.slack > 1e-6);
                unconstrained += usize::from(a.iterations == 0);
                let du = super::super::max_abs_diff(&a.inputs, &b.inputs);
                let dx = super::super::max_abs_diff(&a.states, &b.states);
                assert!(du < 1e-5 && dx < 1e-5, "du {du} dx {dx}");
            }
        }
        // The cases must exercise the soft-constraint border, not only the input bounds.
        assert!(
            slack_active >= 3,
            "only {slack_active} cases with an active slack"
        );
        // ... and both the one-solve unconstrained path and the interior-point iterations.
        assert!(
            (1..24).contains(&unconstrained),
            "{unconstrained} of 24 unconstrained"
        );
    }

    #[test]
    fn polishes_a_weakly_active_bound_to_the_exact_plan() {
        // An upper input bound 1e-6 below the unconstrained plan's largest input: active with a
        // multiplier near 0, where an interior point alone stops far inside it (at the bound
        // itself the unconstrained shortcut would answer).
        let mut rng = Lcg(5);
        let mut spec = random_spec(&mut rng, 3, 1, 12);
        spec.x_min.fill(f64::NEG_INFINITY);
        spec.x_max.fill(f64::INFINITY);
        spec.u_min.fill(-10.0);
        spec.u_max.fill(10.0);
        let p = MpcParams {
            x0: vec![1.2, -0.7, 0.4],
            ..Default::default()
        };
        let free = solver(&spec, Form::Condensed, Backend::ActiveSet)
            .solve(&p)
            .unwrap();
        spec.u_max
            .fill(free.inputs.iter().fold(f64::NEG_INFINITY, |a, u| a.max(*u)) - 1e-6);
        spec.u_min
            .fill(free.inputs.iter().fold(f64::INFINITY, |a, u| a.min(*u)) - 1.0);
        let exact = solver(&spec, Form::Condensed, Backend::ActiveSet)
            .solve(&p)
            .unwrap();
        let qp = ParametricQp::build(&spec, Form::Sparse).unwrap();
        let mut ipm = super::RiccatiIpm::new(&qp, 100, 1e-8).unwrap();
        let mut packed = vec![0.0; qp.params.len];
        p.pack_into(&qp.params, &mut packed).unwrap();
        qp.fill_free_response(&mut packed);
        let (mut q, mut b) = (vec![0.0; qp.q0.len()], vec![0.0; qp.b0.len()]);
        qp.fill_data(&packed, &mut q, &mut b);
        let sol = ipm.solve(&q, &b);
        assert!(sol.converged && sol.polished);
        let du = super::super::max_abs_diff(&qp.expand_inputs(&sol.z), &exact.inputs);
        assert!(du < 1e-9, "du {du}");
    }

    #[test]
    fn iterations_stay_few_at_a_long_horizon() {
        let mut rng = Lcg(11);
        let spec = random_spec(&mut rng, 2, 1, 200);
        let mut ipm = solver(&spec, Form::Sparse, Backend::Riccati);
        let sol = ipm
            .solve(&MpcParams {
                x0: vec![1.5, -1.0],
                ..Default::default()
            })
            .unwrap();
        assert_eq!(sol.status, QpStatus::Solved);
        assert!(sol.iterations < 40, "{} iterations", sol.iterations);
    }

    #[test]
    fn refuses_problems_without_its_structure_and_auto_falls_back() {
        let mut rng = Lcg(3);
        let mut spec = random_spec(&mut rng, 2, 1, 70);
        let condensed = ParametricQp::build(&spec, Form::Condensed).unwrap();
        let options = |backend| SolverOptions {
            backend,
            ..Default::default()
        };
        let err = QpSolver::new(condensed, &options(Backend::Riccati))
            .err()
            .unwrap();
        assert!(err.to_string().contains("sparse MPC form"), "{err}");
        spec.terminal = Terminal::Equality;
        let sparse = ParametricQp::build(&spec, Form::Sparse).unwrap();
        let err = QpSolver::new(sparse.clone(), &options(Backend::Riccati))
            .err()
            .unwrap();
        assert!(err.to_string().contains("terminal equality"), "{err}");
        let auto = QpSolver::new(sparse, &options(Backend::Auto)).unwrap();
        assert_eq!(auto.backend_name(), "clarabel");
    }
}
