//! The crate's error type.

use qsim::QsimError;

/// Everything that can go wrong in qenv: bad configuration, bad actions, misuse of the
/// episode protocol, or an error of the simulator below.
///
/// Every fallible call validates its input before it mutates anything, so an environment
/// that returned an error is unchanged and stays usable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum QenvError {
    /// An error of the quantum simulator (qsim).
    #[error("simulator error: {0}")]
    Qsim(#[from] QsimError),
    /// An action component is NaN or infinite.
    #[error("action component {index} is not finite ({value})")]
    NonFiniteAction {
        /// Position of the offending component.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The action has the wrong number of components.
    #[error("action has {found} components, expected {expected}")]
    ActionLength {
        /// The environment's action size.
        expected: usize,
        /// The length that was passed.
        found: usize,
    },
    /// An action lies outside the bounds and the policy is [`crate::BoundsPolicy::Error`].
    #[error("action {value} outside [{low}, {high}]")]
    ActionOutOfBounds {
        /// The offending action.
        value: f64,
        /// Lower bound.
        low: f64,
        /// Upper bound.
        high: f64,
    },
    /// `step` was called after the episode ended; call `reset` first.
    #[error("the episode has ended (t = {t}); call reset")]
    EpisodeEnded {
        /// Steps taken in the finished episode.
        t: usize,
    },
    /// `step` was called before the first `reset`.
    #[error("step called before reset")]
    NotReset,
    /// The perturbation strength is negative, not finite, or above [`crate::MAX_DELTA`].
    #[error("perturbation strength d = {delta} must lie in [0, {max}]", max = crate::MAX_DELTA)]
    InvalidDelta {
        /// The rejected value.
        delta: f64,
    },
    /// A spread of perturbation strengths that cannot be drawn from.
    #[error("perturbation strengths [{low}, {high}]: {reason}")]
    InvalidDeltaRange {
        /// The rejected lower end.
        low: f64,
        /// The upper end (`delta`).
        high: f64,
        /// What is wrong.
        reason: &'static str,
    },
    /// The power of a spread's law is not finite and positive, or there is no spread.
    #[error("delta_power = {power}: {reason}")]
    InvalidDeltaPower {
        /// The rejected power.
        power: f64,
        /// What is wrong.
        reason: &'static str,
    },
    /// A duration beyond [`crate::MAX_DURATION`].
    #[error("{what} {value}: a duration of magnitude at most {max}", max = crate::MAX_DURATION)]
    DurationTooLarge {
        /// What it is.
        what: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A count of quantum trajectories outside `1..=MAX_QUANTUM_TRAJECTORIES`.
    #[error(
        "quantum_trajectories = {count}: must be in 1..={max}",
        max = crate::MAX_QUANTUM_TRAJECTORIES
    )]
    InvalidQuantumTrajectories {
        /// The rejected count.
        count: usize,
    },
    /// A model-mismatch setting ([`crate::MismatchParams`]) that cannot be used.
    #[error("mismatch.{field}: {reason}")]
    InvalidMismatch {
        /// The field of [`crate::MismatchParams`].
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The masked fraction is outside [0, 1] or not finite.
    #[error("masked fraction {fraction} must lie in [0, 1]")]
    InvalidMaskedFraction {
        /// The rejected value.
        fraction: f64,
    },
    /// A finite-shot estimator with zero shots or more than [`crate::MAX_SHOTS`].
    #[error("{shots} shots per expectation: must be in 1..={max}")]
    InvalidShots {
        /// The rejected count.
        shots: u64,
        /// The largest accepted count.
        max: u64,
    },
    /// An observable that is the identity: its expectation is 1 on every state, so it
    /// carries no information.
    #[error("observable `{label}` is the identity, whose expectation is always 1")]
    IdentityObservable {
        /// The label as given.
        label: String,
    },
    /// A control that is zero or a multiple of the identity (a global phase): it cannot
    /// steer the state.
    #[error("control {index} is zero or a multiple of the identity: it cannot steer the state")]
    TrivialControl {
        /// Its position among the controls (0-based).
        index: usize,
    },
    /// The same Pauli string observed twice (`"X, X"`, or `"X1"` beside `"XI"`).
    #[error("observables `{first}` and `{second}` are the same Pauli string")]
    DuplicateObservable {
        /// The first spelling.
        first: String,
        /// The repeat.
        second: String,
    },
    /// The readout error probability is outside [0, 1/2].
    #[error("readout error {value} must lie in [0, 0.5]")]
    InvalidReadoutError {
        /// The rejected value.
        value: f64,
    },
    /// An observable label that does not parse for this number of qubits (bad label, or a
    /// qubit that does not exist).
    #[error("invalid observable {label:?}: {source}")]
    InvalidObservable {
        /// The label as given.
        label: String,
        /// Why qsim rejected it.
        #[source]
        source: QsimError,
    },
    /// The observation set is empty.
    #[error("the observation set is empty")]
    EmptyObservables,
    /// A real-coordinate index of a mask points past the observation set.
    #[error("mask index {index} out of range for {len} observables")]
    MaskIndexOutOfRange {
        /// The offending index.
        index: usize,
        /// Number of observables.
        len: usize,
    },
    /// A state, matrix or weight vector of the wrong size.
    #[error("{what}: expected length {expected}, found {found}")]
    WrongLength {
        /// Which quantity.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        found: usize,
    },
    /// The number of qubits is zero or too large for what was asked.
    #[error("{n_qubits} qubits not supported here (1..={max})")]
    InvalidQubitCount {
        /// Requested qubits.
        n_qubits: usize,
        /// Largest supported count for this configuration.
        max: usize,
    },
    /// A Hamiltonian acts on a different number of qubits than the environment.
    #[error("control {index} (H{index}) acts on {found} qubits, the environment has {expected}")]
    HamiltonianQubits {
        /// The control's index (0-based: `H0`, `H1`, ...).
        index: usize,
        /// The environment's qubit count.
        expected: usize,
        /// The Hamiltonian's.
        found: usize,
    },
    /// The number of steps per trajectory is zero or above [`crate::MAX_STEPS`].
    #[error("steps = {steps} per trajectory must be in 1..=2097152 (MAX_STEPS)")]
    InvalidSteps {
        /// The rejected count.
        steps: usize,
    },
    /// The backend behind the environment (a device) failed or refused a request; names it.
    #[error("backend `{backend}`: {message}")]
    Backend {
        /// The backend's name (`qsim`, or the device's).
        backend: String,
        /// What kind of failure it was.
        kind: BackendErrorKind,
        /// What went wrong, in the backend's words where it said.
        message: String,
    },
    /// No control Hamiltonian was given.
    #[error("at least one control Hamiltonian is needed")]
    NoControls,
    /// The reward scale is not finite, positive and at most [`crate::MAX_SIGMA`].
    #[error("reward scale sigma = {sigma} must be finite, > 0 and at most 1e6")]
    InvalidSigma {
        /// The rejected value.
        sigma: f64,
    },
    /// Action bounds that are not finite, not ordered (`low < high`) or beyond
    /// [`crate::MAX_DURATION`].
    #[error(
        "invalid action bounds [{low}, {high}]: finite, low < high, magnitudes at most {max}",
        max = crate::MAX_DURATION
    )]
    InvalidBounds {
        /// Lower bound.
        low: f64,
        /// Upper bound.
        high: f64,
    },
    /// The action scale is not finite and positive, or makes a bound's duration larger than
    /// [`crate::MAX_DURATION`].
    #[error(
        "action scale {scale} must be finite, > 0, and keep scale x bound within {max}",
        max = crate::MAX_DURATION
    )]
    InvalidActionScale {
        /// The scale given.
        scale: f64,
    },
    /// A Pauli coefficient beyond [`crate::MAX_PAULI_COEFFICIENT`] in magnitude.
    #[error("the coefficient {coeff} of `{label}` is beyond 1e6 in magnitude")]
    CoefficientTooLarge {
        /// The Pauli string.
        label: String,
        /// The rejected coefficient.
        coeff: f64,
    },
    /// A number in the configuration that must be finite is not.
    #[error("{what} must be finite")]
    NonFiniteParameter {
        /// Which parameter.
        what: &'static str,
    },
    /// The configuration needs a target state (state-transfer reward, goal conditioning,
    /// a target defined as a ground state) but none is given.
    #[error("this configuration needs a target state: {reason}")]
    MissingTarget {
        /// What needed it.
        reason: &'static str,
    },
    /// A batch call got the wrong number of seeds or actions.
    #[error("batch of {expected} environments got {found} {what}")]
    BatchLength {
        /// `"seeds"` or `"actions"`.
        what: &'static str,
        /// Batch size.
        expected: usize,
        /// Given length.
        found: usize,
    },
    /// A batch of zero environments.
    #[error("a batch needs at least one environment")]
    EmptyBatch,
}

/// Result type of the crate.
pub type Result<T> = std::result::Result<T, QenvError>;

/// What kind of failure a [`QenvError::Backend`] is, for callers that react differently
/// (retry a timeout, give up on a mismatch).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum BackendErrorKind {
    /// The backend does not fit the problem (qubits, controls, observables, estimator).
    Mismatch,
    /// The backend could not be started or spoken to (spawn, pipe errors).
    Io,
    /// The backend's reply broke the protocol (not JSON, missing fields, wrong lengths).
    Protocol,
    /// The backend reported an error of its own.
    Device,
    /// The backend did not answer in time.
    Timeout,
    /// The backend exited.
    Exited,
}

impl std::fmt::Display for BackendErrorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Mismatch => "does not fit the problem",
            Self::Io => "i/o error",
            Self::Protocol => "protocol error",
            Self::Device => "device error",
            Self::Timeout => "timed out",
            Self::Exited => "exited",
        })
    }
}
