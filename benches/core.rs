//! Criterion benchmarks of the per-sample kernels: plant step, QP update + solve (both forms,
//! both solvers), the one-off stacking of the condensed and sparse QPs (the four-tank's and a
//! 200- and 2000-state tank ring's), and a whole 2400-sample closed loop of the regulation MPC.
//! Results: benches/README.md.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use hdmpc::plant::{FourTank, FourTankParams};
use hdmpc::qp::{
    Backend, Form, MpcParams, MpcSpec, ParametricQp, QpSolver, SolverOptions, Terminal,
};
use hdmpc::sim::benchmark::{
    fourtank_agent_spec, fourtank_regulation_spec, fourtank_regulator, H0_M,
};
use hdmpc::sim::simulate_fourtank;
use nalgebra::{DMatrix, DVector};
use std::hint::black_box;

/// Deterministic states spread over the admissible box, some with active constraints.
fn states(count: usize) -> Vec<Vec<f64>> {
    let mut seed: u64 = 12345;
    (0..count)
        .map(|_| {
            (0..4)
                .map(|_| {
                    seed = seed
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    -0.4 + (seed >> 11) as f64 / (1u64 << 53) as f64
                })
                .collect()
        })
        .collect()
}

fn plant_step(c: &mut Criterion) {
    let plant = FourTank::new(FourTankParams::default(), 1.0).unwrap();
    c.bench_function("plant_step_5s", |bench| {
        bench.iter(|| plant.step_spilling(black_box(&H0_M), black_box(&[1.63, 2.0]), 5.0))
    });
}

fn qp_solve(c: &mut Criterion) {
    let mut group = c.benchmark_group("qp_update_solve");
    let xs = states(64);
    let variants = [
        (Form::Sparse, Backend::Clarabel, true, "clarabel_sparse"),
        (
            Form::Sparse,
            Backend::Clarabel,
            false,
            "clarabel_sparse_noir",
        ),
        (
            Form::Condensed,
            Backend::Clarabel,
            true,
            "clarabel_condensed",
        ),
        (
            Form::Condensed,
            Backend::Clarabel,
            false,
            "clarabel_condensed_noir",
        ),
        (
            Form::Condensed,
            Backend::ActiveSet,
            true,
            "active_set_condensed",
        ),
    ];
    for horizon in [5, 10, 25] {
        for (form, backend, iterative_refinement, id) in variants {
            let qp =
                ParametricQp::build(&fourtank_regulation_spec(horizon).unwrap(), form).unwrap();
            let options = SolverOptions {
                backend,
                iterative_refinement,
                ..Default::default()
            };
            bench_solver(&mut group, id, horizon, qp, options, &xs, 4);
        }
    }
    group.finish();
}

/// The horizon of the sensitivity-driven rows (N = 100): where the Riccati method is meant to win.
fn qp_long_horizon(c: &mut Criterion) {
    let mut group = c.benchmark_group("qp_update_solve_long");
    let xs = states(64);
    let variants = [
        (Form::Sparse, Backend::Clarabel, "clarabel_sparse"),
        (Form::Sparse, Backend::Riccati, "riccati_sparse"),
        (Form::Condensed, Backend::ActiveSet, "active_set_condensed"),
    ];
    for horizon in [25, 100] {
        for (form, backend, id) in variants {
            let options = SolverOptions {
                backend,
                ..Default::default()
            };
            let qp =
                ParametricQp::build(&fourtank_regulation_spec(horizon).unwrap(), form).unwrap();
            bench_solver(&mut group, id, horizon, qp, options.clone(), &xs, 4);
            let qp = ParametricQp::build(&fourtank_agent_spec(horizon).unwrap(), form).unwrap();
            let agent_id = format!("agent_{id}");
            bench_solver(&mut group, &agent_id, horizon, qp, options, &xs, 2);
        }
    }
    group.finish();
}

/// The engines `solver="auto"` chooses between, on the four-tank regulation QP and one agent's
/// QP (N = 10 is the distributed schemes' local QP), for the measured table of benches/README.md.
fn qp_auto_table(c: &mut Criterion) {
    let mut group = c.benchmark_group("qp_auto_table");
    let xs = states(64);
    let variants = [
        (Form::Condensed, Backend::ActiveSet, true, "active_set_warm"),
        (
            Form::Condensed,
            Backend::ActiveSet,
            false,
            "active_set_cold",
        ),
        (Form::Sparse, Backend::Riccati, true, "riccati_sparse"),
    ];
    for horizon in [5, 10, 25, 100] {
        for (form, backend, warm_start, id) in variants {
            let options = SolverOptions {
                backend,
                warm_start,
                ..Default::default()
            };
            if horizon != 10 {
                let spec = fourtank_regulation_spec(horizon).unwrap();
                let qp = ParametricQp::build(&spec, form).unwrap();
                bench_solver(&mut group, id, horizon, qp, options.clone(), &xs, 4);
            }
            let qp = ParametricQp::build(&fourtank_agent_spec(horizon).unwrap(), form).unwrap();
            bench_solver(
                &mut group,
                &format!("agent_{id}"),
                horizon,
                qp,
                options,
                &xs,
                2,
            );
        }
    }
    group.finish();
}

/// The agent's QP (N = 10) in a closed loop of its nominal model, x ← A x + B u_0, restarted
/// from the next of the 64 states every 20 samples: consecutive solves are close, as in a
/// controller, where `qp_auto_table` hands it unrelated states (its warm start a rough guess).
/// The time includes the model step.
fn qp_agent_closed_loop(c: &mut Criterion) {
    let mut group = c.benchmark_group("qp_agent_closed_loop");
    let spec = fourtank_agent_spec(10).unwrap();
    let starts = states(64);
    for (warm_start, id) in [(true, "active_set_warm"), (false, "active_set_cold")] {
        let qp = ParametricQp::build(&spec, Form::Condensed).unwrap();
        let options = SolverOptions {
            backend: Backend::ActiveSet,
            warm_start,
            ..Default::default()
        };
        let mut solver = QpSolver::new(qp, &options).unwrap();
        let (mut x, mut step, mut start) = (DVector::from_column_slice(&starts[0][..2]), 0, 0);
        group.bench_function(BenchmarkId::new(id, 10), |bench| {
            bench.iter(|| {
                if step == 20 {
                    start = (start + 1) % starts.len();
                    x = DVector::from_column_slice(&starts[start][..2]);
                    step = 0;
                }
                let params = MpcParams {
                    x0: x.as_slice().to_vec(),
                    ..Default::default()
                };
                let sol = solver.solve(black_box(&params)).unwrap();
                x = &spec.a * &x + &spec.b * sol.inputs[0];
                step += 1;
                sol.iterations
            })
        });
    }
    group.finish();
}

fn bench_solver(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    id: &str,
    horizon: usize,
    qp: ParametricQp,
    options: SolverOptions,
    xs: &[Vec<f64>],
    nx: usize,
) {
    let mut solver = QpSolver::new(qp, &options).unwrap();
    let mut i = 0;
    group.bench_with_input(BenchmarkId::new(id, horizon), &horizon, |bench, _| {
        bench.iter(|| {
            i = (i + 1) % xs.len();
            let params = MpcParams {
                x0: xs[i][..nx].to_vec(),
                ..Default::default()
            };
            solver.solve(black_box(&params)).unwrap()
        })
    });
}

fn qp_build(c: &mut Criterion) {
    let mut group = c.benchmark_group("qp_build");
    for horizon in [5, 25] {
        let spec = fourtank_regulation_spec(horizon).unwrap();
        for (form, label) in [(Form::Sparse, "sparse"), (Form::Condensed, "condensed")] {
            group.bench_with_input(BenchmarkId::new(label, horizon), &horizon, |bench, _| {
                bench.iter(|| ParametricQp::build(black_box(&spec), form).unwrap())
            });
        }
    }
    group.finish();
}

/// The tank ring of tests/benchmarks/test_sparse_mpc_bench.py: M two-tank units, unit i's
/// input into its lower tank and unit i+1's upper tank, N = 10.
fn ring_spec(units: usize) -> MpcSpec {
    let (nx, nu) = (2 * units, units);
    let mut a = DMatrix::zeros(nx, nx);
    let mut b = DMatrix::zeros(nx, nu);
    let mut p = DMatrix::zeros(nx, nx);
    for i in 0..units {
        let (lo, up) = (2 * i, 2 * i + 1);
        a[(lo, lo)] = 0.99;
        a[(lo, up)] = 0.009;
        a[(up, up)] = 0.985;
        b[(lo, i)] = 0.001 * 0.6;
        b[(2 * ((i + 1) % units) + 1, i)] = 0.001 * 0.4;
        p[(lo, lo)] = 50.0;
        p[(lo, up)] = 5.0;
        p[(up, lo)] = 5.0;
        p[(up, up)] = 20.0;
    }
    MpcSpec {
        a,
        b,
        q: DMatrix::from_diagonal(&DVector::from_fn(nx, |i, _| ((i + 1) % 2) as f64)),
        r: DMatrix::identity(nu, nu) * 0.01,
        p,
        horizon: 10,
        control_horizon: 10,
        x_min: DVector::from_element(nx, -0.45),
        x_max: DVector::from_element(nx, 0.7),
        u_min: DVector::from_element(nu, -1.6),
        u_max: DVector::from_element(nu, 1.6),
        terminal: Terminal::Free,
        tracking: None,
        stage: None,
        soft_linear: 1e4,
        soft_quadratic: 1e2,
    }
}

fn qp_build_ring(c: &mut Criterion) {
    let mut group = c.benchmark_group("qp_build_ring_sparse");
    group.sample_size(10);
    for units in [100, 1000] {
        let spec = ring_spec(units);
        group.bench_with_input(
            BenchmarkId::from_parameter(2 * units),
            &units,
            |bench, _| bench.iter(|| ParametricQp::build(black_box(&spec), Form::Sparse).unwrap()),
        );
    }
    group.finish();
}

fn closed_loop(c: &mut Criterion) {
    let plant = FourTank::new(FourTankParams::default(), 1.0).unwrap();
    let mut schedule = vec![[0.65, 0.65]; 600];
    for s in [[0.3, 0.3], [0.5, 0.75], [0.9, 0.75]] {
        schedule.extend(vec![s; 600]);
    }
    let mut group = c.benchmark_group("regulation_closed_loop_2400");
    for (form, backend, id) in [
        (Form::Condensed, Backend::ActiveSet, "active_set_condensed"),
        (Form::Sparse, Backend::Clarabel, "clarabel_sparse"),
    ] {
        group.bench_function(id, |bench| {
            bench.iter(|| {
                let options = SolverOptions {
                    backend,
                    ..Default::default()
                };
                let mut reg = fourtank_regulator(5, form, options).unwrap();
                simulate_fourtank(&plant, &mut reg, &schedule, H0_M, 5.0, &[]).unwrap()
            })
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(2));
    targets = plant_step, qp_solve, qp_long_horizon, qp_auto_table, qp_agent_closed_loop, qp_build, qp_build_ring, closed_loop
}
criterion_main!(benches);
