use super::convert::{fixed, py_matrix, py_vector, values, IntoPyResult, Mat, Vec1};
use crate::plant::{
    FourTank as CoreFourTank, FourTankParams, TankRing as CoreTankRing, TankRingParams,
};
use numpy::PyReadonlyArray1;
use pyo3::prelude::*;

/// The nonlinear four-tank plant (eq. 2.1); levels in m, flows in m³/h, time in s.
#[pyclass(module = "hdmpc._core", frozen)]
pub struct FourTank {
    inner: CoreFourTank,
}

#[pymethods]
impl FourTank {
    #[new]
    #[pyo3(signature = (area_m2, outlet_m2, gamma, gravity_m_s2, h_min_m, h_max_m, q_min_m3h, q_max_m3h, height_m, max_substep_s))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        area_m2: f64,
        outlet_m2: PyReadonlyArray1<'_, f64>,
        gamma: PyReadonlyArray1<'_, f64>,
        gravity_m_s2: f64,
        h_min_m: PyReadonlyArray1<'_, f64>,
        h_max_m: PyReadonlyArray1<'_, f64>,
        q_min_m3h: PyReadonlyArray1<'_, f64>,
        q_max_m3h: PyReadonlyArray1<'_, f64>,
        height_m: PyReadonlyArray1<'_, f64>,
        max_substep_s: f64,
    ) -> PyResult<Self> {
        let params = FourTankParams {
            area_m2,
            outlet_m2: fixed("outlet_m2", &outlet_m2)?,
            gamma: fixed("gamma", &gamma)?,
            gravity_m_s2,
            h_min_m: fixed("h_min_m", &h_min_m)?,
            h_max_m: fixed("h_max_m", &h_max_m)?,
            q_min_m3h: fixed("q_min_m3h", &q_min_m3h)?,
            q_max_m3h: fixed("q_max_m3h", &q_max_m3h)?,
            height_m: fixed("height_m", &height_m)?,
        };
        Ok(Self {
            inner: CoreFourTank::new(params, max_substep_s).py()?,
        })
    }

    /// Levels (m) after `dt` s with flows `q` (m³/h, clamped to the pump limits) held constant.
    fn step<'py>(
        &self,
        py: Python<'py>,
        h: PyReadonlyArray1<'py, f64>,
        q: PyReadonlyArray1<'py, f64>,
        dt: f64,
    ) -> PyResult<Vec1<'py>> {
        let next = self
            .inner
            .step(&fixed("h", &h)?, &fixed("q", &q)?, dt)
            .py()?;
        Ok(py_vector(py, &next))
    }

    /// `step` and the volume (m³) each tank spilled over its rim meanwhile.
    fn step_spilling<'py>(
        &self,
        py: Python<'py>,
        h: PyReadonlyArray1<'py, f64>,
        q: PyReadonlyArray1<'py, f64>,
        dt: f64,
    ) -> PyResult<(Vec1<'py>, Vec1<'py>)> {
        let (next, spilled) = self
            .inner
            .step_spilling(&fixed("h", &h)?, &fixed("q", &q)?, dt)
            .py()?;
        Ok((py_vector(py, &next), py_vector(py, &spilled)))
    }

    /// The same step by adaptive Dormand–Prince with tolerance `tol` (accuracy reference).
    fn step_reference<'py>(
        &self,
        py: Python<'py>,
        h: PyReadonlyArray1<'py, f64>,
        q: PyReadonlyArray1<'py, f64>,
        dt: f64,
        tol: f64,
    ) -> PyResult<Vec1<'py>> {
        let next = self
            .inner
            .step_reference(&fixed("h", &h)?, &fixed("q", &q)?, dt, tol)
            .py()?;
        Ok(py_vector(py, &next))
    }

    /// dh/dt in m/s.
    fn derivative<'py>(
        &self,
        py: Python<'py>,
        h: PyReadonlyArray1<'py, f64>,
        q: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Vec1<'py>> {
        let (h, q) = (fixed::<4>("h", &h)?, fixed::<2>("q", &q)?);
        crate::error::ensure_finite("h", h.iter()).py()?;
        crate::error::ensure_finite("q", q.iter()).py()?;
        Ok(py_vector(py, &self.inner.derivative(&h, &q)))
    }

    /// Steady levels (m) and flows (m³/h) for set-points h1s, h2s in m.
    fn steady_state<'py>(
        &self,
        py: Python<'py>,
        h1s: f64,
        h2s: f64,
    ) -> PyResult<(Vec1<'py>, Vec1<'py>)> {
        let (h, q) = self.inner.steady_state(h1s, h2s).py()?;
        Ok((py_vector(py, &h), py_vector(py, &q)))
    }

    /// Continuous-time Jacobians (A in 1/s, B in m/s per m³/h) at levels h0 (m).
    fn linearize<'py>(
        &self,
        py: Python<'py>,
        h0: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<(Mat<'py>, Mat<'py>)> {
        let (a, b) = self.inner.linearize(&fixed("h0", &h0)?).py()?;
        Ok((py_matrix(py, &a)?, py_matrix(py, &b)?))
    }

    #[getter]
    fn max_substep_s(&self) -> f64 {
        self.inner.max_substep_s()
    }
}

impl FourTank {
    pub fn core(&self) -> &CoreFourTank {
        &self.inner
    }
}

/// The tank ring of M units (levels in m in the order L_1..L_M, U_1..U_M; flows in m³/h; s).
#[pyclass(module = "hdmpc._core", frozen)]
pub struct TankRing {
    inner: CoreTankRing,
}

#[pymethods]
impl TankRing {
    #[new]
    #[pyo3(signature = (area_m2, outlet_lower_m2, outlet_upper_m2, gamma, gravity_m_s2, h_min_m, h_max_m, q_min_m3h, q_max_m3h, height_m, max_substep_s))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        area_m2: f64,
        outlet_lower_m2: PyReadonlyArray1<'_, f64>,
        outlet_upper_m2: PyReadonlyArray1<'_, f64>,
        gamma: PyReadonlyArray1<'_, f64>,
        gravity_m_s2: f64,
        h_min_m: PyReadonlyArray1<'_, f64>,
        h_max_m: PyReadonlyArray1<'_, f64>,
        q_min_m3h: PyReadonlyArray1<'_, f64>,
        q_max_m3h: PyReadonlyArray1<'_, f64>,
        height_m: PyReadonlyArray1<'_, f64>,
        max_substep_s: f64,
    ) -> PyResult<Self> {
        let params = TankRingParams {
            area_m2,
            outlet_lower_m2: values(&outlet_lower_m2),
            outlet_upper_m2: values(&outlet_upper_m2),
            gamma: values(&gamma),
            gravity_m_s2,
            h_min_m: values(&h_min_m),
            h_max_m: values(&h_max_m),
            q_min_m3h: values(&q_min_m3h),
            q_max_m3h: values(&q_max_m3h),
            height_m: values(&height_m),
        };
        Ok(Self {
            inner: CoreTankRing::new(params, max_substep_s).py()?,
        })
    }

    #[getter]
    fn units(&self) -> usize {
        self.inner.units()
    }

    /// Levels (m) after `dt` s with flows `q` (m³/h, clamped to the pump limits) held, and the
    /// volume (m³) each tank spilled over its rim meanwhile.
    fn step_spilling<'py>(
        &self,
        py: Python<'py>,
        h: PyReadonlyArray1<'py, f64>,
        q: PyReadonlyArray1<'py, f64>,
        dt: f64,
    ) -> PyResult<(Vec1<'py>, Vec1<'py>)> {
        let (h, q) = (values(&h), values(&q));
        let (next, spilled) = py.detach(|| self.inner.step_spilling(&h, &q, dt)).py()?;
        Ok((py_vector(py, &next), py_vector(py, &spilled)))
    }

    /// The same step by adaptive Dormand–Prince with tolerance `tol` (accuracy reference).
    fn step_reference<'py>(
        &self,
        py: Python<'py>,
        h: PyReadonlyArray1<'py, f64>,
        q: PyReadonlyArray1<'py, f64>,
        dt: f64,
        tol: f64,
    ) -> PyResult<Vec1<'py>> {
        let next = self
            .inner
            .step_reference(&values(&h), &values(&q), dt, tol)
            .py()?;
        Ok(py_vector(py, &next))
    }

    /// Steady levels (m) and flows (m³/h) holding the lower tanks at `lower` (m).
    fn steady_state<'py>(
        &self,
        py: Python<'py>,
        lower: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<(Vec1<'py>, Vec1<'py>)> {
        let (h, q) = self.inner.steady_state(&values(&lower)).py()?;
        Ok((py_vector(py, &h), py_vector(py, &q)))
    }

    /// Continuous-time Jacobians (A in 1/s, B in m/s per m³/h) at levels h0 (m).
    fn linearize<'py>(
        &self,
        py: Python<'py>,
        h0: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<(Mat<'py>, Mat<'py>)> {
        let (a, b) = self.inner.linearize(&values(&h0)).py()?;
        Ok((py_matrix(py, &a)?, py_matrix(py, &b)?))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<FourTank>()?;
    m.add_class::<TankRing>()
}
