//! The training loop, owned once: [`Trainer`] with its checked [`TrainerConfig`],
//! [`Observer`]s and the records it produces.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::agent::{ActMode, Agent, Persist, Transition, UpdateStats};
use crate::env::Env;
use crate::error::{BoxError, Result, RlError};
use crate::seed::trajectory_seed;
use crate::tensors::Tensors;

/// How the learning rates change over a run; the factor applied to the configured rates at
/// the start of trajectory `k` of `K`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// Factor 1 throughout.
    #[default]
    Constant,
    /// `1 - (1 - f) k / K`.
    Linear,
    /// `f + (1 - f) (1 + cos(pi k / K)) / 2`.
    Cosine,
}

impl LrSchedule {
    /// The factor at `progress = k / K` (clamped to `[0, 1]`) for final fraction `f`.
    pub fn factor(self, progress: f64, final_fraction: f64) -> f64 {
        let x = progress.clamp(0.0, 1.0);
        let f = final_fraction;
        match self {
            Self::Constant => 1.0,
            Self::Linear => 1.0 - (1.0 - f) * x,
            Self::Cosine => f + (1.0 - f) * 0.5 * (1.0 + (std::f64::consts::PI * x).cos()),
        }
    }
}

/// The largest [`TrainerParams::updates_per_step`] accepted: far beyond any useful replay
/// ratio, and small enough that the fractional update credit stays exact in `f64`.
pub const MAX_UPDATES_PER_STEP: f64 = 1e4;

/// Unchecked settings of the loop; [`TrainerParams::check`] gives a [`TrainerConfig`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainerParams {
    /// Number of training trajectories (episodes).
    pub trajectories: usize,
    /// Trajectories per epoch, for the per-epoch averages.
    pub epoch_trajectories: usize,
    /// Environment steps with uniformly random actions ([`ActMode::Random`]) before the
    /// policy acts.
    pub start_steps: usize,
    /// Environment steps before the first update.
    pub update_after: usize,
    /// Updates come in blocks every `update_every` environment steps.
    pub update_every: usize,
    /// Updates per environment step on average (a block is `update_every *
    /// updates_per_step` updates, the fraction carried over).
    pub updates_per_step: f64,
    /// Learning-rate schedule over the run.
    pub lr_schedule: LrSchedule,
    /// The fraction of the configured rates a `linear` or `cosine` schedule ends at, in
    /// `(0, 1]`.
    pub lr_final_fraction: f64,
}

impl Default for TrainerParams {
    /// LSTM-TD3's schedule: 10 000 random steps, updates after 1 000 steps, blocks of 50,
    /// one update per step; constant rates.
    fn default() -> Self {
        Self {
            trajectories: 1000,
            epoch_trajectories: 100,
            start_steps: 10_000,
            update_after: 1_000,
            update_every: 50,
            updates_per_step: 1.0,
            lr_schedule: LrSchedule::Constant,
            lr_final_fraction: 0.1,
        }
    }
}

impl TrainerParams {
    /// Checks every range; the error names the field.
    ///
    /// # Errors
    /// [`RlError::InvalidConfig`] for `trajectories` or `epoch_trajectories` or
    /// `update_every` of 0, `lr_final_fraction` outside `(0, 1]`, `updates_per_step`
    /// outside `(0, MAX_UPDATES_PER_STEP]`.
    pub fn check(&self) -> Result<TrainerConfig> {
        for (field, v) in [
            ("trajectories", self.trajectories),
            ("epoch_trajectories", self.epoch_trajectories),
            ("update_every", self.update_every),
        ] {
            if v == 0 {
                return Err(RlError::invalid(field, "must be > 0"));
            }
        }
        let f = self.lr_final_fraction;
        if !(f.is_finite() && f > 0.0 && f <= 1.0) {
            return Err(RlError::invalid(
                "lr_final_fraction",
                format!("{f}: expected a fraction in (0, 1]"),
            ));
        }
        let u = self.updates_per_step;
        if !(u.is_finite() && u > 0.0 && u <= MAX_UPDATES_PER_STEP) {
            return Err(RlError::invalid(
                "updates_per_step",
                format!("{u}: expected a number in (0, {MAX_UPDATES_PER_STEP}]"),
            ));
        }
        Ok(TrainerConfig {
            params: self.clone(),
        })
    }
}

/// Checked loop settings.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainerConfig {
    params: TrainerParams,
}

impl TrainerConfig {
    /// The settings.
    pub fn params(&self) -> &TrainerParams {
        &self.params
    }
}

/// What one finished training trajectory produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRecord {
    /// Zero-based index of the trajectory in the run.
    pub index: usize,
    /// Undiscounted sum of the rewards.
    #[serde(with = "crate::float")]
    pub return_: f64,
    /// The environment's evaluation-only metric at the end ([`Env::metric`]; NaN without one).
    #[serde(with = "crate::float")]
    pub metric: f64,
    /// The actions taken, in step order (all components of each step in turn).
    pub actions: Vec<f64>,
    /// Observation samples the trajectory consumed, its first observation included
    /// ([`Env::samples_used`]; measurement shots).
    pub shots: u64,
}

/// Per-epoch averages.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// One-based epoch number.
    pub epoch: usize,
    /// Trajectories completed so far.
    pub trajectories: usize,
    /// Mean metric over this epoch's trajectories.
    #[serde(with = "crate::float")]
    pub mean_metric: f64,
    /// Standard deviation of the metric within the epoch.
    #[serde(with = "crate::float")]
    pub std_metric: f64,
    /// Mean return over this epoch's trajectories.
    #[serde(with = "crate::float")]
    pub mean_return: f64,
    /// Running mean of the metric over all trajectories so far.
    #[serde(with = "crate::float")]
    pub running_mean_metric: f64,
    /// Agent updates so far.
    pub updates: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Mean loss ([`UpdateStats::loss`]) of the updates in this epoch; NaN (JSON `null`) when
    /// none ran.
    #[serde(with = "crate::float")]
    pub mean_critic_loss: f64,
    /// Observation samples consumed so far.
    pub shots: u64,
    /// Wall-clock seconds of training so far (summed over resumed sessions).
    #[serde(with = "crate::float")]
    pub wall_s: f64,
}

/// One environment step of a training trajectory.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepEvent<'a> {
    /// Zero-based index of the trajectory.
    pub trajectory: usize,
    /// One-based step within the trajectory.
    pub t: usize,
    /// The action taken.
    pub action: &'a [f32],
    /// The reward received.
    pub reward: f64,
    /// The observation after the step.
    pub observation: &'a [f32],
}

/// Receives the events of a training run. Every method has a no-op default, so an
/// observer implements only what it needs; returning an error stops the run with
/// [`RlError::Observer`]. Logs, progress bars and files live here, never in the loop.
pub trait Observer {
    /// After each environment step.
    fn on_step(&mut self, _event: &StepEvent<'_>) -> Result<(), BoxError> {
        Ok(())
    }
    /// After each trajectory.
    fn on_trajectory(&mut self, _record: &TrajectoryRecord) -> Result<(), BoxError> {
        Ok(())
    }
    /// After each completed epoch.
    fn on_epoch(&mut self, _record: &EpochRecord) -> Result<(), BoxError> {
        Ok(())
    }
    /// After each agent update.
    fn on_update(&mut self, _stats: &UpdateStats) -> Result<(), BoxError> {
        Ok(())
    }
}

/// Where a run's training wall went, in seconds summed over resumed sessions: the phases of
/// the loop, timed around each call. What is left of [`TrainState::wall_s`] is the loop's
/// own bookkeeping (seeds, learning-rate schedule, epoch means).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct WallBreakdown {
    /// Choosing actions ([`Agent::act`]).
    #[serde(with = "crate::float")]
    pub act_s: f64,
    /// Resetting and stepping the environment ([`Env::reset`], [`Env::step`]).
    #[serde(with = "crate::float")]
    pub env_s: f64,
    /// Storing transitions and advancing the episode memory ([`Agent::record`],
    /// [`Policy::remember`](crate::Policy::remember)).
    #[serde(with = "crate::float")]
    pub record_s: f64,
    /// Learning ([`Agent::update`]).
    #[serde(with = "crate::float")]
    pub update_s: f64,
    /// The observers (logs, progress, per-epoch files).
    #[serde(with = "crate::float")]
    pub observers_s: f64,
}

/// The resumable state of a [`Trainer`] apart from the agent.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Trajectories completed.
    pub trajectories_done: usize,
    /// Environment steps taken.
    pub env_steps: u64,
    /// Sum of the metric over all trajectories (for the running mean).
    #[serde(with = "crate::float")]
    pub metric_sum: f64,
    /// Metrics of the trajectories of the current, unfinished epoch.
    #[serde(with = "crate::float::vec")]
    pub epoch_metrics: Vec<f64>,
    /// Returns of the trajectories of the current, unfinished epoch.
    #[serde(with = "crate::float::vec")]
    pub epoch_returns: Vec<f64>,
    /// Losses of the current epoch's updates, summed.
    #[serde(with = "crate::float")]
    pub epoch_loss_sum: f64,
    /// Number of updates in the current epoch.
    pub epoch_updates: u64,
    /// Fractional update credit carried between update blocks.
    pub update_credit: f64,
    /// Observation samples consumed.
    pub shots: u64,
    /// Wall-clock seconds spent training, summed over sessions.
    #[serde(with = "crate::float")]
    pub wall_s: f64,
    /// Completed epochs, in order.
    pub epochs: Vec<EpochRecord>,
    /// Where the training wall went (absent in checkpoints of older versions: zeros).
    #[serde(default)]
    pub time: WallBreakdown,
}

/// The metadata key of the trainer's state in a checkpoint ([`Trainer::checkpoint`]).
pub const STATE_KEY: &str = "trainer.state";
/// The prefix of the agent's tensors and metadata in a checkpoint.
pub const AGENT_PREFIX: &str = "agent.";

/// Owns one training run: environment, agent and counters.
///
/// Trajectory `k` is reset with [`trajectory_seed`]`(run_seed, k)`. Each step: act
/// ([`ActMode::Random`] for the first `start_steps` environment steps, then
/// [`ActMode::Explore`]), step the environment, [`Agent::record`] the transition,
/// [`Policy::remember`](crate::Policy::remember) the pair, tell the observers, and every `update_every` steps after
/// `update_after` run `update_every * updates_per_step` updates (the fraction carried over).
/// A learning-rate schedule rescales the agent's rates at the start of each trajectory, as
/// a function of its index only, so a resumed run gets the same rates.
pub struct Trainer<E: Env, A: Agent> {
    env: E,
    agent: A,
    config: TrainerConfig,
    run_seed: u64,
    state: TrainState,
}

impl<E: Env, A: Agent> std::fmt::Debug for Trainer<E, A> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("config", &self.config)
            .field("run_seed", &self.run_seed)
            .field("trajectories_done", &self.state.trajectories_done)
            .finish_non_exhaustive()
    }
}

impl<E: Env, A: Agent> Trainer<E, A> {
    /// A fresh run.
    ///
    /// # Errors
    /// [`RlError::Mismatch`] when the agent's sizes are not the environment's.
    pub fn new(env: E, agent: A, config: TrainerConfig, run_seed: u64) -> Result<Self> {
        Self::from_parts(env, agent, config, run_seed, TrainState::default())
    }

    /// A run restored from its parts.
    ///
    /// # Errors
    /// As [`Trainer::new`].
    pub fn from_parts(
        env: E,
        agent: A,
        config: TrainerConfig,
        run_seed: u64,
        state: TrainState,
    ) -> Result<Self> {
        let spec = env.spec();
        for (what, expected, found) in [
            (
                "the agent's observation size",
                spec.obs_dim,
                agent.obs_dim(),
            ),
            ("the agent's action size", spec.act_dim, agent.act_dim()),
        ] {
            if expected != found {
                return Err(RlError::Mismatch {
                    what,
                    expected,
                    found,
                });
            }
        }
        Ok(Self {
            env,
            agent,
            config,
            run_seed,
            state,
        })
    }

    /// The agent, for evaluation or export.
    pub fn agent(&self) -> &A {
        &self.agent
    }

    /// The environment.
    pub fn env(&self) -> &E {
        &self.env
    }

    /// The loop settings.
    pub fn config(&self) -> &TrainerConfig {
        &self.config
    }

    /// The resumable counters.
    pub fn state(&self) -> &TrainState {
        &self.state
    }

    /// Whether all configured trajectories are done.
    pub fn is_finished(&self) -> bool {
        self.state.trajectories_done >= self.config.params.trajectories
    }

    /// Runs up to `max_trajectories` more trajectories (stopping at the configured total).
    ///
    /// # Errors
    /// The environment's, the agent's or an observer's error, wrapped.
    pub fn run(
        &mut self,
        max_trajectories: usize,
        observers: &mut [&mut dyn Observer],
    ) -> Result<()> {
        let start = Instant::now();
        let base_wall = self.state.wall_s;
        // `max_trajectories` may be usize::MAX ("to the end"): saturate instead of wrapping.
        let end = self
            .state
            .trajectories_done
            .saturating_add(max_trajectories)
            .min(self.config.params.trajectories);
        while self.state.trajectories_done < end {
            let record = self.run_trajectory(observers)?;
            self.state.wall_s = base_wall + start.elapsed().as_secs_f64();
            let t = Instant::now();
            for o in observers.iter_mut() {
                o.on_trajectory(&record).map_err(RlError::Observer)?;
            }
            self.state.time.observers_s += t.elapsed().as_secs_f64();
            self.finish_trajectory(&record, observers)?;
        }
        self.state.wall_s = base_wall + start.elapsed().as_secs_f64();
        Ok(())
    }

    fn run_trajectory(&mut self, observers: &mut [&mut dyn Observer]) -> Result<TrajectoryRecord> {
        let index = self.state.trajectories_done;
        self.apply_lr_schedule()?;
        // Counted from before the reset: the first observation costs samples too.
        let samples_before = self.env.samples_used();
        let t = Instant::now();
        let mut obs = self
            .env
            .reset(trajectory_seed(self.run_seed, index))
            .map_err(RlError::env)?;
        self.state.time.env_s += t.elapsed().as_secs_f64();
        let mut memory = self.agent.new_memory();
        let mut actions = Vec::new();
        let mut ret = 0.0;
        let start_steps = self.config.params.start_steps;
        loop {
            let mode = if (self.state.env_steps as usize) < start_steps {
                ActMode::Random
            } else {
                ActMode::Explore
            };
            let t = Instant::now();
            let action = self
                .agent
                .act(&obs, &memory, mode)
                .map_err(RlError::agent)?;
            let t_act = t.elapsed().as_secs_f64();
            let action_f64: Vec<f64> = action.iter().map(|&a| f64::from(a)).collect();
            let t = Instant::now();
            let step = self.env.step(&action_f64).map_err(RlError::env)?;
            let t_env = t.elapsed().as_secs_f64();
            let t = Instant::now();
            self.agent
                .record(&Transition {
                    obs: &obs,
                    action: &action,
                    reward: step.reward as f32,
                    next_obs: &step.observation,
                    terminated: step.terminated,
                    truncated: step.truncated,
                })
                .map_err(RlError::agent)?;
            self.agent
                .remember(&mut memory, &obs, &action)
                .map_err(RlError::agent)?;
            let t_record = t.elapsed().as_secs_f64();
            self.state.time.act_s += t_act;
            self.state.time.env_s += t_env;
            self.state.time.record_s += t_record;
            actions.extend_from_slice(&action_f64);
            let event = StepEvent {
                trajectory: index,
                t: actions.len() / action.len().max(1),
                action: &action,
                reward: step.reward,
                observation: &step.observation,
            };
            let t = Instant::now();
            for o in observers.iter_mut() {
                o.on_step(&event).map_err(RlError::Observer)?;
            }
            self.state.time.observers_s += t.elapsed().as_secs_f64();
            ret += step.reward;
            self.state.env_steps += 1;
            self.maybe_update(observers)?;
            let done = step.terminated || step.truncated;
            obs = step.observation;
            if done {
                break;
            }
        }
        let shots = self.env.samples_used().saturating_sub(samples_before);
        self.state.shots = self.state.shots.saturating_add(shots);
        Ok(TrajectoryRecord {
            index,
            return_: ret,
            metric: self.env.metric().unwrap_or(f64::NAN),
            actions,
            shots,
        })
    }

    fn apply_lr_schedule(&mut self) -> Result<()> {
        let p = &self.config.params;
        if p.lr_schedule == LrSchedule::Constant {
            return Ok(());
        }
        let progress = self.state.trajectories_done as f64 / p.trajectories as f64;
        let factor = p.lr_schedule.factor(progress, p.lr_final_fraction);
        self.agent
            .scale_learning_rates(factor)
            .map_err(RlError::agent)
    }

    fn maybe_update(&mut self, observers: &mut [&mut dyn Observer]) -> Result<()> {
        let p = &self.config.params;
        let steps = self.state.env_steps as usize;
        if steps < p.update_after || !steps.is_multiple_of(p.update_every) {
            return Ok(());
        }
        self.state.update_credit += p.update_every as f64 * p.updates_per_step;
        while self.state.update_credit >= 1.0 {
            self.state.update_credit -= 1.0;
            let t = Instant::now();
            let stats = self.agent.update().map_err(RlError::agent)?;
            self.state.time.update_s += t.elapsed().as_secs_f64();
            self.state.epoch_loss_sum += stats.loss;
            self.state.epoch_updates += 1;
            let t = Instant::now();
            for o in observers.iter_mut() {
                o.on_update(&stats).map_err(RlError::Observer)?;
            }
            self.state.time.observers_s += t.elapsed().as_secs_f64();
        }
        Ok(())
    }

    fn finish_trajectory(
        &mut self,
        record: &TrajectoryRecord,
        observers: &mut [&mut dyn Observer],
    ) -> Result<()> {
        let s = &mut self.state;
        s.trajectories_done += 1;
        s.metric_sum += record.metric;
        s.epoch_metrics.push(record.metric);
        s.epoch_returns.push(record.return_);
        if s.epoch_metrics.len() >= self.config.params.epoch_trajectories {
            let (mean, std) = mean_std(&s.epoch_metrics);
            let (mean_return, _) = mean_std(&s.epoch_returns);
            let epoch = EpochRecord {
                epoch: s.epochs.len() + 1,
                trajectories: s.trajectories_done,
                mean_metric: mean,
                std_metric: std,
                mean_return,
                running_mean_metric: s.metric_sum / s.trajectories_done as f64,
                updates: self.agent.updates_done(),
                env_steps: s.env_steps,
                mean_critic_loss: if s.epoch_updates > 0 {
                    s.epoch_loss_sum / s.epoch_updates as f64
                } else {
                    f64::NAN
                },
                shots: s.shots,
                wall_s: s.wall_s,
            };
            s.epoch_metrics.clear();
            s.epoch_returns.clear();
            s.epoch_loss_sum = 0.0;
            s.epoch_updates = 0;
            let t = Instant::now();
            for o in observers.iter_mut() {
                o.on_epoch(&epoch).map_err(RlError::Observer)?;
            }
            s.time.observers_s += t.elapsed().as_secs_f64();
            s.epochs.push(epoch);
        }
        Ok(())
    }

    /// Takes the run apart: environment, agent and counters.
    pub fn into_parts(self) -> (E, A, TrainState) {
        (self.env, self.agent, self.state)
    }
}

impl<E: Env, A: Agent + Persist> Trainer<E, A> {
    /// Everything needed to continue the run bit for bit: the agent's state under
    /// [`AGENT_PREFIX`] and the counters as JSON under [`STATE_KEY`]. Callers may add their
    /// own metadata before writing it ([`Tensors::to_bytes`]).
    ///
    /// # Errors
    /// The agent's error when it cannot save itself.
    pub fn checkpoint(&self) -> Result<Tensors> {
        let mut out = Tensors::new();
        out.nest(AGENT_PREFIX, self.agent.save().map_err(RlError::agent)?);
        out.set_json(STATE_KEY, &self.state)?;
        Ok(out)
    }

    /// A run continued from [`Trainer::checkpoint`]: the agent and counters from
    /// `checkpoint`, the environment and settings given (the settings may extend the run).
    ///
    /// # Errors
    /// [`RlError::Tensors`] when the checkpoint lacks its parts, the agent's error when it
    /// cannot load, or [`RlError::Mismatch`] as in [`Trainer::new`].
    pub fn restore(
        env: E,
        checkpoint: &Tensors,
        config: TrainerConfig,
        run_seed: u64,
    ) -> Result<Self> {
        let state: TrainState = checkpoint.json(STATE_KEY)?;
        let agent = A::load(&checkpoint.unnest(AGENT_PREFIX)).map_err(RlError::agent)?;
        Self::from_parts(env, agent, config, run_seed, state)
    }
}

/// Mean and (population) standard deviation; `(NaN, NaN)` for an empty slice.
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}
