//! Train the memory-based TD3 agent on the paper's 2-qubit spin-chain task
//! (Section IV.B, eq. 15-18) and report the fidelity beside the do-nothing baseline
//! (|++> already has fidelity 0.985 with the target).
//!
//! ```text
//! cargo run --example two_qubit                 # quick default (minutes on 2 cores)
//! cargo run --example two_qubit -- --paper      # the paper's protocol (20 000 trajectories)
//! cargo run --example two_qubit -- --preset two_qubit_spread   # d ~ U[0, 0.2] per trajectory
//! cargo run --example two_qubit -- --set env.observables=O1 --seed 3 --out runs
//! ```

mod support;

use std::process::ExitCode;

use qrl_experiments::{TrainOptions, presets, run};

const USAGE: &str = "usage: two_qubit [--paper | --preset NAME] [--set KEY=VALUE]... [--trajectories N] [--seed N] [--out DIR]";

fn main() -> ExitCode {
    support::main(USAGE, |args| {
        let preset = args.preset_name("two_qubit_quick", "two_qubit_d0.01");
        let config = presets::load(preset, &args.overrides)?;
        println!(
            "2-qubit spin chain (d = {}), preset `{preset}`: {} trajectories",
            config.env.strength_label(),
            config.train.trajectories
        );
        let dir = support::fresh_run_dir(&args.out, &format!("{}-s{}", config.name, config.seed));
        let outcome = run::train(&config, &TrainOptions::new(dir))?;
        support::print_results(&outcome, "fidelity")
    })
}
