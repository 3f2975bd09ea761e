//! GRAPE with three control Hamiltonians: `|000> -> (|000> + |111>)/sqrt2` on a 3-qubit
//! chain with `H_0 = -Z1 Z2 - Z2 Z3`, `H_1 = -X1 - X2 - X3`, `H_2 = 0.5 Y1 Y2 + 0.25 Z3`,
//! step `t` applying `exp(-i a_t H_{(t-1) mod 3})`, 9 steps, durations in `[-2, 2]`.
//!
//! `cargo run -p qcontrol --release --example ghz3_grape [-- STARTS]` (default 8 seeded
//! starts, seeds 0..STARTS; well under a second).

use qcontrol::{Bounds, ControlProblem, ControlProblemParams, GrapeConfig, Objective, grape};
use qsim::{C64, Hamiltonian, PauliString, PauliSum, StateVector};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

/// `sum_i c_i P_i` on 3 qubits from sparse labels.
fn pauli_sum(terms: &[(f64, &str)]) -> qcontrol::Result<Hamiltonian> {
    let mut s = PauliSum::new(3)?;
    for &(c, label) in terms {
        s.push(c, PauliString::parse_sparse(label, 3)?)?;
    }
    Ok(Hamiltonian::pauli_sum(s))
}

fn ghz3() -> qcontrol::Result<ControlProblem> {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let mut amps = vec![C64::new(0.0, 0.0); 8];
    amps[0] = C64::new(h, 0.0);
    amps[7] = C64::new(h, 0.0);
    ControlProblemParams {
        controls: vec![
            pauli_sum(&[(-1.0, "Z1 Z2"), (-1.0, "Z2 Z3")])?,
            pauli_sum(&[(-1.0, "X1"), (-1.0, "X2"), (-1.0, "X3")])?,
            pauli_sum(&[(0.5, "Y1 Y2"), (0.25, "Z3")])?,
        ],
        initial: StateVector::zero(3)?,
        objective: Objective::Fidelity {
            target: StateVector::from_amplitudes(amps)?,
        },
        steps: 9,
        bounds: Bounds {
            low: -2.0,
            high: 2.0,
        },
        decoherence: None,
    }
    .check()
}

fn main() -> qcontrol::Result<()> {
    let starts: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(8);
    let problem = ghz3()?;
    let cfg = GrapeConfig::default();
    println!("seed  F(start)   F(GRAPE)            iterations  status");
    for seed in 0..starts {
        let c0 = problem.random_controls(&mut ChaCha8Rng::seed_from_u64(seed));
        let f0 = problem.evaluate(&c0)?;
        let r = grape(&problem, &c0, &cfg)?;
        println!(
            "{seed:4}  {f0:.6}   {:.15}   {:10}  {:?}",
            r.value, r.iterations, r.status
        );
    }
    Ok(())
}
