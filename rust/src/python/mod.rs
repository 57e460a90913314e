//! The PyO3 bindings: the only place Python types appear. Builds the private `hdmpc._core`.

mod agents;
mod control;
mod convert;
mod estimate;
mod linalg;
mod plant;
mod qp;
mod sets;

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    linalg::register(m)?;
    agents::register(m)?;
    plant::register(m)?;
    qp::register(m)?;
    estimate::register(m)?;
    control::register(m)?;
    sets::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
