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
}
