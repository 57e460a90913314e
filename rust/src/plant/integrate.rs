//! Explicit Runge–Kutta integrators for small autonomous-in-input ODEs (input held over the step).

/// Classical RK4 over `dt` in `substeps` equal steps; `project` is applied after each substep
/// (the four-tank plant clamps levels at 0 m there).
pub fn rk4<const N: usize>(
    f: impl Fn(&[f64; N]) -> [f64; N],
    x0: [f64; N],
    dt: f64,
    substeps: usize,
    project: impl Fn(&mut [f64; N]),
) -> [f64; N] {
    let h = dt / substeps as f64;
    let mut x = x0;
    for _ in 0..substeps {
        let k1 = f(&x);
        let k2 = f(&axpy(&x, 0.5 * h, &k1));
        let k3 = f(&axpy(&x, 0.5 * h, &k2));
        let k4 = f(&axpy(&x, h, &k3));
        for i in 0..N {
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        project(&mut x);
    }
    x
}

fn axpy<const N: usize>(x: &[f64; N], a: f64, k: &[f64; N]) -> [f64; N] {
    std::array::from_fn(|i| x[i] + a * k[i])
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
pub fn dopri45<const N: usize>(
    f: impl Fn(&[f64; N]) -> [f64; N],
    x0: [f64; N],
    dt: f64,
    tol: f64,
    project: impl Fn(&mut [f64; N]),
) -> Option<([f64; N], usize)> {
    let mut x = x0;
    let mut t = 0.0;
    let mut h = dt / 100.0;
    let mut accepted = 0;
    while t < dt {
        h = h.min(dt - t);
        if h < dt * 1e-14 {
            return None;
        }
        let mut k = [[0.0; N]; 7];
        for s in 0..7 {
            let mut xs = x;
            for (j, kj) in k.iter().enumerate().take(s) {
                for i in 0..N {
                    xs[i] += h * A[s][j] * kj[i];
                }
            }
            k[s] = f(&xs);
        }
        let mut x5 = x;
        let mut err: f64 = 0.0;
        for i in 0..N {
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
        let f = |x: &[f64; 1]| [-0.3 * x[0]];
        let exact = (-0.3f64 * 2.0).exp();
        let rk = rk4(f, [1.0], 2.0, 20, |_| {});
        let (dp, _) = dopri45(f, [1.0], 2.0, 1e-12, |_| {}).unwrap();
        assert!((rk[0] - exact).abs() < 1e-8);
        assert!((dp[0] - exact).abs() < 1e-11);
    }
}
