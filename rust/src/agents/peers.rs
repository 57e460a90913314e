//! What every agent of an engine keeps of a sample and of its peers, whatever the scheme.

use crate::error::{HdmpcError, Result};
use crate::qp::MpcSolution;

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

/// The peers' plans of one agent, one per source layout.
#[derive(Clone, Debug)]
pub struct Book {
    pub layouts: Vec<PlanLayout>,
    pub plans: Vec<PeerPlan>,
    horizon: usize,
}

impl Book {
    pub fn new(layouts: Vec<PlanLayout>, horizon: usize) -> Self {
        let plans = vec![PeerPlan::default(); layouts.len()];
        Self {
            layouts,
            plans,
            horizon,
        }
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

    /// Every source's plan at the start of a sample (full N-row layouts).
    pub fn load(&mut self, payloads: &[&[f64]]) -> Result<()> {
        if payloads.len() != self.layouts.len() {
            return Err(HdmpcError::dimension(
                "books",
                format!("{} peer plans", self.layouts.len()),
                format!("{}", payloads.len()),
            ));
        }
        for (k, p) in payloads.iter().enumerate() {
            self.read(k, p, self.horizon, 0)?;
        }
        Ok(())
    }

    /// Every source's plan in the full N-row layout (what `load` reads).
    pub fn payloads(&self) -> Vec<Vec<f64>> {
        self.plans
            .iter()
            .map(|b| [b.inputs.as_slice(), &b.states, &b.end].concat())
            .collect()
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
