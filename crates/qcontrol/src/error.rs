//! The crate's error type.

/// Everything that can go wrong in `qcontrol`. Every fallible function returns
/// [`Result`](crate::Result) with one of these variants instead of panicking.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum QcontrolError {
    /// An error of the simulator underneath.
    #[error(transparent)]
    Qsim(#[from] qsim::QsimError),
    /// A control problem with no steps (`p = 0`).
    #[error("a control problem needs at least one step (p >= 1)")]
    NoSteps,
    /// A method that works on `2p` alternating steps (TQA) got an odd step count.
    #[error("{steps} steps is odd; this method needs 2p steps")]
    OddSteps {
        /// The step count of the problem.
        steps: usize,
    },
    /// A control problem without control Hamiltonians (`K = 0`).
    #[error("a control problem needs at least one control Hamiltonian (K >= 1)")]
    NoControls,
    /// A control Hamiltonian acts on another number of qubits than the first one.
    #[error(
        "control Hamiltonian {index} has {found} qubits, expected {expected} (those of control 0)"
    )]
    ControlQubitMismatch {
        /// Its index in `controls` (0-based).
        index: usize,
        /// The qubit count of control 0.
        expected: usize,
        /// The qubit count found.
        found: usize,
    },
    /// A method that needs a fixed number of control Hamiltonians (TQA/QAOA: the cost
    /// and the mixer, `K = 2`) got another number.
    #[error("{method} needs {expected} control Hamiltonians, the problem has {found}")]
    ControlHamiltonianCount {
        /// The method.
        method: &'static str,
        /// The number it needs.
        expected: usize,
        /// The problem's `K`.
        found: usize,
    },
    /// A perturbation with another number of matrices than the problem has control
    /// Hamiltonians.
    #[error("perturbation {member} has {found} matrices, expected one per control ({expected})")]
    PerturbationCount {
        /// Its index in the ensemble (0-based).
        member: usize,
        /// The problem's `K`.
        expected: usize,
        /// The number of matrices found.
        found: usize,
    },
    /// The initial state, the objective (or the decoherence) acts on another number of
    /// qubits than the control Hamiltonians.
    #[error("{what} has {found} qubits, expected {expected}")]
    QubitMismatch {
        /// Which part of the problem disagrees.
        what: &'static str,
        /// The qubit count of the control Hamiltonians.
        expected: usize,
        /// The qubit count found.
        found: usize,
    },
    /// The control bounds are not finite with `low < high`.
    #[error("invalid control bounds [{low}, {high}]: need finite low < high")]
    InvalidBounds {
        /// The lower bound given.
        low: f64,
        /// The upper bound given.
        high: f64,
    },
    /// An energy objective whose Hamiltonian has `E_max = E_min`: the approximation
    /// ratio is undefined.
    #[error("energy objective has a flat spectrum (E_min = E_max = {energy})")]
    FlatSpectrum {
        /// The single eigenvalue.
        energy: f64,
    },
    /// A control vector of the wrong length.
    #[error("expected {expected} controls, found {found}")]
    WrongControlCount {
        /// The problem's step count.
        expected: usize,
        /// The length given.
        found: usize,
    },
    /// A control value that is NaN or infinite.
    #[error("control {index} is not finite ({value})")]
    NonFiniteControl {
        /// Its index (0-based step).
        index: usize,
        /// The value.
        value: f64,
    },
    /// An initial control outside the problem's bounds.
    #[error("initial control {index} = {value} is outside [{low}, {high}]")]
    ControlOutOfBounds {
        /// Its index (0-based step).
        index: usize,
        /// The value.
        value: f64,
        /// The lower bound.
        low: f64,
        /// The upper bound.
        high: f64,
    },
    /// A gradient component came out NaN or infinite.
    #[error("gradient component {index} is not finite")]
    NonFiniteGradient {
        /// Its index (0-based step).
        index: usize,
    },
    /// Shot-noise draws of the wrong count for an ensemble and a law.
    #[error("{found} shot-noise draws, expected {expected} (one per member, step and observable)")]
    NoiseLength {
        /// Draws needed.
        expected: usize,
        /// Draws given.
        found: usize,
    },
    /// An objective value came out NaN or infinite.
    #[error("objective value is not finite")]
    NonFiniteValue,
    /// An ensemble (of perturbations, of evaluation samples or of runs) that must not be
    /// empty is.
    #[error("{what} must not be empty")]
    Empty {
        /// What was empty.
        what: &'static str,
    },
    /// A count whose ensemble would not fit in memory (see
    /// [`crate::MAX_ENSEMBLE_BYTES`]); refused before any work.
    #[error(
        "{count} {what} would take about {:.1} GiB (at most {:.0} GiB)",
        *bytes as f64 / (1u64 << 30) as f64,
        *max as f64 / (1u64 << 30) as f64
    )]
    TooLarge {
        /// What is counted.
        what: &'static str,
        /// The count asked for.
        count: usize,
        /// The memory it would take.
        bytes: u64,
        /// The limit.
        max: u64,
    },
    /// A hyperparameter outside its legal range.
    #[error("invalid parameter {name} = {value}: {expected}")]
    InvalidParameter {
        /// The field's name, as in the params struct.
        name: &'static str,
        /// The offending value (integers converted to `f64`).
        value: f64,
        /// The legal range.
        expected: &'static str,
    },
    /// A method that does not support the problem's objective.
    #[error("{method} does not support the {objective} objective")]
    UnsupportedObjective {
        /// The method.
        method: &'static str,
        /// The objective kind.
        objective: &'static str,
    },
    /// A method (or accessor) that needs pure states was called on an open problem
    /// (one with decoherence, whose states are density matrices).
    #[error("{method} needs a closed problem: with decoherence the states are mixed")]
    OpenSystemUnsupported {
        /// The method.
        method: &'static str,
    },
    /// The optimiser library reported an error that is not a line-search stop.
    #[error("optimiser failed: {reason}")]
    Optimizer {
        /// The optimiser's message.
        reason: String,
    },
}
