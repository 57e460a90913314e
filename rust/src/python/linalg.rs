use super::convert::{matrix, py_matrix, py_vector, values, vector, IntoPyResult, Mat, Vec1};
use crate::{linalg, model};
use numpy::{PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

/// Matrix exponential e^A (Padé 13, scaling and squaring).
#[pyfunction]
fn expm<'py>(py: Python<'py>, a: PyReadonlyArray2<'py, f64>) -> PyResult<Mat<'py>> {
    let e = linalg::expm(&matrix(&a)).py()?;
    py_matrix(py, &e)
}

/// Zero-order-hold discretisation of (A, B) with sampling time `ts` in s: returns (Ad, Bd).
#[pyfunction]
fn discretize_zoh<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    ts: f64,
) -> PyResult<(Mat<'py>, Mat<'py>)> {
    let (a, b) = (matrix(&a), matrix(&b));
    let ny = a.nrows();
    let c = nalgebra::DMatrix::identity(ny, ny);
    let d = nalgebra::DMatrix::zeros(ny, b.ncols());
    let m = model::LinearModel::new(a, b, c, d)
        .py()?
        .discretize_zoh(ts)
        .py()?;
    Ok((py_matrix(py, &m.a)?, py_matrix(py, &m.b)?))
}

/// Stabilising solution of the discrete algebraic Riccati equation.
#[pyfunction]
fn dare<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    r: PyReadonlyArray2<'py, f64>,
) -> PyResult<Mat<'py>> {
    let x = linalg::dare(&matrix(&a), &matrix(&b), &matrix(&q), &matrix(&r)).py()?;
    py_matrix(py, &x)
}

/// Discrete LQR: returns (K, X) with u = −K x.
#[pyfunction]
fn dlqr<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    r: PyReadonlyArray2<'py, f64>,
) -> PyResult<(Mat<'py>, Mat<'py>)> {
    let (k, x) = linalg::dlqr(&matrix(&a), &matrix(&b), &matrix(&q), &matrix(&r)).py()?;
    Ok((py_matrix(py, &k)?, py_matrix(py, &x)?))
}

#[pyfunction]
fn is_stabilizable(a: PyReadonlyArray2<'_, f64>, b: PyReadonlyArray2<'_, f64>) -> PyResult<bool> {
    let (a, b) = (matrix(&a), matrix(&b));
    linalg::ensure_square("a", &a).py()?;
    linalg::ensure_shape("b", &b, a.nrows(), b.ncols()).py()?;
    crate::error::ensure_finite("a", a.iter()).py()?;
    crate::error::ensure_finite("b", b.iter()).py()?;
    linalg::is_stabilizable(&a, &b).py()
}

#[pyfunction]
fn spectral_radius(a: PyReadonlyArray2<'_, f64>) -> PyResult<f64> {
    let a = matrix(&a);
    linalg::ensure_square("a", &a).py()?;
    crate::error::ensure_finite("a", a.iter()).py()?;
    linalg::spectral_radius(&a).py()
}

/// Steady state (x_s, u_s) of x⁺ = A x + B u + c with H x_s = r; returns (x_s, u_s, residual).
#[pyfunction]
fn steady_state_target<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    h: PyReadonlyArray2<'py, f64>,
    c: PyReadonlyArray1<'py, f64>,
    r: PyReadonlyArray1<'py, f64>,
) -> PyResult<(Vec1<'py>, Vec1<'py>, f64)> {
    let (xs, us, res) = model::steady_state_target(
        &matrix(&a),
        &matrix(&b),
        &matrix(&h),
        &vector(&c),
        &vector(&r),
    )
    .py()?;
    Ok((
        py_vector(py, xs.as_slice()),
        py_vector(py, us.as_slice()),
        res,
    ))
}

/// The steady state closest to a set-point within the limits (`model::AdmissibleTarget`).
#[pyclass(module = "hdmpc._core")]
pub struct AdmissibleTarget {
    inner: model::AdmissibleTarget,
    nx: usize,
}

#[pymethods]
impl AdmissibleTarget {
    #[new]
    #[allow(clippy::too_many_arguments)]
    fn new(
        a: PyReadonlyArray2<'_, f64>,
        b: PyReadonlyArray2<'_, f64>,
        h: PyReadonlyArray2<'_, f64>,
        x_min: PyReadonlyArray1<'_, f64>,
        x_max: PyReadonlyArray1<'_, f64>,
        u_min: PyReadonlyArray1<'_, f64>,
        u_max: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Self> {
        let a = matrix(&a);
        let nx = a.nrows();
        let bounds = [
            vector(&x_min),
            vector(&x_max),
            vector(&u_min),
            vector(&u_max),
        ];
        let inner = model::AdmissibleTarget::new(&a, &matrix(&b), &matrix(&h), &bounds).py()?;
        Ok(Self { inner, nx })
    }

    /// The target calculation: (x_s, u_s) for the set-point deviation r and the additive term
    /// c (least squares; the closest admissible steady state where that leaves the limits), and
    /// whether it left them.
    fn target<'py>(
        &mut self,
        py: Python<'py>,
        r: PyReadonlyArray1<'py, f64>,
        c: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<(Vec1<'py>, Vec1<'py>, bool)> {
        let (z, outside) = self.inner.target(&values(&c), &values(&r)).py()?;
        let (x, u) = z.as_slice().split_at(self.nx);
        Ok((py_vector(py, x), py_vector(py, u), outside))
    }

    /// (x_s, u_s) for the set-point deviation r and the additive term c, or None if no steady
    /// state lies within the limits.
    fn solve<'py>(
        &mut self,
        py: Python<'py>,
        r: PyReadonlyArray1<'py, f64>,
        c: PyReadonlyArray1<'py, f64>,
    ) -> PyResult<Option<(Vec1<'py>, Vec1<'py>)>> {
        let r = vector(&r);
        let z = self
            .inner
            .solve(vector(&c).as_slice(), r.rows(0, r.len()))
            .py()?;
        Ok(z.map(|z| {
            let (x, u) = z.as_slice().split_at(self.nx);
            (py_vector(py, x), py_vector(py, u))
        }))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<AdmissibleTarget>()?;
    m.add_function(wrap_pyfunction!(expm, m)?)?;
    m.add_function(wrap_pyfunction!(discretize_zoh, m)?)?;
    m.add_function(wrap_pyfunction!(dare, m)?)?;
    m.add_function(wrap_pyfunction!(dlqr, m)?)?;
    m.add_function(wrap_pyfunction!(is_stabilizable, m)?)?;
    m.add_function(wrap_pyfunction!(spectral_radius, m)?)?;
    m.add_function(wrap_pyfunction!(steady_state_target, m)?)?;
    Ok(())
}
