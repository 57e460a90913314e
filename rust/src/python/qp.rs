use super::convert::{
    matrix, py_matrix, py_rows, py_vector, values, vec_of, vector, IntoPyResult, Mat, Vec1,
};
use crate::agents::peers::Counters;
use crate::error::HdmpcError;
use crate::qp::active_set::ActiveSetQp as CoreActiveSet;
use crate::qp::nash::NashBargaining as CoreNash;
use crate::qp::shooting::{ShootingQp as CoreShooting, ShootingSpec};
use crate::qp::{
    csc_from_dense, csc_from_triplets, csc_to_dense, Backend, Cone, ConicProgram as CoreConic,
};
use crate::qp::{
    Form, MpcParams, MpcSolution as CoreSolution, MpcSpec, QpSolver, SolverOptions,
    StageConstraints, Terminal, TerminalSet, TrackingSpec,
};
use clarabel::algebra::CscMatrix;
use numpy::{PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;

pub fn parse_form(form: &str) -> PyResult<Form> {
    match form {
        "sparse" => Ok(Form::Sparse),
        "condensed" => Ok(Form::Condensed),
        _ => Err(super::convert::to_py_err(HdmpcError::invalid(
            "form",
            format!("'sparse' or 'condensed', got '{form}'"),
        ))),
    }
}

pub fn parse_backend(solver: &str) -> PyResult<Backend> {
    match solver {
        "clarabel" => Ok(Backend::Clarabel),
        "active-set" => Ok(Backend::ActiveSet),
        "riccati" => Ok(Backend::Riccati),
        "auto" => Ok(Backend::Auto),
        _ => Err(super::convert::to_py_err(HdmpcError::invalid(
            "solver",
            format!("'auto', 'clarabel', 'active-set' or 'riccati', got '{solver}'"),
        ))),
    }
}

fn parse_terminal(terminal: &str) -> PyResult<Terminal> {
    match terminal {
        "free" => Ok(Terminal::Free),
        "equality" => Ok(Terminal::Equality),
        _ => Err(super::convert::to_py_err(HdmpcError::invalid(
            "terminal",
            format!("'free' or 'equality', got '{terminal}'"),
        ))),
    }
}

/// A linear MPC problem stacked once into a Clarabel QP and re-solved with new parameters.
#[pyclass(module = "hdmpc._core")]
pub struct MpcQp {
    /// None once handed to an agent engine (`take_solver`), which then solves it.
    solver: Option<QpSolver>,
    summary: QpSummary,
    /// Every solve through `solve`, counted here: Python reads the sums (`counters`) instead
    /// of four attributes of every solution.
    counters: Counters,
    // Kept so that composite controllers (the Rust regulator) can be built from a validated QP.
    pub spec: MpcSpec,
    pub form: Form,
    pub options: SolverOptions,
}

/// What a stacked QP is, kept for introspection after its solver has been handed over.
struct QpSummary {
    n_variables: usize,
    n_constraints: usize,
    horizon: usize,
    nx: usize,
    nu: usize,
    backend: &'static str,
}

impl MpcQp {
    fn solver_mut(&mut self) -> PyResult<&mut QpSolver> {
        self.solver.as_mut().ok_or_else(|| {
            pyo3::exceptions::PyValueError::new_err(
                "qp: its solver was handed to an agent engine (hdmpc.batched), which solves it",
            )
        })
    }

    /// Hands the solver to an agent engine: the engine solves this QP from now on, and this
    /// object keeps only its description (no second copy of the stacked QP in memory).
    pub fn take_solver(&mut self) -> PyResult<QpSolver> {
        self.solver_mut()?;
        Ok(self.solver.take().expect("checked above"))
    }
}

#[pymethods]
impl MpcQp {
    #[new]
    #[pyo3(signature = (a, b, q, r, p, horizon, x_min, x_max, u_min, u_max, terminal="free", tracking_h=None, tracking_weight=None, terminal_set_a=None, terminal_set_b=None, soft_penalty=1e4, soft_quadratic=1e2, form="sparse", max_iter=100, tolerance=1e-8, equilibrate=true, iterative_refinement=true, solver="clarabel", control_horizon=None, warm_start=true, stage_gx=None, stage_gu=None, stage_g=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        a: PyReadonlyArray2<'_, f64>,
        b: PyReadonlyArray2<'_, f64>,
        q: PyReadonlyArray2<'_, f64>,
        r: PyReadonlyArray2<'_, f64>,
        p: PyReadonlyArray2<'_, f64>,
        horizon: i64,
        x_min: PyReadonlyArray1<'_, f64>,
        x_max: PyReadonlyArray1<'_, f64>,
        u_min: PyReadonlyArray1<'_, f64>,
        u_max: PyReadonlyArray1<'_, f64>,
        terminal: &str,
        tracking_h: Option<PyReadonlyArray2<'_, f64>>,
        tracking_weight: Option<PyReadonlyArray2<'_, f64>>,
        terminal_set_a: Option<PyReadonlyArray2<'_, f64>>,
        terminal_set_b: Option<PyReadonlyArray1<'_, f64>>,
        soft_penalty: f64,
        soft_quadratic: f64,
        form: &str,
        max_iter: u32,
        tolerance: f64,
        equilibrate: bool,
        iterative_refinement: bool,
        solver: &str,
        control_horizon: Option<i64>,
        warm_start: bool,
        stage_gx: Option<PyReadonlyArray2<'_, f64>>,
        stage_gu: Option<PyReadonlyArray2<'_, f64>>,
        stage_g: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<Self> {
        let horizon = usize::try_from(horizon).map_err(|_| {
            super::convert::to_py_err(HdmpcError::invalid("horizon", "an integer ≥ 1"))
        })?;
        let control_horizon = match control_horizon {
            None => horizon,
            Some(nc) => usize::try_from(nc).map_err(|_| {
                super::convert::to_py_err(HdmpcError::invalid("control_horizon", "an integer ≥ 1"))
            })?,
        };
        let terminal_set = match (terminal_set_a, terminal_set_b) {
            (Some(a), Some(b)) => Some(TerminalSet {
                a: matrix(&a),
                b: vector(&b),
            }),
            (None, None) => None,
            _ => {
                return Err(super::convert::to_py_err(HdmpcError::invalid(
                    "terminal_set_b",
                    "terminal_set_a and terminal_set_b given together or not at all",
                )))
            }
        };
        let tracking =
            match (tracking_h, tracking_weight) {
                (Some(h), Some(w)) => Some(TrackingSpec {
                    h: matrix(&h),
                    weight: matrix(&w),
                    terminal_set,
                }),
                (None, None) if terminal_set.is_none() => None,
                (None, None) => return Err(super::convert::to_py_err(HdmpcError::invalid(
                    "terminal_set_a",
                    "a terminal set on (x_N, x_s, u_s) only with tracking_h and tracking_weight",
                ))),
                _ => {
                    return Err(super::convert::to_py_err(HdmpcError::invalid(
                        "tracking_weight",
                        "tracking_h and tracking_weight given together or not at all",
                    )))
                }
            };
        let stage = match (stage_gx, stage_gu, stage_g) {
            (Some(gx), Some(gu), Some(g)) => Some(StageConstraints {
                gx: matrix(&gx),
                gu: matrix(&gu),
                g: vector(&g),
            }),
            (None, None, None) => None,
            _ => {
                return Err(super::convert::to_py_err(HdmpcError::invalid(
                    "stage_g",
                    "stage_gx, stage_gu and stage_g given together or not at all",
                )))
            }
        };
        let spec = MpcSpec {
            a: matrix(&a),
            b: matrix(&b),
            q: matrix(&q),
            r: matrix(&r),
            p: matrix(&p),
            horizon,
            control_horizon,
            x_min: vector(&x_min),
            x_max: vector(&x_max),
            u_min: vector(&u_min),
            u_max: vector(&u_max),
            terminal: parse_terminal(terminal)?,
            tracking,
            soft_linear: soft_penalty,
            soft_quadratic,
            stage,
        };
        let form = parse_form(form)?;
        let options = SolverOptions {
            backend: parse_backend(solver)?,
            max_iter,
            tolerance,
            equilibrate,
            iterative_refinement,
            warm_start,
        };
        let solver = QpSolver::build(&spec, form, &options).py()?;
        let qp = solver.qp();
        let summary = QpSummary {
            n_variables: qp.n_variables(),
            n_constraints: qp.n_constraints(),
            horizon: qp.horizon,
            nx: qp.nx,
            nu: qp.nu,
            backend: solver.backend_name(),
        };
        Ok(Self {
            form: qp.form,
            solver: Some(solver),
            summary,
            counters: Counters::default(),
            spec,
            options,
        })
    }

    /// Solves for the current state and references; omitted arguments are zero.
    #[pyo3(signature = (x0, x_ref=None, u_ref=None, c=None, u_lin=None, y_target=None, c_ss=None))]
    #[allow(clippy::too_many_arguments)]
    fn solve(
        &mut self,
        py: Python<'_>,
        x0: PyReadonlyArray1<'_, f64>,
        x_ref: Option<PyReadonlyArray1<'_, f64>>,
        u_ref: Option<PyReadonlyArray1<'_, f64>>,
        c: Option<PyReadonlyArray1<'_, f64>>,
        u_lin: Option<PyReadonlyArray1<'_, f64>>,
        y_target: Option<PyReadonlyArray1<'_, f64>>,
        c_ss: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<MpcSolution> {
        let params = MpcParams {
            x0: x0.as_array().iter().copied().collect(),
            x_ref: vec_of(&x_ref),
            u_ref: vec_of(&u_ref),
            c: vec_of(&c),
            u_lin: vec_of(&u_lin),
            y_target: vec_of(&y_target),
            c_ss: vec_of(&c_ss),
        };
        // Without the GIL while solving: agents of a distributed scheme may solve in parallel
        // threads (the data are copied out of the arrays above).
        let (nx, nu) = (self.summary.nx, self.summary.nu);
        let solver = self.solver_mut()?;
        let inner = py.detach(|| solver.solve(&params)).py()?;
        self.counters.record(&inner);
        Ok(MpcSolution { inner, nx, nu })
    }

    /// (solves, solver iterations, solver time in s, fallbacks, plans on the state-bound
    /// slack) over every `solve` so far.
    fn counters(&self) -> (u64, u64, f64, u64, u64) {
        let c = &self.counters;
        (
            c.solves,
            c.iterations,
            c.solve_time_s,
            c.fallbacks,
            c.soft_violations,
        )
    }

    /// The QP a solve from x0 (the other parameters zero) hands its engine, dense:
    /// (H, q, A, b, n_eq) for min ½zᵀHz + qᵀz s.t. the first n_eq rows of A z = b hold with
    /// equality and the rest with ≤ (to give the very same problem to another solver).
    #[allow(clippy::type_complexity)]
    fn dense_qp<'py>(
        &mut self,
        py: Python<'py>,
        x0: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<(Mat<'py>, Vec1<'py>, Mat<'py>, Vec1<'py>, usize)> {
        let params = MpcParams {
            x0: values(&x0),
            ..Default::default()
        };
        let solver = self.solver_mut()?;
        let (q, b) = solver.data(&params).py()?;
        let (q, b) = (py_vector(py, q), py_vector(py, b));
        let qp = solver.qp();
        let upper = csc_to_dense(&qp.hessian_upper);
        let hessian =
            &upper + upper.transpose() - nalgebra::DMatrix::from_diagonal(&upper.diagonal());
        Ok((
            py_matrix(py, &hessian)?,
            q,
            py_matrix(py, &csc_to_dense(&qp.a))?,
            b,
            qp.n_eq,
        ))
    }

    /// Forget the previous plan used by the fallback (after a hand-over, the engine's).
    fn reset(&mut self) {
        if let Some(solver) = self.solver.as_mut() {
            solver.reset();
        }
    }

    #[getter]
    fn n_variables(&self) -> usize {
        self.summary.n_variables
    }

    #[getter]
    fn n_constraints(&self) -> usize {
        self.summary.n_constraints
    }

    #[getter]
    fn horizon(&self) -> usize {
        self.summary.horizon
    }

    /// The algorithm in use: "clarabel", "active-set" or "riccati" (what "auto" chose).
    #[getter]
    fn solver(&self) -> &'static str {
        self.summary.backend
    }

    #[getter(form)]
    fn form_name(&self) -> &'static str {
        match self.form {
            Form::Sparse => "sparse",
            Form::Condensed => "condensed",
        }
    }
}

/// One solve's result: inputs (N, nu), states x_1..x_N (N, nx), status, timing in s.
#[pyclass(module = "hdmpc._core", frozen)]
pub struct MpcSolution {
    inner: CoreSolution,
    nx: usize,
    nu: usize,
}

#[pymethods]
impl MpcSolution {
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status.as_str()
    }

    #[getter]
    fn usable(&self) -> bool {
        self.inner.status.is_usable()
    }

    #[getter]
    fn iterations(&self) -> u32 {
        self.inner.iterations
    }

    #[getter]
    fn solve_time_s(&self) -> f64 {
        self.inner.solve_time_s
    }

    #[getter]
    fn objective(&self) -> f64 {
        self.inner.objective
    }

    #[getter]
    fn slack(&self) -> f64 {
        self.inner.slack
    }

    /// No usable plan came out of the solver; the previous plan shifted is returned instead.
    #[getter]
    fn fallback(&self) -> bool {
        self.inner.fallback
    }

    /// The active-set solver's warm start failed and it solved again from cold.
    #[getter]
    fn cold_restart(&self) -> bool {
        self.inner.cold_restart
    }

    /// The plan relies on the state-bound slack (beyond 1e-6 in the state's units).
    #[getter]
    fn soft_violation(&self) -> bool {
        self.inner.violates_soft_bounds()
    }

    #[getter]
    fn inputs<'py>(&self, py: Python<'py>) -> PyResult<Mat<'py>> {
        py_rows(py, &self.inner.inputs, self.nu)
    }

    #[getter]
    fn states<'py>(&self, py: Python<'py>) -> PyResult<Mat<'py>> {
        py_rows(py, &self.inner.states, self.nx)
    }

    /// ∂(optimal cost)/∂x_k through the active state bounds, (N, nx).
    #[getter]
    fn state_multipliers<'py>(&self, py: Python<'py>) -> PyResult<Mat<'py>> {
        py_rows(py, &self.inner.state_multipliers, self.nx)
    }

    /// u_0, the input to apply now.
    #[getter]
    fn first_input<'py>(&self, py: Python<'py>) -> Vec1<'py> {
        py_vector(py, &self.inner.inputs[..self.nu])
    }

    #[getter]
    fn x_s<'py>(&self, py: Python<'py>) -> Vec1<'py> {
        py_vector(py, &self.inner.x_s)
    }

    #[getter]
    fn u_s<'py>(&self, py: Python<'py>) -> Vec1<'py> {
        py_vector(py, &self.inner.u_s)
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<MpcQp>()?;
    m.add_class::<MpcSolution>()?;
    m.add_class::<ActiveSetQp>()?;
    m.add_class::<ShootingQp>()?;
    m.add_class::<NashBargaining>()?;
    m.add_class::<ConicProgram>()
}

/// The dense dual active-set solver on its own: min ½xᵀHx + gᵀx s.t. A_eq x = b_eq,
/// A_in x ≤ b_in, H fixed and factorised once (H positive definite).
#[pyclass(module = "hdmpc._core")]
pub struct ActiveSetQp {
    inner: CoreActiveSet,
}

#[pymethods]
impl ActiveSetQp {
    #[new]
    #[pyo3(signature = (h, a_eq, a_in, max_iter=1000))]
    fn new(
        h: PyReadonlyArray2<'_, f64>,
        a_eq: PyReadonlyArray2<'_, f64>,
        a_in: PyReadonlyArray2<'_, f64>,
        max_iter: u32,
    ) -> PyResult<Self> {
        let inner = CoreActiveSet::new(matrix(&h), matrix(&a_eq), matrix(&a_in), max_iter).py()?;
        Ok(Self { inner })
    }

    /// Returns (x, status, active rows of A_in, multipliers of A_in's rows, iterations,
    /// cold_restart); status is "solved", "infeasible" or "max_iterations". `warm` is a working
    /// set of A_in's rows to start from (any set: unusable rows are left out).
    #[pyo3(signature = (g, b_eq, b_in, warm=None))]
    #[allow(clippy::type_complexity)]
    fn solve<'py>(
        &mut self,
        py: Python<'py>,
        g: PyReadonlyArray1<'_, f64>,
        b_eq: PyReadonlyArray1<'_, f64>,
        b_in: PyReadonlyArray1<'_, f64>,
        warm: Option<Vec<usize>>,
    ) -> PyResult<(Vec1<'py>, &'static str, Vec<usize>, Vec1<'py>, u32, bool)> {
        let sol = self
            .inner
            .solve(
                &values(&g),
                &values(&b_eq),
                &values(&b_in),
                &warm.unwrap_or_default(),
            )
            .py()?;
        let status = match (sol.converged, sol.infeasible) {
            (true, _) => "solved",
            (false, true) => "infeasible",
            (false, false) => "max_iterations",
        };
        Ok((
            py_vector(py, &sol.x),
            status,
            sol.active,
            py_vector(py, &sol.multipliers),
            sol.iterations,
            sol.cold_restart,
        ))
    }
}

fn parse_cones(cones: Vec<(String, usize)>) -> PyResult<Vec<Cone>> {
    cones
        .into_iter()
        .map(|(kind, n)| match kind.as_str() {
            "zero" => Ok(Cone::Zero(n)),
            "nonneg" => Ok(Cone::Nonnegative(n)),
            "soc" => Ok(Cone::SecondOrder(n)),
            "exp" => Ok(Cone::Exponential(n)),
            _ => Err(super::convert::to_py_err(HdmpcError::invalid(
                "cones",
                format!("kinds 'zero', 'nonneg', 'soc' or 'exp', got '{kind}'"),
            ))),
        })
        .collect()
}

/// A matrix argument: a dense 2-D array, or COO triplets (rows, cols, values, (m, n)).
#[derive(FromPyObject)]
pub enum MatrixArg<'py> {
    Dense(PyReadonlyArray2<'py, f64>),
    Triplets(
        PyReadonlyArray1<'py, i64>,
        PyReadonlyArray1<'py, i64>,
        PyReadonlyArray1<'py, f64>,
        (usize, usize),
    ),
}

impl MatrixArg<'_> {
    /// The CSC matrix: a dense one without its zeros, triplets with their explicit zeros (they
    /// mark a pattern), repeats summed.
    fn csc(&self, arg: &'static str) -> PyResult<CscMatrix<f64>> {
        match self {
            Self::Dense(m) => Ok(csc_from_dense(&matrix(m), false)),
            Self::Triplets(rows, cols, vals, shape) => csc_from_triplets(
                arg,
                *shape,
                &rows.as_array().iter().copied().collect::<Vec<_>>(),
                &cols.as_array().iter().copied().collect::<Vec<_>>(),
                &values(vals),
            )
            .py(),
        }
    }
}

/// min ½xᵀPx + qᵀx s.t. A x + s = b, s ∈ K (K: blocks of ("zero"|"nonneg", rows), ("soc",
/// dimension), ("exp", count)); built once, updated in place. P (the whole symmetric matrix)
/// and A are dense arrays or COO triplets. `structure` marks where A may be non-zero (default:
/// A's own non-zeros, or its stored triplets).
#[pyclass(module = "hdmpc._core")]
pub struct ConicProgram {
    inner: CoreConic,
}

#[pymethods]
impl ConicProgram {
    #[new]
    #[pyo3(signature = (p, q, a, b, cones, structure=None, max_iter=100, tolerance=1e-8, keep_active_set=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        p: MatrixArg<'_>,
        q: PyReadonlyArray1<'_, f64>,
        a: MatrixArg<'_>,
        b: PyReadonlyArray1<'_, f64>,
        cones: Vec<(String, usize)>,
        structure: Option<MatrixArg<'_>>,
        max_iter: u32,
        tolerance: f64,
        keep_active_set: bool,
    ) -> PyResult<Self> {
        let (p, a) = (p.csc("p")?, a.csc("a")?);
        let structure = structure.map_or_else(|| Ok(a.clone()), |s| s.csc("structure"))?;
        let options = SolverOptions {
            max_iter,
            tolerance,
            ..Default::default()
        };
        let mut inner = CoreConic::new(
            &p,
            &values(&q),
            &a,
            &structure,
            &values(&b),
            &parse_cones(cones)?,
            &options,
        )
        .py()?;
        if keep_active_set {
            inner.keep_active_set(&p).py()?;
        }
        Ok(Self { inner })
    }

    /// New q, A (inside the structure) or b for the next solve.
    #[pyo3(signature = (q=None, a=None, b=None))]
    fn update(
        &mut self,
        q: Option<PyReadonlyArray1<'_, f64>>,
        a: Option<MatrixArg<'_>>,
        b: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<()> {
        let (q, b) = (q.map(|v| values(&v)), b.map(|v| values(&v)));
        let a = a.map(|m| m.csc("a")).transpose()?;
        self.inner
            .update(q.as_deref(), a.as_ref(), b.as_deref())
            .py()
    }

    /// Returns (x, z, status, iterations, solve_time_s); z holds one dual per row of A.
    fn solve<'py>(&mut self, py: Python<'py>) -> (Vec1<'py>, Vec1<'py>, &'static str, u32, f64) {
        let sol = self.inner.solve();
        (
            py_vector(py, &sol.x),
            py_vector(py, &sol.z),
            sol.status.as_str(),
            sol.iterations,
            sol.solve_time_s,
        )
    }
}

/// The real-time iteration's QP over N shooting intervals, condensed onto the inputs and solved
/// by the dense active-set method (`crate::qp::shooting`). Per linearisation `set_dynamics`,
/// per solve the references and a linear term.
#[pyclass(module = "hdmpc._core")]
pub struct ShootingQp {
    inner: CoreShooting,
}

#[pymethods]
impl ShootingQp {
    #[new]
    #[pyo3(signature = (horizon, q, r, p, x_min, x_max, u_min, u_max, soft_linear=1e4, soft_quadratic=1e2, max_iter=1000))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        horizon: usize,
        q: PyReadonlyArray2<'_, f64>,
        r: PyReadonlyArray2<'_, f64>,
        p: PyReadonlyArray2<'_, f64>,
        x_min: PyReadonlyArray1<'_, f64>,
        x_max: PyReadonlyArray1<'_, f64>,
        u_min: PyReadonlyArray1<'_, f64>,
        u_max: PyReadonlyArray1<'_, f64>,
        soft_linear: f64,
        soft_quadratic: f64,
        max_iter: u32,
    ) -> PyResult<Self> {
        let spec = ShootingSpec {
            horizon,
            q: matrix(&q),
            r: matrix(&r),
            p: matrix(&p),
            x_min: vector(&x_min),
            x_max: vector(&x_max),
            u_min: vector(&u_min),
            u_max: vector(&u_max),
            soft_linear,
            soft_quadratic,
            max_iter,
        };
        Ok(Self {
            inner: CoreShooting::new(spec).py()?,
        })
    }

    /// ξ_0 (n_x,), A (N, n_x, n_x), B (N, n_x, n_u), c (N, n_x).
    fn set_dynamics(
        &mut self,
        x0: PyReadonlyArray1<'_, f64>,
        a: PyReadonlyArray3<'_, f64>,
        b: PyReadonlyArray3<'_, f64>,
        c: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<()> {
        let flat = |v: numpy::ndarray::ArrayViewD<'_, f64>| v.iter().copied().collect::<Vec<f64>>();
        self.inner
            .set_dynamics(
                &values(&x0),
                &flat(a.as_array().into_dyn()),
                &flat(b.as_array().into_dyn()),
                &flat(c.as_array().into_dyn()),
            )
            .py()
    }

    /// Returns (inputs (N, n_u), states ξ_1..ξ_N (N, n_x), status, iterations, solve_time_s,
    /// slack); status "solved" or "max_iterations". `extra`: a linear term on (ν, ξ).
    #[pyo3(signature = (xi_s, nu_s, extra=None))]
    #[allow(clippy::type_complexity)]
    fn solve<'py>(
        &mut self,
        py: Python<'py>,
        xi_s: PyReadonlyArray1<'_, f64>,
        nu_s: PyReadonlyArray1<'_, f64>,
        extra: Option<PyReadonlyArray1<'_, f64>>,
    ) -> PyResult<(Mat<'py>, Mat<'py>, &'static str, u32, f64, f64)> {
        let (xi_s, nu_s) = (values(&xi_s), values(&nu_s));
        let sol = self.inner.solve(&xi_s, &nu_s, &vec_of(&extra)).py()?;
        let status = if sol.converged {
            "solved"
        } else {
            "max_iterations"
        };
        Ok((
            py_rows(py, &sol.inputs, nu_s.len())?,
            py_rows(py, &sol.states, xi_s.len())?,
            status,
            sol.iterations,
            sol.solve_time_s,
            sol.slack,
        ))
    }

    #[getter]
    fn n_variables(&self) -> usize {
        self.inner.n_variables()
    }

    #[getter]
    fn n_constraints(&self) -> usize {
        self.inner.n_constraints()
    }
}

/// The Nash bargaining program max Σ_k log(d_k − J_k(U)) over a box, J_k(U) = UᵀH_kU + g_kᵀU
/// + c_k, by a two-phase barrier method (`crate::qp::nash`).
#[pyclass(module = "hdmpc._core")]
pub struct NashBargaining {
    inner: CoreNash,
}

#[pymethods]
impl NashBargaining {
    #[new]
    fn new(
        hessians: Vec<PyReadonlyArray2<'_, f64>>,
        lo: PyReadonlyArray1<'_, f64>,
        hi: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Self> {
        let hessians = hessians.iter().map(matrix).collect();
        Ok(Self {
            inner: CoreNash::new(hessians, values(&lo), values(&hi)).py()?,
        })
    }

    /// Returns (plan or None, status "solved" | "infeasible", Newton steps, solve_time_s);
    /// phase I starts from `start`.
    #[allow(clippy::type_complexity)]
    fn solve<'py>(
        &self,
        py: Python<'py>,
        linear: Vec<PyReadonlyArray1<'_, f64>>,
        constants: Vec<f64>,
        disagreement: Vec<f64>,
        start: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<(Option<Vec1<'py>>, &'static str, u32, f64)> {
        let linear: Vec<Vec<f64>> = linear.iter().map(values).collect();
        let sol = self
            .inner
            .solve(&linear, &constants, &disagreement, &values(&start))
            .py()?;
        let status = if sol.infeasible {
            "infeasible"
        } else {
            "solved"
        };
        Ok((
            sol.plan.map(|u| py_vector(py, &u)),
            status,
            sol.newton_steps,
            sol.solve_time_s,
        ))
    }
}
