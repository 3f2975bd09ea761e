//! `rl-core`'s seams for this crate: [`Agent`] and [`Policy`] as [`rl_core::Agent`],
//! [`rl_core::Policy`] and [`rl_core::Persist`], so the one training loop and the batched
//! evaluation of `rl-core` run them. The memory of an episode is its [`History`].

use rl_core::{ActMode, Tensors};

use crate::agent::{Agent, LearningRates};
use crate::buffer::{History, Transition};
use crate::error::Td3Error;
use crate::policy::Policy;

impl rl_core::Policy for Agent {
    type Memory = History;
    type Error = Td3Error;
    fn obs_dim(&self) -> usize {
        Agent::obs_dim(self)
    }
    fn act_dim(&self) -> usize {
        Agent::act_dim(self)
    }
    fn new_memory(&self) -> History {
        self.new_history()
    }
    fn remember(&self, memory: &mut History, obs: &[f32], action: &[f32]) -> Result<(), Td3Error> {
        memory.push(obs, action)
    }
    fn act_batch(
        &mut self,
        obs: &[&[f32]],
        memories: &[&History],
    ) -> Result<Vec<Vec<f32>>, Td3Error> {
        Agent::act_batch(self, obs, memories)
    }
}

impl rl_core::Agent for Agent {
    type Exported = Policy;
    fn act(&mut self, obs: &[f32], memory: &History, mode: ActMode) -> Result<Vec<f32>, Td3Error> {
        match mode {
            ActMode::Random => Ok(self.random_action()),
            ActMode::Explore => Agent::act(self, obs, memory, true),
            ActMode::Greedy => Agent::act(self, obs, memory, false),
        }
    }
    fn record(&mut self, transition: &Transition<'_>) -> Result<(), Td3Error> {
        Agent::record(self, transition)
    }
    fn update(&mut self) -> Result<rl_core::UpdateStats, Td3Error> {
        let s = Agent::update(self)?;
        Ok(rl_core::UpdateStats {
            loss: f64::from(s.critic_loss),
            policy_loss: s.actor_loss.map(f64::from),
            value_mean: Some(f64::from(s.q_mean)),
            index: s.update_index,
        })
    }
    fn updates_done(&self) -> u64 {
        Agent::updates_done(self)
    }
    /// Sets the step sizes to `factor` times the configured `actor_lr` and `critic_lr`.
    fn scale_learning_rates(&mut self, factor: f64) -> Result<(), Td3Error> {
        let p = self.config().params();
        let rates = LearningRates {
            actor: p.actor_lr * factor,
            critic: p.critic_lr * factor,
        };
        self.set_learning_rates(rates)
    }
    fn export_policy(&self) -> Result<Policy, Td3Error> {
        self.export()
    }
}

impl rl_core::Persist for Agent {
    fn save(&self) -> Result<Tensors, Td3Error> {
        self.to_tensors()
    }
    fn load(tensors: &Tensors) -> Result<Self, Td3Error> {
        Self::from_tensors(tensors)
    }
}

impl rl_core::Policy for Policy {
    type Memory = History;
    type Error = Td3Error;
    fn obs_dim(&self) -> usize {
        Policy::obs_dim(self)
    }
    fn act_dim(&self) -> usize {
        Policy::act_dim(self)
    }
    fn new_memory(&self) -> History {
        self.new_history()
    }
    fn remember(&self, memory: &mut History, obs: &[f32], action: &[f32]) -> Result<(), Td3Error> {
        memory.push(obs, action)
    }
    fn act_batch(
        &mut self,
        obs: &[&[f32]],
        memories: &[&History],
    ) -> Result<Vec<Vec<f32>>, Td3Error> {
        Policy::act_batch(self, obs, memories)
    }
}

impl rl_core::Persist for Policy {
    fn save(&self) -> Result<Tensors, Td3Error> {
        self.to_tensors()
    }
    fn load(tensors: &Tensors) -> Result<Self, Td3Error> {
        Self::from_tensors(tensors)
    }
}
