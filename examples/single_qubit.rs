//! Train the memory-based TD3 agent on the paper's 1-qubit state-transfer task
//! (Section IV.A, eq. 8-9, observing <sx> and <sz>) and report the fidelity.
//!
//! ```text
//! cargo run --example single_qubit                 # fast default (about two minutes on 2 cores)
//! cargo run --example single_qubit -- --paper      # the paper's protocol (20 000 trajectories)
//! cargo run --example single_qubit -- --set env.delta=0.5 --seed 3 --out runs
//! cargo run --example single_qubit -- --preset single_qubit_spread # d in [0, 1], weighted to 1
//! ```

mod support;

use std::process::ExitCode;

use qrl_experiments::{TrainOptions, presets, run};

const USAGE: &str = "usage: single_qubit [--paper | --preset NAME] [--set KEY=VALUE]... [--trajectories N] [--seed N] [--out DIR]";

fn main() -> ExitCode {
    support::main(USAGE, |args| {
        let preset = args.preset_name("single_qubit_fast", "single_qubit_d0.1");
        let config = presets::load(preset, &args.overrides)?;
        println!(
            "1-qubit state transfer (d = {}), preset `{preset}`: {} trajectories",
            config.env.strength_label(),
            config.train.trajectories
        );
        let dir = support::fresh_run_dir(&args.out, &format!("{}-s{}", config.name, config.seed));
        let outcome = run::train(&config, &TrainOptions::new(dir))?;
        support::print_results(&outcome, "fidelity")
    })
}
