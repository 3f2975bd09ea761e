//! # linear-pg: model-free policy gradient for causal linear feedback laws
//!
//! Learns a feedback law from what an environment shows, its observations and rewards,
//! and nothing else: no model, no gradient through a simulator, no privileged metric.
//! Any [`rl_core::Env`] with continuous actions and a finite horizon will do.
//!
//! ## The law ([`LinearPolicy`])
//!
//! Linear in the observation history, one matrix per step,
//!
//! ```text
//! a_t = clip(W_t phi_t, low, high),   phi_t = (1, o_{t-w+1} - mu_{t-w+1}, ..., o_t - mu_t),
//! ```
//!
//! (`o_0` the observation after `reset`, `w = min(t + 1, memory)`, `mu_s` the running mean
//! of the training episodes' observations at step `s`, [`LinearPgParams::centre`]; after
//! each update the offsets absorb the move of the centres, so no action changes). Zero
//! weights play 0 at every step: on an
//! environment whose actions are corrections to a reference sequence, the sequence, so
//! training starts from it and can only learn what feedback adds.
//!
//! ## The gradient: antithetic exploration in action space
//!
//! Each update draws `P` pairs. Pair `i` runs two episodes from the same environment
//! seed (the same unknown disorder, with [`LinearPgParams::common_draws`]) with the noise
//! `+sigma xi_i` and `-sigma xi_i` added to the actions (`xi_{i,t} ~ N(0, 1)` per step and
//! component), returns `R_i^+`, `R_i^-`. Because `W_t` reaches the return only through
//! `a_t`, `dR/dW_t = (dR/da_t) phi_t^T`, with `dR/da_t` the total derivative (the law's
//! later reaction included); and `(R^+ - R^-) / (2 sigma) = sum_t xi_t . dR/da_t +
//! O(sigma^2)`. So
//!
//! ```text
//! g_t = (1/P) sum_i (R_i^+ - R_i^-) / (2 sigma) xi_{i,t} phibar_{i,t}^T,
//! phibar = (phi^+ + phi^-) / 2,
//! ```
//!
//! estimates the gradient of the mean return with a bias of order `sigma^2`
//! (`E[xi_t xi_s^T] = delta_ts`). Without common draws the two returns belong to different
//! disorder and their difference means nothing; each episode then gives the
//! likelihood-ratio term of a Gaussian policy, `(R - b) (+-xi_t / sigma) phi_t^T`, averaged
//! over the two (unbiased; `b` the last update's mean return). Its variance grows with the number of action
//! components times steps, not with the number of weights as parameter-space
//! evolution strategies do: the law can have thousands of weights and still learn from
//! a few hundred thousand episodes. Adam ascends it, the step decaying from
//! [`LinearPgParams::learning_rate`] to 0 by a cosine.
//!
//! ## Determinism
//!
//! Episode seeds, noise and validation seeds derive from [`LinearPgParams::seed`] and
//! the episode's index; pairs are summed in fixed chunks in a fixed order, so the same
//! settings give the same numbers on any thread count (tested).
//!
//! ## Example
//!
//! A scalar system `x_{t+1} = x_t + a_t` that starts at an unknown `x_0` (shown to the
//! agent) and is rewarded `-x_T^2` at the end: no open-loop action helps, the feedback
//! `a_0 = -x_0` is perfect.
//!
//! ```
//! use linear_pg::{LinearPgParams, train};
//! use rl_core::{Env, EnvSpec, RlError, Step, ZeroPolicy, run_episodes};
//!
//! struct Drift { spec: EnvSpec, x: f64, t: usize }
//! impl Env for Drift {
//!     type Info = ();
//!     type Error = RlError;
//!     fn spec(&self) -> &EnvSpec { &self.spec }
//!     fn reset(&mut self, seed: u64) -> Result<Vec<f32>, RlError> {
//!         self.x = (seed % 1000) as f64 / 500.0 - 1.0;
//!         self.t = 0;
//!         Ok(vec![self.x as f32])
//!     }
//!     fn step(&mut self, a: &[f64]) -> Result<Step, RlError> {
//!         self.x += a[0];
//!         self.t += 1;
//!         let done = self.t == self.spec.horizon;
//!         let reward = if done { -self.x * self.x } else { 0.0 };
//!         Ok(Step { observation: vec![self.x as f32], reward, terminated: done, truncated: false, info: () })
//!     }
//! }
//! let make = || -> Result<Drift, RlError> {
//!     let spec = EnvSpec { obs_dim: 1, act_dim: 1, action_low: vec![-2.0], action_high: vec![2.0], horizon: 2 };
//!     Ok(Drift { spec, x: 0.0, t: 0 })
//! };
//! let params = LinearPgParams { iterations: 300, pairs: 16, learning_rate: 0.05, ..Default::default() };
//! let trained = train(make, &params.check()?, |_| {})?;
//! let mean = |v: &[rl_core::EpisodeOutcome]| v.iter().map(|o| o.return_).sum::<f64>() / v.len() as f64;
//! let learnt = mean(&run_episodes(&mut trained.policy.clone(), make, 200, 7, 200)?);
//! let nothing = mean(&run_episodes(&mut ZeroPolicy { obs_dim: 1, act_dim: 1 }, make, 200, 7, 200)?);
//! assert!(learnt > 0.05 * nothing, "{learnt} vs {nothing}"); // returns are <= 0
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod error;
mod policy;
mod train;

pub use error::{LinearPgError, Result};
pub use policy::LinearPolicy;
pub use train::{
    LinearPgConfig, LinearPgParams, LinearPgResult, MAX_PAIRS, ValidationPoint, train,
};

#[cfg(test)]
mod tests;
