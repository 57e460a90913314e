//! Bindings of `crate::sets`: thin wrappers; the façade `hdmpc.sets` validates arguments.

use super::convert::{matrix, py_matrix, py_rows, py_vector, values, IntoPyResult, Mat, Vec1};
use crate::sets::{self, SetRef};
use nalgebra::DVector;
use numpy::{PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

/// {x : A x ≤ b} with unit-norm rows.
#[pyclass(module = "hdmpc._core", frozen)]
pub struct Polytope {
    inner: sets::Polytope,
}

impl From<sets::Polytope> for Polytope {
    fn from(inner: sets::Polytope) -> Self {
        Self { inner }
    }
}

fn wrap(p: crate::Result<sets::Polytope>) -> PyResult<Polytope> {
    p.map(Polytope::from).py()
}

#[pymethods]
impl Polytope {
    #[new]
    fn new(a: PyReadonlyArray2<'_, f64>, b: PyReadonlyArray1<'_, f64>) -> PyResult<Self> {
        wrap(sets::Polytope::new(
            matrix(&a),
            DVector::from_vec(values(&b)),
        ))
    }

    #[staticmethod]
    fn from_box(lb: PyReadonlyArray1<'_, f64>, ub: PyReadonlyArray1<'_, f64>) -> PyResult<Self> {
        wrap(sets::Polytope::from_box(&values(&lb), &values(&ub)))
    }

    #[staticmethod]
    fn from_vertices(v: PyReadonlyArray2<'_, f64>, tol: f64) -> PyResult<Self> {
        wrap(sets::Polytope::from_vertices(&matrix(&v), tol))
    }

    #[getter]
    fn a<'py>(&self, py: Python<'py>) -> PyResult<Mat<'py>> {
        py_matrix(py, self.inner.a())
    }

    #[getter]
    fn b<'py>(&self, py: Python<'py>) -> Vec1<'py> {
        py_vector(py, self.inner.b().as_slice())
    }

    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn support(&self, d: PyReadonlyArray1<'_, f64>) -> PyResult<f64> {
        self.inner.support(&values(&d)).py()
    }

    fn contains(&self, x: PyReadonlyArray1<'_, f64>, tol: f64) -> PyResult<bool> {
        self.inner.contains(&values(&x), tol).py()
    }

    fn contains_set(&self, q: &Polytope, tol: f64) -> PyResult<bool> {
        self.inner.contains_set(&q.inner, tol).py()
    }

    fn equals(&self, q: &Polytope, tol: f64) -> PyResult<bool> {
        self.inner.equals(&q.inner, tol).py()
    }

    fn is_empty(&self, tol: f64) -> PyResult<bool> {
        self.inner.is_empty(tol).py()
    }

    fn is_bounded(&self, tol: f64) -> PyResult<bool> {
        self.inner.is_bounded(tol).py()
    }

    fn chebyshev_ball<'py>(&self, py: Python<'py>, tol: f64) -> PyResult<(Vec1<'py>, f64)> {
        let (c, r) = self.inner.chebyshev_ball(tol).py()?;
        Ok((py_vector(py, &c), r))
    }

    fn bounding_box<'py>(&self, py: Python<'py>, tol: f64) -> PyResult<(Vec1<'py>, Vec1<'py>)> {
        let (lb, ub) = self.inner.bounding_box(tol).py()?;
        Ok((py_vector(py, &lb), py_vector(py, &ub)))
    }

    fn linear_map(&self, m: PyReadonlyArray2<'_, f64>, tol: f64) -> PyResult<Self> {
        wrap(self.inner.linear_map(&matrix(&m), tol))
    }

    fn preimage(&self, m: PyReadonlyArray2<'_, f64>) -> PyResult<Self> {
        wrap(self.inner.preimage(&matrix(&m)))
    }

    fn intersect(&self, q: &Polytope) -> PyResult<Self> {
        wrap(self.inner.intersect(&q.inner))
    }

    fn minkowski_sum(&self, q: &Polytope, tol: f64) -> PyResult<Self> {
        wrap(self.inner.minkowski_sum(&q.inner, tol))
    }

    fn pontryagin_difference(&self, q: &Polytope, tol: f64) -> PyResult<Self> {
        wrap(self.inner.pontryagin_difference(&q.inner, tol))
    }

    fn remove_redundancy(&self, tol: f64) -> PyResult<Self> {
        wrap(self.inner.remove_redundancy(tol))
    }

    fn scale(&self, factor: f64) -> PyResult<Self> {
        wrap(self.inner.scale(factor))
    }

    fn translate(&self, t: PyReadonlyArray1<'_, f64>) -> PyResult<Self> {
        wrap(self.inner.translate(&values(&t)))
    }

    /// Vertices as rows, shape (k, n).
    fn vertices<'py>(&self, py: Python<'py>, tol: f64) -> PyResult<Mat<'py>> {
        let v = self.inner.vertices(tol).py()?;
        let flat: Vec<f64> = v.iter().flat_map(|p| p.iter().copied()).collect();
        py_rows(py, &flat, self.inner.dim())
    }

    fn volume(&self, tol: f64) -> PyResult<f64> {
        self.inner.volume(tol).py()
    }
}

/// {c + G ξ : ‖ξ‖∞ ≤ 1}, generators as columns of G.
#[pyclass(module = "hdmpc._core", frozen)]
pub struct Zonotope {
    inner: sets::Zonotope,
}

#[pymethods]
impl Zonotope {
    #[new]
    fn new(
        center: PyReadonlyArray1<'_, f64>,
        generators: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Self> {
        let inner =
            sets::Zonotope::new(DVector::from_vec(values(&center)), matrix(&generators)).py()?;
        Ok(Self { inner })
    }

    #[getter]
    fn center<'py>(&self, py: Python<'py>) -> Vec1<'py> {
        py_vector(py, self.inner.center().as_slice())
    }

    #[getter]
    fn generators<'py>(&self, py: Python<'py>) -> PyResult<Mat<'py>> {
        py_matrix(py, self.inner.generators())
    }

    #[getter]
    fn dim(&self) -> usize {
        self.inner.dim()
    }

    fn support(&self, d: PyReadonlyArray1<'_, f64>) -> PyResult<f64> {
        self.inner.support(&values(&d)).py()
    }

    fn minkowski_sum(&self, z: &Zonotope) -> PyResult<Self> {
        Ok(Self {
            inner: self.inner.minkowski_sum(&z.inner).py()?,
        })
    }

    fn linear_map(&self, m: PyReadonlyArray2<'_, f64>) -> PyResult<Self> {
        Ok(Self {
            inner: self.inner.linear_map(&matrix(&m)).py()?,
        })
    }

    fn to_polytope(&self, tol: f64) -> PyResult<Polytope> {
        wrap(self.inner.to_polytope(tol))
    }
}

#[derive(FromPyObject)]
enum AnySet<'py> {
    Polytope(PyRef<'py, Polytope>),
    Zonotope(PyRef<'py, Zonotope>),
}

impl AnySet<'_> {
    fn as_ref(&self) -> SetRef<'_> {
        match self {
            Self::Polytope(p) => SetRef::Polytope(&p.inner),
            Self::Zonotope(z) => SetRef::Zonotope(&z.inner),
        }
    }
}

/// RKKM05 ε-outer mRPI set: (set, set as a zonotope if W is one, s, alpha, M(s)).
#[pyfunction]
fn mrpi_outer(
    a: PyReadonlyArray2<'_, f64>,
    w: AnySet<'_>,
    eps: f64,
    max_iterations: usize,
    tol: f64,
) -> PyResult<(Polytope, Option<Zonotope>, usize, f64, f64)> {
    let r = sets::mrpi_outer(&matrix(&a), w.as_ref(), eps, max_iterations, tol).py()?;
    Ok((
        r.set.into(),
        r.zonotope.map(|inner| Zonotope { inner }),
        r.s,
        r.alpha,
        r.m_s,
    ))
}

/// Maximal (robust, when `w` is given) positively invariant set in X: (set, iterations).
#[pyfunction]
#[pyo3(signature = (a, x, w, max_iterations, tol))]
fn max_positively_invariant(
    a: PyReadonlyArray2<'_, f64>,
    x: &Polytope,
    w: Option<AnySet<'_>>,
    max_iterations: usize,
    tol: f64,
) -> PyResult<(Polytope, usize)> {
    let w = w.as_ref().map(AnySet::as_ref);
    let r = sets::max_positively_invariant(&matrix(&a), &x.inner, w, max_iterations, tol).py()?;
    Ok((r.set.into(), r.iterations))
}

/// Maximal control invariant set in X with inputs in U: (set, iterations).
#[pyfunction]
fn max_control_invariant(
    a: PyReadonlyArray2<'_, f64>,
    b: PyReadonlyArray2<'_, f64>,
    x: &Polytope,
    u: &Polytope,
    max_iterations: usize,
    tol: f64,
) -> PyResult<(Polytope, usize)> {
    let r = sets::max_control_invariant(
        &matrix(&a),
        &matrix(&b),
        &x.inner,
        &u.inner,
        max_iterations,
        tol,
    )
    .py()?;
    Ok((r.set.into(), r.iterations))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Polytope>()?;
    m.add_class::<Zonotope>()?;
    m.add_function(wrap_pyfunction!(mrpi_outer, m)?)?;
    m.add_function(wrap_pyfunction!(max_positively_invariant, m)?)?;
    m.add_function(wrap_pyfunction!(max_control_invariant, m)?)
}
