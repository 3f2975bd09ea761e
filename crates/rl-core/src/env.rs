//! The environment seam: a Gymnasium-shaped [`Env`] trait.

/// Static description of an environment: sizes, action bounds and horizon.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvSpec {
    /// Length of every observation vector.
    pub obs_dim: usize,
    /// Length of every action vector.
    pub act_dim: usize,
    /// Per-component lower action bound.
    pub action_low: Vec<f64>,
    /// Per-component upper action bound.
    pub action_high: Vec<f64>,
    /// Largest number of steps in an episode.
    pub horizon: usize,
}

/// What one call of [`Env::step`] returns.
#[derive(Clone, Debug)]
pub struct Step<I = ()> {
    /// The next observation `o_{t+1}` (length [`EnvSpec::obs_dim`]).
    pub observation: Vec<f32>,
    /// The reward `r_t`.
    pub reward: f64,
    /// The episode reached a terminal state: no bootstrapping from `o_{t+1}`.
    pub terminated: bool,
    /// The episode was cut short (for example by a time limit) at a non-terminal state: it
    /// ends, but value backups still bootstrap from `o_{t+1}`.
    pub truncated: bool,
    /// Side information for logging; by contract never an agent's input.
    pub info: I,
}

/// A partially observed episodic environment with continuous actions, shaped like
/// Gymnasium's.
///
/// Protocol: `reset(seed)` starts an episode and returns the first observation; `step` may
/// then be called until a step reports `terminated` or `truncated`. Everything random in an
/// episode is drawn from generators seeded by `seed`, so the same seed replays the same
/// episode for the same actions.
///
/// Three optional, **privileged** read-outs serve reports and never a learner: the trainer
/// and the evaluation record them beside what the agent saw, and no agent in this
/// workspace reads them. [`Env::metric`] is an evaluation-only figure of merit (a fidelity,
/// say), [`Env::samples_used`] counts what observing cost (measurement shots), and
/// [`Env::applied_action`] is the action as the environment carried it out (after clipping,
/// scaling or a reference schedule).
pub trait Env {
    /// Side information of a step.
    type Info;
    /// The error of `reset` and `step`.
    type Error: std::error::Error + Send + Sync + 'static;
    /// Sizes, bounds and horizon.
    fn spec(&self) -> &EnvSpec;
    /// Starts a new episode from `seed`; returns the first observation.
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, Self::Error>;
    /// Applies one action and observes.
    fn step(&mut self, action: &[f64]) -> Result<Step<Self::Info>, Self::Error>;
    /// The evaluation-only figure of merit of the current state, if the task has one.
    fn metric(&self) -> Option<f64> {
        None
    }
    /// Observation samples spent since the environment was created (0 when observing is
    /// free).
    fn samples_used(&self) -> u64 {
        0
    }
    /// The action the last step applied, as the environment carried it out; `None` when it
    /// is the action given.
    fn applied_action(&self) -> Option<&[f64]> {
        None
    }
}
