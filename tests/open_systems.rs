//! The environments with T1/T2 decoherence against QuTiP 5 `mesolve`: the one- and
//! two-qubit presets with fixed perturbations and the duration sequences of
//! `crates/qsim/tests/reference/lindblad_mesolve.py`, whose output
//! (`lindblad_mesolve.json`, `mesolve` at atol = rtol = 1e-12) holds the expectations,
//! fidelity and purity after every step. What the environment shows the agent (f32
//! observations) and reports as privileged (fidelity, purity) must agree.

use qenv::{Env, MatrixSpec, PerturbationMode, presets};
use qsim::CoherenceTimes;

const REFERENCE: &str = include_str!("../crates/qsim/tests/reference/lindblad_mesolve.json");

fn matrix(rows: &[[(f64, f64); 2]]) -> MatrixSpec {
    let re = rows.iter().flatten().map(|z| z.0).collect();
    let im = rows.iter().flatten().map(|z| z.1).collect();
    MatrixSpec { re, im }
}

fn matrix4(rows: [[(f64, f64); 4]; 4]) -> MatrixSpec {
    let re = rows.iter().flatten().map(|z| z.0).collect();
    let im = rows.iter().flatten().map(|z| z.1).collect();
    MatrixSpec { re, im }
}

/// The fixed perturbations of the reference script (HT_1Q_0, HT_1Q_1; HT_2Q_0, HT_2Q_1).
fn perturbations(n_qubits: usize) -> Vec<MatrixSpec> {
    if n_qubits == 1 {
        vec![
            matrix(&[[(0.3, 0.0), (0.2, 0.7)], [(0.2, -0.7), (0.9, 0.0)]]),
            matrix(&[[(0.8, 0.0), (0.45, -0.1)], [(0.45, 0.1), (0.15, 0.0)]]),
        ]
    } else {
        vec![
            matrix4([
                [(0.61, 0.0), (0.12, 0.53), (0.77, 0.05), (0.34, 0.91)],
                [(0.12, -0.53), (0.28, 0.0), (0.46, 0.69), (0.83, 0.27)],
                [(0.77, -0.05), (0.46, -0.69), (0.95, 0.0), (0.19, 0.64)],
                [(0.34, -0.91), (0.83, -0.27), (0.19, -0.64), (0.07, 0.0)],
            ]),
            matrix4([
                [(0.42, 0.0), (0.88, 0.31), (0.15, 0.72), (0.59, 0.04)],
                [(0.88, -0.31), (0.73, 0.0), (0.26, 0.47), (0.91, 0.66)],
                [(0.15, -0.72), (0.26, -0.47), (0.11, 0.0), (0.38, 0.85)],
                [(0.59, -0.04), (0.91, -0.66), (0.38, -0.85), (0.54, 0.0)],
            ]),
        ]
    }
}

fn times(v: &serde_json::Value) -> Vec<CoherenceTimes> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|q| CoherenceTimes {
            t1: q[0].as_f64(),
            t2: q[1].as_f64(),
        })
        .collect()
}

#[test]
fn open_system_episodes_match_qutip_mesolve() {
    let reference: serde_json::Value = serde_json::from_str(REFERENCE).unwrap();
    let mut checked = 0;
    for case in reference["cases"].as_array().unwrap() {
        let name = case["name"].as_str().unwrap();
        let n = case["n_qubits"].as_u64().unwrap() as usize;
        // The strength from the case name ("..._d0.1"), the perturbations fixed.
        let delta: f64 = name.rsplit("_d").next().unwrap().parse().unwrap();
        let mut params = if n == 1 {
            presets::single_qubit(delta)
        } else {
            presets::two_qubit(delta, qenv::TwoQubitObservables::O)
        };
        if delta > 0.0 {
            params.perturbation = PerturbationMode::Fixed {
                matrices: perturbations(n),
            };
        }
        params.decoherence = times(&case["times"]);
        let durations: Vec<f64> = case["durations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d.as_f64().unwrap())
            .collect();
        params.action_low = -10.0;
        params.action_high = 10.0;
        let labels: Vec<String> = case["labels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l.as_str().unwrap().to_owned())
            .collect();
        // The environment's observables as dense labels, found in the reference's list.
        let observed: Vec<usize> = params
            .observation
            .observables
            .iter()
            .map(|l| {
                let dense = qsim::PauliString::parse(l, n).unwrap().dense_label();
                labels.iter().position(|x| *x == dense).unwrap()
            })
            .collect();
        let mut env = qenv::ControlEnv::new(params.check().unwrap()).unwrap();
        env.reset(0).unwrap();
        for (t, (&a, step_ref)) in durations
            .iter()
            .zip(case["steps"].as_array().unwrap())
            .enumerate()
        {
            let step = env.step(&[a]).unwrap();
            let expectations = step_ref["expectations"].as_array().unwrap();
            for (o, &k) in step.observation.iter().zip(&observed) {
                let want = expectations[k].as_f64().unwrap();
                assert!(
                    (f64::from(*o) - want).abs() < 1e-6,
                    "{name} step {}: <{}> {o} vs {want}",
                    t + 1,
                    labels[k]
                );
            }
            let p = env.privileged();
            let (f, pur) = (
                step_ref["fidelity"].as_f64().unwrap(),
                step_ref["purity"].as_f64().unwrap(),
            );
            assert!(
                (p.fidelity.unwrap() - f).abs() < 1e-8,
                "{name} step {}: fidelity",
                t + 1
            );
            assert!(
                (p.purity.unwrap() - pur).abs() < 1e-8,
                "{name} step {}: purity",
                t + 1
            );
            if step.terminated {
                break;
            }
        }
        checked += 1;
    }
    assert_eq!(checked, 7);
}

#[test]
fn closed_systems_stay_closed_and_decoherence_is_checked() {
    // No decoherence: the pure-state path, no purity reported.
    let mut closed = qenv::ControlEnv::new(presets::single_qubit(0.1).check().unwrap()).unwrap();
    closed.reset(3).unwrap();
    closed.step(&[0.4]).unwrap();
    assert!(closed.state().is_some() && closed.density().is_none());
    assert_eq!(closed.privileged().purity, None);
    // Times that say "closed" (both absent) are the closed system too.
    let mut p = presets::single_qubit(0.1);
    p.decoherence = vec![CoherenceTimes::CLOSED];
    let mut same = qenv::ControlEnv::new(p.check().unwrap()).unwrap();
    same.reset(3).unwrap();
    same.step(&[0.4]).unwrap();
    assert_eq!(same.state(), closed.state());
    // Bad times are typed errors when checked.
    for bad in [
        CoherenceTimes::new(0.0, 1.0),
        CoherenceTimes::new(-1.0, 1.0),
        CoherenceTimes::new(f64::NAN, 1.0),
        CoherenceTimes::new(10.0, 25.0),
    ] {
        let mut p = presets::single_qubit(0.1);
        p.decoherence = vec![bad];
        assert!(p.check().is_err(), "{bad:?}");
    }
    let mut p = presets::spin_chain(2, 10, 0.0);
    p.decoherence = vec![CoherenceTimes::new(10.0, 5.0); 3];
    assert!(p.check().is_err(), "three times for two qubits");
    // Shots sample the mixed state's outcome probabilities: each estimate lies within a few
    // standard errors sqrt((1 - <P>^2)/S) of the exact <P> of rho, over many seeds.
    let mut p = presets::single_qubit(0.0);
    p.decoherence = vec![CoherenceTimes::new(0.05, 0.1)];
    p.observation.estimator = qenv::Estimator::Shots {
        shots: 1000,
        readout_error: 0.0,
    };
    let mut e = qenv::ControlEnv::new(p.check().unwrap()).unwrap();
    let z = qsim::PauliString::parse_dense("Z").unwrap();
    let mut sum_sq = 0.0;
    for seed in 0..200 {
        e.reset(seed).unwrap();
        let s = e.step(&[0.3]).unwrap();
        let exact = e.density().unwrap().expectation(&z).unwrap();
        let se = ((1.0 - exact * exact) / 1000.0).sqrt();
        sum_sq += ((f64::from(s.observation[1]) - exact) / se).powi(2);
        let purity = e.privileged().purity.unwrap();
        assert!(purity > 0.5 && purity < 1.0, "{purity}");
    }
    // The mean squared z-score of unbiased estimates is 1 (chi-square: well inside 0.7-1.3
    // for 200 draws).
    let mean = sum_sq / 200.0;
    assert!((0.7..1.3).contains(&mean), "{mean}");
}
