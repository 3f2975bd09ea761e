//! Exact open-system propagation over one piecewise-constant step: the exponential of the
//! Lindblad generator, diagonalised once per Hamiltonian and sign.

use crate::decoherence::{Decoherence, QubitRates};
use crate::density::DensityMatrix;
use crate::eigen::ApplyScratch;
use crate::hamiltonian::Hamiltonian;
use crate::liouvillian::*;
use crate::{C64, QsimError, Result};

/// The largest qubit count of [`LindbladPropagator`]: its generator is a `4^N x 4^N` real
/// matrix, so `N = 6` keeps two such matrices (128 MiB each) per sign and diagonalises a
/// `4096 x 4096` matrix per Hamiltonian and sign (about 77 s each on a shared 2-core AMD
/// EPYC, 1.6 GiB peak; then 23 ms per step; crate README). Larger `N` fails with
/// [`QsimError::TooManyQubits`].
pub const MAX_LINDBLAD_QUBITS: usize = 6;

/// Eigenvector matrices with `kappa_1(V) = ||V||_1 ||V^-1||_1` above this are rejected
/// (the eigen method's rounding error grows like `kappa * 1e-16`, so this keeps it below
/// about `1e-10`).
pub const MAX_EIGEN_CONDITION: f64 = 1e6;

/// The largest `|a| ||M||_1` (duration times the generator's 1-norm) the Taylor method
/// accepts: it needs `18 |a| ||M||_1` matrix-vector products, so beyond this a duration
/// is an input error, not a computation.
pub const MAX_TAYLOR_NORM: f64 = 1e6;

/// Taylor terms per substep of the fallback method, for substeps with `||h M||_1 <= 1`:
/// the truncation error is below `sum_{k > 18} 1/k! < 1e-17` per substep.
pub(crate) const TAYLOR_TERMS: usize = 18;

/// Relative accuracy the two probes of a decomposition must meet.
pub(crate) const PROBE_TOLERANCE: f64 = 1e-10;

/// How a [`LindbladPropagator`] computes `exp(t M)` for one sign of the Hamiltonian.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LindbladKind {
    /// `M = V Lambda V^-1`: `O(16^N)` per step (two `4^N x 4^N` real matrix-vector
    /// products' worth, one `exp` per eigenvalue or conjugate pair).
    Eigen {
        /// `kappa_1(V) = ||V||_1 ||V^-1||_1`, columns of `V` normalised.
        condition: f64,
    },
    /// No decoherence and no well-conditioned eigenvectors of `M` (its eigenvalues
    /// `-i (E_a - E_b)` are highly degenerate): `rho <- U rho U^dagger` with
    /// `U = exp(-i a H)` from the Hermitian eigendecomposition of `H`, `O(8^N)` per step.
    Unitary,
    /// Decoherence with eigenvectors too ill-conditioned to use (near an exceptional
    /// point, where `M` is nearly defective): the Taylor series of `exp(h M)` on
    /// `s = ceil(|a| ||M||_1)` substeps `h = |a| / s`, 18 terms each (truncation error
    /// `< 1e-17` per substep), `O(18 |a| ||M||_1 16^N)` per step.
    Taylor,
}

/// `rho <- exp(|a| L_{sign(a) H}) rho` for the Lindblad generator of one Hamiltonian with
/// T1/T2 decoherence, exact for each piecewise-constant step.
///
/// # The model
/// `d rho/dt = -i [s H, rho] + sum_L (L rho L^+ - {L^+ L, rho} / 2)` with, per qubit `j`,
/// amplitude damping `L = sqrt(1/T1_j) |0><1|_j` and pure dephasing
/// `L = sqrt(gamma_phi_j / 2) Z_j`, `gamma_phi_j = 1/T2_j - 1/(2 T1_j)` ([`Decoherence`]).
/// A duration `a` evolves under `s H` with `s = sign(a)` for the time `|a|`: the sign
/// flips the control, decoherence acts for `|a|`, and `a = 0` is the identity.
///
/// # The method
/// `rho` is Hermitian, so its `D = 4^N` real coordinates `x` (`rho_ii`, `Re rho_ij` and
/// `Im rho_ji` for `i < j`) determine it, and the generator is a real `D x D` matrix `M`
/// with `dx/dt = M x`. [`new`](Self::new) builds `M` (`O(8^N)` nonzeros from the dense
/// `H` and the local jump operators) and diagonalises it once, `M = V Lambda V^-1`, so a
/// step is `x <- V exp(|a| Lambda) V^-1 x`: `O(D^2)` multiply-adds and one `exp` (and
/// `sin_cos`) per real eigenvalue or conjugate pair, with no allocation. Real
/// eigenvalues and conjugate pairs are kept in real arithmetic where the real
/// eigensolver succeeds, so a step costs about two real `D x D` matrix-vector products.
/// The negative sign's generator is prepared on its first use (or by
/// [`prepare_negative`](Self::prepare_negative)); when `H` is real it needs none:
/// `exp(t M_-) = C exp(t M_+) C` with `C` the complex conjugation of `rho`.
///
/// **Accuracy guard.** A decomposition is accepted only if
/// `kappa_1(V) <= MAX_EIGEN_CONDITION` ([`MAX_EIGEN_CONDITION`]) and a pseudo-random probe
/// `p` reproduces `V V^-1 p = p` and `V Lambda V^-1 p = M p` to `1e-10` relative. The real
/// eigensolver is tried first, then the complex one; if both fail, a closed system
/// switches to [`LindbladKind::Unitary`] and an open one to [`LindbladKind::Taylor`]
/// (see [`kind`](Self::kind)).
///
/// # Cost
/// Memory: `2 D^2` f64 per prepared sign (`V`, `V^-1`; up to `4 D^2` when the complex
/// solver was needed), preparation a dense nonsymmetric eigendecomposition of `M`,
/// `O(D^3) = O(64^N)`, and a step `O(D^2)`. Measured on a shared 2-core AMD EPYC (crate
/// README), per decomposition and per step: `N = 1`: ~8 us, 0.1 us; `N = 2`: 30-85 us,
/// 0.5 us; `N = 4` (`D = 256`): ~40 ms, 43 us; `N = 5` (`D = 1024`): ~1.4 s, 1 ms;
/// `N = 6` (`D = 4096`): ~77 s, 23 ms, 1.6 GiB peak. Larger `N` is refused
/// ([`MAX_LINDBLAD_QUBITS`]).
///
/// ```
/// use qsim::{CoherenceTimes, Decoherence, DensityMatrix, Hamiltonian, LindbladPropagator,
///            StateVector};
///
/// # fn main() -> qsim::Result<()> {
/// // T1 decay of |1> with H = 0: P1(t) = exp(-t / T1).
/// let h = Hamiltonian::diagonal(1, vec![0.0, 0.0])?;
/// let dec = Decoherence::uniform(1, CoherenceTimes::new(20.0, 10.0))?;
/// let mut prop = LindbladPropagator::new(&h, &dec)?;
/// let mut rho = DensityMatrix::from_pure(&StateVector::basis(1, 1)?)?;
/// prop.apply(3.0, &mut rho)?;
/// let p1 = rho.probabilities()[1];
/// assert!((p1 - (-3.0f64 / 20.0).exp()).abs() < 1e-13);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug)]
pub struct LindbladPropagator {
    n_qubits: usize,
    /// Dense `H`, row-major, kept to build the negative sign's generator lazily.
    h: Vec<C64>,
    rates: Vec<QubitRates>,
    closed: bool,
    /// True if every entry of `H` is real: then the negative sign reuses the positive one.
    real_h: bool,
    plus: Generator,
    minus: Option<Generator>,
    work: Work,
}

impl LindbladPropagator {
    /// Builds and diagonalises the generator of `+H` with `decoherence` (which must have
    /// as many qubits as `h`); see the type's documentation for the method and its cost.
    pub fn new(h: &Hamiltonian, decoherence: &Decoherence) -> Result<Self> {
        let n_qubits = h.n_qubits();
        if n_qubits > MAX_LINDBLAD_QUBITS {
            return Err(QsimError::TooManyQubits {
                requested: n_qubits,
                max: MAX_LINDBLAD_QUBITS,
            });
        }
        if decoherence.n_qubits() != n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: n_qubits,
                found: decoherence.n_qubits(),
            });
        }
        let dense = h.to_dense()?;
        let h_row = dense.as_matrix().to_row_major();
        let real_h = h_row.iter().all(|z| z.im == 0.0);
        let rates = decoherence.all_rates().to_vec();
        let closed = decoherence.is_closed();
        let plus = Generator::prepare(n_qubits, &h_row, 1.0, &rates, closed)?;
        let d = 1usize << n_qubits;
        let sdim = d * d;
        let work = Work {
            x: vec![0.0; sdim],
            yr: vec![0.0; sdim],
            yc_re: vec![0.0; sdim],
            yc_im: vec![0.0; sdim],
            acc: vec![0.0; sdim],
            term: vec![0.0; sdim],
            a: vec![C64::new(0.0, 0.0); sdim],
            b: vec![C64::new(0.0, 0.0); sdim],
            col: vec![C64::new(0.0, 0.0); d],
            eig: Some(ApplyScratch::new(d)),
        };
        Ok(Self {
            n_qubits,
            h: h_row,
            rates,
            closed,
            real_h,
            plus,
            minus: None,
            work,
        })
    }

    /// Number of qubits `N`.
    pub fn n_qubits(&self) -> usize {
        self.n_qubits
    }

    /// The method used for positive durations.
    pub fn kind(&self) -> LindbladKind {
        self.plus.kind()
    }

    /// The method used for negative durations: the positive one when `H` is real (the
    /// conjugation identity) or the method is [`LindbladKind::Unitary`] (which handles
    /// both signs), `None` while not yet prepared otherwise.
    pub fn negative_kind(&self) -> Option<LindbladKind> {
        if self.shares_sign() {
            Some(self.plus.kind())
        } else {
            self.minus.as_ref().map(Generator::kind)
        }
    }

    /// Prepares the generator of `-H` now (otherwise the first negative duration does,
    /// with the same cost as [`new`](Self::new)); a no-op when `H` is real, when the
    /// method is [`LindbladKind::Unitary`], or when it is prepared already.
    pub fn prepare_negative(&mut self) -> Result<()> {
        if !self.shares_sign() && self.minus.is_none() {
            self.minus = Some(Generator::prepare(
                self.n_qubits,
                &self.h,
                -1.0,
                &self.rates,
                self.closed,
            )?);
        }
        Ok(())
    }

    fn shares_sign(&self) -> bool {
        self.real_h || matches!(self.plus, Generator::Unitary(_))
    }

    /// `rho <- exp(|a| L_{sign(a) H}) rho` for any finite `a` (`a = 0` leaves `rho` as
    /// it is). No allocation, except that the first negative `a` prepares `-H`'s
    /// generator when `H` is complex ([`prepare_negative`](Self::prepare_negative)).
    ///
    /// Fails with [`QsimError::NonFinite`] for a NaN or infinite `a`, with
    /// [`QsimError::DimensionMismatch`] for a state on another qubit count, and, on the
    /// Taylor method only, with [`QsimError::InvalidParameter`] if
    /// `|a| ||M||_1 > MAX_TAYLOR_NORM` ([`MAX_TAYLOR_NORM`]).
    pub fn apply(&mut self, a: f64, rho: &mut DensityMatrix) -> Result<()> {
        self.check(a, rho.n_qubits(), rho.dim())?;
        self.step(a, rho.entries_mut(), false)
    }

    /// The Heisenberg picture of [`apply`](Self::apply): `op <- Phi_a^dagger(op)` for a
    /// Hermitian operator `op` (row-major `2^N x 2^N`, e.g. an observable or a fidelity
    /// projector `|psi><psi|`), so that `Tr(op' rho) = Tr(op Phi_a(rho))` for every
    /// `rho`, where `Phi_a` is the step of duration `a`. This is the backward pass of
    /// gradients through a sequence of steps: with `rho_k = Phi_{a_k}(rho_{k-1})` and
    /// `F = Tr(O rho_T)`, `dF/da_k = Tr(O_k D_k)` where `O_k` is `O` pulled back
    /// through steps `T, ..., k+1` and `D_k` is [`derivative`](Self::derivative) at
    /// `rho_k`. Same cost and errors as `apply`, plus [`QsimError::NotHermitian`] if
    /// `op` is not Hermitian within
    /// [`HERMITIAN_TOLERANCE`](crate::HERMITIAN_TOLERANCE) (relative); the result is
    /// exactly Hermitian.
    pub fn apply_adjoint(&mut self, a: f64, op: &mut [C64]) -> Result<()> {
        let d = 1usize << self.n_qubits;
        if op.len() != d * d {
            return Err(QsimError::DimensionMismatch {
                expected: d * d,
                found: op.len(),
            });
        }
        if op.iter().any(|z| !(z.re.is_finite() && z.im.is_finite())) {
            return Err(QsimError::NonFinite { what: "operator" });
        }
        let (mut dev, mut max) = (0.0f64, 0.0f64);
        for i in 0..d {
            for j in 0..=i {
                dev = dev.max((op[i * d + j] - op[j * d + i].conj()).norm());
                max = max.max(op[i * d + j].norm());
            }
        }
        if dev > crate::HERMITIAN_TOLERANCE * max.max(1.0) {
            return Err(QsimError::NotHermitian { max_deviation: dev });
        }
        self.check(a, self.n_qubits, d)?;
        self.step(a, op, true)
    }

    /// `out = d rho(a) / da` at the end of a step: for `rho = Phi_a(rho_0)`,
    /// `d Phi_a(rho_0)/da = sign(a) L_{sign(a) H}(rho) = -i [H, rho] + sign(a) D(rho)`
    /// (`D` the dissipator; the Hamiltonian part does not depend on the sign). At `a = 0`
    /// the step has a kink: `+0.0` gives the right derivative, `-0.0` the left one.
    /// `out` is row-major `2^N x 2^N`; `O(8^N)`, no allocation.
    pub fn derivative(&mut self, a: f64, rho: &DensityMatrix, out: &mut [C64]) -> Result<()> {
        let d = 1usize << self.n_qubits;
        self.check(a, rho.n_qubits(), rho.dim())?;
        if out.len() != d * d {
            return Err(QsimError::DimensionMismatch {
                expected: d * d,
                found: out.len(),
            });
        }
        let r = rho.entries();
        let x = &mut self.work.a;
        // X = H rho (row-major); rho H = X^dagger for Hermitian H and rho.
        for i in 0..d {
            let hrow = &self.h[i * d..(i + 1) * d];
            let xrow = &mut x[i * d..(i + 1) * d];
            xrow.fill(C64::new(0.0, 0.0));
            for (k, &hik) in hrow.iter().enumerate() {
                if hik != C64::new(0.0, 0.0) {
                    for (o, &rkj) in xrow.iter_mut().zip(&r[k * d..(k + 1) * d]) {
                        *o += hik * rkj;
                    }
                }
            }
        }
        let sign = a.signum();
        let bit = |q: usize| 1usize << (self.n_qubits - 1 - q);
        for p in 0..d {
            for q in 0..d {
                let comm = x[p * d + q] - x[q * d + p].conj();
                let mut v = C64::new(comm.im, -comm.re); // -i [H, rho]
                let mut diss = C64::new(0.0, 0.0);
                let mut decay = 0.0;
                for (j, rt) in self.rates.iter().enumerate() {
                    let b = bit(j);
                    let (bp, bq) = (p & b != 0, q & b != 0);
                    decay += 0.5 * rt.gamma_1 * (bp as u8 + bq as u8) as f64;
                    if bp != bq {
                        decay += rt.gamma_phi;
                    }
                    if !bp && !bq && rt.gamma_1 != 0.0 {
                        diss += r[(p | b) * d + (q | b)] * rt.gamma_1;
                    }
                }
                diss -= r[p * d + q] * decay;
                v += diss * sign;
                out[p * d + q] = v;
            }
        }
        Ok(())
    }

    fn check(&self, a: f64, n_qubits: usize, dim: usize) -> Result<()> {
        if !a.is_finite() {
            return Err(QsimError::NonFinite { what: "duration a" });
        }
        if n_qubits != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: 1 << self.n_qubits,
                found: dim,
            });
        }
        Ok(())
    }

    /// One step (or its adjoint) on a row-major Hermitian `d x d` buffer.
    fn step(&mut self, a: f64, buf: &mut [C64], adjoint: bool) -> Result<()> {
        if a == 0.0 {
            return Ok(());
        }
        if a < 0.0 {
            self.prepare_negative()?;
        }
        let t = a.abs();
        let shares = self.shares_sign();
        let g = match &self.minus {
            Some(m) if a < 0.0 && !shares => m,
            _ => &self.plus,
        };
        let conjugate = a < 0.0 && self.real_h;
        let d = 1usize << self.n_qubits;
        let w = &mut self.work;
        match g {
            Generator::Eigen(modes) => {
                to_coordinates(buf, d, conjugate, &mut w.x);
                if adjoint {
                    // Tr(O rho) = x_O^T G x_rho with G = 1 on diagonal coordinates and 2
                    // elsewhere, so the adjoint of E is G^-1 E^T G.
                    weigh(&mut w.x, d, 2.0);
                    modes.apply_transposed(t, w);
                    weigh(&mut w.x, d, 0.5);
                } else {
                    modes.apply(t, w);
                }
                from_coordinates(&w.x, d, conjugate, buf);
            }
            Generator::Taylor { m, norm1 } => {
                if t * norm1 > MAX_TAYLOR_NORM || (t * norm1).is_nan() {
                    return Err(QsimError::InvalidParameter {
                        name: "duration a",
                        value: a,
                        reason: "|a| ||M||_1 exceeds MAX_TAYLOR_NORM on the Taylor fallback",
                    });
                }
                to_coordinates(buf, d, conjugate, &mut w.x);
                if adjoint {
                    weigh(&mut w.x, d, 2.0);
                }
                taylor(m, *norm1, t, adjoint, &mut w.x, &mut w.acc, &mut w.term);
                if adjoint {
                    weigh(&mut w.x, d, 0.5);
                }
                from_coordinates(&w.x, d, conjugate, buf);
            }
            // exp(-i a H) covers both signs; its adjoint is exp(+i a H).
            Generator::Unitary(eig) => unitary_step(eig, if adjoint { -a } else { a }, d, buf, w),
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decoherence::CoherenceTimes;
    use crate::eigen::Eigen;
    use crate::matrix::HermitianMatrix;
    use crate::models;
    use crate::pauli::PauliString;
    use crate::propagator::Propagator;
    use crate::state::StateVector;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn pauli(l: &str) -> PauliString {
        PauliString::parse_dense(l).unwrap()
    }

    fn zero_h(n: usize) -> Hamiltonian {
        Hamiltonian::diagonal(n, vec![0.0; 1 << n]).unwrap()
    }

    fn max_entry_diff(a: &DensityMatrix, b: &DensityMatrix) -> f64 {
        a.entries()
            .iter()
            .zip(b.entries())
            .map(|(x, y)| (x - y).norm())
            .fold(0.0, f64::max)
    }

    #[test]
    fn coordinates_round_trip() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let psi = StateVector::haar_random(3, &mut rng).unwrap();
        let rho = DensityMatrix::from_pure(&psi).unwrap();
        for conj in [false, true] {
            let mut x = vec![0.0; 64];
            to_coordinates(rho.entries(), 8, conj, &mut x);
            let mut back = rho.clone();
            back.entries_mut().fill(C64::new(9.0, 9.0));
            from_coordinates(&x, 8, conj, back.entries_mut());
            // The conjugation is undone on the way back.
            assert_eq!(back, rho);
        }
        // With the conjugation, the coordinates are those of conj(rho).
        let conj_rho = DensityMatrix::from_pure(
            &StateVector::from_amplitudes(psi.amplitudes().iter().map(|z| z.conj()).collect())
                .unwrap(),
        )
        .unwrap();
        let (mut x1, mut x2) = (vec![0.0; 64], vec![0.0; 64]);
        to_coordinates(rho.entries(), 8, true, &mut x1);
        to_coordinates(conj_rho.entries(), 8, false, &mut x2);
        assert_eq!(x1, x2);
    }

    #[test]
    fn t1_decay_is_exponential() {
        // H = 0, |1><1|: P1(t) = exp(-t/T1) (amplitude damping alone; dephasing does not
        // touch populations). T2 varies to show populations ignore it.
        for (t1, t2) in [(20.0, 10.0), (20.0, 40.0), (3.0, 6.0)] {
            let dec = Decoherence::uniform(1, CoherenceTimes::new(t1, t2)).unwrap();
            let mut p = LindbladPropagator::new(&zero_h(1), &dec).unwrap();
            for &t in &[0.1, 1.0, 7.5, 40.0] {
                let mut rho = DensityMatrix::from_pure(&StateVector::basis(1, 1).unwrap()).unwrap();
                p.apply(t, &mut rho).unwrap();
                let want = (-t / t1).exp();
                assert!(
                    (rho.probabilities()[1] - want).abs() < 1e-13,
                    "{t1} {t2} {t}"
                );
                // <Z> = 1 - 2 P1; the negative sign is the same for H = 0.
                let mut rho2 =
                    DensityMatrix::from_pure(&StateVector::basis(1, 1).unwrap()).unwrap();
                p.apply(-t, &mut rho2).unwrap();
                assert!(
                    (rho2.expectation(&pauli("Z")).unwrap() - (1.0 - 2.0 * want)).abs() < 1e-13
                );
            }
        }
    }

    #[test]
    fn ramsey_decay_at_one_over_t2() {
        // |+> with H = 0: <X>(t) = exp(-t/T2) for every split of 1/T2 into damping and
        // dephasing, including T1 absent (pure dephasing) and T2 absent (T2 = 2 T1).
        let cases = [
            (CoherenceTimes::new(100.0, 50.0), 50.0),
            (CoherenceTimes::new(20.0, 10.0), 10.0),
            (CoherenceTimes::new(20.0, 3.0), 3.0),
            (
                CoherenceTimes {
                    t1: None,
                    t2: Some(7.0),
                },
                7.0,
            ),
            (
                CoherenceTimes {
                    t1: Some(5.0),
                    t2: None,
                },
                10.0,
            ),
        ];
        for (times, t2) in cases {
            let dec = Decoherence::uniform(1, times).unwrap();
            let mut p = LindbladPropagator::new(&zero_h(1), &dec).unwrap();
            for &t in &[0.5, 2.0, 9.0, 30.0] {
                let mut rho = DensityMatrix::from_pure(&StateVector::plus(1).unwrap()).unwrap();
                p.apply(t, &mut rho).unwrap();
                let x = rho.expectation(&pauli("X")).unwrap();
                assert!((x - (-t / t2).exp()).abs() < 1e-13, "{times:?} t={t}: {x}");
                assert!(rho.expectation(&pauli("Y")).unwrap().abs() < 1e-14);
            }
        }
    }

    #[test]
    fn two_qubit_local_rates_act_on_their_own_qubit() {
        // |+>|1> with H = 0: <X1>(t) = exp(-t/T2_1), <Z2>(t) = 1 - 2 exp(-t/T1_2),
        // <X1 Z2> factorises.
        let dec = Decoherence::per_qubit(
            2,
            &[
                CoherenceTimes {
                    t1: None,
                    t2: Some(4.0),
                },
                CoherenceTimes::new(6.0, 9.0),
            ],
        )
        .unwrap();
        let mut p = LindbladPropagator::new(&zero_h(2), &dec).unwrap();
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let psi = StateVector::from_amplitudes(vec![
            C64::new(0.0, 0.0),
            C64::new(h, 0.0),
            C64::new(0.0, 0.0),
            C64::new(h, 0.0),
        ])
        .unwrap();
        let mut rho = DensityMatrix::from_pure(&psi).unwrap();
        p.apply(2.5, &mut rho).unwrap();
        let x1 = (-2.5f64 / 4.0).exp();
        let z2 = 1.0 - 2.0 * (-2.5f64 / 6.0).exp();
        assert!((rho.expectation(&pauli("XI")).unwrap() - x1).abs() < 1e-13);
        assert!((rho.expectation(&pauli("IZ")).unwrap() - z2).abs() < 1e-13);
        assert!((rho.expectation(&pauli("XZ")).unwrap() - x1 * z2).abs() < 1e-13);
        // Qubit 2's coherence decays at 1/T2_2 = 1/9: prepare |0>|+>.
        let mut rho = DensityMatrix::from_pure(
            &StateVector::from_amplitudes(vec![
                C64::new(h, 0.0),
                C64::new(h, 0.0),
                C64::new(0.0, 0.0),
                C64::new(0.0, 0.0),
            ])
            .unwrap(),
        )
        .unwrap();
        p.apply(2.5, &mut rho).unwrap();
        assert!((rho.expectation(&pauli("IX")).unwrap() - (-2.5f64 / 9.0).exp()).abs() < 1e-13);
    }

    #[test]
    fn closed_limit_equals_unitary_propagation() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let ht = HermitianMatrix::random_perturbation(4, &mut rng).unwrap();
        let hams = [
            (1, models::single_qubit_h0()),
            (1, models::single_qubit_h1()),
            (2, models::ising_chain(2, 0.5).unwrap()),
            (2, models::transverse_field(2).unwrap()),
            (
                2,
                models::transverse_field(2)
                    .unwrap()
                    .perturbed(0.3, &ht)
                    .unwrap(),
            ),
            (
                3,
                models::transverse_field(3)
                    .unwrap()
                    .with_random_perturbation(0.2, &mut rng)
                    .unwrap(),
            ),
        ];
        let mut kinds = Vec::new();
        for (n, h) in &hams {
            let dec = Decoherence::closed(*n).unwrap();
            let mut lp = LindbladPropagator::new(h, &dec).unwrap();
            kinds.push(lp.kind());
            // The unitary fallback, forced, must agree too.
            let mut forced = lp.clone();
            let hm = h.to_dense().unwrap();
            forced.plus = Generator::Unitary(Box::new(Eigen::decompose(&hm).unwrap()));
            let mut up = Propagator::new(h).unwrap();
            let mut psi = StateVector::haar_random(*n, &mut rng).unwrap();
            let mut rho = DensityMatrix::from_pure(&psi).unwrap();
            let mut rho_u = rho.clone();
            for _ in 0..8 {
                let a = rng.random_range(-5.0..5.0);
                up.apply(a, &mut psi).unwrap();
                lp.apply(a, &mut rho).unwrap();
                forced.apply(a, &mut rho_u).unwrap();
                let want = DensityMatrix::from_pure(&psi).unwrap();
                let err = max_entry_diff(&rho, &want);
                assert!(err < 1e-12, "n={n} {:?} err={err:e}", lp.kind());
                let err = max_entry_diff(&rho_u, &want);
                assert!(err < 1e-12, "n={n} unitary err={err:e}");
            }
        }
        // The generic (non-degenerate) spectra go through the Liouvillian eigenmodes; the
        // degenerate -X1 - X2 through the unitary method.
        assert!(matches!(kinds[0], LindbladKind::Eigen { .. }), "{kinds:?}");
        assert!(matches!(kinds[2], LindbladKind::Eigen { .. }), "{kinds:?}");
        assert!(
            kinds.iter().all(|k| *k != LindbladKind::Taylor),
            "{kinds:?}"
        );
    }

    #[test]
    fn sign_convention_and_zero_duration() {
        // a < 0 evolves under -H for |a|: equal to a propagator built from -H with +|a|.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let h = models::single_qubit_h0()
            .with_random_perturbation(0.2, &mut rng)
            .unwrap();
        let minus_h = {
            let d = h.to_dense().unwrap();
            let data: Vec<C64> = d.as_matrix().to_row_major().iter().map(|z| -z).collect();
            Hamiltonian::dense(1, HermitianMatrix::from_row_major(2, &data).unwrap()).unwrap()
        };
        let dec = Decoherence::uniform(1, CoherenceTimes::new(7.0, 5.0)).unwrap();
        let mut p = LindbladPropagator::new(&h, &dec).unwrap();
        assert_eq!(p.negative_kind(), None);
        let mut q = LindbladPropagator::new(&minus_h, &dec).unwrap();
        let rho0 = DensityMatrix::from_pure(&StateVector::zero(1).unwrap()).unwrap();
        let (mut r1, mut r2) = (rho0.clone(), rho0.clone());
        p.apply(-1.7, &mut r1).unwrap();
        q.apply(1.7, &mut r2).unwrap();
        assert!(p.negative_kind().is_some());
        assert!(max_entry_diff(&r1, &r2) < 1e-13);
        // And it differs from +H (the sign really flips the control).
        let mut r3 = rho0.clone();
        p.apply(1.7, &mut r3).unwrap();
        assert!(max_entry_diff(&r1, &r3) > 1e-2);
        // Real H: the conjugation identity, checked against -H built explicitly.
        let h0 = models::single_qubit_h0();
        let mh0 = Hamiltonian::dense(
            1,
            HermitianMatrix::from_row_major(
                2,
                &[
                    C64::new(0.5, 0.0),
                    C64::new(-2.0, 0.0),
                    C64::new(-2.0, 0.0),
                    C64::new(-0.5, 0.0),
                ],
            )
            .unwrap(),
        )
        .unwrap();
        let mut p0 = LindbladPropagator::new(&h0, &dec).unwrap();
        assert_eq!(p0.negative_kind(), Some(p0.kind()));
        let mut q0 = LindbladPropagator::new(&mh0, &dec).unwrap();
        let plus = DensityMatrix::from_pure(&StateVector::plus(1).unwrap()).unwrap();
        let (mut r1, mut r2) = (plus.clone(), plus.clone());
        p0.apply(-2.3, &mut r1).unwrap();
        q0.apply(2.3, &mut r2).unwrap();
        assert!(max_entry_diff(&r1, &r2) < 1e-13);
        // a = 0 is exactly the identity, on either sign of zero.
        let mut r = r1.clone();
        p.apply(0.0, &mut r).unwrap();
        p.apply(-0.0, &mut r).unwrap();
        assert_eq!(r, r1);
    }

    #[test]
    fn trace_hermiticity_positivity_on_random_sequences() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for n in 1..=3 {
            let h0 = models::ising_chain(n, 0.5)
                .unwrap()
                .with_random_perturbation(0.3, &mut rng)
                .unwrap();
            let h1 = models::transverse_field(n)
                .unwrap()
                .with_random_perturbation(0.3, &mut rng)
                .unwrap();
            let times: Vec<CoherenceTimes> = (0..n)
                .map(|_| {
                    let t1 = rng.random_range(0.5..5.0);
                    CoherenceTimes::new(t1, rng.random_range(0.1..2.0) * t1)
                })
                .collect();
            let dec = Decoherence::per_qubit(n, &times).unwrap();
            let mut props = [
                LindbladPropagator::new(&h0, &dec).unwrap(),
                LindbladPropagator::new(&h1, &dec).unwrap(),
            ];
            let mut rho =
                DensityMatrix::from_pure(&StateVector::haar_random(n, &mut rng).unwrap()).unwrap();
            let mut last_purity = 1.0;
            for k in 0..30 {
                let a = rng.random_range(-3.0..3.0);
                props[k % 2].apply(a, &mut rho).unwrap();
                assert!((rho.trace() - 1.0).abs() < 1e-12, "n={n} step {k}");
                let d = rho.dim();
                for i in 0..d {
                    for j in 0..d {
                        assert_eq!(rho.get(i, j).unwrap(), rho.get(j, i).unwrap().conj());
                    }
                }
                let ev = rho.eigenvalues().unwrap();
                assert!(ev[0] > -1e-12, "n={n} step {k}: {ev:?}");
                last_purity = rho.purity();
            }
            // 30 steps of average 1.5 against T1 <= 5: far from pure.
            assert!(last_purity < 0.99, "{last_purity}");
        }
    }

    #[test]
    fn taylor_fallback_agrees_with_eigen() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let n = 2;
        let h = models::transverse_field(n)
            .unwrap()
            .with_random_perturbation(0.4, &mut rng)
            .unwrap();
        let dec = Decoherence::per_qubit(
            n,
            &[CoherenceTimes::new(3.0, 2.0), CoherenceTimes::new(5.0, 9.0)],
        )
        .unwrap();
        let h_row = h.to_dense().unwrap().as_matrix().to_row_major();
        let m = generator(n, &h_row, 1.0, dec.all_rates());
        let mut p = LindbladPropagator::new(&h, &dec).unwrap();
        assert!(matches!(p.kind(), LindbladKind::Eigen { condition } if condition < 1e3));
        let mut t = p.clone();
        t.plus = Generator::Taylor {
            norm1: norm1(&m, 16),
            m,
        };
        assert_eq!(t.kind(), LindbladKind::Taylor);
        let mut r1 =
            DensityMatrix::from_pure(&StateVector::haar_random(n, &mut rng).unwrap()).unwrap();
        let mut r2 = r1.clone();
        for &a in &[0.3, 2.9, 4.4] {
            p.apply(a, &mut r1).unwrap();
            t.apply(a, &mut r2).unwrap();
            assert!(max_entry_diff(&r1, &r2) < 1e-12);
        }
        assert!(matches!(
            t.apply(1e9, &mut r2),
            Err(QsimError::InvalidParameter {
                name: "duration a",
                ..
            })
        ));
    }

    #[test]
    fn exceptional_point_uses_taylor_and_stays_exact() {
        // H = X / 2 (Rabi frequency 1) with pure dephasing at 1/T2 = 2: the (y, z) Bloch
        // block [[-2, -1], [1, 0]] is defective (double eigenvalue -1), so the
        // eigenvectors are useless and the guard must switch to Taylor. From |0>,
        // z'' + 2 z' + z = 0 with z(0) = 1, z'(0) = 0: <Z>(t) = (1 + t) exp(-t).
        let mut s = crate::PauliSum::new(1).unwrap();
        s.push(0.5, pauli("X")).unwrap();
        let h = Hamiltonian::pauli_sum(s);
        let dec = Decoherence::uniform(
            1,
            CoherenceTimes {
                t1: None,
                t2: Some(0.5),
            },
        )
        .unwrap();
        let mut p = LindbladPropagator::new(&h, &dec).unwrap();
        assert_eq!(p.kind(), LindbladKind::Taylor);
        for &t in &[0.25, 1.0, 3.5] {
            let mut rho = DensityMatrix::from_pure(&StateVector::zero(1).unwrap()).unwrap();
            p.apply(t, &mut rho).unwrap();
            let z = rho.expectation(&pauli("Z")).unwrap();
            assert!((z - (1.0 + t) * (-t).exp()).abs() < 1e-13, "t={t}: {z}");
        }
    }

    /// A random Hermitian operator, row-major.
    fn random_op(d: usize, rng: &mut ChaCha8Rng) -> Vec<C64> {
        let h = HermitianMatrix::random_perturbation(d, rng).unwrap();
        h.as_matrix().to_row_major()
    }

    fn trace_product(op: &[C64], rho: &DensityMatrix) -> f64 {
        // Tr(O rho) = sum_ij O_ji rho_ij.
        let d = rho.dim();
        let r = rho.entries();
        let mut s = C64::new(0.0, 0.0);
        for i in 0..d {
            for j in 0..d {
                s += op[j * d + i] * r[i * d + j];
            }
        }
        s.re
    }

    #[test]
    fn adjoint_is_the_heisenberg_picture_on_every_method() {
        // Tr(Phi^dagger(O) rho) = Tr(O Phi(rho)) for random O, rho and both signs, on the
        // real-eigensolver, complex-eigensolver, unitary and Taylor methods.
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let open = Decoherence::per_qubit(
            2,
            &[
                CoherenceTimes::new(3.0, 2.0),
                CoherenceTimes {
                    t1: None,
                    t2: Some(4.0),
                },
            ],
        )
        .unwrap();
        let uniform = Decoherence::uniform(2, CoherenceTimes::new(20.0, 10.0)).unwrap();
        let cases = [
            (
                models::ising_chain(2, 0.5)
                    .unwrap()
                    .with_random_perturbation(0.2, &mut rng)
                    .unwrap(),
                open.clone(),
            ),
            (models::transverse_field(2).unwrap(), uniform),
            (
                models::transverse_field(2).unwrap(),
                Decoherence::closed(2).unwrap(),
            ),
            (models::ising_chain(2, 0.5).unwrap(), open.clone()),
        ];
        let mut kinds = Vec::new();
        for (h, dec) in &cases {
            let mut p = LindbladPropagator::new(h, dec).unwrap();
            kinds.push(p.kind());
            for forced in 0..3 {
                let h_row = h.to_dense().unwrap().as_matrix().to_row_major();
                if forced == 1 {
                    let m = generator(2, &h_row, 1.0, dec.all_rates());
                    p.plus = Generator::Taylor {
                        norm1: norm1(&m, 16),
                        m,
                    };
                } else if forced == 2 {
                    if !dec.is_closed() {
                        continue;
                    }
                    let hm = HermitianMatrix::from_row_major(4, &h_row).unwrap();
                    p.plus = Generator::Unitary(Box::new(Eigen::decompose(&hm).unwrap()));
                    assert_eq!(p.kind(), LindbladKind::Unitary);
                }
                for &a in &[1.3, -2.1] {
                    if forced == 1 && a < 0.0 && !p.real_h {
                        continue;
                    }
                    let o = random_op(4, &mut rng);
                    let rho0 =
                        DensityMatrix::from_pure(&StateVector::haar_random(2, &mut rng).unwrap())
                            .unwrap();
                    let mut rho = rho0.clone();
                    p.apply(a, &mut rho).unwrap();
                    let mut o2 = o.clone();
                    p.apply_adjoint(a, &mut o2).unwrap();
                    let (lhs, rhs) = (trace_product(&o, &rho), trace_product(&o2, &rho0));
                    assert!(
                        (lhs - rhs).abs() < 1e-12,
                        "{:?} a={a}: {lhs} vs {rhs}",
                        p.kind()
                    );
                    // The pulled-back identity is the identity (trace preservation).
                    let mut id = vec![C64::new(0.0, 0.0); 16];
                    (0..4).for_each(|i| id[i * 4 + i] = C64::new(1.0, 0.0));
                    p.apply_adjoint(a, &mut id).unwrap();
                    for i in 0..4 {
                        for j in 0..4 {
                            let want = if i == j { 1.0 } else { 0.0 };
                            assert!((id[i * 4 + j] - C64::new(want, 0.0)).norm() < 1e-12);
                        }
                    }
                }
            }
        }
        assert!(
            kinds
                .iter()
                .all(|k| matches!(k, LindbladKind::Eigen { .. })),
            "{kinds:?}"
        );
        let mut p = LindbladPropagator::new(&cases[0].0, &open).unwrap();
        let mut bad = random_op(4, &mut rng);
        bad[1] += C64::new(0.5, 0.0);
        assert!(matches!(
            p.apply_adjoint(1.0, &mut bad),
            Err(QsimError::NotHermitian { .. })
        ));
        assert!(matches!(
            p.apply_adjoint(1.0, &mut [C64::new(1.0, 0.0); 4]),
            Err(QsimError::DimensionMismatch {
                expected: 16,
                found: 4
            })
        ));
    }

    #[test]
    fn derivative_matches_finite_differences_and_drives_gradients() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let h0 = models::single_qubit_h0()
            .with_random_perturbation(0.1, &mut rng)
            .unwrap();
        let h1 = models::single_qubit_h1();
        let dec = Decoherence::uniform(1, CoherenceTimes::new(5.0, 3.0)).unwrap();
        let mut props = [
            LindbladPropagator::new(&h0, &dec).unwrap(),
            LindbladPropagator::new(&h1, &dec).unwrap(),
        ];
        let rho0 = DensityMatrix::from_pure(&StateVector::zero(1).unwrap()).unwrap();
        // Single step: central differences, error O(h^2 ||L||^3) ~ 1e-9.
        let h = 1e-5;
        for &a in &[0.8, -1.9, 3.2] {
            for p in props.iter_mut() {
                let (mut rp, mut rm, mut r) = (rho0.clone(), rho0.clone(), rho0.clone());
                p.apply(a + h, &mut rp).unwrap();
                p.apply(a - h, &mut rm).unwrap();
                p.apply(a, &mut r).unwrap();
                let mut der = vec![C64::new(0.0, 0.0); 4];
                p.derivative(a, &r, &mut der).unwrap();
                for ((x, y), dv) in rp.entries().iter().zip(rm.entries()).zip(&der) {
                    let fd = (x - y) / (2.0 * h);
                    assert!((fd - dv).norm() < 1e-8, "a={a}: {fd} vs {dv}");
                }
            }
        }
        // Gradient of F = <target|rho_3|target> over three steps by the adjoint method,
        // against finite differences of F.
        let target = StateVector::from_amplitudes_normalized(vec![
            C64::new(1.0, 0.0),
            C64::new(2f64.sqrt(), 0.0),
        ])
        .unwrap();
        let proj = DensityMatrix::from_pure(&target)
            .unwrap()
            .entries()
            .to_vec();
        let a = [0.7, -1.4, 2.2];
        let fidelity = |props: &mut [LindbladPropagator; 2], a: &[f64]| {
            let mut r = rho0.clone();
            for (k, &ak) in a.iter().enumerate() {
                props[k % 2].apply(ak, &mut r).unwrap();
            }
            r.fidelity(&target).unwrap()
        };
        let mut states = vec![rho0.clone()];
        for (k, &ak) in a.iter().enumerate() {
            let mut r = states[k].clone();
            props[k % 2].apply(ak, &mut r).unwrap();
            states.push(r);
        }
        for k in 0..3 {
            let mut o = proj.clone();
            for j in (k + 1..3).rev() {
                props[j % 2].apply_adjoint(a[j], &mut o).unwrap();
            }
            let mut der = vec![C64::new(0.0, 0.0); 4];
            props[k % 2]
                .derivative(a[k], &states[k + 1], &mut der)
                .unwrap();
            let grad: f64 = (0..2)
                .flat_map(|i| (0..2).map(move |j| (i, j)))
                .map(|(i, j)| (o[j * 2 + i] * der[i * 2 + j]).re)
                .sum();
            let (mut ap, mut am) = (a, a);
            ap[k] += h;
            am[k] -= h;
            let fd = (fidelity(&mut props, &ap) - fidelity(&mut props, &am)) / (2.0 * h);
            assert!((grad - fd).abs() < 1e-8, "k={k}: {grad} vs {fd}");
        }
        let mut short = vec![C64::new(0.0, 0.0); 3];
        assert!(props[0].derivative(1.0, &rho0, &mut short).is_err());
    }

    #[test]
    fn errors() {
        let dec2 = Decoherence::closed(2).unwrap();
        assert_eq!(
            LindbladPropagator::new(&models::single_qubit_h0(), &dec2).unwrap_err(),
            QsimError::DimensionMismatch {
                expected: 1,
                found: 2
            }
        );
        let h7 = models::transverse_field(7).unwrap();
        assert_eq!(
            LindbladPropagator::new(&h7, &Decoherence::closed(7).unwrap()).unwrap_err(),
            QsimError::TooManyQubits {
                requested: 7,
                max: MAX_LINDBLAD_QUBITS
            }
        );
        let mut p =
            LindbladPropagator::new(&models::single_qubit_h0(), &Decoherence::closed(1).unwrap())
                .unwrap();
        assert_eq!(p.n_qubits(), 1);
        let mut rho = DensityMatrix::maximally_mixed(1).unwrap();
        assert_eq!(
            p.apply(f64::NAN, &mut rho),
            Err(QsimError::NonFinite { what: "duration a" })
        );
        assert!(p.apply(f64::INFINITY, &mut rho).is_err());
        let mut rho2 = DensityMatrix::maximally_mixed(2).unwrap();
        assert_eq!(
            p.apply(1.0, &mut rho2),
            Err(QsimError::DimensionMismatch {
                expected: 2,
                found: 4
            })
        );
    }
}
