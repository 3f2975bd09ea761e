//! The protocol of the deep-RL baselines: runs from their own seeds, trained and scored on
//! fresh perturbations, summarised as a row of Tables 1-2.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use drl::DiscreteEnv;
use qenv::Env;

use super::env::{
    DEFAULT_DURATIONS, FullStateEnv, RewardProtocol, duration_grid, full_state_params, pauli_labels,
};
use crate::config::{EnvPreset, EnvSection, ExperimentConfig};
use crate::error::{ExperimentError, Result};
use rl_core::splitmix64;

/// Which deep-RL method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DeepMethod {
    /// Deep Q-learning ([`drl::Dqn`]).
    Dql,
    /// Policy gradient, REINFORCE ([`drl::Reinforce`]).
    Pg,
}

impl DeepMethod {
    /// `dql` or `pg`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Dql => "dql",
            Self::Pg => "pg",
        }
    }
}

/// `base` with `key=value` overrides applied (values in TOML syntax, as `--set`): e.g.
/// `lr=3e-4`, `hidden=[128, 128]`, `loss="mse"`. Unknown keys and invalid values are
/// errors naming them; ranges are checked later by the params' `check()`.
pub fn apply_params<T>(base: &T, overrides: &[String]) -> Result<T>
where
    T: Serialize + serde::de::DeserializeOwned,
{
    let mut table = match toml::Value::try_from(base) {
        Ok(toml::Value::Table(t)) => t,
        Ok(_) => {
            return Err(ExperimentError::Config {
                origin: "deep-RL hyperparameters".to_owned(),
                message: "not a table".to_owned(),
            });
        }
        Err(e) => {
            return Err(ExperimentError::Config {
                origin: "deep-RL hyperparameters".to_owned(),
                message: e.to_string(),
            });
        }
    };
    for ov in overrides {
        crate::config::apply_override(&mut table, ov)?;
    }
    toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| ExperimentError::Config {
            origin: "--param".to_owned(),
            message: e.to_string(),
        })
}

/// Options of a deep-RL baseline run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeepOptions {
    /// The method.
    pub method: DeepMethod,
    /// Independent runs, each from its own seed (the paper: 100).
    pub runs: usize,
    /// Master seed: run `r` uses agent seed `splitmix64(seed ^ splitmix64(r))`.
    pub seed: u64,
    /// Training episodes per run.
    pub episodes: usize,
    /// Number of evenly spaced durations in the action bounds ([`duration_grid`]).
    pub durations: usize,
    /// Factor `c > 0` applied to every reward before the agent sees it (the return stays
    /// `c` times a monotone function of the final fidelity). Defaults bring the largest
    /// possible return of both tasks to about 12-16: 1 for one qubit
    /// (`10 * 2 * sqrt(2/3) = 16.3`), 10 for two (`10 * 3.5 * sqrt(8 (1 - 0.98507)) = 12.1`).
    pub reward_scale: f64,
    /// The reward and stopping rule (serde default: [`RewardProtocol::Telescoping`]).
    #[serde(default)]
    pub reward_protocol: RewardProtocol,
    /// Episodes each run is scored on at `d > 0` (one suffices at `d = 0`).
    pub eval_samples: usize,
    /// DQN hyperparameters (used when `method` is `dql`).
    pub dqn: drl::DqnParams,
    /// REINFORCE hyperparameters (used when `method` is `pg`).
    pub pg: drl::ReinforceParams,
}

/// Steps per episode of a section (`2p`; `p = 10` unless overridden, as in the presets).
fn horizon_of(section: &EnvSection) -> usize {
    2 * section.p.unwrap_or(10)
}

impl DeepOptions {
    /// The defaults for `method` on the task of `section`, with `episodes` training
    /// episodes per run (`None`: the method's default budget for the task, see
    /// [`default_episodes`]): 21 durations, 100 runs, and the hyperparameters of
    /// [`dqn_defaults`] / [`pg_defaults`].
    pub fn new(method: DeepMethod, section: &EnvSection, episodes: Option<usize>) -> Self {
        let episodes = episodes.unwrap_or_else(|| default_episodes(method, section.preset));
        let horizon = horizon_of(section);
        Self {
            method,
            runs: 100,
            seed: 2022,
            episodes,
            durations: DEFAULT_DURATIONS,
            reward_scale: match section.preset {
                EnvPreset::SingleQubit => 1.0,
                _ => 10.0,
            },
            reward_protocol: RewardProtocol::Telescoping,
            eval_samples: 500,
            dqn: dqn_defaults(episodes, horizon),
            pg: pg_defaults(),
        }
    }
}

/// Default training episodes per run (chosen so that one 1-qubit run takes seconds in
/// the dev profile; see the crate README for the measured rows).
pub fn default_episodes(method: DeepMethod, preset: EnvPreset) -> usize {
    match (method, preset) {
        (DeepMethod::Dql, EnvPreset::SingleQubit) => 500,
        (DeepMethod::Dql, _) => 1_000,
        (DeepMethod::Pg, _) => 10_000,
    }
}

/// Default DQN hyperparameters for `episodes` episodes of `horizon` steps: epsilon decays
/// over the first half of the training steps.
pub fn dqn_defaults(episodes: usize, horizon: usize) -> drl::DqnParams {
    drl::DqnParams {
        hidden: vec![64, 64],
        lr: 1e-3,
        gamma: 1.0,
        batch_size: 64,
        buffer_capacity: 20_000,
        learning_starts: 200,
        train_every: 1,
        target_update_every: 100,
        eps_start: 1.0,
        eps_end: 0.02,
        // Saturating: a count too large to train is refused by `run`, not here.
        eps_decay_steps: episodes.saturating_mul(horizon) / 2,
        loss: drl::QLoss::Huber,
        huber_delta: 1.0,
        double_q: true,
        max_episode_steps: 1_000,
    }
}

/// Default REINFORCE hyperparameters.
pub fn pg_defaults() -> drl::ReinforceParams {
    drl::ReinforceParams {
        hidden: vec![64, 64],
        lr: 3e-3,
        gamma: 1.0,
        batch_episodes: 16,
        baseline: drl::Baseline::PerStep,
        normalize_advantages: true,
        entropy_coef: 0.0,
        max_episode_steps: 1_000,
    }
}

/// One run of a deep-RL baseline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeepRun {
    /// Run index `r`.
    pub run: usize,
    /// Its agent seed (episode seeds derive from it too).
    pub seed: u64,
    /// The score: final fidelity of the deterministic policy (mean over the evaluation
    /// episodes at `d > 0`).
    pub value: f64,
    /// Mean undiscounted training return of the last 10 % of the training episodes
    /// (exploration included).
    pub final_train_return: f64,
    /// The largest final fidelity among the last 10 % of the training episodes (exploration
    /// included): how Zhang et al.'s scripts, the source of the paper's DQL and PG rows,
    /// report a run ("the best fidelity of the last episodes"), not a deterministic policy's.
    #[serde(default)]
    pub best_recent_fidelity: f64,
    /// Durations the deterministic policy applied in the first evaluation episode (at
    /// `d = 0`: the learnt open-loop sequence).
    pub durations: Vec<f64>,
    /// Gradient updates made.
    pub updates: u64,
}

/// Mean and spread of a deep-RL baseline over runs (a row of Tables 1-2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeepReport {
    /// `dql` or `pg`.
    pub method: String,
    /// Number of runs.
    pub runs: usize,
    /// Training episodes per run.
    pub episodes: usize,
    /// The perturbation strength `d` of training and evaluation.
    pub eval_delta: f64,
    /// Episodes each run was scored on.
    pub eval_episodes: usize,
    /// Mean of the runs' values.
    pub mean: f64,
    /// Population standard deviation of the runs' values.
    pub std: f64,
    /// Largest value.
    pub best: f64,
    /// Smallest value.
    pub worst: f64,
    /// Mean fidelity of doing nothing (all durations 0) on the same evaluation episodes.
    pub do_nothing: f64,
    /// Mean over runs of [`DeepRun::best_recent_fidelity`] (Zhang et al.'s way of scoring
    /// a run, which the paper's DQL and PG rows come from).
    #[serde(default)]
    pub best_recent_mean: f64,
    /// Population standard deviation over runs of [`DeepRun::best_recent_fidelity`].
    #[serde(default)]
    pub best_recent_std: f64,
    /// The duration set (action `k` applies `duration_set[k]`).
    pub duration_set: Vec<f64>,
    /// The observed Pauli strings (then the two clock features).
    pub observables: Vec<String>,
    /// The options the runs used.
    pub options: DeepOptions,
    /// Every run, in order.
    pub outcomes: Vec<DeepRun>,
}

/// Evaluation episode seeds, as in [`crate::eval::evaluate`].
fn eval_seed(seed: u64, i: usize) -> u64 {
    rl_core::episode_seed(seed, i as u64)
}

/// Mean final fidelity of `policy` over the evaluation episodes, and the durations of the
/// first one.
fn score<P>(env: &mut FullStateEnv, seeds: &[u64], mut policy: P) -> Result<(f64, Vec<f64>)>
where
    P: FnMut(&[f32]) -> drl::Result<usize>,
{
    let mut total = 0.0;
    let mut first = Vec::new();
    let max_steps = env.horizon();
    for (i, &seed) in seeds.iter().enumerate() {
        let ep = drl::rollout(env, seed, max_steps, &mut policy)?;
        total += env.fidelity().ok_or_else(|| {
            ExperimentError::invalid("env.preset", "the task reports no fidelity")
        })?;
        if i == 0 {
            first = ep.actions.iter().map(|&k| env.durations()[k]).collect();
        }
    }
    Ok((total / seeds.len() as f64, first))
}

fn one_run(
    config: &qenv::EnvConfig,
    durations: &[f64],
    opts: &DeepOptions,
    eval_seeds: &[u64],
    run: usize,
) -> Result<DeepRun> {
    let mut env = FullStateEnv::new(config.clone(), durations.to_vec())?
        .with_reward_scale(opts.reward_scale)?
        .with_reward_protocol(opts.reward_protocol);
    let seed = splitmix64(opts.seed ^ splitmix64(run as u64));
    // Training episodes use their own seed stream, apart from the evaluation seeds.
    let episode_seed = splitmix64(seed ^ 0x7EA1_7EA1);
    let (obs_dim, n_actions) = (env.obs_dim(), env.n_actions());
    // The last 10 % of a training run's episodes (at least one).
    let recent = |xs: &[f64]| xs[xs.len() - (xs.len() / 10).max(1).min(xs.len())..].to_vec();
    let tail = |returns: &[f64]| {
        let r = recent(returns);
        r.iter().sum::<f64>() / r.len().max(1) as f64
    };
    let (stats, trained, value, first) = match opts.method {
        DeepMethod::Dql => {
            let mut agent = drl::Dqn::new(opts.dqn.clone().check()?, obs_dim, n_actions, seed)?;
            let stats = agent.train(&mut env, opts.episodes, episode_seed)?;
            let trained = env.take_episode_fidelities();
            let (value, first) = score(&mut env, eval_seeds, |o| agent.greedy_action(o))?;
            (stats, trained, value, first)
        }
        DeepMethod::Pg => {
            let mut agent =
                drl::Reinforce::new(opts.pg.clone().check()?, obs_dim, n_actions, seed)?;
            let stats = agent.train(&mut env, opts.episodes, episode_seed)?;
            let trained = env.take_episode_fidelities();
            let (value, first) = score(&mut env, eval_seeds, |o| agent.greedy_action(o))?;
            (stats, trained, value, first)
        }
    };
    let best_recent_fidelity = recent(&trained)
        .into_iter()
        .fold(f64::NEG_INFINITY, f64::max);
    Ok(DeepRun {
        run,
        seed,
        value,
        final_train_return: tail(&stats.returns),
        best_recent_fidelity,
        durations: first,
        updates: stats.updates,
    })
}

/// Runs a deep-RL baseline on the problem of `config`'s `[env]` section (see the
/// [module docs](crate::deep) for the protocol).
pub fn run(config: &ExperimentConfig, opts: &DeepOptions) -> Result<DeepReport> {
    if opts.runs == 0 {
        return Err(ExperimentError::invalid("runs", "must be > 0"));
    }
    if opts.episodes == 0 {
        return Err(ExperimentError::invalid("episodes", "must be > 0"));
    }
    if opts.eval_samples == 0 {
        return Err(ExperimentError::invalid("eval_samples", "must be > 0"));
    }
    // Both keep one outcome per episode, as an evaluation does: the same bound.
    crate::config::check_episode_count("episodes", opts.episodes)?;
    crate::config::check_episode_count("eval_samples", opts.eval_samples)?;
    // Validate the hyperparameters once, before any run starts.
    match opts.method {
        DeepMethod::Dql => drop(opts.dqn.clone().check()?),
        DeepMethod::Pg => drop(opts.pg.clone().check()?),
    }
    let params = full_state_params(&config.env)?;
    let durations = duration_grid(opts.durations, params.action_low, params.action_high)?;
    let env_config = params.check()?;
    let delta = config.env.delta;
    let eval_episodes = if delta > 0.0 { opts.eval_samples } else { 1 };
    let eval_seeds: Vec<u64> = (0..eval_episodes)
        .map(|i| eval_seed(config.eval.seed, i))
        .collect();
    // Do nothing: duration 0 at every step (applied directly, whether or not 0 is in the set).
    let do_nothing = {
        let mut env = qenv::ControlEnv::new(env_config.clone())?;
        let mut total = 0.0;
        for &s in &eval_seeds {
            env.reset(s)?;
            while !env.is_done() {
                env.step(&[0.0])?;
            }
            total += env.privileged().headline().unwrap_or(f64::NAN);
        }
        total / eval_seeds.len() as f64
    };
    let outcomes = (0..opts.runs)
        .into_par_iter()
        .map(|r| one_run(&env_config, &durations, opts, &eval_seeds, r))
        .collect::<Result<Vec<_>>>()?;
    let values: Vec<f64> = outcomes.iter().map(|o| o.value).collect();
    let (mean, std) = rl_core::mean_std(&values);
    let recent: Vec<f64> = outcomes.iter().map(|o| o.best_recent_fidelity).collect();
    let (best_recent_mean, best_recent_std) = rl_core::mean_std(&recent);
    Ok(DeepReport {
        method: opts.method.name().to_owned(),
        runs: opts.runs,
        episodes: opts.episodes,
        eval_delta: delta,
        eval_episodes,
        mean,
        std,
        best: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        worst: values.iter().copied().fold(f64::INFINITY, f64::min),
        do_nothing,
        best_recent_mean,
        best_recent_std,
        duration_set: durations,
        observables: pauli_labels(env_config.n_qubits())?,
        options: opts.clone(),
        outcomes,
    })
}
