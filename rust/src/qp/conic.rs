//! A general conic program over Clarabel — zero, non-negative, second-order and exponential
//! cones — built once and updated in place: min ½xᵀPx + qᵀx s.t. A x + s = b, s ∈ K.
//! The bargaining DMPC solves its Nash bargaining problem (a sum of logarithms) with it.

use super::csc::{ensure_blockwise, entries};
use super::kept_active::{KeptActiveSet, RowMajor};
use super::solver::{QpStatus, SolverOptions};
use crate::error::{ensure_finite, ensure_vector, HdmpcError, Result};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSolver, ExponentialConeT, IPSolver, NonnegativeConeT, SecondOrderConeT, SupportedConeT,
    ZeroConeT,
};
use std::time::Instant;

/// One block of rows of the cone K, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cone {
    Zero(usize),
    Nonnegative(usize),
    /// One second-order cone of this dimension: s_0 ≥ ‖s_1..‖.
    SecondOrder(usize),
    /// This many exponential cones (3 rows each): y e^{x/y} ≤ z.
    Exponential(usize),
}

impl Cone {
    fn rows(self) -> usize {
        match self {
            Self::Zero(n) | Self::Nonnegative(n) | Self::SecondOrder(n) => n,
            Self::Exponential(n) => 3 * n,
        }
    }

    fn push_clarabel(self, out: &mut Vec<SupportedConeT<f64>>) {
        match self {
            Self::Zero(n) => out.push(ZeroConeT(n)),
            Self::Nonnegative(n) => out.push(NonnegativeConeT(n)),
            Self::SecondOrder(n) => out.push(SecondOrderConeT(n)),
            Self::Exponential(n) => out.extend((0..n).map(|_| ExponentialConeT())),
        }
    }
}

/// Primal x, dual z (one entry per row of A), and how the solve went.
#[derive(Clone, Debug, PartialEq)]
pub struct ConicSolution {
    pub x: Vec<f64>,
    pub z: Vec<f64>,
    pub status: QpStatus,
    pub iterations: u32,
    pub solve_time_s: f64,
}

pub struct ConicProgram {
    solver: Box<DefaultSolver<f64>>,
    pattern: CscMatrix<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    cones: Vec<Cone>,
    kept: Option<KeptPath>,
}

/// What `ConicProgram::keep_active_set` re-solves with.
struct KeptPath {
    p: CscMatrix<f64>,
    a: RowMajor,
    n_eq: usize,
    /// The active inequality rows of the last interior-point solution: those whose dual
    /// exceeds their slack (the pair's larger member tells which side of complementarity a
    /// row is on).
    active: Option<Vec<usize>>,
    factor: Option<KeptActiveSet>,
}

impl KeptPath {
    fn remember(&mut self, z: &[f64], s: &[f64]) {
        self.active = Some((self.n_eq..z.len()).filter(|&i| z[i] > s[i]).collect());
    }

    /// The optimum on the remembered rows, if it is one. Their factor is built when a solve
    /// first needs it (a program solved once never pays for it).
    fn solve(&mut self, q: &[f64], b: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
        let active = self.active.as_ref()?;
        if !matches!(&self.factor, Some(f) if f.holds(self.n_eq, active)) {
            self.factor = KeptActiveSet::new(&self.p, &self.a, self.n_eq, active);
            if self.factor.is_none() {
                self.active = None; // not tried again on the same rows
            }
        }
        let (p, a, n_eq) = (&self.p, &self.a, self.n_eq);
        self.factor.as_mut()?.solve(p, a, q, b, n_eq)
    }
}

fn ensure_csc_shape(arg: &'static str, m: &CscMatrix<f64>, rows: usize, cols: usize) -> Result<()> {
    if (m.m, m.n) == (rows, cols) {
        Ok(())
    } else {
        Err(HdmpcError::dimension(
            arg,
            format!("({rows}, {cols})"),
            format!("({}, {})", m.m, m.n),
        ))
    }
}

impl ConicProgram {
    /// `p` is the whole symmetric matrix (not a triangle). The stored entries of `structure`
    /// mark where A may ever be non-zero; A's later values must stay inside it, so that
    /// Clarabel keeps its factorisation pattern.
    pub fn new(
        p: &CscMatrix<f64>,
        q: &[f64],
        a: &CscMatrix<f64>,
        structure: &CscMatrix<f64>,
        b: &[f64],
        cones: &[Cone],
        options: &SolverOptions,
    ) -> Result<Self> {
        let (m, n) = (a.m, a.n);
        ensure_csc_shape("p", p, n, n)?;
        ensure_blockwise("p", p, false)?;
        ensure_csc_shape("structure", structure, m, n)?;
        ensure_vector("q", q, n)?;
        ensure_vector("b", b, m)?;
        ensure_finite("a", a.nzval.iter())?;
        if cones.iter().map(|c| c.rows()).sum::<usize>() != m {
            return Err(HdmpcError::invalid(
                "cones",
                format!("cone dimensions adding up to the {m} rows of a"),
            ));
        }
        if cones
            .iter()
            .any(|c| matches!(c, Cone::SecondOrder(d) if *d < 2))
        {
            return Err(HdmpcError::invalid(
                "cones",
                "second-order cones of dimension ≥ 2",
            ));
        }
        let mut pattern = structure.clone();
        pattern.nzval = values_in_pattern(&pattern, a)?;
        let mut clarabel_cones = Vec::new();
        for c in cones {
            c.push_clarabel(&mut clarabel_cones);
        }
        let settings = options.settings()?;
        let solver = DefaultSolver::new(&p.to_triu(), q, &pattern, b, &clarabel_cones, settings)
            .map_err(|e| HdmpcError::Solver(e.to_string()))?;
        Ok(Self {
            solver: Box::new(solver),
            pattern,
            q: q.to_vec(),
            b: b.to_vec(),
            cones: cones.to_vec(),
            kept: None,
        })
    }

    /// From now on a solve first tries the rows active at the last interior-point solution
    /// (`kept_active`: exact, taken only where it is optimal; `iterations` 0 marks such a
    /// solve), and runs Clarabel only where they no longer give the optimum. `p`: the program's
    /// P again (the whole symmetric matrix). For quadratic programs only: zero and non-negative
    /// cones.
    pub fn keep_active_set(&mut self, p: &CscMatrix<f64>) -> Result<()> {
        let n = self.q.len();
        ensure_csc_shape("p", p, n, n)?;
        let (n_eq, rest) = match self.cones.split_first() {
            Some((Cone::Zero(rows), rest)) => (*rows, rest),
            _ => (0, &self.cones[..]),
        };
        if !rest.iter().all(|c| matches!(c, Cone::Nonnegative(_))) {
            return Err(HdmpcError::invalid(
                "keep_active_set",
                "a quadratic program: at most one zero cone, first, then non-negative cones",
            ));
        }
        self.kept = Some(KeptPath {
            p: p.clone(),
            a: RowMajor::new(&self.pattern),
            n_eq,
            active: None,
            factor: None,
        });
        Ok(())
    }

    /// New data for the next solve; `None` keeps the current one.
    pub fn update(
        &mut self,
        q: Option<&[f64]>,
        a: Option<&CscMatrix<f64>>,
        b: Option<&[f64]>,
    ) -> Result<()> {
        let upd = |e: clarabel::solver::DataUpdateError| HdmpcError::Solver(e.to_string());
        if let Some(q) = q {
            ensure_vector("q", q, self.q.len())?;
            self.q.copy_from_slice(q);
            self.solver.update_q(&self.q).map_err(upd)?;
        }
        if let Some(a) = a {
            ensure_csc_shape("a", a, self.pattern.m, self.pattern.n)?;
            ensure_finite("a", a.nzval.iter())?;
            let values = values_in_pattern(&self.pattern, a)?;
            self.solver.update_A(&values).map_err(upd)?;
            self.pattern.nzval = values;
            if let Some(kept) = &mut self.kept {
                kept.a = RowMajor::new(&self.pattern);
                kept.factor = None;
                kept.active = None;
            }
        }
        if let Some(b) = b {
            ensure_vector("b", b, self.b.len())?;
            self.b.copy_from_slice(b);
            self.solver.update_b(&self.b).map_err(upd)?;
        }
        Ok(())
    }

    pub fn solve(&mut self) -> ConicSolution {
        let start = Instant::now();
        if let Some(kept) = &mut self.kept {
            if let Some((x, z)) = kept.solve(&self.q, &self.b) {
                return ConicSolution {
                    x,
                    z,
                    status: QpStatus::Solved,
                    iterations: 0,
                    solve_time_s: start.elapsed().as_secs_f64(),
                };
            }
        }
        self.solver.solve();
        let sol = &self.solver.solution;
        let status = QpStatus::from_clarabel(sol.status);
        if let (Some(kept), QpStatus::Solved) = (&mut self.kept, status) {
            kept.remember(&sol.z, &sol.s);
        }
        ConicSolution {
            x: sol.x.clone(),
            z: sol.z.clone(),
            status,
            iterations: sol.iterations,
            solve_time_s: start.elapsed().as_secs_f64(),
        }
    }
}

/// A's entries in the pattern's order (0 where A has none); a non-zero of A outside the
/// pattern is an error. Both are canonical: rows ascending within each column.
fn values_in_pattern(pattern: &CscMatrix<f64>, a: &CscMatrix<f64>) -> Result<Vec<f64>> {
    let mut values = vec![0.0; pattern.nzval.len()];
    for (i, j, v) in entries(a).filter(|(_, _, v)| *v != 0.0) {
        let column = pattern.colptr[j]..pattern.colptr[j + 1];
        let at = pattern.rowval[column.clone()]
            .binary_search(&i)
            .map_err(|_| {
                HdmpcError::invalid("a", "non-zero entries only where `structure` is non-zero")
            })?;
        values[column.start + at] += v;
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::qp::csc::csc_from_dense;
    use nalgebra::DMatrix;

    /// max log(s) s.t. s ≤ 2 − x², i.e. max log(2 − x²): x = 0, s = 2, t = log 2.
    #[test]
    fn solves_a_log_of_a_concave_quadratic() {
        // z = (x, t, s); minimise −t.
        let p = DMatrix::zeros(3, 3);
        let q = [0.0, -1.0, 0.0];
        // SOC: (r + 1, 2x, r − 1) with r = 2 − s; exp: (t, 1, s).
        let a = DMatrix::from_row_slice(
            6,
            3,
            &[
                0.0, 0.0, 1.0, //
                -2.0, 0.0, 0.0, //
                0.0, 0.0, 1.0, //
                0.0, -1.0, 0.0, //
                0.0, 0.0, 0.0, //
                0.0, 0.0, -1.0,
            ],
        );
        let b = [3.0, 0.0, 1.0, 0.0, 1.0, 0.0];
        let cones = [Cone::SecondOrder(3), Cone::Exponential(1)];
        let (p, a) = (csc_from_dense(&p, false), csc_from_dense(&a, false));
        let mut prog =
            ConicProgram::new(&p, &q, &a, &a, &b, &cones, &SolverOptions::default()).unwrap();
        let sol = prog.solve();
        assert_eq!(sol.status, QpStatus::Solved);
        assert!(
            sol.x[0].abs() < 1e-6 && (sol.x[1] - 2f64.ln()).abs() < 1e-6,
            "{:?}",
            sol.x
        );
        // Shift the quadratic's peak to 3: max log(3 − x²) → t = log 3.
        let b3 = [4.0, 0.0, 2.0, 0.0, 1.0, 0.0];
        prog.update(None, None, Some(&b3)).unwrap();
        let sol = prog.solve();
        assert!((sol.x[1] - 3f64.ln()).abs() < 1e-6);
    }

    #[test]
    fn refuses_values_outside_the_structure() {
        let a = csc_from_dense(&DMatrix::from_row_slice(1, 1, &[1.0]), false);
        let err = ConicProgram::new(
            &csc_from_dense(&DMatrix::identity(1, 1), false),
            &[0.0],
            &a,
            &CscMatrix::zeros((1, 1)),
            &[1.0],
            &[Cone::Nonnegative(1)],
            &SolverOptions::default(),
        )
        .err()
        .unwrap();
        assert!(err.to_string().starts_with('a'), "{err}");
    }
}
