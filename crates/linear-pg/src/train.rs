//! Settings and the training loop.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use rl_core::{Env, trajectory_seed};
use serde::{Deserialize, Serialize};

use crate::policy::LinearPolicy;
use crate::{LinearPgError, Result};

/// Pairs per parallel work item: fixed, so the sums (and the numbers) do not depend on
/// the thread count.
const CHUNK: usize = 8;
/// Seed offsets of the exploration noise, the second episode of a pair without common
/// draws, and the validation episodes: distinct streams.
const NOISE_SEED: u64 = 0x006e_0153_e5ee_d001;
pub(crate) const ANTITHETIC_SEED: u64 = 0x00a7_7151_e5ee_d002;
const VALIDATION_SEED: u64 = 0x0076_a11d_e5ee_d003;

/// The most antithetic pairs per update: each pair keeps its two returns and its noise
/// (`T` action components), so a million pairs of a 30-step task already hold about 250 MB.
pub const MAX_PAIRS: usize = 1 << 20;

/// Unchecked training settings (defaults: those of the GHZ result in the repository's
/// docs, which validated every 250 updates).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinearPgParams {
    /// Updates (`>= 1`; default 3 000).
    pub iterations: usize,
    /// Antithetic pairs of episodes per update (`1..=`[`MAX_PAIRS`]; default 256).
    pub pairs: usize,
    /// Standard deviation `sigma` of the exploration noise, in action units (finite,
    /// `> 0`; default 0.02).
    pub sigma: f64,
    /// Adam's initial step, decayed to 0 by a cosine (finite, `> 0`; default 4e-3).
    pub learning_rate: f64,
    /// How many recent observations the law reads (`None`, the default: all; `Some(0)`:
    /// none, an open-loop sequence of offsets).
    pub memory: Option<usize>,
    /// Run both episodes of a pair from the same seed (the same perturbation and shot
    /// noise), which removes their variation from the gradient estimate; `false` draws
    /// the second episode afresh, as a device whose disorder cannot be replayed would, and
    /// estimates by likelihood ratios against a baseline (the last update's mean return).
    /// Default `true`.
    pub common_draws: bool,
    /// Centre each observation component on the running mean of the training episodes'
    /// observations at that step, re-expressing the law after each update with its
    /// actions unchanged. Without it a component that hardly varies (a stabiliser near
    /// its target value) makes its weights' gradient a copy of the offset's, Adam moves
    /// them all together, and the action moves by their sum. Default `true`.
    pub centre: bool,
    /// Seed of every draw (episodes, noise, validation).
    pub seed: u64,
    /// Validation episodes of the deterministic law (`1..=`[`rl_core::MAX_EPISODES`];
    /// default 200).
    pub validation: usize,
    /// Validate every this many updates, and after the last (`>= 1`; default 100).
    pub validate_every: usize,
}

impl Default for LinearPgParams {
    fn default() -> Self {
        Self {
            iterations: 3_000,
            pairs: 256,
            sigma: 0.02,
            learning_rate: 4e-3,
            memory: None,
            common_draws: true,
            centre: true,
            seed: 1,
            validation: 200,
            validate_every: 100,
        }
    }
}

/// Validated [`LinearPgParams`].
#[derive(Clone, Debug, PartialEq)]
pub struct LinearPgConfig {
    params: LinearPgParams,
}

impl LinearPgParams {
    /// Validates every field; the error names the first bad one.
    pub fn check(self) -> Result<LinearPgConfig> {
        let within = |field, v: usize, max: usize, why: &str| {
            if (1..=max).contains(&v) {
                Ok(())
            } else {
                Err(LinearPgError::invalid(
                    field,
                    format!("{v}: must be in 1..={max}{why}"),
                ))
            }
        };
        within("iterations", self.iterations, usize::MAX, "")?;
        within(
            "pairs",
            self.pairs,
            MAX_PAIRS,
            " (the returns and noise of every pair of an update are kept)",
        )?;
        within(
            "validation",
            self.validation,
            rl_core::MAX_EPISODES,
            " (every validation episode's outcome is kept)",
        )?;
        within("validate_every", self.validate_every, usize::MAX, "")?;
        for (field, v) in [("sigma", self.sigma), ("learning_rate", self.learning_rate)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(LinearPgError::invalid(
                    field,
                    format!("{v}: must be finite, > 0"),
                ));
            }
        }
        Ok(LinearPgConfig { params: self })
    }
}

impl LinearPgConfig {
    /// The settings.
    pub fn params(&self) -> &LinearPgParams {
        &self.params
    }
}

/// One validation of the deterministic law.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationPoint {
    /// Updates so far.
    pub iteration: usize,
    /// Training episodes so far.
    pub trajectories: u64,
    /// Mean undiscounted return on the validation episodes: what the learner can see.
    pub mean_return: f64,
    /// Mean of the environment's privileged [`Env::metric`], for reports only (`None`
    /// when it has none); training never reads it.
    pub mean_metric: Option<f64>,
}

/// What [`train`] returns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearPgResult {
    /// The law after the last update.
    pub policy: LinearPolicy,
    /// Validation curve, from iteration 0.
    pub curve: Vec<ValidationPoint>,
    /// Training episodes run (validation not counted).
    pub trajectories: u64,
    /// Observation samples the training episodes used ([`Env::samples_used`]).
    pub samples_used: u64,
}

/// Trains a [`LinearPolicy`] on environments from `make_env` (see the crate docs),
/// calling `observe` after each validation. Parallel on rayon's pool, with the same
/// numbers on any thread count.
///
/// # Errors
/// The environment's error ([`LinearPgError::Env`]); [`LinearPgError::Mismatch`] when an
/// observation has the wrong length or an episode outlasts the spec's horizon,
/// [`LinearPgError::NonFinite`] for a non-finite observation or reward (wrapped in
/// [`LinearPgError::Rl`] when a validation meets them); the law's errors for a bad spec.
pub fn train<E, F>(
    make_env: F,
    config: &LinearPgConfig,
    mut observe: impl FnMut(&ValidationPoint),
) -> Result<LinearPgResult>
where
    E: Env + Send,
    F: Fn() -> std::result::Result<E, E::Error> + Sync,
{
    let p = config.params();
    let make = || make_env().map_err(LinearPgError::env);
    // The first environment tells the spec and then serves the first chunk.
    let first = make()?;
    let mut policy = LinearPolicy::zeros(first.spec(), p.memory)?;
    let mut envs: Vec<E> = std::iter::once(Ok(first))
        .chain((1..p.pairs.div_ceil(CHUNK)).map(|_| make()))
        .collect::<Result<_>>()?;
    let n = policy.n_parameters();
    let (mut m, mut v) = (vec![0.0; n], vec![0.0; n]);
    let mut stats = ObsSums::new(policy.horizon() * policy.obs_dim());
    let (beta1, beta2, eps) = (0.9_f64, 0.999_f64, 1e-8);
    let mut curve = Vec::new();
    let mut trajectories = 0_u64;
    let validate = |policy: &LinearPolicy, iteration, trajectories| -> Result<ValidationPoint> {
        let outcomes = rl_core::run_episodes(
            &mut policy.clone(),
            &make_env,
            p.validation,
            p.seed ^ VALIDATION_SEED,
            p.validation,
        )?;
        let k = outcomes.len() as f64;
        let metrics: Vec<f64> = outcomes
            .iter()
            .map(|o| o.metric)
            .filter(|x| !x.is_nan())
            .collect();
        Ok(ValidationPoint {
            iteration,
            trajectories,
            mean_return: outcomes.iter().map(|o| o.return_).sum::<f64>() / k,
            mean_metric: (metrics.len() == outcomes.len()).then(|| metrics.iter().sum::<f64>() / k),
        })
    };
    let point = validate(&policy, 0, 0)?;
    // The baseline of fresh draws: the last update's mean training return (at first the
    // untrained law's validation mean).
    let mut baseline = point.mean_return;
    observe(&point);
    curve.push(point);
    for it in 0..p.iterations {
        let sums: Vec<ChunkSums> = envs
            .par_iter_mut()
            .enumerate()
            .map(|(c, env)| {
                let pairs = c * CHUNK..((c + 1) * CHUNK).min(p.pairs);
                chunk_gradient(env, &policy, p, it, pairs, baseline)
            })
            .collect::<Result<_>>()?;
        let mut g = vec![0.0; n];
        let mut returns = 0.0;
        for chunk in &sums {
            for (g, s) in g.iter_mut().zip(&chunk.gradient) {
                *g += s;
            }
            stats.add(&chunk.observations);
            returns += chunk.returns;
        }
        baseline = returns / (2 * p.pairs) as f64;
        trajectories += 2 * p.pairs as u64;
        // Adam, ascending the mean return; the step follows a cosine to 0.
        let k = i32::try_from(it + 1).unwrap_or(i32::MAX);
        let lr = p.learning_rate
            * 0.5
            * (1.0 + (std::f64::consts::PI * it as f64 / p.iterations as f64).cos());
        let mut step = vec![0.0; n];
        for i in 0..n {
            let gi = g[i] / p.pairs as f64;
            m[i] = beta1 * m[i] + (1.0 - beta1) * gi;
            v[i] = beta2 * v[i] + (1.0 - beta2) * gi * gi;
            let mh = m[i] / (1.0 - beta1.powi(k));
            let vh = v[i] / (1.0 - beta2.powi(k));
            step[i] = mh / (vh.sqrt() + eps);
        }
        policy.add_scaled(&step, lr);
        if p.centre {
            policy.recentre(&stats.means());
        }
        if (it + 1) % p.validate_every == 0 || it + 1 == p.iterations {
            let point = validate(&policy, it + 1, trajectories)?;
            observe(&point);
            curve.push(point);
        }
    }
    Ok(LinearPgResult {
        policy,
        curve,
        trajectories,
        samples_used: envs.iter().map(Env::samples_used).sum(),
    })
}

/// Counts and sums of the observations per index `s` and component.
#[derive(Clone, Debug)]
pub(crate) struct ObsSums {
    count: Vec<f64>,
    sum: Vec<f64>,
}

impl ObsSums {
    fn new(len: usize) -> Self {
        Self {
            count: vec![0.0; len],
            sum: vec![0.0; len],
        }
    }

    fn observe(&mut self, history: &[f32]) {
        for (i, &o) in history.iter().enumerate() {
            let o = f64::from(o);
            self.count[i] += 1.0;
            self.sum[i] += o;
        }
    }

    fn add(&mut self, other: &Self) {
        for (a, b) in [(&mut self.count, &other.count), (&mut self.sum, &other.sum)] {
            for (a, b) in a.iter_mut().zip(b) {
                *a += b;
            }
        }
    }

    /// The means; indices never observed keep 0.
    fn means(&self) -> Vec<f64> {
        self.count
            .iter()
            .zip(&self.sum)
            .map(|(&c, &s)| if c == 0.0 { 0.0 } else { s / c })
            .collect()
    }
}

/// What the pairs of one work item add up to.
pub(crate) struct ChunkSums {
    /// The summed gradient estimates.
    pub(crate) gradient: Vec<f64>,
    /// The sums of the episodes' observations.
    pub(crate) observations: ObsSums,
    /// The sum of the episodes' returns.
    pub(crate) returns: f64,
}

/// The summed gradient estimate of the pairs `pairs` of update `it`, the sums of their
/// observations and returns; `baseline` is subtracted from the returns without common
/// draws.
pub(crate) fn chunk_gradient<E: Env>(
    env: &mut E,
    policy: &LinearPolicy,
    p: &LinearPgParams,
    it: usize,
    pairs: std::ops::Range<usize>,
    baseline: f64,
) -> Result<ChunkSums> {
    let horizon = policy.horizon();
    let ad = policy.act_dim();
    let mut g = vec![0.0; policy.n_parameters()];
    let mut obs = ObsSums::new(horizon * policy.obs_dim());
    let mut returns = 0.0;
    let mut plus = Rollout::new(horizon);
    let mut minus = Rollout::new(horizon);
    let mut xi = vec![0.0; horizon * ad];
    for i in pairs {
        let index = it * p.pairs + i;
        let seed = trajectory_seed(p.seed, index);
        let mut rng = ChaCha8Rng::seed_from_u64(trajectory_seed(p.seed ^ NOISE_SEED, index));
        for x in &mut xi {
            *x = StandardNormal.sample(&mut rng);
        }
        let seed_minus = if p.common_draws {
            seed
        } else {
            trajectory_seed(p.seed ^ ANTITHETIC_SEED, index)
        };
        plus.run(env, policy, seed, &xi, p.sigma)?;
        minus.run(env, policy, seed_minus, &xi, -p.sigma)?;
        obs.observe(&plus.history);
        obs.observe(&minus.history);
        returns += plus.ret + minus.ret;
        let (fp, fm) = (&plus.phi, &minus.phi);
        let mut offset = 0;
        for t in 0..horizon {
            let nf = policy.n_features(t);
            for j in 0..ad {
                let x = xi[t * ad + j];
                let row = &mut g[offset + j * nf..offset + (j + 1) * nf];
                if p.common_draws {
                    // (R+ - R-) / (2 sigma) ~ sum_t xi_t . dR/da_t, times phibar.
                    let cj = (plus.ret - minus.ret) / (2.0 * p.sigma) * x;
                    match (fp.get(t), fm.get(t)) {
                        (Some(a), Some(b)) => {
                            for ((g, a), b) in row.iter_mut().zip(a).zip(b) {
                                *g += cj * 0.5 * (a + b);
                            }
                        }
                        (Some(a), None) | (None, Some(a)) => {
                            for (g, a) in row.iter_mut().zip(a) {
                                *g += cj * a;
                            }
                        }
                        (None, None) => {}
                    }
                } else {
                    // Two disorders: each episode's likelihood-ratio term
                    // (R - baseline) (+-xi / sigma) phi^T, averaged over the two.
                    let wp = (plus.ret - baseline) / (2.0 * p.sigma) * x;
                    let wm = -(minus.ret - baseline) / (2.0 * p.sigma) * x;
                    for (phi, w) in [(fp.get(t), wp), (fm.get(t), wm)] {
                        for (g, f) in row.iter_mut().zip(phi.into_iter().flatten()) {
                            *g += w * f;
                        }
                    }
                }
            }
            offset += ad * nf;
        }
    }
    Ok(ChunkSums {
        gradient: g,
        observations: obs,
        returns,
    })
}

/// One exploring episode: its return, observations, and the features of each step.
struct Rollout {
    ret: f64,
    history: Vec<f32>,
    phi: Vec<Vec<f64>>,
    buffers: Vec<Vec<f64>>,
}

impl Rollout {
    fn new(horizon: usize) -> Self {
        Self {
            ret: 0.0,
            history: Vec::new(),
            phi: Vec::with_capacity(horizon),
            buffers: Vec::new(),
        }
    }

    /// Plays `a_t = clip(W_t phi_t + sigma xi_t)` from `seed` to the episode's end.
    fn run<E: Env>(
        &mut self,
        env: &mut E,
        policy: &LinearPolicy,
        seed: u64,
        xi: &[f64],
        sigma: f64,
    ) -> Result<()> {
        let (od, ad) = (policy.obs_dim(), policy.act_dim());
        self.buffers.append(&mut self.phi);
        self.ret = 0.0;
        self.history = env.reset(seed).map_err(LinearPgError::env)?;
        check_observation(&self.history, od)?;
        let mut a = vec![0.0; ad];
        for t in 0.. {
            if t >= policy.horizon() {
                return Err(LinearPgError::Mismatch {
                    what: "an episode's length (the spec's horizon)",
                    expected: policy.horizon(),
                    found: t + 1,
                });
            }
            let mut phi = self.buffers.pop().unwrap_or_default();
            policy.features_into(t, &self.history, &mut phi);
            policy.mean_into(t, &phi, &mut a);
            for (a, x) in a.iter_mut().zip(&xi[t * ad..(t + 1) * ad]) {
                *a += sigma * x;
            }
            policy.clip(&mut a);
            self.phi.push(phi);
            let step = env.step(&a).map_err(LinearPgError::env)?;
            if !step.reward.is_finite() {
                return Err(LinearPgError::NonFinite {
                    what: "reward at step",
                    index: t,
                    value: step.reward,
                });
            }
            self.ret += step.reward;
            if step.terminated || step.truncated {
                break;
            }
            check_observation(&step.observation, od)?;
            self.history.extend_from_slice(&step.observation);
        }
        Ok(())
    }
}

fn check_observation(o: &[f32], obs_dim: usize) -> Result<()> {
    if o.len() != obs_dim {
        return Err(LinearPgError::Mismatch {
            what: "an observation",
            expected: obs_dim,
            found: o.len(),
        });
    }
    if let Some((index, &value)) = o.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(LinearPgError::NonFinite {
            what: "observation",
            index,
            value: f64::from(value),
        });
    }
    Ok(())
}
