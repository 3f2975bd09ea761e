//! # qenv: POMDP quantum-control environments
//!
//! Environments for robust quantum control by reinforcement learning from partial
//! observations (Jiang, Pan, Wu, Gao, Dong, arXiv 2206.14420), on top of the `qsim`
//! simulator. The interface is shaped like Gymnasium's: [`Env::reset`] with a seed returns
//! the first observation, [`Env::step`] returns a [`Step`] with the next observation, the
//! reward, `terminated` and `truncated` kept apart, and a [`StepInfo`].
//!
//! ## Control model (eq. 1 and 7)
//!
//! Starting from `|psi_i>`, the controller applies alternating evolutions
//!
//! ```text
//! |psi> = exp(-i H1 beta_p) exp(-i H0 gamma_p) ... exp(-i H1 beta_1) exp(-i H0 gamma_1) |psi_i>   (eq. 1)
//!
//! |psi_t> = exp(-i gamma_t (H0 + d H~0)) |psi_{t-1}>   t odd                                     (eq. 7)
//!          = exp(-i beta_t  (H1 + d H~1)) |psi_{t-1}>   t even
//! ```
//!
//! for `t = 1, ..., 2p`; each step's action is one duration `a_t` (`gamma` or `beta`),
//! bounded to `[-5, 5]` in the paper. The perturbations `H~_k` are random Hermitian
//! matrices (diagonal `U(0,1)`, upper-triangle real and imaginary parts `U(0,1)`), drawn
//! afresh for every trajectory with strength `d >= 0` ([`PerturbationMode`]); at `d = 0`
//! nothing is drawn and qsim's fast propagators are used. The episode ends at `t = 2p`:
//! that step has `terminated = true` (the paper's done flag `f_t = 1`); `truncated` is
//! always `false` here.
//!
//! Beyond the paper, [`EnvParams::action_offset`] turns the action into a correction to a
//! reference schedule `c_t` (e.g. a TQA ramp): step `t` applies `c_t + s a_t`, so a zero
//! action plays the schedule (residual control); [`EnvParams::action_scale`] `s` (default
//! 1) sets the durations per unit of action.
//!
//! Also beyond the paper, [`EnvParams::delta_low`] draws each trajectory's strength from
//! `U[d_low, d]` instead of fixing it (training over a range of strengths;
//! [`ControlEnv::strength`] reports the one drawn); [`EnvParams::delta_power`] `k` weights
//! the draws towards the top of the range (density `∝ (d - d_low)^(k - 1)`).
//!
//! ## Observations
//!
//! `o_t` holds expectations `<psi_t|P|psi_t>` of a chosen set of Pauli strings, i.e. some
//! coordinates of the generalised Bloch vector
//! `<psi| s_{k1} (x) ... (x) s_{kN} |psi>`, `k_n in {0, x, y, z}` (eq. 6). Observations are
//! plain `Vec<f32>` of length [`EnvSpec::obs_dim`], in the order of the observable list,
//! optionally followed by the same coordinates of the target (goal conditioning, off by
//! default). The models of [`observation`]: exact (default), noise-masked (a subset real,
//! the rest fresh `U(-1,1)` noise per step), finite-shot (`S` projective shots per
//! expectation, variance `(1 - <P>^2)/S`, optional readout error); shots are counted per
//! step, per episode and in total.
//!
//! ## Rewards (from observations only)
//!
//! State transfer: `r_t = sigma (|o_t - o*| - |o_{t+1} - o*|)`, Euclidean over the real
//! observed coordinates, with `o*` the same observables on the target, computed exactly
//! once per target. QAOA:
//!
//! ```text
//! r_t = sigma (E_obs(t) - E_obs(t+1)),   E_obs = sum over real terms of w_jk <z_j z_k>
//! ```
//!
//! with 9 real terms (eq. 6-5) at intermediate steps and all 15 (eq. 6-4) for both
//! `E_obs(t)` and `E_obs(t+1)` at the last step: there every coordinate is measured before
//! and after the action ([`FinalMeasurement::FullBeforeAndAfter`] in
//! [`ObservationParams::final_measurement`]), so the last observation shows all 15 for
//! real. Summed over a trajectory these rewards are `sigma (E_obs(o_1) - E_full(o_{2p+1}) +
//! E_hidden(o_{2p}))`, with `E_hidden` the 6 terms hidden at intermediate steps: the
//! paper's return also pays for raising the hidden energy one step before the end.
//! [`FinalMeasurement::FullAfter`] (beyond the paper) measures only `o_{2p+1}` in full, so
//! the rewards telescope to `sigma (E_obs(o_1) - E_full(o_{2p+1}))`. Reward models
//! implement the small [`RewardModel`] trait; the built-in ones are [`StateTransferReward`]
//! and [`ObservedEnergyReward`].
//!
//! ## Privileged quantities
//!
//! Fidelity to the target `|<psi_t|psi_f>|^2` (eq. 2), `<H0>`, the approximation ratio
//! `R = 1 - (E - E_min)/(E_max - E_min)` and the true state are available through
//! [`Privileged`] ([`ControlEnv::privileged`], [`StepInfo::privileged`]; the headline one as `rl_core::Env::metric`) and
//! [`ControlEnv::state`]. **Invariant:** they are for evaluation and logging only and
//! never enter an observation or a reward.
//!
//! ## Presets ([`presets`])
//!
//! * [`presets::single_qubit`]: `H0 = -1/2 sz + 2 sx`, `H1 = -1/2 sz - 2 sx` (eq. 9),
//!   `|0> -> (|0> + sqrt2 |1>)/sqrt3` (eq. 8), observe `sx, sz`, 20 steps, `sigma = 10`;
//!   random states per trajectory (eq. 10-11) in [`presets::single_qubit_random_states`].
//! * [`presets::two_qubit`]: `H0 = -1/2 z1 z2`, `H1 = -x1 - x2` (eq. 12-13, 15), `|++>`
//!   (eq. 14, 16), target the ground state of `H0 + H1` (eq. 17), observation sets
//!   `O, O1..O4` (eq. 18-22), `sigma = 3.5`, 20 steps; [`presets::spin_chain`] for any N.
//! * [`presets::qaoa6`]: `H0 = sum_{j<k} w_jk z_j z_k` (eq. 6-1), `H1 = -sum x_j` (eq. 6-2),
//!   `|+>^6` (eq. 6-3), `p = 5`, 15 `<z_j z_k>` observed of which 9 real (eq. 6-4, 6-5),
//!   `sigma = 10`; [`presets::qaoa`] for any N.
//!
//! ## Example
//!
//! ```
//! use qenv::{Env, ControlEnv, presets};
//!
//! let config = presets::single_qubit(0.1).check()?;
//! let mut env = ControlEnv::new(config)?;
//! let obs = env.reset(7)?;
//! assert_eq!(obs.len(), 2); // <sx>, <sz>
//! let mut ret = 0.0;
//! loop {
//!     let step = env.step(&[0.5])?;
//!     ret += step.reward;
//!     if step.terminated || step.truncated {
//!         break;
//!     }
//! }
//! let fidelity = env.privileged().fidelity.unwrap(); // evaluation only
//! assert!((0.0..=1.0).contains(&fidelity));
//! # let _ = ret;
//! # Ok::<(), qenv::QenvError>(())
//! ```
//!
//! Many trajectories at once: [`BatchEnv`] (rayon; results depend on the seeds only).

mod backend;
mod batch;
mod control;
mod env;
mod error;
pub mod mismatch;
pub mod observation;
mod params;
pub mod presets;
pub mod reward;

pub use backend::{Backend, BackendInfo, QsimBackend, Readout};
pub use batch::BatchEnv;
pub use control::ControlEnv;
pub use env::{Env, EnvSpec, Privileged, StandardErrors, Step, StepInfo};
pub use error::{BackendErrorKind, QenvError, Result};
pub use mismatch::{MAX_MISMATCH, MismatchParams};
pub use observation::{
    Estimator, FinalMeasurement, MAX_SHOTS, Mask, Measurement, ObservationModel, ObservationParams,
};
pub use params::{
    AUTO_DENSITY_QUBITS, BoundsPolicy, DEFAULT_QUANTUM_TRAJECTORIES, EnvConfig, EnvParams,
    EpisodePerturbation, HamiltonianSpec, MAX_DELTA, MAX_DENSE_QUBITS, MAX_DURATION,
    MAX_PAULI_COEFFICIENT, MAX_QUANTUM_TRAJECTORIES, MAX_SIGMA, MAX_STEPS, MatrixSpec, OpenMethod,
    PauliTermSpec, PerturbationMode, RewardParams, StateSpec,
};
pub use presets::TwoQubitObservables;
pub use reward::{ObservedEnergyReward, RewardInput, RewardModel, StateTransferReward};

/// The README's example, compiled and run as a doctest so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
