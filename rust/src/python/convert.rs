//! numpy ⇄ nalgebra conversions and the mapping of crate errors to Python exceptions.

use crate::error::HdmpcError;
use nalgebra::{DMatrix, DVector};
use numpy::{
    PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

pub type Mat<'py> = Bound<'py, PyArray2<f64>>;
pub type Vec1<'py> = Bound<'py, PyArray1<f64>>;

pub fn to_py_err(e: HdmpcError) -> PyErr {
    match e {
        HdmpcError::Solver(_) => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

pub trait IntoPyResult<T> {
    fn py(self) -> PyResult<T>;
}

impl<T> IntoPyResult<T> for Result<T, HdmpcError> {
    fn py(self) -> PyResult<T> {
        self.map_err(to_py_err)
    }
}

/// Copies a 2-D float64 array into a column-major matrix (numpy is row-major: a copy either way).
pub fn matrix(a: &PyReadonlyArray2<'_, f64>) -> DMatrix<f64> {
    let v = a.as_array();
    let (r, c) = (a.shape()[0], a.shape()[1]);
    DMatrix::from_fn(r, c, |i, j| v[[i, j]])
}

pub fn vector(a: &PyReadonlyArray1<'_, f64>) -> DVector<f64> {
    DVector::from_iterator(a.len(), a.as_array().iter().copied())
}

/// The entries of a 1-D array of any strides (a column of a Fortran-ordered array, say).
pub fn values(a: &PyReadonlyArray1<'_, f64>) -> Vec<f64> {
    a.as_array().iter().copied().collect()
}

pub fn vec_of(a: &Option<PyReadonlyArray1<'_, f64>>) -> Vec<f64> {
    a.as_ref()
        .map_or_else(Vec::new, |a| a.as_array().iter().copied().collect())
}

/// A fixed-size array from a 1-D numpy array, with the argument's name in the error.
pub fn fixed<const N: usize>(
    arg: &'static str,
    a: &PyReadonlyArray1<'_, f64>,
) -> PyResult<[f64; N]> {
    let v = a.as_array();
    if v.len() != N {
        return Err(to_py_err(HdmpcError::dimension(
            arg,
            format!("({N},)"),
            format!("({},)", v.len()),
        )));
    }
    Ok(std::array::from_fn(|i| v[i]))
}

pub fn py_matrix<'py>(py: Python<'py>, m: &DMatrix<f64>) -> PyResult<Mat<'py>> {
    // nalgebra is column-major: the transpose's buffer is the row-major layout numpy expects.
    py_rows(py, m.transpose().as_slice(), m.ncols())
}

pub fn py_vector<'py>(py: Python<'py>, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_slice(py, v)
}

/// A (rows, cols) row-major array from a flat buffer of rows·cols values.
pub fn py_rows<'py>(
    py: Python<'py>,
    flat: &[f64],
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let rows = flat.len().checked_div(cols).unwrap_or(0);
    PyArray1::from_slice(py, flat).reshape([rows, cols])
}
