//! Open systems (T1/T2 decoherence): exact gradients against finite differences,
//! values against an independent NumPy/SciPy Lindblad computation, the closed limit, and
//! the decoherence ceiling below 1.
//!
//! Reference values marked "SciPy" were printed by `tests/reference/open_reference.py`
//! (committed beside this file; it builds the Lindblad superoperator with `np.kron` and
//! exponentiates it with `scipy.linalg.expm`, sharing no code with qsim or qcontrol).

use qcontrol::{
    Bounds, ControlProblem, ControlProblemParams, Ensemble, GrapeConfig, Objective, QcontrolError,
    clairvoyant_open_loop, evaluate_open_loop, grape, grape_ensemble,
};
use qsim::{CoherenceTimes, Decoherence, StateVector, models};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

fn uniform(n: usize, t1: f64, t2: f64) -> Decoherence {
    Decoherence::uniform(n, CoherenceTimes::new(t1, t2)).unwrap()
}

fn open(p: ControlProblem, dec: Decoherence) -> ControlProblem {
    p.with_decoherence(Some(dec)).unwrap()
}

/// The 1-qubit preset, `T1 = 20`, `T2 = 10`.
fn one_qubit_open() -> ControlProblem {
    open(
        ControlProblem::single_qubit().unwrap(),
        uniform(1, 20.0, 10.0),
    )
}

/// The 2-qubit preset, qubit 1 `T1 = 15, T2 = 12`, qubit 2 `T1 = 30` (no pure dephasing).
fn two_qubit_open() -> ControlProblem {
    let dec = Decoherence::per_qubit(
        2,
        &[
            CoherenceTimes::new(15.0, 12.0),
            CoherenceTimes {
                t1: Some(30.0),
                t2: None,
            },
        ],
    )
    .unwrap();
    open(ControlProblem::two_qubit().unwrap(), dec)
}

/// 3-qubit QAOA, weights (0.2, 0.5, 0.9), p = 2, `T1 = 10`, `T2 = 8`.
fn qaoa3_open() -> ControlProblem {
    open(
        ControlProblem::qaoa(3, &[0.2, 0.5, 0.9], 2).unwrap(),
        uniform(3, 10.0, 8.0),
    )
}

/// Exact gradient against central differences (`h = 1e-5`) at random controls with
/// every `|a_t| > 1e-3`, away from the kink at `a_t = 0` (decoherence acts for `|a_t|`).
///
/// Error budget: the central difference has truncation error `h^2 |J'''| / 6`, with
/// `|J'''| <= ||L||^3` and `||L|| <~ 2 ||H|| + sum of rates <~ 10` here, so `<~ 2e-8`, and
/// rounding `~1e-16 / h = 1e-11`. Each component must agree to `1e-6` relative (to the
/// component, floored at `1e-2` of the largest, so near-zero components are held to
/// `1e-8` absolute): any sign, index or missing-term error is orders of magnitude larger.
fn check_gradient(ens: &mut Ensemble, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let c = ens.problem().random_controls(&mut rng);
    assert!(c.iter().all(|a| a.abs() > 1e-3), "test point on a kink");
    let mut g = vec![0.0; c.len()];
    let v = ens.value_and_gradient(&c, &mut g).unwrap();
    assert!((v - ens.value(&c).unwrap()).abs() < 1e-12);
    let h = 1e-5;
    let scale = g.iter().map(|x| x.abs()).fold(0.0, f64::max);
    assert!(scale > 1e-3, "degenerate test point");
    for k in 0..c.len() {
        let mut cp = c.clone();
        cp[k] += h;
        let up = ens.value(&cp).unwrap();
        cp[k] -= 2.0 * h;
        let down = ens.value(&cp).unwrap();
        let fd = (up - down) / (2.0 * h);
        let tol = 1e-6 * fd.abs().max(1e-2 * scale);
        assert!(
            (g[k] - fd).abs() < tol,
            "k={k}: exact {} vs fd {fd} (rel {:e})",
            g[k],
            (g[k] - fd).abs() / fd.abs()
        );
    }
}

#[test]
fn open_fidelity_gradients_match_finite_differences() {
    check_gradient(&mut Ensemble::nominal(&one_qubit_open()).unwrap(), 1);
    check_gradient(&mut Ensemble::nominal(&two_qubit_open()).unwrap(), 2);
}

#[test]
fn open_perturbed_gradients_match_finite_differences() {
    // Perturbed Hamiltonians are complex: the negative-duration generator is its own.
    check_gradient(
        &mut Ensemble::sampled(&one_qubit_open(), 0.5, 3, 11).unwrap(),
        3,
    );
    check_gradient(
        &mut Ensemble::sampled(&two_qubit_open(), 0.2, 2, 12).unwrap(),
        4,
    );
}

#[test]
fn open_energy_and_three_control_gradients_match_finite_differences() {
    check_gradient(&mut Ensemble::nominal(&qaoa3_open()).unwrap(), 5);
    check_gradient(
        &mut Ensemble::sampled(&qaoa3_open(), 0.05, 2, 6).unwrap(),
        6,
    );
    // Three controls (the GHZ problem of tests/k2_reference's sibling), T1 = 30, T2 = 20.
    let ghz = ghz3()
        .with_decoherence(Some(uniform(3, 30.0, 20.0)))
        .unwrap();
    check_gradient(&mut Ensemble::sampled(&ghz, 0.1, 2, 7).unwrap(), 8);
}

#[test]
fn open_values_match_an_independent_lindblad_computation() {
    // SciPy (open_reference.py, cases A, B, C).
    let a: Vec<f64> = (0..20)
        .map(|k| 0.37 * ((7 * k) % 11) as f64 - 1.8)
        .collect();
    let p = one_qubit_open();
    let f = p.evaluate(&a).unwrap();
    assert!((f - 0.5015425994757646).abs() < 1e-10, "A: {f}");
    let rho = p.final_density(&a).unwrap();
    assert!((rho.purity() - 0.5197242469727815).abs() < 1e-10);
    let mut ens = Ensemble::nominal(&p).unwrap();
    assert!((ens.value(&a).unwrap() - f).abs() < 1e-12);

    let b: Vec<f64> = (0..20)
        .map(|k| 0.29 * ((5 * k) % 13) as f64 - 1.6)
        .collect();
    let f = two_qubit_open().evaluate(&b).unwrap();
    assert!((f - 0.21715151175509656).abs() < 1e-10, "B: {f}");

    let p = qaoa3_open();
    let r = p.evaluate(&[0.4, 0.7, -0.3, 0.5]).unwrap();
    assert!((r - 0.2698251653789322).abs() < 1e-10, "C: {r}");
}

#[test]
fn zero_rates_take_the_open_path_and_give_the_closed_numbers() {
    // Decoherence with every rate zero is an open problem (density matrices, Lindblad
    // propagators) whose dynamics are unitary: values and gradients must equal the
    // closed system's up to rounding.
    for (p, seed) in [
        (ControlProblem::single_qubit().unwrap(), 1),
        (ControlProblem::two_qubit().unwrap(), 2),
        (ControlProblem::qaoa(3, &[0.2, 0.5, 0.9], 2).unwrap(), 3),
    ] {
        let n = p.n_qubits();
        let q = p
            .clone()
            .with_decoherence(Some(Decoherence::closed(n).unwrap()))
            .unwrap();
        assert!(q.is_open() && !p.is_open());
        let c = p.random_controls(&mut ChaCha8Rng::seed_from_u64(seed));
        let (mut gp, mut gq) = (vec![0.0; c.len()], vec![0.0; c.len()]);
        let mut ep = Ensemble::sampled(&p, 0.1, 2, seed).unwrap();
        let mut eq = Ensemble::sampled(&q, 0.1, 2, seed).unwrap();
        let vp = ep.value_and_gradient(&c, &mut gp).unwrap();
        let vq = eq.value_and_gradient(&c, &mut gq).unwrap();
        assert!((vp - vq).abs() < 1e-10, "{vp} vs {vq}");
        for (a, b) in gp.iter().zip(&gq) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
        assert!((p.evaluate(&c).unwrap() - q.evaluate(&c).unwrap()).abs() < 1e-10);
    }
}

/// `|0> -> |1>` with the single control `H = -X`, `T1` only (`T2 = 2 T1`), 3 steps in
/// `[-5, 5]`.
fn flip(t1: f64) -> ControlProblem {
    ControlProblemParams {
        controls: vec![models::transverse_field(1).unwrap()],
        initial: StateVector::zero(1).unwrap(),
        objective: Objective::Fidelity {
            target: StateVector::basis(1, 1).unwrap(),
        },
        steps: 3,
        bounds: Bounds::default(),
        decoherence: Some(
            Decoherence::uniform(
                1,
                CoherenceTimes {
                    t1: Some(t1),
                    t2: None,
                },
            )
            .unwrap(),
        ),
    }
    .check()
    .unwrap()
}

#[test]
fn decoherence_sets_a_ceiling_below_one_that_rises_with_t1() {
    // SciPy (open_reference.py, case D): the best single pulse max_tau F(tau) and, from 20
    // L-BFGS-B starts over 3-step sequences in [-5, 5]^3, the same value (no sequence
    // beats the shortest pi pulse, tau* ~ pi/2, because relaxation acts for the total
    // time sum |a_t|):
    //   T1 = 10: 0.943249430135661, T1 = 100: 0.9941316445512022,
    //   T1 = 1000: 0.9994111732885205.
    let reference = [
        (10.0, 0.943249430135661),
        (100.0, 0.9941316445512022),
        (1000.0, 0.9994111732885205),
    ];
    let cfg = GrapeConfig::default();
    let mut last = 0.0;
    for (t1, f_star) in reference {
        let p = flip(t1);
        // No start may pass the ceiling. (From the paper's uniform starts in [-5, 5]
        // L-BFGS mostly ends in longer local optima, net rotations of 3 pi/2 and more,
        // where relaxation has acted longer: F = 0.67-0.85 at T1 = 10.)
        for seed in 0..8 {
            let c0 = p.random_controls(&mut ChaCha8Rng::seed_from_u64(seed));
            let r = grape(&p, &c0, &cfg).unwrap();
            assert!((p.evaluate(&r.controls).unwrap() - r.value).abs() < 1e-12);
            assert!(r.value <= f_star + 1e-9, "T1={t1}: {} > {f_star}", r.value);
        }
        // A short start (total 1.5, near the pi pulse) reaches it.
        let r = grape(&p, &[0.5, 0.5, 0.5], &cfg).unwrap();
        assert!(
            (r.value - f_star).abs() < 1e-8,
            "T1={t1}: GRAPE {} vs {f_star}",
            r.value
        );
        let total: f64 = r.controls.iter().map(|a| a.abs()).sum();
        assert!(
            (total - std::f64::consts::FRAC_PI_2).abs() < 1e-2,
            "{total}"
        );
        assert!(
            r.value < 1.0 - 5e-4 && r.value > last,
            "T1={t1}: {}",
            r.value
        );
        last = r.value;
    }
    // The closed problem reaches 1 with the same control.
    let closed = flip(10.0).with_decoherence(None).unwrap();
    let r = grape(&closed, &[0.5, 0.5, 0.5], &cfg).unwrap();
    assert!(r.value > 1.0 - 1e-10, "{}", r.value);
}

#[test]
fn robust_and_clairvoyant_grape_on_an_open_system() {
    use rand::Rng;
    let p = one_qubit_open();
    let cfg = GrapeConfig::default();
    // A short start: from the paper's uniform starts in [-5, 5] (total duration ~50 over
    // 20 steps, five T2) L-BFGS stays in long-duration local optima near F = 0.55.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let c0: Vec<f64> = (0..20).map(|_| rng.random_range(-0.5..0.5)).collect();
    // Nominal open GRAPE: below 1 (measured 0.952 at total duration ~3).
    let nominal = grape(&p, &c0, &cfg).unwrap();
    assert!(
        nominal.value < 0.99 && nominal.value > 0.9,
        "{}",
        nominal.value
    );
    // Robust GRAPE on 8 perturbations at d = 0.5, warm-started from the nominal optimum,
    // scored on 100 fresh perturbations (measured: robust 0.939, nominal 0.831).
    let mut ens = Ensemble::sampled(&p, 0.5, 8, 100).unwrap();
    let robust = grape_ensemble(&mut ens, &nominal.controls, &cfg).unwrap();
    assert!((ens.value(&robust.controls).unwrap() - robust.value).abs() < 1e-12);
    let test_rob = evaluate_open_loop(&p, &robust.controls, 0.5, 100, 200).unwrap();
    let test_nom = evaluate_open_loop(&p, &nominal.controls, 0.5, 100, 200).unwrap();
    assert!(
        test_rob.mean > test_nom.mean + 0.05,
        "robust {test_rob:?} nominal {test_nom:?}"
    );
    // At d = 0 the open-loop evaluation is the nominal open value.
    let d0 = evaluate_open_loop(&p, &nominal.controls, 0.0, 3, 1).unwrap();
    assert!((d0.mean - nominal.value).abs() < 1e-12 && d0.std < 1e-12);
    // The clairvoyant ceiling with decoherence: never below the open loop on the same
    // perturbations, and (decoherence) still below 1 (measured: open loop 0.948,
    // clairvoyant 0.962 on these 4).
    let starts = [robust.controls.clone(), nominal.controls.clone()];
    let open_loop = evaluate_open_loop(&p, &robust.controls, 0.5, 4, 300).unwrap();
    let clair = clairvoyant_open_loop(&p, &starts, 0.5, 4, 300, &cfg).unwrap();
    assert!(clair.min >= open_loop.min - 1e-12 && clair.mean > open_loop.mean + 0.01);
    assert!(clair.max < 0.999, "{clair:?}");
}

#[test]
fn open_problem_errors_are_typed() {
    let p = ControlProblem::two_qubit().unwrap();
    let err = p
        .clone()
        .with_decoherence(Some(uniform(1, 20.0, 10.0)))
        .unwrap_err();
    assert_eq!(
        err,
        QcontrolError::QubitMismatch {
            what: "decoherence",
            expected: 2,
            found: 1
        }
    );
    let big = ControlProblem::spin_chain(7, 4).unwrap();
    assert!(matches!(
        big.with_decoherence(Some(uniform(7, 20.0, 10.0))),
        Err(QcontrolError::Qsim(qsim::QsimError::TooManyQubits {
            requested: 7,
            ..
        }))
    ));
    let q = one_qubit_open();
    assert_eq!(
        q.final_state(&[0.1; 20]).unwrap_err(),
        QcontrolError::OpenSystemUnsupported {
            method: "final_state"
        }
    );
    assert!(matches!(
        q.evaluate(&[0.1; 3]),
        Err(QcontrolError::WrongControlCount { .. })
    ));
    let mut c = vec![0.1; 20];
    c[3] = f64::NAN;
    assert!(matches!(
        q.evaluate(&c),
        Err(QcontrolError::NonFiniteControl { index: 3, .. })
    ));
}

/// The 3-control GHZ problem (see the `ghz3` example).
fn ghz3() -> ControlProblem {
    use qsim::{C64, Hamiltonian, PauliString, PauliSum};
    let sum = |terms: &[(f64, &str)]| {
        let mut s = PauliSum::new(3).unwrap();
        for &(c, l) in terms {
            s.push(c, PauliString::parse_sparse(l, 3).unwrap()).unwrap();
        }
        Hamiltonian::pauli_sum(s)
    };
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let mut amps = vec![C64::new(0.0, 0.0); 8];
    amps[0] = C64::new(h, 0.0);
    amps[7] = C64::new(h, 0.0);
    ControlProblemParams {
        controls: vec![
            sum(&[(-1.0, "Z1 Z2"), (-1.0, "Z2 Z3")]),
            sum(&[(-1.0, "X1"), (-1.0, "X2"), (-1.0, "X3")]),
            sum(&[(0.5, "Y1 Y2"), (0.25, "Z3")]),
        ],
        initial: StateVector::zero(3).unwrap(),
        objective: Objective::Fidelity {
            target: StateVector::from_amplitudes(amps).unwrap(),
        },
        steps: 9,
        bounds: Bounds {
            low: -2.0,
            high: 2.0,
        },
        decoherence: None,
    }
    .check()
    .unwrap()
}

#[test]
fn tqa_sgd_and_the_protocol_run_on_open_problems() {
    use qcontrol::{Method, ProtocolParams, SgdParams, TqaParams, run_baseline, sgd, tqa};
    let p = qaoa3_open();
    let cfg = TqaParams {
        dt_grid: vec![0.25, 0.5, 0.75],
        ..TqaParams::default()
    }
    .check()
    .unwrap();
    let r = tqa(&p, &cfg).unwrap();
    // The reported energy is Tr(H0 rho_T) at the optimum, consistent with R.
    let b = p.spectrum().unwrap();
    let e = r.energy.unwrap();
    assert!((qsim::approximation_ratio(e, b) - r.optimized.value).abs() < 1e-12);
    assert!(r.optimized.value >= r.initial_value && r.optimized.value < 1.0);
    // The closed problem's TQA optimum is higher: decoherence costs.
    let closed = tqa(&p.clone().with_decoherence(None).unwrap(), &cfg).unwrap();
    assert!(closed.optimized.value > r.optimized.value + 1e-3);

    let one = one_qubit_open();
    let c0 = vec![0.2; 20];
    let s = sgd(
        &mut Ensemble::nominal(&one).unwrap(),
        &c0,
        &SgdParams {
            iterations: 50,
            ..SgdParams::default()
        }
        .check()
        .unwrap(),
        1,
    )
    .unwrap();
    assert!((one.evaluate(&s.controls).unwrap() - s.value).abs() < 1e-12);
    assert!(s.value > one.evaluate(&c0).unwrap());

    let protocol = ProtocolParams {
        runs: 2,
        eval_delta: 0.1,
        eval_samples: 5,
        ..ProtocolParams::default()
    }
    .check()
    .unwrap();
    let method = Method::Grape(
        qcontrol::GrapeParams {
            max_iters: 30,
            ..qcontrol::GrapeParams::default()
        }
        .check()
        .unwrap(),
    );
    let rep = run_baseline(&one, &method, &protocol).unwrap();
    for o in &rep.outcomes {
        let direct = evaluate_open_loop(
            &one,
            &o.result.controls,
            0.1,
            5,
            protocol.params().eval_seed,
        )
        .unwrap();
        assert!((direct.mean - o.value).abs() < 1e-12);
    }
    // Krotov refuses open problems with a typed error, through the protocol too.
    let krotov = Method::Krotov(qcontrol::KrotovConfig::default());
    assert_eq!(
        run_baseline(&one, &krotov, &protocol).unwrap_err(),
        QcontrolError::OpenSystemUnsupported { method: "krotov" }
    );
}

#[test]
fn doing_nothing_is_a_local_optimum_of_the_open_two_qubit_task() {
    // The crate docs' corner at a_t = 0: on the two-qubit preset with T1 = 20, T2 = 10,
    // |++> already has F = 0.98507 (field notes), the coherent gain of a short step is
    // second order (real states, real Hamiltonians) while decoherence costs first order.
    // A closed optimum (total duration ~5) is worse than doing nothing on the open
    // system, and open GRAPE from it walks back to zero durations.
    use rand::Rng;
    let closed = ControlProblem::two_qubit().unwrap();
    let p = open(closed.clone(), uniform(2, 20.0, 10.0));
    let nothing = p.evaluate(&[0.0; 20]).unwrap();
    assert!((nothing - 0.98507).abs() < 1e-5, "{nothing}");
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let c0: Vec<f64> = (0..20).map(|_| rng.random_range(-0.5..0.5)).collect();
    let cfg = GrapeConfig::default();
    let closed_opt = grape(&closed, &c0, &cfg).unwrap();
    assert!(closed_opt.value > 1.0 - 1e-9);
    let on_open = p.evaluate(&closed_opt.controls).unwrap();
    assert!(on_open < nothing - 0.01, "{on_open} vs {nothing}");
    let warm = grape(&p, &closed_opt.controls, &cfg).unwrap();
    assert!((warm.value - nothing).abs() < 1e-4, "{}", warm.value);
    let total: f64 = warm.controls.iter().map(|a| a.abs()).sum();
    assert!(total < 0.05, "{total}");
    // Each single step of a short duration from zero lowers F (the corner).
    for k in 0..20 {
        let mut c = vec![0.0; 20];
        for a in [1e-3, -1e-3] {
            c[k] = a;
            assert!(p.evaluate(&c).unwrap() < nothing, "k={k} a={a}");
        }
    }
}
