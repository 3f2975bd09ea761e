//! # drl: deep Q-learning and REINFORCE for discrete actions, on candle
//!
//! Small, seeded, deterministic implementations of the two deep-RL baselines of
//! Jiang et al. (arXiv 2206.14420, Tables 1-2: "Deep Q Learning" and "Policy Gradient",
//! after Zhang et al., npj Quantum Inf. 5, 85 (2019)), written against a minimal
//! environment trait and knowing nothing of quantum physics. Networks run on
//! [candle](https://github.com/huggingface/candle) (CPU, `f32`).
//!
//! ## The environment ([`DiscreteEnv`])
//!
//! Episodic: `reset(seed) -> s_0`, then `step(a) -> (s_{t+1}, r_t, done)` with
//! `a in {0, ..., n_actions - 1}` and `s_t in R^{obs_dim}`. Every observation and reward is
//! checked (length, finiteness) before it reaches an agent.
//!
//! ## Deep Q-learning ([`Dqn`])
//!
//! A Q-network `Q_theta(s, .) in R^{n_actions}` (an [`Mlp`]) and a target copy
//! `Q_theta'`. Acting is epsilon-greedy with `epsilon` decaying linearly from
//! `eps_start` to `eps_end` over `eps_decay_steps` environment steps. Each transition
//! `(s, a, r, s', f)` (`f = 1` when `s'` is terminal) enters a FIFO replay buffer; after
//! `learning_starts` steps, every `train_every` steps a uniform mini-batch gives the
//! targets (no gradient)
//!
//! ```text
//! y = r + gamma (1 - f) Q_theta'(s', a*),   a* = argmax_a Q_theta(s', a)   (double Q)
//!                                            a* = argmax_a Q_theta'(s', a)  (plain DQN)
//! ```
//!
//! and Adam takes one step on `mean_batch L(Q_theta(s, a) - y)` with `L` the Huber loss
//! (`x^2/2` for `|x| <= delta`, `delta (|x| - delta/2)` beyond) or the squared error. The
//! target network is overwritten by the online one every `target_update_every` updates.
//! The learnt policy is `argmax_a Q_theta(s, a)` ([`Dqn::greedy_action`]).
//!
//! ## REINFORCE ([`Reinforce`])
//!
//! A softmax policy `pi_theta(a|s) = softmax(f_theta(s))_a`. Batches of `batch_episodes`
//! sampled episodes give returns-to-go `G_t = sum_{k >= t} gamma^{k-t} r_k`, advantages
//! `A_t = G_t - b_t` with a [`Baseline`] (none, the batch mean of all `G_t`, or the
//! per-step batch mean of `G_t`), optionally divided by their standard deviation, and one
//! Adam step on
//!
//! ```text
//! L(theta) = -(1/N) sum_{i,t} A_{i,t} log pi_theta(a_{i,t} | s_{i,t})
//!            - beta (1/N) sum_{i,t} H(pi_theta(. | s_{i,t}))
//! ```
//!
//! (`N` steps in the batch, `beta` the entropy bonus). Its gradient is the REINFORCE
//! estimate of `-grad E[sum_t gamma^t r_t]` (plus the entropy term). The learnt policy is
//! the most likely action ([`Reinforce::greedy_action`]).
//!
//! ## Determinism
//!
//! candle's CPU random number generator cannot be seeded, so all randomness (initial
//! weights, PyTorch's `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`; exploration; replay sampling;
//! action sampling) comes from one `rand_chacha::ChaCha8Rng` per agent, seeded by the
//! caller. Episode `k` of an agent's training is reset with [`episode_seed`]`(seed, k)`.
//! Same seeds and machine give bitwise identical training (tested).
//!
//! ## Configuration
//!
//! [`DqnParams`] and [`ReinforceParams`] are unchecked builders (serde, unknown fields
//! rejected); `check()` validates every field and returns [`DqnConfig`] /
//! [`ReinforceConfig`], or a [`DrlError::InvalidParameter`] naming the field.
//!
//! ## Example
//!
//! ```
//! use drl::{DiscreteEnv, DiscreteStep, Dqn, DqnParams, rollout};
//!
//! /// Pick the action equal to the observed bit; one step per episode.
//! struct Copy { bit: usize }
//! impl DiscreteEnv for Copy {
//!     type Error = std::convert::Infallible;
//!     fn obs_dim(&self) -> usize { 1 }
//!     fn n_actions(&self) -> usize { 2 }
//!     fn reset(&mut self, seed: u64) -> Result<Vec<f32>, Self::Error> {
//!         self.bit = (seed % 2) as usize;
//!         Ok(vec![self.bit as f32])
//!     }
//!     fn step(&mut self, a: usize) -> Result<DiscreteStep, Self::Error> {
//!         let reward = if a == self.bit { 1.0 } else { 0.0 };
//!         Ok(DiscreteStep { observation: vec![0.0], reward, done: true })
//!     }
//! }
//!
//! let config = DqnParams {
//!     hidden: vec![16], lr: 1e-2, gamma: 0.0, batch_size: 16,
//!     learning_starts: 16, eps_decay_steps: 200, ..DqnParams::default()
//! }.check()?;
//! let mut agent = Dqn::new(config, 1, 2, /* seed */ 1)?;
//! let mut env = Copy { bit: 0 };
//! agent.train(&mut env, 400, /* episode seeds */ 0)?;
//! assert_eq!(agent.greedy_action(&[1.0])?, 1);
//! assert_eq!(agent.greedy_action(&[0.0])?, 0);
//! let episode = rollout(&mut env, 3, 1, |s| agent.greedy_action(s))?;
//! assert_eq!(episode.total_reward(), 1.0);
//! # Ok::<(), drl::DrlError>(())
//! ```

mod agent;
mod dqn;
mod env;
mod error;
mod mlp;
mod reinforce;
mod replay;

pub use agent::{DqnAgent, DqnPolicy};
pub use dqn::{Dqn, DqnConfig, DqnParams, QLoss};
pub use env::{DiscreteEnv, DiscreteStep, Episode, rollout};
pub use error::{DrlError, Result};
pub use mlp::Mlp;
pub use reinforce::{
    Baseline, Reinforce, ReinforceConfig, ReinforceParams, advantages, returns_to_go,
};
pub use replay::{Batch, ReplayBuffer, Transition};

/// What one call of `train` did.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainStats {
    /// Episodes run.
    pub episodes: usize,
    /// Environment steps taken.
    pub env_steps: u64,
    /// Gradient updates made.
    pub updates: u64,
    /// Undiscounted return of every episode, in order (exploratory actions included).
    pub returns: Vec<f64>,
    /// Mean loss over the updates, if there were any.
    pub mean_loss: Option<f64>,
}

/// The reset seed of episode `k` of a training run with seed `seed`:
/// `splitmix64(seed ^ splitmix64(k))` (`rl-core`'s [`rl_core::episode_seed`]).
pub use rl_core::episode_seed;
/// SplitMix64 finaliser (`rl-core`'s).
pub use rl_core::splitmix64;

/// Hidden widths must all be `>= 1`.
pub(crate) fn check_hidden(hidden: &[usize]) -> Result<()> {
    match hidden.iter().find(|&&h| h == 0) {
        Some(_) => Err(error::invalid(
            "hidden",
            format!("{hidden:?}"),
            "every width >= 1",
        )),
        None => Ok(()),
    }
}

/// The README's example, compiled and run as a doctest so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_seeds_are_distinct_and_reproducible() {
        // SplitMix64 reference: the first output of the generator seeded with 0 is
        // 0xE220A8397B1DCDAF (Vigna's splitmix64.c; the finaliser of state 0 + golden gamma).
        assert_eq!(splitmix64(0), 0xE220_A839_7B1D_CDAF);
        let s: Vec<u64> = (0..100).map(|k| episode_seed(7, k)).collect();
        let mut d = s.clone();
        d.sort_unstable();
        d.dedup();
        assert_eq!(d.len(), 100);
        assert_eq!(episode_seed(7, 3), s[3]);
        assert_ne!(episode_seed(8, 3), s[3]);
    }
}
