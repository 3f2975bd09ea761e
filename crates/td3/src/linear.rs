//! A fully connected layer `y = act(x W^T + b)` as one candle custom op with a hand-written
//! backward pass, in place of candle's `matmul`, `t`, `broadcast_add` and `relu` nodes.
//!
//! Forward and backward make the very `gemm` calls those candle ops make (see
//! [`matmul_into`]) and add in the same order, so the results are the same bits; what goes
//! is the bookkeeping around them: candle allocates and zero-fills a tensor per node and
//! accumulates each node's gradient into a fresh zero tensor, sums the bias gradient with a
//! generic reduction and masks ReLU through a comparison, a cast and a product. Gradients
//! are computed only for inputs that take part in autograd (`Tensor::track_op`), so a
//! frozen layer (the critic inside the actor loss) skips its weight gradients.

use candle_core::{CpuStorage, CustomOp3, Device, Layout, Shape, Tensor};

use crate::kernels::{contiguous_f32, matmul_into, transpose, with_data};

/// `relu(x W^T + b)` (or without the ReLU) over `x` `[N, in]`, `W` `[out, in]`, `b` `[out]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LinearOp {
    pub(crate) relu: bool,
}

/// `out[N, o] = act(x[N, i] W^T + b)`.
fn forward(
    x: &[f32],
    (n, i): (usize, usize),
    w: &[f32],
    o: usize,
    b: &[f32],
    relu: bool,
) -> candle_core::Result<Vec<f32>> {
    if x.len() != n * i || w.len() != o * i || b.len() != o {
        candle_core::bail!("linear op: bad shapes");
    }
    let mut y = vec![0f32; n * o];
    // `W^T` is the strided view candle's `w.t()` hands to its matmul. The bias is added
    // after the product, not accumulated into it: gemm's accumulating kernels for very
    // short `k` or one or two rows round differently.
    matmul_into((n, o, i), &mut y, o, false, (x, i, 1), (w, 1, i))?;
    bias_act(&mut y, b, relu);
    Ok(y)
}

/// `y <- act(y + b)` row by row (candle's broadcast add, then its ReLU `max(v, 0)`).
fn bias_act(y: &mut [f32], b: &[f32], relu: bool) {
    crate::kernels::dispatch!(
        fn bias_act(y: &mut [f32], b: &[f32], relu: bool) {
            for row in y.chunks_exact_mut(b.len()) {
                if relu {
                    for (y, b) in row.iter_mut().zip(b) {
                        *y = (*y + b).max(0.0);
                    }
                } else {
                    for (y, b) in row.iter_mut().zip(b) {
                        *y += b;
                    }
                }
            }
        }
    );
}

/// Gradients of `x W^T [+ b]` from the gradient `dz` `[N, o]` of its output, each only if
/// asked for: `(dx [N, i], dW [o, i], db [o])`.
#[allow(clippy::type_complexity)]
pub(crate) fn backward(
    x: &[f32],
    (n, i): (usize, usize),
    w: &[f32],
    o: usize,
    dz: &[f32],
    (want_x, want_w, want_b): (bool, bool, bool),
) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
    let dev = &Device::Cpu;
    let dx = if want_x {
        // candle: `grad.matmul(&w)` (the transpose of the `w.t()` operand).
        let mut dx = vec![0f32; n * i];
        matmul_into((n, i, o), &mut dx, i, false, (dz, o, 1), (w, i, 1))?;
        Some(Tensor::from_vec(dx, (n, i), dev)?)
    } else {
        None
    };
    let dw = if want_w {
        // candle: `x.t().matmul(&grad)`, `[i, o]`, then transposed back onto `W`. (The
        // product straight into `[o, i]`, `dz^T x`, gives the same bits but reads `dz`
        // column-wise: slower for long batches.)
        let mut dwt = vec![0f32; i * o];
        matmul_into((i, o, n), &mut dwt, o, false, (x, 1, i), (dz, o, 1))?;
        Some(Tensor::from_vec(transpose(&dwt, i, o), (o, i), dev)?)
    } else {
        None
    };
    let db = if want_b {
        // Row after row from zero, as candle's sum over the broadcast dimension.
        let mut db = vec![0f32; o];
        for row in dz.chunks_exact(o) {
            for (a, d) in db.iter_mut().zip(row) {
                *a += d;
            }
        }
        Some(Tensor::from_vec(db, o, dev)?)
    } else {
        None
    };
    Ok((dx, dw, db))
}

fn dims(x: &Layout, w: &Layout) -> candle_core::Result<((usize, usize), usize)> {
    let (n, i) = x.shape().dims2()?;
    let (o, i2) = w.shape().dims2()?;
    if i != i2 {
        candle_core::bail!("linear op: x {:?} against W {:?}", x.dims(), w.dims());
    }
    Ok(((n, i), o))
}

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        "fused-linear"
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
        let ((n, i), o) = dims(l1, l2)?;
        let (x, w, b) = (
            contiguous_f32(s1, l1)?,
            contiguous_f32(s2, l2)?,
            contiguous_f32(s3, l3)?,
        );
        let y = forward(x, (n, i), w, o, b, self.relu)?;
        Ok((CpuStorage::F32(y), Shape::from((n, o))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let ((n, i), o) = dims(x.layout(), w.layout())?;
        let want = (x.track_op(), w.track_op(), b.track_op());
        with_data(grad, |g| {
            with_data(x, |xd| {
                with_data(w, |wd| {
                    if self.relu {
                        // The ReLU gradient, masked by the output as PyTorch does (`y > 0`;
                        // candle's `x >= 0` differs only where `x W^T + b` is exactly 0).
                        let dz = with_data(res, |y| {
                            Ok(g.iter()
                                .zip(y)
                                .map(|(g, &y)| g * if y > 0.0 { 1.0 } else { 0.0 })
                                .collect::<Vec<f32>>())
                        })?;
                        backward(xd, (n, i), wd, o, &dz, want)
                    } else {
                        backward(xd, (n, i), wd, o, g, want)
                    }
                })
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn rand_var(rng: &mut ChaCha8Rng, shape: &[usize]) -> Var {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        Var::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn bits(t: &Tensor) -> Vec<u32> {
        t.flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|x| x.to_bits())
            .collect()
    }

    /// Outputs and gradients are bit for bit those of candle's ops, for batch sizes that
    /// take gemm's one-, two- and many-row paths.
    #[test]
    fn matches_candle_ops_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (n, i, o) in [
            (1, 3, 5),
            (2, 7, 4),
            (3, 16, 9),
            (57, 33, 20),
            (1050, 3, 128),
            (1050, 128, 512),
            (100, 256, 128),
            (100, 128, 1),
            (101, 128, 512),
            (100, 2, 128),
            (100, 3, 128),
            (100, 128, 128),
            (6, 2, 128),
            (5, 3, 128),
            (7, 64, 65),
            (1, 100, 300),
        ] {
            for relu in [false, true] {
                let x = rand_var(&mut rng, &[n, i]);
                let w = rand_var(&mut rng, &[o, i]);
                let b = rand_var(&mut rng, &[o]);
                let proj = Tensor::from_vec(
                    (0..n * o).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
                    (n, o),
                    &Device::Cpu,
                )
                .unwrap();
                let (xt, wt, bt) = (x.as_tensor(), w.as_tensor(), b.as_tensor());
                let mut reference = xt.matmul(&wt.t().unwrap()).unwrap();
                reference = reference.broadcast_add(bt).unwrap();
                if relu {
                    reference = reference.relu().unwrap();
                }
                let fused = xt.apply_op3(wt, bt, LinearOp { relu }).unwrap();
                assert!(bits(&fused) == bits(&reference), "forward {n}x{i}x{o}");
                let g1 = (&reference * &proj)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                let g2 = (&fused * &proj)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .backward()
                    .unwrap();
                for t in [xt, wt, bt] {
                    let (a, c) = (g1.get(t).unwrap(), g2.get(t).unwrap());
                    assert!(bits(a) == bits(c), "gradient {n}x{i}x{o} relu {relu}");
                }
            }
        }
    }

    #[test]
    fn frozen_inputs_get_no_gradient() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let x = rand_var(&mut rng, &[4, 3]);
        let w = rand_var(&mut rng, &[2, 3]).as_detached_tensor();
        let b = rand_var(&mut rng, &[2]).as_detached_tensor();
        let y = x
            .as_tensor()
            .apply_op3(&w, &b, LinearOp { relu: true })
            .unwrap();
        let g = y.sum_all().unwrap().backward().unwrap();
        assert!(g.get(x.as_tensor()).is_some());
        assert!(g.get(&w).is_none() && g.get(&b).is_none());
        let bad = Tensor::zeros((4, 5), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(bad.apply_op3(&w, &b, LinearOp { relu: false }).is_err());
    }
}
