//! Model-based quantum control baselines for the duration-controlled problems of Jiang
//! et al., *Robust quantum control by reinforcement learning from partial observations*
//! (arXiv 2206.14420): GRAPE, ensemble-robust GRAPE, feedback GRAPE, Krotov, SGD and
//! TQA-initialised QAOA. Unlike the paper's RL agent, these methods see the full state and know the model;
//! they are the comparison rows of Tables 1-3, run on exactly the agent's problems.
//!
//! # The control problem
//!
//! A problem has `K >= 1` control Hamiltonians `H_0, ..., H_{K-1}`, applied in turn: the
//! controls are the `T` durations `a_t` of the steps, and step `t` uses `H_{(t-1) mod K}`
//! (for the paper's `K = 2`, `T = 2p` alternating steps, `H0` first, eq. 1, 7):
//!
//! ```text
//! |psi_T> = U_T ... U_1 |psi_i>,   U_t = exp(-i a_t H_{(t-1) mod K}),   a_t in [-5, 5].
//! ```
//!
//! A [`ControlProblem`] holds the controls, `|psi_i>`, an [`Objective`], the step count and
//! the bounds; its figure of merit (higher is better, 1 is perfect) is either the fidelity
//! `F = |<psi_f|psi_T>|^2` (eq. 2) or, for QAOA, the approximation ratio
//! `R = 1 - (<psi_T|H|psi_T> - E_min)/(E_max - E_min)` of a cost `H` (affine in the
//! energy, so maximising `R` minimises `<H>`). Presets (all `K = 2`):
//! [`ControlProblem::single_qubit`] (eq. 8-9, 20 steps), [`ControlProblem::two_qubit`]
//! (eq. 15-17, 20 steps, our choice: the paper gives no count),
//! [`ControlProblem::spin_chain`], [`ControlProblem::qaoa`] / [`ControlProblem::qaoa6`]
//! (eq. 6-1..6-3); any other problem through [`ControlProblemParams`].
//!
//! With perturbations (Section IV.A) the steps use `H_k + delta H~_k`, one random
//! Hermitian `H~_k` per control ([`Perturbation`], drawn in control order from one seeded
//! stream, so for `K = 2` in the order `H~_0`, `H~_1` of qenv's environments); an
//! [`Ensemble`] holds `M >= 1` such realisations (or the nominal one) and its **mean**
//! figure of merit `J(a) = (1/M) sum_m J_m(a)` is what every optimiser here maximises.
//!
//! # Exact gradient
//!
//! Write `J = <psi_T|O|psi_T>` with `O = |psi_f><psi_f|` (fidelity) or `O = H` (energy;
//! `R = 1 - (J - E_min)/(E_max - E_min)`), and `H_t` for the Hamiltonian of step `t`.
//! Store the forward states `|psi_t> = U_t |psi_{t-1}>` and back-propagate the co-state
//! `|chi_T> = O|psi_T>`, `|chi_{t-1}> = U_t^dagger |chi_t>`. Since
//! `d/da_t exp(-i a_t H_t) = -i H_t exp(-i a_t H_t)`,
//!
//! ```text
//! dJ/da_t = 2 Re <psi_T|O U_T..U_{t+1} (-i H_t)|psi_t> = 2 Im <chi_t|H_t|psi_t>.
//! ```
//!
//! One forward and one backward pass (`2T` propagator applications, `T` products
//! `H_t psi` via `qsim::Hamiltonian::apply_into`) give all `T` components, for any `K`;
//! each control Hamiltonian is diagonalised once (`qsim::Propagator`), after which a step
//! costs `O(d^2)` (dense), `O(N d)` (single-qubit sums) or `O(d)` (diagonal). No finite
//! differences: [`Ensemble::value_and_gradient`] is checked against them in the tests.
//!
//! # Open systems (T1/T2 decoherence)
//!
//! With [`ControlProblemParams::decoherence`] set (or [`ControlProblem::with_decoherence`])
//! the qubits relax and dephase while the controls act (`qsim::Decoherence`: per qubit
//! `j`, amplitude damping `L = sqrt(1/T1) |0><1|_j` and dephasing
//! `L = sqrt(gamma_phi/2) Z_j`, `gamma_phi = 1/T2 - 1/(2 T1)`). The state is a density
//! matrix, `rho_0 = |psi_i><psi_i|`, and step `t` of duration `a_t` evolves the Lindblad
//! equation `d rho/ds = -i [sign(a_t) H_t, rho] + sum_L (L rho L^+ - {L^+ L, rho}/2)`
//! for the time `|a_t|` (the sign flips the control, decoherence acts for `|a_t|`):
//!
//! ```text
//! rho_t = Phi_t(rho_{t-1}),   Phi_t = exp(|a_t| L_t),   L_t = L_{sign(a_t) H_t},
//! ```
//!
//! exactly, by `qsim::LindbladPropagator` (each control's generator diagonalised once
//! per sign). The figures of merit are the fidelity `F = <psi_f|rho_T|psi_f>` and the
//! energy `Tr(H rho_T)` (approximation ratio as above), both `J = Tr(O rho_T)` with the
//! same `O`. `decoherence: None` is the closed system, with exactly the closed code paths
//! and numbers.
//!
//! **Gradient.** Back-propagate `O` in the Heisenberg picture, `O_T = O`,
//! `O_{t-1} = Phi_t^dagger(O_t)` (`qsim::LindbladPropagator::apply_adjoint`), so that
//! `J = Tr(O_t rho_t)` for every `t`. Since `d Phi_t/da_t = sign(a_t) L_t Phi_t` and
//! `L_t` commutes with `Phi_t`,
//!
//! ```text
//! dJ/da_t = Tr(O_t d rho_t/da_t),   d rho_t/da_t = -i [H_t, rho_t] + sign(a_t) D(rho_t),
//! ```
//!
//! with `D` the dissipator (`qsim::LindbladPropagator::derivative`). One forward pass
//! (`T` steps), one backward pass (`T` adjoint steps, `T` derivatives, each `O(8^N)`) and
//! `T` traces; checked against central finite differences to `1e-6` relative in the
//! tests. `J` has a kink at `a_t = 0` (decoherence acts for `|a_t|`), where the gradient
//! is the right derivative (`a_t = +0.0`). Measured on the 20-step two-qubit preset
//! (crate README): about 3x the cost of the closed gradient with dense (perturbed)
//! Hamiltonians and 6-7x that of the closed fast paths (diagonal and one-body controls).
//!
//! **What the optimum means.** Decoherence cannot be undone by the controls: every step
//! of duration `|a_t|` costs, so the best figure of merit is a **ceiling below 1** set by
//! the coherence times and the time the transfer needs. For `|0> -> |1>` with the single
//! control `H = -X` and `T1 = 10`, the best is the shortest pi pulse (`sum |a_t| ~ pi/2`)
//! at `F = 0.9432`, rising to `0.9941` at `T1 = 100` and `0.99941` at `T1 = 1000`
//! (tests, against SciPy). The clairvoyant benchmark ([`clairvoyant_open_loop`]) with
//! decoherence optimises each perturbed *open* system: since the controls act on `rho`
//! deterministically and observing expectation values has no back-action in this model,
//! it still bounds every causal controller on that perturbation, and now sits below 1
//! even where the closed one reaches it.
//!
//! **The open landscape.** Two features trap local searches. (i) Long sequences
//! decohere towards the maximally mixed state, whose fidelity `1/d` can exceed that of a
//! poor start: from the paper's uniform starts in `[-5, 5]` (total durations of tens of
//! `T2`) L-BFGS climbs onto that plateau and stays (one-qubit preset, `T1 = 20`,
//! `T2 = 10`: `F ~ 0.55` from random starts, `0.95` from short ones). (ii) `a_t = 0` is a
//! corner: decoherence costs `|a_t|` to first order, while the coherent gain can start
//! at second order, so doing nothing can be a local optimum (two-qubit preset at the same
//! times: `F = 0.98507`, `|++>` itself, where the closed optimum needs a total duration
//! of about 5 and loses more than it gains). Start open-system GRAPE from short controls
//! (and from a closed optimum with a short total duration), and read every GRAPE number
//! as a lower estimate of the open optimum. Krotov is closed-only
//! ([`QcontrolError::OpenSystemUnsupported`]); SGD, TQA and the protocol work on open
//! problems.
//!
//! # Methods and their update rules
//!
//! * **GRAPE** ([`grape`], [`grape_ensemble`]): L-BFGS (argmin, More-Thuente line search)
//!   on the unconstrained variables `u`, with the smooth bound reparametrisation
//!   `a = c + r tanh(u)` (`c, r` the centre and half width of the bounds), so
//!   `dJ/du_t = dJ/da_t * r (1 - tanh^2 u_t)`. Durations never leave the bounds; the price
//!   is slow creeping when an optimum sits on a bound. Ends with an explicit
//!   [`OptimStatus`] (converged, iteration budget exhausted, or line search stopped).
//! * **Ensemble-robust GRAPE** (sampling-based learning control, Chen, Dong et al. 2014):
//!   GRAPE on the mean over `M` sampled perturbations ([`Ensemble::sampled`]), evaluated
//!   on fresh ones with [`evaluate_open_loop`]. This open-loop robust controller is the
//!   comparison the paper lacks for `delta > 0`.
//! * **Clairvoyant benchmark** ([`clairvoyant_open_loop`]): GRAPE on each evaluation
//!   perturbation alone, `max_a J(a; H + delta H~^(m))` per `m`. With `H~` known the
//!   dynamics are deterministic, so this is the most any controller, open or closed loop,
//!   can reach on that perturbation; `E_m[max_a J] - max_a E_m[J]` is the most feedback can
//!   add to the robust open-loop optimum (estimated from below: L-BFGS is a local search).
//! * **Feedback GRAPE** ([`feedback_grape`]): a causal linear feedback law
//!   `a_t = clip(c_t + b_t + sum_{s<t} W_t[s] . o_s)` on measured Pauli expectations `o_s`
//!   ([`LinearFeedback`]), trained by Adam on the mean figure of merit of fresh
//!   perturbations with exact gradients back through the observations
//!   ([`feedback_value_and_gradient`]; the formula in the module's source docs). Like
//!   robust GRAPE it knows the model and the perturbation distribution; unlike it, it
//!   reacts to what it measures, so it bounds from below what feedback from those
//!   observables can add. With [`FeedbackGrapeParams::shots`] the law reads shot-noisy
//!   observations ([`ShotNoise`]) in training too. Closed problems only.
//! * **SGD** ([`sgd`], Zhang et al. 2019): `v ~ U(0,1)^T`,
//!   `g = (J(a + h v) - J(a - h v)) / (2h)`, `a <- clip(a + eta g v)`, with `h = 0.01`,
//!   `eta = 0.01`, 500 iterations by default.
//! * **Krotov-style sequential update** ([`krotov`]): per sweep, back-propagate the target
//!   `|phi_t> = U_{t+1}^dagger..U_T^dagger |psi_f>` with the current controls, then for
//!   `t = 1..T` with the freshly propagated `|psi_{t-1}>` the fidelity as a function of
//!   `a_t` alone is exactly `f(s) = |<phi_t|e^{-i s H_t}|psi_{t-1}>|^2`; the update
//!   `a_t <- clip(a_t + lambda f'(a_t))`, `f'(a_t) = 2 Im(conj(z) <phi_t|H_t|psi_t>)`,
//!   `z = <phi_t|psi_t>`, is accepted only if `f` does not decrease (otherwise `lambda` is
//!   halved), so the fidelity is monotone. Fidelity objectives only.
//! * **TQA** ([`tqa`], Sack & Serbyn 2021; `K = 2` only: cost `H0` and mixer `H1`):
//!   `gamma_i = ((i - 1/2)/p) dt`,
//!   `beta_i = (1 - (i - 1/2)/p) dt` ([`tqa_schedule`]), a scan of `dt`, then GRAPE on
//!   all `2p` parameters. With the paper's `H1 = -sum x_j`, `exp(-i beta H1)` at
//!   `beta > 0` anneals from `|+>^N` (its ground state) towards the ground state of `H0`
//!   (verified in the tests: negating `beta` lowers `R`). Reports `R`, the coefficients
//!   and the total duration `sum |gamma_i| + |beta_i|` (Table 3).
//!
//! The protocol of Tables 1-2 ([`run_baseline`]) runs a [`Method`] `R` times (default
//! 100) from uniform random initial controls, in parallel with rayon but seeded per run
//! (ChaCha8 stream `r` of the master seed), and summarises mean, standard deviation and
//! best run in a [`BaselineReport`] (serde-able with the `serde` feature).
//!
//! # Example
//!
//! ```
//! use qcontrol::{ControlProblem, GrapeConfig, evaluate_open_loop, grape};
//! use rand_chacha::ChaCha8Rng;
//! use rand_chacha::rand_core::SeedableRng;
//!
//! # fn main() -> qcontrol::Result<()> {
//! let problem = ControlProblem::single_qubit()?; // |0> -> (|0> + sqrt2|1>)/sqrt3, 20 steps
//! let start = problem.random_controls(&mut ChaCha8Rng::seed_from_u64(1));
//! let result = grape(&problem, &start, &GrapeConfig::default())?;
//! assert!(result.value > 0.999); // fidelity of the nominal problem
//! // The same controls on 100 fresh perturbations of strength 0.1:
//! let stats = evaluate_open_loop(&problem, &result.controls, 0.1, 100, 7)?;
//! assert!(stats.mean <= 1.0 && stats.n == 100);
//! # Ok(())
//! # }
//! ```
mod ensemble;
mod error;
mod feedback;
mod grape;
mod krotov;
mod problem;
mod protocol;
mod sgd;
mod tqa;

pub use ensemble::{
    Ensemble, MAX_ENSEMBLE_BYTES, Perturbation, Stats, evaluate_open_loop, sample_perturbations,
};
pub use error::QcontrolError;
pub use feedback::{
    FeedbackGrapeConfig, FeedbackGrapeParams, FeedbackGrapeResult, LinearFeedback, ShotNoise,
    ValidationPoint, feedback_grape, feedback_value_and_gradient,
};
pub use grape::{
    GrapeConfig, GrapeParams, OptimResult, OptimStatus, clairvoyant_open_loop, grape,
    grape_ensemble,
};
pub use krotov::{KrotovConfig, KrotovParams, KrotovResult, krotov};
pub use problem::{
    ACTION_BOUND, Bounds, ControlProblem, ControlProblemParams, MAX_STEPS, Objective,
    QAOA6_INSTANCE_SEED, qaoa_weights,
};
pub use protocol::{
    BaselineReport, EnsembleSpec, Method, ProtocolConfig, ProtocolParams, RunOutcome, run_baseline,
};
pub use sgd::{SgdConfig, SgdParams, sgd};
pub use tqa::{ScanPoint, TqaConfig, TqaParams, TqaResult, tqa, tqa_schedule};

/// The crate's result type.
pub type Result<T> = std::result::Result<T, QcontrolError>;

/// The README's example, compiled and run as a doctest so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
