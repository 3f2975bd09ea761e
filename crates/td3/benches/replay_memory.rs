//! Replay memory footprint for 10^6 transitions (obs 2, act 1, 20-step episodes) against the
//! raw bytes of (obs, action, reward, flags), and the cost of sampling one batch.
//! `cargo bench -p td3 --bench replay_memory`.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use td3::{ReplayBuffer, Transition};

fn main() {
    let n = 1_000_000;
    let mut buf = ReplayBuffer::new(2, 1, n).expect("buffer");
    let mut o = [0.0f32, 0.0];
    let t0 = Instant::now();
    for i in 0..n + n / 10 {
        let next = [o[0] + 1.0, (i % 7) as f32];
        let end = i % 20 == 19;
        buf.push(&Transition {
            obs: &o,
            action: &[0.5],
            reward: 1.0,
            next_obs: &next,
            terminated: false,
            truncated: end,
        })
        .expect("push");
        o = if end { [0.0, 0.0] } else { next };
    }
    let push_s = t0.elapsed().as_secs_f64();
    let raw = buf.len() * buf.raw_transition_bytes();
    let mem = buf.memory_bytes();
    println!(
        "replay: {} transitions, {} episodes, {:.2} MB stored vs {:.2} MB raw (ratio {:.3}), push {:.0} ns/transition",
        buf.len(),
        buf.num_episodes(),
        mem as f64 / 1e6,
        raw as f64 / 1e6,
        mem as f64 / raw as f64,
        push_s * 1e9 / (n + n / 10) as f64
    );
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let reps = 200;
    let t0 = Instant::now();
    for _ in 0..reps {
        std::hint::black_box(buf.sample_batch(100, 20, &mut rng).expect("sample"));
    }
    println!(
        "sample_batch(100, l=20): {:.1} us",
        t0.elapsed().as_secs_f64() * 1e6 / reps as f64
    );
}
