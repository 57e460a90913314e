//! The HD-MPC four-tank plant, eq. (2.1) of the spec (Alvarado et al., J. Process Control 21(5),
//! 2011). Levels in m, pump flows in m³/h (the ODE divides by 3600 to work in m³/s).

use super::integrate::{dopri45, rk4};
use crate::error::{ensure_finite, HdmpcError, Result};
use nalgebra::DMatrix;
use std::cell::Cell;

const SECONDS_PER_HOUR: f64 = 3600.0;
/// Longest single call of `step`: one day, far beyond any sampling time.
const MAX_STEP_S: f64 = 86400.0;

/// Physical parameters and limits; defaults are the benchmark's (notes §2).
#[derive(Debug, Clone, PartialEq)]
pub struct FourTankParams {
    /// Cross-section of every tank, m².
    pub area_m2: f64,
    /// Discharge constants a1..a4, m².
    pub outlet_m2: [f64; 4],
    /// Three-way valve ratios γa, γb (fraction of each pump's flow to the lower tanks 1 and 2).
    pub gamma: [f64; 2],
    /// Gravitational acceleration, m/s².
    pub gravity_m_s2: f64,
    /// Level limits per tank, m.
    pub h_min_m: [f64; 4],
    pub h_max_m: [f64; 4],
    /// Pump limits qa, qb, m³/h.
    pub q_min_m3h: [f64; 2],
    pub q_max_m3h: [f64; 2],
    /// Physical height of each tank, m: water that would rise above it spills over the rim and
    /// is lost (the level stays at the height).
    pub height_m: [f64; 4],
}

impl Default for FourTankParams {
    fn default() -> Self {
        Self {
            area_m2: 0.06,
            outlet_m2: [1.310e-4, 1.507e-4, 9.267e-5, 8.816e-5],
            gamma: [0.3, 0.4],
            gravity_m_s2: 9.81,
            h_min_m: [0.2; 4],
            h_max_m: [1.36, 1.36, 1.30, 1.30],
            q_min_m3h: [0.0, 0.0],
            q_max_m3h: [3.26, 4.0],
            height_m: [1.40; 4],
        }
    }
}

impl FourTankParams {
    /// Refuses non-physical values (non-positive areas, valve ratios outside (0, 1), inverted limits).
    pub fn validate(&self) -> Result<()> {
        let all = [self.area_m2, self.gravity_m_s2]
            .into_iter()
            .chain(self.outlet_m2)
            .chain(self.gamma)
            .chain(self.h_min_m)
            .chain(self.h_max_m)
            .chain(self.q_min_m3h)
            .chain(self.q_max_m3h)
            .chain(self.height_m)
            .collect::<Vec<_>>();
        ensure_finite("params", all.iter())?;
        if self.area_m2 <= 0.0
            || self.gravity_m_s2 <= 0.0
            || self.outlet_m2.iter().any(|&a| a <= 0.0)
        {
            return Err(HdmpcError::invalid(
                "params",
                "positive area_m2, outlet_m2 and gravity_m_s2",
            ));
        }
        if self.height_m.iter().any(|&h| h <= 0.0) {
            return Err(HdmpcError::invalid("params.height_m", "tank heights > 0 m"));
        }
        if self.gamma.iter().any(|&g| !(0.0..=1.0).contains(&g)) {
            return Err(HdmpcError::invalid(
                "params.gamma",
                "valve ratios in [0, 1]",
            ));
        }
        if (0..4).any(|i| self.h_min_m[i] >= self.h_max_m[i])
            || (0..2).any(|i| self.q_min_m3h[i] >= self.q_max_m3h[i])
        {
            return Err(HdmpcError::invalid(
                "params",
                "lower limits below upper limits",
            ));
        }
        Ok(())
    }
}

/// The nonlinear plant with its fixed-step integrator.
#[derive(Debug, Clone)]
pub struct FourTank {
    pub params: FourTankParams,
    /// Longest RK4 substep, s: each `step` of dt seconds takes ⌈dt / max_substep_s⌉ substeps.
    /// 1 s keeps the error of a 5 s sample ≤ 1e-7 m over the operating range (tested).
    pub max_substep_s: f64,
}

impl FourTank {
    pub fn new(params: FourTankParams, max_substep_s: f64) -> Result<Self> {
        params.validate()?;
        if !(max_substep_s.is_finite() && max_substep_s > 0.0) {
            return Err(HdmpcError::invalid(
                "max_substep_s",
                "a finite substep > 0 s",
            ));
        }
        Ok(Self {
            params,
            max_substep_s,
        })
    }

    fn substeps(&self, dt: f64) -> usize {
        (dt / self.max_substep_s).ceil().max(1.0) as usize
    }

    /// dh/dt in m/s for levels h (m) and flows q (m³/h). A level outside [0, height] (only
    /// reachable inside an integrator stage) drains as at the nearer end: the square root never
    /// sees a negative number, and a tank at its rim drains at the rim's head.
    pub fn derivative(&self, h: &[f64; 4], q: &[f64; 2]) -> [f64; 4] {
        let p = &self.params;
        let out: [f64; 4] = std::array::from_fn(|i| {
            p.outlet_m2[i] * (2.0 * p.gravity_m_s2 * h[i].clamp(0.0, p.height_m[i])).sqrt()
        });
        let (qa, qb) = (q[0] / SECONDS_PER_HOUR, q[1] / SECONDS_PER_HOUR);
        let [ga, gb] = p.gamma;
        [
            (-out[0] + out[2] + ga * qa) / p.area_m2,
            (-out[1] + out[3] + gb * qb) / p.area_m2,
            (-out[2] + (1.0 - gb) * qb) / p.area_m2,
            (-out[3] + (1.0 - ga) * qa) / p.area_m2,
        ]
    }

    /// The pumps cannot deliver outside their limits: the applied flow is the command clamped there.
    pub fn saturate(&self, q: &[f64; 2]) -> [f64; 2] {
        std::array::from_fn(|i| q[i].clamp(self.params.q_min_m3h[i], self.params.q_max_m3h[i]))
    }

    fn check_step_args(&self, h: &[f64; 4], q: &[f64; 2], dt: f64) -> Result<()> {
        ensure_finite("h", h.iter())?;
        ensure_finite("q", q.iter())?;
        if !(dt.is_finite() && dt > 0.0 && dt <= MAX_STEP_S) {
            return Err(HdmpcError::invalid(
                "dt",
                format!("a step in (0, {MAX_STEP_S}] s"),
            ));
        }
        if h.iter().any(|&v| v < 0.0) {
            return Err(HdmpcError::invalid("h", "levels ≥ 0 m"));
        }
        if h.iter().zip(&self.params.height_m).any(|(v, top)| v > top) {
            return Err(HdmpcError::invalid(
                "h",
                "levels ≤ the tank heights (params.height_m)",
            ));
        }
        Ok(())
    }

    /// Levels after `dt` seconds with the (saturated) flows q held constant.
    pub fn step(&self, h: &[f64; 4], q: &[f64; 2], dt: f64) -> Result<[f64; 4]> {
        self.step_spilling(h, q, dt).map(|(h, _)| h)
    }

    /// `step`, and the volume (m³) each tank spilled over its rim during it. Levels are kept in
    /// [0, height] after every RK4 substep; what rose above the rim is the spilled volume.
    pub fn step_spilling(
        &self,
        h: &[f64; 4],
        q: &[f64; 2],
        dt: f64,
    ) -> Result<([f64; 4], [f64; 4])> {
        self.check_step_args(h, q, dt)?;
        let q = self.saturate(q);
        let spilled = Cell::new([0.0; 4]);
        let next = rk4(
            |x| self.derivative(x, &q),
            *h,
            dt,
            self.substeps(dt),
            |x| {
                let mut total = spilled.get();
                for (v, over) in self.keep_in_tanks(x).iter().zip(total.iter_mut()) {
                    *over += v;
                }
                spilled.set(total);
            },
        );
        Ok((next, spilled.get()))
    }

    /// Clamps levels to [0, height]; returns the volume (m³) above each rim.
    fn keep_in_tanks(&self, h: &mut [f64; 4]) -> [f64; 4] {
        let p = &self.params;
        std::array::from_fn(|i| {
            let excess = (h[i] - p.height_m[i]).max(0.0);
            h[i] = h[i].clamp(0.0, p.height_m[i]);
            excess * p.area_m2
        })
    }

    /// The same step by adaptive Dormand–Prince with tolerance `tol`: the accuracy reference.
    pub fn step_reference(
        &self,
        h: &[f64; 4],
        q: &[f64; 2],
        dt: f64,
        tol: f64,
    ) -> Result<[f64; 4]> {
        self.check_step_args(h, q, dt)?;
        if !(tol.is_finite() && tol > 0.0) {
            return Err(HdmpcError::invalid("tol", "a tolerance > 0"));
        }
        let q = self.saturate(q);
        dopri45(
            |x| self.derivative(x, &q),
            *h,
            dt,
            tol,
            |x| {
                self.keep_in_tanks(x);
            },
        )
        .map(|(x, _)| x)
        .ok_or_else(|| HdmpcError::Solver("reference integrator step size collapsed".into()))
    }

    /// Steady levels (m) and flows (m³/h) for set-points (h1s, h2s) in m: the flows solve the 2×2
    /// linear system of notes §4, the upper tanks follow from their balance.
    pub fn steady_state(&self, h1s: f64, h2s: f64) -> Result<([f64; 4], [f64; 2])> {
        ensure_finite("setpoint", [h1s, h2s].iter())?;
        if h1s < 0.0 || h2s < 0.0 {
            return Err(HdmpcError::invalid("setpoint", "levels ≥ 0 m"));
        }
        let p = &self.params;
        let g2 = 2.0 * p.gravity_m_s2;
        let [ga, gb] = p.gamma;
        let det = 1.0 - ga - gb;
        if det.abs() < 1e-12 {
            return Err(HdmpcError::invalid(
                "params.gamma",
                "γa + γb ≠ 1 (else no unique steady flow)",
            ));
        }
        let f1 = p.outlet_m2[0] * (g2 * h1s).sqrt();
        let f2 = p.outlet_m2[1] * (g2 * h2s).sqrt();
        let qa = (-gb * f1 + (1.0 - gb) * f2) / det;
        let qb = ((1.0 - ga) * f1 - ga * f2) / det;
        if qa < 0.0 || qb < 0.0 {
            return Err(HdmpcError::invalid(
                "setpoint",
                format!(
                    "levels held by non-negative flows; ({h1s}, {h2s}) m needs qa = {:.3}, qb = {:.3} m³/h",
                    qa * SECONDS_PER_HOUR,
                    qb * SECONDS_PER_HOUR
                ),
            ));
        }
        let h3 = ((1.0 - gb) * qb).powi(2) / (g2 * p.outlet_m2[2].powi(2));
        let h4 = ((1.0 - ga) * qa).powi(2) / (g2 * p.outlet_m2[3].powi(2));
        Ok((
            [h1s, h2s, h3, h4],
            [qa * SECONDS_PER_HOUR, qb * SECONDS_PER_HOUR],
        ))
    }

    /// Continuous-time Jacobians (A in 1/s, B in m/s per m³/h) at levels h0 > 0 m.
    pub fn linearize(&self, h0: &[f64; 4]) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
        ensure_finite("h0", h0.iter())?;
        if h0.iter().any(|&v| v <= 0.0) {
            return Err(HdmpcError::invalid(
                "h0",
                "levels > 0 m (the outflow is not differentiable at 0 m)",
            ));
        }
        let p = &self.params;
        let slope: [f64; 4] = std::array::from_fn(|i| {
            p.outlet_m2[i] / p.area_m2 * (p.gravity_m_s2 / (2.0 * h0[i])).sqrt()
        });
        let mut a = DMatrix::zeros(4, 4);
        for i in 0..4 {
            a[(i, i)] = -slope[i];
        }
        a[(0, 2)] = slope[2];
        a[(1, 3)] = slope[3];
        let s = SECONDS_PER_HOUR * p.area_m2;
        let [ga, gb] = p.gamma;
        let b = DMatrix::from_row_slice(
            4,
            2,
            &[
                ga / s,
                0.0,
                0.0,
                gb / s,
                0.0,
                (1.0 - gb) / s,
                (1.0 - ga) / s,
                0.0,
            ],
        );
        Ok((a, b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::LinearModel;

    fn plant() -> FourTank {
        FourTank::new(FourTankParams::default(), 1.0).unwrap()
    }

    #[test]
    fn steady_state_is_an_equilibrium() {
        let p = plant();
        for (s1, s2) in [(0.65, 0.65), (0.3, 0.3), (0.5, 0.75), (0.9, 0.75)] {
            let (h, q) = p.steady_state(s1, s2).unwrap();
            let d = p.derivative(&h, &q);
            assert!(d.iter().all(|v| v.abs() < 1e-15), "{d:?}");
        }
        // Notes §4 table, computed from the 3-digit outlet areas: (0.5, 0.75) → qa 2.2011, qb 1.3613 m³/h,
        // h3 0.3053, h4 1.2001 m.
        let params = FourTankParams {
            outlet_m2: [1.31e-4, 1.51e-4, 9.27e-5, 8.82e-5],
            ..Default::default()
        };
        let (h, q) = FourTank::new(params, 1.0)
            .unwrap()
            .steady_state(0.5, 0.75)
            .unwrap();
        for (got, want) in [
            (q[0], 2.2011),
            (q[1], 1.3613),
            (h[2], 0.3053),
            (h[3], 1.2001),
        ] {
            assert!((got - want).abs() < 5e-5, "{got} vs {want}");
        }
    }

    #[test]
    fn rk4_step_within_1e7_of_adaptive_reference() {
        let p = plant();
        let mut worst: f64 = 0.0;
        for &h in &[
            [0.2, 0.2, 0.2, 0.2],
            [0.65, 0.66, 0.65, 0.66],
            [1.36, 1.36, 1.3, 1.3],
            [0.2, 1.36, 1.3, 0.2],
        ] {
            for &q in &[[0.0, 0.0], [3.26, 4.0], [1.63, 2.0], [3.26, 0.0]] {
                let fast = p.step(&h, &q, 5.0).unwrap();
                let exact = p.step_reference(&h, &q, 5.0, 1e-13).unwrap();
                for i in 0..4 {
                    worst = worst.max((fast[i] - exact[i]).abs());
                }
            }
        }
        assert!(worst <= 1e-7, "worst error {worst:e} m");
    }

    #[test]
    fn empty_tanks_stay_finite_and_non_negative() {
        let p = plant();
        let mut h = [0.0, 1e-9, 0.0, 1e-4];
        for _ in 0..200 {
            h = p.step(&h, &[0.0, 0.0], 5.0).unwrap();
            assert!(h.iter().all(|v| v.is_finite() && *v >= 0.0), "{h:?}");
        }
        let refilled = p.step(&[0.0; 4], &[1.0, 1.0], 5.0).unwrap();
        assert!(refilled.iter().all(|v| v.is_finite() && *v >= 0.0));
    }

    #[test]
    fn a_full_tank_spills_its_excess_and_keeps_its_level_at_the_rim() {
        let p = plant();
        let top = p.params.height_m[3];
        // Pump a at 3.26 m³/h sends 70 % to tank 4, far above its outflow at the rim.
        let (h, spilled) = p
            .step_spilling(&[0.65, 0.66, 0.65, top], &[3.26, 0.0], 5.0)
            .unwrap();
        assert_eq!(h[3], top);
        let outflow = p.params.outlet_m2[3] * (2.0 * p.params.gravity_m_s2 * top).sqrt();
        let net_m3 = 5.0 * (0.7 * 3.26 / SECONDS_PER_HOUR - outflow);
        assert!(
            (spilled[3] - net_m3).abs() < 1e-9,
            "{} vs {net_m3}",
            spilled[3]
        );
        assert_eq!(&spilled[..3], &[0.0; 3]);
        // Below the rim nothing is lost.
        let (_, none) = p.step_spilling(&[0.65; 4], &[1.63, 2.0], 5.0).unwrap();
        assert_eq!(none, [0.0; 4]);
        assert!(p
            .step(&[0.65, 0.65, 0.65, top + 0.01], &[0.0, 0.0], 5.0)
            .is_err());
    }

    #[test]
    fn zoh_model_matches_published_digits() {
        // Notes §5.2 computed these digits from the 3-digit outlet areas of the public copies.
        let params = FourTankParams {
            outlet_m2: [1.31e-4, 1.51e-4, 9.27e-5, 8.82e-5],
            ..Default::default()
        };
        let p = FourTank::new(params, 1.0).unwrap();
        let h0 = [0.65, 0.66, 0.65, 0.66];
        let (a, b) = p.linearize(&h0).unwrap();
        let m = LinearModel::new(a, b, DMatrix::identity(4, 4), DMatrix::zeros(4, 2)).unwrap();
        let d = m.discretize_zoh(5.0).unwrap();
        let expected_a = [
            (0, 0, 0.97045682),
            (1, 1, 0.96627783),
            (2, 2, 0.97900280),
            (3, 3, 0.98016231),
            (0, 2, 0.02068439),
            (1, 3, 0.01950018),
        ];
        for (i, j, v) in expected_a {
            assert!(
                (d.a[(i, j)] - v).abs() < 1e-7,
                "Ad[{i},{j}] = {}",
                d.a[(i, j)]
            );
        }
        assert!((d.b[(0, 0)] - 0.00684135).abs() < 1e-8);
        assert!((d.b[(3, 0)] - 0.01604244).abs() < 1e-8);
    }

    #[test]
    fn refuses_bad_input() {
        let p = plant();
        assert!(matches!(
            p.step(&[f64::NAN, 0.0, 0.0, 0.0], &[0.0, 0.0], 5.0),
            Err(HdmpcError::NonFinite { arg: "h" })
        ));
        assert!(matches!(
            p.step(&[0.1; 4], &[0.0, 0.0], 0.0),
            Err(HdmpcError::InvalidValue { arg: "dt", .. })
        ));
        assert!(FourTank::new(
            FourTankParams {
                area_m2: -1.0,
                ..Default::default()
            },
            1.0
        )
        .is_err());
    }
}
