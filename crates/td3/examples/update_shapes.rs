//! Times TD3 updates with episode batching at a chosen shape, for the trade-off between
//! batch size and update count (`docs/benchmarks.md`, "Time to result").
//!
//! `RAYON_NUM_THREADS=1 cargo run --release -p td3 --example update_shapes -- OBS HIDDEN EPISODE BATCH [UPDATES [THREADS [WIDTH]]]`
//! (defaults: the 6-qubit QAOA quick preset, 15 64 10 64 200 2 128; WIDTH is that of the
//! pre-encoder, current-feature and combination layers). Prints the median time per
//! update and per replayed transition.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use td3::{ActionBounds, Agent, Batching, Td3Params, Transition};

fn main() -> td3::Result<()> {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|s| s.parse().ok())
        .collect();
    let get = |i: usize, d: usize| a.get(i).copied().unwrap_or(d);
    let (obs, hidden, episode, batch, n) =
        (get(0, 15), get(1, 64), get(2, 10), get(3, 64), get(4, 200));
    let (threads, width) = (get(5, 2), get(6, 128));
    let params = Td3Params {
        history_len: episode,
        hidden,
        batch_size: batch,
        batching: Batching::Episodes,
        buffer_capacity: 10_000,
        actor_lr: 3e-4,
        critic_lr: 1e-3,
        threads,
        mem_pre_layers: vec![width],
        cur_layers: vec![width, width],
        comb_layers: vec![width],
        ..Td3Params::default()
    };
    let mut agent = Agent::new(params.check()?, obs, ActionBounds::uniform(1, 0.0, 1.0)?)?;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut o: Vec<f32> = (0..obs).map(|_| rng.random_range(-1.0..1.0)).collect();
    for i in 0..10_000 {
        let next: Vec<f32> = (0..obs).map(|_| rng.random_range(-1.0..1.0)).collect();
        agent.record(&Transition {
            obs: &o,
            action: &[rng.random_range(0.0..1.0)],
            reward: rng.random_range(-1.0..1.0),
            next_obs: &next,
            terminated: i % episode == episode - 1,
            truncated: false,
        })?;
        o = next;
    }
    for _ in 0..4 {
        agent.update()?;
    }
    let mut times = Vec::with_capacity(n);
    for _ in 0..n {
        let t = Instant::now();
        agent.update()?;
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    println!(
        "obs {obs} hidden {hidden} width {width} episode {episode} batch {batch} threads {threads}: {:.3} ms/update, {:.2} us per replayed transition",
        median * 1e3,
        median * 1e6 / batch as f64
    );
    Ok(())
}
