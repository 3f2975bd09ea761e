//! The environment adapter: the paper's control problems as a [`drl::DiscreteEnv`] with
//! full-state observations and a grid of durations.

use drl::DiscreteEnv;
use qenv::{ControlEnv, Env};
use serde::{Deserialize, Serialize};

use crate::config::{EnvPreset, EnvSection};
use crate::envs;
use crate::error::{ExperimentError, Result};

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
    /// `F >= 0.999`, which ends the episode (see the [module docs](crate::deep)).
    Zhang2019,
    /// Zhang et al. (2019)'s 1-qubit scripts': `10 [F > 0.5] + 100 [F > 0.9] +
    /// 5000 [F > 0.99]` per step; the episode ends once `F > 0.99` (see the
    /// [module docs](crate::deep)).
    Zhang2019SingleQubit,
}

/// [`RewardProtocol::Zhang2019`]'s fidelity threshold, which ends an episode.
pub const ZHANG_THRESHOLD: f64 = 0.999;

/// [`RewardProtocol::Zhang2019SingleQubit`]'s thresholds and the reward each adds when
/// the fidelity after a step exceeds it (strictly); the last one also ends the episode.
pub const ZHANG_SINGLE_QUBIT_STEPS: [(f64, f64); 3] = [(0.5, 10.0), (0.9, 100.0), (0.99, 5000.0)];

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

/// The largest duration set: one Q-network output or policy logit per duration.
pub const MAX_DURATIONS: usize = 100_000;

/// `count >= 2` evenly spaced durations from `low` to `high` (both included, finite,
/// `low < high`). `duration_grid(21, -5.0, 5.0)` is `-5, -4.5, ..., 5`.
pub fn duration_grid(count: usize, low: f64, high: f64) -> Result<Vec<f64>> {
    if count > MAX_DURATIONS {
        return Err(ExperimentError::invalid(
            "durations",
            format!("{count} is above the limit of {MAX_DURATIONS} (one network output each)"),
        ));
    }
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
/// durations (see the [module docs](crate::deep)).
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

    /// Steps per episode (the environment's horizon; episodes may stop earlier).
    pub fn horizon(&self) -> usize {
        self.horizon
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
