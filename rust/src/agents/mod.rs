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

#[cfg(test)]
mod engine_tests;

#[cfg(test)]
mod tests {
    use super::peers::{Book, PlanLayout, Source};
    use super::*;

    #[test]
    fn a_shifted_plan_repeats_its_last_row() {
        let mut plan = vec![1.0, 10.0, 2.0, 20.0, 3.0, 30.0];
        shift_rows(&mut plan, 2);
        assert_eq!(plan, vec![2.0, 20.0, 3.0, 30.0, 3.0, 30.0]);
    }

    #[test]
    fn bulks_that_do_not_describe_their_data_are_refused() {
        assert!(Bulk::from_parts(vec![0], vec![1], vec![0, 2], vec![1.0, 2.0]).is_ok());
        for (offsets, data) in [
            (vec![0, 3], vec![1.0, 2.0]),
            (vec![1, 2], vec![1.0, 2.0]),
            (vec![0], vec![]),
        ] {
            assert!(Bulk::from_parts(vec![0], vec![1], offsets, data).is_err());
        }
        assert!(Bulk::from_parts(vec![0, 1], vec![1, 0], vec![0, 2, 1], vec![0.0; 2]).is_err());
    }

    #[test]
    fn a_book_holds_the_last_free_move_over_the_horizon_and_returns_the_tail() {
        let layout = PlanLayout {
            peer: 3,
            inputs: 1,
            states: 1,
            end: 1,
        };
        let source = Source {
            layout,
            x_s: 2..3,
            u_s: 3..4,
            u_min: vec![-1.0],
            u_max: vec![0.6],
        };
        let mut book = Book::new(vec![source], vec![(0, false), (0, true)], 4).unwrap();
        // Two free moves, four states, the terminal deviation, then one scheme float.
        let payload = [0.5, 0.7, 1.0, 2.0, 3.0, 4.0, -0.1, 9.0];
        let tail = book.read(0, &payload, 2, 1).unwrap().to_vec();
        assert_eq!(tail, vec![9.0]);
        assert_eq!(book.plans[0].inputs, vec![0.5, 0.7, 0.7, 0.7]);
        assert_eq!(book.plans[0].states, vec![1.0, 2.0, 3.0, 4.0]);
        assert_eq!(book.plans[0].end, vec![-0.1]);
        assert!(book.read(0, &payload[..7], 2, 1).is_err());
        assert!(book.source(2, "plan").is_err());
        assert_eq!(book.known_rows(), vec![0.5, 1.0]);
        book.begin(false, &[]).unwrap();
        assert_eq!(book.plans[0].inputs, vec![0.7, 0.7, 0.7, 0.7]);
        assert_eq!(book.plans[0].states, vec![2.0, 3.0, 4.0, 4.0]);
        assert_eq!(book.plans[0].end, vec![-0.1]);
        // Fresh: the peer's target (x_s 5, u_s 0.9) held, its input clipped to 0.6.
        book.begin(true, &[0.0, 0.0, 5.0, 0.9]).unwrap();
        assert_eq!(book.plans[0].inputs, vec![0.6; 4]);
        assert_eq!(book.plans[0].states, vec![5.0; 4]);
        assert_eq!(book.plans[0].end, vec![0.0]);
        assert!(book.begin(true, &[0.0, 0.0, 5.0]).is_err());
    }
}
