//! One GRAPE objective + exact gradient evaluation: at 6 qubits, p = 5 (10 steps), and on
//! the 20-step two-qubit preset, closed against open (T1 = 100, T2 = 50 on both qubits).
// criterion_group! generates an undocumented public function.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use qcontrol::{ControlProblem, Ensemble};
use qsim::{CoherenceTimes, Decoherence};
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

fn bench_open(c: &mut Criterion) {
    let closed = ControlProblem::two_qubit().expect("the two-qubit preset is valid");
    let dec = Decoherence::uniform(2, CoherenceTimes::new(100.0, 50.0)).expect("valid times");
    let open = closed
        .clone()
        .with_decoherence(Some(dec))
        .expect("two qubits with decoherence");
    let controls = closed.random_controls(&mut ChaCha8Rng::seed_from_u64(1));
    let mut grad = vec![0.0; controls.len()];
    for (name, problem) in [("closed", &closed), ("open", &open)] {
        // Nominal: H0 = -1/2 z1 z2 (diagonal), H1 = -x1 - x2 (one-body) when closed.
        let mut nominal = Ensemble::nominal(problem).expect("nominal ensemble");
        c.bench_function(&format!("grape_gradient_two_qubit_20_{name}"), |b| {
            b.iter(|| black_box(nominal.value_and_gradient(black_box(&controls), &mut grad)))
        });
        // The forward pass alone (the figure of merit, no gradient).
        c.bench_function(&format!("grape_value_two_qubit_20_{name}"), |b| {
            b.iter(|| black_box(nominal.value(black_box(&controls))))
        });
        // One perturbed member (d = 0.05): dense complex Hamiltonians.
        let mut perturbed = Ensemble::sampled(problem, 0.05, 1, 2).expect("perturbed ensemble");
        c.bench_function(
            &format!("grape_gradient_two_qubit_20_{name}_perturbed"),
            |b| b.iter(|| black_box(perturbed.value_and_gradient(black_box(&controls), &mut grad))),
        );
    }
}

criterion_group!(benches, bench, bench_open);
criterion_main!(benches);
