//! Policies of every method: an open-loop sequence, a linear feedback law, the TD3 actor;
//! written to and read from a run directory, evaluated through the environment.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{ExperimentError, Result};
use crate::fsio::{self, RunPaths};
use crate::run::EvalSummary;

/// An open-loop sequence as a policy: step `t` plays `durations[t]` whatever it sees.
#[derive(Clone, Debug, PartialEq)]
pub struct SequencePolicy {
    durations: Vec<f32>,
    obs_dim: usize,
}

impl SequencePolicy {
    /// The sequence `durations` for an environment with observations of `obs_dim` numbers.
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] naming `durations` when it is empty or holds a
    /// non-finite value.
    pub fn new(durations: &[f64], obs_dim: usize) -> Result<Self> {
        if durations.is_empty() || durations.iter().any(|d| !d.is_finite()) {
            return Err(ExperimentError::invalid(
                "durations",
                "an open-loop sequence needs one finite duration per step",
            ));
        }
        Ok(Self {
            durations: durations.iter().map(|&d| d as f32).collect(),
            obs_dim,
        })
    }
}

impl rl_core::Policy for SequencePolicy {
    /// Steps taken so far.
    type Memory = usize;
    type Error = std::convert::Infallible;

    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    fn act_dim(&self) -> usize {
        1
    }

    fn new_memory(&self) -> usize {
        0
    }

    fn remember(
        &self,
        memory: &mut usize,
        _obs: &[f32],
        _action: &[f32],
    ) -> std::result::Result<(), Self::Error> {
        *memory += 1;
        Ok(())
    }

    fn act_batch(
        &mut self,
        obs: &[&[f32]],
        memories: &[&usize],
    ) -> std::result::Result<Vec<Vec<f32>>, Self::Error> {
        // An episode never outlasts the sequence (its length is the horizon, checked when
        // the policy meets the environment); the last duration guards a longer one.
        let last = self.durations.len() - 1;
        Ok(memories
            .iter()
            .take(obs.len())
            .map(|&&t| vec![self.durations[t.min(last)]])
            .collect())
    }
}

/// The `policy.json` of a run directory of a one-shot method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum PolicyRecord {
    /// An open-loop sequence of durations (GRAPE, robust GRAPE).
    Sequence {
        /// One duration per step.
        durations: Vec<f64>,
    },
    /// linear-pg's causal linear law.
    LinearPg {
        /// The law.
        law: linear_pg::LinearPolicy,
    },
    /// Feedback GRAPE's causal linear law.
    FeedbackGrape {
        /// The law.
        law: qcontrol::LinearFeedback,
    },
}

impl PolicyRecord {
    /// The `policy.json` of the run in `run_dir`.
    ///
    /// # Errors
    /// [`ExperimentError::Malformed`] naming the file when it is not a policy record; its
    /// IO error.
    pub fn read(run_dir: &Path) -> Result<Self> {
        let path = RunPaths::new(run_dir).policy_json();
        serde_json::from_str(&fsio::read_to_string(&path)?).map_err(|e| {
            ExperimentError::Malformed {
                path: path.clone(),
                message: e.to_string(),
            }
        })
    }
}

/// A run directory's policy, whatever the method.
pub enum LoadedPolicy {
    /// TD3's actor (`policy.safetensors`).
    Td3(Box<td3::Policy>),
    /// An open-loop sequence.
    Sequence(SequencePolicy),
    /// linear-pg's law.
    LinearPg(Box<linear_pg::LinearPolicy>),
    /// Feedback GRAPE's law.
    FeedbackGrape(Box<crate::feedback::FeedbackPolicy>),
}

impl LoadedPolicy {
    /// The policy of the run in `run_dir`: `policy.json` when there is one, else TD3's
    /// `policy.safetensors` (refused when another run wrote it,
    /// [`crate::run::check_policy_owner`]); `obs_dim` is the environment's observation size
    /// (an open-loop sequence reads nothing but must accept it).
    ///
    /// # Errors
    /// [`ExperimentError::Malformed`] naming a corrupt or foreign file; the IO error when
    /// neither exists.
    pub fn load(run_dir: &Path, obs_dim: usize) -> Result<Self> {
        let paths = RunPaths::new(run_dir);
        if paths.policy_json().exists() {
            return Self::from_record(PolicyRecord::read(run_dir)?, obs_dim);
        }
        let text = fsio::read_to_string(&paths.config())?;
        let saved = crate::ExperimentConfig::from_toml_str(
            &paths.config().display().to_string(),
            &text,
            &[],
        )?;
        Self::load_saved(run_dir, &saved, obs_dim)
    }

    /// [`LoadedPolicy::load`] for a caller that has read the run's `config.toml` already
    /// (`saved`).
    ///
    /// # Errors
    /// As [`LoadedPolicy::load`].
    pub fn load_saved(
        run_dir: &Path,
        saved: &crate::ExperimentConfig,
        obs_dim: usize,
    ) -> Result<Self> {
        let paths = RunPaths::new(run_dir);
        if paths.policy_json().exists() {
            return Self::from_record(PolicyRecord::read(run_dir)?, obs_dim);
        }
        crate::run::check_policy_owner(&paths.policy(), saved)?;
        Ok(Self::Td3(Box::new(crate::run::load_policy(
            &paths.policy(),
        )?)))
    }

    /// The policy a record describes.
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`] for an empty or non-finite sequence.
    pub fn from_record(record: PolicyRecord, obs_dim: usize) -> Result<Self> {
        Ok(match record {
            PolicyRecord::Sequence { durations } => {
                Self::Sequence(SequencePolicy::new(&durations, obs_dim)?)
            }
            PolicyRecord::LinearPg { law } => Self::LinearPg(Box::new(law)),
            PolicyRecord::FeedbackGrape { law } => {
                Self::FeedbackGrape(Box::new(crate::feedback::FeedbackPolicy::new(law)))
            }
        })
    }

    /// Evaluates the policy beside doing nothing and random actions on the evaluation's
    /// perturbations ([`crate::run::evaluate_with_baselines`]).
    ///
    /// # Errors
    /// The policy's and the environment's errors.
    pub fn evaluate_with_baselines(
        &mut self,
        env_cfg: &qenv::EnvConfig,
        config: &crate::ExperimentConfig,
    ) -> Result<EvalSummary> {
        use crate::run::evaluate_with_baselines as eval;
        match self {
            Self::Td3(p) => eval(p.as_mut(), env_cfg, config),
            Self::Sequence(p) => eval(p, env_cfg, config),
            Self::LinearPg(p) => eval(p.as_mut(), env_cfg, config),
            Self::FeedbackGrape(p) => eval(p.as_mut(), env_cfg, config),
        }
    }
}

impl LoadedPolicy {
    /// The per-episode metrics of the policy on `config`'s evaluation episodes
    /// (`eval.seed`, `eval.trajectories`), in episode order.
    ///
    /// # Errors
    /// The policy's and the environment's errors.
    pub fn metrics(
        &mut self,
        env_cfg: &qenv::EnvConfig,
        config: &crate::ExperimentConfig,
    ) -> Result<Vec<f64>> {
        use crate::compare::metrics as m;
        match self {
            Self::Td3(p) => m(p.as_mut(), env_cfg, config),
            Self::Sequence(p) => m(p, env_cfg, config),
            Self::LinearPg(p) => m(p.as_mut(), env_cfg, config),
            Self::FeedbackGrape(p) => m(p.as_mut(), env_cfg, config),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rl_core::Policy;

    #[test]
    fn a_sequence_plays_its_durations_in_order_whatever_it_sees() {
        let mut p = SequencePolicy::new(&[0.5, -1.0, 2.0], 2).unwrap();
        let mut m = p.new_memory();
        let mut played = Vec::new();
        for obs in [[0.1f32, 0.2], [9.0, -9.0], [0.0, 0.0]] {
            let a = p.act_batch(&[&obs], &[&m]).unwrap().remove(0);
            p.remember(&mut m, &obs, &a).unwrap();
            played.push(a[0]);
        }
        assert_eq!(played, [0.5, -1.0, 2.0]);
        assert!(SequencePolicy::new(&[], 2).is_err());
        assert!(SequencePolicy::new(&[f64::NAN], 2).is_err());
    }
}
