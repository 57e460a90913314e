use super::convert::{fixed, matrix, py_rows, py_vector, values, vector, IntoPyResult, Mat, Vec1};
use super::plant::TankRing;
use super::qp::MpcQp;
use crate::control::{OffsetFreeRegulator as CoreRegulator, RegulatorDesign};
use crate::plant::FourTank;
use crate::sim::simulate_fourtank;
use numpy::{PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// Offset-free regulation MPC whose whole sample runs in Rust: Kalman filter on the model
/// augmented with the disturbance model (B_d, C_d; `tracked_d` = what d adds to the tracked
/// outputs), steady-state target, QP (the one described by `qp`).
#[pyclass(module = "hdmpc._core")]
pub struct OffsetFreeRegulator {
    inner: CoreRegulator,
}

#[pymethods]
impl OffsetFreeRegulator {
    #[new]
    #[pyo3(signature = (qp, c, tracked, x_op, u_op, b_d, c_d, tracked_d, state_noise, disturbance_noise, measurement_noise))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        qp: PyRef<'_, MpcQp>,
        c: PyReadonlyArray2<'_, f64>,
        tracked: PyReadonlyArray2<'_, f64>,
        x_op: PyReadonlyArray1<'_, f64>,
        u_op: PyReadonlyArray1<'_, f64>,
        b_d: PyReadonlyArray2<'_, f64>,
        c_d: PyReadonlyArray2<'_, f64>,
        tracked_d: PyReadonlyArray2<'_, f64>,
        state_noise: f64,
        disturbance_noise: f64,
        measurement_noise: f64,
    ) -> PyResult<Self> {
        let design = RegulatorDesign {
            spec: qp.spec.clone(),
            c: matrix(&c),
            tracked: matrix(&tracked),
            x_op: vector(&x_op),
            u_op: vector(&u_op),
            b_d: matrix(&b_d),
            c_d: matrix(&c_d),
            tracked_d: matrix(&tracked_d),
            noise: [state_noise, disturbance_noise, measurement_noise],
            form: qp.form,
            options: qp.options.clone(),
        };
        Ok(Self {
            inner: CoreRegulator::new(design).py()?,
        })
    }

    /// One sample: absolute measurement and set-points → absolute input.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        y: PyReadonlyArray1<'py, f64>,
        setpoint: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Vec1<'py>> {
        let u = self.inner.step(&values(&y), &values(&setpoint)).py()?;
        Ok(py_vector(py, &u))
    }

    fn reset(&mut self) -> PyResult<()> {
        self.inner.reset().py()
    }

    /// Counters of the run so far: solves, iterations, solver_time_s, fallbacks,
    /// soft_violations, targets_outside_bounds.
    fn counters(&self) -> (u64, u64, f64, u64, u64, u64) {
        let s = &self.inner.stats;
        (
            s.solves,
            s.iterations,
            s.solver_time_s,
            s.fallbacks,
            s.soft_violations,
            s.targets_outside_bounds,
        )
    }

    #[getter]
    fn n_variables(&self) -> usize {
        self.inner.qp().n_variables()
    }

    #[getter]
    fn n_constraints(&self) -> usize {
        self.inner.qp().n_constraints()
    }

    #[getter]
    fn solver(&self) -> &'static str {
        self.inner.backend_name()
    }
}

/// Runs the regulator on the four-tank plant (a ring of two units), one sample per row of `setpoints` (m), from
/// levels `h0` (m): returns (h, q), the measured levels and the applied flows (m³/h).
#[pyfunction]
#[pyo3(signature = (plant, controller, setpoints, h0, ts, noise=None))]
fn simulate_fourtank_regulator<'py>(
    py: Python<'py>,
    plant: PyRef<'py, TankRing>,
    controller: PyRefMut<'py, OffsetFreeRegulator>,
    setpoints: PyReadonlyArray2<'py, f64>,
    h0: PyReadonlyArray1<'py, f64>,
    ts: f64,
    noise: Option<PyReadonlyArray2<'py, f64>>,
) -> PyResult<(Mat<'py>, Mat<'py>, Mat<'py>)> {
    let rows = fixed_rows::<2>("setpoints", &setpoints)?;
    let noise = match &noise {
        Some(n) => fixed_rows::<4>("noise", n)?,
        None => Vec::new(),
    };
    let mut controller = controller;
    let plant = FourTank::from_ring(plant.core().clone()).py()?;
    let log = simulate_fourtank(
        &plant,
        &mut controller.inner,
        &rows,
        fixed("h0", &h0)?,
        ts,
        &noise,
    )
    .py()?;
    let h: Vec<f64> = log.h.iter().flatten().copied().collect();
    let q: Vec<f64> = log.q.iter().flatten().copied().collect();
    let spilled: Vec<f64> = log.spilled.iter().flatten().copied().collect();
    Ok((
        py_rows(py, &h, 4)?,
        py_rows(py, &q, 2)?,
        py_rows(py, &spilled, 4)?,
    ))
}

/// The rows of an (n, N) array, finite.
fn fixed_rows<const N: usize>(
    arg: &'static str,
    a: &PyReadonlyArray2<'_, f64>,
) -> PyResult<Vec<[f64; N]>> {
    if a.shape()[1] != N {
        return Err(super::convert::to_py_err(crate::HdmpcError::dimension(
            arg,
            format!("(n, {N})"),
            format!("{:?}", a.shape()),
        )));
    }
    let v = a.as_array();
    let rows: Vec<[f64; N]> = (0..a.shape()[0])
        .map(|i| std::array::from_fn(|j| v[[i, j]]))
        .collect();
    crate::error::ensure_finite(arg, rows.iter().flatten()).py()?;
    Ok(rows)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<OffsetFreeRegulator>()?;
    m.add_function(wrap_pyfunction!(simulate_fourtank_regulator, m)?)
}
