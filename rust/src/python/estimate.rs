use super::convert::{matrix, py_matrix, py_vector, values, IntoPyResult, Mat, Vec1};
use crate::error::HdmpcError;
use crate::estimate::SteadyStateKalman;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1, PyReadonlyArray2};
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

/// Many agents' filters (the same objects their estimators hold) corrected in one call: agent k
/// measures `y[outputs[k]]`, taken as deviations from `y_op[k]`.
#[pyclass(module = "hdmpc._core")]
pub struct FilterBank {
    filters: Vec<Py<KalmanFilter>>,
    outputs: Vec<Vec<usize>>,
    y_op: Vec<Vec<f64>>,
}

#[pymethods]
impl FilterBank {
    #[new]
    fn new(
        filters: Vec<Py<KalmanFilter>>,
        outputs: Vec<Vec<usize>>,
        y_op: Vec<Vec<f64>>,
    ) -> PyResult<Self> {
        let n = filters.len();
        for (arg, len) in [("outputs", outputs.len()), ("y_op", y_op.len())] {
            if len != n {
                return Err(HdmpcError::dimension(
                    arg,
                    format!("{n} (one per filter)"),
                    len.to_string(),
                ))
                .py();
            }
        }
        for (k, (rows, op)) in outputs.iter().zip(&y_op).enumerate() {
            if rows.len() != op.len() {
                return Err(HdmpcError::dimension(
                    "y_op",
                    format!("({},) for filter {k}, as its outputs", rows.len()),
                    format!("({},)", op.len()),
                ))
                .py();
            }
        }
        Ok(Self {
            filters,
            outputs,
            y_op,
        })
    }

    /// The measurement update of the filters `agents` (in that order) from the plant's outputs
    /// `y`: their estimates x̂(k|k) one after the other, and where each starts (len + 1).
    #[allow(clippy::type_complexity)]
    fn correct<'py>(
        &self,
        py: Python<'py>,
        agents: Vec<usize>,
        y: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<(Vec1<'py>, Bound<'py, PyArray1<i64>>)> {
        let y = y.as_slice()?;
        let mut flat = Vec::new();
        let mut starts = vec![0_i64];
        for &k in &agents {
            let (Some(filter), Some(rows)) = (self.filters.get(k), self.outputs.get(k)) else {
                return Err(HdmpcError::invalid(
                    "agents",
                    format!("indices below {}", self.filters.len()),
                ))
                .py();
            };
            let local = rows
                .iter()
                .zip(&self.y_op[k])
                .map(|(&r, op)| y.get(r).map(|v| v - op))
                .collect::<Option<Vec<f64>>>()
                .ok_or_else(|| {
                    HdmpcError::invalid(
                        "y",
                        format!("the plant's outputs, more than {} of them", y.len()),
                    )
                })
                .py()?;
            flat.extend_from_slice(filter.borrow_mut(py).inner.correct(&local).py()?);
            starts.push(flat.len() as i64);
        }
        Ok((py_vector(py, &flat), starts.into_pyarray(py)))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<KalmanFilter>()?;
    m.add_class::<FilterBank>()
}
