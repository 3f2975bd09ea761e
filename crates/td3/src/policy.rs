//! The deterministic policy exported from an agent: the actor alone, for evaluation and
//! deployment.

use candle_nn::VarMap;
use rl_core::Tensors;

use crate::agent::sorted_vars;
use crate::batching::policy_actions;
use crate::buffer::History;
use crate::config::{ActionBounds, Td3Config};
use crate::error::Result;
use crate::nets::Net;

/// A deterministic policy `mu(o_t, h_t)`: the actor of an [`crate::Agent`], read from a policy
/// file ([`Policy::read`]) or taken from an agent ([`crate::Agent::export`]).
pub struct Policy {
    config: Td3Config,
    obs_dim: usize,
    bounds: ActionBounds,
    actor: Net,
    vars: VarMap,
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("config", &self.config)
            .field("obs_dim", &self.obs_dim)
            .field("bounds", &self.bounds)
            .finish_non_exhaustive()
    }
}

impl Policy {
    pub(crate) fn from_parts(
        config: Td3Config,
        obs_dim: usize,
        bounds: ActionBounds,
        actor: Net,
        vars: VarMap,
    ) -> Self {
        Self {
            config,
            obs_dim,
            bounds,
            actor,
            vars,
        }
    }
    /// Observation size.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// Action size.
    pub fn act_dim(&self) -> usize {
        self.bounds.dim()
    }
    /// The configuration the policy was trained with.
    pub fn config(&self) -> &Td3Config {
        &self.config
    }
    /// The action bounds.
    pub fn bounds(&self) -> &ActionBounds {
        &self.bounds
    }
    /// A fresh acting window sized for this policy.
    pub fn new_history(&self) -> History {
        History::new(self.obs_dim, self.act_dim(), self.config.history_len())
    }
    /// The deterministic action `mu(obs, history)`.
    ///
    /// # Errors
    /// Wrong sizes or non-finite inputs.
    pub fn act(&self, obs: &[f32], history: &History) -> Result<Vec<f32>> {
        let mut v = self.act_batch(&[obs], &[history])?;
        // One input row gives one output row.
        Ok(v.pop().expect("one action"))
    }
    /// Deterministic actions for many (observation, history) pairs.
    ///
    /// # Errors
    /// Wrong sizes or non-finite inputs.
    pub fn act_batch(&self, obs: &[&[f32]], histories: &[&History]) -> Result<Vec<Vec<f32>>> {
        let l = self.config.history_len();
        policy_actions(&self.actor, l, self.obs_dim, self.act_dim(), obs, histories)
    }
    /// The policy as tensors, the same as the agent's [`crate::Agent::policy_tensors`].
    ///
    /// # Errors
    /// A candle error reading the weights.
    pub fn to_tensors(&self) -> Result<Tensors> {
        crate::checkpoint::policy_tensors(
            sorted_vars(&self.vars, ""),
            self.config.params(),
            self.obs_dim,
            &self.bounds,
        )
    }
}
