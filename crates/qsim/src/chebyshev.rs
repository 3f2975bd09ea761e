//! Chebyshev-series propagator: `exp(-i t H) psi` from matrix-vector products only.

use crate::eigen::fma;
use crate::hamiltonian::Hamiltonian;
use crate::state::StateVector;
use crate::{QsimError, Result};

/// Bessel coefficients smaller than this (relative to `J_0 + 2 sum J_2k = 1`) end the
/// series; the neglected tail is of the same size.
const SERIES_TOLERANCE: f64 = 1e-17;

/// The largest `|t| r` (duration times spectral radius) [`ChebyshevPropagator`] accepts:
/// the series needs about that many terms, so beyond it a duration is an input error, not
/// a computation.
pub const MAX_CHEBYSHEV_TAU: f64 = 1e7;

/// `exp(-i t H)` by the Chebyshev expansion (Tal-Ezer and Kosloff)
///
/// `exp(-i tau x) = J_0(tau) + 2 sum_{k>=1} (-i)^k J_k(tau) T_k(x)` for `x` in `[-1, 1]`,
///
/// applied to `H' = (H - c I) / r`, where `[c - r, c + r]` encloses the spectrum
/// (Gershgorin discs), `tau = t r`, with the vectors `T_k(H') psi` from the three-term
/// recurrence `v_{k+1} = 2 H' v_k - v_{k-1}`. The series is cut where `|J_k(tau)| <
/// 1e-17`, about `|tau| + O(|tau|^(1/3))` terms, so one application costs that many
/// dense matrix-vector products and **no diagonalisation**.
///
/// Use it where diagonalising is too expensive (large dense `H(d)`, few applications
/// per Hamiltonian): setup is O(d^2). At `d = 64` with `|t| <= 5`, as in the paper's
/// QAOA task, [`Propagator`](crate::Propagator) is faster even counting its
/// eigendecomposition (measured 62 vs 90 us per step in the `qaoa6` benchmark).
#[derive(Clone, Debug)]
pub struct ChebyshevPropagator {
    n_qubits: usize,
    dim: usize,
    /// `H' = (H - c) / r`, column-major, real and imaginary parts apart.
    a_re: Vec<f64>,
    a_im: Vec<f64>,
    center: f64,
    radius: f64,
    /// Working vectors (`v_{k-1}`, `v_k`, the sum), reused across calls.
    work: [Vec<f64>; 6],
    bessel: Vec<f64>,
}

impl ChebyshevPropagator {
    /// Prepares `h` (densified; `O(d^2)` memory): spectrum bounds from Gershgorin discs.
    pub fn new(h: &Hamiltonian) -> Result<Self> {
        crate::check_dense_qubits(h.n_qubits())?;
        let dense = h.to_dense()?;
        let m = dense.as_matrix();
        let d = m.dim();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        // Column sums equal row sums of |A| for a Hermitian A.
        for j in 0..d {
            let col = m.col(j);
            let off: f64 = col
                .iter()
                .enumerate()
                .filter(|&(i, _)| i != j)
                .map(|(_, z)| z.norm())
                .sum();
            lo = lo.min(col[j].re - off);
            hi = hi.max(col[j].re + off);
        }
        let center = 0.5 * (lo + hi);
        let radius = 0.5 * (hi - lo);
        let scale = if radius > 0.0 { 1.0 / radius } else { 0.0 };
        let mut a_re = vec![0.0; d * d];
        let mut a_im = vec![0.0; d * d];
        for j in 0..d {
            for (i, z) in m.col(j).iter().enumerate() {
                let diag = if i == j { center } else { 0.0 };
                a_re[j * d + i] = (z.re - diag) * scale;
                a_im[j * d + i] = z.im * scale;
            }
        }
        Ok(Self {
            n_qubits: h.n_qubits(),
            dim: d,
            a_re,
            a_im,
            center,
            radius,
            work: std::array::from_fn(|_| vec![0.0; d]),
            bessel: Vec::new(),
        })
    }

    /// Number of qubits `N`.
    pub fn n_qubits(&self) -> usize {
        self.n_qubits
    }

    /// Number of series terms (matrix-vector products) `apply(t, ..)` uses.
    ///
    /// # Errors
    /// As [`ChebyshevPropagator::apply`]: a non-finite `t`, or `|t| r` above
    /// [`MAX_CHEBYSHEV_TAU`].
    pub fn terms(&mut self, t: f64) -> Result<usize> {
        let tau = self.checked_tau(t)?;
        bessel_series(tau.abs(), &mut self.bessel);
        Ok(self.bessel.len())
    }

    /// `tau = t r`, rejecting durations whose series could not be held in memory.
    fn checked_tau(&self, t: f64) -> Result<f64> {
        if !t.is_finite() {
            return Err(QsimError::NonFinite { what: "duration t" });
        }
        let tau = t * self.radius;
        if tau.abs() > MAX_CHEBYSHEV_TAU {
            return Err(QsimError::InvalidParameter {
                name: "t * spectral radius",
                value: tau,
                reason: "at most MAX_CHEBYSHEV_TAU (1e7): the series needs about that many terms",
            });
        }
        Ok(tau)
    }

    /// `|psi> <- exp(-i t H)|psi>` for any finite `t` with `|t| r <=`
    /// [`MAX_CHEBYSHEV_TAU`]; allocates only when `|t|` exceeds every earlier duration
    /// (the coefficient buffer grows).
    ///
    /// # Errors
    /// A non-finite or too long `t`, or a state of another qubit count.
    pub fn apply(&mut self, t: f64, state: &mut StateVector) -> Result<()> {
        let tau = self.checked_tau(t)?;
        if state.n_qubits() != self.n_qubits {
            return Err(QsimError::DimensionMismatch {
                expected: self.dim,
                found: state.dim(),
            });
        }
        if t == 0.0 {
            return Ok(());
        }
        bessel_series(tau.abs(), &mut self.bessel);
        #[cfg(target_arch = "x86_64")]
        if crate::eigen::simd::available() {
            // SAFETY: the CPU supports AVX2 and FMA (checked at run time just above).
            unsafe { series_simd(self, t, tau, state) };
            return Ok(());
        }
        self.series::<false>(t, tau, state);
        Ok(())
    }

    /// Sums the series (coefficients already in `self.bessel`) into `state`.
    #[inline(always)]
    fn series<const F: bool>(&mut self, t: f64, tau: f64, state: &mut StateVector) {
        let d = self.dim;
        let [pr, pi, cr, ci, yr, yi] = &mut self.work;
        let psi = state.amplitudes_mut();
        // p = v_0 = psi; y = J_0 v_0.
        let j0 = self.bessel[0];
        for (i, a) in psi.iter().enumerate() {
            pr[i] = a.re;
            pi[i] = a.im;
            yr[i] = j0 * a.re;
            yi[i] = j0 * a.im;
        }
        let n_terms = self.bessel.len();
        if n_terms > 1 {
            // c = v_1 = H' v_0.
            cr.fill(0.0);
            ci.fill(0.0);
            axpy_matvec::<F>(&self.a_re, &self.a_im, d, pr, pi, cr, ci, 1.0);
        }
        // exp(-i tau x) with tau < 0 has coefficients i^k instead of (-i)^k.
        let backwards = tau < 0.0;
        for k in 1..n_terms {
            let phase = if backwards { (4 - k % 4) % 4 } else { k % 4 };
            accumulate(yr, yi, cr, ci, 2.0 * self.bessel[k], phase);
            if k + 1 < n_terms {
                // p <- v_{k+1} = 2 H' v_k - v_{k-1}, then swap so that c = v_{k+1}.
                pr.iter_mut().for_each(|x| *x = -*x);
                pi.iter_mut().for_each(|x| *x = -*x);
                axpy_matvec::<F>(&self.a_re, &self.a_im, d, cr, ci, pr, pi, 2.0);
                std::mem::swap(pr, cr);
                std::mem::swap(pi, ci);
            }
        }
        let (s, co) = (-t * self.center).sin_cos();
        for (i, a) in psi.iter_mut().enumerate() {
            let (r, im) = (yr[i], yi[i]);
            a.re = co * r - s * im;
            a.im = co * im + s * r;
        }
    }
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn series_simd(p: &mut ChebyshevPropagator, t: f64, tau: f64, state: &mut StateVector) {
    p.series::<true>(t, tau, state)
}

/// `out += scale * A x` (column-major split storage, one axpy per column).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn axpy_matvec<const F: bool>(
    a_re: &[f64],
    a_im: &[f64],
    d: usize,
    xr: &[f64],
    xi: &[f64],
    out_r: &mut [f64],
    out_i: &mut [f64],
    scale: f64,
) {
    for j in 0..d {
        let (br, bi) = (scale * xr[j], scale * xi[j]);
        let col_r = &a_re[j * d..(j + 1) * d];
        let col_i = &a_im[j * d..(j + 1) * d];
        for (((o_r, o_i), &a_r), &a_i) in
            out_r.iter_mut().zip(out_i.iter_mut()).zip(col_r).zip(col_i)
        {
            *o_r = fma::<F>(a_r, br, fma::<F>(-a_i, bi, *o_r));
            *o_i = fma::<F>(a_r, bi, fma::<F>(a_i, br, *o_i));
        }
    }
}

/// `y += c (-i)^phase v` for `phase` in `0..4`.
#[inline(always)]
fn accumulate(yr: &mut [f64], yi: &mut [f64], vr: &[f64], vi: &[f64], c: f64, phase: usize) {
    let pairs = yr.iter_mut().zip(yi.iter_mut()).zip(vr.iter().zip(vi));
    match phase {
        0 => pairs.for_each(|((a, b), (x, y))| {
            *a += c * x;
            *b += c * y;
        }),
        // -i (x + i y) = y - i x
        1 => pairs.for_each(|((a, b), (x, y))| {
            *a += c * y;
            *b -= c * x;
        }),
        2 => pairs.for_each(|((a, b), (x, y))| {
            *a -= c * x;
            *b -= c * y;
        }),
        // i (x + i y) = -y + i x
        _ => pairs.for_each(|((a, b), (x, y))| {
            *a -= c * y;
            *b += c * x;
        }),
    }
}

/// Fills `out` with `J_0(tau), ..., J_K(tau)` (`tau >= 0`) up to the last order above
/// [`SERIES_TOLERANCE`], by Miller's backward recurrence
/// `J_{k-1} = (2k / tau) J_k - J_{k+1}` normalised with `J_0 + 2 sum_{k>=1} J_{2k} = 1`.
fn bessel_series(tau: f64, out: &mut Vec<f64>) {
    out.clear();
    if tau == 0.0 {
        out.push(1.0);
        return;
    }
    // J_k(tau) falls off like (e tau / 2k)^k beyond k ~ tau; start well past that and
    // widen the margin until the top coefficient is negligible.
    let mut margin = 20.0 + 6.0 * tau.cbrt();
    loop {
        let m = (tau + margin).ceil() as usize + 2;
        out.clear();
        out.resize(m + 2, 0.0);
        out[m] = 1e-300;
        for k in (1..=m).rev() {
            let v = (2.0 * k as f64 / tau) * out[k] - out[k + 1];
            out[k - 1] = v;
            if v.abs() > 1e250 {
                // Rescale everything computed so far; only relative values matter.
                out[k - 1..].iter_mut().for_each(|x| *x *= 1e-250);
            }
        }
        let norm = out[0] + 2.0 * out.iter().skip(2).step_by(2).sum::<f64>();
        out.iter_mut().for_each(|x| *x /= norm);
        let last = out
            .iter()
            .rposition(|x| x.abs() > SERIES_TOLERANCE)
            .unwrap_or(0);
        if last + 10 < m {
            out.truncate(last + 1);
            return;
        }
        margin *= 2.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{C64, Propagator, models};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn bessel_values() {
        // Reference values from SciPy:
        //   python3 -c "import scipy.special as sp; print(sp.jv([0,1,2,5],1.5), sp.jv([0,30,45],30.0))"
        let mut b = Vec::new();
        bessel_series(1.5, &mut b);
        let want = [
            (0, 0.5118276717359181),
            (1, 0.5579365079100995),
            (2, 0.23208767214421475),
            (5, 0.0017994217673606126),
        ];
        for (k, v) in want {
            assert!((b[k] - v).abs() < 1e-14, "J_{k}(1.5) = {}", b[k]);
        }
        bessel_series(30.0, &mut b);
        let want = [
            (0, -0.08636798358104021),
            (30, 0.14393585001030726),
            (45, 3.915769889672698e-06),
        ];
        for (k, v) in want {
            assert!((b[k] - v).abs() < 1e-13, "J_{k}(30) = {}", b[k]);
        }
        assert!(b.len() > 45 && b.len() < 90);
        bessel_series(0.0, &mut b);
        assert_eq!(b, vec![1.0]);
        bessel_series(1e-9, &mut b);
        assert!((b[0] - 1.0).abs() < 1e-15 && b.len() <= 3);
    }

    #[test]
    fn matches_eigen_propagator() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let w = models::random_weights(6, &mut rng);
        let hs = [
            models::weighted_zz(6, &w)
                .unwrap()
                .with_random_perturbation(0.01, &mut rng)
                .unwrap(),
            models::transverse_field(6)
                .unwrap()
                .with_random_perturbation(0.5, &mut rng)
                .unwrap(),
            models::transverse_field(3).unwrap(),
            models::single_qubit_h0(),
        ];
        for h in &hs {
            let mut cheb = ChebyshevPropagator::new(h).unwrap();
            let mut eig =
                Propagator::new(&Hamiltonian::dense(h.n_qubits(), h.to_dense().unwrap()).unwrap())
                    .unwrap();
            for &t in &[0.0, 1e-9, 0.3, -2.2, 5.0, -41.0] {
                let psi0 = StateVector::haar_random(h.n_qubits(), &mut rng).unwrap();
                let (mut a, mut b) = (psi0.clone(), psi0.clone());
                cheb.apply(t, &mut a).unwrap();
                eig.apply(t, &mut b).unwrap();
                let diff = a
                    .amplitudes()
                    .iter()
                    .zip(b.amplitudes())
                    .map(|(x, y)| (x - y).norm())
                    .fold(0.0, f64::max);
                assert!(diff < 1e-11, "t = {t}: {diff}");
                assert!((a.norm() - 1.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn term_counts_and_errors() {
        let h = models::transverse_field(2).unwrap();
        let mut p = ChebyshevPropagator::new(&h).unwrap();
        assert_eq!(p.n_qubits(), 2);
        // Gershgorin radius of -X1 - X2 is 2; tau = 2t.
        let k5 = p.terms(5.0).unwrap();
        assert!(k5 > 10 && k5 < 50, "{k5}");
        assert!(p.terms(0.5).unwrap() < k5);
        let mut psi = StateVector::zero(2).unwrap();
        assert!(matches!(
            p.apply(f64::NAN, &mut psi),
            Err(QsimError::NonFinite { .. })
        ));
        for t in [1e300, -1e300, 1e12] {
            assert!(matches!(
                p.apply(t, &mut psi),
                Err(QsimError::InvalidParameter { .. })
            ));
            assert!(p.terms(t).is_err());
        }
        assert!(p.terms(f64::INFINITY).is_err());
        let mut wrong = StateVector::zero(3).unwrap();
        assert!(matches!(
            p.apply(1.0, &mut wrong),
            Err(QsimError::DimensionMismatch { .. })
        ));
        // A multiple of the identity is a pure phase.
        let id = Hamiltonian::diagonal(1, vec![2.0, 2.0]).unwrap();
        let mut q = ChebyshevPropagator::new(&id).unwrap();
        let mut s = StateVector::plus(1).unwrap();
        q.apply(0.25, &mut s).unwrap();
        let want = C64::new(0.0, -0.5).exp() * std::f64::consts::FRAC_1_SQRT_2;
        assert!((s.amplitudes()[0] - want).norm() < 1e-14);
    }
}
