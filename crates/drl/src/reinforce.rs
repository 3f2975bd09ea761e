//! REINFORCE (Williams 1992): a softmax policy trained on Monte-Carlo returns with a
//! baseline.

use candle_core::{D, Device, Tensor};
use candle_nn::optim::{AdamW, Optimizer, ParamsAdamW};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::env::{DiscreteEnv, Episode, argmax, check_env, rollout};
use crate::error::{DrlError, Result, check_finite, check_len, invalid};
use crate::mlp::Mlp;
use crate::{TrainStats, check_hidden, episode_seed};

/// The baseline `b` subtracted from the returns-to-go `G_t` of a batch of episodes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Baseline {
    /// No baseline: `A_t = G_t`.
    None,
    /// The mean of every `G_t` in the batch.
    MeanReturn,
    /// The mean over the batch's episodes of `G_t` at the same step `t` (over those
    /// episodes that lasted that long): a time-dependent baseline for fixed-horizon tasks.
    /// The default.
    #[default]
    PerStep,
}

/// Unchecked REINFORCE hyperparameters (serde: missing fields take their defaults, unknown
/// ones are rejected); validate with [`ReinforceParams::check`].
///
/// The defaults are a generic small-problem setting, not tuned to any environment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReinforceParams {
    /// Widths of the hidden `Linear + ReLU` layers of the policy network.
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub lr: f64,
    /// Discount factor `gamma` in `[0, 1]` of the returns-to-go.
    pub gamma: f64,
    /// Episodes per policy update.
    pub batch_episodes: usize,
    /// The baseline.
    pub baseline: Baseline,
    /// Divide the advantages of a batch by their standard deviation (when it is `> 0`).
    pub normalize_advantages: bool,
    /// Weight `beta >= 0` of the entropy bonus `beta H(pi(.|s))` (0: none).
    pub entropy_coef: f64,
    /// Episodes are cut after this many steps.
    pub max_episode_steps: usize,
}

impl Default for ReinforceParams {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            lr: 1e-3,
            gamma: 1.0,
            batch_episodes: 16,
            baseline: Baseline::PerStep,
            normalize_advantages: true,
            entropy_coef: 0.0,
            max_episode_steps: 1000,
        }
    }
}

/// Validated [`ReinforceParams`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ReinforceParams", into = "ReinforceParams")]
pub struct ReinforceConfig {
    params: ReinforceParams,
}

impl ReinforceParams {
    /// Validates every field; the error names the first offending one.
    pub fn check(self) -> Result<ReinforceConfig> {
        check_hidden(&self.hidden)?;
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(invalid("lr", self.lr, "finite, > 0"));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(invalid("gamma", self.gamma, "in [0, 1]"));
        }
        if self.batch_episodes == 0 {
            return Err(invalid("batch_episodes", 0, ">= 1"));
        }
        // The per-step baseline of a one-episode batch is that episode's own return at each
        // step, so every advantage would be 0 and the policy would never learn.
        if self.batch_episodes == 1 && self.baseline == Baseline::PerStep {
            return Err(invalid(
                "batch_episodes",
                1,
                ">= 2 with the per_step baseline (one episode is its own baseline: every advantage 0); or baseline = mean_return / none",
            ));
        }
        if !(self.entropy_coef.is_finite() && self.entropy_coef >= 0.0) {
            return Err(invalid("entropy_coef", self.entropy_coef, "finite, >= 0"));
        }
        if self.max_episode_steps == 0 {
            return Err(invalid("max_episode_steps", 0, ">= 1"));
        }
        Ok(ReinforceConfig { params: self })
    }
}

impl TryFrom<ReinforceParams> for ReinforceConfig {
    type Error = DrlError;
    fn try_from(p: ReinforceParams) -> Result<Self> {
        p.check()
    }
}

impl From<ReinforceConfig> for ReinforceParams {
    fn from(c: ReinforceConfig) -> Self {
        c.params
    }
}

impl ReinforceConfig {
    /// The validated parameters.
    pub fn params(&self) -> &ReinforceParams {
        &self.params
    }
}

/// Returns-to-go `G_t = sum_{k >= t} gamma^{k-t} r_k` of one episode.
pub fn returns_to_go(rewards: &[f64], gamma: f64) -> Vec<f64> {
    let mut g = vec![0.0; rewards.len()];
    let mut acc = 0.0;
    for t in (0..rewards.len()).rev() {
        acc = rewards[t] + gamma * acc;
        g[t] = acc;
    }
    g
}

/// Advantages `A_t = G_t - b` of a batch of return-to-go sequences, optionally divided by
/// their standard deviation; same layout as the input.
pub fn advantages(returns: &[Vec<f64>], baseline: Baseline, normalize: bool) -> Vec<Vec<f64>> {
    let n: usize = returns.iter().map(Vec::len).sum();
    let mut adv: Vec<Vec<f64>> = match baseline {
        Baseline::None => returns.to_vec(),
        Baseline::MeanReturn => {
            let mean = returns.iter().flatten().sum::<f64>() / n.max(1) as f64;
            returns
                .iter()
                .map(|g| g.iter().map(|x| x - mean).collect())
                .collect()
        }
        Baseline::PerStep => {
            let len = returns.iter().map(Vec::len).max().unwrap_or(0);
            let mut sum = vec![0.0; len];
            let mut count = vec![0usize; len];
            for g in returns {
                for (t, x) in g.iter().enumerate() {
                    sum[t] += x;
                    count[t] += 1;
                }
            }
            returns
                .iter()
                .map(|g| {
                    g.iter()
                        .enumerate()
                        .map(|(t, x)| x - sum[t] / count[t] as f64)
                        .collect()
                })
                .collect()
        }
    };
    if normalize && n > 1 {
        let mean = adv.iter().flatten().sum::<f64>() / n as f64;
        let var = adv
            .iter()
            .flatten()
            .map(|x| (x - mean).powi(2))
            .sum::<f64>()
            / n as f64;
        let std = var.sqrt();
        if std > 1e-12 {
            for a in adv.iter_mut().flatten() {
                *a /= std;
            }
        }
    }
    adv
}

/// A REINFORCE agent: a softmax policy `pi(a|s) = softmax(f_theta(s))_a`, Adam and its own
/// seeded random number generator.
#[derive(Debug)]
pub struct Reinforce {
    config: ReinforceConfig,
    obs_dim: usize,
    n_actions: usize,
    policy: Mlp,
    opt: AdamW,
    rng: ChaCha8Rng,
    updates: u64,
    episodes: u64,
}

impl Reinforce {
    /// A fresh agent; initial weights and action sampling come from
    /// `ChaCha8Rng::seed_from_u64(seed)`.
    pub fn new(
        config: ReinforceConfig,
        obs_dim: usize,
        n_actions: usize,
        seed: u64,
    ) -> Result<Self> {
        if obs_dim == 0 {
            return Err(invalid("obs_dim", obs_dim, ">= 1"));
        }
        if n_actions == 0 {
            return Err(invalid("n_actions", n_actions, ">= 1"));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let policy = Mlp::new(obs_dim, &config.params.hidden, n_actions, &mut rng)?;
        let opt = AdamW::new(
            policy.vars(),
            ParamsAdamW {
                lr: config.params.lr,
                weight_decay: 0.0,
                ..ParamsAdamW::default()
            },
        )?;
        Ok(Self {
            config,
            obs_dim,
            n_actions,
            policy,
            opt,
            rng,
            updates: 0,
            episodes: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ReinforceConfig {
        &self.config
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// Policy updates so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The policy network (its outputs are the logits).
    pub fn policy_network(&self) -> &Mlp {
        &self.policy
    }

    /// `pi(.|s)`.
    pub fn probabilities(&self, obs: &[f32]) -> Result<Vec<f64>> {
        check_len("observation", self.obs_dim, obs.len())?;
        check_finite("observation", obs)?;
        let logits = self.policy.eval_one(obs)?;
        check_finite("policy logits", &logits)?;
        let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let e: Vec<f64> = logits.iter().map(|&l| f64::from(l - max).exp()).collect();
        let z: f64 = e.iter().sum();
        Ok(e.into_iter().map(|x| x / z).collect())
    }

    /// The most likely action `argmax_a pi(a|s)` (the first of equal ones).
    pub fn greedy_action(&self, obs: &[f32]) -> Result<usize> {
        check_len("observation", self.obs_dim, obs.len())?;
        let logits = self.policy.eval_one(obs)?;
        argmax(&logits).ok_or(DrlError::NonFinite {
            what: "policy logits",
            index: 0,
        })
    }

    /// An action sampled from `pi(.|s)` with the agent's RNG.
    pub fn sample_action(&mut self, obs: &[f32]) -> Result<usize> {
        let probs = self.probabilities(obs)?;
        let u: f64 = self.rng.random();
        let mut acc = 0.0;
        for (a, p) in probs.iter().enumerate() {
            acc += p;
            if u < acc {
                return Ok(a);
            }
        }
        Ok(self.n_actions - 1)
    }

    /// One policy-gradient step on a batch of episodes:
    /// `L = -(1/N) sum_{i,t} A_{i,t} log pi(a_{i,t}|s_{i,t}) - beta (1/N) sum_{i,t} H(pi(.|s_{i,t}))`
    /// with `N` the number of steps in the batch. Returns `L`.
    pub fn update(&mut self, episodes: &[Episode]) -> Result<f64> {
        let p = &self.config.params;
        // Episode's fields are public: check the shapes before indexing by step.
        for e in episodes {
            check_len(
                "episode actions (one per reward)",
                e.rewards.len(),
                e.actions.len(),
            )?;
            if e.observations.len() <= e.rewards.len() {
                return Err(DrlError::DimensionMismatch {
                    what: "episode observations (one more than the rewards)",
                    expected: e.rewards.len() + 1,
                    got: e.observations.len(),
                });
            }
        }
        let returns: Vec<Vec<f64>> = episodes
            .iter()
            .map(|e| returns_to_go(&e.rewards, p.gamma))
            .collect();
        let adv = advantages(&returns, p.baseline, p.normalize_advantages);
        let n: usize = adv.iter().map(Vec::len).sum();
        if n == 0 {
            return Err(DrlError::DimensionMismatch {
                what: "policy-gradient batch (no steps)",
                expected: 1,
                got: 0,
            });
        }
        let (d, na) = (self.obs_dim, self.n_actions);
        let mut obs = Vec::with_capacity(n * d);
        let mut weights = vec![0f32; n * na];
        let mut row = 0;
        for (e, a) in episodes.iter().zip(&adv) {
            for (t, &adv_t) in a.iter().enumerate() {
                let o = &e.observations[t];
                check_len("observation", d, o.len())?;
                obs.extend_from_slice(o);
                let act = e.actions[t];
                if act >= na {
                    return Err(DrlError::InvalidAction {
                        action: act,
                        n_actions: na,
                    });
                }
                weights[row * na + act] = adv_t as f32;
                row += 1;
            }
        }
        let obs = Tensor::from_vec(obs, (n, d), &Device::Cpu)?;
        let weights = Tensor::from_vec(weights, (n, na), &Device::Cpu)?;
        let logits = self.policy.forward(&obs)?;
        let logp = candle_nn::ops::log_softmax(&logits, D::Minus1)?;
        let pg = (logp.mul(&weights)?.sum_all()? * (-1.0 / n as f64))?;
        let loss = if p.entropy_coef > 0.0 {
            let probs = logp.exp()?;
            let neg_entropy = ((probs * &logp)?.sum_all()? * (1.0 / n as f64))?;
            (pg + (neg_entropy * p.entropy_coef)?)?
        } else {
            pg
        };
        let value = f64::from(loss.to_scalar::<f32>()?);
        if !value.is_finite() {
            return Err(DrlError::NonFiniteLoss {
                which: "policy",
                update: self.updates,
            });
        }
        let grads = loss.backward()?;
        self.opt.step(&grads)?;
        self.updates += 1;
        Ok(value)
    }

    /// Trains for `episodes` episodes, sampling actions from the policy and updating after
    /// every `batch_episodes` episodes (and once more on a final partial batch). The
    /// agent's `k`-th episode overall is reset with [`episode_seed`]`(seed, k)`.
    pub fn train<E: DiscreteEnv>(
        &mut self,
        env: &mut E,
        episodes: usize,
        seed: u64,
    ) -> Result<TrainStats> {
        check_env(env, self.obs_dim, self.n_actions)?;
        let (max_steps, per_batch) = (
            self.config.params.max_episode_steps,
            self.config.params.batch_episodes,
        );
        let mut stats = TrainStats::default();
        let mut batch = Vec::with_capacity(per_batch);
        let mut loss_sum = 0.0;
        for k in 0..episodes {
            let ep_seed = episode_seed(seed, self.episodes);
            let ep = rollout(env, ep_seed, max_steps, |o| self.sample_action(o))?;
            self.episodes += 1;
            stats.episodes += 1;
            stats.env_steps += ep.actions.len() as u64;
            stats.returns.push(ep.total_reward());
            batch.push(ep);
            if batch.len() == per_batch || k + 1 == episodes {
                loss_sum += self.update(&batch)?;
                stats.updates += 1;
                batch.clear();
            }
        }
        stats.mean_loss = (stats.updates > 0).then(|| loss_sum / stats.updates as f64);
        Ok(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::toy::{Chain, Contextual};

    #[test]
    fn params_are_validated_by_name() {
        let bad = |p: ReinforceParams| match p.check() {
            Err(DrlError::InvalidParameter { field, .. }) => field,
            other => panic!("expected an invalid parameter, got {other:?}"),
        };
        let base = ReinforceParams::default();
        assert_eq!(
            bad(ReinforceParams {
                lr: -1.0,
                ..base.clone()
            }),
            "lr"
        );
        assert_eq!(
            bad(ReinforceParams {
                gamma: -0.1,
                ..base.clone()
            }),
            "gamma"
        );
        assert_eq!(
            bad(ReinforceParams {
                batch_episodes: 0,
                ..base.clone()
            }),
            "batch_episodes"
        );
        assert_eq!(
            bad(ReinforceParams {
                batch_episodes: 1,
                baseline: Baseline::PerStep,
                ..base.clone()
            }),
            "batch_episodes"
        );
        assert!(
            ReinforceParams {
                batch_episodes: 1,
                baseline: Baseline::MeanReturn,
                ..base.clone()
            }
            .check()
            .is_ok()
        );
        assert_eq!(
            bad(ReinforceParams {
                entropy_coef: f64::NAN,
                ..base.clone()
            }),
            "entropy_coef"
        );
        assert_eq!(
            bad(ReinforceParams {
                hidden: vec![0],
                ..base.clone()
            }),
            "hidden"
        );
        assert_eq!(
            bad(ReinforceParams {
                max_episode_steps: 0,
                ..base.clone()
            }),
            "max_episode_steps"
        );
        let cfg = base.check().unwrap();
        let json = serde_json::to_string(&cfg).unwrap();
        assert_eq!(serde_json::from_str::<ReinforceConfig>(&json).unwrap(), cfg);
        assert!(serde_json::from_str::<ReinforceConfig>(r#"{"batch_episodes": 0}"#).is_err());
        assert!(Reinforce::new(cfg, 3, 0, 0).is_err());
    }

    #[test]
    fn returns_and_baselines_by_hand() {
        // r = (1, 0, 2), gamma = 0.5: G = (1 + 0 + 0.5, 0 + 1, 2) = (1.5, 1, 2).
        assert_eq!(returns_to_go(&[1.0, 0.0, 2.0], 0.5), vec![1.5, 1.0, 2.0]);
        let g = vec![vec![1.0, 3.0], vec![3.0]];
        assert_eq!(advantages(&g, Baseline::None, false), g);
        // Mean of all G: 7/3.
        let m = advantages(&g, Baseline::MeanReturn, false);
        assert!((m[0][0] - (1.0 - 7.0 / 3.0)).abs() < 1e-12);
        // Per step: b_0 = 2 (two episodes), b_1 = 3 (one).
        assert_eq!(
            advantages(&g, Baseline::PerStep, false),
            vec![vec![-1.0, 0.0], vec![1.0]]
        );
        // Normalised: divided by the population std of (-1, 0, 1) = sqrt(2/3).
        let s = advantages(&g, Baseline::PerStep, true);
        assert!((s[0][0] + 1.0 / (2f64 / 3.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn malformed_episodes_are_typed_errors_and_leave_the_policy_alone() {
        let cfg = ReinforceParams::default().check().unwrap();
        let mut agent = Reinforce::new(cfg, 2, 3, 1).unwrap();
        let before = agent.probabilities(&[0.5, -0.5]).unwrap();
        let ok = Episode {
            observations: vec![vec![0.0; 2]; 3],
            actions: vec![0, 1],
            rewards: vec![1.0, 0.0],
            done: true,
        };
        let too_few_observations = Episode {
            observations: vec![vec![0.0; 2]; 2],
            ..ok.clone()
        };
        let too_few_actions = Episode {
            actions: vec![0],
            ..ok.clone()
        };
        for bad in [too_few_observations, too_few_actions] {
            let err = agent.update(&[ok.clone(), bad]).unwrap_err();
            assert!(matches!(err, DrlError::DimensionMismatch { .. }), "{err:?}");
        }
        assert_eq!(agent.updates(), 0);
        assert_eq!(agent.probabilities(&[0.5, -0.5]).unwrap(), before);
        agent.update(&[ok]).unwrap();
        assert_eq!(agent.updates(), 1);
    }

    #[test]
    fn solves_a_contextual_bandit() {
        let cfg = ReinforceParams {
            hidden: vec![16],
            lr: 3e-2,
            batch_episodes: 8,
            baseline: Baseline::MeanReturn,
            ..ReinforceParams::default()
        }
        .check()
        .unwrap();
        let mut env = Contextual { k: 4, context: 0 };
        let mut agent = Reinforce::new(cfg, 4, 4, 5).unwrap();
        agent.train(&mut env, 800, 2).unwrap();
        for c in 0..4 {
            let mut o = vec![0.0; 4];
            o[c] = 1.0;
            assert_eq!(agent.greedy_action(&o).unwrap(), (c + 1) % 4, "context {c}");
            let p = agent.probabilities(&o).unwrap();
            assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-9);
            assert!(p[(c + 1) % 4] > 0.8, "{p:?}");
        }
    }

    #[test]
    fn solves_a_chain_deterministically() {
        let cfg = ReinforceParams {
            hidden: vec![32],
            lr: 1e-2,
            batch_episodes: 8,
            entropy_coef: 0.01,
            max_episode_steps: 30,
            ..ReinforceParams::default()
        }
        .check()
        .unwrap();
        let run = || {
            let mut env = Chain::new(6, 30);
            let mut agent = Reinforce::new(cfg.clone(), 7, 2, 9).unwrap();
            let stats = agent.train(&mut env, 300, 4).unwrap();
            assert_eq!((stats.episodes, stats.updates), (300, 38));
            let ep = rollout(&mut env, 0, 30, |o| agent.greedy_action(o)).unwrap();
            (ep, agent.policy_network().flat_params().unwrap())
        };
        let (ep, w) = run();
        assert!(
            ep.done && ep.actions.iter().all(|&a| a == 1),
            "{:?}",
            ep.actions
        );
        assert_eq!(run(), (ep, w));
    }
}
