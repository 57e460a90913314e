//! Closed loops run entirely in Rust: plant ↔ estimator ↔ controller, logging each sample.

use crate::control::OffsetFreeRegulator;
use crate::error::{HdmpcError, Result};
use crate::plant::FourTank;

/// Logged run: levels h(k) (m) measured at t = k·ts and flows q(k) (m³/h) applied over
/// [k·ts, (k+1)·ts).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FourTankLog {
    pub h: Vec<[f64; 4]>,
    pub q: Vec<[f64; 2]>,
}

/// Runs `controller` on the nonlinear four-tank plant for one sample per set-point row.
pub fn simulate_fourtank(
    plant: &FourTank,
    controller: &mut OffsetFreeRegulator,
    setpoints: &[[f64; 2]],
    h0: [f64; 4],
    ts: f64,
) -> Result<FourTankLog> {
    if !(ts.is_finite() && ts > 0.0) {
        return Err(HdmpcError::invalid("ts", "a finite sampling time > 0 s"));
    }
    if controller.dims() != (4, 2, 2) {
        return Err(HdmpcError::invalid(
            "controller",
            "a controller of the four-tank plant (4 measured levels, 2 flows, 2 set-points)",
        ));
    }
    let mut log = FourTankLog {
        h: Vec::with_capacity(setpoints.len()),
        q: Vec::with_capacity(setpoints.len()),
    };
    let mut h = h0;
    for s in setpoints {
        let u = controller.step(&h, s)?;
        let q = plant.saturate(&[u[0], u[1]]);
        log.h.push(h);
        log.q.push(q);
        h = plant.step(&h, &q, ts)?;
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::RegulatorDesign;
    use crate::linalg::dare;
    use crate::model::LinearModel;
    use crate::plant::FourTankParams;
    use crate::qp::{Form, MpcSpec, SolverOptions, Terminal};
    use nalgebra::{DMatrix, DVector};

    fn regulator(form: Form) -> OffsetFreeRegulator {
        let plant = FourTank::new(FourTankParams::default(), 1.0).unwrap();
        let h0 = [0.65, 0.66, 0.65, 0.66];
        let (a, b) = plant.linearize(&h0).unwrap();
        let m = LinearModel::new(a, b, DMatrix::identity(4, 4), DMatrix::zeros(4, 2))
            .unwrap()
            .discretize_zoh(5.0)
            .unwrap();
        let q = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 1.0, 0.0, 0.0]));
        let r = DMatrix::identity(2, 2) * 0.01;
        let p = dare(&m.a, &m.b, &q, &r).unwrap();
        let x_op = DVector::from_row_slice(&h0);
        let spec = MpcSpec {
            a: m.a,
            b: m.b,
            q,
            r,
            p,
            horizon: 5,
            x_min: DVector::from_element(4, 0.2) - &x_op,
            x_max: DVector::from_vec(vec![1.36, 1.36, 1.3, 1.3]) - &x_op,
            u_min: DVector::from_vec(vec![-1.63, -2.0]),
            u_max: DVector::from_vec(vec![3.26 - 1.63, 2.0]),
            terminal: Terminal::Free,
            tracking: None,
            soft_linear: 1e4,
            soft_quadratic: 1e2,
        };
        OffsetFreeRegulator::new(RegulatorDesign {
            spec,
            c: DMatrix::identity(4, 4),
            tracked: DMatrix::identity(2, 4),
            x_op,
            u_op: DVector::from_vec(vec![1.63, 2.0]),
            noise: [1e-8, 1e-6, 1e-6],
            form,
            options: SolverOptions::default(),
        })
        .unwrap()
    }

    #[test]
    fn regulator_removes_the_offset_of_the_nonlinear_plant() {
        let plant = FourTank::new(FourTankParams::default(), 1.0).unwrap();
        let mut reg = regulator(Form::Sparse);
        let setpoints = vec![[0.5, 0.75]; 800];
        let log =
            simulate_fourtank(&plant, &mut reg, &setpoints, [0.65, 0.66, 0.65, 0.66], 5.0).unwrap();
        let last = log.h.last().unwrap();
        assert!(
            (last[0] - 0.5).abs() < 1e-4 && (last[1] - 0.75).abs() < 1e-4,
            "{last:?}"
        );
        assert_eq!(reg.stats.solves, 800);
        assert_eq!(reg.stats.fallbacks, 0);
    }

    #[test]
    fn sparse_and_condensed_regulators_give_the_same_closed_loop() {
        let plant = FourTank::new(FourTankParams::default(), 1.0).unwrap();
        let setpoints = vec![[0.3, 0.3]; 120];
        let h0 = [0.65, 0.66, 0.65, 0.66];
        let a =
            simulate_fourtank(&plant, &mut regulator(Form::Sparse), &setpoints, h0, 5.0).unwrap();
        let b = simulate_fourtank(&plant, &mut regulator(Form::Condensed), &setpoints, h0, 5.0)
            .unwrap();
        let worst =
            a.q.iter()
                .zip(&b.q)
                .flat_map(|(x, y)| [(x[0] - y[0]).abs(), (x[1] - y[1]).abs()])
                .fold(0.0, f64::max);
        assert!(worst < 1e-5, "largest input difference {worst} m³/h");
    }
}
