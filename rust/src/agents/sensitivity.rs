//! Sensitivity-driven DMPC (Scheu & Marquardt, J. Process Control 21, 2011): the numerics of
//! `hdmpc.controllers.sd_dmpc`'s steps 2 and 3a–c for every agent of a group. Which agents
//! iterate, and when the sample ends, stays in Python.
//!
//! An agent's plan holds N rows, the first N_c free (the last of them held): plan messages
//! carry those N_c rows, and the input sensitivities are on the N_c free moves.

use super::group::{Group, Member};
use super::peers::{Book, Counters, PeerPlan, PlanLayout, Sample, Source};
use super::{shift_rows, Bulk};
use crate::error::{HdmpcError, Result};
use crate::qp::{MpcParams, MpcSpec, QpSolver};
use nalgebra::{DMatrix, DVector};
use std::collections::HashMap;

/// How an in-neighbour enters the agent's dynamics: B_ij (its inputs) and/or A_ij (its states).
#[derive(Clone, Debug)]
pub struct InLink {
    pub peer: usize,
    pub b: Option<DMatrix<f64>>,
    pub a: Option<DMatrix<f64>>,
}

/// What an agent is, fixed at set-up. Indices are the Channel's participant indices.
#[derive(Clone, Debug)]
pub struct SensitivityAgentSpec {
    pub index: usize,
    /// Q_ii and P_ii of the agent's share of the cost (the state gradient's weights).
    pub q: DMatrix<f64>,
    pub p: DMatrix<f64>,
    /// (peer, P_ij): the terminal weight's blocks coupling the agent to a peer.
    pub terminal: Vec<(usize, DMatrix<f64>)>,
    pub in_links: Vec<InLink>,
    /// (out-neighbour, its sensitivity holds input moves?, states x_1..x_N−1?).
    pub out_links: Vec<(usize, bool, bool)>,
    pub audience: Vec<PlanLayout>,
    pub sources: Vec<Source>,
    /// (source, its states?) whose first rows the agent's estimator takes as applied.
    pub known: Vec<(usize, bool)>,
}

/// What a round changes of an agent (`Member::save`).
#[derive(Clone, Debug, Default)]
struct Round {
    plan: Vec<f64>,
    states: Vec<f64>,
    c: Vec<f64>,
    step: f64,
    state_sensitivity: Vec<f64>,
    received: HashMap<usize, Vec<f64>>,
    plans: Vec<PeerPlan>,
    direction: Vec<f64>,
    overshoots: u32,
}

/// Rounds in a row that overshoot before an agent halves its damping.
const OVERSHOOTS_TO_HALVE: u32 = 2;
/// The smallest damping an agent halves to, as a fraction of the controller's: an agent whose
/// plan sits on a bound sees its step reverse with its peers' oscillation however small its
/// own damping (the draw of `tests/test_agents_graph.py`: 2⁻³¹ without it).
const SMALLEST_DAMPING: f64 = 1.0 / 64.0;

/// Whether the undamped step `now` reverses `before` and is at least 0.9 times as long (2-norm):
/// along it the damped Jacobi map has an eigenvalue μ ≤ −0.9, so the damping of the step in
/// between was too large; halving it moves μ to (1 + μ)/2 (module `hdmpc.controllers.sd_dmpc`,
/// "Convergence").
fn overshoots(before: &[f64], now: &[f64]) -> bool {
    if before.is_empty() {
        return false;
    }
    let dot: f64 = before.iter().zip(now).map(|(a, b)| a * b).sum();
    let squared = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>();
    dot < 0.0 && squared(now) >= 0.81 * squared(before)
}

pub struct SensitivityAgent {
    spec: SensitivityAgentSpec,
    solver: QpSolver,
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    horizon: usize,
    moves: usize,
    nx: usize,
    nu: usize,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
    terminal_source: Vec<usize>,
    link_source: Vec<usize>,
    sample: Sample,
    started: bool,
    plan: Vec<f64>,
    /// x_1..x_N predicted from the plan and the peers' plans.
    states: Vec<f64>,
    /// c_k of the peers' latest plans (`coupling`), kept until they change.
    c: Vec<f64>,
    step: f64,
    /// The sensitivities' part on x_1..x_N (from the out-neighbours' last messages).
    state_sensitivity: Vec<f64>,
    received: HashMap<usize, Vec<f64>>,
    book: Book,
    counters: Counters,
    /// The agent's damping ω_i: the controller's, halved at each overshoot (0: not set yet).
    damping: f64,
    reductions: u64,
    /// Rounds in a row whose step overshot (`overshoots`).
    overshoots: u32,
    /// The last undamped step U^new − U of this sample (empty before its first).
    direction: Vec<f64>,
    saved: Round,
}

fn rows_times(x: &[f64], m: &DMatrix<f64>, rows: usize) -> Vec<f64> {
    // (rows, m.nrows()) · m, both row-major buffers.
    let (k, w) = (m.nrows(), m.ncols());
    let mut out = vec![0.0; rows * w];
    for r in 0..rows {
        for c in 0..w {
            out[r * w + c] = (0..k).map(|i| x[r * k + i] * m[(i, c)]).sum();
        }
    }
    out
}

impl SensitivityAgent {
    fn new(spec: SensitivityAgentSpec, model: &MpcSpec, solver: QpSolver) -> Result<Self> {
        let (a, b) = (model.a.clone(), model.b.clone());
        let (horizon, moves, nx, nu) = (model.horizon, model.control_horizon, a.nrows(), b.ncols());
        if spec.q.shape() != (nx, nx) || spec.p.shape() != (nx, nx) {
            return Err(HdmpcError::invalid("q", format!("({nx}, {nx}) q and p")));
        }
        let book = Book::new(spec.sources.clone(), spec.known.clone(), horizon)?;
        let terminal_source = spec
            .terminal
            .iter()
            .map(|(j, _)| book.source(*j, "sources"))
            .collect::<Result<Vec<_>>>()?;
        let link_source = spec
            .in_links
            .iter()
            .map(|l| book.source(l.peer, "sources"))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            u_min: model.u_min.as_slice().to_vec(),
            u_max: model.u_max.as_slice().to_vec(),
            spec,
            solver,
            a,
            b,
            horizon,
            moves,
            nx,
            nu,
            terminal_source,
            link_source,
            sample: Sample::zeros(nx, nu),
            started: false,
            plan: vec![0.0; horizon * nu],
            states: vec![0.0; horizon * nx],
            c: vec![0.0; horizon * nx],
            step: 0.0,
            state_sensitivity: vec![0.0; horizon * nx],
            received: HashMap::new(),
            book,
            counters: Counters::default(),
            damping: 0.0,
            reductions: 0,
            overshoots: 0,
            direction: Vec::new(),
            saved: Round::default(),
        })
    }

    fn start(&mut self, fresh: bool, targets: &[f64]) -> Result<()> {
        let (n, nu) = (self.horizon, self.nu);
        let fresh = fresh || !self.started;
        self.book.begin(fresh, targets)?;
        if fresh {
            let u_s = &self.sample.u_s;
            self.plan = (0..n * nu)
                .map(|k| u_s[k % nu].clamp(self.u_min[k % nu], self.u_max[k % nu]))
                .collect();
            self.started = true;
        } else {
            shift_rows(&mut self.plan, nu);
        }
        self.received.clear();
        self.direction.clear();
        self.overshoots = 0;
        self.state_sensitivity.iter_mut().for_each(|v| *v = 0.0);
        self.c = self.coupling();
        self.predict();
        Ok(())
    }

    /// c_k = d̂ + Σ_j B_ij u_j,k + A_ij x_j,k from the peers' latest plans, (N, n_x).
    fn coupling(&self) -> Vec<f64> {
        let (n, nx) = (self.horizon, self.nx);
        let mut c: Vec<f64> = (0..n * nx).map(|k| self.sample.d_hat[k % nx]).collect();
        for (link, &src) in self.spec.in_links.iter().zip(&self.link_source) {
            let plan = &self.book.plans[src];
            for (m, values) in [(&link.b, &plan.inputs), (&link.a, &plan.states)] {
                if let Some(m) = m {
                    let t = m.transpose();
                    for (ck, vk) in c.iter_mut().zip(rows_times(values, &t, n)) {
                        *ck += vk;
                    }
                }
            }
        }
        c
    }

    /// x_1..x_N from x̂, the plan's free moves (the last held) and the coupling.
    fn predict(&mut self) {
        let (n, nx, nu) = (self.horizon, self.nx, self.nu);
        let mut x = self.sample.x_hat.clone();
        for k in 0..n {
            let m = k.min(self.moves - 1);
            let u = &self.plan[m * nu..(m + 1) * nu];
            let next = &mut self.states[k * nx..(k + 1) * nx];
            for (i, xi) in next.iter_mut().enumerate() {
                let ax: f64 = (0..nx).map(|j| self.a[(i, j)] * x[j]).sum();
                let bu: f64 = (0..nu).map(|j| self.b[(i, j)] * u[j]).sum();
                *xi = ax + bu + self.c[k * nx + i];
            }
            x.copy_from_slice(next);
        }
    }

    /// μ_k = g_k + Aᵀμ_{k+1} for a gradient g on x_1..x_N: row k is ∂/∂c_k (N, n_x).
    fn adjoint(&self, gradient: &[f64]) -> Vec<f64> {
        let (n, nx) = (self.horizon, self.nx);
        let mut out = gradient.to_vec();
        for k in (0..n - 1).rev() {
            let (head, tail) = out.split_at_mut((k + 1) * nx);
            let (mu, row) = (&tail[..nx], &mut head[k * nx..]);
            for (i, r) in row.iter_mut().enumerate() {
                *r += (0..nx).map(|j| self.a[(j, i)] * mu[j]).sum::<f64>();
            }
        }
        out
    }

    /// Rows of an (N, w) per-step gradient seen from the N_c free moves (the last collects
    /// the rest).
    fn on_moves(&self, per_step: &[f64], w: usize) -> Vec<f64> {
        let mut out = per_step[..self.moves * w].to_vec();
        for k in self.moves..self.horizon {
            for c in 0..w {
                out[(self.moves - 1) * w + c] += per_step[k * w + c];
            }
        }
        out
    }

    fn ends(&self) -> Vec<DVector<f64>> {
        self.terminal_source
            .iter()
            .map(|&s| DVector::from_column_slice(&self.book.plans[s].end))
            .collect()
    }

    /// Σ_j 2 P_ij (x_jN − x_s,j): the terminal cross terms' gradient on x_iN, both shares.
    fn cross_gradient(&self) -> DVector<f64> {
        let mut out = DVector::zeros(self.nx);
        for ((_, p), end) in self.spec.terminal.iter().zip(self.ends()) {
            out += p * end * 2.0;
        }
        out
    }

    /// Step 3a: ∂(J_i + s_iᵀX_i)/∂(each in-neighbour's coupling variables), one message each.
    fn sensitivities(&self, out: &mut Bulk) {
        let (n, nx) = (self.horizon, self.nx);
        let cross = self.cross_gradient();
        let mut gradient = self.state_sensitivity.clone();
        for k in 0..n {
            let (w, dx) = (
                if k + 1 < n {
                    &self.spec.q
                } else {
                    &self.spec.p
                },
                &self.states[k * nx..],
            );
            for i in 0..nx {
                let wdx: f64 = (0..nx)
                    .map(|j| w[(j, i)] * (dx[j] - self.sample.x_s[j]))
                    .sum();
                let end = if k + 1 < n { 0.0 } else { cross[i] };
                gradient[k * nx + i] += 2.0 * wdx + end;
            }
        }
        let by_c = self.adjoint(&gradient);
        for link in &self.spec.in_links {
            let mut payload = Vec::new();
            if let Some(b) = &link.b {
                payload.extend(self.on_moves(&rows_times(&by_c, b, n), b.ncols()));
            }
            if let Some(a) = &link.a {
                payload.extend(rows_times(&by_c[nx..], a, n - 1));
            }
            out.push(self.spec.index, link.peer, payload);
        }
    }

    /// Keeps the newest sensitivity of each out-neighbour.
    fn hear(&mut self, inbox: &[(usize, &[f64])]) {
        for &(sender, payload) in inbox {
            self.received.insert(sender, payload.to_vec());
        }
    }

    /// Step 3b–c: the sensitivity-augmented local QP and the damped step (ω_i, at most
    /// `damping`, halved when the step overshoots); keeps its ∞-norm.
    fn improve(&mut self, damping: f64) -> Result<()> {
        let (n, nx, nu, nc) = (self.horizon, self.nx, self.nu, self.moves);
        let mut on_inputs = vec![0.0; nc * nu];
        let mut on_states = vec![0.0; n * nx];
        for &(peer, inputs, states) in &self.spec.out_links {
            let Some(payload) = self.received.get(&peer) else {
                continue;
            };
            let expected = nc * nu * usize::from(inputs) + (n - 1) * nx * usize::from(states);
            if payload.len() != expected {
                return Err(HdmpcError::dimension(
                    "sensitivity",
                    format!("({expected},) from agent {peer}"),
                    format!("({},)", payload.len()),
                ));
            }
            let (u_part, x_part) = payload.split_at(if inputs { nc * nu } else { 0 });
            for (v, s) in on_inputs.iter_mut().zip(u_part) {
                *v += s;
            }
            for (v, s) in on_states[..(n - 1) * nx].iter_mut().zip(x_part) {
                *v += s;
            }
        }
        self.state_sensitivity.copy_from_slice(&on_states);
        let cross = self.cross_gradient();
        for i in 0..nx {
            on_states[(n - 1) * nx + i] += cross[i];
        }
        let through = self.adjoint(&on_states);
        let per_step = rows_times(&through, &self.b, n);
        let mut u_lin = vec![0.0; n * nu];
        for (k, (g, s)) in self
            .on_moves(&per_step, nu)
            .iter()
            .zip(&on_inputs)
            .enumerate()
        {
            u_lin[k] = g + s;
        }
        let params = MpcParams {
            x0: self.sample.x_hat.clone(),
            x_ref: self.sample.x_s.clone(),
            u_ref: self.sample.u_s.clone(),
            c: self.c.clone(),
            u_lin,
            ..Default::default()
        };
        let sol = self.solver.solve(&params)?;
        self.counters.record(&sol);
        if self.damping == 0.0 || self.damping > damping {
            self.damping = damping;
        }
        let direction: Vec<f64> = sol
            .inputs
            .iter()
            .zip(&self.plan)
            .map(|(new, u)| new - u)
            .collect();
        // Twice in a row: a single overshoot happens in a transient of a converging iteration
        // (an active set changing: four-tank, ω = 0.25, 4 of 2400 samples); a persistent one is
        // a mode the damping barely contracts, or not at all.
        self.overshoots = if overshoots(&self.direction, &direction) {
            self.overshoots + 1
        } else {
            0
        };
        if self.overshoots == OVERSHOOTS_TO_HALVE && self.damping > damping * SMALLEST_DAMPING {
            self.damping *= 0.5;
            self.reductions += 1;
            self.overshoots = 0;
        }
        self.direction = direction;
        let omega = self.damping;
        let mut step = 0.0_f64;
        for (u, new) in self.plan.iter_mut().zip(&sol.inputs) {
            let updated = (1.0 - omega) * *u + omega * new;
            step = step.max((updated - *u).abs());
            *u = updated;
        }
        self.step = step;
        self.predict();
        Ok(())
    }

    /// The plan as each peer of the audience uses it, with the step taken (if any).
    fn announce(&self, step: Option<f64>, out: &mut Bulk) {
        let (n, nx, nu) = (self.horizon, self.nx, self.nu);
        for l in &self.spec.audience {
            let mut payload =
                Vec::with_capacity(l.size(self.moves, n, usize::from(step.is_some())));
            if l.inputs > 0 {
                payload.extend_from_slice(&self.plan[..self.moves * nu]);
            }
            if l.states > 0 {
                payload.extend_from_slice(&self.sample.x_hat);
                payload.extend_from_slice(&self.states[..(n - 1) * nx]);
            }
            if l.end > 0 {
                let last = &self.states[(n - 1) * nx..];
                payload.extend(last.iter().zip(&self.sample.x_s).map(|(x, s)| x - s));
            }
            payload.extend(step);
            out.push(self.spec.index, l.peer, payload);
        }
    }

    /// Takes the peers' newest plans; returns the largest step among them (0 if none).
    fn receive_plans(&mut self, inbox: &[(usize, &[f64])], with_step: bool) -> Result<f64> {
        let mut largest = 0.0_f64;
        for &(sender, payload) in inbox {
            let source = self.book.source(sender, "plan")?;
            let tail = self
                .book
                .read(source, payload, self.moves, usize::from(with_step))?;
            if let Some(&s) = tail.first() {
                largest = largest.max(s);
            }
        }
        if !inbox.is_empty() {
            self.c = self.coupling();
        }
        Ok(largest)
    }
}

impl Member for SensitivityAgent {
    fn index(&self) -> usize {
        self.spec.index
    }

    fn sample_mut(&mut self) -> &mut Sample {
        &mut self.sample
    }

    fn begin(&mut self, fresh: bool, targets: &[f64]) -> Result<()> {
        self.start(fresh, targets)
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
        self.damping = 0.0;
    }

    fn counters(&self) -> &Counters {
        &self.counters
    }

    fn solver(&self) -> &QpSolver {
        &self.solver
    }

    fn solver_mut(&mut self) -> &mut QpSolver {
        &mut self.solver
    }

    fn save(&mut self) {
        self.saved = Round {
            plan: self.plan.clone(),
            states: self.states.clone(),
            c: self.c.clone(),
            step: self.step,
            state_sensitivity: self.state_sensitivity.clone(),
            received: self.received.clone(),
            plans: self.book.plans.clone(),
            direction: self.direction.clone(),
            overshoots: self.overshoots,
        };
    }

    fn restore(&mut self) {
        let r = &self.saved;
        self.plan.clone_from(&r.plan);
        self.states.clone_from(&r.states);
        self.c.clone_from(&r.c);
        self.step = r.step;
        self.state_sensitivity.clone_from(&r.state_sensitivity);
        self.received.clone_from(&r.received);
        self.book.plans.clone_from(&r.plans);
        self.direction.clone_from(&r.direction);
        self.overshoots = r.overshoots;
    }
}

/// The sensitivity-driven agents of one group.
pub type SensitivityGroup = Group<SensitivityAgent>;

impl Group<SensitivityAgent> {
    /// Adds an agent whose local QP is `model` (its own inputs only; N_c free moves).
    pub fn add(
        &mut self,
        spec: SensitivityAgentSpec,
        model: &MpcSpec,
        solver: QpSolver,
    ) -> Result<()> {
        self.insert(SensitivityAgent::new(spec, model, solver)?)
    }

    /// The plans of the agents in `mask`, without a step (the start of the sample).
    pub fn announce(&self, mask: &[bool]) -> Result<Bulk> {
        self.gather(mask, |a, out| a.announce(None, out))
    }

    /// Step 3a for the agents in `mask`, on `threads` threads.
    pub fn sensitivities(&mut self, mask: &[bool], threads: usize) -> Result<Bulk> {
        self.gather_each(mask, threads, |a, out| {
            a.predict();
            a.sensitivities(out);
            Ok(())
        })
    }

    /// Every agent keeps the sensitivities it received (one that is not iterating uses them
    /// when it wakes); the agents in `mask` take step 3b–c (their QPs on `threads`
    /// threads). Returns every agent's last step and the plans sent.
    pub fn improve(
        &mut self,
        mask: &[bool],
        sensitivities: &Bulk,
        damping: f64,
        threads: usize,
    ) -> Result<(Vec<f64>, Bulk)> {
        self.check(mask)?;
        if !(damping > 0.0 && damping <= 1.0) {
            return Err(HdmpcError::invalid("damping", "a value in (0, 1]"));
        }
        let inboxes = self.inboxes(sensitivities);
        for (a, inbox) in self.agents.iter_mut().zip(&inboxes) {
            a.hear(inbox);
        }
        let out = self.gather_each(mask, threads, |a, out| {
            a.improve(damping)?;
            a.announce(Some(a.step), out);
            Ok(())
        })?;
        Ok((self.agents.iter().map(|a| a.step).collect(), out))
    }

    /// Steps whose damping was halved (`SensitivityAgent::improve`), over the group's agents.
    pub fn damping_reductions(&self) -> u64 {
        self.agents.iter().map(|a| a.reductions).sum()
    }

    /// Each agent's damping ω_i in use (0 before its first step).
    pub fn dampings(&self) -> Vec<f64> {
        self.agents.iter().map(|a| a.damping).collect()
    }

    /// The agents in `mask` take their peers' newest plans (on `threads` threads); returns
    /// the largest step each heard (0 for the others).
    pub fn receive_plans(
        &mut self,
        mask: &[bool],
        plans: &Bulk,
        with_step: bool,
        threads: usize,
    ) -> Result<Vec<f64>> {
        let inboxes = self.inboxes(plans);
        let heard = self.each_with(mask, threads, &inboxes, |a, inbox| {
            a.receive_plans(inbox, with_step)
        })?;
        Ok(Self::spread(mask, heard, 0.0))
    }
}
