//! Many independent environments stepped together.

use rayon::prelude::*;

use crate::control::ControlEnv;
use crate::env::{Env, EnvSpec, Privileged, Step};
use crate::params::EnvConfig;
use crate::{QenvError, Result};

/// `K` independent [`ControlEnv`]s of one configuration, reset and stepped together on
/// rayon's thread pool. Each has its own seed, hence its own perturbation, random states
/// and observation noise; nothing is shared between them, so the results depend on the
/// seeds only, never on the number of threads or the scheduling.
///
/// `step` validates every action before any environment moves, so a bad action leaves the
/// whole batch unchanged. [`BatchEnv::reset_some`] and [`BatchEnv::step_some`] act on a
/// subset and leave the others as they are (partial resets: environments whose episodes
/// end at different steps, or that a caller restarts early).
///
/// Memory: with a fresh perturbation (`d > 0`) each environment holds two dense
/// eigenbases, `2 * 4^N * 16` bytes (128 KiB at `N = 6`); evaluate 1e5 trajectories as
/// repeated resets of a batch of a few hundred or thousand environments.
#[derive(Debug)]
pub struct BatchEnv {
    envs: Vec<ControlEnv>,
    spec: EnvSpec,
    /// Step on rayon's pool (the default) or on the calling thread.
    parallel: bool,
}

impl BatchEnv {
    /// `k >= 1` environments of `config`.
    pub fn new(config: &EnvConfig, k: usize) -> Result<Self> {
        if k == 0 {
            return Err(QenvError::EmptyBatch);
        }
        let envs = (0..k)
            .map(|_| ControlEnv::new(config.clone()))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            envs,
            spec: config.spec().clone(),
            parallel: true,
        })
    }

    /// Whether to step on rayon's pool (`true`, the default) or on the calling thread.
    /// The results are the same; on one core the calling thread saves the hand-over to a
    /// pool thread and back (tens of microseconds on a virtual machine whose idle cores
    /// sleep), which is most of a small system's batched step.
    #[must_use]
    pub fn with_parallel(mut self, parallel: bool) -> Self {
        self.parallel = parallel;
        self
    }

    /// Smallest rayon task: a step of a small system costs well under a microsecond, so
    /// splitting down to single environments would cost more than it saves. About four
    /// tasks per thread keeps the load balanced. (Results do not depend on it.)
    fn min_len(&self) -> usize {
        (self.envs.len() / (4 * rayon::current_num_threads())).max(1)
    }

    /// Number of environments `K`.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Always false: a batch holds at least one environment.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The common spec.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The environments.
    pub fn envs(&self) -> &[ControlEnv] {
        &self.envs
    }

    /// One environment, for inspection.
    pub fn env(&self, i: usize) -> Option<&ControlEnv> {
        self.envs.get(i)
    }

    /// Reset environment `i` with `seeds[i]`; returns the first observations.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<Vec<Vec<f32>>> {
        self.check_len("seeds", seeds.len())?;
        self.par_each(seeds, |env, &seed| env.reset(seed))
    }

    /// Reset environment `i` with `seeds[i]` where it is `Some`, leaving the others as
    /// they are; returns the first observations of the reset ones (`None` elsewhere).
    pub fn reset_some(&mut self, seeds: &[Option<u64>]) -> Result<Vec<Option<Vec<f32>>>> {
        self.check_len("seeds", seeds.len())?;
        self.par_each(seeds, |env, seed| seed.map(|s| env.reset(s)).transpose())
    }

    /// Step environment `i` with `actions[i]` where it is `Some`, leaving the others as
    /// they are; returns the steps of the stepped ones (`None` elsewhere). Every given
    /// action is checked before any environment moves.
    pub fn step_some(&mut self, actions: &[Option<Vec<f64>>]) -> Result<Vec<Option<Step>>> {
        self.check_len("actions", actions.len())?;
        let durations = self
            .envs
            .iter()
            .zip(actions)
            .map(|(env, a)| a.as_deref().map(|a| env.validate(a)).transpose())
            .collect::<Result<Vec<Option<f64>>>>()?;
        self.par_each(&durations, |env, a| {
            a.map(|a| env.step_validated(a)).transpose()
        })
    }

    /// Step environment `i` with `actions[i]`.
    pub fn step(&mut self, actions: &[Vec<f64>]) -> Result<Vec<Step>> {
        self.check_len("actions", actions.len())?;
        let durations = self
            .envs
            .iter()
            .zip(actions)
            .map(|(env, a)| env.validate(a))
            .collect::<Result<Vec<f64>>>()?;
        self.step_all_validated(&durations)
    }

    /// [`BatchEnv::step`] for one-dimensional actions: environment `i` gets duration
    /// `durations[i]`, without building a `Vec` per action.
    pub fn step_durations(&mut self, durations: &[f64]) -> Result<Vec<Step>> {
        self.check_len("actions", durations.len())?;
        let durations = self
            .envs
            .iter()
            .zip(durations)
            .map(|(env, a)| env.validate(std::slice::from_ref(a)))
            .collect::<Result<Vec<f64>>>()?;
        self.step_all_validated(&durations)
    }

    fn check_len(&self, what: &'static str, found: usize) -> Result<()> {
        if found == self.envs.len() {
            Ok(())
        } else {
            Err(QenvError::BatchLength {
                what,
                expected: self.envs.len(),
                found,
            })
        }
    }

    /// Steps every environment with an already validated duration (validation happens
    /// first for the whole batch, so a rejected action leaves every environment untouched).
    fn step_all_validated(&mut self, durations: &[f64]) -> Result<Vec<Step>> {
        self.par_each(durations, |env, &a| env.step_validated(a))
    }

    /// `f(env_i, &items[i])` for every environment on rayon's pool (or in turn, when not
    /// parallel), results in index order; `items` has one entry per environment (checked by the callers).
    fn par_each<T: Sync, R: Send>(
        &mut self,
        items: &[T],
        f: impl Fn(&mut ControlEnv, &T) -> Result<R> + Sync + Send,
    ) -> Result<Vec<R>> {
        if !self.parallel {
            return self
                .envs
                .iter_mut()
                .zip(items)
                .map(|(env, item)| f(env, item))
                .collect();
        }
        let min_len = self.min_len();
        self.envs
            .par_iter_mut()
            .zip(items.par_iter())
            .with_min_len(min_len)
            .map(|(env, item)| f(env, item))
            .collect()
    }

    /// Privileged metrics of every environment (evaluation and logging only).
    pub fn privileged(&self) -> Vec<Privileged> {
        self.envs.iter().map(ControlEnv::privileged).collect()
    }

    /// Shots spent by all environments since creation.
    pub fn shots_total(&self) -> u64 {
        self.envs
            .iter()
            .map(ControlEnv::shots_total)
            .fold(0, u64::saturating_add)
    }
}
