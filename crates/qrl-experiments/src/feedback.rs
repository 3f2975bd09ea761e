//! Feedback GRAPE on a configuration's problem (`qrl feedback-grape`): a causal linear
//! feedback law on the observables the agent sees, trained with exact gradients through
//! the model on fresh perturbations ([`qcontrol::feedback_grape`]), then run through the
//! environment beside the sequence it corrects, doing nothing and random durations, on
//! the evaluation's perturbations.
//!
//! With `env.shots` set the law trains on observations with that many shots' noise
//! ([`qcontrol::ShotNoise`], the Gaussian approximation; a readout error is not modelled
//! in training) and is evaluated on the environment's finite-shot estimates.
//!
//! It is a model-based reference, privileged as robust GRAPE is (it knows the model and
//! the perturbation distribution): what feedback from these observables can add to an
//! open-loop sequence. An agent's result on the same problem reads against it.

use std::time::Instant;

use serde::Serialize;

use crate::config::ExperimentConfig;
use crate::error::{ExperimentError, Result};
use crate::eval::{self, EvalReport};

/// What to train: the sequence the law corrects and the training settings.
#[derive(Clone, Debug)]
pub struct FeedbackOptions {
    /// The sequence `c` (one duration per step), e.g. robust GRAPE's best.
    pub schedule: Vec<f64>,
    /// Training settings; `delta` and `shots` are replaced by the configuration's
    /// `env.delta` and `env.shots`.
    pub params: qcontrol::FeedbackGrapeParams,
    /// Train on exact expectations even when `env.shots` is set (to see what training
    /// with the shot noise buys).
    pub exact_training: bool,
    /// Threads for the training and the evaluation; `None`: every core. The numbers do
    /// not depend on it.
    pub threads: Option<usize>,
}

/// The evaluation through the environment, all on the same perturbations.
#[derive(Clone, Debug, Serialize)]
pub struct FeedbackEval {
    /// The trained law.
    pub feedback: EvalReport,
    /// The sequence alone.
    pub schedule: EvalReport,
    /// All durations 0.
    pub do_nothing: EvalReport,
    /// Uniform random durations.
    pub random: EvalReport,
}

/// What `qrl feedback-grape` writes.
#[derive(Clone, Debug, Serialize)]
pub struct FeedbackReport {
    /// `"feedback_grape"`.
    pub kind: &'static str,
    /// The observables the law reads, as the environment measures them.
    pub observables: Vec<String>,
    /// The training settings used.
    pub params: qcontrol::FeedbackGrapeParams,
    /// Trained parameters.
    pub parameters: usize,
    /// Training wall time in seconds.
    pub train_wall_s: f64,
    /// Validation curve (the law's own validation perturbations).
    pub curve: Vec<qcontrol::ValidationPoint>,
    /// The environment's evaluation seed (`eval.seed`).
    pub eval_seed: u64,
    /// The evaluation through the environment.
    pub eval: FeedbackEval,
    /// The trained law.
    pub law: qcontrol::LinearFeedback,
}

/// A [`qcontrol::LinearFeedback`] acting on the environment: its memory holds the
/// observations so far; the first, taken before any step, is not part of the law's
/// history (the initial state is fixed, so it carries nothing).
pub struct FeedbackPolicy {
    law: qcontrol::LinearFeedback,
}

impl FeedbackPolicy {
    /// Wraps `law`.
    pub fn new(law: qcontrol::LinearFeedback) -> Self {
        Self { law }
    }
}

impl rl_core::Policy for FeedbackPolicy {
    type Memory = Vec<f64>;
    type Error = qcontrol::QcontrolError;

    fn obs_dim(&self) -> usize {
        self.law.n_observables()
    }

    fn act_dim(&self) -> usize {
        1
    }

    fn new_memory(&self) -> Self::Memory {
        Vec::new()
    }

    fn remember(
        &self,
        memory: &mut Self::Memory,
        obs: &[f32],
        _action: &[f32],
    ) -> std::result::Result<(), Self::Error> {
        memory.extend(obs.iter().map(|&o| f64::from(o)));
        Ok(())
    }

    fn act_batch(
        &mut self,
        obs: &[&[f32]],
        memories: &[&Self::Memory],
    ) -> std::result::Result<Vec<Vec<f32>>, Self::Error> {
        let m = self.law.n_observables();
        obs.iter()
            .zip(memories)
            .map(|(o, mem)| {
                // The history: every observation after a step, the current one last.
                let mut history: Vec<f64> = mem.get(m..).unwrap_or(&[]).to_vec();
                if !mem.is_empty() {
                    history.extend(o.iter().map(|&x| f64::from(x)));
                }
                let t = history.len() / m.max(1);
                Ok(vec![self.law.action(t, &history)? as f32])
            })
            .collect()
    }
}

/// Trains the law on `config`'s problem and evaluates it (see the module docs), on a
/// thread pool of its own (`opts.threads`).
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming `env.action_offset` or `env.action_scale` when
/// the environment plays corrections or scaled actions (the law plays durations), naming
/// `env.observables` when the observation is not one number per observable (goal
/// conditioning), `--schedule` for a sequence of the wrong length, and `--threads` when
/// the pool cannot be built; the problem's, training's or evaluation's error.
pub fn run(config: &ExperimentConfig, opts: &FeedbackOptions) -> Result<FeedbackReport> {
    crate::threads::on_pool(opts.threads, || train_and_evaluate(config, opts))
}

/// A trained feedback law with what it read and what training cost.
#[derive(Clone, Debug)]
pub struct TrainedLaw {
    /// The observables the law reads, as the environment measures them.
    pub observables: Vec<String>,
    /// The settings it trained with (`delta` and `shots` from `[env]`).
    pub params: qcontrol::FeedbackGrapeParams,
    /// The training's result (law and validation curve).
    pub result: qcontrol::FeedbackGrapeResult,
    /// Training wall time in seconds.
    pub train_wall_s: f64,
}

/// Trains the law on `config`'s problem (on the current thread pool), without evaluating
/// it: the checks of [`run`], then [`qcontrol::feedback_grape`].
///
/// # Errors
/// As [`run`], but for the evaluation's.
pub fn train_law(config: &ExperimentConfig, opts: &FeedbackOptions) -> Result<TrainedLaw> {
    let env_cfg = crate::envs::env_config(&config.env)?;
    let ep = env_cfg.params();
    if !ep.action_offset.is_empty() {
        return Err(ExperimentError::invalid(
            "env.action_offset",
            "feedback GRAPE plays whole durations: give the sequence with --schedule instead",
        ));
    }
    if ep.action_scale != 1.0 {
        return Err(ExperimentError::invalid(
            "env.action_scale",
            "feedback GRAPE plays durations: leave it at 1",
        ));
    }
    let labels = ep.observation.observables.clone();
    if env_cfg.spec().obs_dim != labels.len() {
        return Err(ExperimentError::invalid(
            "env.observables",
            format!(
                "feedback GRAPE reads one number per observable ({}), the observation has {}",
                labels.len(),
                env_cfg.spec().obs_dim
            ),
        ));
    }
    let problem = crate::baselines::control_problem(&config.env)?;
    if opts.schedule.len() != problem.steps() {
        return Err(ExperimentError::invalid(
            "--schedule",
            format!(
                "{} durations, the problem has {} steps",
                opts.schedule.len(),
                problem.steps()
            ),
        ));
    }
    let observables = labels
        .iter()
        .map(|l| qsim::PauliString::parse(l, problem.n_qubits()))
        .collect::<qsim::Result<Vec<_>>>()
        .map_err(|e| ExperimentError::invalid("env.observables", e.to_string()))?;
    // The law trains on what it will read: with finite shots, their noise.
    let params = qcontrol::FeedbackGrapeParams {
        delta: config.env.delta,
        shots: config.env.shots.filter(|_| !opts.exact_training),
        ..opts.params.clone()
    };
    let checked = params.clone().check()?;
    let start = Instant::now();
    let result = qcontrol::feedback_grape(&problem, &observables, &opts.schedule, &checked)?;
    Ok(TrainedLaw {
        observables: labels,
        params,
        result,
        train_wall_s: start.elapsed().as_secs_f64(),
    })
}

fn train_and_evaluate(config: &ExperimentConfig, opts: &FeedbackOptions) -> Result<FeedbackReport> {
    let TrainedLaw {
        observables: labels,
        params,
        result: trained,
        train_wall_s,
    } = train_law(config, opts)?;
    let env_cfg = crate::envs::env_config(&config.env)?;
    let problem = crate::baselines::control_problem(&config.env)?;
    let e = &config.eval;
    let mut law = FeedbackPolicy::new(trained.law.clone());
    let summary = crate::run::evaluate_with_baselines(&mut law, &env_cfg, config)?;
    let mut alone = FeedbackPolicy::new(qcontrol::LinearFeedback::open_loop(
        &opts.schedule,
        labels.len(),
        problem.bounds(),
    )?);
    let schedule = eval::evaluate(
        &mut alone,
        &env_cfg,
        &config.device,
        e.trajectories,
        e.seed,
        e.batch,
    )?;
    Ok(FeedbackReport {
        kind: "feedback_grape",
        observables: labels,
        params,
        parameters: trained.law.n_parameters(),
        train_wall_s,
        curve: trained.curve,
        eval_seed: e.seed,
        eval: FeedbackEval {
            feedback: summary.agent,
            schedule,
            do_nothing: summary.do_nothing,
            random: summary.random,
        },
        law: trained.law,
    })
}

/// The `controls_of_best` of a `qrl baseline` record (JSON), the sequence feedback GRAPE
/// corrects.
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming `--schedule` when the file is not JSON or has
/// no `controls_of_best` list of numbers; its IO error.
pub fn schedule_from_record(path: &std::path::Path) -> Result<Vec<f64>> {
    let text = crate::fsio::read_to_string(path)?;
    let bad =
        |why: String| ExperimentError::invalid("--schedule", format!("{}: {why}", path.display()));
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    value
        .get("controls_of_best")
        .and_then(serde_json::Value::as_array)
        .ok_or_else(
            || bad("no controls_of_best list (a `qrl baseline` record has one)".to_owned()),
        )?
        .iter()
        .map(|v| {
            v.as_f64()
                .ok_or_else(|| bad(format!("{v} is not a number")))
        })
        .collect()
}
