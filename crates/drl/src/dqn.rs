//! Deep Q-learning (Mnih et al. 2015) with experience replay, a target network,
//! epsilon-greedy exploration with linear decay and optional double-Q targets
//! (van Hasselt et al. 2016).

use candle_core::{Device, Tensor};
use candle_nn::optim::{AdamW, Optimizer, ParamsAdamW};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::env::{DiscreteEnv, argmax, check_env, checked_reset, checked_step};
use crate::error::{DrlError, Result, check_finite, check_len, invalid};
use crate::mlp::Mlp;
use crate::replay::{ReplayBuffer, Transition};
use crate::{TrainStats, check_hidden, episode_seed};

/// The regression loss of the temporal-difference error `delta = Q(s, a) - y`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QLoss {
    /// Huber (smooth L1) with threshold [`DqnParams::huber_delta`]: `delta^2 / 2` inside,
    /// linear outside. The default, as in the DQN paper's error clipping.
    #[default]
    Huber,
    /// Mean squared error `delta^2`.
    Mse,
}

/// Unchecked DQN hyperparameters. Build one (field by field, or from JSON/TOML via serde:
/// missing fields take their defaults, unknown ones are rejected), then [`DqnParams::check`].
///
/// The defaults are a generic small-problem setting, not tuned to any environment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DqnParams {
    /// Widths of the hidden `Linear + ReLU` layers of the Q-network.
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub lr: f64,
    /// Discount factor `gamma` in `[0, 1]`.
    pub gamma: f64,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Replay capacity in transitions (FIFO).
    pub buffer_capacity: usize,
    /// Environment steps before the first update.
    pub learning_starts: usize,
    /// One update every this many environment steps (after `learning_starts`).
    pub train_every: usize,
    /// Copy the online network into the target network every this many updates.
    pub target_update_every: usize,
    /// Exploration rate at step 0, in `[0, 1]`.
    pub eps_start: f64,
    /// Exploration rate after the decay, in `[0, 1]`.
    pub eps_end: f64,
    /// Environment steps of the linear decay from `eps_start` to `eps_end`.
    pub eps_decay_steps: usize,
    /// TD loss.
    pub loss: QLoss,
    /// Threshold of the Huber loss (`> 0`).
    pub huber_delta: f64,
    /// Double-Q targets: the online network picks `a'`, the target network values it.
    pub double_q: bool,
    /// Episodes are cut after this many steps (a truncation: still bootstrapped).
    pub max_episode_steps: usize,
}

impl Default for DqnParams {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            lr: 1e-3,
            gamma: 0.99,
            batch_size: 64,
            buffer_capacity: 50_000,
            learning_starts: 500,
            train_every: 1,
            target_update_every: 250,
            eps_start: 1.0,
            eps_end: 0.05,
            eps_decay_steps: 10_000,
            loss: QLoss::Huber,
            huber_delta: 1.0,
            double_q: true,
            max_episode_steps: 1000,
        }
    }
}

/// Validated [`DqnParams`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
// Deserialising goes through the params and `check()`, so a config is always valid.
#[serde(try_from = "DqnParams", into = "DqnParams")]
pub struct DqnConfig {
    params: DqnParams,
}

impl DqnParams {
    /// Validates every field; the error names the first offending one.
    pub fn check(self) -> Result<DqnConfig> {
        check_hidden(&self.hidden)?;
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(invalid("lr", self.lr, "finite, > 0"));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(invalid("gamma", self.gamma, "in [0, 1]"));
        }
        for (field, v) in [
            ("batch_size", self.batch_size),
            ("buffer_capacity", self.buffer_capacity),
            ("train_every", self.train_every),
            ("target_update_every", self.target_update_every),
            ("max_episode_steps", self.max_episode_steps),
        ] {
            if v == 0 {
                return Err(invalid(field, v, ">= 1"));
            }
        }
        if !(0.0..=1.0).contains(&self.eps_start) {
            return Err(invalid("eps_start", self.eps_start, "in [0, 1]"));
        }
        if !(0.0..=1.0).contains(&self.eps_end) {
            return Err(invalid("eps_end", self.eps_end, "in [0, 1]"));
        }
        if !(self.huber_delta.is_finite() && self.huber_delta > 0.0) {
            return Err(invalid("huber_delta", self.huber_delta, "finite, > 0"));
        }
        Ok(DqnConfig { params: self })
    }
}

impl TryFrom<DqnParams> for DqnConfig {
    type Error = DrlError;
    fn try_from(p: DqnParams) -> Result<Self> {
        p.check()
    }
}

impl From<DqnConfig> for DqnParams {
    fn from(c: DqnConfig) -> Self {
        c.params
    }
}

impl DqnConfig {
    /// The validated parameters.
    pub fn params(&self) -> &DqnParams {
        &self.params
    }
}

/// A DQN agent: online and target Q-networks `Q(s, .) in R^{n_actions}`, Adam, a replay
/// buffer and its own seeded random number generator.
#[derive(Debug)]
pub struct Dqn {
    config: DqnConfig,
    obs_dim: usize,
    n_actions: usize,
    online: Mlp,
    target: Mlp,
    opt: AdamW,
    buffer: ReplayBuffer,
    rng: ChaCha8Rng,
    env_steps: u64,
    updates: u64,
    episodes: u64,
}

impl Dqn {
    /// A fresh agent. Initial weights (target = online), exploration and replay sampling
    /// all come from `ChaCha8Rng::seed_from_u64(seed)`.
    pub fn new(config: DqnConfig, obs_dim: usize, n_actions: usize, seed: u64) -> Result<Self> {
        if obs_dim == 0 {
            return Err(invalid("obs_dim", obs_dim, ">= 1"));
        }
        if n_actions == 0 {
            return Err(invalid("n_actions", n_actions, ">= 1"));
        }
        let p = &config.params;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let online = Mlp::new(obs_dim, &p.hidden, n_actions, &mut rng)?;
        let target = Mlp::new(obs_dim, &p.hidden, n_actions, &mut rng)?;
        target.copy_from(&online)?;
        let opt = AdamW::new(
            online.vars(),
            ParamsAdamW {
                lr: p.lr,
                weight_decay: 0.0,
                ..ParamsAdamW::default()
            },
        )?;
        let buffer = ReplayBuffer::new(obs_dim, n_actions, p.buffer_capacity)?;
        Ok(Self {
            config,
            obs_dim,
            n_actions,
            online,
            target,
            opt,
            buffer,
            rng,
            env_steps: 0,
            updates: 0,
            episodes: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DqnConfig {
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

    /// Environment steps taken in [`Dqn::train`] so far.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Gradient updates so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The online Q-network.
    pub fn q_network(&self) -> &Mlp {
        &self.online
    }

    /// The replay buffer.
    pub fn buffer(&self) -> &ReplayBuffer {
        &self.buffer
    }

    /// The current exploration rate: linear from `eps_start` to `eps_end` over
    /// `eps_decay_steps` environment steps, then constant.
    pub fn epsilon(&self) -> f64 {
        let p = &self.config.params;
        if p.eps_decay_steps == 0 {
            return p.eps_end;
        }
        let frac = (self.env_steps as f64 / p.eps_decay_steps as f64).min(1.0);
        p.eps_start + frac * (p.eps_end - p.eps_start)
    }

    /// `Q(s, .)` of the online network.
    pub fn q_values(&self, obs: &[f32]) -> Result<Vec<f32>> {
        check_len("observation", self.obs_dim, obs.len())?;
        check_finite("observation", obs)?;
        self.online.eval_one(obs)
    }

    /// The greedy action `argmax_a Q(s, a)` (the first of equal values).
    pub fn greedy_action(&self, obs: &[f32]) -> Result<usize> {
        let q = self.q_values(obs)?;
        argmax(&q).ok_or(DrlError::NonFinite {
            what: "Q-values",
            index: 0,
        })
    }

    /// An epsilon-greedy action at the current [`Dqn::epsilon`] (draws from the agent's RNG).
    pub fn explore_action(&mut self, obs: &[f32]) -> Result<usize> {
        if self.rng.random::<f64>() < self.epsilon() {
            Ok(self.rng.random_range(0..self.n_actions))
        } else {
            self.greedy_action(obs)
        }
    }

    /// Stores a transition and advances the step counter (and so the exploration decay),
    /// without updating: for a loop that schedules the updates itself.
    pub fn store(&mut self, t: &Transition<'_>) -> Result<()> {
        self.buffer.push(t)?;
        self.env_steps += 1;
        Ok(())
    }

    /// A uniformly random action index (draws from the agent's RNG).
    pub fn random_action(&mut self) -> usize {
        self.rng.random_range(0..self.n_actions)
    }

    /// Stores a transition, advances the step counter and, on schedule, performs one update
    /// (and the target copy). Returns the loss of the update when one happened. This is one
    /// step of [`Dqn::train`], exposed for custom loops.
    pub fn observe(&mut self, t: &Transition<'_>) -> Result<Option<f64>> {
        self.store(t)?;
        let p = &self.config.params;
        if self.env_steps < p.learning_starts as u64
            || !self.env_steps.is_multiple_of(p.train_every as u64)
        {
            return Ok(None);
        }
        self.update().map(Some)
    }

    /// One gradient step on a sampled mini-batch:
    /// `y = r + gamma (1 - terminal) Q'(s', a*)` with `a* = argmax_a Q(s', a)` (double Q) or
    /// `argmax_a Q'(s', a)`, then Adam on the loss of `Q(s, a) - y`. Returns the loss.
    pub fn update(&mut self) -> Result<f64> {
        let p = &self.config.params;
        let (bsz, d, na) = (p.batch_size, self.obs_dim, self.n_actions);
        let b = self.buffer.sample(bsz, &mut self.rng)?;
        let next = Tensor::from_vec(b.next_obs, (bsz, d), &Device::Cpu)?;
        let q_next_target = self.target.forward_detached(&next)?.to_vec2::<f32>()?;
        let q_next_online = if p.double_q {
            Some(self.online.forward_detached(&next)?.to_vec2::<f32>()?)
        } else {
            None
        };
        let mut y = Vec::with_capacity(bsz);
        let mut mask = vec![0f32; bsz * na];
        for i in 0..bsz {
            let chooser = q_next_online.as_ref().unwrap_or(&q_next_target);
            let a_star = argmax(&chooser[i]).ok_or(DrlError::NonFiniteLoss {
                which: "q",
                update: self.updates,
            })?;
            let bootstrap = q_next_target[i][a_star];
            y.push(b.rewards[i] + p.gamma as f32 * (1.0 - b.terminal[i]) * bootstrap);
            mask[i * na + b.actions[i]] = 1.0;
        }
        let obs = Tensor::from_vec(b.obs, (bsz, d), &Device::Cpu)?;
        let mask = Tensor::from_vec(mask, (bsz, na), &Device::Cpu)?;
        let y = Tensor::from_vec(y, bsz, &Device::Cpu)?;
        let q_sa = (self.online.forward(&obs)? * mask)?.sum(1)?;
        let loss = match p.loss {
            QLoss::Huber => candle_nn::loss::huber(&q_sa, &y, p.huber_delta)?,
            QLoss::Mse => candle_nn::loss::mse(&q_sa, &y)?,
        };
        let value = f64::from(loss.to_scalar::<f32>()?);
        if !value.is_finite() {
            return Err(DrlError::NonFiniteLoss {
                which: "q",
                update: self.updates,
            });
        }
        let grads = loss.backward()?;
        self.opt.step(&grads)?;
        self.updates += 1;
        if self.updates.is_multiple_of(p.target_update_every as u64) {
            self.target.copy_from(&self.online)?;
        }
        Ok(value)
    }

    /// Trains for `episodes` episodes. The agent's `k`-th episode overall is reset with
    /// [`episode_seed`]`(seed, k)`, so consecutive calls continue the sequence.
    pub fn train<E: DiscreteEnv>(
        &mut self,
        env: &mut E,
        episodes: usize,
        seed: u64,
    ) -> Result<TrainStats> {
        check_env(env, self.obs_dim, self.n_actions)?;
        let max_steps = self.config.params.max_episode_steps;
        let mut stats = TrainStats::default();
        let mut loss_sum = 0.0;
        let mut n_loss = 0u64;
        for _ in 0..episodes {
            let mut obs = checked_reset(env, episode_seed(seed, self.episodes))?;
            let mut ret = 0.0;
            for _ in 0..max_steps {
                let a = self.explore_action(&obs)?;
                let step = checked_step(env, a)?;
                ret += step.reward;
                let loss = self.observe(&Transition {
                    obs: &obs,
                    action: a,
                    reward: step.reward,
                    next_obs: &step.observation,
                    terminal: step.done,
                })?;
                if let Some(l) = loss {
                    loss_sum += l;
                    n_loss += 1;
                }
                stats.env_steps += 1;
                obs = step.observation;
                if step.done {
                    break;
                }
            }
            self.episodes += 1;
            stats.episodes += 1;
            stats.returns.push(ret);
        }
        stats.updates = n_loss;
        stats.mean_loss = (n_loss > 0).then(|| loss_sum / n_loss as f64);
        Ok(stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::rollout;
    use crate::env::toy::{Chain, Contextual};

    #[test]
    fn params_are_validated_by_name() {
        let bad = |p: DqnParams| match p.check() {
            Err(DrlError::InvalidParameter { field, .. }) => field,
            other => panic!("expected an invalid parameter, got {other:?}"),
        };
        let base = DqnParams::default();
        assert_eq!(
            bad(DqnParams {
                lr: 0.0,
                ..base.clone()
            }),
            "lr"
        );
        assert_eq!(
            bad(DqnParams {
                lr: f64::NAN,
                ..base.clone()
            }),
            "lr"
        );
        assert_eq!(
            bad(DqnParams {
                gamma: 1.5,
                ..base.clone()
            }),
            "gamma"
        );
        assert_eq!(
            bad(DqnParams {
                batch_size: 0,
                ..base.clone()
            }),
            "batch_size"
        );
        assert_eq!(
            bad(DqnParams {
                hidden: vec![8, 0],
                ..base.clone()
            }),
            "hidden"
        );
        assert_eq!(
            bad(DqnParams {
                eps_end: -0.1,
                ..base.clone()
            }),
            "eps_end"
        );
        assert_eq!(
            bad(DqnParams {
                huber_delta: 0.0,
                ..base.clone()
            }),
            "huber_delta"
        );
        assert_eq!(
            bad(DqnParams {
                target_update_every: 0,
                ..base.clone()
            }),
            "target_update_every"
        );
        assert!(base.clone().check().is_ok());
        // Deserialisation goes through check(), and unknown fields are rejected.
        let json = serde_json::to_string(&base.check().unwrap()).unwrap();
        assert!(serde_json::from_str::<DqnConfig>(&json).is_ok());
        assert!(serde_json::from_str::<DqnConfig>(r#"{"lr": -1.0}"#).is_err());
        assert!(serde_json::from_str::<DqnParams>(r#"{"learning_rate": 1.0}"#).is_err());
        let cfg = DqnParams::default().check().unwrap();
        assert!(Dqn::new(cfg.clone(), 0, 2, 0).is_err());
        assert!(Dqn::new(cfg, 2, 0, 0).is_err());
    }

    #[test]
    fn epsilon_decays_linearly() {
        let cfg = DqnParams {
            eps_start: 1.0,
            eps_end: 0.1,
            eps_decay_steps: 10,
            learning_starts: 1_000,
            ..DqnParams::default()
        }
        .check()
        .unwrap();
        let mut agent = Dqn::new(cfg, 8, 2, 0).unwrap();
        assert_eq!(agent.epsilon(), 1.0);
        // The goal of a 7-cell corridor is out of reach in 5 steps: every episode has 5.
        agent.train(&mut Chain::new(7, 5), 1, 0).unwrap();
        assert_eq!(agent.env_steps(), 5);
        assert!((agent.epsilon() - 0.55).abs() < 1e-12);
        agent.train(&mut Chain::new(7, 5), 2, 0).unwrap();
        assert!((agent.epsilon() - 0.1).abs() < 1e-12);
        // No update before learning_starts.
        assert_eq!(agent.updates(), 0);
    }

    fn chain_params() -> DqnConfig {
        DqnParams {
            hidden: vec![32],
            lr: 3e-3,
            gamma: 0.95,
            batch_size: 32,
            learning_starts: 100,
            target_update_every: 50,
            eps_decay_steps: 1_500,
            max_episode_steps: 30,
            ..DqnParams::default()
        }
        .check()
        .unwrap()
    }

    #[test]
    fn solves_a_chain_deterministically() {
        // Reaching the end of an 8-cell corridor needs 7 "right" moves in a row; a uniformly
        // random walk rarely does it within 30 steps. Optimal return 1 - 0.06 = 0.94.
        let run = |seed| {
            let mut env = Chain::new(8, 30);
            let mut agent = Dqn::new(chain_params(), 9, 2, seed).unwrap();
            let stats = agent.train(&mut env, 150, seed).unwrap();
            assert_eq!(stats.episodes, 150);
            assert!(stats.updates > 0 && stats.mean_loss.is_some());
            let ep = rollout(&mut env, 0, 30, |o| agent.greedy_action(o)).unwrap();
            (ep, agent.q_network().flat_params().unwrap())
        };
        let (ep, w) = run(7);
        assert!(
            ep.done,
            "greedy policy did not reach the goal: {:?}",
            ep.actions
        );
        assert!(
            (ep.total_reward() - 0.94).abs() < 1e-9,
            "{}",
            ep.total_reward()
        );
        let (ep2, w2) = run(7);
        assert_eq!(ep, ep2);
        assert_eq!(w, w2, "same seed, same weights");
    }

    #[test]
    fn solves_a_contextual_bandit() {
        let cfg = DqnParams {
            hidden: vec![16],
            lr: 1e-2,
            gamma: 0.0,
            batch_size: 32,
            learning_starts: 32,
            eps_decay_steps: 300,
            ..DqnParams::default()
        }
        .check()
        .unwrap();
        let mut env = Contextual { k: 4, context: 0 };
        let mut agent = Dqn::new(cfg, 4, 4, 3).unwrap();
        agent.train(&mut env, 600, 11).unwrap();
        for c in 0..4 {
            let mut o = vec![0.0; 4];
            o[c] = 1.0;
            assert_eq!(agent.greedy_action(&o).unwrap(), (c + 1) % 4, "context {c}");
        }
    }

    #[test]
    fn mismatched_environments_are_rejected() {
        let mut agent = Dqn::new(chain_params(), 5, 2, 0).unwrap();
        let e = agent.train(&mut Chain::new(8, 30), 1, 0).unwrap_err();
        assert!(matches!(e, DrlError::DimensionMismatch { .. }), "{e}");
        assert!(agent.greedy_action(&[0.0; 4]).is_err());
    }
}
