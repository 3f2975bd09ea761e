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

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use td3::History;

use crate::error::{ExperimentError, Result};
use crate::runner::{headline_metric, mean_std, splitmix64};

/// A deterministic controller that acts on a batch of (observation, history) pairs.
pub trait BatchPolicy {
    /// Observation size it expects.
    fn obs_dim(&self) -> usize;
    /// Action size it produces.
    fn act_dim(&self) -> usize;
    /// How many past (observation, action) pairs it reads.
    fn history_len(&self) -> usize;
    /// One action per (observation, history) pair.
    fn act_batch(&mut self, obs: &[&[f32]], histories: &[&History]) -> Result<Vec<Vec<f32>>>;
}

impl BatchPolicy for td3::Agent {
    fn obs_dim(&self) -> usize {
        td3::Agent::obs_dim(self)
    }
    fn act_dim(&self) -> usize {
        td3::Agent::act_dim(self)
    }
    fn history_len(&self) -> usize {
        self.config().params().history_len
    }
    fn act_batch(&mut self, obs: &[&[f32]], histories: &[&History]) -> Result<Vec<Vec<f32>>> {
        Ok(td3::Agent::act_batch(self, obs, histories)?)
    }
}

impl BatchPolicy for td3::Policy {
    fn obs_dim(&self) -> usize {
        td3::Policy::obs_dim(self)
    }
    fn act_dim(&self) -> usize {
        td3::Policy::act_dim(self)
    }
    fn history_len(&self) -> usize {
        self.config().params().history_len
    }
    fn act_batch(&mut self, obs: &[&[f32]], histories: &[&History]) -> Result<Vec<Vec<f32>>> {
        Ok(td3::Policy::act_batch(self, obs, histories)?)
    }
}

/// The do-nothing policy: every duration is 0, so the state never moves (and the
/// perturbation has no effect).
#[derive(Clone, Debug)]
pub struct ZeroPolicy {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
}

impl BatchPolicy for ZeroPolicy {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.act_dim
    }
    fn history_len(&self) -> usize {
        0
    }
    fn act_batch(&mut self, obs: &[&[f32]], _h: &[&History]) -> Result<Vec<Vec<f32>>> {
        Ok(vec![vec![0.0; self.act_dim]; obs.len()])
    }
}

/// Uniformly random durations in the action bounds (seeded).
#[derive(Clone, Debug)]
pub struct RandomPolicy {
    obs_dim: usize,
    low: Vec<f32>,
    high: Vec<f32>,
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    /// Random actions in `[low, high]` per component.
    pub fn new(obs_dim: usize, low: Vec<f32>, high: Vec<f32>, seed: u64) -> Self {
        Self {
            obs_dim,
            low,
            high,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl BatchPolicy for RandomPolicy {
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.low.len()
    }
    fn history_len(&self) -> usize {
        0
    }
    fn act_batch(&mut self, obs: &[&[f32]], _h: &[&History]) -> Result<Vec<Vec<f32>>> {
        Ok(obs
            .iter()
            .map(|_| {
                self.low
                    .iter()
                    .zip(&self.high)
                    .map(|(&l, &h)| l + (h - l) * self.rng.random::<f32>())
                    .collect()
            })
            .collect())
    }
}

/// One bin of a metric histogram.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HistogramBin {
    /// Lower edge (inclusive).
    pub low: f64,
    /// Upper edge (exclusive, except for the last bin).
    pub high: f64,
    /// Trajectories whose metric fell in the bin.
    pub count: usize,
}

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
    /// Measurement shots consumed.
    pub shots: u64,
}

/// Runs `n` evaluation trajectories of `policy` on environments built from `config`.
///
/// Trajectory `i` is reset with a seed derived from `(seed, i)`, so the same `seed` gives
/// the same perturbations for every policy: comparisons are paired.
pub fn evaluate(
    policy: &mut dyn BatchPolicy,
    config: &qenv::EnvConfig,
    n: usize,
    seed: u64,
    batch: usize,
) -> Result<EvalReport> {
    if n == 0 {
        return Err(ExperimentError::invalid("eval.trajectories", "must be > 0"));
    }
    let batch = batch.clamp(1, n);
    let mut metrics = Vec::with_capacity(n);
    let mut returns = Vec::with_capacity(n);
    let mut action_sums: Vec<f64> = Vec::new();
    let mut first_actions = Vec::new();
    let mut durations = Vec::with_capacity(n);
    let mut shots = 0u64;
    let mut env = qenv::BatchEnv::new(config, batch)?;
    let env_params = config.params();
    let mut done = 0;
    while done < n {
        let k = batch.min(n - done);
        if env.len() != k {
            env = qenv::BatchEnv::new(config, k)?;
        }
        let seeds: Vec<u64> = (done..done + k)
            .map(|i| splitmix64(seed ^ splitmix64(i as u64)))
            .collect();
        let mut obs = env.reset(&seeds)?;
        let mut hist: Vec<History> = (0..k)
            .map(|_| History::new(policy.obs_dim(), policy.act_dim(), policy.history_len()))
            .collect();
        let mut rets = vec![0.0; k];
        let mut acts: Vec<Vec<f64>> = vec![Vec::new(); k];
        let mut finished = vec![false; k];
        let mut final_metric = vec![f64::NAN; k];
        while finished.iter().any(|f| !f) {
            let obs_refs: Vec<&[f32]> = obs.iter().map(Vec::as_slice).collect();
            let hist_refs: Vec<&History> = hist.iter().collect();
            let actions = policy.act_batch(&obs_refs, &hist_refs)?;
            let actions_f64: Vec<Vec<f64>> = actions
                .iter()
                .map(|a| a.iter().map(|&x| f64::from(x)).collect())
                .collect();
            let steps = env.step(&actions_f64)?;
            for (i, step) in steps.into_iter().enumerate() {
                hist[i].push(&obs[i], &actions[i])?;
                rets[i] += step.reward;
                // Record applied durations: the action plus the reference schedule, if any.
                let t = acts[i].len();
                acts[i].extend(
                    actions_f64[i]
                        .iter()
                        .map(|&a| env_params.applied_duration(t, a)),
                );
                shots += step.info.shots_this_step;
                if step.terminated || step.truncated {
                    finished[i] = true;
                    final_metric[i] = headline_metric(&step.info.privileged);
                }
                obs[i] = step.observation;
            }
        }
        for i in 0..k {
            if action_sums.len() < acts[i].len() {
                action_sums.resize(acts[i].len(), 0.0);
            }
            for (s, a) in action_sums.iter_mut().zip(&acts[i]) {
                *s += a;
            }
            durations.push(acts[i].iter().map(|a| a.abs()).sum::<f64>());
            if done == 0 && i == 0 {
                first_actions = acts[0].clone();
            }
        }
        metrics.extend_from_slice(&final_metric);
        returns.extend_from_slice(&rets);
        done += k;
    }
    Ok(summarise(
        metrics,
        returns,
        action_sums,
        first_actions,
        durations,
        shots,
        Strength {
            delta: config.params().delta,
            delta_low: config.params().delta_low,
            // qenv accepts a power other than 1 only with a spread.
            delta_power: Some(config.params().delta_power).filter(|&k| k != 1.0),
        },
    ))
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

fn summarise(
    metrics: Vec<f64>,
    returns: Vec<f64>,
    action_sums: Vec<f64>,
    first_actions: Vec<f64>,
    durations: Vec<f64>,
    shots: u64,
    Strength {
        delta,
        delta_low,
        delta_power,
    }: Strength,
) -> EvalReport {
    let n = metrics.len();
    let (mean, std) = mean_std(&metrics);
    let mut sorted = metrics.clone();
    sorted.sort_by(f64::total_cmp);
    let bins = 20;
    let mut histogram: Vec<HistogramBin> = (0..bins)
        .map(|b| HistogramBin {
            low: b as f64 / bins as f64,
            high: (b + 1) as f64 / bins as f64,
            count: 0,
        })
        .collect();
    for &m in &metrics {
        if m.is_finite() {
            let b = ((m * bins as f64).floor() as isize).clamp(0, bins as isize - 1) as usize;
            histogram[b].count += 1;
        }
    }
    EvalReport {
        n,
        delta,
        delta_low,
        delta_power,
        mean,
        std,
        min: sorted.first().copied().unwrap_or(f64::NAN),
        max: sorted.last().copied().unwrap_or(f64::NAN),
        median: sorted.get(n / 2).copied().unwrap_or(f64::NAN),
        above_0_95: metrics.iter().filter(|&&m| m > 0.95).count(),
        histogram,
        mean_return: mean_std(&returns).0,
        mean_actions: action_sums.iter().map(|s| s / n as f64).collect(),
        first_actions,
        mean_total_duration: mean_std(&durations).0,
        shots,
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
        let r = evaluate(&mut zero, &env, 3, 1, 3).unwrap();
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
        let r = evaluate(&mut zero, &env, 2, 1, 2).unwrap();
        assert_eq!(
            (r.delta, r.delta_low, r.delta_power),
            (0.2, Some(0.05), None)
        );
        assert_eq!(r.strength_label(), "0.05-0.2");
        let skewed = ["env.delta=0.2", "env.delta_low=0.05", "env.delta_power=2"];
        let (_, env, mut zero) = doing_nothing("two_qubit_quick", &skewed);
        let r = evaluate(&mut zero, &env, 2, 1, 2).unwrap();
        assert_eq!(r.delta_power, Some(2.0));
        assert_eq!(r.strength_label(), "0.05-0.2 (power 2)");
    }
}
