//! Polytopic and zonotopic sets and the invariant sets of tube MPC: support functions,
//! Minkowski and Pontryagin operations, vertex⇄facet conversion, the RKKM05 ε-outer mRPI set,
//! maximal positively and control invariant sets. Plain Rust; bindings in `python/sets.rs`.

mod affine;
mod dd;
pub mod lp;
mod polytope;

pub use polytope::Polytope;
