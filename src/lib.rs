//! # robust-qrl
//!
//! Robust quantum control by reinforcement learning from partial observations
//! (Jiang, Pan, Wu, Gao, Dong, arXiv 2206.14420), in Rust.
//!
//! This facade re-exports the workspace's crates; depend on a single one of them when that
//! is all you need:
//!
//! * [`rl_core`]: the seams (environment, policy, agent, persistence traits) and the one
//!   training loop and evaluation written over them.
//! * [`qsim`]: pure- and mixed-state simulation (states, Pauli strings, Hamiltonians,
//!   propagators, T1/T2 Lindblad steps).
//! * [`qenv`]: POMDP control environments with partial, noise-masked or finite-shot
//!   observations and observation-only rewards.
//! * [`td3`]: memory-based TD3 (LSTM-TD3) for any POMDP with continuous actions.
//! * [`drl`]: deep Q-learning and REINFORCE for discrete actions (the deep-RL baselines of
//!   Tables 1-2).
//! * [`linear_pg`]: model-free policy gradient for causal linear feedback laws on the
//!   observation history, for any environment with continuous actions.
//! * [`qcontrol`]: model-based baselines on the same problems (GRAPE, ensemble-robust
//!   GRAPE, SGD, Krotov, TQA, feedback GRAPE).
//! * [`qdevice`]: devices behind the environments, in a child process speaking a JSON-lines
//!   protocol (hardware, or the Qiskit Aer reference device).
//! * [`qrl_experiments`]: the training loop, evaluation, presets, the `qrl` command line,
//!   logs and plots.
//!
//! The main job is `cargo run --example qaoa6`; see the README.

pub use drl;
pub use linear_pg;
pub use qcontrol;
pub use qdevice;
pub use qenv;
pub use qrl_experiments;
pub use qsim;
pub use rl_core;
pub use td3;
