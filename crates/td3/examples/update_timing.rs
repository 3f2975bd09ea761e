//! Times TD3 updates at LSTM-TD3 shapes (batch 100, history 20, 128 units, obs 2, act 1).
//! `RAYON_NUM_THREADS=1 cargo run --release -p td3 --example update_timing [updates] [lstm|mlp]`

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use td3::{ActionBounds, Agent, EncoderKind, ReplayBuffer, Td3Params, Transition};

fn main() -> td3::Result<()> {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(40);
    let encoder = match args.next().as_deref() {
        Some("mlp") => EncoderKind::Mlp,
        _ => EncoderKind::Lstm,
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
        ..Td3Params::default()
    };
    let mut agent = Agent::new(params.check()?, 2, ActionBounds::uniform(1, -5.0, 5.0)?)?;
    for _ in 0..4 {
        agent.update(&buf)?;
    }
    let t0 = Instant::now();
    for _ in 0..n {
        agent.update(&buf)?;
    }
    let dt = t0.elapsed().as_secs_f64() / n as f64;
    println!(
        "td3 {encoder:?}: {:.1} ms/update, {:.2} updates/s",
        dt * 1e3,
        1.0 / dt
    );
    Ok(())
}
