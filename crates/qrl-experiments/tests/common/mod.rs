//! Shared by the integration tests of the `qrl` binary.

// Each test file that includes this module uses only some of it.
#![allow(dead_code)]

/// `qrl train` overrides of a tiny run (seconds in the dev profile): 8 trajectories, epochs
/// and checkpoints every 4, 8 memory units, batch 8, evaluation over 8 trajectories.
pub const TINY: &[&str] = &[
    "--set",
    "train.trajectories=8",
    "--set",
    "train.epoch_trajectories=4",
    "--set",
    "train.checkpoint_every=4",
    "--set",
    "agent.hidden=8",
    "--set",
    "agent.batch_size=8",
    "--set",
    "train.start_steps=60",
    "--set",
    "train.update_after=40",
    "--set",
    "train.update_every=20",
    "--set",
    "eval.trajectories=8",
];

/// Runs the `qrl` binary with `args` and returns what it did.
pub fn qrl(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_qrl"))
        .args(args)
        .output()
        .expect("qrl runs")
}

/// A fresh directory `qrl-PREFIX-NAME-PID` under the system's temporary directory.
pub fn tmp_dir(prefix: &str, name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("qrl-{prefix}-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
