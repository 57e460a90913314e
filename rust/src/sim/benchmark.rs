//! The four-tank benchmark's regulation MPC as plain Rust data, shared by the closed-loop tests
//! and the criterion benchmarks (the Python layer builds the same design from its dataclasses).

use crate::control::{OffsetFreeRegulator, RegulatorDesign};
use crate::error::Result;
use crate::linalg::dare;
use crate::model::LinearModel;
use crate::plant::{FourTank, FourTankParams};
use crate::qp::{Form, MpcSpec, SolverOptions, Terminal};
use nalgebra::{DMatrix, DVector};

/// Operating point h⁰ (m) and q⁰ (m³/h) of the benchmark (notes §2).
pub const H0_M: [f64; 4] = [0.65, 0.66, 0.65, 0.66];
pub const Q0_M3H: [f64; 2] = [1.63, 2.0];

/// Regulation MPC of the benchmark in deviation from (h⁰, q⁰): ZOH model at h⁰ with Ts = 5 s,
/// Q = diag(1, 1, 0, 0), R = 0.01 I, P the LQR cost-to-go, soft level limits, hard pump limits.
pub fn fourtank_regulation_spec(horizon: usize) -> Result<MpcSpec> {
    let params = FourTankParams::default();
    let plant = FourTank::new(params.clone(), 1.0)?;
    let (a, b) = plant.ring().linearize(&H0_M)?;
    let m = LinearModel::new(a, b, DMatrix::identity(4, 4), DMatrix::zeros(4, 2))?
        .discretize_zoh(5.0)?;
    let q = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1.0, 0.0, 0.0]));
    let r = DMatrix::identity(2, 2) * 0.01;
    let p = dare(&m.a, &m.b, &q, &r)?;
    let dev = |v: &[f64], op: &[f64]| {
        DVector::from_iterator(v.len(), v.iter().zip(op).map(|(a, b)| a - b))
    };
    Ok(MpcSpec {
        a: m.a,
        b: m.b,
        q,
        r,
        p,
        horizon,
        control_horizon: horizon,
        x_min: dev(&params.h_min_m, &H0_M),
        x_max: dev(&params.h_max_m, &H0_M),
        u_min: dev(&params.q_min_m3h, &Q0_M3H),
        u_max: dev(&params.q_max_m3h, &Q0_M3H),
        terminal: Terminal::Free,
        tracking: None,
        soft_linear: 1e4,
        soft_quadratic: 1e2,
        stage: None,
    })
}

/// One agent's share of the regulation problem, the shape of the sensitivity-driven agents'
/// QPs: tanks 1 and 3 driven by pump a (the coupling enters their QPs as known affine terms).
pub fn fourtank_agent_spec(horizon: usize) -> Result<MpcSpec> {
    let full = fourtank_regulation_spec(horizon)?;
    let pick = |m: &DMatrix<f64>, cols: &[usize]| m.select_rows(&[0, 2]).select_columns(cols);
    let pick_v = |v: &DVector<f64>, idx: &[usize]| v.select_rows(idx);
    Ok(MpcSpec {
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
    })
}

/// The offset-free regulator of the benchmark (estimator variances 1e-8 / 1e-6 / 1e-6 m²).
pub fn fourtank_regulator(
    horizon: usize,
    form: Form,
    options: SolverOptions,
) -> Result<OffsetFreeRegulator> {
    OffsetFreeRegulator::new(RegulatorDesign {
        spec: fourtank_regulation_spec(horizon)?,
        c: DMatrix::identity(4, 4),
        tracked: DMatrix::identity(2, 4),
        x_op: DVector::from_row_slice(&H0_M),
        u_op: DVector::from_row_slice(&Q0_M3H),
        // Every level measured: a disturbance on every state (B_d = I, C_d = 0).
        b_d: DMatrix::identity(4, 4),
        c_d: DMatrix::zeros(4, 4),
        tracked_d: DMatrix::zeros(2, 4),
        noise: [1e-8, 1e-6, 1e-6],
        form,
        options,
    })
}
