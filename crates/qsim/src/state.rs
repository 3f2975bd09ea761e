//! Pure states of `N` qubits.

use crate::{C64, MAX_QUBITS, QsimError, Result};
use rand_distr::{Distribution, StandardNormal};

/// Tolerance on `| ||psi|| - 1 |` accepted by [`StateVector::from_amplitudes`].
pub const NORM_TOLERANCE: f64 = 1e-10;

/// Checks `1 <= n_qubits <= MAX_QUBITS` and returns `2^N`.
pub(crate) fn checked_dim(n_qubits: usize) -> Result<usize> {
    if n_qubits == 0 || n_qubits > MAX_QUBITS {
        return Err(QsimError::TooManyQubits {
            requested: n_qubits,
            max: MAX_QUBITS,
        });
    }
    Ok(1usize << n_qubits)
}

/// Returns `N` for a length `2^N` (N >= 1, N <= MAX_QUBITS).
pub(crate) fn qubits_for_len(len: usize) -> Result<usize> {
    if len < 2 || !len.is_power_of_two() {
        return Err(QsimError::NotPowerOfTwo { len });
    }
    let n = len.trailing_zeros() as usize;
    checked_dim(n)?;
    Ok(n)
}

/// A normalised pure state `|psi> = sum_b psi_b |b>` of `N` qubits (`2^N` amplitudes).
///
/// **Ordering convention** (the paper's tensor products): qubit 1 of the paper, which is
/// qubit `0` in this crate's 0-based APIs, is the *leftmost* tensor factor, i.e. the most
/// significant bit of the basis index `b`. Qubit `q` (0-based) is bit `N - 1 - q` of `b`,
/// so `|q_1 q_2 ... q_N>` has index `b = sum_q q_{q+1} 2^(N-1-q)` and `|01>` of two
/// qubits is amplitude index 1.
///
/// The norm is checked when the state is built; operations of this crate (unitary
/// propagators) keep it.
#[derive(Clone, Debug, PartialEq)]
pub struct StateVector {
    n_qubits: usize,
    amps: Vec<C64>,
}

impl StateVector {
    /// The computational basis state `|index>` (index in the ordering documented on the type).
    pub fn basis(n_qubits: usize, index: usize) -> Result<Self> {
        let dim = checked_dim(n_qubits)?;
        if index >= dim {
            return Err(QsimError::IndexOutOfRange { index, dim });
        }
        let mut amps = vec![C64::new(0.0, 0.0); dim];
        amps[index] = C64::new(1.0, 0.0);
        Ok(Self { n_qubits, amps })
    }

    /// `|0...0>`.
    pub fn zero(n_qubits: usize) -> Result<Self> {
        Self::basis(n_qubits, 0)
    }

    /// `|+>^N = 2^(-N/2) (|0> + |1>)^(x N)`, the paper's initial state (eq. 14).
    pub fn plus(n_qubits: usize) -> Result<Self> {
        let dim = checked_dim(n_qubits)?;
        let a = 1.0 / (dim as f64).sqrt();
        Ok(Self {
            n_qubits,
            amps: vec![C64::new(a, 0.0); dim],
        })
    }

    /// A state from its `2^N` amplitudes, which must be finite with norm 1 within
    /// [`NORM_TOLERANCE`].
    pub fn from_amplitudes(amps: Vec<C64>) -> Result<Self> {
        let n_qubits = qubits_for_len(amps.len())?;
        let norm = finite_norm(&amps)?;
        if (norm - 1.0).abs() > NORM_TOLERANCE {
            return Err(QsimError::NotNormalized { norm });
        }
        Ok(Self { n_qubits, amps })
    }

    /// A state from `2^N` finite amplitudes, divided by their norm.
    ///
    /// Amplitudes near the ends of the f64 range (`1e200`, `1e-200`), whose sum of squares
    /// overflows or underflows, are first scaled by their largest component, so they
    /// normalise too (ordinary input takes the direct path, bit for bit as before).
    pub fn from_amplitudes_normalized(mut amps: Vec<C64>) -> Result<Self> {
        let n_qubits = qubits_for_len(amps.len())?;
        let mut norm = finite_norm(&amps)?;
        if !(norm.is_finite() && norm > 1e-150) {
            let largest = amps
                .iter()
                .map(|a| a.re.abs().max(a.im.abs()))
                .fold(0.0, f64::max);
            if largest == 0.0 {
                return Err(QsimError::ZeroNorm);
            }
            amps.iter_mut().for_each(|a| *a /= largest);
            norm = finite_norm(&amps)?;
        }
        let inv = 1.0 / norm;
        amps.iter_mut().for_each(|a| *a *= inv);
        Ok(Self { n_qubits, amps })
    }

    /// A product state from a label of one character per qubit, qubit 1 first: `0`, `1`
    /// (the Z basis, `|0>` the +1 eigenstate), `+`, `-` (the X eigenstates) and `r`, `l`
    /// (the Y eigenstates `(|0> + i|1>)/sqrt2`, `(|0> - i|1>)/sqrt2`). `"010"` is the
    /// basis state `|2>`; `"+-0"` is `|+>|->|0>`.
    ///
    /// # Errors
    /// [`QsimError::InvalidStateLabel`] for an empty label or another character;
    /// [`QsimError::TooManyQubits`] beyond [`crate::MAX_QUBITS`].
    pub fn from_label(label: &str) -> Result<Self> {
        let bad = |reason: String| QsimError::InvalidStateLabel {
            label: label.to_owned(),
            reason,
        };
        let chars: Vec<char> = label.trim().chars().collect();
        if chars.is_empty() {
            return Err(bad("empty".to_owned()));
        }
        if chars.len() > crate::MAX_QUBITS {
            return Err(QsimError::TooManyQubits {
                requested: chars.len(),
                max: crate::MAX_QUBITS,
            });
        }
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let mut amps = vec![C64::new(1.0, 0.0)];
        for (q, c) in chars.iter().enumerate() {
            let (a, b) = match c {
                '0' => (C64::new(1.0, 0.0), C64::new(0.0, 0.0)),
                '1' => (C64::new(0.0, 0.0), C64::new(1.0, 0.0)),
                '+' => (C64::new(h, 0.0), C64::new(h, 0.0)),
                '-' => (C64::new(h, 0.0), C64::new(-h, 0.0)),
                'r' => (C64::new(h, 0.0), C64::new(0.0, h)),
                'l' => (C64::new(h, 0.0), C64::new(0.0, -h)),
                other => {
                    return Err(bad(format!(
                        "qubit {} is {other:?}; expected one of 0 1 + - r l",
                        q + 1
                    )));
                }
            };
            // Qubit 1 is the most significant bit: each new qubit is the rightmost factor.
            amps = amps.iter().flat_map(|x| [x * a, x * b]).collect();
        }
        Self::from_amplitudes_normalized(amps)
    }

    /// The paper's random single-qubit state `a|0> + sqrt(1 - a^2)|1>`, `a ~ U(0,1)`
    /// (eq. 10-11).
    pub fn random_real_qubit<R: rand::Rng + ?Sized>(rng: &mut R) -> Self {
        let a: f64 = rng.random::<f64>();
        let b = (1.0 - a * a).max(0.0).sqrt();
        Self {
            n_qubits: 1,
            amps: vec![C64::new(a, 0.0), C64::new(b, 0.0)],
        }
    }

    /// A Haar-random state: i.i.d. complex Gaussian amplitudes, normalised (the Gaussian
    /// measure is unitarily invariant, so the normalised vector is Haar distributed).
    pub fn haar_random<R: rand::Rng + ?Sized>(n_qubits: usize, rng: &mut R) -> Result<Self> {
        let dim = checked_dim(n_qubits)?;
        loop {
            let amps: Vec<C64> = (0..dim)
                .map(|_| {
                    let re: f64 = StandardNormal.sample(rng);
                    let im: f64 = StandardNormal.sample(rng);
                    C64::new(re, im)
                })
                .collect();
            // A zero vector has probability 0; retry rather than fail.
            if let Ok(s) = Self::from_amplitudes_normalized(amps) {
                return Ok(s);
            }
        }
    }

    /// Number of qubits `N`.
    pub fn n_qubits(&self) -> usize {
        self.n_qubits
    }

    /// Hilbert-space dimension `2^N`.
    pub fn dim(&self) -> usize {
        self.amps.len()
    }

    /// The amplitudes `psi_b`, in the ordering documented on the type.
    pub fn amplitudes(&self) -> &[C64] {
        &self.amps
    }

    /// The amplitudes, giving up the state: a caller that propagates unnormalised vectors
    /// (a co-state) through [`crate::Propagator::apply`] reuses the buffer this way.
    pub fn into_amplitudes(self) -> Vec<C64> {
        self.amps
    }

    /// Mutable amplitudes for crate-internal unitary updates (keeps the norm invariant).
    pub(crate) fn amplitudes_mut(&mut self) -> &mut [C64] {
        &mut self.amps
    }

    /// Measurement probabilities `|psi_b|^2`.
    pub fn probabilities(&self) -> Vec<f64> {
        self.amps.iter().map(|a| a.norm_sqr()).collect()
    }

    /// Euclidean norm `||psi||` (1 up to rounding).
    pub fn norm(&self) -> f64 {
        self.amps.iter().map(|a| a.norm_sqr()).sum::<f64>().sqrt()
    }

    /// `<self|other> = sum_b conj(self_b) other_b`.
    pub fn inner(&self, other: &StateVector) -> Result<C64> {
        self.check_same(other)?;
        Ok(self
            .amps
            .iter()
            .zip(&other.amps)
            .map(|(a, b)| a.conj() * b)
            .sum())
    }

    /// Fidelity `|<self|other>|^2`.
    pub fn fidelity(&self, other: &StateVector) -> Result<f64> {
        Ok(self.inner(other)?.norm_sqr())
    }

    /// Overwrites `self` with `other` without allocating.
    pub fn copy_from(&mut self, other: &StateVector) -> Result<()> {
        self.check_same(other)?;
        self.amps.copy_from_slice(&other.amps);
        Ok(())
    }

    /// Renormalises in place (guards against drift after very many steps).
    pub fn renormalize(&mut self) -> Result<()> {
        let norm = self.norm();
        if norm == 0.0 || !norm.is_finite() {
            return Err(QsimError::ZeroNorm);
        }
        let inv = 1.0 / norm;
        self.amps.iter_mut().for_each(|a| *a *= inv);
        Ok(())
    }

    pub(crate) fn check_same(&self, other: &StateVector) -> Result<()> {
        if self.n_qubits != other.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: self.dim(),
                found: other.dim(),
            });
        }
        Ok(())
    }
}

fn finite_norm(amps: &[C64]) -> Result<f64> {
    if amps.iter().any(|a| !a.re.is_finite() || !a.im.is_finite()) {
        return Err(QsimError::NonFinite { what: "amplitudes" });
    }
    Ok(amps.iter().map(|a| a.norm_sqr()).sum::<f64>().sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn into_amplitudes_gives_back_the_normalised_buffer() {
        let amps = vec![C64::new(3.0, 0.0), C64::new(0.0, 4.0)];
        let state = StateVector::from_amplitudes_normalized(amps).unwrap();
        let seen = state.amplitudes().to_vec();
        let back = state.into_amplitudes();
        assert_eq!(back, seen);
        assert!((back[0] - C64::new(0.6, 0.0)).norm() < 1e-15);
        assert!((back[1] - C64::new(0.0, 0.8)).norm() < 1e-15);
    }

    #[test]
    fn product_labels() {
        let s = StateVector::from_label("010").unwrap();
        assert_eq!(s.n_qubits(), 3);
        assert!((s.amplitudes()[2].re - 1.0).abs() < 1e-15);
        let s = StateVector::from_label("+-").unwrap();
        let h = 0.5;
        let expected = [h, -h, h, -h];
        for (a, e) in s.amplitudes().iter().zip(expected) {
            assert!((a.re - e).abs() < 1e-15 && a.im == 0.0);
        }
        let r = StateVector::from_label("r").unwrap();
        assert!((r.amplitudes()[1].im - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-15);
        // <Y> = +1 on r, -1 on l (checked through the Pauli expectation).
        let y = crate::PauliString::parse_dense("Y").unwrap();
        assert!((y.expectation(&r).unwrap() - 1.0).abs() < 1e-15);
        let l = StateVector::from_label("l").unwrap();
        assert!((y.expectation(&l).unwrap() + 1.0).abs() < 1e-15);
        for bad in ["", "01x", "0 1"] {
            assert!(matches!(
                StateVector::from_label(bad),
                Err(QsimError::InvalidStateLabel { .. })
            ));
        }
        assert!(StateVector::from_label(&"0".repeat(40)).is_err());
    }

    #[test]
    fn basis_and_ordering() {
        // |01> of two qubits: qubit 1 (leftmost) = 0, qubit 2 = 1 -> index 1.
        let s = StateVector::basis(2, 1).unwrap();
        assert_eq!(s.amplitudes()[1], C64::new(1.0, 0.0));
        assert_eq!(s.dim(), 4);
        assert_eq!(s.n_qubits(), 2);
        assert_eq!(
            StateVector::basis(2, 4),
            Err(QsimError::IndexOutOfRange { index: 4, dim: 4 })
        );
        assert_eq!(StateVector::zero(3).unwrap().amplitudes()[0].re, 1.0);
    }

    #[test]
    fn plus_state_is_uniform_up_to_14_qubits() {
        for n in [1, 2, 6, 14] {
            let s = StateVector::plus(n).unwrap();
            assert_eq!(s.dim(), 1 << n);
            assert!((s.norm() - 1.0).abs() < 1e-12);
            let p = s.probabilities();
            assert!(p.iter().all(|&x| (x - 1.0 / (1 << n) as f64).abs() < 1e-15));
        }
    }

    #[test]
    fn qubit_count_limits() {
        assert!(matches!(
            StateVector::zero(0),
            Err(QsimError::TooManyQubits { requested: 0, .. })
        ));
        assert!(matches!(
            StateVector::plus(MAX_QUBITS + 1),
            Err(QsimError::TooManyQubits { .. })
        ));
    }

    #[test]
    fn from_amplitudes_checks() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!(StateVector::from_amplitudes(vec![C64::new(h, 0.0), C64::new(0.0, h)]).is_ok());
        assert_eq!(
            StateVector::from_amplitudes(vec![C64::new(1.0, 0.0); 3]),
            Err(QsimError::NotPowerOfTwo { len: 3 })
        );
        assert_eq!(
            StateVector::from_amplitudes(vec![C64::new(1.0, 0.0)]),
            Err(QsimError::NotPowerOfTwo { len: 1 })
        );
        assert!(matches!(
            StateVector::from_amplitudes(vec![C64::new(1.0, 0.0); 2]),
            Err(QsimError::NotNormalized { .. })
        ));
        assert_eq!(
            StateVector::from_amplitudes(vec![C64::new(f64::NAN, 0.0), C64::new(0.0, 0.0)]),
            Err(QsimError::NonFinite { what: "amplitudes" })
        );
        assert_eq!(
            StateVector::from_amplitudes_normalized(vec![C64::new(0.0, 0.0); 2]),
            Err(QsimError::ZeroNorm)
        );
        let s =
            StateVector::from_amplitudes_normalized(vec![C64::new(3.0, 0.0), C64::new(0.0, 4.0)])
                .unwrap();
        assert!((s.amplitudes()[0].re - 0.6).abs() < 1e-15);
        assert!((s.amplitudes()[1].im - 0.8).abs() < 1e-15);
        // Sums of squares that overflow (1e400) or underflow (1e-400) still normalise to
        // (0.6, 0.8 i).
        for scale in [1e200, 1e-200, 1e-310] {
            let s = StateVector::from_amplitudes_normalized(vec![
                C64::new(3.0 * scale, 0.0),
                C64::new(0.0, 4.0 * scale),
            ])
            .unwrap();
            assert!((s.amplitudes()[0].re - 0.6).abs() < 1e-12, "{scale}");
            assert!((s.amplitudes()[1].im - 0.8).abs() < 1e-12, "{scale}");
        }
    }

    #[test]
    fn inner_fidelity_copy() {
        let a = StateVector::zero(1).unwrap();
        let b = StateVector::plus(1).unwrap();
        // |<0|+>|^2 = 1/2 analytically.
        assert!((a.fidelity(&b).unwrap() - 0.5).abs() < 1e-15);
        let c = StateVector::zero(2).unwrap();
        assert!(matches!(
            a.inner(&c),
            Err(QsimError::DimensionMismatch { .. })
        ));
        let mut d = a.clone();
        d.copy_from(&b).unwrap();
        assert_eq!(d, b);
        assert!(d.copy_from(&c).is_err());
    }

    #[test]
    fn random_constructors() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut mean_a = 0.0;
        for _ in 0..2000 {
            let s = StateVector::random_real_qubit(&mut rng);
            let a = s.amplitudes();
            assert!(a[0].re >= 0.0 && a[0].re < 1.0 && a[1].re >= 0.0);
            assert!((s.norm() - 1.0).abs() < 1e-14);
            mean_a += a[0].re / 2000.0;
        }
        // E[a] = 1/2 for a ~ U(0,1); 2000 samples: sd 0.0065.
        assert!((mean_a - 0.5).abs() < 0.03);
        let h = StateVector::haar_random(5, &mut rng).unwrap();
        assert!((h.norm() - 1.0).abs() < 1e-13);
        // Haar: E|<0|psi>|^2 = 1/d; average over states.
        let mut m = 0.0;
        for _ in 0..400 {
            m += StateVector::haar_random(3, &mut rng)
                .unwrap()
                .probabilities()[0]
                / 400.0;
        }
        assert!((m - 0.125).abs() < 0.03, "{m}");
        let mut r1 = ChaCha8Rng::seed_from_u64(1);
        let mut r2 = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(
            StateVector::haar_random(4, &mut r1).unwrap(),
            StateVector::haar_random(4, &mut r2).unwrap()
        );
    }
}
