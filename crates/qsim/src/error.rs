//! The crate's error type.

/// Everything that can go wrong in `qsim`: every fallible function returns
/// [`Result`](crate::Result) with one of these variants instead of panicking.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum QsimError {
    /// Two objects that must have the same dimension (or qubit count) do not.
    #[error("dimension mismatch: expected {expected}, found {found}")]
    DimensionMismatch {
        /// The dimension (or qubit count) that was required.
        expected: usize,
        /// The dimension (or qubit count) that was supplied.
        found: usize,
    },
    /// A length that must be a power of two (`2^N` amplitudes) is not.
    #[error("length {len} is not a power of two 2^N with N >= 1")]
    NotPowerOfTwo {
        /// The offending length.
        len: usize,
    },
    /// A Pauli label could not be parsed.
    #[error("invalid Pauli label {label:?}: {reason}")]
    InvalidPauliLabel {
        /// The label as given.
        label: String,
        /// Why it was rejected.
        reason: String,
    },
    /// A Pauli sum (`"0.5 X1 Z2 - Y3"`) that does not parse.
    #[error("invalid Pauli sum {text:?}: {reason}")]
    InvalidPauliSum {
        /// The text as given.
        text: String,
        /// Why it was rejected (naming the offending term).
        reason: String,
    },
    /// A product-state label (`"010"`, `"+-0"`) that does not parse.
    #[error("invalid state label {label:?}: {reason}")]
    InvalidStateLabel {
        /// The label as given.
        label: String,
        /// Why it was rejected.
        reason: String,
    },
    /// A qubit index is outside `0..n_qubits` (0-based) or `1..=n_qubits` (1-based labels).
    #[error("qubit {qubit} out of range for {n_qubits} qubits")]
    QubitOutOfRange {
        /// The offending index, as given by the caller.
        qubit: usize,
        /// The number of qubits of the system.
        n_qubits: usize,
    },
    /// A basis-state index is outside `0..dim`.
    #[error("basis index {index} out of range for dimension {dim}")]
    IndexOutOfRange {
        /// The offending index.
        index: usize,
        /// The dimension of the Hilbert space.
        dim: usize,
    },
    /// A matrix that must be Hermitian is not (within tolerance).
    #[error("matrix is not Hermitian: max |A_ij - conj(A_ji)| = {max_deviation:e}")]
    NotHermitian {
        /// The largest deviation from Hermiticity found.
        max_deviation: f64,
    },
    /// An input contained NaN or an infinity.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which input held the value.
        what: &'static str,
    },
    /// The qubit count is zero or too large to fit in memory.
    #[error("{requested} qubits requested; supported range is 1..={max}")]
    TooManyQubits {
        /// The requested qubit count.
        requested: usize,
        /// The largest count this operation supports.
        max: usize,
    },
    /// Amplitudes whose norm is not 1 within the tolerance.
    #[error("state is not normalised: norm = {norm}")]
    NotNormalized {
        /// The Euclidean norm found.
        norm: f64,
    },
    /// Amplitudes with zero norm cannot be normalised.
    #[error("state has zero norm and cannot be normalised")]
    ZeroNorm,
    /// A scalar parameter is outside its legal range.
    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter {
        /// The parameter's name.
        name: &'static str,
        /// The offending value.
        value: f64,
        /// The legal range.
        reason: &'static str,
    },
    /// The eigensolver did not converge (never observed for finite Hermitian input).
    #[error("eigendecomposition did not converge")]
    EigenFailed,
    /// A coherence time `T1` or `T2` of one qubit is zero, negative, NaN, infinite, or so
    /// small that its rate `1/T` overflows.
    #[error(
        "invalid {name} = {value} for qubit {qubit} (0-based): must be finite and > 0 \
         (leave it out for no decay)"
    )]
    InvalidCoherenceTime {
        /// The 0-based qubit.
        qubit: usize,
        /// `"T1"` or `"T2"`.
        name: &'static str,
        /// The offending value.
        value: f64,
    },
    /// `T2 > 2 T1` on one qubit: the pure-dephasing rate `1/T2 - 1/(2 T1)` would be
    /// negative.
    #[error(
        "T2 = {t2} exceeds 2 T1 = {} for qubit {qubit} (0-based): T2 <= 2 T1 is required",
        2.0 * t1
    )]
    T2ExceedsTwiceT1 {
        /// The 0-based qubit.
        qubit: usize,
        /// Its `T1`.
        t1: f64,
        /// Its `T2`.
        t2: f64,
    },
    /// The number of per-qubit coherence-time entries differs from the qubit count.
    #[error("{found} per-qubit coherence-time entries given for {expected} qubits")]
    CoherenceTimesCount {
        /// The qubit count.
        expected: usize,
        /// The number of entries supplied.
        found: usize,
    },
    /// A flat density-matrix buffer whose length is not `4^N` (a `2^N x 2^N` matrix) with
    /// `N >= 1`.
    #[error("length {len} is not 4^N (a 2^N x 2^N density matrix) with N >= 1")]
    NotDensityMatrixLength {
        /// The offending length.
        len: usize,
    },
    /// A density matrix whose trace is not 1 within the tolerance.
    #[error("density matrix has trace {trace}, not 1")]
    NotUnitTrace {
        /// The real part of the trace found.
        trace: f64,
    },
    /// A density matrix with a negative eigenvalue beyond the tolerance.
    #[error("density matrix is not positive semidefinite: smallest eigenvalue {min_eigenvalue:e}")]
    NotPositiveSemidefinite {
        /// The smallest eigenvalue found.
        min_eigenvalue: f64,
    },
}
