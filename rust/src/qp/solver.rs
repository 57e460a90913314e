//! A Clarabel solver that lives as long as its controller: built once, updated in place.

use super::active_set::{ActiveSetQp, StageRows};
use super::csc::{csc_to_dense, entries};
use super::problem::{Form, MpcParams, MpcSpec, ParametricQp};
use super::riccati::RiccatiIpm;
use crate::error::{HdmpcError, Result};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus, SupportedConeT, ZeroConeT,
};
use nalgebra::DMatrix;
use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::sync::Arc;
use std::time::Instant;

/// Which algorithm solves the QP.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// Clarabel's interior-point method: any convex QP, sparse or condensed.
    Clarabel,
    /// The dense dual active-set method of `active_set` (DAQP's): needs a positive
    /// definite Hessian, fastest on the small condensed QPs of MPC.
    ActiveSet,
    /// The structured interior-point method of `riccati`: sparse form only (no terminal
    /// equality, no tracking); its cost grows linearly with the horizon.
    Riccati,
    /// `QpSolver::build` picks form and engine by the measured table (see there); on a form
    /// already stacked, the active set for the condensed form and the Riccati method for the
    /// sparse one up to AUTO_RICCATI_MAX_STATES states, Clarabel where they do not apply.
    Auto,
}

/// The warm-started active set (condensed) against the Riccati method (sparse), measured in
/// benches/README.md (2026-12-17): 1.8–5× faster up to 801 variables, 1.1–1.5× at 1001
/// (four-tank N = 500, agent N = 1000), 1.2× at 1201 (N = 600), level at 1601 (N = 800). The condensed form's set-up
/// grows as N² (1201 variables: seconds and ~400 MB, against 0.1 s for the sparse form), so the
/// limit sits where the Riccati method is within 1.25× of it. Applies where the Riccati method
/// is the alternative.
pub const AUTO_ACTIVE_SET_MAX_VARIABLES: usize = 1100;

/// Where the alternative is Clarabel (more than AUTO_RICCATI_MAX_STATES states), the range the
/// 2026-12-16 table measured (the tank ring's condensed QP at M = 32, 320 variables); beyond
/// it the condensed form of a wide model is not measured against Clarabel's sparse one.
pub const AUTO_ACTIVE_SET_MAX_VARIABLES_MANY_STATES: usize = 350;

/// The Riccati method factorises dense n_x × n_x stage blocks, O(N·n_x³) per iteration, where
/// Clarabel's sparse LDLᵀ follows the model's sparsity. On the tank ring (benches/README.md,
/// N = 10) Riccati is 1.4× faster at n_x = 16, level at 20, 1.5× slower at 24, 4× at 50 and
/// 70× at 200: "auto" takes it up to this many states.
pub const AUTO_RICCATI_MAX_STATES: usize = 20;

/// The backend "auto" gives a sparse-form QP.
fn auto_sparse_backend(qp: &ParametricQp) -> Backend {
    if qp.nx <= AUTO_RICCATI_MAX_STATES {
        Backend::Riccati
    } else {
        Backend::Clarabel
    }
}

/// The condensed form's state-bound rows as the active set's recursion sees them: x_1's input
/// part is B u_0, so B is read off the state map's first block row.
fn stage_rows(qp: &ParametricQp) -> Option<StageRows> {
    let (nx, nu) = (qp.nx, qp.nu);
    if qp.form != Form::Condensed || qp.state_rows.is_empty() || nu == 0 || qp.horizon == 0 {
        return None;
    }
    let u0 = qp.vars.u.start;
    let mut b = DMatrix::zeros(nx, nu);
    for (i, j, v) in entries(&qp.state_z) {
        if i < nx && (u0..u0 + nu).contains(&j) {
            b[(i, j - u0)] += v;
        }
    }
    let inputs = (0..qp.horizon)
        .flat_map(|k| {
            let at = u0 + k.min(qp.control_horizon - 1) * nu;
            at..at + nu
        })
        .collect();
    Some(StageRows {
        a: csc_to_dense(&qp.a_model),
        b,
        inputs,
        slack: qp.vars.slack,
        rows: qp
            .state_rows
            .iter()
            .map(|r| (r.row, r.state, r.sign))
            .collect(),
    })
}

/// Solver settings hdmpc exposes; the rest keep Clarabel's defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct SolverOptions {
    pub backend: Backend,
    pub max_iter: u32,
    /// Used for the absolute and relative gap and the feasibility tolerance.
    pub tolerance: f64,
    pub equilibrate: bool,
    /// Clarabel's KKT iterative refinement: robust on ill-conditioned KKT systems, and ~40 % of
    /// the solve time on the small four-tank QPs (measured, benches/README.md).
    pub iterative_refinement: bool,
    /// The active-set solver starts from the last solve's active set (shifted by one stage when
    /// the initial state moved); off, every solve starts from the unconstrained minimiser.
    pub warm_start: bool,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            backend: Backend::Clarabel,
            max_iter: 100,
            tolerance: 1e-8,
            equilibrate: true,
            iterative_refinement: true,
            warm_start: true,
        }
    }
}

impl SolverOptions {
    pub(crate) fn settings(&self) -> Result<DefaultSettings<f64>> {
        if self.max_iter == 0 {
            return Err(HdmpcError::invalid("max_iter", "at least 1 iteration"));
        }
        if !(self.tolerance.is_finite() && self.tolerance > 0.0 && self.tolerance < 1.0) {
            return Err(HdmpcError::invalid("tolerance", "a tolerance in (0, 1)"));
        }
        DefaultSettingsBuilder::default()
            .verbose(false)
            // Updating data in place is refused while presolve is on.
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(self.max_iter)
            .tol_gap_abs(self.tolerance)
            .tol_gap_rel(self.tolerance)
            .tol_feas(self.tolerance)
            .equilibrate_enable(self.equilibrate)
            .iterative_refinement_enable(self.iterative_refinement)
            .build()
            .map_err(|e| HdmpcError::Solver(e.to_string()))
    }
}

/// Outcome of one solve, in the solver's words reduced to what a controller acts on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpStatus {
    Solved,
    AlmostSolved,
    Infeasible,
    MaxIterations,
    Failed,
}

impl QpStatus {
    pub(crate) fn from_clarabel(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Solved => Self::Solved,
            SolverStatus::AlmostSolved => Self::AlmostSolved,
            SolverStatus::PrimalInfeasible
            | SolverStatus::AlmostPrimalInfeasible
            | SolverStatus::DualInfeasible
            | SolverStatus::AlmostDualInfeasible => Self::Infeasible,
            SolverStatus::MaxIterations | SolverStatus::MaxTime => Self::MaxIterations,
            _ => Self::Failed,
        }
    }

    /// Whether the primal solution may be applied.
    pub fn is_usable(self) -> bool {
        matches!(self, Self::Solved | Self::AlmostSolved)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Solved => "solved",
            Self::AlmostSolved => "almost_solved",
            Self::Infeasible => "infeasible",
            Self::MaxIterations => "max_iterations",
            Self::Failed => "failed",
        }
    }
}

/// Result of one MPC solve; `inputs` is u_0..u_{N−1} flattened (N·nu), `states` x_1..x_N (N·nx).
#[derive(Clone, Debug, PartialEq)]
pub struct MpcSolution {
    pub status: QpStatus,
    pub iterations: u32,
    /// Wall time inside the solver (Clarabel's update and solve, or the active-set solve), s.
    pub solve_time_s: f64,
    /// The MPC cost of the returned plan, including terms that do not depend on it.
    pub objective: f64,
    pub inputs: Vec<f64>,
    pub states: Vec<f64>,
    /// Artificial steady state (x_s, u_s) when tracking; empty otherwise.
    pub x_s: Vec<f64>,
    pub u_s: Vec<f64>,
    /// Largest state-bound violation the plan accepts (0 when the state bounds hold).
    pub slack: f64,
    /// ∂(optimal cost)/∂x_k through the state bounds: Σ sign·λ over the bound rows of each
    /// predicted state, x_1..x_N flattened (N·n_x); 0 where no bound is active.
    pub state_multipliers: Vec<f64>,
    /// The solve gave no usable plan: `inputs`/`states` are the previous plan shifted by one
    /// sample (last input repeated), or the input closest to 0 within its bounds at the start.
    pub fallback: bool,
    /// The active-set solver's warm start failed and it solved again from cold.
    pub cold_restart: bool,
}

/// A plan whose slack exceeds this (in the state's units) counts as a soft-constraint event.
pub const SOFT_VIOLATION_TOL: f64 = 1e-6;

impl MpcSolution {
    pub fn violates_soft_bounds(&self) -> bool {
        !self.fallback && self.slack > SOFT_VIOLATION_TOL
    }
}

struct DenseEngine {
    solver: ActiveSetQp,
    hessian: Arc<DMatrix<f64>>,
    warm_start: bool,
    /// Active rows of the last usable solve, empty after a failure or a reset.
    last_active: Vec<usize>,
    warm: Vec<usize>,
}

enum Engine {
    Clarabel(Box<DefaultSolver<f64>>),
    ActiveSet(Box<DenseEngine>),
    Riccati(Box<RiccatiIpm>),
}

/// The raw outcome of one engine solve, before it is mapped back to MPC quantities.
struct EngineResult {
    z: Vec<f64>,
    /// Multiplier of every inequality row (λ ≥ 0 for A z ≤ b).
    duals: Vec<f64>,
    status: QpStatus,
    iterations: u32,
    objective: f64,
    cold_restart: bool,
}

impl Engine {
    fn new(qp: &ParametricQp, options: &SolverOptions) -> Result<Self> {
        let with = |backend: Backend| {
            Self::new(
                qp,
                &SolverOptions {
                    backend,
                    ..options.clone()
                },
            )
        };
        match options.backend {
            Backend::Auto => match qp.form {
                Form::Condensed => with(Backend::ActiveSet),
                Form::Sparse => with(auto_sparse_backend(qp)),
            }
            .or_else(|_| with(Backend::Clarabel)),
            Backend::Riccati => {
                options.settings()?;
                let ipm = RiccatiIpm::new(qp, options.max_iter, options.tolerance)?;
                Ok(Self::Riccati(Box::new(ipm)))
            }
            Backend::Clarabel => {
                let cones: [SupportedConeT<f64>; 2] =
                    [ZeroConeT(qp.n_eq), NonnegativeConeT(qp.n_ineq)];
                let solver = DefaultSolver::new(
                    &qp.hessian_upper,
                    &qp.q0,
                    &qp.a,
                    &qp.b0,
                    &cones,
                    options.settings()?,
                )
                .map_err(|e| HdmpcError::Solver(e.to_string()))?;
                Ok(Self::Clarabel(Box::new(solver)))
            }
            Backend::ActiveSet => {
                options.settings()?;
                let upper = csc_to_dense(&qp.hessian_upper);
                let hessian =
                    &upper + upper.transpose() - DMatrix::from_diagonal(&upper.diagonal());
                let a = csc_to_dense(&qp.a);
                let a_eq = a.rows(0, qp.n_eq).into_owned();
                let a_in = a.rows(qp.n_eq, qp.n_ineq).into_owned();
                // The dual method adds or drops one row per iteration: allow every row twice.
                let cap = (2 * (qp.n_eq + qp.n_ineq)).max(options.max_iter as usize) as u32;
                let mut solver = ActiveSetQp::new(hessian.clone(), a_eq, a_in, cap).map_err(|e| match e {
                    HdmpcError::InvalidValue { .. } => HdmpcError::invalid(
                        "solver",
                        "'clarabel' for this problem: the active-set solver needs a positive definite \
                         Hessian (the artificial steady state of a tracking MPC makes it singular)",
                    ),
                    other => other,
                })?;
                if let Some(rows) = stage_rows(qp) {
                    solver.price_by_stages(&rows)?;
                }
                Ok(Self::ActiveSet(Box::new(DenseEngine {
                    solver,
                    hessian: Arc::new(hessian),
                    warm_start: options.warm_start,
                    last_active: Vec::new(),
                    warm: Vec::new(),
                })))
            }
        }
    }

    /// Drops what the engine carries from one solve to the next (the active set's warm start).
    fn forget(&mut self) {
        if let Self::ActiveSet(dense) = self {
            dense.last_active.clear();
        }
    }

    /// `qp`'s data q and b; `new_sample`: the initial state moved since the last solve, so the
    /// active set's warm start shifts the last active set by one stage (`qp.row_shift`); a
    /// re-solve of the same sample (an iteration of a distributed scheme) starts from that set
    /// as it is.
    // Vec, not a slice: Clarabel's update_* are generic over a Sized data type.
    #[allow(clippy::ptr_arg)]
    fn solve(
        &mut self,
        qp: &ParametricQp,
        q: &Vec<f64>,
        b: &Vec<f64>,
        new_sample: bool,
    ) -> Result<EngineResult> {
        let n_eq = qp.n_eq;
        match self {
            Self::Clarabel(solver) => {
                solver
                    .update_q(q)
                    .and_then(|_| solver.update_b(b))
                    .map_err(|e| HdmpcError::Solver(e.to_string()))?;
                solver.solve();
                let sol = &solver.solution;
                Ok(EngineResult {
                    z: sol.x.clone(),
                    duals: sol.z[n_eq..].to_vec(),
                    status: QpStatus::from_clarabel(sol.status),
                    iterations: sol.iterations,
                    objective: sol.obj_val,
                    cold_restart: false,
                })
            }
            Self::Riccati(ipm) => {
                let sol = ipm.solve(q, b);
                Ok(EngineResult {
                    z: sol.z,
                    duals: sol.multipliers,
                    status: if sol.converged {
                        QpStatus::Solved
                    } else {
                        QpStatus::MaxIterations
                    },
                    iterations: sol.iterations,
                    objective: sol.objective,
                    cold_restart: false,
                })
            }
            Self::ActiveSet(dense) => {
                let DenseEngine {
                    solver,
                    hessian,
                    warm_start,
                    last_active,
                    warm,
                } = dense.as_mut();
                if new_sample {
                    qp.row_shift.shifted(last_active, warm);
                } else {
                    warm.clone_from(last_active);
                }
                let sol = solver.solve(q, &b[..n_eq], &b[n_eq..], warm)?;
                if sol.converged && *warm_start {
                    last_active.clone_from(&sol.active);
                } else {
                    last_active.clear();
                }
                let z = &sol.x;
                let linear: f64 = z.iter().zip(q).map(|(a, b)| a * b).sum();
                // ½zᵀHz from the upper triangle, without a temporary H z.
                let n = z.len();
                let hs = hessian.as_slice();
                let quadratic: f64 = (0..n)
                    .map(|c| {
                        let col = &hs[c * n..c * n + c];
                        z[c] * (0.5 * hs[c * n + c] * z[c] + dot(col, &z[..c]))
                    })
                    .sum();
                let objective = quadratic + linear;
                let status = match (sol.converged, sol.infeasible) {
                    (true, _) => QpStatus::Solved,
                    (false, true) => QpStatus::Infeasible,
                    (false, false) => QpStatus::MaxIterations,
                };
                Ok(EngineResult {
                    z: sol.x,
                    duals: sol.multipliers,
                    status,
                    iterations: sol.iterations,
                    objective,
                    cold_restart: sol.cold_restart,
                })
            }
        }
    }
}

pub struct QpSolver {
    /// Shared with the solvers of equal problems (`share_data`).
    qp: Arc<ParametricQp>,
    engine: Engine,
    p: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    /// Inputs and states of the last usable plan, for the fallback.
    last: Option<(Vec<f64>, Vec<f64>)>,
    /// x0 of the last solve: an unchanged one marks a re-solve of the same sample.
    last_x0: Vec<f64>,
}

impl QpSolver {
    /// Stacks `spec` and builds the solver. With `Backend::Auto` the form is part of the choice
    /// (the measured table of benches/README.md): the condensed form with the active set where
    /// its Hessian is positive definite and it has ≤ AUTO_ACTIVE_SET_MAX_VARIABLES variables
    /// (AUTO_ACTIVE_SET_MAX_VARIABLES_MANY_STATES beyond AUTO_RICCATI_MAX_STATES states), else the sparse form with the Riccati method where the problem has its structure and at
    /// most AUTO_RICCATI_MAX_STATES states, else `form` with the rest of `Engine::new`'s order
    /// (Clarabel). So asking for a form never costs the 10–100×
    /// of Clarabel where another engine applies; `qp().form` tells the form in use.
    pub fn build(spec: &MpcSpec, form: Form, options: &SolverOptions) -> Result<Self> {
        if options.backend != Backend::Auto {
            return Self::new(ParametricQp::build(spec, form)?, options);
        }
        let backend = |backend| SolverOptions {
            backend,
            ..options.clone()
        };
        let sparse = ParametricQp::build(spec, Form::Sparse)?;
        // The condensed form drops the predicted states; it is stacked only if it is to be used
        // (its rows are dense in the moves: O(N²) memory).
        let limit = if sparse.nx <= AUTO_RICCATI_MAX_STATES {
            AUTO_ACTIVE_SET_MAX_VARIABLES
        } else {
            AUTO_ACTIVE_SET_MAX_VARIABLES_MANY_STATES
        };
        if sparse.n_variables() - sparse.vars.x.len() <= limit {
            let condensed = ParametricQp::build(spec, Form::Condensed)?;
            if let Ok(solver) = Self::new(condensed, &backend(Backend::ActiveSet)) {
                return Ok(solver);
            }
        }
        let engine = auto_sparse_backend(&sparse);
        Self::new(sparse, &backend(engine))
            .or_else(|_| Self::new(ParametricQp::build(spec, form)?, options))
    }

    pub fn new(qp: ParametricQp, options: &SolverOptions) -> Result<Self> {
        let engine = Engine::new(&qp, options)?;
        Ok(Self {
            p: vec![0.0; qp.params.len],
            q: qp.q0.clone(),
            b: qp.b0.clone(),
            qp: Arc::new(qp),
            engine,
            last: None,
            last_x0: Vec::new(),
        })
    }

    /// Forget the previous plan (the next fallback starts from the hold input) and the active
    /// set the active-set solver would warm-start from.
    pub fn reset(&mut self) {
        self.last = None;
        self.engine.forget();
    }

    pub fn qp(&self) -> &ParametricQp {
        &self.qp
    }

    /// Takes `other`'s stacked QP and engine data where `other` solves the same problem with the
    /// same engine, so that the two hold one copy (a thousand agents of a few kinds then solve
    /// from the caches; `ActiveSetQp::share_data`). What changes per solve stays each one's.
    /// Returns whether it did.
    pub fn share_data(&mut self, other: &QpSolver) -> bool {
        if !(Arc::ptr_eq(&self.qp, &other.qp) || *self.qp == *other.qp) {
            return false;
        }
        match (&mut self.engine, &other.engine) {
            (Engine::ActiveSet(mine), Engine::ActiveSet(theirs)) => {
                if mine.warm_start != theirs.warm_start || !mine.solver.share_data(&theirs.solver) {
                    return false;
                }
                mine.hessian = Arc::clone(&theirs.hessian);
            }
            // Clarabel's and the Riccati method's data are their own (they hold factorisations).
            (Engine::Clarabel(_), Engine::Clarabel(_))
            | (Engine::Riccati(_), Engine::Riccati(_)) => {}
            _ => return false,
        }
        self.qp = Arc::clone(&other.qp);
        true
    }

    /// A hash of the stacked QP's sizes and values: solvers that can share their data
    /// (`share_data`) have equal ones.
    pub fn fingerprint(&self) -> u64 {
        let qp = &self.qp;
        let mut h = DefaultHasher::new();
        (
            qp.form == Form::Sparse,
            qp.n_variables(),
            qp.n_eq,
            qp.n_ineq,
            self.backend_name(),
        )
            .hash(&mut h);
        let values = [
            &qp.q0,
            &qp.b0,
            &qp.hessian_upper.nzval,
            &qp.f.nzval,
            &qp.e.nzval,
            &qp.a.nzval,
        ];
        for v in values.iter().flat_map(|v| v.iter()) {
            v.to_bits().hash(&mut h);
        }
        h.finish()
    }

    /// The algorithm actually in use ("clarabel" or "active-set").
    pub fn backend_name(&self) -> &'static str {
        match self.engine {
            Engine::Clarabel(_) => "clarabel",
            Engine::ActiveSet(_) => "active-set",
            Engine::Riccati(_) => "riccati",
        }
    }

    /// Solves for the given parameters; only q and b change.
    pub fn solve(&mut self, params: &MpcParams) -> Result<MpcSolution> {
        params.pack_into(&self.qp.params, &mut self.p)?;
        self.qp.fill_free_response(&mut self.p);
        self.solve_packed()
    }

    /// The gradient q and right-hand side b the next solve with these parameters would hand its
    /// engine (to give the same QP to another solver).
    pub fn data(&mut self, params: &MpcParams) -> Result<(&[f64], &[f64])> {
        params.pack_into(&self.qp.params, &mut self.p)?;
        self.qp.fill_free_response(&mut self.p);
        self.qp.fill_data(&self.p, &mut self.q, &mut self.b);
        Ok((&self.q, &self.b))
    }

    fn solve_packed(&mut self) -> Result<MpcSolution> {
        let qp = &self.qp;
        qp.fill_data(&self.p, &mut self.q, &mut self.b);
        let start = Instant::now();
        let x0 = &self.p[qp.params.x0.clone()];
        let new_sample = self.last_x0 != x0;
        if new_sample {
            self.last_x0.clear();
            self.last_x0.extend_from_slice(x0);
        }
        let sol = self.engine.solve(qp, &self.q, &self.b, new_sample)?;
        let solve_time_s = start.elapsed().as_secs_f64();
        let z = &sol.z;
        let constant = quadratic_form(&qp.k, &self.p);
        let mut states = vec![0.0; qp.state_z.m];
        qp.predicted_states(z, &self.p, &mut states);
        let mut solution = MpcSolution {
            status: sol.status,
            iterations: sol.iterations,
            solve_time_s,
            objective: sol.objective + constant,
            inputs: qp.bounded_inputs(z),
            states,
            x_s: z[qp.vars.xs.clone()].to_vec(),
            u_s: z[qp.vars.us.clone()].to_vec(),
            slack: qp.vars.slack.map_or(0.0, |s| z[s].max(0.0)),
            state_multipliers: qp.state_multipliers(&sol.duals),
            fallback: false,
            cold_restart: sol.cold_restart,
        };
        if sol.status.is_usable() {
            // Into the buffers of the last plan: a solve allocates only what it returns.
            match &mut self.last {
                Some((inputs, states)) => {
                    inputs.clone_from(&solution.inputs);
                    states.clone_from(&solution.states);
                }
                None => self.last = Some((solution.inputs.clone(), solution.states.clone())),
            }
        } else {
            self.fall_back(&mut solution);
        }
        Ok(solution)
    }

    fn fall_back(&self, solution: &mut MpcSolution) {
        let (nu, nx) = (self.qp.nu, self.qp.nx);
        let (inputs, states) = match &self.last {
            Some((u, x)) => (shift(u, nu), shift(x, nx)),
            None => (self.qp.hold_inputs(), vec![0.0; self.qp.horizon * nx]),
        };
        solution.inputs = inputs;
        solution.states = states;
        solution.objective = f64::INFINITY;
        solution.slack = 0.0;
        solution.state_multipliers.iter_mut().for_each(|v| *v = 0.0);
        solution.fallback = true;
    }
}

/// pᵀKp without a temporary K p.
fn quadratic_form(k: &CscMatrix<f64>, p: &[f64]) -> f64 {
    (0..k.n)
        .filter(|&j| p[j] != 0.0)
        .map(|j| {
            let kp: f64 = (k.colptr[j]..k.colptr[j + 1])
                .map(|e| k.nzval[e] * p[k.rowval[e]])
                .sum();
            kp * p[j]
        })
        .sum()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The trajectory one sample later: drop the first block, repeat the last one.
fn shift(values: &[f64], block: usize) -> Vec<f64> {
    let mut out = values[block..].to_vec();
    out.extend_from_slice(&values[values.len() - block..]);
    out
}
