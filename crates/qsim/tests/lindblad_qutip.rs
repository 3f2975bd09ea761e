//! Open-system propagation against QuTiP 5 `mesolve`.
//!
//! Reference values: `tests/reference/lindblad_mesolve.json`, written by
//! `python3 crates/qsim/tests/reference/lindblad_mesolve.py >
//! crates/qsim/tests/reference/lindblad_mesolve.json` (QuTiP 5.3.1, `mesolve` with
//! `atol = rtol = 1e-12`, one call per step from the previous state; the script
//! cross-checks every step against the exponential of QuTiP's Liouvillian and records
//! their largest difference, at most 3.6e-10). Each case is a random sequence of 5-10
//! durations in `[-5, 5]` alternating `H0, H1` (step `k` uses `H_{k mod 2}`, a negative
//! duration evolves under `-H` for `|a|`), with `<P>` for every Pauli string, the
//! fidelity to the task's target and the purity recorded after each step.
//!
//! Cases: the paper's one-qubit `H0 = -Z/2 + 2X`, `H1 = -Z/2 - 2X` from `|0>` with
//! `T1/T2 = (100, 50)` and `(20, 10)`, unperturbed and with `d = 0.1` times the fixed
//! `H~` below; the two-qubit `H0 = -Z1 Z2 / 2`, `H1 = -X1 - X2` from `|++>` with per-qubit
//! times (some absent) and `d = 0.05`, and with uniform `(20, 10)` unperturbed.

use qsim::{
    C64, CoherenceTimes, Decoherence, DensityMatrix, HermitianMatrix, LindbladPropagator,
    PauliString, StateVector, models,
};
use serde_json::Value;

const TOLERANCE: f64 = 1e-8;

fn c(re: f64, im: f64) -> C64 {
    C64::new(re, im)
}

/// The script's `HT_1Q_0`, `HT_1Q_1`, `HT_2Q_0`, `HT_2Q_1`, row-major.
fn perturbations() -> [Vec<C64>; 4] {
    [
        vec![c(0.3, 0.0), c(0.2, 0.7), c(0.2, -0.7), c(0.9, 0.0)],
        vec![c(0.8, 0.0), c(0.45, -0.1), c(0.45, 0.1), c(0.15, 0.0)],
        vec![
            c(0.61, 0.0),
            c(0.12, 0.53),
            c(0.77, 0.05),
            c(0.34, 0.91),
            c(0.12, -0.53),
            c(0.28, 0.0),
            c(0.46, 0.69),
            c(0.83, 0.27),
            c(0.77, -0.05),
            c(0.46, -0.69),
            c(0.95, 0.0),
            c(0.19, 0.64),
            c(0.34, -0.91),
            c(0.83, -0.27),
            c(0.19, -0.64),
            c(0.07, 0.0),
        ],
        vec![
            c(0.42, 0.0),
            c(0.88, 0.31),
            c(0.15, 0.72),
            c(0.59, 0.04),
            c(0.88, -0.31),
            c(0.73, 0.0),
            c(0.26, 0.47),
            c(0.91, 0.66),
            c(0.15, -0.72),
            c(0.26, -0.47),
            c(0.11, 0.0),
            c(0.38, 0.85),
            c(0.59, -0.04),
            c(0.91, -0.66),
            c(0.38, -0.85),
            c(0.54, 0.0),
        ],
    ]
}

fn delta_of(name: &str) -> f64 {
    name.rsplit("_d").next().unwrap().parse().unwrap()
}

fn complex_list(v: &Value) -> Vec<C64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| c(p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
        .collect()
}

fn opt(v: &Value) -> Option<f64> {
    v.as_f64()
}

#[test]
fn matches_qutip_mesolve_step_by_step() {
    let data: Value =
        serde_json::from_str(include_str!("reference/lindblad_mesolve.json")).unwrap();
    let [ht1_0, ht1_1, ht2_0, ht2_1] = perturbations();
    let cases = data["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 7);
    let mut worst = 0.0f64;
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let n = case["n_qubits"].as_u64().unwrap() as usize;
        let delta = delta_of(name);
        // The Hamiltonians, built here from qsim's models and the H~ above.
        let (h0, h1, psi0, target) = if n == 1 {
            let target =
                StateVector::from_amplitudes_normalized(vec![c(1.0, 0.0), c(2f64.sqrt(), 0.0)])
                    .unwrap();
            let p0 = HermitianMatrix::from_row_major(2, &ht1_0).unwrap();
            let p1 = HermitianMatrix::from_row_major(2, &ht1_1).unwrap();
            (
                models::single_qubit_h0().perturbed(delta, &p0).unwrap(),
                models::single_qubit_h1().perturbed(delta, &p1).unwrap(),
                StateVector::zero(1).unwrap(),
                target,
            )
        } else {
            let (z, x) = (
                models::ising_chain(2, 0.5).unwrap(),
                models::transverse_field(2).unwrap(),
            );
            let target = z.checked_add(&x).unwrap().ground_state().unwrap().state;
            // The script's target (numpy eigh) is the same state up to a phase.
            let t_ref = StateVector::from_amplitudes(complex_list(&data["target_2q"])).unwrap();
            assert!((target.fidelity(&t_ref).unwrap() - 1.0).abs() < 1e-12);
            let p0 = HermitianMatrix::from_row_major(4, &ht2_0).unwrap();
            let p1 = HermitianMatrix::from_row_major(4, &ht2_1).unwrap();
            (
                z.perturbed(delta, &p0).unwrap(),
                x.perturbed(delta, &p1).unwrap(),
                StateVector::plus(2).unwrap(),
                target,
            )
        };
        // ... and they are the matrices the script used.
        for (h, key) in [(&h0, "h0"), (&h1, "h1")] {
            let ours = h.to_dense().unwrap().as_matrix().to_row_major();
            let theirs = complex_list(&case[key]);
            assert!(
                ours.iter()
                    .zip(&theirs)
                    .all(|(a, b)| (a - b).norm() < 1e-15),
                "{name} {key}"
            );
        }
        let times: Vec<CoherenceTimes> = case["times"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| CoherenceTimes {
                t1: opt(&t[0]),
                t2: opt(&t[1]),
            })
            .collect();
        let dec = Decoherence::per_qubit(n, &times).unwrap();
        let mut props = [
            LindbladPropagator::new(&h0, &dec).unwrap(),
            LindbladPropagator::new(&h1, &dec).unwrap(),
        ];
        let labels: Vec<PauliString> = case["labels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| PauliString::parse_dense(l.as_str().unwrap()).unwrap())
            .collect();
        let mut rho = DensityMatrix::from_pure(&psi0).unwrap();
        let mut ours = vec![0.0; labels.len()];
        let durations = case["durations"].as_array().unwrap();
        let steps = case["steps"].as_array().unwrap();
        assert!((5..=10).contains(&durations.len()), "{name}");
        for (k, (a, step)) in durations.iter().zip(steps).enumerate() {
            props[k % 2].apply(a.as_f64().unwrap(), &mut rho).unwrap();
            rho.expectations(&labels, &mut ours).unwrap();
            let want: Vec<f64> = step["expectations"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            for ((l, o), w) in labels.iter().zip(&ours).zip(&want) {
                assert!(
                    (o - w).abs() < TOLERANCE,
                    "{name} step {k} <{l}>: {o} vs {w}"
                );
                worst = worst.max((o - w).abs());
            }
            let f = rho.fidelity(&target).unwrap();
            let fw = step["fidelity"].as_f64().unwrap();
            assert!(
                (f - fw).abs() < TOLERANCE,
                "{name} step {k} fidelity {f} vs {fw}"
            );
            let p = rho.purity();
            let pw = step["purity"].as_f64().unwrap();
            assert!(
                (p - pw).abs() < TOLERANCE,
                "{name} step {k} purity {p} vs {pw}"
            );
            worst = worst.max((f - fw).abs()).max((p - pw).abs());
        }
        // The state really decohered: the comparison is not between two pure states.
        assert!(rho.purity() < 0.95, "{name}: {}", rho.purity());
    }
    eprintln!("worst deviation from mesolve: {worst:e}");
    // mesolve itself is accurate to about 4e-10 here (the script's expm cross-check).
    assert!(worst < 5e-9, "worst deviation {worst:e}");
}
