//! Each engine on two scalar agents whose inputs enter each other's dynamics
//! (x_i⁺ = 0.9 x_i + u_i + 0.4 u_j, |u| ≤ 1): its plans reach the centralized QP's, with the
//! input bound active at the start.

use super::admm::{AdmmAgentSpec, AdmmGroup};
use super::copying::{CopiedBy, CopyBlock, CopyingSpec};
use super::peers::{PlanLayout, Source};
use super::sensitivity::{InLink, SensitivityAgentSpec, SensitivityGroup};
use super::serial::{SerialAgentSpec, SerialGroup};
use crate::qp::{Backend, Form, MpcParams, MpcSpec, QpSolver, SolverOptions, Terminal};
use nalgebra::{DMatrix, DVector};

const N: usize = 6;
const A: f64 = 0.9;
const B: f64 = 1.0;
const E: f64 = 0.4;
const Q: f64 = 1.0;
const R: f64 = 0.1;
const X0: [f64; 2] = [2.5, -1.0];
const PAIRS: [(usize, usize); 2] = [(0, 1), (1, 0)];

fn spec(b: DMatrix<f64>, r: DMatrix<f64>) -> MpcSpec {
    let (nx, nu) = (b.nrows(), b.ncols());
    MpcSpec {
        a: DMatrix::identity(nx, nx) * A,
        b,
        q: DMatrix::identity(nx, nx) * Q,
        p: DMatrix::identity(nx, nx) * 3.0 * Q,
        r,
        horizon: N,
        control_horizon: N,
        x_min: DVector::from_element(nx, f64::NEG_INFINITY),
        x_max: DVector::from_element(nx, f64::INFINITY),
        u_min: DVector::from_element(nu, -1.0),
        u_max: DVector::from_element(nu, 1.0),
        terminal: Terminal::Free,
        tracking: None,
        soft_linear: 1e4,
        soft_quadratic: 1e2,
        stage: None,
    }
}

fn solver(spec: &MpcSpec) -> QpSolver {
    let options = SolverOptions {
        backend: Backend::ActiveSet,
        ..SolverOptions::default()
    };
    QpSolver::build(spec, Form::Condensed, &options).unwrap()
}

/// The local QP of a copying agent: its input and its copy of the other's, `own` and `copy`
/// added to their weights.
fn copying(me: usize, other: usize, own: f64, copy: f64) -> (CopyingSpec, MpcSpec) {
    let local = spec(
        DMatrix::from_row_slice(1, 2, &[B, E]),
        DMatrix::from_diagonal(&DVector::from_vec(vec![R + own, copy])),
    );
    let agent = CopyingSpec {
        index: me,
        r: DMatrix::from_element(1, 1, R),
        blocks: vec![CopyBlock {
            owner: other,
            states: false,
            columns: 1..2,
        }],
        terminal: vec![],
        copied_by: vec![CopiedBy {
            agent: other,
            inputs: true,
            states: false,
        }],
        sources: vec![source(other)],
        known: vec![(0, false)],
    };
    (agent, local)
}

/// The other agent as a source: its inputs; its target (x_s, u_s) second in the target message.
fn source(peer: usize) -> Source {
    Source {
        layout: inputs_of(peer),
        x_s: 2..3,
        u_s: 3..4,
        u_min: vec![-1.0],
        u_max: vec![1.0],
    }
}

fn inputs_of(peer: usize) -> PlanLayout {
    PlanLayout {
        peer,
        inputs: 1,
        states: 0,
        end: 0,
    }
}

/// The centralized plan (N, 2), row-major.
fn centralized() -> Vec<f64> {
    let whole = spec(
        DMatrix::from_row_slice(2, 2, &[B, E, E, B]),
        DMatrix::identity(2, 2) * R,
    );
    let plan = solver(&whole)
        .solve(&MpcParams {
            x0: X0.to_vec(),
            ..Default::default()
        })
        .unwrap()
        .inputs;
    assert!(plan[0] <= -1.0 + 1e-9, "the bound is active: {plan:?}");
    plan
}

fn assert_reaches_centralized(plans: [Vec<f64>; 2]) {
    let plan = centralized();
    for (k, mine) in plans.iter().enumerate() {
        for t in 0..N {
            let gap = (mine[t] - plan[t * 2 + k]).abs();
            assert!(
                gap < 1e-6,
                "agent {k}, step {t}: {} against {}",
                mine[t],
                plan[t * 2 + k]
            );
        }
    }
}

/// The target message of each agent: its own (x_s, u_s), then the other's, all zero.
const TARGETS: [f64; 4] = [0.0; 4];

#[test]
fn admm_reaches_the_centralized_plan() {
    assert_reaches_centralized(admm_plans(2000, 1));
}

#[test]
fn admm_on_threads_finds_the_plans_of_one_thread() {
    let one = admm_plans(50, 1);
    for threads in [2, 3] {
        assert_eq!(admm_plans(50, threads), one);
    }
}

/// Both agents' plans after `rounds` ADMM rounds, their steps on `threads` threads.
fn admm_plans(rounds: usize, threads: usize) -> [Vec<f64>; 2] {
    let rho = 0.5;
    let mut group = AdmmGroup::default();
    for (me, other) in PAIRS {
        let (copying, local) = copying(me, other, rho / 2.0, rho / 2.0);
        let agent = AdmmAgentSpec {
            copying,
            owns_inputs: true,
            owns_states: false,
            audience: vec![inputs_of(other)],
        };
        group.add(agent, &local, solver(&local), 1, rho).unwrap();
    }
    for (k, x) in X0.iter().enumerate() {
        group
            .start(k, true, &[*x], &[0.0], &[0.0], &[0.0], &TARGETS)
            .unwrap();
    }
    let mask = [true, true];
    for _ in 0..rounds {
        let copies = group.solve(&mask, threads).unwrap();
        let (_, consensus) = group.average(&mask, &copies, threads).unwrap();
        group.update_duals(&mask, &consensus, threads).unwrap();
    }
    [0, 1].map(|k| group.plan(k).unwrap().to_vec())
}

#[test]
fn serial_reaches_the_centralized_plan() {
    let c = 0.5;
    let mut group = SerialGroup::default();
    for (me, other) in PAIRS {
        let (copying, local) = copying(me, other, c / 2.0, c / 2.0);
        let agent = SerialAgentSpec {
            copying,
            peers: vec![inputs_of(other)],
        };
        group.add(agent, &local, solver(&local), 1, c).unwrap();
    }
    for (k, x) in X0.iter().enumerate() {
        group
            .start(k, true, &[*x], &[0.0], &[0.0], &[0.0], &TARGETS)
            .unwrap();
    }
    for _ in 0..2000 {
        for stage in [[true, false], [false, true]] {
            let iterates = group.solve(&stage, 1).unwrap();
            group.deliver(&iterates);
        }
        group.update_multipliers(&[true, true], 1).unwrap();
    }
    assert_reaches_centralized([0, 1].map(|k| group.plan(k).unwrap().to_vec()));
}

#[test]
fn the_sensitivity_scheme_reaches_the_centralized_plan_on_any_threads() {
    let one = sensitivity_plans(1);
    assert_eq!(sensitivity_plans(2), one);
    assert_reaches_centralized(one);
}

/// Both agents' plans after 3000 sensitivity-driven iterations, their steps on `threads` threads.
fn sensitivity_plans(threads: usize) -> [Vec<f64>; 2] {
    let mut group = SensitivityGroup::default();
    for (me, other) in PAIRS {
        let local = spec(
            DMatrix::from_element(1, 1, B),
            DMatrix::from_element(1, 1, R),
        );
        let agent = SensitivityAgentSpec {
            index: me,
            q: DMatrix::from_element(1, 1, Q),
            p: local.p.clone(),
            terminal: vec![],
            in_links: vec![InLink {
                peer: other,
                b: Some(DMatrix::from_element(1, 1, E)),
                a: None,
            }],
            out_links: vec![(other, true, false)],
            audience: vec![inputs_of(other)],
            sources: vec![source(other)],
            known: vec![(0, false)],
        };
        group.add(agent, &local, solver(&local)).unwrap();
    }
    for (k, x) in X0.iter().enumerate() {
        group
            .start(k, true, &[*x], &[0.0], &[0.0], &[0.0], &TARGETS)
            .unwrap();
    }
    let mask = [true, true];
    let plans = group.announce(&mask).unwrap();
    group.receive_plans(&mask, &plans, false, threads).unwrap();
    for _ in 0..3000 {
        let sensitivities = group.sensitivities(&mask, threads).unwrap();
        let (_, plans) = group.improve(&mask, &sensitivities, 0.25, threads).unwrap();
        group.receive_plans(&mask, &plans, true, threads).unwrap();
    }
    [0, 1].map(|k| group.plan(k).unwrap().to_vec())
}
