//! A Clarabel solver that lives as long as its controller: built once, updated in place.

use super::csc::csc_matvec_add;
use super::problem::{MpcParams, ParametricQp};
use crate::error::{HdmpcError, Result};
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT,
    SolverStatus, SupportedConeT, ZeroConeT,
};
use std::time::Instant;

/// Clarabel settings hdmpc exposes; the rest keep Clarabel's defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct SolverOptions {
    pub max_iter: u32,
    /// Used for the absolute and relative gap and the feasibility tolerance.
    pub tolerance: f64,
    pub equilibrate: bool,
    /// Clarabel's KKT iterative refinement: robust on ill-conditioned KKT systems, and ~40 % of
    /// the solve time on the small four-tank QPs (measured, benches/README.md).
    pub iterative_refinement: bool,
}

impl Default for SolverOptions {
    fn default() -> Self {
        Self {
            max_iter: 100,
            tolerance: 1e-8,
            equilibrate: true,
            iterative_refinement: true,
        }
    }
}

impl SolverOptions {
    fn settings(&self) -> Result<DefaultSettings<f64>> {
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
    fn from_clarabel(s: SolverStatus) -> Self {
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
    /// Wall time inside Clarabel's `solve`, s.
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
}

pub struct QpSolver {
    qp: ParametricQp,
    solver: DefaultSolver<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
}

impl QpSolver {
    pub fn new(qp: ParametricQp, options: &SolverOptions) -> Result<Self> {
        let cones: [SupportedConeT<f64>; 2] = [ZeroConeT(qp.n_eq), NonnegativeConeT(qp.n_ineq)];
        let solver = DefaultSolver::new(
            &qp.hessian_upper,
            &qp.q0,
            &qp.a,
            &qp.b0,
            &cones,
            options.settings()?,
        )
        .map_err(|e| HdmpcError::Solver(e.to_string()))?;
        Ok(Self {
            p: vec![0.0; qp.params.len],
            q: qp.q0.clone(),
            b: qp.b0.clone(),
            qp,
            solver,
        })
    }

    pub fn qp(&self) -> &ParametricQp {
        &self.qp
    }

    /// Solves for the given parameters; only q and b change.
    pub fn solve(&mut self, params: &MpcParams) -> Result<MpcSolution> {
        params.pack_into(&self.qp.params, &mut self.p)?;
        self.solve_packed()
    }

    fn solve_packed(&mut self) -> Result<MpcSolution> {
        let qp = &self.qp;
        self.q.copy_from_slice(&qp.q0);
        csc_matvec_add(&qp.f, &self.p, &mut self.q);
        self.b.copy_from_slice(&qp.b0);
        csc_matvec_add(&qp.e, &self.p, &mut self.b);
        self.solver
            .update_q(&self.q)
            .and_then(|_| self.solver.update_b(&self.b))
            .map_err(|e| HdmpcError::Solver(e.to_string()))?;
        let start = Instant::now();
        self.solver.solve();
        let solve_time_s = start.elapsed().as_secs_f64();
        let sol = &self.solver.solution;
        let status = QpStatus::from_clarabel(sol.status);
        let z = &sol.x;
        let mut constant = vec![0.0; self.p.len()];
        csc_matvec_add(&qp.k, &self.p, &mut constant);
        let constant: f64 = constant.iter().zip(&self.p).map(|(a, b)| a * b).sum();
        let mut states = vec![0.0; qp.state_z.m];
        csc_matvec_add(&qp.state_z, z, &mut states);
        csc_matvec_add(&qp.state_p, &self.p, &mut states);
        Ok(MpcSolution {
            status,
            iterations: sol.iterations,
            solve_time_s,
            objective: sol.obj_val + constant,
            inputs: z[qp.vars.u.clone()].to_vec(),
            states,
            x_s: z[qp.vars.xs.clone()].to_vec(),
            u_s: z[qp.vars.us.clone()].to_vec(),
            slack: qp.vars.slack.map_or(0.0, |s| z[s].max(0.0)),
        })
    }
}
