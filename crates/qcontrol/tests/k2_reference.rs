//! Two controls through the general `ControlProblemParams { controls, .. }` reproduce the
//! baselines of the two-Hamiltonian code bit for bit.
//!
//! Where the reference values come from: `RECORDED` is the output of
//! `cargo run -p qcontrol --example k2_reference` at commit 07adf91, the last commit
//! before the generalisation to `K` controls (problem fields `h0`, `h1`). Each entry is
//! an FNV-1a hash of the bit patterns of the f64 values it names (values, gradients,
//! optimiser results, open-loop statistics, Krotov histories, TQA coefficients, protocol
//! reports). Here the same computations run on problems assembled by hand from
//! `qsim::models` through `ControlProblemParams` (not through the presets), so a change of
//! any single bit in any method's K = 2 path fails the test.

use qcontrol::{
    Bounds, ControlProblem, ControlProblemParams, Ensemble, GrapeParams, KrotovParams, Method,
    Objective, ProtocolParams, Result, SgdParams, TqaConfig, clairvoyant_open_loop,
    evaluate_open_loop, grape, grape_ensemble, krotov, run_baseline, sgd, tqa,
};
use qsim::{C64, StateVector, models};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

const RECORDED: &[(&str, u64)] = &[
    ("one_value", 0x591ad6903af297e2),
    ("one_gradient", 0x1dfb3f31c35201e8),
    ("one_members", 0x591ad6903af297e2),
    ("one_evaluate", 0x591ad6903af297e2),
    ("one_d0.5_value", 0x7b70962d7002ad70),
    ("one_d0.5_gradient", 0x66960be17f56569e),
    ("one_d0.5_members", 0x28fbd9cc782a7a2c),
    ("one_d0.5_evaluate", 0x265695a9f6147f40),
    ("two_d0.2_value", 0x71391345ba57af81),
    ("two_d0.2_gradient", 0x9c44c7b1f20809f4),
    ("two_d0.2_members", 0xd14ecfd62487d2a8),
    ("two_d0.2_evaluate", 0xddff4ea8a11c9f1f),
    ("chain3_d0.1_value", 0x609b5399e5a390b9),
    ("chain3_d0.1_gradient", 0xcd8dc505daddb04e),
    ("chain3_d0.1_members", 0xc8fc3acaa1236d62),
    ("chain3_d0.1_evaluate", 0x2bbe048a16ded8d0),
    ("qaoa4_value", 0xe3251f678eb134f8),
    ("qaoa4_gradient", 0xe5e1a647a42188c9),
    ("qaoa4_members", 0xe3251f678eb134f8),
    ("qaoa4_evaluate", 0xe3251f678eb134f8),
    ("qaoa4_d0.05_value", 0x4bb46b7a484849d8),
    ("qaoa4_d0.05_gradient", 0xf29b1f1e308a3228),
    ("qaoa4_d0.05_members", 0x7a79c929530cc9f0),
    ("qaoa4_d0.05_evaluate", 0xea6846c31448e521),
    ("one_grape_value", 0xbbed06117c20407e),
    ("one_grape_controls", 0x84707c1fc7ceaeff),
    ("one_grape_counts", 0x35af43d5c272e271),
    ("one_robust_value", 0x015fdabcfd40711a),
    ("one_robust_controls", 0x5a3b55f1ae9a8309),
    ("one_open_loop", 0x75cab96a7befe5d8),
    ("two_grape_value", 0xaab1693229ba1db8),
    ("two_grape_controls", 0xdd5aa84d1c4acab7),
    ("two_grape_counts", 0x986543e3cfcf71af),
    ("two_robust_value", 0x6b63eddc0aef8dd4),
    ("two_robust_controls", 0xfe8a6b1cea5a2f9d),
    ("two_open_loop", 0x1d39c03f607dcbbf),
    ("chain3_grape_value", 0x420c39258b4cd900),
    ("chain3_grape_controls", 0x7882e107e3f5d2d7),
    ("chain3_grape_counts", 0xf68f70a8187370f3),
    ("chain3_robust_value", 0xee7138949b99e221),
    ("chain3_robust_controls", 0x6cb18ce4ad821c2f),
    ("chain3_open_loop", 0xf735ec9c6306602e),
    ("qaoa4_grape_value", 0x6e8217c705f053c5),
    ("qaoa4_grape_controls", 0x994c671053c8cfd3),
    ("qaoa4_grape_counts", 0x35b9531461acd529),
    ("qaoa4_robust_value", 0xfb99e5e8bcc0a83f),
    ("qaoa4_robust_controls", 0xe8b41b5b7ca02a79),
    ("qaoa4_open_loop", 0xfe112c07f89c9ab6),
    ("one_clairvoyant", 0x1664bc17aa18c6d5),
    ("two_clairvoyant", 0x85a764955d500e88),
    ("one_sgd", 0x4abb869245547b79),
    ("two_krotov_history", 0x3d1c28accda5d72a),
    ("two_krotov_controls", 0x01486873a1de18aa),
    ("qaoa4_tqa", 0xba9514ae73cd4afd),
    ("qaoa4_tqa_coefficients", 0x6ec6425f0503eb73),
    ("two_protocol", 0x952b1e671d970f01),
    ("two_protocol_best_controls", 0x4aca75c74cccae04),
];

/// FNV-1a over the bit patterns of `xs` (as in the example).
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

/// The four problems of the example, from their Hamiltonians.
fn problems() -> Result<[ControlProblem; 4]> {
    let s = (1.0_f64 / 3.0).sqrt();
    let one = ControlProblemParams {
        controls: vec![models::single_qubit_h0(), models::single_qubit_h1()],
        initial: StateVector::zero(1)?,
        objective: Objective::Fidelity {
            target: StateVector::from_amplitudes(vec![
                C64::new(s, 0.0),
                C64::new(std::f64::consts::SQRT_2 * s, 0.0),
            ])?,
        },
        steps: 20,
        bounds: Bounds::default(),
        decoherence: None,
    }
    .check()?;
    let chain = |n: usize, steps: usize| -> Result<ControlProblem> {
        let h0 = models::ising_chain(n, 0.5)?;
        let h1 = models::transverse_field(n)?;
        let target = h0.checked_add(&h1)?.ground_state()?.state;
        ControlProblemParams {
            controls: vec![h0, h1],
            initial: StateVector::plus(n)?,
            objective: Objective::Fidelity { target },
            steps,
            bounds: Bounds::default(),
            decoherence: None,
        }
        .check()
    };
    let w4 = [0.37, 0.95, 0.73, 0.6, 0.16, 0.16];
    let cost = models::weighted_zz(4, &w4)?;
    let qaoa4 = ControlProblemParams {
        controls: vec![cost.clone(), models::transverse_field(4)?],
        initial: StateVector::plus(4)?,
        objective: Objective::Energy { h: cost },
        steps: 6,
        bounds: Bounds::default(),
        decoherence: None,
    }
    .check()?;
    Ok([one, chain(2, 20)?, chain(3, 8)?, qaoa4])
}

/// The example's computations, in its order.
fn fingerprints() -> Result<Vec<(String, u64)>> {
    let mut out = Vec::new();
    let mut emit = |name: String, xs: &[f64]| out.push((name, fingerprint(xs)));
    let [one, two, chain3, qaoa4] = problems()?;
    let short = GrapeParams {
        max_iters: 60,
        ..GrapeParams::default()
    }
    .check()?;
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
        emit(format!("{name}_value"), &[v]);
        emit(format!("{name}_gradient"), &g);
        emit(format!("{name}_members"), &ens.member_values(&c)?);
        emit(format!("{name}_evaluate"), &[p.evaluate(&c)?]);
    }
    for (name, p, seed) in [
        ("one", &one, 1),
        ("two", &two, 2),
        ("chain3", &chain3, 3),
        ("qaoa4", &qaoa4, 4),
    ] {
        let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(seed));
        let r = grape(p, &c0, &short)?;
        emit(format!("{name}_grape_value"), &[r.value]);
        emit(format!("{name}_grape_controls"), &r.controls);
        emit(
            format!("{name}_grape_counts"),
            &[r.iterations as f64, r.evaluations as f64],
        );
        let mut ens = Ensemble::sampled(p, 0.1, 3, seed + 100)?;
        let r = grape_ensemble(&mut ens, &c0, &short)?;
        emit(format!("{name}_robust_value"), &[r.value]);
        emit(format!("{name}_robust_controls"), &r.controls);
        let s = evaluate_open_loop(p, &r.controls, 0.1, 40, seed + 200)?;
        emit(
            format!("{name}_open_loop"),
            &[s.mean, s.std, s.min, s.max, s.n as f64],
        );
    }
    let c0 = one.random_controls(&mut ChaCha8Rng::seed_from_u64(3));
    let s = clairvoyant_open_loop(&one, std::slice::from_ref(&c0), 0.5, 4, 11, &short)?;
    emit("one_clairvoyant".into(), &[s.mean, s.std, s.min, s.max]);
    let c2 = two.random_controls(&mut ChaCha8Rng::seed_from_u64(5));
    let s = clairvoyant_open_loop(&two, &[c2], 0.05, 3, 17, &short)?;
    emit("two_clairvoyant".into(), &[s.mean, s.std, s.min, s.max]);
    let sgd_cfg = SgdParams {
        iterations: 100,
        ..SgdParams::default()
    }
    .check()?;
    let r = sgd(&mut Ensemble::nominal(&one)?, &c0, &sgd_cfg, 42)?;
    emit("one_sgd".into(), &r.controls);
    let kcfg = KrotovParams {
        iterations: 15,
        ..KrotovParams::default()
    }
    .check()?;
    let c2 = two.random_controls(&mut ChaCha8Rng::seed_from_u64(10));
    let k = krotov(&mut Ensemble::sampled(&two, 0.1, 3, 9)?, &c2, &kcfg)?;
    emit("two_krotov_history".into(), &k.history);
    emit("two_krotov_controls".into(), &k.result.controls);
    let t = tqa(&qaoa4, &TqaConfig::default())?;
    emit(
        "qaoa4_tqa".into(),
        &[t.dt, t.initial_value, t.optimized.value],
    );
    emit("qaoa4_tqa_coefficients".into(), &t.coefficients);
    let protocol = ProtocolParams {
        runs: 3,
        seed: 7,
        eval_delta: 0.1,
        eval_samples: 20,
        ..ProtocolParams::default()
    }
    .check()?;
    let rep = run_baseline(&two, &Method::Grape(short.clone()), &protocol)?;
    emit(
        "two_protocol".into(),
        &[rep.mean, rep.std, rep.best, rep.worst],
    );
    emit("two_protocol_best_controls".into(), &rep.controls_of_best);
    Ok(out)
}

#[test]
fn two_controls_reproduce_the_recorded_baselines_bit_for_bit() {
    let got = fingerprints().unwrap();
    assert_eq!(got.len(), RECORDED.len());
    let mismatches: Vec<_> = got
        .iter()
        .zip(RECORDED)
        .filter(|((n, h), (rn, rh))| n != rn || h != rh)
        .map(|((n, h), (_, rh))| format!("{n}: 0x{h:016x} != recorded 0x{rh:016x}"))
        .collect();
    assert!(mismatches.is_empty(), "{mismatches:#?}");
}

#[test]
fn the_fingerprint_sees_every_bit() {
    // The hash must change with the last bit of any value, or the test above could not
    // fail.
    let x = [0.25, -1.5, 3.0];
    let base = fingerprint(&x);
    for i in 0..3 {
        let mut y = x;
        y[i] = f64::from_bits(y[i].to_bits() ^ 1);
        assert_ne!(fingerprint(&y), base);
    }
}
