//! `qrl`: train, evaluate, sweep and report robust quantum RL experiments.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use qrl_experiments::sweep::{Shard, SweepSpec};
use qrl_experiments::{
    ExperimentConfig, ExperimentError, TrainOptions, Verbosity, fsio, observers, presets, report,
    run,
};

/// `println!` through [`observers::print_stdout`]: a closed pipe (`qrl report ... | head`)
/// silences stdout instead of panicking, and the command goes on.
macro_rules! outln {
    ($($arg:tt)*) => { observers::print_stdout(&format!("{}\n", format_args!($($arg)*))) };
}

/// `print!` through [`observers::print_stdout`].
macro_rules! out {
    ($($arg:tt)*) => { observers::print_stdout(&format!($($arg)*)) };
}

mod compare_cmd;

/// Robust quantum control by reinforcement learning from partial observations.
///
/// Every experiment of the paper (arXiv 2206.14420) is a preset: `qrl presets` lists them.
/// Start with `qrl train --preset single_qubit_quick`.
#[derive(Parser)]
#[command(name = "qrl", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train the configuration's method (`[method] kind`: td3 by default, linear-pg,
    /// feedback-grape, grape, robust-grape, tqa, robust-tqa); writes a run directory
    /// (config, policy, evaluation, summary with the budget; TD3 adds logs, checkpoints and
    /// plots).
    Train(TrainArgs),
    /// Evaluate a trained run's policy (optionally at other perturbation strengths).
    Eval(EvalArgs),
    /// Run (a shard of) a grid of experiments described in a TOML sweep file.
    Sweep(SweepArgs),
    /// Run a baseline on a preset's problem and print its table row (Tables 1-3): the
    /// model-based grape, robust-grape, sgd, krotov or tqa (full state, known model), the
    /// clairvoyant ceiling (each perturbation known: a lower estimate of what no controller
    /// can beat), or the
    /// deep-RL dql or pg (full-state observations, discrete durations).
    Baseline(BaselineArgs),
    /// Score methods on the same test perturbations: built-in references (doing nothing,
    /// random, GRAPE, robust GRAPE, ...) and trained run directories, with the paired
    /// difference to the best model-based open loop and each method's budget.
    Compare(compare_cmd::CompareArgs),
    /// Merge run directories into one table (Markdown on stdout, optional CSV).
    Report(ReportArgs),
    /// Check a run's critics against the known model on one replayed episode: their values
    /// against the return-to-go, their action gradients against the true ones.
    Critic(CriticArgs),
    /// List the shipped presets.
    Presets,
    /// Print the resolved configuration of a preset or file (with overrides) as TOML.
    ShowConfig(ConfigArgs),
    /// Apply a duration sequence to a problem and print what happened as one JSON object:
    /// the observations as the agent sees them, the rewards, the final fidelity, energy and
    /// approximation ratio, and the shots spent.
    Rollout(RolloutArgs),
    /// Train a causal linear feedback law on the observables by exact gradients through
    /// the model on fresh perturbations (feedback GRAPE: model-based and privileged, as
    /// robust GRAPE is), then run it through the environment beside the sequence it
    /// corrects, doing nothing and random durations; writes one JSON record.
    FeedbackGrape(FeedbackGrapeArgs),
    /// Train a causal linear feedback law on the observations, model-free: antithetic
    /// policy gradient from the environment's observations and rewards alone, then
    /// evaluate it beside doing nothing and random actions; writes one JSON record. With
    /// `env.action_offset` it learns corrections to that sequence.
    LinearPg(LinearPgArgs),
    /// Convert run directories of the earlier layout (`checkpoint.bin`, `policy.ckpt`, loop
    /// settings under `[agent]`) to the current one; the old files are kept as `*.old`.
    Upgrade(UpgradeArgs),
}

#[derive(Args)]
struct RolloutArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// The durations, one per step, separated by commas: "a1,a2,...,aT".
    #[arg(long, allow_hyphen_values = true)]
    actions: String,
    /// The episode seed: it picks the perturbation (and the shot noise) when there is any.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Clip out-of-bounds actions to the bounds (as training and the Python environments
    /// do) instead of refusing them: a rollout states the durations it plays, so by
    /// default a duration it would not play is an error.
    #[arg(long)]
    clip: bool,
    #[command(flatten)]
    device: DeviceArgs,
}

#[derive(Args)]
struct FeedbackGrapeArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// A `qrl baseline` record (JSON) whose `controls_of_best` the law corrects, e.g. robust
    /// GRAPE's.
    #[arg(long)]
    schedule: PathBuf,
    /// Adam updates.
    #[arg(long, default_value_t = 3000)]
    iterations: usize,
    /// Fresh perturbations per update.
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Adam's initial step (cosine decay to 0).
    #[arg(long, default_value_t = 4e-3)]
    learning_rate: f64,
    /// The deprecated spelling of `--learning-rate`.
    #[arg(long, hide = true, conflicts_with = "learning_rate")]
    lr: Option<f64>,
    /// Seed of the training perturbations (the validation draws derive from it).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Validation perturbations.
    #[arg(long, default_value_t = 1000)]
    validation: usize,
    /// Train on exact expectations even when `env.shots` is set (by default the law trains
    /// on observations with that shot noise).
    #[arg(long)]
    exact_training: bool,
    /// Threads for the training and the evaluation (default: every core); the numbers do
    /// not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Where to write the record (JSON).
    #[arg(long)]
    output: PathBuf,
}

#[derive(Args)]
struct LinearPgArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// A `qrl baseline` record (JSON) whose `controls_of_best` the law corrects (it replaces
    /// `env.action_offset`; narrow `env.action_low`/`env.action_high` to the corrections'
    /// range).
    #[arg(long)]
    schedule: Option<PathBuf>,
    /// Updates.
    #[arg(long, default_value_t = 3000)]
    iterations: usize,
    /// Antithetic pairs of episodes per update.
    #[arg(long, default_value_t = 256)]
    pairs: usize,
    /// Standard deviation of the exploration noise, in action units.
    #[arg(long, default_value_t = 0.02)]
    sigma: f64,
    /// Adam's initial step (cosine decay to 0).
    #[arg(long, default_value_t = 4e-3)]
    learning_rate: f64,
    /// The deprecated spelling of `--learning-rate`.
    #[arg(long, hide = true, conflicts_with = "learning_rate")]
    lr: Option<f64>,
    /// Read only the last this many observations (default: all; 0: none, the offsets
    /// alone).
    #[arg(long)]
    memory: Option<usize>,
    /// Draw the second episode of each pair afresh instead of replaying the first's
    /// perturbation (as on a device whose disorder cannot be replayed).
    #[arg(long)]
    fresh_draws: bool,
    /// Feed the law the raw observations instead of centring each on its running mean.
    #[arg(long)]
    uncentred: bool,
    /// Seed of the training episodes and the exploration (the validation derives from it).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Validation episodes.
    #[arg(long, default_value_t = 200)]
    validation: usize,
    /// Validate every this many updates.
    #[arg(long, default_value_t = 100)]
    validate_every: usize,
    /// Threads for the training and the evaluation (default: every core); the numbers do
    /// not depend on it.
    #[arg(long)]
    threads: Option<usize>,
    /// Where to write the record (JSON).
    #[arg(long)]
    output: PathBuf,
}

/// The device behind the environment.
#[derive(Args)]
struct DeviceArgs {
    /// Run the physics on a device: a command that speaks the device protocol
    /// (docs/device-protocol.md), e.g. "python3 devices/qiskit_aer/device.py --t1 100".
    /// Sets `device.command`.
    #[arg(long, value_name = "COMMAND")]
    device: Option<String>,
    /// Seconds a device reply may take before the device is given up (`device.timeout_s`;
    /// 120 by default).
    #[arg(long, value_name = "SECONDS")]
    device_timeout: Option<f64>,
}

impl DeviceArgs {
    /// The flags as `--set` overrides, so they are checked and recorded like any field.
    fn overrides(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(c) = &self.device {
            out.push(format!("device.command={}", toml::Value::String(c.clone())));
        }
        if let Some(t) = self.device_timeout {
            out.push(format!("device.timeout_s={t:?}"));
        }
        out
    }
}

#[derive(Args)]
struct UpgradeArgs {
    /// Run directories to convert in place.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
}

#[derive(Args)]
struct ConfigArgs {
    /// A shipped preset (see `qrl presets`).
    #[arg(long, conflicts_with = "config")]
    preset: Option<String>,
    /// A configuration file (TOML), e.g. one written by `qrl show-config`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override any field: `--set env.delta=0.5 --set agent.actor_lr=1e-4`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

#[derive(Args)]
struct OutputArgs {
    /// Print nothing but errors and the final result.
    #[arg(long, conflicts_with = "json")]
    quiet: bool,
    /// Print one JSON object per epoch and the result as JSON (for scripts).
    #[arg(long)]
    json: bool,
}

impl OutputArgs {
    fn verbosity(&self) -> Verbosity {
        if self.json {
            Verbosity::Json
        } else if self.quiet {
            Verbosity::Quiet
        } else {
            Verbosity::Normal
        }
    }
}

#[derive(Args)]
struct TrainArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Directory under which the run directory `<name>-s<seed>` is created.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Use exactly this run directory instead of `<out>/<name>-s<seed>`.
    #[arg(long, conflicts_with = "resume")]
    run_dir: Option<PathBuf>,
    /// Continue the run in DIR from its last checkpoint (its saved config is used; a
    /// given --preset/--config must match it). `--set train.trajectories=N` extends a
    /// run, finished or not, to N trajectories.
    #[arg(long, value_name = "DIR")]
    resume: Option<PathBuf>,
    /// Skip the final evaluation.
    #[arg(long)]
    no_eval: bool,
    /// Stop (with a checkpoint) after this many trajectories in this invocation.
    #[arg(long, value_name = "N")]
    stop_after: Option<usize>,
    /// With --resume: if the run stopped before its first checkpoint, train it again from
    /// the start in the same directory (without this flag that is an error).
    #[arg(long, requires = "resume")]
    restart: bool,
    #[command(flatten)]
    device: DeviceArgs,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Args)]
struct EvalArgs {
    /// One or more finished run directories (e.g. agents trained at several d).
    #[arg(required_unless_present = "from")]
    run_dirs: Vec<PathBuf>,
    /// Instead of evaluating, read saved evaluations (the JSON files `--output` writes,
    /// their lists joined in order) and print and plot them: figures again from records.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["run_dirs", "deltas", "set"])]
    from: Vec<PathBuf>,
    /// The plots' name of the metric, for saved evaluations that do not record it; by
    /// default the runs' own. Only with `--plot` (it names nothing else).
    #[arg(long, value_name = "NAME", requires = "plot", value_parser = ["fidelity", "approximation ratio"])]
    metric: Option<String>,
    /// Perturbation strengths to test at (d_test); the run's own when absent.
    #[arg(long = "delta", value_name = "D")]
    deltas: Vec<f64>,
    /// Override fields of the run's configuration before evaluating, e.g.
    /// `--set eval.trajectories=10000`, or `--set env.random_states=true` for Fig. 7b; the
    /// observation and action sizes must stay those the policy was trained with.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Write the results as JSON to this file.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Write plots to STEM.png/.svg: the metric against d_test, one curve per run
    /// (Fig. 7a, 9), and STEM_hist.png/.svg, the metric histogram of the first run at the
    /// first d_test (Fig. 7b).
    #[arg(long, value_name = "STEM")]
    plot: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    device: DeviceArgs,
}

#[derive(Args)]
struct SweepArgs {
    /// The sweep file (TOML: `base`, `set`, `[grid]`).
    file: PathBuf,
    /// Directory that receives one run directory per job.
    #[arg(long, default_value = "runs/sweep")]
    out: PathBuf,
    /// Run only share K of N (zero-based, `K/N`); defaults to the Slurm array task when set.
    #[arg(long, value_name = "K/N")]
    shard: Option<String>,
    /// List the jobs of this shard without running them.
    #[arg(long)]
    dry_run: bool,
    #[command(flatten)]
    output: OutputArgs,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum MethodArg {
    Grape,
    RobustGrape,
    Clairvoyant,
    Sgd,
    Krotov,
    Tqa,
    Dql,
    Pg,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum RewardProtocolArg {
    Telescoping,
    Zhang2019,
    Zhang2019SingleQubit,
}

#[derive(Args)]
struct BaselineArgs {
    /// The method.
    #[arg(value_enum)]
    method: MethodArg,
    #[command(flatten)]
    config: ConfigArgs,
    /// Independent runs from seeded random initial controls.
    #[arg(long, default_value_t = 100)]
    runs: usize,
    /// Master seed of the initial controls.
    #[arg(long, default_value_t = 2022)]
    seed: u64,
    /// Training-ensemble size of robust GRAPE and of the robust TQA stage (perturbations
    /// at the preset's d).
    #[arg(long, default_value_t = 24)]
    members: usize,
    /// Fresh perturbations each run is scored on (at the preset's d).
    #[arg(long, default_value_t = 500)]
    eval_samples: usize,
    /// TQA depths (repeatable); default 5 7 9 11 13 15 (Table 3). At d > 0, TQA also
    /// scores the nominal optimum on fresh perturbations and refines it on a sampled
    /// ensemble (robust TQA, the open-loop robust comparison), then re-optimises that for
    /// each evaluation perturbation as if it were known (the clairvoyant ceiling).
    #[arg(long = "p", value_name = "P")]
    depths: Vec<usize>,
    /// dql/pg: training episodes per run (default: the method's budget for the preset).
    #[arg(long, value_name = "N")]
    episodes: Option<usize>,
    /// dql/pg: number of evenly spaced durations in the action bounds (21: -5, -4.5, ..., 5).
    #[arg(long, default_value_t = 21)]
    durations: usize,
    /// dql/pg: factor applied to every reward (default 1 for one qubit, 10 for more).
    #[arg(long, value_name = "C")]
    reward_scale: Option<f64>,
    /// dql/pg: reward and stopping rule: `telescoping` (default; every episode lasts 2p
    /// steps) or `zhang2019` (Zhang et al.'s: 10 F per step, or 2500 instead once
    /// F >= 0.999, which ends the episode; both discounted by 0.95^t) or
    /// `zhang2019-single-qubit` (their 1-qubit rule: 10 [F > 0.5] + 100 [F > 0.9] +
    /// 5000 [F > 0.99] per step, ending the episode once F > 0.99).
    #[arg(long, value_enum, value_name = "PROTOCOL")]
    reward_protocol: Option<RewardProtocolArg>,
    /// dql/pg: override a hyperparameter of drl's DqnParams / ReinforceParams, e.g.
    /// `--param lr=3e-4 --param hidden=[128,128]`.
    #[arg(long = "param", value_name = "KEY=VALUE")]
    params: Vec<String>,
    /// Write the full result as JSON to this file.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Print JSON instead of the table row.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct CriticArgs {
    /// A run directory with a checkpoint.
    run_dir: PathBuf,
    /// Perturbation strength of the replayed episode (the run's own when absent; 0 for the
    /// nominal model).
    #[arg(long, value_name = "D")]
    delta: Option<f64>,
    /// Seed of the replayed episode (perturbation and observation noise).
    #[arg(long, default_value_t = 7)]
    episode_seed: u64,
    /// Finite-difference step, in action units.
    #[arg(long, default_value_t = 0.01)]
    fd_step: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct ReportArgs {
    /// Run directories, or directories containing run directories.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Also write the table as CSV to this file.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Overlay the runs' training curves: per-epoch means in STEM.png/.svg, running means
    /// in STEM_running.png/.svg (Fig. 6, 8, 11).
    #[arg(long, value_name = "STEM")]
    plot: Option<PathBuf>,
    /// The plot's horizontal axis: trajectories, or shots spent (the cost on a device).
    #[arg(long, value_enum, default_value_t = PlotAxis::Trajectories)]
    x: PlotAxis,
}

/// `qrl report --x`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum PlotAxis {
    Trajectories,
    Shots,
}

fn load_config(args: &ConfigArgs) -> Result<ExperimentConfig, ExperimentError> {
    match (&args.preset, &args.config) {
        (Some(p), None) => presets::load(p, &args.set),
        (None, Some(path)) => {
            let text = fsio::read_to_string(path)?;
            ExperimentConfig::from_toml_str(&path.display().to_string(), &text, &args.set)
        }
        _ => Err(ExperimentError::invalid(
            "--preset/--config",
            "give exactly one of them",
        )),
    }
}

fn print_outcome(outcome: &run::TrainOutcome, json: bool) -> Result<(), ExperimentError> {
    if json {
        outln!("{}", serde_json::to_string(outcome)?);
        return Ok(());
    }
    let cost = if outcome.shots > 0 || outcome.circuits > 0 {
        format!(", {} shots, {} circuits", outcome.shots, outcome.circuits)
    } else {
        String::new()
    };
    let one_shot = outcome.budget.as_ref().filter(|b| b.method != "td3");
    if let Some(b) = one_shot {
        outln!(
            "run {}: {} in one shot, {} training and {} validation episodes, {} model evaluations{cost}, {:.1} s",
            outcome.run_dir.display(),
            b.method,
            b.training_episodes,
            b.validation_episodes,
            b.model_evaluations,
            b.wall_s,
        );
        outln!("read: {}", b.access.describe());
    } else {
        outln!(
            "run {}: {} trajectories, {} updates{cost}, {:.0} s{}",
            outcome.run_dir.display(),
            outcome.trajectories,
            outcome.updates,
            outcome.wall_s,
            if outcome.finished {
                ""
            } else {
                " (stopped early; continue with --resume)"
            }
        );
        outln!("time: {}", outcome.time);
    }
    if let Some(sel) = &outcome.selection {
        outln!("policy: {sel}");
    }
    if let Some(e) = &outcome.eval {
        outln!(
            "evaluation over {} trajectories: {} {:.4} ± {:.4} | do nothing {:.4} | random {:.4}",
            e.agent.n,
            one_shot.map_or("agent", |b| b.method.as_str()),
            e.agent.mean,
            e.agent.std,
            e.do_nothing.mean,
            e.random.mean
        );
    }
    for p in &outcome.plots {
        outln!("plot: {}", p.display());
    }
    Ok(())
}

fn train(mut args: TrainArgs) -> Result<(), ExperimentError> {
    args.config.set.extend(args.device.overrides());
    let verbosity = args.output.verbosity();
    let (config, opts) = if let Some(dir) = &args.resume {
        run::check_layout(dir)?;
        let config = if args.config.preset.is_some() || args.config.config.is_some() {
            load_config(&args.config)?
        } else {
            // `--set` alone applies to the saved configuration, so a changed value is
            // refused by the resume check instead of being silently ignored.
            let path = fsio::RunPaths::new(dir).config();
            let saved = fsio::read_to_string(&path)?;
            ExperimentConfig::from_toml_str(&path.display().to_string(), &saved, &args.config.set)?
        };
        let mut opts = TrainOptions::new(dir);
        opts.resume = true;
        (config, opts)
    } else {
        let config = load_config(&args.config)?;
        let dir = args
            .run_dir
            .clone()
            .unwrap_or_else(|| args.out.join(format!("{}-s{}", config.name, config.seed)));
        (config, TrainOptions::new(dir))
    };
    let opts = TrainOptions {
        verbosity,
        evaluate: !args.no_eval,
        stop_after: args.stop_after,
        restart: args.restart,
        ..opts
    };
    let outcome = run::train(&config, &opts)?;
    print_outcome(&outcome, args.output.json)
}

/// One evaluation as a table line.
fn print_eval_line(dir: &std::path::Path, summary: &run::EvalSummary) {
    outln!(
        "{}  d_test {:<6} agent {:.4} ± {:.4} (n = {}, > 0.95: {}) | do nothing {:.4} | random {:.4}",
        dir.display(),
        summary.agent.strength_label(),
        summary.agent.mean,
        summary.agent.std,
        summary.agent.n,
        summary.agent.above_0_95,
        summary.do_nothing.mean,
        summary.random.mean
    );
}

fn eval(mut args: EvalArgs) -> Result<(), ExperimentError> {
    args.set.extend(args.device.overrides());
    let deltas: Vec<Option<f64>> = if args.deltas.is_empty() {
        vec![None]
    } else {
        args.deltas.iter().copied().map(Some).collect()
    };
    let mut results = Vec::new();
    for file in &args.from {
        let text = fsio::read_to_string(file)?;
        let saved: Vec<run::RunEvaluation> =
            serde_json::from_str(&text).map_err(|e| ExperimentError::Malformed {
                path: file.clone(),
                message: format!("not the JSON of `qrl eval --output`: {e}"),
            })?;
        results.extend(saved);
    }
    if !args.json {
        for r in &results {
            for summary in &r.results {
                print_eval_line(&r.run_dir, summary);
            }
        }
    }
    for dir in &args.run_dirs {
        let mut per_run = Vec::new();
        for &d in &deltas {
            let summary = run::evaluate_run(dir, d, &args.set)?;
            if !args.json {
                print_eval_line(dir, &summary);
            }
            per_run.push(summary);
        }
        results.push(run::RunEvaluation {
            run_dir: dir.clone(),
            results: per_run,
            metric: Some(run::run_metric_name(dir)?),
        });
    }
    let text = serde_json::to_string_pretty(&results)?;
    if args.json {
        outln!("{text}");
    }
    if let Some(path) = &args.output {
        fsio::write_atomic(path, text.as_bytes())?;
    }
    if let Some(stem) = &args.plot {
        for p in run::plot_evaluations(stem, &results, args.metric.as_deref())? {
            if !args.json {
                outln!("plot: {}", p.display());
            }
        }
    }
    Ok(())
}

fn sweep(args: SweepArgs) -> Result<(), ExperimentError> {
    let text = fsio::read_to_string(&args.file)?;
    let spec = SweepSpec::from_toml_str(&args.file.display().to_string(), &text)?;
    let shard = match &args.shard {
        Some(s) => Shard::parse(s)?,
        None => Shard::from_slurm_env()?.unwrap_or(Shard::ALL),
    };
    let total = spec.job_count()?;
    for index in shard.indices(total) {
        let job = spec.job(index)?;
        let dir = args.out.join(&job.name);
        let paths = fsio::RunPaths::new(&dir);
        outln!(
            "job {}/{}: {} -> {}",
            job.index + 1,
            total,
            job.name,
            dir.display()
        );
        if args.dry_run {
            continue;
        }
        if paths.summary_json().exists() {
            let done: run::TrainOutcome =
                serde_json::from_slice(&fsio::read(&paths.summary_json())?)?;
            if done.finished {
                // Skip only the very run the job describes.
                run::check_same_run(&dir, &job.config)?;
                outln!("  already finished, skipped");
                continue;
            }
        }
        let mut opts = TrainOptions::new(&dir);
        opts.resume = paths.config().exists();
        opts.verbosity = args.output.verbosity();
        let outcome = run::train(&job.config, &opts)?;
        print_outcome(&outcome, args.output.json)?;
    }
    Ok(())
}

fn baseline(args: BaselineArgs) -> Result<(), ExperimentError> {
    use qrl_experiments::baselines::{self, BaselineMethod, BaselineOptions};
    let config = load_config(&args.config)?;
    let method = match args.method {
        MethodArg::Grape => BaselineMethod::Grape,
        MethodArg::RobustGrape => BaselineMethod::RobustGrape,
        MethodArg::Clairvoyant => BaselineMethod::Clairvoyant,
        MethodArg::Sgd => BaselineMethod::Sgd,
        MethodArg::Krotov => BaselineMethod::Krotov,
        MethodArg::Tqa => BaselineMethod::Tqa,
        MethodArg::Dql => BaselineMethod::Dql,
        MethodArg::Pg => BaselineMethod::Pg,
    };
    let mut opts = BaselineOptions::new(method);
    opts.runs = args.runs;
    opts.seed = args.seed;
    opts.members = args.members;
    opts.eval_samples = args.eval_samples;
    if !args.depths.is_empty() {
        opts.tqa_depths = args.depths.clone();
    }
    opts.episodes = args.episodes;
    opts.durations = args.durations;
    opts.reward_scale = args.reward_scale;
    opts.reward_protocol = args.reward_protocol.map(|p| match p {
        RewardProtocolArg::Telescoping => qrl_experiments::deep::RewardProtocol::Telescoping,
        RewardProtocolArg::Zhang2019 => qrl_experiments::deep::RewardProtocol::Zhang2019,
        RewardProtocolArg::Zhang2019SingleQubit => {
            qrl_experiments::deep::RewardProtocol::Zhang2019SingleQubit
        }
    });
    opts.drl_overrides = args.params.clone();
    let out = baselines::run(&config, &opts)?;
    let text = serde_json::to_string_pretty(&out)?;
    if args.json {
        outln!("{text}");
    } else {
        out!("{}", baselines::table(&config, &out));
    }
    if let Some(path) = &args.output {
        fsio::write_atomic(path, text.as_bytes())?;
    }
    Ok(())
}

fn report_cmd(args: ReportArgs) -> Result<(), ExperimentError> {
    let rows = report::collect(&args.dirs)?;
    out!("{}", report::markdown(&rows));
    if let Some(path) = &args.csv {
        fsio::write_atomic(path, report::csv(&rows).as_bytes())?;
    }
    if let Some(stem) = &args.plot {
        let metric = rows.first().map_or("metric", |r| {
            qrl_experiments::envs::metric_name(&r.config.env)
        });
        let axis = match args.x {
            PlotAxis::Trajectories => report::CurveAxis::Trajectories,
            PlotAxis::Shots => report::CurveAxis::Shots,
        };
        for p in report::plot_curves(stem, &rows, metric, axis)? {
            outln!("  plot: {}", p.display());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    // SAFETY: the first statement of `main`; no other thread exists yet.
    unsafe { qrl_experiments::threads::default_to_one_thread() };
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(a) => train(a),
        Command::Eval(a) => eval(a),
        Command::Sweep(a) => sweep(a),
        Command::Baseline(a) => baseline(a),
        Command::Report(a) => report_cmd(a),
        Command::Critic(a) => {
            qrl_experiments::diagnose::critic_check(&a.run_dir, a.delta, a.episode_seed, a.fd_step)
                .and_then(|c| {
                    if a.json {
                        outln!("{}", serde_json::to_string_pretty(&c)?);
                    } else {
                        out!("{}", c.to_markdown());
                    }
                    Ok(())
                })
        }
        Command::Presets => {
            for p in presets::list() {
                outln!("{:<32} {}", p.name, p.about);
                if !p.overrides.is_empty() {
                    outln!("{:<32}   = {} + {}", "", p.base, p.overrides.join(" "));
                }
            }
            Ok(())
        }
        Command::ShowConfig(a) => load_config(&a).and_then(|c| {
            out!("{}", c.to_toml_string()?);
            Ok(())
        }),
        Command::Rollout(mut a) => {
            a.config.set.extend(a.device.overrides());
            load_config(&a.config)
        }
        .and_then(|c| {
            let actions = qrl_experiments::rollout::parse_actions(&a.actions)?;
            let report = qrl_experiments::rollout::rollout(&c, &actions, a.seed, a.clip)?;
            outln!("{}", serde_json::to_string(&report)?);
            Ok(())
        }),
        Command::FeedbackGrape(a) => load_config(&a.config).and_then(|c| {
            use qrl_experiments::feedback;
            let opts = feedback::FeedbackOptions {
                schedule: feedback::schedule_from_record(&a.schedule)?,
                params: qcontrol::FeedbackGrapeParams {
                    iterations: a.iterations,
                    batch: a.batch,
                    learning_rate: learning_rate(a.lr, a.learning_rate),
                    seed: a.seed,
                    validation: a.validation,
                    ..qcontrol::FeedbackGrapeParams::default()
                },
                exact_training: a.exact_training,
                threads: a.threads,
            };
            let report = feedback::run(&c, &opts)?;
            fsio::write_atomic(&a.output, serde_json::to_string_pretty(&report)?.as_bytes())?;
            let e = &report.eval;
            outln!(
                "feedback {:.4} ± {:.4}, the sequence alone {:.4} ± {:.4}, doing nothing {:.4} ({} trajectories, {} parameters, trained in {:.0} s); wrote {}",
                e.feedback.mean,
                e.feedback.std,
                e.schedule.mean,
                e.schedule.std,
                e.do_nothing.mean,
                e.feedback.n,
                report.parameters,
                report.train_wall_s,
                a.output.display()
            );
            Ok(())
        }),
        Command::LinearPg(a) => load_config(&a.config).and_then(|c| {
            use qrl_experiments::linear_pg;
            let opts = linear_pg::LinearPgOptions {
                schedule: a
                    .schedule
                    .as_deref()
                    .map(qrl_experiments::feedback::schedule_from_record)
                    .transpose()?,
                params: linear_pg_params(&a),
                threads: a.threads,
            };
            let report = linear_pg::run(&c, &opts, |p| {
                let metric = p.mean_metric.map_or(String::new(), |m| format!(", fidelity {m:.4}"));
                eprintln!(
                    "update {:>5} ({} episodes): return {:.4}{metric}",
                    p.iteration, p.trajectories, p.mean_return
                );
            })?;
            fsio::write_atomic(&a.output, serde_json::to_string_pretty(&report)?.as_bytes())?;
            let e = &report.eval;
            outln!(
                "linear feedback {:.4} ± {:.4}, doing nothing {:.4} ± {:.4}, random {:.4} (evaluated on {} episodes; trained on {} episodes, {} parameters, in {:.0} s); wrote {}",
                e.agent.mean,
                e.agent.std,
                e.do_nothing.mean,
                e.do_nothing.std,
                e.random.mean,
                e.agent.n,
                report.trajectories,
                report.parameters,
                report.train_wall_s,
                a.output.display()
            );
            Ok(())
        }),
        Command::Compare(a) => compare_cmd::compare(a),
        Command::Upgrade(a) => a.dirs.iter().try_for_each(|dir| {
            let done = qrl_experiments::legacy::upgrade(dir)?;
            if done.written.is_empty() {
                outln!("{}: already in the current layout", dir.display());
            }
            for w in &done.written {
                outln!("{}: wrote {}", dir.display(), w.display());
            }
            Ok(())
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                eprintln!("  caused by: {s}");
                source = s.source();
            }
            ExitCode::FAILURE
        }
    }
}

/// The learning rate of `--learning-rate`, or of the deprecated `--lr` with a warning.
fn learning_rate(deprecated: Option<f64>, value: f64) -> f64 {
    match deprecated {
        Some(lr) => {
            eprintln!("warning: `--lr` is deprecated: use `--learning-rate`");
            lr
        }
        None => value,
    }
}

fn linear_pg_params(a: &LinearPgArgs) -> linear_pg::LinearPgParams {
    linear_pg::LinearPgParams {
        iterations: a.iterations,
        pairs: a.pairs,
        sigma: a.sigma,
        learning_rate: learning_rate(a.lr, a.learning_rate),
        memory: a.memory,
        common_draws: !a.fresh_draws,
        centre: !a.uncentred,
        seed: a.seed,
        validation: a.validation,
        validate_every: a.validate_every,
    }
}
