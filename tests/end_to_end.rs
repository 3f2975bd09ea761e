//! End-to-end: a tiny training run through the public API, its output files, and a
//! killed-then-resumed run that matches an uninterrupted one bit for bit.

use std::path::{Path, PathBuf};

use qrl_experiments::{TrainOptions, Verbosity, presets, run};

fn tiny(extra: &[&str]) -> qrl_experiments::ExperimentConfig {
    let mut o: Vec<String> = [
        "train.trajectories=24",
        "train.epoch_trajectories=8",
        "train.checkpoint_every=8",
        "agent.hidden=16",
        "agent.batch_size=16",
        "train.start_steps=100",
        "train.update_after=60",
        "train.update_every=20",
        "eval.trajectories=16",
        "eval.batch=8",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    o.extend(extra.iter().map(|s| s.to_string()));
    presets::load("single_qubit_quick", &o).unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("qrl-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn quiet(dir: &Path) -> TrainOptions {
    let mut o = TrainOptions::new(dir);
    o.verbosity = Verbosity::Quiet;
    o
}

#[test]
fn a_tiny_run_writes_every_output_and_they_parse() {
    let dir = tmp("files");
    let config = tiny(&[]);
    let outcome = run::train(&config, &quiet(&dir)).unwrap();
    assert!(outcome.finished);
    assert_eq!(outcome.trajectories, 24);
    assert!(outcome.updates > 0);

    // config.toml round-trips to the same configuration.
    let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    let back = qrl_experiments::ExperimentConfig::from_toml_str("config.toml", &text, &[]).unwrap();
    assert_eq!(back, config);

    // log.jsonl: 24 trajectory lines and 3 epoch lines, each valid JSON with a kind.
    let log = std::fs::read_to_string(dir.join("log.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let count = |k: &str| lines.iter().filter(|v| v["kind"] == k).count();
    assert_eq!(count("trajectory"), 24);
    assert_eq!(count("epoch"), 3);
    for v in lines.iter().filter(|v| v["kind"] == "trajectory") {
        let f = v["metric"].as_f64().unwrap();
        assert!((0.0..=1.0 + 1e-9).contains(&f), "fidelity {f}");
        assert_eq!(v["actions"].as_array().unwrap().len(), 20);
    }

    // epochs.csv: a header and three rows of 11 columns.
    let csv = std::fs::read_to_string(dir.join("epochs.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 4);
    assert!(rows.iter().all(|r| r.split(',').count() == 11));

    // eval.json: agent and both baselines over 16 trajectories; doing nothing on the
    // 1-qubit task leaves |0>, whose fidelity with the target is |<0|psi_f>|^2 = 1/3 (eq. 8).
    let eval: run::EvalSummary =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap();
    assert_eq!(eval.agent.n, 16);
    assert!(
        (eval.do_nothing.mean - 1.0 / 3.0).abs() < 1e-9,
        "{}",
        eval.do_nothing.mean
    );
    assert!(eval.do_nothing.std < 1e-9);

    for f in [
        "summary.json",
        "policy.safetensors",
        "checkpoint.safetensors",
        "training.png",
        "training.svg",
        "eval_hist.png",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_killed_run_resumes_to_the_same_result_as_an_uninterrupted_one() {
    // With a learning-rate schedule: the rates follow the trajectory index, so the resumed
    // run must reach the same ones.
    let config = tiny(&["train.lr_schedule=linear", "train.lr_final_fraction=0.3"]);
    let full = tmp("full");
    run::train(&config, &quiet(&full)).unwrap();

    let split = tmp("split");
    let mut first = quiet(&split);
    first.stop_after = Some(10); // stops inside the second checkpoint chunk
    let partial = run::train(&config, &first).unwrap();
    assert!(!partial.finished);
    assert_eq!(partial.trajectories, 10);
    let mut second = quiet(&split);
    second.resume = true;
    let resumed = run::train(&config, &second).unwrap();
    assert!(resumed.finished);

    // The exported policies are byte-identical, and so are the trajectory records.
    let a = std::fs::read(full.join("policy.safetensors")).unwrap();
    let b = std::fs::read(split.join("policy.safetensors")).unwrap();
    assert!(a == b, "policies differ after resume");
    let traj = |d: &Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(d.join("log.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .filter(|v| v["kind"] == "trajectory")
            .collect()
    };
    assert_eq!(traj(&full), traj(&split));
    let ea = std::fs::read_to_string(full.join("eval.json")).unwrap();
    let eb = std::fs::read_to_string(split.join("eval.json")).unwrap();
    assert_eq!(ea, eb);
    std::fs::remove_dir_all(&full).unwrap();
    std::fs::remove_dir_all(&split).unwrap();
}

#[test]
fn a_resume_rewrites_epoch_rows_the_checkpoint_does_not_know() {
    // Epochs of 4 trajectories, checkpoints every 8: a run killed after trajectory 12 has
    // written three epoch rows, but its checkpoint knows only the first two.
    let config = tiny(&["train.epoch_trajectories=4"]);
    let full = tmp("csv-full");
    run::train(&config, &quiet(&full)).unwrap();
    let full_rows: Vec<String> = std::fs::read_to_string(full.join("epochs.csv"))
        .unwrap()
        .lines()
        .map(str::to_owned)
        .collect();
    assert_eq!(full_rows.len(), 7, "header and six epochs");

    let killed = tmp("csv-killed");
    let mut first = quiet(&killed);
    first.stop_after = Some(8);
    run::train(&config, &first).unwrap();
    // What the kill left: the checkpoint at 8 and a row for the epoch ending at 12.
    std::fs::write(killed.join("epochs.csv"), full_rows[..4].join("\n") + "\n").unwrap();

    // Finishing it at the checkpoint (resume with the trajectories done) keeps two rows.
    let mut r = quiet(&killed);
    r.resume = true;
    let at_checkpoint = run::train(
        &tiny(&["train.epoch_trajectories=4", "train.trajectories=8"]),
        &r,
    )
    .unwrap();
    assert!(at_checkpoint.finished);
    let rows = std::fs::read_to_string(killed.join("epochs.csv")).unwrap();
    let trajectories: Vec<&str> = rows
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap())
        .collect();
    assert_eq!(trajectories, ["4", "8"], "{rows}");
    std::fs::remove_dir_all(&full).unwrap();
    std::fs::remove_dir_all(&killed).unwrap();
}

#[test]
fn resuming_with_another_configuration_is_refused_and_changes_nothing() {
    let dir = tmp("mismatch");
    let config = tiny(&[]);
    let mut o = quiet(&dir);
    o.stop_after = Some(8);
    run::train(&config, &o).unwrap();
    let before = std::fs::read(dir.join("checkpoint.safetensors")).unwrap();
    let other = tiny(&["env.delta=0.5"]);
    let mut r = quiet(&dir);
    r.resume = true;
    let err = run::train(&other, &r).unwrap_err();
    assert!(
        matches!(err, qrl_experiments::ExperimentError::ResumeMismatch { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("delta"), "{err}");
    assert_eq!(
        std::fs::read(dir.join("checkpoint.safetensors")).unwrap(),
        before
    );
    // A fresh run into the same directory is refused too.
    let err = run::train(&config, &quiet(&dir)).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_finished_run_extended_to_more_trajectories_matches_a_longer_run() {
    // Constant rates: nothing in training depends on the planned total, so training 16
    // trajectories, evaluating, and extending to 24 must give the 24-trajectory run.
    let full = tmp("ext-full");
    run::train(&tiny(&[]), &quiet(&full)).unwrap();

    let ext = tmp("ext");
    let short = run::train(&tiny(&["train.trajectories=16"]), &quiet(&ext)).unwrap();
    assert!(short.finished);
    assert_eq!(short.trajectories, 16);

    // Shortening below what is done is refused and leaves the run as it was.
    let config_before = std::fs::read(ext.join("config.toml")).unwrap();
    let mut r = quiet(&ext);
    r.resume = true;
    let err = run::train(&tiny(&["train.trajectories=8"]), &r).unwrap_err();
    assert!(err.to_string().contains("16 trajectories"), "{err}");
    assert_eq!(
        std::fs::read(ext.join("config.toml")).unwrap(),
        config_before
    );

    let longer = run::train(&tiny(&[]), &r).unwrap();
    assert!(longer.finished);
    assert_eq!(longer.trajectories, 24);
    let saved = std::fs::read_to_string(ext.join("config.toml")).unwrap();
    let saved =
        qrl_experiments::ExperimentConfig::from_toml_str("config.toml", &saved, &[]).unwrap();
    assert_eq!(
        saved.train.trajectories, 24,
        "the saved config records the new length"
    );

    let a = std::fs::read(full.join("policy.safetensors")).unwrap();
    let b = std::fs::read(ext.join("policy.safetensors")).unwrap();
    assert!(a == b, "extended policy differs from the longer run's");
    let ea = std::fs::read_to_string(full.join("eval.json")).unwrap();
    let eb = std::fs::read_to_string(ext.join("eval.json")).unwrap();
    assert_eq!(ea, eb);
    let csv = |d: &Path| std::fs::read_to_string(d.join("epochs.csv")).unwrap();
    let rows = |s: String| -> Vec<String> {
        // Drop the wall-clock column, the one thing that differs.
        s.lines()
            .map(|l| l.rsplit_once(',').map_or(l, |(head, _)| head).to_string())
            .collect()
    };
    assert_eq!(rows(csv(&full)), rows(csv(&ext)));
    std::fs::remove_dir_all(&full).unwrap();
    std::fs::remove_dir_all(&ext).unwrap();
}
