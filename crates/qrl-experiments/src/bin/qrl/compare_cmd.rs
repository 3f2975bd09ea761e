//! `qrl compare`: the paired scoreboard ([`qrl_experiments::compare`]).

use std::path::PathBuf;

use clap::Args;
use qrl_experiments::compare::{self, CompareOptions, Entry};
use qrl_experiments::{ExperimentConfig, ExperimentError, fsio};

use super::{ConfigArgs, load_config};

#[derive(Args)]
pub(crate) struct CompareArgs {
    /// The problem (a preset or a file; `name`, `seed` and `[env]` suffice). Absent: the
    /// first --run's.
    #[command(flatten)]
    config: ConfigArgs,
    /// A method trained here on the problem: do-nothing, random, grape, robust-grape,
    /// feedback-grape, linear-pg, tqa, robust-tqa (their defaults), or a TOML file with a
    /// `[method]` table (repeatable). Default, with no --run: do-nothing, random, grape,
    /// robust-grape.
    #[arg(long = "method", value_name = "METHOD")]
    methods: Vec<String>,
    /// A trained run directory of any method (repeatable); its recorded budget is shown.
    #[arg(long = "run", value_name = "DIR")]
    runs: Vec<PathBuf>,
    /// Seed of the test episodes: refused when a run used it for anything.
    #[arg(long, default_value_t = compare::DEFAULT_TEST_SEED)]
    test_seed: u64,
    /// Test episodes per method.
    #[arg(long, default_value_t = 1000)]
    trajectories: usize,
    /// The label of the row the others are paired against (default: the best model-based
    /// open loop).
    #[arg(long, value_name = "LABEL")]
    reference: Option<String>,
    /// Print the report as JSON instead of the Markdown table.
    #[arg(long)]
    json: bool,
    /// Also write the report (JSON) to this file.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Print the table of a saved report (`--output`) instead of comparing anything.
    #[arg(long, value_name = "RECORD", conflicts_with_all = ["methods", "runs", "plot", "output"])]
    from: Option<PathBuf>,
    /// Also draw the performance profile (the fraction of test episodes above each
    /// metric value, one curve per method) as `STEM.png` and `STEM.svg`.
    #[arg(long, value_name = "STEM")]
    plot: Option<PathBuf>,
}

pub(crate) fn compare(args: CompareArgs) -> Result<(), ExperimentError> {
    if let Some(record) = &args.from {
        let report: compare::CompareReport = serde_json::from_slice(&fsio::read(record)?)?;
        qrl_experiments::observers::print_stdout(&report.markdown());
        return Ok(());
    }
    let problem = if args.config.preset.is_some() || args.config.config.is_some() {
        load_config(&args.config)?
    } else {
        let first = args.runs.first().ok_or_else(|| {
            ExperimentError::invalid("--preset/--config", "give a problem or at least one --run")
        })?;
        let path = fsio::RunPaths::new(first).config();
        let text = fsio::read_to_string(&path)?;
        ExperimentConfig::from_toml_str(&path.display().to_string(), &text, &args.config.set)?
    };
    let mut entries = args
        .methods
        .iter()
        .map(|m| Entry::parse(m))
        .collect::<Result<Vec<_>, _>>()?;
    if entries.is_empty() {
        entries.extend([Entry::DoNothing, Entry::Random]);
        if args.runs.is_empty() {
            entries.extend(["grape", "robust-grape"].map(|m| Entry::parse(m).expect("a kind")));
        }
    }
    entries.extend(args.runs.iter().cloned().map(Entry::Run));
    let report = compare::compare(
        &problem,
        &CompareOptions {
            entries,
            test_seed: args.test_seed,
            trajectories: args.trajectories,
            reference: args.reference.clone(),
        },
    )?;
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(out) = &args.output {
        fsio::write_atomic(out, json.as_bytes())?;
    }
    if let Some(stem) = &args.plot {
        for f in report.plot_profile(stem)? {
            eprintln!("plot: {}", f.display());
        }
    }
    if args.json {
        qrl_experiments::observers::print_stdout(&format!("{json}\n"));
    } else {
        qrl_experiments::observers::print_stdout(&report.markdown());
    }
    Ok(())
}
