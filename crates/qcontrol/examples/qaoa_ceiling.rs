//! How much could feedback add on 6-qubit QAOA (p = 5)? The clairvoyant ceiling (each
//! perturbation known and optimised for) beside the ensemble-robust open-loop optimum, with
//! the local search started from the two TQA optima only and from those plus random starts.
//!
//! `cargo run -p qcontrol --example qaoa_ceiling [-- D [N [STARTS]]]` (defaults 0.05, 24
//! perturbations, 30 random starts of U(-1.5, 1.5) durations).

use qcontrol::{
    ControlProblem, Ensemble, GrapeConfig, TqaConfig, clairvoyant_open_loop, evaluate_open_loop,
    grape_ensemble, tqa,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

fn arg<T: std::str::FromStr>(i: usize, default: T) -> T {
    std::env::args()
        .nth(i)
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

fn main() -> qcontrol::Result<()> {
    let (delta, n, random_starts): (f64, usize, usize) = (arg(1, 0.05), arg(2, 24), arg(3, 30));
    // The same seeds as `qrl baseline tqa` (training ensemble 2022 ^ 0xE75E, evaluation
    // 424242), so the robust optimum and the perturbations are the same.
    let (train_seed, eval_seed) = (2022 ^ 0xE75E, 424242);
    let problem = ControlProblem::qaoa6(5)?;
    let cfg = GrapeConfig::default();
    let nominal = tqa(&problem, &TqaConfig::default())?.coefficients;
    let mut ensemble = Ensemble::sampled(&problem, delta, 24, train_seed)?;
    let robust = grape_ensemble(&mut ensemble, &nominal, &cfg)?.controls;
    let open = evaluate_open_loop(&problem, &robust, delta, n, eval_seed)?;
    let optima = vec![robust, nominal];
    let local = clairvoyant_open_loop(&problem, &optima, delta, n, eval_seed, &cfg)?;
    // Small random durations: QAOA's good circuits have |gamma|, |beta| below about 1.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut starts = optima.clone();
    starts.extend((0..random_starts).map(|_| {
        problem
            .random_controls(&mut rng)
            .iter()
            .map(|t| 0.3 * t)
            .collect::<Vec<f64>>()
    }));
    let multi = clairvoyant_open_loop(&problem, &starts, delta, n, eval_seed, &cfg)?;
    println!("qaoa6, p = 5, d = {delta}, {n} perturbations (evaluation seed {eval_seed}):");
    let rows = [
        ("robust TQA, open loop".to_string(), open),
        ("clairvoyant from the two TQA optima".to_string(), local),
        (
            format!("clairvoyant from those + {random_starts} random starts"),
            multi,
        ),
    ];
    for (label, s) in rows {
        println!("  {label:<48} {:.6} ± {:.6}", s.mean, s.std);
    }
    Ok(())
}
