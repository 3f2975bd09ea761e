//! The messages of protocol version [`PROTOCOL_VERSION`], as JSON objects on one line each
//! (see `docs/device-protocol.md` for the prose).
//!
//! Complex numbers travel as `[re, im]` pairs; a state as its `2^N` amplitudes and a matrix
//! as its `4^N` entries in row-major order, in qsim's basis order (qubit 1 is the most
//! significant bit, so the labels and matrices read the same as Qiskit's).

use qsim::{C64, Hamiltonian, HermitianMatrix, StateVector};
use serde::{Deserialize, Serialize};

/// The protocol version this crate speaks.
pub const PROTOCOL_VERSION: u32 = 1;

/// A complex number as `[re, im]`.
pub type Complex = [f64; 2];

/// The entries of a vector or a row-major matrix.
pub fn encode(values: &[C64]) -> Vec<Complex> {
    values.iter().map(|z| [z.re, z.im]).collect()
}

/// A Hermitian matrix, row-major.
pub fn encode_matrix(m: &HermitianMatrix) -> Vec<Complex> {
    encode(&m.as_matrix().to_row_major())
}

/// A state's amplitudes.
pub fn encode_state(state: &StateVector) -> Vec<Complex> {
    encode(state.amplitudes())
}

/// One control or cost Hamiltonian as the device is told of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Operator {
    /// Its dense matrix, row-major.
    pub matrix: Vec<Complex>,
    /// Its Pauli-sum form (`"0.5 XI + ZZ"`), when it has one.
    pub pauli: Option<String>,
}

impl Operator {
    /// The message form of `h`.
    pub fn of(h: &Hamiltonian) -> qsim::Result<Self> {
        Ok(Self {
            matrix: encode_matrix(&h.to_dense()?),
            pauli: h.as_pauli_sum().map(pauli_text),
        })
    }
}

/// A Pauli sum as text that [`qsim::PauliSum::parse`] reads back: `"0.5 XI - 1 ZZ"`.
pub fn pauli_text(sum: &qsim::PauliSum) -> String {
    let mut text = String::new();
    for (i, term) in sum.terms().iter().enumerate() {
        let (sign, c) = if term.coeff < 0.0 {
            ("-", -term.coeff)
        } else {
            ("+", term.coeff)
        };
        match (i, sign) {
            (0, "-") => text.push_str(&format!("-{c} {}", term.string)),
            (0, _) => text.push_str(&format!("{c} {}", term.string)),
            _ => text.push_str(&format!(" {sign} {c} {}", term.string)),
        }
    }
    text
}

/// A perturbation handed to the device: control `k` runs as `H_k + strength * matrices[k]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Perturbation {
    /// The strength `d`.
    pub strength: f64,
    /// One matrix per control, row-major.
    pub matrices: Vec<Vec<Complex>>,
}

impl Perturbation {
    /// The message form of an episode's perturbation.
    pub fn of(p: &qenv::EpisodePerturbation) -> Self {
        Self {
            strength: p.strength,
            matrices: p.matrices.iter().map(encode_matrix).collect(),
        }
    }
}

fn uniform_power() -> f64 {
    1.0
}

/// The problem as the environment states it in the handshake.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Problem {
    /// Number of qubits.
    pub n_qubits: usize,
    /// The nominal control Hamiltonians `H_0, ..., H_{K-1}` (step `t` applies control
    /// `(t - 1) mod K`).
    pub controls: Vec<Operator>,
    /// The nominal perturbation strength `d` the problem is posed at (a simulator device
    /// may use it for its own hidden perturbation; hardware has its own).
    pub delta: f64,
    /// The lower end of a spread of strengths, when the problem has one.
    pub delta_low: Option<f64>,
    /// The law of a spread's strengths (`qenv::EnvParams::delta_power`): a strength is
    /// `delta_low + (delta - delta_low) u^(1/k)`, `u ~ U[0, 1)`, `k` this power; 1 (the
    /// default, and what an older environment that omits it means) is uniform.
    #[serde(default = "uniform_power")]
    pub delta_power: f64,
    /// The cost observable of the privileged energy, when the problem has one.
    pub cost: Option<Operator>,
    /// Every Pauli string the environment may ask for, as labels (qubit 1 first).
    pub observables: Vec<String>,
}

/// A request from the environment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Request {
    /// The handshake: first message, exactly once.
    Hello {
        /// [`PROTOCOL_VERSION`].
        protocol: u32,
        /// The problem.
        problem: Problem,
    },
    /// Starts an episode.
    Start {
        /// The episode seed (a simulator device draws its hidden perturbation from it).
        seed: u64,
        /// The initial state's amplitudes.
        initial: Vec<Complex>,
        /// A perturbation to use instead of the device's own (for conformance tests of
        /// simulator devices; hardware refuses it).
        #[serde(skip_serializing_if = "Option::is_none", default)]
        perturbation: Option<Perturbation>,
    },
    /// Applies control `control` for `duration` (`exp(-i duration H_control)`).
    Apply {
        /// The control index, `0..K`.
        control: usize,
        /// The signed duration.
        duration: f64,
    },
    /// Estimates Pauli observables of the current state.
    Measure {
        /// Labels, qubit 1 first.
        observables: Vec<String>,
        /// Shots per observable; `None` asks for exact expectations.
        shots: Option<u64>,
    },
    /// Asks for the privileged metrics of the current state (simulator devices only).
    Privileged {
        /// The target state, when the task has one.
        target: Option<Vec<Complex>>,
    },
    /// Ends the session; the device replies and exits.
    Bye,
}

/// The device's handshake reply.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HelloReply {
    /// The protocol version the device speaks.
    pub protocol: u32,
    /// A name for messages.
    pub name: String,
    /// Its qubits.
    pub n_qubits: usize,
    /// Its controls.
    pub n_controls: usize,
    /// Whether it gives exact expectations.
    pub exact: bool,
    /// Whether it estimates from shots.
    pub shots: bool,
    /// Whether it reports privileged metrics.
    pub privileged: bool,
    /// The Pauli labels it can measure; absent or `null`: any.
    #[serde(default)]
    pub observables: Option<Vec<String>>,
}

/// The reply to `start`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartReply {
    /// The strength of the episode's perturbation, when the device knows it.
    #[serde(default)]
    pub strength: Option<f64>,
}

/// The reply to `measure`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeasureReply {
    /// One value per requested observable, in `[-1, 1]`.
    pub values: Vec<f64>,
    /// True when the values are exact expectations.
    #[serde(default)]
    pub exact: bool,
    /// Shots spent on the request, all observables together.
    #[serde(default)]
    pub shots: u64,
    /// Circuits run (preparation, replay of the episode's steps, measurement).
    #[serde(default)]
    pub circuits: u64,
}

/// The reply to `privileged`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PrivilegedReply {
    /// Fidelity with the target.
    #[serde(default)]
    pub fidelity: Option<f64>,
    /// Energy of the cost observable.
    #[serde(default)]
    pub energy: Option<f64>,
    /// Purity `Tr(rho^2)`.
    #[serde(default)]
    pub purity: Option<f64>,
}

/// The envelope of every reply: `ok`, and `error` when it is false.
#[derive(Clone, Debug, Deserialize)]
pub(crate) struct Envelope {
    pub(crate) ok: bool,
    #[serde(default)]
    pub(crate) error: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_are_tagged_by_op() {
        let r = Request::Apply {
            control: 1,
            duration: -0.5,
        };
        let text = serde_json::to_string(&r).unwrap();
        assert_eq!(text, r#"{"op":"apply","control":1,"duration":-0.5}"#);
        let back: Request = serde_json::from_str(&text).unwrap();
        assert_eq!(back, r);
        assert_eq!(
            serde_json::to_string(&Request::Bye).unwrap(),
            r#"{"op":"bye"}"#
        );
    }

    #[test]
    fn matrices_are_row_major_pairs() {
        // sigma_y = [[0, -i], [i, 0]]: row-major (0,0) (0,1) (1,0) (1,1).
        let y = HermitianMatrix::from_row_major(
            2,
            &[
                C64::new(0.0, 0.0),
                C64::new(0.0, -1.0),
                C64::new(0.0, 1.0),
                C64::new(0.0, 0.0),
            ],
        )
        .unwrap();
        assert_eq!(
            encode_matrix(&y),
            vec![[0.0, 0.0], [0.0, -1.0], [0.0, 1.0], [0.0, 0.0]]
        );
    }

    #[test]
    fn pauli_text_parses_back() {
        let sum = qsim::PauliSum::parse("-0.5 X1 Z2 + 0.25 YY - 2e-3 ZI", 2).unwrap();
        let text = pauli_text(&sum);
        assert_eq!(text, "-0.5 XZ + 0.25 YY - 0.002 ZI");
        assert_eq!(qsim::PauliSum::parse(&text, 2).unwrap(), sum);
    }

    #[test]
    fn replies_take_missing_options_as_none() {
        let r: MeasureReply = serde_json::from_str(r#"{"ok":true,"values":[0.5]}"#).unwrap();
        assert_eq!(r.values, vec![0.5]);
        assert!(!r.exact && r.shots == 0 && r.circuits == 0);
    }
}
