//! Bindings of the agents' engines (`crate::agents`).

use super::convert::{matrix, py_rows, values, IntoPyResult, Mat, Vec1};
use super::qp::MpcQp;
use crate::agents::admm::{AdmmAgentSpec, AdmmGroup as Admm};
use crate::agents::copying::{CopiedBy, CopyBlock, CopyingSpec};
use crate::agents::peers::{PlanLayout, Source};
use crate::agents::sensitivity::{InLink, SensitivityAgentSpec, SensitivityGroup as Sensitivity};
use crate::agents::serial::{SerialAgentSpec, SerialGroup as Serial};
use crate::agents::Bulk;
use crate::error::HdmpcError;
use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

type IndexArray<'py> = Bound<'py, PyArray1<i64>>;
type BulkArrays<'py> = (
    IndexArray<'py>,
    IndexArray<'py>,
    IndexArray<'py>,
    Bound<'py, PyArray1<f64>>,
);

fn indices(arg: &'static str, a: &PyReadonlyArray1<'_, i64>) -> PyResult<Vec<usize>> {
    a.as_array()
        .iter()
        .map(|&v| usize::try_from(v))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|_| super::convert::to_py_err(HdmpcError::invalid(arg, "indices ≥ 0")))
}

/// Messages handed back by the Channel: (senders, receivers, offsets, data).
#[derive(FromPyObject)]
struct BulkIn<'py>(
    PyReadonlyArray1<'py, i64>,
    PyReadonlyArray1<'py, i64>,
    PyReadonlyArray1<'py, i64>,
    PyReadonlyArray1<'py, f64>,
);

impl BulkIn<'_> {
    fn bulk(&self) -> PyResult<Bulk> {
        Bulk::from_parts(
            indices("senders", &self.0)?,
            indices("receivers", &self.1)?,
            indices("offsets", &self.2)?,
            values(&self.3),
        )
        .py()
    }
}

/// An engine's messages for the Channel; refused if a payload is not finite (the Channel
/// trusts what an engine hands it).
fn bulk_out<'py>(py: Python<'py>, b: &Bulk) -> PyResult<BulkArrays<'py>> {
    if let Some(k) = (0..b.len()).find(|&k| b.message(k).2.iter().any(|v| !v.is_finite())) {
        let (s, r, _) = b.message(k);
        return Err(pyo3::exceptions::PyValueError::new_err(format!(
            "payload: agent {s} → agent {r} holds NaN or inf (an engine's message)"
        )));
    }
    let ints = |v: &[usize]| PyArray1::from_iter(py, v.iter().map(|&x| x as i64));
    Ok((
        ints(&b.senders),
        ints(&b.receivers),
        ints(&b.offsets),
        PyArray1::from_slice(py, &b.data),
    ))
}
fn layout((peer, inputs, states, end): (usize, usize, usize, usize)) -> PlanLayout {
    PlanLayout {
        peer,
        inputs,
        states,
        end,
    }
}

fn layouts(v: Vec<(usize, usize, usize, usize)>) -> Vec<PlanLayout> {
    v.into_iter().map(layout).collect()
}

type Blocks = Vec<(usize, bool, usize, usize)>;
type Terminal<'py> = Vec<(usize, PyReadonlyArray2<'py, f64>)>;
type Layouts = Vec<(usize, usize, usize, usize)>;
/// A source: its layout (peer, input, state, terminal widths), its target's place in the
/// target message (x_s first, length, u_s first, length) and its input limits.
type SourceArg<'py> = (
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    usize,
    PyReadonlyArray1<'py, f64>,
    PyReadonlyArray1<'py, f64>,
);

fn sources_of(v: Vec<SourceArg<'_>>) -> Vec<Source> {
    v.into_iter()
        .map(
            |(peer, inputs, states, end, x_at, x_len, u_at, u_len, u_min, u_max)| Source {
                layout: layout((peer, inputs, states, end)),
                x_s: x_at..x_at + x_len,
                u_s: u_at..u_at + u_len,
                u_min: values(&u_min),
                u_max: values(&u_max),
            },
        )
        .collect()
}

/// A copying agent's spec from its binding arguments: `blocks` = (owner, states?, first
/// column, width), `terminal` = (peer, P_ij), `copied_by` = (agent, inputs?, states?).
fn copying_spec(
    index: usize,
    r: &PyReadonlyArray2<'_, f64>,
    blocks: Blocks,
    terminal: &Terminal<'_>,
    copied_by: Vec<(usize, bool, bool)>,
    sources: Vec<SourceArg<'_>>,
    known: Vec<(usize, bool)>,
) -> CopyingSpec {
    CopyingSpec {
        index,
        r: matrix(r),
        blocks: blocks
            .into_iter()
            .map(|(owner, states, start, width)| CopyBlock {
                owner,
                states,
                columns: start..start + width,
            })
            .collect(),
        terminal: terminal.iter().map(|(j, p)| (*j, matrix(p))).collect(),
        copied_by: copied_by
            .into_iter()
            .map(|(agent, inputs, states)| CopiedBy {
                agent,
                inputs,
                states,
            })
            .collect(),
        sources: sources_of(sources),
        known,
    }
}

fn out_of_group(k: usize) -> PyErr {
    super::convert::to_py_err(HdmpcError::invalid(
        "k",
        format!("an agent of the group (got {k})"),
    ))
}

/// The methods every group binding has (`crate::agents::Group`), and its own ones.
macro_rules! group_class {
    ($name:ident, { $($own:tt)* }) => {
        #[pymethods]
        impl $name {
            fn __len__(&self) -> usize {
                self.inner.len()
            }

            /// Agent k's sample (k: its place in the group): estimates, targets, and the target
            /// layer's whole message to it (where a fresh book starts).
            #[allow(clippy::too_many_arguments)]
            fn start(
                &mut self,
                k: usize,
                fresh: bool,
                x_hat: PyReadonlyArray1<'_, f64>,
                d_hat: PyReadonlyArray1<'_, f64>,
                x_s: PyReadonlyArray1<'_, f64>,
                u_s: PyReadonlyArray1<'_, f64>,
                targets: PyReadonlyArray1<'_, f64>,
            ) -> PyResult<()> {
                self.inner
                    .start(k, fresh, &values(&x_hat), &values(&d_hat), &values(&x_s), &values(&u_s), &values(&targets))
                    .py()
            }

            /// Agent k's plan of own inputs, (N, n_u).
            fn plan<'py>(&self, py: Python<'py>, k: usize, nu: usize) -> PyResult<Mat<'py>> {
                let plan = self.inner.plan(k).ok_or_else(|| out_of_group(k))?;
                py_rows(py, plan, nu)
            }

            /// The first rows of agent k's peers' plans its estimator takes as applied.
            fn known<'py>(&self, py: Python<'py>, k: usize) -> PyResult<Vec1<'py>> {
                let known = self.inner.known(k).ok_or_else(|| out_of_group(k))?;
                Ok(PyArray1::from_slice(py, &known))
            }

            /// Agent k restarts: no plan, no fallback plan.
            fn reset(&mut self, k: usize) -> PyResult<()> {
                self.inner.reset(k).py()
            }

            /// The agents in `mask` keep what the next round changes.
            fn save(&mut self, mask: Vec<bool>) -> PyResult<()> {
                self.inner.save(&mask).py()
            }

            /// The agents in `mask` go back to their last `save` (a void round).
            fn restore(&mut self, mask: Vec<bool>) -> PyResult<()> {
                self.inner.restore(&mask).py()
            }

            /// (solves, solver iterations, solver time in s, fallbacks, soft-bound
            /// violations) summed over the group's agents.
            fn counters(&self) -> (u64, u64, f64, u64, u64) {
                let c = self.inner.counters();
                (c.solves, c.iterations, c.solve_time_s, c.fallbacks, c.soft_violations)
            }

            $($own)*
        }
    };
}

/// The ADMM agents of one group (`hdmpc.controllers.admm`): their local QPs, multipliers,
/// consensus values and copies; steps a–c of the algorithm box for all of them per call.
#[pyclass(module = "hdmpc._core")]
pub struct AdmmGroup {
    inner: Admm,
    penalty: f64,
}

group_class!(AdmmGroup, {
    #[new]
    fn new(penalty: f64) -> Self {
        Self {
            inner: Admm::default(),
            penalty,
        }
    }

    /// Adds agent `index` (its Channel index): `qp` its local QP (own `nu` inputs first, then
    /// the copy columns of `blocks` = (owner, states?, first column, width)), `r` its input
    /// weight, `terminal` its (peer, P_ij) blocks, `copied_by` (agent, inputs?, states?) the
    /// out-neighbours that copy it, `audience` and `sources` the (peer, input width, state
    /// width, terminal width) layouts of the consensus messages it sends and keeps.
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn add_agent(
        &mut self,
        index: usize,
        mut qp: PyRefMut<'_, MpcQp>,
        nu: usize,
        r: PyReadonlyArray2<'_, f64>,
        owns_inputs: bool,
        owns_states: bool,
        blocks: Vec<(usize, bool, usize, usize)>,
        terminal: Vec<(usize, PyReadonlyArray2<'_, f64>)>,
        copied_by: Vec<(usize, bool, bool)>,
        audience: Vec<(usize, usize, usize, usize)>,
        sources: Vec<SourceArg<'_>>,
        known: Vec<(usize, bool)>,
    ) -> PyResult<()> {
        let spec = AdmmAgentSpec {
            copying: copying_spec(index, &r, blocks, &terminal, copied_by, sources, known),
            owns_inputs,
            owns_states,
            audience: layouts(audience),
        };
        let solver = qp.take_solver()?;
        self.inner
            .add(spec, &qp.spec, solver, nu, self.penalty)
            .py()
    }

    /// Step a for the agents in `active` (on `threads` threads; 1: this one): the copies each
    /// sends its owners.
    fn solve<'py>(
        &mut self,
        py: Python<'py>,
        active: Vec<bool>,
        threads: usize,
    ) -> PyResult<BulkArrays<'py>> {
        let inner = &mut self.inner;
        let out = py.detach(|| inner.solve(&active, threads)).py()?;
        bulk_out(py, &out)
    }

    /// Agent k's linear term on its own inputs, (N, n_u), added to its next solves' (a layer
    /// above the agents sets it between rounds: the exchange form of the joint rows).
    fn set_input_terms(&mut self, k: usize, terms: PyReadonlyArray2<'_, f64>) -> PyResult<()> {
        let terms: Vec<f64> = terms.as_array().iter().copied().collect();
        self.inner.set_input_terms(k, &terms).py()
    }

    /// Agent k's step a for a local QP solved in Python (`hdmpc.controllers.admm_nmpc`): the
    /// linear terms on the inputs (N·width) and on x_1..x_N (N·n_x), its plan with the values
    /// it heard of its copies' owners in their columns (N·width), its states x_1..x_N (N·n_x).
    #[allow(clippy::type_complexity)]
    fn step_terms<'py>(
        &self,
        py: Python<'py>,
        k: usize,
    ) -> PyResult<(Vec1<'py>, Vec1<'py>, Vec1<'py>, Vec1<'py>)> {
        let [lin, lin_x, point, states] = self.inner.step_terms(k).py()?;
        Ok((
            PyArray1::from_vec(py, lin),
            PyArray1::from_vec(py, lin_x),
            PyArray1::from_vec(py, point),
            PyArray1::from_vec(py, states),
        ))
    }

    /// Step a with the local QPs solved in Python: (inputs and copies (N·width), states
    /// x_1..x_N (N·n_x)) for each agent in `active`, in the group's order; the copies each
    /// sends its owners.
    fn take_solutions<'py>(
        &mut self,
        py: Python<'py>,
        active: Vec<bool>,
        solutions: Vec<(PyReadonlyArray1<'_, f64>, PyReadonlyArray1<'_, f64>)>,
    ) -> PyResult<BulkArrays<'py>> {
        let owned: Vec<(Vec<f64>, Vec<f64>)> = solutions
            .iter()
            .map(|(f, x)| (values(f), values(x)))
            .collect();
        let out = self.inner.take_solutions(&active, &owned).py()?;
        bulk_out(py, &out)
    }

    /// Step b (on `threads` threads): (r², s², entries) per working agent, and the consensus
    /// values they send.
    #[allow(clippy::type_complexity)]
    #[pyo3(signature = (active, bulk, threads=1))]
    fn average<'py>(
        &mut self,
        py: Python<'py>,
        active: Vec<bool>,
        bulk: BulkIn<'_>,
        threads: usize,
    ) -> PyResult<(Mat<'py>, BulkArrays<'py>)> {
        let copies = bulk.bulk()?;
        let inner = &mut self.inner;
        let (residuals, out) = py
            .detach(|| inner.average(&active, &copies, threads))
            .py()?;
        let flat: Vec<f64> = residuals.iter().flatten().copied().collect();
        Ok((py_rows(py, &flat, 3)?, bulk_out(py, &out)?))
    }

    /// Step c (on `threads` threads), from the consensus values that arrived.
    #[pyo3(signature = (active, bulk, threads=1))]
    fn update_duals(
        &mut self,
        py: Python<'_>,
        active: Vec<bool>,
        bulk: BulkIn<'_>,
        threads: usize,
    ) -> PyResult<()> {
        let consensus = bulk.bulk()?;
        let inner = &mut self.inner;
        py.detach(|| inner.update_duals(&active, &consensus, threads))
            .py()
    }
});

/// The sensitivity-driven agents of one group (`hdmpc.controllers.sd_dmpc`): their local QPs,
/// plans, predictions and sensitivities; steps 2 and 3a–c for all of them per call.
#[pyclass(module = "hdmpc._core")]
pub struct SensitivityGroup {
    inner: Sensitivity,
}

group_class!(SensitivityGroup, {
    #[new]
    fn new() -> Self {
        Self {
            inner: Sensitivity::default(),
        }
    }

    /// Adds agent `index` (its Channel index): `qp` its local QP, `q`, `p` its stage and
    /// terminal weights, `terminal` its (peer, P_ij) blocks, `in_links` (peer, B_ij or None,
    /// A_ij or None), `out_links` (peer, inputs?, states?), `audience` and `sources` the plan
    /// messages' layouts (peer, input width, state width, terminal width).
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn add_agent(
        &mut self,
        index: usize,
        mut qp: PyRefMut<'_, MpcQp>,
        q: PyReadonlyArray2<'_, f64>,
        p: PyReadonlyArray2<'_, f64>,
        terminal: Vec<(usize, PyReadonlyArray2<'_, f64>)>,
        in_links: Vec<(
            usize,
            Option<PyReadonlyArray2<'_, f64>>,
            Option<PyReadonlyArray2<'_, f64>>,
        )>,
        out_links: Vec<(usize, bool, bool)>,
        audience: Vec<(usize, usize, usize, usize)>,
        sources: Vec<SourceArg<'_>>,
        known: Vec<(usize, bool)>,
    ) -> PyResult<()> {
        let spec = SensitivityAgentSpec {
            index,
            q: matrix(&q),
            p: matrix(&p),
            terminal: terminal.iter().map(|(j, p)| (*j, matrix(p))).collect(),
            in_links: in_links
                .iter()
                .map(|(peer, b, a)| InLink {
                    peer: *peer,
                    b: b.as_ref().map(matrix),
                    a: a.as_ref().map(matrix),
                })
                .collect(),
            out_links,
            audience: layouts(audience),
            sources: sources_of(sources),
            known,
        };
        let solver = qp.take_solver()?;
        self.inner.add(spec, &qp.spec, solver).py()
    }

    /// The plans of the agents in `mask`, without a step (the start of the sample).
    fn announce<'py>(&self, py: Python<'py>, mask: Vec<bool>) -> PyResult<BulkArrays<'py>> {
        bulk_out(py, &self.inner.announce(&mask).py()?)
    }

    /// Step 3a for the agents in `mask` (on `threads` threads).
    #[pyo3(signature = (mask, threads=1))]
    fn sensitivities<'py>(
        &mut self,
        py: Python<'py>,
        mask: Vec<bool>,
        threads: usize,
    ) -> PyResult<BulkArrays<'py>> {
        let inner = &mut self.inner;
        let out = py.detach(|| inner.sensitivities(&mask, threads)).py()?;
        bulk_out(py, &out)
    }

    /// Step 3b–c for the agents in `mask` (every agent keeps the sensitivities it received):
    /// every agent's last step, and the plans sent.
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn improve<'py>(
        &mut self,
        py: Python<'py>,
        mask: Vec<bool>,
        bulk: BulkIn<'_>,
        damping: f64,
        threads: usize,
    ) -> PyResult<(Vec<f64>, BulkArrays<'py>)> {
        let received = bulk.bulk()?;
        let inner = &mut self.inner;
        let (steps, out) = py
            .detach(|| inner.improve(&mask, &received, damping, threads))
            .py()?;
        Ok((steps, bulk_out(py, &out)?))
    }

    /// Steps whose damping an agent halved (its step overshot), over the group.
    fn damping_reductions(&self) -> u64 {
        self.inner.damping_reductions()
    }

    /// Each agent's damping in use (0 before its first step).
    fn dampings(&self) -> Vec<f64> {
        self.inner.dampings()
    }

    /// The agents in `mask` take their peers' newest plans (on `threads` threads): the
    /// largest step each heard.
    #[pyo3(signature = (mask, bulk, with_step, threads=1))]
    fn receive_plans(
        &mut self,
        py: Python<'_>,
        mask: Vec<bool>,
        bulk: BulkIn<'_>,
        with_step: bool,
        threads: usize,
    ) -> PyResult<Vec<f64>> {
        let plans = bulk.bulk()?;
        let inner = &mut self.inner;
        py.detach(|| inner.receive_plans(&mask, &plans, with_step, threads))
            .py()
    }
});

/// The serial agents of one group (`hdmpc.controllers.serial`): their augmented-Lagrangian
/// local QPs, copies and multipliers; one stage of the sweep per call.
#[pyclass(module = "hdmpc._core")]
pub struct SerialGroup {
    inner: Serial,
    penalty: f64,
}

group_class!(SerialGroup, {
    #[new]
    fn new(penalty: f64) -> Self {
        Self {
            inner: Serial::default(),
            penalty,
        }
    }

    /// Adds agent `index` (its Channel index): as `AdmmGroup.add_agent`, with `peers` the
    /// (peer, input width, state width, terminal width) layouts of its iterate messages.
    #[allow(clippy::too_many_arguments)]
    fn add_agent(
        &mut self,
        index: usize,
        mut qp: PyRefMut<'_, MpcQp>,
        nu: usize,
        r: PyReadonlyArray2<'_, f64>,
        blocks: Blocks,
        terminal: Terminal<'_>,
        copied_by: Vec<(usize, bool, bool)>,
        peers: Layouts,
        sources: Vec<SourceArg<'_>>,
        known: Vec<(usize, bool)>,
    ) -> PyResult<()> {
        let spec = SerialAgentSpec {
            copying: copying_spec(index, &r, blocks, &terminal, copied_by, sources, known),
            peers: layouts(peers),
        };
        let solver = qp.take_solver()?;
        self.inner
            .add(spec, &qp.spec, solver, nu, self.penalty)
            .py()
    }

    /// Hands each agent the iterates sent to it (read when it next solves or updates).
    fn deliver(&mut self, bulk: BulkIn<'_>) -> PyResult<()> {
        let iterates = bulk.bulk()?;
        self.inner.deliver(&iterates);
        Ok(())
    }

    /// One stage of the sweep for the agents in `mask`: their iterates.
    fn solve<'py>(
        &mut self,
        py: Python<'py>,
        mask: Vec<bool>,
        threads: usize,
    ) -> PyResult<BulkArrays<'py>> {
        let inner = &mut self.inner;
        let out = py.detach(|| inner.solve(&mask, threads)).py()?;
        bulk_out(py, &out)
    }

    /// The end of a sweep for the agents in `mask` (on `threads` threads): each one's largest
    /// mismatch.
    #[pyo3(signature = (mask, threads=1))]
    fn update_multipliers(
        &mut self,
        py: Python<'_>,
        mask: Vec<bool>,
        threads: usize,
    ) -> PyResult<Vec<f64>> {
        let inner = &mut self.inner;
        py.detach(|| inner.update_multipliers(&mask, threads)).py()
    }
});

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<AdmmGroup>()?;
    m.add_class::<SensitivityGroup>()?;
    m.add_class::<SerialGroup>()
}
