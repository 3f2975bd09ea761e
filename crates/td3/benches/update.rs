//! One complete TD3 update at LSTM-TD3 shapes (batch 100, history 20, 128 units, obs 2,
//! act 1), to compare with `lstm_td3_update_bench.py` (PyTorch); `lstm_l20_episodes` is the
//! same with episode batching (5 whole 20-step episodes, 100 transitions). Run single-threaded:
//! `RAYON_NUM_THREADS=1 cargo bench -p td3 --bench update`.

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use td3::{ActionBounds, Agent, Batching, EncoderKind, ReplayBuffer, Td3Params, Transition};

fn filled_buffer(obs_dim: usize, n: usize) -> ReplayBuffer {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut buf = ReplayBuffer::new(obs_dim, 1, n).expect("buffer");
    let mut o: Vec<f32> = (0..obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    for i in 0..n {
        let next: Vec<f32> = (0..obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let end = i % 20 == 19;
        buf.push(&Transition {
            obs: &o,
            action: &[rng.random_range(-5.0..5.0)],
            reward: rng.random_range(-1.0..1.0),
            next_obs: &next,
            terminated: false,
            truncated: end,
        })
        .expect("push");
        o = next;
    }
    buf
}

fn bench_update(c: &mut Criterion) {
    let buf = filled_buffer(2, 4000);
    let bounds = ActionBounds::uniform(1, -5.0, 5.0).expect("bounds");
    for (label, encoder, l, batching) in [
        ("lstm_l20", EncoderKind::Lstm, 20, Batching::Windows),
        (
            "lstm_l20_episodes",
            EncoderKind::Lstm,
            20,
            Batching::Episodes,
        ),
        ("mlp_l20", EncoderKind::Mlp, 20, Batching::Windows),
        ("plain_l0", EncoderKind::Lstm, 0, Batching::Windows),
    ] {
        let params = Td3Params {
            history_len: l,
            encoder,
            batching,
            ..Td3Params::default()
        };
        let mut agent =
            Agent::new(params.check().expect("config"), 2, bounds.clone()).expect("agent");
        c.bench_function(&format!("td3_update_{label}_b100_h128"), |b| {
            b.iter(|| agent.update_from(&buf).expect("update"))
        });
    }
}

// The macro generates an undocumented `pub fn benches`.
#[allow(missing_docs)]
mod group {
    use super::*;
    criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(8));
    targets = bench_update
    }
}
criterion_main!(group::benches);
