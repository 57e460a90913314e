//! Dense dual active-set QP solver for the small, strictly convex QPs of MPC:
//!
//! ```text
//! minimise ½ xᵀHx + gᵀx   subject to   A_eq x = b_eq,   A_in x ≤ b_in
//! ```
//!
//! The method is DAQP's (Arnström, Bemporad & Axehill, "A dual active-set solver for embedded
//! quadratic programming using recursive LDLᵀ updates", IEEE TAC 67(8), 2022): with x = T u and
//! TᵀHT = I the QP becomes a least-distance problem in u, min ½‖u + v‖² s.t. M u ≤ b, v = Tᵀg,
//! M = A T, and its dual, min ½λᵀMMᵀλ + (b + Mv)ᵀλ over λ ≥ 0 (free on the equalities), is
//! solved by a primal active-set method. Each iteration solves M_W M_Wᵀ λ* = −(b + Mv)_W on the
//! working set W by an LDLᵀ factor that is updated, not refactorised, when a row enters (one
//! forward solve) or leaves (a rank-one update of the trailing block: Gill, Golub, Murray &
//! Saunders, "Methods for modifying matrix factorizations", Math. Comp. 28, 1974). Every
//! iterate is dual feasible (as in Goldfarb & Idnani, Math. Programming 27, 1983), so no
//! phase one is needed and a violated row whose normal depends on the working set's with no
//! multiplier to block the dual step proves infeasibility. An iteration costs O(|W|·n) plus
//! x = T u (n²/2) and the pricing, where orthogonal factor updates cost O(n²) per rotation sweep.
//!
//! T is lower triangular (H = ΛᵀΛ, the Cholesky factor of H with its index order reversed, T =
//! Λ⁻¹), and the variables are ordered by how many general rows touch them: the condensed MPC
//! rows (stage k touches the slack and u_0..u_{k−1}) are then prefixes, and so are their rows
//! of M = A T. A row with one nonzero is a simple bound (the input box, the slack's sign):
//! pricing it costs O(1); the state-bound rows of a condensed MPC can be priced through the
//! model recursion (`price_by_stages`).

use crate::error::{ensure_finite, ensure_vector, HdmpcError, Result};
use nalgebra::{Cholesky, DMatrix};
use std::cmp::Reverse;
use std::sync::Arc;

/// Violation allowed on a row, relative to ‖aᵢ‖·max(1, ‖x‖∞) + |bᵢ|: far above the rounding in
/// aᵢᵀx − bᵢ for n ≤ ~100, so a row just added never looks violated again, yet far below any
/// violation that matters to a controller.
const FEAS_TOL: f64 = 1e-10;
/// A row whose normal keeps less than this fraction of ‖mᵢ‖² outside the span of the working
/// set's (the pivot of its LDLᵀ row) is treated as dependent: a smaller pivot would blow up the
/// multipliers. The pivot is a difference of squares, so its rounding is ~1e-16·‖mᵢ‖².
const DEP_TOL: f64 = 1e-12;
/// Relative asymmetry tolerated in H; Cholesky reads one triangle only, so a larger asymmetry
/// would silently solve a different problem.
const SYM_TOL: f64 = 1e-10;

/// Each row's nonzero envelope, stored contiguously: pricing streams through memory and skips
/// the zeros outside the envelope.
#[derive(Clone, Default, PartialEq)]
struct Envelope {
    first: Vec<usize>,
    start: Vec<usize>,
    values: Vec<f64>,
}

impl Envelope {
    fn push(&mut self, first: usize, values: &[f64]) {
        if self.start.is_empty() {
            self.start.push(0);
        }
        self.first.push(first);
        self.values.extend_from_slice(values);
        self.start.push(self.values.len());
    }

    /// The first column of row i's envelope and its values.
    #[inline]
    fn row(&self, i: usize) -> (usize, &[f64]) {
        (
            self.first[i],
            &self.values[self.start[i]..self.start[i + 1]],
        )
    }
}

/// What an `ActiveSetQp` is for its (H, A_eq, A_in): fixed once built, so agents whose QPs are
/// equal hold one copy (`ActiveSetQp::share_data`), which keeps a thousand agents' solves in
/// the caches (measured: the same agent QP took 1.3 µs solved by one instance, 3.8–4.0 µs
/// round-robin over 1000 instances with their own copies).
#[derive(Clone, PartialEq)]
struct Shared {
    n: usize,
    m_eq: usize,
    m_in: usize,
    max_iter: u32,
    /// Internal variable k is the caller's variable perm[k].
    perm: Vec<usize>,
    /// T, lower triangular with TᵀHT = I (internal order).
    t: DMatrix<f64>,
    /// Normals nᵢ = −aᵢ in internal order, equalities first, for pricing in x.
    normals: Envelope,
    /// The rows mᵢ = Tᵀaᵢ of M (prefixes: they start at 0) and ‖mᵢ‖².
    m_rows: Envelope,
    m_sq: Vec<f64>,
    row_norm: Vec<f64>,
    /// The inequalities by how pricing evaluates them: simple bounds (row, variable, nᵢ's one
    /// entry) in O(1), the rest by their envelopes unless `stages` prices them.
    bounds: Vec<(usize, usize, f64)>,
    general: Vec<usize>,
    /// 1/‖nᵢ‖ (∞ for a zero row), and FEAS_TOL·‖nᵢ‖ of `tolerance`, so that pricing a row is a
    /// few loads and no division.
    inv_norm: Vec<f64>,
    tol_norm: Vec<f64>,
    /// Rows priced through the model recursion instead of their envelopes (`price_by_stages`).
    stages: Option<StagePricing>,
}

/// The dual active-set solver for one fixed (H, A_eq, A_in); g, b_eq and b_in change per solve.
pub struct ActiveSetQp {
    s: Arc<Shared>,
    /// FEAS_TOL·|βᵢ| of `tolerance`.
    tol_beta: Vec<f64>,
    /// βᵢ = −bᵢ and g of the current solve, g in internal order, and v = Tᵀg.
    beta: Vec<f64>,
    g: Vec<f64>,
    v: Vec<f64>,
    /// The primal point in u and in x.
    w: Vec<f64>,
    x: Vec<f64>,
    /// Scratch: x before the last `primal`.
    x_prev: Vec<f64>,
    /// The working set (equalities first) with its multipliers λ (`u`, in the order of
    /// `active`) and (b + Mv)ᵢ.
    active: Vec<usize>,
    u: Vec<f64>,
    d: Vec<f64>,
    is_active: Vec<bool>,
    /// Working-set equalities (the leading entries of `active`).
    n_eq_active: usize,
    /// Equalities left out as dependent: they must hold at the solution.
    skipped_eq: Vec<usize>,
    /// M_W M_Wᵀ = L D Lᵀ: L unit lower triangular, row-major with stride n.
    l: Vec<f64>,
    diag: Vec<f64>,
    /// Scratch: λ* and the pivot row's solve L y = M_W mⱼ.
    lam: Vec<f64>,
    y: Vec<f64>,
    /// Pricing skips general rows that cannot be violated: row i's slack is at least
    /// floor_at[i] − ‖nᵢ‖·drift (Cauchy–Schwarz), drift = Σ‖Δx‖ since the start of the attempt,
    /// and floor_at[i] is refreshed whenever row i is priced.
    floor_at: Vec<f64>,
    drift: f64,
    floors_valid: bool,
    /// Scratch of the stage pricing: the input part of x_1..x_N.
    stage_states: Vec<f64>,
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

#[derive(Clone, PartialEq)]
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
    /// K in x_1..x_K.
    stages: usize,
}

impl StagePricing {
    /// The input part of x_1..x_K into `states` (K·n_x).
    fn run(&self, x: &[f64], states: &mut [f64]) {
        let (nx, nu) = (self.nx, self.nu);
        for k in 0..self.stages {
            let (done, next) = states.split_at_mut(k * nx);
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
    /// Rows added and dropped plus singular dual steps, of both attempts when the warm one was
    /// abandoned (the equalities and the warm rows enter the working set uncounted).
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
        // The Cholesky factor of H with the index order reversed, read back in the internal
        // order: H = ΛᵀΛ with Λ lower triangular, so T = Λ⁻¹ is lower triangular and keeps the
        // prefix rows of A prefixes in M = A T.
        let rev = |i: usize| perm[n - 1 - i];
        let reversed = DMatrix::from_fn(n, n, |i, k| h[(rev(i), rev(k))]);
        let max_diag = reversed.diagonal().max();
        let l = Cholesky::new(reversed).ok_or_else(not_spd)?.unpack();
        // Cholesky succeeds on matrices that are singular to working precision; a pivot that small
        // would make T and every step meaningless.
        let min_pivot = l.diagonal().min();
        if min_pivot * min_pivot <= n as f64 * f64::EPSILON * max_diag {
            return Err(not_spd());
        }
        let l_inv = l
            .solve_lower_triangular(&DMatrix::identity(n, n))
            .ok_or_else(not_spd)?;
        let t = DMatrix::from_fn(n, n, |i, k| l_inv[(n - 1 - k, n - 1 - i)]);

        let m = rows.len();
        let mut normals = Envelope::default();
        let mut m_rows = Envelope::default();
        let (mut row_norm, mut m_sq) = (Vec::with_capacity(m), Vec::with_capacity(m));
        for row in &rows {
            let internal: Vec<f64> = perm.iter().map(|&k| row[k]).collect();
            let first = internal.iter().position(|v| *v != 0.0).unwrap_or(0);
            let end = internal
                .iter()
                .rposition(|v| *v != 0.0)
                .map_or(first, |e| e + 1);
            let negated: Vec<f64> = internal[first..end].iter().map(|v| -v).collect();
            normals.push(first, &negated);
            row_norm.push(internal.iter().map(|v| v * v).sum::<f64>().sqrt());
            // (Tᵀa)_c = Σ_{r ≥ c} T[r, c] a_r: zero beyond the row's last nonzero.
            let mi: Vec<f64> = (0..end)
                .map(|c| {
                    let from = c.max(first);
                    dot(&t.column(c).as_slice()[from..end], &internal[from..end])
                })
                .collect();
            m_sq.push(dot(&mi, &mi));
            m_rows.push(0, &mi);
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
            s: Arc::new(Shared {
                n,
                m_eq,
                m_in: a_in.nrows(),
                max_iter,
                perm,
                t,
                normals,
                m_rows,
                m_sq,
                row_norm,
                bounds,
                general,
                inv_norm,
                tol_norm,
                stages: None,
            }),
            tol_beta: vec![0.0; m],
            beta: vec![0.0; m],
            g: vec![0.0; n],
            v: vec![0.0; n],
            w: vec![0.0; n],
            x: vec![0.0; n],
            x_prev: vec![0.0; n],
            active: Vec::with_capacity(n),
            u: Vec::with_capacity(n),
            d: Vec::with_capacity(n),
            is_active: vec![false; m],
            n_eq_active: 0,
            skipped_eq: Vec::new(),
            l: vec![0.0; n * n],
            diag: Vec::with_capacity(n),
            lam: vec![0.0; n],
            y: vec![0.0; n],
            floor_at: vec![0.0; m],
            drift: 0.0,
            floors_valid: false,
            stage_states: Vec::new(),
        })
    }

    /// Prices `rows.rows` by the model recursion from now on. Each row is checked against its
    /// stored coefficients first, and one that the recursion does not reproduce (to 1e-12 of
    /// its largest coefficient) stays priced by its envelope: the description can only change
    /// the cost of pricing, never the problem.
    pub fn price_by_stages(&mut self, rows: &StageRows) -> Result<()> {
        let n = self.s.n;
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
        for (k, &v) in self.s.perm.iter().enumerate() {
            internal[v] = k;
        }
        let out_of_range = rows.inputs.len() != stages * nu
            || rows.inputs.iter().chain(&rows.slack).any(|&v| v >= n)
            || rows
                .rows
                .iter()
                .any(|&(r, state, _)| r >= self.s.m_in || state >= stages * nx);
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
            stages,
        };
        let mut dense = vec![0.0; n];
        for &(r, state, sign) in &rows.rows {
            let i = self.s.m_eq + r;
            let (first, values) = self.s.normals.row(i);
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
        let shared = Arc::make_mut(&mut self.s);
        if let Some(st) = &shared.stages {
            shared.general.extend(st.rows.iter().map(|r| r.0));
        }
        shared
            .general
            .retain(|i| !pricing.rows.iter().any(|r| r.0 == *i));
        shared.general.sort_unstable();
        shared.stages = Some(pricing);
        self.stage_states = vec![0.0; stages * nx];
        Ok(())
    }

    pub fn n_variables(&self) -> usize {
        self.s.n
    }

    /// Takes `other`'s data where it is the same problem (H, A_eq, A_in and the pricing): one
    /// copy for both from then on. Returns whether it did.
    pub fn share_data(&mut self, other: &ActiveSetQp) -> bool {
        let same = Arc::ptr_eq(&self.s, &other.s) || *self.s == *other.s;
        if same {
            self.s = Arc::clone(&other.s);
        }
        same
    }

    /// Equality plus inequality rows.
    pub fn n_constraints(&self) -> usize {
        self.s.m_eq + self.s.m_in
    }

    /// Solves with new vectors, starting from the working set `warm` (rows of A_in, e.g. the
    /// previous solve's active set; empty for a cold start) with zero multipliers, which is dual
    /// feasible for any set: rows of `warm` that are dependent on the ones before are left out,
    /// and rows that do not belong leave on the first dual steps. If the warm attempt ends
    /// infeasible or at the iteration cap, the solve starts again cold (`cold_restart`): the
    /// verdict never rests on the warm set. Never panics on finite input; returns converged =
    /// false on failure (infeasible, or the iteration cap hit with x the last dual-feasible
    /// iterate).
    pub fn solve(
        &mut self,
        g: &[f64],
        b_eq: &[f64],
        b_in: &[f64],
        warm: &[usize],
    ) -> Result<ActiveSetSolution> {
        for (arg, v, len) in [
            ("g", g, self.s.n),
            ("b_eq", b_eq, self.s.m_eq),
            ("b_in", b_in, self.s.m_in),
        ] {
            ensure_vector(arg, v, len)?;
        }
        if let Some(&row) = warm.iter().find(|&&row| row >= self.s.m_in) {
            return Err(HdmpcError::invalid(
                "warm",
                format!("row indices below {} (got {row})", self.s.m_in),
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
        for (gk, &k) in self.g.iter_mut().zip(&self.s.perm) {
            *gk = g[k];
        }
        let n = self.s.n;
        let ts = self.s.t.as_slice();
        for (c, vc) in self.v.iter_mut().enumerate() {
            *vc = dot(&ts[c * n + c..(c + 1) * n], &self.g[c..]);
        }

        let mut iterations = 0;
        let mut outcome = self.run(warm, &mut iterations);
        let cold_restart = !warm.is_empty() && outcome != Outcome::Optimal;
        if cold_restart {
            outcome = self.run(&[], &mut iterations);
        }
        let converged = outcome == Outcome::Optimal && self.x.iter().all(|v| v.is_finite());
        let mut active: Vec<usize> = self
            .active
            .iter()
            .filter(|&&i| i >= self.s.m_eq)
            .map(|&i| i - self.s.m_eq)
            .collect();
        active.sort_unstable();
        let mut multipliers = vec![0.0; self.s.m_in];
        for (&row, &u) in self.active.iter().zip(&self.u) {
            if row >= self.s.m_eq {
                multipliers[row - self.s.m_eq] = u;
            }
        }
        let mut x = vec![0.0; self.s.n];
        for (&k, &v) in self.s.perm.iter().zip(&self.x) {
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

    /// One attempt from the equalities and the warm rows, all with λ = 0; `iterations` counts
    /// on.
    fn run(&mut self, warm: &[usize], iterations: &mut u32) -> Outcome {
        for &i in &self.active {
            self.is_active[i] = false;
        }
        self.active.clear();
        self.u.clear();
        self.d.clear();
        self.diag.clear();
        self.skipped_eq.clear();
        self.floors_valid = false;
        self.drift = 0.0;
        for e in 0..self.s.m_eq {
            // A dependent equality is implied by the earlier ones or contradicts them: the
            // solution tells which.
            if !self.append(e, 0.0) {
                self.skipped_eq.push(e);
            }
        }
        self.n_eq_active = self.active.len();
        for &row in warm {
            let i = self.s.m_eq + row;
            if !self.is_active[i] {
                self.append(i, 0.0);
            }
        }
        loop {
            if *iterations >= self.s.max_iter {
                // x of the last dual-feasible λ.
                self.primal();
                return Outcome::IterationLimit;
            }
            let dropped = self.step_towards_subspace_minimum();
            if dropped > 0 {
                *iterations += dropped;
                continue;
            }
            self.primal();
            let Some(j) = self.most_violated() else {
                self.refine();
                let x_scale = self.x_scale();
                let holds = self
                    .skipped_eq
                    .iter()
                    .all(|&e| self.slack(e).abs() <= self.tolerance(e, x_scale));
                return if holds {
                    Outcome::Optimal
                } else {
                    Outcome::Infeasible
                };
            };
            *iterations += 1;
            let mut lambda_j = 0.0;
            // mⱼ depends on the working set's rows: move along the dual direction that keeps
            // M_Wᵀλ + λⱼmⱼ fixed (the dual cost falls at the rate of row j's violation) until a
            // multiplier reaches zero; none does when no x satisfies the rows together.
            while !self.append(j, lambda_j) {
                let Some((t, pos)) = self.singular_step() else {
                    return Outcome::Infeasible;
                };
                lambda_j += t;
                self.remove(pos);
                *iterations += 1;
                if *iterations >= self.s.max_iter {
                    self.primal();
                    return Outcome::IterationLimit;
                }
            }
        }
    }

    /// λ* = the working set's subspace minimiser of the dual, M_W M_Wᵀ λ* = −d_W. If it is
    /// dual feasible, λ ← λ*; else λ moves towards it until an inequality multiplier reaches
    /// zero, and that row leaves the working set. A step of zero (rows at λ = 0 with λ* < 0,
    /// as a warm set starts) takes every such row out at once: λ does not move, so each is a
    /// blocking row of the same step. Returns the number of rows removed.
    fn step_towards_subspace_minimum(&mut self) -> u32 {
        let q = self.active.len();
        for (l, d) in self.lam.iter_mut().zip(&self.d) {
            *l = -d;
        }
        self.ldl_solve();
        let lam = &self.lam[..q];
        let mut block = None;
        let mut alpha = 1.0;
        for (pos, (&l, &u)) in lam.iter().zip(&self.u).enumerate().skip(self.n_eq_active) {
            if l < 0.0 {
                let a = u / (u - l);
                if a < alpha {
                    alpha = a;
                    block = Some(pos);
                }
            }
        }
        let Some(pos) = block else {
            self.u.copy_from_slice(lam);
            return 0;
        };
        if alpha == 0.0 {
            let mut removed = 0;
            for pos in (self.n_eq_active..q).rev() {
                if self.lam[pos] < 0.0 && self.u[pos] == 0.0 {
                    self.remove(pos);
                    removed += 1;
                }
            }
            return removed;
        }
        for (pos_u, (u, l)) in self.u.iter_mut().zip(lam.iter()).enumerate() {
            *u += alpha * (l - *u);
            if pos_u >= self.n_eq_active && *u < 0.0 {
                *u = 0.0;
            }
        }
        self.u[pos] = 0.0;
        self.remove(pos);
        1
    }

    /// lam[..q] ← (L D Lᵀ)⁻¹ lam[..q].
    fn ldl_solve(&mut self) {
        let (n, q) = (self.s.n, self.active.len());
        let lam = &mut self.lam[..q];
        for r in 0..q {
            lam[r] -= dot(&self.l[r * n..r * n + r], &lam[..r]);
        }
        for (v, dk) in lam.iter_mut().zip(&self.diag) {
            *v /= dk;
        }
        self.back_substitute();
    }

    /// lam[..q] ← L⁻ᵀ lam[..q].
    fn back_substitute(&mut self) {
        let (n, q) = (self.s.n, self.active.len());
        for r in (0..q).rev() {
            let (head, rest) = self.lam.split_at_mut(r);
            let v = rest[0];
            for (lc, lrc) in head.iter_mut().zip(&self.l[r * n..r * n + r]) {
                *lc -= lrc * v;
            }
        }
    }

    /// The working-set rows hold only as well as M_W M_Wᵀ (condition κ(M_W)²) lets the λ solve
    /// put them: seen 2e-8 off on the steady-state target QP. Each round corrects λ by
    /// (M_W M_Wᵀ)⁻¹ρ, ρ = A_W x − b_W computed in x, until ρ is within the rows' tolerance.
    fn refine(&mut self) {
        for _ in 0..3 {
            let x_scale = self.x_scale();
            let mut off = false;
            for k in 0..self.active.len() {
                let i = self.active[k];
                let slack = self.slack(i);
                off |= slack.abs() > self.tolerance(i, x_scale);
                self.lam[k] = -slack;
            }
            if !off {
                return;
            }
            self.ldl_solve();
            for (pos, (u, du)) in self.u.iter_mut().zip(&self.lam).enumerate() {
                *u += du;
                if pos >= self.n_eq_active && *u < 0.0 {
                    *u = 0.0;
                }
            }
            self.primal();
        }
    }

    /// After `append` found row j dependent (y = L⁻¹M_W mⱼ in `self.y`): the direction
    /// p_W = −(M_W M_Wᵀ)⁻¹M_W mⱼ for λ_W per unit of λⱼ, the step to the first inequality
    /// multiplier that reaches zero, and λ_W moved by it. None when no multiplier blocks.
    fn singular_step(&mut self) -> Option<(f64, usize)> {
        let q = self.active.len();
        for ((pk, yk), dk) in self.lam.iter_mut().zip(&self.y).zip(&self.diag) {
            *pk = -yk / dk;
        }
        self.back_substitute();
        let p = &self.lam[..q];
        let mut best: Option<(f64, usize)> = None;
        for (pos, (&pk, &u)) in p.iter().zip(&self.u).enumerate().skip(self.n_eq_active) {
            if pk < 0.0 {
                let t = u / -pk;
                if best.map_or(true, |(bt, _)| t < bt) {
                    best = Some((t, pos));
                }
            }
        }
        let (t, pos) = best?;
        for (pos_u, (u, pk)) in self.u.iter_mut().zip(p.iter()).enumerate() {
            *u += t * pk;
            if pos_u >= self.n_eq_active && *u < 0.0 {
                *u = 0.0;
            }
        }
        self.u[pos] = 0.0;
        Some((t, pos))
    }

    /// Appends row j with multiplier λⱼ to the working set: a new row of L from L y = M_W mⱼ and
    /// the pivot ‖mⱼ‖² − Σ yₖ²/Dₖ. Returns false, leaving the working set as it was and y in
    /// `self.y`, when the pivot shows mⱼ dependent on the working set's rows.
    fn append(&mut self, j: usize, lambda_j: f64) -> bool {
        let (n, q) = (self.s.n, self.active.len());
        let (_, mj) = self.s.m_rows.row(j);
        for k in 0..q {
            let (_, mk) = self.s.m_rows.row(self.active[k]);
            let len = mk.len().min(mj.len());
            let row = &self.l[k * n..k * n + k];
            self.y[k] = dot(&mk[..len], &mj[..len]) - dot(row, &self.y[..k]);
        }
        let pivot = self.s.m_sq[j]
            - self.y[..q]
                .iter()
                .zip(&self.diag)
                .map(|(y, dk)| y * y / dk)
                .sum::<f64>();
        if q == n || pivot <= DEP_TOL * self.s.m_sq[j] || self.s.m_sq[j] == 0.0 {
            return false;
        }
        for k in 0..q {
            self.l[q * n + k] = self.y[k] / self.diag[k];
        }
        self.diag.push(pivot);
        let vj = dot(mj, &self.v[..mj.len()]);
        self.d.push(-self.beta[j] + vj);
        self.u.push(lambda_j);
        self.active.push(j);
        self.is_active[j] = true;
        true
    }

    /// Removes the working-set row at `pos`: deleting row and column `pos` of L D Lᵀ leaves
    /// L₂₂D₂₂L₂₂ᵀ + D_pos·l lᵀ for the trailing block (l the deleted column below the diagonal),
    /// restored to LDLᵀ form by a rank-one update (Gill et al. 1974, method C1).
    fn remove(&mut self, pos: usize) {
        let (n, q) = (self.s.n, self.active.len());
        let tail = q - pos - 1;
        let w = &mut self.y[..tail];
        for (k, wk) in w.iter_mut().enumerate() {
            *wk = self.l[(pos + 1 + k) * n + pos];
        }
        for r in pos + 1..q {
            self.l.copy_within(r * n..r * n + pos, (r - 1) * n);
            self.l
                .copy_within(r * n + pos + 1..r * n + r, (r - 1) * n + pos);
        }
        let mut alpha = self.diag.remove(pos);
        for k in 0..tail {
            let c = pos + k;
            let p = w[k];
            let dk = self.diag[c] + alpha * p * p;
            let beta = p * alpha / dk;
            alpha *= self.diag[c] / dk;
            self.diag[c] = dk;
            for (kk, wk) in w.iter_mut().enumerate().skip(k + 1) {
                let entry = &mut self.l[(pos + kk) * n + c];
                *wk -= p * *entry;
                *entry += beta * *wk;
            }
        }
        let dropped = self.active.remove(pos);
        self.u.remove(pos);
        self.d.remove(pos);
        self.is_active[dropped] = false;
    }

    /// u = −v − M_Wᵀλ and x = T u, and the drift of x for the pricing floors.
    fn primal(&mut self) {
        let n = self.s.n;
        for (w, v) in self.w.iter_mut().zip(&self.v) {
            *w = -v;
        }
        for (&i, &lambda) in self.active.iter().zip(&self.u) {
            if lambda != 0.0 {
                let (_, mi) = self.s.m_rows.row(i);
                axpy(-lambda, mi, &mut self.w[..mi.len()]);
            }
        }
        std::mem::swap(&mut self.x, &mut self.x_prev);
        self.x.fill(0.0);
        let ts = self.s.t.as_slice();
        for (c, &wc) in self.w.iter().enumerate() {
            if wc != 0.0 {
                axpy(wc, &ts[c * n + c..(c + 1) * n], &mut self.x[c..]);
            }
        }
        if !self.s.general.is_empty() {
            let step: f64 = self
                .x_prev
                .iter()
                .zip(&self.x)
                .map(|(a, b)| (a - b) * (a - b))
                .sum();
            self.drift += step.sqrt();
        }
    }

    fn x_scale(&self) -> f64 {
        self.x.iter().fold(1.0, |acc, v| acc.max(v.abs()))
    }

    fn tolerance(&self, i: usize, x_scale: f64) -> f64 {
        FEAS_TOL * (self.s.row_norm[i] * x_scale + self.beta[i].abs())
    }

    /// nᵢᵀx − βᵢ = bᵢ − aᵢᵀx: negative when row i is violated.
    fn slack(&self, i: usize) -> f64 {
        let (first, values) = self.s.normals.row(i);
        dot(values, &self.x[first..first + values.len()]) - self.beta[i]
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
                if v > self.s.tol_norm[i] * x_scale + self.tol_beta[i] && !self.is_active[i] {
                    // A zero row with bᵢ < 0 scores ∞: it proves infeasibility at once.
                    let score = v * self.s.inv_norm[i];
                    if score > worst || (score == worst && i < best) {
                        worst = score;
                        best = i;
                    }
                }
            }};
        }
        for &(i, col, coef) in &self.s.bounds {
            consider!(i, coef * self.x[col] - self.beta[i]);
        }
        if let Some(st) = &self.s.stages {
            st.run(&self.x, &mut self.stage_states);
            let s = st.slack.map_or(0.0, |c| self.x[c]);
            for &(i, state, sign, coef) in &st.rows {
                consider!(i, sign * self.stage_states[state] + coef * s - self.beta[i]);
            }
        }
        let drift = self.drift;
        for &i in &self.s.general {
            if self.floors_valid && self.floor_at[i] >= self.s.row_norm[i] * drift {
                continue;
            }
            let (first, values) = self.s.normals.row(i);
            let slack = dot(values, &self.x[first..first + values.len()]) - self.beta[i];
            self.floor_at[i] = slack + self.s.row_norm[i] * drift;
            consider!(i, slack);
        }
        self.floors_valid = true;
        (best != usize::MAX).then_some(best)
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
            if i < qp.s.m_eq {
                grad += pb.a_eq.row(i).transpose() * u;
            } else {
                let k = i - qp.s.m_eq;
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
            .filter(|&&i| i >= qp.s.m_eq)
            .map(|&i| i - qp.s.m_eq)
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
        assert_eq!(priced.s.stages.as_ref().unwrap().rows.len(), 12);
        let mut wrong = ActiveSetQp::new(h.clone(), none(7), a_in.clone(), 100).unwrap();
        let mut bad = stages.clone();
        bad.a[(0, 0)] = 0.5;
        wrong.price_by_stages(&bad).unwrap();
        // Stage 0's rows do not involve A, so only they pass the check.
        assert_eq!(wrong.s.stages.as_ref().unwrap().rows.len(), 2);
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
