//! Dense dual active-set QP solver (Goldfarb & Idnani, "A numerically stable dual method for
//! solving strictly convex quadratic programs", Math. Programming 27, 1983) for the small,
//! strictly convex QPs of MPC:
//!
//! ```text
//! minimise ½ xᵀHx + gᵀx   subject to   A_eq x = b_eq,   A_in x ≤ b_in
//! ```
//!
//! The dual method starts from a dual feasible point (the unconstrained minimiser, or the
//! minimiser on a warm working set whose multipliers are non-negative) and adds violated
//! constraints one at a time while keeping the multipliers non-negative. So no phase-one problem
//! is needed, infeasibility shows up as a dual step without bound, and H is factorised once for
//! the life of the solver. The active set lives in J = L⁻ᵀQ and an upper-triangular R with
//! JᵀN = [R; 0] (H = LLᵀ, N the active normals); Givens rotations update both on every add or
//! drop (no refactorisation), so an iteration costs O(n²) plus the pricing of the rows.
//!
//! Rows are stored by their envelope (first to last nonzero), after the variables are ordered
//! by how many general rows touch them: the condensed MPC rows (stage k touches the slack and
//! u_0..u_{k−1}) then become prefixes. A row with one nonzero is a simple bound (the input box,
//! the slack's sign): pricing it costs O(1) and its direction Jᵀnₚ is one row of J, O(n), the
//! economy DAQP (Arnström, Bemporad & Axehill, "A dual active-set solver for embedded quadratic
//! programming using recursive LDLᵀ updates", IEEE TAC 67(8), 2022) draws from handling bounds
//! apart from general rows.
//!
//! Internally every row reads nᵢᵀx ≥ βᵢ with nᵢ = −aᵢ, βᵢ = −bᵢ, the orientation of the paper, so
//! Hx + g = Σ uᵢnᵢ with u ≥ 0 on the inequalities.

use crate::error::{ensure_finite, HdmpcError, Result};
use nalgebra::{Cholesky, DMatrix};
use std::cmp::Reverse;

/// Violation allowed on a row, relative to ‖aᵢ‖·max(1, ‖x‖∞) + |bᵢ|: far above the rounding in
/// aᵢᵀx − bᵢ for n ≤ ~100, so a row just added never looks violated again, yet far below any
/// violation that matters to a controller.
const FEAS_TOL: f64 = 1e-10;
/// A normal whose component outside the span of the active normals (in the H⁻¹ metric) is below
/// this fraction of its length is treated as dependent: adding it would put a near-zero pivot on
/// the diagonal of R and blow up the multipliers.
const DEP_TOL: f64 = 1e-10;
/// Relative asymmetry tolerated in H; Cholesky reads one triangle only, so a larger asymmetry
/// would silently solve a different problem.
const SYM_TOL: f64 = 1e-10;

/// Each row's nonzero envelope, stored contiguously: pricing streams through memory and skips
/// the zeros outside the envelope.
struct Envelope {
    first: Vec<usize>,
    start: Vec<usize>,
    values: Vec<f64>,
}

impl Envelope {
    /// The first column of row i's envelope and its values.
    #[inline]
    fn row(&self, i: usize) -> (usize, &[f64]) {
        (
            self.first[i],
            &self.values[self.start[i]..self.start[i + 1]],
        )
    }
}

/// Goldfarb–Idnani solver for one fixed (H, A_eq, A_in); g, b_eq and b_in change per solve.
pub struct ActiveSetQp {
    n: usize,
    m_eq: usize,
    m_in: usize,
    max_iter: u32,
    /// Internal variable k is the caller's variable perm[k].
    perm: Vec<usize>,
    /// L⁻ᵀ for H = LLᵀ (internal order): the J of the empty active set.
    l_inv_t: DMatrix<f64>,
    /// Normals nᵢ in internal order, equalities first.
    normals: Envelope,
    row_norm: Vec<f64>,
    /// βᵢ and g of the current solve, g in internal order.
    beta: Vec<f64>,
    g: Vec<f64>,
    j: DMatrix<f64>,
    /// Only the leading q×q upper triangle is meaningful, q = active.len().
    r: DMatrix<f64>,
    x: Vec<f64>,
    /// Jᵀnₚ for the constraint being added; its tail d₂ holds the coordinates of nₚ in the null
    /// space basis J₂ of the active set.
    d: Vec<f64>,
    /// Primal step direction J₂d₂.
    z: Vec<f64>,
    /// R⁻¹d₁: the active multipliers fall by t·step_u for a dual step of length t.
    step_u: Vec<f64>,
    /// Multipliers of the active constraints, in the order of `active`.
    u: Vec<f64>,
    active: Vec<usize>,
    is_active: Vec<bool>,
    /// Scratch: the rows of the warm set being entered.
    in_warm: Vec<bool>,
    /// Active equalities (the leading entries of `active`).
    n_eq_active: usize,
    /// The factors hold the converged active set of the last solve, with every equality in.
    factors_reusable: bool,
    /// The inequalities by how pricing evaluates them: simple bounds (row, variable, nᵢ's one
    /// entry) in O(1), the rest by their envelopes unless `stages` prices them.
    bounds: Vec<(usize, usize, f64)>,
    general: Vec<usize>,
    /// 1/‖nᵢ‖ (∞ for a zero row), and FEAS_TOL·‖nᵢ‖ and FEAS_TOL·|βᵢ| of `tolerance`, so that
    /// pricing a row is a few loads and no division.
    inv_norm: Vec<f64>,
    tol_norm: Vec<f64>,
    tol_beta: Vec<f64>,
    /// Pricing skips general rows that cannot be violated: row i's slack is at least
    /// floor_at[i] − ‖nᵢ‖·drift (Cauchy–Schwarz), drift = Σ t‖z‖ over the steps since x was
    /// last computed from scratch, and floor_at[i] is refreshed whenever row i is priced.
    floor_at: Vec<f64>,
    drift: f64,
    floors_valid: bool,
    /// ‖z‖ of the last direction.
    z_norm: f64,
    /// Rows priced through the model recursion instead of their envelopes (`price_by_stages`).
    stages: Option<StagePricing>,
}

/// Rows of a condensed MPC that bound one predicted state: aᵢᵀx = σᵢ·(x_{k+1})ⱼ + cᵢ·s with
/// x_{k+1} = A x_k + B u_k, x_0 = 0 (the free response sits in bᵢ). A row at stage k has
/// O(k) nonzeros, so pricing them row by row costs O(N²) per pass, where one run of the
/// recursion costs O(N·n_x·(n_x + n_u)) for all of them.
#[derive(Clone, Debug)]
pub struct StageRows {
    /// A (n_x × n_x) and B (n_x × n_u) of the recursion.
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    /// The caller's variable of input j at stage k, at k·n_u + j (k = 0..N−1; blocked stages
    /// name the move they repeat).
    pub inputs: Vec<usize>,
    /// The slack variable, if the rows have one.
    pub slack: Option<usize>,
    /// (row of A_in, k·n_x + j for (x_{k+1})ⱼ, σ).
    pub rows: Vec<(usize, usize, f64)>,
}

struct StagePricing {
    nx: usize,
    nu: usize,
    /// Row-major A and B.
    a: Vec<f64>,
    b: Vec<f64>,
    /// Internal variable of each input, as `StageRows::inputs`.
    inputs: Vec<usize>,
    slack: Option<usize>,
    /// (constraint row, state, σ, slack coefficient), the last two negated as the normals are.
    rows: Vec<(usize, usize, f64, f64)>,
    /// Scratch: the input part of x_1..x_N.
    states: Vec<f64>,
}

impl StagePricing {
    /// The input part of x_1..x_K into `states` (K·n_x).
    fn run(&mut self, x: &[f64], stages: usize) {
        let (nx, nu) = (self.nx, self.nu);
        for k in 0..stages {
            let (done, next) = self.states.split_at_mut(k * nx);
            let u = &self.inputs[k * nu..(k + 1) * nu];
            for (i, out) in next[..nx].iter_mut().enumerate() {
                let bu: f64 = self.b[i * nu..(i + 1) * nu]
                    .iter()
                    .zip(u)
                    .map(|(bij, &col)| bij * x[col])
                    .sum();
                // n_x is a handful: a plain sum beats `dot`'s set-up.
                *out = if k == 0 {
                    bu
                } else {
                    let before = &done[(k - 1) * nx..];
                    bu + self.a[i * nx..(i + 1) * nx]
                        .iter()
                        .zip(before)
                        .map(|(a, y)| a * y)
                        .sum::<f64>()
                };
            }
        }
    }
}

/// Result of one solve.
#[derive(Clone, Debug, PartialEq)]
pub struct ActiveSetSolution {
    pub x: Vec<f64>,
    /// Constraint additions (equalities included) plus drops, of both attempts when the warm one
    /// was abandoned.
    pub iterations: u32,
    /// False if infeasible or the iteration cap was hit.
    pub converged: bool,
    pub infeasible: bool,
    /// A warm start was given and failed (infeasible or the cap hit): the result is that of a
    /// cold start from the unconstrained minimiser.
    pub cold_restart: bool,
    /// Indices into the rows of A_in active at the solution, ascending.
    pub active: Vec<usize>,
    /// Multiplier of every row of A_in (0 where inactive): Hx + g + A_eqᵀν + A_inᵀλ = 0.
    pub multipliers: Vec<f64>,
}

#[derive(PartialEq)]
enum Outcome {
    Optimal,
    Infeasible,
    IterationLimit,
}

impl ActiveSetQp {
    /// Fails (HdmpcError::invalid("hessian", "a symmetric positive definite matrix")) if H is not
    /// SPD; dimension errors via HdmpcError::dimension(arg, expected, got). A constraint block
    /// without rows may have any number of columns, so callers can pass a 0×0 matrix for "none".
    pub fn new(
        h: DMatrix<f64>,
        a_eq: DMatrix<f64>,
        a_in: DMatrix<f64>,
        max_iter: u32,
    ) -> Result<Self> {
        let n = h.nrows();
        if n == 0 || h.ncols() != n {
            return Err(HdmpcError::dimension(
                "hessian",
                "(n, n) with n ≥ 1",
                format!("({}, {})", h.nrows(), h.ncols()),
            ));
        }
        for (arg, a) in [("a_eq", &a_eq), ("a_in", &a_in)] {
            if a.nrows() > 0 && a.ncols() != n {
                return Err(HdmpcError::dimension(
                    arg,
                    format!("(m, {n})"),
                    format!("({}, {})", a.nrows(), a.ncols()),
                ));
            }
        }
        ensure_finite("hessian", h.iter())?;
        ensure_finite("a_eq", a_eq.iter())?;
        ensure_finite("a_in", a_in.iter())?;

        let not_spd = || HdmpcError::invalid("hessian", "a symmetric positive definite matrix");
        let scale = h.amax();
        if (0..n).any(|i| (0..i).any(|k| (h[(i, k)] - h[(k, i)]).abs() > SYM_TOL * scale)) {
            return Err(not_spd());
        }
        let rows: Vec<Vec<f64>> = a_eq
            .row_iter()
            .chain(a_in.row_iter())
            .map(|row| row.iter().copied().collect())
            .collect();
        let perm = prefix_order(&rows, n);
        let h = DMatrix::from_fn(n, n, |i, k| h[(perm[i], perm[k])]);
        let max_diag = h.diagonal().max();
        let l = Cholesky::new(h).ok_or_else(not_spd)?.unpack();
        // Cholesky succeeds on matrices that are singular to working precision; a pivot that small
        // would make L⁻¹ and every step meaningless.
        let min_pivot = l.diagonal().min();
        if min_pivot * min_pivot <= n as f64 * f64::EPSILON * max_diag {
            return Err(not_spd());
        }
        let l_inv_t = l
            .solve_lower_triangular(&DMatrix::identity(n, n))
            .ok_or_else(not_spd)?
            .transpose();

        let m = rows.len();
        let mut normals = Envelope {
            first: Vec::with_capacity(m),
            start: vec![0],
            values: Vec::new(),
        };
        let mut row_norm = Vec::with_capacity(m);
        for row in &rows {
            let internal: Vec<f64> = perm.iter().map(|&k| -row[k]).collect();
            let first = internal.iter().position(|v| *v != 0.0).unwrap_or(0);
            let end = internal
                .iter()
                .rposition(|v| *v != 0.0)
                .map_or(first, |e| e + 1);
            normals.first.push(first);
            normals.values.extend_from_slice(&internal[first..end]);
            normals.start.push(normals.values.len());
            row_norm.push(internal.iter().map(|v| v * v).sum::<f64>().sqrt());
        }
        let m_eq = a_eq.nrows();
        let (mut bounds, mut general) = (Vec::new(), Vec::new());
        for i in m_eq..m {
            match normals.row(i) {
                (first, [v]) => bounds.push((i, first, *v)),
                _ => general.push(i),
            }
        }
        let inv_norm = row_norm.iter().map(|v| 1.0 / v).collect();
        let tol_norm = row_norm.iter().map(|v| FEAS_TOL * v).collect();
        Ok(Self {
            n,
            m_eq,
            m_in: a_in.nrows(),
            max_iter,
            perm,
            l_inv_t,
            normals,
            row_norm,
            beta: vec![0.0; m],
            g: vec![0.0; n],
            j: DMatrix::zeros(n, n),
            r: DMatrix::zeros(n, n),
            x: vec![0.0; n],
            d: vec![0.0; n],
            z: vec![0.0; n],
            step_u: vec![0.0; n],
            u: Vec::with_capacity(n),
            active: Vec::with_capacity(n),
            is_active: vec![false; m],
            in_warm: vec![false; m],
            n_eq_active: 0,
            factors_reusable: false,
            floor_at: vec![0.0; m],
            drift: 0.0,
            floors_valid: false,
            z_norm: 0.0,
            stages: None,
            bounds,
            general,
            inv_norm,
            tol_norm,
            tol_beta: vec![0.0; m],
        })
    }

    /// Prices `rows.rows` by the model recursion from now on. Each row is checked against its
    /// stored coefficients first, and one that the recursion does not reproduce (to 1e-12 of
    /// its largest coefficient) stays priced by its envelope: the description can only change
    /// the cost of pricing, never the problem.
    pub fn price_by_stages(&mut self, rows: &StageRows) -> Result<()> {
        let n = self.n;
        let (nx, nu) = (rows.a.nrows(), rows.b.ncols());
        if rows.a.ncols() != nx || rows.b.nrows() != nx || nx == 0 || nu == 0 {
            return Err(HdmpcError::dimension(
                "stage rows",
                "A (n_x, n_x) and B (n_x, n_u)",
                format!("{:?} and {:?}", rows.a.shape(), rows.b.shape()),
            ));
        }
        let stages = rows.inputs.len() / nu;
        let mut internal = vec![0; n];
        for (k, &v) in self.perm.iter().enumerate() {
            internal[v] = k;
        }
        let out_of_range = rows.inputs.len() != stages * nu
            || rows.inputs.iter().chain(&rows.slack).any(|&v| v >= n)
            || rows
                .rows
                .iter()
                .any(|&(r, state, _)| r >= self.m_in || state >= stages * nx);
        if out_of_range {
            return Err(HdmpcError::invalid(
                "stage rows",
                "inputs, slack, rows and states within the problem",
            ));
        }
        let inputs: Vec<usize> = rows.inputs.iter().map(|&v| internal[v]).collect();
        let slack = rows.slack.map(|v| internal[v]);
        // The rows of x_1..x_N's input part in internal variables, by the recursion itself.
        let mut gamma = DMatrix::<f64>::zeros(stages * nx, n);
        for k in 0..stages {
            for i in 0..nx {
                for c in 0..n {
                    let mut v = 0.0;
                    if k > 0 {
                        for l in 0..nx {
                            v += rows.a[(i, l)] * gamma[((k - 1) * nx + l, c)];
                        }
                    }
                    gamma[(k * nx + i, c)] = v;
                }
                for j in 0..nu {
                    gamma[(k * nx + i, inputs[k * nu + j])] += rows.b[(i, j)];
                }
            }
        }
        let mut pricing = StagePricing {
            nx,
            nu,
            a: rows.a.transpose().as_slice().to_vec(),
            b: rows.b.transpose().as_slice().to_vec(),
            inputs,
            slack,
            rows: Vec::with_capacity(rows.rows.len()),
            states: vec![0.0; stages * nx],
        };
        let mut dense = vec![0.0; n];
        for &(r, state, sign) in &rows.rows {
            let i = self.m_eq + r;
            let (first, values) = self.normals.row(i);
            dense.fill(0.0);
            dense[first..first + values.len()].copy_from_slice(values);
            let coef = slack.map_or(0.0, |s| dense[s]);
            let scale = dense.iter().fold(0.0, |acc: f64, v| acc.max(v.abs()));
            let matches = (0..n).all(|c| {
                let expected =
                    -sign * gamma[(state, c)] + if Some(c) == slack { coef } else { 0.0 };
                (dense[c] - expected).abs() <= 1e-12 * scale
            });
            if matches {
                pricing.rows.push((i, state, -sign, coef));
            }
        }
        if let Some(st) = &self.stages {
            self.general.extend(st.rows.iter().map(|r| r.0));
        }
        self.general
            .retain(|i| !pricing.rows.iter().any(|r| r.0 == *i));
        self.general.sort_unstable();
        self.stages = Some(pricing);
        Ok(())
    }

    pub fn n_variables(&self) -> usize {
        self.n
    }

    /// Equality plus inequality rows.
    pub fn n_constraints(&self) -> usize {
        self.m_eq + self.m_in
    }

    /// Solves with new vectors, starting from the working set `warm` (rows of A_in, e.g. the
    /// previous solve's active set; empty for a cold start). Rows of `warm` that are dependent on
    /// the ones before or whose multipliers come out negative are left out, so any set is
    /// acceptable. If the warm attempt ends infeasible or at the iteration cap, the solve starts
    /// again cold (`cold_restart`): the verdict never rests on the warm set. Never panics on
    /// finite input; returns converged = false on failure (infeasible, or the iteration cap hit
    /// with x the last dual-feasible iterate).
    pub fn solve(
        &mut self,
        g: &[f64],
        b_eq: &[f64],
        b_in: &[f64],
        warm: &[usize],
    ) -> Result<ActiveSetSolution> {
        for (arg, v, len) in [
            ("g", g, self.n),
            ("b_eq", b_eq, self.m_eq),
            ("b_in", b_in, self.m_in),
        ] {
            if v.len() != len {
                return Err(HdmpcError::dimension(
                    arg,
                    format!("({len},)"),
                    format!("({},)", v.len()),
                ));
            }
            ensure_finite(arg, v.iter())?;
        }
        if let Some(&row) = warm.iter().find(|&&row| row >= self.m_in) {
            return Err(HdmpcError::invalid(
                "warm",
                format!("row indices below {} (got {row})", self.m_in),
            ));
        }
        for ((beta, tol), b) in self
            .beta
            .iter_mut()
            .zip(&mut self.tol_beta)
            .zip(b_eq.iter().chain(b_in))
        {
            *beta = -b;
            *tol = FEAS_TOL * b.abs();
        }
        for (gk, &k) in self.g.iter_mut().zip(&self.perm) {
            *gk = g[k];
        }

        let mut iterations = 0;
        let mut outcome = self.run(warm, &mut iterations);
        let cold_restart = !warm.is_empty() && outcome != Outcome::Optimal;
        if cold_restart {
            outcome = self.run(&[], &mut iterations);
        }
        let converged = outcome == Outcome::Optimal && self.x.iter().all(|v| v.is_finite());
        // Factors that produced a non-finite x are not worth editing.
        self.factors_reusable &= converged;
        let mut active: Vec<usize> = self
            .active
            .iter()
            .filter(|&&i| i >= self.m_eq)
            .map(|&i| i - self.m_eq)
            .collect();
        active.sort_unstable();
        let mut multipliers = vec![0.0; self.m_in];
        for (&row, &u) in self.active.iter().zip(&self.u) {
            if row >= self.m_eq {
                multipliers[row - self.m_eq] = u;
            }
        }
        let mut x = vec![0.0; self.n];
        for (&k, &v) in self.perm.iter().zip(&self.x) {
            x[k] = v;
        }
        Ok(ActiveSetSolution {
            x,
            iterations,
            converged,
            infeasible: outcome == Outcome::Infeasible,
            cold_restart,
            active,
            multipliers,
        })
    }

    /// One attempt; `iterations` counts on. A warm attempt after a converged solve keeps that
    /// solve's factors and edits them into the warm set's (rows dropped, then rows added);
    /// otherwise it starts from the empty active set.
    fn run(&mut self, warm: &[usize], iterations: &mut u32) -> Outcome {
        let keep_factors = !warm.is_empty() && self.factors_reusable;
        self.factors_reusable = false;
        if !keep_factors {
            if let Err(outcome) = self.start_cold(iterations) {
                return outcome;
            }
        }
        let n_eq_active = self.n_eq_active;
        if !warm.is_empty() {
            self.enter_warm_set(warm, n_eq_active, iterations);
        }
        let outcome = self.price_and_step(n_eq_active, iterations);
        // A dependent equality was skipped against its b_eq of this solve: the next one must
        // check it again, from cold.
        self.factors_reusable = outcome == Outcome::Optimal && n_eq_active == self.m_eq;
        outcome
    }

    /// The unconstrained minimiser, then the equalities with full steps of either sign; their
    /// multipliers are free, so they never block a dual step and are never dropped.
    fn start_cold(&mut self, iterations: &mut u32) -> std::result::Result<(), Outcome> {
        self.j.copy_from(&self.l_inv_t);
        self.u.clear();
        self.active.clear();
        self.is_active.fill(false);
        self.minimise_on_active_set();
        for e in 0..self.m_eq {
            let x_scale = self.x_scale();
            let slack = self.slack(e);
            match self.directions(e) {
                // A dependent equality is either implied by the earlier ones or contradicts them.
                None if slack.abs() <= self.tolerance(e, x_scale) => continue,
                None => return Err(Outcome::Infeasible),
                Some(d2sq) => {
                    if *iterations >= self.max_iter {
                        return Err(Outcome::IterationLimit);
                    }
                    let t = -slack / d2sq;
                    self.dual_step(t, self.active.len());
                    self.step_x(t);
                    self.add(e, t);
                    *iterations += 1;
                }
            }
        }
        self.n_eq_active = self.active.len();
        Ok(())
    }

    /// Goldfarb and Idnani's iteration from a dual feasible (x, active set): add the most
    /// violated row, dropping the rows whose multipliers reach zero on the way.
    fn price_and_step(&mut self, n_eq_active: usize, iterations: &mut u32) -> Outcome {
        loop {
            let Some(p) = self.most_violated() else {
                return Outcome::Optimal;
            };
            let mut u_p = 0.0;
            loop {
                if *iterations >= self.max_iter {
                    return Outcome::IterationLimit;
                }
                let full = self
                    .directions(p)
                    .map(|d2sq| (-self.slack(p) / d2sq).max(0.0));
                let q = self.active.len();
                let blocking = (n_eq_active..q)
                    .filter(|&pos| self.step_u[pos] > 0.0)
                    .map(|pos| (self.u[pos] / self.step_u[pos], pos))
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                let (t, drop) = match (full, blocking) {
                    // nₚ is a non-negative combination of the active normals (Farkas): no x
                    // satisfies them and nₚᵀx ≥ βₚ together.
                    (None, None) => return Outcome::Infeasible,
                    (None, Some((t1, pos))) => (t1, Some(pos)),
                    (Some(t2), Some((t1, pos))) if t1 < t2 => (t1, Some(pos)),
                    (Some(t2), _) => (t2, None),
                };
                self.dual_step(t, n_eq_active);
                u_p += t;
                if full.is_some() {
                    self.step_x(t);
                }
                *iterations += 1;
                match drop {
                    Some(pos) => self.remove(pos),
                    None => {
                        self.add(p, u_p);
                        break;
                    }
                }
            }
        }
    }

    /// Edits the factors into those of the warm rows by the same rotations as an add or a drop,
    /// without dual steps, then drops the rows with negative multipliers (all at once, until
    /// none is left) so that the minimiser on the remaining working set is dual feasible: the
    /// starting point Goldfarb and Idnani's method needs, reached without one dual step per row.
    fn enter_warm_set(&mut self, warm: &[usize], n_eq_active: usize, iterations: &mut u32) {
        self.in_warm.fill(false);
        for &row in warm {
            self.in_warm[self.m_eq + row] = true;
        }
        // Drops first: they shrink the factors that the adds then rotate.
        for pos in (n_eq_active..self.active.len()).rev() {
            if !self.in_warm[self.active[pos]] {
                self.remove(pos);
                *iterations += 1;
            }
        }
        for &row in warm {
            let p = self.m_eq + row;
            if !self.is_active[p] && self.directions(p).is_some() {
                self.add(p, 0.0);
                *iterations += 1;
            }
        }
        loop {
            self.minimise_on_active_set();
            let before = self.active.len();
            for pos in (n_eq_active..before).rev() {
                if self.u[pos] < 0.0 {
                    self.remove(pos);
                    *iterations += 1;
                }
            }
            if self.active.len() == before {
                break;
            }
        }
    }

    /// x and u of the active set held as equalities, from the factors: with w = R⁻ᵀβ_A,
    /// x = J₁w − J₂J₂ᵀg and Ru = w + J₁ᵀg (from JᵀN_A = [R; 0] and H⁻¹ = JJᵀ).
    fn minimise_on_active_set(&mut self) {
        self.floors_valid = false;
        self.drift = 0.0;
        let (n, q) = (self.n, self.active.len());
        let js = self.j.as_slice();
        let rs = self.r.as_slice();
        // d = Jᵀg, step_u = w: both are scratch here.
        for (dk, col) in self.d.iter_mut().zip(js.chunks_exact(n)) {
            *dk = dot(col, &self.g);
        }
        for c in 0..q {
            let col = &rs[c * n..c * n + c + 1];
            let w = self.beta[self.active[c]] - dot(&col[..c], &self.step_u[..c]);
            self.step_u[c] = w / col[c];
        }
        self.x.fill(0.0);
        for (k, col) in js.chunks_exact(n).enumerate() {
            let coef = if k < q { self.step_u[k] } else { -self.d[k] };
            axpy(coef, col, &mut self.x);
        }
        self.u.clear();
        self.u
            .extend(self.step_u[..q].iter().zip(&self.d).map(|(w, jg)| w + jg));
        for c in (0..q).rev() {
            let col = &rs[c * n..c * n + c + 1];
            self.u[c] /= col[c];
            let v = self.u[c];
            for (s, &rij) in self.u[..c].iter_mut().zip(&col[..c]) {
                *s -= rij * v;
            }
        }
    }

    fn x_scale(&self) -> f64 {
        self.x.iter().fold(1.0, |acc, v| acc.max(v.abs()))
    }

    fn tolerance(&self, i: usize, x_scale: f64) -> f64 {
        FEAS_TOL * (self.row_norm[i] * x_scale + self.beta[i].abs())
    }

    /// nᵢᵀx − βᵢ = bᵢ − aᵢᵀx: negative when row i is violated.
    #[inline]
    fn slack(&self, i: usize) -> f64 {
        let (first, values) = self.normals.row(i);
        // A simple bound skips the dot product's set-up: pricing is mostly such rows.
        let product = match values {
            [v] => v * self.x[first],
            _ => dot(values, &self.x[first..first + values.len()]),
        };
        product - self.beta[i]
    }

    /// The inactive inequality with the largest violation per unit row norm, so that the choice
    /// does not depend on how the rows are scaled.
    fn most_violated(&mut self) -> Option<usize> {
        let x_scale = self.x_scale();
        let mut best = usize::MAX;
        let mut worst = 0.0;
        // A macro, not a closure: the closure was not inlined, and pricing is mostly this.
        // Ties go to the lowest row, as a scan in row order would have it.
        macro_rules! consider {
            ($i:expr, $slack:expr) => {{
                let (i, v): (usize, f64) = ($i, -$slack);
                if v > self.tol_norm[i] * x_scale + self.tol_beta[i] && !self.is_active[i] {
                    // A zero row with bᵢ < 0 scores ∞: it proves infeasibility at once.
                    let score = v * self.inv_norm[i];
                    if score > worst || (score == worst && i < best) {
                        worst = score;
                        best = i;
                    }
                }
            }};
        }
        for &(i, col, coef) in &self.bounds {
            consider!(i, coef * self.x[col] - self.beta[i]);
        }
        if let Some(st) = self.stages.as_mut() {
            st.run(&self.x, st.states.len() / st.nx);
            let s = st.slack.map_or(0.0, |c| self.x[c]);
            for &(i, state, sign, coef) in &st.rows {
                consider!(i, sign * st.states[state] + coef * s - self.beta[i]);
            }
        }
        let drift = self.drift;
        for &i in &self.general {
            if self.floors_valid && self.floor_at[i] >= self.row_norm[i] * drift {
                continue;
            }
            let (first, values) = self.normals.row(i);
            let slack = dot(values, &self.x[first..first + values.len()]) - self.beta[i];
            self.floor_at[i] = slack + self.row_norm[i] * drift;
            consider!(i, slack);
        }
        self.floors_valid = true;
        (best != usize::MAX).then_some(best)
    }

    /// x ← x + t·z, and the pricing floors' drift with it.
    fn step_x(&mut self, t: f64) {
        axpy(t, &self.z, &mut self.x);
        self.drift += t.abs() * self.z_norm;
    }

    /// Fills d = Jᵀnₚ and step_u = R⁻¹d₁ and, when nₚ is independent of the active normals, the
    /// primal direction z = J₂d₂; returns ‖d₂‖² = zᵀnₚ in that case.
    fn directions(&mut self, p: usize) -> Option<f64> {
        let (n, q) = (self.n, self.active.len());
        let (first, np) = self.normals.row(p);
        let js = self.j.as_slice();
        for (dk, col) in self.d.iter_mut().zip(js.chunks_exact(n)) {
            *dk = dot(&col[first..first + np.len()], np);
        }

        let rs = self.r.as_slice();
        self.step_u[..q].copy_from_slice(&self.d[..q]);
        for c in (0..q).rev() {
            let col = &rs[c * n..c * n + c + 1];
            self.step_u[c] /= col[c];
            let v = self.step_u[c];
            for (s, &rij) in self.step_u[..c].iter_mut().zip(&col[..c]) {
                *s -= rij * v;
            }
        }

        let d2sq: f64 = self.d[q..].iter().map(|v| v * v).sum();
        let d1sq: f64 = self.d[..q].iter().map(|v| v * v).sum();
        if d2sq <= DEP_TOL * DEP_TOL * (d1sq + d2sq) {
            return None;
        }
        self.z.fill(0.0);
        for (&dk, col) in self.d[q..].iter().zip(js[q * n..].chunks_exact(n)) {
            axpy(dk, col, &mut self.z);
        }
        self.z_norm = dot(&self.z, &self.z).sqrt();
        Some(d2sq)
    }

    /// Moves the active multipliers by −t·step_u; the inequality ones are clamped at zero so that
    /// rounding never hands the ratio test a negative step.
    fn dual_step(&mut self, t: f64, n_eq_active: usize) {
        for (pos, (u, s)) in self.u.iter_mut().zip(&self.step_u).enumerate() {
            *u -= t * s;
            if pos >= n_eq_active && *u < 0.0 {
                *u = 0.0;
            }
        }
    }

    /// Appends constraint p, whose d = Jᵀnₚ was just computed: rotations fold d₂ into its first
    /// entry, which becomes the new diagonal of R.
    fn add(&mut self, p: usize, u_p: f64) {
        let (n, q) = (self.n, self.active.len());
        for i in (q + 1..n).rev() {
            if let Some((c, s, h)) = givens(self.d[i - 1], self.d[i]) {
                self.d[i - 1] = h;
                self.d[i] = 0.0;
                rotate_columns(self.j.as_mut_slice(), n, i - 1, c, s);
            }
        }
        self.r.as_mut_slice()[q * n..q * n + q + 1].copy_from_slice(&self.d[..=q]);
        self.u.push(u_p);
        self.active.push(p);
        self.is_active[p] = true;
    }

    /// Removes the active constraint at position `pos`: deleting its column leaves R upper
    /// Hessenberg from there on, and rotations of adjacent rows (mirrored on J's columns) restore
    /// the triangle.
    fn remove(&mut self, pos: usize) {
        let (n, q) = (self.n, self.active.len());
        let rs = self.r.as_mut_slice();
        for c in pos..q - 1 {
            rs.copy_within((c + 1) * n..(c + 1) * n + c + 2, c * n);
        }
        for c in pos..q - 1 {
            if let Some((cos, sin, h)) = givens(rs[c * n + c], rs[c * n + c + 1]) {
                rs[c * n + c] = h;
                rs[c * n + c + 1] = 0.0;
                for cc in c + 1..q - 1 {
                    let (a, b) = (rs[cc * n + c], rs[cc * n + c + 1]);
                    rs[cc * n + c] = cos * a + sin * b;
                    rs[cc * n + c + 1] = -sin * a + cos * b;
                }
                rotate_columns(self.j.as_mut_slice(), n, c, cos, sin);
            }
        }
        let dropped = self.active.remove(pos);
        self.u.remove(pos);
        self.is_active[dropped] = false;
        // It leaves with zero slack: x is still on it.
        self.floor_at[dropped] = self.row_norm[dropped] * self.drift;
    }
}

/// The variables ordered by how many general rows (two or more nonzeros) touch them, most
/// first, ties in the caller's order: rows that share a dense core then start at column 0, and
/// the condensed MPC's stage rows become prefixes.
fn prefix_order(rows: &[Vec<f64>], n: usize) -> Vec<usize> {
    let mut touched = vec![0usize; n];
    for row in rows
        .iter()
        .filter(|r| r.iter().filter(|v| **v != 0.0).count() > 1)
    {
        for (count, v) in touched.iter_mut().zip(row) {
            *count += usize::from(*v != 0.0);
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&k| Reverse(touched[k]));
    order
}

/// (cos, sin, r) with [cos sin; −sin cos]·(a, b) = (r, 0); None when b is already zero. The
/// pair is scaled to unit size first: for subnormal a and b (warm-started factors meet entries
/// near 1e-316) their hypot loses bits, and cos² + sin² fell 2e-9 short of 1, which rotated J
/// out of H⁻¹ = JJᵀ within a few dozen solves.
fn givens(a: f64, b: f64) -> Option<(f64, f64, f64)> {
    if b == 0.0 {
        return None;
    }
    let scale = a.abs().max(b.abs());
    let (a1, b1) = (a / scale, b / scale);
    // One of a1, b1 is ±1, so the plain root neither overflows nor underflows (libm's hypot
    // was 5 % of a solve).
    let h = (a1 * a1 + b1 * b1).sqrt();
    Some((a1 / h, b1 / h, h * scale))
}

/// Applies the rotation to columns k and k + 1 of the column-major n×n matrix in `m`, so that
/// (Jᵀv)ₖ, (Jᵀv)ₖ₊₁ transform exactly as the rotated vector does.
fn rotate_columns(m: &mut [f64], n: usize, k: usize, cos: f64, sin: f64) {
    let (left, right) = m.split_at_mut((k + 1) * n);
    for (a, b) in left[k * n..].iter_mut().zip(&mut right[..n]) {
        let (va, vb) = (*a, *b);
        *a = cos * va + sin * vb;
        *b = -sin * va + cos * vb;
    }
}

/// Four running sums: one sum is a serial chain of dependent adds that the compiler may not
/// reorder, and pricing the rows is mostly dot products.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let len = a.len().min(b.len());
    let (a4, b4) = (a[..len].chunks_exact(4), b[..len].chunks_exact(4));
    let tail: f64 = a4
        .remainder()
        .iter()
        .zip(b4.remainder())
        .map(|(x, y)| x * y)
        .sum();
    let mut sums = [0.0; 4];
    for (x, y) in a4.zip(b4) {
        for k in 0..4 {
            sums[k] += x[k] * y[k];
        }
    }
    (sums[0] + sums[1]) + (sums[2] + sums[3]) + tail
}

fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::DVector;

    /// Uniform in [−1, 1) from a 64-bit LCG (Knuth's MMIX constants): the QP tests need
    /// variety, not statistics.
    pub(crate) struct Lcg(pub(crate) u64);

    impl Lcg {
        pub(crate) fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        }

        fn matrix(&mut self, rows: usize, cols: usize) -> DMatrix<f64> {
            DMatrix::from_fn(rows, cols, |_, _| self.next())
        }

        pub(crate) fn vector(&mut self, len: usize) -> Vec<f64> {
            (0..len).map(|_| self.next()).collect()
        }

        fn spd(&mut self, n: usize) -> DMatrix<f64> {
            let m = self.matrix(n, n);
            m.transpose() * m + DMatrix::identity(n, n)
        }
    }

    fn none(n: usize) -> DMatrix<f64> {
        DMatrix::zeros(0, n)
    }

    fn boxed(dense: &DMatrix<f64>) -> DMatrix<f64> {
        let (m, n) = dense.shape();
        let mut a = DMatrix::zeros(m + 2 * n, n);
        a.view_mut((0, 0), (m, n)).copy_from(dense);
        for k in 0..n {
            a[(m + 2 * k, k)] = 1.0;
            a[(m + 2 * k + 1, k)] = -1.0;
        }
        a
    }

    struct Problem {
        h: DMatrix<f64>,
        a_eq: DMatrix<f64>,
        a_in: DMatrix<f64>,
    }

    /// Checks the KKT conditions with the solver's own multipliers: together they certify that
    /// x is the minimiser, whatever path the solver took.
    fn assert_kkt(
        qp: &ActiveSetQp,
        pb: &Problem,
        g: &[f64],
        b_eq: &[f64],
        b_in: &[f64],
        sol: &ActiveSetSolution,
    ) {
        assert!(sol.converged && !sol.infeasible, "{sol:?}");
        let x = DVector::from_column_slice(&sol.x);
        let r_eq = &pb.a_eq * &x - DVector::from_column_slice(b_eq);
        assert!(r_eq.amax() <= 1e-9, "equality residual {}", r_eq.amax());
        let r_in = &pb.a_in * &x - DVector::from_column_slice(b_in);
        assert!(r_in.max() <= 1e-8, "inequality violation {}", r_in.max());

        let mut grad = &pb.h * &x + DVector::from_column_slice(g);
        for (&i, &u) in qp.active.iter().zip(&qp.u) {
            if i < qp.m_eq {
                grad += pb.a_eq.row(i).transpose() * u;
            } else {
                let k = i - qp.m_eq;
                assert!(u >= -1e-10, "negative multiplier {u} on row {k}");
                assert!((u * r_in[k]).abs() <= 1e-8, "complementarity on row {k}");
                assert_eq!(sol.multipliers[k], u, "reported multiplier of row {k}");
                grad += pb.a_in.row(k).transpose() * u;
            }
        }
        assert!(grad.amax() <= 1e-7, "stationarity {}", grad.amax());
        let mut reported: Vec<usize> = qp
            .active
            .iter()
            .filter(|&&i| i >= qp.m_eq)
            .map(|&i| i - qp.m_eq)
            .collect();
        reported.sort_unstable();
        assert_eq!(reported, sol.active);
    }

    #[test]
    fn unconstrained_is_the_newton_point() {
        let mut rng = Lcg(1);
        let n = 7;
        let h = rng.spd(n);
        let g = rng.vector(n);
        let mut qp = ActiveSetQp::new(h.clone(), none(n), none(n), 10).unwrap();
        let sol = qp.solve(&g, &[], &[], &[]).unwrap();
        let expected = -h.cholesky().unwrap().solve(&DVector::from_column_slice(&g));
        assert!(sol.converged && sol.iterations == 0 && sol.active.is_empty());
        let err = (DVector::from_column_slice(&sol.x) - expected).amax();
        assert!(err < 1e-12, "{err}");
    }

    #[test]
    fn two_dimensional_problem_solved_by_hand() {
        // min (x₁ − 2)² + ½(x₂ − 2)² s.t. x₁ + x₂ ≤ 1, x₁ ≤ 5. Stationarity 2x₁ − 4 + λ = 0,
        // x₂ − 2 + λ = 0 with x₁ + x₂ = 1 gives λ = 2, x = (1, 0).
        let h = DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 1.0]);
        let a_in = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 0.0]);
        let mut qp = ActiveSetQp::new(h, none(2), a_in, 10).unwrap();
        assert_eq!((qp.n_variables(), qp.n_constraints()), (2, 2));
        let sol = qp.solve(&[-4.0, -2.0], &[], &[1.0, 5.0], &[]).unwrap();
        assert!(sol.converged && !sol.infeasible);
        assert_eq!(sol.active, vec![0]);
        assert_eq!(sol.iterations, 1);
        assert!(
            (sol.x[0] - 1.0).abs() < 1e-13 && sol.x[1].abs() < 1e-13,
            "{sol:?}"
        );
        assert!((qp.u[0] - 2.0).abs() < 1e-13);
    }

    #[test]
    fn degenerate_vertex_is_handled() {
        // Three rows through the origin, pulled towards (1, 1): the first two suffice, and the
        // third one is then weakly active or dropped.
        let a_in = DMatrix::from_row_slice(3, 2, &[1.0, 1.0, 1.0, 0.0, 0.0, 1.0]);
        let pb = Problem {
            h: DMatrix::identity(2, 2),
            a_eq: none(2),
            a_in: a_in.clone(),
        };
        let mut qp = ActiveSetQp::new(pb.h.clone(), none(2), a_in, 10).unwrap();
        let (g, b) = ([-1.0, -2.0], [0.0; 3]);
        let sol = qp.solve(&g, &[], &b, &[]).unwrap();
        assert_kkt(&qp, &pb, &g, &[], &b, &sol);
        assert!(sol.x.iter().all(|v| v.abs() < 1e-12));
    }

    /// A random strictly convex QP (n variables, m dense rows, m_eq equalities, the box
    /// |x| ≤ 1 among the inequalities) and its solver.
    fn random_problem(rng: &mut Lcg, n: usize, m: usize, m_eq: usize) -> (Problem, ActiveSetQp) {
        let pb = Problem {
            h: rng.spd(n),
            a_eq: rng.matrix(m_eq, n),
            a_in: boxed(&rng.matrix(m, n)),
        };
        let qp = ActiveSetQp::new(pb.h.clone(), pb.a_eq.clone(), pb.a_in.clone(), 500).unwrap();
        (pb, qp)
    }

    /// (g, b_eq, b_in) feasible at a random point of the half box, each dense row with the
    /// margin `margin` draws.
    fn random_data(
        rng: &mut Lcg,
        pb: &Problem,
        mut margin: impl FnMut(&mut Lcg) -> f64,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let n = pb.h.nrows();
        let m = pb.a_in.nrows() - 2 * n;
        let x_feas = DVector::from_vec(rng.vector(n)) * 0.5;
        let b_eq = (&pb.a_eq * &x_feas).iter().copied().collect();
        let dense = (&pb.a_in * &x_feas).rows(0, m).into_owned();
        let mut b_in: Vec<f64> = dense.iter().map(|v| v + margin(rng)).collect();
        b_in.resize(m + 2 * n, 1.0);
        let g = rng.vector(n).iter().map(|v| 20.0 * v).collect();
        (g, b_eq, b_in)
    }

    #[test]
    fn random_box_constrained_problems_satisfy_kkt() {
        let mut rng = Lcg(42);
        let mut total_active = 0;
        for trial in 0..40 {
            let (pb, mut qp) = random_problem(&mut rng, 10, 40, 2 * (trial % 2));
            // Several right-hand sides per solver, so stale workspace state would show.
            for _ in 0..5 {
                let (g, b_eq, b_in) = random_data(&mut rng, &pb, |r| 0.5 * (r.next() + 1.0));
                let sol = qp.solve(&g, &b_eq, &b_in, &[]).unwrap();
                assert_kkt(&qp, &pb, &g, &b_eq, &b_in, &sol);
                total_active += sol.active.len();
            }
        }
        // The test means little unless constraints actually bind.
        assert!(total_active > 200 * 3, "only {total_active} active rows");
    }

    #[test]
    fn any_warm_set_gives_the_cold_solution() {
        let mut rng = Lcg(3);
        let mut warm_starts_kept = 0;
        for trial in 0..30 {
            let (pb, mut qp) = random_problem(&mut rng, 12, 30, if trial % 3 == 0 { 2 } else { 0 });
            let (g, b_eq, b_in) = random_data(&mut rng, &pb, |_| 0.3);
            let cold = qp.solve(&g, &b_eq, &b_in, &[]).unwrap();
            assert_kkt(&qp, &pb, &g, &b_eq, &b_in, &cold);
            // The exact set, the exact set with every other row added, and a random one (which
            // may hold more rows than variables and dependent ones).
            let everything: Vec<usize> = (0..b_in.len()).collect();
            let random: Vec<usize> = everything
                .iter()
                .copied()
                .filter(|_| rng.next() > 0.3)
                .collect();
            for warm in [cold.active.clone(), everything, random] {
                let sol = qp.solve(&g, &b_eq, &b_in, &warm).unwrap();
                assert_kkt(&qp, &pb, &g, &b_eq, &b_in, &sol);
                let dx = sol
                    .x
                    .iter()
                    .zip(&cold.x)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                assert!(dx < 1e-9, "warm and cold differ by {dx}");
                warm_starts_kept += usize::from(!sol.cold_restart);
            }
            // From its own active set the warm start needs no dual step.
            let again = qp.solve(&g, &b_eq, &b_in, &cold.active).unwrap();
            assert!(!again.cold_restart && again.active == cold.active);
        }
        assert_eq!(
            warm_starts_kept, 90,
            "a warm start was abandoned on a feasible problem"
        );
    }

    #[test]
    fn an_infeasible_problem_restarts_cold_and_says_so() {
        let a_in = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, -1.0, 0.0, 0.0, 1.0]);
        let mut qp = ActiveSetQp::new(DMatrix::identity(2, 2), none(2), a_in, 10).unwrap();
        let sol = qp
            .solve(&[0.0, 0.0], &[], &[-1.0, -1.0, 1.0], &[2, 0])
            .unwrap();
        assert!(
            sol.infeasible && !sol.converged && sol.cold_restart,
            "{sol:?}"
        );
        let err = qp
            .solve(&[0.0, 0.0], &[], &[1.0, 1.0, 1.0], &[3])
            .unwrap_err();
        assert!(err.to_string().starts_with("warm"), "{err}");
    }

    /// A condensed MPC by hand (x_{k+1} = a x_k + u_k, x_0 = 0, N = 6, the bounds |x_k| ≤ 1
    /// softened by s ≥ 0, |u_k| ≤ 2) with the variables shuffled: priced by the recursion, by a
    /// wrong recursion (every row must then fall back to its envelope) and row by row, the same
    /// solves give the same solutions.
    fn stage_problem() -> (DMatrix<f64>, DMatrix<f64>, StageRows) {
        let n_stages = 6;
        let n = n_stages + 1;
        // Caller's variable of u_k and of s.
        let col = |k: usize| (3 * k + 2) % n_stages;
        let slack = n_stages;
        let mut a_in = DMatrix::zeros(0, n);
        let mut rows = Vec::new();
        let mut gamma = vec![0.0; n];
        for k in 0..n_stages {
            gamma.iter_mut().for_each(|g| *g *= 0.9);
            gamma[col(k)] += 1.0;
            for sign in [1.0, -1.0] {
                let r = a_in.nrows();
                a_in = a_in.insert_row(r, 0.0);
                for (c, g) in gamma.iter().enumerate() {
                    a_in[(r, c)] = sign * g;
                }
                a_in[(r, slack)] = -1.0;
                rows.push((r, k, sign));
            }
        }
        for k in 0..n_stages {
            for sign in [1.0, -1.0] {
                let r = a_in.nrows();
                a_in = a_in.insert_row(r, 0.0);
                a_in[(r, col(k))] = sign;
            }
        }
        let r = a_in.nrows();
        a_in = a_in.insert_row(r, 0.0);
        a_in[(r, slack)] = -1.0;
        let mut h = DMatrix::identity(n, n) * 0.1;
        h[(slack, slack)] = 100.0;
        let stages = StageRows {
            a: DMatrix::from_element(1, 1, 0.9),
            b: DMatrix::from_element(1, 1, 1.0),
            inputs: (0..n_stages).map(col).collect(),
            slack: Some(slack),
            rows,
        };
        (h, a_in, stages)
    }

    #[test]
    fn stage_pricing_changes_no_solution() {
        let (h, a_in, stages) = stage_problem();
        let mut plain = ActiveSetQp::new(h.clone(), none(7), a_in.clone(), 100).unwrap();
        let mut priced = ActiveSetQp::new(h.clone(), none(7), a_in.clone(), 100).unwrap();
        priced.price_by_stages(&stages).unwrap();
        assert_eq!(priced.stages.as_ref().unwrap().rows.len(), 12);
        let mut wrong = ActiveSetQp::new(h.clone(), none(7), a_in.clone(), 100).unwrap();
        let mut bad = stages.clone();
        bad.a[(0, 0)] = 0.5;
        wrong.price_by_stages(&bad).unwrap();
        // Stage 0's rows do not involve A, so only they pass the check.
        assert_eq!(wrong.stages.as_ref().unwrap().rows.len(), 2);
        let pb = Problem {
            h,
            a_eq: none(7),
            a_in,
        };
        let mut rng = Lcg(11);
        let mut active = 0;
        for _ in 0..50 {
            // The free response moves the state bounds: b = 1 ∓ s_k.
            let free = rng.vector(6);
            let mut b_in = Vec::new();
            for f in &free {
                b_in.extend([1.0 - 1.5 * f, 1.0 + 1.5 * f]);
            }
            b_in.extend([2.0; 12]);
            b_in.push(0.0);
            let g: Vec<f64> = rng.vector(7).iter().map(|v| 3.0 * v).collect();
            let reference = plain.solve(&g, &[], &b_in, &[]).unwrap();
            assert_kkt(&plain, &pb, &g, &[], &b_in, &reference);
            active += reference.active.len();
            for qp in [&mut priced, &mut wrong] {
                let sol = qp.solve(&g, &[], &b_in, &[]).unwrap();
                assert_kkt(qp, &pb, &g, &[], &b_in, &sol);
                assert_eq!(sol.active, reference.active);
                let dx = sol
                    .x
                    .iter()
                    .zip(&reference.x)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
                assert!(dx < 1e-12, "{dx}");
            }
        }
        assert!(active > 50, "only {active} active rows");
    }

    #[test]
    fn rotations_of_subnormal_pairs_stay_orthogonal() {
        // The pair a warm-started four-tank solve met at N = 100.
        let (c, s, h) = givens(-5.8269182e-316, 3.7625026e-317).unwrap();
        assert!(
            (c * c + s * s - 1.0).abs() <= 4.0 * f64::EPSILON,
            "{}",
            c * c + s * s - 1.0
        );
        assert!((h - 5.8390530e-316).abs() <= 1e-7 * h);
    }

    #[test]
    fn contradictory_bounds_are_infeasible() {
        let a_in = DMatrix::from_row_slice(2, 1, &[1.0, -1.0]);
        let mut qp = ActiveSetQp::new(DMatrix::identity(1, 1), none(1), a_in, 10).unwrap();
        let sol = qp.solve(&[0.0], &[], &[-1.0, -1.0], &[]).unwrap();
        assert!(sol.infeasible && !sol.converged, "{sol:?}");
        // The same solver still works once the data are consistent.
        let sol = qp.solve(&[0.0], &[], &[-1.0, 2.0], &[]).unwrap();
        assert!(sol.converged && (sol.x[0] + 1.0).abs() < 1e-14);
    }

    #[test]
    fn infeasibility_needing_several_rows_is_detected() {
        // x₁ + x₂ ≥ 3 against the box |xᵢ| ≤ 1, plus a contradictory pair of equalities.
        let mut a_in = boxed(&DMatrix::from_row_slice(1, 2, &[-1.0, -1.0]));
        a_in.swap_rows(0, 4);
        let mut b_in = vec![1.0; 5];
        b_in[4] = -3.0;
        let mut qp = ActiveSetQp::new(DMatrix::identity(2, 2), none(2), a_in.clone(), 20).unwrap();
        let sol = qp.solve(&[0.3, -0.1], &[], &b_in, &[]).unwrap();
        assert!(sol.infeasible && !sol.converged, "{sol:?}");

        let a_eq = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 2.0, 0.0]);
        let mut qp = ActiveSetQp::new(DMatrix::identity(2, 2), a_eq, none(2), 20).unwrap();
        let sol = qp.solve(&[0.0, 0.0], &[1.0, 3.0], &[], &[]).unwrap();
        assert!(sol.infeasible && !sol.converged, "{sol:?}");
        let sol = qp.solve(&[0.0, 0.0], &[1.0, 2.0], &[], &[]).unwrap();
        assert!(sol.converged && (sol.x[0] - 1.0).abs() < 1e-14, "{sol:?}");
    }

    #[test]
    fn equality_constraints_hold_to_1e_9() {
        let mut rng = Lcg(7);
        let n = 12;
        for m_eq in [1, 4, 8] {
            let mut a_eq = rng.matrix(m_eq, n);
            // A redundant copy of the first row must be skipped, not reported infeasible.
            a_eq = a_eq.insert_row(m_eq, 0.0);
            let first = a_eq.row(0).clone_owned() * 3.0;
            a_eq.set_row(m_eq, &first);
            let pb = Problem {
                h: rng.spd(n) * 100.0,
                a_eq: a_eq.clone(),
                a_in: boxed(&rng.matrix(20, n)),
            };
            let mut qp = ActiveSetQp::new(pb.h.clone(), a_eq, pb.a_in.clone(), 200).unwrap();
            let x_feas = DVector::from_vec(rng.vector(n)) * 0.3;
            let b_eq: Vec<f64> = (&pb.a_eq * &x_feas).iter().copied().collect();
            let b_in: Vec<f64> = (&pb.a_in * &x_feas).iter().map(|v| v + 0.2).collect();
            let g: Vec<f64> = rng.vector(n).iter().map(|v| 1e3 * v).collect();
            let sol = qp.solve(&g, &b_eq, &b_in, &[]).unwrap();
            assert_kkt(&qp, &pb, &g, &b_eq, &b_in, &sol);
        }
    }

    #[test]
    fn iteration_cap_is_reported() {
        let mut qp =
            ActiveSetQp::new(DMatrix::identity(2, 2), none(2), DMatrix::identity(2, 2), 1).unwrap();
        let sol = qp.solve(&[-1.0, -1.0], &[], &[0.0, 0.0], &[]).unwrap();
        assert!(
            !sol.converged && !sol.infeasible && sol.iterations == 1,
            "{sol:?}"
        );
    }

    #[test]
    fn bad_data_is_rejected() {
        let indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let unsymmetric = DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 1.0]);
        let singular = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
        for h in [indefinite, unsymmetric, singular] {
            let err = ActiveSetQp::new(h, none(2), none(2), 10).err();
            assert_eq!(
                err,
                Some(HdmpcError::invalid(
                    "hessian",
                    "a symmetric positive definite matrix"
                ))
            );
        }
        let id = || DMatrix::identity(2, 2);
        assert!(matches!(
            ActiveSetQp::new(id(), DMatrix::zeros(1, 3), none(2), 10),
            Err(HdmpcError::Dimension { arg: "a_eq", .. })
        ));
        assert!(matches!(
            ActiveSetQp::new(DMatrix::zeros(2, 3), none(2), none(2), 10),
            Err(HdmpcError::Dimension { arg: "hessian", .. })
        ));
        let mut qp = ActiveSetQp::new(id(), DMatrix::zeros(0, 0), id(), 10).unwrap();
        assert!(matches!(
            qp.solve(&[0.0], &[], &[1.0, 1.0], &[]),
            Err(HdmpcError::Dimension { arg: "g", .. })
        ));
        assert!(matches!(
            qp.solve(&[0.0, 0.0], &[], &[1.0], &[]),
            Err(HdmpcError::Dimension { arg: "b_in", .. })
        ));
        assert_eq!(
            qp.solve(&[0.0, f64::NAN], &[], &[1.0, 1.0], &[]),
            Err(HdmpcError::NonFinite { arg: "g" })
        );
    }
}
