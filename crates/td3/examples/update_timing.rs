//! Times TD3 updates at LSTM-TD3 shapes (batch 100, history 20, 128 units, obs 2, act 1).
//! `RAYON_NUM_THREADS=1 cargo run --release -p td3 --example update_timing [updates] [lstm|mlp] [windows|episodes]`
//!
//! Prints the mean and the median time per update (the median is robust to a loaded
//! machine), and a checksum of the final online weights so that two builds can be checked
//! for bit-identical training.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use td3::{ActionBounds, Agent, Batching, EncoderKind, ReplayBuffer, Td3Params, Transition};

fn main() -> td3::Result<()> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(40);
    let encoder = match args.next().as_deref() {
        Some("mlp") => EncoderKind::Mlp,
        _ => EncoderKind::Lstm,
    };
    let batching = match args.next().as_deref() {
        Some("episodes") => Batching::Episodes,
        _ => Batching::Windows,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut buf = ReplayBuffer::new(2, 1, 4000)?;
    let mut o = [0.0f32, 0.0];
    for i in 0..4000 {
        let next = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        buf.push(&Transition {
            obs: &o,
            action: &[rng.random_range(-5.0..5.0)],
            reward: rng.random_range(-1.0..1.0),
            next_obs: &next,
            terminated: false,
            truncated: i % 20 == 19,
        })?;
        o = next;
    }
    let params = Td3Params {
        encoder,
        batching,
        ..Td3Params::default()
    };
    let mut agent = Agent::new(params.check()?, 2, ActionBounds::uniform(1, -5.0, 5.0)?)?;
    for _ in 0..4 {
        agent.update_from(&buf)?;
    }
    // Pairs of updates (one with and one without the delayed actor step).
    let mut pairs = Vec::with_capacity(n.div_ceil(2));
    let t0 = Instant::now();
    for _ in 0..n.div_ceil(2) {
        let t = Instant::now();
        agent.update_from(&buf)?;
        agent.update_from(&buf)?;
        pairs.push(t.elapsed().as_secs_f64() / 2.0);
    }
    let dt = t0.elapsed().as_secs_f64() / (2 * pairs.len()) as f64;
    pairs.sort_by(f64::total_cmp);
    let median = pairs[pairs.len() / 2];
    let mut checksum = 0u64;
    for w in agent.named_weights(false)?.values() {
        for x in w.flatten_all()?.to_vec1::<f32>()? {
            checksum = checksum.rotate_left(5) ^ u64::from(x.to_bits());
        }
    }
    println!(
        "td3 {encoder:?} {batching:?}: {:.2} ms/update mean, {:.2} ms/update median, {:.2} updates/s, weights {checksum:016x}",
        dt * 1e3,
        median * 1e3,
        1.0 / dt
    );
    Ok(())
}
