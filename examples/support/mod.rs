//! Shared by the examples: argument parsing and printing of a run's results.
//! (A module of the examples, not an example of its own.)

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use qrl_experiments::{ExperimentError, TrainOutcome};

/// Command-line options every example understands.
pub struct ExampleArgs {
    /// Run the paper's full protocol instead of the quick default.
    pub paper: bool,
    /// `--preset NAME`: any shipped preset instead of the example's own (`qrl presets`).
    pub preset: Option<String>,
    /// `--set key=value` overrides.
    pub overrides: Vec<String>,
    /// Where run directories go.
    pub out: PathBuf,
}

/// Parses `--paper`, `--preset NAME`, `--set KEY=VALUE`, `--trajectories N`, `--seed N`,
/// `--out DIR`.
pub fn parse_args(usage: &str) -> Result<ExampleArgs, String> {
    let mut args = ExampleArgs {
        paper: false,
        preset: None,
        overrides: Vec::new(),
        out: PathBuf::from("runs"),
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = |name: &str| {
            it.next()
                .ok_or_else(|| format!("{name} needs a value\n{usage}"))
        };
        match a.as_str() {
            "--paper" => args.paper = true,
            "--preset" => args.preset = Some(value("--preset")?),
            "--set" => args.overrides.push(value("--set")?),
            "--trajectories" => args
                .overrides
                .push(format!("train.trajectories={}", value("--trajectories")?)),
            "--seed" => args.overrides.push(format!("seed={}", value("--seed")?)),
            "--out" => args.out = PathBuf::from(value("--out")?),
            "-h" | "--help" => return Err(usage.to_owned()),
            other => return Err(format!("unknown argument `{other}`\n{usage}")),
        }
    }
    if args.paper && args.preset.is_some() {
        return Err(format!("give --paper or --preset, not both\n{usage}"));
    }
    Ok(args)
}

impl ExampleArgs {
    /// The preset to run: `--preset`, else the paper's with `--paper`, else the quick one.
    pub fn preset_name<'a>(&'a self, quick: &'a str, paper: &'a str) -> &'a str {
        match (&self.preset, self.paper) {
            (Some(name), _) => name,
            (None, true) => paper,
            (None, false) => quick,
        }
    }
}

/// A new, empty run directory under `out`: `<out>/<name>`, else `<name>-2`, `<name>-3`, ...
pub fn fresh_run_dir(out: &Path, name: &str) -> PathBuf {
    // Claimed with `create_dir`, which fails if the directory exists: two examples started
    // at once never pick the same one.
    let _ = std::fs::create_dir_all(out);
    let mut dir = out.join(name);
    let mut k = 2;
    while std::fs::create_dir(&dir).is_err() && k < 100_000 {
        dir = out.join(format!("{name}-{k}"));
        k += 1;
    }
    dir
}

/// Prints the evaluation and where the outputs went.
pub fn print_results(outcome: &TrainOutcome, metric: &str) -> Result<(), ExperimentError> {
    println!();
    println!(
        "trained {} trajectories ({} updates) in {:.0} s",
        outcome.trajectories, outcome.updates, outcome.wall_s
    );
    println!("  time: {}", outcome.time);
    if let Some(sel) = &outcome.selection {
        println!("  policy: {sel}");
    }
    if let Some(e) = &outcome.eval {
        println!(
            "{metric} over {} evaluation trajectories (fresh perturbations, no exploration noise):",
            e.agent.n
        );
        println!("  agent       {:.4} ± {:.4}", e.agent.mean, e.agent.std);
        println!(
            "  do nothing  {:.4} ± {:.4}",
            e.do_nothing.mean, e.do_nothing.std
        );
        println!("  random      {:.4} ± {:.4}", e.random.mean, e.random.std);
        let coeffs: Vec<String> = e
            .agent
            .mean_actions
            .iter()
            .map(|a| format!("{a:.5}"))
            .collect();
        println!(
            "  coefficients (per-step mean action): {}",
            coeffs.join(", ")
        );
        println!(
            "  total duration sum|a_t| (mean): {:.5}",
            e.agent.mean_total_duration
        );
    }
    println!("outputs: {}", outcome.run_dir.display());
    for p in &outcome.plots {
        println!("  plot: {}", p.display());
    }
    Ok(())
}

/// Parses the arguments, runs `body`, and turns its outcome into an exit status with the
/// error printed.
pub fn main(
    usage: &str,
    body: impl FnOnce(ExampleArgs) -> Result<(), ExperimentError>,
) -> ExitCode {
    // SAFETY: called first in the examples' `main`, before any other thread exists.
    unsafe { qrl_experiments::threads::default_to_one_thread() };
    let args = match parse_args(usage) {
        Ok(a) => a,
        Err(msg) => {
            eprintln!("{msg}");
            return ExitCode::FAILURE;
        }
    };
    match body(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
