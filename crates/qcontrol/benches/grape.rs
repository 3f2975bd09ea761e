//! One GRAPE objective + exact gradient evaluation at 6 qubits, p = 5 (10 steps).
// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use qcontrol::{ControlProblem, Ensemble};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let problem = ControlProblem::qaoa6(5).expect("the qaoa6 preset is valid");
    let controls = problem.random_controls(&mut ChaCha8Rng::seed_from_u64(1));
    let mut grad = vec![0.0; controls.len()];

    // Nominal: H0 diagonal (phases), H1 = -sum x (single-qubit rotations).
    let mut nominal = Ensemble::nominal(&problem).expect("nominal ensemble");
    c.bench_function("grape_gradient_qaoa6_p5_nominal", |b| {
        b.iter(|| black_box(nominal.value_and_gradient(black_box(&controls), &mut grad)))
    });

    // One perturbed member (d = 0.01): both Hamiltonians dense, eigen propagators.
    let mut perturbed = Ensemble::sampled(&problem, 0.01, 1, 2).expect("perturbed ensemble");
    c.bench_function("grape_gradient_qaoa6_p5_perturbed", |b| {
        b.iter(|| black_box(perturbed.value_and_gradient(black_box(&controls), &mut grad)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
