//! Nonlinear plants and their integrators.

mod fourtank;
mod integrate;
mod sensitivity;
mod tankring;

pub use fourtank::{FourTank, FourTankParams};
pub use integrate::{dopri45, rk4};
pub use sensitivity::rk4_sensitivities;
pub use tankring::{TankRing, TankRingParams};
