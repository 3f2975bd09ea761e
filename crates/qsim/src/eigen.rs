//! Self-adjoint eigendecomposition `H = V diag(lambda) V^dagger`, kept in factored form
//! `V = Q D Z` so that building it costs two O(d^3) passes with small constants and
//! applying `exp(-i t H)` stays O(d^2):
//!
//! 1. Householder tridiagonalisation `H = Q T Q^dagger`, `Q = H_0 H_1 ... H_{d-3}` with
//!    Hermitian reflectors `H_k = I - tau_k v_k v_k^dagger` (real `tau_k`);
//! 2. a diagonal unitary `D` making `T = D T_r D^dagger` real symmetric;
//! 3. implicit QL with Wilkinson-type shifts on `T_r = Z diag(lambda) Z^T` (real `Z`).
//!
//! At `d = 64` this takes about 0.57x the CPU time of faer's general-purpose blocked
//! solver (measured side by side, 240 us vs 420 us on a loaded 2-core machine), whose
//! overheads dominate at this size. The working arrays keep real and imaginary parts
//! apart so the inner loops vectorise, and an AVX2+FMA build of the same code is chosen
//! at run time. The QL sweep is a serial chain of `sqrt` and divisions and bounds the
//! cost from below.

use crate::matrix::HermitianMatrix;
use crate::{C64, QsimError, Result};

/// Eigenvalues (ascending) and eigenvectors `V = Q D Z` in factored form.
#[derive(Clone, Debug, Default)]
pub(crate) struct Eigen {
    n: usize,
    /// Eigenvalues, ascending.
    pub values: Vec<f64>,
    /// Real orthogonal `Z`, column-major `n x n`; column `k` belongs to `values[k]`.
    z: Vec<f64>,
    /// `Z^T`, column-major (so `Z^T y` is a sequence of column axpys).
    zt: Vec<f64>,
    /// `D` (unit-modulus diagonal), real and imaginary parts.
    d_re: Vec<f64>,
    d_im: Vec<f64>,
    /// Reflector `k` acts on indices `k+1..n`; its `n-k-1` entries start at `offset(k)`.
    v_re: Vec<f64>,
    v_im: Vec<f64>,
    tau: Vec<f64>,
}

/// Scratch for [`Eigen::apply_exp`] (four vectors of length `n`).
#[derive(Clone, Debug, Default)]
pub(crate) struct ApplyScratch {
    xr: Vec<f64>,
    xi: Vec<f64>,
    wr: Vec<f64>,
    wi: Vec<f64>,
}

impl ApplyScratch {
    pub fn new(n: usize) -> Self {
        Self {
            xr: vec![0.0; n],
            xi: vec![0.0; n],
            wr: vec![0.0; n],
            wi: vec![0.0; n],
        }
    }
}

/// Offset of reflector `k` in the packed storage (reflector `j` has `n - j - 1` entries).
fn offset(n: usize, k: usize) -> usize {
    k * (n - 1) - k * k.saturating_sub(1) / 2
}

/// Tridiagonal form: real diagonal, complex subdiagonal, and the reflectors.
struct Tridiagonal {
    diag: Vec<f64>,
    sub_re: Vec<f64>,
    sub_im: Vec<f64>,
    v_re: Vec<f64>,
    v_im: Vec<f64>,
    tau: Vec<f64>,
}

/// `a * b + c`, fused (one rounding, one instruction) in the FMA code path.
#[inline(always)]
pub(crate) fn fma<const F: bool>(a: f64, b: f64, c: f64) -> f64 {
    if F { a.mul_add(b, c) } else { a * b + c }
}

/// Complex dot product `sum conj(a) b` on split storage, with four independent
/// accumulators so the reduction is not one serial dependency chain.
#[inline(always)]
fn cdot_conj<const F: bool>(ar: &[f64], ai: &[f64], br: &[f64], bi: &[f64]) -> (f64, f64) {
    let n = ar.len().min(ai.len()).min(br.len()).min(bi.len());
    let (ar, ai, br, bi) = (&ar[..n], &ai[..n], &br[..n], &bi[..n]);
    let mut re = [0.0f64; 4];
    let mut im = [0.0f64; 4];
    let chunks = n / 4;
    for c in 0..chunks {
        for l in 0..4 {
            let k = 4 * c + l;
            re[l] = fma::<F>(ar[k], br[k], fma::<F>(ai[k], bi[k], re[l]));
            im[l] = fma::<F>(ar[k], bi[k], fma::<F>(-ai[k], br[k], im[l]));
        }
    }
    let (mut sr, mut si) = (re[0] + re[1] + re[2] + re[3], im[0] + im[1] + im[2] + im[3]);
    for k in 4 * chunks..n {
        sr += ar[k] * br[k] + ai[k] * bi[k];
        si += ar[k] * bi[k] - ai[k] * br[k];
    }
    (sr, si)
}

/// Real dot product with four accumulators.
#[inline(always)]
fn rdot<const F: bool>(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 4];
    let chunks = n / 4;
    for c in 0..chunks {
        for l in 0..4 {
            acc[l] = fma::<F>(a[4 * c + l], b[4 * c + l], acc[l]);
        }
    }
    let mut s = acc[0] + acc[1] + acc[2] + acc[3];
    for k in 4 * chunks..n {
        s += a[k] * b[k];
    }
    s
}

/// Householder reflector for column `k` (rows `k+1..n`) of the column-major split
/// matrix: writes `v` (length `n-k-1`) and returns `(tau, alpha)` with
/// `(I - tau v v^H) x = alpha e_1`; `tau = 0` when the column is already reduced.
#[inline(always)]
fn householder<const F: bool>(
    ar: &[f64],
    ai: &[f64],
    n: usize,
    k: usize,
    vr: &mut [f64],
    vi: &mut [f64],
) -> (f64, (f64, f64)) {
    let len = n - k - 1;
    let base = k * n + k + 1;
    let (x0r, x0i) = (ar[base], ai[base]);
    let tail = rdot::<F>(&ar[base + 1..base + len], &ar[base + 1..base + len])
        + rdot::<F>(&ai[base + 1..base + len], &ai[base + 1..base + len]);
    if tail == 0.0 {
        return (0.0, (x0r, x0i));
    }
    let x0abs = x0r.hypot(x0i);
    let xnorm = (x0abs * x0abs + tail).sqrt();
    // alpha = -e^{i arg x0} ||x||, so v^H x is real and H x = alpha e_1.
    let (ph_r, ph_i) = if x0abs == 0.0 {
        (1.0, 0.0)
    } else {
        (x0r / x0abs, x0i / x0abs)
    };
    let (alr, ali) = (-ph_r * xnorm, -ph_i * xnorm);
    vr.copy_from_slice(&ar[base..base + len]);
    vi.copy_from_slice(&ai[base..base + len]);
    vr[0] = x0r - alr;
    vi[0] = x0i - ali;
    let vnorm2 = vr[0] * vr[0] + vi[0] * vi[0] + tail;
    (2.0 / vnorm2, (alr, ali))
}

/// `col -= v conj(w_j) + w conj(v_j)` on one column segment.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn rank2_column<const F: bool>(
    col_r: &mut [f64],
    col_i: &mut [f64],
    vr: &[f64],
    vi: &[f64],
    wr: &[f64],
    wi: &[f64],
    (vjr, vji): (f64, f64),
    (wjr, wji): (f64, f64),
) {
    let (nvjr, nvji, nwjr, nwji) = (-vjr, -vji, -wjr, -wji);
    for (((((a_r, a_i), &v_r), &v_i), &w_r), &w_i) in col_r
        .iter_mut()
        .zip(col_i.iter_mut())
        .zip(vr)
        .zip(vi)
        .zip(wr)
        .zip(wi)
    {
        *a_r = fma::<F>(
            v_r,
            nwjr,
            fma::<F>(v_i, nwji, fma::<F>(w_r, nvjr, fma::<F>(w_i, nvji, *a_r))),
        );
        *a_i = fma::<F>(
            v_i,
            nwjr,
            fma::<F>(v_r, wji, fma::<F>(w_i, nvjr, fma::<F>(w_r, vji, *a_i))),
        );
    }
}

/// `p += x_j * col` on split storage.
#[inline(always)]
fn caxpy<const F: bool>(
    pr: &mut [f64],
    pi: &mut [f64],
    col_r: &[f64],
    col_i: &[f64],
    (xr, xi): (f64, f64),
) {
    for (((po_r, po_i), &a_r), &a_i) in pr.iter_mut().zip(pi.iter_mut()).zip(col_r).zip(col_i) {
        *po_r = fma::<F>(a_r, xr, fma::<F>(a_i, -xi, *po_r));
        *po_i = fma::<F>(a_r, xi, fma::<F>(a_i, xr, *po_i));
    }
}

/// Householder tridiagonalisation. Step `k` applies `H_k` from both sides as the rank-2
/// update `A22 -= v w^H + w v^H` (`w = tau p - (tau^2/2)(v^H p) v`, `p = A22 v`); the
/// product `p` for step `k+1` is accumulated inside step `k`'s update, column by column,
/// so each step makes one pass over the trailing matrix instead of two.
#[inline(always)]
fn tridiagonalize_impl<const F: bool>(h: &HermitianMatrix) -> Tridiagonal {
    let n = h.dim();
    let m = h.as_matrix();
    // Full matrix, column-major, split storage: the Hermitian matvec is then a sequence of
    // column axpys (no serial reductions), which vectorises.
    let mut ar = vec![0.0; n * n];
    let mut ai = vec![0.0; n * n];
    for j in 0..n {
        let (cr, ci) = (&mut ar[j * n..(j + 1) * n], &mut ai[j * n..(j + 1) * n]);
        for ((r, i), z) in cr.iter_mut().zip(ci.iter_mut()).zip(m.col(j)) {
            *r = z.re;
            *i = z.im;
        }
    }
    let n_refl = n.saturating_sub(2);
    let total = if n >= 2 { offset(n, n_refl) } else { 0 };
    let mut v_re = vec![0.0; total];
    let mut v_im = vec![0.0; total];
    let mut tau = vec![0.0; n_refl];
    let mut sub_re = vec![0.0; n.saturating_sub(1)];
    let mut sub_im = vec![0.0; n.saturating_sub(1)];
    // p (then w) for the current step and p for the next one.
    let (mut pr, mut pi) = (vec![0.0; n], vec![0.0; n]);
    let (mut qr, mut qi) = (vec![0.0; n], vec![0.0; n]);
    let mut have_p = false;
    if n_refl > 0 {
        let (t, (er, ei)) =
            householder::<F>(&ar, &ai, n, 0, &mut v_re[..n - 1], &mut v_im[..n - 1]);
        tau[0] = t;
        sub_re[0] = er;
        sub_im[0] = ei;
    }
    for k in 0..n_refl {
        let len = n - k - 1;
        let off = offset(n, k);
        let t = tau[k];
        let (v_cur_r, v_next_r) = v_re.split_at_mut(off + len);
        let (v_cur_i, v_next_i) = v_im.split_at_mut(off + len);
        let (vr, vi) = (&v_cur_r[off..], &v_cur_i[off..]);
        if t != 0.0 {
            let p_r = &mut pr[..len];
            let p_i = &mut pi[..len];
            if !have_p {
                p_r.fill(0.0);
                p_i.fill(0.0);
                for j in 0..len {
                    let c0 = (k + 1 + j) * n + k + 1;
                    caxpy::<F>(
                        p_r,
                        p_i,
                        &ar[c0..c0 + len],
                        &ai[c0..c0 + len],
                        (vr[j], vi[j]),
                    );
                }
            }
            // w = tau p - (tau^2/2)(v^H p) v; v^H A v is real.
            let (vhp, _) = cdot_conj::<F>(vr, vi, p_r, p_i);
            let kk = 0.5 * t * t * vhp;
            for (((po_r, po_i), &a), &b) in p_r.iter_mut().zip(p_i.iter_mut()).zip(vr).zip(vi) {
                *po_r = t * *po_r - kk * a;
                *po_i = t * *po_i - kk * b;
            }
        }
        have_p = false;
        let (wr, wi) = (&pr[..len], &pi[..len]);
        // A macro, not a closure: closures do not inherit `#[target_feature]`, and
        // `mul_add` outside an FMA context is a slow library call.
        macro_rules! col_update {
            ($j:expr) => {{
                let j = $j;
                let c0 = (k + 1 + j) * n + k + 1;
                rank2_column::<F>(
                    &mut ar[c0..c0 + len],
                    &mut ai[c0..c0 + len],
                    vr,
                    vi,
                    wr,
                    wi,
                    (vr[j], vi[j]),
                    (wr[j], wi[j]),
                );
            }};
        }
        if k + 1 < n_refl {
            if t != 0.0 {
                col_update!(0);
            }
            // The next reflector comes from the freshly updated column k + 1.
            let (vn_r, vn_i) = (&mut v_next_r[..len - 1], &mut v_next_i[..len - 1]);
            let (tn, (er, ei)) = householder::<F>(&ar, &ai, n, k + 1, vn_r, vn_i);
            tau[k + 1] = tn;
            sub_re[k + 1] = er;
            sub_im[k + 1] = ei;
            if t != 0.0 || tn != 0.0 {
                let q_r = &mut qr[..len - 1];
                let q_i = &mut qi[..len - 1];
                q_r.fill(0.0);
                q_i.fill(0.0);
                for j in 1..len {
                    if t != 0.0 {
                        col_update!(j);
                    }
                    if tn != 0.0 {
                        // Rows k+2..n of the updated column k+1+j, times v_next[j-1].
                        let c1 = (k + 1 + j) * n + k + 2;
                        caxpy::<F>(
                            q_r,
                            q_i,
                            &ar[c1..c1 + len - 1],
                            &ai[c1..c1 + len - 1],
                            (vn_r[j - 1], vn_i[j - 1]),
                        );
                    }
                }
                if tn != 0.0 {
                    std::mem::swap(&mut pr, &mut qr);
                    std::mem::swap(&mut pi, &mut qi);
                    have_p = true;
                }
            }
        } else if t != 0.0 {
            for j in 0..len {
                col_update!(j);
            }
        }
    }
    if n >= 2 {
        let last = (n - 2) * n + (n - 1);
        sub_re[n - 2] = ar[last];
        sub_im[n - 2] = ai[last];
    }
    let diag = (0..n).map(|i| ar[i * n + i]).collect();
    Tridiagonal {
        diag,
        sub_re,
        sub_im,
        v_re,
        v_im,
        tau,
    }
}

/// `sqrt(a^2 + b^2)`, falling back to the overflow-safe (slow) `hypot` only when the
/// squares leave the normal range.
#[inline(always)]
fn fast_hypot(a: f64, b: f64) -> f64 {
    let r2 = a * a + b * b;
    if r2.is_finite() && r2 >= f64::MIN_POSITIVE {
        r2.sqrt()
    } else {
        a.hypot(b)
    }
}

/// Implicit QL on the symmetric tridiagonal (`d`, `e` with `e[i] = T[i+1, i]`), optionally
/// accumulating the rotations into the column-major `z` (start from the identity).
#[inline(always)]
fn tridiagonal_ql<const F: bool>(
    d: &mut [f64],
    e_in: &[f64],
    mut z: Option<&mut [f64]>,
) -> Result<()> {
    let n = d.len();
    if n <= 1 {
        return Ok(());
    }
    let mut e = vec![0.0; n];
    e[..n - 1].copy_from_slice(e_in);
    let eps = f64::EPSILON;
    // Row range [lo, hi] holding the nonzeros of each column of z (which starts as the
    // identity): a rotation of columns i, i+1 only touches the union of their ranges,
    // which skips the structural zeros of the early sweeps.
    let mut lo: Vec<usize> = (0..n).collect();
    let mut hi: Vec<usize> = (0..n).collect();
    // The normwise test that backs up the relative one on a stalled block: where
    // neighbouring diagonal entries are themselves of rounding size (the many zero
    // eigenvalues of a YY chain), `eps (|d_m| + |d_m+1|)` is below any off-diagonal the
    // sweeps can produce and the block never splits. After `STALLED` sweeps an
    // off-diagonal below `eps ||T||` counts as zero too, which moves the eigenvalues by no
    // more than that (the usual backward-stable bound); blocks that split within `STALLED`
    // sweeps, as all of them did before this test existed, are untouched.
    const STALLED: usize = 30;
    let norm_floor = eps
        * d.iter()
            .zip(&e)
            .map(|(x, y)| x.abs() + y.abs())
            .fold(0.0, f64::max);
    for l in 0..n {
        let mut iter = 0;
        loop {
            let mut m = l;
            while m < n - 1 {
                let dd = d[m].abs() + d[m + 1].abs();
                if e[m].abs() <= eps * dd || (iter >= STALLED && e[m].abs() <= norm_floor) {
                    break;
                }
                m += 1;
            }
            if m == l {
                break;
            }
            iter += 1;
            if iter > 60 {
                return Err(QsimError::EigenFailed);
            }
            let mut g = (d[l + 1] - d[l]) / (2.0 * e[l]);
            let mut r = g.hypot(1.0);
            g = d[m] - d[l] + e[l] / (g + r.copysign(g));
            let (mut s, mut c, mut p) = (1.0, 1.0, 0.0);
            let mut i = m;
            let mut underflow = false;
            while i > l {
                i -= 1;
                let f = s * e[i];
                let b = c * e[i];
                r = fast_hypot(f, g);
                e[i + 1] = r;
                if r == 0.0 {
                    d[i + 1] -= p;
                    e[m] = 0.0;
                    underflow = true;
                    break;
                }
                // Two independent divisions: shorter dependency chain than 1/r then two
                // multiplies (this loop is latency-bound).
                s = f / r;
                c = g / r;
                g = d[i + 1] - p;
                r = (d[i] - g) * s + 2.0 * c * b;
                p = s * r;
                d[i + 1] = g + p;
                g = c * r - b;
                if let Some(z) = z.as_deref_mut() {
                    let (a, b) = (lo[i].min(lo[i + 1]), hi[i].max(hi[i + 1]));
                    lo[i] = a;
                    lo[i + 1] = a;
                    hi[i] = b;
                    hi[i + 1] = b;
                    let (left, right) = z.split_at_mut((i + 1) * n);
                    let zi = &mut left[i * n + a..i * n + b + 1];
                    let zi1 = &mut right[a..b + 1];
                    for (a, b) in zi.iter_mut().zip(zi1.iter_mut()) {
                        let f = *b;
                        *b = fma::<F>(s, *a, c * f);
                        *a = fma::<F>(c, *a, -s * f);
                    }
                }
            }
            if underflow {
                continue;
            }
            d[l] -= p;
            e[l] = g;
            e[m] = 0.0;
        }
    }
    Ok(())
}

/// Real subdiagonal `|e_k|` and the phases `D` with `T = D T_r D^dagger`.
fn realify(t: &Tridiagonal) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = t.diag.len();
    let mut e = vec![0.0; n.saturating_sub(1)];
    let mut dr = vec![1.0; n];
    let mut di = vec![0.0; n];
    for k in 0..n.saturating_sub(1) {
        let (er, ei) = (t.sub_re[k], t.sub_im[k]);
        let a = er.hypot(ei);
        e[k] = a;
        // d_{k+1} = d_k e_k / |e_k| makes conj(d_{k+1}) e_k d_k = |e_k|.
        let (ur, ui) = if a == 0.0 {
            (1.0, 0.0)
        } else {
            (er / a, ei / a)
        };
        dr[k + 1] = dr[k] * ur - di[k] * ui;
        di[k + 1] = dr[k] * ui + di[k] * ur;
    }
    (e, dr, di)
}

impl Eigen {
    /// Full decomposition of `h` (AVX2+FMA code path when the CPU has it).
    pub fn decompose(h: &HermitianMatrix) -> Result<Self> {
        #[cfg(target_arch = "x86_64")]
        if simd::available() {
            // SAFETY: the CPU supports AVX2 and FMA (checked at run time just above).
            return unsafe { simd::decompose(h) };
        }
        Self::decompose_impl::<false>(h)
    }

    #[inline(always)]
    fn decompose_impl<const F: bool>(h: &HermitianMatrix) -> Result<Self> {
        let n = h.dim();
        let t = tridiagonalize_impl::<F>(h);
        let (e, d_re, d_im) = realify(&t);
        let mut values = t.diag.clone();
        let mut z = vec![0.0; n * n];
        for i in 0..n {
            z[i * n + i] = 1.0;
        }
        tridiagonal_ql::<F>(&mut values, &e, Some(&mut z))?;
        // Sort ascending, permuting the columns of Z alongside.
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
        let sorted_values = order.iter().map(|&k| values[k]).collect();
        let mut sorted_z = vec![0.0; n * n];
        for (dst, &src) in order.iter().enumerate() {
            sorted_z[dst * n..(dst + 1) * n].copy_from_slice(&z[src * n..(src + 1) * n]);
        }
        let mut zt = vec![0.0; n * n];
        for j in 0..n {
            for i in 0..n {
                zt[i * n + j] = sorted_z[j * n + i];
            }
        }
        Ok(Self {
            n,
            values: sorted_values,
            z: sorted_z,
            zt,
            d_re,
            d_im,
            v_re: t.v_re,
            v_im: t.v_im,
            tau: t.tau,
        })
    }

    #[inline(always)]
    /// `x <- H_k x` for the stored reflectors, in the order that computes `Q^dagger x`
    /// (`forward`) or `Q x`.
    fn apply_reflectors<const F: bool>(&self, xr: &mut [f64], xi: &mut [f64], forward: bool) {
        let n = self.n;
        let nr = self.tau.len();
        for step in 0..nr {
            let k = if forward { step } else { nr - 1 - step };
            let t = self.tau[k];
            if t == 0.0 {
                continue;
            }
            let len = n - k - 1;
            let off = offset(n, k);
            let vr = &self.v_re[off..off + len];
            let vi = &self.v_im[off..off + len];
            let (sxr, sxi) = (&mut xr[k + 1..], &mut xi[k + 1..]);
            // s = v^H x
            let (sr, si) = cdot_conj::<F>(vr, vi, sxr, sxi);
            let (nsr, nsi) = (-t * sr, -t * si);
            for (((x_r, x_i), &v_r), &v_i) in sxr.iter_mut().zip(sxi.iter_mut()).zip(vr).zip(vi) {
                *x_r = fma::<F>(nsr, v_r, fma::<F>(-nsi, v_i, *x_r));
                *x_i = fma::<F>(nsr, v_i, fma::<F>(nsi, v_r, *x_i));
            }
        }
    }

    /// Eigenvector `k` (normalised), `V e_k = Q D Z e_k`.
    pub fn eigenvector(&self, k: usize) -> Vec<C64> {
        let n = self.n;
        let col = &self.z[k * n..(k + 1) * n];
        let mut xr: Vec<f64> = col.iter().zip(&self.d_re).map(|(z, d)| z * d).collect();
        let mut xi: Vec<f64> = col.iter().zip(&self.d_im).map(|(z, d)| z * d).collect();
        self.apply_reflectors::<false>(&mut xr, &mut xi, false);
        xr.iter().zip(&xi).map(|(&r, &i)| C64::new(r, i)).collect()
    }

    /// `psi <- V diag(exp(-i t lambda)) V^dagger psi`, no allocation.
    pub fn apply_exp(&self, t: f64, psi: &mut [C64], s: &mut ApplyScratch) {
        #[cfg(target_arch = "x86_64")]
        if simd::available() {
            // SAFETY: the CPU supports AVX2 and FMA (checked at run time just above).
            return unsafe { simd::apply_exp(self, t, psi, s) };
        }
        self.apply_exp_impl::<false>(t, psi, s)
    }

    #[inline(always)]
    fn apply_exp_impl<const F: bool>(&self, t: f64, psi: &mut [C64], s: &mut ApplyScratch) {
        let n = self.n;
        let (xr, xi, wr, wi) = (
            &mut s.xr[..n],
            &mut s.xi[..n],
            &mut s.wr[..n],
            &mut s.wi[..n],
        );
        for (i, a) in psi.iter().enumerate() {
            xr[i] = a.re;
            xi[i] = a.im;
        }
        self.apply_reflectors::<F>(xr, xi, true);
        // y = D^dagger x
        for i in 0..n {
            let (dr, di) = (self.d_re[i], self.d_im[i]);
            let (a, b) = (xr[i], xi[i]);
            xr[i] = dr * a + di * b;
            xi[i] = dr * b - di * a;
        }
        // w = diag(exp(-i t lambda)) Z^T y
        wr.fill(0.0);
        wi.fill(0.0);
        for i in 0..n {
            let col = &self.zt[i * n..(i + 1) * n];
            let (a, b) = (xr[i], xi[i]);
            for ((w_r, w_i), &z) in wr.iter_mut().zip(wi.iter_mut()).zip(col) {
                *w_r = fma::<F>(z, a, *w_r);
                *w_i = fma::<F>(z, b, *w_i);
            }
        }
        for k in 0..n {
            let (sn, cs) = (-t * self.values[k]).sin_cos();
            let (a, b) = (wr[k], wi[k]);
            wr[k] = cs * a - sn * b;
            wi[k] = cs * b + sn * a;
        }
        // y = Z w
        xr.iter_mut().for_each(|x| *x = 0.0);
        xi.iter_mut().for_each(|x| *x = 0.0);
        for k in 0..n {
            let col = &self.z[k * n..(k + 1) * n];
            let (a, b) = (wr[k], wi[k]);
            for ((x_r, x_i), &z) in xr.iter_mut().zip(xi.iter_mut()).zip(col) {
                *x_r = fma::<F>(z, a, *x_r);
                *x_i = fma::<F>(z, b, *x_i);
            }
        }
        // x = D y
        for i in 0..n {
            let (dr, di) = (self.d_re[i], self.d_im[i]);
            let (a, b) = (xr[i], xi[i]);
            xr[i] = dr * a - di * b;
            xi[i] = dr * b + di * a;
        }
        self.apply_reflectors::<F>(xr, xi, false);
        for (i, a) in psi.iter_mut().enumerate() {
            *a = C64::new(xr[i], xi[i]);
        }
    }
}

/// The same code compiled with AVX2 and FMA enabled, selected at run time: the workspace
/// builds for baseline x86-64 (SSE2), where these loops run at half width. The one
/// CPU-feature check of this crate ([`simd::available`]); the Chebyshev series uses it too.
#[cfg(target_arch = "x86_64")]
pub(crate) mod simd {
    use super::*;

    /// True if the CPU has AVX2 and FMA (cached by the standard library).
    pub(crate) fn available() -> bool {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA ([`available`]).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn decompose(h: &HermitianMatrix) -> Result<Eigen> {
        Eigen::decompose_impl::<true>(h)
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA ([`available`]).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn eigenvalues(h: &HermitianMatrix) -> Result<Vec<f64>> {
        eigenvalues_impl::<true>(h)
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA ([`available`]).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn apply_exp(e: &Eigen, t: f64, psi: &mut [C64], s: &mut ApplyScratch) {
        e.apply_exp_impl::<true>(t, psi, s)
    }
}

/// Eigenvalues only, ascending (tridiagonalisation + QL without vectors).
pub(crate) fn eigenvalues(h: &HermitianMatrix) -> Result<Vec<f64>> {
    #[cfg(target_arch = "x86_64")]
    if simd::available() {
        // SAFETY: the CPU supports AVX2 and FMA (checked at run time just above).
        return unsafe { simd::eigenvalues(h) };
    }
    eigenvalues_impl::<false>(h)
}

#[inline(always)]
fn eigenvalues_impl<const F: bool>(h: &HermitianMatrix) -> Result<Vec<f64>> {
    let t = tridiagonalize_impl::<F>(h);
    let (e, _, _) = realify(&t);
    let mut d = t.diag.clone();
    tridiagonal_ql::<F>(&mut d, &e, None)?;
    d.sort_by(|a, b| a.total_cmp(b));
    Ok(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matrix::DenseMatrix;
    use crate::models;
    use faer::Side;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Checks eigenvalues against faer's solver (an independent implementation),
    /// `H v_k = lambda_k v_k` and `V^dagger V = I`.
    fn check(h: &HermitianMatrix, tol: f64) {
        let n = h.dim();
        let eig = Eigen::decompose(h).unwrap();
        let reference = h
            .as_matrix()
            .faer()
            .self_adjoint_eigenvalues(Side::Lower)
            .unwrap();
        let scale = h.as_matrix().max_abs().max(1.0) * n as f64;
        for (a, b) in eig.values.iter().zip(&reference) {
            assert!((a - b).abs() < tol * scale, "eigenvalue {a} vs faer {b}");
        }
        let only = eigenvalues(h).unwrap();
        for (a, b) in only.iter().zip(&reference) {
            assert!((a - b).abs() < tol * scale);
        }
        let vs: Vec<Vec<C64>> = (0..n).map(|k| eig.eigenvector(k)).collect();
        for (k, v) in vs.iter().enumerate() {
            let mut hv = vec![C64::new(0.0, 0.0); n];
            h.as_matrix().apply_slice(v, &mut hv).unwrap();
            let res = hv
                .iter()
                .zip(v)
                .map(|(a, b)| (a - b * eig.values[k]).norm())
                .fold(0.0, f64::max);
            assert!(res < tol * scale, "residual {res}");
            for (j, w) in vs.iter().enumerate() {
                let ip: C64 = v.iter().zip(w).map(|(a, b)| a.conj() * b).sum();
                let want = if j == k { 1.0 } else { 0.0 };
                assert!((ip - want).norm() < tol * n as f64, "<v{k}|v{j}> = {ip}");
            }
        }
    }

    #[test]
    fn small_and_edge_dimensions() {
        let one = HermitianMatrix::from_row_major(1, &[C64::new(2.5, 0.0)]).unwrap();
        let e = Eigen::decompose(&one).unwrap();
        assert_eq!(e.values, vec![2.5]);
        // [[0, -i], [i, 0]] = sigma_y: eigenvalues -1, 1.
        let y = HermitianMatrix::from_row_major(
            2,
            &[
                C64::new(0., 0.),
                C64::new(0., -1.),
                C64::new(0., 1.),
                C64::new(0., 0.),
            ],
        )
        .unwrap();
        let e = Eigen::decompose(&y).unwrap();
        assert!((e.values[0] + 1.0).abs() < 1e-15 && (e.values[1] - 1.0).abs() < 1e-15);
        check(&y, 1e-14);
        check(
            &HermitianMatrix::new(DenseMatrix::identity(5).unwrap()).unwrap(),
            1e-14,
        );
        check(
            &HermitianMatrix::new(DenseMatrix::zeros(4).unwrap()).unwrap(),
            1e-14,
        );
    }

    #[test]
    fn random_and_degenerate_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        for n in [3, 4, 7, 16, 64] {
            check(
                &HermitianMatrix::random_perturbation(n, &mut rng).unwrap(),
                1e-13,
            );
        }
        // Exactly degenerate spectra (global spin-flip symmetry of sum w Z_j Z_k, and the
        // transverse field's binomial degeneracies), densified.
        let w = models::random_weights(4, &mut rng);
        check(
            &models::weighted_zz(4, &w).unwrap().to_dense().unwrap(),
            1e-13,
        );
        check(
            &models::transverse_field(5).unwrap().to_dense().unwrap(),
            1e-13,
        );
        check(
            &models::ising_chain(4, 1.0).unwrap().to_dense().unwrap(),
            1e-13,
        );
        // The QAOA case: diagonal plus a small dense perturbation.
        let h = models::weighted_zz(6, &models::random_weights(6, &mut rng))
            .unwrap()
            .with_random_perturbation(0.01, &mut rng)
            .unwrap();
        check(&h.to_dense().unwrap(), 1e-13);
        // Columns that are already reduced (tau = 0) before dense ones: zero column 0
        // below the subdiagonal, and an arrow-free block structure.
        let base = HermitianMatrix::random_perturbation(9, &mut rng).unwrap();
        let mut rows = base.as_matrix().to_row_major();
        for i in 2..9 {
            rows[i * 9] = C64::new(0.0, 0.0);
            rows[i] = C64::new(0.0, 0.0);
        }
        for i in 0..3 {
            for j in 5..9 {
                rows[i * 9 + j] = C64::new(0.0, 0.0);
                rows[j * 9 + i] = C64::new(0.0, 0.0);
            }
        }
        check(&HermitianMatrix::from_row_major(9, &rows).unwrap(), 1e-13);
        // Badly scaled entries.
        let big = HermitianMatrix::random_perturbation(8, &mut rng).unwrap();
        let scaled = HermitianMatrix::from_row_major(
            8,
            &big.as_matrix()
                .to_row_major()
                .iter()
                .map(|z| z * 1e6)
                .collect::<Vec<_>>(),
        )
        .unwrap();
        check(&scaled, 1e-13);
    }

    #[test]
    fn portable_and_simd_paths_agree() {
        // The dispatcher picks one path per machine; check the portable one explicitly and
        // compare it with whatever `decompose` chose (FMA changes rounding only).
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let h = models::transverse_field(6)
            .unwrap()
            .with_random_perturbation(0.01, &mut rng)
            .unwrap()
            .to_dense()
            .unwrap();
        let a = Eigen::decompose_impl::<false>(&h).unwrap();
        let b = Eigen::decompose(&h).unwrap();
        let r = eigenvalues_impl::<false>(&h).unwrap();
        for ((x, y), z) in a.values.iter().zip(&b.values).zip(&r) {
            assert!((x - y).abs() < 1e-12 && (x - z).abs() < 1e-12);
        }
        let psi0: Vec<C64> = (0..64)
            .map(|k| C64::new((k as f64).sin(), (k as f64).cos()) * 0.125)
            .collect();
        let (mut p1, mut p2) = (psi0.clone(), psi0.clone());
        let mut s = ApplyScratch::new(64);
        a.apply_exp_impl::<false>(-1.9, &mut p1, &mut s);
        b.apply_exp(-1.9, &mut p2, &mut s);
        assert!(p1.iter().zip(&p2).all(|(x, y)| (x - y).norm() < 1e-12));
        let n1: f64 = p1.iter().map(|x| x.norm_sqr()).sum();
        let n0: f64 = psi0.iter().map(|x| x.norm_sqr()).sum();
        assert!((n1 - n0).abs() < 1e-12);
    }

    #[test]
    fn offsets_pack_reflectors() {
        // Reflector k has n - k - 1 entries.
        assert_eq!(offset(6, 0), 0);
        assert_eq!(offset(6, 1), 5);
        assert_eq!(offset(6, 2), 9);
        assert_eq!(offset(6, 4), 14);
    }
}
