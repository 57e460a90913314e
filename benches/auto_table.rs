//! The auto table's long horizons (benches/README.md, session of 2026-12-17), where criterion's
//! sampling would take minutes per point: the four-tank regulation QP ("c") or one agent's QP
//! ("a", benches/core.rs's `agent_spec`) at horizon N, condensed with the active set or sparse
//! with the Riccati method, solved for the 64 states of benches/core.rs in turn for `seconds`.
//! Prints µs per update + solve, the engine's share (`solve_time_s`) and the mean iterations.
//! `cargo bench --bench auto_table -- c600 [seconds] [riccati]`.

use hdmpc::qp::{Backend, Form, MpcParams, MpcSpec, ParametricQp, QpSolver, SolverOptions};
use hdmpc::sim::benchmark::fourtank_regulation_spec;
use std::time::Instant;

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

/// benches/core.rs's agent: tanks 1 and 3 driven by pump a.
fn agent_spec(horizon: usize) -> MpcSpec {
    let full = fourtank_regulation_spec(horizon).unwrap();
    let pick =
        |m: &nalgebra::DMatrix<f64>, cols: &[usize]| m.select_rows(&[0, 2]).select_columns(cols);
    let pick_v = |v: &nalgebra::DVector<f64>, idx: &[usize]| v.select_rows(idx);
    MpcSpec {
        a: pick(&full.a, &[0, 2]),
        b: pick(&full.b, &[0]),
        q: pick(&full.q, &[0, 2]),
        r: full.r.select_rows(&[0]).select_columns(&[0]),
        p: pick(&full.p, &[0, 2]),
        x_min: pick_v(&full.x_min, &[0, 2]),
        x_max: pick_v(&full.x_max, &[0, 2]),
        u_min: pick_v(&full.u_min, &[0]),
        u_max: pick_v(&full.u_max, &[0]),
        ..full
    }
}

fn main() {
    // `cargo bench` passes "--bench"; the case is the first other argument.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let Some(case) = args.first() else {
        println!("usage: cargo bench --bench auto_table -- c600|a1000 [seconds] [riccati]");
        return;
    };
    let seconds: f64 = args.get(1).map_or(2.0, |s| s.parse().unwrap());
    let riccati = args.get(2).is_some_and(|s| s == "riccati");
    let horizon: usize = case[1..].parse().unwrap();
    let (spec, nx) = match &case[..1] {
        "c" => (fourtank_regulation_spec(horizon).unwrap(), 4),
        "a" => (agent_spec(horizon), 2),
        _ => panic!("case: c<N> or a<N>"),
    };
    let (form, backend) = if riccati {
        (Form::Sparse, Backend::Riccati)
    } else {
        (Form::Condensed, Backend::ActiveSet)
    };
    let build = Instant::now();
    let qp = ParametricQp::build(&spec, form).unwrap();
    let options = SolverOptions {
        backend,
        ..Default::default()
    };
    let mut solver = QpSolver::new(qp, &options).unwrap();
    let build_s = build.elapsed().as_secs_f64();
    let params: Vec<MpcParams> = states(64)
        .iter()
        .map(|x| MpcParams {
            x0: x[..nx].to_vec(),
            ..Default::default()
        })
        .collect();
    let (mut solves, mut engine_s, mut iterations) = (0u64, 0.0, 0u64);
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        for p in &params {
            let sol = solver.solve(p).unwrap();
            engine_s += sol.solve_time_s;
            iterations += u64::from(sol.iterations);
            solves += 1;
        }
    }
    let per = 1e6 * start.elapsed().as_secs_f64() / solves as f64;
    println!(
        "{case} {}: {per:.1} µs per update + solve, engine {:.1} µs, {:.2} iterations, set-up {build_s:.2} s",
        solver.backend_name(),
        1e6 * engine_s / solves as f64,
        iterations as f64 / solves as f64,
    );
}
