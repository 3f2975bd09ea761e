//! The control problem (paper eq. 1, 7) and its presets (Section IV).

use qsim::{
    C64, Decoherence, DensityMatrix, Hamiltonian, LindbladPropagator, PauliSum, SpectrumBounds,
    StateVector, models,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use crate::{QcontrolError, Result};

/// The paper's action bound: every duration lies in `[-ACTION_BOUND, ACTION_BOUND]`.
pub const ACTION_BOUND: f64 = 5.0;

/// Default QAOA instance seed, mirroring `qenv::presets::QAOA6_INSTANCE_SEED` (qcontrol
/// does not depend on qenv): the weights are
/// `qsim::models::random_weights(6, &mut ChaCha8Rng::seed_from_u64(QAOA6_INSTANCE_SEED))`.
pub const QAOA6_INSTANCE_SEED: u64 = 220_614_420;

/// Closed interval of legal durations.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Bounds {
    /// Smallest legal duration.
    pub low: f64,
    /// Largest legal duration.
    pub high: f64,
}

impl Default for Bounds {
    /// The paper's `[-5, 5]`.
    fn default() -> Self {
        Self {
            low: -ACTION_BOUND,
            high: ACTION_BOUND,
        }
    }
}

impl Bounds {
    /// Centre `(low + high) / 2`.
    pub fn center(&self) -> f64 {
        0.5 * (self.low + self.high)
    }

    /// Half width `(high - low) / 2`.
    pub fn radius(&self) -> f64 {
        0.5 * (self.high - self.low)
    }

    /// `x` clamped into the interval.
    pub fn clamp(&self, x: f64) -> f64 {
        x.clamp(self.low, self.high)
    }

    /// Whether `low <= x <= high`.
    pub fn contains(&self, x: f64) -> bool {
        (self.low..=self.high).contains(&x)
    }
}

/// What the controls should achieve.
#[derive(Clone, Debug)]
pub enum Objective {
    /// Maximise the fidelity `F = |<target|psi_T>|^2` (eq. 2) of the final state.
    Fidelity {
        /// The target state `|psi_f>`.
        target: StateVector,
    },
    /// Minimise the energy `<psi_T|h|psi_T>` (QAOA, Section IV.C); reported as the
    /// approximation ratio `R = 1 - (E - E_min)/(E_max - E_min)`.
    Energy {
        /// The cost Hamiltonian (the unperturbed `H0` in the paper).
        h: Hamiltonian,
    },
}

impl Objective {
    /// `"fidelity"` or `"energy"`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Fidelity { .. } => "fidelity",
            Self::Energy { .. } => "energy",
        }
    }

    fn n_qubits(&self) -> usize {
        match self {
            Self::Fidelity { target } => target.n_qubits(),
            Self::Energy { h } => h.n_qubits(),
        }
    }
}

/// Unchecked description of a control problem; [`ControlProblemParams::check`] validates
/// it into a [`ControlProblem`].
///
/// Three controls (`|000> -> GHZ` on a chain, 9 steps in `[-2, 2]`):
///
/// ```
/// use qcontrol::{Bounds, ControlProblemParams, GrapeConfig, Objective, grape};
/// use qsim::{C64, Hamiltonian, PauliString, PauliSum, StateVector};
/// use rand_chacha::ChaCha8Rng;
/// use rand_chacha::rand_core::SeedableRng;
///
/// # fn main() -> qcontrol::Result<()> {
/// let sum = |terms: &[(f64, &str)]| -> qcontrol::Result<Hamiltonian> {
///     let mut s = PauliSum::new(3)?;
///     for &(c, label) in terms {
///         s.push(c, PauliString::parse_sparse(label, 3)?)?;
///     }
///     Ok(Hamiltonian::pauli_sum(s))
/// };
/// let h = std::f64::consts::FRAC_1_SQRT_2;
/// let mut ghz = vec![C64::new(0.0, 0.0); 8];
/// (ghz[0], ghz[7]) = (C64::new(h, 0.0), C64::new(h, 0.0));
/// let problem = ControlProblemParams {
///     controls: vec![
///         sum(&[(-1.0, "Z1 Z2"), (-1.0, "Z2 Z3")])?,
///         sum(&[(-1.0, "X1"), (-1.0, "X2"), (-1.0, "X3")])?,
///         sum(&[(0.5, "Y1 Y2"), (0.25, "Z3")])?,
///     ],
///     initial: StateVector::zero(3)?,
///     objective: Objective::Fidelity { target: StateVector::from_amplitudes(ghz)? },
///     steps: 9,
///     bounds: Bounds { low: -2.0, high: 2.0 },
///     decoherence: None,
/// }
/// .check()?;
/// assert_eq!(problem.n_controls(), 3);
/// // Step 4 (0-based 3) uses control 0 again.
/// assert_eq!(problem.control_of_step(3), 0);
/// let start = problem.random_controls(&mut ChaCha8Rng::seed_from_u64(14));
/// let result = grape(&problem, &start, &GrapeConfig::default())?;
/// assert!(result.value > 0.999_999); // a start that finds the global optimum
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug)]
pub struct ControlProblemParams {
    /// The `K >= 1` control Hamiltonians `H_0, ..., H_{K-1}`: step `t = 1..T` applies
    /// `exp(-i a_t H_{(t-1) mod K})`. The paper's problems have `K = 2`: `H0` for the
    /// odd steps (durations `gamma_j`), `H1` for the even ones (durations `beta_j`).
    pub controls: Vec<Hamiltonian>,
    /// The initial state `|psi_i>`.
    pub initial: StateVector,
    /// What to optimise.
    pub objective: Objective,
    /// Number of steps `T` (`2p` in the paper; the controls in turn, `H_0` first).
    pub steps: usize,
    /// Legal durations (the paper's `[-5, 5]`).
    pub bounds: Bounds,
    /// T1/T2 decoherence during the steps (an open system: the state becomes a density
    /// matrix evolved by the Lindblad equation, see the crate docs), or `None` for the
    /// closed system of the paper.
    pub decoherence: Option<Decoherence>,
}

/// Largest step count a [`ControlProblem`] accepts (`p <= MAX_STEPS / 2` for QAOA and
/// TQA): far beyond any experiment, small enough that per-step buffers always fit.
pub const MAX_STEPS: usize = 1 << 21;

impl ControlProblemParams {
    /// Validates: at least one control ([`QcontrolError::NoControls`]), every control on
    /// the qubit count of the first ([`QcontrolError::ControlQubitMismatch`] naming the
    /// control), `1 <= steps <=` [`MAX_STEPS`], the initial state and the objective on
    /// the same qubit count ([`QcontrolError::QubitMismatch`]), finite `low < high` with
    /// a finite width, and for an energy objective `E_max > E_min` (so `R` is defined).
    /// Decoherence must be on the same qubit count (`what: "decoherence"`) and at most
    /// [`qsim::MAX_LINDBLAD_QUBITS`] qubits ([`qsim::QsimError::TooManyQubits`]).
    pub fn check(self) -> Result<ControlProblem> {
        let Some(first) = self.controls.first() else {
            return Err(QcontrolError::NoControls);
        };
        let n = first.n_qubits();
        if let Some((index, h)) = self
            .controls
            .iter()
            .enumerate()
            .find(|(_, h)| h.n_qubits() != n)
        {
            return Err(QcontrolError::ControlQubitMismatch {
                index,
                expected: n,
                found: h.n_qubits(),
            });
        }
        if self.steps == 0 {
            return Err(QcontrolError::NoSteps);
        }
        if self.steps > MAX_STEPS {
            return Err(crate::grape::invalid(
                "steps",
                self.steps as f64,
                "at most MAX_STEPS (2^21)",
            ));
        }
        let decoherence_qubits = self.decoherence.as_ref().map_or(n, Decoherence::n_qubits);
        for (what, found) in [
            ("initial state", self.initial.n_qubits()),
            ("objective", self.objective.n_qubits()),
            ("decoherence", decoherence_qubits),
        ] {
            if found != n {
                return Err(QcontrolError::QubitMismatch {
                    what,
                    expected: n,
                    found,
                });
            }
        }
        if self.decoherence.is_some() && n > qsim::MAX_LINDBLAD_QUBITS {
            return Err(qsim::QsimError::TooManyQubits {
                requested: n,
                max: qsim::MAX_LINDBLAD_QUBITS,
            }
            .into());
        }
        let Bounds { low, high } = self.bounds;
        // A finite width too, so uniform draws `low + (high - low) u` stay finite.
        if !(low.is_finite() && high.is_finite() && low < high && (high - low).is_finite()) {
            return Err(QcontrolError::InvalidBounds { low, high });
        }
        let spectrum = match &self.objective {
            Objective::Fidelity { .. } => None,
            Objective::Energy { h } => {
                let b = h.spectrum_bounds()?;
                // Exact comparison is fine: a spectrum narrower than rounding is flat for R.
                if b.max - b.min <= f64::EPSILON * b.max.abs().max(b.min.abs()).max(1.0) {
                    return Err(QcontrolError::FlatSpectrum { energy: b.min });
                }
                Some(b)
            }
        };
        Ok(ControlProblem {
            controls: self.controls,
            initial: self.initial,
            objective: self.objective,
            steps: self.steps,
            bounds: self.bounds,
            decoherence: self.decoherence,
            spectrum,
        })
    }
}

/// A validated duration-control problem: `|psi_T> = U_T ... U_1 |psi_i>` with
/// `U_t = exp(-i a_t H_{(t-1) mod K})` (eq. 1 for `K = 2`), `a_t` in [`Bounds`].
#[derive(Clone, Debug)]
pub struct ControlProblem {
    controls: Vec<Hamiltonian>,
    initial: StateVector,
    objective: Objective,
    steps: usize,
    bounds: Bounds,
    decoherence: Option<Decoherence>,
    spectrum: Option<SpectrumBounds>,
}

impl ControlProblem {
    /// The one-qubit task (Section IV.A): `H0 = -1/2 sz + 2 sx`, `H1 = -1/2 sz - 2 sx`
    /// (eq. 9), `|0> -> (|0> + sqrt2 |1>)/sqrt3` (eq. 8), 20 steps, bounds `[-5, 5]`.
    pub fn single_qubit() -> Result<Self> {
        let s = (1.0_f64 / 3.0).sqrt();
        let target = StateVector::from_amplitudes(vec![
            qsim::C64::new(s, 0.0),
            qsim::C64::new(std::f64::consts::SQRT_2 * s, 0.0),
        ])?;
        ControlProblemParams {
            controls: vec![models::single_qubit_h0(), models::single_qubit_h1()],
            initial: StateVector::zero(1)?,
            objective: Objective::Fidelity { target },
            steps: 20,
            bounds: Bounds::default(),
            decoherence: None,
        }
        .check()
    }

    /// The two-qubit task (Section IV.B): `H0 = -1/2 z1 z2`, `H1 = -x1 - x2` (eq. 15),
    /// `|++>` (eq. 16), target the ground state of `H0 + H1` (eq. 17). The paper does not
    /// state the step count; we use 20, as in the one-qubit task (and as qenv's preset).
    pub fn two_qubit() -> Result<Self> {
        Self::spin_chain(2, 20)
    }

    /// The `N`-qubit spin chain (eq. 12-14) with `J = 1/2`: `H0 = -J sum z_j z_{j+1}`,
    /// `H1 = -sum x_j`, `|+>^N`, target the ground state of `H0 + H1`, `steps` steps.
    pub fn spin_chain(n_qubits: usize, steps: usize) -> Result<Self> {
        let h0 = models::ising_chain(n_qubits, 0.5)?;
        let h1 = models::transverse_field(n_qubits)?;
        let target = sum_of(&h0, &h1)?.ground_state()?.state;
        ControlProblemParams {
            controls: vec![h0, h1],
            initial: StateVector::plus(n_qubits)?,
            objective: Objective::Fidelity { target },
            steps,
            bounds: Bounds::default(),
            decoherence: None,
        }
        .check()
    }

    /// Weighted QAOA (Section IV.C): `H0 = sum_{j<k} w_jk z_j z_k` (eq. 6-1, weights in
    /// `qsim::models::zz_pairs` order), `H1 = -sum x_j` (eq. 6-2), `|+>^N` (eq. 6-3),
    /// `2p` steps, minimise `<H0>`.
    pub fn qaoa(n_qubits: usize, weights: &[f64], p: usize) -> Result<Self> {
        let h0 = models::weighted_zz(n_qubits, weights)?;
        ControlProblemParams {
            objective: Objective::Energy { h: h0.clone() },
            controls: vec![h0, models::transverse_field(n_qubits)?],
            initial: StateVector::plus(n_qubits)?,
            // Saturates instead of overflowing; check() rejects anything above MAX_STEPS.
            steps: p.saturating_mul(2),
            bounds: Bounds::default(),
            decoherence: None,
        }
        .check()
    }

    /// The paper's 6-qubit QAOA at depth `p` on the instance [`QAOA6_INSTANCE_SEED`]
    /// (weights from [`qaoa_weights`], the same draw as qenv's `qaoa6` preset).
    pub fn qaoa6(p: usize) -> Result<Self> {
        Self::qaoa(6, &qaoa_weights(6, QAOA6_INSTANCE_SEED), p)
    }

    /// The same problem with T1/T2 `decoherence` (an open system; `None`: closed), checked
    /// as [`ControlProblemParams::check`] checks it.
    ///
    /// ```
    /// use qcontrol::{Bounds, ControlProblemParams, GrapeConfig, Objective, grape};
    /// use qsim::{CoherenceTimes, Decoherence, StateVector, models};
    ///
    /// # fn main() -> qcontrol::Result<()> {
    /// // |0> -> |1> with the single control H = -X in 3 steps: reachable when closed ...
    /// let closed = ControlProblemParams {
    ///     controls: vec![models::transverse_field(1)?],
    ///     initial: StateVector::zero(1)?,
    ///     objective: Objective::Fidelity { target: StateVector::basis(1, 1)? },
    ///     steps: 3,
    ///     bounds: Bounds::default(),
    ///     decoherence: None,
    /// }
    /// .check()?;
    /// let cfg = GrapeConfig::default();
    /// assert!(grape(&closed, &[0.5; 3], &cfg)?.value > 1.0 - 1e-10);
    /// // ... but with T1 = 10 relaxation acts during the pi pulse: a ceiling below 1.
    /// let t1 = Decoherence::uniform(1, CoherenceTimes { t1: Some(10.0), t2: None })?;
    /// let open = closed.with_decoherence(Some(t1))?;
    /// let best = grape(&open, &[0.5; 3], &cfg)?;
    /// assert!((best.value - 0.943249430135661).abs() < 1e-8); // SciPy, tests/open_systems.rs
    /// assert!(open.final_density(&best.controls)?.purity() < 1.0);
    /// # Ok(())
    /// # }
    /// ```
    pub fn with_decoherence(self, decoherence: Option<Decoherence>) -> Result<Self> {
        ControlProblemParams {
            decoherence,
            ..self.into_params()
        }
        .check()
    }

    /// The unchecked description of this problem (to change a part and check again).
    pub fn into_params(self) -> ControlProblemParams {
        ControlProblemParams {
            controls: self.controls,
            initial: self.initial,
            objective: self.objective,
            steps: self.steps,
            bounds: self.bounds,
            decoherence: self.decoherence,
        }
    }

    /// The decoherence of an open problem (`None`: closed).
    pub fn decoherence(&self) -> Option<&Decoherence> {
        self.decoherence.as_ref()
    }

    /// Whether the problem has decoherence (its states are density matrices). A
    /// [`Decoherence`] with all rates zero still counts as open: it takes the
    /// density-matrix code path, with the closed system's numbers up to rounding.
    pub fn is_open(&self) -> bool {
        self.decoherence.is_some()
    }

    /// The control Hamiltonians `H_0, ..., H_{K-1}` (`K >= 1`), in step order.
    pub fn controls(&self) -> &[Hamiltonian] {
        &self.controls
    }

    /// The number of control Hamiltonians `K` (always `>= 1`).
    pub fn n_controls(&self) -> usize {
        self.controls.len()
    }

    /// The index `k mod K` of the control Hamiltonian of step `k` (0-based).
    pub fn control_of_step(&self, k: usize) -> usize {
        k % self.controls.len()
    }

    /// The Hamiltonian of step `k` (0-based): `H_{k mod K}` (for `K = 2`: `H0` for even
    /// `k`, `H1` for odd `k`).
    pub fn hamiltonian_of_step(&self, k: usize) -> &Hamiltonian {
        &self.controls[self.control_of_step(k)]
    }

    /// `|psi_i>`.
    pub fn initial(&self) -> &StateVector {
        &self.initial
    }

    /// The objective.
    pub fn objective(&self) -> &Objective {
        &self.objective
    }

    /// Number of steps (controls).
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// The control bounds.
    pub fn bounds(&self) -> Bounds {
        self.bounds
    }

    /// Number of qubits.
    pub fn n_qubits(&self) -> usize {
        self.controls[0].n_qubits()
    }

    /// Hilbert-space dimension `2^N`.
    pub fn dim(&self) -> usize {
        self.controls[0].dim()
    }

    /// `E_min`, `E_max` of the energy objective (`None` for fidelity).
    pub fn spectrum(&self) -> Option<SpectrumBounds> {
        self.spectrum
    }

    /// Checks length and finiteness of a control vector.
    pub fn check_controls(&self, controls: &[f64]) -> Result<()> {
        if controls.len() != self.steps {
            return Err(QcontrolError::WrongControlCount {
                expected: self.steps,
                found: controls.len(),
            });
        }
        if let Some((index, &value)) = controls.iter().enumerate().find(|(_, t)| !t.is_finite()) {
            return Err(QcontrolError::NonFiniteControl { index, value });
        }
        Ok(())
    }

    /// Like [`ControlProblem::check_controls`], and every control inside the bounds
    /// (required of an optimiser's starting point).
    pub fn check_initial_controls(&self, controls: &[f64]) -> Result<()> {
        self.check_controls(controls)?;
        let b = self.bounds;
        if let Some((index, &value)) = controls.iter().enumerate().find(|(_, t)| !b.contains(**t)) {
            return Err(QcontrolError::ControlOutOfBounds {
                index,
                value,
                low: b.low,
                high: b.high,
            });
        }
        Ok(())
    }

    /// The final state `|psi_T>` of the unperturbed closed problem under `controls`;
    /// [`QcontrolError::OpenSystemUnsupported`] for an open problem, whose final state is
    /// mixed ([`ControlProblem::final_density`]).
    pub fn final_state(&self, controls: &[f64]) -> Result<StateVector> {
        if self.is_open() {
            return Err(QcontrolError::OpenSystemUnsupported {
                method: "final_state",
            });
        }
        self.check_controls(controls)?;
        let mut props = self
            .controls
            .iter()
            .map(qsim::Propagator::new)
            .collect::<qsim::Result<Vec<_>>>()?;
        let mut psi = self.initial.clone();
        let k_controls = props.len();
        for (k, &t) in controls.iter().enumerate() {
            props[k % k_controls].apply(t, &mut psi)?;
        }
        Ok(psi)
    }

    /// The final state `rho_T` of the unperturbed problem under `controls`: for an open
    /// problem `rho_t = exp(|a_t| L_{sign(a_t) H_t}) rho_{t-1}` from
    /// `rho_0 = |psi_i><psi_i|` ([`qsim::LindbladPropagator`]), for a closed one
    /// `|psi_T><psi_T|`.
    pub fn final_density(&self, controls: &[f64]) -> Result<DensityMatrix> {
        let Some(dec) = &self.decoherence else {
            return Ok(DensityMatrix::from_pure(&self.final_state(controls)?)?);
        };
        self.check_controls(controls)?;
        let mut props = self
            .controls
            .iter()
            .map(|h| LindbladPropagator::new(h, dec))
            .collect::<qsim::Result<Vec<_>>>()?;
        let mut rho = DensityMatrix::from_pure(&self.initial)?;
        let k_controls = props.len();
        for (k, &t) in controls.iter().enumerate() {
            props[k % k_controls].apply(t, &mut rho)?;
        }
        Ok(rho)
    }

    /// The figure of merit of a mixed final state: the fidelity `<psi_f|rho|psi_f>` with
    /// the target, or the approximation ratio `R` of the energy `Tr(H rho)`.
    pub fn figure_of_merit_mixed(&self, rho: &DensityMatrix) -> Result<f64> {
        match (&self.objective, self.spectrum) {
            (Objective::Fidelity { target }, _) => Ok(rho.fidelity(target)?),
            (Objective::Energy { h }, Some(b)) => {
                Ok(qsim::approximation_ratio(mixed_expectation(h, rho)?, b))
            }
            // check() stores the spectrum for every energy objective.
            (Objective::Energy { .. }, None) => unreachable!("energy objective has a spectrum"),
        }
    }

    /// The figure of merit of a final state: the fidelity with the target, or the
    /// approximation ratio `R` of the energy objective. Higher is better; 1 is perfect.
    pub fn figure_of_merit(&self, psi: &StateVector) -> Result<f64> {
        match (&self.objective, self.spectrum) {
            (Objective::Fidelity { target }, _) => Ok(target.fidelity(psi)?),
            (Objective::Energy { h }, Some(b)) => {
                Ok(qsim::approximation_ratio(h.expectation(psi)?, b))
            }
            // check() stores the spectrum for every energy objective.
            (Objective::Energy { .. }, None) => unreachable!("energy objective has a spectrum"),
        }
    }

    /// Figure of merit of the unperturbed problem under `controls` (of `rho_T` for an open
    /// problem).
    pub fn evaluate(&self, controls: &[f64]) -> Result<f64> {
        if self.is_open() {
            return self.figure_of_merit_mixed(&self.final_density(controls)?);
        }
        self.figure_of_merit(&self.final_state(controls)?)
    }

    /// Draws `steps` initial controls uniformly from the bounds (the paper's random
    /// initial actions).
    pub fn random_controls<R: rand::Rng + ?Sized>(&self, rng: &mut R) -> Vec<f64> {
        let b = self.bounds;
        (0..self.steps)
            .map(|_| b.low + (b.high - b.low) * rng.random::<f64>())
            .collect()
    }
}

/// `Tr(h rho)`: per Pauli term, on the diagonal, or densely.
pub(crate) fn mixed_expectation(h: &Hamiltonian, rho: &DensityMatrix) -> Result<f64> {
    if h.n_qubits() != rho.n_qubits() {
        return Err(qsim::QsimError::DimensionMismatch {
            expected: h.dim(),
            found: rho.dim(),
        }
        .into());
    }
    if let Some(s) = h.as_pauli_sum() {
        return s.terms().iter().try_fold(0.0, |acc, t| {
            Ok(acc + t.coeff * rho.expectation(&t.string)?)
        });
    }
    let d = rho.dim();
    let r = rho.entries();
    if let Some(diag) = h.diagonal_entries() {
        return Ok(diag
            .iter()
            .enumerate()
            .map(|(b, e)| e * r[b * d + b].re)
            .sum());
    }
    let m = h.to_dense()?.as_matrix().to_row_major();
    Ok(trace_product(&m, r, d))
}

/// `Re Tr(A B) = Re sum_ij A_ij B_ji` for row-major `d x d` matrices (real when both are
/// Hermitian).
pub(crate) fn trace_product(a: &[C64], b: &[C64], d: usize) -> f64 {
    let mut s = 0.0;
    for i in 0..d {
        let row = &a[i * d..(i + 1) * d];
        for (j, x) in row.iter().enumerate() {
            let y = b[j * d + i];
            s += x.re * y.re - x.im * y.im;
        }
    }
    s
}

/// `h0 + h1` as a Pauli sum when both are Pauli sums, else densely.
fn sum_of(h0: &Hamiltonian, h1: &Hamiltonian) -> Result<Hamiltonian> {
    if let (Some(a), Some(b)) = (h0.as_pauli_sum(), h1.as_pauli_sum()) {
        let terms = a.terms().iter().chain(b.terms()).cloned().collect();
        return Ok(Hamiltonian::pauli_sum(PauliSum::from_terms(
            h0.n_qubits(),
            terms,
        )?));
    }
    let (a, b) = (h0.to_dense()?, h1.to_dense()?);
    let d = a.dim();
    let (ra, rb) = (a.as_matrix().to_row_major(), b.as_matrix().to_row_major());
    let data: Vec<_> = ra.iter().zip(&rb).map(|(x, y)| x + y).collect();
    Ok(Hamiltonian::dense(
        h0.n_qubits(),
        qsim::HermitianMatrix::from_row_major(d, &data)?,
    )?)
}

/// The QAOA weights of an instance: `N(N-1)/2` values `U(0,1)` from
/// `ChaCha8Rng::seed_from_u64(instance_seed)` (the same procedure as qenv's presets).
pub fn qaoa_weights(n_qubits: usize, instance_seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(instance_seed);
    models::random_weights(n_qubits, &mut rng)
}

/// Test fixtures shared by the unit tests of several modules.
#[cfg(test)]
pub(crate) mod fixtures {
    use super::*;
    use qsim::{C64, PauliString};

    /// `sum_i c_i P_i` on `n` qubits from sparse labels.
    pub(crate) fn pauli_sum(n: usize, terms: &[(f64, &str)]) -> Hamiltonian {
        let mut s = PauliSum::new(n).unwrap();
        for &(c, label) in terms {
            s.push(c, PauliString::parse_sparse(label, n).unwrap())
                .unwrap();
        }
        Hamiltonian::pauli_sum(s)
    }

    /// Three controls (the `ghz3` preset's): `H_0 = -Z1 Z2 - Z2 Z3`, `H_1 = -X1 - X2 - X3`,
    /// `H_2 = 0.5 Y1 Y2 + 0.25 Z3`, `|000> -> (|000> + |111>)/sqrt2`, 9 steps, `[-2, 2]`.
    pub(crate) fn ghz3_params() -> ControlProblemParams {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let mut amps = vec![C64::new(0.0, 0.0); 8];
        amps[0] = C64::new(h, 0.0);
        amps[7] = C64::new(h, 0.0);
        ControlProblemParams {
            controls: vec![
                pauli_sum(3, &[(-1.0, "Z1 Z2"), (-1.0, "Z2 Z3")]),
                pauli_sum(3, &[(-1.0, "X1"), (-1.0, "X2"), (-1.0, "X3")]),
                pauli_sum(3, &[(0.5, "Y1 Y2"), (0.25, "Z3")]),
            ],
            initial: StateVector::zero(3).unwrap(),
            objective: Objective::Fidelity {
                target: StateVector::from_amplitudes(amps).unwrap(),
            },
            steps: 9,
            bounds: Bounds {
                low: -2.0,
                high: 2.0,
            },
            decoherence: None,
        }
    }

    /// [`ghz3_params`], checked.
    pub(crate) fn ghz3() -> ControlProblem {
        ghz3_params().check().unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_steps_is_an_error() {
        let mut p = ControlProblem::single_qubit().unwrap();
        p.steps = 0;
        let params = ControlProblemParams {
            controls: p.controls.clone(),
            initial: p.initial.clone(),
            objective: p.objective.clone(),
            steps: 0,
            bounds: Bounds::default(),
            decoherence: None,
        };
        assert!(matches!(params.check(), Err(QcontrolError::NoSteps)));
        assert!(matches!(
            ControlProblem::qaoa(3, &[0.1, 0.2, 0.3], 0),
            Err(QcontrolError::NoSteps)
        ));
        // Too many steps are refused before any per-step buffer exists.
        for p in [MAX_STEPS / 2 + 1, usize::MAX] {
            assert!(matches!(
                ControlProblem::qaoa(3, &[0.1, 0.2, 0.3], p),
                Err(QcontrolError::InvalidParameter { name: "steps", .. })
            ));
            assert!(matches!(
                crate::tqa_schedule(p, 0.75),
                Err(QcontrolError::InvalidParameter { name: "p", .. })
            ));
        }
        assert_eq!(crate::tqa_schedule(3, 0.75).unwrap().len(), 6);
    }

    #[test]
    fn bad_bounds_mismatched_qubits_and_flat_spectra_are_errors() {
        let p = ControlProblem::single_qubit().unwrap();
        let base = ControlProblemParams {
            controls: p.controls.clone(),
            initial: p.initial.clone(),
            objective: p.objective.clone(),
            steps: 4,
            bounds: Bounds {
                low: 1.0,
                high: 1.0,
            },
            decoherence: None,
        };
        assert!(matches!(
            base.clone().check(),
            Err(QcontrolError::InvalidBounds { .. })
        ));
        let mut huge = base.clone();
        huge.bounds = Bounds {
            low: -f64::MAX,
            high: f64::MAX,
        };
        assert!(matches!(
            huge.check(),
            Err(QcontrolError::InvalidBounds { .. })
        ));
        let mut mism = base.clone();
        mism.bounds = Bounds::default();
        mism.initial = StateVector::zero(2).unwrap();
        assert!(matches!(
            mism.check(),
            Err(QcontrolError::QubitMismatch {
                what: "initial state",
                ..
            })
        ));
        let mut flat = base;
        flat.bounds = Bounds::default();
        flat.objective = Objective::Energy {
            h: Hamiltonian::diagonal(1, vec![2.0, 2.0]).unwrap(),
        };
        assert!(matches!(
            flat.check(),
            Err(QcontrolError::FlatSpectrum { .. })
        ));
    }

    #[test]
    fn two_qubit_do_nothing_fidelity_matches_the_field_notes() {
        // Field notes (NumPy): |++> has fidelity 0.98507 with the ground state of H0 + H1.
        let p = ControlProblem::two_qubit().unwrap();
        let f = p.evaluate(&[0.0; 20]).unwrap();
        assert!((f - 0.98507).abs() < 1e-5, "{f}");
    }

    #[test]
    fn control_checks() {
        let p = ControlProblem::single_qubit().unwrap();
        assert!(matches!(
            p.evaluate(&[0.0; 3]),
            Err(QcontrolError::WrongControlCount {
                expected: 20,
                found: 3
            })
        ));
        let mut c = vec![0.0; 20];
        c[4] = f64::NAN;
        assert!(matches!(
            p.evaluate(&c),
            Err(QcontrolError::NonFiniteControl { index: 4, .. })
        ));
        c[4] = 6.0;
        assert!(matches!(
            p.check_initial_controls(&c),
            Err(QcontrolError::ControlOutOfBounds { index: 4, .. })
        ));
        // Outside the bounds is still a physical duration: evaluation works.
        assert!(p.evaluate(&c).is_ok());
    }

    #[test]
    fn qaoa_weights_mirror_the_rng_draw() {
        let w = qaoa_weights(6, 7);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        assert_eq!(w, models::random_weights(6, &mut rng));
        assert_eq!(w.len(), 15);
        let p = ControlProblem::qaoa6(5).unwrap();
        assert_eq!(p.steps(), 10);
        // At zero durations the state is |+>^6, whose <H0> = 0 (all <z_j z_k> vanish).
        let b = p.spectrum().unwrap();
        let r = p.evaluate(&[0.0; 10]).unwrap();
        assert!((r - (1.0 - (0.0 - b.min) / (b.max - b.min))).abs() < 1e-12);
    }

    #[test]
    fn controls_are_validated_by_index() {
        let mut p = fixtures::ghz3_params();
        p.controls.clear();
        assert!(matches!(p.check(), Err(QcontrolError::NoControls)));
        let mut p = fixtures::ghz3_params();
        p.controls[2] = models::transverse_field(2).unwrap();
        assert_eq!(
            p.check().unwrap_err(),
            QcontrolError::ControlQubitMismatch {
                index: 2,
                expected: 3,
                found: 2
            }
        );
        let mut p = fixtures::ghz3_params();
        p.initial = StateVector::zero(2).unwrap();
        assert!(matches!(
            p.check(),
            Err(QcontrolError::QubitMismatch {
                what: "initial state",
                expected: 3,
                found: 2
            })
        ));
    }

    #[test]
    fn steps_cycle_through_the_controls() {
        let p = fixtures::ghz3();
        assert_eq!((p.n_controls(), p.n_qubits(), p.dim()), (3, 3, 8));
        let order: Vec<usize> = (0..7).map(|k| p.control_of_step(k)).collect();
        assert_eq!(order, [0, 1, 2, 0, 1, 2, 0]);
        for k in 0..7 {
            assert!(std::ptr::eq(p.hamiltonian_of_step(k), &p.controls()[k % 3]));
        }
    }

    #[test]
    fn three_controls_match_an_independent_propagation() {
        // Independent NumPy/SciPy computation, tests/reference/ghz3_reference.py:
        //   H = [-ZZI - IZZ, -XII - IXI - IIX, 0.5 YYI + 0.25 IIZ] (np.kron, qubit 1
        //   leftmost), s = e_0; for k, t in enumerate(a): s = expm(-1j t H[k % 3]) s
        //   with a_k = 0.1 (k + 1) - 0.45, k = 0..8; F = |<GHZ|s>|^2
        //   -> 0.42020311213555683
        let p = fixtures::ghz3();
        let a: Vec<f64> = (0..9).map(|k| 0.1 * (k + 1) as f64 - 0.45).collect();
        let f = p.evaluate(&a).unwrap();
        assert!((f - 0.42020311213555683).abs() < 1e-12, "{f}");
    }

    #[test]
    fn one_control_is_one_step_of_the_total_duration() {
        // With K = 1 every step uses the same H, so the steps commute and compose:
        // U_T ... U_1 = exp(-i (sum_t a_t) H).
        let base = ControlProblem::single_qubit().unwrap();
        let make = |steps| {
            ControlProblemParams {
                controls: vec![models::single_qubit_h0()],
                initial: base.initial().clone(),
                objective: base.objective().clone(),
                steps,
                bounds: Bounds::default(),
                decoherence: None,
            }
            .check()
            .unwrap()
        };
        let a = [0.7, -1.9, 2.4, 0.05, -3.3];
        let total: f64 = a.iter().sum();
        let many = make(5).evaluate(&a).unwrap();
        let one = make(1).evaluate(&[total]).unwrap();
        assert!((many - one).abs() < 1e-12, "{many} vs {one}");
        // ... and differs from the two-control problem at the same durations.
        let c: Vec<f64> = (0..20).map(|k| 0.3 + 0.1 * k as f64).collect();
        assert!((base.evaluate(&c).unwrap() - make(20).evaluate(&c).unwrap()).abs() > 1e-3);
    }
}
