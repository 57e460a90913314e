//! The tank ring: M units of the four-tank plant's kind closed into a ring. Unit i has a lower
//! tank L_i, an upper tank U_i and pump i; the pump sends γ_i q_i to L_i and (1 − γ_i) q_i to
//! U_{i+1 mod M}; U_i drains into L_i and L_i drains out. With M = 2 this is eq. (2.1) of the
//! spec: U_1 is tank 3, U_2 tank 4. Levels in m (state order L_1..L_M, U_1..U_M), pump flows in
//! m³/h (the ODE divides by 3600 to work in m³/s).

use super::integrate::{dopri45, rk4};
use super::sensitivity::rk4_sensitivities;
use crate::error::{ensure_finite, HdmpcError, Result};
use nalgebra::DMatrix;
use std::cell::RefCell;

const SECONDS_PER_HOUR: f64 = 3600.0;
/// Longest single call of `step`: one day, far beyond any sampling time.
const MAX_STEP_S: f64 = 86400.0;

/// Physical parameters and limits of every unit.
#[derive(Debug, Clone, PartialEq)]
pub struct TankRingParams {
    /// Cross-section of every tank, m².
    pub area_m2: f64,
    /// Discharge constants of the lower and of the upper tanks, m² (one per unit).
    pub outlet_lower_m2: Vec<f64>,
    pub outlet_upper_m2: Vec<f64>,
    /// Valve ratios γ_i: the fraction of pump i's flow sent to L_i.
    pub gamma: Vec<f64>,
    /// Gravitational acceleration, m/s².
    pub gravity_m_s2: f64,
    /// Level limits, m, in state order (2M).
    pub h_min_m: Vec<f64>,
    pub h_max_m: Vec<f64>,
    /// Pump limits, m³/h (M).
    pub q_min_m3h: Vec<f64>,
    pub q_max_m3h: Vec<f64>,
    /// Physical height of each tank, m, in state order: water that would rise above it spills
    /// over the rim and is lost (the level stays at the height).
    pub height_m: Vec<f64>,
}

impl TankRingParams {
    pub fn units(&self) -> usize {
        self.gamma.len()
    }

    /// Refuses inconsistent lengths and non-physical values.
    pub fn validate(&self) -> Result<()> {
        let m = self.units();
        if m == 0 {
            return Err(HdmpcError::invalid("params.gamma", "at least one unit"));
        }
        for (arg, v, n) in [
            ("params.outlet_lower_m2", &self.outlet_lower_m2, m),
            ("params.outlet_upper_m2", &self.outlet_upper_m2, m),
            ("params.h_min_m", &self.h_min_m, 2 * m),
            ("params.h_max_m", &self.h_max_m, 2 * m),
            ("params.q_min_m3h", &self.q_min_m3h, m),
            ("params.q_max_m3h", &self.q_max_m3h, m),
            ("params.height_m", &self.height_m, 2 * m),
        ] {
            if v.len() != n {
                return Err(HdmpcError::dimension(
                    arg,
                    n.to_string(),
                    v.len().to_string(),
                ));
            }
            ensure_finite(arg, v.iter())?;
        }
        ensure_finite("params", [self.area_m2, self.gravity_m_s2].iter())?;
        ensure_finite("params.gamma", self.gamma.iter())?;
        let outlets = self.outlet_lower_m2.iter().chain(&self.outlet_upper_m2);
        if self.area_m2 <= 0.0 || self.gravity_m_s2 <= 0.0 || outlets.clone().any(|&a| a <= 0.0) {
            return Err(HdmpcError::invalid(
                "params",
                "positive area_m2, outlets and gravity_m_s2",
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
        let inverted = |lo: &[f64], hi: &[f64]| lo.iter().zip(hi).any(|(l, h)| l >= h);
        if inverted(&self.h_min_m, &self.h_max_m) || inverted(&self.q_min_m3h, &self.q_max_m3h) {
            return Err(HdmpcError::invalid(
                "params",
                "lower limits below upper limits",
            ));
        }
        Ok(())
    }
}

/// `v` has `n` finite values (the error names `arg`).
fn finite_of_len(arg: &'static str, v: &[f64], n: usize) -> Result<()> {
    if v.len() != n {
        return Err(HdmpcError::dimension(
            arg,
            n.to_string(),
            v.len().to_string(),
        ));
    }
    ensure_finite(arg, v.iter())
}

/// The nonlinear ring with its fixed-step integrator.
#[derive(Debug, Clone)]
pub struct TankRing {
    pub params: TankRingParams,
    /// Longest RK4 substep, s: each `step` of dt seconds takes ⌈dt / max_substep_s⌉ substeps.
    pub max_substep_s: f64,
}

impl TankRing {
    pub fn new(params: TankRingParams, max_substep_s: f64) -> Result<Self> {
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

    pub fn units(&self) -> usize {
        self.params.units()
    }

    /// The unit whose pump feeds U_i (the previous unit around the ring).
    fn feeder(&self, i: usize) -> usize {
        (i + self.units() - 1) % self.units()
    }

    fn substeps(&self, dt: f64) -> usize {
        (dt / self.max_substep_s).ceil().max(1.0) as usize
    }

    /// dh/dt in m/s for levels h (m) and flows q (m³/h), into `out`.
    fn derivative_into(&self, h: &[f64], q: &[f64], out: &mut [f64]) {
        let m = self.units();
        for i in 0..m {
            let [lower, upper] =
                self.unit_derivative(i, [h[i], h[m + i]], [q[i], q[self.feeder(i)]]);
            out[i] = lower;
            out[m + i] = upper;
        }
    }

    /// Unit i's (dL_i/dt, dU_i/dt) in m/s for its levels (L_i, U_i) in m and the flows (q_i, q
    /// of its feeder) in m³/h: no other level enters. A level outside [0, height] (only reachable
    /// inside an integrator stage) drains as at the nearer end: the square root never sees a
    /// negative number, and a tank at its rim drains at the rim's head.
    fn unit_derivative(&self, i: usize, h: [f64; 2], q: [f64; 2]) -> [f64; 2] {
        let p = &self.params;
        let m = self.units();
        let drain = |tank: usize, level: f64, a: f64| {
            a * (2.0 * p.gravity_m_s2 * level.clamp(0.0, p.height_m[tank])).sqrt()
        };
        let lower = drain(i, h[0], p.outlet_lower_m2[i]);
        let upper = drain(m + i, h[1], p.outlet_upper_m2[i]);
        let (own, fed) = (q[0] / SECONDS_PER_HOUR, q[1] / SECONDS_PER_HOUR);
        [
            (-lower + upper + p.gamma[i] * own) / p.area_m2,
            (-upper + (1.0 - p.gamma[self.feeder(i)]) * fed) / p.area_m2,
        ]
    }

    /// dh/dt in m/s (`derivative_into`).
    pub fn derivative(&self, h: &[f64], q: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; h.len()];
        self.derivative_into(h, q, &mut out);
        out
    }

    /// The pumps cannot deliver outside their limits: the applied flow is the command clamped there.
    pub fn saturate(&self, q: &[f64]) -> Vec<f64> {
        let p = &self.params;
        q.iter()
            .enumerate()
            .map(|(i, v)| v.clamp(p.q_min_m3h[i], p.q_max_m3h[i]))
            .collect()
    }

    fn check_step_args(&self, h: &[f64], q: &[f64], dt: f64) -> Result<()> {
        let m = self.units();
        finite_of_len("h", h, 2 * m)?;
        finite_of_len("q", q, m)?;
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

    /// Levels after `dt` seconds with the (saturated) flows q held constant, and the volume (m³)
    /// each tank spilled over its rim meanwhile. Levels are kept in [0, height] after every RK4
    /// substep; what rose above the rim is the spilled volume.
    pub fn step_spilling(&self, h: &[f64], q: &[f64], dt: f64) -> Result<(Vec<f64>, Vec<f64>)> {
        self.check_step_args(h, q, dt)?;
        let q = self.saturate(q);
        let spilled = RefCell::new(vec![0.0; h.len()]);
        let next = rk4(
            |x, dx| self.derivative_into(x, &q, dx),
            h.to_vec(),
            dt,
            self.substeps(dt),
            |x| self.keep_in_tanks(x, &mut spilled.borrow_mut()),
        );
        Ok((next, spilled.into_inner()))
    }

    /// Clamps levels to [0, height] and adds the volume (m³) above each rim to `spilled`.
    fn keep_in_tanks(&self, h: &mut [f64], spilled: &mut [f64]) {
        let p = &self.params;
        for (i, level) in h.iter_mut().enumerate() {
            spilled[i] += (*level - p.height_m[i]).max(0.0) * p.area_m2;
            *level = level.clamp(0.0, p.height_m[i]);
        }
    }

    /// The same step by adaptive Dormand–Prince with tolerance `tol`: the accuracy reference.
    pub fn step_reference(&self, h: &[f64], q: &[f64], dt: f64, tol: f64) -> Result<Vec<f64>> {
        self.check_step_args(h, q, dt)?;
        if !(tol.is_finite() && tol > 0.0) {
            return Err(HdmpcError::invalid("tol", "a tolerance > 0"));
        }
        let q = self.saturate(q);
        let mut sink = vec![0.0; h.len()];
        dopri45(
            |x, dx| self.derivative_into(x, &q, dx),
            h.to_vec(),
            dt,
            tol,
            |x| self.keep_in_tanks(x, &mut sink),
        )
        .map(|(x, _)| x)
        .ok_or_else(|| HdmpcError::Solver("reference integrator step size collapsed".into()))
    }

    /// Steady levels (m) and flows (m³/h) holding the lower tanks at `lower` (m). Each lower
    /// tank's outflow f_i = γ_i q_i + (1 − γ_{i−1}) q_{i−1} is a cyclic bidiagonal system in q;
    /// it is solved by substitution around the ring in the direction whose ratios are the
    /// smaller (|γ_i / (1 − γ_{i−1})| or its inverse), so that errors shrink on the way round.
    pub fn steady_state(&self, lower: &[f64]) -> Result<(Vec<f64>, Vec<f64>)> {
        let m = self.units();
        finite_of_len("setpoint", lower, m)?;
        if lower.iter().any(|&v| v < 0.0) {
            return Err(HdmpcError::invalid("setpoint", "levels ≥ 0 m"));
        }
        let p = &self.params;
        let g2 = 2.0 * p.gravity_m_s2;
        let f: Vec<f64> = (0..m)
            .map(|i| p.outlet_lower_m2[i] * (g2 * lower[i]).sqrt())
            .collect();
        let q = self.solve_cyclic(&f)?;
        if let Some(i) = q.iter().position(|&v| v < 0.0) {
            return Err(HdmpcError::invalid(
                "setpoint",
                format!(
                    "levels held by non-negative flows; these levels need q_{} = {:.3} m³/h",
                    i + 1,
                    q[i] * SECONDS_PER_HOUR
                ),
            ));
        }
        let mut h = lower.to_vec();
        for i in 0..m {
            let inflow = (1.0 - p.gamma[self.feeder(i)]) * q[self.feeder(i)];
            h.push(inflow.powi(2) / (g2 * p.outlet_upper_m2[i].powi(2)));
        }
        Ok((h, q.iter().map(|v| v * SECONDS_PER_HOUR).collect()))
    }

    /// q (m³/s) with γ_i q_i + c_{i−1} q_{i−1} = f_i for all i (c = 1 − γ), indices mod M.
    /// Every q is carried as α + β t in one unknown t (q_{M−1} forward, q_0 backward), and
    /// closing the ring fixes t.
    fn solve_cyclic(&self, f: &[f64]) -> Result<Vec<f64>> {
        let m = self.units();
        let g = &self.params.gamma;
        let c = |i: usize| 1.0 - g[i];
        let forward_gain: f64 = (0..m).map(|i| (c(self.feeder(i)) / g[i]).abs().ln()).sum();
        let mut alpha = vec![0.0; m];
        let mut beta = vec![0.0; m];
        let (mut a, mut b) = (0.0, 1.0);
        let (order, unknown): (Vec<usize>, usize) = if forward_gain <= 0.0 {
            ((0..m).collect(), m - 1)
        } else {
            (std::iter::once(0).chain((1..m).rev()).collect(), 0)
        };
        for i in order {
            let prev = self.feeder(i);
            if forward_gain <= 0.0 {
                // q_i = (f_i − c_{i−1} q_{i−1}) / γ_i
                (a, b) = ((f[i] - c(prev) * a) / g[i], -c(prev) * b / g[i]);
                (alpha[i], beta[i]) = (a, b);
            } else {
                // q_{i−1} = (f_i − γ_i q_i) / c_{i−1}
                (a, b) = ((f[i] - g[i] * a) / c(prev), -g[i] * b / c(prev));
                (alpha[prev], beta[prev]) = (a, b);
            }
        }
        let det = 1.0 - beta[unknown];
        if !(det.abs() > 1e-12 && alpha[unknown].is_finite()) {
            return Err(HdmpcError::invalid(
                "params.gamma",
                "valve ratios with a unique steady flow (∏ γ_i ≠ ± ∏ (1 − γ_i))",
            ));
        }
        let t = alpha[unknown] / det;
        Ok((0..m).map(|i| alpha[i] + beta[i] * t).collect())
    }

    /// The prediction model of a shooting method from each of `nodes` nodes: one sample of
    /// `dt` s by RK4 with `step`'s substeps, but with neither pump limits nor rims (an optimiser
    /// keeps its inputs inside the limits itself, and the clamps have no derivative), and the
    /// integrator's sensitivities. `h` holds the nodes' levels (nodes × 2M, m), `q` their flows
    /// (nodes × M, m³/h); returns the next levels (nodes × 2M) and, per node, ∂h⁺/∂h (2M × 2M)
    /// and ∂h⁺/∂q (2M × M, m per m³/h), row-major, one node after another.
    pub fn shoot(&self, h: &[f64], q: &[f64], dt: f64) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let m = self.units();
        let nodes = h.len() / (2 * m).max(1);
        if h.len() != nodes * 2 * m || q.len() != nodes * m || nodes == 0 {
            return Err(HdmpcError::dimension(
                "h, q",
                format!("nodes × {} levels and nodes × {m} flows", 2 * m),
                format!("{} and {}", h.len(), q.len()),
            ));
        }
        self.check_shoot_args(h, q, dt)?;
        let n = 2 * m;
        let (mut next, mut a_all, mut b_all) = (
            vec![0.0; nodes * n],
            vec![0.0; nodes * n * n],
            vec![0.0; nodes * n * m],
        );
        // The units' levels are decoupled: the whole ring's sensitivities are the units' blocks.
        for node in 0..nodes {
            let (hn, qn) = (&h[node * n..(node + 1) * n], &q[node * m..(node + 1) * m]);
            let (a, b) = (&mut a_all[node * n * n..], &mut b_all[node * n * m..]);
            for i in 0..m {
                let f = self.feeder(i);
                let (x, sx, su) = self.unit_shoot(i, [hn[i], hn[m + i]], [qn[i], qn[f]], dt);
                next[node * n + i] = x[0];
                next[node * n + m + i] = x[1];
                for (r, row) in [i, m + i].into_iter().enumerate() {
                    a[row * n + i] = sx[2 * r];
                    a[row * n + m + i] = sx[2 * r + 1];
                    b[row * m + i] += su[2 * r];
                    b[row * m + f] += su[2 * r + 1];
                }
            }
        }
        Ok((next, a_all, b_all))
    }

    /// ∂f/∂h (1/s) of `derivative_into` at h.
    fn state_jacobian_into(&self, h: &[f64], a: &mut DMatrix<f64>) {
        let m = self.units();
        a.fill(0.0);
        for i in 0..m {
            let [[ll, lu], [_, uu]] = self.unit_jacobian(i, [h[i], h[m + i]]);
            a[(i, i)] = ll;
            a[(i, m + i)] = lu;
            a[(m + i, m + i)] = uu;
        }
    }

    /// ∂(dL_i/dt, dU_i/dt)/∂(L_i, U_i) (1/s): a level clamped there (outside [0, height]) has
    /// no slope, and one inside drains with slope a √(g / (2h)) / S.
    fn unit_jacobian(&self, i: usize, h: [f64; 2]) -> [[f64; 2]; 2] {
        let p = &self.params;
        let m = self.units();
        let slope = |tank: usize, level: f64, outlet: f64| {
            if level <= 0.0 || level > p.height_m[tank] {
                0.0
            } else {
                outlet / p.area_m2 * (p.gravity_m_s2 / (2.0 * level)).sqrt()
            }
        };
        let lower = slope(i, h[0], p.outlet_lower_m2[i]);
        let upper = slope(m + i, h[1], p.outlet_upper_m2[i]);
        [[-lower, upper], [0.0, -upper]]
    }

    /// ∂f/∂q (m/s per m³/h): constant, the pumps enter linearly.
    fn input_jacobian(&self) -> DMatrix<f64> {
        let m = self.units();
        let mut b = DMatrix::zeros(2 * m, m);
        for i in 0..m {
            let unit = self.unit_input_jacobian(i);
            b[(i, i)] += unit[(0, 0)];
            b[(m + i, self.feeder(i))] += unit[(1, 1)];
        }
        b
    }

    /// ∂(dL_i/dt, dU_i/dt)/∂(q_i, q of the feeder) (m/s per m³/h).
    fn unit_input_jacobian(&self, i: usize) -> DMatrix<f64> {
        let p = &self.params;
        let s = SECONDS_PER_HOUR * p.area_m2;
        DMatrix::from_row_slice(
            2,
            2,
            &[
                p.gamma[i] / s,
                0.0,
                0.0,
                (1.0 - p.gamma[self.feeder(i)]) / s,
            ],
        )
    }

    /// One sample of unit i's prediction model (`shoot`'s) from its levels (L_i, U_i) with the
    /// flows (q_i, q of its feeder) held: its next levels and the sensitivities to its levels
    /// and to the two flows (2 × 2 each, row-major).
    fn unit_shoot(
        &self,
        i: usize,
        h: [f64; 2],
        q: [f64; 2],
        dt: f64,
    ) -> ([f64; 2], [f64; 4], [f64; 4]) {
        let (x, sx, su) = rk4_sensitivities(
            |x, dx| dx.copy_from_slice(&self.unit_derivative(i, [x[0], x[1]], q)),
            |x, a| {
                let j = self.unit_jacobian(i, [x[0], x[1]]);
                a.copy_from(&DMatrix::from_row_slice(
                    2,
                    2,
                    &[j[0][0], j[0][1], j[1][0], j[1][1]],
                ));
            },
            &self.unit_input_jacobian(i),
            &h,
            dt,
            self.substeps(dt),
        );
        let rows = |m: &DMatrix<f64>| [m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]];
        ([x[0], x[1]], rows(&sx), rows(&su))
    }

    /// `shoot` for the units `units` alone, which no other unit's levels enter: per node and
    /// unit its levels (L_i, U_i) and flows (q_i, q of its feeder) in `h` and `q` (nodes ×
    /// |units| × 2 each); returns the next levels (nodes × |units| × 2) and the sensitivities to
    /// the levels and to the two flows (nodes × |units| × 2 × 2 each, row-major): the rows of
    /// `shoot`'s for these units, at O(|units|) instead of O(M²) per node.
    pub fn shoot_units(
        &self,
        units: &[usize],
        h: &[f64],
        q: &[f64],
        dt: f64,
    ) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let m = self.units();
        if let Some(&bad) = units.iter().find(|&&i| i >= m) {
            return Err(HdmpcError::invalid(
                "units",
                format!("units below {m} (got {bad})"),
            ));
        }
        let width = 2 * units.len();
        let nodes = h.len().checked_div(width).unwrap_or(0);
        if units.is_empty() || h.len() != nodes * width || q.len() != h.len() || nodes == 0 {
            return Err(HdmpcError::dimension(
                "h, q",
                format!("nodes × {} units × 2 levels and as many flows", units.len()),
                format!("{} and {}", h.len(), q.len()),
            ));
        }
        self.check_shoot_args(h, q, dt)?;
        let (mut next, mut a, mut b) = (Vec::new(), Vec::new(), Vec::new());
        for (k, &i) in (0..nodes).flat_map(|_| units.iter()).enumerate() {
            let (x, sx, su) =
                self.unit_shoot(i, [h[2 * k], h[2 * k + 1]], [q[2 * k], q[2 * k + 1]], dt);
            next.extend(x);
            a.extend(sx);
            b.extend(su);
        }
        Ok((next, a, b))
    }

    fn check_shoot_args(&self, h: &[f64], q: &[f64], dt: f64) -> Result<()> {
        ensure_finite("h", h.iter())?;
        ensure_finite("q", q.iter())?;
        if !(dt.is_finite() && dt > 0.0 && dt <= MAX_STEP_S) {
            return Err(HdmpcError::invalid(
                "dt",
                format!("a step in (0, {MAX_STEP_S}] s"),
            ));
        }
        Ok(())
    }

    /// Continuous-time Jacobians (A in 1/s, B in m/s per m³/h) at levels h0 > 0 m.
    pub fn linearize(&self, h0: &[f64]) -> Result<(DMatrix<f64>, DMatrix<f64>)> {
        let m = self.units();
        finite_of_len("h0", h0, 2 * m)?;
        if h0.iter().any(|&v| v <= 0.0) {
            return Err(HdmpcError::invalid(
                "h0",
                "levels > 0 m (the outflow is not differentiable at 0 m)",
            ));
        }
        let mut a = DMatrix::zeros(2 * m, 2 * m);
        self.state_jacobian_into(h0, &mut a);
        Ok((a, self.input_jacobian()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::FourTankParams;

    /// The four-tank's units repeated: odd units (a1, a3, γa), even units (a2, a4, γb).
    fn ring(units: usize, gamma: [f64; 2]) -> TankRing {
        let four = FourTankParams::default();
        let alternate = |odd: f64, even: f64| -> Vec<f64> {
            (0..units)
                .map(|i| if i % 2 == 0 { odd } else { even })
                .collect()
        };
        let params = TankRingParams {
            outlet_lower_m2: alternate(four.outlet_m2[0], four.outlet_m2[1]),
            outlet_upper_m2: alternate(four.outlet_m2[2], four.outlet_m2[3]),
            gamma: alternate(gamma[0], gamma[1]),
            h_min_m: vec![0.2; 2 * units],
            h_max_m: vec![1.3; 2 * units],
            q_min_m3h: vec![0.0; units],
            q_max_m3h: vec![4.0; units],
            height_m: vec![1.4; 2 * units],
            ..four.as_ring()
        };
        TankRing::new(params, 1.0).unwrap()
    }

    #[test]
    fn steady_state_is_an_equilibrium_in_either_substitution_direction() {
        // γ < 1/2 substitutes backwards round the ring, γ > 1/2 forwards.
        for gamma in [[0.3, 0.4], [0.7, 0.8], [0.45, 0.6]] {
            for units in [1, 2, 5, 64] {
                let plant = ring(units, gamma);
                let lower: Vec<f64> = (0..units).map(|i| 0.5 + 0.01 * (i % 7) as f64).collect();
                let Ok((h, q)) = plant.steady_state(&lower) else {
                    continue; // these levels need a negative flow somewhere
                };
                let d = plant.derivative(&h, &q);
                let worst = d.iter().fold(0.0f64, |w, v| w.max(v.abs()));
                assert!(worst < 1e-15, "{units} units, γ {gamma:?}: {worst:e}");
            }
        }
        let (h, q) = ring(100, [0.3, 0.4]).steady_state(&[0.6; 100]).unwrap();
        assert!(q.iter().all(|v| *v > 0.0) && h.len() == 200);
    }

    #[test]
    fn rk4_within_1e7_of_the_adaptive_reference_on_a_ring() {
        let plant = ring(7, [0.3, 0.4]);
        let h: Vec<f64> = (0..14).map(|i| 0.2 + 0.08 * i as f64).collect();
        let q: Vec<f64> = (0..7).map(|i| 0.5 * i as f64).collect();
        let fast = plant.step_spilling(&h, &q, 5.0).unwrap().0;
        let exact = plant.step_reference(&h, &q, 5.0, 1e-13).unwrap();
        for (a, b) in fast.iter().zip(&exact) {
            assert!((a - b).abs() < 1e-7, "{a} vs {b}");
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let plant = ring(3, [0.3, 0.4]);
        let h0 = [0.6, 0.7, 0.8, 0.5, 0.4, 0.9];
        let q0 = [1.0, 2.0, 1.5];
        let (a, b) = plant.linearize(&h0).unwrap();
        let eps = 1e-7;
        for j in 0..6 {
            let mut hp = h0;
            hp[j] += eps;
            let (fp, f0) = (plant.derivative(&hp, &q0), plant.derivative(&h0, &q0));
            for i in 0..6 {
                assert!(((fp[i] - f0[i]) / eps - a[(i, j)]).abs() < 1e-8);
            }
        }
        for j in 0..3 {
            let mut qp = q0;
            qp[j] += 1e-3;
            let (fp, f0) = (plant.derivative(&h0, &qp), plant.derivative(&h0, &q0));
            for i in 0..6 {
                assert!(((fp[i] - f0[i]) / 1e-3 - b[(i, j)]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn shoot_is_the_step_inside_the_limits_and_its_sensitivities_are_its_derivatives() {
        let plant = ring(3, [0.3, 0.4]);
        let h0 = [0.6, 0.7, 0.8, 0.5, 0.4, 0.9];
        let q0 = [1.0, 2.0, 1.5];
        let (next, a, b) = plant.shoot(&h0, &q0, 5.0).unwrap();
        let (stepped, _) = plant.step_spilling(&h0, &q0, 5.0).unwrap();
        for i in 0..6 {
            assert!((next[i] - stepped[i]).abs() < 1e-15);
        }
        let (eps_h, eps_q) = (1e-6, 1e-4);
        for j in 0..6 {
            let (mut up, mut down) = (h0, h0);
            up[j] += eps_h;
            down[j] -= eps_h;
            let (fu, fd) = (
                plant.shoot(&up, &q0, 5.0).unwrap().0,
                plant.shoot(&down, &q0, 5.0).unwrap().0,
            );
            for i in 0..6 {
                assert!(((fu[i] - fd[i]) / (2.0 * eps_h) - a[i * 6 + j]).abs() < 1e-8);
            }
        }
        for j in 0..3 {
            let (mut up, mut down) = (q0, q0);
            up[j] += eps_q;
            down[j] -= eps_q;
            let (fu, fd) = (
                plant.shoot(&h0, &up, 5.0).unwrap().0,
                plant.shoot(&h0, &down, 5.0).unwrap().0,
            );
            for i in 0..6 {
                assert!(((fu[i] - fd[i]) / (2.0 * eps_q) - b[i * 3 + j]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn shoot_units_are_the_rows_of_the_whole_rings_shoot() {
        let plant = ring(4, [0.3, 0.4]);
        let h = [0.6, 0.7, 0.8, 0.5, 0.4, 0.9, 0.3, 0.65];
        let q = [1.0, 2.0, 1.5, 2.5];
        let (next, a, b) = plant.shoot(&h, &q, 5.0).unwrap();
        let units = [2, 0];
        let local_h: Vec<f64> = units.iter().flat_map(|&i| [h[i], h[4 + i]]).collect();
        let local_q: Vec<f64> = units
            .iter()
            .flat_map(|&i| [q[i], q[plant.feeder(i)]])
            .collect();
        let (ln, la, lb) = plant.shoot_units(&units, &local_h, &local_q, 5.0).unwrap();
        for (s, &i) in units.iter().enumerate() {
            let f = plant.feeder(i);
            for (r, row) in [i, 4 + i].into_iter().enumerate() {
                assert_eq!(ln[2 * s + r], next[row]);
                assert_eq!(la[4 * s + 2 * r], a[row * 8 + i]);
                assert_eq!(la[4 * s + 2 * r + 1], a[row * 8 + 4 + i]);
                assert_eq!(lb[4 * s + 2 * r], b[row * 4 + i]);
                assert_eq!(lb[4 * s + 2 * r + 1], b[row * 4 + f]);
            }
        }
        assert!(plant
            .shoot_units(&[4], &[0.5, 0.5], &[1.0, 1.0], 5.0)
            .is_err());
        assert!(plant
            .shoot_units(&[1], &[0.5, 0.5, 0.5], &[1.0, 1.0], 5.0)
            .is_err());
        assert!(plant
            .shoot_units(&[1], &[0.5, f64::NAN], &[1.0, 1.0], 5.0)
            .is_err());
    }

    #[test]
    fn shoot_refuses_ragged_nodes() {
        let plant = ring(2, [0.3, 0.4]);
        assert!(plant.shoot(&[0.5; 7], &[1.0; 4], 5.0).is_err());
        assert!(plant.shoot(&[0.5; 8], &[1.0; 3], 5.0).is_err());
        assert!(plant.shoot(&[0.5; 8], &[f64::NAN; 4], 5.0).is_err());
    }

    #[test]
    fn refuses_inconsistent_lengths() {
        let plant = ring(3, [0.3, 0.4]);
        assert!(matches!(
            plant.step_spilling(&[0.5; 5], &[1.0; 3], 5.0),
            Err(HdmpcError::Dimension { .. })
        ));
        let mut params = plant.params.clone();
        params.h_min_m.pop();
        assert!(TankRing::new(params, 1.0).is_err());
    }
}
