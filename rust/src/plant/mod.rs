//! Nonlinear plants and their integrators.

mod fourtank;
mod integrate;

pub use fourtank::{FourTank, FourTankParams};
pub use integrate::{dopri45, rk4};
