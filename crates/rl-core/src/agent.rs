//! The agent seam: [`Policy`] (acting from an episode's memory), [`Agent`] (a policy that
//! learns from transitions) and [`Persist`] (saving to and loading from [`Tensors`]).

use crate::tensors::Tensors;

/// One environment step, as an agent records it (borrowed from the caller).
#[derive(Clone, Debug)]
pub struct Transition<'a> {
    /// Observation `o_t` the action was chosen on.
    pub obs: &'a [f32],
    /// Action `a_t` actually applied (after noise and clipping).
    pub action: &'a [f32],
    /// Reward `r_t`.
    pub reward: f32,
    /// Observation `o_{t+1}` after the step.
    pub next_obs: &'a [f32],
    /// The episode reached a terminal state: no bootstrapping from `o_{t+1}`.
    pub terminated: bool,
    /// The episode was cut (for example by a time limit) at a non-terminal state: the
    /// episode ends, but the backup still bootstraps from `o_{t+1}`.
    pub truncated: bool,
}

/// How [`Agent::act`] chooses an action.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActMode {
    /// Uniformly at random within the action bounds (a warm-up before the policy is used).
    Random,
    /// The policy's action with the agent's exploration noise.
    Explore,
    /// The policy's deterministic action.
    Greedy,
}

/// What one [`Agent::update`] did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct UpdateStats {
    /// The loss the update minimised (TD3: the twin critics' loss; DQN: the TD loss).
    pub loss: f64,
    /// The policy's own loss, when this update stepped a separate policy (TD3's delayed
    /// actor step).
    pub policy_loss: Option<f64>,
    /// The mean value estimate over the batch, when the agent keeps one.
    pub value_mean: Option<f64>,
    /// Zero-based index of the update.
    pub index: u64,
}

/// A controller that acts on episodes from its own memory of each one.
///
/// The memory is whatever the policy keeps of an episode so far (the last `l` observation
/// and action pairs for a recurrent policy, `()` for a memoryless one); the caller holds one
/// per running episode, starts it with [`Policy::new_memory`] and, after acting on `o_t`
/// with `a_t`, adds the pair with [`Policy::remember`]. Holding the memories outside the
/// policy lets one policy act on many episodes at once ([`Policy::act_batch`]).
pub trait Policy {
    /// The memory of one episode.
    type Memory: Clone + Send + Sync;
    /// The error of acting, learning and persisting.
    type Error: std::error::Error + Send + Sync + 'static;
    /// Observation size it expects.
    fn obs_dim(&self) -> usize;
    /// Action size it produces.
    fn act_dim(&self) -> usize;
    /// An empty memory for a new episode.
    fn new_memory(&self) -> Self::Memory;
    /// Adds `(o_t, a_t)` to an episode's memory after acting.
    fn remember(
        &self,
        memory: &mut Self::Memory,
        obs: &[f32],
        action: &[f32],
    ) -> Result<(), Self::Error>;
    /// Deterministic actions for many episodes at once, one per (observation, memory) pair.
    fn act_batch(
        &mut self,
        obs: &[&[f32]],
        memories: &[&Self::Memory],
    ) -> Result<Vec<Vec<f32>>, Self::Error>;
}

/// A policy that learns from an episodic stream of transitions.
///
/// The loop that drives it ([`crate::Trainer`]) acts, steps the environment, hands every
/// transition to [`Agent::record`] and calls [`Agent::update`] on its schedule; the agent
/// owns whatever it learns from (a replay buffer, say) and its random number generator.
pub trait Agent: Policy {
    /// The deterministic policy [`Agent::export_policy`] gives.
    type Exported: Policy;
    /// One action for `obs` given the episode's `memory`, in the given mode.
    fn act(
        &mut self,
        obs: &[f32],
        memory: &Self::Memory,
        mode: ActMode,
    ) -> Result<Vec<f32>, Self::Error>;
    /// Stores one transition to learn from.
    fn record(&mut self, transition: &Transition<'_>) -> Result<(), Self::Error>;
    /// One learning step.
    fn update(&mut self) -> Result<UpdateStats, Self::Error>;
    /// Learning steps done so far.
    fn updates_done(&self) -> u64;
    /// Scales the agent's step sizes to `factor` times their configured values from the
    /// next update on (learning-rate schedules); agents without step sizes ignore it.
    fn scale_learning_rates(&mut self, factor: f64) -> Result<(), Self::Error> {
        let _ = factor;
        Ok(())
    }
    /// The deterministic policy, detached from the learner.
    fn export_policy(&self) -> Result<Self::Exported, Self::Error>;
}

/// Saving to and restoring from named tensors with metadata ([`Tensors`], written as a
/// plain safetensors file): everything needed to continue exactly where it stopped.
pub trait Persist: Policy + Sized {
    /// The whole state as tensors and metadata.
    fn save(&self) -> Result<Tensors, Self::Error>;
    /// Restores a state written by [`Persist::save`].
    fn load(tensors: &Tensors) -> Result<Self, Self::Error>;
}
