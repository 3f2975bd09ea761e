//! A fused single-layer LSTM recurrence as a candle [`CustomOp2`] with a hand-written
//! backward-through-time.
//!
//! The input projection `x W_ih^T` for all valid steps is one ordinary (autograd) matmul done
//! by the caller on *packed* histories (the steps of sample `b` are rows
//! `offsets[b] .. offsets[b] + steps[b]`, no padding); this op takes those projections
//! `gx [N, 4H]`, `W_hh [4H, H]` (PyTorch gate order i, f, g, o) and the summed bias
//! `b_ih + b_hh [4H]`, and returns `h` at each sample's last step, `[B, H]`, or, built with
//! [`LstmSeqOp::all_steps`], `h` at every step, `[N, H]` (row `offsets[b] + s` is `h_s` of
//! sample `b`: the encoding of its first `s + 1` rows). Rows are processed sorted by length
//! so step `s` touches only the rows still active; each step is one `[n_s, H] x [H, 4H]`
//! product. Activations are cached during the
//! forward pass so the backward pass does not recompute them.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Device, Layout, Shape, Tensor};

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

fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    let data = s.as_slice::<f32>()?;
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&data[a..b]),
        None => candle_core::bail!("lstm op: inputs must be contiguous"),
    }
}

fn to_vec(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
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
        let (rows, g) = l1.shape().dims2()?;
        let (wr, wc) = l2.shape().dims2()?;
        let b = self.steps.len();
        let packed_ok = self.offsets.len() == b
            && self.steps.iter().all(|&n| n >= 1)
            && self
                .offsets
                .iter()
                .zip(&self.steps)
                .all(|(&o, &n)| o.checked_add(n).is_some_and(|e| e <= rows));
        if g != g4 || wr != g4 || wc != hd || l3.shape().elem_count() != g4 || b == 0 || !packed_ok
        {
            candle_core::bail!(
                "lstm op: bad shapes gx {:?} w_hh {:?}",
                l1.dims(),
                l2.dims()
            );
        }
        let gx = contiguous_f32(s1, l1)?;
        let whh = contiguous_f32(s2, l2)?;
        let bias = contiguous_f32(s3, l3)?;
        let whh_t = Tensor::from_slice(whh, (g4, hd), &Device::Cpu)?
            .t()?
            .contiguous()?;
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
        // With a cache, every step keeps its own block (backward needs them all). Without,
        // two alternating blocks suffice and stay in cache: block of step s starts at row
        // `blk(s)`.
        let keep = self.keep_cache;
        let n0 = active[0];
        let blk = |s: usize| if keep { offs[s] } else { (s % 2) * n0 };
        let state_rows = if keep { tot } else { 2 * n0 };
        let mut gates = vec![0f32; state_rows * g4];
        let mut c = vec![0f32; state_rows * hd];
        let mut tc = vec![0f32; state_rows * hd];
        let mut h = vec![0f32; state_rows * hd];
        let all = self.all_steps;
        let mut out = vec![0f32; if all { rows } else { b } * hd];
        let mut cp = vec![0f32; hd];
        for s in 0..steps {
            let n = active[s];
            let o = blk(s);
            let rec = if s == 0 {
                None
            } else {
                let po = blk(s - 1);
                let hp = Tensor::from_slice(&h[po * hd..(po + n) * hd], (n, hd), &Device::Cpu)?;
                Some(to_vec(&hp.matmul(&whh_t)?)?)
            };
            for r in 0..n {
                let src_row = self.offsets[order[r]] + s;
                let src = &gx[src_row * g4..(src_row + 1) * g4];
                let gr = &mut gates[(o + r) * g4..(o + r + 1) * g4];
                for ((x, a), c) in gr.iter_mut().zip(src).zip(bias) {
                    *x = a + c;
                }
                if let Some(rec) = &rec {
                    for (x, y) in gr.iter_mut().zip(&rec[r * g4..(r + 1) * g4]) {
                        *x += *y;
                    }
                }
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
                // c_{s-1} (zero at the first step), copied out so the blocks may alternate.
                if s == 0 {
                    cp.fill(0.0);
                } else {
                    let p = (blk(s - 1) + r) * hd;
                    cp.copy_from_slice(&c[p..p + hd]);
                }
                let row = (o + r) * hd;
                let cn = &mut c[row..row + hd];
                let tn = &mut tc[row..row + hd];
                let hn = &mut h[row..row + hd];
                for k in 0..hd {
                    cn[k] = fg[k] * cp[k] + ig[k] * gg[k];
                }
                for k in 0..hd {
                    tn[k] = fast_tanh(cn[k]);
                    hn[k] = og[k] * tn[k];
                }
                if all {
                    out[src_row * hd..(src_row + 1) * hd].copy_from_slice(hn);
                }
            }
            if !all {
                // Rows whose history ends at this step: they are the last ones of the block.
                for r in active[s + 1]..n {
                    out[order[r] * hd..(order[r] + 1) * hd]
                        .copy_from_slice(&h[(o + r) * hd..(o + r + 1) * hd]);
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
        _gx: &Tensor,
        whh: &Tensor,
        _bias: &Tensor,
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
        let gout = to_vec(grad_res)?;
        let whh = whh.detach().contiguous()?;
        let steps = active.len() - 1;
        let n0 = active[0];
        let mut dgx = vec![0f32; rows * g4];
        let mut dbias = vec![0f32; g4];
        let mut dh = vec![0f32; n0 * hd];
        let mut dc = vec![0f32; n0 * hd];
        let mut dpre = vec![0f32; n0 * g4];
        let zero_c = vec![0f32; hd];
        // Stacked dpre (steps >= 1) and the matching h_{s-1}, for one dW_hh product at the end.
        let rec_rows = offs[steps] - n0;
        let mut dstack = Vec::with_capacity(rec_rows * g4);
        let mut hstack = Vec::with_capacity(rec_rows * hd);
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
                // Continuing rows: their step-s output is read too, besides feeding step s + 1.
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
            for r in 0..n {
                let gr = &gates[(o + r) * g4..(o + r + 1) * g4];
                let dr = &mut dpre[r * g4..(r + 1) * g4];
                let row = (o + r) * hd;
                let (ig, rest) = gr.split_at(hd);
                let (fg, rest) = rest.split_at(hd);
                let (gg, og) = rest.split_at(hd);
                let (di, rest) = dr.split_at_mut(hd);
                let (df, rest) = rest.split_at_mut(hd);
                let (dg, dout) = rest.split_at_mut(hd);
                let tn = &tc[row..row + hd];
                let dhr = &dh[r * hd..(r + 1) * hd];
                let dcr = &mut dc[r * hd..(r + 1) * hd];
                // c_{-1} = 0 at the first step.
                let cp: &[f32] = if s == 0 {
                    &zero_c
                } else {
                    let p = (offs[s - 1] + r) * hd;
                    &c[p..p + hd]
                };
                for k in 0..hd {
                    let dct = dcr[k] + dhr[k] * og[k] * (1.0 - tn[k] * tn[k]);
                    di[k] = dct * gg[k] * ig[k] * (1.0 - ig[k]);
                    df[k] = dct * cp[k] * fg[k] * (1.0 - fg[k]);
                    dg[k] = dct * ig[k] * (1.0 - gg[k] * gg[k]);
                    dout[k] = dhr[k] * tn[k] * og[k] * (1.0 - og[k]);
                    dcr[k] = dct * fg[k];
                }
                let dst = (self.offsets[order[r]] + s) * g4;
                dgx[dst..dst + g4].copy_from_slice(dr);
                for (a, d) in dbias.iter_mut().zip(dr.iter()) {
                    *a += d;
                }
            }
            if s > 0 {
                let dp = Tensor::from_slice(&dpre[..n * g4], (n, g4), &Device::Cpu)?;
                let dhp = to_vec(&dp.matmul(&whh)?)?;
                dh[..n * hd].copy_from_slice(&dhp);
                dstack.extend_from_slice(&dpre[..n * g4]);
                let po = offs[s - 1];
                hstack.extend_from_slice(&h[po * hd..(po + n) * hd]);
            }
        }
        let dgx = Tensor::from_vec(dgx, (rows, g4), &Device::Cpu)?;
        let dbias = Tensor::from_vec(dbias, g4, &Device::Cpu)?;
        let dwhh = if rec_rows == 0 {
            Tensor::zeros((g4, hd), candle_core::DType::F32, &Device::Cpu)?
        } else {
            let d = Tensor::from_vec(dstack, (rec_rows, g4), &Device::Cpu)?;
            let hp = Tensor::from_vec(hstack, (rec_rows, hd), &Device::Cpu)?;
            d.t()?.matmul(&hp)?
        };
        Ok((Some(dgx), Some(dwhh), Some(dbias)))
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
        let gx = packed.matmul(&w_ih.as_tensor().t().unwrap()).unwrap();
        let bias = (b_ih.as_tensor() + b_hh.as_tensor()).unwrap();
        let out = gx
            .apply_op3(
                w_hh.as_tensor(),
                &bias,
                LstmSeqOp::new(hd, &offsets, &steps, true),
            )
            .unwrap();
        let loss = (&out * &proj).unwrap().sum_all().unwrap();
        let g1 = loss.backward().unwrap();
        // Without a cache the forward pass uses alternating state blocks: same numbers.
        let plain = gx
            .detach()
            .apply_op3_no_bwd(
                &w_hh.as_detached_tensor(),
                &bias.detach(),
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
        let gx = packed.matmul(&w_ih.as_tensor().t().unwrap()).unwrap();
        let bias = (b_ih.as_tensor() + b_hh.as_tensor()).unwrap();
        let op = LstmSeqOp::new(hd, &offsets, &steps, true).all_steps();
        let out = gx.apply_op3(w_hh.as_tensor(), &bias, op).unwrap();
        assert_eq!(out.dims(), &[n_rows, hd]);
        let g1 = (&out * &proj)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let plain = gx
            .detach()
            .apply_op3_no_bwd(
                &w_hh.as_detached_tensor(),
                &bias.detach(),
                &LstmSeqOp::new(hd, &offsets, &steps, false).all_steps(),
            )
            .unwrap();
        assert_eq!(max_diff(&out, &plain), 0.0);
        // The last row of each sample is what the last-step op returns.
        let last = gx
            .detach()
            .apply_op3_no_bwd(
                &w_hh.as_detached_tensor(),
                &bias.detach(),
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
