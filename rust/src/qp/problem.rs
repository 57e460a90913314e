//! The MPC problem description and its stacking into a parametric QP (sparse or condensed).

use super::active_set::ActiveSetQp;
use super::csc::{
    csc_from_dense, csc_matvec_add, ensure_blockwise, entries, matmul, select_rows, sum, transpose,
    vstack, widen, Triplets,
};
use crate::error::{ensure_finite, HdmpcError, Result};
use crate::linalg::{ensure_shape, ensure_square, ensure_symmetric_psd};
use clarabel::algebra::CscMatrix;
use nalgebra::{DMatrix, DVector};
use std::ops::Range;

/// How the QP is laid out for the solver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Form {
    /// Inputs and predicted states are variables; dynamics are equality rows (banded KKT).
    Sparse,
    /// States eliminated through the prediction matrices; inputs (and targets) only.
    Condensed,
}

/// Terminal ingredient besides the terminal cost ‖x_N − x_ref‖²_P.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Terminal {
    Free,
    /// x_N equals the reference (the artificial steady state when tracking).
    Equality,
}

/// MPC for tracking (Limon et al., Automatica 44(9), 2008): the reference (x_s, u_s) becomes a
/// decision variable constrained to be a steady state, and ‖h x_s − y_target‖²_weight is added.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackingSpec {
    pub h: DMatrix<f64>,
    pub weight: DMatrix<f64>,
    /// The paper's terminal ingredient: (x_N, x_s, u_s) in an invariant set for tracking.
    pub terminal_set: Option<TerminalSet>,
}

/// A polytope a · (x_N, x_s, u_s) ≤ b, hard rows of the QP (n_x + n_x + n_u columns).
#[derive(Clone, Debug, PartialEq)]
pub struct TerminalSet {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
}

/// General stage rows G_x x_k + G_u u_k ≤ g (deviation units), held at every predicted stage:
/// a row without states (G_x row zero) at the inputs k = 0..N−1, hard (blocked stages repeat the
/// last move, so k < N_c suffices); a row with states at x_1..x_N, with u_N read as the held last
/// input u_{N−1}, softened by the state bounds' slack ε (the same exact penalty). With tracking
/// every row also holds at the artificial steady state (x_s, u_s).
#[derive(Clone, Debug, PartialEq)]
pub struct StageConstraints {
    pub gx: DMatrix<f64>,
    pub gu: DMatrix<f64>,
    pub g: DVector<f64>,
}

impl StageConstraints {
    /// Whether row j involves a state (and so is soft).
    pub fn has_states(&self, j: usize) -> bool {
        self.gx.row(j).iter().any(|v| *v != 0.0)
    }

    /// The rows without states (hard) and with states (soft).
    pub fn split(&self) -> (Vec<usize>, Vec<usize>) {
        (0..self.g.len()).partition(|&j| !self.has_states(j))
    }

    fn any_soft(&self) -> bool {
        (0..self.g.len()).any(|j| self.has_states(j))
    }

    fn validate(&self, nx: usize, nu: usize) -> Result<()> {
        let m = self.g.len();
        ensure_shape("stage.gx", &self.gx, m, nx)?;
        ensure_shape("stage.gu", &self.gu, m, nu)?;
        ensure_finite("stage.gx", self.gx.iter())?;
        ensure_finite("stage.gu", self.gu.iter())?;
        ensure_finite("stage.g", self.g.iter())?;
        if let Some(j) =
            (0..m).find(|&j| !self.has_states(j) && self.gu.row(j).iter().all(|v| *v == 0.0))
        {
            return Err(HdmpcError::invalid(
                "stage",
                format!("rows with a nonzero entry (row {j} is all zeros)"),
            ));
        }
        Ok(())
    }
}

/// Linear MPC with model x⁺ = A x + B u + c_k, cost
/// Σ_{k<N} ‖x_k − x_ref‖²_Q + ‖u_k − u_ref‖²_R + ‖x_N − x_ref‖²_P + u_linᵀU + ρ ε + ρ₂ ε²,
/// hard input bounds and state bounds softened by one slack ε ≥ 0 (an exact ℓ∞ penalty).
/// With a control horizon N_c < N only u_0..u_{N_c−1} are free and u_k = u_{N_c−1} for k ≥ N_c.
#[derive(Clone, Debug, PartialEq)]
pub struct MpcSpec {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub q: DMatrix<f64>,
    pub r: DMatrix<f64>,
    pub p: DMatrix<f64>,
    pub horizon: usize,
    /// Free input moves N_c, 1 ≤ N_c ≤ N (N: no blocking).
    pub control_horizon: usize,
    pub x_min: DVector<f64>,
    pub x_max: DVector<f64>,
    pub u_min: DVector<f64>,
    pub u_max: DVector<f64>,
    pub terminal: Terminal,
    pub tracking: Option<TrackingSpec>,
    pub soft_linear: f64,
    pub soft_quadratic: f64,
    /// General rows on (x_k, u_k) beside the bounds (`StageConstraints`).
    pub stage: Option<StageConstraints>,
}

/// The condensed form's state map has N·n_x × N_c·n_u entries: beyond this horizon memory, not
/// the controller, would be the limit.
pub const MAX_HORIZON: usize = 1000;

pub(super) fn ensure_len(arg: &'static str, v: &DVector<f64>, n: usize) -> Result<()> {
    if v.len() == n {
        Ok(())
    } else {
        Err(HdmpcError::dimension(
            arg,
            format!("({n},)"),
            format!("({},)", v.len()),
        ))
    }
}

pub(super) fn ensure_bounds(
    names: [&'static str; 2],
    lo: &DVector<f64>,
    hi: &DVector<f64>,
) -> Result<()> {
    for (arg, v) in names.into_iter().zip([lo, hi]) {
        if v.iter().any(|x| x.is_nan()) {
            return Err(HdmpcError::NonFinite { arg });
        }
    }
    if lo
        .iter()
        .zip(hi.iter())
        .any(|(l, h)| l > h || *l == f64::INFINITY || *h == f64::NEG_INFINITY)
    {
        return Err(HdmpcError::invalid(
            names[0],
            format!(
                "lower bounds ≤ {} with neither +inf below nor -inf above",
                names[1]
            ),
        ));
    }
    Ok(())
}

impl MpcSpec {
    pub fn nx(&self) -> usize {
        self.a.nrows()
    }

    pub fn nu(&self) -> usize {
        self.b.ncols()
    }

    /// Whether the QP has the slack ε: a finite state bound or a stage row with states.
    pub fn soft(&self) -> bool {
        self.x_min
            .iter()
            .chain(self.x_max.iter())
            .any(|v| v.is_finite())
            || self.stage.as_ref().is_some_and(StageConstraints::any_soft)
    }

    pub fn validate(&self) -> Result<()> {
        ensure_square("a", &self.a)?;
        let (nx, nu) = (self.nx(), self.nu());
        ensure_shape("b", &self.b, nx, nu)?;
        ensure_shape("q", &self.q, nx, nx)?;
        ensure_shape("r", &self.r, nu, nu)?;
        ensure_shape("p", &self.p, nx, nx)?;
        for (name, m) in [
            ("a", &self.a),
            ("b", &self.b),
            ("q", &self.q),
            ("r", &self.r),
            ("p", &self.p),
        ] {
            ensure_finite(name, m.iter())?;
        }
        if !(1..=MAX_HORIZON).contains(&self.horizon) {
            return Err(HdmpcError::invalid(
                "horizon",
                format!("an integer in 1..={MAX_HORIZON}"),
            ));
        }
        if !(1..=self.horizon).contains(&self.control_horizon) {
            return Err(HdmpcError::invalid(
                "control_horizon",
                format!("an integer in 1..={} (the horizon)", self.horizon),
            ));
        }
        ensure_len("x_min", &self.x_min, nx)?;
        ensure_len("x_max", &self.x_max, nx)?;
        ensure_len("u_min", &self.u_min, nu)?;
        ensure_len("u_max", &self.u_max, nu)?;
        ensure_bounds(["x_min", "x_max"], &self.x_min, &self.x_max)?;
        ensure_bounds(["u_min", "u_max"], &self.u_min, &self.u_max)?;
        ensure_blockwise("q", &csc_from_dense(&self.q, false), false)?;
        ensure_blockwise("p", &csc_from_dense(&self.p, false), false)?;
        ensure_blockwise("r", &csc_from_dense(&self.r, false), true)?;
        if !(self.soft_linear.is_finite() && self.soft_linear > 0.0) {
            return Err(HdmpcError::invalid("soft_penalty", "a finite penalty > 0"));
        }
        if !(self.soft_quadratic.is_finite() && self.soft_quadratic >= 0.0) {
            return Err(HdmpcError::invalid("soft_quadratic", "a finite weight ≥ 0"));
        }
        if let Some(st) = &self.stage {
            st.validate(nx, nu)?;
        }
        if let Some(t) = &self.tracking {
            if t.h.ncols() != nx {
                return Err(HdmpcError::dimension(
                    "tracking.h",
                    format!("(nt, {nx})"),
                    format!("{:?}", t.h.shape()),
                ));
            }
            ensure_shape("tracking.weight", &t.weight, t.h.nrows(), t.h.nrows())?;
            ensure_finite("tracking.h", t.h.iter())?;
            ensure_symmetric_psd("tracking.weight", &t.weight)?;
            if let Some(set) = &t.terminal_set {
                let m = set.a.nrows();
                ensure_shape("terminal_set.a", &set.a, m, 2 * nx + nu)?;
                ensure_len("terminal_set.b", &set.b, m)?;
                ensure_finite("terminal_set.a", set.a.iter())?;
                ensure_finite("terminal_set.b", set.b.iter())?;
                if self.terminal == Terminal::Equality {
                    return Err(HdmpcError::invalid(
                        "terminal",
                        "'free' with a terminal set (the set replaces the equality)",
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Where each parameter block sits in the packed parameter vector p.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamLayout {
    pub x0: Range<usize>,
    pub x_ref: Range<usize>,
    pub u_ref: Range<usize>,
    /// c_0..c_{N−1}, the known affine term of each predicted step.
    pub c: Range<usize>,
    /// Linear cost on u_0..u_{N−1}.
    pub u_lin: Range<usize>,
    pub y_target: Range<usize>,
    /// Affine term of the steady-state equation (tracking only).
    pub c_ss: Range<usize>,
    /// Condensed form only: the free response x_1..x_N of (x0, c) with u = 0, filled in by
    /// `ParametricQp::fill_free_response` before each solve. Parametrising by it keeps E (the
    /// state-bound rows) and the state map sparse, where substituting the free response in
    /// terms of (x0, c) made them dense, O(N²) per sample; F's block on it stays dense
    /// (N_c·n_u × N·n_x).
    pub free_response: Range<usize>,
    pub len: usize,
}

impl ParamLayout {
    fn new(nx: usize, nu: usize, horizon: usize, nt: usize, tracking: bool) -> Self {
        let mut at = 0;
        let mut block = |len: usize| {
            let r = at..at + len;
            at += len;
            r
        };
        let x0 = block(nx);
        let x_ref = block(nx);
        let u_ref = block(nu);
        let c = block(horizon * nx);
        let u_lin = block(horizon * nu);
        let y_target = block(nt);
        let c_ss = block(if tracking { nx } else { 0 });
        Self {
            x0,
            x_ref,
            u_ref,
            c,
            u_lin,
            y_target,
            c_ss,
            free_response: at..at,
            len: at,
        }
    }
}

/// Per-solve data. `c` may hold one vector for every step (length nx) or one per step (N·nx);
/// `u_lin` may be empty (no linear term) or N·nu long.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MpcParams {
    pub x0: Vec<f64>,
    pub x_ref: Vec<f64>,
    pub u_ref: Vec<f64>,
    pub c: Vec<f64>,
    pub u_lin: Vec<f64>,
    pub y_target: Vec<f64>,
    pub c_ss: Vec<f64>,
}

fn put(arg: &'static str, dst: &mut [f64], src: &[f64], allow_empty: bool) -> Result<()> {
    if src.is_empty() && allow_empty {
        dst.iter_mut().for_each(|v| *v = 0.0);
        return Ok(());
    }
    if src.len() != dst.len() {
        return Err(HdmpcError::dimension(
            arg,
            format!("({},)", dst.len()),
            format!("({},)", src.len()),
        ));
    }
    ensure_finite(arg, src.iter())?;
    dst.copy_from_slice(src);
    Ok(())
}

impl MpcParams {
    /// Writes the blocks into `p` (length `layout.len`), checking lengths and finiteness.
    pub fn pack_into(&self, layout: &ParamLayout, p: &mut [f64]) -> Result<()> {
        put("x0", &mut p[layout.x0.clone()], &self.x0, false)?;
        put("x_ref", &mut p[layout.x_ref.clone()], &self.x_ref, true)?;
        put("u_ref", &mut p[layout.u_ref.clone()], &self.u_ref, true)?;
        let nx = layout.x0.len();
        if self.c.len() == nx && layout.c.len() != nx {
            ensure_finite("c", self.c.iter())?;
            for chunk in p[layout.c.clone()].chunks_mut(nx) {
                chunk.copy_from_slice(&self.c);
            }
        } else {
            put("c", &mut p[layout.c.clone()], &self.c, true)?;
        }
        put("u_lin", &mut p[layout.u_lin.clone()], &self.u_lin, true)?;
        put(
            "y_target",
            &mut p[layout.y_target.clone()],
            &self.y_target,
            true,
        )?;
        put("c_ss", &mut p[layout.c_ss.clone()], &self.c_ss, true)?;
        Ok(())
    }
}

/// Where each variable block sits in the solver's decision vector.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VarLayout {
    pub u: Range<usize>,
    /// Empty in the condensed form.
    pub x: Range<usize>,
    pub xs: Range<usize>,
    pub us: Range<usize>,
    pub slack: Option<usize>,
    pub len: usize,
}

/// The stacked QP: min ½zᵀHz + (q0 + F p)ᵀz + pᵀKp s.t. A z + s = b0 + E p, s ∈ {0}^n_eq × ℝ₊^n_ineq.
#[derive(Clone, Debug, PartialEq)]
pub struct ParametricQp {
    pub form: Form,
    pub vars: VarLayout,
    pub params: ParamLayout,
    pub nx: usize,
    pub nu: usize,
    pub horizon: usize,
    pub control_horizon: usize,
    /// The model's A, for the free response of the condensed form.
    pub a_model: CscMatrix<f64>,
    pub hessian_upper: CscMatrix<f64>,
    pub q0: Vec<f64>,
    pub f: CscMatrix<f64>,
    /// pᵀ K p is the part of the cost that does not depend on z (so `objective` is the true cost).
    pub k: CscMatrix<f64>,
    pub a: CscMatrix<f64>,
    pub b0: Vec<f64>,
    pub e: CscMatrix<f64>,
    pub n_eq: usize,
    pub n_ineq: usize,
    /// The input box (n_u each; ±∞ where unbounded).
    pub u_min: Vec<f64>,
    pub u_max: Vec<f64>,
    /// Predicted states x_1..x_N = S_z z + S_p p.
    pub state_z: CscMatrix<f64>,
    pub state_p: CscMatrix<f64>,
    /// The state-bound rows among the inequalities (their multipliers price the states).
    pub state_rows: Vec<StateRow>,
    pub row_shift: RowShift,
    /// Condensed form only: q's share of the free response, which `f` leaves out.
    pub free_gradient: Option<FreeGradient>,
    /// The hard stage rows on the inputs, if any (`StageConstraints`).
    pub input_rows: Option<InputRows>,
}

/// The hard stage rows G u ≤ g with the input box: what every applied input must satisfy, and
/// the projection onto them that repairs a plan an interior-point solver left outside by its
/// tolerance.
#[derive(Clone, Debug, PartialEq)]
pub struct InputRows {
    /// [G; I; −I] on the finite bounds, and its right-hand side.
    rows: DMatrix<f64>,
    rhs: Vec<f64>,
    /// The input nearest 0 that satisfies them: the plan of last resort.
    hold: Vec<f64>,
}

impl InputRows {
    fn new(spec: &MpcSpec) -> Result<Option<Self>> {
        let Some(st) = &spec.stage else {
            return Ok(None);
        };
        let (hard, _) = st.split();
        if hard.is_empty() {
            return Ok(None);
        }
        let nu = spec.nu();
        let mut rows: Vec<Vec<f64>> = hard
            .iter()
            .map(|&j| st.gu.row(j).iter().copied().collect())
            .collect();
        let mut rhs: Vec<f64> = hard.iter().map(|&j| st.g[j]).collect();
        for i in 0..nu {
            for (sign, limit) in [(1.0, spec.u_max[i]), (-1.0, -spec.u_min[i])] {
                if limit.is_finite() {
                    let mut row = vec![0.0; nu];
                    row[i] = sign;
                    rows.push(row);
                    rhs.push(limit);
                }
            }
        }
        let rows = DMatrix::from_fn(rows.len(), nu, |r, c| rows[r][c]);
        let mut out = Self {
            rows,
            rhs,
            hold: Vec::new(),
        };
        out.hold = out.project(&vec![0.0; nu]).ok_or_else(|| {
            HdmpcError::invalid(
                "stage",
                "hard rows on the inputs that some input inside the input box satisfies (the rows \
                 and the box admit no input together)",
            )
        })?;
        Ok(Some(out))
    }

    /// The point of {G u ≤ g, u in the box} nearest `u`, or None when that set is empty.
    fn project(&self, u: &[f64]) -> Option<Vec<f64>> {
        let n = u.len();
        let cap = 4 * (self.rhs.len() + n) as u32;
        let mut qp = ActiveSetQp::new(
            DMatrix::identity(n, n),
            DMatrix::zeros(0, 0),
            self.rows.clone(),
            cap,
        )
        .ok()?;
        let g: Vec<f64> = u.iter().map(|v| -v).collect();
        let sol = qp.solve(&g, &[], &self.rhs, &[]).ok()?;
        sol.converged.then_some(sol.x)
    }

    /// Largest violation of the rows by `u`.
    fn violation(&self, u: &[f64]) -> f64 {
        (0..self.rhs.len())
            .map(|r| {
                let lhs: f64 = self.rows.row(r).iter().zip(u).map(|(a, b)| a * b).sum();
                lhs - self.rhs[r]
            })
            .fold(0.0, f64::max)
    }

    /// Each stage's input moved onto the rows where it leaves them.
    fn repair(&self, inputs: &mut [f64]) {
        let nu = self.rows.ncols();
        for u in inputs.chunks_mut(nu) {
            if self.violation(u) > 0.0 {
                if let Some(v) = self.project(u) {
                    u.copy_from_slice(&v);
                }
            }
        }
    }
}

/// q += G_w s + Γᵀ G_x s for the free response s, with Γ (x_1..x_N's input part, the state
/// map's block on the moves) applied by the adjoint of x_{k+1} = A x_k + B u_k: O(N·n_x²)
/// where F's dense block on s costs O(N²·n_x·n_u).
#[derive(Clone, Debug, PartialEq)]
pub struct FreeGradient {
    pub g_w: CscMatrix<f64>,
    pub g_x: CscMatrix<f64>,
    pub b: CscMatrix<f64>,
}

/// y += Mᵀ x.
fn csc_matvec_t_add(m: &CscMatrix<f64>, x: &[f64], y: &mut [f64]) {
    for (j, yj) in y.iter_mut().enumerate() {
        for k in m.colptr[j]..m.colptr[j + 1] {
            *yj += m.nzval[k] * x[m.rowval[k]];
        }
    }
}

/// Where each inequality row goes when the plan moves on by one sample: the warm start of the
/// active-set solver. A bound active at stage k is expected at stage k − 1 next sample, and one
/// at the last stage at both (the shifted plan repeats its last move); rows without a stage (the
/// slack's sign, the steady-state bounds) stay.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RowShift {
    earlier: Vec<Option<usize>>,
    stays: Vec<bool>,
}

impl RowShift {
    /// `keys[r]` = (kind, stage, slot) of inequality row r, None for rows without a stage.
    fn new(keys: &[Option<(u8, usize, usize)>], last_stage: impl Fn(u8) -> usize) -> Self {
        let index: std::collections::HashMap<_, _> = keys
            .iter()
            .enumerate()
            .filter_map(|(r, key)| key.map(|key| (key, r)))
            .collect();
        let earlier = keys
            .iter()
            .map(|key| {
                key.and_then(|(kind, stage, slot)| {
                    let before = stage.checked_sub(1)?;
                    index.get(&(kind, before, slot)).copied()
                })
            })
            .collect();
        let stays = keys
            .iter()
            .map(|key| key.map_or(true, |(kind, stage, _)| stage == last_stage(kind)))
            .collect();
        Self { earlier, stays }
    }

    /// The shifted working set of `active` (ascending, no repeats) into `out`.
    pub fn shifted(&self, active: &[usize], out: &mut Vec<usize>) {
        out.clear();
        for &row in active {
            out.extend(self.earlier[row]);
            if self.stays[row] {
                out.push(row);
            }
        }
        out.sort_unstable();
        out.dedup();
    }
}

/// Rows of the stacked problem in the sparse variable space, each an affine map of (z, p),
/// while they are assembled.
#[derive(Default)]
struct Rows {
    z: Triplets,
    p: Triplets,
    rhs: Vec<f64>,
}

impl Rows {
    /// Appends `count` zero rows and returns their first index.
    fn grow(&mut self, count: usize) -> usize {
        let at = self.rhs.len();
        self.rhs.resize(at + count, 0.0);
        at
    }

    fn finish(self, nz: usize, np: usize) -> Block {
        let m = self.rhs.len();
        Block {
            z: self.z.into_csc(m, nz),
            p: self.p.into_csc(m, np),
            rhs: self.rhs,
        }
    }
}

/// Assembled rows: z-part, p-part and constant right-hand side.
struct Block {
    z: CscMatrix<f64>,
    p: CscMatrix<f64>,
    rhs: Vec<f64>,
}

impl Block {
    /// Substitutes z = T w + T_s s (s a new parameter block): the z-part becomes Z T and
    /// `sign` · Z T_s joins the p-part (−1 for constraint rows, whose p-part is on the right).
    fn substitute(self, t: &CscMatrix<f64>, ts: &CscMatrix<f64>, sign: f64) -> Self {
        let p = widen(self.p, ts.n);
        Self {
            p: sum(&[(&p, 1.0), (&matmul(&self.z, ts), sign)]),
            z: matmul(&self.z, t),
            rhs: self.rhs,
        }
    }
}

struct Stacked {
    vars: VarLayout,
    params: ParamLayout,
    /// Least-squares residuals e = Rz z + Rp p with weight W: the quadratic cost is Σ eᵀWe.
    residual: Block,
    weight: CscMatrix<f64>,
    /// Linear cost (q0 + G p)ᵀ z.
    lin_z: Vec<f64>,
    lin_p: CscMatrix<f64>,
    slack_quadratic: f64,
    dynamics: Block,
    equality: Block,
    inequality: Block,
    state_rows: Vec<StateRow>,
    row_shift: RowShift,
    /// Condensed only: the Hessian's columns on the predicted states, split into the rows of
    /// the kept variables (G_w) and of the states (G_x), for `FreeGradient`.
    free_gradient: Option<(CscMatrix<f64>, CscMatrix<f64>)>,
}

/// An inequality row bounding one predicted state: sign · x ≤ limit + ε.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateRow {
    /// Index among the inequality rows.
    pub row: usize,
    /// Index into x_1..x_N flattened (N·n_x).
    pub state: usize,
    pub sign: f64,
}

/// The spec's matrices without their zeros, read once: each is copied N times into the stack.
struct SparseModel {
    a: CscMatrix<f64>,
    b: CscMatrix<f64>,
    q: CscMatrix<f64>,
    r: CscMatrix<f64>,
    p: CscMatrix<f64>,
}

impl SparseModel {
    fn new(spec: &MpcSpec) -> Self {
        let csc = |m| csc_from_dense(m, false);
        Self {
            a: csc(&spec.a),
            b: csc(&spec.b),
            q: csc(&spec.q),
            r: csc(&spec.r),
            p: csc(&spec.p),
        }
    }
}

impl Stacked {
    fn build(spec: &MpcSpec, model: &SparseModel) -> Self {
        let (nx, nu, n) = (spec.nx(), spec.nu(), spec.horizon);
        let nt = spec.tracking.as_ref().map_or(0, |t| t.h.nrows());
        let tracking = spec.tracking.is_some();
        let soft = spec.soft();
        let nc = spec.control_horizon;
        let u = 0..nc * nu;
        let x = u.end..u.end + n * nx;
        let xs = x.end..x.end + if tracking { nx } else { 0 };
        let us = xs.end..xs.end + if tracking { nu } else { 0 };
        let slack = soft.then_some(us.end);
        let nz = us.end + usize::from(soft);
        let vars = VarLayout {
            u,
            x,
            xs,
            us,
            slack,
            len: nz,
        };
        let params = ParamLayout::new(nx, nu, n, nt, tracking);
        let np = params.len;
        // Blocked stages reuse the last free move.
        let ucol = |k: usize| vars.u.start + k.min(nc - 1) * nu;
        // x_k for k ≥ 1 is a variable; x_0 is the parameter.
        let xcol = |k: usize| vars.x.start + (k - 1) * nx;

        let mut residual = Rows::default();
        // Block-diagonal, one block per residual block, at that block's rows.
        let mut weight = Triplets::default();
        let mut add_state_residual = |res: &mut Rows, k: usize, w: &CscMatrix<f64>| {
            let r = res.grow(nx);
            if k == 0 {
                res.p.push_identity(r, params.x0.start, nx, 1.0);
            } else {
                res.z.push_identity(r, xcol(k), nx, 1.0);
            }
            if tracking {
                res.z.push_identity(r, vars.xs.start, nx, -1.0);
            } else {
                res.p.push_identity(r, params.x_ref.start, nx, -1.0);
            }
            weight.push_csc(r, r, w, 1.0);
        };
        for k in 0..n {
            add_state_residual(&mut residual, k, &model.q);
        }
        add_state_residual(&mut residual, n, &model.p);
        for k in 0..n {
            let r = residual.grow(nu);
            residual.z.push_identity(r, ucol(k), nu, 1.0);
            if tracking {
                residual.z.push_identity(r, vars.us.start, nu, -1.0);
            } else {
                residual.p.push_identity(r, params.u_ref.start, nu, -1.0);
            }
            weight.push_csc(r, r, &model.r, 1.0);
        }
        if let Some(t) = &spec.tracking {
            let r = residual.grow(nt);
            residual.z.push_dense(r, vars.xs.start, &t.h, 1.0);
            residual.p.push_identity(r, params.y_target.start, nt, -1.0);
            weight.push_dense(r, r, &t.weight, 1.0);
        }
        let n_res = residual.rhs.len();

        let mut lin_z = vec![0.0; nz];
        let mut lin_p = Triplets::default();
        for k in 0..n {
            lin_p.push_identity(ucol(k), params.u_lin.start + k * nu, nu, 1.0);
        }
        if let Some(s) = slack {
            lin_z[s] = spec.soft_linear;
        }

        let mut dynamics = Rows::default();
        for k in 0..n {
            let r = dynamics.grow(nx);
            dynamics.z.push_identity(r, xcol(k + 1), nx, 1.0);
            dynamics.z.push_csc(r, ucol(k), &model.b, -1.0);
            if k == 0 {
                dynamics.p.push_csc(r, params.x0.start, &model.a, 1.0);
            } else {
                dynamics.z.push_csc(r, xcol(k), &model.a, -1.0);
            }
            dynamics
                .p
                .push_identity(r, params.c.start + k * nx, nx, 1.0);
        }

        let mut equality = Rows::default();
        if tracking {
            let r = equality.grow(nx);
            equality.z.push_identity(r, vars.xs.start, nx, 1.0);
            equality.z.push_csc(r, vars.xs.start, &model.a, -1.0);
            equality.z.push_csc(r, vars.us.start, &model.b, -1.0);
            equality.p.push_identity(r, params.c_ss.start, nx, 1.0);
        }
        if spec.terminal == Terminal::Equality {
            let r = equality.grow(nx);
            equality.z.push_identity(r, xcol(n), nx, 1.0);
            if tracking {
                equality.z.push_identity(r, vars.xs.start, nx, -1.0);
            } else {
                equality.p.push_identity(r, params.x_ref.start, nx, 1.0);
            }
        }

        let mut inequality = Rows::default();
        // Returns the (row, sign) of each bound row it adds.
        let bound = |rows: &mut Rows, col: usize, lo: f64, hi: f64, slack: Option<usize>| {
            let mut added = Vec::new();
            for (sign, limit) in [(1.0, hi), (-1.0, -lo)] {
                if limit.is_finite() {
                    let r = rows.grow(1);
                    rows.z.push(r, col, sign);
                    if let Some(s) = slack {
                        rows.z.push(r, s, -1.0);
                    }
                    rows.rhs[r] = limit;
                    added.push((r, sign));
                }
            }
            added
        };
        // (kind, stage, slot) per row for the warm start's shift: kind 0 inputs, 1 states.
        let mut keys = Vec::new();
        let key_rows = |keys: &mut Vec<_>, added: &[(usize, f64)], kind, stage, i| {
            for &(r, sign) in added {
                keys.resize(r + 1, None);
                keys[r] = Some((kind, stage, 2 * i + usize::from(sign < 0.0)));
            }
        };
        for k in 0..nc {
            for i in 0..nu {
                let added = bound(
                    &mut inequality,
                    ucol(k) + i,
                    spec.u_min[i],
                    spec.u_max[i],
                    None,
                );
                key_rows(&mut keys, &added, 0, k, i);
            }
        }
        let mut state_rows = Vec::new();
        for k in 1..=n {
            for i in 0..nx {
                let added = bound(
                    &mut inequality,
                    xcol(k) + i,
                    spec.x_min[i],
                    spec.x_max[i],
                    slack,
                );
                key_rows(&mut keys, &added, 1, k, i);
                state_rows.extend(added.into_iter().map(|(r, sign)| StateRow {
                    row: r,
                    state: (k - 1) * nx + i,
                    sign,
                }));
            }
        }
        // One row of `StageConstraints` on (x at `xc`, u at `uc`); x is None for a hard row.
        let stage_row =
            |rows: &mut Rows, st: &StageConstraints, j: usize, xc: Option<usize>, uc| {
                let r = rows.grow(1);
                rows.z.push_dense(r, uc, &st.gu.rows(j, 1), 1.0);
                if let Some(xc) = xc {
                    rows.z.push_dense(r, xc, &st.gx.rows(j, 1), 1.0);
                    rows.z
                        .push(r, slack.expect("a row with states makes the QP soft"), -1.0);
                }
                rows.rhs[r] = st.g[j];
                r
            };
        if let Some(st) = &spec.stage {
            let (hard, soft_rows) = st.split();
            // Kinds 2 (hard) and 3 (soft) for the warm start's shift, slot = the row's index.
            for k in 0..nc {
                for &j in &hard {
                    let r = stage_row(&mut inequality, st, j, None, ucol(k));
                    keys.resize(r + 1, None);
                    keys[r] = Some((2, k, j));
                }
            }
            for k in 1..=n {
                for &j in &soft_rows {
                    let r = stage_row(&mut inequality, st, j, Some(xcol(k)), ucol(k));
                    keys.resize(r + 1, None);
                    keys[r] = Some((3, k, j));
                }
            }
        }
        if tracking {
            for i in 0..nx {
                bound(
                    &mut inequality,
                    vars.xs.start + i,
                    spec.x_min[i],
                    spec.x_max[i],
                    slack,
                );
            }
            for i in 0..nu {
                bound(
                    &mut inequality,
                    vars.us.start + i,
                    spec.u_min[i],
                    spec.u_max[i],
                    None,
                );
            }
            if let Some(st) = &spec.stage {
                for j in 0..st.g.len() {
                    let xc = st.has_states(j).then_some(vars.xs.start);
                    stage_row(&mut inequality, st, j, xc, vars.us.start);
                }
            }
        }
        if let Some(set) = spec.tracking.as_ref().and_then(|t| t.terminal_set.as_ref()) {
            let m = set.a.nrows();
            let r = inequality.grow(m);
            inequality
                .z
                .push_dense(r, xcol(n), &set.a.columns(0, nx), 1.0);
            // x_s and u_s are adjacent variables, in the set's column order.
            inequality
                .z
                .push_dense(r, vars.xs.start, &set.a.columns(nx, nx + nu), 1.0);
            inequality.rhs[r..r + m].copy_from_slice(set.b.as_slice());
        }
        if let Some(s) = slack {
            let r = inequality.grow(1);
            inequality.z.push(r, s, -1.0);
        }
        keys.resize(inequality.rhs.len(), None);
        let row_shift = RowShift::new(&keys, |kind| if kind % 2 == 0 { nc - 1 } else { n });

        Self {
            vars,
            params,
            residual: residual.finish(nz, np),
            weight: weight.into_csc(n_res, n_res),
            lin_z,
            lin_p: lin_p.into_csc(nz, np),
            slack_quadratic: spec.soft_quadratic,
            dynamics: dynamics.finish(nz, np),
            equality: equality.finish(nz, np),
            inequality: inequality.finish(nz, np),
            state_rows,
            row_shift,
            free_gradient: None,
        }
    }

    /// Substitutes z = T w + T_s s, where w drops the predicted states (they follow from the
    /// dynamics rows, which disappear) and s is the free response, a new parameter block.
    /// Returns the new problem and the state map rows.
    fn condense(
        self,
        spec: &MpcSpec,
        model: &SparseModel,
    ) -> (Self, CscMatrix<f64>, CscMatrix<f64>) {
        let (nx, nu, n) = (spec.nx(), spec.nu(), spec.horizon);
        let old = &self.vars;
        let nw = old.len - old.x.len();
        let mut params = self.params.clone();
        params.free_response = params.len..params.len + n * nx;
        params.len = params.free_response.end;
        let np = params.len;
        let shift = |col: usize| {
            if col >= old.x.end {
                col - old.x.len()
            } else {
                col
            }
        };
        let mut t = Triplets::default();
        let mut tp = Triplets::default();
        for col in (0..old.len).filter(|c| !old.x.contains(c)) {
            t.push(col, shift(col), 1.0);
        }
        tp.push_identity(old.x.start, params.free_response.start, n * nx, 1.0);
        // x_k = s_k + Σ_{j<k} A^{k−1−j} B u_j: the input part by recursion.
        let mut prev_w = CscMatrix::zeros((nx, nw));
        for k in 0..n {
            let free_move = old.u.start + k.min(spec.control_horizon - 1) * nu;
            let mut b_at_move = Triplets::default();
            b_at_move.push_csc(0, free_move, &model.b, 1.0);
            let next_w = sum(&[
                (&matmul(&model.a, &prev_w), 1.0),
                (&b_at_move.into_csc(nx, nw), 1.0),
            ]);
            t.push_csc(old.x.start + k * nx, 0, &next_w, 1.0);
            prev_w = next_w;
        }
        let (t, tp) = (t.into_csc(old.len, nw), tp.into_csc(old.len, np));
        let state_w = select_rows(&t, old.x.clone());
        let state_p = select_rows(&tp, old.x.clone());
        let t_transposed = transpose(&t);
        // q's columns on s are Tᵀ H[:, x] (H the Hessian's residual part before the
        // substitution): kept apart, as H[w, x] s + Γᵀ (H[x, x] s), they cost O(N·n_x²) per
        // solve, where the product Tᵀ H[:, x] is dense (N_c·n_u × N·n_x).
        let rz = &self.residual.z;
        let rz_x = transpose(&select_rows(&transpose(rz), old.x.clone()));
        let h_x = matmul(&transpose(&matmul(&self.weight, rz)), &rz_x);
        let (mut g_w, mut g_x) = (Triplets::default(), Triplets::default());
        for (i, j, v) in entries(&h_x) {
            if old.x.contains(&i) {
                g_x.push(i - old.x.start, j, 2.0 * v);
            } else {
                g_w.push(shift(i), j, 2.0 * v);
            }
        }
        let free_gradient = Some((g_w.into_csc(nw, n * nx), g_x.into_csc(n * nx, n * nx)));
        let mut lin_z = vec![0.0; nw];
        csc_matvec_add(&t_transposed, &self.lin_z, &mut lin_z);
        let vars = VarLayout {
            u: old.u.clone(),
            x: old.u.end..old.u.end,
            xs: shift(old.xs.start)..shift(old.xs.end),
            us: shift(old.us.start)..shift(old.us.end),
            slack: old.slack.map(shift),
            len: nw,
        };
        let condensed = Self {
            vars,
            params,
            residual: self.residual.substitute(&t, &tp, 1.0),
            weight: self.weight,
            lin_z,
            lin_p: matmul(&t_transposed, &widen(self.lin_p, np)),
            slack_quadratic: self.slack_quadratic,
            dynamics: Rows::default().finish(nw, np),
            equality: self.equality.substitute(&t, &tp, -1.0),
            inequality: self.inequality.substitute(&t, &tp, -1.0),
            state_rows: self.state_rows,
            row_shift: self.row_shift,
            free_gradient,
        };
        (condensed, state_w, state_p)
    }

    fn into_qp(
        self,
        form: Form,
        spec: &MpcSpec,
        model: SparseModel,
        state_z: CscMatrix<f64>,
        state_p: CscMatrix<f64>,
    ) -> ParametricQp {
        let (rz, rp) = (&self.residual.z, &self.residual.p);
        let wr_transposed = transpose(&matmul(&self.weight, rz));
        let mut slack_curvature = Triplets::default();
        if let Some(s) = self.vars.slack {
            slack_curvature.push(s, s, 2.0 * self.slack_quadratic);
        }
        let nz = self.vars.len;
        let hessian = sum(&[
            (&matmul(&wr_transposed, rz), 2.0),
            (&slack_curvature.into_csc(nz, nz), 1.0),
        ]);
        let mut f = sum(&[(&matmul(&wr_transposed, rp), 2.0), (&self.lin_p, 1.0)]);
        let free_gradient = self.free_gradient.map(|(g_w, g_x)| {
            let fr = self.params.free_response.clone();
            let mut kept = Triplets::default();
            for (i, j, v) in entries(&f).filter(|(_, j, _)| !fr.contains(j)) {
                kept.push(i, j, v);
            }
            f = kept.into_csc(f.m, f.n);
            FreeGradient {
                g_w,
                g_x,
                b: model.b.clone(),
            }
        });
        let k = matmul(&transpose(rp), &matmul(&self.weight, rp));
        let parts = [&self.dynamics, &self.equality, &self.inequality];
        let n_eq = self.dynamics.rhs.len() + self.equality.rhs.len();
        let n_ineq = self.inequality.rhs.len();
        let a = vstack(&parts.map(|b| &b.z));
        let e = vstack(&parts.map(|b| &b.p));
        let b0: Vec<f64> = parts.iter().flat_map(|b| b.rhs.iter().copied()).collect();
        ParametricQp {
            form,
            vars: self.vars,
            params: self.params,
            nx: spec.nx(),
            nu: spec.nu(),
            horizon: spec.horizon,
            control_horizon: spec.control_horizon,
            a_model: model.a,
            hessian_upper: hessian.to_triu(),
            q0: self.lin_z,
            f,
            k,
            a,
            b0,
            e,
            n_eq,
            n_ineq,
            u_min: spec.u_min.iter().copied().collect(),
            u_max: spec.u_max.iter().copied().collect(),
            state_z,
            state_p,
            state_rows: self.state_rows,
            row_shift: self.row_shift,
            free_gradient,
            input_rows: None,
        }
    }
}

impl ParametricQp {
    /// Stacks `spec` once, in the requested form.
    pub fn build(spec: &MpcSpec, form: Form) -> Result<Self> {
        spec.validate()?;
        let model = SparseModel::new(spec);
        let stacked = Stacked::build(spec, &model);
        let input_rows = InputRows::new(spec)?;
        let mut qp = match form {
            Form::Sparse => {
                let x = stacked.vars.x.clone();
                let mut select = Triplets::default();
                select.push_identity(0, x.start, x.len(), 1.0);
                let select = select.into_csc(x.len(), stacked.vars.len);
                let zero_p = CscMatrix::zeros((x.len(), stacked.params.len));
                stacked.into_qp(form, spec, model, select, zero_p)
            }
            Form::Condensed => {
                let (condensed, sw, sp) = stacked.condense(spec, &model);
                condensed.into_qp(form, spec, model, sw, sp)
            }
        };
        qp.input_rows = input_rows;
        Ok(qp)
    }

    /// Number of decision variables.
    pub fn n_variables(&self) -> usize {
        self.vars.len
    }

    /// Writes the free response s_k = A s_{k−1} + c_{k−1}, s_0 = x0, into its block of the packed
    /// parameters `p` (condensed form; nothing to do for the sparse one).
    pub fn fill_free_response(&self, p: &mut [f64]) {
        let (nx, layout) = (self.nx, &self.params);
        if layout.free_response.is_empty() {
            return;
        }
        let mut x = p[layout.x0.clone()].to_vec();
        let mut next = vec![0.0; nx];
        for k in 0..self.horizon {
            let c = layout.c.start + k * nx;
            next.copy_from_slice(&p[c..c + nx]);
            csc_matvec_add(&self.a_model, &x, &mut next);
            let at = layout.free_response.start + k * nx;
            p[at..at + nx].copy_from_slice(&next);
            std::mem::swap(&mut x, &mut next);
        }
    }

    /// Σ sign·λ per predicted state from the multipliers of the inequality rows.
    pub fn state_multipliers(&self, duals: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; self.horizon * self.nx];
        for r in &self.state_rows {
            out[r.state] += r.sign * duals[r.row];
        }
        out
    }

    /// u_0..u_{N−1} (N·n_u) from the free moves of `z` (blocked stages repeat the last one).
    pub fn expand_inputs(&self, z: &[f64]) -> Vec<f64> {
        let moves = &z[self.vars.u.clone()];
        (0..self.horizon)
            .flat_map(|k| {
                let at = k.min(self.control_horizon - 1) * self.nu;
                moves[at..at + self.nu].iter().copied()
            })
            .collect()
    }

    /// `expand_inputs` inside the input box: an interior-point plan may cross it by the solver's
    /// feasibility tolerance (1e-8 relative, seen on drawn problems), and an actuator limit
    /// admits no such excess. The states stay those of the solver's plan.
    /// The hard stage rows likewise: a stage input outside them is projected onto them (the
    /// exact projection, a QP in n_u variables, solved only where a row is violated).
    pub fn bounded_inputs(&self, z: &[f64]) -> Vec<f64> {
        let mut inputs = self.clamped_to_box(self.expand_inputs(z));
        if let Some(rows) = &self.input_rows {
            rows.repair(&mut inputs);
        }
        inputs
    }

    /// u_0..u_{N−1} all equal to the input nearest 0 inside the bounds (and the hard stage
    /// rows): the plan of last resort.
    pub fn hold_inputs(&self) -> Vec<f64> {
        match &self.input_rows {
            Some(rows) => rows.hold.repeat(self.horizon),
            None => self.clamped_to_box(vec![0.0; self.horizon * self.nu]),
        }
    }

    fn clamped_to_box(&self, mut inputs: Vec<f64>) -> Vec<f64> {
        for (i, u) in inputs.iter_mut().enumerate() {
            *u = u.clamp(self.u_min[i % self.nu], self.u_max[i % self.nu]);
        }
        inputs
    }

    /// The QP's gradient q and right-hand side b at the packed parameters `p`.
    pub fn fill_data(&self, p: &[f64], q: &mut [f64], b: &mut [f64]) {
        q.copy_from_slice(&self.q0);
        csc_matvec_add(&self.f, p, q);
        if let Some(free) = &self.free_gradient {
            let (nx, nu) = (self.nx, self.nu);
            let s = &p[self.params.free_response.clone()];
            csc_matvec_add(&free.g_w, s, q);
            // y = G_x s, then in place λ_k = y_k + Aᵀλ_{k+1}; the move of stage k collects Bᵀλ_k.
            let mut y = vec![0.0; s.len()];
            csc_matvec_add(&free.g_x, s, &mut y);
            for k in (0..self.horizon).rev() {
                let (now, later) = y.split_at_mut((k + 1) * nx);
                let lambda = &mut now[k * nx..];
                if k + 1 < self.horizon {
                    csc_matvec_t_add(&self.a_model, &later[..nx], lambda);
                }
                let at = self.vars.u.start + k.min(self.control_horizon - 1) * nu;
                csc_matvec_t_add(&free.b, lambda, &mut q[at..at + nu]);
            }
        }
        b.copy_from_slice(&self.b0);
        csc_matvec_add(&self.e, p, b);
    }

    /// x_1..x_N (N·n_x) of the plan `z` at the packed parameters `p`: in the condensed form
    /// by the recursion from the free response, O(N·n_x²) where the state map is dense.
    pub fn predicted_states(&self, z: &[f64], p: &[f64], states: &mut [f64]) {
        let Some(free) = &self.free_gradient else {
            states.fill(0.0);
            csc_matvec_add(&self.state_z, z, states);
            csc_matvec_add(&self.state_p, p, states);
            return;
        };
        let (nx, nu) = (self.nx, self.nu);
        // The input part first, x_{k+1} = A x_k + B u_k from x_0 = 0; then the free response.
        for k in 0..self.horizon {
            let (done, rest) = states.split_at_mut(k * nx);
            let next = &mut rest[..nx];
            next.fill(0.0);
            if k > 0 {
                csc_matvec_add(&self.a_model, &done[(k - 1) * nx..], next);
            }
            let at = self.vars.u.start + k.min(self.control_horizon - 1) * nu;
            csc_matvec_add(&free.b, &z[at..at + nu], next);
        }
        for (x, s) in states.iter_mut().zip(&p[self.params.free_response.clone()]) {
            *x += s;
        }
    }

    /// Number of constraint rows (equalities and inequalities).
    pub fn n_constraints(&self) -> usize {
        self.n_eq + self.n_ineq
    }
}

/// The stacked data against the MPC written out stage by stage: for random points (z, p), not
/// only feasible ones, the QP's cost ½zᵀHz + (q0 + F p)ᵀz + pᵀKp, its rows b0 + E p − A z and
/// its state map must equal the cost, the constraint margins and the states computed from the
/// spec directly. A quadratic that agrees at many random points has the same coefficients, so
/// this checks H, q0, F, K, A, b0 and E entry by entry, in both forms.
#[cfg(test)]
mod assembly_tests {
    use super::*;
    use crate::qp::csc::csc_to_dense;

    struct Lcg(u64);

    impl Lcg {
        fn uniform(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }

        fn vector(&mut self, n: usize) -> DVector<f64> {
            DVector::from_fn(n, |_, _| self.uniform())
        }

        /// About a third of the entries exactly zero, as in a sparse model.
        fn sparse(&mut self, r: usize, c: usize) -> DMatrix<f64> {
            DMatrix::from_fn(r, c, |_, _| {
                let v = self.uniform();
                if v.abs() < 0.33 {
                    0.0
                } else {
                    v
                }
            })
        }

        fn psd(&mut self, n: usize, shift: f64) -> DMatrix<f64> {
            let m = self.sparse(n, n);
            &m * m.transpose() + DMatrix::identity(n, n) * shift
        }
    }

    /// (nx, nu, N, N_c, terminal, tracking, terminal set, stage rows)
    type Case = (usize, usize, usize, usize, Terminal, bool, bool, bool);

    fn draw_spec(rng: &mut Lcg, case: Case) -> MpcSpec {
        let (nx, nu, n, nc, terminal, tracking, set, stage) = case;
        let bounds = |rng: &mut Lcg, n: usize| {
            let lo = DVector::from_fn(n, |i, _| {
                if i % 3 == 2 {
                    f64::NEG_INFINITY
                } else {
                    -1.0 + 0.5 * rng.uniform()
                }
            });
            let hi = DVector::from_fn(n, |i, _| {
                if i % 4 == 1 {
                    f64::INFINITY
                } else {
                    1.0 + 0.5 * rng.uniform()
                }
            });
            (lo, hi)
        };
        let (x_min, x_max) = bounds(rng, nx);
        let (u_min, u_max) = bounds(rng, nu);
        let tracking = tracking.then(|| TrackingSpec {
            h: rng.sparse(2, nx),
            weight: rng.psd(2, 0.5),
            terminal_set: set.then(|| TerminalSet {
                a: rng.sparse(3, 2 * nx + nu),
                b: rng.vector(3),
            }),
        });
        MpcSpec {
            a: rng.sparse(nx, nx),
            b: rng.sparse(nx, nu),
            q: rng.psd(nx, 0.0),
            r: rng.psd(nu, 0.1),
            p: rng.psd(nx, 0.0),
            horizon: n,
            control_horizon: nc,
            x_min,
            x_max,
            u_min,
            u_max,
            terminal,
            tracking,
            soft_linear: 10.0 + rng.uniform(),
            soft_quadratic: 2.0 + rng.uniform(),
            // Rows 0 and 1 on the inputs alone (hard), row 2 with states (soft).
            stage: stage.then(|| {
                let mut gx = rng.sparse(3, nx);
                gx.row_mut(0).fill(0.0);
                gx.row_mut(1).fill(0.0);
                gx[(2, 0)] = 1.0;
                let mut gu = rng.sparse(3, nu);
                gu[(0, 0)] = 1.0;
                gu[(1, nu - 1)] = -1.0;
                StageConstraints {
                    gx,
                    gu,
                    g: rng.vector(3),
                }
            }),
        }
    }

    /// A point of the MPC: moves, states x_0..x_N (x_0 = the parameter), x_s, u_s, ε.
    struct Point {
        moves: Vec<DVector<f64>>,
        x: Vec<DVector<f64>>,
        xs: DVector<f64>,
        us: DVector<f64>,
        eps: f64,
    }

    fn input(spec: &MpcSpec, pt: &Point, k: usize) -> DVector<f64> {
        pt.moves[k.min(spec.control_horizon - 1)].clone()
    }

    fn quad(v: &DVector<f64>, w: &DMatrix<f64>) -> f64 {
        v.dot(&(w * v))
    }

    fn cost(spec: &MpcSpec, pt: &Point, prm: &MpcParams) -> f64 {
        let (nx, nu) = (spec.nx(), spec.nu());
        let tracking = spec.tracking.as_ref();
        let x_ref =
            tracking.map_or_else(|| DVector::from_column_slice(&prm.x_ref), |_| pt.xs.clone());
        let u_ref =
            tracking.map_or_else(|| DVector::from_column_slice(&prm.u_ref), |_| pt.us.clone());
        let mut total = spec.soft_linear * pt.eps + spec.soft_quadratic * pt.eps * pt.eps;
        for k in 0..spec.horizon {
            let u = input(spec, pt, k);
            total += quad(&(&pt.x[k] - &x_ref), &spec.q) + quad(&(&u - &u_ref), &spec.r);
            total += u.dot(&DVector::from_column_slice(
                &prm.u_lin[k * nu..(k + 1) * nu],
            ));
        }
        total += quad(&(&pt.x[spec.horizon] - &x_ref), &spec.p);
        if let Some(t) = tracking {
            total += quad(
                &(&t.h * &pt.xs - DVector::from_column_slice(&prm.y_target)),
                &t.weight,
            );
        }
        debug_assert_eq!(x_ref.len(), nx);
        total
    }

    /// b − A z row by row, in the stacking's order (the dynamics rows only in the sparse form).
    fn margins(spec: &MpcSpec, pt: &Point, prm: &MpcParams, form: Form) -> Vec<f64> {
        let (nx, n) = (spec.nx(), spec.horizon);
        let c = |k: usize| DVector::from_column_slice(&prm.c[k * nx..(k + 1) * nx]);
        let mut out = Vec::new();
        if form == Form::Sparse {
            for k in 0..n {
                let next = &spec.a * &pt.x[k] + &spec.b * input(spec, pt, k) + c(k);
                out.extend((next - &pt.x[k + 1]).iter());
            }
        }
        if spec.tracking.is_some() {
            let steady =
                &spec.a * &pt.xs + &spec.b * &pt.us + DVector::from_column_slice(&prm.c_ss);
            out.extend((steady - &pt.xs).iter());
        }
        if spec.terminal == Terminal::Equality {
            let target = if spec.tracking.is_some() {
                pt.xs.clone()
            } else {
                DVector::from_column_slice(&prm.x_ref)
            };
            out.extend((target - &pt.x[n]).iter());
        }
        let bound = |out: &mut Vec<f64>, v: f64, lo: f64, hi: f64, eps: f64| {
            for (sign, limit) in [(1.0, hi), (-1.0, -lo)] {
                if limit.is_finite() {
                    out.push(limit - sign * v + eps);
                }
            }
        };
        let soft = spec.soft();
        let eps = if soft { pt.eps } else { 0.0 };
        for m in &pt.moves {
            for i in 0..spec.nu() {
                bound(&mut out, m[i], spec.u_min[i], spec.u_max[i], 0.0);
            }
        }
        for x in &pt.x[1..] {
            for i in 0..nx {
                bound(&mut out, x[i], spec.x_min[i], spec.x_max[i], eps);
            }
        }
        let stage_margin = |st: &StageConstraints, j: usize, x: &DVector<f64>, u: &DVector<f64>| {
            let soft = st.has_states(j);
            let lhs = (st.gu.row(j) * u)[0] + if soft { (st.gx.row(j) * x)[0] } else { 0.0 };
            st.g[j] - lhs + if soft { eps } else { 0.0 }
        };
        if let Some(st) = &spec.stage {
            let (hard, soft_rows) = st.split();
            for m in &pt.moves {
                out.extend(hard.iter().map(|&j| stage_margin(st, j, &pt.x[0], m)));
            }
            for k in 1..=spec.horizon {
                let u = input(spec, pt, k);
                out.extend(soft_rows.iter().map(|&j| stage_margin(st, j, &pt.x[k], &u)));
            }
        }
        if spec.tracking.is_some() {
            for i in 0..nx {
                bound(&mut out, pt.xs[i], spec.x_min[i], spec.x_max[i], eps);
            }
            for i in 0..spec.nu() {
                bound(&mut out, pt.us[i], spec.u_min[i], spec.u_max[i], 0.0);
            }
            if let Some(st) = &spec.stage {
                out.extend((0..st.g.len()).map(|j| stage_margin(st, j, &pt.xs, &pt.us)));
            }
        }
        if let Some(set) = spec.tracking.as_ref().and_then(|t| t.terminal_set.as_ref()) {
            let stacked: Vec<f64> = pt.x[n]
                .iter()
                .chain(pt.xs.iter())
                .chain(pt.us.iter())
                .copied()
                .collect();
            out.extend((&set.b - &set.a * DVector::from_vec(stacked)).iter());
        }
        if soft {
            out.push(pt.eps);
        }
        out
    }

    fn draw_point(rng: &mut Lcg, spec: &MpcSpec, prm: &MpcParams, form: Form) -> Point {
        let (nx, nu) = (spec.nx(), spec.nu());
        let moves: Vec<_> = (0..spec.control_horizon).map(|_| rng.vector(nu)).collect();
        let mut x = vec![DVector::from_column_slice(&prm.x0)];
        for k in 0..spec.horizon {
            x.push(match form {
                Form::Sparse => rng.vector(nx),
                Form::Condensed => {
                    let u = moves[k.min(spec.control_horizon - 1)].clone();
                    &spec.a * &x[k]
                        + &spec.b * u
                        + DVector::from_column_slice(&prm.c[k * nx..(k + 1) * nx])
                }
            });
        }
        let tracking = spec.tracking.is_some();
        Point {
            moves,
            x,
            xs: if tracking {
                rng.vector(nx)
            } else {
                DVector::zeros(0)
            },
            us: if tracking {
                rng.vector(nu)
            } else {
                DVector::zeros(0)
            },
            eps: rng.uniform().abs(),
        }
    }

    fn decision_vector(qp: &ParametricQp, pt: &Point) -> Vec<f64> {
        let mut z: Vec<f64> = pt.moves.iter().flat_map(|m| m.iter().copied()).collect();
        if qp.form == Form::Sparse {
            z.extend(pt.x[1..].iter().flat_map(|x| x.iter().copied()));
        }
        z.extend(pt.xs.iter().chain(pt.us.iter()));
        if qp.vars.slack.is_some() {
            z.push(pt.eps);
        }
        assert_eq!(z.len(), qp.vars.len);
        z
    }

    fn check(case: Case, seed: u64) {
        let mut rng = Lcg(seed);
        let spec = draw_spec(&mut rng, case);
        let (nx, nu, n) = (spec.nx(), spec.nu(), spec.horizon);
        let nt = spec.tracking.as_ref().map_or(0, |t| t.h.nrows());
        for form in [Form::Sparse, Form::Condensed] {
            let qp = ParametricQp::build(&spec, form).unwrap();
            let upper = csc_to_dense(&qp.hessian_upper);
            let hessian = &upper + upper.transpose() - DMatrix::from_diagonal(&upper.diagonal());
            for _ in 0..4 {
                let prm = MpcParams {
                    x0: rng.vector(nx).as_slice().to_vec(),
                    x_ref: rng.vector(nx).as_slice().to_vec(),
                    u_ref: rng.vector(nu).as_slice().to_vec(),
                    c: rng.vector(n * nx).as_slice().to_vec(),
                    u_lin: rng.vector(n * nu).as_slice().to_vec(),
                    y_target: rng.vector(nt).as_slice().to_vec(),
                    c_ss: if spec.tracking.is_some() {
                        rng.vector(nx).as_slice().to_vec()
                    } else {
                        Vec::new()
                    },
                };
                let mut p = vec![0.0; qp.params.len];
                prm.pack_into(&qp.params, &mut p).unwrap();
                qp.fill_free_response(&mut p);
                let pt = draw_point(&mut rng, &spec, &prm, form);
                let z = decision_vector(&qp, &pt);
                let (mut q, mut b) = (vec![0.0; z.len()], vec![0.0; qp.n_constraints()]);
                qp.fill_data(&p, &mut q, &mut b);
                let zv = DVector::from_column_slice(&z);
                let mut kp = vec![0.0; p.len()];
                csc_matvec_add(&qp.k, &p, &mut kp);
                let qp_cost = 0.5 * quad(&zv, &hessian)
                    + zv.dot(&DVector::from_column_slice(&q))
                    + kp.iter().zip(&p).map(|(a, b)| a * b).sum::<f64>();
                let want = cost(&spec, &pt, &prm);
                assert!(
                    (qp_cost - want).abs() < 1e-10 * want.abs().max(1.0),
                    "{case:?} {form:?}: cost {qp_cost} vs {want}"
                );
                let mut az = vec![0.0; b.len()];
                csc_matvec_add(&qp.a, &z, &mut az);
                let got: Vec<f64> = b.iter().zip(&az).map(|(b, a)| b - a).collect();
                let want = margins(&spec, &pt, &prm, form);
                assert_eq!(got.len(), want.len(), "{case:?} {form:?}: rows");
                assert!(
                    crate::qp::max_abs_diff(&got, &want) < 1e-12,
                    "{case:?} {form:?}: rows"
                );
                let mut states = vec![0.0; n * nx];
                csc_matvec_add(&qp.state_z, &z, &mut states);
                csc_matvec_add(&qp.state_p, &p, &mut states);
                let want: Vec<f64> = pt.x[1..].iter().flat_map(|x| x.iter().copied()).collect();
                assert!(
                    crate::qp::max_abs_diff(&states, &want) < 1e-12,
                    "{case:?} {form:?}: states"
                );
                qp.predicted_states(&z, &p, &mut states);
                assert!(
                    crate::qp::max_abs_diff(&states, &want) < 1e-12,
                    "{case:?} {form:?}: predicted states"
                );
            }
        }
    }

    #[test]
    fn stacked_data_equal_the_mpc_written_out() {
        let cases: [Case; 9] = [
            (3, 2, 4, 4, Terminal::Free, false, false, false),
            (4, 2, 5, 2, Terminal::Free, false, false, false),
            (3, 1, 4, 3, Terminal::Equality, false, false, false),
            (3, 2, 5, 5, Terminal::Free, true, false, false),
            (4, 2, 6, 3, Terminal::Free, true, true, false),
            (2, 2, 3, 1, Terminal::Equality, true, false, false),
            (3, 2, 4, 4, Terminal::Free, false, false, true),
            (4, 2, 5, 2, Terminal::Free, false, false, true),
            (4, 2, 6, 3, Terminal::Free, true, true, true),
        ];
        for (seed, case) in cases.into_iter().enumerate() {
            check(case, 17 + seed as u64);
        }
    }
}
