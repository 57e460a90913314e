//! The real-time iteration's QP (Diehl, Bock & Schlöder, SIAM J. Control Optim. 43(5), 2005)
//! over N shooting intervals of a time-varying linearisation, condensed onto the inputs and
//! solved by the dense dual active-set method (`active_set`):
//!
//! ```text
//! minimise   Σ_k ‖ν_k − ν_s‖²_R + Σ_{k<N} ‖ξ_k − ξ_s‖²_Q + ‖ξ_N − ξ_s‖²_P + lᵀ(ν, ξ) + ρ₁ε + ρ₂ε²
//! subject to ξ_{k+1} = A_k ξ_k + B_k ν_k + c_k (ξ_0 given),  ν_min ≤ ν_k ≤ ν_max,
//!            ξ_min − ε ≤ ξ_k ≤ ξ_max + ε (k = 1..N),  ε ≥ 0
//! ```
//!
//! The states are eliminated, ξ = Γν + o: the multiple-shooting gaps c_k enter the free
//! response o, so the condensed QP is the sparse one exactly. The soft state bounds share one
//! slack ε, as the linear MPCs' do: with ρ₁ above the multipliers' sum the penalty is exact, so
//! ε = 0 whenever a plan inside the bounds exists, and ρ₂ > 0 keeps the Hessian positive
//! definite, which the dual active-set method needs.
//!
//! Per linearisation (`set_dynamics`) the condensed Hessian and rows are built and factorised
//! once; a solve changes only the gradient (the references and l), and the last active set
//! warm-starts the next solve: a distributed agent's iterations within a sample change l alone.

use super::active_set::ActiveSetQp;
use super::problem::{ensure_bounds, ensure_len};
use crate::error::{ensure_finite, ensure_vector, HdmpcError, Result};
use nalgebra::{DMatrix, DVector};
use std::time::Instant;

/// Sizes, weights and limits of the QP, in the deviations the caller's model uses.
#[derive(Clone, Debug)]
pub struct ShootingSpec {
    pub horizon: usize,
    /// Q, R and P (symmetric, R positive definite).
    pub q: DMatrix<f64>,
    pub r: DMatrix<f64>,
    pub p: DMatrix<f64>,
    pub x_min: DVector<f64>,
    pub x_max: DVector<f64>,
    pub u_min: DVector<f64>,
    pub u_max: DVector<f64>,
    /// ρ₁ and ρ₂ of the slack.
    pub soft_linear: f64,
    pub soft_quadratic: f64,
    pub max_iter: u32,
}

/// One solve: inputs ν_0..ν_{N−1} and states ξ_1..ξ_N (row-major), the slack ε, the active-set
/// iterations and the wall time.
#[derive(Clone, Debug)]
pub struct ShootingSolution {
    pub inputs: Vec<f64>,
    pub states: Vec<f64>,
    pub slack: f64,
    pub iterations: u32,
    pub converged: bool,
    pub solve_time_s: f64,
}

/// A soft state-bound row of the condensed QP: σ·(ξ)ᵢ − ε ≤ σ·limit (σ = 1 upper, −1 lower).
struct StateRow {
    state: usize,
    sign: f64,
    limit: f64,
}

pub struct ShootingQp {
    spec: ShootingSpec,
    nx: usize,
    nu: usize,
    /// Input-bound rows (variable, σ, σ·limit), then the soft state rows, then ε ≥ 0.
    input_rows: Vec<(usize, f64, f64)>,
    state_rows: Vec<StateRow>,
    /// ξ = Γν + o of the current linearisation; Γ is (N·n_x) × (N·n_u).
    gamma: DMatrix<f64>,
    offset: Vec<f64>,
    b_in: Vec<f64>,
    solver: Option<ActiveSetQp>,
    warm: Vec<usize>,
}

impl ShootingQp {
    pub fn new(spec: ShootingSpec) -> Result<Self> {
        let (nx, nu, n) = (spec.q.nrows(), spec.r.nrows(), spec.horizon);
        if n == 0 {
            return Err(HdmpcError::invalid("horizon", "at least 1"));
        }
        for (arg, m, dim) in [("q", &spec.q, nx), ("r", &spec.r, nu), ("p", &spec.p, nx)] {
            if m.nrows() != dim || m.ncols() != dim || dim == 0 {
                return Err(HdmpcError::dimension(
                    arg,
                    format!("({dim}, {dim}), non-empty"),
                    format!("({}, {})", m.nrows(), m.ncols()),
                ));
            }
            ensure_finite(arg, m.iter())?;
        }
        ensure_len("x_min", &spec.x_min, nx)?;
        ensure_len("x_max", &spec.x_max, nx)?;
        ensure_len("u_min", &spec.u_min, nu)?;
        ensure_len("u_max", &spec.u_max, nu)?;
        ensure_bounds(["x_min", "x_max"], &spec.x_min, &spec.x_max)?;
        ensure_bounds(["u_min", "u_max"], &spec.u_min, &spec.u_max)?;
        let input_rows = box_rows(spec.u_min.as_slice(), spec.u_max.as_slice(), n);
        let state_rows: Vec<StateRow> = box_rows(spec.x_min.as_slice(), spec.x_max.as_slice(), n)
            .into_iter()
            .map(|(state, sign, limit)| StateRow { state, sign, limit })
            .collect();
        if !state_rows.is_empty() {
            for (arg, w) in [
                ("soft_linear", spec.soft_linear),
                ("soft_quadratic", spec.soft_quadratic),
            ] {
                if !(w.is_finite() && w > 0.0) {
                    return Err(HdmpcError::invalid(arg, "a finite weight > 0"));
                }
            }
        }
        Ok(Self {
            nx,
            nu,
            input_rows,
            state_rows,
            gamma: DMatrix::zeros(n * nx, n * nu),
            offset: vec![0.0; n * nx],
            b_in: Vec::new(),
            solver: None,
            warm: Vec::new(),
            spec,
        })
    }

    /// Variables: the inputs, then ε if any state is bounded.
    pub fn n_variables(&self) -> usize {
        self.spec.horizon * self.nu + usize::from(self.has_slack())
    }

    pub fn n_constraints(&self) -> usize {
        self.input_rows.len() + self.state_rows.len() + usize::from(self.has_slack())
    }

    fn has_slack(&self) -> bool {
        !self.state_rows.is_empty()
    }

    /// A new linearisation: ξ_0 = `x0` (n_x), A_k, B_k row-major ((N·n_x·n_x), (N·n_x·n_u)) and
    /// the offsets c_k (N·n_x). Builds Γ, o and the factorised condensed QP.
    pub fn set_dynamics(&mut self, x0: &[f64], a: &[f64], b: &[f64], c: &[f64]) -> Result<()> {
        let (nx, nu, n) = (self.nx, self.nu, self.spec.horizon);
        for (arg, v, len) in [
            ("x0", x0, nx),
            ("a", a, n * nx * nx),
            ("b", b, n * nx * nu),
            ("c", c, n * nx),
        ] {
            ensure_vector(arg, v, len)?;
        }
        self.condense(x0, a, b, c);
        let h = self.hessian();
        let a_in = self.rows();
        self.b_in = self.right_hand_side();
        self.solver = Some(ActiveSetQp::new(
            h,
            DMatrix::zeros(0, 0),
            a_in,
            self.spec.max_iter,
        )?);
        Ok(())
    }

    /// Γ and o of ξ_{k+1} = A_k ξ_k + B_k ν_k + c_k: block (k, j < k) of Γ is A_k times block
    /// (k − 1, j), block (k, k) is B_k.
    fn condense(&mut self, x0: &[f64], a: &[f64], b: &[f64], c: &[f64]) {
        let (nx, nu, n) = (self.nx, self.nu, self.spec.horizon);
        self.gamma.fill(0.0);
        for k in 0..n {
            let a_k = &a[k * nx * nx..(k + 1) * nx * nx];
            let b_k = &b[k * nx * nu..(k + 1) * nx * nu];
            for i in 0..nx {
                let row = k * nx + i;
                let before: f64 = if k == 0 {
                    (0..nx).map(|l| a_k[i * nx + l] * x0[l]).sum()
                } else {
                    (0..nx)
                        .map(|l| a_k[i * nx + l] * self.offset[(k - 1) * nx + l])
                        .sum()
                };
                self.offset[row] = before + c[k * nx + i];
                for col in 0..k * nu {
                    self.gamma[(row, col)] = (0..nx)
                        .map(|l| a_k[i * nx + l] * self.gamma[((k - 1) * nx + l, col)])
                        .sum();
                }
                for j in 0..nu {
                    self.gamma[(row, k * nu + j)] = b_k[i * nu + j];
                }
            }
        }
    }

    /// The weight of ξ_{k+1}: Q, and P at the end.
    fn state_weight(&self, k: usize) -> &DMatrix<f64> {
        if k + 1 == self.spec.horizon {
            &self.spec.p
        } else {
            &self.spec.q
        }
    }

    /// W Γ, W = blkdiag(2Q, ..., 2Q, 2P).
    fn weighted_gamma(&self) -> DMatrix<f64> {
        let nx = self.nx;
        let mut wg = DMatrix::zeros(self.gamma.nrows(), self.gamma.ncols());
        for k in 0..self.spec.horizon {
            let block = self.state_weight(k) * self.gamma.rows(k * nx, nx) * 2.0;
            wg.rows_mut(k * nx, nx).copy_from(&block);
        }
        wg
    }

    fn hessian(&self) -> DMatrix<f64> {
        let (nu, n, nv) = (self.nu, self.spec.horizon, self.n_variables());
        let through_states = self.gamma.tr_mul(&self.weighted_gamma());
        // Symmetric to rounding: the solver checks it to 1e-10 of the largest entry.
        let mut inputs = (&through_states + through_states.transpose()) * 0.5;
        for k in 0..n {
            let mut block = inputs.view_mut((k * nu, k * nu), (nu, nu));
            block += &self.spec.r * 2.0;
        }
        let mut h = DMatrix::zeros(nv, nv);
        h.view_mut((0, 0), (n * nu, n * nu)).copy_from(&inputs);
        if self.has_slack() {
            h[(nv - 1, nv - 1)] = 2.0 * self.spec.soft_quadratic;
        }
        h
    }

    fn rows(&self) -> DMatrix<f64> {
        let nv = self.n_variables();
        let mut a_in = DMatrix::zeros(self.n_constraints(), nv);
        for (row, &(var, sign, _)) in self.input_rows.iter().enumerate() {
            a_in[(row, var)] = sign;
        }
        let first = self.input_rows.len();
        for (at, row) in self.state_rows.iter().enumerate() {
            let mut out = a_in.row_mut(first + at);
            for col in 0..self.gamma.ncols() {
                out[col] = row.sign * self.gamma[(row.state, col)];
            }
            out[nv - 1] = -1.0;
        }
        if self.has_slack() {
            a_in[(self.n_constraints() - 1, nv - 1)] = -1.0;
        }
        a_in
    }

    fn right_hand_side(&self) -> Vec<f64> {
        let inputs = self.input_rows.iter().map(|&(_, _, limit)| limit);
        let states = self
            .state_rows
            .iter()
            .map(|row| row.limit - row.sign * self.offset[row.state]);
        let slack = std::iter::repeat(0.0).take(usize::from(self.has_slack()));
        inputs.chain(states).chain(slack).collect()
    }

    /// Solves for the references ξ_s (n_x), ν_s (n_u) and the linear term `extra` on
    /// (ν_0..ν_{N−1}, ξ_1..ξ_N) (empty for none), from the last solve's active set.
    pub fn solve(&mut self, xi_s: &[f64], nu_s: &[f64], extra: &[f64]) -> Result<ShootingSolution> {
        let (nx, nu, n) = (self.nx, self.nu, self.spec.horizon);
        ensure_vector("xi_s", xi_s, nx)?;
        ensure_vector("nu_s", nu_s, nu)?;
        if !extra.is_empty() {
            ensure_vector("extra", extra, n * (nu + nx))?;
        }
        let g = self.gradient(xi_s, nu_s, extra);
        let Some(solver) = self.solver.as_mut() else {
            return Err(HdmpcError::invalid(
                "set_dynamics",
                "a call before the first solve",
            ));
        };
        let start = Instant::now();
        let sol = solver.solve(&g, &[], &self.b_in, &self.warm)?;
        let solve_time_s = start.elapsed().as_secs_f64();
        if sol.converged {
            self.warm.clone_from(&sol.active);
        } else {
            self.warm.clear();
        }
        let inputs = sol.x[..n * nu].to_vec();
        let mut states = self.offset.clone();
        for (s, row) in states.iter_mut().zip(self.gamma.row_iter()) {
            *s += row.iter().zip(&inputs).map(|(g, u)| g * u).sum::<f64>();
        }
        Ok(ShootingSolution {
            slack: if self.has_slack() { sol.x[n * nu] } else { 0.0 },
            inputs,
            states,
            iterations: sol.iterations,
            converged: sol.converged,
            solve_time_s,
        })
    }

    /// g_ν = −2R ν_s + l_ν + Γᵀ(W(o − ξ_s) + l_ξ), and ρ₁ on ε.
    fn gradient(&self, xi_s: &[f64], nu_s: &[f64], extra: &[f64]) -> Vec<f64> {
        let (nx, nu, n) = (self.nx, self.nu, self.spec.horizon);
        let mut state_term = vec![0.0; n * nx];
        for k in 0..n {
            let w = self.state_weight(k);
            for i in 0..nx {
                let mut v: f64 = (0..nx)
                    .map(|l| 2.0 * w[(i, l)] * (self.offset[k * nx + l] - xi_s[l]))
                    .sum();
                if !extra.is_empty() {
                    v += extra[n * nu + k * nx + i];
                }
                state_term[k * nx + i] = v;
            }
        }
        let mut g = vec![0.0; self.n_variables()];
        for (col, gk) in g.iter_mut().take(n * nu).enumerate() {
            let j = col % nu;
            let reference: f64 = (0..nu).map(|l| -2.0 * self.spec.r[(j, l)] * nu_s[l]).sum();
            let through_states: f64 = self
                .gamma
                .column(col)
                .iter()
                .zip(&state_term)
                .map(|(a, b)| a * b)
                .sum();
            *gk = reference + through_states + extra.get(col).copied().unwrap_or(0.0);
        }
        if self.has_slack() {
            g[n * nu] = self.spec.soft_linear;
        }
        g
    }
}

/// (stage·width + i, σ, σ·limit) for each finite limit of a box repeated over `stages` stages:
/// the upper limit (σ = 1) before the lower (σ = −1).
fn box_rows(lo: &[f64], hi: &[f64], stages: usize) -> Vec<(usize, f64, f64)> {
    let width = lo.len();
    let mut rows = Vec::new();
    for k in 0..stages {
        for i in 0..width {
            if hi[i].is_finite() {
                rows.push((k * width + i, 1.0, hi[i]));
            }
            if lo[i].is_finite() {
                rows.push((k * width + i, -1.0, -lo[i]));
            }
        }
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;

    const INF: f64 = f64::INFINITY;

    fn spec(n: usize, x_lim: f64, u_lim: f64) -> ShootingSpec {
        ShootingSpec {
            horizon: n,
            q: DMatrix::from_row_slice(2, 2, &[2.0, 0.3, 0.3, 1.0]),
            r: DMatrix::from_element(1, 1, 0.5),
            p: DMatrix::identity(2, 2) * 4.0,
            x_min: DVector::from_vec(vec![-x_lim, -INF]),
            x_max: DVector::from_vec(vec![x_lim, INF]),
            u_min: DVector::from_vec(vec![-u_lim]),
            u_max: DVector::from_vec(vec![u_lim]),
            soft_linear: 1e4,
            soft_quadratic: 1e2,
            max_iter: 1000,
        }
    }

    /// A time-varying linearisation: A_k, B_k, c_k change with k.
    fn dynamics(n: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..n {
            let t = k as f64 * 0.1;
            a.extend([1.0, 0.1 + t, -0.2 * t, 0.9]);
            b.extend([0.05, 0.1 + 0.5 * t]);
            c.extend([0.01 * t, -0.02]);
        }
        (a, b, c)
    }

    /// The equality-constrained QP in (ν, ξ) by its KKT system, for bounds that do not bind.
    fn kkt_solution(s: &ShootingSpec, x0: &[f64], extra: &[f64], xi_s: &[f64]) -> Vec<f64> {
        let n = s.horizon;
        let (a, b, c) = dynamics(n);
        let (nu, nx) = (1, 2);
        let nz = n * (nu + nx);
        let m = n * nx;
        let mut kkt = DMatrix::zeros(nz + m, nz + m);
        let mut rhs = DVector::zeros(nz + m);
        for k in 0..n {
            kkt[(k, k)] = 2.0 * s.r[(0, 0)];
            let w = if k + 1 == n { &s.p } else { &s.q };
            for i in 0..nx {
                for l in 0..nx {
                    kkt[(n + k * nx + i, n + k * nx + l)] = 2.0 * w[(i, l)];
                    rhs[n + k * nx + i] += 2.0 * w[(i, l)] * xi_s[l];
                }
            }
        }
        for (i, e) in extra.iter().enumerate() {
            rhs[i] -= e;
        }
        for k in 0..n {
            for i in 0..nx {
                let row = nz + k * nx + i;
                // ξ_{k+1} − A_k ξ_k − B_k ν_k = c_k (+ A_0 x0 at k = 0)
                kkt[(row, n + k * nx + i)] = 1.0;
                kkt[(row, k)] = -b[k * nx + i];
                rhs[row] = c[k * nx + i];
                for l in 0..nx {
                    let a_il = a[k * nx * nx + i * nx + l];
                    if k == 0 {
                        rhs[row] += a_il * x0[l];
                    } else {
                        kkt[(row, n + (k - 1) * nx + l)] = -a_il;
                    }
                }
            }
        }
        let sym = kkt.clone();
        for r in nz..nz + m {
            for col in 0..nz {
                kkt[(col, r)] = sym[(r, col)];
            }
        }
        kkt.lu()
            .solve(&rhs)
            .unwrap()
            .iter()
            .take(nz)
            .copied()
            .collect()
    }

    #[test]
    fn without_binding_limits_it_is_the_sparse_qps_kkt_point() {
        let n = 6;
        let s = spec(n, 1e3, 1e3);
        let (a, b, c) = dynamics(n);
        let x0 = [0.4, -0.3];
        let extra: Vec<f64> = (0..n * 3).map(|i| 0.01 * (i as f64).sin()).collect();
        let xi_s = [0.1, 0.05];
        let mut qp = ShootingQp::new(s.clone()).unwrap();
        qp.set_dynamics(&x0, &a, &b, &c).unwrap();
        let sol = qp.solve(&xi_s, &[0.2], &extra).unwrap();
        let want = kkt_solution(&s, &x0, &extra, &xi_s);
        assert!(sol.converged);
        let got: Vec<f64> = sol.inputs.iter().chain(&sol.states).copied().collect();
        let gap = got
            .iter()
            .zip(&want)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        // ν_s enters only through R: the KKT point above takes ν_s = 0, so compare with it there.
        let mut qp0 = ShootingQp::new(s).unwrap();
        qp0.set_dynamics(&x0, &a, &b, &c).unwrap();
        let sol0 = qp0.solve(&xi_s, &[0.0], &extra).unwrap();
        let got0: Vec<f64> = sol0.inputs.iter().chain(&sol0.states).copied().collect();
        let gap0 = got0
            .iter()
            .zip(&want)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(gap0 < 1e-9, "gap {gap0}");
        assert!(gap > 1e-6, "the input reference must move the plan");
        assert_eq!(sol0.slack, 0.0);
    }

    #[test]
    fn limits_hold_and_the_slack_is_used_only_when_no_plan_fits() {
        let n = 5;
        let (a, b, c) = dynamics(n);
        let mut qp = ShootingQp::new(spec(n, 0.5, 0.3)).unwrap();
        qp.set_dynamics(&[0.45, 0.0], &a, &b, &c).unwrap();
        let sol = qp.solve(&[0.4, 0.0], &[0.0], &[]).unwrap();
        assert!(sol.converged);
        assert!(sol.inputs.iter().all(|u| u.abs() <= 0.3 + 1e-12));
        assert!(sol.states.chunks(2).all(|x| x[0].abs() <= 0.5 + 1e-9));
        assert!(sol.slack.abs() < 1e-12);
        // Starting far outside the level limit no input returns in one step: the slack takes it.
        qp.set_dynamics(&[3.0, 0.0], &a, &b, &c).unwrap();
        let far = qp.solve(&[0.0, 0.0], &[0.0], &[]).unwrap();
        assert!(far.converged && far.slack > 1.0);
    }

    #[test]
    fn wrong_shapes_and_a_solve_before_the_dynamics_are_errors() {
        let mut qp = ShootingQp::new(spec(3, 1.0, 1.0)).unwrap();
        assert!(qp.solve(&[0.0, 0.0], &[0.0], &[]).is_err());
        let (a, b, c) = dynamics(3);
        assert!(qp.set_dynamics(&[0.0], &a, &b, &c).is_err());
        assert!(qp.set_dynamics(&[0.0, 0.0], &a[1..], &b, &c).is_err());
        qp.set_dynamics(&[0.0, 0.0], &a, &b, &c).unwrap();
        assert!(qp.solve(&[0.0, 0.0], &[0.0], &[1.0]).is_err());
        let mut bad = spec(3, 1.0, 1.0);
        bad.soft_quadratic = 0.0;
        assert!(ShootingQp::new(bad).is_err());
        let crossed = spec(3, 1.0, -1.0);
        assert!(matches!(
            ShootingQp::new(crossed),
            Err(HdmpcError::InvalidValue { arg: "u_min", .. })
        ));
    }
}
