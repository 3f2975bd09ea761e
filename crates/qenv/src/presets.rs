//! Parameters of the paper's experiments (Section IV), plus their N-qubit generalisations.
//! Every preset returns unchecked [`EnvParams`]: change any field, then `check()`.
//!
//! Common to all: action bounds `[-5, 5]` clipped ([`BoundsPolicy::Clip`]), a fresh
//! perturbation per trajectory, exact observations.

use qsim::models;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use crate::observation::{Estimator, FinalMeasurement, Mask, ObservationParams};
use crate::params::{
    BoundsPolicy, EnvParams, HamiltonianSpec, PauliTermSpec, PerturbationMode, RewardParams,
    StateSpec,
};

/// Default instance seed of [`qaoa6`] (the paper's arXiv number): the weights `w_jk` are
/// `qsim::models::random_weights(6, ChaCha8Rng::seed_from_u64(QAOA6_INSTANCE_SEED))`.
pub const QAOA6_INSTANCE_SEED: u64 = 220_614_420;

/// Reward scale of the one-qubit task (Section IV.A).
pub const SIGMA_ONE_QUBIT: f64 = 10.0;
/// Reward scale of the two-qubit task (Section IV.B).
pub const SIGMA_TWO_QUBIT: f64 = 3.5;
/// Reward scale of the QAOA task (Section IV.C).
pub const SIGMA_QAOA: f64 = 10.0;
/// The paper's action bound: durations in `[-ACTION_BOUND, ACTION_BOUND]`.
pub const ACTION_BOUND: f64 = 5.0;

/// The observation sets of the two-qubit experiment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum TwoQubitObservables {
    /// eq. 18: `x1, z1, x2, z2, x1x2, z1z2` (the default).
    #[default]
    O,
    /// eq. 19: `x1, z1, x2, z2`.
    O1,
    /// eq. 20: `x1, z1, x2, z2, z1z2`.
    O2,
    /// eq. 21: as printed in the paper, the same six as eq. 18.
    O3,
    /// eq. 22: `x1, z1, x2, z2, x1x2, z1z2, x1z2, z1x2`.
    O4,
}

impl TwoQubitObservables {
    /// The dense labels (qubit 1 leftmost).
    pub fn labels(self) -> Vec<&'static str> {
        match self {
            Self::O | Self::O3 => vec!["XI", "ZI", "IX", "IZ", "XX", "ZZ"],
            Self::O1 => vec!["XI", "ZI", "IX", "IZ"],
            Self::O2 => vec!["XI", "ZI", "IX", "IZ", "ZZ"],
            Self::O4 => vec!["XI", "ZI", "IX", "IZ", "XX", "ZZ", "XZ", "ZX"],
        }
    }
}

fn term(coeff: f64, label: &str) -> PauliTermSpec {
    PauliTermSpec {
        coeff,
        label: label.to_owned(),
    }
}

fn base(
    n_qubits: usize,
    h0: HamiltonianSpec,
    h1: HamiltonianSpec,
    p: usize,
    delta: f64,
) -> EnvParams {
    EnvParams {
        n_qubits,
        controls: vec![h0, h1],
        // Saturates instead of overflowing; check() rejects anything above MAX_STEPS.
        steps: p.saturating_mul(2),
        delta,
        delta_low: None,
        delta_power: 1.0,
        perturbation: PerturbationMode::Fresh,
        initial: StateSpec::Plus,
        target: None,
        observation: ObservationParams::exact::<&str>(&[]),
        reward: RewardParams::StateTransfer { sigma: 1.0 },
        action_low: -ACTION_BOUND,
        action_high: ACTION_BOUND,
        bounds_policy: BoundsPolicy::Clip,
        action_offset: Vec::new(),
        action_scale: 1.0,
        cost: None,
        decoherence: Vec::new(),
        mismatch: Default::default(),
        open_method: Default::default(),
        quantum_trajectories: crate::DEFAULT_QUANTUM_TRAJECTORIES,
    }
}

/// One qubit (Section IV.A): `H0 = -1/2 sz + 2 sx`, `H1 = -1/2 sz - 2 sx` (eq. 9),
/// `|0> -> (|0> + sqrt2 |1>)/sqrt3` (eq. 8), observe `sx, sz`, 20 steps (`p = 10`),
/// `sigma = 10`.
pub fn single_qubit(delta: f64) -> EnvParams {
    let mut params = base(
        1,
        HamiltonianSpec::PauliSum {
            terms: vec![term(-0.5, "Z"), term(2.0, "X")],
        },
        HamiltonianSpec::PauliSum {
            terms: vec![term(-0.5, "Z"), term(-2.0, "X")],
        },
        10,
        delta,
    );
    params.initial = StateSpec::Basis { index: 0 };
    params.target = Some(StateSpec::Amplitudes {
        re: vec![1.0, std::f64::consts::SQRT_2],
        im: Vec::new(),
    });
    params.observation = ObservationParams::exact(&["X", "Z"]);
    params.reward = RewardParams::StateTransfer {
        sigma: SIGMA_ONE_QUBIT,
    };
    params
}

/// The generalisation test of Fig. 7b: [`single_qubit`] with initial and target states
/// drawn per trajectory from eq. 10-11.
pub fn single_qubit_random_states(delta: f64) -> EnvParams {
    let mut params = single_qubit(delta);
    params.initial = StateSpec::RandomReal;
    params.target = Some(StateSpec::RandomReal);
    params
}

/// Two qubits (Section IV.B): `H0 = -1/2 z1 z2`, `H1 = -x1 - x2` (eq. 15), `|++>`
/// (eq. 16), target the ground state of `H0 + H1` (eq. 17), observation set `set`
/// (eq. 18-22), `sigma = 3.5`. The paper does not give the step count; we use 20
/// (`p = 10`) as in the one-qubit case (change `p` to taste).
pub fn two_qubit(delta: f64, set: TwoQubitObservables) -> EnvParams {
    let mut params = spin_chain(2, 10, delta);
    params.observation = ObservationParams::exact(&set.labels());
    params
}

/// The N-qubit spin chain (eq. 12-14) with `J = 1/2` as in the paper: `H0 = -J sum
/// z_j z_{j+1}`, `H1 = -sum x_j`, `|+>^N`, target the ground state of `H0 + H1`, observe
/// `x_j, z_j` for every qubit then `x_j x_{j+1}, z_j z_{j+1}` for every neighbour pair
/// (eq. 18 at `N = 2`), `sigma = 3.5`, `2p` steps.
pub fn spin_chain(n_qubits: usize, p: usize, delta: f64) -> EnvParams {
    let mut params = base(
        n_qubits,
        HamiltonianSpec::IsingChain { coupling: 0.5 },
        HamiltonianSpec::TransverseField,
        p,
        delta,
    );
    params.target = Some(StateSpec::GroundStateOfSum);
    let mut labels = Vec::new();
    // Beyond qsim's limit check() fails on n_qubits; skip the O(N) labels.
    let n_labelled = if n_qubits > qsim::MAX_QUBITS {
        0
    } else {
        n_qubits
    };
    for j in 1..=n_labelled {
        labels.push(format!("X{j}"));
        labels.push(format!("Z{j}"));
    }
    for j in 1..n_labelled {
        labels.push(format!("X{j} X{}", j + 1));
        labels.push(format!("Z{j} Z{}", j + 1));
    }
    params.observation = ObservationParams::exact(&labels);
    params.reward = RewardParams::StateTransfer {
        sigma: SIGMA_TWO_QUBIT,
    };
    params
}

/// The QAOA weights of an instance: `N(N-1)/2` values `U(0,1)` in eq. 6-4 order, from
/// `ChaCha8Rng::seed_from_u64(instance_seed)`.
pub fn qaoa_weights(n_qubits: usize, instance_seed: u64) -> Vec<f64> {
    // Beyond qsim's limit `random_weights` returns no weights and check() rejects the size.
    let mut rng = ChaCha8Rng::seed_from_u64(instance_seed);
    models::random_weights(n_qubits, &mut rng)
}

/// Weighted QAOA on `N` qubits (Section IV.C): `H0 = sum_{j<k} w_jk z_j z_k` (eq. 6-1,
/// weights from [`qaoa_weights`]), `H1 = -sum x_j` (eq. 6-2), `|+>^N` (eq. 6-3), `2p`
/// steps. All `N(N-1)/2` `<z_j z_k>` are observed (eq. 6-4 order); those with
/// `k - j <= 2` are real (eq. 6-5: 9 of 15 at `N = 6`), the rest `U(-1, 1)` noise. Reward
/// `sigma (E_obs(t) - E_obs(t+1))`, `sigma = 10`, all terms real at the last step. Reports
/// `<H0>` and the approximation ratio `R_p` (Section IV.C) as privileged metrics.
pub fn qaoa(n_qubits: usize, p: usize, delta: f64, instance_seed: u64) -> EnvParams {
    let weights = qaoa_weights(n_qubits, instance_seed);
    let cost = HamiltonianSpec::WeightedZz {
        weights: weights.clone(),
    };
    let mut params = base(
        n_qubits,
        cost.clone(),
        HamiltonianSpec::TransverseField,
        p,
        delta,
    );
    // Beyond qsim's limit `zz_pairs` is empty and check() fails on n_qubits.
    let pairs = models::zz_pairs(n_qubits);
    let labels: Vec<String> = pairs
        .iter()
        .map(|pair| format!("Z{} Z{}", pair.first + 1, pair.second + 1))
        .collect();
    let real = pairs
        .iter()
        .enumerate()
        .filter(|(_, pair)| pair.second - pair.first <= 2)
        .map(|(i, _)| i)
        .collect();
    params.observation = ObservationParams {
        observables: labels,
        mask: Mask::RealIndices { indices: real },
        estimator: Estimator::Exact,
        final_measurement: FinalMeasurement::FullBeforeAndAfter,
        goal_conditioned: false,
    };
    params.reward = RewardParams::ObservedEnergy {
        sigma: SIGMA_QAOA,
        weights,
    };
    params.cost = Some(cost);
    params
}

/// The paper's 6-qubit QAOA: [`qaoa`] with `N = 6`, `p = 5` and instance
/// [`QAOA6_INSTANCE_SEED`].
pub fn qaoa6(delta: f64) -> EnvParams {
    qaoa(6, 5, delta, QAOA6_INSTANCE_SEED)
}
