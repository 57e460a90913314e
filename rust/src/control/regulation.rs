//! Offset-free MPC for regulation (Maeder & Morari, CDC 2007), one sample per `step`:
//!
//! 1. (x̂, d̂) ← steady-state Kalman filter on the disturbance-augmented model (started at
//!    x̂ = C⁺ (y − y_op), d̂ = 0 on the first sample)
//! 2. (x_s, u_s) ← [I − A, −B; H, 0]⁺ [B_d d̂; s − H x_op − T C_d d̂]   (pseudo-inverse computed
//!    once; T C_d d̂ is what the disturbance adds to the tracked outputs)
//! 3. plan ← MPC QP with x0 = x̂, references (x_s, u_s), affine term c = B_d d̂
//! 4. apply u_0 (the QP layer substitutes the shifted previous plan if the solve failed);
//!    tell the filter u_0

use crate::error::{ensure_finite, ensure_vector, HdmpcError, Result};
use crate::estimate::SteadyStateKalman;
use crate::linalg::ensure_shape;
use crate::model::AdmissibleTarget;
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
    /// The disturbance model x⁺ = … + B_d d, y = C x + C_d d (n_x × n_d, n_y × n_d).
    pub b_d: DMatrix<f64>,
    pub c_d: DMatrix<f64>,
    /// What d adds to the tracked outputs (n_r × n_d): T C_d with H = T C.
    pub tracked_d: DMatrix<f64>,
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
    b_d: DMatrix<f64>,
    tracked_d: DMatrix<f64>,
    target: AdmissibleTarget,
    kalman: SteadyStateKalman,
    solver: QpSolver,
    params: MpcParams,
    pub stats: SolveStats,
}

impl OffsetFreeRegulator {
    pub fn new(design: RegulatorDesign) -> Result<Self> {
        let spec = design.spec;
        if spec.terminal != Terminal::Free || spec.tracking.is_some() {
            return Err(HdmpcError::invalid(
                "qp",
                "a regulation QP (terminal 'free', no tracking): the target comes from the estimator",
            ));
        }
        spec.validate()?;
        let (nx, nu) = (spec.nx(), spec.nu());
        let nr = design.tracked.nrows();
        ensure_shape("tracked", &design.tracked, nr, nx)?;
        ensure_finite("tracked", design.tracked.iter())?;
        ensure_shape("c", &design.c, design.c.nrows(), nx)?;
        ensure_finite("c", design.c.iter())?;
        ensure_vector("x_op", design.x_op.as_slice(), nx)?;
        ensure_vector("u_op", design.u_op.as_slice(), nu)?;
        let nd = design.b_d.ncols();
        ensure_shape("tracked_d", &design.tracked_d, nr, nd)?;
        ensure_finite("tracked_d", design.tracked_d.iter())?;
        let kalman = SteadyStateKalman::offset_free(
            &spec.a,
            &spec.b,
            &design.c,
            &design.b_d,
            &design.c_d,
            design.noise,
        )?;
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
            b_d: design.b_d,
            tracked_d: design.tracked_d,
            a: spec.a.clone(),
            b: spec.b.clone(),
            target: AdmissibleTarget::new(&spec.a, &spec.b, &design.tracked, &bounds)?,
            kalman,
            solver: QpSolver::new(qp, &design.options)?,
            params: MpcParams::default(),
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
        self.solver.reset();
        self.stats = SolveStats::default();
        self.kalman.restart();
        Ok(())
    }

    /// One sample: absolute measurement y and set-points → absolute input.
    pub fn step(&mut self, y: &[f64], setpoint: &[f64]) -> Result<Vec<f64>> {
        let (nx, nu) = (self.a.nrows(), self.b.ncols());
        ensure_vector("setpoint", setpoint, self.r_op.len())?;
        ensure_vector("y", y, self.y_op.len())?;
        let y_dev: Vec<f64> = y.iter().zip(self.y_op.iter()).map(|(a, b)| a - b).collect();
        let estimate = self.kalman.correct(&y_dev)?.to_vec();
        let (x_hat, d_hat) = estimate.split_at(nx);
        let d_hat = DVector::from_column_slice(d_hat);
        let c = &self.b_d * &d_hat;
        let shift = &self.tracked_d * &d_hat;
        let r: Vec<f64> = setpoint
            .iter()
            .zip(self.r_op.iter().zip(shift.iter()))
            .map(|(s, (r0, dz))| s - r0 - dz)
            .collect();
        let (target, outside) = self.target.target(c.as_slice(), &r)?;
        self.stats.targets_outside_bounds += u64::from(outside);
        let p = &mut self.params;
        p.x0.clear();
        p.x0.extend_from_slice(x_hat);
        p.x_ref.clear();
        p.x_ref.extend(target.rows(0, nx).iter());
        p.u_ref.clear();
        p.u_ref.extend(target.rows(nx, nu).iter());
        p.c.clear();
        p.c.extend_from_slice(c.as_slice());
        let sol = self.solver.solve(&self.params)?;
        self.stats.solves += 1;
        self.stats.iterations += u64::from(sol.iterations);
        self.stats.solver_time_s += sol.solve_time_s;
        self.stats.fallbacks += u64::from(sol.fallback);
        self.stats.soft_violations += u64::from(sol.violates_soft_bounds());
        let u = sol.inputs[..nu].to_vec();
        self.kalman.predict(&u)?;
        Ok(u.iter().zip(self.u_op.iter()).map(|(a, b)| a + b).collect())
    }
}

#[cfg(test)]
mod tests {
    use crate::qp::{Form, SolverOptions};
    use crate::sim::benchmark::{fourtank_regulation_spec, fourtank_regulator, H0_M};

    #[test]
    fn an_unreachable_setpoint_gets_the_closest_admissible_steady_state() {
        let mut reg = fourtank_regulator(5, Form::Condensed, SolverOptions::default()).unwrap();
        let u = reg.step(&H0_M, &[5.0, -3.0]).unwrap();
        assert_eq!(reg.stats.targets_outside_bounds, 1);
        let spec = fourtank_regulation_spec(5).unwrap();
        let (x_lo, x_hi, u_lo, u_hi) = (&spec.x_min, &spec.x_max, &spec.u_min, &spec.u_max);
        let inside = |v: &[f64], lo: &nalgebra::DVector<f64>, hi: &nalgebra::DVector<f64>| {
            v.iter()
                .zip(lo.iter().zip(hi.iter()))
                .all(|(&x, (&l, &h))| x >= l - 1e-9 && x <= h + 1e-9)
        };
        assert!(
            inside(&reg.params.x_ref, x_lo, x_hi),
            "{:?}",
            reg.params.x_ref
        );
        assert!(
            inside(&reg.params.u_ref, u_lo, u_hi),
            "{:?}",
            reg.params.u_ref
        );
        // A steady state of the model with the estimate's disturbance (c = d̂).
        let (x, us) = (
            nalgebra::DVector::from_column_slice(&reg.params.x_ref),
            nalgebra::DVector::from_column_slice(&reg.params.u_ref),
        );
        let d = nalgebra::DVector::from_column_slice(&reg.params.c);
        let residual = &x - (&reg.a * &x + &reg.b * &us + d);
        assert!(residual.amax() < 1e-8, "{residual}");
        // h1 as high and h2 as low as the limits let them (the set-point asks 5 m and −3 m).
        assert!(x[0] > x[1], "{x}");
        assert!(u.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn a_reachable_setpoint_keeps_the_least_squares_target() {
        let mut reg = fourtank_regulator(5, Form::Condensed, SolverOptions::default()).unwrap();
        reg.step(&H0_M, &[0.5, 0.75]).unwrap();
        assert_eq!(reg.stats.targets_outside_bounds, 0);
    }
}
