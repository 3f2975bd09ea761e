//! Fast pure- and mixed-state simulation for robust quantum control (Jiang et al., arXiv
//! 2206.14420).
//!
//! # The physics
//!
//! A pure state of `N` qubits is a unit vector `|psi> in C^(2^N)`. **Ordering:** qubit 1
//! of the paper (qubit `0` in this crate's 0-based APIs) is the leftmost tensor factor,
//! i.e. the most significant bit of the basis index, so `sigma_1^z (x) I` is
//! `diag(1, 1, -1, -1)` on two qubits, and `|+>^N = 2^(-N/2) (x)_j (|0>_j + |1>_j)`
//! (eq. 14) is [`StateVector::plus`].
//!
//! Controls alternate two Hamiltonians (eq. 1, 7):
//! `|psi_t> = exp(-i a_t (H_k + delta H~_k)) |psi_{t-1}>`, with the paper's perturbation
//! `H~` ([`HermitianMatrix::random_perturbation`]: diagonal `U(0,1)`, upper-triangle real
//! and imaginary parts `U(0,1)`, lower triangle conjugate) and `H(delta) = H + delta H~`
//! ([`Hamiltonian::perturbed`]). Observations are Pauli expectations
//! `<psi| sigma_{k_1} (x) ... (x) sigma_{k_N} |psi>` (eq. 6), the generalised Bloch
//! coordinates ([`bloch_coordinates`]).
//!
//! [`Propagator`] computes `exp(-i t H)` exactly for any real `t`:
//! * diagonal `H`: `psi_b <- exp(-i t H_bb) psi_b`;
//! * `H = sum_q (a_q X_q + b_q Y_q + c_q Z_q)`: `exp(-i t r n.sigma) = cos(tr) I - i sin(tr)
//!   n.sigma` on each qubit (the terms on different qubits commute);
//! * otherwise `H = V diag(lambda) V^dagger` once, then `V diag(exp(-i t lambda)) V^dagger psi`
//!   per application, O(d^2).
//!
//! [`ChebyshevPropagator`] is the diagonalisation-free alternative for large dense `H`:
//! `exp(-i tau x) = J_0(tau) + 2 sum_k (-i)^k J_k(tau) T_k(x)` on the spectrum mapped to
//! `[-1, 1]`, about `|t| ||H||` matrix-vector products per application.
//!
//! # Open systems (T1/T2 decoherence)
//!
//! A mixed state is a [`DensityMatrix`] `rho` (`2^N x 2^N`, same ordering), with
//! `Tr(P rho)` for Pauli strings (one pass over `rho_{c, c^x}` using the masks of
//! [`PauliString`]), fidelity `<psi|rho|psi>`, purity `Tr rho^2` and the diagonal
//! (measurement probabilities). [`Decoherence`] holds per-qubit coherence times
//! ([`CoherenceTimes`], either may be absent) and the rates of two Lindblad operators per
//! qubit `j`:
//! * amplitude damping `L = sqrt(gamma_1) |0><1|_j`, `gamma_1 = 1/T1` (relaxation to
//!   `|0>`, the +1 eigenstate of `Z`);
//! * pure dephasing `L = sqrt(gamma_phi / 2) Z_j`, `gamma_phi = 1/T2 - 1/(2 T1)`, so
//!   coherences decay at `gamma_1 / 2 + gamma_phi = 1/T2`; `T2 <= 2 T1` is required.
//!
//! T1 absent means no damping (`gamma_phi = 1/T2`), T2 absent means `T2 = 2 T1` (no pure
//! dephasing), both absent a closed qubit. The state obeys the Lindblad equation
//!
//! `d rho/dt = -i [s H, rho] + sum_L (L rho L^+ - {L^+ L, rho} / 2)`,
//!
//! and a control step of duration `a` evolves under `s H` with `s = sign(a)` for the time
//! `|a|` (the sign flips the control, decoherence acts for `|a|`, `a = 0` is the
//! identity). With `H = 0`, `|1>` decays as `P_1(t) = exp(-t/T1)` and `|+>` as
//! `<X>(t) = exp(-t/T2)`.
//!
//! [`LindbladPropagator`] is exact for each piecewise-constant step: `rho`'s `4^N` real
//! coordinates evolve as `x <- exp(|a| M) x` with a real generator `M`, diagonalised once
//! per Hamiltonian and sign, `M = V Lambda V^-1`, so a step costs `O(16^N)` with no
//! allocation. The decomposition is guarded (condition number of `V`, two probes of
//! `V V^-1` and `V Lambda V^-1`); a closed system whose Liouvillian eigenvectors are
//! unusable falls back to `U rho U^dagger`, an open one near an exceptional point to a
//! Taylor series with a truncation bound. Memory `~2 * 16^N` f64 per sign and an
//! `O(64^N)` preparation limit it to [`MAX_LINDBLAD_QUBITS`] = 6.
//!
//! ```
//! use qsim::{CoherenceTimes, Decoherence, DensityMatrix, LindbladPropagator, PauliString,
//!            StateVector, models};
//!
//! # fn main() -> qsim::Result<()> {
//! // The paper's one-qubit H0 = -Z/2 + 2X with T1 = 100, T2 = 50, three steps from |0>.
//! let dec = Decoherence::uniform(1, CoherenceTimes::new(100.0, 50.0))?;
//! let mut prop = LindbladPropagator::new(&models::single_qubit_h0(), &dec)?;
//! let mut rho = DensityMatrix::from_pure(&StateVector::zero(1)?)?;
//! for a in [0.7, -1.2, 2.5] {
//!     prop.apply(a, &mut rho)?;
//! }
//! let z = rho.expectation(&PauliString::parse_dense("Z")?)?;
//! assert!(rho.purity() < 1.0 && (rho.trace() - 1.0).abs() < 1e-12 && z.abs() <= 1.0);
//! # Ok(())
//! # }
//! ```
//!
//! For larger problems, [`TrajectoryPropagator`] unravels the same master equation into
//! quantum trajectories ([`Trajectory`], the Monte Carlo wave-function method): each
//! trajectory is a pure state that evolves under `s H - (i/2) sum_L L^+ L` between jumps
//! (exact, from one non-Hermitian eigendecomposition per Hamiltonian and sign) and jumps
//! by the waiting-time method, so a step costs `O(4^N)` per trajectory and the mean of
//! many is the density matrix's (checked in its tests); up to [`MAX_TRAJECTORY_QUBITS`] =
//! 12.
//!
//! Model Hamiltonians ([`models`]): eq. 9 (single qubit), eq. 12-13 (Ising chain and
//! transverse field), eq. 6-1 (weighted all-to-all `Z_j Z_k`). The QAOA figure of merit is
//! [`approximation_ratio`] `R = 1 - (E - E_min) / (E_max - E_min)`.
//!
//! # Example
//!
//! ```
//! use qsim::{models, PauliString, Propagator, StateVector};
//!
//! # fn main() -> qsim::Result<()> {
//! // Single-qubit Rabi oscillation: H = -sum_j X_j on one qubit, |0> -> cos t|0> + i sin t|1>.
//! let h = models::transverse_field(1)?;
//! let mut prop = Propagator::new(&h)?;
//! let mut psi = StateVector::zero(1)?;
//! prop.apply(0.3, &mut psi)?;
//! let z = PauliString::parse_dense("Z")?.expectation(&psi)?;
//! assert!((z - (2.0 * 0.3_f64).cos()).abs() < 1e-12); // <Z> = cos 2t
//! # Ok(())
//! # }
//! ```

mod chebyshev;
mod decoherence;
mod density;
mod eigen;
mod error;
mod hamiltonian;
mod lindblad;
mod liouvillian;
mod matrix;
pub mod models;
mod pauli;
mod propagator;
mod state;
mod trajectory;

pub use chebyshev::{ChebyshevPropagator, MAX_CHEBYSHEV_TAU};
pub use decoherence::{CoherenceTimes, Decoherence, QubitRates};
pub use density::{DensityMatrix, PSD_TOLERANCE, TRACE_TOLERANCE};
pub use error::QsimError;
pub use hamiltonian::{GroundState, Hamiltonian, SpectrumBounds, approximation_ratio};
pub use lindblad::{
    LindbladKind, LindbladPropagator, MAX_EIGEN_CONDITION, MAX_LINDBLAD_QUBITS, MAX_TAYLOR_NORM,
};
pub use matrix::{DenseMatrix, HERMITIAN_TOLERANCE, HermitianMatrix};
pub use num_complex::Complex64 as C64;
pub use pauli::{
    MAX_BLOCH_QUBITS, Pauli, PauliString, PauliSum, PauliTerm, all_pauli_strings,
    bloch_coordinates, expectations,
};
pub use propagator::{CHEBYSHEV_MIN_QUBITS, Propagator, PropagatorKind};
pub use state::{NORM_TOLERANCE, StateVector};
pub use trajectory::{MAX_TRAJECTORY_QUBITS, Trajectory, TrajectoryPropagator};

/// The crate's result type.
pub type Result<T> = std::result::Result<T, QsimError>;

/// The largest qubit count a [`StateVector`] may have: `2^26` amplitudes take 1 GiB.
pub const MAX_QUBITS: usize = 26;

/// The largest qubit count for which this crate builds a dense `2^N x 2^N` matrix on its
/// own (eigendecompositions, [`ChebyshevPropagator`]): `4^12 * 16` bytes = 256 MiB.
/// Larger requests fail with [`QsimError::TooManyQubits`] instead of exhausting memory.
pub const MAX_DENSE_QUBITS: usize = 12;

/// Fails with [`QsimError::TooManyQubits`] if a dense matrix on `n_qubits` would be too big.
pub(crate) fn check_dense_qubits(n_qubits: usize) -> Result<()> {
    if n_qubits > MAX_DENSE_QUBITS {
        return Err(QsimError::TooManyQubits {
            requested: n_qubits,
            max: MAX_DENSE_QUBITS,
        });
    }
    Ok(())
}

/// Fails with [`QsimError::TooManyQubits`] if a `dim x dim` dense matrix is larger than one
/// on [`MAX_DENSE_QUBITS`] qubits (`dim > 2^MAX_DENSE_QUBITS`); `requested` is the qubit
/// count `ceil(log2(dim))` that `dim` would need.
pub(crate) fn check_dense_dim(dim: usize) -> Result<()> {
    if dim > 1usize << MAX_DENSE_QUBITS {
        return Err(QsimError::TooManyQubits {
            requested: (usize::BITS - (dim - 1).leading_zeros()) as usize,
            max: MAX_DENSE_QUBITS,
        });
    }
    Ok(())
}

/// Fidelity `|<a|b>|^2` of two pure states.
pub fn fidelity(a: &StateVector, b: &StateVector) -> Result<f64> {
    a.fidelity(b)
}

/// The README's example, compiled and run as a doctest so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
