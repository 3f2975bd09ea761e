//! The main job: train the memory-based TD3 agent on the paper's 6-qubit QAOA task
//! (Section IV.C) and report the approximation ratio, the coefficients and the total
//! duration (Table 3's columns).
//!
//! ```text
//! cargo run --example qaoa6                 # fast default (under 3 minutes on 2 cores)
//! cargo run --example qaoa6 -- --preset qaoa6_quick   # full width (about 11 minutes)
//! cargo run --example qaoa6 -- --paper      # the paper's protocol (20 000 trajectories)
//! cargo run --example qaoa6 -- --preset qaoa6_residual   # residual agent on the TQA ramp
//! cargo run --example qaoa6 -- --set env.delta=0.05 --seed 3 --out runs
//! ```

mod support;

use std::process::ExitCode;

use qrl_experiments::{TrainOptions, presets, run};

const USAGE: &str = "usage: qaoa6 [--paper | --preset NAME] [--set KEY=VALUE]... [--trajectories N] [--seed N] [--out DIR]";

fn main() -> ExitCode {
    support::main(USAGE, |args| {
        let preset = args.preset_name("qaoa6_fast", "qaoa6_d0.01");
        let config = presets::load(preset, &args.overrides)?;
        println!(
            "6-qubit QAOA (p = {}, d = {}), preset `{preset}`: {} trajectories",
            config.env.p.unwrap_or(5),
            config.env.strength_label(),
            config.train.trajectories
        );
        let dir = support::fresh_run_dir(&args.out, &format!("{}-s{}", config.name, config.seed));
        let outcome = run::train(&config, &TrainOptions::new(dir))?;
        support::print_results(&outcome, "approximation ratio")
    })
}
