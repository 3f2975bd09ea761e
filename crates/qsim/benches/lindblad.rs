//! Open-system steps ([`LindbladPropagator`]) against closed-system steps ([`Propagator`]),
//! both followed by the observed Pauli expectations, on the paper's one- and two-qubit
//! tasks; the preparation of the Liouvillian; and a 20-step open trajectory (preparation
//! included) for N = 1..5 (N = 6 with `QSIM_BENCH_N6=1`, about ten minutes).
//!
//! `cargo bench -p qsim --bench lindblad -- --warm-up-time 1 --measurement-time 3`
//!
//! QuTiP's side of the comparison: `python3 crates/qsim/tests/reference/mesolve_step_timing.py`.

// criterion_group! generates an undocumented `pub fn`.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use qsim::{
    CoherenceTimes, Decoherence, DensityMatrix, Hamiltonian, LindbladPropagator, PauliString,
    Propagator, StateVector, expectations, models,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Instant;

struct Task {
    name: &'static str,
    h: [Hamiltonian; 2],
    psi0: StateVector,
    observed: Vec<PauliString>,
    dec: Decoherence,
}

fn strings(labels: &[&str]) -> Vec<PauliString> {
    labels
        .iter()
        .map(|l| PauliString::parse_dense(l).expect("label"))
        .collect()
}

fn one_qubit(delta: f64, rng: &mut ChaCha8Rng, name: &'static str) -> Task {
    let h0 = models::single_qubit_h0();
    let h1 = models::single_qubit_h1();
    let (h0, h1) = if delta > 0.0 {
        (
            h0.with_random_perturbation(delta, rng).expect("dims"),
            h1.with_random_perturbation(delta, rng).expect("dims"),
        )
    } else {
        (h0, h1)
    };
    Task {
        name,
        h: [h0, h1],
        psi0: StateVector::zero(1).expect("1 qubit"),
        observed: strings(&["X", "Z"]),
        dec: Decoherence::uniform(1, CoherenceTimes::new(100.0, 50.0)).expect("valid"),
    }
}

fn two_qubit(delta: f64, rng: &mut ChaCha8Rng, name: &'static str) -> Task {
    let h0 = models::ising_chain(2, 0.5).expect("2 qubits");
    let h1 = models::transverse_field(2).expect("2 qubits");
    let (h0, h1) = if delta > 0.0 {
        (
            h0.with_random_perturbation(delta, rng).expect("dims"),
            h1.with_random_perturbation(delta, rng).expect("dims"),
        )
    } else {
        (h0, h1)
    };
    Task {
        name,
        h: [h0, h1],
        psi0: StateVector::plus(2).expect("2 qubits"),
        observed: strings(&["XI", "ZI", "IX", "IZ", "XX", "ZZ"]),
        dec: Decoherence::uniform(2, CoherenceTimes::new(100.0, 50.0)).expect("valid"),
    }
}

fn durations(rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..64).map(|_| rng.random_range(-5.0..5.0)).collect()
}

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(29);
    let tasks = [
        one_qubit(0.0, &mut rng, "1q_d0"),
        one_qubit(0.1, &mut rng, "1q_d0.1"),
        two_qubit(0.0, &mut rng, "2q_d0"),
        two_qubit(0.05, &mut rng, "2q_d0.05"),
    ];
    let a = durations(&mut rng);
    for task in &tasks {
        let mut out = vec![0.0; task.observed.len()];
        c.bench_function(&format!("step/{}/closed", task.name), |b| {
            let mut props = [
                Propagator::new(&task.h[0]).expect("prop"),
                Propagator::new(&task.h[1]).expect("prop"),
            ];
            let mut psi = task.psi0.clone();
            let mut k = 0usize;
            b.iter(|| {
                props[k & 1]
                    .apply(black_box(a[k & 63]), &mut psi)
                    .expect("dims");
                expectations(&task.observed, &psi, &mut out).expect("dims");
                k += 1;
                out[0]
            })
        });
        c.bench_function(&format!("step/{}/open", task.name), |b| {
            let mut props = [
                LindbladPropagator::new(&task.h[0], &task.dec).expect("prop"),
                LindbladPropagator::new(&task.h[1], &task.dec).expect("prop"),
            ];
            for p in &mut props {
                p.prepare_negative().expect("prep");
            }
            let mut rho = DensityMatrix::from_pure(&task.psi0).expect("rho");
            let mut k = 0usize;
            b.iter(|| {
                props[k & 1]
                    .apply(black_box(a[k & 63]), &mut rho)
                    .expect("dims");
                rho.expectations(&task.observed, &mut out).expect("dims");
                k += 1;
                out[0]
            })
        });
        c.bench_function(&format!("prepare/{}/open_both_signs", task.name), |b| {
            b.iter(|| {
                let mut p =
                    LindbladPropagator::new(black_box(&task.h[0]), &task.dec).expect("prop");
                p.prepare_negative().expect("prep");
                p
            })
        });
    }
    for task in &tasks {
        let p = LindbladPropagator::new(&task.h[0], &task.dec).expect("prop");
        println!("{}: H0 method {:?}", task.name, p.kind());
    }
}

/// One 20-step open trajectory on the spin chain (`-J sum Z Z`, `-sum X`, `J = 1/2`) with
/// a fresh `d = 0.05` perturbation of both Hamiltonians, T1/T2 = (100, 50): build both
/// propagators (both signs), then 20 alternating steps with the observed `X_j, Z_j`.
fn trajectory(n: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let h0 = models::ising_chain(n, 0.5)
        .and_then(|h| h.with_random_perturbation(0.05, &mut rng))
        .expect("h0");
    let h1 = models::transverse_field(n)
        .and_then(|h| h.with_random_perturbation(0.05, &mut rng))
        .expect("h1");
    let dec = Decoherence::uniform(n, CoherenceTimes::new(100.0, 50.0)).expect("valid");
    let observed: Vec<PauliString> = (0..n)
        .flat_map(|q| {
            [qsim::Pauli::X, qsim::Pauli::Z].map(|p| PauliString::single(n, q, p).expect("qubit"))
        })
        .collect();
    let mut out = vec![0.0; observed.len()];
    let start = Instant::now();
    let mut props = [
        LindbladPropagator::new(&h0, &dec).expect("prop"),
        LindbladPropagator::new(&h1, &dec).expect("prop"),
    ];
    for p in &mut props {
        p.prepare_negative().expect("prep");
    }
    let prep = start.elapsed().as_secs_f64();
    let mut rho = DensityMatrix::from_pure(&StateVector::plus(n).expect("n")).expect("rho");
    let steps_start = Instant::now();
    let mut sink = 0.0;
    for k in 0..20 {
        let a = rng.random_range(-5.0..5.0);
        props[k % 2].apply(a, &mut rho).expect("dims");
        rho.expectations(&observed, &mut out).expect("dims");
        sink += out[0];
    }
    let steps = steps_start.elapsed().as_secs_f64();
    println!(
        "trajectory N = {n}: preparation (H0, H1, both signs) {:.4} s, 20 steps {:.4} s \
         ({:.1} us/step), total {:.4} s; methods {:?} / {:?}; purity {:.4} [checksum {sink:.3}]",
        prep,
        steps,
        steps / 20.0 * 1e6,
        prep + steps,
        props[0].kind(),
        props[1].kind(),
        rho.purity()
    );
}

fn trajectories(_c: &mut Criterion) {
    let max = if std::env::var("QSIM_BENCH_N6").is_ok_and(|v| v == "1") {
        6
    } else {
        5
    };
    for n in 1..=max {
        trajectory(n);
    }
}

criterion_group!(benches, bench, trajectories);
criterion_main!(benches);
