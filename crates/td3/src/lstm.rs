//! A fused single-layer LSTM, input projection and recurrence, as a candle [`CustomOp3`]
//! with a hand-written backward-through-time.
//!
//! The op takes the inputs of *packed* histories `x [N, I]` (the steps of sample `b` are
//! rows `offsets[b] .. offsets[b] + steps[b]`, no padding), `W_ih [4H, I]`, and `W_hh [4H, H]`
//! (PyTorch gate order i, f, g, o) flattened and followed by the summed bias
//! `b_ih + b_hh [4H]` in one vector of `4H (H + 1)` (candle custom ops take three tensors).
//! It returns `h` at each sample's last step, `[B, H]`, or, built with
//! [`LstmSeqOp::all_steps`], `h` at every step, `[N, H]` (row `offsets[b] + s` is `h_s` of
//! sample `b`: the encoding of its first `s + 1` rows). The input projection of every valid
//! step is one `[N, I] x [I, 4H]` product written straight into the gate buffer; rows are
//! processed sorted by length so step `s` touches only the rows still active, and each step
//! adds one `[n_s, H] x [H, 4H]` product. Activations are cached during the forward pass so
//! the backward pass does not recompute them. The products are the `gemm` calls candle's
//! `matmul` would make (see [`matmul_into`]), so the results are the bits the unfused
//! `x.matmul(&w_ih.t())` followed by this recurrence gave.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Device, Layout, Shape, Tensor};

use crate::kernels::{self, contiguous_f32, matmul_into, transpose, with_data};
use crate::linear::backward;

/// `e^x` by Cody-Waite range reduction and a degree-6 polynomial (Cephes `expf`
/// coefficients), relative error about 2e-7. Unlike libm's `expf` it is branch-free and
/// inlines, so the gate loops vectorise.
#[inline]
fn fast_exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5 * 2^23: adding it rounds to an integer held in the low mantissa bits.
    const SHIFT: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let t = x * LOG2E + SHIFT;
    let kf = t - SHIFT;
    let k = t.to_bits().wrapping_sub(SHIFT.to_bits());
    let r = x - kf * LN2_HI - kf * LN2_LO;
    let p = ((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 1.666_666_5e-1)
        * r
        + 0.5;
    let e = p * r * r + r + 1.0;
    // 2^k from its exponent bits; k is in [-126, 127] after the clamp.
    e * f32::from_bits(k.wrapping_add(127) << 23)
}

/// `1 / (1 + e^-x)`.
#[inline]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + fast_exp(-x))
}

/// `tanh` through the logistic function: much faster than libm's `tanhf` and accurate to
/// about 1e-7 absolute, which is all the recurrence needs.
#[inline]
fn fast_tanh(x: f32) -> f32 {
    2.0 * sigmoid(2.0 * x) - 1.0
}

struct Cache {
    /// Sorted position -> original row.
    order: Vec<usize>,
    /// Rows active at each step, plus a trailing 0.
    active: Vec<usize>,
    /// First row (in the step-major caches) of each step's block.
    offs: Vec<usize>,
    /// Activated gates `[rows, 4H]`.
    gates: Vec<f32>,
    /// Cell states `[rows, H]`.
    c: Vec<f32>,
    /// `tanh(c)` `[rows, H]`.
    tc: Vec<f32>,
    /// Hidden states `[rows, H]`.
    h: Vec<f32>,
    /// Packed input rows `N`.
    rows: usize,
}

/// The fused recurrence over packed sequences: sample `b` has `steps[b] >= 1` rows starting
/// at `offsets[b]`.
pub(crate) struct LstmSeqOp {
    hidden: usize,
    offsets: Vec<usize>,
    steps: Vec<usize>,
    keep_cache: bool,
    /// Output `h` of every step `[N, H]` instead of the last one per sample `[B, H]`.
    all_steps: bool,
    cache: Mutex<Option<Cache>>,
}

impl LstmSeqOp {
    pub(crate) fn new(hidden: usize, offsets: &[usize], steps: &[usize], keep_cache: bool) -> Self {
        Self {
            hidden,
            offsets: offsets.to_vec(),
            steps: steps.to_vec(),
            keep_cache,
            all_steps: false,
            cache: Mutex::new(None),
        }
    }
    /// The same op returning the hidden state of every step: `[N, H]`, row `offsets[b] + s`
    /// holding `h_s` of sample `b` (rows that belong to no sample stay zero).
    pub(crate) fn all_steps(mut self) -> Self {
        self.all_steps = true;
        self
    }
}

/// `x <- x + bias` for every row of a gate block (`gx + b`, the order candle's broadcast
/// add would use).
fn add_bias(block: &mut [f32], bias: &[f32]) {
    kernels::dispatch!(
        fn add_bias(block: &mut [f32], bias: &[f32]) {
            for row in block.chunks_exact_mut(bias.len()) {
                for (x, c) in row.iter_mut().zip(bias) {
                    *x += c;
                }
            }
        }
    );
}

/// The cell update of one step for a block of rows of width `hd`: `gates` `[n, 4 hd]`
/// holds the pre-activations and is activated in place; `cp` is `c_{s-1}` `[n, hd]` (`None`:
/// zero); `c`, `tc`, `h` `[n, hd]` receive `c_s`, `tanh(c_s)` and `h_s`.
fn cell_forward(
    hd: usize,
    gates: &mut [f32],
    cp: Option<&[f32]>,
    c: &mut [f32],
    tc: &mut [f32],
    h: &mut [f32],
) {
    kernels::dispatch!(
        fn cell_forward(
            hd: usize,
            gates: &mut [f32],
            cp: Option<&[f32]>,
            c: &mut [f32],
            tc: &mut [f32],
            h: &mut [f32],
        ) {
            let rows = gates
                .chunks_exact_mut(4 * hd)
                .zip(c.chunks_exact_mut(hd))
                .zip(tc.chunks_exact_mut(hd))
                .zip(h.chunks_exact_mut(hd));
            for (r, (((gr, cn), tn), hn)) in rows.enumerate() {
                // Separate simple passes per activation vectorise; one fused loop does not.
                for x in &mut gr[..2 * hd] {
                    *x = sigmoid(*x);
                }
                for x in &mut gr[2 * hd..3 * hd] {
                    *x = fast_tanh(*x);
                }
                for x in &mut gr[3 * hd..] {
                    *x = sigmoid(*x);
                }
                let (ig, rest) = gr.split_at(hd);
                let (fg, rest) = rest.split_at(hd);
                let (gg, og) = rest.split_at(hd);
                match cp.and_then(|cp| cp.get(r * hd..(r + 1) * hd)) {
                    Some(cp) => {
                        for ((((cn, &f), &cp), &i), &g) in
                            cn.iter_mut().zip(fg).zip(cp).zip(ig).zip(gg)
                        {
                            *cn = f * cp + i * g;
                        }
                    }
                    // c_{-1} = 0, through the same arithmetic as the other steps.
                    None => {
                        for (((cn, &f), &i), &g) in cn.iter_mut().zip(fg).zip(ig).zip(gg) {
                            *cn = f * 0.0 + i * g;
                        }
                    }
                }
                for (((tn, hn), &cn), &o) in tn.iter_mut().zip(hn.iter_mut()).zip(cn.iter()).zip(og)
                {
                    *tn = fast_tanh(cn);
                    *hn = o * *tn;
                }
            }
        }
    );
}

/// Backward of [`cell_forward`] for a block of `n` rows: from the activated `gates`, `tc`,
/// `c_{s-1}` (`cp`, `None`: zero), the incoming `dh` and the running `dc` (updated in place
/// to the gradient w.r.t. `c_{s-1}`), writes the pre-activation gradients `dpre` `[n, 4 hd]`
/// and adds them, row after row, to `dbias` `[4 hd]`.
#[allow(clippy::too_many_arguments)]
fn cell_backward(
    hd: usize,
    gates: &[f32],
    tc: &[f32],
    cp: Option<&[f32]>,
    dh: &[f32],
    dc: &mut [f32],
    dpre: &mut [f32],
    dbias: &mut [f32],
) {
    kernels::dispatch!(
        fn cell_backward(
            hd: usize,
            gates: &[f32],
            tc: &[f32],
            cp: Option<&[f32]>,
            dh: &[f32],
            dc: &mut [f32],
            dpre: &mut [f32],
            dbias: &mut [f32],
        ) {
            let zero = [0f32; 64];
            let rows = gates
                .chunks_exact(4 * hd)
                .zip(tc.chunks_exact(hd))
                .zip(dh.chunks_exact(hd))
                .zip(dc.chunks_exact_mut(hd))
                .zip(dpre.chunks_exact_mut(4 * hd));
            for (r, ((((gr, tn), dhr), dcr), dr)) in rows.enumerate() {
                let (ig, rest) = gr.split_at(hd);
                let (fg, rest) = rest.split_at(hd);
                let (gg, og) = rest.split_at(hd);
                let (di, rest) = dr.split_at_mut(hd);
                let (df, rest) = rest.split_at_mut(hd);
                let (dg, dout) = rest.split_at_mut(hd);
                let cpr = cp.and_then(|cp| cp.get(r * hd..(r + 1) * hd));
                // Chunks of 64 keep the zero `c_{-1}` a small constant array.
                for k0 in (0..hd).step_by(64) {
                    let k1 = (k0 + 64).min(hd);
                    let cpk = match cpr {
                        Some(cp) => &cp[k0..k1],
                        None => &zero[..k1 - k0],
                    };
                    for (j, &cpv) in (k0..k1).zip(cpk) {
                        let dct = dcr[j] + dhr[j] * og[j] * (1.0 - tn[j] * tn[j]);
                        di[j] = dct * gg[j] * ig[j] * (1.0 - ig[j]);
                        df[j] = dct * cpv * fg[j] * (1.0 - fg[j]);
                        dg[j] = dct * ig[j] * (1.0 - gg[j] * gg[j]);
                        dout[j] = dhr[j] * tn[j] * og[j] * (1.0 - og[j]);
                        dcr[j] = dct * fg[j];
                    }
                }
                for (a, d) in dbias.iter_mut().zip(dr.iter()) {
                    *a += d;
                }
            }
        }
    );
}

/// Splits `buf` into the read-only block `prev .. prev + len` and the writable block
/// `cur .. cur + len`, which must not overlap.
fn prev_and_cur(
    buf: &mut [f32],
    prev: usize,
    cur: usize,
    len: usize,
) -> candle_core::Result<(&[f32], &mut [f32])> {
    if prev + len <= cur && cur + len <= buf.len() {
        let (a, b) = buf.split_at_mut(cur);
        Ok((&a[prev..prev + len], &mut b[..len]))
    } else if cur + len <= prev && prev + len <= buf.len() {
        let (a, b) = buf.split_at_mut(prev);
        Ok((&b[..len], &mut a[cur..cur + len]))
    } else {
        candle_core::bail!("lstm op: overlapping state blocks")
    }
}

impl CustomOp3 for LstmSeqOp {
    fn name(&self) -> &'static str {
        "fused-lstm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let hd = self.hidden;
        let g4 = 4 * hd;
        let (rows, xin) = l1.shape().dims2()?;
        let (wr, wc) = l2.shape().dims2()?;
        let wb_len = l3.shape().dims1()?;
        let b = self.steps.len();
        let packed_ok = self.offsets.len() == b
            && self.steps.iter().all(|&n| n >= 1)
            && self
                .offsets
                .iter()
                .zip(&self.steps)
                .all(|(&o, &n)| o.checked_add(n).is_some_and(|e| e <= rows));
        if wr != g4 || wc != xin || wb_len != g4 * (hd + 1) || b == 0 || !packed_ok {
            candle_core::bail!(
                "lstm op: bad shapes x {:?} w_ih {:?} (w_hh, bias) {:?}",
                l1.dims(),
                l2.dims(),
                l3.dims()
            );
        }
        let x = contiguous_f32(s1, l1)?;
        let wih = contiguous_f32(s2, l2)?;
        let wb = contiguous_f32(s3, l3)?;
        let (whh, bias) = wb.split_at(g4 * hd);
        // `W_hh^T` `[H, 4H]`, the right operand of every recurrent product: gemm packs a
        // contiguous operand much faster than the strided view, which matters at few rows.
        let whh_t = transpose(whh, g4, hd);
        let lens = &self.steps;
        let mut order: Vec<usize> = (0..b).collect();
        // Stable sort keeps equal-length rows in input order: deterministic.
        order.sort_by(|&x, &y| lens[y].cmp(&lens[x]));
        let steps = lens[order[0]];
        let mut active: Vec<usize> = (0..steps)
            .map(|s| lens.iter().filter(|&&l| l > s).count())
            .collect();
        active.push(0);
        let mut offs = Vec::with_capacity(steps + 1);
        let mut tot = 0;
        for &n in &active[..steps] {
            offs.push(tot);
            tot += n;
        }
        offs.push(tot);
        // The input projection of every step, rows in step-major sorted order (step s, row r
        // at `offs[s] + r`): one product, the gates' first term.
        let mut xs = Vec::with_capacity(tot * xin);
        for (s, &n) in active[..steps].iter().enumerate() {
            for &q in &order[..n] {
                let row = self.offsets[q] + s;
                xs.extend_from_slice(&x[row * xin..(row + 1) * xin]);
            }
        }
        let mut gates = vec![0f32; tot * g4];
        // The product candle's `x.matmul(&w_ih.t())` makes (the same bits row for row).
        matmul_into(
            (tot, g4, xin),
            &mut gates,
            g4,
            false,
            (&xs, xin, 1),
            (wih, 1, xin),
        )?;
        drop(xs);
        // The states: with a cache every step keeps its own block (backward needs them
        // all); without, two alternating blocks suffice and stay in cache: the block of step
        // s starts at row `blk(s)`.
        let keep = self.keep_cache;
        let n0 = active[0];
        let blk = |s: usize| if keep { offs[s] } else { (s % 2) * n0 };
        let state_rows = if keep { tot } else { 2 * n0 };
        let mut c = vec![0f32; state_rows * hd];
        let mut tc = vec![0f32; state_rows * hd];
        let mut h = vec![0f32; state_rows * hd];
        let all = self.all_steps;
        let mut out = vec![0f32; if all { rows } else { b } * hd];
        let mut rec = Vec::new();
        for s in 0..steps {
            let n = active[s];
            let o = blk(s);
            let block = &mut gates[offs[s] * g4..(offs[s] + n) * g4];
            add_bias(block, bias);
            if s > 0 {
                let po = blk(s - 1);
                let hp = (&h[po * hd..(po + n) * hd], hd, 1);
                let rhs = (&whh_t[..], g4, 1);
                if n > 2 {
                    // Accumulated in place: the same bits as adding the product afterwards.
                    matmul_into((n, g4, hd), block, g4, true, hp, rhs)?;
                } else {
                    // gemm's one- and two-row kernels round differently when accumulating.
                    rec.resize(n * g4, 0.0);
                    matmul_into((n, g4, hd), &mut rec, g4, false, hp, rhs)?;
                    for (x, y) in block.iter_mut().zip(&rec) {
                        *x += *y;
                    }
                }
            }
            let (cp, cn) = if s == 0 {
                (None, &mut c[o * hd..(o + n) * hd])
            } else {
                let (p, q) = prev_and_cur(&mut c, blk(s - 1) * hd, o * hd, n * hd)?;
                (Some(p), q)
            };
            let hn = &mut h[o * hd..(o + n) * hd];
            cell_forward(hd, block, cp, cn, &mut tc[o * hd..(o + n) * hd], hn);
            if all {
                for (r, hr) in hn.chunks_exact(hd).enumerate() {
                    let src_row = self.offsets[order[r]] + s;
                    out[src_row * hd..(src_row + 1) * hd].copy_from_slice(hr);
                }
            } else {
                // Rows whose history ends at this step: they are the last ones of the block.
                for r in active[s + 1]..n {
                    out[order[r] * hd..(order[r] + 1) * hd]
                        .copy_from_slice(&hn[r * hd..(r + 1) * hd]);
                }
            }
        }
        if self.keep_cache {
            let cache = Cache {
                order,
                active,
                offs,
                gates,
                c,
                tc,
                h,
                rows,
            };
            *self.cache.lock().unwrap_or_else(|e| e.into_inner()) = Some(cache);
        }
        let out_rows = if all { rows } else { b };
        Ok((CpuStorage::F32(out), Shape::from((out_rows, hd))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w_ih: &Tensor,
        wb: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let guard = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        let Some(cache) = guard.as_ref() else {
            candle_core::bail!("lstm op: backward without a cached forward pass");
        };
        let hd = self.hidden;
        let g4 = 4 * hd;
        let rows = cache.rows;
        let Cache {
            order,
            active,
            offs,
            gates,
            c,
            tc,
            h,
            ..
        } = cache;
        let steps = active.len() - 1;
        let n0 = active[0];
        let out_rows = if self.all_steps { rows } else { order.len() };
        let (x_rows, xin) = x.dims2()?;
        if grad_res.elem_count() != out_rows * hd
            || wb.dims1()? != g4 * (hd + 1)
            || w_ih.dims2()? != (g4, xin)
            || x_rows != rows
        {
            candle_core::bail!("lstm op: backward shapes do not match the forward pass");
        }
        let mut dgx = vec![0f32; rows * g4];
        let mut dbias = vec![0f32; g4];
        let mut dh = vec![0f32; n0 * hd];
        let mut dc = vec![0f32; n0 * hd];
        let mut dpre = vec![0f32; n0 * g4];
        // Stacked dpre (steps >= 1) and the matching h_{s-1}, for one dW_hh product at the end.
        let rec_rows = offs[steps] - n0;
        let mut dstack = Vec::with_capacity(rec_rows * g4);
        let mut hstack = Vec::with_capacity(rec_rows * hd);
        with_data(grad_res, |gout| {
            with_data(wb, |wb| {
                let whh = &wb[..g4 * hd];
                for s in (0..steps).rev() {
                    let n = active[s];
                    let o = offs[s];
                    // Rows whose sequence ends at step s start their backward pass here.
                    for r in active[s + 1]..n {
                        let src = if self.all_steps {
                            self.offsets[order[r]] + s
                        } else {
                            order[r]
                        };
                        dh[r * hd..(r + 1) * hd].copy_from_slice(&gout[src * hd..(src + 1) * hd]);
                        dc[r * hd..(r + 1) * hd].fill(0.0);
                    }
                    if self.all_steps {
                        // Continuing rows: their step-s output is read too, besides feeding
                        // step s + 1.
                        for r in 0..active[s + 1] {
                            let src = (self.offsets[order[r]] + s) * hd;
                            for (d, g) in dh[r * hd..(r + 1) * hd]
                                .iter_mut()
                                .zip(&gout[src..src + hd])
                            {
                                *d += g;
                            }
                        }
                    }
                    let cp = if s == 0 {
                        None
                    } else {
                        let p = offs[s - 1] * hd;
                        Some(&c[p..p + n * hd])
                    };
                    let dp = &mut dpre[..n * g4];
                    cell_backward(
                        hd,
                        &gates[o * g4..(o + n) * g4],
                        &tc[o * hd..(o + n) * hd],
                        cp,
                        &dh[..n * hd],
                        &mut dc[..n * hd],
                        dp,
                        &mut dbias,
                    );
                    for (r, dr) in dp.chunks_exact(g4).enumerate() {
                        let dst = (self.offsets[order[r]] + s) * g4;
                        dgx[dst..dst + g4].copy_from_slice(dr);
                    }
                    if s > 0 {
                        let dp = &dpre[..n * g4];
                        matmul_into((n, hd, g4), &mut dh, hd, false, (dp, g4, 1), (whh, hd, 1))?;
                        dstack.extend_from_slice(dp);
                        let po = offs[s - 1];
                        hstack.extend_from_slice(&h[po * hd..(po + n) * hd]);
                    }
                }
                Ok(())
            })
        })?;
        let mut dwhh = vec![0f32; g4 * hd];
        matmul_into(
            (g4, hd, rec_rows),
            &mut dwhh,
            hd,
            false,
            (&dstack, 1, g4),
            (&hstack, hd, 1),
        )?;
        let dev = &Device::Cpu;
        // The input projection's gradients, as candle's matmul backward computes them.
        let want = (x.track_op(), w_ih.track_op(), false);
        let (dx, dwih, _) = with_data(x, |xd| {
            with_data(w_ih, |wih| backward(xd, (rows, xin), wih, g4, &dgx, want))
        })?;
        let dwb = if wb.track_op() {
            let mut dwb = dwhh;
            dwb.extend_from_slice(&dbias);
            Some(Tensor::from_vec(dwb, g4 * (hd + 1), dev)?)
        } else {
            None
        };
        Ok((dx, dwih, dwb))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, IndexOp, Var};
    use candle_nn::{RNN, VarBuilder, VarMap};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rand_tensor(rng: &mut ChaCha8Rng, shape: &[usize], scale: f32) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.random_range(-scale..scale)).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// The op's third input, `W_hh` (flattened) and `b_ih + b_hh` end to end.
    fn weights(w_hh: &Var, b_ih: &Var, b_hh: &Var) -> Tensor {
        let bias = (b_ih.as_tensor() + b_hh.as_tensor()).unwrap();
        Tensor::cat(&[&w_hh.as_tensor().flatten_all().unwrap(), &bias], 0).unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    /// Outputs and all gradients agree with candle_nn's LSTM (with ordinary autograd).
    #[test]
    fn matches_candle_nn_lstm() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (b, t, i, hd) = (6, 5, 3, 4);
        let lens = [5usize, 0, 2, 5, 1, 3];
        let x = Var::from_tensor(&rand_tensor(&mut rng, &[b, t, i], 1.0)).unwrap();
        let w_ih = Var::from_tensor(&rand_tensor(&mut rng, &[4 * hd, i], 0.5)).unwrap();
        let w_hh = Var::from_tensor(&rand_tensor(&mut rng, &[4 * hd, hd], 0.5)).unwrap();
        let b_ih = Var::from_tensor(&rand_tensor(&mut rng, &[4 * hd], 0.5)).unwrap();
        let b_hh = Var::from_tensor(&rand_tensor(&mut rng, &[4 * hd], 0.5)).unwrap();
        let proj = rand_tensor(&mut rng, &[b, hd], 1.0);

        // Fused path on packed rows (an empty history keeps its first, padded step).
        let steps: Vec<usize> = lens.iter().map(|&l| l.max(1)).collect();
        let mut offsets = vec![];
        let mut idx = vec![];
        for (r, &n) in steps.iter().enumerate() {
            offsets.push(idx.len());
            idx.extend((0..n).map(|s| (r * t + s) as u32));
        }
        let idx = Tensor::from_vec(idx, steps.iter().sum::<usize>(), &Device::Cpu).unwrap();
        let packed = x
            .as_tensor()
            .reshape((b * t, i))
            .unwrap()
            .index_select(&idx, 0)
            .unwrap();
        let wb = weights(&w_hh, &b_ih, &b_hh);
        let out = packed
            .apply_op3(
                w_ih.as_tensor(),
                &wb,
                LstmSeqOp::new(hd, &offsets, &steps, true),
            )
            .unwrap();
        let loss = (&out * &proj).unwrap().sum_all().unwrap();
        let g1 = loss.backward().unwrap();
        // Without a cache the forward pass uses alternating state blocks: same numbers.
        let plain = packed
            .detach()
            .apply_op3_no_bwd(
                &w_ih.as_detached_tensor(),
                &wb.detach(),
                &LstmSeqOp::new(hd, &offsets, &steps, false),
            )
            .unwrap();
        assert_eq!(max_diff(&out, &plain), 0.0);

        // Reference path.
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let lstm = candle_nn::lstm(i, hd, Default::default(), vb).unwrap();
        {
            let data = vm.data().lock().unwrap();
            data["weight_ih_l0"].set(w_ih.as_tensor()).unwrap();
            data["weight_hh_l0"].set(w_hh.as_tensor()).unwrap();
            data["bias_ih_l0"].set(b_ih.as_tensor()).unwrap();
            data["bias_hh_l0"].set(b_hh.as_tensor()).unwrap();
        }
        let states = lstm.seq(x.as_tensor()).unwrap();
        let rows: Vec<Tensor> = (0..b)
            .map(|r| states[lens[r].clamp(1, t) - 1].h().i(r).unwrap())
            .collect();
        let out_ref = Tensor::stack(&rows, 0).unwrap();
        assert!(max_diff(&out, &out_ref) < 1e-5);
        let loss_ref = (&out_ref * &proj).unwrap().sum_all().unwrap();
        let g2 = loss_ref.backward().unwrap();
        let data = vm.data().lock().unwrap();
        let pairs = [
            (x.as_tensor(), x.as_tensor()),
            (w_ih.as_tensor(), data["weight_ih_l0"].as_tensor()),
            (w_hh.as_tensor(), data["weight_hh_l0"].as_tensor()),
            (b_ih.as_tensor(), data["bias_ih_l0"].as_tensor()),
            (b_hh.as_tensor(), data["bias_hh_l0"].as_tensor()),
        ];
        for (k, (a, r)) in pairs.iter().enumerate() {
            let d = max_diff(g1.get(a).unwrap(), g2.get(r).unwrap());
            assert!(d < 1e-5, "gradient {k} differs by {d}");
        }
    }

    /// The every-step output equals candle_nn's LSTM state at every valid step, and the
    /// gradients of a loss reading all of them agree too.
    #[test]
    fn all_steps_matches_candle_nn_lstm() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (b, t, i, hd) = (5, 6, 3, 4);
        let steps = [6usize, 1, 3, 6, 2];
        let x = Var::from_tensor(&rand_tensor(&mut rng, &[b, t, i], 1.0)).unwrap();
        let w_ih = Var::from_tensor(&rand_tensor(&mut rng, &[4 * hd, i], 0.5)).unwrap();
        let w_hh = Var::from_tensor(&rand_tensor(&mut rng, &[4 * hd, hd], 0.5)).unwrap();
        let b_ih = Var::from_tensor(&rand_tensor(&mut rng, &[4 * hd], 0.5)).unwrap();
        let b_hh = Var::from_tensor(&rand_tensor(&mut rng, &[4 * hd], 0.5)).unwrap();
        let mut offsets = vec![];
        let mut idx = vec![];
        for (r, &n) in steps.iter().enumerate() {
            offsets.push(idx.len());
            idx.extend((0..n).map(|s| (r * t + s) as u32));
        }
        let n_rows = idx.len();
        let proj = rand_tensor(&mut rng, &[n_rows, hd], 1.0);
        let idx = Tensor::from_vec(idx, n_rows, &Device::Cpu).unwrap();
        let packed = x
            .as_tensor()
            .reshape((b * t, i))
            .unwrap()
            .index_select(&idx, 0)
            .unwrap();
        let wb = weights(&w_hh, &b_ih, &b_hh);
        let op = LstmSeqOp::new(hd, &offsets, &steps, true).all_steps();
        let out = packed.apply_op3(w_ih.as_tensor(), &wb, op).unwrap();
        assert_eq!(out.dims(), &[n_rows, hd]);
        let g1 = (&out * &proj)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let plain = packed
            .detach()
            .apply_op3_no_bwd(
                &w_ih.as_detached_tensor(),
                &wb.detach(),
                &LstmSeqOp::new(hd, &offsets, &steps, false).all_steps(),
            )
            .unwrap();
        assert_eq!(max_diff(&out, &plain), 0.0);
        // The last row of each sample is what the last-step op returns.
        let last = packed
            .detach()
            .apply_op3_no_bwd(
                &w_ih.as_detached_tensor(),
                &wb.detach(),
                &LstmSeqOp::new(hd, &offsets, &steps, false),
            )
            .unwrap();
        for r in 0..b {
            let row = out.i(offsets[r] + steps[r] - 1).unwrap();
            assert_eq!(max_diff(&row, &last.i(r).unwrap()), 0.0);
        }

        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let lstm = candle_nn::lstm(i, hd, Default::default(), vb).unwrap();
        {
            let data = vm.data().lock().unwrap();
            data["weight_ih_l0"].set(w_ih.as_tensor()).unwrap();
            data["weight_hh_l0"].set(w_hh.as_tensor()).unwrap();
            data["bias_ih_l0"].set(b_ih.as_tensor()).unwrap();
            data["bias_hh_l0"].set(b_hh.as_tensor()).unwrap();
        }
        let states = lstm.seq(x.as_tensor()).unwrap();
        let mut rows = vec![];
        for (r, &n) in steps.iter().enumerate() {
            for state in &states[..n] {
                rows.push(state.h().i(r).unwrap());
            }
        }
        let out_ref = Tensor::stack(&rows, 0).unwrap();
        assert!(max_diff(&out, &out_ref) < 1e-5);
        let g2 = (&out_ref * &proj)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let data = vm.data().lock().unwrap();
        let pairs = [
            (x.as_tensor(), x.as_tensor()),
            (w_ih.as_tensor(), data["weight_ih_l0"].as_tensor()),
            (w_hh.as_tensor(), data["weight_hh_l0"].as_tensor()),
            (b_ih.as_tensor(), data["bias_ih_l0"].as_tensor()),
            (b_hh.as_tensor(), data["bias_hh_l0"].as_tensor()),
        ];
        for (k, (a, r)) in pairs.iter().enumerate() {
            let d = max_diff(g1.get(a).unwrap(), g2.get(r).unwrap());
            assert!(d < 1e-5, "gradient {k} differs by {d}");
        }
    }

    #[test]
    fn fast_activations_are_accurate() {
        for k in -9000..=9000 {
            let x = k as f32 / 100.0;
            if (-87.0..=88.0).contains(&x) {
                let rel = (fast_exp(x) as f64 - (x as f64).exp()).abs() / (x as f64).exp();
                assert!(rel < 5e-7, "exp x={x} rel={rel}");
            }
            let s = 1.0 / (1.0 + (-(x as f64)).exp());
            assert!((sigmoid(x) as f64 - s).abs() < 3e-7, "sigmoid x={x}");
            assert!(
                (fast_tanh(x) as f64 - (x as f64).tanh()).abs() < 5e-7,
                "tanh x={x}"
            );
        }
        // Out-of-range inputs saturate instead of producing 0 * inf or NaN.
        assert!(fast_exp(-1000.0) > 0.0 && fast_exp(-1000.0) < 1e-37);
        assert!(fast_exp(1000.0).is_finite());
        assert_eq!(sigmoid(-1000.0), 0.0f32.max(sigmoid(-1000.0)));
        assert!(sigmoid(1000.0) == 1.0 && fast_tanh(-1000.0) == -1.0);
    }
}
