//! Prints bit-exact fingerprints of the two-control (K = 2) baselines: values, gradients
//! and optimiser results of every method on the presets, as `(name, bits)` pairs.
//!
//! `cargo run -p qcontrol --example k2_reference` (a few seconds). The pairs in
//! `tests/k2_reference.rs` were printed by this program on the code before the
//! generalisation to `K` controls; the test rebuilds the same problems through
//! `ControlProblemParams { controls: vec![h0, h1], .. }` and compares bit for bit.
//! The program uses only APIs that the generalisation kept, so running it again on any
//! later commit must print the same pairs.

use qcontrol::{
    ControlProblem, Ensemble, GrapeParams, KrotovParams, Method, ProtocolParams, Result, SgdParams,
    TqaConfig, clairvoyant_open_loop, evaluate_open_loop, grape, grape_ensemble, krotov,
    run_baseline, sgd, tqa,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

/// FNV-1a over the bit patterns of `xs`.
fn fingerprint(xs: &[f64]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for x in xs {
        for b in x.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

fn emit(name: &str, xs: &[f64]) {
    println!("    (\"{name}\", 0x{:016x}),", fingerprint(xs));
}

fn main() -> Result<()> {
    let w4 = [0.37, 0.95, 0.73, 0.6, 0.16, 0.16];
    let one = ControlProblem::single_qubit()?;
    let two = ControlProblem::two_qubit()?;
    let chain3 = ControlProblem::spin_chain(3, 8)?;
    let qaoa4 = ControlProblem::qaoa(4, &w4, 3)?;
    let short = GrapeParams {
        max_iters: 60,
        ..GrapeParams::default()
    }
    .check()?;

    // Values and exact gradients, nominal and perturbed.
    for (name, p, delta, members, seed) in [
        ("one", &one, 0.0, 1, 0),
        ("one_d0.5", &one, 0.5, 3, 11),
        ("two_d0.2", &two, 0.2, 2, 12),
        ("chain3_d0.1", &chain3, 0.1, 2, 13),
        ("qaoa4", &qaoa4, 0.0, 1, 0),
        ("qaoa4_d0.05", &qaoa4, 0.05, 2, 6),
    ] {
        let mut ens = if members == 1 && delta == 0.0 {
            Ensemble::nominal(p)?
        } else {
            Ensemble::sampled(p, delta, members, seed)?
        };
        let c = p.random_controls(&mut ChaCha8Rng::seed_from_u64(seed + 1));
        let mut g = vec![0.0; c.len()];
        let v = ens.value_and_gradient(&c, &mut g)?;
        emit(&format!("{name}_value"), &[v]);
        emit(&format!("{name}_gradient"), &g);
        emit(&format!("{name}_members"), &ens.member_values(&c)?);
        emit(&format!("{name}_evaluate"), &[p.evaluate(&c)?]);
    }

    // GRAPE, robust GRAPE.
    for (name, p, seed) in [
        ("one", &one, 1),
        ("two", &two, 2),
        ("chain3", &chain3, 3),
        ("qaoa4", &qaoa4, 4),
    ] {
        let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(seed));
        let r = grape(p, &c0, &short)?;
        emit(&format!("{name}_grape_value"), &[r.value]);
        emit(&format!("{name}_grape_controls"), &r.controls);
        emit(
            &format!("{name}_grape_counts"),
            &[r.iterations as f64, r.evaluations as f64],
        );
        let mut ens = Ensemble::sampled(p, 0.1, 3, seed + 100)?;
        let r = grape_ensemble(&mut ens, &c0, &short)?;
        emit(&format!("{name}_robust_value"), &[r.value]);
        emit(&format!("{name}_robust_controls"), &r.controls);
        let s = evaluate_open_loop(p, &r.controls, 0.1, 40, seed + 200)?;
        emit(
            &format!("{name}_open_loop"),
            &[s.mean, s.std, s.min, s.max, s.n as f64],
        );
    }

    // Clairvoyant ceiling.
    let c0 = one.random_controls(&mut ChaCha8Rng::seed_from_u64(3));
    let s = clairvoyant_open_loop(&one, std::slice::from_ref(&c0), 0.5, 4, 11, &short)?;
    emit("one_clairvoyant", &[s.mean, s.std, s.min, s.max]);
    let c2 = two.random_controls(&mut ChaCha8Rng::seed_from_u64(5));
    let s = clairvoyant_open_loop(&two, &[c2], 0.05, 3, 17, &short)?;
    emit("two_clairvoyant", &[s.mean, s.std, s.min, s.max]);

    // SGD and Krotov.
    let sgd_cfg = SgdParams {
        iterations: 100,
        ..SgdParams::default()
    }
    .check()?;
    let r = sgd(&mut Ensemble::nominal(&one)?, &c0, &sgd_cfg, 42)?;
    emit("one_sgd", &r.controls);
    let kcfg = KrotovParams {
        iterations: 15,
        ..KrotovParams::default()
    }
    .check()?;
    let c2 = two.random_controls(&mut ChaCha8Rng::seed_from_u64(10));
    let k = krotov(&mut Ensemble::sampled(&two, 0.1, 3, 9)?, &c2, &kcfg)?;
    emit("two_krotov_history", &k.history);
    emit("two_krotov_controls", &k.result.controls);

    // TQA.
    let t = tqa(&qaoa4, &TqaConfig::default())?;
    emit("qaoa4_tqa", &[t.dt, t.initial_value, t.optimized.value]);
    emit("qaoa4_tqa_coefficients", &t.coefficients);

    // The Tables 1-2 protocol, scored on fresh perturbations.
    let protocol = ProtocolParams {
        runs: 3,
        seed: 7,
        eval_delta: 0.1,
        eval_samples: 20,
        ..ProtocolParams::default()
    }
    .check()?;
    let rep = run_baseline(&two, &Method::Grape(short.clone()), &protocol)?;
    emit("two_protocol", &[rep.mean, rep.std, rep.best, rep.worst]);
    emit("two_protocol_best_controls", &rep.controls_of_best);
    Ok(())
}
