//! A problem beyond the paper, written as a configuration file: prepare the 3-qubit GHZ
//! state (|000> + |111>)/sqrt2 from |000> with three controls applied in turn, under a fresh
//! perturbation d = 0.05 each trajectory, seeing only five Pauli expectations (preset
//! `ghz3`, `crates/qrl-experiments/presets/ghz3.toml`). Reports the fidelity beside doing
//! nothing and random durations, and names the model-based references to compare with.
//!
//! ```text
//! cargo run --example ghz3                       # the preset
//! cargo run --example ghz3 -- --set env.delta=0.1 --seed 2
//! ```

mod support;

use std::process::ExitCode;

use qrl_experiments::{TrainOptions, presets, run};

const USAGE: &str =
    "usage: ghz3 [--preset NAME] [--set KEY=VALUE]... [--trajectories N] [--seed N] [--out DIR]";

fn main() -> ExitCode {
    support::main(USAGE, |args| {
        let preset = args.preset_name("ghz3", "ghz3");
        let config = presets::load(preset, &args.overrides)?;
        println!(
            "3-qubit GHZ preparation (d = {}), preset `{preset}`: {} trajectories",
            config.env.strength_label(),
            config.train.trajectories
        );
        let dir = support::fresh_run_dir(&args.out, &format!("{}-s{}", config.name, config.seed));
        let outcome = run::train(&config, &TrainOptions::new(dir))?;
        support::print_results(&outcome, "fidelity")?;
        // The model-based references an agent's number reads against (docs/results.md).
        println!(
            "references: qrl baseline robust-grape --preset ghz3 --runs 8 (open loop); \
             qrl feedback-grape --preset ghz3 --schedule docs/data/baselines/robust-grape_ghz3.json \
             --output F.json (feedback from the same five observables); the model-free \
             linear feedback agent: qrl linear-pg --preset ghz3 --schedule \
             docs/data/baselines/robust-grape_ghz3.json --output F.json (docs/results.md)"
        );
        Ok(())
    })
}
