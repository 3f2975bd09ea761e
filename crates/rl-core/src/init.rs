//! Weight initialisation shared by the network crates.

use rand::Rng;

/// PyTorch's default bound for a layer with `fan_in` inputs: `1 / sqrt(fan_in)` (1 for
/// `fan_in = 0`).
pub fn fan_in_bound(fan_in: usize) -> f32 {
    1.0 / (fan_in.max(1) as f32).sqrt()
}

/// `n` draws from `U[-bound, bound]`, in order, from `rng`: the initial weights of
/// `torch.nn.Linear` and `torch.nn.LSTM` for `bound =` [`fan_in_bound`]. The networks of
/// `td3` and `drl` both draw their weights here, so the same seed gives the same weights
/// in either.
pub fn uniform_init<R: Rng + ?Sized>(n: usize, bound: f32, rng: &mut R) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-bound..=bound)).collect()
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    #[test]
    fn draws_stay_in_bounds_and_repeat() {
        let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut b = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let x = super::uniform_init(1000, 0.25, &mut a);
        assert_eq!(x, super::uniform_init(1000, 0.25, &mut b));
        assert!(x.iter().all(|v| v.abs() <= 0.25));
        assert!(x.iter().any(|v| *v > 0.2) && x.iter().any(|v| *v < -0.2));
        assert_eq!(super::fan_in_bound(16), 0.25);
        assert_eq!(super::fan_in_bound(0), 1.0);
    }
}
