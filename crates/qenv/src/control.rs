//! The control environment of eq. 1 and 7.

use qsim::{
    C64, Decoherence, DensityMatrix, Hamiltonian, LindbladPropagator, Propagator, PropagatorKind,
    StateVector,
};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use crate::env::{Env, EnvSpec, Privileged, Step, StepInfo};
use crate::observation::{Measurement, StateRef};
use crate::params::{BoundsPolicy, EnvConfig, Perturbations, StateSource, draw_perturbations};
use crate::reward::RewardInput;
use crate::{QenvError, Result};

/// ChaCha stream of the perturbation `H~_0, H~_1`.
pub(crate) const STREAM_PERTURBATION: u64 = 0;
/// ChaCha stream of random initial and target states.
pub(crate) const STREAM_STATES: u64 = 1;
/// ChaCha stream of observation noise (masked entries, shots).
pub(crate) const STREAM_OBSERVATION: u64 = 2;

/// A generator for one purpose of one episode. Separate streams keep the purposes
/// independent: the same seed gives the same initial state whatever `d` or the estimator.
pub(crate) fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    NotReset,
    Running,
    Ended,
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
}

/// The true state, pure or mixed, for the observation model.
fn state_ref(physics: &Physics) -> StateRef<'_> {
    match physics {
        Physics::Closed { state, .. } => StateRef::Pure(state),
        Physics::Open { rho, .. } => StateRef::Mixed(rho),
    }
}

/// One propagator per control, unitary or with decoherence, for the given Hamiltonians.
fn physics_for(
    hamiltonians: &[Hamiltonian],
    decoherence: Option<&Decoherence>,
    state: &StateVector,
) -> Result<Physics> {
    Ok(match decoherence {
        None => Physics::Closed {
            state: state.clone(),
            props: nominal_propagators(hamiltonians)?,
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

/// The Hamiltonians `H_k + d H~_k` of one perturbation draw.
fn perturbed(
    controls: &[Hamiltonian],
    delta: f64,
    perturbations: &Perturbations,
) -> Result<Vec<Hamiltonian>> {
    controls
        .iter()
        .zip(perturbations)
        .map(|(h, p)| Ok(h.perturbed(delta, p)?))
        .collect()
}

/// One propagator per control.
fn nominal_propagators(controls: &[Hamiltonian]) -> Result<Vec<Propagator>> {
    controls.iter().map(|h| Ok(Propagator::new(h)?)).collect()
}

/// The paper's control environment, for any number of controls.
///
/// Step `t = 1, ..., T` applies `|psi_t> = exp(-i a_t (H_k + d H~_k)) |psi_{t-1}>` with
/// `k = (t - 1) mod K` (eq. 7 for the paper's `K = 2`, `T = 2p`: `H0` at odd `t`, `H1` at
/// even `t`), then measures the new state and computes the reward from observations only.
/// Observations follow Algorithm 1's indexing: `reset` returns `o_1` (the initial state),
/// step `t` returns `o_{t+1}`. The episode terminates at `t = T` (`terminated = true` on
/// the last step: the paper's done flag `f_t = 1`).
///
/// Action: one duration `a_t` in `[action_low, action_high]` (`[-5, 5]` in the presets);
/// out-of-range values are clipped or rejected by the [`BoundsPolicy`]; NaN and infinite
/// values are always rejected.
///
/// Randomness: `reset(seed)` seeds three independent ChaCha8 streams: the perturbation,
/// random initial/target states, and observation noise.
pub struct ControlEnv {
    config: EnvConfig,
    physics: Physics,
    /// True when the propagators are redrawn at every reset (fresh perturbation, `d > 0`).
    fresh: bool,
    /// The perturbation strength of the current trajectory.
    strength: f64,
    target: Option<StateVector>,
    target_obs: Vec<f64>,
    t: usize,
    phase: Phase,
    obs_rng: ChaCha8Rng,
    current: Measurement,
    before: Measurement,
    after: Measurement,
    shots_total: u64,
    shots_episode: u64,
    /// The duration the last step applied (offset and scale included).
    applied: [f64; 1],
}

impl std::fmt::Debug for ControlEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ControlEnv")
            .field("n_qubits", &self.config.n_qubits())
            .field("t", &self.t)
            .field("phase", &self.phase)
            .field("shots_total", &self.shots_total)
            .finish_non_exhaustive()
    }
}

fn draw_state(source: &StateSource, n: usize, rng: &mut ChaCha8Rng) -> Result<StateVector> {
    Ok(match source {
        StateSource::Fixed { state } => state.clone(),
        StateSource::Haar => StateVector::haar_random(n, rng)?,
        StateSource::RandomReal => {
            // Product of independent eq. 10-11 qubits; qubit 1 is the most significant bit,
            // so each new qubit is the rightmost tensor factor.
            let mut amps = vec![C64::new(1.0, 0.0)];
            for _ in 0..n {
                let q = StateVector::random_real_qubit(rng);
                let a = q.amplitudes();
                amps = amps.iter().flat_map(|x| [x * a[0], x * a[1]]).collect();
            }
            StateVector::from_amplitudes_normalized(amps)?
        }
    })
}

impl ControlEnv {
    /// An environment for a checked configuration. Builds the propagators that do not
    /// change between trajectories (nominal ones at `d = 0`, qsim's fast paths where the
    /// Hamiltonian allows; perturbed ones for a fixed perturbation).
    pub fn new(config: EnvConfig) -> Result<Self> {
        let delta = config.params.delta;
        let n = config.n_qubits();
        let state = match &config.initial {
            StateSource::Fixed { state } => state.clone(),
            _ => StateVector::zero(n)?,
        };
        let hamiltonians = match (&config.fixed_perturbation, delta > 0.0) {
            (Some(fixed), true) => perturbed(&config.controls, delta, fixed)?,
            // d = 0: skip the perturbation. Fresh d > 0: placeholder until reset.
            _ => config.controls.clone(),
        };
        let physics = physics_for(&hamiltonians, config.decoherence.as_ref(), &state)?;
        let fresh = delta > 0.0 && config.fixed_perturbation.is_none();
        let m = config.observation.len();
        Ok(Self {
            physics,
            fresh,
            strength: delta,
            target: None,
            target_obs: Vec::new(),
            t: 0,
            phase: Phase::NotReset,
            obs_rng: stream_rng(0, STREAM_OBSERVATION),
            current: Measurement {
                values: vec![0.0; m],
                real: vec![false; m],
            },
            before: Measurement::default(),
            after: Measurement::default(),
            shots_total: 0,
            shots_episode: 0,
            applied: [0.0],
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// **Privileged:** the true state `|psi_t>` of a closed system (`None` with
    /// decoherence: see [`ControlEnv::density`]). For evaluation, logging and tests only.
    pub fn state(&self) -> Option<&StateVector> {
        match &self.physics {
            Physics::Closed { state, .. } => Some(state),
            Physics::Open { .. } => None,
        }
    }

    /// **Privileged:** the true density matrix `rho_t` of a system with decoherence
    /// (`None` for a closed system: see [`ControlEnv::state`]).
    pub fn density(&self) -> Option<&DensityMatrix> {
        match &self.physics {
            Physics::Open { rho, .. } => Some(rho),
            Physics::Closed { .. } => None,
        }
    }

    /// **Privileged:** the target state of the current trajectory, if the task has one.
    pub fn target(&self) -> Option<&StateVector> {
        self.target.as_ref()
    }

    /// Exact target coordinates `o*` of the current trajectory (empty without a target).
    /// Known to the experimenter, so not privileged: rewards and goal conditioning use it.
    pub fn target_observation(&self) -> &[f64] {
        &self.target_obs
    }

    /// The latest measurement (what the last observation showed, before the `f32` cast).
    pub fn last_measurement(&self) -> &Measurement {
        &self.current
    }

    /// Steps taken in the current episode.
    pub fn t(&self) -> usize {
        self.t
    }

    /// True once the episode has terminated (until the next reset).
    pub fn is_done(&self) -> bool {
        self.phase == Phase::Ended
    }

    /// Shots spent in the current episode, the first observation included.
    pub fn shots_episode(&self) -> u64 {
        self.shots_episode
    }

    /// The propagator kind in use for each control (at `d = 0`, qsim's fast paths where
    /// possible); empty with decoherence, whose steps are Lindblad propagators.
    pub fn propagator_kinds(&self) -> Vec<PropagatorKind> {
        match &self.physics {
            Physics::Closed { props, .. } => props.iter().map(Propagator::kind).collect(),
            Physics::Open { .. } => Vec::new(),
        }
    }

    /// **Privileged:** the perturbation strength `d` of the current trajectory: `delta`,
    /// or the strength drawn at the last reset when [`crate::EnvParams::delta_low`] sets a
    /// spread. For evaluation, logging and tests only.
    pub fn strength(&self) -> f64 {
        self.strength
    }

    /// Privileged metrics of the current true state: fidelity to the target (state
    /// transfer) or `<H0>` and the approximation ratio (QAOA). Evaluation and logging only.
    pub fn privileged(&self) -> Privileged {
        if self.phase == Phase::NotReset {
            return Privileged::default();
        }
        // Dimensions agree by construction, so these qsim calls cannot fail; `ok()` keeps
        // the library panic-free regardless.
        let fidelity = self.target.as_ref().and_then(|t| match &self.physics {
            Physics::Closed { state, .. } => qsim::fidelity(state, t).ok(),
            Physics::Open { rho, .. } => rho.fidelity(t).ok(),
        });
        let (energy, approximation_ratio) = match self.config.energy_bounds {
            Some(bounds) => {
                let e = self.config.cost.as_ref().and_then(|h| match &self.physics {
                    Physics::Closed { state, .. } => h.expectation(state).ok(),
                    Physics::Open { rho, .. } => h.expectation_mixed(rho).ok(),
                });
                (e, e.map(|e| qsim::approximation_ratio(e, bounds)))
            }
            None => (None, None),
        };
        let purity = match &self.physics {
            Physics::Closed { .. } => None,
            Physics::Open { rho, .. } => Some(rho.purity()),
        };
        Privileged {
            fidelity,
            energy,
            approximation_ratio,
            purity,
        }
    }

    /// Measurement shots spent since the environment was created.
    pub fn shots_total(&self) -> u64 {
        self.shots_total
    }

    /// Validate an action without touching the environment; returns the duration to apply.
    pub(crate) fn validate(&self, action: &[f64]) -> Result<f64> {
        match self.phase {
            Phase::NotReset => return Err(QenvError::NotReset),
            Phase::Ended => return Err(QenvError::EpisodeEnded { t: self.t }),
            Phase::Running => {}
        }
        if action.len() != 1 {
            return Err(QenvError::ActionLength {
                expected: 1,
                found: action.len(),
            });
        }
        let a = action[0];
        if !a.is_finite() {
            return Err(QenvError::NonFiniteAction { index: 0, value: a });
        }
        let (low, high) = (
            self.config.params.action_low,
            self.config.params.action_high,
        );
        if a < low || a > high {
            return match self.config.params.bounds_policy {
                BoundsPolicy::Clip => Ok(a.clamp(low, high)),
                BoundsPolicy::Error => Err(QenvError::ActionOutOfBounds {
                    value: a,
                    low,
                    high,
                }),
            };
        }
        Ok(a)
    }

    /// Apply a validated duration.
    pub(crate) fn step_validated(&mut self, a: f64) -> Result<Step> {
        let horizon = self.config.spec.horizon;
        let t_next = self.t + 1;
        let last = t_next == horizon;
        let model = &self.config.observation;
        let full = last && model.final_measurement().full_after();
        let mut shots: u64 = 0;
        if last && model.final_measurement().full_before() && model.n_real() < model.len() {
            // The last reward uses every coordinate of o_t too: measure them now.
            shots = model.measure(
                state_ref(&self.physics),
                true,
                &mut self.obs_rng,
                &mut self.before,
            )?;
        } else {
            self.before.clone_from(&self.current);
        }
        let duration = self.config.params.applied_duration(self.t, a);
        match &mut self.physics {
            Physics::Closed { state, props } => {
                let k = props.len();
                props[self.t % k].apply(duration, state)?;
            }
            Physics::Open { rho, props } => {
                let k = props.len();
                props[self.t % k].apply(duration, rho)?;
            }
        }
        self.applied = [duration];
        let model = &self.config.observation;
        shots = shots.saturating_add(model.measure(
            state_ref(&self.physics),
            full,
            &mut self.obs_rng,
            &mut self.after,
        )?);
        let reward = self.config.reward.reward(&RewardInput {
            before: &self.before,
            after: &self.after,
            target: &self.target_obs,
            t: t_next,
            horizon,
        });
        std::mem::swap(&mut self.current, &mut self.after);
        self.t = t_next;
        if last {
            self.phase = Phase::Ended;
        }
        // Counters saturate rather than overflow (u64 shots are user input).
        self.shots_episode = self.shots_episode.saturating_add(shots);
        self.shots_total = self.shots_total.saturating_add(shots);
        Ok(Step {
            observation: model.observation(&self.current, &self.target_obs),
            reward,
            terminated: last,
            truncated: false,
            info: StepInfo {
                t: t_next,
                shots_this_step: shots,
                shots_episode: self.shots_episode,
                privileged: self.privileged(),
            },
        })
    }
}

impl Env for ControlEnv {
    type Info = StepInfo;
    type Error = QenvError;

    fn spec(&self) -> &EnvSpec {
        &self.config.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        let config = &self.config;
        let n = config.n_qubits();
        // Everything is computed into locals first, so an error leaves `self` unchanged.
        let mut strength = config.params.delta;
        let hamiltonians = if self.fresh {
            let mut rng = stream_rng(seed, STREAM_PERTURBATION);
            let dim = config.controls[0].dim();
            let drawn = draw_perturbations(dim, config.controls.len(), &mut rng)?;
            // Drawn after the perturbations, so a seed's perturbations do not depend on the
            // spread.
            if let Some(low) = config.params.delta_low {
                let u = rng.random::<f64>();
                // Power 1 keeps `u` itself: a uniform spread's draws stay bit for bit.
                let power = config.params.delta_power;
                let x = if power == 1.0 {
                    u
                } else {
                    u.powf(power.recip())
                };
                strength = low + (config.params.delta - low) * x;
            }
            Some(perturbed(&config.controls, strength, &drawn)?)
        } else {
            None
        };
        let mut rng = stream_rng(seed, STREAM_STATES);
        let state = draw_state(&config.initial, n, &mut rng)?;
        let target = match &config.target {
            Some(source) => Some(draw_state(source, n, &mut rng)?),
            None => None,
        };
        let mut target_obs = Vec::new();
        if let Some(target) = &target {
            target_obs.resize(config.observation.len(), 0.0);
            config.observation.exact(target, &mut target_obs)?;
        }
        let mut obs_rng = stream_rng(seed, STREAM_OBSERVATION);
        let mut current = Measurement::default();
        let physics = match hamiltonians {
            Some(hs) => Some(physics_for(&hs, config.decoherence.as_ref(), &state)?),
            None => None,
        };
        let rho = match (&physics, &self.physics) {
            (Some(_), _) | (None, Physics::Closed { .. }) => None,
            (None, Physics::Open { .. }) => Some(DensityMatrix::from_pure(&state)?),
        };
        let state_ref = match (&physics, &rho) {
            (Some(Physics::Open { rho, .. }), _) | (None, Some(rho)) => StateRef::Mixed(rho),
            _ => StateRef::Pure(&state),
        };
        let shots = config
            .observation
            .measure(state_ref, false, &mut obs_rng, &mut current)?;
        let observation = config.observation.observation(&current, &target_obs);
        // Nothing can fail from here on: commit.
        match (physics, rho, &mut self.physics) {
            (Some(p), _, slot) => *slot = p,
            (None, Some(r), Physics::Open { rho, .. }) => *rho = r,
            (None, _, Physics::Closed { state: s, .. }) => *s = state,
            (None, None, Physics::Open { .. }) => {}
        }
        self.strength = strength;
        self.target = target;
        self.target_obs = target_obs;
        self.obs_rng = obs_rng;
        self.current = current;
        self.t = 0;
        self.phase = Phase::Running;
        self.shots_episode = shots;
        self.shots_total = self.shots_total.saturating_add(shots);
        Ok(observation)
    }

    fn step(&mut self, action: &[f64]) -> Result<Step> {
        let a = self.validate(action)?;
        self.step_validated(a)
    }

    fn metric(&self) -> Option<f64> {
        self.privileged().headline()
    }

    fn samples_used(&self) -> u64 {
        self.shots_total
    }

    fn applied_action(&self) -> Option<&[f64]> {
        (self.t > 0).then_some(self.applied.as_slice())
    }
}

#[cfg(test)]
#[path = "control_tests.rs"]
mod tests;
