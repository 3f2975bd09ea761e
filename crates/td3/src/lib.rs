//! Memory-based TD3 (LSTM-TD3) for partially observed tasks with continuous actions, on
//! [candle](https://github.com/huggingface/candle) (CPU, `f32`).
//!
//! # The algorithm
//!
//! In a POMDP the observation `o_t` alone does not determine the best action, so the agent
//! also sees its *history* `h_t`: the last `l` (observation, action) pairs **before** `t` in
//! the current episode, `h_t = ((o_{t-k}, a_{t-k}), ..., (o_{t-1}, a_{t-1}))` with
//! `k = min(l, t)` (left-aligned, zero padded; `l = 0` is plain TD3). Following LSTM-TD3
//! (Meng, Gorbet & Kulic 2021), the actor `mu(o_t, h_t)` and the twin critics
//! `Q_j(o_t, a_t, h_t)` each have
//!
//! * a **memory branch**: `Linear + ReLU` on every pair, a history encoder (an LSTM read
//!   at the last valid step by default, or the cheaper one-layer MLP, [`EncoderKind`]), optional layers after;
//! * a **current-feature branch** on `o_t` (actor) or `(o_t, a_t)` (critics);
//! * **combination layers** on the concatenation, ending in `Linear(-> 1)` for a critic and in
//!   `mid + half * tanh(.)` for the actor (`mid`, `half`: centre and half-width of the
//!   [`ActionBounds`], which may be asymmetric).
//!
//! One [`Agent::update`] (index `i`) samples a batch `(o, a, r, o', d, h, h')` from the
//! [`ReplayBuffer`], where `h' = h_{t+1}` ends with `(o_t, a_t)` and `d` is 1 only for a
//! *terminal* `o'` (a time-limit truncation is an episode boundary but not terminal), then
//!
//! 1. target policy smoothing: `a' = clip(mu'(o', h') + clip(eps, -c, c), low, high)`,
//!    `eps ~ N(0, sigma_target)`;
//! 2. clipped double-Q backup (no gradient): `y = r + gamma (1 - d) min_j Q'_j(o', a', h')`
//!    (with [`Td3Params::n_step`] `= n > 1` and episode batching, the `n`-step form
//!    `sum_{j<m} gamma^j r_{t+j} + gamma^m (1 - d) min_j Q'_j` at `m = min(n, steps left)`);
//! 3. critic step: Adam on `L_Q = mean((Q_1(o,a,h) - y)^2) + mean((Q_2(o,a,h) - y)^2)`;
//! 4. every `policy_delay`-th update (`i % policy_delay == 0`): actor step on
//!    `L_mu = -mean(Q_1(o, mu(o, h), h)) + c mean(max(|u| - tau, 0)^2)` with
//!    `u = (mu - mid) / half`, `c = action_penalty` and `tau = action_penalty_deadzone` (both 0
//!    by default: plain TD3; `tau = 0` is the plain `c mean(u^2)`; the critic is held fixed, its memory
//!    branch is evaluated without autograd), then Polyak averaging of all three targets,
//!    `theta' <- rho theta' + (1 - rho) theta`.
//!
//! Acting uses `a_t = clip(mu(o_t, h_t) + N(0, sigma_act), low, high)`. The agent keeps its
//! own replay buffer ([`Agent::record`], [`Agent::update`]); the loop that drives it is
//! `rl-core`'s `Trainer` (random warm-up, update blocks, learning-rate schedules through
//! [`Agent::set_learning_rates`]; checkpoints keep the rates in use): [`Agent`] implements
//! `rl_core::Agent` and `rl_core::Persist`, [`Policy`] `rl_core::Policy`, with the
//! [`History`] as the memory of an episode.
//!
//! # Episode batching
//!
//! With the default [`Batching::Windows`] every sampled transition brings its own windows
//! `h_t` and `h_{t+1}`, and each window runs through the LSTM from the zero state: a pass of
//! one network over the batch costs `sum_b max(len_b, 1)` recurrence steps, about `B * l / 2`
//! for episodes of length `T = l` (the mean window is half the episode). With
//! [`Batching::Episodes`] (`batching = "episodes"`) the update instead samples whole stored
//! episodes, uniformly with replacement, `K = round(batch_size * E / N)` of them for `E`
//! stored episodes and `N` stored transitions (`round(batch_size / T)` for a fixed length
//! `T`: the paper's 20-step episodes and batch 100 give 5 episodes, 100 transitions), and
//! trains on every step of them, with one LSTM pass per episode: `B + 1` recurrence steps
//! per network pass instead of about `B * l / 2`.
//!
//! **Why it is exact.** Write `x_s = pre(o_s, a_s)` for the pairs of an episode after the
//! pre-encoder layers and `(y_s, c_s) = cell(x_s, y_{s-1}, c_{s-1})` for the LSTM step with
//! `y_{-1} = c_{-1} = 0`. The window encoder reads `h_t` from the zero state and returns the
//! state at its last pair, so the encoding of a window `x_a, ..., x_b` is `Y(a, b)`, the
//! output after feeding exactly those inputs. In an episode of stored length `T <= l` no
//! window is ever cut at `l`: for every step `t < T`, `h_t` is pairs `0 .. t-1` and `h_{t+1}`
//! is pairs `0 ..= t`, both *prefixes* of the same sequence, and `Y(0, b) = y_b` is what
//! a single pass over `x_0, ..., x_{T-1}` computes at step `b`. Hence, for every `t`,
//!
//! * `enc(h_{t+1}) = y_t` (the next-history encoding of the TD target, from the target
//!   network's own pass);
//! * `enc(h_t) = y_{t-1}` for `t >= 1`, the same pass shifted by one;
//! * `enc(h_0) = cell(pre(0), 0, 0)`, the empty-history convention of the window path (the
//!   output of one step on the zero pair), computed once per batch as an extra
//!   length-one sequence and shared by every episode's first step.
//!
//! The layers after the encoder act row by row, so they are applied once per `y_s`. Both
//! paths therefore compute the same function of the weights for every encoding; the episode
//! graph only shares the common prefixes, so the gradient of any loss over the encodings is
//! the same too (the backward pass through time accumulates, into each shared `y_s`, the
//! gradient of every window that contains it). Everything after the memory branch (TD
//! target, smoothing noise per transition, critic and delayed actor losses as means over the
//! batch, Polyak averaging) is unchanged. Tests check encodings and gradients against the
//! window path to 1e-5 and a whole update on the same transitions to the same weights.
//!
//! An episode **longer than `l`** would need windows that drop its first pairs, which the
//! prefix pass does not compute: such an update fails with [`Td3Error::EpisodeTooLong`]
//! (a runner that knows its horizon checks up front with [`Td3Config::check_episode_len`]).
//! The option needs the LSTM encoder and `l > 0` ([`Td3Params::check`]). Statistically the
//! batch differs from `B` independent transitions: every transition still has the same
//! expected number of appearances (episodes are drawn uniformly), but the steps of one
//! episode come together, and the batch holds whole episodes (about, not exactly,
//! `batch_size` transitions when lengths vary). Updates are deterministic given the seed, as
//! in the window path, and the default keeps old configurations and checkpoints loading and
//! training bit for bit as before.
//!
//! # Implementation notes
//!
//! * The LSTM recurrence is a fused candle custom op with a hand-written backward pass
//!   through time. Histories are packed without padding (packed rows), so the pre-encoder
//!   layers and the LSTM input projection are single matmuls over the valid steps only, and
//!   recurrence step `s` touches only the samples whose history is still running. An empty history
//!   (`len = 0`) reads the LSTM output of the first step on the zero-padded pair, as in
//!   LSTM-TD3. Outputs and gradients agree with `candle_nn::lstm` to 1e-5 (tested), also in
//!   the every-step mode that episode batching uses. The op calls the `gemm` crate (the
//!   kernel behind candle's CPU matmul) straight on its buffers, accumulating each recurrent
//!   product into the gate pre-activations.
//! * Every fully connected layer (`x W^T + b`, with its ReLU) and the LSTM input projection
//!   are one fused custom op each, with a hand-written backward pass that makes the `gemm`
//!   calls candle's `matmul`/`t`/`broadcast_add`/`relu` would and adds in the same order:
//!   the same bits (tested) without candle's per-node temporaries, and no weight gradients
//!   for frozen layers. Adam and Polyak averaging update the variables in place. The
//!   elementwise loops are compiled for AVX2 and AVX-512 as well and picked at run time;
//!   every path gives the same bits.
//! * With the default `avx512` feature the `gemm` crate's AVX-512 kernels (`x86-v4`) serve
//!   every candle matmul of the build on CPUs that have AVX-512F, about 1.8x the AVX2
//!   throughput. They round some products differently from the AVX2 kernels, so training
//!   stays bit-reproducible on a given machine but is not bit-identical to a build without
//!   the feature (or to releases before it). The feature needs Rust 1.89;
//!   `default-features = false` builds on 1.85 with the AVX2 kernels.
//! * All randomness (initial weights: PyTorch's `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`;
//!   exploration, smoothing noise, replay sampling) comes from one seeded
//!   `rand_chacha::ChaCha8Rng`: same seed, machine and thread count give bitwise identical
//!   training. Adam is implemented here so its state can be checkpointed.
//! * Online and target networks live in separate `VarMap`s and are matched by name.
//!
//! # Checkpoints and variable names
//!
//! Checkpoints and policies are plain safetensors files (any safetensors reader opens them)
//! written through `rl-core`'s `Tensors`, with a SHA-256 digest of the contents in the
//! metadata that reading checks. [`Agent::save_checkpoint`] ([`Agent::to_tensors`]) holds
//! every weight (targets prefixed `target.`), the Adam moments (`adam.actor.m.<name>`,
//! `adam.critic.v.<name>`, ...), the replay buffer (`buffer.*`) and, as JSON under
//! [`CHECKPOINT_KEY`], the parameters, bounds, counters and RNG state.
//! [`Agent::write_policy`] writes the actor only (JSON under [`POLICY_KEY`]), read by
//! [`Policy::read`]. Weight names follow PyTorch (`weight` is `[out, in]`; LSTM gate
//! order i, f, g, o), with `<net>` one of `actor`, `critic1`, `critic2`:
//!
//! | name | layer |
//! |------|-------|
//! | `<net>.mem_pre.<k>.weight` / `.bias` | `k`-th pre-encoder `Linear` |
//! | `<net>.lstm.weight_ih_l0`, `weight_hh_l0`, `bias_ih_l0`, `bias_hh_l0` | the LSTM (`nn.LSTM` names) |
//! | `<net>.mlp_enc.weight` / `.bias` | the MLP encoder (input: window flattened, most recent pair last) |
//! | `<net>.mem_after.<k>.*`, `<net>.cur.<k>.*`, `<net>.comb.<k>.*` | the other branches |
//! | `<net>.out.weight` / `.bias` | the output layer |
//!
//! # Example
//!
//! A one-step task whose best action is `a = -o`, trained by `rl-core`'s loop:
//!
//! ```
//! use rand::{Rng, SeedableRng};
//! use rl_core::{Env, EnvSpec, RlError, Step, Trainer, TrainerParams};
//! use td3::{ActionBounds, Agent, History, Td3Params};
//!
//! struct Mirror { spec: EnvSpec, o: f32 }
//! impl Env for Mirror {
//!     type Info = ();
//!     type Error = RlError;
//!     fn spec(&self) -> &EnvSpec { &self.spec }
//!     fn reset(&mut self, seed: u64) -> Result<Vec<f32>, RlError> {
//!         self.o = rand_chacha::ChaCha8Rng::seed_from_u64(seed).random_range(-1.0..1.0);
//!         Ok(vec![self.o])
//!     }
//!     fn step(&mut self, a: &[f64]) -> Result<Step, RlError> {
//!         let reward = -(a[0] + f64::from(self.o)).powi(2);
//!         Ok(Step { observation: vec![0.0], reward, terminated: true, truncated: false, info: () })
//!     }
//! }
//!
//! let params = Td3Params {
//!     history_len: 0, // plain TD3: the task is fully observed
//!     hidden: 16,
//!     cur_layers: vec![16, 16],
//!     comb_layers: vec![16],
//!     actor_lr: 3e-3,
//!     critic_lr: 3e-3,
//!     batch_size: 32,
//!     buffer_capacity: 10_000,
//!     seed: 7,
//!     ..Td3Params::default()
//! };
//! let spec = EnvSpec { obs_dim: 1, act_dim: 1, action_low: vec![-1.0], action_high: vec![1.0], horizon: 1 };
//! let agent = Agent::new(params.check()?, 1, ActionBounds::uniform(1, -1.0, 1.0)?)?;
//! let schedule = TrainerParams {
//!     trajectories: 600, epoch_trajectories: 100, start_steps: 100, update_after: 100, update_every: 1,
//!     ..TrainerParams::default()
//! };
//! let mut trainer = Trainer::new(Mirror { spec, o: 0.0 }, agent, schedule.check()?, 0)?;
//! trainer.run(usize::MAX, &mut [])?;
//! let a = trainer.agent().export()?.act(&[0.5], &History::new(1, 1, 0))?;
//! assert!((a[0] + 0.5).abs() < 0.3, "{a:?}");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
mod adam;
mod agent;
mod batching;
mod buffer;
mod checkpoint;
mod config;
mod error;
mod kernels;
mod linear;
mod lstm;
mod nets;
mod policy;
mod seams;
mod update;

#[cfg(test)]
mod learning_tests;

pub use agent::{Agent, LearningRates, QValues, UpdateStats};
pub use buffer::{Batch, EpisodeBatch, History, ReplayBuffer, Transition};
pub use checkpoint::{CHECKPOINT_KEY, POLICY_KEY};
pub use config::{ActionBounds, Batching, EncoderKind, Td3Config, Td3Params};
pub use error::{Result, Td3Error};
pub use policy::Policy;

/// The README's example, compiled and run as a doctest so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
