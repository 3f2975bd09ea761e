//! Exact forward/backward propagation, gradients and perturbation ensembles.

use qsim::{
    C64, Decoherence, DensityMatrix, Hamiltonian, HermitianMatrix, LindbladPropagator, Propagator,
    StateVector,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use crate::problem::{ControlProblem, Objective, trace_product};
use crate::{QcontrolError, Result};

/// One draw of the paper's perturbations `H~_0, ..., H~_{K-1}`, one per control
/// Hamiltonian (Section IV.A recipe: diagonal `U(0,1)`, upper-triangle real and imaginary
/// parts `U(0,1)`, lower triangle conjugate).
#[derive(Clone, Debug)]
pub struct Perturbation {
    /// `H~_k`, added to control `k` as `H_k + delta H~_k`, in control order.
    pub controls: Vec<HermitianMatrix>,
}

impl Perturbation {
    /// Draws `H~_0`, then `H~_1`, ..., `H~_{K-1}` from `rng` (`K = n_controls`; for
    /// `K = 2` the order qenv's environments use).
    ///
    /// Fails (with [`qsim::QsimError::TooManyQubits`]) if `dim > 2^MAX_DENSE_QUBITS`
    /// ([`qsim::MAX_DENSE_QUBITS`]).
    pub fn random<R: rand::Rng + ?Sized>(
        dim: usize,
        n_controls: usize,
        rng: &mut R,
    ) -> Result<Self> {
        let controls = (0..n_controls)
            .map(|_| HermitianMatrix::random_perturbation(dim, rng))
            .collect::<qsim::Result<Vec<_>>>()?;
        Ok(Self { controls })
    }
}

/// The most memory an ensemble of perturbed systems may take, counted as three dense
/// complex `dim x dim` matrices per member and control (the perturbation, the perturbed
/// Hamiltonian and its eigenvectors): 16 GiB. A count beyond it (`--members`,
/// `--eval-samples`) is refused before anything is drawn, instead of failing an allocation.
pub const MAX_ENSEMBLE_BYTES: u64 = 16 << 30;

/// The memory [`MAX_ENSEMBLE_BYTES`] counts for `n` members of `n_controls` controls.
fn ensemble_bytes(dim: usize, n_controls: usize, n: usize) -> u64 {
    [dim, dim, n_controls, n]
        .iter()
        .fold(48u64, |acc, &x| acc.saturating_mul(x as u64))
}

/// `n` perturbations of `n_controls` matrices each, from one
/// `ChaCha8Rng::seed_from_u64(seed)` stream (member by member, each in control order).
///
/// Fails as [`Perturbation::random`] does, and with [`QcontrolError::TooLarge`] when the
/// ensemble of `n` would pass [`MAX_ENSEMBLE_BYTES`].
pub fn sample_perturbations(
    dim: usize,
    n_controls: usize,
    n: usize,
    seed: u64,
) -> Result<Vec<Perturbation>> {
    let bytes = ensemble_bytes(dim, n_controls, n);
    // A dimension beyond qsim's dense limit is refused as such by the first draw.
    if dim <= 1 << qsim::MAX_DENSE_QUBITS && bytes > MAX_ENSEMBLE_BYTES {
        return Err(QcontrolError::TooLarge {
            what: "perturbation samples",
            count: n,
            bytes,
            max: MAX_ENSEMBLE_BYTES,
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| Perturbation::random(dim, n_controls, &mut rng))
        .collect()
}

/// One realisation of the dynamics: the (possibly perturbed) control Hamiltonians and
/// their propagators, each diagonalised once: unitary ones for a closed problem
/// (`lindblad` empty), Lindblad ones for an open problem (`props` empty).
#[derive(Clone, Debug)]
struct System {
    h: Vec<Hamiltonian>,
    props: Vec<Propagator>,
    lindblad: Vec<LindbladPropagator>,
}

impl System {
    fn new(h: Vec<Hamiltonian>, decoherence: Option<&Decoherence>) -> Result<Self> {
        let (props, lindblad) = match decoherence {
            None => (
                h.iter()
                    .map(Propagator::new)
                    .collect::<qsim::Result<Vec<_>>>()?,
                Vec::new(),
            ),
            Some(dec) => {
                let lindblad = h
                    .iter()
                    .map(|h| {
                        let mut p = LindbladPropagator::new(h, dec)?;
                        // Prepared now, not on the first negative duration: no allocation
                        // in the optimisers' loops, and clones of the ensemble share it.
                        p.prepare_negative()?;
                        Ok(p)
                    })
                    .collect::<qsim::Result<Vec<_>>>()?;
                (Vec::new(), lindblad)
            }
        };
        Ok(Self { h, props, lindblad })
    }
}

/// `<a|b> = sum conj(a_i) b_i`.
pub(crate) fn braket(a: &[C64], b: &[C64]) -> C64 {
    a.iter().zip(b).map(|(x, y)| x.conj() * y).sum()
}

/// Buffers reused across evaluations so the hot loop never allocates.
#[derive(Clone, Debug)]
struct Workspace {
    /// `states[k]` is `|psi_k>`, the state after `k` steps (`states[0] = |psi_i>`);
    /// closed problems only (empty for open ones).
    states: Vec<StateVector>,
    /// The back-propagated co-state (normalised; its scale is kept separately).
    chi: StateVector,
    /// `H_k |psi_k>`.
    hpsi: Vec<C64>,
    /// The density-matrix buffers of an open problem.
    open: Option<OpenWorkspace>,
}

/// Buffers of the open-system forward and backward passes (row-major `d x d` matrices).
#[derive(Clone, Debug)]
struct OpenWorkspace {
    /// `rhos[k]` is `rho_k`, the state after `k` steps (`rhos[0] = |psi_i><psi_i|`).
    rhos: Vec<DensityMatrix>,
    /// The objective operator `O`: `|psi_f><psi_f|` (fidelity) or the cost `H` (energy).
    objective: Vec<C64>,
    /// The back-propagated operator `O_k` (Heisenberg picture).
    op: Vec<C64>,
    /// `d rho_k / d a_k`.
    der: Vec<C64>,
}

impl OpenWorkspace {
    fn new(problem: &ControlProblem) -> Result<Self> {
        let d = problem.dim();
        let objective = match problem.objective() {
            Objective::Fidelity { target } => {
                let phi = target.amplitudes();
                let mut o = vec![C64::new(0.0, 0.0); d * d];
                for (i, row) in o.chunks_exact_mut(d).enumerate() {
                    for (x, pj) in row.iter_mut().zip(phi) {
                        *x = phi[i] * pj.conj();
                    }
                }
                o
            }
            Objective::Energy { h } => h.to_dense()?.as_matrix().to_row_major(),
        };
        let rho0 = DensityMatrix::from_pure(problem.initial())?;
        Ok(Self {
            rhos: vec![rho0; problem.steps() + 1],
            op: objective.clone(),
            der: objective.clone(),
            objective,
        })
    }
}

/// A set of `M >= 1` realisations of a [`ControlProblem`] (the nominal one, or `M`
/// sampled perturbations `H_k + delta H~_k^(m)`), whose **mean** figure of merit and its
/// exact gradient the optimisers use. Sampling-based learning control (Chen et al. 2014)
/// maximises this mean over a sampled ensemble. Only the dynamics are perturbed: the
/// objective (the target state, or the cost `h` and its `E_min`, `E_max`) stays nominal,
/// as in the paper's privileged evaluation. For an open problem every member is the
/// perturbed open system (the same decoherence on each), evolved as a density matrix
/// with the open-system gradient of the crate docs.
#[derive(Clone, Debug)]
pub struct Ensemble {
    problem: ControlProblem,
    delta: f64,
    systems: Vec<System>,
    ws: Workspace,
}

impl Ensemble {
    /// The unperturbed problem alone (`M = 1`, `delta = 0`).
    pub fn nominal(problem: &ControlProblem) -> Result<Self> {
        let sys = System::new(problem.controls().to_vec(), problem.decoherence())?;
        Self::from_systems(problem, 0.0, vec![sys])
    }

    /// `members` perturbations drawn with
    /// [`sample_perturbations`]`(dim, K, members, seed)` at strength `delta >= 0`.
    pub fn sampled(
        problem: &ControlProblem,
        delta: f64,
        members: usize,
        seed: u64,
    ) -> Result<Self> {
        let (dim, k) = (problem.dim(), problem.n_controls());
        Self::from_perturbations(
            problem,
            delta,
            &sample_perturbations(dim, k, members, seed)?,
        )
    }

    /// One member per perturbation, `H_k + delta H~_k` for every control `k`; each
    /// perturbation must hold one matrix per control ([`QcontrolError::PerturbationCount`]).
    pub fn from_perturbations(
        problem: &ControlProblem,
        delta: f64,
        perturbations: &[Perturbation],
    ) -> Result<Self> {
        if perturbations.is_empty() {
            return Err(QcontrolError::Empty {
                what: "perturbation ensemble",
            });
        }
        let k = problem.n_controls();
        if let Some((member, pp)) = perturbations
            .iter()
            .enumerate()
            .find(|(_, pp)| pp.controls.len() != k)
        {
            return Err(QcontrolError::PerturbationCount {
                member,
                expected: k,
                found: pp.controls.len(),
            });
        }
        let systems = perturbations
            .iter()
            .map(|pp| {
                let h = problem
                    .controls()
                    .iter()
                    .zip(&pp.controls)
                    .map(|(h, ht)| h.perturbed(delta, ht))
                    .collect::<qsim::Result<Vec<_>>>()?;
                System::new(h, problem.decoherence())
            })
            .collect::<Result<Vec<_>>>()?;
        Self::from_systems(problem, delta, systems)
    }

    fn from_systems(problem: &ControlProblem, delta: f64, systems: Vec<System>) -> Result<Self> {
        let init = problem.initial().clone();
        let (states, open) = if problem.is_open() {
            (Vec::new(), Some(OpenWorkspace::new(problem)?))
        } else {
            (vec![init.clone(); problem.steps() + 1], None)
        };
        let ws = Workspace {
            states,
            chi: init,
            hpsi: vec![C64::new(0.0, 0.0); problem.dim()],
            open,
        };
        Ok(Self {
            problem: problem.clone(),
            delta,
            systems,
            ws,
        })
    }

    /// The problem this ensemble realises.
    pub fn problem(&self) -> &ControlProblem {
        &self.problem
    }

    /// The perturbation strength `delta`.
    pub fn delta(&self) -> f64 {
        self.delta
    }

    /// Number of members `M` (always `>= 1`).
    pub fn len(&self) -> usize {
        self.systems.len()
    }

    /// Always `false`: constructors reject empty ensembles.
    pub fn is_empty(&self) -> bool {
        self.systems.is_empty()
    }

    /// The figure of merit of every member under `controls`, in member order.
    pub fn member_values(&mut self, controls: &[f64]) -> Result<Vec<f64>> {
        self.problem.check_controls(controls)?;
        let mut out = Vec::with_capacity(self.systems.len());
        for m in 0..self.systems.len() {
            if self.problem.is_open() {
                self.forward_open(m, controls)?;
                out.push(self.open_value()?.0);
                continue;
            }
            self.forward(m, controls)?;
            out.push(
                self.problem
                    .figure_of_merit(&self.ws.states[controls.len()])?,
            );
        }
        Ok(out)
    }

    /// The mean figure of merit (fidelity, or approximation ratio) over the members.
    pub fn value(&mut self, controls: &[f64]) -> Result<f64> {
        let v = self.member_values(controls)?;
        Ok(v.iter().sum::<f64>() / v.len() as f64)
    }

    /// The mean figure of merit `J` and its exact gradient `dJ/dt_k` (written into
    /// `grad`, length `steps`), by one forward and one backward pass per member (see the
    /// crate docs for the formula).
    pub fn value_and_gradient(&mut self, controls: &[f64], grad: &mut [f64]) -> Result<f64> {
        self.problem.check_controls(controls)?;
        if grad.len() != controls.len() {
            return Err(QcontrolError::WrongControlCount {
                expected: controls.len(),
                found: grad.len(),
            });
        }
        grad.iter_mut().for_each(|g| *g = 0.0);
        let mut total = 0.0;
        for m in 0..self.systems.len() {
            total += if self.problem.is_open() {
                self.member_gradient_open(m, controls, grad)?
            } else {
                self.member_gradient(m, controls, grad)?
            };
        }
        let inv = 1.0 / self.systems.len() as f64;
        grad.iter_mut().for_each(|g| *g *= inv);
        let value = total * inv;
        if !value.is_finite() {
            return Err(QcontrolError::NonFiniteValue);
        }
        if let Some(index) = grad.iter().position(|g| !g.is_finite()) {
            return Err(QcontrolError::NonFiniteGradient { index });
        }
        Ok(value)
    }

    /// Fills `ws.states` for member `m`.
    fn forward(&mut self, m: usize, controls: &[f64]) -> Result<()> {
        let sys = &mut self.systems[m];
        let n_controls = sys.props.len();
        let states = &mut self.ws.states;
        states[0].copy_from(self.problem.initial())?;
        for (k, &t) in controls.iter().enumerate() {
            let (done, rest) = states.split_at_mut(k + 1);
            rest[0].copy_from(&done[k])?;
            sys.props[k % n_controls].apply(t, &mut rest[0])?;
        }
        Ok(())
    }

    /// Adds member `m`'s gradient of its figure of merit to `grad`; returns its value.
    ///
    /// With `J = <psi_T|O|psi_T>`, `chi_n = O psi_T` and `chi_k = U_{k+1}^dagger chi_{k+1}`,
    /// `dJ/dt_k = 2 Im <chi_k|H_k|psi_k>`. For fidelity `O = |phi><phi|`, so
    /// `chi_n = a phi` with `a = <phi|psi_T>`; for energy `O = h`. The co-state is kept
    /// normalised (a `StateVector` must be) with its scale folded into `coef`.
    fn member_gradient(&mut self, m: usize, controls: &[f64], grad: &mut [f64]) -> Result<f64> {
        self.forward(m, controls)?;
        let n = controls.len();
        let (value, coef) = {
            let psi_t = &self.ws.states[n];
            match self.problem.objective() {
                Objective::Fidelity { target } => {
                    let a = target.inner(psi_t)?;
                    self.ws.chi.copy_from(target)?;
                    // grad = 2 Im(conj(a) <phi_k|H psi_k>): fold conj(a) into coef.
                    (a.norm_sqr(), a.conj())
                }
                Objective::Energy { h } => {
                    // check() guarantees a non-flat spectrum for energy objectives.
                    let b = self
                        .problem
                        .spectrum()
                        .ok_or(QcontrolError::FlatSpectrum { energy: 0.0 })?;
                    let width = b.max - b.min;
                    let e = h.expectation(psi_t)?;
                    h.apply_into(psi_t, &mut self.ws.hpsi)?;
                    let nrm = self
                        .ws
                        .hpsi
                        .iter()
                        .map(|z| z.norm_sqr())
                        .sum::<f64>()
                        .sqrt();
                    let value = qsim::approximation_ratio(e, b);
                    if nrm == 0.0 {
                        // h psi_T = 0: the energy is stationary in every direction.
                        return Ok(value);
                    }
                    self.ws.chi = StateVector::from_amplitudes_normalized(self.ws.hpsi.clone())?;
                    // R = 1 - (E - E_min)/width, so dR = -dE/width.
                    (value, C64::new(-nrm / width, 0.0))
                }
            }
        };
        let sys = &mut self.systems[m];
        let n_controls = sys.props.len();
        for k in (0..n).rev() {
            let hk = &sys.h[k % n_controls];
            hk.apply_into(&self.ws.states[k + 1], &mut self.ws.hpsi)?;
            let z = coef * braket(self.ws.chi.amplitudes(), &self.ws.hpsi);
            grad[k] += 2.0 * z.im;
            if k > 0 {
                // chi_{k-1} = U_k^dagger chi_k = exp(+i t_k H_k) chi_k.
                sys.props[k % n_controls].apply(-controls[k], &mut self.ws.chi)?;
            }
        }
        Ok(value)
    }

    /// Open problems: fills `rhos` for member `m`, `rho_k = Phi_{a_k}(rho_{k-1})`.
    fn forward_open(&mut self, m: usize, controls: &[f64]) -> Result<()> {
        let sys = &mut self.systems[m];
        let n_controls = sys.lindblad.len();
        let ws = self
            .ws
            .open
            .as_mut()
            .ok_or(QcontrolError::OpenSystemUnsupported {
                method: "closed-system workspace",
            })?;
        // rhos[0] = |psi_i><psi_i| is set once, at construction.
        for (k, &t) in controls.iter().enumerate() {
            let (done, rest) = ws.rhos.split_at_mut(k + 1);
            rest[0].copy_from(&done[k])?;
            sys.lindblad[k % n_controls].apply(t, &mut rest[0])?;
        }
        Ok(())
    }

    /// Open problems, after [`Self::forward_open`]: the figure of merit of `rho_T` and
    /// `dJ/dTr(O rho_T)` (1 for fidelity, `-1/(E_max - E_min)` for the ratio `R`).
    fn open_value(&self) -> Result<(f64, f64)> {
        let ws = self
            .ws
            .open
            .as_ref()
            .ok_or(QcontrolError::OpenSystemUnsupported {
                method: "closed-system workspace",
            })?;
        let rho = &ws.rhos[ws.rhos.len() - 1];
        let j = trace_product(&ws.objective, rho.entries(), rho.dim());
        match self.problem.objective() {
            Objective::Fidelity { .. } => Ok((j, 1.0)),
            Objective::Energy { .. } => {
                let b = self
                    .problem
                    .spectrum()
                    .ok_or(QcontrolError::FlatSpectrum { energy: 0.0 })?;
                Ok((qsim::approximation_ratio(j, b), -1.0 / (b.max - b.min)))
            }
        }
    }

    /// Adds member `m`'s gradient of its open-system figure of merit to `grad`; returns
    /// its value.
    ///
    /// With `J = Tr(O rho_T)`, `O_T = O` and `O_{k-1} = Phi_{a_k}^dagger(O_k)` (the
    /// Heisenberg picture of step `k`), `dJ/da_k = Tr(O_k d rho_k/da_k)`, where
    /// `d rho_k/da_k = -i [H_k, rho_k] + sign(a_k) D(rho_k)` is the step's generator at
    /// its end state (it commutes with the step's exponential).
    fn member_gradient_open(
        &mut self,
        m: usize,
        controls: &[f64],
        grad: &mut [f64],
    ) -> Result<f64> {
        self.forward_open(m, controls)?;
        let (value, coef) = self.open_value()?;
        let n = controls.len();
        let sys = &mut self.systems[m];
        let n_controls = sys.lindblad.len();
        let ws = self
            .ws
            .open
            .as_mut()
            .ok_or(QcontrolError::OpenSystemUnsupported {
                method: "closed-system workspace",
            })?;
        let d = ws.rhos[0].dim();
        ws.op.copy_from_slice(&ws.objective);
        for k in (0..n).rev() {
            let prop = &mut sys.lindblad[k % n_controls];
            prop.derivative(controls[k], &ws.rhos[k + 1], &mut ws.der)?;
            grad[k] += coef * trace_product(&ws.op, &ws.der, d);
            if k > 0 {
                prop.apply_adjoint(controls[k], &mut ws.op)?;
            }
        }
        Ok(value)
    }

    /// Krotov support: for member `m`, the unscaled co-states `phi_k = U_{k+1}^dagger ...
    /// U_n^dagger |target>` for `k = 0..n` (`phi_n = target`), written into `out`.
    pub(crate) fn costates_into(
        &mut self,
        m: usize,
        controls: &[f64],
        out: &mut [StateVector],
    ) -> Result<()> {
        let Objective::Fidelity { target } = self.problem.objective() else {
            return Err(QcontrolError::UnsupportedObjective {
                method: "krotov",
                objective: "energy",
            });
        };
        if self.problem.is_open() {
            return Err(QcontrolError::OpenSystemUnsupported { method: "krotov" });
        }
        let n = controls.len();
        out[n].copy_from(target)?;
        let sys = &mut self.systems[m];
        let n_controls = sys.props.len();
        for k in (1..=n).rev() {
            let (lo, hi) = out.split_at_mut(k);
            lo[k - 1].copy_from(&hi[0])?;
            sys.props[(k - 1) % n_controls].apply(-controls[k - 1], &mut lo[k - 1])?;
        }
        Ok(())
    }

    /// Krotov support: `state <- exp(-i t H_k) state` for member `m`, step `k`.
    pub(crate) fn apply_step(
        &mut self,
        m: usize,
        k: usize,
        t: f64,
        state: &mut StateVector,
    ) -> Result<()> {
        let sys = &mut self.systems[m];
        let n_controls = sys.props.len();
        Ok(sys.props[k % n_controls].apply(t, state)?)
    }

    /// Feedback support: `out = H_k psi` for member `m`, step `k`.
    pub(crate) fn apply_hamiltonian(
        &self,
        m: usize,
        k: usize,
        psi: &StateVector,
        out: &mut [C64],
    ) -> Result<()> {
        let sys = &self.systems[m];
        Ok(sys.h[k % sys.h.len()].apply_into(psi, out)?)
    }

    /// Krotov support: `<phi|H_k|psi>` for member `m`, step `k`.
    pub(crate) fn matrix_element(
        &mut self,
        m: usize,
        k: usize,
        phi: &StateVector,
        psi: &StateVector,
    ) -> Result<C64> {
        let sys = &self.systems[m];
        sys.h[k % sys.h.len()].apply_into(psi, &mut self.ws.hpsi)?;
        Ok(braket(phi.amplitudes(), &self.ws.hpsi))
    }
}

/// Mean, standard deviation and range of a figure of merit over samples.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Stats {
    /// Sample mean.
    pub mean: f64,
    /// Population standard deviation (`ddof = 0`, NumPy's default).
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// Number of samples.
    pub n: usize,
}

impl Stats {
    /// Statistics of `values`; [`QcontrolError::Empty`] if there are none.
    pub fn of(values: &[f64]) -> Result<Self> {
        if values.is_empty() {
            return Err(QcontrolError::Empty { what: "samples" });
        }
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
        Ok(Self {
            mean,
            std: var.sqrt(),
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            n,
        })
    }
}

/// Open-loop evaluation: the figure of merit of fixed `controls` on `n` fresh
/// perturbations `H_k + delta H~_k` drawn from `ChaCha8Rng::seed_from_u64(seed)`
/// ([`sample_perturbations`]: `H~_0, ..., H~_{K-1}` per sample), with the problem's
/// decoherence if it has any. `delta = 0` gives `n` copies of the nominal value.
pub fn evaluate_open_loop(
    problem: &ControlProblem,
    controls: &[f64],
    delta: f64,
    n: usize,
    seed: u64,
) -> Result<Stats> {
    if n == 0 {
        return Err(QcontrolError::Empty {
            what: "evaluation samples",
        });
    }
    problem.check_controls(controls)?;
    let mut ens = Ensemble::sampled(problem, delta, n, seed)?;
    Stats::of(&ens.member_values(controls)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// Central finite differences of `ens.value` (step `h`).
    fn fd_gradient(ens: &mut Ensemble, controls: &[f64], h: f64) -> Vec<f64> {
        (0..controls.len())
            .map(|k| {
                let mut c = controls.to_vec();
                c[k] += h;
                let up = ens.value(&c).unwrap();
                c[k] -= 2.0 * h;
                let down = ens.value(&c).unwrap();
                (up - down) / (2.0 * h)
            })
            .collect()
    }

    fn check_gradient(ens: &mut Ensemble, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let c = ens.problem().random_controls(&mut rng);
        let mut g = vec![0.0; c.len()];
        let v = ens.value_and_gradient(&c, &mut g).unwrap();
        assert!((v - ens.value(&c).unwrap()).abs() < 1e-12);
        // Central differences with h = 1e-5 have truncation error O(h^2 |J'''|) ~ 1e-9
        // (|H| <= a few tens here) and rounding ~ 1e-16 / 1e-5 = 1e-11, so 1e-6 is a
        // safe absolute tolerance that still catches any sign or index error (the
        // gradient components are O(0.1-10)).
        let fd = fd_gradient(ens, &c, 1e-5);
        let scale = g.iter().map(|x| x.abs()).fold(0.0, f64::max);
        assert!(scale > 1e-3, "degenerate test point");
        for (k, (a, b)) in g.iter().zip(&fd).enumerate() {
            assert!(
                (a - b).abs() < 1e-6 * scale.max(1.0),
                "k={k}: exact {a} vs fd {b}"
            );
        }
    }

    #[test]
    fn fidelity_gradient_matches_finite_differences() {
        let p = ControlProblem::single_qubit().unwrap();
        check_gradient(&mut Ensemble::nominal(&p).unwrap(), 1);
        let p2 = ControlProblem::two_qubit().unwrap();
        check_gradient(&mut Ensemble::nominal(&p2).unwrap(), 2);
    }

    #[test]
    fn perturbed_ensemble_gradient_matches_finite_differences() {
        let p = ControlProblem::single_qubit().unwrap();
        check_gradient(&mut Ensemble::sampled(&p, 0.5, 3, 11).unwrap(), 3);
        let p2 = ControlProblem::two_qubit().unwrap();
        check_gradient(&mut Ensemble::sampled(&p2, 0.2, 2, 12).unwrap(), 4);
    }

    #[test]
    fn energy_gradient_matches_finite_differences() {
        let w = [0.3, 0.9, 0.5, 0.2, 0.7, 0.1];
        let p = ControlProblem::qaoa(4, &w, 3).unwrap();
        check_gradient(&mut Ensemble::nominal(&p).unwrap(), 5);
        check_gradient(&mut Ensemble::sampled(&p, 0.05, 2, 6).unwrap(), 6);
    }

    #[test]
    fn single_qubit_values_match_an_independent_propagation() {
        // An independent 2x2 computation: exp(-i t (a.sigma)) = cos(t r) - i sin(t r) n.sigma.
        let p = ControlProblem::single_qubit().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let c: Vec<f64> = (0..20).map(|_| rng.random_range(-5.0..5.0)).collect();
        let mut psi = [C64::new(1.0, 0.0), C64::new(0.0, 0.0)];
        for (k, &t) in c.iter().enumerate() {
            let (z, x) = if k % 2 == 0 {
                (-0.5, 2.0)
            } else {
                (-0.5, -2.0)
            };
            let r = f64::hypot(z, x);
            let (s, co) = (t * r).sin_cos();
            let (nx, nz) = (x / r, z / r);
            let i = C64::new(0.0, 1.0);
            let a = psi[0] * co - i * s * (nz * psi[0] + nx * psi[1]);
            let b = psi[1] * co - i * s * (nx * psi[0] - nz * psi[1]);
            psi = [a, b];
        }
        let s3 = (1.0_f64 / 3.0).sqrt();
        let f = (psi[0] * s3 + psi[1] * s3 * 2f64.sqrt()).norm_sqr();
        assert!((p.evaluate(&c).unwrap() - f).abs() < 1e-12);
        let mut ens = Ensemble::nominal(&p).unwrap();
        assert!((ens.value(&c).unwrap() - f).abs() < 1e-12);
    }

    #[test]
    fn open_loop_at_zero_delta_is_the_nominal_value_and_bad_input_is_typed() {
        let p = ControlProblem::single_qubit().unwrap();
        let c = vec![0.3; 20];
        let s = evaluate_open_loop(&p, &c, 0.0, 5, 1).unwrap();
        assert!((s.mean - p.evaluate(&c).unwrap()).abs() < 1e-12 && s.std < 1e-12 && s.n == 5);
        let s1 = evaluate_open_loop(&p, &c, 1.0, 50, 1).unwrap();
        assert!(s1.std > 1e-3, "perturbations must spread the fidelity");
        assert!(matches!(
            evaluate_open_loop(&p, &c, 0.1, 0, 1),
            Err(QcontrolError::Empty { .. })
        ));
        assert!(matches!(
            Ensemble::from_perturbations(&p, 0.1, &[]),
            Err(QcontrolError::Empty { .. })
        ));
        assert!(matches!(
            evaluate_open_loop(&p, &c, -1.0, 3, 1),
            Err(QcontrolError::Qsim(_))
        ));
    }

    #[test]
    fn gradient_buffer_length_is_checked() {
        let p = ControlProblem::single_qubit().unwrap();
        let mut ens = Ensemble::nominal(&p).unwrap();
        let mut g = vec![0.0; 3];
        assert!(matches!(
            ens.value_and_gradient(&[0.1; 20], &mut g),
            Err(QcontrolError::WrongControlCount {
                expected: 20,
                found: 3
            })
        ));
        assert_eq!(ens.len(), 1);
        assert!(!ens.is_empty());
    }

    #[test]
    fn stats_are_population_statistics() {
        // numpy: np.mean([1,2,3,4]) = 2.5, np.std([1,2,3,4]) = 1.118033988749895
        let s = Stats::of(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((s.mean - 2.5).abs() < 1e-15 && (s.std - 1.118033988749895).abs() < 1e-15);
        assert_eq!((s.min, s.max, s.n), (1.0, 4.0, 4));
        assert!(Stats::of(&[]).is_err());
    }

    #[test]
    fn huge_perturbations_are_typed_errors() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(matches!(
            Perturbation::random(1 << 20, 2, &mut rng),
            Err(QcontrolError::Qsim(qsim::QsimError::TooManyQubits {
                requested: 20,
                ..
            }))
        ));
        assert!(matches!(
            sample_perturbations(usize::MAX, 2, 2, 0),
            Err(QcontrolError::Qsim(qsim::QsimError::TooManyQubits { .. }))
        ));
        // 10^7 members of two 64 x 64 controls: about 3.7 TiB by MAX_ENSEMBLE_BYTES's count,
        // refused before anything is drawn.
        let e = sample_perturbations(64, 2, 10_000_000, 0).unwrap_err();
        assert!(
            matches!(
                e,
                QcontrolError::TooLarge {
                    count: 10_000_000,
                    ..
                }
            ),
            "{e:?}"
        );
        assert!(e.to_string().contains("GiB"), "{e}");
        assert_eq!(sample_perturbations(4, 2, 3, 0).unwrap().len(), 3);
    }

    #[test]
    fn three_and_one_control_gradients_match_finite_differences() {
        let p = crate::problem::fixtures::ghz3();
        check_gradient(&mut Ensemble::nominal(&p).unwrap(), 31);
        check_gradient(&mut Ensemble::sampled(&p, 0.1, 2, 32).unwrap(), 33);
        // One control on one qubit, the one-qubit preset's start and target.
        let base = ControlProblem::single_qubit().unwrap();
        let one = crate::ControlProblemParams {
            controls: vec![qsim::models::single_qubit_h0()],
            initial: base.initial().clone(),
            objective: base.objective().clone(),
            steps: 6,
            bounds: base.bounds(),
            decoherence: None,
        }
        .check()
        .unwrap();
        check_gradient(&mut Ensemble::sampled(&one, 0.3, 2, 34).unwrap(), 35);
    }

    #[test]
    fn perturbations_come_one_per_control_in_stream_order() {
        // Member m's matrices are draws K m, ..., K m + K - 1 of the stream: for K = 2 the
        // old H~_0-then-H~_1 order, for K = 3 three consecutive draws.
        let mut rng = ChaCha8Rng::seed_from_u64(40);
        let manual: Vec<HermitianMatrix> = (0..6)
            .map(|_| HermitianMatrix::random_perturbation(8, &mut rng).unwrap())
            .collect();
        let three = sample_perturbations(8, 3, 2, 40).unwrap();
        let two = sample_perturbations(8, 2, 3, 40).unwrap();
        for (i, m) in manual.iter().enumerate() {
            assert_eq!(three[i / 3].controls[i % 3].as_matrix(), m.as_matrix());
            assert_eq!(two[i / 2].controls[i % 2].as_matrix(), m.as_matrix());
        }
        // A perturbation with the wrong number of matrices is refused by index.
        let p = crate::problem::fixtures::ghz3();
        let err =
            Ensemble::from_perturbations(&p, 0.1, &[three[0].clone(), two[1].clone()]).unwrap_err();
        assert_eq!(
            err,
            QcontrolError::PerturbationCount {
                member: 1,
                expected: 3,
                found: 2
            }
        );
    }

    #[test]
    fn three_control_open_loop_at_zero_delta_is_nominal() {
        let p = crate::problem::fixtures::ghz3();
        let c: Vec<f64> = (0..9).map(|k| 0.2 * k as f64 - 0.8).collect();
        let s = evaluate_open_loop(&p, &c, 0.0, 4, 3).unwrap();
        assert!((s.mean - p.evaluate(&c).unwrap()).abs() < 1e-12 && s.std < 1e-12);
        let s = evaluate_open_loop(&p, &c, 0.3, 20, 3).unwrap();
        assert!(s.std > 1e-3 && s.n == 20, "{s:?}");
    }
}
