//! # qrl-experiments
//!
//! The experiment layer of the robust quantum RL workspace: it wires the POMDP
//! environments of [`qenv`] to the memory-based TD3 agent of [`td3`] and is the only crate
//! that touches the outside world (files, command line, logs, plots).
//!
//! * [`run::Trainer`] is `rl-core`'s training loop (the paper's Algorithm 1, owned once
//!   there) on the paper's environment and agent: act with exploration noise
//!   `a_t = mu(o_t, h_t) + eps`, `eps ~ N(0, 0.1)`, step the environment
//!   `|psi_{t+1}> = exp(-i a_t H_k(d)) |psi_t>`, store `(o_t, a_t, r_t, o_{t+1}, f_t)`, update
//!   the agent, reset at the end of each trajectory. Logging, progress and checkpoints are
//!   `rl_core::Observer`s or live in [`run`].
//! * [`eval::evaluate`] runs a policy without noise over many trajectories with fresh
//!   perturbations (batched environments) and reports the privileged metric (fidelity
//!   `|<psi_T|psi_f>|^2` or approximation ratio `R = 1 - (E - E_min)/(E_max - E_min)`) beside
//!   the do-nothing and random-duration baselines on the same perturbations.
//! * [`config`] and [`presets`]: every experiment of the paper as a TOML preset, any field
//!   overridable (`--set agent.actor_lr=1e-4`), unknown keys rejected by name.
//! * [`run::train`]: a run directory with the resolved config, a JSONL log, a CSV summary,
//!   resumable checkpoints (written atomically; a resume may extend `train.trajectories`)
//!   and PNG/SVG plots.
//! * [`sweep`] and [`report`]: grids split into shards (Slurm job arrays) and merged tables.
//! * [`baselines`]: the model-based methods of [`qcontrol`] (GRAPE, ensemble-robust GRAPE,
//!   SGD, Krotov, TQA) on exactly the problem a preset describes, and (through [`deep`])
//!   the deep-RL baselines of Tables 1-2, deep Q-learning and policy gradient from [`drl`],
//!   with full-state observations and a discrete set of durations.
//! * [`diagnose`]: a trained agent's critics against the known model (values against the
//!   return-to-go, action gradients against the true ones) on a replayed episode.
//!
//! ```no_run
//! use qrl_experiments::{presets, run};
//!
//! let config = presets::load("single_qubit_quick", &["train.trajectories=200".into()])?;
//! let outcome = run::train(&config, &run::TrainOptions::new("runs/demo"))?;
//! if let Some(eval) = &outcome.eval {
//!     println!("fidelity {:.4} ± {:.4}", eval.agent.mean, eval.agent.std);
//! }
//! # Ok::<(), qrl_experiments::ExperimentError>(())
//! ```

pub mod baselines;
pub mod compare;
pub mod config;
pub mod custom;
pub mod deep;
pub mod diagnose;
pub mod envs;
pub mod error;
pub mod eval;
pub mod feedback;
pub mod fsio;
pub mod legacy;
pub mod linear_pg;
pub mod method;
pub mod observers;
pub mod plot;
pub mod presets;
pub mod report;
pub mod rollout;
pub mod run;
pub mod selection;
pub mod sweep;
pub mod threads;

pub use config::{
    EnvPreset, EnvSection, EvalSection, ExperimentConfig, LrSchedule, SelectBy, TrainSection,
};
pub use error::{ExperimentError, Result};
pub use eval::{EvalReport, RandomPolicy, ZeroPolicy};
pub use observers::Verbosity;
pub use rl_core::{EpochRecord, Observer, StepEvent, TrajectoryRecord};
pub use run::{EvalSummary, TimeBreakdown, TrainOptions, TrainOutcome, Trainer};

/// The README's example, compiled and run as a doctest so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
