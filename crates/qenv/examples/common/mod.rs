//! The problem both cost examples time: an Ising chain (diagonal), a transverse field
//! (one-qubit terms) and a YY chain (dense) applied in turn for 3N steps, observing every
//! Z_j and Z_j Z_{j+1}, with target |+>^N.

use qenv::{EnvParams, HamiltonianSpec, PauliTermSpec, presets};

fn chain(n: usize, pauli: char, coeff: f64) -> HamiltonianSpec {
    HamiltonianSpec::PauliSum {
        terms: (1..n)
            .map(|j| PauliTermSpec {
                coeff,
                label: format!("{pauli}{j} {pauli}{}", j + 1),
            })
            .collect(),
    }
}

/// The problem on `n` qubits at perturbation strength `delta`.
pub fn problem(n: usize, delta: f64) -> EnvParams {
    let mut p = presets::spin_chain(n, 1, delta);
    p.controls = vec![
        chain(n, 'Z', -1.0),
        HamiltonianSpec::TransverseField,
        chain(n, 'Y', 0.5),
    ];
    p.steps = 3 * n;
    let mut labels: Vec<String> = (1..=n).map(|j| format!("Z{j}")).collect();
    labels.extend((1..n).map(|j| format!("Z{j} Z{}", j + 1)));
    p.observation = qenv::ObservationParams::exact(&labels);
    p.target = Some(qenv::StateSpec::Plus);
    p
}
