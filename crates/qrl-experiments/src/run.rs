//! Whole runs on disk: `train` (with checkpoints and `--resume`), evaluation of a saved
//! policy, and the outputs of a run directory.
//!
//! A run directory holds `config.toml` (the resolved configuration), `log.jsonl`
//! (trajectories and epochs), `epochs.csv`, `checkpoint.safetensors` (agent, replay buffer
//! and counters in one atomically written safetensors file with a SHA-256 digest:
//! everything needed to continue bit for bit), `policy.safetensors` (actor only),
//! `eval.json`, `summary.json` and the plots (`training.png`/`.svg`,
//! `eval_hist.png`/`.svg`); with policy selection (`train.select_every`),
//! `selection.json` and `policy_last.safetensors` too ([`crate::selection`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::config::ExperimentConfig;
use crate::envs;
use crate::error::{ExperimentError, Result};

use rl_core::{Observer, Tensors, TrainState, splitmix64};

use crate::eval::{self, EvalReport, RandomPolicy, ZeroPolicy};
use crate::fsio::{self, RunPaths};
use crate::observers::{ConsoleProgress, CsvSummary, JsonlLogger, Verbosity};
use crate::plot::{self, Labels, Point, Series};
use crate::selection::{SelectionRecord, Selector};

/// The training run of the `qrl` application: the paper's environment and agent in
/// `rl-core`'s loop.
pub type Trainer = rl_core::Trainer<envs::AppEnv, td3::Agent>;

/// How a training run is carried out (not part of the experiment's configuration).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainOptions {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Continue the run in `run_dir` from its last checkpoint. The configuration must
    /// equal the saved one except, possibly, `train.trajectories`: a larger value extends
    /// the run (finished or not; the saved configuration is updated), a value below the
    /// trajectories already done is refused. Learning-rate schedules follow the new
    /// length from the resumed trajectory on.
    pub resume: bool,
    /// What to print.
    pub verbosity: Verbosity,
    /// Evaluate the trained policy (and the sanity baselines) at the end.
    pub evaluate: bool,
    /// Stop after this many trajectories in this invocation (a checkpoint is written), as if
    /// the process had been killed; used by tests and for time-boxed jobs.
    pub stop_after: Option<usize>,
    /// With [`TrainOptions::resume`]: when the run stopped before its first checkpoint,
    /// train it again from the start in the same directory (otherwise that is an error).
    pub restart: bool,
}

impl TrainOptions {
    /// Default options for a run directory.
    pub fn new(run_dir: impl Into<PathBuf>) -> Self {
        Self {
            run_dir: run_dir.into(),
            resume: false,
            verbosity: Verbosity::Normal,
            evaluate: true,
            stop_after: None,
            restart: false,
        }
    }
}

/// Evaluation of the trained agent beside the sanity baselines, on the same perturbations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// The trained policy, without exploration noise.
    pub agent: EvalReport,
    /// All durations 0.
    pub do_nothing: EvalReport,
    /// Uniformly random durations in the action bounds.
    pub random: EvalReport,
}

/// What `train` produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainOutcome {
    /// The run directory.
    pub run_dir: PathBuf,
    /// Whether all configured trajectories are done (false after `stop_after`).
    pub finished: bool,
    /// Trajectories completed.
    pub trajectories: usize,
    /// Agent updates done.
    pub updates: u64,
    /// Measurement shots consumed during training.
    pub shots: u64,
    /// Circuits (preparation, replay, measurement) run by this invocation: one per
    /// estimated observable with shots on the simulator, what the device reported on a
    /// device, 0 for exact observations.
    #[serde(default)]
    pub circuits: u64,
    /// Wall-clock seconds of training, summed over resumed invocations.
    pub wall_s: f64,
    /// Where the time went: the training loop's phases summed over resumed invocations,
    /// checkpoints, plots and evaluation of this invocation.
    #[serde(default)]
    pub time: TimeBreakdown,
    /// The last epoch's mean metric.
    pub last_epoch_metric: Option<f64>,
    /// The policy selection's rounds and choice, when `train.select_every` is set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<SelectionRecord>,
    /// The evaluation, when it ran.
    pub eval: Option<EvalSummary>,
    /// Files written for the figures.
    pub plots: Vec<PathBuf>,
    /// What the method spent and read ([`crate::method::Budget`]); absent in summaries
    /// written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<crate::method::Budget>,
}

/// Where a run's time went, in seconds ([`TrainOutcome::time`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TimeBreakdown {
    /// Agent updates (summed over resumed invocations, as the rest of the training loop).
    pub updates_s: f64,
    /// Choosing actions.
    pub acting_s: f64,
    /// Resetting and stepping the environment (the simulator or the device).
    pub environment_s: f64,
    /// Storing transitions in the replay buffer and advancing the episode memory.
    pub recording_s: f64,
    /// Logs, progress and per-epoch files.
    pub logging_s: f64,
    /// Writing checkpoints and the policy (this invocation).
    pub checkpoints_s: f64,
    /// The evaluation with its baselines (this invocation).
    pub evaluation_s: f64,
    /// Drawing the plots (this invocation).
    pub plots_s: f64,
    /// Scoring policies on validation perturbations (`train.select_every`; this invocation).
    pub validation_s: f64,
}

impl std::fmt::Display for TimeBreakdown {
    /// One line: `updates 120 s, acting 9.1 s, ...`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "updates {:.0} s, acting {:.1} s, environment {:.1} s, replay buffer {:.1} s, logs {:.1} s, checkpoints {:.1} s",
            self.updates_s,
            self.acting_s,
            self.environment_s,
            self.recording_s,
            self.logging_s,
            self.checkpoints_s,
        )?;
        if self.validation_s > 0.0 {
            write!(f, ", validation {:.1} s", self.validation_s)?;
        }
        write!(
            f,
            "; evaluation {:.1} s, plots {:.1} s",
            self.evaluation_s, self.plots_s
        )
    }
}

/// Metadata key of the checkpoint's layout version.
const FORMAT_KEY: &str = "qrl.format";
/// Metadata key of the length of `log.jsonl` when the checkpoint was written.
const LOG_BYTES_KEY: &str = "qrl.log_bytes";
/// Metadata key of the digest of the run's configuration ([`config_digest`]).
const CONFIG_DIGEST_KEY: &str = "qrl.config_digest";
/// The layout version this crate writes and reads.
const CHECKPOINT_FORMAT: &str = "2";

/// The agent a configuration describes, for an environment of the given sizes. With
/// `agent.batching = "episodes"` the environment's horizon must not exceed
/// `agent.history_len` ([`td3::Td3Error::EpisodeTooLong`] otherwise).
pub fn build_agent(config: &ExperimentConfig, spec: &qenv::EnvSpec) -> Result<td3::Agent> {
    let mut params = config.agent.clone();
    // The run seed drives everything; the agent's stream is derived from it.
    params.seed = splitmix64(config.seed ^ 0xA6E7);
    let bounds = td3::ActionBounds {
        low: spec.action_low.iter().map(|&x| x as f32).collect(),
        high: spec.action_high.iter().map(|&x| x as f32).collect(),
    };
    let checked = params.check()?;
    // Episode batching needs whole episodes within the history: refuse before training.
    checked.check_episode_len(spec.horizon)?;
    Ok(td3::Agent::new(checked, spec.obs_dim, bounds)?)
}

/// Trains (or resumes) the run described by `config` in `opts.run_dir`, with the method
/// of its `[method]` table: TD3 through the loop below, any other kind in one shot
/// ([`crate::method::train_one_shot`]).
pub fn train(config: &ExperimentConfig, opts: &TrainOptions) -> Result<TrainOutcome> {
    if !config.method.is_td3() {
        return crate::method::train_one_shot(config, opts);
    }
    let paths = RunPaths::new(&opts.run_dir);
    // Everything that can be refused is refused before a file is touched.
    config.validate()?;
    let env_cfg = envs::env_config(&config.env)?;
    let spec = env_cfg.spec().clone();
    let env = envs::make_env(&env_cfg, &config.device)?;
    let config_text = config.to_toml_string()?;
    let loop_config = config.train.trainer_config()?;
    let fresh = |env| -> Result<Trainer> {
        Ok(Trainer::new(
            env,
            build_agent(config, &spec)?,
            loop_config.clone(),
            config.seed,
        )?)
    };
    let (mut trainer, log_keep, _lock, mut selector) = if opts.resume {
        refuse_old_layout(&paths)?;
        let lock = fsio::RunLock::acquire(&paths.root)?;
        fsio::remove_stale_temporaries(&paths.root)?;
        let saved_text = fsio::read_to_string(&paths.config())?;
        let saved = ExperimentConfig::from_toml_str(
            &paths.config().display().to_string(),
            &saved_text,
            &[],
        )?;
        // The one change a resume accepts is a new training length (extending a run);
        // everything else must match the saved configuration.
        let mut same_length = saved.clone();
        same_length.train.trajectories = config.train.trajectories;
        if &same_length != config {
            return Err(ExperimentError::ResumeMismatch {
                path: paths.root.clone(),
                detail: first_difference(&same_length.to_toml_string()?, &config_text),
            });
        }
        let extended = saved.train.trajectories != config.train.trajectories;
        if paths.checkpoint().exists() {
            let (ck, log_bytes) = load_checkpoint(&paths.checkpoint())?;
            check_checkpoint_owner(&ck, config, &paths.checkpoint())?;
            let done = ck
                .json::<TrainState>(rl_core::STATE_KEY)
                .map_err(|e| malformed(&paths.checkpoint(), e))?
                .trajectories_done;
            if config.train.trajectories < done {
                return Err(ExperimentError::invalid(
                    "train.trajectories",
                    format!(
                        "the run in `{}` has done {done} trajectories already; a resume can extend it, not shorten it below that",
                        paths.root.display()
                    ),
                ));
            }
            if extended {
                fsio::write_atomic(&paths.config(), config_text.as_bytes())?;
            }
            (
                Trainer::restore(env, &ck, loop_config.clone(), config.seed)?,
                Some(log_bytes),
                lock,
                Selector::restore(config, &ck).map_err(|e| malformed(&paths.checkpoint(), e))?,
            )
        } else if opts.restart {
            // Stopped before its first checkpoint, and asked to start over in place.
            if extended {
                fsio::write_atomic(&paths.config(), config_text.as_bytes())?;
            }
            (fresh(env)?, Some(0), lock, Selector::new(config))
        } else {
            return Err(ExperimentError::Malformed {
                path: paths.checkpoint(),
                message: "missing: the run stopped before its first checkpoint, so there is nothing to continue; pass --restart to train it again from the start in the same directory".to_owned(),
            });
        }
    } else {
        let trainer = fresh(env)?;
        fsio::create_dir_all(&paths.root)?;
        let lock = fsio::RunLock::acquire(&paths.root)?;
        if paths.config().exists() {
            return Err(ExperimentError::invalid(
                "run directory",
                format!(
                    "`{}` already holds a run; use --resume to continue it or choose another directory",
                    paths.root.display()
                ),
            ));
        }
        fsio::write_atomic(&paths.config(), config_text.as_bytes())?;
        (trainer, Some(0), lock, Selector::new(config))
    };

    let metric_name = envs::metric_name(&config.env);
    let mut log = JsonlLogger::open(&paths.log(), log_keep, config.train.log_trajectories)?;
    let mut csv = CsvSummary::open(&paths.epochs_csv(), &trainer.state().epochs)?;
    let mut progress = ConsoleProgress::new(
        config.train.trajectories,
        trainer.state().trajectories_done,
        opts.verbosity,
        metric_name,
    );
    let budget = opts.stop_after.unwrap_or(usize::MAX);
    let mut done_now = 0usize;
    let mut time = TimeBreakdown::default();
    let chunk = if config.train.checkpoint_every == 0 {
        usize::MAX
    } else {
        config.train.checkpoint_every
    };
    let every = config.train.select_every;
    let mut since_checkpoint = 0usize;
    while !trainer.is_finished() && done_now < budget {
        let before = trainer.state().trajectories_done;
        let mut n = (chunk - since_checkpoint).min(budget - done_now);
        if selector.is_some() {
            // Stop at the next validation round too.
            n = n.min(every - before % every);
        }
        {
            let mut observers: [&mut dyn Observer; 3] = [&mut log, &mut csv, &mut progress];
            trainer.run(n, &mut observers)?;
        }
        let done = trainer.state().trajectories_done;
        done_now += done - before;
        since_checkpoint += done - before;
        if let Some(sel) = selector.as_mut()
            && sel.due(every, done, trainer.is_finished())
        {
            let t = Instant::now();
            validate(sel, &trainer, &env_cfg, config, &paths)?;
            time.validation_s += t.elapsed().as_secs_f64();
        }
        if since_checkpoint >= chunk || trainer.is_finished() || done_now >= budget {
            let t = Instant::now();
            save_checkpoint(&trainer, selector.as_ref(), &paths, &mut log, config)?;
            time.checkpoints_s += t.elapsed().as_secs_f64();
            since_checkpoint = 0;
        }
    }
    progress.finish();

    let finished = trainer.is_finished();
    let mut plots = Vec::new();
    let mut eval_summary = None;
    if finished {
        let t = Instant::now();
        let mut last = Vec::new();
        trainer.agent().write_policy(&mut last)?;
        let mut policy_bytes = stamp(&last, config)?;
        if let Some(best) = selector.as_ref().and_then(Selector::best_policy) {
            fsio::write_atomic(&paths.policy_last(), &policy_bytes)?;
            policy_bytes = stamp(&best.to_bytes()?, config)?;
        }
        fsio::write_atomic(&paths.policy(), &policy_bytes)?;
        time.checkpoints_s += t.elapsed().as_secs_f64();
        let t = Instant::now();
        plots.extend(training_plot(
            &paths,
            trainer.state(),
            metric_name,
            &config.name,
        )?);
        time.plots_s += t.elapsed().as_secs_f64();
        if opts.evaluate {
            let t = Instant::now();
            let mut policy = td3::Policy::read(policy_bytes.as_slice())?;
            let summary = evaluate_with_baselines(&mut policy, &env_cfg, config)?;
            fsio::write_atomic(
                &paths.eval_json(),
                serde_json::to_string_pretty(&summary)?.as_bytes(),
            )?;
            time.evaluation_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            plots.extend(plot::histogram_plot(
                &paths.plot_stem("eval_hist"),
                &Labels {
                    title: format!(
                        "{}: {} over {} evaluation trajectories",
                        config.name, metric_name, summary.agent.n
                    ),
                    x: metric_name.to_owned(),
                    y: "trajectories".to_owned(),
                },
                &summary.agent.histogram,
            )?);
            time.plots_s += t.elapsed().as_secs_f64();
            eval_summary = Some(summary);
        }
    }
    let state = trainer.state();
    let budget = td3_budget(
        config,
        state,
        trainer.env().circuits_total(),
        selector.as_ref(),
    );
    let loop_time = state.time;
    time.updates_s = loop_time.update_s;
    time.acting_s = loop_time.act_s;
    time.environment_s = loop_time.env_s;
    time.recording_s = loop_time.record_s;
    time.logging_s = loop_time.observers_s;
    let outcome = TrainOutcome {
        run_dir: paths.root.clone(),
        finished,
        trajectories: state.trajectories_done,
        updates: trainer.agent().updates_done(),
        shots: state.shots,
        circuits: trainer.env().circuits_total(),
        wall_s: state.wall_s,
        time,
        last_epoch_metric: state.epochs.last().map(|e| e.mean_metric),
        selection: selector.map(|s| s.record),
        eval: eval_summary,
        plots,
        budget: Some(budget),
    };
    fsio::write_atomic(
        &paths.summary_json(),
        serde_json::to_string_pretty(&outcome)?.as_bytes(),
    )?;
    Ok(outcome)
}

/// What a TD3 run spent: its trajectories, the selection's validation episodes and their
/// shots, and whether the selection read the privileged metric.
fn td3_budget(
    config: &ExperimentConfig,
    state: &TrainState,
    circuits: u64,
    selector: Option<&Selector>,
) -> crate::method::Budget {
    let rounds = selector.map_or(&[][..], |s| s.record.rounds.as_slice());
    crate::method::Budget {
        method: config.method.kind().to_owned(),
        training_episodes: state.trajectories_done as u64,
        validation_episodes: (rounds.len() * config.train.select_trajectories) as u64,
        shots: state.shots + rounds.iter().map(|r| r.shots).sum::<u64>(),
        circuits,
        model_evaluations: 0,
        wall_s: state.wall_s,
        access: crate::method::Access {
            privileged_selection: selector.is_some()
                && config.train.select_by == crate::config::SelectBy::Metric,
            ..crate::method::Access::default()
        },
    }
}

/// Scores the trainer's current policy for the selection and writes `selection.json`.
fn validate(
    selector: &mut Selector,
    trainer: &Trainer,
    env_cfg: &qenv::EnvConfig,
    config: &ExperimentConfig,
    paths: &RunPaths,
) -> Result<()> {
    let done = trainer.state().trajectories_done;
    selector.score(trainer.agent().policy_tensors()?, done, env_cfg, config)?;
    fsio::write_atomic(
        &paths.selection_json(),
        serde_json::to_string_pretty(&selector.record)?.as_bytes(),
    )
}

/// SHA-256 (hex) of the configuration as TOML with `train.trajectories` left out (a resume
/// may extend a run): what ties a checkpoint to the run that wrote it.
fn config_digest(config: &ExperimentConfig) -> Result<String> {
    use sha2::{Digest, Sha256};
    let mut c = config.clone();
    c.train.trajectories = 0;
    let digest = Sha256::digest(c.to_toml_string()?.as_bytes());
    Ok(digest.iter().map(|b| format!("{b:02x}")).collect())
}

/// Refuses a checkpoint written by another run (copied in from a run of another seed,
/// strength, ...): its recorded configuration digest differs from this run's. Checkpoints
/// written before the digest was recorded are taken as they are.
fn check_checkpoint_owner(ck: &Tensors, config: &ExperimentConfig, path: &Path) -> Result<()> {
    check_owner(
        ck,
        config,
        path,
        "a checkpoint copied from another run would continue that run; restore this run's checkpoint or train again with --restart",
    )
}

/// Refuses `t` (read from `path`) when its recorded configuration digest is not
/// `config`'s; `why` says what taking it would do. Files without a digest pass.
fn check_owner(t: &Tensors, config: &ExperimentConfig, path: &Path, why: &str) -> Result<()> {
    let Ok(recorded) = t.meta(CONFIG_DIGEST_KEY) else {
        return Ok(());
    };
    if recorded != config_digest(config)? {
        return Err(malformed(
            path,
            format!(
                "written by another run (its configuration digest is not this run's config.toml's): {why}"
            ),
        ));
    }
    Ok(())
}

/// A policy file's bytes with the run's configuration digest in its metadata, so that
/// `qrl eval` can refuse a policy copied in from another run.
fn stamp(policy: &[u8], config: &ExperimentConfig) -> Result<Vec<u8>> {
    let mut t = Tensors::from_bytes(policy)?;
    t.set_meta(CONFIG_DIGEST_KEY, config_digest(config)?);
    Ok(t.to_bytes()?)
}

/// Refuses the policy file at `path` when it was written by another run than the one whose
/// saved configuration is `config` (files written before the digest was recorded are
/// taken as they are).
///
/// # Errors
/// [`ExperimentError::Malformed`] naming the file; its IO and format errors.
pub fn check_policy_owner(path: &Path, config: &ExperimentConfig) -> Result<()> {
    let t = Tensors::from_bytes(&fsio::read(path)?).map_err(|e| malformed(path, e))?;
    check_owner(
        &t,
        config,
        path,
        "evaluating it here would report another run's policy under this run's name",
    )
}

fn save_checkpoint(
    trainer: &Trainer,
    selector: Option<&Selector>,
    paths: &RunPaths,
    log: &mut JsonlLogger,
    config: &ExperimentConfig,
) -> Result<()> {
    let mut ck = trainer.checkpoint()?;
    if let Some(sel) = selector {
        sel.save_into(&mut ck)?;
    }
    mark_checkpoint(&mut ck, log.flush()?);
    ck.set_meta(CONFIG_DIGEST_KEY, config_digest(config)?);
    // One file, one atomic write: agent, buffer and counters can never come from
    // different moments, whatever kills the process.
    fsio::write_atomic(&paths.checkpoint(), &ck.to_bytes()?)
}

/// Adds the application's metadata to a trainer checkpoint: the layout version and the
/// length of `log.jsonl` it goes with.
pub(crate) fn mark_checkpoint(ck: &mut Tensors, log_bytes: u64) {
    ck.set_meta(FORMAT_KEY, CHECKPOINT_FORMAT);
    ck.set_meta(LOG_BYTES_KEY, log_bytes.to_string());
}

fn malformed(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Malformed {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

/// Checks that the run in `run_dir` was made with exactly `config` (a sweep skips a
/// finished job only then).
///
/// # Errors
/// [`ExperimentError::ResumeMismatch`] naming the first differing line; the errors of
/// reading the saved configuration.
pub fn check_same_run(run_dir: &Path, config: &ExperimentConfig) -> Result<()> {
    let paths = RunPaths::new(run_dir);
    let text = fsio::read_to_string(&paths.config())?;
    let saved = ExperimentConfig::from_toml_str(&paths.config().display().to_string(), &text, &[])?;
    if &saved != config {
        return Err(ExperimentError::ResumeMismatch {
            path: paths.root.clone(),
            detail: first_difference(&saved.to_toml_string()?, &config.to_toml_string()?),
        });
    }
    Ok(())
}

/// Refuses a run directory of the earlier layout (`checkpoint.bin`, `policy.ckpt`) with a
/// message that names the conversion (`qrl upgrade DIR`).
///
/// # Errors
/// [`ExperimentError::Malformed`] naming the old file.
pub fn check_layout(run_dir: &Path) -> Result<()> {
    refuse_old_layout(&RunPaths::new(run_dir))
}

/// The files of run directories written before checkpoints and policies became
/// safetensors files: refused with a message that says what to do.
fn refuse_old_layout(paths: &RunPaths) -> Result<()> {
    for old in ["checkpoint.bin", "policy.ckpt"] {
        let path = paths.root.join(old);
        if path.exists() {
            return Err(malformed(
                &path,
                format!(
                    "an older layout (`{old}` in a custom binary format); this version reads `checkpoint.safetensors` and `policy.safetensors`. Convert the run with `qrl upgrade {}`",
                    paths.root.display()
                ),
            ));
        }
    }
    Ok(())
}

/// A checkpoint file, checked (digest, layout version), and the log length it recorded.
fn load_checkpoint(path: &Path) -> Result<(Tensors, u64)> {
    let ck = Tensors::from_bytes(&fsio::read(path)?).map_err(|e| malformed(path, e))?;
    let format = ck.meta(FORMAT_KEY).map_err(|e| malformed(path, e))?;
    if format != CHECKPOINT_FORMAT {
        return Err(malformed(
            path,
            format!("checkpoint layout {format} (this version reads {CHECKPOINT_FORMAT})"),
        ));
    }
    let log_bytes = ck
        .meta(LOG_BYTES_KEY)
        .map_err(|e| malformed(path, e))?
        .parse::<u64>()
        .map_err(|e| malformed(path, format!("{LOG_BYTES_KEY}: {e}")))?;
    Ok((ck, log_bytes))
}

/// The agent (actor, critics, targets, optimiser state, replay buffer) of a run's
/// checkpoint file.
///
/// # Errors
/// [`ExperimentError::Malformed`] naming the file when it is corrupt or of another layout.
pub fn load_agent(path: &Path) -> Result<td3::Agent> {
    let (ck, _) = load_checkpoint(path)?;
    td3::Agent::from_tensors(&ck.unnest(rl_core::AGENT_PREFIX)).map_err(|e| malformed(path, e))
}

/// A run's exported policy (`policy.safetensors`), checked.
///
/// # Errors
/// [`ExperimentError::Malformed`] naming the file when it is corrupt; the IO error when it
/// is missing.
pub fn load_policy(path: &Path) -> Result<td3::Policy> {
    let dir = path.parent().map(RunPaths::new);
    if let Some(dir) = &dir {
        refuse_old_layout(dir)?;
    }
    td3::Policy::read(fsio::read(path)?.as_slice()).map_err(|e| malformed(path, e))
}

/// Evaluates `policy` and the two sanity baselines on the same perturbation seeds.
pub fn evaluate_with_baselines<P: rl_core::Policy>(
    policy: &mut P,
    env_cfg: &qenv::EnvConfig,
    config: &ExperimentConfig,
) -> Result<EvalSummary> {
    let spec = env_cfg.spec();
    let e = &config.eval;
    let d = &config.device;
    let agent = eval::evaluate(policy, env_cfg, d, e.trajectories, e.seed, e.batch)?;
    let mut zero = ZeroPolicy {
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
    };
    let do_nothing = eval::evaluate(&mut zero, env_cfg, d, e.trajectories, e.seed, e.batch)?;
    let mut random = RandomPolicy::new(
        spec.obs_dim,
        spec.action_low.iter().map(|&x| x as f32).collect(),
        spec.action_high.iter().map(|&x| x as f32).collect(),
        e.seed ^ 0x5EED,
    );
    let random = eval::evaluate(&mut random, env_cfg, d, e.trajectories, e.seed, e.batch)?;
    Ok(EvalSummary {
        agent,
        do_nothing,
        random,
    })
}

/// Evaluates the exported policy of a finished run at perturbation strength `delta`
/// (the run's own when `None`), its saved configuration with `overrides` (`env.*`,
/// `eval.*` and `device.*` keys only).
///
/// # Errors
/// [`ExperimentError::InvalidValue`] naming an override of any other key (the policy is
/// the run's as trained, so nothing would read it); the run's IO, configuration and
/// evaluation errors.
pub fn evaluate_run(
    run_dir: &Path,
    delta: Option<f64>,
    overrides: &[String],
) -> Result<EvalSummary> {
    let paths = RunPaths::new(run_dir);
    refuse_old_layout(&paths)?;
    // The policy is the run's as trained: only the problem it meets, the device it runs
    // on and the evaluation itself can change; any other key would be read by nothing.
    if let Some(o) = overrides.iter().find(|o| {
        !["env.", "eval.", "device."]
            .iter()
            .any(|p| o.trim_start().starts_with(p))
    }) {
        let key = o.split('=').next().unwrap_or(o).trim();
        return Err(ExperimentError::invalid(
            key,
            "an evaluation takes `env.*`, `eval.*` and `device.*` settings only: the policy is the run's as trained",
        ));
    }
    let mut config = read_run_config(&paths, overrides)?;
    if let Some(d) = delta {
        config.set_test_strength(d)?;
    }
    let env_cfg = envs::env_config(&config.env)?;
    let mut policy = crate::method::LoadedPolicy::load(&paths.root, env_cfg.spec().obs_dim)?;
    policy.evaluate_with_baselines(&env_cfg, &config)
}

/// The name of the headline metric of the run in `run_dir` (`fidelity`, `approximation
/// ratio`), from its saved configuration.
///
/// # Errors
/// The configuration's IO or parse error.
pub fn run_metric_name(run_dir: &Path) -> Result<String> {
    let config = read_run_config(&RunPaths::new(run_dir), &[])?;
    Ok(envs::metric_name(&config.env).to_owned())
}

/// A run directory's saved `config.toml`, with `overrides` applied.
fn read_run_config(paths: &RunPaths, overrides: &[String]) -> Result<ExperimentConfig> {
    let text = fsio::read_to_string(&paths.config())?;
    ExperimentConfig::from_toml_str(&paths.config().display().to_string(), &text, overrides)
}

/// The evaluations of one run at several perturbation strengths.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunEvaluation {
    /// The run directory.
    pub run_dir: PathBuf,
    /// One summary per tested strength, in the order given.
    pub results: Vec<EvalSummary>,
    /// The headline metric's name (`fidelity`, `approximation ratio`); absent in files
    /// written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metric: Option<String>,
}

/// Plots evaluations: `<stem>.png/.svg` with the agent's mean metric against `d_test`, one
/// curve per run (the paper's Fig. 7a and 9), and `<stem>_hist.png/.svg` with the metric
/// histogram of the first run at the first strength (Fig. 7b). `metric` names the axis
/// (`fidelity`); `None` takes the first run's recorded name, else `metric`.
pub fn plot_evaluations(
    stem: &Path,
    runs: &[RunEvaluation],
    metric: Option<&str>,
) -> Result<Vec<PathBuf>> {
    let metric = metric
        .or_else(|| runs.iter().find_map(|r| r.metric.as_deref()))
        .unwrap_or("metric");
    let series: Vec<Series> = runs
        .iter()
        .map(|r| {
            let name = r.run_dir.file_name().map_or_else(
                || r.run_dir.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            Series {
                label: name,
                points: r
                    .results
                    .iter()
                    .map(|s| Point {
                        x: s.agent.delta,
                        y: s.agent.mean,
                    })
                    .collect(),
            }
        })
        .collect();
    let mut files = plot::line_plot(
        stem,
        &Labels {
            title: "trained agents tested at other perturbation strengths".to_owned(),
            x: "perturbation strength d_test".to_owned(),
            y: format!("mean {metric}"),
        },
        &series,
    )?;
    if let Some(first) = runs.first().and_then(|r| r.results.first()) {
        let name = stem
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        files.extend(plot::histogram_plot(
            &stem.with_file_name(format!("{name}_hist")),
            &Labels {
                title: format!(
                    "{} trajectories at d_test = {}: {} above 0.95",
                    first.agent.n, first.agent.delta, first.agent.above_0_95
                ),
                x: metric.to_owned(),
                y: "trajectories".to_owned(),
            },
            &first.agent.histogram,
        )?);
    }
    Ok(files)
}

fn training_plot(
    paths: &RunPaths,
    state: &TrainState,
    metric: &str,
    name: &str,
) -> Result<Vec<PathBuf>> {
    let per_epoch = Series {
        label: "per-epoch mean".to_owned(),
        points: state
            .epochs
            .iter()
            .map(|e| Point {
                x: e.trajectories as f64,
                y: e.mean_metric,
            })
            .collect(),
    };
    let running = Series {
        label: "running mean".to_owned(),
        points: state
            .epochs
            .iter()
            .map(|e| Point {
                x: e.trajectories as f64,
                y: e.running_mean_metric,
            })
            .collect(),
    };
    plot::line_plot(
        &paths.plot_stem("training"),
        &Labels {
            title: format!("{name}: {metric} during training"),
            x: "trajectories".to_owned(),
            y: metric.to_owned(),
        },
        &[per_epoch, running],
    )
}

fn first_difference(a: &str, b: &str) -> String {
    for (la, lb) in a.lines().zip(b.lines()) {
        if la != lb {
            return format!("saved `{}`, given `{}`", la.trim(), lb.trim());
        }
    }
    "the configurations differ in length".to_owned()
}
