//! Mixed states of `N` qubits: density matrices.

use crate::eigen::eigenvalues;
use crate::matrix::{DenseMatrix, HermitianMatrix};
use crate::pauli::PauliString;
use crate::state::{StateVector, checked_dim};
use crate::{C64, QsimError, Result};

/// Tolerance on `|Tr rho - 1|` accepted by [`DensityMatrix::from_row_major`].
pub const TRACE_TOLERANCE: f64 = 1e-10;

/// Smallest eigenvalue accepted by [`DensityMatrix::from_row_major`]: `-PSD_TOLERANCE`.
pub const PSD_TOLERANCE: f64 = 1e-10;

/// A density matrix `rho` of `N` qubits: `2^N x 2^N`, Hermitian, unit trace, positive
/// semidefinite, in the basis ordering of [`StateVector`] (qubit 1 of the paper is the
/// most significant bit of the index), stored row-major: `entries()[i * 2^N + j] =
/// rho_ij = <i|rho|j>`.
///
/// Built from a pure state (`|psi><psi|`), as the maximally mixed state `I / 2^N`, or
/// from checked entries; [`LindbladPropagator`](crate::LindbladPropagator) evolves it.
/// At most [`MAX_DENSE_QUBITS`](crate::MAX_DENSE_QUBITS) qubits (`16 * 4^N` bytes).
///
/// ```
/// use qsim::{DensityMatrix, PauliString, StateVector};
///
/// # fn main() -> qsim::Result<()> {
/// let plus = StateVector::plus(1)?;
/// let rho = DensityMatrix::from_pure(&plus)?;
/// assert!((rho.expectation(&PauliString::parse_dense("X")?)? - 1.0).abs() < 1e-15);
/// assert!((rho.purity() - 1.0).abs() < 1e-15);
/// let mixed = DensityMatrix::maximally_mixed(1)?;
/// assert_eq!(mixed.purity(), 0.5);
/// assert!((mixed.fidelity(&plus)? - 0.5).abs() < 1e-15);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct DensityMatrix {
    n_qubits: usize,
    rho: Vec<C64>,
}

fn dense_dim(n_qubits: usize) -> Result<usize> {
    let dim = checked_dim(n_qubits)?;
    crate::check_dense_qubits(n_qubits)?;
    Ok(dim)
}

impl DensityMatrix {
    /// `|psi><psi|`.
    pub fn from_pure(state: &StateVector) -> Result<Self> {
        let dim = dense_dim(state.n_qubits())?;
        let mut rho = Self {
            n_qubits: state.n_qubits(),
            rho: vec![C64::new(0.0, 0.0); dim * dim],
        };
        rho.set_pure(state)?;
        Ok(rho)
    }

    /// The maximally mixed state `I / 2^N`.
    pub fn maximally_mixed(n_qubits: usize) -> Result<Self> {
        let dim = dense_dim(n_qubits)?;
        let mut rho = vec![C64::new(0.0, 0.0); dim * dim];
        let p = 1.0 / dim as f64;
        for i in 0..dim {
            rho[i * dim + i] = C64::new(p, 0.0);
        }
        Ok(Self { n_qubits, rho })
    }

    /// From `4^N` row-major entries (`data[i * 2^N + j] = rho_ij`), checked: finite,
    /// Hermitian within [`HERMITIAN_TOLERANCE`](crate::HERMITIAN_TOLERANCE), trace 1 within [`TRACE_TOLERANCE`],
    /// eigenvalues `>= -PSD_TOLERANCE` ([`PSD_TOLERANCE`]). The stored matrix is
    /// `(rho + rho^dagger) / 2`, exactly Hermitian. The eigenvalue check costs one
    /// `O(8^N)` eigendecomposition.
    pub fn from_row_major(data: Vec<C64>) -> Result<Self> {
        let len = data.len();
        let tz = len.trailing_zeros() as usize;
        if len < 4 || !len.is_power_of_two() || !tz.is_multiple_of(2) {
            return Err(QsimError::NotDensityMatrixLength { len });
        }
        let n_qubits = tz / 2;
        let dim = dense_dim(n_qubits)?;
        let h = HermitianMatrix::new(DenseMatrix::from_row_major(dim, &data)?)?;
        let trace: f64 = (0..dim).map(|i| h.as_matrix().get(i, i).re).sum();
        if (trace - 1.0).abs() > TRACE_TOLERANCE {
            return Err(QsimError::NotUnitTrace { trace });
        }
        let ev = eigenvalues(&h)?;
        let min = ev.first().copied().unwrap_or(0.0);
        if min < -PSD_TOLERANCE {
            return Err(QsimError::NotPositiveSemidefinite {
                min_eigenvalue: min,
            });
        }
        Ok(Self {
            n_qubits,
            rho: h.as_matrix().to_row_major(),
        })
    }

    /// Overwrites `self` with `|psi><psi|` without allocating.
    pub fn set_pure(&mut self, state: &StateVector) -> Result<()> {
        self.check_state(state)?;
        let psi = state.amplitudes();
        for (row, &a) in self.rho.chunks_exact_mut(psi.len()).zip(psi) {
            for (r, &b) in row.iter_mut().zip(psi) {
                *r = a * b.conj();
            }
        }
        Ok(())
    }

    /// Overwrites `self` with `other` without allocating.
    pub fn copy_from(&mut self, other: &DensityMatrix) -> Result<()> {
        if other.n_qubits != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: self.dim(),
                found: other.dim(),
            });
        }
        self.rho.copy_from_slice(&other.rho);
        Ok(())
    }

    /// Number of qubits `N`.
    pub fn n_qubits(&self) -> usize {
        self.n_qubits
    }

    /// Hilbert-space dimension `2^N` (the matrix is `2^N x 2^N`).
    pub fn dim(&self) -> usize {
        1 << self.n_qubits
    }

    /// All entries, row-major: `entries()[i * dim + j] = rho_ij`.
    pub fn entries(&self) -> &[C64] {
        &self.rho
    }

    /// Mutable entries for crate-internal trace-preserving updates.
    pub(crate) fn entries_mut(&mut self) -> &mut [C64] {
        &mut self.rho
    }

    /// The entry `rho_ij`, or `None` out of range.
    pub fn get(&self, i: usize, j: usize) -> Option<C64> {
        let d = self.dim();
        (i < d && j < d).then(|| self.rho[i * d + j])
    }

    /// Measurement probabilities in the computational basis, `p_b = rho_bb` (clamped at
    /// 0 against rounding), written into `out` (length `2^N`) without allocating.
    pub fn probabilities_into(&self, out: &mut [f64]) -> Result<()> {
        let d = self.dim();
        if out.len() != d {
            return Err(QsimError::DimensionMismatch {
                expected: d,
                found: out.len(),
            });
        }
        for (b, o) in out.iter_mut().enumerate() {
            *o = self.rho[b * d + b].re.max(0.0);
        }
        Ok(())
    }

    /// Measurement probabilities `p_b = rho_bb` (clamped at 0), as a new vector.
    pub fn probabilities(&self) -> Vec<f64> {
        let d = self.dim();
        (0..d).map(|b| self.rho[b * d + b].re.max(0.0)).collect()
    }

    /// `Tr rho` (1 up to rounding for states of this crate).
    pub fn trace(&self) -> f64 {
        let d = self.dim();
        (0..d).map(|b| self.rho[b * d + b].re).sum()
    }

    /// Purity `Tr rho^2 = sum_ij |rho_ij|^2` (`rho` Hermitian): 1 for pure states,
    /// `1 / 2^N` for the maximally mixed one.
    pub fn purity(&self) -> f64 {
        self.rho.iter().map(|z| z.norm_sqr()).sum()
    }

    /// Fidelity with a pure state, `<psi|rho|psi>`.
    pub fn fidelity(&self, state: &StateVector) -> Result<f64> {
        self.check_state(state)?;
        let psi = state.amplitudes();
        let mut f = 0.0;
        for (row, &a) in self.rho.chunks_exact(psi.len()).zip(psi) {
            let r: C64 = row.iter().zip(psi).map(|(r, b)| r * b).sum();
            f += (a.conj() * r).re;
        }
        Ok(f)
    }

    /// `Tr(P rho)` in one pass over the `2^N` entries `rho_{c, c^x}` (the masks of
    /// [`PauliString`]: `Tr(P rho) = i^{|x&z|} sum_c (-1)^{|c&z|} rho_{c, c^x}`).
    pub fn expectation(&self, p: &PauliString) -> Result<f64> {
        self.check_string(p)?;
        Ok(self.expectation_unchecked(p))
    }

    /// `out[k] = Tr(strings[k] rho)` without allocating; the diagonal strings (`I`/`Z`
    /// only) share one pass over the diagonal, the others cost `2^N` each.
    pub fn expectations(&self, strings: &[PauliString], out: &mut [f64]) -> Result<()> {
        if out.len() != strings.len() {
            return Err(QsimError::DimensionMismatch {
                expected: strings.len(),
                found: out.len(),
            });
        }
        for s in strings {
            self.check_string(s)?;
        }
        let d = self.dim();
        let mut any_diagonal = false;
        for (o, s) in out.iter_mut().zip(strings) {
            if s.is_diagonal() {
                *o = 0.0;
                any_diagonal = true;
            } else {
                *o = self.expectation_unchecked(s);
            }
        }
        if any_diagonal {
            for b in 0..d {
                let p = self.rho[b * d + b].re;
                for (o, s) in out.iter_mut().zip(strings) {
                    if s.is_diagonal() {
                        if (b as u64 & s.z_mask()).count_ones() & 1 == 1 {
                            *o -= p;
                        } else {
                            *o += p;
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// The eigenvalues of `rho`, ascending (one `O(8^N)` Hermitian eigendecomposition);
    /// for checks of positivity and entropies.
    pub fn eigenvalues(&self) -> Result<Vec<f64>> {
        let d = self.dim();
        let m = DenseMatrix::from_row_major(d, &self.rho)?;
        eigenvalues(&HermitianMatrix::from_trusted(m))
    }

    fn expectation_unchecked(&self, p: &PauliString) -> f64 {
        let d = self.dim();
        let (x, z) = (p.x_mask() as usize, p.z_mask() as usize);
        let mut acc = C64::new(0.0, 0.0);
        for c in 0..d {
            let v = self.rho[c * d + (c ^ x)];
            if (c & z).count_ones() & 1 == 1 {
                acc -= v;
            } else {
                acc += v;
            }
        }
        let phase = match (x & z).count_ones() % 4 {
            0 => C64::new(1.0, 0.0),
            1 => C64::new(0.0, 1.0),
            2 => C64::new(-1.0, 0.0),
            _ => C64::new(0.0, -1.0),
        };
        (acc * phase).re
    }

    fn check_state(&self, state: &StateVector) -> Result<()> {
        if state.n_qubits() != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: self.dim(),
                found: state.dim(),
            });
        }
        Ok(())
    }

    fn check_string(&self, p: &PauliString) -> Result<()> {
        if p.n_qubits() != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: self.dim(),
                found: 1 << p.n_qubits(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pauli::{all_pauli_strings, expectations};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn c(re: f64, im: f64) -> C64 {
        C64::new(re, im)
    }

    #[test]
    fn pure_states_agree_with_the_state_vector_path() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        for n in 1..=4 {
            let psi = StateVector::haar_random(n, &mut rng).unwrap();
            let rho = DensityMatrix::from_pure(&psi).unwrap();
            assert_eq!(rho.n_qubits(), n);
            assert!((rho.trace() - 1.0).abs() < 1e-14);
            assert!((rho.purity() - 1.0).abs() < 1e-13);
            assert!((rho.fidelity(&psi).unwrap() - 1.0).abs() < 1e-13);
            let strings = all_pauli_strings(n).unwrap();
            let mut want = vec![0.0; strings.len()];
            let mut got = vec![0.0; strings.len()];
            expectations(&strings, &psi, &mut want).unwrap();
            rho.expectations(&strings, &mut got).unwrap();
            for ((s, w), g) in strings.iter().zip(&want).zip(&got) {
                assert!((w - g).abs() < 1e-13, "{s}");
                assert!((rho.expectation(s).unwrap() - w).abs() < 1e-13, "{s}");
            }
            // <phi|rho|phi> = |<phi|psi>|^2 for another pure state.
            let phi = StateVector::haar_random(n, &mut rng).unwrap();
            assert!((rho.fidelity(&phi).unwrap() - phi.fidelity(&psi).unwrap()).abs() < 1e-14);
            let p = rho.probabilities();
            assert!(
                p.iter()
                    .zip(psi.probabilities())
                    .all(|(a, b)| (a - b).abs() < 1e-15)
            );
        }
    }

    #[test]
    fn mixed_states_and_the_bloch_identity() {
        // rho = (I + r.sigma)/2 with r = (0.3, -0.4, 0.5): <X, Y, Z> = r, purity (1+|r|^2)/2.
        let (x, y, z) = (0.3, -0.4, 0.5);
        let rho = DensityMatrix::from_row_major(vec![
            c(0.5 * (1.0 + z), 0.0),
            c(0.5 * x, -0.5 * y),
            c(0.5 * x, 0.5 * y),
            c(0.5 * (1.0 - z), 0.0),
        ])
        .unwrap();
        let labels = ["X", "Y", "Z"];
        let want = [x, y, z];
        for (l, w) in labels.iter().zip(want) {
            let p = PauliString::parse_dense(l).unwrap();
            assert!((rho.expectation(&p).unwrap() - w).abs() < 1e-15, "{l}");
        }
        assert!((rho.purity() - 0.5 * (1.0 + 0.5)).abs() < 1e-15);
        let ev = rho.eigenvalues().unwrap();
        // Eigenvalues (1 -+ |r|)/2.
        let r = 0.5f64.sqrt();
        assert!((ev[0] - 0.5 * (1.0 - r)).abs() < 1e-14 && (ev[1] - 0.5 * (1.0 + r)).abs() < 1e-14);
        let mm = DensityMatrix::maximally_mixed(3).unwrap();
        assert!((mm.purity() - 0.125).abs() < 1e-15);
        assert_eq!(mm.trace(), 1.0);
        assert_eq!(mm.get(2, 2), Some(c(0.125, 0.0)));
        assert_eq!(mm.get(8, 0), None);
        let mut out = vec![0.0; 8];
        mm.probabilities_into(&mut out).unwrap();
        assert!(out.iter().all(|&p| p == 0.125));
        assert!(mm.probabilities_into(&mut [0.0; 4]).is_err());
    }

    #[test]
    fn construction_checks() {
        assert_eq!(
            DensityMatrix::from_row_major(vec![c(1.0, 0.0); 8]),
            Err(QsimError::NotDensityMatrixLength { len: 8 })
        );
        assert_eq!(
            DensityMatrix::from_row_major(vec![c(1.0, 0.0)]),
            Err(QsimError::NotDensityMatrixLength { len: 1 })
        );
        assert_eq!(
            DensityMatrix::from_row_major(vec![]),
            Err(QsimError::NotDensityMatrixLength { len: 0 })
        );
        assert!(matches!(
            DensityMatrix::from_row_major(vec![c(0.5, 0.0), c(0.1, 0.0), c(0.2, 0.0), c(0.5, 0.0)]),
            Err(QsimError::NotHermitian { .. })
        ));
        assert_eq!(
            DensityMatrix::from_row_major(vec![c(0.5, 0.0), c(0.0, 0.0), c(0.0, 0.0), c(0.6, 0.0)]),
            Err(QsimError::NotUnitTrace { trace: 1.1 })
        );
        // Trace 1 and Hermitian, but eigenvalues 1.5 and -0.5.
        let e = DensityMatrix::from_row_major(vec![
            c(1.5, 0.0),
            c(0.0, 0.0),
            c(0.0, 0.0),
            c(-0.5, 0.0),
        ]);
        assert!(
            matches!(e, Err(QsimError::NotPositiveSemidefinite { min_eigenvalue }) if (min_eigenvalue + 0.5).abs() < 1e-14)
        );
        assert!(matches!(
            DensityMatrix::from_row_major(vec![
                c(f64::NAN, 0.0),
                c(0.0, 0.0),
                c(0.0, 0.0),
                c(1.0, 0.0)
            ]),
            Err(QsimError::NonFinite { .. })
        ));
        assert!(matches!(
            DensityMatrix::maximally_mixed(13),
            Err(QsimError::TooManyQubits { max: 12, .. })
        ));
        assert!(matches!(
            DensityMatrix::maximally_mixed(0),
            Err(QsimError::TooManyQubits { .. })
        ));
        let two = StateVector::zero(2).unwrap();
        let mut rho = DensityMatrix::maximally_mixed(1).unwrap();
        assert!(rho.set_pure(&two).is_err());
        assert!(rho.fidelity(&two).is_err());
        assert!(
            rho.expectation(&PauliString::parse_dense("ZZ").unwrap())
                .is_err()
        );
        assert!(
            rho.copy_from(&DensityMatrix::maximally_mixed(2).unwrap())
                .is_err()
        );
        let strings = [PauliString::parse_dense("Z").unwrap()];
        assert!(matches!(
            rho.expectations(&strings, &mut [0.0; 2]),
            Err(QsimError::DimensionMismatch {
                expected: 1,
                found: 2
            })
        ));
        rho.set_pure(&StateVector::basis(1, 1).unwrap()).unwrap();
        assert_eq!(rho.entries(), &[c(0., 0.), c(0., 0.), c(0., 0.), c(1., 0.)]);
        let mut other = DensityMatrix::maximally_mixed(1).unwrap();
        other.copy_from(&rho).unwrap();
        assert_eq!(other, rho);
    }
}
