//! Unchecked environment parameters ([`EnvParams`]) and the checked [`EnvConfig`].

use std::sync::Arc;

use qsim::{
    C64, Hamiltonian, HermitianMatrix, PauliString, PauliSum, SpectrumBounds, StateVector, models,
};

use crate::env::EnvSpec;
use crate::observation::{ObservationModel, ObservationParams};
use crate::reward::{ObservedEnergyReward, RewardModel, StateTransferReward};
use crate::{QenvError, Result};

/// Largest qubit count for anything that needs a dense `2^N x 2^N` matrix: a perturbation
/// (`d > 0`), or a target defined as a ground state. At 12 qubits one dense complex matrix
/// is 256 MiB and one eigendecomposition takes seconds.
pub const MAX_DENSE_QUBITS: usize = 12;

/// Largest number of steps per trajectory: far beyond any experiment (the paper's `2p`
/// is at most 30), small enough that per-trajectory buffers of that many entries always fit.
pub const MAX_STEPS: usize = 1 << 21;

/// The largest perturbation strength `d` accepted: the paper's range is `[0, 2]`; far
/// beyond `d = 10^3` the perturbation `d H~` (entries of order `d`) swamps any control and
/// the durations' phases lose all precision.
pub const MAX_DELTA: f64 = 1e3;

/// The largest magnitude of an action bound, a reference schedule's duration or an applied
/// duration (`action_scale` times a bound): far beyond any experiment's durations (the
/// paper's are at most 5), small enough that a step's phases `t E` keep their precision.
pub const MAX_DURATION: f64 = 1e6;

/// What to do with an action outside `[action_low, action_high]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum BoundsPolicy {
    /// Clip it to the nearest bound (the default: exploration noise may step outside).
    #[default]
    Clip,
    /// Reject it with [`QenvError::ActionOutOfBounds`].
    Error,
}

/// One weighted Pauli string of a [`HamiltonianSpec::PauliSum`].
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct PauliTermSpec {
    /// Real coefficient.
    pub coeff: f64,
    /// Dense (`"XZ"`) or sparse 1-based (`"X1 Z2"`) label.
    pub label: String,
}

/// A control Hamiltonian, in a form that can be stored in a configuration file.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum HamiltonianSpec {
    /// `sum_i c_i P_i` (e.g. eq. 9: `-1/2 sz + 2 sx`).
    PauliSum {
        /// The terms.
        terms: Vec<PauliTermSpec>,
    },
    /// Ising chain `-J sum_j z_j z_{j+1}` (eq. 12).
    IsingChain {
        /// Coupling `J`.
        coupling: f64,
    },
    /// Transverse field `-sum_j x_j` (eq. 13, 6-2).
    TransverseField,
    /// Weighted all-to-all `sum_{j<k} w_jk z_j z_k` (eq. 6-1), weights in eq. 6-4 order.
    WeightedZz {
        /// `N(N-1)/2` weights.
        weights: Vec<f64>,
    },
    /// Diagonal Hamiltonian with these `2^N` entries.
    Diagonal {
        /// Diagonal entries.
        entries: Vec<f64>,
    },
}

impl HamiltonianSpec {
    /// Build the qsim Hamiltonian on `n_qubits` qubits.
    pub fn build(&self, n_qubits: usize) -> Result<Hamiltonian> {
        if n_qubits == 0 || n_qubits > qsim::MAX_QUBITS {
            return Err(QenvError::InvalidQubitCount {
                n_qubits,
                max: qsim::MAX_QUBITS,
            });
        }
        Ok(match self {
            Self::PauliSum { terms } => {
                let mut sum = PauliSum::new(n_qubits)?;
                for term in terms {
                    if !term.coeff.is_finite() {
                        return Err(QenvError::NonFiniteParameter {
                            what: "Pauli coefficient",
                        });
                    }
                    if term.coeff.abs() > MAX_PAULI_COEFFICIENT {
                        return Err(QenvError::CoefficientTooLarge {
                            label: term.label.clone(),
                            coeff: term.coeff,
                        });
                    }
                    let string = PauliString::parse(&term.label, n_qubits).map_err(|source| {
                        QenvError::InvalidObservable {
                            label: term.label.clone(),
                            source,
                        }
                    })?;
                    sum.push(term.coeff, string)?;
                }
                Hamiltonian::pauli_sum(sum)
            }
            Self::IsingChain { coupling } => {
                if !coupling.is_finite() {
                    return Err(QenvError::NonFiniteParameter { what: "coupling J" });
                }
                models::ising_chain(n_qubits, *coupling)?
            }
            Self::TransverseField => models::transverse_field(n_qubits)?,
            Self::WeightedZz { weights } => {
                let expected = n_qubits * n_qubits.saturating_sub(1) / 2;
                if weights.len() != expected {
                    return Err(QenvError::WrongLength {
                        what: "ZZ weights",
                        expected,
                        found: weights.len(),
                    });
                }
                if weights.iter().any(|w| !w.is_finite()) {
                    return Err(QenvError::NonFiniteParameter { what: "ZZ weight" });
                }
                models::weighted_zz(n_qubits, weights)?
            }
            Self::Diagonal { entries } => {
                let expected = 1usize << n_qubits;
                if entries.len() != expected {
                    return Err(QenvError::WrongLength {
                        what: "diagonal entries",
                        expected,
                        found: entries.len(),
                    });
                }
                Hamiltonian::diagonal(n_qubits, entries.clone())?
            }
        })
    }
}

/// An initial or target state.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum StateSpec {
    /// Computational basis state `|index>` (qubit 1 is the most significant bit).
    Basis {
        /// Basis index in `0..2^N`.
        index: usize,
    },
    /// `|+>^N` (eq. 14, 6-3).
    Plus,
    /// Given amplitudes (length `2^N`), normalised on check; `im` may be empty (real state).
    Amplitudes {
        /// Real parts.
        re: Vec<f64>,
        /// Imaginary parts (empty or length `2^N`).
        im: Vec<f64>,
    },
    /// Ground state of `H0 + H1` of the unperturbed Hamiltonians (eq. 17).
    GroundStateOfSum,
    /// Drawn per trajectory: each qubit `a|0> + sqrt(1 - a^2)|1>`, `a ~ U(0,1)`
    /// (eq. 10-11; a product of such qubits for `N > 1`).
    RandomReal,
    /// Drawn per trajectory from the Haar measure.
    Haar,
}

/// A fixed perturbation matrix, row-major, Hermitian.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct MatrixSpec {
    /// Real parts, `dim * dim`, row-major.
    pub re: Vec<f64>,
    /// Imaginary parts, `dim * dim`, row-major.
    pub im: Vec<f64>,
}

impl MatrixSpec {
    /// From a qsim Hermitian matrix.
    pub fn from_hermitian(m: &HermitianMatrix) -> Self {
        let data = m.as_matrix().to_row_major();
        Self {
            re: data.iter().map(|z| z.re).collect(),
            im: data.iter().map(|z| z.im).collect(),
        }
    }

    fn build(&self, dim: usize) -> Result<HermitianMatrix> {
        let n = dim * dim;
        for (what, len) in [
            ("perturbation re", self.re.len()),
            ("perturbation im", self.im.len()),
        ] {
            if len != n {
                return Err(QenvError::WrongLength {
                    what,
                    expected: n,
                    found: len,
                });
            }
        }
        let data: Vec<C64> = self
            .re
            .iter()
            .zip(&self.im)
            .map(|(&re, &im)| C64::new(re, im))
            .collect();
        Ok(HermitianMatrix::from_row_major(dim, &data)?)
    }
}

/// How the perturbations `H~_k` (one per control) are chosen (Section IV.A).
#[derive(Clone, Debug, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum PerturbationMode {
    /// A fresh draw per trajectory from the reset seed, the matrices in control order (the
    /// paper's training and testing protocol).
    #[default]
    Fresh,
    /// One draw (a matrix per control) made once from `seed` and used for every trajectory.
    FixedSeed {
        /// Seed of the draw.
        seed: u64,
    },
    /// Given matrices `H~_k`, one per control, used for every trajectory.
    Fixed {
        /// `H~_0, ..., H~_{K-1}`.
        matrices: Vec<MatrixSpec>,
    },
}

/// Built-in reward models.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum RewardParams {
    /// [`StateTransferReward`]: needs a target.
    StateTransfer {
        /// Scale `sigma > 0`.
        sigma: f64,
    },
    /// [`ObservedEnergyReward`]: one weight per observable.
    ObservedEnergy {
        /// Scale `sigma > 0`.
        sigma: f64,
        /// Weights `w_i` of `E_obs = sum_i w_i o_i`.
        weights: Vec<f64>,
    },
}

/// Unchecked parameters of a [`crate::ControlEnv`]. Every field is public; call
/// [`EnvParams::check`] to get an [`EnvConfig`]. The presets in [`crate::presets`] fill
/// these in for the paper's experiments.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct EnvParams {
    /// Number of qubits `N`.
    pub n_qubits: usize,
    /// The control Hamiltonians `H_0, ..., H_{K-1}` (at least one): step `t = 1..T`
    /// applies `exp(-i a_t (H_k + d H~_k))` with `k = (t - 1) mod K`, so two controls are
    /// the paper's alternation `H0, H1, H0, ...` (eq. 7).
    pub controls: Vec<HamiltonianSpec>,
    /// Steps per trajectory `T` (the paper's `2p`).
    pub steps: usize,
    /// Perturbation strength `d >= 0` in `H_k + d H~_k`; at `d = 0` nothing is drawn.
    /// With [`EnvParams::delta_low`] set, the upper end of the strengths drawn.
    pub delta: f64,
    /// A spread of strengths (beyond the paper): `Some(low)` draws each trajectory's
    /// strength uniformly from `[low, delta]`, after its perturbation pair, from the same
    /// seeded stream (so a seed keeps its pair whatever the spread). For a controller that
    /// must work over a range of `d` rather than at one. Needs
    /// [`PerturbationMode::Fresh`] and `0 <= low <= delta`; `None` (the default): every
    /// trajectory has strength `delta`, the paper's protocol.
    #[cfg_attr(feature = "serde", serde(default))]
    pub delta_low: Option<f64>,
    /// The law of a spread's strengths (beyond the paper): with [`EnvParams::delta_low`]
    /// `= Some(low)`, a trajectory's strength is `low + (delta - low) u^(1/k)`, `u ~ U[0, 1)`,
    /// `k` this power, i.e. the density of `d` on `[low, delta]` is proportional to
    /// `(d - low)^(k - 1)`. `1` (the default): uniform, as [`EnvParams::delta_low`] alone;
    /// `2`: a density rising linearly to the top of the range, for a range whose largest
    /// strengths are the hardest. Finite and `> 0`; other than 1 only with a spread.
    #[cfg_attr(feature = "serde", serde(default = "unit_scale"))]
    pub delta_power: f64,
    /// How `H~_0, H~_1` are chosen.
    pub perturbation: PerturbationMode,
    /// Initial state `|psi_i>`.
    pub initial: StateSpec,
    /// Target state `|psi_f>` (`None` for QAOA, which has no target).
    pub target: Option<StateSpec>,
    /// Observation model.
    pub observation: ObservationParams,
    /// Reward model.
    pub reward: RewardParams,
    /// Lower action bound (duration); the paper uses -5.
    pub action_low: f64,
    /// Upper action bound; the paper uses 5.
    pub action_high: f64,
    /// What to do with out-of-range actions.
    pub bounds_policy: BoundsPolicy,
    /// A reference schedule the actions are added to: step `t` applies its Hamiltonian for
    /// `action_offset[t-1] + a_t` (a residual policy on a fixed schedule, e.g. a TQA ramp;
    /// beyond the paper). Empty (the default): the action is the duration. Otherwise one
    /// finite entry per step (`2p`); bounds apply to `a_t`, not to the sum.
    #[cfg_attr(feature = "serde", serde(default))]
    pub action_offset: Vec<f64>,
    /// Durations per unit of action: step `t` applies `action_offset[t-1] + action_scale
    /// a_t` (beyond the paper; default 1, the paper's). A scale below 1 gives the agent
    /// finer units, e.g. for a residual policy whose corrections are small: the networks
    /// then see the corrections and their exploration noise as numbers of order one.
    /// Bounds, noise and the action penalty stay in action units. Finite and `> 0`.
    #[cfg_attr(feature = "serde", serde(default = "unit_scale"))]
    pub action_scale: f64,
    /// An energy observable `H_C` whose `<H_C>` and approximation ratio
    /// `R = 1 - (E - E_min)/(E_max - E_min)` are reported in [`crate::Privileged`] (the
    /// QAOA cost `H0`); `None`: none.
    #[cfg_attr(feature = "serde", serde(default))]
    pub cost: Option<HamiltonianSpec>,
    /// T1/T2 decoherence while the controls act (beyond the paper): empty (the default) is
    /// the paper's closed system, one entry applies to every qubit, `N` entries are per
    /// qubit. A step of duration `a` then evolves the density matrix under the Lindblad
    /// equation with `sign(a) H_k(d)` for the time `|a|` (see `qsim::LindbladPropagator`);
    /// at most [`qsim::MAX_LINDBLAD_QUBITS`] qubits.
    #[cfg_attr(feature = "serde", serde(default))]
    pub decoherence: Vec<qsim::CoherenceTimes>,
    /// Model mismatch of the in-process simulator (beyond the paper; see
    /// [`crate::mismatch`]): detuning, amplitude miscalibration, residual ZZ coupling,
    /// drift, each optionally spread per episode. Off by default (the paper's model is the
    /// truth). The hidden perturbation of a seed is the same with or without it.
    #[cfg_attr(feature = "serde", serde(default))]
    pub mismatch: crate::MismatchParams,
    /// How an open system (with [`EnvParams::decoherence`]) is simulated: exact density
    /// matrices, quantum trajectories, or by qubit count (the default; see [`OpenMethod`]).
    #[cfg_attr(feature = "serde", serde(default))]
    pub open_method: OpenMethod,
    /// Quantum trajectories per episode with [`OpenMethod::Trajectories`]: every
    /// expectation and privileged metric is their mean (a sample whose standard error falls
    /// as `1/sqrt(M)`). At least 1, at most [`MAX_QUANTUM_TRAJECTORIES`]; default 100.
    #[cfg_attr(feature = "serde", serde(default = "default_quantum_trajectories"))]
    pub quantum_trajectories: usize,
}

/// The largest [`EnvParams::quantum_trajectories`]: each trajectory holds a state of
/// `2^N` amplitudes and its generator.
pub const MAX_QUANTUM_TRAJECTORIES: usize = 1 << 16;

/// The default [`EnvParams::quantum_trajectories`].
pub const DEFAULT_QUANTUM_TRAJECTORIES: usize = 100;

#[cfg(feature = "serde")]
fn default_quantum_trajectories() -> usize {
    DEFAULT_QUANTUM_TRAJECTORIES
}

/// How an open system is simulated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(rename_all = "snake_case")
)]
pub enum OpenMethod {
    /// Density matrices up to [`AUTO_DENSITY_QUBITS`] qubits, trajectories beyond (the
    /// density matrix's Liouvillian costs `O(16^N)` per step and `O(64^N)` to prepare;
    /// one open trajectory took 6.9 s at 5 qubits and 310 s at 6).
    #[default]
    Auto,
    /// Exact density matrices under Lindblad steps (`qsim::LindbladPropagator`), at most
    /// `qsim::MAX_LINDBLAD_QUBITS` qubits.
    Density,
    /// The mean over [`EnvParams::quantum_trajectories`] Monte Carlo wave-function
    /// trajectories (`qsim::TrajectoryPropagator`), at most `qsim::MAX_TRAJECTORY_QUBITS`.
    Trajectories,
}

/// The most qubits [`OpenMethod::Auto`] simulates with density matrices.
pub const AUTO_DENSITY_QUBITS: usize = 4;

/// Where an initial or target state comes from, after checking.
#[derive(Clone, Debug)]
pub(crate) enum StateSource {
    /// The same state every trajectory.
    Fixed { state: StateVector },
    /// eq. 10-11 per qubit, per trajectory.
    RandomReal,
    /// Haar-random per trajectory.
    Haar,
}

/// The perturbations `H~_k`, one per control.
pub(crate) type Perturbations = Vec<HermitianMatrix>;

/// The hidden perturbation of one episode ([`EnvConfig::episode_perturbation`]): control
/// `k` runs as `H_k + strength * matrices[k]`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodePerturbation {
    /// The strength `d` of this episode (drawn from a spread when there is one).
    pub strength: f64,
    /// One Hermitian matrix `H~_k` per control.
    pub matrices: Vec<HermitianMatrix>,
}

/// Draws one perturbation per control, in control order, from `rng` (for two controls the
/// paper's pair `H~_0, H~_1`).
pub(crate) fn draw_perturbations(
    dim: usize,
    k: usize,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<Perturbations> {
    (0..k)
        .map(|_| Ok(HermitianMatrix::random_perturbation(dim, rng)?))
        .collect()
}

/// Checked configuration of a [`crate::ControlEnv`]; cheap to clone (the reward model is
/// shared).
#[derive(Clone, Debug)]
pub struct EnvConfig {
    pub(crate) params: EnvParams,
    pub(crate) spec: EnvSpec,
    pub(crate) controls: Vec<Hamiltonian>,
    pub(crate) cost: Option<Hamiltonian>,
    pub(crate) fixed_perturbation: Option<Perturbations>,
    pub(crate) initial: StateSource,
    pub(crate) target: Option<StateSource>,
    pub(crate) observation: ObservationModel,
    pub(crate) reward: Arc<dyn RewardModel>,
    pub(crate) energy_bounds: Option<SpectrumBounds>,
    /// Checked decoherence; `None` for a closed system.
    pub(crate) decoherence: Option<qsim::Decoherence>,
    /// Checked model mismatch.
    pub(crate) mismatch: crate::mismatch::Mismatch,
    /// Quantum trajectories per episode when an open system runs on them (`None`: density
    /// matrices, or a closed system).
    pub(crate) trajectories: Option<usize>,
}

/// The largest reward scale: rewards are `sigma` times distances or energies of order 1, so
/// a larger one only risks overflowing the returns (1e300 does).
pub const MAX_SIGMA: f64 = 1e6;

/// The largest magnitude of a Pauli coefficient of a control or cost: far beyond any
/// physical ratio of energies, small enough that exponentials and eigenvalues stay finite.
pub const MAX_PAULI_COEFFICIENT: f64 = 1e6;

fn check_sigma(sigma: f64) -> Result<()> {
    if sigma.is_finite() && sigma > 0.0 && sigma <= MAX_SIGMA {
        Ok(())
    } else {
        Err(QenvError::InvalidSigma { sigma })
    }
}

#[cfg(feature = "serde")]
fn unit_scale() -> f64 {
    1.0
}

impl EnvParams {
    /// The duration step `step_index + 1` applies for action `a`: `action_scale * a`, plus
    /// `action_offset[step_index]` when there is a reference schedule.
    pub fn applied_duration(&self, step_index: usize, a: f64) -> f64 {
        let scaled = self.action_scale * a;
        match self.action_offset.get(step_index) {
            Some(offset) => offset + scaled,
            None => scaled,
        }
    }

    /// Validate everything and precompute what does not change between trajectories
    /// (Hamiltonians, fixed states, fixed perturbations, spectrum bounds).
    pub fn check(&self) -> Result<EnvConfig> {
        let n = self.n_qubits;
        let needs_dense = self.delta > 0.0
            || matches!(self.target, Some(StateSpec::GroundStateOfSum))
            || matches!(self.initial, StateSpec::GroundStateOfSum);
        if self.controls.is_empty() {
            return Err(QenvError::NoControls);
        }
        let max = if needs_dense {
            MAX_DENSE_QUBITS
        } else {
            qsim::MAX_QUBITS
        };
        if n == 0 || n > max {
            return Err(QenvError::InvalidQubitCount { n_qubits: n, max });
        }
        if !(self.delta.is_finite() && (0.0..=MAX_DELTA).contains(&self.delta)) {
            return Err(QenvError::InvalidDelta { delta: self.delta });
        }
        if let Some(low) = self.delta_low {
            let reason = if !(low.is_finite() && low >= 0.0 && low <= self.delta) {
                Some("needs 0 <= low <= delta")
            } else if self.perturbation != PerturbationMode::Fresh {
                Some("needs a fresh perturbation per trajectory")
            } else {
                None
            };
            if let Some(reason) = reason {
                return Err(QenvError::InvalidDeltaRange {
                    low,
                    high: self.delta,
                    reason,
                });
            }
        }
        let power_reason = if !(self.delta_power.is_finite() && self.delta_power > 0.0) {
            Some("must be finite and > 0")
        } else if self.delta_low.is_none() && self.delta_power != 1.0 {
            Some("shapes a spread of strengths: set delta_low too")
        } else {
            None
        };
        if let Some(reason) = power_reason {
            return Err(QenvError::InvalidDeltaPower {
                power: self.delta_power,
                reason,
            });
        }
        if self.steps == 0 || self.steps > MAX_STEPS {
            return Err(QenvError::InvalidSteps { steps: self.steps });
        }
        let horizon = self.steps;
        if !(self.action_low.is_finite()
            && self.action_high.is_finite()
            && self.action_low < self.action_high)
        {
            return Err(QenvError::InvalidBounds {
                low: self.action_low,
                high: self.action_high,
            });
        }
        let widest_bound = self.action_low.abs().max(self.action_high.abs());
        if widest_bound > MAX_DURATION {
            return Err(QenvError::InvalidBounds {
                low: self.action_low,
                high: self.action_high,
            });
        }
        let widest = self.action_scale * widest_bound;
        if !(self.action_scale.is_finite() && self.action_scale > 0.0 && widest <= MAX_DURATION) {
            return Err(QenvError::InvalidActionScale {
                scale: self.action_scale,
            });
        }
        if !self.action_offset.is_empty() {
            if self.action_offset.len() != horizon {
                return Err(QenvError::WrongLength {
                    what: "action offsets (one per step)",
                    expected: horizon,
                    found: self.action_offset.len(),
                });
            }
            if self.action_offset.iter().any(|x| !x.is_finite()) {
                return Err(QenvError::NonFiniteParameter {
                    what: "action offset",
                });
            }
            if let Some(x) = self.action_offset.iter().find(|x| x.abs() > MAX_DURATION) {
                return Err(QenvError::DurationTooLarge {
                    what: "action offset",
                    value: *x,
                });
            }
        }
        let controls = self
            .controls
            .iter()
            .map(|spec| spec.build(n))
            .collect::<Result<Vec<_>>>()?;
        for (index, h) in controls.iter().enumerate() {
            if h.n_qubits() != n {
                return Err(QenvError::HamiltonianQubits {
                    index,
                    expected: n,
                    found: h.n_qubits(),
                });
            }
            // Zero, or a multiple of the identity: a global phase that steers nothing.
            let trivial = match (h.as_pauli_sum(), h.diagonal_entries()) {
                (Some(sum), _) => sum
                    .terms()
                    .iter()
                    .all(|t| t.coeff == 0.0 || t.string.weight() == 0),
                (None, Some(d)) => d.iter().all(|&x| x == d[0]),
                (None, None) => false,
            };
            if trivial {
                return Err(QenvError::TrivialControl { index });
            }
        }
        let cost = match &self.cost {
            Some(spec) => Some(spec.build(n)?),
            None => None,
        };
        let dim = controls[0].dim();
        let k = controls.len();
        let fixed_perturbation = match &self.perturbation {
            PerturbationMode::Fresh => None,
            // At d = 0 the perturbation is never used: do not draw a dense matrix for it.
            PerturbationMode::FixedSeed { .. } if self.delta == 0.0 => None,
            PerturbationMode::FixedSeed { seed } => {
                let mut rng =
                    crate::control::stream_rng(*seed, crate::control::STREAM_PERTURBATION);
                Some(draw_perturbations(dim, k, &mut rng)?)
            }
            PerturbationMode::Fixed { matrices } => {
                if matrices.len() != k {
                    return Err(QenvError::WrongLength {
                        what: "fixed perturbations (one per control)",
                        expected: k,
                        found: matrices.len(),
                    });
                }
                Some(
                    matrices
                        .iter()
                        .map(|m| m.build(dim))
                        .collect::<Result<Vec<_>>>()?,
                )
            }
        };
        let initial = self.state_source(&self.initial, &controls)?;
        let target = match &self.target {
            None => None,
            Some(spec) => Some(self.state_source(spec, &controls)?),
        };
        let observation = self.observation.check(n)?;
        if observation.goal_conditioned() && target.is_none() {
            return Err(QenvError::MissingTarget {
                reason: "goal-conditioned observations",
            });
        }
        let reward: Arc<dyn RewardModel> = match &self.reward {
            RewardParams::StateTransfer { sigma } => {
                check_sigma(*sigma)?;
                if target.is_none() {
                    return Err(QenvError::MissingTarget {
                        reason: "the state-transfer reward",
                    });
                }
                Arc::new(StateTransferReward { sigma: *sigma })
            }
            RewardParams::ObservedEnergy { sigma, weights } => {
                check_sigma(*sigma)?;
                if weights.len() != observation.len() {
                    return Err(QenvError::WrongLength {
                        what: "reward weights",
                        expected: observation.len(),
                        found: weights.len(),
                    });
                }
                if weights.iter().any(|w| !w.is_finite()) {
                    return Err(QenvError::NonFiniteParameter {
                        what: "reward weight",
                    });
                }
                Arc::new(ObservedEnergyReward {
                    sigma: *sigma,
                    weights: weights.clone(),
                })
            }
        };
        let energy_bounds = match &cost {
            Some(h) => Some(h.spectrum_bounds()?),
            None => None,
        };
        let decoherence = match self.decoherence.len() {
            0 => None,
            1 => Some(qsim::Decoherence::uniform(n, self.decoherence[0])?),
            _ => Some(qsim::Decoherence::per_qubit(n, &self.decoherence)?),
        }
        .filter(|d| !d.is_closed());
        if !(1..=MAX_QUANTUM_TRAJECTORIES).contains(&self.quantum_trajectories) {
            return Err(QenvError::InvalidQuantumTrajectories {
                count: self.quantum_trajectories,
            });
        }
        let trajectories = match self.open_method {
            OpenMethod::Auto => n > AUTO_DENSITY_QUBITS,
            OpenMethod::Density => false,
            OpenMethod::Trajectories => true,
        };
        let max = if trajectories {
            qsim::MAX_TRAJECTORY_QUBITS
        } else {
            qsim::MAX_LINDBLAD_QUBITS
        };
        if decoherence.is_some() && n > max {
            return Err(QenvError::InvalidQubitCount { n_qubits: n, max });
        }
        let mismatch = self.mismatch.check(n, controls.len())?;
        let spec = EnvSpec {
            obs_dim: observation.obs_dim(),
            act_dim: 1,
            action_low: vec![self.action_low],
            action_high: vec![self.action_high],
            horizon,
        };
        Ok(EnvConfig {
            params: self.clone(),
            spec,
            controls,
            cost,
            fixed_perturbation,
            initial,
            target,
            observation,
            reward,
            energy_bounds,
            decoherence,
            mismatch,
            trajectories: trajectories.then_some(self.quantum_trajectories),
        })
    }

    fn state_source(&self, spec: &StateSpec, controls: &[Hamiltonian]) -> Result<StateSource> {
        let n = self.n_qubits;
        let dim = 1usize << n;
        let state = match spec {
            StateSpec::RandomReal => return Ok(StateSource::RandomReal),
            StateSpec::Haar => return Ok(StateSource::Haar),
            StateSpec::Basis { index } => StateVector::basis(n, *index)?,
            StateSpec::Plus => StateVector::plus(n)?,
            StateSpec::Amplitudes { re, im } => {
                if re.len() != dim {
                    return Err(QenvError::WrongLength {
                        what: "state amplitudes",
                        expected: dim,
                        found: re.len(),
                    });
                }
                if !im.is_empty() && im.len() != dim {
                    return Err(QenvError::WrongLength {
                        what: "state amplitudes (imaginary parts)",
                        expected: dim,
                        found: im.len(),
                    });
                }
                let amps = (0..dim)
                    .map(|i| C64::new(re[i], im.get(i).copied().unwrap_or(0.0)))
                    .collect();
                StateVector::from_amplitudes_normalized(amps)?
            }
            StateSpec::GroundStateOfSum => sum_ground_state(controls)?,
        };
        Ok(StateSource::Fixed { state })
    }
}

/// Ground state of the sum of the controls (eq. 17: `H0 + H1`), through dense matrices.
fn sum_ground_state(controls: &[Hamiltonian]) -> Result<StateVector> {
    let first = &controls[0];
    let mut sum = first.to_dense()?.as_matrix().to_row_major();
    for h in &controls[1..] {
        for (x, y) in sum.iter_mut().zip(h.to_dense()?.as_matrix().to_row_major()) {
            *x += y;
        }
    }
    let m = HermitianMatrix::from_row_major(first.dim(), &sum)?;
    Ok(Hamiltonian::dense(first.n_qubits(), m)?
        .ground_state()?
        .state)
}

impl EnvConfig {
    /// The parameters it was checked from.
    pub fn params(&self) -> &EnvParams {
        &self.params
    }

    /// Sizes, bounds and horizon.
    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// Number of qubits.
    pub fn n_qubits(&self) -> usize {
        self.params.n_qubits
    }

    /// Episode length `T` (the paper's `2p`).
    pub fn horizon(&self) -> usize {
        self.spec.horizon
    }

    /// The unperturbed control Hamiltonians `H_0, ..., H_{K-1}`.
    pub fn controls(&self) -> &[Hamiltonian] {
        &self.controls
    }

    /// The unperturbed Hamiltonian of step `t = step_index + 1`: `H_{step_index mod K}`.
    pub fn control_of_step(&self, step_index: usize) -> &Hamiltonian {
        &self.controls[step_index % self.controls.len()]
    }

    /// The energy observable of the privileged `<H_C>` and approximation ratio, if any.
    pub fn cost(&self) -> Option<&Hamiltonian> {
        self.cost.as_ref()
    }

    /// The checked observation model.
    pub fn observation(&self) -> &ObservationModel {
        &self.observation
    }

    /// The reward model.
    pub fn reward_model(&self) -> &Arc<dyn RewardModel> {
        &self.reward
    }

    /// `E_min`, `E_max` of the cost observable ([`EnvParams::cost`]), when there is one.
    pub fn energy_bounds(&self) -> Option<SpectrumBounds> {
        self.energy_bounds
    }

    /// The QAOA weights `w_jk` (eq. 6-1, eq. 6-4 order) when the cost is weighted-ZZ.
    pub fn problem_weights(&self) -> Option<&[f64]> {
        match self.params.cost.as_ref()? {
            HamiltonianSpec::WeightedZz { weights } => Some(weights),
            _ => None,
        }
    }

    /// The target state, when it is the same for every trajectory.
    pub fn fixed_target(&self) -> Option<&StateVector> {
        match &self.target {
            Some(StateSource::Fixed { state }) => Some(state),
            _ => None,
        }
    }

    /// The initial state, when it is the same for every trajectory.
    pub fn fixed_initial(&self) -> Option<&StateVector> {
        match &self.initial {
            StateSource::Fixed { state } => Some(state),
            _ => None,
        }
    }

    /// The checked decoherence, `None` for a closed system.
    pub fn decoherence(&self) -> Option<&qsim::Decoherence> {
        self.decoherence.as_ref()
    }

    /// Quantum trajectories per episode when the open system runs on them (`None`: a
    /// closed system, or density matrices).
    pub fn quantum_trajectories(&self) -> Option<usize> {
        self.decoherence.as_ref().and(self.trajectories)
    }

    /// Whether the in-process physics departs from the stated model
    /// ([`EnvParams::mismatch`]).
    pub fn has_mismatch(&self) -> bool {
        !self.mismatch.is_none()
    }

    /// The controls as the mismatch's fixed values make them, `a_k H_k + sum_q delta_q Z_q +
    /// zz sum_q Z_q Z_{q+1}` (spreads and drift left out, no perturbation): what a perfect
    /// calibration of the fixed mismatch would put into the model.
    ///
    /// **Privileged.** The truth an experiment can only estimate; for calibrated-model
    /// references and analysis.
    ///
    /// # Errors
    /// [`crate::QenvError`] when a scaled or summed Hamiltonian cannot be formed.
    pub fn mismatched_controls(&self) -> Result<Vec<Hamiltonian>> {
        self.mismatch
            .nominal()
            .apply(&self.controls, |_, h| Ok(h.clone()))
    }

    /// The hidden perturbation the in-process simulator runs episode seed `seed` at: the
    /// strength `d` and one matrix `H~_k` per control (`H_k + d H~_k`). `None` at `d = 0`
    /// (nothing to perturb). A fixed perturbation gives its matrices for every seed; a fresh
    /// one draws them from stream 0 of ChaCha8 seeded with `seed`, one per control in order,
    /// then the strength of a spread ([`EnvParams::delta_low`]).
    ///
    /// **Privileged.** For simulator devices that must run the same episodes (conformance
    /// tests) and for analysis; an agent never sees it.
    pub fn episode_perturbation(&self, seed: u64) -> Result<Option<EpisodePerturbation>> {
        let delta = self.params.delta;
        if delta <= 0.0 {
            return Ok(None);
        }
        if let Some(fixed) = &self.fixed_perturbation {
            return Ok(Some(EpisodePerturbation {
                strength: delta,
                matrices: fixed.clone(),
            }));
        }
        let mut rng = crate::control::stream_rng(seed, crate::control::STREAM_PERTURBATION);
        let dim = self.controls[0].dim();
        let matrices = draw_perturbations(dim, self.controls.len(), &mut rng)?;
        let mut strength = delta;
        // Drawn after the perturbations, so a seed's perturbations do not depend on the
        // spread.
        if let Some(low) = self.params.delta_low {
            let u = rand::Rng::random::<f64>(&mut rng);
            // Power 1 keeps `u` itself: a uniform spread's draws stay bit for bit.
            let x = if self.params.delta_power == 1.0 {
                u
            } else {
                u.powf(self.params.delta_power.recip())
            };
            strength = low + (delta - low) * x;
        }
        Ok(Some(EpisodePerturbation { strength, matrices }))
    }

    /// Replace the reward model by your own.
    pub fn with_reward(mut self, reward: Arc<dyn RewardModel>) -> Self {
        self.reward = reward;
        self
    }
}

#[cfg(test)]
mod tests {
    use crate::presets::{self, TwoQubitObservables};

    #[test]
    fn presets_check_and_describe_the_paper() {
        let one = presets::single_qubit(0.1).check().unwrap();
        assert_eq!(one.spec().horizon, 20);
        assert_eq!(one.spec().action_low, vec![-5.0]);
        assert_eq!(one.spec().action_high, vec![5.0]);
        // (|0> + sqrt2|1>)/sqrt3 after normalisation (eq. 8).
        let t = one.fixed_target().unwrap().amplitudes();
        assert!((t[0].re - 1.0 / 3f64.sqrt()).abs() < 1e-12);
        assert!((t[1].re - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let q = presets::qaoa6(0.0).check().unwrap();
        assert_eq!(q.spec().horizon, 10);
        assert_eq!(q.spec().obs_dim, 15);
        let w = q.problem_weights().unwrap();
        assert_eq!(
            w,
            presets::qaoa_weights(6, presets::QAOA6_INSTANCE_SEED).as_slice()
        );
        assert!(w.iter().all(|w| (0.0..1.0).contains(w)));
        let b = q.energy_bounds().unwrap();
        assert!(b.min < 0.0 && b.max > 0.0);
        assert!(
            presets::single_qubit(0.0)
                .check()
                .unwrap()
                .energy_bounds()
                .is_none()
        );
        assert!(
            presets::two_qubit(0.0, TwoQubitObservables::O)
                .check()
                .unwrap()
                .problem_weights()
                .is_none()
        );
    }

    #[cfg(feature = "serde")]
    #[test]
    fn params_round_trip_through_json() {
        for params in [
            presets::qaoa6(0.01),
            presets::two_qubit(0.05, TwoQubitObservables::O4),
            presets::single_qubit_random_states(0.1),
        ] {
            let json = serde_json::to_string(&params).unwrap();
            let back: super::EnvParams = serde_json::from_str(&json).unwrap();
            assert_eq!(back, params);
        }
    }
}
