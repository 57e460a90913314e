//! The agents' per-iteration numerics, for a group of agents at once (the agents one process
//! hosts), their local solves in parallel (rayon). What agents tell each other leaves a group as
//! a `Bulk` of flat buffers, which the Python Channel counts, exposes to faults and delivers: an
//! engine reads only the messages handed back to it.

pub mod admm;
mod bulk;
pub mod copying;
mod group;
pub mod peers;
pub mod sensitivity;
pub mod serial;

pub use bulk::Bulk;
pub use group::{Group, Member};

/// Drops the first row of a row-major (rows, `width`) buffer and repeats the last: a plan one
/// sample later.
pub(crate) fn shift_rows(values: &mut [f64], width: usize) {
    if values.len() > width {
        values.copy_within(width.., 0);
    }
}
