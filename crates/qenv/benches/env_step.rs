//! Environment steps per second for each preset, single and batched.
//!
//! Each iteration runs whole trajectories (reset + 2p steps, so a fresh perturbation and
//! its two eigendecompositions are included when d > 0); the throughput is in steps, so
//! criterion's "elem/s" is steps/s. Compare with
//! `python3 ../shared/reference/qaoa6_env_step_bench.py` (the NumPy anchor beside the workspace, qaoa6 at d = 0.01).

// criterion's macros generate undocumented public functions.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use qenv::{BatchEnv, ControlEnv, Env, EnvParams, TwoQubitObservables, presets};

fn presets_to_bench() -> Vec<(&'static str, EnvParams)> {
    vec![
        ("single_qubit_d0.1", presets::single_qubit(0.1)),
        (
            "two_qubit_d0.01",
            presets::two_qubit(0.01, TwoQubitObservables::O),
        ),
        ("qaoa6_d0", presets::qaoa6(0.0)),
        ("qaoa6_d0.01", presets::qaoa6(0.01)),
        // One perturbation for all trajectories: the per-step cost without the two
        // eigendecompositions a fresh perturbation needs at every reset.
        ("qaoa6_d0.01_fixed", {
            let mut p = presets::qaoa6(0.01);
            p.perturbation = qenv::PerturbationMode::FixedSeed { seed: 1 };
            p
        }),
    ]
}

fn actions(horizon: usize) -> Vec<f64> {
    // Deterministic durations spread over [-5, 5].
    (0..horizon)
        .map(|t| 5.0 * ((t as f64 * 1.7).sin()))
        .collect()
}

fn single(c: &mut Criterion) {
    let mut group = c.benchmark_group("single");
    for (name, params) in presets_to_bench() {
        let cfg = params.check().expect("preset is valid");
        let horizon = cfg.horizon();
        let acts = actions(horizon);
        let mut env = ControlEnv::new(cfg).expect("env builds");
        let mut seed = 0u64;
        group.throughput(Throughput::Elements(horizon as u64));
        group.bench_function(name, |b| {
            b.iter(|| {
                seed += 1;
                env.reset(seed).expect("reset");
                for &a in &acts {
                    black_box(env.step(&[a]).expect("step"));
                }
            })
        });
    }
    group.finish();
}

fn batched(c: &mut Criterion) {
    const K: usize = 64;
    let mut group = c.benchmark_group("batch64");
    for (name, params) in presets_to_bench() {
        let cfg = params.check().expect("preset is valid");
        let horizon = cfg.horizon();
        let acts = actions(horizon);
        let mut batch = BatchEnv::new(&cfg, K).expect("batch builds");
        let mut round = 0u64;
        group.throughput(Throughput::Elements((K * horizon) as u64));
        group.bench_function(name, |b| {
            b.iter(|| {
                round += 1;
                let seeds: Vec<u64> = (0..K as u64).map(|i| round * K as u64 + i).collect();
                batch.reset(&seeds).expect("reset");
                for &a in &acts {
                    let step_actions = vec![vec![a]; K];
                    black_box(batch.step(&step_actions).expect("step"));
                }
            })
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = single, batched
}
criterion_main!(benches);
