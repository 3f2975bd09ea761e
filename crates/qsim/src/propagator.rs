//! Exact propagators `|psi> <- exp(-i t H)|psi>`.

use crate::eigen::{ApplyScratch, Eigen};
use crate::hamiltonian::Hamiltonian;
use crate::pauli::Pauli;
use crate::state::StateVector;
use crate::{C64, QsimError, Result};

/// Which exact method a [`Propagator`] uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PropagatorKind {
    /// `H` diagonal: `psi_b <- exp(-i t H_bb) psi_b`, O(d).
    Diagonal,
    /// `H = c_0 I + sum_q (a_q X_q + b_q Y_q + c_q Z_q)`: one 2x2 rotation per qubit, O(N d).
    LocalRotations,
    /// Dense `H = V diag(lambda) V^dagger`, diagonalised once: O(d^2) per application.
    Eigen,
    /// Dense `H` on at least [`CHEBYSHEV_MIN_QUBITS`] qubits: the Chebyshev series
    /// ([`crate::ChebyshevPropagator`]), no diagonalisation, about `|t| ||H||` matrix-vector
    /// products per application.
    Chebyshev,
}

/// From this many qubits on, [`Propagator::new`] expands a dense `H` in Chebyshev
/// polynomials instead of diagonalising it: at `N = 11` an eigendecomposition (`O(d^3)`,
/// `d = 2048`) costs seconds, more than the few applications a freshly perturbed
/// Hamiltonian gets in one trajectory.
pub const CHEBYSHEV_MIN_QUBITS: usize = 11;

/// Coefficients of `a X + b Y + c Z` on one qubit.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct LocalField {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Clone, Debug)]
enum Method {
    Diagonal(Vec<f64>),
    LocalRotations {
        /// Coefficient of the identity (a global phase).
        offset: f64,
        /// One field per qubit (0-based, qubit 0 = most significant bit).
        fields: Vec<LocalField>,
    },
    Eigen {
        /// Boxed: much larger than the other variants.
        eig: Box<Eigen>,
        /// Working vectors, reused so `apply` never allocates.
        scratch: ApplyScratch,
    },
    Chebyshev(Box<crate::chebyshev::ChebyshevPropagator>),
}

/// `exp(-i t H)` for any real `t` (negative durations included), prepared once per
/// Hamiltonian and applied in place without allocating.
#[derive(Clone, Debug)]
pub struct Propagator {
    n_qubits: usize,
    method: Method,
}

impl Propagator {
    /// Prepares the cheapest exact method for `h`: [`PropagatorKind::Diagonal`] if `h` is
    /// diagonal, [`PropagatorKind::LocalRotations`] if it is a Pauli sum of single-qubit
    /// terms (e.g. `-sum_j X_j`, eq. 13), else one eigendecomposition
    /// ([`PropagatorKind::Eigen`]) below [`CHEBYSHEV_MIN_QUBITS`] qubits and the Chebyshev
    /// series ([`PropagatorKind::Chebyshev`]) from there on.
    pub fn new(h: &Hamiltonian) -> Result<Self> {
        let n_qubits = h.n_qubits();
        if let Some(d) = h.diagonal_entries() {
            return Ok(Self {
                n_qubits,
                method: Method::Diagonal(d),
            });
        }
        // Written without a let-chain: the workspace's rust-version is 1.85.
        let local = h
            .as_pauli_sum()
            .filter(|sum| sum.terms().iter().all(|t| t.string.weight() <= 1));
        if let Some(sum) = local {
            let mut offset = 0.0;
            let mut fields = vec![LocalField::default(); n_qubits];
            for t in sum.terms() {
                match (0..n_qubits).find(|&q| t.string.pauli(q) != Pauli::I) {
                    None => offset += t.coeff,
                    Some(q) => match t.string.pauli(q) {
                        Pauli::X => fields[q].x += t.coeff,
                        Pauli::Y => fields[q].y += t.coeff,
                        Pauli::Z => fields[q].z += t.coeff,
                        Pauli::I => {}
                    },
                }
            }
            return Ok(Self {
                n_qubits,
                method: Method::LocalRotations { offset, fields },
            });
        }
        crate::check_dense_qubits(n_qubits)?;
        if n_qubits >= CHEBYSHEV_MIN_QUBITS {
            return Ok(Self {
                n_qubits,
                method: Method::Chebyshev(Box::new(crate::chebyshev::ChebyshevPropagator::new(h)?)),
            });
        }
        let dense;
        let m = match h.repr_dense() {
            Some(m) => m,
            None => {
                dense = h.to_dense()?;
                &dense
            }
        };
        let eig = Eigen::decompose(m)?;
        Ok(Self {
            n_qubits,
            method: Method::Eigen {
                eig: Box::new(eig),
                scratch: ApplyScratch::new(m.dim()),
            },
        })
    }

    /// The method chosen by [`Propagator::new`].
    pub fn kind(&self) -> PropagatorKind {
        match self.method {
            Method::Diagonal(_) => PropagatorKind::Diagonal,
            Method::LocalRotations { .. } => PropagatorKind::LocalRotations,
            Method::Eigen { .. } => PropagatorKind::Eigen,
            Method::Chebyshev(_) => PropagatorKind::Chebyshev,
        }
    }

    /// Number of qubits `N`.
    pub fn n_qubits(&self) -> usize {
        self.n_qubits
    }

    /// `|psi> <- exp(-i t H)|psi>` for any finite `t`; no allocation.
    pub fn apply(&mut self, t: f64, state: &mut StateVector) -> Result<()> {
        if !t.is_finite() {
            return Err(QsimError::NonFinite { what: "duration t" });
        }
        if state.n_qubits() != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: 1 << self.n_qubits,
                found: state.dim(),
            });
        }
        if let Method::Chebyshev(c) = &mut self.method {
            return c.apply(t, state);
        }
        let n = self.n_qubits;
        let psi = state.amplitudes_mut();
        match &mut self.method {
            Method::Diagonal(d) => {
                for (a, &e) in psi.iter_mut().zip(d.iter()) {
                    let (s, c) = (-t * e).sin_cos();
                    *a *= C64::new(c, s);
                }
            }
            Method::LocalRotations { offset, fields } => {
                for (q, f) in fields.iter().enumerate() {
                    rotate_qubit(psi, n, q, *f, t);
                }
                if *offset != 0.0 {
                    let (s, c) = (-t * *offset).sin_cos();
                    let ph = C64::new(c, s);
                    psi.iter_mut().for_each(|a| *a *= ph);
                }
            }
            Method::Eigen { eig, scratch } => eig.apply_exp(t, psi, scratch),
            // Handled above: it works on the state, not its amplitudes.
            Method::Chebyshev(_) => {}
        }
        Ok(())
    }
}

/// `psi <- exp(-i t (a X + b Y + c Z))_q psi`, with
/// `exp(-i t r n.sigma) = cos(t r) I - i sin(t r) n.sigma`, `r = |(a, b, c)|`.
fn rotate_qubit(psi: &mut [C64], n_qubits: usize, q: usize, f: LocalField, t: f64) {
    let r = (f.x * f.x + f.y * f.y + f.z * f.z).sqrt();
    if r == 0.0 {
        return;
    }
    let (s, c) = (t * r).sin_cos();
    let (nx, ny, nz) = (f.x / r * s, f.y / r * s, f.z / r * s);
    // n.sigma = [[nz, nx - i ny], [nx + i ny, -nz]] (times sin folded in above).
    let u00 = C64::new(c, -nz);
    let u01 = C64::new(-ny, -nx);
    let u10 = C64::new(ny, -nx);
    let u11 = C64::new(c, nz);
    let bit = 1usize << (n_qubits - 1 - q);
    for block in psi.chunks_exact_mut(2 * bit) {
        let (lo, hi) = block.split_at_mut(bit);
        for (a0, a1) in lo.iter_mut().zip(hi.iter_mut()) {
            let (x0, x1) = (*a0, *a1);
            *a0 = u00 * x0 + u01 * x1;
            *a1 = u10 * x0 + u11 * x1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matrix::{DenseMatrix, HermitianMatrix};
    use crate::models;
    use crate::pauli::{PauliString, PauliSum};
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn c(re: f64, im: f64) -> C64 {
        C64::new(re, im)
    }

    /// Independent reference: exp(-i t H) psi by scaling and squaring of a Taylor series
    /// on the dense matrix (row-major), `||t H / 2^s||_1 <= 1/2`, 30 terms.
    fn taylor_expm_apply(h: &HermitianMatrix, t: f64, psi: &[C64]) -> Vec<C64> {
        let d = h.dim();
        let a: Vec<C64> = h
            .as_matrix()
            .to_row_major()
            .iter()
            .map(|z| z * c(0.0, -t))
            .collect();
        let norm1 = (0..d)
            .map(|j| (0..d).map(|i| a[i * d + j].norm()).sum::<f64>())
            .fold(0.0, f64::max);
        let mut s = 0;
        while norm1 / f64::powi(2.0, s) > 0.5 {
            s += 1;
        }
        let scale = f64::powi(2.0, -s);
        let a: Vec<C64> = a.iter().map(|z| z * scale).collect();
        let matmul = |x: &[C64], y: &[C64]| -> Vec<C64> {
            let mut out = vec![c(0.0, 0.0); d * d];
            for i in 0..d {
                for k in 0..d {
                    let xik = x[i * d + k];
                    for j in 0..d {
                        out[i * d + j] += xik * y[k * d + j];
                    }
                }
            }
            out
        };
        let mut e = DenseMatrix::identity(d).unwrap().to_row_major();
        let mut term = e.clone();
        for k in 1..30 {
            term = matmul(&term, &a).iter().map(|z| z / k as f64).collect();
            e.iter_mut().zip(&term).for_each(|(x, y)| *x += y);
        }
        for _ in 0..s {
            e = matmul(&e, &e);
        }
        (0..d)
            .map(|i| (0..d).map(|j| e[i * d + j] * psi[j]).sum())
            .collect()
    }

    fn max_diff(a: &[C64], b: &[C64]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).norm())
            .fold(0.0, f64::max)
    }

    #[test]
    fn a_yy_chain_of_nine_qubits_decomposes_and_agrees_with_chebyshev() {
        // 0.5 sum_j Y_j Y_j+1 on 9 qubits: a spectrum with a large zero eigenspace, whose
        // QL sweeps once stalled on rounding-size diagonals (EigenFailed).
        let n = 9;
        let text: Vec<String> = (1..n).map(|j| format!("+ 0.5 Y{j} Y{}", j + 1)).collect();
        let h = Hamiltonian::pauli_sum(crate::PauliSum::parse(&text.join(" "), n).unwrap());
        let mut exact = Propagator::new(&h).unwrap();
        assert_eq!(exact.kind(), PropagatorKind::Eigen);
        let mut cheb = crate::ChebyshevPropagator::new(&h).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let start = StateVector::haar_random(n, &mut rng).unwrap();
        let (mut a, mut b) = (start.clone(), start);
        exact.apply(1.3, &mut a).unwrap();
        cheb.apply(1.3, &mut b).unwrap();
        let gap = a
            .amplitudes()
            .iter()
            .zip(b.amplitudes())
            .map(|(x, y)| (x - y).norm())
            .fold(0.0, f64::max);
        assert!(gap < 1e-10, "{gap}");
    }

    #[test]
    fn large_dense_hamiltonians_use_the_chebyshev_series() {
        // exp(-i t X1 X2) = cos t - i sin t X1 X2 on 11 qubits: X1 X2 flips the two most
        // significant bits.
        let n = CHEBYSHEV_MIN_QUBITS;
        let mut sum = crate::PauliSum::new(n).unwrap();
        sum.push(1.0, crate::PauliString::parse_sparse("X1 X2", n).unwrap())
            .unwrap();
        let mut prop = Propagator::new(&Hamiltonian::pauli_sum(sum)).unwrap();
        assert_eq!(prop.kind(), PropagatorKind::Chebyshev);
        let mut psi = StateVector::basis(n, 5).unwrap();
        let t = 0.7;
        prop.apply(t, &mut psi).unwrap();
        let a = psi.amplitudes();
        let flipped = 5 | (0b11 << (n - 2));
        assert!((a[5] - C64::new(t.cos(), 0.0)).norm() < 1e-12);
        assert!((a[flipped] - C64::new(0.0, -t.sin())).norm() < 1e-12);
        assert!((psi.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rabi_oscillation() {
        // H = -X: exp(i t X)|0> = cos t|0> + i sin t|1>, <Z>(t) = cos 2t.
        let h = models::transverse_field(1).unwrap();
        let mut local = Propagator::new(&h).unwrap();
        assert_eq!(local.kind(), PropagatorKind::LocalRotations);
        let mut eigen =
            Propagator::new(&Hamiltonian::dense(1, h.to_dense().unwrap()).unwrap()).unwrap();
        assert_eq!(eigen.kind(), PropagatorKind::Eigen);
        let z = PauliString::parse_dense("Z").unwrap();
        for &t in &[0.0, 0.4, -1.1, 3.0, 12.5] {
            for p in [&mut local, &mut eigen] {
                let mut psi = StateVector::zero(1).unwrap();
                p.apply(t, &mut psi).unwrap();
                let a = psi.amplitudes();
                assert!((a[0] - c(f64::cos(t), 0.0)).norm() < 1e-12);
                assert!((a[1] - c(0.0, f64::sin(t))).norm() < 1e-12);
                assert!((z.expectation(&psi).unwrap() - (2.0 * t).cos()).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn perturbed_single_qubit_matches_scipy() {
        // SciPy reference (scipy.linalg.expm), recorded:
        //   X=[[0,1],[1,0]]; Z=diag(1,-1); Ht=[[0.3,0.2+0.7j],[0.2-0.7j,0.9]]
        //   H=-0.5*Z+2*X+0.1*Ht
        //   expm(-1j*1.3*H)@[1,0]      -> [-0.9000407825834209+0.17528997224822065j,
        //                                  -0.04484808606668045-0.3964702567557846j]
        //   expm(2.1j*H)@([1,1j]/sqrt2) -> [0.3950502987210769+0.24403408757857728j,
        //                                  0.2561209020138913-0.8478117179726097j]
        let ht = HermitianMatrix::from_row_major(
            2,
            &[c(0.3, 0.), c(0.2, 0.7), c(0.2, -0.7), c(0.9, 0.)],
        )
        .unwrap();
        let h = models::single_qubit_h0().perturbed(0.1, &ht).unwrap();
        let mut p = Propagator::new(&h).unwrap();
        let mut psi = StateVector::zero(1).unwrap();
        p.apply(1.3, &mut psi).unwrap();
        let want = [
            c(-0.9000407825834209, 0.17528997224822065),
            c(-0.04484808606668045, -0.3964702567557846),
        ];
        assert!(max_diff(psi.amplitudes(), &want) < 1e-13);
        let h2 = std::f64::consts::FRAC_1_SQRT_2;
        let mut psi = StateVector::from_amplitudes(vec![c(h2, 0.), c(0., h2)]).unwrap();
        p.apply(-2.1, &mut psi).unwrap();
        let want = [
            c(0.3950502987210769, 0.24403408757857728),
            c(0.2561209020138913, -0.8478117179726097),
        ];
        assert!(max_diff(psi.amplitudes(), &want) < 1e-13);
    }

    #[test]
    fn all_methods_match_taylor_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let n = 3;
        let mut local = PauliSum::new(n).unwrap();
        local
            .push(0.8, PauliString::parse_sparse("X1", n).unwrap())
            .unwrap();
        local
            .push(-0.3, PauliString::parse_sparse("Y1", n).unwrap())
            .unwrap();
        local
            .push(1.7, PauliString::parse_sparse("Z2", n).unwrap())
            .unwrap();
        local
            .push(-1.0, PauliString::parse_sparse("Y3", n).unwrap())
            .unwrap();
        local.push(0.6, PauliString::identity(n).unwrap()).unwrap();
        let w = models::random_weights(n, &mut rng);
        let cases = [
            (
                Hamiltonian::pauli_sum(local),
                PropagatorKind::LocalRotations,
            ),
            (
                models::weighted_zz(n, &w).unwrap(),
                PropagatorKind::Diagonal,
            ),
            (
                models::ising_chain(n, 1.0).unwrap(),
                PropagatorKind::Diagonal,
            ),
            (
                models::transverse_field(n)
                    .unwrap()
                    .with_random_perturbation(0.3, &mut rng)
                    .unwrap(),
                PropagatorKind::Eigen,
            ),
            (
                Hamiltonian::pauli_sum(
                    PauliSum::from_terms(
                        n,
                        vec![crate::PauliTerm {
                            coeff: 0.9,
                            string: PauliString::parse_dense("XYZ").unwrap(),
                        }],
                    )
                    .unwrap(),
                ),
                PropagatorKind::Eigen,
            ),
        ];
        for (h, kind) in &cases {
            let mut p = Propagator::new(h).unwrap();
            assert_eq!(p.kind(), *kind);
            assert_eq!(p.n_qubits(), n);
            for &t in &[0.37, -2.9, 5.0] {
                let psi0 = StateVector::haar_random(n, &mut rng).unwrap();
                let want = taylor_expm_apply(&h.to_dense().unwrap(), t, psi0.amplitudes());
                let mut psi = psi0.clone();
                p.apply(t, &mut psi).unwrap();
                assert!(max_diff(psi.amplitudes(), &want) < 1e-11, "{kind:?} t={t}");
            }
        }
    }

    #[test]
    fn qaoa6_perturbed_eigen_matches_taylor_and_preserves_norm() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let w = models::random_weights(6, &mut rng);
        let h0 = models::weighted_zz(6, &w)
            .unwrap()
            .with_random_perturbation(0.01, &mut rng)
            .unwrap();
        let mut p = Propagator::new(&h0).unwrap();
        assert_eq!(p.kind(), PropagatorKind::Eigen);
        let psi0 = StateVector::plus(6).unwrap();
        let want = taylor_expm_apply(&h0.to_dense().unwrap(), -3.3, psi0.amplitudes());
        let mut psi = psi0.clone();
        p.apply(-3.3, &mut psi).unwrap();
        assert!(max_diff(psi.amplitudes(), &want) < 1e-10);
        for k in 0..200 {
            p.apply(4.9 * ((k as f64) * 0.77).sin(), &mut psi).unwrap();
            assert!((psi.norm() - 1.0).abs() < 1e-12 * (k as f64 + 2.0));
        }
    }

    #[test]
    fn forward_then_backward_is_identity() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let h = models::ising_chain(4, 0.7)
            .unwrap()
            .with_random_perturbation(0.2, &mut rng)
            .unwrap();
        let mut p = Propagator::new(&h).unwrap();
        let psi0 = StateVector::haar_random(4, &mut rng).unwrap();
        let mut psi = psi0.clone();
        p.apply(2.5, &mut psi).unwrap();
        p.apply(-2.5, &mut psi).unwrap();
        assert!(max_diff(psi.amplitudes(), psi0.amplitudes()) < 1e-12);
    }

    #[test]
    fn fast_paths_at_14_qubits() {
        // -sum X_j on |+>^N: |+> is an X eigenstate (eigenvalue -1 each), so the state only
        // picks up the phase exp(i t N).
        let n = 14;
        let h = models::transverse_field(n).unwrap();
        let mut p = Propagator::new(&h).unwrap();
        let mut psi = StateVector::plus(n).unwrap();
        p.apply(0.3, &mut psi).unwrap();
        let ph = C64::new(0.0, 0.3 * n as f64).exp() / (f64::powi(2.0, n as i32)).sqrt();
        assert!(psi.amplitudes().iter().all(|a| (a - ph).norm() < 1e-12));
        let hz = models::ising_chain(n, 1.0).unwrap();
        let mut pz = Propagator::new(&hz).unwrap();
        pz.apply(-0.8, &mut psi).unwrap();
        assert!((psi.norm() - 1.0).abs() < 1e-12);
        // <Z1 Z2> after exp(-i t H1) on |0...0>: each qubit rotates independently,
        // <Z_j> = cos 2t, so <Z1 Z2> = cos^2 2t.
        let mut psi = StateVector::zero(n).unwrap();
        p.apply(0.2, &mut psi).unwrap();
        let zz = PauliString::zz(n, 0, 1).unwrap().expectation(&psi).unwrap();
        assert!((zz - (0.4f64).cos().powi(2)).abs() < 1e-12);
    }

    #[test]
    fn apply_errors() {
        let mut p = Propagator::new(&models::transverse_field(2).unwrap()).unwrap();
        let mut psi = StateVector::zero(2).unwrap();
        assert_eq!(
            p.apply(f64::NAN, &mut psi),
            Err(QsimError::NonFinite { what: "duration t" })
        );
        assert!(p.apply(f64::INFINITY, &mut psi).is_err());
        let mut wrong = StateVector::zero(3).unwrap();
        assert_eq!(
            p.apply(1.0, &mut wrong),
            Err(QsimError::DimensionMismatch {
                expected: 4,
                found: 8
            })
        );
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn norm_is_preserved(seed in any::<u64>(), t in -5.0f64..5.0, which in 0usize..3) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let n = 4;
            let h = match which {
                0 => models::transverse_field(n).unwrap(),
                1 => models::weighted_zz(n, &models::random_weights(n, &mut rng)).unwrap(),
                _ => models::transverse_field(n).unwrap().with_random_perturbation(0.5, &mut rng).unwrap(),
            };
            let mut p = Propagator::new(&h).unwrap();
            let mut psi = StateVector::haar_random(n, &mut rng).unwrap();
            p.apply(t, &mut psi).unwrap();
            prop_assert!((psi.norm() - 1.0).abs() < 1e-12);
        }
    }
}
