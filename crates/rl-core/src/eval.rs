//! Evaluation: a policy run without exploration on many episodes, stepped in parallel
//! batches, and two reference policies every result should be read beside.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::agent::Policy;
use crate::env::Env;
use crate::error::{Result, RlError};
use crate::seed::episode_seed;

/// What one evaluation episode produced.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeOutcome {
    /// [`Env::metric`] after the last step (NaN when the environment has none).
    pub metric: f64,
    /// Undiscounted return.
    pub return_: f64,
    /// The actions as applied ([`Env::applied_action`], else as given), step after step.
    pub applied_actions: Vec<f64>,
    /// Observation samples the episode consumed, its first observation included.
    pub samples: u64,
}

/// The most episodes one [`run_episodes`] call evaluates: every outcome is kept (its
/// return, metric and applied actions, about `8 (T + 8)` bytes for a horizon `T`), so ten
/// million episodes of the paper's longest horizon (30) already hold about 3 GB.
pub const MAX_EPISODES: usize = 10_000_000;

/// Runs `n` episodes of `policy`, `batch` at a time, on environments from `make_env`.
///
/// Episode `i` is reset with [`episode_seed`]`(seed, i)`, so the same `seed` gives every
/// policy the same episodes (paired comparisons). The policy acts on the whole batch at
/// once, one [`Policy::act_batch`] call per step (rows of episodes that have ended keep
/// their last observation, so the batch shape never changes); the environments of a batch
/// step in parallel on rayon's pool. Results depend on the seeds and the batch size only,
/// never on the number of threads: each environment is independent, and the batch size
/// fixes the rows of every matrix product (f32 products round differently for other row
/// counts).
///
/// # Errors
/// [`RlError::InvalidConfig`] for `n == 0` or above [`MAX_EPISODES`]; the environment's or
/// the policy's error.
pub fn run_episodes<P, E, F>(
    policy: &mut P,
    make_env: F,
    n: usize,
    seed: u64,
    batch: usize,
) -> Result<Vec<EpisodeOutcome>>
where
    P: Policy + ?Sized,
    E: Env + Send,
    F: Fn() -> std::result::Result<E, E::Error>,
{
    if n == 0 || n > MAX_EPISODES {
        return Err(RlError::invalid(
            "trajectories",
            format!("{n}: must be in 1..={MAX_EPISODES}"),
        ));
    }
    let batch = batch.clamp(1, n);
    let mut envs: Vec<E> = Vec::new();
    let mut out = Vec::with_capacity(n);
    let mut done = 0;
    while done < n {
        let k = batch.min(n - done);
        if envs.len() != k {
            envs = (0..k)
                .map(|_| make_env())
                .collect::<std::result::Result<_, _>>()
                .map_err(RlError::env)?;
        }
        let min_len = (k / (4 * rayon::current_num_threads())).max(1);
        let before: Vec<u64> = envs.iter().map(Env::samples_used).collect();
        let mut obs: Vec<Vec<f32>> = envs
            .par_iter_mut()
            .enumerate()
            .with_min_len(min_len)
            .map(|(i, env)| env.reset(episode_seed(seed, (done + i) as u64)))
            .collect::<std::result::Result<_, _>>()
            .map_err(RlError::env)?;
        let mut memories: Vec<P::Memory> = (0..k).map(|_| policy.new_memory()).collect();
        let mut returns = vec![0.0; k];
        let mut applied: Vec<Vec<f64>> = vec![Vec::new(); k];
        let mut finished = vec![false; k];
        let mut metrics = vec![f64::NAN; k];
        while finished.iter().any(|f| !f) {
            let obs_refs: Vec<&[f32]> = obs.iter().map(Vec::as_slice).collect();
            let mem_refs: Vec<&P::Memory> = memories.iter().collect();
            let actions = policy
                .act_batch(&obs_refs, &mem_refs)
                .map_err(RlError::agent)?;
            if actions.len() != k {
                return Err(RlError::Mismatch {
                    what: "the number of actions a policy returned for a batch",
                    expected: k,
                    found: actions.len(),
                });
            }
            let actions_f64: Vec<Vec<f64>> = actions
                .iter()
                .map(|a| a.iter().map(|&x| f64::from(x)).collect())
                .collect();
            let steps: Vec<_> = envs
                .par_iter_mut()
                .zip(actions_f64.par_iter())
                .zip(finished.par_iter())
                .with_min_len(min_len)
                .map(|((env, a), &fin)| {
                    if fin {
                        return Ok(None);
                    }
                    // The info stays behind: it need not be `Send`.
                    let step = env.step(a)?;
                    let applied = env
                        .applied_action()
                        .map_or_else(|| a.clone(), <[f64]>::to_vec);
                    let ended = step.terminated || step.truncated;
                    Ok(Some((
                        step.observation,
                        step.reward,
                        ended,
                        applied,
                        env.metric(),
                    )))
                })
                .collect::<std::result::Result<_, E::Error>>()
                .map_err(RlError::env)?;
            for (i, s) in steps.into_iter().enumerate() {
                let Some((observation, reward, ended, a, metric)) = s else {
                    continue;
                };
                policy
                    .remember(&mut memories[i], &obs[i], &actions[i])
                    .map_err(RlError::agent)?;
                returns[i] += reward;
                applied[i].extend(a);
                if ended {
                    finished[i] = true;
                    metrics[i] = metric.unwrap_or(f64::NAN);
                }
                obs[i] = observation;
            }
        }
        for i in 0..k {
            out.push(EpisodeOutcome {
                metric: metrics[i],
                return_: returns[i],
                applied_actions: std::mem::take(&mut applied[i]),
                samples: envs[i].samples_used().saturating_sub(before[i]),
            });
        }
        done += k;
    }
    Ok(out)
}

/// The do-nothing policy: every action 0.
#[derive(Clone, Debug)]
pub struct ZeroPolicy {
    /// Observation size.
    pub obs_dim: usize,
    /// Action size.
    pub act_dim: usize,
}

impl Policy for ZeroPolicy {
    type Memory = ();
    type Error = RlError;
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.act_dim
    }
    fn new_memory(&self) {}
    fn remember(&self, _: &mut (), _: &[f32], _: &[f32]) -> Result<()> {
        Ok(())
    }
    fn act_batch(&mut self, obs: &[&[f32]], _: &[&()]) -> Result<Vec<Vec<f32>>> {
        Ok(vec![vec![0.0; self.act_dim]; obs.len()])
    }
}

/// Uniformly random actions within bounds, from a seeded generator.
#[derive(Clone, Debug)]
pub struct RandomPolicy {
    obs_dim: usize,
    low: Vec<f32>,
    high: Vec<f32>,
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    /// Random actions in `[low, high]` per component, from `ChaCha8Rng::seed_from_u64(seed)`.
    pub fn new(obs_dim: usize, low: Vec<f32>, high: Vec<f32>, seed: u64) -> Self {
        Self {
            obs_dim,
            low,
            high,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Policy for RandomPolicy {
    type Memory = ();
    type Error = RlError;
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.low.len()
    }
    fn new_memory(&self) {}
    fn remember(&self, _: &mut (), _: &[f32], _: &[f32]) -> Result<()> {
        Ok(())
    }
    fn act_batch(&mut self, obs: &[&[f32]], _: &[&()]) -> Result<Vec<Vec<f32>>> {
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
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HistogramBin {
    /// Lower edge (inclusive).
    pub low: f64,
    /// Upper edge (exclusive, except for the last bin).
    pub high: f64,
    /// Episodes whose metric fell in the bin.
    pub count: usize,
}

/// Summary statistics of evaluation episodes, for metrics in `[0, 1]` (fidelities,
/// approximation ratios, success rates).
#[derive(Clone, Debug, PartialEq)]
pub struct EvalStats {
    /// Number of episodes.
    pub n: usize,
    /// Mean metric.
    pub mean: f64,
    /// Standard deviation of the metric (population).
    pub std: f64,
    /// Smallest metric.
    pub min: f64,
    /// Largest metric.
    pub max: f64,
    /// Median metric (the upper one for an even count).
    pub median: f64,
    /// Episodes with a metric above 0.95.
    pub above_0_95: usize,
    /// Histogram of the metric over `[0, 1]` in 20 bins (values outside land in the end
    /// bins; NaN in none).
    pub histogram: Vec<HistogramBin>,
    /// Mean return.
    pub mean_return: f64,
    /// Per-step mean of the applied actions (all components of a step in turn).
    pub mean_actions: Vec<f64>,
    /// Applied actions of the first episode.
    pub first_actions: Vec<f64>,
    /// Mean of `sum_t |applied action_t|` over episodes.
    pub mean_total_duration: f64,
    /// Observation samples consumed, first observations included.
    pub samples: u64,
}

impl EvalStats {
    /// The statistics of `outcomes` (as [`run_episodes`] returns them).
    pub fn from_outcomes(outcomes: &[EpisodeOutcome]) -> Self {
        let n = outcomes.len();
        let metrics: Vec<f64> = outcomes.iter().map(|o| o.metric).collect();
        let returns: Vec<f64> = outcomes.iter().map(|o| o.return_).collect();
        let (mean, std) = crate::mean_std(&metrics);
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
        let mut sums: Vec<f64> = Vec::new();
        for o in outcomes {
            if sums.len() < o.applied_actions.len() {
                sums.resize(o.applied_actions.len(), 0.0);
            }
            for (s, a) in sums.iter_mut().zip(&o.applied_actions) {
                *s += a;
            }
        }
        let durations: Vec<f64> = outcomes
            .iter()
            .map(|o| o.applied_actions.iter().map(|a| a.abs()).sum::<f64>())
            .collect();
        Self {
            n,
            mean,
            std,
            min: sorted.first().copied().unwrap_or(f64::NAN),
            max: sorted.last().copied().unwrap_or(f64::NAN),
            median: sorted.get(n / 2).copied().unwrap_or(f64::NAN),
            above_0_95: metrics.iter().filter(|&&m| m > 0.95).count(),
            histogram,
            mean_return: crate::mean_std(&returns).0,
            mean_actions: sums.iter().map(|s| s / n as f64).collect(),
            first_actions: outcomes
                .first()
                .map(|o| o.applied_actions.clone())
                .unwrap_or_default(),
            mean_total_duration: crate::mean_std(&durations).0,
            samples: outcomes
                .iter()
                .map(|o| o.samples)
                .fold(0, u64::saturating_add),
        }
    }
}
