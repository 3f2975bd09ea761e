//! Exact open-system propagation over one piecewise-constant step: the exponential of the
//! Lindblad generator, diagonalised once per Hamiltonian and sign.

use crate::decoherence::{Decoherence, QubitRates};
use crate::density::DensityMatrix;
use crate::eigen::{ApplyScratch, Eigen};
use crate::hamiltonian::Hamiltonian;
use crate::{C64, QsimError, Result};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::solvers::DenseSolveCore;
use faer::{Mat, MatRef, Par};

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
const TAYLOR_TERMS: usize = 18;

/// Relative accuracy the two probes of a decomposition must meet.
const PROBE_TOLERANCE: f64 = 1e-10;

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

/// The eigenmodes of `M` in the form a step uses: real modes (real eigenvalue, real
/// vectors) and complex modes, one per conjugate pair (weight 2 folded into the left
/// vector) or per nearly real eigenvalue of the complex solver (weight 1), so that
/// `exp(t M) x = sum_real v e^{t l} (w.x) + Re sum_complex v e^{t l} (w.x)`.
#[derive(Clone, Debug, Default)]
struct Modes {
    /// Real eigenvalues.
    rl: Vec<f64>,
    /// Their right vectors, `D x Kr` column-major.
    rv: Vec<f64>,
    /// Their left vectors (rows of `V^-1`), `Kr x D` row-major (one mode per row).
    rw: Vec<f64>,
    /// Complex eigenvalues.
    cl: Vec<C64>,
    /// Right vectors, `D x Kc` column-major, real and imaginary parts.
    cv_re: Vec<f64>,
    cv_im: Vec<f64>,
    /// Left vectors times the weight, `Kc x D` row-major.
    cw_re: Vec<f64>,
    cw_im: Vec<f64>,
    condition: f64,
}

/// The prepared exponential of one generator `M` (real, column-major `D x D`).
#[derive(Clone, Debug)]
enum Generator {
    Eigen(Box<Modes>),
    Unitary(Box<Eigen>),
    Taylor { m: Vec<f64>, norm1: f64 },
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

/// Working storage of [`LindbladPropagator::apply`], sized once.
#[derive(Clone, Debug, Default)]
struct Work {
    /// Coordinates, length `D`.
    x: Vec<f64>,
    /// Mode amplitudes (real; complex real and imaginary parts), length `<= D` each.
    yr: Vec<f64>,
    yc_re: Vec<f64>,
    yc_im: Vec<f64>,
    /// Taylor working vectors, length `D`.
    acc: Vec<f64>,
    term: Vec<f64>,
    /// `d x d` complex matrices for the unitary method, and its vector scratch.
    a: Vec<C64>,
    b: Vec<C64>,
    col: Vec<C64>,
    eig: Option<ApplyScratch>,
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

/// Multiplies the off-diagonal coordinates by `f`.
fn weigh(x: &mut [f64], d: usize, f: f64) {
    for i in 0..d {
        for (j, v) in x[i * d..(i + 1) * d].iter_mut().enumerate() {
            if i != j {
                *v *= f;
            }
        }
    }
}

impl Generator {
    fn kind(&self) -> LindbladKind {
        match self {
            Generator::Eigen(m) => LindbladKind::Eigen {
                condition: m.condition,
            },
            Generator::Unitary(_) => LindbladKind::Unitary,
            Generator::Taylor { .. } => LindbladKind::Taylor,
        }
    }

    /// Builds the generator of `s H` and prepares the first method that passes the
    /// accuracy guard: real eigendecomposition, complex eigendecomposition, then
    /// unitary (closed systems) or Taylor.
    fn prepare(
        n_qubits: usize,
        h: &[C64],
        s: f64,
        rates: &[QubitRates],
        closed: bool,
    ) -> Result<Self> {
        let m = generator(n_qubits, h, s, rates);
        let sdim = 1usize << (2 * n_qubits);
        if let Some(modes) =
            Modes::from_real_evd(&m, sdim).or_else(|| Modes::from_complex_evd(&m, sdim))
        {
            return Ok(Generator::Eigen(Box::new(modes)));
        }
        if closed {
            let d = 1usize << n_qubits;
            let data: Vec<C64> = h.iter().map(|z| z * s).collect();
            let hm = crate::matrix::HermitianMatrix::from_row_major(d, &data)?;
            return Ok(Generator::Unitary(Box::new(Eigen::decompose(&hm)?)));
        }
        let norm1 = norm1(&m, sdim);
        Ok(Generator::Taylor { m, norm1 })
    }
}

fn parallelism(n: usize) -> Par {
    if n >= 256 {
        faer::get_global_parallelism()
    } else {
        Par::Seq
    }
}

impl Modes {
    /// From the real eigensolver: real eigenvalues as real modes, each pair
    /// `u +- i w` (columns `j`, `j + 1` of the packed `V`) as one complex mode
    /// `v = u + i w` with left vector `r_j - i r_{j+1}` (rows of `V^-1`; weight 2 and the
    /// `1/2` of the complex inverse cancel).
    fn from_real_evd(m: &[f64], n: usize) -> Option<Self> {
        let a = MatRef::from_column_major_slice(m, n, n);
        let par = parallelism(n);
        let mut s_re = faer::diag::Diag::<f64>::zeros(n);
        let mut s_im = faer::diag::Diag::<f64>::zeros(n);
        let mut u = Mat::<f64>::zeros(n, n);
        let scratch = faer::linalg::evd::evd_scratch::<f64>(
            n,
            faer::linalg::evd::ComputeEigenvectors::No,
            faer::linalg::evd::ComputeEigenvectors::Yes,
            par,
            Default::default(),
        );
        faer::linalg::evd::evd_real(
            a,
            s_re.as_mut(),
            s_im.as_mut(),
            None,
            Some(u.as_mut()),
            par,
            MemStack::new(&mut MemBuffer::new(scratch)),
            Default::default(),
        )
        .ok()?;
        // Normalise each real column and each pair jointly (a common real factor keeps
        // the pair's block form).
        let mut j = 0;
        while j < n {
            let width = if s_im[j] == 0.0 { 1 } else { 2 };
            if j + width > n || !(s_re[j].is_finite() && s_im[j].is_finite()) {
                return None;
            }
            let mut ss = 0.0;
            for c in j..j + width {
                ss += u.col(c).iter().map(|v| v * v).sum::<f64>();
            }
            if !(ss > 0.0 && ss.is_finite()) {
                return None;
            }
            let inv = 1.0 / ss.sqrt();
            for c in j..j + width {
                u.col_mut(c).iter_mut().for_each(|v| *v *= inv);
            }
            j += width;
        }
        let u_inv = inverse_real(&u)?;
        let condition = mat_norm1(u.as_ref()) * mat_norm1(u_inv.as_ref());
        if condition > MAX_EIGEN_CONDITION || condition.is_nan() {
            return None;
        }
        let mut modes = Modes {
            condition,
            ..Default::default()
        };
        let mut j = 0;
        while j < n {
            if s_im[j] == 0.0 {
                modes.rl.push(s_re[j]);
                modes.rv.extend(u.col(j).iter());
                j += 1;
            } else {
                modes.cl.push(C64::new(s_re[j], s_im[j]));
                modes.cv_re.extend(u.col(j).iter());
                modes.cv_im.extend(u.col(j + 1).iter());
                j += 2;
            }
        }
        // Left vectors, Kr x D and Kc x D row-major.
        let (kr, kc) = (modes.rl.len(), modes.cl.len());
        modes.rw = vec![0.0; kr * n];
        modes.cw_re = vec![0.0; kc * n];
        modes.cw_im = vec![0.0; kc * n];
        for col in 0..n {
            let (mut ir, mut ic, mut j) = (0, 0, 0);
            while j < n {
                if s_im[j] == 0.0 {
                    modes.rw[ir * n + col] = u_inv[(j, col)];
                    ir += 1;
                    j += 1;
                } else {
                    modes.cw_re[ic * n + col] = u_inv[(j, col)];
                    modes.cw_im[ic * n + col] = -u_inv[(j + 1, col)];
                    ic += 1;
                    j += 2;
                }
            }
        }
        modes.probe(m, n).then_some(modes)
    }

    /// From the complex eigensolver (for the matrices whose real eigenvectors come out
    /// inaccurate): eigenvalues with `Im > tol` are complex modes of weight 2, their
    /// conjugates (`Im < -tol`, as many) are dropped, the nearly real ones are complex
    /// modes of weight 1. `Re` of the sum is exact because the spectral projectors of
    /// conjugate eigenvalues of a real matrix are conjugate.
    fn from_complex_evd(m: &[f64], n: usize) -> Option<Self> {
        let a = Mat::<faer::c64>::from_fn(n, n, |i, j| faer::c64::new(m[j * n + i], 0.0));
        let par = parallelism(n);
        let mut s = faer::diag::Diag::<faer::c64>::zeros(n);
        let mut u = Mat::<faer::c64>::zeros(n, n);
        let scratch = faer::linalg::evd::evd_scratch::<faer::c64>(
            n,
            faer::linalg::evd::ComputeEigenvectors::No,
            faer::linalg::evd::ComputeEigenvectors::Yes,
            par,
            Default::default(),
        );
        faer::linalg::evd::evd_cplx(
            a.as_ref(),
            s.as_mut(),
            None,
            Some(u.as_mut()),
            par,
            MemStack::new(&mut MemBuffer::new(scratch)),
            Default::default(),
        )
        .ok()?;
        for j in 0..n {
            let ss: f64 = u.col(j).iter().map(|z| z.norm_sqr()).sum();
            if !(ss > 0.0 && ss.is_finite() && s[j].re.is_finite() && s[j].im.is_finite()) {
                return None;
            }
            let inv = 1.0 / ss.sqrt();
            u.col_mut(j).iter_mut().for_each(|z| *z *= inv);
        }
        let u_inv = inverse_complex(&u)?;
        let condition = mat_norm1_c(u.as_ref()) * mat_norm1_c(u_inv.as_ref());
        if condition > MAX_EIGEN_CONDITION || condition.is_nan() {
            return None;
        }
        let scale = s
            .column_vector()
            .iter()
            .map(|z| z.norm())
            .fold(1.0, f64::max);
        let tol = 1e-9 * scale;
        let upper = (0..n).filter(|&j| s[j].im > tol).count();
        let lower = (0..n).filter(|&j| s[j].im < -tol).count();
        let halve = upper == lower;
        let mut modes = Modes {
            condition,
            ..Default::default()
        };
        let mut kept = Vec::new();
        for j in 0..n {
            let im = s[j].im;
            let weight = if !halve || im.abs() <= tol {
                1.0
            } else if im > 0.0 {
                2.0
            } else {
                continue;
            };
            kept.push((j, weight));
            modes.cl.push(C64::new(s[j].re, im));
            modes.cv_re.extend(u.col(j).iter().map(|z| z.re));
            modes.cv_im.extend(u.col(j).iter().map(|z| z.im));
        }
        let kc = kept.len();
        modes.cw_re = vec![0.0; kc * n];
        modes.cw_im = vec![0.0; kc * n];
        for col in 0..n {
            for (k, &(j, weight)) in kept.iter().enumerate() {
                modes.cw_re[k * n + col] = weight * u_inv[(j, col)].re;
                modes.cw_im[k * n + col] = weight * u_inv[(j, col)].im;
            }
        }
        modes.probe(m, n).then_some(modes)
    }

    /// Checks `V V^-1 p = p` and `V Lambda V^-1 p = M p` for a fixed pseudo-random `p`
    /// (both through the kept modes, so the pairing is checked too).
    fn probe(&self, m: &[f64], n: usize) -> bool {
        let p: Vec<f64> = (0..n)
            .map(|k| ((k as f64 + 1.0) * 0.618_033_988_749_894_9).fract() * 2.0 - 1.0)
            .collect();
        let pn: f64 = p.iter().map(|x| x.abs()).sum();
        let mut mp = vec![0.0; n];
        gemv(m, &p, &mut mp);
        let mut w = Work {
            x: p.clone(),
            yr: vec![0.0; n],
            yc_re: vec![0.0; n],
            yc_im: vec![0.0; n],
            ..Default::default()
        };
        // Identity: exp(0 M) p.
        self.apply(0.0, &mut w);
        let r_id: f64 = w.x.iter().zip(&p).map(|(a, b)| (a - b).abs()).sum();
        // Generator: V Lambda V^-1 p.
        w.x.copy_from_slice(&p);
        self.project(&mut w);
        let mut out = vec![0.0; n];
        for (k, &l) in self.rl.iter().enumerate() {
            let y = w.yr[k] * l;
            for (o, &v) in out.iter_mut().zip(&self.rv[k * n..(k + 1) * n]) {
                *o += v * y;
            }
        }
        for (k, &l) in self.cl.iter().enumerate() {
            let z = l * C64::new(w.yc_re[k], w.yc_im[k]);
            let (vr, vi) = (
                &self.cv_re[k * n..(k + 1) * n],
                &self.cv_im[k * n..(k + 1) * n],
            );
            for ((o, &a), &b) in out.iter_mut().zip(vr).zip(vi) {
                *o += a * z.re - b * z.im;
            }
        }
        let r_gen: f64 = out.iter().zip(&mp).map(|(a, b)| (a - b).abs()).sum();
        let scale = norm1(m, n).max(f64::MIN_POSITIVE) * pn;
        r_id <= PROBE_TOLERANCE * pn && r_gen <= PROBE_TOLERANCE * scale
    }

    /// Mode amplitudes `y = W x` into `w.yr`, `w.yc_re`, `w.yc_im`: one dot product per
    /// mode (four accumulators, so the sums vectorise).
    fn project(&self, w: &mut Work) {
        let (kr, kc) = (self.rl.len(), self.cl.len());
        let n = w.x.len();
        for (k, y) in w.yr[..kr].iter_mut().enumerate() {
            *y = dot(&self.rw[k * n..(k + 1) * n], &w.x);
        }
        for k in 0..kc {
            w.yc_re[k] = dot(&self.cw_re[k * n..(k + 1) * n], &w.x);
            w.yc_im[k] = dot(&self.cw_im[k * n..(k + 1) * n], &w.x);
        }
    }

    /// `w.x <- exp(t M)^T w.x = Re sum_k w_k e^{t l_k} (v_k . x)` (real modes alike).
    fn apply_transposed(&self, t: f64, w: &mut Work) {
        let (kr, kc) = (self.rl.len(), self.cl.len());
        let n = w.x.len();
        for (k, (y, &l)) in w.yr[..kr].iter_mut().zip(&self.rl).enumerate() {
            let v = &self.rv[k * n..(k + 1) * n];
            let dot: f64 = v.iter().zip(&w.x).map(|(a, b)| a * b).sum();
            *y = if l == 0.0 { dot } else { dot * (t * l).exp() };
        }
        for (k, l) in self.cl.iter().enumerate() {
            let (vr, vi) = (
                &self.cv_re[k * n..(k + 1) * n],
                &self.cv_im[k * n..(k + 1) * n],
            );
            let (mut a, mut b) = (0.0, 0.0);
            for ((&p, &q), &xv) in vr.iter().zip(vi).zip(&w.x) {
                a += p * xv;
                b += q * xv;
            }
            let z = C64::new(a, b) * (C64::new(l.re, l.im) * t).exp();
            w.yc_re[k] = z.re;
            w.yc_im[k] = z.im;
        }
        w.x.fill(0.0);
        for (k, &y) in w.yr[..kr].iter().enumerate() {
            for (o, &c) in w.x.iter_mut().zip(&self.rw[k * n..(k + 1) * n]) {
                *o += c * y;
            }
        }
        for k in 0..kc {
            let (yr, yi) = (w.yc_re[k], -w.yc_im[k]);
            let (cr, ci) = (
                &self.cw_re[k * n..(k + 1) * n],
                &self.cw_im[k * n..(k + 1) * n],
            );
            for ((o, &p), &q) in w.x.iter_mut().zip(cr).zip(ci) {
                *o += p * yr + q * yi;
            }
        }
    }

    /// `w.x <- exp(t M) w.x`.
    fn apply(&self, t: f64, w: &mut Work) {
        self.project(w);
        let (kr, kc) = (self.rl.len(), self.cl.len());
        for (y, &l) in w.yr[..kr].iter_mut().zip(&self.rl) {
            if l != 0.0 {
                *y *= (t * l).exp();
            }
        }
        for ((yre, yim), l) in w.yc_re[..kc]
            .iter_mut()
            .zip(&mut w.yc_im[..kc])
            .zip(&self.cl)
        {
            let e = if l.re == 0.0 { 1.0 } else { (t * l.re).exp() };
            let x = t * l.im;
            // Nearly real eigenvalues of the complex solver: sin x = x and
            // cos x = 1 - x^2/2 to double precision for |x| < 1e-8, without the call.
            let (s, c) = if x.abs() < 1e-8 {
                (x, 1.0 - 0.5 * x * x)
            } else {
                x.sin_cos()
            };
            let (er, ei) = (e * c, e * s);
            let (a, b) = (*yre, *yim);
            *yre = er * a - ei * b;
            *yim = er * b + ei * a;
        }
        let n = w.x.len();
        w.x.fill(0.0);
        for (k, &y) in w.yr[..kr].iter().enumerate() {
            for (o, &v) in w.x.iter_mut().zip(&self.rv[k * n..(k + 1) * n]) {
                *o += v * y;
            }
        }
        for k in 0..kc {
            let (zr, zi) = (w.yc_re[k], -w.yc_im[k]);
            let (vr, vi) = (
                &self.cv_re[k * n..(k + 1) * n],
                &self.cv_im[k * n..(k + 1) * n],
            );
            for ((o, &a), &b) in w.x.iter_mut().zip(vr).zip(vi) {
                *o += a * zr + b * zi;
            }
        }
    }
}

/// `rho <- U rho U^dagger`, `U = exp(-i a H)` from `eig` (closed systems only), through
/// column-wise applications of `U`: `A = U rho`, `B = U A^dagger = U rho U^dagger`.
fn unitary_step(eig: &Eigen, a: f64, d: usize, rho: &mut [C64], w: &mut Work) {
    let Some(scratch) = w.eig.as_mut() else {
        return;
    };
    // A[:, j] = U rho[:, j]; rho[:, j] = conj(rho[j, :]) (Hermitian). A column-major.
    for j in 0..d {
        let col = &mut w.col;
        for (c, r) in col.iter_mut().zip(&rho[j * d..(j + 1) * d]) {
            *c = r.conj();
        }
        eig.apply_exp(a, col, scratch);
        w.a[j * d..(j + 1) * d].copy_from_slice(col);
    }
    // B[:, j] = U (A^dagger)[:, j] = U conj(A[j, :]).
    for j in 0..d {
        let col = &mut w.col;
        for (i, c) in col.iter_mut().enumerate() {
            *c = w.a[i * d + j].conj();
        }
        eig.apply_exp(a, col, scratch);
        w.b[j * d..(j + 1) * d].copy_from_slice(col);
    }
    // rho_ij = B_ij (B column-major), made exactly Hermitian.
    for i in 0..d {
        rho[i * d + i] = C64::new(w.b[i * d + i].re, 0.0);
        for j in 0..i {
            let v = (w.b[j * d + i] + w.b[i * d + j].conj()) * 0.5;
            rho[i * d + j] = v;
            rho[j * d + i] = v.conj();
        }
    }
}

/// Below this dimension matrices are inverted here, sequentially: faer's solvers use the
/// global (rayon) parallelism, whose overhead is about 40 us even for `4 x 4`.
const SMALL_INVERSE: usize = 256;

macro_rules! gauss_jordan {
    ($name:ident, $t:ty, $zero:expr, $one:expr, $abs:expr) => {
        /// `A^-1` by Gauss-Jordan elimination with partial pivoting (small `A`), or
        /// faer's LU (large `A`); `None` if a pivot is zero or not finite.
        fn $name(a: &Mat<$t>) -> Option<Mat<$t>> {
            let n = a.nrows();
            if n >= SMALL_INVERSE {
                let inv = a.partial_piv_lu().inverse();
                let finite = (0..n).all(|j| inv.col(j).iter().all(|z| $abs(*z).is_finite()));
                return finite.then_some(inv);
            }
            let mut m = a.clone();
            let mut inv = Mat::<$t>::identity(n, n);
            for k in 0..n {
                let (mut p, mut best) = (k, 0.0f64);
                for r in k..n {
                    let v = $abs(m[(r, k)]);
                    if v > best {
                        (p, best) = (r, v);
                    }
                }
                if !(best > 0.0 && best.is_finite()) {
                    return None;
                }
                if p != k {
                    for c in 0..n {
                        let (x, y) = (m[(k, c)], m[(p, c)]);
                        m[(k, c)] = y;
                        m[(p, c)] = x;
                        let (x, y) = (inv[(k, c)], inv[(p, c)]);
                        inv[(k, c)] = y;
                        inv[(p, c)] = x;
                    }
                }
                let piv: $t = $one / m[(k, k)];
                for c in 0..n {
                    m[(k, c)] *= piv;
                    inv[(k, c)] *= piv;
                }
                for r in 0..n {
                    if r == k {
                        continue;
                    }
                    let f = m[(r, k)];
                    if f == $zero {
                        continue;
                    }
                    for c in 0..n {
                        let (mk, ik) = (m[(k, c)], inv[(k, c)]);
                        m[(r, c)] -= f * mk;
                        inv[(r, c)] -= f * ik;
                    }
                }
            }
            Some(inv)
        }
    };
}

gauss_jordan!(inverse_real, f64, 0.0, 1.0, |z: f64| z.abs());
gauss_jordan!(
    inverse_complex,
    faer::c64,
    faer::c64::new(0.0, 0.0),
    faer::c64::new(1.0, 0.0),
    |z: faer::c64| z.norm()
);

fn mat_norm1(a: MatRef<'_, f64>) -> f64 {
    (0..a.ncols())
        .map(|j| a.col(j).iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

fn mat_norm1_c(a: MatRef<'_, faer::c64>) -> f64 {
    (0..a.ncols())
        .map(|j| a.col(j).iter().map(|z| z.norm()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// `out = A x` for a column-major `out.len() x x.len()` matrix: column axpys, which
/// vectorise.
fn gemv(a: &[f64], x: &[f64], out: &mut [f64]) {
    let rows = out.len();
    out.fill(0.0);
    for (col, &xj) in a.chunks_exact(rows).zip(x) {
        if xj != 0.0 {
            for (o, &v) in out.iter_mut().zip(col) {
                *o += v * xj;
            }
        }
    }
}
/// `sum a_i b_i` with four independent accumulators.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// `out = A^T x` for a column-major square `A`: one dot product per column.
fn gemv_t(a: &[f64], x: &[f64], out: &mut [f64]) {
    for (o, col) in out.iter_mut().zip(a.chunks_exact(x.len())) {
        *o = col.iter().zip(x).map(|(p, q)| p * q).sum();
    }
}

/// The induced 1-norm (largest column sum) of a column-major `n x n` matrix.
fn norm1(a: &[f64], n: usize) -> f64 {
    a.chunks_exact(n)
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// `x <- exp(t M) x` by `s = ceil(t ||M||_1)` substeps of an 18-term Taylor series.
/// With `transpose`, `exp(t M^T) x` (the same series with `M^T`).
fn taylor(
    m: &[f64],
    norm1: f64,
    t: f64,
    transpose: bool,
    x: &mut [f64],
    acc: &mut [f64],
    term: &mut [f64],
) {
    let s = (t * norm1).ceil().max(1.0) as usize;
    let h = t / s as f64;
    for _ in 0..s {
        acc.copy_from_slice(x);
        term.copy_from_slice(x);
        for k in 1..=TAYLOR_TERMS {
            // x doubles as the scratch for M term.
            if transpose {
                gemv_t(m, term, x);
            } else {
                gemv(m, term, x);
            }
            let f = h / k as f64;
            for ((tv, &xv), av) in term.iter_mut().zip(x.iter()).zip(acc.iter_mut()) {
                *tv = xv * f;
                *av += *tv;
            }
        }
        x.copy_from_slice(acc);
    }
}

/// Real coordinates of a Hermitian `rho` (row-major, `d x d`): `x[i d + j] = Re rho_ij`
/// for `i <= j` and `Im rho_ij` for `i > j`. `conjugate` uses `conj(rho)` instead.
fn to_coordinates(rho: &[C64], d: usize, conjugate: bool, x: &mut [f64]) {
    let sign = if conjugate { -1.0 } else { 1.0 };
    for i in 0..d {
        let (row, xr) = (&rho[i * d..(i + 1) * d], &mut x[i * d..(i + 1) * d]);
        for j in 0..i {
            xr[j] = sign * row[j].im;
        }
        for j in i..d {
            xr[j] = row[j].re;
        }
    }
}

/// The inverse of [`to_coordinates`]: an exactly Hermitian `rho`.
fn from_coordinates(x: &[f64], d: usize, conjugate: bool, rho: &mut [C64]) {
    let sign = if conjugate { -1.0 } else { 1.0 };
    for i in 0..d {
        rho[i * d + i] = C64::new(x[i * d + i], 0.0);
        for j in 0..i {
            // i > j: Re from the upper entry (j, i), Im stored at (i, j).
            let re = x[j * d + i];
            let im = sign * x[i * d + j];
            rho[i * d + j] = C64::new(re, im);
            rho[j * d + i] = C64::new(re, -im);
        }
    }
}

/// The real generator `M` (column-major `D x D`, `D = 4^N`) of
/// `d rho/dt = -i [s H, rho] + D(rho)` in the coordinates of [`to_coordinates`].
///
/// Column `(p, q)` is the coordinate vector of `L(B)` for the basis matrix `B` of that
/// coordinate: `|p><p|`, `|p><q| + |q><p|` (`p < q`, the real part) or
/// `i |q><p| - i |p><q|` (position `(q, p)`, the imaginary part). With
/// `Y = L(|p><q|)` (and `L(|q><p|) = Y^dagger`, `L` preserving Hermiticity) these are
/// `Y`, `Y + Y^dagger` and `-i (Y - Y^dagger)`.
fn generator(n_qubits: usize, h: &[C64], s: f64, rates: &[QubitRates]) -> Vec<f64> {
    let d = 1usize << n_qubits;
    let sdim = d * d;
    let mut m = vec![0.0; sdim * sdim];
    let mut y = vec![C64::new(0.0, 0.0); sdim];
    let bit = |q: usize| 1usize << (n_qubits - 1 - q);
    for p in 0..d {
        for q in p..d {
            // Y = -i s (H |p><q| - |p><q| H) + D(|p><q|).
            for a in 0..d {
                // Column q: -i s H_ap.
                y[a * d + q] += C64::new(0.0, -s) * h[a * d + p];
                // Row p: +i s H_qb.
                y[p * d + a] += C64::new(0.0, s) * h[q * d + a];
            }
            let mut decay = 0.0;
            for (j, r) in rates.iter().enumerate() {
                let b = bit(j);
                let (bp, bq) = (p & b != 0, q & b != 0);
                decay += 0.5 * r.gamma_1 * (bp as u8 + bq as u8) as f64;
                if bp != bq {
                    decay += r.gamma_phi;
                }
                if bp && bq && r.gamma_1 != 0.0 {
                    y[(p ^ b) * d + (q ^ b)] += C64::new(r.gamma_1, 0.0);
                }
            }
            y[p * d + q] -= C64::new(decay, 0.0);
            if p == q {
                write_column(&mut m[(p * d + p) * sdim..][..sdim], d, |a, b| y[a * d + b]);
            } else {
                write_column(&mut m[(p * d + q) * sdim..][..sdim], d, |a, b| {
                    y[a * d + b] + y[b * d + a].conj()
                });
                write_column(&mut m[(q * d + p) * sdim..][..sdim], d, |a, b| {
                    (y[a * d + b] - y[b * d + a].conj()) * C64::new(0.0, -1.0)
                });
            }
            // Reset the touched entries of Y for the next pair.
            for a in 0..d {
                y[a * d + q] = C64::new(0.0, 0.0);
                y[p * d + a] = C64::new(0.0, 0.0);
            }
            for j in 0..rates.len() {
                let b = bit(j);
                if p & b != 0 && q & b != 0 {
                    y[(p ^ b) * d + (q ^ b)] = C64::new(0.0, 0.0);
                }
            }
        }
    }
    m
}

/// Writes the coordinates of the Hermitian `Z` (entries from `z(a, b)`) into `col`.
fn write_column(col: &mut [f64], d: usize, z: impl Fn(usize, usize) -> C64) {
    for a in 0..d {
        for b in 0..d {
            let v = z(a, b);
            col[a * d + b] = if a <= b { v.re } else { v.im };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decoherence::CoherenceTimes;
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
