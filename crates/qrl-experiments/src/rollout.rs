//! `qrl rollout`: a given duration sequence applied to a problem, and what it did: the
//! observations the agent would see, the rewards, and the privileged figures of merit at
//! the end. The command to check a control sequence from elsewhere (a paper, GRAPE, an
//! experiment) against the model.

use serde::{Deserialize, Serialize};

use crate::config::ExperimentConfig;
use crate::envs;
use crate::error::{ExperimentError, Result};

/// The privileged figures of merit after the last step (`null` where the task has none).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FinalMetrics {
    /// Fidelity `|<psi_f|psi_T>|^2` with the target.
    pub fidelity: Option<f64>,
    /// `<H_C>` of the cost observable.
    pub energy: Option<f64>,
    /// `1 - (E - E_min)/(E_max - E_min)` of that energy.
    pub approximation_ratio: Option<f64>,
    /// Purity `Tr(rho^2)` of the final state, reported with decoherence (`env.t1`, `env.t2`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub purity: Option<f64>,
    /// The standard errors of the figures above when they are means over quantum
    /// trajectories (`env.open_method`); absent for exact values.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub standard_errors: Option<qenv::StandardErrors>,
}

/// What a rollout produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutReport {
    /// The first observation `o_1` (after the reset), as the agent sees it.
    pub initial_observation: Vec<f32>,
    /// The observation after each step, `o_2, ..., o_{T+1}`, as the agent sees it.
    pub observations: Vec<Vec<f32>>,
    /// The reward of each step.
    pub rewards: Vec<f64>,
    /// The figures of merit after the last step.
    #[serde(rename = "final")]
    pub final_metrics: FinalMetrics,
    /// Measurement shots spent, the first observation included (0 for exact expectations).
    pub shots: u64,
    /// Circuits run (preparation, replay of the steps so far, measurement), the first
    /// observation included: one per estimated observable with shots on the simulator,
    /// what the device reported on a device.
    #[serde(default)]
    pub circuits: u64,
}

/// Parses `--actions "a1,a2,...,aT"`.
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming `--actions` and the entry that is not a finite
/// number.
pub fn parse_actions(text: &str) -> Result<Vec<f64>> {
    text.split(',')
        .enumerate()
        .map(|(i, a)| {
            let a = a.trim();
            match a.parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(x),
                _ => Err(ExperimentError::invalid(
                    "--actions",
                    format!("entry {} is {a:?}, not a finite number", i + 1),
                )),
            }
        })
        .collect()
}

/// Applies `actions` (one duration per step) to the problem of `config`, with the
/// perturbation and measurement noise of episode seed `seed`, on the in-process simulator
/// or on the configuration's device (`[device]`). Out-of-bounds actions are
/// errors unless `clip`, in which case they are clipped to the bounds as in training.
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming `--actions` for a wrong count or an action out
/// of bounds; the environment's errors.
pub fn rollout(
    config: &ExperimentConfig,
    actions: &[f64],
    seed: u64,
    clip: bool,
) -> Result<RolloutReport> {
    let mut params = envs::env_params(&config.env)?;
    if !clip {
        params.bounds_policy = qenv::BoundsPolicy::Error;
    }
    let env_cfg = crate::envs::check_params(&params)?;
    let spec = env_cfg.spec().clone();
    if actions.len() != spec.horizon * spec.act_dim {
        return Err(ExperimentError::invalid(
            "--actions",
            format!(
                "{} values, the problem has {} steps of {} action each",
                actions.len(),
                spec.horizon,
                spec.act_dim
            ),
        ));
    }
    for (i, &a) in actions.iter().enumerate() {
        let (low, high) = (spec.action_low[0], spec.action_high[0]);
        if !clip && !(low..=high).contains(&a) {
            return Err(ExperimentError::invalid(
                "--actions",
                format!(
                    "action {} = {a} is outside the bounds [{low}, {high}] (pass --clip to clip it)",
                    i + 1
                ),
            ));
        }
    }
    let mut env = envs::make_env(&env_cfg, &config.device)?;
    let initial_observation = qenv::Env::reset(&mut env, seed)?;
    let mut observations = Vec::with_capacity(spec.horizon);
    let mut rewards = Vec::with_capacity(spec.horizon);
    for a in actions.chunks(spec.act_dim) {
        let step = qenv::Env::step(&mut env, a)?;
        observations.push(step.observation);
        rewards.push(step.reward);
    }
    let p = env.privileged();
    Ok(RolloutReport {
        initial_observation,
        observations,
        rewards,
        final_metrics: FinalMetrics {
            fidelity: p.fidelity,
            energy: p.energy,
            approximation_ratio: p.approximation_ratio,
            purity: p.purity,
            standard_errors: p.standard_errors,
        },
        shots: env.shots_total(),
        circuits: env.circuits_total(),
    })
}
