//! Explicit Runge–Kutta integrators for autonomous-in-input ODEs (input held over the step).

/// Classical RK4 over `dt` in `substeps` equal steps for ẋ = f(x), `f(x, out)` writing ẋ into
/// `out`; `project` is applied after each substep (the tank plants clamp levels there).
pub fn rk4(
    f: impl Fn(&[f64], &mut [f64]),
    x0: Vec<f64>,
    dt: f64,
    substeps: usize,
    mut project: impl FnMut(&mut [f64]),
) -> Vec<f64> {
    let n = x0.len();
    let h = dt / substeps as f64;
    let mut x = x0;
    let mut k = [vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    let mut stage = vec![0.0; n];
    for _ in 0..substeps {
        f(&x, &mut k[0]);
        for (s, weight) in [(1, 0.5), (2, 0.5), (3, 1.0)] {
            for i in 0..n {
                stage[i] = x[i] + weight * h * k[s - 1][i];
            }
            f(&stage, &mut k[s]);
        }
        for i in 0..n {
            x[i] += h / 6.0 * (k[0][i] + 2.0 * k[1][i] + 2.0 * k[2][i] + k[3][i]);
        }
        project(&mut x);
    }
    x
}

// Dormand–Prince 5(4) tableau (Dormand & Prince, J. Comput. Appl. Math. 6, 1980).
const A: [[f64; 6]; 7] = [
    [0.0; 6],
    [0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [
        19372.0 / 6561.0,
        -25360.0 / 2187.0,
        64448.0 / 6561.0,
        -212.0 / 729.0,
        0.0,
        0.0,
    ],
    [
        9017.0 / 3168.0,
        -355.0 / 33.0,
        46732.0 / 5247.0,
        49.0 / 176.0,
        -5103.0 / 18656.0,
        0.0,
    ],
    [
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
    ],
];
const B5: [f64; 7] = [
    35.0 / 384.0,
    0.0,
    500.0 / 1113.0,
    125.0 / 192.0,
    -2187.0 / 6784.0,
    11.0 / 84.0,
    0.0,
];
const B4: [f64; 7] = [
    5179.0 / 57600.0,
    0.0,
    7571.0 / 16695.0,
    393.0 / 640.0,
    -92097.0 / 339200.0,
    187.0 / 2100.0,
    1.0 / 40.0,
];

/// Adaptive Dormand–Prince 5(4) with mixed absolute/relative tolerance `tol`; the reference
/// against which the fixed-step plant integrator is checked. Returns the state and the number of
/// accepted steps, or `None` if the step size collapses (a non-integrable right-hand side).
pub fn dopri45(
    f: impl Fn(&[f64], &mut [f64]),
    x0: Vec<f64>,
    dt: f64,
    tol: f64,
    mut project: impl FnMut(&mut [f64]),
) -> Option<(Vec<f64>, usize)> {
    let n = x0.len();
    let mut x = x0;
    let mut t = 0.0;
    let mut h = dt / 100.0;
    let mut accepted = 0;
    let mut k = vec![vec![0.0; n]; 7];
    let mut xs = vec![0.0; n];
    while t < dt {
        h = h.min(dt - t);
        if h < dt * 1e-14 {
            return None;
        }
        for (s, a_row) in A.iter().enumerate() {
            xs.copy_from_slice(&x);
            let (done, rest) = k.split_at_mut(s);
            for (kj, a) in done.iter().zip(a_row) {
                for i in 0..n {
                    xs[i] += h * a * kj[i];
                }
            }
            f(&xs, &mut rest[0]);
        }
        let mut x5 = x.clone();
        let mut err: f64 = 0.0;
        for i in 0..n {
            let (mut d5, mut d4) = (0.0, 0.0);
            for s in 0..7 {
                d5 += B5[s] * k[s][i];
                d4 += B4[s] * k[s][i];
            }
            x5[i] += h * d5;
            let scale = tol * (1.0 + x[i].abs().max(x5[i].abs()));
            err = err.max((h * (d5 - d4)).abs() / scale);
        }
        if err <= 1.0 {
            t += h;
            x = x5;
            project(&mut x);
            accepted += 1;
        }
        let factor = if err == 0.0 {
            5.0
        } else {
            (0.9 * err.powf(-0.2)).clamp(0.2, 5.0)
        };
        h *= factor;
    }
    Some((x, accepted))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_integrate_exponential_decay() {
        let f = |x: &[f64], dx: &mut [f64]| dx[0] = -0.3 * x[0];
        let exact = (-0.3f64 * 2.0).exp();
        let rk = rk4(f, vec![1.0], 2.0, 20, |_| {});
        let (dp, _) = dopri45(f, vec![1.0], 2.0, 1e-12, |_| {}).unwrap();
        assert!((rk[0] - exact).abs() < 1e-8);
        assert!((dp[0] - exact).abs() < 1e-11);
    }
}
