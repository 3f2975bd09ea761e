//! The model-free linear feedback agent on a configuration's problem (`qrl linear-pg`):
//! a causal linear law on the observations, trained by antithetic policy gradient from
//! the environment's observations and rewards alone ([`linear_pg::train`]), then
//! evaluated through the environment beside doing nothing and random actions on the
//! evaluation's perturbations.
//!
//! With corrections to a reference sequence (`env.action_offset`, bounds around 0) the
//! untrained law plays that sequence, so "doing nothing" is the sequence alone and the
//! record shows what the learnt feedback adds to it. Open systems and finite shots work
//! as they do for any agent: the law only sees what the environment shows.

use std::time::Instant;

use serde::Serialize;

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::eval::EvalReport;

/// What to train.
#[derive(Clone, Debug)]
pub struct LinearPgOptions {
    /// A sequence to correct (one duration per step, e.g. robust GRAPE's): replaces
    /// `env.action_offset`, so the actions become corrections to it. `None`: the
    /// configuration's own.
    pub schedule: Option<Vec<f64>>,
    /// Training settings.
    pub params: linear_pg::LinearPgParams,
    /// Threads for the training and the evaluation; `None`: every core. The numbers do
    /// not depend on it.
    pub threads: Option<usize>,
}

/// The evaluation through the environment, all on the same perturbations.
#[derive(Clone, Debug, Serialize)]
pub struct LinearPgEval {
    /// The trained law.
    pub agent: EvalReport,
    /// All actions 0 (with `env.action_offset`: the reference sequence alone).
    pub do_nothing: EvalReport,
    /// Uniform random actions in the bounds.
    pub random: EvalReport,
}

/// What `qrl linear-pg` writes.
#[derive(Clone, Debug, Serialize)]
pub struct LinearPgReport {
    /// `"linear_pg"`.
    pub kind: &'static str,
    /// The observables the law reads, as the environment measures them.
    pub observables: Vec<String>,
    /// Whether the actions are corrections to `env.action_offset`.
    pub residual: bool,
    /// The training settings used.
    pub params: linear_pg::LinearPgParams,
    /// Trained weights.
    pub parameters: usize,
    /// Training episodes (validation not counted).
    pub trajectories: u64,
    /// Measurement shots the training episodes used (0 with exact expectations).
    pub shots_used: u64,
    /// Training wall time in seconds, validation included.
    pub train_wall_s: f64,
    /// Validation curve (the law's own validation episodes; the fidelity is reported,
    /// never trained on).
    pub curve: Vec<linear_pg::ValidationPoint>,
    /// The environment's evaluation seed (`eval.seed`).
    pub eval_seed: u64,
    /// The evaluation through the environment.
    pub eval: LinearPgEval,
    /// The trained law.
    pub policy: linear_pg::LinearPolicy,
}

/// Trains the law on the environment `env_cfg` describes (on the current thread pool),
/// returning it with the training's wall time in seconds.
///
/// # Errors
/// The settings' and the environment's errors.
pub fn train_law(
    env_cfg: &qenv::EnvConfig,
    params: &linear_pg::LinearPgParams,
    progress: impl FnMut(&linear_pg::ValidationPoint),
) -> Result<(linear_pg::LinearPgResult, f64)> {
    let checked = params.clone().check()?;
    let start = Instant::now();
    let trained = linear_pg::train(
        || qenv::ControlEnv::new(env_cfg.clone()),
        &checked,
        progress,
    )?;
    Ok((trained, start.elapsed().as_secs_f64()))
}

/// Trains the law on `config`'s environment and evaluates it (see the module docs), on a
/// thread pool of its own (`opts.threads`); `progress` sees each validation.
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming `device.command` (training runs on the
/// simulator; evaluate a law on a device through the policy seam), `--schedule` for a
/// sequence of the wrong length and `--threads` when the pool cannot be built; the
/// settings', the environment's and the evaluation's errors.
pub fn run(
    config: &ExperimentConfig,
    opts: &LinearPgOptions,
    progress: impl FnMut(&linear_pg::ValidationPoint) + Send,
) -> Result<LinearPgReport> {
    crate::threads::on_pool(opts.threads, || train_and_evaluate(config, opts, progress))
}

fn train_and_evaluate(
    config: &ExperimentConfig,
    opts: &LinearPgOptions,
    progress: impl FnMut(&linear_pg::ValidationPoint),
) -> Result<LinearPgReport> {
    if config.device.command.is_some() {
        return Err(ExperimentError::invalid(
            "device.command",
            "linear-pg trains on the simulated environment; leave the device out",
        ));
    }
    let mut config = config.clone();
    if let Some(schedule) = &opts.schedule {
        let steps = crate::envs::env_config(&config.env)?.spec().horizon;
        if schedule.len() != steps {
            return Err(ExperimentError::invalid(
                "--schedule",
                format!(
                    "{} durations, the problem has {steps} steps",
                    schedule.len()
                ),
            ));
        }
        config.env.action_offset = Some(schedule.clone());
        config.env.tqa_offset_dt = None;
    }
    let config = &config;
    let env_cfg = crate::envs::env_config(&config.env)?;
    let ep = env_cfg.params();
    let (trained, train_wall_s) = train_law(&env_cfg, &opts.params, progress)?;
    let mut law = trained.policy.clone();
    let summary = crate::run::evaluate_with_baselines(&mut law, &env_cfg, config)?;
    Ok(LinearPgReport {
        kind: "linear_pg",
        observables: ep.observation.observables.clone(),
        residual: !ep.action_offset.is_empty(),
        params: opts.params.clone(),
        parameters: trained.policy.n_parameters(),
        trajectories: trained.trajectories,
        shots_used: trained.samples_used,
        train_wall_s,
        curve: trained.curve,
        eval_seed: config.eval.seed,
        eval: LinearPgEval {
            agent: summary.agent,
            do_nothing: summary.do_nothing,
            random: summary.random,
        },
        policy: trained.policy,
    })
}
