//! Reproduces the field notes' open-loop anchors and the TQA rows of Table 3.
//!
//! `cargo run -p qcontrol --release --example anchors` (about a minute on one core).

use qcontrol::{
    ControlProblem, Ensemble, GrapeConfig, QAOA6_INSTANCE_SEED, TqaConfig, evaluate_open_loop,
    grape, grape_ensemble, qaoa_weights, tqa,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

/// Training members, random starts, fresh test perturbations and seeds of the anchors.
const MEMBERS: usize = 24;
const STARTS: usize = 8;
const TEST: usize = 500;
const TRAIN_SEED: u64 = 100;
const TEST_SEED: u64 = 200;

fn anchors(name: &str, problem: &ControlProblem, deltas: &[f64]) -> qcontrol::Result<()> {
    let cfg = GrapeConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let starts: Vec<Vec<f64>> = (0..STARTS)
        .map(|_| problem.random_controls(&mut rng))
        .collect();
    let nominal = starts
        .iter()
        .map(|c| grape(problem, c, &cfg))
        .collect::<qcontrol::Result<Vec<_>>>()?;
    let best_nominal = nominal.iter().map(|r| r.value).fold(f64::MIN, f64::max);
    println!("{name}: nominal GRAPE at d = 0, best of {STARTS} starts: F = {best_nominal:.6}");
    println!(
        "{name}:   d    robust(best train)  robust(mean of starts)  nominal(mean of starts)  nominal(min..max)"
    );
    for &d in deltas {
        let mut ens = Ensemble::sampled(problem, d, MEMBERS, TRAIN_SEED)?;
        let mut robust = Vec::new();
        for c in &starts {
            let r = grape_ensemble(&mut ens, c, &cfg)?;
            let test = evaluate_open_loop(problem, &r.controls, d, TEST, TEST_SEED)?;
            robust.push((r.value, test.mean));
        }
        let best = robust
            .iter()
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map(|x| x.1)
            .unwrap_or(f64::NAN);
        let robust_mean = robust.iter().map(|x| x.1).sum::<f64>() / STARTS as f64;
        let nom: Vec<f64> = nominal
            .iter()
            .map(|r| evaluate_open_loop(problem, &r.controls, d, TEST, TEST_SEED).map(|s| s.mean))
            .collect::<qcontrol::Result<_>>()?;
        let nom_mean = nom.iter().sum::<f64>() / STARTS as f64;
        let (lo, hi) = nom
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
        println!(
            "{name}: {d:5}  {best:.4}              {robust_mean:.4}                  {nom_mean:.4}                   {lo:.4}..{hi:.4}"
        );
    }
    Ok(())
}

fn tqa_table(label: &str, seed: u64) -> qcontrol::Result<()> {
    let w = qaoa_weights(6, seed);
    println!("TQA on qaoa6, instance seed {seed} ({label}):");
    let p5 = ControlProblem::qaoa(6, &w, 5)?;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let random: Vec<f64> = (0..1000)
        .map(|_| p5.evaluate(&p5.random_controls(&mut rng)))
        .collect::<qcontrol::Result<_>>()?;
    let p1 = tqa(&ControlProblem::qaoa(6, &w, 1)?, &TqaConfig::default())?;
    println!(
        "  R of |+>^6 {:.3}; mean R of 1000 random p=5 controls {:.3}; p=1 TQA+L-BFGS {:.3}",
        p5.evaluate(&[0.0; 10])?,
        random.iter().sum::<f64>() / random.len() as f64,
        p1.optimized.value
    );
    println!("  p   dt     R(TQA init)  R(optimised)  total duration  status");
    for p in [5, 7, 9, 11, 13, 15] {
        let prob = ControlProblem::qaoa(6, &w, p)?;
        let r = tqa(&prob, &TqaConfig::default())?;
        println!(
            "  {p:2}  {:.2}   {:.6}     {:.6}      {:.5}        {:?}",
            r.dt, r.initial_value, r.optimized.value, r.total_duration, r.optimized.status
        );
        if p == 5 {
            let c: Vec<String> = r.coefficients.iter().map(|x| format!("{x:.5}")).collect();
            println!("      coefficients p=5: {}", c.join(", "));
        }
    }
    Ok(())
}

fn main() -> qcontrol::Result<()> {
    let t0 = std::time::Instant::now();
    anchors(
        "1q",
        &ControlProblem::single_qubit()?,
        &[0.1, 0.5, 1.0, 2.0],
    )?;
    anchors("2q", &ControlProblem::two_qubit()?, &[0.01, 0.05, 0.2])?;
    println!(
        "2q: do-nothing F = {:.5}",
        ControlProblem::two_qubit()?.evaluate(&[0.0; 20])?
    );
    tqa_table("qenv's QAOA6_INSTANCE_SEED", QAOA6_INSTANCE_SEED)?;
    tqa_table("seed 2022", 2022)?;
    println!("elapsed {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}
