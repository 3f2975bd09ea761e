//! The Gymnasium-shaped environment interface.

use crate::Result;

/// Static description of an environment: sizes, action bounds and horizon.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct EnvSpec {
    /// Length of every observation vector.
    pub obs_dim: usize,
    /// Length of every action vector (1 for the control environments: one duration).
    pub act_dim: usize,
    /// Per-component lower action bound.
    pub action_low: Vec<f64>,
    /// Per-component upper action bound.
    pub action_high: Vec<f64>,
    /// Steps per episode (`2p` for the control environments).
    pub horizon: usize,
}

/// What one call of [`Env::step`] returns.
#[derive(Clone, Debug)]
pub struct Step {
    /// The next observation `o_{t+1}` (f32, length [`EnvSpec::obs_dim`]).
    pub observation: Vec<f32>,
    /// The reward `r_t`, computed from observations only.
    pub reward: f64,
    /// The episode reached its natural end (the paper's done flag `f_t = 1` at `t = 2p`).
    pub terminated: bool,
    /// The episode was cut short by a time limit. The control environments end only
    /// by termination, so this is always `false` for them; it is kept apart so that
    /// agents bootstrap correctly from environments that do truncate.
    pub truncated: bool,
    /// Diagnostics for logging.
    pub info: StepInfo,
}

/// Side information of a step. The privileged part must not be fed to the agent.
#[derive(Clone, Debug, Default)]
pub struct StepInfo {
    /// Steps taken so far in this episode, this one included (`1..=horizon`).
    pub t: usize,
    /// Measurement shots spent in this step (0 for exact observations).
    pub shots_this_step: u64,
    /// Shots spent in this episode so far, the first observation at `reset` included.
    pub shots_episode: u64,
    /// Evaluation-only metrics of the true state after this step.
    pub privileged: Privileged,
}

/// Privileged metrics of the true (hidden) state, for evaluation and logging only.
///
/// **Invariant:** nothing here ever enters an observation or a reward. An agent that reads
/// these is no longer learning from partial observations; they exist so that experiments
/// can report the paper's figures of merit (fidelity, `<H0>`, approximation ratio).
#[derive(Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Privileged {
    /// Fidelity `|<psi_t|psi_f>|^2` with the target (state-transfer tasks).
    pub fidelity: Option<f64>,
    /// `<psi_t|H0|psi_t>` of the unperturbed problem Hamiltonian (QAOA tasks).
    pub energy: Option<f64>,
    /// `R = 1 - (E - E_min)/(E_max - E_min)` of that energy (QAOA tasks).
    pub approximation_ratio: Option<f64>,
}

/// A partially observed environment with continuous actions, shaped like Gymnasium's.
///
/// Protocol: `reset(seed)` starts an episode and returns the first observation; `step`
/// may then be called until a step reports `terminated` or `truncated`; a further `step`
/// fails with [`crate::QenvError::EpisodeEnded`] until the next `reset`. A call that fails
/// leaves the environment unchanged.
pub trait Env {
    /// Sizes, bounds and horizon.
    fn spec(&self) -> &EnvSpec;
    /// Start a new episode. Everything random in it (perturbation, random states,
    /// observation noise) is drawn from generators seeded by `seed`, so the same seed
    /// replays the same episode for the same actions.
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>>;
    /// Apply one action and observe.
    fn step(&mut self, action: &[f64]) -> Result<Step>;
    /// Privileged metrics of the current true state (evaluation and logging only).
    fn privileged(&self) -> Privileged;
    /// Measurement shots spent since the environment was created.
    fn shots_total(&self) -> u64;
}
