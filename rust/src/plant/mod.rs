//! Nonlinear plants and their integrators.

mod fourtank;
mod integrate;
mod tankring;

pub use fourtank::{FourTank, FourTankParams};
pub use integrate::{dopri45, rk4};
pub use tankring::{TankRing, TankRingParams};
