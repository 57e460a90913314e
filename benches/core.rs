//! Criterion benchmarks of the per-sample kernels: plant step, QP update + solve (both forms),
//! and the one-off stacking of the condensed and sparse QPs. Results: benches/README.md.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use hdmpc::control::{OffsetFreeRegulator, RegulatorDesign};
use hdmpc::linalg::dare;
use hdmpc::model::LinearModel;
use hdmpc::plant::{FourTank, FourTankParams};
use hdmpc::qp::{
    Backend, Form, MpcParams, MpcSpec, ParametricQp, QpSolver, SolverOptions, Terminal,
};
use hdmpc::sim::simulate_fourtank;
use nalgebra::{DMatrix, DVector};
use std::hint::black_box;

fn fourtank_spec(horizon: usize) -> MpcSpec {
    let params = FourTankParams::default();
    let plant = FourTank::new(params.clone(), 1.0).unwrap();
    let h0 = [0.65, 0.66, 0.65, 0.66];
    let (a, b) = plant.linearize(&h0).unwrap();
    let m = LinearModel::new(a, b, DMatrix::identity(4, 4), DMatrix::zeros(4, 2))
        .unwrap()
        .discretize_zoh(5.0)
        .unwrap();
    let q = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1.0, 0.0, 0.0]));
    let r = DMatrix::identity(2, 2) * 0.01;
    let p = dare(&m.a, &m.b, &q, &r).unwrap();
    let dev = |v: [f64; 4]| DVector::from_iterator(4, (0..4).map(|i| v[i] - h0[i]));
    MpcSpec {
        a: m.a,
        b: m.b,
        q,
        r,
        p,
        horizon,
        x_min: dev(params.h_min_m),
        x_max: dev(params.h_max_m),
        u_min: DVector::from_vec(vec![-1.63, -2.0]),
        u_max: DVector::from_vec(vec![3.26 - 1.63, 2.0]),
        terminal: Terminal::Free,
        tracking: None,
        soft_linear: 1e4,
        soft_quadratic: 1e2,
    }
}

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
        bench.iter(|| {
            plant.step(
                black_box(&[0.65, 0.66, 0.65, 0.66]),
                black_box(&[1.63, 2.0]),
                5.0,
            )
        })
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
            let qp = ParametricQp::build(&fourtank_spec(horizon), form).unwrap();
            let options = SolverOptions {
                backend,
                iterative_refinement,
                ..Default::default()
            };
            let mut solver = QpSolver::new(qp, &options).unwrap();
            let mut i = 0;
            group.bench_with_input(BenchmarkId::new(id, horizon), &horizon, |bench, _| {
                bench.iter(|| {
                    i = (i + 1) % xs.len();
                    let params = MpcParams {
                        x0: xs[i].clone(),
                        ..Default::default()
                    };
                    solver.solve(black_box(&params)).unwrap()
                })
            });
        }
    }
    group.finish();
}

fn qp_build(c: &mut Criterion) {
    let mut group = c.benchmark_group("qp_build");
    for horizon in [5, 25] {
        let spec = fourtank_spec(horizon);
        for (form, label) in [(Form::Sparse, "sparse"), (Form::Condensed, "condensed")] {
            group.bench_with_input(BenchmarkId::new(label, horizon), &horizon, |bench, _| {
                bench.iter(|| ParametricQp::build(black_box(&spec), form).unwrap())
            });
        }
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
                let mut reg = regulator(form, backend);
                simulate_fourtank(&plant, &mut reg, &schedule, [0.65, 0.66, 0.65, 0.66], 5.0)
                    .unwrap()
            })
        });
    }
    group.finish();
}

fn regulator(form: Form, backend: Backend) -> OffsetFreeRegulator {
    let spec = fourtank_spec(5);
    let x_op = DVector::from_vec(vec![0.65, 0.66, 0.65, 0.66]);
    OffsetFreeRegulator::new(RegulatorDesign {
        spec,
        c: DMatrix::identity(4, 4),
        tracked: DMatrix::identity(2, 4),
        x_op,
        u_op: DVector::from_vec(vec![1.63, 2.0]),
        noise: [1e-8, 1e-6, 1e-6],
        form,
        options: SolverOptions {
            backend,
            ..Default::default()
        },
    })
    .unwrap()
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(2));
    targets = plant_step, qp_solve, qp_build, closed_loop
}
criterion_main!(benches);
