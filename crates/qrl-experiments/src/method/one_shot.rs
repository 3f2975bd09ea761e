//! Training a one-shot method (everything but TD3) into a run directory.
//!
//! These methods have no checkpoint: a resumed run (`--resume`, or a sweep meeting an
//! unfinished job) checks that the configuration is the saved one and trains again from
//! the start, which gives the same numbers.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::{
    Budget, FeedbackGrapeMethod, LoadedPolicy, MethodSection, OpenLoopRecord, PolicyRecord,
    Schedule,
};
use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::fsio::{self, RunPaths};
use crate::run::{TrainOptions, TrainOutcome};

/// What a one-shot method's training left (`train.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum OneShotRecord {
    /// GRAPE or robust GRAPE.
    OpenLoop(OpenLoopRecord),
    /// linear-pg: the validation curve.
    LinearPg {
        /// Updates done.
        iterations: usize,
        /// The law's validation curve (reported, never trained on nor chosen by).
        curve: Vec<linear_pg::ValidationPoint>,
    },
    /// Feedback GRAPE: the sequence corrected and the validation curve.
    FeedbackGrape {
        /// The sequence the law corrects.
        schedule: Vec<f64>,
        /// When robust GRAPE made the sequence, its record.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        robust_grape: Option<OpenLoopRecord>,
        /// The law's validation curve (its own perturbations).
        curve: Vec<qcontrol::ValidationPoint>,
    },
}

/// Trains `config`'s one-shot method into `opts.run_dir` (see the module docs), evaluates
/// its policy when `opts.evaluate`, and writes `summary.json`.
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming `method` for TD3 (that is [`crate::run::train`])
/// and `device.command` for linear-pg (it trains on the simulator); a run directory that
/// holds another run; the method's, the environment's and the evaluation's errors.
pub fn train_one_shot(config: &ExperimentConfig, opts: &TrainOptions) -> Result<TrainOutcome> {
    if config.method.is_td3() {
        return Err(ExperimentError::invalid(
            "method",
            "td3 trains through the loop with checkpoints: use run::train",
        ));
    }
    if matches!(config.method, MethodSection::LinearPg(_)) && config.device.command.is_some() {
        return Err(ExperimentError::invalid(
            "device.command",
            "linear-pg trains on the simulated environment; evaluate its policy on a device with `qrl eval --device`",
        ));
    }
    config.validate()?;
    let env_cfg = crate::envs::env_config(&config.env)?;
    let paths = RunPaths::new(&opts.run_dir);
    let config_text = config.to_toml_string()?;
    fsio::create_dir_all(&paths.root)?;
    let _lock = fsio::RunLock::acquire(&paths.root)?;
    if opts.resume {
        crate::run::check_same_run(&paths.root, config)?;
    } else if paths.config().exists() {
        return Err(ExperimentError::invalid(
            "run directory",
            format!(
                "`{}` already holds a run; use --resume to continue it or choose another directory",
                paths.root.display()
            ),
        ));
    }
    fsio::remove_stale_temporaries(&paths.root)?;
    fsio::write_atomic(&paths.config(), config_text.as_bytes())?;

    let start = Instant::now();
    let (policy, record, mut budget) = train_method(config, &env_cfg)?;
    budget.wall_s = start.elapsed().as_secs_f64();
    fsio::write_atomic(
        &paths.policy_json(),
        serde_json::to_string_pretty(&policy)?.as_bytes(),
    )?;
    fsio::write_atomic(
        &paths.train_json(),
        serde_json::to_string_pretty(&record)?.as_bytes(),
    )?;
    let mut time = crate::run::TimeBreakdown::default();
    let eval = if opts.evaluate {
        let t = Instant::now();
        let mut loaded = LoadedPolicy::from_record(policy, env_cfg.spec().obs_dim)?;
        let summary = loaded.evaluate_with_baselines(&env_cfg, config)?;
        fsio::write_atomic(
            &paths.eval_json(),
            serde_json::to_string_pretty(&summary)?.as_bytes(),
        )?;
        time.evaluation_s = t.elapsed().as_secs_f64();
        Some(summary)
    } else {
        None
    };
    let outcome = TrainOutcome {
        run_dir: paths.root.clone(),
        finished: true,
        trajectories: usize::try_from(budget.training_episodes).unwrap_or(usize::MAX),
        updates: 0,
        shots: budget.shots,
        circuits: budget.circuits,
        wall_s: budget.wall_s,
        time,
        last_epoch_metric: None,
        selection: None,
        eval,
        plots: Vec::new(),
        budget: Some(budget),
    };
    fsio::write_atomic(
        &paths.summary_json(),
        serde_json::to_string_pretty(&outcome)?.as_bytes(),
    )?;
    Ok(outcome)
}

/// Trains the method: its policy, its record and its budget (wall time left at 0).
pub(crate) fn train_method(
    config: &ExperimentConfig,
    env_cfg: &qenv::EnvConfig,
) -> Result<(PolicyRecord, OneShotRecord, Budget)> {
    let method = &config.method;
    let mut budget = Budget {
        method: method.kind().to_owned(),
        access: method.access(),
        ..Budget::default()
    };
    match method {
        MethodSection::Td3 {} => unreachable!("refused by train_one_shot"),
        MethodSection::Grape(g) => {
            let r = super::optimise_open_loop(config, g.runs, None, g.max_iters, g.model)?;
            budget.model_evaluations = r.model_evaluations;
            Ok(open_loop(r, budget))
        }
        MethodSection::RobustGrape(g) => {
            let r =
                super::optimise_open_loop(config, g.runs, Some(g.members), g.max_iters, g.model)?;
            budget.model_evaluations = r.model_evaluations;
            Ok(open_loop(r, budget))
        }
        MethodSection::LinearPg(p) => {
            let params = linear_pg::LinearPgParams {
                seed: config.seed,
                ..p.clone()
            };
            let (trained, _) = crate::linear_pg::train_law(env_cfg, &params, |_| {})?;
            budget.training_episodes = trained.trajectories;
            budget.validation_episodes = (trained.curve.len() * params.validation) as u64;
            budget.shots = trained.samples_used;
            Ok((
                PolicyRecord::LinearPg {
                    law: trained.policy,
                },
                OneShotRecord::LinearPg {
                    iterations: params.iterations,
                    curve: trained.curve,
                },
                budget,
            ))
        }
        MethodSection::Tqa(t) => {
            let r = super::optimise_tqa(config, None, t.model)?;
            budget.model_evaluations = r.model_evaluations;
            Ok(open_loop(r, budget))
        }
        MethodSection::RobustTqa(g) => {
            let r = super::optimise_tqa(config, Some((g.members, g.max_iters)), g.model)?;
            budget.model_evaluations = r.model_evaluations;
            Ok(open_loop(r, budget))
        }
        MethodSection::FeedbackGrape(f) => feedback(config, f, budget),
    }
}

fn open_loop(r: OpenLoopRecord, budget: Budget) -> (PolicyRecord, OneShotRecord, Budget) {
    (
        PolicyRecord::Sequence {
            durations: r.controls.clone(),
        },
        OneShotRecord::OpenLoop(r),
        budget,
    )
}

fn feedback(
    config: &ExperimentConfig,
    f: &FeedbackGrapeMethod,
    mut budget: Budget,
) -> Result<(PolicyRecord, OneShotRecord, Budget)> {
    let (schedule, robust) = match &f.schedule {
        Some(Schedule::Durations(d)) => (d.clone(), None),
        Some(Schedule::File(path)) => (schedule_from_file(path)?, None),
        None => {
            let g = &f.robust_grape;
            let r =
                super::optimise_open_loop(config, g.runs, Some(g.members), g.max_iters, g.model)?;
            budget.model_evaluations += r.model_evaluations;
            (r.controls.clone(), Some(r))
        }
    };
    let mut params = f.params(config.env.delta, config.env.shots);
    params.seed = config.seed;
    let opts = crate::feedback::FeedbackOptions {
        schedule: schedule.clone(),
        params,
        exact_training: f.exact_training,
        threads: None,
    };
    let trained = crate::feedback::train_law(config, &opts)?;
    budget.model_evaluations += (f.iterations as u64).saturating_mul(f.batch as u64);
    budget.validation_episodes = (trained.result.curve.len() * f.validation) as u64;
    Ok((
        PolicyRecord::FeedbackGrape {
            law: trained.result.law,
        },
        OneShotRecord::FeedbackGrape {
            schedule,
            robust_grape: robust,
            curve: trained.result.curve,
        },
        budget,
    ))
}

/// The durations of a `qrl baseline` record or of an open-loop run directory.
fn schedule_from_file(path: &std::path::Path) -> Result<Vec<f64>> {
    if path.is_dir() {
        let record = PolicyRecord::read(path)?;
        return match record {
            PolicyRecord::Sequence { durations } => Ok(durations),
            _ => Err(ExperimentError::invalid(
                "method.schedule",
                format!("`{}` holds a feedback law, not a sequence", path.display()),
            )),
        };
    }
    crate::feedback::schedule_from_record(path)
}
