//! The MPC problem description and its stacking into a parametric QP (sparse or condensed).

use super::csc::{csc_from_dense, csc_matvec_add};
use crate::error::{ensure_finite, HdmpcError, Result};
use crate::linalg::{ensure_shape, ensure_square, ensure_symmetric_pd, ensure_symmetric_psd};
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
}

/// Set-up builds dense blocks of (N·(n_x + n_u))² entries: beyond this horizon memory, not the
/// controller, would be the limit.
pub const MAX_HORIZON: usize = 1000;

fn ensure_len(arg: &'static str, v: &DVector<f64>, n: usize) -> Result<()> {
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

fn ensure_bounds(names: [&'static str; 2], lo: &DVector<f64>, hi: &DVector<f64>) -> Result<()> {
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
        ensure_symmetric_psd("q", &self.q)?;
        ensure_symmetric_psd("p", &self.p)?;
        ensure_symmetric_pd("r", &self.r)?;
        if !(self.soft_linear.is_finite() && self.soft_linear > 0.0) {
            return Err(HdmpcError::invalid("soft_penalty", "a finite penalty > 0"));
        }
        if !(self.soft_quadratic.is_finite() && self.soft_quadratic >= 0.0) {
            return Err(HdmpcError::invalid("soft_quadratic", "a finite weight ≥ 0"));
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
#[derive(Clone, Debug)]
pub struct ParametricQp {
    pub form: Form,
    pub vars: VarLayout,
    pub params: ParamLayout,
    pub nx: usize,
    pub nu: usize,
    pub horizon: usize,
    pub control_horizon: usize,
    /// The model's A, for the free response of the condensed form.
    pub a_model: DMatrix<f64>,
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
}

/// Where each inequality row goes when the plan moves on by one sample: the warm start of the
/// active-set solver. A bound active at stage k is expected at stage k − 1 next sample, and one
/// at the last stage at both (the shifted plan repeats its last move); rows without a stage (the
/// slack's sign, the steady-state bounds) stay.
#[derive(Clone, Debug, Default)]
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

/// Rows of the stacked problem in the sparse variable space, each an affine map of (z, p).
struct Rows {
    z: DMatrix<f64>,
    p: DMatrix<f64>,
    rhs: DVector<f64>,
    /// Rows in use; the matrices hold spare zero rows so that growing row by row stays linear.
    len: usize,
}

impl Rows {
    fn new(nz: usize, np: usize) -> Self {
        Self {
            z: DMatrix::zeros(0, nz),
            p: DMatrix::zeros(0, np),
            rhs: DVector::zeros(0),
            len: 0,
        }
    }

    /// Appends `count` zero rows and returns their first index.
    fn grow(&mut self, count: usize) -> usize {
        let at = self.len;
        self.len += count;
        if self.len > self.z.nrows() {
            self.reserve(self.len.max(2 * self.z.nrows()));
        }
        at
    }

    fn reserve(&mut self, rows: usize) {
        let (nz, np) = (self.z.ncols(), self.p.ncols());
        self.z = std::mem::replace(&mut self.z, DMatrix::zeros(0, 0)).resize(rows, nz, 0.0);
        self.p = std::mem::replace(&mut self.p, DMatrix::zeros(0, 0)).resize(rows, np, 0.0);
        self.rhs = std::mem::replace(&mut self.rhs, DVector::zeros(0)).resize_vertically(rows, 0.0);
    }

    /// Drops the spare rows.
    fn finish(mut self) -> Self {
        self.reserve(self.len);
        self
    }
}

fn set_block(m: &mut DMatrix<f64>, row: usize, col: usize, block: &DMatrix<f64>) {
    m.view_mut((row, col), block.shape()).copy_from(block);
}

fn block_diag(blocks: &[DMatrix<f64>]) -> DMatrix<f64> {
    let n = blocks.iter().map(|b| b.nrows()).sum();
    let mut out = DMatrix::zeros(n, n);
    let mut at = 0;
    for b in blocks {
        set_block(&mut out, at, at, b);
        at += b.nrows();
    }
    out
}

struct Stacked {
    vars: VarLayout,
    params: ParamLayout,
    /// Least-squares residuals e = Rz z + Rp p with weight W: the quadratic cost is Σ eᵀWe.
    residual: Rows,
    weight: DMatrix<f64>,
    /// Linear cost (q0 + G p)ᵀ z.
    lin_z: DVector<f64>,
    lin_p: DMatrix<f64>,
    slack_quadratic: f64,
    dynamics: Rows,
    equality: Rows,
    inequality: Rows,
    state_rows: Vec<StateRow>,
    row_shift: RowShift,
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

impl Stacked {
    fn build(spec: &MpcSpec) -> Self {
        let (nx, nu, n) = (spec.nx(), spec.nu(), spec.horizon);
        let nt = spec.tracking.as_ref().map_or(0, |t| t.h.nrows());
        let tracking = spec.tracking.is_some();
        let soft = spec
            .x_min
            .iter()
            .chain(spec.x_max.iter())
            .any(|v| v.is_finite());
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
        let id_x = DMatrix::<f64>::identity(nx, nx);
        let id_u = DMatrix::<f64>::identity(nu, nu);
        // Blocked stages reuse the last free move.
        let ucol = |k: usize| vars.u.start + k.min(nc - 1) * nu;
        // x_k for k ≥ 1 is a variable; x_0 is the parameter.
        let xcol = |k: usize| vars.x.start + (k - 1) * nx;

        let mut residual = Rows::new(nz, np);
        let mut weights = Vec::new();
        let mut add_state_residual = |res: &mut Rows, k: usize, w: &DMatrix<f64>| {
            let r = res.grow(nx);
            if k == 0 {
                set_block(&mut res.p, r, params.x0.start, &id_x);
            } else {
                set_block(&mut res.z, r, xcol(k), &id_x);
            }
            if tracking {
                set_block(&mut res.z, r, vars.xs.start, &(-&id_x));
            } else {
                set_block(&mut res.p, r, params.x_ref.start, &(-&id_x));
            }
            weights.push(w.clone());
        };
        for k in 0..n {
            add_state_residual(&mut residual, k, &spec.q);
        }
        add_state_residual(&mut residual, n, &spec.p);
        for k in 0..n {
            let r = residual.grow(nu);
            set_block(&mut residual.z, r, ucol(k), &id_u);
            if tracking {
                set_block(&mut residual.z, r, vars.us.start, &(-&id_u));
            } else {
                set_block(&mut residual.p, r, params.u_ref.start, &(-&id_u));
            }
            weights.push(spec.r.clone());
        }
        if let Some(t) = &spec.tracking {
            let r = residual.grow(nt);
            set_block(&mut residual.z, r, vars.xs.start, &t.h);
            set_block(
                &mut residual.p,
                r,
                params.y_target.start,
                &(-DMatrix::<f64>::identity(nt, nt)),
            );
            weights.push(t.weight.clone());
        }

        let mut lin_z = DVector::zeros(nz);
        let mut lin_p = DMatrix::zeros(nz, np);
        for k in 0..n {
            set_block(
                &mut lin_p,
                ucol(k),
                params.u_lin.start + k * nu,
                &DMatrix::identity(nu, nu),
            );
        }
        if let Some(s) = slack {
            lin_z[s] = spec.soft_linear;
        }

        let mut dynamics = Rows::new(nz, np);
        for k in 0..n {
            let r = dynamics.grow(nx);
            set_block(&mut dynamics.z, r, xcol(k + 1), &id_x);
            set_block(&mut dynamics.z, r, ucol(k), &(-&spec.b));
            if k == 0 {
                set_block(&mut dynamics.p, r, params.x0.start, &spec.a);
            } else {
                set_block(&mut dynamics.z, r, xcol(k), &(-&spec.a));
            }
            set_block(&mut dynamics.p, r, params.c.start + k * nx, &id_x);
        }

        let mut equality = Rows::new(nz, np);
        if tracking {
            let r = equality.grow(nx);
            set_block(&mut equality.z, r, vars.xs.start, &(&id_x - &spec.a));
            set_block(&mut equality.z, r, vars.us.start, &(-&spec.b));
            set_block(&mut equality.p, r, params.c_ss.start, &id_x);
        }
        if spec.terminal == Terminal::Equality {
            let r = equality.grow(nx);
            set_block(&mut equality.z, r, xcol(n), &id_x);
            if tracking {
                set_block(&mut equality.z, r, vars.xs.start, &(-&id_x));
            } else {
                set_block(&mut equality.p, r, params.x_ref.start, &id_x);
            }
        }

        let mut inequality = Rows::new(nz, np);
        // Returns the (row, sign) of each bound row it adds.
        let bound = |rows: &mut Rows, col: usize, lo: f64, hi: f64, slack: Option<usize>| {
            let mut added = Vec::new();
            for (sign, limit) in [(1.0, hi), (-1.0, -lo)] {
                if limit.is_finite() {
                    let r = rows.grow(1);
                    rows.z[(r, col)] = sign;
                    if let Some(s) = slack {
                        rows.z[(r, s)] = -1.0;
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
        }
        if let Some(set) = spec.tracking.as_ref().and_then(|t| t.terminal_set.as_ref()) {
            let m = set.a.nrows();
            let r = inequality.grow(m);
            set_block(
                &mut inequality.z,
                r,
                xcol(n),
                &set.a.columns(0, nx).into_owned(),
            );
            // x_s and u_s are adjacent variables, in the set's column order.
            set_block(
                &mut inequality.z,
                r,
                vars.xs.start,
                &set.a.columns(nx, nx + nu).into_owned(),
            );
            inequality.rhs.rows_mut(r, m).copy_from(&set.b);
        }
        if let Some(s) = slack {
            let r = inequality.grow(1);
            inequality.z[(r, s)] = -1.0;
        }
        keys.resize(inequality.len, None);
        let row_shift = RowShift::new(&keys, |kind| if kind == 0 { nc - 1 } else { n });

        Self {
            vars,
            params,
            residual: residual.finish(),
            weight: block_diag(&weights),
            lin_z,
            lin_p,
            slack_quadratic: spec.soft_quadratic,
            dynamics: dynamics.finish(),
            equality: equality.finish(),
            inequality: inequality.finish(),
            state_rows,
            row_shift,
        }
    }

    /// Substitutes z = T w + T_s s, where w drops the predicted states (they follow from the
    /// dynamics rows, which disappear) and s is the free response, a new parameter block.
    /// Returns the new problem and the state map rows.
    fn condense(self, spec: &MpcSpec) -> (Self, DMatrix<f64>, DMatrix<f64>) {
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
        let mut t = DMatrix::zeros(old.len, nw);
        let mut tp = DMatrix::zeros(old.len, np);
        for col in (0..old.len).filter(|c| !old.x.contains(c)) {
            t[(col, shift(col))] = 1.0;
        }
        set_block(
            &mut tp,
            old.x.start,
            params.free_response.start,
            &DMatrix::identity(n * nx, n * nx),
        );
        // x_k = s_k + Σ_{j<k} A^{k−1−j} B u_j: the input part by recursion.
        let mut prev_w = DMatrix::zeros(nx, nw);
        for k in 0..n {
            let mut next_w = &spec.a * &prev_w;
            let free_move = old.u.start + k.min(spec.control_horizon - 1) * nu;
            let mut u_block = next_w.view_mut((0, free_move), (nx, nu));
            u_block += &spec.b;
            set_block(&mut t, old.x.start + k * nx, 0, &next_w);
            prev_w = next_w;
        }
        let widen = |rows: Rows| Rows {
            p: rows.p.resize_horizontally(np, 0.0),
            ..rows
        };
        let (residual, equality, inequality) = (
            widen(self.residual),
            widen(self.equality),
            widen(self.inequality),
        );
        let substitute = |rows: Rows| Rows {
            p: &rows.p + &rows.z * &tp,
            z: &rows.z * &t,
            rhs: rows.rhs,
            len: rows.len,
        };
        let negate_p = |rows: Rows| Rows { p: -rows.p, ..rows };
        // Constraint rows read A z ≤ rhs + E p: moving A T_s s to the right flips its sign.
        let substitute_constraint = |rows: Rows| negate_p(substitute(negate_p(rows)));
        let state_w = t.rows(old.x.start, old.x.len()).into_owned();
        let state_p = tp.rows(old.x.start, old.x.len()).into_owned();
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
            residual: substitute(residual),
            weight: self.weight,
            lin_z: t.transpose() * &self.lin_z,
            lin_p: t.transpose() * self.lin_p.resize_horizontally(np, 0.0),
            slack_quadratic: self.slack_quadratic,
            dynamics: Rows::new(nw, np),
            equality: substitute_constraint(equality),
            inequality: substitute_constraint(inequality),
            state_rows: self.state_rows,
            row_shift: self.row_shift,
        };
        (condensed, state_w, state_p)
    }

    fn into_qp(
        self,
        form: Form,
        spec: &MpcSpec,
        state_z: DMatrix<f64>,
        state_p: DMatrix<f64>,
    ) -> ParametricQp {
        let wr = &self.weight * &self.residual.z;
        let mut hessian = self.residual.z.transpose() * &wr * 2.0;
        if let Some(s) = self.vars.slack {
            hessian[(s, s)] += 2.0 * self.slack_quadratic;
        }
        let f = wr.transpose() * &self.residual.p * 2.0 + &self.lin_p;
        let k = self.residual.p.transpose() * &self.weight * &self.residual.p;
        let eq_rows = self.dynamics.z.nrows() + self.equality.z.nrows();
        let n_ineq = self.inequality.z.nrows();
        let stack = |parts: [&DMatrix<f64>; 3]| {
            let cols = parts[0].ncols();
            let mut out = DMatrix::zeros(eq_rows + n_ineq, cols);
            let mut at = 0;
            for m in parts {
                set_block(&mut out, at, 0, m);
                at += m.nrows();
            }
            out
        };
        let a = stack([&self.dynamics.z, &self.equality.z, &self.inequality.z]);
        let e = stack([&self.dynamics.p, &self.equality.p, &self.inequality.p]);
        let b0: Vec<f64> = self
            .dynamics
            .rhs
            .iter()
            .chain(self.equality.rhs.iter())
            .chain(self.inequality.rhs.iter())
            .copied()
            .collect();
        ParametricQp {
            form,
            vars: self.vars,
            params: self.params,
            nx: spec.nx(),
            nu: spec.nu(),
            horizon: spec.horizon,
            control_horizon: spec.control_horizon,
            a_model: spec.a.clone(),
            hessian_upper: csc_from_dense(&hessian, true),
            q0: self.lin_z.iter().copied().collect(),
            f: csc_from_dense(&f, false),
            k: csc_from_dense(&k, false),
            a: csc_from_dense(&a, false),
            b0,
            e: csc_from_dense(&e, false),
            n_eq: eq_rows,
            n_ineq,
            u_min: spec.u_min.iter().copied().collect(),
            u_max: spec.u_max.iter().copied().collect(),
            state_z: csc_from_dense(&state_z, false),
            state_p: csc_from_dense(&state_p, false),
            state_rows: self.state_rows,
            row_shift: self.row_shift,
        }
    }
}

impl ParametricQp {
    /// Stacks `spec` once, in the requested form.
    pub fn build(spec: &MpcSpec, form: Form) -> Result<Self> {
        spec.validate()?;
        let stacked = Stacked::build(spec);
        Ok(match form {
            Form::Sparse => {
                let nz = stacked.vars.len;
                let x = stacked.vars.x.clone();
                let mut select = DMatrix::zeros(x.len(), nz);
                for (row, col) in x.enumerate() {
                    select[(row, col)] = 1.0;
                }
                let zero_p = DMatrix::zeros(select.nrows(), stacked.params.len);
                stacked.into_qp(form, spec, select, zero_p)
            }
            Form::Condensed => {
                let (condensed, sw, sp) = stacked.condense(spec);
                condensed.into_qp(form, spec, sw, sp)
            }
        })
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
            for (i, v) in next.iter_mut().enumerate() {
                *v = p[layout.c.start + k * nx + i]
                    + (0..nx).map(|j| self.a_model[(i, j)] * x[j]).sum::<f64>();
            }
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
    pub fn bounded_inputs(&self, z: &[f64]) -> Vec<f64> {
        self.clamped_to_box(self.expand_inputs(z))
    }

    /// u_0..u_{N−1} all equal to the input nearest 0 inside the bounds: the plan of last resort.
    pub fn hold_inputs(&self) -> Vec<f64> {
        self.clamped_to_box(vec![0.0; self.horizon * self.nu])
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
        b.copy_from_slice(&self.b0);
        csc_matvec_add(&self.e, p, b);
    }

    /// Number of constraint rows (equalities and inequalities).
    pub fn n_constraints(&self) -> usize {
        self.n_eq + self.n_ineq
    }
}
