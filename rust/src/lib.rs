//! Numeric core of hdmpc: linear algebra, models, the four-tank plant, MPC quadratic programs over
//! Clarabel, and steady-state estimators. Plain Rust; the PyO3 bindings live in `python/` only.

pub mod agents;
pub mod control;
pub mod error;
pub mod estimate;
pub mod linalg;
pub mod model;
pub mod plant;
pub mod qp;
pub mod sets;
pub mod sim;

#[cfg(feature = "python")]
mod python;

pub use error::{HdmpcError, Result};
