//! Kernels shared by the fused ops: the direct `gemm` call ([`matmul_into`]), transposes,
//! and the elementwise hot loops (Adam, Polyak, the LSTM cell), which are compiled once for
//! the baseline target and once with AVX2 (and, with the `avx512` feature, AVX-512F)
//! enabled, the best one picked at run time ([`dispatch`]).
//!
//! The elementwise loops use only IEEE additions, multiplications, divisions and square
//! roots, each correctly rounded whatever the vector width, and Rust never contracts
//! `a * b + c` into a fused multiply-add, so every code path gives bit-identical results:
//! the choice of path is a matter of speed only.

/// Runs `$body` (an expression using the in-scope arguments) in a function compiled with
/// the best instruction set the CPU has.
///
/// The one copy of the CPU-feature dispatch in this crate (qsim, which td3 does not depend
/// on, has its own for its eigensolver). The `multiversion` crate does the same with a
/// proc macro; these 25 lines do not need one, and keep the AVX-512 path behind a cargo
/// feature.
macro_rules! dispatch {
    (fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        #[inline(always)]
        fn body($($arg: $ty),*) $(-> $ret)? $body
        #[cfg(all(target_arch = "x86_64", feature = "avx512"))]
        if std::arch::is_x86_feature_detected!("avx512f") {
            /// # Safety
            /// The CPU must support AVX-512F.
            #[target_feature(enable = "avx512f")]
            unsafe fn wide($($arg: $ty),*) $(-> $ret)? {
                body($($arg),*)
            }
            // SAFETY: the CPU supports AVX-512F (checked at run time just above).
            return unsafe { wide($($arg),*) };
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            /// # Safety
            /// The CPU must support AVX2.
            #[target_feature(enable = "avx2")]
            unsafe fn wide($($arg: $ty),*) $(-> $ret)? {
                body($($arg),*)
            }
            // SAFETY: the CPU supports AVX2 (checked at run time just above).
            return unsafe { wide($($arg),*) };
        }
        body($($arg),*)
    };
}

pub(crate) use dispatch;

use candle_core::{CpuStorage, Layout, Storage, Tensor};

/// The `f32` data of a contiguous CPU storage, as its layout addresses it.
pub(crate) fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("fused op: inputs must be contiguous"),
    }
}

/// Runs `f` on the contiguous `f32` data of a CPU tensor.
pub(crate) fn with_data<R>(
    t: &Tensor,
    f: impl FnOnce(&[f32]) -> candle_core::Result<R>,
) -> candle_core::Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(s) => f(contiguous_f32(s, layout)?),
        _ => candle_core::bail!("fused op: CPU tensors only"),
    }
}

/// `dst[i * dst_rs + j] (+)= sum_k a[i * a_rs + k * a_cs] * b[k * b_rs + j * b_cs]` for
/// `i < m`, `j < n`: the `gemm` call candle's CPU `matmul` makes for operands with these
/// strides (so the same bits), written straight into `dst` instead of a fresh zeroed
/// tensor. With `accumulate` the product is added to what `dst` holds.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul_into(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    dst_rs: usize,
    accumulate: bool,
    (a, a_rs, a_cs): (&[f32], usize, usize),
    (b, b_rs, b_cs): (&[f32], usize, usize),
) -> candle_core::Result<()> {
    if m == 0 || n == 0 {
        return Ok(());
    }
    // Largest index an operand is read or written at.
    let last = |rows: usize, rs: usize, cols: usize, cs: usize| {
        (rows - 1)
            .saturating_mul(rs)
            .saturating_add((cols - 1).saturating_mul(cs))
    };
    let dst_ok = last(m, dst_rs, n, 1) < dst.len() && dst_rs >= n;
    let src_ok = k == 0 || (last(m, a_rs, k, a_cs) < a.len() && last(k, b_rs, n, b_cs) < b.len());
    if !dst_ok || !src_ok {
        candle_core::bail!("fused op: product operands out of bounds");
    }
    if k == 0 {
        if !accumulate {
            for row in dst.chunks_mut(dst_rs).take(m) {
                row[..n].fill(0.0);
            }
        }
        return Ok(());
    }
    let threads = candle_core::utils::get_num_threads();
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: every element the product reads (`a`, `b`) or writes (`dst`, rows of length
    // `n <= dst_rs`) was bounds-checked just above, and `dst` is an exclusive borrow, so it
    // aliases neither operand.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
            accumulate,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
    Ok(())
}

/// `[rows, cols]` row-major to `[cols, rows]` row-major.
/// (A `src` shorter than `rows * cols` gives zeros: callers pass matching shapes.)
pub(crate) fn transpose(src: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0f32; rows * cols];
    if src.len() >= rows * cols {
        transpose_into(src, rows, cols, &mut out);
    }
    out
}

/// `out[c * rows + r] = src[r * cols + c]`; both slices hold at least `rows * cols`.
fn transpose_into(src: &[f32], rows: usize, cols: usize, out: &mut [f32]) {
    let stride = cols;
    let (rb, cb) = (rows / 8 * 8, cols / 8 * 8);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        for r0 in (0..rb).step_by(8) {
            for c0 in (0..cb).step_by(8) {
                // SAFETY: the CPU has AVX (checked above); the tile's 8 source rows
                // `r0 + i < rows` read columns `c0 .. c0 + 8 <= cols` and its 8 output rows
                // `c0 + j < cols` write columns `r0 .. r0 + 8 <= rows`: inside `src` and
                // `out`, which hold `rows * cols` each (the caller's contract).
                unsafe {
                    tile8_avx(
                        src.as_ptr().add(r0 * stride + c0),
                        stride,
                        out.as_mut_ptr().add(c0 * rows + r0),
                        rows,
                    )
                };
            }
        }
    } else {
        for r0 in (0..rb).step_by(8) {
            for c0 in (0..cb).step_by(8) {
                for i in 0..8 {
                    for j in 0..8 {
                        out[(c0 + j) * rows + r0 + i] = src[(r0 + i) * stride + c0 + j];
                    }
                }
            }
        }
    }
    // The ragged edges.
    for r in 0..rows {
        for c in (if r < rb { cb } else { 0 })..cols {
            out[c * rows + r] = src[r * stride + c];
        }
    }
}

/// Transposes one 8 x 8 tile: `dst[j * dst_stride + i] = src[i * src_stride + j]`.
///
/// # Safety
/// The CPU must support AVX; rows `0..8` of both tiles (8 floats each, at the given
/// strides) must be in bounds, and the tiles must not overlap.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn tile8_avx(src: *const f32, src_stride: usize, dst: *mut f32, dst_stride: usize) {
    use std::arch::x86_64::*;
    // SAFETY: in bounds by the caller's contract.
    unsafe {
        let r: [__m256; 8] = std::array::from_fn(|i| _mm256_loadu_ps(src.add(i * src_stride)));
        let t0 = _mm256_unpacklo_ps(r[0], r[1]);
        let t1 = _mm256_unpackhi_ps(r[0], r[1]);
        let t2 = _mm256_unpacklo_ps(r[2], r[3]);
        let t3 = _mm256_unpackhi_ps(r[2], r[3]);
        let t4 = _mm256_unpacklo_ps(r[4], r[5]);
        let t5 = _mm256_unpackhi_ps(r[4], r[5]);
        let t6 = _mm256_unpacklo_ps(r[6], r[7]);
        let t7 = _mm256_unpackhi_ps(r[6], r[7]);
        let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
        let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
        let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
        let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
        let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
        let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
        let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
        let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
        let o = [
            _mm256_permute2f128_ps::<0x20>(u0, u4),
            _mm256_permute2f128_ps::<0x20>(u1, u5),
            _mm256_permute2f128_ps::<0x20>(u2, u6),
            _mm256_permute2f128_ps::<0x20>(u3, u7),
            _mm256_permute2f128_ps::<0x31>(u0, u4),
            _mm256_permute2f128_ps::<0x31>(u1, u5),
            _mm256_permute2f128_ps::<0x31>(u2, u6),
            _mm256_permute2f128_ps::<0x31>(u3, u7),
        ];
        for (j, v) in o.iter().enumerate() {
            _mm256_storeu_ps(dst.add(j * dst_stride), *v);
        }
    }
}

/// Constants of one Adam step (see [`crate::adam`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct AdamStep {
    pub(crate) b1: f32,
    pub(crate) b2: f32,
    pub(crate) step_size: f32,
    pub(crate) inv_sqrt_bc2: f32,
    pub(crate) eps: f32,
    pub(crate) keep: f32,
}

/// One Adam step on `w` in place, with moments `m`, `v` and gradient `g` (equal lengths).
pub(crate) fn adam(w: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], c: AdamStep) {
    dispatch!(
        fn adam(w: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], c: AdamStep) {
            let AdamStep {
                b1,
                b2,
                step_size,
                inv_sqrt_bc2,
                eps,
                keep,
            } = c;
            for (((w, m), v), &g) in w.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                *w = keep * *w - step_size * *m / (v.sqrt() * inv_sqrt_bc2 + eps);
            }
        }
    );
}

/// Polyak averaging in place, `t <- (t rho + 0) + (o (1 - rho) + 0)`: the same operations
/// (and so the same bits) as candle's `t.affine(rho, 0) + o.affine(1 - rho, 0)`.
pub(crate) fn polyak(t: &mut [f32], o: &[f32], rho: f32, one_minus_rho: f32) {
    dispatch!(
        fn polyak(t: &mut [f32], o: &[f32], rho: f32, one_minus_rho: f32) {
            for (t, &o) in t.iter_mut().zip(o) {
                *t = (*t * rho + 0.0) + (o * one_minus_rho + 0.0);
            }
        }
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose_is_exact_for_ragged_shapes() {
        for (r, c) in [
            (1, 1),
            (3, 5),
            (8, 8),
            (9, 17),
            (16, 3),
            (512, 128),
            (130, 257),
        ] {
            let src: Vec<f32> = (0..r * c).map(|i| i as f32).collect();
            let t = transpose(&src, r, c);
            for i in 0..r {
                for j in 0..c {
                    assert_eq!(t[j * r + i], src[i * c + j], "{r}x{c} at {i},{j}");
                }
            }
        }
    }

    #[test]
    fn polyak_matches_the_candle_expression() {
        use candle_core::{Device, Tensor};
        let t0: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin() - 0.0).collect();
        let o: Vec<f32> = (0..37).map(|i| (i as f32 * 1.1).cos()).collect();
        let rho = 0.995f64;
        let dev = &Device::Cpu;
        let tt = Tensor::from_slice(&t0, 37, dev).unwrap();
        let ot = Tensor::from_slice(&o, 37, dev).unwrap();
        let want = (tt.affine(rho, 0.0).unwrap() + ot.affine(1.0 - rho, 0.0).unwrap())
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let mut got = t0.clone();
        polyak(&mut got, &o, rho as f32, (1.0 - rho) as f32);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want));
    }
}
