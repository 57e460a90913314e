//! MPC quadratic programs over Clarabel.
//!
//! One description of the MPC problem (`MpcSpec`) is stacked once into a parametric QP whose
//! Hessian and constraint matrix are fixed and whose gradient and right-hand side are affine in a
//! parameter vector p = (x0, references, disturbances, ...): q(p) = q0 + F p, b(p) = b0 + E p.
//! The sparse form keeps the predicted states as variables (banded KKT); the condensed form
//! eliminates them by substitution. Per sample only two sparse mat-vecs and Clarabel's in-place
//! `update_q`/`update_b` run.

pub mod active_set;
mod conic;
mod csc;
mod kept_active;
pub mod nash;
mod problem;
pub mod riccati;
pub mod shooting;
mod solver;

pub use conic::{Cone, ConicProgram, ConicSolution};
pub use csc::{csc_from_dense, csc_from_triplets, csc_matvec_add, csc_to_dense};
pub use problem::{
    Form, FreeGradient, MpcParams, MpcSpec, ParamLayout, ParametricQp, StageConstraints, Terminal,
    TerminalSet, TrackingSpec,
};
pub use solver::{
    Backend, MpcSolution, QpSolver, QpStatus, SolverOptions, AUTO_RICCATI_MAX_STATES,
};

#[cfg(test)]
fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    pub(super) fn spec(horizon: usize) -> MpcSpec {
        MpcSpec {
            a: DMatrix::from_row_slice(2, 2, &[0.95, 0.1, 0.0, 0.9]),
            b: DMatrix::from_row_slice(2, 1, &[0.0, 0.1]),
            q: DMatrix::identity(2, 2),
            r: DMatrix::from_element(1, 1, 0.1),
            p: DMatrix::identity(2, 2) * 5.0,
            horizon,
            control_horizon: horizon,
            x_min: DVector::from_vec(vec![-0.5, f64::NEG_INFINITY]),
            x_max: DVector::from_vec(vec![0.5, f64::INFINITY]),
            u_min: DVector::from_element(1, -1.0),
            u_max: DVector::from_element(1, 1.0),
            terminal: Terminal::Free,
            tracking: None,
            soft_linear: 1e4,
            soft_quadratic: 1e2,
            stage: None,
        }
    }

    fn solve(spec: &MpcSpec, form: Form, params: &MpcParams) -> MpcSolution {
        let qp = ParametricQp::build(spec, form).unwrap();
        let mut solver = QpSolver::new(qp, &SolverOptions::default()).unwrap();
        solver.solve(params).unwrap()
    }

    fn params(x0: [f64; 2]) -> MpcParams {
        MpcParams {
            x0: x0.to_vec(),
            c: vec![0.01, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn equal_problems_share_their_data_and_solve_alike() {
        let active_set = SolverOptions {
            backend: Backend::ActiveSet,
            ..SolverOptions::default()
        };
        let build = |s: &MpcSpec| QpSolver::build(s, Form::Condensed, &active_set).unwrap();
        let (first, mut second, mut alone) = (build(&spec(8)), build(&spec(8)), build(&spec(8)));
        let mut other_spec = spec(8);
        other_spec.r[(0, 0)] = 0.2;
        let mut other = build(&other_spec);
        assert_eq!(first.fingerprint(), second.fingerprint());
        assert_ne!(first.fingerprint(), other.fingerprint());
        assert!(second.share_data(&first));
        assert!(std::ptr::eq(first.qp(), second.qp()));
        assert!(!other.share_data(&first));
        let mut first = first;
        // Each keeps its own warm start and buffers: another solve of the data's owner in
        // between changes nothing.
        for x0 in [[0.3, 0.2], [0.45, -1.0], [0.44, -0.9], [-0.2, 2.0]] {
            first.solve(&params([-x0[0], x0[1]])).unwrap();
            let shared = second.solve(&params(x0)).unwrap();
            let own = alone.solve(&params(x0)).unwrap();
            assert_eq!(shared.inputs, own.inputs);
            assert_eq!(shared.states, own.states);
            assert_eq!(shared.iterations, own.iterations);
        }
    }

    #[test]
    fn condensed_and_sparse_agree() {
        let s = spec(8);
        for x0 in [[0.3, 0.2], [0.45, -1.0], [-0.2, 2.0]] {
            let a = solve(&s, Form::Sparse, &params(x0));
            let b = solve(&s, Form::Condensed, &params(x0));
            assert_eq!(a.status, QpStatus::Solved);
            assert_eq!(b.status, QpStatus::Solved);
            let du = max_abs_diff(&a.inputs, &b.inputs);
            let dx = max_abs_diff(&a.states, &b.states);
            assert!(du < 1e-5 && dx < 1e-5, "du {du} dx {dx}");
            assert!((a.objective - b.objective).abs() < 1e-6 * a.objective.abs().max(1.0));
        }
    }

    #[test]
    fn predicted_states_follow_the_model() {
        let s = spec(6);
        let sol = solve(&s, Form::Condensed, &params([0.3, -0.5]));
        let mut x = DVector::from_vec(vec![0.3, -0.5]);
        for k in 0..6 {
            x = &s.a * &x + &s.b * sol.inputs[k] + DVector::from_vec(vec![0.01, 0.0]);
            assert!(
                (x[0] - sol.states[2 * k]).abs() < 1e-9
                    && (x[1] - sol.states[2 * k + 1]).abs() < 1e-9
            );
        }
    }

    #[test]
    fn objective_is_the_true_cost() {
        let s = spec(4);
        let x0 = [0.2, 0.1];
        let sol = solve(&s, Form::Sparse, &params(x0));
        let mut cost = x0[0] * x0[0] + x0[1] * x0[1];
        let mut x = DVector::from_vec(x0.to_vec());
        for k in 0..4 {
            let u = sol.inputs[k];
            cost += 0.1 * u * u;
            x = &s.a * &x + &s.b * u + DVector::from_vec(vec![0.01, 0.0]);
            cost += if k == 3 { 5.0 } else { 1.0 } * x.norm_squared();
        }
        assert!(
            (sol.objective - cost).abs() < 1e-7,
            "{} vs {cost}",
            sol.objective
        );
    }

    #[test]
    fn infeasible_start_is_softened_and_reported() {
        let s = spec(5);
        let sol = solve(&s, Form::Sparse, &params([1.5, 0.0]));
        assert!(sol.status.is_usable());
        assert!(sol.slack > 0.5, "slack {}", sol.slack);
        assert!(sol.inputs.iter().all(|u| u.abs() <= 1.0 + 1e-7));
    }

    #[test]
    fn tracking_reaches_admissible_target_with_terminal_equality() {
        let mut s = spec(10);
        s.terminal = Terminal::Equality;
        s.tracking = Some(TrackingSpec {
            h: DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
            weight: DMatrix::from_element(1, 1, 100.0),
            terminal_set: None,
        });
        for form in [Form::Sparse, Form::Condensed] {
            let p = MpcParams {
                x0: vec![0.0, 0.0],
                y_target: vec![0.3],
                c_ss: vec![0.0, 0.0],
                ..Default::default()
            };
            let sol = solve(&s, form, &p);
            assert!(sol.status.is_usable());
            let xs = DVector::from_vec(sol.x_s.clone());
            let steady = &s.a * &xs + &s.b * sol.u_s[0] - &xs;
            assert!(steady.amax() < 1e-7);
            let xn = &sol.states[18..20];
            assert!((xn[0] - xs[0]).abs() < 1e-7 && (xn[1] - xs[1]).abs() < 1e-7);
        }
    }

    /// |x_N − x_s|∞ ≤ 0.01 and u_s ≤ 0.02 as a terminal set on (x_N, x_s, u_s).
    fn boxed_tracking() -> MpcSpec {
        let mut s = spec(10);
        let mut a = DMatrix::zeros(5, 5);
        for i in 0..2 {
            a[(2 * i, i)] = 1.0;
            a[(2 * i, 2 + i)] = -1.0;
            a[(2 * i + 1, i)] = -1.0;
            a[(2 * i + 1, 2 + i)] = 1.0;
        }
        a[(4, 4)] = 1.0;
        s.tracking = Some(TrackingSpec {
            h: DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
            weight: DMatrix::from_element(1, 1, 100.0),
            terminal_set: Some(TerminalSet {
                a,
                b: DVector::from_vec(vec![0.01, 0.01, 0.01, 0.01, 0.02]),
            }),
        });
        s
    }

    #[test]
    fn tracking_keeps_the_terminal_set() {
        let s = boxed_tracking();
        let mut objectives = Vec::new();
        for form in [Form::Sparse, Form::Condensed] {
            let p = MpcParams {
                x0: vec![0.5, -0.2],
                y_target: vec![0.3],
                c_ss: vec![0.0, 0.0],
                ..Default::default()
            };
            let sol = solve(&s, form, &p);
            assert!(sol.status.is_usable());
            let xn = &sol.states[18..20];
            for i in 0..2 {
                assert!(
                    (xn[i] - sol.x_s[i]).abs() <= 0.01 + 1e-7,
                    "{xn:?} {:?}",
                    sol.x_s
                );
            }
            // Unconstrained, u_s would reach the target's 0.3 / gain; the set caps it at 0.02.
            assert!((sol.u_s[0] - 0.02).abs() < 1e-6, "{:?}", sol.u_s);
            objectives.push(sol.objective);
        }
        assert!((objectives[0] - objectives[1]).abs() < 1e-6 * objectives[0].abs().max(1.0));
    }

    #[test]
    fn terminal_set_is_checked() {
        let mut s = boxed_tracking();
        let set = s.tracking.as_mut().unwrap().terminal_set.as_mut().unwrap();
        set.a = DMatrix::zeros(5, 4);
        let err = ParametricQp::build(&s, Form::Sparse).err().unwrap();
        assert!(err.to_string().contains("terminal_set.a"), "{err}");
        let mut s = boxed_tracking();
        s.terminal = Terminal::Equality;
        let err = ParametricQp::build(&s, Form::Sparse).err().unwrap();
        assert!(err.to_string().contains("terminal"), "{err}");
    }

    /// The cost of holding one input for the whole horizon, by simulation (no state bounds).
    fn held_input_cost(s: &MpcSpec, x0: [f64; 2], u: f64, u_lin: f64) -> f64 {
        let mut x = DVector::from_vec(x0.to_vec());
        let mut cost = x.norm_squared();
        for k in 0..s.horizon {
            cost += 0.1 * u * u + u_lin * u;
            x = &s.a * &x + &s.b * u + DVector::from_vec(vec![0.01, 0.0]);
            cost += if k + 1 == s.horizon { 5.0 } else { 1.0 } * x.norm_squared();
        }
        cost
    }

    #[test]
    fn one_free_move_is_the_best_held_input() {
        let mut s = spec(12);
        s.control_horizon = 1;
        s.x_min = DVector::from_element(2, f64::NEG_INFINITY);
        s.x_max = DVector::from_element(2, f64::INFINITY);
        for (x0, u_lin) in [([0.3, 0.2], 0.0), ([-0.4, 1.0], 0.05), ([2.0, 0.0], 0.0)] {
            let p = MpcParams {
                u_lin: vec![u_lin; 12],
                ..params(x0)
            };
            for form in [Form::Sparse, Form::Condensed] {
                let sol = solve(&s, form, &p);
                assert!(sol.inputs.iter().all(|u| (u - sol.inputs[0]).abs() < 1e-12));
                // A golden-section search on the held input, clamped to its bounds.
                let (mut lo, mut hi) = (-1.0f64, 1.0f64);
                let g = 0.5 * (5f64.sqrt() - 1.0);
                for _ in 0..80 {
                    let (a, b) = (hi - g * (hi - lo), lo + g * (hi - lo));
                    if held_input_cost(&s, x0, a, u_lin) < held_input_cost(&s, x0, b, u_lin) {
                        hi = b;
                    } else {
                        lo = a;
                    }
                }
                let best = 0.5 * (lo + hi);
                assert!(
                    (sol.inputs[0] - best).abs() < 1e-6,
                    "{} vs {best}",
                    sol.inputs[0]
                );
                let cost = held_input_cost(&s, x0, sol.inputs[0], u_lin);
                assert!((sol.objective - cost).abs() < 1e-7 * cost.max(1.0));
            }
        }
    }

    #[test]
    fn blocked_moves_agree_across_forms_and_repeat_the_last_move() {
        let mut s = spec(15);
        s.control_horizon = 4;
        for x0 in [[0.3, 0.2], [0.45, -1.0], [-0.2, 2.0]] {
            let a = solve(&s, Form::Sparse, &params(x0));
            let b = solve(&s, Form::Condensed, &params(x0));
            assert!(a.status.is_usable() && b.status.is_usable());
            assert!((a.objective - b.objective).abs() < 1e-6 * a.objective.abs().max(1.0));
            assert_eq!(a.inputs.len(), 15);
            assert!(b.inputs[3..].iter().all(|u| *u == b.inputs[3]));
            let full = solve(&spec(15), Form::Condensed, &params(x0));
            assert!(
                full.objective <= b.objective + 1e-9,
                "blocking can only cost"
            );
        }
        s.control_horizon = 16;
        let err = ParametricQp::build(&s, Form::Sparse).unwrap_err();
        assert!(err.to_string().starts_with("control_horizon"), "{err}");
    }

    #[test]
    fn the_warm_start_shift_moves_each_bound_one_stage_earlier() {
        // Rows: u_k ≤ / ≥ at 2k, 2k + 1 (k < 4); x_k,1 ≤ / ≥ at 8 + 2(k − 1) (+1); the slack's
        // sign at 16.
        for form in [Form::Sparse, Form::Condensed] {
            let qp = ParametricQp::build(&spec(4), form).unwrap();
            assert_eq!(qp.n_ineq, 17);
            let mut warm = Vec::new();
            qp.row_shift.shifted(&[0, 3, 7, 9, 15, 16], &mut warm);
            // u_0 ≤ and x_1 ≥ leave; u_1 ≥ → u_0 ≥; the last stage's rows stay and move (the
            // shifted plan repeats its last move); the slack's sign stays.
            assert_eq!(warm, vec![1, 5, 7, 13, 15, 16]);
        }
    }

    #[test]
    fn bad_params_are_reported_by_name() {
        let qp = ParametricQp::build(&spec(3), Form::Sparse).unwrap();
        let mut solver = QpSolver::new(qp, &SolverOptions::default()).unwrap();
        let err = solver
            .solve(&MpcParams {
                x0: vec![0.0],
                ..Default::default()
            })
            .unwrap_err();
        assert!(err.to_string().starts_with("x0"), "{err}");
        let err = solver
            .solve(&MpcParams {
                x0: vec![f64::NAN, 0.0],
                ..Default::default()
            })
            .unwrap_err();
        assert_eq!(err, crate::HdmpcError::NonFinite { arg: "x0" });
    }
}

#[cfg(test)]
mod backend_tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    #[test]
    fn active_set_and_clarabel_agree_on_condensed_mpc() {
        let mut spec = super::tests::spec(8);
        spec.x_min[1] = -1.0;
        spec.x_max[1] = 1.0;
        let solver = |backend| {
            let qp = ParametricQp::build(&spec, Form::Condensed).unwrap();
            QpSolver::new(
                qp,
                &SolverOptions {
                    backend,
                    ..Default::default()
                },
            )
            .unwrap()
        };
        let (mut ip, mut asq) = (solver(Backend::Clarabel), solver(Backend::ActiveSet));
        for x0 in [[0.3, 0.2], [0.45, -1.0], [-0.2, 0.9], [0.7, 0.0]] {
            let p = MpcParams {
                x0: x0.to_vec(),
                c: vec![0.01, 0.0],
                ..Default::default()
            };
            let (a, b) = (ip.solve(&p).unwrap(), asq.solve(&p).unwrap());
            assert_eq!(b.status, QpStatus::Solved);
            assert!((a.objective - b.objective).abs() < 1e-6 * a.objective.abs().max(1.0));
            // With the slack active the penalty dominates the cost and Clarabel pins the inputs
            // only to its relative gap; the exact active-set plan is compared where it is not.
            if a.slack < 1e-7 {
                let du = max_abs_diff(&a.inputs, &b.inputs);
                assert!(du < 1e-5, "du {du}");
            }
        }
    }

    #[test]
    fn engines_agree_on_the_state_bound_multipliers() {
        // A reference above the upper bound: the plan rides the bound, which prices the state.
        let mut spec = super::tests::spec(30);
        spec.x_max[0] = 0.3;
        let solve = |form, backend| {
            let qp = ParametricQp::build(&spec, form).unwrap();
            let options = SolverOptions {
                backend,
                ..Default::default()
            };
            let mut s = QpSolver::new(qp, &options).unwrap();
            s.solve(&MpcParams {
                x0: vec![0.28, 0.22],
                // The steady state of x1 = 0.45, above its bound.
                x_ref: vec![0.45, 0.225],
                ..Default::default()
            })
            .unwrap()
        };
        let exact = solve(Form::Condensed, Backend::ActiveSet);
        assert!(exact.slack < 1e-9, "slack {}", exact.slack);
        let riding = exact
            .state_multipliers
            .iter()
            .filter(|m| **m > 1e-6)
            .count();
        assert!(riding >= 5, "{riding} states priced by the bound");
        for (form, backend) in [
            (Form::Sparse, Backend::Riccati),
            (Form::Sparse, Backend::Clarabel),
        ] {
            let other = solve(form, backend);
            // Interior-point duals are less accurate than their primal: measured 8.6e-4 (Riccati)
            // and 8.6e-5 (Clarabel) at 1e-8 tolerances, on rows barely active near the end.
            let gap = max_abs_diff(&exact.state_multipliers, &other.state_multipliers);
            let largest = exact
                .state_multipliers
                .iter()
                .fold(0.0f64, |a, m| a.max(m.abs()));
            assert!(
                gap < 5e-4 * largest,
                "{backend:?}: multipliers differ by {gap}"
            );
        }
    }

    #[test]
    fn auto_picks_form_and_engine_by_the_measured_table() {
        let auto = SolverOptions {
            backend: Backend::Auto,
            ..Default::default()
        };
        // 111 inputs over 10 steps: 1111 condensed variables, just past the active set's range.
        let mut wide = super::tests::spec(10);
        wide.b = DMatrix::from_fn(2, 111, |i, k| 0.1 / (1.0 + (i + k) as f64));
        wide.r = DMatrix::identity(111, 111) * 0.1;
        wide.u_min = DVector::from_element(111, -1.0);
        wide.u_max = DVector::from_element(111, 1.0);
        for (spec, form, backend) in [
            (super::tests::spec(10), Form::Condensed, "active-set"),
            (wide, Form::Sparse, "riccati"),
        ] {
            for asked in [Form::Sparse, Form::Condensed] {
                let solver = QpSolver::build(&spec, asked, &auto).unwrap();
                assert_eq!((solver.qp().form, solver.backend_name()), (form, backend));
            }
        }
        // Tracking: no Riccati structure; the condensed Hessian is singular along the steady
        // state here, so Clarabel in the form asked for.
        let mut spec = super::tests::spec(4);
        spec.q = DMatrix::zeros(2, 2);
        spec.p = DMatrix::zeros(2, 2);
        spec.tracking = Some(TrackingSpec {
            h: DMatrix::zeros(1, 2),
            weight: DMatrix::identity(1, 1),
            terminal_set: None,
        });
        let solver = QpSolver::build(&spec, Form::Sparse, &auto).unwrap();
        assert_eq!(
            (solver.qp().form, solver.backend_name()),
            (Form::Sparse, "clarabel")
        );
    }

    #[test]
    fn auto_keeps_riccati_to_small_state_dimensions() {
        let auto = SolverOptions {
            backend: Backend::Auto,
            ..Default::default()
        };
        for (nx, engine) in [
            (AUTO_RICCATI_MAX_STATES, "riccati"),
            (AUTO_RICCATI_MAX_STATES + 1, "clarabel"),
        ] {
            let mut spec = super::tests::spec(5);
            spec.a = DMatrix::identity(nx, nx) * 0.9;
            spec.b = DMatrix::from_fn(nx, 1, |i, _| 0.1 / (1.0 + i as f64));
            spec.q = DMatrix::identity(nx, nx);
            spec.p = DMatrix::identity(nx, nx);
            spec.x_min = DVector::from_element(nx, -1.0);
            spec.x_max = DVector::from_element(nx, 1.0);
            let qp = ParametricQp::build(&spec, Form::Sparse).unwrap();
            let solver = QpSolver::new(qp, &auto).unwrap();
            assert_eq!(solver.backend_name(), engine, "n_x = {nx}");
        }
    }

    #[test]
    fn active_set_refuses_a_singular_hessian_with_a_clear_error() {
        let mut spec = MpcSpec {
            a: DMatrix::from_row_slice(1, 1, &[0.9]),
            b: DMatrix::from_row_slice(1, 1, &[1.0]),
            // x_s appears in no cost term: the Hessian is singular along it.
            q: DMatrix::zeros(1, 1),
            r: DMatrix::identity(1, 1),
            p: DMatrix::zeros(1, 1),
            horizon: 3,
            control_horizon: 3,
            x_min: DVector::from_element(1, f64::NEG_INFINITY),
            x_max: DVector::from_element(1, f64::INFINITY),
            u_min: DVector::from_element(1, -1.0),
            u_max: DVector::from_element(1, 1.0),
            terminal: Terminal::Free,
            tracking: None,
            soft_linear: 1.0,
            soft_quadratic: 0.0,
            stage: None,
        };
        spec.tracking = Some(TrackingSpec {
            h: DMatrix::zeros(1, 1),
            weight: DMatrix::identity(1, 1),
            terminal_set: None,
        });
        let qp = ParametricQp::build(&spec, Form::Condensed).unwrap();
        let err = QpSolver::new(
            qp,
            &SolverOptions {
                backend: Backend::ActiveSet,
                ..Default::default()
            },
        )
        .err()
        .unwrap();
        assert!(err.to_string().starts_with("solver"), "{err}");
    }
}
