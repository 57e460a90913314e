use super::convert::{py_matrix, py_vector, values, IntoPyResult, Mat, Vec1};
use crate::plant::{TankRing as CoreTankRing, TankRingParams};
use numpy::{
    PyArray1, PyArray3, PyArray4, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

/// Matrices stacked along a first axis (one per shooting node).
type Stack<'py> = Bound<'py, PyArray3<f64>>;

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

    /// dh/dt in m/s.
    fn derivative<'py>(
        &self,
        py: Python<'py>,
        h: PyReadonlyArray1<'py, f64>,
        q: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Vec1<'py>> {
        let (h, q) = (values(&h), values(&q));
        let m = self.inner.units();
        if h.len() != 2 * m || q.len() != m {
            return Err(super::convert::to_py_err(crate::HdmpcError::dimension(
                "h, q",
                format!("{} levels and {m} flows", 2 * m),
                format!("{} and {}", h.len(), q.len()),
            )));
        }
        crate::error::ensure_finite("h", h.iter()).py()?;
        crate::error::ensure_finite("q", q.iter()).py()?;
        Ok(py_vector(py, &self.inner.derivative(&h, &q)))
    }

    #[getter]
    fn max_substep_s(&self) -> f64 {
        self.inner.max_substep_s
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

    /// One sample of the prediction model from each node (`h`: nodes × 2M levels, m; `q`:
    /// nodes × M flows, m³/h) with its sensitivities: (next levels, ∂h⁺/∂h, ∂h⁺/∂q), each
    /// stacked per node (nodes × 2M, nodes × 2M × 2M, nodes × 2M × M).
    fn shoot<'py>(
        &self,
        py: Python<'py>,
        h: PyReadonlyArray2<'py, f64>,
        q: PyReadonlyArray2<'py, f64>,
        dt: f64,
    ) -> PyResult<(Mat<'py>, Stack<'py>, Stack<'py>)> {
        let (nodes, n, m) = (h.shape()[0], h.shape()[1], q.shape()[1]);
        if q.shape()[0] != nodes {
            return Err(super::convert::to_py_err(crate::HdmpcError::dimension(
                "q",
                format!("{nodes} rows (one per node of h)"),
                q.shape()[0].to_string(),
            )));
        }
        // Logical (row-major) order whatever the arrays' strides.
        let flat =
            |a: &PyReadonlyArray2<'py, f64>| a.as_array().iter().copied().collect::<Vec<f64>>();
        let (hv, qv) = (flat(&h), flat(&q));
        let (next, a, b) = py.detach(|| self.inner.shoot(&hv, &qv, dt)).py()?;
        let next = PyArray1::from_vec(py, next).reshape([nodes, n])?;
        let a = PyArray1::from_vec(py, a).reshape([nodes, n, n])?;
        let b = PyArray1::from_vec(py, b).reshape([nodes, n, m])?;
        Ok((next, a, b))
    }

    /// `shoot` for some units alone (their levels decoupled from the others'): `h` and `q`
    /// (nodes × |units| × 2) hold each unit's levels (L_i, U_i) in m and flows (q_i, q of the
    /// unit feeding U_i) in m³/h; returns the next levels (nodes × |units| × 2) and the
    /// sensitivities to the levels and to the two flows (nodes × |units| × 2 × 2 each).
    #[allow(clippy::type_complexity)]
    fn shoot_units<'py>(
        &self,
        py: Python<'py>,
        units: Vec<usize>,
        h: PyReadonlyArray3<'py, f64>,
        q: PyReadonlyArray3<'py, f64>,
        dt: f64,
    ) -> PyResult<(
        Bound<'py, PyArray3<f64>>,
        Bound<'py, PyArray4<f64>>,
        Bound<'py, PyArray4<f64>>,
    )> {
        let (nodes, count) = (h.shape()[0], units.len());
        let (hv, qv): (Vec<f64>, Vec<f64>) = (
            h.as_array().iter().copied().collect(),
            q.as_array().iter().copied().collect(),
        );
        let (next, a, b) = self.inner.shoot_units(&units, &hv, &qv, dt).py()?;
        Ok((
            PyArray1::from_vec(py, next).reshape([nodes, count, 2])?,
            PyArray1::from_vec(py, a).reshape([nodes, count, 2, 2])?,
            PyArray1::from_vec(py, b).reshape([nodes, count, 2, 2])?,
        ))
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

impl TankRing {
    pub fn core(&self) -> &CoreTankRing {
        &self.inner
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<TankRing>()
}
