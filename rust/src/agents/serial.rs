//! Serial DMPC (Negenborn, De Schutter & Hellendoorn, Eng. Appl. Artif. Intell. 21, 2008): the
//! numerics of `hdmpc.controllers.serial`'s sweep for every agent of a group: the
//! augmented-Lagrangian local QPs (`copying`), the iterate messages and the multiplier updates.
//! The colouring, the sweep order and the stopping test stay in Python.

use super::copying::{CopyingCore, CopyingScheme, CopyingSpec, CoreCheckpoint};
use super::group::Group;
use super::peers::PlanLayout;
use super::{shift_rows, Bulk};
use crate::error::{HdmpcError, Result};
use crate::qp::{MpcSpec, QpSolver};
use std::collections::BTreeMap;

/// An out-neighbour's copy of this agent's inputs and/or states, and the multipliers of the
/// consistency constraints on it (mirrored: they follow from the copies it sends).
#[derive(Clone, Debug, Default)]
struct TheirCopy {
    inputs: Vec<f64>,
    states: Vec<f64>,
    inputs_multiplier: Vec<f64>,
    states_multiplier: Vec<f64>,
}

/// What a serial agent is besides its local QP.
#[derive(Clone, Debug)]
pub struct SerialAgentSpec {
    pub copying: CopyingSpec,
    /// The iterate message to every peer: what it uses of this agent's plan (the copies of
    /// that peer's variables follow).
    pub peers: Vec<PlanLayout>,
}

/// What a serial agent carries from sweep to sweep and sample to sample besides its core.
#[derive(Clone, Debug, Default)]
struct Carried {
    multipliers: Vec<Vec<f64>>,
    copies: Vec<Vec<f64>>,
    theirs: Vec<TheirCopy>,
}

pub struct SerialAgent {
    core: CopyingCore,
    peers: Vec<PlanLayout>,
    penalty: f64,
    carried: Carried,
    saved: (CoreCheckpoint, Carried),
    /// Iterates delivered and not read yet, by sender (the newest wins).
    pending: BTreeMap<usize, Vec<f64>>,
}

impl SerialAgent {
    /// Reads the iterates delivered since the last read: the senders' plans into the book,
    /// their copies of this agent's variables.
    fn read(&mut self) -> Result<()> {
        let pending = std::mem::take(&mut self.pending);
        let (n, nx, nu) = (self.core.horizon, self.core.nx, self.core.nu);
        for (sender, payload) in pending {
            let rest = match self.core.book.source(sender, "iterate") {
                Ok(k) => self.core.book.read_prefix(k, &payload, n)?,
                Err(_) => payload.as_slice(),
            };
            let Some(t) = self
                .core
                .spec
                .copied_by
                .iter()
                .position(|b| b.agent == sender)
            else {
                continue;
            };
            let by = self.core.spec.copied_by[t];
            let expected = n * (nu * usize::from(by.inputs) + nx * usize::from(by.states));
            if rest.len() != expected {
                return Err(HdmpcError::dimension(
                    "iterate",
                    format!("({expected},) copies from agent {sender}"),
                    format!("({},)", rest.len()),
                ));
            }
            let (u_part, x_part) = rest.split_at(if by.inputs { n * nu } else { 0 });
            let their = &mut self.carried.theirs[t];
            if by.inputs {
                their.inputs = u_part.to_vec();
            }
            if by.states {
                their.states = x_part.to_vec();
            }
        }
        Ok(())
    }

    /// The augmented-Lagrangian QP over (U_i, ṽ_i) at the peers' newest iterates.
    fn solve(&mut self) -> Result<()> {
        self.read()?;
        let (pen, c) = (self.penalty, &self.core);
        let (n, nx, nu, w) = (c.horizon, c.nx, c.nu, c.width);
        let (mut lin, mut lin_x) = c.base_terms();
        for (by, t) in c.spec.copied_by.iter().zip(&self.carried.theirs) {
            if by.inputs {
                for k in 0..n {
                    for i in 0..nu {
                        let at = k * nu + i;
                        lin[k * w + i] += -pen * t.inputs[at] - t.inputs_multiplier[at];
                    }
                }
            }
            if by.states {
                // On x_1..x_N−1; the own-state penalty built into Q is centred on x_s.
                for k in 0..n - 1 {
                    for i in 0..nx {
                        let at = (k + 1) * nx + i;
                        lin_x[k * nx + i] +=
                            -pen * t.states[at] - t.states_multiplier[at] + pen * c.sample.x_s[i];
                    }
                }
            }
        }
        for (b, blk) in c.spec.blocks.iter().enumerate() {
            let (value, m, bw) = (
                c.peer_value(b),
                &self.carried.multipliers[b],
                blk.columns.len(),
            );
            for k in 0..n {
                for j in 0..bw {
                    lin[k * w + blk.columns.start + j] = -pen * value[k * bw + j] + m[k * bw + j];
                }
            }
        }
        self.core.solve(lin, &lin_x)?;
        self.carried.copies = (0..self.core.spec.blocks.len())
            .map(|b| self.core.copy(b))
            .collect();
        Ok(())
    }

    /// The iterate for each peer: what it uses of the plan, then this agent's copies of its
    /// variables; none where that is empty.
    fn iterates(&self, out: &mut Bulk) {
        let c = &self.core;
        for l in &self.peers {
            let mut payload = Vec::new();
            if l.inputs > 0 {
                payload.extend_from_slice(&c.plan);
            }
            if l.states > 0 {
                payload.extend(c.trajectory());
            }
            if l.end > 0 {
                payload.extend(c.end());
            }
            payload.extend(c.copies_of(l.peer));
            if !payload.is_empty() {
                out.push(c.spec.index, l.peer, payload);
            }
        }
    }

    /// λ_ij += c (ṽ_ij − Z_j) and the mirrored λ_ki of the out-neighbours; returns the largest
    /// mismatch ‖ṽ_ij − Z_j‖∞.
    fn update_multipliers(&mut self) -> Result<f64> {
        self.read()?;
        let (pen, c) = (self.penalty, &self.core);
        let mut mismatch = 0.0_f64;
        for (b, m) in self.carried.multipliers.iter_mut().enumerate() {
            for ((mk, copy), value) in m
                .iter_mut()
                .zip(&self.carried.copies[b])
                .zip(c.peer_value(b))
            {
                let gap = copy - value;
                *mk += pen * gap;
                mismatch = mismatch.max(gap.abs());
            }
        }
        let (plan, trajectory) = (c.own_value(false), c.own_value(true));
        for (by, t) in c.spec.copied_by.iter().zip(&mut self.carried.theirs) {
            if by.inputs {
                for ((m, copy), own) in t.inputs_multiplier.iter_mut().zip(&t.inputs).zip(&plan) {
                    *m += pen * (copy - own);
                }
            }
            if by.states {
                for ((m, copy), own) in t
                    .states_multiplier
                    .iter_mut()
                    .zip(&t.states)
                    .zip(&trajectory)
                {
                    *m += pen * (copy - own);
                }
            }
        }
        Ok(mismatch)
    }
}

impl CopyingScheme for SerialAgent {
    fn core(&self) -> &CopyingCore {
        &self.core
    }

    fn core_mut(&mut self) -> &mut CopyingCore {
        &mut self.core
    }

    fn save(&mut self) {
        self.saved = (self.core.checkpoint(), self.carried.clone());
    }

    /// Iterates of the void sweep not read yet are dropped with it.
    fn restore(&mut self) {
        self.core.rewind(&self.saved.0);
        self.carried.clone_from(&self.saved.1);
        self.pending.clear();
    }

    fn carry(&mut self, fresh: bool) {
        let c = &self.core;
        let (nx, nu) = (c.nx, c.nu);
        if fresh {
            self.carried.copies = (0..c.spec.blocks.len())
                .map(|b| c.peer_value(b).to_vec())
                .collect();
            self.carried.multipliers = self
                .carried
                .copies
                .iter()
                .map(|v| vec![0.0; v.len()])
                .collect();
            self.carried.theirs = c
                .spec
                .copied_by
                .iter()
                .map(|by| {
                    let inputs = if by.inputs {
                        c.own_value(false)
                    } else {
                        Vec::new()
                    };
                    let states = if by.states {
                        c.own_value(true)
                    } else {
                        Vec::new()
                    };
                    TheirCopy {
                        inputs_multiplier: vec![0.0; inputs.len()],
                        states_multiplier: vec![0.0; states.len()],
                        inputs,
                        states,
                    }
                })
                .collect();
        } else {
            for (v, b) in self.carried.copies.iter_mut().zip(&c.spec.blocks) {
                shift_rows(v, b.columns.len());
            }
            for (v, b) in self.carried.multipliers.iter_mut().zip(&c.spec.blocks) {
                shift_rows(v, b.columns.len());
            }
            for t in &mut self.carried.theirs {
                shift_rows(&mut t.inputs, nu);
                shift_rows(&mut t.inputs_multiplier, nu);
                shift_rows(&mut t.states, nx);
                shift_rows(&mut t.states_multiplier, nx);
            }
        }
        self.pending.clear();
    }
}

/// The serial agents of one group.
pub type SerialGroup = Group<SerialAgent>;

impl Group<SerialAgent> {
    /// Adds an agent whose local QP is `model` (own inputs first, `nu` of them, then the
    /// copies' columns; the c/2 penalties built into its weights), `penalty` its c.
    pub fn add(
        &mut self,
        spec: SerialAgentSpec,
        model: &MpcSpec,
        solver: QpSolver,
        nu: usize,
        penalty: f64,
    ) -> Result<()> {
        if !(penalty.is_finite() && penalty > 0.0) {
            return Err(HdmpcError::invalid("penalty", "a finite c > 0"));
        }
        self.insert(SerialAgent {
            core: CopyingCore::new(spec.copying, model, solver, nu)?,
            peers: spec.peers,
            penalty,
            carried: Carried::default(),
            saved: Default::default(),
            pending: BTreeMap::new(),
        })
    }

    /// Hands each agent of the group the iterates sent to it (read when it next solves or
    /// updates its multipliers).
    pub fn deliver(&mut self, iterates: &Bulk) {
        let inboxes = self.inboxes(iterates);
        for (a, inbox) in self.agents.iter_mut().zip(inboxes) {
            for (sender, payload) in inbox {
                a.pending.insert(sender, payload.to_vec());
            }
        }
    }

    /// One stage of the sweep: the agents in `mask` (not coupled to each other) read what
    /// was delivered and solve (on `threads` threads); their iterates.
    pub fn solve(&mut self, mask: &[bool], threads: usize) -> Result<Bulk> {
        self.gather_each(mask, threads, |a, out| {
            a.solve()?;
            a.iterates(out);
            Ok(())
        })
    }

    /// The end of a sweep for the agents in `mask` (on `threads` threads): the mismatch of
    /// each (0 for the others).
    pub fn update_multipliers(&mut self, mask: &[bool], threads: usize) -> Result<Vec<f64>> {
        let mismatches = self.each_map(mask, threads, SerialAgent::update_multipliers)?;
        Ok(Self::spread(mask, mismatches, 0.0))
    }
}
