//! Hot paths of the 6-qubit QAOA environment (paper Section IV.C). The ratio against the
//! NumPy reference `../shared/reference/qaoa6_env_step_bench.py` (beside the workspace) is
//! measured in one process by the workspace's `cargo bench --bench side_by_side -- env`.
//!
//! `RAYON_NUM_THREADS=1 cargo bench -p qsim --bench qaoa6 -- --warm-up-time 1 --measurement-time 3`

// criterion_group! generates an undocumented `pub fn`.
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use qsim::{
    ChebyshevPropagator, Hamiltonian, PauliString, Propagator, StateVector, expectations, models,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Instant;

const N: usize = 6;
const P: usize = 5;
const DELTA: f64 = 0.01;

fn zz_strings() -> Vec<PauliString> {
    models::zz_pairs(N)
        .iter()
        .map(|p| PauliString::zz(N, p.first, p.second).expect("valid pair"))
        .collect()
}

fn hamiltonians(rng: &mut ChaCha8Rng) -> (Hamiltonian, Hamiltonian) {
    let w = models::random_weights(N, rng);
    (
        models::weighted_zz(N, &w).expect("15 weights"),
        models::transverse_field(N).expect("6 qubits"),
    )
}

/// One trajectory: fresh perturbations of H0 and H1, two eigendecompositions, 2p steps
/// with the 15 <Z_j Z_k> after each. Returns a checksum so nothing is optimised away.
fn trajectory(
    h0: &Hamiltonian,
    h1: &Hamiltonian,
    zz: &[PauliString],
    psi0: &StateVector,
    psi: &mut StateVector,
    obs: &mut [f64],
    rng: &mut ChaCha8Rng,
) -> f64 {
    let mut props = [
        Propagator::new(&h0.with_random_perturbation(DELTA, rng).expect("dims")).expect("eig"),
        Propagator::new(&h1.with_random_perturbation(DELTA, rng).expect("dims")).expect("eig"),
    ];
    psi.copy_from(psi0).expect("same dims");
    let mut acc = 0.0;
    for t in 0..2 * P {
        let a = rng.random_range(-5.0..5.0);
        props[t % 2].apply(a, psi).expect("dims");
        expectations(zz, psi, obs).expect("dims");
        acc += obs[0];
    }
    acc
}

/// The same trajectory with [`ChebyshevPropagator`] (no eigendecomposition).
fn trajectory_chebyshev(
    h0: &Hamiltonian,
    h1: &Hamiltonian,
    zz: &[PauliString],
    psi0: &StateVector,
    psi: &mut StateVector,
    obs: &mut [f64],
    rng: &mut ChaCha8Rng,
) -> f64 {
    let mut props = [
        ChebyshevPropagator::new(&h0.with_random_perturbation(DELTA, rng).expect("dims"))
            .expect("dims"),
        ChebyshevPropagator::new(&h1.with_random_perturbation(DELTA, rng).expect("dims"))
            .expect("dims"),
    ];
    psi.copy_from(psi0).expect("same dims");
    let mut acc = 0.0;
    for t in 0..2 * P {
        let a = rng.random_range(-5.0..5.0);
        props[t % 2].apply(a, psi).expect("dims");
        expectations(zz, psi, obs).expect("dims");
        acc += obs[0];
    }
    acc
}

/// User + system CPU time of the calling thread (Linux only; 10 ms resolution).
fn thread_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    let rest = stat.get(stat.rfind(')')? + 2..)?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    // Clock ticks; USER_HZ is 100 on Linux.
    Some((utime + stime) / 100.0)
}

fn bench(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (h0, h1) = hamiltonians(&mut rng);
    let zz = zz_strings();
    let psi0 = StateVector::plus(N).expect("6 qubits");
    let mut psi = psi0.clone();
    let mut obs = vec![0.0; zz.len()];
    let hd = h0.with_random_perturbation(DELTA, &mut rng).expect("dims");

    c.bench_function("qaoa6/zz15_expectations", |b| {
        let s = StateVector::haar_random(N, &mut rng).expect("6 qubits");
        b.iter(|| expectations(black_box(&zz), black_box(&s), &mut obs).expect("dims"))
    });
    c.bench_function("qaoa6/apply_eigen_d64", |b| {
        let mut p = Propagator::new(&hd).expect("eig");
        b.iter(|| p.apply(black_box(1.7), &mut psi).expect("dims"))
    });
    c.bench_function("qaoa6/perturbation_draw_d64", |b| {
        b.iter(|| h1.with_random_perturbation(DELTA, &mut rng).expect("dims"))
    });
    c.bench_function("qaoa6/eigendecomposition_d64", |b| {
        b.iter(|| Propagator::new(black_box(&hd)).expect("eig"))
    });
    c.bench_function("qaoa6/trajectory_p5", |b| {
        b.iter(|| trajectory(&h0, &h1, &zz, &psi0, &mut psi, &mut obs, &mut rng))
    });
    c.bench_function("qaoa6/apply_chebyshev_d64_t2.5", |b| {
        let mut p = ChebyshevPropagator::new(&hd).expect("dims");
        b.iter(|| p.apply(black_box(2.5), &mut psi).expect("dims"))
    });
    c.bench_function("qaoa6/trajectory_p5_chebyshev", |b| {
        b.iter(|| trajectory_chebyshev(&h0, &h1, &zz, &psi0, &mut psi, &mut obs, &mut rng))
    });

    // Amortised per-step figures (the reference script reports us/step). The machine may
    // be shared, so also report this thread's CPU time, which load inflates less.
    type Trajectory = fn(
        &Hamiltonian,
        &Hamiltonian,
        &[PauliString],
        &StateVector,
        &mut StateVector,
        &mut [f64],
        &mut ChaCha8Rng,
    ) -> f64;
    let variants: [(&str, Trajectory); 2] =
        [("eigen", trajectory), ("chebyshev", trajectory_chebyshev)];
    for (name, run) in variants {
        let reps = 1000;
        let cpu0 = thread_cpu_seconds();
        let start = Instant::now();
        let mut sink = 0.0;
        for _ in 0..reps {
            sink += run(&h0, &h1, &zz, &psi0, &mut psi, &mut obs, &mut rng);
        }
        let steps = (reps * 2 * P) as f64;
        let per_step = start.elapsed().as_secs_f64() * 1e6 / steps;
        let cpu = match (cpu0, thread_cpu_seconds()) {
            (Some(a), Some(b)) => format!("{:.2}", (b - a) * 1e6 / steps),
            _ => "n/a".to_string(),
        };
        println!(
            "qaoa6 amortised ({name}): {per_step:.2} us/step wall, {cpu} us/step thread CPU \
             (d = {DELTA}, p = {P}) [checksum {sink:.3}]"
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
