//! The TD3 agent: six networks, two optimisers, its replay buffer, and acting. The update
//! is in `update.rs`, batch building in `batching.rs`, files in `checkpoint.rs`.

use std::collections::HashMap;

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::adam::{Adam, AdamParams};
use crate::batching::{Rows, policy_actions};
use crate::buffer::{History, ReplayBuffer, Transition};
use crate::config::{ActionBounds, Batching, Td3Config, Td3Params};
use crate::error::{Result, Td3Error, check_len};
use crate::nets::{Net, Role, param_count};
use crate::update::PolyakOp;

/// What one [`Agent::update`] did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct UpdateStats {
    /// Sum of the two critics' mean squared TD errors.
    pub critic_loss: f32,
    /// `-Q1(o, mu(o, h), h).mean()` when this update included the delayed actor step.
    pub actor_loss: Option<f32>,
    /// Mean of `Q1(o, a, h)` over the batch (before the critic step).
    pub q_mean: f32,
    /// Zero-based index of this update.
    pub update_index: u64,
}

pub(crate) const NET_NAMES: [&str; 3] = ["actor", "critic1", "critic2"];
/// Largest accepted observation or action size.
const MAX_DIM: usize = 1 << 20;
/// Largest accepted parameter count of actor + two critics (1 GiB of `f32`).
const MAX_PARAMS: u128 = 1 << 28;
/// Largest `batch_size * history_len * (obs_dim + act_dim)`: one sampled batch's history
/// windows (two f32 arrays of that many entries, 1 GiB each at the limit).
const MAX_BATCH_HISTORY: u128 = 1 << 28;

pub(crate) fn lock(vm: &VarMap) -> std::sync::MutexGuard<'_, HashMap<String, Var>> {
    // A poisoned lock only means another thread panicked; the map itself is intact.
    vm.data().lock().unwrap_or_else(|e| e.into_inner())
}

/// Name-sorted `(name, var)` pairs of `vm` whose name starts with `prefix`.
pub(crate) fn sorted_vars(vm: &VarMap, prefix: &str) -> Vec<(String, Var)> {
    let mut v: Vec<(String, Var)> = lock(vm)
        .iter()
        .filter(|(k, _)| k.starts_with(prefix))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Builds the three networks named actor/critic1/critic2 in `vm`.
fn build_nets(
    vm: &VarMap,
    p: &Td3Params,
    obs_dim: usize,
    bounds: &ActionBounds,
    rng: &mut ChaCha8Rng,
) -> Result<[Net; 3]> {
    Ok([
        Net::new(vm, NET_NAMES[0], Role::Actor, p, obs_dim, bounds, rng)?,
        Net::new(vm, NET_NAMES[1], Role::Critic, p, obs_dim, bounds, rng)?,
        Net::new(vm, NET_NAMES[2], Role::Critic, p, obs_dim, bounds, rng)?,
    ])
}

/// The twin critics' value estimates for one (observation, history, action) row
/// ([`Agent::q_values`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QValues {
    /// The first critic's estimate (the one the actor ascends).
    pub q1: f64,
    /// The second critic's estimate.
    pub q2: f64,
}

/// The Adam step sizes of the actor and of the twin critics
/// ([`Agent::learning_rates`], [`Agent::set_learning_rates`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearningRates {
    /// The actor's step size.
    pub actor: f64,
    /// The critics' step size.
    pub critic: f64,
}

/// A memory-based TD3 agent: actor `mu`, twin critics `Q1`, `Q2`, their targets, Adam, and
/// the replay buffer it learns from (capacity [`Td3Params::buffer_capacity`]).
pub struct Agent {
    pub(crate) config: Td3Config,
    pub(crate) obs_dim: usize,
    pub(crate) bounds: ActionBounds,
    pub(crate) nets: [Net; 3],
    pub(crate) targets: [Net; 3],
    pub(crate) online: VarMap,
    pub(crate) target: VarMap,
    pub(crate) actor_opt: Adam,
    pub(crate) critic_opt: Adam,
    pub(crate) rng: ChaCha8Rng,
    pub(crate) updates: u64,
    pub(crate) low: Tensor,
    pub(crate) high: Tensor,
    /// The transitions it learns from ([`Agent::record`]).
    pub(crate) buffer: ReplayBuffer,
}

impl std::fmt::Debug for Agent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Agent")
            .field("config", &self.config)
            .field("obs_dim", &self.obs_dim)
            .field("bounds", &self.bounds)
            .field("updates", &self.updates)
            .finish_non_exhaustive()
    }
}

/// Dimension and parameter-count limits shared by [`Agent::new`] and [`Policy::load`]: they
/// keep corrupt checkpoints and absurd configurations from requesting huge allocations.
pub(crate) fn check_sizes(
    p: &Td3Params,
    obs_dim: usize,
    bounds: &ActionBounds,
    roles: &[Role],
) -> Result<()> {
    for (field, v) in [("obs_dim", obs_dim), ("act_dim", bounds.dim())] {
        if v == 0 || v > MAX_DIM {
            return Err(Td3Error::InvalidParameter {
                field,
                value: v.to_string(),
                expected: "in 1..=1048576",
            });
        }
    }
    let total: u128 = roles
        .iter()
        .map(|&r| param_count(p, obs_dim, bounds.dim(), r))
        .sum();
    if total > MAX_PARAMS {
        return Err(Td3Error::InvalidParameter {
            field: "hidden",
            value: format!("{total} parameters per network set"),
            expected: "networks with at most 2^28 parameters in all",
        });
    }
    Ok(())
}

impl Agent {
    /// Checks, without allocating anything, that an agent of `config` can be built for
    /// observations of `obs_dim` and actions of `act_dim` entries: sizes within limits, at
    /// most `2^28` parameters, and a batch's history windows of at most `2^28` entries.
    ///
    /// # Errors
    /// [`Td3Error::InvalidParameter`] naming the size or field.
    pub fn check_dims(config: &Td3Config, obs_dim: usize, act_dim: usize) -> Result<()> {
        let bounds = ActionBounds {
            low: vec![-1.0; act_dim.min(MAX_DIM + 1)],
            high: vec![1.0; act_dim.min(MAX_DIM + 1)],
        };
        check_sizes(
            config.params(),
            obs_dim,
            &bounds,
            &[Role::Actor, Role::Critic, Role::Critic],
        )?;
        let history = config.params().batch_size as u128
            * config.params().history_len as u128
            * (obs_dim + act_dim) as u128;
        if history > MAX_BATCH_HISTORY {
            return Err(Td3Error::InvalidParameter {
                field: "batch_size",
                value: format!("{history} history entries per batch"),
                expected: "batch_size * history_len * (obs_dim + act_dim) <= 2^28",
            });
        }
        Ok(())
    }

    /// A fresh agent; weights and all later noise come from `ChaCha8Rng::seed_from_u64(seed)`.
    /// Targets start as exact copies of the online networks.
    pub fn new(config: Td3Config, obs_dim: usize, bounds: ActionBounds) -> Result<Self> {
        bounds.check()?;
        Self::check_dims(&config, obs_dim, bounds.dim())?;
        let p = config.params().clone();
        let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
        let online = VarMap::new();
        let nets = build_nets(&online, &p, obs_dim, &bounds, &mut rng)?;
        let target = VarMap::new();
        // Target weights are overwritten by the hard copy, so their draws use a throwaway RNG
        // and do not shift the agent's stream.
        let targets = build_nets(
            &target,
            &p,
            obs_dim,
            &bounds,
            &mut ChaCha8Rng::seed_from_u64(0),
        )?;
        let adam = |lr, weight_decay| AdamParams {
            lr,
            beta1: p.adam_beta1,
            beta2: p.adam_beta2,
            eps: p.adam_eps,
            weight_decay,
        };
        let actor_opt = Adam::new(
            sorted_vars(&online, "actor."),
            adam(p.actor_lr, p.actor_weight_decay),
        );
        let critic_opt = Adam::new(
            sorted_vars(&online, "critic"),
            adam(p.critic_lr, p.critic_weight_decay),
        );
        let ad = bounds.dim();
        let low = Tensor::from_slice(&bounds.low, (1, ad), &Device::Cpu)?;
        let high = Tensor::from_slice(&bounds.high, (1, ad), &Device::Cpu)?;
        let buffer = ReplayBuffer::new(obs_dim, ad, p.buffer_capacity)?;
        let agent = Self {
            config,
            obs_dim,
            bounds,
            nets,
            targets,
            online,
            target,
            actor_opt,
            critic_opt,
            rng,
            updates: 0,
            low,
            high,
            buffer,
        };
        agent.soft_update(0.0, "")?;
        Ok(agent)
    }

    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.bounds.dim()
    }
    /// The checked configuration.
    pub fn config(&self) -> &Td3Config {
        &self.config
    }
    /// The action bounds.
    pub fn bounds(&self) -> &ActionBounds {
        &self.bounds
    }
    /// Updates performed so far.
    pub fn updates_done(&self) -> u64 {
        self.updates
    }
    /// A fresh acting window sized for this agent.
    pub fn new_history(&self) -> History {
        History::new(self.obs_dim, self.act_dim(), self.config.history_len())
    }

    /// `target <- rho target + (1 - rho) online` for every target variable whose name starts
    /// with `prefix`, matched by name (`rho = 0` is a hard copy).
    pub(crate) fn soft_update(&self, rho: f64, prefix: &str) -> Result<()> {
        let online = lock(&self.online);
        for (name, t) in lock(&self.target)
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
        {
            let o = online.get(name).ok_or_else(|| Td3Error::Mismatch {
                reason: format!("target variable `{name}` has no online counterpart"),
            })?;
            if rho == 0.0 {
                t.set(o.as_tensor())?;
            } else {
                // In place on the target's storage, no temporaries.
                let op = PolyakOp {
                    rho: rho as f32,
                    one_minus_rho: (1.0 - rho) as f32,
                };
                t.as_tensor().inplace_op2(o.as_tensor(), &op)?;
            }
        }
        Ok(())
    }

    /// The action for `obs` given the current episode's `history` (the pairs before `obs`).
    /// With `explore`, adds `N(0, act_noise)` noise from the agent's RNG; always clipped to
    /// the bounds.
    pub fn act(&mut self, obs: &[f32], history: &History, explore: bool) -> Result<Vec<f32>> {
        let l = self.config.history_len();
        let mut a = policy_actions(
            &self.nets[0],
            l,
            self.obs_dim,
            self.act_dim(),
            &[obs],
            &[history],
        )?
        .pop()
        // One input row gives one output row.
        .expect("one action");
        if explore {
            let sd = self.config.params().act_noise;
            let normal = Normal::new(0.0, sd).map_err(|_| Td3Error::InvalidParameter {
                field: "act_noise",
                value: sd.to_string(),
                expected: "finite and >= 0",
            })?;
            for x in &mut a {
                *x += normal.sample(&mut self.rng) as f32;
            }
        }
        self.bounds.clamp(&mut a);
        Ok(a)
    }

    /// Deterministic actions for many (observation, history) pairs at once.
    pub fn act_batch(&self, obs: &[&[f32]], histories: &[&History]) -> Result<Vec<Vec<f32>>> {
        let l = self.config.history_len();
        policy_actions(
            &self.nets[0],
            l,
            self.obs_dim,
            self.act_dim(),
            obs,
            histories,
        )
    }

    /// The twin critics' estimates `Q1(h, o, a)`, `Q2(h, o, a)` for many (observation,
    /// history, action) rows at once: a diagnostic, e.g. to compare the critics' action
    /// gradient (by finite differences) with the true one of a known model. Actions are
    /// taken as given (not clipped); each must have [`Agent::act_dim`] finite entries.
    pub fn q_values(
        &self,
        obs: &[&[f32]],
        histories: &[&History],
        actions: &[&[f32]],
    ) -> Result<Vec<QValues>> {
        if obs.is_empty() {
            check_len("histories", 0, histories.len())?;
            check_len("actions", 0, actions.len())?;
            return Ok(vec![]);
        }
        let l = self.config.history_len();
        let (od, ad) = (self.obs_dim, self.act_dim());
        // Packed once for both critics.
        let rows = Rows::pack(l, od, ad, obs, histories, Some(actions))?;
        let q1 = rows.forward(&self.nets[1])?.to_vec1::<f32>()?;
        let q2 = rows.forward(&self.nets[2])?.to_vec1::<f32>()?;
        Ok(q1
            .iter()
            .zip(&q2)
            .map(|(&a, &b)| QValues {
                q1: a as f64,
                q2: b as f64,
            })
            .collect())
    }

    /// A uniformly random action within the bounds, from the agent's RNG (warm-up).
    pub fn random_action(&mut self) -> Vec<f32> {
        let b = &self.bounds;
        b.low
            .iter()
            .zip(&b.high)
            .map(|(&l, &h)| l + (h - l) * self.rng.random::<f32>())
            .collect()
    }

    /// One TD3 update on a mini-batch sampled from the agent's own buffer ([`Agent::record`])
    /// with the agent's RNG. See [`Agent::update_from`].
    ///
    /// # Errors
    /// As [`Agent::update_from`].
    pub fn update(&mut self) -> Result<UpdateStats> {
        // The buffer is moved out for the update, which needs `&mut self` (its RNG).
        let placeholder = ReplayBuffer::empty_like(&self.buffer);
        let buffer = std::mem::replace(&mut self.buffer, placeholder);
        let stats = self.update_from(&buffer);
        self.buffer = buffer;
        stats
    }

    /// One TD3 update on a mini-batch sampled from `buffer` (any buffer of the agent's sizes,
    /// for example one shared by several agents) with the agent's RNG: the twin
    /// critic step every call; the actor step and Polyak averaging of all three targets when
    /// `update_index % policy_delay == 0`.
    ///
    /// With [`Batching::Windows`] the batch is `batch_size` transitions with their windows
    /// ([`ReplayBuffer::sample_batch`]); with [`Batching::Episodes`] it is every step of
    /// whole episodes ([`ReplayBuffer::sample_episodes`]), about `batch_size` transitions,
    /// and a sampled episode longer than `history_len` is a [`Td3Error::EpisodeTooLong`].
    ///
    /// A [`Td3Error::NonFiniteLoss`] names the update index; after an actor-loss failure the
    /// critics of that update have already stepped, so treat the agent as diverged (reload a
    /// checkpoint) rather than continuing.
    pub fn update_from(&mut self, buffer: &ReplayBuffer) -> Result<UpdateStats> {
        check_len("buffer observation", self.obs_dim, buffer.obs_dim())?;
        check_len("buffer action", self.act_dim(), buffer.act_dim())?;
        let p = self.config.params();
        let (bs, l, batching) = (p.batch_size, p.history_len, p.batching);
        match batching {
            Batching::Windows => {
                let batch = buffer.sample_batch(bs, l, &mut self.rng)?;
                self.update_on_windows(&batch)
            }
            Batching::Episodes => {
                let batch = buffer.sample_episodes(bs, &mut self.rng)?;
                self.update_on_episodes(&batch)
            }
        }
    }

    /// Stores one transition in the agent's replay buffer (see [`ReplayBuffer::push`]).
    ///
    /// # Errors
    /// As [`ReplayBuffer::push`]: wrong sizes, non-finite values, a broken episode.
    pub fn record(&mut self, transition: &Transition<'_>) -> Result<()> {
        self.buffer.push(transition)
    }

    /// The agent's replay buffer.
    pub fn buffer(&self) -> &ReplayBuffer {
        &self.buffer
    }

    /// The Adam step sizes in use (the configured `actor_lr` and `critic_lr` unless
    /// [`Agent::set_learning_rates`] changed them).
    pub fn learning_rates(&self) -> LearningRates {
        LearningRates {
            actor: self.actor_opt.lr(),
            critic: self.critic_opt.lr(),
        }
    }

    /// Changes the Adam step sizes from the next update on, for a learning-rate schedule
    /// driven by the caller (who knows the training length). Adam's moments and step
    /// counts are kept, and checkpoints save the rates in use. Both must be in `(0, 1]`;
    /// on an error nothing changes.
    pub fn set_learning_rates(&mut self, rates: LearningRates) -> Result<()> {
        crate::config::learning_rate("actor_lr", rates.actor)?;
        crate::config::learning_rate("critic_lr", rates.critic)?;
        self.actor_opt.set_lr(rates.actor);
        self.critic_opt.set_lr(rates.critic);
        Ok(())
    }
}

#[cfg(test)]
#[path = "agent_tests.rs"]
mod tests;
