//! The cost of one trajectory of a custom-style problem on N qubits: three controls (an
//! Ising chain, diagonal; a transverse field, one-qubit terms; a YY chain, dense) applied in
//! turn for 3N steps, observing every Z_j and Z_j Z_{j+1}, at d = 0 (qsim's fast paths for
//! the first two controls) and d = 0.05 (a fresh perturbation: three dense
//! eigendecompositions per trajectory).
//!
//! ```text
//! cargo run --release -p qenv --example trajectory_cost            # N = 2, 4, 6, 8, 10
//! cargo run --release -p qenv --example trajectory_cost -- 2 4 6   # chosen N
//! ```

use std::time::Instant;

use qenv::Env;

mod common;
use common::problem;

fn main() -> Result<(), qenv::QenvError> {
    let sizes: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let sizes = if sizes.is_empty() {
        vec![2, 4, 6, 8, 10]
    } else {
        sizes
    };
    println!("| N | d | steps | propagators | ms per trajectory | trajectories timed |");
    println!("|---|---|---|---|---|---|");
    for n in sizes {
        for delta in [0.0, 0.05] {
            let mut env = qenv::ControlEnv::new(problem(n, delta).check()?)?;
            let steps = env.spec().horizon;
            // About a second of timing per row, at least two trajectories.
            let mut count = 0u64;
            let start = Instant::now();
            while count < 2 || (start.elapsed().as_secs_f64() < 1.0 && count < 10_000) {
                env.reset(count)?;
                for t in 0..steps {
                    env.step(&[0.1 + 0.01 * t as f64])?;
                }
                count += 1;
            }
            let ms = start.elapsed().as_secs_f64() * 1e3 / count as f64;
            let kinds: Vec<String> = env
                .propagator_kinds()
                .iter()
                .map(|k| format!("{k:?}"))
                .collect();
            println!(
                "| {n} | {delta} | {steps} | {} | {ms:.3} | {count} |",
                kinds.join(", ")
            );
        }
    }
    Ok(())
}
