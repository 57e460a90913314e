//! Offset-free MPC for regulation (Maeder & Morari, CDC 2007), one sample per `step`:
//!
//! 1. (x̂, d̂) ← steady-state Kalman filter on the disturbance-augmented model
//! 2. (x_s, u_s) ← [I − A, −B; H, 0]⁺ [d̂; s − H x_op]   (pseudo-inverse computed once)
//! 3. plan ← MPC QP with x0 = x̂, references (x_s, u_s), affine term c = d̂
//! 4. apply u_0 (or the shifted previous plan if the solve failed); tell the filter u_0

use crate::error::{ensure_finite, HdmpcError, Result};
use crate::estimate::SteadyStateKalman;
use crate::linalg::ensure_shape;
use crate::qp::{Form, MpcParams, MpcSpec, ParametricQp, QpSolver, SolverOptions, Terminal};
use nalgebra::{DMatrix, DVector};

/// Everything the regulator is built from; the model is in deviation from (x_op, u_op).
#[derive(Clone, Debug)]
pub struct RegulatorDesign {
    pub spec: MpcSpec,
    pub c: DMatrix<f64>,
    pub tracked: DMatrix<f64>,
    pub x_op: DVector<f64>,
    pub u_op: DVector<f64>,
    /// Variances (state, disturbance, measurement) of the estimator.
    pub noise: [f64; 3],
    pub form: Form,
    pub options: SolverOptions,
}

/// Counts of one controller's solves over a run; time in s.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SolveStats {
    pub solves: u64,
    pub iterations: u64,
    pub solver_time_s: f64,
    pub fallbacks: u64,
    pub soft_violations: u64,
    pub targets_outside_bounds: u64,
}

pub struct OffsetFreeRegulator {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    y_op: DVector<f64>,
    r_op: DVector<f64>,
    u_op: DVector<f64>,
    target_map: DMatrix<f64>,
    bounds: [DVector<f64>; 4],
    kalman: SteadyStateKalman,
    solver: QpSolver,
    params: MpcParams,
    plan: Option<Vec<f64>>,
    pub stats: SolveStats,
}

impl OffsetFreeRegulator {
    pub fn new(design: RegulatorDesign) -> Result<Self> {
        let mut spec = design.spec;
        spec.terminal = Terminal::Free;
        spec.tracking = None;
        spec.validate()?;
        let (nx, nu) = (spec.nx(), spec.nu());
        let nr = design.tracked.nrows();
        ensure_shape("tracked", &design.tracked, nr, nx)?;
        ensure_shape("c", &design.c, design.c.nrows(), nx)?;
        for (arg, v) in [("x_op", &design.x_op), ("u_op", &design.u_op)] {
            ensure_finite(arg, v.iter())?;
        }
        if design.x_op.len() != nx || design.u_op.len() != nu {
            return Err(HdmpcError::dimension(
                "x_op/u_op",
                format!("({nx},)/({nu},)"),
                "other lengths",
            ));
        }
        let kalman =
            SteadyStateKalman::offset_free(&spec.a, &spec.b, &design.c, design.noise, true)?;
        let mut target = DMatrix::zeros(nx + nr, nx + nu);
        target
            .view_mut((0, 0), (nx, nx))
            .copy_from(&(DMatrix::identity(nx, nx) - &spec.a));
        target.view_mut((0, nx), (nx, nu)).copy_from(&(-&spec.b));
        target
            .view_mut((nx, 0), (nr, nx))
            .copy_from(&design.tracked);
        let target_map = target
            .svd(true, true)
            .pseudo_inverse(1e-12)
            .map_err(|e| HdmpcError::Solver(e.to_string()))?;
        let bounds = [
            spec.x_min.clone(),
            spec.x_max.clone(),
            spec.u_min.clone(),
            spec.u_max.clone(),
        ];
        let qp = ParametricQp::build(&spec, design.form)?;
        Ok(Self {
            y_op: &design.c * &design.x_op,
            r_op: &design.tracked * &design.x_op,
            u_op: design.u_op,
            a: spec.a.clone(),
            b: spec.b.clone(),
            target_map,
            bounds,
            kalman,
            solver: QpSolver::new(qp, &design.options)?,
            params: MpcParams::default(),
            plan: None,
            stats: SolveStats::default(),
        })
    }

    /// (n_y, n_u, n_r): measurement, input and set-point lengths.
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.y_op.len(), self.u_op.len(), self.r_op.len())
    }

    pub fn qp(&self) -> &ParametricQp {
        self.solver.qp()
    }

    pub fn backend_name(&self) -> &'static str {
        self.solver.backend_name()
    }

    pub fn reset(&mut self) -> Result<()> {
        self.plan = None;
        self.stats = SolveStats::default();
        self.kalman.reset(&vec![0.0; self.kalman.n_states()])
    }

    /// One sample: absolute measurement y and set-points → absolute input.
    pub fn step(&mut self, y: &[f64], setpoint: &[f64]) -> Result<Vec<f64>> {
        let (nx, nu) = (self.a.nrows(), self.b.ncols());
        if setpoint.len() != self.r_op.len() {
            return Err(HdmpcError::dimension(
                "setpoint",
                format!("({},)", self.r_op.len()),
                format!("({},)", setpoint.len()),
            ));
        }
        ensure_finite("setpoint", setpoint.iter())?;
        if y.len() != self.y_op.len() {
            return Err(HdmpcError::dimension(
                "y",
                format!("({},)", self.y_op.len()),
                format!("({},)", y.len()),
            ));
        }
        let y_dev: Vec<f64> = y.iter().zip(self.y_op.iter()).map(|(a, b)| a - b).collect();
        let estimate = self.kalman.correct(&y_dev)?.to_vec();
        let (x_hat, d_hat) = estimate.split_at(nx);
        let mut rhs = DVector::zeros(self.target_map.ncols());
        rhs.rows_mut(0, nx).copy_from_slice(d_hat);
        for (i, (s, r0)) in setpoint.iter().zip(self.r_op.iter()).enumerate() {
            rhs[nx + i] = s - r0;
        }
        let target = &self.target_map * rhs;
        self.count_target(&target, nx);
        let p = &mut self.params;
        p.x0.clear();
        p.x0.extend_from_slice(x_hat);
        p.x_ref.clear();
        p.x_ref.extend(target.rows(0, nx).iter());
        p.u_ref.clear();
        p.u_ref.extend(target.rows(nx, nu).iter());
        p.c.clear();
        p.c.extend_from_slice(d_hat);
        let sol = self.solver.solve(&self.params)?;
        self.stats.solves += 1;
        self.stats.iterations += u64::from(sol.iterations);
        self.stats.solver_time_s += sol.solve_time_s;
        let inputs = if sol.status.is_usable() {
            if sol.slack > 1e-6 {
                self.stats.soft_violations += 1;
            }
            sol.inputs
        } else {
            self.stats.fallbacks += 1;
            self.fallback_plan(nu)
        };
        let u = inputs[..nu].to_vec();
        self.plan = Some(inputs);
        self.kalman.predict(&u)?;
        Ok(u.iter().zip(self.u_op.iter()).map(|(a, b)| a + b).collect())
    }

    fn count_target(&mut self, target: &DVector<f64>, nx: usize) {
        let [x_lo, x_hi, u_lo, u_hi] = &self.bounds;
        let outside = |v: f64, lo: f64, hi: f64| v < lo || v > hi;
        let x_out = (0..nx).any(|i| outside(target[i], x_lo[i], x_hi[i]));
        let u_out = (0..u_lo.len()).any(|i| outside(target[nx + i], u_lo[i], u_hi[i]));
        if x_out || u_out {
            self.stats.targets_outside_bounds += 1;
        }
    }

    /// The previous plan shifted by one sample (last input repeated), or the operating input.
    fn fallback_plan(&self, nu: usize) -> Vec<f64> {
        match &self.plan {
            Some(prev) => {
                let mut shifted = prev[nu..].to_vec();
                shifted.extend_from_slice(&prev[prev.len() - nu..]);
                shifted
            }
            None => {
                let [.., u_lo, u_hi] = &self.bounds;
                let hold: Vec<f64> = (0..nu).map(|i| 0.0f64.clamp(u_lo[i], u_hi[i])).collect();
                hold.repeat(self.qp().horizon)
            }
        }
    }
}
