//! # rl-core: the seams of episodic reinforcement learning
//!
//! The small traits every other crate of the workspace meets at, and the loops written
//! once over them. Nothing here knows of quantum physics, tensors or files: environments
//! (`qenv`), agents (`td3`, `drl`) and applications (`qrl-experiments`) plug in.
//!
//! * [`Env`]: a Gymnasium-shaped environment (`reset(seed) -> o_1`,
//!   `step(a_t) -> (o_{t+1}, r_t, terminated, truncated, info)`), with three optional
//!   privileged read-outs for reports: [`Env::metric`], [`Env::samples_used`],
//!   [`Env::applied_action`].
//! * [`Policy`]: acts on many episodes at once from a per-episode memory it defines
//!   ([`Policy::Memory`]: for a recurrent policy the history `h_t` of past pairs
//!   `(o_s, a_s)`, `s < t`).
//! * [`Agent`]: a policy that learns: act in a mode ([`ActMode`]: random warm-up,
//!   exploration, greedy), [`Agent::record`] a [`Transition`], [`Agent::update`],
//!   [`Agent::export_policy`].
//! * [`Persist`]: state to and from [`Tensors`], written as plain safetensors files with a
//!   SHA-256 digest that is checked on reading.
//! * [`Trainer`]: the training loop (below), with [`Observer`]s for everything that logs.
//! * [`run_episodes`]: evaluation in parallel batches, with [`ZeroPolicy`] and
//!   [`RandomPolicy`] as the references every result is read beside.
//!
//! ## The training loop
//!
//! For trajectory `k = 0, 1, ..., K - 1`, reset with `seed_k =`
//! [`trajectory_seed`]`(run_seed, k)` and an empty memory `h_1`; then for `t = 1, 2, ...`
//!
//! ```text
//! a_t = random in the bounds          while fewer than start_steps steps were taken
//!     = mu(o_t, h_t) + exploration    afterwards                       (Agent::act)
//! (o_{t+1}, r_t, d_t) = env.step(a_t);  record (o_t, a_t, r_t, o_{t+1}, d_t)
//! h_{t+1} = h_t + (o_t, a_t)                                           (Policy::remember)
//! every update_every steps after update_after: update_every * updates_per_step updates
//! ```
//!
//! until the step is terminal or truncated. Seeds derive from the index by hashing, so a
//! run resumed from a checkpoint ([`Trainer::checkpoint`], [`Trainer::restore`]) replays the
//! same episodes without any saved environment state, bit for bit.
//!
//! ## Example
//!
//! A two-armed task whose best action is `a = 1`, learnt by a running-mean agent that
//! implements [`Agent`] in a few lines:
//!
//! ```
//! use rl_core::{ActMode, Agent, Env, EnvSpec, Policy, RlError, Step, Trainer, TrainerParams, Transition, UpdateStats};
//!
//! struct Bandit { spec: EnvSpec }
//! impl Env for Bandit {
//!     type Info = ();
//!     type Error = RlError;
//!     fn spec(&self) -> &EnvSpec { &self.spec }
//!     fn reset(&mut self, _seed: u64) -> Result<Vec<f32>, RlError> { Ok(vec![0.0]) }
//!     fn step(&mut self, a: &[f64]) -> Result<Step, RlError> {
//!         Ok(Step { observation: vec![0.0], reward: a[0], terminated: true, truncated: false, info: () })
//!     }
//! }
//!
//! /// Plays the arm with the higher mean reward so far (arm 0 is a = -1, arm 1 is a = 1).
//! #[derive(Default)]
//! struct Greedy { sums: [f64; 2], counts: [f64; 2], toggle: bool, updates: u64 }
//! impl Policy for Greedy {
//!     type Memory = ();
//!     type Error = RlError;
//!     fn obs_dim(&self) -> usize { 1 }
//!     fn act_dim(&self) -> usize { 1 }
//!     fn new_memory(&self) {}
//!     fn remember(&self, _: &mut (), _: &[f32], _: &[f32]) -> Result<(), RlError> { Ok(()) }
//!     fn act_batch(&mut self, obs: &[&[f32]], _: &[&()]) -> Result<Vec<Vec<f32>>, RlError> {
//!         let best = self.sums[1] / self.counts[1].max(1.0) > self.sums[0] / self.counts[0].max(1.0);
//!         Ok(vec![vec![if best { 1.0 } else { -1.0 }]; obs.len()])
//!     }
//! }
//! impl Agent for Greedy {
//!     type Exported = Greedy;
//!     fn act(&mut self, o: &[f32], m: &(), mode: ActMode) -> Result<Vec<f32>, RlError> {
//!         if mode == ActMode::Random {
//!             self.toggle = !self.toggle;
//!             return Ok(vec![if self.toggle { 1.0 } else { -1.0 }]);
//!         }
//!         Ok(self.act_batch(&[o], &[m])?.remove(0))
//!     }
//!     fn record(&mut self, t: &Transition<'_>) -> Result<(), RlError> {
//!         let arm = usize::from(t.action[0] > 0.0);
//!         self.sums[arm] += f64::from(t.reward);
//!         self.counts[arm] += 1.0;
//!         Ok(())
//!     }
//!     fn update(&mut self) -> Result<UpdateStats, RlError> {
//!         self.updates += 1;
//!         Ok(UpdateStats { index: self.updates - 1, ..UpdateStats::default() })
//!     }
//!     fn updates_done(&self) -> u64 { self.updates }
//!     fn export_policy(&self) -> Result<Greedy, RlError> {
//!         Ok(Greedy { sums: self.sums, counts: self.counts, ..Greedy::default() })
//!     }
//! }
//!
//! let spec = EnvSpec { obs_dim: 1, act_dim: 1, action_low: vec![-1.0], action_high: vec![1.0], horizon: 1 };
//! let config = TrainerParams { trajectories: 20, epoch_trajectories: 10, start_steps: 4, update_after: 0, update_every: 1, ..TrainerParams::default() }.check()?;
//! let mut trainer = Trainer::new(Bandit { spec: spec.clone() }, Greedy::default(), config, 7)?;
//! trainer.run(usize::MAX, &mut [])?;
//! assert_eq!(trainer.state().epochs.len(), 2);
//! assert_eq!(trainer.state().epochs[1].mean_return, 1.0); // the better arm, after warm-up
//! let mut policy = trainer.agent().export_policy()?;
//! let outcomes = rl_core::run_episodes(&mut policy, || Ok(Bandit { spec: spec.clone() }), 5, 1, 5)?;
//! assert!(outcomes.iter().all(|o| o.return_ == 1.0));
//! # Ok::<(), RlError>(())
//! ```

mod agent;
mod env;
mod error;
mod eval;
pub mod float;
mod init;
mod seed;
mod tensors;
mod trainer;

pub use agent::{ActMode, Agent, Persist, Policy, Transition, UpdateStats};
pub use env::{Env, EnvSpec, Step};
pub use error::{BoxError, Result, RlError};
pub use eval::{
    EpisodeOutcome, EvalStats, HistogramBin, MAX_EPISODES, RandomPolicy, ZeroPolicy, run_episodes,
};
pub use init::{fan_in_bound, uniform_init};
pub use seed::{episode_seed, splitmix64, trajectory_seed};
pub use tensors::{DIGEST_KEY, Tensor, TensorData, Tensors};
pub use trainer::{
    AGENT_PREFIX, EpochRecord, LrSchedule, MAX_UPDATES_PER_STEP, Observer, STATE_KEY, StepEvent,
    TrainState, Trainer, TrainerConfig, TrainerParams, TrajectoryRecord, WallBreakdown, mean_std,
};

#[cfg(test)]
mod tests;
