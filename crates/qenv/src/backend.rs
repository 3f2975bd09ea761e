//! The physics behind a control environment: the [`Backend`] trait, and [`QsimBackend`],
//! the in-process simulator that is the default.
//!
//! A backend owns the true state and the hidden perturbation. The environment asks it to
//! start an episode from an initial state, to apply control `k` for a duration, and to
//! estimate Pauli observables; everything the agent sees (masks, noise, rewards) is the
//! environment's. A simulator answers with exact expectations, which the environment turns
//! into finite-shot estimates itself (so the in-process backend gives the same numbers as
//! always); a device answers with estimates from its own shots, after re-preparing the
//! state and replaying the episode's steps (measurement is destructive).

use crate::Result;
use crate::env::Privileged;
use crate::mismatch::EpisodeMismatch;
use crate::params::{EnvConfig, Perturbations};
use qsim::{
    DensityMatrix, Hamiltonian, LindbladPropagator, PauliString, Propagator, PropagatorKind,
    SpectrumBounds, StateVector, Trajectory, TrajectoryPropagator,
};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// What a backend is and can do, as it announces itself (a device's handshake).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct BackendInfo {
    /// A name for messages (`"qsim"`, a device's own name).
    pub name: String,
    /// Number of qubits.
    pub n_qubits: usize,
    /// Number of control Hamiltonians.
    pub n_controls: usize,
    /// Whether it can give exact expectations (a simulator).
    pub exact: bool,
    /// Whether it can estimate observables from shots.
    pub shots: bool,
    /// Whether it reports the privileged metrics (fidelity, energy, purity): simulators
    /// only; a device may not know them.
    pub privileged: bool,
    /// The Pauli strings it can measure; `None`: any.
    pub observables: Option<Vec<PauliString>>,
}

/// What [`Backend::measure`] wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Readout {
    /// Exact expectations; the environment applies its estimator (shots) itself and counts
    /// one circuit per estimated observable.
    Exact,
    /// Estimates from the backend's own shots.
    Estimated {
        /// Shots spent, over all observables of the request.
        shots: u64,
        /// Circuits (state preparations followed by a measurement) run.
        circuits: u64,
    },
}

/// The physics of a control environment.
///
/// Protocol: [`Backend::start_episode`] before anything else in an episode; then any
/// sequence of [`Backend::apply`] and [`Backend::measure`]. A call that fails leaves the
/// episode unusable; the environment's next `reset` starts a new one.
pub trait Backend: Send {
    /// What it is and can do.
    fn info(&self) -> &BackendInfo;
    /// Starts an episode in `initial` with the hidden perturbation of episode seed `seed`
    /// (a simulator draws it from the seed; a device has its own). Returns the
    /// perturbation strength the episode runs at when the backend knows it.
    fn start_episode(&mut self, seed: u64, initial: &StateVector) -> Result<Option<f64>>;
    /// Applies control `control` for `duration` (evolution under `sign(duration) H_k` for
    /// `|duration|`).
    fn apply(&mut self, control: usize, duration: f64) -> Result<()>;
    /// Writes the expectations (or estimates from `shots` per observable, `None`: exact)
    /// of `observables` into `out`, one per observable.
    fn measure(
        &mut self,
        observables: &[PauliString],
        shots: Option<u64>,
        out: &mut [f64],
    ) -> Result<Readout>;
    /// The privileged metrics of the current state: fidelity with `target`, the energy of
    /// `cost` and its approximation ratio, the purity. All `None` for a backend that does
    /// not know them.
    fn privileged(
        &mut self,
        target: Option<&StateVector>,
        cost: Option<(&Hamiltonian, SpectrumBounds)>,
    ) -> Result<Privileged>;
    /// For a backend whose state is a mixture of pure quantum trajectories: the exact
    /// expectations of `observables` on each trajectory, one row per trajectory. With
    /// finite shots the environment asks this first and, when it answers, draws shot `s`
    /// from trajectory `s mod M` instead of calling [`Backend::measure`], which samples the
    /// open system's outcomes exactly when there are at least as many trajectories as
    /// shots. `None` (the default): not a mixture.
    fn trajectory_expectations(
        &mut self,
        observables: &[PauliString],
    ) -> Result<Option<Vec<Vec<f64>>>> {
        let _ = observables;
        Ok(None)
    }
}

/// The true state and the evolution of the steps: a pure state with unitary propagators
/// (the paper's closed system), or a density matrix with Lindblad propagators.
enum Physics {
    Closed {
        state: StateVector,
        /// One per control.
        props: Vec<Propagator>,
    },
    Open {
        rho: DensityMatrix,
        /// One per control.
        props: Vec<LindbladPropagator>,
    },
    /// Quantum trajectories of the open system, each with its own generator.
    Trajectories {
        trajectories: Vec<(Trajectory, ChaCha8Rng)>,
        /// One per control.
        props: Vec<TrajectoryPropagator>,
    },
}

/// The ChaCha stream of quantum trajectory `i` of an episode: above the environment's
/// own streams (`crate::control`), one per trajectory.
fn trajectory_rng(seed: u64, i: usize) -> ChaCha8Rng {
    crate::control::stream_rng(seed, TRAJECTORY_STREAM_BASE + i as u64)
}

/// The first trajectory stream.
const TRAJECTORY_STREAM_BASE: u64 = 1 << 32;

/// `count` trajectories starting in `state`, for episode `seed`.
fn trajectories_for(state: &StateVector, count: usize, seed: u64) -> Vec<(Trajectory, ChaCha8Rng)> {
    (0..count)
        .map(|i| {
            let mut rng = trajectory_rng(seed, i);
            (Trajectory::new(state.clone(), &mut rng), rng)
        })
        .collect()
}

/// One propagator per control, unitary or with decoherence (density matrices, or
/// `trajectories` quantum trajectories drawn from episode `seed`), for the given
/// Hamiltonians.
fn physics_for(
    hamiltonians: &[Hamiltonian],
    decoherence: Option<&qsim::Decoherence>,
    trajectories: Option<usize>,
    state: &StateVector,
    seed: u64,
) -> Result<Physics> {
    Ok(match decoherence {
        Some(dec) if let Some(count) = trajectories => Physics::Trajectories {
            trajectories: trajectories_for(state, count, seed),
            props: hamiltonians
                .iter()
                .map(|h| Ok(TrajectoryPropagator::new(h, dec)?))
                .collect::<Result<_>>()?,
        },
        None => Physics::Closed {
            state: state.clone(),
            props: hamiltonians
                .iter()
                .map(|h| Ok(Propagator::new(h)?))
                .collect::<Result<_>>()?,
        },
        Some(dec) => Physics::Open {
            rho: DensityMatrix::from_pure(state)?,
            props: hamiltonians
                .iter()
                .map(|h| Ok(LindbladPropagator::new(h, dec)?))
                .collect::<Result<_>>()?,
        },
    })
}

/// The true Hamiltonians of an episode: `a_k H_k + d H~_k + error` with the episode's
/// perturbation (`None`: none, as at `d = 0`) and model mismatch.
fn episode_hamiltonians(
    controls: &[Hamiltonian],
    perturbation: Option<(f64, &Perturbations)>,
    mismatch: &EpisodeMismatch,
) -> Result<Vec<Hamiltonian>> {
    mismatch.apply(controls, |k, h| match perturbation {
        Some((delta, matrices)) => Ok(h.perturbed(delta, &matrices[k])?),
        None => Ok(h.clone()),
    })
}

/// The in-process simulator (qsim): pure states with exact propagators, or density
/// matrices with exact Lindblad steps when the configuration has T1/T2 decoherence. Its
/// hidden perturbation is drawn from the episode seed (stream 0 of ChaCha8, one matrix per
/// control in control order, then the strength of a spread), and its model mismatch, if
/// the configuration has one, from stream 3 ([`crate::mismatch`]).
pub struct QsimBackend {
    info: BackendInfo,
    config: EnvConfig,
    /// True when the propagators are rebuilt at every episode (fresh perturbation at
    /// `d > 0`, or a mismatch that is spread or drifts).
    fresh: bool,
    physics: Physics,
    strength: f64,
    /// The mismatch's drift so far, one per qubit (zeros without drift).
    drift: Vec<f64>,
}

impl std::fmt::Debug for QsimBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QsimBackend")
            .field("info", &self.info)
            .field("strength", &self.strength)
            .finish_non_exhaustive()
    }
}

impl QsimBackend {
    /// The simulator of a checked configuration. Builds the propagators that do not change
    /// between episodes (nominal ones at `d = 0`, qsim's fast paths where the Hamiltonian
    /// allows; perturbed ones for a fixed perturbation).
    pub fn new(config: &EnvConfig) -> Result<Self> {
        let delta = config.params.delta;
        let n = config.n_qubits();
        let state = match config.fixed_initial() {
            Some(state) => state.clone(),
            None => StateVector::zero(n)?,
        };
        let perturbation = match (&config.fixed_perturbation, delta > 0.0) {
            (Some(fixed), true) => Some((delta, fixed)),
            // d = 0: skip the perturbation. Fresh d > 0: placeholder until an episode starts.
            _ => None,
        };
        let hamiltonians =
            episode_hamiltonians(&config.controls, perturbation, &config.mismatch.nominal())?;
        let physics = physics_for(
            &hamiltonians,
            config.decoherence.as_ref(),
            config.quantum_trajectories(),
            &state,
            0,
        )?;
        Ok(Self {
            info: BackendInfo {
                name: "qsim".to_owned(),
                n_qubits: n,
                n_controls: config.controls.len(),
                exact: true,
                shots: true,
                privileged: true,
                observables: None,
            },
            config: config.clone(),
            fresh: (delta > 0.0 && config.fixed_perturbation.is_none())
                || config.mismatch.is_random(),
            physics,
            strength: delta,
            drift: vec![0.0; n],
        })
    }

    /// The true state of a closed system (`None` with decoherence).
    pub fn state(&self) -> Option<&StateVector> {
        match &self.physics {
            Physics::Closed { state, .. } => Some(state),
            Physics::Open { .. } | Physics::Trajectories { .. } => None,
        }
    }

    /// The true density matrix with decoherence on density matrices (`None` for a closed
    /// system or on trajectories).
    pub fn density(&self) -> Option<&DensityMatrix> {
        match &self.physics {
            Physics::Open { rho, .. } => Some(rho),
            Physics::Closed { .. } | Physics::Trajectories { .. } => None,
        }
    }

    /// The quantum trajectories of the episode on trajectories (empty otherwise).
    pub fn trajectories(&self) -> Vec<&Trajectory> {
        match &self.physics {
            Physics::Trajectories { trajectories, .. } => {
                trajectories.iter().map(|(t, _)| t).collect()
            }
            _ => Vec::new(),
        }
    }

    /// The propagator kind of each control (empty with decoherence).
    pub fn propagator_kinds(&self) -> Vec<PropagatorKind> {
        match &self.physics {
            Physics::Closed { props, .. } => props.iter().map(Propagator::kind).collect(),
            Physics::Open { .. } | Physics::Trajectories { .. } => Vec::new(),
        }
    }

    /// The perturbation strength of the current episode.
    pub fn strength(&self) -> f64 {
        self.strength
    }
}

impl Backend for QsimBackend {
    fn info(&self) -> &BackendInfo {
        &self.info
    }

    fn start_episode(&mut self, seed: u64, initial: &StateVector) -> Result<Option<f64>> {
        // Everything is computed into locals first, so an error leaves `self` unchanged.
        let delta = self.config.params().delta;
        let mut drift = self.drift.clone();
        let (strength, physics) = if self.fresh {
            let drawn = match &self.config.fixed_perturbation {
                Some(_) => None,
                None => self.config.episode_perturbation(seed)?,
            };
            let perturbation = match (&drawn, &self.config.fixed_perturbation) {
                (Some(p), _) => Some((p.strength, &p.matrices)),
                (None, Some(fixed)) if delta > 0.0 => Some((delta, fixed)),
                _ => None,
            };
            let strength = perturbation.map_or(delta, |(d, _)| d);
            let mismatch = self.config.mismatch.draw(
                &mut crate::control::stream_rng(seed, crate::control::STREAM_MISMATCH),
                &mut drift,
            );
            let hs = episode_hamiltonians(self.config.controls(), perturbation, &mismatch)?;
            let physics = physics_for(
                &hs,
                self.config.decoherence(),
                self.config.quantum_trajectories(),
                initial,
                seed,
            )?;
            (strength, Some(physics))
        } else {
            (delta, None)
        };
        match (physics, &mut self.physics) {
            (Some(p), slot) => *slot = p,
            (None, Physics::Closed { state, .. }) => state.copy_from(initial)?,
            (None, Physics::Open { rho, .. }) => rho.set_pure(initial)?,
            (None, Physics::Trajectories { trajectories, .. }) => {
                for (i, (t, rng)) in trajectories.iter_mut().enumerate() {
                    *rng = trajectory_rng(seed, i);
                    t.reset(initial, rng)?;
                }
            }
        }
        self.strength = strength;
        self.drift = drift;
        Ok(Some(strength))
    }

    fn apply(&mut self, control: usize, duration: f64) -> Result<()> {
        match &mut self.physics {
            Physics::Closed { state, props } => {
                let k = props.len();
                props[control % k].apply(duration, state)?;
            }
            Physics::Open { rho, props } => {
                let k = props.len();
                props[control % k].apply(duration, rho)?;
            }
            Physics::Trajectories {
                trajectories,
                props,
            } => {
                let prop = &props[control % props.len()];
                // Each trajectory has its own generator: the same numbers on any thread
                // count.
                trajectories
                    .par_iter_mut()
                    .try_for_each(|(t, rng)| prop.apply(duration, t, rng))?;
            }
        }
        Ok(())
    }

    fn measure(
        &mut self,
        observables: &[PauliString],
        _shots: Option<u64>,
        out: &mut [f64],
    ) -> Result<Readout> {
        match &self.physics {
            Physics::Closed { state, .. } => qsim::expectations(observables, state, out)?,
            Physics::Open { rho, .. } => rho.expectations(observables, out)?,
            Physics::Trajectories { trajectories, .. } => {
                out.fill(0.0);
                let mut one = vec![0.0; out.len()];
                for (t, _) in trajectories {
                    qsim::expectations(observables, t.state(), &mut one)?;
                    for (o, v) in out.iter_mut().zip(&one) {
                        *o += v;
                    }
                }
                let m = trajectories.len() as f64;
                out.iter_mut().for_each(|o| *o /= m);
            }
        }
        Ok(Readout::Exact)
    }

    fn privileged(
        &mut self,
        target: Option<&StateVector>,
        cost: Option<(&Hamiltonian, SpectrumBounds)>,
    ) -> Result<Privileged> {
        let (fidelity, energy, purity) = match &self.physics {
            Physics::Trajectories { trajectories, .. } => {
                return trajectory_privileged(trajectories, target, cost);
            }
            Physics::Closed { state, .. } => (
                target.map(|t| qsim::fidelity(state, t)).transpose()?,
                cost.map(|(h, _)| h.expectation(state)).transpose()?,
                None,
            ),
            Physics::Open { rho, .. } => (
                target.map(|t| rho.fidelity(t)).transpose()?,
                cost.map(|(h, _)| h.expectation_mixed(rho)).transpose()?,
                Some(rho.purity()),
            ),
        };
        let approximation_ratio = energy
            .zip(cost)
            .map(|(e, (_, bounds))| qsim::approximation_ratio(e, bounds));
        Ok(Privileged {
            fidelity,
            energy,
            approximation_ratio,
            purity,
            standard_errors: None,
        })
    }

    fn trajectory_expectations(
        &mut self,
        observables: &[PauliString],
    ) -> Result<Option<Vec<Vec<f64>>>> {
        let Physics::Trajectories { trajectories, .. } = &self.physics else {
            return Ok(None);
        };
        let rows = trajectories
            .iter()
            .map(|(t, _)| {
                let mut row = vec![0.0; observables.len()];
                qsim::expectations(observables, t.state(), &mut row).map(|()| row)
            })
            .collect::<qsim::Result<_>>()?;
        Ok(Some(rows))
    }
}

/// The mean of `f` over the trajectories' states and its standard error (`None` for one
/// trajectory).
fn mean_of(
    trajectories: &[(Trajectory, ChaCha8Rng)],
    f: impl Fn(&StateVector) -> qsim::Result<f64>,
) -> Result<(f64, Option<f64>)> {
    let values = trajectories
        .iter()
        .map(|(t, _)| f(t.state()))
        .collect::<qsim::Result<Vec<f64>>>()?;
    let m = values.len() as f64;
    let mean = values.iter().sum::<f64>() / m;
    let se = (values.len() > 1).then(|| {
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (m - 1.0);
        (var / m).sqrt()
    });
    Ok((mean, se))
}

/// The privileged metrics of a mixture of trajectories: means with their standard errors,
/// and the mixture's purity.
fn trajectory_privileged(
    trajectories: &[(Trajectory, ChaCha8Rng)],
    target: Option<&StateVector>,
    cost: Option<(&Hamiltonian, SpectrumBounds)>,
) -> Result<Privileged> {
    let fidelity = target
        .map(|t| mean_of(trajectories, |s| qsim::fidelity(s, t)))
        .transpose()?;
    let energy = cost
        .map(|(h, _)| mean_of(trajectories, |s| h.expectation(s)))
        .transpose()?;
    // R is affine in E: its standard error is E's over the spectrum's width.
    let ratio = energy.zip(cost).map(|((e, se), (_, bounds))| {
        (
            qsim::approximation_ratio(e, bounds),
            se.zip(Some(bounds.max - bounds.min).filter(|w| *w > 0.0))
                .map(|(s, width)| s / width),
        )
    });
    Ok(Privileged {
        fidelity: fidelity.map(|f| f.0),
        energy: energy.map(|e| e.0),
        approximation_ratio: ratio.map(|r| r.0),
        purity: Some(trajectory_purity(trajectories)?),
        standard_errors: Some(crate::StandardErrors {
            fidelity: fidelity.and_then(|f| f.1),
            energy: energy.and_then(|e| e.1),
            approximation_ratio: ratio.and_then(|r| r.1),
        }),
    })
}

/// `Tr(rho^2)` of `rho = (1/M) sum_i |psi_i><psi_i|`: `(1/M^2) sum_ij |<psi_i|psi_j>|^2`.
fn trajectory_purity(trajectories: &[(Trajectory, ChaCha8Rng)]) -> Result<f64> {
    let m = trajectories.len();
    let mut sum = 0.0;
    for i in 0..m {
        sum += 1.0;
        for j in i + 1..m {
            let overlap = trajectories[i].0.state().inner(trajectories[j].0.state())?;
            sum += 2.0 * overlap.norm_sqr();
        }
    }
    Ok(sum / (m * m) as f64)
}

/// A boxed backend is a backend: lets one environment type hold the simulator or a device
/// chosen at run time.
impl<B: Backend + ?Sized> Backend for Box<B> {
    fn info(&self) -> &BackendInfo {
        (**self).info()
    }

    fn start_episode(&mut self, seed: u64, initial: &StateVector) -> Result<Option<f64>> {
        (**self).start_episode(seed, initial)
    }

    fn apply(&mut self, control: usize, duration: f64) -> Result<()> {
        (**self).apply(control, duration)
    }

    fn measure(
        &mut self,
        observables: &[PauliString],
        shots: Option<u64>,
        out: &mut [f64],
    ) -> Result<Readout> {
        (**self).measure(observables, shots, out)
    }

    fn privileged(
        &mut self,
        target: Option<&StateVector>,
        cost: Option<(&Hamiltonian, SpectrumBounds)>,
    ) -> Result<Privileged> {
        (**self).privileged(target, cost)
    }

    fn trajectory_expectations(
        &mut self,
        observables: &[PauliString],
    ) -> Result<Option<Vec<Vec<f64>>>> {
        (**self).trajectory_expectations(observables)
    }
}
