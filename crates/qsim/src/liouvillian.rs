//! The Lindblad generator as a real matrix on the coordinates of `rho`, and the ways of
//! exponentiating it ([`Generator`]): eigenmodes, the unitary limit, a Taylor series.

use crate::decoherence::QubitRates;
use crate::eigen::{ApplyScratch, Eigen};
use crate::{C64, Result};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::solvers::DenseSolveCore;
use faer::{Mat, MatRef, Par};

use crate::lindblad::{LindbladKind, MAX_EIGEN_CONDITION, PROBE_TOLERANCE, TAYLOR_TERMS};

/// The eigenmodes of `M` in the form a step uses: real modes (real eigenvalue, real
/// vectors) and complex modes, one per conjugate pair (weight 2 folded into the left
/// vector) or per nearly real eigenvalue of the complex solver (weight 1), so that
/// `exp(t M) x = sum_real v e^{t l} (w.x) + Re sum_complex v e^{t l} (w.x)`.
#[derive(Clone, Debug, Default)]
pub(crate) struct Modes {
    /// Real eigenvalues.
    pub(crate) rl: Vec<f64>,
    /// Their right vectors, `D x Kr` column-major.
    pub(crate) rv: Vec<f64>,
    /// Their left vectors (rows of `V^-1`), `Kr x D` row-major (one mode per row).
    pub(crate) rw: Vec<f64>,
    /// Complex eigenvalues.
    pub(crate) cl: Vec<C64>,
    /// Right vectors, `D x Kc` column-major, real and imaginary parts.
    pub(crate) cv_re: Vec<f64>,
    pub(crate) cv_im: Vec<f64>,
    /// Left vectors times the weight, `Kc x D` row-major.
    pub(crate) cw_re: Vec<f64>,
    pub(crate) cw_im: Vec<f64>,
    pub(crate) condition: f64,
}

/// The prepared exponential of one generator `M` (real, column-major `D x D`).
#[derive(Clone, Debug)]
pub(crate) enum Generator {
    Eigen(Box<Modes>),
    Unitary(Box<Eigen>),
    Taylor { m: Vec<f64>, norm1: f64 },
}

/// Working storage of [`LindbladPropagator::apply`], sized once.
#[derive(Clone, Debug, Default)]
pub(crate) struct Work {
    /// Coordinates, length `D`.
    pub(crate) x: Vec<f64>,
    /// Mode amplitudes (real; complex real and imaginary parts), length `<= D` each.
    pub(crate) yr: Vec<f64>,
    pub(crate) yc_re: Vec<f64>,
    pub(crate) yc_im: Vec<f64>,
    /// Taylor working vectors, length `D`.
    pub(crate) acc: Vec<f64>,
    pub(crate) term: Vec<f64>,
    /// `d x d` complex matrices for the unitary method, and its vector scratch.
    pub(crate) a: Vec<C64>,
    pub(crate) b: Vec<C64>,
    pub(crate) col: Vec<C64>,
    pub(crate) eig: Option<ApplyScratch>,
}

/// Multiplies the off-diagonal coordinates by `f`.
pub(crate) fn weigh(x: &mut [f64], d: usize, f: f64) {
    for i in 0..d {
        for (j, v) in x[i * d..(i + 1) * d].iter_mut().enumerate() {
            if i != j {
                *v *= f;
            }
        }
    }
}

impl Generator {
    pub(crate) fn kind(&self) -> LindbladKind {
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
    pub(crate) fn prepare(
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

/// The eigendecomposition `A = V diag(s) V^-1` of a complex square matrix from faer's
/// complex solver, with unit columns of `V`: `(s, V, V^-1, cond_1(V))`, or `None` when the
/// solver fails, a value is not finite, or `V` is singular or worse conditioned than
/// [`MAX_EIGEN_CONDITION`].
pub(crate) fn complex_eigen(a: MatRef<'_, faer::c64>) -> Option<ComplexEigen> {
    let n = a.nrows();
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
        a,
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
    Some(((0..n).map(|j| s[j]).collect(), u, u_inv, condition))
}

/// `(s, V, V^-1, cond_1(V))` of [`complex_eigen`].
pub(crate) type ComplexEigen = (Vec<faer::c64>, Mat<faer::c64>, Mat<faer::c64>, f64);

pub(crate) fn parallelism(n: usize) -> Par {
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
    pub(crate) fn from_real_evd(m: &[f64], n: usize) -> Option<Self> {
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
    pub(crate) fn from_complex_evd(m: &[f64], n: usize) -> Option<Self> {
        let a = Mat::<faer::c64>::from_fn(n, n, |i, j| faer::c64::new(m[j * n + i], 0.0));
        let (s, u, u_inv, condition) = complex_eigen(a.as_ref())?;
        let scale = s.iter().map(|z| z.norm()).fold(1.0, f64::max);
        let tol = 1e-9 * scale;
        let upper = (0..n).filter(|&j| s[j].im > tol).count();
        let lower = (0..n).filter(|&j| s[j].im < -tol).count();
        let halve = upper == lower;
        let mut modes = Modes {
            condition,
            ..Default::default()
        };
        let mut kept = Vec::new();
        for (j, sj) in s.iter().enumerate() {
            let im = sj.im;
            let weight = if !halve || im.abs() <= tol {
                1.0
            } else if im > 0.0 {
                2.0
            } else {
                continue;
            };
            kept.push((j, weight));
            modes.cl.push(C64::new(sj.re, im));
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
    pub(crate) fn probe(&self, m: &[f64], n: usize) -> bool {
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
    pub(crate) fn project(&self, w: &mut Work) {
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
    pub(crate) fn apply_transposed(&self, t: f64, w: &mut Work) {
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
    pub(crate) fn apply(&self, t: f64, w: &mut Work) {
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
pub(crate) fn unitary_step(eig: &Eigen, a: f64, d: usize, rho: &mut [C64], w: &mut Work) {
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

pub(crate) fn mat_norm1(a: MatRef<'_, f64>) -> f64 {
    (0..a.ncols())
        .map(|j| a.col(j).iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

pub(crate) fn mat_norm1_c(a: MatRef<'_, faer::c64>) -> f64 {
    (0..a.ncols())
        .map(|j| a.col(j).iter().map(|z| z.norm()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// `out = A x` for a column-major `out.len() x x.len()` matrix: column axpys, which
/// vectorise.
pub(crate) fn gemv(a: &[f64], x: &[f64], out: &mut [f64]) {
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
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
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
pub(crate) fn gemv_t(a: &[f64], x: &[f64], out: &mut [f64]) {
    for (o, col) in out.iter_mut().zip(a.chunks_exact(x.len())) {
        *o = col.iter().zip(x).map(|(p, q)| p * q).sum();
    }
}

/// The induced 1-norm (largest column sum) of a column-major `n x n` matrix.
pub(crate) fn norm1(a: &[f64], n: usize) -> f64 {
    a.chunks_exact(n)
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max)
}

/// `x <- exp(t M) x` by `s = ceil(t ||M||_1)` substeps of an 18-term Taylor series.
/// With `transpose`, `exp(t M^T) x` (the same series with `M^T`).
pub(crate) fn taylor(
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
pub(crate) fn to_coordinates(rho: &[C64], d: usize, conjugate: bool, x: &mut [f64]) {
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
pub(crate) fn from_coordinates(x: &[f64], d: usize, conjugate: bool, rho: &mut [C64]) {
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
pub(crate) fn generator(n_qubits: usize, h: &[C64], s: f64, rates: &[QubitRates]) -> Vec<f64> {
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
pub(crate) fn write_column(col: &mut [f64], d: usize, z: impl Fn(usize, usize) -> C64) {
    for a in 0..d {
        for b in 0..d {
            let v = z(a, b);
            col[a * d + b] = if a <= b { v.re } else { v.im };
        }
    }
}
