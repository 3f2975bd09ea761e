use super::*;
use crate::{CoherenceTimes, DensityMatrix, LindbladPropagator, PauliString, PauliSum};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn pauli(text: &str, n: usize) -> Hamiltonian {
    Hamiltonian::pauli_sum(PauliSum::parse(text, n).unwrap())
}

/// Mean and standard error of `f` over `m` trajectories from `initial` after `steps`
/// (control index, duration) of `props`.
fn sample(
    props: &[TrajectoryPropagator],
    initial: &StateVector,
    steps: &[(usize, f64)],
    m: usize,
    seed: u64,
    f: impl Fn(&StateVector) -> Vec<f64>,
) -> (Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut sum: Vec<f64> = Vec::new();
    let mut sq: Vec<f64> = Vec::new();
    for _ in 0..m {
        let mut t = Trajectory::new(initial.clone(), &mut rng);
        for &(k, a) in steps {
            props[k].apply(a, &mut t, &mut rng).unwrap();
        }
        let v = f(t.state());
        if sum.is_empty() {
            sum = vec![0.0; v.len()];
            sq = vec![0.0; v.len()];
        }
        for (i, x) in v.iter().enumerate() {
            sum[i] += x;
            sq[i] += x * x;
        }
    }
    let n = m as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let se = sq
        .iter()
        .zip(&mean)
        .map(|(q, mu)| ((q / n - mu * mu).max(0.0) / (n - 1.0)).sqrt())
        .collect();
    (mean, se)
}

#[test]
fn t1_decay_follows_the_exponential_across_steps() {
    // P(1) of |1> under H = Z/2 (which commutes with the decay) after time t: exp(-t/T1).
    let dec = Decoherence::uniform(1, CoherenceTimes::new(2.0, 4.0)).unwrap();
    let prop = TrajectoryPropagator::new(&pauli("0.5 Z", 1), &dec).unwrap();
    let one = StateVector::from_label("1").unwrap();
    // One step of 1.5, and three of 0.5: the budget carries over.
    for steps in [vec![(0, 1.5)], vec![(0, 0.5); 3]] {
        let (mean, se) = sample(std::slice::from_ref(&prop), &one, &steps, 4000, 7, |s| {
            vec![s.probabilities()[1]]
        });
        let want = (-1.5f64 / 2.0).exp();
        assert!(
            (mean[0] - want).abs() < 4.0 * se[0],
            "{steps:?}: {} vs {want} (se {})",
            mean[0],
            se[0]
        );
    }
}

#[test]
fn ramsey_coherence_decays_at_t2() {
    // <X> of |+> under H = 0.0 Z... with pure dephasing only (T1 absent): exp(-t/T2); with
    // T1 = 6, T2 = 3 the same law (T2 is the total coherence time).
    for times in [
        CoherenceTimes {
            t1: None,
            t2: Some(3.0),
        },
        CoherenceTimes::new(6.0, 3.0),
    ] {
        let dec = Decoherence::uniform(1, times).unwrap();
        // A Z rotation of angle 2 t: <X> = cos(2t) exp(-t/T2).
        let prop = TrajectoryPropagator::new(&pauli("1 Z", 1), &dec).unwrap();
        let x = [PauliString::parse("X", 1).unwrap()];
        let t = 1.2;
        let (mean, se) = sample(
            std::slice::from_ref(&prop),
            &StateVector::from_label("+").unwrap(),
            &[(0, t)],
            4000,
            11,
            |s| {
                let mut out = [0.0];
                crate::expectations(&x, s, &mut out).unwrap();
                out.to_vec()
            },
        );
        let want = (2.0 * t).cos() * (-t / 3.0).exp();
        assert!(
            (mean[0] - want).abs() < 4.0 * se[0].max(1e-3),
            "{times:?}: {} vs {want} (se {})",
            mean[0],
            se[0]
        );
    }
}

#[test]
fn means_over_trajectories_match_the_density_matrix() {
    // Two qubits, two non-commuting controls with a dense perturbation, per-qubit T1/T2,
    // durations of both signs: every Pauli expectation within 4.5 standard errors of the
    // exact Lindblad evolution (qsim's density-matrix steps, checked against QuTiP mesolve).
    let n = 2;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let pert = crate::HermitianMatrix::random_perturbation(4, &mut rng).unwrap();
    let h0 = pauli("1 Z1 Z2 + 0.7 X1", n).perturbed(0.2, &pert).unwrap();
    let h1 = pauli("0.9 X2 - 0.4 Y1 + 0.3 Z1", n);
    let dec = Decoherence::per_qubit(
        n,
        &[CoherenceTimes::new(3.0, 2.5), CoherenceTimes::new(5.0, 4.0)],
    )
    .unwrap();
    let steps = [(0, 0.7), (1, -1.1), (0, 0.4), (1, 1.5), (0, -0.6)];
    let initial = StateVector::from_label("+0").unwrap();
    let strings = crate::all_pauli_strings(n).unwrap();
    let mut rho = DensityMatrix::from_pure(&initial).unwrap();
    let mut lindblad = [
        LindbladPropagator::new(&h0, &dec).unwrap(),
        LindbladPropagator::new(&h1, &dec).unwrap(),
    ];
    for &(k, a) in &steps {
        lindblad[k].apply(a, &mut rho).unwrap();
    }
    let mut exact = vec![0.0; strings.len()];
    rho.expectations(&strings, &mut exact).unwrap();
    let props = [
        TrajectoryPropagator::new(&h0, &dec).unwrap(),
        TrajectoryPropagator::new(&h1, &dec).unwrap(),
    ];
    assert_eq!(props[0].is_exact(), (true, true));
    let (mean, se) = sample(&props, &initial, &steps, 3000, 5, |s| {
        let mut out = vec![0.0; strings.len()];
        crate::expectations(&strings, s, &mut out).unwrap();
        out
    });
    for (i, p) in strings.iter().enumerate() {
        let tol = 4.5 * se[i] + 1e-9;
        assert!(
            (mean[i] - exact[i]).abs() <= tol,
            "{}: trajectories {} vs density {} (tolerance {tol})",
            p.dense_label(),
            mean[i],
            exact[i]
        );
    }
    // And decoherence mattered: the purity fell well below 1.
    assert!(rho.purity() < 0.8, "purity {}", rho.purity());
}

#[test]
fn the_same_seed_gives_the_same_trajectory() {
    let dec = Decoherence::uniform(2, CoherenceTimes::new(1.0, 1.5)).unwrap();
    let prop = TrajectoryPropagator::new(&pauli("1 X1 + 0.5 Y2 + 0.3 Z1 Z2", 2), &dec).unwrap();
    let run = |seed| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut t = Trajectory::new(StateVector::zero(2).unwrap(), &mut rng);
        for a in [0.9, -0.4, 2.0, 1.1] {
            prop.apply(a, &mut t, &mut rng).unwrap();
        }
        (t.state().amplitudes().to_vec(), t.jumps())
    };
    assert_eq!(run(9), run(9));
    // At these rates over 4.4 time units jumps happen: some seed among a few has one.
    assert!((0..5).any(|s| run(s).1 > 0));
    let (amps, _) = run(9);
    let norm: f64 = amps.iter().map(|z| z.norm_sqr()).sum();
    assert!((norm - 1.0).abs() < 1e-12);
}

#[test]
fn the_taylor_fallback_agrees_with_the_eigendecomposition() {
    let dec = Decoherence::uniform(2, CoherenceTimes::new(1.0, 1.5)).unwrap();
    let prop = TrajectoryPropagator::new(&pauli("1 X1 + 0.5 Y2 + 0.3 Z1 Z2", 2), &dec).unwrap();
    let Evolution::Eigen { lambda, v, v_inv } = &prop.forward else {
        panic!("expected the eigendecomposition")
    };
    // Rebuild M = V diag(lambda) V^-1 and evolve by Taylor.
    let n = lambda.len();
    let mut m = vec![C64::new(0.0, 0.0); n * n];
    for j in 0..n {
        for i in 0..n {
            m[j * n + i] = (0..n)
                .map(|k| v[k * n + i] * lambda[k] * v_inv[j * n + k])
                .sum();
        }
    }
    let taylor = Evolution::Taylor {
        norm1: mat_norm1_c(faer::MatRef::from_column_major_slice(&m, n, n)),
        m,
    };
    let x: Vec<C64> = (0..n).map(|i| C64::new(0.5, 0.1 * i as f64)).collect();
    let (mut a, mut b, mut w) = (
        vec![C64::default(); n],
        vec![C64::default(); n],
        vec![C64::default(); n],
    );
    for t in [0.1, 1.3, 4.0] {
        prop.forward.apply(t, &x, &mut a, &mut w);
        taylor.apply(t, &x, &mut b, &mut w);
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q).norm() < 1e-11, "t = {t}: {p} vs {q}");
        }
    }
}

#[test]
fn bad_inputs_are_refused() {
    let dec = Decoherence::uniform(1, CoherenceTimes::new(1.0, 1.0)).unwrap();
    let prop = TrajectoryPropagator::new(&pauli("1 X", 1), &dec).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut t = Trajectory::new(StateVector::zero(1).unwrap(), &mut rng);
    assert!(matches!(
        prop.apply(f64::NAN, &mut t, &mut rng),
        Err(QsimError::NonFinite { .. })
    ));
    let mut two = Trajectory::new(StateVector::zero(2).unwrap(), &mut rng);
    assert!(matches!(
        prop.apply(1.0, &mut two, &mut rng),
        Err(QsimError::DimensionMismatch { .. })
    ));
    let dec2 = Decoherence::uniform(2, CoherenceTimes::new(1.0, 1.0)).unwrap();
    assert!(TrajectoryPropagator::new(&pauli("1 X", 1), &dec2).is_err());
}
