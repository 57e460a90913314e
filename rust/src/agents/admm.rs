//! Consensus ADMM on the interconnection variables (Boyd et al. 2011, §7; Conte, Summers,
//! Zeilinger, Morari & Jones, CDC 2012): the numerics of `hdmpc.controllers.admm`'s steps a–c
//! for every agent of a group. The algorithm box, the stopping test and the messages' fate stay
//! in Python; this is what each agent computes between two messages.
//!
//! The local QP (`copying`) has ρ/2‖·‖² on the copies and on the agent's own copied variables
//! built in; the multipliers and consensus values enter each solve as linear terms.

use super::copying::{CopyingCore, CopyingScheme, CopyingSpec, CoreCheckpoint};
use super::group::Group;
use super::peers::PlanLayout;
use super::{shift_rows, Bulk};
use crate::error::{HdmpcError, Result};
use crate::qp::{MpcSpec, QpSolver};

/// What an ADMM agent is besides its local QP.
#[derive(Clone, Debug)]
pub struct AdmmAgentSpec {
    pub copying: CopyingSpec,
    /// Whether out-neighbours copy its inputs / its states: the consensus variables it owns.
    pub owns_inputs: bool,
    pub owns_states: bool,
    /// The peers that receive its consensus values (out-neighbours and terminal peers).
    pub audience: Vec<PlanLayout>,
}

/// What an agent carries from round to round and sample to sample besides its core: its
/// consensus values and scaled duals.
#[derive(Clone, Debug, Default)]
struct Carried {
    z_inputs: Vec<f64>,
    z_states: Vec<f64>,
    y_inputs: Vec<f64>,
    y_states: Vec<f64>,
    y_copies: Vec<Vec<f64>>,
}

/// One agent: its local QP, its consensus values z and scaled duals y (carried from sample to
/// sample, shifted).
pub struct AdmmAgent {
    core: CopyingCore,
    saved: (CoreCheckpoint, Carried),
    owns_inputs: bool,
    owns_states: bool,
    audience: Vec<PlanLayout>,
    rho: f64,
    carried: Carried,
    /// A linear term on its own inputs (N, n_u) set between rounds by a layer above the agents
    /// (the exchange coordinator of the joint rows); empty: none.
    input_terms: Vec<f64>,
}

impl AdmmAgent {
    /// Its copies to their owners, one message per owner.
    fn send_copies(&self, out: &mut Bulk) {
        let mut owners: Vec<usize> = Vec::new();
        for b in &self.core.spec.blocks {
            if !owners.contains(&b.owner) {
                owners.push(b.owner);
            }
        }
        for o in owners {
            out.push(self.core.spec.index, o, self.core.copies_of(o));
        }
    }

    /// Step a: the local QP with the linear terms of `terms`.
    fn solve(&mut self) -> Result<()> {
        let (lin, lin_x) = self.terms();
        self.core.solve(lin, &lin_x)
    }

    /// Step a's linear terms: the copying core's (`CopyingCore::base_terms`) plus
    /// y_iᵀZ_i − ρ z_iᵀZ_i and, per copy, y_ijᵀṽ_ij − ρ z_jᵀṽ_ij; (on the QP's inputs (N, width),
    /// on x_1..x_N (N, n_x)).
    fn terms(&self) -> (Vec<f64>, Vec<f64>) {
        let (rho, c) = (self.rho, &self.core);
        let (n, nx, nu, w) = (c.horizon, c.nx, c.nu, c.width);
        let (mut lin, mut lin_x) = c.base_terms();
        if self.owns_inputs {
            for k in 0..n {
                for i in 0..nu {
                    lin[k * w + i] +=
                        self.carried.y_inputs[k * nu + i] - rho * self.carried.z_inputs[k * nu + i];
                }
            }
        }
        if self.owns_states {
            // On x_1..x_N−1; the ρ/2 built into Q is centred on x_s, so ρ x_s cancels it there.
            for k in 0..n - 1 {
                for i in 0..nx {
                    let at = (k + 1) * nx + i;
                    lin_x[k * nx + i] += self.carried.y_states[at]
                        - rho * self.carried.z_states[at]
                        + rho * c.sample.x_s[i];
                }
            }
        }
        for (k, term) in self.input_terms.chunks(nu).enumerate() {
            for (i, t) in term.iter().enumerate() {
                lin[k * w + i] += t;
            }
        }
        for (b, blk) in c.spec.blocks.iter().enumerate() {
            let (value, y, bw) = (
                c.peer_value(b),
                &self.carried.y_copies[b],
                blk.columns.len(),
            );
            for k in 0..n {
                for j in 0..bw {
                    lin[k * w + blk.columns.start + j] = y[k * bw + j] - rho * value[k * bw + j];
                }
            }
        }
        (lin, lin_x)
    }

    /// Step b: z ← the mean of the own value and the copies received; returns (r², s²,
    /// entries summed).
    fn average(&mut self, received: &[(usize, &[f64])]) -> Result<[f64; 3]> {
        let c = &self.core;
        let (n, nx, nu) = (c.horizon, c.nx, c.nu);
        let mut inputs: Vec<&[f64]> = Vec::new();
        let mut states: Vec<&[f64]> = Vec::new();
        for &(sender, payload) in received {
            let by = c
                .spec
                .copied_by
                .iter()
                .find(|b| b.agent == sender)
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
        let mut out = [0.0; 3];
        if self.owns_inputs {
            consensus(
                self.rho,
                &c.plan,
                &inputs,
                &mut self.carried.z_inputs,
                &mut out,
            );
        }
        if self.owns_states {
            consensus(
                self.rho,
                &c.trajectory(),
                &states,
                &mut self.carried.z_states,
                &mut out,
            );
        }
        Ok(out)
    }

    /// The consensus values (with the terminal deviation) for one peer of the audience.
    fn consensus_for(&self, layout: &PlanLayout) -> Vec<f64> {
        let c = &self.core;
        let mut out = Vec::with_capacity(layout.size(c.horizon, c.horizon, 0));
        if layout.inputs > 0 {
            out.extend(if self.owns_inputs {
                self.carried.z_inputs.clone()
            } else {
                c.plan.clone()
            });
        }
        if layout.states > 0 {
            out.extend(if self.owns_states {
                self.carried.z_states.clone()
            } else {
                c.trajectory()
            });
        }
        if layout.end > 0 {
            out.extend(c.end());
        }
        out
    }

    /// Step c, after the owners' consensus values arrived.
    fn update_duals(&mut self, received: &[(usize, &[f64])]) -> Result<()> {
        let horizon = self.core.horizon;
        let mut heard = Vec::with_capacity(received.len());
        for &(sender, payload) in received {
            let source = self.core.book.source(sender, "consensus")?;
            self.core.book.read(source, payload, horizon, 0)?;
            heard.push(sender);
        }
        let (rho, c) = (self.rho, &self.core);
        if self.owns_inputs {
            for ((y, u), z) in self
                .carried
                .y_inputs
                .iter_mut()
                .zip(&c.plan)
                .zip(&self.carried.z_inputs)
            {
                *y += rho * (u - z);
            }
        }
        if self.owns_states {
            for ((y, x), z) in self
                .carried
                .y_states
                .iter_mut()
                .zip(&c.trajectory())
                .zip(&self.carried.z_states)
            {
                *y += rho * (x - z);
            }
        }
        // A copy's dual moves only with a consensus value of this round (an owner in an
        // outage sends none): a stale z must not act as a fresh one.
        for (b, y) in self.carried.y_copies.iter_mut().enumerate() {
            if !heard.contains(&c.spec.blocks[b].owner) {
                continue;
            }
            for ((yk, copy), value) in y.iter_mut().zip(c.copy(b)).zip(c.peer_value(b)) {
                *yk += rho * (copy - value);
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
    let squared =
        |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
    for v in std::iter::once(own).chain(copies.iter().copied()) {
        out[0] += squared(v, &mean);
    }
    out[1] += rho * rho * count * squared(&mean, z);
    out[2] += mean.len() as f64 * count;
    z.copy_from_slice(&mean);
}

impl CopyingScheme for AdmmAgent {
    fn core(&self) -> &CopyingCore {
        &self.core
    }

    fn core_mut(&mut self) -> &mut CopyingCore {
        &mut self.core
    }

    fn save(&mut self) {
        self.saved = (self.core.checkpoint(), self.carried.clone());
    }

    fn restore(&mut self) {
        self.core.rewind(&self.saved.0);
        self.carried.clone_from(&self.saved.1);
    }

    fn carry(&mut self, fresh: bool) {
        let c = &self.core;
        if fresh {
            self.carried.z_inputs = if self.owns_inputs {
                c.plan.clone()
            } else {
                Vec::new()
            };
            self.carried.z_states = if self.owns_states {
                c.trajectory()
            } else {
                Vec::new()
            };
            self.carried.y_inputs = vec![0.0; self.carried.z_inputs.len()];
            self.carried.y_states = vec![0.0; self.carried.z_states.len()];
            for y in &mut self.carried.y_copies {
                y.iter_mut().for_each(|v| *v = 0.0);
            }
        } else {
            let (nx, nu) = (c.nx, c.nu);
            shift_rows(&mut self.carried.z_inputs, nu);
            shift_rows(&mut self.carried.y_inputs, nu);
            shift_rows(&mut self.carried.z_states, nx);
            shift_rows(&mut self.carried.y_states, nx);
            for (y, b) in self.carried.y_copies.iter_mut().zip(&c.spec.blocks) {
                shift_rows(y, b.columns.len());
            }
        }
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
        solver: QpSolver,
        nu: usize,
        rho: f64,
    ) -> Result<()> {
        if !(rho.is_finite() && rho > 0.0) {
            return Err(HdmpcError::invalid("penalty", "a finite ρ > 0"));
        }
        let core = CopyingCore::new(spec.copying, model, solver, nu)?;
        let y_copies = core
            .spec
            .blocks
            .iter()
            .map(|b| vec![0.0; core.horizon * b.columns.len()])
            .collect();
        self.insert(AdmmAgent {
            core,
            saved: Default::default(),
            owns_inputs: spec.owns_inputs,
            owns_states: spec.owns_states,
            audience: spec.audience,
            rho,
            carried: Carried {
                y_copies,
                ..Default::default()
            },
            input_terms: Vec::new(),
        })
    }

    /// Agent k's linear term on its own inputs for the next solves, (N, n_u) row by row.
    pub fn set_input_terms(&mut self, k: usize, terms: &[f64]) -> Result<()> {
        let a = self.agent(k)?;
        let expected = a.core.horizon * a.core.nu;
        if terms.len() != expected {
            return Err(HdmpcError::dimension(
                "terms",
                format!("({expected},)"),
                format!("({},)", terms.len()),
            ));
        }
        if terms.iter().any(|t| !t.is_finite()) {
            return Err(HdmpcError::NonFinite { arg: "terms" });
        }
        a.input_terms = terms.to_vec();
        Ok(())
    }

    /// Step a for the agents in `mask`; the copies for their owners.
    pub fn solve(&mut self, mask: &[bool], threads: usize) -> Result<Bulk> {
        self.gather_each(mask, threads, |a, out| {
            a.solve()?;
            a.send_copies(out);
            Ok(())
        })
    }

    /// Agent k's step a as a caller solving its local QP elsewhere needs it (the nonlinear
    /// agents of `hdmpc.controllers.admm_nmpc`): the linear terms (`AdmmAgent::terms`, on the
    /// inputs (N, width) and on x_1..x_N (N, n_x)), and the iterate: its plan with the values
    /// it heard of its copies' owners in their columns (N, width), and its states x_1..x_N.
    pub fn step_terms(&self, k: usize) -> Result<[Vec<f64>; 4]> {
        let a = self.member(k)?;
        let (lin, lin_x) = a.terms();
        let c = &a.core;
        let (n, nu, w) = (c.horizon, c.nu, c.width);
        let mut point = vec![0.0; n * w];
        for kk in 0..n {
            point[kk * w..kk * w + nu].copy_from_slice(&c.plan[kk * nu..(kk + 1) * nu]);
        }
        for (b, blk) in c.spec.blocks.iter().enumerate() {
            let (value, bw) = (c.peer_value(b), blk.columns.len());
            for kk in 0..n {
                point[kk * w + blk.columns.start..kk * w + blk.columns.end]
                    .copy_from_slice(&value[kk * bw..(kk + 1) * bw]);
            }
        }
        Ok([lin, lin_x, point, c.states.clone()])
    }

    /// Step a with the local QPs solved elsewhere: each agent in `mask`, in the group's order,
    /// takes its solution (inputs and copies (N, width), states x_1..x_N (N, n_x)) from
    /// `solutions`; the copies for their owners.
    pub fn take_solutions(
        &mut self,
        mask: &[bool],
        solutions: &[(Vec<f64>, Vec<f64>)],
    ) -> Result<Bulk> {
        self.check(mask)?;
        let taking = mask.iter().filter(|&&on| on).count();
        if solutions.len() != taking {
            return Err(HdmpcError::dimension(
                "solutions",
                format!("{taking} (one per agent in the mask)"),
                format!("{}", solutions.len()),
            ));
        }
        let agents = self.agents.iter_mut().zip(mask).filter(|(_, &on)| on);
        for ((a, _), (full, states)) in agents.zip(solutions) {
            a.core.take_solution(full, states)?;
        }
        self.copies(mask)
    }

    /// The copies the agents in `mask` send their owners.
    fn copies(&self, mask: &[bool]) -> Result<Bulk> {
        self.gather(mask, AdmmAgent::send_copies)
    }

    /// Step b for the agents in `mask` (on `threads` threads): (r², s², entries) each, and the
    /// consensus values for their audiences.
    pub fn average(
        &mut self,
        mask: &[bool],
        copies: &Bulk,
        threads: usize,
    ) -> Result<(Vec<[f64; 3]>, Bulk)> {
        let inboxes = self.inboxes(copies);
        let (residuals, parts): (Vec<_>, Vec<_>) = self
            .each_with(mask, threads, &inboxes, |a, inbox| {
                let residual = a.average(inbox)?;
                let mut out = Bulk::default();
                for layout in &a.audience {
                    out.push(a.core.spec.index, layout.peer, a.consensus_for(layout));
                }
                Ok((residual, out))
            })?
            .into_iter()
            .unzip();
        Ok((residuals, Bulk::concat(parts)))
    }

    /// Step c for the agents in `mask` (on `threads` threads).
    pub fn update_duals(&mut self, mask: &[bool], consensus: &Bulk, threads: usize) -> Result<()> {
        let inboxes = self.inboxes(consensus);
        self.each_with(mask, threads, &inboxes, |a, inbox| a.update_duals(inbox))
            .map(drop)
    }
}
