//! The HD-MPC four-tank plant, eq. (2.1) of the spec (Alvarado et al., J. Process Control 21(5),
//! 2011). Levels in m, pump flows in m³/h (the ODE divides by 3600 to work in m³/s).

use super::tankring::{TankRing, TankRingParams};
use crate::error::{HdmpcError, Result};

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
    /// The same plant as a ring of two units: tanks 1, 2 are the lower tanks, 3 and 4 the upper.
    pub fn as_ring(&self) -> TankRingParams {
        TankRingParams {
            area_m2: self.area_m2,
            outlet_lower_m2: self.outlet_m2[..2].to_vec(),
            outlet_upper_m2: self.outlet_m2[2..].to_vec(),
            gamma: self.gamma.to_vec(),
            gravity_m_s2: self.gravity_m_s2,
            h_min_m: self.h_min_m.to_vec(),
            h_max_m: self.h_max_m.to_vec(),
            q_min_m3h: self.q_min_m3h.to_vec(),
            q_max_m3h: self.q_max_m3h.to_vec(),
            height_m: self.height_m.to_vec(),
        }
    }
}

/// The nonlinear plant: the tank ring of two units (`TankRing`), with the four-tank's
/// fixed-size interface.
#[derive(Debug, Clone)]
pub struct FourTank {
    pub params: FourTankParams,
    ring: TankRing,
}

impl FourTank {
    /// `max_substep_s`: the longest RK4 substep, s; 1 s keeps the error of a 5 s sample ≤ 1e-7 m
    /// over the operating range (tested).
    pub fn new(params: FourTankParams, max_substep_s: f64) -> Result<Self> {
        let ring = TankRing::new(params.as_ring(), max_substep_s)?;
        Ok(Self { params, ring })
    }

    /// The four-tank interface of a ring of two units.
    pub fn from_ring(ring: TankRing) -> Result<Self> {
        if ring.units() != 2 {
            return Err(HdmpcError::invalid(
                "plant",
                format!(
                    "a ring of 2 units (the four-tank plant), got {}",
                    ring.units()
                ),
            ));
        }
        let p = &ring.params;
        let pair = |v: &[f64]| [v[0], v[1]];
        let quad = |v: &[f64]| [v[0], v[1], v[2], v[3]];
        let params = FourTankParams {
            area_m2: p.area_m2,
            outlet_m2: [
                p.outlet_lower_m2[0],
                p.outlet_lower_m2[1],
                p.outlet_upper_m2[0],
                p.outlet_upper_m2[1],
            ],
            gamma: pair(&p.gamma),
            gravity_m_s2: p.gravity_m_s2,
            h_min_m: quad(&p.h_min_m),
            h_max_m: quad(&p.h_max_m),
            q_min_m3h: pair(&p.q_min_m3h),
            q_max_m3h: pair(&p.q_max_m3h),
            height_m: quad(&p.height_m),
        };
        Ok(Self { params, ring })
    }

    /// The pumps cannot deliver outside their limits: the applied flow is the command clamped there.
    pub fn saturate(&self, q: &[f64; 2]) -> [f64; 2] {
        let q = self.ring.saturate(q);
        [q[0], q[1]]
    }

    /// Levels after `dt` seconds with the (saturated) flows q held, and the volume (m³) each tank
    /// spilled over its rim meanwhile.
    pub fn step_spilling(
        &self,
        h: &[f64; 4],
        q: &[f64; 2],
        dt: f64,
    ) -> Result<([f64; 4], [f64; 4])> {
        let (next, spilled) = self.ring.step_spilling(h, q, dt)?;
        Ok((four(next), four(spilled)))
    }

    /// The ring of two units this plant is (levels as slices, in the four-tank's order).
    pub fn ring(&self) -> &TankRing {
        &self.ring
    }
}

fn four(v: Vec<f64>) -> [f64; 4] {
    [v[0], v[1], v[2], v[3]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::LinearModel;
    use nalgebra::DMatrix;

    const SECONDS_PER_HOUR: f64 = 3600.0;

    fn plant() -> FourTank {
        FourTank::new(FourTankParams::default(), 1.0).unwrap()
    }

    #[test]
    fn steady_state_is_an_equilibrium() {
        let p = plant();
        for (s1, s2) in [(0.65, 0.65), (0.3, 0.3), (0.5, 0.75), (0.9, 0.75)] {
            let (h, q) = p.ring().steady_state(&[s1, s2]).unwrap();
            let d = p.ring().derivative(&h, &q);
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
            .ring()
            .steady_state(&[0.5, 0.75])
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
                let fast = p.step_spilling(&h, &q, 5.0).unwrap().0;
                let exact = p.ring().step_reference(&h, &q, 5.0, 1e-13).unwrap();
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
            h = p.step_spilling(&h, &[0.0, 0.0], 5.0).unwrap().0;
            assert!(h.iter().all(|v| v.is_finite() && *v >= 0.0), "{h:?}");
        }
        let refilled = p.step_spilling(&[0.0; 4], &[1.0, 1.0], 5.0).unwrap().0;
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
            .step_spilling(&[0.65, 0.65, 0.65, top + 0.01], &[0.0, 0.0], 5.0)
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
        let (a, b) = p.ring().linearize(&h0).unwrap();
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
            p.step_spilling(&[f64::NAN, 0.0, 0.0, 0.0], &[0.0, 0.0], 5.0),
            Err(HdmpcError::NonFinite { arg: "h" })
        ));
        assert!(matches!(
            p.step_spilling(&[0.1; 4], &[0.0, 0.0], 0.0),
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
