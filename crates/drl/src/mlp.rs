//! A plain multilayer perceptron on candle with seeded initial weights.
//!
//! candle's CPU random number generator cannot be seeded, so every weight is drawn here
//! from a [`ChaCha8Rng`] with PyTorch's default `nn.Linear` initialisation
//! `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` (weights and biases), and then wrapped in a candle
//! [`Var`]. Same seed, same weights, on every machine.

use candle_core::{Device, Tensor, Var};
use rand_chacha::ChaCha8Rng;

use crate::error::{Result, check_finite, check_len};

/// One fully connected layer `y = x W^T + b` (`W`: `[out, in]`, PyTorch layout).
#[derive(Debug)]
struct Layer {
    w: Var,
    b: Var,
}

fn uniform(shape: &[usize], bound: f32, rng: &mut ChaCha8Rng) -> Result<Var> {
    let n: usize = shape.iter().product();
    let data = rl_core::uniform_init(n, bound, rng);
    Ok(Var::from_tensor(&Tensor::from_vec(
        data,
        shape,
        &Device::Cpu,
    )?)?)
}

/// `in -> hidden[0] -> ... -> out`, ReLU after every hidden layer, a linear output layer.
///
/// Not `Clone`: candle variables share their storage, so a clone would alias the weights;
/// build a second network and [`Mlp::copy_from`] instead.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<Layer>,
    in_dim: usize,
    out_dim: usize,
}

impl Mlp {
    /// A network with freshly drawn weights. Sizes must be `>= 1` (the agents' configs
    /// check this before building).
    pub fn new(
        in_dim: usize,
        hidden: &[usize],
        out_dim: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let mut sizes = Vec::with_capacity(hidden.len() + 2);
        sizes.push(in_dim);
        sizes.extend_from_slice(hidden);
        sizes.push(out_dim);
        let layers = sizes
            .windows(2)
            .map(|w| {
                let (fan_in, fan_out) = (w[0], w[1]);
                let bound = rl_core::fan_in_bound(fan_in);
                Ok(Layer {
                    w: uniform(&[fan_out, fan_in], bound, rng)?,
                    b: uniform(&[fan_out], bound, rng)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            layers,
            in_dim,
            out_dim,
        })
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.in_dim
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// Every parameter, layer by layer (weight then bias), for an optimiser.
    pub fn vars(&self) -> Vec<Var> {
        self.layers
            .iter()
            .flat_map(|l| [l.w.clone(), l.b.clone()])
            .collect()
    }

    /// Number of scalar parameters.
    pub fn n_params(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.w.elem_count() + l.b.elem_count())
            .sum()
    }

    fn run(&self, x: &Tensor, track: bool) -> Result<Tensor> {
        let mut x = x.clone();
        let last = self.layers.len().saturating_sub(1);
        for (i, l) in self.layers.iter().enumerate() {
            let (w, b) = if track {
                (l.w.as_tensor().clone(), l.b.as_tensor().clone())
            } else {
                (l.w.as_detached_tensor(), l.b.as_detached_tensor())
            };
            x = x.matmul(&w.t()?)?.broadcast_add(&b)?;
            if i < last {
                x = x.relu()?;
            }
        }
        Ok(x)
    }

    /// Forward pass on a batch `[N, in]` that records the autograd graph (training).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.run(x, true)
    }

    /// Forward pass with the parameters treated as constants (targets, acting).
    pub fn forward_detached(&self, x: &Tensor) -> Result<Tensor> {
        self.run(x, false)
    }

    /// The outputs for `rows` inputs packed row-major in `x` (`rows * in_dim` values,
    /// checked), without autograd.
    pub fn eval_rows(&self, x: &[f32], rows: usize) -> Result<Vec<Vec<f32>>> {
        check_len("network input", rows * self.in_dim, x.len())?;
        check_finite("network input", x)?;
        let t = Tensor::from_slice(x, (rows, self.in_dim), &Device::Cpu)?;
        Ok(self.forward_detached(&t)?.to_vec2::<f32>()?)
    }

    /// The output for one input (checked), without autograd.
    pub fn eval_one(&self, x: &[f32]) -> Result<Vec<f32>> {
        Ok(self.eval_rows(x, 1)?.pop().unwrap_or_default())
    }

    /// Copies every parameter of `other` into `self` (a hard target-network update). The
    /// two must have the same layout.
    pub fn copy_from(&self, other: &Mlp) -> Result<()> {
        check_len("layers", self.layers.len(), other.layers.len())?;
        for (a, b) in self.layers.iter().zip(&other.layers) {
            a.w.set(&b.w.as_detached_tensor())?;
            a.b.set(&b.b.as_detached_tensor())?;
        }
        Ok(())
    }

    /// All parameters flattened, layer by layer (weight then bias): for tests and
    /// fingerprints.
    pub fn flat_params(&self) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(self.n_params());
        for l in &self.layers {
            out.extend(l.w.as_tensor().flatten_all()?.to_vec1::<f32>()?);
            out.extend(l.b.as_tensor().flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_chacha::rand_core::SeedableRng;

    #[test]
    fn weights_are_seeded_and_bounded() {
        let a = Mlp::new(4, &[8], 3, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let b = Mlp::new(4, &[8], 3, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let c = Mlp::new(4, &[8], 3, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
        let (pa, pb, pc) = (
            a.flat_params().unwrap(),
            b.flat_params().unwrap(),
            c.flat_params().unwrap(),
        );
        assert_eq!(pa, pb);
        assert_ne!(pa, pc);
        assert_eq!(pa.len(), 4 * 8 + 8 + 8 * 3 + 3);
        assert_eq!(a.n_params(), pa.len());
        // First layer: bound 1/sqrt(4) = 0.5; second: 1/sqrt(8).
        assert!(pa[..40].iter().all(|w| w.abs() <= 0.5));
        assert!(pa[40..].iter().all(|w| w.abs() <= 1.0 / 8f32.sqrt()));
    }

    #[test]
    fn forward_matches_a_hand_computation() {
        let net = Mlp::new(2, &[3], 1, &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
        let p = net.flat_params().unwrap();
        let (w1, b1, w2, b2) = (&p[0..6], &p[6..9], &p[9..12], p[12]);
        let x = [0.3f32, -0.7];
        let mut y = b2;
        for j in 0..3 {
            let h = (w1[2 * j] * x[0] + w1[2 * j + 1] * x[1] + b1[j]).max(0.0);
            y += w2[j] * h;
        }
        let out = net.eval_one(&x).unwrap();
        assert!((out[0] - y).abs() < 1e-6, "{} vs {y}", out[0]);
        assert!(net.eval_one(&[0.0]).is_err());
        assert!(net.eval_one(&[0.0, f32::INFINITY]).is_err());
    }

    #[test]
    fn copy_from_makes_networks_equal() {
        let a = Mlp::new(3, &[4, 4], 2, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        let b = Mlp::new(3, &[4, 4], 2, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
        b.copy_from(&a).unwrap();
        assert_eq!(a.flat_params().unwrap(), b.flat_params().unwrap());
        let c = Mlp::new(3, &[4], 2, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
        assert!(c.copy_from(&a).is_err());
    }
}
