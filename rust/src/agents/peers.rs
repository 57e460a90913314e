//! What every agent of an engine keeps of a sample and of its peers, whatever the scheme.

use super::shift_rows;
use crate::error::{HdmpcError, Result};
use crate::qp::MpcSolution;
use std::ops::Range;

/// The layout of a plan message between an agent and `peer`: widths of the inputs, the states
/// x_0..x_N−1 (N rows) and the terminal deviation x_N − x_s; 0 where absent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlanLayout {
    pub peer: usize,
    pub inputs: usize,
    pub states: usize,
    pub end: usize,
}

impl PlanLayout {
    /// Floats in a message whose inputs take `input_rows` rows, plus `extra` scheme floats.
    pub fn size(&self, input_rows: usize, horizon: usize, extra: usize) -> usize {
        input_rows * self.inputs + horizon * self.states + self.end + extra
    }
}

/// A peer's plan as an agent last heard it: inputs (N rows), states x_0..x_N−1, terminal
/// deviation.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PeerPlan {
    pub inputs: Vec<f64>,
    pub states: Vec<f64>,
    pub end: Vec<f64>,
}

/// A peer whose plan an agent keeps: its messages' layout, and where its steady target sits in
/// the target layer's message to the agent (the plan a fresh book starts from).
#[derive(Clone, Debug, PartialEq)]
pub struct Source {
    pub layout: PlanLayout,
    /// The peer's x_s and u_s among the target message's entries.
    pub x_s: Range<usize>,
    pub u_s: Range<usize>,
    /// The peer's input limits (deviations): its held target is clipped to them.
    pub u_min: Vec<f64>,
    pub u_max: Vec<f64>,
}

/// The peers' plans of one agent, one per source, kept from sample to sample.
#[derive(Clone, Debug)]
pub struct Book {
    pub layouts: Vec<PlanLayout>,
    pub plans: Vec<PeerPlan>,
    sources: Vec<Source>,
    /// (source, its states?) whose first row the agent's estimator is told was applied.
    known: Vec<(usize, bool)>,
    horizon: usize,
}

impl Book {
    pub fn new(sources: Vec<Source>, known: Vec<(usize, bool)>, horizon: usize) -> Result<Self> {
        if let Some(&(k, _)) = known.iter().find(|(k, _)| *k >= sources.len()) {
            return Err(HdmpcError::invalid(
                "known",
                format!("sources below {}, got {k}", sources.len()),
            ));
        }
        for s in &sources {
            if s.u_min.len() != s.u_s.len() || s.u_max.len() != s.u_s.len() {
                return Err(HdmpcError::invalid(
                    "sources",
                    format!("input limits of {} entries", s.u_s.len()),
                ));
            }
        }
        Ok(Self {
            layouts: sources.iter().map(|s| s.layout).collect(),
            plans: vec![PeerPlan::default(); sources.len()],
            sources,
            known,
            horizon,
        })
    }

    /// Where `peer` is among the sources.
    pub fn source(&self, peer: usize, what: &'static str) -> Result<usize> {
        self.layouts
            .iter()
            .position(|l| l.peer == peer)
            .ok_or_else(|| {
                HdmpcError::invalid(what, format!("a message from a source, not {peer}"))
            })
    }

    /// Reads source k's plan from a payload whose inputs hold `input_rows` rows (the last
    /// held over the remaining steps) and which ends with `extra` scheme floats (returned).
    pub fn read<'p>(
        &mut self,
        k: usize,
        payload: &'p [f64],
        input_rows: usize,
        extra: usize,
    ) -> Result<&'p [f64]> {
        let (l, n) = (self.layouts[k], self.horizon);
        let expected = l.size(input_rows, n, extra);
        if payload.len() != expected {
            return Err(HdmpcError::dimension(
                "payload",
                format!("({expected},) from agent {}", l.peer),
                format!("({},)", payload.len()),
            ));
        }
        let (inputs, rest) = payload.split_at(input_rows * l.inputs);
        let (states, rest) = rest.split_at(n * l.states);
        let (end, tail) = rest.split_at(l.end);
        let plan = &mut self.plans[k];
        plan.inputs.clear();
        plan.inputs.extend_from_slice(inputs);
        if l.inputs > 0 {
            let last = inputs[inputs.len() - l.inputs..].to_vec();
            for _ in input_rows..n {
                plan.inputs.extend_from_slice(&last);
            }
        }
        plan.states.clear();
        plan.states.extend_from_slice(states);
        plan.end.clear();
        plan.end.extend_from_slice(end);
        Ok(tail)
    }

    /// Reads source k's plan from the head of a payload (N input rows); returns the rest.
    pub fn read_prefix<'p>(
        &mut self,
        k: usize,
        payload: &'p [f64],
        input_rows: usize,
    ) -> Result<&'p [f64]> {
        let size = self.layouts[k].size(input_rows, self.horizon, 0);
        if payload.len() < size {
            return Err(HdmpcError::dimension(
                "payload",
                format!("at least ({size},) from agent {}", self.layouts[k].peer),
                format!("({},)", payload.len()),
            ));
        }
        let extra = payload.len() - size;
        self.read(k, payload, input_rows, extra)
    }

    /// The book of a sample: last sample's plans shifted or, `fresh`, each peer's steady target
    /// held (its inputs inside their limits) with a zero terminal deviation, read from
    /// `targets`, the target layer's message to this agent.
    pub fn begin(&mut self, fresh: bool, targets: &[f64]) -> Result<()> {
        let n = self.horizon;
        for ((plan, s), l) in self.plans.iter_mut().zip(&self.sources).zip(&self.layouts) {
            if !fresh {
                shift_rows(&mut plan.inputs, l.inputs);
                shift_rows(&mut plan.states, l.states);
                continue;
            }
            let (Some(x_s), Some(u_s)) = (targets.get(s.x_s.clone()), targets.get(s.u_s.clone()))
            else {
                return Err(HdmpcError::dimension(
                    "targets",
                    format!("at least {} entries", s.x_s.end.max(s.u_s.end)),
                    format!("{}", targets.len()),
                ));
            };
            let held: Vec<f64> = u_s
                .iter()
                .zip(s.u_min.iter().zip(&s.u_max))
                .map(|(u, (lo, hi))| u.clamp(*lo, *hi))
                .collect();
            plan.inputs = if l.inputs > 0 {
                held.repeat(n)
            } else {
                Vec::new()
            };
            plan.states = if l.states > 0 {
                x_s.repeat(n)
            } else {
                Vec::new()
            };
            plan.end = vec![0.0; l.end];
        }
        Ok(())
    }

    /// The first rows of the peers' plans the agent's estimator is told were applied, in the
    /// order its model takes them.
    pub fn known_rows(&self) -> Vec<f64> {
        let mut out = Vec::new();
        for &(k, states) in &self.known {
            let (plan, l) = (&self.plans[k], self.layouts[k]);
            if states {
                out.extend_from_slice(&plan.states[..l.states]);
            } else {
                out.extend_from_slice(&plan.inputs[..l.inputs]);
            }
        }
        out
    }
}

/// An agent's sample: estimates and targets, in deviation from the operating point.
#[derive(Clone, Debug, Default)]
pub struct Sample {
    pub x_hat: Vec<f64>,
    pub d_hat: Vec<f64>,
    pub x_s: Vec<f64>,
    pub u_s: Vec<f64>,
}

impl Sample {
    pub fn zeros(nx: usize, nu: usize) -> Self {
        Self {
            x_hat: vec![0.0; nx],
            d_hat: vec![0.0; nx],
            x_s: vec![0.0; nx],
            u_s: vec![0.0; nu],
        }
    }

    pub fn set(&mut self, x_hat: &[f64], d_hat: &[f64], x_s: &[f64], u_s: &[f64]) -> Result<()> {
        for (arg, src, dst) in [
            ("x_hat", x_hat, &mut self.x_hat),
            ("d_hat", d_hat, &mut self.d_hat),
            ("x_s", x_s, &mut self.x_s),
            ("u_s", u_s, &mut self.u_s),
        ] {
            if src.len() != dst.len() || src.iter().any(|v| !v.is_finite()) {
                return Err(HdmpcError::invalid(
                    arg,
                    format!("{} finite values", dst.len()),
                ));
            }
            dst.copy_from_slice(src);
        }
        Ok(())
    }
}

/// Solver counts of one agent.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Counters {
    pub solves: u64,
    pub iterations: u64,
    pub solve_time_s: f64,
    pub fallbacks: u64,
    pub soft_violations: u64,
}

impl Counters {
    pub fn add(&mut self, other: &Self) {
        self.solves += other.solves;
        self.iterations += other.iterations;
        self.solve_time_s += other.solve_time_s;
        self.fallbacks += other.fallbacks;
        self.soft_violations += other.soft_violations;
    }

    pub fn record(&mut self, sol: &MpcSolution) {
        self.add(&Counters {
            solves: 1,
            iterations: u64::from(sol.iterations),
            solve_time_s: sol.solve_time_s,
            fallbacks: u64::from(sol.fallback),
            soft_violations: u64::from(sol.violates_soft_bounds()),
        });
    }
}
