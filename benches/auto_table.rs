//! The auto table's long horizons (benches/README.md, session of 2026-12-17), where criterion's
//! sampling would take minutes per point: the four-tank regulation QP ("c") or one agent's QP
//! ("a", `sim::benchmark::fourtank_agent_spec`) at horizon N, condensed with the active set or sparse
//! with the Riccati method, solved for the 64 states of benches/core.rs in turn for `seconds`.
//! Prints µs per update + solve, the engine's share (`solve_time_s`) and the mean iterations.
//! `cargo bench --bench auto_table -- c600 [seconds] [riccati]`.

use hdmpc::qp::{Backend, Form, MpcParams, ParametricQp, QpSolver, SolverOptions};
use hdmpc::sim::benchmark::{fourtank_agent_spec, fourtank_regulation_spec};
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
        "a" => (fourtank_agent_spec(horizon).unwrap(), 2),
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
