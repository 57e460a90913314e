//! The local QP of the schemes with interconnection copies (serial, ADMM): agent i decides its
//! inputs U_i and copies of its in-neighbours' coupling variables (their inputs where
//! B_ij ≠ 0, their states x_j,0..x_j,N−1 where A_ij ≠ 0) as extra input columns of its model.
//! The schemes' quadratic penalties are built into the QP's weights; every linear term
//! (multipliers, the values copied, the stage references, the terminal cross terms) is passed
//! per solve. Buffers are row-major (N, width): row k is stage k.

use super::group::Member;
use super::peers::{Book, Counters, PeerPlan, Sample, Source};
use super::shift_rows;
use crate::error::{HdmpcError, Result};
use crate::qp::{MpcParams, MpcSpec, QpSolver};
use nalgebra::DMatrix;
use std::ops::Range;

/// An agent's local copy of an in-neighbour's inputs u_j,0..u_j,N−1 or states x_j,0..x_j,N−1.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CopyBlock {
    pub owner: usize,
    pub states: bool,
    /// Its columns among the QP's inputs (the agent's own inputs come first).
    pub columns: Range<usize>,
}

/// An out-neighbour that copies this agent's inputs and/or states (what its copies hold).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CopiedBy {
    pub agent: usize,
    pub inputs: bool,
    pub states: bool,
}

/// What a copying agent is, whatever its scheme. Indices are Channel participant indices.
#[derive(Clone, Debug)]
pub struct CopyingSpec {
    pub index: usize,
    /// R_ii: the input weight of the agent's share of the cost.
    pub r: DMatrix<f64>,
    pub blocks: Vec<CopyBlock>,
    /// (peer, P_ij): the terminal weight's blocks coupling this agent's terminal state to a peer's.
    pub terminal: Vec<(usize, DMatrix<f64>)>,
    pub copied_by: Vec<CopiedBy>,
    /// The peers whose plans this agent keeps (in-neighbours and terminal peers).
    pub sources: Vec<Source>,
    /// (source, its states?) whose first rows the agent's estimator takes as applied.
    pub known: Vec<(usize, bool)>,
}

/// What a round changes of a `CopyingCore`: its last solve and its book.
#[derive(Clone, Debug, Default)]
pub struct CoreCheckpoint {
    plan: Vec<f64>,
    states: Vec<f64>,
    full: Vec<f64>,
    plans: Vec<PeerPlan>,
}

/// The local QP, the last plan and what the agent heard of its peers.
pub struct CopyingCore {
    pub spec: CopyingSpec,
    solver: QpSolver,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    pub horizon: usize,
    pub nx: usize,
    pub nu: usize,
    pub width: usize,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    block_source: Vec<usize>,
    terminal_source: Vec<usize>,
    pub sample: Sample,
    started: bool,
    pub plan: Vec<f64>,
    /// x_1..x_N of the last solve.
    pub states: Vec<f64>,
    /// The last solve's inputs and copies, (N, width).
    pub full: Vec<f64>,
    pub book: Book,
    pub counters: Counters,
}

impl CopyingCore {
    /// `model`: the local QP's (own `nu` inputs first, then the copies' columns).
    pub fn new(spec: CopyingSpec, model: &MpcSpec, solver: QpSolver, nu: usize) -> Result<Self> {
        let (a, b) = (model.a.clone(), model.b.clone());
        let (horizon, nx, width) = (model.horizon, a.nrows(), b.ncols());
        if nu == 0 || nu > width || spec.r.shape() != (nu, nu) {
            return Err(HdmpcError::invalid(
                "nu",
                format!("1 ≤ nu ≤ {width} own inputs with an (nu, nu) weight r"),
            ));
        }
        if spec
            .blocks
            .iter()
            .any(|b| b.columns.start < nu || b.columns.end > width)
        {
            return Err(HdmpcError::invalid(
                "blocks",
                format!("copy columns within {nu}..{width}"),
            ));
        }
        let book = Book::new(spec.sources.clone(), spec.known.clone(), horizon)?;
        let block_source = spec
            .blocks
            .iter()
            .map(|b| book.source(b.owner, "sources"))
            .collect::<Result<Vec<_>>>()?;
        let terminal_source = spec
            .terminal
            .iter()
            .map(|(j, _)| book.source(*j, "sources"))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            u_min: model.u_min.as_slice()[..nu].to_vec(),
            u_max: model.u_max.as_slice()[..nu].to_vec(),
            spec,
            solver,
            a,
            b,
            horizon,
            nx,
            nu,
            width,
            block_source,
            terminal_source,
            sample: Sample::zeros(nx, nu),
            started: false,
            plan: vec![0.0; horizon * nu],
            states: vec![0.0; horizon * nx],
            full: vec![0.0; horizon * width],
            book,
            counters: Counters::default(),
        })
    }

    /// The sample's book (`Book::begin` from the target message `targets`), and the own plan
    /// shifted (or the steady target held, inside the input limits, with x_s as the predicted
    /// states). Returns whether it started afresh (the scheme then sets up its carried state;
    /// else it shifts it).
    pub fn begin(&mut self, fresh: bool, targets: &[f64]) -> Result<bool> {
        let (n, nx, nu) = (self.horizon, self.nx, self.nu);
        let fresh = fresh || !self.started;
        self.book.begin(fresh, targets)?;
        if fresh {
            let u_s = &self.sample.u_s;
            self.plan = (0..n * nu)
                .map(|k| u_s[k % nu].clamp(self.u_min[k % nu], self.u_max[k % nu]))
                .collect();
            self.states = (0..n * nx).map(|k| self.sample.x_s[k % nx]).collect();
            self.started = true;
        } else {
            shift_rows(&mut self.plan, nu);
            shift_rows(&mut self.states, nx);
        }
        Ok(fresh)
    }

    pub fn restart(&mut self) {
        self.solver.reset();
        self.started = false;
    }

    pub fn checkpoint(&self) -> CoreCheckpoint {
        CoreCheckpoint {
            plan: self.plan.clone(),
            states: self.states.clone(),
            full: self.full.clone(),
            plans: self.book.plans.clone(),
        }
    }

    pub fn rewind(&mut self, to: &CoreCheckpoint) {
        self.plan.clone_from(&to.plan);
        self.states.clone_from(&to.states);
        self.full.clone_from(&to.full);
        self.book.plans.clone_from(&to.plans);
    }

    /// x_0..x_N−1 of the plan: what peers copy of this agent's states.
    pub fn trajectory(&self) -> Vec<f64> {
        let mut out = self.sample.x_hat.clone();
        out.extend_from_slice(&self.states[..(self.horizon - 1) * self.nx]);
        out
    }

    /// The own inputs (`states` false) or x_0..x_N−1, as the peers copy them.
    pub fn own_value(&self, states: bool) -> Vec<f64> {
        if states {
            self.trajectory()
        } else {
            self.plan.clone()
        }
    }

    /// x_N − x_s.
    pub fn end(&self) -> Vec<f64> {
        let last = &self.states[(self.horizon - 1) * self.nx..];
        last.iter()
            .zip(&self.sample.x_s)
            .map(|(x, s)| x - s)
            .collect()
    }

    /// Block k's owner's latest value as this agent heard it.
    pub fn peer_value(&self, block: usize) -> &[f64] {
        let plan = &self.book.plans[self.block_source[block]];
        if self.spec.blocks[block].states {
            &plan.states
        } else {
            &plan.inputs
        }
    }

    /// Block k's columns of the last solve, (N, width of the block).
    pub fn copy(&self, block: usize) -> Vec<f64> {
        let (n, w, cols) = (self.horizon, self.width, &self.spec.blocks[block].columns);
        (0..n)
            .flat_map(|k| {
                self.full[k * w + cols.start..k * w + cols.end]
                    .iter()
                    .copied()
            })
            .collect()
    }

    /// The copies this agent holds of `owner`'s variables, in block order.
    pub fn copies_of(&self, owner: usize) -> Vec<f64> {
        (0..self.spec.blocks.len())
            .filter(|&b| self.spec.blocks[b].owner == owner)
            .flat_map(|b| self.copy(b))
            .collect()
    }

    /// The linear terms every copying scheme has: −2 R u_s on the own inputs (the stage
    /// reference) and the terminal cross terms' gradient Σ_j 2 P_ij (x_jN − x_s,j) on x_N.
    /// Returns (on the QP's inputs (N, width), on x_1..x_N (N, n_x)).
    pub fn base_terms(&self) -> (Vec<f64>, Vec<f64>) {
        let (n, nx, nu, w) = (self.horizon, self.nx, self.nu, self.width);
        let mut lin = vec![0.0; n * w];
        let mut lin_x = vec![0.0; n * nx];
        for i in 0..nu {
            let ru: f64 = (0..nu)
                .map(|j| self.spec.r[(j, i)] * self.sample.u_s[j])
                .sum();
            for k in 0..n {
                lin[k * w + i] = -2.0 * ru;
            }
        }
        for ((_, p), &src) in self.spec.terminal.iter().zip(&self.terminal_source) {
            let end = &self.book.plans[src].end;
            for i in 0..nx {
                let g: f64 = (0..end.len()).map(|j| p[(i, j)] * end[j]).sum();
                lin_x[(n - 1) * nx + i] += 2.0 * g;
            }
        }
        (lin, lin_x)
    }

    /// Solves with the linear terms `lin` on the inputs and `lin_x` on x_1..x_N (carried to
    /// the inputs by the adjoint recursion μ_k = g_k + Aᵀμ_{k+1}, ∂/∂u_k = Bᵀμ_k).
    pub fn solve(&mut self, mut lin: Vec<f64>, lin_x: &[f64]) -> Result<()> {
        let (n, nx, nu, w) = (self.horizon, self.nx, self.nu, self.width);
        let mut mu = vec![0.0; nx];
        for k in (0..n).rev() {
            let next: Vec<f64> = (0..nx)
                .map(|i| lin_x[k * nx + i] + (0..nx).map(|j| self.a[(j, i)] * mu[j]).sum::<f64>())
                .collect();
            mu = next;
            for c in 0..w {
                lin[k * w + c] += (0..nx).map(|j| self.b[(j, c)] * mu[j]).sum::<f64>();
            }
        }
        let params = MpcParams {
            x0: self.sample.x_hat.clone(),
            x_ref: self.sample.x_s.clone(),
            c: self.sample.d_hat.clone(),
            u_lin: lin,
            ..Default::default()
        };
        let sol = self.solver.solve(&params)?;
        self.counters.record(&sol);
        for k in 0..n {
            self.plan[k * nu..(k + 1) * nu].copy_from_slice(&sol.inputs[k * w..k * w + nu]);
        }
        self.full = sol.inputs;
        self.states = sol.states;
        Ok(())
    }
}

impl CopyingCore {
    /// A solution found outside the core (inputs and copies (N, width), states x_1..x_N
    /// (N, n_x)) as if `solve` had found it.
    pub fn take_solution(&mut self, full: &[f64], states: &[f64]) -> Result<()> {
        let (n, nx, nu, w) = (self.horizon, self.nx, self.nu, self.width);
        for (arg, v, len) in [("full", full, n * w), ("states", states, n * nx)] {
            if v.len() != len {
                return Err(HdmpcError::dimension(
                    arg,
                    format!("({len},)"),
                    format!("({},)", v.len()),
                ));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return Err(HdmpcError::invalid(arg, "finite entries"));
            }
        }
        for k in 0..n {
            self.plan[k * nu..(k + 1) * nu].copy_from_slice(&full[k * w..k * w + nu]);
        }
        self.full = full.to_vec();
        self.states = states.to_vec();
        Ok(())
    }
}

/// A scheme whose agents decide copies (serial, ADMM): its agent is a `CopyingCore` and the
/// iteration state it carries from sample to sample.
pub trait CopyingScheme: Send {
    fn core(&self) -> &CopyingCore;
    fn core_mut(&mut self) -> &mut CopyingCore;
    /// Sets the carried state up (`fresh`, from the core's plan and book) or shifts it.
    fn carry(&mut self, fresh: bool);
    /// Keeps the core's and the carried state (`Member::save`).
    fn save(&mut self);
    /// Goes back to the last `save`.
    fn restore(&mut self);
}

impl<T: CopyingScheme> Member for T {
    fn index(&self) -> usize {
        self.core().spec.index
    }

    fn sample_mut(&mut self) -> &mut Sample {
        &mut self.core_mut().sample
    }

    fn begin(&mut self, fresh: bool, targets: &[f64]) -> Result<()> {
        let fresh = self.core_mut().begin(fresh, targets)?;
        self.carry(fresh);
        Ok(())
    }

    fn plan(&self) -> &[f64] {
        &self.core().plan
    }

    fn book(&self) -> &Book {
        &self.core().book
    }

    fn restart(&mut self) {
        self.core_mut().restart();
    }

    fn counters(&self) -> &Counters {
        &self.core().counters
    }

    fn solver(&self) -> &QpSolver {
        &self.core().solver
    }

    fn solver_mut(&mut self) -> &mut QpSolver {
        &mut self.core_mut().solver
    }

    fn save(&mut self) {
        CopyingScheme::save(self);
    }

    fn restore(&mut self) {
        CopyingScheme::restore(self);
    }
}
