//! Polytopic and zonotopic sets and the invariant sets of tube MPC: support functions,
//! Minkowski and Pontryagin operations, vertex⇄facet conversion, the RKKM05 ε-outer mRPI set,
//! maximal positively and control invariant sets. Plain Rust; bindings in `python/sets.rs`.

mod affine;
mod dd;
pub mod lp;
mod polytope;

pub use polytope::Polytope;
mod zonotope;

pub use zonotope::Zonotope;
mod invariant;

pub use invariant::{
    max_control_invariant, max_positively_invariant, mrpi_outer, Invariant, Mrpi, SetRef,
};
