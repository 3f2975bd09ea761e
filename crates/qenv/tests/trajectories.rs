//! Open systems on quantum trajectories (`OpenMethod::Trajectories`) against the exact
//! density-matrix steps: the same episodes (same perturbations, initial state, durations of
//! both signs) on the one- and two-qubit presets and a three-qubit chain, every observable
//! and the fidelity within 4.5 standard errors of the trajectories' mean, and the same
//! numbers on any thread count.

use qenv::{Backend, EnvParams, OpenMethod, QsimBackend, presets};
use qsim::{CoherenceTimes, PauliString, StateVector};

/// Runs one episode on the density matrix and on `m` trajectories; compares.
fn compare(mut params: EnvParams, times: CoherenceTimes, m: usize, seed: u64) {
    params.decoherence = vec![times];
    params.open_method = OpenMethod::Density;
    let density_cfg = params.check().unwrap();
    params.open_method = OpenMethod::Trajectories;
    params.quantum_trajectories = m;
    let traj_cfg = params.check().unwrap();
    assert_eq!(traj_cfg.quantum_trajectories(), Some(m));
    let n = params.n_qubits;
    let mut density = QsimBackend::new(&density_cfg).unwrap();
    let mut traj = QsimBackend::new(&traj_cfg).unwrap();
    let initial = density_cfg
        .fixed_initial()
        .cloned()
        .unwrap_or(StateVector::zero(n).unwrap());
    let target = density_cfg.fixed_target().cloned();
    density.start_episode(seed, &initial).unwrap();
    traj.start_episode(seed, &initial).unwrap();
    for t in 0..params.steps {
        let a = 1.7 * ((t as f64 + 1.0) * 0.9 + seed as f64).sin();
        density.apply(t % params.controls.len(), a).unwrap();
        traj.apply(t % params.controls.len(), a).unwrap();
    }
    let strings = qsim::all_pauli_strings(n).unwrap();
    let mut exact = vec![0.0; strings.len()];
    let mut mean = vec![0.0; strings.len()];
    density.measure(&strings, None, &mut exact).unwrap();
    traj.measure(&strings, None, &mut mean).unwrap();
    // Standard errors from the trajectories themselves.
    let states: Vec<StateVector> = traj
        .trajectories()
        .iter()
        .map(|t| t.state().clone())
        .collect();
    assert_eq!(states.len(), m);
    let se = |f: &dyn Fn(&StateVector) -> f64, mu: f64| {
        let var = states.iter().map(|s| (f(s) - mu).powi(2)).sum::<f64>() / (m as f64 - 1.0);
        (var / m as f64).sqrt()
    };
    for (i, p) in strings.iter().enumerate() {
        let f = |s: &StateVector| p.expectation(s).unwrap();
        let tol = 4.5 * se(&f, mean[i]) + 1e-9;
        assert!(
            (mean[i] - exact[i]).abs() <= tol,
            "{n} qubits, {}: trajectories {} vs density {} (tolerance {tol})",
            p.dense_label(),
            mean[i],
            exact[i]
        );
    }
    if let Some(target) = target {
        let (pd, pt) = (
            density.privileged(Some(&target), None).unwrap(),
            traj.privileged(Some(&target), None).unwrap(),
        );
        let (fd, ft) = (pd.fidelity.unwrap(), pt.fidelity.unwrap());
        let f = |s: &StateVector| qsim::fidelity(s, &target).unwrap();
        assert!(
            (fd - ft).abs() <= 4.5 * se(&f, ft) + 1e-9,
            "{n} qubits: fidelity {ft} vs {fd}"
        );
        // The privileged channel carries that standard error; exact values carry none.
        assert_eq!(pd.standard_errors, None);
        let reported = pt.standard_errors.and_then(|e| e.fidelity).unwrap();
        assert!((reported - se(&f, ft)).abs() < 1e-12, "{reported}");
        // The purity of the trajectories' mixture estimates the density matrix's (biased
        // upwards by 1/M at most: the i = j terms).
        let (qd, qt) = (pd.purity.unwrap(), pt.purity.unwrap());
        assert!((qt - qd).abs() < 0.05, "{n} qubits: purity {qt} vs {qd}");
        assert!(qd < 0.95, "decoherence matters here: purity {qd}");
    }
}

#[test]
fn one_and_two_qubit_presets_and_a_three_qubit_chain_match_the_density_matrix() {
    compare(
        presets::single_qubit(0.1),
        CoherenceTimes::new(8.0, 5.0),
        2000,
        3,
    );
    compare(
        presets::two_qubit(0.05, Default::default()),
        CoherenceTimes::new(20.0, 12.0),
        1500,
        4,
    );
    let mut chain = presets::spin_chain(3, 3, 0.05);
    chain.steps = 6;
    compare(chain, CoherenceTimes::new(10.0, 8.0), 1000, 5);
}

#[test]
fn trajectories_give_the_same_numbers_on_any_thread_count() {
    let mut params = presets::two_qubit(0.05, Default::default());
    params.decoherence = vec![CoherenceTimes::new(5.0, 4.0)];
    params.open_method = OpenMethod::Trajectories;
    params.quantum_trajectories = 64;
    let cfg = params.check().unwrap();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let mut b = QsimBackend::new(&cfg).unwrap();
                let z = [PauliString::parse("ZZ", 2).unwrap()];
                let mut out = vec![0.0];
                let mut seen = Vec::new();
                for seed in [1, 2] {
                    b.start_episode(seed, &StateVector::zero(2).unwrap())
                        .unwrap();
                    for (t, a) in [1.2, -0.7, 2.5, 0.3].into_iter().enumerate() {
                        b.apply(t % 2, a).unwrap();
                        b.measure(&z, None, &mut out).unwrap();
                        seen.push(out[0]);
                    }
                }
                seen
            })
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn the_method_follows_the_qubit_count_and_limits_are_named() {
    let open = |n: usize, method| {
        let mut p = presets::spin_chain(n, 1, 0.0);
        p.decoherence = vec![CoherenceTimes::new(10.0, 8.0)];
        p.open_method = method;
        p.check()
    };
    assert_eq!(
        open(4, OpenMethod::Auto).unwrap().quantum_trajectories(),
        None
    );
    assert_eq!(
        open(5, OpenMethod::Auto).unwrap().quantum_trajectories(),
        Some(qenv::DEFAULT_QUANTUM_TRAJECTORIES)
    );
    assert!(open(8, OpenMethod::Density).is_err());
    assert!(open(8, OpenMethod::Trajectories).is_ok());
    let mut p = presets::single_qubit(0.1);
    p.quantum_trajectories = 0;
    assert!(
        p.check()
            .unwrap_err()
            .to_string()
            .contains("quantum_trajectories")
    );
    // A closed system has no trajectories whatever the method.
    let mut closed = presets::single_qubit(0.1);
    closed.open_method = OpenMethod::Trajectories;
    assert_eq!(closed.check().unwrap().quantum_trajectories(), None);
}

#[test]
fn on_trajectories_each_shot_is_one_trajectory_measured_once() {
    // |1> under H = Z/2 with T1 = 1: every trajectory stays |1> until it jumps to |0>, so
    // each one's <Z> is exactly -1 or +1. With as many shots as trajectories, shot s
    // measures trajectory s: the estimate has no noise beyond the trajectories' own and
    // equals their exact mean at every step. (Drawn from the mean alone, a binomial of 200
    // shots would miss it by about 0.07.)
    let z_half = qenv::HamiltonianSpec::PauliSum {
        terms: vec![qenv::PauliTermSpec {
            coeff: 0.5,
            label: "Z".to_owned(),
        }],
    };
    let mut params = presets::single_qubit(0.0);
    params.controls = vec![z_half.clone(), z_half];
    params.initial = qenv::StateSpec::Basis { index: 1 };
    params.observation = qenv::ObservationParams::exact(&["Z"]);
    params.decoherence = vec![CoherenceTimes {
        t1: Some(1.0),
        t2: None,
    }];
    params.open_method = OpenMethod::Trajectories;
    params.quantum_trajectories = 200;
    let exact_cfg = params.check().unwrap();
    params.observation.estimator = qenv::Estimator::Shots {
        shots: 200,
        readout_error: 0.0,
    };
    let shots_cfg = params.check().unwrap();
    let (mut exact, mut shots) = (
        qenv::ControlEnv::new(exact_cfg).unwrap(),
        qenv::ControlEnv::new(shots_cfg).unwrap(),
    );
    use qenv::Env;
    exact.reset(7).unwrap();
    shots.reset(7).unwrap();
    let mut seen = Vec::new();
    for _ in 0..6 {
        let (a, b) = (exact.step(&[0.2]).unwrap(), shots.step(&[0.2]).unwrap());
        assert!(
            (a.observation[0] - b.observation[0]).abs() < 1e-6,
            "{} vs {}",
            a.observation[0],
            b.observation[0]
        );
        seen.push(a.observation[0]);
    }
    // The population decayed: <Z> rose from -1 over the steps.
    assert!(seen[5] > seen[0] + 0.3, "{seen:?}");
}
