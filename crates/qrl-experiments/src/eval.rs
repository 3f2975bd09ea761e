//! Evaluation: a policy run without exploration noise over many trajectories, each with a
//! fresh perturbation, using `qenv::BatchEnv` so environments are stepped in parallel.
//!
//! Besides trained agents, two sanity policies are evaluated the same way in every table:
//! [`ZeroPolicy`] (all durations 0: do nothing) and [`RandomPolicy`] (uniform durations).
//! An agent's result counts only as far as it beats them.
//!
//! The policy acts on all trajectories at once, one batch per step. f32 matrix products
//! round differently for different batch sizes, so the same seed with another number of
//! trajectories can give a (usually negligibly) different action sequence even for the
//! same perturbation; a policy whose closed loop amplifies small action changes shows it
//! (docs/results.md, the paper-protocol run at d = 0).

use serde::{Deserialize, Serialize};

use crate::error::Result;
pub use rl_core::{HistogramBin, RandomPolicy, ZeroPolicy};

/// What an evaluation produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Number of trajectories.
    pub n: usize,
    /// Perturbation strength the environments were built with (the upper end of a spread).
    pub delta: f64,
    /// The lower end when each trajectory drew its strength from `[delta_low, delta]`
    /// (`env.delta_low`); `None` for one strength.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_low: Option<f64>,
    /// The power of a skewed spread's law (`env.delta_power`); `None` for a uniform spread
    /// or one strength.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_power: Option<f64>,
    /// Mean of the headline metric (fidelity or approximation ratio).
    pub mean: f64,
    /// Standard deviation of the headline metric.
    pub std: f64,
    /// Smallest metric seen.
    pub min: f64,
    /// Largest metric seen.
    pub max: f64,
    /// Median metric.
    pub median: f64,
    /// Trajectories with a metric above 0.95 (Fig. 7b counts these).
    pub above_0_95: usize,
    /// Histogram of the metric over [0, 1] in 20 bins.
    pub histogram: Vec<HistogramBin>,
    /// Mean return (observation-based rewards).
    pub mean_return: f64,
    /// Per-step mean of the applied durations (the "optimised coefficients" of Table 3):
    /// the actions, plus the environment's `action_offset` where it has one.
    pub mean_actions: Vec<f64>,
    /// Applied durations of the first trajectory.
    pub first_actions: Vec<f64>,
    /// Mean total duration `sum_t |applied duration_t|` (Table 3).
    pub mean_total_duration: f64,
    /// Measurement shots consumed, first observations included.
    pub shots: u64,
}

/// Runs `n` evaluation trajectories of `policy` on environments built from `config`, on
/// the in-process simulator or on `device`.
///
/// Trajectory `i` is reset with `rl_core::episode_seed(seed, i)`, so the same `seed` gives
/// the same perturbations for every policy on the simulator: comparisons are paired (a
/// device draws its own perturbations from the seed). The environments of a batch of
/// `batch` step in parallel (`rl_core::run_episodes`); with a device, a batch is
/// `device.processes` devices.
///
/// # Errors
/// [`crate::ExperimentError::InvalidValue`] naming `eval.trajectories` for `n == 0`; the
/// policy's or the environment's error.
pub fn evaluate<P: rl_core::Policy>(
    policy: &mut P,
    config: &qenv::EnvConfig,
    device: &crate::config::DeviceSection,
    n: usize,
    seed: u64,
    batch: usize,
) -> Result<EvalReport> {
    let outcomes = evaluate_outcomes(policy, config, device, n, seed, batch)?;
    let p = config.params();
    Ok(EvalReport::new(
        rl_core::EvalStats::from_outcomes(&outcomes),
        Strength {
            delta: p.delta,
            delta_low: p.delta_low,
            // qenv accepts a power other than 1 only with a spread.
            delta_power: Some(p.delta_power).filter(|&k| k != 1.0),
        },
    ))
}

/// The episodes of [`evaluate`], one outcome each in episode order (for paired
/// comparisons episode by episode, [`crate::compare`]).
///
/// # Errors
/// As [`evaluate`].
pub fn evaluate_outcomes<P: rl_core::Policy>(
    policy: &mut P,
    config: &qenv::EnvConfig,
    device: &crate::config::DeviceSection,
    n: usize,
    seed: u64,
    batch: usize,
) -> Result<Vec<rl_core::EpisodeOutcome>> {
    if n == 0 {
        return Err(crate::ExperimentError::invalid(
            "eval.trajectories",
            "must be > 0",
        ));
    }
    Ok(match device.command {
        None => rl_core::run_episodes(
            policy,
            || qenv::ControlEnv::new(config.clone()),
            n,
            seed,
            batch,
        )?,
        Some(_) => {
            // Devices are started once, up front: batches of a size that divides `n` keep
            // the same environments to the end.
            let k = (1..=device.processes.min(n))
                .rev()
                .find(|&k| n.is_multiple_of(k))
                .unwrap_or(1);
            let mut ready: Vec<crate::envs::AppEnv> = (0..k)
                .map(|_| crate::envs::make_env(config, device))
                .collect::<Result<_>>()?;
            let pool = std::sync::Mutex::new(std::mem::take(&mut ready));
            rl_core::run_episodes(
                policy,
                || {
                    pool.lock()
                        .ok()
                        .and_then(|mut p| p.pop())
                        .ok_or(qenv::QenvError::Backend {
                            backend: "device".to_owned(),
                            kind: qenv::BackendErrorKind::Io,
                            message: "no device process left to evaluate on".to_owned(),
                        })
                },
                n,
                seed,
                k,
            )?
        }
    })
}

impl EvalReport {
    /// The strength tested at, for tables: `0.1`, `0-0.2` for a uniform spread, or
    /// `0-0.2 (power 2)` for a skewed one.
    pub fn strength_label(&self) -> String {
        crate::config::strength_label(self.delta, self.delta_low, self.delta_power)
    }
}

/// The strength an evaluation ran at: one `delta`, or the spread `[delta_low, delta]`
/// with the power of its law.
struct Strength {
    delta: f64,
    delta_low: Option<f64>,
    delta_power: Option<f64>,
}

impl EvalReport {
    fn new(stats: rl_core::EvalStats, strength: Strength) -> Self {
        let Strength {
            delta,
            delta_low,
            delta_power,
        } = strength;
        Self {
            n: stats.n,
            delta,
            delta_low,
            delta_power,
            mean: stats.mean,
            std: stats.std,
            min: stats.min,
            max: stats.max,
            median: stats.median,
            above_0_95: stats.above_0_95,
            histogram: stats.histogram,
            mean_return: stats.mean_return,
            mean_actions: stats.mean_actions,
            first_actions: stats.first_actions,
            mean_total_duration: stats.mean_total_duration,
            shots: stats.samples,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A preset with overrides, its environment, and the do-nothing policy for it.
    fn doing_nothing(
        preset: &str,
        set: &[&str],
    ) -> (crate::ExperimentConfig, qenv::EnvConfig, ZeroPolicy) {
        let config = crate::presets::load_with(preset, set).unwrap();
        let env = crate::envs::env_config(&config.env).unwrap();
        let zero = ZeroPolicy {
            obs_dim: env.spec().obs_dim,
            act_dim: 1,
        };
        (config, env, zero)
    }

    #[test]
    fn applied_durations_include_the_reference_schedule() {
        // Doing nothing on the TQA ramp plays the ramp: its coefficients are the ramp, and
        // at d = 0 its ratio is the model's value for the ramp (qcontrol, independently).
        let (config, env, mut zero) =
            doing_nothing("qaoa6_quick", &["env.delta=0.0", "env.tqa_offset_dt=0.75"]);
        let ramp = qcontrol::tqa_schedule(5, 0.75).unwrap();
        let r = evaluate(&mut zero, &env, &Default::default(), 3, 1, 3).unwrap();
        for (m, x) in r.mean_actions.iter().zip(&ramp) {
            assert!((m - x).abs() < 1e-12, "{m} vs {x}");
        }
        assert_eq!(r.first_actions, ramp);
        assert!((r.mean_total_duration - ramp.iter().sum::<f64>()).abs() < 1e-12);
        let problem = crate::baselines::control_problem(&config.env).unwrap();
        let open_loop = problem.evaluate(&ramp).unwrap();
        assert!(
            (r.mean - open_loop).abs() < 1e-9,
            "{} vs {open_loop}",
            r.mean
        );
        assert!(r.std < 1e-12);
        assert_eq!((r.delta, r.delta_low), (0.0, None));
    }

    #[test]
    fn a_spread_is_reported_with_both_ends() {
        let (_, env, mut zero) =
            doing_nothing("two_qubit_quick", &["env.delta=0.2", "env.delta_low=0.05"]);
        let r = evaluate(&mut zero, &env, &Default::default(), 2, 1, 2).unwrap();
        assert_eq!(
            (r.delta, r.delta_low, r.delta_power),
            (0.2, Some(0.05), None)
        );
        assert_eq!(r.strength_label(), "0.05-0.2");
        let skewed = ["env.delta=0.2", "env.delta_low=0.05", "env.delta_power=2"];
        let (_, env, mut zero) = doing_nothing("two_qubit_quick", &skewed);
        let r = evaluate(&mut zero, &env, &Default::default(), 2, 1, 2).unwrap();
        assert_eq!(r.delta_power, Some(2.0));
        assert_eq!(r.strength_label(), "0.05-0.2 (power 2)");
    }
}
