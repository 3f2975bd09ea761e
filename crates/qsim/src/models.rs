//! The paper's model Hamiltonians.

use crate::hamiltonian::Hamiltonian;
use crate::pauli::{Pauli, PauliString, PauliSum};
use crate::state::checked_dim;
use crate::{QsimError, Result};

/// A pair of 0-based qubits `first < second`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct QubitPair {
    /// The smaller index.
    pub first: usize,
    /// The larger index.
    pub second: usize,
}

fn single_qubit(z: f64, x: f64) -> Hamiltonian {
    // 1 qubit is within 1..=MAX_QUBITS; both strings are built on 1 qubit and the
    // coefficients are finite constants, so none of these calls can fail.
    let mut s = PauliSum::new(1).expect("1 qubit is valid");
    s.push(
        z,
        PauliString::single(1, 0, Pauli::Z).expect("1 qubit is valid"),
    )
    .expect("finite coefficient, matching qubit count");
    s.push(
        x,
        PauliString::single(1, 0, Pauli::X).expect("1 qubit is valid"),
    )
    .expect("finite coefficient, matching qubit count");
    Hamiltonian::pauli_sum(s)
}

/// `H0 = -1/2 sigma_z + 2 sigma_x` (eq. 9).
pub fn single_qubit_h0() -> Hamiltonian {
    single_qubit(-0.5, 2.0)
}

/// `H1 = -1/2 sigma_z - 2 sigma_x` (eq. 9).
pub fn single_qubit_h1() -> Hamiltonian {
    single_qubit(-0.5, -2.0)
}

/// The Ising chain `H0 = -J sum_{j=1}^{N-1} sigma^z_j sigma^z_{j+1}` (eq. 12, open
/// boundary; eq. 15 is `N = 2`, `J = 1/2`). Diagonal, so its propagator is O(d).
pub fn ising_chain(n_qubits: usize, j: f64) -> Result<Hamiltonian> {
    checked_dim(n_qubits)?;
    if !j.is_finite() {
        return Err(QsimError::NonFinite { what: "coupling J" });
    }
    let mut s = PauliSum::new(n_qubits)?;
    for q in 0..n_qubits.saturating_sub(1) {
        s.push(-j, PauliString::zz(n_qubits, q, q + 1)?)?;
    }
    Ok(Hamiltonian::pauli_sum(s))
}

/// The transverse field `H1 = -sum_{j=1}^N sigma^x_j` (eq. 13, 6-2); its propagator is a
/// product of single-qubit rotations.
pub fn transverse_field(n_qubits: usize) -> Result<Hamiltonian> {
    checked_dim(n_qubits)?;
    let mut s = PauliSum::new(n_qubits)?;
    for q in 0..n_qubits {
        s.push(-1.0, PauliString::single(n_qubits, q, Pauli::X)?)?;
    }
    Ok(Hamiltonian::pauli_sum(s))
}

/// All pairs `j < k` in the order of eq. 6-4: `(0,1), (0,2), ..., (0,N-1), (1,2), ...,
/// (N-2,N-1)`; `N(N-1)/2` of them. Empty beyond [`crate::MAX_QUBITS`]: no operator on so
/// many qubits can be built (its constructors return [`QsimError::TooManyQubits`]), so the
/// `O(N^2)` list is not allocated.
pub fn zz_pairs(n_qubits: usize) -> Vec<QubitPair> {
    if n_qubits > crate::MAX_QUBITS {
        return Vec::new();
    }
    (0..n_qubits)
        .flat_map(|a| {
            (a + 1..n_qubits).map(move |b| QubitPair {
                first: a,
                second: b,
            })
        })
        .collect()
}

/// The QAOA cost `H0 = sum_{j<k} w_jk sigma^z_j sigma^z_k` (eq. 6-1), weights in
/// [`zz_pairs`] order, stored as its diagonal.
pub fn weighted_zz(n_qubits: usize, weights: &[f64]) -> Result<Hamiltonian> {
    let dim = checked_dim(n_qubits)?;
    let pairs = zz_pairs(n_qubits);
    if weights.len() != pairs.len() {
        return Err(QsimError::DimensionMismatch {
            expected: pairs.len(),
            found: weights.len(),
        });
    }
    if weights.iter().any(|w| !w.is_finite()) {
        return Err(QsimError::NonFinite { what: "weights" });
    }
    let mut diag = vec![0.0; dim];
    for (p, &w) in pairs.iter().zip(weights) {
        let mask = (1usize << (n_qubits - 1 - p.first)) | (1usize << (n_qubits - 1 - p.second));
        for (b, v) in diag.iter_mut().enumerate() {
            *v += if (b & mask).count_ones() & 1 == 1 {
                -w
            } else {
                w
            };
        }
    }
    Hamiltonian::diagonal(n_qubits, diag)
}

/// `N(N-1)/2` weights `w_jk ~ U(0,1)` in [`zz_pairs`] order (Section IV.C). Empty (and
/// no draws) beyond [`crate::MAX_QUBITS`], as [`zz_pairs`]; [`weighted_zz`] then reports
/// the qubit count.
pub fn random_weights<R: rand::Rng + ?Sized>(n_qubits: usize, rng: &mut R) -> Vec<f64> {
    if n_qubits > crate::MAX_QUBITS {
        return Vec::new();
    }
    let m = n_qubits * n_qubits.saturating_sub(1) / 2;
    (0..m).map(|_| rng.random::<f64>()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::StateVector;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn single_qubit_models_match_eq_9() {
        let h0 = single_qubit_h0().to_dense().unwrap();
        // -1/2 Z + 2 X = [[-1/2, 2], [2, 1/2]].
        let m = h0.as_matrix();
        assert_eq!(m.get(0, 0).re, -0.5);
        assert_eq!(m.get(1, 1).re, 0.5);
        assert_eq!(m.get(0, 1).re, 2.0);
        assert_eq!(
            single_qubit_h1()
                .to_dense()
                .unwrap()
                .as_matrix()
                .get(1, 0)
                .re,
            -2.0
        );
    }

    #[test]
    fn pairs_and_weighted_zz() {
        assert!(zz_pairs(crate::MAX_QUBITS + 1).is_empty());
        assert!(zz_pairs(usize::MAX).is_empty());
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        assert!(random_weights(1 << 40, &mut r).is_empty());
        assert!(matches!(
            weighted_zz(1 << 40, &random_weights(1 << 40, &mut r)),
            Err(QsimError::TooManyQubits { .. })
        ));
        let p = zz_pairs(4);
        assert_eq!(p.len(), 6);
        assert_eq!(
            p[0],
            QubitPair {
                first: 0,
                second: 1
            }
        );
        assert_eq!(
            p[2],
            QubitPair {
                first: 0,
                second: 3
            }
        );
        assert_eq!(
            p[3],
            QubitPair {
                first: 1,
                second: 2
            }
        );
        assert_eq!(
            p[5],
            QubitPair {
                first: 2,
                second: 3
            }
        );
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let w = random_weights(4, &mut rng);
        assert_eq!(w.len(), 6);
        assert!(w.iter().all(|x| (0.0..1.0).contains(x)));
        let h = weighted_zz(4, &w).unwrap();
        // <b|H|b> = sum w_jk z_j z_k with z = +1 for bit 0, -1 for bit 1 (qubit 0 = MSB).
        let d = h.diagonal_entries().unwrap();
        for (b, &v) in d.iter().enumerate() {
            let z = |q: usize| if (b >> (3 - q)) & 1 == 1 { -1.0 } else { 1.0 };
            let e: f64 = p
                .iter()
                .zip(&w)
                .map(|(pr, wi)| wi * z(pr.first) * z(pr.second))
                .sum();
            assert!((v - e).abs() < 1e-14);
        }
        // |+>^N has <Z_j Z_k> = 0, so <H0> = 0.
        assert!(h.expectation(&StateVector::plus(4).unwrap()).unwrap().abs() < 1e-14);
        assert!(matches!(
            weighted_zz(4, &w[..5]),
            Err(QsimError::DimensionMismatch {
                expected: 6,
                found: 5
            })
        ));
        assert!(matches!(
            weighted_zz(2, &[f64::NAN]),
            Err(QsimError::NonFinite { .. })
        ));
        assert!(ising_chain(0, 1.0).is_err());
        assert!(ising_chain(3, f64::NAN).is_err());
        assert!(transverse_field(crate::MAX_QUBITS + 1).is_err());
    }
}
