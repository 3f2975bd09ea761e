//! Seeds derived by hashing, so that any episode of a run can be replayed on its own.

/// SplitMix64 finaliser: a cheap, well-mixed hash of a 64-bit integer (Vigna's
/// `splitmix64.c`: the output of the generator whose state is `x`).
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The seed of training episode `index` of a run seeded with `run_seed`.
///
/// Derived by hashing rather than drawn from a stream, so a resumed run reproduces the
/// same environments without saving any environment RNG state.
pub fn trajectory_seed(run_seed: u64, index: usize) -> u64 {
    splitmix64(run_seed ^ splitmix64(index as u64 ^ 0x5151_7a7a_0000_0001))
}

/// The seed of evaluation episode `index` of an evaluation seeded with `seed`:
/// `splitmix64(seed ^ splitmix64(index))`. The same seed gives every policy the same
/// episodes, so comparisons are paired.
pub fn episode_seed(seed: u64, index: u64) -> u64 {
    splitmix64(seed ^ splitmix64(index))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_value_and_distinct_seeds() {
        // Vigna's splitmix64.c: the first output of the generator seeded with 0.
        assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
        assert_eq!(trajectory_seed(1, 5), trajectory_seed(1, 5));
        assert_ne!(trajectory_seed(1, 5), trajectory_seed(1, 6));
        assert_ne!(trajectory_seed(1, 5), trajectory_seed(2, 5));
        let mut s: Vec<u64> = (0..100).map(|k| episode_seed(7, k)).collect();
        s.sort_unstable();
        s.dedup();
        assert_eq!(s.len(), 100);
    }
}
