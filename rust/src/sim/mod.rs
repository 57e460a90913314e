//! Closed loops run entirely in Rust: plant ↔ estimator ↔ controller, logging each sample.

pub mod benchmark;

use crate::control::OffsetFreeRegulator;
use crate::error::{HdmpcError, Result};
use crate::plant::FourTank;

/// Logged run: levels h(k) (m) at t = k·ts, flows q(k) (m³/h) applied over [k·ts, (k+1)·ts)
/// and the volume (m³) each tank spilled over its rim meanwhile.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FourTankLog {
    pub h: Vec<[f64; 4]>,
    pub q: Vec<[f64; 2]>,
    pub spilled: Vec<[f64; 4]>,
}

/// Runs `controller` on the nonlinear four-tank plant for one sample per set-point row. The
/// controller measures h(k) + noise[k] (m); `noise` is empty (exact measurements) or has one
/// row per set-point.
pub fn simulate_fourtank(
    plant: &FourTank,
    controller: &mut OffsetFreeRegulator,
    setpoints: &[[f64; 2]],
    h0: [f64; 4],
    ts: f64,
    noise: &[[f64; 4]],
) -> Result<FourTankLog> {
    if !(ts.is_finite() && ts > 0.0) {
        return Err(HdmpcError::invalid("ts", "a finite sampling time > 0 s"));
    }
    if !noise.is_empty() && noise.len() != setpoints.len() {
        return Err(HdmpcError::dimension(
            "noise",
            format!("({}, 4) or empty", setpoints.len()),
            format!("({}, 4)", noise.len()),
        ));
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
        spilled: Vec::with_capacity(setpoints.len()),
    };
    let mut h = h0;
    for (k, s) in setpoints.iter().enumerate() {
        let y: [f64; 4] = match noise.get(k) {
            Some(v) => std::array::from_fn(|i| h[i] + v[i]),
            None => h,
        };
        let u = controller.step(&y, s)?;
        let q = plant.saturate(&[u[0], u[1]]);
        log.h.push(h);
        log.q.push(q);
        let (next, spilled) = plant.step_spilling(&h, &q, ts)?;
        log.spilled.push(spilled);
        h = next;
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::benchmark::{fourtank_regulator, H0_M};
    use super::*;
    use crate::plant::FourTankParams;
    use crate::qp::{Form, SolverOptions};

    fn regulator(form: Form) -> OffsetFreeRegulator {
        fourtank_regulator(5, form, SolverOptions::default()).unwrap()
    }

    #[test]
    fn regulator_removes_the_offset_of_the_nonlinear_plant() {
        let plant = FourTank::new(FourTankParams::default(), 1.0).unwrap();
        let mut reg = regulator(Form::Sparse);
        let setpoints = vec![[0.5, 0.75]; 800];
        let log = simulate_fourtank(&plant, &mut reg, &setpoints, H0_M, 5.0, &[]).unwrap();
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
        let a = simulate_fourtank(
            &plant,
            &mut regulator(Form::Sparse),
            &setpoints,
            H0_M,
            5.0,
            &[],
        )
        .unwrap();
        let b = simulate_fourtank(
            &plant,
            &mut regulator(Form::Condensed),
            &setpoints,
            H0_M,
            5.0,
            &[],
        )
        .unwrap();
        let worst =
            a.q.iter()
                .zip(&b.q)
                .flat_map(|(x, y)| [(x[0] - y[0]).abs(), (x[1] - y[1]).abs()])
                .fold(0.0, f64::max);
        assert!(worst < 1e-5, "largest input difference {worst} m³/h");
    }
}
