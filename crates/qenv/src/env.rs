//! The Gymnasium-shaped environment interface.

/// Static description of an environment: sizes, action bounds and horizon (`rl-core`'s).
pub use rl_core::EnvSpec;

/// What one call of [`Env::step`] returns: `rl-core`'s step with this crate's
/// [`StepInfo`]. The control environments end only by termination (the paper's done flag
/// `f_t = 1` at `t = 2p`), so `truncated` is always `false` for them.
pub type Step = rl_core::Step<StepInfo>;

/// Side information of a step. The privileged part must not be fed to the agent.
#[derive(Clone, Debug, Default)]
pub struct StepInfo {
    /// Steps taken so far in this episode, this one included (`1..=horizon`).
    pub t: usize,
    /// Measurement shots spent in this step (0 for exact observations).
    pub shots_this_step: u64,
    /// Shots spent in this episode so far, the first observation at `reset` included.
    pub shots_episode: u64,
    /// Circuits (preparation, replay of the steps so far, measurement) run in this step.
    pub circuits_this_step: u64,
    /// Circuits run in this episode so far, those of `reset` included.
    pub circuits_episode: u64,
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
    /// Purity `Tr(rho^2)` of the true state with decoherence (`None` for a closed system,
    /// whose state is pure).
    #[cfg_attr(
        feature = "serde",
        serde(default, skip_serializing_if = "Option::is_none")
    )]
    pub purity: Option<f64>,
    /// Standard errors of the estimates above when they are means over quantum trajectories
    /// (`EnvParams::open_method`); `None` for exact values. The purity has none: its
    /// estimate from `M` trajectories is biased upwards by at most `1/M`.
    #[cfg_attr(
        feature = "serde",
        serde(default, skip_serializing_if = "Option::is_none")
    )]
    pub standard_errors: Option<StandardErrors>,
}

/// Standard errors (sample standard deviation over `sqrt(M)`) of privileged means over `M`
/// quantum trajectories.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct StandardErrors {
    /// Of the fidelity.
    pub fidelity: Option<f64>,
    /// Of the energy.
    pub energy: Option<f64>,
    /// Of the approximation ratio.
    pub approximation_ratio: Option<f64>,
}

/// The environment interface: `rl-core`'s Gymnasium-shaped [`rl_core::Env`].
///
/// Protocol: `reset(seed)` starts an episode and returns the first observation; `step`
/// may then be called until a step reports `terminated` or `truncated`; a further `step`
/// fails with [`crate::QenvError::EpisodeEnded`] until the next `reset`. A call that fails
/// leaves the environment unchanged. The control environments report their headline
/// figure of merit (fidelity, else approximation ratio) as [`rl_core::Env::metric`], their
/// measurement shots as [`rl_core::Env::samples_used`] and the duration they applied as
/// [`rl_core::Env::applied_action`]; all three, like [`Privileged`], are for evaluation and
/// logging only.
pub use rl_core::Env;

impl Privileged {
    /// The headline figure of merit: the fidelity for state transfer, else the
    /// approximation ratio (QAOA).
    pub fn headline(&self) -> Option<f64> {
        self.fidelity.or(self.approximation_ratio)
    }
}
