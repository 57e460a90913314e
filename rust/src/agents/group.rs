use super::peers::{Book, Counters, Sample};
use super::Bulk;
use crate::error::{HdmpcError, Result};
use crate::qp::QpSolver;
use rayon::prelude::*;
use std::collections::HashMap;

/// What a group needs of any scheme's agent.
pub trait Member: Send {
    /// The agent's Channel participant index.
    fn index(&self) -> usize;
    fn sample_mut(&mut self) -> &mut Sample;
    /// Step 2 of every scheme: the peers' plans of the sample and the own plan, shifted (or,
    /// when `fresh`, set up from the target layer's message `targets`).
    fn begin(&mut self, fresh: bool, targets: &[f64]) -> Result<()>;
    /// The plan of own inputs, (N, n_u) row-major.
    fn plan(&self) -> &[f64];
    fn book(&self) -> &Book;
    /// No plan any more, and none for the solver's fallback.
    fn restart(&mut self);
    fn counters(&self) -> &Counters;
    fn solver(&self) -> &QpSolver;
    fn solver_mut(&mut self) -> &mut QpSolver;
    /// Keeps what a round changes (plan, book, the scheme's carried state), for `restore`.
    fn save(&mut self);
    /// Goes back to the last `save`: a round that lost a message is void.
    fn restore(&mut self);
}

/// The agents one process hosts, addressed by their place k; `mask`s follow that order.
pub struct Group<A> {
    pub(crate) agents: Vec<A>,
    local: HashMap<usize, usize>,
    /// The agents whose QP data the others share, by `QpSolver::fingerprint`.
    kinds: HashMap<u64, Vec<usize>>,
    /// The threads of the last parallel step, kept: building a pool costs more than a round.
    pool: Option<(usize, rayon::ThreadPool)>,
}

impl<A> Default for Group<A> {
    fn default() -> Self {
        Self {
            agents: Vec::new(),
            local: HashMap::new(),
            kinds: HashMap::new(),
            pool: None,
        }
    }
}

impl<A: Member> Group<A> {
    /// Adds `agent`; its QP data become those of an earlier agent with an equal QP
    /// (`QpSolver::share_data`): the ring's thousand agents are of two kinds.
    pub fn insert(&mut self, mut agent: A) -> Result<()> {
        let index = agent.index();
        if self.local.contains_key(&index) {
            return Err(HdmpcError::invalid(
                "index",
                format!("a new agent, {index} is here"),
            ));
        }
        let kind = self.kinds.entry(agent.solver().fingerprint()).or_default();
        let agents = &self.agents;
        if !kind
            .iter()
            .any(|&k| agent.solver_mut().share_data(agents[k].solver()))
        {
            kind.push(self.agents.len());
        }
        self.local.insert(index, self.agents.len());
        self.agents.push(agent);
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.agents.len()
    }

    pub fn is_empty(&self) -> bool {
        self.agents.is_empty()
    }

    pub(crate) fn member(&self, k: usize) -> Result<&A> {
        let n = self.agents.len();
        self.agents
            .get(k)
            .ok_or_else(|| HdmpcError::invalid("k", format!("an agent of the group, < {n}")))
    }

    pub(crate) fn agent(&mut self, k: usize) -> Result<&mut A> {
        let n = self.agents.len();
        self.agents
            .get_mut(k)
            .ok_or_else(|| HdmpcError::invalid("k", format!("an agent of the group, < {n}")))
    }

    /// Agent k's sample: estimates and targets (deviations from the operating point), and the
    /// target layer's whole message to it (its peers' targets: where a fresh book starts).
    /// `fresh`: it has no plan yet.
    #[allow(clippy::too_many_arguments)]
    pub fn start(
        &mut self,
        k: usize,
        fresh: bool,
        x_hat: &[f64],
        d_hat: &[f64],
        x_s: &[f64],
        u_s: &[f64],
        targets: &[f64],
    ) -> Result<()> {
        let a = self.agent(k)?;
        a.sample_mut().set(x_hat, d_hat, x_s, u_s)?;
        a.begin(fresh, targets)
    }

    pub fn check(&self, mask: &[bool]) -> Result<()> {
        if mask.len() != self.agents.len() {
            return Err(HdmpcError::dimension(
                "active",
                format!("({},)", self.agents.len()),
                format!("({},)", mask.len()),
            ));
        }
        Ok(())
    }

    /// The messages of `bulk` for each agent of the group, in the bulk's order.
    pub fn inboxes<'b>(&self, bulk: &'b Bulk) -> Vec<Vec<(usize, &'b [f64])>> {
        let mut out = vec![Vec::new(); self.agents.len()];
        for k in 0..bulk.len() {
            let (sender, receiver, data) = bulk.message(k);
            if let Some(&local) = self.local.get(&receiver) {
                out[local].push((sender, data));
            }
        }
        out
    }

    /// `work` on every agent in `mask`, on `threads` threads (1: in the caller's; more are
    /// worth it once the solves outweigh waking them).
    pub fn each(
        &mut self,
        mask: &[bool],
        threads: usize,
        work: impl Fn(&mut A) -> Result<()> + Sync,
    ) -> Result<()> {
        self.each_map(mask, threads, work).map(drop)
    }

    /// `work` on every agent in `mask`, on `threads` threads; the results in the group's order.
    pub fn each_map<R: Send>(
        &mut self,
        mask: &[bool],
        threads: usize,
        work: impl Fn(&mut A) -> Result<R> + Sync,
    ) -> Result<Vec<R>> {
        let nothing = vec![(); self.agents.len()];
        self.each_with(mask, threads, &nothing, |a, _| work(a))
    }

    /// `work` on every agent k in `mask` with `inputs[k]`, on `threads` threads; the results
    /// in the group's order.
    pub fn each_with<I: Sync, R: Send>(
        &mut self,
        mask: &[bool],
        threads: usize,
        inputs: &[I],
        work: impl Fn(&mut A, &I) -> Result<R> + Sync,
    ) -> Result<Vec<R>> {
        self.check(mask)?;
        debug_assert_eq!(inputs.len(), self.agents.len());
        if threads > 1 {
            let agents = &mut self.agents;
            Self::pool(&mut self.pool, threads)?.install(|| {
                agents
                    .par_iter_mut()
                    .zip(mask.par_iter())
                    .zip(inputs.par_iter())
                    .filter(|((_, &on), _)| on)
                    .map(|((a, _), input)| work(a, input))
                    .collect()
            })
        } else {
            self.agents
                .iter_mut()
                .zip(mask)
                .zip(inputs)
                .filter(|((_, &on), _)| on)
                .map(|((a, _), input)| work(a, input))
                .collect()
        }
    }

    /// `each_with`'s results as a value for every agent: `off` for those outside `mask`.
    pub fn spread<R: Copy>(mask: &[bool], results: Vec<R>, off: R) -> Vec<R> {
        let mut results = results.into_iter();
        mask.iter()
            .map(|&on| {
                if on {
                    results.next().unwrap_or(off)
                } else {
                    off
                }
            })
            .collect()
    }

    /// `send` of every agent in `mask` (on `threads` threads), their messages in the group's
    /// order.
    pub fn gather_each(
        &mut self,
        mask: &[bool],
        threads: usize,
        send: impl Fn(&mut A, &mut Bulk) -> Result<()> + Sync,
    ) -> Result<Bulk> {
        let parts = self.each_map(mask, threads, |a| {
            let mut out = Bulk::default();
            send(a, &mut out)?;
            Ok(out)
        })?;
        Ok(Bulk::concat(parts))
    }

    /// The pool of `threads` threads: the kept one, or a new one where the count changed.
    fn pool(
        kept: &mut Option<(usize, rayon::ThreadPool)>,
        threads: usize,
    ) -> Result<&rayon::ThreadPool> {
        if !matches!(kept, Some((n, _)) if *n == threads) {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .map_err(|e| HdmpcError::invalid("threads", format!("threads to start ({e})")))?;
            *kept = Some((threads, pool));
        }
        Ok(&kept.as_ref().expect("set above").1)
    }

    /// The messages every agent in `mask` sends, in the group's order.
    pub fn gather(&self, mask: &[bool], send: impl Fn(&A, &mut Bulk)) -> Result<Bulk> {
        self.check(mask)?;
        let mut out = Bulk::default();
        for (a, _) in self.agents.iter().zip(mask).filter(|(_, &on)| on) {
            send(a, &mut out);
        }
        Ok(out)
    }

    pub fn plan(&self, k: usize) -> Option<&[f64]> {
        self.agents.get(k).map(Member::plan)
    }

    /// Agent k's peers' first rows its estimator takes as applied (`Book::known_rows`).
    pub fn known(&self, k: usize) -> Option<Vec<f64>> {
        self.agents.get(k).map(|a| a.book().known_rows())
    }

    pub fn reset(&mut self, k: usize) -> Result<()> {
        self.agent(k)?.restart();
        Ok(())
    }

    /// The agents in `mask` keep what the next round changes (`Member::save`).
    pub fn save(&mut self, mask: &[bool]) -> Result<()> {
        self.each(mask, 1, |a| {
            a.save();
            Ok(())
        })
    }

    /// The agents in `mask` go back to their last `save` (a void round).
    pub fn restore(&mut self, mask: &[bool]) -> Result<()> {
        self.each(mask, 1, |a| {
            a.restore();
            Ok(())
        })
    }

    pub fn counters(&self) -> Counters {
        let mut total = Counters::default();
        for a in &self.agents {
            total.add(a.counters());
        }
        total
    }
}
