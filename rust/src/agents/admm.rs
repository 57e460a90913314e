//! Consensus ADMM on the interconnection variables (Boyd et al. 2011, §7; Conte, Summers,
//! Zeilinger, Morari & Jones, CDC 2012): the numerics of `hdmpc.controllers.admm`'s steps a–c
//! for every agent of a group. The algorithm box, the stopping test and the messages' fate stay
//! in Python; this is what each agent computes between two messages.
//!
//! Buffers are row-major (N, width): a plan's row k is stage k. An agent's QP decides its inputs
//! and its copies of the in-neighbours' coupling variables (`CopyBlock`s, extra input columns
//! of its model), with ρ/2‖·‖² on copies and on its own copied variables built into the QP; the
//! multipliers, consensus values and references enter each solve as a linear term.

use super::group::{Group, Member};
use super::peers::{Book, Counters, PlanLayout, Sample};
use super::{shift_rows, Bulk};
use crate::error::{HdmpcError, Result};
use crate::qp::{Form, MpcParams, MpcSpec, QpSolver, SolverOptions};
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

/// What an agent is, fixed at set-up. Indices are the Channel's participant indices.
#[derive(Clone, Debug)]
pub struct AdmmAgentSpec {
    pub index: usize,
    /// R_ii: the input weight of the agent's share of the cost.
    pub r: DMatrix<f64>,
    pub owns_inputs: bool,
    pub owns_states: bool,
    pub blocks: Vec<CopyBlock>,
    /// (peer, P_ij): the terminal weight's blocks coupling this agent's terminal state to a peer's.
    pub terminal: Vec<(usize, DMatrix<f64>)>,
    pub copied_by: Vec<CopiedBy>,
    /// The peers that receive the consensus values (out-neighbours and terminal peers).
    pub audience: Vec<PlanLayout>,
    /// The peers whose consensus values this agent keeps (in-neighbours and terminal peers).
    pub sources: Vec<PlanLayout>,
}

/// One agent: its QP, its iteration state (carried from sample to sample, shifted) and what it
/// heard of its peers.
pub struct AdmmAgent {
    spec: AdmmAgentSpec,
    solver: QpSolver,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    horizon: usize,
    nx: usize,
    nu: usize,
    width: usize,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    block_source: Vec<usize>,
    terminal_source: Vec<usize>,
    sample: Sample,
    started: bool,
    plan: Vec<f64>,
    /// x_1..x_N of the last solve.
    states: Vec<f64>,
    /// The last solve's inputs and copies, (N, width).
    full: Vec<f64>,
    z_inputs: Vec<f64>,
    z_states: Vec<f64>,
    y_inputs: Vec<f64>,
    y_states: Vec<f64>,
    y_copies: Vec<Vec<f64>>,
    book: Book,
    counters: Counters,
    rho: f64,
}

impl AdmmAgent {
    fn new(
        spec: AdmmAgentSpec,
        model: &MpcSpec,
        solver: QpSolver,
        nu: usize,
        rho: f64,
    ) -> Result<Self> {
        let (a, b) = (model.a.clone(), model.b.clone());
        let (horizon, nx, width) = (model.horizon, a.nrows(), b.ncols());
        if nu == 0 || nu > width || spec.r.shape() != (nu, nu) {
            return Err(HdmpcError::invalid(
                "nu",
                format!("1 ≤ nu ≤ {width} own inputs with an (nu, nu) weight r"),
            ));
        }
        for blk in &spec.blocks {
            if blk.columns.start < nu || blk.columns.end > width {
                return Err(HdmpcError::invalid(
                    "blocks",
                    format!("copy columns within {nu}..{width}"),
                ));
            }
        }
        let book = Book::new(spec.sources.clone(), horizon);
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
        let u_min = model.u_min.as_slice()[..nu].to_vec();
        let u_max = model.u_max.as_slice()[..nu].to_vec();
        let y_copies = spec
            .blocks
            .iter()
            .map(|b| vec![0.0; horizon * b.columns.len()])
            .collect();
        Ok(Self {
            spec,
            solver,
            a,
            b,
            horizon,
            nx,
            nu,
            width,
            u_min,
            u_max,
            block_source,
            terminal_source,
            sample: Sample::zeros(nx, nu),
            started: false,
            plan: vec![0.0; horizon * nu],
            states: vec![0.0; horizon * nx],
            full: vec![0.0; horizon * width],
            z_inputs: Vec::new(),
            z_states: Vec::new(),
            y_inputs: Vec::new(),
            y_states: Vec::new(),
            y_copies,
            book,
            counters: Counters::default(),
            rho,
        })
    }

    /// x_0..x_N−1 of the plan: what peers copy of this agent's states.
    fn trajectory(&self) -> Vec<f64> {
        let mut out = self.sample.x_hat.clone();
        out.extend_from_slice(&self.states[..(self.horizon - 1) * self.nx]);
        out
    }

    fn peer_value(&self, block: usize) -> &[f64] {
        let book = &self.book.plans[self.block_source[block]];
        if self.spec.blocks[block].states {
            &book.states
        } else {
            &book.inputs
        }
    }

    fn start(&mut self, fresh: bool, books: &[&[f64]]) -> Result<()> {
        self.book.load(books)?;
        let (n, nx, nu) = (self.horizon, self.nx, self.nu);
        if fresh || !self.started {
            // The steady target held, inside the input limits (a target may lie outside them).
            let u_s = &self.sample.u_s;
            self.plan = (0..n * nu)
                .map(|k| u_s[k % nu].clamp(self.u_min[k % nu], self.u_max[k % nu]))
                .collect();
            self.states = (0..n * nx).map(|k| self.sample.x_s[k % nx]).collect();
            self.z_inputs = if self.spec.owns_inputs {
                self.plan.clone()
            } else {
                Vec::new()
            };
            self.z_states = if self.spec.owns_states {
                self.trajectory()
            } else {
                Vec::new()
            };
            self.y_inputs = vec![0.0; self.z_inputs.len()];
            self.y_states = vec![0.0; self.z_states.len()];
            for y in &mut self.y_copies {
                y.iter_mut().for_each(|v| *v = 0.0);
            }
            self.started = true;
        } else {
            shift_rows(&mut self.plan, nu);
            shift_rows(&mut self.states, nx);
            shift_rows(&mut self.z_inputs, nu);
            shift_rows(&mut self.y_inputs, nu);
            shift_rows(&mut self.z_states, nx);
            shift_rows(&mut self.y_states, nx);
            for (y, b) in self.y_copies.iter_mut().zip(&self.spec.blocks) {
                shift_rows(y, b.columns.len());
            }
        }
        Ok(())
    }

    /// Step a: the local QP with every linear term of this iteration.
    fn solve(&mut self) -> Result<()> {
        let rho = self.rho;
        let (n, nx, nu, w) = (self.horizon, self.nx, self.nu, self.width);
        let mut lin = vec![0.0; n * w];
        let mut lin_x = vec![0.0; n * nx];
        let ur = self.spec.r.transpose() * nalgebra::DVector::from_column_slice(&self.sample.u_s);
        for k in 0..n {
            for i in 0..nu {
                let mut v = -2.0 * ur[i];
                if self.spec.owns_inputs {
                    v += self.y_inputs[k * nu + i] - rho * self.z_inputs[k * nu + i];
                }
                lin[k * w + i] = v;
            }
        }
        if self.spec.owns_states {
            // On x_1..x_N−1; the ρ/2 built into Q is centred on x_s, so ρ x_s cancels it there.
            for k in 0..n - 1 {
                for i in 0..nx {
                    let at = (k + 1) * nx + i;
                    lin_x[k * nx + i] +=
                        self.y_states[at] - rho * self.z_states[at] + rho * self.sample.x_s[i];
                }
            }
        }
        for (b, blk) in self.spec.blocks.iter().enumerate() {
            let (cols, value, y) = (&blk.columns, self.peer_value(b), &self.y_copies[b]);
            let bw = cols.len();
            for k in 0..n {
                for c in 0..bw {
                    lin[k * w + cols.start + c] = y[k * bw + c] - rho * value[k * bw + c];
                }
            }
        }
        for ((_, p_ij), &src) in self.spec.terminal.iter().zip(&self.terminal_source) {
            let end = nalgebra::DVector::from_column_slice(&self.book.plans[src].end);
            let g = p_ij * end * 2.0;
            for i in 0..nx {
                lin_x[(n - 1) * nx + i] += g[i];
            }
        }
        self.add_through_inputs(&lin_x, &mut lin);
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

    /// Adds to `lin` (N, width) the gradient on the inputs of a cost whose gradient on
    /// x_1..x_N is `lin_x`: the adjoint recursion μ_k = g_k + Aᵀμ_{k+1}, ∂/∂u_k = Bᵀμ_{k+1}.
    fn add_through_inputs(&self, lin_x: &[f64], lin: &mut [f64]) {
        let (n, nx, w) = (self.horizon, self.nx, self.width);
        let mut mu = nalgebra::DVector::<f64>::zeros(nx);
        for k in (0..n).rev() {
            mu = self.a.transpose() * &mu
                + nalgebra::DVector::from_column_slice(&lin_x[k * nx..(k + 1) * nx]);
            let g = self.b.transpose() * &mu;
            for (c, v) in g.iter().enumerate() {
                lin[k * w + c] += v;
            }
        }
    }

    /// The copies this agent sends each owner: its blocks of that owner, in block order.
    fn copies_to(&self, owner: usize) -> Vec<f64> {
        let (n, w) = (self.horizon, self.width);
        let mut out = Vec::new();
        for blk in self.spec.blocks.iter().filter(|b| b.owner == owner) {
            for k in 0..n {
                out.extend_from_slice(
                    &self.full[k * w + blk.columns.start..k * w + blk.columns.end],
                );
            }
        }
        out
    }

    /// Step b: z ← the mean of the own value and the copies received; returns (r², s²,
    /// entries summed).
    fn average(&mut self, received: &[(usize, &[f64])]) -> Result<[f64; 3]> {
        let rho = self.rho;
        let (n, nx, nu) = (self.horizon, self.nx, self.nu);
        let mut inputs: Vec<&[f64]> = Vec::new();
        let mut states: Vec<&[f64]> = Vec::new();
        for &(sender, payload) in received {
            let by = self
                .spec
                .copied_by
                .iter()
                .find(|c| c.agent == sender)
                .ok_or_else(|| {
                    HdmpcError::invalid("copies", format!("no copies from agent {sender}"))
                })?;
            let expected = n * (nu * usize::from(by.inputs) + nx * usize::from(by.states));
            if payload.len() != expected {
                return Err(HdmpcError::dimension(
                    "copies",
                    format!("({expected},) from agent {sender}"),
                    format!("({},)", payload.len()),
                ));
            }
            let (u_part, x_part) = payload.split_at(if by.inputs { n * nu } else { 0 });
            if by.inputs {
                inputs.push(u_part);
            }
            if by.states {
                states.push(x_part);
            }
        }
        let trajectory = self.trajectory();
        let mut out = [0.0; 3];
        if self.spec.owns_inputs {
            let own = self.plan.clone();
            consensus(rho, &own, &inputs, &mut self.z_inputs, &mut out);
        }
        if self.spec.owns_states {
            consensus(rho, &trajectory, &states, &mut self.z_states, &mut out);
        }
        Ok(out)
    }

    /// The consensus values (with the terminal deviation) for one peer of the audience.
    fn consensus_for(&self, layout: &PlanLayout, trajectory: &[f64]) -> Vec<f64> {
        let mut out = Vec::with_capacity(layout.size(self.horizon, self.horizon, 0));
        if layout.inputs > 0 {
            out.extend_from_slice(if self.spec.owns_inputs {
                &self.z_inputs
            } else {
                &self.plan
            });
        }
        if layout.states > 0 {
            out.extend_from_slice(if self.spec.owns_states {
                &self.z_states
            } else {
                trajectory
            });
        }
        if layout.end > 0 {
            let last = &self.states[(self.horizon - 1) * self.nx..];
            out.extend(last.iter().zip(&self.sample.x_s).map(|(x, s)| x - s));
        }
        out
    }

    /// Step c, after the owners' consensus values arrived.
    fn update_duals(&mut self, received: &[(usize, &[f64])]) -> Result<()> {
        let rho = self.rho;
        for &(sender, payload) in received {
            let source = self.book.source(sender, "consensus")?;
            self.book.read(source, payload, self.horizon, 0)?;
        }
        if self.spec.owns_inputs {
            for ((y, u), z) in self.y_inputs.iter_mut().zip(&self.plan).zip(&self.z_inputs) {
                *y += rho * (u - z);
            }
        }
        if self.spec.owns_states {
            let trajectory = self.trajectory();
            for ((y, x), z) in self
                .y_states
                .iter_mut()
                .zip(&trajectory)
                .zip(&self.z_states)
            {
                *y += rho * (x - z);
            }
        }
        let (n, w) = (self.horizon, self.width);
        for b in 0..self.spec.blocks.len() {
            let cols = self.spec.blocks[b].columns.clone();
            let bw = cols.len();
            let value = self.peer_value(b).to_vec();
            let y = &mut self.y_copies[b];
            for k in 0..n {
                for c in 0..bw {
                    y[k * bw + c] += rho * (self.full[k * w + cols.start + c] - value[k * bw + c]);
                }
            }
        }
        Ok(())
    }
}

/// z ← mean(own, copies); adds ‖v − z‖² over the values to out[0], ρ²·(count)·‖z − z_prev‖² to
/// out[1] and the entries summed to out[2].
fn consensus(rho: f64, own: &[f64], copies: &[&[f64]], z: &mut [f64], out: &mut [f64; 3]) {
    let count = (copies.len() + 1) as f64;
    let mut mean = own.to_vec();
    for c in copies {
        for (m, v) in mean.iter_mut().zip(c.iter()) {
            *m += v;
        }
    }
    mean.iter_mut().for_each(|m| *m /= count);
    for v in std::iter::once(own).chain(copies.iter().copied()) {
        out[0] += v
            .iter()
            .zip(&mean)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>();
    }
    out[1] += rho
        * rho
        * count
        * mean
            .iter()
            .zip(z.iter())
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>();
    out[2] += mean.len() as f64 * count;
    z.copy_from_slice(&mean);
}

impl Member for AdmmAgent {
    fn index(&self) -> usize {
        self.spec.index
    }

    fn sample_mut(&mut self) -> &mut Sample {
        &mut self.sample
    }

    fn begin(&mut self, fresh: bool, books: &[&[f64]]) -> Result<()> {
        self.start(fresh, books)
    }

    fn plan(&self) -> &[f64] {
        &self.plan
    }

    fn book(&self) -> &Book {
        &self.book
    }

    fn restart(&mut self) {
        self.solver.reset();
        self.started = false;
    }

    fn counters(&self) -> &Counters {
        &self.counters
    }
}

/// The ADMM agents of one group.
pub type AdmmGroup = Group<AdmmAgent>;

impl Group<AdmmAgent> {
    /// Adds an agent whose local QP is `model` (own inputs first, `nu` of them, then the
    /// copies' columns; the ρ/2 penalties built into its weights), `rho` its penalty.
    pub fn add(
        &mut self,
        spec: AdmmAgentSpec,
        model: &MpcSpec,
        form: Form,
        options: &SolverOptions,
        nu: usize,
        rho: f64,
    ) -> Result<()> {
        if !(rho.is_finite() && rho > 0.0) {
            return Err(HdmpcError::invalid("penalty", "a finite ρ > 0"));
        }
        let solver = QpSolver::build(model, form, options)?;
        self.insert(AdmmAgent::new(spec, model, solver, nu, rho)?)
    }

    /// Step a for the agents in `mask`; the copies for their owners.
    pub fn solve(&mut self, mask: &[bool], parallel: bool) -> Result<Bulk> {
        self.each(mask, parallel, AdmmAgent::solve)?;
        self.gather(mask, |a, out| {
            let mut owners: Vec<usize> = Vec::new();
            for b in &a.spec.blocks {
                if !owners.contains(&b.owner) {
                    owners.push(b.owner);
                }
            }
            for o in owners {
                out.push(a.spec.index, o, a.copies_to(o));
            }
        })
    }

    /// Step b for the agents in `mask`: (r², s², entries) each, and the consensus values for
    /// their audiences.
    pub fn average(&mut self, mask: &[bool], copies: &Bulk) -> Result<(Vec<[f64; 3]>, Bulk)> {
        self.check(mask)?;
        let inboxes = self.inboxes(copies);
        let residuals = self
            .agents
            .iter_mut()
            .zip(mask)
            .zip(&inboxes)
            .filter(|((_, &on), _)| on)
            .map(|((a, _), inbox)| a.average(inbox))
            .collect::<Result<Vec<_>>>()?;
        let out = self.gather(mask, |a, out| {
            let trajectory = a.trajectory();
            for layout in &a.spec.audience {
                out.push(
                    a.spec.index,
                    layout.peer,
                    a.consensus_for(layout, &trajectory),
                );
            }
        })?;
        Ok((residuals, out))
    }

    /// Step c for the agents in `mask`.
    pub fn update_duals(&mut self, mask: &[bool], consensus: &Bulk) -> Result<()> {
        self.check(mask)?;
        let inboxes = self.inboxes(consensus);
        for ((a, &on), inbox) in self.agents.iter_mut().zip(mask).zip(&inboxes) {
            if on {
                a.update_duals(inbox)?;
            }
        }
        Ok(())
    }
}
