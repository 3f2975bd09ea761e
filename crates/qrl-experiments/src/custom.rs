//! Problems written in a configuration file (`env.preset = "custom"`): any number of qubits
//! and controls, states as labels or amplitudes, state-transfer or energy tasks.
//!
//! ```toml
//! [env]
//! preset = "custom"
//! n_qubits = 3
//! steps = 9                                  # T: step t applies control (t - 1) mod K
//! controls = ["-1 Z1 Z2 - 1 Z2 Z3", "-1 X1 - 1 X2 - 1 X3", "0.5 Y1 Y2 + 0.25 Z3"]
//! initial = "000"                            # a label over 0 1 + - r l, or [[re, im], ...]
//! target = [[0.7071067811865476, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0],
//!           [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.7071067811865476, 0.0]]
//! observables = "Z1 Z2, Z2 Z3, X1 X2 X3, Y1, Z1"
//! action_low = -2.0
//! action_high = 2.0
//! delta = 0.05                               # the paper's perturbation, on every control
//! ```
//!
//! Instead of `target`, `cost = "PAULI SUM"` makes an energy task: the observables default
//! to the cost's terms, the reward is `sigma (E_obs(t) - E_obs(t+1))` with `E_obs` the
//! observed part of the cost (each observable weighted by its coefficient in the cost), and
//! the privileged metric is the approximation ratio. With both `target` and `cost`, the
//! reward is the cost's and the metric the fidelity to the target: a reward the experiment
//! can measure that tracks the fidelity, such as a stabiliser witness
//! (`cost = "-1 Z1 Z2 - 1 Z2 Z3 - 1 X1 X2 X3"` for GHZ, whose fidelity is at least
//! `1 - (3 + E)/2`), where the default reward, the drop of the distance to the target's
//! observed coordinates, is a coarser stand-in. Everything the paper's presets offer
//! applies on top (noise masks, shots, goal conditioning, bounds, spreads of `d`, residual
//! offsets), through the same keys.
//!
//! The largest problem: [`qenv::MAX_DENSE_QUBITS`] qubits when anything needs a dense
//! `2^N x 2^N` matrix (a perturbation `d > 0`, or a control that is not diagonal nor a sum
//! of one-qubit terms), [`qsim::MAX_QUBITS`] otherwise. The propagator is chosen by qsim
//! for each control: diagonal, one-qubit rotations, or one eigendecomposition.

use crate::config::{EnvSection, StateField};
use crate::error::{ExperimentError, Result};

/// The reward scale of custom state-transfer and energy tasks unless `env.sigma` is set.
pub const DEFAULT_SIGMA: f64 = 1.0;

fn invalid(key: &str, reason: impl Into<String>) -> ExperimentError {
    ExperimentError::invalid(key, reason)
}

/// The Pauli sum of `key` as qenv's specification (terms with dense labels).
fn pauli_sum(key: &str, text: &str, n: usize) -> Result<(qsim::PauliSum, qenv::HamiltonianSpec)> {
    let sum = qsim::PauliSum::parse(text, n).map_err(|e| invalid(key, e.to_string()))?;
    if let Some(t) = sum
        .terms()
        .iter()
        .find(|t| t.coeff.abs() > qenv::MAX_PAULI_COEFFICIENT)
    {
        return Err(invalid(
            key,
            format!(
                "the coefficient {} of `{}` is beyond {:e} in magnitude",
                t.coeff,
                t.string.dense_label(),
                qenv::MAX_PAULI_COEFFICIENT
            ),
        ));
    }
    let terms = sum
        .terms()
        .iter()
        .map(|t| qenv::PauliTermSpec {
            coeff: t.coeff,
            label: t.string.dense_label(),
        })
        .collect();
    Ok((sum, qenv::HamiltonianSpec::PauliSum { terms }))
}

/// A state field as qenv's specification, checked against `n` qubits.
fn state(key: &str, field: &StateField, n: usize) -> Result<qenv::StateSpec> {
    let dim = 1usize << n;
    let amps: Vec<qsim::C64> = match field {
        StateField::Label(label) => {
            let chars = label.trim().chars().count();
            if chars != n {
                return Err(invalid(
                    key,
                    format!("label {label:?} has {chars} qubits, env.n_qubits is {n}"),
                ));
            }
            qsim::StateVector::from_label(label)
                .map_err(|e| invalid(key, e.to_string()))?
                .amplitudes()
                .to_vec()
        }
        StateField::Amplitudes(pairs) => {
            if pairs.len() != dim {
                return Err(invalid(
                    key,
                    format!(
                        "{} amplitudes, expected 2^{n} = {dim} for env.n_qubits = {n}",
                        pairs.len()
                    ),
                ));
            }
            if pairs.iter().flatten().any(|x| !x.is_finite()) {
                return Err(invalid(key, "amplitudes must be finite"));
            }
            let amps: Vec<qsim::C64> = pairs
                .iter()
                .map(|&[re, im]| qsim::C64::new(re, im))
                .collect();
            // Normalised here, so a zero vector is named now.
            qsim::StateVector::from_amplitudes_normalized(amps)
                .map_err(|e| invalid(key, format!("{e} (the state cannot be normalised)")))?
                .amplitudes()
                .to_vec()
        }
    };
    Ok(qenv::StateSpec::Amplitudes {
        re: amps.iter().map(|a| a.re).collect(),
        im: amps.iter().map(|a| a.im).collect(),
    })
}

/// The parameters of a custom problem (before the keys every preset shares are applied).
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming the key and the reason: a missing key, a label
/// of the wrong length, a Pauli index above `env.n_qubits`, an empty control list,
/// `steps = 0`, a target of the wrong dimension, an unknown state label, neither `target`
/// nor `cost`, a cost none of whose terms is observed, more qubits than the documented
/// maximum.
pub fn params(section: &EnvSection) -> Result<qenv::EnvParams> {
    let n = section
        .n_qubits
        .ok_or_else(|| invalid("env.n_qubits", "is required for env.preset = \"custom\""))?;
    let max = qsim::MAX_QUBITS;
    if n == 0 || n > max {
        return Err(invalid(
            "env.n_qubits",
            format!(
                "{n}: must be in 1..={max} (and at most {} when d > 0 or a control is dense)",
                qenv::MAX_DENSE_QUBITS
            ),
        ));
    }
    if section.p.is_some() {
        return Err(invalid(
            "env.p",
            "does not apply to env.preset = \"custom\": give env.steps (the paper's 2p)",
        ));
    }
    let steps = section
        .steps
        .ok_or_else(|| invalid("env.steps", "is required for env.preset = \"custom\""))?;
    if steps == 0 || steps > qenv::MAX_STEPS {
        return Err(invalid(
            "env.steps",
            format!("{steps}: must be in 1..={}", qenv::MAX_STEPS),
        ));
    }
    let texts = section
        .controls
        .as_ref()
        .ok_or_else(|| invalid("env.controls", "is required for env.preset = \"custom\""))?;
    if texts.is_empty() {
        return Err(invalid("env.controls", "needs at least one Pauli sum"));
    }
    let controls = texts
        .iter()
        .enumerate()
        .map(|(k, t)| Ok(pauli_sum(&format!("env.controls[{k}]"), t, n)?.1))
        .collect::<Result<Vec<_>>>()?;
    let initial = match &section.initial {
        Some(field) => state("env.initial", field, n)?,
        None => qenv::StateSpec::Basis { index: 0 },
    };
    let sigma = section.sigma.unwrap_or(DEFAULT_SIGMA);
    let explicit: Option<Vec<String>> = match section.observables.as_deref() {
        Some(spec) => Some(crate::envs::observable_list(spec)?),
        None => None,
    };
    if section.target.is_none() && section.cost.is_none() {
        return Err(invalid(
            "env.target",
            "a custom problem needs env.target (state transfer) or env.cost (an energy task)",
        ));
    }
    let target = section
        .target
        .as_ref()
        .map(|t| state("env.target", t, n))
        .transpose()?;
    let (cost, observables, reward) = match &section.cost {
        None => {
            let observables = explicit.ok_or_else(|| {
                invalid(
                    "env.observables",
                    "is required for a custom state-transfer task (the Pauli strings the agent sees)",
                )
            })?;
            (
                None,
                observables,
                qenv::RewardParams::StateTransfer { sigma },
            )
        }
        Some(text) => {
            let (sum, spec) = pauli_sum("env.cost", text, n)?;
            // The non-identity terms are what can be observed.
            let terms: Vec<&qsim::PauliTerm> = sum
                .terms()
                .iter()
                .filter(|t| t.string.weight() > 0)
                .collect();
            if terms.is_empty() {
                return Err(invalid(
                    "env.cost",
                    "is a multiple of the identity: nothing to minimise",
                ));
            }
            let observables =
                explicit.unwrap_or_else(|| terms.iter().map(|t| t.string.sparse_label()).collect());
            // Each observable's weight: its coefficient in the cost (0 if absent).
            let mut weights = Vec::with_capacity(observables.len());
            for label in &observables {
                let p = qsim::PauliString::parse(label, n)
                    .map_err(|e| invalid("env.observables", e.to_string()))?;
                weights.push(
                    terms
                        .iter()
                        .filter(|t| t.string == p)
                        .map(|t| t.coeff)
                        .sum(),
                );
            }
            if weights.iter().all(|&w| w == 0.0) {
                return Err(invalid(
                    "env.observables",
                    "observe none of env.cost's terms: the reward would be zero",
                ));
            }
            (
                Some(spec),
                observables,
                qenv::RewardParams::ObservedEnergy { sigma, weights },
            )
        }
    };
    Ok(qenv::EnvParams {
        n_qubits: n,
        controls,
        steps,
        delta: section.delta,
        delta_low: None,
        delta_power: 1.0,
        perturbation: qenv::PerturbationMode::Fresh,
        initial,
        target,
        observation: qenv::ObservationParams::exact(&observables),
        reward,
        action_low: -qcontrol::ACTION_BOUND,
        action_high: qcontrol::ACTION_BOUND,
        bounds_policy: qenv::BoundsPolicy::Clip,
        action_offset: Vec::new(),
        action_scale: 1.0,
        cost,
        decoherence: Vec::new(),
        mismatch: Default::default(),
        open_method: Default::default(),
        quantum_trajectories: qenv::DEFAULT_QUANTUM_TRAJECTORIES,
    })
}

/// Keys only custom problems read, with their names, for refusing them elsewhere.
pub(crate) fn custom_keys(section: &EnvSection) -> Option<&'static str> {
    if section.steps.is_some() {
        Some("env.steps")
    } else if section.controls.is_some() {
        Some("env.controls")
    } else if section.initial.is_some() {
        Some("env.initial")
    } else if section.target.is_some() {
        Some("env.target")
    } else if section.cost.is_some() {
        Some("env.cost")
    } else {
        None
    }
}
