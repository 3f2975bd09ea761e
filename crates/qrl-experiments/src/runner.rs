//! The training loop (Algorithm 1 of the paper), owned once.
//!
//! [`Trainer`] alternates acting, stepping the environment, storing the transition and
//! updating the agent, and resets at the end of each trajectory. It knows the environment
//! only through [`qenv::Env`] and the agent only through `td3`'s public API; everything
//! that touches the outside world (logs, progress bars, checkpoints on disk) happens in
//! [`Observer`]s or in the caller.

use serde::{Deserialize, Serialize};
use td3::{Agent, History, ReplayBuffer, Transition, UpdateStats};

use crate::config::{LrSchedule, TrainSection};
use crate::error::Result;

/// What one finished training trajectory produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRecord {
    /// Zero-based index of the trajectory in the run.
    pub index: usize,
    /// Undiscounted sum of the (observation-based) rewards.
    pub return_: f64,
    /// The privileged headline metric at the end (fidelity or approximation ratio).
    pub metric: f64,
    /// The actions taken (durations), in step order.
    pub actions: Vec<f64>,
    /// Measurement shots the trajectory consumed (0 for exact expectations).
    pub shots: u64,
}

/// Per-epoch averages (the paper's Fig. 6b, 8b, 11b).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// One-based epoch number.
    pub epoch: usize,
    /// Trajectories completed so far.
    pub trajectories: usize,
    /// Mean headline metric over this epoch's trajectories.
    pub mean_metric: f64,
    /// Standard deviation of the headline metric within the epoch.
    pub std_metric: f64,
    /// Mean return over this epoch's trajectories.
    pub mean_return: f64,
    /// Running mean of the metric over all trajectories so far (Fig. 6a).
    pub running_mean_metric: f64,
    /// Agent updates so far.
    pub updates: u64,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Mean critic loss of the updates in this epoch (NaN when none ran).
    pub mean_critic_loss: f64,
    /// Measurement shots consumed so far.
    pub shots: u64,
    /// Wall-clock seconds of training so far (summed over resumed sessions).
    pub wall_s: f64,
}

/// One environment step of a training trajectory.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepEvent<'a> {
    /// Zero-based index of the trajectory.
    pub trajectory: usize,
    /// One-based step within the trajectory (`t` of the paper).
    pub t: usize,
    /// The action taken.
    pub action: &'a [f32],
    /// The (observation-based) reward received.
    pub reward: f64,
    /// The observation after the step.
    pub observation: &'a [f32],
}

/// Receives the events of a training run. Every method has a no-op default, so an
/// observer implements only what it needs. Returning an error stops the run.
pub trait Observer {
    /// After each environment step.
    fn on_step(&mut self, _event: &StepEvent<'_>) -> Result<()> {
        Ok(())
    }
    /// After each trajectory.
    fn on_trajectory(&mut self, _record: &TrajectoryRecord) -> Result<()> {
        Ok(())
    }
    /// After each completed epoch.
    fn on_epoch(&mut self, _record: &EpochRecord) -> Result<()> {
        Ok(())
    }
    /// After each agent update.
    fn on_update(&mut self, _stats: &UpdateStats) -> Result<()> {
        Ok(())
    }
}

/// The resumable state of a [`Trainer`] apart from the agent and the buffer.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Trajectories completed.
    pub trajectories_done: usize,
    /// Environment steps taken.
    pub env_steps: u64,
    /// Sum of the headline metric over all trajectories (for the running mean).
    pub metric_sum: f64,
    /// Metrics of the trajectories of the current, unfinished epoch.
    pub epoch_metrics: Vec<f64>,
    /// Returns of the trajectories of the current, unfinished epoch.
    pub epoch_returns: Vec<f64>,
    /// Critic losses of the current epoch's updates, summed.
    pub epoch_loss_sum: f64,
    /// Number of updates in the current epoch.
    pub epoch_updates: u64,
    /// Fractional update credit carried between update blocks.
    pub update_credit: f64,
    /// Measurement shots consumed.
    pub shots: u64,
    /// Wall-clock seconds spent training, summed over sessions.
    pub wall_s: f64,
    /// Completed epochs, in order.
    pub epochs: Vec<EpochRecord>,
}

/// The seed of training trajectory `index` of a run seeded with `run_seed`.
///
/// Derived by hashing rather than drawn from a stream, so a resumed run reproduces the
/// same environments without saving any environment RNG state.
pub fn trajectory_seed(run_seed: u64, index: usize) -> u64 {
    splitmix64(run_seed ^ splitmix64(index as u64 ^ 0x5151_7a7a_0000_0001))
}

/// SplitMix64 finaliser: a cheap, well-mixed hash of a 64-bit integer.
pub fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Picks the headline metric from the privileged channel: the fidelity for state
/// transfer, the approximation ratio for QAOA.
pub fn headline_metric(p: &qenv::Privileged) -> f64 {
    p.fidelity.or(p.approximation_ratio).unwrap_or(f64::NAN)
}

/// Owns one training run: environment, agent, replay buffer and counters.
pub struct Trainer<E: qenv::Env> {
    env: E,
    agent: Agent,
    buffer: ReplayBuffer,
    train: TrainSection,
    run_seed: u64,
    updates_per_step: f64,
    state: TrainState,
}

impl<E: qenv::Env> Trainer<E> {
    /// A fresh run.
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`](crate::ExperimentError::InvalidValue) when `train` fails
    /// [`TrainSection::validate`]; td3's error when the replay buffer cannot be built.
    pub fn new(env: E, agent: Agent, train: TrainSection, run_seed: u64) -> Result<Self> {
        let capacity = agent.config().params().buffer_capacity;
        let buffer = ReplayBuffer::new(agent.obs_dim(), agent.act_dim(), capacity)?;
        Self::from_parts(env, agent, buffer, train, run_seed, TrainState::default())
    }

    /// A run restored from its parts (see [`Trainer::checkpoint`]).
    ///
    /// # Errors
    /// [`ExperimentError::InvalidValue`](crate::ExperimentError::InvalidValue) when `train` fails
    /// [`TrainSection::validate`].
    pub fn from_parts(
        env: E,
        agent: Agent,
        buffer: ReplayBuffer,
        train: TrainSection,
        run_seed: u64,
        state: TrainState,
    ) -> Result<Self> {
        train.validate()?;
        let updates_per_step = train.updates_per_step;
        Ok(Self {
            env,
            agent,
            buffer,
            train,
            run_seed,
            updates_per_step,
            state,
        })
    }

    /// The agent, for evaluation or export.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// The replay buffer.
    pub fn buffer(&self) -> &ReplayBuffer {
        &self.buffer
    }

    /// The resumable counters.
    pub fn state(&self) -> &TrainState {
        &self.state
    }

    /// Whether all configured trajectories are done.
    pub fn is_finished(&self) -> bool {
        self.state.trajectories_done >= self.train.trajectories
    }

    /// Runs up to `max_trajectories` more trajectories (stopping at the configured total).
    pub fn run(
        &mut self,
        max_trajectories: usize,
        observers: &mut [&mut dyn Observer],
    ) -> Result<()> {
        let start = std::time::Instant::now();
        let base_wall = self.state.wall_s;
        // `max_trajectories` may be usize::MAX ("to the end"): saturate instead of wrapping.
        let end = self
            .state
            .trajectories_done
            .saturating_add(max_trajectories)
            .min(self.train.trajectories);
        while self.state.trajectories_done < end {
            let record = self.run_trajectory(observers)?;
            self.state.wall_s = base_wall + start.elapsed().as_secs_f64();
            for o in observers.iter_mut() {
                o.on_trajectory(&record)?;
            }
            self.finish_trajectory(&record, observers)?;
        }
        self.state.wall_s = base_wall + start.elapsed().as_secs_f64();
        Ok(())
    }

    fn run_trajectory(&mut self, observers: &mut [&mut dyn Observer]) -> Result<TrajectoryRecord> {
        let index = self.state.trajectories_done;
        let params = self.agent.config().params().clone();
        self.apply_lr_schedule(&params)?;
        let mut obs = self.env.reset(trajectory_seed(self.run_seed, index))?;
        let mut history = History::new(
            self.agent.obs_dim(),
            self.agent.act_dim(),
            params.history_len,
        );
        let mut actions = Vec::new();
        let mut ret = 0.0;
        let shots_before = self.env.shots_total();
        loop {
            let action = if (self.state.env_steps as usize) < params.start_steps {
                self.agent.random_action()
            } else {
                self.agent.act(&obs, &history, true)?
            };
            let action_f64: Vec<f64> = action.iter().map(|&a| f64::from(a)).collect();
            let step = self.env.step(&action_f64)?;
            self.buffer.push(&Transition {
                obs: &obs,
                action: &action,
                reward: step.reward as f32,
                next_obs: &step.observation,
                terminated: step.terminated,
                truncated: step.truncated,
            })?;
            history.push(&obs, &action)?;
            actions.extend_from_slice(&action_f64);
            let event = StepEvent {
                trajectory: index,
                t: actions.len() / action.len().max(1),
                action: &action,
                reward: step.reward,
                observation: &step.observation,
            };
            for o in observers.iter_mut() {
                o.on_step(&event)?;
            }
            ret += step.reward;
            self.state.env_steps += 1;
            self.maybe_update(&params, observers)?;
            let done = step.terminated || step.truncated;
            obs = step.observation;
            if done {
                break;
            }
        }
        let shots = self.env.shots_total() - shots_before;
        self.state.shots += shots;
        Ok(TrajectoryRecord {
            index,
            return_: ret,
            metric: headline_metric(&self.env.privileged()),
            actions,
            shots,
        })
    }

    /// Sets the agent's learning rates for the coming trajectory from the schedule; a
    /// function of the trajectory index only, so a resumed run gets the same rates.
    fn apply_lr_schedule(&mut self, params: &td3::Td3Params) -> Result<()> {
        if self.train.lr_schedule == LrSchedule::Constant {
            return Ok(());
        }
        let progress = self.state.trajectories_done as f64 / self.train.trajectories as f64;
        let factor = self
            .train
            .lr_schedule
            .factor(progress, self.train.lr_final_fraction);
        self.agent.set_learning_rates(td3::LearningRates {
            actor: params.actor_lr * factor,
            critic: params.critic_lr * factor,
        })?;
        Ok(())
    }

    fn maybe_update(
        &mut self,
        params: &td3::Td3Params,
        observers: &mut [&mut dyn Observer],
    ) -> Result<()> {
        let steps = self.state.env_steps as usize;
        if steps < params.update_after || !steps.is_multiple_of(params.update_every) {
            return Ok(());
        }
        // One update per environment step on average (scaled by `updates_per_step`),
        // done in blocks of `update_every` as in LSTM-TD3.
        self.state.update_credit += params.update_every as f64 * self.updates_per_step;
        while self.state.update_credit >= 1.0 {
            self.state.update_credit -= 1.0;
            let stats = self.agent.update(&self.buffer)?;
            self.state.epoch_loss_sum += f64::from(stats.critic_loss);
            self.state.epoch_updates += 1;
            for o in observers.iter_mut() {
                o.on_update(&stats)?;
            }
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
        if s.epoch_metrics.len() >= self.train.epoch_trajectories {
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
            for o in observers.iter_mut() {
                o.on_epoch(&epoch)?;
            }
            s.epochs.push(epoch);
        }
        Ok(())
    }

    /// Serialisable parts for a checkpoint: agent bytes, buffer bytes and counters.
    pub fn checkpoint(&self) -> Result<TrainerCheckpoint> {
        let mut agent = Vec::new();
        self.agent.save_checkpoint(&mut agent)?;
        Ok(TrainerCheckpoint {
            agent,
            buffer: self.buffer.to_bytes(),
            state: self.state.clone(),
        })
    }
}

/// The three pieces a resumable checkpoint consists of.
#[derive(Clone, Debug)]
pub struct TrainerCheckpoint {
    /// `td3::Agent::save_checkpoint` bytes.
    pub agent: Vec<u8>,
    /// `td3::ReplayBuffer::to_bytes` bytes.
    pub buffer: Vec<u8>,
    /// The runner's counters.
    pub state: TrainState,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trajectory_seeds_differ_and_repeat() {
        assert_eq!(trajectory_seed(1, 5), trajectory_seed(1, 5));
        assert_ne!(trajectory_seed(1, 5), trajectory_seed(1, 6));
        assert_ne!(trajectory_seed(1, 5), trajectory_seed(2, 5));
    }

    #[test]
    fn schedule_factors_hand_computed() {
        let f = 0.1;
        assert_eq!(LrSchedule::Constant.factor(0.7, f), 1.0);
        for (x, linear, cosine) in [
            (0.0, 1.0, 1.0),
            // linear: 1 - 0.9 x; cosine: 0.1 + 0.9 (1 + cos(pi x)) / 2
            (0.5, 0.55, 0.55),
            (
                0.25,
                0.775,
                0.1 + 0.45 * (1.0 + std::f64::consts::FRAC_1_SQRT_2),
            ),
            (1.0, 0.1, 0.1),
            (1.5, 0.1, 0.1),
        ] {
            assert!(
                (LrSchedule::Linear.factor(x, f) - linear).abs() < 1e-12,
                "{x}"
            );
            assert!(
                (LrSchedule::Cosine.factor(x, f) - cosine).abs() < 1e-12,
                "{x}"
            );
        }
    }

    #[test]
    fn the_trainer_applies_the_schedule_per_trajectory() {
        let overrides: Vec<String> = [
            "train.trajectories=20",
            "train.lr_schedule=\"linear\"",
            "train.lr_final_fraction=0.2",
            "agent.hidden=8",
            "agent.batch_size=8",
            "agent.start_steps=0",
            "agent.update_after=20",
            "agent.update_every=20",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let config = crate::presets::load("single_qubit_quick", &overrides).unwrap();
        let env_cfg = crate::envs::env_config(&config.env).unwrap();
        let agent = crate::run::build_agent(&config, env_cfg.spec()).unwrap();
        let base = agent.learning_rates();
        let env = qenv::ControlEnv::new(env_cfg).unwrap();
        let mut trainer = Trainer::new(env, agent, config.train.clone(), 1).unwrap();
        trainer.run(6, &mut []).unwrap();
        // Trajectory index 5 of 20 ran at 1 - 0.8 * 5/20 = 0.8 of the configured rates.
        let rates = trainer.agent().learning_rates();
        assert!((rates.actor - 0.8 * base.actor).abs() < 1e-15 * base.actor.max(1.0));
        assert!((rates.critic - 0.8 * base.critic).abs() < 1e-15 * base.critic.max(1.0));
        trainer.run(100, &mut []).unwrap();
        let last = trainer.agent().learning_rates();
        assert!((last.actor - (1.0 - 0.8 * 19.0 / 20.0) * base.actor).abs() < 1e-15);
    }

    #[test]
    fn run_to_the_end_after_a_partial_run_and_bad_sections_are_rejected() {
        let overrides: Vec<String> = [
            "train.trajectories=4",
            "agent.hidden=8",
            "agent.batch_size=8",
            "agent.start_steps=0",
            "agent.update_after=1000",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let config = crate::presets::load("single_qubit_quick", &overrides).unwrap();
        let env_cfg = crate::envs::env_config(&config.env).unwrap();
        let make_agent = || crate::run::build_agent(&config, env_cfg.spec()).unwrap();
        let env = || qenv::ControlEnv::new(env_cfg.clone()).unwrap();
        for (field, bad) in [
            (
                "train.updates_per_step",
                TrainSection {
                    updates_per_step: 1e15,
                    ..config.train.clone()
                },
            ),
            (
                "train.updates_per_step",
                TrainSection {
                    updates_per_step: f64::INFINITY,
                    ..config.train.clone()
                },
            ),
            (
                "train.trajectories",
                TrainSection {
                    trajectories: 0,
                    ..config.train.clone()
                },
            ),
        ] {
            let err = Trainer::new(env(), make_agent(), bad, 1).err().unwrap();
            assert!(err.to_string().contains(field), "{field}: {err}");
        }
        let mut trainer = Trainer::new(env(), make_agent(), config.train.clone(), 1).unwrap();
        trainer.run(1, &mut []).unwrap();
        assert_eq!(trainer.state().trajectories_done, 1);
        // 1 + usize::MAX would overflow: "run to the end" must saturate.
        trainer.run(usize::MAX, &mut []).unwrap();
        assert_eq!(trainer.state().trajectories_done, 4);
        assert!(trainer.is_finished());
    }

    #[test]
    fn mean_std_of_known_values() {
        // mean 2, population variance ((1)^2 + 0 + 1^2)/3 = 2/3
        let (m, s) = mean_std(&[1.0, 2.0, 3.0]);
        assert!((m - 2.0).abs() < 1e-15);
        assert!((s - (2.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert!(mean_std(&[]).0.is_nan());
    }
}
