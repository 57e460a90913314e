use super::convert::{matrix, py_matrix, py_vector, values, IntoPyResult, Mat, Vec1};
use crate::estimate::SteadyStateKalman;
use numpy::{PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

/// Steady-state Kalman filter x̂(k|k) = x̂(k|k−1) + L (y − C x̂(k|k−1)), x̂(k+1|k) = A x̂(k|k) + B u.
#[pyclass(module = "hdmpc._core")]
pub struct KalmanFilter {
    inner: SteadyStateKalman,
}

#[pymethods]
impl KalmanFilter {
    #[new]
    fn new(
        a: PyReadonlyArray2<'_, f64>,
        b: PyReadonlyArray2<'_, f64>,
        c: PyReadonlyArray2<'_, f64>,
        w: PyReadonlyArray2<'_, f64>,
        v: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Self> {
        let inner =
            SteadyStateKalman::new(matrix(&a), matrix(&b), matrix(&c), &matrix(&w), &matrix(&v))
                .py()?;
        Ok(Self { inner })
    }

    /// Filter for x⁺ = A x + B u + B_d d, d⁺ = d, y = C x + C_d d (for x alone when B_d has no
    /// columns); the last arguments are the three noise variances.
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    fn offset_free(
        a: PyReadonlyArray2<'_, f64>,
        b: PyReadonlyArray2<'_, f64>,
        c: PyReadonlyArray2<'_, f64>,
        b_d: PyReadonlyArray2<'_, f64>,
        c_d: PyReadonlyArray2<'_, f64>,
        state_noise: f64,
        disturbance_noise: f64,
        measurement_noise: f64,
    ) -> PyResult<Self> {
        let noise = [state_noise, disturbance_noise, measurement_noise];
        let inner = SteadyStateKalman::offset_free(
            &matrix(&a),
            &matrix(&b),
            &matrix(&c),
            &matrix(&b_d),
            &matrix(&c_d),
            noise,
        )
        .py()?;
        Ok(Self { inner })
    }

    #[getter]
    fn n_states(&self) -> usize {
        self.inner.n_states()
    }

    #[getter]
    fn gain<'py>(&self, py: Python<'py>) -> PyResult<Mat<'py>> {
        py_matrix(py, self.inner.gain())
    }

    /// Forgets the estimate: the next measurement starts the filter at x̂ = C⁺ y.
    fn restart(&mut self) {
        self.inner.restart();
    }

    /// Sets the prior estimate x̂(0|−1).
    fn reset(&mut self, x0: PyReadonlyArray1<'_, f64>) -> PyResult<()> {
        self.inner.reset(&values(&x0)).py()
    }

    /// Measurement update; returns x̂(k|k).
    fn correct<'py>(
        &mut self,
        py: Python<'py>,
        y: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Vec1<'py>> {
        let est = self.inner.correct(&values(&y)).py()?;
        Ok(py_vector(py, est))
    }

    /// Time update with the input applied over the coming sample.
    fn predict(&mut self, u: PyReadonlyArray1<'_, f64>) -> PyResult<()> {
        self.inner.predict(&values(&u)).py()
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<KalmanFilter>()
}
