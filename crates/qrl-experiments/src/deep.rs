//! The deep-RL baselines of the paper's Tables 1-2, "Deep Q Learning" and "Policy
//! Gradient" (after Zhang et al., npj Quantum Inf. 5, 85 (2019)): [`drl`]'s DQN and
//! REINFORCE with **full-state** observations and a **discrete set of durations**, on the
//! problem a preset describes.
//!
//! # The environment ([`FullStateEnv`])
//!
//! The preset's control environment (same Hamiltonians, initial and target states, `2p`
//! steps, perturbation `d` drawn afresh per episode) with three changes:
//!
//! * **Observation**: every non-identity Pauli expectation, the whole generalised Bloch
//!   vector of eq. 6 (`<X>, <Y>, <Z>` for 1 qubit; the 15 `<P1 P2>` for 2 qubits, see
//!   [`pauli_labels`]), computed exactly, followed by two clock features: the fraction
//!   `t / 2p` of steps done and `+1` when the next step applies `H0` (odd `t + 1`), `-1`
//!   when it applies `H1`. For a pure state the Bloch vector determines the state up to a
//!   global phase, and the clock makes the problem Markov (the alternation `H0, H1, ...`
//!   and the horizon are part of the state). Length `4^N - 1 + 2`.
//! * **Action**: an index into a fixed, evenly spaced set of durations
//!   ([`duration_grid`]); the default is 21 values `-5, -4.5, ..., 4.5, 5` (step 0.5) over
//!   the paper's bounds `[-5, 5]`. Index `k` applies `a_t = durations[k]`.
//! * **Reward**: the preset's state-transfer reward
//!   `r_t = sigma (|o_t - o*| - |o_{t+1} - o*|)` (qenv's [`qenv::StateTransferReward`],
//!   same `sigma`: 10 for 1 qubit, 3.5 for 2) evaluated on the full Bloch vector `o` (the
//!   clock is not part of it). For pure states `|o - o*|^2 = 2^{N+1} (1 - F)` with
//!   `F = |<psi|psi_f>|^2`, so
//!
//!   ```text
//!   r_t = sigma sqrt(2^{N+1}) (sqrt(1 - F_t) - sqrt(1 - F_{t+1}))
//!   ```
//!
//!   and the undiscounted return telescopes to
//!   `sigma sqrt(2^{N+1}) (sqrt(1 - F_0) - sqrt(1 - F_T))`, a monotone function of the final
//!   fidelity: maximising the return is maximising `F_T`.
//!
//!   Or, with [`RewardProtocol::Zhang2019`], the reward and stopping rule of Zhang et al.'s
//!   multi-qubit scripts, where the paper's DQL and PG rows come from: after step `t`
//!   (0-based), `r_t = 0.95^t * 10 F_{t+1}` while `F_{t+1} < 0.999`, and
//!   `r_t = 0.95^t * 2500` once `F_{t+1} >= 0.999`, which **ends the episode** there; the
//!   fidelity an episode reports is then the one where it stopped.
//!   [`RewardProtocol::Zhang2019SingleQubit`] is their 1-qubit scripts' rule instead:
//!   `r_t = 10 [F_{t+1} > 0.5] + 100 [F_{t+1} > 0.9] + 5000 [F_{t+1} > 0.99]`
//!   (undiscounted; the terms add up), and the episode ends at the first step with
//!   `F_{t+1} > 0.99`.
//!
//! # The protocol ([`run`])
//!
//! Each of `runs` runs trains a fresh agent from its own seed for `episodes` episodes and
//! is scored by the final fidelity `F_T` of its deterministic policy (DQN: greedy in `Q`;
//! REINFORCE: the most likely action). At `d = 0` the environment is deterministic and one
//! episode scores a run; at `d > 0` the score is the mean over `eval_samples` episodes with
//! fresh perturbations, reset with the same seeds as [`crate::eval::evaluate`]
//! (`splitmix64(eval.seed ^ splitmix64(i))`), so the comparison with the other methods uses
//! common random numbers. The report gives the mean, population standard deviation, best
//! and worst over runs (a row of Tables 1-2), beside the do-nothing fidelity (all durations
//! 0) on the same episodes, and Zhang et al.'s score ([`DeepRun::best_recent_fidelity`]:
//! the best final fidelity among the last 10 % of the training episodes, sampled actions
//! included; their scripts take the best of the last 10 of 500). Runs are spread over
//! threads (rayon) but each depends only on its seed.

use drl::DiscreteEnv;
use qenv::{ControlEnv, Env};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::{EnvPreset, EnvSection, ExperimentConfig};
use crate::envs;
use crate::error::{ExperimentError, Result};
use rl_core::splitmix64;

/// Default number of durations in the action set: 21, i.e. `-5, -4.5, ..., 5`.
pub const DEFAULT_DURATIONS: usize = 21;

/// Largest qubit count with full-state observations (`4^4 - 1 = 255` expectations).
pub const MAX_FULL_STATE_QUBITS: usize = 4;

/// The reward (and stopping rule) of the full-state task.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardProtocol {
    /// The preset's state-transfer reward on the full Bloch vector, which telescopes to a
    /// monotone function of the final fidelity; every episode lasts `2p` steps. The default.
    #[default]
    Telescoping,
    /// Zhang et al. (2019)'s: `0.95^t * 10 F` per step, or `0.95^t * 2500` instead once
    /// `F >= 0.999`, which ends the episode (see the [module docs](self)).
    Zhang2019,
    /// Zhang et al. (2019)'s 1-qubit scripts': `10 [F > 0.5] + 100 [F > 0.9] +
    /// 5000 [F > 0.99]` per step; the episode ends once `F > 0.99` (see the
    /// [module docs](self)).
    Zhang2019SingleQubit,
}

/// [`RewardProtocol::Zhang2019`]'s fidelity threshold, which ends an episode.
pub const ZHANG_THRESHOLD: f64 = 0.999;

/// [`RewardProtocol::Zhang2019SingleQubit`]'s thresholds and the reward each adds when
/// the fidelity after a step exceeds it (strictly); the last one also ends the episode.
pub const ZHANG_SINGLE_QUBIT_STEPS: [(f64, f64); 3] = [(0.5, 10.0), (0.9, 100.0), (0.99, 5000.0)];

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

/// Every non-identity Pauli string on `n` qubits as a dense label (qubit 1 leftmost),
/// in base-4 order of the letters `I, X, Y, Z` with the last qubit fastest: for `n = 1`
/// `X, Y, Z`; for `n = 2` `IX, IY, IZ, XI, XX, ..., ZZ` (15). `4^n - 1` labels.
///
/// # Errors
/// [`ExperimentError::InvalidValue`] for `n = 0` or `n >` [`MAX_FULL_STATE_QUBITS`] (the
/// list grows as `4^n`).
pub fn pauli_labels(n: usize) -> Result<Vec<String>> {
    const LETTERS: [char; 4] = ['I', 'X', 'Y', 'Z'];
    if n == 0 || n > MAX_FULL_STATE_QUBITS {
        return Err(ExperimentError::invalid(
            "env.n_qubits",
            format!(
                "full-state observations have 4^N - 1 entries; 1 to {MAX_FULL_STATE_QUBITS} qubits, got {n}"
            ),
        ));
    }
    let total = 4usize.pow(n as u32);
    Ok((1..total)
        .map(|mut k| {
            let mut label = vec!['I'; n];
            for slot in label.iter_mut().rev() {
                *slot = LETTERS[k % 4];
                k /= 4;
            }
            label.into_iter().collect()
        })
        .collect())
}

/// `count >= 2` evenly spaced durations from `low` to `high` (both included, finite,
/// `low < high`). `duration_grid(21, -5.0, 5.0)` is `-5, -4.5, ..., 5`.
pub fn duration_grid(count: usize, low: f64, high: f64) -> Result<Vec<f64>> {
    if count < 2 {
        return Err(ExperimentError::invalid(
            "durations",
            format!("need at least 2 durations, got {count}"),
        ));
    }
    if !(low.is_finite() && high.is_finite() && low < high) {
        return Err(ExperimentError::invalid(
            "durations",
            format!("bounds must be finite with low < high, got [{low}, {high}]"),
        ));
    }
    let step = (high - low) / (count - 1) as f64;
    Ok((0..count)
        .map(|k| {
            if k + 1 == count {
                high
            } else {
                low + step * k as f64
            }
        })
        .collect())
}

/// The environment parameters of the full-state task a section describes: the preset's
/// (with the section's overrides), observing every Pauli expectation exactly.
///
/// Only state-transfer presets with at most [`MAX_FULL_STATE_QUBITS`] qubits and one fixed
/// initial/target pair qualify; finite-shot, goal-conditioned and masked settings are
/// rejected, since the tables' baselines see the exact state.
pub fn full_state_params(section: &EnvSection) -> Result<qenv::EnvParams> {
    if section.preset == EnvPreset::Qaoa {
        return Err(ExperimentError::invalid(
            "env.preset",
            "the deep-RL baselines need a state-transfer task (the QAOA task has no target)",
        ));
    }
    if section.random_states {
        return Err(ExperimentError::invalid(
            "env.random_states",
            "the deep-RL baselines learn one fixed initial/target pair",
        ));
    }
    if section.shots.is_some() || section.goal_conditioned {
        return Err(ExperimentError::invalid(
            if section.shots.is_some() {
                "env.shots"
            } else {
                "env.goal_conditioned"
            },
            "the deep-RL baselines observe the exact full state",
        ));
    }
    let mut params = envs::env_params(section)?;
    params.observation = qenv::ObservationParams::exact(&pauli_labels(params.n_qubits)?);
    Ok(params)
}

/// A qenv control environment seen with full-state observations and a discrete set of
/// durations (see the [module docs](self)).
#[derive(Debug)]
pub struct FullStateEnv {
    env: ControlEnv,
    durations: Vec<f64>,
    reward_scale: f64,
    protocol: RewardProtocol,
    horizon: usize,
    obs_dim: usize,
    /// Final fidelity of every episode finished since the last
    /// [`FullStateEnv::take_episode_fidelities`] (privileged; the agent never sees it).
    episode_fidelities: Vec<f64>,
}

impl FullStateEnv {
    /// Wraps an environment built from `config`. `config` must observe every Pauli
    /// expectation ([`full_state_params`]) and have a target; every duration must be finite
    /// and inside the action bounds.
    pub fn new(config: qenv::EnvConfig, durations: Vec<f64>) -> Result<Self> {
        let n = config.n_qubits();
        let expected = 4usize.pow(n as u32) - 1;
        if config.observation().len() != expected || config.params().observation.goal_conditioned {
            return Err(ExperimentError::invalid(
                "env.observables",
                format!("full-state observations need all {expected} Pauli expectations"),
            ));
        }
        if config.params().target.is_none() {
            return Err(ExperimentError::invalid(
                "env.preset",
                "the full-state task needs a target state",
            ));
        }
        if durations.is_empty() {
            return Err(ExperimentError::invalid("durations", "the set is empty"));
        }
        let (low, high) = (config.params().action_low, config.params().action_high);
        if let Some(bad) = durations
            .iter()
            .find(|a| !(a.is_finite() && **a >= low && **a <= high))
        {
            return Err(ExperimentError::invalid(
                "durations",
                format!("{bad} is not a finite duration in the action bounds [{low}, {high}]"),
            ));
        }
        let horizon = config.horizon();
        Ok(Self {
            env: ControlEnv::new(config)?,
            durations,
            reward_scale: 1.0,
            protocol: RewardProtocol::Telescoping,
            horizon,
            obs_dim: expected + 2,
            episode_fidelities: Vec::new(),
        })
    }

    /// Multiplies every reward by `scale` (finite, `> 0`; 1 by default) before the agent
    /// sees it.
    pub fn with_reward_scale(mut self, scale: f64) -> Result<Self> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(ExperimentError::invalid(
                "reward_scale",
                format!("must be finite and > 0, got {scale}"),
            ));
        }
        self.reward_scale = scale;
        Ok(self)
    }

    /// Uses `protocol`'s reward and stopping rule ([`RewardProtocol::Telescoping`] by
    /// default).
    pub fn with_reward_protocol(mut self, protocol: RewardProtocol) -> Self {
        self.protocol = protocol;
        self
    }

    /// The duration set: action `k` applies `durations()[k]`.
    pub fn durations(&self) -> &[f64] {
        &self.durations
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &ControlEnv {
        &self.env
    }

    /// **Privileged:** the fidelity of the current state with the target (evaluation only).
    pub fn fidelity(&self) -> Option<f64> {
        self.env.privileged().fidelity
    }

    /// **Privileged:** the final fidelity of every episode finished since the last call, in
    /// order (for reporting only, e.g. Zhang et al.'s best fidelity of the last training
    /// episodes), and forgets them.
    pub fn take_episode_fidelities(&mut self) -> Vec<f64> {
        std::mem::take(&mut self.episode_fidelities)
    }

    fn with_clock(&self, mut obs: Vec<f32>) -> Vec<f32> {
        let t = self.env.t();
        obs.push(t as f32 / self.horizon as f32);
        // Step t + 1 applies H0 when it is odd (eq. 7).
        obs.push(if (t + 1) % 2 == 1 { 1.0 } else { -1.0 });
        obs
    }
}

impl DiscreteEnv for FullStateEnv {
    type Error = ExperimentError;

    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn n_actions(&self) -> usize {
        self.durations.len()
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        let obs = self.env.reset(seed)?;
        Ok(self.with_clock(obs))
    }

    fn step(&mut self, action: usize) -> Result<drl::DiscreteStep> {
        let Some(&a) = self.durations.get(action) else {
            return Err(ExperimentError::invalid(
                "action",
                format!(
                    "index {action} is not below the {} durations",
                    self.durations.len()
                ),
            ));
        };
        let t = self.env.t();
        let step = self.env.step(&[a])?;
        // `new` refused configs without a target, so every state has a fidelity; it is
        // computed only where the protocol or the episode's end needs it.
        let fidelity = |env: &Self| env.fidelity().unwrap_or(0.0);
        let (reward, stop) = match self.protocol {
            RewardProtocol::Telescoping => (step.reward, false),
            RewardProtocol::Zhang2019 => {
                let discount = 0.95f64.powi(t as i32);
                let f = fidelity(self);
                if f >= ZHANG_THRESHOLD {
                    (discount * 2500.0, true)
                } else {
                    (discount * 10.0 * f, false)
                }
            }
            RewardProtocol::Zhang2019SingleQubit => {
                let f = fidelity(self);
                let reward = ZHANG_SINGLE_QUBIT_STEPS
                    .iter()
                    .filter(|(threshold, _)| f > *threshold)
                    .map(|(_, pay)| pay)
                    .sum();
                let (last, _) = ZHANG_SINGLE_QUBIT_STEPS[ZHANG_SINGLE_QUBIT_STEPS.len() - 1];
                (reward, f > last)
            }
        };
        let done = stop || step.terminated || step.truncated;
        if done {
            let f = fidelity(self);
            self.episode_fidelities.push(f);
        }
        Ok(drl::DiscreteStep {
            observation: self.with_clock(step.observation),
            reward: self.reward_scale * reward,
            done,
        })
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
        eps_decay_steps: episodes * horizon / 2,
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
    splitmix64(seed ^ splitmix64(i as u64))
}

/// Mean final fidelity of `policy` over the evaluation episodes, and the durations of the
/// first one.
fn score<P>(env: &mut FullStateEnv, seeds: &[u64], mut policy: P) -> Result<(f64, Vec<f64>)>
where
    P: FnMut(&[f32]) -> drl::Result<usize>,
{
    let mut total = 0.0;
    let mut first = Vec::new();
    let max_steps = env.horizon;
    for (i, &seed) in seeds.iter().enumerate() {
        let ep = drl::rollout(env, seed, max_steps, &mut policy)?;
        total += env.fidelity().ok_or_else(|| {
            ExperimentError::invalid("env.preset", "the task reports no fidelity")
        })?;
        if i == 0 {
            first = ep.actions.iter().map(|&k| env.durations[k]).collect();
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
/// [module docs](self) for the protocol).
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
        let mut env = ControlEnv::new(env_config.clone())?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::presets;

    #[test]
    fn pauli_labels_cover_the_bloch_vector() {
        assert_eq!(pauli_labels(1).unwrap(), vec!["X", "Y", "Z"]);
        let two = pauli_labels(2).unwrap();
        assert_eq!(two.len(), 15);
        assert_eq!(two[0], "IX");
        assert_eq!(two[3], "XI");
        assert_eq!(two[14], "ZZ");
        assert_eq!(pauli_labels(3).unwrap().len(), 63);
        for n in [0, MAX_FULL_STATE_QUBITS + 1, 32, usize::MAX] {
            let e = pauli_labels(n).unwrap_err();
            assert!(e.to_string().contains("env.n_qubits"), "{n}: {e}");
        }
    }

    #[test]
    fn duration_grid_is_the_documented_set() {
        let g = duration_grid(21, -5.0, 5.0).unwrap();
        assert_eq!(g.len(), 21);
        assert_eq!((g[0], g[10], g[20]), (-5.0, 0.0, 5.0));
        for w in g.windows(2) {
            assert!((w[1] - w[0] - 0.5).abs() < 1e-12);
        }
        assert!(duration_grid(1, -5.0, 5.0).is_err());
        assert!(duration_grid(3, 5.0, -5.0).is_err());
        assert!(duration_grid(3, f64::NAN, 5.0).is_err());
    }

    fn env_for(preset: &str) -> FullStateEnv {
        let cfg = presets::load(preset, &[]).unwrap();
        let params = full_state_params(&cfg.env).unwrap();
        let grid = duration_grid(21, -5.0, 5.0).unwrap();
        FullStateEnv::new(params.check().unwrap(), grid).unwrap()
    }

    #[test]
    fn observation_is_the_bloch_vector_and_a_clock() {
        let mut env = env_for("single_qubit_d0");
        assert_eq!((env.obs_dim(), env.n_actions()), (5, 21));
        // |0>: <X> = <Y> = 0, <Z> = 1; no step done, the next applies H0.
        let o = env.reset(0).unwrap();
        assert_eq!(o, vec![0.0, 0.0, 1.0, 0.0, 1.0]);
        let s = env.step(12).unwrap();
        assert_eq!(&s.observation[3..], &[0.05, -1.0]);
        let bloch: f32 = s.observation[..3].iter().map(|x| x * x).sum();
        assert!((bloch - 1.0).abs() < 1e-5, "pure state: |b| = 1");
        assert!(env.step(21).is_err());
        let mut two = env_for("two_qubit_d0");
        assert_eq!(two.obs_dim(), 17);
        assert_eq!(two.reset(0).unwrap().len(), 17);
    }

    #[test]
    fn the_duration_grid_can_reach_the_targets() {
        // Sequences found by a beam search (width 400, ranked by fidelity after each step)
        // over the 21 durations; the remaining steps apply duration 0. They show that the
        // discrete action set can reach F > 0.9999 on both tasks.
        let cases: [(&str, &[f64], f64); 2] = [
            (
                "single_qubit_d0",
                &[-4.5, 4.0, -3.5, -2.0, 4.5, 1.5, -4.5, 0.0, -3.0, 0.0, 1.5],
                0.99999,
            ),
            ("two_qubit_d0", &[-3.0, 1.0, 3.0, 4.5, 0.0, 1.5], 0.99995),
        ];
        for (preset, seq, at_least) in cases {
            let mut env = env_for(preset);
            env.reset(0).unwrap();
            let index = |d: f64| env.durations().iter().position(|&x| x == d).unwrap();
            let actions: Vec<usize> = (0..20)
                .map(|t| index(seq.get(t).copied().unwrap_or(0.0)))
                .collect();
            for a in actions {
                env.step(a).unwrap();
            }
            let f = env.fidelity().unwrap();
            assert!(f > at_least, "{preset}: {f}");
            // The episode's final fidelity was recorded once, at its end.
            assert_eq!(env.take_episode_fidelities(), vec![f]);
            assert!(env.take_episode_fidelities().is_empty());
        }
    }

    #[test]
    fn zhang_single_qubit_protocol_pays_thresholds_and_stops_above_0_99() {
        // The 1-qubit beam-search sequence above passes F = 0.5, 0.9 and 0.99 on its way to
        // F > 0.99999; each step pays the sum of the thresholds its fidelity exceeds, the
        // first above 0.99 pays 5110 and ends the episode.
        let mut env =
            env_for("single_qubit_d0").with_reward_protocol(RewardProtocol::Zhang2019SingleQubit);
        env.reset(0).unwrap();
        let index = |env: &FullStateEnv, d: f64| env.durations().iter().position(|&x| x == d);
        let seq = [-4.5, 4.0, -3.5, -2.0, 4.5, 1.5, -4.5, 0.0, -3.0, 0.0, 1.5];
        let (mut stopped, mut paid_middle) = (None, false);
        for (t, d) in seq.into_iter().enumerate() {
            let s = env.step(index(&env, d).unwrap()).unwrap();
            let f = env.fidelity().unwrap();
            let expected = match f {
                f if f > 0.99 => 5110.0,
                f if f > 0.9 => 110.0,
                f if f > 0.5 => 10.0,
                _ => 0.0,
            };
            paid_middle |= expected == 10.0 || expected == 110.0;
            assert_eq!(s.reward, expected, "t = {t}: F = {f}");
            assert_eq!(s.done, f > 0.99, "t = {t}: F = {f}");
            if s.done {
                stopped = Some(f);
                break;
            }
        }
        let f = stopped.expect("the sequence passes F = 0.99");
        assert!(paid_middle, "some step paid a lower threshold only");
        assert_eq!(env.take_episode_fidelities(), vec![f]);
        // Doing nothing keeps F = 1/3, below every threshold: no reward, all 20 steps.
        env.reset(0).unwrap();
        for t in 0..20 {
            let s = env.step(index(&env, 0.0).unwrap()).unwrap();
            assert_eq!((s.reward, s.done), (0.0, t == 19));
        }
        assert!((env.fidelity().unwrap() - 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn zhang_protocol_pays_fidelity_and_stops_at_the_threshold() {
        // The beam-search sequence of the test above reaches F > 0.99995 in six steps on two
        // qubits; under Zhang et al.'s rule the episode ends at the first step with
        // F >= 0.999, paying 0.95^t 2500 there and 0.95^t 10 F before.
        let mut env = env_for("two_qubit_d0").with_reward_protocol(RewardProtocol::Zhang2019);
        env.reset(0).unwrap();
        let index = |env: &FullStateEnv, d: f64| env.durations().iter().position(|&x| x == d);
        let mut stopped_at = None;
        for (t, d) in [-3.0, 1.0, 3.0, 4.5, 0.0, 1.5].into_iter().enumerate() {
            let s = env.step(index(&env, d).unwrap()).unwrap();
            let f = env.fidelity().unwrap();
            let discount = 0.95f64.powi(t as i32);
            if f >= ZHANG_THRESHOLD {
                assert!((s.reward - discount * 2500.0).abs() < 1e-9);
                assert!(s.done);
                stopped_at = Some(t);
                break;
            }
            assert!((s.reward - discount * 10.0 * f).abs() < 1e-9, "t = {t}");
            assert!(!s.done, "t = {t}: F = {f}");
        }
        assert!(stopped_at.is_some(), "the sequence passes the threshold");
        let recorded = env.take_episode_fidelities();
        assert_eq!(recorded.len(), 1);
        assert!(recorded[0] >= ZHANG_THRESHOLD);
        // Doing nothing never reaches it: 20 steps of 10 F = 10 * 0.98507, discounted.
        env.reset(0).unwrap();
        let mut total = 0.0;
        for t in 0..20 {
            let s = env.step(index(&env, 0.0).unwrap()).unwrap();
            total += s.reward;
            assert_eq!(s.done, t == 19);
        }
        let expected: f64 = (0..20).map(|t| 0.95f64.powi(t) * 10.0 * 0.985_071).sum();
        assert!((total - expected).abs() < 1e-4, "{total} vs {expected}");
    }

    #[test]
    fn every_finished_episode_records_its_final_fidelity() {
        // Doing nothing (duration 0 = index 10) keeps |0>: F = 1/3 against eq. 8's target;
        // an unfinished episode records nothing.
        let mut env = env_for("single_qubit_d0");
        for _ in 0..2 {
            env.reset(1).unwrap();
            for _ in 0..20 {
                env.step(10).unwrap();
            }
        }
        env.reset(2).unwrap();
        env.step(3).unwrap();
        let f = env.take_episode_fidelities();
        assert_eq!(f.len(), 2);
        assert!(f.iter().all(|x| (x - 1.0 / 3.0).abs() < 1e-9), "{f:?}");
    }

    #[test]
    fn reward_telescopes_to_the_final_fidelity() {
        // r_t = sigma sqrt(2^{N+1}) (sqrt(1 - F_t) - sqrt(1 - F_{t+1})) for pure states.
        for (preset, sigma, n) in [("single_qubit_d0", 10.0, 1), ("two_qubit_d0", 3.5, 2)] {
            let mut env = env_for(preset);
            env.reset(3).unwrap();
            let c = sigma * 2f64.powi(n + 1).sqrt();
            let mut f_before = env.fidelity().unwrap();
            for k in [3usize, 17, 8, 12, 0, 20] {
                let s = env.step(k).unwrap();
                let f_after = env.fidelity().unwrap();
                let expected = c * ((1.0 - f_before).sqrt() - (1.0 - f_after).sqrt());
                assert!(
                    (s.reward - expected).abs() < 1e-9,
                    "{preset}: {} vs {expected}",
                    s.reward
                );
                f_before = f_after;
            }
        }
    }

    /// A small budget: one 1-qubit run of each method in about a second (dev profile).
    fn tiny(method: DeepMethod, cfg: &ExperimentConfig, runs: usize) -> DeepOptions {
        let episodes = match method {
            DeepMethod::Dql => 150,
            DeepMethod::Pg => 3_000,
        };
        let mut o = DeepOptions::new(method, &cfg.env, Some(episodes));
        o.runs = runs;
        o
    }

    #[test]
    fn both_methods_beat_doing_nothing_on_one_qubit_deterministically() {
        let cfg = presets::load("single_qubit_d0", &[]).unwrap();
        for method in [DeepMethod::Dql, DeepMethod::Pg] {
            let opts = tiny(method, &cfg, 2);
            let a = run(&cfg, &opts).unwrap();
            // Doing nothing leaves |0>: F = |<0|psi_f>|^2 = 1/3 for psi_f of eq. 8.
            assert!((a.do_nothing - 1.0 / 3.0).abs() < 1e-12, "{}", a.do_nothing);
            assert_eq!((a.runs, a.eval_episodes, a.outcomes.len()), (2, 1, 2));
            assert!(
                a.mean > 0.9,
                "{}: {} runs, mean {}",
                a.method,
                a.runs,
                a.mean
            );
            assert!(a.worst > 1.0 / 3.0, "{}: worst {}", a.method, a.worst);
            let (m, sd) = rl_core::mean_std(&[a.outcomes[0].value, a.outcomes[1].value]);
            assert_eq!((a.mean, a.std), (m, sd));
            assert_ne!(a.outcomes[0].seed, a.outcomes[1].seed);
            for o in &a.outcomes {
                assert_eq!(o.durations.len(), 20);
                assert!(o.durations.iter().all(|d| a.duration_set.contains(d)));
            }
            // The runs depend on their seeds only, not on the thread count (checked on a
            // shorter budget).
            let mut short = opts.clone();
            short.episodes /= 5;
            let a = run(&cfg, &short).unwrap();
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap();
            let b = pool.install(|| run(&cfg, &short)).unwrap();
            assert_eq!(a, b, "{}", a.method);
        }
    }

    #[test]
    fn two_qubit_do_nothing_and_perturbed_scoring() {
        // Doing nothing on the 2-qubit task keeps |++>; its fidelity with the ground state
        // of -z1 z2 / 2 - x1 - x2 (eq. 15-17) is 1/2 + 2/sqrt(17) = 0.985071 (the ground
        // state lies in span{|++>, |-->}, where H = [[-2, -1/2], [-1/2, 2]]).
        let cfg = presets::load("two_qubit_d0", &[]).unwrap();
        let mut opts = tiny(DeepMethod::Pg, &cfg, 1);
        opts.episodes = 32;
        let r = run(&cfg, &opts).unwrap();
        assert!(
            (r.do_nothing - (0.5 + 2.0 / 17f64.sqrt())).abs() < 1e-9,
            "{}",
            r.do_nothing
        );
        assert_eq!(r.observables.len(), 15);
        // At d > 0 each run is scored on eval_samples fresh perturbations.
        let cfg = presets::load("single_qubit_d0.1", &[]).unwrap();
        let mut opts = tiny(DeepMethod::Dql, &cfg, 1);
        opts.episodes = 20;
        opts.eval_samples = 5;
        let r = run(&cfg, &opts).unwrap();
        assert_eq!((r.eval_episodes, r.eval_delta), (5, 0.1));
        assert!((0.0..=1.0).contains(&r.mean));
    }

    #[test]
    fn hyperparameter_overrides_are_typed() {
        let base = drl::DqnParams::default();
        let p = apply_params(
            &base,
            &["lr=3e-4".into(), "hidden=[8, 8]".into(), "loss=mse".into()],
        )
        .unwrap();
        assert_eq!(p.lr, 3e-4);
        assert_eq!(p.hidden, vec![8, 8]);
        assert_eq!(p.loss, drl::QLoss::Mse);
        assert_eq!(apply_params(&base, &[]).unwrap(), base);
        let e = apply_params(&base, &["learning_rate=1".into()]).unwrap_err();
        assert!(e.to_string().contains("learning_rate"), "{e}");
        let e = apply_params(
            &drl::ReinforceParams::default(),
            &["baseline=median".into()],
        )
        .unwrap_err();
        assert!(e.to_string().contains("median"), "{e}");
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let load = |p: &str, set: &[&str]| presets::load_with(p, set).unwrap();
        let invalid_key = |r: Result<qenv::EnvParams>| match r {
            Err(ExperimentError::InvalidValue { key, .. }) => key,
            other => panic!("expected an invalid value, got {other:?}"),
        };
        assert_eq!(
            invalid_key(full_state_params(&load("qaoa6", &[]).env)),
            "env.preset"
        );
        assert_eq!(
            invalid_key(full_state_params(
                &load("single_qubit_d0.1_random_states", &[]).env
            )),
            "env.random_states"
        );
        assert_eq!(
            invalid_key(full_state_params(
                &load("single_qubit_d0", &["env.shots=100"]).env
            )),
            "env.shots"
        );
        let params = full_state_params(&load("single_qubit_d0", &[]).env).unwrap();
        let config = params.check().unwrap();
        let e = FullStateEnv::new(config.clone(), vec![0.0, 6.0]).unwrap_err();
        assert!(e.to_string().contains("action bounds"), "{e}");
        assert!(FullStateEnv::new(config.clone(), vec![]).is_err());
        let partial = envs::env_config(&load("single_qubit_d0", &[]).env).unwrap();
        assert!(FullStateEnv::new(partial, vec![0.0]).is_err());
        let cfg = load("single_qubit_d0", &[]);
        let mut opts = DeepOptions::new(DeepMethod::Dql, &cfg.env, None);
        opts.runs = 0;
        assert!(run(&cfg, &opts).is_err());
        opts.runs = 1;
        opts.durations = 1;
        assert!(run(&cfg, &opts).is_err());
        opts.durations = 21;
        opts.reward_scale = 0.0;
        assert!(run(&cfg, &opts).is_err());
        opts.reward_scale = 1.0;
        opts.dqn.lr = -1.0;
        assert!(matches!(
            run(&cfg, &opts),
            Err(ExperimentError::Drl(drl::DrlError::InvalidParameter {
                field: "lr",
                ..
            }))
        ));
    }
}
