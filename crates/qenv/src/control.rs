//! The control environment of eq. 1 and 7.

use qsim::{C64, DensityMatrix, PropagatorKind, StateVector};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use crate::backend::{Backend, QsimBackend};
use crate::env::{Env, EnvSpec, Privileged, Step, StepInfo};
use crate::observation::{MeasureCost, Measurement};
use crate::params::{BoundsPolicy, EnvConfig, StateSource};
use crate::reward::RewardInput;
use crate::{BackendErrorKind, QenvError, Result};

/// ChaCha stream of the perturbation `H~_0, H~_1`.
pub(crate) const STREAM_PERTURBATION: u64 = 0;
/// ChaCha stream of random initial and target states.
pub(crate) const STREAM_STATES: u64 = 1;
/// ChaCha stream of observation noise (masked entries, shots).
pub(crate) const STREAM_OBSERVATION: u64 = 2;
/// ChaCha stream of the model mismatch's spreads and drift steps.
pub(crate) const STREAM_MISMATCH: u64 = 3;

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
/// Randomness: `reset(seed)` seeds three independent ChaCha8 streams: the perturbation
/// (drawn by the backend), random initial/target states, and observation noise.
///
/// The physics goes through a [`Backend`]: [`QsimBackend`], the in-process simulator, by
/// default; [`ControlEnv::with_backend`] puts another one (a device) behind the same
/// observations and rewards.
pub struct ControlEnv<B: Backend = QsimBackend> {
    config: EnvConfig,
    backend: B,
    /// The perturbation strength of the current trajectory, when the backend knows it.
    strength: Option<f64>,
    /// The privileged metrics after the last reset or step.
    privileged: Privileged,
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
    circuits_total: u64,
    circuits_episode: u64,
    /// The duration the last step applied (offset and scale included).
    applied: [f64; 1],
}

impl<B: Backend> std::fmt::Debug for ControlEnv<B> {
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
    /// An environment for a checked configuration, on the in-process simulator
    /// ([`QsimBackend::new`]).
    pub fn new(config: EnvConfig) -> Result<Self> {
        let backend = QsimBackend::new(&config)?;
        ControlEnv::with_backend(config, backend)
    }

    /// **Privileged:** the true state `|psi_t>` of a closed system (`None` with
    /// decoherence: see [`ControlEnv::density`]). For evaluation, logging and tests only.
    pub fn state(&self) -> Option<&StateVector> {
        self.backend.state()
    }

    /// **Privileged:** the true density matrix `rho_t` of a system with decoherence
    /// (`None` for a closed system: see [`ControlEnv::state`]).
    pub fn density(&self) -> Option<&DensityMatrix> {
        self.backend.density()
    }

    /// The propagator kind in use for each control (at `d = 0`, qsim's fast paths where
    /// possible); empty with decoherence, whose steps are Lindblad propagators.
    pub fn propagator_kinds(&self) -> Vec<PropagatorKind> {
        self.backend.propagator_kinds()
    }

    /// **Privileged:** the perturbation strength `d` of the current trajectory: `delta`,
    /// or the strength drawn at the last reset when [`crate::EnvParams::delta_low`] sets a
    /// spread. For evaluation, logging and tests only.
    pub fn strength(&self) -> f64 {
        self.backend.strength()
    }
}

impl<B: Backend> ControlEnv<B> {
    /// An environment for a checked configuration with `backend` behind it, whose qubit
    /// and control counts must be the configuration's.
    ///
    /// # Errors
    /// [`QenvError::Backend`] naming the backend and what does not match.
    pub fn with_backend(config: EnvConfig, backend: B) -> Result<Self> {
        let info = backend.info();
        let mismatch = |what: &str, env: usize, dev: usize| {
            Err(QenvError::Backend {
                backend: info.name.clone(),
                kind: BackendErrorKind::Mismatch,
                message: format!("it has {dev} {what}, the problem {env}"),
            })
        };
        if info.n_qubits != config.n_qubits() {
            return mismatch("qubits", config.n_qubits(), info.n_qubits);
        }
        if info.n_controls != config.controls.len() {
            return mismatch("controls", config.controls.len(), info.n_controls);
        }
        if !info.exact && config.observation.estimator() == crate::Estimator::Exact {
            return Err(QenvError::Backend {
                backend: info.name.clone(),
                kind: BackendErrorKind::Mismatch,
                message: "it estimates observables from shots only: set a finite number of shots"
                    .to_owned(),
            });
        }
        let unmeasurable = info.observables.as_ref().and_then(|measurable| {
            config
                .observation
                .strings()
                .iter()
                .find(|p| !measurable.contains(p))
        });
        if let Some(p) = unmeasurable {
            return Err(QenvError::Backend {
                backend: info.name.clone(),
                kind: BackendErrorKind::Mismatch,
                message: format!("it cannot measure the observable {p}"),
            });
        }
        let m = config.observation.len();
        Ok(Self {
            backend,
            strength: Some(config.params.delta),
            privileged: Privileged::default(),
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
            circuits_total: 0,
            circuits_episode: 0,
            applied: [0.0],
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    /// The backend.
    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// The perturbation strength of the current trajectory, when the backend reports it.
    pub fn episode_strength(&self) -> Option<f64> {
        self.strength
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

    /// Privileged metrics of the current true state: fidelity to the target (state
    /// transfer) or `<H0>` and the approximation ratio (QAOA), and the purity with
    /// decoherence, as the backend reports them (all `None` from a backend that does not
    /// know them). Evaluation and logging only.
    pub fn privileged(&self) -> Privileged {
        self.privileged.clone()
    }

    /// The privileged metrics from the backend, if it reports them.
    fn fetch_privileged(&mut self) -> Result<Privileged> {
        if !self.backend.info().privileged {
            return Ok(Privileged::default());
        }
        let cost = match (&self.config.cost, self.config.energy_bounds) {
            (Some(h), Some(b)) => Some((h, b)),
            _ => None,
        };
        self.backend.privileged(self.target.as_ref(), cost)
    }

    /// Measurement shots spent since the environment was created.
    pub fn shots_total(&self) -> u64 {
        self.shots_total
    }

    /// Circuits run in the current episode: state preparations, each followed by the
    /// replay of the steps so far and a measurement (one per estimated observable on the
    /// in-process simulator with shots; what a device reports otherwise; 0 for exact
    /// observations).
    pub fn circuits_episode(&self) -> u64 {
        self.circuits_episode
    }

    /// Circuits run since the environment was created.
    pub fn circuits_total(&self) -> u64 {
        self.circuits_total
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
        let mut cost = MeasureCost::default();
        if last && model.final_measurement().full_before() && model.n_real() < model.len() {
            // The last reward uses every coordinate of o_t too: measure them now.
            cost = model.measure(&mut self.backend, true, &mut self.obs_rng, &mut self.before)?;
        } else {
            self.before.clone_from(&self.current);
        }
        let duration = self.config.params.applied_duration(self.t, a);
        let k = self.config.controls.len();
        self.backend.apply(self.t % k, duration)?;
        self.applied = [duration];
        let model = &self.config.observation;
        cost = cost.plus(model.measure(
            &mut self.backend,
            full,
            &mut self.obs_rng,
            &mut self.after,
        )?);
        let shots = cost.shots;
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
        self.circuits_episode = self.circuits_episode.saturating_add(cost.circuits);
        self.circuits_total = self.circuits_total.saturating_add(cost.circuits);
        self.privileged = self.fetch_privileged()?;
        let model = &self.config.observation;
        Ok(Step {
            observation: model.observation(&self.current, &self.target_obs),
            reward,
            terminated: last,
            truncated: false,
            info: StepInfo {
                t: t_next,
                shots_this_step: shots,
                shots_episode: self.shots_episode,
                circuits_this_step: cost.circuits,
                circuits_episode: self.circuits_episode,
                privileged: self.privileged.clone(),
            },
        })
    }
}

impl<B: Backend> Env for ControlEnv<B> {
    type Info = StepInfo;
    type Error = QenvError;

    fn spec(&self) -> &EnvSpec {
        &self.config.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>> {
        let config = &self.config;
        let n = config.n_qubits();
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
        let strength = self.backend.start_episode(seed, &state)?;
        let cost =
            config
                .observation
                .measure(&mut self.backend, false, &mut obs_rng, &mut current)?;
        let observation = config.observation.observation(&current, &target_obs);
        self.strength = strength;
        self.target = target;
        self.target_obs = target_obs;
        self.obs_rng = obs_rng;
        self.current = current;
        self.t = 0;
        self.phase = Phase::Running;
        self.shots_episode = cost.shots;
        self.shots_total = self.shots_total.saturating_add(cost.shots);
        self.circuits_episode = cost.circuits;
        self.circuits_total = self.circuits_total.saturating_add(cost.circuits);
        self.privileged = self.fetch_privileged()?;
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
