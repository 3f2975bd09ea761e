//! Hamiltonians (dense, diagonal, Pauli sums), perturbations and spectra.

use crate::eigen::{Eigen, eigenvalues};
use crate::matrix::{DenseMatrix, HermitianMatrix};
use crate::pauli::PauliSum;
use crate::state::{StateVector, checked_dim};
use crate::{C64, QsimError, Result};

#[derive(Clone, Debug)]
enum Repr {
    Dense(HermitianMatrix),
    Diagonal(Vec<f64>),
    PauliSum(PauliSum),
}

/// A Hermitian operator on `N` qubits in the cheapest exact representation: a dense
/// Hermitian matrix, a real diagonal (e.g. `sum w_jk Z_j Z_k`), or a sum of Pauli strings.
#[derive(Clone, Debug)]
pub struct Hamiltonian {
    n_qubits: usize,
    repr: Repr,
}

/// Smallest and largest eigenvalue, for the approximation ratio
/// `R = 1 - (E - E_min) / (E_max - E_min)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpectrumBounds {
    /// `E_min`, the ground-state energy.
    pub min: f64,
    /// `E_max`, the largest eigenvalue.
    pub max: f64,
}

/// A lowest eigenpair `H|g> = E_0|g>`.
#[derive(Clone, Debug)]
pub struct GroundState {
    /// The ground-state energy `E_0`.
    pub energy: f64,
    /// A normalised ground state (one of them if `E_0` is degenerate).
    pub state: StateVector,
}

fn check_dim_of(n_qubits: usize, found: usize) -> Result<usize> {
    let dim = checked_dim(n_qubits)?;
    if dim != found {
        return Err(QsimError::DimensionMismatch {
            expected: dim,
            found,
        });
    }
    Ok(dim)
}

impl Hamiltonian {
    /// A dense Hermitian Hamiltonian; `m` must be `2^N x 2^N`.
    pub fn dense(n_qubits: usize, m: HermitianMatrix) -> Result<Self> {
        check_dim_of(n_qubits, m.dim())?;
        Ok(Self {
            n_qubits,
            repr: Repr::Dense(m),
        })
    }

    /// A Hamiltonian diagonal in the computational basis, `H = sum_b diag[b] |b><b|`.
    pub fn diagonal(n_qubits: usize, diag: Vec<f64>) -> Result<Self> {
        check_dim_of(n_qubits, diag.len())?;
        if diag.iter().any(|x| !x.is_finite()) {
            return Err(QsimError::NonFinite { what: "diagonal" });
        }
        Ok(Self {
            n_qubits,
            repr: Repr::Diagonal(diag),
        })
    }

    /// A sum of Pauli strings (kept symbolic: expectations and single-qubit propagators
    /// never build a matrix).
    pub fn pauli_sum(sum: PauliSum) -> Self {
        Self {
            n_qubits: sum.n_qubits(),
            repr: Repr::PauliSum(sum),
        }
    }

    /// Number of qubits `N`.
    pub fn n_qubits(&self) -> usize {
        self.n_qubits
    }

    /// Hilbert-space dimension `2^N`.
    pub fn dim(&self) -> usize {
        1 << self.n_qubits
    }

    /// The Pauli sum, if this Hamiltonian is stored as one.
    pub fn as_pauli_sum(&self) -> Option<&PauliSum> {
        match &self.repr {
            Repr::PauliSum(s) => Some(s),
            _ => None,
        }
    }

    /// The dense matrix (memory `16 * 4^N` bytes).
    ///
    /// A diagonal or Pauli-sum Hamiltonian fails with [`QsimError::TooManyQubits`] if
    /// `N > MAX_DENSE_QUBITS` ([`MAX_DENSE_QUBITS`](crate::MAX_DENSE_QUBITS)); a dense one
    /// is returned as stored (a copy of the caller's matrix).
    pub fn to_dense(&self) -> Result<HermitianMatrix> {
        Ok(match &self.repr {
            Repr::Dense(m) => m.clone(),
            Repr::Diagonal(d) => {
                crate::check_dense_qubits(self.n_qubits)?;
                let mut m = DenseMatrix::zeros(d.len())?;
                for (i, &v) in d.iter().enumerate() {
                    m.set(i, i, C64::new(v, 0.0));
                }
                HermitianMatrix::from_trusted(m)
            }
            // A real combination of Hermitian Pauli strings is exactly Hermitian.
            Repr::PauliSum(s) => HermitianMatrix::from_trusted(s.to_matrix()?),
        })
    }

    /// The diagonal, if `H` is diagonal in the computational basis (diagonal storage or a
    /// sum of `I`/`Z` strings).
    pub fn diagonal_entries(&self) -> Option<Vec<f64>> {
        match &self.repr {
            Repr::Diagonal(d) => Some(d.clone()),
            Repr::PauliSum(s) => s.diagonal_entries(),
            Repr::Dense(_) => None,
        }
    }

    /// `<psi|H|psi>`.
    pub fn expectation(&self, state: &StateVector) -> Result<f64> {
        self.check_state(state)?;
        let psi = state.amplitudes();
        Ok(match &self.repr {
            Repr::Diagonal(d) => psi.iter().zip(d).map(|(a, v)| a.norm_sqr() * v).sum(),
            Repr::PauliSum(s) => s.expectation(state)?,
            Repr::Dense(m) => {
                let m = m.as_matrix();
                let mut e = 0.0;
                for (j, &xj) in psi.iter().enumerate() {
                    let col: C64 = m.col(j).iter().zip(psi).map(|(a, xi)| xi.conj() * a).sum();
                    e += (col * xj).re;
                }
                e
            }
        })
    }

    /// `Tr(H rho)` for a density matrix of the same qubit count (the energy of a mixed
    /// state).
    ///
    /// # Errors
    /// [`QsimError::DimensionMismatch`] for another qubit count.
    pub fn expectation_mixed(&self, rho: &crate::DensityMatrix) -> Result<f64> {
        let d = self.dim();
        if rho.dim() != d {
            return Err(QsimError::DimensionMismatch {
                expected: d,
                found: rho.dim(),
            });
        }
        let r = rho.entries();
        Ok(match &self.repr {
            Repr::Diagonal(v) => (0..d).map(|i| v[i] * r[i * d + i].re).sum(),
            Repr::PauliSum(s) => {
                let mut e = 0.0;
                for t in s.terms() {
                    e += t.coeff * rho.expectation(&t.string)?;
                }
                e
            }
            Repr::Dense(m) => {
                // Tr(H rho) = sum_ij H_ij rho_ji; both Hermitian, so the sum is real.
                let m = m.as_matrix();
                let mut e = 0.0;
                for i in 0..d {
                    for j in 0..d {
                        e += (m.get(i, j) * r[j * d + i]).re;
                    }
                }
                e
            }
        })
    }

    /// `out = H psi` without allocating (e.g. for gradients); `out.len()` must be `2^N`.
    pub fn apply_into(&self, state: &StateVector, out: &mut [C64]) -> Result<()> {
        self.check_state(state)?;
        if out.len() != self.dim() {
            return Err(QsimError::DimensionMismatch {
                expected: self.dim(),
                found: out.len(),
            });
        }
        let psi = state.amplitudes();
        match &self.repr {
            Repr::Diagonal(d) => {
                for ((o, a), v) in out.iter_mut().zip(psi).zip(d) {
                    *o = a * v;
                }
            }
            Repr::PauliSum(s) => {
                out.iter_mut().for_each(|o| *o = C64::new(0.0, 0.0));
                for t in s.terms() {
                    t.string.apply_add(t.coeff, psi, out);
                }
            }
            Repr::Dense(m) => m.as_matrix().apply_slice(psi, out)?,
        }
        Ok(())
    }

    /// `H(delta) = H + delta * H~` (paper, Section II and IV.A); `delta >= 0` finite.
    /// `delta = 0` returns `H` unchanged, keeping its fast representation; otherwise the
    /// result is dense and fails as [`to_dense`](Self::to_dense) does.
    pub fn perturbed(&self, delta: f64, perturbation: &HermitianMatrix) -> Result<Hamiltonian> {
        if !delta.is_finite() || delta < 0.0 {
            return Err(QsimError::InvalidParameter {
                name: "delta",
                value: delta,
                reason: "must be finite and >= 0",
            });
        }
        if perturbation.dim() != self.dim() {
            return Err(QsimError::DimensionMismatch {
                expected: self.dim(),
                found: perturbation.dim(),
            });
        }
        if delta == 0.0 {
            return Ok(self.clone());
        }
        Ok(Self {
            n_qubits: self.n_qubits,
            repr: Repr::Dense(self.to_dense()?.add_scaled(delta, perturbation)?),
        })
    }

    /// `H + delta * H~` with a fresh [`HermitianMatrix::random_perturbation`]. The
    /// perturbation is drawn even when `delta = 0`, so the RNG stream does not depend on
    /// `delta`.
    pub fn with_random_perturbation<R: rand::Rng + ?Sized>(
        &self,
        delta: f64,
        rng: &mut R,
    ) -> Result<Hamiltonian> {
        crate::check_dense_qubits(self.n_qubits)?;
        let p = HermitianMatrix::random_perturbation(self.dim(), rng)?;
        self.perturbed(delta, &p)
    }

    /// `factor * self` in the same representation (e.g. a miscalibrated drive amplitude);
    /// `factor` must be finite.
    pub fn scaled(&self, factor: f64) -> Result<Hamiltonian> {
        if !factor.is_finite() {
            return Err(QsimError::InvalidParameter {
                name: "factor",
                value: factor,
                reason: "must be finite",
            });
        }
        let repr = match &self.repr {
            Repr::Dense(m) => Repr::Dense(m.scaled(factor)),
            Repr::Diagonal(d) => Repr::Diagonal(d.iter().map(|x| x * factor).collect()),
            Repr::PauliSum(sum) => {
                let mut s = PauliSum::new(self.n_qubits)?;
                for t in sum.terms() {
                    s.push(factor * t.coeff, t.string.clone())?;
                }
                Repr::PauliSum(s)
            }
        };
        Ok(Self {
            n_qubits: self.n_qubits,
            repr,
        })
    }

    /// `self + other` in the cheapest representation that holds both (Pauli sums stay
    /// symbolic, two diagonals stay diagonal, anything else becomes dense); e.g. the
    /// target `H0 + H1` of eq. 17. A dense result fails as [`to_dense`](Self::to_dense)
    /// does.
    pub fn checked_add(&self, other: &Hamiltonian) -> Result<Hamiltonian> {
        if other.n_qubits != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: self.dim(),
                found: other.dim(),
            });
        }
        let repr = match (&self.repr, &other.repr) {
            (Repr::PauliSum(a), Repr::PauliSum(b)) => {
                let mut s = a.clone();
                for t in b.terms() {
                    s.push(t.coeff, t.string.clone())?;
                }
                Repr::PauliSum(s)
            }
            (Repr::Diagonal(a), Repr::Diagonal(b)) => {
                Repr::Diagonal(a.iter().zip(b).map(|(x, y)| x + y).collect())
            }
            _ => Repr::Dense(self.to_dense()?.add_scaled(1.0, &other.to_dense()?)?),
        };
        Ok(Self {
            n_qubits: self.n_qubits,
            repr,
        })
    }

    /// `E_min` and `E_max`: min/max of the diagonal when diagonal, else from the
    /// eigenvalues of the dense matrix.
    pub fn spectrum_bounds(&self) -> Result<SpectrumBounds> {
        if let Some(d) = self.diagonal_entries() {
            let min = d.iter().copied().fold(f64::INFINITY, f64::min);
            let max = d.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            return Ok(SpectrumBounds { min, max });
        }
        crate::check_dense_qubits(self.n_qubits)?;
        let ev = eigenvalues(&self.to_dense()?)?;
        // Eigenvalues come sorted ascending; the dimension is >= 2.
        Ok(SpectrumBounds {
            min: ev[0],
            max: ev[ev.len() - 1],
        })
    }

    /// The ground state (target of eq. 17 for `H0 + H1`): the lowest basis state for a
    /// diagonal `H` (the first one on ties), else the lowest eigenvector.
    pub fn ground_state(&self) -> Result<GroundState> {
        if let Some(d) = self.diagonal_entries() {
            let (idx, &energy) = d
                .iter()
                .enumerate()
                .fold(None, |best: Option<(usize, &f64)>, (i, v)| match best {
                    Some((_, b)) if *b <= *v => best,
                    _ => Some((i, v)),
                })
                .ok_or(QsimError::EigenFailed)?;
            return Ok(GroundState {
                energy,
                state: StateVector::basis(self.n_qubits, idx)?,
            });
        }
        crate::check_dense_qubits(self.n_qubits)?;
        let eig = Eigen::decompose(&self.to_dense()?)?;
        let v0 = eig.eigenvector(0);
        Ok(GroundState {
            energy: eig.values[0],
            state: StateVector::from_amplitudes_normalized(v0)?,
        })
    }

    pub(crate) fn repr_dense(&self) -> Option<&HermitianMatrix> {
        match &self.repr {
            Repr::Dense(m) => Some(m),
            _ => None,
        }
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
}

/// The approximation ratio `R = 1 - (E - E_min) / (E_max - E_min)` (1 at the ground
/// state, 0 at the top of the spectrum); 1 when the spectrum is flat.
pub fn approximation_ratio(energy: f64, bounds: SpectrumBounds) -> f64 {
    let width = bounds.max - bounds.min;
    if width <= 0.0 {
        return 1.0;
    }
    1.0 - (energy - bounds.min) / width
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models;
    use crate::pauli::{Pauli, PauliString};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn dense_energy(h: &HermitianMatrix, psi: &StateVector) -> f64 {
        let hp = h.as_matrix().apply(psi).unwrap();
        psi.amplitudes()
            .iter()
            .zip(&hp)
            .map(|(a, b)| (a.conj() * b).re)
            .sum()
    }

    fn mixed_sum(n: usize) -> PauliSum {
        let mut s = PauliSum::new(n).unwrap();
        s.push(0.7, PauliString::parse_sparse("X1 Y2", n).unwrap())
            .unwrap();
        s.push(-1.3, PauliString::parse_sparse("Z1 Z3", n).unwrap())
            .unwrap();
        s.push(0.4, PauliString::single(n, 2, Pauli::Y).unwrap())
            .unwrap();
        s.push(0.25, PauliString::identity(n).unwrap()).unwrap();
        s
    }

    #[test]
    fn scaled_multiplies_every_representation_and_keeps_it() {
        let n = 3;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let psi = StateVector::haar_random(n, &mut rng).unwrap();
        let pert = HermitianMatrix::random_perturbation(8, &mut rng).unwrap();
        let cases = [
            Hamiltonian::pauli_sum(mixed_sum(n)),
            models::ising_chain(n, 0.7).unwrap(),
            Hamiltonian::pauli_sum(mixed_sum(n))
                .perturbed(0.3, &pert)
                .unwrap(),
        ];
        for h in cases {
            let s = h.scaled(-0.97).unwrap();
            assert_eq!(s.as_pauli_sum().is_some(), h.as_pauli_sum().is_some());
            assert_eq!(
                s.diagonal_entries().is_some(),
                h.diagonal_entries().is_some()
            );
            let (e, es) = (h.expectation(&psi).unwrap(), s.expectation(&psi).unwrap());
            assert!((es + 0.97 * e).abs() < 1e-12, "{es} vs {}", -0.97 * e);
        }
        assert!(
            Hamiltonian::pauli_sum(mixed_sum(n))
                .scaled(f64::NAN)
                .is_err()
        );
    }

    #[test]
    fn mixed_energy_agrees_with_pure_on_pure_states_and_is_linear() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let a = StateVector::haar_random(2, &mut rng).unwrap();
        let b = StateVector::haar_random(2, &mut rng).unwrap();
        let h_sum = crate::models::ising_chain(2, 0.7).unwrap();
        let pert = crate::HermitianMatrix::random_perturbation(4, &mut rng).unwrap();
        let h_dense = crate::models::transverse_field(2)
            .unwrap()
            .perturbed(0.3, &pert)
            .unwrap();
        let h_diag = Hamiltonian::diagonal(2, vec![0.1, -0.4, 2.0, 0.5]).unwrap();
        for h in [&h_sum, &h_dense, &h_diag] {
            let ra = crate::DensityMatrix::from_pure(&a).unwrap();
            let e = h.expectation_mixed(&ra).unwrap();
            assert!((e - h.expectation(&a).unwrap()).abs() < 1e-12);
            // rho = (|a><a| + |b><b|)/2: the mean of the two energies.
            let rb = crate::DensityMatrix::from_pure(&b).unwrap();
            let mix: Vec<crate::C64> = ra
                .entries()
                .iter()
                .zip(rb.entries())
                .map(|(x, y)| (x + y) * 0.5)
                .collect();
            let rho = crate::DensityMatrix::from_row_major(mix).unwrap();
            let want = 0.5 * (h.expectation(&a).unwrap() + h.expectation(&b).unwrap());
            assert!((h.expectation_mixed(&rho).unwrap() - want).abs() < 1e-12);
        }
    }

    #[test]
    fn energies_agree_across_representations() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let psi = StateVector::haar_random(3, &mut rng).unwrap();
        let h = Hamiltonian::pauli_sum(mixed_sum(3));
        let dense = h.to_dense().unwrap();
        let e = h.expectation(&psi).unwrap();
        assert!((e - dense_energy(&dense, &psi)).abs() < 1e-13);
        let hd = Hamiltonian::dense(3, dense.clone()).unwrap();
        assert!((hd.expectation(&psi).unwrap() - e).abs() < 1e-13);
        let mut o1 = vec![C64::new(0.0, 0.0); 8];
        let mut o2 = o1.clone();
        h.apply_into(&psi, &mut o1).unwrap();
        hd.apply_into(&psi, &mut o2).unwrap();
        assert!(o1.iter().zip(&o2).all(|(a, b)| (a - b).norm() < 1e-13));
        // Diagonal representation.
        let w = models::random_weights(3, &mut rng);
        let hz = models::weighted_zz(3, &w).unwrap();
        let hzd = Hamiltonian::dense(3, hz.to_dense().unwrap()).unwrap();
        assert!((hz.expectation(&psi).unwrap() - hzd.expectation(&psi).unwrap()).abs() < 1e-13);
        hz.apply_into(&psi, &mut o1).unwrap();
        hzd.apply_into(&psi, &mut o2).unwrap();
        assert!(o1.iter().zip(&o2).all(|(a, b)| (a - b).norm() < 1e-13));
        let mut short = vec![C64::new(0.0, 0.0); 4];
        assert!(h.apply_into(&psi, &mut short).is_err());
        assert!(h.expectation(&StateVector::zero(2).unwrap()).is_err());
    }

    #[test]
    fn construction_errors() {
        assert!(matches!(
            Hamiltonian::diagonal(2, vec![0.0; 3]),
            Err(QsimError::DimensionMismatch {
                expected: 4,
                found: 3
            })
        ));
        assert!(matches!(
            Hamiltonian::diagonal(1, vec![0.0, f64::NAN]),
            Err(QsimError::NonFinite { .. })
        ));
        let m = HermitianMatrix::new(crate::DenseMatrix::identity(4).unwrap()).unwrap();
        assert!(Hamiltonian::dense(3, m.clone()).is_err());
        assert!(Hamiltonian::dense(2, m).is_ok());
    }

    #[test]
    fn perturbation() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let h = models::transverse_field(2).unwrap();
        let p = HermitianMatrix::random_perturbation(4, &mut rng).unwrap();
        let hp = h.perturbed(0.5, &p).unwrap();
        assert!(hp.diagonal_entries().is_none());
        let expect = h.to_dense().unwrap().as_matrix().get(1, 2) + p.as_matrix().get(1, 2) * 0.5;
        assert!((hp.to_dense().unwrap().as_matrix().get(1, 2) - expect).norm() < 1e-15);
        // delta = 0 keeps the symbolic representation.
        assert!(h.perturbed(0.0, &p).unwrap().as_pauli_sum().is_some());
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                h.perturbed(bad, &p),
                Err(QsimError::InvalidParameter { .. })
            ));
        }
        let p3 = HermitianMatrix::random_perturbation(8, &mut rng).unwrap();
        assert!(matches!(
            h.perturbed(0.1, &p3),
            Err(QsimError::DimensionMismatch { .. })
        ));
        // Seeded: same seed, same perturbed Hamiltonian.
        let a = h
            .with_random_perturbation(0.1, &mut ChaCha8Rng::seed_from_u64(5))
            .unwrap();
        let b = h
            .with_random_perturbation(0.1, &mut ChaCha8Rng::seed_from_u64(5))
            .unwrap();
        assert_eq!(a.to_dense().unwrap(), b.to_dense().unwrap());
    }

    #[test]
    fn spectra_and_ground_states() {
        // Ising chain -J sum Z_j Z_{j+1}: E_min = -J(N-1) (aligned), E_max = J(N-1).
        let h = models::ising_chain(5, 0.5).unwrap();
        let b = h.spectrum_bounds().unwrap();
        assert_eq!(
            b,
            SpectrumBounds {
                min: -2.0,
                max: 2.0
            }
        );
        let g = h.ground_state().unwrap();
        assert_eq!(g.energy, -2.0);
        assert_eq!(g.state, StateVector::zero(5).unwrap());
        // Eq. 17 for N = 2: H0 + H1 = -1/2 Z1Z2 - X1 - X2 has eigenvalues
        // -sqrt(17)/2, -1/2, 1/2, sqrt(17)/2; checked with NumPy:
        //   X=[[0,1],[1,0]]; Z=diag(1,-1); H=-.5*kron(Z,Z)-kron(X,I)-kron(I,X)
        //   numpy.linalg.eigvalsh(H) -> [-2.0615528128088303, -0.5, 0.5, 2.06155281280883]
        let target = models::ising_chain(2, 0.5)
            .unwrap()
            .checked_add(&models::transverse_field(2).unwrap())
            .unwrap();
        let b = target.spectrum_bounds().unwrap();
        let r = 17f64.sqrt() / 2.0;
        assert!((b.min + r).abs() < 1e-12 && (b.max - r).abs() < 1e-12);
        let g = target.ground_state().unwrap();
        assert!((g.energy + r).abs() < 1e-12);
        assert!((target.expectation(&g.state).unwrap() + r).abs() < 1e-12);
        assert!((g.state.norm() - 1.0).abs() < 1e-12);
        // Single qubit: H0 + H1 = -Z, ground state |0>, energy -1.
        let t1 = models::single_qubit_h0()
            .checked_add(&models::single_qubit_h1())
            .unwrap();
        let g1 = t1.ground_state().unwrap();
        assert!((g1.energy + 1.0).abs() < 1e-12);
        assert!((g1.state.fidelity(&StateVector::zero(1).unwrap()).unwrap() - 1.0).abs() < 1e-12);
        // Mixed representations add densely.
        let mixed = models::weighted_zz(2, &[1.0])
            .unwrap()
            .checked_add(&target)
            .unwrap();
        assert!(mixed.as_pauli_sum().is_none());
        assert!(
            models::weighted_zz(2, &[1.0])
                .unwrap()
                .checked_add(&models::single_qubit_h0())
                .is_err()
        );
    }

    #[test]
    fn to_dense_and_checked_add_refuse_huge_matrices() {
        // 20 qubits: a dense matrix would take 16 TiB.
        let tf = models::transverse_field(20).unwrap();
        assert!(matches!(
            tf.to_dense(),
            Err(QsimError::TooManyQubits {
                requested: 20,
                max: 12
            })
        ));
        let diag = Hamiltonian::diagonal(20, vec![0.5; 1 << 20]).unwrap();
        assert!(matches!(
            diag.to_dense(),
            Err(QsimError::TooManyQubits {
                requested: 20,
                max: 12
            })
        ));
        // Mixed representations go dense; two diagonals stay diagonal.
        assert!(matches!(
            tf.checked_add(&diag),
            Err(QsimError::TooManyQubits {
                requested: 20,
                max: 12
            })
        ));
        assert!(
            diag.checked_add(&diag)
                .unwrap()
                .diagonal_entries()
                .is_some()
        );
        // Dense storage is returned as stored.
        let h = models::single_qubit_h0();
        let d = Hamiltonian::dense(1, h.to_dense().unwrap()).unwrap();
        assert_eq!(d.to_dense().unwrap(), h.to_dense().unwrap());
    }

    #[test]
    fn dense_work_is_bounded() {
        // 13 qubits of a non-diagonal Pauli sum: the eigen path would need a 2 GiB matrix.
        let h = models::transverse_field(13).unwrap();
        assert!(matches!(
            h.spectrum_bounds(),
            Err(QsimError::TooManyQubits {
                requested: 13,
                max: 12
            })
        ));
        assert!(h.ground_state().is_err());
        let mut s = PauliSum::new(13).unwrap();
        s.push(1.0, PauliString::parse_sparse("X1 X2", 13).unwrap())
            .unwrap();
        assert!(matches!(
            crate::Propagator::new(&Hamiltonian::pauli_sum(s.clone())),
            Err(QsimError::TooManyQubits { .. })
        ));
        assert!(crate::ChebyshevPropagator::new(&Hamiltonian::pauli_sum(s)).is_err());
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(matches!(
            h.with_random_perturbation(0.1, &mut rng),
            Err(QsimError::TooManyQubits { .. })
        ));
        // The fast paths have no such limit.
        assert!(crate::Propagator::new(&h).is_ok());
        assert!(
            models::ising_chain(20, 1.0)
                .unwrap()
                .spectrum_bounds()
                .is_ok()
        );
    }

    #[test]
    fn approximation_ratio_formula() {
        let b = SpectrumBounds {
            min: -3.0,
            max: 1.0,
        };
        assert_eq!(approximation_ratio(-3.0, b), 1.0);
        assert_eq!(approximation_ratio(1.0, b), 0.0);
        assert_eq!(approximation_ratio(-1.0, b), 0.5);
        assert_eq!(
            approximation_ratio(2.0, SpectrumBounds { min: 2.0, max: 2.0 }),
            1.0
        );
    }
}
