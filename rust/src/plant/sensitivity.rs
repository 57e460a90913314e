//! RK4 with the exact sensitivities of the integrator: the discrete model a shooting method
//! linearises (`TankRing::shoot`).

use nalgebra::{DMatrix, DVector};

/// One classical RK4 sample of ẋ = f(x, u) from `x0` with u held, in `substeps` equal steps, and
/// its derivatives (∂x⁺/∂x0, ∂x⁺/∂u) by the chain rule through every stage. `f(x, out)` writes ẋ;
/// `jac(x, a)` writes ∂f/∂x at x into `a`; `b` is ∂f/∂u, constant in x (the tank plants: the
/// pumps enter linearly).
pub fn rk4_sensitivities(
    f: impl Fn(&[f64], &mut [f64]),
    jac: impl Fn(&[f64], &mut DMatrix<f64>),
    b: &DMatrix<f64>,
    x0: &[f64],
    dt: f64,
    substeps: usize,
) -> (Vec<f64>, DMatrix<f64>, DMatrix<f64>) {
    let (n, m) = (x0.len(), b.ncols());
    let h = dt / substeps as f64;
    let mut x = DVector::from_column_slice(x0);
    let mut sx = DMatrix::<f64>::identity(n, n);
    let mut su = DMatrix::<f64>::zeros(n, m);
    let mut a = DMatrix::<f64>::zeros(n, n);
    let mut k = vec![0.0; n];
    for _ in 0..substeps {
        let (mut point, mut px, mut pu) = (x.clone(), sx.clone(), su.clone());
        let mut sum = DVector::<f64>::zeros(n);
        let mut sum_x = DMatrix::<f64>::zeros(n, n);
        let mut sum_u = DMatrix::<f64>::zeros(n, m);
        for (stage, (next_weight, sum_weight)) in [(0.5, 1.0), (0.5, 2.0), (1.0, 2.0), (0.0, 1.0)]
            .into_iter()
            .enumerate()
        {
            f(point.as_slice(), &mut k);
            jac(point.as_slice(), &mut a);
            let kv = DVector::from_column_slice(&k);
            let kx = &a * &px;
            let ku = &a * &pu + b;
            sum += sum_weight * &kv;
            sum_x += sum_weight * &kx;
            sum_u += sum_weight * &ku;
            if stage < 3 {
                point = &x + next_weight * h * &kv;
                px = &sx + next_weight * h * &kx;
                pu = &su + next_weight * h * &ku;
            }
        }
        x += h / 6.0 * sum;
        sx += h / 6.0 * sum_x;
        su += h / 6.0 * sum_u;
    }
    (x.as_slice().to_vec(), sx, su)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_system_sensitivities_are_the_rk4_transition_matrices() {
        // ẋ = A x + B u: RK4's map is x⁺ = T x + S u with T the degree-4 Taylor polynomial of e^{Ah}
        // per substep; finite differences of the map must agree with the sensitivities.
        let am = DMatrix::from_row_slice(2, 2, &[-0.3, 0.2, 0.0, -0.5]);
        let bm = DMatrix::from_row_slice(2, 1, &[0.1, 1.0]);
        let u = 0.7;
        let f = |x: &[f64], out: &mut [f64]| {
            let v = &am * DVector::from_column_slice(x) + &bm * u;
            out.copy_from_slice(v.as_slice());
        };
        let jac = |_: &[f64], a: &mut DMatrix<f64>| a.copy_from(&am);
        let x0 = [0.4, -0.2];
        let (x1, sx, _) = rk4_sensitivities(f, jac, &bm, &x0, 2.0, 3);
        for j in 0..2 {
            let mut xp = x0;
            xp[j] += 1e-6;
            let (xj, _, _) = rk4_sensitivities(f, jac, &bm, &xp, 2.0, 3);
            for i in 0..2 {
                assert!(((xj[i] - x1[i]) / 1e-6 - sx[(i, j)]).abs() < 1e-8);
            }
        }
    }
}
