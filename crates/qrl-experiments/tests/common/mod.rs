//! Shared by the integration tests of the `qrl` binary.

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
